"""The tick budget's decisions (issue 9), pure: measured seconds in, verdicts out."""

import math

import pytest

from madrc_offboard.budget import (
    BURST_SHARE,
    MACHINE_SHARE,
    MAX_PRIOR_SCALE,
    MIN_TICK_S,
    NOMINAL_STEP_S,
    PRIOR_TICK_S,
    RECOVERED_S,
    SUSTAINED_S,
    WARMUP_S,
    TickBudget,
    prior_tick_s,
)
from madrc_offboard.commands import FlightRefused
from madrc_offboard.config import parse_config


def _budget(share: float = 0.5, late_ms: float = 20.0) -> TickBudget:
    """A budget of ``share`` of a core; ``late_ms`` 20 (the most): the load and machine
    rules are tested with the latency bound out of their way."""
    config = parse_config(f"service: {{tick_budget: {share}, tick_late_ms: {late_ms}}}\n")
    return TickBudget(config.service, 50.0)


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


def test_the_prior_follows_the_machines_speed_and_never_drops_below_its_floor():
    """A machine that runs the core's float step twice as slowly as NOMINAL_STEP_S is
    judged at twice the prior before any tick is measured; a faster one, or none measured,
    at the prior; a calibration held off its core (100×) at MAX_PRIOR_SCALE of it."""
    assert prior_tick_s(2 * NOMINAL_STEP_S) == pytest.approx(2 * PRIOR_TICK_S)
    assert prior_tick_s(0.5 * NOMINAL_STEP_S) == PRIOR_TICK_S
    assert prior_tick_s(100 * NOMINAL_STEP_S) == pytest.approx(MAX_PRIOR_SCALE * PRIOR_TICK_S)
    for unmeasured in (None, math.nan, math.inf, 0.0, -1.0):
        assert prior_tick_s(unmeasured) == PRIOR_TICK_S, unmeasured


def test_a_slow_machine_takes_fewer_takeoffs_before_any_tick_is_measured():
    """Take-offs asked together are judged on the prior: on a machine stepping at twice
    NOMINAL_STEP_S, half as many fit the burst (the slow hour: 15 of 50 accepted at the
    bare prior on two workers, their ticks late, two landed again)."""
    config = parse_config("service: {tick_late_ms: 5}\n")
    fast = TickBudget(config.service, 50.0, step_s=NOMINAL_STEP_S)
    slow = TickBudget(config.service, 50.0, step_s=2 * NOMINAL_STEP_S)
    for budget in (fast, slow):
        _seconds(budget, 5, 0.0, 0)
    assert fast.capacity() == int(BURST_SHARE * 0.005 / PRIOR_TICK_S + 1e-9) == 10
    assert slow.capacity() == 5
    slow.check_takeoff(4, 1)
    with pytest.raises(FlightRefused, match=r"0\.80 ms a tick each, before any is measured"):
        slow.check_takeoff(5, 1)
    figures = slow.figures()
    assert figures["step_us"] == pytest.approx(70.0) and not figures["tick_learned"]
    slow.calibrate(NOMINAL_STEP_S)  # timed again at a take-off: the machine is fast now
    assert slow.capacity() == 10 and slow.figures()["step_us"] == pytest.approx(35.0)


def test_a_tick_learnt_is_not_replaced_by_a_calibration():
    budget = _budget(0.8)
    _seconds(budget, 5, 0.02, 0)
    _seconds(budget, 30, 0.02 + 10 * 50 * 0.001, 10)  # 10 vehicles at 1 ms a tick
    budget.calibrate(3 * NOMINAL_STEP_S)
    figures = budget.figures()
    assert figures["tick_learned"] and figures["tick_ms"] == pytest.approx(1.0, rel=0.05)
    assert figures["step_us"] == pytest.approx(105.0)


def test_the_cost_is_learnt_from_the_load_above_idle():
    budget = _budget(0.8)
    _seconds(budget, 5, 0.02, 0)
    _seconds(budget, 30, 0.02 + 10 * 50 * 0.001, 10)  # 10 vehicles at 1 ms a tick
    assert budget.figures()["tick_ms"] == pytest.approx(1.0, rel=0.05)
    budget.check_takeoff(10, 5)  # 0.02 + 15 × 5 % = 77 %
    with pytest.raises(FlightRefused, match="cannot serve 16 vehicles"):
        budget.check_takeoff(10, 6)


def test_a_takeoff_is_refused_when_a_burst_of_samples_would_be_answered_late():
    """A fleet behind one emulator or router sends a period's samples together, and the
    worker answers them one after another: the last one waits for every tick before it.
    Within the CPU budget, a worker past BURST_SHARE of tick_late_ms refuses, with the
    figures (at 0.3 ms a vehicle, 25 per worker were answered 7.5 ms late and more)."""
    budget = _budget(0.9, late_ms=5.0)
    _seconds(budget, 5, 0.02, 0)  # the vehicles on the ground: 0.4 ms a period
    _seconds(budget, 30, 0.02 + 10 * 50 * 0.0003, 10)  # 10 vehicles at 0.3 ms a tick
    assert budget.figures()["tick_ms"] == pytest.approx(0.3, rel=0.05)
    fits = int((BURST_SHARE * 0.005 - 0.0004) / budget.tick_s)  # 12
    assert budget.figures()["capacity"] == fits
    budget.check_takeoff(10, fits - 10)  # load 0.02 + 12 × 1.5 % = 38 %: the budget's fine
    with pytest.raises(FlightRefused, match=rf"cannot answer {fits + 1} vehicles within") as e:
        budget.check_takeoff(10, fits - 9)
    assert "service.tick_late_ms (5 ms)" in str(e.value)
    assert f"it answers {fits}" in str(e.value) and "measured" in str(e.value)
    # a worker allowed later answers: twice the room, more than twice the vehicles
    patient = _budget(0.9, late_ms=10.0)
    _seconds(patient, 5, 0.02, 0)
    _seconds(patient, 30, 0.02 + 10 * 50 * 0.0003, 10)
    assert patient.figures()["capacity"] > 2 * fits
    patient.check_takeoff(10, 2 * fits - 10)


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


def test_late_ticks_within_the_budget_shed_what_the_machine_lacks_or_one_at_a_time():
    """Late ticks with the load under the budget: on a machine short of CPU the fleet
    is part of the demand, and this worker's share of the shortfall is shed; on one
    with CPU idle, one vehicle at a time, each once the last is down (its cause said,
    missions stopped); a load past the budget sheds its excess whatever the machine."""
    config = parse_config("service: {tick_budget: 0.5}\n").service
    budget = TickBudget(config, 50.0, workers=2)
    for _ in range(5):
        budget.second(0.1, 0, spare_cores=0.1)
    for _ in range(10):  # 8 vehicles at 1 ms a tick, the machine all but full
        budget.batch(400, 400, 0)
        budget.second(0.1 + 8 * 50 * 0.001, 8, spare_cores=0.1)

    def seconds(n, spare, late=60, shed_landing=0, sheddable=8, load=0.3):
        verdicts = []
        for _ in range(n):
            budget.batch(400, 400, late)
            verdicts.append(budget.second(load, 8, spare, shed_landing, sheddable))
        return verdicts

    # all still taking off: none can be shed
    assert [v.shed for v in seconds(SUSTAINED_S + 1, 0.1, sheddable=0)] == [0] * 4
    short = seconds(1, 0.1)[0]  # 0.15 cores short, shared by 2 workers
    per_vehicle = budget.figures()["tick_ms"] / 1000 * 50  # as learnt meanwhile
    assert short.fields["cause"] == "machine"
    assert short.shed == math.ceil((0.25 - 0.1) / 2 / per_vehicle - 1e-9) >= 2
    assert [v.shed for v in seconds(3, 0.1, shed_landing=short.shed)] == [0] * 3
    for _ in range(RECOVERED_S + 1):  # calm
        budget.second(0.2, 8, 1.2)
    assert not budget.figures()["overrun"] and budget.figures()["cause"] is None
    idle = seconds(SUSTAINED_S, 1.2)  # late, and over a core idle
    assert [v.shed for v in idle] == [0] * (SUSTAINED_S - 1) + [1]
    assert idle[-1].fields["cause"] == "late" and budget.figures()["overrun"]
    assert [v.shed for v in seconds(3, 1.2, shed_landing=1)] == [0] * 3  # it is landing
    assert seconds(1, 1.2)[0].shed == 1  # down, still late: the next one
    with pytest.raises(FlightRefused, match=r"late with 1\.\d\d cores idle on the machine"):
        budget.check_mission()
    past = seconds(1, 1.2, load=0.62)[0]  # past the budget: its excess, whatever the machine
    per_vehicle = budget.figures()["tick_ms"] / 1000 * 50
    assert past.fields["cause"] == "load" and past.shed == math.ceil(0.12 / per_vehicle - 1e-9)


def test_a_takeoff_is_refused_when_the_machine_has_no_cpu_to_spare():
    """The worker's own budget has room, but the machine's cores are busy elsewhere (an
    emulator, a GCS, the other worker): what the machine leaves idle, shared among the
    workers, bounds the take-offs — those accepted since it was measured count too."""
    config = parse_config("service: {tick_budget: 0.9, tick_late_ms: 20}\n").service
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
    # measured while those 8 still take off (accepted under SETTLE_S ago): their cost is
    # not in the measurement, so they still count — 68 were accepted for a machine whose
    # idle CPU was measured before their take-offs had begun to cost it
    taking_off = TickBudget(config, 50.0, workers=2)
    for _ in range(3):
        taking_off.second(0.05, 0, spare_cores=0.5)
    taking_off.second(0.06, 8, spare_cores=0.48, settled=0)
    with pytest.raises(FlightRefused, match="the machine cannot serve 3 more"):
        taking_off.check_takeoff(8, 3)
    taking_off.second(0.06 + 8 * per_vehicle, 8, spare_cores=0.48 - 8 * per_vehicle, settled=8)
    taking_off.check_takeoff(8, 1)
    # an idle machine: the worker's own budget is the bound, not the machine's
    half = parse_config("service: {tick_budget: 0.5, tick_late_ms: 20}\n").service
    idle = TickBudget(half, 50.0, workers=2)
    for _ in range(3):  # past its start-up
        idle.second(0.05, 0, spare_cores=2.0)
    idle.check_takeoff(0, 22)  # 5 % + 22 × 2 %
    with pytest.raises(FlightRefused, match="cannot serve 23 vehicles"):
        idle.check_takeoff(0, 23)


def test_a_workers_start_up_is_not_its_idle_load():
    """The first WARMUP_S seconds of a worker carry its start-up (links, logs, imports):
    not its idle load — measured so, 6 % against 2 % a take-off as the daemon started
    was refused under a budget it fits."""
    budget = _budget(0.05)
    budget.second(0.06, 0)  # starting up
    budget.check_takeoff(0, 1)  # 0 + 2 % of the prior: it fits
    for _ in range(WARMUP_S - 1):
        budget.second(0.06, 0)
    assert budget.figures()["idle_load"] is None
    _seconds(budget, 3, 0.02, 0)
    assert budget.figures()["idle_load"] == pytest.approx(0.02)
    budget.check_takeoff(0, 1)
    with pytest.raises(FlightRefused, match="cannot serve 2 vehicles"):
        budget.check_takeoff(0, 2)


def test_the_cost_is_learnt_without_an_idle_second_to_measure():
    """Take-offs asked as the worker started: no idle load was measured, and the whole
    load is charged to the flying vehicles (the safe side), not left at the prior."""
    budget = _budget(0.9)
    _seconds(budget, 10, 0.25, 10)  # 10 vehicles from the first second: 0.5 ms a tick
    assert budget.figures()["idle_load"] is None
    assert budget.figures()["tick_ms"] == pytest.approx(0.5, rel=0.05)


def test_a_load_under_the_idle_one_does_not_make_ticks_free():
    """The idle load measured with many vehicles streaming, then most of them gone: the
    load reads under it for hours, and the learnt cost must not decay to zero (the
    capacity and the shed count divide by it)."""
    budget = _budget(0.9)
    _seconds(budget, 5, 0.30, 0)  # 150 vehicles on the ground at 50 Hz
    _seconds(budget, 3000, 0.05, 2)  # they are gone; two fly
    assert budget.tick_s >= MIN_TICK_S
    assert budget.figures()["capacity"] > 0
    assert budget.shed_count(0.1) >= 1


def test_the_vehicles_on_the_ground_are_measured_while_others_fly():
    """Take-offs asked as the worker started, beside vehicles on the ground: their load,
    measured each second (their links read, their watch), is neither a flying vehicle's
    tick nor free — it takes its share of every period's burst. At 100 vehicles on two
    workers, 40 on the ground took 1.6 ms of each worker's period."""
    budget = _budget(0.9, late_ms=5.0)
    for _ in range(10):  # 10 fly at 0.25 ms a tick; 40 on the ground take 8 % of a core
        budget.batch(500, 500, 0)
        budget.second(0.08 + 10 * 50 * 0.00025, 10, None, 0, 1, None, ground=0.08)
    figures = budget.figures()
    assert figures["tick_ms"] == pytest.approx(0.25, rel=0.05)  # the flying ones' alone
    assert figures["ground_load"] == pytest.approx(0.08, rel=0.05)
    on_the_ground_s = 0.08 / 50  # 1.6 ms of each period
    assert budget.burst_s(0) == pytest.approx(on_the_ground_s, rel=0.05)
    fits = int((BURST_SHARE * 0.005 - on_the_ground_s) / budget.tick_s + 1e-9)  # 9
    assert figures["capacity"] == fits
    budget.check_takeoff(0, fits)
    with pytest.raises(FlightRefused, match=r"1\.6 ms for the vehicles on the ground"):
        budget.check_takeoff(10, fits - 9)
    # without the ground's measurement, all of it was charged to the flying ticks
    blind = _budget(0.9, late_ms=5.0)
    _seconds(blind, 10, 0.08 + 10 * 50 * 0.00025, 10)
    assert blind.figures()["tick_ms"] == pytest.approx(0.41, rel=0.05)


def test_an_idle_second_is_the_workers_own_load_less_the_grounds():
    budget = _budget(0.9)
    for _ in range(WARMUP_S + 10):
        budget.batch(0, 0, 0)
        budget.second(0.10, 0, None, 0, 1, None, ground=0.06)
    assert budget.figures()["idle_load"] == pytest.approx(0.04, rel=0.01)
    assert budget.projected_load(0) == pytest.approx(0.10, rel=0.01)  # not 0.16


def test_the_vehicles_taking_off_leave_the_grounds_load():
    """Take-offs judged on a ground load measured with them still on it: their own share
    of it goes as they take off, and is not counted twice (as ground and as flying)."""
    budget = _budget(0.9, late_ms=5.0)
    budget.note_ground(0.08)  # 40 on the ground: 1.6 ms of each period
    room_s = BURST_SHARE * 0.005
    counted_twice = int((room_s - 0.08 / 50) / PRIOR_TICK_S + 1e-9)  # 6
    assert budget.capacity() == counted_twice
    # all 40 taking off: none stays on the ground
    alone = int(room_s / PRIOR_TICK_S + 1e-9)  # 10
    budget.check_takeoff(0, alone, on_the_ground=alone)
    with pytest.raises(FlightRefused, match="cannot answer"):
        budget.check_takeoff(0, alone + 1, on_the_ground=alone + 1)
    # 7 of 40 leave: the 33 staying take 1.32 ms — 6 fit, 7 do not
    budget.check_takeoff(0, 6, on_the_ground=40)
    with pytest.raises(FlightRefused, match=r"1\.3 ms for the vehicles on the ground"):
        budget.check_takeoff(0, 7, on_the_ground=40)


def test_a_takeoff_is_refused_when_the_vehicles_flying_are_answered_late():
    """The model of a period's burst accepts what a tick each would answer in time; how
    late the vehicles flying are answered is measured too (the machine's other processes
    and the worker's other work are in it): past BURST_SHARE of tick_late_ms, a take-off
    is refused with the measured figure, and the capacity says how many fit by it. At 100
    vehicles on 2 workers, the 6 each the model accepted were answered 6.8 ms late."""
    budget = _budget(0.9, late_ms=5.0)
    _seconds(budget, 5, 0.02, 0)
    for _ in range(30):  # 6 fly at 0.3 ms a tick; a second's batches in 3 ms but one
        for k in range(50):
            budget.batch(6, 6, 0, 0.003 if k else 0.009)
        budget.second(0.02 + 6 * 50 * 0.0003, 6, None, 0, 1, 6)
    figures = budget.figures()
    assert figures["answer_ms"] == pytest.approx(3.0)  # the p99, not the one hiccup
    # the model: room for (4.0 − 0.4) / 0.3 = 12; the measurement: 6 + (4.0 − 3.0) / 0.3
    assert figures["capacity"] == 9
    budget.check_takeoff(6, 3)
    with pytest.raises(FlightRefused, match=r"answered 3\.0 ms after their samples") as e:
        budget.check_takeoff(6, 4)
    assert "it answers 9 (it flies 6)" in str(e.value)
    # a second answered late counts at once; calm ones bring it down smoothly
    for _ in range(50):
        budget.batch(6, 6, 0, 0.0045)
    budget.second(0.02 + 6 * 50 * 0.0003, 6, None, 0, 1, 6)
    assert budget.figures()["answer_ms"] == pytest.approx(4.5)
    assert budget.figures()["capacity"] == 4  # fewer than it flies: nothing more fits
    with pytest.raises(FlightRefused, match=r"answered 4\.5 ms"):
        budget.check_takeoff(6, 1)
    _seconds(budget, 1, 0.02, 0)  # they landed: the measurement was of them
    assert budget.figures()["answer_ms"] is None
    budget.check_takeoff(0, 6)


def test_the_watch_of_the_vehicles_on_the_ground_is_not_in_the_burst():
    """The vehicles on the ground cost their links' reading, in the burst of samples, and
    their supervisors' watch, which runs after the setpoints of the batch it rides on:
    the watch counts in the load, not in the time to answer a burst."""
    budget = _budget(0.9, late_ms=5.0)
    for _ in range(10):  # 75 on the ground: 10 % of a core, 4 % of it their watch
        budget.batch(0, 0, 0)
        budget.second(0.10, 0, None, 0, 1, None, ground=0.10, watch=0.04)
    figures = budget.figures()
    assert figures["ground_load"] == pytest.approx(0.10) and figures["watch_load"] == 0.04
    assert budget.burst_s(0) == pytest.approx(0.06 / 50)  # 1.2 ms, not 2.0 ms
    assert budget.projected_load(0) == pytest.approx(0.10)
    fits = int((BURST_SHARE * 0.005 - 0.06 / 50) / PRIOR_TICK_S + 1e-9)  # 7
    assert figures["capacity"] == fits
    budget.check_takeoff(0, fits, on_the_ground=75)
    with pytest.raises(FlightRefused, match="cannot answer"):
        budget.check_takeoff(0, fits + 1, on_the_ground=75)


def test_the_grounds_reads_leave_the_burst_once_the_answers_are_measured():
    """The vehicles on the ground fill a period's burst by the model (their reads, at
    M = 150: 4.7-6.2 ms of it, and none flew): a worker flying nothing still lets one take
    off, to be measured, and once its answers are measured the model counts the worker's
    own idle load alone — what the ground's reads hold up is in the measurement."""
    budget = _budget(0.9, late_ms=5.0)
    for _ in range(WARMUP_S + 2):  # 75 on the ground: 25 % of a core, 5 ms of each period
        budget.batch(0, 0, 0)
        budget.second(0.27, 0, None, 0, 1, None, ground=0.25, watch=0.03)
    assert budget.burst_s(0) == pytest.approx((0.27 - 0.03) / 50)  # 4.8 ms: no room
    assert budget.capacity() == 0
    with pytest.raises(
        FlightRefused,
        match=r"cannot answer 2 vehicles.*it answers 0 \(it flies 0\), or one asked alone",
    ):
        budget.check_takeoff(0, 2, on_the_ground=75)
    budget.check_takeoff(0, 1, on_the_ground=75)  # one, to be measured, as it said
    with pytest.raises(FlightRefused, match=r"cannot answer 2 vehicles"):
        budget.check_takeoff(1, 1, on_the_ground=74)  # not a second before it is
    for _ in range(6):  # it flies, answered within 1.0 ms of its samples
        for _ in range(50):
            budget.batch(1, 1, 0, 0.001)
        budget.second(0.27 + 50 * 0.0005, 1, None, 0, 1, 1, ground=0.25, watch=0.03)
    assert budget.figures()["answer_ms"] == pytest.approx(1.0)
    assert budget.burst_s(0) == pytest.approx(0.02 / 50)  # the idle load's share alone
    assert budget.capacity() == 7  # (4.0 − 0.4) / 0.47 by the model, 1 + 3.0 / 0.47 measured
    budget.check_takeoff(1, 6, on_the_ground=74)
    with pytest.raises(FlightRefused, match=r"cannot answer 8 vehicles.* ms of its own\)"):
        budget.check_takeoff(1, 7, on_the_ground=74)
