"""MAVProxy, headless, between the emulator and a client: it routes, and lockstep still works."""

import subprocess
import sys
from pathlib import Path

from flights import free_udp_port
from mavclient import ScriptedClient, altitude_hold, emulator, read_truth

from madrc_offboard.mavlink import mavlink

MAVPROXY = Path(sys.executable).with_name("mavproxy.py")


def test_a_flight_through_mavproxy(tmp_path):
    assert MAVPROXY.exists(), "`make install` installs MAVProxy (--no-deps)"
    client = ScriptedClient()
    master = free_udp_port()
    router = subprocess.Popen(
        [
            str(MAVPROXY),
            f"--master=udpin:127.0.0.1:{master}",
            f"--out=udp:127.0.0.1:{client.port}",
            "--daemon",
            "--non-interactive",
            "--no-state",
            "--streamrate=-1",
        ],
        cwd=tmp_path,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    truth = tmp_path / "truth.csv"
    try:
        with emulator(master, "--lockstep", "--truth", str(truth)) as run:
            client.wait(lambda: client.heartbeat() is not None, 30)
            assert client.heartbeat().autopilot == mavlink.MAV_AUTOPILOT_PX4
            ok = mavlink.MAV_RESULT_ACCEPTED
            assert client.set_rate(mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 50) == ok
            client.controller = lambda p, v, t: (0.0, 0.0, 0.0, 0.0)
            client.fly_for(1.5)
            assert client.command(mavlink.MAV_CMD_DO_SET_MODE, 1, 6) == ok
            assert client.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == ok
            client.controller = altitude_hold(-1.0)
            client.fly_for(5.0)
    finally:
        router.terminate()
        log = router.communicate(timeout=10)[0]
        client.close()
    assert "Detected vehicle 1:1" in log
    assert run.summary["counters"].get("lockstep_timeouts", 0) < 5
    assert min(read_truth(truth)["down_m"]) < -0.8
