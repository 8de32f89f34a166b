"""fal: the nonlinear gain function of ADRC (Eq. 12).

    fal(e, α, δ) = e / δ^(1−α)          |e| ≤ δ
                   |e|^α · sign(e)       |e| > δ

Linear near zero (slope δ^(α−1), which bounds the gain a noisy error sees) and a
power law outside. It is odd and continuous at |e| = δ. ``sign(0) := 1`` in the
paper, which only matters for the power branch, where |0|^α = 0 anyway.

Every argument may be a numpy array; they broadcast, so one call evaluates all
axes of all vehicles with per-axis α and δ.
"""

from __future__ import annotations

import numpy as np


def fal(error: np.ndarray, alpha: np.ndarray | float, delta: np.ndarray | float) -> np.ndarray:
    """Eq. 12. ``error`` in the unit of the signal, ``delta`` in the same unit, α ∈ (0, ∞).

    Returns a value in (unit)^α: the paper feeds it straight into a gain.
    """
    abs_error = np.abs(error)
    linear = error * np.power(delta, alpha - 1.0)
    power = np.sign(error) * np.power(abs_error, alpha)
    return np.where(abs_error <= delta, linear, power)
