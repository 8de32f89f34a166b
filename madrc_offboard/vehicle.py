"""One vehicle: its link, its controller, its reference, its flight, its safety.

The tick (50 Hz, on a monotonic deadline or on each fresh LOCAL_POSITION_NED in
lockstep) takes the freshest accepted position and the measured attitude, steps
the pure core with the shaped reference, and sends SET_ATTITUDE_TARGET. A tick
with no fresh sample still runs: the observer predicts without a correction.
The deadline clock is phase-locked, gently, to a 50 Hz position stream so that
it ticks just after each sample (``_phase_correction``), and waits up to
PHASE_GRACE_S for a sample that is a little late rather than using it a period
later. Measured in real time against the emulator: position-in → setpoint-out
latency p50 3 ms instead of the ~10 ms a free-running clock gives.

Flights are sequences (``takeoff``, ``fly_mission``, ``land``) that run beside the
tick and change its phase; ``_supervise`` watches, every tick, for what must end
or change a flight whatever the sequence is doing: a stale or implausible
position, the geofence, the vehicle leaving our mode, a lost link, a disarm.
"""

from __future__ import annotations

import asyncio
import math
import time
from collections import deque
from dataclasses import dataclass, replace
from enum import StrEnum
from pathlib import Path

import numpy as np
import structlog

from .config import Config, VehicleLinkConfig, controller_params
from .control import core
from .errors import ConfigError
from .flight_report import percentiles
from .flightlog import FlightLog, flight_directory
from .link import LinkError, VehicleLink
from .mavlink import (
    ARDUPILOT_GUIDED_NOGPS,
    ARDUPILOT_LAND,
    FORCE_DISARM_MAGIC,
    PX4_MAIN_OFFBOARD,
    mavlink,
    mode_name,
    px4_mode_parts,
)
from .mission import Mission, check_mission
from .reference import Shaper

log = structlog.get_logger("madrc_offboard")

LANDING_BELOW_GROUND_M = 0.3  # the landing aims this far into the ground, so that it touches
TOUCHDOWN_HEIGHT_M = 0.08  # touchdown by position: this close to the take-off height …
TOUCHDOWN_SPEED_M_S = 0.15  # … slower than this vertically …
TOUCHDOWN_PUSH_M = 0.1  # … and the landing's reference this far below it: the ground holds it
DISARM_PATIENCE_S = 10.0  # an autopilot's land detector may lag ours: ask again this long
PLAUSIBLE_SLACK_M = 0.3  # besides max speed × time: noise and one-sample outliers
PHASE_LEAD_S = 0.002  # real-time clock: tick this long after a position arrives …
PHASE_GAIN = 0.2  # … pulled there by this share of the phase error per sample …
PHASE_SLEW_S = 0.0005  # … by at most this much per tick
PHASE_GRACE_S = 0.003  # a locked tick waits this long for a sample that is late
VEHICLE_SILENT_S = 0.2  # clock: vehicle — supervision alone after this much wall-time silence
MAX_CATCH_UP_TICKS = 10  # clock: vehicle — a longer gap restarts the count instead
FENCE_SETTLED_M = 0.15  # geofence: the hold has settled this close to its point …
FENCE_SETTLED_M_S = 0.2  # … and this slow, and then the landing begins
FENCE_HOLD_MAX_S = 3.0  # or after this long, settled or not
FAILED_TICKS_LAND = 5  # ticks that raise in a row before the autopilot's landing takes over
TIMING_WINDOW = 3000  # ticks kept for the latency / jitter percentiles


class Phase(StrEnum):
    IDLE = "idle"  # on the ground, nothing streamed
    FOREIGN = "foreign"  # armed when we first saw it: not ours to fly
    PRESTREAM = "prestream"  # level, idle thrust setpoints before the mode change
    SPOOL_UP = "spool_up"  # armed on the ground, thrust ramping to hover
    FLYING = "flying"  # our controller, following the reference
    STALE_HOLD = "stale_hold"  # no position: level at the hover thrust
    LANDING = "landing"  # our controller, descending to touchdown
    TOUCHDOWN = "touchdown"  # on the ground, idle thrust, disarming
    RELEASED = "released"  # the vehicle is in someone else's hands: we send nothing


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
    NOT_DISARMED = "NOT_DISARMED"  # down, but the autopilot would not disarm: its landing has it
    FAILED = "FAILED"  # an error in this service: the autopilot's landing has it, the reason says


class FlightRefused(Exception):
    """A request that cannot be carried out now; the message says why, in one line."""


@dataclass(frozen=True)
class Sample:
    position_ned_m: np.ndarray
    velocity_ned_m_s: np.ndarray
    boot_ms: int
    arrived: float
    seq: int


class VehicleAgent:
    def __init__(
        self,
        link_config: VehicleLinkConfig,
        config: Config,
        log_root: Path | None,
    ) -> None:
        self.name = link_config.name
        self.config = config
        self.link_config = link_config
        self.log_root = log_root
        self.params = controller_params(config)
        self.step_s = self.params.step_s
        self.link = VehicleLink(
            link_config.connect,
            config.service.system_id,
            config.service.component_id,
            link_config.system_id,
            self._on_message,
            link_config.component_id,
        )
        self.log = log.bind(vehicle=self.name)
        self.flavour: str | None = (
            None if link_config.autopilot == "auto" else link_config.autopilot
        )
        self.heartbeat = None
        self.heartbeat_at = -math.inf
        self.attitude = np.zeros(3)
        self.landed_state = mavlink.MAV_LANDED_STATE_UNDEFINED
        self.sample: Sample | None = None
        self._seq = 0
        self._used_seq = 0
        self._phased_seq = 0  # the sample the real-time clock last locked to
        self._vehicle_clock = config.service.clock == "vehicle"
        self._tick_boot_ms: float | None = None  # clock: vehicle — the last tick's vehicle time
        self._attitude_boot_ms: int | None = None
        self._stream_period_s: float | None = None  # boot-time step of the last two samples
        self._fresh = asyncio.Event()
        self.counters: dict[str, int] = {
            "samples_refused": 0,
            "ticks": 0,
            "stale_ticks": 0,
            "attitude_stale_ticks": 0,
            "failed_ticks": 0,
            "setpoints_sent": 0,
        }
        self._failing_ticks = 0  # in a row
        self._attitude_stale = False
        self.phase = Phase.IDLE
        self.state: core.ControllerState | None = None
        self.shaper: Shaper | None = None
        self.ground_down_m = 0.0
        self.our_mode: int | None = None
        self.flight: FlightLog | None = None
        self.last_flight_directory: Path | None = None
        self.flight_started = 0.0
        self.ending: Ending | None = None
        self.fence_hold_since: float | None = None  # control time the geofence hold began
        self._handover: asyncio.Task | None = None  # the autopilot's landing, being asked
        self.ending_reason = ""
        self.mission: Mission | None = None
        self.mission_active = False
        self.spool_started = 0.0
        self.touchdown_since: float | None = None
        self.stale_since: float | None = None
        self.phase_before_stale = Phase.FLYING
        self.latencies_ms: deque = deque(maxlen=TIMING_WINDOW)
        self.periods_ms: deque = deque(maxlen=TIMING_WINDOW)
        self.last_tick = None
        self._tasks: list[asyncio.Task] = []
        self._sequence: asyncio.Task | None = None
        self._running = False
        self.last_command = (0.0, 0.0, 0.0, 0.0)
        self.events: deque = deque(maxlen=50)
        self._armed_confirmed = False
        self._param_waiters: dict[str, asyncio.Future] = {}
        # Control time: ticks × h. Sequences and staleness count it, not the wall clock,
        # so that a lockstep vehicle (faster than real time) sees the same flight.
        self.clock_s = 0.0
        self.sample_clock_s = -math.inf
        self.on_tick = None  # the daemon's hook: watchdog and status

    # --- lifecycle ---------------------------------------------------------------------------

    async def start(self, connect_field: str = "connect") -> None:
        """Open the link and start the heartbeat and tick loops. A connection string that
        cannot be opened is bad input: ConfigError naming ``connect_field``."""
        try:
            self.link.open()
        except OSError as error:
            raise ConfigError(connect_field, self.link.url, f"cannot open: {error}") from None
        self._running = True
        self._tasks = [
            asyncio.create_task(self._heartbeat_loop(), name=f"{self.name}-heartbeat"),
            asyncio.create_task(self._tick_loop(), name=f"{self.name}-tick"),
        ]
        for task in self._tasks:
            task.add_done_callback(self._loop_ended)
        self._event("link_opened", connect=self.link.url)

    def _loop_ended(self, task: asyncio.Task) -> None:
        """A loop that dies while we run is a bug of ours: never silent, and a vehicle in
        the air goes to its autopilot's landing (our setpoints have stopped)."""
        if task.cancelled() or task.exception() is None or not self._running:
            return
        self._event(
            "loop_crashed", level="critical", loop=task.get_name(), error=repr(task.exception())
        )
        self.fail(f"the {task.get_name()} loop crashed: {task.exception()!r}")

    def fail(self, reason: str) -> None:
        """Our own failure: whatever the vehicle is doing, the autopilot takes it — its
        landing in the air, a disarm on the ground — and the flight ends FAILED."""
        if self.phase in (Phase.IDLE, Phase.FOREIGN, Phase.RELEASED):
            return
        if self.airborne or (self.armed and self.phase == Phase.TOUCHDOWN):
            self._autopilot_land()
        elif self.armed:
            self._send_disarm()
        self._finish(Ending.FAILED, reason, release=True)

    async def stop(self) -> None:
        if self._handover is not None and not self._handover.done():
            try:  # a landing being handed to the autopilot is let finish asking
                await asyncio.wait_for(self._handover, self._command_budget())
            except (TimeoutError, asyncio.CancelledError):
                pass
        self._running = False
        for task in [*self._tasks, self._sequence]:
            if task is not None and not task.done():
                task.cancel()
        for task in [*self._tasks, self._sequence]:
            if task is not None:
                try:
                    await task
                except asyncio.CancelledError:
                    pass
                except Exception as error:  # said already if it was a loop; said again here
                    self._event(
                        "task_failed", level="error", task=task.get_name(), error=repr(error)
                    )
        self._end_flight_log()
        self.link.close()

    def _event(self, event: str, level: str = "info", **fields) -> None:
        getattr(self.log, level)(event, phase=str(self.phase), **fields)
        self.events.append({"t": round(time.time(), 3), "event": event, **fields})

    def _set_phase(self, phase: Phase, **fields) -> None:
        if phase != self.phase:
            self.phase = phase
            self._event("phase", **fields)

    # --- telemetry in ----------------------------------------------------------------------

    def _on_message(self, message, arrived: float) -> None:
        kind = message.get_type()
        if kind == "HEARTBEAT":
            self._on_heartbeat(message, arrived)
        elif kind == "LOCAL_POSITION_NED":
            self._on_position(message, arrived)
        elif kind == "ATTITUDE":
            values = (message.roll, message.pitch, message.yaw)
            if all(map(math.isfinite, values)):
                self.attitude = np.array(values)
                self._attitude_boot_ms = message.time_boot_ms
                if self._vehicle_clock and (
                    self.sample is None
                    or self._tick_boot_ms is None
                    # positions are missing: the attitude's time stamp keeps the clock
                    or message.time_boot_ms - self._tick_boot_ms >= 2000.0 * self.step_s
                ):
                    self._fresh.set()
        elif kind == "EXTENDED_SYS_STATE":
            self.landed_state = message.landed_state
        elif kind == "STATUSTEXT":
            self._event("vehicle_says", text=message.text)
        elif kind == "PARAM_VALUE":
            future = self._param_waiters.get(message.param_id)
            if future is not None and not future.done() and math.isfinite(message.param_value):
                future.set_result(float(message.param_value))

    def _on_heartbeat(self, message, arrived: float) -> None:
        first = self.heartbeat is None
        self.heartbeat = message
        self.heartbeat_at = arrived
        if self.flavour is None:
            self.flavour = "px4" if message.autopilot == mavlink.MAV_AUTOPILOT_PX4 else "ardupilot"
        if first:
            self._event(
                "vehicle_found",
                autopilot=self.flavour,
                system_id=self.link.target_system,
                armed=self.armed,
            )
            if self.armed:
                self._set_phase(Phase.FOREIGN, reason="armed before we flew it")
                if self._in_our_mode() and self.config.safety.orphan == "land":
                    # left in OFFBOARD / GUIDED_NOGPS by a run of ours that died: PX4's
                    # offboard-loss failsafe may land it, ArduPilot's GUID_TIMEOUT only
                    # levels and holds — the autopilot's own landing, never our control
                    self._event("orphan_landing", level="warning", mode=self.custom_mode)
                    self._autopilot_land()

    def _on_position(self, message, arrived: float) -> None:
        position = np.array([message.x, message.y, message.z], dtype=float)
        velocity = np.array([message.vx, message.vy, message.vz], dtype=float)
        if not (np.all(np.isfinite(position)) and np.all(np.isfinite(velocity))):
            self._refuse_sample("not finite")
            return
        previous = self.sample
        if previous is not None:
            elapsed = max(arrived - previous.arrived, self.step_s)
            jump = float(np.linalg.norm(position - previous.position_ned_m))
            limit = self.config.safety.max_speed_m_s * elapsed + PLAUSIBLE_SLACK_M
            if jump > limit or float(np.linalg.norm(velocity)) > self.config.safety.max_speed_m_s:
                self._refuse_sample(f"jump of {jump:.2f} m in {elapsed:.3f} s")
                return
        self._seq += 1
        self.sample = Sample(position, velocity, message.time_boot_ms, arrived, self._seq)
        self._stream_period_s = (
            None if previous is None else (message.time_boot_ms - previous.boot_ms) / 1000.0
        )
        self._fresh.set()

    def _refuse_sample(self, why: str) -> None:
        self.counters["samples_refused"] += 1
        if self.counters["samples_refused"] in (1, 10, 100, 1000):
            self._event(
                "sample_refused", level="warning", why=why, refused=self.counters["samples_refused"]
            )

    @property
    def armed(self) -> bool:
        hb = self.heartbeat
        return bool(hb and hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)

    @property
    def custom_mode(self) -> int | None:
        return None if self.heartbeat is None else self.heartbeat.custom_mode

    def link_up(self, now: float | None = None) -> bool:
        now = time.monotonic() if now is None else now
        return now - self.heartbeat_at <= self.config.safety.link_lost_s

    @property
    def airborne(self) -> bool:
        return self.phase in (Phase.FLYING, Phase.STALE_HOLD, Phase.LANDING)

    # --- the loops -------------------------------------------------------------------------

    async def _heartbeat_loop(self) -> None:
        while self._running:
            self.link.heartbeat()
            await asyncio.sleep(1.0)

    async def _tick_loop(self) -> None:
        loop = asyncio.get_running_loop()
        deadline = loop.time() + self.step_s
        lockstep = self._vehicle_clock
        while self._running:
            if lockstep:
                try:
                    await asyncio.wait_for(self._fresh.wait(), VEHICLE_SILENT_S)
                except TimeoutError:
                    pass
                self._fresh.clear()
                due = self._vehicle_ticks_due()
                if due is None:  # the vehicle is silent: watch it, but its time stands still
                    self._supervise(time.monotonic(), False)
                    continue
                for index, use_sample in enumerate(due):  # only the present one is sent
                    self._guarded_tick(use_sample, send=index == len(due) - 1)
                continue
            else:
                delay = deadline - loop.time()
                if delay > 0:
                    await asyncio.sleep(delay)
                if self._locked() and not self._fresh.is_set():
                    # this period's sample is a little late: worth a few ms, not a period
                    try:
                        await asyncio.wait_for(self._fresh.wait(), PHASE_GRACE_S)
                    except TimeoutError:
                        pass
                self._fresh.clear()
                deadline += self.step_s
                deadline += self._phase_correction(deadline)
                if loop.time() - deadline > 5 * self.step_s:  # stalled: start again from now
                    deadline = loop.time() + self.step_s
            self._guarded_tick(True)

    def _guarded_tick(self, use_sample: bool, send: bool = True) -> None:
        """A tick that raises is a bug of ours: the loop outlives it, but it is not a
        healthy tick (no watchdog ping), it is said once, and FAILED_TICKS_LAND of them
        in a row hand the vehicle to its autopilot (no setpoints are going out)."""
        try:
            self._tick(use_sample, send)
        except Exception as error:
            self.counters["failed_ticks"] += 1
            self._failing_ticks += 1
            if self._failing_ticks == 1:
                self._event("tick_failed", level="error", error=repr(error))
            if self._failing_ticks == FAILED_TICKS_LAND:
                self._event(
                    "ticks_failing",
                    level="critical",
                    in_a_row=self._failing_ticks,
                    error=repr(error),
                )
                self.fail(f"{self._failing_ticks} control ticks in a row failed: {error!r}")
            return
        if self._failing_ticks:
            self._event("tick_recovered", failed_in_a_row=self._failing_ticks)
            self._failing_ticks = 0

    def _vehicle_ticks_due(self) -> list[bool] | None:
        """``clock: vehicle`` — the ticks the vehicle's time_boot_ms says are due, each
        flagged whether it may use the fresh position.

        One per fresh LOCAL_POSITION_NED; where its time stamp skipped periods (a lost
        packet), predict-only ticks for them first, so that the control period stays
        20 ms of vehicle time. With no position, ATTITUDE's time stamp keeps the clock
        (predict-only ticks: the stale-position hold runs on vehicle time). The wall
        clock never adds ticks — under load, or in lockstep, a late sample is late,
        not a missed period; None when the vehicle has been silent VEHICLE_SILENT_S:
        supervision only (a lost link is seen by its HEARTBEAT).
        """
        period_ms = 1000.0 * self.step_s
        sample = self.sample
        if sample is not None and sample.seq != self._used_seq:
            stamp = sample.boot_ms
            behind = (
                1 if self._tick_boot_ms is None else round((stamp - self._tick_boot_ms) / period_ms)
            )
            self._tick_boot_ms = stamp
            if behind < 1 or behind > MAX_CATCH_UP_TICKS:  # a reboot, or a long gap: restart
                return [True]
            return [False] * (behind - 1) + [True]
        if self._attitude_boot_ms is not None and self._tick_boot_ms is not None:
            behind = int((self._attitude_boot_ms - self._tick_boot_ms) // period_ms)
            if behind >= 2:  # positions missing beyond a period: keep vehicle time
                ticks = min(behind - 1, MAX_CATCH_UP_TICKS)
                self._tick_boot_ms += ticks * period_ms
                return [False] * ticks
            if behind < 0:  # the vehicle rebooted
                self._tick_boot_ms = self._attitude_boot_ms
        if time.monotonic() - (self.last_tick or 0.0) >= VEHICLE_SILENT_S:
            return None
        return []

    def _in_our_mode(self) -> bool:
        if self.flavour == "px4":
            return px4_mode_parts(self.custom_mode or 0)[0] == PX4_MAIN_OFFBOARD
        return self.custom_mode == ARDUPILOT_GUIDED_NOGPS

    def _locked(self) -> bool:
        """The position stream runs at our own rate: the real-time clock may lock to it."""
        period = self._stream_period_s
        return period is not None and abs(period - self.step_s) <= 0.1 * self.step_s

    def _phase_correction(self, next_tick: float) -> float:
        """Seconds to move the next real-time tick so that it lands just after a sample.

        A free-running 50 Hz clock beside a 50 Hz stream would use each position up
        to 20 ms old (10 ms on average). Pulled gently towards PHASE_LEAD_S after the
        arrivals — by at most PHASE_SLEW_S a tick, so the control period stays 20 ms
        within that — it keeps the period steady and the latency small. Locks only to
        a stream at our own rate (the boot-time step between samples says so).
        """
        sample = self.sample
        if sample is None or sample.seq == self._phased_seq or not self._locked():
            return 0.0
        self._phased_seq = sample.seq
        target = sample.arrived + PHASE_LEAD_S
        error = math.remainder(next_tick - target, self.step_s)  # in (-h/2, h/2]
        return float(np.clip(-PHASE_GAIN * error, -PHASE_SLEW_S, PHASE_SLEW_S))

    def _tick(self, use_sample: bool = True, send: bool = True) -> None:
        """One control period. ``send=False``: a period that has already passed on the
        vehicle (clock: vehicle, catching up) — the core steps, but nothing is sent, and
        the predictor remembers the command the vehicle really flew then, the last one."""
        now = time.monotonic()
        self.counters["ticks"] += 1
        self.clock_s += self.step_s
        if send:
            if self.last_tick is not None:
                self.periods_ms.append(1000.0 * (now - self.last_tick))
            self.last_tick = now
        sample = self.sample
        fresh = use_sample and sample is not None and sample.seq != self._used_seq
        if fresh:
            self._used_seq = sample.seq
            self.sample_clock_s = self.clock_s
        self._supervise(now, fresh)
        command = self._setpoint(now, fresh)
        if command is None:  # nothing is ours to send: a healthy tick all the same
            self._ticked()
            return
        roll, pitch, yaw, thrust, telemetry = command
        if not send:
            if self.state is not None:
                roll, pitch, yaw, thrust = self.last_command
                self.state = core.record_sent(
                    self.state,
                    np.array([roll]),
                    np.array([pitch]),
                    np.array([yaw]),
                    np.array([self._specific(thrust)]),
                )
            if self.flight is not None:
                self._log_row(now, fresh, sample, roll, pitch, yaw, thrust, telemetry, None)
            self._ticked()
            return
        quaternion = core.quaternion_from_euler(np.array(roll), np.array(pitch), np.array(yaw))
        boot_ms = sample.boot_ms if sample is not None else 0
        self.link.attitude_target(boot_ms, quaternion, thrust)
        self.counters["setpoints_sent"] += 1
        sent = time.monotonic()
        latency = 1000.0 * (sent - sample.arrived) if fresh else None
        if latency is not None:
            self.latencies_ms.append(latency)
        self.last_command = (roll, pitch, yaw, thrust)
        self._ticked()
        if self.flight is not None:
            self._log_row(now, fresh, sample, roll, pitch, yaw, thrust, telemetry, latency)

    def _ticked(self) -> None:
        """The tick did its work (the setpoint went out): the daemon's watchdog may hear."""
        if self.on_tick is not None:
            self.on_tick(self)

    def _measured_attitude(self) -> np.ndarray:
        """ATTITUDE as measured, or NaN — the core's model carries on — once it is older,
        in vehicle time, than safety.attitude_stale_s behind the position it goes with (a
        refused stream rate is tolerated: positions may come while attitudes stop)."""
        sample = self.sample
        if self._attitude_boot_ms is None or sample is None:
            return np.full(3, math.nan)
        age_s = (sample.boot_ms - self._attitude_boot_ms) / 1000.0
        stale = age_s > self.config.safety.attitude_stale_s
        if stale != self._attitude_stale:
            self._attitude_stale = stale
            self._event(
                "attitude_stale" if stale else "attitude_back",
                level="warning" if stale else "info",
                age_s=round(age_s, 3),
            )
        if stale:
            self.counters["attitude_stale_ticks"] += 1
            return np.full(3, math.nan)
        return self.attitude

    # --- what to send ------------------------------------------------------------------------

    def _hover_thrust(self) -> float:
        """MAVLink thrust that holds the vehicle, as the controller now believes it."""
        return float(core.hover_thrust(self.params, self.state)[0])

    def _specific(self, thrust: float) -> float:
        return float(self.params.thrust_model.specific_thrust(np.array(thrust)))

    def _setpoint(self, now: float, fresh: bool):
        """(roll, pitch, yaw, thrust, telemetry) for this tick, or None to send nothing."""
        phase = self.phase
        yaw = self.shaper.yaw if self.shaper is not None else float(self.attitude[2])
        idle = self.config.limits.thrust_min
        if phase in (Phase.IDLE, Phase.FOREIGN, Phase.RELEASED):
            return None
        if phase in (Phase.PRESTREAM, Phase.TOUCHDOWN):
            return 0.0, 0.0, yaw, idle, None
        if phase == Phase.SPOOL_UP:
            elapsed = self.clock_s - self.spool_started
            share = min(elapsed / max(self.config.flight.spool_up_s, 1e-6), 1.0)
            thrust = idle + share * (self._hover_thrust() - idle)
            if self.sample is not None:
                self.state = core.initial_state(
                    self.params,
                    self.sample.position_ned_m[None, :],
                    specific_thrust_m_s2=self._specific(thrust),
                    yaw_rad=yaw,
                )
            return 0.0, 0.0, yaw, thrust, None
        # flying: the core, with the shaped reference — frozen while the position is stale
        shaped = self.shaper.held() if phase == Phase.STALE_HOLD else self.shaper.step()
        position = self.sample.position_ned_m if self.sample is not None else self.state.z1[0]
        measurement = core.Measurement(
            position[None, :], np.array([fresh]), self._measured_attitude()[None, :]
        )
        reference = core.Reference(
            shaped.position_ned_m[None, :],
            np.array([shaped.yaw_rad]),
            shaped.velocity_ned_m_s[None, :],
            shaped.accel_ned_m_s2[None, :],
        )
        self.state, command, telemetry = core.step(self.params, self.state, reference, measurement)
        if phase == Phase.STALE_HOLD:
            thrust = self._hover_thrust()
            self.state = core.record_sent(
                self.state,
                np.zeros(1),
                np.zeros(1),
                np.array([shaped.yaw_rad]),
                np.array([self._specific(thrust)]),
            )
            return 0.0, 0.0, shaped.yaw_rad, thrust, telemetry
        return (
            float(command.roll_rad[0]),
            float(command.pitch_rad[0]),
            float(command.yaw_rad[0]),
            float(command.thrust[0]),
            telemetry,
        )

    def _log_row(self, now, fresh, sample, roll, pitch, yaw, thrust, telemetry, latency) -> None:
        def three(values) -> list[str]:
            return [f"{v:.5f}" for v in values]

        empty = [""] * 3
        row = [
            f"{now - self.flight_started:.4f}",
            f"{sample.boot_ms / 1000.0:.3f}" if sample else "",
            str(self.phase),
            int(fresh),
        ]
        row += three(sample.position_ned_m) if sample else empty
        if telemetry is not None and self.shaper is not None:
            row += three(self.shaper.raw_target)
            row += three(telemetry.td_position_m[0]) + three(telemetry.td_velocity_m_s[0])
            row += three(telemetry.eso_position_m[0]) + three(telemetry.eso_velocity_m_s[0])
            row += three(telemetry.predicted_position_m[0])
            row += three(telemetry.predicted_velocity_m_s[0])
            row += three(telemetry.disturbance_m_s2[0])
        else:
            row += [""] * 24
        row += [f"{roll:.5f}", f"{pitch:.5f}", f"{yaw:.5f}", f"{thrust:.5f}"]
        row += three(self.attitude)
        row += [
            f"{latency:.3f}" if latency is not None else "",
            f"{self.periods_ms[-1]:.3f}" if self.periods_ms else "",
        ]
        self.flight.row(row)

    # --- supervision -------------------------------------------------------------------------

    def _supervise(self, now: float, fresh: bool) -> None:
        if self.phase in (Phase.IDLE, Phase.FOREIGN, Phase.RELEASED):
            # someone else's flight is over once the vehicle is heard disarmed: ours again
            if self.phase != Phase.IDLE and self.link_up(now) and not self.armed:
                self._set_phase(Phase.IDLE, reason="disarmed")
            return
        if not self.link_up(now):
            self._finish(
                Ending.LINK_LOST,
                f"no HEARTBEAT for {self.config.safety.link_lost_s:g} s",
                release=True,
            )
            return
        if self.phase == Phase.PRESTREAM:
            return
        if not self.armed and self.our_mode is not None:
            if self.phase == Phase.TOUCHDOWN:
                return  # our own disarm: _disarm_after_landing closes the flight
            if self._armed_confirmed and self.phase == Phase.LANDING and self._on_ground():
                # the autopilot's own land detector was quicker than ours: that is a landing
                self._finish(
                    Ending.LANDED if self.ending is None else self.ending,
                    self.ending_reason or "touched down; the vehicle disarmed itself",
                )
            elif self._armed_confirmed:
                self._finish(Ending.DISARMED, "the vehicle disarmed", release=True)
            return
        if self.our_mode is not None and self.custom_mode != self.our_mode:
            self._finish(
                Ending.PILOT_TOOK_OVER,
                f"the vehicle left our mode (custom_mode {self.custom_mode}): not fighting it",
                release=True,
            )
            return
        if not self.airborne:
            return
        self._supervise_position(now, fresh)
        if self.phase == Phase.LANDING:
            self._watch_touchdown(now)

    def _supervise_position(self, now: float, fresh: bool) -> None:
        safety = self.config.safety
        sample = self.sample
        age = self.clock_s - self.sample_clock_s
        if age > safety.stale_position_s:
            self.counters["stale_ticks"] += 1
            if self.phase != Phase.STALE_HOLD:
                self.phase_before_stale = self.phase
                self._set_phase(Phase.STALE_HOLD, level="warning", age_s=round(age, 3))
            elif age > safety.stale_land_s:
                self._autopilot_land()
                self._finish(
                    Ending.POSITION_LOST,
                    f"no position for {age:.1f} s: the autopilot lands it",
                    release=True,
                )
            return
        if self.phase == Phase.STALE_HOLD:
            self._resume(sample)
        p = sample.position_ned_m
        low, high = safety.geofence_min_ned_m, safety.geofence_max_ned_m
        outside = any(not low[i] <= p[i] <= high[i] for i in range(3))
        above = self.ground_down_m - p[2] > safety.ceiling_m
        if self.phase != Phase.FLYING:
            return
        if self.fence_hold_since is not None:
            # hold first — a vehicle still being blown out must not be descending — then land
            settled = (
                self.shaper.idle
                and np.linalg.norm(p - self.shaper.position) < FENCE_SETTLED_M
                and np.linalg.norm(sample.velocity_ned_m_s) < FENCE_SETTLED_M_S
            )
            if settled or self.clock_s - self.fence_hold_since > FENCE_HOLD_MAX_S:
                self.fence_hold_since = None
                self._begin_landing()
        elif outside or above:
            self.ending = Ending.GEOFENCE
            self.ending_reason = f"at {np.round(p, 2).tolist()}: " + (
                "above the ceiling" if above else "outside the geofence"
            )
            self._event("geofence", level="warning", position=np.round(p, 3).tolist())
            self.mission_active = False
            self.shaper.stop()
            self.fence_hold_since = self.clock_s

    def _resume(self, sample: Sample) -> None:
        """The position is back after a stale hold. The reference, frozen meanwhile,
        starts again where the vehicle is, moving as it moves, and goes on from there —
        a reference that had moved on arrived as a step past the TD; the observers
        start again on the measured state; a landing asked for meanwhile begins now."""
        self.shaper.resume_from(sample.position_ned_m, sample.velocity_ned_m_s)
        self.state = core.reseed(
            self.params,
            self.state,
            sample.position_ned_m[None, :],
            sample.velocity_ned_m_s[None, :],
        )
        if self.phase_before_stale == Phase.LANDING:
            self._begin_landing(reason="position back")
        else:
            self._set_phase(self.phase_before_stale, reason="position back")

    def _on_ground(self) -> bool:
        """EXTENDED_SYS_STATE says so, or the position does: at the take-off height, still,
        and held there while the landing's reference goes on into the ground. Height and
        speed alone are not enough: a slow descent (0.1 m/s) crosses the height band slower
        than the speed bound, still in the air, and its disarm is refused."""
        if self.landed_state == mavlink.MAV_LANDED_STATE_ON_GROUND:
            return True
        sample = self.sample
        if sample is None:
            return False
        down_m = sample.position_ned_m[2]
        held_up = self.shaper is None or self.shaper.position[2] - down_m > TOUCHDOWN_PUSH_M
        return (
            down_m >= self.ground_down_m - TOUCHDOWN_HEIGHT_M
            and abs(sample.velocity_ned_m_s[2]) < TOUCHDOWN_SPEED_M_S
            and held_up
        )

    def _watch_touchdown(self, now: float) -> None:
        on_ground = self._on_ground()
        if not on_ground:
            self.touchdown_since = None
            return
        if self.touchdown_since is None:
            self.touchdown_since = self.clock_s
        elif self.clock_s - self.touchdown_since >= self.config.flight.touchdown_s:
            self._set_phase(Phase.TOUCHDOWN)
            if self._sequence is None or self._sequence.done():
                self._sequence = asyncio.create_task(self._disarm_after_landing())

    def _autopilot_land(self) -> None:
        """Hand the vehicle to the autopilot's own landing (it has its own estimator):
        PX4 MAV_CMD_NAV_LAND, ArduPilot LAND (mode 9); resent like any command until the
        heartbeat shows it out of our mode, in the background."""
        if self.flavour == "px4":
            name, command, params = "NAV_LAND", mavlink.MAV_CMD_NAV_LAND, (0, 0, 0, math.nan)
        else:
            name, command, params = (
                "DO_SET_MODE LAND",
                mavlink.MAV_CMD_DO_SET_MODE,
                (1, ARDUPILOT_LAND, 0),
            )

        async def hand_over() -> None:
            try:
                await self._command(
                    name, command, params, lambda: not self.armed or not self._in_our_mode()
                )
            except FlightRefused as error:
                self._event("autopilot_land_failed", level="error", error=str(error))

        if self._handover is None or self._handover.done():
            self._handover = asyncio.create_task(hand_over())

    def _finish(self, ending: Ending, reason: str, release: bool = False) -> None:
        if self.phase in (Phase.IDLE, Phase.RELEASED) and self.flight is None and self.ending:
            return  # finished already
        if self.ending is None or ending in (
            Ending.KILLED,
            Ending.LINK_LOST,
            Ending.PILOT_TOOK_OVER,
            Ending.POSITION_LOST,
            Ending.DISARMED,
            Ending.FAILED,
        ):
            self.ending = ending
            self.ending_reason = reason
        self.mission_active = False
        self._event(
            "flight_ended",
            level="info" if ending == Ending.LANDED else "warning",
            ending=str(self.ending),
            reason=self.ending_reason,
        )
        self._set_phase(Phase.RELEASED if release else Phase.IDLE)
        self._end_flight_log()
        self.our_mode = None
        self._armed_confirmed = False

    # --- flights ---------------------------------------------------------------------------------

    def _require_link(self) -> None:
        if self.heartbeat is None or not self.link_up():
            raise FlightRefused(f"{self.name}: no vehicle heard on {self.link.url}")
        if self.sample is None or time.monotonic() - self.sample.arrived > 2.0:
            raise FlightRefused(f"{self.name}: no position (LOCAL_POSITION_NED) from the vehicle")

    async def _until(self, condition, timeout_s: float, what: str) -> None:
        deadline = time.monotonic() + timeout_s
        while not condition():
            if time.monotonic() > deadline:
                raise FlightRefused(f"{self.name}: {what}")
            await asyncio.sleep(self.step_s)

    async def _for_control_time(self, seconds: float) -> None:
        """Wait ``seconds`` of control time (ticks × h) — wall time in real time, less in
        lockstep — but never more than a generous wall bound (a stalled link)."""
        end = self.clock_s + seconds
        await self._until(
            lambda: self.clock_s >= end, 10.0 * seconds + 30.0, "the control loop stalled"
        )

    def _command_budget(self) -> float:
        f = self.config.flight
        return f.command_timeout_s * (f.command_retries + 1)

    async def _command(self, name: str, command: int, params: tuple, done=None) -> None:
        f = self.config.flight
        try:
            await self.link.command(
                name, command, params, f.command_timeout_s, f.command_retries, done
            )
        except LinkError as error:
            raise FlightRefused(f"{self.name}: {error}") from None
        if done is not None:
            await self._until(
                done, self._command_budget(), f"{name} accepted, but the vehicle never showed it"
            )

    async def _read_param(self, name: str) -> float:
        f = self.config.flight
        future = asyncio.get_running_loop().create_future()
        previous = self._param_waiters.get(name)
        if previous is not None and not previous.done():
            previous.cancel()
        self._param_waiters[name] = future
        for _ in range(f.command_retries + 1):
            self.link.send(
                mavlink.MAVLink_param_request_read_message(
                    self.link.target_system, self.link.target_component, name.encode(), -1
                )
            )
            try:
                return await asyncio.wait_for(asyncio.shield(future), f.command_timeout_s)
            except TimeoutError:
                continue
        raise FlightRefused(f"{self.name}: no answer to PARAM_REQUEST_READ {name}")

    def _start_flight_log(self, what: str) -> None:
        if self.log_root is None or self.flight is not None:
            return
        directory = flight_directory(self.log_root, self.name)
        self.flight = FlightLog(
            directory,
            {
                "vehicle": self.name,
                "flight": what,
                "autopilot": self.flavour,
                "connect": self.link.url,
            },
        )
        self.flight_started = time.monotonic()
        self.last_flight_directory = directory
        self.link.tlog = self.flight.tlog
        self._event("flight_log", directory=str(directory))

    def _end_flight_log(self) -> None:
        if self.flight is not None:
            self.link.tlog = None
            self.flight.close(
                ending=str(self.ending) if self.ending else None,
                reason=self.ending_reason,
                counters=dict(self.counters),
                latency_ms=percentiles(self.latencies_ms),
                period_ms=percentiles(self.periods_ms),
            )
            self.flight = None

    @property
    def flight_directory(self) -> Path | None:
        """The log directory of the current flight, or of the last one."""
        return self.last_flight_directory

    def check_takeoff(self, altitude_m: float) -> None:
        """Refuse (FlightRefused, one line) a take-off that must not start now."""
        if self.phase == Phase.FOREIGN:
            raise FlightRefused(
                f"{self.name}: the vehicle was armed before this service flew it; "
                "it is not ours to fly (wait until it has landed and disarmed)"
            )
        if self.phase != Phase.IDLE:
            raise FlightRefused(f"{self.name}: cannot take off while {self.phase}")
        if not 0.0 < altitude_m <= self.config.safety.ceiling_m:
            raise FlightRefused(
                f"{self.name}: take-off altitude {altitude_m} m must be in "
                f"(0, {self.config.safety.ceiling_m}] (safety.ceiling_m)"
            )
        self._require_link()
        if self.armed:
            raise FlightRefused(f"{self.name}: already armed by someone else")
        safety = self.config.safety
        hover = self.sample.position_ned_m.copy()
        hover[2] -= altitude_m
        if not np.all((safety.geofence_min_ned_m <= hover) & (hover <= safety.geofence_max_ned_m)):
            raise FlightRefused(
                f"{self.name}: the hover point {np.round(hover, 2).tolist()} is outside the "
                f"geofence {list(safety.geofence_min_ned_m)}..{list(safety.geofence_max_ned_m)}"
            )

    async def takeoff(self, altitude_m: float) -> None:
        """Pre-stream, mode, arm, spool up and climb to ``altitude_m``; returns hovering."""
        self.check_takeoff(altitude_m)
        self.ending, self.ending_reason = None, ""
        self.fence_hold_since = None
        self._start_flight_log(f"takeoff to {altitude_m} m")
        try:
            await self._prepare()
            await self._arm_and_climb(altitude_m)
        except (FlightRefused, asyncio.CancelledError) as error:
            if self.phase in (Phase.PRESTREAM, Phase.SPOOL_UP):
                if self.armed:  # never leave it armed on the ground after a refusal
                    self._send_disarm()
                self._finish(Ending.REFUSED, str(error) or "cancelled")
            elif self.phase == Phase.IDLE and self.ending is None:
                self.ending, self.ending_reason = Ending.REFUSED, str(error) or "cancelled"
                self._end_flight_log()
            raise
        except Exception as error:  # a bug of ours mid-take-off: the autopilot has it
            self._event("takeoff_failed", level="critical", error=repr(error))
            self.fail(f"take-off failed: {error!r}")
            raise FlightRefused(f"{self.name}: take-off failed: {error!r}") from error

    async def _prepare(self) -> None:
        service = self.config.service
        interval_us = 1e6 / service.stream_hz
        for message_id in (
            mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
            mavlink.MAVLINK_MSG_ID_ATTITUDE,
        ):
            try:
                await self._command(
                    "SET_MESSAGE_INTERVAL",
                    mavlink.MAV_CMD_SET_MESSAGE_INTERVAL,
                    (message_id, interval_us),
                )
            except FlightRefused as error:  # some autopilots stream regardless: go on, but say so
                self._event("stream_rate_refused", level="warning", error=str(error))
        try:
            await self._command(
                "SET_MESSAGE_INTERVAL",
                mavlink.MAV_CMD_SET_MESSAGE_INTERVAL,
                (mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE, 1e6 / 5),
            )
        except FlightRefused:
            pass
        if self.flavour == "ardupilot":
            options = await self._read_param("GUID_OPTIONS")
            if not int(options) & 8:
                raise FlightRefused(
                    f"{self.name}: ArduPilot GUID_OPTIONS = {int(options)} lacks bit 3 (8): "
                    "SET_ATTITUDE_TARGET thrust would be read as a climb rate; set GUID_OPTIONS"
                )
        self._set_phase(Phase.PRESTREAM)
        await self._for_control_time(self.config.flight.prestream_s)
        if self.flavour == "px4":
            await self._command(
                "DO_SET_MODE OFFBOARD",
                mavlink.MAV_CMD_DO_SET_MODE,
                (1, PX4_MAIN_OFFBOARD, 0),
                self._in_our_mode,
            )
        else:
            await self._command(
                "DO_SET_MODE GUIDED_NOGPS",
                mavlink.MAV_CMD_DO_SET_MODE,
                (1, ARDUPILOT_GUIDED_NOGPS, 0),
                self._in_our_mode,
            )
        self.our_mode = self.custom_mode

    async def _arm_and_climb(self, altitude_m: float) -> None:
        await self._command("ARM", mavlink.MAV_CMD_COMPONENT_ARM_DISARM, (1, 0), lambda: self.armed)
        self._armed_confirmed = True
        self.ground_down_m = float(self.sample.position_ned_m[2])
        self.spool_started = self.clock_s
        self._set_phase(Phase.SPOOL_UP)
        await self._for_control_time(self.config.flight.spool_up_s)
        start = self.sample.position_ned_m.copy()
        r0 = self.params.td_r0_m_s2
        self.shaper = Shaper(
            start,
            float(self.attitude[2]),
            float(r0[0]),
            float(r0[2]),
            self.step_s,
            math.radians(self.config.flight.yaw_rate_deg_s),
        )
        self.state = core.initial_state(
            self.params,
            start[None, :],
            specific_thrust_m_s2=self._specific(self._hover_thrust()),
            yaw_rad=float(self.attitude[2]),
        )
        target = start.copy()
        target[2] = self.ground_down_m - altitude_m
        self.shaper.line_to(target, self.config.flight.takeoff_speed_m_s)
        self._set_phase(Phase.FLYING, target=np.round(target, 3).tolist())
        await self._until(  # through a stale hold: the climb resumes after it
            lambda: (
                (self.shaper.idle and self.phase == Phase.FLYING)
                or self.phase not in (Phase.FLYING, Phase.STALE_HOLD)
            ),
            60.0 + altitude_m / self.config.flight.takeoff_speed_m_s,
            "the take-off climb did not finish",
        )
        if self.phase != Phase.FLYING:
            raise FlightRefused(f"{self.name}: take-off ended: {self.ending_reason}")
        self._event("hovering", position=np.round(self.sample.position_ned_m, 3).tolist())

    def check_mission_start(self, mission: Mission) -> None:
        """FlightRefused, with the reason, when ``mission`` cannot start now; else nothing
        (the daemon checks every vehicle before it starts any: all or none)."""
        if self.phase != Phase.FLYING:
            raise FlightRefused(
                f"{self.name}: a mission needs the vehicle in the air (it is "
                f"{self.phase}); take off first"
            )
        if self.mission_active:
            raise FlightRefused(f"{self.name}: a mission is already running; `mission stop` first")
        if self.fence_hold_since is not None:
            raise FlightRefused(f"{self.name}: holding after the geofence; it lands next")
        s = self.config.safety
        try:
            check_mission(
                mission,
                self.shaper.position,
                self.ground_down_m,
                s.geofence_min_ned_m,
                s.geofence_max_ned_m,
                s.ceiling_m,
            )
        except ConfigError as error:
            raise FlightRefused(str(error)) from None

    def start_mission(self, mission: Mission) -> None:
        """Begin a mission from the hover; refuses (FlightRefused) when it cannot be flown."""
        self.check_mission_start(mission)
        self.mission = mission
        self.mission_active = True
        self.shaper.fly(mission.segments)
        self._event("mission_started", source=mission.source, segments=len(mission.segments))

    async def fly_mission(self, mission: Mission) -> None:
        self.start_mission(mission)
        await self._until(
            lambda: self.shaper.idle or not self.mission_active, 86_400.0, "mission did not end"
        )
        if self.mission_active:
            self.mission_active = False
            self._event("mission_done")
        elif self.phase not in (Phase.FLYING,):
            raise FlightRefused(f"{self.name}: mission ended: {self.ending_reason}")

    def stop_mission(self) -> None:
        if not self.airborne:
            raise FlightRefused(f"{self.name}: nothing to stop ({self.phase})")
        was = self.mission_active
        self.mission_active = False
        self.shaper.stop()
        self._event("mission_stopped", was_running=was)

    def _begin_landing(self, **fields) -> None:
        """Brake, then straight down — aiming into the ground, so that it touches."""
        self.shaper.stop()
        self.shaper.descend_to(
            self.ground_down_m + LANDING_BELOW_GROUND_M, self.config.flight.land_speed_m_s
        )
        self.touchdown_since = None
        self._set_phase(Phase.LANDING, **fields)

    async def land(self) -> None:
        """Land with our controller, detect touchdown, disarm; returns on the ground."""
        if self.phase == Phase.STALE_HOLD:
            # no position to land on: the landing begins once it is back (``_resume``), and
            # the autopilot's own landing takes over if it is not (stale_land_s)
            self.mission_active = False
            self.phase_before_stale = Phase.LANDING
        elif self.phase != Phase.FLYING and self.phase != Phase.LANDING:
            raise FlightRefused(f"{self.name}: not flying ({self.phase})")
        if self.phase == Phase.FLYING:
            self.mission_active = False
            self._begin_landing()
        await self.until_landed()

    async def land_within(self, bound_s: float) -> None:
        """Shutdown: land within ``bound_s``; past it, or refused, the autopilot lands it."""
        self._event("shutdown_landing", bound_s=bound_s)
        try:
            await asyncio.wait_for(self.land(), bound_s)
        except (TimeoutError, FlightRefused):
            self._autopilot_land()
            raise

    async def until_landed(self, timeout_s: float = 600.0) -> None:
        await self._until(
            lambda: self.phase not in (Phase.LANDING, Phase.TOUCHDOWN, Phase.STALE_HOLD),
            timeout_s,
            "the landing did not finish",
        )

    async def _disarm_after_landing(self) -> None:
        """On the ground at idle thrust: disarm. The autopilot's own land detector may not
        agree yet ("Disarming denied: not landed"): ask again each second, and take it
        disarming itself (PX4's COM_DISARM_LAND) as the same landing. Refused for
        DISARM_PATIENCE_S: its own landing mode finishes the job. Anything else that ends
        the touchdown (kill, lost link) ends the asking too."""
        give_up_s = self.clock_s + DISARM_PATIENCE_S
        while self.armed and self.phase == Phase.TOUCHDOWN:
            try:
                await self._command(
                    "DISARM", mavlink.MAV_CMD_COMPONENT_ARM_DISARM, (0, 0), lambda: not self.armed
                )
            except FlightRefused as error:
                if not self.armed or self.phase != Phase.TOUCHDOWN:
                    break
                if self.clock_s >= give_up_s:
                    self._event("disarm_failed", level="error", error=str(error))
                    self._autopilot_land()
                    self._finish(
                        Ending.NOT_DISARMED,
                        f"touched down, but disarming was refused for {DISARM_PATIENCE_S:g} s:"
                        " the autopilot's landing mode has it, armed",
                        release=True,
                    )
                    return
                self._event("disarm_refused", level="warning", error=str(error))
                try:
                    await self._for_control_time(1.0)
                except FlightRefused:
                    return  # no control time passes: the link supervision ends the flight
        if not self.armed and self.phase == Phase.TOUCHDOWN:
            self._finish(
                Ending.LANDED if self.ending is None else self.ending,
                self.ending_reason or "touched down and disarmed",
            )

    def _send_disarm(self, force: bool = False) -> None:
        """MAV_CMD_COMPONENT_ARM_DISARM (param2 = 21196 when forced), sent once, now: for
        the paths that cannot wait for an ACK (they resend, or hand the vehicle over)."""
        self.link.send(
            mavlink.MAVLink_command_long_message(
                self.link.target_system,
                self.link.target_component,
                mavlink.MAV_CMD_COMPONENT_ARM_DISARM,
                0,
                0,
                FORCE_DISARM_MAGIC if force else 0,
                0,
                0,
                0,
                0,
                0,
            )
        )

    async def kill(self) -> None:
        """Forced disarm at once (MAV_CMD_COMPONENT_ARM_DISARM, param2 = 21196)."""
        # sent before the flight log is closed (file I/O), then resent until it shows
        self._send_disarm(force=True)
        self._finish(Ending.KILLED, "kill: forced disarm", release=True)
        await self._command(
            "KILL",
            mavlink.MAV_CMD_COMPONENT_ARM_DISARM,
            (0, FORCE_DISARM_MAGIC),
            lambda: not self.armed,
        )
        self._set_phase(Phase.IDLE)

    # --- status ------------------------------------------------------------------------------

    def status(self) -> dict:
        sample = self.sample
        now = time.monotonic()
        return {
            "name": self.name,
            "link": "up" if self.link_up(now) else ("down" if self.heartbeat else "waiting"),
            "connect": self.link.url,
            "autopilot": self.flavour,
            "system_id": self.link.target_system,
            "mode": mode_name(self.flavour, self.custom_mode),
            "armed": self.armed,
            "phase": str(self.phase),
            "landed_state": self.landed_state,
            "position_ned_m": None
            if sample is None
            else np.round(sample.position_ned_m, 3).tolist(),
            "velocity_ned_m_s": None
            if sample is None
            else np.round(sample.velocity_ned_m_s, 3).tolist(),
            "position_age_s": None if sample is None else round(now - sample.arrived, 3),
            "mission": None
            if not self.mission_active or self.mission is None
            else self.mission.source,
            "ending": str(self.ending) if self.ending else None,
            "reason": self.ending_reason or None,
            "loop": {
                "latency_ms": percentiles(self.latencies_ms),
                "period_ms": percentiles(self.periods_ms),
            },
            "counters": {**self.counters, **self.link.counters},
            "flight_log": None if self.flight is None else str(self.flight.directory),
        }


def replace_connect(link_config: VehicleLinkConfig, connect: str | None) -> VehicleLinkConfig:
    return link_config if connect is None else replace(link_config, connect=connect)
