"""Speed of ``madrc-offboard tune`` (issue 8): printed, not asserted.

Measured in one run, on the configuration given (default: the packaged default.yaml):

1. simulated vehicle-flights per second in this process (one generation's batch:
   λ candidates × the Monte Carlo's vehicles × 6 scenarios, 11 s of flight each);
2. the same short search (``--ratio-budget`` candidates) on a LocalCluster of 1 worker
   and of 2 workers: wall times, flights per second and the 1 → 2 worker ratio; both
   must give the same tuned gains (printed);
3. the wall time of ``tune`` at its default budget on a LocalCluster of one worker per
   core (``--skip-default`` leaves it out), as the CLI runs it.

    PYTHONPATH=. .venv/bin/python benchmarks/bench_tune.py [--config F] [--skip-default]

The figures depend on the machine's load: other processes on a 2-core machine take
the second worker's core. Measured on the 2-core CI machine with other sessions running
(load average 2–3), on the bring-up issue's vehicle: 308–329 flights/s in process;
254–267 flights/s on 1 worker, 252–275 on 2 (1 → 2 workers 0.98–1.08×); the default
budget (600 candidates, 32 400 flights) 109–128 s here, 164–202 s from the CLI under
heavier load. Two plain worker processes flying 5 candidates each took 1.1–1.7 s
against 2.0–2.2 s for one flying 10 (≈ 1.6× when the second core is free).
"""

from __future__ import annotations

import argparse
import os
import time

from madrc_offboard.config import load_config
from madrc_offboard.tuning import evaluate, objective, run, search, space


def timed_tune(config, budget: int, workers: int) -> tuple[float, run.TuneOutcome]:
    started = time.perf_counter()
    with run.dask_evaluator(None, workers) as (map_chunks, threads):
        ready = time.perf_counter()
        outcome = run.tune(
            config, budget, run.DEFAULT_SEED, run.DEFAULT_SAMPLES, map_chunks, threads
        )
    elapsed = time.perf_counter() - ready
    print(f"    cluster start-up {ready - started:.1f} s (not counted)")
    return elapsed, outcome


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--config", help="configuration to tune (default: default.yaml)")
    parser.add_argument("--ratio-budget", type=int, default=101)
    parser.add_argument("--skip-default", action="store_true")
    args = parser.parse_args()
    config = load_config(args.config)
    lam = search.population_size(space.search_space(config))
    per_candidate = len(evaluate.Problem(config, evaluate.nominal_vehicle(config), 1).scenarios)
    per_candidate *= run.DEFAULT_SAMPLES + 1
    print(
        f"tune: population {lam}, the identified vehicle and {run.DEFAULT_SAMPLES} Monte Carlo "
        f"vehicles × {per_candidate // (run.DEFAULT_SAMPLES + 1)} scenarios = {per_candidate} "
        "flights a candidate; "
        f"{os.cpu_count()} cores"
    )

    draws = evaluate.draw_vehicles(config, run.DEFAULT_SAMPLES, 1)
    problem = evaluate.Problem(config, evaluate.with_nominal(config, draws), run.DEFAULT_SEED)
    candidates = [space.gains_of(config)] * lam
    started = time.perf_counter()
    objective.candidate_objectives(problem, candidates)
    elapsed = time.perf_counter() - started
    flights = lam * per_candidate
    print(f"in process: {flights} flights in {elapsed:.2f} s = {flights / elapsed:.0f} flights/s")

    times = {}
    for workers in (1, 2):
        elapsed, outcome = timed_tune(config, args.ratio_budget, workers)
        flown = outcome.result.evaluations * per_candidate
        times[workers] = elapsed
        print(
            f"{workers} worker(s): {outcome.result.evaluations} candidates ({flown} flights) in "
            f"{elapsed:.1f} s = {flown / elapsed:.0f} flights/s; objective "
            f"{outcome.result.start_objective:.4f} → {outcome.result.best_objective:.4f}; "
            f"{outcome.result.best}"
        )
    print(f"1 → 2 workers: {times[1] / times[2]:.2f}× faster")

    if not args.skip_default:
        workers = os.cpu_count() or 1
        elapsed, outcome = timed_tune(config, run.DEFAULT_BUDGET, workers)
        flown = outcome.result.evaluations * per_candidate
        print(
            f"default budget {run.DEFAULT_BUDGET} on {workers} workers: {elapsed:.1f} s "
            f"({flown} flights, {flown / elapsed:.0f} flights/s); objective "
            f"{outcome.result.start_objective:.4f} → {outcome.result.best_objective:.4f}"
        )


if __name__ == "__main__":
    main()
