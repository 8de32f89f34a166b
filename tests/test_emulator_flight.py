"""The emulator flown by a plain scripted pymavlink client, both flavours, real UDP, lockstep.

pre-stream → mode → arm → climb → hover → land → disarm, with the refusals a
real autopilot makes along the way; the flight is then scored from the
emulator's ground-truth file, not from what the client saw.
"""

import time

import pytest
from mavclient import (
    ARDUPILOT_GUIDED_NOGPS,
    PX4_OFFBOARD,
    ScriptedClient,
    altitude_hold,
    emulator,
    read_truth,
)

from madrc_offboard.mavlink import FORCE_DISARM_MAGIC, mavlink

ACCEPTED = mavlink.MAV_RESULT_ACCEPTED
ON_GROUND = mavlink.MAV_LANDED_STATE_ON_GROUND


def _enter_external_mode(c: ScriptedClient, flavour: str) -> None:
    if flavour == "px4":
        c.command(mavlink.MAV_CMD_DO_SET_MODE, 1, 6)
        c.wait(lambda: c.custom_mode() == PX4_OFFBOARD, 10)
    else:
        assert c.command(mavlink.MAV_CMD_DO_SET_MODE, 1, ARDUPILOT_GUIDED_NOGPS) == ACCEPTED
        c.wait(lambda: c.custom_mode() == ARDUPILOT_GUIDED_NOGPS, 10)


@pytest.mark.parametrize("flavour", ["px4", "ardupilot"])
def test_scripted_flight(client, tmp_path, flavour):
    truth = tmp_path / "truth.csv"
    c = client
    with emulator(c.port, "--lockstep", "--autopilot", flavour, "--truth", str(truth)) as run:
        c.wait(lambda: c.heartbeat() is not None, 10)
        hb = c.heartbeat()
        assert hb.type == mavlink.MAV_TYPE_QUADROTOR
        expected = (
            mavlink.MAV_AUTOPILOT_PX4 if flavour == "px4" else mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA
        )
        assert hb.autopilot == expected and not c.armed()
        for message_id in (
            mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
            mavlink.MAVLINK_MSG_ID_ATTITUDE,
            mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE,  # ArduPilot streams only what is asked
        ):
            assert c.set_rate(message_id, 50) == ACCEPTED
        if flavour == "px4":
            # OFFBOARD is refused before setpoints have streamed for more than a second
            assert (
                c.command(mavlink.MAV_CMD_DO_SET_MODE, 1, 6)
                == mavlink.MAV_RESULT_TEMPORARILY_REJECTED
            )
        else:
            # thrust is thrust only with GUID_OPTIONS bit 3
            assert c.read_param("GUID_OPTIONS") == 0
            assert c.set_param("GUID_OPTIONS", 8, mavlink.MAV_PARAM_TYPE_INT32) == 8
        c.controller = lambda p, v, t: (0.0, 0.0, 0.0, 0.0)  # the pre-stream: level, idle
        c.fly_for(1.5)
        _enter_external_mode(c, flavour)
        assert c.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == ACCEPTED
        c.wait(c.armed, 5)
        c.controller = altitude_hold(-1.0)
        c.fly_for(6.0 if flavour == "px4" else 8.5)  # ArduPilot's motors start 2.5 s late
        assert abs(c.position[2] + 1.0) < 0.1, c.position
        # a plain disarm in the air is refused, as each autopilot refuses it
        refused = (
            mavlink.MAV_RESULT_TEMPORARILY_REJECTED
            if flavour == "px4"
            else mavlink.MAV_RESULT_FAILED
        )
        assert c.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0) == refused
        assert c.armed()
        start = c.sim_s

        def descend(p, v, t):
            if p[2] > -0.02 and t > start + 2.0:  # down: the land detectors want thrust 0
                return 0.0, 0.0, 0.0, 0.0
            return altitude_hold(min(-1.0 + 0.5 * (t - start), 0.3))(p, v, t)

        c.controller = descend
        c.wait(lambda: c.landed_state() == ON_GROUND and c.sim_s > start + 2.0, 60)
        assert c.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0) == ACCEPTED
        c.wait(lambda: not c.armed(), 5)
        c.controller = None
    assert run.summary["steps"] > 0
    assert run.summary["autopilot"].get("setpoints_refused", 0) == 0
    assert run.summary["counters"].get("malformed", 0) == 0
    t = read_truth(truth)
    assert min(t["down_m"]) == pytest.approx(-1.0, abs=0.15)  # climbed to about 1 m
    assert t["down_m"][-1] == pytest.approx(0.0, abs=1e-6)  # and is back on the ground
    assert t["armed"][-1] == 0
    modes = set(t["mode"])
    assert ("OFFBOARD" if flavour == "px4" else "GUIDED_NOGPS") in modes


def test_forced_disarm_in_the_air_cuts_the_motors(client, tmp_path):
    truth = tmp_path / "truth.csv"
    c = client
    with emulator(c.port, "--lockstep", "--truth", str(truth)):
        c.wait(lambda: c.heartbeat() is not None, 10)
        c.set_rate(mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 50)
        c.controller = lambda p, v, t: (0.0, 0.0, 0.0, 0.0)
        c.fly_for(1.5)
        _enter_external_mode(c, "px4")
        c.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        c.controller = altitude_hold(-2.0)
        c.fly_for(4.0)
        assert c.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, FORCE_DISARM_MAGIC) == ACCEPTED
        c.wait(lambda: not c.armed(), 5)
        c.fly_for(1.0)
    t = read_truth(truth)
    assert t["down_m"][-1] == pytest.approx(0.0, abs=1e-6)  # it fell


def test_offboard_loss_lands_and_disarms(client, tmp_path):
    truth = tmp_path / "truth.csv"
    c = client
    with emulator(c.port, "--lockstep", "--speed", "5", "--truth", str(truth)):
        c.wait(lambda: c.heartbeat() is not None, 10)
        c.set_rate(mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 50)
        c.set_rate(mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE, 10)
        c.controller = lambda p, v, t: (0.0, 0.0, 0.0, 0.0)
        c.fly_for(1.5)
        _enter_external_mode(c, "px4")
        c.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        c.controller = altitude_hold(-1.5)
        c.fly_for(5.0)
        c.controller = None  # the controller goes silent
        c.wait(lambda: c.custom_mode() == (4 << 16 | 6 << 24), 20)  # AUTO.LAND
        c.wait(lambda: not c.armed(), 30)
        texts = [m.text for m in c.received if m.get_type() == "STATUSTEXT"]
    assert any("offboard lost" in text for text in texts)
    t = read_truth(truth)
    assert t["down_m"][-1] == pytest.approx(0.0, abs=1e-6)
    assert "AUTO.LAND" in set(t["mode"])
    # it landed, it did not fall: the descent never exceeded the land speed by much
    speeds = [v for v, m in zip(t["vd_m_s"], t["mode"], strict=True) if m == "AUTO.LAND"]
    assert max(speeds) < 1.2


def test_a_silent_client_after_a_fast_lockstep_run_finds_it_in_real_time(client):
    """Lockstep ran the simulation far ahead of the wall clock; when the controller falls
    silent the emulator goes on in real time from there — positions and heartbeats, a
    prompt exit on SIGTERM — instead of freezing for as long as it had run ahead."""
    c = client
    with emulator(c.port, "--lockstep") as run:
        c.wait(lambda: c.heartbeat() is not None, 10)
        c.set_rate(mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 50)
        c.controller = lambda p, v, t: (0.0, 0.0, 0.0, 0.0)
        started = time.monotonic()
        c.fly_for(30.0)
        assert time.monotonic() - started < 20.0  # lockstep ran ahead of the wall clock
        c.controller = None
        silent, sim_at_silence, seen = time.monotonic(), c.sim_s, len(c.received)
        c.wait(lambda: time.monotonic() - silent > 3.0, 10)
        since = c.received[seen:]
        assert c.sim_s - sim_at_silence > 2.0, (c.sim_s, sim_at_silence)
        assert sum(1 for m in since if m.get_type() == "HEARTBEAT") >= 2
        stopping = time.monotonic()
    assert time.monotonic() - stopping < 2.0 and run.summary, run.stderr[-2000:]
