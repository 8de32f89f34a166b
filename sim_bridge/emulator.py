"""``madrc-offboard emulator``: the plant and the autopilot behind a real MAVLink 2 link.

The shell around the pure parts: a pymavlink connection (any connection
string: ``udpout:127.0.0.1:14540`` as PX4 SITL's offboard port by default,
``udpin:``, ``tcp:``), the faulty-link model in both directions, the clock,
and the ground-truth file.

Fleet. ``--vehicles M`` emulates M vehicles from one process, as PX4 SITL's
multi-instance does: vehicle k (0..M−1) has the connection string's port + k,
system id ``--sysid`` + k, its own autopilot, link faults, noise and truth file
(``<stem>-<sysid><suffix>``); the plant is one vectorised ``plant.step`` of all M a
period (the cost of a lone vehicle's step is mostly numpy's per-call overhead, so
100 cost little more than one). One ``epoll`` waits on all M sockets.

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

Signing. ``--signing-key FILE`` (one key for every vehicle of a fleet) makes each
vehicle sign what it sends and ignore — count, by reason and kind, in the summary's
``signing`` — every unsigned, badly signed or replayed message, as a signing autopilot
does (ArduPilot on a link other than its USB port, PX4 ≥ v1.17 with a key). SETUP_SIGNING
(msg 256) over the link installs a key as ArduPilot does: refused while armed (a
STATUSTEXT says so), taken unsigned while the vehicle has no key, only signed with the
current key once it has one; an all-zero key and timestamp switch signing off. The key
lives as long as the process. The setpoint fast path (``wire.setpoint_fields``) is for
unsigned vehicles only; a signed vehicle hands every datagram to pymavlink's checks.

Timing. Each vehicle measures its controller from outside (``sim_bridge.timing``):
position sent → setpoint received, and the setpoint period. A state datagram is
stamped with CLOCK_REALTIME just before it is written; a setpoint's arrival is the
kernel's receive stamp (SO_TIMESTAMPNS) over UDP, so the time the emulator spends
stepping the other vehicles does not count, and the time of ``recv`` otherwise.
The summary's ``timing`` holds it (a dict for one vehicle, a list for a fleet);
``--timing-out FILE.json`` writes the same JSON to a file.
"""

from __future__ import annotations

import csv
import dataclasses
import errno
import json
import math
import re
import select
import signal
import socket
import struct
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
    mavutil,
    open_connection,
    parse_datagram,
)
from madrc_offboard.signing import (
    INVALID_SIGNATURE,
    KeyFileError,
    Signing,
    read_key,
    verify_frame,
)

from . import plant, wire
from .autopilot import Actuation, Autopilot, VehicleView
from .defaults import DEFAULT_CONNECT
from .faults import FaultyChannel
from .scenario import Scenario, plant_params
from .timing import LinkTiming
from .wire import pack, setpoint_fields

SETPOINT_ID = mavlink.MAVLINK_MSG_ID_SET_ATTITUDE_TARGET
STATE_ID = mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED
ATTITUDE_ID = mavlink.MAVLINK_MSG_ID_ATTITUDE
ENGAGED_S = 0.5  # lockstep waits for a controller that sent a setpoint this recently
NOISE_BLOCK = 1000  # noise samples drawn at a time
DATAGRAM_BYTES = 1400  # frames that fall due together share a datagram up to this size
SO_TIMESTAMPNS = getattr(socket, "SO_TIMESTAMPNS", 35)  # Linux; SCM_TIMESTAMPNS is the same
TIMESPEC = struct.Struct("@qq")  # struct timespec: tv_sec, tv_nsec (64-bit Linux)
STAMP_BUFFER = socket.CMSG_SPACE(TIMESPEC.size)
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


# a truth row as csv's default (excel) dialect writes it: what it quotes never comes here
TRUTH_LINE = "%.3f" + ",%.6f" * 13 + ",%d,%s,%d\r\n"
_CSV_PLAIN = re.compile(r"[\w.]+")


def _csv_plain(text: str | None) -> bool:
    """``text`` is written by csv as it is (no quotes): letters, digits, _ and . only."""
    return isinstance(text, str) and _CSV_PLAIN.fullmatch(text) is not None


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
    vehicles: int = 1  # vehicle k: port + k, system id system_id + k
    timing_path: Path | None = None
    signing_key: Path | None = None  # sign, and ignore what is not signed with it
    # a fleet's vehicles step in this many groups, each a 1/G of a period after the one
    # before (vehicle k in group k mod G): PX4 SITL's instances are processes of their
    # own, each streaming at its own phase on its 4 ms clock (SIH: 250 Hz), and vehicles
    # with clocks of their own sample at their own. 1: all at once, a period's positions
    # in one burst — the worst case for the controller, the default
    phase_groups: int = 1

    def __post_init__(self) -> None:
        if not 1 <= self.system_id <= 255 or not 1 <= self.component_id <= 255:
            raise ValueError(
                f"system and component ids must be 1..255, got {self.system_id}, "
                f"{self.component_id}"
            )
        if self.vehicles < 1:
            raise ValueError(f"--vehicles must be >= 1, got {self.vehicles}")
        if self.system_id + self.vehicles - 1 > 255:
            raise ValueError(
                f"--vehicles {self.vehicles} from system id {self.system_id} needs ids up to "
                f"{self.system_id + self.vehicles - 1}; MAVLink system ids end at 255"
            )
        if self.speed is not None and not (self.speed > 0 and math.isfinite(self.speed)):
            raise ValueError(f"speed must be a positive number, got {self.speed}")
        if not self.lockstep_timeout_s > 0:
            raise ValueError(f"lockstep timeout must be > 0 s, got {self.lockstep_timeout_s}")
        if self.duration_s is not None and not self.duration_s > 0:
            raise ValueError(f"duration must be > 0 s, got {self.duration_s}")
        if not 1 <= self.phase_groups <= self.vehicles:
            raise ValueError(
                f"--phase-groups must be 1..{self.vehicles} (the vehicles), got {self.phase_groups}"
            )
        if self.lockstep and self.phase_groups > 1:
            raise ValueError("--phase-groups > 1 needs real time: lockstep steps all at once")


PORTED_SCHEMES = ("udp", "udpin", "udpout", "udpbcast", "tcp", "tcpin")


def fleet_urls(url: str, vehicles: int) -> list[str]:
    """Vehicle k's connection string: ``url`` with its port + k (k = 0..vehicles−1).

    One vehicle keeps ``url`` as given (a serial device too). A fleet needs a
    ``scheme:host:port`` of UDP or TCP, as PX4 SITL's instances each take the next port.
    """
    if vehicles == 1:
        return [url]
    scheme, _, rest = url.partition(":")
    host, sep, port = rest.rpartition(":")
    if scheme not in PORTED_SCHEMES or not sep or not host or not port.isdigit():
        raise ConfigError(
            "--connect",
            url,
            f"--vehicles {vehicles} needs a UDP or TCP connection with a port "
            f"({'/'.join(PORTED_SCHEMES)}:HOST:PORT), one port per vehicle",
        )
    first = int(port)
    if first + vehicles - 1 > 65535:
        raise ConfigError(
            "--connect", url, f"--vehicles {vehicles} from port {first} goes past port 65535"
        )
    return [f"{scheme}:{host}:{first + k}" for k in range(vehicles)]


def truth_paths(path: Path, system_ids: list[int]) -> list[Path]:
    """One truth file per vehicle: ``path`` itself for one, else ``<stem>-<sysid><suffix>``."""
    if len(system_ids) == 1:
        return [path]
    return [path.with_name(f"{path.stem}-{sid}{path.suffix}") for sid in system_ids]


def datagram_message_ids(data: bytes) -> list[int]:
    """``frame_message_ids``, at once for a datagram that is one MAVLink 2 frame."""
    if (
        len(data) >= 12
        and data[0] == 0xFD
        and len(data) == 12 + data[1] + (13 if data[2] & 0x01 else 0)
    ):
        return [data[7] | data[8] << 8 | data[9] << 16]
    return frame_message_ids(data)


def _batches(frames: list[bytes]) -> list[bytes]:
    if sum(map(len, frames)) <= DATAGRAM_BYTES:  # a step's telemetry mostly: one datagram
        return [b"".join(frames)]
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
        self._written()

    def write_line(self, line: str) -> None:
        """A row already formatted as ``csv`` would write it (``TRUTH_LINE``)."""
        self.file.write(line)
        self._written()

    def _written(self) -> None:
        self.rows += 1
        if self.rows % self.steps_per_flush == 0:
            self.file.flush()

    def close(self) -> None:
        self.file.close()


def _kernel_stamps(connection) -> socket.socket | None:
    """The UDP socket with receive time stamps switched on, or None (not UDP, or refused)."""
    sock = getattr(connection, "port", None)
    if not isinstance(connection, mavutil.mavudp) or not isinstance(sock, socket.socket):
        return None
    try:
        sock.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMPNS, 1)
    except OSError:
        return None
    return sock


class Vehicle:
    """One emulated vehicle's shell: its link, autopilot, faults, noise, truth file and
    timing. The plant is the fleet's (``Emulator``): one vectorised step for all."""

    def __init__(
        self,
        scenario: Scenario,
        params: plant.PlantParams,
        options: EmulatorOptions,
        url: str,
        system_id: int,
        seeds: list[np.random.SeedSequence],
        truth_path: Path | None,
    ) -> None:
        self.url = url
        self.system_id = system_id
        self.noise_seed = seeds[0]
        self.noise_rng = np.random.default_rng(self.noise_seed)
        self.uplink = FaultyChannel(
            scenario.link.uplink, scenario.link.blackouts, np.random.default_rng(seeds[1])
        )
        self.downlink = FaultyChannel(
            scenario.link.downlink, scenario.link.blackouts, np.random.default_rng(seeds[2])
        )
        self.autopilot = Autopilot(scenario, params, system_id, options.component_id)
        self.lockstep = options.lockstep
        self.counters: Counter[str] = Counter()
        self.actuation = Actuation(0.0, 0.0, math.radians(scenario.initial.yaw_deg), 0.0, False)
        self.view: VehicleView | None = None
        try:
            self.connection, self.datagrams = open_connection(url, system_id, options.component_id)
        except OSError as error:
            raise ConfigError("--connect", url, f"cannot open: {error}") from None
        self.fd = self.connection.fd
        self.stamped_socket = _kernel_stamps(self.connection)
        self.timing = LinkTiming(system_id, self.stamped_socket is not None)
        self.signing: Signing | None = None
        if options.signing_key is not None:
            try:
                self._sign_with(read_key(options.signing_key))
            except KeyFileError as error:
                self.connection.close()
                raise ConfigError("--signing-key", str(options.signing_key), error.reason) from None
        self.last_setpoint_datagram_s = -math.inf
        self.answered = True
        self.group = 0  # its phase group (``Emulator``) …
        self.row = 0  # … and its row in that group's plant
        try:
            self.truth = (
                TruthLog(truth_path, max(1, round(1.0 / params.step_s))) if truth_path else None
            )
        except OSError as error:
            self.connection.close()
            raise ConfigError(
                "--truth", str(truth_path), f"cannot be written: {error.strerror}"
            ) from None

    def close(self) -> None:
        if self.truth:
            self.truth.close()
        self.connection.close()

    def engaged(self, sim_s: float) -> bool:
        return sim_s - self.last_setpoint_datagram_s <= ENGAGED_S

    # --- signing --------------------------------------------------------------------------

    def _sign_with(self, key: bytes | None, initial_timestamp: int = 0) -> None:
        """Sign with ``key`` from now on (None: not at all), as an autopilot does once it has
        one: its outgoing timestamp starts at max(SETUP_SIGNING's, now)."""
        before = self.signing
        if before is not None:
            before.detach()
            self.signing = None
        if key is None:
            return
        self.signing = Signing(key, "required")
        self.signing.attach(self.connection.mav)
        if before is not None:  # the summary counts over every key this run had
            self.signing.refused.update(before.refused)
            self.signing.refused_from.update(before.refused_from)
            self.signing.signed_in += before.signed_in
        mav_signing = self.connection.mav.signing
        mav_signing.timestamp = max(mav_signing.timestamp, initial_timestamp)

    def _setup_signing(self, message, sim_s: float) -> None:
        """SETUP_SIGNING, as ArduPilot's GCS_MAVLINK::handle_setup_signing: not when armed;
        an all-zero key and timestamp switch signing off. (Unsigned while we have a key, it
        never got here: the parser refused it.)"""
        if message.target_system not in (0, self.system_id):
            return
        if self.autopilot.armed:
            self.counters["setup_signing_refused"] += 1
            self.send(
                mavlink.MAVLink_statustext_message(
                    mavlink.MAV_SEVERITY_WARNING, b"ERROR: Won't setup signing when armed"
                ),
                sim_s,
            )
            return
        key = bytes(message.secret_key)
        self.counters["setup_signing"] += 1
        off = not any(key) and message.initial_timestamp == 0
        self._sign_with(None if off else key, message.initial_timestamp)

    # --- the link -------------------------------------------------------------------------

    def send(self, message, sim_s: float, component_id: int | None = None) -> None:
        """Into the downlink, from the autopilot — or from another component of its system."""
        mav = self.connection.mav
        if self.signing is not None:
            self.signing.stamp()
        if component_id is None:
            self.downlink.push(pack(mav, message), sim_s)
            return
        own, mav.srcComponent = mav.srcComponent, component_id
        try:
            self.downlink.push(pack(mav, message), sim_s)
        finally:
            mav.srcComponent = own

    def flush(self, sim_s: float) -> bool:
        """Write the frames due now; True if a state (LOCAL_POSITION_NED) went out.

        Over UDP the frames due together share datagrams of up to ``DATAGRAM_BYTES``,
        as PX4's MAVLink module sends them; faults were already applied frame by frame.
        A datagram with a state is time-stamped (CLOCK_REALTIME) just before it is written.
        """
        frames = self.downlink.pop_due(sim_s)
        if not frames:
            return False
        datagrams = _batches(frames) if self.datagrams and len(frames) > 1 else frames
        state_sent = False
        for data in datagrams:
            ids = datagram_message_ids(data)
            departure_ns = time.time_ns()
            try:
                self.connection.write(data)
            except OSError:
                self.counters["write_errors"] += 1
                continue
            self.counters["datagrams_out"] += 1
            if STATE_ID in ids:
                self.timing.state_sent(departure_ns)
                state_sent = True
            # with the positions dropped, a lockstep client ticks on ATTITUDE's time stamps
            elif self.autopilot.positions_dropped and ATTITUDE_ID in ids:
                state_sent = True
        return state_sent

    def _receive(self) -> tuple[bytes, int] | None:
        """One datagram (or chunk) and its arrival time (ns, CLOCK_REALTIME), or None.

        Over UDP the arrival is the kernel's receive stamp (SO_TIMESTAMPNS): how long
        the emulator was busy stepping the other vehicles does not count. As pymavlink's
        own ``mavudp.recv`` does, a server remembers who wrote to it.
        """
        sock = self.stamped_socket
        if sock is None:
            data = self.connection.recv(65535)
            return (data, time.time_ns()) if data else None
        try:
            data, ancillary, _, address = sock.recvmsg(65535, STAMP_BUFFER)
        except OSError as error:
            if error.errno in (errno.EAGAIN, errno.EWOULDBLOCK, errno.ECONNREFUSED):
                return None
            raise
        arrival_ns = None
        for level, kind, payload in ancillary:
            if level == socket.SOL_SOCKET and kind == SO_TIMESTAMPNS and len(payload) >= 16:
                seconds, nanoseconds = TIMESPEC.unpack_from(payload)
                arrival_ns = seconds * 1_000_000_000 + nanoseconds
        if arrival_ns is None:
            arrival_ns = time.time_ns()
        connection = self.connection
        if connection.udp_server:
            connection.clients.add(address)
            connection.clients_last_alive[address] = time.time()
        elif connection.broadcast:
            connection.last_address = address
        return (data, arrival_ns) if data else None

    def read(self, sim_s: float) -> None:
        """Everything waiting on the socket, through the uplink faults, into the autopilot."""
        while True:
            try:
                received = self._receive()
            except OSError:
                self.counters["read_errors"] += 1
                break
            if received is None:
                break
            data, arrival_ns = received
            data = bytes(data) if not isinstance(data, bytes) else data
            self.counters["datagrams_in"] += 1
            if SETPOINT_ID in datagram_message_ids(data) and (
                self.signing is None or verify_frame(self.signing.key, data)
            ):  # a forged setpoint neither steps lockstep nor counts in the timing
                self.timing.setpoint_arrived(arrival_ns)
                self.last_setpoint_datagram_s = sim_s
                self.answered = True
            self.uplink.push(data, sim_s)
        self.deliver(sim_s)

    def _count_malformed(self) -> None:
        """A frame that could not be used: the emulator's and its autopilot's summaries."""
        self.counters["malformed"] += 1
        self.autopilot.counters["malformed"] += 1

    def deliver(self, sim_s: float) -> None:
        # a setpoint alone in its datagram (the stream a controller sends) skips
        # pymavlink's byte-by-byte parser and its message object; anything else is
        # judged by it — and everything, when the vehicle signs: the fast path checks
        # no signature. Asked for each datagram: a SETUP_SIGNING earlier in the same
        # delivery may have given the vehicle a key
        for data in self.uplink.pop_due(sim_s):
            fast = self.datagrams and self.signing is None
            setpoint = setpoint_fields(data) if fast else None
            if setpoint is not None:
                self.counters["messages_in"] += 1
                self._handle(self.autopilot.set_attitude_target, setpoint, sim_s)
                continue
            messages = parse_datagram(self.connection.mav, data, self.datagrams)
            if messages is None:  # a hostile frame must not take the vehicle down
                self._count_malformed()
                continue
            if self.signing is not None:
                self.signing.note_refused(messages)
            for message in messages:
                if message.get_type() == "BAD_DATA":
                    if self.signing is None or message.reason != INVALID_SIGNATURE:
                        self._count_malformed()  # else the signing counted it
                    continue
                if (
                    self.signing is not None
                    and not message.get_signed()
                    and not self.signing.admit_unsigned(message)  # an unknown id, unchecked
                ):
                    continue
                self.counters["messages_in"] += 1
                if message.get_type() == "SETUP_SIGNING":
                    self._setup_signing(message, sim_s)
                    continue
                self._handle(self.autopilot.handle, (message,), sim_s, self.view)
        if self.downlink.holds_any:  # (mostly not: a setpoint has no reply)
            self.flush(sim_s)

    def _handle(self, handler, arguments: tuple, sim_s: float, *more) -> None:
        """The autopilot's ``handler(*arguments, sim_s, *more)``, its replies sent; a
        message it chokes on counts as malformed."""
        try:
            replies = handler(*arguments, sim_s, *more)
        except (ValueError, TypeError, OverflowError, AttributeError):
            self._count_malformed()
            return
        for reply in replies:
            self.send(reply, sim_s)

    # --- one step, before and after the plant ------------------------------------------------

    def control(self, sim_s: float) -> bool:
        """The autopilot's command for the coming period (``actuation``) and its events;
        True when the vehicle has just been armed (its flight's noise starts afresh)."""
        actuation, events = self.autopilot.control(sim_s, self.view)
        armed_now = actuation.armed and not self.actuation.armed
        self.actuation = actuation
        for message in events:
            self.send(message, sim_s)
        return armed_now

    def report(self, sim_s: float, state: plant.PlantState, index: int) -> None:
        """After the plant's step: the truth row, the telemetry due, out to the link."""
        if self.truth:
            self._write_truth(sim_s, state, index)
        autopilot = self.autopilot
        for message in autopilot.telemetry(sim_s, self.view):
            self.send(message, sim_s)
            if message.get_type() == "HEARTBEAT":  # the system's other components beside it
                for component_id, heartbeat in autopilot.other_heartbeats():
                    self.send(heartbeat, sim_s, component_id)
        if self.flush(sim_s) and self.lockstep:
            self.answered = False

    def _write_truth(self, sim_s: float, state: plant.PlantState, index: int) -> None:
        a = self.actuation
        mode = self.autopilot.mode_name
        if wire.FAST and _csv_plain(mode):
            # one %-format of the row, not csv's writer over 17 f-strings: 6.5 µs a
            # vehicle-step against 14.1 µs measured (in-process, M = 100)
            self.truth.write_line(
                TRUTH_LINE
                % (
                    sim_s,
                    *state.position_ned_m[index].tolist(),
                    *state.velocity_ned_m_s[index].tolist(),
                    *state.attitude_rad[index].tolist(),
                    a.roll_rad,
                    a.pitch_rad,
                    a.yaw_rad,
                    a.thrust,
                    int(self.autopilot.armed),
                    mode,
                    self.autopilot.landed_state(sim_s, self.view),
                )
            )
            return
        self.truth.write(
            [
                f"{sim_s:.3f}",
                *(f"{x:.6f}" for x in state.position_ned_m[index]),
                *(f"{x:.6f}" for x in state.velocity_ned_m_s[index]),
                *(f"{x:.6f}" for x in state.attitude_rad[index]),
                f"{a.roll_rad:.6f}",
                f"{a.pitch_rad:.6f}",
                f"{a.yaw_rad:.6f}",
                f"{a.thrust:.6f}",
                int(self.autopilot.armed),
                self.autopilot.mode_name,
                self.autopilot.landed_state(sim_s, self.view),
            ]
        )

    def stats(self) -> dict:
        return {
            "counters": dict(self.counters),
            "autopilot": dict(self.autopilot.counters),
            "uplink": asdict(self.uplink.stats),
            "downlink": asdict(self.downlink.stats),
            "signing": None if self.signing is None else self.signing.status(),
        }


@dataclass
class PhaseGroup:
    """Vehicles stepped together: one plant of their N, at its own phase of the period
    (``offset_s`` after the first group's steps, in wall time)."""

    members: list[int]  # indices into Emulator.vehicles
    params: plant.PlantParams
    gusts: list  # (start_s, end_s, params in the gust)
    state: plant.PlantState
    offset_s: float
    position_noise: np.ndarray
    attitude_noise: np.ndarray
    noise_index: np.ndarray
    rows: np.ndarray
    steps: int = 0
    sim_s: float = 0.0


class Emulator:
    """M vehicles (``options.vehicles``) from one process: the plant of each phase group
    (``options.phase_groups``) stepped once per control period for all its vehicles, and a
    ``Vehicle`` shell for each. Each group's plant step costs 0.2-0.35 ms on a cold cache:
    100 vehicles flown by the daemon (bench_fleet) took 59 % of a core in 5, 41 % in one."""

    def __init__(self, scenario: Scenario, options: EmulatorOptions) -> None:
        self.scenario = scenario
        self.options = options
        count = options.vehicles
        urls = fleet_urls(options.connect, count)
        self.vehicle_params = plant_params(scenario)  # one vehicle: each autopilot's own
        self.step_s = self.vehicle_params.step_s
        # vehicle k's noise, uplink and downlink seeds are children 3k..3k+2 of the
        # scenario's seed: vehicle 0 of a fleet gets what a lone vehicle gets
        seeds = np.random.SeedSequence(scenario.noise.seed).spawn(3 * count)
        system_ids = [options.system_id + k for k in range(count)]
        truths = (
            truth_paths(options.truth_path, system_ids) if options.truth_path else [None] * count
        )
        self.vehicles: list[Vehicle] = []
        try:
            for k in range(count):
                self.vehicles.append(
                    Vehicle(
                        scenario,
                        self.vehicle_params,
                        options,
                        urls[k],
                        system_ids[k],
                        seeds[3 * k : 3 * k + 3],
                        truths[k],
                    )
                )
        except ConfigError:
            for vehicle in self.vehicles:
                vehicle.close()
            raise
        if options.timing_path is not None:
            try:  # refused now, not after the flight
                options.timing_path.write_text("")
            except OSError as error:
                for vehicle in self.vehicles:
                    vehicle.close()
                raise ConfigError(
                    "--timing-out", str(options.timing_path), f"cannot be written: {error.strerror}"
                ) from None
        self.by_fd = {v.fd: v for v in self.vehicles}
        # the vehicles whose uplink can hold a datagram back (latency, reordering): each
        # wake-up delivers what has fallen due (a fault-free link never holds one)
        self.delaying = [v for v in self.vehicles if not v.uplink.transparent]
        count_groups = options.phase_groups
        self.groups = [
            self._group(list(range(g, count, count_groups)), g * self.step_s / count_groups)
            for g in range(count_groups)
        ]
        for g, group in enumerate(self.groups):
            for row, k in enumerate(group.members):
                self.vehicles[k].group, self.vehicles[k].row = g, row
        for k in range(count):
            self._draw_noise(k)
        self.stop_requested = False
        self.idle_s = 0.0  # wall time spent waiting for the link
        # control periods a group skipped whole, late by more than a step (real time):
        # the emulator held behind its clock (a stall, its CPU taken), not the client
        self.periods_skipped = 0
        for group in self.groups:
            self._observe(group)
        self.poller = _Poller([v.fd for v in self.vehicles])

    def _group(self, members: list[int], offset_s: float) -> PhaseGroup:
        n = len(members)
        params = dataclasses.replace(self.vehicle_params, vehicles=n)
        initial = self.scenario.initial
        # a gust is the constant disturbance plus the gust's, for its window (all vehicles)
        base = np.asarray(self.scenario.disturbance.accel_ned_m_s2)
        gusts = [
            (
                g.start_s,
                g.start_s + g.duration_s,
                dataclasses.replace(params, disturbance_accel_m_s2=tuple(base + g.accel_ned_m_s2)),
            )
            for g in self.scenario.disturbance.gusts
        ]
        return PhaseGroup(
            members,
            params,
            gusts,
            plant.initial_state(
                params, initial.position_ned_m, math.radians(initial.yaw_deg), hovering=False
            ),
            offset_s,
            np.empty((NOISE_BLOCK, n, 3)),
            np.empty((NOISE_BLOCK, n, 2)),
            np.zeros(n, dtype=int),
            np.arange(n),
        )

    @property
    def sim_s(self) -> float:
        """The simulated time of the first group (the others are a step behind at most)."""
        return self.groups[0].sim_s

    @property
    def steps(self) -> int:
        return self.groups[0].steps

    # --- noise and the plant --------------------------------------------------------------

    def _draw_noise(self, k: int) -> None:
        """Vehicle k's next block of noise, from its own generator."""
        vehicle = self.vehicles[k]
        group, row = self.groups[vehicle.group], vehicle.row
        position, attitude = plant.draw_noise(vehicle.noise_rng, self.vehicle_params, NOISE_BLOCK)
        group.position_noise[:, row] = position[:, 0]
        group.attitude_noise[:, row] = attitude[:, 0]
        group.noise_index[row] = 0

    def _observe(self, group: PhaseGroup) -> None:
        out = plant.observe(
            group.params, group.state, group.position_noise[group.noise_index, group.rows]
        )
        vehicles = self.vehicles
        for k, position, velocity, attitude, on_ground in zip(
            group.members,
            out.position_ned_m,
            out.velocity_ned_m_s,
            out.attitude_rad,
            out.on_ground.tolist(),
            strict=True,
        ):  # each a row of the group's arrays, as indexing gives it
            vehicles[k].view = VehicleView(position, velocity, attitude, on_ground)

    def step(self, group: PhaseGroup | None = None) -> None:
        """One control period of ``group`` (None: every group, as in lockstep): its
        autopilots decide, the plant moves its vehicles, their telemetry goes out."""
        for one in self.groups if group is None else (group,):
            self._step(one)

    def _step(self, group: PhaseGroup) -> None:
        count = len(group.members)
        actuations = []
        sim_s = group.sim_s
        for k in group.members:
            vehicle = self.vehicles[k]
            if vehicle.control(sim_s):
                # each flight's noise starts afresh at arming, from the seed and the flight's
                # number: how long the vehicle idled first (wall time, before a lockstep
                # client engaged) does not change what a flight sees — lockstep flights repeat
                vehicle.noise_rng = np.random.default_rng(vehicle.noise_seed.spawn(1)[0])
                self._draw_noise(k)
            a = vehicle.actuation
            actuations.append((a.roll_rad, a.pitch_rad, a.yaw_rad, a.thrust, a.armed))
        # one array of all the rows, not a column written per vehicle (≈ 1 µs each)
        commands = np.array(actuations, dtype=float).reshape(count, 5).T
        command = plant.PlantCommand(
            commands[0], commands[1], commands[2], commands[3], commands[4] != 0.0
        )
        params = next((p for start, end, p in group.gusts if start <= sim_s < end), group.params)
        group.state = plant.step(
            params, group.state, command, group.attitude_noise[group.noise_index, group.rows]
        )
        group.steps += 1
        group.sim_s = group.steps * self.step_s
        group.noise_index += 1
        for row in np.flatnonzero(group.noise_index >= NOISE_BLOCK):
            self._draw_noise(group.members[int(row)])
        self._observe(group)
        for row, k in enumerate(group.members):
            self.vehicles[k].report(group.sim_s, group.state, row)

    # --- the loop -------------------------------------------------------------------------

    def _take(self, ready_fds) -> None:
        """Read the vehicles whose sockets are ready; deliver what their uplinks held back."""
        for fd in ready_fds:
            vehicle = self.by_fd[fd]
            vehicle.read(self.groups[vehicle.group].sim_s)
        if not self.delaying:
            return
        ready = set(ready_fds)
        for vehicle in self.delaying:
            if vehicle.fd not in ready and vehicle.uplink.holds_back:
                vehicle.deliver(self.groups[vehicle.group].sim_s)

    def _wait(self, timeout_s: float) -> None:
        waited_from = time.perf_counter()
        ready = self.poller.wait(max(0.0, timeout_s))
        self.idle_s += time.perf_counter() - waited_from
        self._take(ready)

    def _waiting(self) -> list[Vehicle]:
        """The engaged vehicles whose controllers have not answered the last state yet."""
        sim_s = self.sim_s
        return [v for v in self.vehicles if not v.answered and v.engaged(sim_s)]

    def _done(self) -> bool:
        duration = self.options.duration_s
        return duration is not None and min(g.sim_s for g in self.groups) >= duration

    def run(self) -> dict:
        started = time.perf_counter()
        cpu_started = time.process_time()
        period = self.step_s / (self.options.speed or 1.0)
        ceiling = self.options.speed is not None  # in lockstep too: no faster than --speed
        next_step = started + period
        # in real time, group g steps g/G of a period after group 0
        group_next = [
            started + period + g.offset_s / (self.options.speed or 1.0) for g in self.groups
        ]
        for vehicle in self.vehicles:
            vehicle.send(vehicle.autopilot.heartbeat(), self.sim_s)
            vehicle.flush(self.sim_s)
        try:
            while not self.stop_requested:
                if self._done():
                    break
                if self.options.lockstep and any(v.engaged(self.sim_s) for v in self.vehicles):
                    waited_from = time.perf_counter()
                    waiting = self._waiting()
                    if not waiting:  # no wait: still take what has arrived meanwhile
                        self._take(self.poller.wait(0.0))
                    while waiting and not self.stop_requested:
                        remaining = self.options.lockstep_timeout_s - (
                            time.perf_counter() - waited_from
                        )
                        if remaining <= 0:
                            # a controller that misses an answer is no longer driving the
                            # clock: pace in real time until its next setpoint
                            for vehicle in waiting:
                                vehicle.counters["lockstep_timeouts"] += 1
                                vehicle.last_setpoint_datagram_s = -math.inf
                            break
                        self._wait(remaining)
                        waiting = self._waiting()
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
                    group_next = [next_step] * len(self.groups)
                    continue
                g = min(range(len(self.groups)), key=group_next.__getitem__)
                now = time.perf_counter()
                if now < group_next[g]:
                    self._wait(group_next[g] - now)
                    continue
                # due already: what arrived meanwhile is read first, as an autopilot's own
                # receive thread would have. Read only while waiting, an emulator held
                # behind (its CPU taken by SCHED_RR workers) stepped 0.6 s of its vehicles
                # on their last setpoint and failed 56 of 100 to PX4's offboard loss
                self._take(self.poller.wait(0.0))
                self.step(self.groups[g])
                # late by over a step (a stall, or leaving lockstep): no catch-up burst —
                # the periods missed are skipped whole, so the group keeps its phase (set
                # to a step before now, every group of a fleet stopped 200 ms had stepped
                # in one burst ever after)
                group_next[g] += period
                behind_s = time.perf_counter() - period - group_next[g]
                if behind_s > 0:
                    skipped = math.ceil(behind_s / period)
                    group_next[g] += period * skipped
                    self.periods_skipped += skipped
                next_step = min(group_next)
        finally:
            self.poller.close()
            for vehicle in self.vehicles:
                vehicle.close()
        wall_s = time.perf_counter() - started
        return self.summary(wall_s, time.process_time() - cpu_started)

    def timing(self) -> dict | list[dict]:
        """The outside view of each vehicle's controller (``sim_bridge.timing``): one dict
        for one vehicle, a list in system-id order for a fleet."""
        timings = [v.timing.summary() for v in self.vehicles]
        return timings[0] if len(timings) == 1 else timings

    def summary(self, wall_s: float, cpu_s: float) -> dict:
        """The summary printed at exit. One vehicle: its counters and link statistics; a
        fleet: their sums, and each vehicle's under ``per_vehicle``."""
        stats = [v.stats() for v in self.vehicles]
        fleet = len(self.vehicles) > 1
        head = {"event": "emulator_stopped", "flavour": self.vehicles[0].autopilot.flavour}
        if fleet:
            head["vehicles"] = len(self.vehicles)
        totals = stats[0]
        if fleet:
            totals = {
                key: dict(sum((Counter(s[key]) for s in stats), Counter()))
                for key in ("counters", "autopilot")
            } | {
                key: {f: sum(s[key][f] for s in stats) for f in stats[0][key]}
                for key in ("uplink", "downlink")
            }
        summary = {
            **head,
            "steps": self.steps,
            "sim_s": round(self.sim_s, 3),
            "wall_s": round(wall_s, 3),
            "speed_x": round(self.sim_s / wall_s, 2) if wall_s > 0 else None,
            # what the emulator alone could do: simulated time per wall second it was busy
            "busy_speed_x": round(self.sim_s / (wall_s - self.idle_s), 2)
            if wall_s > self.idle_s
            else None,
            # the CPU it used (busy_speed_x's busy time also counts being descheduled)
            "cpu_s": round(cpu_s, 3),
            "periods_skipped": self.periods_skipped,
            **totals,
        }
        if fleet:
            summary["per_vehicle"] = [
                {"system_id": v.system_id, "connect": v.url, **s}
                for v, s in zip(self.vehicles, stats, strict=True)
            ]
        summary["timing"] = self.timing()
        return summary


class _Poller:
    """Readiness of all the vehicles' sockets in one call (epoll where there is one)."""

    def __init__(self, fds: list[int]) -> None:
        self.fds = fds
        self.epoll = None
        if hasattr(select, "epoll"):
            self.epoll = select.epoll()
            for fd in fds:
                self.epoll.register(fd, select.EPOLLIN)

    def wait(self, timeout_s: float) -> list[int]:
        try:
            if self.epoll is not None:
                return [fd for fd, _ in self.epoll.poll(timeout_s)]
            return select.select(self.fds, [], [], timeout_s)[0]
        except (OSError, ValueError):
            time.sleep(timeout_s)
            return list(self.fds)

    def close(self) -> None:
        if self.epoll is not None:
            self.epoll.close()


def run_emulator(scenario: Scenario, options: EmulatorOptions) -> dict:
    """Run until SIGINT/SIGTERM or the duration; print the start and the summary on stderr
    (and the timing to ``options.timing_path``)."""
    emulator = Emulator(scenario, options)

    def stop(signum, frame) -> None:
        emulator.stop_requested = True

    previous = {s: signal.signal(s, stop) for s in (signal.SIGINT, signal.SIGTERM)}
    started = {
        "event": "emulator_started",
        "connect": options.connect,
        "flavour": scenario.autopilot.flavour,
        "system_id": options.system_id,
        "lockstep": options.lockstep,
        "speed": options.speed,
    }
    if options.vehicles > 1:
        started["vehicles"] = options.vehicles
    print(json.dumps(started), file=sys.stderr, flush=True)
    try:
        summary = emulator.run()
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)
    if options.timing_path is not None:
        options.timing_path.write_text(json.dumps(summary["timing"]) + "\n")
    print(json.dumps(summary), file=sys.stderr, flush=True)
    return summary
