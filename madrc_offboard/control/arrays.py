"""Small-array forms of numpy's stack and clip for the core's hot path.

A tick for one vehicle handles arrays of 1-30 numbers, where numpy's per-call overhead
is the cost: ``np.stack`` of three (1,) arrays takes ~8 µs and ``np.clip`` ~5 µs, the
forms below ~2.5 µs and ~1.5 µs, for the same values (NaN passes through both)."""

from __future__ import annotations

import numpy as np


def columns(*arrays: np.ndarray) -> np.ndarray:
    """``np.stack(arrays, axis=-1)`` for arrays of one shape."""
    first = np.asarray(arrays[0])
    out = np.empty((*first.shape, len(arrays)))
    for index, values in enumerate(arrays):
        out[..., index] = values
    return out


def clip(values, low, high) -> np.ndarray:
    """``np.clip(values, low, high)`` (low ≤ high)."""
    return np.minimum(np.maximum(values, low), high)
