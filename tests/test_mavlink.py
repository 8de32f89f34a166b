"""The wire-level helpers of madrc_offboard/mavlink.py: mode names, setpoint quaternions, tilt."""

import math

import numpy as np
import pytest
from pymavlink.quaternion import QuaternionBase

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


def test_mode_names_of_both_autopilots():
    """The one table the service's status and the emulator share: PX4's main and sub modes
    (the custom_mode's low bits are not the mode's), ArduCopter's numbers, and a name for
    whatever is not in them."""
    expected_px4 = {
        (1, 0): "MANUAL",
        (2, 0): "ALTCTL",
        (3, 0): "POSCTL",
        (4, 2): "AUTO.TAKEOFF",
        (4, 3): "AUTO.LOITER",
        (4, 4): "AUTO.MISSION",
        (4, 5): "AUTO.RTL",
        (4, 6): "AUTO.LAND",
        (6, 0): "OFFBOARD",
        (7, 0): "STABILIZED",
    }
    for (main, sub), name in expected_px4.items():
        assert mode_name("px4", px4_custom_mode(main, sub)) == name
        assert mode_name("px4", px4_custom_mode(main, sub) | 0x1234) == name
    expected_ardupilot = {0: "STABILIZE", 2: "ALT_HOLD", 4: "GUIDED", 5: "LOITER", 6: "RTL"}
    expected_ardupilot |= {9: "LAND", 20: "GUIDED_NOGPS"}
    for custom_mode, name in expected_ardupilot.items():
        assert mode_name("ardupilot", custom_mode) == name
        assert mode_name(None, custom_mode) == name  # not yet known: ArduPilot's numbers
    assert mode_name("px4", None) is None
    assert MODE_NAMES_PX4[px4_custom_mode(6)] == "OFFBOARD"
    assert MODE_NAMES_ARDUPILOT[20] == "GUIDED_NOGPS"
    assert mode_name("px4", px4_custom_mode(4, 9)) == "AUTO.9"
    assert mode_name("px4", px4_custom_mode(9)) == "main 9"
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
