"""The steps of a flight that talk to the vehicle: streams, checks, readiness, mode,
arming, disarming, the hand-over to the autopilot's landing.

Each is a coroutine over a ``Commander`` (the link's commands), a ``Dialect``
(what this autopilot wants) and the read-only ``Telemetry``. None of them changes
the flight's phase or its reference: the agent does, between them, and says what
happened in its log. They raise ``FlightRefused`` with the reason.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from enum import Enum

from .autopilots import CommandSpec, Dialect
from .commands import Commander, FlightRefused
from .mavlink import FORCE_DISARM_MAGIC, mavlink
from .telemetry import Telemetry

ARM = CommandSpec("ARM", mavlink.MAV_CMD_COMPONENT_ARM_DISARM, (1, 0))
DISARM = CommandSpec("DISARM", mavlink.MAV_CMD_COMPONENT_ARM_DISARM, (0, 0))
FORCED_DISARM = CommandSpec("KILL", mavlink.MAV_CMD_COMPONENT_ARM_DISARM, (0, FORCE_DISARM_MAGIC))
HOVER_THRUST_RANGE = (0.05, 0.95)  # an autopilot's hover thrust outside this is not believed
DISARM_RETRY_S = 1.0  # control time between disarms the autopilot refused


def set_interval(message_id: int, hz: float) -> CommandSpec:
    return CommandSpec(
        "SET_MESSAGE_INTERVAL", mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, (message_id, 1e6 / hz)
    )


async def request_streams(
    commander: Commander, dialect: Dialect, stream_hz: float
) -> dict[int, str]:
    """Ask for each of the dialect's streams (MAV_CMD_SET_MESSAGE_INTERVAL is per link:
    ArduPilot sends nothing but HEARTBEAT on a link that has not asked). Returns the
    refusals by message id: some autopilots stream regardless, so they do not stop us."""
    refused = {}
    for message_id, hz in dialect.streams:
        try:
            await commander.command(set_interval(message_id, hz or stream_hz))
        except FlightRefused as error:
            refused[message_id] = str(error)
    return refused


async def check_parameters(commander: Commander, dialect: Dialect) -> None:
    for name, check in dialect.required_params:
        why = check(await commander.read_param(name))
        if why is not None:
            raise FlightRefused(f"{commander.name}: {why}")


async def hover_thrust(commander: Commander, dialect: Dialect) -> float | None:
    """The hover thrust (MAVLink thrust) the autopilot knows for its vehicle (PX4
    MPC_THR_HOVER, ArduPilot MOT_THST_HOVER), or None: unknown, or not believable."""
    try:
        value = await commander.read_param(dialect.hover_thrust_param)
    except FlightRefused:
        return None
    low, high = HOVER_THRUST_RANGE
    return value if math.isfinite(value) and low <= value <= high else None


async def until_ready(
    commander: Commander, dialect: Dialect, telemetry: Telemetry, timeout_s: float
) -> None:
    """Return once the autopilot says it could arm (estimator healthy, pre-arm checks);
    FlightRefused with its last reason after ``timeout_s``."""
    if dialect.not_ready(telemetry) is None:
        return
    try:
        await commander.until(lambda: dialect.not_ready(telemetry) is None, timeout_s, "")
    except FlightRefused:
        raise FlightRefused(
            f"{commander.name}: not ready to arm after {timeout_s:g} s: "
            f"{dialect.not_ready(telemetry)}"
        ) from None


async def enter_our_mode(commander: Commander, dialect: Dialect, telemetry: Telemetry) -> int:
    """Put it in the mode we fly in; returns that custom_mode, as its HEARTBEAT shows it."""
    await commander.command(
        dialect.enter_our_mode, lambda: dialect.in_our_mode(telemetry.custom_mode)
    )
    return telemetry.custom_mode


async def arm(commander: Commander, telemetry: Telemetry) -> None:
    await commander.command(ARM, lambda: telemetry.armed)


async def hand_over(commander: Commander, dialect: Dialect, telemetry: Telemetry) -> None:
    """The autopilot's own landing, resent like any command until the heartbeat shows
    it out of our mode (or disarmed)."""
    await commander.command(
        dialect.land, lambda: not telemetry.armed or not dialect.in_our_mode(telemetry.custom_mode)
    )


async def force_disarm(commander: Commander, telemetry: Telemetry) -> None:
    await commander.command(FORCED_DISARM, lambda: not telemetry.armed)


class Disarm(Enum):
    DISARMED = "disarmed"
    REFUSED = "refused"  # for the whole patience: the autopilot's landing must finish it
    NOT_DETECTED = "not detected"  # its land detector never said ON_GROUND: not asked


async def disarm_on_ground(
    commander: Commander,
    telemetry: Telemetry,
    clock_s: Callable[[], float],
    land_detect_s: float,
    patience_s: float,
    log,
) -> tuple[Disarm, list[str]]:
    """On the ground at idle thrust: disarm, once the autopilot's own land detector
    agrees — a disarm before it does is refused ("Disarming denied: not landed").

    An autopilot that reports its landed state (EXTENDED_SYS_STATE) is given
    ``land_detect_s`` of control time (``clock_s``) to say ON_GROUND; one that disarms
    itself (PX4's COM_DISARM_LAND) has landed the same; one that does not say it in
    time is not asked (NOT_DETECTED: a DISARM would only be refused — PX4 SITL with a
    wandering height estimate refused seven). Then DISARM, again each second while
    refused (each refusal logged on ``log``), until ``patience_s`` after the start.
    Returns the outcome and the refusals, in order. The caller cancels it when
    something else ends the touchdown (a kill, a lost link)."""

    def landed() -> bool:
        return not telemetry.armed or telemetry.landed_state == mavlink.MAV_LANDED_STATE_ON_GROUND

    async def for_control_time(seconds: float, stop=lambda: False) -> None:
        end = clock_s() + seconds
        await commander.until(
            lambda: clock_s() >= end or stop(), 10.0 * seconds + 30.0, "the control loop stalled"
        )

    give_up_s = clock_s() + patience_s
    if telemetry.landed_state_heard and telemetry.armed:
        await for_control_time(min(land_detect_s, patience_s), landed)
        if not landed():
            return Disarm.NOT_DETECTED, []
    refusals: list[str] = []
    while telemetry.armed:
        try:
            # a refusal is ours to pace (each second, control time), not the link's
            await commander.command(DISARM, lambda: not telemetry.armed, retry_rejected=False)
        except FlightRefused as error:
            refusals.append(str(error))
            log.warning("disarm_refused", error=str(error))
            if not telemetry.armed:
                break
            if clock_s() >= give_up_s:
                return Disarm.REFUSED, refusals
            await for_control_time(DISARM_RETRY_S)
    return Disarm.DISARMED, refusals
