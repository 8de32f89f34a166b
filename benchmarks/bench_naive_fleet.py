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
import tempfile
import time
from pathlib import Path

import numpy as np
from bench_fleet import _cpu_s, emulator_command
from bench_naive import (
    PX4_OFFBOARD,
    _quaternion,
    answer,
    command_long,
    naive_law,
    offboard_and_arm,
)
from soak import last_row

from madrc_offboard.demo import free_udp_ports
from madrc_offboard.mavlink import mavlink

POSITION_ID = mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED
HEARTBEAT_ID = mavlink.MAVLINK_MSG_ID_HEARTBEAT
POSITION_US = 20_000  # the position asked for at 50 Hz, as the daemon asks for it

ARM_AFTER_S = 1.5  # of setpoints streamed before OFFBOARD and the arming (PX4's rule)
SETTLE_S = 8.0  # after the last vehicle armed: its climb, then the hover measured


class Window:
    """The hover measured: from SETTLE_S after the last of ``vehicles`` armed, ``seconds``
    long; this process's CPU over it, a vehicle-tick at 50 Hz."""

    def __init__(self, vehicles: int, seconds: float) -> None:
        self.vehicles, self.seconds = vehicles, seconds
        self.armed, self.last_armed_s = 0, 0.0
        self.started_s = time.monotonic()
        self.from_s: float | None = None
        self.cpu_from_s = 0.0

    def arming(self) -> None:
        self.armed += 1
        self.last_armed_s = time.monotonic()

    def over(self) -> bool:
        now = time.monotonic()
        settled = self.armed == self.vehicles and now - self.last_armed_s > SETTLE_S
        if self.from_s is None and settled:
            self.from_s, self.cpu_from_s = now, _cpu_s([os.getpid()])
        timed_out = now - self.started_s > self.seconds + 60.0  # a vehicle that never armed
        return timed_out or (self.from_s is not None and now - self.from_s >= self.seconds)

    def cpu_per_tick_s(self) -> float:
        """-1: the window never began (a vehicle did not arm)."""
        if self.from_s is None:
            return -1.0
        ticks = self.vehicles * 50.0 * (time.monotonic() - self.from_s)
        return (_cpu_s([os.getpid()]) - self.cpu_from_s) / ticks


def _fly(ports: list[int], seconds: float, ready, cpu) -> None:
    """One pymavlink pilot process: its vehicles' links in one loop, each sample answered
    at once (``bench_naive.answer``)."""
    from pymavlink import mavutil  # after madrc_offboard's import has chosen MAVLink 2

    mav = mavutil.mavlink
    links = [mavutil.mavlink_connection(f"udpin:127.0.0.1:{p}", source_system=255) for p in ports]
    selector = selectors.DefaultSelector()
    for link in links:
        link.port.setblocking(False)
        selector.register(link.port, selectors.EVENT_READ, link)
    window = Window(len(links), seconds)
    ready.set()
    first_sample_s: dict[int, float] = {}
    asked, armed = set(), set()
    while not window.over():
        for key, _ in selector.select(timeout=0.5):
            link = key.data
            while (message := link.recv_msg()) is not None:
                if message.get_type() != "LOCAL_POSITION_NED":
                    if id(link) not in asked and link.target_system:
                        asked.add(id(link))  # the vehicle's default rate is slower
                        command_long(
                            link, mav.MAV_CMD_SET_MESSAGE_INTERVAL, POSITION_ID, POSITION_US
                        )
                    continue
                answer(link, message)
                first = first_sample_s.setdefault(id(link), time.monotonic())
                if id(link) not in armed and time.monotonic() - first > ARM_AFTER_S:
                    offboard_and_arm(link, mav)
                    armed.add(id(link))
                    window.arming()
    cpu.value = window.cpu_per_tick_s()
    for link in links:
        link.close()


def _fly_raw(ports: list[int], seconds: float, ready, cpu) -> None:
    """The floor of a Python pilot: raw non-blocking sockets in one ``selectors`` loop,
    each datagram's frames read with the daemon's own codec (``mavlink.frame_values``:
    one ``struct`` call and the CRC, no message object) and each LOCAL_POSITION_NED
    answered with the daemon's own framing (``mavlink.attitude_target_frame``)."""
    from madrc_offboard.mavlink import attitude_target_frame, frame_values, mavlink, pack

    vehicles = []
    selector = selectors.DefaultSelector()
    for port in ports:
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.bind(("127.0.0.1", port))
        sock.setblocking(False)
        mav = mavlink.MAVLink(None, srcSystem=255, srcComponent=0)
        mav.WIRE_PROTOCOL_VERSION = "2.0"
        vehicle = {"sock": sock, "mav": mav, "target": None, "address": None}
        vehicle |= {"first_s": None, "armed": False}
        vehicles.append(vehicle)
        selector.register(sock, selectors.EVENT_READ, vehicle)
    window = Window(len(vehicles), seconds)
    ready.set()

    def command(vehicle, number: int, *params: float) -> None:
        values = (*params, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)[:7]
        message = mavlink.MAVLink_command_long_message(*vehicle["target"], number, 0, *values)
        vehicle["sock"].sendto(pack(vehicle["mav"], message), vehicle["address"])

    def answer_raw(vehicle, values, address) -> None:
        roll, pitch, thrust = naive_law(values[1:4], values[4:7])
        frame = attitude_target_frame(
            vehicle["mav"], values[0], *vehicle["target"], 0b00000111,
            _quaternion(roll, pitch, 0.0), thrust,
        )  # fmt: skip
        vehicle["sock"].sendto(frame, address)
        now = time.monotonic()
        if vehicle["first_s"] is None:
            vehicle["first_s"] = now
        elif not vehicle["armed"] and now - vehicle["first_s"] > ARM_AFTER_S:
            command(
                vehicle,
                mavlink.MAV_CMD_DO_SET_MODE,
                mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                PX4_OFFBOARD,
            )
            command(vehicle, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
            vehicle["armed"] = True
            window.arming()

    while not window.over():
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
                    if vehicle["target"] is None and message_id == HEARTBEAT_ID:
                        vehicle["target"] = (data[start + 5], data[start + 6])
                        vehicle["address"] = address
                        command(
                            vehicle, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, POSITION_ID, POSITION_US
                        )
                    elif message_id == POSITION_ID and vehicle["target"] is not None:
                        answer_raw(vehicle, values, address)
                    start = end
    cpu.value = window.cpu_per_tick_s()
    for vehicle in vehicles:
        vehicle["sock"].close()


PILOTS = {"pymavlink": _fly, "raw": _fly_raw}


def run(vehicles: int, processes: int, seconds: float, directory: Path, pilot: str) -> dict:
    base = free_udp_ports(vehicles)
    timing_path = directory / f"timing-{vehicles}.json"
    count = min(processes, vehicles)
    shares = [list(range(base + k, base + vehicles, count)) for k in range(count)]
    context = multiprocessing.get_context("spawn")
    readies = [context.Event() for _ in shares]
    cpus = [context.Value("d", -1.0) for _ in shares]
    pilots = [
        context.Process(target=PILOTS[pilot], args=(share, seconds, ready, cpu))
        for share, ready, cpu in zip(shares, readies, cpus, strict=True)
    ]
    for process in pilots:
        process.start()
    for ready in readies:
        ready.wait(60)
    emulator = subprocess.Popen(
        emulator_command(vehicles, base, directory / f"truth-{vehicles}.csv", timing_path),
        stderr=subprocess.DEVNULL,
    )
    try:
        for process in pilots:
            process.join(seconds + 120)
    finally:
        emulator.send_signal(signal.SIGINT)
        emulator.wait(60)
        for process in pilots:
            if process.is_alive():
                process.kill()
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
