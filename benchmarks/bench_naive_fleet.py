"""The issue's naive pilot flying a fleet: what the yardstick itself does at M vehicles.

Issue 9 asks one daemon to answer 100 vehicles at p99 ≤ 5 ms on this 2-core machine, and
measures one vehicle against "a 100-line pymavlink P-P pilot" (``bench_naive.py``). This
runs that pilot on a fleet: ``emulator --vehicles M`` (one process, consecutive ports,
one burst a period, as ``bench_fleet.py``'s) and the pilot in ``--processes`` processes
(2: one a core, as ``serve``'s workers), each with its share of the vehicles on
pymavlink connections in one ``selectors`` loop. Each LOCAL_POSITION_NED, asked for at
50 Hz (SET_MESSAGE_INTERVAL), is answered at once with the P-P attitude and thrust of
``bench_naive.naive_pilot`` — nothing else: no supervisor, reference, observer,
predictor or log. Every vehicle arms in OFFBOARD and hovers at 1 m for ``--seconds``.

``--pilot raw`` is the floor of any Python pilot: raw sockets and the daemon's own codec
(``mavlink.frame_values``, ``mavlink.attitude_target_frame``) in place of pymavlink's
parser and packer, the same law.

Printed per M, as ``bench_fleet.py`` prints them (the emulator's kernel stamps): latency
p50 over all vehicles' samples and the worst vehicle's p99, the period's worst p99, the
longest setpoint gap and the gaps over 40 ms (in brackets, those in which the emulator
sent no state for 40 ms either: the machine held both, ``sim_bridge/timing.py``), how
many vehicles hovered above 0.5 m at the end (the ground truth), and each pilot
process's CPU a vehicle-tick over the hover. Prints figures; asserts nothing.

    PYTHONPATH=. .venv/bin/python benchmarks/bench_naive_fleet.py [--processes 2]
        [--pilot pymavlink|raw|both] [1 10 50 100]
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import os
import selectors
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from bench_fleet import _cpu_s
from bench_naive import GRAVITY, HOVER_THRUST, PX4_OFFBOARD, _quaternion
from soak import last_row

from madrc_offboard.demo import free_udp_ports

HOVER_AT = (0.0, 0.0, -1.0)  # NED m
ARM_AFTER_S = 1.5  # of setpoints streamed before OFFBOARD and the arming (PX4's rule)


def _law(position, velocity) -> tuple[float, float, float]:
    """``bench_naive.naive_pilot``'s P-P law to a 1 m hover: roll, pitch (rad), thrust."""
    kp, kv = 1.5, 3.0  # position → velocity → acceleration
    accel = [kv * (kp * (t - p) - v) for t, p, v in zip(HOVER_AT, position, velocity, strict=True)]
    specific = GRAVITY - accel[2]
    roll = max(-0.35, min(0.35, accel[1] / GRAVITY))
    pitch = max(-0.35, min(0.35, -accel[0] / GRAVITY))
    return roll, pitch, max(0.05, min(0.9, HOVER_THRUST * specific / GRAVITY))


def _fly(ports: list[int], seconds: float, ready, cpu) -> None:
    """One pymavlink pilot process: its vehicles' links in one loop, each sample answered
    at once."""
    from pymavlink import mavutil  # after madrc_offboard's import has chosen MAVLink 2

    links = [mavutil.mavlink_connection(f"udpin:127.0.0.1:{p}", source_system=255) for p in ports]
    selector = selectors.DefaultSelector()
    for link in links:
        link.port.setblocking(False)
        selector.register(link.port, selectors.EVENT_READ, link)
    ready.set()
    first_sample: dict[int, float] = {}
    armed: set[int] = set()
    asked: set[int] = set()
    started = time.monotonic()
    hover_from = None
    cpu_from = 0.0
    while time.monotonic() - started < seconds + 15.0:
        now = time.monotonic()
        if hover_from is None and len(armed) == len(links) and now - max(first_sample.values()) > 8:
            hover_from, cpu_from = now, _cpu_s([os.getpid()])
        if hover_from is not None and now - hover_from >= seconds:
            break
        for key, _ in selector.select(timeout=0.5):
            link = key.data
            while True:
                message = link.recv_msg()
                if message is None:
                    break
                if message.get_type() != "LOCAL_POSITION_NED":
                    if id(link) not in asked and link.target_system:
                        _stream_at_50_hz(link, mavutil.mavlink)
                        asked.add(id(link))
                    continue
                roll, pitch, thrust = _law(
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
                index = id(link)
                first_sample.setdefault(index, time.monotonic())
                if index not in armed and time.monotonic() - first_sample[index] > ARM_AFTER_S:
                    _offboard_and_arm(link, mavutil.mavlink)
                    armed.add(index)
    ticks_s = len(links) * 50.0 * seconds
    cpu.value = (_cpu_s([os.getpid()]) - cpu_from) / ticks_s if hover_from is not None else -1.0
    for link in links:
        link.close()


def _fly_raw(ports: list[int], seconds: float, ready, cpu) -> None:
    """The floor of a Python pilot: raw non-blocking sockets in one ``selectors`` loop,
    each datagram's frames read with the daemon's own codec (``mavlink.frame_values``:
    one ``struct`` call and the CRC, no message object) and each LOCAL_POSITION_NED
    answered with the daemon's own framing (``mavlink.attitude_target_frame``)."""
    from madrc_offboard.mavlink import attitude_target_frame, frame_values, mavlink, pack

    position_id = mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED
    heartbeat_id = mavlink.MAVLINK_MSG_ID_HEARTBEAT
    vehicles = []
    selector = selectors.DefaultSelector()
    for port in ports:
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.bind(("127.0.0.1", port))
        sock.setblocking(False)
        mav = mavlink.MAVLink(None, srcSystem=255, srcComponent=0)
        mav.WIRE_PROTOCOL_VERSION = "2.0"
        vehicle = {"sock": sock, "mav": mav, "target": None, "address": None, "first": None}
        vehicles.append(vehicle)
        selector.register(sock, selectors.EVENT_READ, vehicle)
    ready.set()

    def command(vehicle, number: int, *params: float) -> None:
        system, component = vehicle["target"]
        message = mavlink.MAVLink_command_long_message(
            system, component, number, 0, *(list(params) + [0.0] * 7)[:7]
        )
        vehicle["sock"].sendto(pack(vehicle["mav"], message), vehicle["address"])

    started = time.monotonic()
    hover_from, cpu_from, armed = None, 0.0, 0
    while time.monotonic() - started < seconds + 15.0:
        now = time.monotonic()
        firsts = [v["first"] for v in vehicles]
        if hover_from is None and armed == len(vehicles) and now - max(firsts) > 8:
            hover_from, cpu_from = now, _cpu_s([os.getpid()])
        if hover_from is not None and now - hover_from >= seconds:
            break
        for key, _ in selector.select(timeout=0.5):
            vehicle = key.data
            while True:
                try:
                    data, address = vehicle["sock"].recvfrom(2048)
                except BlockingIOError:
                    break
                start = 0
                while (found := frame_values(data, start)) is not None:
                    end, _, values = found
                    message_id = data[start + 7] | data[start + 8] << 8
                    if vehicle["target"] is None and message_id == heartbeat_id:
                        vehicle["target"] = (data[start + 5], data[start + 6])
                        vehicle["address"] = address
                        command(vehicle, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, position_id, 20000)
                    elif message_id == position_id and vehicle["target"] is not None:
                        roll, pitch, thrust = _law(values[1:4], values[4:7])
                        system, component = vehicle["target"]
                        frame = attitude_target_frame(
                            vehicle["mav"],
                            values[0],
                            system,
                            component,
                            0b00000111,
                            _quaternion(roll, pitch, 0.0),
                            thrust,
                        )
                        vehicle["sock"].sendto(frame, address)
                        if vehicle["first"] is None:
                            vehicle["first"] = time.monotonic()
                        elif (
                            vehicle["first"] > 0
                            and time.monotonic() - vehicle["first"] > ARM_AFTER_S
                        ):
                            command(
                                vehicle,
                                mavlink.MAV_CMD_DO_SET_MODE,
                                mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                                PX4_OFFBOARD,
                            )
                            command(vehicle, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
                            vehicle["first"] = -vehicle["first"]  # asked: the sign says so
                            armed += 1
                    start = end
    ticks_s = len(vehicles) * 50.0 * seconds
    cpu.value = (_cpu_s([os.getpid()]) - cpu_from) / ticks_s if hover_from is not None else -1.0
    for vehicle in vehicles:
        vehicle["sock"].close()


def _stream_at_50_hz(link, mav) -> None:
    """LOCAL_POSITION_NED at 50 Hz (SET_MESSAGE_INTERVAL), as the daemon asks for it: the
    vehicle's default rate is slower."""
    link.mav.command_long_send(
        link.target_system,
        link.target_component,
        mav.MAV_CMD_SET_MESSAGE_INTERVAL,
        0,
        mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
        20000,
        0,
        0,
        0,
        0,
        0,
    )


def _offboard_and_arm(link, mav) -> None:
    link.mav.command_long_send(
        link.target_system,
        link.target_component,
        mav.MAV_CMD_DO_SET_MODE,
        0,
        mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
        PX4_OFFBOARD,
        0,
        0,
        0,
        0,
        0,
    )
    link.mav.command_long_send(
        link.target_system,
        link.target_component,
        mav.MAV_CMD_COMPONENT_ARM_DISARM,
        0,
        1,
        0,
        0,
        0,
        0,
        0,
        0,
    )


PILOTS = {"pymavlink": _fly, "raw": _fly_raw}


def run(vehicles: int, processes: int, seconds: float, directory: Path, pilot: str) -> dict:
    base = free_udp_ports(vehicles)
    timing_path = directory / f"timing-{vehicles}.json"
    processes = min(processes, vehicles)
    shares = [list(range(base + k, base + vehicles, processes)) for k in range(processes)]
    context = multiprocessing.get_context("spawn")
    readies = [context.Event() for _ in shares]
    cpus = [context.Value("d", -1.0) for _ in shares]
    pilots = [
        context.Process(target=PILOTS[pilot], args=(share, seconds, ready, cpu))
        for share, ready, cpu in zip(shares, readies, cpus, strict=True)
    ]
    for pilot in pilots:
        pilot.start()
    for ready in readies:
        ready.wait(60)
    emulator = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "madrc_offboard",
            "emulator",
            "--vehicles",
            str(vehicles),
            "--connect",
            f"udpout:127.0.0.1:{base}",
            "--timing-out",
            str(timing_path),
            "--truth",
            str(directory / f"truth-{vehicles}.csv"),
        ],
        stderr=subprocess.DEVNULL,
    )
    try:
        for pilot in pilots:
            pilot.join(seconds + 120)
    finally:
        emulator.send_signal(signal.SIGINT)
        emulator.wait(60)
        for pilot in pilots:
            if pilot.is_alive():
                pilot.kill()
    timing = json.loads(timing_path.read_text())
    timing = timing if isinstance(timing, list) else [timing]
    flown = [t for t in timing if t["latency_ms"]["count"]]
    truths = (
        [directory / f"truth-{vehicles}.csv"]
        if vehicles == 1
        else [directory / f"truth-{vehicles}-{k + 1}.csv" for k in range(vehicles)]
    )
    hovering = sum(1 for path in truths if len(row := last_row(path)) > 3 and -float(row[3]) > 0.5)
    return {
        "vehicles": vehicles,
        "hovering": hovering,
        "latency_p50": float(np.median([t["latency_ms"]["p50"] for t in flown])),
        "latency_p99": max(t["latency_ms"]["p99"] for t in flown),
        "period_p99": max(t["setpoint_period_ms"]["p99"] or 0.0 for t in flown),
        "gap": max(t["max_gap_ms"] or 0.0 for t in flown),
        "gaps": sum(t["gaps_over_40ms"] for t in flown),
        # … in which the emulator sent no state for 40 ms either: the machine held both
        "unasked": sum(t["gaps_over_40ms_unasked"] for t in flown),
        "cpu_ms": [1000.0 * c.value for c in cpus],
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("counts", nargs="*", type=int, default=[1, 10, 50, 100])
    parser.add_argument("--processes", type=int, default=os.cpu_count() or 1)
    parser.add_argument("--seconds", type=float, default=15.0, help="the hover measured")
    parser.add_argument(
        "--pilot", choices=[*PILOTS, "both"], default="both", help="pymavlink's, or the raw one"
    )
    args = parser.parse_args()
    pilots = list(PILOTS) if args.pilot == "both" else [args.pilot]
    with tempfile.TemporaryDirectory(prefix="bench-naive-fleet-") as tmp:
        for pilot in pilots:
            print(f"the {pilot} pilot, {args.processes} processes, hovering {args.seconds:g} s")
            print(
                f"{'M':>4} {'latency p50':>12} {'worst p99':>10} {'period p99':>11} "
                f"{'longest gap':>12} {'> 40 ms (held)':>15} {'hovering':>9}  CPU a vehicle-tick"
            )
            for vehicles in args.counts:
                r = run(vehicles, args.processes, args.seconds, Path(tmp), pilot)
                cpu = ", ".join(f"{c:.3f}" for c in r["cpu_ms"])
                print(
                    f"{vehicles:>4} {r['latency_p50']:9.3f} ms {r['latency_p99']:7.3f} ms "
                    f"{r['period_p99']:8.1f} ms {r['gap']:9.1f} ms "
                    f"{r['gaps']:>6} ({r['unasked']:>5}) "
                    f"{r['hovering']:>9}  {cpu} ms",
                    flush=True,
                )


if __name__ == "__main__":
    main()
