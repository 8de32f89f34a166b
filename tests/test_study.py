"""`madrc-offboard study`, run once as a real subprocess; the issue's claims checked from its files.

The assertions read results.json / study.json directly rather than trusting the
study's own check list, and then confirm the check list agrees.
"""

import json
import subprocess
import sys
import time
from pathlib import Path

import pytest

SCENARIOS = ("ramp_0.5", "ramp_1", "ramp_2", "ramp_4", "step", "disturbance")
TRACKING = SCENARIOS[:5]
CONTROLLERS = ("MADRC", "ADRC", "DOB-P-P", "P-P")
KEYS = {"settle_s", "sse_cm", "overshoot_cm", "itae", "max_tilt_deg", "tilt_std_deg"}


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    out = tmp_path_factory.mktemp("study")
    # the console script that `make install` puts beside this interpreter
    executable = Path(sys.executable).with_name("madrc-offboard")
    assert executable.exists(), executable
    started = time.perf_counter()
    result = subprocess.run(
        [executable, "study", "--out", str(out)], capture_output=True, text=True, timeout=600
    )
    print(f"study took {time.perf_counter() - started:.1f} s")
    assert result.returncode == 0, result.stderr
    assert "checks passed" in result.stdout
    from madrc_offboard.study.run import PROGRESS_STEPS

    # the progress bar counted every step: the figures are the last before "done"
    steps = [line for line in result.stderr.splitlines() if line.startswith("[")]
    assert f"{PROGRESS_STEPS - 1:2d}/{PROGRESS_STEPS}" in steps[-2] and "figures" in steps[-2]
    assert f"{PROGRESS_STEPS}/{PROGRESS_STEPS}" in steps[-1]
    return (
        out,
        json.loads((out / "results.json").read_text()),
        json.loads((out / "study.json").read_text()),
    )


def test_results_json_has_the_contracted_shape(study):
    _, results, _ = study
    assert set(results) == set(SCENARIOS)
    for per in results.values():
        assert set(per) == set(CONTROLLERS)
        for metrics in per.values():
            assert set(metrics) == KEYS


def test_madrc_meets_the_tracking_targets(study):
    _, results, _ = study
    for name in TRACKING:
        s = results[name]["MADRC"]
        limit = 3.0 if name == "ramp_0.5" else 2.5
        assert s["settle_s"] is not None and s["settle_s"] <= limit, (name, s)
        assert s["sse_cm"] <= 1.0 and s["overshoot_cm"] <= 5.0, (name, s)
        assert s["tilt_std_deg"] <= 2.0, (name, s)
    assert results["disturbance"]["MADRC"]["sse_cm"] <= 1.0


def test_madrc_itae_beats_the_p_p_family(study):
    _, results, _ = study
    for name in SCENARIOS:
        ours = results[name]["MADRC"]["itae"]
        assert ours < results[name]["P-P"]["itae"] and ours < results[name]["DOB-P-P"]["itae"]


def test_table1_observer_chatters_and_ours_does_not(study):
    _, results, full = study
    table1 = full["tilt_std_deg"]["MADRC, Table 1 ESO gains (Eq. 14)"]
    assert min(table1.values()) > 3.0  # "several degrees"
    assert max(results[s]["MADRC"]["tilt_std_deg"] for s in TRACKING) <= 2.0


def test_robust_to_the_model_being_wrong(study):
    _, _, full = study
    assert len(full["robustness"]) == 8
    for label, per in full["robustness"].items():
        for name in ("ramp_1", "step"):
            assert per[name]["settle_s"] is not None, (label, name)
            assert per[name]["overshoot_cm"] <= 10.0, (label, name)


def test_paper_findings_are_reproduced(study):
    _, _, full = study
    paper = full["paper"]["results"]
    dob = [paper[s]["DOB-P-P"]["overshoot_cm"] for s in ("ramp_0.5", "ramp_1", "ramp_2", "ramp_4")]
    madrc = [paper[s]["MADRC"]["overshoot_cm"] for s in ("ramp_0.5", "ramp_1", "ramp_2", "ramp_4")]
    assert dob[-1] > dob[0] and max(madrc) < min(dob[1:])
    assert paper["ramp_1"]["ADRC"]["overshoot_cm"] > paper["ramp_1"]["MADRC"]["overshoot_cm"]
    assert abs(full["paper"]["velocity"]["predictor_lead_over_eso_s"] - 0.12) <= 0.06
    assert paper["disturbance"]["P-P"]["sse_cm"] > 2.0
    assert all(f["passed"] for f in full["paper"]["findings"])


def test_the_check_list_agrees(study):
    _, _, full = study
    assert full["checks"] and all(c["passed"] for c in full["checks"])


def test_report_and_figures(study):
    out, _, full = study
    report = (out / "results.md").read_text()
    for heading in (
        "## Scenarios",
        "## Robustness",
        "## Checks",
        "## Decisions",
        "Where our numbers differ",
        "## NOTES §8",
    ):
        assert heading in report
    assert len(full["figures"]) >= 15
    for name in full["figures"]:
        data = (out / name).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 10_000, name


def test_same_seed_same_numbers(study, tmp_path):
    """Reproducible: a second run of one batch through the library gives the same scores."""
    from madrc_offboard.config import load_config
    from madrc_offboard.study.scenarios import NOMINAL, SCENARIO_BY_NAME, controller_for, fly

    _, results, _ = study
    config = load_config(None)
    batch = fly(
        config,
        controller_for(config, "MADRC"),
        tuple((SCENARIO_BY_NAME[s], NOMINAL) for s in SCENARIOS),
    )
    again = {s: sc.as_dict() for s, sc in zip(SCENARIOS, batch.scores(0.02), strict=True)}
    assert again == {s: results[s]["MADRC"] for s in SCENARIOS}
    assert Path(tmp_path).exists()
