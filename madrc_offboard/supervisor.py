"""The safety rules of a flight: (telemetry, time, configuration) → actions. Pure.

``supervise`` runs every control tick (and while the vehicle is silent). It sees
one ``Situation`` — what the vehicle reports, the flight's phase and reference,
control time — and the little it remembers (``Watch``: since when the vehicle has
looked landed, since when a geofence hold has run). It returns the new ``Watch``
and what must happen, as ``Action``s; the agent carries them out in order. It
sends nothing, waits for nothing, logs nothing.

The rules, in the order they are checked:
1. someone else's flight (IDLE, FOREIGN, RELEASED) is over once the vehicle is
   heard disarmed; one left armed in our mode that nobody flies (released on a lost
   link, or after a hand-over that a blackout swallowed: ArduPilot's GUID_TIMEOUT only
   levels it and holds, drifting) goes to its autopilot's landing (safety.orphan:
   land), as a restarted daemon's orphan does — asked again only if that failed;
2. no HEARTBEAT for safety.link_lost_s: the flight ends LINK_LOST;
   a second sender proven behind the vehicle's address (``impostor``): no position
   of that link is flown; the autopilot lands it on its own estimate (SPOOFED);
3. disarmed under us: a landing if it was on the ground, else DISARMED;
4. out of our mode: PILOT_TOOK_OVER, not fought (in the air: on the ground after
   touchdown, the touchdown may have handed it to the autopilot's landing itself);
5. in the air, no fresh position for stale_position_s: hold level; for
   stale_land_s: the autopilot lands it (POSITION_LOST); position back: resume;
6. outside the geofence or above the ceiling: stop, hold, then land;
7. flying, a sustained oscillation of the commanded tilt (``oscillation.observe``
   with safety.oscillation_*): stop the mission, hold on the conservative gains for
   safety.oscillation_hold_s, then land (OSCILLATION);
8. landing: on the ground for flight.touchdown_s: touchdown.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field, replace
from enum import StrEnum

import numpy as np

from .config import FlightConfig, SafetyConfig
from .mavlink import mavlink
from .oscillation import OscillationLimits, OscillationWatch, observe

TOUCHDOWN_HEIGHT_M = 0.2  # touchdown by position: this close to the take-off height …
TOUCHDOWN_SPEED_M_S = 0.15  # … slower than this vertically …
TOUCHDOWN_PUSH_M = 0.1  # … and the landing's reference this far below it: the ground holds it
# Still, with the reference this far below — a second of the descent without progress —
# is the ground wherever the estimator puts it: PX4's EKF read the grounded vehicle
# 0.4 m above its take-off point (and wandering ±0.3 m) while our thrust sat at the floor.
TOUCHDOWN_BLOCKED_M = 0.5
TOUCHDOWN_BLOCKED_HEIGHT_M = 0.6  # … but within this of the take-off height: a height
# estimate frozen in the air must not read as the ground and cut the thrust
FENCE_SETTLED_M = 0.15  # geofence: the hold has settled this close to its point …
FENCE_SETTLED_M_S = 0.2  # … and this slow, and then the landing begins
FENCE_HOLD_MAX_S = 3.0  # or after this long, settled or not


class Phase(StrEnum):
    IDLE = "idle"  # on the ground, nothing streamed
    FOREIGN = "foreign"  # armed when we first saw it: not ours to fly
    PRESTREAM = "prestream"  # level, idle thrust setpoints before the mode change
    SPOOL_UP = "spool_up"  # armed on the ground, thrust ramping to hover
    FLYING = "flying"  # our controller, following the reference
    STALE_HOLD = "stale_hold"  # no position: level at the hover thrust
    LANDING = "landing"  # our controller, descending to touchdown
    TOUCHDOWN = "touchdown"  # on the ground, thrust going to idle, disarming
    RELEASED = "released"  # the vehicle is in someone else's hands: we send nothing


AIRBORNE = (Phase.FLYING, Phase.STALE_HOLD, Phase.LANDING)
NOT_OURS = (Phase.IDLE, Phase.FOREIGN, Phase.RELEASED)


class Ending(StrEnum):
    LANDED = "LANDED"
    REFUSED = "REFUSED"
    LINK_LOST = "LINK_LOST"
    GEOFENCE = "GEOFENCE"
    POSITION_LOST = "POSITION_LOST"
    PILOT_TOOK_OVER = "PILOT_TOOK_OVER"
    DISARMED = "DISARMED"
    KILLED = "KILLED"
    SIGTERM = "SIGTERM"
    SPOOFED = "SPOOFED"  # a second sender behind the vehicle's address: the autopilot lands it
    OSCILLATION = "OSCILLATION"  # a sustained oscillation: held on conservative gains, landed
    NOT_DISARMED = "NOT_DISARMED"  # down, but the autopilot would not disarm: its landing has it
    FAILED = "FAILED"  # an error in this service: the autopilot's landing has it, the reason says


class Do(StrEnum):
    BECOME_IDLE = "become_idle"  # someone else's flight is over
    FINISH = "finish"  # the flight ends: ending, reason, release
    HAND_OVER = "hand_over"  # the autopilot's own landing
    ORPHAN_LANDING = "orphan_landing"  # not ours, armed in our mode, nobody flying it: land
    STALE_HOLD = "stale_hold"  # hold level, reference frozen
    RESUME = "resume"  # the position is back
    GEOFENCE_HOLD = "geofence_hold"  # stop the mission, hold where the reference stops
    OSCILLATION_HOLD = "oscillation_hold"  # stop the mission, hold on conservative gains
    BEGIN_LANDING = "begin_landing"
    TOUCHDOWN = "touchdown"


@dataclass(frozen=True)
class Action:
    do: Do
    ending: Ending | None = None
    reason: str = ""
    release: bool = False
    fields: dict = field(default_factory=dict)


# a position lost while the core's hover thrust is this far (a fraction) off its steady
# value goes to the autopilot's landing at once, not to a blind hold: the soak (seed 1)
# lost two PX4 vehicles' positions 0.05 s after a 1.6 m/s² downward gust ended, and the
# hold, holding the gust's compensation, climbed them from 2 m to 4.3-6.4 m (ceiling
# 4 m) in 2 s (tests/test_stale_hold.py's copy: 14 % off, 2.79 m in 1.8 s). A vehicle
# whose thrust effectiveness is still being learnt, 4 s after its climb, is 1-2 % off.
# The agent judges its recent hover thrust (over 1 s, vehicle.RECENT_HOVER_TAU_S), not
# one tick's: PX4 SIH's κ swings ±4 % in a hover, and one tick 6-7 % off was handed over
# at once; over 1 s that hover is 2.2 % off at most, and its stale scenario holds
HOVER_IN_FLUX = 0.05


@dataclass(frozen=True)
class Situation:
    """One tick as the supervisor sees it. Time is ``clock_s``, control time (ticks × h);
    ``link_up`` the HEARTBEAT's age against the wall clock, judged by the agent."""

    clock_s: float
    phase: Phase
    link_up: bool
    armed: bool
    armed_confirmed: bool  # we saw it armed in this flight
    custom_mode: int | None
    our_mode: int | None  # the custom_mode we put it in, None before
    position_age_s: float  # control time since the last fresh position
    position_ned_m: np.ndarray | None
    velocity_ned_m_s: np.ndarray | None
    landed_state: int
    reference_position_ned_m: np.ndarray | None  # where the reference is going
    reference_idle: bool
    ground_down_m: float  # the take-off point's down coordinate
    impostor: str | None = None  # why the link is held to carry a second sender
    # (roll, pitch) in rad of the last setpoint the core flew, None when it flies none
    command_tilt_rad: tuple[float, float] | None = None
    in_our_mode: bool = False  # the vehicle's mode is our offboard mode (OFFBOARD, GUIDED_NOGPS)
    # the core's recent hover thrust (a 1 s low-pass) off its steady value (5 s), a
    # fraction of it: a disturbance being compensated (a gust), which a blind hold would
    # go on compensating
    hover_thrust_change: float = 0.0


@dataclass(frozen=True)
class Watch:
    touchdown_since_s: float | None = None  # control time it first looked landed
    fence_hold_since_s: float | None = None  # control time a geofence hold began
    oscillation: OscillationWatch = field(default_factory=OscillationWatch)
    oscillation_hold_since_s: float | None = None  # control time the guard's hold began
    handed_over: bool = False  # the autopilot's landing is asked (or done) since the flight ended


def on_ground(s: Situation) -> bool:
    """The autopilot's land detector says so (EXTENDED_SYS_STATE), or the position does:
    near the take-off height, still, and held there while the landing's reference goes
    on into the ground — or, up to TOUCHDOWN_BLOCKED_HEIGHT_M above it by the estimate,
    still while the reference is TOUCHDOWN_BLOCKED_M below. Height and speed alone are
    not enough: a slow descent crosses the height band slower than the speed bound,
    still in the air; and an estimator whose height drifts on the ground (PX4 SITL:
    0.25-0.4 m) never comes back to the take-off height — the reference pushing on
    below is what says "ground"."""
    if s.landed_state == mavlink.MAV_LANDED_STATE_ON_GROUND:
        return True
    if s.position_ned_m is None:
        return False
    down_m = float(s.position_ned_m[2])
    still = abs(float(s.velocity_ned_m_s[2])) < TOUCHDOWN_SPEED_M_S
    reference = s.reference_position_ned_m
    push_m = math.inf if reference is None else float(reference[2]) - down_m
    height_m = s.ground_down_m - down_m
    blocked = push_m > TOUCHDOWN_BLOCKED_M and height_m < TOUCHDOWN_BLOCKED_HEIGHT_M
    return still and (blocked or (height_m <= TOUCHDOWN_HEIGHT_M and push_m > TOUCHDOWN_PUSH_M))


def supervise(
    s: Situation, watch: Watch, safety: SafetyConfig, flight: FlightConfig
) -> tuple[Watch, tuple[Action, ...]]:
    """The rules above for one tick: the new watch, and what to do (often nothing)."""
    if s.phase in NOT_OURS:
        if s.phase != Phase.IDLE and s.link_up and not s.armed:
            return watch, (Action(Do.BECOME_IDLE, reason="disarmed"),)
        unflown = s.phase != Phase.IDLE and s.link_up and s.armed and s.in_our_mode
        if unflown and safety.orphan == "land" and not watch.handed_over:
            reason = f"armed in our mode (custom_mode {s.custom_mode}) and nobody flies it"
            return replace(watch, handed_over=True), (Action(Do.ORPHAN_LANDING, reason=reason),)
        return watch, ()
    if not s.link_up:
        reason = f"no HEARTBEAT for {safety.link_lost_s:g} s"
        return watch, (Action(Do.FINISH, Ending.LINK_LOST, reason, release=True),)
    if s.impostor is not None and s.phase != Phase.TOUCHDOWN:
        if s.phase == Phase.PRESTREAM:  # not armed: nothing to land
            return watch, (Action(Do.FINISH, Ending.SPOOFED, s.impostor),)
        reason = f"{s.impostor}: the autopilot lands it"
        return watch, (
            Action(Do.HAND_OVER),
            Action(Do.FINISH, Ending.SPOOFED, reason, release=True),
        )
    if s.phase == Phase.PRESTREAM:
        return watch, ()
    if not s.armed and s.our_mode is not None:
        if s.phase == Phase.TOUCHDOWN or not s.armed_confirmed:
            return watch, ()  # our own disarm: the touchdown's procedure ends the flight
        if s.phase == Phase.LANDING and on_ground(s):
            # the autopilot's own land detector was quicker than ours: that is a landing
            reason = "touched down; the vehicle disarmed itself"
            return watch, (Action(Do.FINISH, Ending.LANDED, reason),)
        return watch, (Action(Do.FINISH, Ending.DISARMED, "the vehicle disarmed", release=True),)
    # on the ground at idle, the touchdown may hand it to the autopilot's landing itself
    if s.our_mode is not None and s.custom_mode != s.our_mode and s.phase != Phase.TOUCHDOWN:
        reason = f"the vehicle left our mode (custom_mode {s.custom_mode}): not fighting it"
        return watch, (Action(Do.FINISH, Ending.PILOT_TOOK_OVER, reason, release=True),)
    if s.phase not in AIRBORNE:
        return watch, ()
    age = s.position_age_s
    if age > safety.stale_position_s:
        if s.phase != Phase.STALE_HOLD and abs(s.hover_thrust_change) > HOVER_IN_FLUX:
            # the hold's thrust would be a gust's compensation, held after the gust is gone
            reason = (
                f"no position for {age:.1f} s while the hover thrust was "
                f"{100.0 * s.hover_thrust_change:+.0f} % off its steady value (a gust): "
                "the autopilot lands it"
            )
            return watch, (
                Action(Do.HAND_OVER),
                Action(Do.FINISH, Ending.POSITION_LOST, reason, release=True),
            )
        if s.phase != Phase.STALE_HOLD:
            return watch, (Action(Do.STALE_HOLD, fields={"age_s": round(age, 3)}),)
        if age > safety.stale_land_s:
            reason = f"no position for {age:.1f} s: the autopilot lands it"
            return watch, (
                Action(Do.HAND_OVER),
                Action(Do.FINISH, Ending.POSITION_LOST, reason, release=True),
            )
        return watch, ()
    if s.phase == Phase.STALE_HOLD:
        return watch, (Action(Do.RESUME),)
    if s.phase == Phase.FLYING:
        watch, fence = _geofence(s, watch, safety)
        if fence:  # a fence's hold or landing begins: the guard looks again next tick
            return watch, fence
        return _oscillation(s, watch, safety)
    return _touchdown(s, replace(watch, oscillation=OscillationWatch()), flight)


@functools.lru_cache(maxsize=16)  # asked every flying tick; a vehicle's safety is fixed
def oscillation_limits(safety: SafetyConfig) -> OscillationLimits:
    return OscillationLimits(
        window_s=safety.oscillation_window_s,
        tilt_rms_rad=math.radians(safety.oscillation_tilt_rms_deg),
        reversal_band_rad=math.radians(safety.oscillation_band_deg),
        reversals=safety.oscillation_reversals,
    )


def _oscillation(s: Situation, watch: Watch, safety: SafetyConfig) -> tuple[Watch, tuple]:
    """Rule 7. Once tripped, the hold runs its time and the landing begins (the landing
    is flown on the same conservative gains); a landing begun meanwhile (a geofence
    hold that ended first) ends the hold, since the phase is no longer FLYING."""
    since = watch.oscillation_hold_since_s
    if since is not None:
        if s.clock_s - since >= safety.oscillation_hold_s:
            return replace(watch, oscillation_hold_since_s=None), (Action(Do.BEGIN_LANDING),)
        return watch, ()
    if s.command_tilt_rad is None:
        return replace(watch, oscillation=OscillationWatch()), ()
    limits = oscillation_limits(safety)
    seen, verdict = observe(watch.oscillation, s.clock_s, s.command_tilt_rad, limits)
    watch = replace(watch, oscillation=seen)
    if not verdict.tripped:
        return watch, ()
    rms_deg = math.degrees(verdict.tilt_rms_rad)
    reason = (
        f"sustained oscillation: commanded tilt RMS {rms_deg:.1f}° with {verdict.reversals} "
        f"reversals in {limits.window_s:g} s (limits {safety.oscillation_tilt_rms_deg:g}°, "
        f"{limits.reversals}): mission stopped, holding on conservative gains for "
        f"{safety.oscillation_hold_s:g} s, then landing"
    )
    fields = {
        "tilt_rms_deg": round(rms_deg, 2),
        "reversals": verdict.reversals,
        "window_s": limits.window_s,
        "position": None if s.position_ned_m is None else np.round(s.position_ned_m, 3).tolist(),
        "reference": None
        if s.reference_position_ned_m is None
        else np.round(s.reference_position_ned_m, 3).tolist(),
    }
    action = Action(Do.OSCILLATION_HOLD, Ending.OSCILLATION, reason, fields=fields)
    return replace(watch, oscillation_hold_since_s=s.clock_s), (action,)


def _geofence(s: Situation, watch: Watch, safety: SafetyConfig) -> tuple[Watch, tuple]:
    p = s.position_ned_m
    if watch.fence_hold_since_s is not None:
        # hold first — a vehicle still being blown out must not be descending — then land
        settled = (
            s.reference_idle
            and np.linalg.norm(p - s.reference_position_ned_m) < FENCE_SETTLED_M
            and np.linalg.norm(s.velocity_ned_m_s) < FENCE_SETTLED_M_S
        )
        if settled or s.clock_s - watch.fence_hold_since_s > FENCE_HOLD_MAX_S:
            return replace(watch, fence_hold_since_s=None), (Action(Do.BEGIN_LANDING),)
        return watch, ()
    low, high = safety.geofence_min_ned_m, safety.geofence_max_ned_m
    north, east, down = p.tolist()  # floats: every flying tick
    outside = not (
        low[0] <= north <= high[0] and low[1] <= east <= high[1] and low[2] <= down <= high[2]
    )
    above = s.ground_down_m - down > safety.ceiling_m
    if not (outside or above):
        return watch, ()
    where = "above the ceiling" if above else "outside the geofence"
    reason = f"at {np.round(p, 2).tolist()}: {where}"
    action = Action(
        Do.GEOFENCE_HOLD, Ending.GEOFENCE, reason, fields={"position": np.round(p, 3).tolist()}
    )
    return replace(watch, fence_hold_since_s=s.clock_s), (action,)


def _touchdown(s: Situation, watch: Watch, flight: FlightConfig) -> tuple[Watch, tuple]:
    if s.phase != Phase.LANDING:
        return watch, ()
    if not on_ground(s):
        return replace(watch, touchdown_since_s=None), ()
    since = watch.touchdown_since_s
    if since is None:
        return replace(watch, touchdown_since_s=s.clock_s), ()
    if s.clock_s - since >= flight.touchdown_s:
        return replace(watch, touchdown_since_s=None), (Action(Do.TOUCHDOWN),)
    return watch, ()
