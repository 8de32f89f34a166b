"""A known linear drag (PX4's SIH quadrotor: SIH_KDV / SIH_MASS = 1 /s) in the plant and in
the controller's model (vehicle.drag_per_s): the ramp on such a vehicle, with and without."""

import math
from dataclasses import replace

import numpy as np
import pytest
from flights import fly_mission, score

from sim_bridge import plant

RAMP = """\
takeoff_altitude: 1.0
segments:
  - hold: {duration: 1.0}
  - ramp: {to: [1.0, 0.0, -1.0], speed: 1.0}
  - hold: {duration: 4.0}
land: true
"""
DRAGGY = "vehicle: {linear_drag_per_s: 1.0}\n"


def test_the_plant_coasts_down_at_its_drag_rate():
    """Level at hover thrust, 1 m/s north: v(t) = e^(−d·t), the substeps' Euler within 1 %."""
    params = plant.PlantParams(linear_drag_per_s=1.0)
    state = replace(
        plant.initial_state(params, np.array([0.0, 0.0, -1.0])),
        velocity_ned_m_s=np.array([[1.0, 0.0, 0.0]]),
    )
    level = plant.PlantCommand(
        np.zeros(1), np.zeros(1), np.zeros(1), params.hover_thrust(), np.ones(1, bool)
    )
    for _ in range(50):  # 1 s
        state = plant.step(params, state, level)
    assert state.velocity_ned_m_s[0, 0] == pytest.approx(math.exp(-1.0), rel=0.01)


def test_a_modelled_drag_is_not_left_to_the_observer(tmp_path):
    """Left to the ESO's z3, a drag that grows with the speed is followed with its lag:
    8.5-8.8 cm overshoot and 3.8 s to settle; in the model: 0.9-1.1 cm and 1.24 s."""
    (tmp_path / "left").mkdir()
    (tmp_path / "modelled").mkdir()
    left = score(fly_mission(tmp_path / "left", RAMP, scenario=DRAGGY), [1.0, 0.0, -1.0])
    modelled = score(
        fly_mission(
            tmp_path / "modelled", RAMP, config="vehicle: {drag_per_s: 1.0}\n", scenario=DRAGGY
        ),
        [1.0, 0.0, -1.0],
    )
    print(f"drag 1 /s left to the ESO: {left}; modelled: {modelled}")
    assert modelled.overshoot_cm < 3.0 and modelled.settle_after_moving_s < 2.0
    assert left.overshoot_cm > 2 * modelled.overshoot_cm
