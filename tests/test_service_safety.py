"""The daemon's safety behaviour against emulators: stale position, the geofence, a
daemon killed and restarted in flight, and sd_notify against a real NOTIFY_SOCKET."""

import itertools
import math
import os
import signal
import socket
import struct
import threading
import time
from pathlib import Path

import pytest
from services import Daemon


def _phases(daemon: Daemon, vehicle: str = "alpha") -> list[str]:
    return [
        e["phase"]
        for e in daemon.events()
        if e.get("event") == "phase" and e.get("vehicle") == vehicle
    ]


def _hover(daemon: Daemon, altitude_m: float, timeout_s: float = 60.0) -> None:
    """Until it hovers at ``altitude_m``: there, and still (the climb's braking is over)."""

    def hovering() -> bool:
        alpha = daemon.vehicle("alpha")
        return (
            alpha["phase"] == "flying"
            and abs(alpha["position_ned_m"][2] + altitude_m) < 0.05
            and max(abs(v) for v in alpha["velocity_ned_m_s"]) < 0.05
        )

    daemon.wait(hovering, timeout_s, f"hover at {altitude_m} m")


def _rows_between(truth: list[dict], start_s: float, end_s: float) -> list[dict]:
    return [r for r in truth if start_s <= float(r["time_s"]) < end_s]


# emulator time: the daemon's start, take-off and climb must be over by then, with time
# to spare on a loaded 2-core machine
SHORT_DROPOUT_S = 20.0
LONG_DROPOUT_S = SHORT_DROPOUT_S + 5.0


def test_stale_position_holds_then_lands_in_real_time(tmp_path, vehicles):
    """Real time (not lockstep) on both sides: the loop's latency and jitter from `status`,
    a 0.8 s position dropout held level and resumed, a 4 s one handed to the autopilot."""
    scenario = tmp_path / "dropouts.yaml"
    scenario.write_text(
        "autopilot:\n  position_dropouts:\n"
        f"    - {{start_s: {SHORT_DROPOUT_S}, duration_s: 0.8}}\n"
        f"    - {{start_s: {LONG_DROPOUT_S}, duration_s: 4.0}}\n"
    )
    alpha = vehicles("alpha", "--scenario", str(scenario), lockstep=False)
    daemon = Daemon(tmp_path, {"alpha": alpha.port}, clock="realtime").start()
    try:
        daemon.wait(lambda: daemon.vehicle("alpha")["link"] == "up", 20, "link")
        assert daemon.cli("takeoff", "--alt", "1.0").returncode == 0
        _hover(daemon, 1.0, SHORT_DROPOUT_S - 3.0)  # before the first dropout
        time.sleep(2.0)  # a stretch of undisturbed hover for the loop's figures
        loop = daemon.vehicle("alpha")["loop"]
        print(f"real-time loop: latency_ms {loop['latency_ms']}, period_ms {loop['period_ms']}")
        human = daemon.cli("status").stdout
        assert "latency p50/p99/max" in human
        # behaviour, not speed (the figures are printed): the clock is locked to the
        # stream — a free-running one would use samples 10 ms old on the median —
        # and the control period is the 20 ms the controller was designed for
        assert loop["latency_ms"]["p50"] < 8.0
        assert loop["period_ms"]["p50"] == pytest.approx(20.0, abs=0.5)
        daemon.wait(lambda: daemon.vehicle("alpha")["phase"] == "released", 30, "released")
        final = daemon.vehicle("alpha")
        assert final["ending"] == "POSITION_LOST" and "autopilot lands it" in final["reason"]
        daemon.wait(lambda: daemon.vehicle("alpha")["phase"] == "idle", 30, "landed, disarmed")
        print("stale-position counters:", daemon.vehicle("alpha")["counters"])
    finally:
        assert daemon.stop() == 0
    phases = _phases(daemon)
    held = phases.index("stale_hold")
    assert phases[held : held + 3] == ["stale_hold", "flying", "stale_hold"], phases
    assert phases[held + 3] == "released"
    truth = alpha.truth
    # the short dropout: level at the hover thrust, little drift, then back on the reference
    during = _rows_between(truth, SHORT_DROPOUT_S, SHORT_DROPOUT_S + 0.9)
    drift = max(
        (
            (float(r["north_m"]) - float(during[0]["north_m"])) ** 2
            + (float(r["east_m"]) - float(during[0]["east_m"])) ** 2
            + (float(r["down_m"]) - float(during[0]["down_m"])) ** 2
        )
        ** 0.5
        for r in during
    )
    print(f"drift during the 0.8 s dropout: {100 * drift:.1f} cm")
    assert drift < 0.10
    assert all(
        r["mode"] == "OFFBOARD" for r in _rows_between(truth, SHORT_DROPOUT_S, LONG_DROPOUT_S)
    )
    # the long one: our hold, then the autopilot's own landing
    assert any(
        r["mode"] == "AUTO.LAND" for r in _rows_between(truth, LONG_DROPOUT_S, LONG_DROPOUT_S + 4.0)
    )
    assert float(truth[-1]["down_m"]) == 0.0 and truth[-1]["armed"] == "0"


def test_geofence_stops_the_mission_and_lands(tmp_path, vehicles):
    """A gust pushes the vehicle through a tight fence: mission stopped, hold, land."""
    scenario = tmp_path / "gust.yaml"
    # late enough for any start-up: before a client engages, the emulator paces at
    # --speed 3, so a slow start costs up to 3 s of simulated time per wall second
    scenario.write_text(
        "disturbance:\n  gusts: [{start_s: 40.0, duration_s: 1.0, accel_ned_m_s2: [3.0, 0, 0]}]\n"
    )
    alpha = vehicles("alpha", "--scenario", str(scenario), "--noise-position", "0")
    daemon = Daemon(
        tmp_path,
        {"alpha": alpha.port},
        config="safety: {geofence_min_ned_m: [-0.3, -1.0, -3.0], "
        "geofence_max_ned_m: [0.3, 1.0, 1.0]}\n",
    ).start()
    mission = tmp_path / "hold.yaml"
    mission.write_text(
        "takeoff_altitude: 1.0\nsegments:\n  - hold: {duration: 60.0}\nland: false\n"
    )
    try:
        daemon.wait(lambda: daemon.vehicle("alpha")["link"] == "up", 20, "link")
        assert daemon.cli("takeoff", "--alt", "1.0").returncode == 0
        _hover(daemon, 1.0)
        assert daemon.cli("mission", "start", str(mission)).returncode == 0
        daemon.wait(lambda: daemon.vehicle("alpha")["phase"] == "landing", 60, "landing")
        assert daemon.vehicle("alpha")["mission"] is None
        daemon.wait(lambda: daemon.vehicle("alpha")["phase"] == "idle", 60, "landed")
        final = daemon.vehicle("alpha")
        assert final["ending"] == "GEOFENCE" and "outside the geofence" in final["reason"]
    finally:
        assert daemon.stop() == 0
    truth = alpha.truth
    north = [float(r["north_m"]) for r in truth]
    beyond = max(north)
    print(f"geofence 0.3 m: furthest north {beyond:.3f} m")
    assert 0.3 < beyond < 0.8  # it crossed, it stopped soon after
    # it came down by our controller (OFFBOARD), and disarmed on the ground
    assert float(truth[-1]["down_m"]) == 0.0 and truth[-1]["armed"] == "0"
    airborne = [r for r in truth if float(r["down_m"]) < -0.05]
    assert {r["mode"] for r in airborne} == {"OFFBOARD"}
    geofence = next(e for e in daemon.events() if e.get("event") == "geofence")
    assert geofence["position"][0] > 0.3


@pytest.mark.parametrize(
    ("flags", "our_mode", "landing_mode"),
    [
        # COM_OF_LOSS_T 5 s: PX4's own failsafe must not beat the restarted daemon to it
        (("--scenario", "slow-failsafe.yaml"), "OFFBOARD", "AUTO.LAND"),
        (("--autopilot", "ardupilot", "--guid-options", "8"), "GUIDED_NOGPS", "LAND"),
    ],
    ids=["px4", "ardupilot"],
)
def test_a_daemon_killed_in_flight_does_not_fly_it_when_restarted(
    tmp_path, vehicles, flags, our_mode, landing_mode
):
    """SIGKILL while hovering, restarted at once (systemd's Restart=on-failure): the new
    daemon finds the vehicle armed in our mode with nobody flying it. It sends no setpoint,
    refuses a take-off and a landing of its own, and hands the vehicle to the autopilot's
    landing (ArduPilot's GUID_TIMEOUT would only level it and hold); once disarmed, it is
    ours again."""
    (tmp_path / "slow-failsafe.yaml").write_text("autopilot: {offboard_loss_s: 5.0}\n")
    flags = [str(tmp_path / f) if f.endswith(".yaml") else f for f in flags]
    alpha = vehicles("alpha", *flags)
    daemon = Daemon(tmp_path, {"alpha": alpha.port}).start()
    daemon.wait(lambda: daemon.vehicle("alpha")["link"] == "up", 20, "link")
    assert daemon.cli("takeoff", "--alt", "1.5").returncode == 0
    _hover(daemon, 1.5)
    assert daemon.stop(signal.SIGKILL) == -signal.SIGKILL
    restarted = Daemon(tmp_path, {"alpha": alpha.port}).start()  # the stale socket is replaced
    try:
        restarted.wait(lambda: restarted.vehicle("alpha")["link"] == "up", 20, "link")
        status = restarted.vehicle("alpha")
        assert status["phase"] == "foreign" and status["armed"]
        refused = restarted.cli("takeoff", "--alt", "1.0")
        assert refused.returncode == 3 and "not ours to fly" in refused.stderr
        assert restarted.cli("land").returncode == 3
        restarted.wait(lambda: restarted.vehicle("alpha")["phase"] == "idle", 60, "disarmed")
        assert restarted.vehicle("alpha")["counters"]["setpoints_sent"] == 0
    finally:
        assert restarted.stop() == 0
    assert any(e.get("event") == "orphan_landing" for e in restarted.events())
    truth = alpha.truth
    modes = [r["mode"] for r in truth]
    last_ours = max(i for i, m in enumerate(modes) if m == our_mode)
    assert modes[last_ours + 1] == landing_mode
    assert our_mode not in modes[last_ours + 1 :]  # nobody took it back
    descent = [float(r["vd_m_s"]) for r in truth[last_ours:]]
    assert max(descent) < 1.2  # it was landed, it did not fall
    assert float(truth[-1]["down_m"]) == 0.0 and truth[-1]["armed"] == "0"


def test_an_orphan_is_left_alone_when_configured(tmp_path, vehicles):
    """safety.orphan: leave — for a vehicle another program may be flying: nothing sent."""
    scenario = tmp_path / "slow-failsafe.yaml"  # still in OFFBOARD when the daemon is back
    scenario.write_text("autopilot: {offboard_loss_s: 5.0}\n")
    alpha = vehicles("alpha", "--scenario", str(scenario))
    daemon = Daemon(tmp_path, {"alpha": alpha.port}).start()
    daemon.wait(lambda: daemon.vehicle("alpha")["link"] == "up", 20, "link")
    assert daemon.cli("takeoff", "--alt", "1.0").returncode == 0
    _hover(daemon, 1.0)
    assert daemon.stop(signal.SIGKILL) == -signal.SIGKILL
    restarted = Daemon(tmp_path, {"alpha": alpha.port}, config="safety: {orphan: leave}\n")
    restarted.start()
    try:
        restarted.wait(lambda: restarted.vehicle("alpha")["link"] == "up", 20, "link")
        status = restarted.vehicle("alpha")
        assert status["phase"] == "foreign" and status["mode"] == "OFFBOARD"
        # PX4's own offboard-loss failsafe lands it
        restarted.wait(lambda: restarted.vehicle("alpha")["phase"] == "idle", 60, "disarmed")
    finally:
        assert restarted.stop() == 0
    assert not any(e.get("event") == "orphan_landing" for e in restarted.events())


def test_sd_notify_against_a_real_notify_socket(tmp_path, vehicles):
    """READY=1 (with STATUS=) once the links are up, STATUS= on changes, WATCHDOG=1 at
    WATCHDOG_USEC / 4 from the control loop, STOPPING=1 on SIGTERM."""
    address = tmp_path / "notify.sock"
    listener = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    listener.bind(str(address))
    listener.settimeout(0.2)
    alpha = vehicles("alpha")
    daemon = Daemon(
        tmp_path,
        {"alpha": alpha.port},
        env={"NOTIFY_SOCKET": str(address), "WATCHDOG_USEC": "400000"},
    )
    messages: list[tuple[float, list[str]]] = []
    listening = True

    def receive() -> None:  # in a thread, so that arrival times are send times
        while listening:
            try:
                data = listener.recv(4096)
            except TimeoutError:
                continue
            messages.append((time.monotonic(), data.decode().split("\n")))

    receiver = threading.Thread(target=receive, daemon=True)
    receiver.start()
    try:
        daemon.start()
        time.sleep(1.0)
        assert daemon.cli("takeoff", "--alt", "2.0").returncode == 0
        daemon.wait(lambda: daemon.vehicle("alpha")["position_ned_m"][2] < -1.9, 60, "hover")
        daemon.process.send_signal(signal.SIGTERM)
        daemon.wait(lambda: daemon.vehicle("alpha")["phase"] == "landing", 10, "landing")
        assert daemon.stop(timeout_s=90) == 0  # a second SIGTERM, while it lands
        time.sleep(0.3)
    finally:
        listening = False
        receiver.join()
        listener.close()
    lines = [line for _, message in messages for line in message]
    ready = next(i for i, (_, m) in enumerate(messages) if "READY=1" in m)
    assert any(line.startswith("STATUS=alpha: ") for line in messages[ready][1])
    statuses = [line for line in lines if line.startswith("STATUS=")]
    assert any("prestream" in s or "spool_up" in s or "flying" in s for s in statuses)
    # on change, not per tick
    assert all(a != b for a, b in itertools.pairwise(statuses)) and len(statuses) < 30
    pings = [t for t, m in messages if m == ["WATCHDOG=1"]]
    assert len(pings) >= 20
    gaps = [b - a for a, b in itertools.pairwise(pings)]
    assert max(gaps) < 0.4  # never a gap that would let WatchdogSec=0.4 s fire
    assert min(gaps) > 0.05  # throttled to WATCHDOG_USEC / 4, not one per tick
    stopping = next(i for i, (_, m) in enumerate(messages) if "STOPPING=1" in m)
    assert stopping > ready
    assert any(line.startswith("STATUS=stopping") for line in messages[stopping][1])
    # the second SIGTERM (from stop()) did not abandon the landing
    assert any(e.get("event") == "already_stopping" for e in daemon.events())
    assert any(e.get("event") == "flight_ended" for e in daemon.events())


def test_hostile_datagrams_to_the_daemon(tmp_path, vehicles):
    """While it hovers, another address sends garbage, truncated and corrupted frames,
    NaN positions and a forged HEARTBEAT of the vehicle's own system id: all dropped and
    counted, none of our setpoints goes to that address, the vehicle holds its hover."""
    from madrc_offboard.mavlink import mavlink as dialect

    alpha = vehicles("alpha")
    daemon = Daemon(tmp_path, {"alpha": alpha.port}).start()
    attacker = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    attacker.bind(("127.0.0.1", 0))
    attacker.settimeout(0.05)
    try:
        daemon.wait(lambda: daemon.vehicle("alpha")["link"] == "up", 20, "link")
        assert daemon.cli("takeoff", "--alt", "1.0").returncode == 0
        _hover(daemon, 1.0)
        forger = dialect.MAVLink(None, srcSystem=1, srcComponent=1)
        forger.WIRE_PROTOCOL_VERSION = "2.0"
        nan_position = dialect.MAVLink_local_position_ned_message(
            0, math.nan, 0, -30.0, 0, 0, 0
        ).pack(forger)
        far_position = dialect.MAVLink_local_position_ned_message(0, 40, 0, -30, 0, 0, 0).pack(
            forger
        )
        heartbeat = dialect.MAVLink_heartbeat_message(
            dialect.MAV_TYPE_QUADROTOR, dialect.MAV_AUTOPILOT_PX4, 0, 0, 0, 3
        ).pack(forger)
        corrupted = bytearray(far_position)
        corrupted[12] ^= 0xFF
        hostile = [
            b"\xfd" * 300,
            bytes(range(256)),
            far_position[:9],
            bytes(corrupted),
            nan_position,
            far_position,
            heartbeat + far_position,
        ]
        received = 0
        target = ("127.0.0.1", alpha.port)
        for _ in range(40):
            for datagram in hostile:
                attacker.sendto(datagram, target)
            try:
                while attacker.recv(4096):
                    received += 1
            except TimeoutError:
                pass
        status = daemon.vehicle("alpha")
        assert status["phase"] == "flying"
        assert abs(status["position_ned_m"][2] + 1.0) < 0.05
        assert status["counters"]["foreign_datagrams"] >= 40 * len(hostile) - 5
        assert received == 0  # nothing of ours went to the attacker
        assert daemon.cli("land").returncode == 0
        daemon.wait(lambda: daemon.vehicle("alpha")["phase"] == "idle", 60, "landed")
        assert daemon.vehicle("alpha")["ending"] == "LANDED"
    finally:
        attacker.close()
        assert daemon.stop() == 0
    hover = [r for r in alpha.truth if float(r["down_m"]) < -0.95]
    assert max(abs(float(r["north_m"])) for r in hover) < 0.05


def _udp_port_of(pid: int) -> int:
    """The local port of the (one) UDP socket process ``pid`` holds."""
    inodes = set()
    for fd in Path(f"/proc/{pid}/fd").iterdir():
        target = os.readlink(fd)
        if target.startswith("socket:["):
            inodes.add(target[8:-1])
    for line in Path("/proc/net/udp").read_text().splitlines()[1:]:
        fields = line.split()
        if fields[9] in inodes:
            return int(fields[1].split(":")[1], 16)
    raise AssertionError(f"process {pid} holds no UDP socket")


def _forged_udp(source: tuple[str, int], target: tuple[str, int], payload: bytes) -> bytes:
    """An IPv4 datagram from ``source`` (forged) to ``target``: the kernel fills the IP
    checksum and length; a UDP checksum of 0 means none (RFC 768)."""
    header = struct.pack(
        "!BBHHHBBH4s4s",
        0x45,
        0,
        20 + 8 + len(payload),
        0,
        0,
        64,
        socket.IPPROTO_UDP,
        0,
        socket.inet_aton(source[0]),
        socket.inet_aton(target[0]),
    )
    udp = struct.pack("!HHHH", source[1], target[1], 8 + len(payload), 0)
    return header + udp + payload


def test_forged_positions_from_the_vehicles_own_address(tmp_path, vehicles):
    """The issue's attack (issue 10): a second program forges the vehicle's own source
    address and port and sends plausible, unsigned LOCAL_POSITION_NED 30 cm off the
    truth. It is not flown: the two sequence series prove a second sender, and the
    vehicle is handed to the autopilot's landing (SPOOFED) with the reason; a take-off
    is refused while the link carries it."""
    from madrc_offboard.mavlink import mavlink as dialect

    alpha = vehicles("alpha")
    daemon = Daemon(tmp_path, {"alpha": alpha.port}).start()
    raw = socket.socket(socket.AF_INET, socket.SOCK_RAW, socket.IPPROTO_RAW)
    try:
        daemon.wait(lambda: daemon.vehicle("alpha")["link"] == "up", 20, "link")
        assert daemon.cli("takeoff", "--alt", "1.0").returncode == 0
        _hover(daemon, 1.0)
        vehicle_address = ("127.0.0.1", _udp_port_of(alpha.process.pid))
        daemon_address = ("127.0.0.1", alpha.port)
        forger = dialect.MAVLink(None, srcSystem=1, srcComponent=1)
        forger.WIRE_PROTOCOL_VERSION = "2.0"
        forger.seq = 128
        stop = threading.Event()

        def attack() -> None:
            boot_ms, position = 0, [0.0, 0.0, -1.0]
            while not stop.is_set():
                seen = daemon.vehicle("alpha")["position_ned_m"]
                position = seen or position
                for _ in range(5):  # 50 Hz, 30 cm north of where the vehicle says it is
                    boot_ms += 20
                    forged = dialect.MAVLink_local_position_ned_message(
                        boot_ms, position[0] + 0.3, position[1], position[2], 0.0, 0.0, 0.0
                    ).pack(forger)
                    raw.sendto(_forged_udp(vehicle_address, daemon_address, forged), daemon_address)
                    time.sleep(0.02)

        attacker = threading.Thread(target=attack, daemon=True)
        attacker.start()
        try:
            daemon.wait(lambda: daemon.vehicle("alpha")["phase"] != "flying", 10, "the hand-over")
            status = daemon.vehicle("alpha")
            assert status["ending"] == "SPOOFED", status
            assert "second sender" in status["reason"]
            assert status["impostor"] is not None
            counters = status["counters"]
            assert counters["out_of_series"] + counters["reused_seq"] >= 3
            assert counters["samples_refused"] > 0
            daemon.wait(lambda: daemon.vehicle("alpha")["phase"] == "idle", 60, "landed")
            refused = daemon.cli("takeoff", "--alt", "1.0")
            assert refused.returncode == 3 and "second sender" in refused.stderr
        finally:
            stop.set()
            attacker.join()
    finally:
        raw.close()
        assert daemon.stop() == 0
    events = [e for e in daemon.events() if e.get("event") == "second_sender"]
    assert len(events) == 1 and "sequence series" in events[0]["why"], daemon.stderr[-3000:]
    proof = {k: events[0][k] for k in ("out_of_series", "reused_seq", "position_outliers")}
    print(f"second sender proven with {proof}")
    truth = alpha.truth
    airborne = [r for r in truth if float(r["down_m"]) < -0.5]
    # never thrown: the issue measured 4.3 m before; the autopilot's landing holds it
    excursion_m = max(abs(float(r["north_m"])) for r in airborne)
    print(f"forged positions 30 cm off: largest north excursion {100 * excursion_m:.2f} cm")
    assert excursion_m < 0.1
    assert abs(float(truth[-1]["down_m"])) < 0.05  # down on the ground


def test_a_vehicle_whose_hand_over_a_blackout_swallowed_is_landed_when_it_returns(
    tmp_path, vehicles
):
    """Found by the fault soak. Real time, an 8 s blackout: the position is lost (stale
    hold, then POSITION_LOST at 2 s) and the autopilot's landing is asked, but nothing gets
    through and the asking gives up; ArduPilot's GUID_TIMEOUT only levels it and holds in
    GUIDED_NOGPS. Once the link is back the daemon asks again (the orphan rule) and the
    vehicle lands — before, it hovered there, released, until its battery ran out."""
    alpha = vehicles(
        "alpha",
        *("--autopilot", "ardupilot", "--guid-options", "8"),
        *("--blackout", f"{SHORT_DROPOUT_S}:8"),
        lockstep=False,
    )
    # the blackout starts on a heartbeat's second (simulated time from boot): the last
    # heartbeat is about 1 s older than the last position. With the default link_lost_s
    # (3 s) the link is lost some 50 ms after the position's stale_land_s (2 s): in one
    # run the flight ended POSITION_LOST at 13.21 s, and heartbeats came at .26 s of each
    # second. A stall of the emulator's steps between the two decided that race once for
    # LINK_LOST (a fresh-clone CI under a cgroup freezer). A 5 s link loss leaves 2 s.
    daemon = Daemon(
        tmp_path, {"alpha": alpha.port}, "safety: {link_lost_s: 5.0}\n", clock="realtime"
    ).start()
    try:
        daemon.wait(lambda: daemon.vehicle("alpha")["link"] == "up", 20, "link")
        assert daemon.cli("takeoff", "--alt", "1.0").returncode == 0
        _hover(daemon, 1.0)
        daemon.wait(lambda: daemon.vehicle("alpha")["ending"] == "POSITION_LOST", 60, "lost")
        daemon.wait(lambda: not daemon.vehicle("alpha")["armed"], 60, "landed, disarmed")
        daemon.wait_phase("alpha", "idle", 10)  # ours to fly again
    finally:
        assert daemon.stop() == 0
    events = [e.get("event") for e in daemon.events()]
    assert "autopilot_land_failed" in events  # the first asking, lost in the blackout
    assert "orphan_landing" in events[events.index("autopilot_land_failed") :]
    truth = alpha.truth
    modes = [r["mode"] for r in truth]
    assert "LAND" in modes[modes.index("GUIDED_NOGPS") :]
    assert truth[-1]["armed"] == "0" and float(truth[-1]["down_m"]) == 0.0
