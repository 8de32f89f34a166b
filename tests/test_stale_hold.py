"""A landing asked for while the position is stale: `land` and SIGTERM during the hold,
against the daemon and a lockstep emulator. The landing must begin once the position
is back — before, the phase said LANDING while the hover went on, nothing touched
down, and the daemon waited for its bound (SIGTERM: then the autopilot landed it)."""

import time

import pytest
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


# a 1.6 m/s² push down for 1.5 s (the soak's gust, seed 1), the position lost for 1.8 s
# as it ends; or a push on since boot, which the hover of 10 s and more has learned.
# Simulated time since boot: the take-off is airborne by 10 s
LOST_S, LOST_FOR_S, GUST_FOR_S = 21.5, 1.8, 1.5


@pytest.mark.parametrize("gust", ["ends as the position is lost", "stays on"])
def test_a_stale_hold_neither_climbs_nor_sinks_after_a_gust(tmp_path, gust):
    """The hold's thrust is the steady hover thrust: most of a gust's compensation that
    the core had when the position was lost is not held after the gust has gone, while a
    push that stays on is still held against. Measured here: the gust ending, 2.79 m of
    climb in the 1.8 s blind with the core's hover thrust held (the soak's two PX4
    vehicles: 2.3 and 4.4 m in 2 s), 1.24 m with the steady one; the push staying on,
    +0.03 and -0.01 m. What is left is the 0.3 s flown on the model before the hold
    (safety.stale_position_s) and the gust's share of the low-pass."""
    ends = gust.startswith("ends")
    start_s, duration_s = (LOST_S - GUST_FOR_S, GUST_FOR_S) if ends else (0.0, 1000.0)
    scenario = tmp_path / "gust.yaml"
    scenario.write_text(
        "disturbance:\n"
        f"  gusts: [{{start_s: {start_s}, duration_s: {duration_s}, "
        "accel_ned_m_s2: [0.0, 0.0, 1.6]}]\n"
        f"autopilot:\n  position_dropouts: [{{start_s: {LOST_S}, duration_s: {LOST_FOR_S}}}]\n"
    )
    alpha = Emulator(tmp_path, "alpha", "--scenario", str(scenario))
    daemon = Daemon(tmp_path, {"alpha": alpha.port}).start()
    try:
        daemon.wait(lambda: daemon.vehicle("alpha")["link"] == "up", 20, "link")
        assert daemon.cli("takeoff", "--alt", "1.0").returncode == 0
        daemon.wait(
            lambda: any(
                float(r["time_s"]) > LOST_S + LOST_FOR_S + 1.0 for r in alpha.truth_so_far()
            ),
            90,
            "the position back",
        )
        assert daemon.cli("land").returncode == 0
        daemon.wait_phase("alpha", "idle", 60)
    finally:
        daemon.stop()
        alpha.stop()
    truth = alpha.truth
    rows = [(float(r["time_s"]), -float(r["down_m"])) for r in truth]
    before = [up for t, up in rows if LOST_S - GUST_FOR_S - 1.0 <= t < LOST_S - GUST_FOR_S]
    assert before and min(before) > 0.8, "not hovering before the gust"
    at_loss = next(up for t, up in rows if t >= LOST_S)
    blind = [up - at_loss for t, up in rows if LOST_S <= t <= LOST_S + LOST_FOR_S]
    print(f"gust {gust}: {min(blind):+.3f} .. {max(blind):+.3f} m while blind")
    phases = [e["phase"] for e in daemon.events() if e.get("event") == "phase"]
    assert "stale_hold" in phases
    if ends:
        assert max(blind) < 1.6, max(blind)
    assert min(blind) > -0.3, min(blind)
