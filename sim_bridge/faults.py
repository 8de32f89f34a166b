"""One direction of a faulty radio link, in simulated time.

Datagrams go in with ``push(data, now_s)`` and come out of ``pop_due(now_s)``
when their time has come — late (latency, jitter), twice (duplication), behind
later ones (reordering), with a flipped byte (corruption), or never (loss,
blackout windows). Pure apart from its own seeded random generator: no sockets,
no clocks, so the emulator's lockstep and real-time modes see the same faults.
"""

from __future__ import annotations

import heapq
import itertools
from dataclasses import dataclass, field

import numpy as np

from .scenario import Blackout, LinkDirection

REORDER_HOLD_S = 0.05  # a reordered datagram is held this much longer than its neighbours


@dataclass
class LinkStats:
    offered: int = 0
    delivered: int = 0
    lost: int = 0
    blacked_out: int = 0
    duplicated: int = 0
    reordered: int = 0
    corrupted: int = 0


@dataclass
class FaultyChannel:
    spec: LinkDirection
    blackouts: tuple[Blackout, ...]
    rng: np.random.Generator
    stats: LinkStats = field(default_factory=LinkStats)
    _queue: list = field(default_factory=list)
    _order: itertools.count = field(default_factory=itertools.count)
    _last_release_s: float = 0.0

    _ready: list = field(default_factory=list)

    def __post_init__(self) -> None:
        s = self.spec
        # a fault-free channel only passes datagrams on: no clock, no queue, no draws
        self._transparent = not (
            self.blackouts
            or s.loss
            or s.latency_ms
            or s.jitter_ms
            or s.duplicate
            or s.reorder
            or s.corrupt
        )

    @property
    def transparent(self) -> bool:
        """No faults: every datagram passes at once."""
        return self._transparent

    @property
    def holds_back(self) -> bool:
        """Datagrams are queued for later (latency, reordering): ``pop_due`` may release some."""
        return bool(self._queue)

    @property
    def holds_any(self) -> bool:
        """Anything pushed and not popped yet: else ``pop_due`` returns nothing, whenever."""
        return bool(self._ready or self._queue)

    def in_blackout(self, now_s: float) -> bool:
        return any(b.start_s <= now_s < b.start_s + b.duration_s for b in self.blackouts)

    def push(self, data: bytes, now_s: float) -> None:
        self.stats.offered += 1
        if self._transparent:
            self._ready.append(data)
            return
        if self.in_blackout(now_s):
            self.stats.blacked_out += 1
            return
        if self.spec.loss and self.rng.random() < self.spec.loss:
            self.stats.lost += 1
            return
        copies = 1
        if self.spec.duplicate and self.rng.random() < self.spec.duplicate:
            copies = 2
            self.stats.duplicated += 1
        for _ in range(copies):
            self._schedule(self._maybe_corrupt(data), now_s)

    def _maybe_corrupt(self, data: bytes) -> bytes:
        if not (self.spec.corrupt and data and self.rng.random() < self.spec.corrupt):
            return data
        self.stats.corrupted += 1
        flipped = bytearray(data)
        index = int(self.rng.integers(len(flipped)))
        flipped[index] ^= 1 << int(self.rng.integers(8))
        return bytes(flipped)

    def _schedule(self, data: bytes, now_s: float) -> None:
        delay_s = self.spec.latency_ms / 1000.0
        if self.spec.jitter_ms:
            delay_s += self.rng.random() * self.spec.jitter_ms / 1000.0
        # Jitter alone keeps the order, as a real link's queue does; reordering is its own fault.
        release_s = max(now_s + delay_s, self._last_release_s)
        self._last_release_s = release_s
        if self.spec.reorder and self.rng.random() < self.spec.reorder:
            release_s += REORDER_HOLD_S
            self.stats.reordered += 1
        heapq.heappush(self._queue, (release_s, next(self._order), data))

    def pop_due(self, now_s: float) -> list[bytes]:
        if self._transparent:
            due, self._ready = self._ready, []
            self.stats.delivered += len(due)
            return due
        due = []
        while self._queue and self._queue[0][0] <= now_s + 1e-12:
            due.append(heapq.heappop(self._queue)[2])
        self.stats.delivered += len(due)
        return due
