"""The vehicles one process flies: their agents, their shared ``Ticker``, the tick
budget, and the control requests for them.

The daemon's one worker when it runs in one process; each worker process's own when
the vehicles are sharded (``service.workers``, ``workers.py``). A request is the
control socket's JSON object; the answer is the one the socket sends back.
``dry_run``: every check of the request, nothing done — a request for the vehicles
of several workers is first tried on all of them, so that it is all or none.
"""

from __future__ import annotations

import asyncio
import gc
import math
import time
from pathlib import Path

import numpy as np
import structlog

from . import scheduling
from .budget import SETTLE_S, TickBudget
from .config import Config, VehicleLinkConfig
from .control import core, one
from .errors import ConfigError
from .flight_report import percentiles
from .mission import mission_from_json
from .supervisor import NOT_OURS, Phase
from .ticker import Ticker
from .vehicle import FlightRefused, SharedParams, VehicleAgent, daemon_params

log = structlog.get_logger("madrc_offboard")
COMMANDS = ("status", "takeoff", "mission_start", "mission_stop", "land", "kill")
NOTHING_TO_DO = ("no mission is running", "no vehicle is in the air")  # for all: not an error
BUDGET_EVERY_S = 1.0
FIRST_MEASUREMENT_S = 0.25


def cpu_jiffies() -> tuple[list[int], int] | None:
    """/proc/stat's first line, all CPUs: user, nice, system, idle, iowait, irq,
    softirq, steal (jiffies; guest is in user), and how many CPUs; None where there is
    no /proc."""
    try:
        with open("/proc/stat") as stat:
            lines = stat.read().splitlines()
    except OSError:
        return None
    fields = [int(v) for v in lines[0].split()[1:9]]
    cpus = sum(1 for line in lines if line.startswith("cpu") and line[3:4].isdigit())
    return fields, cpus


def machine_cpu() -> tuple[int, int, int] | None:
    """/proc/stat's idle and total jiffies over all CPUs, and how many CPUs; None where
    there is no /proc. A niced process's CPU is not counted as idle: an emulator under
    ``nice`` is still a fleet that must keep its real time."""
    read = cpu_jiffies()
    if read is None:
        return None
    fields, cpus = read
    return fields[3] + fields[4], sum(fields), cpus  # idle + iowait


RECALIBRATE_S = 10.0  # the prior's step, timed again at a take-off at most this often


def float_step_s(params, runs: int = 5, steps: int = 20) -> float | None:
    """This machine's ``control.one.step`` for a vehicle hovering, warm: the best of
    ``runs`` runs of ``steps`` (s a step; a run held off its core counts for nothing);
    None where the parameters do not step on floats. The tick budget's prior
    (``budget.prior_tick_s``): 3-8 ms of work, as a worker starts and at a take-off
    (``Fleet._calibrate_prior``)."""
    gains = one.gains(params)
    if gains is None:
        return None
    position = np.array([[0.0, 0.0, -1.0]])
    state = core.initial_state(params, position)
    reference = core.Reference(position, np.zeros(1), np.zeros((1, 3)), np.zeros((1, 3)))
    measurement = core.Measurement(position, np.ones(1, bool), np.zeros((1, 3)))
    one.step(params, gains, state, reference, measurement)  # its first call's costs
    best = math.inf
    for _ in range(runs):
        started = time.perf_counter()
        for _ in range(steps):
            one.step(params, gains, state, reference, measurement)
        best = min(best, (time.perf_counter() - started) / steps)
    return best


def spare_cores(before, after) -> float | None:
    """The machine's CPU left idle between two ``machine_cpu`` readings, in cores."""
    if before is None or after is None or after[1] <= before[1]:
        return None
    return (after[0] - before[0]) / (after[1] - before[1]) * after[2]


def refusal(command, stopping: bool) -> dict | None:
    """The answer to a request that is refused whatever its vehicles: an unknown command,
    or anything but status and kill (the emergency, always) while the service stops."""
    if command not in COMMANDS:
        return {
            "ok": False,
            "error": f"unknown command {command!r} (one of {', '.join(COMMANDS)})",
        }
    if stopping and command not in ("status", "kill"):
        return {"ok": False, "error": "the service is stopping (landing first)"}
    return None


class Fleet:
    def __init__(
        self,
        vehicles: list[tuple[int, VehicleLinkConfig]],
        config: Config,
        log_root: Path,
        on_tick=None,
        workers: int = 1,
    ) -> None:
        """``vehicles``: (index in config.vehicles, its configuration) — the index names
        the field of a connection string that cannot be opened; ``workers``: how many
        fleets share the machine (its idle CPU is split among them)."""
        self.config = config
        self.indices = {v.name: index for index, v in vehicles}
        self.ticker = Ticker(1.0 / config.controller.rate_hz)
        shared = SharedParams(daemon_params(config))  # their cores step together
        self.agents = {
            v.name: VehicleAgent(v, config, log_root, self.ticker, shared) for _, v in vehicles
        }
        for agent in self.agents.values():
            agent.on_tick = on_tick
        self._base_params = shared.base
        self._calibrated_at = time.monotonic()
        self.budget = TickBudget(
            config.service, config.controller.rate_hz, workers, float_step_s(shared.base)
        )
        self.ticker.on_batch = self.budget.batch
        self.ticker.late_s = config.service.tick_late_ms / 1000.0
        self.stopping = False
        self._flights: set[asyncio.Task] = set()
        self._budget_task: asyncio.Task | None = None
        self._taken_off: dict[str, float] = {}  # name → when its take-off was accepted
        self._taking_off: set[str] = set()  # accepted, not yet streaming
        self._shed: set[str] = set()  # landed by a sustained overrun, not yet down

    # --- lifecycle ------------------------------------------------------------------------

    async def start(self) -> None:
        # what start-up made (modules, pymavlink's classes, the agents) lives as long as
        # the process: out of the collector's sight, a full collection no longer walks it
        # in the middle of a batch of ticks — frozen before the first tick
        gc.collect()
        gc.freeze()
        for name, agent in self.agents.items():  # in config.vehicles' order
            await agent.start(f"vehicles[{self.indices[name]}].connect")
        if self.config.service.clock == "realtime":  # lockstep runs as fast as it can
            self._budget_task = asyncio.create_task(self._watch_budget(), name="tick-budget")

    async def land_all(self, bound_s: float) -> None:
        """SIGTERM: every airborne vehicle lands within ``bound_s`` (past it, its
        autopilot is told to land it); nothing new is accepted meanwhile."""
        self.stopping = True
        airborne = [a for a in self.agents.values() if a.airborne]
        for task in list(self._flights):
            task.cancel()
        results = await asyncio.gather(
            *(self._land_within(a, bound_s) for a in airborne), return_exceptions=True
        )
        for agent, result in zip(airborne, results, strict=True):
            if isinstance(result, BaseException):
                log.warning("shutdown_landing_failed", vehicle=agent.name, error=repr(result))

    async def stop(self) -> None:
        if self._budget_task is not None:
            self._budget_task.cancel()
        for agent in self.agents.values():
            await agent.stop()

    async def _land_within(self, agent: VehicleAgent, bound_s: float) -> None:
        try:
            await agent.land_within(bound_s)
        finally:
            if agent.ending is None or str(agent.ending) == "LANDED":
                agent.ending_reason = "SIGTERM: landed before stopping"

    # --- what it says -----------------------------------------------------------------------

    def status_parts(self) -> list[str]:
        parts = []
        for agent in self.agents.values():
            part = f"{agent.name}: {agent.phase}"
            if agent.heartbeat is None:
                part += " (no vehicle)"
            elif agent.armed:
                part += " (armed)"
            parts.append(part)
        return parts

    def ticking(self) -> dict:
        """The ticker's and the budget's figures, for ``status``."""
        stats = self.ticker.stats
        return {
            "batches": stats.batches,
            "ticks": stats.ticks,
            "largest_batch": stats.largest,
            "batch_ms": percentiles(stats.batch_ms),
            "lag_ms": percentiles(stats.lag_ms),
            "batch_step_fallbacks": stats.step_fallbacks,
            "scheduling": scheduling.status(),
            **self.budget.figures(),
        }

    # --- the tick budget ----------------------------------------------------------------

    def _committed(self) -> list[VehicleAgent]:
        """The vehicles this worker flies or has agreed to fly: each costs a full tick."""
        return [
            a for a in self.agents.values() if a.phase not in NOT_OURS or a.name in self._taking_off
        ]

    def _calibrate_prior(self, committed: int) -> None:
        """A take-off judged on the prior is judged on this machine's speed now: the
        core's float step timed again (3-8 ms of work), at most once in RECALIBRATE_S,
        while no tick is learnt yet and the worker flies nothing (the timing holds its
        loop: no vehicle of its own waits on it; ``committed``: how many it flies or has
        agreed to fly). A daemon started at boot timed it beside everything else
        starting."""
        now = time.monotonic()
        if self.budget.learned or now - self._calibrated_at < RECALIBRATE_S or committed:
            return
        self._calibrated_at = now
        self.budget.calibrate(float_step_s(self._base_params))

    def _ground_spent_s(self, before: dict) -> tuple[float, float]:
        """The time spent on the vehicles on the ground since ``before`` was last updated
        (the time spent on each link, by name, and on the watch, None): reading their
        links and watching them, and the watch's part of it (a vehicle is counted on the
        side it is on now: one that took off or landed meanwhile, with all of its second)."""
        committed = {a.name for a in self._committed()}
        watched = self.ticker.stats.watch_s
        watch = watched - before.get(None, watched)
        before[None] = watched
        spent = watch
        for agent in self.agents.values():
            busy = agent.link.busy_s
            if agent.name not in committed:
                spent += busy - before.get(agent.name, busy)
            before[agent.name] = busy
        return spent, watch

    async def _watch_budget(self) -> None:
        """Once a second: the budget's verdict on the last second. A sustained overrun
        lands the vehicles it cannot serve, the newest take-off first."""
        cpu_before, wall_before = time.process_time(), time.monotonic()
        machine_before = machine_cpu()
        ground_before: dict = {}
        self._ground_spent_s(ground_before)
        while True:
            await asyncio.sleep(BUDGET_EVERY_S)
            cpu, wall = time.process_time(), time.monotonic()
            machine = machine_cpu()
            ground_s, watch_s = self._ground_spent_s(ground_before)
            flying = self._committed()
            self._shed &= {a.name for a in flying}
            candidates = self._sheddable(flying)
            settled = sum(wall - self._taken_off.get(a.name, -math.inf) > SETTLE_S for a in flying)
            verdict = self.budget.second(
                (cpu - cpu_before) / max(wall - wall_before, 1e-6),
                len(flying),
                spare_cores(machine_before, machine),
                len(self._shed),
                len(candidates),
                settled,
                ground_s / max(wall - wall_before, 1e-6),
                watch_s / max(wall - wall_before, 1e-6),
            )
            cpu_before, wall_before, machine_before = cpu, wall, machine
            if verdict.transient:
                log.warning("tick_overrun", **verdict.fields)
            for newest in candidates[: verdict.shed]:
                self.budget.shed += 1
                self._shed.add(newest.name)
                log.error("tick_overrun_landing", vehicle=newest.name, **verdict.fields)
                if newest.mission_active:
                    newest.stop_mission()
                self._spawn(
                    newest,
                    newest.land(
                        reason=f"landed by the tick budget, the newest first: "
                        f"{self.budget.overrun_reason()}"
                    ),
                )

    async def _first_machine_measurement(self) -> None:
        """Before the budget's first second, the machine's idle CPU and the vehicles on
        the ground's load over FIRST_MEASUREMENT_S: take-offs asked as the daemon starts
        are otherwise judged on no measurement (68 of 150 were accepted so, beside a
        150-vehicle emulator; at 100 vehicles on 2 workers, 10 on each where the 40 on
        the ground left room for 5)."""
        before, ground_before = machine_cpu(), {}
        self._ground_spent_s(ground_before)
        started = time.monotonic()
        await asyncio.sleep(FIRST_MEASUREMENT_S)
        spare = spare_cores(before, machine_cpu())
        if self.budget.spare_cores is None and spare is not None:
            self.budget.note_spare(spare, 0)
        if self.budget.ground_load is None:
            elapsed = max(time.monotonic() - started, 1e-6)
            ground_s, watch_s = self._ground_spent_s(ground_before)
            self.budget.note_ground(ground_s / elapsed, watch_s / elapsed)

    def _sheddable(self, committed: list[VehicleAgent]) -> list[VehicleAgent]:
        """The vehicles of ``committed`` a shed may land, the newest take-off first: those
        flying on their own (not taking off or landing already, not held by the
        oscillation guard)."""
        return sorted(
            (a for a in committed if a.phase == Phase.FLYING and not a.guard_holding),
            key=lambda a: self._taken_off.get(a.name, 0.0),
            reverse=True,
        )

    # --- requests ---------------------------------------------------------------------------

    def _targets(self, request: dict) -> list[VehicleAgent]:
        name = request.get("vehicle")
        if name is None:
            return list(self.agents.values())
        if name not in self.agents:
            raise FlightRefused(f"no vehicle named {name!r} (vehicles: {', '.join(self.agents)})")
        return [self.agents[name]]

    async def handle(self, request: dict) -> dict:
        command = request.get("command")
        refused = refusal(command, self.stopping)
        if refused is not None:
            return refused
        dry_run = bool(request.get("dry_run"))
        try:
            targets = self._targets(request)
            if command == "status":
                statuses = []
                for agent in targets:  # the ticks due meanwhile run between two vehicles'
                    statuses.append(agent.status())
                    await asyncio.sleep(0)
                return {"ok": True, "vehicles": statuses}
            if command == "kill":
                if not dry_run:
                    for agent in targets:
                        self._spawn(agent, agent.kill())
                return {"ok": True, "killed": [a.name for a in targets]}
            if command == "takeoff":
                altitude = request.get("altitude_m")
                if not isinstance(altitude, int | float) or isinstance(altitude, bool):
                    return {"ok": False, "error": "takeoff needs altitude_m, a number"}
                for agent in targets:  # all or none
                    agent.check_takeoff(float(altitude))
                unmeasured = self.budget.spare_cores is None or self.budget.ground_load is None
                if unmeasured and self._budget_task is not None:
                    await self._first_machine_measurement()
                committed = len(self._committed())
                self._calibrate_prior(committed)
                self.budget.check_takeoff(committed, len(targets), len(self.agents) - committed)
                if any(agent.name in self._taking_off for agent in targets):
                    # accepted, and its task not begun (or accepted during the wait above):
                    # the agent's own check sees it only once its take-off runs
                    raise FlightRefused(
                        ", ".join(a.name for a in targets if a.name in self._taking_off)
                        + ": already taking off"
                    )
                if not dry_run:
                    for agent in targets:
                        self._taken_off[agent.name] = time.monotonic()
                        self._taking_off.add(agent.name)
                        self._spawn(agent, agent.takeoff(float(altitude)), self._taking_off.discard)
                return {"ok": True, "taking_off": [a.name for a in targets]}
            if command == "mission_start":
                mission = mission_from_json(request.get("mission") or {})
                for agent in targets:  # all or none
                    agent.check_mission_start(mission)
                self.budget.check_mission()
                if not dry_run:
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
                if not dry_run:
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
                if not dry_run:
                    for agent in targets:
                        self._spawn(agent, agent.land(reason="asked to land"))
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

    def _spawn(self, agent: VehicleAgent, coroutine, then=None) -> None:
        task = asyncio.create_task(self._guarded(agent, coroutine))
        self._flights.add(task)
        task.add_done_callback(self._flights.discard)
        if then is not None:
            task.add_done_callback(lambda _: then(agent.name))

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
