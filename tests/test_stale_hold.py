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
