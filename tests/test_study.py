"""`madrc-offboard study`, run once as a real subprocess; the issue's claims checked from its files.

The assertions read the figures in results.json / study.json and hold them to the numeric
limits of issue 2 and the paper directly; none of them reads the study's own pass flags.
The last check goes the other way: the study's check list must say what those figures say.
"""

import itertools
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
SLOPES = ("ramp_0.5", "ramp_1", "ramp_2", "ramp_4")
STUDY_WALL_LIMIT_S = 60.0  # issue 2: "`study` completes in <= 60 s on 2 cores"; measured 19-21 s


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
    elapsed = time.perf_counter() - started
    print(f"study took {elapsed:.1f} s")
    assert result.returncode == 0, result.stderr
    assert elapsed <= STUDY_WALL_LIMIT_S, elapsed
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
    print("Table 1 ESO gains, tilt std °:", table1)
    # issue 2: "with them the command chatters by several degrees". Measured 8.5-10.2°; the
    # bound, 5°, is several degrees and 1.7x below the smallest.
    assert min(table1.values()) > 5.0
    assert max(results[s]["MADRC"]["tilt_std_deg"] for s in TRACKING) <= 2.0


def test_robust_to_the_model_being_wrong(study):
    _, _, full = study
    assert len(full["robustness"]) == 8
    for label, per in full["robustness"].items():
        for name in ("ramp_1", "step"):
            assert per[name]["settle_s"] is not None, (label, name)
            assert per[name]["overshoot_cm"] <= 10.0, (label, name)


def test_paper_findings_are_reproduced(study):
    """config/paper-simulation.yaml, no tilt limit: the paper's Section 4 findings, each held
    to its figure (NOTES §9). Measured figures in the comments."""
    _, _, full = study
    paper = full["paper"]["results"]
    dob = [paper[s]["DOB-P-P"]["overshoot_cm"] for s in SLOPES]
    madrc = [paper[s]["MADRC"]["overshoot_cm"] for s in SLOPES]
    print(
        "paper config overshoot cm, DOB-P-P:",
        dob,
        "MADRC:",
        madrc,
        "ADRC:",
        paper["ramp_1"]["ADRC"]["overshoot_cm"],
    )
    # "DOB-P-P overshoots and oscillates as the slope grows" (Figs. 4, 16): its overshoot
    # grows with every slope (9.3 / 15.1 / 36.7 / 46.0 cm at 0.5 / 1 / 2 / 4 m/s), and at
    # 2 and 4 m/s it does not settle in the 2 cm band within the run.
    assert all(a < b for a, b in itertools.pairwise(dob)), dob
    assert paper["ramp_2"]["DOB-P-P"]["settle_s"] is None
    assert paper["ramp_4"]["DOB-P-P"]["settle_s"] is None
    # "the overshoot of the MADRC is much smaller" (Fig. 5): 5.2-6.7 cm at every slope;
    # bound 10 cm (1.5x), and below DOB-P-P's at the same slope.
    assert max(madrc) <= 10.0, madrc
    assert all(m < d for m, d in zip(madrc, dob, strict=True)), (madrc, dob)
    # Fig. 8: classic ADRC's overshoot is "much more perceptible" than MADRC's: 12.4 against
    # 5.2 cm (2.4x); at least 1.5x.
    adrc, ours = (paper["ramp_1"][c]["overshoot_cm"] for c in ("ADRC", "MADRC"))
    assert adrc >= 1.5 * ours, (adrc, ours)
    # Fig. 6: the ESO/predictor's velocity leads the ESO's by about the input delay
    # τ = 0.12 s. Measured 0.10 s (the lag is found on the 0.02 s tick grid); 0.12 ± 0.04 s.
    lead = full["paper"]["velocity"]["predictor_lead_over_eso_s"]
    assert 0.08 <= lead <= 0.16, lead
    # Fig. 9: P-P cannot reject the 0.5 m/s² disturbance to 2 % of the 1 m move (2 cm).
    # Measured 12.6 cm; the bound is the paper's 2 %.
    assert paper["disturbance"]["P-P"]["sse_cm"] > 2.0


def _verdicts_from_the_figures(results: dict, full: dict) -> list[tuple[str, bool]]:
    """(a word the claim must name, the verdict its figures give) for each check, in the
    study's order: issue 2's limits applied here to the figures, not read from the study."""
    out = []
    for name in TRACKING:
        s = results[name]["MADRC"]
        limit = 3.0 if name == "ramp_0.5" else 2.5
        settled = s["settle_s"] is not None and s["settle_s"] <= limit
        out.append((name, settled and s["sse_cm"] <= 1.0 and s["overshoot_cm"] <= 5.0))
    out.append(("disturbance", results["disturbance"]["MADRC"]["sse_cm"] <= 1.0))
    for name in SCENARIOS:
        ours = results[name]["MADRC"]["itae"]
        out.append((name, all(ours < results[name][c]["itae"] for c in ("P-P", "DOB-P-P"))))
    out.append(("tilt", max(results[s]["MADRC"]["tilt_std_deg"] for s in TRACKING) <= 2.0))
    for label, per in full["robustness"].items():
        for name, s in per.items():
            out.append((f"{label} {name}", s["settle_s"] is not None and s["overshoot_cm"] <= 10.0))
    paper = full["paper"]["results"]
    dob = [paper[s]["DOB-P-P"]["overshoot_cm"] for s in SLOPES]
    madrc = [paper[s]["MADRC"]["overshoot_cm"] for s in SLOPES]
    out.append(("DOB-P-P", dob[-1] > dob[0] and max(madrc) < min(dob[1:])))
    out.append(("ADRC", paper["ramp_1"]["ADRC"]["overshoot_cm"] > madrc[1]))
    lead = full["paper"]["velocity"]["predictor_lead_over_eso_s"]
    out.append(("leads", abs(lead - 0.12) <= 0.06))
    out.append(("P-P", paper["disturbance"]["P-P"]["sse_cm"] > 2.0))
    return out


def test_the_check_list_says_what_the_figures_say(study):
    """results.md's check list is what a reader sees: each verdict must be the one its
    figures give (a check that passes a failing figure, or fails a passing one, is a bug)."""
    _, results, full = study
    expected = _verdicts_from_the_figures(results, full)
    assert len(full["checks"]) == len(expected) == 33
    for check, (word, verdict) in zip(full["checks"], expected, strict=True):
        assert word in check["claim"], (word, check["claim"])
        assert check["passed"] is verdict, (check, verdict)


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


def test_same_seed_same_numbers(study):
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
