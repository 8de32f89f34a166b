"""The SITL harness's pure scoring (tools/sitl/scorer.py) on a synthetic recording: no
firmware, no sockets. The flight: stand still, arm, climb to 1 m overshooting by 8 cm,
settle, ramp 1 m north, hold, land, disarm 1.5 s after the touchdown."""

import csv
import importlib.util
import sys
from pathlib import Path

import numpy as np
import pytest

HERE = Path(__file__).resolve().parents[1] / "tools" / "sitl"


@pytest.fixture(scope="module")
def scorer():
    spec = importlib.util.spec_from_file_location("sitl_scorer", HERE / "scorer.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules["sitl_scorer"] = module
    spec.loader.exec_module(module)
    return module


def _flight(step_s=0.02):
    """(time, x, z) of the synthetic flight; vehicle time = arrival time here."""
    t = np.arange(0.0, 30.0, step_s)
    x = np.zeros_like(t)
    height = np.zeros_like(t)
    climb = (t >= 5.0) & (t < 7.0)
    height[climb] = 1.08 * (t[climb] - 5.0) / 2.0
    settle = (t >= 7.0) & (t < 12.0)
    height[settle] = 1.0 + 0.08 * np.exp(-(t[settle] - 7.0) / 0.3)
    height[t >= 12.0] = 1.0
    ramp = (t >= 10.0) & (t < 11.0)
    x[ramp] = t[ramp] - 10.0
    x[t >= 11.0] = 1.0 + 0.03 * np.exp(-(t[t >= 11.0] - 11.0) / 0.4)  # 3 cm past, settles
    land = t >= 17.0
    height[land] = np.maximum(0.0, 1.0 - 0.5 * (t[land] - 17.0))  # on the ground at 19 s
    return t, x, -height


def _write(path, fields, rows):
    with path.open("w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(fields)
        writer.writerows(rows)


@pytest.fixture()
def recording(tmp_path, scorer):
    t, x, z = _flight()
    rows = [
        [f"{a:.3f}", int(a * 1000), b, 0.0, c, 0, 0, 0] for a, b, c in zip(t, x, z, strict=True)
    ]
    _write(tmp_path / "position.csv", scorer.POSITION_FIELDS, rows)
    beats = np.arange(0.5, 30.0, 1.0)
    armed = (beats >= 4.0) & (beats < 20.5)
    hb = [[b, 0, 209 if a else 81, 4, int(a)] for b, a in zip(beats, armed, strict=True)]
    _write(tmp_path / "heartbeat.csv", scorer.HEARTBEAT_FIELDS, hb)
    texts = [[19.5, 2, "Disarming denied: not landed"], [19.6, 6, "Landing detected"]]
    _write(tmp_path / "statustext.csv", scorer.STATUSTEXT_FIELDS, texts)
    _write(tmp_path / "acks.csv", scorer.ACK_FIELDS, [[19.5, 400, 1, 254, 190]])
    names = ("position", "heartbeat", "statustext", "acks")
    return {name: scorer.load_csv(tmp_path / f"{name}.csv") for name in names}


def test_takeoff_move_and_touchdown(scorer, recording):
    figures = scorer.score_flight(
        recording["position"], recording["heartbeat"], 1.0, (1.0, 0.0, -1.0), 6.0
    )
    takeoff = figures["takeoff"]
    assert takeoff["overshoot_cm"] == pytest.approx(8.0, abs=0.3)
    # from 5 cm up (0.05 / 0.54 m/s into the climb) to within 5 cm of 1 m for good,
    # 0.08·exp(-s/0.3) ≤ 0.05: the 2 s climb + 0.3·ln(1.6) s
    expected = 2.0 + 0.3 * np.log(1.6) - 0.05 / 0.54
    assert takeoff["hover_reached_s"] == pytest.approx(expected, abs=0.03)
    move = figures["move"]
    assert move["overshoot_cm"] == pytest.approx(3.0, abs=0.1)
    assert move["sse_cm"] < 0.1
    assert move["cross_track_max_cm"] == pytest.approx(0.0, abs=1e-6)
    # from moving 1 cm (t = 10.01 s) into 2 cm: 0.03·exp(-s/0.4) ≤ 0.02 at 11 + 0.4·ln 1.5
    assert move["settle_after_moving_s"] == pytest.approx(0.99 + 0.4 * np.log(1.5), abs=0.05)
    assert figures["touchdown_arrival_s"] == pytest.approx(19.0, abs=0.05)
    disarm = scorer.first_disarm_after(recording["heartbeat"], figures["touchdown_arrival_s"])
    assert disarm == pytest.approx(20.5)


def test_a_touchdown_the_position_does_not_show_is_the_land_detectors(scorer, recording):
    """The autopilot's own "Landing detected" after a time, for a landing its drifted
    height estimate does not show; none before that time, none without the text."""
    statustext = recording["statustext"]
    assert scorer.land_detected_after(statustext, 5.0) == pytest.approx(19.6)
    assert scorer.land_detected_after(statustext, 19.6) is None
    silent = {"arrival_s": np.array([19.5]), "text": np.array(["Disarming denied: not landed"])}
    assert scorer.land_detected_after(silent, 5.0) is None


def test_refused_disarms_and_heading(scorer, recording):
    refused = scorer.refused_disarms(recording["statustext"], recording["acks"])
    assert refused["statustext"] == 1 and refused["acks_seen"] == 1
    assert scorer.heading_error_deg(np.radians([44.0, 46.0, -179.0]), 45.0) == pytest.approx(
        (1 + 1 + 136) / 3, abs=0.01
    )


def test_mode_held_and_drift(scorer, recording):
    heartbeat = {
        "arrival_s": np.array([1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 9.0]),
        "custom_mode": np.array([6, 6, 5, 5, 5, 5, 5, 5, 9]) * 1.0,
    }
    assert scorer.mode_held_s(heartbeat, 5, 2.5) == pytest.approx(6.0)
    assert scorer.mode_held_s(heartbeat, 4, 2.5) == 0.0
    assert scorer.first_mode_change_after(heartbeat, 1.5) == (3.0, 5)
    assert scorer.first_mode_change_after(heartbeat, 3.5) == (9.0, 9)
    assert scorer.first_mode_change_after(heartbeat, 0.5) is None  # nothing before it
    drift = scorer.drift_after(recording["position"], 10.0, 0.5)
    assert drift["horizontal_cm"] == pytest.approx(50.0, abs=2.1)


def test_no_arming_scores_nothing(scorer, recording):
    heartbeat = dict(recording["heartbeat"], armed=np.zeros_like(recording["heartbeat"]["armed"]))
    figures = scorer.score_flight(recording["position"], heartbeat, 1.0, (1.0, 0.0, -1.0), 6.0)
    assert figures["takeoff"]["overshoot_cm"] is None and "move" not in figures


def test_identification_box(scorer, recording):
    """The synthetic flight as an identification flight, armed from the 4.5 s HEARTBEAT to
    the 20.5 s one. Its hovering span runs from 0.9 m up in the climb to 0.9 m down in
    the landing; its median point is the 1 m north it spent most of that span at, so the
    box is 1 m north (the start of the span) and 0.1 m down (the span's ends)."""
    figures = scorer.identification_box(recording["position"], recording["heartbeat"])
    assert figures["armed_s"] == pytest.approx(16.0)
    assert figures["hover_height_m"] == pytest.approx(1.0, abs=0.01)
    north, east, down = figures["excursion_n_e_d_m"]
    assert north == pytest.approx(1.0, abs=0.01) and east == 0.0
    assert down == pytest.approx(0.1, abs=0.01)


def test_a_fleet_is_judged_vehicle_by_vehicle(scorer, recording, tmp_path):
    """`--scenario fleet-kill`'s judging on two copies of the synthetic flight: v1 (the
    worker that lived) gets the ramp's checks under its own name, v2 (the killed
    worker's) is judged as an orphan — its autopilot's landing mode 1 s after the kill,
    disarmed; v3, refused by the tick budget, is shown with its reason and not judged;
    a second restart of the worker would fail the run, and any death a `fleet` run."""
    spec = importlib.util.spec_from_file_location("sitl_test", HERE / "sitl_test.py")
    harness = importlib.util.module_from_spec(spec)
    sys.modules["sitl_test"] = harness  # its dataclasses look their module up
    spec.loader.exec_module(harness)
    run = tmp_path / "run"
    for name in ("v1", "v2"):
        (run / name).mkdir(parents=True)
        for recorded in scorer.RECORDINGS:
            source = tmp_path / f"{recorded}.csv"
            if not source.exists():
                _write(source, scorer.ATTITUDE_FIELDS, [])
            (run / name / f"{recorded}.csv").write_text(source.read_text())
    beats = scorer.load_csv(run / "v2" / "heartbeat.csv")
    rows = [
        [a, 9 if a > 13.0 else 0, 0, 4, int(armed)]
        for a, armed in zip(beats["arrival_s"], beats["armed"], strict=True)
    ]
    _write(run / "v2" / "heartbeat.csv", scorer.HEARTBEAT_FIELDS, rows)
    observed = {
        "kill_s": 12.5,
        "killed_worker": {"pid": 1, "vehicles": ["v2"]},
        "worker_events": [{"event": "worker_died"}, {"event": "worker_restarted"}],
        "endings": {"v1": ["LANDED", "touched down and disarmed"], "v2": [None, None]},
        "hovering": ["v1", "v2"],
        "takeoffs_refused": {"v3": "this worker cannot answer 2 vehicles within …"},
    }
    judged = harness.judge_fleet("fleet-kill", observed, run, harness.FIRMWARES["ardupilot"])
    checks = {c["figure"]: c for c in judged["checks"]}
    assert checks["worker restarted"]["ok"] is True
    assert checks["vehicles flown"]["value"] == "2 of 3" and checks["vehicles flown"]["ok"]
    assert checks["v3: take-off refused"]["ok"] is None  # the budget's word, shown
    assert "v3: SSE (cm)" not in checks
    assert checks["v1: takeoff overshoot (cm)"]["ok"] is False  # 8 cm
    assert checks["v1: SSE (cm)"]["ok"] is True and checks["v1: ending"]["ok"] is True
    assert "v2: SSE (cm)" not in checks
    assert checks["v2: orphan landed and disarmed"]["ok"] is True
    assert checks["v2: kill to the autopilot's mode (s)"]["value"] == "1.0 (LAND)"
    assert checks["v2: kill to disarm (s)"]["value"] == pytest.approx(8.0)
    observed["worker_events"].append({"event": "worker_restarted"})
    judged = harness.judge_fleet("fleet-kill", observed, run, harness.FIRMWARES["ardupilot"])
    assert {c["figure"]: c for c in judged["checks"]}["worker restarted"]["ok"] is False
    # without a kill asked for (`fleet`), a worker's death fails the run
    judged = harness.judge_fleet("fleet", observed, run, harness.FIRMWARES["ardupilot"])
    assert {c["figure"]: c for c in judged["checks"]}["workers died"]["ok"] is False
