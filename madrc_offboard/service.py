"""``madrc-offboard serve``: the daemon (systemd's ExecStart).

The vehicles of the configuration are flown by one ``Fleet`` in this process, or
sharded over worker processes (``service.workers``: one per core by default, each
with its own ``Fleet``; ``workers.py``). Either way this process alone serves the
control socket (``control_socket``) and talks to systemd: READY=1 once every link
is open, a one-line STATUS= whenever it changes (tick overruns included), WATCHDOG=1
only while every vehicle's — every worker's — ticks go on, and STOPPING=1 on SIGTERM,
after which every airborne vehicle lands (bounded by ``safety.shutdown_s``, past
which its autopilot is told to land it) and the service exits.
"""

from __future__ import annotations

import asyncio
import json
import math
import os
import stat
import time
from pathlib import Path

import structlog

from . import scheduling
from .config import Config
from .control_socket import (
    MAX_REQUEST_BYTES,
    ControlPolicy,
    Peer,
    control_policy,
    peer_of,
    socket_path,
)
from .errors import ConfigError
from .fleet import NOTHING_TO_DO, Fleet, refusal
from .fly import default_log_root
from .notify import Notifier
from .signals import ignore_stop_signals, stop_on_signals
from .workers import Worker, shards, worker_count

log = structlog.get_logger("madrc_offboard")
STATUS_EVERY_S = 0.2  # the STATUS= line is rebuilt at most this often
# what each command's answer lists, merged over the workers
LISTED = {
    "kill": "killed",
    "takeoff": "taking_off",
    "mission_start": "vehicles",
    "mission_stop": "holding",
    "land": "landing",
}
# a local user outside the control group may only read status, and what it may take
# of the daemon is bounded so that it cannot crowd out the operators or the control
# loops: connections (file descriptors, memory), the time one may sit idle or leave an
# answer unread, and the rate of the requests of all of them together (a status walks
# every vehicle, on every worker)
UNPRIVILEGED_CONNECTIONS = 16
UNPRIVILEGED_IDLE_S = 10.0
UNPRIVILEGED_EVERY_S = 0.05


def _loggable(value: object) -> object:
    """A request's field as the log shows it: short and on one line, whatever a client
    (anyone, for a refused command) put there."""
    if value is None or (isinstance(value, str) and len(value) <= 64 and value.isprintable()):
        return value
    return repr(value)[:64]


class Service:
    def __init__(self, config: Config, socket: Path | None = None, level: str = "info") -> None:
        self.config = config
        self.socket = socket or socket_path(config.service.control_socket)
        try:
            self.policy: ControlPolicy = control_policy(config.service.control_group)
        except ValueError as error:
            raise ConfigError(
                "service.control_group", config.service.control_group, str(error)
            ) from None
        self._unprivileged = 0  # connections open from outside the control group
        self._unprivileged_turn = asyncio.Lock()  # their requests, one at a time …
        self._unprivileged_last = -math.inf  # … UNPRIVILEGED_EVERY_S apart
        self.log_root = default_log_root(config, None)
        self.notifier = Notifier()
        self.names = [v.name for v in config.vehicles]
        count = worker_count(config)
        self.fleet: Fleet | None = None
        self.workers: list[Worker] = []
        self.owner: dict[str, Worker] = {}
        if count == 1:
            self.fleet = Fleet(
                list(enumerate(config.vehicles)), config, self.log_root, self._on_tick
            )
        else:
            for index, indices in enumerate(shards(config, count)):
                worker = Worker(index, config, indices, self.log_root, level)
                worker.on_report = self._on_report
                self.workers.append(worker)
                self.owner.update({name: worker for name in worker.names})
        self.started = time.monotonic()
        self.stopping = False
        self._status_built = -1.0

    def _on_tick(self, agent) -> None:
        self.notifier.tick(agent.name, len(self.names))
        self._notify_status()

    def _on_report(self, worker: Worker) -> None:
        ticks = worker.report.get("ticks", 0)
        if ticks != worker.ticks_heard:  # its vehicles tick: it is alive
            worker.ticks_heard = ticks
            self._watchdog_tick(worker)
        self._notify_status()

    def _watchdog_tick(self, worker: Worker) -> None:
        """WATCHDOG=1 while every live worker's vehicles tick: a dead worker (restarting,
        or given up) is said in STATUS=, and must not take the others down with it."""
        for other in self.workers:
            if not other.alive:
                self.notifier.forget(f"worker{other.index}")
        live = sum(w.alive for w in self.workers)
        self.notifier.tick(f"worker{worker.index}", live)

    def _notify_status(self) -> None:
        now = time.monotonic()
        if self.notifier.enabled and now - self._status_built >= STATUS_EVERY_S:
            self._status_built = now
            self.notifier.status(self.status_line())

    def status_line(self) -> str:
        if self.fleet is not None:
            parts = self.fleet.status_parts()
            overruns = self.fleet.budget.overruns
        else:
            by_name = {}
            overruns = 0
            for worker in self.workers:
                if not worker.alive:
                    by_name.update({n: f"{n}: worker {worker.index} down" for n in worker.names})
                    continue
                for part in worker.report.get("status", []):
                    by_name[part.split(":", 1)[0]] = part
                overruns += worker.report.get("ticking", {}).get("overruns", 0)
            parts = [by_name.get(n, f"{n}: starting") for n in self.names]
        line = ("stopping; " if self.stopping else "") + "; ".join(parts)
        return line + (f"; tick overruns: {overruns} s" if overruns else "")

    # --- lifecycle ------------------------------------------------------------------------

    async def run(self) -> int:
        loop = asyncio.get_running_loop()
        stop = asyncio.Event()

        stop_on_signals(loop, stop)
        self.log_root.mkdir(parents=True, exist_ok=True)
        try:
            if self.fleet is not None:
                await self.fleet.start()
            else:
                for worker in self.workers:
                    worker.start()
                await asyncio.gather(*(w.wait_ready() for w in self.workers))
        except BaseException:
            await self._stop_fleets(0.0)
            raise
        server = await self._listen()
        self.notifier.ready(self.status_line())
        log.info(
            "service_ready",
            socket=str(self.socket),
            vehicles=self.names,
            workers=max(1, len(self.workers)),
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
        # anyone who can reach it may connect (its directory decides who can): status
        # for all, commands by the peer's credentials (``control_socket``)
        previous = os.umask(0o111)
        try:
            server = await asyncio.start_unix_server(
                self._client, path=str(self.socket), limit=MAX_REQUEST_BYTES
            )
        finally:
            os.umask(previous)
        os.chmod(self.socket, 0o666)
        return server

    async def _shutdown(self, server: asyncio.AbstractServer) -> None:
        self.stopping = True
        bound = self.config.safety.shutdown_s
        self.notifier.stopping(self.status_line())
        log.info("service_stopping", bound_s=bound)
        await self._stop_fleets(bound)
        server.close()
        try:
            await asyncio.wait_for(server.wait_closed(), 2.0)
        except TimeoutError:
            pass
        try:
            self.socket.unlink()
        except FileNotFoundError:
            pass
        log.info("service_stopped")

    async def _stop_fleets(self, bound_s: float) -> None:
        if self.fleet is not None:
            await self.fleet.land_all(bound_s)
            await self.fleet.stop()
        await asyncio.gather(*(w.shutdown(bound_s) for w in self.workers))

    # --- the control socket ---------------------------------------------------------------

    async def _client(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        try:
            peer = peer_of(writer.get_extra_info("socket"))
        except OSError as error:  # no credentials: nothing is answered
            log.warning("control_peer_unknown", error=str(error))
            writer.close()
            return
        privileged = self.policy.may_command(peer)
        if not privileged:
            if self._unprivileged >= UNPRIVILEGED_CONNECTIONS:
                log.warning("control_connections_refused", uid=peer.uid, pid=peer.pid)
                refused = (
                    f"refused for uid {peer.uid} (pid {peer.pid}): {UNPRIVILEGED_CONNECTIONS} "
                    "connections from outside the control group are open already"
                )
                writer.write((json.dumps({"ok": False, "error": refused}) + "\n").encode())
                writer.close()  # the answer is in the socket's buffer: no wait for it
                return
            self._unprivileged += 1
        try:
            await self._serve_peer(reader, writer, peer, privileged)
        except (ConnectionError, asyncio.IncompleteReadError, TimeoutError):
            pass
        finally:
            if not privileged:
                self._unprivileged -= 1
            writer.close()

    async def _serve_peer(
        self,
        reader: asyncio.StreamReader,
        writer: asyncio.StreamWriter,
        peer: Peer,
        privileged: bool,
    ) -> None:
        bound = None if privileged else UNPRIVILEGED_IDLE_S
        while not reader.at_eof():
            try:  # an outsider's status is one line at once; an idle one is let go
                line = await asyncio.wait_for(reader.readline(), bound)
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
                answer = {"ok": False, "error": "a request is one JSON object"}
            else:
                if privileged:
                    answer = await self._authorised(request, peer)
                else:
                    answer = await self._paced(request, peer)
            await asyncio.wait_for(self._answer(writer, answer), bound)

    async def _paced(self, request: dict, peer: Peer) -> dict:
        """An outsider's request: after every other outsider's, UNPRIVILEGED_EVERY_S
        after the last one."""
        async with self._unprivileged_turn:
            wait_s = self._unprivileged_last + UNPRIVILEGED_EVERY_S - time.monotonic()
            if wait_s > 0:
                await asyncio.sleep(wait_s)
            self._unprivileged_last = time.monotonic()
            return await self._authorised(request, peer)

    async def _authorised(self, request: dict, peer: Peer) -> dict:
        """The request's answer if its peer may ask it, else the refusal naming its uid;
        either way the command is logged with who asked (status, polled, at debug)."""
        command = request.get("command")
        refused = self.policy.refusal(command, peer)
        fields = {
            "command": _loggable(command),
            "vehicle": _loggable(request.get("vehicle")),
            "uid": peer.uid,
            "gid": peer.gid,
            "pid": peer.pid,
            "allowed": refused is None,
        }
        if refused is not None:
            log.warning("control_command", **fields)
            return {"ok": False, "error": refused}
        if command == "status":
            log.debug("control_command", **fields)
        else:
            log.info("control_command", **fields)
        return await self.handle(request)

    async def _answer(self, writer: asyncio.StreamWriter, answer: dict) -> None:
        writer.write((json.dumps(answer) + "\n").encode())
        await writer.drain()

    async def handle(self, request: dict) -> dict:
        command = request.get("command")
        refused = refusal(command, self.stopping)
        if refused is not None:
            return refused
        name = request.get("vehicle")
        if name is not None and name not in self.names:
            return {
                "ok": False,
                "error": f"no vehicle named {name!r} (vehicles: {', '.join(self.names)})",
            }
        if self.fleet is not None:
            answer = await self.fleet.handle(request)
        elif name is not None:
            answer = await self.owner[name].request(request)
        else:
            answer = await self._handle_everywhere(command, request)
        if command == "status" and answer.get("ok"):
            answer = {"ok": True, "service": self._service_status(), **answer}
        return answer

    async def _handle_everywhere(self, command: str, request: dict) -> dict:
        """A request for every vehicle, over the live workers, the answers' vehicle lists
        merged in config order. A take-off or a mission is tried first on each (all or
        none); kill, land and stop go straight to every live worker — a dead one's
        vehicles are its orphans, listed as ``unavailable``."""
        workers = [w for w in self.workers if w.alive]
        down = [n for w in self.workers if not w.alive for n in w.names]
        if not workers:
            return {"ok": False, "error": "no worker is running (restarting)"}
        if command in ("takeoff", "mission_start"):
            tried = await asyncio.gather(
                *(w.request({**request, "dry_run": True}) for w in workers)
            )
            errors = [a["error"] for a in tried if not a.get("ok")]
            if errors:
                return {"ok": False, "error": errors[0]}
            if down:
                return {"ok": False, "error": f"{', '.join(down)}: worker down (restarting)"}
        answers = await asyncio.gather(*(w.request(request) for w in workers))
        if command == "status":
            vehicles = [v for a in answers if a.get("ok") for v in a["vehicles"]]
            order = {n: i for i, n in enumerate(self.names)}
            vehicles.sort(key=lambda v: order.get(v["name"], 0))
            return {"ok": True, "vehicles": vehicles, "unavailable": down}
        failed = [a["error"] for a in answers if not a.get("ok")]
        real = [e for e in failed if e not in NOTHING_TO_DO]  # none in the air there: fine
        if len(failed) == len(answers):
            return {"ok": False, "error": (real or failed)[0]}
        key = LISTED[command]
        merged = {"ok": True, key: [n for a in answers if a.get("ok") for n in a.get(key, [])]}
        if command == "mission_start":
            merged["mission"] = next(a["mission"] for a in answers if a.get("ok"))
        if real:
            merged["errors"] = real
        if down:
            merged["unavailable"] = down
        return merged

    def _service_status(self) -> dict:
        status = {
            "uptime_s": round(time.monotonic() - self.started, 1),
            "socket": str(self.socket),
            "log_dir": str(self.log_root),
            "status": self.status_line(),
            "cpu_latency": scheduling.cpu_latency_status(),
        }
        if self.fleet is not None:
            status["workers"] = [
                {
                    "worker": 0,
                    "pid": os.getpid(),
                    "alive": True,
                    "vehicles": self.names,
                    **self.fleet.ticking(),
                }
            ]
        else:
            status["workers"] = [w.status() for w in self.workers]
        return status


def serve(config: Config, socket: Path | None = None, level: str = "info") -> int:
    # each worker takes its own priority; the wake-up latency is the machine's: held here
    scheduling.take(config.service.realtime_priority, config.service.cpu_latency_us)
    return asyncio.run(Service(config, socket, level).run())
