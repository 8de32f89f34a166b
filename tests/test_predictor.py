"""Eqs. 7–9 and 15: the attitude model's coefficients and a predictor exact on its model."""

import dataclasses

import numpy as np
import pytest

from madrc_offboard.control import core
from madrc_offboard.control.attitude import actuator_acceleration
from madrc_offboard.control.predictor import (
    attitude_model_coefficients,
    attitude_model_step,
    predicted_inputs,
    rollout,
)

H = 0.02


def test_eq7_coefficients_of_the_identified_loop():
    a1, a2, n_l = attitude_model_coefficients(0.08, 0.12, H)
    assert a1 == pytest.approx(np.exp(-0.25))
    assert (round(a1, 2), round(a2, 2), n_l) == (round(7 / 9, 2), round(2 / 9, 2), 6)


@pytest.mark.parametrize(("time_constant", "delay"), [(0.0, 0.1), (0.1, -0.01)])
def test_coefficients_refuse_unphysical_loops(time_constant, delay):
    with pytest.raises(ValueError, match="attitude"):
        attitude_model_coefficients(time_constant, delay, H)


def test_rollout_horizon_one_is_the_eso():
    z = np.ones((2, 3))
    position, velocity = rollout(z, 2 * z, 0 * z, np.zeros((0, 2, 3)), np.ones((2, 3), int), H)
    np.testing.assert_array_equal(position, z)
    np.testing.assert_array_equal(velocity, 2 * z)


@pytest.mark.parametrize("yaw_spread", [0.1, 3.0, 10.0])
def test_the_unrolled_attitude_model_is_eq7_step_by_step(yaw_spread):
    """Eq. 8's horizon in one product equals Eq. 7 applied step by step, the yaw taken
    the short way round from the yaw reached at each step — also where a command lies
    near half a turn from it (the spread of 10 rad puts many there)."""
    rng = np.random.default_rng(3)
    a1, a2, n_l = attitude_model_coefficients(0.08, 0.12, H)
    for _ in range(300):
        vehicles = int(rng.integers(1, 4))
        history = rng.normal(size=(vehicles, n_l + 3, 4)) * [0.3, 0.3, yaw_spread, 9.8]
        now = rng.normal(size=(vehicles, 3)) * [0.3, 0.3, yaw_spread]
        attitudes, thrusts = predicted_inputs(history, now, a1, a2, n_l, 2, n_l + 1)
        expected = [now]
        for i in range(1, n_l + 2):
            command = history[:, max(n_l - i, 0), :3]
            expected.append(attitude_model_step(expected[-1], command, a1, a2))
        np.testing.assert_allclose(attitudes, np.array(expected), rtol=0, atol=1e-12)
        np.testing.assert_array_equal(thrusts[0], history[:, 1, 3])


@pytest.mark.parametrize("turn_deg_s", [0.0, 60.0])
@pytest.mark.parametrize("horizon", [1, 2, 6, 7])
def test_predictor_is_exact_on_the_model_it_assumes(default_params, horizon, turn_deg_s):
    """A plant that *is* the core's model — Eq. 7 attitude, N_U thrust delay, the ESO's
    explicit Euler, a constant disturbance — started where the ESO is: the estimate the
    law uses at tick k equals the plant's state at k + H, to rounding.

    Up to H = N_L + 1 the attitude over the horizon depends only on commands already
    sent. The horizontal acceleration also depends on the thrust, which the core holds
    at its last sent value beyond N_U steps; with N_U = N_L + 1 here, every input over
    the horizon is known and the prediction must be exact.

    With ``turn_deg_s`` the heading turns while the vehicle moves, from a heading of
    30°: each past command acts at the heading it was sent with (the plant's yaw
    follows Eq. 7 too), so the core must remember that heading."""
    params = dataclasses.replace(
        default_params,
        use_measured_attitude=False,
        thrust_delay_steps=default_params.attitude_delay_steps + 1,
        horizon_steps=np.array([horizon, horizon, 2]),
    )
    a1, a2, n_l, n_u = (
        params.attitude_a1,
        params.attitude_a2,
        params.attitude_delay_steps,
        params.thrust_delay_steps,
    )
    disturbance = np.array([[0.3, -0.2, 0.0]])
    position = np.array([[0.0, 0.0, -1.0]])
    velocity = np.zeros((1, 3))
    yaw0 = np.radians(30.0)
    state = core.initial_state(params, position, yaw_rad=yaw0)
    state = dataclasses.replace(state, z3=disturbance.copy())
    attitude = np.array([[0.0, 0.0, yaw0]])
    sent = [np.array([[0.0, 0.0, yaw0, params.gravity_m_s2]])] * (n_l + n_u + 2)  # newest last
    predictions, truth = [], []
    for k in range(150):
        reference = np.array([[min(0.01 * k, 1.0), 0.5 * (k > 40), -1.0 - 0.3 * (k > 80)]])
        yaw = yaw0 + np.radians(turn_deg_s) * H * np.clip(k - 20, 0, 75)
        state, command, telemetry = core.step(
            params,
            state,
            core.Reference(reference, np.array([yaw])),
            core.Measurement(position, np.ones(1, bool)),
        )
        predictions.append(telemetry.predicted_position_m.copy())
        truth.append(position.copy())
        # the plant, exactly as the core models it
        attitude = a1 * attitude + a2 * sent[-1 - n_l][:, :3]
        thrust = sent[-n_u][:, 3]
        accel = actuator_acceleration(
            attitude[:, 0], attitude[:, 1], attitude[:, 2], thrust, params.gravity_m_s2
        )
        position, velocity = position + H * velocity, velocity + H * (accel + disturbance)
        sent.append(
            np.stack(
                (
                    command.roll_rad,
                    command.pitch_rad,
                    command.yaw_rad,
                    command.specific_thrust_m_s2,
                ),
                axis=-1,
            )
        )
    predictions = np.concatenate(predictions)
    truth = np.concatenate(truth)
    ticks = len(truth)
    np.testing.assert_allclose(predictions[: ticks - horizon, :2], truth[horizon:, :2], atol=1e-9)
    np.testing.assert_allclose(predictions[: ticks - 2, 2], truth[2:, 2], atol=1e-9)
    assert np.ptp(truth[:, 0]) > 0.5  # the vehicle really moved
