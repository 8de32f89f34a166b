"""The emulator's fast path (``sim_bridge.wire``: telemetry framed from its fields,
setpoints decoded to theirs, truth rows in one format) against the slow one (pymavlink
builds, frames and parses every message; csv writes the truth): the same bytes.

Frame by frame on random values, and a whole fleet's flight in this process over real
UDP sockets — bring-up, OFFBOARD or GUIDED_NOGPS, arming, a climb, a hover — flown
once each way: every datagram each vehicle sent, its truth file and the summary's
counters must be identical.
"""

from __future__ import annotations

import hashlib
import json
import select
import socket

import numpy as np
import pytest

from madrc_offboard.mavlink import frame_message_ids, mavlink, parse_datagram
from madrc_offboard.mavlink import pack as pymavlink_pack
from madrc_offboard.signing import Signing
from sim_bridge import wire
from sim_bridge.emulator import Emulator, EmulatorOptions
from sim_bridge.scenario import parse_scenario

ATTITUDE = mavlink.MAVLink_attitude_message
POSITION = mavlink.MAVLink_local_position_ned_message
SETPOINT = mavlink.MAVLink_set_attitude_target_message


def test_fields_are_framed_as_pymavlink_frames_their_message():
    rng = np.random.default_rng(21)
    ours = mavlink.MAVLink(None, srcSystem=9, srcComponent=1)
    theirs = mavlink.MAVLink(None, srcSystem=9, srcComponent=1)
    ours.seq = theirs.seq = 240  # the sequence wraps in both
    f = lambda: float(rng.normal(0.0, 2.0))  # noqa: E731
    for k in range(60):
        ms = int(rng.integers(0, 2**32))
        zeros = k % 4 == 0  # trailing zeros stripped, one byte kept
        for kind, values in [
            (ATTITUDE, (ms, f(), f(), f(), *([0.0] * 3 if zeros else (f(), f(), f())))),
            (POSITION, (ms, *([0.0] * 6 if zeros else [f() for _ in range(6)]))),
            # the wire's order is not the constructor's: built, then framed
            (mavlink.MAVLink_heartbeat_message, (2, 12, k, ms, 4, 3)),
        ]:
            fields = wire.Fields(kind, values)
            assert fields.get_type() == kind.msgname
            expected = pymavlink_pack(theirs, kind(*values))
            assert wire.pack(ours, fields) == expected, kind.msgname
            assert ours.seq == theirs.seq


def test_signed_fields_go_through_pymavlink():
    key = bytes(range(32))
    ours = mavlink.MAVLink(None, srcSystem=3, srcComponent=1)
    theirs = mavlink.MAVLink(None, srcSystem=3, srcComponent=1)
    for mav in (ours, theirs):
        Signing(key, "required").attach(mav)
        mav.signing.timestamp = 1_000_000
    values = (1234, 0.1, -0.2, 0.3, 0.0, 0.01, 0.0)
    framed = wire.pack(ours, wire.Fields(ATTITUDE, values))
    assert framed[2] & 0x01  # signed
    assert framed == pymavlink_pack(theirs, ATTITUDE(*values))


def _setpoint_datagrams(rng: np.random.Generator) -> list[bytes]:
    """Setpoints as controllers send them, and what must not be taken for one."""
    sender = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    signer = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    Signing(bytes(32 * [7]), "required").attach(signer)
    datagrams = []
    for k in range(40):
        q = [float(c) for c in rng.normal(size=4)]
        thrust = 0.0 if k % 5 == 0 else float(rng.uniform())  # trailing zeros stripped
        message = SETPOINT(k, k % 3, 1, int(rng.integers(0, 256)), q, 0.0, 0.0, 0.0, thrust)
        data = pymavlink_pack(sender, message)
        corrupted = bytearray(data)
        corrupted[int(rng.integers(1, len(data)))] ^= 1 << int(rng.integers(8))
        datagrams += [data, bytes(corrupted), data + data, data[:-1], data + b"\0"]
        datagrams.append(pymavlink_pack(signer, message))
    datagrams.append(pymavlink_pack(sender, mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3)))
    return datagrams


def test_setpoint_fields_take_the_setpoints_pymavlink_takes_and_nothing_else():
    reader = mavlink.MAVLink(None)
    taken = 0
    for data in _setpoint_datagrams(np.random.default_rng(22)):
        fields = wire.setpoint_fields(data)
        lone = wire.lone_setpoint(data)
        assert (fields is None) == (lone is None), data.hex()
        if fields is None:
            continue
        taken += 1
        (slow,) = parse_datagram(reader, data, True)
        assert slow.get_type() == "SET_ATTITUDE_TARGET" and not slow.get_signed()
        assert fields == (slow.target_system, slow.type_mask, slow.q, slow.thrust)
    assert taken == 40  # each intact unsigned setpoint, and only those


def test_without_fast_path_nothing_is_taken_fast(monkeypatch):
    data = pymavlink_pack(
        mavlink.MAVLink(None, srcSystem=255, srcComponent=190),
        SETPOINT(0, 1, 1, 7, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, 0.5),
    )
    assert wire.setpoint_fields(data) is not None
    monkeypatch.setattr(wire, "FAST", False)
    assert wire.setpoint_fields(data) is None


class _Pilot:
    """M vehicles on consecutive ports flown from this process: 50 Hz positions asked
    for, a second and a half of level setpoints, the flavour's mode, arm, then a climb
    to 1 m on a height PD answering each position. Keeps every datagram it got."""

    def __init__(self, count: int, flavour: str) -> None:
        for _ in range(50):
            sockets: list[socket.socket] = []
            try:
                first = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                sockets.append(first)
                first.bind(("127.0.0.1", 0))
                base = first.getsockname()[1]
                for k in range(1, count):
                    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                    sockets.append(s)
                    s.bind(("127.0.0.1", base + k))
                break
            except OSError:
                for s in sockets:
                    s.close()
        self.sockets, self.base_port = sockets, base
        for s in sockets:
            s.setblocking(False)
        self.flavour = flavour
        self.mav = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
        self.peers: list = [None] * count
        self.asked = [False] * count
        self.commanded = [False] * count
        self.received: list[list[bytes]] = [[] for _ in range(count)]

    def _send(self, k: int, message) -> None:
        self.sockets[k].sendto(message.pack(self.mav), self.peers[k])

    def _command(self, k: int, command: int, *params: float) -> None:
        values = [*params, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0][:7]
        self._send(k, self.mav.command_long_encode(k + 1, 1, command, 0, *values))

    def turn(self) -> None:
        """Read every socket; answer what came."""
        ready = select.select(self.sockets, [], [], 0.0)[0]
        for k, s in enumerate(self.sockets):
            if s not in ready:
                continue
            while True:
                try:
                    data, self.peers[k] = s.recvfrom(65535)
                except BlockingIOError:
                    break
                self.received[k].append(data)
                self._on(k, data)

    def _on(self, k: int, data: bytes) -> None:
        if not self.asked[k]:
            self.asked[k] = True
            state = mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED
            self._command(k, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, state, 20_000)
        if mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED not in frame_message_ids(data):
            return
        for message in parse_datagram(self.mav, data, True) or []:
            if message.get_type() == "LOCAL_POSITION_NED":
                self._answer(k, message)

    def _answer(self, k: int, state) -> None:
        sim_s = state.time_boot_ms / 1000.0
        if sim_s >= 1.5 and not self.commanded[k]:
            self.commanded[k] = True
            if self.flavour == "px4":
                self._command(k, mavlink.MAV_CMD_DO_SET_MODE, 1, 6)
            else:
                self._command(k, mavlink.MAV_CMD_DO_SET_MODE, 1, 20)
            self._command(k, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        thrust = 0.1
        if self.commanded[k]:
            thrust = min(max(0.45 + 0.12 * (state.z + 1.0) + 0.12 * state.vz, 0.05), 0.9)
        q = [1.0, 0.0, 0.0, 0.0]
        setpoint = self.mav.set_attitude_target_encode(
            state.time_boot_ms, k + 1, 1, 0b111, q, 0.0, 0.0, 0.0, thrust
        )
        self._send(k, setpoint)

    def close(self) -> None:
        for s in self.sockets:
            s.close()


def _fly(tmp_path, scenario_text: str, count: int, groups: int, steps: int) -> dict:
    """One in-process flight, deterministic: the emulator and the pilot take turns."""
    tmp_path.mkdir()
    pilot = _Pilot(count, parse_scenario(scenario_text).autopilot.flavour)
    options = EmulatorOptions(
        connect=f"udpout:127.0.0.1:{pilot.base_port}",
        vehicles=count,
        truth_path=tmp_path / "truth.csv",
        phase_groups=groups,
    )
    emulator = Emulator(parse_scenario(scenario_text), options)
    try:
        for vehicle in emulator.vehicles:
            vehicle.send(vehicle.autopilot.heartbeat(), emulator.sim_s)
            vehicle.flush(emulator.sim_s)
        for _ in range(steps):
            pilot.turn()
            emulator._take(emulator.poller.wait(0.0))
            for group in emulator.groups:
                emulator.step(group)
    finally:
        emulator.poller.close()
        for vehicle in emulator.vehicles:
            vehicle.close()
        pilot.close()
    summary = emulator.summary(1.0, 1.0)
    for key in ("timing", "wall_s", "speed_x", "busy_speed_x", "cpu_s"):
        summary.pop(key)
    for vehicle in summary["per_vehicle"]:
        vehicle.pop("connect")  # the ports differ from run to run
    return {
        "datagrams": pilot.received,
        "truth": {p.name: p.read_bytes() for p in sorted(tmp_path.glob("truth*.csv"))},
        "summary": json.dumps(summary, sort_keys=True),
    }


SCENARIOS = {
    "px4": "autopilot: {flavour: px4, height_offset_m: -0.05, ground_drift_m_s: 0.01}\n",
    "ardupilot": (
        "autopilot: {flavour: ardupilot, streams_until_asked: false}\n"
        "disturbance: {gusts: [{start_s: 2.5, duration_s: 0.5, accel_ned_m_s2: [0.5, 0, 0]}]}\n"
    ),
}


@pytest.mark.parametrize("flavour", sorted(SCENARIOS))
def test_a_fleet_flies_the_same_bytes_on_the_fast_and_the_slow_path(tmp_path, monkeypatch, flavour):
    count, steps = 4, 250  # 5 simulated seconds: bring-up, arming, climb
    fast = _fly(tmp_path / "fast", SCENARIOS[flavour], count, 2, steps)
    monkeypatch.setattr(wire, "FAST", False)
    slow = _fly(tmp_path / "slow", SCENARIOS[flavour], count, 2, steps)
    for k in range(count):
        assert len(fast["datagrams"][k]) > steps  # it flew: telemetry every step
        digest = [hashlib.sha256(b"".join(run["datagrams"][k])).hexdigest() for run in (fast, slow)]
        assert fast["datagrams"][k] == slow["datagrams"][k], (k, digest)
    assert len(fast["truth"]) == count
    assert fast["truth"] == slow["truth"]
    assert fast["summary"] == slow["summary"]
    summary = json.loads(fast["summary"])
    assert summary["autopilot"]["setpoints"] > count * (steps - 100)  # answered throughout
    armed = [row.split(b",")[14] for row in fast["truth"]["truth-1.csv"].splitlines()[1:]]
    assert armed[-1] == b"1"


def test_a_setpoint_after_a_key_in_the_same_delivery_is_judged_with_the_key(tmp_path):
    """SETUP_SIGNING (taken unsigned: the vehicle has no key yet) and an unsigned setpoint
    behind it, read in one turn: the setpoint is parsed with the new key's check and
    refused, as pymavlink's path refuses it — not taken by the fast path, which checks
    no signature."""
    pilot = _Pilot(1, "px4")
    options = EmulatorOptions(connect=f"udpout:127.0.0.1:{pilot.base_port}", vehicles=1)
    emulator = Emulator(parse_scenario(SCENARIOS["px4"]), options)
    try:
        (vehicle,) = emulator.vehicles
        vehicle.send(vehicle.autopilot.heartbeat(), emulator.sim_s)
        vehicle.flush(emulator.sim_s)
        for _ in range(100):  # the vehicle's address, from its heartbeat
            pilot.turn()
            if pilot.peers[0] is not None:
                break
        key = bytes(range(1, 33))
        pilot._send(0, pilot.mav.setup_signing_encode(1, 1, key, 1_000_000))
        q = [1.0, 0.0, 0.0, 0.0]
        pilot._send(0, pilot.mav.set_attitude_target_encode(1, 1, 1, 0b111, q, 0, 0, 0, 0.3))
        for _ in range(100):  # both datagrams waiting, then one read takes them
            if select.select([vehicle.fd], [], [], 0.01)[0]:
                break
        emulator._take([vehicle.fd])
        assert vehicle.counters["setup_signing"] == 1
        assert vehicle.signing is not None
        assert vehicle.autopilot.setpoint is None, "an unsigned setpoint was taken after the key"
    finally:
        emulator.poller.close()
        vehicle.close()
        pilot.close()
