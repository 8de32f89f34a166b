"""The oscillation detector of the supervisor (issue 8's guard): one tick in, a verdict out. Pure.

A controller whose gains do not suit its vehicle (a longer delay τ than the model's
Eq. 6, a slower attitude loop) falls into a limit cycle: the commanded tilt swings
from side to side, period ≈ 1 s, amplitude tens of degrees, and never settles. A
manoeuvre, however hard, is different: the tilt the reference asks for goes one way,
then back once to brake (a step: +14°, −14°, done), and a sine reference swings it
slowly. So the detector wants both, measured on the commanded roll and pitch:

- **size**: the tilt's RMS about its own running mean (so that a vehicle leaning into
  a steady wind, or on an attitude zero-drift, is not "tilted"), exponentially
  weighted over ``window_s``;
- **repetition**: the number of sign reversals of that deviation, per axis, within
  the last ``window_s``, each counted only once the deviation has crossed the band
  ``±reversal_band_rad`` to the other side (a Schmitt trigger: noise and the small
  hover jitter do not count).

It trips when, on one axis, ``reversals`` reversals fell in the window and the RMS is
above ``tilt_rms_rad`` at the same tick. Thresholds are ``safety.oscillation_*`` in
the configuration; ``tests/test_oscillation.py`` shows their margins over the study's
scenarios and mismatch corners, and the trip on the bring-up issue's vehicle.

Scalar ``math`` on one vehicle (the supervisor's case): two axes, a few flops a tick.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

AXES = ("roll", "pitch")


@dataclass(frozen=True)
class OscillationLimits:
    """The thresholds (from ``safety.oscillation_*``), in SI units."""

    window_s: float
    tilt_rms_rad: float
    reversal_band_rad: float
    reversals: int

    def __post_init__(self) -> None:
        if not self.window_s > 0.0:
            raise ValueError(f"oscillation window_s must be > 0 s, got {self.window_s}")
        if not (self.tilt_rms_rad > 0.0 and self.reversal_band_rad > 0.0):
            raise ValueError("oscillation tilt_rms_rad and reversal_band_rad must be > 0")
        if self.reversals < 1:
            raise ValueError(f"oscillation reversals must be >= 1, got {self.reversals}")


@dataclass(frozen=True)
class OscillationWatch:
    """What the detector remembers between ticks. ``clock_s`` None: nothing seen yet."""

    clock_s: float | None = None
    mean_rad: tuple[float, float] = (0.0, 0.0)  # running mean of (roll, pitch)
    mean_square_rad2: float = 0.0  # running mean of |tilt − mean|², both axes
    side: tuple[int, int] = (0, 0)  # per axis: +1 / −1 beyond the band, 0 not yet
    reversals_s: tuple[tuple[float, ...], tuple[float, ...]] = ((), ())  # instants, per axis

    @property
    def tilt_rms_rad(self) -> float:
        return math.sqrt(self.mean_square_rad2)

    def reversal_count(self) -> int:
        """Reversals in the window on the axis that has most."""
        return max(len(r) for r in self.reversals_s)


@dataclass(frozen=True)
class Verdict:
    tripped: bool
    tilt_rms_rad: float
    reversals: int


def observe(
    watch: OscillationWatch,
    clock_s: float,
    tilt_rad: tuple[float, float],
    limits: OscillationLimits,
) -> tuple[OscillationWatch, Verdict]:
    """One control tick: ``tilt_rad`` the commanded (roll, pitch) in rad at control time
    ``clock_s`` (s). Returns the new watch and whether it trips now."""
    if not (math.isfinite(tilt_rad[0]) and math.isfinite(tilt_rad[1])):
        return watch, Verdict(False, 0.0, 0)  # a NaN would poison the running mean for good
    if watch.clock_s is None:
        # the first tick: the running mean starts on it, not on level (a take-off into
        # a steady wind begins leaning)
        start = OscillationWatch(clock_s=clock_s, mean_rad=(float(tilt_rad[0]), float(tilt_rad[1])))
        return start, Verdict(False, 0.0, 0)
    dt_s = max(clock_s - watch.clock_s, 0.0)
    weight = 1.0 - math.exp(-dt_s / limits.window_s)  # the EWMA's share of this tick
    oldest_s = clock_s - limits.window_s
    means, sides, reversals = [], [], []
    square = 0.0
    for axis in range(2):
        mean = watch.mean_rad[axis] + weight * (tilt_rad[axis] - watch.mean_rad[axis])
        deviation = tilt_rad[axis] - mean
        square += deviation * deviation
        side = watch.side[axis]
        instants = tuple(t for t in watch.reversals_s[axis] if t > oldest_s)
        now_side = (
            1
            if deviation > limits.reversal_band_rad
            else (-1 if deviation < -limits.reversal_band_rad else side)
        )
        if side != 0 and now_side == -side:
            instants = (*instants, clock_s)
        means.append(mean)
        sides.append(now_side)
        reversals.append(instants)
    mean_square = watch.mean_square_rad2 + weight * (square - watch.mean_square_rad2)
    new = OscillationWatch(
        clock_s=clock_s,
        mean_rad=(means[0], means[1]),
        mean_square_rad2=mean_square,
        side=(sides[0], sides[1]),
        reversals_s=(reversals[0], reversals[1]),
    )
    count = new.reversal_count()
    rms = new.tilt_rms_rad
    return new, Verdict(count >= limits.reversals and rms > limits.tilt_rms_rad, rms, count)
