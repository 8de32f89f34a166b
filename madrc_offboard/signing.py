"""MAVLink 2 message signing: the key file, the timestamp, and what is let in.

The MAVLink signing specification (mavlink.io/en/guide/message_signing.html): a signed
frame carries 13 more bytes — a link id, a 48-bit timestamp in 10 µs units since
2015-01-01 GMT, and the first 6 bytes of SHA-256(secret key + header + payload + CRC +
link id + timestamp). A receiver keeps the last timestamp of each stream
(link id, system, component) and refuses one that does not go forward; a stream it has
never seen is accepted only if its timestamp is at most one minute behind the
receiver's own. The sender's timestamp must never go backwards, across restarts too.

pymavlink signs and checks, with two faults that matter here:

- ``MAVLink.check_signature`` records a stream's timestamp *before* it compares the
  signature, so one forged frame with a far-future timestamp and a wrong signature
  would lock out the true vehicle's stream for good (every later genuine frame reads
  as a replay). mavlink's C library (``mavlink_signature_check``) compares the
  signature first. ``Signing.attach`` puts our own check, in the C library's order, on
  the ``MAVLink`` object.
- Its outgoing timestamp only counts messages (+1 each), so after an hour it is an
  hour behind the wall clock, and a vehicle that restarts (its streams forgotten, its
  own timestamp from GPS time) refuses our stream as more than a minute old.
  ``Signing.stamp`` keeps it at max(next, now) before each frame.

Which incoming frames are let in (``security.signing``): ``required`` refuses unsigned
and badly signed ones; ``optional`` accepts unsigned ones and counts them — except in
the name of a sender already heard signed — and refuses badly signed ones (a frame that
claims a signature and fails it is forged or under the wrong key — never better than an
unsigned one). Refused frames come back from the parser as BAD_DATA "Invalid signature"
(DESIGN.md, pitfalls) and are counted here, by reason and by message kind: ``unsigned``,
``bad_signature`` (the signature does not match our key), ``replayed`` (a good signature
whose timestamp does not go forward on its stream: a captured frame sent again),
``old_timestamp`` (a good signature on a new stream more than a minute behind our
clock).

The timestamp is persisted next to the key (``NAME.key.timestamp``), written
atomically every ``SAVE_EVERY_S`` and at close; a restart begins at
max(now, persisted + ``RESTART_MARGIN_S``) — the margin covers what was sent after
the last save (ArduPilot does the same: saves every 30 s, restarts 60 s ahead). The
streams heard are persisted with it, so that a replay after our restart is refused too.
"""

from __future__ import annotations

import hashlib
import os
import re
import secrets
import stat
import time
from collections import Counter
from pathlib import Path

from .mavlink import mavlink

MODES = ("off", "optional", "required")
EPOCH_2015_S = 1420070400  # the signing epoch, in Unix seconds
UNITS_PER_S = 100_000  # the timestamp counts 10 µs
NEW_STREAM_WINDOW = 60 * UNITS_PER_S  # a new stream may be at most a minute behind us
SAVE_EVERY_S = 5.0
RESTART_MARGIN_S = 60.0
KEY_BYTES = 32
KEY_HEX = re.compile(r"[0-9a-fA-F]{64}")
SIGNED_FLAG = mavlink.MAVLINK_IFLAG_SIGNED
SIGNATURE_BYTES = mavlink.MAVLINK_SIGNATURE_BLOCK_LEN  # 13
INVALID_SIGNATURE = "Invalid signature"  # the BAD_DATA reason of a frame refused here
REASONS = ("unsigned", "bad_signature", "replayed", "old_timestamp")


class KeyFileError(ValueError):
    """A key file that cannot be used; ``reason`` says why (for a ConfigError)."""

    def __init__(self, path: Path, reason: str) -> None:
        self.path = path
        self.reason = reason
        super().__init__(f"{path}: {reason}")


def timestamp_now(wall_s: float | None = None) -> int:
    """The signing timestamp of ``wall_s`` (default: now): 10 µs units since 2015."""
    wall_s = time.time() if wall_s is None else wall_s
    return max(0, int((wall_s - EPOCH_2015_S) * UNITS_PER_S))


def message_name(message_id: int) -> str:
    kind = mavlink.mavlink_map.get(message_id)
    return kind.msgname if kind is not None else f"MSG_{message_id}"


def fingerprint(key: bytes) -> str:
    """A short name of a key that does not reveal it: SHA-256 of the key, 8 bytes."""
    return ":".join(f"{b:02x}" for b in hashlib.sha256(key).digest()[:8])


# --- the key file ------------------------------------------------------------------------


def read_key(path: str | Path) -> bytes:
    """The 32-byte key in ``path`` (64 hex characters, a newline allowed); KeyFileError
    if it is missing, unreadable, not a regular file, readable or writable by group or
    others, or not 64 hex characters."""
    path = Path(path).expanduser()
    try:
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_NOFOLLOW", 0))
    except FileNotFoundError:
        raise KeyFileError(path, "does not exist (madrc-offboard keys new makes one)") from None
    except OSError as error:
        reason = "is a symbolic link" if error.errno == 40 else error.strerror  # ELOOP
        raise KeyFileError(path, f"cannot be read: {reason}") from None
    try:
        info = os.fstat(fd)
        if not stat.S_ISREG(info.st_mode):
            raise KeyFileError(path, "is not a regular file")
        if info.st_mode & 0o077:
            raise KeyFileError(
                path,
                f"has mode {stat.S_IMODE(info.st_mode):04o}: group or others may read it "
                "(chmod 600 it, and make a new key if others could have read it)",
            )
        text = os.read(fd, 4096).decode("ascii", errors="replace").strip()
    finally:
        os.close(fd)
    if not KEY_HEX.fullmatch(text):
        raise KeyFileError(
            path, f"must hold 64 hex characters (32 bytes), found {len(text)} characters"
        )
    return bytes.fromhex(text)


def write_new_key(path: str | Path, force: bool = False) -> bytes:
    """A new random key (``secrets``) written to ``path`` as 64 hex characters and a
    newline, mode 0600 from its creation (O_EXCL, never world-readable, not even
    briefly). An existing file is refused (FileExistsError) unless ``force``: then the
    new key is written beside it and renamed over it, so that no half-written key is
    ever read, and the key it replaces is kept as ``NAME.key.old`` (``previous_path``):
    a vehicle that holds it takes a SETUP_SIGNING signed with it, on any link, which is
    how ``keys install`` hands it the new one."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True, mode=0o700)
    key = secrets.token_bytes(KEY_BYTES)
    target = path.with_name(f".{path.name}.{secrets.token_hex(4)}.new") if force else path
    flags = os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_NOFOLLOW", 0)
    fd = os.open(target, flags, 0o600)
    try:
        os.fchmod(fd, 0o600)  # the umask can only take bits away; say it anyway
        os.write(fd, (key.hex() + "\n").encode())
        os.fsync(fd)
    finally:
        os.close(fd)
    if force:
        if path.is_file():
            previous = previous_path(path)
            previous.unlink(missing_ok=True)
            os.link(path, previous)  # the key file is there throughout, old then new
        os.replace(target, path)
    return key


def previous_path(key_path: str | Path) -> Path:
    """Where ``keys new --force`` keeps the key it replaced, until ``keys install``."""
    key_path = Path(key_path)
    return key_path.with_name(key_path.name + ".old")


def timestamp_path(key_path: str | Path) -> Path:
    key_path = Path(key_path)
    return key_path.with_name(key_path.name + ".timestamp")


class TimestampStore:
    """What a key's signing must remember across restarts, next to it
    (``NAME.key.timestamp``): our last outgoing timestamp (the first line), then the last
    timestamp of each stream heard with the key (``stream LINK/SYSTEM/COMPONENT T``), so
    that a frame captured before a restart is still a replay after it — the
    specification's rule alone would take, from a stream it has not seen, anything less
    than a minute old. Replaced atomically (written beside, renamed over): a kill at any
    moment leaves the previous or the new file, never a torn one. Links sharing a key
    (one file) merge: each save keeps the larger value of everything."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.saved, self.streams = self.load()

    def load(self) -> tuple[int, dict[tuple[int, int, int], int]]:
        try:
            lines = self.path.read_text().splitlines()
        except OSError:
            return 0, {}
        timestamp, streams = 0, {}
        for number, line in enumerate(lines):
            parts = line.split()
            try:
                if number == 0:
                    timestamp = max(0, int(parts[0]))
                elif len(parts) == 3 and parts[0] == "stream":
                    link, system, component = (int(x) for x in parts[1].split("/"))
                    streams[link, system, component] = int(parts[2])
            except (ValueError, IndexError):
                continue  # a line we cannot read is forgotten, not fatal
        return timestamp, streams

    def save(self, timestamp: int, streams: dict[tuple[int, int, int], int]) -> None:
        on_file, known = self.load()  # another link with this key may have written
        timestamp = max(timestamp, on_file)
        for stream, last in streams.items():
            if last > known.get(stream, -1):
                known[stream] = last
        text = f"{timestamp}\n" + "".join(
            f"stream {link}/{system}/{component} {last}\n"
            for (link, system, component), last in sorted(known.items())
        )
        temporary = self.path.with_name(f".{self.path.name}.{os.getpid()}.new")
        try:
            fd = os.open(temporary, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
            try:
                os.write(fd, text.encode())
            finally:
                os.close(fd)
            os.replace(temporary, self.path)
        except OSError:
            return  # the margin at the next start covers a save that could not be made
        self.saved, self.streams = timestamp, known

    def start(self, wall_s: float | None = None) -> int:
        """Where a restart begins: max(now, persisted + RESTART_MARGIN_S)."""
        persisted, self.streams = self.load()
        margin = int(RESTART_MARGIN_S * UNITS_PER_S) if persisted else 0
        return max(timestamp_now(wall_s), persisted + margin)


# --- a link's signing ---------------------------------------------------------------------


class Signing:
    """Signing on one pymavlink ``MAVLink`` object: signs what it sends, checks what it
    parses (in the C library's order) and counts what it refuses or lets in unsigned.

    ``link_id``: ours on this link (the specification's "channel"; a stream is
    (link id, system, component), so two of our links to one vehicle must differ).
    ``store``: the persisted timestamp (None: not persisted, e.g. the emulator).
    """

    def __init__(
        self, key: bytes, mode: str, link_id: int = 0, store: TimestampStore | None = None
    ) -> None:
        if mode not in ("optional", "required"):
            raise ValueError(f"signing mode must be optional or required, got {mode!r}")
        if len(key) != KEY_BYTES:
            raise ValueError(f"a signing key is {KEY_BYTES} bytes, got {len(key)}")
        self.key = bytes(key)
        self.mode = mode
        self.link_id = link_id & 0xFF
        self.store = store
        self.streams: dict[tuple[int, int, int], int] = {}  # the last timestamp of each
        self.first_in: dict[tuple[int, int, int], int] = {}  # and its first
        self.refused: Counter[tuple[str, str]] = Counter()  # (reason, kind)
        self.accepted_unsigned: Counter[str] = Counter()
        self.refused_from: Counter[str] = Counter()  # "system/component" of refused frames
        self.signed_in = 0
        self.newest_in = 0  # the newest timestamp of a genuine frame
        self.signed_sources: set[tuple[int, int]] = set()  # (system, component) heard signed
        self._failure: str | None = None  # the reason of the check that just failed
        self._saved_at = time.monotonic()
        self.mav = None

    def attach(self, mav) -> None:
        signing = mav.signing
        signing.secret_key = self.key
        signing.sign_outgoing = True
        signing.link_id = self.link_id
        signing.timestamp = self.store.start() if self.store is not None else timestamp_now()
        if self.store is not None:  # the streams heard before a restart stay known
            self.streams.update(self.store.streams)
        signing.allow_unsigned_callback = self._unsigned
        mav.check_signature = self._check  # the instance's, over pymavlink's method
        self.mav = mav

    @property
    def timestamp(self) -> int:
        return self.mav.signing.timestamp if self.mav is not None else 0

    def stamp(self) -> None:
        """Before a frame goes out: the timestamp at least now (it never goes back)."""
        signing = self.mav.signing
        now = timestamp_now()
        if now > signing.timestamp:
            signing.timestamp = now

    def _check(self, msgbuf, source_system: int, source_component: int) -> bool:
        """pymavlink's ``check_signature``, done as the C library does it: the signature
        first, then the stream's timestamp, which is recorded only for a genuine frame."""
        digest = hashlib.sha256(self.key)
        digest.update(msgbuf[:-6])
        if digest.digest()[:6] != msgbuf[-6:]:
            self._failure = "bad_signature"
            return False
        link_id = msgbuf[-13]
        timestamp = int.from_bytes(msgbuf[-12:-6], "little")
        stream = (link_id, source_system, source_component)
        last = self.streams.get(stream)
        signing = self.mav.signing
        if last is not None:
            if timestamp <= last:
                self._failure = "replayed"
                return False
        elif timestamp + NEW_STREAM_WINDOW < max(self.newest_in, timestamp_now()):
            # measured against the clock and what we have heard, not against our own
            # outgoing timestamp: that one starts RESTART_MARGIN_S ahead after a restart
            self._failure = "old_timestamp"
            return False
        if last is None:
            self.first_in[stream] = timestamp
        self.streams[stream] = timestamp
        self.signed_sources.add((source_system, source_component))
        self.signed_in += 1
        if timestamp > self.newest_in:
            self.newest_in = timestamp
        if timestamp > signing.timestamp:  # ours follows the newest genuine one (spec)
            signing.timestamp = timestamp
        return True

    def _unsigned(self, _mav, message_id: int) -> bool:
        """pymavlink's ``allow_unsigned_callback``: asked for every unsigned frame and for
        every signed one whose check failed (``_failure`` says which). Under ``optional``
        an unsigned frame is decoded, and judged by ``admit_unsigned`` once its sender is
        known (the callback is not told it)."""
        reason, self._failure = self._failure or "unsigned", None
        if reason == "unsigned" and self.mode == "optional":
            return True
        self.refused[reason, message_name(message_id)] += 1
        return False

    def note_refused(self, messages: list) -> None:
        """Who sent what was refused (the BAD_DATA "Invalid signature" among ``messages``,
        a datagram's): its system and component, by the frame's header."""
        for message in messages:
            if message.get_type() != "BAD_DATA" or message.reason != INVALID_SIGNATURE:
                continue
            frame = message.data
            if len(frame) >= 10 and frame[0] == 0xFD:
                self.refused_from[f"{frame[5]}/{frame[6]}"] += 1
            elif len(frame) >= 6 and frame[0] == 0xFE:
                self.refused_from[f"{frame[3]}/{frame[4]}"] += 1

    def admit_unsigned(self, message) -> bool:
        """Whether an unsigned message that the parser let through is taken, counted
        either way. ``required``: never (pymavlink hands an unknown message id over before
        any check). ``optional``: unless its sender (system, component) has been heard
        signed — a vehicle that signs sends nothing unsigned, so an unsigned frame in its
        name is forged (the issue's forged positions from the vehicle's own address)."""
        kind = message.get_type()
        source = (message.get_srcSystem(), message.get_srcComponent())
        if self.mode == "optional" and source not in self.signed_sources:
            self.accepted_unsigned[kind] += 1
            return True
        self.refused["unsigned", kind] += 1
        self.refused_from[f"{source[0]}/{source[1]}"] += 1
        return False

    def may_pin(self, heartbeat) -> bool:
        """Whether a HEARTBEAT may pin (or move) the vehicle's address: a signed one, or
        under ``optional`` an unsigned one of a sender never heard signed."""
        return heartbeat.get_signed() or (
            self.mode == "optional"
            and (heartbeat.get_srcSystem(), heartbeat.get_srcComponent()) not in self.signed_sources
        )

    def maybe_save(self, force: bool = False) -> None:
        """Persist the timestamp every SAVE_EVERY_S (and on ``force``: at close)."""
        if self.store is None or self.mav is None:
            return
        now = time.monotonic()
        if force or now - self._saved_at >= SAVE_EVERY_S:
            self._saved_at = now
            self.store.save(self.mav.signing.timestamp, self.streams)

    def refused_total(self) -> int:
        return sum(self.refused.values())

    def status(self) -> dict:
        """For ``status --json`` and the flight log: refused frames by reason, then by
        message kind; unsigned ones let in (optional) by kind."""
        refused: dict[str, dict[str, int]] = {}
        for (reason, kind), count in sorted(self.refused.items()):
            refused.setdefault(reason, {})[kind] = count
        return {
            "mode": self.mode,
            "key_fingerprint": fingerprint(self.key),
            "link_id": self.link_id,
            "timestamp": self.timestamp,
            "signed_in": self.signed_in,
            "refused": refused,
            "refused_total": self.refused_total(),
            "refused_from": dict(sorted(self.refused_from.items())),
            "accepted_unsigned": dict(sorted(self.accepted_unsigned.items())),
            "streams": {
                f"{link}/{system}/{component}": {
                    "first": self.first_in.get((link, system, component)),  # None: before
                    "last": last,  # a restart (persisted)
                }
                for (link, system, component), last in sorted(self.streams.items())
            },
        }

    def detach(self) -> None:
        """Signing off on the ``MAVLink`` object (an all-zero SETUP_SIGNING)."""
        if self.mav is None:
            return
        signing = self.mav.signing
        signing.secret_key = None
        signing.sign_outgoing = False
        signing.allow_unsigned_callback = None
        vars(self.mav).pop("check_signature", None)
        self.mav = None


def verify_frame(key: bytes, frame: bytes) -> bool:
    """Whether ``frame`` (one whole signed MAVLink 2 frame) carries a good signature
    under ``key`` — the signature alone, without the timestamp rule."""
    if len(frame) < 12 + SIGNATURE_BYTES or frame[0] != 0xFD or not frame[2] & SIGNED_FLAG:
        return False
    digest = hashlib.sha256(key)
    digest.update(frame[:-6])
    return digest.digest()[:6] == frame[-6:]


def strip_signature(frame: bytes) -> bytes:
    """A signed frame as it would be unsigned — signature block removed, flag cleared, CRC
    made again — for the flight log: the specification asks that signature data stay
    out of telemetry logs. A frame that is not signed, or whose CRC cannot be made
    again (an unknown message id), is returned as it is."""
    if len(frame) < 12 + SIGNATURE_BYTES or frame[0] != 0xFD or not frame[2] & SIGNED_FLAG:
        return frame
    kind = mavlink.mavlink_map.get(frame[7] | frame[8] << 8 | frame[9] << 16)
    if kind is None:
        return frame
    body = bytearray(frame[: 10 + frame[1]])
    body[2] &= ~SIGNED_FLAG & 0xFF
    crc = mavlink.x25crc(body[1:])
    crc.accumulate(bytes((kind.crc_extra,)))
    return bytes(body) + crc.crc.to_bytes(2, "little")
