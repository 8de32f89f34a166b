"""``tune``'s objective: ITAE (Section 4's criterion) plus penalties past the issue's limits.

Per flight (``evaluate.Flights``):

    J = ITAE + w_os·(overshoot − 5 cm)⁺ + w_tilt·(tilt std − 1.5°)⁺
             + w_settle·(settle − 2.5 s)⁺ + w_sse·(SSE − 1 cm)⁺ + w_time·settle

with a flight that never settles counted as settling at ``NEVER_SETTLED_S``. A
candidate's objective is the sum over the scenarios of J, averaged over the
vehicles with their weights (``evaluate.with_nominal``: half on the identified
vehicle, half on the Monte Carlo's draws from the identification's confidence). A
flight whose scores are not finite (a candidate that diverged) costs ``DIVERGED``.

The weights put a limit's violation on the scale of the ITAE of a whole flight
(≈ 0.4–0.55 m·s² for the default on its own vehicle): 5 cm of excess overshoot,
0.5° of excess tilt std, 1 s of excess settling or 1 cm of excess SSE each cost about
as much as flying the scenario again. Limits are the issue's "must show" figures.
ITAE hardly sees a slow creep inside the last few centimetres, so the settling time
also counts on its own (w_time, 0.4 per s: a second of settling weighs about as much
as a flight's ITAE). Measured at the default budget: without it, on the bring-up
issue's vehicle, the optimum let the nominal unit ramp's settling grow from 1.56 s to
2.50 s; at 0.2 per s, on default.yaml, the ITAE fell 21 % but the unit ramp's settling
grew from 1.54 s to 2.06 s and its tilt std doubled.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from madrc_offboard.study.scenarios import SCORED_S

from .evaluate import Flights, Problem, fly
from .space import Gains

OVERSHOOT_LIMIT_CM = 5.0
TILT_STD_LIMIT_DEG = 1.5  # the 2°, less a margin for a real flight's extra noise
SETTLE_LIMIT_S = 2.5
SSE_LIMIT_CM = 1.0
WEIGHT_OVERSHOOT_PER_CM = 0.1
WEIGHT_TILT_STD_PER_DEG = 1.0
WEIGHT_SETTLE_PER_S = 0.5
WEIGHT_SSE_PER_CM = 0.5
WEIGHT_SETTLE_TIME_PER_S = 0.4
NEVER_SETTLED_S = 2.0 * SCORED_S
DIVERGED = 1e3


def flight_cost(flights: Flights) -> np.ndarray:
    """J of each flight, (candidates, scenarios, vehicles)."""
    settle = np.where(np.isnan(flights.settle_s), NEVER_SETTLED_S, flights.settle_s)
    cost = (
        flights.itae
        + WEIGHT_OVERSHOOT_PER_CM * np.maximum(flights.overshoot_cm - OVERSHOOT_LIMIT_CM, 0.0)
        + WEIGHT_TILT_STD_PER_DEG * np.maximum(flights.tilt_std_deg - TILT_STD_LIMIT_DEG, 0.0)
        + WEIGHT_SETTLE_PER_S * np.maximum(settle - SETTLE_LIMIT_S, 0.0)
        + WEIGHT_SSE_PER_CM * np.maximum(flights.sse_cm - SSE_LIMIT_CM, 0.0)
        + WEIGHT_SETTLE_TIME_PER_S * settle
    )
    return np.where(np.isfinite(cost), np.minimum(cost, DIVERGED), DIVERGED)


def objective(flights: Flights, weight: np.ndarray) -> np.ndarray:
    """Each candidate's objective (candidates,): Σ over scenarios, weighted mean over the
    vehicles (``weight`` (vehicles,), Σ = 1)."""
    return flight_cost(flights).sum(axis=1) @ weight


def candidate_objectives(problem: Problem, candidates: Sequence[Gains]) -> np.ndarray:
    """Fly a chunk of candidates (one batch): the task a Dask worker runs. Returns
    (candidates, 2): each one's objective, and its Σ J on the first vehicle — the
    identified one in tune's problem (``evaluate.with_nominal``), which the search keeps
    from getting worse (``search``)."""
    cost = flight_cost(fly(problem, candidates)).sum(axis=1)
    return np.stack([cost @ problem.vehicles.weight, cost[:, 0]], axis=1)
