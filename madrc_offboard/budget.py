"""The tick budget of one worker (issue 9): can it serve one more vehicle at 50 Hz, and
is it serving the ones it has?

Pure decisions over two measurements the worker takes:
- each batch of ticks: how many vehicles, and how many of them ticked late — more
  than ``service.tick_late_ms`` after their sample arrived or their deadline passed
  (the loop was busy elsewhere);
- each second: the CPU the worker's process used, as a share of one core, and how
  many vehicles it flies or has agreed to fly (``committed``).

The cost of a flying vehicle's tick is learnt from those seconds — the load above the
idle load (where one was measured) and the ground load, shared among the ticks of the
vehicles it flies — starting from PRIOR_TICK_S. The ground load is measured each second
too: the CPU the worker spent on its vehicles on the ground (reading their datagrams,
watching them). Learnt from idle seconds alone, it was not known when the take-offs came
as the worker started: at 100 vehicles on 2 workers, 40 on the ground took 1.6 ms of
each worker's period (8 % of a core), the 10 accepted on each at the prior overran, and
5 of 20 did not reach their hover in time.
A take-off is refused when the load it would bring passes ``service.tick_budget``, when
the worker could not answer its vehicles within ``service.tick_late_ms`` — by the model
of a period's samples arriving together (``burst_s``) or by how late its vehicles are
answered, measured (``answered_s``) — or while the worker is overrun, or when the
machine has not the CPU to spare for it: the cores left idle by every process on it (an
emulator, a GCS, the other workers), shared among the workers, less what the vehicles
accepted since the last measurement will take. The budget is a share of one core; on a
machine whose cores are busy elsewhere a worker gets less than that, and its vehicles
were all degraded (150 asked on 2 cores beside a 100-vehicle emulator: 68 accepted,
every one overran).

A second with late ticks past LATE_SHARE (and LATE_MIN), or a load past the budget,
is an overrun: said (a transient one) and counted;
SUSTAINED_S of them in a row stop new missions until RECOVERED_S calm seconds have
passed, and shed vehicles — the caller lands the newest take-offs: as many as the load
is past the budget (``shed_count``). A vehicle being landed is ticked until it is down
(5 s or so), so nothing more is shed until the ones shed are down: shedding one a
second, every one of 50 vehicles was landed, each second's verdict blind to the four
still landing.

Ticks late with the load within the budget: if the machine is short of CPU (under
MACHINE_SATURATED cores idle over the last seconds) the fleet is part of its demand,
and as many vehicles are shed as free this worker's share of the shortfall; if it has
CPU idle, one vehicle at a time (``cause`` ``late``: the worker's loop itself behind, a
burst of samples queued behind a batch, or another process's burst — which of them,
the figures of a second do not tell). Landing them is the safe side: judged to be the
machine's and left flying, 40 of 46 vehicles beside a 150-vehicle emulator, their
ticks up to 37 ms late, were ended by the oscillation guard.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from .commands import FlightRefused

PRIOR_TICK_S = 0.0004  # CPU per flying vehicle-tick before any is measured: decode, tick, log
# control.one.step of a hovering vehicle, warm, on the machine and in the hour whose
# flying ticks PRIOR_TICK_S covers (benchmarks/bench_tick.py: 33.8 µs; ticks 0.21-0.31 ms)
NOMINAL_STEP_S = 35e-6
# the slowest hour seen ran that step at 2x: past 3x, a timing held off its core
MAX_PRIOR_SCALE = 3.0
MIN_TICK_S = 0.00002  # the learnt cost's floor: what a tick cannot cost less than
LEARNED_AFTER_S = 3  # seconds with vehicles flying before their measured cost counts
SMOOTHING = 0.3  # of each second's figures into the running ones
# late ticks past this share of a second's ticks, and at least LATE_MIN of them: an
# overrun — one scheduler hiccup that makes a batch late is not (seen: 2-13 a second in a
# 6-vehicle fleet on a busy 2-core machine, every vehicle on its ramp limits)
LATE_SHARE = 0.05
LATE_MIN = 10
MACHINE_SHARE = 0.8  # of the machine's idle CPU a take-off may claim: the rest is margin
WARMUP_S = 2  # the first seconds of a worker: its start-up, not its idle load
SETTLE_S = 5.0  # after its take-off is accepted, a vehicle's cost is not all measured yet
SUSTAINED_S = 3  # overrun seconds in a row: missions stop, vehicles are shed
MACHINE_SATURATED = 0.25  # cores idle on the machine under which it is short of CPU
RECOVERED_S = 5  # seconds without an overrun before new missions are taken again
# of service.tick_late_ms a period's burst of ticks may take: the rest is the margin for
# the loop's other work and the machine's hiccups
BURST_SHARE = 0.8
ANSWER_QUANTILE = 0.99  # of a second's batches' answer times: the one a take-off is judged on


def prior_tick_s(step_s: float | None) -> float:
    """The cost of a flying vehicle-tick before any is measured: PRIOR_TICK_S, scaled by
    how much slower than NOMINAL_STEP_S this machine ran the core's float step when the
    worker last timed it (``step_s``, s; None: not measured), at most MAX_PRIOR_SCALE
    times and never below PRIOR_TICK_S. A
    flying tick costs about ten such steps whatever the hour (0.21-0.31 ms against
    34 µs; 0.65 ms against 68 µs in a slow hour), and take-offs asked together are
    judged on the prior alone: at the bare 0.40 ms, in that slow hour, 15 of 50 were
    accepted on two workers, their ticks went late, and two were landed again."""
    if step_s is None or not math.isfinite(step_s) or step_s <= 0.0:
        return PRIOR_TICK_S
    return PRIOR_TICK_S * min(max(step_s / NOMINAL_STEP_S, 1.0), MAX_PRIOR_SCALE)


@dataclass(frozen=True)
class Verdict:
    transient: bool = False  # this second was an overrun
    shed: int = 0  # … one of several in a row: land this many vehicles, the newest first
    fields: dict = field(default_factory=dict)


class TickBudget:
    def __init__(
        self, service, rate_hz: float, workers: int = 1, step_s: float | None = None
    ) -> None:
        """``step_s``: the core's float step on this machine (``prior_tick_s``)."""
        self.budget = service.tick_budget  # share of one core
        self.late_s = service.tick_late_ms / 1000.0
        self.rate_hz = rate_hz
        self.workers = workers  # the machine's idle CPU is shared among them
        self.spare_cores: float | None = None  # the machine's idle CPU, smoothed (cores)
        self.measured_committed = 0  # vehicles committed when spare_cores was measured
        self.ticks = 0  # this second's
        self.core_ticks = 0  # … of them, the ticks of vehicles we fly (all but the idle ones)
        self.late = 0
        self.overruns = 0  # seconds
        self.late_ticks = 0  # all time
        self.in_a_row = 0
        self.calm = RECOVERED_S
        self.load = 0.0  # share of a core, smoothed
        self.idle_load: float | None = None  # with no vehicle committed, less the ground's
        self.ground_load: float | None = None  # the vehicles on the ground's, smoothed
        self.watch_load = 0.0  # … of it, their watch's (run after a batch's setpoints)
        self.step_s = step_s
        self.tick_s = prior_tick_s(step_s)
        self.flying_for = 0
        self.shed = 0  # vehicles landed for it (counted by the caller)
        self.sustained = False  # a sustained overrun, not yet recovered from
        self.cause: str | None = None  # of the last sustained overrun: load, machine, late
        self.learned = False
        self.seconds = 0  # measured so far
        self.answers: list[float] = []  # this second's batches' answer times (s)
        # how late the vehicles flying are answered, measured (ANSWER_QUANTILE of a
        # second's batches; a rise taken at once, a fall smoothed), with how many of
        # them costing their full tick in it
        self.answer_s: float | None = None
        self.answer_vehicles = 0

    def calibrate(self, step_s: float | None) -> None:
        """The core's float step on this machine, timed again: the prior follows it until a
        tick is learnt (``prior_tick_s``)."""
        self.step_s = step_s
        if not self.learned:
            self.tick_s = prior_tick_s(step_s)

    def batch(self, ticks: int, core_ticks: int, late: int, answer_s: float | None = None) -> None:
        """A batch of ``ticks``, ``core_ticks`` of them of vehicles we fly, ``late`` of
        them late; ``answer_s``: when the last of its vehicles we fly was answered, after
        the sample or deadline it waited longest for (None: none flown)."""
        self.ticks += ticks
        self.core_ticks += core_ticks
        self.late += late
        if answer_s is not None:
            self.answers.append(answer_s)

    def second(
        self,
        load: float,
        committed: int,
        spare_cores: float | None = None,
        shed_landing: int = 0,
        sheddable: int = 1,
        settled: int | None = None,
        ground: float | None = None,
        watch: float = 0.0,
    ) -> Verdict:
        """The last second's figures (``spare_cores``: the machine's CPU left idle by
        every process, in cores, when it is known; ``shed_landing``: the vehicles shed
        before that are not down yet; ``sheddable``: how many could be landed now — none
        while they all are still taking off; ``settled``: how many of ``committed`` cost
        their full tick in this second's figures — a take-off accepted SETTLE_S ago or
        less streams, spools up and climbs first, and the machine's CPU it will take is
        not in the measurement yet; ``ground``: the share of a core of ``load`` spent on
        the vehicles on the ground, ``watch`` of it watching them); returns what to do
        about them."""
        if ground is not None:
            ground = min(max(ground, 0.0), load)
            self.note_ground(ground, watch)
        ground_now = 0.0 if ground is None else ground
        if spare_cores is not None:
            self.note_spare(spare_cores, committed if settled is None else settled)
        ticks, core_ticks, late = self.ticks, self.core_ticks, self.late
        self.ticks = self.core_ticks = self.late = 0
        answers, self.answers = self.answers, []
        self.late_ticks += late
        self.load += SMOOTHING * (load - self.load)
        self.seconds += 1
        if committed == 0:
            self.flying_for = 0
            self.answer_s, self.answer_vehicles = None, 0
            if self.seconds <= WARMUP_S:  # start-up's work (links, logs, imports) is not idle
                return Verdict()
            base = load - ground_now
            self.idle_load = (
                base
                if self.idle_load is None
                else self.idle_load + SMOOTHING * (base - self.idle_load)
            )
        else:
            self.flying_for += 1
            if self.flying_for > LEARNED_AFTER_S and core_ticks:
                # take-offs asked as the worker started leave no idle second to measure:
                # all of the load is the flying vehicles' then (an over-estimate, the
                # safe side: left at the 0.40 ms prior, the workers of a 150-vehicle run
                # took 10 each when they could answer 4-6 in time)
                measured = max(load - (self.idle_load or 0.0) - ground_now, 0.0) / core_ticks
                # a load under the idle one measured earlier (vehicles gone, their streams
                # slowed) reads as free ticks: never below MIN_TICK_S, which divides
                self.tick_s = max(self.tick_s + SMOOTHING * (measured - self.tick_s), MIN_TICK_S)
                self.learned = True
            if self.flying_for > LEARNED_AFTER_S and answers:
                self._note_answers(answers, committed if settled is None else settled)
        overrun = late > max(LATE_SHARE * ticks, LATE_MIN) or load > self.budget
        if not overrun:
            self.in_a_row = 0
            self.calm += 1
            if self.calm >= RECOVERED_S:
                self.sustained = False
                self.cause = None
            return Verdict()
        self.overruns += 1
        self.in_a_row += 1
        self.calm = 0
        fields = {
            "load": round(load, 3),
            "budget": self.budget,
            "late_ticks": late,
            "ticks": ticks,
            "in_a_row": self.in_a_row,
            "vehicles": committed,
        }
        sustained = self.in_a_row >= SUSTAINED_S
        self.sustained = self.sustained or sustained
        shed = 0
        if sustained:
            self.cause = self._cause(load)
            fields["cause"] = self.cause
            if self.spare_cores is not None:
                fields["spare_cores"] = round(self.spare_cores, 3)
        # the vehicles shed before still cost their ticks until they are down: their
        # relief is not in this second's figures yet
        if sustained and not shed_landing and sheddable:
            if self.cause == "load":
                shed = self.shed_count(load - self.budget)
            elif self.cause == "machine":  # this worker's share of the machine's shortfall
                shed = self.shed_count((MACHINE_SATURATED - self.spare_cores) / self.workers)
            else:  # one, and judged again once it is down
                shed = 1
        return Verdict(transient=True, shed=shed, fields=fields)

    def _note_answers(self, answers: list[float], vehicles: int) -> None:
        """A second's batches' answer times, ``vehicles`` flying at their full cost: the
        model of ``burst_s`` (every sample at once, a tick each) is checked against what
        happened — the machine's other processes, the worker's other work and its
        hiccups are in this one (at 100 vehicles on 2 workers, the 6 each accepted by the
        model were answered 6.8 ms late at p99, past the 5 ms they were accepted for)."""
        answers.sort()
        worst = answers[int(ANSWER_QUANTILE * (len(answers) - 1))]
        if self.answer_s is None or worst > self.answer_s:
            self.answer_s = worst
        else:
            self.answer_s += SMOOTHING * (worst - self.answer_s)
        self.answer_vehicles = vehicles

    def answered_s(self, vehicles: int) -> float | None:
        """How late ``vehicles`` flying would be answered, from the measurement: each one
        more than were measured a tick later (it may join the slowest batch); None before
        a measurement."""
        if self.answer_s is None:
            return None
        return self.answer_s + (vehicles - self.answer_vehicles) * self.tick_s

    def note_ground(self, ground: float, watch: float = 0.0) -> None:
        """The load of the vehicles on the ground (share of a core), measured: ``watch``
        of it their supervisors' watch, the rest reading their links."""
        watch = min(max(watch, 0.0), ground)
        if self.ground_load is None:
            self.ground_load, self.watch_load = ground, watch
            return
        self.ground_load += SMOOTHING * (ground - self.ground_load)
        self.watch_load += SMOOTHING * (watch - self.watch_load)

    def note_spare(self, spare_cores: float, measured_committed: int) -> None:
        """The machine's idle CPU (cores), measured with ``measured_committed`` vehicles'
        cost in it."""
        self.spare_cores = (
            spare_cores
            if self.spare_cores is None
            else self.spare_cores + SMOOTHING * (spare_cores - self.spare_cores)
        )
        self.measured_committed = measured_committed

    @property
    def overrun(self) -> bool:
        """A sustained overrun, or RECOVERED_S calm seconds not yet past one: no new
        take-off or mission (a transient one is said and counted, nothing more)."""
        return self.in_a_row >= SUSTAINED_S or (self.sustained and self.calm < RECOVERED_S)

    def _cause(self, load: float) -> str:
        """What a sustained overrun is seen to come from: ``load`` (past the budget: this
        worker's own), ``machine`` (the machine's CPU all but used), ``late`` (ticks late
        with CPU idle on the machine)."""
        if load > self.budget:
            return "load"
        if self.spare_cores is not None and self.spare_cores < MACHINE_SATURATED:
            return "machine"
        return "late"

    def shed_count(self, excess: float) -> int:
        """How many vehicles free ``excess`` (a share of a core) at the learnt cost of a
        tick: at least one."""
        per_vehicle = self.tick_s * self.rate_hz
        return max(1, math.ceil(excess / per_vehicle - 1e-9))

    def _base_load(self, leaving: float = 0.0) -> float:
        """What the worker costs besides its flying vehicles: its own idle load and its
        vehicles on the ground's (share of a core), ``leaving`` of them taking off."""
        return (self.idle_load or 0.0) + (self.ground_load or 0.0) * (1.0 - leaving)

    def projected_load(self, vehicles: int, leaving: float = 0.0) -> float:
        return self._base_load(leaving) + vehicles * self.tick_s * self.rate_hz

    def burst_s(self, vehicles: int, leaving: float = 0.0) -> float:
        """How long the worker takes to answer a period's samples when they arrive
        together — a fleet behind one emulator or router sends them in one burst, and a
        worker answers them one after another: the vehicles on the ground's share of a
        period (their datagrams are read too; their watch runs after the setpoints of the
        batch it rides on, not before them) and a tick for each of ``vehicles``. The
        last one is answered that late: tick_late_ms bounds it. ``leaving``: the share
        of the vehicles on the ground that are taking off (their ground load goes).

        Once the answers of vehicles flying are measured, the ground's reads are left to
        the measurement (``answered_s``: what they hold up is in it, and ``capacity`` is
        the fewer of the two): counted in both, they counted twice. Before, they count in
        the model: the prior tick (0.40 ms) may be half what the machine takes (0.7-1.0
        ms measured on a slow day), and the ground's share kept the first take-offs
        within it."""
        if self.answer_s is None:
            before = self._base_load(leaving) - self.watch_load * (1.0 - leaving)
        else:
            before = self.idle_load or 0.0
        return before / self.rate_hz + vehicles * self.tick_s

    def capacity(self) -> int:
        """How many vehicles the worker can answer within BURST_SHARE of tick_late_ms: by
        the model (``burst_s``) and, once measured, by how late it answers its vehicles
        (``answered_s``) — the fewer."""
        room = BURST_SHARE * self.late_s - self.burst_s(0)
        modelled = max(int(room / self.tick_s + 1e-9), 0)
        if self.answer_s is None:
            return modelled
        measured = self.answer_vehicles + (BURST_SHARE * self.late_s - self.answer_s) / self.tick_s
        return max(min(modelled, math.floor(measured + 1e-9)), 0)

    def check_takeoff(self, committed: int, more: int, on_the_ground: int = 0) -> None:
        """Refuse (FlightRefused) ``more`` take-offs beside ``committed`` vehicles, of
        ``on_the_ground`` vehicles on the ground (the ``more`` among them)."""
        if self.overrun:
            raise FlightRefused(self.overrun_reason())
        leaving = min(more / on_the_ground, 1.0) if on_the_ground else 0.0
        load = self.projected_load(committed + more, leaving)
        if load > self.budget:
            raise FlightRefused(
                f"this worker cannot serve {_vehicles(committed + more)} at "
                f"{self.rate_hz:g} Hz: they would need {load:.0%} of a core "
                f"({1000 * self.tick_s:.2f} ms of CPU a tick each, "
                f"{'measured' if self.learned else 'before any is measured'}; idle and on "
                f"the ground {self._base_load(leaving):.0%}) against service.tick_budget "
                f"{self.budget:.0%} "
                f"(it flies {committed}); add workers or cores"
            )
        burst = self.burst_s(committed + more, leaving)
        # one vehicle is let fly where the model's ground load alone fills the burst (at
        # M = 150: 4.7-6.2 ms of it, none flown): its answers, measured, decide the rest
        bootstrap = committed == 0 and more == 1
        if burst > BURST_SHARE * self.late_s and not bootstrap:
            raise FlightRefused(
                f"this worker cannot answer {_vehicles(committed + more)} within "
                f"service.tick_late_ms ({1000 * self.late_s:g} ms): a period's samples, "
                f"arriving together, take {1000 * burst:.1f} ms to answer "
                f"({1000 * self.tick_s:.2f} ms a tick each, "
                f"{'measured' if self.learned else 'before any is measured'}; "
                f"{1000 * self.burst_s(0, leaving):.1f} ms "
                + ("for the vehicles on the ground" if self.answer_s is None else "of its own")
                + "), past "
                f"{BURST_SHARE:.0%} of it; it answers {self.capacity()} (it flies "
                f"{committed})"
                + (", or one asked alone, to be measured" if committed == 0 else "")
                + "; add workers or cores, or raise service.tick_late_ms"
            )
        answered = self.answered_s(committed + more)
        if answered is not None and answered > BURST_SHARE * self.late_s:
            raise FlightRefused(
                f"this worker cannot answer {_vehicles(committed + more)} within "
                f"service.tick_late_ms ({1000 * self.late_s:g} ms): its "
                f"{_vehicles(self.answer_vehicles)} flying are answered "
                f"{1000 * self.answer_s:.1f} ms after their samples (p99, measured), "
                f"{1000 * answered:.1f} ms with {more} more at {1000 * self.tick_s:.2f} ms a "
                f"tick, past {BURST_SHARE:.0%} of it; it answers {self.capacity()} (it flies "
                f"{committed}); add workers or cores, or raise service.tick_late_ms"
            )
        if self.spare_cores is None:
            return
        # the vehicles accepted since the measurement are not in it yet: they count too
        needed = (committed + more - self.measured_committed) * self.tick_s * self.rate_hz
        spare = MACHINE_SHARE * self.spare_cores / self.workers
        if needed > spare:
            raise FlightRefused(
                f"the machine cannot serve {more} more vehicle{'s' if more > 1 else ''} at "
                f"{self.rate_hz:g} Hz: they would need {needed:.0%} of a core and its idle "
                f"CPU is {self.spare_cores:.0%} of a core (other processes use the rest), "
                f"{spare:.0%} of it for this worker (of {self.workers}); this worker flies "
                f"{committed}; add cores or stop what else runs"
            )

    def check_mission(self) -> None:
        if self.overrun:
            raise FlightRefused(self.overrun_reason())

    def overrun_reason(self) -> str:
        cause = (
            f"; its ticks are late with {self.spare_cores:.2f} cores idle on the machine"
            if self.cause == "late" and self.spare_cores is not None
            else ""
        )
        return (
            f"the daemon is overrun ({self.overruns} s of overrun, load {self.load:.0%} of a "
            f"core against service.tick_budget {self.budget:.0%}{cause}): no new take-off "
            "or mission until it has recovered"
        )

    def figures(self) -> dict:
        return {
            "load": round(self.load, 3),
            "machine_spare_cores": None if self.spare_cores is None else round(self.spare_cores, 3),
            "idle_load": None if self.idle_load is None else round(self.idle_load, 3),
            "ground_load": None if self.ground_load is None else round(self.ground_load, 3),
            "watch_load": round(self.watch_load, 3),
            "tick_ms": round(1000 * self.tick_s, 3),
            "tick_learned": self.learned,
            "step_us": None if self.step_s is None else round(1e6 * self.step_s, 1),
            "capacity": self.capacity(),
            "answer_ms": None if self.answer_s is None else round(1000 * self.answer_s, 3),
            "overruns": self.overruns,
            "late_ticks": self.late_ticks,
            "shed": self.shed,
            "overrun": self.overrun,
            "cause": self.cause,
        }


def _vehicles(count: int) -> str:
    return f"{count} vehicle{'s' if count != 1 else ''}"
