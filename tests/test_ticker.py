"""When the real-time clock ticks (``ticker.Ticker``, issue 9), on a real event loop with
stand-in vehicles whose samples arrive on a schedule: each answered at once, a stream
faster than ours kept to 50 Hz, a lost sample replaced at its deadline, a late tick not
making the next punctual sample wait. The counts and intervals are behaviour (what
ticked when), with margins far wider than the loop's own jitter."""

import asyncio
import time
from dataclasses import dataclass

import numpy as np

from madrc_offboard.supervisor import Phase
from madrc_offboard.ticker import Ticker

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

    def __init__(self, busy_tick: int | None = None) -> None:
        self.phase = Phase.FLYING
        self.clock = _Clock()
        self.telemetry = _Telemetry()
        self.ticks: list[tuple[float, bool]] = []  # (when, whether it took a fresh sample)
        self.used: _Sample | None = None
        self.busy_tick = busy_tick

    def tick_steps(self, use_sample: bool, send: bool):
        fresh = self.telemetry.sample is not self.used
        self.used = self.telemetry.sample
        self.ticks.append((time.monotonic(), fresh))
        if len(self.ticks) == self.busy_tick:  # a tick held up 6 ms after its sample
            until = time.monotonic() + 0.006
            while time.monotonic() < until:
                pass
        return iter(())

    def tick_done(self) -> None:
        pass

    def tick_failed(self, error) -> None:
        raise AssertionError(error)

    def fail(self, reason: str) -> None:
        raise AssertionError(reason)


def _fly(period_s: float, duration_s: float = 1.6, lost=(), busy_tick=None):
    """Samples every ``period_s`` (those numbered in ``lost`` never come); returns the
    vehicle's ticks and the samples' arrival times."""
    vehicle = _Vehicle(busy_tick)
    arrivals = []

    async def run() -> None:
        loop = asyncio.get_running_loop()
        ticker = Ticker(STEP_S)
        ticker.add(vehicle)
        start = loop.time() + 0.1
        count = int(duration_s / period_s)

        def arrive(index: int) -> None:
            vehicle.telemetry.sample = _Sample(loop.time())
            arrivals.append(loop.time())
            ticker.sample_arrived(vehicle)

        for index in range(count):
            if index not in lost:
                loop.call_at(start + index * period_s, arrive, index)
        await asyncio.sleep(0.1 + duration_s + 0.05)
        ticker.remove(vehicle)

    asyncio.run(run())
    return vehicle.ticks, arrivals


def _flying(ticks, arrivals):
    """The ticks from the first sample on."""
    return [t for t in ticks if t[0] >= arrivals[0]]


def test_each_sample_of_a_stream_at_our_rate_is_answered_at_once():
    ticks, arrivals = _fly(STEP_S)
    flying = _flying(ticks, arrivals)
    fresh = [t for t, took in flying if took]
    assert len(fresh) >= len(arrivals) - 2  # every one (the first may lock the clock)
    delays = [min(t - a for t in fresh if t >= a) for a in arrivals[2:]]
    assert np.percentile(delays, 50) < 0.003  # at once, not at a deadline's phase


def test_a_faster_stream_is_answered_at_our_rate():
    """57 Hz, within the 10 % that passes for our rate: still 50 ticks a second."""
    ticks, arrivals = _fly(1 / 57.0, duration_s=2.0)
    flying = _flying(ticks, arrivals)
    rate = (len(flying) - 1) / (flying[-1][0] - flying[0][0])
    assert 47.0 < rate < 52.5, rate
    assert len(arrivals) > 1.1 * len(flying)


def test_a_lost_sample_is_replaced_by_the_deadline_and_no_period_doubles():
    lost = set(range(10, 80, 7))
    ticks, arrivals = _fly(STEP_S, lost=lost)
    flying = _flying(ticks, arrivals)
    intervals = np.diff([t for t, _ in flying])
    assert intervals.max() < 0.030, intervals.max()  # a deadline at 23 ms, not 40
    assert sum(not took for _, took in flying) >= len(lost) - 1  # predict-only ticks
    assert abs(len(flying) - 0.02**-1 * (flying[-1][0] - flying[0][0])) < 4


def test_a_late_tick_does_not_hold_back_the_next_sample():
    """A tick held up 6 ms: the next sample, 14 ms after it, is still answered at once
    (spaced from the last sample, not the tick) — no 34 ms period."""
    ticks, arrivals = _fly(STEP_S, busy_tick=30)
    flying = _flying(ticks, arrivals)
    intervals = np.diff([t for t, _ in flying])
    assert intervals.max() < 0.028, intervals.max()
