"""The controller states of a worker's vehicles kept stacked between ticks (issue 9).

A batch's ``core.step`` takes every vehicle's state as one stacked ControllerState.
Stacked afresh each tick (``core.stack``) and taken back vehicle by vehicle
(``core.take``), the states cost more than the step: 204 µs to stack three inputs of
50 vehicles and 279 µs to take 50 states back, where the step of all 50 is 234 µs
(warm, best of 7). A ``StateBank`` keeps one parameter set's states as rows of one
stacked state instead: a batch gathers its rows once per field (19 of them), steps them,
and writes the new rows back, and each vehicle holds a view of its own row — the same
object tick after tick, whose values the next step of its batch replaces.

A vehicle whose state is not its row's view (its first tick here, or a state it made
itself: a guard's reseed, a stale hold's ``record_sent``, a step on floats) has that
state copied into its row first, so what a vehicle holds is always what is stepped.
This is the shell's: ``core.step`` stays pure, and reads its inputs before the bank
writes into them.
"""

from __future__ import annotations

import numpy as np

from .control import core

INITIAL_ROWS = 8  # grown by doubling: rows are never moved between vehicles


class StateBank:
    """The rows of one parameter set's vehicles, by a key of the caller's (a vehicle)."""

    def __init__(self, params: core.ControllerParams) -> None:
        self.params = params
        self.stacked: core.ControllerState | None = None  # capacity rows
        self.rows: dict[int, int] = {}  # id(key) → row
        self.views: list[core.ControllerState] = []  # row → the view its vehicle holds
        self._next_row = 0

    def forget(self, key) -> None:
        """``key`` is gone (its row is not given to another: a worker's vehicles are few)."""
        self.rows.pop(id(key), None)

    def step(self, keys: list, calls: list) -> list:
        """The core steps of ``calls`` (``core.step`` arguments, all of this bank's
        parameters), vehicle ``keys[i]`` for ``calls[i]``, in one ``core.step``: each
        vehicle's (state, floats) as ``ticker.step_alone`` gives them — its state the
        view of its row. Raises what the step raised (the bank then holds the inputs)."""
        rows = np.array([self._row_of(key, call[1]) for key, call in zip(keys, calls, strict=True)])
        excitations = [call[4] for call in calls]
        if all(e is None for e in excitations):
            excitation = None
        else:
            excitation = core.stack(
                [core.no_excitation(1) if e is None else e for e in excitations]
            )
        state, command, telemetry = core.step(
            self.params,
            _gathered(self.stacked, rows),
            core.stack([call[2] for call in calls]),
            core.stack([call[3] for call in calls]),
            excitation,
        )
        floats = core.sent_and_logged(command, telemetry)
        _scatter(self.stacked, rows, state)
        views = self.views
        return [(views[row], row_floats) for row, row_floats in zip(rows, floats, strict=True)]

    def _row_of(self, key, state: core.ControllerState) -> int:
        """``key``'s row, with ``state`` in it: copied in unless it is the row's view."""
        row = self.rows.get(id(key))
        if row is None:
            row = self.rows[id(key)] = self._next_row
            self._next_row += 1
            if row >= len(self.views):
                self._grow(row + 1, state)
        elif state is self.views[row]:
            return row
        _put(self.stacked, row, state)
        return row

    def _grow(self, needed: int, like: core.ControllerState) -> None:
        """Room for ``needed`` rows (doubled): new arrays, so every view is made anew —
        a vehicle still holding an old one has it copied back in at its next step."""
        capacity = max(INITIAL_ROWS, 2 * len(self.views), needed)
        old = self.stacked
        self.stacked = _allocated(like, capacity)
        if old is not None:
            _put_block(self.stacked, old, len(self.views))
        self.views = [core.take(self.stacked, row) for row in range(capacity)]


def _allocated(like, capacity: int):
    """A stacked dataclass of ``capacity`` rows shaped as ``like`` (N = 1), all zeros."""
    return _mapped(like, lambda value: np.zeros((capacity, *value.shape[1:]), value.dtype))


def _gathered(stacked, rows: np.ndarray):
    """The rows ``rows`` of ``stacked``, copied (the step's input: the bank's own arrays
    are written after it)."""
    return _mapped(stacked, lambda value: value.take(rows, axis=0))


def _put(stacked, row: int, state) -> None:
    """Row ``row`` of ``stacked`` := ``state`` (N = 1), field by field."""

    def write(target, source):
        target[row] = source[0]

    _written(stacked, state, write)


def _put_block(stacked, old, count: int) -> None:
    """The first ``count`` rows of ``stacked`` := ``old``'s."""

    def write(target, source):
        target[:count] = source[:count]

    _written(stacked, old, write)


def _scatter(stacked, rows: np.ndarray, state) -> None:
    """Rows ``rows`` of ``stacked`` := ``state``'s (stacked in the same order)."""

    def write(target, source):
        target[rows] = source

    _written(stacked, state, write)


def _mapped(item, function):
    """``item`` (a dataclass of arrays, nested ones stacked too) with ``function`` of each
    array in its place; None stays None."""
    values = {}
    for name in core._field_names(type(item)):
        value = getattr(item, name)
        if value is None:
            values[name] = None
        elif type(value) is np.ndarray:
            values[name] = function(value)
        else:
            values[name] = _mapped(value, function)
    return core._made(type(item), values)


def _written(target, source, write) -> None:
    """``write(target's array, source's array)`` for each field of ``target``, nested
    ones too."""
    for name in core._field_names(type(target)):
        value = getattr(target, name)
        if value is None:
            continue
        if type(value) is np.ndarray:
            write(value, getattr(source, name))
        else:
            _written(value, getattr(source, name), write)
