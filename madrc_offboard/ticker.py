"""The real-time clock of every vehicle in this process: it answers each sample at once
and steps the cores of all the vehicles due together in one call (issue 9).

When a vehicle ticks (``service.clock: realtime``):
- **a fresh position answers itself**: its tick runs on the loop's next turn, so the
  setpoint leaves within the tick's own cost of the datagram (an issue-9 user
  measured 3.5 ms p50 with the phase-locked deadline before, 0.49 ms with a
  naive pymavlink script that answers each sample). Only to a stream at our own
  rate (``TickClock.locked``); a sample that arrives sooner than MIN_GAP of a period
  after the last one answered (jitter) is ticked when that spacing is reached; one
  within LATE_GAP after a deadline's tick (this period's, late) is left to the next
  tick — a late sample followed by a punctual one is one period, not two — and a
  stream faster than ours is answered at our rate on average (a bucket of ticks
  refilled one a period);
- **a deadline keeps the 50 Hz** when samples are late or lost: a locked vehicle
  ticks predict-only a grace after a period without one (GRACE_S, or longer if its
  stream comes later than that now and then), then every period until
  they return; a stream at another rate (PX4's 30 Hz before it is asked) gets a
  free-running 50 Hz deadline, each sample carried to the tick by its velocity;
- **a vehicle we send nothing to** (idle, foreign, released) is supervised at 10 Hz
  (IDLE_PERIOD_S), the vehicles in turn (one of its periods each: a fifth at 50 Hz),
  with a batch of the flying ones (after their setpoints are out) when it is due within
  IDLE_EARLY_S of it; a take-off's first phase brings it back to 50 Hz within 0.1 s.

The vehicles whose samples are due together are ticked in one batch: the first
sample of a round waits up to GATHER_S for the others expected within GATHER_S of it
when they are FLOATS_BELOW or more (a fleet behind one emulator or router arrives as a
burst; fewer, or a lone vehicle, wait for nothing), and every vehicle due then is in
the batch. Each vehicle's
``tick_steps`` runs up to its core step; the steps of FLOATS_BELOW or more vehicles
sharing parameters are one ``core.step`` on their states kept stacked between batches
(``bank.StateBank``; the core is vectorised: 100 vehicles cost about as much as 2
alone), fewer are stepped one by one on floats (``control.one``), and each vehicle's
state and floats go back to finish its tick. A batch of more than CHUNK is answered in
chunks, the longest waiting first.
Each batch's cost is measured (``TickBudget``, the daemon's tick budget).
"""

from __future__ import annotations

import asyncio
import math
import time
from dataclasses import dataclass, field

import structlog

from .bank import StateBank
from .control import core, one
from .flight_report import Recent
from .supervisor import NOT_OURS

log = structlog.get_logger("madrc_offboard")

# what a vehicle's tick_steps yields once its setpoint is out: the rest (its log row) may
# wait for the other vehicles of the batch to be answered
SENT = object()

GATHER_S = 0.002  # a sample waits at most this long for the others due with it
LATE_GAP = 0.5  # × the period: after a deadline's tick, a sample sooner is the late one
BURST = 1.25  # ticks in hand at most: a sample's jitter (PX4 stamps: 16-24 ms) is answered
ANSWER_TOKENS = 0.75  # … and a sample is answered only with this many in hand
# … refilled 2 % faster than our rate: a tick held up by a stall of the loop, or a late
# sample answered in its grace, finds the bucket full and leaves it short by the delay.
# Refilled at exactly our rate, nothing gave that back: after one stall of 11 ms, 84 % of
# a 50 Hz stream's samples waited for their tokens for the rest of the flight, 5.6 ms on
# average, and after one of 15 ms all of them, 4.5 ms (on a simulated clock; on the
# development machine, in 5 of 8 one-vehicle flights, 13-57 % of the ticks ran at the
# bucket's time, 1-3 ms after their samples). A faster stream is held to 51 Hz.
REFILL = 1.02
MIN_GAP = 0.75  # × the period: a sample is answered no sooner after the last answered one
GRACE_S = 0.003  # a locked vehicle's deadline: at least this long after a period without one
# … and longer for a stream whose samples come later than that now and then: PX4 SIH's
# LOCAL_POSITION_NED steps 20 or 24 ms on its 4 ms clock and arrives up to 26.5 ms after
# the last; with 3 ms, the deadline's predict-only tick came first and one sample in five
# was dropped (fresh ticks 79 %; ArduCopter's 76 %). The grace follows the stream: p95 of
# the last GRACE_WINDOW intervals past a period, plus GRACE_MARGIN_S, at most MAX_GRACE.
GRACE_WINDOW = 50
GRACE_MARGIN_S = 0.001
MAX_GRACE = 0.5  # × the period: a sample lost is replaced at most 30 ms after the last
EARLY_S = 0.001  # a deadline this close is ticked with the batch being run: one call
STALLED_PERIODS = 5  # a free-running deadline this far behind starts again from now
# fewer vehicles than this in a batch are stepped one by one on floats (control.one),
# each answered as soon as its own arguments are ready: 34 µs a vehicle, where one
# core.step of a batch kept in a bank (``bank.StateBank``) costs 43 µs a vehicle for 6,
# 33 for 8, 26 for 10, 8 for 50 (bench_tick.py, warm, best of 7)
FLOATS_BELOW = 10
BANKS_KEPT = 64  # parameter sets with their states kept stacked, as control.one's gains
CHUNK = 16  # a batch of more is answered in chunks, the longest waiting first (``_chunks``)
# a vehicle we send nothing to (on the ground, foreign, released) is watched at 10 Hz: an
# idle fleet of 150 would otherwise cost most of a core in supervisors that say nothing.
# Each in its own period of the IDLE_PERIOD_S (the k-th vehicle added in period k mod 5):
# watched all at once, 65 of them joined the batch of the 10 flying every fifth period,
# and those ticks were late (batch p99 5-7 ms, lag p99 7-8 ms)
IDLE_PERIOD_S = 0.1
IDLE_EARLY_S = 0.02  # … and one due this soon is watched with the batch being run


@dataclass
class Slot:
    """One vehicle's timing: its last tick, its deadline, whether a sample waits to be
    answered."""

    agent: object
    last_s: float
    deadline_s: float
    idle_phase_s: float = 0.0  # its idle watch's time within IDLE_PERIOD_S
    answer: bool = False
    expected_s: float = -math.inf  # when its next sample should arrive
    answered_arrival_s: float = -math.inf  # the arrival of the last sample answered
    tokens: float = 1.0  # ticks in hand (``_refilled``)
    tokens_at: float = 0.0
    kept_deadline: bool = False  # the last tick was its deadline's (no sample answered)
    answer_at: float = -math.inf  # a sample to answer, not before this (an early one)
    grace_s: float = GRACE_S  # the deadline's, after a period without a sample
    intervals: list = field(default_factory=list)  # between samples' arrivals, for it
    arrived_s: float = -math.inf  # the last sample's arrival, answered or not


@dataclass
class BatchStats:
    """What the ticker has done, for ``status`` and the tick budget."""

    batches: int = 0
    ticks: int = 0
    largest: int = 0
    busy_s: float = 0.0  # wall time inside batches
    watch_s: float = 0.0  # … of it, watching the vehicles on the ground (the tick budget's)
    # each batch's duration, and how long its most delayed vehicle waited for it (from its
    # sample's arrival or its deadline): the worker's own view of its timing
    batch_ms: Recent = field(default_factory=lambda: Recent(3000))
    lag_ms: Recent = field(default_factory=lambda: Recent(3000))
    # a batch's one core step that raised, its vehicles then stepped one by one
    step_fallbacks: int = 0


class Ticker:
    def __init__(self, step_s: float) -> None:
        self.step_s = step_s
        self.slots: dict[int, Slot] = {}  # by id(agent), in the order they were added
        self.stats = BatchStats()
        # the daemon's hook after each batch: (ticks, flown, late, answer_s — when the last
        # vehicle flown was answered after the sample or deadline it waited longest for)
        self.on_batch = None
        self.late_s = math.inf  # a tick later than this after its sample or deadline is late
        self._loop: asyncio.AbstractEventLoop | None = None
        self._timer: asyncio.TimerHandle | None = None
        self._timer_at = math.inf
        self._soon = False
        self._gathering: set[int] | None = None  # this round's samples still awaited
        self._gather_timer: asyncio.TimerHandle | None = None
        self._banks: dict[int, StateBank] = {}  # by id(params): a batch's states, stacked
        self._running = False  # in a batch: ``run_due`` from within a tick runs nothing

    # --- membership -------------------------------------------------------------------

    def add(self, agent) -> None:
        self._loop = asyncio.get_running_loop()
        now = self._loop.time()
        spread = max(round(IDLE_PERIOD_S / self.step_s), 1)
        phase = (len(self.slots) % spread) * self.step_s
        self.slots[id(agent)] = Slot(
            agent, -math.inf, now + self.step_s + phase, phase, tokens_at=now
        )
        self._schedule(now)

    def remove(self, agent) -> None:
        self.slots.pop(id(agent), None)
        for bank in self._banks.values():
            bank.forget(agent)
        if not self.slots and self._timer is not None:
            self._timer.cancel()
            self._timer, self._timer_at = None, math.inf

    def sample_arrived(self, agent) -> None:
        """A fresh position for ``agent``: answered on the loop's next turn, with every
        other vehicle whose sample came in on this one — unless its stream is not at our
        rate, or it is this period's sample come late, after its deadline's tick (within
        LATE_GAP of a period of it: left to the deadline, moved a period and the grace
        after it; the next one, a period on, is answered), or it came sooner than MIN_GAP
        of a period after the last one answered (ticked when that spacing is reached,
        with this sample) — and with fewer than
        ANSWER_TOKENS ticks in hand it is ticked as soon as the bucket allows.

        After a tick that answered a sample, the spacing counts between the samples'
        arrivals, not from the tick: a tick that ran 6 ms after its sample (a batch, a
        busy core) must not make the next punctual sample look early — it skipped a
        period (periods 20, 26, 34 ms seen on a simulated clock)."""
        slot = self.slots.get(id(agent))
        if slot is None:
            return
        if agent.phase in NOT_OURS or not agent.clock.locked(agent.telemetry):
            return  # the deadline's tick takes it (idle: IDLE_PERIOD_S's)
        now = self._loop.time()
        arrived = agent.telemetry.sample.arrived
        self._learn_grace(slot, arrived - slot.arrived_s)
        slot.arrived_s = arrived
        if slot.kept_deadline:  # the next period's sample comes ~17 ms after that tick
            too_soon = arrived - slot.last_s < LATE_GAP * self.step_s
        else:
            earliest = slot.answered_arrival_s + MIN_GAP * self.step_s
            too_soon = arrived < earliest
        tokens = self._refilled(slot, now)
        if not too_soon and tokens < ANSWER_TOKENS:  # a stream faster than ours: this one
            # is ticked as soon as the period allows, not at the deadline (47 Hz, not 50)
            wait_s = (ANSWER_TOKENS - tokens) * self.step_s / REFILL  # until it has them
            slot.deadline_s = min(slot.deadline_s, now + wait_s)
            self._schedule(now)
            return
        if too_soon:
            if slot.kept_deadline:
                # this period's sample, late after its deadline's tick: the next is due a
                # period after it — the deadline moves there, so the next one is answered
                slot.deadline_s = max(slot.deadline_s, now + self.step_s + slot.grace_s)
                self._schedule(now)
                return
            # a jittered sample ahead of its time (12 ms after the last one, with 4 ms of
            # jitter): answered as soon as the spacing allows — left to the deadline a
            # period on, its period was 38 ms and the rate 48 Hz
            slot.answer, slot.answer_at = True, earliest
            slot.expected_s = arrived + self.step_s
            self._schedule(now)
            return
        slot.answer, slot.answer_at = True, -math.inf
        slot.expected_s = now + self.step_s
        if self._soon:
            return
        if self._gathering is not None:
            self._gathering.discard(id(agent))
            if self._gathering:
                return  # more of this round's samples are on their way
            self._gather_timer.cancel()
        else:
            # the other vehicles whose samples are due about now (a fleet behind one
            # emulator or router sends them in a burst): one batch, at most GATHER_S later
            # — if they are enough for one core step to serve them (FLOATS_BELOW). Fewer
            # are stepped one by one anyway, and vehicles on clocks of their own (SITL
            # instances, real vehicles) come up to their jitter off their expected time:
            # six ArduCopter SITLs were answered p99 3.7–3.9 ms with the wait, 1.1–1.8
            # ms without
            gathering = {
                key
                for key, other in self.slots.items()
                if not other.answer and abs(other.expected_s - now) <= GATHER_S
            }
            if len(gathering) + 1 >= FLOATS_BELOW:
                self._gathering = gathering
                self._gather_timer = self._loop.call_at(now + GATHER_S, self._run_soon)
                return
        self._run_soon()

    def _run_soon(self) -> None:
        self._gathering = None
        if not self._soon:
            self._soon = True
            self._loop.call_soon(self._run)

    def run_due(self) -> None:
        """The batch due now, run before the caller's own work: work outside the ticks
        that one turn of the loop may bring in a pile (a fleet's flights ending together,
        each closing its log) calls this first. Left to the loop, a batch due meanwhile
        waits behind the whole pile: at a fleet's touchdown 25 flights a worker ended
        within 40 ms, about 1 ms each, and their vehicles' setpoints stopped 45-54 ms."""
        if self._running or self._loop is None:
            return
        now = self._loop.time()
        gathered = self._gathering is not None and self._gather_timer.when() <= now
        if self._soon or gathered or self._timer_at <= now + EARLY_S:
            self._run()

    # --- when ---------------------------------------------------------------------------

    @staticmethod
    def _due_at(slot: Slot) -> float:
        """When the slot ticks: its sample's answer, or its deadline — a vehicle that is
        no longer ours (a kill between a sample and its tick) waits for its watch's."""
        if slot.answer and slot.agent.phase not in NOT_OURS:
            return slot.answer_at
        return slot.deadline_s

    def _schedule(self, now: float) -> None:
        earliest = min((self._due_at(s) for s in self.slots.values()), default=math.inf)
        if earliest == self._timer_at:
            return
        if self._timer is not None:
            self._timer.cancel()
            self._timer = None
        self._timer_at = earliest
        if math.isfinite(earliest):
            self._timer = self._loop.call_at(max(earliest, now), self._run)

    # --- the batch ------------------------------------------------------------------------

    def _run(self) -> None:
        self._running = True
        self._soon = False
        if self._gathering is not None:  # a deadline came first: the round is this batch
            self._gathering = None
            self._gather_timer.cancel()
        if self._timer is not None:  # run early (a sample): its timer is replaced below
            self._timer.cancel()
        self._timer, self._timer_at = None, math.inf
        now = self._loop.time()
        try:
            ours, idle = [], []
            for slot in self.slots.values():
                if slot.agent.phase in NOT_OURS:
                    if slot.deadline_s <= now + IDLE_EARLY_S:
                        idle.append(slot)
                elif self._due_at(slot) <= now + EARLY_S:
                    ours.append(slot)
            if not ours:  # the watch alone: only those due now
                idle = [slot for slot in idle if slot.deadline_s <= now + EARLY_S]
            if ours or idle:
                self._tick(ours, idle, now)
        except Exception as error:  # a bug of ours outside every vehicle's own tick
            log.critical("ticker_failed", error=repr(error))
            for slot in list(self.slots.values()):
                slot.agent.fail(f"the tick loop crashed: {error!r}")
        finally:
            self._running = False
            self._schedule(self._loop.time())

    def _tick(self, ours: list[Slot], idle: list[Slot], now: float) -> None:
        """The batch: the vehicles we send to first, then the watch of the ones on the
        ground (those due within IDLE_EARLY_S: one wake-up, not two, and their watch
        after the setpoints are out)."""
        started = time.perf_counter()
        late, lag = self._steps(ours, now)
        answer_s = lag + time.perf_counter() - started if ours else None
        stats = self.stats
        idle_lag = 0.0
        if idle:
            watched = time.perf_counter()
            idle_lag = self._steps(idle, now)[1]
            stats.watch_s += time.perf_counter() - watched
        seconds = time.perf_counter() - started
        ticks = len(ours) + len(idle)
        stats.batches += 1
        stats.ticks += ticks
        stats.largest = max(stats.largest, ticks)
        stats.busy_s += seconds
        stats.batch_ms.append(1000.0 * seconds)
        stats.lag_ms.append(1000.0 * max(lag, idle_lag))
        if self.on_batch is not None:
            self.on_batch(ticks, len(ours), late, answer_s)

    def _steps(self, due: list[Slot], now: float) -> tuple[int, float]:
        """Each slot's tick, their core steps together; how many were late, and the
        most delayed one's wait (from its sample's arrival or its deadline).

        The setpoints go out first, the log rows after them all (``SENT``). A batch of
        more than CHUNK is answered in chunks (``_chunks``), the longest waiting first:
        each chunk's setpoints go out before the next chunk's ticks begin."""
        sent = []  # (slot, its steps): the rest of its tick, after every setpoint is out
        late = 0
        lag = 0.0
        waits = []
        for slot in due:
            sample = slot.agent.telemetry.sample
            since = (
                max(sample.arrived, slot.answer_at)
                if slot.answer and sample is not None
                else slot.deadline_s
            )
            waits.append(now - since)
            lag = max(lag, now - since)
            # a vehicle on the ground is sent nothing: its watch a little late harms none
            late += slot.agent.phase not in NOT_OURS and now - since > self.late_s
        for chunk in _chunks(due, waits):
            self._answer(chunk, now, sent)
        for slot, steps in sent:
            _resumed(slot, steps, None)
        return late, lag

    def _answer(self, due: list[Slot], now: float, sent: list) -> None:
        """The ticks of ``due`` up to their setpoints, which go out; what is left of each
        (its log row) is put in ``sent``. Fewer than FLOATS_BELOW, a vehicle whose step
        goes on floats is stepped and answered as soon as its own tick has its
        arguments: the first one's setpoint does not wait for the others' supervisors
        and references."""
        waiting = []  # (slot, its steps, its core.step arguments)
        one_by_one = len(due) < FLOATS_BELOW
        for slot in due:
            self._advance(slot, now)
            steps = slot.agent.tick_steps(True, True)
            try:
                call = next(steps)
                if call is not SENT:
                    if not (one_by_one and _float_gains(call) is not None):
                        waiting.append((slot, steps, call))
                        continue
                    steps.send(step_alone(call))
                sent.append((slot, steps))
            except StopIteration:
                slot.agent.tick_done()
            except Exception as error:
                slot.agent.tick_failed(error)
        groups: dict[int, list] = {}
        for entry in waiting:  # one core step per parameter set (a guard's hold has its own)
            groups.setdefault(id(entry[2][0]), []).append(entry)
        for group in groups.values():
            results = _step_together(group, self)
            for (slot, steps, _), result in zip(group, results, strict=True):
                if isinstance(result, Exception):
                    slot.agent.tick_failed(result)
                elif _resumed(slot, steps, result):
                    sent.append((slot, steps))

    def _bank(self, params) -> StateBank:
        """The bank of ``params``' states, for a batch's one core step (parameter sets
        are one per vehicle base and guard: a few). A bank holds its ``params``: the id
        is not another's while it is kept."""
        bank = self._banks.get(id(params))
        if bank is None:
            if len(self._banks) >= BANKS_KEPT:
                self._banks.clear()
            bank = self._banks[id(params)] = StateBank(params)
        return bank

    def step_failed(self, error: Exception, vehicles: int) -> None:
        """A batch's one core step raised: its vehicles are stepped one by one (the one
        whose inputs broke it gets its error). Counted; said the first time."""
        self.stats.step_fallbacks += 1
        if self.stats.step_fallbacks == 1:
            log.warning("batch_step_failed", error=repr(error), vehicles=vehicles)

    def _refilled(self, slot: Slot, now: float) -> float:
        """The slot's ticks in hand: REFILL a period, at most BURST — answered samples keep
        to 51 Hz on average however fast a stream that passes for ours comes (57 Hz is
        within ``locked``'s 10 %: answered each, the core's h = 20 ms would run 13 %
        fast). ArduCopter SITL's arrivals alternate 17.7 and 23.4 ms around a 20.0 ms
        mean: answered each, 50.06 ticks a second."""
        slot.tokens = min(slot.tokens + (now - slot.tokens_at) * REFILL / self.step_s, BURST)
        slot.tokens_at = now
        return slot.tokens

    def _advance(self, slot: Slot, now: float) -> None:
        """The slot's next deadline, from this tick: a period and the slot's grace after
        the arrival of a sample it answered (not after the tick: a faster tick would
        make the deadline come sooner), and no sooner than LATE_GAP of a period after
        the tick; a period after the deadline it kept (samples missing, or a stream not
        at our rate), from now if that deadline is STALLED_PERIODS behind."""
        slot.kept_deadline = not slot.answer
        self._refilled(slot, now)
        slot.tokens -= 1.0
        if slot.agent.phase in NOT_OURS:  # nothing sent: the supervisor's watch, slower
            # its next phase point, past this one's: a watch run up to IDLE_EARLY_S
            # before its time must not find it due again when that time comes (nor a
            # sample taken to be answered before a kill)
            soonest = now + IDLE_EARLY_S + LATE_GAP * self.step_s
            slot.deadline_s = (
                soonest + IDLE_PERIOD_S - (soonest - slot.idle_phase_s) % IDLE_PERIOD_S
            )
        elif slot.answer:
            sample = slot.agent.telemetry.sample
            arrived = sample.arrived if sample is not None else now
            slot.answered_arrival_s = arrived
            slot.deadline_s = max(
                arrived + self.step_s + slot.grace_s, now + LATE_GAP * self.step_s
            )
        else:
            slot.deadline_s += self.step_s
            if now - slot.deadline_s > STALLED_PERIODS * self.step_s:
                slot.deadline_s = now + self.step_s
        slot.last_s = now
        slot.answer, slot.answer_at = False, -math.inf

    def _learn_grace(self, slot: Slot, interval_s: float) -> None:
        """The interval between two samples' arrivals, about a period apart (none lost),
        into the slot's grace: every GRACE_WINDOW of them, p95 past a period and a
        margin — the late ones count, answered or not (dropped, they must count)."""
        if not 0.5 * self.step_s < interval_s < 1.5 * self.step_s:
            return
        slot.intervals.append(interval_s)
        if len(slot.intervals) >= GRACE_WINDOW:
            late = sorted(slot.intervals)[int(0.95 * len(slot.intervals))] - self.step_s
            slot.grace_s = min(max(GRACE_S, late + GRACE_MARGIN_S), MAX_GRACE * self.step_s)
            slot.intervals.clear()


def _chunks(due: list[Slot], waits: list[float]) -> list[list[Slot]]:
    """``due`` as the batch answers it: whole up to CHUNK vehicles (and up to twice
    FLOATS_BELOW less one: a second chunk would be smaller); beyond, the longest waiting
    first, in chunks of nearly equal size, none smaller than FLOATS_BELOW (each its own
    ``core.step``: 180 µs for 10 vehicles, 235 for 50, warm). A worker behind by a
    period answered all of its 50 vehicles in one batch, every setpoint after all 50
    supervisors and references: batch p99 15 ms, its vehicles' answers 23 ms at p99
    (M = 100 in 5 phase groups)."""
    count = len(due)
    parts = min(-(-count // CHUNK), max(count // FLOATS_BELOW, 1))
    if parts <= 1:
        return [due]
    order = sorted(range(count), key=waits.__getitem__, reverse=True)
    return [
        [due[i] for i in order[k * count // parts : (k + 1) * count // parts]] for k in range(parts)
    ]


def _resumed(slot: Slot, steps, value) -> bool:
    """A vehicle's tick (``steps``) resumed with ``value``: True where it yielded again
    (``SENT``: the rest waits); ended or failed, its agent is told so."""
    try:
        steps.send(value)
    except StopIteration:
        slot.agent.tick_done()
    except Exception as error:
        slot.agent.tick_failed(error)
    else:
        return True
    return False


def _float_gains(call: tuple):
    """``control.one``'s gains for a step of ``call`` (its ``core.step`` arguments), or
    None where the floats do not serve it (another law or estimator, an excitation)."""
    return one.gains(call[0]) if call[4] is None else None


def step_alone(call: tuple) -> tuple:
    """One vehicle's core step (``call``: its ``core.step`` arguments): its next state and
    its command and estimates as floats (``core.sent_and_logged``), as a vehicle's
    ``tick_steps`` takes them back: on floats (``control.one``) where it serves the
    tick — 35 µs where ``core.step`` takes 175 µs for one vehicle — else ``core.step``."""
    gains = _float_gains(call)
    if gains is not None:
        params, state, reference, measurement, _ = call
        result = one.step(params, gains, state, reference, measurement)
        if result is not None:
            return result
    state, command, telemetry = core.step(*call)
    return state, core.sent_and_logged(command, telemetry)[0]


def _step_together(group: list, ticker: Ticker) -> list:
    """The core steps of ``group`` (same parameters), in one call when there are several —
    FLOATS_BELOW or more where the steps would go on floats (``step_alone``) — on the
    rows of ``ticker``'s bank for the parameters (``Ticker._bank``): each vehicle's
    (state, floats) as ``step_alone`` gives them, or the exception its step raised."""
    calls = [call for _, _, call in group]
    on_floats = all(_float_gains(call) is not None for call in calls)
    if len(calls) == 1 or (on_floats and len(calls) < FLOATS_BELOW):
        return _step_together_alone(calls)
    try:
        return ticker._bank(calls[0][0]).step([slot.agent for slot, _, _ in group], calls)
    except Exception as error:  # one vehicle's inputs broke it: find it, spare the others
        ticker.step_failed(error, len(calls))
        return _step_together_alone(calls)


def _step_together_alone(calls: list) -> list:
    results = []
    for call in calls:
        try:
            results.append(step_alone(call))
        except Exception as error:
            results.append(error)
    return results
