"""`madrc-offboard fly` against the emulator (real processes, real UDP, lockstep), scored
from the emulator's ground truth: the issue's flights, both autopilot flavours."""

import math

import numpy as np
import pytest
from flights import fly_mission, score, truth_arrays

RAMP = """\
takeoff_altitude: 1.0
segments:
  - hold: {duration: 3.0}
  - ramp: {to: [1.0, 0.0, -1.0], speed: 1.0}
  - hold: {duration: 5.0}
land: true
"""


def _landed(flight):
    assert flight.returncode == 0, flight.stderr[-2000:]
    assert "LANDED" in flight.stdout
    _, p, _, _ = truth_arrays(flight)
    assert p[-1, 2] == pytest.approx(0.0, abs=1e-6)  # back on the ground
    assert flight.truth[-1]["armed"] == "0"


@pytest.mark.parametrize("flavour", ["px4", "ardupilot"])
def test_unit_ramp(tmp_path, flavour):
    flags = ["--autopilot", flavour] + (["--guid-options", "8"] if flavour == "ardupilot" else [])
    flight = fly_mission(tmp_path, RAMP, *flags)
    _landed(flight)
    s = score(flight, (1.0, 0.0, -1.0))
    print(flavour, s)
    assert s.settle_after_moving_s is not None and s.settle_after_moving_s <= 2.0, s
    assert s.sse_cm <= 1.0 and s.overshoot_cm <= 5.0, s
    assert s.tilt_std_deg <= 2.0, s
    assert (flight.log_directory / "flight.tlog").stat().st_size > 10_000


def test_ardupilot_without_guid_options_bit_3_is_refused(tmp_path):
    flight = fly_mission(tmp_path, RAMP, "--autopilot", "ardupilot")
    assert flight.returncode == 3
    lines = flight.stderr.strip().splitlines()
    assert "GUID_OPTIONS = 0 lacks bit 3 (8)" in lines[-1]
    _, p, _, _ = truth_arrays(flight)
    assert np.all(p[:, 2] == 0.0) and all(r["armed"] == "0" for r in flight.truth)


def test_diagonal_at_heading_45_stays_on_the_line(tmp_path):
    mission = RAMP.replace("[1.0, 0.0, -1.0]", "[1.0, 1.0, -1.0]")
    flight = fly_mission(tmp_path, mission, "--yaw-deg", "45")
    _landed(flight)
    s = score(flight, (1.0, 1.0, -1.0))
    print(s)
    assert s.cross_track_cm <= 3.0, s
    assert s.settle_after_moving_s is not None and s.settle_after_moving_s <= 2.0, s
    assert s.sse_cm <= 1.0 and s.overshoot_cm <= 5.0 and s.tilt_std_deg <= 2.0, s
    headings = [float(r["yaw_rad"]) for r in flight.truth[-200:]]
    assert np.mean(headings) == pytest.approx(math.radians(45), abs=0.02)


@pytest.mark.parametrize(
    ("flags", "name"),
    [(["--zero-drift-deg", "0,2.5"], "zero-drift"), (["--disturbance", "0.5,0,0"], "disturbance")],
)
def test_diagonal_with_drift_or_disturbance(tmp_path, flags, name):
    mission = RAMP.replace("[1.0, 0.0, -1.0]", "[1.0, 1.0, -1.0]")
    flight = fly_mission(tmp_path, mission, "--yaw-deg", "45", *flags)
    _landed(flight)
    s = score(flight, (1.0, 1.0, -1.0))
    print(name, s)
    assert s.sse_cm <= 2.0, s
    assert s.cross_track_cm <= 3.0, s


def test_sine_cross_and_along_track(tmp_path):
    mission = """\
takeoff_altitude: 1.0
segments:
  - hold: {duration: 3.0}
  - sine: {axis: y, amplitude: 1.0, omega: 1.0, periods: 1}
  - hold: {duration: 2.0}
land: true
"""
    flight = fly_mission(tmp_path, mission)
    _landed(flight)
    t, p, _, _ = truth_arrays(flight)
    from flights import move_start

    t0 = move_start(flight)
    window = (t >= t0) & (t < t0 + 2 * math.pi)
    start = p[np.searchsorted(t, t0)]
    cross = np.abs(p[window, 0] - start[0])  # y = sin(t) moves east only: north is across
    along = np.abs(p[window, 1] - (start[1] + np.sin(t[window] - t0)))
    print(
        f"sine: cross-track max {100 * cross.max():.2f} cm, along-track max {100 * along.max():.1f} cm"
    )
    # Cross-track: issue 4 asks <= 3 cm, the paper's experiment < 4 cm (Fig. 21c). Measured
    # 0.46-0.57 cm (DOB-P-P flying the same mission: 1.21 cm), so the bound is 1 cm.
    assert cross.max() <= 0.010
    # Along-track: neither the issue nor the paper gives a number; the paper says MADRC's is
    # smaller than DOB-P-P's (Fig. 21b), the price of tracking an unknown reference through the
    # TD. Measured 36.2-36.4 cm, the vehicle about 0.34 s behind the sine; DOB-P-P on the same
    # mission: 62.5 cm. The bound, 50 cm (1.4x), stays below DOB-P-P's figure.
    assert along.max() <= 0.50
    assert np.ptp(p[window, 1]) > 1.8  # it really flew the sine


def test_raw_step(tmp_path):
    mission = RAMP.replace(
        "ramp: {to: [1.0, 0.0, -1.0], speed: 1.0}", "step: {to: [1.0, 0.0, -1.0]}"
    )
    flight = fly_mission(tmp_path, mission)
    _landed(flight)
    s = score(flight, (1.0, 0.0, -1.0))
    print(s)
    assert s.overshoot_cm <= 5.0 and s.sse_cm <= 1.0, s


def test_a_lossy_link_retries_commands_and_still_flies(tmp_path):
    """15 % of datagrams lost each way: ACKs and positions go missing; commands are resent
    (or confirmed from HEARTBEAT), ticks without a sample predict, and the flight lands."""
    flight = fly_mission(
        tmp_path, RAMP, scenario="link:\n  uplink: {loss: 0.15}\n  downlink: {loss: 0.15}\n"
    )
    _landed(flight)
    predict_only = sum(1 for r in flight.control if r["fresh"] == "0" and r["phase"] == "flying")
    print(
        f"lossy link: {predict_only} ticks without a fresh position, {score(flight, (1.0, 0.0, -1.0))}"
    )
    assert predict_only > 50  # it really lost samples, and flew on
    s = score(flight, (1.0, 0.0, -1.0))
    assert s.sse_cm <= 2.0 and s.overshoot_cm <= 5.0, s


def test_commands_never_answered_refuse_the_flight(tmp_path):
    """Nothing reaches the vehicle: each command is sent 1 + command_retries times, then the
    flight is refused with that reason, exit 3, and the vehicle never armed."""
    flight = fly_mission(
        tmp_path,
        RAMP,
        config="flight: {command_timeout_s: 0.2, command_retries: 2}\n",
        scenario="link:\n  uplink: {loss: 1.0}\n",
    )
    assert flight.returncode == 3, flight.stderr[-2000:]
    assert "DO_SET_MODE OFFBOARD: no answer after 3 attempts" in flight.stderr
    assert all(r["armed"] == "0" for r in flight.truth)


HOP = """\
takeoff_altitude: 0.5
segments:
  - hold: {duration: 1.0}
land: true
"""


def test_a_slow_landing_touches_down_before_disarming(tmp_path):
    """At 0.1 m/s the vehicle crosses the touchdown height band slower than the touchdown
    speed, still in the air: touchdown is when the ground holds it up, not before (before
    the fix our disarm was refused "not landed" and the flight never ended)."""
    flight = fly_mission(tmp_path, HOP, config="flight: {land_speed_m_s: 0.1}\n")
    _landed(flight)
    assert "disarm_refused" not in flight.stderr, flight.stderr[-2000:]
    assert "Disarming denied" not in flight.stderr
    disarmed = next(i for i, r in enumerate(flight.truth) if i and r["armed"] == "0")
    assert float(flight.truth[disarmed]["down_m"]) == 0.0  # on the ground when disarmed


def test_disarm_waits_for_a_slower_land_detector(tmp_path):
    """The autopilot's land detector takes 2.5 s and it never disarms itself: our disarm
    waits for its ON_GROUND (EXTENDED_SYS_STATE) and is accepted the first time — before
    issue 7 it was sent at once, refused ("Disarming denied: not landed") and resent."""
    flight = fly_mission(
        tmp_path, HOP, scenario="autopilot: {land_detect_s: 2.5, disarm_after_landing_s: 0.0}\n"
    )
    _landed(flight)
    assert "disarm_refused" not in flight.stderr, flight.stderr[-3000:]
    assert "Disarming denied" not in flight.stderr
    lifted = next(i for i, r in enumerate(flight.truth) if float(r["down_m"]) < -0.1)
    grounded = next(float(r["time_s"]) for r in flight.truth[lifted:] if float(r["down_m"]) >= 0.0)
    disarmed = next(float(r["time_s"]) for r in flight.truth[lifted:] if r["armed"] == "0")
    print(f"slow land detector: disarmed {disarmed - grounded:.2f} s after ground contact")
    assert 2.5 <= disarmed - grounded <= 5.0


def test_a_disarm_refused_for_long_goes_to_the_autopilots_landing(tmp_path):
    """Its land detector needs 13 s: after flight.land_detect_s (4 s) waiting for it, no
    DISARM is sent (it would be refused), the autopilot's own landing mode is told to
    finish (it disarms when its detector agrees) and the flight ends NOT_DISARMED at
    10 s; the vehicle stays down. Before: refused DISARMs each second for 10 s."""
    flight = fly_mission(
        tmp_path,
        HOP,
        scenario="autopilot: {land_detect_s: 13.0, disarm_after_landing_s: 0.0, "
        "disarm_refused_result: denied}\n",
    )
    assert flight.returncode == 11, flight.stderr[-2000:]  # not disarmed: not a clean end
    assert "land detector had not agreed after 10 s" in flight.stderr.strip().splitlines()[-1]
    assert '"disarm_refused"' not in flight.stderr and "Disarming denied" not in flight.stderr
    landed = next(i for i, r in enumerate(flight.truth) if r["mode"] == "AUTO.LAND")
    assert all(float(r["down_m"]) == 0.0 for r in flight.truth[landed:])


def test_a_slow_land_detector_is_left_to_the_autopilots_landing_mode(tmp_path):
    """Its land detector needs 6 s, longer than flight.land_detect_s (4 s): its own
    landing mode is given the vehicle on the ground, disarms it once the detector agrees,
    and that is a landing (exit 0) without a DISARM refused."""
    flight = fly_mission(
        tmp_path, HOP, scenario="autopilot: {land_detect_s: 6.0, disarm_after_landing_s: 0.0}\n"
    )
    _landed(flight)
    assert "its landing mode disarmed it" in flight.stdout, flight.stdout
    assert '"disarm_refused"' not in flight.stderr and "Disarming denied" not in flight.stderr
