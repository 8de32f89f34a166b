"""A small progress bar on stderr: redrawn in place on a terminal, one line per step otherwise."""

from __future__ import annotations

import sys
import time
from typing import TextIO

BAR_WIDTH = 28


class ProgressBar:
    def __init__(self, total: int, stream: TextIO | None = None) -> None:
        self.total = total
        self.done = 0
        self.stream = stream if stream is not None else sys.stderr
        self.started = time.perf_counter()
        self.interactive = self.stream.isatty()

    def __call__(self, label: str) -> None:
        """Report that the step called ``label`` starts."""
        self._draw(label)
        self.done = min(self.done + 1, self.total)

    def finish(self, label: str = "done") -> None:
        self.done = self.total
        self._draw(label)
        if self.interactive:
            self.stream.write("\n")
        self.stream.flush()

    def _draw(self, label: str) -> None:
        filled = round(BAR_WIDTH * self.done / max(self.total, 1))
        bar = "#" * filled + "-" * (BAR_WIDTH - filled)
        elapsed = time.perf_counter() - self.started
        line = f"[{bar}] {self.done:2d}/{self.total} {elapsed:5.1f}s {label}"
        if self.interactive:
            self.stream.write("\r\033[K" + line)
        else:
            self.stream.write(line + "\n")
        self.stream.flush()
