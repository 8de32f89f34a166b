"""Per-tick cost of the controller core and the plant, for N = 1 and N = 100 vehicles.

Prints figures; asserts nothing (machines are noisy: compare the ratios of one run).
`make bench` runs it. The choice it informs — one numpy implementation for every N —
is explained in madrc_offboard/control/core.py's docstring.
"""

from __future__ import annotations

import time
from dataclasses import replace

import numpy as np

from madrc_offboard import ticker
from madrc_offboard.bank import StateBank
from madrc_offboard.config import controller_params, load_config
from madrc_offboard.control import core, one
from sim_bridge import plant

REPEATS = 7


def _best_us(function, calls: int) -> float:
    """Best of REPEATS runs of ``calls`` calls, in µs per call."""
    best = float("inf")
    for _ in range(REPEATS):
        started = time.perf_counter()
        for _ in range(calls):
            function()
        best = min(best, (time.perf_counter() - started) / calls)
    return best * 1e6


def _controller(vehicles: int):
    params = controller_params(load_config(None))
    position = np.tile([0.0, 0.0, -1.0], (vehicles, 1))
    box = {"state": core.initial_state(params, position)}
    reference = core.Reference(position + np.array([0.3, 0.0, 0.0]), np.zeros(vehicles))
    measurement = core.Measurement(position, np.ones(vehicles, bool), np.zeros((vehicles, 3)))

    def tick() -> None:
        box["state"], _, _ = core.step(params, box["state"], reference, measurement)

    return tick


def daemon_one():
    """One vehicle as the daemon steps it: its parameters (no Kalman filter beside), a
    shaped reference, the step and the floats it sends and logs — core.step's and
    control.one's."""
    params = replace(controller_params(load_config(None)), kalman_alongside=False)
    position = np.array([[0.0, 0.0, -1.0]])
    state = core.initial_state(params, position)
    target = position + np.array([0.3, 0.0, 0.0])
    reference = core.Reference(target, np.zeros(1), np.zeros((1, 3)))
    measurement = core.Measurement(position, np.ones(1, bool), np.zeros((1, 3)))
    gains = one.gains(params)

    def numpy_tick() -> None:
        _, command, telemetry = core.step(params, state, reference, measurement)
        core.sent_and_logged(command, telemetry)

    def float_tick() -> None:
        one.step(params, gains, state, reference, measurement)

    return numpy_tick, float_tick


def worker_batch(vehicles: int):
    """A worker's batch of ``vehicles`` as the ticker steps it, from the arguments their
    ticks yield to the (state, floats) each takes back: each state stacked and taken back
    (``core.stack``, ``core.take``), kept in a ``bank.StateBank``, or one by one on floats."""
    params = replace(controller_params(load_config(None)), kalman_alongside=False)
    group = []
    for k in range(vehicles):
        position = np.array([[0.1 * k, 0.0, -1.0]])
        reference = core.Reference(
            position + np.array([0.3, 0.0, 0.0]), np.zeros(1), np.zeros((1, 3)), np.zeros((1, 3))
        )
        measurement = core.Measurement(position, np.ones(1, bool), np.zeros((1, 3)))
        state = core.initial_state(params, position)
        group.append([object(), state, reference, measurement])
    bank = StateBank(params)

    def run(results) -> None:
        for entry, (state, _) in zip(group, results, strict=True):
            entry[1] = state  # what each vehicle holds for its next tick

    def stacked() -> None:
        batch = [(None, None, (params, e[1], e[2], e[3], None)) for e in group]
        calls = [call for _, _, call in batch]
        state, command, telemetry = core.step(
            params,
            core.stack([c[1] for c in calls]),
            core.stack([c[2] for c in calls]),
            core.stack([c[3] for c in calls]),
        )
        rows = core.sent_and_logged(command, telemetry)
        run([(core.take(state, i), rows[i]) for i in range(len(calls))])

    def banked() -> None:
        run(bank.step([e[0] for e in group], [(params, e[1], e[2], e[3], None) for e in group]))

    def floats() -> None:
        run([ticker.step_alone((params, e[1], e[2], e[3], None)) for e in group])

    return stacked, banked, floats


def _plant(vehicles: int):
    params = plant.PlantParams(vehicles=vehicles)
    box = {"state": plant.initial_state(params, (0.0, 0.0, -1.0))}
    command = plant.PlantCommand(
        np.zeros(vehicles),
        np.zeros(vehicles),
        np.zeros(vehicles),
        params.hover_thrust(),
        np.ones(vehicles, bool),
    )
    noise = np.zeros((vehicles, 2))

    def tick() -> None:
        box["state"] = plant.step(params, box["state"], command, noise)

    return tick


def main() -> None:
    one = _best_us(_controller(1), 500)
    hundred = _best_us(_controller(100), 200)
    singles = [_controller(1) for _ in range(100)]

    def loop() -> None:
        for tick in singles:
            tick()

    looped = _best_us(loop, 10)
    numpy_tick, float_tick = daemon_one()
    daemon_numpy = _best_us(numpy_tick, 500)
    daemon_floats = _best_us(float_tick, 500)
    batches = {n: [_best_us(f, 50) for f in worker_batch(n)] for n in (10, 16, 50)}
    plant_one = _best_us(_plant(1), 300)
    plant_hundred = _best_us(_plant(100), 100)
    print("controller core (madrc_offboard.control.core.step), default.yaml:")
    print(f"  N = 1                   {one:8.1f} µs/tick  ({one / 20_000:.2%} of a 20 ms period)")
    print(f"  N = 100, vectorised     {hundred:8.1f} µs/tick  ({hundred / 100:.1f} µs per vehicle)")
    print(f"  N = 100, loop of N = 1  {looped:8.1f} µs/tick  ({looped / hundred:.0f}× slower)")
    print("the daemon's one vehicle (no Kalman filter beside, shaped reference, its floats):")
    print(f"  core.step                {daemon_numpy:8.1f} µs/tick")
    print(
        f"  control.one              {daemon_floats:8.1f} µs/tick  "
        f"({daemon_numpy / daemon_floats:.1f}× faster)"
    )
    print("a worker's batch (ticker): stacked and taken back / kept in a bank / on floats:")
    for n, (stacked, banked, floats) in batches.items():
        print(
            f"  N = {n:<3d} {stacked / n:6.1f} / {banked / n:6.1f} / {floats / n:6.1f} µs"
            f" per vehicle  (bank {stacked / banked:.2f}× faster than stacking)"
        )
    print("plant (sim_bridge.plant.step, 10 substeps = 500 Hz):")
    print(f"  N = 1                   {plant_one:8.1f} µs/period")
    print(f"  N = 100                 {plant_hundred:8.1f} µs/period")


if __name__ == "__main__":
    main()
