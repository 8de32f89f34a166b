"""The emulator's scenario: which vehicle, where, in what weather, behind which link.

One YAML file (``--scenario``), validated like the service's configuration
(``madrc_offboard.schema``); command-line flags override single fields. Every
field documents its meaning, unit and where it comes from.

The ``autopilot:`` fields whose default is null take the flavour's own value
(``FLAVOUR_DEFAULTS``: what PX4 v1.16.0 SITL and ArduCopter 4.7.0-dev SITL were
measured to do, ``docs/firmware.md``); a value given is used whatever the flavour,
and ``null`` asks for the flavour's again. ``AutopilotScenario.resolved()`` is the
section with them filled in: the emulated autopilot reads only that.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from madrc_offboard.errors import ConfigError
from madrc_offboard.schema import build, load_yaml_with_lines, param

from . import plant
from .defaults import FLAVOURS

# a refusal's COMMAND_ACK result, by the name a scenario gives it
REFUSALS = {"temporarily_rejected": 1, "denied": 2, "failed": 4}


@dataclass(frozen=True)
class VehicleScenario:
    """The simulated vehicle (the truth; the controller's model may differ)."""

    mass_kg: float = param(0.69, "kg", "true mass", "Section 5.2", 0.05, 100.0)
    thrust_scale: float = param(
        1.0, "-", "true thrust / Fig. 11's map (thrust-map mismatch)", "Eq. 32", 0.2, 5.0
    )
    attitude_time_constant_s: float = param(
        0.08, "s", "attitude loop time constant T", "Eq. 6", 0.005, 1.0
    )
    attitude_delay_s: float = param(0.12, "s", "attitude loop delay τ", "Eq. 6", 0.0, 1.0)
    thrust_delay_s: float = param(0.04, "s", "thrust delay (N_U·h)", "Section 2.2", 0.0, 1.0)
    linear_drag_per_s: float = param(
        0.0, "1/s", "linear drag per unit mass, a = … − d·v (PX4 SIH: 1.0)", "-", 0.0, 5.0
    )


@dataclass(frozen=True)
class InitialScenario:
    """Where the vehicle starts: on the ground, disarmed."""

    position_ned_m: tuple[float, float, float] = param(
        (0.0, 0.0, 0.0),
        "m",
        "start position, local NED; the ground is at its down value",
        "-",
        -1e4,
        1e4,
    )
    yaw_deg: float = param(0.0, "deg", "start heading", "-", -360.0, 360.0)


@dataclass(frozen=True)
class NoiseScenario:
    """Measurement and attitude noise (Section 4's levels by default)."""

    position_m: float = param(0.005, "m", "position noise amplitude", "Section 4", 0.0, 1.0)
    attitude_rad: float = param(
        0.02, "rad", "noise amplitude on the attitude dynamics", "Section 4", 0.0, 0.5
    )
    distribution: str = param(
        "uniform",
        "-",
        "uniform on ±amplitude or gaussian (std = amplitude)",
        "Section 4",
        choices=plant.NOISE_DISTRIBUTIONS,
    )
    seed: int = param(1, "-", "seed of every random draw (noise and link faults)", "-", 0, 2**31)


@dataclass(frozen=True)
class Gust:
    """A gust: an extra constant acceleration for a while."""

    start_s: float = param(0.0, "s", "start, simulated time since boot", "-", 0.0, 1e6)
    duration_s: float = param(0.0, "s", "length", "-", 0.0, 1e6)
    accel_ned_m_s2: tuple[float, float, float] = param(
        (0.0, 0.0, 0.0), "m/s²", "the gust's acceleration", "-", -50.0, 50.0
    )


@dataclass(frozen=True)
class DisturbanceScenario:
    """Constant disturbances (Fig. 9, Section 5.1) and gusts."""

    accel_ned_m_s2: tuple[float, float, float] = param(
        (0.0, 0.0, 0.0), "m/s²", "constant disturbance acceleration", "Fig. 9", -20.0, 20.0
    )
    attitude_zero_drift_deg: tuple[float, float] = param(
        (0.0, 0.0),
        "deg",
        "thrust axis off the reported attitude (roll, pitch)",
        "Section 5.1 (≈ 2.5°)",
        -20.0,
        20.0,
    )
    gusts: tuple[Gust, ...] = ()


@dataclass(frozen=True)
class WindScenario:
    """A draft blower's jet (Section 5.3, Fig. 19)."""

    enabled: bool = param(False, "-", "blow at all", "Section 5.3")
    position_ned_m: tuple[float, float, float] = param(
        (-1.4, 0.0, -0.5), "m", "blower outlet", "Section 5.3", -1e4, 1e4
    )
    direction_ned: tuple[float, float, float] = param(
        (1.0, 0.0, 0.0), "-", "jet direction (normalised)", "Section 5.3", -1.0, 1.0
    )
    exit_speed_m_s: float = param(
        20.8, "m/s", "centreline speed over the core (≈10.4 m/s at 0.6 m)", "Fig. 19", 0.0, 60.0
    )
    core_length_m: float = param(
        0.3, "m", "length of constant centreline speed", "Fig. 19", 0.0, 10.0, low_open=True
    )
    exit_radius_m: float = param(
        0.15, "m", "jet radius at the outlet", "-", 0.0, 5.0, low_open=True
    )
    spread_per_m: float = param(0.1, "m/m", "jet widening per metre", "-", 0.0, 1.0)
    drag_area_m2: float = param(0.01, "m²", "drag coefficient × area", "-", 0.0, 1.0, low_open=True)


@dataclass(frozen=True)
class LinkDirection:
    """Faults of one direction of the radio link; times in simulated ms."""

    loss: float = param(0.0, "-", "probability a datagram is lost", "-", 0.0, 1.0)
    latency_ms: float = param(0.0, "ms", "added one-way latency", "-", 0.0, 5000.0)
    jitter_ms: float = param(0.0, "ms", "extra latency, uniform in [0, jitter]", "-", 0.0, 5000.0)
    duplicate: float = param(0.0, "-", "probability a datagram arrives twice", "-", 0.0, 1.0)
    reorder: float = param(
        0.0, "-", "probability a datagram is held back behind later ones", "-", 0.0, 1.0
    )
    corrupt: float = param(0.0, "-", "probability one byte of a datagram is flipped", "-", 0.0, 1.0)


@dataclass(frozen=True)
class Blackout:
    """A window in which nothing gets through, either way."""

    start_s: float = param(0.0, "s", "start, simulated time since boot", "-", 0.0, 1e6)
    duration_s: float = param(0.0, "s", "length", "-", 0.0, 1e6)


@dataclass(frozen=True)
class LinkScenario:
    uplink: LinkDirection = field(default_factory=LinkDirection)
    downlink: LinkDirection = field(default_factory=LinkDirection)
    blackouts: tuple[Blackout, ...] = ()


@dataclass(frozen=True)
class OtherComponent:
    """Another component of the vehicle's system (a gimbal, a camera, a companion
    computer) that sends its own HEARTBEAT on the same link, as real vehicles do."""

    component_id: int = param(154, "-", "its MAVLink component id", "MAVLink", 2, 255)
    type: str = param(
        "gimbal",
        "-",
        "what it is: its HEARTBEAT's type (a companion claims the autopilot's autopilot field)",
        "MAVLink MAV_TYPE",
        choices=("gimbal", "camera", "companion"),
    )


@dataclass(frozen=True)
class AutopilotScenario:
    """How the emulated autopilot behaves; names in brackets are the real parameters."""

    flavour: str = param("px4", "-", "which autopilot to behave as", "-", choices=FLAVOURS)
    default_stream_hz: float | None = param(
        None,
        "Hz",
        "ATTITUDE and LOCAL_POSITION_NED rate until asked, both; null: default_position_hz "
        "and default_attitude_hz",
        "-",
        0.1,
        50.0,
    )
    default_position_hz: float | None = param(
        None,
        "Hz",
        "LOCAL_POSITION_NED rate until asked; null: px4 30 (offboard link 14540), ardupilot 4",
        "PX4 SITL v1.16.0",
        0.1,
        200.0,
    )
    default_attitude_hz: float | None = param(
        None,
        "Hz",
        "ATTITUDE rate until asked; null: px4 100 (offboard link 14540), ardupilot 4",
        "PX4 SITL v1.16.0",
        0.1,
        200.0,
    )
    default_status_hz: float | None = param(
        None,
        "Hz",
        "SYS_STATUS and EXTENDED_SYS_STATE rate until asked; null: px4 5, ardupilot 1",
        "PX4 SITL v1.16.0",
        0.1,
        50.0,
    )
    streams_until_asked: bool | None = param(
        None,
        "-",
        "send no stream but HEARTBEAT until SET_MESSAGE_INTERVAL asks for it, message by "
        "message; null: ardupilot true, px4 false",
        "ArduCopter SITL 4.7.0-dev",
    )
    max_stream_hz: float = param(
        50.0, "Hz", "fastest stream SET_MESSAGE_INTERVAL gets", "-", 1.0, 500.0
    )
    offboard_loss_s: float = param(
        1.0,
        "s",
        "PX4: no setpoint this long leaves OFFBOARD for AUTO.LAND [COM_OF_LOSS_T]",
        "PX4",
        0.1,
        60.0,
    )
    offboard_prestream_s: float = param(
        1.0, "s", "PX4: setpoints must have streamed this long before OFFBOARD", "PX4", 0.0, 10.0
    )
    tilt_max_deg: float = param(45.0, "deg", "PX4: tilt limit [MPC_TILTMAX_AIR]", "PX4", 5.0, 89.0)
    angle_max_deg: float = param(
        30.0, "deg", "ArduPilot: tilt limit [ANGLE_MAX/100]", "ArduPilot", 5.0, 80.0
    )
    guid_options: int = param(
        0,
        "-",
        "ArduPilot: bit 3 (8) = SET_ATTITUDE_TARGET thrust is thrust [GUID_OPTIONS]",
        "ArduPilot",
        0,
        2**16,
    )
    guid_timeout_s: float = param(
        3.0,
        "s",
        "ArduPilot: no target this long → level and hold altitude [GUID_TIMEOUT]",
        "ArduPilot",
        0.1,
        60.0,
    )
    land_speed_m_s: float = param(
        0.7,
        "m/s",
        "descent rate of the autopilot's own landing [MPC_LAND_SPEED]",
        "PX4",
        0.1,
        5.0,
    )
    climb_rate_max_m_s: float = param(
        2.5,
        "m/s",
        "ArduPilot: climb rate at thrust 1 without GUID_OPTIONS bit 3 [PILOT_SPEED_UP]",
        "ArduPilot",
        0.1,
        10.0,
    )
    descent_rate_max_m_s: float = param(
        1.5,
        "m/s",
        "ArduPilot: descent rate at thrust 0 without bit 3 [PILOT_SPEED_DN]",
        "ArduPilot",
        0.1,
        10.0,
    )
    position_dropouts: tuple[Blackout, ...] = ()
    attitude_dropouts: tuple[Blackout, ...] = ()
    dropouts_from: str = param(
        "boot",
        "-",
        "the dropouts' start_s counts from boot, or from the first arming",
        "-",
        choices=("boot", "arming"),
    )
    other_components: tuple[OtherComponent, ...] = ()
    land_detect_s: float | None = param(
        None,
        "s",
        "on the ground at land_detect_thrust_max or less this long before the land detector "
        "says ON_GROUND; null: px4 2.1, ardupilot 1.05 [LAND_DETECTOR_TRIGGER_SEC]",
        "PX4 SITL v1.16.0 / ArduCopter SITL 4.7.0-dev",
        0.0,
        60.0,
    )
    guided_land_detector: bool = param(
        True,
        "-",
        "ArduPilot: its land detector can agree in GUIDED_NOGPS. false: it never does "
        "there, only once the mode changes (LAND agrees as usual) — ArduCopter's "
        "THROTTLE_MIX_AT_MIN stays false in GUIDED_NOGPS with thrust when its position "
        "controller's desired climb rate was left at 0 or above at the take-off "
        "(land_detector.cpp update_throttle_mix): 21 of 84 touchdowns of SITL fleets",
        "ArduCopter SITL 4.7.0-dev (its LDET log)",
    )
    land_detect_thrust_max: float | None = param(
        None,
        "-",
        "the land detector counts only while the thrust is at most this; null: px4 0.09 "
        "[MPC_MANTHR_MIN + 0.01], ardupilot 0 (motors at their lower limit)",
        "PX4 MulticopterLandDetector / ArduCopter land_detector.cpp",
        0.0,
        1.0,
    )
    maybe_landed_lead_s: float | None = param(
        None,
        "s",
        "a disarm is accepted this long before ON_GROUND (PX4's maybe-landed stage); "
        "null: px4 0.6, ardupilot 0",
        "PX4 SITL v1.16.0",
        0.0,
        60.0,
    )
    disarm_refused_result: str | None = param(
        None,
        "-",
        "COMMAND_ACK result of a DISARM before the land detector agrees; null: px4 "
        'temporarily_rejected (+ STATUSTEXT "Disarming denied: not landed"), ardupilot '
        "failed (no STATUSTEXT)",
        "PX4 SITL v1.16.0 / ArduCopter SITL 4.7.0-dev",
        choices=tuple(REFUSALS),
    )
    disarm_after_landing_s: float | None = param(
        None,
        "s",
        "disarm itself this long after the land detector said ON_GROUND; 0: never; null: "
        "px4 2 [COM_DISARM_LAND], ardupilot 10 [DISARM_DELAY]",
        "PX4 / ArduPilot",
        0.0,
        600.0,
    )
    motor_start_s: float | None = param(
        None,
        "s",
        "after arming the motors give no thrust this long (ArduPilot: ARMING_DELAY_SEC 2 + "
        "MOT_SPOOL_TIME 0.5); null: ardupilot 2.5, px4 0",
        "ArduCopter SITL 4.7.0-dev",
        0.0,
        10.0,
    )
    estimator_ready_s: float = param(
        0.0,
        "s",
        "simulated time from boot until the estimator is ready and arming is allowed (real: "
        "px4 ~4.4, ardupilot ~41.5; 0 here so that tests need not wait)",
        "PX4 SITL v1.16.0 / ArduCopter SITL 4.7.0-dev",
        0.0,
        600.0,
    )
    height_offset_m: float = param(
        0.0,
        "m",
        "constant bias of the reported down position (PX4 baro/EKF: −0.145 … −1.21 m at arming)",
        "PX4 SITL v1.16.0",
        -20.0,
        20.0,
    )
    ground_drift_m_s: float = param(
        0.0,
        "m/s",
        "drift of the reported down position while armed on the ground, kept in the air "
        "(PX4: 0.1–0.3 m/s at idle thrust)",
        "PX4 SITL v1.16.0",
        -2.0,
        2.0,
    )
    touchdown_offset_m: float = param(
        0.0,
        "m",
        "a step in the reported down position at the first ground contact after a flight",
        "-",
        -5.0,
        5.0,
    )
    double_mode_ack: bool | None = param(
        None,
        "-",
        "answer an accepted MAV_CMD_DO_SET_MODE with two COMMAND_ACKs; null: px4 true, "
        "ardupilot false",
        "PX4 SITL v1.16.0",
    )
    in_progress_s: float = param(
        0.0,
        "s",
        "answer ARM/DISARM and DO_SET_MODE first with MAV_RESULT_IN_PROGRESS, the final "
        "COMMAND_ACK this long after; 0: at once",
        "MAVLink command protocol",
        0.0,
        10.0,
    )
    chunked_statustext: bool | None = param(
        None,
        "-",
        "STATUSTEXT ends with a tab and a long one is split into 50-character chunks "
        "(id, chunk_seq); null: px4 true, ardupilot false",
        "PX4 SITL v1.16.0",
    )
    thrust_linear: bool = param(
        False,
        "-",
        "SET_ATTITUDE_TARGET thrust is the autopilot's normalised thrust, linear in force "
        "(hovering at the true hover), as PX4 (THR_MDL_FAC) and ArduPilot (MOT_THST_EXPO) "
        "make it; off: the thrust is Eq. 32's rotor command Tc/2 (DESIGN.md)",
        "PX4 SITL v1.16.0 / ArduCopter SITL 4.7.0-dev",
    )
    hover_thrust_param_error: float = param(
        0.0,
        "-",
        "MPC_THR_HOVER / MOT_THST_HOVER off the true hover by this fraction (real: px4 +3 %, "
        "ardupilot +6 %)",
        "PX4 SITL v1.16.0 / ArduCopter SITL 4.7.0-dev",
        -0.5,
        0.5,
    )
    disarm_preflight_s: float = param(
        10.0,
        "s",
        "disarm if armed on the ground this long without taking off [COM_DISARM_PRFLT]",
        "PX4",
        0.0,
        600.0,
    )

    def resolved(self) -> AutopilotScenario:
        """This section with every field left null filled in with the flavour's own
        value (``FLAVOUR_DEFAULTS``): what the real firmware does."""
        defaults = FLAVOUR_DEFAULTS[self.flavour]
        values = {k: v for k, v in defaults.items() if getattr(self, k) is None}
        if self.default_stream_hz is not None:
            values |= {
                "default_position_hz": self.default_position_hz or self.default_stream_hz,
                "default_attitude_hz": self.default_attitude_hz or self.default_stream_hz,
            }
        return dataclasses.replace(self, **values)


# The firmware's own values of the autopilot fields left null, measured on PX4 v1.16.0
# SITL (SIH) and ArduCopter 4.7.0-dev SITL (docs/firmware.md).
FLAVOUR_DEFAULTS: dict[str, dict[str, object]] = {
    "px4": {
        "default_position_hz": 30.0,
        "default_attitude_hz": 100.0,
        "default_status_hz": 5.0,
        "streams_until_asked": False,
        "land_detect_s": 2.1,
        "land_detect_thrust_max": 0.09,
        "maybe_landed_lead_s": 0.6,
        "disarm_refused_result": "temporarily_rejected",
        "disarm_after_landing_s": 2.0,
        "motor_start_s": 0.0,
        "double_mode_ack": True,
        "chunked_statustext": True,
    },
    "ardupilot": {
        "default_position_hz": 4.0,
        "default_attitude_hz": 4.0,
        "default_status_hz": 1.0,
        "streams_until_asked": True,
        "land_detect_s": 1.05,
        "land_detect_thrust_max": 0.0,
        "maybe_landed_lead_s": 0.0,
        "disarm_refused_result": "failed",
        "disarm_after_landing_s": 10.0,
        "motor_start_s": 2.5,
        "double_mode_ack": False,
        "chunked_statustext": False,
    },
}


@dataclass(frozen=True)
class Scenario:
    vehicle: VehicleScenario = field(default_factory=VehicleScenario)
    initial: InitialScenario = field(default_factory=InitialScenario)
    noise: NoiseScenario = field(default_factory=NoiseScenario)
    disturbance: DisturbanceScenario = field(default_factory=DisturbanceScenario)
    wind: WindScenario = field(default_factory=WindScenario)
    link: LinkScenario = field(default_factory=LinkScenario)
    autopilot: AutopilotScenario = field(default_factory=AutopilotScenario)


def parse_scenario(text: str, source: str = "<scenario>") -> Scenario:
    data, lines = load_yaml_with_lines(text, source)
    scenario = build(Scenario(), data, source, lines)
    direction = np.asarray(scenario.wind.direction_ned)
    if scenario.wind.enabled and not np.linalg.norm(direction) > 0.0:
        raise ConfigError(
            "wind.direction_ned",
            scenario.wind.direction_ned,
            "must not be zero",
            f"{source}:{lines.get('wind.direction_ned', 1)}",
        )
    return scenario


def load_scenario(path: str | Path | None) -> Scenario:
    if path is None:
        return Scenario()
    try:
        text = Path(path).read_text()
    except OSError as error:
        raise ConfigError("(file)", str(path), f"cannot be read: {error.strerror}") from None
    return parse_scenario(text, str(path))


def plant_params(scenario: Scenario, step_s: float = 0.02) -> plant.PlantParams:
    """The plant of one emulated vehicle."""
    v, w = scenario.vehicle, scenario.wind
    blower = None
    if w.enabled:
        blower = plant.Blower(
            position_ned_m=w.position_ned_m,
            direction_ned=w.direction_ned,
            exit_speed_m_s=w.exit_speed_m_s,
            core_length_m=w.core_length_m,
            exit_radius_m=w.exit_radius_m,
            spread_per_m=w.spread_per_m,
            drag_area_m2=w.drag_area_m2,
        )
    return plant.PlantParams(
        vehicles=1,
        step_s=step_s,
        substeps=plant.substeps_for(step_s),
        thrust_curve=plant.RotorCurve(),  # the true vehicle's rotors (Fig. 11)
        mass_kg=v.mass_kg,
        thrust_scale=v.thrust_scale,
        attitude_time_constant_s=v.attitude_time_constant_s,
        attitude_delay_s=v.attitude_delay_s,
        thrust_delay_s=v.thrust_delay_s,
        linear_drag_per_s=v.linear_drag_per_s,
        attitude_zero_drift_rad=tuple(
            math.radians(d) for d in scenario.disturbance.attitude_zero_drift_deg
        ),
        disturbance_accel_m_s2=scenario.disturbance.accel_ned_m_s2,
        blower=blower,
        ground_down_m=scenario.initial.position_ned_m[2],
        position_noise_m=scenario.noise.position_m,
        attitude_noise_rad=scenario.noise.attitude_rad,
        noise_distribution=scenario.noise.distribution,
    )
