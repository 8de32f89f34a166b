"""Over the wire: the attitude loop is Eq. 6 (T = 0.08 s, τ = 0.12 s), and NED/FRD signs hold."""

import math

import numpy as np
import pytest
from mavclient import ScriptedClient, altitude_hold, emulator

from madrc_offboard.mavlink import mavlink

QUIET = ("--noise-position", "0", "--noise-attitude", "0")


def _take_off(c: ScriptedClient, yaw: float = 0.0, down_m: float = -5.0) -> None:
    c.wait(lambda: c.heartbeat() is not None, 10)
    for message_id in (mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, mavlink.MAVLINK_MSG_ID_ATTITUDE):
        c.set_rate(message_id, 50)
    c.controller = lambda p, v, t: (0.0, 0.0, yaw, 0.0)
    c.fly_for(1.5)
    c.command(mavlink.MAV_CMD_DO_SET_MODE, 1, 6)
    c.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    hold = altitude_hold(down_m)
    c.controller = lambda p, v, t: (0.0, 0.0, yaw, hold(p, v, t)[3])
    c.fly_for(6.0)


def _fit_first_order_delay(times, values, step):
    """Least-squares (T, τ) of step·(1 − e^(−(t−τ)/T)) for t > τ, by grid search."""
    best = (math.inf, 0.0, 0.0)
    for delay in np.arange(0.06, 0.20, 0.002):
        for constant in np.arange(0.04, 0.16, 0.001):
            model = np.where(times > delay, step * (1 - np.exp(-(times - delay) / constant)), 0.0)
            error = float(np.sum((model - values) ** 2))
            best = min(best, (error, constant, delay))
    return best[1], best[2]


def test_attitude_step_response_fits_eq6(client):
    c = client
    with emulator(c.port, "--lockstep", *QUIET):
        _take_off(c)
        hold = altitude_hold(-5.0)
        step = 0.1
        sent_at = []

        def pitch_step(p, v, t):
            # the first setpoint with the step answers the state of time t: it acts from t
            sent_at.append(t)
            return 0.0, step, 0.0, hold(p, v, t)[3]

        c.controller = pitch_step
        samples = []
        c.fly_for(0.8)
        for message in c.received:
            if message.get_type() == "ATTITUDE" and message.time_boot_ms / 1000.0 >= sent_at[0]:
                samples.append((message.time_boot_ms / 1000.0 - sent_at[0], message.pitch))
    times, pitch = np.array(samples).T
    constant, delay = _fit_first_order_delay(times, pitch, step)
    assert constant == pytest.approx(0.08, rel=0.10), (constant, delay)
    assert delay == pytest.approx(0.12, rel=0.10), (constant, delay)


@pytest.mark.parametrize("heading_deg", [0.0, 90.0, 225.0])
def test_pitch_up_goes_backwards_roll_right_goes_right(client, heading_deg):
    c = client
    yaw = math.radians(heading_deg)
    forward = np.array([math.cos(yaw), math.sin(yaw)])
    right = np.array([-math.sin(yaw), math.cos(yaw)])
    with emulator(c.port, "--lockstep", "--yaw-deg", str(heading_deg), *QUIET):
        _take_off(c, yaw)
        hold = altitude_hold(-5.0)
        for roll, pitch, axis, sign in ((0.0, 0.1, forward, -1.0), (0.1, 0.0, right, 1.0)):
            c.controller = lambda p, v, t: (0.0, 0.0, yaw, hold(p, v, t)[3])
            c.fly_for(3.0)
            before = np.array(c.velocity[:2])
            c.controller = lambda p, v, t, r=roll, q=pitch: (
                r,
                q,
                yaw,
                hold(p, v, t)[3] / math.cos(0.1),
            )
            c.fly_for(0.8)
            change = np.array(c.velocity[:2]) - before
            assert sign * change @ axis > 0.3, (heading_deg, roll, pitch, change)
            assert abs(change @ np.array([-axis[1], axis[0]])) < 0.05 * abs(change @ axis)
