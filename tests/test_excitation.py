"""The identification flight's excitation programme and its box rules (pure)."""

import math

import numpy as np
import pytest

from madrc_offboard.identify import excitation as exc

H = 0.02
HOVER_SPECIFIC_M_S2 = 9.81


BOX = exc.Box()


def _run(programme, excursions, box=BOX, budget_s=math.inf):
    """advance() over a sequence of excursions (m); the offsets and the final progress."""
    progress = exc.Progress()
    offsets = []
    for excursion in excursions:
        progress, o = exc.advance(
            programme, box, progress, H, excursion, HOVER_SPECIFIC_M_S2, budget_s
        )
        offsets.append(o)
    return progress, offsets


def test_default_programme_keeps_to_the_issues_bounds():
    programme = exc.default_programme()
    levels = programme.levels
    attitude = [max(abs(lv.roll_rad), abs(lv.pitch_rad)) for lv in levels]
    assert max(attitude) == pytest.approx(math.radians(4.0))
    assert max(attitude) <= math.radians(5.0)
    # each attitude level held long enough for T + τ = 0.45 s at the slowest, to settle
    for lv in levels:
        if lv.roll_rad or lv.pitch_rad:
            assert lv.duration_s >= 0.6
        if lv.thrust_share:
            assert abs(lv.thrust_share) == pytest.approx(0.08)
            assert 0.5 <= lv.duration_s <= 1.0
    # every axis excited, with both signs, and each doublet nets to zero
    for segment, key in (("roll", "roll_rad"), ("pitch", "pitch_rad"), ("thrust", "thrust_share")):
        values = [getattr(lv, key) for lv in levels if lv.segment == segment]
        assert min(values) < 0 < max(values)
        for group in {lv.group for lv in levels if lv.segment == segment}:
            members = [lv for lv in levels if lv.group == group]
            assert sum(getattr(lv, key) * lv.duration_s for lv in members) == pytest.approx(0.0)
    # excites only one axis at a time: the fit can separate them
    for lv in levels:
        assert sum(bool(v) for v in (lv.roll_rad, lv.pitch_rad, lv.thrust_share)) <= 1
    assert programme.duration_s == pytest.approx(27.0)


def test_levels_over_five_degrees_are_refused():
    with pytest.raises(ValueError, match="at most 5°"):
        exc.Programme((exc.Level("roll", math.radians(6.0), 0.0, 0.0, 1.0, 0),))
    with pytest.raises(ValueError, match="0 < resume_m < pause_m < abort_m"):
        exc.Box(pause_m=0.6, abort_m=0.5)


def test_offsets_follow_the_programme_in_control_time():
    programme = exc.default_programme()
    ticks = round(programme.duration_s / H)
    progress, offsets = _run(programme, [0.0] * (ticks + 2))
    assert progress.verdict == exc.DONE and progress.pauses == 0
    roll = np.array([o.roll_rad for o in offsets])
    thrust = np.array([o.specific_thrust_m_s2 for o in offsets])
    # the first roll edge comes after the quiet hover, at 3 s
    first = int(np.argmax(roll != 0.0))
    assert first * H == pytest.approx(exc.QUIET_HOVER_S, abs=H)
    assert roll[first] == pytest.approx(math.radians(4.0))
    # the thrust offset is its share of the hover specific thrust
    assert np.max(np.abs(thrust)) == pytest.approx(0.08 * HOVER_SPECIFIC_M_S2)
    assert {o.segment for o in offsets[:-2]} == {"hover", "roll", "pitch", "thrust"}
    # each level lasts its whole number of periods: 40 at +4°, then 40 at −4° (0.8 s)
    edges = np.flatnonzero(np.diff(roll) != 0.0) + 1
    assert np.diff(edges)[:3].tolist() == [40, 40, 60]
    assert offsets[ticks - 1].segment == "thrust" and offsets[ticks] == exc.NO_OFFSETS
    assert offsets[-1] == exc.NO_OFFSETS


def test_a_straying_vehicle_pauses_the_doublet_and_it_starts_again_once_back():
    programme = exc.default_programme()
    box = exc.Box()
    into_doublet = round((exc.QUIET_HOVER_S + 1.0) / H)  # in the −4° half of the first
    excursions = [0.0] * into_doublet + [0.4] * 10 + [0.2] * 10 + [0.1] * 5
    progress, offsets = _run(programme, excursions, box)
    assert progress.pauses == 1 and not progress.paused
    paused = offsets[into_doublet : into_doublet + 20]
    assert all(o.segment == exc.PAUSED and o.roll_rad == 0.0 for o in paused)
    # back within resume_m: the doublet again from its start (+4°), not its second half
    resumed = offsets[into_doublet + 20]
    assert resumed.roll_rad == pytest.approx(math.radians(4.0))
    assert progress.programme_s == pytest.approx(exc.QUIET_HOVER_S + 5 * H)


def test_leaving_the_box_aborts_and_the_budget_ends_it():
    programme = exc.default_programme()
    progress, offsets = _run(programme, [0.0] * 10 + [0.51] + [0.0] * 5)
    assert progress.verdict == exc.ABORT and "1 m box" in progress.reason
    assert all(o == exc.NO_OFFSETS for o in offsets[10:])
    progress, _ = _run(programme, [0.4] * 200, budget_s=2.0)
    assert progress.verdict == exc.DONE and "budget" in progress.reason
    assert progress.largest_excursion_m == pytest.approx(0.4)


def test_the_drag_pass_runs_along_the_heading_about_the_hover_point_and_ends_on_it():
    from madrc_offboard.identify.flight import drag_pass
    from madrc_offboard.mission import Hold, Ramp

    hover = np.array([1.0, -2.0, -1.5])
    mission = drag_pass(hover, math.radians(-60.0), 0.35, 0.4, 2)
    ramps = [s for s in mission.segments if isinstance(s, Ramp)]
    assert len(ramps) == 5 and isinstance(mission.segments[-1], Hold)
    points = np.array([r.to_ned_m for r in ramps]) - hover
    forward = np.array([math.cos(math.radians(-60.0)), math.sin(math.radians(-60.0)), 0.0])
    np.testing.assert_allclose(points[:4], np.outer([0.35, -0.35, 0.35, -0.35], forward))
    np.testing.assert_allclose(points[4], 0.0, atol=1e-12)
    assert {r.speed_m_s for r in ramps} == {0.4} and not mission.land
