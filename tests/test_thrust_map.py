"""Eq. 32 and Fig. 11's map: hand values, round trip, hover ≈ 0.42."""

import numpy as np
import pytest

from madrc_offboard.control.thrust_map import (
    ThrustCurve,
    command_from_total_thrust,
    mavlink_thrust_from_total,
    total_from_mavlink_thrust,
    total_thrust_from_command,
)

CURVE = ThrustCurve()


def test_eq32_as_printed():
    tr = 1.5
    printed = (-0.6537 + np.sqrt(5.8536 * tr - 0.1855)) / 2.9268
    assert float(command_from_total_thrust(np.array(4 * tr), CURVE)) == pytest.approx(
        printed, abs=2e-5
    )


def test_hover_of_the_hummingbird():
    # 0.69 kg · 9.81 = 6.769 N → Tr = 1.692 N → Tc = 0.8419 → thrust 0.421
    assert float(mavlink_thrust_from_total(np.array(0.69 * 9.81), CURVE)) == pytest.approx(
        0.42094, abs=1e-4
    )


def test_round_trip(rng):
    commands = rng.uniform(0.0, 2.0, 500)
    np.testing.assert_allclose(
        command_from_total_thrust(total_thrust_from_command(commands, CURVE), CURVE),
        commands,
        atol=1e-12,
    )
    thrust = rng.uniform(0.0, 1.0, 500)
    np.testing.assert_allclose(
        mavlink_thrust_from_total(total_from_mavlink_thrust(thrust, CURVE), CURVE),
        thrust,
        atol=1e-12,
    )


def test_out_of_range_thrust_is_clipped_to_what_the_rotor_can_do():
    assert float(command_from_total_thrust(np.array(0.0), CURVE)) == 0.0
    assert float(command_from_total_thrust(np.array(1e3), CURVE)) == 2.0


@pytest.mark.parametrize("bad", [{"a_n": 0.0}, {"b_n": -1.0}, {"rotor_count": 0}])
def test_curve_refuses_unphysical_coefficients(bad):
    with pytest.raises(ValueError, match=r"thrust curve|rotor count"):
        ThrustCurve(**bad)
