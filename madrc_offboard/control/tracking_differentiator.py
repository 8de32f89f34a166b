"""Time-optimal tracking differentiator (TD), Eqs. 24–26.

The TD turns a raw position reference into a smooth, dynamically consistent pair
(x1*, x2*) — position and velocity — whose acceleration never exceeds r0
(Remark 2: r0 must stay below the acceleration the vehicle can reach).

Eq. 25 (discrete TD, one step of length h):

    x1*(k+1) = x1*(k) + h·x2*(k)
    x2*(k+1) = x2*(k) + h·fst(x1*(k) − x1*r(k), x2*(k), r0, h)

Eq. 26 (Han's ``fhan``) with the correction of NOTES.md §1: the extracted text
reads ``(a0 − d)/8``; Han's time-optimal synthesis — and the time-optimal step
of 2·√(L/r0) that Eq. 23 asks for — needs ``(a0 − d)/2``. With /8 a unit step
at r0 = 2.5 m/s² takes 3.6 s instead of 1.26 s. We use /2 (tests pin both the
time-optimality and the absence of overshoot).

    d = r0·h,  d0 = h·d,  y = e1 + h·x2*,  a0 = √(d² + 8·r0·|y|)
    a = x2* + (a0 − d)/2 · sign(y)      |y| > d0
        x2* + y/h                       |y| ≤ d0
    fst = −r0·sign(a)                   |a| > d
          −r0·a/d                       |a| ≤ d
"""

from __future__ import annotations

import numpy as np


def fst(
    position_error_m: np.ndarray,
    velocity_m_s: np.ndarray,
    r0_m_s2: np.ndarray | float,
    step_s: float,
) -> np.ndarray:
    """Eq. 26: the TD's acceleration command in m/s², |fst| ≤ r0.

    ``position_error_m`` is e1 = x1* − x1*r (TD state minus raw reference).
    """
    d = r0_m_s2 * step_s
    d0 = step_s * d
    y = position_error_m + step_s * velocity_m_s
    a0 = np.sqrt(d * d + 8.0 * r0_m_s2 * np.abs(y))
    a = np.where(
        np.abs(y) > d0,
        velocity_m_s + 0.5 * (a0 - d) * np.sign(y),
        velocity_m_s + y / step_s,
    )
    return np.where(np.abs(a) > d, -r0_m_s2 * np.sign(a), -r0_m_s2 * a / d)


def td_step(
    position_m: np.ndarray,
    velocity_m_s: np.ndarray,
    raw_reference_m: np.ndarray,
    r0_m_s2: np.ndarray | float,
    step_s: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Eq. 25: advance the TD one step.

    Returns (x1*(k+1) in m, x2*(k+1) in m/s, fst(k) in m/s²). The acceleration is
    returned for logging and feed-forward; the paper's law does not use it.
    """
    acceleration = fst(position_m - raw_reference_m, velocity_m_s, r0_m_s2, step_s)
    return (
        position_m + step_s * velocity_m_s,
        velocity_m_s + step_s * acceleration,
        acceleration,
    )
