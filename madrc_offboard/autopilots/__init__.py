"""Each autopilot's dialect in one place: its modes, parameters, stream requests,
readiness, land detection and quirks.

A ``Dialect`` is data and small pure functions — nothing here sends, waits or
keeps state — used by the flight procedures (``madrc_offboard.procedures``) and
the agent. A third autopilot is one new module here defining ``DIALECT``, and
its name in ``DIALECTS``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

from ..mavlink import mavlink
from ..telemetry import Telemetry


@dataclass(frozen=True)
class CommandSpec:
    """A COMMAND_LONG to send: its name in logs, its MAV_CMD and its params."""

    name: str
    command: int
    params: tuple[float, ...]


@dataclass(frozen=True)
class Dialect:
    name: str  # as the configuration's vehicles[i].autopilot names it
    autopilot: int  # HEARTBEAT.autopilot (MAV_AUTOPILOT_*)
    enter_our_mode: CommandSpec  # the mode our SET_ATTITUDE_TARGET flies in
    in_our_mode: Callable[[int | None], bool]  # custom_mode → is it that mode
    land: CommandSpec  # the autopilot's own landing: the hand-over
    mode_name: Callable[[int | None], str | None]
    # (message id, Hz); None: the service's stream_hz
    streams: tuple[tuple[int, float | None], ...]
    # the hover thrust (MAVLink thrust, 0..1) the autopilot has learned or been told
    hover_thrust_param: str
    # parameters that must hold for us to fly: (name, check(value) → reason or None)
    required_params: tuple[tuple[str, Callable[[float], str | None]], ...]
    # why it cannot arm yet (estimator, pre-arm checks), or None: ready
    not_ready: Callable[[Telemetry], str | None]
    # thrust held after touchdown so that its land detector fires (and accepts a disarm)
    idle_thrust: float
    # after arming, how long its motors ignore the thrust we send (s): the climb waits
    motor_start_s: float = 0.0
    # after the idle ramp, the longest its land detector takes to say ON_GROUND when it
    # will say it in our mode (s); past it, its landing mode has the vehicle. None: as
    # long as flight.land_detect_s
    land_detect_s: float | None = None


# What both autopilots are asked for (DESIGN.md: MAVLink behaviour)
COMMON_STREAMS: tuple[tuple[int, float | None], ...] = (
    (mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, None),
    (mavlink.MAVLINK_MSG_ID_ATTITUDE, None),
    (mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE, 10.0),  # its land detector's word, soon
    (mavlink.MAVLINK_MSG_ID_SYS_STATUS, 2.0),
)


def prearm_reason(telemetry: Telemetry) -> str | None:
    """SYS_STATUS's PREARM_CHECK health bit, where the autopilot reports it."""
    if telemetry.prearm_healthy() is False:
        return "its pre-arm checks do not pass yet (SYS_STATUS PREARM_CHECK)"
    return None


def _dialects() -> dict[str, Dialect]:
    from . import ardupilot, px4

    return {d.name: d for d in (px4.DIALECT, ardupilot.DIALECT)}


DIALECTS = _dialects()


def dialect_for(name: str) -> Dialect:
    return DIALECTS[name]


def detect(heartbeat) -> Dialect:
    """The dialect of the autopilot that sent ``heartbeat``: PX4's autopilot id, else
    ArduPilot (MAV_AUTOPILOT_ARDUPILOTMEGA, and what speaks like it)."""
    for dialect in DIALECTS.values():
        if heartbeat.autopilot == dialect.autopilot:
            return dialect
    return DIALECTS["ardupilot"]
