"""The paper's baselines: P-P and DOB-P-P, Eq. 31.

    v* = kcp·(x1d − x1),   u_cp = (kcd·(v* − x2) − ŵ)/b

with the disturbance estimate

    ŵ(t) = (x2(t) − ∫₀ᵗ b·u_cp dt) / t

— the mean, since the controller started, of the difference between the
acceleration the vehicle showed and the one it was commanded, which is why it
"behaves in an integral manner" (Section 5.3). ŵ = 0 gives P-P. The baselines
act on the raw reference x1d: they have no tracking differentiator.

Reading of the text (decided, NOTES.md §3): M_w of Tables 1–2 (0.5) bounds
|ŵ| per axis in m/s², and x2(t) is taken relative to x2(0) so that a controller
started in motion does not read its initial velocity as a disturbance. ``b·u_cp``
is the acceleration actually commanded, after the tilt limit.
"""

from __future__ import annotations

import numpy as np


def pp_law(
    reference_m: np.ndarray,
    estimated_position_m: np.ndarray,
    estimated_velocity_m_s: np.ndarray,
    kcp: np.ndarray,
    kcd: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """Eq. 31 without ŵ: (v* in m/s, kcd·(v* − x2) in m/s²). kcp, kcd in 1/s."""
    velocity_target = kcp * (reference_m - estimated_position_m)
    return velocity_target, kcd * (velocity_target - estimated_velocity_m_s)


def dob_estimate(
    velocity_m_s: np.ndarray,
    initial_velocity_m_s: np.ndarray,
    commanded_accel_integral_m_s: np.ndarray,
    elapsed_s: np.ndarray,
    bound_m_s2: np.ndarray,
) -> np.ndarray:
    """Eq. 31's ŵ in m/s², clipped to ±M_w; zero before the first step."""
    elapsed = np.asarray(elapsed_s)[..., None]
    safe = np.maximum(elapsed, 1e-9)
    estimate = (velocity_m_s - initial_velocity_m_s - commanded_accel_integral_m_s) / safe
    return np.where(elapsed > 0.0, np.clip(estimate, -bound_m_s2, bound_m_s2), 0.0)
