"""The ESO, Eqs. 13–14: a hand-computed step, disturbance convergence, the pole design."""

import math

import numpy as np
import pytest

from madrc_offboard.control.eso import (
    EsoGains,
    eso_gains_from_poles,
    eso_step,
    eso_suggested_gains,
)
from madrc_offboard.control.fal import fal

H = 0.02


def _gains(beta1, beta2, beta3, delta=0.04):
    a = np.asarray
    return EsoGains(a(beta1), a(beta2), a(beta3), a(0.5), a(0.25), a(delta))


def test_eq14_gives_table1():
    beta1, beta2, beta3, delta = eso_suggested_gains(H)
    assert (beta1, round(beta2, 2), round(beta3, 2), delta) == (1.0, 3.54, 8.75, 0.04)


def test_one_step_by_hand():
    # z = (1.00, 0.50, 0.10), x1 = 1.03, u = 0.2, Table 1 gains:
    # e = −0.03 (linear region), fe1 = −0.03/√0.04 = −0.15, fe2 = −0.03/0.04^0.75 = −0.33541
    z1, z2, z3 = eso_step(
        np.array(1.0),
        np.array(0.5),
        np.array(0.1),
        np.array(1.03),
        np.array(True),
        np.array(0.2),
        _gains(1.0, 3.54, 8.75),
        H,
    )
    assert float(z1) == pytest.approx(1.0 + H * 0.5 + 0.03)
    assert float(z2) == pytest.approx(0.5 + H * (0.1 + 0.2) + 3.54 * 0.15)
    assert float(z3) == pytest.approx(0.1 + 8.75 * 0.03 / 0.04**0.75)


def test_stale_sample_propagates_the_model():
    z1, z2, z3 = eso_step(
        np.array(1.0),
        np.array(0.5),
        np.array(0.1),
        np.array(99.0),
        np.array(False),
        np.array(0.2),
        _gains(1.0, 3.54, 8.75),
        H,
    )
    assert (float(z1), float(z2), float(z3)) == pytest.approx((1.01, 0.506, 0.1))


@pytest.mark.parametrize(
    "gains",
    [(1.0, 3.54, 8.75), eso_gains_from_poles(8.0, 2.0, H, 0.04)],
    ids=["table1", "default"],
)
def test_disturbance_estimate_converges_to_injected_constant(gains):
    """A double integrator pushed by d = 0.5 m/s² and driven by a known input."""
    d = 0.5
    x1, x2 = 0.0, 0.0
    z1, z2, z3 = np.array(0.0), np.array(0.0), np.array(0.0)
    g = _gains(*gains)
    for k in range(1500):
        u = 0.3 * math.sin(0.05 * k)
        z1, z2, z3 = eso_step(z1, z2, z3, np.array(x1), np.array(True), np.array(u), g, H)
        x1, x2 = x1 + H * x2, x2 + H * (u + d)
    assert float(z3) == pytest.approx(d, abs=1e-3)
    assert float(z2) == pytest.approx(x2, abs=1e-3)


def test_pole_design_places_the_linearised_poles():
    beta1, beta2, beta3 = eso_gains_from_poles(8.0, 2.0, H, 0.04)
    l1, l2, l3 = beta1, beta2 * 0.04**-0.5, beta3 * 0.04**-0.75
    error_dynamics = np.array([[1.0, H, 0.0], [0.0, 1.0, H], [0.0, 0.0, 1.0]]) - np.outer(
        [l1, l2, l3], [1.0, 0.0, 0.0]
    )
    poles = np.sort(-np.log(np.abs(np.linalg.eigvals(error_dynamics))) / H)
    np.testing.assert_allclose(poles, [2.0, 8.0, 8.0], rtol=1e-3)
    # and the linear-region assumption holds for the paper's position noise
    assert float(fal(np.array(0.005), 0.25, 0.04)) == pytest.approx(0.005 * 0.04**-0.75)


def test_default_yaml_gains_are_the_documented_poles(default_config):
    eso = default_config.controller.horizontal.eso
    expected = eso_gains_from_poles(8.0, 2.0, H, eso.delta_m, eso.alpha1, eso.alpha2)
    assert (eso.beta1, eso.beta2, eso.beta3) == pytest.approx(expected, abs=5e-5)
