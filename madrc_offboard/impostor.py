"""A second sender behind the vehicle's address, without signing: evidence, not proof.

Unsigned MAVLink lets anyone who reaches the link speak as the vehicle: the peer-address
lock of ``link.VehicleLink`` does not stop a program that forges the vehicle's source
address (issue 10: forged LOCAL_POSITION_NED 30 cm off the truth threw the vehicle 4.3 m).
Two things betray a mixture of two senders, and neither is needed by one honest sender:

- **Two sequence series** (``SeriesWatch``). Every MAVLink frame of one channel carries
  the next number of one 8-bit counter. One sender over a faulty link gives gaps (loss),
  late numbers that fill a gap (reordering) and repeats with the same contents
  (duplication); a resumed or restarted stream starts anywhere, but once, after a
  silence. A second sender gives numbers that fit none of these while the first series
  goes on, and sooner or later a number both used, with different contents.
- **Positions that disagree** (``TrackWatch``). A LOCAL_POSITION_NED is checked against
  the last accepted one moved on by its velocity. One that departs from that track by
  more than ``DEPART_M`` (or six times the track's own scatter) is held back, not flown:
  the next sample says whether it was a step of the estimate (an EKF reset: the next one
  follows it, and is accepted) or an outlier (the next one is back on the old track).
  Outliers that come back again and again are two streams.

Both only judge and remember; ``telemetry.Telemetry`` refuses what they refuse, and the
supervisor hands a vehicle whose link is proven mixed to the autopilot's own landing.
No clocks: the caller passes each message's arrival time.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from enum import Enum

WINDOW = 64  # sequence numbers behind the newest that may still arrive (late, or twice)
RESYNC_GAP_S = 0.5  # after this silence a series may start anywhere (blackout, reboot) …
RESYNC_SHARE = 0.5  # … or after a silence of half the time the numbers skipped take
INTERVAL_SMOOTHING = 0.05  # share of each new frame interval in the mean
ADOPT_S = 0.5  # a new series whose predecessor has been silent this long replaces it
EVIDENCE_WINDOW_S = 2.0
SERIES_EVIDENCE = 3  # out-of-series frames while the main series goes on, or reused numbers
TRACK_EVIDENCE = 2  # positions that left the track and came back, within the window
CLEAR_S = 10.0  # no evidence this long: the link is trusted again (a take-off may follow)

DEPART_M = 0.10  # a position this far off its predicted track is held back …
DEPART_SCATTER = 6.0  # … or this many times the track's RMS prediction error, if larger
SCATTER_SMOOTHING = 0.02  # share of each accepted sample's error² in the mean square
TRACK_GAP_S = 0.25  # samples further apart than this are not predicted: the track restarts
WARM_UP_SAMPLES = 25  # accepted unjudged, to learn the track's scatter (a noisy estimate)


class Seen(Enum):
    IN_SERIES = "in_series"  # the next number, a late one, or a true duplicate
    FOREIGN = "foreign"  # fits no series of this sender: refused
    REUSED = "reused"  # a number already used, with other contents: refused


class SeriesWatch:
    """One sender's (system, component) sequence numbers."""

    def __init__(self) -> None:
        self.head: int | None = None
        self.head_at = -math.inf
        self.contents: dict[int, int | None] = {}  # number → CRC, the last WINDOW used
        self.holes: set[int] = set()  # numbers skipped: they may still come, late
        self.other_head: int | None = None  # a second series, if one has shown up
        self.other_since = -math.inf
        self.other_at = -math.inf
        self.mean_interval_s: float | None = None  # between the series' frames

    def observe(self, seq: int, crc: int | None, now: float) -> tuple[Seen, bool]:
        """What frame ``seq`` (with checksum ``crc``) is; and whether it is evidence of a
        second sender (an out-of-series frame while the main series also goes on, or a
        reused number)."""
        head = self.head
        if head is None:
            self._restart(seq, crc, now)
            return Seen.IN_SERIES, False
        ahead = (seq - head) & 0xFF
        if 1 <= ahead <= WINDOW:
            self._advance(seq, crc, ahead, now)
            return Seen.IN_SERIES, False
        behind = (head - seq) & 0xFF
        recent = behind < WINDOW
        if self._silent_for(ahead or 256, now):  # lost on the way, or restarted
            self._restart(seq, crc, now)
            return Seen.IN_SERIES, False
        if recent and seq in self.holes:  # late: reordered on the way
            self.holes.discard(seq)
            self.contents[seq] = crc
            return Seen.IN_SERIES, False
        if recent and seq in self.contents and self.contents[seq] == crc:  # twice
            return Seen.IN_SERIES, False
        if self.other_head is not None and now - self.other_at > RESYNC_GAP_S:
            self.other_head = None  # an old stray: forgotten
        other = self.other_head
        if other is not None and 1 <= (seq - other) & 0xFF <= WINDOW:
            return self._other(seq, crc, now)  # before the used numbers: it may replace them
        if recent and seq in self.contents:
            return Seen.REUSED, True
        return self._other(seq, crc, now)

    def _other(self, seq: int, crc: int | None, now: float) -> tuple[Seen, bool]:
        other = self.other_head
        if other is not None and 1 <= (seq - other) & 0xFF <= WINDOW:
            self.other_head, self.other_at = seq, now
            if now - self.head_at > ADOPT_S and now - self.other_since > ADOPT_S:
                self._restart(seq, crc, now)  # the old series has stopped: a restart
                return Seen.IN_SERIES, False
            # evidence only while the main series lives on beside it
            return Seen.FOREIGN, self.head_at > self.other_since
        # a stray (a frame reordered from before we first heard this sender) or the
        # first of a second series: evidence only once it goes on
        self.other_head, self.other_since, self.other_at = seq, now, now
        return Seen.FOREIGN, False

    def _silent_for(self, skipped: int, now: float) -> bool:
        """The series has been silent long enough for ``skipped`` numbers to have been
        lost (a blackout, a stall: silence goes with a gap in the numbers), or for a
        restart. A second sender speaks between the vehicle's frames, not after a
        silence. In lockstep a simulated second passes in less than one of the wall's."""
        silence_s = now - self.head_at
        if silence_s > RESYNC_GAP_S:
            return True
        interval = self.mean_interval_s
        return interval is not None and silence_s >= RESYNC_SHARE * skipped * interval

    def _restart(self, seq: int, crc: int | None, now: float) -> None:
        self.head, self.head_at = seq, now
        self.contents = {seq: crc}
        self.holes = set()
        self.other_head, self.other_since, self.other_at = None, -math.inf, -math.inf

    def _advance(self, seq: int, crc: int | None, ahead: int, now: float) -> None:
        head = self.head
        interval = (now - self.head_at) / ahead
        mean = self.mean_interval_s
        self.mean_interval_s = (
            interval if mean is None else mean + INTERVAL_SMOOTHING * (interval - mean)
        )
        for step in range(1, ahead):
            self.holes.add((head + step) & 0xFF)
        self.head, self.head_at = seq, now
        self.contents[seq] = crc
        # forget what is now WINDOW or more behind: numbers come round every 256
        for old in range(ahead):
            stale = (seq - WINDOW - old) & 0xFF
            self.contents.pop(stale, None)
            self.holes.discard(stale)


@dataclass(frozen=True)
class TrackPoint:
    position_m: tuple[float, float, float]
    velocity_m_s: tuple[float, float, float]
    boot_ms: int
    arrived: float


class TrackWatch:
    """The position stream's own consistency: prediction from the last accepted sample."""

    def __init__(self) -> None:
        self.last: TrackPoint | None = None
        self.held: TrackPoint | None = None  # a sample that left the track: not yet judged
        self.mean_square_m2 = 0.0
        self.accepted = 0

    def threshold_m(self) -> float:
        return max(DEPART_M, DEPART_SCATTER * math.sqrt(self.mean_square_m2))

    def observe(self, point: TrackPoint) -> tuple[bool, bool]:
        """(accept, evidence): whether ``point`` may be flown, and whether it showed an
        earlier held sample to have been an outlier of a second stream."""
        last, held = self.last, self.held
        if last is None or _elapsed_s(last, point) > TRACK_GAP_S:
            self.last, self.held = point, None
            return True, False
        error = _off_track_m(last, point)
        if self.accepted < WARM_UP_SAMPLES:
            self._accept(point, error)
            return True, False
        if held is not None:
            self.held = None
            if error <= self.threshold_m():  # back on the old track: the held one was not ours
                self._accept(point, error)
                return True, True
            if _off_track_m(held, point) <= self.threshold_m():  # a step that stays: a reset
                self.last = point
                return True, False
            self.held = point  # neither: the newest waits for the next
            return False, True
        if error > self.threshold_m():
            self.held = point
            return False, False
        self._accept(point, error)
        return True, False

    def _accept(self, point: TrackPoint, error_m: float) -> None:
        self.last = point
        self.accepted += 1
        share = max(SCATTER_SMOOTHING, 1.0 / self.accepted)  # a plain mean while warming up
        self.mean_square_m2 += share * (error_m * error_m - self.mean_square_m2)


def _elapsed_s(before: TrackPoint, after: TrackPoint) -> float:
    """The vehicle's own time between two samples where it is plausible, else arrival."""
    vehicle_s = (after.boot_ms - before.boot_ms) / 1000.0
    if 0.0 < vehicle_s <= TRACK_GAP_S:
        return vehicle_s
    return after.arrived - before.arrived


def _off_track_m(before: TrackPoint, after: TrackPoint) -> float:
    """How far ``after`` is from ``before`` moved on by its velocity (m)."""
    dt = _elapsed_s(before, after)
    (x, y, z), (vx, vy, vz) = before.position_m, before.velocity_m_s
    ax, ay, az = after.position_m
    return math.sqrt((ax - x - vx * dt) ** 2 + (ay - y - vy * dt) ** 2 + (az - z - vz * dt) ** 2)


class Evidence:
    """Evidence of a second sender over the last EVIDENCE_WINDOW_S: proven at a count."""

    def __init__(self) -> None:
        self.series: deque[float] = deque()
        self.track: deque[float] = deque()
        self.proven: str | None = None  # why the link is held to be mixed
        self.last_at = -math.inf

    def add(self, kind: str, now: float) -> str | None:
        """One piece of evidence (``"series"`` or ``"track"``); the reason, when this
        one proves a second sender."""
        times = self.series if kind == "series" else self.track
        times.append(now)
        while times and now - times[0] > EVIDENCE_WINDOW_S:
            times.popleft()
        self.last_at = now
        if self.proven is not None:
            return None
        if kind == "series" and len(times) >= SERIES_EVIDENCE:
            self.proven = (
                f"two MAVLink sequence series interleaved ({len(times)} frames out of "
                f"series in {EVIDENCE_WINDOW_S:g} s): a second sender behind the vehicle's "
                "address"
            )
        elif kind == "track" and len(times) >= TRACK_EVIDENCE:
            self.proven = (
                f"position streams disagree ({len(times)} samples off the track and back in "
                f"{EVIDENCE_WINDOW_S:g} s): a second sender behind the vehicle's address"
            )
        return self.proven

    def suspect(self, now: float) -> bool:
        """Evidence within the window, proof or not: no position is used meanwhile."""
        return now - self.last_at <= EVIDENCE_WINDOW_S

    def clear_if_quiet(self, now: float) -> bool:
        """Trust the link again after CLEAR_S without evidence; True when it did."""
        if self.proven is not None and now - self.last_at > CLEAR_S:
            self.proven = None
            self.series.clear()
            self.track.clear()
            return True
        return False
