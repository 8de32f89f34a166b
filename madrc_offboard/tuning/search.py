"""The search: CMA-ES (Hansen's ``cma``) over the unit cube of ``space``, one generation
per batch.

Pure given its ``evaluate`` callback (a population of candidates in, their objectives
out: the shell sends it to Dask): no clock, no files. The start — the input
configuration's gains exactly — is flown in the first batch with the first
generation, and the result is the best candidate flown, the start included (ties go
to the earlier), so tuning never ends worse than it began on the objective.

When ``evaluate`` also gives each candidate's cost on the identified vehicle (a second
column), the result is also never worse than the start there: the Monte Carlo's
corners may not buy robustness with the vehicle that was measured. Measured on the
bring-up issue's vehicle at the default budget: without this the objective fell
12.7 → 9.4 while the identified vehicle's unit ramp settled in 2.62 s instead of
1.58 s (2.18 s on the emulator). CMA-ES is told the objective plus
``NOMINAL_GUARD_WEIGHT`` times the excess, so that it searches where the rule holds.

Reproducible: CMA-ES draws its samples from a numpy Generator seeded by ``seed``
(its ``randn`` option), never from numpy's global state, and writes no files.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import cma
import numpy as np

from .space import Gains, SearchSpace

INITIAL_STEP = 0.2  # CMA-ES's σ0 on the unit cube: a fifth of every range
NOMINAL_GUARD_WEIGHT = 10.0  # per unit of the identified vehicle's cost past the start's


@dataclass(frozen=True)
class SearchResult:
    """``best`` and its objective, the start's, how many candidates were flown, and each
    batch's best objective so far."""

    best: Gains
    best_objective: float
    start: Gains
    start_objective: float
    evaluations: int
    best_by_batch: tuple[float, ...]


def population_size(space: SearchSpace) -> int:
    """CMA-ES's default λ = 4 + ⌊3 ln d⌋ (Hansen's tutorial)."""
    return 4 + int(3 * math.log(space.size))


def batches(budget: int, popsize: int) -> int:
    """How many batches a budget of candidate evaluations takes (the start rides in the
    first)."""
    return max(1, math.ceil((budget - 1) / popsize))


def search(
    space: SearchSpace,
    start: Gains,
    evaluate: Callable[[Sequence[Gains]], np.ndarray],
    budget: int,
    seed: int,
    progress: Callable[[str], None] | None = None,
    popsize: int | None = None,
) -> SearchResult:
    """Minimise ``evaluate`` from ``start`` with at most ``budget`` (≥ 1) evaluations."""
    if budget < 1:
        raise ValueError(f"the budget must be >= 1 candidate evaluation, got {budget}")
    lam = popsize or population_size(space)
    rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(2,)))
    strategy = cma.CMAEvolutionStrategy(
        space.encode(start),
        INITIAL_STEP,
        {
            "bounds": [0.0, 1.0],
            "popsize": lam,
            "randn": lambda *shape: rng.standard_normal(shape),
            "seed": 1 + seed % (2**31 - 2),  # unused by the draws (randn) but never "random"
            "verbose": -9,
            "verb_disp": 0,
            "verb_log": 0,
            "verb_filenameprefix": "",
            "tolfun": 0.0,
            "tolx": 0.0,
            "tolfunhist": 0.0,
            "tolstagnation": 10**9,
        },
    )
    best, best_objective = start, math.inf
    remaining = budget - 1
    first = True
    history: list[float] = []
    evaluations = 0
    while first or remaining > 0:
        count = min(lam, remaining)
        points = strategy.ask(count) if count > 0 else []
        candidates = [space.decode(p) for p in points]
        flown = [start, *candidates] if first else candidates
        if progress is not None:
            so_far = "the start" if first else f"best so far {best_objective:.4f}"
            progress(f"{evaluations + len(flown)} candidates; {so_far}")
        values = np.asarray(evaluate(flown), dtype=float)
        values = np.where(np.isfinite(values), values, math.inf)
        objectives = values[:, 0] if values.ndim == 2 else values
        nominal = values[:, 1] if values.ndim == 2 else np.zeros_like(values)
        evaluations += len(flown)
        if first:
            start_objective, start_nominal = float(objectives[0]), float(nominal[0])
        excess = np.maximum(nominal - start_nominal, 0.0)
        allowed = np.where(excess <= 1e-12, objectives, math.inf)
        index = int(np.argmin(allowed))
        if allowed[index] < best_objective:
            best, best_objective = flown[index], float(allowed[index])
        if count == lam:
            told = objectives + NOMINAL_GUARD_WEIGHT * excess
            strategy.tell(points, list(told[-count:]))
        remaining -= count
        first = False
        history.append(best_objective)
    return SearchResult(
        best=best,
        best_objective=best_objective,
        start=start,
        start_objective=start_objective,
        evaluations=evaluations,
        best_by_batch=tuple(history),
    )
