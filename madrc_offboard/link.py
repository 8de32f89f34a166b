"""One MAVLink link to one vehicle, on the asyncio loop.

Choice (issue 4): pymavlink opens the transport — so every connection string it
knows works, ``udpin:``, ``udpout:``, ``tcp:``, a serial device — and frames and
parses; the event loop watches the connection's file descriptor
(``loop.add_reader``) and parses each datagram on the loop's own thread the
moment it is readable. No reader thread, so no hand-over queue and no lock, and
the message is in the controller's hands with nothing but the loop's wake-up
between the socket and the tick. ``benchmarks/bench_link.py`` (200 Hz of
LOCAL_POSITION_NED over loopback UDP from another process, a 50 Hz controller
tick on the loop) measured send-to-callback p50 180 µs, p99 0.38–0.39 ms with
``add_reader``; a reader thread handing over with ``call_soon_threadsafe`` gave
p50 190–260 µs, p99 0.54–0.75 ms — the thread switch on every message. The
price is that parsing happens on the loop: 5–8 µs a message with pymavlink's
Python codec, well under 0.1 % of a 20 ms period at 50 Hz.

Commands are retried a bounded number of times; a mode or arming change counts
as done when the vehicle's HEARTBEAT shows it, even if every ACK was lost.

Signing (``madrc_offboard.signing``): with a key every frame out is signed and every
frame in is checked by pymavlink's parser with our check put on it; what
``security.signing`` refuses comes back as BAD_DATA "Invalid signature" and is counted
by reason and kind in ``signing.status()``, not as malformed. Without a key the receive
path is what it was: no check, no count, one ``is None`` test per message.
"""

from __future__ import annotations

import asyncio
import math
import socket
import struct
import time
from collections import Counter
from collections.abc import Callable

from .mavlink import (
    attitude_target_frame,
    decode_frames,
    mavlink,
    open_connection,
    pack,
    parse_datagram,
)
from .records import RecordFile
from .signing import INVALID_SIGNATURE, Signing, strip_signature

ACCEPTED = (mavlink.MAV_RESULT_ACCEPTED,)
IN_PROGRESS = mavlink.MAV_RESULT_IN_PROGRESS  # not an answer yet: the final ACK follows
IN_PROGRESS_PATIENCE = 10.0  # × the command timeout, for the final ACK after IN_PROGRESS
RETRYABLE = (mavlink.MAV_RESULT_TEMPORARILY_REJECTED,)
PEER_SILENT_S = 3.0  # UDP: silence of the vehicle's address before another may replace it
# HEARTBEATs that never come from the autopilot, whatever their autopilot field says
NOT_AUTOPILOTS = frozenset(
    (
        mavlink.MAV_TYPE_GCS,
        mavlink.MAV_TYPE_GIMBAL,
        mavlink.MAV_TYPE_CAMERA,
        mavlink.MAV_TYPE_ONBOARD_CONTROLLER,
        mavlink.MAV_TYPE_ADSB,
        mavlink.MAV_TYPE_ANTENNA_TRACKER,
        mavlink.MAV_TYPE_SERVO,
        mavlink.MAV_TYPE_ODID,
        mavlink.MAV_TYPE_BATTERY,
        mavlink.MAV_TYPE_PARACHUTE,
        mavlink.MAV_TYPE_LOG,
        mavlink.MAV_TYPE_OSD,
        mavlink.MAV_TYPE_IMU,
        mavlink.MAV_TYPE_GPS,
        mavlink.MAV_TYPE_WINCH,
    )
)
RESULT_NAMES = {
    value: name[len("MAV_RESULT_") :]
    for name, value in vars(mavlink).items()
    if name.startswith("MAV_RESULT_") and isinstance(value, int) and not name.endswith("ENUM_END")
}


SO_TIMESTAMPNS = getattr(socket, "SO_TIMESTAMPNS", 35)  # Linux; SCM_TIMESTAMPNS the same
STAMP_BUFFER = socket.CMSG_SPACE(16)  # one struct timespec
TIMESPEC = struct.Struct("@qq")


# a datagram read this soon after it arrived has nothing of its vehicle's 50 Hz stream
# behind it; one that waited longer (the process was held) may: the socket is drained,
# and the tick answers the newest sample
DRAINED_WITHIN_S = 0.005


def _arrival(ancillary) -> float:
    """When a datagram arrived, on the monotonic clock: the kernel's receive stamp
    (SO_TIMESTAMPNS, CLOCK_REALTIME) where there is one, so that a sample that waited in
    the socket while this process was not running — another worker had the core — is
    seen as late as it is: the tick's latency and the tick budget's lateness count it."""
    now = time.monotonic()
    for level, kind, payload in ancillary:
        if level == socket.SOL_SOCKET and kind == SO_TIMESTAMPNS and len(payload) >= 16:
            seconds, nanoseconds = TIMESPEC.unpack_from(payload)
            waited = time.time() - (seconds + nanoseconds * 1e-9)
            return now - min(max(waited, 0.0), 1.0)  # a stepped wall clock: at most 1 s
    return now


class LinkError(RuntimeError):
    """The link could not be opened or a command could not be carried out."""


class CommandRefused(LinkError):
    def __init__(self, command: str, result: int) -> None:
        self.command = command
        self.result = result
        super().__init__(f"{command} refused by the vehicle: {RESULT_NAMES.get(result, result)}")


class CommandTimeout(LinkError, TimeoutError):
    def __init__(self, command: str, attempts: int) -> None:
        self.command = command
        super().__init__(f"{command}: no answer after {attempts} attempts")


class Tlog(RecordFile):
    """Every message in and out, pymavlink's tlog format (8-byte big-endian µs, then the
    frame), readable by mavlogdump.py. Whole frames only reach the file
    (``records.RecordFile``); its ``FlightLog`` flushes it with control.csv."""

    def write(self, frame: bytes) -> None:
        self.pending.append(struct.pack(">Q", int(time.time() * 1e6)) + frame)


class VehicleLink:
    """The link: receive (dispatching to ``on_message``), send, command with retries."""

    def __init__(
        self,
        url: str,
        source_system: int,
        source_component: int,
        target_system: int,
        on_message: Callable[[object, float], None],
        target_component: int = 0,
        signing: Signing | None = None,
    ) -> None:
        """``signing``: sign and check with this key and mode (None: no signing)."""
        self.url = url
        self.source_system = source_system
        self.source_component = source_component
        self.target_system = target_system  # 0: adopt the first autopilot heard
        self.target_component = target_component  # 0: likewise, its component
        self.on_message = on_message
        self.counters: Counter[str] = Counter()
        self.tlog: Tlog | None = None
        self.connection = None
        self._acks: dict[int, asyncio.Future] = {}
        self._in_progress: set[int] = set()  # commands the vehicle said it is carrying out
        self._loop: asyncio.AbstractEventLoop | None = None
        self.busy_s = 0.0  # wall time spent reading the link (the tick budget's ground load)
        self.peer = None  # UDP: the vehicle's address, from its HEARTBEAT
        self.peer_heard = -math.inf
        self.signing = signing

    def open(self) -> None:
        """Open the connection (OSError if pymavlink cannot) and start reading it."""
        self.connection, self._datagrams = open_connection(
            self.url, self.source_system, self.source_component
        )
        if self.signing is not None:
            self.signing.attach(self.connection.mav)
        if self._datagrams:  # each datagram's arrival: the kernel's stamp (``_arrival``)
            try:
                self.connection.port.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMPNS, 1)
            except OSError:
                pass
        self._loop = asyncio.get_running_loop()
        self._loop.add_reader(self.connection.fd, self._readable)

    def close(self) -> None:
        if self.signing is not None:
            self.signing.maybe_save(force=True)
        if self.connection is not None and self._loop is not None:
            self._loop.remove_reader(self.connection.fd)
            self.connection.close()
            self.connection = None
        for future in self._acks.values():
            if not future.done():
                future.cancel()

    # --- receiving ----------------------------------------------------------------------

    def _readable(self) -> None:
        started = time.perf_counter()
        try:
            self._read_all()
        finally:
            self.busy_s += time.perf_counter() - started

    def _read_all(self) -> None:
        while self.connection is not None:
            try:
                if self._datagrams:  # where it came from, too (pymavlink's recv drops it)
                    data, ancillary, _, address = self.connection.port.recvmsg(65535, STAMP_BUFFER)
                    arrived = _arrival(ancillary)
                else:
                    data, address = self.connection.recv(65535), None
                    arrived = time.monotonic()
            except BlockingIOError:
                return
            except OSError:
                self.counters["read_errors"] += 1
                return
            if not data:
                return
            mav = self.connection.mav
            messages = None
            if self._datagrams and mav.signing.secret_key is None:  # a whole-frame fast path
                messages = decode_frames(data)
            if messages is None:  # anything unusual: pymavlink judges it
                messages = parse_datagram(mav, data, self._datagrams)
            if messages is None:  # a hostile frame must not stop the link
                self.counters["malformed"] += 1
                continue
            if self.signing is not None:  # who sent what it refused, from any address
                self.signing.note_refused(messages)
            if address is not None and not self._from_vehicle(address, messages, arrived):
                self.counters["foreign_datagrams"] += 1
                continue
            sample = False
            for message in messages:
                sample = self._dispatch(message, arrived) or sample
            if sample and time.monotonic() - arrived < DRAINED_WITHIN_S:
                # a position read as it came: its tick runs on the loop's next turn,
                # before anything queued behind it is read (the selector, level-triggered,
                # reports the socket again). The drain's last read, the empty one, is off
                # the sample's path — most often not made at all (a vehicle's period is
                # one datagram): 1084 of a ramp's 2169 reads were that one (strace)
                return

    def _from_vehicle(self, address, messages, arrived: float) -> bool:
        """UDP: only the vehicle's address is listened to, and only it is sent to.

        pymavlink's ``udpin`` would answer every address that ever sent a datagram —
        garbage included — and take messages from any of them. The address is pinned
        to the one the vehicle's HEARTBEAT came from, and re-pinned only after
        PEER_SILENT_S without a datagram from it (the vehicle restarted elsewhere).
        """
        if address == self.peer:
            self.peer_heard = arrived
            return True
        if self.peer is not None and arrived - self.peer_heard < PEER_SILENT_S:
            return False
        if not any(
            self._is_vehicle_heartbeat(m) and (self.signing is None or self.signing.may_pin(m))
            for m in messages
        ):
            return False
        self.peer, self.peer_heard = address, arrived
        if self.connection.udp_server:
            self.connection.clients = {address}
            self.connection.clients_last_alive = {address: time.time()}
        return True

    def _is_vehicle_heartbeat(self, message) -> bool:
        """An autopilot's HEARTBEAT — of the configured system and component, if they are
        configured; a gimbal's, a camera's, a companion computer's or a GCS's is not."""
        return (
            message.get_type() == "HEARTBEAT"
            and message.autopilot != mavlink.MAV_AUTOPILOT_INVALID
            and message.type not in NOT_AUTOPILOTS
            and (self.target_system == 0 or message.get_srcSystem() == self.target_system)
            and (self.target_component == 0 or message.get_srcComponent() == self.target_component)
        )

    def _dispatch(self, message, arrived: float) -> bool:
        """Messages of the autopilot alone reach ``on_message``. Its system may hold other
        components (a gimbal, a camera, a companion computer, a second GCS) whose
        HEARTBEATs would otherwise read as the vehicle disarming or changing mode; what
        they send is counted and dropped — their STATUSTEXTs excepted, for the log. True
        where it handed on the vehicle's LOCAL_POSITION_NED (its sample)."""
        kind = message.get_type()
        if kind == "BAD_DATA":
            if self.signing is None or message.reason != INVALID_SIGNATURE:
                self.counters["malformed"] += 1  # else counted by the signing already
            return False
        if (
            self.signing is not None
            and not message.get_signed()
            and not self.signing.admit_unsigned(message)
        ):
            return False
        source = message.get_srcSystem()
        if self.target_system == 0 or self.target_component == 0:
            if self._is_vehicle_heartbeat(message):
                self.target_system = source
                self.target_component = message.get_srcComponent()
            else:
                return False
        if source != self.target_system:
            self.counters["other_systems"] += 1
            return False
        if message.get_srcComponent() != self.target_component and kind != "STATUSTEXT":
            self.counters["other_components"] += 1
            return False
        if self.tlog is not None and kind != "SETUP_SIGNING":  # a key stays out of logs
            frame = bytes(message.get_msgbuf())
            self.tlog.write(frame if self.signing is None else strip_signature(frame))
        self.counters["messages_in"] += 1
        if kind == "COMMAND_ACK" and self._ours(message):
            future = self._acks.get(message.command)
            if message.result == IN_PROGRESS:
                self.counters["command_in_progress"] += 1
                self._in_progress.add(message.command)
            elif future is not None and not future.done():
                future.set_result(message.result)
        self.on_message(message, arrived)
        return kind == "LOCAL_POSITION_NED"

    def _ours(self, ack) -> bool:
        """An ACK for us: MAVLink 2 ACKs name the commander (0 where the sender did
        not fill it in); one to another GCS on a shared link is not our answer."""
        target_system = getattr(ack, "target_system", 0)
        target_component = getattr(ack, "target_component", 0)
        return target_system in (0, self.source_system) and target_component in (
            0,
            self.source_component,
        )

    # --- sending -----------------------------------------------------------------------------

    def send(self, message) -> None:
        if self.connection is None:
            return
        if self.signing is not None:
            self.signing.stamp()
        self._write(pack(self.connection.mav, message))

    def _write(self, data: bytes) -> None:
        try:
            self.connection.write(data)
        except OSError:
            self.counters["write_errors"] += 1
            return
        if self.tlog is not None:
            self.tlog.write(data if self.signing is None else strip_signature(data))

    def heartbeat(self) -> None:
        """The GCS HEARTBEAT (1 Hz); the signing timestamp is persisted from here."""
        if self.signing is not None:
            self.signing.maybe_save()
        self.send(
            mavlink.MAVLink_heartbeat_message(
                mavlink.MAV_TYPE_GCS,
                mavlink.MAV_AUTOPILOT_INVALID,
                0,
                0,
                mavlink.MAV_STATE_ACTIVE,
                3,
            )
        )

    def attitude_target(self, boot_ms: int, quaternion, thrust: float) -> None:
        """SET_ATTITUDE_TARGET, type_mask 0b00000111: attitude and thrust, no body rates
        (framed directly, ``mavlink.attitude_target_frame``: every vehicle, every tick)."""
        if self.connection is None:
            return
        if self.signing is not None:
            self.signing.stamp()
        self._write(
            attitude_target_frame(
                self.connection.mav,
                boot_ms & 0xFFFFFFFF,
                self.target_system,
                self.target_component,
                0b00000111,
                [float(c) for c in quaternion],
                float(thrust),
            )
        )

    def command_long(self, command: int, params: tuple[float, ...], confirmation: int = 0) -> None:
        """COMMAND_LONG to the vehicle, once, its params padded to seven with zeros."""
        values = (*params, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)[:7]
        self.send(
            mavlink.MAVLink_command_long_message(
                self.target_system, self.target_component, command, confirmation, *values
            )
        )

    async def command(
        self,
        name: str,
        command: int,
        params: tuple[float, ...],
        timeout_s: float,
        retries: int,
        done: Callable[[], bool] | None = None,
        retry_rejected: bool = True,
    ) -> int:
        """COMMAND_LONG with bounded retries; returns the accepting result.

        ``done`` (e.g. "the heartbeat shows OFFBOARD") also ends it successfully — the
        state, not the ACK, is what counts. TEMPORARILY_REJECTED is retried; any
        other refusal raises CommandRefused; silence raises CommandTimeout.
        IN_PROGRESS is not an answer: the command is not resent, and its final ACK is
        awaited up to IN_PROGRESS_PATIENCE timeouts. ``retry_rejected=False``: a
        TEMPORARILY_REJECTED raises at once, for the caller that paces its own retries
        (PX4 answers a disarm its land detector does not allow so).
        """
        last_refusal = None
        for attempt in range(retries + 1):
            if done is not None and done():
                return mavlink.MAV_RESULT_ACCEPTED
            future = asyncio.get_running_loop().create_future()
            self._acks[command] = future
            self._in_progress.discard(command)
            self.command_long(command, params, min(attempt, 255))
            result = await self._wait(future, timeout_s, done)
            if result is None and command in self._in_progress:  # under way: wait for its end
                result = await self._wait(future, IN_PROGRESS_PATIENCE * timeout_s, done)
            if result is None:
                self.counters["command_timeouts"] += 1
                continue
            if result in ACCEPTED:
                return result
            last_refusal = result
            if result not in RETRYABLE or not retry_rejected:
                raise CommandRefused(name, result)
            self.counters["command_rejections"] += 1
            await asyncio.sleep(timeout_s)
        if done is not None and done():
            return mavlink.MAV_RESULT_ACCEPTED
        if last_refusal is not None:
            raise CommandRefused(name, last_refusal)
        raise CommandTimeout(name, retries + 1)

    async def _wait(self, future: asyncio.Future, timeout_s: float, done) -> int | None:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if future.done():
                return future.result()
            if done is not None and done():
                return mavlink.MAV_RESULT_ACCEPTED
            try:
                return await asyncio.wait_for(asyncio.shield(future), min(0.02, timeout_s))
            except TimeoutError:
                continue
        return future.result() if future.done() else None
