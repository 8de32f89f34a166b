"""A small MAVLink relay between a SITL and `fly` that can drop one message id.

The vehicle side is either UDP (PX4: the relay listens where PX4 sends, and answers to
PX4's source address) or TCP (ArduPilot: the relay connects to the SITL's port); `fly`
is served on UDP (`fly --connect udpin:127.0.0.1:FLY_PORT`: the relay sends there and
fly answers to the relay). Everything is forwarded both ways, byte for byte, frame by
frame; once ``drop()`` is called (or ``--drop-after`` seconds have passed) the frames
of ``drop_id`` (default LOCAL_POSITION_NED, 32) from the vehicle are no longer passed on.

Frames are split by their MAVLink header (v1 0xFE and v2 0xFD, with a v2 signature when
flagged), so unknown message ids (PX4's own) and signed frames pass unchanged.

    python tools/sitl/relay.py --vehicle udpin:127.0.0.1:14540 --fly-port 14541 --drop-after 20
"""

from __future__ import annotations

import argparse
import select
import socket
import threading
import time

LOCAL_POSITION_NED = 32


def split_frames(buffer: bytearray) -> list[tuple[int, bytes]]:
    """Take the whole MAVLink frames off the front of ``buffer`` (which keeps any
    incomplete tail): [(message id, frame bytes)]. Bytes before a start marker are
    skipped."""
    frames = []
    while buffer:
        start = next((i for i, b in enumerate(buffer) if b in (0xFD, 0xFE)), None)
        if start is None:
            buffer.clear()
            break
        del buffer[:start]
        if len(buffer) < 2:
            break
        length = buffer[1]
        if buffer[0] == 0xFD:
            if len(buffer) < 10:
                break
            size = 12 + length + (13 if buffer[2] & 0x01 else 0)
            message_id = buffer[7] | buffer[8] << 8 | buffer[9] << 16
        else:
            size = 8 + length
            if len(buffer) < 6:
                break
            message_id = buffer[5]
        if len(buffer) < size:
            break
        frames.append((message_id, bytes(buffer[:size])))
        del buffer[:size]
    return frames


class Relay:
    def __init__(self, vehicle: str, fly_port: int, drop_id: int = LOCAL_POSITION_NED) -> None:
        kind, host, port = vehicle.split(":")
        self.kind, self.vehicle_address = kind, (host, int(port))
        self.fly_address = ("127.0.0.1", fly_port)
        self.drop_id = drop_id
        self.dropping = threading.Event()
        self.stopping = threading.Event()
        self.dropped = self.forwarded = 0
        self.fly_socket = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.fly_socket.bind(("127.0.0.1", 0))
        self.vehicle_socket = None
        self.vehicle_peer = None  # PX4's source address, learnt from its first datagram
        if kind == "udpin":
            self.vehicle_socket = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            self.vehicle_socket.bind(self.vehicle_address)
        elif kind != "tcp":
            raise ValueError(f"vehicle side must be udpin:HOST:PORT or tcp:HOST:PORT: {vehicle}")
        self.thread = threading.Thread(target=self._run, name="relay", daemon=True)

    def start(self) -> Relay:
        self.thread.start()
        return self

    def drop(self) -> None:
        self.dropping.set()

    def stop(self) -> None:
        self.stopping.set()
        self.thread.join(timeout=2.0)

    def _connect_tcp(self) -> socket.socket:
        while not self.stopping.is_set():
            try:
                return socket.create_connection(self.vehicle_address, timeout=2.0)
            except OSError:
                time.sleep(0.2)
        raise ConnectionError("stopped before the vehicle's TCP port answered")

    def _run(self) -> None:
        if self.kind == "tcp":
            self.vehicle_socket = self._connect_tcp()
        buffer = bytearray()
        while not self.stopping.is_set():
            ready, _, _ = select.select([self.vehicle_socket, self.fly_socket], [], [], 0.1)
            for sock in ready:
                if sock is self.fly_socket:
                    data = sock.recv(65536)
                    self._to_vehicle(data)
                    continue
                if self.kind == "tcp":
                    data = sock.recv(65536)
                    if not data:
                        return
                else:
                    data, self.vehicle_peer = sock.recvfrom(65536)
                buffer.extend(data)
                out = b"".join(
                    frame for message_id, frame in split_frames(buffer) if self._passes(message_id)
                )
                if out:
                    self.fly_socket.sendto(out, self.fly_address)

    def _passes(self, message_id: int) -> bool:
        if self.dropping.is_set() and message_id == self.drop_id:
            self.dropped += 1
            return False
        self.forwarded += 1
        return True

    def _to_vehicle(self, data: bytes) -> None:
        try:
            if self.kind == "tcp":
                self.vehicle_socket.sendall(data)
            elif self.vehicle_peer is not None:
                self.vehicle_socket.sendto(data, self.vehicle_peer)
        except OSError:
            pass


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--vehicle", required=True, help="udpin:HOST:PORT or tcp:HOST:PORT")
    parser.add_argument("--fly-port", type=int, required=True, help="UDP port fly listens on")
    parser.add_argument("--drop-id", type=int, default=LOCAL_POSITION_NED)
    parser.add_argument("--drop-after", type=float, help="start dropping after this long (s)")
    args = parser.parse_args()
    relay = Relay(args.vehicle, args.fly_port, args.drop_id).start()
    started = time.monotonic()
    try:
        while relay.thread.is_alive():
            if args.drop_after is not None and time.monotonic() - started >= args.drop_after:
                relay.drop()
            time.sleep(0.1)
    except KeyboardInterrupt:
        relay.stop()


if __name__ == "__main__":
    main()
