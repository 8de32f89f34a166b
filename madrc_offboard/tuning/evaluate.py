"""Flying candidates: one vectorised batch of (candidate, scenario, vehicle) flights.

Pure. A ``Problem`` is the identified configuration, the vehicles to fly it on
(the Monte Carlo draws, or the nominal vehicle alone) and the noise seed. Every
flight of a batch is one simulated vehicle of ``study.simulate`` — the core
(``control.core``) against the plant (``sim_bridge.plant``), the study's scenarios
(``study.scenarios.SCENARIOS``, scored by ``study.metrics``) — so a generation of
candidates is one numpy batch.

The same flights come out whatever the batch: each (scenario, vehicle) draws its
own noise from (seed, scenario, vehicle) (``flight_noise``), every candidate flies
that same noise (common random numbers: candidates are compared on equal terms),
and the plant has no ground (a vehicle touching it would switch the whole batch
to the plant's step-by-step integration). So a chunk of candidates gives the same
numbers on its own, with others, in this process or on a Dask worker.

The controller's model — T, τ, the mass and thrust map, the drag — is the
configuration's for every flight; the plant's vehicle is the draw's.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from madrc_offboard.config import Config, controller_params, thrust_curve
from madrc_offboard.study import scenarios as sc
from madrc_offboard.study.metrics import score
from madrc_offboard.study.simulate import simulate
from sim_bridge import plant

from .space import Gains, batch_controller

UNIFORM_SPREAD = 0.2  # the issue's ±20 % on T, τ and mass, on top of the identified 1-σ
NO_GROUND_DOWN_M = 1e9
MONTE_CARLO, NOMINAL = 0, 1  # noise streams: the Monte Carlo's flights, the nominal table's
NOMINAL_SHARE = 0.5  # the identified vehicle's weight in the objective (``with_nominal``)


@dataclass(frozen=True)
class Vehicles:
    """Simulated vehicles, per vehicle (M,): attitude time constant T (s), delay τ (s), mass
    (kg, the plant's; the controller keeps the configured one), thrust scale (-, actual /
    mapped thrust), linear drag (1/s), and the vehicle's weight in the objective (Σ = 1)."""

    time_constant_s: np.ndarray
    delay_s: np.ndarray
    mass_kg: np.ndarray
    thrust_scale: np.ndarray
    drag_per_s: np.ndarray
    weight: np.ndarray

    @property
    def count(self) -> int:
        return int(self.time_constant_s.size)


def nominal_vehicle(config: Config) -> Vehicles:
    """The identified vehicle itself."""
    v = config.vehicle
    return Vehicles(
        time_constant_s=np.array([v.attitude_time_constant_s]),
        delay_s=np.array([v.attitude_delay_s]),
        mass_kg=np.array([v.mass_kg]),
        thrust_scale=np.ones(1),
        drag_per_s=np.array([v.drag_per_s]),
        weight=np.ones(1),
    )


def draw_vehicles(config: Config, samples: int, seed: int) -> Vehicles:
    """The Monte Carlo (issue 8): each parameter at its identified value plus a normal
    draw of its ``uncertainty`` 1-σ, and T, τ and the mass also times a uniform factor in
    1 ± 20 %. Drawn once from ``seed``; positive values only (T ≥ 5 ms, τ ≥ 0, drag ≥ 0)."""
    if samples < 1:
        raise ValueError(f"Monte Carlo samples must be >= 1, got {samples}")
    rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(MONTE_CARLO,)))
    v, u = config.vehicle, config.uncertainty

    def spread() -> np.ndarray:
        return rng.uniform(1.0 - UNIFORM_SPREAD, 1.0 + UNIFORM_SPREAD, samples)

    def normal(value: float, sigma: float) -> np.ndarray:
        return value + sigma * rng.standard_normal(samples)

    time_constant = np.maximum(
        normal(v.attitude_time_constant_s, u.attitude_time_constant_s), 0.005
    )
    delay = np.maximum(normal(v.attitude_delay_s, u.attitude_delay_s), 0.0)
    thrust_scale = np.maximum(normal(1.0, u.thrust_scale), 0.5)
    drag = np.maximum(normal(v.drag_per_s, u.drag_per_s), 0.0)
    return Vehicles(
        time_constant_s=time_constant * spread(),
        delay_s=delay * spread(),
        mass_kg=v.mass_kg * spread(),
        thrust_scale=thrust_scale,
        drag_per_s=drag,
        weight=np.full(samples, 1.0 / samples),
    )


def with_nominal(config: Config, draws: Vehicles, share: float = NOMINAL_SHARE) -> Vehicles:
    """The identified vehicle first, weighted ``share``, then the draws sharing the rest.

    The identification's best estimate is the likeliest vehicle: weighted as one draw
    among eight, the robust optimum on the bring-up issue's vehicle traded its nominal
    unit ramp for the corners (settling 1.56 → 2.54 s, past the issue's 2.5 s) while the
    Monte Carlo mean halved. Half the weight on it keeps the nominal flight good."""
    nominal = nominal_vehicle(config)
    fields = ("time_constant_s", "delay_s", "mass_kg", "thrust_scale", "drag_per_s")
    return Vehicles(
        **{f: np.concatenate((getattr(nominal, f), getattr(draws, f))) for f in fields},
        weight=np.concatenate(([share], (1.0 - share) * draws.weight)),
    )


@dataclass(frozen=True)
class Problem:
    """What a batch flies: the configuration (its model and its controller, but for the
    candidates' gains), the vehicles, and the noise seed and stream."""

    config: Config
    vehicles: Vehicles
    seed: int
    stream: int = MONTE_CARLO
    scenarios: tuple[sc.Scenario, ...] = sc.SCENARIOS

    @property
    def flights_per_candidate(self) -> int:
        return len(self.scenarios) * self.vehicles.count


@dataclass(frozen=True)
class Flights:
    """Scores of a batch, each (candidates, scenarios, vehicles): settle (s; NaN = never
    settles), SSE (cm), overshoot (cm), ITAE (m·s²), tilt std (deg) — ``study.metrics``."""

    settle_s: np.ndarray
    sse_cm: np.ndarray
    overshoot_cm: np.ndarray
    itae: np.ndarray
    tilt_std_deg: np.ndarray


def ticks(config: Config) -> tuple[int, int]:
    """(ticks flown, tick the reference starts at): the study's preroll and scoring window."""
    step_s = 1.0 / config.controller.rate_hz
    start = round(sc.PREROLL_S / step_s)
    return start + round(sc.SCORED_S / step_s), start


def flight_noise(
    problem: Problem, scenario_index: int, vehicle_index: int
) -> tuple[np.ndarray, ...]:
    """One flight's (position (ticks, 1, 3) m, attitude (ticks, 1, 2) rad) noise, from
    (seed, stream, scenario, vehicle) alone (``plant.draw_noise``'s distributions)."""
    sim = problem.config.simulation
    one = plant.PlantParams(
        vehicles=1,
        position_noise_m=sim.position_noise_m,
        attitude_noise_rad=sim.attitude_noise_rad,
        noise_distribution=sim.noise_distribution,
    )
    key = (problem.stream, scenario_index, vehicle_index)
    rng = np.random.default_rng(np.random.SeedSequence(problem.seed, spawn_key=key))
    return plant.draw_noise(rng, one, ticks(problem.config)[0])


def _plant(problem: Problem, candidates: int) -> plant.PlantParams:
    """The batch's vehicles, ordered (candidate, scenario, vehicle)."""
    config, vehicles = problem.config, problem.vehicles
    v, sim = config.vehicle, config.simulation
    step_s = 1.0 / config.controller.rate_hz
    repeats = candidates * len(problem.scenarios)

    def tiled(values: np.ndarray) -> np.ndarray:
        return np.tile(values, repeats)

    return plant.PlantParams(
        vehicles=repeats * vehicles.count,
        step_s=step_s,
        substeps=plant.substeps_for(step_s),
        gravity_m_s2=v.gravity_m_s2,
        thrust_curve=thrust_curve(config),
        mass_kg=tiled(vehicles.mass_kg),
        thrust_scale=tiled(vehicles.thrust_scale),
        attitude_time_constant_s=tiled(vehicles.time_constant_s),
        attitude_delay_s=tiled(vehicles.delay_s),
        thrust_delay_s=v.thrust_delay_steps * step_s,
        linear_drag_per_s=tiled(vehicles.drag_per_s),
        attitude_zero_drift_rad=tuple(math.radians(d) for d in sim.attitude_zero_drift_deg),
        linear_full_thrust_n=sc.linear_full_thrust_n(config),
        ground_down_m=NO_GROUND_DOWN_M,
        position_noise_m=sim.position_noise_m,
        attitude_noise_rad=sim.attitude_noise_rad,
        noise_distribution=sim.noise_distribution,
    )


def fly(problem: Problem, candidates: Sequence[Gains]) -> Flights:
    """Fly every candidate through every (scenario, vehicle) of the problem, in one batch."""
    config = problem.config
    scenarios, count = problem.scenarios, problem.vehicles.count
    runs = len(scenarios) * count
    total_ticks, start_tick = ticks(config)
    step_s = 1.0 / config.controller.rate_hz
    time_s = (np.arange(total_ticks) - start_tick) * step_s
    one_candidate = np.stack(
        [sc.reference(s, time_s) for s in scenarios for _ in range(count)], axis=1
    )
    references = np.tile(one_candidate, (1, len(candidates), 1))
    disturbance = np.zeros((runs * len(candidates), 3))
    disturbance[:, 0] = np.tile(
        np.repeat([s.disturbance_m_s2 for s in scenarios], count), len(candidates)
    )
    noises = [flight_noise(problem, i, j) for i in range(len(scenarios)) for j in range(count)]
    noise = tuple(
        np.tile(np.concatenate(parts, axis=1), (1, len(candidates), 1))
        for parts in zip(*noises, strict=True)
    )
    # a candidate far off may go unstable: its flights score as diverged (objective.DIVERGED)
    # instead of warning about the overflow on the way
    with np.errstate(over="ignore", invalid="ignore"):
        trace = simulate(
            batch_controller(controller_params(config), candidates, runs),
            _plant(problem, len(candidates)),
            references,
            sc.START_NED_M,
            problem.seed,
            disturbance=disturbance,
            disturbance_start_tick=start_tick,
            noise=noise,
        )
    k = start_tick
    scores = [
        score(
            trace.time_s[k:],
            trace.position_ned_m[k:, i],
            trace.reference_ned_m[k:, i],
            trace.command_roll_rad[k:, i],
            trace.command_pitch_rad[k:, i],
            sc.START_NED_M,
            sc.GOAL_NED_M,
            step_s,
        )
        for i in range(runs * len(candidates))
    ]
    shape = (len(candidates), len(scenarios), count)

    def field(name: str) -> np.ndarray:
        values = [getattr(s, name) for s in scores]
        return np.array([np.nan if x is None else x for x in values], dtype=float).reshape(shape)

    return Flights(
        settle_s=field("settle_s"),
        sse_cm=field("sse_cm"),
        overshoot_cm=field("overshoot_cm"),
        itae=field("itae"),
        tilt_std_deg=field("tilt_std_deg"),
    )
