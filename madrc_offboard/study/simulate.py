"""Closed-loop simulation of the pure controller core against the pure plant.

No MAVLink: the controller's command goes straight into ``sim_bridge.plant`` and
the plant's report straight back, one control period at a time — the paper's
Simulink set-up (Section 4). All vehicles of a batch step together, so a whole
table of scenarios, or a tuning sweep, is one run.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from madrc_offboard.control import core
from sim_bridge import plant


@dataclass(frozen=True)
class Trace:
    """A batch's history, time-major: (ticks, vehicles[, 3]).

    ``time_s[k]`` is the instant of tick k's measurement; ``position_ned_m[k]`` is
    the true position then, ``command_*[k]`` what tick k sent.
    """

    time_s: np.ndarray
    reference_ned_m: np.ndarray
    position_ned_m: np.ndarray
    velocity_ned_m_s: np.ndarray
    command_roll_rad: np.ndarray
    command_pitch_rad: np.ndarray
    command_thrust: np.ndarray
    td_position_m: np.ndarray
    td_velocity_m_s: np.ndarray
    eso_velocity_m_s: np.ndarray
    predicted_position_m: np.ndarray
    predicted_velocity_m_s: np.ndarray
    kalman_velocity_m_s: np.ndarray
    disturbance_m_s2: np.ndarray


def simulate(
    controller: core.ControllerParams,
    plant_params: plant.PlantParams,
    reference_ned_m: np.ndarray,
    start_ned_m: np.ndarray,
    seed: int,
    yaw_rad: float = 0.0,
    disturbance: np.ndarray | None = None,
    disturbance_start_tick: int = 0,
    noise: tuple[np.ndarray, np.ndarray] | None = None,
) -> Trace:
    """Fly ``reference_ned_m`` (ticks, vehicles, 3) from a hover at ``start_ned_m``.

    The noise is drawn from ``seed`` alone, so two batches with the same seed and
    vehicle count see the same noise. ``disturbance`` (vehicles, 3) in m/s², if
    given, replaces the plant's constant disturbance from ``disturbance_start_tick`` on.
    ``noise`` — (position (ticks, vehicles, 3) in m, attitude (ticks, vehicles, 2) in
    rad), as ``plant.draw_noise`` returns it — replaces the draw from ``seed``: tuning
    draws each run's noise on its own, so that a run does not depend on its batch.
    """
    ticks, vehicles, _ = reference_ned_m.shape
    start = np.broadcast_to(np.asarray(start_ned_m, dtype=float), (vehicles, 3))
    plant_state = plant.initial_state(plant_params, start, yaw_rad)
    state = core.initial_state(controller, start, yaw_rad=yaw_rad)
    position_noise, attitude_noise = (
        plant.draw_noise(np.random.default_rng(seed), plant_params, ticks)
        if noise is None
        else noise
    )
    yaw = np.full(vehicles, yaw_rad)
    fresh = np.ones(vehicles, dtype=bool)
    armed = np.ones(vehicles, dtype=bool)
    records: dict[str, list[np.ndarray]] = {name: [] for name in Trace.__dataclass_fields__}
    disturbed = plant_params
    if disturbance is not None:
        disturbed = replace(plant_params, disturbance_accel_m_s2=disturbance)
    for k in range(ticks):
        active = disturbed if k >= disturbance_start_tick else plant_params
        report = plant.observe(plant_params, plant_state, position_noise[k])
        records["time_s"].append(np.array(plant_state.time_s))
        records["position_ned_m"].append(plant_state.position_ned_m)
        records["velocity_ned_m_s"].append(plant_state.velocity_ned_m_s)
        state, command, telemetry = core.step(
            controller,
            state,
            core.Reference(reference_ned_m[k], yaw),
            core.Measurement(report.position_ned_m, fresh, report.attitude_rad),
        )
        plant_state = plant.step(
            active,
            plant_state,
            plant.PlantCommand(
                command.roll_rad, command.pitch_rad, command.yaw_rad, command.thrust, armed
            ),
            attitude_noise[k],
        )
        records["reference_ned_m"].append(reference_ned_m[k])
        records["command_roll_rad"].append(command.roll_rad)
        records["command_pitch_rad"].append(command.pitch_rad)
        records["command_thrust"].append(command.thrust)
        records["td_position_m"].append(telemetry.td_position_m)
        records["td_velocity_m_s"].append(telemetry.td_velocity_m_s)
        records["eso_velocity_m_s"].append(telemetry.eso_velocity_m_s)
        records["predicted_position_m"].append(telemetry.predicted_position_m)
        records["predicted_velocity_m_s"].append(telemetry.predicted_velocity_m_s)
        records["kalman_velocity_m_s"].append(telemetry.kalman_velocity_m_s)
        records["disturbance_m_s2"].append(telemetry.disturbance_m_s2)
    return Trace(**{name: np.stack(values) for name, values in records.items()})
