"""What a control period's work costs after the process has waited, against back to back
(issue 9: why a flying tick costs 2-4× its cost in ``bench_tick.py``).

The daemon works in short bursts: a sample arrives, it is answered, and the process waits
for the next one, about 20 ms later. On this machine (a Firecracker VM, ``nested_pvm=1``
on the kernel's command line) the first system calls and the first Python work after such
a wait are many times slower than the same work repeated at once. This prints, for waits
of 0 (back to back) to 20 ms, the median and p99 cost of:
- ``getppid``: the cheapest system call;
- ``sendto``: one 53-byte datagram over loopback UDP (a SET_ATTITUDE_TARGET's size) — the
  daemon's one send a vehicle-tick;
- ``recvmsg``: receiving it, with its kernel stamp (``SO_TIMESTAMPNS``, as the link does);
- ``control.one``: one vehicle's float step, as the daemon's ticker runs it.
The wait is a sleep (what the daemon's event loop does between samples) or a spin on the
clock without a system call (the core kept busy). Each row is WAITS rounds of the four, in
that order; the ratio is against the back-to-back row of its table. The table is printed
twice: as the machine idles, then with the CPUs' wake-up latency held at 0
(``service.cpu_latency_us: 0``, /dev/cpu_dma_latency; as root), when idle CPUs poll
instead of halting. Prints figures; asserts nothing.

    PYTHONPATH=. .venv/bin/python benchmarks/bench_wake.py
"""

from __future__ import annotations

import argparse
import os
import socket
import time

import numpy as np
from bench_tick import daemon_one

from madrc_offboard import scheduling
from madrc_offboard.link import SO_TIMESTAMPNS, STAMP_BUFFER

WAITS = 300
GAPS_MS = (0.0, 0.5, 2.0, 5.0, 20.0)
DATAGRAM = bytes(53)


def add_cpu_latency_option(parser: argparse.ArgumentParser, held_for: str) -> None:
    """``--cpu-latency-us``: what ``service.cpu_latency_us`` asks, held by the bench itself
    for ``held_for`` (the request is the whole machine's)."""
    parser.add_argument(
        "--cpu-latency-us",
        type=int,
        default=scheduling.NOT_ASKED,
        help=f"hold the CPUs' wake-up latency at this (µs, /dev/cpu_dma_latency, as root) "
        f"for {held_for}, as service.cpu_latency_us does; default: not asked",
    )


def hold_asked(arguments: argparse.Namespace) -> None:
    """Hold what ``--cpu-latency-us`` asked for the rest of the run, and say so; refused,
    the run stops with the reason (its figures would not be what was asked)."""
    held = scheduling.hold_cpu_latency(arguments.cpu_latency_us)
    if held.refused:
        raise SystemExit(held.refused)
    print(f"the CPUs' wake-up latency: {held}")


def _spin(seconds: float) -> None:
    end = time.perf_counter() + seconds
    while time.perf_counter() < end:
        pass


def _round(gap_s: float, wait, step, sender, receiver, address) -> tuple[float, ...]:
    if gap_s:
        wait(gap_s)
    clock = time.perf_counter
    started = clock()
    os.getppid()
    called = clock()
    sender.sendto(DATAGRAM, address)
    sent = clock()
    receiver.recvmsg(128, STAMP_BUFFER)
    received = clock()
    step()
    stepped = clock()
    return called - started, sent - called, received - sent, stepped - received


def _row(gap_s: float, wait, step, sender, receiver, address) -> np.ndarray:
    """µs, p50 and p99 of each of the four, over WAITS rounds: shape (4, 2)."""
    rounds = np.array([_round(gap_s, wait, step, sender, receiver, address) for _ in range(WAITS)])
    return 1e6 * np.percentile(rounds, [50, 99], axis=0).T


def _table(step, sender, receiver, address) -> None:
    names = ("getppid", "sendto", "recvmsg", "control.one")
    print(f"{'wait':>16} " + " ".join(f"{name:>24}" for name in names))
    base = None
    for wait, label in ((time.sleep, "sleep"), (_spin, "spin")):
        for gap_ms in GAPS_MS:
            if label == "spin" and gap_ms == 0.0:
                continue
            figures = _row(gap_ms / 1000.0, wait, step, sender, receiver, address)
            if base is None:
                base = figures[:, 0]
            cells = [
                f"{p50:7.1f} / {p99:7.1f} ({p50 / ref:4.1f}×)"
                for (p50, p99), ref in zip(figures, base, strict=True)
            ]
            name = "back to back" if gap_ms == 0.0 else f"{label} {gap_ms:g} ms"
            print(f"{name:>16} " + " ".join(f"{cell:>24}" for cell in cells))


def main() -> None:
    receiver = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    receiver.bind(("127.0.0.1", 0))
    receiver.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMPNS, 1)
    sender = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    address = receiver.getsockname()
    _, step = daemon_one()  # bench_tick's vehicle, on floats
    for _ in range(200):  # imports, caches and the socket's first use out of the figures
        _round(0.0, time.sleep, step, sender, receiver, address)
    print(f"{WAITS} rounds a row; µs p50 / p99 (× the back-to-back p50)")
    limit = scheduling.cpu_latency_limit()
    print(f"\nas the machine idles (the kernel's wake-up latency limit: {limit} µs)")
    _table(step, sender, receiver, address)
    held = scheduling.hold_cpu_latency(0)  # what service.cpu_latency_us: 0 asks
    if held.refused:
        print(f"\nservice.cpu_latency_us 0 not measured: {held.refused}")
    else:
        print(f"\nthe CPUs' wake-up latency held at 0 ({held}): idle CPUs poll")
        _table(step, sender, receiver, address)
    scheduling.hold_cpu_latency(scheduling.NOT_ASKED)
    receiver.close()
    sender.close()


if __name__ == "__main__":
    main()
