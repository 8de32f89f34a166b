"""One vehicle: the shell that runs its tick, its flight and its supervisor.

Who does what (each below the agent, none calling back up into it):
- ``telemetry.Telemetry``: the vehicle's messages in, a read-only picture out;
- ``autopilots``: each autopilot's dialect — modes, parameters, streams, readiness,
  land detection;
- ``procedures`` over ``commands.Commander``: the steps that talk to the vehicle
  (streams, checks, mode, arming, disarming, the hand-over);
- ``supervisor.supervise``: the safety rules, pure — a ``Situation`` in, actions out;
- ``control.core``: the controller, pure.

The agent owns the flight's state (phase, reference, controller state, ending),
carries out the supervisor's actions and sequences the procedures.

The tick (50 Hz: as each sample arrives, by the process's ``ticker.Ticker``, which
steps the cores of all the vehicles due together; in lockstep when
``clock.TickClock`` says) takes the freshest accepted
position and the measured attitude, steps the pure core with the shaped
reference, and sends SET_ATTITUDE_TARGET. A tick with no fresh sample still runs:
the observer predicts without a correction. A stream at another rate than ours
(PX4 gives ~30 Hz on its offboard link until asked) is not locked to: each sample
is carried to the tick's instant by its own velocity (``_measured_position``).
"""

from __future__ import annotations

import asyncio
import math
import time
from collections import deque
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
import structlog

from . import impostor, procedures
from .autopilots import Dialect, detect, dialect_for
from .clock import VEHICLE_SILENT_S, TickClock
from .commands import Commander, FlightRefused
from .config import Config, VehicleLinkConfig, controller_params, signing_key_path
from .control import core
from .errors import ConfigError
from .flight_report import Recent, percentiles
from .flightlog import FlightLog, flight_directory
from .identify import excitation as exc
from .link import VehicleLink
from .mission import Mission, check_mission
from .reference import Shaper
from .signing import KeyFileError, Signing, TimestampStore, read_key, timestamp_path
from .supervisor import AIRBORNE, NOT_OURS, Action, Do, Ending, Phase, Situation, Watch, supervise
from .telemetry import News, Sample, Telemetry
from .ticker import SENT, Ticker, step_alone

__all__ = ["Ending", "FlightRefused", "Phase", "Sample", "VehicleAgent", "replace_connect"]

log = structlog.get_logger("madrc_offboard")

LANDING_BELOW_GROUND_M = 1.0  # the landing aims this far into the ground: on until touchdown
DISARM_PATIENCE_S = 10.0  # an autopilot's land detector may lag ours: ask again this long
FAILED_TICKS_LAND = 5  # ticks that raise in a row before the autopilot's landing takes over
TIMING_WINDOW = 3000  # ticks kept for the latency / jitter percentiles
STREAMS_SILENT_S = 3.0  # heard, but no position for this long: ask for the streams again …
STREAMS_AGAIN_S = 10.0  # … and then every so often (ArduPilot: none for 41 s after boot)
STREAM_RATE_OFF = 0.1  # the position stream this far off the rate asked: said, once …
STREAM_RATE_SETTLE_S = 3.0  # … measured over the samples this long after it was asked
FLIGHT_RATE_WAIT_S = 2.0  # a take-off's stream rate measured within this, asked twice at most
HOVER_LEARNED_AFTER_S = 5.0  # a flight this long teaches the next take-off its hover thrust
HOLD_BRAKE_M_S2 = 1.0  # a stale hold brakes the vertical velocity it began with at this, blind
# the thrust effectiveness's steady value, the core's κ low-passed: what a stale hold
# holds, and what a gust moves the recent value off
STEADY_HOVER_TAU_S = 5.0
# … and its recent value, over this: what the gust rule holds against the steady one.
# The core's κ tick by tick follows its ESO's disturbance estimate, and that the
# estimate's wander: in PX4 SIH's hover (EKF2 on its GPS) κ swung ±4 % every 2 s or so;
# a position lost at a swing was handed over at once as a gust (the stale scenario: "-6 %
# off its steady value"), and a hold begun at one held a thrust as far off. Over 1 s that
# hover's swings are 2.2 % off at most, a 1.5 s gust of 1.6 m/s² 8 %
# (tests/test_stale_hold.py)
RECENT_HOVER_TAU_S = 1.0
LOOP_FIGURES_EVERY_S = 1.0  # status's latency and period percentiles, refreshed this often
READY = "waiting for the vehicle to be ready"  # a take-off's first step (status: preparing)
# control.csv's numbers, as _log_row formats them (flightlog.CONTROL_FIELDS)
POSITION_FORMAT = "%.5f,%.5f,%.5f"
ESTIMATES_FORMAT = ",".join(["%.5f"] * 24)
NO_ESTIMATES = "," * 23
COMMAND_FORMAT = ",".join(["%.5f"] * 7)
OFFSETS_FORMAT = "%.5f,%.5f,%.5f,%s"


@dataclass
class Identification:
    """The identification flight under way (issue 8): the hover point its box is
    around, the excitation programme being flown (None between programmes: the
    drag pass) and how far it has got. ``segment`` is logged while no programme runs."""

    hover_ned_m: np.ndarray
    box: exc.Box
    segment: str = ""
    programme: exc.Programme | None = None
    progress: exc.Progress = field(default_factory=exc.Progress)
    budget_s: float = math.inf
    # U1/m (m/s², the model's) that holds it at the programme's start: the thrust offsets'
    # base, fixed — κ's estimate moves with the thrust steps themselves
    hover_specific_m_s2: float = 0.0
    aborted: str = ""  # why the box was left: the flight lands
    largest_excursion_m: float = 0.0


def daemon_params(config: Config) -> core.ControllerParams:
    """The controller parameters the daemon flies: the configuration's, without the
    Kalman filter's telemetry beside another estimator (control.csv does not log it)."""
    return replace(controller_params(config), kalman_alongside=False)


class SharedParams:
    """The controller parameters of a fleet: one object for each distinct set, so that the
    ``Ticker`` steps together every vehicle whose parameters are equal (it groups by
    identity — numpy arrays make equality costly). A variant (one vehicle's autopilot
    hover thrust, the guard's conservative gains) is made once per base and change."""

    def __init__(self, base: core.ControllerParams) -> None:
        self.base = base
        self._variants: dict[tuple, tuple] = {}

    def variant(self, params: core.ControllerParams, change: tuple, make):
        key = (id(params), change)
        hit = self._variants.get(key)
        if hit is None or hit[0] is not params:  # the base is held: its id is not reused
            hit = self._variants[key] = (params, make(params))
        return hit[1]


def link_signing(config: Config, link_config: VehicleLinkConfig) -> Signing | None:
    """The vehicle's signing (``security.signing``, ``vehicles[i].signing_key``), or None.

    Our link id on it is the vehicle's index in ``vehicles`` (the specification's "one
    link id per channel": a stream is (link id, system, component), and each vehicle is
    one channel of ours). The key was checked at load; one gone since is bad input.
    """
    path = signing_key_path(link_config)
    if path is None or config.security.signing == "off":
        return None
    names = [v.name for v in config.vehicles]
    index = names.index(link_config.name) if link_config.name in names else 0
    try:
        key = read_key(path)
    except KeyFileError as error:
        raise ConfigError(
            f"vehicles[{index}].signing_key", link_config.signing_key, error.reason
        ) from None
    return Signing(key, config.security.signing, index, TimestampStore(timestamp_path(path)))


class VehicleAgent:
    def __init__(
        self,
        link_config: VehicleLinkConfig,
        config: Config,
        log_root: Path | None,
        ticker: Ticker | None = None,
        shared: SharedParams | None = None,
    ) -> None:
        """``ticker``, ``shared``: a fleet's — the ticker steps together the vehicles whose
        parameters are the same object."""
        self.name = link_config.name
        self.config = config
        self.link_config = link_config
        self.log_root = log_root
        self.shared = shared if shared is not None else SharedParams(daemon_params(config))
        self.params = self.shared.base
        self._params_before_guard: core.ControllerParams | None = None  # the guard's swap
        # the oscillation detector's largest figures this flight: its margin, in meta.json
        self.oscillation_peak = {"reversals": 0, "tilt_rms_deg": 0.0}
        self.step_s = self.params.step_s
        self.telemetry = Telemetry(config.safety.max_speed_m_s, self.step_s)
        self.link = VehicleLink(
            link_config.connect,
            config.service.system_id,
            config.service.component_id,
            link_config.system_id,
            self._on_message,
            link_config.component_id,
            link_signing(config, link_config),
        )
        self._signing_refused_said = 0  # refusals already told in an event
        self.commander = Commander(self.name, self.link, self.telemetry, config.flight, self.step_s)
        self.log = log.bind(vehicle=self.name)
        self.dialect: Dialect | None = (
            None if link_config.autopilot == "auto" else dialect_for(link_config.autopilot)
        )
        self._used_seq = 0
        self._vehicle_clock = config.service.clock == "vehicle"
        self.clock = TickClock(self.step_s)
        # the real-time clock of every vehicle of this process (the daemon's shared one)
        self.ticker = ticker if ticker is not None else Ticker(self.step_s)
        self._fresh = asyncio.Event()
        self.counters: dict[str, int] = {
            "samples_refused": 0,
            "ticks": 0,
            "stale_ticks": 0,
            "attitude_stale_ticks": 0,
            "failed_ticks": 0,
            "setpoints_sent": 0,
            "disarms_refused": 0,
        }
        self._failing_ticks = 0  # in a row
        self._attitude_stale = False
        self._streams_asked_at = -math.inf
        self._streams_hz: float | None = None  # the position stream's rate last asked for
        self._streams_task: asyncio.Task | None = None
        self._streams_requesting = False  # a request's commands under way
        self._streams_asked_again = False
        self._stream_rate_said = False
        self.phase = Phase.IDLE
        self.watch = Watch()
        self.state: core.ControllerState | None = None
        self.shaper: Shaper | None = None
        self.ground_down_m = 0.0
        self.our_mode: int | None = None
        self._armed_confirmed = False
        # MAVLink thrust the take-off starts from: the last flight's, or the autopilot's
        self.hover_thrust: float | None = None
        self.hover_source = "model"
        self.learned_hover_thrust: float | None = None  # the last flight's, at its landing
        self.flight: FlightLog | None = None
        self.last_flight_directory: Path | None = None
        self.flight_started = 0.0
        self.flying_since_s: float | None = None
        self.ending: Ending | None = None
        self.ending_reason = ""
        self.landing_reason = ""  # why the landing under way began, where it was said
        # a take-off accepted and not yet streaming: (altitude_m, its step), for status —
        # the phase is still idle, and under load this lasted 12 s (docs/fleet.md)
        self.preparing: tuple[float, str] | None = None
        self._handover: asyncio.Task | None = None  # the autopilot's landing, being asked
        self.mission: Mission | None = None
        self.mission_active = False
        self.spool_started = 0.0
        self.touchdown_at_s = 0.0
        self.touchdown_thrust = 0.0
        self.phase_before_stale = Phase.FLYING
        # the vertical velocity a stale hold brakes (``_stale_hold_thrust``): the vehicle
        # clock at the hold's start, and the down velocity then (m/s)
        self._hold_entry = (0.0, 0.0)
        # the core's κ low-passed (STEADY_HOVER_TAU_S), from the take-off's prior and again
        # from the end of its climb (the recent value then): what a gust moves the hover
        # thrust off (``Situation.hover_thrust_change``)
        self.steady_effectiveness: float | None = None
        self.recent_effectiveness: float | None = None  # … over RECENT_HOVER_TAU_S
        self.latencies_ms = Recent(TIMING_WINDOW)
        self.periods_ms = Recent(TIMING_WINDOW)
        self.last_tick = None
        self._sent_last_tick = False
        self._loop_cache: tuple[float, dict] = (-math.inf, {})
        self._tasks: list[asyncio.Task] = []
        self._sequence: asyncio.Task | None = None
        self._side_tasks: set[asyncio.Task] = set()
        self._running = False
        self.last_command = (0.0, 0.0, 0.0, 0.0)
        self.events: deque = deque(maxlen=50)
        # Control time: ticks × h. Sequences and staleness count it, not the wall clock,
        # so that a lockstep vehicle (faster than real time) sees the same flight.
        self.clock_s = 0.0
        self.sample_clock_s = -math.inf
        self._waiters: list[tuple[object, asyncio.Future]] = []  # (condition, future): _until
        self._flights = 0  # flights ended: a take-off that sees it change stops
        self.on_tick = None  # the daemon's hook: watchdog and status
        self.identification: Identification | None = None
        self.offsets = exc.NO_OFFSETS  # this tick's excitation (identification flight)

    # --- what the vehicle says, for the daemon and the tests ------------------------------

    @property
    def heartbeat(self):
        return self.telemetry.heartbeat

    @property
    def sample(self) -> Sample | None:
        return self.telemetry.sample

    @property
    def attitude(self) -> np.ndarray:
        return self.telemetry.attitude

    @property
    def armed(self) -> bool:
        return self.telemetry.armed

    @property
    def custom_mode(self) -> int | None:
        return self.telemetry.custom_mode

    @property
    def flavour(self) -> str | None:
        return None if self.dialect is None else self.dialect.name

    def link_up(self, now: float | None = None) -> bool:
        now = time.monotonic() if now is None else now
        return self.telemetry.link_up(now, self.config.safety.link_lost_s)

    @property
    def airborne(self) -> bool:
        return self.phase in AIRBORNE

    def _in_our_mode(self) -> bool:
        return self.dialect is not None and self.dialect.in_our_mode(self.custom_mode)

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
        ]
        if self._vehicle_clock:
            self._tasks.append(asyncio.create_task(self._lockstep_loop(), name=f"{self.name}-tick"))
        else:
            self.ticker.add(self)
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
        if self.phase in NOT_OURS:
            return
        if self.airborne or (self.armed and self.phase == Phase.TOUCHDOWN):
            self._autopilot_land()
        elif self.armed:
            self.commander.send_now(procedures.DISARM)
        self._finish(Ending.FAILED, reason, release=True)

    async def stop(self) -> None:
        if self._handover is not None and not self._handover.done():
            try:  # a landing being handed to the autopilot is let finish asking
                await asyncio.wait_for(self._handover, self.commander.budget_s)
            except (TimeoutError, asyncio.CancelledError):
                pass
        self._running = False
        self.ticker.remove(self)
        tasks = [*self._tasks, self._sequence, *self._side_tasks]
        for task in tasks:
            if task is not None and not task.done():
                task.cancel()
        for task in tasks:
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
            self._wake_waiters()

    def _background(self, coroutine, name: str) -> asyncio.Task:
        task = asyncio.create_task(coroutine, name=f"{self.name}-{name}")
        self._side_tasks.add(task)
        task.add_done_callback(self._side_tasks.discard)
        return task

    # --- telemetry in ----------------------------------------------------------------------

    def _on_message(self, message, arrived: float) -> None:
        news = self.telemetry.on_message(message, arrived)
        if news is News.POSITION:
            if self._vehicle_clock:
                self._fresh.set()
            else:
                self.ticker.sample_arrived(self)
        elif news is News.ATTITUDE:
            if self._vehicle_clock and (
                self.sample is None or self.clock.positions_missing(message.time_boot_ms)
            ):
                self._fresh.set()
        elif news is News.POSITION_REFUSED:
            self.counters["samples_refused"] = refused = self.telemetry.samples_refused
            if refused in (1, 10, 100, 1000):
                self._event(
                    "sample_refused",
                    level="warning",
                    why=self.telemetry.last_refusal,
                    refused=refused,
                )
        elif news is News.IMPOSTOR:
            self.counters["samples_refused"] = self.telemetry.samples_refused
            self._event(
                "second_sender",
                level="error",
                why=self.telemetry.impostor,
                **self._impostor_counters(),
            )
        elif news is News.TEXT:
            self._event("vehicle_says", text=message.text.rstrip("\t"))  # PX4 ends them with a tab
        elif news is News.FIRST_HEARTBEAT:
            self._on_first_heartbeat()

    def _on_first_heartbeat(self) -> None:
        if self.dialect is None:
            self.dialect = detect(self.heartbeat)
        self._event(
            "vehicle_found",
            autopilot=self.flavour,
            system_id=self.link.target_system,
            armed=self.armed,
        )
        self._ask_for_streams(self._idle_stream_hz())
        if self.armed:
            self._set_phase(Phase.FOREIGN, reason="armed before we flew it")
            if self._in_our_mode() and self.config.safety.orphan == "land":
                # left in OFFBOARD / GUIDED_NOGPS by a run of ours that died: PX4's
                # offboard-loss failsafe may land it, ArduPilot's GUID_TIMEOUT only
                # levels and holds — the autopilot's own landing, never our control
                self._event("orphan_landing", level="warning", mode=self.custom_mode)
                self._autopilot_land()
                self.watch = replace(self.watch, handed_over=True)

    def _idle_stream_hz(self) -> float:
        """The position stream's rate while no flight of ours is under way
        (``service.idle_stream_hz``; 0: ``stream_hz``)."""
        service = self.config.service
        return service.idle_stream_hz or service.stream_hz

    def _ask_for_streams(self, hz: float) -> None:
        """As soon as the vehicle is heard: ArduPilot sends nothing but HEARTBEAT on a
        link until that link asks, PX4 too little. In the background, and again if the
        positions never come (``_heartbeat_loop``); at the idle rate when a flight ends."""
        self._cancel_stream_request()
        self._streams_task = self._background(self._request_streams(hz), "streams")

    def _cancel_stream_request(self) -> None:
        """The background request, if one is under way, before another: the ACKs of a
        command are told apart by its id alone, and an idle rate asked last must not land
        after a take-off's (which is then measured, ``_streams_for_flight``)."""
        if self._streams_task is not None and not self._streams_task.done():
            self._streams_task.cancel()

    async def _request_streams(self, hz: float) -> None:
        """The position and attitude streams at ``hz`` (the others at the dialect's own
        rates); a new rate is measured afresh once it is answered — measured from the
        request, the old rate's samples still on their way (a round trip of 60 ms on a
        radio) made three of the first five periods at 50 Hz, read as the idle one."""
        self._streams_asked_at = time.monotonic()
        changed = hz != self._streams_hz
        self._streams_hz = hz
        self._streams_requesting = True
        try:
            refused = await procedures.request_streams(self.commander, self.dialect, hz)
        finally:
            self._streams_requesting = False
        if changed:
            self.telemetry.measure_rate_afresh()
            self._stream_rate_said = False
        for message_id, why in refused.items():  # some stream regardless: go on, say so
            self._event("stream_rate_refused", level="warning", message_id=message_id, error=why)

    def _idle_rate_again(self) -> None:
        """No flight of ours is under way any more: the idle rate, if one is set (not while
        the agent stops: its link is closing)."""
        if (
            self._running
            and self.dialect is not None
            and self._streams_hz != self._idle_stream_hz()
        ):
            self._ask_for_streams(self._idle_stream_hz())

    async def _streams_for_flight(self, generation: int) -> None:
        """``service.idle_stream_hz`` set: the flight's rate, asked as the take-off began
        (``_prepare``), measured before the pre-stream — asked and not answered (refused,
        lost, an ACK of the idle request taken for it), the position would come at the
        idle rate in flight. Measured after the vehicle is ready and has a position:
        ArduCopter sends no LOCAL_POSITION_NED before its EKF has GPS, and a take-off
        asked then was refused for "no measured rate". Asked again once; then the
        take-off is refused with the rate it comes at."""
        stream_hz = self.config.service.stream_hz
        if self._streams_task is not None and not self._streams_task.done():
            await asyncio.wait({self._streams_task})  # its commands' answers, or its end
            self._still_ours(generation)
        for attempt in range(2):
            if attempt or self._streams_hz != stream_hz:
                self._cancel_stream_request()
                await self._request_streams(stream_hz)
                self._still_ours(generation)
            try:
                await self._until(lambda: self._streaming_at(stream_hz), FLIGHT_RATE_WAIT_S, "")
                return
            except FlightRefused:
                self._still_ours(generation)
        rate = self.telemetry.stream_hz
        raise FlightRefused(
            f"{self.name}: the position stream did not come to service.stream_hz "
            f"{stream_hz:g} Hz for the flight (it comes at "
            f"{'no measured rate' if rate is None else f'{rate:.1f} Hz'}; asked twice)"
        )

    # --- the loops -------------------------------------------------------------------------

    async def _heartbeat_loop(self) -> None:
        while self._running:
            self.link.heartbeat()
            self._tell_signing_refusals()
            now = time.monotonic()
            sample = self.sample
            silent = sample is None or now - sample.arrived > STREAMS_SILENT_S
            again_s = STREAMS_AGAIN_S if self._streams_asked_again else STREAMS_SILENT_S
            if (
                self.dialect is not None
                and self.link_up(now)
                and silent
                and not self._streams_requesting  # one request at a time (a take-off's)
                and now - self._streams_asked_at > again_s
            ):
                if not self._streams_asked_again:  # said once a silence, not each time
                    self._event("streams_again", level="warning")
                self._streams_asked_again = True
                self._ask_for_streams(self._streams_hz or self._idle_stream_hz())
            elif not silent:
                self._streams_asked_again = False
            self._check_stream_rate()
            await asyncio.sleep(1.0)

    def _tell_signing_refusals(self) -> None:
        """An event (the log, status's events) for each second with refused frames: the
        counts so far by reason and kind — once a second, however many arrive."""
        signing = self.link.signing
        if signing is None or signing.refused_total() == self._signing_refused_said:
            return
        self._signing_refused_said = signing.refused_total()
        self._event("signing_refused", level="warning", refused=signing.status()["refused"])

    def _streaming_at(self, hz: float) -> bool:
        """The position stream is measured within STREAM_RATE_OFF of ``hz``."""
        rate = self.telemetry.stream_hz
        return rate is not None and abs(rate - hz) <= STREAM_RATE_OFF * hz

    def _check_stream_rate(self) -> None:
        rate = self.telemetry.stream_hz
        asked = self._streams_hz
        if (
            rate is None
            or asked is None
            or self._stream_rate_said
            or time.monotonic() - self._streams_asked_at < STREAM_RATE_SETTLE_S
            or self._streaming_at(asked)
        ):
            return
        self._stream_rate_said = True
        self._event("stream_rate", level="warning", asked_hz=asked, measured_hz=round(rate, 1))

    async def _lockstep_loop(self) -> None:
        """``clock: vehicle``: the ticks the vehicle's time stamps say are due, each as
        its sample arrives (the real-time clock is the process's ``Ticker``)."""
        while self._running:
            try:
                await asyncio.wait_for(self._fresh.wait(), VEHICLE_SILENT_S)
            except TimeoutError:
                pass
            self._fresh.clear()
            silent_s = time.monotonic() - (self.last_tick or 0.0)
            due = self.clock.vehicle_ticks_due(self.telemetry, self._used_seq, silent_s)
            if due is None:  # the vehicle is silent: watch it, but its time stands still
                self._supervise(time.monotonic())
                self._wake_waiters()
                continue
            for index, use_sample in enumerate(due):  # only the present one is sent
                self._guarded_tick(use_sample, send=index == len(due) - 1)

    def _guarded_tick(self, use_sample: bool, send: bool = True) -> None:
        """One tick on its own: its core step taken alone (the ``Ticker`` batches them)."""
        steps = self.tick_steps(use_sample, send)
        try:
            call = next(steps)
            if call is not SENT:
                steps.send(step_alone(call))
            next(steps)  # the rest, after the setpoint went out
        except StopIteration:
            pass
        except Exception as error:
            self.tick_failed(error)
            return
        self.tick_done()

    def tick_failed(self, error: Exception) -> None:
        """A tick that raised is a bug of ours: the loop outlives it, but it is not a
        healthy tick (no watchdog ping), it is said once, and FAILED_TICKS_LAND of them
        in a row hand the vehicle to its autopilot (no setpoints are going out)."""
        self._wake_waiters()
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

    def tick_done(self) -> None:
        self._wake_waiters()
        if self._failing_ticks:
            self._event("tick_recovered", failed_in_a_row=self._failing_ticks)
            self._failing_ticks = 0

    def tick_steps(self, use_sample: bool = True, send: bool = True):
        """One control period, as a generator: it yields the arguments of its
        ``core.step`` (when the phase flies the core) and takes back what the step
        returned, so that a ``Ticker`` can step many vehicles' cores in one call; then,
        with the setpoint sent, it yields SENT before its log row (the ``Ticker`` sends
        a batch's setpoints before it writes their rows).
        ``send=False``: a period that has already passed on the vehicle (clock: vehicle,
        catching up) — the core steps, but nothing is sent, and the predictor remembers
        the command the vehicle really flew then, the last one."""
        now = time.monotonic()
        self.counters["ticks"] += 1
        self.clock_s += self.step_s
        if send:
            # the period between setpoints: from the last tick that sent one (a vehicle on
            # the ground is ticked at 10 Hz with nothing sent — not a 100 ms period)
            if self.last_tick is not None and self._sent_last_tick:
                self.periods_ms.append(1000.0 * (now - self.last_tick))
            self.last_tick = now
            self._sent_last_tick = False
        sample = self.sample
        fresh = use_sample and sample is not None and sample.seq != self._used_seq
        if fresh:
            self._used_seq = sample.seq
            self.sample_clock_s = self.clock_s
        self._supervise(now)
        self._watch_identification()
        command = yield from self._setpoint(now, fresh)
        if command is None:  # nothing is ours to send: a healthy tick all the same
            self._ticked()
            return
        roll, pitch, yaw, thrust, estimates, quaternion = command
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
                self._log_row(now, fresh, sample, roll, pitch, yaw, thrust, estimates, None)
            self._ticked()
            return
        if quaternion is None:  # not the core's command: a phase of the take-off or landing
            quaternion = core.quaternion_from_euler(np.array(roll), np.array(pitch), np.array(yaw))
        boot_ms = sample.boot_ms if sample is not None else 0
        self.link.attitude_target(boot_ms, quaternion, thrust)
        self._sent_last_tick = True
        self.counters["setpoints_sent"] += 1
        sent = time.monotonic()
        latency = 1000.0 * (sent - sample.arrived) if fresh else None
        if latency is not None:
            self.latencies_ms.append(latency)
        self.last_command = (roll, pitch, yaw, thrust)
        self._ticked()
        if self.flight is not None:
            # the setpoint is out: the log row waits for the others' (a batch's vehicles
            # are answered before any row of theirs is formatted, 25 µs each)
            yield SENT
            self._log_row(now, fresh, sample, roll, pitch, yaw, thrust, estimates, latency)

    def _wake_waiters(self) -> None:
        """The sequences waiting for a condition of the flight (``_until``) that now holds
        go on, after this tick: control time, not the wall clock, paces them."""
        waiting = []
        for condition, future in self._waiters:
            if future.done():
                continue
            try:
                holds = condition()
            except Exception as error:  # the waiter's bug, raised in the waiter, not the loop
                future.set_exception(error)
                continue
            if holds:
                future.set_result(None)
            else:
                waiting.append((condition, future))
        self._waiters = waiting

    def _ticked(self) -> None:
        """The tick did its work (the setpoint went out): the daemon's watchdog may hear."""
        if self.on_tick is not None:
            self.on_tick(self)

    def _measured_attitude(self) -> np.ndarray:
        """ATTITUDE as measured, or NaN — the core's model carries on — once it is older,
        in vehicle time, than safety.attitude_stale_s behind the position it goes with (a
        refused stream rate is tolerated: positions may come while attitudes stop)."""
        sample = self.sample
        attitude_boot_ms = self.telemetry.attitude_boot_ms
        if attitude_boot_ms is None or sample is None:
            return np.full(3, math.nan)
        age_s = (sample.boot_ms - attitude_boot_ms) / 1000.0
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

    def _measured_position(self, now: float) -> np.ndarray:
        """The position at this tick's instant: the sample carried forward by its own
        velocity over its age. A stream not locked to our clock (30 Hz against 50 Hz)
        is used 0–20 ms after it was measured; uncorrected, that age enters the ESO as
        a position error that comes and goes with the beat of the two rates. Lockstep:
        the tick is the sample's instant."""
        sample = self.sample
        if self._vehicle_clock:
            return sample.position_ned_m
        age_s = min(max(now - sample.arrived, 0.0), self.step_s)
        return sample.position_ned_m + sample.velocity_ned_m_s * age_s

    # --- what to send ------------------------------------------------------------------------

    def _hover_thrust(self) -> float:
        """MAVLink thrust that holds the vehicle, as the controller now believes it: the
        core's once it flies; before, the last flight's or the autopilot's."""
        if self.state is None and self.hover_thrust is not None:
            return self.hover_thrust
        return float(core.hover_thrust(self.params, self.state)[0])

    def _specific(self, thrust: float) -> float:
        return float(self.params.thrust_model.specific_thrust(np.array(thrust)))

    def _initial_state(self, position: np.ndarray, thrust: float, yaw: float):
        state = core.initial_state(
            self.params,
            position[None, :],
            specific_thrust_m_s2=self._specific(thrust),
            yaw_rad=yaw,
        )
        if self.hover_thrust is not None:
            state = core.with_hover_thrust(self.params, state, np.array([self.hover_thrust]))
        return state

    def _setpoint(self, now: float, fresh: bool):
        """(roll, pitch, yaw, thrust, the core's estimates or None, quaternion or None) for
        this tick, or None to send nothing; a generator (``tick_steps``), yielding its core
        step's arguments and taking back its next state and floats (``step_alone``)."""
        phase = self.phase
        yaw = self.shaper.yaw if self.shaper is not None else float(self.attitude[2])
        if phase in NOT_OURS:
            return None
        if phase == Phase.PRESTREAM:
            # idle: PX4 reads a thrust over 0.09 on the ground as a take-off ("Takeoff
            # detected" at arming), and its EKF's height then drifted 26 cm before lift-off
            return 0.0, 0.0, yaw, self.dialect.idle_thrust, None, None
        if phase == Phase.TOUCHDOWN:
            # down to the autopilot's idle, gently: its land detector wants it there
            share = min(
                (self.clock_s - self.touchdown_at_s) / max(self.config.flight.idle_ramp_s, 1e-6),
                1.0,
            )
            idle = self.dialect.idle_thrust
            return (
                0.0,
                0.0,
                yaw,
                self.touchdown_thrust + share * (idle - self.touchdown_thrust),
                None,
                None,
            )
        if phase == Phase.SPOOL_UP:
            # idle while the motors are still starting, then the ramp to hover
            elapsed = self.clock_s - self.spool_started - self.dialect.motor_start_s
            share = min(max(elapsed, 0.0) / max(self.config.flight.spool_up_s, 1e-6), 1.0)
            idle = self.dialect.idle_thrust
            thrust = idle + share * (self._hover_thrust() - idle)
            return 0.0, 0.0, yaw, thrust, None, None
        # flying: the core, with the shaped reference — frozen while the position is stale
        shaped = self.shaper.held() if phase == Phase.STALE_HOLD else self.shaper.step()
        position = self._measured_position(now) if self.sample is not None else self.state.z1[0]
        measurement = core.Measurement(
            position[None, :], np.array([fresh]), self._measured_attitude()[None, :]
        )
        reference = core.Reference(
            shaped.position_ned_m[None, :],
            np.array([shaped.yaw_rad]),
            shaped.velocity_ned_m_s[None, :],
            shaped.accel_ned_m_s2[None, :],
        )
        offsets = self.offsets
        excitation = (
            None
            if offsets is exc.NO_OFFSETS or phase != Phase.FLYING
            else core.Excitation(
                np.array([offsets.roll_rad]),
                np.array([offsets.pitch_rad]),
                np.array([offsets.specific_thrust_m_s2]),
            )
        )
        self.state, floats = yield (
            self.params,
            self.state,
            reference,
            measurement,
            excitation,
        )
        estimates = floats[8:]
        if phase == Phase.STALE_HOLD:
            thrust = self._stale_hold_thrust()
            self.state = core.record_sent(
                self.state,
                np.zeros(1),
                np.zeros(1),
                np.array([shaped.yaw_rad]),
                np.array([self._specific(thrust)]),
            )
            return 0.0, 0.0, shaped.yaw_rad, thrust, estimates, None
        if fresh and self.steady_effectiveness is not None:
            self._learn_hover(float(self.state.thrust_effectiveness[0]))
        return (*floats[:4], estimates, floats[4:8])

    def _learn_hover(self, effectiveness: float) -> None:
        """A fresh tick's κ into its steady and recent values (STEADY_HOVER_TAU_S,
        RECENT_HOVER_TAU_S low-passes)."""
        if not math.isfinite(effectiveness):
            return
        steady, recent = self.steady_effectiveness, self.recent_effectiveness
        self.steady_effectiveness = steady + (effectiveness - steady) * min(
            self.step_s / STEADY_HOVER_TAU_S, 1.0
        )
        self.recent_effectiveness = recent + (effectiveness - recent) * min(
            self.step_s / RECENT_HOVER_TAU_S, 1.0
        )

    def _held_hover_thrust(self) -> float:
        """MAVLink thrust that holds the vehicle at its steady κ (STEADY_HOVER_TAU_S): a
        blind hold's, not one tick's noise; the core's own before a take-off."""
        steady = self.steady_effectiveness
        if steady is None or not steady > 0.0:
            return self._hover_thrust()
        return float(self.params.thrust_model.hover_thrust(np.array([steady]))[0])

    def _stale_hold_thrust(self) -> float:
        """MAVLink thrust of a stale hold: the hover thrust the core has learnt (at its
        steady κ, ``_held_hover_thrust``), less or more HOLD_BRAKE_M_S2 until the vertical
        velocity the hold began with (the ESO's) is braked, by the model alone. Held at
        hover alone, a position lost in the take-off's climb went on climbing at its 0.5
        m/s for the whole hold (the soak, seed 1: 1.5 m in 1.8 s blind);
        tests/test_stale_hold.py."""
        started_s, down_m_s = self._hold_entry
        specific = self._specific(self._held_hover_thrust())
        unbraked_m_s = abs(down_m_s) - HOLD_BRAKE_M_S2 * (self.clock_s - started_s)
        if unbraked_m_s > 0.0:
            # climbing (down < 0): less thrust, the down acceleration grows by the brake's;
            # the last tick brakes what is left (a whole tick's brake of 0.02 m/s, held
            # for the 2 s of a hold, is 4 cm: ArduCopter SITL's stale scenario)
            brake = min(HOLD_BRAKE_M_S2, unbraked_m_s / self.step_s)
            specific += math.copysign(brake, down_m_s)
        return float(self.params.thrust_model.mavlink_thrust(np.array(specific)))

    def _log_row(self, now, fresh, sample, roll, pitch, yaw, thrust, estimates, latency) -> None:
        """control.csv's row for this tick (``flightlog.CONTROL_FIELDS``), formatted in
        a few calls: it is written for every vehicle every tick."""
        phase = self.phase
        head = (
            f"{now - self.flight_started:.4f},{sample.boot_ms / 1000.0:.3f},{phase},{int(fresh)},"
            + POSITION_FORMAT % tuple(sample.position_ned_m.tolist())
            if sample
            else f"{now - self.flight_started:.4f},,{phase},{int(fresh)},,,"
        )
        if estimates is not None and self.shaper is not None:
            middle = ESTIMATES_FORMAT % (*self.shaper.raw_target.tolist(), *estimates)
        else:
            middle = NO_ESTIMATES
        offsets = self.offsets if phase == Phase.FLYING else exc.NO_OFFSETS
        identification = self.identification
        segment = offsets.segment or (identification.segment if identification else "")
        tail = COMMAND_FORMAT % (roll, pitch, yaw, thrust, *self.attitude.tolist())
        timing = (
            f"{latency:.3f}," if latency is not None else ",",
            f"{self.periods_ms.last:.3f}," if self.periods_ms.last is not None else ",",
        )
        excitation = OFFSETS_FORMAT % (
            offsets.roll_rad,
            offsets.pitch_rad,
            offsets.specific_thrust_m_s2,
            segment if phase == Phase.FLYING else "",
        )
        self.flight.line(f"{head},{middle},{tail},{timing[0]}{timing[1]}{excitation}")

    # --- the identification flight (issue 8) ---------------------------------------------------

    def begin_identification(self, box: exc.Box) -> None:
        """The box is kept around the hover point from now on (``_watch_identification``)."""
        if self.phase != Phase.FLYING or self.mission_active:
            raise FlightRefused(
                f"{self.name}: identification needs the vehicle hovering (it is {self.phase})"
            )
        self.identification = Identification(self.shaper.position.copy(), box)
        self._event(
            "identification_started",
            hover=np.round(self.identification.hover_ned_m, 3).tolist(),
            box_m=2 * box.abort_m,
        )

    def end_identification(self) -> Identification | None:
        identification, self.identification = self.identification, None
        self.offsets = exc.NO_OFFSETS
        return identification

    async def excite(self, programme: exc.Programme, budget_s: float = math.inf) -> exc.Progress:
        """Fly ``programme`` on top of the loop from the hover; returns its progress at
        the end (DONE, or ABORT: the vehicle left the box and is landing)."""
        identification = self.identification
        if identification is None or identification.aborted:
            raise FlightRefused(f"{self.name}: no identification under way")
        identification.programme = programme
        identification.progress = exc.Progress()
        identification.budget_s = budget_s
        identification.hover_specific_m_s2 = self._specific(self._hover_thrust())
        self._event("excitation_started", duration_s=round(programme.duration_s, 2))
        await self._until(
            lambda: (
                identification.progress.verdict != exc.RUNNING
                or self.phase not in (Phase.FLYING, Phase.STALE_HOLD)
            ),
            10.0 * budget_s + 60.0 if math.isfinite(budget_s) else 86_400.0,
            "the excitation did not end",
        )
        identification.programme = None
        self.offsets = exc.NO_OFFSETS
        progress = identification.progress
        self._event(
            "excitation_ended",
            verdict=progress.verdict,
            reason=progress.reason,
            pauses=progress.pauses,
            largest_excursion_m=round(progress.largest_excursion_m, 3),
        )
        return progress

    def _watch_identification(self) -> None:
        """Each tick while identifying, in FLYING: the box around the hover point, and the
        programme's offsets for this tick (``excitation.advance``). Beyond the box the
        identification is abandoned and the vehicle lands, with the reason."""
        identification = self.identification
        self.offsets = exc.NO_OFFSETS
        if identification is None or identification.aborted or self.phase != Phase.FLYING:
            return
        if self.sample is None:
            return
        if self.guard_holding or self.watch.fence_hold_since_s is not None:
            # a hold of the supervisor's (rule 6 or 7) lands the vehicle: no more offsets
            why = "the oscillation guard" if self.guard_holding else "the geofence"
            identification.aborted = f"{why} stopped the identification"
            self._event("identification_aborted", level="warning", reason=identification.aborted)
            return
        excursion = exc.excursion_m(self.sample.position_ned_m, identification.hover_ned_m)
        identification.largest_excursion_m = max(identification.largest_excursion_m, excursion)
        programme = identification.programme
        if programme is not None:
            identification.progress, self.offsets = exc.advance(
                programme,
                identification.box,
                identification.progress,
                self.step_s,
                excursion,
                identification.hover_specific_m_s2,
                identification.budget_s,
            )
            if identification.progress.verdict == exc.ABORT:
                self._abort_identification(identification.progress.reason)
        elif excursion > identification.box.abort_m:
            box = 2 * identification.box.abort_m
            self._abort_identification(
                f"left the {box:g} m box around the hover point by {excursion:.2f} m"
            )

    def _abort_identification(self, reason: str) -> None:
        self.identification.aborted = reason
        self.offsets = exc.NO_OFFSETS
        self._event("identification_aborted", level="warning", reason=reason)
        self.mission_active = False
        self._begin_landing(reason=f"identification aborted: {reason}")

    # --- supervision: the pure rules, carried out here -----------------------------------------

    def _situation(self, now: float) -> Situation:
        sample = self.sample
        shaper = self.shaper
        return Situation(
            clock_s=self.clock_s,
            phase=self.phase,
            link_up=self.link_up(now),
            armed=self.armed,
            armed_confirmed=self._armed_confirmed,
            custom_mode=self.custom_mode,
            our_mode=self.our_mode,
            position_age_s=self.clock_s - self.sample_clock_s,
            position_ned_m=None if sample is None else sample.position_ned_m,
            velocity_ned_m_s=None if sample is None else sample.velocity_ned_m_s,
            landed_state=self.telemetry.landed_state,
            reference_position_ned_m=None if shaper is None else shaper.position,
            reference_idle=shaper is None or shaper.idle,
            ground_down_m=self.ground_down_m,
            impostor=self.telemetry.impostor,
            command_tilt_rad=(self.last_command[0], self.last_command[1])
            if self.phase == Phase.FLYING and self.state is not None
            else None,
            in_our_mode=self._in_our_mode(),
            hover_thrust_change=(
                self._hover_thrust_change()
                if self.clock_s - self.sample_clock_s > self.config.safety.stale_position_s
                else 0.0  # asked of a stale position only
            ),
        )

    def _hover_thrust_change(self) -> float:
        """The core's recent hover thrust (the modelled U1/m, g/κ, over
        RECENT_HOVER_TAU_S) off its steady value, a fraction of it: 0 before a take-off."""
        steady, recent = self.steady_effectiveness, self.recent_effectiveness
        if steady is None or recent is None or not recent > 0.0:
            return 0.0
        change = steady / recent - 1.0
        return change if math.isfinite(change) else 0.0

    def _supervise(self, now: float) -> None:
        situation = self._situation(now)
        if self.airborne and situation.position_age_s > self.config.safety.stale_position_s:
            self.counters["stale_ticks"] += 1
        self.watch, actions = supervise(
            situation, self.watch, self.config.safety, self.config.flight
        )
        seen = self.watch.oscillation
        if seen.clock_s is not None:
            peak = self.oscillation_peak
            peak["reversals"] = max(peak["reversals"], seen.reversal_count())
            peak["tilt_rms_deg"] = max(peak["tilt_rms_deg"], math.degrees(seen.tilt_rms_rad))
        for action in actions:
            self._carry_out(action)

    def _carry_out(self, action: Action) -> None:
        do = action.do
        if do == Do.BECOME_IDLE:
            self._set_phase(Phase.IDLE, reason=action.reason)
        elif do == Do.FINISH:
            self._finish(action.ending, action.reason, release=action.release)
        elif do == Do.HAND_OVER:
            self._autopilot_land()
        elif do == Do.ORPHAN_LANDING:
            if self._handover is None or self._handover.done():
                self._event(
                    "orphan_landing", level="warning", mode=self.custom_mode, why=action.reason
                )
                self._autopilot_land()
        elif do == Do.STALE_HOLD:
            self.phase_before_stale = self.phase
            down_m_s = float(self.state.z2[0, 2]) if self.state is not None else 0.0
            self._hold_entry = (self.clock_s, down_m_s if math.isfinite(down_m_s) else 0.0)
            self._set_phase(Phase.STALE_HOLD, level="warning", **action.fields)
        elif do == Do.RESUME:
            self._resume(self.sample)
        elif do == Do.GEOFENCE_HOLD:
            self.ending, self.ending_reason = action.ending, action.reason
            self._event("geofence", level="warning", **action.fields)
            self.mission_active = False
            self.shaper.stop()
        elif do == Do.OSCILLATION_HOLD:
            self._oscillation_hold(action)
        elif do == Do.BEGIN_LANDING:
            self._begin_landing()
        elif do == Do.TOUCHDOWN:
            self._touchdown()

    def _oscillation_hold(self, action: Action) -> None:
        """The guard tripped: the mission stops, the reference brakes and holds where it
        stops, and the rest of this flight — the hold, then the landing the supervisor
        begins after safety.oscillation_hold_s — is flown on ``core.conservative``'s
        slowed horizontal gains. Only gains change: the state arrays keep their shapes,
        so the observers carry on where they are. The first cause of a flight's end
        stays its ending (a geofence hold that came first)."""
        if self.ending is None:
            self.ending, self.ending_reason = action.ending, action.reason
        was = self.mission_active
        self.mission_active = False
        # the brake, the hold and the landing are shaped with the conservative TD bound too
        self.shaper.r0[:2] = np.minimum(self.shaper.r0[:2], core.CONSERVATIVE_R0_M_S2)
        self.shaper.stop()
        if self._params_before_guard is None:
            self._params_before_guard = self.params
        self.params = self.shared.variant(self.params, ("conservative",), core.conservative)
        self._event(
            "oscillation",
            level="warning",
            mission_stopped=was,
            hold_s=self.config.safety.oscillation_hold_s,
            kp=np.round(self.params.kp, 3).tolist(),
            kv=np.round(self.params.kv, 3).tolist(),
            r0_m_s2=np.round(self.shaper.r0, 3).tolist(),
            **action.fields,
        )

    @property
    def guard_holding(self) -> bool:
        """The oscillation guard's hold is on: the supervisor lands the vehicle next."""
        return self.phase == Phase.FLYING and self.watch.oscillation_hold_since_s is not None

    async def _land_after_guard(self, what: str) -> None:
        """A sequence (take-off, mission) that the guard ended: wait for the guard's own
        hold and landing to finish, then stop that sequence with the reason."""
        await self.land()
        raise FlightRefused(f"{self.name}: {what} ended: {self.ending_reason}")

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

    def _touchdown(self) -> None:
        """On the ground: thrust down to the autopilot's idle, then disarm once its land
        detector agrees."""
        self.touchdown_at_s = self.clock_s
        self.touchdown_thrust = self.last_command[3]
        self._set_phase(Phase.TOUCHDOWN)
        if self._sequence is None or self._sequence.done():
            self._sequence = asyncio.create_task(
                self._disarm_after_touchdown(), name=f"{self.name}-disarm"
            )

    def _autopilot_land(self) -> None:
        """Hand the vehicle to the autopilot's own landing (it has its own estimator), in
        the background, resent until the heartbeat shows it out of our mode."""
        if self.dialect is None:
            return

        async def hand_over() -> None:
            try:
                await procedures.hand_over(self.commander, self.dialect, self.telemetry)
            except FlightRefused as error:
                self._event("autopilot_land_failed", level="error", error=str(error))
                # not landing: while it is armed in our mode, the orphan rule asks again
                self.watch = replace(self.watch, handed_over=False)

        if self._handover is None or self._handover.done():
            self._handover = asyncio.create_task(hand_over(), name=f"{self.name}-hand-over")

    def _finish(
        self, ending: Ending, reason: str, release: bool = False, ticks_first: bool = True
    ) -> None:
        """``ticks_first=False`` after a disarm just sent (a kill, a refused take-off):
        this vehicle's own tick must not send it a setpoint after that."""
        if self.phase in (Phase.IDLE, Phase.RELEASED) and self.flight is None and self.ending:
            return  # finished already
        if ticks_first:
            # a fleet's flights end together, each closing its log (~1 ms): the ticks due
            # meanwhile go first, on the state before this end (Ticker.run_due; from
            # within a tick it runs nothing)
            self.ticker.run_due()
        if self.ending is None or ending in (
            Ending.KILLED,
            Ending.LINK_LOST,
            Ending.PILOT_TOOK_OVER,
            Ending.POSITION_LOST,
            Ending.SPOOFED,
            Ending.DISARMED,
            Ending.FAILED,
            Ending.NOT_DISARMED,  # still armed outweighs why it landed (exit 11, not 13 or 5)
        ):
            if self.ending is not None and self.ending_reason and ending == Ending.NOT_DISARMED:
                reason = f"{self.ending_reason}; {reason}"
            self.ending = ending
            self.ending_reason = reason
        self.mission_active = False
        sequence = self._sequence
        if sequence is not None and not sequence.done() and sequence is not asyncio.current_task():
            sequence.cancel()  # a disarm after touchdown: whatever ended the flight has it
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
        # a landing already asked of the autopilot (a hand-over, a failure) or a kill's
        # disarm on its way is not asked again by the orphan rule (supervisor rule 1)
        handing_over = self._handover is not None and not self._handover.done()
        self.watch = Watch(handed_over=handing_over or ending == Ending.KILLED)
        self.flying_since_s = None
        if self._params_before_guard is not None:  # the next flight flies the configured gains
            self.params, self._params_before_guard = self._params_before_guard, None
        self._flights += 1
        self._idle_rate_again()
        self._wake_waiters()  # a sequence waiting on this flight sees it end, ticks or not

    # --- flights ---------------------------------------------------------------------------------

    def _require_link(self) -> None:
        if self.heartbeat is None or not self.link_up():
            raise FlightRefused(f"{self.name}: no vehicle heard on {self.link.url}")

    def _has_position(self) -> bool:
        return self.sample is not None and time.monotonic() - self.sample.arrived <= 2.0

    async def _until(self, condition, timeout_s: float, what: str) -> None:
        """Wait until ``condition()`` holds, checked after each tick (and while the vehicle
        is silent), so that a lockstep flight waits the same control time however fast it
        runs; FlightRefused(``what``) after ``timeout_s`` of wall time."""
        if condition():
            return
        future = asyncio.get_running_loop().create_future()
        self._waiters.append((condition, future))
        try:
            await asyncio.wait_for(future, timeout_s)
        except TimeoutError:
            raise FlightRefused(f"{self.name}: {what}") from None

    async def _for_control_time(self, seconds: float) -> None:
        """Wait ``seconds`` of control time (ticks × h) — wall time in real time, less in
        lockstep — but never more than a generous wall bound (a stalled link)."""
        end = self.clock_s + seconds - 1e-9
        await self._until(
            lambda: self.clock_s >= end, 10.0 * seconds + 30.0, "the control loop stalled"
        )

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
                counters={**self.counters, **self.link.counters, **self._impostor_counters()},
                signing=None if self.link.signing is None else self.link.signing.status(),
                latency_ms=percentiles(self.latencies_ms),
                period_ms=percentiles(self.periods_ms),
                oscillation_peak={
                    "reversals": self.oscillation_peak["reversals"],
                    "tilt_rms_deg": round(self.oscillation_peak["tilt_rms_deg"], 2),
                },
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
        if self.preparing is not None:
            raise FlightRefused(f"{self.name}: already taking off ({self._preparing_text()})")
        if not 0.0 < altitude_m <= self.config.safety.ceiling_m:
            raise FlightRefused(
                f"{self.name}: take-off altitude {altitude_m} m must be in "
                f"(0, {self.config.safety.ceiling_m}] (safety.ceiling_m)"
            )
        self._require_link()
        if self.telemetry.impostor is not None:
            raise FlightRefused(
                f"{self.name}: {self.telemetry.impostor}; no take-off until "
                f"{impostor.CLEAR_S:g} s without a sign of it (or sign the link: README, Signing)"
            )
        if self.armed:
            raise FlightRefused(f"{self.name}: already armed by someone else")
        if self.sample is not None:
            self._check_hover_point(altitude_m)

    def _check_hover_point(self, altitude_m: float) -> None:
        safety = self.config.safety
        hover = self.sample.position_ned_m.copy()
        hover[2] -= altitude_m
        if not np.all((safety.geofence_min_ned_m <= hover) & (hover <= safety.geofence_max_ned_m)):
            raise FlightRefused(
                f"{self.name}: the hover point {np.round(hover, 2).tolist()} is outside the "
                f"geofence {list(safety.geofence_min_ned_m)}..{list(safety.geofence_max_ned_m)}"
            )

    async def takeoff(self, altitude_m: float) -> None:
        """Ready, pre-stream, mode, arm, spool up and climb to ``altitude_m``; returns
        hovering."""
        self.check_takeoff(altitude_m)
        self.ticker.run_due()  # a fleet's take-offs come together, each opening its log
        self.ending, self.ending_reason = None, ""
        self.watch = Watch()
        self.oscillation_peak = {"reversals": 0, "tilt_rms_deg": 0.0}
        self.state = None  # until the climb: the hover thrust is the known one, not a core's
        self.shaper = None  # the last flight's heading is not this one's
        self._start_flight_log(f"takeoff to {altitude_m} m")
        generation = self._flights
        self.preparing = (altitude_m, READY)  # before any wait: a second take-off is refused
        try:
            try:
                await self._prepare(altitude_m, generation)
            finally:
                self.preparing = None
            await self._arm_and_climb(altitude_m, generation)
        except (FlightRefused, asyncio.CancelledError) as error:
            if self.phase in (Phase.PRESTREAM, Phase.SPOOL_UP):
                if self.armed:  # never leave it armed on the ground after a refusal
                    self.commander.send_now(procedures.DISARM)
                self._finish(Ending.REFUSED, str(error) or "cancelled", ticks_first=False)
            elif self.phase == Phase.IDLE and self.ending is None:
                self.ending, self.ending_reason = Ending.REFUSED, str(error) or "cancelled"
                self._end_flight_log()
                self._idle_rate_again()
            raise
        except Exception as error:  # a bug of ours mid-take-off: the autopilot has it
            self._event("takeoff_failed", level="critical", error=repr(error))
            self.fail(f"take-off failed: {error!r}")
            raise FlightRefused(f"{self.name}: take-off failed: {error!r}") from error

    def _still_ours(self, generation: int) -> None:
        """After each wait of the take-off: a flight ended meanwhile (a kill, a lost link,
        a pilot's mode) is not taken up again — the take-off stops there."""
        if self._flights != generation:
            raise FlightRefused(f"{self.name}: take-off ended: {self.ending_reason}")

    async def _prepare(self, altitude_m: float, generation: int) -> None:
        """Everything before the mode change: the vehicle ready to arm and streaming, its
        parameters checked, its hover thrust known; then the pre-stream."""
        dialect = self.dialect
        timeout_s = self.config.flight.ready_timeout_s
        if self.config.service.idle_stream_hz:  # on the ground at the idle rate: asked now,
            self._ask_for_streams(self.config.service.stream_hz)  # measured before the pre-stream
        why = self._not_ready_why()
        if why is not None:
            self._event("waiting_for_vehicle", why=why, timeout_s=timeout_s)
        await procedures.until_ready(self.commander, dialect, self.telemetry, timeout_s)
        await self._until(
            self._has_position, timeout_s, "no position (LOCAL_POSITION_NED) from the vehicle"
        )
        self._check_hover_point(altitude_m)
        self.preparing = (altitude_m, "reading its parameters")
        await procedures.check_parameters(self.commander, dialect)
        autopilots = await procedures.hover_thrust(self.commander, dialect)
        self._still_ours(generation)
        if autopilots is not None and self.params.linear_hover_thrust is not None:
            # the linear map is the autopilot's normalisation: it hovers where it says
            self.params = self.shared.variant(
                self.params,
                ("linear_hover_thrust", autopilots),
                lambda params: replace(params, linear_hover_thrust=autopilots),
            )
        if self.learned_hover_thrust is not None:
            self.hover_thrust, self.hover_source = self.learned_hover_thrust, "last flight"
        elif autopilots is not None:
            self.hover_thrust, self.hover_source = autopilots, dialect.hover_thrust_param
        self._event("hover_thrust", thrust=round(self._hover_thrust(), 4), source=self.hover_source)
        if self.config.service.idle_stream_hz:
            self.preparing = (altitude_m, "asking for its streams at the flight's rate")
            await self._streams_for_flight(generation)
        self.preparing = None  # streaming from here: the phase says what it does
        self._set_phase(Phase.PRESTREAM)
        await self._for_control_time(self.config.flight.prestream_s)
        self._still_ours(generation)
        our_mode = await procedures.enter_our_mode(self.commander, dialect, self.telemetry)
        self._still_ours(generation)
        self.our_mode = our_mode

    async def _arm_and_climb(self, altitude_m: float, generation: int) -> None:
        # the ground as the estimator saw it disarmed: once armed, PX4's can drift before
        # lift-off (its land detector no longer holds the height)
        self.ground_down_m = float(self.sample.position_ned_m[2])
        await procedures.arm(self.commander, self.telemetry)
        self._still_ours(generation)
        self._armed_confirmed = True
        self.spool_started = self.clock_s
        self._set_phase(Phase.SPOOL_UP, motor_start_s=self.dialect.motor_start_s)
        await self._for_control_time(self.dialect.motor_start_s + self.config.flight.spool_up_s)
        self._still_ours(generation)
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
        self.state = self._initial_state(start, self._hover_thrust(), float(self.attitude[2]))
        # the steady and recent κ from the take-off's prior (and again once it climbed)
        self.steady_effectiveness = float(self.state.thrust_effectiveness[0])
        self.recent_effectiveness = self.steady_effectiveness
        target = start.copy()
        target[2] = self.ground_down_m - altitude_m
        self.shaper.line_to(target, self.config.flight.takeoff_speed_m_s)
        self.flying_since_s = self.clock_s
        self._set_phase(Phase.FLYING, target=np.round(target, 3).tolist())
        await self._until(  # through a stale hold: the climb resumes after it
            lambda: (
                (self.shaper.idle and self.phase == Phase.FLYING)
                or self.phase not in (Phase.FLYING, Phase.STALE_HOLD)
            ),
            60.0 + altitude_m / self.config.flight.takeoff_speed_m_s,
            "the take-off climb did not finish",
        )
        if self.guard_holding:
            await self._land_after_guard("take-off")
        if self.phase != Phase.FLYING:
            raise FlightRefused(f"{self.name}: take-off ended: {self._why_not_flying()}")
        # the steady value again from what the climb has learnt: its recent value, not
        # one tick's
        self.steady_effectiveness = self.recent_effectiveness
        self._event("hovering", position=np.round(self.sample.position_ned_m, 3).tolist())

    def _why_not_flying(self) -> str:
        """Why a take-off climb or a mission ended without its end: the flight's, or a landing
        begun meanwhile (the operator's, the tick budget's: an empty reason said nothing)."""
        if self.ending_reason:
            return self.ending_reason
        if self.phase in (Phase.LANDING, Phase.TOUCHDOWN):
            return f"landing ({self.landing_reason})" if self.landing_reason else "landing"
        return str(self.phase)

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
        if self.watch.fence_hold_since_s is not None:
            raise FlightRefused(f"{self.name}: holding after the geofence; it lands next")
        if self.guard_holding:
            raise FlightRefused(f"{self.name}: holding after an oscillation; it lands next")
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
        elif self.guard_holding:  # landed by the guard, whether the mission lands or not
            await self._land_after_guard("mission")
        elif self.phase not in (Phase.FLYING,):
            raise FlightRefused(f"{self.name}: mission ended: {self._why_not_flying()}")

    def stop_mission(self) -> None:
        if not self.airborne:
            raise FlightRefused(f"{self.name}: nothing to stop ({self.phase})")
        was = self.mission_active
        self.mission_active = False
        self.shaper.stop()
        self._event("mission_stopped", was_running=was)

    def _begin_landing(self, reason: str = "") -> None:
        """Brake, then straight down — on into the ground until touchdown is seen, so that
        a height estimate that has drifted (PX4's barometer) still ends in touchdown.
        What the core has learned of the hover thrust (its κ, when it estimates one) is
        kept for the next take-off — now, in the air: on the ground the ESO reads the
        ground's push as thrust."""
        learned = (
            self.params.estimate_thrust_effectiveness
            and self.state is not None
            and self.flying_since_s is not None
            and self.clock_s - self.flying_since_s >= HOVER_LEARNED_AFTER_S
        )
        if learned:
            self.learned_hover_thrust = float(core.hover_thrust(self.params, self.state)[0])
        self.shaper.stop()
        self.shaper.descend_to(
            self.ground_down_m + LANDING_BELOW_GROUND_M, self.config.flight.land_speed_m_s
        )
        self.watch = replace(self.watch, touchdown_since_s=None)
        self.landing_reason = reason
        self._set_phase(Phase.LANDING, **({"reason": reason} if reason else {}))

    async def land(self, reason: str = "") -> None:
        """Land with our controller, detect touchdown, disarm; returns on the ground.
        ``reason``: why, if not asked (the landing's phase event, and the error of a
        take-off it ends)."""
        if self.phase == Phase.STALE_HOLD:
            # no position to land on: the landing begins once it is back (``_resume``), and
            # the autopilot's own landing takes over if it is not (stale_land_s)
            self.mission_active = False
            self.phase_before_stale = Phase.LANDING
        elif self.phase != Phase.FLYING and self.phase != Phase.LANDING:
            raise FlightRefused(f"{self.name}: not flying ({self.phase})")
        if self.guard_holding:
            # the guard's hold runs its time first; the supervisor then begins the landing
            hold_s = self.config.safety.oscillation_hold_s
            await self._until(
                lambda: not self.guard_holding, 10.0 * hold_s + 30.0, "the control loop stalled"
            )
        if self.phase == Phase.FLYING:
            self.mission_active = False
            self._begin_landing(reason)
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

    async def _disarm_after_touchdown(self) -> None:
        """The idle ramp, then the disarm once the autopilot's land detector agrees (see
        ``procedures.disarm_on_ground``). A detector that has not agreed in
        flight.land_detect_s (or its dialect's shorter bound: ArduPilot's agrees within
        1.5 s in GUIDED_NOGPS or not at all): the autopilot's own landing mode, on the
        ground, disarms when it does — a landing all the same, if within
        DISARM_PATIENCE_S. Refused for DISARM_PATIENCE_S, or not disarmed by then:
        NOT_DISARMED, its landing mode has it.
        Anything else that ends the touchdown (kill, lost link) cancels this; a stalled
        control loop, or a bug of ours, hands it over too — never left in TOUCHDOWN."""
        try:
            await self._disarm_steps()
        except FlightRefused as error:
            self._autopilot_land()
            self._finish(Ending.NOT_DISARMED, f"{error}: the autopilot's landing has it", True)
        except Exception as error:
            self.fail(f"the disarm after touchdown failed: {error!r}")

    async def _disarm_steps(self) -> None:
        flight = self.config.flight
        await self._for_control_time(flight.idle_ramp_s)
        land_detect_s = flight.land_detect_s
        if self.dialect.land_detect_s is not None:  # it agrees by then, or not in our mode
            land_detect_s = min(land_detect_s, self.dialect.land_detect_s)
        outcome, refusals = await procedures.disarm_on_ground(
            self.commander,
            self.telemetry,
            lambda: self.clock_s,
            land_detect_s,
            DISARM_PATIENCE_S,
            self.log.bind(phase=str(self.phase)),
        )
        self.counters["disarms_refused"] += len(refusals)
        if outcome is procedures.Disarm.NOT_DETECTED:
            # its own landing mode disarms once its detector agrees (ArduPilot's LAND on
            # the ground at once, PX4's AUTO.LAND after "Landing detected")
            self._event("land_detector_slow", level="warning", waited_s=land_detect_s)
            self._autopilot_land()
            remaining_s = max(DISARM_PATIENCE_S - land_detect_s, 0.0)
            end_s = self.clock_s + remaining_s
            await self._until(
                lambda: not self.armed or self.clock_s >= end_s,
                10.0 * remaining_s + 30.0,
                "the control loop stalled",
            )
            if self.armed:
                self._finish(
                    Ending.NOT_DISARMED,
                    f"touched down, but its land detector had not agreed after "
                    f"{DISARM_PATIENCE_S:g} s: the autopilot's landing mode has it, armed",
                    release=True,
                )
                return
            reason = "touched down; its landing mode disarmed it once its land detector agreed"
        elif outcome is procedures.Disarm.REFUSED:
            self._event("disarm_failed", level="error", error=refusals[-1])
            self._autopilot_land()
            self._finish(
                Ending.NOT_DISARMED,
                f"touched down, but disarming was refused for {DISARM_PATIENCE_S:g} s:"
                " the autopilot's landing mode has it, armed",
                release=True,
            )
            return
        else:
            reason = "touched down and disarmed"
        if self.ending == Ending.OSCILLATION:  # the one-line reason says it came down
            self.ending_reason = f"{self.ending_reason}; {reason}"
        if self.phase == Phase.TOUCHDOWN:
            self._finish(
                Ending.LANDED if self.ending is None else self.ending,
                self.ending_reason or reason,
            )

    async def kill(self) -> None:
        """Forced disarm at once (MAV_CMD_COMPONENT_ARM_DISARM, param2 = 21196)."""
        # sent before the flight log is closed (file I/O), then resent until it shows
        self.commander.send_now(procedures.FORCED_DISARM)
        self._finish(Ending.KILLED, "kill: forced disarm", release=True, ticks_first=False)
        await procedures.force_disarm(self.commander, self.telemetry)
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
            "mode": None if self.dialect is None else self.dialect.mode_name(self.custom_mode),
            "armed": self.armed,
            "phase": str(self.phase),
            "preparing": self._preparing_text(),
            "landed_state": self.telemetry.landed_state,
            "position_ned_m": None
            if sample is None
            else np.round(sample.position_ned_m, 3).tolist(),
            "velocity_ned_m_s": None
            if sample is None
            else np.round(sample.velocity_ned_m_s, 3).tolist(),
            "position_age_s": None if sample is None else round(now - sample.arrived, 3),
            "stream_hz": None
            if self.telemetry.stream_hz is None
            else round(self.telemetry.stream_hz, 1),
            "hover_thrust": {"thrust": round(self._hover_thrust(), 4), "source": self.hover_source},
            "mission": None
            if not self.mission_active or self.mission is None
            else self.mission.source,
            "ending": str(self.ending) if self.ending else None,
            "reason": self.ending_reason or None,
            "loop": self._loop_figures(now),
            "impostor": self.telemetry.impostor,
            "counters": {**self.counters, **self.link.counters, **self._impostor_counters()},
            "signing": None if self.link.signing is None else self.link.signing.status(),
            "flight_log": None if self.flight is None else str(self.flight.directory),
        }

    def _not_ready_why(self) -> str | None:
        """Why the vehicle could not arm now (its autopilot's word), or ``None``."""
        why = self.dialect.not_ready(self.telemetry)
        return why or (None if self._has_position() else "no position")

    def _preparing_text(self) -> str | None:
        """What an accepted take-off is doing before its pre-stream: ``None`` otherwise."""
        if self.preparing is None:
            return None
        altitude_m, step = self.preparing
        if step == READY:
            why = self._not_ready_why()
            step = f"{READY} ({why})" if why else READY
        return f"take-off to {altitude_m:g} m: {step}"

    def _impostor_counters(self) -> dict:
        telemetry = self.telemetry
        return {
            "out_of_series": telemetry.out_of_series,
            "reused_seq": telemetry.reused_seq,
            "position_outliers": telemetry.position_outliers,
        }

    def _loop_figures(self, now: float) -> dict:
        """The loop's latency and period percentiles, taken at most once a second: a
        status asked often of a worker with many vehicles (a ground station's display)
        must not hold up their ticks (25 vehicles' figures took ~5 ms a request)."""
        cached_at, figures = self._loop_cache
        if now - cached_at >= LOOP_FIGURES_EVERY_S:
            figures = {
                "latency_ms": percentiles(self.latencies_ms),
                "period_ms": percentiles(self.periods_ms),
            }
            self._loop_cache = (now, figures)
        return figures


def replace_connect(link_config: VehicleLinkConfig, connect: str | None) -> VehicleLinkConfig:
    return link_config if connect is None else replace(link_config, connect=connect)
