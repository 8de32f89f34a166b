"""The oscillation guard in flight (issue 8): `fly` of the unit ramp with the default
configuration on the bring-up issue's vehicle, against the lockstep emulator — real
processes, real UDP — scored from the emulator's ground truth."""

import json
import math
from pathlib import Path

import numpy as np
import pytest
from flights import fly_mission, move_start, truth_arrays
from services import Daemon, Emulator
from vehicles import ISSUE_8

from madrc_offboard import control_socket
from madrc_offboard.config import load_config
from madrc_offboard.fly import EXIT_CODES
from madrc_offboard.mission import load_mission, mission_to_json
from madrc_offboard.supervisor import Ending

SAFETY = load_config(None).safety
SIM_BRIDGE = Path(__file__).resolve().parents[1] / "sim_bridge"
UNIT_RAMP = (
    Path(__file__).resolve().parents[1] / "madrc_offboard/missions/unit-ramp.yaml"
).read_text()
# with the default gains the unit ramp limit-cycles (issue 8: tilt std 16.6–24.8°)
ISSUE_VEHICLE = ISSUE_8.scenario_yaml()


def _tilt_std_deg(t, roll, pitch, start_s, end_s):
    window = (t >= start_s) & (t < end_s)
    return math.degrees(math.sqrt(np.var(roll[window]) + np.var(pitch[window])))


def test_the_guard_lands_the_limit_cycling_vehicle_with_the_reason(tmp_path):
    flight = fly_mission(tmp_path, UNIT_RAMP, scenario=ISSUE_VEHICLE)
    # the ending, its exit code and the one-line reason
    assert flight.returncode == EXIT_CODES[Ending.OSCILLATION] == 13, flight.stderr[-3000:]
    last = flight.stderr.strip().splitlines()[-1]
    assert last.startswith("fly: OSCILLATION after ") and "sustained oscillation" in last, last
    assert "touched down and disarmed" in last
    meta = json.loads((flight.log_directory / "meta.json").read_text())
    assert meta["ending"] == "OSCILLATION" and "conservative gains" in meta["reason"]
    # the structured event with the measured figures
    (event,) = [
        json.loads(line) for line in flight.stderr.splitlines() if '"event": "oscillation"' in line
    ]
    assert event["level"] == "warning" and event["mission_stopped"] is True
    assert event["tilt_rms_deg"] > SAFETY.oscillation_tilt_rms_deg
    assert event["reversals"] >= SAFETY.oscillation_reversals
    assert event["kp"][:2] == [1.0, 1.0]  # core.conservative's horizontal gains
    # when: a few seconds into the move; the hold ran its time, then the landing began
    t, p, roll, pitch = truth_arrays(flight)
    ramp_s = move_start(flight)
    landing_s = flight.phase_start("landing")
    trip_s = landing_s - SAFETY.oscillation_hold_s
    before = _tilt_std_deg(t, roll, pitch, trip_s - 2.0, trip_s)
    # the hold's first second brakes the swing it caught; its last two are the hold
    during = _tilt_std_deg(t, roll, pitch, trip_s + 1.0, landing_s)
    flying = t >= ramp_s
    overshoot_cm = 100.0 * (p[flying, 0].max() - 1.0)
    armed = np.array([r["armed"] == "1" for r in flight.truth])
    disarmed_s = float(t[np.flatnonzero(armed)[-1] + 1])
    print(
        f"guard: tripped {trip_s - ramp_s:.2f} s after the ramp began; commanded tilt std "
        f"{before:.1f}° in the 2 s before, {during:.2f}° in the hold's last 2 s; overshoot "
        f"{overshoot_cm:.1f} cm; disarmed {disarmed_s - trip_s:.2f} s after the trip"
    )
    assert 0.0 < trip_s - ramp_s < 5.0  # measured 3.4 s
    assert before > 10.0  # it was limit-cycling (measured 18°) …
    assert during < 4.0  # … and on the conservative gains it stopped (measured 2.2°)
    # the hold ends near its point, and the vehicle came down by our controller, disarmed
    hold_end = (t >= landing_s - 0.5) & (t < landing_s)
    assert np.max(np.linalg.norm(p[hold_end, :2] - [1.0, 0.0], axis=1)) < 0.05
    assert p[-1, 2] == pytest.approx(0.0, abs=1e-6) and flight.truth[-1]["armed"] == "0"
    airborne = [r for r in flight.truth if float(r["down_m"]) < -0.05]
    assert {r["mode"] for r in airborne} == {"OFFBOARD"}


TWO_SINES = """\
takeoff_altitude: 1.0
segments:
  - hold: {duration: 2.0}
  - sine: {axis: y, amplitude: 1.0, omega: 1.0, periods: 2}
  - sine: {axis: x, amplitude: 1.0, omega: 0.5, periods: 1}
  - hold: {duration: 2.0}
land: true
"""


def test_sines_across_the_blowers_jet_do_not_trip_it(tmp_path):
    """The hardest tilt pattern we fly on purpose: the paper's Section 5 test bed (the
    blower, 20 % heavier, 2.5° zero-drift, a lossy link), sines crossing the jet twice a
    period, so that the lean into it swings. It lands normally, and the detector's
    largest reversal count (meta.json) stays two below the threshold (measured 3 of 5)."""
    scenario = (SIM_BRIDGE / "scenarios" / "windy-hummingbird.yaml").read_text()
    flight = fly_mission(tmp_path, TWO_SINES, scenario=scenario)
    assert flight.returncode == 0, flight.stderr[-3000:]
    peak = json.loads((flight.log_directory / "meta.json").read_text())["oscillation_peak"]
    print(f"blower sines: oscillation peak {peak}")
    assert peak["reversals"] <= SAFETY.oscillation_reversals - 2


def test_the_daemon_guard_stops_the_mission_holds_and_lands(tmp_path):
    """`serve` flying the same vehicle: a mission started over the control socket is
    stopped by the guard, another is refused during the hold, and the vehicle lands and
    disarms with the ending and reason in `status`."""
    scenario = tmp_path / "issue-vehicle.yaml"
    scenario.write_text(ISSUE_VEHICLE)
    mission_file = tmp_path / "ramp.yaml"
    mission_file.write_text(UNIT_RAMP.replace("land: true", "land: false"))
    mission = {"command": "mission_start", "mission": mission_to_json(load_mission(mission_file))}
    alpha = Emulator(tmp_path, "alpha", "--scenario", str(scenario))
    # a long hold, so that the refusal during it is always seen (3 s of vehicle time at
    # up to 3× real time could pass before status is asked)
    daemon = Daemon(tmp_path, {"alpha": alpha.port}, config="safety: {oscillation_hold_s: 20.0}\n")
    try:
        daemon.start()
        daemon.wait(lambda: daemon.vehicle("alpha")["link"] == "up", 20, "link")
        assert daemon.cli("takeoff", "--alt", "1.0").returncode == 0

        def hovering() -> bool:  # the climb over (the take-off returns before)
            alpha_status = daemon.vehicle("alpha")
            return (
                alpha_status["phase"] == "flying"
                and abs(alpha_status["position_ned_m"][2] + 1.0) < 0.05
                and abs(alpha_status["velocity_ned_m_s"][2]) < 0.05
            )

        daemon.wait(hovering, 60, "hover")
        started = control_socket.request(daemon.socket, mission, timeout_s=10.0)
        assert started["ok"], started
        daemon.wait(lambda: daemon.vehicle("alpha")["mission"] is None, 60, "the guard")
        assert daemon.vehicle("alpha")["phase"] == "flying"  # the hold: nothing new
        refused = control_socket.request(daemon.socket, mission, timeout_s=10.0)
        assert not refused["ok"] and "holding after an oscillation" in str(refused), refused
        print(f"during the hold, a mission: {refused}")
        daemon.wait(lambda: daemon.vehicle("alpha")["phase"] == "idle", 60, "landed")
        final = daemon.vehicle("alpha")
        assert final["ending"] == "OSCILLATION" and "sustained oscillation" in final["reason"]
        assert "touched down" in final["reason"]
    finally:
        assert daemon.stop() == 0
        alpha.stop()
    events = [e for e in daemon.events() if e.get("event") == "oscillation"]
    assert len(events) == 1 and events[0]["reversals"] >= SAFETY.oscillation_reversals
    truth = alpha.truth
    assert float(truth[-1]["down_m"]) == 0.0 and truth[-1]["armed"] == "0"
