"""The service's log: one JSON object a line, whoever of its processes writes it."""

import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

WRITER = """
import structlog
from madrc_offboard import logs
logs.configure()
log = structlog.get_logger("madrc_offboard")
for i in range(2000):
    log.info("flight_log", vehicle="v%d" % i, directory="/var/log/madrc-offboard/" + "x" * 80)
"""


def test_the_processes_of_a_daemon_write_whole_lines_to_one_stderr(tmp_path):
    """The main process and its workers share one stderr (journald's stream, or the file
    a supervisor gave it). print() wrote an event and its newline in two writes, so
    another process's event came between them: of 12 000 events from 4 processes, 1 096
    lines were not JSON (a soak of seed 19 lost a flight_log event that way, and took
    the flight a SIGKILL had cut for one nobody ended)."""
    path = tmp_path / "daemon.log"
    with path.open("w") as log:
        writers = [
            subprocess.Popen([sys.executable, "-c", WRITER], stderr=log, cwd=ROOT) for _ in range(4)
        ]
        for writer in writers:
            assert writer.wait(timeout=120) == 0
    lines = path.read_text().splitlines()
    assert len(lines) == 4 * 2000
    broken = []
    for line in lines:
        try:
            event = json.loads(line)
        except ValueError:
            broken.append(line)
            continue
        assert event["event"] == "flight_log"
    assert not broken, f"{len(broken)} lines not JSON, the first: {broken[0][:200]}"
