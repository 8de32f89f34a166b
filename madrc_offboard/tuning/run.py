"""``madrc-offboard tune``: the shell around the pure search — Dask, progress, files.

``tune`` reads the identified site configuration, draws the Monte Carlo's vehicles
once from the seed, and runs ``search.search`` with an evaluator that splits each
generation into as many chunks as the cluster has worker threads and flies them
there (``objective.candidate_objectives``). Because a flight's numbers depend on
nothing but (seed, scenario, vehicle, candidate) (``evaluate``), the result is the
same in this process, on 1 or 2 local workers, or on a remote scheduler.

By default a ``distributed.LocalCluster`` of one single-threaded worker process per
core (numpy's BLAS held to one thread in each: the batches are many small
operations, and two threads per core only fight); ``--scheduler ADDRESS`` uses an
existing cluster, whose workers must have this package installed.
"""

from __future__ import annotations

import contextlib
import logging
import os
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from madrc_offboard.config import Config
from madrc_offboard.schema import dump_yaml
from madrc_offboard.study.scenarios import SCENARIOS

from . import evaluate, objective, search, space

DEFAULT_BUDGET = 600  # candidate evaluations: 2–3.5 min on the 2-core CI machine (bench_tune)
DEFAULT_SAMPLES = (
    8  # Monte Carlo vehicles per candidate (+ the identified one, × 6 scenarios = 54 flights)
)
DEFAULT_SEED = 1
WORKER_ENVIRONMENT = {
    "OMP_NUM_THREADS": "1",
    "MKL_NUM_THREADS": "1",
    "OPENBLAS_NUM_THREADS": "1",
    "MALLOC_TRIM_THRESHOLD_": "65536",  # distributed's own default, kept
}

MapChunks = Callable[[evaluate.Problem, list[list[space.Gains]]], list[np.ndarray]]


def in_process(problem: evaluate.Problem, chunks: list[list[space.Gains]]) -> list[np.ndarray]:
    """The evaluator without Dask: each chunk in turn, here."""
    return [objective.candidate_objectives(problem, chunk) for chunk in chunks]


@contextlib.contextmanager
def dask_evaluator(scheduler: str | None, workers: int) -> Iterator[tuple[MapChunks, int]]:
    """(an evaluator on Dask, its worker thread count): a LocalCluster of ``workers``
    processes, or the cluster at ``scheduler``. Closed on exit."""
    import dask
    from distributed import Client, LocalCluster

    with contextlib.ExitStack() as stack:
        if scheduler:
            client = stack.enter_context(Client(scheduler, timeout="10s"))
        else:
            # the workers import this very package (a worktree or a checkout on PYTHONPATH)
            root = str(Path(__file__).resolve().parents[2])
            path = os.pathsep.join(p for p in (root, os.environ.get("PYTHONPATH", "")) if p)
            environment = {**WORKER_ENVIRONMENT, "PYTHONPATH": path}
            stack.enter_context(
                dask.config.set({"distributed.nanny.pre-spawn-environ": environment})
            )
            cluster = stack.enter_context(
                LocalCluster(
                    n_workers=workers,
                    threads_per_worker=1,
                    processes=True,
                    dashboard_address=None,
                    silence_logs=logging.ERROR,
                )
            )
            client = stack.enter_context(Client(cluster))
        threads = max(1, sum(client.nthreads().values()))
        scattered: dict[str, object] = {}

        def map_chunks(
            problem: evaluate.Problem, chunks: list[list[space.Gains]]
        ) -> list[np.ndarray]:
            # sent to every worker once per problem, not once per generation
            if scattered.get("problem") is not problem:
                scattered["problem"] = problem
                scattered["future"] = client.scatter(problem, broadcast=True, hash=False)
            shared = scattered["future"]
            futures = client.map(
                objective.candidate_objectives, [shared] * len(chunks), chunks, pure=False
            )
            return client.gather(futures)

        yield map_chunks, threads


@dataclass(frozen=True)
class TuneOutcome:
    """The tuned configuration, the search, and the nominal vehicle's flights before/after."""

    config: Config
    result: search.SearchResult
    samples: int
    nominal_before: evaluate.Flights
    nominal_after: evaluate.Flights


def tune(
    config: Config,
    budget: int = DEFAULT_BUDGET,
    seed: int = DEFAULT_SEED,
    samples: int = DEFAULT_SAMPLES,
    map_chunks: MapChunks = in_process,
    chunks: int = 1,
    progress: Callable[[str], None] | None = None,
) -> TuneOutcome:
    """Search the configuration's horizontal gains; ``chunks`` per generation."""
    draws = evaluate.draw_vehicles(config, samples, seed)
    problem = evaluate.Problem(config, evaluate.with_nominal(config, draws), seed)

    def evaluate_population(candidates: Sequence[space.Gains]) -> np.ndarray:
        parts = [list(part) for part in np.array_split(np.array(candidates, dtype=object), chunks)]
        parts = [part for part in parts if part]
        return np.concatenate(map_chunks(problem, parts))

    start = space.gains_of(config)
    result = search.search(
        space.search_space(config), start, evaluate_population, budget, seed, progress
    )
    nominal = evaluate.Problem(config, evaluate.nominal_vehicle(config), seed, evaluate.NOMINAL)
    before, after = (evaluate.fly(nominal, [g]) for g in (result.start, result.best))
    return TuneOutcome(
        config=space.with_gains(config, result.best),
        result=result,
        samples=samples,
        nominal_before=before,
        nominal_after=after,
    )


def _pair(before: float, after: float, digits: int) -> str:
    def shown(x: float) -> str:
        return "never" if np.isnan(x) else f"{x:.{digits}f}"

    return f"{shown(before)} → {shown(after)}"


GAIN_PATHS = {
    "td_r0_m_s2": "horizontal.td.r0_m_s2",
    "eso_beta1": "horizontal.eso.beta1",
    "eso_beta2": "horizontal.eso.beta2",
    "eso_beta3": "horizontal.eso.beta3",
    "kp": "horizontal.madrc.kp",
    "kv": "horizontal.madrc.kv",
    "alpha_p": "horizontal.madrc.alpha_p",
    "delta_m": "horizontal.madrc.delta_m",
    "horizon_steps": "horizontal.predictor.horizon_steps",
}


def table(outcome: TuneOutcome, source: str, budget: int, seed: int) -> list[str]:
    """The before/after table: the nominal vehicle per scenario, the Monte Carlo objective
    and the gains."""
    r = outcome.result
    b, a = outcome.nominal_before, outcome.nominal_after
    lines = [
        f"madrc-offboard tune --config {source} --budget {budget} --seed {seed}: "
        f"{r.evaluations} candidates flown on the identified vehicle and {outcome.samples} "
        f"Monte Carlo vehicles × {len(SCENARIOS)} scenarios",
        f"objective (ITAE + penalties; Σ scenarios; ½ identified vehicle + ½ Monte Carlo "
        f"mean): {r.start_objective:.4f} → {r.best_objective:.4f}",
        "",
        f"{'nominal vehicle':<16}{'settle s':>18}{'SSE cm':>16}{'overshoot cm':>16}"
        f"{'tilt std °':>16}{'ITAE':>18}",
    ]
    for i, scenario in enumerate(SCENARIOS):
        lines.append(
            f"{scenario.name:<16}"
            f"{_pair(b.settle_s[0, i, 0], a.settle_s[0, i, 0], 2):>18}"
            f"{_pair(b.sse_cm[0, i, 0], a.sse_cm[0, i, 0], 2):>16}"
            f"{_pair(b.overshoot_cm[0, i, 0], a.overshoot_cm[0, i, 0], 2):>16}"
            f"{_pair(b.tilt_std_deg[0, i, 0], a.tilt_std_deg[0, i, 0], 2):>16}"
            f"{_pair(b.itae[0, i, 0], a.itae[0, i, 0], 4):>18}"
        )
    lines += ["", "gains (controller.…)"]
    for name, path in GAIN_PATHS.items():
        before, after = getattr(r.start, name), getattr(r.best, name)
        lines.append(f"  {path:<36} {before:g} → {after:g}")
    return lines


def write_tuned(path: Path, outcome: TuneOutcome, lines: list[str]) -> None:
    """The tuned site configuration, its header the table as comments."""
    header = "\n".join(f"# {line}".rstrip() for line in lines)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(header + "\n\n" + dump_yaml(outcome.config))
