"""What a tick's logging costs: one control.csv row and three tlog frames (position and
attitude in, the setpoint out) through ``flightlog.FlightLog``, in µs per tick, and the
write system calls they make (counted from /proc/self/io's syscw). The ticks run
faster than real time, so the flushes that a 50 Hz flight would see are made between
blocks of 25 ticks (0.5 s of flight), where the log has a ``flush``; a log that has
none (an older version: buffered files) flushes as it writes.

A typical row and real frames (pymavlink's), written to a temporary directory: the
figures are the hot path's share of a vehicle's 20 ms tick. Prints figures; asserts
nothing.

    PYTHONPATH=. .venv/bin/python benchmarks/bench_flightlog.py [TICKS]
"""

from __future__ import annotations

import asyncio
import os
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink

from madrc_offboard.flightlog import CONTROL_FIELDS, FlightLog

TICKS_A_FLUSH = 25  # 50 Hz ticks between two flushes (records.FLUSH_EVERY_S = 0.5 s)
ROW = ",".join(["0.123456"] * (len(CONTROL_FIELDS) - 2) + ["FLYING", ""])


def _frames() -> list[bytes]:
    codec = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    position = codec.local_position_ned_encode(1000, 0.1, 0.2, -1.0, 0.0, 0.0, 0.0)
    attitude = codec.attitude_encode(1000, 0.01, 0.02, 0.3, 0.0, 0.0, 0.0)
    setpoint = codec.set_attitude_target_encode(1000, 1, 1, 7, [1, 0, 0, 0], 0, 0, 0, 0.42)
    return [bytes(m.pack(codec)) for m in (position, attitude, setpoint)]


def _write_syscalls() -> int:
    with open("/proc/self/io") as handle:
        return next(int(line.split()[1]) for line in handle if line.startswith("syscw"))


async def _run(ticks: int) -> tuple[float, int]:
    frames = _frames()
    with tempfile.TemporaryDirectory() as directory:
        flight = FlightLog(Path(directory), {"vehicle": "bench"})
        syscalls = _write_syscalls()
        started = time.perf_counter()
        flush = getattr(flight, "flush", None)  # the event loop's timer's work, if it has one
        for _ in range(ticks // TICKS_A_FLUSH):
            for _ in range(TICKS_A_FLUSH):
                for frame in frames:
                    flight.tlog.write(frame)
                flight.line(ROW)
            if flush is not None:
                flush()
        elapsed = time.perf_counter() - started
        syscalls = _write_syscalls() - syscalls
        flight.close()
    return elapsed / ticks * 1e6, syscalls


def main() -> None:
    ticks = int(sys.argv[1]) if len(sys.argv) > 1 else 200_000
    best = min(asyncio.run(_run(ticks)) for _ in range(5))
    print(
        f"{ticks} ticks (1 row + 3 frames each): {best[0]:.2f} µs a tick, "
        f"{best[1]} write system calls"
    )


if __name__ == "__main__":
    main()
