"""Reference shaping for flights: along the path for straight pieces, per axis for curves."""

import math

import numpy as np
import pytest

from madrc_offboard.control.tracking_differentiator import td_step
from madrc_offboard.mission import Hold, Ramp, Sine, Step, Waypoints
from madrc_offboard.reference import Shaper

H = 0.02
START = np.array([0.0, 0.0, -1.0])


def _shaper(r0_h=2.0, r0_v=1.0):
    return Shaper(START, 0.0, r0_h, r0_v, H, math.radians(45))


def _fly(shaper, ticks):
    return [shaper.step() for _ in range(ticks)]


def _cross_track(points, a, b):
    u = (b - a) / np.linalg.norm(b - a)
    rel = np.asarray(points) - a
    return np.linalg.norm(rel - (rel @ u)[:, None] * u, axis=1)


@pytest.mark.parametrize("segment", [Ramp((1.0, 1.0, -2.0), 1.0), Step((1.0, 1.0, -2.0))])
def test_a_diagonal_stays_straight_and_arrives_at_rest(segment):
    shaper = _shaper()
    shaper.fly((segment,))
    out = _fly(shaper, 400)
    points = np.array([o.position_ned_m for o in out])
    end = np.array(segment.to_ned_m)
    assert _cross_track(points, START, end).max() < 1e-12
    np.testing.assert_allclose(points[-1], end, atol=1e-9)
    assert shaper.idle and np.all(out[-1].velocity_ned_m_s == 0)
    # the bound along the line respects each axis: |a_h| ≤ 2, |a_v| ≤ 1
    accels = np.array([o.accel_ned_m_s2 for o in out])
    assert np.hypot(accels[:, 0], accels[:, 1]).max() <= 2.0 + 1e-9
    assert np.abs(accels[:, 2]).max() <= 1.0 + 1e-9


def test_shaping_each_axis_on_its_own_would_bend_the_diagonal():
    """Why the path is shaped as a whole: the axis-wise TD (the core's) leaves the line."""
    r0 = np.array([2.0, 2.0, 1.0])
    end = np.array([1.0, 1.0, -2.0])
    position, velocity = START.copy(), np.zeros(3)
    points = []
    for _ in range(400):
        position, velocity, _ = td_step(position, velocity, end, r0, H)
        points.append(position)
    assert _cross_track(points, START, end).max() > 0.05


def test_waypoints_visit_every_point():
    shaper = _shaper()
    points = ((1.0, 0.0, -1.0), (1.0, 1.0, -1.0), (0.0, 1.0, -1.5))
    shaper.fly((Waypoints(points, 0.5),))
    out = np.array([o.position_ned_m for o in _fly(shaper, 1500)])
    for p in points:
        assert np.linalg.norm(out - np.array(p), axis=1).min() < 1e-9
    assert shaper.idle


def test_sine_follows_and_returns():
    shaper = _shaper()
    segment = Sine(axis=1, amplitude_m=1.0, omega_rad_s=1.0, periods=1.0)
    shaper.fly((segment, Hold(0.5)))
    out = _fly(shaper, int(8 / H))
    east = np.array([o.position_ned_m[1] for o in out])
    assert east.max() == pytest.approx(1.0, abs=0.05) and east.min() == pytest.approx(
        -1.0, abs=0.05
    )
    assert abs(east[-1]) < 1e-6 and shaper.idle


def test_stop_brakes_along_the_path_without_coming_back():
    shaper = _shaper()
    shaper.fly((Ramp((10.0, 0.0, -1.0), 2.0),))
    moving = _fly(shaper, 150)[-1]
    shaper.stop()
    out = _fly(shaper, 200)
    north = np.array([o.position_ned_m[0] for o in out])
    assert np.all(np.diff(north) >= -1e-12)  # never reverses
    speed = moving.velocity_ned_m_s[0]
    braking = speed * speed / (2 * 2.0) + 0.5 * H * speed  # discrete fhan: half a step more
    assert north[-1] == pytest.approx(moving.position_ned_m[0] + braking, abs=1e-6)
    assert shaper.idle and out[-1].velocity_ned_m_s[0] == 0.0


def test_heading_changes_at_the_configured_rate():
    shaper = _shaper()
    shaper.fly((Hold(3.0, yaw_deg=90.0),))
    yaws = [o.yaw_rad for o in _fly(shaper, 150)]
    assert max(np.diff(yaws)) <= math.radians(45) * H + 1e-12
    assert yaws[-1] == pytest.approx(math.radians(90))


def test_the_core_treats_a_shaped_reference_as_its_own_td():
    """North ramp: path shaping and the core's axis TD coincide, so the core must command
    exactly the same whether it shapes the raw reference or is given it shaped."""
    from madrc_offboard.config import controller_params, load_config
    from madrc_offboard.control import core

    params = controller_params(load_config(None))
    shaper = Shaper(START, 0.0, float(params.td_r0_m_s2[0]), float(params.td_r0_m_s2[2]), H, 1.0)
    shaper.fly((Ramp((1.0, 0.0, -1.0), 1.0),))
    raw_state = shaped_state = core.initial_state(params, START[None, :])
    measurement = core.Measurement(START[None, :], np.ones(1, bool))
    for k in range(100):
        shaped = shaper.step()
        raw = core.Reference(np.array([[min(k * H + H, 1.0), 0.0, -1.0]]), np.zeros(1))
        raw_state, raw_cmd, _ = core.step(params, raw_state, raw, measurement)
        given = core.Reference(
            shaped.position_ned_m[None],
            np.zeros(1),
            shaped.velocity_ned_m_s[None],
            shaped.accel_ned_m_s2[None],
        )
        shaped_state, shaped_cmd, _ = core.step(params, shaped_state, given, measurement)
        np.testing.assert_allclose(shaped_cmd.quaternion, raw_cmd.quaternion, atol=1e-12)
