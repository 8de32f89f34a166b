"""A fleet hovering in lockstep: the daemon's CPU a vehicle-tick with nothing asleep.

In real time (`bench_fleet.py`) a tick's cost is mixed with the machine's: caches that
went cold in the 19 ms between samples, the emulator's bursts, a timer's lateness. In
lockstep the emulator steps as soon as every vehicle has answered, so the daemon's
ticks come back to back — the warm cost of the whole tick (link, telemetry,
supervisor, reference, core, setpoint, log row), the floor the real-time figures stand
on. Lockstep ticks each vehicle on its own sample, not in the ticker's batches: its
core is the one on floats (``control.one``), as a real-time batch under
``ticker.FLOATS_BELOW`` is. For each M: ``emulator --vehicles M --lockstep`` and ``serve`` with
``clock: vehicle`` and one worker (the daemon's own process), every vehicle taken off
to a 1 m hover, then over HOLD_S wall seconds:
- vehicle-ticks a wall second (each vehicle's ``counters.ticks``, from ``status``);
- the daemon's CPU (user + system, /proc) a vehicle-tick, and the emulator's a
  vehicle-step;
- what 100 vehicles at 50 Hz would take at that cost, in cores.
Prints figures; asserts nothing.

    .venv/bin/python benchmarks/bench_fleet_cpu.py [1 10 20]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from bench_fleet import Run, _children, _cpu_s

HOLD_S = 10.0
# the tick budget's refusals are not what is measured here: one worker takes them all
SERVICE = "clock: vehicle, workers: 1, tick_late_ms: 20, tick_budget: 1.0"


def _hover_and_measure(vehicles: int, directory: Path) -> dict:
    run = Run(vehicles, directory, SERVICE, lockstep=True)

    def ticks() -> int:
        return sum(v["counters"]["ticks"] for v in run.status())

    try:
        run.wait(lambda: all(v["link"] == "up" for v in run.status()), 120, "links")
        for name in run.names:
            answer = run.ask({"command": "takeoff", "vehicle": name, "altitude_m": 1.0})
            if not answer["ok"]:
                raise RuntimeError(f"{name}: take-off refused: {answer['error']}")
        run.wait(lambda: all(v["phase"] == "flying" for v in run.status()), 180, "flying")
        time.sleep(3.0)  # the climb's end
        pids = [run.daemon.pid, *_children(run.daemon.pid)]
        ticks_before = ticks()
        daemon_before, emulator_before = _cpu_s(pids), _cpu_s([run.emulator.pid])
        started = time.monotonic()
        time.sleep(HOLD_S)
        ticked = ticks() - ticks_before
        wall_s = time.monotonic() - started
        if ticked <= 0:
            raise RuntimeError(f"no tick in {wall_s:.1f} s (M = {vehicles}): lockstep stalled")
        return {
            "ticks_per_s": ticked / wall_s,
            "daemon_ms": 1000.0 * (_cpu_s(pids) - daemon_before) / ticked,
            "emulator_ms": 1000.0 * (_cpu_s([run.emulator.pid]) - emulator_before) / ticked,
        }
    finally:
        run.stop()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("fleet", nargs="*", type=int, default=[1, 10, 20], metavar="M")
    args = parser.parse_args()
    print(f"lockstep hover, one worker, {HOLD_S:g} s a fleet")
    print("   M  ticks/s  daemon ms CPU/tick  emulator ms CPU/step  100 vehicles at 50 Hz")
    for vehicles in args.fleet:
        with tempfile.TemporaryDirectory(prefix="bench-fleet-cpu-") as tmp:
            f = _hover_and_measure(vehicles, Path(tmp))
        cores = 100 * 50 * f["daemon_ms"] / 1000.0
        print(
            f"{vehicles:4d} {f['ticks_per_s']:8.0f} {f['daemon_ms']:19.3f} "
            f"{f['emulator_ms']:21.3f}  {cores:.2f} cores of the daemon's"
        )


if __name__ == "__main__":
    main()
