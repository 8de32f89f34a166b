"""clock: vehicle (lockstep) — a link blackout is seen as the real-time clock sees it.

A lockstep emulator steps through a blackout at once (nobody answers: nothing holds the
step back), so the daemon's wall clock never sees it; the vehicle's time stamps do. Found
by the fault soak (benchmarks/soak.py): a gap of more than ten periods restarted the tick
count, and the flight flew on as if the link had never gone — no stale hold, no
hand-over — the controller closing the drift of a 3 s blackout at full tilt (9.4 m/s on
an ArduPilot that had flown its last setpoint for GUID_TIMEOUT). Real processes, real UDP.
"""

from types import SimpleNamespace

from flights import fly_mission

from madrc_offboard.clock import MAX_CATCH_UP_TICKS, TickClock

HOVER = """\
takeoff_altitude: 1.0
segments:
  - hold: {duration: 20.0}
land: true
"""
ARDUPILOT = ("--autopilot", "ardupilot", "--guid-options", "8")


def _telemetry(boot_ms: int, seq: int):
    return SimpleNamespace(sample=SimpleNamespace(boot_ms=boot_ms, seq=seq), attitude_boot_ms=None)


def test_a_gap_in_the_time_stamps_is_caught_up_in_predict_only_ticks():
    clock = TickClock(0.02)
    assert clock.vehicle_ticks_due(_telemetry(1000, 1), 0, 0.0) == [True]
    assert clock.vehicle_ticks_due(_telemetry(1020, 2), 1, 0.0) == [True]
    # 3 s without a position: 149 periods passed on the vehicle, then this sample
    assert clock.vehicle_ticks_due(_telemetry(4020, 3), 2, 0.0) == [False] * 149 + [True]
    # a gap of a minute: capped (the supervisor's verdict is the same after 5 s)
    due = clock.vehicle_ticks_due(_telemetry(64020, 4), 3, 0.0)
    assert due == [False] * MAX_CATCH_UP_TICKS + [True]
    # the vehicle rebooted: its time again, no catch-up
    assert clock.vehicle_ticks_due(_telemetry(500, 5), 4, 0.0) == [True]


def test_a_short_blackout_holds_and_resumes(tmp_path):
    flight = fly_mission(tmp_path, HOVER, *ARDUPILOT, "--blackout", "15:1.0")
    assert flight.returncode == 0, flight.stderr
    phases = [r["phase"] for r in flight.control]
    assert "stale_hold" in phases  # held level through it, in vehicle time
    resumed = phases.index("stale_hold") + phases[phases.index("stale_hold") :].index("flying")
    assert resumed > phases.index("stale_hold")


def test_a_long_blackout_hands_the_vehicle_to_its_landing(tmp_path):
    """2.5 s: past stale_land_s, inside link_lost_s and ArduPilot's GUID_TIMEOUT (3 s),
    so that the vehicle is still in GUIDED_NOGPS when the link returns."""
    flight = fly_mission(tmp_path, HOVER, *ARDUPILOT, "--blackout", "15:2.5")
    assert flight.returncode == 6, flight.stdout + flight.stderr  # POSITION_LOST
    assert "no position for" in flight.stdout + flight.stderr
    modes = [r["mode"] for r in flight.truth]
    assert "LAND" in modes[modes.index("GUIDED_NOGPS") :]
    # `fly` exits once it has handed the vehicle over: the landing is the autopilot's, near
    # the hover (the last, nearly level setpoint flown through the blackout drifts ≤ 1.5 m)
    landing = [r for r in flight.truth if r["mode"] == "LAND"]
    drift = max(abs(float(r["north_m"])) + abs(float(r["east_m"])) for r in landing)
    assert drift < 3.0, drift
