"""One owner of κ, the thrust map and the hover thrust (``ThrustModel``, ``core.hover_thrust``):
the shell's level hold must use the thrust the core has learnt, not a second estimate."""

import dataclasses

import numpy as np
import pytest

from madrc_offboard.control import core
from madrc_offboard.control.thrust_map import ThrustCurve, ThrustModel
from sim_bridge import plant

HOVER_NED_M = np.array([[0.0, 0.0, -1.0]])


def _hover(params: core.ControllerParams, plant_params: plant.PlantParams, seconds: float):
    """The core holding HOVER_NED_M against the plant for ``seconds``: its last state."""
    state = core.initial_state(params, HOVER_NED_M)
    truth = plant.initial_state(plant_params, HOVER_NED_M)
    fresh = np.ones(1, bool)
    for _ in range(round(seconds / params.step_s)):
        report = plant.observe(plant_params, truth)
        state, command, _ = core.step(
            params,
            state,
            core.Reference(HOVER_NED_M, np.zeros(1)),
            core.Measurement(report.position_ned_m, fresh, report.attitude_rad),
        )
        truth = plant.step(
            plant_params,
            truth,
            plant.PlantCommand(
                command.roll_rad, command.pitch_rad, command.yaw_rad, command.thrust, fresh
            ),
        )
    return state


@pytest.mark.parametrize(("mass_kg", "thrust_scale"), [(0.69, 0.8), (0.8625, 1.0), (0.5175, 1.0)])
def test_the_hover_thrust_is_the_plants(default_params, mass_kg, thrust_scale):
    """κ ≠ 1 (thrust scale 0.8, mass ±25 %): after 8 s of hover the shell's hover thrust
    is the plant's own within 0.5 %. The shell's earlier copy of κ put the specific
    thrust at g where the core uses the thrust commanded: 0.75 for a true κ of 0.8,
    a level hold 7 % too strong (a climb of about 0.65 m/s²)."""
    plant_params = plant.PlantParams(
        mass_kg=mass_kg, thrust_scale=thrust_scale, position_noise_m=0.0, attitude_noise_rad=0.0
    )
    state = _hover(default_params, plant_params, 8.0)
    truth = float(plant_params.hover_thrust()[0])
    ours = float(core.hover_thrust(default_params, state)[0])
    true_kappa = thrust_scale * default_params.mass_kg / mass_kg
    assert state.thrust_effectiveness[0] == pytest.approx(true_kappa, rel=0.005)
    assert ours == pytest.approx(truth, rel=0.005), (ours, truth)


def test_without_the_estimate_the_hover_thrust_is_the_map(default_params):
    params = dataclasses.replace(default_params, estimate_thrust_effectiveness=False)
    plant_params = plant.PlantParams(thrust_scale=0.8, position_noise_m=0.0, attitude_noise_rad=0.0)
    state = _hover(params, plant_params, 2.0)
    assert state.thrust_effectiveness[0] == 1.0
    assert core.hover_thrust(params, state)[0] == pytest.approx(0.421, abs=0.001)


def test_the_model_round_trips_and_hovers_the_hummingbird():
    """Eq. 32 and Fig. 11's map are inverses; hover of the 0.69 kg vehicle is 0.421."""
    model = ThrustModel(0.69, 9.81, ThrustCurve())
    thrust = np.linspace(0.05, 0.95, 19)
    np.testing.assert_allclose(model.mavlink_thrust(model.specific_thrust(thrust)), thrust)
    assert float(model.hover_thrust()) == pytest.approx(0.421, abs=0.001)
    # a vehicle giving 80 % of the modelled thrust needs the map at g / 0.8
    assert float(model.specific_thrust(model.hover_thrust(0.8))) == pytest.approx(9.81 / 0.8)


def test_the_linear_map_is_the_autopilots_normalised_thrust():
    """thrust_map linear: U1/m = g·thrust/hover, both ways, clipped to [0, 1]; Eq. 32's
    slope at hover is about twice it (PX4's SIH: the altitude loop at half its gain)."""
    linear = ThrustModel(0.69, 9.81, linear_hover_thrust=0.49)
    assert linear.hover_thrust() == pytest.approx(0.49)
    assert linear.specific_thrust(np.array([0.245, 0.98])) == pytest.approx([4.905, 19.62])
    assert linear.mavlink_thrust(np.array([9.81, 40.0, -1.0])) == pytest.approx([0.49, 1.0, 0.0])
    eq32 = ThrustModel(0.69, 9.81)

    def slope(model: ThrustModel, thrust: float) -> float:  # m/s² per unit of thrust
        pair = model.specific_thrust(np.array([thrust - 1e-3, thrust + 1e-3]))
        return float(pair[1] - pair[0]) / 2e-3

    assert slope(eq32, float(eq32.hover_thrust())) > 1.5 * slope(linear, 0.49)


def test_a_known_hover_thrust_seeds_the_altitude_observer(default_params):
    """core.with_hover_thrust: z3_D = U1/m(hover) − g, the thrust history at hover, and κ
    follows — so the first tick already commands the hover thrust the autopilot knows."""
    state = core.initial_state(default_params, HOVER_NED_M)
    seeded = core.with_hover_thrust(default_params, state, np.array([0.5]))
    specific = float(default_params.thrust_model.specific_thrust(np.array(0.5)))
    assert seeded.z3[0, 2] == pytest.approx(specific - default_params.gravity_m_s2)
    assert np.all(seeded.history[0, :, 3] == pytest.approx(specific))
    assert float(core.hover_thrust(default_params, seeded)[0]) == pytest.approx(0.5, abs=1e-6)
