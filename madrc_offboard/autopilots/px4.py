"""PX4: OFFBOARD mode, AUTO.LAND, MPC_THR_HOVER, readiness from its health report."""

from __future__ import annotations

from ..mavlink import PX4_MAIN_OFFBOARD, mavlink, mode_name, px4_mode_parts
from ..telemetry import Telemetry
from . import COMMON_STREAMS, CommandSpec, Dialect, prearm_reason


def _in_offboard(custom_mode: int | None) -> bool:
    return custom_mode is not None and px4_mode_parts(custom_mode)[0] == PX4_MAIN_OFFBOARD


def _not_ready(telemetry: Telemetry) -> str | None:
    # PX4 reports MAV_STATE_UNINIT until its estimator and checks have come up
    if telemetry.system_status == mavlink.MAV_STATE_UNINIT:
        return "it is still starting (HEARTBEAT system_status UNINIT)"
    return prearm_reason(telemetry)


DIALECT = Dialect(
    name="px4",
    autopilot=mavlink.MAV_AUTOPILOT_PX4,
    enter_our_mode=CommandSpec(
        "DO_SET_MODE OFFBOARD", mavlink.MAV_CMD_DO_SET_MODE, (1, PX4_MAIN_OFFBOARD, 0)
    ),
    in_our_mode=_in_offboard,
    land=CommandSpec("NAV_LAND", mavlink.MAV_CMD_NAV_LAND, (0, 0, 0, float("nan"))),
    mode_name=lambda custom_mode: mode_name("px4", custom_mode),
    streams=COMMON_STREAMS,
    hover_thrust_param="MPC_THR_HOVER",
    required_params=(),
    not_ready=_not_ready,
    # "maybe landed" wants the thrust at MPC_MANTHR_MIN + 0.01 (0.09) or below
    # (MulticopterLandDetector.cpp); at 0.1 it never detects the landing. Not 0: with
    # no thrust the mixer has no torque, and SIH's grounded vehicle, free to turn, tipped
    # over ("Preflight Fail: Attitude failure") while the detector, which wants no
    # rotation, waited; at 0.05 it accepted a disarm 1.5 s after touchdown.
    idle_thrust=0.05,
)
