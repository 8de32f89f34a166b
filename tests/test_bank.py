"""The states a worker keeps stacked between ticks (``bank.StateBank``): what each vehicle
is stepped from is what it holds, whichever batches it is in and whatever state it made
itself between them, to the rounding of ``core.step`` alone."""

from dataclasses import replace

import numpy as np
import pytest

from madrc_offboard.bank import INITIAL_ROWS, StateBank
from madrc_offboard.config import controller_params, load_config
from madrc_offboard.control import core
from madrc_offboard.ticker import step_alone

PARAMS = replace(controller_params(load_config(None)), kalman_alongside=False)


def _leaves(state) -> list[np.ndarray]:
    out = []
    for name in core._field_names(type(state)):
        value = getattr(state, name)
        if type(value) is np.ndarray:
            out.append(value)
        elif value is not None:
            out += _leaves(value)
    return out


def _inputs(k: int, tick: int) -> tuple:
    """Vehicle k's reference and measurement at ``tick``: each its own, moving."""
    position = np.array([[0.1 * k + 0.01 * tick, -0.05 * k, -1.0 - 0.002 * tick]])
    reference = core.Reference(
        position + np.array([0.3, 0.1 * np.sin(tick + k), 0.0]),
        np.array([0.01 * k]),
        np.zeros((1, 3)),
        np.zeros((1, 3)),
    )
    fresh = np.array([(tick + k) % 7 != 0])  # now and then a sample missing
    return reference, core.Measurement(position, fresh, np.array([[0.01, -0.02, 0.01 * k]]))


def test_each_vehicle_is_stepped_from_what_it_holds_across_batches_and_growth():
    """Vehicles join (the bank grows past INITIAL_ROWS), batches take different subsets
    in different orders, one vehicle replaces its state itself (a stale hold's
    ``record_sent``), another is stepped once on floats between batches: every step
    equals ``core.step`` of that vehicle alone, on the state it holds."""
    bank = StateBank(PARAMS)
    keys = [object() for _ in range(INITIAL_ROWS + 5)]
    held = {}  # key → the state the vehicle holds (the bank's view, or its own)
    alone = {}  # key → the same vehicle stepped alone by core.step
    steps = kept_views = 0
    for tick in range(40):
        count = INITIAL_ROWS - 1 if tick < 10 else len(keys)
        for k in range(count):
            if keys[k] not in held:
                start = core.initial_state(PARAMS, np.array([[0.1 * k, 0.0, -1.0]]))
                held[keys[k]] = alone[keys[k]] = start
        batch = list(range(count)) if tick % 2 == 0 else list(range(count - 1, -1, -3))
        if tick == 15:  # vehicle 2 makes a state of its own
            own = core.record_sent(
                held[keys[2]], np.zeros(1), np.zeros(1), np.zeros(1), np.array([9.0])
            )
            held[keys[2]] = own
            alone[keys[2]] = core.record_sent(
                alone[keys[2]], np.zeros(1), np.zeros(1), np.zeros(1), np.array([9.0])
            )
        if tick == 21:  # vehicle 4 alone on floats, outside the bank
            reference, measurement = _inputs(4, tick)
            held[keys[4]], _ = step_alone((PARAMS, held[keys[4]], reference, measurement, None))
            alone[keys[4]] = core.step(PARAMS, alone[keys[4]], reference, measurement, None)[0]
            batch = [k for k in batch if k != 4]
        calls = [(PARAMS, held[keys[k]], *_inputs(k, tick), None) for k in batch]
        before = {k: held[keys[k]] for k in batch}
        was_view = {
            k: id(keys[k]) in bank.rows and before[k] is bank.views[bank.rows[id(keys[k])]]
            for k in batch
        }
        capacity = len(bank.views)
        results = bank.step([keys[k] for k in batch], calls)
        steps += len(batch)
        grown = len(bank.views) != capacity  # every view made anew
        for k, call, (state, floats) in zip(batch, calls, results, strict=True):
            expected, command, telemetry = core.step(PARAMS, alone[keys[k]], call[2], call[3], None)
            np.testing.assert_allclose(
                floats, core.sent_and_logged(command, telemetry)[0], rtol=1e-9, atol=1e-12
            )
            for got, want in zip(_leaves(state), _leaves(expected), strict=True):
                np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-12)
            if was_view[k] and not grown:
                assert state is before[k]  # the same view, its values the new ones
                kept_views += 1
            held[keys[k]] = state
            alone[keys[k]] = expected
    assert len(bank.views) >= len(keys)
    # all but each vehicle's first step here, the steps after the growth and after a
    # vehicle's own state: stepped in place, the same view handed back
    assert kept_views >= steps - 2 * len(keys) - 4, (kept_views, steps)


def test_a_batch_whose_step_raises_leaves_each_vehicles_state_as_it_held_it():
    """Inputs that make the batch's core step raise (the ticker then steps each alone):
    every row still holds the state its vehicle held, and the next batch steps on from
    it as ``core.step`` alone does."""
    bank = StateBank(PARAMS)
    keys = [object() for _ in range(3)]
    states = [core.initial_state(PARAMS, np.array([[0.1 * k, 0.0, -1.0]])) for k in range(3)]
    first = bank.step(keys, [(PARAMS, states[k], *_inputs(k, 0), None) for k in range(3)])
    held = [state for state, _ in first]
    alone = [core.step(PARAMS, states[k], *_inputs(k, 0), None)[0] for k in range(3)]
    kept = [[leaf.copy() for leaf in _leaves(state)] for state in held]
    bad = core.Measurement(np.zeros((1, 2)), np.ones(1, bool))  # stacks, then cannot step
    broken = [(PARAMS, held[k], _inputs(k, 1)[0], bad, None) for k in range(3)]
    with pytest.raises(ValueError):
        bank.step(keys, broken)
    for state, leaves in zip(held, kept, strict=True):
        for got, want in zip(_leaves(state), leaves, strict=True):
            np.testing.assert_array_equal(got, want)
    results = bank.step(keys, [(PARAMS, held[k], *_inputs(k, 2), None) for k in range(3)])
    for k, (state, _) in enumerate(results):
        expected = core.step(PARAMS, alone[k], *_inputs(k, 2), None)[0]
        for got, want in zip(_leaves(state), _leaves(expected), strict=True):
            np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-12)
