"""``madrc-offboard demo``: the emulator plus ``fly`` of the unit ramp, figures and plots.

The emulator runs in lockstep as a subprocess on loopback UDP; ``fly`` runs here
with the default configuration (ticking on the vehicle's clock). The figures are
printed twice: from the emulator's ground truth, and from the service's own log
(``report``), whose plots are written next to the log.
"""

from __future__ import annotations

import asyncio
import dataclasses
import random
import socket
import subprocess
import sys
from importlib import resources
from pathlib import Path

import numpy as np

from .config import load_config
from .flight_report import report, score_move, summary_lines
from .fly import fly
from .mission import load_mission

GOAL_NED_M = np.array([1.0, 0.0, -1.0])


def free_udp_port() -> int:
    """A loopback UDP port free right now (the emulator, tests and benchmarks use it)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


def ephemeral_ports() -> tuple[int, int]:
    """The kernel's range for ports bound to 0 (Linux's default where it cannot tell)."""
    try:
        low, high = Path("/proc/sys/net/ipv4/ip_local_port_range").read_text().split()
        return int(low), int(high)
    except (OSError, ValueError):
        return 32768, 60999


def free_udp_ports(count: int, rng: random.Random | None = None) -> int:
    """A base port with ``count`` consecutive loopback UDP ports free right now above it
    (``emulator --vehicles M`` and the daemon's links to it), below the kernel's
    ephemeral range: the emulator's own M sockets are bound to ports from that range
    while the daemon opens its M, and 150 of each in it collided ("Address already in
    use") about one run in two."""
    rng = rng or random.Random()
    low, _ = ephemeral_ports()
    floor = 10_000 if low > 10_000 + count else 1024
    for _ in range(200):
        base = rng.randrange(floor, max(low - count, floor + 1))
        if base + count > 65535:
            continue
        sockets = []
        try:
            for k in range(count):
                probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                sockets.append(probe)
                probe.bind(("127.0.0.1", base + k))
            return base
        except OSError:
            continue
        finally:
            for probe in sockets:
                probe.close()
    raise RuntimeError(f"no {count} consecutive free UDP ports")


def stop_process(process: subprocess.Popen, timeout_s: float) -> int:
    """SIGTERM ``process`` (if it still runs), wait up to ``timeout_s`` for it to land and
    exit, then SIGKILL it; its exit code."""
    if process.poll() is None:
        process.terminate()
    try:
        return process.wait(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        process.kill()
        return process.wait()


def _truth_score(truth_path: Path, log_directory: Path) -> dict:
    import csv

    with truth_path.open(newline="") as handle:
        rows = list(csv.DictReader(handle))
    t = np.array([float(r["time_s"]) for r in rows])
    p = np.array([[float(r["north_m"]), float(r["east_m"]), float(r["down_m"])] for r in rows])
    with (log_directory / "control.csv").open(newline="") as handle:
        control = list(csv.DictReader(handle))
    flying = [r for r in control if r["phase"] == "flying" and r["raw_n"]]
    start_raw = float(flying[0]["raw_n"])
    t0 = next(
        float(r["vehicle_time_s"]) for r in flying if abs(float(r["raw_n"]) - start_raw) > 1e-4
    )
    t1 = next(float(r["vehicle_time_s"]) for r in control if r["phase"] == "landing")
    window = (t >= t0) & (t < t1)
    return score_move(t[window], p[window], p[np.searchsorted(t, t0)], GOAL_NED_M)


def run_demo(out: Path) -> int:
    out.mkdir(parents=True, exist_ok=True)
    config = load_config(None)
    config = dataclasses.replace(
        config, service=dataclasses.replace(config.service, clock="vehicle")
    )
    mission = load_mission(Path(str(resources.files("madrc_offboard.missions") / "unit-ramp.yaml")))
    port = free_udp_port()
    truth = out / "truth.csv"
    emulator = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "madrc_offboard",
            "emulator",
            "--lockstep",
            "--connect",
            f"udpout:127.0.0.1:{port}",
            "--truth",
            str(truth),
        ],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        result = asyncio.run(fly(config, mission, f"udpin:127.0.0.1:{port}", out / "flights"))
    finally:
        stop_process(emulator, 30.0)
    print(
        f"demo: unit ramp, default.yaml, emulated PX4 in lockstep: {result.ending} "
        f"after {result.duration_s:.1f} s wall"
    )
    if result.log_directory is None or result.exit_code != 0:
        print(f"demo: the flight did not complete: {result.reason}", file=sys.stderr)
        return result.exit_code or 1
    truth_figures = _truth_score(truth, result.log_directory)
    print(
        f"  ground truth: settle {truth_figures['settle_after_moving_s']} s after moving, "
        f"SSE {truth_figures['sse_cm']} cm, overshoot {truth_figures['overshoot_cm']} cm, "
        f"cross-track {truth_figures['cross_track_max_cm']} cm"
    )
    figures, paths = report(result.log_directory)
    for line in summary_lines(figures):
        print(f"  service log:  {line}")
    print(f"  plots: {', '.join(str(p) for p in paths)}")
    return 0
