"""`fly` against the lockstep emulator when the vehicle is not the model or the telemetry
is not whole: other components on the link, positions or attitudes that stop for a
while, a heavier or lighter vehicle, a weaker thrust map. Scored on the emulator's truth.

Dropouts are timed from the first arming (``dropouts_from: arming``): in lockstep
everything after arming repeats, however long the processes took to start.
"""

import json

import numpy as np
import pytest
from flights import armed_at, fly_mission, move_start, score, truth_arrays

RAMP = """takeoff_altitude: 1.0
segments:
  - hold: {duration: 1.0}
  - ramp: {to: [1.0, 0.0, -1.0], speed: 1.0}
  - hold: {duration: 4.0}
land: true
"""
HOVER = """takeoff_altitude: 1.0
segments:
  - hold: {duration: 8.0}
land: true
"""
QUIET = "noise: {position_m: 0.0, attitude_rad: 0.0}\n"


def _mode_rows(flight, start_s: float, end_s: float) -> list[dict]:
    return [r for r in flight.truth if start_s <= float(r["time_s"]) < end_s]


def _tilt_deg(flight, start_s: float, end_s: float) -> float:
    t, _, roll, pitch = truth_arrays(flight)
    window = (t >= start_s) & (t < end_s)
    return float(np.degrees(np.max(np.arccos(np.cos(roll[window]) * np.cos(pitch[window])))))


@pytest.mark.parametrize("kind", ["gimbal", "companion"])
def test_other_components_heartbeats_do_not_end_the_flight(tmp_path, kind):
    """A gimbal (autopilot field INVALID) or a companion computer (claiming the
    autopilot's autopilot field) on the vehicle's system sends HEARTBEATs with base_mode
    0 beside the autopilot's. Taken for the autopilot's, one of them read as a disarm
    and ended the flight DISARMED with the setpoints stopped."""
    flight = fly_mission(
        tmp_path,
        RAMP,
        scenario=f"autopilot:\n  other_components: [{{component_id: 154, type: {kind}}}]\n",
    )
    assert flight.returncode == 0, flight.stderr
    assert "LANDED" in flight.stdout
    assert flight.truth[-1]["armed"] == "0" and float(flight.truth[-1]["down_m"]) == 0.0


def test_a_position_dropout_freezes_the_mission_and_resumes_from_the_vehicle(tmp_path):
    """Positions stop for 1.5 s in the hover just before the ramp: level hold with the
    mission's reference frozen, then the rest of the hold and the ramp, from where the
    vehicle is. A reference that went on advancing during the hold had started the ramp
    1.5 s before the position came back and arrived as a step past the TD: the tilt sat
    at its 30° limit, the ramp settled 3.0 s after moving, 8.2 cm cross-track. Frozen:
    12.3-13.7° on the return (the observers' catch-up), then 1.24-1.26 s and 0.8-0.9 cm."""
    flight = fly_mission(
        tmp_path,
        RAMP,
        scenario="autopilot:\n  dropouts_from: arming\n"
        "  position_dropouts: [{start_s: 3.5, duration_s: 1.5}]\n",
    )
    assert flight.returncode == 0, flight.stderr
    dropout_s = armed_at(flight.truth) + 3.5
    back_s = dropout_s + 1.5
    phases = [r["phase"] for r in flight.control]
    assert "stale_hold" in phases
    # the ramp's raw reference leaves the hover point (the return to it moves it by mm)
    ramp_s = next(
        float(r["vehicle_time_s"])
        for r in flight.control
        if r["raw_n"] and float(r["raw_n"]) > 0.05
    )
    assert ramp_s > back_s + 0.5, (ramp_s, back_s)  # the ramp waited for the hold to be over
    tilt = _tilt_deg(flight, back_s, ramp_s)
    figures = score(flight, [1.0, 0.0, -1.0], start_time_s=ramp_s - 0.1)
    print(f"position back before the ramp: commanded tilt max {tilt:.1f}° until it; {figures}")
    assert tilt < 20.0
    assert figures.sse_cm < 1.0 and figures.overshoot_cm < 5.0
    assert figures.settle_after_moving_s is not None and figures.settle_after_moving_s < 2.5
    assert flight.truth[-1]["armed"] == "0"


def test_a_position_dropout_while_landing_lands(tmp_path):
    """Positions stop for 1 s during the descent: level hold, then the landing goes on
    from where the vehicle is, touches down and disarms. The dropout starts 7.0 s after
    arming, about 1.4 s into the descent (which lasts 2.7 s, and starts a few hundred ms
    earlier or later with the arming's round trip): at 7.5 s a loaded CI run touched
    down 0.2 s into the dropout, before safety.stale_position_s (0.3 s) began the hold."""
    flight = fly_mission(
        tmp_path,
        HOVER.replace("8.0", "1.0"),
        scenario="autopilot:\n  dropouts_from: arming\n"
        "  position_dropouts: [{start_s: 7.0, duration_s: 1.0}]\n",
    )
    assert flight.returncode == 0, flight.stderr
    landing_s = flight.phase_start("landing")
    dropout_s = armed_at(flight.truth) + 7.0
    assert landing_s < dropout_s, (landing_s, dropout_s)
    phases = [r["phase"] for r in flight.control]
    held = phases.index("stale_hold")
    assert "landing" in phases[held:] and "touchdown" in phases[held:]
    assert "LANDED" in flight.stdout
    assert flight.truth[-1]["armed"] == "0" and float(flight.truth[-1]["down_m"]) == 0.0


def test_the_stale_hold_holds_a_vehicle_with_a_weak_thrust_map(tmp_path):
    """Thrust scale 0.8 (κ = 0.8): 1.5 s without positions in the hover, held level at
    the hover thrust the core has learnt. With the shell's own κ (the specific thrust
    taken as g) the hold's thrust was 4 % too high (0.505 for 0.485): it climbed at
    +0.18 m/s² over the hold; now 0.00 m/s²."""
    flight = fly_mission(
        tmp_path,
        HOVER,
        scenario=QUIET + "vehicle: {thrust_scale: 0.8}\nautopilot:\n  dropouts_from: arming\n"
        "  position_dropouts: [{start_s: 9.0, duration_s: 1.5}]\n",
    )
    assert flight.returncode == 0, flight.stderr
    start = armed_at(flight.truth) + 9.0
    t, p, _, _ = truth_arrays(flight)
    held = (t >= start + 0.3) & (t < start + 1.5)  # after stale_position_s: level at hover
    assert {r["phase"] for r in flight.control if r["phase"] == "stale_hold"}
    # down(t) = d0 + v0 t + a t²/2 over the hold: a from a quadratic fit
    accel_up = -2.0 * np.polyfit(t[held] - t[held][0], p[held, 2], 2)[0]
    print(f"stale hold at thrust scale 0.8: vertical acceleration {accel_up:+.3f} m/s² (up)")
    assert abs(accel_up) < 0.05


@pytest.mark.parametrize(
    ("vehicle", "label"),
    [
        ("mass_kg: 0.8625", "mass +25 %"),
        ("mass_kg: 0.5175", "mass -25 %"),
        ("thrust_scale: 0.8", "thrust x0.8"),
    ],
)
def test_a_vehicle_unlike_the_model_flies_the_unit_ramp(tmp_path, vehicle, label):
    """The daemon's configuration says 0.69 kg and Fig. 11's map; the vehicle is 25 %
    heavier, 25 % lighter, or gives 80 % of the mapped thrust. κ is learnt in the
    hover; the take-off and the ramp stay within the paper's figures."""
    flight = fly_mission(tmp_path, RAMP, scenario=f"vehicle: {{{vehicle}}}\n")
    assert flight.returncode == 0, flight.stderr
    t, p, _, _ = truth_arrays(flight)
    climb = (t >= flight.phase_start("flying")) & (t < move_start(flight))
    takeoff_overshoot_cm = 100.0 * max(0.0, -1.0 - float(np.min(p[climb, 2])))
    figures = score(flight, [1.0, 0.0, -1.0])
    print(f"{label}: take-off overshoot {takeoff_overshoot_cm:.1f} cm; ramp {figures}")
    assert takeoff_overshoot_cm < 5.0
    assert figures.sse_cm < 2.0
    assert figures.settle_after_moving_s is not None and figures.settle_after_moving_s < 2.5
    assert figures.overshoot_cm < 5.0
    assert flight.truth[-1]["armed"] == "0"


def test_attitudes_that_stop_while_positions_come_fall_back_to_the_model(tmp_path):
    """ATTITUDE stops for 1.5 s as the ramp starts (a refused or starved stream), the
    positions go on. Past safety.attitude_stale_s the model's attitude carries the
    predictor, counted and said once; before, the last, tilted, attitude was taken as
    measured on every tick."""
    flight = fly_mission(
        tmp_path,
        RAMP,
        scenario="autopilot:\n  dropouts_from: arming\n"
        "  attitude_dropouts: [{start_s: 5.4, duration_s: 1.5}]\n",
    )
    assert flight.returncode == 0, flight.stderr
    meta = json.loads((flight.log_directory / "meta.json").read_text())
    # 1.5 s less the 0.2 s of grace, at 50 Hz
    assert 55 <= meta["counters"]["attitude_stale_ticks"] <= 70, meta["counters"]
    stale = [json.loads(line) for line in flight.stderr.splitlines() if "attitude_stale" in line]
    assert len(stale) == 1 and stale[0]["level"] == "warning"
    figures = score(flight, [1.0, 0.0, -1.0])
    print(f"attitudes stopped during the ramp: {figures}")
    assert figures.sse_cm < 1.0
    assert figures.overshoot_cm < 5.0
    assert figures.settle_after_moving_s is not None and figures.settle_after_moving_s < 2.5
