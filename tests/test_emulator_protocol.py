"""What the emulator does on the wire beyond a nominal flight: hostile input, protocol
details a GCS relies on, ArduPilot's guided semantics, the link faults."""

import math
import random
import time

import numpy as np
import pytest
from mavclient import HOVER_THRUST, ScriptedClient, altitude_hold, emulator, read_truth

from madrc_offboard.mavlink import mavlink, pack

ACCEPTED = mavlink.MAV_RESULT_ACCEPTED
POSITION = mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED


def _frame(c: ScriptedClient, message) -> bytes:
    return pack(c.conn.mav, message)


def _attitude_target(q, thrust, target=1):
    return mavlink.MAVLink_set_attitude_target_message(0, target, 1, 0b111, q, 0, 0, 0, thrust)


def _airborne(c: ScriptedClient, flavour: str, down_m: float = -2.0) -> None:
    c.wait(lambda: c.heartbeat() is not None, 10)
    c.set_rate(POSITION, 50)
    if flavour == "ardupilot":
        c.set_param("GUID_OPTIONS", 8, mavlink.MAV_PARAM_TYPE_INT32)
    c.controller = lambda p, v, t: (0.0, 0.0, 0.0, 0.0)
    c.fly_for(1.5)
    c.command(mavlink.MAV_CMD_DO_SET_MODE, 1, 6 if flavour == "px4" else 20)
    assert c.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == ACCEPTED
    c.controller = altitude_hold(down_m)
    c.fly_for(5.0)


def test_hostile_input_is_dropped_and_counted(client):
    c = client
    rng = random.Random(7)
    # 2× real time, not 10×: OFFBOARD asks for a stream with no gap of 0.5 s simulated,
    # which at 10× a client held up 50 ms by a loaded machine breaks (CI on a78950b)
    with emulator(c.port, "--speed", "2") as run:
        c.wait(lambda: c.heartbeat() is not None, 10)
        good = _frame(c, mavlink.MAVLink_command_long_message(1, 1, 31337, 0, 0, 0, 0, 0, 0, 0, 0))
        bad_crc = bytearray(good)
        bad_crc[-1] ^= 0xFF
        hostile = [
            bytes(rng.getrandbits(8) for _ in range(200)),
            good[: len(good) // 2],
            bytes(bad_crc),
            bytes(10_000),
            _frame(c, _attitude_target([0.0, 0.0, 0.0, 0.0], 0.5)),
            _frame(c, _attitude_target([math.nan, 0.0, 0.0, 0.0], 0.5)),
            _frame(c, _attitude_target([1.0, 0.0, 0.0, 0.0], math.inf)),
            _frame(c, _attitude_target([1.0, 0.0, 0.0, 0.0], 0.5, target=42)),  # not for us
            _frame(c, mavlink.MAVLink_command_long_message(1, 1, 400, 0, *([math.nan] * 7))),
            _frame(c, mavlink.MAVLink_param_set_message(1, 1, b"NO_SUCH_PARAM", 1.0, 9)),
            _frame(c, mavlink.MAVLink_param_set_message(1, 1, b"COM_OF_LOSS_T", math.nan, 9)),
            _frame(c, mavlink.MAVLink_param_request_read_message(1, 1, b"", 999)),
        ]
        # and a thousand valid frames with a bit flipped somewhere
        for _ in range(1000):
            frame = bytearray(good)
            frame[rng.randrange(len(frame))] ^= 1 << rng.randrange(8)
            hostile.append(bytes(frame))
        for i, data in enumerate(hostile):
            c.conn.write(data)
            if i % 50 == 49:  # paced, so that the kernel's socket buffer does not drop any
                time.sleep(0.02)
        # an unknown command is answered, not ignored
        assert c.command(31337) == mavlink.MAV_RESULT_UNSUPPORTED
        # and the vehicle still works: a valid stream and a mode change go through
        c.controller = lambda p, v, t: (0.0, 0.0, 0.0, 0.0)
        c.set_rate(POSITION, 50)
        c.fly_for(1.5)
        assert c.command(mavlink.MAV_CMD_DO_SET_MODE, 1, 6) == ACCEPTED
    counters, autopilot = run.summary["counters"], run.summary["autopilot"]
    assert run.summary["uplink"]["offered"] >= len(hostile)  # every datagram was read
    assert counters["malformed"] >= 800  # most bit flips break the CRC
    assert autopilot["setpoints_refused"] == 3
    assert autopilot["params_unknown"] >= 1 and autopilot["params_refused"] == 1
    assert run.process.returncode == 0


def test_an_emulator_behind_its_clock_still_reads_what_it_is_sent(client):
    """An emulator that cannot keep up (here its clock 10⁵× real time, so every step is
    due before the last one ends) reads its sockets between steps, as a SITL's receive
    thread does. It had read them only while waiting for a step: held behind by SCHED_RR
    workers, it flew 56 of 100 vehicles 0.6 s on their last setpoint, into PX4's offboard
    loss, though every setpoint had arrived in time."""
    c = client
    with emulator(c.port, "--speed", "100000") as run:
        c.wait(lambda: c.heartbeat() is not None, 10)
        version = mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION
        assert c.command(mavlink.MAV_CMD_REQUEST_MESSAGE, version, timeout_s=5) == ACCEPTED
        for _ in range(20):
            c.send_setpoint(0.0, 0.0, 0.0, HOVER_THRUST)
        c.wait(lambda: "AUTOPILOT_VERSION" in c.latest, 5)
        sent_s = c.sim_s
        c.wait(lambda: c.sim_s > sent_s + 1.0, 10)  # the simulation went on meanwhile
    assert run.summary["uplink"]["offered"] >= 21, run.summary["uplink"]
    assert run.summary["periods_skipped"] > 0  # it was behind: the periods it could not step


def test_protocol_details(client):
    c = client
    with emulator(c.port, "--speed", "10"):
        c.wait(lambda: c.heartbeat() is not None, 10)
        assert (
            c.command(mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
            == ACCEPTED
        )
        c.wait(lambda: "AUTOPILOT_VERSION" in c.latest, 5)
        assert c.latest["AUTOPILOT_VERSION"].capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
        c.conn.mav.timesync_send(0, 123456789)

        def replies():
            return [m for m in c.received if m.get_type() == "TIMESYNC" and m.ts1 == 123456789]

        # the reply: tc1 > 0 even at simulated time 0 (before the emulator's first step the
        # reply said tc1 = 0, which reads as a request — twice a CI failure)
        c.wait(lambda: replies(), 5)
        assert replies()[0].tc1 > 0, [(m.tc1, m.ts1) for m in replies()]
        odometry = mavlink.MAVLINK_MSG_ID_ODOMETRY
        assert c.set_rate(odometry, 50) == ACCEPTED
        c.wait(lambda: "ODOMETRY" in c.latest, 5)
        o = c.latest["ODOMETRY"]
        assert (o.frame_id, o.child_frame_id) == (
            mavlink.MAV_FRAME_LOCAL_NED,
            mavlink.MAV_FRAME_BODY_FRD,
        )
        assert c.command(mavlink.MAV_CMD_GET_MESSAGE_INTERVAL, odometry) == ACCEPTED
        c.wait(lambda: "MESSAGE_INTERVAL" in c.latest, 5)
        assert c.latest["MESSAGE_INTERVAL"].interval_us == 20000
        assert c.set_rate(99999, 50) == mavlink.MAV_RESULT_UNSUPPORTED
        assert c.set_rate(POSITION, 1000) == ACCEPTED  # granted, but clamped to 50 Hz
        c.fly_for(1.0)
        t0 = c.sim_s
        n0 = sum(1 for m in c.received if m.get_type() == "LOCAL_POSITION_NED")
        c.fly_for(1.0)
        n1 = sum(1 for m in c.received if m.get_type() == "LOCAL_POSITION_NED")
        assert (n1 - n0) / (c.sim_s - t0) == pytest.approx(50, rel=0.1)
        assert c.command(mavlink.MAV_CMD_DO_SET_MODE, 1, 42) == mavlink.MAV_RESULT_UNSUPPORTED


def test_ardupilot_guided_nogps_semantics(client, tmp_path):
    """Without GUID_OPTIONS bit 3 thrust is a climb rate; GUID_TIMEOUT levels and holds."""
    truth = tmp_path / "truth.csv"
    scenario = tmp_path / "motors-at-once.yaml"  # not ArduPilot's 2.5 s motor start
    scenario.write_text("autopilot: {motor_start_s: 0}\n")
    c = client
    with emulator(
        c.port,
        "--lockstep",
        "--speed",
        "10",
        "--autopilot",
        "ardupilot",
        "--truth",
        str(truth),
        "--noise-position",
        "0",
        "--noise-attitude",
        "0",
        "--scenario",
        str(scenario),
    ):
        c.wait(lambda: c.heartbeat() is not None, 10)
        c.set_rate(POSITION, 50)
        assert c.read_param("GUID_OPTIONS") == 0
        c.controller = lambda p, v, t: (0.0, 0.0, 0.0, 0.5)  # climb rate 0: stays down
        c.command(mavlink.MAV_CMD_DO_SET_MODE, 1, 20)
        assert c.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == ACCEPTED
        c.fly_for(1.0)
        assert c.position[2] == pytest.approx(0.0, abs=0.01)
        c.controller = lambda p, v, t: (0.0, 0.0, 0.0, 0.8)  # (0.8 − 0.5)·2·2.5 = 1.5 m/s up
        c.fly_for(2.0)
        assert c.velocity[2] == pytest.approx(-1.5, abs=0.15)
        c.controller = lambda p, v, t: (0.0, 0.0, 0.0, 0.5)
        c.fly_for(2.0)
        held = c.position[2]
        assert abs(c.velocity[2]) < 0.1
        assert c.set_param("GUID_TIMEOUT", 1.0, mavlink.MAV_PARAM_TYPE_REAL32) == 1.0
        c.controller = lambda p, v, t: (0.15, 0.0, 0.0, 0.5)  # roll right, then go silent
        c.fly_for(1.0)
        c.controller = None
        c.fly_for(2.5)
    t = read_truth(truth)
    last = -1
    assert abs(t["cmd_roll_rad"][last]) < 1e-9  # levelled after GUID_TIMEOUT
    assert t["down_m"][last] == pytest.approx(held, abs=0.3)  # and held its altitude


def test_ardupilot_land_mode_descends_and_disarms(client):
    c = client
    with emulator(c.port, "--lockstep", "--autopilot", "ardupilot", "--speed", "20"):
        _airborne(c, "ardupilot")
        assert c.command(mavlink.MAV_CMD_DO_SET_MODE, 1, 9) == ACCEPTED
        c.controller = None
        c.wait(lambda: not c.armed(), 60)
        assert c.position[2] == pytest.approx(0.0, abs=0.05)


def test_downlink_loss_and_blackout(client, tmp_path):
    c = client
    scenario = tmp_path / "lossy.yaml"
    scenario.write_text(
        "link:\n  downlink: {loss: 0.3}\n  blackouts: [{start_s: 6.0, duration_s: 2.0}]\n"
    )
    with emulator(
        c.port, "--lockstep", "--speed", "20", "--seed", "3", "--scenario", str(scenario)
    ) as run:
        c.wait(lambda: c.heartbeat() is not None, 20)
        c.set_rate(POSITION, 50)
        c.controller = lambda p, v, t: (0.0, 0.0, 0.0, 0.0)
        c.wait(lambda: c.sim_s > 10.0, 60)
    times = sorted({m.time_boot_ms for m in c.received if m.get_type() == "LOCAL_POSITION_NED"})
    in_blackout = [t for t in times if 6000 <= t < 8000]
    assert not in_blackout
    steady = [t for t in times if 2000 <= t < 6000]
    assert 0.6 < len(steady) / 200 < 0.8  # 50 Hz × 4 s, 30 % lost
    stats = run.summary["downlink"]
    assert stats["lost"] > 0 and stats["blacked_out"] > 0


def test_hover_thrust_constant_matches_the_plant():
    from sim_bridge.plant import PlantParams

    assert float(PlantParams().hover_thrust()[0]) == pytest.approx(HOVER_THRUST, abs=1e-3)


@pytest.mark.parametrize("flavour", ["px4", "ardupilot"])
def test_tilt_limit_keeps_the_direction(flavour):
    """A setpoint beyond the autopilot's tilt limit is flown at the limit, same direction."""
    from madrc_offboard.control.attitude import actuator_acceleration, tilt_rad
    from sim_bridge.autopilot import Autopilot
    from sim_bridge.scenario import Scenario, parse_scenario, plant_params

    scenario = parse_scenario(f"autopilot: {{flavour: {flavour}}}\n") if flavour else Scenario()
    pilot = Autopilot(scenario, plant_params(scenario))
    limit = pilot.tilt_max_rad
    for roll, pitch in [(0.9, 0.0), (0.0, -1.0), (0.6, 0.7), (-0.8, 0.5)]:
        limited = pilot._limit_tilt(roll, pitch)
        assert float(tilt_rad(*limited)) == pytest.approx(limit, abs=1e-9)
        wanted = actuator_acceleration(roll, pitch, 0.3, 1.0, 0.0)[:2]
        got = actuator_acceleration(*limited, 0.3, 1.0, 0.0)[:2]
        assert float(wanted @ got) / (
            float(np.linalg.norm(wanted)) * float(np.linalg.norm(got))
        ) == pytest.approx(1.0)
    assert pilot._limit_tilt(0.1, -0.2) == (0.1, -0.2)


def test_type_mask_is_honoured():
    """ATTITUDE_IGNORE keeps the previous attitude, THROTTLE_IGNORE the previous thrust."""
    from sim_bridge.autopilot import Autopilot
    from sim_bridge.scenario import Scenario, plant_params

    scenario = Scenario()
    pilot = Autopilot(scenario, plant_params(scenario))
    rolled = [math.cos(0.1), math.sin(0.1), 0.0, 0.0]  # roll 0.2 rad

    def send(q, thrust, mask, now):
        pilot.handle(
            mavlink.MAVLink_set_attitude_target_message(0, 1, 1, mask, q, 0, 0, 0, thrust),
            now,
            None,
        )
        return pilot.setpoint

    first = send(rolled, 0.6, 0b111, 0.0)
    assert (round(first.roll_rad, 9), first.thrust) == (0.2, 0.6)
    same_attitude = send(
        [1.0, 0.0, 0.0, 0.0], 0.3, 0b111 | mavlink.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE, 0.02
    )
    assert (round(same_attitude.roll_rad, 9), same_attitude.thrust) == (0.2, 0.3)
    same_thrust = send(
        [1.0, 0.0, 0.0, 0.0], 0.9, 0b111 | mavlink.ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE, 0.04
    )
    assert (same_thrust.roll_rad, same_thrust.thrust) == (0.0, 0.3)
    clipped = send([1.0, 0.0, 0.0, 0.0], 1.7, 0b111, 0.06)
    assert clipped.thrust == 1.0 and pilot.counters["thrust_clipped"] == 1
    send([0.5, 0.0, 0.0, 0.0], 0.5, 0, 0.08)  # body rates asked for: flown as attitude, counted
    assert pilot.counters["body_rates_ignored"] == 1


def test_lockstep_flight_through_a_bad_link(client, tmp_path):
    """Latency, jitter, loss, duplicates, reordering and corruption both ways: still flies."""
    scenario = tmp_path / "bad-link.yaml"
    direction = (
        "{loss: 0.05, latency_ms: 30, jitter_ms: 10, duplicate: 0.05, reorder: 0.05, corrupt: 0.02}"
    )
    scenario.write_text(f"link:\n  uplink: {direction}\n  downlink: {direction}\n")
    truth = tmp_path / "truth.csv"
    with emulator(
        client.port, "--lockstep", "--scenario", str(scenario), "--truth", str(truth)
    ) as run:
        _airborne(client, "px4", down_m=-1.5)
        client.fly_for(5.0)
    t = read_truth(truth)
    tail = t["down_m"][-100:]
    assert max(abs(d + 1.5) for d in tail) < 0.2
    for direction in ("uplink", "downlink"):
        stats = run.summary[direction]
        assert stats["lost"] and stats["duplicated"] and stats["reordered"] and stats["corrupted"]
    assert run.summary["counters"]["malformed"] > 0  # the corrupted ones, dropped
