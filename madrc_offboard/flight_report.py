"""``madrc-offboard report LOG_DIR``: figures and plots from a flight log.

From ``control.csv`` alone (what the service measured): the mission's last move —
from where the reference first left the hover to where it came to rest —
is scored for settling (2 cm band), SSE (mean error over the last second before
the landing), overshoot along the move, and cross-track error (distance from
the straight line between start and goal); the tracking error against the TD
reference over the whole flight; and the loop's latency (position in →
setpoint out) and period. Plots: position against the raw and TD references,
the attitude commands against the measured attitude, the ESO's disturbance
estimate. ``report.json`` keeps the figures.
"""

from __future__ import annotations

import csv
import io
import json
from pathlib import Path

import numpy as np

from .errors import ConfigError

BAND_M = 0.02  # settling band, as in the study
# control.csv's columns that are not numbers (flightlog.TEXT_FIELDS; not imported from
# there: it would load pymavlink for a report)
TEXT_FIELDS = ("phase", "ident_segment")


def read_control(path: Path) -> list[dict[str, str]]:
    """control.csv's rows, to its last whole one. A file cut short (a process killed in
    a write, a full disk, a log of an older version that wrote through a buffer) may
    end in a torn row: the text after the last line end, or a last line with fewer
    fields than the header, is not a row. OSError if the file cannot be read."""
    text = path.read_bytes().decode("utf-8", errors="replace")
    end = text.rfind("\n")
    rows = list(csv.DictReader(io.StringIO(text[: end + 1], newline="")))
    if rows and (None in rows[-1].values() or None in rows[-1]):
        rows.pop()  # torn at a line end inside the row: short, or a stray tail
    return rows


def _load(directory: Path) -> dict[str, np.ndarray]:
    path = directory / "control.csv"
    try:
        rows = read_control(path)
    except OSError as error:
        raise ConfigError(
            "LOG_DIR", str(directory), f"no readable control.csv: {error.strerror}"
        ) from None
    if not rows:
        raise ConfigError("LOG_DIR", str(directory), "control.csv holds no ticks")

    def column(name: str) -> np.ndarray:
        return np.array([float(r[name]) if r[name] not in ("", None) else np.nan for r in rows])

    data = {name: column(name) for name in rows[0] if name not in TEXT_FIELDS}
    for name in TEXT_FIELDS:
        if name in rows[0]:  # a log of an earlier version may lack ident_segment
            data[name] = np.array([r[name] for r in rows])
    return data


def _vehicle_time(data) -> np.ndarray:
    """Vehicle time per tick; ticks that had no sample yet take the wall clock's steps."""
    vehicle = data["vehicle_time_s"].copy()
    known = np.isfinite(vehicle)
    if not known.any():
        return data["time_s"]
    first = int(np.argmax(known))
    vehicle[:first] = vehicle[first] - (data["time_s"][first] - data["time_s"][:first])
    for i in range(first + 1, len(vehicle)):
        if not np.isfinite(vehicle[i]):
            vehicle[i] = vehicle[i - 1]
    return vehicle


def _stack(data, prefix: str) -> np.ndarray:
    return np.stack([data[f"{prefix}_n"], data[f"{prefix}_e"], data[f"{prefix}_d"]], axis=1)


class Recent:
    """The last ``size`` figures of a series (ms), in a numpy ring: appended every tick,
    their percentiles taken without copying a deque into an array."""

    def __init__(self, size: int) -> None:
        self._values = np.empty(size)
        self._count = 0
        self.last: float | None = None

    def append(self, value: float) -> None:
        self._values[self._count % len(self._values)] = value
        self._count += 1
        self.last = value

    def __len__(self) -> int:
        return min(self._count, len(self._values))

    def values(self) -> np.ndarray:
        return self._values[: len(self)]


def percentiles(values) -> dict[str, float | None]:
    """p50, p99 and max of the finite ``values`` (ms, as given), rounded to 3 decimals;
    None each when there are none. The service's `status` and `report` both use it."""
    if isinstance(values, Recent):
        values = values.values()
    values = values if isinstance(values, np.ndarray) else np.fromiter(values, dtype=float)
    values = values[np.isfinite(values)]
    if values.size == 0:
        return {"p50": None, "p99": None, "max": None}
    p50, p99, most = np.percentile(values, (50, 99, 100)).tolist()  # one sort, not three
    return {"p50": round(p50, 3), "p99": round(p99, 3), "max": round(most, 3)}


def analyse(directory: Path) -> dict:
    data = _load(directory)
    # the vehicle's clock (time_boot_ms of the sample each tick used): the flight as the
    # vehicle lived it, in lockstep too; the wall clock only times the loop itself
    t = _vehicle_time(data)
    flying = np.isin(data["phase"], ("flying", "stale_hold"))
    measured, raw, td = _stack(data, "meas"), _stack(data, "raw"), _stack(data, "td")
    figures: dict = {
        "ticks": len(t),
        "duration_s": round(float(np.nanmax(t) - np.nanmin(t)), 3),
        "wall_s": round(float(data["time_s"][-1] - data["time_s"][0]), 3),
        "latency_ms": percentiles(data["latency_ms"]),
        "period_ms": percentiles(data["period_ms"]),
        "stale_ticks": int(np.sum(data["phase"] == "stale_hold")),
    }
    valid = flying & np.all(np.isfinite(td), axis=1) & np.all(np.isfinite(measured), axis=1)
    if valid.any():
        error = np.linalg.norm(measured[valid] - td[valid], axis=1)
        figures["tracking_error_cm"] = {
            "rms": round(100 * float(np.sqrt(np.mean(error**2))), 3),
            "max": round(100 * float(error.max()), 3),
        }
    move = _last_move(t, flying, raw)
    if move is not None:
        start_index, end_index = move
        window = slice(start_index, end_index)
        figures["move"] = score_move(
            t[window], measured[window], measured[start_index], raw[end_index - 1]
        )
    return figures


def score_move(
    time_s: np.ndarray, position_ned_m: np.ndarray, start_ned_m: np.ndarray, goal_ned_m: np.ndarray
) -> dict:
    """A move from ``start`` to ``goal``, positions (ticks, 3) sampled at ``time_s``, up to
    the end of the hold after it: settling into the 2 cm band counted from when the
    vehicle has moved 1 cm, SSE (mean error over the last second), overshoot along
    the move, and the largest distance from the straight line (cross-track)."""
    start, goal = np.asarray(start_ned_m, dtype=float), np.asarray(goal_ned_m, dtype=float)
    distance = np.linalg.norm(position_ned_m - goal, axis=1)
    moved = np.linalg.norm(position_ned_m - start, axis=1) > 0.01
    moving_from = float(time_s[np.argmax(moved)]) if moved.any() else float(time_s[0])
    outside = np.nonzero(distance > BAND_M)[0]
    settle = None
    if outside.size == 0 or outside[-1] < len(time_s) - 1:
        settle = 0.0 if outside.size == 0 else float(time_s[outside[-1] + 1] - moving_from)
    last = time_s >= time_s[-1] - 1.0
    travel = goal - start
    unit = travel / max(float(np.linalg.norm(travel)), 1e-9)
    relative = position_ned_m - start
    cross = np.linalg.norm(relative - (relative @ unit)[:, None] * unit, axis=1)
    return {
        "from_ned_m": np.round(start, 3).tolist(),
        "to_ned_m": np.round(goal, 3).tolist(),
        "settle_after_moving_s": None if settle is None else round(settle, 3),
        "sse_cm": round(100 * float(distance[last].mean()), 3),
        "overshoot_cm": round(100 * max(0.0, float(((position_ned_m - goal) @ unit).max())), 3),
        "cross_track_max_cm": round(100 * float(cross.max()), 3),
    }


def _last_move(t, flying, raw) -> tuple[int, int] | None:
    """Indices of the last horizontal move of the reference while flying, to the end of
    the hold after it."""
    indices = np.nonzero(flying & np.all(np.isfinite(raw), axis=1))[0]
    if indices.size < 2:
        return None
    horizontal = raw[indices][:, :2]
    changes = np.nonzero(np.linalg.norm(np.diff(horizontal, axis=0), axis=1) > 1e-9)[0]
    if changes.size == 0:
        return None
    # the start of the last run of consecutive changes
    breaks = np.nonzero(np.diff(changes) > 1)[0]
    first = changes[breaks[-1] + 1] if breaks.size else changes[0]
    return int(indices[first]), int(indices[-1]) + 1


def plot(directory: Path, out: Path) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    data = _load(directory)
    t = _vehicle_time(data)
    paths = []
    fig, axes = plt.subplots(3, 1, figsize=(9, 8), sharex=True)
    for ax, axis, label in zip(axes, "ned", ("north (m)", "east (m)", "down (m)"), strict=True):
        ax.plot(t, data[f"raw_{axis}"], "k--", lw=1, label="raw reference")
        ax.plot(t, data[f"td_{axis}"], label="TD reference")
        ax.plot(t, data[f"meas_{axis}"], label="measured", alpha=0.8)
        ax.plot(t, data[f"pred_{axis}"], label="ESO/predictor", alpha=0.6)
        ax.set_ylabel(label)
        ax.grid(True, alpha=0.3)
    axes[0].legend(fontsize=8)
    axes[-1].set_xlabel("vehicle time (s)")
    fig.suptitle(f"{directory.name}: position")
    paths.append(_save(fig, out / "position.png"))

    fig, ax = plt.subplots(figsize=(9, 4.5))
    for name in ("roll", "pitch"):
        ax.plot(t, np.degrees(data[f"cmd_{name}_rad"]), label=f"{name} command")
        ax.plot(t, np.degrees(data[f"att_{name}_rad"]), label=f"{name} measured", alpha=0.7)
    title = f"{directory.name}: attitude commands"
    paths.append(_save_one(fig, ax, "deg", title, out / "attitude.png"))

    fig, ax = plt.subplots(figsize=(9, 4.5))
    for axis in "ned":
        ax.plot(t, data[f"dist_{axis}"], label=f"z3 {axis}")
    title = f"{directory.name}: ESO disturbance estimate"
    paths.append(_save_one(fig, ax, "m/s²", title, out / "disturbance.png"))
    return paths


def _save_one(fig, ax, ylabel: str, title: str, path: Path) -> Path:
    """A one-axes figure against vehicle time: labels, grid, legend, title; saved."""
    ax.set_xlabel("vehicle time (s)")
    ax.set_ylabel(ylabel)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title(title)
    return _save(fig, path)


def _save(fig, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    import matplotlib.pyplot as plt

    plt.close(fig)
    return path


def report(directory: Path, out: Path | None = None) -> tuple[dict, list[Path]]:
    out = directory if out is None else out
    out.mkdir(parents=True, exist_ok=True)
    figures = analyse(directory)
    meta = directory / "meta.json"
    if meta.exists():
        figures["flight"] = {
            k: v
            for k, v in json.loads(meta.read_text()).items()
            if k in ("vehicle", "autopilot", "ending", "reason")
        }
    paths = plot(directory, out)
    (out / "report.json").write_text(json.dumps(figures, indent=2) + "\n")
    return figures, paths


def summary_lines(figures: dict) -> list[str]:
    lines = [
        f"{figures['ticks']} ticks, {figures['duration_s']} s of flight "
        f"({figures['wall_s']} s wall)"
    ]
    if "move" in figures:
        m = figures["move"]
        lines.append(
            f"move {m['from_ned_m']} → {m['to_ned_m']}: settle {m['settle_after_moving_s']} s "
            f"after moving, SSE {m['sse_cm']} cm, overshoot {m['overshoot_cm']} cm, "
            f"cross-track {m['cross_track_max_cm']} cm"
        )
    if "tracking_error_cm" in figures:
        e = figures["tracking_error_cm"]
        lines.append(
            f"tracking error against the TD reference: RMS {e['rms']} cm, max {e['max']} cm"
        )
    lat, per = figures["latency_ms"], figures["period_ms"]
    lines.append(
        f"loop: latency p50 {lat['p50']} / p99 {lat['p99']} / max {lat['max']} ms; "
        f"period p50 {per['p50']} / p99 {per['p99']} / max {per['max']} ms"
    )
    return lines
