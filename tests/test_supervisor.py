"""The safety rules as a pure function: a Situation in, actions out — no sockets, no loop."""

import math
from dataclasses import replace

import numpy as np
import pytest

from madrc_offboard.config import load_config
from madrc_offboard.mavlink import mavlink
from madrc_offboard.supervisor import (
    HOVER_IN_FLUX,
    Do,
    Ending,
    Phase,
    Situation,
    Watch,
    on_ground,
    supervise,
)

CONFIG = load_config(None)
SAFETY, FLIGHT = CONFIG.safety, CONFIG.flight
OURS = 6 << 16  # PX4 OFFBOARD


def _flying(**changes) -> Situation:
    situation = Situation(
        clock_s=10.0,
        phase=Phase.FLYING,
        link_up=True,
        armed=True,
        armed_confirmed=True,
        custom_mode=OURS,
        our_mode=OURS,
        position_age_s=0.02,
        position_ned_m=np.array([0.0, 0.0, -1.0]),
        velocity_ned_m_s=np.zeros(3),
        landed_state=mavlink.MAV_LANDED_STATE_IN_AIR,
        reference_position_ned_m=np.array([0.0, 0.0, -1.0]),
        reference_idle=True,
        ground_down_m=0.0,
    )
    return replace(situation, **changes)


def _do(situation: Situation, watch: Watch | None = None) -> list:
    actions = supervise(situation, watch or Watch(), SAFETY, FLIGHT)[1]
    return [(a.do, a.ending) for a in actions]


def test_a_healthy_hover_needs_nothing():
    assert _do(_flying()) == []


def test_a_lost_link_ends_the_flight_and_releases_it():
    (action,) = supervise(_flying(link_up=False), Watch(), SAFETY, FLIGHT)[1]
    assert (action.do, action.ending, action.release) == (Do.FINISH, Ending.LINK_LOST, True)
    assert f"{SAFETY.link_lost_s:g} s" in action.reason


def test_leaving_our_mode_is_not_fought():
    assert _do(_flying(custom_mode=4 << 16 | 3 << 24)) == [(Do.FINISH, Ending.PILOT_TOOK_OVER)]


def test_disarmed_in_the_air_is_disarmed_and_on_the_ground_landed():
    assert _do(_flying(armed=False)) == [(Do.FINISH, Ending.DISARMED)]
    down = _flying(
        phase=Phase.LANDING,
        armed=False,
        landed_state=mavlink.MAV_LANDED_STATE_ON_GROUND,
        position_ned_m=np.zeros(3),
    )
    assert _do(down) == [(Do.FINISH, Ending.LANDED)]
    # our own disarm after touchdown: the touchdown's procedure ends the flight
    assert _do(replace(down, phase=Phase.TOUCHDOWN)) == []


def test_a_stale_position_holds_then_hands_over_then_resumes():
    assert _do(_flying(position_age_s=SAFETY.stale_position_s + 0.02)) == [(Do.STALE_HOLD, None)]
    holding = _flying(phase=Phase.STALE_HOLD, position_age_s=SAFETY.stale_position_s + 0.1)
    assert _do(holding) == []
    late = replace(holding, position_age_s=SAFETY.stale_land_s + 0.02)
    assert _do(late) == [(Do.HAND_OVER, None), (Do.FINISH, Ending.POSITION_LOST)]
    assert _do(replace(holding, position_age_s=0.0)) == [(Do.RESUME, None)]


def test_a_position_lost_while_a_gust_is_compensated_goes_to_the_autopilot():
    """Not a blind hold on a hover thrust off its steady value: that is a gust's
    compensation, which the hold would go on giving after the gust has gone."""
    lost = _flying(position_age_s=SAFETY.stale_position_s + 0.02)
    for change in (HOVER_IN_FLUX + 0.01, -HOVER_IN_FLUX - 0.01):
        gusty = replace(lost, hover_thrust_change=change)
        assert _do(gusty) == [(Do.HAND_OVER, None), (Do.FINISH, Ending.POSITION_LOST)]
        reason = supervise(gusty, Watch(), SAFETY, FLIGHT)[1][1].reason
        assert "off its steady value" in reason and f"{100 * change:+.0f} %" in reason
    # a κ still being learnt is held; so is a position that is only late
    assert _do(replace(lost, hover_thrust_change=HOVER_IN_FLUX - 0.01)) == [(Do.STALE_HOLD, None)]
    late = _flying(position_age_s=SAFETY.stale_position_s - 0.02, hover_thrust_change=0.5)
    assert _do(late) == []


def test_the_geofence_holds_then_lands():
    outside = _flying(position_ned_m=np.array([SAFETY.geofence_max_ned_m[0] + 0.1, 0.0, -1.0]))
    watch, actions = supervise(outside, Watch(), SAFETY, FLIGHT)
    assert [(a.do, a.ending) for a in actions] == [(Do.GEOFENCE_HOLD, Ending.GEOFENCE)]
    assert watch.fence_hold_since_s == outside.clock_s
    # still moving: hold on; settled on the reference: land
    moving = replace(outside, clock_s=11.0, velocity_ned_m_s=np.array([0.5, 0.0, 0.0]))
    assert _do(moving, watch) == []
    settled = replace(outside, clock_s=11.0, reference_position_ned_m=outside.position_ned_m)
    assert _do(settled, watch) == [(Do.BEGIN_LANDING, None)]
    assert _do(replace(moving, clock_s=outside.clock_s + 3.1), watch) == [(Do.BEGIN_LANDING, None)]


def test_touchdown_once_on_the_ground_for_touchdown_s():
    landing = _flying(
        phase=Phase.LANDING,
        position_ned_m=np.array([0.0, 0.0, 0.0]),
        reference_position_ned_m=np.array([0.0, 0.0, 0.6]),
    )
    watch, actions = supervise(landing, Watch(), SAFETY, FLIGHT)
    assert actions == () and watch.touchdown_since_s == landing.clock_s
    soon = replace(landing, clock_s=landing.clock_s + FLIGHT.touchdown_s / 2)
    assert _do(soon, watch) == []
    later = replace(landing, clock_s=landing.clock_s + FLIGHT.touchdown_s)
    assert _do(later, watch) == [(Do.TOUCHDOWN, None)]


@pytest.mark.parametrize(
    "down_m, vd_m_s, reference_down_m, expected",
    [
        (0.0, 0.0, 0.6, True),  # at the take-off height, still, pushed on into the ground
        (0.25, 0.0, 0.6, True),  # PX4: the barometer reads the ground 25 cm lower
        (-0.15, 0.0, 0.6, True),  # … or 15 cm higher
        (-0.15, 0.5, 0.6, False),  # descending through the band: still in the air
        (-0.5, 0.0, -0.2, False),  # stopped half a metre up, the reference 0.3 m below it
        (-0.4, 0.0, 0.6, True),  # … 1 m below it: held up (PX4's EKF read the ground -0.4)
        (-0.4, -0.3, 0.6, False),  # … but climbing: not held by the ground
        (-0.8, 0.0, 0.6, False),  # a height estimate frozen 0.8 m up is not the ground
        (0.0, 0.0, 0.05, False),  # the reference not pushing: nothing says "ground"
    ],
)
def test_on_ground_by_position(down_m, vd_m_s, reference_down_m, expected):
    situation = _flying(
        phase=Phase.LANDING,
        position_ned_m=np.array([0.0, 0.0, down_m]),
        velocity_ned_m_s=np.array([0.0, 0.0, vd_m_s]),
        reference_position_ned_m=np.array([0.0, 0.0, reference_down_m]),
    )
    assert on_ground(situation) is expected


def test_on_ground_by_the_autopilots_land_detector():
    up = _flying(phase=Phase.LANDING, landed_state=mavlink.MAV_LANDED_STATE_ON_GROUND)
    assert on_ground(up)


def test_someone_elses_flight_is_over_when_it_is_disarmed():
    foreign = _flying(phase=Phase.FOREIGN, armed=False, our_mode=None)
    assert _do(foreign) == [(Do.BECOME_IDLE, None)]
    assert _do(replace(foreign, armed=True)) == []


def test_released_armed_in_our_mode_with_nobody_flying_it_is_landed_once():
    """Found by the fault soak: released on a lost link, an ArduPilot vehicle stays in
    GUIDED_NOGPS once the link is back (GUID_TIMEOUT only levels it: it drifts on)."""
    released = _flying(phase=Phase.RELEASED, our_mode=None, in_our_mode=True)
    watch, actions = supervise(released, Watch(), SAFETY, FLIGHT)
    assert [a.do for a in actions] == [Do.ORPHAN_LANDING]
    assert supervise(released, watch, SAFETY, FLIGHT)[1] == ()  # asked once
    assert _do(replace(released, link_up=False)) == []  # nothing gets there: later
    assert _do(replace(released, in_our_mode=False)) == []  # the pilot's mode: not fought
    assert _do(released, Watch(handed_over=True)) == []  # our own hand-over is on its way
    assert _do(replace(released, phase=Phase.IDLE)) == []
    leave = replace(SAFETY, orphan="leave")  # another program may be flying it
    assert supervise(released, Watch(), leave, FLIGHT)[1] == ()


def _swinging(clock_s: float, amplitude_deg: float = 20.0) -> Situation:
    """Flying with the commanded tilt swinging at 1 Hz, as the bring-up issue's limit cycle."""
    tilt = math.radians(amplitude_deg) * math.sin(2.0 * math.pi * clock_s)
    return _flying(clock_s=clock_s, command_tilt_rad=(tilt, -0.5 * tilt))


def test_a_sustained_oscillation_stops_the_mission_holds_then_lands():
    watch, trips = Watch(), []
    for k in range(500):
        clock_s = 10.0 + 0.02 * k
        watch, actions = supervise(_swinging(clock_s), watch, SAFETY, FLIGHT)
        trips += [(clock_s, a) for a in actions]
        if actions:
            break
    ((tripped_at, action),) = trips
    assert (action.do, action.ending) == (Do.OSCILLATION_HOLD, Ending.OSCILLATION)
    assert tripped_at - 10.0 < 3.0  # a few swings, not the whole mission
    assert action.fields["tilt_rms_deg"] > SAFETY.oscillation_tilt_rms_deg
    assert action.fields["reversals"] >= SAFETY.oscillation_reversals
    assert "sustained oscillation" in action.reason and "conservative gains" in action.reason
    assert watch.oscillation_hold_since_s == tripped_at
    # the hold runs its time — swinging or not, the guard does not trip twice — then lands
    during = _swinging(tripped_at + SAFETY.oscillation_hold_s - 0.1)
    assert _do(during, watch) == []
    after = _swinging(tripped_at + SAFETY.oscillation_hold_s)
    assert _do(after, watch) == [(Do.BEGIN_LANDING, None)]


def test_a_small_swing_or_no_command_never_trips():
    watch = Watch()
    for k in range(1000):
        situation = _swinging(10.0 + 0.02 * k, amplitude_deg=0.8 * SAFETY.oscillation_band_deg)
        watch, actions = supervise(situation, watch, SAFETY, FLIGHT)
        assert actions == ()
    # outside FLYING (or with no command of the core's) the detector starts afresh
    landing = replace(_swinging(40.0), phase=Phase.LANDING, position_ned_m=np.array([0, 0, -1.0]))
    assert supervise(landing, watch, SAFETY, FLIGHT)[0].oscillation.clock_s is None
    quiet = replace(_swinging(40.0), command_tilt_rad=None)
    assert supervise(quiet, watch, SAFETY, FLIGHT)[0].oscillation.clock_s is None
