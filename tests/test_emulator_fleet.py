"""``emulator --vehicles M``: M vehicles from one process on consecutive ports, system ids
1..M, each its own autopilot and truth file; and the outside-view timing each vehicle
measures of its controller. Real UDP, real pymavlink framing, a real subprocess; the
timing's bookkeeping also on synthetic time stamps (``sim_bridge.timing`` is pure), and
the fast framing of the emulator's hot path (``sim_bridge.wire``) against pymavlink's."""

from __future__ import annotations

import json
import os
import random
import select
import signal
import socket
import subprocess
import time

import numpy as np
import pytest
from mavclient import EXECUTABLE, ScriptedClient, altitude_hold, emulator, read_truth

from madrc_offboard.demo import ephemeral_ports, free_udp_ports
from madrc_offboard.mavlink import mavlink, parse_datagram
from madrc_offboard.mavlink import pack as pymavlink_pack
from sim_bridge import wire
from sim_bridge.emulator import datagram_message_ids
from sim_bridge.timing import LinkTiming, SampleRing

POSITION = mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED
ARM_DISARM = mavlink.MAV_CMD_COMPONENT_ARM_DISARM
SET_MODE = mavlink.MAV_CMD_DO_SET_MODE
ACCEPTED = mavlink.MAV_RESULT_ACCEPTED
MS = 1_000_000  # ns


def _consecutive_clients(count: int) -> list[ScriptedClient]:
    """Scripted clients listening on ``count`` consecutive free ports."""
    for _ in range(50):
        base = random.randrange(20_000, 60_000)
        clients: list[ScriptedClient] = []
        try:
            for k in range(count):
                clients.append(ScriptedClient(base + k))
            return clients
        except OSError:
            for c in clients:
                c.close()
    raise RuntimeError(f"no {count} consecutive free UDP ports")


def _fresh_heartbeat(c: ScriptedClient):
    """A HEARTBEAT sent after what is queued on the client's socket now."""
    for _ in range(100_000):
        if c.pump(0.0) is None:
            break
    c.latest.pop("HEARTBEAT", None)
    c.wait(lambda: c.heartbeat() is not None, 5)
    return c.heartbeat()


def test_three_vehicles_on_consecutive_ports_are_independent(tmp_path):
    clients = _consecutive_clients(3)
    truth, timing_file = tmp_path / "truth.csv", tmp_path / "timing.json"
    driven = clients[1]
    driven.target_system = 2
    flags = ("--vehicles", "3", "--lockstep", "--truth", str(truth))
    try:
        with emulator(clients[0].port, *flags, "--timing-out", str(timing_file)) as run:
            for k, c in enumerate(clients):
                c.wait(lambda c=c: c.heartbeat() is not None, 10)
                assert c.heartbeat().get_srcSystem() == k + 1  # system ids 1..3, by port
            assert driven.set_rate(POSITION, 50) == ACCEPTED
            driven.controller = lambda p, v, t: (0.0, 0.0, 0.0, 0.0)
            driven.fly_for(1.5)  # PX4 refuses OFFBOARD before a second of setpoints
            assert driven.command(SET_MODE, 1, 6) == ACCEPTED
            assert driven.command(ARM_DISARM, 1) == ACCEPTED
            driven.controller = altitude_hold(-1.0)
            driven.fly_for(4.0)
            # a missed answer (80 ms of wall time without a setpoint) is one gap over 40 ms
            driven.controller = None
            started = time.monotonic()
            while time.monotonic() - started < 0.08:
                driven.pump(0.01)
            driven.controller = altitude_hold(-1.0)
            driven.fly_for(1.0)
            armed = mavlink.MAV_MODE_FLAG_SAFETY_ARMED
            assert _fresh_heartbeat(driven).base_mode & armed
            driven.controller = None  # lockstep times out: real time, the others drain
            assert not _fresh_heartbeat(clients[0]).base_mode & armed
            assert not _fresh_heartbeat(clients[2]).base_mode & armed
    finally:
        for c in clients:
            c.close()
    assert run.process.returncode == 0, run.stderr
    summary = run.summary
    assert summary["vehicles"] == 3
    assert [v["system_id"] for v in summary["per_vehicle"]] == [1, 2, 3]
    assert [v["connect"] for v in summary["per_vehicle"]] == [
        f"udpout:127.0.0.1:{c.port}" for c in clients
    ]
    # truth-1.csv … truth-3.csv: only the driven vehicle armed and climbed
    columns = [read_truth(tmp_path / f"truth-{sid}.csv") for sid in (1, 2, 3)]
    assert not truth.exists()
    assert max(columns[1]["armed"]) == 1 and min(columns[1]["down_m"]) < -0.5
    for idle in (columns[0], columns[2]):
        assert max(idle["armed"]) == 0 and min(idle["down_m"]) > -0.01
    assert len({len(c["time_s"]) for c in columns}) == 1  # one plant step for all three

    timing = summary["timing"]
    assert json.loads(timing_file.read_text()) == timing
    assert [t["system_id"] for t in timing] == [1, 2, 3]
    flown = timing[1]
    assert flown["clock"] == "kernel"
    assert flown["latency_ms"]["count"] > 100
    assert 0.0 <= flown["latency_ms"]["p50"] < 20.0
    assert flown["latency_ms"]["p50"] <= flown["latency_ms"]["p99"] <= flown["latency_ms"]["max"]
    assert flown["setpoint_period_ms"]["count"] > 100
    assert flown["gaps_over_40ms"] >= 1 and flown["max_gap_ms"] >= 40.0
    for idle in (timing[0], timing[2]):  # never answered: no latency, no period
        assert idle["latency_ms"]["count"] == 0 and idle["setpoint_period_ms"]["count"] == 0
        assert idle["states_sent"] > 0 and idle["unanswered"] == idle["states_sent"]


def test_slower_streams_of_a_fleet_start_in_turn(tmp_path):
    """Five vehicles asked for 10 Hz positions at once send them in five different
    periods (system id k in period k − 1 of five), as vehicles with clocks of their
    own would, not all in the same one; each stream keeps its 100 ms."""
    clients = _consecutive_clients(5)
    try:
        with emulator(clients[0].port, "--vehicles", "5", "--truth", str(tmp_path / "t.csv")):
            for k, c in enumerate(clients):
                c.target_system = k + 1
                c.wait(lambda c=c: c.heartbeat() is not None, 10)
            for c in clients:
                assert c.set_rate(POSITION, 10) == ACCEPTED
            for c in clients:
                c.received.clear()
            started = time.monotonic()
            while time.monotonic() - started < 1.5:
                for c in clients:
                    c.pump(0.001)
            stamps = [
                [m.time_boot_ms for m in c.received if m.get_type() == "LOCAL_POSITION_NED"]
                for c in clients
            ]
    finally:
        for c in clients:
            c.close()
    for series in stamps:
        assert len(series) >= 10, series
        assert set(np.diff(series[1:])) == {100}, series
    phases = [round((series[-1] % 100) / 20) % 5 for series in stamps]
    assert sorted(phases) == [0, 1, 2, 3, 4], stamps


def _position_phases_ms(clients: list[ScriptedClient], seconds: float) -> list[float]:
    """Each client's positions' arrival (wall clock), as the median phase after the first
    client's nearest arrival before it, in ms within the 20 ms period."""
    arrivals: list[list[float]] = [[] for _ in clients]
    sockets = {c.conn.port.fileno(): k for k, c in enumerate(clients)}
    started = time.monotonic()
    while time.monotonic() - started < seconds:
        ready, _, _ = select.select(list(sockets), [], [], 0.05)
        now = time.monotonic()
        for fd in ready:
            k = sockets[fd]
            data = clients[k].conn.port.recv(65535)
            if POSITION in datagram_message_ids(data):
                arrivals[k].append(now)
    first = np.array(arrivals[0])
    phases = []
    for series in arrivals:
        assert len(series) > 25 * seconds, [len(a) for a in arrivals]
        before = first[np.searchsorted(first, series[5:], side="right") - 1]
        phases.append(float(np.median((np.array(series[5:]) - before) * 1000.0 % 20.0)))
    return phases


def _phases_in_groups(groups: int, expected_ms: list[float], stall_s: float = 0.0) -> None:
    """Four vehicles in ``groups`` phase groups at 50 Hz, the emulator stopped (SIGSTOP)
    for ``stall_s`` first: each vehicle's position arrives at its expected phase (ms
    after vehicle 1's, within the period)."""
    clients = _consecutive_clients(4)
    try:
        flags = ("--vehicles", "4", "--phase-groups", str(groups))
        with emulator(clients[0].port, *flags) as run:
            for k, c in enumerate(clients):
                c.target_system = k + 1
                c.wait(lambda c=c: c.heartbeat() is not None, 10)
            for c in clients:
                assert c.set_rate(POSITION, 50) == ACCEPTED
            if stall_s:
                os.kill(run.process.pid, signal.SIGSTOP)
                time.sleep(stall_s)
                os.kill(run.process.pid, signal.SIGCONT)
            phases = _position_phases_ms(clients, 1.5)
    finally:
        for c in clients:
            c.close()
    assert run.process.returncode == 0, run.stderr
    for phase, expected in zip(phases, expected_ms, strict=True):
        # circular distance within the period: a burst's order puts some just before 20
        assert min(abs(phase - expected), 20.0 - abs(phase - expected)) < 3.0, phases


@pytest.mark.parametrize(("groups", "expected_ms"), [(2, [0, 10, 0, 10]), (1, [0, 0, 0, 0])])
def test_a_fleet_steps_in_phase_groups(groups, expected_ms):
    """Vehicle k steps in group k mod G, each group 1/G of a period after the one before
    (PX4 SITL's instances, processes of their own, stream at phases of their own);
    --phase-groups 1 sends every vehicle's position in one burst."""
    _phases_in_groups(groups, expected_ms)


def test_phase_groups_keep_their_phases_after_a_stall():
    """The emulator stopped (SIGSTOP) 200 ms, as a machine's stall holds it: each group
    skips the periods it missed and keeps its phase (before, the groups stepped in one
    burst ever after: phases [0, 0.6, 0.1, 0.7] ms for [0, 10, 0, 10])."""
    _phases_in_groups(2, [0, 10, 0, 10], stall_s=0.2)


def test_one_vehicle_timing_is_a_dict_with_sane_real_time_figures(client, tmp_path):
    timing_file = tmp_path / "timing.json"
    with emulator(client.port, "--timing-out", str(timing_file)) as run:
        client.wait(lambda: client.heartbeat() is not None, 10)
        assert client.set_rate(POSITION, 50) == ACCEPTED
        client.controller = lambda p, v, t: (0.0, 0.0, 0.0, 0.0)
        client.fly_for(2.0)  # real time: a setpoint every 20 ms
    assert run.process.returncode == 0, run.stderr
    timing = run.summary["timing"]
    assert json.loads(timing_file.read_text()) == timing
    assert timing["system_id"] == 1 and "vehicles" not in run.summary
    assert timing["latency_ms"]["count"] > 50 and timing["latency_ms"]["p50"] < 20.0
    assert 10.0 < timing["setpoint_period_ms"]["p50"] < 30.0


@pytest.mark.parametrize(
    ("flags", "message"),
    [
        (("--vehicles", "0"), "--vehicles = 0: must be 1..255"),
        (("--vehicles", "256"), "--vehicles = 256: must be 1..255"),
        (("--vehicles", "10", "--sysid", "250"), "--vehicles = 10: must be 1..6"),
        (("--vehicles", "2", "--connect", "/dev/ttyUSB0,57600"), "needs a UDP or TCP"),
        (("--vehicles", "2", "--connect", "udpout:localhost"), "needs a UDP or TCP"),
        (("--vehicles", "3", "--phase-groups", "4"), "--phase-groups must be 1..3"),
        (("--vehicles", "3", "--phase-groups", "2", "--lockstep"), "needs real time"),
    ],
)
def test_a_fleet_that_cannot_be_addressed_is_refused(flags, message):
    done = subprocess.run(
        [str(EXECUTABLE), "emulator", *flags, "--duration", "0.1"],
        capture_output=True,
        text=True,
        timeout=30,
    )
    assert done.returncode == 2
    assert message in done.stderr
    assert "emulator_started" not in done.stderr


def test_latency_is_from_each_state_to_the_first_setpoint_after_it():
    timing = LinkTiming(7, kernel_stamps=True)
    timing.state_sent(0)
    timing.setpoint_arrived(2 * MS)  # an engagement's first: it answers nothing
    timing.state_sent(20 * MS)
    timing.state_sent(25 * MS)
    timing.setpoint_arrived(26 * MS)  # answers both: 6 ms and 1 ms
    timing.setpoint_arrived(46 * MS)  # no state before it: a period, no latency
    timing.state_sent(47 * MS)
    timing.setpoint_arrived(1000 * MS)  # 953 ms later: not an answer, and not a period
    summary = timing.summary()
    assert summary["latency_ms"]["count"] == 2 and summary["latency_ms"]["max"] == 6.0
    assert summary["setpoint_period_ms"]["count"] == 2
    assert summary["max_gap_ms"] == 24.0 and summary["gaps_over_40ms"] == 0
    assert summary["states_sent"] == 4 and summary["unanswered"] == 2


def test_gaps_over_40_ms_are_counted_and_half_a_second_ends_an_engagement():
    timing = LinkTiming(1, kernel_stamps=False)
    arrivals = [0, 20, 40, 100, 120, 700, 720]  # ms: a 60 ms gap, then a 580 ms silence
    for t in arrivals:
        timing.setpoint_arrived(t * MS)
    summary = timing.summary()
    assert summary["setpoint_period_ms"]["count"] == 5
    assert summary["gaps_over_40ms"] == 1 and summary["max_gap_ms"] == 60.0
    assert summary["max_gap_end_unix_s"] == 0.1  # the setpoint that ended the 60 ms gap
    assert summary["gaps_over_40ms_unasked"] == 1  # no state was sent in it
    assert summary["clock"] == "recv"


def test_a_gap_in_which_the_states_kept_coming_is_asked():
    """A gap over 40 ms in which the states kept coming a period apart is asked: the
    controller did not answer. One in which this side sent nothing for over 40 ms is
    unasked, the machine having held both sides — also when a state was caught in flight
    before it."""
    timing = LinkTiming(1, kernel_stamps=True)
    timing.setpoint_arrived(0)
    for t in (10, 30, 50):
        timing.state_sent(t * MS)
    timing.setpoint_arrived(55 * MS)  # 55 ms gap, the states 20 ms apart: asked
    timing.state_sent(57 * MS)
    timing.setpoint_arrived(135 * MS)  # 80 ms gap: a state, then none for 78 ms: unasked
    timing.state_sent(255 * MS)
    timing.setpoint_arrived(265 * MS)  # 130 ms gap, nothing sent for 120 ms of it: unasked
    summary = timing.summary()
    assert summary["gaps_over_40ms"] == 3 and summary["gaps_over_40ms_unasked"] == 2
    assert summary["max_gap_ms"] == 130.0 and summary["max_gap_end_unix_s"] == 0.265


def test_the_sample_ring_keeps_memory_bounded():
    ring = SampleRing(capacity=100)
    for k in range(10_000):
        ring.add(float(k))
    assert len(ring.values) == 100 and ring.count == 10_000
    assert ring.max == 9999.0
    assert ring.summary()["p50"] == pytest.approx(9949.5)  # of the last 100 only


def _random_messages(rng: np.random.Generator) -> list:
    f = lambda: float(rng.normal(0.0, 3.0))  # noqa: E731
    ms = int(rng.integers(0, 2**32))
    return [
        mavlink.MAVLink_local_position_ned_message(ms, f(), f(), f(), f(), f(), f()),
        mavlink.MAVLink_local_position_ned_message(ms, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0),
        mavlink.MAVLink_attitude_message(ms, f(), f(), f(), 0.0, 0.0, 0.0),
        mavlink.MAVLink_heartbeat_message(2, 12, int(rng.integers(0, 256)), ms, 4, 3),
        mavlink.MAVLink_command_ack_message(176, 0, 0, 0, 255, 190),
        mavlink.MAVLink_extended_sys_state_message(0, 0),  # all zero: one byte stays
        mavlink.MAVLink_statustext_message(6, b"through pymavlink: a string"),
        mavlink.MAVLink_attitude_quaternion_message(ms, f(), f(), f(), f(), f(), f(), f()),
    ]


def test_the_fast_framing_writes_what_pymavlink_writes():
    rng = np.random.default_rng(4)
    ours = mavlink.MAVLink(None, srcSystem=7, srcComponent=1)
    theirs = mavlink.MAVLink(None, srcSystem=7, srcComponent=1)
    ours.seq = theirs.seq = 250  # the sequence wraps in both
    for _ in range(50):
        for message in _random_messages(rng):
            expected = pymavlink_pack(theirs, message)
            assert wire.pack(ours, message) == expected, message.get_type()
            assert ours.seq == theirs.seq


def test_a_lone_setpoint_decodes_as_pymavlink_decodes_it_and_nothing_else_does():
    rng = np.random.default_rng(5)
    sender = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    reader = mavlink.MAVLink(None)
    for k in range(50):
        q = [float(c) for c in rng.normal(size=4)]
        thrust = 0.0 if k % 5 == 0 else float(rng.uniform())  # trailing zeros stripped
        data = pymavlink_pack(
            sender,
            mavlink.MAVLink_set_attitude_target_message(
                k, 1 + k % 3, 1, int(rng.integers(0, 256)), q, 0.0, 0.0, 0.0, thrust
            ),
        )
        fast = wire.lone_setpoint(data)
        (slow,) = parse_datagram(reader, data, True)
        assert fast.to_dict() == slow.to_dict()
        assert (fast.get_srcSystem(), fast.get_srcComponent()) == (255, 190)
        assert fast.get_seq() == slow.get_seq()
        corrupted = bytearray(data)
        corrupted[12] ^= 0x10
        assert wire.lone_setpoint(bytes(corrupted)) is None  # pymavlink judges it
        assert wire.lone_setpoint(data + data) is None  # two frames: pymavlink's
        assert wire.lone_setpoint(data[:-1]) is None
    heartbeat = pymavlink_pack(sender, mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3))
    assert wire.lone_setpoint(heartbeat) is None


def test_a_fleets_ports_are_below_the_ephemeral_range():
    """``free_udp_ports``: 150 consecutive ports, all free, none where the kernel binds
    the emulator's own sockets (ports bound to 0) — 150 of those among the daemon's 150
    collided about one run in two."""
    low, high = ephemeral_ports()
    for seed in range(5):
        base = free_udp_ports(150, random.Random(seed))
        assert base + 150 <= low, (base, low, high)
        probes = []
        try:
            for port in range(base, base + 150):
                probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                probes.append(probe)
                probe.bind(("127.0.0.1", port))
        finally:
            for probe in probes:
                probe.close()
