"""Scores of a flown reference, as the issue defines them.

- settle_s: from the reference's start until the position stays within
  ``band_m`` (2 cm) of its final value; None if it never does.
- sse_cm: mean |error| to the final value over the last second.
- overshoot_cm: how far past the final value the vehicle went, along the
  direction of travel (≥ 0).
- itae: ∫ t·|raw reference − position| dt over the run (ITAE criterion, Section 4).
- max_tilt_deg: the largest commanded tilt, acos(cos φ*·cos θ*).
- tilt_std_deg: over the last second, the RMS deviation of the commanded tilt
  vector (φ*, θ*) from its mean, √(var φ* + var θ*) — the "smoothness" of Fig. 7.

Positions are the plant's ground truth, not the noisy measurement.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Score:
    settle_s: float | None
    sse_cm: float
    overshoot_cm: float
    itae: float
    max_tilt_deg: float
    tilt_std_deg: float

    def as_dict(self) -> dict[str, float | None]:
        return {
            "settle_s": None if self.settle_s is None else round(self.settle_s, 3),
            "sse_cm": round(self.sse_cm, 3),
            "overshoot_cm": round(self.overshoot_cm, 3),
            "itae": round(self.itae, 4),
            "max_tilt_deg": round(self.max_tilt_deg, 2),
            "tilt_std_deg": round(self.tilt_std_deg, 3),
        }


def score(
    time_s: np.ndarray,
    position_m: np.ndarray,
    reference_m: np.ndarray,
    roll_rad: np.ndarray,
    pitch_rad: np.ndarray,
    start_m: np.ndarray,
    final_m: np.ndarray,
    step_s: float,
    band_m: float = 0.02,
    window_s: float = 1.0,
) -> Score:
    """Score one vehicle. Positions (ticks, 3); the reference starts at time_s[0]."""
    elapsed = time_s - time_s[0]
    travel = final_m - start_m
    direction = travel / max(float(np.linalg.norm(travel)), 1e-12)
    error = np.linalg.norm(position_m - final_m, axis=1)
    outside = np.nonzero(error > band_m)[0]
    if outside.size == 0:
        settle: float | None = 0.0
    elif outside[-1] == len(error) - 1:
        settle = None
    else:
        settle = float(elapsed[outside[-1] + 1])
    window = elapsed >= elapsed[-1] - window_s + 1e-9
    past = (position_m - final_m) @ direction
    tracking = np.linalg.norm(reference_m - position_m, axis=1)
    tilt = np.arccos(np.clip(np.cos(roll_rad) * np.cos(pitch_rad), -1.0, 1.0))
    return Score(
        settle_s=settle,
        sse_cm=100.0 * float(np.mean(error[window])),
        overshoot_cm=100.0 * max(0.0, float(np.max(past))),
        itae=float(np.sum(elapsed * tracking) * step_s),
        max_tilt_deg=math.degrees(float(np.max(tilt))),
        tilt_std_deg=math.degrees(
            math.sqrt(float(np.var(roll_rad[window]) + np.var(pitch_rad[window])))
        ),
    )
