"""The core's tick for one vehicle, on Python floats (issue 9: answer the sample).

``core.step`` is written once, on numpy arrays, for any number of vehicles; for one
vehicle numpy's per-call overhead is the whole cost. Measured in the daemon (one
vehicle, real time, ``benchmarks/bench_latency.py``) that step took 0.41 ms of the
0.92 ms from datagram to sendto — twice its 0.20 ms in a warm loop, because between
two ticks the process sleeps and numpy's dispatch code leaves the caches. This module
is the same tick on floats, for the daemon's configuration: the MADRC law (Eqs.
28–29) on the ESO with or without its predictor (Eqs. 7–8, 13, 15), a shaped
reference, no excitation, no Kalman filter beside it. Anything else — and a state or
an input that is not finite — goes to ``core.step``, which stays the reference: the
test suite holds the two equal tick by tick (``tests/test_one.py``).

Each function mirrors the one of ``core``'s modules named in its docstring, in the
same order of operations, so that the two agree to rounding (the yaw unwrapping and
the predictor's roll-out are done step by step here, which ``predicted_inputs``
shows to be the same branch).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .core import EFFECTIVENESS_RANGE, ControllerState
from .thrust_map import ROTOR_COMMAND_MAX

TWO_PI = 2.0 * math.pi


@dataclass(frozen=True)
class Gains:
    """A parameter set's per-axis gains as tuples of three floats (north, east, down)."""

    beta1: tuple
    beta2: tuple
    beta3: tuple
    alpha1: tuple
    alpha2: tuple
    eso_delta: tuple
    horizon: tuple
    kp: tuple
    kv: tuple
    alpha_p: tuple
    delta_m: tuple
    feedforward: tuple
    eso_slope1: tuple  # δ^(α−1): fal's linear branch's gain (Eq. 12), per axis
    eso_slope2: tuple
    law_slope: tuple


_GAINS: dict[int, tuple[object, Gains | None]] = {}  # by id: the arrays make params unhashable
_GAINS_KEPT = 64  # parameter sets are made once per vehicle base and guard (vehicle.py)


def gains(params) -> Gains | None:
    """``params``' gains for this module, or None when its tick is not one this module
    serves (another law or estimator, the Kalman filter beside, per-vehicle gains)."""
    cached = _GAINS.get(id(params))
    if cached is not None and cached[0] is params:
        return cached[1]
    found = _gains(params)
    if len(_GAINS) >= _GAINS_KEPT:
        _GAINS.clear()
    _GAINS[id(params)] = (params, found)
    return found


def _gains(params) -> Gains | None:
    if params.law != "madrc" or params.estimator == "kalman" or params.kalman_alongside:
        return None

    def axes(values):
        array = np.asarray(values, dtype=float)
        if array.shape not in ((), (3,)):
            return None
        return tuple(np.broadcast_to(array, (3,)).tolist())

    eso = params.eso
    named = {
        "beta1": axes(eso.beta1),
        "beta2": axes(eso.beta2),
        "beta3": axes(eso.beta3),
        "alpha1": axes(eso.alpha1),
        "alpha2": axes(eso.alpha2),
        "eso_delta": axes(eso.delta_m),
        "horizon": axes(params.effective_horizon_steps),
        "kp": axes(params.kp),
        "kv": axes(params.kv),
        "alpha_p": axes(params.alpha_p),
        "delta_m": axes(params.delta_m),
        "feedforward": axes(params.accel_feedforward),
    }
    if any(value is None for value in named.values()):
        return None
    named["horizon"] = tuple(int(h) for h in named["horizon"])

    def slope(deltas, alphas):  # δ^(α−1) per axis
        return tuple(float(np.power(d, a - 1.0)) for d, a in zip(deltas, alphas, strict=True))

    slopes = {
        "eso_slope1": slope(named["eso_delta"], named["alpha1"]),
        "eso_slope2": slope(named["eso_delta"], named["alpha2"]),
        "law_slope": slope(named["delta_m"], named["alpha_p"]),
    }
    return Gains(**named, **slopes)


def _fal(error: float, alpha: float, delta: float, slope: float) -> float:
    """fal.fal (Eq. 12) of one number; ``slope`` is δ^(α−1), its linear branch's gain."""
    if abs(error) <= delta:
        return error * slope
    return math.copysign(abs(error) ** alpha, error)


def _unwrap(command_yaw: float, yaw: float) -> float:
    """A yaw command the short way round from ``yaw`` (predictor.attitude_model_step)."""
    return yaw + (command_yaw - yaw + math.pi) % TWO_PI - math.pi


def step(params, gains_: Gains, state, reference, measurement):
    """``core.step`` for one vehicle (N = 1), or None where it must take the tick
    (a raw reference, an input or a result that is not finite): (the next
    ``ControllerState``, the floats ``core.sent_and_logged`` gives for it)."""
    if reference.velocity_ned_m_s is None:
        return None
    h = params.step_s
    g = params.gravity_m_s2
    a1, a2 = params.attitude_a1, params.attitude_a2
    n_l, n_u = params.attitude_delay_steps, params.thrust_delay_steps
    history = state.history[0].tolist()
    yaw = float(reference.yaw_rad[0])

    # 1. Eq. 7: the attitude acting now, from the command of tick k − N_L.
    roll0, pitch0, yaw0 = state.attitude_rad[0].tolist()
    command = history[n_l]
    attitude = [
        a1 * roll0 + a2 * command[0],
        a1 * pitch0 + a2 * command[1],
        a1 * yaw0 + a2 * _unwrap(command[2], yaw0),
    ]
    if params.use_measured_attitude and measurement.attitude_rad is not None:
        measured = measurement.attitude_rad[0].tolist()
        if bool(measurement.fresh[0]) and all(map(math.isfinite, measured)):
            attitude = measured
    z1, z2, z3 = state.z1[0].tolist(), state.z2[0].tolist(), state.z3[0].tolist()
    thrust_now = history[max(n_u - 1, 0)][3]
    if params.estimate_thrust_effectiveness:  # core.thrust_effectiveness
        vertical = thrust_now * math.cos(attitude[0]) * math.cos(attitude[1])
        effectiveness = 1.0 - z3[2] / max(vertical, 1e-6)
        effectiveness = min(max(effectiveness, EFFECTIVENESS_RANGE[0]), EFFECTIVENESS_RANGE[1])
    else:
        effectiveness = 1.0
    drag = params.drag_per_s
    # Eq. 8 over the horizon (predictor.predicted_inputs), step by step, and each
    # attitude's acceleration (core._actuator_model, attitude.actuator_acceleration:
    # horizontal axes at κ·U1/m, less the known drag), in one loop: as two lists and 8
    # calls the tick took 71 µs, 64 µs so (best of 7, alternated in one process)
    drag_n, drag_e, drag_d = drag * z2[0], drag * z2[1], drag * z2[2]
    accel_n, accel_e, accel_d = [], [], []
    roll_i, pitch_i, yaw_i = attitude
    for i in range(params.max_horizon_steps):
        if i:
            sent = history[max(n_l - i, 0)]
            roll_i = a1 * roll_i + a2 * sent[0]
            pitch_i = a1 * pitch_i + a2 * sent[1]
            yaw_i = a1 * yaw_i + a2 * _unwrap(sent[2], yaw_i)
        specific_i = history[max(n_u - 1 - i, 0)][3]
        cr, sr = math.cos(roll_i), math.sin(roll_i)
        cp, sp = math.cos(pitch_i), math.sin(pitch_i)
        cy, sy = math.cos(yaw_i), math.sin(yaw_i)
        accel_n.append(-specific_i * (cr * sp * cy + sr * sy) * effectiveness - drag_n)
        accel_e.append(-specific_i * (cr * sp * sy - sr * cy) * effectiveness - drag_e)
        accel_d.append(g - specific_i * cr * cp - drag_d)
    accels = (accel_n, accel_e, accel_d)
    accel_now = (accel_n[0], accel_e[0], accel_d[0])

    # 2. Eq. 13: the ESO's step with the sample (none: the model alone).
    position = measurement.position_ned_m[0].tolist()
    fresh = bool(measurement.fresh[0])
    new_z1, new_z2, new_z3 = [], [], []
    for axis in range(3):
        error = z1[axis] - position[axis] if fresh else 0.0
        fe1 = _fal(error, gains_.alpha1[axis], gains_.eso_delta[axis], gains_.eso_slope1[axis])
        fe2 = _fal(error, gains_.alpha2[axis], gains_.eso_delta[axis], gains_.eso_slope2[axis])
        new_z1.append(z1[axis] + h * z2[axis] - gains_.beta1[axis] * error)
        new_z2.append(z2[axis] + h * (z3[axis] + accel_now[axis]) - gains_.beta2[axis] * fe1)
        new_z3.append(z3[axis] - gains_.beta3[axis] * fe2)

    # 3. Eq. 15: the corrected state rolled over the commands already sent
    # (predictor.rollout's running sums), read at each axis's horizon.
    predicted_position, predicted_velocity = [], []
    for axis in range(3):
        horizon = gains_.horizon[axis]
        velocity, position_sum, accel_sum = new_z2[axis], 0.0, 0.0
        velocity_i = velocity
        along = accels[axis]
        for i in range(1, horizon):
            position_sum += velocity_i
            accel_sum += along[i]
            velocity_i = velocity + h * (i * new_z3[axis] + accel_sum)
        predicted_position.append(new_z1[axis] + h * position_sum if horizon > 1 else new_z1[axis])
        predicted_velocity.append(velocity_i)

    # 4.–5. The shaped reference, and Eqs. 28–29 (nonlinear_pd.madrc_law).
    td_position = reference.position_ned_m[0].tolist()
    td_velocity = reference.velocity_ned_m_s[0].tolist()
    td_accel = (
        [0.0, 0.0, 0.0]
        if reference.accel_ned_m_s2 is None
        else reference.accel_ned_m_s2[0].tolist()
    )
    law_accel = []  # the velocity target v* is not logged: not kept
    for axis in range(3):
        target = td_velocity[axis] + gains_.kp[axis] * _fal(
            td_position[axis] - predicted_position[axis],
            gains_.alpha_p[axis],
            gains_.delta_m[axis],
            gains_.law_slope[axis],
        )
        law_accel.append(
            gains_.kv[axis] * (target - predicted_velocity[axis])
            + gains_.feedforward[axis] * td_accel[axis]
        )

    # 6. Eq. 30, then Eq. 5 limited (attitude.invert_acceleration), then Eq. 32.
    desired = [law_accel[i] - new_z3[i] + drag * predicted_velocity[i] for i in range(3)]
    if params.estimate_thrust_effectiveness:
        desired[2] = law_accel[2]
    low, high = params.specific_thrust_range_m_s2
    low, high = effectiveness * low, effectiveness * high
    cy, sy = math.cos(yaw), math.sin(yaw)
    a_z = min(max(g - desired[2], low), high)
    a_x = cy * desired[0] + sy * desired[1]
    a_y = -sy * desired[0] + cy * desired[1]
    horizontal = math.hypot(a_x, a_y)
    horizontal_max = min(
        a_z * math.tan(params.tilt_max_rad), math.sqrt(max(high**2 - a_z * a_z, 0.0))
    )
    if horizontal > horizontal_max:
        scale = horizontal_max / max(horizontal, 1e-12)
        a_x, a_y = a_x * scale, a_y * scale
    pitch = math.atan2(-a_x, a_z)
    roll = math.atan2(a_y, math.hypot(a_x, a_z))
    specific = math.sqrt(a_x * a_x + a_y * a_y + a_z * a_z) / effectiveness
    commanded = (cy * a_x - sy * a_y, sy * a_x + cy * a_y, g - a_z)
    thrust = min(max(_mavlink_thrust(params, specific), params.thrust_min), params.thrust_max)
    quaternion = _quaternion(roll, pitch, yaw)

    floats = [
        roll,
        pitch,
        yaw,
        thrust,
        *quaternion,
        *td_position,
        *td_velocity,
        *new_z1,
        *new_z2,
        *predicted_position,
        *predicted_velocity,
        *new_z3,
    ]
    if not all(map(math.isfinite, floats)):
        return None

    # 7. What was sent, with the heading it was sent at.
    new_history = np.array([[[roll, pitch, yaw, specific], *history[:-1]]])
    dob = state.dob_integral_m_s[0].tolist()
    new_state = ControllerState(
        td_position_m=reference.position_ned_m,
        td_velocity_m_s=reference.velocity_ned_m_s,
        z1=np.array([new_z1]),
        z2=np.array([new_z2]),
        z3=np.array([new_z3]),
        attitude_rad=np.array([attitude]),
        history=new_history,
        actuator_accel_m_s2=np.array([accel_now]),
        kalman=state.kalman,
        dob_integral_m_s=np.array([[dob[i] + h * commanded[i] for i in range(3)]]),
        dob_initial_velocity_m_s=state.dob_initial_velocity_m_s,
        elapsed_s=state.elapsed_s + h,
        thrust_effectiveness=np.array([effectiveness]),
    )
    return new_state, floats


def _mavlink_thrust(params, specific: float) -> float:
    """thrust_map.ThrustModel.mavlink_thrust (Eq. 32, then Tc/2; or the linear map)."""
    model = params.thrust_model
    if model.linear_hover_thrust is not None:
        return min(max(specific / model.gravity_m_s2 * model.linear_hover_thrust, 0.0), 1.0)
    curve = model.curve
    per_rotor = specific * model.mass_kg / curve.rotor_count
    radicand = curve.b_n * curve.b_n + 4.0 * curve.a_n * (per_rotor - curve.c_n)
    rotor_command = (-curve.b_n + math.sqrt(max(radicand, 0.0))) / (2.0 * curve.a_n)
    return min(max(rotor_command, 0.0), ROTOR_COMMAND_MAX) / ROTOR_COMMAND_MAX


def _quaternion(roll: float, pitch: float, yaw: float) -> tuple[float, float, float, float]:
    """attitude.quaternion_from_euler: ZYX Euler angles → [w, x, y, z]."""
    cr, sr = math.cos(0.5 * roll), math.sin(0.5 * roll)
    cp, sp = math.cos(0.5 * pitch), math.sin(0.5 * pitch)
    cy, sy = math.cos(0.5 * yaw), math.sin(0.5 * yaw)
    return (
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    )
