"""When the real-time clock ticks (``ticker.Ticker``, issue 9), on an event loop with a
simulated clock (tests/virtual_time.py) and stand-in vehicles whose samples arrive on a
schedule: each answered at once, a stream faster than ours kept to 50 Hz, a lost sample
replaced at its deadline, a late tick not making the next punctual sample wait. On the
simulated clock each interval is the one the ticker chose, to the microsecond: on the
machine's own clock a timer burst (15 ms late, seen on a 2-core CI VM) made a 23 ms
deadline look like a doubled period. The daemon on the real clock is test_fleet.py's."""

import asyncio
from dataclasses import dataclass, replace
from types import SimpleNamespace

import numpy as np
import pytest
import virtual_time

from madrc_offboard.config import controller_params, load_config
from madrc_offboard.control import core
from madrc_offboard.supervisor import Phase
from madrc_offboard.ticker import (
    CHUNK,
    FLOATS_BELOW,
    GRACE_S,
    GRACE_WINDOW,
    IDLE_EARLY_S,
    IDLE_PERIOD_S,
    LATE_GAP,
    MAX_GRACE,
    MIN_GAP,
    REFILL,
    SENT,
    Ticker,
    _step_together,
)

STEP_S = 0.02


@dataclass
class _Sample:
    arrived: float


class _Telemetry:
    def __init__(self) -> None:
        self.sample = None


class _Clock:
    @staticmethod
    def locked(telemetry) -> bool:
        return telemetry.sample is not None


class _Vehicle:
    """What the ticker asks of an agent: its phase, clock, telemetry and tick."""

    def __init__(self) -> None:
        self.phase = Phase.FLYING
        self.clock = _Clock()
        self.telemetry = _Telemetry()
        self.ticks: list[tuple[float, bool]] = []  # (when, whether it took a fresh sample)
        self.used: _Sample | None = None

    def tick_steps(self, use_sample: bool, send: bool):
        fresh = self.telemetry.sample is not self.used
        self.used = self.telemetry.sample
        loop = asyncio.get_running_loop()
        self.ticks.append((loop.time(), fresh))
        return iter(())

    def tick_done(self) -> None:
        pass

    def tick_failed(self, error) -> None:
        raise AssertionError(error)

    def fail(self, reason: str) -> None:
        raise AssertionError(reason)


def _fly(
    period_s: float,
    duration_s: float = 1.6,
    lost=(),
    busy_at=None,
    jitter_s=0.0,
    late=(),
    busy_s=0.006,
):
    """Samples every ``period_s`` (those numbered in ``lost`` never come; each up to
    ``jitter_s`` off its time, a seeded uniform draw; the loop busy ``busy_s`` between
    sample ``busy_at``'s arrival and its handling; those numbered in ``late`` 6.5 ms
    late, the others on time); returns the vehicle's ticks and the samples' arrival
    times."""
    vehicle = _Vehicle()
    arrivals = []
    offsets = np.random.default_rng(7).uniform(-jitter_s, jitter_s, 10_000)

    async def run() -> None:
        loop = asyncio.get_running_loop()
        ticker = Ticker(STEP_S)
        ticker.add(vehicle)
        start = loop.time() + 0.1
        count = int(duration_s / period_s)

        def arrive(index: int) -> None:
            vehicle.telemetry.sample = _Sample(loop.time())
            arrivals.append(loop.time())
            if index == busy_at:  # another vehicle's work, a busy core: its tick runs late
                loop.spend(busy_s)
            ticker.sample_arrived(vehicle)

        for index in range(count):
            if index not in lost:
                delay = offsets[index] + (0.0065 if index in late else 0.0)
                loop.call_at(start + index * period_s + delay, arrive, index)
        await asyncio.sleep(0.1 + duration_s + 0.05)
        ticker.remove(vehicle)

    virtual_time.run(run())
    return vehicle.ticks, arrivals


def _flying(ticks, arrivals):
    """The ticks from the first sample to the last."""
    return [t for t in ticks if arrivals[0] <= t[0] <= arrivals[-1]]


def _delays(ticks, arrivals):
    """For each sample, how long after its arrival the first tick that took it ran."""
    fresh = np.array([t for t, took in ticks if took])
    return np.array([fresh[fresh >= a].min() - a for a in arrivals])


def _rate_hz(flying) -> float:
    return (len(flying) - 1) / (flying[-1][0] - flying[0][0])


def test_each_sample_of_a_stream_at_our_rate_is_answered_at_once():
    ticks, arrivals = _fly(STEP_S)
    flying = _flying(ticks, arrivals)
    assert sum(took for _, took in flying) >= len(arrivals) - 1  # the first locks the clock
    assert _delays(ticks, arrivals[1:]).max() < 1e-9  # on the loop's turn: no deadline phase
    assert np.diff([t for t, _ in flying]) == pytest.approx(STEP_S, abs=1e-9)


def _fleet_delays(count: int, late_s: float) -> float:
    """``count`` vehicles at our rate, each sample of vehicle k 0.5·k/count ms after
    vehicle 0's, vehicle 1's 30th ``late_s`` later than that: how long after its arrival
    vehicle 0's 30th sample was taken by a tick."""
    vehicles = [_Vehicle() for _ in range(count)]
    taken: list[float] = []

    async def run() -> None:
        loop = asyncio.get_running_loop()
        ticker = Ticker(STEP_S)
        for vehicle in vehicles:
            ticker.add(vehicle)
        start = loop.time() + 0.1

        def arrive(k: int) -> None:
            vehicles[k].telemetry.sample = _Sample(loop.time())
            ticker.sample_arrived(vehicles[k])

        for index in range(40):
            for k in range(count):
                delay = 0.0005 * k / count + (late_s if (k, index) == (1, 30) else 0.0)
                loop.call_at(start + index * STEP_S + delay, arrive, k)
        await asyncio.sleep(0.1 + 40 * STEP_S)
        arrived = start + 30 * STEP_S
        taken.extend(t - arrived for t, fresh in vehicles[0].ticks if fresh and t >= arrived)

    virtual_time.run(run())
    return taken[0]


@pytest.mark.parametrize("count", [2, FLOATS_BELOW - 1, FLOATS_BELOW])
def test_a_round_waits_for_the_others_only_when_a_core_step_would_serve_them(count):
    """Vehicles due together, one of them 1.9 ms late this time (jitter: SITL instances
    and real vehicles on clocks of their own). Fewer than FLOATS_BELOW are stepped one
    by one on floats anyway: the first sample is answered at once, not after the late
    one (six ArduCopter SITLs behind one daemon, two A/B pairs: answered p99 3.94 / 3.68
    ms with the wait, 1.12 / 1.79 ms without). FLOATS_BELOW or more make one core step:
    the round waits for them, at most GATHER_S."""
    delay_s = _fleet_delays(count, late_s=0.0019)
    if count < FLOATS_BELOW:
        assert delay_s < 1e-9
    else:
        assert delay_s == pytest.approx(0.0019 + 0.0005 / count, abs=1e-9)


def test_a_jittered_stream_at_our_rate_is_answered_at_once_and_keeps_50_hz():
    """PX4's stamps: samples 16-24 ms apart around a 20 ms grid (each ±2 ms off it).
    A sample later than the deadline (a period and GRACE_S after the last) has had its
    period's tick, predict-only: it is left for the next one, not answered 1 ms after."""
    ticks, arrivals = _fly(STEP_S, duration_s=4.0, jitter_s=0.002)
    flying = _flying(ticks, arrivals)
    delays = _delays(ticks, arrivals[1:])
    at_once = delays < 1e-9
    assert np.mean(at_once) > 0.95
    predict_only = np.array([t for t, took in flying[1:] if not took])
    for arrival in np.array(arrivals[1:])[~at_once]:
        before = predict_only[predict_only <= arrival]
        assert before.size and arrival - before.max() < LATE_GAP * STEP_S, arrival
    intervals = np.diff([t for t, _ in flying])
    assert intervals.max() <= STEP_S + MAX_GRACE * STEP_S + 1e-9
    assert 49.5 < _rate_hz(flying) < 50.5


def test_a_stream_that_comes_late_now_and_then_is_answered_whole_once_its_grace_is_learnt():
    """PX4 SIH's positions: one in five 6.5 ms late (its 4 ms clock; 26.5 ms after the
    last). With GRACE_S alone the deadline's predict-only tick came first and each late
    sample was dropped (fresh ticks 79 % on the firmware); the grace follows the stream."""
    late = set(range(3, 400, 5))
    ticks, arrivals = _fly(STEP_S, duration_s=8.0, late=late)
    flying = _flying(ticks, arrivals)
    learning = arrivals[0] + (GRACE_WINDOW + 5) * STEP_S * 1.25  # 50 intervals, and some
    before = [took for t, took in flying[1:] if t < learning]
    after = [took for t, took in flying if t >= learning]
    assert before.count(False) >= 8  # the late ones dropped while it learns …
    assert all(after) and len(after) > 200  # … and none after: every tick a fresh sample
    intervals = np.diff([t for t, _ in flying if t >= learning])
    assert intervals.max() < STEP_S + MAX_GRACE * STEP_S  # no lost period either
    assert 49.5 < _rate_hz(flying) < 50.5


def test_an_early_sample_is_ticked_as_soon_as_the_spacing_allows():
    """Samples ±4 ms off a 20 ms grid (gaps of 12-28 ms): one sooner than MIN_GAP of a
    period after the last one answered is ticked when that spacing is reached, with it —
    not left to the deadline a period on (periods of 38 ms, 48 ticks a second)."""
    ticks, arrivals = _fly(STEP_S, duration_s=8.0, jitter_s=0.004)
    flying = _flying(ticks, arrivals)
    predict_only = np.array([t for t, took in flying[1:] if not took])
    delays = _delays(ticks, arrivals[1:])
    early = 0
    for arrival, delay in zip(arrivals[1:], delays, strict=True):
        before = predict_only[predict_only <= arrival]
        if before.size and arrival - before.max() < LATE_GAP * STEP_S:
            continue  # late, after its period's predict-only tick
        assert delay <= (1.0 - MIN_GAP) * STEP_S + 1e-9, (arrival, delay)
        early += delay > 1e-9
    assert early > 10  # the case was there (16 times in this draw)
    assert np.diff([t for t, _ in flying]).max() < 1.5 * STEP_S
    assert 49.5 < _rate_hz(flying) < 50.5


def test_a_faster_stream_is_answered_at_our_rate():
    """57 Hz, within the 10 % that passes for our rate: 50 ticks a second, and the
    bucket's 2 % (REFILL)."""
    ticks, arrivals = _fly(1 / 57.0, duration_s=2.0)
    flying = _flying(ticks, arrivals)
    assert 49.5 < _rate_hz(flying) < 50.0 * REFILL + 0.3
    assert len(arrivals) > 1.1 * len(flying)
    assert all(took for _, took in flying[1:])  # every tick a fresh sample's


def test_a_lost_sample_is_replaced_by_the_deadline_and_no_period_doubles():
    lost = set(range(10, 80, 7))
    ticks, arrivals = _fly(STEP_S, lost=lost)
    flying = _flying(ticks, arrivals)
    intervals = np.diff([t for t, _ in flying])
    # a deadline a period and GRACE_S after the last sample, not a doubled period (40 ms),
    # and the next sample, 17 ms after that tick, answered at once
    assert intervals.max() == pytest.approx(STEP_S + GRACE_S, abs=1e-9)
    assert np.sum(intervals > STEP_S + 1e-9) == len(lost)
    assert sum(not took for _, took in flying[1:]) == len(lost)  # a predict-only tick each
    assert _delays(ticks, arrivals[1:]).max() < 1e-9
    assert abs(len(flying) - 1 - (flying[-1][0] - flying[0][0]) / STEP_S) < 0.5


def test_a_late_tick_does_not_hold_back_the_next_sample():
    """A tick run 6 ms after its sample: the next sample, 14 ms after that tick, is still
    answered at once (spaced from the last sample, not the tick) — no 34 ms period."""
    ticks, arrivals = _fly(STEP_S, busy_at=30)
    flying = _flying(ticks, arrivals)
    delays = _delays(ticks, arrivals[1:])
    assert delays[29] == pytest.approx(0.006, abs=1e-9)  # sample 30: the late tick …
    assert np.delete(delays, 29).max() < 1e-9  # … and every other, the next too, at once
    intervals = np.diff([t for t, _ in flying])
    assert intervals.max() <= STEP_S + 0.006 + 1e-9


@pytest.mark.parametrize("stall_s", [0.011, 0.015])
def test_a_stall_of_the_loop_does_not_hold_back_the_samples_after_it(stall_s):
    """One tick held up 11-15 ms (the machine's timer bursts; a VM's vCPU taken off its
    core), then the stream at our rate, ±2 ms: its samples are answered at once again
    within a second. With the bucket refilled at exactly our rate, the stall's delay
    was never given back: after 11 ms, 84 % of the samples after it waited for their
    tokens (5.6 ms on average); after 15 ms, all of them (4.5 ms)."""
    ticks, arrivals = _fly(STEP_S, duration_s=8.0, jitter_s=0.002, busy_at=50, busy_s=stall_s)
    delays = _delays(ticks, arrivals[1:])
    assert delays[49] == pytest.approx(stall_s, abs=1e-9)  # the stall was there
    after = delays[100:]  # a second after it
    assert np.mean(after > 1e-4) < 0.02, np.mean(after > 1e-4)
    assert after.mean() < 0.0005, after.mean()


@pytest.mark.parametrize("ask_first", [False, True])
def test_a_pile_of_work_in_one_turn_waits_for_a_tick_due_if_it_runs_due_ones_first(ask_first):
    """30 pieces of other work, 2 ms each, all ready in one turn of the loop (a fleet's
    flights ending together, each closing its log), 5 ms after a sample: left to the
    loop, the vehicle's next tick waits behind the whole pile — its period 66 ms. Each
    piece that asks the ticker to run what is due first (``Ticker.run_due``) keeps it
    within a piece of its deadline."""
    vehicle = _Vehicle()

    async def run() -> None:
        loop = asyncio.get_running_loop()
        ticker = Ticker(STEP_S)
        ticker.add(vehicle)
        start = loop.time() + 0.1

        def arrive() -> None:
            vehicle.telemetry.sample = _Sample(loop.time())
            ticker.sample_arrived(vehicle)

        def piece() -> None:
            if ask_first:
                ticker.run_due()
            loop.spend(0.002)

        def pile() -> None:
            for _ in range(30):
                loop.call_soon(piece)

        for index in range(20):
            loop.call_at(start + index * STEP_S, arrive)
        loop.call_at(start + 5 * STEP_S + 0.005, pile)
        await asyncio.sleep(0.1 + 20 * STEP_S)
        ticker.remove(vehicle)

    virtual_time.run(run())
    longest_s = np.diff([t for t, _ in vehicle.ticks]).max()
    if ask_first:
        # the samples wait unread behind the pile: the deadline ticks, a piece late at most
        assert longest_s <= STEP_S + GRACE_S + 0.002 + 1e-9, longest_s
    else:
        assert longest_s >= 0.060, longest_s


def test_the_vehicles_on_the_ground_are_watched_in_turn_at_10_hz():
    """Idle vehicles are watched at IDLE_PERIOD_S each, in their own period of it, not all
    at once: 65 watched together joined every fifth batch of the ones flying, whose
    ticks were late then. Ten idle vehicles: 10 Hz each, two a period, never ten."""
    vehicles = [_Vehicle() for _ in range(10)]
    for vehicle in vehicles:
        vehicle.phase = Phase.IDLE

    async def run() -> None:
        ticker = Ticker(STEP_S)
        for vehicle in vehicles:
            ticker.add(vehicle)
        await asyncio.sleep(2.0)
        for vehicle in vehicles:
            ticker.remove(vehicle)

    virtual_time.run(run())
    for vehicle in vehicles:
        times = np.array([when for when, _ in vehicle.ticks])
        assert 19 <= len(times) <= 21, len(times)
        assert np.allclose(np.diff(times)[1:], IDLE_PERIOD_S, atol=1e-6), np.diff(times)
    start = min(when for v in vehicles for when, _ in v.ticks) + IDLE_PERIOD_S  # in turn by then
    every = np.array(
        sorted(round(when / STEP_S) for v in vehicles for when, _ in v.ticks if when >= start)
    )
    _, per_period = np.unique(every, return_counts=True)
    assert per_period.max() == 2, per_period


def test_the_watch_of_the_vehicles_on_the_ground_rides_on_the_flying_ones_batches():
    """With a vehicle flying, the ones on the ground due within IDLE_EARLY_S are watched
    in its batch, after its tick (its setpoint out first), and cost no wake-up of their
    own: every watch falls on an instant the flying vehicle ticked."""
    order: list[tuple[float, str]] = []  # (when, who), in the order ticked

    class Recorded(_Vehicle):
        def __init__(self, name: str) -> None:
            super().__init__()
            self.name = name

        def tick_steps(self, use_sample: bool, send: bool):
            order.append((asyncio.get_running_loop().time(), self.name))
            return super().tick_steps(use_sample, send)

    flying = Recorded("flying")
    idle = [Recorded(f"idle{k}") for k in range(8)]
    for vehicle in idle:
        vehicle.phase = Phase.IDLE

    async def run() -> None:
        loop = asyncio.get_running_loop()
        ticker = Ticker(STEP_S)
        ticker.add(flying)
        for vehicle in idle:
            ticker.add(vehicle)
        start = loop.time() + 0.107  # off the idle watches' 20 ms grid

        def arrive() -> None:
            flying.telemetry.sample = _Sample(loop.time())
            ticker.sample_arrived(flying)

        for index in range(100):
            loop.call_at(start + index * STEP_S, arrive)
        await asyncio.sleep(0.1 + 100 * STEP_S)
        for vehicle in (flying, *idle):
            ticker.remove(vehicle)

    virtual_time.run(run())
    instants = {round(when, 9) for when, _ in flying.ticks}
    flown_from = sorted(instants)[10] + IDLE_PERIOD_S  # the samples answered, watches merged
    for vehicle in idle:
        watched = [round(when, 9) for when, _ in vehicle.ticks if when >= flown_from]
        assert len(watched) >= 15, len(watched)  # ~10 Hz over 2 s
        assert set(watched) <= instants, sorted(set(watched) - instants)
        gaps = np.diff(watched)
        assert gaps.min() >= IDLE_PERIOD_S - IDLE_EARLY_S - 1e-9 and gaps.max() <= 0.14, gaps
    # in its batch the flying vehicle's tick comes first (its setpoint out first); a watch
    # whose own deadline falls on the sample's very instant may run just before, alone
    first: dict[float, str] = {}
    for when, name in order:
        first.setdefault(round(when, 9), name)
    wrong = sorted(when for when in instants if first[when] != "flying")
    assert len(wrong) <= 0.05 * len(instants), [
        (w, [n for t, n in order if round(t, 9) == w]) for w in wrong[:3]
    ]


def _core_calls(count: int, **changes) -> list[tuple]:
    """``count`` vehicles' core.step arguments as a vehicle's tick yields them."""
    params = replace(controller_params(load_config(None)), kalman_alongside=False, **changes)
    calls = []
    for k in range(count):
        position = np.array([[0.1 * k, -0.05 * k, -1.0]])
        state = core.initial_state(params, position)
        reference = core.Reference(
            position + np.array([0.3, 0.0, 0.0]), np.zeros(1), np.zeros((1, 3)), np.zeros((1, 3))
        )
        measurement = core.Measurement(position, np.ones(1, bool), np.zeros((1, 3)))
        calls.append((params, state, reference, measurement, None))
    return calls


def _batch(calls: list) -> list:
    """``calls`` as a batch's (slot, steps, call) entries, each slot its own vehicle."""
    return [(SimpleNamespace(agent=object()), None, call) for call in calls]


@pytest.mark.parametrize("count", [3, FLOATS_BELOW + 2])
def test_a_batchs_core_steps_are_each_vehicles_own_and_a_broken_one_spares_the_others(count):
    """One by one on floats below FLOATS_BELOW, one core.step on the worker's bank
    (``Ticker._bank``) above: either way each vehicle gets its own step's result, and a
    vehicle whose inputs raise gets its error while the others fly on; a bank's step
    that fell back one by one is counted for ``status``."""
    calls = _core_calls(count)
    params, state, reference, _, _ = calls[1]
    calls[1] = (
        params,
        state,
        reference,
        core.Measurement(np.zeros((1, 2)), np.ones(1, bool)),
        None,
    )
    ticker = Ticker(STEP_S)
    batch = _batch(calls)
    results = _step_together(batch, ticker)
    assert isinstance(results[1], Exception)
    fallbacks = int(count >= FLOATS_BELOW)
    assert ticker.stats.step_fallbacks == fallbacks
    for k, (call, result) in enumerate(zip(calls, results, strict=True)):
        if k == 1:
            continue
        expected_state, command, telemetry = core.step(*call)
        floats_atol = 1e-12 if fallbacks else 1e-9  # on floats: the core's rounding
        np.testing.assert_allclose(
            result[1], core.sent_and_logged(command, telemetry)[0], rtol=1e-9, atol=floats_atol
        )
        np.testing.assert_allclose(result[0].z1, expected_state.z1, rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(result[0].history, expected_state.history, rtol=1e-9)
    good = [entry for k, entry in enumerate(batch) if k != 1]
    assert not any(isinstance(r, Exception) for r in _step_together(good, ticker))
    assert ticker.stats.step_fallbacks == fallbacks


def test_a_small_batch_the_floats_do_not_serve_is_stepped_as_one(monkeypatch):
    """The P-P law is not on floats: three vehicles of it are one core.step of N = 3, not
    three of N = 1 (175 µs each)."""
    calls = _core_calls(3, law="pp")
    sizes = []
    step = core.step

    def counted(params, state, *rest):
        sizes.append(state.z1.shape[0])
        return step(params, state, *rest)

    monkeypatch.setattr(core, "step", counted)
    results = _step_together(_batch(calls), Ticker(STEP_S))
    assert sizes == [3]
    for call, result in zip(calls, results, strict=True):
        _, command, telemetry = step(*call)
        np.testing.assert_allclose(result[1], core.sent_and_logged(command, telemetry)[0])


class _Stepped(_Vehicle):
    """Vehicle ``k`` whose tick yields ``calls[k]`` (its core.step arguments), holds what
    comes back equal to its own core step's, and notes in ``events`` when it began, was
    sent and was logged."""

    def __init__(self, k: int, calls: list, events: list, step=core.step) -> None:
        super().__init__()
        self.k, self.calls, self.events, self.step = k, calls, events, step

    def tick_steps(self, use_sample: bool, send: bool):
        self.events.append(("begun", self.k))
        state, floats = yield self.calls[self.k]
        expected_state, command, telemetry = self.step(*self.calls[self.k])
        np.testing.assert_allclose(state.z1, expected_state.z1, rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(
            floats, core.sent_and_logged(command, telemetry)[0], rtol=1e-9, atol=1e-12
        )
        self.events.append(("sent", self.k))
        yield SENT
        self.events.append(("logged", self.k))


@pytest.mark.parametrize("count", [3, FLOATS_BELOW + 2])
def test_a_batchs_setpoints_all_go_out_before_its_log_rows(count):
    """A vehicle's tick yields SENT once its setpoint is out, and the batch's log rows
    (25 µs each) wait for every setpoint. Below FLOATS_BELOW, each vehicle on floats is
    answered as soon as its own tick has its arguments, before the next one's begins."""
    events = []
    calls = _core_calls(count)
    vehicles = [_Stepped(k, calls, events) for k in range(count)]

    async def run() -> None:
        ticker = Ticker(STEP_S)
        for vehicle in vehicles:
            ticker.add(vehicle)
        ticker._steps(list(ticker.slots.values()), asyncio.get_running_loop().time())

    virtual_time.run(run())
    kinds = [kind for kind, _ in events]
    assert kinds.count("sent") == kinds.count("logged") == count
    assert max(i for i, e in enumerate(kinds) if e == "sent") < kinds.index("logged")
    if count < FLOATS_BELOW:  # begun, sent, begun, sent, …, then the rows
        assert kinds == ["begun", "sent"] * count + ["logged"] * count
    else:  # every tick to its arguments, one core step, the setpoints, the rows
        assert kinds == ["begun"] * count + ["sent"] * count + ["logged"] * count


def test_a_large_batch_is_answered_in_chunks_the_longest_waiting_first(monkeypatch):
    """A worker behind answers more than CHUNK vehicles in chunks of at least FLOATS_BELOW,
    each its own core step: the longest waiting chunk's setpoints go out before the next
    chunk's ticks begin, and every log row waits for every setpoint."""
    count = 2 * CHUNK + 8
    events = []
    calls = _core_calls(count)
    sizes = []
    step = core.step

    def counted(params, state, *rest):
        sizes.append(state.z1.shape[0])
        return step(params, state, *rest)

    vehicles = [_Stepped(k, calls, events) for k in range(count)]

    async def run() -> None:
        now = asyncio.get_running_loop().time()
        ticker = Ticker(STEP_S)
        for vehicle in vehicles:
            ticker.add(vehicle)
        for k, slot in enumerate(ticker.slots.values()):  # vehicle k's deadline k ms ago
            slot.deadline_s = now - 0.001 * k
        ticker._steps(list(ticker.slots.values()), now)

    monkeypatch.setattr(core, "step", counted)
    virtual_time.run(run())
    parts = -(-count // CHUNK)
    assert len(sizes) == parts and min(sizes) >= FLOATS_BELOW and sum(sizes) == count
    kinds = [kind for kind, _ in events]
    expected = []
    longest_first = list(range(count - 1, -1, -1))
    start = 0
    for size in sizes:
        chunk = longest_first[start : start + size]
        expected += [("begun", k) for k in chunk] + [("sent", k) for k in chunk]
        start += size
    assert events[: 2 * count] == expected
    assert kinds[2 * count :] == ["logged"] * count


def test_a_vehicle_killed_between_its_sample_and_its_tick_waits_for_its_watch(monkeypatch):
    """A kill (phase no longer ours) after a sample was taken to be answered, before the
    batch runs: the batch leaves it to the 10 Hz watch, and its unanswered sample must
    not make it due again at once — a timer due 'at the sample' would run the loop for
    nothing, without end (the clock does not move)."""
    vehicle = _Vehicle()
    runs = []
    run_batch = Ticker._run

    def counted(self) -> None:
        runs.append(asyncio.get_running_loop().time())
        if len(runs) > 1000:
            raise AssertionError("the ticker runs without end")
        run_batch(self)

    monkeypatch.setattr(Ticker, "_run", counted)

    async def run() -> None:
        loop = asyncio.get_running_loop()
        ticker = Ticker(STEP_S)
        ticker.add(vehicle)
        for _ in range(3):  # flying: each sample answered
            await asyncio.sleep(STEP_S)
            vehicle.telemetry.sample = _Sample(loop.time())
            ticker.sample_arrived(vehicle)
        await asyncio.sleep(0.001)
        vehicle.telemetry.sample = _Sample(loop.time())
        ticker.sample_arrived(vehicle)
        vehicle.phase = Phase.IDLE  # killed before the batch runs
        killed = loop.time()
        await asyncio.sleep(0.5)
        ticker.remove(vehicle)
        return killed

    killed = virtual_time.run(run())
    # its last sample's tick, then the watch's 10 Hz (5 over 0.5 s)
    after = [t for t, _ in vehicle.ticks if t >= killed]
    assert 4 <= len(after) <= 8, after
    watched = [t for t in after if t > killed + STEP_S]
    assert np.diff(watched).min() >= IDLE_PERIOD_S - IDLE_EARLY_S - 1e-9, after
    assert len([t for t in runs if t >= killed]) < 20, runs
