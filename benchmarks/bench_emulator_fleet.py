"""The emulator's cost per vehicle: ``emulator --vehicles M`` in real time, M = 1 … 150.

A real `madrc-offboard emulator --vehicles M` process on loopback UDP, and a lean
pilot in this process on M consecutive ports that flies every vehicle as a
controller would: 50 Hz LOCAL_POSITION_NED asked for, a second of level idle
setpoints, OFFBOARD, arm, then a climb to 1 m and a hover, answering each
position with a SET_ATTITUDE_TARGET (pymavlink-encoded, a plain PD on the height).
The figure is the emulator's busy time (wall time minus its time waiting on the
link) per vehicle-step, from its own summary (``busy_speed_x``), and its CPU time
per step (``cpu_s``: busy time also counts being descheduled, by this pilot or
anything else on the machine); with them the outside-view latency and setpoint
period it measured (which include this pilot's own cost).

Prints figures; asserts nothing.
`python benchmarks/bench_emulator_fleet.py [--phase-groups G] [M ...]` (G: the
emulator's, passed on, at most M; its default, 1, steps a fleet all at once).
"""

from __future__ import annotations

import json
import random
import select
import signal
import socket
import struct
import subprocess
import sys
import tempfile
from pathlib import Path

from madrc_offboard.mavlink import frame_message_ids, mavlink

FLEETS = (1, 10, 50, 100, 150)
SIM_SECONDS = 12.0
STATE = mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED
HEARTBEAT = mavlink.MAVLINK_MSG_ID_HEARTBEAT
HOVER_THRUST = 0.421
ARMED = mavlink.MAV_MODE_FLAG_SAFETY_ARMED
LPN = struct.Struct("<Iffffff")


def _frames(data: bytes):
    """(message id, payload) of each MAVLink 2 frame in a datagram (no CRC check)."""
    i = 0
    while i + 12 <= len(data) and data[i] == 0xFD:
        length = data[i + 1]
        message_id = data[i + 7] | data[i + 8] << 8 | data[i + 9] << 16
        yield message_id, data[i + 10 : i + 10 + length]
        i += 12 + length + (13 if data[i + 2] & 0x01 else 0)


class LeanPilot:
    """M vehicles flown from one epoll loop: bring-up by the clock, then a height PD."""

    def __init__(self, count: int) -> None:
        self.count = count
        self.sockets = self._bind(count)
        self.base_port = self.sockets[0].getsockname()[1]
        self.mav = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
        self.peers: list[tuple | None] = [None] * count
        self.armed = [False] * count
        self.asked = [False] * count
        self.next_command_s = [1.5] * count
        self.by_fd = {s.fileno(): k for k, s in enumerate(self.sockets)}
        self.poller = select.epoll()
        for s in self.sockets:
            self.poller.register(s.fileno(), select.EPOLLIN)

    @staticmethod
    def _bind(count: int) -> list[socket.socket]:
        for _ in range(50):
            base, sockets = random.randrange(20_000, 60_000), []
            try:
                for k in range(count):
                    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                    sockets.append(s)
                    s.bind(("127.0.0.1", base + k))
                    s.setblocking(False)
                return sockets
            except OSError:
                for s in sockets:
                    s.close()
        raise RuntimeError(f"no {count} consecutive free UDP ports")

    def _send(self, k: int, message) -> None:
        if self.peers[k] is not None:
            self.sockets[k].sendto(message.pack(self.mav), self.peers[k])

    def _command(self, k: int, command: int, *params: float) -> None:
        values = [*params, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0][:7]
        self._send(k, self.mav.command_long_encode(k + 1, 1, command, 0, *values))

    def _on_datagram(self, k: int, data: bytes) -> None:
        if not self.asked[k]:
            self.asked[k] = True
            self._command(k, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, STATE, 20_000)
        if STATE not in frame_message_ids(data) and HEARTBEAT not in frame_message_ids(data):
            return
        for message_id, payload in _frames(data):
            if message_id == HEARTBEAT and len(payload) > 6:
                self.armed[k] = bool(payload[6] & ARMED)
            elif message_id == STATE:
                boot_ms, _, _, down, _, _, vd = LPN.unpack(payload.ljust(LPN.size, b"\0"))
                self._answer(k, boot_ms / 1000.0, down, vd)

    def _answer(self, k: int, sim_s: float, down_m: float, vd_m_s: float) -> None:
        thrust = 0.0
        if self.armed[k]:
            thrust = min(max(HOVER_THRUST + 0.12 * (down_m + 1.0) + 0.12 * vd_m_s, 0.05), 0.9)
        elif sim_s >= self.next_command_s[k]:  # OFFBOARD after a second of setpoints, arm
            self.next_command_s[k] = sim_s + 0.5
            self._command(k, mavlink.MAV_CMD_DO_SET_MODE, 1, 6)
            self._command(k, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        q = [1.0, 0.0, 0.0, 0.0]
        self._send(
            k,
            self.mav.set_attitude_target_encode(
                round(sim_s * 1000), k + 1, 1, 0b111, q, 0.0, 0.0, 0.0, thrust
            ),
        )

    def fly(self, process: subprocess.Popen) -> None:
        while process.poll() is None:
            for fd, _ in self.poller.poll(0.2):
                k = self.by_fd[fd]
                while True:
                    try:
                        data, peer = self.sockets[k].recvfrom(65535)
                    except (BlockingIOError, ConnectionRefusedError):
                        break
                    self.peers[k] = peer
                    self._on_datagram(k, data)

    def close(self) -> None:
        self.poller.close()
        for s in self.sockets:
            s.close()


def run(count: int, sim_seconds: float = SIM_SECONDS, extra: tuple[str, ...] = ()) -> dict:
    """One fleet: the emulator's summary (with ``armed``, how many the pilot armed)."""
    pilot = LeanPilot(count)
    # a file, not a pipe: a fleet's summary outgrows a pipe this loop does not read
    stderr_file = tempfile.TemporaryFile("w+")
    process = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "madrc_offboard",
            "emulator",
            "--vehicles",
            str(count),
            "--connect",
            f"udpout:127.0.0.1:{pilot.base_port}",
            "--duration",
            str(sim_seconds),
            *extra,
        ],
        stderr=stderr_file,
        stdout=subprocess.DEVNULL,
    )
    try:
        pilot.fly(process)
        process.wait(timeout=60)
    finally:
        if process.poll() is None:
            process.send_signal(signal.SIGTERM)
            process.wait(timeout=30)
        pilot.close()
        stderr_file.seek(0)
        stderr = stderr_file.read()
        stderr_file.close()
    lines = [line for line in stderr.splitlines() if '"emulator_stopped"' in line]
    if not lines:
        raise RuntimeError(f"the emulator did not stop cleanly:\n{stderr}")
    summary = json.loads(lines[-1])
    summary["armed"] = sum(pilot.armed)
    return summary


def _percentile_of(timings: list[dict], key: str, field: str) -> float | None:
    values = [t[key][field] for t in timings if t[key][field] is not None]
    return max(values) if values else None


def main(fleets: tuple[int, ...] = FLEETS, extra: tuple[str, ...] = ()) -> None:
    print(
        f"emulator --vehicles M {' '.join(extra)}, real time, {SIM_SECONDS:.0f} simulated s, "
        "a lean pilot answering every 50 Hz position (bring-up, climb to 1 m, hover):"
    )
    print(
        "     M  busy µs/vehicle-step  busy ms/step  cpu ms/step  busy_speed_x  speed_x  "
        "armed  worst latency p50/p99 ms  worst period p99 ms  gaps>40ms"
    )
    for count in fleets:
        groups = extra and ("--phase-groups", str(min(int(extra[1]), count)))
        s = run(count, extra=groups)
        timings = s["timing"] if isinstance(s["timing"], list) else [s["timing"]]
        busy_s = s["sim_s"] / s["busy_speed_x"]
        per_step_ms = 1000.0 * busy_s / s["steps"]
        cpu_ms = 1000.0 * s["cpu_s"] / s["steps"]
        p50 = _percentile_of(timings, "latency_ms", "p50")
        p99 = _percentile_of(timings, "latency_ms", "p99")
        period = _percentile_of(timings, "setpoint_period_ms", "p99")
        gaps = sum(t["gaps_over_40ms"] for t in timings)
        print(
            f"  {count:4d}  {1000 * per_step_ms / count:20.1f}  {per_step_ms:12.2f}  "
            f"{cpu_ms:11.2f}  {s['busy_speed_x']:12.1f}  {s['speed_x']:7.2f}  {s['armed']:5d}  "
            f"{p50:11.2f} / {p99:8.2f}  {period:19.2f}  {gaps:9d}"
        )


if __name__ == "__main__":
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    arguments = sys.argv[1:]
    extra: tuple[str, ...] = ()
    if "--phase-groups" in arguments:  # passed on: 1, every position of a step in one burst
        at = arguments.index("--phase-groups")
        extra = tuple(arguments[at : at + 2])
        del arguments[at : at + 2]
    main(tuple(int(a) for a in arguments) or FLEETS, extra)
