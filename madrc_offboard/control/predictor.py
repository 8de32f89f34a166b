"""Attitude-loop model and the ESO/predictor, Eqs. 6–9 and 15.

The attitude loop is identified as P(s) = e^(−τs)/(Ts + 1) (Eq. 6). Its
zero-order-hold discretisation at step h is Eq. 7:

    η(k+1) = a1·η(k) + a2·η*(k − N_L),   a1 = e^(−h/T), a2 = 1 − a1, N_L = τ/h

(the paper rounds a1 = e^(−0.25) = 0.7788 to 7/9 and a2 to 2/9; N_L = 6). The
thrust has a pure delay, U1(k + N_U) = U1*(k) (end of Section 2.2), which is the
same recursion with a1 = 0, a2 = 1 and delay N_U − 1.

Eq. 8 rolls Eq. 7 forward over the commands already sent; Eq. 15 rolls the
ESO's double integrator forward with the accelerations those attitudes produce,
so that the control law acts on the state the vehicle will have when the new
command starts to take effect. With N = N_L (Eq. 9) the input delay is,
on the model, cancelled exactly.

Open point (NOTES.md §4) — decided by measurement, see the study's
"predictor horizon" table: the roll-out starts from the *corrected* ESO state
z(k+1) (it already holds the newest sample; starting from z(k) throws it away)
and integrates the ESO's own discretisation (explicit Euler, as Eq. 13), so that
on the assumed model the prediction is exact (tested). ``horizon_steps`` H is
counted from the measurement instant k, so the output estimates x(k + H):
H = 1 is the plain ESO, Eq. 15's ``N_L − 1`` roll-out steps after the ESO update
is H = N_L, and H = N_L + 1 reaches the instant at which the command computed
now first moves the attitude. The commands used are those actually sent, after
the tilt and thrust limits — a saturated command rolled out unsaturated makes
the prediction, and with it the loop, wind up.
"""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np

HISTORY_COLUMNS = ("roll_rad", "pitch_rad", "yaw_rad", "specific_thrust_m_s2")


def attitude_model_coefficients(
    time_constant_s: float, delay_s: float, step_s: float
) -> tuple[float, float, int]:
    """Eq. 7: (a1, a2, N_L) of the ZOH discretisation of Eq. 6.

    The delay is rounded to whole steps (0.12 s / 0.02 s = 6 exactly).
    """
    if time_constant_s <= 0.0:
        raise ValueError(f"attitude time constant must be > 0 s, got {time_constant_s}")
    if delay_s < 0.0:
        raise ValueError(f"attitude delay must be >= 0 s, got {delay_s}")
    a1 = math.exp(-step_s / time_constant_s)
    return a1, 1.0 - a1, round(delay_s / step_s)


def attitude_model_step(
    attitude_rad: np.ndarray, delayed_command_rad: np.ndarray, a1: float, a2: float
) -> np.ndarray:
    """Eq. 7: η(k+1) from η(k) and η*(k − N_L), in rad, for (roll, pitch, yaw) (..., 3).

    The yaw loop is taken to be the same first-order lag with the same delay (the
    paper identifies roll and pitch; PX4's and ArduPilot's attitude controllers
    track the whole attitude setpoint). A yaw command is followed the short way
    round from where the vehicle points, as the autopilot turns it.
    """
    command = delayed_command_rad.copy()
    yaw = attitude_rad[..., 2]
    command[..., 2] = yaw + np.remainder(command[..., 2] - yaw + np.pi, 2.0 * np.pi) - np.pi
    return a1 * attitude_rad + a2 * command


def predicted_inputs(
    history: np.ndarray,
    attitude_now_rad: np.ndarray,
    a1: float,
    a2: float,
    attitude_delay_steps: int,
    thrust_delay_steps: int,
    steps: int,
) -> tuple[np.ndarray, np.ndarray]:
    """Eq. 8 over the horizon: attitudes (steps+1, N, 3) — roll, pitch, yaw — and
    thrusts (steps+1, N) acting over periods k, k+1, …, k+steps.

    ``history[:, j]`` is the command sent at tick k−1−j (roll, pitch, yaw in rad,
    specific thrust in m/s²: ``HISTORY_COLUMNS``); ``attitude_now_rad`` is η(k).
    Entry i uses η*(k+i−1−N_L) and U1*(k+i−N_U); where those are not sent yet
    (i > N_L, i ≥ N_U) the newest sent command is held. Each command keeps the yaw
    it was sent with: rotated by today's reference yaw instead, a past command
    points the wrong way during a turn and the error lands in the disturbance.
    """
    ahead = np.arange(1, steps + 1)
    commands = history[:, np.maximum(attitude_delay_steps - ahead, 0), :3]
    thrust = history[:, np.maximum(thrust_delay_steps - 1 - np.arange(steps + 1), 0), 3]
    # Eq. 7 unrolled: η(k+i) = a1^i·η(k) + Σ_{j<i} a1^(i−1−j)·a2·η*_j, one product for
    # the horizon (eight steps one by one cost a fifth of a tick for one vehicle). Each
    # yaw command is taken the short way round from the yaw now; the step-by-step rule
    # takes it from the yaw reached at its step, which is the same branch unless a
    # command lies near half a turn away (then the steps are taken one by one).
    powers, weights = _attitude_rollout(a1, a2, steps)
    yaw_now = attitude_now_rad[..., 2]
    unwrapped = commands.copy()
    unwrapped[..., 2] = (
        yaw_now[:, None]
        + np.remainder(commands[..., 2] - yaw_now[:, None] + np.pi, 2.0 * np.pi)
        - np.pi
    )
    attitudes = powers * attitude_now_rad + np.matmul(weights, unwrapped).transpose(1, 0, 2)
    offset = unwrapped[..., 2].T - attitudes[:-1, :, 2]
    if steps and not np.all((offset >= -np.pi) & (offset < np.pi)):
        attitudes = np.empty((steps + 1, *attitude_now_rad.shape))
        attitudes[0] = attitude_now_rad
        for i in range(steps):
            attitudes[i + 1] = attitude_model_step(attitudes[i], commands[:, i], a1, a2)
    return attitudes, thrust.T


@lru_cache(maxsize=16)
def _attitude_rollout(a1: float, a2: float, steps: int) -> tuple[np.ndarray, np.ndarray]:
    """Eq. 7 over ``steps``: a1^i (steps+1, 1, 1) and the weights a1^(i−1−j)·a2 of the
    commands (steps+1, steps), zero where j ≥ i."""
    i = np.arange(steps + 1)[:, None]
    j = np.arange(steps)[None, :]
    weights = np.where(j < i, a2 * a1 ** np.maximum(i - 1 - j, 0), 0.0)
    powers = (float(a1) ** np.arange(steps + 1))[:, None, None]
    powers.flags.writeable = weights.flags.writeable = False
    return powers, weights


def rollout(
    z1: np.ndarray,
    z2: np.ndarray,
    z3: np.ndarray,
    future_accel_m_s2: np.ndarray,
    horizon_steps: np.ndarray,
    step_s: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Eq. 15's predictor: roll the corrected ESO state forward.

    ``z1, z2, z3`` are the ESO state just after its update (time k+1).
    ``future_accel_m_s2[i]`` is the actuator acceleration expected over step
    k+1+i (from Eq. 8's attitudes and the delayed thrust), shape
    (steps, vehicles, 3). ``horizon_steps`` (per vehicle and axis, ≥ 1) is H:
    the result estimates x(k + H); H = 1 returns the ESO state unchanged. z3 is
    held constant over the horizon, as in Eq. 15.

    The ESO's own explicit Euler, in closed form: v_i = z2 + h·Σ_{m<i}(z3 + a_m),
    p_i = z1 + h·Σ_{m<i} v_m. Returns (ẑ1 in m, ẑ2 in m/s).
    """
    steps = future_accel_m_s2.shape[0]
    count = np.arange(1, steps + 1).reshape(-1, *([1] * z1.ndim))
    velocities = np.empty((steps + 1, *z2.shape))
    velocities[0] = z2
    velocities[1:] = z2 + step_s * (count * z3 + np.cumsum(future_accel_m_s2, axis=0))
    positions = np.empty_like(velocities)
    positions[0] = z1
    positions[1:] = z1 + step_s * np.cumsum(velocities[:-1], axis=0)
    horizon = np.asarray(horizon_steps)
    if horizon.shape == z1.shape[-1:]:  # one horizon per axis: the daemon's, every tick
        axes = np.arange(horizon.size)
        return positions[horizon - 1, :, axes].T, velocities[horizon - 1, :, axes].T
    index = np.broadcast_to(horizon - 1, z1.shape)[None]
    return (
        np.take_along_axis(positions, index, axis=0)[0],
        np.take_along_axis(velocities, index, axis=0)[0],
    )
