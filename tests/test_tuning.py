"""``madrc-offboard tune`` (issue 8): the search space, batch evaluation, determinism across
chunks and Dask workers, the tuned file, and what tuning buys on a mis-tuned vehicle.

Small budgets and few Monte Carlo vehicles keep these fast; the CLI's defaults are
measured in benchmarks/bench_tune.py.
"""

from __future__ import annotations

import dataclasses
import subprocess
import sys

import numpy as np
import pytest

from madrc_offboard.config import Config, load_config, parse_config
from madrc_offboard.schema import dump_yaml
from madrc_offboard.study.scenarios import SCENARIO_BY_NAME, SCENARIOS
from madrc_offboard.tuning import evaluate, objective, run, search, space
from sim_bridge import plant

FEW = tuple(SCENARIO_BY_NAME[name] for name in ("ramp_1", "step"))


def issue_vehicle(horizon_steps: int) -> Config:
    """The bring-up issue's vehicle, identified (T 0.15 s, τ 0.20 s, mass ×1.3, drag
    0.3 /s), with the default gains and the given predictor horizon."""
    c = Config()
    h = c.controller.horizontal
    return dataclasses.replace(
        c,
        vehicle=dataclasses.replace(
            c.vehicle,
            attitude_time_constant_s=0.15,
            attitude_delay_s=0.20,
            mass_kg=0.897,
            drag_per_s=0.3,
        ),
        controller=dataclasses.replace(
            c.controller,
            horizontal=dataclasses.replace(
                h, predictor=dataclasses.replace(h.predictor, horizon_steps=horizon_steps)
            ),
        ),
    )


def test_the_start_is_the_configuration_and_decodes_back_to_it():
    """default.yaml's ESO came from poles 8, 8, 2 rad/s: its point decodes to its own gains."""
    config = Config()
    start = space.gains_of(config)
    sp = space.search_space(config)
    assert sp.decode(sp.encode(start)) == start
    assert space.gains_of(space.with_gains(config, start)) == start


def test_every_point_of_the_cube_is_a_valid_configuration():
    """Corners and random points: within every field's range and Remark 2 (the loader's
    cross-checks), horizon N_L − 2 … N_L + 6."""
    config = issue_vehicle(12)
    sp = space.search_space(config)
    points = [np.zeros(sp.size), np.ones(sp.size), *np.random.default_rng(3).random((20, sp.size))]
    horizons = set()
    for point in points:
        gains = sp.decode(point)
        parse_config(dump_yaml(space.with_gains(config, gains)))  # raises when out of range
        horizons.add(gains.horizon_steps)
    assert min(horizons) == 8 and max(horizons) == 16  # N_L = 10


def test_a_batch_of_candidates_flies_as_each_candidate_alone():
    """One candidate per simulated vehicle: a batch of three gives each the numbers it gets
    flown on its own (the noise is each flight's, not the batch's)."""
    config = issue_vehicle(12)
    sp = space.search_space(config)
    candidates = [sp.decode(np.full(sp.size, u)) for u in (0.2, 0.5, 0.8)]
    problem = evaluate.Problem(config, evaluate.draw_vehicles(config, 2, 5), 5, scenarios=FEW)
    together = evaluate.fly(problem, candidates)
    for i, candidate in enumerate(candidates):
        alone = evaluate.fly(problem, [candidate])
        for field in dataclasses.fields(evaluate.Flights):
            np.testing.assert_array_equal(
                getattr(alone, field.name)[0], getattr(together, field.name)[i]
            )
    # and the candidates differ, so the test could fail
    assert len(set(objective.objective(together, problem.vehicles.weight))) == 3


def test_the_monte_carlo_is_drawn_from_the_seed_and_the_uncertainty():
    config = dataclasses.replace(
        issue_vehicle(12),
        uncertainty=dataclasses.replace(Config().uncertainty, attitude_delay_s=0.02),
    )
    a, b = (evaluate.draw_vehicles(config, 400, 7) for _ in range(2))
    np.testing.assert_array_equal(a.delay_s, b.delay_s)
    assert not np.array_equal(a.delay_s, evaluate.draw_vehicles(config, 400, 8).delay_s)
    assert 0.8 * 0.15 <= a.time_constant_s.min() and a.time_constant_s.max() <= 1.2 * 0.15
    # τ: σ 0.02 s on top of the ±20 %: wider than the uniform alone
    assert a.delay_s.std() > 1.2 * (0.2 * 0.20 / np.sqrt(3))
    np.testing.assert_array_equal(a.drag_per_s, 0.3)  # its σ is 0


def test_the_plant_flies_a_thrust_linear_in_force():
    """thrust_map linear: a vehicle of mass m hovering at 0.35 has U1 = m·g·thrust/0.35."""
    params = plant.PlantParams(linear_full_thrust_n=0.9 * 9.81 / 0.35, mass_kg=0.9)
    np.testing.assert_allclose(params.hover_thrust(), 0.35)
    state = plant.initial_state(params, np.array([0.0, 0.0, -1.0]))
    level = plant.PlantCommand(
        np.zeros(1), np.zeros(1), np.zeros(1), np.full(1, 0.35 * 1.1), np.ones(1, bool)
    )
    for _ in range(50):  # 1 s at 10 % more thrust than hover: climbs at ≈ 0.981 m/s²
        state = plant.step(params, state, level)
    assert state.velocity_ned_m_s[0, 2] == pytest.approx(-0.981 * (1.0 - 0.04), rel=0.02)


def test_the_search_never_ends_worse_than_its_start():
    """The start is flown first; a budget of 1 flies only it."""
    config = Config()
    problem = evaluate.Problem(config, evaluate.draw_vehicles(config, 2, 1), 1, scenarios=FEW)
    flown: list[list[space.Gains]] = []

    def evaluate_population(candidates):
        flown.append(list(candidates))
        return objective.candidate_objectives(problem, candidates)

    sp, start = space.search_space(config), space.gains_of(config)
    only = search.search(sp, start, evaluate_population, 1, 1)
    assert only.best == start and only.evaluations == 1 and flown == [[start]]
    result = search.search(sp, start, evaluate_population, 21, 1)
    assert flown[1][0] == start and result.evaluations == 21
    assert result.best_objective <= result.start_objective
    assert result.start_objective == only.start_objective


def test_the_search_never_trades_the_identified_vehicle_for_the_monte_carlo():
    """A synthetic landscape whose objective keeps falling away from the start while the
    identified vehicle's cost (the second column) rises: the result stays at the start,
    and every candidate it could have chosen instead was one that made that cost worse."""
    config = Config()
    sp, start = space.search_space(config), space.gains_of(config)
    origin = sp.encode(start)
    seen = []

    def evaluate_population(candidates):
        distance = np.array([np.linalg.norm(sp.encode(c) - origin) for c in candidates])
        seen.extend(distance)
        return np.stack([1.0 - distance, 1.0 + distance], axis=1)

    result = search.search(sp, start, evaluate_population, 31, 1)
    assert result.best == start and result.best_objective == result.start_objective == 1.0
    assert max(seen) > 0.0  # it did fly other candidates, each better on the objective alone


def test_same_seed_same_result_however_the_generations_are_chunked():
    config = issue_vehicle(8)
    one = run.tune(config, budget=21, seed=3, samples=2, chunks=1)
    three = run.tune(config, budget=21, seed=3, samples=2, chunks=3)
    other_seed = run.tune(config, budget=21, seed=4, samples=2, chunks=1)
    assert one.result == three.result
    assert dump_yaml(one.config) == dump_yaml(three.config)
    assert other_seed.result.best_by_batch != one.result.best_by_batch


def test_one_and_two_dask_workers_and_a_scheduler_tune_the_same_as_this_process():
    """A LocalCluster of 1 and of 2 worker processes, and an existing cluster reached by its
    scheduler's address (``--scheduler``): the same tuned gains, bit for bit."""
    from distributed import LocalCluster

    config = issue_vehicle(8)
    here = run.tune(config, budget=11, seed=2, samples=2, chunks=2)
    for workers in (1, 2):
        with run.dask_evaluator(None, workers) as (map_chunks, threads):
            assert threads == workers
            there = run.tune(config, 11, 2, 2, map_chunks, threads)
        assert there.result == here.result
    with (
        LocalCluster(n_workers=1, threads_per_worker=2, dashboard_address=None) as cluster,
        run.dask_evaluator(cluster.scheduler_address, 0) as (map_chunks, threads),
    ):
        assert threads == 2
        remote = run.tune(config, 11, 2, 2, map_chunks, threads)
    assert remote.result == here.result


def test_tune_improves_a_mis_tuned_vehicle_markedly():
    """The issue's vehicle flown with horizon 8 (its N_L + 2 is 12): the default gains ring
    and overshoot; a small search cuts the Monte Carlo objective by more than half, and the
    nominal unit ramp (ramp_1) meets the issue's limits."""
    outcome = run.tune(issue_vehicle(8), budget=41, seed=1, samples=4, chunks=1)
    r = outcome.result
    print(f"objective {r.start_objective:.3f} → {r.best_objective:.3f}; {r.best}")
    assert r.best_objective < 0.5 * r.start_objective
    ramp = [s.name for s in SCENARIOS].index("ramp_1")
    after = outcome.nominal_after
    assert after.overshoot_cm[0, ramp, 0] <= 5.0 and after.sse_cm[0, ramp, 0] <= 1.0
    assert after.tilt_std_deg[0, ramp, 0] <= 2.0
    assert outcome.nominal_before.overshoot_cm[0, ramp, 0] > 5.0


def test_on_the_default_configuration_tune_is_not_worse():
    """The paper's vehicle with the default gains: the Monte Carlo objective is no higher,
    and the nominal vehicle's total ITAE within 5 % (issue 8)."""
    outcome = run.tune(Config(), budget=21, seed=1, samples=3, chunks=1)
    r = outcome.result
    assert r.best_objective <= r.start_objective
    before, after = outcome.nominal_before.itae.sum(), outcome.nominal_after.itae.sum()
    print(f"objective {r.start_objective:.4f} → {r.best_objective:.4f}; ITAE {before} → {after}")
    assert after <= 1.05 * before


def _cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "madrc_offboard", "tune", *args],
        capture_output=True,
        text=True,
        timeout=300,
    )


def test_the_cli_writes_a_tuned_configuration_that_loads(tmp_path):
    """On a LocalCluster of 2 workers; the table on stdout and in the file's header."""
    source = tmp_path / "vehicle.yaml"
    source.write_text(dump_yaml(issue_vehicle(8)))
    out = tmp_path / "out" / "tuned.yaml"
    done = _cli("--config", str(source), "--out", str(out), "--budget", "11", "--samples", "2")
    assert done.returncode == 0, done.stderr
    tuned = load_config(out)
    text = out.read_text()
    for scenario in ("ramp_1", "step", "disturbance"):
        assert scenario in done.stdout and f"# {scenario}" in text
    assert "Monte Carlo mean" in done.stdout and "# objective" in text
    assert tuned.vehicle == issue_vehicle(8).vehicle  # the model is untouched
    assert "11 candidates; the start" in done.stderr  # the progress bar


def test_the_cli_defaults_are_the_tuners():
    from madrc_offboard import cli

    assert cli.DEFAULT_TUNE_BUDGET == run.DEFAULT_BUDGET
    assert cli.DEFAULT_TUNE_SAMPLES == run.DEFAULT_SAMPLES


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (("--config", "/nonexistent/vehicle.yaml"), "cannot be read"),
        (("--config", "{good}", "--budget", "0"), "--budget must be >= 1"),
        (("--config", "{bad}"), "kp"),
    ],
)
def test_bad_input_is_one_line_and_exit_2(tmp_path, args, message):
    (tmp_path / "good.yaml").write_text("vehicle: {mass_kg: 0.7}\n")
    (tmp_path / "bad.yaml").write_text("controller: {horizontal: {madrc: {kp: -1}}}\n")
    args = [a.format(good=tmp_path / "good.yaml", bad=tmp_path / "bad.yaml") for a in args]
    done = _cli(*args, "--out", str(tmp_path / "tuned.yaml"))
    assert done.returncode == 2
    assert message in done.stderr and len(done.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "tuned.yaml").exists()
