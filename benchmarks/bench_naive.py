"""Outside-view latency of one vehicle: the daemon's controller against a naive pilot,
on this machine, in one run (issue 9's yardstick).

The issue measured, elsewhere, a ~100-line pymavlink P-P pilot that answers each
LOCAL_POSITION_NED with a SET_ATTITUDE_TARGET: p50 0.49 ms, p99 0.81 ms. That figure is
that machine's; this one's loopback, wake-up and interpreter cost what they cost here.
So both are flown here, one after the other, each against its own real-time emulator
(a subprocess, loopback UDP), and the emulator measures both the same way (kernel
receive stamps: LOCAL_POSITION_NED written → SET_ATTITUDE_TARGET received):
- ``naive``: the pilot below, in this process — arm, OFFBOARD, hover 1 m on a P-P law
  for ``--seconds``; nothing but pymavlink's own parser and packer;
- ``fly``: ``madrc-offboard fly`` (the agent with its supervisor, reference, MADRC core,
  logs) flying the packaged unit ramp.
Prints p50 / p99 of each and their ratio. Prints figures; asserts nothing.

    PYTHONPATH=. .venv/bin/python benchmarks/bench_naive.py [--seconds 20] [--cpu-latency-us 0]
"""

from __future__ import annotations

import argparse
import json
import math
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from bench_wake import add_cpu_latency_option, hold_asked

from madrc_offboard.demo import free_udp_port

ROOT = Path(__file__).resolve().parents[1]
MISSION = ROOT / "madrc_offboard" / "missions" / "unit-ramp.yaml"
PX4_OFFBOARD = 6  # PX4's main mode number for OFFBOARD
HOVER_THRUST = 0.42  # the emulator's PX4 vehicle: MPC_THR_HOVER
GRAVITY = 9.81
HOVER_AT = (0.0, 0.0, -1.0)  # the naive pilot's hover, NED m


def _emulator(port: int, timing: Path) -> subprocess.Popen:
    return subprocess.Popen(
        [
            sys.executable,
            "-m",
            "madrc_offboard",
            "emulator",
            "--connect",
            f"udpout:127.0.0.1:{port}",
            "--timing-out",
            str(timing),
        ],
        stderr=subprocess.DEVNULL,
    )


def _stop(emulator: subprocess.Popen, timing: Path) -> dict:
    emulator.terminate()
    emulator.wait(30)
    return json.loads(timing.read_text())["latency_ms"]


def _quaternion(roll: float, pitch: float, yaw: float) -> list[float]:
    """ZYX Euler angles → (w, x, y, z): the naive pilot's own, in plain floats, as a
    100-line script would have it (the core's ``quaternion_from_euler`` is numpy's)."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return [
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    ]


def naive_law(position, velocity) -> tuple[float, float, float]:
    """The naive pilot's P-P law to a 1 m hover: roll, pitch (rad) and thrust."""
    kp, kv = 1.5, 3.0  # position → velocity → acceleration (the P-P cascade)
    accel = [kv * (kp * (t - p) - v) for t, p, v in zip(HOVER_AT, position, velocity, strict=True)]
    specific = GRAVITY - accel[2]
    roll = max(-0.35, min(0.35, accel[1] / GRAVITY))
    pitch = max(-0.35, min(0.35, -accel[0] / GRAVITY))
    return roll, pitch, max(0.05, min(0.9, HOVER_THRUST * specific / GRAVITY))


def answer(link, message) -> None:
    """A LOCAL_POSITION_NED answered on its pymavlink ``link`` at once (``naive_law``)."""
    roll, pitch, thrust = naive_law(
        (message.x, message.y, message.z), (message.vx, message.vy, message.vz)
    )
    link.mav.set_attitude_target_send(
        message.time_boot_ms,
        link.target_system,
        link.target_component,
        0b00000111,
        _quaternion(roll, pitch, 0.0),
        0.0,
        0.0,
        0.0,
        thrust,
    )


def command_long(link, number: int, *params: float) -> None:
    """COMMAND_LONG ``number`` on a pymavlink ``link``, its params padded to seven."""
    values = (*params, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)[:7]
    link.mav.command_long_send(link.target_system, link.target_component, number, 0, *values)


def offboard_and_arm(link, mav) -> None:
    """OFFBOARD (PX4's main mode), then the arming: after setpoints have streamed."""
    command_long(link, mav.MAV_CMD_DO_SET_MODE, mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, PX4_OFFBOARD)
    command_long(link, mav.MAV_CMD_COMPONENT_ARM_DISARM, 1)


def naive_pilot(port: int, seconds: float) -> None:
    """The naive pilot: each position answered at once with a P-P attitude and thrust."""
    from pymavlink import mavutil  # after madrc_offboard's import has chosen MAVLink 2

    link = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=255)
    link.wait_heartbeat(timeout=30)
    started = time.monotonic()
    armed_at = None
    while time.monotonic() - started < seconds + 6.0:
        message = link.recv_match(type="LOCAL_POSITION_NED", blocking=True, timeout=1.0)
        if message is None:
            continue
        answer(link, message)
        now = time.monotonic()
        if armed_at is None and now - started > 1.5:  # setpoints streamed first: OFFBOARD
            offboard_and_arm(link, mavutil.mavlink)
            armed_at = now
    link.close()


def ours(port: int, log_dir: Path) -> None:
    subprocess.run(
        [
            sys.executable,
            "-m",
            "madrc_offboard",
            "fly",
            "--mission",
            str(MISSION),
            "--connect",
            f"udpin:127.0.0.1:{port}",
            "--log-dir",
            str(log_dir),
        ],
        stderr=subprocess.DEVNULL,
        check=True,
        timeout=180,
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=20.0, help="the naive pilot's hover")
    add_cpu_latency_option(parser, "both pilots")
    args = parser.parse_args()
    seconds = args.seconds
    hold_asked(args)
    figures = {}
    with tempfile.TemporaryDirectory(prefix="bench-naive-") as tmp:
        for name in ("naive", "fly"):
            port, timing = free_udp_port(), Path(tmp) / f"{name}.json"
            emulator = _emulator(port, timing)
            try:
                if name == "naive":
                    naive_pilot(port, seconds)
                else:
                    ours(port, Path(tmp) / "logs")
            finally:
                figures[name] = _stop(emulator, timing)
    print("outside view, one vehicle: LOCAL_POSITION_NED written → SET_ATTITUDE_TARGET received")
    print(f"{'pilot':<8} {'samples':>8} {'p50 ms':>8} {'p99 ms':>8}")
    for name, latency in figures.items():
        print(f"{name:<8} {latency['count']:>8} {latency['p50']:8.3f} {latency['p99']:8.3f}")
    naive, fly = figures["naive"], figures["fly"]
    print(
        f"fly / naive: p50 {fly['p50'] / naive['p50']:.2f}×, p99 {fly['p99'] / naive['p99']:.2f}×"
    )


if __name__ == "__main__":
    main()
