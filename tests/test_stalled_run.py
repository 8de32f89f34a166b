"""tools/stalled_run.py: a command run in a cgroup frozen now and then, as a machine's
stalls hold every process at once. Real processes, a real cgroup freezer (root)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
TOOL = ROOT / "tools" / "stalled_run.py"
FREEZER = (
    Path("/sys/fs/cgroup/freezer").is_dir() or Path("/sys/fs/cgroup/cgroup.controllers").exists()
)

pytestmark = pytest.mark.skipif(
    os.geteuid() != 0 or not FREEZER, reason="needs root and a cgroup freezer"
)

# a grandchild of the tool (under bash) timing a 1 ms loop: its longest gap, in ms
GAPS = """
import time
end = time.monotonic() + {seconds}
last, longest = time.monotonic(), 0.0
while time.monotonic() < end:
    time.sleep(0.001)
    now = time.monotonic()
    longest, last = max(longest, now - last), now
print(round(1000 * longest, 1))
"""


def test_a_stall_holds_the_commands_children_for_as_long_as_it_says(tmp_path):
    # seed 14: the first stall 3.75 s in, 155 ms long; the next one not before 6.75 s
    log = tmp_path / "stalls.txt"
    loop = GAPS.format(seconds=4.5)
    command = ["bash", "-c", f"{sys.executable} -c '{loop}'"]
    done = subprocess.run(
        [sys.executable, str(TOOL), "--seed", "14", "--log", str(log), "--", *command],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert done.returncode == 0, done.stderr
    stalls = [line.split() for line in log.read_text().splitlines()]
    assert [ms for _, ms in stalls] == ["155"], stalls
    longest_ms = float(done.stdout.strip())
    assert 150.0 <= longest_ms < 1000.0, longest_ms  # held, and thawed again
    assert "1 stalls" in done.stderr


def test_the_commands_exit_code_is_passed_on():
    done = subprocess.run(
        [sys.executable, str(TOOL), "--", sys.executable, "-c", "raise SystemExit(3)"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert done.returncode == 3, done.stderr


def test_no_command_is_refused():
    done = subprocess.run(
        [sys.executable, str(TOOL), "--"], capture_output=True, text=True, timeout=60
    )
    assert done.returncode == 2 and "give the command after --" in done.stderr
