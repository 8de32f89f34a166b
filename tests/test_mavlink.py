"""The wire-level helpers of madrc_offboard/mavlink.py: mode names, setpoint quaternions, tilt."""

import math

import numpy as np
import pytest
from pymavlink.quaternion import QuaternionBase

from madrc_offboard import vehicle
from madrc_offboard.mavlink import (
    MODE_NAMES_ARDUPILOT,
    MODE_NAMES_PX4,
    euler_from_mavlink_quaternion,
    limit_tilt,
    mode_name,
    px4_custom_mode,
)


def test_euler_from_quaternion_matches_pymavlink(rng):
    # pitch inside ±90°, where ZYX Euler angles are unique
    for roll, pitch, yaw in rng.uniform(
        (-math.pi, -1.5, -math.pi), (math.pi, 1.5, math.pi), (200, 3)
    ):
        q = QuaternionBase([roll, pitch, yaw]).q
        ours = euler_from_mavlink_quaternion(*q)
        np.testing.assert_allclose(ours, QuaternionBase(list(q)).euler, atol=1e-12)
        np.testing.assert_allclose(ours, (roll, pitch, yaw), atol=1e-12)


def test_euler_from_quaternion_takes_any_scale(rng):
    """A setpoint's q need not be normalised: the angles of q and of k·q are the same."""
    for q in rng.normal(size=(50, 4)):
        unit = euler_from_mavlink_quaternion(*(q / np.linalg.norm(q)))
        np.testing.assert_allclose(euler_from_mavlink_quaternion(*(3.7 * q)), unit, atol=1e-12)
        np.testing.assert_allclose(euler_from_mavlink_quaternion(*(-q)), unit, atol=1e-12)


def test_mode_names_match_the_vehicles():
    """mode_name is vehicle.mode_name's table, for every main and sub mode and beyond."""
    px4 = [px4_custom_mode(main, sub) for main in range(12) for sub in range(10)]
    px4 += [mode | 0x1234 for mode in px4[:30]]  # low bits are not the mode's
    for custom_mode in px4:
        assert mode_name("px4", custom_mode) == vehicle.mode_name("px4", custom_mode)
    for flavour in ("ardupilot", None):
        for custom_mode in range(30):
            assert mode_name(flavour, custom_mode) == vehicle.mode_name(flavour, custom_mode)
    assert mode_name("px4", None) is None
    assert MODE_NAMES_PX4[px4_custom_mode(6)] == "OFFBOARD"
    assert MODE_NAMES_ARDUPILOT[20] == "GUIDED_NOGPS"
    assert mode_name("px4", px4_custom_mode(4, 9)) == "AUTO.9"
    assert mode_name("ardupilot", 99) == "mode 99"


@pytest.mark.parametrize("tilt_max_deg", [10.0, 30.0, 45.0])
def test_limit_tilt_cuts_at_the_cone_and_keeps_the_azimuth(rng, tilt_max_deg):
    tilt_max = math.radians(tilt_max_deg)
    for roll, pitch in rng.uniform(-1.2, 1.2, (100, 2)):
        limited = limit_tilt(roll, pitch, tilt_max)
        tilt = math.acos(math.cos(roll) * math.cos(pitch))
        if tilt <= tilt_max:
            assert limited == (roll, pitch)
            continue
        got = math.acos(math.cos(limited[0]) * math.cos(limited[1]))
        assert got == pytest.approx(tilt_max, abs=1e-12)
        # the thrust axis' horizontal direction (forward −cφ·sθ, right sφ) is kept
        wanted = (-math.cos(roll) * math.sin(pitch), math.sin(roll))
        turned = (-math.cos(limited[0]) * math.sin(limited[1]), math.sin(limited[0]))
        assert math.atan2(turned[1], turned[0]) == pytest.approx(
            math.atan2(wanted[1], wanted[0]), abs=1e-12
        )
