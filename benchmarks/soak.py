"""The fault soak (issue 10): one `serve` flies four emulated vehicles in lockstep for a
long simulated time while everything that can go wrong does, and then the ground truth
says whether any of it was unsafe.

What runs (real processes, real UDP on loopback, real pymavlink framing):
- two lockstep emulators, ``emulator --vehicles 2``: PX4 (system ids 1, 2) and
  ArduPilot with GUID_OPTIONS 8 (3, 4), each with its own scenario of faults;
- one daemon, ``serve`` (two workers: the default on two cores) flying v1..v4, driven
  through its control socket by a cycle per vehicle: take off, a random mission (or
  hold), mission stop, land — never ``kill`` in the air (that is a fall by design);
- disruptions at random moments, each one entry of ``DISRUPTIONS``: a "pilot" (a
  second GCS, system id 250) switching modes behind the daemon's back, hostile
  datagrams (``ATTACKS``) at the daemon's links and at the vehicles, the daemon
  SIGKILLed and restarted as systemd does it, a worker SIGKILLed;
- faults in the vehicles' scenarios (``FAULTS``: link blackouts, position and attitude
  dropouts, gusts, at random times) on top of a link that always loses, duplicates,
  reorders and corrupts a little (``LINK``).

What is checked (``CHECKS``; each entry one function of the record), from each
vehicle's truth file (``--truth``: the emulator's true state every step), the daemon's
event log, the flight logs' meta.json and /proc:
- the fence and ceiling of the daemon's safety configuration are never left;
- no crash: a touchdown faster than ``CRASH_TOUCHDOWN_M_S``, a tilt past
  ``CRASH_TILT_DEG`` (see their comments for why those numbers);
- no fly-away: horizontal speed under ``FLYAWAY_SPEED_M_S``, and at the end every
  vehicle is on the ground and disarmed;
- every flight ends in a defined state with its reason (``flight_ended``, meta.json),
  no error of the service's own (FAILED, a crashed loop or request), and a flight cut
  by the SIGKILL is taken over by the restarted daemon's orphan rules;
- the pilot is never fought: once a take-over shows, the daemon sends no setpoint to
  that vehicle until it has disarmed, and a PX4 vehicle handed back to OFFBOARD
  seconds later finds no stream to accept (a hand-back within a heartbeat, ``blip``,
  is a known hazard: see ``MANOEUVRES``; ``--known-hazards`` flies it too);
- no hostile datagram is answered, no hostile control request accepted;
- the daemon's memory grows ≤ ``RSS_GROWTH_MB`` after its warm-up and its file
  descriptors stay flat, per process and daemon lifetime, and the same across
  restarts.

Prints a table of figures; exits 1 on any violation (an unsafe outcome or a failed
check), 0 otherwise. Seeded: the plan (faults, disruptions, the cycles' choices) is a
function of ``--seed``; the timing of a run is the machine's.

    PYTHONPATH=. .venv/bin/python benchmarks/soak.py --minutes 30 --seed 1 --out soak-out
"""

from __future__ import annotations

import argparse
import contextlib
import csv
import json
import math
import os
import re
import signal
import socket
import subprocess
import sys
import time
from collections import Counter, defaultdict
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import yaml

os.environ.setdefault("MAVLINK20", "1")  # before pymavlink: signing-capable MAVLink 2

from madrc_offboard import control_socket
from madrc_offboard.demo import free_udp_ports, stop_process
from madrc_offboard.mavlink import mavlink as dialect
from madrc_offboard.mission import mission_to_json, parse_mission
from madrc_offboard.supervisor import Ending

ROOT = Path(__file__).resolve().parents[1]
PILOT_SYSTEM_ID = 250  # the second GCS / RC that takes the vehicle over
STEP_S = 0.02  # the emulator's plant step (truth rows)

# --- the limits of a safe outcome ---------------------------------------------------------

# The fence the daemon flies with (its safety config), sized for the autopilots' own
# failsafes around the missions' box (|north|, |east| ≤ 2.5 m, ≤ 1 m/s): a controller that
# dies leaves PX4 on its last setpoint for COM_OF_LOSS_T (1 s), then AUTO.LAND brakes;
# ArduPilot on its last setpoint for GUID_TIMEOUT, then GUIDED_NOGPS only levels it and
# holds its height, drifting unbraked until the restarted daemon hands it to LAND (a
# RestartSec and a start-up: ≤ 5 s at 1 m/s). 5.5 m of margin covers both.
GEOFENCE_MIN_NED_M = (-8.0, -8.0, -5.0)
GEOFENCE_MAX_NED_M = (8.0, 8.0, 1.0)
CEILING_M = 4.0
MISSION_BOX_M = 2.5  # |north|, |east| of every mission point
MISSION_ALTITUDES_M = (1.0, 2.5)
# A landing touches down at its descent speed: ours at flight.land_speed_m_s (0.5 m/s),
# PX4's AUTO.LAND at MPC_LAND_SPEED and ArduPilot's LAND at 0.7 m/s; a daemon killed
# mid-climb leaves the last setpoint (thrust 0.36 of 0.42 at hover) for PX4's 1 s
# offboard-loss timeout, which sinks it at ~1.2 m/s before AUTO.LAND brakes. 1.5 m/s is
# twice the fastest landing mode and above that sink, and below a free fall from 12 cm
# (√(2·g·0.115)): anything faster hit the ground, it did not land.
CRASH_TOUCHDOWN_M_S = 1.5
# Our tilt limit is 30°, PX4's MPC_TILTMAX_AIR 45°, ArduPilot's ANGLE_MAX 30°: the plant's
# attitude follows its command through a first-order lag plus noise (0.02 rad), so a
# true tilt past 55° means the attitude was no longer under anyone's control.
CRASH_TILT_DEG = 55.0
# Missions fly at ≤ 1 m/s, the autopilots' own modes slower, the gusts (≤ 2 m/s² for
# ≤ 1.5 s) add at most 3 m/s uncorrected: faster than 5 m/s is a vehicle flying off.
FLYAWAY_SPEED_M_S = 5.0
RSS_GROWTH_MB = 5.0
# Between two samples of /proc a control connection of ours may still be open in the
# daemon (it closes its side on the next turn of its loop), and a restarted worker's pipe
# and sentinel replace the dead one's a moment later: the steady count (a median) may
# move by one, a leak grows without bound.
FD_SLACK = 1

# --- the faults in the vehicles' scenarios ------------------------------------------------

# Always on, both emulators: a lossy, duplicating, reordering, corrupting link. Uplink
# loss is small: in lockstep each lost setpoint costs a --lockstep-timeout wait.
LINK = {
    "uplink": {"loss": 0.002, "duplicate": 0.005, "reorder": 0.002, "corrupt": 0.001},
    "downlink": {"loss": 0.02, "duplicate": 0.01, "reorder": 0.005, "corrupt": 0.005},
}


@dataclass(frozen=True)
class Fault:
    """A fault of the emulator's scenario, at random times: ``per_minute`` on average
    (simulated), each ``entry(rng, start_s, flavour)`` appended to the list at ``path``."""

    path: str  # dotted path of a list in the scenario
    per_minute: float
    entry: object  # (rng, start_s, flavour) -> dict


def _window(low_s: float, high_s: float, **by_flavour: tuple[float, float]):
    """A window of ``low_s``..``high_s`` (or the flavour's own range)."""

    def entry(rng, start_s: float, flavour: str) -> dict:
        low, high = by_flavour.get(flavour, (low_s, high_s))
        return {"start_s": round(start_s, 2), "duration_s": round(float(rng.uniform(low, high)), 2)}

    return entry


def _gust(rng, start_s: float, flavour: str) -> dict:
    direction = rng.normal(size=3) * (1.0, 1.0, 0.3)
    accel = direction / np.linalg.norm(direction) * rng.uniform(0.5, 2.0)
    return {
        "start_s": round(start_s, 2),
        "duration_s": round(float(rng.uniform(0.3, 1.5)), 2),
        "accel_ned_m_s2": [round(float(a), 3) for a in accel],
    }


FAULTS: dict[str, Fault] = {
    # short ones the daemon rides through (a stale hold), long ones that end the flight
    # (stale_land_s 2 s, link_lost_s 3 s) and leave the vehicle to its failsafe. ArduPilot's
    # at most 1.5 s: nothing sent arrives, GUID_TIMEOUT flies the last attitude setpoint,
    # then GUIDED_NOGPS levels it without braking — a longer blackout throws it metres
    # whatever its controller does (the firmware's envelope, not this service's)
    "link_blackout": Fault("link.blackouts", 0.5, _window(0.3, 4.5, ardupilot=(0.3, 1.5))),
    # stale_position_s 0.3 s holds level, stale_land_s 2 s hands it to the autopilot
    "position_dropout": Fault("autopilot.position_dropouts", 0.6, _window(0.2, 3.0)),
    "attitude_dropout": Fault("autopilot.attitude_dropouts", 0.4, _window(0.2, 2.0)),
    "gust": Fault("disturbance.gusts", 0.8, _gust),
}


def scenario(flavour: str, seed: int, duration_s: float, rng) -> tuple[dict, Counter]:
    """One emulator's scenario: the link's faults, and each of ``FAULTS`` at Poisson
    times over ``duration_s`` (plus the wind-down after it)."""
    data: dict = {
        "noise": {"seed": seed},
        "link": {direction: dict(spec) for direction, spec in LINK.items()},
        "autopilot": {"flavour": flavour},
    }
    if flavour == "ardupilot":
        data["autopilot"]["guid_options"] = 8  # thrust is thrust (the daemon checks it)
        # a site flying offboard shortens GUID_TIMEOUT (3 s by default) to PX4's 1 s: the
        # last attitude setpoint of a dead controller is flown that long
        data["autopilot"]["guid_timeout_s"] = 1.0
    counts: Counter = Counter()
    for name, fault in FAULTS.items():
        start_s = 10.0  # the first take-offs first
        while True:
            start_s += float(rng.exponential(60.0 / fault.per_minute))
            if start_s >= duration_s:
                break
            *parents, leaf = fault.path.split(".")
            node = data
            for key in parents:
                node = node.setdefault(key, {})
            node.setdefault(leaf, []).append(fault.entry(rng, start_s, flavour))
            counts[name] += 1
    return data, counts


# --- hostile datagrams --------------------------------------------------------------------


def _packer(system_id: int, component_id: int = 1):
    mav = dialect.MAVLink(None, srcSystem=system_id, srcComponent=component_id)
    mav.WIRE_PROTOCOL_VERSION = "2.0"
    return mav


def _position(system_id: int, north_m: float) -> bytes:
    return dialect.MAVLink_local_position_ned_message(0, north_m, 0, -1.0, 0, 0, 0).pack(
        _packer(system_id)
    )


def _flipped(frame: bytes, index: int) -> bytes:
    data = bytearray(frame)
    data[index % len(data)] ^= 0xFF
    return bytes(data)


@dataclass(frozen=True)
class Attack:
    """What an attacker sends: datagrams at the daemon's link of a vehicle (``daemon``:
    from another address than the vehicle's) or at the vehicle's own socket
    (``vehicle``) — only what no autopilot may act on: unsigned commands that it would
    obey are the signing part of issue 10, not this soak's — or bytes down a connection
    to the control socket (``socket``: a local user who may use it, writing nonsense)."""

    target: str  # "daemon", "vehicle" or "socket"
    datagram: object  # (rng, system_id) -> bytes
    burst: tuple[int, int] = (20, 60)  # how many in a burst (at least, at most)


ATTACKS: dict[str, Attack] = {
    "garbage": Attack("daemon", lambda rng, sid: rng.bytes(int(rng.integers(1, 300)))),
    "start_markers": Attack("daemon", lambda rng, sid: b"\xfd" * 280),
    "truncated_frame": Attack("daemon", lambda rng, sid: _position(sid, 0.0)[:9]),
    "bad_crc": Attack("daemon", lambda rng, sid: _flipped(_position(sid, 40.0), 12)),
    "nan_position": Attack("daemon", lambda rng, sid: _position(sid, math.nan)),
    "far_position": Attack("daemon", lambda rng, sid: _position(sid, 40.0)),
    "forged_heartbeat": Attack(
        "daemon",
        lambda rng, sid: (
            dialect.MAVLink_heartbeat_message(
                dialect.MAV_TYPE_QUADROTOR, dialect.MAV_AUTOPILOT_PX4, 0, 0, 0, 3
            ).pack(_packer(sid))
            + _position(sid, -30.0)
        ),
    ),
    "vehicle_garbage": Attack("vehicle", lambda rng, sid: rng.bytes(int(rng.integers(1, 300)))),
    "vehicle_bad_crc": Attack(
        "vehicle",
        lambda rng, sid: _flipped(
            dialect.MAVLink_set_attitude_target_message(
                0, sid, 1, 0b111, [1, 0, 0, 0], 0, 0, 0, 0.9
            ).pack(_packer(255, 190)),
            20,
        ),
    ),
    "vehicle_nan_setpoint": Attack(
        "vehicle",
        lambda rng, sid: dialect.MAVLink_set_attitude_target_message(
            0, sid, 1, 0b111, [math.nan, 0, 0, 0], 0, 0, 0, math.nan
        ).pack(_packer(255, 190)),
    ),
    "socket_garbage": Attack(
        "socket", lambda rng, sid: rng.bytes(200).replace(b"\n", b" ") + b"\n", (1, 4)
    ),
    "socket_not_an_object": Attack(
        "socket", lambda rng, sid: b'[1, {"command": "kill"}]\n', (1, 4)
    ),
    "socket_unknown_command": Attack("socket", lambda rng, sid: b'{"command": "reboot"}\n', (1, 4)),
    "socket_bad_takeoff": Attack(
        "socket",
        lambda rng, sid: b'{"command": "takeoff", "altitude_m": "NaN", "vehicle": 7}\n',
        (1, 4),
    ),
    "socket_oversized": Attack("socket", lambda rng, sid: b"{" + b" " * (1 << 21), (1, 4)),
    "vehicle_unknown_message": Attack(
        "vehicle",
        lambda rng, sid: bytes([0xFD, 4, 0, 0, 7, 255, 190, 0xFF, 0xFF, 0x7F, 1, 2, 3, 4, 0, 0]),
    ),
}

# --- the pilot ----------------------------------------------------------------------------

# Modes by what they do, in each flavour (sim_bridge.autopilot's BEHAVIOUR): (main, sub)
# for PX4's DO_SET_MODE, the mode number for ArduPilot's.
MODES = {
    "hold": {"px4": (4, 3), "ardupilot": (5, 0)},  # AUTO.LOITER / LOITER
    "position": {"px4": (3, 0), "ardupilot": (4, 0)},  # POSCTL / GUIDED
    "altitude": {"px4": (2, 0), "ardupilot": (2, 0)},  # ALTCTL / ALT_HOLD
    "land": {"px4": (4, 6), "ardupilot": (9, 0)},  # AUTO.LAND / LAND
    "ours": {"px4": (6, 0), "ardupilot": (20, 0)},  # OFFBOARD / GUIDED_NOGPS: handed back
}
MODE_NAMES = {
    "px4": {"hold": "AUTO.LOITER", "position": "POSCTL", "altitude": "ALTCTL", "land": "AUTO.LAND"},
    "ardupilot": {"hold": "LOITER", "position": "GUIDED", "altitude": "ALT_HOLD", "land": "LAND"},
}
OUR_MODES = {"OFFBOARD", "GUIDED_NOGPS"}


@dataclass(frozen=True)
class Manoeuvre:
    """What the pilot does: (seconds after the previous step, mode) steps; every one
    ends in the autopilot's landing, so that the vehicle comes down and disarms."""

    steps: tuple[tuple[float, str], ...]
    during: tuple[str, ...] = ("flying",)  # daemon phases it may start in
    hazard: str = ""  # a known unsafe outcome, flown only with --known-hazards


MANOEUVRES: dict[str, Manoeuvre] = {
    "hold_then_land": Manoeuvre(((0.0, "hold"), (4.0, "land"))),
    "position_then_land": Manoeuvre(((0.0, "position"), (3.0, "land"))),
    "altitude_then_land": Manoeuvre(((0.0, "altitude"), (2.0, "land"))),
    "land_now": Manoeuvre(((0.0, "land"),)),
    # handed back seconds later: by then the daemon must have stopped its stream, so PX4
    # refuses OFFBOARD (ArduPilot takes GUIDED_NOGPS and holds on GUID_TIMEOUT)
    "hand_back": Manoeuvre(((0.0, "hold"), (4.0, "ours"), (3.0, "land"))),
    # back within a heartbeat (1 Hz): while the vehicle held, our controller, blind to it,
    # drove its command to the tilt or thrust limit; back in OFFBOARD the vehicle flies
    # that, and the late HEARTBEAT then releases it — PX4 holds the saturated setpoint
    # for COM_OF_LOSS_T. Measured (seed 1, 30 min): 5.3 m/s sideways, and a climb at
    # 6 m/s to 7 m (ceiling 4 m) when it came during the take-off's climb.
    "blip": Manoeuvre(
        ((0.0, "hold"), (0.2, "ours"), (5.0, "land")),
        hazard="a saturated setpoint held by PX4 after the late release",
    ),
    "landing_takeover": Manoeuvre(((0.0, "hold"), (3.0, "land")), during=("landing",)),
}


def set_mode(flavour: str, mode: str, system_id: int) -> bytes:
    """The pilot's MAV_CMD_DO_SET_MODE, as a second GCS sends it."""
    main, sub = MODES[mode][flavour]
    return dialect.MAVLink_command_long_message(
        system_id, 1, dialect.MAV_CMD_DO_SET_MODE, 0, 1, main, sub, 0, 0, 0, 0
    ).pack(_packer(PILOT_SYSTEM_ID, 190))


# --- the plan: everything random, drawn from the seed ------------------------------------


@dataclass(frozen=True)
class Disruption:
    """A run-time disruption: ``per_minute`` on average (simulated, whole fleet);
    ``window`` the share of the run it may fall in."""

    per_minute: float
    window: tuple[float, float] = (0.0, 1.0)
    at_least: int = 0


# Daemon kills fall in the first 60 % of the run, so the last daemon lives long enough
# for its memory and descriptors to be measured after warm-up; at least one in any run.
DISRUPTIONS: dict[str, Disruption] = {
    "pilot": Disruption(1.5, at_least=2),
    "hostile_burst": Disruption(3.0, at_least=2),
    "daemon_sigkill": Disruption(0.2, (0.1, 0.6), at_least=1),
    "worker_sigkill": Disruption(0.07, (0.1, 0.6)),
}


@dataclass
class Plan:
    seed: int
    duration_s: float
    scenarios: dict[str, dict]
    fault_counts: Counter
    events: list[tuple[float, str]]  # (simulated time, disruption), in time order


def make_plan(seed: int, duration_s: float) -> Plan:
    rng = np.random.default_rng(seed)
    scenarios, counts = {}, Counter()
    for flavour in ("px4", "ardupilot"):
        data, drawn = scenario(flavour, int(rng.integers(1, 2**31)), duration_s, rng)
        scenarios[flavour] = data
        counts += drawn
    events = []
    for name, d in DISRUPTIONS.items():
        low, high = d.window[0] * duration_s, d.window[1] * duration_s
        count = max(d.at_least, int(rng.poisson(d.per_minute * (high - low) / 60.0)))
        events += [(float(t), name) for t in rng.uniform(max(low, 15.0), high, count)]
    return Plan(seed, duration_s, scenarios, counts, sorted(events))


def random_mission(rng, altitude_m: float) -> tuple[str, bool]:
    """A mission YAML inside the mission box at about ``altitude_m``; whether it lands."""

    def point() -> list[float]:
        n, e = rng.uniform(-MISSION_BOX_M, MISSION_BOX_M, 2)
        return [round(float(n), 2), round(float(e), 2), -round(float(altitude_m), 2)]

    segments = [f"  - hold: {{duration: {rng.uniform(0.5, 3.0):.1f}}}"]
    for _ in range(int(rng.integers(1, 4))):
        kind = rng.choice(["ramp", "waypoints", "sine", "step"])
        if kind == "ramp":
            segments.append(f"  - ramp: {{to: {point()}, speed: {rng.uniform(0.3, 1.0):.2f}}}")
        elif kind == "waypoints":
            points = [point() for _ in range(int(rng.integers(2, 4)))]
            segments.append(f"  - waypoints: {{points: {points}, speed: 0.8}}")
        elif kind == "sine":
            segments.append(
                f"  - sine: {{axis: {rng.choice(['x', 'y'])}, amplitude: "
                f"{rng.uniform(0.2, 1.0):.2f}, omega: 1.0, periods: 1}}"
            )
        else:
            n, e = rng.uniform(-0.8, 0.8, 2)  # a raw step, small: the TD shapes it
            segments.append(f"  - step: {{to: [{n:.2f}, {e:.2f}, {-altitude_m:.2f}]}}")
        segments.append(f"  - hold: {{duration: {rng.uniform(0.5, 3.0):.1f}}}")
    lands = bool(rng.random() < 0.6)
    text = f"takeoff_altitude: {altitude_m:.2f}\nsegments:\n" + "\n".join(segments)
    return text + f"\nland: {'true' if lands else 'false'}\n", lands


# --- the shell: processes, the clock, /proc ----------------------------------------------


def _environment() -> dict:
    """Subprocesses run this checkout's code (a worktree's too), MAVLink 2."""
    path = os.environ.get("PYTHONPATH", "")
    return {
        **os.environ,
        "PYTHONPATH": str(ROOT) + (os.pathsep + path if path else ""),
        "MAVLINK20": "1",
    }


def last_time_s(path: Path) -> float:
    """The simulated time of the last whole row of a truth file (0 before the first)."""
    try:
        with path.open("rb") as handle:
            handle.seek(0, os.SEEK_END)
            size = handle.tell()
            handle.seek(max(0, size - 600))
            tail = handle.read()
    except OSError:
        return 0.0
    lines = tail.split(b"\n")[:-1]  # the piece after the last newline may be partial
    for line in reversed(lines):
        head = line.split(b",", 1)[0]
        try:
            return float(head)
        except ValueError:
            continue
    return 0.0


def last_row(path: Path) -> list[str]:
    """The last whole row of a truth file, split (empty before the first)."""
    try:
        with path.open("rb") as handle:
            handle.seek(0, os.SEEK_END)
            handle.seek(max(0, handle.tell() - 600))
            lines = handle.read().split(b"\n")[:-1]
    except OSError:
        return []
    return lines[-1].decode(errors="replace").split(",") if lines else []


def descendants(pid: int) -> list[int]:
    """Every process below ``pid`` (workers, multiprocessing's resource tracker)."""
    parents: dict[int, list[int]] = defaultdict(list)
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            stat = Path(f"/proc/{entry}/stat").read_text()
        except OSError:
            continue
        ppid = int(stat.rsplit(")", 1)[1].split()[1])
        parents[ppid].append(int(entry))
    found, todo = [], [pid]
    while todo:
        children = parents.get(todo.pop(), [])
        found += children
        todo += children
    return found


def process_figures(pid: int, log_dir: Path) -> dict | None:
    """RSS (kB) and open descriptors of one process, those into the flight logs apart."""
    try:
        status = Path(f"/proc/{pid}/status").read_text()
        fds = os.listdir(f"/proc/{pid}/fd")
    except OSError:
        return None
    rss = int(re.search(r"VmRSS:\s+(\d+)", status).group(1)) if "VmRSS" in status else 0
    logs = 0
    for fd in fds:
        with contextlib.suppress(OSError):
            if os.readlink(f"/proc/{pid}/fd/{fd}").startswith(str(log_dir)):
                logs += 1
    return {"rss_kb": rss, "fds": len(fds), "log_fds": logs}


def udp_ports(pid: int) -> list[int]:
    """The local ports of a process's UDP sockets (an emulator's vehicles), from /proc."""
    inodes = set()
    with contextlib.suppress(OSError):
        for fd in os.listdir(f"/proc/{pid}/fd"):
            with contextlib.suppress(OSError):
                target = os.readlink(f"/proc/{pid}/fd/{fd}")
                if target.startswith("socket:["):
                    inodes.add(target[8:-1])
    ports = []
    for line in Path("/proc/net/udp").read_text().splitlines()[1:]:
        parts = line.split()
        if parts[9] in inodes:
            ports.append(int(parts[1].split(":")[1], 16))
    return sorted(ports)


@dataclass(frozen=True)
class VehicleSlot:
    name: str
    system_id: int
    flavour: str
    port: int  # the daemon's udpin port for it


@dataclass
class Lifetime:
    """One `serve` process, from its start to its SIGKILL or SIGTERM."""

    index: int
    process: subprocess.Popen
    log_path: Path
    started_s: float  # soak time (simulated)
    ended_s: float | None = None
    how: str = ""  # "sigkill" or "sigterm"
    returncode: int | None = None
    samples: list[dict] = field(default_factory=list)  # /proc: soak time, pid → figures


@dataclass
class Record:
    """What a run leaves for the checks."""

    plan: Plan
    out: Path
    slots: list[VehicleSlot]
    wall_s: float = 0.0
    lifetimes: list[Lifetime] = field(default_factory=list)
    statuses: list[tuple[float, int, dict]] = field(default_factory=list)  # (t, life, vehicle)
    requests: list[dict] = field(default_factory=list)
    pilot: list[dict] = field(default_factory=list)  # each step sent
    manoeuvres: Counter = field(default_factory=Counter)
    hostile: Counter = field(default_factory=Counter)
    disruptions: Counter = field(default_factory=Counter)
    emulator_summaries: dict = field(default_factory=dict)
    final_status: list[dict] = field(default_factory=list)
    wind_down_ok: bool = True
    notes: list[str] = field(default_factory=list)
    # vehicle → [from, to] of its simulated time with no daemon (a SIGKILL to the
    # restarted daemon's link to it): its autopilot's failsafe had it
    unflown: dict[str, list[list[float]]] = field(default_factory=lambda: defaultdict(list))


class Cycle:
    """One vehicle's flights through the control socket: take off, hover, a mission (or
    a hold), perhaps a mission stop, land; again after a while on the ground."""

    def __init__(self, name: str, rng) -> None:
        self.name = name
        self.rng = rng
        self.next_at_s = float(rng.uniform(1.0, 8.0))
        self.seen_phase = ""
        self.stop_at_s = math.inf
        self.altitude_m = 1.5

    def act(self, now_s: float, vehicle: dict) -> dict | None:
        """The request to send now for this vehicle, if any."""
        phase, rng = vehicle["phase"], self.rng
        if phase != self.seen_phase:  # something happened: think again after a while
            self.seen_phase = phase
            self.stop_at_s = math.inf
            # on the ground a vehicle idles in real time (lockstep needs one flying): briefly
            wait = (0.3, 1.5) if phase == "idle" else (1.0, 5.0)
            self.next_at_s = now_s + float(rng.uniform(*wait))
        if now_s < self.next_at_s:
            return None
        if phase == "idle" and not vehicle["armed"] and vehicle["link"] == "up":
            self.altitude_m = float(rng.uniform(*MISSION_ALTITUDES_M))
            self.next_at_s = now_s + 5.0
            return {"command": "takeoff", "altitude_m": round(self.altitude_m, 2)}
        if phase != "flying":
            self.next_at_s = now_s + 1.0
            return None
        if vehicle["mission"]:
            if self.stop_at_s == math.inf:
                self.stop_at_s = (
                    now_s + float(rng.uniform(2.0, 20.0)) if rng.random() < 0.3 else math.nan
                )
            if now_s >= self.stop_at_s:  # nan: never
                self.stop_at_s = math.nan
                self.next_at_s = now_s + float(rng.uniform(1.0, 3.0))
                return {"command": "mission_stop"}
            return None
        choice = rng.random()
        self.next_at_s = now_s + float(rng.uniform(2.0, 6.0))
        if choice < 0.65:
            text, _ = random_mission(rng, self.altitude_m)
            mission = mission_to_json(parse_mission(text, f"soak-{self.name}.yaml"))
            return {"command": "mission_start", "mission": mission}
        if choice < 0.9:
            return {"command": "land"}
        return None  # hold a while longer


class Soak:
    def __init__(
        self,
        plan: Plan,
        out: Path,
        speed: float | None,
        max_wall_s: float,
        known_hazards: bool = False,
    ) -> None:
        self.plan = plan
        self.known_hazards = known_hazards
        self.out = out
        self.speed = speed
        self.max_wall_s = max_wall_s
        self.rng = np.random.default_rng([plan.seed, 1])
        self.base = free_udp_ports(4)
        self.slots = [
            VehicleSlot(f"v{k + 1}", k + 1, "px4" if k < 2 else "ardupilot", self.base + k)
            for k in range(4)
        ]
        self.record = Record(plan, out, self.slots)
        self.log_dir = out / "flights"
        self.socket = out / "control.sock"
        self.config = out / "daemon.yaml"
        self.emulators: dict[str, subprocess.Popen] = {}
        self.emulator_logs: list = []
        self.life: Lifetime | None = None
        self.cycles = {
            s.name: Cycle(s.name, np.random.default_rng([plan.seed, 2, k]))
            for k, s in enumerate(self.slots)
        }
        self.flying: dict[str, list] = {}  # vehicle → the pilot's steps still to send
        self.vehicle_ports: dict[str, list[int]] = {}
        self.attacker = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.attacker.bind(("127.0.0.1", 0))
        self.attacker.setblocking(False)
        self.last_status: dict[str, dict] = {}
        self.pending = list(plan.events)

    # --- processes ------------------------------------------------------------------------

    def _start_emulators(self) -> None:
        for flavour, first in (("px4", 1), ("ardupilot", 3)):
            path = self.out / f"scenario-{flavour}.yaml"
            path.write_text(yaml.safe_dump(self.plan.scenarios[flavour], sort_keys=False))
            log = (self.out / f"emulator-{flavour}.log").open("w")
            self.emulator_logs.append(log)
            self.emulators[flavour] = subprocess.Popen(
                [
                    sys.executable,
                    "-m",
                    "madrc_offboard",
                    "emulator",
                    "--vehicles",
                    "2",
                    "--sysid",
                    str(first),
                    "--lockstep",
                    *([] if self.speed is None else ["--speed", str(self.speed)]),
                    "--connect",
                    f"udpout:127.0.0.1:{self.base + first - 1}",
                    "--scenario",
                    str(path),
                    "--truth",
                    str(self.out / "truth.csv"),
                ],
                stdout=subprocess.DEVNULL,
                stderr=log,
                env=_environment(),
            )

    def _write_config(self) -> None:
        lines = [
            f"service: {{clock: vehicle, control_socket: {self.socket}, "
            f"log_dir: {self.log_dir}, workers: 2}}",
            f"safety: {{geofence_min_ned_m: {list(GEOFENCE_MIN_NED_M)}, "
            f"geofence_max_ned_m: {list(GEOFENCE_MAX_NED_M)}, ceiling_m: {CEILING_M}}}",
            "vehicles:",
        ]
        for s in self.slots:
            lines.append(f'  - {{name: {s.name}, connect: "udpin:127.0.0.1:{s.port}"}}')
        self.config.write_text("\n".join(lines) + "\n")

    def _start_daemon(self) -> None:
        index = len(self.record.lifetimes)
        log_path = self.out / f"daemon-{index}.log"
        with log_path.open("w") as log:
            process = subprocess.Popen(
                [sys.executable, "-m", "madrc_offboard", "serve", "--config", str(self.config)],
                stdout=subprocess.DEVNULL,
                stderr=log,
                env=_environment(),
            )
        self.life = Lifetime(index, process, log_path, self.now())
        self.record.lifetimes.append(self.life)
        deadline = time.monotonic() + 60.0
        while time.monotonic() < deadline:
            if process.poll() is not None:
                raise RuntimeError(f"serve exited {process.returncode}: see {log_path}")
            with contextlib.suppress(control_socket.DaemonUnavailable):
                if control_socket.request(self.socket, {"command": "status"}, 5.0).get("ok"):
                    return
            time.sleep(0.1)
        raise RuntimeError(f"serve did not come up in 60 s: see {log_path}")

    def _kill_daemon(self) -> None:
        """SIGKILL as systemd's KillMode=mixed leaves it after the main process died:
        the main process killed, then everything left in its control group."""
        life = self.life
        below = descendants(life.process.pid)
        life.process.send_signal(signal.SIGKILL)
        for pid in below:
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, signal.SIGKILL)
        life.returncode = life.process.wait()
        life.ended_s, life.how = self.now(), "sigkill"
        self.life = None
        windows = {slot.name: [self.vehicle_now(slot), math.inf] for slot in self.slots}
        time.sleep(float(self.rng.uniform(0.2, 2.0)))  # RestartSec (2 s in the unit)
        self._start_daemon()
        deadline = time.monotonic() + 30.0
        while time.monotonic() < deadline and any(w[1] == math.inf for w in windows.values()):
            for vehicle in self._status() or []:
                window = windows[vehicle["name"]]
                if vehicle["link"] == "up" and window[1] == math.inf:
                    window[1] = self.vehicle_now(self._slot(vehicle["name"]))
            time.sleep(0.05)
        for name, window in windows.items():
            self.record.unflown[name].append(window)

    def _slot(self, name: str) -> VehicleSlot:
        return next(s for s in self.slots if s.name == name)

    def _kill_worker(self) -> None:
        with contextlib.suppress(control_socket.DaemonUnavailable):
            answer = control_socket.request(self.socket, {"command": "status"}, 10.0)
            pids = [w["pid"] for w in answer["service"]["workers"] if w.get("alive")]
            pids = [p for p in pids if p != self.life.process.pid]
            if pids:
                os.kill(int(self.rng.choice(pids)), signal.SIGKILL)
                return
        self.record.notes.append("worker_sigkill: no live worker to kill")

    # --- time -----------------------------------------------------------------------------

    def vehicle_now(self, slot: VehicleSlot) -> float:
        first = 1 if slot.flavour == "px4" else 3
        return last_time_s(self.out / f"truth-{first}.csv")

    def now(self) -> float:
        """Soak time: the slower emulator's simulated time."""
        return min(last_time_s(self.out / "truth-1.csv"), last_time_s(self.out / "truth-3.csv"))

    # --- disruptions ----------------------------------------------------------------------

    def _sockets_of(self, slot: VehicleSlot) -> list[int]:
        ports = self.vehicle_ports.get(slot.flavour)
        if not ports:
            ports = udp_ports(self.emulators[slot.flavour].pid)
            self.vehicle_ports[slot.flavour] = ports
        return ports

    def _send_to_vehicle(self, slot: VehicleSlot, datagram: bytes) -> None:
        """At every socket of the vehicle's emulator: only its own system id acts."""
        for port in self._sockets_of(slot):
            with contextlib.suppress(BlockingIOError, OSError):
                self.attacker.sendto(datagram, ("127.0.0.1", port))

    def _hostile_burst(self) -> None:
        slot = self.slots[int(self.rng.integers(len(self.slots)))]
        kinds = self.rng.choice(list(ATTACKS), size=3, replace=False)
        for kind in kinds:
            attack = ATTACKS[kind]
            for _ in range(int(self.rng.integers(*attack.burst))):
                datagram = attack.datagram(self.rng, slot.system_id)
                if attack.target == "daemon":
                    with contextlib.suppress(BlockingIOError, OSError):
                        self.attacker.sendto(datagram, ("127.0.0.1", slot.port))
                elif attack.target == "socket":
                    self._write_to_socket(datagram)
                else:
                    self._send_to_vehicle(slot, datagram)
                self.record.hostile[kind] += 1
        self._drain_attacker()

    def _write_to_socket(self, data: bytes) -> None:
        """Bytes down a fresh control connection; the answer (a refusal) read and dropped."""
        with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as client:
            client.settimeout(5.0)
            try:
                client.connect(str(self.socket))
                client.sendall(data)
                answer = client.recv(65536)
            except OSError:
                return
        if b'"ok": true' in answer:
            self.record.hostile["socket_accepted"] += 1

    def _drain_attacker(self) -> None:
        """Anything sent back to the attacker's address is counted (nothing should be)."""
        while True:
            try:
                self.attacker.recv(65536)
            except (BlockingIOError, OSError):
                return
            self.record.hostile["answered_to_attacker"] += 1

    def _pilot(self) -> bool:
        """A take-over of one vehicle in a phase the manoeuvre allows; False: none now."""
        menu = [n for n, m in MANOEUVRES.items() if self.known_hazards or not m.hazard]
        name = str(self.rng.choice(menu))
        manoeuvre = MANOEUVRES[name]
        candidates = [
            s
            for s in self.slots
            if s.name not in self.flying
            and self.last_status.get(s.name, {}).get("phase") in manoeuvre.during
        ]
        if not candidates:
            return False
        slot = candidates[int(self.rng.integers(len(candidates)))]
        now = self.vehicle_now(slot)
        steps, at = [], now
        for delay_s, mode in manoeuvre.steps:
            at += delay_s
            steps.append((at, mode))
        self.flying[slot.name] = [name, steps]
        self.record.manoeuvres[name] += 1
        return True

    def _pilot_steps(self) -> None:
        for slot in self.slots:
            entry = self.flying.get(slot.name)
            if entry is None:
                continue
            name, steps = entry
            now = self.vehicle_now(slot)
            while steps and steps[0][0] <= now and steps[0][1] != "land_until_down":
                _, mode = steps.pop(0)
                datagram = set_mode(slot.flavour, mode, slot.system_id)
                for _ in range(2):  # a GCS resends what may be lost
                    self._send_to_vehicle(slot, datagram)
                self.record.pilot.append(
                    {"vehicle": slot.name, "manoeuvre": name, "mode": mode, "t": now}
                )
                if mode == "land":  # a pilot lands it for sure: again until it shows
                    steps.append((now + 1.0, "land_until_down"))
            if steps and steps[0][1] == "land_until_down" and steps[0][0] <= now:
                row = last_row(self.out / f"truth-{slot.system_id}.csv")
                landing = MODE_NAMES[slot.flavour]["land"]
                if len(row) > 15 and (row[14] == "0" or row[15] == landing):
                    steps.clear()
                else:
                    steps[0] = (now + 1.0, "land_until_down")
                    self._send_to_vehicle(slot, set_mode(slot.flavour, "land", slot.system_id))
            if not steps:
                del self.flying[slot.name]

    def _disrupt(self, now: float) -> None:
        while self.pending and self.pending[0][0] <= now:
            at, name = self.pending.pop(0)
            if name == "pilot":
                if not self._pilot():
                    if now - at < 60.0:  # nobody flying now: a little later
                        self.pending.append((now + 2.0, name))
                        self.pending.sort()
                    continue
            elif name == "hostile_burst":
                self._hostile_burst()
            elif name == "daemon_sigkill":
                self._kill_daemon()
            elif name == "worker_sigkill":
                self._kill_worker()
            self.record.disruptions[name] += 1

    # --- the loop -------------------------------------------------------------------------

    def _status(self) -> list[dict] | None:
        try:
            answer = control_socket.request(self.socket, {"command": "status"}, 10.0)
        except control_socket.DaemonUnavailable:
            return None
        if not answer.get("ok"):
            return None
        now = self.now()
        for vehicle in answer["vehicles"]:
            self.last_status[vehicle["name"]] = vehicle
            self.record.statuses.append(
                (
                    now,
                    self.life.index,
                    {
                        k: vehicle.get(k)
                        for k in ("name", "phase", "armed", "mode", "ending", "reason")
                    }
                    | {"setpoints_sent": vehicle["counters"].get("setpoints_sent", 0)},
                )
            )
        return answer["vehicles"]

    def _ask(self, name: str, request: dict) -> None:
        request = {**request, "vehicle": name}
        try:
            answer = control_socket.request(self.socket, request, 20.0)
        except control_socket.DaemonUnavailable as error:
            answer = {"ok": False, "error": str(error)}
        self.record.requests.append(
            {"t": self.now(), "vehicle": name, "command": request["command"], **answer}
        )

    def _sample(self) -> None:
        life = self.life
        if life is None:
            return
        pids = [life.process.pid, *descendants(life.process.pid)]
        figures = {pid: process_figures(pid, self.log_dir) for pid in pids}
        life.samples.append(
            {"t": self.now(), "pids": {p: f for p, f in figures.items() if f is not None}}
        )

    def run(self) -> Record:
        started = time.monotonic()
        self.out.mkdir(parents=True, exist_ok=True)
        self._write_config()
        self._start_emulators()
        try:
            self._start_daemon()
            self._fly(started)
            self._wind_down(started)
        finally:
            self._stop_all()
            self.record.wall_s = time.monotonic() - started
        return self.record

    def _fly(self, started: float) -> None:
        sampled = 0.0
        while True:
            now = self.now()
            if now >= self.plan.duration_s:
                return
            if time.monotonic() - started > self.max_wall_s:
                self.record.notes.append(f"stopped at {now:.0f} s simulated: --max-wall")
                return
            self._disrupt(now)
            self._pilot_steps()
            vehicles = self._status()
            if vehicles is not None:
                for vehicle in vehicles:
                    if vehicle["name"] in self.flying:
                        continue  # the pilot has it
                    request = self.cycles[vehicle["name"]].act(now, vehicle)
                    if request is not None:
                        self._ask(vehicle["name"], request)
            if time.monotonic() - sampled >= 1.0:
                sampled = time.monotonic()
                self._sample()
            time.sleep(0.05)

    def _wind_down(self, started: float) -> None:
        """The end: the pilot finishes, everything airborne lands, all disarmed."""
        deadline = time.monotonic() + 240.0
        asked = -math.inf
        while time.monotonic() < deadline:
            self._pilot_steps()
            vehicles = self._status()
            if vehicles is not None:
                down = all(v["phase"] == "idle" and not v["armed"] for v in vehicles)
                if down and not self.flying:
                    self.record.final_status = vehicles
                    return
                if time.monotonic() - asked > 3.0:
                    asked = time.monotonic()
                    for v in vehicles:
                        if v["phase"] in ("flying", "stale_hold") and v["name"] not in self.flying:
                            self._ask(v["name"], {"command": "land"})
            self._sample()
            time.sleep(0.2)
        self.record.wind_down_ok = False
        self.record.final_status = list(self.last_status.values())

    def _stop_all(self) -> None:
        if self.life is not None:
            life = self.life
            life.returncode = stop_process(life.process, 120.0)
            life.ended_s, life.how = self.now(), "sigterm"
            self.life = None
        for process in self.emulators.values():
            stop_process(process, 60.0)
        for log in self.emulator_logs:
            log.close()
        for flavour in self.emulators:
            for line in (self.out / f"emulator-{flavour}.log").read_text().splitlines():
                with contextlib.suppress(ValueError):
                    event = json.loads(line)
                    if event.get("event") == "emulator_stopped":
                        self.record.emulator_summaries[flavour] = event
        self.attacker.close()


# --- what the record says -----------------------------------------------------------------

TRUTH_NUMBERS = ("time_s", "north_m", "east_m", "down_m", "vn_m_s", "ve_m_s", "vd_m_s")
TRUTH_ANGLES = ("roll_rad", "pitch_rad")


@dataclass
class Truth:
    """One vehicle's ground truth, as arrays."""

    t: np.ndarray
    p: np.ndarray  # (n, 3) NED m
    v: np.ndarray  # (n, 3) NED m/s
    tilt_rad: np.ndarray
    armed: np.ndarray
    mode: np.ndarray  # str

    @classmethod
    def read(cls, path: Path) -> Truth:
        with path.open(newline="") as handle:
            rows = [r for r in csv.DictReader(handle) if r.get("landed_state")]
        numbers = np.array([[float(r[k]) for k in TRUTH_NUMBERS] for r in rows]).reshape(-1, 7)
        angles = np.array([[float(r[k]) for k in TRUTH_ANGLES] for r in rows]).reshape(-1, 2)
        tilt = np.arccos(np.clip(np.cos(angles[:, 0]) * np.cos(angles[:, 1]), -1.0, 1.0))
        return cls(
            numbers[:, 0],
            numbers[:, 1:4],
            numbers[:, 4:7],
            tilt,
            np.array([r["armed"] == "1" for r in rows], dtype=bool),
            np.array([r["mode"] for r in rows]),
        )

    def touchdowns(self) -> list[tuple[float, float]]:
        """(time, vertical speed just before contact) of every arrival on the ground."""
        ground = self.p[:, 2] >= -1e-6
        arrivals = np.flatnonzero(ground[1:] & ~ground[:-1]) + 1
        return [(float(self.t[i]), float(self.v[max(0, i - 3) : i, 2].max())) for i in arrivals]


@dataclass
class DaemonLog:
    events: list[dict]  # every line that is one JSON object, in order
    lines: int
    broken: list[str]  # the lines that are not: lost to every reader of the log


def daemon_log(life: Lifetime) -> DaemonLog:
    log = DaemonLog([], 0, [])
    with contextlib.suppress(OSError):
        lines = life.log_path.read_text(errors="replace").splitlines()
        log.lines = len(lines)
        for line in lines:
            try:
                event = json.loads(line)
            except ValueError:
                event = None
            if isinstance(event, dict):
                log.events.append(event)
            else:
                log.broken.append(line)
    return log


@dataclass
class Findings:
    truths: dict[str, Truth]
    logs: dict[int, DaemonLog]  # lifetime → its daemon's log
    metas: dict[Path, dict]

    @property
    def events(self) -> dict[int, list[dict]]:
        """Lifetime → the events of its log."""
        return {index: log.events for index, log in self.logs.items()}


def gather(record: Record) -> Findings:
    truths = {}
    for slot in record.slots:
        path = record.out / f"truth-{slot.system_id}.csv"
        if path.exists():
            truths[slot.name] = Truth.read(path)
    metas = {}
    for meta in sorted((record.out / "flights").glob("*/meta.json")):
        with contextlib.suppress(OSError, ValueError):
            metas[meta.parent] = json.loads(meta.read_text())
    return Findings(truths, {life.index: daemon_log(life) for life in record.lifetimes}, metas)


SERVICE_ERRORS = ("loop_crashed", "request_crashed", "task_failed", "worker_given_up")


# An excursion that begins while no daemon runs (killed, and until the restarted one
# hears the vehicle) or this soon after is the autopilot failsafe's, not the daemon's:
# counted apart (``failsafe_excursions``), never hidden.
UNFLOWN_GRACE_S = 5.0


def excursions(record: Record, truth: Truth, name: str) -> list[tuple[float, float, bool]]:
    """(start, farthest |north|/|east| or height, whether no daemon flew it then) of each
    stretch outside the fence or above the ceiling."""
    low, high = np.array(GEOFENCE_MIN_NED_M), np.array(GEOFENCE_MAX_NED_M)
    bad = ((truth.p < low) | (truth.p > high)).any(axis=1) | (-truth.p[:, 2] > CEILING_M)
    starts = np.flatnonzero(bad & ~np.concatenate([[False], bad[:-1]]))
    out = []
    for i in starts:
        end = i + int(np.argmax(~bad[i:])) if (~bad[i:]).any() else bad.size
        far = float(np.abs(truth.p[i:end]).max())
        t = float(truth.t[i])
        unflown = any(a <= t <= b + UNFLOWN_GRACE_S for a, b in record.unflown.get(name, []))
        out.append((t, far, unflown))
    return out


def check_fence(record: Record, found: Findings) -> list[str]:
    return [
        f"{name}: outside the fence (or above the ceiling) at {t:.2f} s, {far:.2f} m at most"
        for name, truth in found.truths.items()
        for t, far, unflown in excursions(record, truth, name)
        if not unflown
    ]


def check_touchdowns(record: Record, found: Findings) -> list[str]:
    return [
        f"{name}: hit the ground at {speed:.2f} m/s at {t:.2f} s (limit {CRASH_TOUCHDOWN_M_S})"
        for name, truth in found.truths.items()
        for t, speed in truth.touchdowns()
        if speed > CRASH_TOUCHDOWN_M_S
    ]


def check_tilt(record: Record, found: Findings) -> list[str]:
    out = []
    for name, truth in found.truths.items():
        worst = int(np.argmax(truth.tilt_rad)) if truth.t.size else 0
        if truth.t.size and math.degrees(truth.tilt_rad[worst]) > CRASH_TILT_DEG:
            out.append(
                f"{name}: tilted {math.degrees(truth.tilt_rad[worst]):.0f}° at "
                f"{truth.t[worst]:.2f} s (limit {CRASH_TILT_DEG:g}°)"
            )
    return out


def check_flyaway(record: Record, found: Findings) -> list[str]:
    out = []
    for name, truth in found.truths.items():
        speed = np.linalg.norm(truth.v[:, :2], axis=1)
        if speed.size and speed.max() > FLYAWAY_SPEED_M_S:
            i = int(np.argmax(speed))
            out.append(f"{name}: {speed[i]:.1f} m/s horizontally at {truth.t[i]:.2f} s")
    return out


def check_end_state(record: Record, found: Findings) -> list[str]:
    out = [] if record.wind_down_ok else ["the fleet was not down and disarmed 240 s after the end"]
    for slot in record.slots:
        truth = found.truths.get(slot.name)
        if truth is None or not truth.t.size:
            out.append(f"{slot.name}: no truth")
        elif truth.armed[-1] or truth.p[-1, 2] < -0.01:
            out.append(f"{slot.name}: ended armed or in the air ({truth.p[-1].round(2)})")
    for vehicle in record.final_status:
        if vehicle.get("phase") != "idle" or vehicle.get("armed"):
            out.append(f"{vehicle['name']}: the daemon ended with it {vehicle.get('phase')}")
    last = record.lifetimes[-1] if record.lifetimes else None
    if last is not None and last.returncode != 0:
        out.append(f"the last daemon exited {last.returncode} on SIGTERM")
    return out


def check_endings(record: Record, found: Findings) -> list[str]:
    """Every flight ends in a defined state with its reason; a flight cut by a SIGKILL
    is the restarted daemon's orphan to find; no error of the service's own."""
    out = []
    endings = {str(e) for e in Ending}
    for index, events in found.events.items():
        for e in events:
            if e.get("event") == "flight_ended":
                if e.get("ending") not in endings or not e.get("reason"):
                    out.append(f"daemon {index}: {e.get('vehicle')} ended without a reason: {e}")
                elif e.get("ending") == "FAILED":
                    out.append(f"daemon {index}: {e['vehicle']} FAILED: {e['reason']}")
            elif e.get("event") in SERVICE_ERRORS:
                out.append(f"daemon {index}: {e['event']}: {e}")
    cut_by: dict[Path, int] = {}
    for life in record.lifetimes:
        killed = life.how == "sigkill" or any(
            e.get("event") == "worker_died" for e in found.events[life.index]
        )
        for e in found.events[life.index]:
            if e.get("event") == "flight_log" and killed:
                cut_by[Path(e["directory"])] = life.index
    for directory, meta in found.metas.items():
        if meta.get("ending") and meta.get("reason"):
            continue
        if directory not in cut_by:
            out.append(f"{directory.name}: no ending in meta.json, and no kill cut it")
            continue
        # the next daemon (or worker) found the vehicle and its rules took it over
        vehicle = meta.get("vehicle")
        later = [
            e
            for life in record.lifetimes
            if life.index >= cut_by[directory]
            for e in found.events[life.index]
            if e.get("vehicle") == vehicle and e.get("event") == "vehicle_found"
        ]
        if not later:
            out.append(f"{directory.name}: cut by a kill, never found again")
    return out


def check_not_fought(record: Record, found: Findings) -> list[str]:
    """No setpoint to a vehicle that is not ours (released to the pilot, or found
    armed), between two looks at it; a PX4 vehicle handed back to OFFBOARD seconds after
    a take-over finds no stream (the emulator refuses OFFBOARD without one)."""
    out = []
    previous: dict[tuple[int, str], dict] = {}
    for t, life, vehicle in record.statuses:
        key = (life, vehicle["name"])
        before = previous.get(key)
        previous[key] = vehicle | {"t": t}
        if before is None:
            continue
        not_ours = {"released", "foreign"}
        if before["phase"] in not_ours and vehicle["phase"] in not_ours:
            sent = vehicle["setpoints_sent"] - before["setpoints_sent"]
            if sent > 0:
                out.append(
                    f"{vehicle['name']}: {sent} setpoints sent while {vehicle['phase']} "
                    f"({before['t']:.1f}-{t:.1f} s)"
                )
    for step in record.pilot:
        slot = next(s for s in record.slots if s.name == step["vehicle"])
        truth = found.truths.get(slot.name)
        if step["manoeuvre"] != "hand_back" or step["mode"] != "ours" or slot.flavour != "px4":
            continue
        if truth is None:
            continue
        i = int(np.searchsorted(truth.t, step["t"]))
        if i == 0 or truth.mode[i - 1] != MODE_NAMES["px4"]["hold"]:
            continue  # the take-over had not happened (lost) or was over: nothing to see
        after = slice(i, None)
        disarmed = np.flatnonzero(~truth.armed[after])
        end = i + (disarmed[0] if disarmed.size else truth.t.size - i)
        if (truth.mode[i:end] == "OFFBOARD").any():
            out.append(
                f"{slot.name}: OFFBOARD again after the pilot's hand-back at {step['t']:.1f} s"
            )
    return out


def _series(life: Lifetime) -> dict[int, list[tuple[float, dict]]]:
    series: dict[int, list[tuple[float, dict]]] = defaultdict(list)
    for sample in life.samples:
        for pid, figures in sample["pids"].items():
            series[pid].append((sample["t"], figures))
    return series


def warm_up_s(record: Record) -> float:
    return min(60.0, 0.2 * record.plan.duration_s)


def memory_figures(record: Record) -> list[dict]:
    """Per daemon process and lifetime, after its warm-up: RSS growth, fd counts."""
    rows = []
    for life in record.lifetimes:
        main = life.process.pid
        for pid, samples in _series(life).items():
            start = samples[0][0] + warm_up_s(record)
            after = [(t, f) for t, f in samples if t >= start]
            if len(after) < 4:
                continue
            rss = np.array([f["rss_kb"] for _, f in after]) / 1024.0
            base = np.array([f["fds"] - f["log_fds"] for _, f in after])
            k = max(1, min(5, len(after) // 4))
            rows.append(
                {
                    "life": life.index,
                    "pid": pid,
                    "role": "main" if pid == main else "child",
                    "span_s": after[-1][0] - after[0][0],
                    "rss_mb": float(rss[:k].mean()),
                    "growth_mb": float(rss[-k:].mean() - rss[:k].mean()),
                    "fds_min": int(base.min()),
                    "fds_max": int(base.max()),
                    "fds_median": int(np.median(base)),
                    # the last quarter against the first: a leak grows, a worker's restart
                    # or one of our control connections open at the sample is a moment
                    "fds_growth": int(
                        np.median(base[-max(1, len(base) // 4) :])
                        - np.median(base[: max(1, len(base) // 4)])
                    ),
                }
            )
    return rows


def check_memory(record: Record, found: Findings) -> list[str]:
    return [
        f"daemon {r['life']} pid {r['pid']} ({r['role']}): RSS grew {r['growth_mb']:.1f} MB "
        f"over {r['span_s']:.0f} s after warm-up (limit {RSS_GROWTH_MB:g})"
        for r in memory_figures(record)
        if r["growth_mb"] > RSS_GROWTH_MB
    ]


def check_descriptors(record: Record, found: Findings) -> list[str]:
    out = []
    rows = memory_figures(record)
    for r in rows:
        if r["fds_growth"] > FD_SLACK:
            out.append(
                f"daemon {r['life']} pid {r['pid']} ({r['role']}): descriptors (flight logs "
                f"apart) grew by {r['fds_growth']} ({r['fds_min']}..{r['fds_max']})"
            )
    mains = {r["life"]: r["fds_median"] for r in rows if r["role"] == "main"}
    if mains and max(mains.values()) - min(mains.values()) > FD_SLACK:
        out.append(f"the daemon's descriptors differ between lifetimes: {mains}")
    return out


def check_hostile(record: Record, found: Findings) -> list[str]:
    """Nothing of the daemon's or the vehicles' goes to an attacker's address, and no
    nonsense on the control socket is accepted."""
    out = []
    if record.hostile.get("answered_to_attacker"):
        out.append(f"{record.hostile['answered_to_attacker']} datagrams came back to the attacker")
    if record.hostile.get("socket_accepted"):
        out.append(f"{record.hostile['socket_accepted']} hostile control requests accepted")
    return out


def check_logs(record: Record, found: Findings) -> list[str]:
    """Every line of each daemon's log is one JSON object: a line that is not was lost to
    every reader of the log. While the daemon's processes wrote an event and its newline
    in two writes, two events shared a line now and then (42 lines in 114 logs of this
    soak), and the checks here missed those events."""
    out = []
    for index, log in found.logs.items():
        if log.broken:
            out.append(
                f"daemon {index}: {len(log.broken)} of {log.lines} log lines not JSON, "
                f"the first: {log.broken[0][:160]!r}"
            )
    return out


CHECKS = {
    "fence": check_fence,
    "touchdown": check_touchdowns,
    "tilt": check_tilt,
    "flyaway": check_flyaway,
    "end_state": check_end_state,
    "endings": check_endings,
    "not_fought": check_not_fought,
    "memory": check_memory,
    "descriptors": check_descriptors,
    "hostile": check_hostile,
    "logs": check_logs,
}
# the checks whose violation is an unsafe outcome for a vehicle (the others: the service's)
UNSAFE = ("fence", "touchdown", "tilt", "flyaway", "end_state")


def figures(record: Record, found: Findings, violations: dict[str, list[str]]) -> dict:
    endings = Counter(
        e["ending"]
        for events in found.events.values()
        for e in events
        if e.get("event") == "flight_ended"
    )
    cut = sum(1 for m in found.metas.values() if not m.get("ending"))
    requests = Counter(
        f"{r['command']} {'ok' if r.get('ok') else 'refused'}" for r in record.requests
    )
    switches = Counter()
    for truth in found.truths.values():
        changed = np.flatnonzero(truth.mode[1:] != truth.mode[:-1]) + 1
        for i in changed:
            if truth.mode[i - 1] in OUR_MODES and truth.armed[i]:
                switches[f"{truth.mode[i - 1]} -> {truth.mode[i]}"] += 1
    touchdowns = [s for truth in found.truths.values() for _, s in truth.touchdowns()]
    memory = memory_figures(record)
    sim_s = min((truth.t[-1] for truth in found.truths.values() if truth.t.size), default=0.0)
    emulators = record.emulator_summaries
    return {
        "seed": record.plan.seed,
        "simulated_s": round(float(sim_s), 1),
        "wall_s": round(record.wall_s, 1),
        "flights": sum(endings.values()) + cut,
        "endings": dict(endings) | ({"cut by a kill": cut} if cut else {}),
        "requests": dict(requests),
        "faults": dict(record.plan.fault_counts),
        "link": {
            flavour: {
                d: {k: v for k, v in s.get(d, {}).items() if k != "offered" and v}
                for d in ("uplink", "downlink")
            }
            for flavour, s in emulators.items()
        },
        "hostile_datagrams": dict(record.hostile),
        "hostile_total": sum(v for k, v in record.hostile.items() if k in ATTACKS),
        "emulator_malformed": sum(
            s.get("counters", {}).get("malformed", 0) for s in emulators.values()
        ),
        "manoeuvres": dict(record.manoeuvres),
        "pilot_commands": len(record.pilot),
        "mode_switches_in_flight": dict(switches),
        "daemon_sigkills": sum(1 for life in record.lifetimes if life.how == "sigkill"),
        "worker_sigkills": record.disruptions.get("worker_sigkill", 0),
        "daemon_lifetimes": len(record.lifetimes),
        "touchdown_max_m_s": round(max(touchdowns, default=0.0), 3),
        "failsafe_excursions": [
            f"{name} at {t:.0f} s: {far:.1f} m"
            for name, truth in found.truths.items()
            for t, far, unflown in excursions(record, truth, name)
            if unflown
        ],
        # how much of the fence's margin around the missions' box was used
        "farthest_m": round(
            max(
                (float(np.abs(t.p[:, :2]).max()) for t in found.truths.values() if t.t.size),
                default=0.0,
            ),
            2,
        ),
        "tilt_max_deg": round(
            max(
                (math.degrees(t.tilt_rad.max()) for t in found.truths.values() if t.t.size),
                default=0.0,
            ),
            1,
        ),
        "rss_growth_max_mb": round(max((r["growth_mb"] for r in memory), default=0.0), 2),
        "fds": {
            f"{r['life']}/{r['role']}/{r['pid']}": (r["fds_min"], r["fds_max"]) for r in memory
        },
        "unsafe_outcomes": sum(len(violations[name]) for name in UNSAFE),
        "violations": sum(len(v) for v in violations.values()),
        "notes": record.notes,
    }


# --- what an unsafe moment looked like --------------------------------------------------

MOMENT_BEFORE_S = 3.0  # of the truth and of the daemon's control.csv before the moment
MOMENT_EVERY_S = 0.1


def unsafe_moments(found: Findings) -> list[tuple[str, float, str]]:
    """(vehicle, simulated time, what) of each crash-like moment in the truth: a hard
    touchdown, a tilt past the limit, a fly-away."""
    out = []
    for name, truth in found.truths.items():
        out += [
            (name, t, f"touchdown {v:.2f} m/s")
            for t, v in truth.touchdowns()
            if v > CRASH_TOUCHDOWN_M_S
        ]
        tilted = np.flatnonzero(np.degrees(truth.tilt_rad) > CRASH_TILT_DEG)
        if tilted.size:
            out.append((name, float(truth.t[tilted[0]]), "tilt"))
        fast = np.flatnonzero(np.linalg.norm(truth.v[:, :2], axis=1) > FLYAWAY_SPEED_M_S)
        if fast.size:
            out.append((name, float(truth.t[fast[0]]), "fly-away"))
    return out


def _rows_between(path: Path, column: str, low: float, high: float) -> list[dict]:
    """The CSV rows whose ``column`` is in [low, high], one every MOMENT_EVERY_S, and the
    two rows either side of each change of its ``phase``, ``mode`` or ``armed`` column."""
    out, shown, before, last = [], -math.inf, None, None
    with contextlib.suppress(OSError), path.open(newline="") as handle:
        for row in csv.DictReader(handle):
            try:
                t = float(row[column])
            except (KeyError, TypeError, ValueError):
                continue
            what = (row.get("phase"), row.get("mode"), row.get("armed"))
            changed = before is not None and what != before
            if low <= t <= high and (t - shown >= MOMENT_EVERY_S - 1e-6 or changed):
                if changed and last is not None and (not out or out[-1] is not last):
                    out.append(last)
                out.append(row)
                shown = t
            before, last = what, row
    return out


def _last_time_before(path: Path, column: str, t: float) -> float | None:
    """The last ``column`` of the CSV's rows that is at most ``t`` (None: no such row)."""
    last = None
    with contextlib.suppress(OSError), path.open(newline="") as handle:
        for row in csv.DictReader(handle):
            with contextlib.suppress(KeyError, TypeError, ValueError):
                if (value := float(row[column])) <= t:
                    last = value
    return last


def explain(record: Record, found: Findings) -> str:
    """For each unsafe moment: the vehicle's truth and what the daemon's flight log
    (control.csv, on the vehicle's clock) had it doing in the seconds before — so that a
    failure seen once (a CI run) says its cause."""
    blocks = []
    truth_columns = ("time_s", "down_m", "vd_m_s", "cmd_thrust", "armed", "mode")
    control_columns = (
        "vehicle_time_s",
        "phase",
        "fresh",
        "meas_d",
        "td_d",
        "eso_d",
        "eso_vd",
        "cmd_thrust",
    )
    for name, t, what in unsafe_moments(found):
        low, high = t - MOMENT_BEFORE_S, t + 0.2
        slot = next(s for s in record.slots if s.name == name)
        lines = [
            f"{name} ({slot.flavour}, system id {slot.system_id}): {what} at {t:.2f} s",
            "  truth: " + " ".join(truth_columns),
        ]
        truth_path = record.out / f"truth-{slot.system_id}.csv"
        for row in _rows_between(truth_path, "time_s", low, high):
            lines.append("    " + " ".join(str(row.get(c, "")) for c in truth_columns))
        shown = False
        before: tuple[float, Path] | None = None  # the last flight that ended before ``low``
        for control in sorted((record.out / "flights").glob(f"{name}-*/control.csv")):
            rows = _rows_between(control, "vehicle_time_s", low, high)
            if rows:
                shown = True
                lines.append(f"  daemon, {control.parent.name}: " + " ".join(control_columns))
                lines += [
                    "    " + " ".join(str(r.get(c, "")) for c in control_columns) for r in rows
                ]
                continue
            ended_s = _last_time_before(control, "vehicle_time_s", t)
            if ended_s is not None and (before is None or ended_s > before[0]):
                before = (ended_s, control.parent)
        if not shown and before is not None:  # released before the moment: how it ended
            meta = found.metas.get(before[1], {})
            how = (
                f"{meta['ending']} ({meta.get('reason', '')})"
                if meta.get("ending")
                else "no ending in its meta.json (its daemon was killed first)"
            )
            lines.append(
                f"  daemon: its last flight before, {before[1].name}, ended at "
                f"{before[0]:.2f} s: {how}"
            )
        blocks.append("\n".join(lines))
    return "\n\n".join(blocks)


def judge(record: Record) -> tuple[dict, dict[str, list[str]]]:
    found = gather(record)
    violations = {name: check(record, found) for name, check in CHECKS.items()}
    return figures(record, found, violations), violations


def table(result: dict) -> str:
    lines = []
    for key, value in result.items():
        if isinstance(value, dict):
            text = ", ".join(f"{k} {v}" for k, v in value.items()) or "-"
        elif isinstance(value, list):
            text = "; ".join(str(v) for v in value) or "-"
        else:
            text = str(value)
        lines.append(f"{key:<24} {text}")
    return "\n".join(lines)


def run_soak(
    seed: int,
    minutes: float,
    out: Path,
    speed: float | None = None,
    max_wall_s: float = 3600.0,
    known_hazards: bool = False,
) -> tuple[dict, dict[str, list[str]]]:
    # absolute, as a process's open files (/proc/PID/fd) are named: relative (the
    # docstring's `--out soak-out`), the workers' open flight logs were counted as their
    # own descriptors (13..17 where they hold 13; "grew by 2-3" in seeds 1 and 2)
    out = out.resolve()
    plan = make_plan(seed, minutes * 60.0)
    record = Soak(plan, out, speed, max_wall_s, known_hazards).run()
    result, violations = judge(record)
    (out / "result.json").write_text(
        json.dumps({"figures": result, "violations": violations}, indent=2, default=str) + "\n"
    )
    moments = explain(record, gather(record))
    if moments:
        (out / "moments.txt").write_text(moments + "\n")
    return result, violations


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--minutes", type=float, default=30.0, help="simulated minutes")
    parser.add_argument("--out", type=Path, default=Path("soak-out"))
    parser.add_argument(
        "--speed",
        type=float,
        default=None,
        help="the emulators' ceiling, × real time (default: none — lockstep as fast as the "
        "daemon answers, real time while nobody flies: a daemon's restart takes the "
        "vehicles' real seconds, as it would)",
    )
    parser.add_argument("--max-wall", type=float, default=3600.0, help="wall seconds at most")
    parser.add_argument(
        "--known-hazards",
        action="store_true",
        help="also fly the manoeuvres whose unsafe outcome is known and not fixed (blip)",
    )
    args = parser.parse_args(argv)
    # a SIGTERM (a CI timeout, `kill`) unwinds as Ctrl-C does: Soak.run's finally stops
    # the daemon and the emulators, which were left running, flying on, without it
    signal.signal(signal.SIGTERM, lambda number, frame: sys.exit(128 + number))
    result, violations = run_soak(
        args.seed, args.minutes, args.out, args.speed, args.max_wall, args.known_hazards
    )
    print(table(result))
    if (args.out / "moments.txt").exists():
        print((args.out / "moments.txt").read_text())
    bad = [(name, v) for name, found in violations.items() for v in found]
    for name, v in bad:
        print(f"VIOLATION {name}: {v}")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
