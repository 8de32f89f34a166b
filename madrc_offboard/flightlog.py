"""Flight logs (DESIGN.md): one directory per flight, ``flight.tlog`` and ``control.csv``.

``flight.tlog`` holds every MAVLink message in and out (``link.Tlog``);
``control.csv`` one row per control tick: time, raw and TD reference, the
ESO/predictor estimates, the disturbance estimate, the commands and the loop
timing. Both end at a whole record whatever kills the process
(``records.RecordFile``) and are written out together every ``FLUSH_EVERY_S``
(0.5 s) by the event loop's timer — ticks or no ticks (a stalled link), and no
clock read per tick — so a SIGKILL loses at most that much of either. Without an
event loop (a tool) the writes themselves flush when that much time has passed.
``meta.json`` records what was flown and how it ended.
"""

from __future__ import annotations

import asyncio
import csv
import json
import time
from datetime import UTC, datetime
from pathlib import Path

import structlog

from .link import Tlog
from .records import FLUSH_EVERY_S, RecordFile

log = structlog.get_logger("madrc_offboard")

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


class _Lines:
    """What ``csv.writer`` writes to: each row (one ``write`` call) a whole record."""

    def __init__(self, file: RecordFile) -> None:
        self.file = file

    def write(self, text: str) -> None:
        self.file.append(text.encode())


class FlightLog:
    def __init__(self, directory: Path, meta: dict) -> None:
        self.directory = directory
        self.tlog = Tlog(directory / "flight.tlog")
        self.control = RecordFile(directory / "control.csv")
        self._writer = csv.writer(_Lines(self.control))
        self._writer.writerow(CONTROL_FIELDS)
        self.control.flush()  # the header at once: a log killed at once still reads
        self._last_flush = time.monotonic()
        self._failure_logged = False
        self.meta = dict(meta)
        self.meta["started_utc"] = datetime.now(UTC).isoformat()
        self._write_meta()
        try:  # ticks may stall (a lost link): the loop's timer flushes what came meanwhile
            self._timer: asyncio.TimerHandle | None = asyncio.get_running_loop().call_later(
                FLUSH_EVERY_S, self._on_timer
            )
        except RuntimeError:  # no event loop (a tool, a benchmark): on writes alone
            self._timer = None

    def row(self, values: list) -> None:
        self._writer.writerow(values)
        self._written()

    def line(self, text: str) -> None:
        """A row already formatted: fields without commas or quotes (numbers, our own
        names), as ``row`` would write them — the control loop's, formatted at once."""
        self.control.pending.append((text + "\r\n").encode())
        self._written()

    def _written(self) -> None:
        if self._timer is None:  # else the loop's timer flushes: nothing to check a tick
            now = time.monotonic()
            if now - self._last_flush >= FLUSH_EVERY_S:
                self._last_flush = now
                self.flush()

    def flush(self) -> None:
        """Both files' pending records out, one write each (none when nothing waits)."""
        self.control.flush()
        self.tlog.flush()
        if not self._failure_logged and (self.control.failed or self.tlog.failed):
            self._failure_logged = True  # once: the flight goes on, its log stops there
            failed = self.control if self.control.failed else self.tlog
            log.error("flight_log_failed", file=str(failed.path), error=str(failed.failed))

    def _on_timer(self) -> None:
        self.flush()
        if self.control.fd >= 0:
            loop = asyncio.get_running_loop()
            self._timer = loop.call_later(FLUSH_EVERY_S, self._on_timer)

    def _write_meta(self) -> None:
        (self.directory / "meta.json").write_text(json.dumps(self.meta, indent=2) + "\n")

    def close(self, **ending: object) -> None:
        if self._timer is not None:
            self._timer.cancel()
            self._timer = None
        self.flush()
        self.meta.update(ending)
        self.meta["ended_utc"] = datetime.now(UTC).isoformat()
        self._write_meta()
        self.control.close()
        self.tlog.close()
