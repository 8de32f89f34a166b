"""The fhan TD, Eqs. 24–26 with NOTES §1's /2: hand values, time-optimality, no overshoot."""

import math

import numpy as np
import pytest

from madrc_offboard.control.tracking_differentiator import fst, td_step

H = 0.02


def test_bang_branch_hand_value():
    # e1 = −1, x2 = 0, r0 = 2.5: d = 0.05, y = −1, a0 = √(0.0025 + 20) = 4.4724,
    # a = (a0 − d)/2·sign(y) = −2.2112, |a| > d → fst = −r0·sign(a) = +2.5.
    assert fst(np.array(-1.0), np.array(0.0), 2.5, H) == pytest.approx(2.5)


def test_linear_branch_hand_value():
    # e1 = −0.0005, x2 = 0: |y| = 0.0005 ≤ d0 = 0.001 → a = y/h = −0.025; |a| ≤ d = 0.05
    # → fst = −r0·a/d = 1.25.
    assert fst(np.array(-0.0005), np.array(0.0), 2.5, H) == pytest.approx(1.25)


def test_middle_branch_hand_value():
    # e1 = −0.01, x2 = 0.1: y = −0.008, a0 = √(0.0025 + 0.16) = 0.403113,
    # a = 0.1 − (0.403113 − 0.05)/2 = −0.0765564; |a| > d → fst = +2.5.
    # With /8 (the extracted text) a = 0.1 − 0.0441 = 0.0559 and fst = −2.5: the sign flips.
    assert fst(np.array(-0.01), np.array(0.1), 2.5, H) == pytest.approx(2.5)


def test_step_is_one_td_step_of_eq25():
    x1, x2, acc = td_step(np.array(0.0), np.array(0.0), np.array(1.0), 2.5, H)
    assert (float(x1), float(x2), float(acc)) == pytest.approx((0.0, H * 2.5, 2.5))


def _fly_step(length: float, r0: float, steps: int = 4000):
    x1 = np.array(0.0)
    x2 = np.array(0.0)
    positions, velocities, accels = [], [], []
    for _ in range(steps):
        x1, x2, acc = td_step(x1, x2, np.array(length), r0, H)
        positions.append(float(x1))
        velocities.append(float(x2))
        accels.append(float(acc))
    return np.array(positions), np.array(velocities), np.array(accels)


@pytest.mark.parametrize("r0", [1.5, 2.0, 2.5, 4.0])
def test_unit_step_reaches_time_optimally(r0):
    """NOTES §1's measure: the unit step is within 0.1 % from 2·√(1/r0), to one step."""
    positions, _, _ = _fly_step(1.0, r0)
    reached_s = (np.argmax(positions >= 1.0 - 1e-3) + 1) * H
    assert abs(reached_s - 2.0 * math.sqrt(1.0 / r0)) <= H + 1e-9


@pytest.mark.parametrize(
    ("length", "r0"), [(1.0, 2.5), (0.05, 2.5), (0.3, 4.0), (2.0, 1.0), (5.0, 2.5)]
)
def test_step_comes_to_rest_on_target_without_overshoot(length, r0):
    """Exactly at rest on target within two steps of the continuous optimum (the explicit
    Euler position update of Eq. 25 costs one), overshoot below 0.15 %, |fst| ≤ r0."""
    positions, velocities, accels = _fly_step(length, r0)
    at_rest = (np.abs(positions - length) < 1e-9) & (np.abs(velocities) < 1e-9)
    arrived_s = (np.argmax(at_rest) + 1) * H
    assert at_rest.any()
    assert 0.0 <= arrived_s - 2.0 * math.sqrt(length / r0) <= 2 * H + 1e-9
    assert positions.max() <= length * (1 + 1.5e-3)
    assert np.all(np.abs(accels) <= r0 + 1e-12)


def test_tracks_ramp_with_the_switching_curve_lag():
    """On a ramp of slope v the TD settles on the switching curve: lag v²/(2·r0)."""
    v, r0 = 1.0, 2.5
    x1, x2 = np.array(0.0), np.array(0.0)
    for k in range(300):
        x1, x2, _ = td_step(x1, x2, np.array(v * k * H), r0, H)
    lag = v * 299 * H - float(x1)
    assert float(x2) == pytest.approx(v, abs=1e-6)
    assert lag == pytest.approx(v * v / (2 * r0), abs=2 * v * H)
