"""``madrc-offboard serve``: the daemon (systemd's ExecStart).

Every vehicle of the configuration gets its own link, controller, flights and
logs (``VehicleAgent``); the control socket takes commands for them
(``control_socket``); systemd hears READY=1 once the links are open, a one-line
STATUS= whenever it changes, WATCHDOG=1 from the control loops' own ticks, and
STOPPING=1 on SIGTERM — after which every airborne vehicle lands (bounded by
``safety.shutdown_s``, past which its autopilot is told to land it) and the
service exits.
"""

from __future__ import annotations

import asyncio
import json
import os
import stat
import time
from pathlib import Path

import structlog

from .config import Config
from .control_socket import MAX_REQUEST_BYTES, socket_path
from .errors import ConfigError
from .fly import default_log_root
from .mission import mission_from_json
from .notify import Notifier
from .signals import ignore_stop_signals, stop_on_signals
from .vehicle import FlightRefused, VehicleAgent

log = structlog.get_logger("madrc_offboard")
COMMANDS = ("status", "takeoff", "mission_start", "mission_stop", "land", "kill")


class Service:
    def __init__(self, config: Config, socket: Path | None = None) -> None:
        self.config = config
        self.socket = socket or socket_path(config.service.control_socket)
        self.log_root = default_log_root(config, None)
        self.notifier = Notifier()
        self.agents = {v.name: VehicleAgent(v, config, self.log_root) for v in config.vehicles}
        for agent in self.agents.values():
            agent.on_tick = self._on_tick
        self.started = time.monotonic()
        self.stopping = False
        self._flights: set[asyncio.Task] = set()

    def _on_tick(self, agent: VehicleAgent) -> None:
        self.notifier.tick(agent.name, len(self.agents))
        if self.notifier.enabled:  # outside systemd, no line to build each tick
            self.notifier.status(self.status_line())

    def status_line(self) -> str:
        parts = []
        for agent in self.agents.values():
            part = f"{agent.name}: {agent.phase}"
            if agent.heartbeat is None:
                part += " (no vehicle)"
            elif agent.armed:
                part += " (armed)"
            parts.append(part)
        return ("stopping; " if self.stopping else "") + "; ".join(parts)

    # --- lifecycle ------------------------------------------------------------------------

    async def run(self) -> int:
        loop = asyncio.get_running_loop()
        stop = asyncio.Event()

        stop_on_signals(loop, stop)
        self.log_root.mkdir(parents=True, exist_ok=True)
        for index, agent in enumerate(self.agents.values()):  # in config.vehicles' order
            await agent.start(f"vehicles[{index}].connect")
        server = await self._listen()
        self.notifier.ready(self.status_line())
        log.info(
            "service_ready",
            socket=str(self.socket),
            vehicles=list(self.agents),
            log_dir=str(self.log_root),
        )
        try:
            await stop.wait()
        finally:
            await self._shutdown(server)
            ignore_stop_signals()
        return 0

    async def _listen(self) -> asyncio.AbstractServer:
        self.socket.parent.mkdir(parents=True, exist_ok=True)
        if self.socket.exists() or self.socket.is_symlink():
            if not stat.S_ISSOCK(self.socket.lstat().st_mode):
                raise ConfigError(
                    "service.control_socket", str(self.socket), "exists and is not a socket"
                )
            self.socket.unlink()  # a stale socket from a killed run
        previous = os.umask(0o117)
        try:
            server = await asyncio.start_unix_server(
                self._client, path=str(self.socket), limit=MAX_REQUEST_BYTES
            )
        finally:
            os.umask(previous)
        os.chmod(self.socket, 0o660)
        return server

    async def _shutdown(self, server: asyncio.AbstractServer) -> None:
        self.stopping = True
        bound = self.config.safety.shutdown_s
        self.notifier.stopping(self.status_line())
        log.info("service_stopping", bound_s=bound)
        airborne = [a for a in self.agents.values() if a.airborne]
        for task in list(self._flights):
            task.cancel()
        results = await asyncio.gather(
            *(self._land_within(a, bound) for a in airborne), return_exceptions=True
        )
        for agent, result in zip(airborne, results, strict=True):
            if isinstance(result, BaseException):
                log.warning("shutdown_landing_failed", vehicle=agent.name, error=repr(result))
        server.close()
        try:
            await asyncio.wait_for(server.wait_closed(), 2.0)
        except TimeoutError:
            pass
        for agent in self.agents.values():
            await agent.stop()
        try:
            self.socket.unlink()
        except FileNotFoundError:
            pass
        log.info("service_stopped")

    async def _land_within(self, agent: VehicleAgent, bound_s: float) -> None:
        try:
            await agent.land_within(bound_s)
        finally:
            if agent.ending is None or str(agent.ending) == "LANDED":
                agent.ending_reason = "SIGTERM: landed before stopping"

    # --- the control socket ---------------------------------------------------------------

    async def _client(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        try:
            while not reader.at_eof():
                try:
                    line = await reader.readline()
                except (asyncio.LimitOverrunError, ValueError):
                    await self._answer(writer, {"ok": False, "error": "request too long"})
                    break
                if not line:
                    break
                try:
                    request = json.loads(line)
                    if not isinstance(request, dict):
                        raise ValueError
                except ValueError:
                    await self._answer(
                        writer, {"ok": False, "error": "a request is one JSON object"}
                    )
                    continue
                await self._answer(writer, await self.handle(request))
        except (ConnectionError, asyncio.IncompleteReadError):
            pass
        finally:
            writer.close()

    async def _answer(self, writer: asyncio.StreamWriter, answer: dict) -> None:
        writer.write((json.dumps(answer) + "\n").encode())
        await writer.drain()

    def _targets(self, request: dict) -> list[VehicleAgent]:
        name = request.get("vehicle")
        if name is None:
            return list(self.agents.values())
        if name not in self.agents:
            raise FlightRefused(f"no vehicle named {name!r} (vehicles: {', '.join(self.agents)})")
        return [self.agents[name]]

    async def handle(self, request: dict) -> dict:
        command = request.get("command")
        if command not in COMMANDS:
            return {
                "ok": False,
                "error": f"unknown command {command!r} (one of {', '.join(COMMANDS)})",
            }
        if self.stopping and command not in ("status", "kill"):  # kill: the emergency, always
            return {"ok": False, "error": "the service is stopping (landing first)"}
        try:
            targets = self._targets(request)
            if command == "status":
                return {
                    "ok": True,
                    "service": {
                        "uptime_s": round(time.monotonic() - self.started, 1),
                        "socket": str(self.socket),
                        "log_dir": str(self.log_root),
                        "status": self.status_line(),
                    },
                    "vehicles": [a.status() for a in targets],
                }
            if command == "kill":
                for agent in targets:
                    self._spawn(agent, agent.kill())
                return {"ok": True, "killed": [a.name for a in targets]}
            if command == "takeoff":
                altitude = request.get("altitude_m")
                if not isinstance(altitude, int | float) or isinstance(altitude, bool):
                    return {"ok": False, "error": "takeoff needs altitude_m, a number"}
                for agent in targets:  # all or none
                    agent.check_takeoff(float(altitude))
                for agent in targets:
                    self._spawn(agent, agent.takeoff(float(altitude)))
                return {"ok": True, "taking_off": [a.name for a in targets]}
            if command == "mission_start":
                mission = mission_from_json(request.get("mission") or {})
                for agent in targets:  # all or none
                    agent.check_mission_start(mission)
                for agent in targets:
                    agent.start_mission(mission)
                    self._spawn(agent, self._mission_then_land(agent, mission))
                return {
                    "ok": True,
                    "mission": mission.source,
                    "vehicles": [a.name for a in targets],
                }
            if command == "mission_stop":
                running = [a for a in targets if a.mission_active]
                if not running:
                    raise FlightRefused("no mission is running")
                for agent in running:
                    agent.stop_mission()
                return {"ok": True, "holding": [a.name for a in running]}
            if command == "land":
                if request.get("vehicle") is None:  # all of them: those in the air
                    targets = [a for a in targets if a.airborne]
                    if not targets:
                        raise FlightRefused("no vehicle is in the air")
                for agent in targets:
                    if not agent.airborne:
                        raise FlightRefused(f"{agent.name}: not in the air ({agent.phase})")
                for agent in targets:
                    self._spawn(agent, agent.land())
                return {"ok": True, "landing": [a.name for a in targets]}
        except (FlightRefused, ConfigError) as error:
            return {"ok": False, "error": str(error)}
        return {"ok": False, "error": "unreachable"}

    async def _mission_then_land(self, agent: VehicleAgent, mission) -> None:
        await agent._until(
            lambda: agent.shaper.idle or not agent.mission_active, 86_400.0, "mission did not end"
        )
        if agent.mission_active:
            agent.mission_active = False
            agent._event("mission_done")
            if mission.land:
                await agent.land()

    def _spawn(self, agent: VehicleAgent, coroutine) -> None:
        task = asyncio.create_task(self._guarded(agent, coroutine))
        self._flights.add(task)
        task.add_done_callback(self._flights.discard)

    async def _guarded(self, agent: VehicleAgent, coroutine) -> None:
        try:
            await coroutine
        except FlightRefused as error:
            log.warning("request_failed", vehicle=agent.name, error=str(error))
        except asyncio.CancelledError:
            raise
        except Exception as error:  # a failed flight must not take the service down …
            log.error("request_crashed", vehicle=agent.name, error=repr(error))
            agent.fail(f"a request crashed: {error!r}")  # … nor leave the vehicle undefined


def serve(config: Config, socket: Path | None = None) -> int:
    return asyncio.run(Service(config, socket).run())
