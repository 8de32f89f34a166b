"""The identification flight's excitation (issue 8): programme time in, command offsets out.

Pure: no clock, no link. The programme is a list of held levels — body roll and
pitch offsets (rad) and a thrust offset (a share of the hover thrust) — added to
the closed loop's own command inside the core (``control.core.Excitation``), so
that the ESO and the predictor know what was sent.

What the fit needs from it (Section 2 fits T and τ of Eq. 6 to step responses):

- sharp edges in roll and in pitch, each level held 0.8 s — four to sixteen times
  the lag T (0.05–0.2 s) plus the delay τ (0.05–0.25 s), so that every edge's
  response settles before the next one;
- doublets (+A then −A) rather than steps: the second half takes back the velocity
  the first gave, so the vehicle stays near its hover point (the loop, slowed to
  ``core.conservative``'s gains, would let a one-sided step carry it ~0.2 m away);
- 4° (NOTES §9's zero-drift is 2.5°; the issue allows ≤ 5°), each doublet flown
  with both signs first, so that an asymmetry is seen and the mean drift cancels;
- thrust doublets of ±8 % of the hover thrust held 0.7 s (35 periods against
  N_U of 1–10), for the thrust delay and the thrust curve's scale κ (Eq. 32);
- a quiet hover first, for the attitude zero-drift and the noise levels.

The slow forward-and-back pass for the linear drag is a reference move, not an
offset: the identification flight flies it with the mission machinery
(``drag_pass``), along the heading (body forward).

``advance`` keeps the vehicle in its box: beyond ``Box.pause_m`` from the hover
point on any axis the offsets stop, and the doublet being flown starts again once
the loop has brought the vehicle back within ``Box.resume_m``; beyond
``Box.abort_m`` the identification is abandoned (the flight lands).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from functools import cached_property

import numpy as np

RUNNING = "running"
DONE = "done"
ABORT = "abort"
PAUSED = "paused"  # the segment name logged while the offsets are paused


@dataclass(frozen=True)
class Level:
    """One held level of the programme. ``group``: the doublet it belongs to (a pause
    restarts the whole doublet, never its second half alone)."""

    segment: str  # what is excited: hover, roll, pitch, thrust (logged per tick)
    roll_rad: float
    pitch_rad: float
    thrust_share: float  # of the hover specific thrust: 0.08 = +8 %
    duration_s: float
    group: int


@dataclass(frozen=True)
class Programme:
    levels: tuple[Level, ...]

    def __post_init__(self) -> None:
        if not self.levels:
            raise ValueError("an excitation programme needs at least one level")
        for level in self.levels:
            if not level.duration_s > 0.0:
                raise ValueError(f"a level must last > 0 s, got {level}")
            if max(abs(level.roll_rad), abs(level.pitch_rad)) > math.radians(5.0) + 1e-12:
                raise ValueError(f"attitude offsets are at most 5° (issue 8), got {level}")
            if abs(level.thrust_share) > 0.2:
                raise ValueError(f"thrust offsets are at most ±20 % of hover, got {level}")

    @cached_property
    def starts_s(self) -> np.ndarray:
        """Programme time (s) at which each level begins."""
        return np.concatenate(([0.0], np.cumsum([lv.duration_s for lv in self.levels])[:-1]))

    @cached_property
    def duration_s(self) -> float:
        return float(sum(lv.duration_s for lv in self.levels))

    def index_at(self, programme_s: float) -> int | None:
        """The level held at programme time ``programme_s`` (s); None once it is over."""
        # within 1 ns of a boundary is on it: programme time is summed from control
        # periods, and 0.02 s is not exact in binary — each level lasts a whole number
        # of periods, none gains or loses one to rounding
        programme_s = programme_s + 1e-9
        if programme_s >= self.duration_s or programme_s < 0.0:
            return None
        return int(np.searchsorted(self.starts_s, programme_s, side="right") - 1)

    def group_start_s(self, index: int) -> float:
        """Programme time at which the doublet holding level ``index`` began."""
        group = self.levels[index].group
        first = next(i for i, lv in enumerate(self.levels) if lv.group == group)
        return float(self.starts_s[first])


def doublets(
    programme: list[Level],
    segment: str,
    roll_rad: float,
    pitch_rad: float,
    thrust_share: float,
    hold_s: float,
    rest_s: float,
    repeats: int,
) -> None:
    """Append ``repeats`` doublets (+level for hold_s, −level for hold_s, rest for
    rest_s), alternating which sign comes first."""
    for repeat in range(repeats):
        group = (programme[-1].group + 1) if programme else 0
        sign = 1.0 if repeat % 2 == 0 else -1.0
        for s in (sign, -sign):
            programme.append(
                Level(segment, s * roll_rad, s * pitch_rad, s * thrust_share, hold_s, group)
            )
        programme.append(Level(segment, 0.0, 0.0, 0.0, rest_s, group))


# The default design (module docstring): 3 s quiet hover, then per axis three doublets.
ATTITUDE_STEP_DEG = 4.0
ATTITUDE_HOLD_S = 0.8
ATTITUDE_REST_S = 1.2
THRUST_STEP_SHARE = 0.08
THRUST_HOLD_S = 0.7
THRUST_REST_S = 1.0
QUIET_HOVER_S = 3.0
DOUBLETS_PER_AXIS = 3


def default_programme(
    attitude_step_deg: float = ATTITUDE_STEP_DEG,
    thrust_step_share: float = THRUST_STEP_SHARE,
    repeats: int = DOUBLETS_PER_AXIS,
) -> Programme:
    """Quiet hover; roll, pitch and thrust doublets (module docstring): 27 s at the
    defaults."""
    step = math.radians(attitude_step_deg)
    levels = [Level("hover", 0.0, 0.0, 0.0, QUIET_HOVER_S, 0)]
    doublets(levels, "roll", step, 0.0, 0.0, ATTITUDE_HOLD_S, ATTITUDE_REST_S, repeats)
    doublets(levels, "pitch", 0.0, step, 0.0, ATTITUDE_HOLD_S, ATTITUDE_REST_S, repeats)
    doublets(levels, "thrust", 0.0, 0.0, thrust_step_share, THRUST_HOLD_S, THRUST_REST_S, repeats)
    return Programme(tuple(levels))


@dataclass(frozen=True)
class Box:
    """The box around the hover point (m, per axis: a 1 m box is abort_m = 0.5)."""

    pause_m: float = 0.35
    resume_m: float = 0.15
    abort_m: float = 0.5

    def __post_init__(self) -> None:
        if not 0.0 < self.resume_m < self.pause_m < self.abort_m:
            raise ValueError(f"need 0 < resume_m < pause_m < abort_m, got {self}")


@dataclass(frozen=True)
class Progress:
    """Where the programme is: its own time (s), which stands still while paused."""

    programme_s: float = 0.0
    elapsed_s: float = 0.0  # control time since the start, pauses included
    paused: bool = False
    pauses: int = 0
    verdict: str = RUNNING
    reason: str = ""
    largest_excursion_m: float = 0.0


@dataclass(frozen=True)
class Offsets:
    """This tick's offsets: body roll, pitch (rad), specific thrust (m/s²)."""

    roll_rad: float
    pitch_rad: float
    specific_thrust_m_s2: float
    segment: str


NO_OFFSETS = Offsets(0.0, 0.0, 0.0, "")


def excursion_m(position_ned_m: np.ndarray, hover_ned_m: np.ndarray) -> float:
    """Largest per-axis distance (m) from the hover point: the box's measure."""
    return float(np.max(np.abs(np.asarray(position_ned_m) - np.asarray(hover_ned_m))))


def advance(
    programme: Programme,
    box: Box,
    progress: Progress,
    step_s: float,
    excursion: float,
    hover_specific_thrust_m_s2: float,
    budget_s: float = math.inf,
) -> tuple[Progress, Offsets]:
    """One control period of the programme: the new progress and this tick's offsets.

    ``excursion`` (m) is ``excursion_m`` of the vehicle now. Beyond ``box.abort_m``
    the verdict is ABORT; beyond ``box.pause_m`` the offsets stop and the doublet
    flown restarts once the vehicle is back within ``box.resume_m``; after
    ``budget_s`` of control time (pauses included) the programme ends where it is
    (DONE, with the reason) so that the flight keeps to its time.
    """
    if progress.verdict != RUNNING:
        return progress, NO_OFFSETS
    largest = max(progress.largest_excursion_m, excursion)
    progress = replace(progress, elapsed_s=progress.elapsed_s + step_s, largest_excursion_m=largest)
    if excursion > box.abort_m:
        reason = f"left the {2 * box.abort_m:g} m box around the hover point by {excursion:.2f} m"
        return replace(progress, verdict=ABORT, reason=reason), NO_OFFSETS
    if progress.elapsed_s > budget_s:
        reason = (
            f"time budget {budget_s:g} s spent at {progress.programme_s:.1f} s of "
            f"{programme.duration_s:.1f} s ({progress.pauses} pauses)"
        )
        return replace(progress, verdict=DONE, reason=reason), NO_OFFSETS
    index = programme.index_at(progress.programme_s)
    if index is None:
        return replace(progress, verdict=DONE), NO_OFFSETS
    if progress.paused:
        if excursion > box.resume_m:
            return progress, Offsets(0.0, 0.0, 0.0, PAUSED)
        progress = replace(progress, paused=False)
    elif excursion > box.pause_m:
        restart_s = programme.group_start_s(index)
        paused = replace(progress, paused=True, pauses=progress.pauses + 1, programme_s=restart_s)
        return paused, Offsets(0.0, 0.0, 0.0, PAUSED)
    level = programme.levels[index]
    offsets = Offsets(
        level.roll_rad,
        level.pitch_rad,
        level.thrust_share * hover_specific_thrust_m_s2,
        level.segment,
    )
    return replace(progress, programme_s=progress.programme_s + step_s), offsets
