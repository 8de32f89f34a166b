"""The controller's timing as the vehicle sees it: latency and setpoint period, per vehicle.

Pure: the emulator's shell hands in nanosecond time stamps (CLOCK_REALTIME, the
kernel's receive stamp of a datagram when it has one); nothing here reads a
clock. Bounded: percentiles are taken over the last ``RING_SAMPLES`` samples of
each figure (a ring that grows to that size and then wraps), counts and maxima
over the whole run, so a 30-minute fleet flight does not grow memory.

- latency: from the moment a datagram carrying LOCAL_POSITION_NED was written to
  the socket to the arrival of the first SET_ATTITUDE_TARGET datagram after it
  (one sample per state datagram; a state not answered within ``ENGAGED_NS``, or
  answered only by the first setpoint of an engagement, is counted as
  ``unanswered``, not as a latency: nobody was flying the vehicle).
- setpoint period: between consecutive SET_ATTITUDE_TARGET arrivals while the
  controller is engaged. The gap before the first setpoint and after the last is
  not a period; a gap over ``ENGAGED_NS`` ends an engagement and is not counted
  either, so a period is at most 0.5 s. ``gaps_over_40ms`` counts the periods
  over two 20 ms control periods; ``max_gap_end_unix_s`` is when the longest one
  ended (the arrival of the setpoint after it), to find its cause in the logs.
  ``gaps_over_40ms_unasked`` counts those in which this side was silent for over 40 ms
  too (the longest span without a state sent, from the setpoint before the gap to the
  one that ended it): the machine held both sides at once, since a controller with a
  deadline ticks without states. A daemon that does not answer leaves its states coming
  a period apart: its gap is asked. (First, 5cab3ff, a gap was asked when a state had
  waited 40 ms in it; a controller held 45-60 ms while the states kept coming leaves
  none waiting that long, so a daemon's own gaps under 60 ms were counted unasked.)
"""

from __future__ import annotations

import numpy as np

RING_SAMPLES = 30_000  # percentiles over the last this many samples of a figure
ENGAGED_NS = 500_000_000  # 0.5 s: a longer silence is not an answer, nor a period
GAP_NS = 40_000_000  # a period over 40 ms: a missed control period
MAX_PENDING = 256  # states remembered while waiting for an answer (0.5 s at 500 Hz)


class SampleRing:
    """The last ``capacity`` samples (ms, float32: a microsecond's resolution up to 8 s;
    150 vehicles' two rings of 30 000 take 36 MB), grown by doubling up to it."""

    def __init__(self, capacity: int = RING_SAMPLES) -> None:
        self.capacity = capacity
        self.values = np.empty(0, dtype=np.float32)
        self.count = 0  # every sample ever added
        self.max = -np.inf

    def add(self, value: float) -> None:
        size = len(self.values)
        if self.count >= size and size < self.capacity:
            grown = np.empty(min(self.capacity, max(64, 2 * size)), dtype=np.float32)
            grown[:size] = self.values
            self.values = grown
        self.values[self.count % len(self.values)] = value
        self.count += 1
        if value > self.max:
            self.max = value

    def recent(self) -> np.ndarray:
        return self.values[: min(self.count, len(self.values))]

    def summary(self) -> dict:
        """p50, p99 (of the last ``capacity``), max and count (of all), in ms, 3 decimals."""
        recent = self.recent()
        if not len(recent):
            return {"p50": None, "p99": None, "max": None, "count": 0}
        p50, p99 = np.percentile(recent, [50, 99])
        return {
            "p50": round(float(p50), 3),
            "p99": round(float(p99), 3),
            "max": round(float(self.max), 3),
            "count": self.count,
        }


class LinkTiming:
    """One vehicle's outside view of its controller (see the module's docstring)."""

    def __init__(self, system_id: int, kernel_stamps: bool) -> None:
        self.system_id = system_id
        self.kernel_stamps = kernel_stamps
        self.pending_ns: list[int] = []  # departures of states not answered yet
        self.latency = SampleRing()
        self.period = SampleRing()
        self.states_sent = 0
        self.unanswered = 0
        self.last_setpoint_ns: int | None = None
        self.gaps_over_40ms = 0
        self.max_gap_end_ns: int | None = None
        self.gaps_over_40ms_unasked = 0

    def state_sent(self, departure_ns: int) -> None:
        self.states_sent += 1
        if len(self.pending_ns) >= MAX_PENDING:
            del self.pending_ns[0]
            self.unanswered += 1
        self.pending_ns.append(departure_ns)

    def setpoint_arrived(self, arrival_ns: int) -> None:
        last = self.last_setpoint_ns
        silent_ns = 0 if last is None else _longest_silence_ns(last, self.pending_ns, arrival_ns)
        if last is None or arrival_ns - last > ENGAGED_NS:
            # the first setpoint of an engagement answers no state: the controller was not
            # streaming while they went out (a take-off's first setpoint came up to 0.5 s
            # after states it never saw as questions: 100-480 ms "latencies")
            self.unanswered += len(self.pending_ns)
            self.pending_ns.clear()
        for departure_ns in self.pending_ns:
            waited_ns = arrival_ns - departure_ns
            if waited_ns > ENGAGED_NS:
                self.unanswered += 1
            else:  # a kernel stamp may precede our own clock read by a hair: never < 0
                self.latency.add(max(waited_ns, 0) / 1e6)
        self.pending_ns.clear()
        self.last_setpoint_ns = arrival_ns
        if last is None:
            return
        gap_ns = arrival_ns - last
        if gap_ns > ENGAGED_NS:  # the end of one engagement and the start of the next
            return
        if gap_ns / 1e6 > self.period.max:
            self.max_gap_end_ns = arrival_ns
        self.period.add(max(gap_ns, 0) / 1e6)
        if gap_ns > GAP_NS:
            self.gaps_over_40ms += 1
            self.gaps_over_40ms_unasked += silent_ns > GAP_NS

    def summary(self) -> dict:
        period = self.period.summary()
        return {
            "system_id": self.system_id,
            "clock": "kernel" if self.kernel_stamps else "recv",
            "latency_ms": self.latency.summary(),
            "setpoint_period_ms": period,
            "max_gap_ms": period["max"],
            "gaps_over_40ms": self.gaps_over_40ms,
            "gaps_over_40ms_unasked": self.gaps_over_40ms_unasked,
            "max_gap_end_unix_s": None
            if self.max_gap_end_ns is None
            else self.max_gap_end_ns / 1e9,
            "states_sent": self.states_sent,
            "unanswered": self.unanswered + len(self.pending_ns),
        }


def _longest_silence_ns(last_ns: int, departures_ns: list[int], arrival_ns: int) -> int:
    """The longest span from ``last_ns`` to ``arrival_ns`` with no state sent, the states
    sent in it being ``departures_ns`` (in the order sent; one sent before ``last_ns``
    starts no span)."""
    longest, previous = 0, last_ns
    for departure_ns in departures_ns:
        if departure_ns > previous:
            longest = max(longest, departure_ns - previous)
            previous = departure_ns
    return max(longest, arrival_ns - previous)
