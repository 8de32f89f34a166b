"""The tick budget's decisions (issue 9), pure: measured seconds in, verdicts out."""

import pytest

from madrc_offboard.budget import PRIOR_TICK_S, SUSTAINED_S, TickBudget
from madrc_offboard.commands import FlightRefused
from madrc_offboard.config import parse_config


def _budget(share: float = 0.5) -> TickBudget:
    return TickBudget(parse_config(f"service: {{tick_budget: {share}}}\n").service, 50.0)


def _seconds(budget: TickBudget, n: int, load: float, committed: int, late: int = 0):
    verdicts = []
    for _ in range(n):
        budget.batch(50 * max(committed, 1), 50 * committed, late)
        verdicts.append(budget.second(load, committed))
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
    assert [v.shed for v in verdicts] == [False] * (SUSTAINED_S - 1) + [True] * 3
    with pytest.raises(FlightRefused, match="no new take-off or mission"):
        budget.check_mission()
    _seconds(budget, 2, 0.2, 3)  # calm, but not long enough after a sustained overrun
    with pytest.raises(FlightRefused, match="overrun"):
        budget.check_takeoff(3, 1)
    _seconds(budget, 10, 0.2, 3)  # recovered
    budget.check_mission()
    budget.check_takeoff(3, 1)
