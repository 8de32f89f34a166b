"""The emulator's scenario file and flags, and the faulty link model (pure)."""

import math
import subprocess

import numpy as np
import pytest
from mavclient import EXECUTABLE

from madrc_offboard.errors import ConfigError
from madrc_offboard.schema import iter_fields
from sim_bridge.cli import scenario_from_args
from sim_bridge.faults import REORDER_HOLD_S, FaultyChannel
from sim_bridge.scenario import Blackout, LinkDirection, Scenario, parse_scenario, plant_params

FULL = """
vehicle: {mass_kg: 0.8, thrust_scale: 0.9, attitude_time_constant_s: 0.1}
initial: {position_ned_m: [1.0, 2.0, 0.0], yaw_deg: 45}
noise: {position_m: 0.001, attitude_rad: 0.0, distribution: gaussian, seed: 5}
disturbance: {accel_ned_m_s2: [0.5, 0.0, 0.0], attitude_zero_drift_deg: [0.0, 2.5]}
wind: {enabled: true, exit_speed_m_s: 15.0}
link:
  uplink: {loss: 0.1, latency_ms: 30, jitter_ms: 5}
  downlink: {duplicate: 0.05, reorder: 0.02, corrupt: 0.01}
  blackouts: [{start_s: 10, duration_s: 2}]
autopilot: {flavour: ardupilot, guid_options: 8}
"""


def test_a_full_scenario_reaches_the_plant():
    scenario = parse_scenario(FULL, "full.yaml")
    params = plant_params(scenario)
    assert float(params.arrays["mass_kg"][0]) == 0.8
    assert float(params.arrays["thrust_scale"][0]) == 0.9
    np.testing.assert_allclose(params.arrays["drift_rad"][0], [0.0, math.radians(2.5)])
    np.testing.assert_allclose(params.arrays["disturbance_m_s2"][0], [0.5, 0.0, 0.0])
    assert params.blower is not None and params.blower.exit_speed_m_s == 15.0
    assert params.noise_distribution == "gaussian"
    assert scenario.link.blackouts == (Blackout(10.0, 2.0),)
    assert scenario.autopilot.flavour == "ardupilot"


def test_every_scenario_field_is_documented():
    for path, spec in iter_fields(Scenario):
        assert spec.metadata["doc"] and spec.metadata["unit"] and spec.metadata["paper"], path


@pytest.mark.parametrize(
    ("text", "pattern"),
    [
        (
            "link:\n  uplink: {loss: 2}\n",
            r"full\.yaml:2: link\.uplink\.loss = 2: allowed range \[0\.0, 1\.0\]",
        ),
        (
            "initial:\n  position_ned_m: [1, 2]\n",
            r"initial\.position_ned_m = \[1, 2\]: must be a list of 3",
        ),
        (
            "initial:\n  position_ned_m: [1, .nan, 0]\n",
            r"position_ned_m\[1\] = nan: must be finite",
        ),
        ("link:\n  blackouts: {start_s: 1}\n", r"link\.blackouts = .*must be a list"),
        ("link:\n  blackouts: [{start: 1}]\n", r"link\.blackouts\[0\]\.start .*unknown key"),
        (
            "autopilot:\n  flavour: inav\n",
            r"autopilot\.flavour = 'inav': must be one of px4, ardupilot",
        ),
        (
            "wind:\n  enabled: true\n  direction_ned: [0, 0, 0]\n",
            r"wind\.direction_ned .*must not be zero",
        ),
        ("vehicel: {}\n", r"vehicel .*unknown key"),
    ],
)
def test_bad_scenarios_are_refused_by_name(text, pattern):
    with pytest.raises(ConfigError, match=pattern):
        parse_scenario(text, "full.yaml")


def test_flags_override_the_file_and_are_validated_the_same_way(tmp_path):
    from madrc_offboard.cli import build_parser

    path = tmp_path / "s.yaml"
    path.write_text(FULL)
    parse = build_parser().parse_args
    args = parse(
        [
            "emulator",
            "--scenario",
            str(path),
            "--autopilot",
            "px4",
            "--loss",
            "0.2",
            "--blackout",
            "1:0.5",
            "--position",
            "0,0,-3",
        ]
    )
    scenario = scenario_from_args(args)
    assert scenario.autopilot.flavour == "px4"
    assert scenario.link.uplink.loss == scenario.link.downlink.loss == 0.2
    assert scenario.link.uplink.latency_ms == 30  # the file's, untouched
    assert scenario.link.blackouts == (Blackout(1.0, 0.5),)
    assert scenario.initial.position_ned_m == (0.0, 0.0, -3.0)
    with pytest.raises(ConfigError, match=r"command line:1: link\.uplink\.loss = 1\.5"):
        scenario_from_args(parse(["emulator", "--loss", "1.5"]))


def test_the_cli_refuses_a_bad_flag_in_one_line(tmp_path):
    result = subprocess.run(
        [str(EXECUTABLE), "emulator", "--loss", "3", "--duration", "1"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert result.returncode == 2
    assert result.stderr.strip().count("\n") == 0 and "link.uplink.loss = 3.0" in result.stderr
    bad = tmp_path / "bad.yaml"
    bad.write_text("noise:\n  seed: -1\n")
    result = subprocess.run(
        [str(EXECUTABLE), "emulator", "--scenario", str(bad)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert result.returncode == 2 and f"{bad}:2: noise.seed = -1" in result.stderr


def _channel(seed=0, blackouts=(), **spec):
    return FaultyChannel(LinkDirection(**spec), tuple(blackouts), np.random.default_rng(seed))


def _send(channel, count, period_s=0.02):
    out = []
    for k in range(count):
        channel.push(k.to_bytes(4, "little"), k * period_s)
        out += [(k * period_s, data) for data in channel.pop_due(k * period_s)]
    out += [(math.inf, data) for data in channel.pop_due(math.inf)]
    return out


def test_a_transparent_channel_passes_everything_at_once():
    channel = _channel()
    out = _send(channel, 100)
    assert [int.from_bytes(d, "little") for _, d in out] == list(range(100))
    assert all(t == k * 0.02 for k, (t, _) in enumerate(out))


def test_loss_rate_and_duplicates():
    channel = _channel(seed=1, loss=0.3, duplicate=0.1)
    out = _send(channel, 10_000)
    assert channel.stats.lost / 10_000 == pytest.approx(0.3, abs=0.02)
    assert channel.stats.duplicated / (10_000 - channel.stats.lost) == pytest.approx(0.1, abs=0.02)
    assert len(out) == 10_000 - channel.stats.lost + channel.stats.duplicated


def test_latency_and_jitter_delay_but_keep_the_order():
    channel = _channel(seed=2, latency_ms=100, jitter_ms=30)
    delivered = []
    for k in range(200):
        channel.push(k.to_bytes(4, "little"), k * 0.02)
        delivered += [(k * 0.02, int.from_bytes(d, "little")) for d in channel.pop_due(k * 0.02)]
    order = [i for _, i in delivered]
    assert order == sorted(order)
    delays = [t - i * 0.02 for t, i in delivered]
    assert min(delays) >= 0.1 - 1e-9 and max(delays) <= 0.13 + 0.02 + 1e-9


def test_reordering_holds_some_back():
    channel = _channel(seed=3, reorder=0.2)
    order = [int.from_bytes(d, "little") for _, d in _send(channel, 500)]
    assert sorted(order) == list(range(500)) and order != list(range(500))
    assert channel.stats.reordered == pytest.approx(100, abs=30)
    assert REORDER_HOLD_S > 0.02


def test_corruption_flips_exactly_one_bit():
    channel = _channel(seed=4, corrupt=1.0)
    channel.push(bytes(64), 0.0)
    (data,) = channel.pop_due(0.0)
    assert sum(bin(b).count("1") for b in data) == 1


def test_blackouts_drop_everything_inside_the_window():
    channel = _channel(blackouts=[Blackout(1.0, 0.5)])
    out = _send(channel, 200)
    times = [int.from_bytes(d, "little") * 0.02 for _, d in out]
    assert not [t for t in times if 1.0 <= t < 1.5] and channel.stats.blacked_out == 25


def test_the_example_scenario_loads():
    from pathlib import Path

    from sim_bridge.scenario import load_scenario

    path = (
        Path(__file__).resolve().parents[1] / "sim_bridge" / "scenarios" / "windy-hummingbird.yaml"
    )
    scenario = load_scenario(path)
    assert scenario.wind.enabled and scenario.vehicle.mass_kg == 0.83
    assert plant_params(scenario).blower is not None


@pytest.mark.parametrize(
    ("flags", "pattern"),
    [
        (["--connect", "udpout:not a host"], r"--connect = 'udpout:not a host': cannot open"),
        (
            ["--truth", "/nonexistent/dir/truth.csv"],
            r"--truth = '/nonexistent/dir/truth.csv': cannot be written",
        ),
        (["--sysid", "0"], r"system and component ids must be 1\.\.255"),
        (["--speed", "0"], r"speed must be a positive number"),
    ],
)
def test_bad_emulator_options_are_one_line(flags, pattern):
    import re

    result = subprocess.run(
        [str(EXECUTABLE), "emulator", "--duration", "0.1", *flags],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert result.returncode == 2, result.stderr
    assert len(result.stderr.strip().splitlines()) == 1 and re.search(pattern, result.stderr)
