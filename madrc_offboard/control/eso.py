"""Extended state observer (ESO), Eqs. 10–14.

Each world axis (north, east, down) is modelled as Eq. 10:

    ẋ1 = x2,   ẋ2 = x3 + u,   ẋ3 = g(t)

where u is the acceleration the actuators produce (the paper's b·η; here
computed from the modelled attitude and thrust with the exact NED equations of
DESIGN.md, so that the three axes need no coupling term) and x3 the lumped
disturbance. The discrete ESO of Eq. 13, one step of length h:

    e  = z1(k) − x1(k)
    z1(k+1) = z1(k) + h·z2(k)            − β1·e
    z2(k+1) = z2(k) + h·(z3(k) + u(k))   − β2·fal(e, α1, δ)
    z3(k+1) = z3(k)                      − β3·fal(e, α2, δ)

As NOTES.md §2 reads it, the β's multiply e and fal(·) directly, with no h.
Eq. 14's suggestions (β1 = 1, β2 = 1/(2√h), β3 = 2/(25·h^1.2), δ = 2h) are
Table 1's 1, 3.54, 8.75, 0.04 at h = 0.02 s.

A tick without a fresh position sample (lost or late packet) still advances the
observer: the correction is dropped (e = 0) and the state is propagated on the
model alone, so the control period stays h.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .fal import fal


@dataclass(frozen=True)
class EsoGains:
    """Eq. 13 gains, each broadcastable to (vehicles, 3 axes).

    beta1 is dimensionless, beta2 in (m/s)/m^α1, beta3 in (m/s²)/m^α2, delta_m in m.
    """

    beta1: np.ndarray
    beta2: np.ndarray
    beta3: np.ndarray
    alpha1: np.ndarray
    alpha2: np.ndarray
    delta_m: np.ndarray


def eso_suggested_gains(step_s: float) -> tuple[float, float, float, float]:
    """Eq. 14 and the text under it: (β1, β2, β3, δ) for step length h in s."""
    return 1.0, 1.0 / (2.0 * step_s**0.5), 2.0 / (25.0 * step_s**1.2), 2.0 * step_s


def eso_step(
    z1: np.ndarray,
    z2: np.ndarray,
    z3: np.ndarray,
    measured_position_m: np.ndarray,
    fresh: np.ndarray,
    actuator_accel_m_s2: np.ndarray,
    gains: EsoGains,
    step_s: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Eq. 13: one observer step. Returns (z1, z2, z3) at k+1 in m, m/s, m/s².

    ``fresh`` (bool, broadcastable) marks axes whose measurement is new this tick;
    the others are propagated without correction.
    """
    error = np.where(fresh, z1 - measured_position_m, 0.0)
    fe1 = fal(error, gains.alpha1, gains.delta_m)
    fe2 = fal(error, gains.alpha2, gains.delta_m)
    return (
        z1 + step_s * z2 - gains.beta1 * error,
        z2 + step_s * (z3 + actuator_accel_m_s2) - gains.beta2 * fe1,
        z3 - gains.beta3 * fe2,
    )


def eso_gains_from_poles(
    velocity_pole_rad_s: float,
    disturbance_pole_rad_s: float,
    step_s: float,
    delta_m: float,
    alpha1: float = 0.5,
    alpha2: float = 0.25,
) -> tuple[float, float, float]:
    """(β1, β2, β3) that put Eq. 13's linear region (|e| ≤ δ) at chosen poles.

    For |e| ≤ δ, fal is linear and Eq. 13 is a linear observer with gains
    l = (β1, β2·δ^(α1−1), β3·δ^(α2−1)); its error dynamics have the
    characteristic polynomial s³ + l1·s² + h·l2·s + h²·l3 in s = z − 1. We place a
    double root at the velocity pole and one at the disturbance pole
    (z = e^(−ω·h)). This is how ``config/default.yaml``'s gains were chosen: the
    noise a position sample injects into the command grows with the poles, and
    Eq. 14's gains (poles near 23 and 11 rad/s) make the command chatter.
    """
    q1 = 1.0 - math.exp(-velocity_pole_rad_s * step_s)
    q3 = 1.0 - math.exp(-disturbance_pole_rad_s * step_s)
    l1 = 2.0 * q1 + q3
    l2 = (q1 * q1 + 2.0 * q1 * q3) / step_s
    l3 = q1 * q1 * q3 / (step_s * step_s)
    return l1, l2 * delta_m ** (1.0 - alpha1), l3 * delta_m ** (1.0 - alpha2)
