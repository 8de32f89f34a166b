"""``madrc-offboard emulator``: the plant and the autopilot behind a real MAVLink 2 link.

The shell around the pure parts: a pymavlink connection (any connection
string: ``udpout:127.0.0.1:14540`` as PX4 SITL's offboard port by default,
``udpin:``, ``tcp:``), the faulty-link model in both directions, the clock,
and the ground-truth file.

Time. Real time by default: one 20 ms plant step per 20 ms of wall clock, or
per 20 ms / ``--speed``. ``--lockstep``: while a controller is streaming
setpoints, each step waits until a SET_ATTITUDE_TARGET has arrived after the
LOCAL_POSITION_NED it last sent (or ``--lockstep-timeout`` of wall time has
passed, so that a silent controller cannot hang it), then steps at once —
tests fly many times faster than real time — but never faster than
``--speed`` when one is given. With no controller streaming, it paces as in
real time (or ``--speed``). ``time_boot_ms`` is always simulated time, and every
fault (latency, blackouts) is scheduled in simulated time, so lockstep and real
time see the same link.

Robustness. Whatever arrives — garbage, truncated frames, bad CRCs, unknown
messages, NaN setpoints — is dropped and counted; the counts are in the
summary printed (JSON, on stderr) when the emulator stops (SIGINT, SIGTERM or
``--duration``).
"""

from __future__ import annotations

import csv
import dataclasses
import json
import math
import select
import signal
import sys
import time
from collections import Counter
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import TextIO

import numpy as np

from madrc_offboard.errors import ConfigError
from madrc_offboard.mavlink import (
    frame_message_ids,
    mavlink,
    open_connection,
    pack,
    parse_datagram,
)

from . import plant
from .autopilot import Actuation, Autopilot, VehicleView
from .defaults import DEFAULT_CONNECT
from .faults import FaultyChannel
from .scenario import Scenario, plant_params

SETPOINT_ID = mavlink.MAVLINK_MSG_ID_SET_ATTITUDE_TARGET
STATE_ID = mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED
ATTITUDE_ID = mavlink.MAVLINK_MSG_ID_ATTITUDE
ENGAGED_S = 0.5  # lockstep waits for a controller that sent a setpoint this recently
NOISE_BLOCK = 1000  # noise samples drawn at a time
DATAGRAM_BYTES = 1400  # frames that fall due together share a datagram up to this size
TRUTH_FIELDS = (
    "time_s",
    "north_m",
    "east_m",
    "down_m",
    "vn_m_s",
    "ve_m_s",
    "vd_m_s",
    "roll_rad",
    "pitch_rad",
    "yaw_rad",
    "cmd_roll_rad",
    "cmd_pitch_rad",
    "cmd_yaw_rad",
    "cmd_thrust",
    "armed",
    "mode",
    "landed_state",
)


@dataclass(frozen=True)
class EmulatorOptions:
    connect: str = DEFAULT_CONNECT
    system_id: int = 1
    component_id: int = 1
    lockstep: bool = False
    lockstep_timeout_s: float = 0.25
    speed: float | None = None  # pacing multiple; in lockstep a ceiling (None: none)
    duration_s: float | None = None
    truth_path: Path | None = None

    def __post_init__(self) -> None:
        if not 1 <= self.system_id <= 255 or not 1 <= self.component_id <= 255:
            raise ValueError(
                f"system and component ids must be 1..255, got {self.system_id}, "
                f"{self.component_id}"
            )
        if self.speed is not None and not (self.speed > 0 and math.isfinite(self.speed)):
            raise ValueError(f"speed must be a positive number, got {self.speed}")
        if not self.lockstep_timeout_s > 0:
            raise ValueError(f"lockstep timeout must be > 0 s, got {self.lockstep_timeout_s}")
        if self.duration_s is not None and not self.duration_s > 0:
            raise ValueError(f"duration must be > 0 s, got {self.duration_s}")


def _batches(frames: list[bytes]) -> list[bytes]:
    batches, current = [], b""
    for frame in frames:
        if current and len(current) + len(frame) > DATAGRAM_BYTES:
            batches.append(current)
            current = b""
        current += frame
    return [*batches, current] if current else batches


class TruthLog:
    """The simulated vehicle's true state, a CSV row per step, flushed every simulated second."""

    def __init__(self, path: Path, steps_per_flush: int) -> None:
        self.file: TextIO = path.open("w", newline="")
        self.writer = csv.writer(self.file)
        self.writer.writerow(TRUTH_FIELDS)
        self.steps_per_flush = steps_per_flush
        self.rows = 0

    def write(self, row: list) -> None:
        self.writer.writerow(row)
        self.rows += 1
        if self.rows % self.steps_per_flush == 0:
            self.file.flush()

    def close(self) -> None:
        self.file.close()


class Emulator:
    def __init__(self, scenario: Scenario, options: EmulatorOptions) -> None:
        self.scenario = scenario
        self.options = options
        self.params = plant_params(scenario)
        self.step_s = self.params.step_s
        initial = scenario.initial
        self.state = plant.initial_state(
            self.params, initial.position_ned_m, math.radians(initial.yaw_deg), hovering=False
        )
        # a gust is the constant disturbance plus the gust's, for its window
        base = np.asarray(scenario.disturbance.accel_ned_m_s2)
        self.gusts = [
            (
                g.start_s,
                g.start_s + g.duration_s,
                dataclasses.replace(
                    self.params, disturbance_accel_m_s2=tuple(base + g.accel_ned_m_s2)
                ),
            )
            for g in scenario.disturbance.gusts
        ]
        seeds = np.random.SeedSequence(scenario.noise.seed).spawn(3)
        self.noise_seed = seeds[0]
        self.noise_rng = np.random.default_rng(self.noise_seed)
        self.uplink = FaultyChannel(
            scenario.link.uplink, scenario.link.blackouts, np.random.default_rng(seeds[1])
        )
        self.downlink = FaultyChannel(
            scenario.link.downlink, scenario.link.blackouts, np.random.default_rng(seeds[2])
        )
        self.autopilot = Autopilot(scenario, self.params, options.system_id, options.component_id)
        self.counters: Counter[str] = Counter()
        self.sim_s = 0.0
        self.steps = 0
        self.noise_index = NOISE_BLOCK
        self._draw_noise()
        self.view = self._observe()
        self.actuation = Actuation(0.0, 0.0, math.radians(initial.yaw_deg), 0.0, False)
        try:
            self.connection, self.datagrams = open_connection(
                options.connect, options.system_id, options.component_id
            )
        except OSError as error:
            raise ConfigError("--connect", options.connect, f"cannot open: {error}") from None
        self.last_setpoint_datagram_s = -math.inf
        self.answered = True
        self.stop_requested = False
        self.idle_s = 0.0  # wall time spent waiting for the link
        try:
            self.truth = (
                TruthLog(options.truth_path, max(1, round(1.0 / self.step_s)))
                if options.truth_path
                else None
            )
        except OSError as error:
            self.connection.close()
            raise ConfigError(
                "--truth", str(options.truth_path), f"cannot be written: {error.strerror}"
            ) from None

    # --- noise and the plant --------------------------------------------------------------

    def _draw_noise(self) -> None:
        self.position_noise, self.attitude_noise = plant.draw_noise(
            self.noise_rng, self.params, NOISE_BLOCK
        )
        self.noise_index = 0

    def _observe(self) -> VehicleView:
        out = plant.observe(self.params, self.state, self.position_noise[self.noise_index])
        return VehicleView(
            out.position_ned_m[0],
            out.velocity_ned_m_s[0],
            out.attitude_rad[0],
            bool(out.on_ground[0]),
        )

    def step(self) -> None:
        """One control period: the autopilot decides, the plant moves, telemetry goes out."""
        actuation, events = self.autopilot.control(self.sim_s, self.view)
        if actuation.armed and not self.actuation.armed:
            # each flight's noise starts afresh at arming, from the seed and the flight's
            # number: how long the vehicle idled first (wall time, before a lockstep
            # client engaged) does not change what a flight sees — lockstep flights repeat
            self.noise_rng = np.random.default_rng(self.noise_seed.spawn(1)[0])
            self._draw_noise()
        self.actuation = actuation
        for message in events:
            self.send(message)
        command = plant.PlantCommand(
            np.array([actuation.roll_rad]),
            np.array([actuation.pitch_rad]),
            np.array([actuation.yaw_rad]),
            np.array([actuation.thrust]),
            np.array([actuation.armed]),
        )
        params = next((p for start, end, p in self.gusts if start <= self.sim_s < end), self.params)
        self.state = plant.step(params, self.state, command, self.attitude_noise[self.noise_index])
        self.steps += 1
        self.sim_s = self.steps * self.step_s
        self.noise_index += 1
        if self.noise_index >= NOISE_BLOCK:
            self._draw_noise()
        self.view = self._observe()
        if self.truth:
            self._write_truth()
        for message in self.autopilot.telemetry(self.sim_s, self.view):
            self.send(message)
            if message.get_type() == "HEARTBEAT":  # the system's other components beside it
                for component_id, heartbeat in self.autopilot.other_heartbeats():
                    self.send(heartbeat, component_id)
        if self.flush() and self.options.lockstep:
            self.answered = False

    def _write_truth(self) -> None:
        s, a = self.state, self.actuation
        self.truth.write(
            [
                f"{self.sim_s:.3f}",
                *(f"{x:.6f}" for x in s.position_ned_m[0]),
                *(f"{x:.6f}" for x in s.velocity_ned_m_s[0]),
                *(f"{x:.6f}" for x in s.attitude_rad[0]),
                f"{a.roll_rad:.6f}",
                f"{a.pitch_rad:.6f}",
                f"{a.yaw_rad:.6f}",
                f"{a.thrust:.6f}",
                int(self.autopilot.armed),
                self.autopilot.mode_name,
                self.autopilot.landed_state(self.sim_s, self.view),
            ]
        )

    # --- the link -------------------------------------------------------------------------

    def send(self, message, component_id: int | None = None) -> None:
        """Into the downlink, from the autopilot — or from another component of its system."""
        mav = self.connection.mav
        if component_id is None:
            self.downlink.push(pack(mav, message), self.sim_s)
            return
        own, mav.srcComponent = mav.srcComponent, component_id
        try:
            self.downlink.push(pack(mav, message), self.sim_s)
        finally:
            mav.srcComponent = own

    def flush(self) -> bool:
        """Write the frames due now; True if a state (LOCAL_POSITION_NED) went out.

        Over UDP the frames due together share datagrams of up to ``DATAGRAM_BYTES``,
        as PX4's MAVLink module sends them; faults were already applied frame by frame.
        """
        frames = self.downlink.pop_due(self.sim_s)
        if not frames:
            return False
        datagrams = _batches(frames) if self.datagrams else frames
        state_sent = False
        for data in datagrams:
            try:
                self.connection.write(data)
            except OSError:
                self.counters["write_errors"] += 1
                continue
            self.counters["datagrams_out"] += 1
            ids = frame_message_ids(data)
            # with the positions dropped, a lockstep client ticks on ATTITUDE's time stamps
            state_sent = (
                state_sent
                or STATE_ID in ids
                or (self.autopilot.positions_dropped and ATTITUDE_ID in ids)
            )
        return state_sent

    def read(self) -> None:
        """Everything waiting on the socket, through the uplink faults, into the autopilot."""
        while True:
            try:
                data = self.connection.recv(65535)
            except OSError:
                self.counters["read_errors"] += 1
                break
            if not data:
                break
            data = bytes(data) if not isinstance(data, bytes) else data
            self.counters["datagrams_in"] += 1
            if SETPOINT_ID in frame_message_ids(data):
                self.last_setpoint_datagram_s = self.sim_s
                self.answered = True
            self.uplink.push(data, self.sim_s)
        self.deliver()

    def _count_malformed(self) -> None:
        """A frame that could not be used: the emulator's and its autopilot's summaries."""
        self.counters["malformed"] += 1
        self.autopilot.counters["malformed"] += 1

    def deliver(self) -> None:
        for data in self.uplink.pop_due(self.sim_s):
            messages = parse_datagram(self.connection.mav, data, self.datagrams)
            if messages is None:  # a hostile frame must not take the vehicle down
                self._count_malformed()
                continue
            for message in messages:
                if message.get_type() == "BAD_DATA":
                    self._count_malformed()
                    continue
                self.counters["messages_in"] += 1
                try:
                    replies = self.autopilot.handle(message, self.sim_s, self.view)
                except (ValueError, TypeError, OverflowError, AttributeError):
                    self._count_malformed()
                    continue
                for reply in replies:
                    self.send(reply)
        self.flush()

    # --- the loop -------------------------------------------------------------------------

    @property
    def engaged(self) -> bool:
        return self.sim_s - self.last_setpoint_datagram_s <= ENGAGED_S

    def _wait(self, timeout_s: float) -> None:
        timeout_s = max(0.0, timeout_s)
        waited_from = time.perf_counter()
        try:
            select.select([self.connection.fd], [], [], timeout_s)
        except (OSError, ValueError):
            time.sleep(timeout_s)
        self.idle_s += time.perf_counter() - waited_from
        self.read()

    def run(self) -> dict:
        started = time.perf_counter()
        period = self.step_s / (self.options.speed or 1.0)
        ceiling = self.options.speed is not None  # in lockstep too: no faster than --speed
        next_step = started + period
        self.send(self.autopilot.heartbeat())
        self.flush()
        try:
            while not self.stop_requested:
                if self.options.duration_s is not None and self.sim_s >= self.options.duration_s:
                    break
                if self.options.lockstep and self.engaged:
                    waited_from = time.perf_counter()
                    if self.answered:  # no wait: still take what has arrived meanwhile
                        self.read()
                    while not self.answered and not self.stop_requested:
                        remaining = self.options.lockstep_timeout_s - (
                            time.perf_counter() - waited_from
                        )
                        if remaining <= 0:
                            # a controller that misses an answer is no longer driving the
                            # clock: pace in real time until its next setpoint
                            self.counters["lockstep_timeouts"] += 1
                            self.last_setpoint_datagram_s = -math.inf
                            break
                        self._wait(remaining)
                    if ceiling and time.perf_counter() < next_step:
                        self._wait(next_step - time.perf_counter())
                    self.step()
                    if ceiling:
                        next_step = max(next_step + period, time.perf_counter() - period)
                    else:
                        # the real-time pacing that takes over once the client falls
                        # silent starts from now, not from a wall clock the simulation
                        # ran ahead of (40× in lockstep: it froze for as long as it led)
                        next_step = time.perf_counter() + period
                    continue
                now = time.perf_counter()
                if now < next_step:
                    self._wait(next_step - now)
                    continue
                self.step()
                # late by over a step (a stall, or leaving lockstep): no catch-up burst
                next_step = max(next_step + period, time.perf_counter() - period)
        finally:
            if self.truth:
                self.truth.close()
            self.connection.close()
        wall_s = time.perf_counter() - started
        return {
            "event": "emulator_stopped",
            "flavour": self.autopilot.flavour,
            "steps": self.steps,
            "sim_s": round(self.sim_s, 3),
            "wall_s": round(wall_s, 3),
            "speed_x": round(self.sim_s / wall_s, 2) if wall_s > 0 else None,
            # what the emulator alone could do: simulated time per wall second it was busy
            "busy_speed_x": round(self.sim_s / (wall_s - self.idle_s), 2)
            if wall_s > self.idle_s
            else None,
            "counters": dict(self.counters),
            "autopilot": dict(self.autopilot.counters),
            "uplink": asdict(self.uplink.stats),
            "downlink": asdict(self.downlink.stats),
        }


def run_emulator(scenario: Scenario, options: EmulatorOptions) -> dict:
    """Run until SIGINT/SIGTERM or the duration; print the start and the summary on stderr."""
    emulator = Emulator(scenario, options)

    def stop(signum, frame) -> None:
        emulator.stop_requested = True

    previous = {s: signal.signal(s, stop) for s in (signal.SIGINT, signal.SIGTERM)}
    print(
        json.dumps(
            {
                "event": "emulator_started",
                "connect": options.connect,
                "flavour": scenario.autopilot.flavour,
                "system_id": options.system_id,
                "lockstep": options.lockstep,
                "speed": options.speed,
            }
        ),
        file=sys.stderr,
        flush=True,
    )
    try:
        summary = emulator.run()
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)
    print(json.dumps(summary), file=sys.stderr, flush=True)
    return summary
