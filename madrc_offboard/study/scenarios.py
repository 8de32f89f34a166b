"""The study's scenarios (Section 4, Figs. 3–9) and how a batch of them is flown.

Each scenario starts with the vehicle hovering at ``START_NED_M`` for
``PREROLL_S`` — as after a take-off, so that the observers have converged on the
vehicle they fly (a mass error, say) — then the reference starts, and is scored
over ``SCORED_S`` from there. A ramp moves 1 m north at the given speed; the step
jumps 1 m at once; ``disturbance`` is the unit ramp with a constant 0.5 m/s²
disturbance (Fig. 9) switched on when the reference starts.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from madrc_offboard.config import Config, controller_params, thrust_curve
from madrc_offboard.control.core import ControllerParams
from sim_bridge import plant

from .metrics import Score, score
from .simulate import Trace, simulate

START_NED_M = np.array([0.0, 0.0, -1.0])
GOAL_NED_M = np.array([1.0, 0.0, -1.0])
PREROLL_S = 3.0
SCORED_S = 8.0
DISTURBANCE_M_S2 = 0.5


@dataclass(frozen=True)
class Scenario:
    name: str
    ramp_speed_m_s: float | None  # None: a raw step
    disturbance_m_s2: float = 0.0


SCENARIOS = (
    Scenario("ramp_0.5", 0.5),
    Scenario("ramp_1", 1.0),
    Scenario("ramp_2", 2.0),
    Scenario("ramp_4", 4.0),
    Scenario("step", None),
    Scenario("disturbance", 1.0, DISTURBANCE_M_S2),
)
SCENARIO_BY_NAME = {s.name: s for s in SCENARIOS}
TRACKING_SCENARIOS = ("ramp_0.5", "ramp_1", "ramp_2", "ramp_4", "step")


@dataclass(frozen=True)
class Mismatch:
    """Plant parameters as multiples of the controller's model."""

    time_constant: float = 1.0
    delay: float = 1.0
    mass: float = 1.0

    @property
    def label(self) -> str:
        return f"T×{self.time_constant:g} τ×{self.delay:g} m×{self.mass:g}"


NOMINAL = Mismatch()
CORNERS = tuple(Mismatch(t, d, m) for t in (0.7, 1.3) for d in (0.7, 1.3) for m in (0.8, 1.2))

# The paper pairs each law with an estimator: MADRC the ESO/predictor (Eq. 15),
# classic ADRC the plain ESO (Eqs. 13, 25, 27), the P-P family the Kalman filter
# (Section 3.1.2, Figs. 6–7).
CONTROLLERS = {
    "MADRC": ("madrc", "eso_predictor"),
    "ADRC": ("adrc", "eso"),
    "DOB-P-P": ("dob_pp", "kalman"),
    "P-P": ("pp", "kalman"),
}


def controller_for(config: Config, name: str) -> ControllerParams:
    law, estimator = CONTROLLERS[name]
    return replace(controller_params(config), law=law, estimator=estimator)


def reference(scenario: Scenario, time_s: np.ndarray) -> np.ndarray:
    """The raw reference (ticks, 3) at the given times since the reference started."""
    t = np.maximum(time_s, 0.0)
    if scenario.ramp_speed_m_s is None:
        fraction = np.where(time_s >= 0.0, 1.0, 0.0)
    else:
        fraction = np.minimum(scenario.ramp_speed_m_s * t, 1.0)
    return START_NED_M + fraction[:, None] * (GOAL_NED_M - START_NED_M)


@dataclass(frozen=True)
class Batch:
    """A flown batch: one vehicle per (scenario, mismatch), and its trace."""

    runs: tuple[tuple[Scenario, Mismatch], ...]
    trace: Trace
    start_tick: int

    def scores(self, step_s: float) -> list[Score]:
        k = self.start_tick
        tr = self.trace
        return [
            score(
                tr.time_s[k:],
                tr.position_ned_m[k:, i],
                tr.reference_ned_m[k:, i],
                tr.command_roll_rad[k:, i],
                tr.command_pitch_rad[k:, i],
                START_NED_M,
                GOAL_NED_M,
                step_s,
            )
            for i in range(len(self.runs))
        ]


def plant_for(config: Config, runs: tuple[tuple[Scenario, Mismatch], ...]) -> plant.PlantParams:
    """The simulated vehicles: the configured model, scaled per run, with Section 4's noise,
    the configured drag and attitude zero-drift (Section 5.1), and the configured thrust map
    (Eq. 32's rotor curve, or a thrust linear in force hovering at vehicle.hover_thrust)."""
    v = config.vehicle
    step_s = 1.0 / config.controller.rate_hz
    sim = config.simulation
    mismatch = [m for _, m in runs]
    return plant.PlantParams(
        vehicles=len(runs),
        step_s=step_s,
        substeps=plant.substeps_for(step_s),
        gravity_m_s2=v.gravity_m_s2,
        thrust_curve=thrust_curve(config),
        mass_kg=v.mass_kg * np.array([m.mass for m in mismatch]),
        attitude_time_constant_s=v.attitude_time_constant_s
        * np.array([m.time_constant for m in mismatch]),
        attitude_delay_s=v.attitude_delay_s * np.array([m.delay for m in mismatch]),
        thrust_delay_s=v.thrust_delay_steps * step_s,
        position_noise_m=sim.position_noise_m,
        attitude_noise_rad=sim.attitude_noise_rad,
        noise_distribution=sim.noise_distribution,
        linear_drag_per_s=v.drag_per_s,
        attitude_zero_drift_rad=tuple(math.radians(d) for d in sim.attitude_zero_drift_deg),
        linear_full_thrust_n=linear_full_thrust_n(config),
    )


def linear_full_thrust_n(config: Config) -> float | None:
    """``vehicle.thrust_map`` linear: the plant's U1 (N) at MAVLink thrust 1 of the configured
    vehicle (m·g/hover_thrust: it hovers at vehicle.hover_thrust); None for Eq. 32's curve."""
    v = config.vehicle
    if v.thrust_map != "linear":
        return None
    return v.mass_kg * v.gravity_m_s2 / v.hover_thrust


def fly(
    config: Config,
    controller: ControllerParams,
    runs: tuple[tuple[Scenario, Mismatch], ...],
) -> Batch:
    """Fly every run of the batch at once, through the same noise seed."""
    step_s = controller.step_s
    start_tick = round(PREROLL_S / step_s)
    ticks = start_tick + round(SCORED_S / step_s)
    time_s = (np.arange(ticks) - start_tick) * step_s
    references = np.stack([reference(s, time_s) for s, _ in runs], axis=1)
    disturbance = np.zeros((len(runs), 3))
    disturbance[:, 0] = [s.disturbance_m_s2 for s, _ in runs]
    trace = simulate(
        controller,
        plant_for(config, runs),
        references,
        START_NED_M,
        config.simulation.seed,
        disturbance=disturbance,
        disturbance_start_tick=start_tick,
    )
    return Batch(runs=runs, trace=trace, start_tick=start_tick)
