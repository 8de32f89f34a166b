"""The identification flight (`identify --connect --fly-only`) on every emulated vehicle of
the test family (tests/vehicles.py), lockstep: wall time per flight, vehicle time armed,
the box excursion from the emulator's truth (during the excitation and overall, the drag
pass included), the pauses, and a sanity check that the logs carry T and τ: a grid fit
of Eq. 6 (first order + delay) from the commanded roll/pitch (control.csv, excitation
included) to the measured ATTITUDE over the excited segments. That check is not the
product's fit (identify.fit); it only says the excitation is informative.

Prints a table; asserts nothing. `make bench` runs it.
"""

from __future__ import annotations

import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from scipy.signal import lfilter

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from flights import fly_identification
from vehicles import FAMILY

H = 0.02


def lag_delay_fit(rows: list[dict], segment: str, axis: str) -> tuple[float, float]:
    """(τ, T) in s minimising the squared error of Eq. 6's discrete first order + delay
    from cmd_<axis>_rad to att_<axis>_rad over the ticks of ``segment``."""
    command = np.array([float(r[f"cmd_{axis}_rad"]) for r in rows])
    measured = np.array([float(r[f"att_{axis}_rad"]) for r in rows])
    inside = np.array([r["ident_segment"] == segment for r in rows])
    best = (np.inf, 0.0, 0.0)
    for delay_steps in range(0, 16):
        delayed = np.concatenate(
            (np.full(delay_steps, command[0]), command[: len(command) - delay_steps])
        )
        for lag_s in np.arange(0.02, 0.3, 0.0025):
            a = np.exp(-H / lag_s)
            model = lfilter([0.0, 1.0 - a], [1.0, -a], delayed - measured[0]) + measured[0]
            error = (model - measured)[inside]
            cost = float(np.mean((error - error.mean()) ** 2))
            if cost < best[0]:
                best = (cost, delay_steps * H, float(lag_s))
    return best[1], best[2]


def main() -> None:
    lines = []
    for vehicle in FAMILY:
        with tempfile.TemporaryDirectory() as scratch:
            tmp = Path(scratch)
            started = time.monotonic()
            flight = fly_identification(tmp, vehicle.scenario_yaml(), "--fly-only")
            wall_s = time.monotonic() - started
            if flight.returncode != 0:
                print(f"{vehicle.name}: exit {flight.returncode}: {flight.stderr[-500:]}")
                continue
            t = np.array([float(r["time_s"]) for r in flight.truth])
            p = np.array(
                [[float(r[k]) for k in ("north_m", "east_m", "down_m")] for r in flight.truth]
            )
            armed = np.array([r["armed"] in ("1", "True", "true") for r in flight.truth])
            rows = [r for r in flight.control if r["ident_segment"] and r["vehicle_time_s"]]
            hover = np.array([float(rows[0][k]) for k in ("raw_n", "raw_e", "raw_d")])
            start, end = float(rows[0]["vehicle_time_s"]), float(rows[-1]["vehicle_time_s"])
            pass_start = next(
                float(r["vehicle_time_s"]) for r in rows if r["ident_segment"] == "drag_pass"
            )
            excited = np.abs(p[(t >= start) & (t < pass_start)] - hover).max()
            overall = np.abs(p[(t >= start) & (t <= end)] - hover).max()
            ended = [
                json.loads(line)
                for line in flight.stderr.splitlines()
                if line.startswith("{") and '"excitation_ended"' in line
            ]
            pauses = ended[0]["pauses"] if ended else None
            fits = {axis: lag_delay_fit(rows, axis, axis) for axis in ("roll", "pitch")}
            lines.append(
                f"| {vehicle.name} | {vehicle.attitude_time_constant_s:.2f} / "
                f"{vehicle.attitude_delay_s:.2f} | {wall_s:.1f} | "
                f"{t[armed][-1] - t[armed][0]:.1f} | {excited:.3f} | {overall:.3f} | {pauses} | "
                + " | ".join(f"{fits[a][1]:.3f} / {fits[a][0]:.2f}" for a in ("roll", "pitch"))
                + " |"
            )
            print(lines[-1], flush=True)
    print()
    print(
        "| vehicle | true T / τ (s) | wall (s) | armed (s) | excursion, excitation (m) | "
        "excursion, with pass (m) | pauses | roll T / τ (s) | pitch T / τ (s) |"
    )
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
