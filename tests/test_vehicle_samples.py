"""The agent's position filter, fed real pymavlink messages (no link, no loop):
non-finite and physically implausible samples are refused and counted."""

import math

import pytest

from madrc_offboard.config import VehicleLinkConfig, load_config
from madrc_offboard.mavlink import mavlink
from madrc_offboard.vehicle import VehicleAgent


def _position(boot_ms, x, y, z, vx=0.0, vy=0.0, vz=0.0):
    return mavlink.MAVLink_local_position_ned_message(boot_ms, x, y, z, vx, vy, vz)


@pytest.fixture
def agent():
    return VehicleAgent(VehicleLinkConfig(), load_config(None), None)


def test_finite_plausible_samples_are_taken(agent):
    agent._on_message(_position(0, 0.0, 0.0, -1.0), 100.0)
    agent._on_message(_position(20, 0.02, 0.0, -1.0, vx=1.0), 100.02)
    assert agent.sample.position_ned_m.tolist() == [0.02, 0.0, -1.0]
    assert agent.counters["samples_refused"] == 0


@pytest.mark.parametrize(
    "message",
    [
        _position(20, math.nan, 0.0, -1.0),
        _position(20, 0.0, math.inf, -1.0),
        _position(20, 0.0, 0.0, -1.0, vz=math.nan),
        _position(20, 5.0, 0.0, -1.0),  # 5 m in 20 ms
        _position(20, 0.0, 0.0, -1.0, vx=50.0),  # faster than safety.max_speed_m_s
    ],
    ids=["nan", "inf", "nan-velocity", "jump", "too-fast"],
)
def test_refused_samples_are_counted_and_not_used(agent, message):
    agent._on_message(_position(0, 0.0, 0.0, -1.0), 100.0)
    before = agent.sample
    agent._on_message(message, 100.02)
    assert agent.sample is before
    assert agent.counters["samples_refused"] == 1


def test_a_jump_is_taken_once_enough_time_has_passed(agent):
    """After a dropout the vehicle may really be elsewhere: the bound is speed × time."""
    agent._on_message(_position(0, 0.0, 0.0, -1.0), 100.0)
    agent._on_message(_position(1000, 5.0, 0.0, -1.0), 101.0)  # 5 m in 1 s < 20 m/s
    assert agent.sample.position_ned_m[0] == 5.0
