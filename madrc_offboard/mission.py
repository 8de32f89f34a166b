"""Mission files (DESIGN.md): take-off altitude, segments flown in order, land or not.

    takeoff_altitude: 1.0
    segments:
      - hold: {duration: 3.0}
      - ramp: {to: [1.0, 0.0, -1.0], speed: 1.0}
      - step: {to: [1.0, 0.0, -1.0]}
      - sine: {axis: y, amplitude: 1.0, omega: 1.0, periods: 1}
      - waypoints: {points: [[0, 0, -1], [1, 1, -1]], speed: 0.5}
      - file: {path: ref.csv}          # columns t, x, y, z (NED); relative to the mission file
    land: true

Positions are local NED metres; any segment may carry ``yaw_deg``. A bad file is
refused whole, before take-off, with the file, the line and the reason
(``ConfigError``). ``check_mission`` then checks it against the vehicle's
geofence and ceiling from where it will start.
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .errors import ConfigError
from .schema import load_yaml_with_lines

AXES = {"x": 0, "y": 1, "z": 2}
MAX_SPEED_M_S = 20.0
MAX_EXTENT_M = 1e4


@dataclass(frozen=True)
class Hold:
    duration_s: float
    yaw_deg: float | None = None


@dataclass(frozen=True)
class Ramp:
    to_ned_m: tuple[float, float, float]
    speed_m_s: float
    yaw_deg: float | None = None


@dataclass(frozen=True)
class Step:
    to_ned_m: tuple[float, float, float]
    yaw_deg: float | None = None


@dataclass(frozen=True)
class Sine:
    axis: int
    amplitude_m: float
    omega_rad_s: float
    periods: float
    yaw_deg: float | None = None

    @property
    def duration_s(self) -> float:
        return self.periods * 2.0 * math.pi / self.omega_rad_s


@dataclass(frozen=True)
class Waypoints:
    points_ned_m: tuple[tuple[float, float, float], ...]
    speed_m_s: float
    yaw_deg: float | None = None


@dataclass(frozen=True)
class FileReference:
    """A sampled reference: times from the segment's start (s), positions NED (m)."""

    times_s: tuple[float, ...]
    points_ned_m: tuple[tuple[float, float, float], ...]
    path: str
    yaw_deg: float | None = None


Segment = Hold | Ramp | Step | Sine | Waypoints | FileReference


@dataclass(frozen=True)
class Mission:
    takeoff_altitude_m: float
    segments: tuple[Segment, ...]
    land: bool
    source: str


class _Reader:
    """Validation helpers that know the file and the line of every dotted path."""

    def __init__(self, source: str, lines: dict[str, int]) -> None:
        self.source = source
        self.lines = lines

    def fail(self, path: str, value: object, reason: str) -> ConfigError:
        line = self.lines.get(path)
        while line is None and "." in path:
            path_up = path.rsplit(".", 1)[0]
            line = self.lines.get(path_up)
            path = path_up if line is None else path
        return ConfigError(path, value, reason, f"{self.source}:{line or 1}")

    def number(
        self, data: dict, key: str, path: str, low: float, high: float, low_open: bool = True
    ) -> float:
        if key not in data:
            raise self.fail(path, None, f"{key} is required")
        value = data[key]
        where = f"{path}.{key}" if path else key
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise self.fail(where, value, "must be a number")
        if not math.isfinite(value):
            raise self.fail(where, value, "must be finite")
        if (value <= low if low_open else value < low) or value > high:
            bracket = "(" if low_open else "["
            raise self.fail(where, value, f"allowed range {bracket}{low}, {high}]")
        return float(value)

    def point(self, value: object, path: str) -> tuple[float, float, float]:
        if not isinstance(value, list) or len(value) != 3:
            raise self.fail(path, value, "must be a list of 3 numbers: north, east, down (m)")
        for i, item in enumerate(value):
            if isinstance(item, bool) or not isinstance(item, int | float):
                raise self.fail(path, value, f"element {i} must be a number")
            if not math.isfinite(item) or abs(item) > MAX_EXTENT_M:
                raise self.fail(
                    path, value, f"element {i} must be finite and within ±{MAX_EXTENT_M:g} m"
                )
        return (float(value[0]), float(value[1]), float(value[2]))

    def keys(self, data: dict, allowed: tuple[str, ...], path: str) -> None:
        for key in data:
            if key not in allowed:
                raise self.fail(
                    f"{path}.{key}" if path else key,
                    data[key],
                    f"unknown key (allowed here: {', '.join(allowed)})",
                )


def _segment(reader: _Reader, item: object, path: str, base: Path) -> Segment:
    if not isinstance(item, dict) or len(item) != 1:
        raise reader.fail(
            path,
            item,
            "a segment is one of hold, ramp, step, sine, waypoints, file with its settings",
        )
    ((kind, settings),) = item.items()
    where = f"{path}.{kind}"
    if not isinstance(settings, dict):
        raise reader.fail(where, settings, "must be a mapping of settings")
    yaw = None
    if "yaw_deg" in settings:
        yaw = reader.number(settings, "yaw_deg", where, -360.0, 360.0, low_open=False)
    if kind == "hold":
        reader.keys(settings, ("duration", "yaw_deg"), where)
        return Hold(reader.number(settings, "duration", where, 0.0, 86_400.0), yaw)
    if kind == "ramp":
        reader.keys(settings, ("to", "speed", "yaw_deg"), where)
        if "to" not in settings:
            raise reader.fail(where, None, "to is required")
        return Ramp(
            reader.point(settings["to"], f"{where}.to"),
            reader.number(settings, "speed", where, 0.0, MAX_SPEED_M_S),
            yaw,
        )
    if kind == "step":
        reader.keys(settings, ("to", "yaw_deg"), where)
        if "to" not in settings:
            raise reader.fail(where, None, "to is required")
        return Step(reader.point(settings["to"], f"{where}.to"), yaw)
    if kind == "sine":
        reader.keys(settings, ("axis", "amplitude", "omega", "periods", "yaw_deg"), where)
        axis = settings.get("axis")
        if axis not in AXES:
            raise reader.fail(f"{where}.axis", axis, "must be x, y or z (north, east, down)")
        return Sine(
            AXES[axis],
            reader.number(settings, "amplitude", where, -100.0, 100.0),
            reader.number(settings, "omega", where, 0.0, 50.0),
            reader.number(settings, "periods", where, 0.0, 1000.0),
            yaw,
        )
    if kind == "waypoints":
        reader.keys(settings, ("points", "speed", "yaw_deg"), where)
        points = settings.get("points")
        if not isinstance(points, list) or not points:
            raise reader.fail(f"{where}.points", points, "must be a non-empty list of points")
        return Waypoints(
            tuple(reader.point(p, f"{where}.points[{i}]") for i, p in enumerate(points)),
            reader.number(settings, "speed", where, 0.0, MAX_SPEED_M_S),
            yaw,
        )
    if kind == "file":
        reader.keys(settings, ("path", "yaw_deg"), where)
        name = settings.get("path")
        if not isinstance(name, str) or not name:
            raise reader.fail(f"{where}.path", name, "must be the path of a CSV file")
        return _file_reference(reader, base / name, f"{where}.path", yaw)
    raise reader.fail(where, kind, "unknown segment (hold, ramp, step, sine, waypoints, file)")


def _file_reference(reader: _Reader, path: Path, where: str, yaw: float | None) -> FileReference:
    try:
        with path.open(newline="") as handle:
            rows = list(csv.reader(handle))
    except OSError as error:
        raise reader.fail(where, str(path), f"cannot be read: {error.strerror}") from None
    if not rows or [c.strip() for c in rows[0]] != ["t", "x", "y", "z"]:
        raise reader.fail(where, str(path), "the first line must be the header t,x,y,z")
    times, points = [], []
    for number, row in enumerate(rows[1:], start=2):
        try:
            values = [float(c) for c in row]
        except ValueError:
            raise reader.fail(where, str(path), f"line {number}: not four numbers") from None
        if len(values) != 4 or not all(map(math.isfinite, values)):
            raise reader.fail(where, str(path), f"line {number}: must be four finite numbers")
        if times and values[0] <= times[-1]:
            raise reader.fail(where, str(path), f"line {number}: t must increase")
        if abs(values[0]) > 86_400 or any(abs(v) > MAX_EXTENT_M for v in values[1:]):
            raise reader.fail(where, str(path), f"line {number}: value out of range")
        times.append(values[0])
        points.append(tuple(values[1:]))
    if len(times) < 2:
        raise reader.fail(where, str(path), "needs at least two samples")
    if times[0] != 0.0:
        raise reader.fail(where, str(path), "line 2: the first t must be 0")
    return FileReference(tuple(times), tuple(points), str(path), yaw)


def parse_mission(text: str, source: str = "<mission>", base: Path | None = None) -> Mission:
    data, lines = load_yaml_with_lines(text, source)
    reader = _Reader(source, lines)
    if not isinstance(data, dict):
        raise reader.fail("(top)", data, "a mission is a mapping: takeoff_altitude, segments, land")
    reader.keys(data, ("takeoff_altitude", "segments", "land"), "")
    if "takeoff_altitude" not in data:
        raise reader.fail("takeoff_altitude", None, "is required (metres above the take-off point)")
    altitude = reader.number(data, "takeoff_altitude", "", 0.0, 1000.0)
    segments = data.get("segments", [])
    if not isinstance(segments, list):
        raise reader.fail("segments", segments, "must be a list of segments")
    land = data.get("land", True)
    if not isinstance(land, bool):
        raise reader.fail("land", land, "must be true or false")
    base = base if base is not None else Path(".")
    parsed = tuple(_segment(reader, s, f"segments[{i}]", base) for i, s in enumerate(segments))
    return Mission(altitude, parsed, land, source)


def load_mission(path: str | Path) -> Mission:
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as error:
        raise ConfigError("(file)", str(path), f"cannot be read: {error.strerror}") from None
    return parse_mission(text, str(path), path.parent)


def mission_extremes(mission: Mission, start_ned_m: np.ndarray) -> np.ndarray:
    """Every point the mission's reference can reach, from a hover at ``start_ned_m`` (k, 3)."""
    points = [np.asarray(start_ned_m, dtype=float)]
    current = points[0]
    for segment in mission.segments:
        if isinstance(segment, Ramp | Step):
            current = np.asarray(segment.to_ned_m)
            points.append(current)
        elif isinstance(segment, Waypoints):
            for p in segment.points_ned_m:
                current = np.asarray(p)
                points.append(current)
        elif isinstance(segment, Sine):
            for sign in (-1.0, 1.0):
                extreme = current.copy()
                extreme[segment.axis] += sign * abs(segment.amplitude_m)
                points.append(extreme)
            end = current.copy()
            end[segment.axis] += segment.amplitude_m * math.sin(2 * math.pi * segment.periods)
            current = end
        elif isinstance(segment, FileReference):
            points.extend(np.asarray(segment.points_ned_m))
            current = np.asarray(segment.points_ned_m[-1])
    return np.array(points)


def check_mission(
    mission: Mission,
    start_ned_m: np.ndarray,
    ground_down_m: float,
    geofence_min: tuple[float, float, float],
    geofence_max: tuple[float, float, float],
    ceiling_m: float,
) -> None:
    """Refuse a mission whose reference would leave the geofence or go above the ceiling."""
    for point in mission_extremes(mission, start_ned_m):
        outside = [i for i in range(3) if not geofence_min[i] <= point[i] <= geofence_max[i]]
        if outside:
            raise ConfigError(
                "segments",
                [round(float(c), 3) for c in point],
                f"leaves the geofence {geofence_min}..{geofence_max}",
                mission.source,
            )
        if ground_down_m - point[2] > ceiling_m:
            raise ConfigError(
                "segments",
                [round(float(c), 3) for c in point],
                f"is above the ceiling of {ceiling_m} m over the take-off point",
                mission.source,
            )


_KINDS = {cls.__name__: cls for cls in (Hold, Ramp, Step, Sine, Waypoints, FileReference)}


def mission_to_json(mission: Mission) -> dict:
    """A parsed mission as plain JSON: the CLI parses and validates the file (it can read
    it; the hardened service may not), the service receives this."""
    from dataclasses import asdict

    return {
        "takeoff_altitude_m": mission.takeoff_altitude_m,
        "land": mission.land,
        "source": mission.source,
        "segments": [{"kind": type(s).__name__, **asdict(s)} for s in mission.segments],
    }


def mission_from_json(data: dict) -> Mission:
    """The inverse of ``mission_to_json``; refuses (ConfigError) anything it does not know."""
    try:
        segments = []
        for item in data["segments"]:
            fields = dict(item)
            cls = _KINDS[fields.pop("kind")]
            for name, value in fields.items():
                if isinstance(value, list):  # JSON lists back to the tuples we keep
                    fields[name] = tuple(tuple(v) if isinstance(v, list) else v for v in value)
            segments.append(cls(**fields))
        mission = Mission(
            float(data["takeoff_altitude_m"]),
            tuple(segments),
            bool(data["land"]),
            str(data["source"]),
        )
    except (KeyError, TypeError, ValueError) as error:
        raise ConfigError("mission", None, f"not a mission: {error!r}") from None
    for segment in mission.segments:
        if isinstance(segment, FileReference):
            _check_samples(segment)
    # everything else goes through the file parser again: one validator for both paths
    parse_mission(_reencode(mission), mission.source)
    return mission


def _check_samples(segment: FileReference) -> None:
    times = np.asarray(segment.times_s, dtype=float)
    points = np.asarray(segment.points_ned_m, dtype=float)
    valid = (
        times.ndim == 1
        and times.size >= 2
        and points.shape == (times.size, 3)
        and times[0] == 0.0
        and bool(np.all(np.diff(times) > 0))
        and bool(np.all(np.isfinite(points)))
        and float(np.abs(points).max()) <= MAX_EXTENT_M
    )
    if not valid:
        raise ConfigError("mission", segment.path, "not a valid sampled reference")


def _reencode(mission: Mission) -> str:
    """Mission text for re-validation; sampled (file) segments are checked on their own."""
    import json

    lines = [f"takeoff_altitude: {json.dumps(mission.takeoff_altitude_m)}", "segments:"]
    names = {v: k for k, v in AXES.items()}
    for s in mission.segments:
        yaw = {} if s.yaw_deg is None else {"yaw_deg": s.yaw_deg}
        if isinstance(s, Hold):
            body = {"hold": {"duration": s.duration_s, **yaw}}
        elif isinstance(s, Ramp):
            body = {"ramp": {"to": list(s.to_ned_m), "speed": s.speed_m_s, **yaw}}
        elif isinstance(s, Step):
            body = {"step": {"to": list(s.to_ned_m), **yaw}}
        elif isinstance(s, Sine):
            body = {
                "sine": {
                    "axis": names[s.axis],
                    "amplitude": s.amplitude_m,
                    "omega": s.omega_rad_s,
                    "periods": s.periods,
                    **yaw,
                }
            }
        elif isinstance(s, Waypoints):
            body = {
                "waypoints": {
                    "points": [list(p) for p in s.points_ned_m],
                    "speed": s.speed_m_s,
                    **yaw,
                }
            }
        else:
            continue
        lines.append(f"  - {json.dumps(body)}")
    lines.append(f"land: {json.dumps(mission.land)}")
    return "\n".join(lines) + "\n"
