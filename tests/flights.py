"""Test helpers: fly the real service against the real emulator, score from ground truth.

``fly_mission`` starts ``madrc-offboard emulator --lockstep`` and ``madrc-offboard fly``
as processes on loopback UDP and returns what both wrote. ``score`` measures a
move from the emulator's truth file — never from the service's own logs — using
the service's control.csv only to find *when* the move's reference started.
"""

from __future__ import annotations

import csv
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from madrc_offboard.demo import free_udp_port

EXECUTABLE = Path(sys.executable).with_name("madrc-offboard")
LOCKSTEP_CONFIG = "service: {clock: vehicle}\n"


def read_csv(path: Path) -> list[dict]:
    with path.open(newline="") as handle:
        return list(csv.DictReader(handle))


def armed_at(truth: list[dict]) -> float | None:
    """Vehicle time (s) of the emulator's first armed truth row; None if it never armed."""
    return next((float(r["time_s"]) for r in truth if r.get("armed") == "1"), None)


@dataclass
class Flight:
    returncode: int
    stdout: str
    stderr: str
    emulator_stderr: str
    truth: list[dict]
    control: list[dict]
    log_directory: Path | None

    def phase_start(self, phase: str) -> float:
        """Vehicle time (s) at which the service entered ``phase``."""
        return next(
            float(r["vehicle_time_s"])
            for r in self.control
            if r["phase"] == phase and r["vehicle_time_s"]
        )


def emulator_command(
    port: int, truth: Path, *flags: str, lockstep: bool = True, speed: float | None = None
) -> list[str]:
    """`madrc-offboard emulator` sending to 127.0.0.1:port, its truth in ``truth``."""
    timing = (["--lockstep"] if lockstep else []) + (
        [] if speed is None else ["--speed", str(speed)]
    )
    return [
        str(EXECUTABLE),
        "emulator",
        *timing,
        "--connect",
        f"udpout:127.0.0.1:{port}",
        "--truth",
        str(truth),
        *flags,
    ]


def fly_command(
    mission: Path,
    config: Path,
    port: int | str,
    log_dir: Path,
    program: tuple[str, ...] = (str(EXECUTABLE),),
) -> list[str]:
    """`madrc-offboard fly` listening for the vehicle on 127.0.0.1:port (or towards a
    connection string), started as ``program``."""
    connect = f"udpin:127.0.0.1:{port}" if isinstance(port, int) else port
    return [
        *program,
        "fly",
        "--mission",
        str(mission),
        "--config",
        str(config),
        "--connect",
        connect,
        "--log-dir",
        str(log_dir),
    ]


def fly_mission(
    tmp_path: Path,
    mission: str,
    *emulator_flags: str,
    config: str = "",
    scenario: str = "",
    timeout_s: float = 180.0,
    config_file: Path | None = None,
) -> Flight:
    """Fly ``mission`` with `fly` against a lockstep emulator; ``scenario``, if given, is
    the emulator's scenario YAML. ``config_file`` (lockstep itself, e.g. one that identify
    or tune wrote from a lockstep configuration) is flown as it is, instead of ``config``."""
    (tmp_path / "mission.yaml").write_text(mission)
    return _against_emulator(
        tmp_path,
        lambda port, config_path: fly_command(
            tmp_path / "mission.yaml", config_path, port, tmp_path / "logs"
        ),
        tmp_path / "logs",
        emulator_flags,
        config,
        scenario,
        timeout_s,
        config_file,
    )


def identify_command(config: Path, port: int, out: Path, *args: str) -> list[str]:
    """`madrc-offboard identify --connect` listening for the vehicle on 127.0.0.1:port."""
    return [
        str(EXECUTABLE),
        "identify",
        "--connect",
        f"udpin:127.0.0.1:{port}",
        "--config",
        str(config),
        "--out",
        str(out),
        *args,
    ]


def fly_identification(
    tmp_path: Path,
    scenario: str,
    *identify_args: str,
    config: str = "",
    timeout_s: float = 180.0,
) -> Flight:
    """`identify --connect --out tmp_path/out` against a lockstep emulator flying
    ``scenario`` (e.g. ``vehicles.ISSUE_8.scenario_yaml()``); its flight's log directory
    is under out/flight-logs/ (``identify.flight.FLIGHT_LOGS``)."""
    out = tmp_path / "out"
    return _against_emulator(
        tmp_path,
        lambda port, config_path: identify_command(config_path, port, out, *identify_args),
        out / "flight-logs",
        (),
        config,
        scenario,
        timeout_s,
    )


def _against_emulator(
    tmp_path: Path,
    command,
    logs: Path,
    emulator_flags: tuple[str, ...],
    config: str,
    scenario: str,
    timeout_s: float,
    config_file: Path | None = None,
) -> Flight:
    """Run ``command(port, config_path)`` against a lockstep emulator on a free port;
    the newest directory under ``logs`` is the flight's."""
    port = free_udp_port()
    if scenario:
        (tmp_path / "scenario.yaml").write_text(scenario)
        emulator_flags = (*emulator_flags, "--scenario", str(tmp_path / "scenario.yaml"))
    config_path = config_file
    if config_path is None:
        config_path = tmp_path / "config.yaml"
        config_path.write_text(LOCKSTEP_CONFIG + config)
    truth = tmp_path / "truth.csv"
    emulator = subprocess.Popen(
        emulator_command(port, truth, *emulator_flags),
        stderr=subprocess.PIPE,
        stdout=subprocess.DEVNULL,
        text=True,
    )
    try:
        result = subprocess.run(
            command(port, config_path),
            capture_output=True,
            text=True,
            timeout=timeout_s,
        )
    finally:
        emulator.terminate()
        _, emulator_stderr = emulator.communicate(timeout=30)
    directories = sorted(logs.glob("*")) if logs.exists() else []
    directory = directories[-1] if directories else None
    control = read_csv(directory / "control.csv") if directory else []
    return Flight(
        result.returncode,
        result.stdout,
        result.stderr,
        emulator_stderr,
        read_csv(truth) if truth.exists() else [],
        control,
        directory,
    )


@dataclass(frozen=True)
class MoveScore:
    settle_after_moving_s: float | None
    sse_cm: float
    overshoot_cm: float
    cross_track_cm: float
    tilt_std_deg: float

    def __str__(self) -> str:
        return (
            f"settle {self.settle_after_moving_s} s after moving, SSE {self.sse_cm:.2f} cm, "
            f"overshoot {self.overshoot_cm:.2f} cm, cross-track {self.cross_track_cm:.2f} cm, "
            f"tilt std {self.tilt_std_deg:.2f}°"
        )


def truth_arrays(flight: Flight):
    t = np.array([float(r["time_s"]) for r in flight.truth])
    p = np.array(
        [[float(r["north_m"]), float(r["east_m"]), float(r["down_m"])] for r in flight.truth]
    )
    roll = np.array([float(r["cmd_roll_rad"]) for r in flight.truth])
    pitch = np.array([float(r["cmd_pitch_rad"]) for r in flight.truth])
    return t, p, roll, pitch


def move_start(flight: Flight) -> float:
    """Vehicle time at which the reference first moved sideways off the take-off column
    (the climb only moves it down): the start of the mission's first horizontal move."""
    rows = [r for r in flight.control if r["phase"] == "flying" and r["raw_n"]]
    first = np.array([float(rows[0]["raw_n"]), float(rows[0]["raw_e"])])
    for row in rows:
        if np.linalg.norm(np.array([float(row["raw_n"]), float(row["raw_e"])]) - first) > 1e-4:
            return float(row["vehicle_time_s"])
    raise AssertionError("the reference never moved sideways")


def score(
    flight: Flight, goal_ned_m, start_time_s: float | None = None, end_time_s: float | None = None
) -> MoveScore:
    """A move from where the vehicle was when its reference started, to ``goal_ned_m``,
    scored on the emulator's truth until ``end_time_s`` (default: the landing's start),
    with the same function the service's report uses."""
    from madrc_offboard.flight_report import score_move

    t, p, roll, pitch = truth_arrays(flight)
    t0 = move_start(flight) if start_time_s is None else start_time_s
    t1 = flight.phase_start("landing") if end_time_s is None else end_time_s
    window = (t >= t0) & (t < t1)
    figures = score_move(t[window], p[window], p[np.searchsorted(t, t0)], np.asarray(goal_ned_m))
    hold = (t >= t1 - 1.0) & (t < t1)
    tilt_std = np.degrees(np.sqrt(np.var(roll[hold]) + np.var(pitch[hold])))
    return MoveScore(
        figures["settle_after_moving_s"],
        figures["sse_cm"],
        figures["overshoot_cm"],
        figures["cross_track_max_cm"],
        float(tilt_std),
    )
