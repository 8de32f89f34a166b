"""The comparison Kalman filter, Eqs. 16–21.

Per world axis the state is χ = [position, velocity] with

    A = [[1, h], [0, 1]],   B = [h²/2, h],   H = I,   u = the actuator acceleration

(the paper's u = [U1θ̂/m, −U1φ̂/m] is that acceleration in its frame; we use the
exact NED one). H = I means position and velocity are both measured: as in the
paper's experiments, the velocity "measurement" is the finite difference of
successive position samples. The axes are independent (A, B, H block-diagonal),
so the 4-state filter of the paper is two (here three) 2-state filters, and P
is kept as its three distinct entries.

    χ⁻ = A χ + B u(k−1)                   (17)
    P⁻ = A P Aᵀ + Q                       (18)
    K  = P⁻ Hᵀ (H P⁻ Hᵀ + R)⁻¹            (19)
    χ  = χ⁻ + K (ζ − H χ⁻)                (20)
    P  = (I − K H) P⁻                     (21)

A tick without a fresh sample keeps the prediction (no update).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class KalmanNoise:
    """Diagonal Q and R of Eqs. 18–19 as variances: m², (m/s)², m², (m/s)²."""

    process_position_m2: float
    process_velocity_m2_s2: float
    measurement_position_m2: float
    measurement_velocity_m2_s2: float


@dataclass(frozen=True)
class KalmanState:
    """Per vehicle and axis: the estimate, P's entries, and the last sample it saw."""

    position_m: np.ndarray
    velocity_m_s: np.ndarray
    p_pos: np.ndarray
    p_cross: np.ndarray
    p_vel: np.ndarray
    last_sample_m: np.ndarray
    steps_since_sample: np.ndarray


def kalman_initial(
    position_m: np.ndarray, velocity_m_s: np.ndarray, noise: KalmanNoise
) -> KalmanState:
    """Start at the given state with P = R (the first samples are as good as it gets)."""
    shape = np.shape(position_m)
    return KalmanState(
        position_m=np.array(position_m, dtype=float),
        velocity_m_s=np.array(velocity_m_s, dtype=float),
        p_pos=np.full(shape, noise.measurement_position_m2),
        p_cross=np.zeros(shape),
        p_vel=np.full(shape, noise.measurement_velocity_m2_s2),
        last_sample_m=np.array(position_m, dtype=float),
        steps_since_sample=np.ones(shape[:-1]),
    )


def kalman_step(
    state: KalmanState,
    measured_position_m: np.ndarray,
    fresh: np.ndarray,
    previous_accel_m_s2: np.ndarray,
    noise: KalmanNoise,
    step_s: float,
) -> KalmanState:
    """Eqs. 17–21, one step; ``fresh`` (per vehicle) gates the update."""
    h = step_s
    position = state.position_m + h * state.velocity_m_s + 0.5 * h * h * previous_accel_m_s2
    velocity = state.velocity_m_s + h * previous_accel_m_s2
    p00 = state.p_pos + 2.0 * h * state.p_cross + h * h * state.p_vel + noise.process_position_m2
    p01 = state.p_cross + h * state.p_vel
    p11 = state.p_vel + noise.process_velocity_m2_s2

    s00 = p00 + noise.measurement_position_m2
    s11 = p11 + noise.measurement_velocity_m2_s2
    det = s00 * s11 - p01 * p01
    k00 = (p00 * s11 - p01 * p01) / det
    k01 = (p01 * s00 - p00 * p01) / det
    k10 = (p01 * s11 - p11 * p01) / det
    k11 = (p11 * s00 - p01 * p01) / det

    age = state.steps_since_sample[..., None]
    sampled_velocity = (measured_position_m - state.last_sample_m) / (age * h)
    innovation_pos = measured_position_m - position
    innovation_vel = sampled_velocity - velocity
    updated_position = position + k00 * innovation_pos + k01 * innovation_vel
    updated_velocity = velocity + k10 * innovation_pos + k11 * innovation_vel
    updated_p00 = (1.0 - k00) * p00 - k01 * p01
    updated_p01 = (1.0 - k00) * p01 - k01 * p11
    updated_p11 = (1.0 - k11) * p11 - k10 * p01

    fresh_axes = np.asarray(fresh)[..., None]
    return KalmanState(
        position_m=np.where(fresh_axes, updated_position, position),
        velocity_m_s=np.where(fresh_axes, updated_velocity, velocity),
        p_pos=np.where(fresh_axes, updated_p00, p00),
        p_cross=np.where(fresh_axes, updated_p01, p01),
        p_vel=np.where(fresh_axes, updated_p11, p11),
        last_sample_m=np.where(fresh_axes, measured_position_m, state.last_sample_m),
        steps_since_sample=np.where(fresh, 1.0, state.steps_since_sample + 1.0),
    )
