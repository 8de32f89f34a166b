"""Eq. 5 in NED/FRD, limits, and the quaternion sent in SET_ATTITUDE_TARGET."""

import math

import numpy as np
import pytest
from pymavlink.quaternion import QuaternionBase

from madrc_offboard.control.attitude import (
    actuator_acceleration,
    euler_from_quaternion,
    invert_acceleration,
    quaternion_from_euler,
    tilt_rad,
)

G = 9.81


def test_quaternion_matches_pymavlink(rng):
    for roll, pitch, yaw in rng.uniform(-1.2, 1.2, (50, 3)):
        ours = quaternion_from_euler(np.array(roll), np.array(pitch), np.array(yaw))
        np.testing.assert_allclose(ours, QuaternionBase([roll, pitch, yaw]).q, atol=1e-12)


def test_quaternion_thrust_axis_gives_design_md_accelerations(rng):
    """q rotates NED onto FRD: body −z mapped into NED, times U1/m, plus g, is DESIGN.md's a."""
    for roll, pitch, yaw in rng.uniform(-0.8, 0.8, (50, 3)):
        q = quaternion_from_euler(np.array(roll), np.array(pitch), np.array(yaw))
        dcm = np.array(QuaternionBase(list(q)).dcm)  # body → NED
        thrust = 11.0
        expected = np.array([0.0, 0.0, G]) + dcm @ np.array([0.0, 0.0, -thrust])
        got = actuator_acceleration(
            np.array(roll), np.array(pitch), np.array(yaw), np.array(thrust), G
        )
        np.testing.assert_allclose(got, expected, atol=1e-12)


def test_euler_round_trip(rng):
    angles = rng.uniform(-1.2, 1.2, (100, 3))
    q = quaternion_from_euler(angles[:, 0], angles[:, 1], angles[:, 2])
    np.testing.assert_allclose(np.stack(euler_from_quaternion(q), axis=1), angles, atol=1e-12)


@pytest.mark.parametrize("yaw_deg", [0.0, 90.0, 225.0])
def test_ned_signs(yaw_deg):
    """Pitch up accelerates backwards (−forward), roll right to the right, at any heading."""
    yaw = math.radians(yaw_deg)
    forward = np.array([math.cos(yaw), math.sin(yaw)])
    right = np.array([-math.sin(yaw), math.cos(yaw)])
    pitch_up = actuator_acceleration(np.array(0.0), np.array(0.1), np.array(yaw), np.array(G), G)
    roll_right = actuator_acceleration(np.array(0.1), np.array(0.0), np.array(yaw), np.array(G), G)
    assert pitch_up[:2] @ forward < -0.9 and abs(pitch_up[:2] @ right) < 1e-12
    assert roll_right[:2] @ right > 0.9 and abs(roll_right[:2] @ forward) < 1e-12


@pytest.mark.parametrize("yaw_deg", [0.0, 30.0, 90.0, 225.0])
def test_inversion_linearises_to_eq5(yaw_deg):
    """[θ*, φ*] = −(1/f)·G(ψ)·[a_N, a_E] near hover (Eq. 5 in NED)."""
    yaw = math.radians(yaw_deg)
    desired = np.array([0.02, -0.015, 0.0])
    roll, pitch, thrust, _ = invert_acceleration(desired, np.array(yaw), G, 0.5, 1.0, 30.0)
    g_matrix = np.array([[math.cos(yaw), math.sin(yaw)], [math.sin(yaw), -math.cos(yaw)]])
    eq5 = -(1.0 / G) * g_matrix @ desired[:2]
    np.testing.assert_allclose([float(pitch), float(roll)], eq5, rtol=1e-4, atol=1e-9)
    assert float(thrust) == pytest.approx(G, rel=1e-4)


def test_inversion_round_trip(rng):
    desired = rng.uniform(-3.0, 3.0, (200, 3))
    yaw = rng.uniform(-3.1, 3.1, 200)
    roll, pitch, thrust, commanded = invert_acceleration(desired, yaw, G, math.radians(60), 0.5, 40)
    np.testing.assert_allclose(commanded, desired, atol=1e-12)
    np.testing.assert_allclose(
        actuator_acceleration(roll, pitch, yaw, thrust, G), desired, atol=1e-12
    )


def test_tilt_limit_keeps_the_direction_and_vertical_priority():
    desired = np.array([[30.0, 40.0, -1.0]])  # far beyond a 30° cone
    roll, pitch, _, commanded = invert_acceleration(
        desired, np.array([0.3]), G, math.radians(30), 1.0, 30.0
    )
    assert float(tilt_rad(roll, pitch)[0]) == pytest.approx(math.radians(30))
    horizontal = commanded[0, :2]
    np.testing.assert_allclose(horizontal / np.linalg.norm(horizontal), [0.6, 0.8], atol=1e-12)
    assert commanded[0, 2] == pytest.approx(-1.0)  # the vertical demand is met


def test_thrust_limit_clips_the_vertical_demand():
    _, _, thrust, commanded = invert_acceleration(
        np.array([[0.0, 0.0, -50.0]]), np.array([0.0]), G, 0.5, 2.0, 20.0
    )
    assert float(thrust[0]) == pytest.approx(20.0)
    assert commanded[0, 2] == pytest.approx(G - 20.0)
