"""An asyncio event loop on a simulated clock: ``loop.time()`` jumps to the next timer
whenever nothing is ready, so a schedule of 20 ms periods runs in microseconds and every
interval the code under test chose is measured exactly, free of the machine's timer
jitter (a 2-core VM's ``sleep(5 ms)`` comes back up to 15 ms late in bursts).

Sockets and pipes still work (the selector is polled without blocking); time only moves
when the loop would otherwise wait."""

from __future__ import annotations

import asyncio
import selectors


class _AdvancingSelector(selectors.DefaultSelector):
    def __init__(self, loop: VirtualTimeLoop) -> None:
        super().__init__()
        self._loop = loop

    def select(self, timeout=None):
        events = super().select(0)
        if not events and timeout:  # nothing ready: the clock moves to the next timer
            self._loop.now += timeout
        return events


class VirtualTimeLoop(asyncio.SelectorEventLoop):
    def __init__(self) -> None:
        self.now = 1000.0
        super().__init__(_AdvancingSelector(self))

    def time(self) -> float:
        return self.now

    def spend(self, seconds: float) -> None:
        """A callback that takes ``seconds`` of (simulated) CPU time."""
        self.now += seconds


def run(coroutine):
    """``asyncio.run`` on a VirtualTimeLoop."""
    with asyncio.Runner(loop_factory=VirtualTimeLoop) as runner:
        return runner.run(coroutine)
