"""ArduPilot Copter: GUIDED_NOGPS, LAND, MOT_THST_HOVER, GUID_OPTIONS, EKF readiness."""

from __future__ import annotations

from ..mavlink import ARDUPILOT_GUIDED_NOGPS, ARDUPILOT_LAND, mavlink, mode_name
from ..telemetry import Telemetry
from . import COMMON_STREAMS, CommandSpec, Dialect, prearm_reason

GUID_OPTIONS_THRUST = 8  # bit 3: SET_ATTITUDE_TARGET thrust is thrust, not a climb rate
# EKF_STATUS_REPORT flags a flight on LOCAL_POSITION_NED needs, and those it must not have
EKF_NEEDED = (
    mavlink.EKF_ATTITUDE
    | mavlink.EKF_VELOCITY_HORIZ
    | mavlink.EKF_VELOCITY_VERT
    | mavlink.EKF_POS_HORIZ_REL
    | mavlink.EKF_POS_VERT_ABS
)
EKF_FORBIDDEN = mavlink.EKF_CONST_POS_MODE | mavlink.EKF_UNINITIALIZED


def _guid_options(value: float) -> str | None:
    if int(value) & GUID_OPTIONS_THRUST:
        return None
    return (
        f"ArduPilot GUID_OPTIONS = {int(value)} lacks bit 3 (8): SET_ATTITUDE_TARGET "
        "thrust would be read as a climb rate; set GUID_OPTIONS"
    )


def _not_ready(telemetry: Telemetry) -> str | None:
    flags = telemetry.ekf_flags
    if flags is None:
        return "no EKF_STATUS_REPORT yet"
    if flags & EKF_NEEDED != EKF_NEEDED or flags & EKF_FORBIDDEN:
        # before GPS is in use the EKF holds a constant position: a position from it
        # would jump when GPS comes in, mid-flight
        return f"its EKF has no relative position yet (EKF_STATUS_REPORT flags {flags:#06x})"
    return prearm_reason(telemetry)


DIALECT = Dialect(
    name="ardupilot",
    autopilot=mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA,
    enter_our_mode=CommandSpec(
        "DO_SET_MODE GUIDED_NOGPS", mavlink.MAV_CMD_DO_SET_MODE, (1, ARDUPILOT_GUIDED_NOGPS, 0)
    ),
    in_our_mode=lambda custom_mode: custom_mode == ARDUPILOT_GUIDED_NOGPS,
    land=CommandSpec("DO_SET_MODE LAND", mavlink.MAV_CMD_DO_SET_MODE, (1, ARDUPILOT_LAND, 0)),
    mode_name=lambda custom_mode: mode_name("ardupilot", custom_mode),
    streams=(*COMMON_STREAMS, (mavlink.MAVLINK_MSG_ID_EKF_STATUS_REPORT, 2.0)),
    hover_thrust_param="MOT_THST_HOVER",
    required_params=(("GUID_OPTIONS", _guid_options),),
    not_ready=_not_ready,
    # its land detector wants the motors at the lower limit (thrust ≤ 0: any positive
    # thrust keeps it "in the air", land_detector.cpp) before it accepts a disarm
    idle_thrust=0.0,
    # ARMING_DELAY_SEC (2 s, ArduCopter/config.h) with the outputs off, then the spool
    # to ground idle (MOT_SPOOL_TIME 0.5 s); until then GUIDED_NOGPS zeroes the throttle
    # (mode_guided.cpp). A climb begun before had the reference 1 m/s² ahead of a vehicle
    # still on the ground, and the take-off overshot by 56 cm.
    motor_start_s=2.5,
    # LAND_DETECTOR_TRIGGER_SEC (1 s) of its conditions, and EXTENDED_SYS_STATE at 10 Hz:
    # disarmed 1.02–1.12 s after the idle ramp in 63 touchdowns of ArduCopter SITL
    # fleets. Or never in GUIDED_NOGPS (21 of those 84 touchdowns, its LDET log):
    # THROTTLE_MIX_AT_MIN needs a descent demanded of its position controller, whose
    # desired climb rate thrust setpoints leave at the vertical velocity estimated when
    # the take-off began (init_U_controller), and that was 0 or above. Only a mode change
    # ends it: LAND then agreed in 1.0 s and disarmed 0.5 s later
    land_detect_s=1.5,
)
