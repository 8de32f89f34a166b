"""The vehicles sharded over worker processes (``service.workers``, issue 9).

One daemon, one control socket, one systemd unit: the daemon's own process keeps
the socket and sd_notify; each worker process flies its share of the vehicles
(``Fleet``: their links, their ticker, one core step per batch) on its own core.
Vehicle k of ``config.vehicles`` goes to worker k mod W.

Between them, a ``multiprocessing`` pipe carries pickled tuples:
- daemon → worker: ``("request", id, request)``, ``("shutdown", bound_s)``;
- worker → daemon: ``("ready", report)``, ``("answer", id, answer)``,
  ``("report", report)`` every REPORT_EVERY_S (status line, tick figures: the
  watchdog hears a worker only while its vehicles tick), ``("stopped", report)``.

A worker that dies (a crash, the OOM killer, SIGKILL) is said, its requests in
flight are answered with the reason, and it is started again after RESTART_AFTER_S
— unless it died RESTARTS_PER_MINUTE times in the last minute. The new worker
finds its vehicles as a restarted daemon does: one still armed in our mode is an
orphan (``safety.orphan``: its autopilot lands it), not ours to fly. The other
workers' vehicles fly on: nothing of theirs passes through the dead one.
A worker whose daemon is gone (its pipe closed) lands its vehicles and exits.
"""

from __future__ import annotations

import asyncio
import multiprocessing
import os
import signal
import time
from pathlib import Path

import structlog

from . import scheduling
from .config import Config
from .errors import ConfigError

log = structlog.get_logger("madrc_offboard")

REPORT_EVERY_S = 0.25
RESTART_AFTER_S = 0.5
RESTARTS_PER_MINUTE = 5
REQUEST_TIMEOUT_S = 10.0
START_TIMEOUT_S = 60.0  # a worker that is not ready by then (its imports, its links) failed


def worker_count(config: Config) -> int:
    """``service.workers``, or one per core the daemon may run on; never more than there
    are vehicles."""
    wanted = config.service.workers or len(os.sched_getaffinity(0))
    return max(1, min(wanted, len(config.vehicles)))


def shards(config: Config, workers: int) -> list[list[int]]:
    """The indices of config.vehicles each worker flies: k → worker k mod ``workers``."""
    return [list(range(w, len(config.vehicles), workers)) for w in range(workers)]


# --- the worker process ------------------------------------------------------------------


def worker_main(
    index: int, config: Config, vehicle_indices: list[int], log_root: Path, level: str, pipe
) -> None:
    """The worker process's entry (spawned): fly these vehicles until told to stop."""
    from . import logs

    logs.configure(level)
    structlog.contextvars.bind_contextvars(worker=index)
    scheduling.take(config.service.realtime_priority)  # not inherited: SCHED_RESET_ON_FORK
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # a terminal's ^C is the daemon's to handle
    asyncio.run(_worker(index, config, vehicle_indices, log_root, pipe))


async def _worker(index: int, config: Config, vehicle_indices: list[int], log_root, pipe) -> None:
    from .fleet import Fleet

    loop = asyncio.get_running_loop()
    fleet = Fleet(
        [(i, config.vehicles[i]) for i in vehicle_indices],
        config,
        log_root,
        workers=worker_count(config),
    )
    stop = asyncio.Event()
    bound = {"s": config.safety.shutdown_s}
    tasks: set[asyncio.Task] = set()

    def send(message) -> None:
        try:
            pipe.send(message)
        except (OSError, ValueError):  # the daemon is gone
            stop.set()

    def report() -> dict:
        return {
            "pid": os.getpid(),
            "status": fleet.status_parts(),
            "ticking": fleet.ticking(),
            "ticks": fleet.ticker.stats.ticks,
        }

    async def answer(request_id: int, request: dict) -> None:
        try:
            result = await fleet.handle(request)
        except Exception as error:  # answered, never left hanging
            result = {"ok": False, "error": f"worker {index}: {error!r}"}
        send(("answer", request_id, result))

    def readable() -> None:
        try:
            while pipe.poll():
                message = pipe.recv()
                if message[0] == "request":
                    task = loop.create_task(answer(message[1], message[2]))
                    tasks.add(task)
                    task.add_done_callback(tasks.discard)
                elif message[0] == "shutdown":
                    bound["s"] = message[1]
                    stop.set()
        except (EOFError, OSError):  # the daemon died: land and go
            log.error("worker_orphaned", reason="the daemon's pipe closed")
            loop.remove_reader(pipe.fileno())
            stop.set()

    loop.add_signal_handler(signal.SIGTERM, stop.set)
    try:
        await fleet.start()
    except ConfigError as error:  # a connection string that cannot be opened: said as such
        send(("failed", (error.path, str(error.value), error.reason)))
        await fleet.stop()
        return
    except Exception as error:
        send(("failed", repr(error)))
        await fleet.stop()
        return
    loop.add_reader(pipe.fileno(), readable)
    send(("ready", report()))
    while not stop.is_set():
        try:
            await asyncio.wait_for(stop.wait(), REPORT_EVERY_S)
        except TimeoutError:
            pass
        send(("report", report()))
    await fleet.land_all(bound["s"])
    await fleet.stop()
    send(("stopped", report()))


# --- the daemon's side -----------------------------------------------------------------


class WorkerGone(RuntimeError):
    pass


class Worker:
    """The daemon's handle on one worker process."""

    def __init__(self, index: int, config: Config, vehicle_indices: list[int], log_root, level):
        self.index = index
        self.config = config
        self.vehicle_indices = vehicle_indices
        self.names = [config.vehicles[i].name for i in vehicle_indices]
        self.log_root = log_root
        self.level = level
        self.process = None
        self.pipe = None
        self.report: dict = {}
        self.ready: asyncio.Future | None = None
        self.stopped: asyncio.Future | None = None
        self.pending: dict[int, asyncio.Future] = {}
        self.next_id = 0
        self.restarts: list[float] = []  # when it died, the last minute's
        self.deaths = 0
        self.given_up = False
        self.reported_at = 0.0
        self.on_report = None  # the daemon's hook, each report
        self.stopping = False  # the daemon is stopping: an exit is expected, not restarted
        self.ticks_heard = None  # its vehicles' tick count in the last report

    @property
    def alive(self) -> bool:
        return self.process is not None and self.process.is_alive()

    def start(self) -> None:
        loop = asyncio.get_running_loop()
        context = multiprocessing.get_context("spawn")  # no fork of a running event loop
        ours, theirs = context.Pipe()
        self.process = context.Process(
            target=worker_main,
            args=(self.index, self.config, self.vehicle_indices, self.log_root, self.level, theirs),
            name=f"madrc-offboard-worker-{self.index}",
            daemon=True,
        )
        self.process.start()
        theirs.close()
        self.pipe = ours
        self.ready = loop.create_future()
        self.stopped = loop.create_future()
        loop.add_reader(ours.fileno(), self._readable)
        log.info("worker_started", worker=self.index, pid=self.process.pid, vehicles=self.names)

    async def wait_ready(self) -> None:
        await asyncio.wait_for(self.ready, START_TIMEOUT_S)

    def _readable(self) -> None:
        try:
            while self.pipe is not None and self.pipe.poll():
                self._received(self.pipe.recv())
        except (EOFError, OSError):
            self._died()

    def _received(self, message) -> None:
        kind = message[0]
        if kind == "answer":
            future = self.pending.pop(message[1], None)
            if future is not None and not future.done():
                future.set_result(message[2])
            return
        if kind == "failed":
            why = message[1]
            error = (
                ConfigError(*why)
                if isinstance(why, tuple)
                else WorkerGone(f"worker {self.index}: {why}")
            )
            if not self.ready.done():
                self.ready.set_exception(error)
            return
        self.report = message[1]
        self.reported_at = time.monotonic()
        if kind == "ready" and not self.ready.done():
            self.ready.set_result(None)
        if kind == "stopped" and not self.stopped.done():
            self.stopped.set_result(None)
        if self.on_report is not None:
            self.on_report(self)

    def _died(self) -> None:
        loop = asyncio.get_running_loop()
        loop.remove_reader(self.pipe.fileno())
        self.pipe.close()
        self.pipe = None
        self.process.join(5.0)
        code = self.process.exitcode
        why = f"killed by signal {-code}" if code is not None and code < 0 else f"exit {code}"
        for future in self.pending.values():
            if not future.done():
                future.set_result({"ok": False, "error": f"worker {self.index} died ({why})"})
        self.pending.clear()
        for future in (self.ready, self.stopped):
            if not future.done():
                future.set_exception(WorkerGone(f"worker {self.index} died ({why})"))
                future.exception()  # retrieved: a death while nobody waits is said below
        if self.stopping:
            return
        self.deaths += 1
        now = time.monotonic()
        self.restarts = [t for t in self.restarts if now - t < 60.0] + [now]
        if len(self.restarts) > RESTARTS_PER_MINUTE:
            self.given_up = True
            log.critical(
                "worker_given_up",
                worker=self.index,
                died=why,
                vehicles=self.names,
                restarts_last_minute=len(self.restarts) - 1,
            )
            return
        log.error("worker_died", worker=self.index, died=why, vehicles=self.names)
        loop.call_later(RESTART_AFTER_S, self._restart)

    def _restart(self) -> None:
        if self.stopping:
            return
        self.start()
        log.warning("worker_restarted", worker=self.index, restarts=self.deaths)

    async def request(self, request: dict) -> dict:
        if self.pipe is None or not self.alive:
            state = "given up" if self.given_up else "restarting"
            return {"ok": False, "error": f"worker {self.index} is down ({state})"}
        self.next_id += 1
        future = asyncio.get_running_loop().create_future()
        self.pending[self.next_id] = future
        request_id = self.next_id
        try:
            self.pipe.send(("request", request_id, request))
        except OSError as error:
            self.pending.pop(request_id, None)
            return {"ok": False, "error": f"worker {self.index}: {error}"}
        try:  # a live worker that does not answer (its loop stuck) must not hang the socket
            return await asyncio.wait_for(future, REQUEST_TIMEOUT_S)
        except TimeoutError:
            self.pending.pop(request_id, None)
            return {
                "ok": False,
                "error": f"worker {self.index}: no answer in {REQUEST_TIMEOUT_S} s",
            }

    async def shutdown(self, bound_s: float) -> None:
        """Land its vehicles within ``bound_s`` and exit; killed if it has not by then."""
        self.stopping = True
        if self.pipe is not None and self.alive:
            try:
                self.pipe.send(("shutdown", bound_s))
                await asyncio.wait_for(asyncio.shield(self.stopped), bound_s + 15.0)
            except (OSError, TimeoutError, WorkerGone):
                pass
        if self.process is not None:
            await asyncio.get_running_loop().run_in_executor(None, self.process.join, 10.0)
            if self.process.is_alive():
                self.process.kill()
        if self.pipe is not None:
            asyncio.get_running_loop().remove_reader(self.pipe.fileno())
            self.pipe.close()
            self.pipe = None

    def status(self) -> dict:
        return {
            "worker": self.index,
            "pid": None if self.process is None else self.process.pid,
            "alive": self.alive,
            "vehicles": self.names,
            "restarts": self.deaths,
            "given_up": self.given_up,
            **self.report.get("ticking", {}),
        }
