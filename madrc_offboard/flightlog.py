"""Flight logs (DESIGN.md): one directory per flight, ``flight.tlog`` and ``control.csv``.

``flight.tlog`` holds every MAVLink message in and out (``link.Tlog``);
``control.csv`` one row per control tick: time, raw and TD reference, the
ESO/predictor estimates, the disturbance estimate, the commands and the loop
timing. Both are flushed at least once a second, so a killed process loses at
most a second. ``meta.json`` records what was flown and how it ended.
"""

from __future__ import annotations

import csv
import json
import time
from datetime import UTC, datetime
from pathlib import Path

from .link import Tlog

CONTROL_FIELDS = (
    "time_s",
    "vehicle_time_s",
    "phase",
    "fresh",
    "meas_n",
    "meas_e",
    "meas_d",
    "raw_n",
    "raw_e",
    "raw_d",
    "td_n",
    "td_e",
    "td_d",
    "td_vn",
    "td_ve",
    "td_vd",
    "eso_n",
    "eso_e",
    "eso_d",
    "eso_vn",
    "eso_ve",
    "eso_vd",
    "pred_n",
    "pred_e",
    "pred_d",
    "pred_vn",
    "pred_ve",
    "pred_vd",
    "dist_n",
    "dist_e",
    "dist_d",
    "cmd_roll_rad",
    "cmd_pitch_rad",
    "cmd_yaw_rad",
    "cmd_thrust",
    "att_roll_rad",
    "att_pitch_rad",
    "att_yaw_rad",
    "latency_ms",
    "period_ms",
    # the identification flight's excitation (issue 8), inside cmd_*: body roll and pitch
    # offsets (rad), specific-thrust offset U1/m (m/s²); ident_segment says what is
    # excited (hover, roll, pitch, thrust, paused, drag_pass; empty otherwise)
    "exc_roll_rad",
    "exc_pitch_rad",
    "exc_thrust_m_s2",
    "ident_segment",
)
TEXT_FIELDS = ("phase", "ident_segment")  # the columns of control.csv that are not numbers


def flight_directory(root: Path, vehicle: str) -> Path:
    stamp = datetime.now(UTC).strftime("%Y%m%dT%H%M%SZ")
    path = root / f"{vehicle}-{stamp}"
    suffix = 1
    while path.exists():
        suffix += 1
        path = root / f"{vehicle}-{stamp}-{suffix}"
    path.mkdir(parents=True)
    return path


class FlightLog:
    def __init__(self, directory: Path, meta: dict) -> None:
        self.directory = directory
        self.tlog = Tlog(directory / "flight.tlog")
        self._file = (directory / "control.csv").open("w", newline="")
        self._writer = csv.writer(self._file)
        self._writer.writerow(CONTROL_FIELDS)
        self._last_flush = time.monotonic()
        self.meta = dict(meta)
        self.meta["started_utc"] = datetime.now(UTC).isoformat()
        self._write_meta()

    def row(self, values: list) -> None:
        self._writer.writerow(values)
        self._written()

    def line(self, text: str) -> None:
        """A row already formatted: fields without commas or quotes (numbers, our own
        names), as ``row`` would write them — the control loop's, formatted at once."""
        self._file.write(text + "\r\n")
        self._written()

    def _written(self) -> None:
        now = time.monotonic()
        if now - self._last_flush >= 1.0:
            self._file.flush()
            self.tlog.file.flush()
            self._last_flush = now

    def _write_meta(self) -> None:
        (self.directory / "meta.json").write_text(json.dumps(self.meta, indent=2) + "\n")

    def close(self, **ending: object) -> None:
        self.meta.update(ending)
        self.meta["ended_utc"] = datetime.now(UTC).isoformat()
        self._write_meta()
        self._file.close()
        self.tlog.close()
