"""The controller core: raw 3-D reference + measurement in, attitude + thrust out.

Pure: no sockets, clocks or logging. ``step`` takes the parameters, the state and
this tick's inputs and returns the next state, the command and telemetry.

Structure per tick k (h = 1/rate):

1. The actuator model (Eq. 7 for roll/pitch, the N_U-step pure delay for thrust)
   gives the attitude and specific thrust acting now, from the commands sent.
2. The ESO (Eq. 13) corrects its state with the new position sample, driven by
   the acceleration those actuators produce (DESIGN.md's NED equations).
3. The predictor (Eqs. 8, 15) rolls the ESO forward over the commands already
   sent, to the horizon where the new command starts to act.
4. The TD (Eqs. 25–26) shapes the raw reference.
5. The horizontal law — MADRC (Eqs. 28–29), ADRC (27), P-P or DOB-P-P (31) —
   gives a desired acceleration; the vertical channel always uses the MADRC
   cascade on the thrust (NOTES.md §6: the paper only controls x and y, and its
   baselines are compared there).
6. The observed disturbance is subtracted (Eq. 30) and the result inverted
   into roll, pitch and thrust under the tilt and thrust limits (Eq. 5,
   ``attitude.invert_acceleration``); an identification flight's ``Excitation``
   is added to that command and the limits applied again; Eq. 32 gives the
   MAVLink thrust.
7. The limited command is what the histories remember.

Axes are (north, east, down); every array has a leading vehicle axis N.

Why numpy arrays for one vehicle too (STYLE.md §4, measured by
``benchmarks/bench_tick.py`` on the 2-core CI machine): a tick costs ≈ 0.2 ms
for N = 1 and ≈ 0.42 ms for N = 100 (4 µs a vehicle), where looping over 100
single-vehicle states costs ≈ 26 ms (63×). One implementation serves the study,
the tuning sweeps and a fleet's batch. The daemon's lone vehicle is the exception:
in flight, after the sleep between two samples, this step took 0.41 ms of the
0.92 ms from datagram to setpoint (cold caches), against the issue's 0.6 ms from
the vehicle's side, so ``one.py`` has the same tick on floats for the daemon's
configuration (35 µs warm, 0.1 ms in flight), held equal to this one tick by tick
by its test. The predictor is evaluated in closed form over the horizon (one
actuator-model call, cumulative sums) because a per-step Python loop there cost
half of the tick.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from functools import cached_property

import numpy as np

from .arrays import clip, columns
from .attitude import (
    actuator_acceleration,
    invert_acceleration,
    quaternion_from_euler,
    tilt_rad,
)
from .baselines import dob_estimate, pp_law
from .eso import EsoGains, eso_step
from .kalman import KalmanNoise, KalmanState, kalman_initial, kalman_step
from .nonlinear_pd import adrc_law, compensate_disturbance, madrc_law
from .predictor import HISTORY_COLUMNS, attitude_model_step, predicted_inputs, rollout
from .thrust_map import ThrustCurve, ThrustModel
from .tracking_differentiator import td_step

LAWS = ("madrc", "adrc", "pp", "dob_pp")
ESTIMATORS = ("eso_predictor", "eso", "kalman")
HORIZONTAL = np.array([True, True, False])
EFFECTIVENESS_RANGE = (0.5, 2.0)  # κ beyond this is a broken vehicle, not a model error


@dataclass(frozen=True)
class ControllerParams:
    """Everything the core needs; per-axis arrays broadcast to (vehicles, 3).

    Per-axis entries are (north, east, down): the horizontal pair uses the
    paper's gains, down the altitude channel's. A tuning sweep passes
    (vehicles, 3) arrays to fly a different candidate on every vehicle.
    """

    step_s: float
    gravity_m_s2: float
    mass_kg: float
    thrust_curve: ThrustCurve
    law: str
    estimator: str
    td_r0_m_s2: np.ndarray
    eso: EsoGains
    horizon_steps: np.ndarray
    kp: np.ndarray
    kv: np.ndarray
    alpha_p: np.ndarray
    delta_m: np.ndarray
    accel_feedforward: np.ndarray
    adrc_kp: np.ndarray
    adrc_kd: np.ndarray
    adrc_alpha_p: np.ndarray
    adrc_alpha_d: np.ndarray
    adrc_delta_m: np.ndarray
    pp_kcp: np.ndarray
    pp_kcd: np.ndarray
    dob_bound_m_s2: np.ndarray
    kalman: KalmanNoise
    attitude_a1: float
    attitude_a2: float
    attitude_delay_steps: int
    thrust_delay_steps: int
    tilt_max_rad: float
    thrust_min: float
    thrust_max: float
    use_measured_attitude: bool
    estimate_thrust_effectiveness: bool
    # the linear thrust map's hover thrust (ThrustModel); None: Eq. 32
    linear_hover_thrust: float | None = None
    # a known linear drag, per unit mass (1/s): a = … − d·v; 0 in the paper's model (Eq. 2)
    drag_per_s: float = 0.0
    # the Kalman filter runs beside another estimator, for its telemetry (the study's
    # comparison of estimates); the daemon does not log it: off there, ~10 % of a tick
    kalman_alongside: bool = True

    def __post_init__(self) -> None:
        if self.law not in LAWS:
            raise ValueError(f"law must be one of {LAWS}, got {self.law!r}")
        if self.estimator not in ESTIMATORS:
            raise ValueError(f"estimator must be one of {ESTIMATORS}, got {self.estimator!r}")
        if self.thrust_delay_steps < 1:
            raise ValueError(
                f"thrust delay must be >= 1 step (the command acts after it is sent), "
                f"got {self.thrust_delay_steps}"
            )
        if np.any(np.asarray(self.horizon_steps) < 1):
            raise ValueError(f"predictor horizons must be >= 1 step, got {self.horizon_steps}")

    @cached_property
    def thrust_model(self) -> ThrustModel:
        return ThrustModel(
            self.mass_kg, self.gravity_m_s2, self.thrust_curve, self.linear_hover_thrust
        )

    @cached_property
    def history_length(self) -> int:
        return max(self.attitude_delay_steps + 1, self.thrust_delay_steps) + 1

    @cached_property
    def max_horizon_steps(self) -> int:
        return int(np.max(self.horizon_steps))

    @cached_property
    def specific_thrust_range_m_s2(self) -> tuple[float, float]:
        """(min, max) of U1/m reachable inside the configured MAVLink thrust range."""
        low, high = self.thrust_model.specific_thrust(np.array([self.thrust_min, self.thrust_max]))
        return float(low), float(high)

    @cached_property
    def effective_horizon_steps(self) -> np.ndarray:
        """Per-axis horizon actually used: the plain ESO and the Kalman filter do not predict."""
        horizon = np.asarray(self.horizon_steps)
        if self.estimator == "eso_predictor":
            return horizon
        return np.where(HORIZONTAL, 1, horizon)


@dataclass(frozen=True)
class ControllerState:
    """Per-vehicle controller state. ``history[:, j]`` is the command of tick k−1−j:
    columns roll, pitch, yaw (rad), specific thrust U1/m (m/s²) (``HISTORY_COLUMNS``).
    ``attitude_rad`` (N, 3) is the modelled roll, pitch, yaw acting now;
    ``thrust_effectiveness`` (N,) the κ of the last tick (``thrust_effectiveness``)."""

    td_position_m: np.ndarray
    td_velocity_m_s: np.ndarray
    z1: np.ndarray
    z2: np.ndarray
    z3: np.ndarray
    attitude_rad: np.ndarray
    history: np.ndarray
    actuator_accel_m_s2: np.ndarray
    kalman: KalmanState
    dob_integral_m_s: np.ndarray
    dob_initial_velocity_m_s: np.ndarray
    elapsed_s: np.ndarray
    thrust_effectiveness: np.ndarray


@dataclass(frozen=True)
class Measurement:
    """One tick's inputs from the vehicle.

    ``position_ned_m`` (N, 3); ``fresh`` (N,) is False when no new sample arrived
    since the last tick; ``attitude_rad`` (N, 3) roll, pitch, yaw as measured
    (used only with ``use_measured_attitude``): a row of NaN is a vehicle whose
    measured attitude is too old to use — the model's attitude carries on.
    """

    position_ned_m: np.ndarray
    fresh: np.ndarray
    attitude_rad: np.ndarray | None = None


@dataclass(frozen=True)
class Reference:
    """The reference: position (N, 3) in local NED m and heading (N,) in rad.

    Raw by default: the core's TD shapes it axis by axis. With ``velocity_ned_m_s``
    (and optionally ``accel_ned_m_s2``) it is taken as already shaped — by
    ``madrc_offboard.reference``, which shapes straight pieces along their path — and
    the core's TD just follows it, so that a later raw reference starts bumplessly.
    """

    position_ned_m: np.ndarray
    yaw_rad: np.ndarray
    velocity_ned_m_s: np.ndarray | None = None
    accel_ned_m_s2: np.ndarray | None = None


@dataclass(frozen=True)
class Excitation:
    """Offsets added to the loop's own command (identification flight, issue 8), per
    vehicle (N,): body roll and pitch in rad, specific thrust U1/m in m/s² (the model's,
    as the command history holds it).

    They are added inside the core, before the limits and the histories, so that the
    ESO and the predictor (Eqs. 8, 13, 15) roll out the command the vehicle really got:
    an offset sent behind their back is a model error to them, which z3 learns and the
    loop fights with the ESO's lag.
    """

    roll_rad: np.ndarray
    pitch_rad: np.ndarray
    specific_thrust_m_s2: np.ndarray


@dataclass(frozen=True)
class Command:
    """What goes into SET_ATTITUDE_TARGET, per vehicle (N,)."""

    roll_rad: np.ndarray
    pitch_rad: np.ndarray
    yaw_rad: np.ndarray
    thrust: np.ndarray
    quaternion: np.ndarray
    specific_thrust_m_s2: np.ndarray


@dataclass(frozen=True)
class Telemetry:
    """Internals worth logging, per vehicle and axis (N, 3)."""

    td_position_m: np.ndarray
    td_velocity_m_s: np.ndarray
    td_accel_m_s2: np.ndarray
    eso_position_m: np.ndarray
    eso_velocity_m_s: np.ndarray
    disturbance_m_s2: np.ndarray
    predicted_position_m: np.ndarray
    predicted_velocity_m_s: np.ndarray
    kalman_velocity_m_s: np.ndarray
    velocity_target_m_s: np.ndarray
    law_accel_m_s2: np.ndarray
    commanded_accel_m_s2: np.ndarray


def initial_state(
    params: ControllerParams,
    position_ned_m: np.ndarray,
    velocity_ned_m_s: np.ndarray | None = None,
    specific_thrust_m_s2: np.ndarray | float | None = None,
    yaw_rad: np.ndarray | float = 0.0,
) -> ControllerState:
    """A state at rest on the given position (N, 3), level, at heading ``yaw_rad`` and
    the given thrust.

    The specific thrust defaults to hover (g); the histories are filled with it (and
    the heading) so that the first predictions are consistent with a vehicle already
    in the air.
    """
    position = np.array(position_ned_m, dtype=float, ndmin=2)
    vehicles = position.shape[0]
    velocity = (
        np.zeros_like(position)
        if velocity_ned_m_s is None
        else np.array(velocity_ned_m_s, dtype=float, ndmin=2)
    )
    thrust = params.gravity_m_s2 if specific_thrust_m_s2 is None else specific_thrust_m_s2
    history = np.zeros((vehicles, params.history_length, len(HISTORY_COLUMNS)))
    history[:, :, 2] = np.asarray(yaw_rad, dtype=float)[..., None] if np.ndim(yaw_rad) else yaw_rad
    history[:, :, 3] = np.asarray(thrust, dtype=float)[..., None] if np.ndim(thrust) else thrust
    attitude = np.zeros((vehicles, 3))
    attitude[:, 2] = yaw_rad
    zeros = np.zeros_like(position)
    return ControllerState(
        td_position_m=position.copy(),
        td_velocity_m_s=velocity.copy(),
        z1=position.copy(),
        z2=velocity.copy(),
        z3=zeros.copy(),
        attitude_rad=attitude,
        history=history,
        actuator_accel_m_s2=zeros.copy(),
        kalman=kalman_initial(position, velocity, params.kalman),
        dob_integral_m_s=zeros.copy(),
        dob_initial_velocity_m_s=velocity.copy(),
        elapsed_s=np.zeros(vehicles),
        thrust_effectiveness=np.ones(vehicles),
    )


def thrust_effectiveness(
    params: ControllerParams,
    z3: np.ndarray,
    attitude_rad: np.ndarray,
    specific_thrust_m_s2: np.ndarray,
) -> np.ndarray:
    """κ = actual / modelled specific thrust (N,), from the altitude ESO's disturbance.

    With a wrong mass or thrust map the altitude channel's z3 settles on the
    thrust's shortfall, z3_D = (1 − κ)·(U1/m)·cφcθ (Eq. 10 on the down axis). The
    horizontal channels' b = U1/m (Eq. 10) is then wrong by the same κ — 20 % with
    a 20 % mass error — which the paper's b ignores. PX4's hover-thrust estimator
    makes the same use of the same fact. Off (κ = 1) unless configured.
    """
    if not params.estimate_thrust_effectiveness:
        return np.ones(z3.shape[0])
    vertical = specific_thrust_m_s2 * np.cos(attitude_rad[:, 0]) * np.cos(attitude_rad[:, 1])
    return clip(1.0 - z3[:, 2] / np.maximum(vertical, 1e-6), *EFFECTIVENESS_RANGE)


def record_sent(
    state: ControllerState,
    roll_rad: np.ndarray,
    pitch_rad: np.ndarray,
    yaw_rad: np.ndarray,
    specific_thrust_m_s2: np.ndarray,
) -> ControllerState:
    """Replace the newest remembered command by the one that was really sent.

    When the shell overrides the core — a spool-up before lift-off, a level hold on a
    stale position — the predictor must still roll out what the vehicle got.
    """
    history = state.history.copy()
    history[:, 0] = np.stack((roll_rad, pitch_rad, yaw_rad, specific_thrust_m_s2), axis=-1)
    return replace(state, history=history)


def reseed(
    params: ControllerParams,
    state: ControllerState,
    position_ned_m: np.ndarray,
    velocity_ned_m_s: np.ndarray,
) -> ControllerState:
    """The observers restarted on a measured state (N, 3) after a gap in the positions.

    Over the gap the ESO (Eq. 13) only predicts; the first sample after it would come
    in as one large innovation, which fal's gains drive into z3 — a false disturbance
    of 1 m/s² after a 1.2 s gap mid-ramp, and the tilt saturated rejecting it. The
    position and velocity are taken as measured instead; z3, learnt before the gap,
    is kept. The Kalman filter starts again on the same state.
    """
    position = np.asarray(position_ned_m, dtype=float)
    velocity = np.asarray(velocity_ned_m_s, dtype=float)
    return replace(
        state,
        z1=position.copy(),
        z2=velocity.copy(),
        kalman=kalman_initial(position, velocity, params.kalman),
    )


def with_hover_thrust(
    params: ControllerParams, state: ControllerState, hover_thrust_mavlink: np.ndarray
) -> ControllerState:
    """The state of a vehicle known to hover at MAVLink thrust ``hover_thrust_mavlink``
    (N,): the altitude ESO's z3 (Eq. 13) seeded with the shortfall that thrust implies.

    Level at hover the down axis reads 0 = g − U1/m + z3_D, so z3_D = U1/m − g with
    U1/m the map's (Eq. 32 inverted) specific thrust at that command. Started from
    zero instead, z3 has to learn it in the air: on PX4's SIH (MPC_THR_HOVER 0.5
    against the map's 0.42: z3_D = 3.07 m/s² by Eq. 32) the take-off climbed 33–49 cm
    past its target.
    The thrust effectiveness κ follows (``thrust_effectiveness``).
    """
    specific = params.thrust_model.specific_thrust(np.asarray(hover_thrust_mavlink, dtype=float))
    z3 = state.z3.copy()
    z3[:, 2] = specific - params.gravity_m_s2
    history = state.history.copy()
    history[:, :, 3] = specific[:, None]  # it has been holding itself up at that thrust
    effectiveness = thrust_effectiveness(params, z3, state.attitude_rad, specific)
    return replace(state, z3=z3, history=history, thrust_effectiveness=effectiveness)


# Horizontal gains of the conservative hold (``conservative``): kp (m/s)/m^αp, kv 1/s,
# TD r0 m/s². Measured on the unit ramp (study.simulate, seed 1) with the default model
# (T 0.08 s, τ 0.12 s) flying vehicles it does not know: at T 0.15 s, τ 0.20 s, mass ×1.3,
# drag 0.3 /s the default limit-cycles (tilt std 17.9°, overshoot 17.8 cm, never
# settles) where these settle in 3.9 s (overshoot 4.1 cm, tilt std 0.45°); at T 0.20 s,
# τ 0.25 s, ×1.3, 0.4 /s in 4.3 s (11.9 cm); at T 0.05 s, τ 0.06 s, ×0.7 in 2.1 s; on the
# paper's vehicle in 2.3 s (the default: 1.5 s).
CONSERVATIVE_KP = 1.0
CONSERVATIVE_KV = 3.0
CONSERVATIVE_R0_M_S2 = 1.0


def conservative(params: ControllerParams) -> ControllerParams:
    """The same controller with its horizontal cascade (Eq. 29) and TD (Eq. 26) slowed to
    gains that stay damped on vehicles far slower or more delayed than the model: what the
    oscillation guard holds and lands with, and what the identification flight flies on.
    Gains already lower than these are kept; the altitude channel is unchanged."""

    def capped(values: np.ndarray, cap: float) -> np.ndarray:
        shape = np.broadcast_shapes(np.shape(values), (3,))
        values = np.array(np.broadcast_to(values, shape), dtype=float)
        values[..., HORIZONTAL] = np.minimum(values[..., HORIZONTAL], cap)
        return values

    return replace(
        params,
        kp=capped(params.kp, CONSERVATIVE_KP),
        kv=capped(params.kv, CONSERVATIVE_KV),
        td_r0_m_s2=capped(params.td_r0_m_s2, CONSERVATIVE_R0_M_S2),
    )


def hover_thrust(params: ControllerParams, state: ControllerState | None) -> np.ndarray:
    """MAVLink thrust (N,) that holds the vehicle level, as the controller now believes:
    the thrust map at the κ of the last tick (1 before the first: one vehicle)."""
    effectiveness = np.ones(1) if state is None else state.thrust_effectiveness
    return params.thrust_model.hover_thrust(effectiveness)


def _actuator_model(
    attitude_rad: np.ndarray,
    specific_thrust_m_s2: np.ndarray,
    effectiveness: np.ndarray,
    gravity_m_s2: float,
) -> np.ndarray:
    """The actuator acceleration (..., N, 3) the ESO and the predictor assume, from the
    modelled roll, pitch and yaw (..., N, 3) acting.

    Horizontal axes use the effective thrust κ·U1/m; the down axis keeps the
    modelled one, so that its z3 goes on measuring the shortfall.
    """
    modelled = actuator_acceleration(
        attitude_rad[..., 0],
        attitude_rad[..., 1],
        attitude_rad[..., 2],
        specific_thrust_m_s2,
        gravity_m_s2,
    )
    modelled[..., :2] *= effectiveness[..., None]
    return modelled


def _excited(
    params: ControllerParams,
    excitation: Excitation,
    roll_rad: np.ndarray,
    pitch_rad: np.ndarray,
    yaw_rad: np.ndarray,
    specific_thrust_m_s2: np.ndarray,
    effectiveness: np.ndarray,
    commanded_accel_m_s2: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The command with the excitation's offsets added, under the same limits as the
    loop's own (``invert_acceleration``): the tilt acos(cφ·cθ) scaled back into
    limits.tilt_max, the specific thrust into the MAVLink thrust range. Returns roll,
    pitch (rad), specific thrust (m/s²) and the acceleration commanded on the model
    (Eq. 5's forward map, DESIGN.md's NED equations) for the DOB."""
    roll = roll_rad + excitation.roll_rad
    pitch = pitch_rad + excitation.pitch_rad
    # Scaled back along its own direction by the s that solves cos(sφ)·cos(sθ) = cos(tilt_max):
    # Newton from the linear guess tilt_max/tilt (acos(cφ·cθ) is not linear in s), to
    # rounding in three steps. A tolerance: the loop's own command may sit on the limit.
    tilt = tilt_rad(roll, pitch)
    over = tilt > params.tilt_max_rad + 1e-12
    scale = params.tilt_max_rad / np.maximum(tilt, 1e-12)
    for _ in range(3):
        residual = np.cos(scale * roll) * np.cos(scale * pitch) - math.cos(params.tilt_max_rad)
        slope = -roll * np.sin(scale * roll) * np.cos(scale * pitch) - pitch * np.cos(
            scale * roll
        ) * np.sin(scale * pitch)
        scale = scale - residual / np.where(np.abs(slope) > 1e-12, slope, -1.0)
    roll = np.where(over, roll * scale, roll)
    pitch = np.where(over, pitch * scale, pitch)
    low, high = params.specific_thrust_range_m_s2
    thrust = np.clip(specific_thrust_m_s2 + excitation.specific_thrust_m_s2, low, high)
    moved = (roll != roll_rad) | (pitch != pitch_rad) | (thrust != specific_thrust_m_s2)
    accel = actuator_acceleration(roll, pitch, yaw_rad, effectiveness * thrust, params.gravity_m_s2)
    return roll, pitch, thrust, np.where(moved[:, None], accel, commanded_accel_m_s2)


def step(
    params: ControllerParams,
    state: ControllerState,
    reference: Reference,
    measurement: Measurement,
    excitation: Excitation | None = None,
) -> tuple[ControllerState, Command, Telemetry]:
    """One control tick for N vehicles. See the module docstring for the order.

    ``excitation``, when given, is added to the limited command (``Excitation``); zero
    offsets give the same tick, bit for bit, as none."""
    h = params.step_s
    g = params.gravity_m_s2
    yaw = reference.yaw_rad
    history = state.history
    n_l = params.attitude_delay_steps
    n_u = params.thrust_delay_steps

    # 1. Actuators acting now (Eq. 7 and U1(k) = U1*(k − N_U)).
    delayed_attitude_cmd = history[:, n_l, :3]
    attitude = attitude_model_step(
        state.attitude_rad, delayed_attitude_cmd, params.attitude_a1, params.attitude_a2
    )
    if params.use_measured_attitude and measurement.attitude_rad is not None:
        measured = measurement.attitude_rad
        usable = measurement.fresh[:, None] & np.all(np.isfinite(measured), axis=1)[:, None]
        attitude = np.where(usable, measured, attitude)
    roll_out_steps = params.max_horizon_steps - 1
    attitudes, thrusts = predicted_inputs(
        history, attitude, params.attitude_a1, params.attitude_a2, n_l, n_u, roll_out_steps
    )
    effectiveness = thrust_effectiveness(params, state.z3, attitude, thrusts[0])
    accels = _actuator_model(attitudes, thrusts, effectiveness, g)
    # A known linear drag (m/s² per m/s) is the model's, not z3's: held at the velocity
    # estimate over the short horizon, as z3 is. Left to z3, a drag that changes with the
    # speed (PX4's SIH: 1 /s) is followed with the ESO's lag: the ramp overshot by 10 cm.
    drag = params.drag_per_s * state.z2
    accels = accels - drag
    accel_now = accels[0]

    # 2. ESO (Eq. 13) → z(k+1).
    fresh = measurement.fresh[:, None]
    z1, z2, z3 = eso_step(
        state.z1, state.z2, state.z3, measurement.position_ned_m, fresh, accel_now, params.eso, h
    )

    # 3. Predictor (Eqs. 8, 15) over the commands already sent.
    predicted_position, predicted_velocity = rollout(
        z1, z2, z3, accels[1:], params.effective_horizon_steps, h
    )

    if params.estimator == "kalman" or params.kalman_alongside:
        kalman = kalman_step(
            state.kalman,
            measurement.position_ned_m,
            measurement.fresh,
            state.actuator_accel_m_s2,
            params.kalman,
            h,
        )
    else:
        kalman = state.kalman
    if params.estimator == "kalman":
        position_estimate = np.where(HORIZONTAL, kalman.position_m, predicted_position)
        velocity_estimate = np.where(HORIZONTAL, kalman.velocity_m_s, predicted_velocity)
        disturbance = np.where(HORIZONTAL, 0.0, z3)
    else:
        position_estimate = predicted_position
        velocity_estimate = predicted_velocity
        disturbance = z3

    # 4. TD (Eqs. 25–26), unless the reference comes shaped already.
    if reference.velocity_ned_m_s is None:
        td_position, td_velocity, td_accel = td_step(
            state.td_position_m,
            state.td_velocity_m_s,
            reference.position_ned_m,
            params.td_r0_m_s2,
            h,
        )
    else:
        td_position = reference.position_ned_m
        td_velocity = reference.velocity_ned_m_s
        td_accel = (
            np.zeros_like(td_position)
            if reference.accel_ned_m_s2 is None
            else reference.accel_ned_m_s2
        )

    # 5. Laws. The vertical channel is always the MADRC cascade.
    velocity_target, law_accel = madrc_law(
        td_position,
        td_velocity,
        td_accel,
        position_estimate,
        velocity_estimate,
        params.kp,
        params.kv,
        params.alpha_p,
        params.delta_m,
        params.accel_feedforward,
    )
    if params.law == "adrc":
        horizontal_accel = adrc_law(
            td_position,
            td_velocity,
            position_estimate,
            velocity_estimate,
            params.adrc_kp,
            params.adrc_kd,
            params.adrc_alpha_p,
            params.adrc_alpha_d,
            params.adrc_delta_m,
        )
        law_accel = np.where(HORIZONTAL, horizontal_accel, law_accel)
        velocity_target = np.where(HORIZONTAL, td_velocity, velocity_target)
    elif params.law in ("pp", "dob_pp"):
        pp_velocity, pp_accel = pp_law(
            reference.position_ned_m,
            position_estimate,
            velocity_estimate,
            params.pp_kcp,
            params.pp_kcd,
        )
        law_accel = np.where(HORIZONTAL, pp_accel, law_accel)
        velocity_target = np.where(HORIZONTAL, pp_velocity, velocity_target)
        if params.law == "dob_pp":
            w_hat = dob_estimate(
                velocity_estimate,
                state.dob_initial_velocity_m_s,
                state.dob_integral_m_s,
                state.elapsed_s,
                params.dob_bound_m_s2,
            )
            disturbance = np.where(HORIZONTAL, w_hat, disturbance)
        else:
            disturbance = np.where(HORIZONTAL, 0.0, disturbance)

    # 6. Eq. 30 and the limited inversion (Eq. 5), then Eq. 32.
    # the drag at the predicted velocity is cancelled as the disturbance is (Eq. 30)
    desired = compensate_disturbance(law_accel, disturbance) + params.drag_per_s * (
        velocity_estimate
    )
    if params.estimate_thrust_effectiveness:
        # The altitude disturbance is read as the thrust's shortfall: the vertical
        # demand stays physical and the thrust is scaled instead (below).
        desired[:, 2] = law_accel[:, 2]
    thrust_low, thrust_high = params.specific_thrust_range_m_s2
    roll, pitch, physical_thrust, commanded_accel = invert_acceleration(
        desired,
        yaw,
        g,
        params.tilt_max_rad,
        effectiveness * thrust_low,
        effectiveness * thrust_high,
    )
    specific_thrust = physical_thrust / effectiveness
    if excitation is not None:
        roll, pitch, specific_thrust, commanded_accel = _excited(
            params,
            excitation,
            roll,
            pitch,
            yaw,
            specific_thrust,
            effectiveness,
            commanded_accel,
        )
    thrust = clip(
        params.thrust_model.mavlink_thrust(specific_thrust), params.thrust_min, params.thrust_max
    )

    # 7. Remember what was sent, with the heading it was sent at.
    new_history = np.empty_like(history)
    new_history[:, 0] = columns(roll, pitch, yaw, specific_thrust)
    new_history[:, 1:] = history[:, :-1]
    new_state = ControllerState(
        td_position_m=td_position,
        td_velocity_m_s=td_velocity,
        z1=z1,
        z2=z2,
        z3=z3,
        attitude_rad=attitude,
        history=new_history,
        actuator_accel_m_s2=accel_now,
        kalman=kalman,
        dob_integral_m_s=state.dob_integral_m_s + h * commanded_accel,
        dob_initial_velocity_m_s=state.dob_initial_velocity_m_s,
        elapsed_s=state.elapsed_s + h,
        thrust_effectiveness=effectiveness,
    )
    command = Command(
        roll_rad=roll,
        pitch_rad=pitch,
        yaw_rad=yaw,
        thrust=thrust,
        quaternion=quaternion_from_euler(roll, pitch, yaw),
        specific_thrust_m_s2=specific_thrust,
    )
    telemetry = Telemetry(
        td_position_m=td_position,
        td_velocity_m_s=td_velocity,
        td_accel_m_s2=td_accel,
        eso_position_m=z1,
        eso_velocity_m_s=z2,
        disturbance_m_s2=disturbance,
        predicted_position_m=predicted_position,
        predicted_velocity_m_s=predicted_velocity,
        kalman_velocity_m_s=kalman.velocity_m_s,
        velocity_target_m_s=velocity_target,
        law_accel_m_s2=law_accel,
        commanded_accel_m_s2=commanded_accel,
    )
    return new_state, command, telemetry


# --- one step for many vehicles (issue 9) -------------------------------------------------
#
# The daemon holds one ControllerState per vehicle (N = 1), so that a vehicle's flight is
# its own; a worker serving many steps them together: ``stack`` the inputs along the
# vehicle axis, one ``step``, then ``take`` each vehicle's rows back. Any of these
# dataclasses (state, reference, measurement, excitation, command, telemetry) works.
# The worker's shell keeps the states stacked between its batches instead
# (``madrc_offboard.bank``: each vehicle's state a ``take`` view of its row, rewritten
# in place after each step); the references and measurements it still stacks.


def stack(items: list):
    """The per-vehicle dataclasses ``items`` (each N = 1, or more) joined along the
    vehicle axis: arrays concatenated, nested dataclasses stacked field by field;
    a field that is None in every item stays None."""
    first = items[0]
    values = {}
    for name in _field_names(type(first)):
        head = getattr(first, name)
        if head is None:
            values[name] = None
        elif type(head) is np.ndarray:
            values[name] = np.concatenate([getattr(item, name) for item in items])
        else:
            values[name] = stack([getattr(item, name) for item in items])
    return _made(type(first), values)


def take(batch, index: int):
    """Vehicle ``index`` of a stacked dataclass, as an N = 1 one (views, not copies:
    ``step`` never writes into its arrays)."""
    values = {}
    for name in _field_names(type(batch)):
        value = getattr(batch, name)
        if value is None:
            values[name] = None
        elif type(value) is np.ndarray:
            values[name] = value[index : index + 1]
        else:
            values[name] = take(value, index)
    return _made(type(batch), values)


def sent_and_logged(command: Command, telemetry: Telemetry) -> list[list[float]]:
    """Each vehicle's command and estimates as Python floats, for all N in one numpy
    call — what the daemon sends and logs each tick, read per vehicle from a list:
    roll, pitch, yaw (rad), thrust (MAVLink), q = [w, x, y, z] (8), then the TD's,
    the ESO's and the predictor's position (m) and velocity (m/s) and the disturbance
    (m/s²) (21). Sliced vehicle by vehicle and converted float by float, the same
    cost 15-20 µs a vehicle a tick."""
    return np.concatenate(
        (
            command.roll_rad[:, None],
            command.pitch_rad[:, None],
            command.yaw_rad[:, None],
            command.thrust[:, None],
            command.quaternion,
            telemetry.td_position_m,
            telemetry.td_velocity_m_s,
            telemetry.eso_position_m,
            telemetry.eso_velocity_m_s,
            telemetry.predicted_position_m,
            telemetry.predicted_velocity_m_s,
            telemetry.disturbance_m_s2,
        ),
        axis=1,
    ).tolist()


_FIELD_NAMES: dict[type, tuple[str, ...]] = {}


def _field_names(cls: type) -> tuple[str, ...]:
    names = _FIELD_NAMES.get(cls)
    if names is None:
        names = _FIELD_NAMES[cls] = tuple(cls.__dataclass_fields__)
    return names


def _made(cls: type, values: dict):
    """``cls(**values)`` without its frozen __init__'s per-field setattr: ``stack`` and
    ``take`` make a dozen of these per vehicle per tick, from fields it already has."""
    made = object.__new__(cls)
    made.__dict__.update(values)
    return made


def no_excitation(vehicles: int) -> Excitation:
    """Zero offsets: a vehicle of a batch whose others are being excited."""
    zeros = np.zeros(vehicles)
    return Excitation(zeros, zeros, zeros)
