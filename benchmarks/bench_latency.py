"""Where a position's answer spends its time: datagram in → setpoint's sendto out.

One vehicle, the real-time emulator as a subprocess over loopback UDP, the agent in
this process (so that its path can be stamped): it takes off, hovers and flies the
unit ramp. Each answered sample is stamped at
  readable   the link's reader is called (the loop woke on the socket)
  parsed     the datagram is parsed and dispatched (telemetry has the sample)
  tick       the ticker's batch starts
  core_in    the tick has its core.step arguments (supervisor, reference, inputs)
  core_out   the core's step returned (``ticker.step_alone``)
  send_in    the setpoint is built (quaternion, thrust) and goes to pymavlink
  sent       sendto returned (and the tlog has it)
and the figures are the medians and p99 of each stage, in ms. A second table times the
parts inside the stages (each function's own calls while its sample is answered,
summed: the first table's stages less these is the glue between them — the loop, the
ticker's bookkeeping, the generator). Each part is wrapped, which costs about 1 µs a
call: the flight is a little slower than unwrapped. The outside view (the emulator's
clock: LOCAL_POSITION_NED written → SET_ATTITUDE_TARGET received) is
``bench_fleet.py``'s. Prints figures; asserts nothing.

    PYTHONPATH=. .venv/bin/python benchmarks/bench_latency.py [--cpu-latency-us 0]
"""

from __future__ import annotations

import argparse
import asyncio
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from bench_wake import add_cpu_latency_option, hold_asked
from pymavlink import mavutil

from madrc_offboard import link as link_module
from madrc_offboard import reference as reference_module
from madrc_offboard import telemetry as telemetry_module
from madrc_offboard import ticker as ticker_module
from madrc_offboard import vehicle as vehicle_module
from madrc_offboard.config import parse_config
from madrc_offboard.demo import free_udp_port
from madrc_offboard.link import VehicleLink
from madrc_offboard.mission import load_mission
from madrc_offboard.vehicle import VehicleAgent

STAGES = ("readable", "parsed", "tick", "core_in", "core_out", "send_in", "sent")
# (stage, what is timed, where the function is looked up and replaced, its name there)
PARTS = (
    ("readable → parsed", "the arrival from its kernel stamp", "link", "_arrival"),
    ("readable → parsed", "decode_frames", "link", "decode_frames"),
    ("readable → parsed", "telemetry: checks, the sample", "telemetry", "Telemetry.on_message"),
    ("readable → parsed", "the ticker told", "ticker", "Ticker.sample_arrived"),
    ("tick → core_in", "the situation", "vehicle", "VehicleAgent._situation"),
    ("tick → core_in", "the supervisor's rules", "vehicle", "supervise"),
    ("tick → core_in", "the reference (Shaper.step)", "reference", "Shaper.step"),
    ("tick → core_in", "the measured position", "vehicle", "VehicleAgent._measured_position"),
    ("tick → core_in", "the measured attitude", "vehicle", "VehicleAgent._measured_attitude"),
    ("send_in → sent", "the frame", "link", "attitude_target_frame"),
    ("send_in → sent", "sendto (pymavlink's write)", "mavutil", "mavudp.write"),
    ("both", "tlog rows (in and out)", "link", "Tlog.write"),
)  # fmt: skip
MISSION = Path(__file__).resolve().parents[1] / "madrc_offboard" / "missions" / "unit-ramp.yaml"


def _stamping():
    """Wrap the path's functions so that each records perf_counter() at its stage."""
    now = time.perf_counter
    stamps: dict[str, float] = {}
    rows: list[list[float]] = []
    parts: dict[str, float] = {}  # this sample's parts so far (``_time_parts``)
    parts_rows: list[dict] = []
    _time_parts(parts)

    readable = VehicleLink._readable

    def stamped_readable(self):
        stamps.clear()
        parts.clear()
        stamps["readable"] = now()
        readable(self)
        stamps.setdefault("parsed", now())

    run = ticker_module.Ticker._run

    def stamped_run(self):
        stamps["tick"] = now()
        run(self)

    step = ticker_module.step_alone  # one vehicle: its step, on floats or core.step's

    def stamped_step(call):
        stamps["core_in"] = now()
        result = step(call)
        stamps["core_out"] = now()
        return result

    attitude_target = VehicleLink.attitude_target

    def stamped_attitude_target(self, *args, **kwargs):
        stamps["send_in"] = now()
        attitude_target(self, *args, **kwargs)
        stamps["sent"] = now()
        if all(stage in stamps for stage in STAGES):
            rows.append([stamps[stage] for stage in STAGES])
            parts_rows.append(dict(parts))
        stamps.clear()
        parts.clear()

    VehicleLink._readable = stamped_readable
    ticker_module.Ticker._run = stamped_run
    ticker_module.step_alone = stamped_step
    VehicleLink.attitude_target = stamped_attitude_target
    return rows, parts_rows


def _timed(function, name: str, parts: dict):
    now = time.perf_counter

    def timed(*args, **kwargs):
        started = now()
        try:
            return function(*args, **kwargs)
        finally:
            parts[name] = parts.get(name, 0.0) + now() - started

    return timed


def _time_parts(parts: dict) -> None:
    """Wrap each of PARTS, adding its calls' durations to ``parts`` under its name."""
    modules = {
        "link": link_module,
        "telemetry": telemetry_module,
        "ticker": ticker_module,
        "vehicle": vehicle_module,
        "reference": reference_module,
        "mavutil": mavutil,
    }
    for _, name, module, attribute in PARTS:
        owner = modules[module]
        *path, last = attribute.split(".")
        for step in path:
            owner = getattr(owner, step)
        setattr(owner, last, _timed(getattr(owner, last), name, parts))


async def _fly(port: int) -> None:
    config = parse_config(f'vehicles: [{{name: bench, connect: "udpin:127.0.0.1:{port}"}}]\n')
    logs = Path(tempfile.mkdtemp(prefix="bench-latency-"))  # as the daemon: with its logs
    agent = VehicleAgent(config.vehicles[0], config, logs)
    await agent.start()
    for _ in range(500):
        if agent.heartbeat is not None and agent.sample is not None:
            break
        await asyncio.sleep(0.02)
    try:
        await agent.takeoff(1.0)
        await agent.fly_mission(load_mission(MISSION))
        await agent.land()
    finally:
        await agent.stop()
        shutil.rmtree(logs, ignore_errors=True)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_cpu_latency_option(parser, "the agent and its emulator")
    hold_asked(parser.parse_args())
    port = free_udp_port()
    emulator = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "madrc_offboard",
            "emulator",
            "--connect",
            f"udpout:127.0.0.1:{port}",
        ],
        stderr=subprocess.DEVNULL,
    )
    try:
        rows, parts_rows = _stamping()
        asyncio.run(_fly(port))
    finally:
        emulator.terminate()
        emulator.wait(30)
    times = np.array(rows)
    print(f"{len(times)} answered samples (one vehicle, real time)")
    print(f"{'stage':<22} {'p50 ms':>8} {'p99 ms':>8}")
    for index in range(1, len(STAGES)):
        spans = 1000.0 * (times[:, index] - times[:, index - 1])
        name = f"{STAGES[index - 1]} → {STAGES[index]}"
        print(f"{name:<22} {np.percentile(spans, 50):8.3f} {np.percentile(spans, 99):8.3f}")
    total = 1000.0 * (times[:, -1] - times[:, 0])
    print(
        f"{'readable → sent':<22} {np.percentile(total, 50):8.3f} {np.percentile(total, 99):8.3f}"
    )
    print(f"\n{'stage':<18} {'part':<38} {'p50 ms':>8} {'p99 ms':>8}")
    for stage, name, _, _ in PARTS:
        spans = 1000.0 * np.array([row.get(name, 0.0) for row in parts_rows])
        p50, p99 = np.percentile(spans, 50), np.percentile(spans, 99)
        print(f"{stage:<18} {name:<38} {p50:8.3f} {p99:8.3f}")


if __name__ == "__main__":
    main()
