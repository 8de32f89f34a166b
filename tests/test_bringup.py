"""The bring-up of issue 8 end to end, with the commands a user runs and nothing edited:
`identify --connect` → `tune --config vehicle.yaml` → `fly --config tuned.yaml`, on
emulated vehicles the default configuration does not know (tests/vehicles.py), scored
on the emulator's truth."""

import subprocess
import sys
from dataclasses import replace
from pathlib import Path

from flights import fly_identification, fly_mission, score
from vehicles import ISSUE_8, by_name

from madrc_offboard.config import load_config

UNIT_RAMP = (
    Path(__file__).resolve().parents[1] / "madrc_offboard" / "missions" / "unit-ramp.yaml"
).read_text()
GOAL_NED_M = (1.0, 0.0, -1.0)


def bring_up(tmp_path: Path, vehicle) -> tuple:
    identified = fly_identification(tmp_path / "identify", vehicle.scenario_yaml())
    assert identified.returncode == 0, identified.stderr[-2000:]
    vehicle_yaml = tmp_path / "identify" / "out" / "vehicle.yaml"
    tuned_yaml = tmp_path / "tuned.yaml"
    tune = [sys.executable, "-m", "madrc_offboard", "tune", "--config", str(vehicle_yaml)]
    tuned = subprocess.run(  # at tune's defaults (budget 600, seed 1), as a user runs it
        [*tune, "--out", str(tuned_yaml)],
        capture_output=True,
        text=True,
        timeout=900,
    )
    assert tuned.returncode == 0, tuned.stderr[-3000:]
    flight = fly_mission(
        tmp_path / "fly", UNIT_RAMP, scenario=vehicle.scenario_yaml(), config_file=tuned_yaml
    )
    assert flight.returncode == 0, flight.stderr[-2000:]
    return flight, load_config(vehicle_yaml), load_config(tuned_yaml), tuned.stdout


def test_the_issue_vehicle_flies_the_unit_ramp_after_identify_and_tune(tmp_path):
    """Issue 8's vehicle limit-cycles on the default (the guard lands it:
    test_oscillation_guard.py); brought up, the unit ramp meets the study's limits."""
    for directory in ("identify", "fly"):
        (tmp_path / directory).mkdir()
    flight, identified, tuned, table = bring_up(tmp_path, ISSUE_8)
    figures = score(flight, GOAL_NED_M)
    print(f"\nissue-8 after identify → tune → fly: {figures}\n{table}")
    assert identified.vehicle.attitude_delay_s == 0.2
    assert figures.sse_cm <= 1.0 and figures.overshoot_cm <= 5.0
    assert figures.settle_after_moving_s is not None and figures.settle_after_moving_s <= 2.5
    assert figures.tilt_std_deg <= 2.0
    assert tuned.vehicle == identified.vehicle  # tune changes gains, never the model


def test_the_paper_vehicle_with_drag_settles_within_2_s_after_bring_up(tmp_path):
    """The paper's vehicle with a linear drag of 0.1 /s: the default creeps 2.4 cm past
    the goal after arriving (2.1 s to settle); identified and tuned, ≤ 2.0 s."""
    for directory in ("identify", "fly"):
        (tmp_path / directory).mkdir()
    draggy_paper = replace(by_name("paper"), name="paper-drag", linear_drag_per_s=0.1)
    flight, identified, _, table = bring_up(tmp_path, draggy_paper)
    figures = score(flight, GOAL_NED_M)
    print(f"\npaper + drag 0.1 /s after bring-up: {figures}\n{table}")
    assert abs(identified.vehicle.drag_per_s - 0.1) <= 0.025
    assert figures.settle_after_moving_s is not None and figures.settle_after_moving_s <= 2.0
    assert figures.sse_cm <= 1.0 and figures.overshoot_cm <= 5.0
