"""Test helpers: `madrc-offboard serve` and its CLI as real processes, emulators beside it."""

from __future__ import annotations

import asyncio
import json
import os
import signal
import socket
import subprocess
import time
from pathlib import Path

from flights import EXECUTABLE, emulator_command, free_udp_port, read_csv

from madrc_offboard import control_socket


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
    ) -> None:
        """``service``: more keys of the service section (``workers: 2``)."""
        self.tmp_path = tmp_path
        self.socket = tmp_path / "control.sock"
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
