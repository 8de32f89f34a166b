"""Test helpers: the emulator as a real subprocess, and a plain scripted pymavlink client.

The client binds ``udpin:127.0.0.1:0`` first and hands the port it got to the
emulator (``--connect udpout:…``), so tests never race for a port. It answers
every LOCAL_POSITION_NED with a SET_ATTITUDE_TARGET from whatever ``controller``
is set, which is what keeps a ``--lockstep`` emulator stepping.
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

from madrc_offboard.control.attitude import quaternion_from_euler
from madrc_offboard.mavlink import mavlink, mavutil, px4_custom_mode

EXECUTABLE = Path(sys.executable).with_name("madrc-offboard")
HOVER_THRUST = 0.421
PX4_OFFBOARD = px4_custom_mode(6)
ARDUPILOT_GUIDED_NOGPS = 20


@dataclass
class EmulatorRun:
    process: subprocess.Popen
    summary: dict = field(default_factory=dict)
    stderr: str = ""


@contextmanager
def emulator(port: int, *flags: str, timeout_s: float = 20.0):
    """Start ``madrc-offboard emulator`` towards ``port``; stop it with SIGTERM afterwards."""
    process = subprocess.Popen(
        [str(EXECUTABLE), "emulator", "--connect", f"udpout:127.0.0.1:{port}", *flags],
        stderr=subprocess.PIPE,
        stdout=subprocess.DEVNULL,
        text=True,
    )
    run = EmulatorRun(process)
    try:
        yield run
    finally:
        if process.poll() is None:
            process.send_signal(signal.SIGTERM)
        try:
            _, run.stderr = process.communicate(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            process.kill()
            _, run.stderr = process.communicate()
        for line in run.stderr.splitlines():
            if '"emulator_stopped"' in line:
                run.summary = json.loads(line)


def altitude_hold(target_down_m: float, gain: float = 0.12, damping: float = 0.12):
    """A plain level-attitude thrust PD on the down axis, for scripted flights."""

    def controller(position, velocity, sim_s):
        thrust = HOVER_THRUST + gain * (position[2] - target_down_m) + damping * velocity[2]
        return 0.0, 0.0, 0.0, min(max(thrust, 0.05), 0.9)

    return controller


class ScriptedClient:
    """A ground station in a hundred lines: pymavlink, synchronous, no framework."""

    def __init__(self, port: int = 0) -> None:
        self.conn = mavutil.mavlink_connection(
            f"udpin:127.0.0.1:{port}", source_system=255, source_component=190
        )
        self.port = self.conn.port.getsockname()[1]
        self.latest: dict[str, object] = {}
        self.received: list[object] = []
        self.acks: list[object] = []
        self.controller: Callable | None = None
        self.sim_s = 0.0
        self.position = (0.0, 0.0, 0.0)
        self.velocity = (0.0, 0.0, 0.0)
        self.target_system = 1
        self.last_heartbeat_wall = 0.0

    def close(self) -> None:
        self.conn.close()

    def send_setpoint(
        self, roll: float, pitch: float, yaw: float, thrust: float, type_mask: int = 0b00000111
    ) -> None:
        q = [float(c) for c in quaternion_from_euler(roll, pitch, yaw)]
        self.conn.mav.set_attitude_target_send(
            round(self.sim_s * 1000), self.target_system, 1, type_mask, q, 0.0, 0.0, 0.0, thrust
        )

    def pump(self, timeout_s: float = 0.5):
        """Receive one message, record it, and answer a position with a setpoint."""
        now = time.monotonic()
        if now - self.last_heartbeat_wall > 1.0:
            self.conn.mav.heartbeat_send(
                mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0
            )
            self.last_heartbeat_wall = now
        message = self.conn.recv_match(blocking=True, timeout=timeout_s)
        if message is None:
            return None
        kind = message.get_type()
        self.latest[kind] = message
        self.received.append(message)
        if kind == "COMMAND_ACK":
            self.acks.append(message)
        elif kind == "LOCAL_POSITION_NED":
            self.sim_s = message.time_boot_ms / 1000.0
            self.position = (message.x, message.y, message.z)
            self.velocity = (message.vx, message.vy, message.vz)
            if self.controller is not None:
                self.send_setpoint(*self.controller(self.position, self.velocity, self.sim_s))
        return message

    def wait(self, predicate: Callable[[], bool], timeout_s: float = 30.0) -> None:
        deadline = time.monotonic() + timeout_s
        while not predicate():
            if time.monotonic() > deadline:
                raise TimeoutError(f"waited {timeout_s} s; latest: {sorted(self.latest)}")
            self.pump(0.2)

    def fly_for(self, sim_seconds: float, timeout_s: float = 60.0) -> None:
        end = self.sim_s + sim_seconds
        self.wait(lambda: self.sim_s >= end, timeout_s)

    def command(
        self, command: int, *params: float, timeout_s: float = 10.0, retry_s: float = 1.0
    ) -> int:
        """COMMAND_LONG, resent every ``retry_s`` as a GCS does; the result of its ACK."""
        values = [*params, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0][:7]
        before = len(self.acks)
        deadline = time.monotonic() + timeout_s
        confirmation = 0

        def answered() -> bool:
            return any(a.command == command for a in self.acks[before:])

        while not answered():
            self.conn.mav.command_long_send(self.target_system, 1, command, confirmation, *values)
            confirmation = min(confirmation + 1, 255)
            try:
                self.wait(answered, min(retry_s, max(deadline - time.monotonic(), 0.0)))
            except TimeoutError:
                if time.monotonic() >= deadline:
                    raise
        return next(a.result for a in self.acks[before:] if a.command == command)

    def heartbeat(self):
        return self.latest.get("HEARTBEAT")

    def armed(self) -> bool:
        hb = self.heartbeat()
        return bool(hb and hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)

    def custom_mode(self) -> int | None:
        hb = self.heartbeat()
        return hb.custom_mode if hb else None

    def landed_state(self) -> int | None:
        state = self.latest.get("EXTENDED_SYS_STATE")
        return state.landed_state if state else None

    def set_rate(self, message_id: int, hz: float) -> int:
        return self.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, message_id, 1e6 / hz)

    def set_param(self, name: str, value: float, kind: int, timeout_s: float = 10.0) -> float:
        self.latest.pop("PARAM_VALUE", None)
        self.conn.mav.param_set_send(self.target_system, 1, name.encode(), value, kind)
        self.wait(lambda: self._param(name) is not None, timeout_s)
        return self._param(name)

    def read_param(self, name: str, timeout_s: float = 10.0) -> float:
        self.latest.pop("PARAM_VALUE", None)
        self.conn.mav.param_request_read_send(self.target_system, 1, name.encode(), -1)
        self.wait(lambda: self._param(name) is not None, timeout_s)
        return self._param(name)

    def _param(self, name: str) -> float | None:
        value = self.latest.get("PARAM_VALUE")
        if value is not None and value.param_id == name:
            return value.param_value
        return None


def read_truth(path: Path) -> dict[str, list]:
    import csv

    with path.open() as handle:
        rows = list(csv.DictReader(handle))
    columns: dict[str, list] = {key: [] for key in rows[0]}
    for row in rows:
        for key, value in row.items():
            try:
                columns[key].append(float(value))
            except ValueError:
                columns[key].append(value)
    return columns
