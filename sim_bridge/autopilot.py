"""The emulated autopilot: what a PX4 or ArduPilot Copter does on the wire, over the plant.

No sockets and no clocks: every call gets the simulated time; messages in and
out are pymavlink message objects (the shell in ``emulator.py`` decodes,
encodes, delays and sends them) — but for ATTITUDE and LOCAL_POSITION_NED, which go
out as ``wire.Fields`` (their class and field values), and the setpoints the shell
hands in by their fields (``set_attitude_target``). What it emulates, by flavour:

PX4 (default) — HEARTBEAT with ``custom_mode = main << 16 | sub << 24``; modes
through MAV_CMD_DO_SET_MODE: OFFBOARD (refused unless setpoints have streamed
for ``offboard_prestream_s``), POSCTL, ALTCTL, MANUAL (held as ALTCTL: no
sticks), AUTO.LOITER, AUTO.LAND. In OFFBOARD a silence of COM_OF_LOSS_T sends it
to AUTO.LAND, which descends at MPC_LAND_SPEED and disarms on touchdown.
Attitude setpoints are tilt-limited to MPC_TILTMAX_AIR; the thrust is the
collective thrust, 0..1.

ArduPilot — ``custom_mode`` is the mode number; GUIDED_NOGPS (20), LAND (9),
STABILIZE, ALT_HOLD, LOITER, GUIDED. In GUIDED_NOGPS SET_ATTITUDE_TARGET's
thrust is thrust only with GUID_OPTIONS bit 3; otherwise it is a climb rate
(0.5 holds altitude, 1 climbs at PILOT_SPEED_UP, 0 sinks at PILOT_SPEED_DN), as
the real one reads it. No target for GUID_TIMEOUT: level and hold altitude.
Tilt limited to ANGLE_MAX. Parameters GUID_OPTIONS, GUID_TIMEOUT, ANGLE_MAX
are readable and settable (PARAM_REQUEST_READ / PARAM_SET → PARAM_VALUE).

Both — arming with MAV_CMD_COMPONENT_ARM_DISARM on the ground; disarming in the
air refused unless forced (param2 = 21196); every COMMAND_LONG / COMMAND_INT is
answered (UNSUPPORTED when we do not emulate it); TIMESYNC answered;
AUTOPILOT_VERSION on request; streams at the flavour's default rate until
MAV_CMD_SET_MESSAGE_INTERVAL asks (up to ``max_stream_hz``); setpoints with a
quaternion that cannot be normalised, or a non-finite thrust, are refused and
counted. The autopilot's own modes (hold, land) fly the plant with a small
cascaded PD controller of their own.

What only the real firmware showed (issue 7, ``docs/firmware.md``; each a field of
``autopilot:`` whose null default is the flavour's measured value):

- streams: ArduPilot sends nothing but HEARTBEAT (and STATUSTEXT, PARAM_VALUE,
  COMMAND_ACK) on a link until SET_MESSAGE_INTERVAL asks for each message
  (``streams_until_asked``); PX4's offboard link streams LOCAL_POSITION_NED 30 Hz,
  ATTITUDE 100 Hz, SYS_STATUS and EXTENDED_SYS_STATE 5 Hz (``default_*_hz``); a
  rate above the 50 Hz step sends the step's state several times a step, stamped
  back from now.
- estimator warm-up (``estimator_ready_s``): PX4 says MAV_STATE_UNINIT, SYS_STATUS
  PREARM_CHECK present but unhealthy, ARM → TEMPORARILY_REJECTED and "Arming denied:
  Resolve system health failures first"; ArduPilot sends no LOCAL_POSITION_NED,
  EKF_STATUS_REPORT 0x00a7 (constant position), ARM → FAILED "PreArm: Need Position
  Estimate", then "EKF3 IMU0 is using GPS".
- the land detector counts only on the ground at low thrust (``land_detect_thrust_max``:
  PX4 0.09, ArduPilot 0, and |v_D| < 1 m/s) for ``land_detect_s`` (2.1 / 1.05 s); PX4
  accepts a DISARM ``maybe_landed_lead_s`` (0.6 s) before ON_GROUND. A refused DISARM
  is ``disarm_refused_result`` (PX4 TEMPORARILY_REJECTED + "Disarming denied: not
  landed", ArduPilot FAILED and silent); it disarms itself ``disarm_after_landing_s``
  (2 / 10 s) after ON_GROUND. Its own LAND mode cuts the thrust at ground contact.
- ArduPilot's motors give no thrust for ``motor_start_s`` (2.5 s) after arming;
  landed_state goes ON_GROUND → IN_AIR once the commanded thrust reaches them.
- the reported down position: ``height_offset_m``, ``ground_drift_m_s`` (armed on
  the ground, kept in the air), ``touchdown_offset_m`` (a step at the first ground
  contact after a flight); velocities stay true.
- COMMAND_ACKs go to the sender's system and component; PX4 answers an accepted
  DO_SET_MODE twice (``double_mode_ack``); ``in_progress_s`` answers ARM/DISARM and
  DO_SET_MODE IN_PROGRESS first and the final result that much later.
- PX4's STATUSTEXT ends with a tab, a long one goes in 50-character chunks sharing a
  non-zero id, chunk_seq 0, 1, … (``chunked_statustext``).
- MPC_THR_HOVER / MOT_THST_HOVER off the true hover by ``hover_thrust_param_error``.

Like the plant, it shares no code with the controller (``madrc_offboard.control``):
its acceleration inversion, its thrust map (the plant's rotors) and its
quaternions are its own, so that an emulated flight can catch the controller's
frame, sign or thrust-map error. From ``madrc_offboard.mavlink`` it takes only
wire-level definitions: mode numbers and names, the decoding of a setpoint's
quaternion, the tilt cone.
"""

from __future__ import annotations

import math
import struct
from collections import Counter
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from madrc_offboard.mavlink import (
    ARDUPILOT_LAND,
    ARDUPILOT_STABILIZE,
    FORCE_DISARM_MAGIC,
    PX4_MAIN_AUTO,
    PX4_MAIN_OFFBOARD,
    PX4_MAIN_POSCTL,
    PX4_SUB_AUTO_LAND,
    euler_from_mavlink_quaternion,
    limit_tilt,
    mavlink,
    mode_name,
    px4_custom_mode,
)

from .plant import PlantParams, body_from_ned
from .scenario import REFUSALS, Scenario
from .wire import Fields

G = 9.81
LAND_DISARM_S = 0.5  # after touchdown in a land mode
SETPOINT_FRESH_S = 0.5  # a stream with a gap longer than this starts again
IDLE_THRUST = 0.05  # armed on the ground, no setpoint
# The specific thrust (m/s²) its own modes may ask for: the vertical demand is clipped here.
SPECIFIC_THRUST_MIN_M_S2 = 1.0
SPECIFIC_THRUST_MAX_M_S2 = 3.0 * G

# How each mode we emulate flies when the autopilot flies it itself; a mode not here
# (PX4's STABILIZED, AUTO.RTL, ...; ArduPilot's RTL) is refused.
HOLD_POSITION, HOLD_ALTITUDE, LAND, EXTERNAL = "position", "altitude", "land", "external"
BEHAVIOUR = {
    "MANUAL": HOLD_ALTITUDE,
    "ALTCTL": HOLD_ALTITUDE,
    "POSCTL": HOLD_POSITION,
    "AUTO.LOITER": HOLD_POSITION,
    "AUTO.LAND": LAND,
    "OFFBOARD": EXTERNAL,
    "STABILIZE": HOLD_ALTITUDE,
    "ALT_HOLD": HOLD_ALTITUDE,
    "GUIDED": HOLD_POSITION,
    "LOITER": HOLD_POSITION,
    "LAND": LAND,
    "GUIDED_NOGPS": EXTERNAL,
}

STREAMS = {
    mavlink.MAVLINK_MSG_ID_HEARTBEAT: "heartbeat",
    mavlink.MAVLINK_MSG_ID_SYS_STATUS: "sys_status",
    mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: "extended_sys_state",
    mavlink.MAVLINK_MSG_ID_ATTITUDE: "attitude",
    mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: "attitude_quaternion",
    mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED: "local_position_ned",
    mavlink.MAVLINK_MSG_ID_ODOMETRY: "odometry",
    mavlink.MAVLINK_MSG_ID_EKF_STATUS_REPORT: "ekf_status_report",
}
# ArduPilot's EKF with a relative and absolute position, GPS in use (SITL: 0x033f)
EKF_HEALTHY = (
    mavlink.EKF_ATTITUDE
    | mavlink.EKF_VELOCITY_HORIZ
    | mavlink.EKF_VELOCITY_VERT
    | mavlink.EKF_POS_HORIZ_REL
    | mavlink.EKF_POS_HORIZ_ABS
    | mavlink.EKF_POS_VERT_ABS
    | mavlink.EKF_PRED_POS_HORIZ_REL
    | mavlink.EKF_PRED_POS_HORIZ_ABS
)
POSITION_MESSAGES = (mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, mavlink.MAVLINK_MSG_ID_ODOMETRY)
ATTITUDE_MESSAGES = (mavlink.MAVLINK_MSG_ID_ATTITUDE, mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION)
SENSORS = (
    mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO
    | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
    | mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG
    | mavlink.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
    | mavlink.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
    | mavlink.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
)
PREARM = mavlink.MAV_SYS_STATUS_PREARM_CHECK
# ArduPilot's EKF before GPS is in use: attitude, velocities, vertical position, and a
# constant horizontal position (SITL: 0x00a7)
EKF_WARMING_UP = (
    mavlink.EKF_ATTITUDE
    | mavlink.EKF_VELOCITY_HORIZ
    | mavlink.EKF_VELOCITY_VERT
    | mavlink.EKF_POS_VERT_ABS
    | mavlink.EKF_CONST_POS_MODE
)
ACCEPTED = mavlink.MAV_RESULT_ACCEPTED
DENIED = mavlink.MAV_RESULT_DENIED
FAILED = mavlink.MAV_RESULT_FAILED
REJECTED = mavlink.MAV_RESULT_TEMPORARILY_REJECTED
UNSUPPORTED = mavlink.MAV_RESULT_UNSUPPORTED
IN_PROGRESS = mavlink.MAV_RESULT_IN_PROGRESS
ATTITUDE = mavlink.MAVLink_attitude_message
LOCAL_POSITION_NED = mavlink.MAVLink_local_position_ned_message
STATUSTEXT_CHARS = 50  # STATUSTEXT.text
MAX_PER_STEP = 4  # a stream faster than the plant's step sends at most this many a step
# the commands answered IN_PROGRESS first when autopilot.in_progress_s asks for it
SLOW_COMMANDS = (mavlink.MAV_CMD_COMPONENT_ARM_DISARM, mavlink.MAV_CMD_DO_SET_MODE)


# VehicleView, Setpoint and Actuation are made for each vehicle every step: named
# tuples, immutable as frozen dataclasses and made in 0.26 µs, not 0.67 µs
class VehicleView(NamedTuple):
    """What the autopilot's estimator reports of the vehicle (plant.observe)."""

    position_ned_m: np.ndarray
    velocity_ned_m_s: np.ndarray
    attitude_rad: np.ndarray
    on_ground: bool


class Setpoint(NamedTuple):
    roll_rad: float
    pitch_rad: float
    yaw_rad: float
    thrust: float
    received_s: float


class Actuation(NamedTuple):
    """One control period's command to the plant."""

    roll_rad: float
    pitch_rad: float
    yaw_rad: float
    thrust: float
    armed: bool


@dataclass
class Parameter:
    value: float
    kind: int  # MAV_PARAM_TYPE_*


def _text(severity: int, text: str) -> mavlink.MAVLink_statustext_message:
    return mavlink.MAVLink_statustext_message(severity, text.encode()[:STATUSTEXT_CHARS])


class Autopilot:
    """One emulated vehicle's autopilot. ``counters`` keeps what was refused and why."""

    def __init__(
        self,
        scenario: Scenario,
        plant_params: PlantParams,
        system_id: int = 1,
        component_id: int = 1,
    ) -> None:
        self.scenario = scenario
        self.flavour = scenario.autopilot.flavour
        self.system_id = system_id
        self.component_id = component_id
        self.plant_params = plant_params
        self.armed = False
        self.counters: Counter[str] = Counter()
        self.setpoint: Setpoint | None = None
        self.stream_start_s: float | None = None
        self.hold_target: np.ndarray | None = None
        self.hold_yaw_rad = math.radians(scenario.initial.yaw_deg)
        self.armed_at_s = 0.0
        self.first_armed_s: float | None = None
        self.positions_dropped = False  # a position dropout is on: lockstep goes by ATTITUDE
        self.has_flown = False
        self.previous_attitude: list[float] | None = None  # roll, pitch, yaw (rad)
        a = self.settings = scenario.autopilot.resolved()  # the flavour's defaults filled in
        # the land detector: its verdict, since when, and since when its conditions hold
        self.landed = True
        self.landed_at_s = 0.0
        self.low_since_s: float | None = 0.0
        self.applied_thrust = 0.0  # what the plant got last period
        self.motors_from_s = 0.0  # ArduPilot: the motors spin up this long after arming
        self.ready = a.estimator_ready_s <= 0.0
        self.height_bias_m = a.height_offset_m  # of the reported down position
        self.touched_down = False
        self.last_supervised_s: float | None = None
        self.pending: list[tuple[float, object]] = []  # (due, message): delayed replies
        self.text_id = 0  # STATUSTEXT.id of the last chunked text
        # what the autopilot has learned of its vehicle's hover (MPC_THR_HOVER, MOT_THST_HOVER)
        true_hover = self.true_hover = float(plant_params.hover_thrust()[0])
        hover = round(true_hover * (1.0 + a.hover_thrust_param_error), 3)
        self.params: dict[str, Parameter] = (
            {
                "COM_OF_LOSS_T": Parameter(a.offboard_loss_s, mavlink.MAV_PARAM_TYPE_REAL32),
                "MPC_TILTMAX_AIR": Parameter(a.tilt_max_deg, mavlink.MAV_PARAM_TYPE_REAL32),
                "MPC_LAND_SPEED": Parameter(a.land_speed_m_s, mavlink.MAV_PARAM_TYPE_REAL32),
                "COM_DISARM_PRFLT": Parameter(a.disarm_preflight_s, mavlink.MAV_PARAM_TYPE_REAL32),
                "MPC_THR_HOVER": Parameter(hover, mavlink.MAV_PARAM_TYPE_REAL32),
            }
            if self.flavour == "px4"
            else {
                "GUID_OPTIONS": Parameter(a.guid_options, mavlink.MAV_PARAM_TYPE_INT32),
                "GUID_TIMEOUT": Parameter(a.guid_timeout_s, mavlink.MAV_PARAM_TYPE_REAL32),
                "ANGLE_MAX": Parameter(round(a.angle_max_deg * 100), mavlink.MAV_PARAM_TYPE_INT16),
                "LAND_SPEED": Parameter(
                    round(a.land_speed_m_s * 100), mavlink.MAV_PARAM_TYPE_INT16
                ),
                "PILOT_SPEED_UP": Parameter(
                    round(a.climb_rate_max_m_s * 100), mavlink.MAV_PARAM_TYPE_INT16
                ),
                "PILOT_SPEED_DN": Parameter(
                    round(a.descent_rate_max_m_s * 100), mavlink.MAV_PARAM_TYPE_INT16
                ),
                "DISARM_DELAY": Parameter(round(a.disarm_preflight_s), mavlink.MAV_PARAM_TYPE_INT8),
                "MOT_THST_HOVER": Parameter(hover, mavlink.MAV_PARAM_TYPE_REAL32),
            }
        )
        self.custom_mode = (
            px4_custom_mode(PX4_MAIN_POSCTL) if self.flavour == "px4" else ARDUPILOT_STABILIZE
        )
        self._named_mode: tuple[int | None, str | None] = (None, None)
        status = 1.0 / a.default_status_hz
        self.intervals_s: dict[int, float | None] = {
            mavlink.MAVLINK_MSG_ID_HEARTBEAT: 1.0,
            mavlink.MAVLINK_MSG_ID_SYS_STATUS: status,
            mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: status,
            mavlink.MAVLINK_MSG_ID_ATTITUDE: 1.0 / a.default_attitude_hz,
            mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 1.0 / a.default_position_hz,
            mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: None,
            mavlink.MAVLINK_MSG_ID_ODOMETRY: None,
        }
        if self.flavour == "ardupilot":
            self.intervals_s[mavlink.MAVLINK_MSG_ID_EKF_STATUS_REPORT] = 1.0
        self.default_intervals_s = dict(self.intervals_s)
        if a.streams_until_asked:  # ArduPilot: a link that has not asked gets HEARTBEAT only
            for message_id in self.intervals_s:
                if message_id != mavlink.MAVLINK_MSG_ID_HEARTBEAT:
                    self.intervals_s[message_id] = None
        self.next_due_s = dict.fromkeys(self.intervals_s, 0.0)

    # --- state --------------------------------------------------------------------------

    @property
    def mode_name(self) -> str:
        # asked several times a step by each of a fleet's vehicles: named once per mode
        if self._named_mode[0] != self.custom_mode:
            self._named_mode = (self.custom_mode, mode_name(self.flavour, self.custom_mode))
        return self._named_mode[1]

    def landed_state(self, now_s: float, view: VehicleView) -> int:
        if self.landed:
            return mavlink.MAV_LANDED_STATE_ON_GROUND
        if BEHAVIOUR.get(self.mode_name) == LAND:
            return mavlink.MAV_LANDED_STATE_LANDING
        return mavlink.MAV_LANDED_STATE_IN_AIR

    def _landed(self, now_s: float, view: VehicleView) -> bool:
        return self.landed

    def _maybe_landed(self, now_s: float) -> bool:
        """PX4's maybe-landed stage: a disarm is accepted ``maybe_landed_lead_s`` before
        the land detector says ON_GROUND."""
        a = self.settings
        low_for = -math.inf if self.low_since_s is None else now_s - self.low_since_s
        return self.landed or low_for >= a.land_detect_s - a.maybe_landed_lead_s - 1e-9

    def _texts(self, severity: int, text: str) -> list:
        """STATUSTEXT as the flavour sends it: PX4 ends each text with a tab and splits a
        long one into 50-character chunks sharing a non-zero id, chunk_seq 0, 1, …"""
        if not self.settings.chunked_statustext:
            return [_text(severity, text)]
        data = (text + "\t").encode()
        if len(data) <= STATUSTEXT_CHARS:
            return [_text(severity, text + "\t")]
        self.text_id = self.text_id % 65535 + 1
        return [
            mavlink.MAVLink_statustext_message(
                severity, data[i : i + STATUSTEXT_CHARS], self.text_id, seq
            )
            for seq, i in enumerate(range(0, len(data), STATUSTEXT_CHARS))
        ]

    def _param(self, name: str) -> float:
        return self.params[name].value

    @property
    def tilt_max_rad(self) -> float:
        if self.flavour == "px4":
            return math.radians(self._param("MPC_TILTMAX_AIR"))
        return math.radians(self._param("ANGLE_MAX") / 100.0)

    def _set_mode(self, custom_mode: int, now_s: float, view: VehicleView) -> list:
        self.custom_mode = custom_mode
        self.hold_target = view.position_ned_m.copy()
        self.hold_yaw_rad = float(view.attitude_rad[2])
        return self._texts(mavlink.MAV_SEVERITY_INFO, f"Mode: {self.mode_name}")

    def _disarm(self, reason: str) -> list:
        self.armed = False
        self.has_flown = False
        return self._texts(mavlink.MAV_SEVERITY_INFO, f"Disarmed: {reason}")

    # --- messages in ------------------------------------------------------------------------

    def handle(self, message, now_s: float, view: VehicleView) -> list:
        """React to one decoded message; return the replies."""
        kind = message.get_type()
        target = getattr(message, "target_system", self.system_id)
        if target not in (0, self.system_id):
            return []
        if kind == "SET_ATTITUDE_TARGET":
            return self._setpoint(message.type_mask, message.q, message.thrust, now_s)
        if kind in ("COMMAND_LONG", "COMMAND_INT"):
            if getattr(message, "target_component", 0) not in (0, self.component_id):
                return []
            result, replies = self._command(message, now_s, view)
            return [*self._acks(message, message.command, result, now_s), *replies]
        if kind == "SET_MODE":
            result, replies = self._mode_request(message.custom_mode, 0, now_s, view)
            return [*self._acks(message, mavlink.MAVLINK_MSG_ID_SET_MODE, result, now_s), *replies]
        if kind == "TIMESYNC":
            if message.tc1 == 0:
                # tc1 = 0 is what a request carries: a reply at boot (simulated time 0,
                # before the first step — the flake of test_protocol_details) says 1 ns
                tc1 = max(round(now_s * 1e9), 1)
                return [mavlink.MAVLink_timesync_message(tc1, message.ts1)]
            return []
        if kind == "PARAM_REQUEST_READ":
            return self._param_read(message)
        if kind == "PARAM_REQUEST_LIST":
            return [self._param_value(name) for name in self.params]
        if kind == "PARAM_SET":
            return self._param_set(message)
        return []

    def _acks(self, message, command: int, result: int, now_s: float) -> list:
        """The COMMAND_ACKs for one command, addressed to its sender: with
        ``in_progress_s`` a slow command is answered IN_PROGRESS now and finally later;
        PX4 answers an accepted DO_SET_MODE twice (``double_mode_ack``)."""

        def ack(outcome: int) -> mavlink.MAVLink_command_ack_message:
            return mavlink.MAVLink_command_ack_message(
                command, outcome, 0, 0, message.get_srcSystem(), message.get_srcComponent()
            )

        a = self.settings
        final = [ack(result)]
        if command == mavlink.MAV_CMD_DO_SET_MODE and result == ACCEPTED and a.double_mode_ack:
            final.append(ack(result))
        if a.in_progress_s > 0 and command in SLOW_COMMANDS:
            self.pending += [(now_s + a.in_progress_s, m) for m in final]
            return [ack(IN_PROGRESS)]
        return final

    def set_attitude_target(
        self, target_system: int, type_mask: int, q: list, thrust: float, now_s: float
    ) -> list:
        """``handle`` of a SET_ATTITUDE_TARGET given by its fields (``wire.setpoint_fields``:
        the emulator's fast path, no message object)."""
        if target_system not in (0, self.system_id):
            return []
        return self._setpoint(type_mask, q, thrust, now_s)

    def _setpoint(self, mask: int, q: list, thrust: float, now_s: float) -> list:
        q = [float(c) for c in q]
        norm = math.sqrt(sum(c * c for c in q)) if all(map(math.isfinite, q)) else math.nan
        if not math.isfinite(thrust) or not (0.1 < norm < 10.0):
            self.counters["setpoints_refused"] += 1
            return []
        previous = self.setpoint
        if mask & mavlink.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE:
            roll, pitch, yaw = (
                (previous.roll_rad, previous.pitch_rad, previous.yaw_rad)
                if previous
                else (0.0, 0.0, self.hold_yaw_rad)
            )
        else:
            roll, pitch, yaw = euler_from_mavlink_quaternion(*q)
        if mask & mavlink.ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE:
            thrust = previous.thrust if previous else 0.0
        else:
            thrust = float(thrust)
            if not 0.0 <= thrust <= 1.0:
                self.counters["thrust_clipped"] += 1
                thrust = min(max(thrust, 0.0), 1.0)
        if (mask & 0b111) != 0b111:
            self.counters["body_rates_ignored"] += 1
        if previous is None or now_s - previous.received_s > SETPOINT_FRESH_S:
            self.stream_start_s = now_s
        self.setpoint = Setpoint(roll, pitch, yaw, thrust, now_s)
        self.counters["setpoints"] += 1
        return []

    def _command(self, message, now_s: float, view: VehicleView) -> tuple[int, list]:
        command = message.command
        # MAVLink allows NaN for a parameter that is not used: read it as "not given".
        p = tuple(
            v if math.isfinite(v) else 0.0 for v in (message.param1, message.param2, message.param3)
        )
        if command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
            return self._arm(p[0] >= 0.5, round(p[1]) == FORCE_DISARM_MAGIC, now_s, view)
        if command == mavlink.MAV_CMD_DO_SET_MODE:
            return self._mode_request(round(p[1]), round(p[2]), now_s, view)
        if command == mavlink.MAV_CMD_NAV_LAND:
            mode = (
                px4_custom_mode(PX4_MAIN_AUTO, PX4_SUB_AUTO_LAND)
                if self.flavour == "px4"
                else ARDUPILOT_LAND
            )
            return ACCEPTED, self._set_mode(mode, now_s, view)
        if command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
            return self._set_interval(round(p[0]), p[1], now_s), []
        if command == mavlink.MAV_CMD_GET_MESSAGE_INTERVAL:
            interval = self.intervals_s.get(round(p[0]))
            if round(p[0]) not in self.intervals_s:
                return UNSUPPORTED, []
            micros = -1 if interval is None else round(interval * 1e6)
            return ACCEPTED, [mavlink.MAVLink_message_interval_message(round(p[0]), micros)]
        if command == mavlink.MAV_CMD_REQUEST_MESSAGE:
            wanted = round(p[0])
            if wanted == mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
                return ACCEPTED, [self.autopilot_version()]
            if wanted in STREAMS:
                return ACCEPTED, [self._stream_message(wanted, now_s, view)]
            return UNSUPPORTED, []
        if command == mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            return ACCEPTED, [self.autopilot_version()]
        self.counters["commands_unsupported"] += 1
        return UNSUPPORTED, []

    def _arm(self, arm: bool, forced: bool, now_s: float, view: VehicleView) -> tuple[int, list]:
        critical = mavlink.MAV_SEVERITY_CRITICAL
        if arm:
            if self.armed:
                return ACCEPTED, []
            if not self.ready:  # the estimator is still warming up
                if self.flavour == "px4":
                    why = "Arming denied: Resolve system health failures first"
                    return REJECTED, self._texts(critical, why)
                return FAILED, self._texts(critical, "PreArm: Need Position Estimate")
            if not self._landed(now_s, view) or BEHAVIOUR.get(self.mode_name) == LAND:
                return DENIED, self._texts(critical, "Arming denied: not landed")
            self.armed = True
            self.armed_at_s = now_s
            self.motors_from_s = now_s + self.settings.motor_start_s
            self.landed, self.landed_at_s = True, now_s
            if self.first_armed_s is None:
                self.first_armed_s = now_s
            self.has_flown = False
            self.hold_target = view.position_ned_m.copy()
            self.hold_yaw_rad = float(view.attitude_rad[2])
            return ACCEPTED, self._texts(mavlink.MAV_SEVERITY_INFO, "Armed")
        if not self.armed:
            return ACCEPTED, []
        if forced:
            return ACCEPTED, self._disarm("forced")
        if not self._maybe_landed(now_s):
            result = REFUSALS[self.settings.disarm_refused_result]
            if self.flavour == "px4":
                return result, self._texts(critical, "Disarming denied: not landed")
            return result, []  # ArduPilot says nothing
        return ACCEPTED, self._disarm("commanded")

    def _mode_request(self, main: int, sub: int, now_s: float, view: VehicleView):
        if self.flavour == "px4":
            wanted = px4_custom_mode(main, sub if main == PX4_MAIN_AUTO else 0)
            if mode_name(self.flavour, wanted) not in BEHAVIOUR:
                return UNSUPPORTED, []
            if main == PX4_MAIN_OFFBOARD and not self._stream_ready(now_s):
                return REJECTED, self._texts(
                    mavlink.MAV_SEVERITY_CRITICAL,
                    "Switching to Offboard is currently not available",
                )
        else:
            wanted = main
            if mode_name(self.flavour, wanted) not in BEHAVIOUR:
                return DENIED, []
        if wanted == self.custom_mode:
            return ACCEPTED, []
        return ACCEPTED, self._set_mode(wanted, now_s, view)

    def _stream_ready(self, now_s: float) -> bool:
        s = self.setpoint
        return (
            s is not None
            and self.stream_start_s is not None
            and now_s - s.received_s <= SETPOINT_FRESH_S
            and now_s - self.stream_start_s >= self.settings.offboard_prestream_s
        )

    def _set_interval(self, message_id: int, interval_us: float, now_s: float) -> int:
        """MAV_CMD_SET_MESSAGE_INTERVAL. A stream slower than the plant's step starts in
        the step of its system id's turn: vehicles of their own (PX4 SITL's instances)
        run their streams at phases of their own, where the emulator's M vehicles, asked
        together, would all send in the same step (65 vehicles' 10 Hz streams in one
        period of five, queued before the others' 50 Hz positions)."""
        if message_id not in self.intervals_s or message_id == mavlink.MAVLINK_MSG_ID_HEARTBEAT:
            return UNSUPPORTED
        if not math.isfinite(interval_us):
            return DENIED
        if interval_us < 0:
            self.intervals_s[message_id] = None
        elif interval_us == 0:
            self.intervals_s[message_id] = self.default_intervals_s[message_id]
        else:
            fastest = 1.0 / self.settings.max_stream_hz
            self.intervals_s[message_id] = max(interval_us / 1e6, fastest)
        interval = self.intervals_s[message_id]
        step_s = self.plant_params.step_s
        turns = 0 if interval is None else int(interval / step_s + 1e-9)
        if turns > 1:  # the first step after this one that is this vehicle's turn
            step = math.floor(now_s / step_s + 1e-9) + 1
            step += (self.system_id - 1 - step) % turns
            self.next_due_s[message_id] = step * step_s
        else:
            self.next_due_s[message_id] = 0.0
        return ACCEPTED

    # --- parameters ---------------------------------------------------------------------

    def _encode_param(self, p: Parameter) -> float:
        if p.kind == mavlink.MAV_PARAM_TYPE_REAL32:
            return float(p.value)
        if self.flavour == "px4":  # PARAM_ENCODE_BYTEWISE: the int's bytes in the float
            return struct.unpack("<f", struct.pack("<i", int(p.value)))[0]
        return float(p.value)  # ArduPilot: PARAM_ENCODE_C_CAST

    def _decode_param(self, p: Parameter, value: float) -> float:
        if p.kind == mavlink.MAV_PARAM_TYPE_REAL32:
            return float(value)
        if self.flavour == "px4":
            return struct.unpack("<i", struct.pack("<f", value))[0]
        return round(value)

    def _param_value(self, name: str) -> mavlink.MAVLink_param_value_message:
        p = self.params[name]
        index = list(self.params).index(name)
        return mavlink.MAVLink_param_value_message(
            name.encode(), self._encode_param(p), p.kind, len(self.params), index
        )

    def _param_read(self, message) -> list:
        name = message.param_id.rstrip("\x00") if isinstance(message.param_id, str) else ""
        if message.param_index >= 0:
            names = list(self.params)
            if message.param_index >= len(names):
                return []
            name = names[message.param_index]
        if name not in self.params:
            self.counters["params_unknown"] += 1
            return []
        return [self._param_value(name)]

    def _param_set(self, message) -> list:
        name = message.param_id.rstrip("\x00") if isinstance(message.param_id, str) else ""
        p = self.params.get(name)
        if p is None:
            self.counters["params_unknown"] += 1
            return []
        value = self._decode_param(p, message.param_value)
        if not math.isfinite(value) or value < 0:
            self.counters["params_refused"] += 1
            return [self._param_value(name)]
        p.value = value
        return [self._param_value(name)]

    # --- control --------------------------------------------------------------------------

    def control(self, now_s: float, view: VehicleView) -> tuple[Actuation, list]:
        """The plant command for the coming period, and any messages the autopilot emits."""
        events = self._supervise(now_s, view)
        actuation = self._actuation(now_s, view)
        self.applied_thrust = actuation.thrust
        return actuation, events

    def _actuation(self, now_s: float, view: VehicleView) -> Actuation:
        if not self.armed:
            return Actuation(0.0, 0.0, self.hold_yaw_rad, 0.0, False)
        if now_s + 1e-9 < self.motors_from_s:  # ArduPilot: arming delay, then spool-up
            return Actuation(0.0, 0.0, self.hold_yaw_rad, 0.0, True)
        behaviour = BEHAVIOUR[self.mode_name]
        if behaviour == EXTERNAL:
            return self._external(now_s, view)
        if behaviour == LAND and view.on_ground:  # touched down: motors to their lower limit
            return Actuation(0.0, 0.0, self.hold_yaw_rad, 0.0, True)
        if self._landed(now_s, view) and behaviour != LAND and not self.has_flown:
            return Actuation(0.0, 0.0, self.hold_yaw_rad, IDLE_THRUST, True)
        return self._fly_itself(behaviour, view)

    def _detect_landing(self, now_s: float, view: VehicleView) -> None:
        """The land detector, in stages as the firmware's: on the ground with the thrust
        at most ``land_detect_thrust_max`` (and |v_D| < 1 m/s) for ``land_detect_s`` →
        landed; off the ground (ArduPilot: also any thrust above its lower limit once
        the motors run) → in the air. Also the reported height's drift on the ground."""
        a = self.settings
        dt = 0.0 if self.last_supervised_s is None else now_s - self.last_supervised_s
        self.last_supervised_s = now_s
        if not self.armed:
            self.landed = view.on_ground
            self.low_since_s = now_s if view.on_ground else None
            return
        if view.on_ground:
            self.height_bias_m += a.ground_drift_m_s * dt
            if self.has_flown and not self.touched_down:
                self.touched_down = True
                self.height_bias_m += a.touchdown_offset_m
        low = (
            view.on_ground
            and self.applied_thrust <= a.land_detect_thrust_max + 1e-9
            and abs(float(view.velocity_ned_m_s[2])) < 1.0
            and (a.guided_land_detector or self.mode_name != "GUIDED_NOGPS")
        )
        if not low:
            self.low_since_s = None
        elif self.low_since_s is None:
            self.low_since_s = now_s
        spinning = self.flavour == "ardupilot" and now_s + 1e-9 >= self.motors_from_s
        if not view.on_ground or (spinning and self.applied_thrust > a.land_detect_thrust_max):
            self.landed = False
            if not view.on_ground:
                self.has_flown = True
            return
        if not self.landed and low and now_s - self.low_since_s >= a.land_detect_s - 1e-9:
            self.landed, self.landed_at_s = True, now_s

    def _supervise(self, now_s: float, view: VehicleView) -> list:
        """Land detector, failsafes and automatic disarms."""
        events: list = []
        if self.pending:
            events = [m for due, m in self.pending if due <= now_s + 1e-9]
            self.pending = [(due, m) for due, m in self.pending if due > now_s + 1e-9]
        if not self.ready and now_s + 1e-9 >= self.settings.estimator_ready_s:
            self.ready = True
            if self.flavour == "ardupilot":
                events += self._texts(mavlink.MAV_SEVERITY_INFO, "EKF3 IMU0 is using GPS")
        self._detect_landing(now_s, view)
        if not self.armed:
            return events
        landed = self.landed
        landed_for = now_s - self.landed_at_s if landed else 0.0
        if BEHAVIOUR[self.mode_name] == LAND and landed and landed_for >= LAND_DISARM_S:
            return events + self._disarm("landed")
        auto_disarm_s = self.settings.disarm_after_landing_s
        if landed and self.has_flown and auto_disarm_s > 0 and landed_for >= auto_disarm_s:
            return events + self._disarm("landed")
        preflight = self.params.get("COM_DISARM_PRFLT") or self.params.get("DISARM_DELAY")
        if landed and not self.has_flown and preflight.value > 0:
            idle = self.setpoint is None or self.setpoint.thrust <= IDLE_THRUST
            if idle and now_s - self.armed_at_s >= preflight.value:
                return events + self._disarm("no take-off")
        if self.flavour == "px4" and self.mode_name == "OFFBOARD":
            last = self.setpoint.received_s if self.setpoint else -math.inf
            if now_s - last > self._param("COM_OF_LOSS_T"):
                self.counters["offboard_lost"] += 1
                events += self._texts(
                    mavlink.MAV_SEVERITY_CRITICAL, "Failsafe: offboard lost, landing"
                )
                events += self._set_mode(
                    px4_custom_mode(PX4_MAIN_AUTO, PX4_SUB_AUTO_LAND), now_s, view
                )
        return events

    def _limit_tilt(self, roll: float, pitch: float) -> tuple[float, float]:
        """Roll and pitch (rad) inside this autopilot's tilt cone, pointing the same way."""
        return limit_tilt(roll, pitch, self.tilt_max_rad)

    def _external(self, now_s: float, view: VehicleView) -> Actuation:
        s = self.setpoint
        if self.flavour == "ardupilot":
            timed_out = s is None or now_s - s.received_s > self._param("GUID_TIMEOUT")
            if timed_out:
                return self._climb_rate(0.0, 0.0, self.hold_yaw_rad, 0.0, view)
            roll, pitch = self._limit_tilt(s.roll_rad, s.pitch_rad)
            self.hold_yaw_rad = s.yaw_rad
            if int(self._param("GUID_OPTIONS")) & 8:
                return Actuation(roll, pitch, s.yaw_rad, self._rotor_thrust(s.thrust), True)
            a = self.settings
            rate = (
                (s.thrust - 0.5)
                * 2.0
                * (a.climb_rate_max_m_s if s.thrust >= 0.5 else a.descent_rate_max_m_s)
            )
            return self._climb_rate(roll, pitch, s.yaw_rad, rate, view)
        if s is None:
            return Actuation(0.0, 0.0, self.hold_yaw_rad, IDLE_THRUST, True)
        roll, pitch = self._limit_tilt(s.roll_rad, s.pitch_rad)
        self.hold_yaw_rad = s.yaw_rad
        return Actuation(roll, pitch, s.yaw_rad, self._rotor_thrust(s.thrust), True)

    def _rotor_thrust(self, setpoint_thrust: float) -> float:
        """The plant's command for a setpoint's thrust: itself (Eq. 32's Tc/2), or, with
        ``thrust_linear``, the rotor command of a force linear in it through the hover."""
        if not self.settings.thrust_linear:
            return setpoint_thrust
        return self._thrust_for(G * setpoint_thrust / self.true_hover)

    def _thrust_for(self, specific_thrust_m_s2: float) -> float:
        """MAVLink thrust for a specific thrust (m/s²): the autopilot knows its own vehicle."""
        return float(self.plant_params.thrust_for(specific_thrust_m_s2)[0])

    def _climb_rate(
        self, roll: float, pitch: float, yaw: float, climb_m_s: float, view: VehicleView
    ) -> Actuation:
        up_accel = 2.5 * (climb_m_s + float(view.velocity_ned_m_s[2]))
        tilt = math.cos(roll) * math.cos(pitch)
        return Actuation(roll, pitch, yaw, self._thrust_for((G + up_accel) / max(tilt, 0.3)), True)

    def _fly_itself(self, behaviour: str, view: VehicleView) -> Actuation:
        """A small cascaded PD on the estimator's state: hold a point, hold a height, land."""
        target = self.hold_target if self.hold_target is not None else view.position_ned_m
        p, v = view.position_ned_m, view.velocity_ned_m_s
        accel = np.zeros(3)
        if behaviour in (HOLD_POSITION, LAND):
            accel[:2] = 1.0 * (target[:2] - p[:2]) - 1.6 * v[:2]
        else:
            accel[:2] = -1.6 * v[:2]
        if behaviour == LAND:
            accel[2] = 2.5 * (self.settings.land_speed_m_s - v[2])
        else:
            accel[2] = 2.0 * (target[2] - p[2]) - 2.5 * v[2]
        roll, pitch, specific = self._attitude_for(accel)
        return Actuation(roll, pitch, self.hold_yaw_rad, self._thrust_for(specific), True)

    def _attitude_for(self, accel_ned_m_s2: np.ndarray) -> tuple[float, float, float]:
        """Roll, pitch (rad) and specific thrust (m/s²) that give the acceleration (NED,
        m/s²) at the held heading ψ, the vertical demand first, inside the tilt cone.

        a = g·e_D + R·(0, 0, −f) puts the specific thrust u = a − g·e_D along the body's
        −z axis. In the heading frame (Rz(ψ)ᵀ) that axis is Ry(θ)·Rx(φ)·(−e_z) =
        (−cφ·sθ, sφ, −cφ·cθ) in forward, right, down; u there is (forward, right, −up)
        with up = g − a_D, so θ = atan2(−forward, up), φ = atan2(right, √(forward² + up²))
        and f = up / (cφ·cθ). Scalar ``math``: one vehicle.
        """
        a_n, a_e, a_d = (float(c) for c in accel_ned_m_s2)
        up = min(max(G - a_d, SPECIFIC_THRUST_MIN_M_S2), SPECIFIC_THRUST_MAX_M_S2)
        c, s = math.cos(self.hold_yaw_rad), math.sin(self.hold_yaw_rad)
        forward, right = c * a_n + s * a_e, -s * a_n + c * a_e
        # what is left of the thrust range after the vertical demand bounds the horizontal
        spare = math.sqrt(max(SPECIFIC_THRUST_MAX_M_S2**2 - up * up, 0.0))
        horizontal = math.hypot(forward, right)
        if horizontal > spare:
            forward, right = forward * spare / horizontal, right * spare / horizontal
        roll, pitch = self._limit_tilt(
            math.atan2(right, math.hypot(forward, up)), math.atan2(-forward, up)
        )
        # the tilt limit turns the thrust axis, the vertical part of the thrust is kept
        return roll, pitch, up / (math.cos(roll) * math.cos(pitch))

    # --- messages out -----------------------------------------------------------------------

    def heartbeat(self) -> mavlink.MAVLink_heartbeat_message:
        base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED
        if self.armed:
            base |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        if BEHAVIOUR[self.mode_name] == EXTERNAL:
            base |= mavlink.MAV_MODE_FLAG_GUIDED_ENABLED
        autopilot = (
            mavlink.MAV_AUTOPILOT_PX4
            if self.flavour == "px4"
            else mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA
        )
        status = mavlink.MAV_STATE_ACTIVE if self.armed else mavlink.MAV_STATE_STANDBY
        if not self.ready and self.flavour == "px4":  # PX4: UNINIT until its estimator is up
            status = mavlink.MAV_STATE_UNINIT
        return mavlink.MAVLink_heartbeat_message(
            mavlink.MAV_TYPE_QUADROTOR, autopilot, base, self.custom_mode, status, 3
        )

    def autopilot_version(self) -> mavlink.MAVLink_autopilot_version_message:
        caps = (
            mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
            | mavlink.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
            | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
            | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
            | (
                mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
                if self.flavour == "px4"
                else mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST
            )
        )
        version = (1 << 24) | (15 << 16) | (0 << 8) | 255  # 1.15.0 release
        if self.flavour == "ardupilot":
            version = (4 << 24) | (5 << 16) | (0 << 8) | 255
        return mavlink.MAVLink_autopilot_version_message(
            caps,
            version,
            0,
            0,
            0,
            [0] * 8,
            [0] * 8,
            [0] * 8,
            0x26AC,
            0x0011,
            0x4D41445243000000 + self.system_id,
        )

    def _stream_message(
        self, message_id: int, now_s: float, view: VehicleView, rates=None, stamp_s=None
    ):
        boot_ms = round((now_s if stamp_s is None else stamp_s) * 1000) & 0xFFFFFFFF
        # the two most frequent (50-100 Hz each, for every vehicle of a fleet) go out as
        # their fields: framed without a pymavlink object (``wire.pack``)
        if message_id == mavlink.MAVLINK_MSG_ID_ATTITUDE:
            rates = self._rates(view.attitude_rad) if rates is None else rates
            return Fields(ATTITUDE, (boot_ms, *view.attitude_rad.tolist(), *rates))
        p, v, att = view.position_ned_m, view.velocity_ned_m_s, view.attitude_rad
        if self.height_bias_m:  # what its baro/EKF believes, not the truth
            p = p + np.array([0.0, 0.0, self.height_bias_m])
        if message_id == mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED:
            return Fields(LOCAL_POSITION_NED, (boot_ms, *p.tolist(), *v.tolist()))
        rates = self._rates(att) if rates is None else rates
        if message_id == mavlink.MAVLINK_MSG_ID_HEARTBEAT:
            return self.heartbeat()
        if message_id == mavlink.MAVLINK_MSG_ID_SYS_STATUS:
            health = SENSORS | (PREARM if self.ready else 0)
            return mavlink.MAVLink_sys_status_message(
                SENSORS | PREARM,
                SENSORS | PREARM,
                health,
                250,
                12_600,
                -1,
                80,
                0,
                min(self.counters["malformed"], 65535),
                0,
                0,
                0,
                0,
            )
        if message_id == mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE:
            return mavlink.MAVLink_extended_sys_state_message(0, self.landed_state(now_s, view))
        if message_id == mavlink.MAVLINK_MSG_ID_EKF_STATUS_REPORT:
            flags = EKF_HEALTHY if self.ready else EKF_WARMING_UP
            return mavlink.MAVLink_ekf_status_report_message(flags, 0.1, 0.1, 0.1, 0.05, 0.0)
        q = _quaternion(att)
        if message_id == mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION:
            return mavlink.MAVLink_attitude_quaternion_message(boot_ms, *q, *rates)
        # ODOMETRY's velocity is in the child (body) frame
        body_velocity = body_from_ned(v, *att)
        nan21 = [float("nan")] + [0.0] * 20
        return mavlink.MAVLink_odometry_message(
            round(now_s * 1e6),
            mavlink.MAV_FRAME_LOCAL_NED,
            mavlink.MAV_FRAME_BODY_FRD,
            *p,
            q,
            *body_velocity,
            *rates,
            nan21,
            nan21,
            0,
            0,
            100,
        )

    def _rates(self, attitude: np.ndarray) -> tuple[float, float, float]:
        if self.previous_attitude is None:
            return 0.0, 0.0, 0.0
        step_s = self.plant_params.step_s
        roll, pitch, yaw = attitude.tolist()
        roll_before, pitch_before, yaw_before = self.previous_attitude
        return (
            math.remainder(roll - roll_before, math.tau) / step_s,
            math.remainder(pitch - pitch_before, math.tau) / step_s,
            math.remainder(yaw - yaw_before, math.tau) / step_s,
        )

    def _in_dropout(self, windows, now_s: float) -> bool:
        if self.settings.dropouts_from == "arming":
            if self.first_armed_s is None:
                return False
            now_s -= self.first_armed_s
        return any(w.start_s <= now_s < w.start_s + w.duration_s for w in windows)

    def other_heartbeats(self) -> list[tuple[int, mavlink.MAVLink_heartbeat_message]]:
        """(component id, HEARTBEAT) of the system's other components: disarmed-looking
        (base_mode 0, custom_mode 0), as a gimbal or a companion computer sends them."""
        kinds = {
            "gimbal": (mavlink.MAV_TYPE_GIMBAL, mavlink.MAV_AUTOPILOT_INVALID),
            "camera": (mavlink.MAV_TYPE_CAMERA, mavlink.MAV_AUTOPILOT_INVALID),
            "companion": (mavlink.MAV_TYPE_ONBOARD_CONTROLLER, self.heartbeat().autopilot),
        }
        return [
            (
                c.component_id,
                mavlink.MAVLink_heartbeat_message(
                    *kinds[c.type], 0, 0, mavlink.MAV_STATE_ACTIVE, 3
                ),
            )
            for c in self.settings.other_components
        ]

    def telemetry(self, now_s: float, view: VehicleView) -> list:
        """The stream messages due at ``now_s``."""
        due = []
        rates = None  # only when a message is due (mostly not: the streams run at 5–100 Hz)
        a = self.settings
        # (the loop below runs for every vehicle of a fleet every step: what does not
        # depend on the stream is worked out once)
        position_dropped = self.positions_dropped = bool(a.position_dropouts) and (
            self._in_dropout(a.position_dropouts, now_s)
        )
        attitude_dropped = bool(a.attitude_dropouts) and (
            self._in_dropout(a.attitude_dropouts, now_s)
        )
        # ArduPilot has no local position at all before its EKF uses GPS
        no_position = position_dropped or (self.flavour == "ardupilot" and not self.ready)
        now_late = now_s + 1e-9
        step_ago = now_s - self.plant_params.step_s + 1e-6
        next_due_s = self.next_due_s
        for message_id, interval in self.intervals_s.items():
            if interval is None:
                continue
            due_s = next_due_s[message_id]
            if now_late < due_s:
                continue
            dropped = (no_position and message_id in POSITION_MESSAGES) or (
                attitude_dropped and message_id in ATTITUDE_MESSAGES
            )
            if dropped:  # its local position (or its attitude stream) is not there
                next_due_s[message_id] = now_s + interval
                continue
            # a stream faster than the plant's step sends the step's state once for each
            # due time within it, stamped back from now; after a rate change or a gap
            # there is no catch-up burst
            if due_s <= step_ago:
                due_s = now_s
            count = 0
            while due_s <= now_late and count < MAX_PER_STEP:
                count, due_s = count + 1, due_s + interval
            if rates is None:
                rates = self._rates(view.attitude_rad)
            if count == 1:
                due.append(self._stream_message(message_id, now_s, view, rates, None))
            else:
                for k in range(count):
                    stamp = now_s - (count - 1 - k) * interval
                    due.append(self._stream_message(message_id, now_s, view, rates, stamp))
            next_due_s[message_id] = max(due_s, now_s + 1e-6)
        self.previous_attitude = view.attitude_rad.tolist()
        return due


def _quaternion(attitude: np.ndarray) -> list[float]:
    """ZYX Euler (roll, pitch, yaw) in rad → MAVLink's attitude quaternion [w, x, y, z].

    The composition of the three rotations of ``plant.ned_from_body``, as
    half-angle quaternions: q = q_z(ψ) ⊗ q_y(θ) ⊗ q_x(φ), q_axis(α) = (cos α/2, sin α/2·axis).
    Scalar ``math``: one vehicle.
    """
    roll, pitch, yaw = (0.5 * float(a) for a in attitude)
    q = (math.cos(yaw), 0.0, 0.0, math.sin(yaw))
    q = _hamilton(q, (math.cos(pitch), 0.0, math.sin(pitch), 0.0))
    return list(_hamilton(q, (math.cos(roll), math.sin(roll), 0.0, 0.0)))


def _hamilton(p: tuple, q: tuple) -> tuple[float, float, float, float]:
    """The Hamilton product p ⊗ q of quaternions [w, x, y, z]: rotate by q, then by p."""
    pw, px, py, pz = p
    qw, qx, qy, qz = q
    return (
        pw * qw - px * qx - py * qy - pz * qz,
        pw * qx + px * qw + py * qz - pz * qy,
        pw * qy - px * qz + py * qw + pz * qx,
        pw * qz + px * qy - py * qx + pz * qw,
    )
