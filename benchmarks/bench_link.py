"""Datagram-to-callback latency of the vehicle link: ``loop.add_reader`` (what
madrc_offboard/link.py does) against a reader thread handing over with
``call_soon_threadsafe`` (the alternative issue 4 names).

A sender process streams LOCAL_POSITION_NED at 200 Hz over real UDP, stamping each
send with CLOCK_MONOTONIC (system-wide on Linux, so comparable across processes)
and numbering it in ``time_boot_ms``; the receiver notes when the message reaches
the code that would use it. Meanwhile the loop runs a 50 Hz controller tick, as
the daemon does. Prints figures; asserts nothing. `make bench` runs it.

Then the receive path's own cost (issue 10: signing), in-process: datagrams are queued on
the link's socket in bursts of 200 and ``VehicleLink._readable`` drains them (called
again while the socket is readable: a read stops at a position); the time
it takes, per datagram, for a link without a key (``off``), with a key and every frame
signed, and with a key refusing unsigned frames (an attacker's flood).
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
from madrc_offboard.mavlink import mavlink, mavutil, pack, parse_datagram
from madrc_offboard.signing import Signing

COST_BURST = 200
COST_BURSTS = 50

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


async def _receive_cost(case: str) -> float:
    """µs of ``_readable`` per LOCAL_POSITION_NED datagram: ``off``, ``signed``, ``refused``."""
    import select
    import socket

    key = bytes(range(32))
    port = free_udp_port()
    signing = None if case == "off" else Signing(key, "required")
    received = []
    link = VehicleLink(
        f"udpin:127.0.0.1:{port}", 255, 190, 1, lambda m, _t: received.append(1), 1, signing
    )
    link.open()
    asyncio.get_running_loop().remove_reader(link.connection.fd)  # drained by hand below
    sender = mavlink.MAVLink(None, 1, 1)
    if case == "signed":
        Signing(key, "required", 3).attach(sender)
    out = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    heartbeat = mavlink.MAVLink_heartbeat_message(
        mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, 0, 0, 0, 3
    )
    pinning = mavlink.MAVLink(None, 1, 1)
    if case != "off":
        Signing(key, "required", 4).attach(pinning)
    out.sendto(pack(pinning, heartbeat), ("127.0.0.1", port))
    await asyncio.sleep(0.05)
    link._readable()
    bursts = []
    for _ in range(COST_BURSTS):
        frames = [
            pack(sender, mavlink.MAVLink_local_position_ned_message(i, 0, 0, -1, 0, 0, 0))
            for i in range(COST_BURST)
        ]
        for frame in frames:
            out.sendto(frame, ("127.0.0.1", port))
        await asyncio.sleep(0.005)
        started = time.thread_time()  # CPU time: what other processes do not count
        # as the loop would: a read stops at a position (its tick is due), and the socket,
        # still readable, is read again — one select a call, as the loop's epoll
        while select.select([link.connection.fd], [], [], 0)[0]:
            link._readable()
        bursts.append(time.thread_time() - started)
    out.close()
    link.close()
    # every datagram was drained (refused: none let through); the HEARTBEAT is the + 1
    assert len(received) == 1 + (0 if case == "refused" else COST_BURST * COST_BURSTS)
    return 1e6 * float(np.median(bursts)) / COST_BURST  # the median burst: load-robust


def main() -> None:
    print(
        "receive path, CPU µs of VehicleLink._readable per LOCAL_POSITION_NED datagram "
        f"(median of {COST_BURSTS} bursts of {COST_BURST})"
    )
    for case in ("off", "signed", "refused"):
        print(f"{case:>24} {asyncio.run(_receive_cost(case)):8.1f}")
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
