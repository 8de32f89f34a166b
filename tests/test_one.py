"""The one-vehicle tick on floats (control/one.py) is core.step's, tick by tick."""

from __future__ import annotations

import math
from dataclasses import fields, replace
from pathlib import Path

import numpy as np
import pytest

from madrc_offboard.config import controller_params, load_config
from madrc_offboard.control import core, one

CONFIGS = sorted(str(p) for p in (Path(__file__).resolve().parents[1] / "config").glob("*.yaml"))
STATE_FIELDS = [f.name for f in fields(core.ControllerState) if f.name != "kalman"]


def _daemon_params(path: str | None, **changes) -> core.ControllerParams:
    return replace(controller_params(load_config(path)), kalman_alongside=False, **changes)


def _inputs(rng: np.random.Generator, k: int, state: core.ControllerState):
    """A reference that moves, turns past ±π and jumps (saturating the tilt and the
    thrust), a sample that is sometimes lost, an attitude that is sometimes stale."""
    centre = np.array([0.5 * math.sin(0.05 * k), 0.3 * math.cos(0.03 * k), -1.0])
    jump = rng.normal(0.0, 3.0, 3) if k % 37 == 0 else np.zeros(3)
    yaw = math.pi * math.sin(0.02 * k) * 1.2
    yaw = (yaw + math.pi) % (2 * math.pi) - math.pi
    reference = core.Reference(
        (centre + jump)[None, :],
        np.array([yaw]),
        rng.normal(0.0, 0.5, (1, 3)),
        rng.normal(0.0, 1.0, (1, 3)) if k % 3 else None,
    )
    position = state.z1 + rng.normal(0.0, 0.02, (1, 3))
    attitude = state.attitude_rad + rng.normal(0.0, 0.02, (1, 3))
    if k % 11 == 0:
        attitude = np.full((1, 3), math.nan)
    fresh = np.array([k % 7 != 0])
    return reference, core.Measurement(position, fresh, attitude)


@pytest.mark.parametrize("path", [None, *CONFIGS], ids=lambda p: Path(p).stem if p else "builtin")
@pytest.mark.parametrize("estimator", ["eso_predictor", "eso"])
def test_the_float_tick_is_core_steps_tick_after_tick(path, estimator):
    params = _daemon_params(path, estimator=estimator)
    gains = one.gains(params)
    assert gains is not None
    rng = np.random.default_rng(7)
    state = core.initial_state(params, np.array([[0.0, 0.0, -1.0]]), yaw_rad=3.0)
    compared = 0
    for k in range(600):
        reference, measurement = _inputs(rng, k, state)
        expected_state, command, telemetry = core.step(params, state, reference, measurement)
        expected = core.sent_and_logged(command, telemetry)[0]
        result = one.step(params, gains, state, reference, measurement)
        assert result is not None, f"tick {k}: refused"
        got_state, got = result
        np.testing.assert_allclose(got, expected, rtol=1e-9, atol=1e-9, err_msg=f"tick {k}")
        for name in STATE_FIELDS:
            np.testing.assert_allclose(
                getattr(got_state, name),
                getattr(expected_state, name),
                rtol=1e-9,
                atol=1e-9,
                err_msg=f"tick {k}: state.{name}",
            )
            assert getattr(got_state, name).shape == getattr(expected_state, name).shape
        compared += 1
        state = expected_state
    assert compared == 600


def test_the_tilt_and_thrust_limits_and_the_wrapped_yaw_were_reached():
    """The comparison above is worth something only if its inputs reach the branches."""
    params = _daemon_params(None)
    rng = np.random.default_rng(7)
    state = core.initial_state(params, np.array([[0.0, 0.0, -1.0]]), yaw_rad=3.0)
    tilted = thrust_limited = wrapped = 0
    for k in range(600):
        reference, measurement = _inputs(rng, k, state)
        state, command, _ = core.step(params, state, reference, measurement)
        tilt = float(core.tilt_rad(command.roll_rad, command.pitch_rad)[0])
        tilted += tilt >= params.tilt_max_rad - 1e-9
        thrust_limited += float(command.thrust[0]) in (params.thrust_min, params.thrust_max)
        wrapped += abs(float(state.history[0, 0, 2] - state.history[0, 1, 2])) > math.pi
    assert tilted > 5 and wrapped > 0
    assert thrust_limited > 0


@pytest.mark.parametrize(
    "changes",
    [{"law": "adrc"}, {"law": "pp"}, {"estimator": "kalman"}, {"kalman_alongside": True}],
    ids=lambda c: next(iter(c.items()))[0] + "=" + str(next(iter(c.values()))),
)
def test_ticks_it_does_not_serve_are_left_to_core_step(changes):
    params = replace(_daemon_params(None), **changes)
    assert one.gains(params) is None


def test_per_vehicle_gains_and_a_raw_reference_are_left_to_core_step():
    params = _daemon_params(None)
    sweep = replace(params, kp=np.tile(params.kp, (1, 1)))
    assert one.gains(sweep) is None
    state = core.initial_state(params, np.array([[0.0, 0.0, -1.0]]))
    raw = core.Reference(np.array([[0.3, 0.0, -1.0]]), np.zeros(1))
    measurement = core.Measurement(state.z1, np.ones(1, bool), np.zeros((1, 3)))
    assert one.step(params, one.gains(params), state, raw, measurement) is None


def test_a_state_that_is_not_finite_is_left_to_core_step():
    params = _daemon_params(None)
    state = core.initial_state(params, np.array([[0.0, 0.0, -1.0]]))
    state = replace(state, z3=np.array([[math.nan, 0.0, 0.0]]))
    reference = core.Reference(state.z1, np.zeros(1), np.zeros((1, 3)), np.zeros((1, 3)))
    measurement = core.Measurement(state.z1, np.ones(1, bool), np.zeros((1, 3)))
    assert one.step(params, one.gains(params), state, reference, measurement) is None
