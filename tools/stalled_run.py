"""Run a command as a machine's stalls would hold it: every process of it frozen at once.

    sudo .venv/bin/python tools/stalled_run.py [--seed N] [--log F] -- bash .ci/run

The command runs in a cgroup of its own, which is frozen for 50-200 ms every 3-10 s
(uniform, seeded) until it exits; its exit code is this one's. A CI VM has held every
process of the suite at once: the emulator's states and the daemon's setpoints stopped
together for 165-191 ms (docs/fleet.md, "Gaps over 40 ms with the vehicle silent
too"). A test that a stall of that size fails is a test that fails now and then in CI;
this makes them fail here, in one run. Needs root and the cgroup freezer (v1's
``freezer`` hierarchy, or v2's ``cgroup.freeze``); says so if it has neither.
"""

from __future__ import annotations

import argparse
import os
import random
import subprocess
import sys
import time
from pathlib import Path

V1 = Path("/sys/fs/cgroup/freezer")
V2 = Path("/sys/fs/cgroup")


class Freezer:
    def __init__(self, name: str) -> None:
        if V1.is_dir():
            self.directory = V1 / name
            self.state, self.frozen, self.thawed = "freezer.state", "FROZEN", "THAWED"
        elif (V2 / "cgroup.controllers").exists():
            self.directory = V2 / name
            self.state, self.frozen, self.thawed = "cgroup.freeze", "1", "0"
        else:
            raise SystemExit(
                "no cgroup freezer here (neither /sys/fs/cgroup/freezer nor cgroup v2)"
            )
        try:
            self.directory.mkdir(exist_ok=True)
        except OSError as error:
            raise SystemExit(f"cannot make the cgroup {self.directory}: {error} (root?)") from None

    def enter(self) -> None:
        """Moves the calling process (and so its children to come) into the cgroup."""
        (self.directory / "cgroup.procs").write_text(str(os.getpid()))

    def set(self, frozen: bool) -> None:
        (self.directory / self.state).write_text(self.frozen if frozen else self.thawed)

    def remove(self) -> None:
        self.set(False)
        try:
            self.directory.rmdir()
        except OSError:
            pass  # a process of it still lives: left for the kernel's next run


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--log", type=Path, help="one line a stall: its start (unix s), its ms")
    parser.add_argument("command", nargs=argparse.REMAINDER)
    arguments = parser.parse_args()
    command = arguments.command[1:] if arguments.command[:1] == ["--"] else arguments.command
    if not command:
        parser.error("give the command after --")
    freezer = Freezer(f"stalled-run-{os.getpid()}")
    process = subprocess.Popen(command, preexec_fn=freezer.enter)
    rng = random.Random(arguments.seed)
    log = arguments.log.open("a") if arguments.log else None
    stalls = 0
    try:
        while True:
            try:
                process.wait(timeout=rng.uniform(3.0, 10.0))
                break
            except subprocess.TimeoutExpired:
                pass
            stall_s = rng.uniform(0.05, 0.2)
            started = time.time()
            freezer.set(True)
            time.sleep(stall_s)
            freezer.set(False)
            stalls += 1
            if log:
                print(f"{started:.3f} {1000 * stall_s:.0f}", file=log, flush=True)
    finally:
        freezer.remove()
    print(f"stalled_run: {stalls} stalls of 50-200 ms", file=sys.stderr)
    return process.returncode


if __name__ == "__main__":
    sys.exit(main())
