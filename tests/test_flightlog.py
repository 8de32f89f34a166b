"""Crash-safe flight logs (issue 10): a SIGKILL loses at most a second of control.csv and
flight.tlog, and both read to their last whole record — by ``report``'s reader and by
pymavlink (``mavlogdump.py`` included). Real processes, real UDP, the real-time
emulator; a torn file (an older version's, a full disk) is read to its last whole
record too."""

from __future__ import annotations

import asyncio
import json
import os
import random
import signal
import struct
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from datetime import datetime
from pathlib import Path

import pytest
from flights import EXECUTABLE, emulator_command, fly_command, free_udp_port

from madrc_offboard import flight_report
from madrc_offboard.flightlog import CONTROL_FIELDS, FlightLog
from madrc_offboard.mavlink import mavlink, mavutil
from madrc_offboard.records import FLUSH_EVERY_S

KILLS = 20
AT_ONCE = 4  # flights side by side: real time leaves most of the two cores idle
KILL_WITHIN_S = 6.0  # after the first rows: arming, spool-up, the climb, the hover
LOSS_BOUND_S = 1.0  # DESIGN.md: a killed process loses at most a second
MAVLOGDUMP = Path(sys.executable).with_name("mavlogdump.py")
HOVER = """\
takeoff_altitude: 1.0
segments:
  - hold: {duration: 120.0}
land: true
"""


def tlog_records(path: Path) -> tuple[list[int], int]:
    """flight.tlog split by its own framing, not pymavlink's: each record's µs stamp, and
    the bytes after the last whole record (a torn tail)."""
    data = path.read_bytes()
    stamps, at = [], 0
    while at + 8 + 3 <= len(data):
        magic, length, incompat = data[at + 8], data[at + 9], data[at + 10]
        assert magic == 0xFD, f"{path}: not a MAVLink 2 frame at byte {at + 8}"
        end = at + 8 + 12 + length + (13 if incompat & 1 else 0)
        if end > len(data):
            break
        stamps.append(struct.unpack(">Q", data[at : at + 8])[0])
        at = end
    return stamps, len(data) - at


def pymavlink_reads(path: Path) -> list[float]:
    """Every message pymavlink reads from the tlog, as their tlog stamps (s); none may be
    BAD_DATA."""
    log = mavutil.mavlink_connection(str(path), dialect="common")
    stamps = []
    try:
        while (message := log.recv_match()) is not None:
            assert message.get_type() != "BAD_DATA", f"{path}: {message}"
            stamps.append(message._timestamp)
    finally:
        log.close()
    return stamps


def _fly_and_kill(tmp_path: Path, index: int, delay_s: float) -> tuple[Path, float, float]:
    """One `fly` of a long hover against the real-time emulator, SIGKILLed ``delay_s``
    after its first control rows reached the disk: (its log directory, the kill's wall
    time, how long it had logged)."""
    here = tmp_path / f"flight{index}"
    here.mkdir()
    (here / "mission.yaml").write_text(HOVER)
    (here / "config.yaml").write_text("service: {clock: realtime}\n")
    port = free_udp_port()
    emulator = subprocess.Popen(
        emulator_command(port, here / "truth.csv", lockstep=False),
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        fly = subprocess.Popen(
            fly_command(here / "mission.yaml", here / "config.yaml", port, here / "logs"),
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
        )
        try:
            deadline = time.monotonic() + 60.0
            while True:  # the header and a first flush of rows
                control = list((here / "logs").glob("*/control.csv"))
                if control and control[0].stat().st_size > 2 * len(",".join(CONTROL_FIELDS)):
                    break
                assert fly.poll() is None, fly.communicate()[1].decode()[-2000:]
                assert time.monotonic() < deadline, "fly wrote no control rows within 60 s"
                time.sleep(0.05)
            logging_since = time.time()
            time.sleep(delay_s)
            assert fly.poll() is None, fly.communicate()[1].decode()[-2000:]
            killed_at = time.time()
            os.kill(fly.pid, signal.SIGKILL)
            fly.communicate(timeout=30)
            assert fly.returncode == -signal.SIGKILL
        finally:
            if fly.poll() is None:
                fly.kill()
                fly.communicate()
    finally:
        emulator.terminate()
        emulator.communicate(timeout=30)
    return control[0].parent, killed_at, killed_at - logging_since


def test_sigkill_at_random_moments_loses_at_most_a_second(tmp_path):
    seed = random.randrange(1 << 30)
    rng = random.Random(seed)
    delays = [rng.uniform(0.0, KILL_WITHIN_S) for _ in range(KILLS)]
    with ThreadPoolExecutor(AT_ONCE) as pool:
        killed = list(pool.map(lambda i: _fly_and_kill(tmp_path, i, delays[i]), range(KILLS)))
    losses = []
    for directory, killed_at, logged_s in killed:
        where = f"seed {seed}, {directory.name}, killed after {logged_s:.2f} s"
        started = datetime.fromisoformat(
            json.loads((directory / "meta.json").read_text())["started_utc"]
        ).timestamp()
        control = directory / "control.csv"
        assert control.read_bytes().endswith(b"\r\n"), f"{where}: a torn last row"
        rows = flight_report.read_control(control)
        assert rows, where
        row_loss_s = killed_at - (started + float(rows[-1]["time_s"]))
        figures = flight_report.analyse(directory)  # what `report` reads, to the end
        assert figures["ticks"] == len(rows), where

        tlog = directory / "flight.tlog"
        stamps, torn = tlog_records(tlog)
        assert torn == 0, f"{where}: {torn} bytes of a torn last frame"
        read = pymavlink_reads(tlog)
        assert len(read) == len(stamps), where  # pymavlink reads every frame, to the last
        assert read[-1] == pytest.approx(stamps[-1] / 1e6, abs=1e-6), where
        frame_loss_s = killed_at - stamps[-1] / 1e6
        losses.append(max(row_loss_s, frame_loss_s))
        assert row_loss_s <= LOSS_BOUND_S and frame_loss_s <= LOSS_BOUND_S, (
            f"{where}: the last row {row_loss_s:.3f} s, the last frame {frame_loss_s:.3f} s "
            "before the kill"
        )
    print(f"seed {seed}: {KILLS} kills, worst loss {max(losses):.3f} s")
    # the CLI's own readers on the last one: `report` and pymavlink's mavlogdump.py
    directory = killed[-1][0]
    report = subprocess.run(
        [str(EXECUTABLE), "report", str(directory), "--out", str(tmp_path / "report")],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert report.returncode == 0, report.stderr[-2000:]
    assert f"{len(flight_report.read_control(directory / 'control.csv'))} ticks" in report.stdout
    dump = subprocess.run(
        [sys.executable, str(MAVLOGDUMP), str(directory / "flight.tlog")],
        capture_output=True,
        text=True,
        timeout=120,
        env={**os.environ, "MAVLINK20": "1"},
    )
    assert dump.returncode == 0 and not dump.stderr.strip(), dump.stderr[-2000:]
    assert len(dump.stdout.splitlines()) == len(tlog_records(directory / "flight.tlog")[0])


def _written_log(directory: Path, rows: int) -> Path:
    codec = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    directory.mkdir()
    flight = FlightLog(directory, {"vehicle": "torn"})
    for tick in range(rows):
        row = {name: "0.5" for name in CONTROL_FIELDS}
        row.update(time_s=f"{tick * 0.02:.4f}", phase="flying", ident_segment="")
        flight.line(",".join(row.values()))
        position = codec.local_position_ned_encode(tick * 20, 0.1, 0.2, -1.0, 0.0, 0.0, 0.0)
        flight.tlog.write(bytes(position.pack(codec)))
    flight.close(ending="LANDED")
    return directory


def test_a_torn_last_record_is_not_read(tmp_path):
    """A file cut anywhere in its last record (an older version's buffer, a full disk)
    reads to the record before: control.csv by report's reader, flight.tlog by
    pymavlink."""
    whole = _written_log(tmp_path / "whole", 5)
    control = (whole / "control.csv").read_bytes()
    tlog = (whole / "flight.tlog").read_bytes()
    last_row = control.rstrip(b"\r\n").rfind(b"\n") + 1
    last_frame = len(tlog) - (len(tlog) // 5)
    cut = tmp_path / "cut"
    cut.mkdir()
    for at in range(last_row, len(control)):  # the row without its line end: torn
        (cut / "control.csv").write_bytes(control[:at])
        rows = flight_report.read_control(cut / "control.csv")
        assert len(rows) == 4 and rows[-1]["time_s"] == "0.0600", at
        assert flight_report.analyse(cut)["ticks"] == 4
    (cut / "control.csv").write_bytes(control[:last_row] + b"0.0800,0.5\r\n")  # short
    assert len(flight_report.read_control(cut / "control.csv")) == 4
    (cut / "control.csv").write_bytes(control)
    assert len(flight_report.read_control(cut / "control.csv")) == 5
    for at in range(last_frame, len(tlog)):
        (cut / "flight.tlog").write_bytes(tlog[:at])
        assert len(pymavlink_reads(cut / "flight.tlog")) == 4, at
    (cut / "flight.tlog").write_bytes(tlog)
    assert len(pymavlink_reads(cut / "flight.tlog")) == 5


def test_a_full_disk_ends_the_log_not_the_flight(tmp_path):
    """A write that fails (here /dev/full: ENOSPC) stops that file where it was; the
    control loop's writes go on without an error."""
    flight = FlightLog(tmp_path, {"vehicle": "full"})
    full = os.open("/dev/full", os.O_WRONLY)
    os.dup2(full, flight.control.fd)
    os.close(full)
    for tick in range(3):
        flight.line(f"{tick}")
    flight.flush()
    flight.line("3")
    flight.close(ending="LANDED")
    assert isinstance(flight.control.failed, OSError)
    assert json.loads((tmp_path / "meta.json").read_text())["ending"] == "LANDED"


def test_what_was_logged_reaches_the_disk_while_ticks_stall(tmp_path):
    """No row and no frame for a while (a stalled link in lockstep: no sample, no tick):
    the event loop's timer still writes what came before within FLUSH_EVERY_S."""

    async def stall() -> tuple[bytes, bytes, bytes]:
        flight = FlightLog(tmp_path, {"vehicle": "stalled"})
        before = (tmp_path / "control.csv").read_bytes()
        flight.line("0.0200,1.000,flying")
        flight.tlog.write(b"\xfd\x00\x00\x00\x00\x01\x01\x00\x00\x00\x00\x00")
        await asyncio.sleep(FLUSH_EVERY_S * 1.5)  # nothing written meanwhile
        written = (tmp_path / "control.csv").read_bytes(), (tmp_path / "flight.tlog").read_bytes()
        flight.close()
        return before, *written

    header, control, tlog = asyncio.run(stall())
    assert header == (",".join(CONTROL_FIELDS) + "\r\n").encode()  # the header at once
    assert control == header + b"0.0200,1.000,flying\r\n"
    assert len(tlog) == 8 + 12
