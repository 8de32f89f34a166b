"""Configuration: the packaged files, documentation of every field, refusal of bad input."""

import dataclasses
import math
import re
from pathlib import Path

import pytest

from madrc_offboard.config import (
    Config,
    config_fields,
    controller_params,
    load_config,
    packaged_config_path,
    parse_config,
)
from madrc_offboard.errors import ConfigError

ROOT = Path(__file__).resolve().parents[1]
FILES = ("default.yaml", "paper-simulation.yaml", "paper-experiment.yaml")


@pytest.mark.parametrize("name", FILES)
def test_packaged_files_load_and_match_the_repository(name):
    config = load_config(packaged_config_path(name))
    assert config == load_config(ROOT / "config" / name)
    controller_params(config)  # and the core accepts them


def test_default_yaml_is_the_code_defaults():
    assert load_config(None) == Config()
    assert load_config(ROOT / "config" / "default.yaml") == Config()


def test_paper_files_hold_the_tables(paper_config):
    h = paper_config.controller.horizontal
    assert (h.madrc.kp, h.madrc.kv, h.madrc.alpha_p, h.madrc.delta_m) == (6.0, 6.0, 0.75, 0.1)
    assert (h.eso.beta1, h.eso.beta2, h.eso.beta3, h.eso.delta_m) == (1.0, 3.54, 8.75, 0.04)
    assert (h.td.r0_m_s2, h.pp.kcp, h.pp.kcd, h.pp.disturbance_bound_m_s2) == (2.5, 2.5, 4.0, 0.5)
    assert (h.adrc.kp, h.adrc.kd) == (1.2, 5.1)
    experiment = load_config(packaged_config_path("paper-experiment.yaml")).controller.horizontal
    assert (experiment.madrc.kp, experiment.madrc.kv, experiment.madrc.alpha_p) == (2.0, 5.0, 0.9)
    assert (experiment.eso.beta2, experiment.eso.beta3) == (5.0, 0.8)
    assert (experiment.pp.kcp, experiment.pp.kcd) == (2.0, 3.5)


def test_every_field_is_documented():
    for path, spec in config_fields():
        meta = spec.metadata
        assert meta.get("doc") and meta.get("unit") and meta.get("paper"), path
        if spec.type in ("float", "int"):
            assert meta["low"] is not None and meta["high"] is not None, path


@pytest.mark.parametrize("name", FILES)
def test_every_field_is_written_out_with_its_comment(name):
    text = (ROOT / "config" / name).read_text()
    keyed = [line for line in text.splitlines() if re.match(r"^\s*(?:- )?\w+:", line)]
    assert all("#" in line for line in keyed), [line for line in keyed if "#" not in line]
    names = {re.match(r"^\s*(?:- )?(\w+):", line).group(1) for line in keyed}
    assert {path.rsplit(".", 1)[-1] for path, _ in config_fields()} <= names


def test_partial_file_keeps_the_other_defaults():
    config = parse_config("controller:\n  horizontal:\n    madrc:\n      kp: 3.0\n")
    assert config.controller.horizontal.madrc.kp == 3.0
    assert config.controller.horizontal.madrc.kv == Config().controller.horizontal.madrc.kv
    assert config.controller.vertical == Config().controller.vertical
    assert parse_config("") == Config()


@pytest.mark.parametrize(
    ("text", "pattern"),
    [
        ("controller:\n  horizontl: {}\n", r"controller\.horizontl .*unknown key.*horizontal"),
        (
            "limits:\n  tilt_max_deg: 95\n",
            r"limits\.tilt_max_deg = 95: allowed range \[1\.0, 89\.0\] deg",
        ),
        ("limits:\n  tilt_max_deg: .nan\n", r"limits\.tilt_max_deg = nan: must be finite"),
        ("limits:\n  tilt_max_deg: steep\n", r"limits\.tilt_max_deg = 'steep': must be a number"),
        ("limits:\n  tilt_max_deg: true\n", r"limits\.tilt_max_deg = True: must be a number"),
        ("controller:\n  law: pid\n", r"controller\.law = 'pid': must be one of madrc, adrc"),
        ("controller:\n  use_measured_attitude: 1\n", r"must be true or false"),
        (
            "vehicle:\n  thrust_delay_steps: 2.5\n",
            r"vehicle\.thrust_delay_steps = 2\.5: must be a whole",
        ),
        (
            "controller:\n  horizontal:\n    td:\n      r0_m_s2: 0\n",
            r"r0_m_s2 = 0: allowed range \(0\.0",
        ),
        ("vehicle: 3\n", r"vehicle = 3: must be a mapping"),
        ("- a\n- b\n", r"\(top\).*must be a mapping"),
        ("limits:\n  tilt_max_deg: 10\n", r"r0_m_s2 = 2\.0: exceeds the reachable .* 1\.73 m/s²"),
        (
            "limits:\n  thrust_min: 0.95\n",
            r"limits\.thrust_min = 0\.95: must be below limits\.thrust_max",
        ),
        ("limits:\n  thrust_min: 0.5\n", r"limits\.thrust_min = 0\.5: the hover thrust 0\.421"),
        ("limits:\n  thrust_max: 0.3\n", r"limits\.thrust_max = 0\.3: the hover thrust 0\.421"),
        (
            "vehicle:\n  attitude_delay_s: 0.13\n",
            r"attitude_delay_s = 0\.13: is 6\.50 control periods",
        ),
        (
            "service: {idle_stream_hz: 1}\n",
            r"service\.idle_stream_hz = 1\.0: must be 0 \(service\.stream_hz always\) or within",
        ),
        (
            "service: {stream_hz: 30, idle_stream_hz: 40}\n",
            r"service\.idle_stream_hz = 40\.0: .* within \[2, service\.stream_hz = 30\.0\]",
        ),
        (
            "service: {realtime_priority: 100}\n",
            r"service\.realtime_priority = 100: allowed range \[0, 99\]",
        ),
        (
            "service: {cpu_latency_us: -2}\n",
            r"service\.cpu_latency_us = -2: allowed range \[-1, 100000\]",
        ),
        ("service: {cpu_latency_us: 0.5}\n", r"service\.cpu_latency_us"),
        ("limits: {tilt_max_deg: 30, tilt_max_deg: 20}\n", r"duplicate key"),
        ("limits: [\n", r"not valid YAML"),
    ],
)
def test_bad_values_are_refused_by_name(text, pattern):
    with pytest.raises(ConfigError, match=pattern):
        parse_config(text, "site.yaml")


def test_errors_carry_file_and_line():
    with pytest.raises(ConfigError) as caught:
        parse_config("vehicle:\n  mass_kg: 0.69\nlimits:\n  tilt_max_deg: 200\n", "site.yaml")
    assert caught.value.source == "site.yaml:4"
    assert caught.value.path == "limits.tilt_max_deg" and caught.value.value == 200
    assert str(caught.value).startswith("site.yaml:4: limits.tilt_max_deg = 200")


def test_unreadable_file(tmp_path):
    with pytest.raises(ConfigError, match="cannot be read"):
        load_config(tmp_path / "missing.yaml")


def test_controller_params_carry_the_model(default_config):
    params = controller_params(default_config)
    assert params.step_s == pytest.approx(0.02)
    assert (params.attitude_delay_steps, params.thrust_delay_steps) == (6, 2)
    assert params.tilt_max_rad == pytest.approx(math.radians(30))
    assert list(params.horizon_steps) == [8, 8, 2]
    faster = dataclasses.replace(
        default_config, controller=dataclasses.replace(default_config.controller, rate_hz=100.0)
    )
    assert controller_params(faster).attitude_delay_steps == 12


def test_dump_yaml_reads_back_what_it_wrote(tmp_path):
    """identify and tune write the user's configuration back out: a vehicle named "on",
    a connection string, a path with " #" in it, and tiny floats come back unchanged."""
    import dataclasses

    from madrc_offboard.config import Config, load_config
    from madrc_offboard.schema import dump_yaml

    base = Config()
    vehicle = dataclasses.replace(base.vehicles[0], name="on", connect="udpin:0.0.0.0:14540")
    config = dataclasses.replace(
        base,
        vehicles=(vehicle,),
        service=dataclasses.replace(base.service, log_dir="/srv/flights #1"),
        uncertainty=dataclasses.replace(base.uncertainty, thrust_scale=9e-06),
    )
    (tmp_path / "site.yaml").write_text(dump_yaml(config))
    assert load_config(tmp_path / "site.yaml") == config


def test_an_oscillation_band_the_tilt_limit_cannot_reach_is_refused(tmp_path):
    from madrc_offboard.config import load_config
    from madrc_offboard.errors import ConfigError

    slow = "controller: {horizontal: {td: {r0_m_s2: 1.0}}}\n"  # under g·tan 10° = 1.73 m/s²
    (tmp_path / "site.yaml").write_text("limits: {tilt_max_deg: 10.0}\n" + slow)
    with pytest.raises(ConfigError, match=r"safety\.oscillation_band_deg = 10\.0: must be below"):
        load_config(tmp_path / "site.yaml")
    (tmp_path / "site.yaml").write_text(
        "limits: {tilt_max_deg: 10.0}\nsafety: {oscillation_band_deg: 5.0, "
        "oscillation_tilt_rms_deg: 4.0}\n" + slow
    )
    assert load_config(tmp_path / "site.yaml").safety.oscillation_band_deg == 5.0
