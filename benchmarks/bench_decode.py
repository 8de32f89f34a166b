"""Decoding a vehicle's datagram: pymavlink's parser against ``decode_frames`` (issue 9).

The daemon reads LOCAL_POSITION_NED and ATTITUDE from every vehicle at 50 Hz; with
100 vehicles that is 10⁴ datagrams a second. Both decoders, on the same datagrams, in
one run (best of 7 rounds of 2000 each, µs per datagram) and their ratio. Prints
figures; asserts nothing.

    PYTHONPATH=. .venv/bin/python benchmarks/bench_decode.py
"""

from __future__ import annotations

import time

from madrc_offboard.mavlink import decode_frames, mavlink, parse_datagram

ROUNDS, COUNT = 7, 2000


def _datagrams() -> dict[str, bytes]:
    sender = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    position = mavlink.MAVLink_local_position_ned_message(1234, 1.0, 0.5, -1.0, 0.1, 0.0, -0.1)
    attitude = mavlink.MAVLink_attitude_message(1234, 0.01, -0.02, 1.5, 0.1, 0.2, 0.3)
    heartbeat = mavlink.MAVLink_heartbeat_message(2, 12, 157, 393216, 4, 3)
    return {
        "LOCAL_POSITION_NED": bytes(position.pack(sender)),
        "ATTITUDE": bytes(attitude.pack(sender)),
        "HEARTBEAT + ATTITUDE + LOCAL_POSITION_NED": b"".join(
            bytes(m.pack(sender)) for m in (heartbeat, attitude, position)
        ),
    }


def _best_us(decode, data: bytes) -> float:
    best = float("inf")
    for _ in range(ROUNDS):
        started = time.perf_counter()
        for _ in range(COUNT):
            decode(data)
        best = min(best, (time.perf_counter() - started) / COUNT)
    return 1e6 * best


def main() -> None:
    receiver = mavlink.MAVLink(None)
    print(f"{'datagram':44s} {'pymavlink µs':>13s} {'decode_frames µs':>17s} {'ratio':>6s}")
    for name, data in _datagrams().items():
        slow = _best_us(lambda d: parse_datagram(receiver, d, True), data)
        fast = _best_us(decode_frames, data)
        print(f"{name:44s} {slow:13.1f} {fast:17.1f} {slow / fast:6.1f}")


if __name__ == "__main__":
    main()
