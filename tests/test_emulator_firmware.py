"""What only real firmware showed (issue 7, docs/firmware.md), on the wire: raw pymavlink
over real UDP against the emulator subprocess, one test per behaviour, each with the
values measured on PX4 v1.16.0 SITL (SIH) and ArduCopter 4.7.0-dev SITL."""

import time

import pytest
from mavclient import ScriptedClient, altitude_hold, emulator, read_truth

from madrc_offboard.mavlink import mavlink

ACCEPTED = mavlink.MAV_RESULT_ACCEPTED
REJECTED = mavlink.MAV_RESULT_TEMPORARILY_REJECTED
FAILED = mavlink.MAV_RESULT_FAILED
IN_PROGRESS = mavlink.MAV_RESULT_IN_PROGRESS
POSITION = mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED
ATTITUDE = mavlink.MAVLINK_MSG_ID_ATTITUDE
STATE = mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE
SYS_STATUS = mavlink.MAVLINK_MSG_ID_SYS_STATUS
EKF = mavlink.MAVLINK_MSG_ID_EKF_STATUS_REPORT
ARM_DISARM = mavlink.MAV_CMD_COMPONENT_ARM_DISARM
SET_MODE = mavlink.MAV_CMD_DO_SET_MODE
PREARM = mavlink.MAV_SYS_STATUS_PREARM_CHECK
ON_GROUND, IN_AIR = mavlink.MAV_LANDED_STATE_ON_GROUND, mavlink.MAV_LANDED_STATE_IN_AIR
QUIET = ("--noise-position", "0", "--noise-attitude", "0")


def _scenario(tmp_path, text: str) -> tuple[str, str]:
    path = tmp_path / "scenario.yaml"
    path.write_text(text)
    return "--scenario", str(path)


def _timed(received: list) -> list[tuple[float, object]]:
    """(simulated time, message): the time is the last time_boot_ms heard before it."""
    now, out = 0.0, []
    for message in received:
        stamp = getattr(message, "time_boot_ms", None)
        if stamp is not None:
            now = max(now, stamp / 1000.0)
        out.append((now, message))
    return out


def _rates(received: list, start_s: float, end_s: float) -> dict[str, float]:
    counts: dict[str, int] = {}
    for t, message in _timed(received):
        if start_s <= t < end_s:
            counts[message.get_type()] = counts.get(message.get_type(), 0) + 1
    return {kind: n / (end_s - start_s) for kind, n in counts.items()}


def _texts(c: ScriptedClient, since: int = 0) -> list:
    return [m for m in c.received[since:] if m.get_type() == "STATUSTEXT"]


def _acks(c: ScriptedClient, command: int, since: int = 0) -> list:
    return [m for m in c.received[since:] if m.get_type() == "COMMAND_ACK" and m.command == command]


def _sim_s(c: ScriptedClient) -> float:
    timed = _timed(c.received)
    return timed[-1][0] if timed else 0.0


def _until_sim(c: ScriptedClient, sim_s: float, timeout_s: float = 30.0) -> None:
    c.wait(lambda: _sim_s(c) >= sim_s, timeout_s)


# --- 1. streams until asked ---------------------------------------------------------------


def test_ardupilot_streams_nothing_but_heartbeat_until_asked(client):
    """ArduCopter on a link that has not asked: HEARTBEAT only; each stream starts with
    its own SET_MESSAGE_INTERVAL."""
    c = client
    with emulator(c.port, "--autopilot", "ardupilot", "--speed", "10"):
        c.wait(lambda: c.heartbeat() is not None, 10)
        deadline = time.monotonic() + 0.5  # 5 simulated seconds
        c.wait(lambda: time.monotonic() > deadline, 5)
        assert {m.get_type() for m in c.received} == {"HEARTBEAT"}
        assert c.set_rate(ATTITUDE, 50) == ACCEPTED
        c.wait(lambda: "ATTITUDE" in c.latest, 5)
        assert "LOCAL_POSITION_NED" not in c.latest and "SYS_STATUS" not in c.latest
        assert c.set_rate(POSITION, 20) == ACCEPTED
        c.wait(lambda: "LOCAL_POSITION_NED" in c.latest, 5)
        start = _sim_s(c)
        _until_sim(c, start + 2.0)
        rates = _rates(c.received, start + 0.5, start + 2.0)
        assert rates["LOCAL_POSITION_NED"] == pytest.approx(20, rel=0.1)
        assert rates["ATTITUDE"] == pytest.approx(50, rel=0.1)
        assert {"SYS_STATUS", "EXTENDED_SYS_STATE", "EKF_STATUS_REPORT"}.isdisjoint(rates)


# --- 2. default stream rates --------------------------------------------------------------


def test_px4_streams_at_its_offboard_link_rates_and_honours_set_message_interval(client):
    """PX4's offboard link (14540) by default: LOCAL_POSITION_NED 30 Hz, ATTITUDE 100 Hz,
    EXTENDED_SYS_STATE and SYS_STATUS 5 Hz; SET_MESSAGE_INTERVAL 50 Hz gives 50 Hz."""
    c = client
    with emulator(c.port, "--speed", "10"):
        _until_sim(c, 3.0)
        rates = _rates(c.received, 1.0, 3.0)
        print("px4 default rates", rates)
        assert rates["LOCAL_POSITION_NED"] == pytest.approx(30, rel=0.05)
        assert rates["ATTITUDE"] == pytest.approx(100, rel=0.05)
        assert rates["EXTENDED_SYS_STATE"] == pytest.approx(5, rel=0.15)
        assert rates["SYS_STATUS"] == pytest.approx(5, rel=0.15)
        assert c.set_rate(POSITION, 50) == ACCEPTED
        assert c.set_rate(ATTITUDE, 50) == ACCEPTED
        start = _sim_s(c)
        _until_sim(c, start + 2.5)
        rates = _rates(c.received, start + 0.5, start + 2.5)
        assert rates["LOCAL_POSITION_NED"] == pytest.approx(50, rel=0.05)
        assert rates["ATTITUDE"] == pytest.approx(50, rel=0.05)
        stamps = [m.time_boot_ms for m in c.received if m.get_type() == "ATTITUDE"][-20:]
        assert len(set(stamps)) == len(stamps)  # one time stamp each


# --- 3. estimator warm-up -----------------------------------------------------------------


def test_px4_is_uninit_and_refuses_arming_until_its_estimator_is_ready(client, tmp_path):
    """PX4 (ready 4.4 s after boot): HEARTBEAT UNINIT, SYS_STATUS PREARM present but not
    healthy, ARM → TEMPORARILY_REJECTED + "Arming denied: Resolve system health
    failures first" (severity 2); then STANDBY, healthy, ARM accepted."""
    c = client
    scenario = _scenario(tmp_path, "autopilot: {estimator_ready_s: 4.4}\n")
    with emulator(c.port, "--speed", "5", *scenario):
        c.wait(lambda: "SYS_STATUS" in c.latest, 10)
        assert c.heartbeat().system_status == mavlink.MAV_STATE_UNINIT
        status = c.latest["SYS_STATUS"]
        assert status.onboard_control_sensors_present & PREARM
        assert status.onboard_control_sensors_enabled & PREARM
        assert not status.onboard_control_sensors_health & PREARM
        before = len(c.received)
        assert c.command(ARM_DISARM, 1) == REJECTED
        c.wait(lambda: len(_texts(c, before)) >= 2, 5)
        chunks = _texts(c, before)[:2]
        assert all(m.severity == mavlink.MAV_SEVERITY_CRITICAL for m in chunks)
        # 51 characters and PX4's tab: two chunks of one id (behaviour 8)
        assert "".join(m.text for m in chunks) == (
            "Arming denied: Resolve system health failures first\t"
        )
        assert chunks[0].id == chunks[1].id != 0 and [m.chunk_seq for m in chunks] == [0, 1]
        assert _sim_s(c) < 4.4
        c.wait(lambda: c.heartbeat().system_status == mavlink.MAV_STATE_STANDBY, 10)
        ready_s = _sim_s(c)
        print(f"px4 ready at {ready_s:.2f} s")
        assert 4.4 <= ready_s <= 4.4 + 1.1  # the next 1 Hz HEARTBEAT
        c.wait(lambda: c.latest["SYS_STATUS"].onboard_control_sensors_health & PREARM, 5)
        assert c.command(ARM_DISARM, 1) == ACCEPTED


def test_ardupilot_has_no_local_position_until_its_ekf_uses_gps(client, tmp_path):
    """ArduCopter (EKF on GPS 41.5 s after boot): no LOCAL_POSITION_NED though asked,
    EKF_STATUS_REPORT 0x00a7 (constant position), ARM → FAILED + "PreArm: …"; then
    "EKF3 IMU0 is using GPS", LOCAL_POSITION_NED at the asked rate, 0x033f, ARM accepted."""
    c = client
    scenario = _scenario(tmp_path, "autopilot: {estimator_ready_s: 41.5}\n")
    with emulator(c.port, "--autopilot", "ardupilot", "--speed", "40", *scenario):
        c.wait(lambda: c.heartbeat() is not None, 10)
        for message_id in (ATTITUDE, POSITION, EKF, SYS_STATUS):
            assert c.set_rate(message_id, 50 if message_id in (ATTITUDE, POSITION) else 2) == (
                ACCEPTED
            )
        c.wait(lambda: "EKF_STATUS_REPORT" in c.latest and "SYS_STATUS" in c.latest, 10)
        assert c.latest["EKF_STATUS_REPORT"].flags == 0x00A7
        assert not c.latest["SYS_STATUS"].onboard_control_sensors_health & PREARM
        before = len(c.received)
        assert c.command(ARM_DISARM, 1) == FAILED
        c.wait(lambda: _texts(c, before), 5)
        assert _texts(c, before)[0].text.startswith("PreArm: ")
        assert _sim_s(c) < 41.5
        c.wait(lambda: "LOCAL_POSITION_NED" in c.latest, 30)
        first = next((t, m) for t, m in _timed(c.received) if m.get_type() == "LOCAL_POSITION_NED")
        announced = next(
            t for t, m in _timed(c.received) if m.get_type() == "STATUSTEXT" and "GPS" in m.text
        )
        print(f"ardupilot: EKF on GPS at {announced:.2f} s, first position {first[0]:.2f} s")
        assert 41.5 <= first[1].time_boot_ms / 1000 <= 41.6
        assert announced <= first[1].time_boot_ms / 1000
        assert any(
            m.get_type() == "STATUSTEXT" and m.text == "EKF3 IMU0 is using GPS" for m in c.received
        )
        c.wait(lambda: c.latest["EKF_STATUS_REPORT"].flags == 0x033F, 10)
        c.wait(lambda: c.latest["SYS_STATUS"].onboard_control_sensors_health & PREARM, 10)
        assert c.command(ARM_DISARM, 1) == ACCEPTED


# --- 4. the land detector wants low thrust --------------------------------------------------


def _hop_and_sit(c: ScriptedClient, flavour: str, ground_thrust: float) -> float:
    """Arm, climb to 1 m, come down onto the ground and sit there at ``ground_thrust``;
    returns the simulated time of ground contact."""
    c.wait(lambda: c.heartbeat() is not None, 10)
    c.set_rate(POSITION, 50)
    c.set_rate(STATE, 50)
    if flavour == "ardupilot":
        c.set_rate(ATTITUDE, 50)
        c.set_param("GUID_OPTIONS", 8, mavlink.MAV_PARAM_TYPE_INT32)
    c.controller = lambda p, v, t: (0.0, 0.0, 0.0, 0.0)
    c.fly_for(1.5)
    c.command(SET_MODE, 1, 6 if flavour == "px4" else 20)
    assert c.command(ARM_DISARM, 1) == ACCEPTED
    c.controller = altitude_hold(-1.0)
    c.fly_for(6.0)
    c.controller = altitude_hold(0.3)  # aim below the ground: it comes down and stays
    c.wait(lambda: c.position[2] > -0.001 and abs(c.velocity[2]) < 0.05, 30)
    contact_s = c.sim_s
    c.controller = lambda p, v, t: (0.0, 0.0, 0.0, ground_thrust)
    return contact_s


@pytest.mark.parametrize(
    ("flavour", "refused", "text"),
    [
        ("px4", REJECTED, "Disarming denied: not landed\t"),
        ("ardupilot", FAILED, None),
    ],
)
def test_land_detector_needs_low_thrust_and_refuses_a_disarm_before(
    client, tmp_path, flavour, refused, text
):
    """PX4 (thrust ≤ 0.09) and ArduCopter (thrust 0): at thrust 0.2 on the ground it
    never says ON_GROUND and refuses DISARM (PX4: TEMPORARILY_REJECTED + STATUSTEXT,
    ArduPilot: FAILED, no text); at thrust 0 ON_GROUND comes after 2.1 s (PX4) / 1.05 s
    (ArduPilot), a DISARM is accepted after PX4's maybe-landed (1.5 s)."""
    c = client
    scenario = _scenario(tmp_path, "autopilot: {motor_start_s: 0}\n")
    with emulator(c.port, "--lockstep", "--autopilot", flavour, *QUIET, *scenario):
        _hop_and_sit(c, flavour, 0.2)
        c.fly_for(6.0)
        assert c.landed_state() == IN_AIR
        before = len(c.received)
        assert c.command(ARM_DISARM, 0) == refused
        c.fly_for(0.5)
        texts = [m.text for m in _texts(c, before)]
        assert texts == ([text] if text else []), texts
        c.controller = lambda p, v, t: (0.0, 0.0, 0.0, 0.0)
        low_s = c.sim_s
        on_ground_s = None
        while c.command(ARM_DISARM, 0, retry_s=0.05) != ACCEPTED:
            if on_ground_s is None and c.landed_state() == ON_GROUND:
                on_ground_s = c.sim_s
            c.fly_for(0.05)
        accepted_s = c.sim_s
        print(f"{flavour}: disarm accepted {accepted_s - low_s:.2f} s after thrust 0")
        detect_s, lead_s = (2.1, 0.6) if flavour == "px4" else (1.05, 0.0)
        assert accepted_s - low_s == pytest.approx(detect_s - lead_s, abs=0.12)
        if flavour == "px4":  # maybe landed: accepted before its landed_state says ON_GROUND
            assert on_ground_s is None


@pytest.mark.parametrize(("flavour", "detect_s", "disarm_s"), [("px4", 2.1, 2.0)])
def test_land_detector_times_and_the_disarm_after_landing(
    client, tmp_path, flavour, detect_s, disarm_s
):
    """Thrust 0 on the ground: ON_GROUND after the detector's time, then it disarms
    itself COM_DISARM_LAND later ("Disarmed" STATUSTEXT)."""
    c = client
    truth = tmp_path / "truth.csv"
    with emulator(c.port, "--lockstep", "--autopilot", flavour, "--truth", str(truth), *QUIET):
        _hop_and_sit(c, flavour, 0.0)
        low_s = c.sim_s
        c.wait(lambda: c.landed_state() == ON_GROUND, 30)
        on_ground_s = c.sim_s
        c.wait(lambda: not c.armed(), 30)
        c.fly_for(0.5)
    t = read_truth(truth)
    lowered = next(
        i for i, tt in enumerate(t["time_s"]) if tt >= low_s - 0.1 and t["cmd_thrust"][i] == 0.0
    )
    disarmed = next(i for i in range(lowered, len(t["armed"])) if t["armed"][i] == 0)
    on_ground = next(i for i in range(lowered, len(t["armed"])) if t["landed_state"][i] == 1)
    detected = t["time_s"][on_ground] - t["time_s"][lowered]
    auto = t["time_s"][disarmed] - t["time_s"][on_ground]
    print(f"{flavour}: ON_GROUND {detected:.2f} s after thrust 0, disarmed {auto:.2f} s later")
    assert detected == pytest.approx(detect_s, abs=0.1)
    assert auto == pytest.approx(disarm_s, abs=0.05)
    assert on_ground_s >= low_s


def test_ardupilot_disarms_itself_ten_seconds_after_landing(client, tmp_path):
    c = client
    truth = tmp_path / "truth.csv"
    flags = ("--autopilot", "ardupilot", "--truth", str(truth), *QUIET)
    scenario = _scenario(tmp_path, "autopilot: {motor_start_s: 0}\n")
    with emulator(c.port, "--lockstep", *flags, *scenario):
        _hop_and_sit(c, "ardupilot", 0.0)
        c.wait(lambda: not c.armed(), 60)
        c.fly_for(0.5)
    t = read_truth(truth)
    last_flying = max(i for i, s in enumerate(t["landed_state"]) if s == IN_AIR)
    on_ground = last_flying + 1
    disarmed = next(i for i in range(on_ground, len(t["armed"])) if t["armed"][i] == 0)
    lowered = next(i for i in range(last_flying, -1, -1) if t["cmd_thrust"][i] > 0.0) + 1
    print(
        f"ardupilot: ON_GROUND {t['time_s'][on_ground] - t['time_s'][lowered]:.2f} s after "
        f"thrust 0, disarmed {t['time_s'][disarmed] - t['time_s'][on_ground]:.2f} s later"
    )
    assert t["time_s"][on_ground] - t["time_s"][lowered] == pytest.approx(1.05, abs=0.1)
    assert t["time_s"][disarmed] - t["time_s"][on_ground] == pytest.approx(10.0, abs=0.05)


# --- 5. ArduPilot's motors start late -------------------------------------------------------


@pytest.mark.parametrize(("flavour", "start_s"), [("ardupilot", 2.5), ("px4", 0.0)])
def test_motors_give_no_thrust_until_spooled_up(client, tmp_path, flavour, start_s):
    """ArduCopter: ARMING_DELAY_SEC 2 s + MOT_SPOOL_TIME 0.5 s of no thrust after arming,
    landed_state ON_GROUND → IN_AIR when the commanded thrust reaches the motors; PX4 at
    once."""
    c = client
    truth = tmp_path / "truth.csv"
    with emulator(c.port, "--lockstep", "--autopilot", flavour, "--truth", str(truth), *QUIET):
        c.wait(lambda: c.heartbeat() is not None, 10)
        c.set_rate(POSITION, 50)
        c.set_rate(STATE, 50)
        if flavour == "ardupilot":
            c.set_param("GUID_OPTIONS", 8, mavlink.MAV_PARAM_TYPE_INT32)
        c.controller = lambda p, v, t: (0.0, 0.0, 0.0, 0.3)  # below hover: stays down
        c.fly_for(1.5)
        c.command(SET_MODE, 1, 6 if flavour == "px4" else 20)
        assert c.command(ARM_DISARM, 1) == ACCEPTED
        c.fly_for(4.0)
    t = read_truth(truth)
    armed = next(i for i, a in enumerate(t["armed"]) if a == 1)
    spinning = next(i for i in range(armed, len(t["armed"])) if t["cmd_thrust"][i] > 0)
    delay = t["time_s"][spinning] - t["time_s"][armed]
    print(f"{flavour}: thrust reaches the motors {delay:.2f} s after arming")
    assert delay == pytest.approx(start_s, abs=0.03)
    if flavour == "ardupilot":
        assert set(t["landed_state"][armed:spinning]) == {ON_GROUND}
        assert t["landed_state"][spinning + 2] == IN_AIR
    assert max(t["down_m"]) == 0.0


# --- 6. height estimate bias and drift on the ground ------------------------------------------


def test_px4_height_estimate_is_biased_and_drifts_on_the_ground(client, tmp_path):
    """The reported down position: a constant bias (PX4: −0.43 m at arming in one
    flight), and while armed on the ground a drift (0.2 m/s here); the truth stays 0."""
    c = client
    truth = tmp_path / "truth.csv"
    scenario = _scenario(tmp_path, "autopilot: {height_offset_m: -0.43, ground_drift_m_s: 0.2}\n")
    with emulator(c.port, "--lockstep", "--truth", str(truth), *QUIET, *scenario):
        c.wait(lambda: c.heartbeat() is not None, 10)
        c.set_rate(POSITION, 50)
        c.controller = lambda p, v, t: (0.0, 0.0, 0.0, 0.05)
        c.fly_for(1.5)
        assert c.position[2] == pytest.approx(-0.43, abs=1e-6)  # disarmed: no drift
        c.command(SET_MODE, 1, 6)
        assert c.command(ARM_DISARM, 1) == ACCEPTED
        armed_s, armed_z = c.sim_s, c.position[2]
        c.fly_for(2.0)
        rate = (c.position[2] - armed_z) / (c.sim_s - armed_s)
        print(f"px4 height estimate: {armed_z:.3f} m at arming, drifting {rate:.3f} m/s")
        assert rate == pytest.approx(0.2, abs=0.02)
    assert max(abs(d) for d in read_truth(truth)["down_m"]) == 0.0


# --- 7. COMMAND_ACK sequences -------------------------------------------------------------------


@pytest.mark.parametrize(("flavour", "mode_acks"), [("px4", 2), ("ardupilot", 1)])
def test_ack_count_and_targets(client, flavour, mode_acks):
    """PX4 answers an accepted DO_SET_MODE with two ACCEPTED ACKs, every other command
    with one; each ACK is addressed to its sender (another GCS's too)."""
    c = client
    with emulator(c.port, "--autopilot", flavour, "--speed", "10"):
        c.wait(lambda: c.heartbeat() is not None, 10)
        before = len(c.received)
        loiter = (1, 4, 3) if flavour == "px4" else (1, 5)  # AUTO.LOITER / LOITER
        assert c.command(SET_MODE, *loiter) == ACCEPTED
        c.command(mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
        c.command(ARM_DISARM, 1)
        c.command(ARM_DISARM, 0)
        c.wait(lambda: "AUTOPILOT_VERSION" in c.latest, 5)
        time.sleep(0.3)
        c.pump(0.2)
        modes = _acks(c, SET_MODE, before)
        assert len(modes) == mode_acks and {a.result for a in modes} == {ACCEPTED}
        assert len(_acks(c, ARM_DISARM, before)) == 2
        assert len(_acks(c, mavlink.MAV_CMD_REQUEST_MESSAGE, before)) == 1
        acks = [m for m in c.received[before:] if m.get_type() == "COMMAND_ACK"]
        assert {(a.target_system, a.target_component) for a in acks} == {(255, 190)}
        # another GCS, system 254: its ACK is addressed to it
        mav = c.conn.mav
        own = mav.srcSystem
        mav.srcSystem = 254
        try:
            mav.command_long_send(1, 1, mavlink.MAV_CMD_REQUEST_MESSAGE, 0, 148, 0, 0, 0, 0, 0, 0)
        finally:
            mav.srcSystem = own
        other = len(c.received)
        c.wait(lambda: _acks(c, mavlink.MAV_CMD_REQUEST_MESSAGE, other), 5)
        ack = _acks(c, mavlink.MAV_CMD_REQUEST_MESSAGE, other)[0]
        assert (ack.target_system, ack.target_component) == (254, 190)


def test_in_progress_then_the_final_ack(client, tmp_path):
    """autopilot.in_progress_s: ARM and DO_SET_MODE are answered IN_PROGRESS at once,
    the final result that long after (simulated time); the vehicle changes at once."""
    c = client
    scenario = _scenario(tmp_path, "autopilot: {in_progress_s: 0.5}\n")
    with emulator(c.port, "--speed", "5", *scenario):
        c.wait(lambda: c.heartbeat() is not None, 10)
        c.set_rate(POSITION, 50)
        before = len(c.received)
        assert c.command(ARM_DISARM, 1) == IN_PROGRESS
        c.wait(lambda: len(_acks(c, ARM_DISARM, before)) >= 2, 5)
        timed = [
            (t, m)
            for t, m in _timed(c.received[before:])
            if m.get_type() == "COMMAND_ACK" and m.command == ARM_DISARM
        ]
        assert [m.result for _, m in timed] == [IN_PROGRESS, ACCEPTED]
        assert timed[1][0] - timed[0][0] == pytest.approx(0.5, abs=0.05)


# --- 8. PX4's STATUSTEXT --------------------------------------------------------------------


@pytest.mark.parametrize(("flavour", "armed_text"), [("px4", "Armed\t"), ("ardupilot", "Armed")])
def test_statustext_tab_and_chunks(client, flavour, armed_text):
    """PX4 ends every STATUSTEXT with a tab and splits a long one into 50-character
    chunks (MAVLink 2 id, chunk_seq); ArduPilot neither."""
    c = client
    with emulator(c.port, "--autopilot", flavour, "--speed", "10"):
        c.wait(lambda: c.heartbeat() is not None, 10)
        before = len(c.received)
        assert c.command(ARM_DISARM, 1) == ACCEPTED
        c.wait(lambda: _texts(c, before), 5)
        text = _texts(c, before)[0]
        assert (text.text, text.id, text.chunk_seq) == (armed_text, 0, 0)


# --- 9. hover thrust parameter off the truth ---------------------------------------------------


@pytest.mark.parametrize(
    ("flavour", "name"), [("px4", "MPC_THR_HOVER"), ("ardupilot", "MOT_THST_HOVER")]
)
def test_hover_thrust_parameter_can_be_off(client, tmp_path, flavour, name):
    c = client
    scenario = _scenario(tmp_path, "autopilot: {hover_thrust_param_error: 0.05}\n")
    with emulator(c.port, "--autopilot", flavour, "--speed", "10", *scenario):
        c.wait(lambda: c.heartbeat() is not None, 10)
        assert c.read_param(name) == pytest.approx(0.421 * 1.05, abs=1.5e-3)


# --- the scenario fields ----------------------------------------------------------------------


def test_firmware_fields_default_per_flavour():
    from sim_bridge.scenario import parse_scenario

    px4 = parse_scenario("{}").autopilot.resolved()
    ardupilot = parse_scenario("autopilot: {flavour: ardupilot}\n").autopilot.resolved()
    assert (px4.streams_until_asked, ardupilot.streams_until_asked) == (False, True)
    assert (px4.default_position_hz, px4.default_attitude_hz, px4.default_status_hz) == (
        30.0,
        100.0,
        5.0,
    )
    assert (px4.land_detect_thrust_max, ardupilot.land_detect_thrust_max) == (0.09, 0.0)
    assert (px4.land_detect_s, ardupilot.land_detect_s) == (2.1, 1.05)
    assert (px4.disarm_after_landing_s, ardupilot.disarm_after_landing_s) == (2.0, 10.0)
    assert (px4.motor_start_s, ardupilot.motor_start_s) == (0.0, 2.5)
    assert (px4.double_mode_ack, ardupilot.double_mode_ack) == (True, False)
    assert (px4.chunked_statustext, ardupilot.chunked_statustext) == (True, False)
    assert (px4.disarm_refused_result, ardupilot.disarm_refused_result) == (
        "temporarily_rejected",
        "failed",
    )
    # a value given is kept whatever the flavour; null asks for the flavour's
    given = parse_scenario("autopilot: {flavour: ardupilot, motor_start_s: 0, land_detect_s: null}")
    assert given.autopilot.resolved().motor_start_s == 0.0
    assert given.autopilot.resolved().land_detect_s == 1.05
    old = parse_scenario("autopilot: {default_stream_hz: 4}").autopilot.resolved()
    assert (old.default_position_hz, old.default_attitude_hz) == (4.0, 4.0)


@pytest.mark.parametrize(
    ("text", "pattern"),
    [
        (
            "autopilot: {land_detect_thrust_max: 1.5}",
            r"autopilot\.land_detect_thrust_max = 1\.5: allowed range \[0\.0, 1\.0\]",
        ),
        (
            "autopilot: {streams_until_asked: 3}",
            r"autopilot\.streams_until_asked = 3: must be true or false",
        ),
        (
            "autopilot: {disarm_refused_result: no}",
            r"autopilot\.disarm_refused_result = False: must be one of temporarily_rejected, denied, failed",
        ),
        (
            "autopilot: {hover_thrust_param_error: 0.9}",
            r"autopilot\.hover_thrust_param_error = 0\.9: allowed range \[-0\.5, 0\.5\]",
        ),
        (
            "autopilot: {motor_start_s: -1}",
            r"autopilot\.motor_start_s = -1: allowed range \[0\.0, 10\.0\] s",
        ),
        (
            "autopilot: {estimator_ready_s: .inf}",
            r"autopilot\.estimator_ready_s = inf: must be finite",
        ),
        (
            "autopilot: {default_position_hz: 0}",
            r"autopilot\.default_position_hz = 0: allowed range \[0\.1, 200\.0\] Hz",
        ),
    ],
)
def test_firmware_fields_are_refused_by_name(text, pattern):
    from madrc_offboard.errors import ConfigError
    from sim_bridge.scenario import parse_scenario

    with pytest.raises(ConfigError, match=pattern):
        parse_scenario(text, "s.yaml")
