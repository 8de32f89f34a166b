"""The core as a whole: one contract for every law and estimator, N vehicles at once, limits."""

import dataclasses
import math
from dataclasses import replace

import numpy as np
import pytest

from madrc_offboard.config import controller_params, load_config
from madrc_offboard.control import core
from madrc_offboard.control.attitude import euler_from_quaternion, tilt_rad
from madrc_offboard.study import scenarios as sc
from madrc_offboard.study.scenarios import CONTROLLERS, START_NED_M
from madrc_offboard.study.simulate import simulate
from sim_bridge import plant

H = 0.02


def _fly(params, reference, vehicles=1, seed=3, noise=True):
    plant_params = plant.PlantParams(
        vehicles=vehicles,
        position_noise_m=0.005 if noise else 0.0,
        attitude_noise_rad=0.02 if noise else 0.0,
    )
    return simulate(params, plant_params, reference, START_NED_M, seed)


def _ramp(ticks, vehicles=1, speed=1.0, start=50):
    t = np.maximum(np.arange(ticks) - start, 0) * H
    ref = np.tile(START_NED_M, (ticks, vehicles, 1))
    ref[:, :, 0] = np.minimum(speed * t, 1.0)[:, None]
    return ref


# Mean |error| (summed over the three axes) over the last second of the 1 m/s unit ramp,
# default.yaml, paper noise, seed 3. Measured: MADRC 0.46 cm, ADRC 1.07 cm, DOB-P-P 3.18 cm,
# P-P 1.44 cm (seeds 1 and 7: 0.34/0.39, 1.00/0.48, 3.18/1.45, 1.41/0.52 cm). Each law gets
# about 2x its own figure; the ordering is the paper's. MADRC holds its ramp best (Section 4:
# steady-state error < 2 %; issue 2: SSE <= 1 cm, which is its bound). Classic ADRC has no
# explicit velocity loop and shows "large overshoots and steady-state errors" (Section 5.2,
# Fig. 18). DOB-P-P acts on the raw reference and its integral-like estimate ŵ leaves it ringing
# ("large oscillations and steady-state errors", Figs. 16-17): the worst here. P-P, without ŵ,
# holds better than DOB-P-P when there is no disturbance; a disturbance is what it cannot
# reject (Fig. 9, checked in test_study.py).
RAMP_HOLD_ERROR_M = {"MADRC": 0.010, "ADRC": 0.020, "DOB-P-P": 0.050, "P-P": 0.025}


@pytest.mark.parametrize("name", list(CONTROLLERS))
def test_every_controller_flies_the_same_closed_loop(default_config, name):
    """STYLE §1: one step signature, one loop; each law hovers, ramps and holds to its own
    measured bound."""
    law, estimator = CONTROLLERS[name]
    params = dataclasses.replace(controller_params(default_config), law=law, estimator=estimator)
    trace = _fly(params, _ramp(500))
    assert np.all(np.isfinite(trace.position_ned_m))
    final = trace.position_ned_m[-50:, 0]
    error = np.mean(np.abs(final - [1.0, 0.0, -1.0]).sum(axis=1))
    print(f"{name}: hold error {100 * error:.2f} cm")
    assert error <= RAMP_HOLD_ERROR_M[name], (name, error)
    assert np.all(
        tilt_rad(trace.command_roll_rad, trace.command_pitch_rad)
        <= math.radians(default_config.limits.tilt_max_deg) + 1e-9
    )
    assert np.all(
        (trace.command_thrust >= default_config.limits.thrust_min - 1e-12)
        & (trace.command_thrust <= default_config.limits.thrust_max + 1e-12)
    )


def test_n_vehicles_step_like_n_single_vehicles(default_params):
    """Stepping three vehicles together gives, per vehicle, what stepping each alone gives."""
    references = [np.array([[0.3 * i, -0.2 * i, -1.0 - 0.1 * i]]) for i in range(3)]
    starts = [np.array([[0.1 * i, 0.0, -1.0]]) for i in range(3)]
    batch = core.initial_state(default_params, np.concatenate(starts))
    singles = [core.initial_state(default_params, s) for s in starts]
    rng = np.random.default_rng(0)
    for _ in range(60):
        measured = [s + rng.normal(0, 0.005, (1, 3)) for s in starts]
        attitude = rng.normal(0, 0.02, (3, 3))
        batch, batch_cmd, _ = core.step(
            default_params,
            batch,
            core.Reference(np.concatenate(references), np.array([0.0, 0.5, -2.0])),
            core.Measurement(np.concatenate(measured), np.ones(3, bool), attitude),
        )
        for i in range(3):
            singles[i], cmd, _ = core.step(
                default_params,
                singles[i],
                core.Reference(references[i], np.array([[0.0, 0.5, -2.0][i]])),
                core.Measurement(measured[i], np.ones(1, bool), attitude[i : i + 1]),
            )
            np.testing.assert_allclose(batch_cmd.quaternion[i], cmd.quaternion[0], atol=1e-12)
            np.testing.assert_allclose(batch_cmd.thrust[i], cmd.thrust[0], atol=1e-12)


def test_stacked_single_vehicle_states_step_as_one_batch(default_params):
    """What the daemon's ticker does (issue 9): three N = 1 states, stacked, stepped in one
    call with one vehicle excited and two not, and taken apart again, are each what
    stepping that vehicle alone gives — and the next tick goes on from the taken state."""
    starts = [np.array([[0.1 * i, 0.2, -1.0]]) for i in range(3)]
    alone = [core.initial_state(default_params, s) for s in starts]
    together = list(alone)
    excitation = core.Excitation(np.array([0.05]), np.array([-0.03]), np.array([0.4]))
    rng = np.random.default_rng(2)
    for _ in range(40):
        measurements = [
            core.Measurement(s + rng.normal(0, 0.004, (1, 3)), np.ones(1, bool), np.zeros((1, 3)))
            for s in starts
        ]
        references = [
            core.Reference(s + np.array([[0.5, 0.0, -0.2]]), np.array([0.3 * i]))
            for i, s in enumerate(starts)
        ]
        excitations = [None, excitation, None]
        state, command, telemetry = core.step(
            default_params,
            core.stack(together),
            core.stack(references),
            core.stack(measurements),
            core.stack([core.no_excitation(1) if e is None else e for e in excitations]),
        )
        for i in range(3):
            alone[i], single, single_telemetry = core.step(
                default_params, alone[i], references[i], measurements[i], excitations[i]
            )
            together[i] = core.take(state, i)
            np.testing.assert_allclose(
                core.take(command, i).quaternion, single.quaternion, atol=1e-12
            )
            np.testing.assert_allclose(
                core.take(telemetry, i).eso_position_m, single_telemetry.eso_position_m, atol=1e-12
            )
            np.testing.assert_allclose(together[i].history, alone[i].history, atol=1e-12)
    assert core.stack(measurements).position_ned_m.shape == (3, 3)
    assert core.stack([core.Reference(s, np.zeros(1)) for s in starts]).velocity_ned_m_s is None


def test_quaternion_matches_the_euler_command(default_params):
    state = core.initial_state(default_params, np.array([[0.0, 0.0, -1.0]]))
    for yaw in (0.0, math.radians(90), math.radians(225)):
        _, command, _ = core.step(
            default_params,
            state,
            core.Reference(np.array([[0.4, -0.3, -1.2]]), np.array([yaw])),
            core.Measurement(np.array([[0.0, 0.0, -1.0]]), np.ones(1, bool)),
        )
        roll, pitch, yaw_out = euler_from_quaternion(command.quaternion)
        np.testing.assert_allclose(
            [roll[0], pitch[0]], [command.roll_rad[0], command.pitch_rad[0]], atol=1e-12
        )
        assert math.remainder(yaw_out[0] - yaw, 2 * math.pi) == pytest.approx(0.0, abs=1e-12)


def test_ticks_without_samples_still_command(default_params):
    """A stale tick (fresh = False) ignores whatever the position field holds."""
    state = core.initial_state(default_params, np.array([[0.0, 0.0, -1.0]]))
    for k in range(60):
        fresh = k < 10 or k % 5 == 0
        sample = np.array([[0.0, 0.0, -1.0]]) if fresh else np.full((1, 3), np.nan)
        state, command, _ = core.step(
            default_params,
            state,
            core.Reference(np.array([[0.5, 0.0, -1.0]]), np.zeros(1)),
            core.Measurement(sample, np.array([fresh])),
        )
        assert np.all(np.isfinite(command.quaternion)) and np.isfinite(command.thrust[0])
    assert np.all(np.isfinite(state.z1)) and np.all(np.isfinite(state.kalman.position_m))


# Peak-to-peak of north over the last 2 s (t = 14-16 s) of the 5 m raw step, no noise, and over
# the 2 s before (t = 12-14 s). Measured, cm: MADRC 0.00 (0.00 before), ADRC 0.15 (0.38),
# DOB-P-P 8.34 (15.73), P-P 5.88 (12.15). MADRC's TD shapes the step, so MADRC does not ring.
# The baselines without a TD saturate at the 30° limit (they overshoot about 3 m) and then
# ring down. DOB-P-P rings most, as the paper says ("the resulted oscillations make the
# controller unable to stabilize the position with the given time of simulation", Section 4).
# The bounds are about 1.5x the measured figure (MADRC: the 5 mm it had; ADRC: 2x its 1.5 mm).
# Ringing that does not decay is a limit cycle, so each baseline's last window must also be
# under 0.75x the window before (measured 0.40 ADRC, 0.53 DOB-P-P, 0.48 P-P; a limit cycle
# gives about 1).
STEP_RINGING_M = {"MADRC": 0.005, "ADRC": 0.003, "DOB-P-P": 0.12, "P-P": 0.09}
RING_DOWN_RATIO = 0.75


@pytest.mark.parametrize("name", list(CONTROLLERS))
def test_a_big_raw_step_stays_inside_the_limits_and_settles(default_config, name):
    """NOTES §8: a 5 m raw step with a 30° limit, no noise: limited, and no limit cycle."""
    law, estimator = CONTROLLERS[name]
    params = dataclasses.replace(controller_params(default_config), law=law, estimator=estimator)
    ticks = 800
    ref = np.tile(START_NED_M, (ticks, 1, 1))
    ref[50:, 0, 0] = 5.0
    trace = _fly(params, ref, noise=False)
    tilt = tilt_rad(trace.command_roll_rad, trace.command_pitch_rad)
    assert tilt.max() <= math.radians(30) + 1e-9
    north = trace.position_ned_m[:, 0, 0]
    tail, before = north[-100:], north[-200:-100]
    print(f"{name}: ringing {100 * np.ptp(tail):.3f} cm, {100 * np.ptp(before):.3f} cm before")
    assert np.ptp(tail) <= STEP_RINGING_M[name], (name, np.ptp(tail))
    if name == "MADRC":
        assert abs(tail[-1] - 5.0) < 0.01
        assert north.max() < 5.05
    else:  # the baselines ring, but the ringing dies out
        assert np.ptp(tail) <= RING_DOWN_RATIO * np.ptp(before), (
            name,
            np.ptp(tail),
            np.ptp(before),
        )


def test_params_refuse_bad_choices(default_params):
    with pytest.raises(ValueError, match="law"):
        dataclasses.replace(default_params, law="pid")
    with pytest.raises(ValueError, match="estimator"):
        dataclasses.replace(default_params, estimator="ekf")
    with pytest.raises(ValueError, match="horizon"):
        dataclasses.replace(default_params, horizon_steps=np.array([0, 0, 2]))
    with pytest.raises(ValueError, match="thrust delay"):
        dataclasses.replace(default_params, thrust_delay_steps=0)


def _settle_s(time_s, position, goal, band=0.02):
    outside = np.nonzero(np.linalg.norm(position - goal, axis=1) > band)[0]
    return None if outside[-1] == len(time_s) - 1 else time_s[outside[-1] + 1]


def test_altitude_channel_climbs_a_metre(default_params):
    """NOTES §6: TD + ESO/predictor (N_U = 2) + cascade on the thrust."""
    ticks, start = 400, 50
    ref = np.tile(START_NED_M, (ticks, 1, 1))
    ref[start:, 0, 2] = START_NED_M[2] - 1.0
    trace = _fly(default_params, ref)
    goal = START_NED_M - [0.0, 0.0, 1.0]
    settle = _settle_s(
        trace.time_s[start:] - trace.time_s[start], trace.position_ned_m[start:, 0], goal
    )
    assert settle is not None and settle < 2.5
    assert trace.position_ned_m[:, 0, 2].min() > goal[2] - 0.05  # overshoot above < 5 cm


@pytest.mark.parametrize("yaw_deg", [45.0, 90.0, 225.0])
def test_tracks_north_at_any_heading(default_params, yaw_deg):
    """The horizontal channels go through G(ψ): a heading must not change the response."""
    ticks = 400
    plant_params = plant.PlantParams()
    trace = simulate(
        default_params, plant_params, _ramp(ticks), START_NED_M, 5, yaw_rad=math.radians(yaw_deg)
    )
    final = trace.position_ned_m[-50:, 0]
    assert np.mean(np.linalg.norm(final - [1.0, 0.0, -1.0], axis=1)) < 0.01
    assert trace.position_ned_m[:, 0, 0].max() < 1.05
    assert np.abs(trace.position_ned_m[:, 0, 1]).max() < 0.03  # no cross-track excursion


def test_conservative_gains_damp_a_vehicle_the_default_limit_cycles_on():
    """core.conservative: on the bring-up issue's vehicle (T 0.15 s, τ 0.20 s, mass ×1.3,
    drag 0.3 /s) the default's unit ramp limit-cycles; the conservative gains settle it."""
    config = load_config(None)
    default = controller_params(config)
    slow = core.conservative(default)
    assert slow.kp[0] == core.CONSERVATIVE_KP and slow.kp[2] == default.kp[2]
    assert np.all(slow.td_r0_m_s2[:2] <= core.CONSERVATIVE_R0_M_S2)
    runs = ((sc.SCENARIO_BY_NAME["ramp_1"], sc.Mismatch(0.15 / 0.08, 0.20 / 0.12, 1.3)),)
    start_tick = round(sc.PREROLL_S / default.step_s)
    ticks = start_tick + round(sc.SCORED_S / default.step_s)
    time_s = (np.arange(ticks) - start_tick) * default.step_s
    reference = sc.reference(runs[0][0], time_s)[:, None, :]
    vehicle = replace(sc.plant_for(config, runs), linear_drag_per_s=0.3)
    scores = [
        sc.Batch(runs, simulate(p, vehicle, reference, sc.START_NED_M, 1), start_tick).scores(
            default.step_s
        )[0]
        for p in (default, slow)
    ]
    assert scores[0].tilt_std_deg > 10.0 and scores[0].settle_s is None
    assert scores[1].tilt_std_deg < 1.0 and scores[1].settle_s is not None
    assert scores[1].overshoot_cm < 6.0
