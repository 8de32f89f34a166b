"""The tick budget's decisions (issue 9), pure: measured seconds in, verdicts out."""

import math
import os
import subprocess
import sys
import time

import pytest

from madrc_offboard.budget import (
    MACHINE_SHARE,
    PRIOR_TICK_S,
    RECOVERED_S,
    SUSTAINED_S,
    TickBudget,
)
from madrc_offboard.commands import FlightRefused
from madrc_offboard.config import parse_config
from madrc_offboard.fleet import machine_cpu, spare_cores


def _budget(share: float = 0.5) -> TickBudget:
    return TickBudget(parse_config(f"service: {{tick_budget: {share}}}\n").service, 50.0)


def _seconds(
    budget: TickBudget,
    n: int,
    load: float,
    committed: int,
    late: int = 0,
    shed_landing: int = 0,
    sheddable: int = 1,
):
    verdicts = []
    for _ in range(n):
        budget.batch(50 * max(committed, 1), 50 * committed, late)
        verdicts.append(budget.second(load, committed, None, shed_landing, sheddable))
    return verdicts


def test_a_takeoff_is_refused_past_the_budget_with_the_figures():
    budget = _budget(0.5)
    _seconds(budget, 5, 0.1, 0)  # idle: 10 % of a core
    budget.check_takeoff(0, 1)
    fits = int((0.5 - 0.1) / (PRIOR_TICK_S * 50))  # the prior cost, before any is learnt
    budget.check_takeoff(fits - 1, 1)
    with pytest.raises(FlightRefused, match=r"cannot serve \d+ vehicles at 50 Hz.*before any"):
        budget.check_takeoff(fits, 1)


def test_the_cost_is_learnt_from_the_load_above_idle():
    budget = _budget(0.9)
    _seconds(budget, 5, 0.1, 0)
    _seconds(budget, 30, 0.1 + 10 * 50 * 0.001, 10)  # 10 vehicles at 1 ms a tick
    assert budget.figures()["tick_ms"] == pytest.approx(1.0, rel=0.05)
    budget.check_takeoff(10, 5)  # 0.1 + 15 × 5 % = 85 %
    with pytest.raises(FlightRefused, match="cannot serve 17 vehicles"):
        budget.check_takeoff(10, 7)


def test_a_transient_overrun_is_counted_and_a_sustained_one_sheds():
    budget = _budget(0.5)
    _seconds(budget, 3, 0.1, 0)
    assert not _seconds(budget, 1, 0.2, 5, late=9)[0].transient  # a hiccup: 9 of 250 late
    assert _seconds(budget, 1, 0.2, 5, late=40)[0].transient  # 40 of 250 ticks late
    assert budget.figures()["overruns"] == 1 and budget.figures()["late_ticks"] == 49
    calm = _seconds(budget, 1, 0.2, 5)[0]
    assert not calm.transient and not calm.shed
    budget.check_takeoff(5, 1)  # a transient overrun is said and counted, nothing more
    verdicts = _seconds(budget, SUSTAINED_S + 2, 0.7, 5)  # past the budget, second after second
    assert [v.shed > 0 for v in verdicts] == [False] * (SUSTAINED_S - 1) + [True] * 3
    with pytest.raises(FlightRefused, match="no new take-off or mission"):
        budget.check_mission()
    _seconds(budget, 2, 0.2, 3)  # calm, but not long enough after a sustained overrun
    with pytest.raises(FlightRefused, match="overrun"):
        budget.check_takeoff(3, 1)
    _seconds(budget, 10, 0.2, 3)  # recovered
    budget.check_mission()
    budget.check_takeoff(3, 1)


def test_a_shed_lands_what_the_load_is_past_the_budget_and_waits_for_them_to_be_down():
    """A sustained overrun sheds as many vehicles as the load is past the budget at the
    learnt cost (one when only the ticks are late), then none while those are still
    landing — they cost their ticks until they are down, and a verdict a second blind to
    them shed every one of 50 vehicles whose ticks other processes had made late."""
    budget = _budget(0.5)
    _seconds(budget, 5, 0.1, 0)
    _seconds(budget, 10, 0.1 + 8 * 50 * 0.001, 8)  # 8 vehicles at 1 ms a tick: 5 % each
    assert budget.figures()["tick_ms"] == pytest.approx(1.0, rel=0.05)
    over = _seconds(budget, SUSTAINED_S, 0.66, 8)  # 16 % past the budget
    per_vehicle = budget.figures()["tick_ms"] / 1000 * 50  # learnt meanwhile: 1.1-1.4 ms
    expected = math.ceil(0.16 / per_vehicle)
    assert 2 <= expected <= 4
    assert [v.shed for v in over] == [0] * (SUSTAINED_S - 1) + [expected]
    assert over[-1].fields["load"] == 0.66
    landing = _seconds(budget, 5, 0.66, 8, shed_landing=expected)  # still over: landing
    assert all(v.transient for v in landing) and [v.shed for v in landing] == [0] * 5
    assert _seconds(budget, 1, 0.66, 4)[0].shed >= 2  # down, and still past it: shed again


def test_late_ticks_within_the_budget_shed_one_at_a_time_while_it_helps():
    """Late ticks with the load under the budget: one vehicle is shed, and another once
    it is down only if the share of late ticks has fallen since; when it has not, the
    lateness is the machine's — nothing more is landed for it, missions stay stopped,
    and a load past the budget still sheds."""
    budget = _budget(0.5)
    _seconds(budget, 5, 0.1, 0)
    # all six still taking off: none can be shed, and the lateness is not judged on them
    assert [v.shed for v in _seconds(budget, 4, 0.3, 6, late=90, sheddable=0)] == [0] * 4
    assert not budget.figures()["futile"]
    first = _seconds(budget, 1, 0.3, 6, late=90)  # 30 % of 300 flown ticks late
    assert [v.shed for v in first] == [1]
    assert [v.shed for v in _seconds(budget, 3, 0.3, 6, late=90, shed_landing=1)] == [0] * 3
    helped = _seconds(budget, 1, 0.28, 5, late=40)[0]  # down: 16 % of 250 late, fewer
    assert helped.shed == 1 and not helped.fields["futile"]
    _seconds(budget, 2, 0.26, 5, late=40, shed_landing=1)
    futile = _seconds(budget, 3, 0.26, 4, late=36)  # down, and 18 % of 200: no better
    assert [v.shed for v in futile] == [0] * 3 and all(v.fields["futile"] for v in futile)
    assert budget.figures()["futile"] and budget.figures()["overrun"]
    with pytest.raises(FlightRefused, match="not this fleet's cost"):
        budget.check_mission()
    assert _seconds(budget, 1, 0.62, 4, late=36)[0].shed >= 1  # past the budget: it sheds
    _seconds(budget, RECOVERED_S, 0.2, 3)  # calm: recovered, the verdict forgotten
    assert not budget.figures()["futile"] and not budget.figures()["overrun"]


def test_a_takeoff_is_refused_when_the_machine_has_no_cpu_to_spare():
    """The worker's own budget has room, but the machine's cores are busy elsewhere (an
    emulator, a GCS, the other worker): what the machine leaves idle, shared among the
    workers, bounds the take-offs — those accepted since it was measured count too."""
    config = parse_config("service: {tick_budget: 0.9}\n").service
    budget = TickBudget(config, 50.0, workers=2)
    per_vehicle = PRIOR_TICK_S * 50  # 2 % of a core
    for _ in range(3):
        budget.second(0.05, 0, spare_cores=0.5)  # half a core idle on the machine
    room = MACHINE_SHARE * 0.5 / 2  # 20 % of a core for this worker
    budget.check_takeoff(0, int(room / per_vehicle))  # 10 vehicles fit …
    with pytest.raises(FlightRefused, match=r"the machine cannot serve 11 more vehicles") as e:
        budget.check_takeoff(0, int(room / per_vehicle) + 1)  # … not 11
    assert "idle CPU is 50% of a core" in str(e.value) and "of 2" in str(e.value)
    # accepted but not yet measured: they take from the same room
    with pytest.raises(FlightRefused, match="the machine cannot serve 3 more"):
        budget.check_takeoff(8, 3)
    budget.second(0.05 + 8 * per_vehicle, 8, spare_cores=0.5 - 8 * per_vehicle)  # now measured
    assert budget.figures()["machine_spare_cores"] == pytest.approx(0.5 - 0.3 * 0.16)
    budget.check_takeoff(8, 1)
    # an idle machine: the worker's own budget is the bound, not the machine's
    idle = TickBudget(config, 50.0, workers=2)
    idle.second(0.05, 0, spare_cores=2.0)
    idle.check_takeoff(0, 40)
    with pytest.raises(FlightRefused, match="cannot serve 43 vehicles"):
        idle.check_takeoff(0, 43)


def test_the_cpu_of_niced_processes_counts_as_spare():
    """A busy process under ``nice``: its core is ours when we want it (the scheduler
    gives a nice-19 process a sliver of a contended core), so the machine's spare CPU
    counts it; a busy process at our own priority is not spare. Real processes, /proc."""

    def spare_while(nice: int) -> float:
        spinner = subprocess.Popen(
            [sys.executable, "-c", "while True: pass"],
            preexec_fn=lambda: os.nice(nice),
        )
        try:
            time.sleep(0.3)  # it is spinning
            before = machine_cpu()
            time.sleep(1.0)
            return spare_cores(before, machine_cpu())
        finally:
            spinner.kill()
            spinner.wait()

    assert os.nice(0) == 0, "the test runs at the default priority"
    niced, ours = spare_while(19), spare_while(0)
    assert niced - ours > 0.7, (niced, ours)  # the spinner's core: spare, then not
