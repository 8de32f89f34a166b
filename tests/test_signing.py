"""MAVLink 2 signing (issue 10): keys, the configuration, and flights under attack.

The flights are real: ``madrc-offboard emulator --signing-key`` and ``madrc-offboard fly``
with ``security.signing: required`` as processes on loopback UDP, pymavlink framing on
both ends; the attackers are sockets of this test. What happened is judged from the
emulator's truth (the vehicle's true position) and from both ends' signing counters.
"""

from __future__ import annotations

import json
import os
import select
import socket
import stat
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from flights import fly_command

from madrc_offboard.config import parse_config
from madrc_offboard.demo import free_udp_port
from madrc_offboard.errors import ConfigError
from madrc_offboard.mavlink import mavlink, pack, parse_datagram
from madrc_offboard.signing import (
    NEW_STREAM_WINDOW,
    RESTART_MARGIN_S,
    UNITS_PER_S,
    Signing,
    TimestampStore,
    fingerprint,
    read_key,
    strip_signature,
    timestamp_now,
    timestamp_path,
    write_new_key,
)

PYTHON = [sys.executable, "-m", "madrc_offboard"]
HOVER_MISSION = "takeoff_altitude: 1.0\nsegments:\n  - hold: {duration: %s}\nland: true\n"
FORCE_DISARM = 21196


def run_cli(*args: str, cwd: Path | None = None, env: dict | None = None, umask: int | None = None):
    return subprocess.run(
        [*PYTHON, *args],
        capture_output=True,
        text=True,
        cwd=cwd,
        env={**os.environ, **(env or {})},
        preexec_fn=None if umask is None else (lambda: os.umask(umask)),
        timeout=120,
    )


def signed_config(tmp_path: Path, key: Path, mode: str = "required", extra: str = "") -> Path:
    path = tmp_path / "config.yaml"
    path.write_text(
        "service: {clock: vehicle}\n"
        f"vehicles:\n  - name: alpha\n    signing_key: {key}\n"
        f"security: {{signing: {mode}}}\n{extra}"
    )
    return path


def summary_of(stderr: str) -> dict:
    return next(json.loads(line) for line in stderr.splitlines() if '"emulator_stopped"' in line)


class Emulator:
    """``madrc-offboard emulator`` listening on a free port (``udpin``) with ``flags``."""

    def __init__(self, tmp_path: Path, *flags: str, name: str = "truth") -> None:
        self.port = free_udp_port()
        self.truth_path = tmp_path / f"{name}.csv"
        self.process = subprocess.Popen(
            [
                *PYTHON,
                "emulator",
                "--connect",
                f"udpin:127.0.0.1:{self.port}",
                "--truth",
                str(self.truth_path),
                *flags,
            ],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            text=True,
        )
        self.summary: dict = {}

    def stop(self) -> dict:
        if self.process.poll() is None:
            self.process.terminate()
        _, stderr = self.process.communicate(timeout=30)
        self.summary = summary_of(stderr)
        return self.summary

    def truth(self) -> np.ndarray:
        """time, north, east, down and armed, a row per step."""
        rows = np.genfromtxt(self.truth_path, delimiter=",", names=True, dtype=None, encoding=None)
        return np.column_stack(
            [rows["time_s"], rows["north_m"], rows["east_m"], rows["down_m"], rows["armed"]]
        )


class Fly:
    """``madrc-offboard fly`` towards ``connect``; its structured log is read as it comes,
    so that a test can act when an event (e.g. ``mission_started``) is logged."""

    def __init__(self, tmp_path: Path, config: Path, connect: str, hold_s: float) -> None:
        tmp_path.mkdir(parents=True, exist_ok=True)
        mission = tmp_path / "mission.yaml"
        mission.write_text(HOVER_MISSION % hold_s)
        self.logs = tmp_path / "logs"
        self.process = subprocess.Popen(
            fly_command(mission, config, connect, self.logs, program=tuple(PYTHON)),
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        self.events: list[dict] = []
        self.lines: list[str] = []
        self._stdout: list[str] = []
        # Each pipe has one reader, its own thread: communicate() would read (and close)
        # stderr under the log reader's feet.
        self._readers = [
            threading.Thread(target=self._read_log, daemon=True),
            threading.Thread(
                target=lambda: self._stdout.append(self.process.stdout.read()), daemon=True
            ),
        ]
        for reader in self._readers:
            reader.start()

    def _read_log(self) -> None:
        for line in self.process.stderr:
            self.lines.append(line)
            if line.startswith("{"):
                try:
                    self.events.append(json.loads(line))
                except ValueError:
                    pass

    def wait_event(self, name: str, timeout_s: float = 60.0) -> None:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if any(e.get("event") == name for e in self.events):
                return
            if self.process.poll() is not None:
                break
            time.sleep(0.01)
        raise AssertionError(f"no {name} event: {''.join(self.lines)[-2000:]}")

    def finish(self, timeout_s: float = 120.0) -> tuple[int, str]:
        self.process.wait(timeout=timeout_s)
        for reader, pipe in zip(
            self._readers, (self.process.stderr, self.process.stdout), strict=True
        ):
            reader.join(5)
            if not reader.is_alive():  # a pipe closed under its reader raises in the thread
                pipe.close()
        return self.process.returncode, "".join(self._stdout)

    def meta(self) -> dict:
        (directory,) = sorted(self.logs.glob("*"))
        return json.loads((directory / "meta.json").read_text())


def udp_ports_of(pid: int) -> set[int]:
    """The local ports of a process's UDP sockets (Linux: its fds' inodes in /proc/net/udp)."""
    inodes = set()
    for fd in Path(f"/proc/{pid}/fd").iterdir():
        try:
            target = os.readlink(fd)
        except OSError:
            continue
        if target.startswith("socket:["):
            inodes.add(target[8:-1])
    ports = set()
    for line in Path("/proc/net/udp").read_text().splitlines()[1:]:
        fields = line.split()
        if fields[9] in inodes:
            ports.add(int(fields[1].split(":")[1], 16))
    return ports


def hold_deviation_m(truth: np.ndarray, start_s: float, end_s: float) -> float:
    """The largest distance of the true position from (0, 0, −1) m between two times."""
    window = (truth[:, 0] >= start_s) & (truth[:, 0] <= end_s)
    assert window.sum() > 50, "the hold was not in the truth"
    error = truth[window, 1:4] - np.array([0.0, 0.0, -1.0])
    return float(np.linalg.norm(error, axis=1).max())


def forger(system: int, component: int, key: bytes | None = None) -> mavlink.MAVLink:
    mav = mavlink.MAVLink(None, system, component)
    if key is not None:
        Signing(key, "required", 7).attach(mav)
    return mav


def frame_timestamp(frame: bytes) -> int:
    return int.from_bytes(frame[-12:-6], "little")


class Relay(threading.Thread):
    """A man in the middle that passes everything on unchanged (daemon ↔ vehicle) and keeps
    a copy of the signed frames it saw, by message id: what an eavesdropper captures."""

    def __init__(self, vehicle_port: int) -> None:
        super().__init__(daemon=True)
        self.to_daemon = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.to_daemon.bind(("127.0.0.1", 0))
        self.port = self.to_daemon.getsockname()[1]
        self.to_vehicle = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.to_vehicle.bind(("127.0.0.1", 0))
        self.vehicle = ("127.0.0.1", vehicle_port)
        self.daemon_address = None
        self.captured: dict[str, dict[int, bytes]] = {"daemon": {}, "vehicle": {}}
        self.running = True

    def run(self) -> None:
        while self.running:
            ready, _, _ = select.select([self.to_daemon, self.to_vehicle], [], [], 0.1)
            for sock in ready:
                data, address = sock.recvfrom(65535)
                if sock is self.to_daemon:
                    self.daemon_address = address
                    self.to_vehicle.sendto(data, self.vehicle)
                    self._keep("daemon", data)
                elif self.daemon_address is not None:
                    self.to_daemon.sendto(data, self.daemon_address)
                    self._keep("vehicle", data)

    def _keep(self, side: str, data: bytes) -> None:
        """The first signed frame of each message id (a datagram may hold several)."""
        at = 0
        while at + 12 <= len(data) and data[at] == 0xFD:
            size = 12 + data[at + 1] + (13 if data[at + 2] & 1 else 0)
            frame = data[at : at + size]
            if frame[2] & 1 and len(frame) == size:
                message_id = frame[7] | frame[8] << 8 | frame[9] << 16
                if message_id == 76 and len(frame) >= 40 + 13:  # one COMMAND_LONG of each
                    message_id = (76, frame[38] | frame[39] << 8)  # command (arm, mode...)
                self.captured[side].setdefault(message_id, frame)
            at += size

    def close(self) -> None:
        self.running = False
        self.join(2)
        self.to_daemon.close()
        self.to_vehicle.close()


def send_paced(sock: socket.socket, datagrams: list[bytes], target, batch: int = 20) -> None:
    """``datagrams`` to ``target``, 20 every 4 ms (5000 a second): fast, but not so fast
    that loopback's socket buffer drops much of them — or the genuine stream — on a
    loaded 2-core machine."""
    for start in range(0, len(datagrams), batch):
        for data in datagrams[start : start + batch]:
            sock.sendto(data, target)
        time.sleep(0.004)


def interleaved(*kinds: list[bytes]) -> list[bytes]:
    """One of each kind in turn: if some are dropped, every kind loses alike."""
    return [data for group in zip(*kinds, strict=True) for data in group]


# --- keys ----------------------------------------------------------------------------------


def test_keys_new_show_refuse_overwrite(tmp_path):
    """keys new: 64 hex characters and a newline, mode 0600 even under umask 000, in
    $STATE_DIRECTORY/keys/NAME.key by default; a second new is refused (exit 3) and the
    key kept; --force replaces it; show prints the file, the key and its fingerprint."""
    state = tmp_path / "state"
    env = {"STATE_DIRECTORY": str(state)}
    made = run_cli("keys", "new", "--vehicle", "vehicle1", env=env, umask=0, cwd=tmp_path)
    assert made.returncode == 0, made.stderr
    path = state / "keys" / "vehicle1.key"
    assert stat.S_IMODE(path.stat().st_mode) == 0o600
    assert stat.S_IMODE(path.parent.stat().st_mode) & 0o077 == 0
    text = path.read_text()
    assert len(text) == 65 and text.endswith("\n") and bytes.fromhex(text.strip())
    assert "signing_key" in made.stdout  # the configuration does not name it yet: say so
    again = run_cli("keys", "new", "--vehicle", "vehicle1", env=env, cwd=tmp_path)
    assert again.returncode == 3 and "exists" in again.stderr
    assert path.read_text() == text
    forced = run_cli("keys", "new", "--vehicle", "vehicle1", "--force", env=env, umask=0)
    assert forced.returncode == 0, forced.stderr
    assert path.read_text() != text and stat.S_IMODE(path.stat().st_mode) == 0o600
    # the replaced key is kept, as private, for keys install to sign the new one over with
    assert sorted(p.name for p in path.parent.iterdir()) == ["vehicle1.key", "vehicle1.key.old"]
    old = path.with_name("vehicle1.key.old")
    assert old.read_text() == text and stat.S_IMODE(old.stat().st_mode) == 0o600
    shown = run_cli("keys", "show", "--vehicle", "vehicle1", env=env)
    key = bytes.fromhex(path.read_text().strip())
    assert shown.returncode == 0
    assert f"key: {key.hex()}" in shown.stdout and fingerprint(key) in shown.stdout
    assert str(path) in shown.stdout
    assert "previous key" in shown.stdout
    # the vehicle's configured path wins; an unknown vehicle is bad input
    config = tmp_path / "site.yaml"
    config.write_text(f"vehicles:\n  - name: alpha\n    signing_key: {tmp_path / 'a.key'}\n")
    assert run_cli("keys", "new", "--vehicle", "alpha", "--config", str(config)).returncode == 0
    assert read_key(tmp_path / "a.key")
    unknown = run_cli("keys", "show", "--vehicle", "nope", "--config", str(config))
    assert unknown.returncode == 2 and "no such vehicle" in unknown.stderr


def test_key_and_signing_configuration_errors(tmp_path):
    """A key file that is missing, readable by others, or not 64 hex characters, and
    ``required`` without a key, are refused at load naming the field and the reason."""
    good = tmp_path / "good.key"
    write_new_key(good)

    def refused(key_line: str, mode: str = "optional") -> ConfigError:
        text = f"vehicles:\n  - name: alpha\n{key_line}security: {{signing: {mode}}}\n"
        with pytest.raises(ConfigError) as caught:
            parse_config(text, "site.yaml")
        return caught.value

    missing = refused(f"    signing_key: {tmp_path / 'none.key'}\n")
    assert missing.path == "vehicles[0].signing_key" and "does not exist" in missing.reason
    loose = tmp_path / "loose.key"
    loose.write_text(good.read_text())
    loose.chmod(0o644)
    error = refused(f"    signing_key: {loose}\n")
    assert error.path == "vehicles[0].signing_key" and "0644" in error.reason
    short = tmp_path / "short.key"
    short.write_text("ab" * 31 + "\n")
    short.chmod(0o600)
    assert "64 hex characters" in refused(f"    signing_key: {short}\n").reason
    (tmp_path / "dir.key").mkdir()
    assert refused(f"    signing_key: {tmp_path / 'dir.key'}\n").path.endswith("signing_key")
    without = refused("", mode="required")
    assert without.path == "vehicles[0].signing_key" and "required" in without.reason
    with pytest.raises(ConfigError) as caught:
        parse_config("security: {signing: sometimes}\n")
    assert caught.value.path == "security.signing"
    assert parse_config(f"vehicles:\n  - {{name: a, signing_key: {good}}}\n").vehicles[0]
    # fly refuses it before anything else, exit 2 and one line naming the field
    config = tmp_path / "bad.yaml"
    config.write_text(f"vehicles:\n  - name: alpha\n    signing_key: {loose}\n")
    (tmp_path / "m.yaml").write_text(HOVER_MISSION % 1)
    flown = run_cli("fly", "--mission", str(tmp_path / "m.yaml"), "--config", str(config))
    assert flown.returncode == 2 and "vehicles[0].signing_key" in flown.stderr


# --- the checks, on pymavlink's own framing ---------------------------------------------------


def test_a_forged_future_timestamp_does_not_lock_out_the_vehicle():
    """pymavlink's check records a stream's timestamp before comparing the signature: a
    frame with a wrong signature and the largest timestamp would make every genuine frame
    after it a "replay". Ours compares the signature first. Replays, frames of an unknown
    key, unsigned frames and a new stream more than a minute old are refused and counted."""
    key, other = os.urandom(32), os.urandom(32)
    vehicle = forger(1, 1, key)
    receiver = mavlink.MAVLink(None, 255, 190)
    receiver.robust_parsing = True
    signing = Signing(key, "required")
    signing.attach(receiver)

    def position(mav) -> bytes:
        return pack(mav, mavlink.MAVLink_local_position_ned_message(1, 0, 0, -1, 0, 0, 0))

    def kinds(data: bytes) -> list[str]:
        return [m.get_type() for m in parse_datagram(receiver, data, True)]

    genuine = position(vehicle)
    assert kinds(genuine) == ["LOCAL_POSITION_NED"]
    forged = bytearray(position(vehicle))  # same stream, timestamp pushed to the end
    forged[-12:-6] = (2**48 - 1).to_bytes(6, "little")
    assert kinds(bytes(forged)) == ["BAD_DATA"]
    vehicle.signing.timestamp += 1
    assert kinds(position(vehicle)) == ["LOCAL_POSITION_NED"]  # not locked out
    assert kinds(genuine) == ["BAD_DATA"]  # a replay
    assert kinds(position(forger(1, 1, other))) == ["BAD_DATA"]
    assert kinds(position(forger(1, 1))) == ["BAD_DATA"]
    stale = forger(1, 2, key)
    stale.signing.timestamp = timestamp_now() - NEW_STREAM_WINDOW - UNITS_PER_S
    assert kinds(position(stale)) == ["BAD_DATA"]
    assert signing.status()["refused"] == {
        "bad_signature": {"LOCAL_POSITION_NED": 2},
        "old_timestamp": {"LOCAL_POSITION_NED": 1},
        "replayed": {"LOCAL_POSITION_NED": 1},
        "unsigned": {"LOCAL_POSITION_NED": 1},
    }
    # pymavlink hands an unknown message id over before any signature check: the link
    # refuses it when it dispatches (a real link, fed the parsed frame)
    from madrc_offboard.link import VehicleLink

    link = VehicleLink("udpin:127.0.0.1:0", 255, 190, 1, lambda *_: None, 1, signing)
    unknown = bytearray(position(forger(1, 1)))
    unknown[7:10] = (16000000).to_bytes(3, "little")  # no such message: no CRC check
    (parsed,) = parse_datagram(receiver, bytes(unknown), True)
    assert parsed.get_type().startswith("UNKNOWN")
    link._dispatch(parsed, time.monotonic())
    assert signing.status()["refused"]["unsigned"][parsed.get_type()] == 1
    assert link.counters["messages_in"] == 0
    # optional: unsigned let in and counted — but not in the name of a sender heard
    # signed (the forged positions); a bad signature still refused
    lenient = Signing(key, "optional")
    relaxed = VehicleLink("udpin:127.0.0.1:0", 255, 190, 0, lambda *_: None, 0, lenient)
    lenient.attach(receiver := mavlink.MAVLink(None, 255, 190))
    receiver.robust_parsing = True

    def dispatched(data: bytes) -> int:
        """How many of the messages in ``data`` the link took (its own or another system's)."""

        def taken() -> int:
            return relaxed.counters["messages_in"] + relaxed.counters["other_systems"]

        before = taken()
        for message in parse_datagram(receiver, data, True):
            relaxed._dispatch(message, time.monotonic())
        return taken() - before

    heartbeat = mavlink.MAVLink_heartbeat_message(2, 12, 0, 0, 4, 3)
    assert dispatched(pack(forger(2, 1), heartbeat)) == 1  # never heard signed: taken
    assert dispatched(position(forger(2, 1))) == 1
    assert dispatched(pack(vehicle, heartbeat)) == 1  # 1/1 signs
    assert dispatched(position(forger(1, 1))) == 0  # so an unsigned 1/1 is forged
    assert dispatched(position(forger(1, 1, other))) == 0
    status = lenient.status()
    assert status["accepted_unsigned"] == {"HEARTBEAT": 1, "LOCAL_POSITION_NED": 1}
    assert status["refused"] == {
        "bad_signature": {"LOCAL_POSITION_NED": 1},
        "unsigned": {"LOCAL_POSITION_NED": 1},
    }
    assert status["refused_from"] == {"1/1": 1}
    # the flight log keeps the frame, without its signature (the specification asks it)
    plain = strip_signature(genuine)
    assert len(plain) == len(genuine) - 13 and not plain[2] & 1
    reader = mavlink.MAVLink(None)
    assert parse_datagram(reader, plain, True)[0].get_type() == "LOCAL_POSITION_NED"


def test_the_emulators_fast_framing_steps_aside_when_it_signs():
    """sim_bridge.wire: ``pack`` hands a signing vehicle's frames to pymavlink (signed, and
    taken by a receiver with the key), ``lone_setpoint`` and ``setpoint_fields`` (the
    emulator's fast path) never decode a signed frame — the emulator then parses it with
    the signature check."""
    from sim_bridge.wire import lone_setpoint, setpoint_fields
    from sim_bridge.wire import pack as wire_pack

    key = os.urandom(32)
    vehicle = forger(1, 1, key)
    frame = wire_pack(vehicle, mavlink.MAVLink_local_position_ned_message(5, 1, 2, -1, 0, 0, 0))
    assert frame[2] & 1 and len(frame) == 12 + frame[1] + 13
    receiver = mavlink.MAVLink(None, 255, 190)
    receiver.robust_parsing = True
    Signing(key, "required").attach(receiver)
    (message,) = parse_datagram(receiver, frame, True)
    assert message.get_type() == "LOCAL_POSITION_NED" and message.get_signed()
    assert (message.x, message.y) == (1, 2)
    controller = forger(255, 190, key)
    setpoint = mavlink.MAVLink_set_attitude_target_message(1, 1, 1, 7, [1, 0, 0, 0], 0, 0, 0, 0.5)
    assert lone_setpoint(pack(controller, setpoint)) is None
    assert setpoint_fields(pack(forger(255, 190, key), setpoint)) is None
    assert lone_setpoint(pack(forger(255, 190), setpoint)) is not None  # unsigned: fast
    assert setpoint_fields(pack(forger(255, 190), setpoint)) is not None


def test_timestamp_never_goes_back_across_a_restart(tmp_path, monkeypatch):
    """A link's signing timestamp is persisted next to the key; the next process starts
    past it by the margin even when its wall clock is an hour behind the first's."""
    from madrc_offboard import signing as signing_module

    key_path = tmp_path / "alpha.key"
    key = write_new_key(key_path)
    first = Signing(key, "required", 0, TimestampStore(timestamp_path(key_path)))
    first.attach(mavlink.MAVLink(None, 255, 190))
    sent = []
    for _ in range(50):
        first.stamp()
        sent.append(
            frame_timestamp(pack(first.mav, mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3)))
        )
    first.maybe_save(force=True)
    assert sent == sorted(set(sent))
    assert stat.S_IMODE(timestamp_path(key_path).stat().st_mode) == 0o600
    real_time = time.time
    monkeypatch.setattr(signing_module.time, "time", lambda: real_time() - 3600.0)
    second = Signing(key, "required", 0, TimestampStore(timestamp_path(key_path)))
    second.attach(mavlink.MAVLink(None, 255, 190))
    second.stamp()
    restarted = frame_timestamp(
        pack(second.mav, mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3))
    )
    assert restarted >= sent[-1] + RESTART_MARGIN_S * UNITS_PER_S


def test_a_frame_captured_before_a_restart_is_a_replay_after_it(tmp_path):
    """The streams heard are persisted with our timestamp: a vehicle's frame captured
    before we restarted is refused after it (the specification's rule alone takes a new
    stream's frame up to a minute old), and the vehicle's next frame is taken."""
    key_path = tmp_path / "alpha.key"
    key = write_new_key(key_path)
    vehicle = forger(1, 1, key)

    def position() -> bytes:
        return pack(vehicle, mavlink.MAVLink_local_position_ned_message(1, 0, 0, -1, 0, 0, 0))

    def receiver(store: TimestampStore | None) -> tuple[mavlink.MAVLink, Signing]:
        mav = mavlink.MAVLink(None, 255, 190)
        mav.robust_parsing = True
        signing = Signing(key, "required", 0, store)
        signing.attach(mav)
        return mav, signing

    mav, signing = receiver(TimestampStore(timestamp_path(key_path)))
    captured = position()
    assert parse_datagram(mav, captured, True)[0].get_type() == "LOCAL_POSITION_NED"
    signing.maybe_save(force=True)
    mav, signing = receiver(TimestampStore(timestamp_path(key_path)))  # restarted
    assert parse_datagram(mav, captured, True)[0].get_type() == "BAD_DATA"
    assert signing.status()["refused"] == {"replayed": {"LOCAL_POSITION_NED": 1}}
    assert parse_datagram(mav, position(), True)[0].get_type() == "LOCAL_POSITION_NED"
    unpersisted, _ = receiver(None)  # what the specification's rule alone would do
    assert parse_datagram(unpersisted, captured, True)[0].get_type() == "LOCAL_POSITION_NED"


# --- flights --------------------------------------------------------------------------------


def control_phases(fly: Fly) -> dict[str, float]:
    """Vehicle time at which each phase began (from the flight's control.csv)."""
    import csv

    (directory,) = sorted(fly.logs.glob("*"))
    starts: dict[str, float] = {}
    with (directory / "control.csv").open(newline="") as handle:
        for row in csv.DictReader(handle):
            if row["vehicle_time_s"]:
                starts.setdefault(row["phase"], float(row["vehicle_time_s"]))
    return starts


def test_forged_and_replayed_commands_change_nothing(tmp_path):
    """Signing required on both ends. While the vehicle holds 1 m, 10⁴ unsigned and
    wrongly signed SET_ATTITUDE_TARGET (30° roll, thrust 0.9) and COMMAND_LONG (forced
    disarm, a mode change) reach the emulator, and a man in the middle replays the signed
    frames it captured: our own arming and setpoints to the vehicle, the vehicle's
    positions (on the ground, before take-off) to us. Both ends refuse and count every
    one; the vehicle holds within a few cm, stays armed, and lands."""
    key_path = tmp_path / "alpha.key"
    write_new_key(key_path)
    emulator = Emulator(tmp_path, "--lockstep", "--speed", "3", "--signing-key", str(key_path))
    relay = Relay(emulator.port)
    relay.start()
    fly = Fly(tmp_path, signed_config(tmp_path, key_path), f"udpout:127.0.0.1:{relay.port}", 15)
    attacker = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    per_kind = 2500
    replays = 100
    try:
        fly.wait_event("mission_started")
        assert relay.captured["vehicle"].get(32) and relay.captured["daemon"].get(82)
        kinds = []
        for mav in (forger(255, 190), forger(255, 190, os.urandom(32))):
            setpoints, commands = [], []
            for i in range(per_kind):
                setpoints.append(
                    pack(
                        mav,
                        mavlink.MAVLink_set_attitude_target_message(
                            i, 1, 1, 0b111, [0.966, 0.259, 0.0, 0.0], 0, 0, 0, 0.9
                        ),
                    )
                )
                command = (
                    (400, 0.0, FORCE_DISARM) if i % 2 else (176, 1.0, 4.0)  # disarm; AUTO
                )
                commands.append(
                    pack(
                        mav,
                        mavlink.MAVLink_command_long_message(
                            1, 1, command[0], 0, command[1], command[2], 0, 0, 0, 0, 0
                        ),
                    )
                )
            kinds += [setpoints, commands]
        forged = interleaved(*kinds)
        send_paced(attacker, forged, ("127.0.0.1", emulator.port))
        captured = relay.captured["daemon"]
        assert (76, 400) in captured  # our arming, signed: replayed below
        to_vehicle = [f for k, f in captured.items() if k == 82 or isinstance(k, tuple)]
        to_daemon = [relay.captured["vehicle"][i] for i in (32, 30, 0)]
        for _ in range(replays):
            for frame in to_vehicle:
                relay.to_vehicle.sendto(frame, relay.vehicle)
            for frame in to_daemon:
                relay.to_daemon.sendto(frame, relay.daemon_address)
            time.sleep(0.002)
        assert not any(e.get("event") == "mission_done" for e in fly.events), (
            "the attack outlasted the hold: lengthen it"
        )
        code, stdout = fly.finish()
    finally:
        attacker.close()
        if fly.process.poll() is None:
            fly.process.kill()
        summary = emulator.stop()
        relay.close()
    assert code == 0 and "LANDED" in stdout, "".join(fly.lines)[-3000:]
    refused = summary["signing"]["refused"]
    print("emulator refused:", refused, "daemon:", fly.meta()["signing"]["refused"])
    # every datagram that reached the vehicle was ours, signed and taken, or refused and
    # counted (one frame each); on a loaded machine the kernel may drop part of the flood
    # before it arrives, so of what was sent at least half must have been seen
    assert summary["counters"]["datagrams_in"] == (
        summary["signing"]["signed_in"] + summary["signing"]["refused_total"]
    )
    for reason in ("unsigned", "bad_signature"):
        for kind in ("SET_ATTITUDE_TARGET", "COMMAND_LONG"):
            assert refused[reason][kind] >= 0.5 * per_kind, (reason, kind, refused)
    assert refused["replayed"]["SET_ATTITUDE_TARGET"] >= 0.5 * replays
    assert refused["replayed"]["COMMAND_LONG"] >= 0.5 * replays
    assert summary["counters"].get("malformed", 0) == 0  # counted as refused, not malformed
    meta = fly.meta()
    assert meta["ending"] == "LANDED"
    ours = meta["signing"]["refused"]["replayed"]
    assert ours["LOCAL_POSITION_NED"] >= 0.5 * replays and ours["ATTITUDE"] >= 0.5 * replays
    assert ours["HEARTBEAT"] >= 0.5 * replays
    # no forged or replayed setpoint was flown: the autopilot took what we sent, no more
    assert summary["autopilot"]["setpoints"] <= meta["counters"]["setpoints_sent"]
    phases = control_phases(fly)
    truth = emulator.truth()
    deviation = hold_deviation_m(truth, phases["flying"] + 3.0, phases["landing"])
    print(f"hold under attack: largest distance from the set-point {100 * deviation:.2f} cm")
    assert deviation < 0.05
    held = (truth[:, 0] >= phases["flying"]) & (truth[:, 0] <= phases["landing"])
    assert truth[held, 4].min() == 1  # never disarmed


@pytest.mark.parametrize("mode", ["required", "optional"])
def test_forged_positions_from_the_vehicles_own_address(tmp_path, mode):
    """The issue's attack: a second program binds the vehicle's own address and port
    (SO_REUSEADDR, as the emulator's ``udpin`` socket allows; connected elsewhere, so that
    the vehicle still gets our setpoints) and sends plausible positions 30 cm off the
    truth, unsigned and wrongly signed, and an unsigned HEARTBEAT to re-pin the link. With
    signing required every one passes the address lock and is refused by the signature
    check; the vehicle keeps flying on the true stream. Under optional too: the vehicle
    has been heard signed, so nothing unsigned in its name is taken."""
    key_path = tmp_path / "alpha.key"
    write_new_key(key_path)
    emulator = Emulator(tmp_path, "--lockstep", "--speed", "3", "--signing-key", str(key_path))
    fly = Fly(tmp_path, signed_config(tmp_path, key_path), f"udpout:127.0.0.1:{emulator.port}", 10)
    attacker = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    attacker.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    forged_count = 2000
    try:
        fly.wait_event("mission_started")
        (daemon_port,) = udp_ports_of(fly.process.pid)
        attacker.bind(("127.0.0.1", emulator.port))  # the vehicle's own address
        attacker.connect(("127.0.0.1", 9))  # receive nothing meant for the vehicle
        positions = [
            [
                pack(mav, mavlink.MAVLink_local_position_ned_message(i, 0.3, 0, -1.0, 0, 0, 0))
                for i in range(forged_count // 2)
            ]
            for mav in (forger(1, 1), forger(1, 1, os.urandom(32)))
        ]
        heartbeat = pack(
            forger(1, 1), mavlink.MAVLink_heartbeat_message(2, 12, 0x81, 6 << 16, 4, 3)
        )
        datagrams = [heartbeat, *interleaved(*positions)]
        send_paced(attacker, datagrams, ("127.0.0.1", daemon_port))
        assert not any(e.get("event") == "mission_done" for e in fly.events)
        code, stdout = fly.finish()
    finally:
        attacker.close()
        if fly.process.poll() is None:
            fly.process.kill()
        emulator.stop()
    assert code == 0 and "LANDED" in stdout, "".join(fly.lines)[-3000:]
    meta = fly.meta()
    refused = meta["signing"]["refused"]
    print(
        "daemon refused:", refused, "foreign datagrams:", meta["counters"].get("foreign_datagrams")
    )
    # (a loaded machine's kernel may drop part of the flood before it arrives)
    assert refused["unsigned"]["LOCAL_POSITION_NED"] >= 0.5 * forged_count / 2
    assert refused["bad_signature"]["LOCAL_POSITION_NED"] >= 0.5 * forged_count / 2
    # they came from the vehicle's own address: the address lock let them through (a few
    # dozen foreign ones are the vehicle's stream before its first HEARTBEAT pinned it)
    assert meta["counters"].get("foreign_datagrams", 0) < 0.05 * forged_count
    assert meta["counters"]["samples_refused"] == 0  # never reached the estimator
    phases = control_phases(fly)
    deviation = hold_deviation_m(emulator.truth(), phases["flying"] + 3.0, phases["landing"])
    print(f"hold under forged positions: largest distance {100 * deviation:.2f} cm")
    assert deviation < 0.05


def test_keys_install_then_two_signed_flights(tmp_path):
    """keys install puts the key on the emulator (SETUP_SIGNING) and confirms it by a
    signed HEARTBEAT; two flights follow on the same vehicle, the second starting its
    timestamps past the persisted one (set an hour ahead here: a clock that went back),
    so the vehicle, which remembers our stream, refuses none as a replay. A key renewed
    with ``keys new --force`` is installed signed with the one it replaced, and flown;
    another key with no previous one is then refused by the vehicle, and said so
    (exit 3)."""
    key_path = tmp_path / "alpha.key"
    write_new_key(key_path)
    config = signed_config(tmp_path, key_path)
    emulator = Emulator(tmp_path, "--lockstep")
    try:
        url = f"udpout:127.0.0.1:{emulator.port}"
        installed = run_cli(
            "keys", "install", "--vehicle", "alpha", "--config", str(config), "--connect", url
        )
        assert installed.returncode == 0, installed.stdout + installed.stderr
        assert "signed HEARTBEAT" in installed.stdout
        first = Fly(tmp_path / "one", config, url, 1)
        assert first.finish()[0] == 0, "".join(first.lines)[-2000:]
        stamp_file = timestamp_path(key_path)
        after_first = TimestampStore(stamp_file).load()[0]
        ahead = timestamp_now() + 3600 * UNITS_PER_S
        stamp_file.write_text(f"{ahead}\n")
        second = Fly(tmp_path / "two", config, url, 1)
        assert second.finish()[0] == 0, "".join(second.lines)[-2000:]
        saved, streams = TimestampStore(stamp_file).load()
        assert saved >= ahead + RESTART_MARGIN_S * UNITS_PER_S
        assert (0, 1, 1) in streams  # the vehicle's stream, remembered for the next start
        assert after_first < ahead
        # a new key over the old one: install signs it over with the old key
        renewed = run_cli("keys", "new", "--vehicle", "alpha", "--config", str(config), "--force")
        assert renewed.returncode == 0 and ".old" in renewed.stdout
        rotated = run_cli(
            "keys", "install", "--vehicle", "alpha", "--config", str(config), "--connect", url
        )
        assert rotated.returncode == 0, rotated.stdout + rotated.stderr
        assert not key_path.with_name("alpha.key.old").exists()
        third = Fly(tmp_path / "three", config, url, 1)
        assert third.finish()[0] == 0, "".join(third.lines)[-2000:]
        other = tmp_path / "other.key"
        write_new_key(other)
        config.write_text(config.read_text().replace(str(key_path), str(other)))
        again = run_cli(
            "keys",
            "install",
            "--vehicle",
            "alpha",
            "--config",
            str(config),
            "--connect",
            url,
            "--timeout",
            "3",
        )
    finally:
        summary = emulator.stop()
    assert again.returncode == 3 and "could not confirm" in again.stderr, again.stderr
    signing = summary["signing"]
    assert summary["counters"]["setup_signing"] >= 1
    assert "replayed" not in signing["refused"] and "old_timestamp" not in signing["refused"]
    assert signing["refused"]["unsigned"]["SETUP_SIGNING"] >= 1
    assert signing["key_fingerprint"] == fingerprint(read_key(key_path))
    ours = signing["streams"]["0/255/190"]
    assert ours["last"] >= ahead + RESTART_MARGIN_S * UNITS_PER_S


def test_daemon_status_shows_each_vehicles_signing(tmp_path, vehicles):
    """`serve` with two workers and signing required: `status --json` shows, per vehicle,
    the mode, the key's fingerprint, the signed frames taken in and the refused ones by
    reason and kind — here an unsigned HEARTBEAT and positions at alpha's port."""
    from services import Daemon

    key_path = tmp_path / "fleet.key"
    key = write_new_key(key_path)
    alpha = vehicles("alpha", "--signing-key", str(key_path))
    bravo = vehicles("bravo", "--signing-key", str(key_path), "--sysid", "2")
    daemon = Daemon(
        tmp_path,
        {"alpha": alpha.port, "bravo": bravo.port},
        config="security: {signing: required}\n",
        service="workers: 2",
    )
    daemon.config.write_text(
        daemon.config.read_text().replace('"}', f'", signing_key: {key_path}}}')
    )
    daemon.start()
    attacker = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        daemon.wait(
            lambda: all(v["link"] == "up" for v in daemon.status()["vehicles"]), 30, "links"
        )
        mav = forger(1, 1)
        for i in range(20):
            attacker.sendto(
                pack(mav, mavlink.MAVLink_heartbeat_message(2, 12, 0, 0, 4, 3)),
                ("127.0.0.1", alpha.port),
            )
            attacker.sendto(
                pack(mav, mavlink.MAVLink_local_position_ned_message(i, 3, 0, -1, 0, 0, 0)),
                ("127.0.0.1", alpha.port),
            )
        daemon.wait(
            lambda: daemon.vehicle("alpha")["signing"]["refused_total"] >= 40, 10, "refusals"
        )
        shown = json.loads(daemon.cli("status", "--json").stdout)
        text = daemon.cli("status", "--vehicle", "alpha").stdout
        assert "signing required" in text and "unsigned HEARTBEAT 20" in text, text
        time.sleep(1.2)  # the refusals are told once a second (the heartbeat loop)
    finally:
        attacker.close()
        assert daemon.stop() == 0
    by_name = {v["name"]: v["signing"] for v in shown["vehicles"]}
    for name, link_id in (("alpha", 0), ("bravo", 1)):
        signing = by_name[name]
        assert signing["mode"] == "required" and signing["link_id"] == link_id
        assert signing["key_fingerprint"] == fingerprint(key)
        assert signing["signed_in"] > 10
    assert by_name["alpha"]["refused"]["unsigned"] == {"HEARTBEAT": 20, "LOCAL_POSITION_NED": 20}
    assert by_name["alpha"]["refused_from"] == {"1/1": 40}  # who: the vehicle's own ids
    assert by_name["bravo"]["refused_total"] == 0
    assert any(e.get("event") == "signing_refused" for e in daemon.events())


def test_only_a_signed_heartbeat_may_move_the_vehicles_address():
    """The peer-address lock under ``required``: after the vehicle's address has been
    silent long enough to be replaced, an unsigned (or wrongly signed) HEARTBEAT from
    elsewhere does not take its place; one signed with the key does."""
    import asyncio

    from madrc_offboard.link import PEER_SILENT_S, VehicleLink

    key = os.urandom(32)

    async def check() -> None:
        signing = Signing(key, "required")
        link = VehicleLink("udpin:127.0.0.1:0", 255, 190, 1, lambda *_: None, 1, signing)
        link.open()
        try:
            heartbeat = mavlink.MAVLink_heartbeat_message(2, 12, 0, 0, 4, 3)

            def parsed(mav) -> list:
                return parse_datagram(link.connection.mav, pack(mav, heartbeat), True)

            vehicle, elsewhere = ("127.0.0.1", 40001), ("127.0.0.1", 40002)
            assert link._from_vehicle(vehicle, parsed(forger(1, 1, key)), 0.0)
            later = PEER_SILENT_S + 1.0
            assert not link._from_vehicle(elsewhere, parsed(forger(1, 1)), later)
            assert not link._from_vehicle(elsewhere, parsed(forger(1, 1, os.urandom(32))), later)
            assert link.peer == vehicle
            assert link._from_vehicle(elsewhere, parsed(forger(1, 1, key)), later)
            assert link.peer == elsewhere
        finally:
            link.close()

    asyncio.run(check())
