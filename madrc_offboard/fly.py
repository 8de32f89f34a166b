"""``madrc-offboard fly``: one process, no daemon — connect, take off, fly the mission,
land, disarm, exit 0; any failure exits non-zero with one line saying why.

SIGTERM or SIGINT while airborne lands the vehicle (bounded by
``safety.shutdown_s``) before exiting.
"""

from __future__ import annotations

import asyncio
import contextlib
import time
from collections.abc import Awaitable, Callable
from dataclasses import dataclass
from pathlib import Path

from .config import Config
from .errors import ConfigError
from .mission import Mission
from .signals import stop_on_signals
from .vehicle import Ending, FlightRefused, VehicleAgent, replace_connect

EXIT_CODES = {
    Ending.LANDED: 0,
    Ending.REFUSED: 3,
    Ending.LINK_LOST: 4,
    Ending.GEOFENCE: 5,
    Ending.POSITION_LOST: 6,
    Ending.PILOT_TOOK_OVER: 7,
    Ending.DISARMED: 8,
    Ending.KILLED: 9,
    Ending.SIGTERM: 10,
    Ending.NOT_DISARMED: 11,
    Ending.FAILED: 12,
    Ending.OSCILLATION: 13,
    Ending.SPOOFED: 15,  # 14 is identify's: its flight incomplete
}
DISCOVERY_S = 30.0


@dataclass(frozen=True)
class FlightResult:
    ending: Ending
    reason: str
    duration_s: float
    log_directory: Path | None
    status: dict

    @property
    def exit_code(self) -> int:
        return EXIT_CODES[self.ending]


def default_log_root(config: Config, override: str | Path | None) -> Path:
    import os

    if override:
        return Path(override)
    if config.service.log_dir:
        return Path(config.service.log_dir)
    state = os.environ.get("STATE_DIRECTORY")
    return Path(state.split(":")[0]) / "flights" if state else Path("flights")


async def fly(
    config: Config, mission: Mission, connect: str | None = None, log_dir: str | Path | None = None
) -> FlightResult:
    async def procedure(agent: VehicleAgent) -> None:
        await _flight(agent, mission)

    return await run_flight(config, procedure, connect, log_dir)


async def run_flight(
    config: Config,
    procedure: Callable[[VehicleAgent], Awaitable[None]],
    connect: str | None = None,
    log_dir: str | Path | None = None,
) -> FlightResult:
    """Connect, run ``procedure(agent)`` — the flight: take-off to landing — and stop;
    SIGTERM or SIGINT lands the vehicle. ``fly``'s mission and the identification
    flight (``identify.flight``) are two such procedures."""
    link_config = replace_connect(config.vehicles[0], connect)
    agent = VehicleAgent(link_config, config, default_log_root(config, log_dir))
    started = time.monotonic()
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    restore_signals = stop_on_signals(loop, stop)
    try:
        await agent.start("--connect" if connect else "vehicles[0].connect")
    except ConfigError:
        restore_signals()
        raise
    log_directory = None
    try:
        flight = asyncio.create_task(procedure(agent))
        stopper = asyncio.create_task(stop.wait())
        done, _ = await asyncio.wait({flight, stopper}, return_when=asyncio.FIRST_COMPLETED)
        log_directory = agent.flight_directory
        if stopper in done:
            flight.cancel()
            await asyncio.gather(flight, return_exceptions=True)
            await _land_on_signal(agent, config.safety.shutdown_s)
        else:
            stopper.cancel()
            try:
                flight.result()
            except FlightRefused as error:
                if agent.airborne:  # refused in the air (a mission past the fence): land it
                    with contextlib.suppress(TimeoutError, FlightRefused):
                        await agent.land_within(config.safety.shutdown_s)
                if agent.ending is None:
                    agent.ending, agent.ending_reason = Ending.REFUSED, str(error)
                elif not agent.ending_reason:
                    agent.ending_reason = str(error)
            except Exception as error:  # a bug of ours: the vehicle goes to its autopilot
                agent.fail(f"the flight failed: {error!r}")
        log_directory = log_directory or agent.flight_directory
    finally:
        restore_signals()
        status = agent.status()
        await agent.stop()
    ending = agent.ending or Ending.REFUSED
    return FlightResult(
        ending, agent.ending_reason, time.monotonic() - started, log_directory, status
    )


async def _flight(agent: VehicleAgent, mission: Mission) -> None:
    await wait_for_vehicle(agent)
    # the take-off waits for the rest: streams, position, a healthy estimator
    await agent.takeoff(mission.takeoff_altitude_m)
    await agent.fly_mission(mission)
    if mission.land:
        await agent.land()


async def wait_for_vehicle(agent: VehicleAgent) -> None:
    """Until the vehicle's first HEARTBEAT; FlightRefused after DISCOVERY_S."""
    deadline = time.monotonic() + DISCOVERY_S
    while agent.heartbeat is None:
        if time.monotonic() > deadline:
            raise FlightRefused(
                f"{agent.name}: no vehicle (HEARTBEAT) on {agent.link.url} within {DISCOVERY_S:g} s"
            )
        await asyncio.sleep(0.05)


async def _land_on_signal(agent: VehicleAgent, bound_s: float) -> None:
    """SIGTERM: land if airborne, within ``bound_s``; past it, the autopilot lands it."""
    if agent.airborne:
        try:
            await agent.land_within(bound_s)
        except (TimeoutError, FlightRefused):
            pass  # the autopilot lands it
    agent.ending = Ending.SIGTERM
    agent.ending_reason = agent.ending_reason or "stopped by a signal"
