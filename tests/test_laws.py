"""The laws: Eqs. 27–31 by hand, and Remark 3 (the cascade is Eq. 27 with α_d = 1)."""

import numpy as np
import pytest

from madrc_offboard.control.baselines import dob_estimate, pp_law
from madrc_offboard.control.fal import fal
from madrc_offboard.control.nonlinear_pd import adrc_law, compensate_disturbance, madrc_law

A = np.array


def test_madrc_law_by_hand():
    # ē1 = 0.5 − 0.45 = 0.05 < δ = 0.1: fal = 0.05·0.1^(−0.25) = 0.088914
    # v* = 0.3 + 6·0.088914 = 0.833484; a* = 6·(0.833484 − 0.2) + 0.5·1.0
    velocity, accel = madrc_law(
        A(0.5), A(0.3), A(1.0), A(0.45), A(0.2), A(6.0), A(6.0), A(0.75), A(0.1), A(0.5)
    )
    assert float(velocity) == pytest.approx(0.3 + 6 * 0.05 * 0.1**-0.25)
    assert float(accel) == pytest.approx(6 * (float(velocity) - 0.2) + 0.5)


def test_adrc_law_by_hand():
    out = adrc_law(A(1.0), A(0.0), A(0.8), A(0.1), A(1.2), A(5.1), A(0.75), A(1.0), A(0.1))
    assert float(out) == pytest.approx(1.2 * 0.2**0.75 + 5.1 * (-0.1))


def test_remark3_cascade_is_eq27_with_alpha_d_one(rng):
    td_pos, td_vel, pos, vel = rng.normal(size=(4, 100))
    kp, kv = 2.0, 5.0
    _, cascade = madrc_law(td_pos, td_vel, A(0.0), pos, vel, A(kp), A(kv), A(0.75), A(0.2), A(0.0))
    classic = adrc_law(td_pos, td_vel, pos, vel, A(kv * kp), A(kv), A(0.75), A(1.0), A(0.2))
    np.testing.assert_allclose(cascade, classic, atol=1e-12)


def test_eq30_subtracts_the_observed_disturbance():
    assert float(compensate_disturbance(A(1.0), A(0.3))) == pytest.approx(0.7)


def test_pp_by_hand():
    velocity, accel = pp_law(A(1.0), A(0.6), A(0.2), A(2.5), A(4.0))
    assert (float(velocity), float(accel)) == pytest.approx((1.0, 4.0 * 0.8))


def test_dob_recovers_a_constant_disturbance_and_respects_m_w():
    # v(t) = v0 + (w + commanded)·t with the commanded part integrated: ŵ = w
    t = np.array([2.0])
    estimate = dob_estimate(A([[1.0 + 0.3 * 2.0 + 0.8]]), A([[1.0]]), A([[0.8]]), t, A(0.5))
    assert float(estimate[0, 0]) == pytest.approx(0.3)
    clipped = dob_estimate(A([[5.0]]), A([[0.0]]), A([[0.0]]), t, A(0.5))
    assert float(clipped[0, 0]) == 0.5
    assert float(dob_estimate(A([[5.0]]), A([[0.0]]), A([[0.0]]), np.zeros(1), A(0.5))[0, 0]) == 0


def test_fal_in_law_is_eq12():
    assert float(fal(A(0.05), 0.75, 0.1)) == pytest.approx(0.05 * 0.1**-0.25)
