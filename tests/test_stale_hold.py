"""A landing asked for while the position is stale: `land` and SIGTERM during the hold,
against the daemon and a lockstep emulator. The landing must begin once the position
is back — before, the phase said LANDING while the hover went on, nothing touched
down, and the daemon waited for its bound (SIGTERM: then the autopilot landed it)."""

import time

import pytest
from flights import armed_at
from services import Daemon, Emulator

from madrc_offboard import control_socket

# from the first arming: the climb to 1 m is over by 5 s; 4 s without positions, held
# level (stale_land_s raised to 6 s, so that our hold, not the autopilot, has it)
DROPOUT = (
    "autopilot:\n  dropouts_from: arming\n  position_dropouts: [{start_s: 8.0, duration_s: 4.0}]\n"
)
CONFIG = "safety: {stale_land_s: 6.0, shutdown_s: 30.0}\n"


@pytest.mark.parametrize("how", ["land", "sigterm"])
def test_a_landing_asked_during_a_stale_hold_lands_when_the_position_is_back(tmp_path, how):
    scenario = tmp_path / "dropout.yaml"
    scenario.write_text(DROPOUT)
    alpha = Emulator(tmp_path, "alpha", "--scenario", str(scenario))
    daemon = Daemon(tmp_path, {"alpha": alpha.port}, config=CONFIG).start()
    try:
        daemon.wait(lambda: daemon.vehicle("alpha")["link"] == "up", 20, "link")
        assert daemon.cli("takeoff", "--alt", "1.0").returncode == 0
        daemon.wait_phase("alpha", "stale_hold", 60)
        if how == "land":
            answer = control_socket.request(daemon.socket, {"command": "land"}, timeout_s=10.0)
            assert answer["ok"], answer
            daemon.wait_phase("alpha", "idle", 60)
            final = daemon.vehicle("alpha")
            assert final["ending"] == "LANDED", final
            code = daemon.stop()
        else:
            asked = time.monotonic()
            code = daemon.stop()
            took_s = time.monotonic() - asked
            print(f"SIGTERM in a stale hold: the daemon exited after {took_s:.1f} s")
            assert took_s < 25.0  # our landing, well inside the 30 s bound
        assert code == 0
    finally:
        daemon.stop()
        alpha.stop()
    phases = [
        e["phase"]
        for e in daemon.events()
        if e.get("event") == "phase" and e.get("vehicle") == "alpha"
    ]
    held = phases.index("stale_hold")
    assert phases[held + 1 : held + 3] == ["landing", "touchdown"], phases
    truth = alpha.truth
    assert truth[-1]["armed"] == "0" and float(truth[-1]["down_m"]) == 0.0
    airborne = [r for r in truth if float(r["down_m"]) < -0.05]
    assert {r["mode"] for r in airborne} == {"OFFBOARD"}  # landed by us, not the failsafe


# from the first arming: the take-off to 3 m climbs at 0.5 m/s from about 2 s to 8 s; the
# position lost at 4.5 s for 1.8 s
CLIMB_LOST_S, LOST_FOR_S = 4.5, 1.8


def _blind_flight(
    tmp_path, scenario_text: str, altitude_m: float, lost_s, after_s: float, land: bool = True
):
    """A take-off to ``altitude_m`` with ``scenario_text``; the truth's (time, height) rows
    and the daemon's events, once the vehicle has landed (``land``: by us, else by the
    autopilot) after the position came back at ``lost_s() + LOST_FOR_S`` (``lost_s``: from
    the truth so far)."""
    scenario = tmp_path / "blind.yaml"
    scenario.write_text(scenario_text)
    alpha = Emulator(tmp_path, "alpha", "--scenario", str(scenario))
    daemon = Daemon(tmp_path, {"alpha": alpha.port}).start()
    try:
        daemon.wait(lambda: daemon.vehicle("alpha")["link"] == "up", 20, "link")
        assert daemon.cli("takeoff", "--alt", str(altitude_m)).returncode == 0
        daemon.wait_phase("alpha", "flying", 60)

        def back() -> bool:
            rows = alpha.truth_so_far()
            lost = lost_s(rows)
            return lost is not None and float(rows[-2]["time_s"]) > lost + LOST_FOR_S + after_s

        daemon.wait(back, 90, "the position back")
        if land:
            assert daemon.cli("land").returncode == 0
        daemon.wait_phase("alpha", "idle", 60)
    finally:
        daemon.stop()
        alpha.stop()
    rows = alpha.truth
    return rows, [(float(r["time_s"]), -float(r["down_m"])) for r in rows], daemon.events()


def test_a_position_lost_in_the_climb_is_braked(tmp_path):
    """The hold brakes the vertical velocity it began with (the ESO's), at 1 m/s², on the
    model alone: held at hover alone, the climb went on at its 0.5 m/s for the whole hold
    (measured here: 0.71 m in the 1.8 s blind, braked 0.24-0.26 m; the soak of seed 1: 1.5 m)."""
    text = (
        "autopilot:\n  dropouts_from: arming\n"
        f"  position_dropouts: [{{start_s: {CLIMB_LOST_S}, duration_s: {LOST_FOR_S}}}]\n"
    )

    def lost_s(rows):
        armed = armed_at(rows)
        return None if armed is None else armed + CLIMB_LOST_S

    rows, heights, events = _blind_flight(tmp_path, text, 3.0, lost_s, 1.0)
    lost = lost_s(rows)
    at_loss = next(up for t, up in heights if t >= lost)
    blind = [up - at_loss for t, up in heights if lost <= t <= lost + LOST_FOR_S]
    print(f"lost in the climb at {at_loss:.2f} m: {min(blind):+.3f} .. {max(blind):+.3f} m blind")
    assert 0.5 < at_loss < 2.5, at_loss  # in the climb, not before nor after it
    assert "stale_hold" in [e["phase"] for e in events if e.get("event") == "phase"]
    assert max(blind) < 0.5 and min(blind) > -0.2, (min(blind), max(blind))


def test_a_stale_hold_holds_against_a_steady_push(tmp_path):
    """A 1.6 m/s² push down since boot, the hover learnt (κ): the hold holds the core's
    hover thrust, which has it (measured here: up 0.06-0.07 m at most in the 1.8 s blind)."""
    lost_at = 30.0  # since boot: the take-off is hovering by 10-20 s (a loaded machine)
    text = (
        "disturbance:\n  gusts: [{start_s: 0.0, duration_s: 1000.0, "
        "accel_ned_m_s2: [0.0, 0.0, 1.6]}]\n"
        f"autopilot:\n  position_dropouts: [{{start_s: {lost_at}, duration_s: {LOST_FOR_S}}}]\n"
    )
    _, heights, events = _blind_flight(tmp_path, text, 1.0, lambda rows: lost_at, 1.0)
    before = [up for t, up in heights if lost_at - 2.0 <= t < lost_at]
    assert before and min(before) > 0.8, "not hovering before the position was lost"
    at_loss = next(up for t, up in heights if t >= lost_at)
    blind = [up - at_loss for t, up in heights if lost_at <= t <= lost_at + LOST_FOR_S]
    print(f"a steady push: {min(blind):+.3f} .. {max(blind):+.3f} m blind")
    assert "stale_hold" in [e["phase"] for e in events if e.get("event") == "phase"]
    assert max(abs(x) for x in blind) < 0.2, (min(blind), max(blind))


def test_a_position_lost_as_a_gust_ends_goes_to_the_autopilot(tmp_path):
    """A 1.6 m/s² push down for 1.5 s (the soak's gust, seed 1), the position lost as it
    ends: the core's hover thrust is off its steady value, and a blind hold would go on
    compensating the gust — held, this climbed 2.79 m in the 1.8 s blind (the soak's
    two PX4 vehicles: 2.3 and 4.4 m in 2 s, past the 4 m ceiling). The autopilot's
    landing has it instead."""
    lost_at, gust_s = 30.0, 1.5  # since boot: hovering by 10-20 s (a loaded machine)
    text = (
        f"disturbance:\n  gusts: [{{start_s: {lost_at - gust_s}, duration_s: {gust_s}, "
        "accel_ned_m_s2: [0.0, 0.0, 1.6]}]\n"
        f"autopilot:\n  position_dropouts: [{{start_s: {lost_at}, duration_s: {LOST_FOR_S}}}]\n"
    )
    _, heights, events = _blind_flight(tmp_path, text, 1.0, lambda rows: lost_at, 1.0, False)
    before = [up for t, up in heights if lost_at - gust_s - 1.0 <= t < lost_at - gust_s]
    assert before and min(before) > 0.8, "not hovering before the gust"
    at_loss = next(up for t, up in heights if t >= lost_at)
    blind = [up - at_loss for t, up in heights if lost_at <= t <= lost_at + LOST_FOR_S]
    print(f"lost as a gust ends: {min(blind):+.3f} .. {max(blind):+.3f} m blind")
    (ended,) = [e for e in events if e.get("event") == "flight_ended"]
    assert ended["ending"] == "POSITION_LOST" and "off its steady value" in ended["reason"]
    assert "stale_hold" not in [e["phase"] for e in events if e.get("event") == "phase"]
    assert max(blind) < 0.5, max(blind)
