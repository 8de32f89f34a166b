"""structlog for the service: JSON lines under systemd (journald) or when piped, readable
on a terminal; always on stderr. One event per state change, never one per tick."""

from __future__ import annotations

import logging
import os
import sys

import structlog


def configure(level: str = "info") -> None:
    json_lines = bool(os.environ.get("JOURNAL_STREAM")) or not sys.stderr.isatty()
    renderer = (
        structlog.processors.JSONRenderer()
        if json_lines
        else structlog.dev.ConsoleRenderer(colors=sys.stderr.isatty())
    )
    structlog.configure(
        processors=[
            structlog.contextvars.merge_contextvars,
            structlog.processors.add_log_level,
            structlog.processors.TimeStamper(fmt="iso", utc=True),
            renderer,
        ],
        wrapper_class=structlog.make_filtering_bound_logger(logging.getLevelName(level.upper())),
        # an event and its newline in one write: the main process and its workers share
        # this stderr, and print()'s two writes let another's event in between (1 096 of
        # 12 000 lines were not JSON, from 4 processes: tests/test_logs.py)
        logger_factory=structlog.WriteLoggerFactory(file=sys.stderr),
        cache_logger_on_first_use=False,
    )
