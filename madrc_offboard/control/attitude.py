"""Pseudo-control inversion (Eqs. 4–5) in NED/FRD, tilt and thrust limits, quaternions.

DESIGN.md gives the translational dynamics in NED with the thrust U1 along body −z
and ZYX Euler angles (roll φ, pitch θ, yaw ψ); f = U1/m is the specific thrust:

    a_N = −f (cφ sθ cψ + sφ sψ)
    a_E = −f (cφ sθ sψ − sφ cψ)
    a_D =  g − f cφ cθ

Near hover [a_N, a_E] = −f·G(ψ)·[θ, φ]ᵀ with Eq. 4's G(ψ) = [[cψ, sψ], [sψ, −cψ]],
and Eq. 5 inverts it: [θ*, φ*] = −(1/f)·G(ψ)·[a_N*, a_E*] (G is its own inverse;
the minus sign is NED's: pitch up, θ > 0, accelerates towards −north).

We invert the full equations rather than their linearisation, which costs two
atan2 and agrees with Eq. 5 to first order (tested): rotate the horizontal
demand into the heading frame with G(ψ),

    a_x = cψ a_N + sψ a_E = −f cφ sθ,   a_y = −sψ a_N + cψ a_E = f sφ,
    a_z = g − a_D = f cφ cθ,

then θ = atan2(−a_x, a_z), φ = atan2(a_y, √(a_x² + a_z²)), f = |(a_x, a_y, a_z)|.

Limits (NOTES.md §8; the paper has none): the vertical demand has priority and
is clipped to what the thrust range allows; the horizontal demand keeps its
direction and is scaled into the tilt cone |a_h| ≤ a_z·tan(tilt_max) and into
the thrust left over, √(f_max² − a_z²). The accelerations actually commanded
are returned, because the predictor and the disturbance observers must see
the commands that were sent, not the ones that were wished for.
"""

from __future__ import annotations

import numpy as np

from .arrays import clip, columns


def actuator_acceleration(
    roll_rad: np.ndarray,
    pitch_rad: np.ndarray,
    yaw_rad: np.ndarray,
    specific_thrust_m_s2: np.ndarray,
    gravity_m_s2: float,
) -> np.ndarray:
    """DESIGN.md's NED equations: (a_N, a_E, a_D) in m/s², shape (..., 3)."""
    cr, sr = np.cos(roll_rad), np.sin(roll_rad)
    cp, sp = np.cos(pitch_rad), np.sin(pitch_rad)
    cy, sy = np.cos(yaw_rad), np.sin(yaw_rad)
    f = specific_thrust_m_s2
    return columns(
        -f * (cr * sp * cy + sr * sy),
        -f * (cr * sp * sy - sr * cy),
        gravity_m_s2 - f * cr * cp,
    )


def invert_acceleration(
    desired_accel_m_s2: np.ndarray,
    yaw_rad: np.ndarray,
    gravity_m_s2: float,
    tilt_max_rad: float,
    specific_thrust_min_m_s2: float,
    specific_thrust_max_m_s2: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Eq. 5, exact and limited: roll, pitch (rad) and specific thrust (m/s²) for a
    desired actuator acceleration (N, E, D) at heading ψ.

    Returns (roll, pitch, specific_thrust, commanded_accel) where commanded_accel
    (..., 3) is what the limited command produces on the model.
    """
    cy, sy = np.cos(yaw_rad), np.sin(yaw_rad)
    a_n = desired_accel_m_s2[..., 0]
    a_e = desired_accel_m_s2[..., 1]
    # Vertical first: the thrust's vertical part may not leave the thrust range.
    a_z = clip(
        gravity_m_s2 - desired_accel_m_s2[..., 2],
        specific_thrust_min_m_s2,
        specific_thrust_max_m_s2,
    )
    a_x = cy * a_n + sy * a_e
    a_y = -sy * a_n + cy * a_e
    horizontal = np.hypot(a_x, a_y)
    horizontal_max = np.minimum(
        a_z * np.tan(tilt_max_rad),
        np.sqrt(np.maximum(specific_thrust_max_m_s2**2 - a_z * a_z, 0.0)),
    )
    scale = np.where(
        horizontal > horizontal_max, horizontal_max / np.maximum(horizontal, 1e-12), 1.0
    )
    a_x = a_x * scale
    a_y = a_y * scale
    pitch = np.arctan2(-a_x, a_z)
    roll = np.arctan2(a_y, np.hypot(a_x, a_z))
    specific_thrust = np.sqrt(a_x * a_x + a_y * a_y + a_z * a_z)
    commanded = columns(cy * a_x - sy * a_y, sy * a_x + cy * a_y, gravity_m_s2 - a_z)
    return roll, pitch, specific_thrust, commanded


def tilt_rad(roll_rad: np.ndarray, pitch_rad: np.ndarray) -> np.ndarray:
    """Angle between the thrust axis and the vertical: acos(cφ·cθ), in rad."""
    return np.arccos(np.clip(np.cos(roll_rad) * np.cos(pitch_rad), -1.0, 1.0))


def quaternion_from_euler(
    roll_rad: np.ndarray, pitch_rad: np.ndarray, yaw_rad: np.ndarray
) -> np.ndarray:
    """ZYX Euler angles → unit quaternion [w, x, y, z] (..., 4).

    Hamilton convention, the rotation of NED onto body FRD that SET_ATTITUDE_TARGET's
    ``q`` carries (the same as pymavlink's QuaternionBase([roll, pitch, yaw]), tested).
    """
    cr, sr = np.cos(0.5 * roll_rad), np.sin(0.5 * roll_rad)
    cp, sp = np.cos(0.5 * pitch_rad), np.sin(0.5 * pitch_rad)
    cy, sy = np.cos(0.5 * yaw_rad), np.sin(0.5 * yaw_rad)
    return columns(
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    )


def euler_from_quaternion(q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Unit quaternion [w, x, y, z] (..., 4) → ZYX (roll, pitch, yaw) in rad."""
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    roll = np.arctan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    pitch = np.arcsin(np.clip(2.0 * (w * y - z * x), -1.0, 1.0))
    yaw = np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return roll, pitch, yaw
