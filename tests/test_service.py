"""`madrc-offboard serve` driven through its control socket by the real CLI; emulators
as the vehicles (real processes, real UDP, lockstep unless stated)."""

import json
import os
import signal
import stat
import time

from flights import EXECUTABLE, fly_command
from services import Daemon

# slow enough that a stop sent once it is moving always lands mid-ramp: 15 s simulated,
# 5 s of wall time at the emulator's speed ceiling of 3, however slowly the CLI starts
LONG = """\
takeoff_altitude: 1.0
segments:
  - ramp: {to: [3.0, 0.0, -1.0], speed: 0.2}
  - hold: {duration: 60.0}
land: false
"""


def _on_ground_disarmed(truth):
    return float(truth[-1]["down_m"]) == 0.0 and truth[-1]["armed"] == "0"


def test_a_flight_through_the_socket(tmp_path, vehicles):
    alpha = vehicles("alpha")
    daemon = Daemon(tmp_path, {"alpha": alpha.port}).start()
    try:
        assert stat.S_IMODE(os.stat(daemon.socket).st_mode) == 0o666  # status for anyone
        daemon.wait(lambda: daemon.vehicle("alpha")["link"] == "up", 20, "link")
        mission = tmp_path / "long.yaml"
        mission.write_text(LONG)
        # refusals, each one clear line and a non-zero exit
        on_ground = daemon.cli("mission", "start", str(mission))
        assert on_ground.returncode == 3 and "take off first" in on_ground.stderr
        bad = tmp_path / "bad.yaml"
        bad.write_text("takeoff_altitude: 1\nsegments:\n  - ramp: {to: [1, 0], speed: 1}\n")
        refused = daemon.cli("mission", "start", str(bad))
        assert refused.returncode == 2 and f"{bad}:3: segments[0].ramp.to" in refused.stderr
        assert daemon.cli("land").returncode == 3
        unknown = daemon.cli("takeoff", "--vehicle", "bravo")
        assert unknown.returncode == 3 and "no vehicle named 'bravo'" in unknown.stderr

        took_off = daemon.cli("takeoff", "--alt", "1.0")
        assert took_off.returncode == 0 and "alpha" in took_off.stdout
        daemon.wait_phase("alpha", "flying", 60)
        daemon.wait(
            lambda: abs(daemon.vehicle("alpha")["position_ned_m"][2] + 1.0) < 0.05,
            60,
            "hover at 1 m",
        )
        started = daemon.cli("mission", "start", str(mission))
        assert started.returncode == 0, started.stderr
        status = daemon.vehicle("alpha")
        assert status["mission"] and status["armed"] and status["mode"] == "OFFBOARD"
        again = daemon.cli("mission", "start", str(mission))
        assert again.returncode == 3 and "already running" in again.stderr
        daemon.wait(lambda: daemon.vehicle("alpha")["position_ned_m"][0] > 0.3, 60, "moving")
        assert daemon.cli("mission", "stop").returncode == 0
        human = daemon.cli("status")
        assert "alpha: flying" in human.stdout and "latency p50/p99/max" in human.stdout
        as_json = json.loads(daemon.cli("status", "--json", "--vehicle", "alpha").stdout)
        assert [v["name"] for v in as_json["vehicles"]] == ["alpha"]
        assert as_json["vehicles"][0]["phase"] == "flying"
        time.sleep(0.5)
        first = daemon.vehicle("alpha")["position_ned_m"][0]
        time.sleep(1.0)
        held = daemon.vehicle("alpha")
        assert held["mission"] is None and abs(held["position_ned_m"][0] - first) < 0.05
        assert first < 2.9  # it stopped short of the mission's end
        assert daemon.cli("land").returncode == 0
        daemon.wait_phase("alpha", "idle", 60)
        final = daemon.vehicle("alpha")
        assert final["ending"] == "LANDED" and not final["armed"]
    finally:
        assert daemon.stop() == 0
    assert _on_ground_disarmed(alpha.truth)
    logs = list((tmp_path / "flights").glob("alpha-*"))
    assert logs and (logs[0] / "flight.tlog").exists() and (logs[0] / "control.csv").exists()
    events = {e.get("event") for e in daemon.events()}
    assert {"service_ready", "mission_started", "mission_stopped", "flight_ended"} <= events


def test_two_vehicles_in_one_daemon(tmp_path, vehicles):
    alpha, bravo = (
        vehicles("alpha"),
        vehicles("bravo", "--autopilot", "ardupilot", "--guid-options", "8"),
    )
    daemon = Daemon(tmp_path, {"alpha": alpha.port, "bravo": bravo.port}).start()
    try:
        daemon.wait(lambda: all(v["link"] == "up" for v in daemon.status()["vehicles"]), 20)
        assert daemon.cli("takeoff", "--alt", "1.5").returncode == 0
        daemon.wait(
            lambda: all(
                v["phase"] == "flying" and abs(v["position_ned_m"][2] + 1.5) < 0.05
                for v in daemon.status()["vehicles"]
            ),
            90,
            "both hovering",
        )
        autopilots = {v["name"]: v["autopilot"] for v in daemon.status()["vehicles"]}
        assert autopilots == {"alpha": "px4", "bravo": "ardupilot"}
        far = tmp_path / "far.yaml"  # the default fence is ±50 m
        far.write_text(
            "takeoff_altitude: 1.5\nsegments:\n  - ramp: {to: [60, 0, -1.5], speed: 1}\n"
        )
        refused = daemon.cli("mission", "start", str(far))
        assert refused.returncode == 3 and "leaves the geofence" in refused.stderr
        assert all(v["mission"] is None for v in daemon.status()["vehicles"])  # none started
        assert daemon.cli("land", "--vehicle", "bravo").returncode == 0
        daemon.wait_phase("bravo", "idle", 60)
        assert daemon.vehicle("alpha")["phase"] == "flying"  # the other one is untouched
        assert daemon.cli("land").returncode == 0
        daemon.wait_phase("alpha", "idle", 60)
    finally:
        assert daemon.stop() == 0
    assert _on_ground_disarmed(alpha.truth) and _on_ground_disarmed(bravo.truth)


def test_a_landing_asked_in_the_take_off_climb_ends_the_take_off_saying_why(tmp_path, vehicles):
    """`land` while the take-off still climbs: the vehicle lands, and the take-off (its
    request, run on in the daemon) fails naming the landing. Before, its error was
    "take-off ended: " with nothing after it (the flight had not ended: it was landing),
    as when the tick budget landed the newest take-off of a fleet."""
    alpha = vehicles("alpha")
    daemon = Daemon(tmp_path, {"alpha": alpha.port}).start()
    try:
        daemon.wait(lambda: daemon.vehicle("alpha")["link"] == "up", 20)
        assert daemon.cli("takeoff", "--alt", "4.0").returncode == 0
        daemon.wait(  # 0.5 m/s: the climb to 4 m takes 8 s of the vehicle's time
            lambda: (
                daemon.vehicle("alpha")["phase"] == "flying"
                and daemon.vehicle("alpha")["position_ned_m"][2] < -0.3
            ),
            60,
            "climbing",
        )
        assert daemon.cli("land").returncode == 0
        daemon.wait_phase("alpha", "idle", 60)
    finally:
        assert daemon.stop() == 0
    assert _on_ground_disarmed(alpha.truth)
    assert min(float(r["down_m"]) for r in alpha.truth) > -3.0  # landed before its hover
    events = daemon.events()
    landing = next(e for e in events if e.get("event") == "phase" and e["phase"] == "landing")
    assert landing["reason"] == "asked to land", landing
    failed = [e for e in events if e.get("event") == "request_failed"]
    assert [e["error"] for e in failed] == ["alpha: take-off ended: landing (asked to land)"]


def test_sigterm_lands_then_exits(tmp_path, vehicles):
    alpha = vehicles("alpha")
    daemon = Daemon(tmp_path, {"alpha": alpha.port}).start()
    daemon.wait(lambda: daemon.vehicle("alpha")["link"] == "up", 20)
    assert daemon.cli("takeoff", "--alt", "2.0").returncode == 0
    daemon.wait(
        lambda: (
            daemon.vehicle("alpha")["phase"] == "flying"
            and daemon.vehicle("alpha")["position_ned_m"][2] < -1.9
        ),
        60,
        "hover",
    )
    started = time.monotonic()
    daemon.process.send_signal(signal.SIGTERM)
    daemon.wait(lambda: daemon.vehicle("alpha")["phase"] == "landing", 10, "landing")
    refused = daemon.cli("takeoff", "--alt", "1.0")  # while it lands, only status and kill
    assert refused.returncode == 3 and "stopping" in refused.stderr
    assert daemon.process.wait(timeout=90) == 0
    print(f"SIGTERM to exit: {time.monotonic() - started:.1f} s")
    daemon.stop()
    assert _on_ground_disarmed(alpha.truth)
    events = [e.get("event") for e in daemon.events()]
    assert (
        events.index("service_stopping")
        < events.index("flight_ended")
        < events.index("service_stopped")
    )


def test_kill_while_stopping(tmp_path, vehicles):
    """SIGTERM starts a landing; `kill` still disarms at once — in the air."""
    alpha = vehicles("alpha")
    # a slow descent (1 m takes 10 s simulated) so that the kill reaches it in the air
    # however slowly the CLI starts on a loaded machine
    slow = "flight: {land_speed_m_s: 0.1}\n"
    daemon = Daemon(tmp_path, {"alpha": alpha.port}, config=slow).start()
    daemon.wait(lambda: daemon.vehicle("alpha")["link"] == "up", 20)
    assert daemon.cli("takeoff", "--alt", "2.0").returncode == 0
    daemon.wait(lambda: daemon.vehicle("alpha")["position_ned_m"][2] < -1.9, 60, "hover")
    daemon.process.send_signal(signal.SIGTERM)
    daemon.wait(lambda: daemon.vehicle("alpha")["phase"] == "landing", 10, "landing")
    killed = daemon.cli("kill")
    assert killed.returncode == 0, killed.stderr
    assert daemon.process.wait(timeout=30) == 0
    daemon.stop()
    truth = alpha.truth
    armed = next(i for i, r in enumerate(truth) if r["armed"] == "1")
    disarmed = next(i for i in range(armed, len(truth)) if truth[i]["armed"] == "0")
    assert float(truth[disarmed]["down_m"]) < -1.0  # disarmed in the air, as asked
    assert _ending_of(daemon) == "KILLED"


def _ending_of(daemon) -> str:
    return next(e for e in daemon.events() if e.get("event") == "flight_ended")["ending"]


def test_cli_when_the_daemon_is_down(tmp_path):
    import subprocess

    result = subprocess.run(
        [str(EXECUTABLE), "status", "--socket", str(tmp_path / "none.sock")],
        capture_output=True,
        text=True,
        timeout=30,
    )
    assert result.returncode == 4
    assert result.stderr.strip() == (
        f"madrc-offboard status: the daemon is not running (no socket at {tmp_path / 'none.sock'})"
    )


def test_hostile_control_requests(tmp_path, vehicles):
    """Garbage on the socket gets an error line; the daemon stays up and answers status."""
    import socket as sockets

    alpha = vehicles("alpha")
    daemon = Daemon(tmp_path, {"alpha": alpha.port}).start()
    try:
        with sockets.socket(sockets.AF_UNIX, sockets.SOCK_STREAM) as client:
            client.settimeout(10)
            client.connect(str(daemon.socket))
            for request in (
                b"not json\n",
                b"[1, 2]\n",
                b'{"command": "fly_away"}\n',
                b'{"command": "takeoff", "altitude_m": "high"}\n',
                b'{"command": "mission_start", "mission": {"segments": 3}}\n',
                b'{"command": "takeoff", "altitude_m": 1e9}\n',
            ):
                client.sendall(request)
                answer = json.loads(client.makefile().readline())
                assert answer["ok"] is False and answer["error"]
        assert daemon.status()["vehicles"][0]["phase"] == "idle"
    finally:
        assert daemon.stop() == 0


def test_fly_lands_on_sigterm(tmp_path, vehicles):
    """`fly` stopped by SIGTERM mid-mission lands, disarms and exits non-zero saying so."""
    import subprocess

    alpha = vehicles("alpha")
    (tmp_path / "config.yaml").write_text("service: {clock: vehicle}\n")
    mission = tmp_path / "long.yaml"
    mission.write_text(LONG)
    logs = tmp_path / "logs"
    fly = subprocess.Popen(
        fly_command(mission, tmp_path / "config.yaml", alpha.port, logs),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    deadline = time.monotonic() + 60

    def moving() -> bool:
        try:  # the file is being written: its last line may be partial
            return any(float(r["north_m"]) > 0.3 for r in alpha.truth_so_far()[-5:-1])
        except (OSError, TypeError, ValueError):
            return False

    while not moving():
        assert fly.poll() is None and time.monotonic() < deadline, fly.communicate()
        time.sleep(0.2)
    fly.send_signal(signal.SIGTERM)
    _, err = fly.communicate(timeout=90)
    assert fly.returncode != 0
    assert "fly: SIGTERM" in err
    truth = alpha.truth
    assert _on_ground_disarmed(truth)
    assert float(truth[-1]["north_m"]) < 2.9  # it landed where it was, mission abandoned
    assert {r["mode"] for r in truth if float(r["down_m"]) < -0.05} == {"OFFBOARD"}


def test_a_takeoff_being_prepared_says_what_it_waits_for(tmp_path, vehicles):
    """Accepted, a take-off stays in the phase idle until its pre-stream (readiness,
    parameters, stream rate: 12 s under load at M = 150, docs/fleet.md). `status` and
    the CLI say what it waits for — here PX4 still starting, for 25 s — and nothing once
    it is refused (6 s: flight.ready_timeout_s), nor once it streams. A second take-off
    meanwhile is refused: two would prepare one vehicle."""
    scenario = tmp_path / "slow-estimator.yaml"
    scenario.write_text("autopilot: {estimator_ready_s: 25.0, motor_start_s: 0}\n")
    booted = time.monotonic()
    alpha = vehicles("alpha", "--scenario", str(scenario), lockstep=False)
    daemon = Daemon(
        tmp_path, {"alpha": alpha.port}, "flight: {ready_timeout_s: 6.0}\n", clock="realtime"
    ).start()
    try:
        daemon.wait(lambda: daemon.vehicle("alpha")["link"] == "up", 20, "link")
        assert daemon.vehicle("alpha")["preparing"] is None
        assert daemon.cli("takeoff", "--alt", "1.0").returncode == 0
        waiting = daemon.vehicle("alpha")
        assert waiting["phase"] == "idle", waiting
        assert waiting["preparing"] == (
            "take-off to 1 m: waiting for the vehicle to be ready "
            "(it is still starting (HEARTBEAT system_status UNINIT))"
        ), waiting
        human = daemon.cli("status").stdout
        assert "alpha: idle (take-off to 1 m: waiting for the vehicle to be ready (it is" in human
        again = daemon.cli("takeoff", "--alt", "2.0")
        assert (
            again.returncode == 3 and "alpha: already taking off (take-off to 1 m" in again.stderr
        )
        daemon.wait(lambda: daemon.vehicle("alpha")["ending"] == "REFUSED", 20, "refused")
        refused = daemon.vehicle("alpha")
        assert refused["preparing"] is None and "not ready to arm after 6 s" in refused["reason"]
        # the estimator up by then, or within the next take-off's 6 s wait for it
        time.sleep(max(0.0, booted + 25.0 - time.monotonic()))
        assert daemon.cli("takeoff", "--alt", "1.0").returncode == 0
        daemon.wait(lambda: daemon.vehicle("alpha")["phase"] == "flying", 60, "flying")
        assert daemon.vehicle("alpha")["preparing"] is None
        assert daemon.cli("land").returncode == 0
        daemon.wait(lambda: daemon.vehicle("alpha")["phase"] == "idle", 60, "landed")
    finally:
        daemon.stop()
