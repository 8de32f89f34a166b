"""The emulator as the controller's test oracle: its physics derived on its own.

sim_bridge's plant and autopilot share no code with ``madrc_offboard.control``, so
an emulated flight can catch a frame, sign or thrust-map error in the controller.
Here: the plant against cases worked out from first principles (which way a
tilted thrust axis points), the two derivations against each other to 1e-9, and
the import graph that keeps them apart.
"""

import json
import math
import subprocess
import sys

import numpy as np
import pytest
from pymavlink.quaternion import QuaternionBase

from madrc_offboard.control.attitude import (
    actuator_acceleration,
    invert_acceleration,
    quaternion_from_euler,
)
from madrc_offboard.control.thrust_map import (
    ThrustCurve,
    mavlink_thrust_from_total,
    total_from_mavlink_thrust,
)
from sim_bridge import plant
from sim_bridge.autopilot import Autopilot, _quaternion
from sim_bridge.scenario import Scenario, plant_params

G = 9.81
H = 0.02


def _accelerations(params, roll, pitch, yaw, thrust):
    """The plant's acceleration (N, 3) at a held attitude and thrust, from one step.

    Every history slot and the attitude itself already hold the command, so the
    attitude loop keeps it and the delays change nothing: the period's velocity
    change over H is the acceleration (semi-implicit Euler, constant a).
    """
    n = params.vehicles
    roll, pitch, yaw, thrust = (
        np.broadcast_to(x, (n,)).astype(float) for x in (roll, pitch, yaw, thrust)
    )
    command = np.stack((roll, pitch, yaw, thrust), axis=-1)
    state = plant.PlantState(
        time_s=0.0,
        position_ned_m=np.tile([0.0, 0.0, -100.0], (n, 1)),
        velocity_ned_m_s=np.zeros((n, 3)),
        attitude_rad=command[:, :3].copy(),
        history=np.repeat(command[:, None, :], params.history_length, axis=1),
        armed=np.ones(n, bool),
    )
    step = plant.PlantCommand(roll, pitch, yaw, thrust, np.ones(n, bool))
    return plant.step(params, state, step).velocity_ned_m_s / H


def _quiet(**kw):
    return plant.PlantParams(position_noise_m=0.0, attitude_noise_rad=0.0, **kw)


# Each case: (roll, pitch, yaw) and the body's down axis in NED worked out by hand;
# the thrust f·g points along minus that axis.
S, C = math.sin(0.3), math.cos(0.3)
CASES = {
    # level: down is down, at any heading
    "level": ((0.0, 0.0, 0.0), (0.0, 0.0, 1.0)),
    "level, heading 130°": ((0.0, 0.0, math.radians(130.0)), (0.0, 0.0, 1.0)),
    # nose up: the belly faces forward-down, the thrust tilts back (towards −north)
    "pitch up, heading 0": ((0.0, 0.3, 0.0), (S, 0.0, C)),
    # nose down: the thrust tilts forward
    "pitch down, heading 0": ((0.0, -0.3, 0.0), (-S, 0.0, C)),
    # right wing down: the belly faces left (west), the thrust pushes right (east)
    "roll right, heading 0": ((0.3, 0.0, 0.0), (0.0, -S, C)),
    # facing east, right is south: rolling right pushes towards −north
    "roll right, heading 90°": ((0.3, 0.0, math.pi / 2), (S, 0.0, C)),
    # facing east, nose up pushes back, towards −east
    "pitch up, heading 90°": ((0.0, 0.3, math.pi / 2), (0.0, S, C)),
    # facing south, nose up pushes north
    "pitch up, heading 180°": ((0.0, 0.3, math.pi), (-S, 0.0, C)),
    # on its right side: the belly faces west, all thrust east, none up
    "roll 90°": ((math.pi / 2, 0.0, 0.0), (0.0, -1.0, 0.0)),
    # nose straight up: the belly faces north, all thrust south
    "pitch 90°": ((0.0, math.pi / 2, 0.0), (1.0, 0.0, 0.0)),
    # upside down: the thrust pulls down
    "inverted": ((math.pi, 0.0, 0.0), (0.0, 0.0, -1.0)),
}


@pytest.mark.parametrize("case", CASES)
def test_thrust_axis_from_first_principles(case):
    """a = g·e_D − f·(body down axis): the hand-worked cases, through the whole step."""
    (roll, pitch, yaw), down_axis = CASES[case]
    params = _quiet()
    hover = params.hover_thrust()  # f = g
    got = _accelerations(params, roll, pitch, yaw, hover)[0]
    expected = np.array([0.0, 0.0, G]) - G * np.array(down_axis)
    np.testing.assert_allclose(got, expected, atol=1e-9)


def test_the_noses_direction_is_heading_and_elevation():
    """Body forward in NED is (cθ·cψ, cθ·sψ, −sθ): ψ its azimuth from north, θ its
    elevation (nose up is towards −down), whatever the roll."""
    rng = np.random.default_rng(3)
    roll, pitch, yaw = rng.uniform(-math.pi, math.pi, (3, 500))
    forward = plant.ned_from_body(np.array([1.0, 0.0, 0.0]), roll, pitch, yaw)
    expected = np.stack(
        (np.cos(pitch) * np.cos(yaw), np.cos(pitch) * np.sin(yaw), -np.sin(pitch)), axis=-1
    )
    np.testing.assert_allclose(forward, expected, atol=1e-12)


def test_rotation_is_pymavlinks_dcm():
    """A third derivation: pymavlink's direction cosine matrix (body → NED) of the same
    ZYX angles."""
    rng = np.random.default_rng(5)
    for roll, pitch, yaw in rng.uniform(-math.pi, math.pi, (100, 3)):
        columns = plant.ned_from_body(np.eye(3), roll, pitch, yaw).T
        np.testing.assert_allclose(columns, QuaternionBase([roll, pitch, yaw]).dcm, atol=1e-12)


def test_rotation_is_proper_and_undone_by_its_transpose():
    rng = np.random.default_rng(4)
    roll, pitch, yaw = (a[:, None] for a in rng.uniform(-math.pi, math.pi, (3, 200)))
    axes = plant.ned_from_body(np.eye(3), roll, pitch, yaw)  # rows: body x, y, z in NED
    np.testing.assert_allclose(
        axes @ axes.transpose(0, 2, 1), np.broadcast_to(np.eye(3), (200, 3, 3)), atol=1e-12
    )
    np.testing.assert_allclose(np.linalg.det(axes), 1.0, atol=1e-12)  # right-handed: FRD
    np.testing.assert_allclose(np.cross(axes[:, 0], axes[:, 1]), axes[:, 2], atol=1e-12)
    back = plant.body_from_ned(axes, roll, pitch, yaw)
    np.testing.assert_allclose(back, np.broadcast_to(np.eye(3), (200, 3, 3)), atol=1e-12)


@pytest.mark.parametrize(("mass", "scale"), [(0.69, 1.0), (0.9, 1.3), (0.5, 0.8)])
def test_level_hover_thrust_balances_gravity(mass, scale):
    """hover_thrust: thrust_scale·4·(a·Tc² + b·Tc + c) = m·g at Tc = 2·thrust, and a = 0."""
    params = _quiet(mass_kg=mass, thrust_scale=scale)
    thrust = float(params.hover_thrust()[0])
    tc = 2.0 * thrust
    assert scale * 4.0 * (1.4634 * tc * tc + 0.6537 * tc + 0.1047) == pytest.approx(
        mass * G, rel=1e-12
    )
    np.testing.assert_allclose(_accelerations(params, 0.0, 0.0, 0.7, thrust), 0.0, atol=1e-12)


def test_rotor_curve_is_fig_11():
    rotors = plant.RotorCurve()
    np.testing.assert_allclose(
        rotors.total_thrust_n(np.array([-0.5, 0.0, 0.5, 1.0, 1.5])),
        4.0
        * np.array(
            [
                0.1047,
                0.1047,
                1.4634 + 0.6537 + 0.1047,
                4 * 1.4634 + 2 * 0.6537 + 0.1047,
                4 * 1.4634 + 2 * 0.6537 + 0.1047,
            ]
        ),
        rtol=1e-12,
    )
    thrust = np.linspace(0.0, 1.0, 101)
    np.testing.assert_allclose(
        rotors.mavlink_thrust(rotors.total_thrust_n(thrust)), thrust, atol=1e-12
    )
    # below the idle thrust the rotors give their least, above their most
    assert rotors.mavlink_thrust(np.array([0.0, 0.3, 100.0])).tolist() == [0.0, 0.0, 1.0]
    with pytest.raises(ValueError, match="rotor curve"):
        plant.RotorCurve(a_n=0.0)
    with pytest.raises(ValueError, match="rotor_count"):
        plant.RotorCurve(rotor_count=0)


def test_a_configured_curve_is_read_as_numbers():
    """The study hands the plant its configuration's curve; the plant keeps the numbers."""
    params = plant.PlantParams(thrust_curve=ThrustCurve(a_n=2.0, c_n=0.2, rotor_count=6))
    assert params.rotors == plant.RotorCurve(a_n=2.0, c_n=0.2, rotor_count=6)


def test_plant_and_controller_derivations_agree():
    """The oracle: the plant's rigid body and rotors against the controller's DESIGN.md
    equations and Eq. 32 map, over random attitudes, thrusts, masses and scales."""
    rng = np.random.default_rng(11)
    n = 300
    roll, pitch, yaw = rng.uniform(-math.pi, math.pi, (3, n))
    thrust = rng.uniform(0.0, 1.0, n)
    mass, scale = rng.uniform(0.3, 2.0, n), rng.uniform(0.5, 1.5, n)
    params = _quiet(vehicles=n, mass_kg=mass, thrust_scale=scale)
    got = _accelerations(params, roll, pitch, yaw, thrust)
    specific = scale * total_from_mavlink_thrust(thrust, ThrustCurve()) / mass
    np.testing.assert_allclose(got, actuator_acceleration(roll, pitch, yaw, specific, G), atol=1e-9)
    np.testing.assert_allclose(
        params.hover_thrust(), mavlink_thrust_from_total(mass * G / scale, ThrustCurve()), atol=1e-9
    )


def test_zero_drift_tilts_the_thrust_like_the_attitude():
    rng = np.random.default_rng(12)
    n = 50
    drift = rng.uniform(-0.1, 0.1, (n, 2))
    roll, pitch, yaw = rng.uniform(-0.5, 0.5, (3, n))
    params = _quiet(vehicles=n, attitude_zero_drift_rad=drift)
    got = _accelerations(params, roll, pitch, yaw, params.hover_thrust())
    expected = actuator_acceleration(roll + drift[:, 0], pitch + drift[:, 1], yaw, G, G)
    np.testing.assert_allclose(got, expected, atol=1e-9)


def test_autopilot_quaternion_agrees_with_the_controllers():
    rng = np.random.default_rng(13)
    for roll, pitch, yaw in rng.uniform(-math.pi, math.pi, (200, 3)):
        ours = _quaternion(np.array([roll, pitch, yaw]))
        np.testing.assert_allclose(ours, quaternion_from_euler(roll, pitch, yaw), atol=1e-12)


def test_autopilot_inversion_agrees_with_the_controllers():
    """The autopilot's own hold/land inversion against Eq. 5 exact and limited, also
    where the tilt cone and the thrust range cut the demand."""
    scenario = Scenario()
    pilot = Autopilot(scenario, plant_params(scenario))
    rng = np.random.default_rng(14)
    for _ in range(300):
        accel = rng.normal(0.0, 8.0, 3)
        pilot.hold_yaw_rad = float(rng.uniform(-math.pi, math.pi))
        roll, pitch, specific = pilot._attitude_for(accel)
        want = invert_acceleration(accel, pilot.hold_yaw_rad, G, pilot.tilt_max_rad, 1.0, 3.0 * G)
        np.testing.assert_allclose((roll, pitch, specific), [float(w) for w in want[:3]], atol=1e-9)


def test_the_emulator_does_not_import_the_controller():
    """An oracle that imported the controller's functions would share its errors."""
    code = (
        "import json, sys\n"
        "import sim_bridge.plant, sim_bridge.autopilot, sim_bridge.scenario, sim_bridge.emulator\n"
        "print(json.dumps(sorted(m for m in sys.modules if m.startswith('madrc_offboard'))))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    loaded = json.loads(out.stdout)
    assert "madrc_offboard.mavlink" in loaded  # the wire-level helpers are allowed
    assert not [
        m
        for m in loaded
        if m == "madrc_offboard.control" or m.startswith("madrc_offboard.control.")
    ]
