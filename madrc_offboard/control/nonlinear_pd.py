"""The nonlinear PD laws: the paper's modified cascade (Eqs. 28–30) and classic ADRC's (Eq. 27).

Modified (MADRC), Eqs. 28–29 — an outer nonlinear position loop that sets a
velocity target around the TD's velocity, and a proportional velocity loop:

    ē1 = x1* − ẑ1,   v* = x2* + kp·fal(ē1, αp, δ),   ē2 = v* − ẑ2,   a* = kv·ē2 + k_ff·fst

The last term is ours (k_ff = 0 is the paper's Eq. 29): the TD's own
acceleration fst (Eq. 26), fed forward. Without it the cascade lags a TD profile
by about r0/(kv·kp) whenever the TD accelerates, and kp's catch-up overshoots;
Han's TD produces fst for exactly this use.

Classic (ADRC), Eq. 27, on the TD and the plain ESO:

    u_n = kp·fal(e1, αp, δ) + kd·fal(e2, αd, δ),   e1 = x1* − z1,  e2 = x2* − z2

Both then subtract the observed disturbance, Eq. 30: u = (a* − z3)/b. The
division by b is the pseudo-control inversion (``attitude.invert_acceleration``),
which knows the tilt and thrust limits; here we return accelerations.
"""

from __future__ import annotations

import numpy as np

from .fal import fal


def madrc_law(
    td_position_m: np.ndarray,
    td_velocity_m_s: np.ndarray,
    td_accel_m_s2: np.ndarray,
    estimated_position_m: np.ndarray,
    estimated_velocity_m_s: np.ndarray,
    kp: np.ndarray,
    kv: np.ndarray,
    alpha_p: np.ndarray,
    delta_m: np.ndarray,
    accel_feedforward: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """Eqs. 28–29: (v* in m/s, a* in m/s²). kp in (m/s)/m^αp, kv in 1/s,
    accel_feedforward (k_ff) dimensionless."""
    velocity_target = td_velocity_m_s + kp * fal(
        td_position_m - estimated_position_m, alpha_p, delta_m
    )
    accel = kv * (velocity_target - estimated_velocity_m_s) + accel_feedforward * td_accel_m_s2
    return velocity_target, accel


def adrc_law(
    td_position_m: np.ndarray,
    td_velocity_m_s: np.ndarray,
    estimated_position_m: np.ndarray,
    estimated_velocity_m_s: np.ndarray,
    kp: np.ndarray,
    kd: np.ndarray,
    alpha_p: np.ndarray,
    alpha_d: np.ndarray,
    delta_m: np.ndarray,
) -> np.ndarray:
    """Eq. 27: u_n in m/s². kp in (m/s²)/m^αp, kd in (m/s²)/(m/s)^αd."""
    return kp * fal(td_position_m - estimated_position_m, alpha_p, delta_m) + kd * fal(
        td_velocity_m_s - estimated_velocity_m_s, alpha_d, delta_m
    )


def compensate_disturbance(accel_m_s2: np.ndarray, disturbance_m_s2: np.ndarray) -> np.ndarray:
    """Eq. 30's numerator: the actuator acceleration a* − z3 that rejects the disturbance."""
    return accel_m_s2 - disturbance_m_s2
