"""Lockstep speed of the emulator for one vehicle: simulated seconds per wall second.

A real `madrc-offboard emulator --lockstep` process on loopback UDP, and two
clients that answer every LOCAL_POSITION_NED with a hover setpoint:

- lean: a raw socket that finds the state by its frame header and answers with a
  pre-encoded setpoint — the figure is the emulator's and the link's;
- pymavlink: the tests' scripted client, decoding everything — what a Python
  ground station in the loop costs on top.

Prints figures; asserts nothing. `make bench` runs it.
"""

from __future__ import annotations

import select
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from mavclient import HOVER_THRUST, ScriptedClient, altitude_hold, emulator

from madrc_offboard.mavlink import frame_message_ids, mavlink

SIM_SECONDS = 30.0
STATE = mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED


def _prepare(client: ScriptedClient) -> None:
    client.wait(lambda: client.heartbeat() is not None, 10)
    client.set_rate(STATE, 50)
    client.set_rate(mavlink.MAVLINK_MSG_ID_ATTITUDE, 50)
    client.controller = lambda p, v, t: (0.0, 0.0, 0.0, 0.0)
    client.fly_for(1.5)
    client.command(mavlink.MAV_CMD_DO_SET_MODE, 1, 6)
    client.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    client.controller = altitude_hold(-1.0)
    client.fly_for(2.0)


def _lean(client: ScriptedClient) -> tuple[float, float]:
    """Answer states with one pre-encoded hover setpoint, straight on the socket."""
    sock = client.conn.port
    peer = next(iter(client.conn.clients))
    setpoint = mavlink.MAVLink_set_attitude_target_message(
        0, 1, 1, 0b111, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, HOVER_THRUST
    ).pack(client.conn.mav)
    states = 0
    started = time.perf_counter()
    while states < SIM_SECONDS / 0.02:
        select.select([sock], [], [], 1.0)
        data = sock.recv(65535)
        if STATE in frame_message_ids(data):
            states += 1
            sock.sendto(setpoint, peer)
    return states * 0.02, time.perf_counter() - started


def _scripted(client: ScriptedClient) -> tuple[float, float]:
    start_sim, started = client.sim_s, time.perf_counter()
    client.fly_for(SIM_SECONDS, timeout_s=600)
    return client.sim_s - start_sim, time.perf_counter() - started


def main() -> None:
    print("lockstep, one vehicle, 50 Hz LOCAL_POSITION_NED + ATTITUDE, hover:")
    for name, fly in (("lean client", _lean), ("pymavlink client", _scripted)):
        client = ScriptedClient()
        with emulator(client.port, "--lockstep") as run:
            _prepare(client)
            sim, wall = fly(client)
        client.close()
        timeouts = run.summary.get("counters", {}).get("lockstep_timeouts", 0)
        print(
            f"  {name:17s} {sim:.1f} simulated s in {wall:.2f} wall s = {sim / wall:5.1f}x "
            f"real time ({1000 * wall / (sim / 0.02):.2f} ms a step; emulator busy-only "
            f"{run.summary.get('busy_speed_x')}x; lockstep timeouts {timeouts})"
        )


if __name__ == "__main__":
    main()
