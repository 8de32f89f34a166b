"""core.step's excitation (issue 8's identification flight): added inside the core, before
the limits and the command histories."""

import dataclasses
import math
from dataclasses import replace

import numpy as np
import pytest

from madrc_offboard.control import core
from madrc_offboard.control.attitude import tilt_rad
from sim_bridge import plant

H = 0.02
START = np.array([[0.0, 0.0, -1.0]])


def _states_equal(a: core.ControllerState, b: core.ControllerState) -> bool:
    for f in dataclasses.fields(a):
        x, y = getattr(a, f.name), getattr(b, f.name)
        if dataclasses.is_dataclass(x):
            if not all(
                np.array_equal(getattr(x, g.name), getattr(y, g.name))
                for g in dataclasses.fields(x)
            ):
                return False
        elif not np.array_equal(x, y):
            return False
    return True


def _zero(vehicles: int = 1) -> core.Excitation:
    return core.Excitation(np.zeros(vehicles), np.zeros(vehicles), np.zeros(vehicles))


@pytest.mark.parametrize("law", ["madrc", "dob_pp"])
def test_zero_excitation_is_bit_identical_to_none(default_params, law):
    """A 3 m step saturates the tilt on the way: the limited path is covered too."""
    params = replace(default_params, law=law)
    rng = np.random.default_rng(7)
    without = with_zero = core.initial_state(params, START, yaw_rad=0.4)
    reference = core.Reference(np.array([[3.0, -1.0, -1.5]]), np.array([0.4]))
    saturated = 0
    for _ in range(150):
        measurement = core.Measurement(
            START + rng.normal(0.0, 0.005, (1, 3)),
            np.ones(1, bool),
            rng.normal(0.0, 0.02, (1, 3)),
        )
        without, command, telemetry = core.step(params, without, reference, measurement)
        with_zero, command_zero, telemetry_zero = core.step(
            params, with_zero, reference, measurement, _zero()
        )
        assert _states_equal(without, with_zero)
        for f in dataclasses.fields(command):
            assert np.array_equal(getattr(command, f.name), getattr(command_zero, f.name))
        for f in dataclasses.fields(telemetry):
            assert np.array_equal(getattr(telemetry, f.name), getattr(telemetry_zero, f.name))
        saturated += bool(
            tilt_rad(command.roll_rad, command.pitch_rad)[0] > params.tilt_max_rad - 1e-6
        )
    assert saturated > 10


def test_the_sent_command_and_the_history_carry_the_offsets(default_params):
    params = default_params
    state = core.initial_state(params, START, yaw_rad=-1.0)
    reference = core.Reference(np.array([[0.2, 0.1, -1.1]]), np.array([-1.0]))
    measurement = core.Measurement(START, np.ones(1, bool), np.array([[0.0, 0.0, -1.0]]))
    _, base, _ = core.step(params, state, reference, measurement)
    offsets = core.Excitation(np.array([0.05]), np.array([-0.07]), np.array([0.6]))
    excited_state, excited, _ = core.step(params, state, reference, measurement, offsets)
    assert excited.roll_rad[0] == pytest.approx(base.roll_rad[0] + 0.05, abs=1e-12)
    assert excited.pitch_rad[0] == pytest.approx(base.pitch_rad[0] - 0.07, abs=1e-12)
    assert excited.specific_thrust_m_s2[0] == pytest.approx(
        base.specific_thrust_m_s2[0] + 0.6, abs=1e-12
    )
    expected_thrust = params.thrust_model.mavlink_thrust(excited.specific_thrust_m_s2)
    assert excited.thrust[0] == pytest.approx(float(expected_thrust[0]), abs=1e-12)
    assert excited.thrust[0] > base.thrust[0]
    # what the predictor and the ESO roll out next tick is the excited command
    np.testing.assert_array_equal(
        excited_state.history[0, 0],
        [excited.roll_rad[0], excited.pitch_rad[0], -1.0, excited.specific_thrust_m_s2[0]],
    )


def test_offsets_stay_inside_the_tilt_and_thrust_limits(default_params):
    params = default_params
    state = core.initial_state(params, START)
    reference = core.Reference(np.array([[5.0, 0.0, -1.0]]), np.zeros(1))  # saturates
    measurement = core.Measurement(START, np.ones(1, bool), np.zeros((1, 3)))
    offsets = core.Excitation(np.array([0.3]), np.array([-0.3]), np.array([50.0]))
    _, command, _ = core.step(params, state, reference, measurement, offsets)
    assert tilt_rad(command.roll_rad, command.pitch_rad)[0] <= params.tilt_max_rad + 1e-9
    assert command.thrust[0] <= params.thrust_max + 1e-12
    assert command.specific_thrust_m_s2[0] == pytest.approx(params.specific_thrust_range_m_s2[1])


def test_a_roll_doublet_on_the_conservative_loop_moves_the_vehicle_but_keeps_it_in_the_box(
    default_params,
):
    """±4° for 0.8 s each, from a hover on the paper's plant, noise-free: the loop at the
    conservative gains lets it move (the fit sees the response), and brings it back."""
    params = core.conservative(default_params)
    plant_params = plant.PlantParams(vehicles=1, position_noise_m=0.0, attitude_noise_rad=0.0)
    plant_state = plant.initial_state(plant_params, START, 0.0)
    state = core.initial_state(params, START)
    reference = core.Reference(START, np.zeros(1))
    step = math.radians(4.0)
    east = []
    for k in range(300):
        t = k * H
        roll = step if 1.0 <= t < 1.8 else (-step if 1.8 <= t < 2.6 else 0.0)
        report = plant.observe(plant_params, plant_state, np.zeros((1, 3)))
        state, command, _ = core.step(
            params,
            state,
            reference,
            core.Measurement(report.position_ned_m, np.ones(1, bool), report.attitude_rad),
            core.Excitation(np.array([roll]), np.zeros(1), np.zeros(1)),
        )
        plant_state = plant.step(
            plant_params,
            plant_state,
            plant.PlantCommand(
                command.roll_rad,
                command.pitch_rad,
                command.yaw_rad,
                command.thrust,
                np.ones(1, bool),
            ),
            None,
        )
        east.append(float(plant_state.position_ned_m[0, 1]))
    east = np.array(east)
    print(f"largest east displacement {np.abs(east).max():.3f} m, at the end {east[-1]:.4f} m")
    assert 0.03 < np.abs(east).max() < 0.35  # measurable, inside the pause threshold
    assert east[np.argmax(np.abs(east))] > 0  # +roll first: towards east at heading 0
    assert abs(east[-1]) < 0.01  # back on the hover point 3.4 s after the doublet
