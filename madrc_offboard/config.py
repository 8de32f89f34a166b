"""Configuration: one YAML file, validated once at load.

Every field below carries its meaning, unit and place in the paper; the loader
refuses unknown keys and out-of-range values with the dotted field, the value,
the allowed range and the file:line. Missing keys take the defaults, which are
``config/default.yaml``'s values (a test keeps the two equal), so a site file may
hold only what it changes.

``controller_params`` turns a loaded configuration into the pure core's
``ControllerParams``: past this edge, nothing is validated again.
"""

from __future__ import annotations

import dataclasses
import math
import re
import typing
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

import numpy as np

from .autopilots import DIALECTS
from .control.core import ESTIMATORS, LAWS, ControllerParams
from .control.eso import EsoGains
from .control.kalman import KalmanNoise
from .control.predictor import attitude_model_coefficients
from .control.thrust_map import ThrustCurve, mavlink_thrust_from_total
from .errors import ConfigError
from .schema import build, iter_fields, load_yaml_with_lines, param

PACKAGED_CONFIGS = "madrc_offboard.configs"
DEFAULT_CONFIG_NAME = "default.yaml"


@dataclass(frozen=True)
class VehicleConfig:
    """The identified vehicle model (Sections 2 and 5.2): what the controller believes."""

    mass_kg: float = param(0.69, "kg", "vehicle mass m", "Section 5.2", 0.05, 100.0)
    gravity_m_s2: float = param(9.81, "m/s²", "gravity g", "Eq. 2", 9.7, 9.9)
    rotor_count: int = param(4, "-", "rotors sharing U1 (Tr = U1/rotors)", "Eq. 32", 1, 16)
    thrust_curve_a_n: float = param(
        1.4634,
        "N",
        "rotor thrust curve Tr = a·Tc² + b·Tc + c: a",
        "Fig. 11, Eq. 32",
        0.0,
        100.0,
        low_open=True,
    )
    thrust_curve_b_n: float = param(0.6537, "N", "thrust curve: b", "Fig. 11, Eq. 32", 0.0, 100.0)
    thrust_curve_c_n: float = param(0.1047, "N", "thrust curve: c", "Fig. 11, Eq. 32", 0.0, 100.0)
    attitude_time_constant_s: float = param(
        0.08, "s", "attitude loop time constant T", "Eq. 6", 0.005, 1.0
    )
    attitude_delay_s: float = param(0.12, "s", "attitude loop input delay τ", "Eq. 6", 0.0, 1.0)
    thrust_delay_steps: int = param(
        2, "control periods", "thrust delay N_U: U1(k+N_U) = U1*(k)", "Section 2.2", 1, 20
    )
    drag_per_s: float = param(
        0.0,
        "1/s",
        "known linear drag per unit mass, a = … − d·v (PX4's SIH quadrotor: SIH_KDV / SIH_MASS "
        "= 1.0); 0 leaves all drag to the ESO's disturbance",
        "ours; Eq. 2",
        0.0,
        5.0,
    )
    thrust_map: str = param(
        "eq32",
        "-",
        "MAVLink thrust: eq32 = Eq. 32's rotor command Tc/2 (the paper's vehicle); linear = "
        "the autopilot's normalised thrust, linear in force (PX4, ArduPilot), hovering at "
        "the autopilot's MPC_THR_HOVER / MOT_THST_HOVER, else at hover_thrust",
        "Eq. 32; issue 7",
        choices=("eq32", "linear"),
    )
    hover_thrust: float = param(
        0.5,
        "-",
        "thrust_map linear: the hover thrust when the autopilot does not report one",
        "issue 7",
        0.05,
        0.95,
    )


@dataclass(frozen=True)
class LimitsConfig:
    """What the vehicle may be asked for (NOTES.md §8; the paper has no limits)."""

    tilt_max_deg: float = param(
        30.0, "deg", "largest commanded tilt acos(cosφ·cosθ)", "NOTES §8", 1.0, 89.0
    )
    thrust_min: float = param(
        0.1, "-", "lowest MAVLink thrust sent in flight (0..1; Tc/2)", "Eq. 32", 0.0, 1.0
    )
    thrust_max: float = param(
        0.9, "-", "highest MAVLink thrust sent (0..1; Tc/2)", "Eq. 32", 0.0, 1.0, low_open=True
    )


@dataclass(frozen=True)
class TdConfig:
    """Tracking differentiator, Eqs. 25–26."""

    r0_m_s2: float = param(
        2.0,
        "m/s²",
        "TD acceleration bound r0 (≤ reachable acceleration, Remark 2)",
        "Eq. 26, Tables 1–2",
        0.0,
        50.0,
        low_open=True,
    )


@dataclass(frozen=True)
class EsoConfig:
    """Extended state observer, Eq. 13 (β's multiply e and fal directly, NOTES §2)."""

    beta1: float = param(0.3349, "-", "position correction β1", "Eq. 13, Tables 1–2", 0.0, 2.0)
    beta2: float = param(
        0.3346, "(m/s)/m^α1", "velocity correction β2", "Eq. 13, Tables 1–2", 0.0, 100.0
    )
    beta3: float = param(
        0.1917, "(m/s²)/m^α2", "disturbance correction β3", "Eq. 13, Tables 1–2", 0.0, 1000.0
    )
    alpha1: float = param(
        0.5, "-", "fal exponent α1 of the velocity term", "Eq. 11", 0.0, 1.0, low_open=True
    )
    alpha2: float = param(
        0.25, "-", "fal exponent α2 of the disturbance term", "Eq. 11", 0.0, 1.0, low_open=True
    )
    delta_m: float = param(
        0.04,
        "m",
        "fal linear region δ (= 2h suggested)",
        "Eq. 13; Tables 1–2 'd'",
        0.0,
        1.0,
        low_open=True,
    )


@dataclass(frozen=True)
class PredictorConfig:
    """ESO/predictor roll-out, Eqs. 8, 9, 15 (horizon decided by measurement, NOTES §4)."""

    horizon_steps: int = param(
        8,
        "control periods",
        "H: the estimate used is x(k+H); 1 = plain ESO, N_L = Eq. 15, N_L+1 = delay count",
        "Eq. 15, NOTES §4",
        1,
        30,
    )


@dataclass(frozen=True)
class MadrcConfig:
    """The modified nonlinear PD, Eqs. 28–29 (+ our TD acceleration feed-forward)."""

    kp: float = param(2.0, "(m/s)/m^αp", "position gain k_p", "Eq. 29, Tables 1–2", 0.0, 50.0)
    kv: float = param(5.0, "1/s", "velocity gain k_v", "Eq. 29, Tables 1–2", 0.0, 50.0)
    alpha_p: float = param(
        0.75, "-", "fal exponent α_p", "Eq. 29, Tables 1–2", 0.0, 1.0, low_open=True
    )
    delta_m: float = param(
        0.2,
        "m",
        "fal linear region δ of the position term",
        "Eq. 29; Tables 1–2 'δ'",
        0.0,
        1.0,
        low_open=True,
    )
    accel_feedforward: float = param(
        1.0,
        "-",
        "share of the TD's acceleration fst fed forward (0 = the paper's Eq. 29)",
        "ours; Eq. 26 gives fst",
        0.0,
        1.0,
    )


@dataclass(frozen=True)
class AdrcConfig:
    """Classic ADRC nonlinear PD, Eq. 27 (a baseline)."""

    kp: float = param(1.2, "(m/s²)/m^αp", "position gain k_p", "Eq. 27, Section 4", 0.0, 50.0)
    kd: float = param(5.1, "(m/s²)/(m/s)^αd", "velocity gain k_d", "Eq. 27, Section 4", 0.0, 50.0)
    alpha_p: float = param(
        0.75, "-", "fal exponent α_p", "Eq. 27, Table 1", 0.0, 1.0, low_open=True
    )
    alpha_d: float = param(1.0, "-", "fal exponent α_d (≥ 1)", "Eq. 27, Table 1", 1.0, 3.0)
    delta_m: float = param(
        0.1, "m", "fal linear region δ", "Eq. 27, Table 1", 0.0, 1.0, low_open=True
    )


@dataclass(frozen=True)
class PpConfig:
    """P-P and DOB-P-P, Eq. 31 (baselines, no TD)."""

    kcp: float = param(2.5, "1/s", "position gain k_cp", "Eq. 31, Tables 1–2", 0.0, 50.0)
    kcd: float = param(4.0, "1/s", "velocity gain k_cd", "Eq. 31, Tables 1–2", 0.0, 50.0)
    disturbance_bound_m_s2: float = param(
        0.5,
        "m/s²",
        "bound on the DOB's |ŵ| per axis (M_w; reading of NOTES §3)",
        "Tables 1–2 'M_w'",
        0.0,
        20.0,
    )


@dataclass(frozen=True)
class KalmanConfig:
    """The comparison Kalman filter, Eqs. 16–21 (standard deviations; Q, R are their squares)."""

    process_position_m: float = param(
        0.001, "m", "process noise on position per step (√Q)", "Eq. 18", 0.0, 10.0, low_open=True
    )
    process_velocity_m_s: float = param(
        0.004,
        "m/s",
        "process noise on velocity per step (√Q)",
        "Eq. 18",
        0.0,
        10.0,
        low_open=True,
    )
    measurement_position_m: float = param(
        0.005, "m", "position measurement noise (√R)", "Eq. 19", 0.0, 10.0, low_open=True
    )
    measurement_velocity_m_s: float = param(
        0.35, "m/s", "finite-difference velocity noise (√R)", "Eq. 19", 0.0, 100.0, low_open=True
    )


@dataclass(frozen=True)
class HorizontalConfig:
    """The x–y channels: the paper's subject."""

    td: TdConfig = field(default_factory=TdConfig)
    eso: EsoConfig = field(default_factory=EsoConfig)
    predictor: PredictorConfig = field(default_factory=PredictorConfig)
    madrc: MadrcConfig = field(default_factory=MadrcConfig)
    adrc: AdrcConfig = field(default_factory=AdrcConfig)
    pp: PpConfig = field(default_factory=PpConfig)
    kalman: KalmanConfig = field(default_factory=KalmanConfig)


def _vertical_eso() -> EsoConfig:
    return EsoConfig(beta1=0.4436, beta2=0.6558, beta3=0.7228)


def _vertical_predictor() -> PredictorConfig:
    return PredictorConfig(horizon_steps=2)


def _vertical_madrc() -> MadrcConfig:
    return MadrcConfig(kp=2.0, kv=5.0, alpha_p=1.0, delta_m=0.1, accel_feedforward=1.0)


@dataclass(frozen=True)
class VerticalConfig:
    """The altitude channel (NOTES §6): TD + ESO/predictor + cascaded PD on the thrust."""

    td: TdConfig = field(default_factory=lambda: TdConfig(r0_m_s2=2.0))  # same as horizontal
    eso: EsoConfig = field(default_factory=_vertical_eso)
    predictor: PredictorConfig = field(default_factory=_vertical_predictor)
    madrc: MadrcConfig = field(default_factory=_vertical_madrc)


@dataclass(frozen=True)
class ControllerConfig:
    """Which law and estimator fly the vehicle, and their parameters."""

    rate_hz: float = param(50.0, "Hz", "control rate 1/h", "Section 4 (h = 0.02 s)", 10.0, 500.0)
    law: str = param("madrc", "-", "horizontal law", "Sections 3.3–3.4", choices=LAWS)
    estimator: str = param(
        "eso_predictor", "-", "horizontal estimator", "Section 3.1", choices=ESTIMATORS
    )
    use_measured_attitude: bool = param(
        True,
        "-",
        "start Eq. 8's roll-out from the measured attitude η(k), not the model's",
        "Eq. 8",
    )
    estimate_thrust_effectiveness: bool = param(
        True,
        "-",
        "scale the horizontal b = U1/m by the thrust shortfall the altitude ESO sees",
        "ours; Eq. 10",
    )
    horizontal: HorizontalConfig = field(default_factory=HorizontalConfig)
    vertical: VerticalConfig = field(default_factory=VerticalConfig)


@dataclass(frozen=True)
class SimulationConfig:
    """The simulated vehicle of ``study`` (and the emulator's defaults): Section 4's noise."""

    position_noise_m: float = param(
        0.005, "m", "position measurement noise amplitude", "Section 4", 0.0, 1.0
    )
    attitude_noise_rad: float = param(
        0.02, "rad", "noise amplitude on the attitude dynamics", "Section 4", 0.0, 0.5
    )
    noise_distribution: str = param(
        "uniform",
        "-",
        "uniform on ±amplitude, or gaussian with std = amplitude",
        "Section 4",
        choices=("uniform", "gaussian"),
    )
    seed: int = param(1, "-", "noise seed (every controller sees the same noise)", "-", 0, 2**31)
    attitude_zero_drift_deg: tuple[float, float] = param(
        (0.0, 0.0),
        "deg",
        "(roll, pitch) offset of the thrust axis from the attitude the autopilot regulates, "
        "flown by the study's and tune's simulated vehicles",
        "Section 5.1",
        -10.0,
        10.0,
    )


@dataclass(frozen=True)
class UncertaintyConfig:
    """1-σ confidence of the identified vehicle model (identify writes it; tune draws from it).

    ``tune``'s Monte Carlo flies vehicles drawn from the identified values with these
    standard deviations, plus ±20 % on T, τ and mass."""

    attitude_time_constant_s: float = param(
        0.0, "s", "1-σ of vehicle.attitude_time_constant_s", "Eq. 6; issue 8", 0.0, 1.0
    )
    attitude_delay_s: float = param(
        0.0, "s", "1-σ of vehicle.attitude_delay_s", "Eq. 6; issue 8", 0.0, 1.0
    )
    thrust_scale: float = param(
        0.0,
        "-",
        "1-σ of the thrust effectiveness (effective mass, hover thrust), relative",
        "Eq. 32; issue 8",
        0.0,
        1.0,
    )
    drag_per_s: float = param(0.0, "1/s", "1-σ of vehicle.drag_per_s", "issue 8", 0.0, 5.0)


CLOCKS = ("realtime", "vehicle")
AUTOPILOTS = ("auto", *DIALECTS)  # "auto": the HEARTBEAT's autopilot field decides


@dataclass(frozen=True)
class ServiceConfig:
    """The ground station itself (DESIGN.md: MAVLink behaviour)."""

    system_id: int = param(255, "-", "our MAVLink system id", "DESIGN.md", 1, 255)
    component_id: int = param(190, "-", "our MAVLink component id", "DESIGN.md", 1, 255)
    clock: str = param(
        "realtime",
        "-",
        "tick on a monotonic 50 Hz deadline, or on each fresh LOCAL_POSITION_NED (lockstep)",
        "-",
        choices=CLOCKS,
    )
    stream_hz: float = param(
        50.0,
        "Hz",
        "LOCAL_POSITION_NED and ATTITUDE rate asked of the vehicle",
        "DESIGN.md",
        1.0,
        200.0,
    )
    idle_stream_hz: float = param(
        0.0,
        "Hz",
        "LOCAL_POSITION_NED and ATTITUDE rate asked while no flight of ours is under way "
        "(the vehicle idle, foreign or released; a take-off asks for stream_hz first): a "
        "fleet's vehicles on the ground cost their datagrams; 0: stream_hz always",
        "docs/fleet.md",
        0.0,
        200.0,
    )
    control_socket: str = param(
        "",
        "-",
        "control socket path; empty: $RUNTIME_DIRECTORY/control.sock, else "
        "/run/madrc-offboard/control.sock",
        "-",
    )
    control_group: str = param(
        "",
        "-",
        "group (name or number) whose members may command the vehicles over the control "
        "socket, besides root and the daemon's user (status: anyone who can open it); "
        "empty: the daemon's own primary group (the unit's Group=)",
        "-",
    )
    log_dir: str = param(
        "", "-", "flight log directory; empty: $STATE_DIRECTORY/flights, else ./flights", "-"
    )
    workers: int = param(
        0,
        "-",
        "worker processes the vehicles are shared among; 0: one per core (never more "
        "than vehicles; one: all in the daemon's own process)",
        "-",
        0,
        64,
    )
    tick_budget: float = param(
        0.7,
        "-",
        "share of one core a worker may spend on its vehicles; a take-off past it is refused",
        "-",
        0.05,
        1.0,
    )
    tick_late_ms: float = param(
        5.0, "ms", "a tick this late after its sample or deadline counts as late", "-", 0.5, 20.0
    )
    realtime_priority: int = param(
        0,
        "-",
        "SCHED_RR priority (1-99) taken by each process that flies vehicles (needs "
        "CAP_SYS_NICE or LimitRTPRIO=; refused: said, and flown as started); 0: the "
        "scheduling it was started with",
        "docs/fleet.md",
        0,
        99,
    )
    cpu_latency_us: int = param(
        -1,
        "µs",
        "the CPUs' wake-up latency the daemon asks of the kernel while it runs (PM QoS, "
        "/dev/cpu_dma_latency: root, or its group's write access; refused: said, and flown "
        "as the machine idles): 0 keeps idle CPUs polling, out of the halt and sleep "
        "states a sample would wake them from; -1: not asked",
        "docs/fleet.md",
        -1,
        100000,
    )


@dataclass(frozen=True)
class VehicleLinkConfig:
    """One vehicle the service flies."""

    name: str = param("vehicle1", "-", "its name in status, logs and control commands", "-")
    connect: str = param(
        "udpin:127.0.0.1:14540",
        "-",
        "pymavlink connection string (PX4 SITL's offboard port)",
        "DESIGN.md",
    )
    autopilot: str = param(
        "auto",
        "-",
        "px4, ardupilot, or auto: from the HEARTBEAT's autopilot field",
        "DESIGN.md",
        choices=AUTOPILOTS,
    )
    system_id: int = param(
        0, "-", "the vehicle's system id; 0: the first autopilot heard on the link", "-", 0, 255
    )
    component_id: int = param(
        0,
        "-",
        "the autopilot's component id; 0: the one that sent the first autopilot HEARTBEAT",
        "MAVLink",
        0,
        255,
    )
    signing_key: str = param(
        "",
        "-",
        "MAVLink 2 signing key file (64 hex characters, mode 0600; madrc-offboard keys new "
        "makes one); empty: no key, nothing signed",
        "MAVLink signing",
    )


@dataclass(frozen=True)
class SecurityConfig:
    """Who may talk to the vehicle (issue 10)."""

    signing: str = param(
        "optional",
        "-",
        "MAVLink 2 signing with a vehicle's signing_key: required = every message out signed, "
        "unsigned or badly signed ones in refused and counted; optional = signed out, "
        "unsigned in accepted and counted, badly signed refused; off = the key is not used",
        "MAVLink signing",
        choices=("off", "optional", "required"),
    )


@dataclass(frozen=True)
class FlightConfig:
    """How a flight is begun and ended."""

    prestream_s: float = param(
        1.5,
        "s",
        "setpoints streamed before OFFBOARD (PX4 wants more than 1 s)",
        "DESIGN.md",
        0.0,
        10.0,
    )
    command_timeout_s: float = param(
        1.0, "s", "wait for a COMMAND_ACK (or the heartbeat showing the change)", "-", 0.05, 30.0
    )
    command_retries: int = param(
        3, "-", "resends of a command before the flight is refused", "-", 0, 20
    )
    spool_up_s: float = param(
        1.0, "s", "thrust ramp from idle to hover before the climb", "-", 0.0, 10.0
    )
    takeoff_speed_m_s: float = param(0.5, "m/s", "climb speed of the take-off", "-", 0.05, 5.0)
    land_speed_m_s: float = param(0.5, "m/s", "descent speed of the landing", "-", 0.05, 3.0)
    touchdown_s: float = param(0.5, "s", "on the ground this long before disarming", "-", 0.0, 10.0)
    idle_ramp_s: float = param(
        0.2, "s", "after touchdown: thrust ramp down to the autopilot's idle", "issue 7", 0.0, 5.0
    )
    land_detect_s: float = param(
        4.0,
        "s",
        "after the idle ramp: wait this long for the autopilot's land detector before disarming "
        "(ArduPilot: at most 1.5 s — its detector agrees by then in GUIDED_NOGPS, or never)",
        "issue 7",
        0.0,
        30.0,
    )
    ready_timeout_s: float = param(
        120.0,
        "s",
        "take-off: wait this long for the autopilot to be ready to arm (estimator, pre-arm checks)",
        "issue 7",
        1.0,
        600.0,
    )
    yaw_rate_deg_s: float = param(45.0, "deg/s", "fastest heading change asked", "-", 1.0, 360.0)


@dataclass(frozen=True)
class SafetyConfig:
    """What the service does when things go wrong."""

    stale_position_s: float = param(
        0.3, "s", "no fresh position this long: hold level at hover thrust", "issue 4", 0.02, 10.0
    )
    stale_land_s: float = param(
        2.0, "s", "still no position after this long: the autopilot lands it", "issue 4", 0.1, 60.0
    )
    attitude_stale_s: float = param(
        0.2,
        "s",
        "ATTITUDE older than this behind the position (vehicle time): the model's attitude is used",
        "issue 11",
        0.02,
        10.0,
    )
    max_speed_m_s: float = param(
        20.0,
        "m/s",
        "a position sample implying more than this is refused as implausible",
        "-",
        1.0,
        200.0,
    )
    geofence_min_ned_m: tuple[float, float, float] = param(
        (-50.0, -50.0, -30.0), "m", "geofence box, lower corner, local NED", "-", -1e5, 1e5
    )
    geofence_max_ned_m: tuple[float, float, float] = param(
        (50.0, 50.0, 10.0), "m", "geofence box, upper corner, local NED", "-", -1e5, 1e5
    )
    ceiling_m: float = param(
        20.0, "m", "highest altitude above the take-off point", "-", 0.5, 1000.0
    )
    link_lost_s: float = param(3.0, "s", "no HEARTBEAT this long: the link is lost", "-", 0.5, 60.0)
    shutdown_s: float = param(
        60.0,
        "s",
        "SIGTERM: bound on landing before the service exits regardless",
        "-",
        1.0,
        600.0,
    )
    # The oscillation guard (issue 8; madrc_offboard/oscillation.py). Chosen by
    # measurement (tests/test_oscillation*.py): over every study scenario and mismatch
    # corner the commanded tilt swings past the band and back at most 2 times in a window
    # (a hard step: accelerate, brake), its RMS reaching 9.6°; the emulator's flights at
    # most 3 (two sines across the blower's jet). The bring-up issue's vehicle (T 0.15 s,
    # τ 0.20 s, mass +30 %) reaches 5 reversals 3.4 s after the unit ramp starts, in the
    # pure study and in the emulator alike.
    oscillation_window_s: float = param(
        4.0,
        "s",
        "oscillation guard: window of the commanded tilt's RMS and of its reversals",
        "issue 8",
        0.5,
        60.0,
    )
    oscillation_tilt_rms_deg: float = param(
        8.0,
        "deg",
        "oscillation guard: the commanded tilt's RMS about its running mean must exceed this",
        "issue 8",
        0.5,
        90.0,
    )
    oscillation_band_deg: float = param(
        10.0,
        "deg",
        "oscillation guard: a reversal counts once the tilt swings past ±this about its mean",
        "issue 8",
        0.5,
        90.0,
    )
    oscillation_reversals: int = param(
        5,
        "-",
        "oscillation guard: reversals on one axis within the window that, with the RMS, trip it",
        "issue 8",
        2,
        1000,
    )
    oscillation_hold_s: float = param(
        3.0,
        "s",
        "oscillation guard: after the trip, hold on the conservative gains this long, then land",
        "issue 8",
        0.0,
        60.0,
    )
    orphan: str = param(
        "land",
        "-",
        "a vehicle armed in our mode that we do not fly (our last run died; released on a "
        "lost link, its hand-over lost): tell its autopilot to land it, or leave it "
        "(another program flies it)",
        "-",
        choices=("land", "leave"),
    )


@dataclass(frozen=True)
class Config:
    vehicle: VehicleConfig = field(default_factory=VehicleConfig)
    limits: LimitsConfig = field(default_factory=LimitsConfig)
    controller: ControllerConfig = field(default_factory=ControllerConfig)
    simulation: SimulationConfig = field(default_factory=SimulationConfig)
    uncertainty: UncertaintyConfig = field(default_factory=UncertaintyConfig)
    service: ServiceConfig = field(default_factory=ServiceConfig)
    vehicles: tuple[VehicleLinkConfig, ...] = (VehicleLinkConfig(),)
    security: SecurityConfig = field(default_factory=SecurityConfig)
    flight: FlightConfig = field(default_factory=FlightConfig)
    safety: SafetyConfig = field(default_factory=SafetyConfig)


def _cross_checks(config: Config, source: str, lines: dict[str, int]) -> None:
    def fail(path: str, value: object, reason: str) -> typing.NoReturn:
        raise ConfigError(path, value, reason, f"{source}:{lines.get(path, 1)}")

    limits = config.limits
    vehicle = config.vehicle
    if limits.thrust_min >= limits.thrust_max:
        fail(
            "limits.thrust_min",
            limits.thrust_min,
            f"must be below limits.thrust_max = {limits.thrust_max}",
        )
    curve = thrust_curve(config)
    hover = (
        vehicle.hover_thrust
        if vehicle.thrust_map == "linear"
        else float(mavlink_thrust_from_total(vehicle.mass_kg * vehicle.gravity_m_s2, curve))
    )
    if not limits.thrust_min < hover < limits.thrust_max:
        culprit = "thrust_min" if hover <= limits.thrust_min else "thrust_max"
        fail(
            f"limits.{culprit}",
            getattr(limits, culprit),
            f"the hover thrust {hover:.3f} must lie inside [limits.thrust_min, "
            f"limits.thrust_max] = [{limits.thrust_min}, {limits.thrust_max}]",
        )
    reachable = vehicle.gravity_m_s2 * math.tan(math.radians(limits.tilt_max_deg))
    r0 = config.controller.horizontal.td.r0_m_s2
    if r0 > reachable:
        fail(
            "controller.horizontal.td.r0_m_s2",
            r0,
            f"exceeds the reachable horizontal acceleration g·tan(limits.tilt_max_deg) = "
            f"{reachable:.2f} m/s² (Remark 2)",
        )
    names = [v.name for v in config.vehicles]
    for i, name in enumerate(names):
        if not re.fullmatch(r"[A-Za-z0-9_-]{1,32}", name):
            fail(f"vehicles[{i}].name", name, "must be 1–32 letters, digits, '_' or '-'")
        if names.index(name) != i:
            fail(f"vehicles[{i}].name", name, "is used by another vehicle")
    if not config.vehicles:
        fail("vehicles", [], "must list at least one vehicle")
    low, high = config.safety.geofence_min_ned_m, config.safety.geofence_max_ned_m
    if any(a >= b for a, b in zip(low, high, strict=True)):
        fail(
            "safety.geofence_max_ned_m",
            high,
            f"must exceed safety.geofence_min_ned_m = {low} on every axis",
        )
    if config.safety.stale_land_s <= config.safety.stale_position_s:
        fail(
            "safety.stale_land_s",
            config.safety.stale_land_s,
            f"must exceed safety.stale_position_s = {config.safety.stale_position_s}",
        )
    step_s = 1.0 / config.controller.rate_hz
    delay_steps = vehicle.attitude_delay_s / step_s
    if abs(delay_steps - round(delay_steps)) > 0.25:
        fail(
            "vehicle.attitude_delay_s",
            vehicle.attitude_delay_s,
            f"is {delay_steps:.2f} control periods; Eq. 7's model needs a whole number "
            f"(±0.25) at controller.rate_hz = {config.controller.rate_hz}",
        )
    service = config.service
    # 2 Hz at least: the stream's rate is measured from periods under a second
    if service.idle_stream_hz and not 2.0 <= service.idle_stream_hz <= service.stream_hz:
        fail(
            "service.idle_stream_hz",
            service.idle_stream_hz,
            f"must be 0 (service.stream_hz always) or within [2, service.stream_hz = "
            f"{service.stream_hz}]",
        )
    safety = config.safety
    if safety.oscillation_band_deg >= limits.tilt_max_deg:
        fail(
            "safety.oscillation_band_deg",
            safety.oscillation_band_deg,
            f"must be below limits.tilt_max_deg = {limits.tilt_max_deg}: a swing past it "
            "could never be commanded, and the oscillation guard would never trip",
        )
    if safety.oscillation_tilt_rms_deg >= limits.tilt_max_deg:
        fail(
            "safety.oscillation_tilt_rms_deg",
            safety.oscillation_tilt_rms_deg,
            f"must be below limits.tilt_max_deg = {limits.tilt_max_deg}: the guard could "
            "never trip",
        )


def _check_signing_keys(config: Config, source: str, lines: dict[str, int]) -> None:
    """Each vehicle's signing key file is readable, private and 64 hex characters; and
    ``required`` has a key for every vehicle."""
    from .signing import KeyFileError, read_key

    for i, vehicle in enumerate(config.vehicles):
        path = f"vehicles[{i}].signing_key"
        where = f"{source}:{lines.get(path, lines.get(f'vehicles[{i}]', 1))}"
        if not vehicle.signing_key:
            if config.security.signing == "required":
                raise ConfigError(
                    path,
                    "",
                    "security.signing is required but this vehicle has no key "
                    "(madrc-offboard keys new --vehicle NAME makes one)",
                    where,
                )
            continue
        try:
            read_key(vehicle.signing_key)
        except KeyFileError as error:
            raise ConfigError(path, vehicle.signing_key, error.reason, where) from None


def signing_key_path(vehicle: VehicleLinkConfig) -> Path | None:
    """The vehicle's key file, or None (no key)."""
    return Path(vehicle.signing_key).expanduser() if vehicle.signing_key else None


def load_config(path: str | Path | None = None, check_keys: bool = True) -> Config:
    """Load and validate a configuration; ``None`` loads the packaged default.
    ``check_keys=False``: the signing key files are not read (``keys new`` makes them)."""
    if path is None:
        source = f"(packaged) {DEFAULT_CONFIG_NAME}"
        text = resources.files(PACKAGED_CONFIGS).joinpath(DEFAULT_CONFIG_NAME).read_text()
    else:
        source = str(path)
        try:
            text = Path(path).read_text()
        except OSError as error:
            raise ConfigError("(file)", str(path), f"cannot be read: {error.strerror}") from None
    return parse_config(text, source, check_keys)


def parse_config(text: str, source: str = "<config>", check_keys: bool = True) -> Config:
    data, lines = load_yaml_with_lines(text, source)
    config = build(Config(), data, source, lines)
    _cross_checks(config, source, lines)
    if check_keys:
        _check_signing_keys(config, source, lines)
    return config


def config_fields() -> typing.Iterator[tuple[str, dataclasses.Field]]:
    """Every configuration field as (dotted path, field)."""
    return iter_fields(Config)


def packaged_config_path(name: str) -> Path:
    """A packaged configuration file (``default.yaml``, ``paper-simulation.yaml``, …)."""
    return Path(str(resources.files(PACKAGED_CONFIGS).joinpath(name)))


# --- the edge into the pure core ---------------------------------------------------------


def thrust_curve(config: Config) -> ThrustCurve:
    vehicle = config.vehicle
    return ThrustCurve(
        vehicle.thrust_curve_a_n,
        vehicle.thrust_curve_b_n,
        vehicle.thrust_curve_c_n,
        vehicle.rotor_count,
    )


def controller_params(config: Config) -> ControllerParams:
    """The core's parameters: per-axis arrays (north, east, down)."""
    c = config.controller
    hz, vt = c.horizontal, c.vertical
    step_s = 1.0 / c.rate_hz

    def axes(horizontal: float, vertical: float) -> np.ndarray:
        return np.array([horizontal, horizontal, vertical], dtype=float)

    a1, a2, n_l = attitude_model_coefficients(
        config.vehicle.attitude_time_constant_s, config.vehicle.attitude_delay_s, step_s
    )
    k = hz.kalman
    return ControllerParams(
        step_s=step_s,
        gravity_m_s2=config.vehicle.gravity_m_s2,
        mass_kg=config.vehicle.mass_kg,
        thrust_curve=thrust_curve(config),
        law=c.law,
        estimator=c.estimator,
        td_r0_m_s2=axes(hz.td.r0_m_s2, vt.td.r0_m_s2),
        eso=EsoGains(
            beta1=axes(hz.eso.beta1, vt.eso.beta1),
            beta2=axes(hz.eso.beta2, vt.eso.beta2),
            beta3=axes(hz.eso.beta3, vt.eso.beta3),
            alpha1=axes(hz.eso.alpha1, vt.eso.alpha1),
            alpha2=axes(hz.eso.alpha2, vt.eso.alpha2),
            delta_m=axes(hz.eso.delta_m, vt.eso.delta_m),
        ),
        horizon_steps=axes(hz.predictor.horizon_steps, vt.predictor.horizon_steps).astype(int),
        kp=axes(hz.madrc.kp, vt.madrc.kp),
        kv=axes(hz.madrc.kv, vt.madrc.kv),
        alpha_p=axes(hz.madrc.alpha_p, vt.madrc.alpha_p),
        delta_m=axes(hz.madrc.delta_m, vt.madrc.delta_m),
        accel_feedforward=axes(hz.madrc.accel_feedforward, vt.madrc.accel_feedforward),
        adrc_kp=axes(hz.adrc.kp, 0.0),
        adrc_kd=axes(hz.adrc.kd, 0.0),
        adrc_alpha_p=axes(hz.adrc.alpha_p, 1.0),
        adrc_alpha_d=axes(hz.adrc.alpha_d, 1.0),
        adrc_delta_m=axes(hz.adrc.delta_m, 1.0),
        pp_kcp=axes(hz.pp.kcp, 0.0),
        pp_kcd=axes(hz.pp.kcd, 0.0),
        dob_bound_m_s2=axes(hz.pp.disturbance_bound_m_s2, 0.0),
        kalman=KalmanNoise(
            process_position_m2=k.process_position_m**2,
            process_velocity_m2_s2=k.process_velocity_m_s**2,
            measurement_position_m2=k.measurement_position_m**2,
            measurement_velocity_m2_s2=k.measurement_velocity_m_s**2,
        ),
        attitude_a1=a1,
        attitude_a2=a2,
        attitude_delay_steps=n_l,
        thrust_delay_steps=config.vehicle.thrust_delay_steps,
        tilt_max_rad=math.radians(config.limits.tilt_max_deg),
        thrust_min=config.limits.thrust_min,
        thrust_max=config.limits.thrust_max,
        use_measured_attitude=c.use_measured_attitude,
        estimate_thrust_effectiveness=c.estimate_thrust_effectiveness,
        linear_hover_thrust=(
            config.vehicle.hover_thrust if config.vehicle.thrust_map == "linear" else None
        ),
        drag_per_s=config.vehicle.drag_per_s,
    )
