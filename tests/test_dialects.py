"""Each autopilot's dialect: what says it is ready, what it must be set to, its modes —
fed real pymavlink messages through the telemetry (no link, no loop)."""

from madrc_offboard.autopilots import DIALECTS, detect
from madrc_offboard.mavlink import mavlink
from madrc_offboard.telemetry import Telemetry

PX4, ARDUPILOT = DIALECTS["px4"], DIALECTS["ardupilot"]
PREARM = mavlink.MAV_SYS_STATUS_PREARM_CHECK


def _heartbeat(autopilot, status=mavlink.MAV_STATE_STANDBY, custom_mode=0):
    return mavlink.MAVLink_heartbeat_message(
        mavlink.MAV_TYPE_QUADROTOR, autopilot, 0, custom_mode, status, 3
    )


def _sys_status(healthy: bool):
    return mavlink.MAVLink_sys_status_message(
        PREARM, PREARM, PREARM if healthy else 0, 0, 12000, -1, 80, 0, 0, 0, 0, 0, 0
    )


def _telemetry(*messages) -> Telemetry:
    telemetry = Telemetry(max_speed_m_s=10.0, step_s=0.02)
    for message in messages:
        telemetry.on_message(message, 1.0)
    return telemetry


def test_the_heartbeat_names_the_dialect():
    assert detect(_heartbeat(mavlink.MAV_AUTOPILOT_PX4)) is PX4
    assert detect(_heartbeat(mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA)) is ARDUPILOT


def test_px4_is_ready_once_out_of_uninit_with_its_prearm_checks_passing():
    starting = _telemetry(_heartbeat(mavlink.MAV_AUTOPILOT_PX4, mavlink.MAV_STATE_UNINIT))
    assert "UNINIT" in PX4.not_ready(starting)
    failing = _telemetry(_heartbeat(mavlink.MAV_AUTOPILOT_PX4), _sys_status(False))
    assert "pre-arm" in PX4.not_ready(failing)
    assert (
        PX4.not_ready(_telemetry(_heartbeat(mavlink.MAV_AUTOPILOT_PX4), _sys_status(True))) is None
    )


def test_ardupilot_waits_for_an_ekf_with_a_position():
    heartbeat = _heartbeat(mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA)
    assert "EKF_STATUS_REPORT" in ARDUPILOT.not_ready(_telemetry(heartbeat, _sys_status(True)))
    # SITL before GPS is in use: attitude, velocities, vertical position, constant position
    const_pos = mavlink.MAVLink_ekf_status_report_message(0x00A7, 0, 0, 0, 0, 0)
    assert "0x00a7" in ARDUPILOT.not_ready(_telemetry(heartbeat, _sys_status(True), const_pos))
    using_gps = mavlink.MAVLink_ekf_status_report_message(0x033F, 0, 0, 0, 0, 0)
    assert ARDUPILOT.not_ready(_telemetry(heartbeat, _sys_status(True), using_gps)) is None
    assert "pre-arm" in ARDUPILOT.not_ready(_telemetry(heartbeat, _sys_status(False), using_gps))


def test_ardupilot_needs_guid_options_bit_3():
    ((name, check),) = ARDUPILOT.required_params
    assert name == "GUID_OPTIONS"
    assert "lacks bit 3" in check(0.0) and check(8.0) is None and check(9.0) is None


def test_our_modes():
    assert PX4.in_our_mode(6 << 16) and not PX4.in_our_mode(4 << 16 | 3 << 24)
    assert ARDUPILOT.in_our_mode(20) and not ARDUPILOT.in_our_mode(5)
    assert PX4.mode_name(6 << 16) == "OFFBOARD" and ARDUPILOT.mode_name(9) == "LAND"
