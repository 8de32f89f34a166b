"""Datagram-to-callback latency of the vehicle link: ``loop.add_reader`` (what
madrc_offboard/link.py does) against a reader thread handing over with
``call_soon_threadsafe`` (the alternative issue 4 names).

A sender process streams LOCAL_POSITION_NED at 200 Hz over real UDP, stamping each
send with CLOCK_MONOTONIC (system-wide on Linux, so comparable across processes)
and numbering it in ``time_boot_ms``; the receiver notes when the message reaches
the code that would use it. Meanwhile the loop runs a 50 Hz controller tick, as
the daemon does. Prints figures; asserts nothing. `make bench` runs it.
"""

from __future__ import annotations

import asyncio
import json
import subprocess
import sys
import threading
import time

import numpy as np

from madrc_offboard.config import controller_params, load_config
from madrc_offboard.control import core
from madrc_offboard.demo import free_udp_port
from madrc_offboard.link import VehicleLink
from madrc_offboard.mavlink import mavlink, mavutil, parse_datagram

MESSAGES = 1000
RATE_HZ = 200.0


def send(port: int) -> None:
    """The sender process: MESSAGES positions to 127.0.0.1:port; send times on stdout."""
    connection = mavutil.mavlink_connection(
        f"udpout:127.0.0.1:{port}", source_system=1, source_component=1
    )
    sent = []
    next_send = time.monotonic() + 0.5  # the receiver is listening by then
    for index in range(MESSAGES):
        while time.monotonic() < next_send:
            time.sleep(max(0.0, next_send - time.monotonic() - 0.0005))
        if index % round(RATE_HZ) == 0:  # a vehicle's 1 Hz HEARTBEAT: the link listens
            heartbeat = mavlink.MAVLink_heartbeat_message(  # only to where it comes from
                mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, 0, 0, 0, 3
            )
            connection.write(heartbeat.pack(connection.mav))
        message = mavlink.MAVLink_local_position_ned_message(index, 0, 0, -1, 0, 0, 0)
        data = message.pack(connection.mav)
        sent.append(time.monotonic())
        connection.write(data)
        next_send += 1.0 / RATE_HZ
    print(json.dumps(sent))


async def _controller_ticks(stop: asyncio.Event) -> None:
    params = controller_params(load_config(None))
    position = np.array([[0.0, 0.0, -1.0]])
    state = core.initial_state(params, position)
    reference = core.Reference(position, np.zeros(1))
    measurement = core.Measurement(position, np.ones(1, bool), np.zeros((1, 3)))
    while not stop.is_set():
        state, _, _ = core.step(params, state, reference, measurement)
        await asyncio.sleep(0.02)


async def _measure(mode: str) -> np.ndarray:
    port = free_udp_port()
    arrivals: dict[int, float] = {}
    done = asyncio.Event()
    loop = asyncio.get_running_loop()

    def on_message(message, _arrived: float) -> None:
        if message.get_type() == "LOCAL_POSITION_NED":
            arrivals[message.time_boot_ms] = time.monotonic()
            if len(arrivals) == MESSAGES:
                done.set()

    stop_ticks = asyncio.Event()
    ticks = asyncio.create_task(_controller_ticks(stop_ticks))
    reader = None
    if mode == "add_reader":
        link = VehicleLink(f"udpin:127.0.0.1:{port}", 255, 190, 1, on_message)
        link.open()
    else:
        connection = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}")
        connection.mav.robust_parsing = True
        running = True

        def read_thread() -> None:
            connection.port.settimeout(0.2)
            while running:
                try:
                    data = connection.port.recv(65535)
                except TimeoutError:
                    continue
                for message in parse_datagram(connection.mav, data, True) or []:
                    loop.call_soon_threadsafe(on_message, message, time.monotonic())

        reader = threading.Thread(target=read_thread, daemon=True)
        reader.start()
    sender = await asyncio.create_subprocess_exec(
        sys.executable, __file__, "--send", str(port), stdout=subprocess.PIPE
    )
    output, _ = await sender.communicate()
    try:
        await asyncio.wait_for(done.wait(), 2.0)
    except TimeoutError:
        pass
    stop_ticks.set()
    await ticks
    if mode == "add_reader":
        link.close()
    else:
        running = False
        reader.join()
        connection.close()
    sent = json.loads(output)
    return np.array([1e6 * (arrivals[i] - sent[i]) for i in range(MESSAGES) if i in arrivals])


def main() -> None:
    print(f"datagram → callback latency, {MESSAGES} LOCAL_POSITION_NED at {RATE_HZ:g} Hz, µs")
    print(f"{'receiver':>24} {'p50':>8} {'p99':>8} {'max':>8} {'received':>9}")
    for mode in ("add_reader", "reader thread"):
        latency = asyncio.run(_measure(mode))
        print(
            f"{mode:>24} {np.percentile(latency, 50):8.0f} {np.percentile(latency, 99):8.0f} "
            f"{latency.max():8.0f} {len(latency):9d}"
        )


if __name__ == "__main__":
    if len(sys.argv) == 3 and sys.argv[1] == "--send":
        send(int(sys.argv[2]))
    else:
        main()
