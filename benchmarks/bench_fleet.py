"""One daemon flying a fleet in real time: M = 1, 10, 50, 100 vehicles (issue 9).

For each M: ``emulator --vehicles M`` (one process, consecutive UDP ports, system ids
1..M) and ``serve`` (its default workers: one per core) on this machine. Every vehicle
takes off through the control socket, flies the packaged unit ramp and lands, all
together. Printed per M:
- the daemon's CPU (its process and its workers, from /proc) per vehicle, over the
  flight, in % of a core, and the emulator's, for all its vehicles;
- the outside view, from the emulator (kernel receive stamps): position sent →
  setpoint received, p50 over all vehicles' samples and the worst vehicle's p99;
  the setpoint period's worst p99; the longest gap and the gaps over 40 ms, and in how
  many of them the emulator sent no state for 40 ms either (it was held too: the
  machine's stall, sim_bridge/timing.py); the hypervisor's steal of CPU time over the run, and the
  control periods the emulator skipped, held behind its clock (its summary);
- how many vehicles met the ramp limits (SSE ≤ 1 cm, settle ≤ 2.5 s, overshoot ≤
  5 cm, from each vehicle's ground truth) and the worst of each figure.
The take-offs are asked one by one: what the tick budget refuses is asked again once
those taken are hovering (up to TAKEOFF_ROUNDS rounds, until one takes none), and what
it still refuses is counted, with the last refusal's reason (150 asked: the overload).
Prints figures; asserts nothing.

The emulator sends every vehicle's position of a period in one burst, the worst case;
``--phase-groups 5`` steps them in 5 groups 4 ms apart (vehicle k in group k mod 5), as
PX4 SITL's instances stream at phases of their own. On one 2-core machine the
emulator's M vehicles share the cores the daemon flies them from; ``--emulator-nice 10``
runs it at a lower priority, as vehicles with CPUs of their own would not compete.

    PYTHONPATH=. .venv/bin/python benchmarks/bench_fleet.py [--emulator-nice 10]
        [--phase-groups G] [1 10 50 100 150]
"""

from __future__ import annotations

import argparse
import collections
import csv
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from madrc_offboard import control_socket, scheduling
from madrc_offboard.demo import free_udp_ports
from madrc_offboard.fleet import cpu_jiffies
from madrc_offboard.flight_report import score_move
from madrc_offboard.mission import load_mission, mission_to_json

MISSION = Path(__file__).resolve().parents[1] / "madrc_offboard" / "missions" / "unit-ramp.yaml"
LIMITS = {"sse_cm": 1.0, "settle_after_moving_s": 2.5, "overshoot_cm": 5.0}
TICKS_PER_S = os.sysconf("SC_CLK_TCK")
TAKEOFF_ROUNDS = 4


def _cpu_s(pids: list[int]) -> float:
    total = 0.0
    for pid in pids:
        try:
            fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        total += (int(fields[11]) + int(fields[12])) / TICKS_PER_S
    return total


def _steal_s() -> float:
    """The CPU time the hypervisor took from this VM, all CPUs (/proc/stat's steal)."""
    read = cpu_jiffies()
    return float("nan") if read is None else read[0][7] / TICKS_PER_S


def _children(pid: int) -> list[int]:
    try:
        return [int(p) for p in Path(f"/proc/{pid}/task/{pid}/children").read_text().split()]
    except OSError:
        return []


def emulator_command(vehicles: int, base_port: int, truth: Path, timing: Path, *extra: str):
    """``emulator --vehicles M`` towards consecutive ports from ``base_port``, its truth
    and its timing (the outside view) written to those files."""
    return [
        sys.executable, "-m", "madrc_offboard", "emulator", "--vehicles", str(vehicles),
        "--connect", f"udpout:127.0.0.1:{base_port}", "--truth", str(truth),
        "--timing-out", str(timing), *extra,
    ]  # fmt: skip


def _emulator_scheduling(nice: int, priority: int) -> None:
    """The emulator's process, before it runs: ``nice``, and SCHED_RR ``priority`` (0: the
    default policy)."""
    if nice:
        os.nice(nice)
    scheduling.take_realtime(priority)  # refused (not root): the default policy, as the daemon's


class Run:
    def __init__(
        self,
        vehicles: int,
        directory: Path,
        service: str = "",
        emulator_nice: int = 0,
        phase_groups: int | None = None,
        emulator_priority: int = 0,
        lockstep: bool = False,
    ) -> None:
        """``lockstep``: the emulator steps once every vehicle has answered (the service
        then wants ``clock: vehicle``)."""
        self.vehicles = vehicles
        self.directory = directory
        self.names = [f"v{k + 1}" for k in range(vehicles)]
        base = free_udp_ports(vehicles)
        self.socket = directory / "control.sock"
        lines = [
            f"service: {{control_socket: {self.socket}, log_dir: {directory / 'flights'}"
            f"{', ' + service if service else ''}}}",
            "vehicles:",
        ]
        for k, name in enumerate(self.names):
            lines.append(
                f'  - {{name: {name}, connect: "udpin:127.0.0.1:{base + k}", system_id: {k + 1}}}'
            )
        config = directory / "fleet.yaml"
        config.write_text("\n".join(lines) + "\n")
        self.timing_path = directory / "timing.json"
        self.emulator = subprocess.Popen(
            emulator_command(
                vehicles,
                base,
                directory / "truth.csv",
                self.timing_path,
                *(["--phase-groups", str(phase_groups)] if phase_groups else []),
                *(["--lockstep"] if lockstep else []),
            ),
            stderr=(directory / "emulator.log").open("w"),
            preexec_fn=lambda: _emulator_scheduling(emulator_nice, emulator_priority),
        )
        self.daemon = subprocess.Popen(
            [sys.executable, "-m", "madrc_offboard", "serve", "--config", str(config)],
            stderr=(directory / "daemon.log").open("w"),
        )

    def ask(self, request: dict) -> dict:
        return control_socket.request(self.socket, request, timeout_s=30.0)

    def status(self) -> list[dict]:
        return self.ask({"command": "status"})["vehicles"]

    def wait(self, predicate, timeout_s: float, what: str) -> None:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            try:
                if predicate():
                    return
            except (OSError, KeyError, ValueError):
                pass
            time.sleep(0.5)
        try:  # what the vehicles were doing, for the reader of the failure
            counted = collections.Counter(
                f"{v['phase']} ({v.get('ending') or v.get('link')})" for v in self.status()
            )
            phases = str(dict(counted))
        except (OSError, KeyError, ValueError) as error:
            phases = f"status not read: {error!r}"
        raise RuntimeError(f"timed out: {what}; the vehicles' phases: {phases}")

    def stop(self) -> list[dict]:
        for process in (self.daemon, self.emulator):
            if process.poll() is None:
                process.send_signal(signal.SIGINT if process is self.emulator else signal.SIGTERM)
        self.daemon.wait(180)
        self.emulator.wait(60)
        timing = json.loads(self.timing_path.read_text())
        return timing if isinstance(timing, list) else [timing]

    def emulator_summary(self) -> dict:
        """The emulator's summary at exit (its last stderr line), {} if it wrote none."""
        for line in reversed((self.directory / "emulator.log").read_text().splitlines()):
            if '"emulator_stopped"' in line:
                return json.loads(line)
        return {}

    def truth(self, k: int) -> list[dict]:
        path = self.directory / (f"truth-{k + 1}.csv" if self.vehicles > 1 else "truth.csv")
        with path.open() as f:
            return list(csv.DictReader(f))

    def control(self, name: str) -> list[dict]:
        directory = sorted((self.directory / "flights").glob(f"{name}-*"))[-1]
        with (directory / "control.csv").open() as f:
            return list(csv.DictReader(f))


def _score(run: Run, k: int, name: str) -> dict | None:
    """The unit ramp's figures from vehicle ``k``'s truth, the move's start and end from
    its control log (vehicle time), as tests/flights.py scores a flight."""
    try:
        control = run.control(name)
        truth = run.truth(k)
    except (OSError, IndexError):
        return None
    flying = [r for r in control if r["phase"] == "flying" and r["raw_n"]]
    if not flying:
        return None
    first = np.array([float(flying[0]["raw_n"]), float(flying[0]["raw_e"])])
    moved = [
        float(r["vehicle_time_s"])
        for r in flying
        if np.linalg.norm(np.array([float(r["raw_n"]), float(r["raw_e"])]) - first) > 1e-4
    ]
    landing = [float(r["vehicle_time_s"]) for r in control if r["phase"] == "landing"]
    if not moved or not landing:
        return None
    t = np.array([float(r["time_s"]) for r in truth])
    p = np.array([[float(r["north_m"]), float(r["east_m"]), float(r["down_m"])] for r in truth])
    t0, t1 = moved[0], landing[0]
    window = (t >= t0) & (t < t1)
    goal = np.array([float(flying[-1][f"raw_{axis}"]) for axis in "ned"])  # the ramp's end
    return score_move(t[window], p[window], p[np.searchsorted(t, t0)], goal)


def _none_taking_off(run: Run, names: set[str]) -> bool:
    """None of ``names`` between its take-off's acceptance and its hover. Still "idle"
    and ``preparing`` is a take-off being prepared (readiness, parameters, stream
    rate): at M = 150 under SCHED_RR the parameter reads were retried for 12 s, and a
    wait that counted only the pre-stream and spool-up phases found none taking off."""
    return not any(
        v["phase"] in ("prestream", "spool_up") or v["preparing"]
        for v in run.status()
        if v["name"] in names
    )


def _meets(figures: dict | None) -> bool:
    return figures is not None and all(
        figures[key] is not None and figures[key] <= limit for key, limit in LIMITS.items()
    )


def fly(
    vehicles: int,
    emulator_nice: int = 0,
    service: str = "",
    phase_groups: int | None = None,
    emulator_priority: int = 0,
) -> dict:
    keep = os.environ.get("BENCH_FLEET_KEEP")  # a directory to keep the logs in
    if keep:
        Path(keep).mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="bench-fleet-", dir=keep) as tmp:
        if keep:
            tmp = Path(keep) / f"M{vehicles}"
            tmp.mkdir(parents=True, exist_ok=True)
        steal_before, started = _steal_s(), time.monotonic()
        run = Run(vehicles, Path(tmp), service, emulator_nice, phase_groups, emulator_priority)
        refused: list[str] = []
        mid_ramp: dict = {"workers": [], "cpu_latency": None}  # the service status then
        hovering: set[str] = set()
        missions_refused: list[str] = []
        try:
            run.wait(
                lambda: run.socket.exists() and run.ask({"command": "status"})["ok"], 90, "serve"
            )
            run.wait(
                lambda: all(v["link"] == "up" and v["position_ned_m"] for v in run.status()),
                120,
                "links",
            )
            pids = [run.daemon.pid, *_children(run.daemon.pid)]
            # asked one by one: what the budget cannot serve is refused. Those refused are
            # asked again once the ones taken are hovering and measured, as an operator
            # would, until a round takes none (at most TAKEOFF_ROUNDS)
            accepted: list[str] = []
            asking = list(run.names)
            for _ in range(TAKEOFF_ROUNDS):
                refusals = []
                taken = 0
                for name in asking:
                    answer = run.ask({"command": "takeoff", "vehicle": name, "altitude_m": 1.0})
                    if answer["ok"]:
                        accepted.append(name)
                        taken += 1
                    else:
                        refusals.append((name, answer["error"]))
                flying = set(accepted)
                time.sleep(3.0)  # every accepted take-off under way
                run.wait(lambda names=flying: _none_taking_off(run, names), 180, "hovering")
                time.sleep(3.0)  # their ticks measured
                refused = [error for _, error in refusals]
                asking = [name for name, _ in refusals]
                if not asking or not taken:
                    break
            try:  # a take-off burst's overrun stops missions until it has recovered
                run.wait(
                    lambda: (
                        not any(
                            w["overrun"]
                            for w in run.ask({"command": "status"})["service"]["workers"]
                        )
                    ),
                    30,
                    "the overrun's recovery",
                )
            except RuntimeError:
                pass  # the missions are asked all the same: their refusals are counted
            cpu_before, wall_before = _cpu_s(pids), time.monotonic()
            emulator_before = _cpu_s([run.emulator.pid])
            hovering = {v["name"] for v in run.status() if v["phase"] == "flying"}
            missions_refused = []
            for name in accepted:
                if name not in hovering:
                    continue  # landed by the budget meanwhile (shed): counted below
                answer = run.ask(
                    {"command": "mission_start", "vehicle": name, "mission": _mission_json()}
                )
                if not answer["ok"]:
                    missions_refused.append(answer["error"])
                    run.ask({"command": "land", "vehicle": name})  # not left hovering
            time.sleep(2.0)  # mid-ramp: the workers' own view of their ticks
            mid_ramp = run.ask({"command": "status"})["service"]
            run.wait(
                lambda: all(v["phase"] == "idle" for v in run.status() if v["name"] in flying),
                240,
                "landed",
            )
            wall = time.monotonic() - wall_before
            cpu = (_cpu_s(pids) - cpu_before) / wall
            emulator_cpu = (_cpu_s([run.emulator.pid]) - emulator_before) / wall
        finally:
            timing = run.stop()
        steal = (_steal_s() - steal_before, time.monotonic() - started)
        skipped = run.emulator_summary().get("periods_skipped")
        scores = {name: _score(run, k, name) for k, name in enumerate(run.names) if name in flying}
        return {
            "vehicles": vehicles,
            "accepted": len(accepted),
            "refused": refused[:1],
            "cpu_per_vehicle": cpu / max(len(accepted), 1),
            "emulator_cpu": emulator_cpu,
            "timing": [t for k, t in enumerate(timing) if run.names[k] in flying],
            "scores": scores,
            "workers": mid_ramp["workers"],
            "cpu_latency": mid_ramp["cpu_latency"],
            "hovering": len(hovering),
            "missions_refused": missions_refused,
            "steal": steal,
            "emulator_skipped": skipped,
        }


def _mission_json() -> dict:
    return mission_to_json(load_mission(MISSION))


def report(result: dict) -> None:
    timing = result["timing"]
    if not timing:  # nothing flown: the refusal says why
        print(f"M={result['vehicles']:>3}  flown   0", flush=True)
        print(f"       refused {result['vehicles']}: {(result['refused'] or ['?'])[0]}")
        return
    latency_p50 = np.median([t["latency_ms"]["p50"] for t in timing if t["latency_ms"]["p50"]])
    latency_p99 = max(t["latency_ms"]["p99"] or 0.0 for t in timing)
    period_p99 = max(t["setpoint_period_ms"]["p99"] or 0.0 for t in timing)
    gap = max(t["max_gap_ms"] or 0.0 for t in timing)
    gaps = sum(t["gaps_over_40ms"] for t in timing)
    # in which the emulator sent no state for 40 ms: it was held too (sim_bridge/timing.py)
    unasked = sum(t["gaps_over_40ms_unasked"] for t in timing)
    scores = result["scores"].values()
    held = sum(_meets(s) for s in scores)

    def worst(key: str) -> float:
        values = [s[key] for s in scores if s is not None and s[key] is not None]
        return max(values) if values else float("nan")

    print(
        f"M={result['vehicles']:>3}  flown {result['accepted']:>3}  "
        f"CPU/vehicle {100 * result['cpu_per_vehicle']:5.2f} % of a core "
        f"(emulator {100 * result['emulator_cpu']:.0f} %)  "
        f"latency p50 {latency_p50:5.2f} ms, worst p99 {latency_p99:5.2f} ms  "
        f"period worst p99 {period_p99:5.2f} ms  longest gap {gap:5.1f} ms ({gaps} > 40 ms, "
        f"{unasked} of them with the emulator held too)  "
        f"ramp limits held {held}/{len(result['scores'])} "
        f"(worst SSE {worst('sse_cm'):.2f} cm, settle {worst('settle_after_moving_s'):.2f} s, "
        f"overshoot {worst('overshoot_cm'):.2f} cm)",
        flush=True,
    )
    print(f"       the CPUs' wake-up latency (service.cpu_latency_us): {result['cpu_latency']}")
    steal_s, over_s = result["steal"]
    print(
        f"       the hypervisor's steal: {1000 * steal_s:.0f} ms of CPU in the run's "
        f"{over_s:.0f} s; the emulator skipped {result['emulator_skipped']} periods "
        "(held behind its clock)"
    )
    for w in result["workers"]:
        print(
            f"       worker {w['worker']}: {len(w['vehicles'])} vehicles, load {w['load']:.0%} "
            f"(idle {w['idle_load'] or 0:.0%}, on the ground {w.get('ground_load') or 0:.0%}), "
            f"tick {w['tick_ms']} ms, answers {w['capacity']} (answered in "
            f"{w.get('answer_ms')} ms at p99), {w['ticks'] / max(w['batches'], 1):.1f} ticks a "
            "batch, "
            f"batch p50/p99 {w['batch_ms']['p50']}/{w['batch_ms']['p99']} ms, "
            f"lag p50/p99 {w['lag_ms']['p50']}/{w['lag_ms']['p99']} ms, largest batch "
            f"{w['largest_batch']}, overruns {w['overruns']} s, late ticks {w['late_ticks']}, "
            f"scheduling {w.get('scheduling')}"
        )
    if result["hovering"] < result["accepted"] or result["missions_refused"]:
        print(
            f"       hovering before the ramp {result['hovering']}/{result['accepted']}, "
            f"missions refused {len(result['missions_refused'])}"
            + (f": {result['missions_refused'][0]}" if result["missions_refused"] else "")
        )
    if result["refused"]:
        print(f"       refused {result['vehicles'] - result['accepted']}: {result['refused'][0]}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("fleets", nargs="*", type=int, default=[1, 10, 50, 100])
    parser.add_argument(
        "--emulator-nice",
        type=int,
        default=0,
        help="run the emulator under nice N: it stands in for vehicles with CPUs of their "
        "own (the daemon still counts its CPU as used, not spare)",
    )
    parser.add_argument(
        "--emulator-priority",
        type=int,
        default=0,
        metavar="N",
        help="run the emulator under SCHED_RR N (default 0: the default policy). Above a "
        "daemon's realtime_priority, its vehicles keep their own time whatever the daemon "
        "does, and wake it off its batch for every setpoint they take (docs/fleet.md)",
    )
    parser.add_argument(
        "--service",
        default="idle_stream_hz: 10",
        help="the daemon's service settings, YAML flow (default: %(default)r — the vehicles "
        "on the ground stream at 10 Hz; '' for the defaults; 'idle_stream_hz: 10, "
        "realtime_priority: 10' for its workers under SCHED_RR 10, as the unit runs them)",
    )
    parser.add_argument(
        "--phase-groups",
        type=int,
        metavar="G",
        help="the emulator's --phase-groups: its vehicles step in G phases of the period "
        "(default: 1, every position of a period in one burst; at most M)",
    )
    arguments = parser.parse_args()
    for vehicles in arguments.fleets:
        groups = min(arguments.phase_groups, vehicles) if arguments.phase_groups else None
        report(
            fly(
                vehicles,
                arguments.emulator_nice,
                arguments.service,
                groups,
                arguments.emulator_priority,
            )
        )


if __name__ == "__main__":
    main()
