"""Test helpers: `madrc-offboard serve` and its CLI as real processes, emulators beside it."""

from __future__ import annotations

import asyncio
import atexit
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from flights import EXECUTABLE, emulator_command, free_udp_port, read_csv

from madrc_offboard import control_socket

ROOT = Path(__file__).resolve().parents[1]
_INTERPRETERS: dict[str, str] = {}
_CHECKOUTS: list[Path] = []


def _checkout_for_others() -> Path:
    """A copy of the packages another user may read (the CLI's socket commands need
    nothing else): a checkout under a 0700 directory (mktemp -d, /root) is closed to
    nobody — "No module named madrc_offboard"."""
    if not _CHECKOUTS:
        directory = Path(tempfile.mkdtemp(prefix="madrc-cli-"))
        directory.chmod(0o755)
        for package in ("madrc_offboard", "sim_bridge"):  # the CLI's parser names both
            shutil.copytree(
                ROOT / package, directory / package, ignore=shutil.ignore_patterns("__pycache__")
            )
        for path in directory.rglob("*"):
            path.chmod(0o755 if path.is_dir() else 0o644)
        atexit.register(shutil.rmtree, directory, True)
        _CHECKOUTS.append(directory)
    return _CHECKOUTS[0]


def python_for(user: str) -> str:
    """A Python that ``user`` may run, of this one's version: this one, else the system's
    (a virtual environment under /root is closed to other users). The CLI's socket
    commands need nothing but the standard library and this checkout."""
    if user in _INTERPRETERS:
        return _INTERPRETERS[user]
    version = f"python{sys.version_info.major}.{sys.version_info.minor}"
    candidates = [sys.executable, os.path.realpath(sys.executable)]
    candidates += [f"{d}/{version}" for d in ("/usr/local/bin", "/usr/bin")]
    for candidate in candidates:
        try:
            probe = subprocess.run(
                [candidate, "-c", "import sys; print(sys.version_info[:2])"],
                capture_output=True,
                text=True,
                user=user,
                cwd="/",
                timeout=30,
            )
        except OSError:
            continue
        if probe.returncode == 0 and probe.stdout.strip() == str(sys.version_info[:2]):
            _INTERPRETERS[user] = candidate
            return candidate
    raise AssertionError(f"no {version} that {user} may run (tried {', '.join(candidates)})")


async def wait_until(condition, timeout_s: float, what: str) -> None:
    """In a test's own event loop: poll ``condition`` every 20 ms; AssertionError after
    ``timeout_s``, naming ``what``."""
    for _ in range(round(timeout_s / 0.02)):
        if condition():
            return
        await asyncio.sleep(0.02)
    raise AssertionError(f"timed out: {what}")


class Emulator:
    def __init__(
        self, tmp_path: Path, name: str, *flags: str, lockstep: bool = True, speed: float = 3.0
    ) -> None:
        self.port = free_udp_port()
        self.truth_path = tmp_path / f"truth-{name}.csv"
        # in lockstep --speed is a ceiling: a flight must not outrun the CLI aimed at it
        command = emulator_command(
            self.port, self.truth_path, *flags, lockstep=lockstep, speed=speed if lockstep else None
        )
        self.process = subprocess.Popen(
            command, stderr=subprocess.PIPE, stdout=subprocess.DEVNULL, text=True
        )
        self.stderr = ""
        self.stopped = False

    def stop(self) -> None:
        if self.stopped:
            return
        if self.process.poll() is None:
            self.process.terminate()
        _, self.stderr = self.process.communicate(timeout=30)
        self.stopped = True

    @property
    def truth(self) -> list[dict]:
        """The whole ground truth: the emulator is stopped first, because it flushes the
        file once a simulated second and the last rows (the disarm) may not be there yet."""
        self.stop()
        return read_csv(self.truth_path)

    def truth_so_far(self) -> list[dict]:
        """What the running emulator has flushed; its last line may be partial."""
        return read_csv(self.truth_path)


class Daemon:
    """`serve` with its own socket and log directory; `cli()` runs the real CLI against it."""

    def __init__(
        self,
        tmp_path: Path,
        vehicles: dict[str, int],
        config: str = "",
        clock: str = "vehicle",
        env: dict | None = None,
        service: str = "",
        socket: Path | None = None,
    ) -> None:
        """``service``: more keys of the service section (``workers: 2``); ``socket``:
        where the control socket goes (default: in ``tmp_path``)."""
        self.tmp_path = tmp_path
        self.socket = socket or tmp_path / "control.sock"
        lines = [
            f"service: {{clock: {clock}, control_socket: {self.socket}, "
            f"log_dir: {tmp_path / 'flights'}{', ' + service if service else ''}}}",
            "vehicles:",
        ]
        for name, port in vehicles.items():
            lines.append(f'  - {{name: {name}, connect: "udpin:127.0.0.1:{port}"}}')
        self.config = tmp_path / "daemon.yaml"
        self.config.write_text("\n".join(lines) + "\n" + config)
        self.env = {**os.environ, **(env or {})}
        self.process: subprocess.Popen | None = None
        self.stderr = ""

    def start(self, timeout_s: float = 20.0) -> Daemon:
        self.process = subprocess.Popen(
            [str(EXECUTABLE), "serve", "--config", str(self.config)],
            stderr=subprocess.PIPE,
            stdout=subprocess.DEVNULL,
            text=True,
            env=self.env,
        )
        deadline = time.monotonic() + timeout_s
        while not self._listening():  # a killed daemon's socket file may still be there
            if self.process.poll() is not None or time.monotonic() > deadline:
                raise AssertionError(f"serve did not start: {self.process.communicate()[1]}")
            time.sleep(0.05)
        return self

    def _listening(self) -> bool:
        with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as client:
            try:
                client.connect(str(self.socket))
            except OSError:
                return False
        return True

    def cli(self, *args: str, timeout_s: float = 30.0) -> subprocess.CompletedProcess:
        return subprocess.run(
            [str(EXECUTABLE), *args, "--socket", str(self.socket)],
            capture_output=True,
            text=True,
            timeout=timeout_s,
        )

    def cli_as(
        self, user: str, group: str, extra_groups: list, *args: str, timeout_s: float = 30.0
    ) -> tuple[subprocess.CompletedProcess, int]:
        """The CLI run as another user (its primary and supplementary groups given): what
        it printed, with the pid it ran as. The socket must be reachable by that user."""
        interpreter = python_for(user)
        process = subprocess.Popen(
            [interpreter, "-m", "madrc_offboard", *args, "--socket", str(self.socket)],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            user=user,
            group=group,
            extra_groups=extra_groups,
            env={**os.environ, "PYTHONPATH": str(_checkout_for_others())},
            cwd="/",
        )
        stdout, stderr = process.communicate(timeout=timeout_s)
        done = subprocess.CompletedProcess(process.args, process.returncode, stdout, stderr)
        return done, process.pid

    def status(self, vehicle: str | None = None) -> dict:
        """The daemon's status, asked over its control socket as the CLI asks it. Polls go
        this way, not through a CLI process each: ten Python start-ups a second would take
        most of a 2-core machine from the processes under test."""
        message = {"command": "status"} | ({"vehicle": vehicle} if vehicle else {})
        answer = control_socket.request(self.socket, message, timeout_s=10.0)
        assert answer["ok"], answer
        return answer

    def vehicle(self, name: str) -> dict:
        return next(v for v in self.status()["vehicles"] if v["name"] == name)

    def wait(self, predicate, timeout_s: float = 60.0, what: str = "") -> None:
        deadline = time.monotonic() + timeout_s
        while not predicate():
            if time.monotonic() > deadline:
                raise AssertionError(f"timed out waiting for {what}: {self.status()}")
            time.sleep(0.1)

    def wait_phase(self, name: str, phase: str, timeout_s: float = 60.0) -> None:
        self.wait(lambda: self.vehicle(name)["phase"] == phase, timeout_s, f"{name} {phase}")

    def stop(self, signum: int = signal.SIGTERM, timeout_s: float = 120.0) -> int:
        if self.process.poll() is None:
            self.process.send_signal(signum)
        _, self.stderr = self.process.communicate(timeout=timeout_s)
        return self.process.returncode

    def events(self) -> list[dict]:
        out = []
        for line in self.stderr.splitlines():
            try:
                out.append(json.loads(line))
            except ValueError:
                continue
        return out


def cpu_latency_holders() -> set[int]:
    """The processes that have /dev/cpu_dma_latency open: each one a PM QoS request."""
    from madrc_offboard import scheduling

    def link(fd: Path) -> str | None:
        try:
            return os.readlink(fd)
        except OSError:  # closed since it was listed (a status request's socket)
            return None

    found = set()
    for fd_dir in Path("/proc").glob("[0-9]*/fd"):
        try:
            links = [link(fd) for fd in fd_dir.iterdir()]
        except OSError:  # the process ended
            continue
        if str(scheduling.CPU_LATENCY) in links:
            found.add(int(fd_dir.parent.name))
    return found


def cpu_latency_unheld() -> int:
    """The kernel's wake-up latency limit before a test asks one: no other process's
    request may stand, or what the test asks cannot be told from it."""
    from madrc_offboard import scheduling

    limit = scheduling.cpu_latency_limit()
    assert limit is not None and limit > 0, (
        f"the wake-up latency is held at {limit} µs by {sorted(cpu_latency_holders())}: "
        "a test of the request needs none other"
    )
    return limit


def cpu_latency_released(before: int, timeout_s: float = 5.0) -> int | None:
    """The kernel's limit once it is ``before`` again (a request goes with its file), or
    as it is after ``timeout_s``."""
    from madrc_offboard import scheduling

    deadline = time.monotonic() + timeout_s
    while scheduling.cpu_latency_limit() != before and time.monotonic() < deadline:
        time.sleep(0.05)
    return scheduling.cpu_latency_limit()
