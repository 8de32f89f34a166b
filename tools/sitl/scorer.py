"""The harness's own view of a flight: a second MAVLink link to the SITL, and the figures.

Two halves, kept apart so that the scoring can be tested on a recorded run without
firmware (tests/test_sitl_scoring.py):

- Pure functions (top): figures from the CSVs the recorder wrote — the firmware's own
  LOCAL_POSITION_NED, ATTITUDE, HEARTBEAT and STATUSTEXT. Moves are scored with
  ``madrc_offboard.flight_report.score_move`` so that the figures mean what the project's
  own ``report`` means (2 cm settling band counted from when the vehicle has moved 1 cm,
  SSE = mean error over the last second, overshoot along the move, cross-track = largest
  distance from the straight line).
- ``Recorder`` (bottom): the link. System id 254, component 190, a GCS HEARTBEAT at 1 Hz,
  asks for its own streams (MAV_CMD_SET_MESSAGE_INTERVAL is per link on ArduPilot), and
  writes every sample with its arrival time (s since the run began, monotonic) and the
  vehicle's time_boot_ms.
"""

from __future__ import annotations

import csv
import os
import threading
import time
from pathlib import Path
from typing import ClassVar

import numpy as np

from madrc_offboard.flight_report import score_move

HOVER_BAND_M = 0.05  # "hover reached": within 5 cm of the take-off target and staying
CLIMB_START_M = 0.05  # the climb has started once the vehicle is this far above the ground
MOVED_M = 0.01  # a horizontal move has started once the vehicle is this far from the hover
STILL_M = 0.02  # touchdown: the height changes less than this over STILL_S …
STILL_S = 0.5  # … on the ground (below GROUND_M)
GROUND_M = 0.15
AIRBORNE_M = 0.3  # above this the vehicle is flying (for the landing's search)

POSITION_FIELDS = ("arrival_s", "time_boot_ms", "x", "y", "z", "vx", "vy", "vz")
ATTITUDE_FIELDS = ("arrival_s", "time_boot_ms", "roll", "pitch", "yaw")
HEARTBEAT_FIELDS = ("arrival_s", "custom_mode", "base_mode", "system_status", "armed")
STATUSTEXT_FIELDS = ("arrival_s", "severity", "text")
ACK_FIELDS = ("arrival_s", "command", "result", "target_system", "target_component")
RECORDINGS = ("position", "attitude", "heartbeat", "statustext", "acks")


# ---- pure scoring ---------------------------------------------------------------------


def load_csv(path: Path) -> dict[str, np.ndarray]:
    """A recorder CSV as columns (floats where they parse; ``text`` stays strings)."""
    with Path(path).open(newline="") as handle:
        rows = list(csv.DictReader(handle))
    if not rows:
        with Path(path).open(newline="") as handle:
            names = next(csv.reader(handle), [])
        return {name: np.array([]) for name in names}
    columns = {}
    for name in rows[0]:
        values = [r[name] for r in rows]
        try:
            columns[name] = np.array([float(v) for v in values])
        except ValueError:
            columns[name] = np.array(values, dtype=object)
    return columns


def positions(data: dict) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(vehicle time s, arrival s, NED positions (n, 3)) of a position recording."""
    time_s = data["time_boot_ms"] / 1000.0
    return time_s, data["arrival_s"], np.stack([data["x"], data["y"], data["z"]], axis=1)


def first_armed_s(heartbeat: dict) -> float | None:
    """Arrival time of the first armed HEARTBEAT, or None."""
    armed = np.nonzero(heartbeat["armed"] > 0)[0]
    return float(heartbeat["arrival_s"][armed[0]]) if armed.size else None


def ground_ned_m(arrival_s: np.ndarray, ned_m: np.ndarray, armed_s: float) -> np.ndarray:
    """Where the vehicle stood (local NED): the median over the 2 s before arming (the
    estimator's start-up transient is over by then), else the first sample."""
    before = (arrival_s <= armed_s) & (arrival_s >= armed_s - 2.0)
    if not before.any():
        before = np.arange(len(arrival_s)) == 0
    return np.median(ned_m[before], axis=0)


def climb_start(time_s: np.ndarray, height_m: np.ndarray) -> int | None:
    """Index of the first sample above CLIMB_START_M, or None (it never left the ground)."""
    up = np.nonzero(height_m > CLIMB_START_M)[0]
    return int(up[0]) if up.size else None


def move_start(
    time_s: np.ndarray, ned_m: np.ndarray, start_ned_m: np.ndarray, goal_ned_m, after: int
) -> int | None:
    """Index where the mission's move towards ``goal_ned_m`` began: the last sample after
    ``after`` within MOVED_M (along the travel) of the hover before the vehicle was
    half-way; the hover is the median over the samples more than 1.5 s before half-way
    (the take-off drifts the vehicle from where it stood). None if never half-way."""
    travel = np.asarray(goal_ned_m, dtype=float)[:2] - start_ned_m[:2]
    length = float(np.linalg.norm(travel))
    progress = (ned_m[after:, :2] - start_ned_m[:2]) @ (travel / max(length, 1e-9))
    half = np.nonzero(progress > 0.5 * length)[0]
    if not half.size:
        return None
    hovering = time_s[after : after + half[0]] < time_s[after + half[0]] - 1.5
    hover = float(np.median(progress[: half[0]][hovering])) if hovering.any() else progress[0]
    still = np.nonzero(progress[: half[0]] <= hover + MOVED_M)[0]
    return after + (int(still[-1]) if still.size else 0)


def score_takeoff(
    time_s: np.ndarray, height_m: np.ndarray, target_m: float, until: int | None = None
) -> dict:
    """Take-off to ``target_m`` above the ground: overshoot (cm above the target, ≥ 0) and
    the time from the climb start to "hover reached" (within HOVER_BAND_M and staying
    until sample ``until``, default: the end). None-valued when it never happened."""
    start = climb_start(time_s, height_m)
    if start is None:
        return {"overshoot_cm": None, "hover_reached_s": None, "peak_m": None}
    end = len(time_s) if until is None else until
    window = slice(start, end)
    heights = height_m[window]
    outside = np.nonzero(np.abs(heights - target_m) > HOVER_BAND_M)[0]
    reached = None
    if outside.size == 0:
        reached = 0.0
    elif outside[-1] < len(heights) - 1:
        reached = float(time_s[start + outside[-1] + 1] - time_s[start])
    return {
        "overshoot_cm": round(100 * max(0.0, float(heights.max()) - target_m), 1),
        "hover_reached_s": None if reached is None else round(reached, 2),
        "peak_m": round(float(heights.max()), 3),
    }


def touchdown(time_s: np.ndarray, height_m: np.ndarray) -> int | None:
    """Index of the touchdown of the last landing: after the last sample above
    AIRBORNE_M, the first sample below GROUND_M from which the height changes less than
    STILL_M over STILL_S (the vehicle stopped descending on the ground)."""
    above = np.nonzero(height_m > AIRBORNE_M)[0]
    if not above.size:
        return None
    for i in range(int(above[-1]) + 1, len(time_s)):
        if height_m[i] > GROUND_M:
            continue
        ahead = (time_s >= time_s[i]) & (time_s <= time_s[i] + STILL_S)
        if time_s[-1] < time_s[i] + STILL_S:
            return None
        if np.ptp(height_m[ahead]) < STILL_M:
            return i
    return None


def armed_changes(heartbeat: dict) -> list[tuple[float, bool]]:
    """(arrival s, armed) at each change of the armed flag, the first heartbeat included."""
    changes, last = [], None
    for t, armed in zip(heartbeat["arrival_s"], heartbeat["armed"], strict=True):
        if bool(armed) != last:
            changes.append((float(t), bool(armed)))
            last = bool(armed)
    return changes


def first_disarm_after(heartbeat: dict, after_s: float) -> float | None:
    """Arrival time of the first disarmed HEARTBEAT at or after ``after_s`` following an
    armed one, or None."""
    was_armed = False
    for t, armed in zip(heartbeat["arrival_s"], heartbeat["armed"], strict=True):
        if armed:
            was_armed = True
        elif was_armed and t >= after_s:
            return float(t)
    return None


# the autopilot's own land detector, in its words (PX4's commander)
LAND_DETECTED_TEXTS = ("landing detected",)


def land_detected_after(statustext: dict, after_s: float) -> float | None:
    """Arrival (s) of the first STATUSTEXT after ``after_s`` in which the autopilot says
    its land detector found the ground (LAND_DETECTED_TEXTS), or None. Where the
    autopilot's height estimate has drifted, its position stream shows no touchdown
    though the vehicle is down: PX4 SIH's stale scenario disarmed "by landing" with its
    estimate still 0.77 m above the ground it took off from."""
    for t, text in zip(statustext.get("arrival_s", []), statustext.get("text", []), strict=True):
        if float(t) > after_s and any(w in str(text).lower() for w in LAND_DETECTED_TEXTS):
            return float(t)
    return None


def refused_disarms(statustext: dict, acks: dict | None = None) -> dict:
    """STATUSTEXTs that refuse a disarm ("Disarm…denied", "…not landed"), and the
    COMMAND_ACKs of MAV_CMD_COMPONENT_ARM_DISARM (400) refused that this link saw."""
    texts = [
        str(text)
        for text in statustext.get("text", [])
        if "disarm" in str(text).lower()
        and any(word in str(text).lower() for word in ("denied", "not landed", "refused"))
    ]
    ack_refusals = 0
    if acks is not None and len(acks.get("command", [])):
        refused = (acks["command"] == 400) & (acks["result"] != 0)
        ack_refusals = int(np.sum(refused))
    return {"statustext": len(texts), "texts": sorted(set(texts)), "acks_seen": ack_refusals}


def heading_error_deg(yaw_rad: np.ndarray, target_deg: float) -> float:
    """Mean absolute heading error (deg, wrapped to ±180) of ``yaw_rad`` from ``target_deg``."""
    error = np.degrees(yaw_rad) - target_deg
    wrapped = (error + 180.0) % 360.0 - 180.0
    return round(float(np.mean(np.abs(wrapped))), 2)


def score_flight(
    position: dict,
    heartbeat: dict,
    target_m: float,
    goal_ned_m: tuple[float, float, float] | None = None,
    move_s: float = 0.0,
) -> dict:
    """A take-off to ``target_m``, an optional move to ``goal_ned_m`` (absolute local
    NED, as a mission gives it) taking ``move_s`` of the mission (the ramp and the hold
    after it), and a landing: the take-off's, the move's and the touchdown's figures.
    Everything is searched from the first arming on."""
    armed_s = first_armed_s(heartbeat)
    if armed_s is None:
        return {"takeoff": score_takeoff(np.zeros(1), np.zeros(1), target_m)}
    time_all, arrival_all, ned_all = positions(position)
    stand = ground_ned_m(arrival_all, ned_all, armed_s)
    ground = float(stand[2])
    flight = arrival_all >= armed_s
    time_s, arrival_s, ned = time_all[flight], arrival_all[flight], ned_all[flight]
    height = ground - ned[:, 2]
    figures: dict = {"ground_down_m": round(ground, 3), "armed_arrival_s": round(armed_s, 2)}
    start = climb_start(time_s, height)
    move = None
    if start is not None and goal_ned_m is not None:
        # from the first time it comes near the target; the move's reference starts
        # where the take-off put it, above where it stood
        near = np.nonzero(height[start:] > target_m - 3 * HOVER_BAND_M)[0]
        if near.size:
            move = move_start(time_s, ned, stand, goal_ned_m, start + int(near[0]))
    figures["takeoff"] = score_takeoff(time_s, height, target_m, move)
    if move is not None:
        # from shortly before the move (the hover it left) to the end of the hold after it
        before = int(np.searchsorted(time_s, time_s[move] - 0.2))
        end = int(np.searchsorted(time_s, time_s[move] + move_s))
        window = slice(before, end)
        figures["move"] = score_move(
            time_s[window], ned[window], ned[before], np.asarray(goal_ned_m, dtype=float)
        )
        figures["move_end_arrival_s"] = round(float(arrival_s[end - 1]), 2)
    down = touchdown(time_s, height)
    figures["touchdown_arrival_s"] = None if down is None else round(float(arrival_s[down]), 2)
    return figures


def drift_after(position: dict, at_s: float, duration_s: float) -> dict:
    """How far the vehicle went in the ``duration_s`` after arrival time ``at_s`` (a
    stale hold): the largest horizontal distance and height change from where it was."""
    t = position["arrival_s"]
    window = (t >= at_s) & (t <= at_s + duration_s)
    if not window.any():
        return {"horizontal_cm": None, "vertical_cm": None}
    ned = np.stack([position["x"], position["y"], position["z"]], axis=1)[window]
    horizontal = np.linalg.norm(ned[:, :2] - ned[0, :2], axis=1)
    return {
        "horizontal_cm": round(100 * float(horizontal.max()), 1),
        "vertical_cm": round(100 * float(np.abs(ned[:, 2] - ned[0, 2]).max()), 1),
    }


def mode_held_s(heartbeat: dict, custom_mode: int, at_s: float) -> float:
    """From the first HEARTBEAT at or after ``at_s`` showing ``custom_mode``, how long the
    vehicle stayed in it (to the first HEARTBEAT in another mode, else the last one)."""
    t, modes = heartbeat["arrival_s"], heartbeat["custom_mode"]
    start = np.nonzero((t >= at_s) & (modes == custom_mode))[0]
    if not start.size:
        return 0.0
    first = int(start[0])
    other = np.nonzero(modes[first:] != custom_mode)[0]
    end = t[first + int(other[0])] if other.size else t[-1]
    return round(float(end - t[first]), 2)


def first_mode_change_after(heartbeat: dict, after_s: float) -> tuple[float, int] | None:
    """(arrival time, custom_mode) of the first HEARTBEAT after ``after_s`` in another
    mode than the last one before it, or None."""
    t, modes = heartbeat["arrival_s"], heartbeat["custom_mode"]
    before = modes[t <= after_s]
    if not before.size:
        return None
    for arrival, mode in zip(t, modes, strict=True):
        if arrival > after_s and mode != before[-1]:
            return float(arrival), int(mode)
    return None


# ---- the link -------------------------------------------------------------------------


class Recorder:
    """The harness's MAVLink link: records, asks for streams, sends GCS commands."""

    SYSTEM_ID = 254
    COMPONENT_ID = 190
    STREAMS_HZ: ClassVar[dict[int, float]] = {
        32: 50.0,
        30: 50.0,
        245: 2.0,
    }  # LOCAL_POSITION_NED, ATTITUDE, EXT_SYS_STATE

    def __init__(self, url: str, directory: Path, t0: float) -> None:
        os.environ["MAVLINK20"] = "1"
        from pymavlink import mavutil

        self.mavutil = mavutil
        self.directory, self.t0 = Path(directory), t0
        self.connection = self._connect(url)
        self.mav = self.connection.mav
        self.lock = threading.Lock()
        self.stopping = threading.Event()
        self.heartbeat = None  # the autopilot's last HEARTBEAT
        self.heard = threading.Event()
        self.position_heard = threading.Event()
        self.position = None  # the last LOCAL_POSITION_NED
        self.ground_down_m = None
        self.params: dict[str, float] = {}
        self.target = (1, 1)
        self.files, self.writers = {}, {}
        for name, fields in (
            ("position", POSITION_FIELDS),
            ("attitude", ATTITUDE_FIELDS),
            ("heartbeat", HEARTBEAT_FIELDS),
            ("statustext", STATUSTEXT_FIELDS),
            ("acks", ACK_FIELDS),
        ):
            handle = (self.directory / f"{name}.csv").open("w", newline="")
            self.files[name] = handle
            self.writers[name] = csv.writer(handle)
            self.writers[name].writerow(fields)
        self.thread = threading.Thread(target=self._run, name="scorer", daemon=True)
        self.thread.start()

    def _connect(self, url: str):
        deadline = time.monotonic() + 30.0
        while True:
            try:
                return self.mavutil.mavlink_connection(
                    url,
                    source_system=self.SYSTEM_ID,
                    source_component=self.COMPONENT_ID,
                    autoreconnect=True,
                )
            except OSError:
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.2)

    def now(self) -> float:
        return time.monotonic() - self.t0

    def _run(self) -> None:
        next_beat, next_ask, flushed = 0.0, 0.0, 0.0
        while not self.stopping.is_set():
            now = self.now()
            if now >= next_beat:
                self._send(
                    self.mav.heartbeat_send,
                    self.mavutil.mavlink.MAV_TYPE_GCS,
                    self.mavutil.mavlink.MAV_AUTOPILOT_INVALID,
                    0,
                    0,
                    0,
                )
                next_beat = now + 1.0
            if self.heard.is_set() and now >= next_ask:
                # until the positions come, ask again every 2 s; then every 10 s
                self.ask_streams()
                next_ask = now + (10.0 if self.position_heard.is_set() else 2.0)
            try:
                message = self.connection.recv_match(blocking=True, timeout=0.05)
            except OSError:
                time.sleep(0.05)
                continue
            if message is not None:
                self._record(message)
            if now - flushed > 1.0:
                for handle in self.files.values():
                    handle.flush()
                flushed = now

    def _send(self, method, *args) -> None:
        with self.lock:
            try:
                method(*args)
            except OSError:
                pass

    def _record(self, m) -> None:
        kind = m.get_type()
        t = f"{self.now():.4f}"
        if kind == "BAD_DATA":
            return  # PX4-only message ids PyPI pymavlink cannot decode
        source = (m.get_srcSystem(), m.get_srcComponent())
        if kind == "HEARTBEAT":
            if m.type == self.mavutil.mavlink.MAV_TYPE_GCS or m.autopilot == 8:
                return
            if not self.heard.is_set():
                self.target = source
            elif source != self.target:
                return  # another component of the vehicle (its heartbeat is not the mode's)
            self.heartbeat = m
            armed = int(bool(m.base_mode & self.mavutil.mavlink.MAV_MODE_FLAG_SAFETY_ARMED))
            row = [t, m.custom_mode, m.base_mode, m.system_status, armed]
            self.writers["heartbeat"].writerow(row)
            self.heard.set()
        elif kind == "LOCAL_POSITION_NED":
            self.position = m
            self.position_heard.set()
            self.writers["position"].writerow(
                [t, m.time_boot_ms] + [f"{v:.4f}" for v in (m.x, m.y, m.z, m.vx, m.vy, m.vz)]
            )
        elif kind == "ATTITUDE":
            self.writers["attitude"].writerow(
                [t, m.time_boot_ms] + [f"{v:.5f}" for v in (m.roll, m.pitch, m.yaw)]
            )
        elif kind == "STATUSTEXT":
            self.writers["statustext"].writerow([t, m.severity, m.text.strip()])
            self.files["statustext"].flush()
        elif kind == "COMMAND_ACK":
            row = [t, m.command, m.result, getattr(m, "target_system", 0)]
            self.writers["acks"].writerow([*row, getattr(m, "target_component", 0)])
        elif kind == "PARAM_VALUE":
            self.params[m.param_id] = m.param_value

    # ---- what the harness asks of the vehicle, on this link --------------------------

    def command(self, command: int, *params: float) -> None:
        values = [*params, 0, 0, 0, 0, 0, 0, 0][:7]
        self._send(self.mav.command_long_send, *self.target, command, 0, *values)

    def ask_streams(self) -> None:
        for message_id, rate_hz in self.STREAMS_HZ.items():
            self.command(511, message_id, 1e6 / rate_hz)

    def set_param(self, name: str, value: float, timeout_s: float = 15.0) -> bool:
        """PARAM_SET until PARAM_VALUE shows ``value``; False if it never does."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            self._send(
                self.mav.param_set_send,
                *self.target,
                name.encode(),
                float(value),
                self.mavutil.mavlink.MAV_PARAM_TYPE_REAL32,
            )
            time.sleep(1.0)
            if self.params.get(name) == value:
                return True
        return False

    def set_mode(self, custom_main: int, custom_sub: int = 0) -> None:
        """MAV_CMD_DO_SET_MODE with the custom-mode flag: PX4 main/sub, ArduPilot number."""
        self.command(176, 1, custom_main, custom_sub)

    def height_m(self) -> float | None:
        """Height above where the vehicle stood when first seen armed, or None before
        (PX4's estimate starts with a transient of up to a metre)."""
        if self.ground_down_m is None and self.position is not None and self.armed():
            self.ground_down_m = self.position.z
        if self.ground_down_m is None:
            return None
        return self.ground_down_m - self.position.z

    def armed(self) -> bool:
        return self.heartbeat is not None and bool(self.heartbeat.base_mode & 128)

    def wait(self, predicate, timeout_s: float, step_s: float = 0.05) -> bool:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if predicate():
                return True
            time.sleep(step_s)
        return bool(predicate())

    def close(self) -> None:
        self.stopping.set()
        self.thread.join(timeout=2.0)
        for handle in self.files.values():
            handle.close()
        try:
            self.connection.close()
        except OSError:
            pass


def identification_box(position: dict, heartbeat: dict) -> dict:
    """The identification flight (issue 8): how long it was armed, and how far it went
    from its hover point — the median position over its hovering span, from the first
    to the last sample within 10 cm of the flight's median height — per axis, in that span."""
    changes = armed_changes(heartbeat)
    armed = [t for t, a in changes if a]
    disarmed = [t for t, a in changes if not a and armed and t > armed[0]]
    figures: dict = {
        "armed_s": None if not armed or not disarmed else round(disarmed[-1] - armed[0], 1)
    }
    if not armed:
        return figures
    _, arrival_all, ned_all = positions(position)
    stand = ground_ned_m(arrival_all, ned_all, armed[0])
    ned = ned_all[arrival_all >= armed[0]]
    height = float(stand[2]) - ned[:, 2]
    up = height > 0.3
    if up.sum() < 50:
        return figures
    level = float(np.median(height[up]))
    near = np.nonzero(np.abs(height - level) < 0.1)[0]
    span = ned[near[0] : near[-1] + 1]
    hover = np.median(span, axis=0)
    figures.update(
        {
            "hover_height_m": round(level, 2),
            "excursion_n_e_d_m": [round(float(x), 3) for x in np.abs(span - hover).max(axis=0)],
        }
    )
    return figures
