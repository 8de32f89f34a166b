"""SIGTERM and SIGINT for `serve` and `fly`: the first one starts a landing, the
second one is logged and does not abandon it (SIGKILL does)."""

from __future__ import annotations

import asyncio
import signal
from collections.abc import Callable

import structlog

log = structlog.get_logger("madrc_offboard")
STOP_SIGNALS = (signal.SIGTERM, signal.SIGINT)


def stop_on_signals(loop: asyncio.AbstractEventLoop, stop: asyncio.Event) -> Callable[[], None]:
    """Set ``stop`` on SIGTERM or SIGINT; returns what puts the previous handlers back.

    Python-level handlers rather than ``loop.add_signal_handler``: asyncio restores
    SIG_DFL when its loop closes, and for the daemon a second SIGTERM in that window
    would kill it before it exits cleanly — it ends with ``ignore_stop_signals``.
    """

    def on_signal(signum: int) -> None:
        if stop.is_set():
            log.warning("already_stopping", signal=signal.Signals(signum).name)
        stop.set()

    previous = {signum: signal.getsignal(signum) for signum in STOP_SIGNALS}
    for signum in STOP_SIGNALS:
        signal.signal(signum, lambda s, _frame: loop.call_soon_threadsafe(on_signal, s))

    def restore() -> None:
        for signum, handler in previous.items():
            signal.signal(signum, handler)

    return restore


def ignore_stop_signals() -> None:
    """Stopped already: a late SIGTERM has nothing left to do."""
    for signum in STOP_SIGNALS:
        signal.signal(signum, signal.SIG_IGN)
