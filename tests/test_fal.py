"""fal, Eq. 12: hand values and its properties (odd, continuous at δ)."""

import numpy as np
import pytest

from madrc_offboard.control.fal import fal


@pytest.mark.parametrize(
    ("error", "alpha", "delta", "expected"),
    [
        (0.01, 0.5, 0.04, 0.01 / 0.04**0.5),  # linear branch: e / δ^(1−α) = 0.05
        (0.09, 0.5, 0.04, 0.3),  # power branch: √0.09
        (-0.09, 0.5, 0.04, -0.3),
        (0.0, 0.25, 0.04, 0.0),
        (2.0, 0.75, 0.1, 2.0**0.75),
        (0.05, 1.0, 0.1, 0.05),  # α = 1 is linear everywhere
    ],
)
def test_hand_values(error, alpha, delta, expected):
    assert fal(np.array(error), alpha, delta) == pytest.approx(expected, rel=1e-12)


def test_odd(rng):
    errors = rng.uniform(-3, 3, 1000)
    for alpha, delta in [(0.5, 0.04), (0.25, 0.04), (0.75, 0.1), (0.9, 0.2)]:
        np.testing.assert_allclose(fal(-errors, alpha, delta), -fal(errors, alpha, delta))


@pytest.mark.parametrize(("alpha", "delta"), [(0.5, 0.04), (0.25, 0.04), (0.75, 0.1), (0.9, 0.2)])
def test_continuous_at_delta(alpha, delta):
    inside = fal(np.array(delta), alpha, delta)
    outside = fal(np.array(delta * (1 + 1e-12)), alpha, delta)
    assert inside == pytest.approx(delta**alpha, rel=1e-12)
    assert outside == pytest.approx(inside, rel=1e-9)


def test_broadcasts_per_axis():
    errors = np.array([[0.01, 0.01, 0.01]])
    out = fal(errors, np.array([0.5, 0.5, 1.0]), np.array([0.04, 0.04, 0.1]))
    np.testing.assert_allclose(out, [[0.05, 0.05, 0.01]])
