"""The oscillation guard's detector (issue 8), pure: its thresholds against the study's
flights (none may trip) and against the bring-up issue's vehicle (it must, soon)."""

import math
from dataclasses import replace

import numpy as np
import pytest

from madrc_offboard.config import load_config
from madrc_offboard.oscillation import OscillationLimits, OscillationWatch, observe
from madrc_offboard.study import scenarios
from madrc_offboard.study.simulate import simulate
from madrc_offboard.supervisor import oscillation_limits

CONFIG = load_config(None)
LIMITS = oscillation_limits(CONFIG.safety)
STEP_S = 1.0 / CONFIG.controller.rate_hz
# the issue's vehicle: T 0.15 s, τ 0.20 s, mass 30 % above the thrust map's, drag 0.3 /s,
# heading −60°
ISSUE_VEHICLE = {
    "mass_kg": np.array([0.897]),
    "attitude_time_constant_s": np.array([0.15]),
    "attitude_delay_s": np.array([0.20]),
    "linear_drag_per_s": 0.3,
}
ISSUE_YAW_RAD = math.radians(-60.0)


def _run(time_s, roll_rad, pitch_rad, limits=LIMITS):
    """The detector over one trace: (first trip time or None, largest RMS in rad,
    most reversals, largest RMS at a tick with the reversal threshold reached)."""
    watch = OscillationWatch()
    trip, rms_max, reversals_max, rms_at_reversals = None, 0.0, 0, 0.0
    for t, roll, pitch in zip(time_s, roll_rad, pitch_rad, strict=True):
        watch, verdict = observe(watch, float(t), (float(roll), float(pitch)), limits)
        rms_max = max(rms_max, verdict.tilt_rms_rad)
        reversals_max = max(reversals_max, verdict.reversals)
        if verdict.reversals >= limits.reversals:
            rms_at_reversals = max(rms_at_reversals, verdict.tilt_rms_rad)
        if verdict.tripped and trip is None:
            trip = float(t)
    return trip, rms_max, reversals_max, rms_at_reversals


@pytest.fixture(scope="module")
def study_batch():
    """Every study scenario (the ramps, the raw step, the disturbance) on the nominal
    vehicle and the eight mismatch corners, flown by MADRC with the default config."""
    runs = tuple(
        (s, m) for s in scenarios.SCENARIOS for m in (scenarios.NOMINAL, *scenarios.CORNERS)
    )
    return runs, scenarios.fly(CONFIG, scenarios.controller_for(CONFIG, "MADRC"), runs)


def test_nothing_the_study_flies_trips_it(study_batch):
    runs, batch = study_batch
    trace = batch.trace
    worst_reversals, worst_rms, worst_run = 0, 0.0, ""
    for i, (scenario, mismatch) in enumerate(runs):
        trip, rms_max, reversals_max, _ = _run(
            trace.time_s, trace.command_roll_rad[:, i], trace.command_pitch_rad[:, i]
        )
        assert trip is None, f"{scenario.name} {mismatch.label} tripped at {trip:.2f} s"
        if reversals_max > worst_reversals:
            worst_reversals, worst_run = reversals_max, f"{scenario.name} {mismatch.label}"
        worst_rms = max(worst_rms, rms_max)
    print(
        f"study, {len(runs)} flights: at most {worst_reversals} reversals ({worst_run}) against "
        f"{LIMITS.reversals}; tilt RMS at most {math.degrees(worst_rms):.1f}° (limit "
        f"{math.degrees(LIMITS.tilt_rms_rad):.0f}°, reached only with fewer reversals)"
    )
    # measured: 2 reversals (the raw step and the 2 m/s ramp on a slow, delayed corner:
    # accelerate, brake) — the threshold (5) is three above anything the study flies
    assert worst_reversals <= LIMITS.reversals - 2


def test_the_issues_vehicle_trips_it_within_a_few_seconds():
    """The unit ramp on the bring-up issue's vehicle limit-cycles (the pure core against
    the pure plant, as the study flies): the guard trips within 4 s of the ramp's start
    (measured 3.4 s)."""
    ramp = scenarios.SCENARIO_BY_NAME["ramp_1"]
    runs = ((ramp, scenarios.NOMINAL),)
    plant_params = replace(scenarios.plant_for(CONFIG, runs), **ISSUE_VEHICLE)
    start_tick = round(scenarios.PREROLL_S / STEP_S)
    ticks = start_tick + round(10.0 / STEP_S)
    reference = scenarios.reference(ramp, (np.arange(ticks) - start_tick) * STEP_S)
    trace = simulate(
        scenarios.controller_for(CONFIG, "MADRC"),
        plant_params,
        reference[:, None, :],
        scenarios.START_NED_M,
        CONFIG.simulation.seed,
        yaw_rad=ISSUE_YAW_RAD,
    )
    ramp_start_s = float(trace.time_s[start_tick])
    # it really limit-cycles: 15 cm past the goal and more, the tilt swinging widely
    assert trace.position_ned_m[start_tick:, 0, 0].max() > 1.15
    trip, _, _, _ = _run(trace.time_s, trace.command_roll_rad[:, 0], trace.command_pitch_rad[:, 0])
    assert trip is not None
    before = (trace.time_s >= trip - 2.0) & (trace.time_s < trip)
    tilt_std = math.degrees(
        math.sqrt(
            np.var(trace.command_roll_rad[before, 0]) + np.var(trace.command_pitch_rad[before, 0])
        )
    )
    print(
        f"issue vehicle: tripped {trip - ramp_start_s:.2f} s after the ramp, tilt std {tilt_std:.1f}°"
    )
    assert trip - ramp_start_s < 4.0
    assert tilt_std > 10.0


def _tilts(time_s, roll_rad, pitch_rad=None):
    return time_s, roll_rad, np.zeros_like(roll_rad) if pitch_rad is None else pitch_rad


T = np.arange(0.0, 20.0, STEP_S)


def test_a_steady_lean_is_no_oscillation():
    """Leaning into a steady wind (or an attitude zero-drift): a constant tilt, however
    large, has no RMS about its mean and no reversal."""
    assert _run(*_tilts(T, np.full_like(T, math.radians(20.0))))[0] is None


def test_a_wide_fast_swing_trips_and_a_small_one_does_not():
    swing = np.sin(2.0 * math.pi * T)  # a 1 s period, as the issue's limit cycle
    trip, *_ = _run(*_tilts(T, math.radians(20.0) * swing, math.radians(-12.0) * swing))
    assert trip is not None and trip < 3.0
    # the hover jitter of a lightly damped vehicle: below the band, never counted
    small = _run(*_tilts(T, math.radians(0.8 * CONFIG.safety.oscillation_band_deg) * swing))
    assert small[0] is None and small[2] == 0


def test_a_slow_sine_reference_and_a_hard_manoeuvre_do_not_trip():
    # a sine reference at Ω 1 rad/s five times as hard as the sine mission's (±30° of tilt
    # against its ±6°): one reversal every π s
    slow = _run(*_tilts(T, math.radians(30.0) * np.sin(T)))
    assert slow[0] is None and slow[2] < LIMITS.reversals
    # a step flown at the tilt limit: accelerate, brake, done
    hard = np.where(T < 5.0, 0.0, np.where(T < 5.8, 0.5, np.where(T < 6.6, -0.5, 0.0)))
    assert _run(*_tilts(T, hard))[0] is None


def test_the_limits_refuse_nonsense():
    with pytest.raises(ValueError, match="window_s"):
        OscillationLimits(0.0, 0.1, 0.1, 4)
    with pytest.raises(ValueError, match="reversals"):
        OscillationLimits(4.0, 0.1, 0.1, 0)
