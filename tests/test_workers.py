"""The vehicles sharded over worker processes (issue 9): one daemon, one socket, a
worker per share; a worker killed mid-flight is restarted, its vehicle handled as an
orphan, and the other worker's vehicles fly on. Real processes, real UDP, lockstep
emulators; the emulators' truth says what the vehicles did."""

import os
import signal
import time

from services import Daemon


def _hovering(vehicle: dict, altitude_m: float) -> bool:
    return vehicle["phase"] == "flying" and abs(vehicle["position_ned_m"][2] + altitude_m) < 0.05


def test_a_killed_worker_is_restarted_and_the_other_flies_on(tmp_path, vehicles):
    # PX4's offboard-loss failsafe after 5 s: the restarted worker's orphan rule comes first
    (tmp_path / "slow-failsafe.yaml").write_text("autopilot: {offboard_loss_s: 5.0}\n")
    alpha = vehicles("alpha", "--scenario", str(tmp_path / "slow-failsafe.yaml"))
    bravo = vehicles("bravo")
    daemon = Daemon(tmp_path, {"alpha": alpha.port, "bravo": bravo.port}, service="workers: 2")
    daemon.start()
    try:
        daemon.wait(lambda: all(v["link"] == "up" for v in daemon.status()["vehicles"]), 20)
        workers = daemon.status()["service"]["workers"]
        assert [w["vehicles"] for w in workers] == [["alpha"], ["bravo"]]
        assert len({w["pid"] for w in workers} | {daemon.process.pid}) == 3
        assert daemon.cli("takeoff", "--alt", "1.0").returncode == 0
        daemon.wait(
            lambda: all(_hovering(v, 1.0) for v in daemon.status()["vehicles"]), 90, "hovering"
        )
        bravo_setpoints = daemon.vehicle("bravo")["counters"]["setpoints_sent"]
        os.kill(workers[0]["pid"], signal.SIGKILL)
        killed_at = time.monotonic()
        seen = []
        while time.monotonic() - killed_at < 4.0:  # bravo, polled through its own worker
            seen.append(daemon.vehicle("bravo"))
            time.sleep(0.2)
        assert all(_hovering(v, 1.0) for v in seen), seen
        assert seen[-1]["counters"]["setpoints_sent"] > bravo_setpoints + 50
        daemon.wait(
            lambda: (
                daemon.status()["service"]["workers"][0]["alive"]
                and daemon.status()["service"]["workers"][0]["restarts"] == 1
            ),
            30,
            "worker 0 restarted",
        )
        # the new worker finds alpha armed in OFFBOARD: an orphan, its autopilot lands it
        daemon.wait(lambda: daemon.vehicle("alpha")["phase"] in ("foreign", "idle"), 30)
        daemon.wait(lambda: not daemon.vehicle("alpha")["armed"], 60, "alpha landed")
        assert _hovering(daemon.vehicle("bravo"), 1.0)
        assert daemon.cli("land", "--vehicle", "bravo").returncode == 0
        daemon.wait_phase("bravo", "idle", 60)
    finally:
        assert daemon.stop() == 0
    events = daemon.events()
    died = next(e for e in events if e["event"] == "worker_died")
    assert died["worker"] == 0 and died["died"] == "killed by signal 9"
    assert died["vehicles"] == ["alpha"]
    assert any(e["event"] == "orphan_landing" and e.get("vehicle") == "alpha" for e in events)
    alpha_truth, bravo_truth = alpha.truth, bravo.truth
    assert "AUTO.LAND" in {r["mode"] for r in alpha_truth}
    assert alpha_truth[-1]["armed"] == "0" and float(alpha_truth[-1]["down_m"]) == 0.0
    # bravo was flown by us to the end: never the autopilot's landing, down and disarmed
    assert "AUTO.LAND" not in {r["mode"] for r in bravo_truth}
    assert bravo_truth[-1]["armed"] == "0" and float(bravo_truth[-1]["down_m"]) == 0.0
