"""A log file that ends at a whole record whenever the process dies (issue 10).

Python's buffered files write out when their buffer fills, and that boundary falls in
the middle of a record: a SIGKILL then leaves a torn last row in control.csv or a torn
last frame in flight.tlog. A ``RecordFile`` keeps whole records in memory and writes
them all with one ``os.write`` a flush. Its owner (``flightlog.FlightLog``) flushes at
least every ``FLUSH_EVERY_S``, so a killed process loses at most that much.
Appending costs a list append — no system call per record.

The page cache keeps what was written when the process is killed; power loss is
another matter (no fsync: it would stall the control loop). A write can still be
torn by the kernel — a disk that fills, or a SIGKILL between two pages of one large
write — so the readers (``flight_report.read_control``, pymavlink for the tlog) drop
a torn last record. After a write that failed or came out short, the file takes
nothing more: it ends where it tore instead of carrying a torn record mid-file.
"""

from __future__ import annotations

import os
from pathlib import Path

FLUSH_EVERY_S = 0.5  # well inside DESIGN.md's "loses at most a second", with a tick to spare


class RecordFile:
    def __init__(self, path: Path) -> None:
        self.path = path
        self.fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC | os.O_CLOEXEC, 0o666)
        self.pending: list[bytes] = []
        self.failed: OSError | None = None  # the write that stopped this file

    def append(self, record: bytes) -> None:
        """One whole record (its newline or framing included), written at the next flush."""
        self.pending.append(record)

    def flush(self) -> None:
        """Write every pending record with one ``os.write``. An error (a full disk) is
        kept in ``failed`` and ends the file; it never reaches the control loop."""
        if not self.pending:
            return
        data = b"".join(self.pending)
        self.pending.clear()
        if self.failed is not None or self.fd < 0:
            return
        try:
            written = os.write(self.fd, data)
            if written != len(data):  # a regular file writes short only when it must stop
                raise OSError(f"short write ({written} of {len(data)} bytes)")
        except OSError as error:
            self.failed = error

    def close(self) -> None:
        if self.fd < 0:
            return
        self.flush()
        os.close(self.fd)
        self.fd = -1
