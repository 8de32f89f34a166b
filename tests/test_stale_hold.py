"""A landing asked for while the position is stale: `land` and SIGTERM during the hold,
against the daemon and a lockstep emulator. The landing must begin once the position
is back — before, the phase said LANDING while the hover went on, nothing touched
down, and the daemon waited for its bound (SIGTERM: then the autopilot landed it)."""

import time

import pytest
from flights import armed_at
from services import Daemon, Emulator

from madrc_offboard import control_socket
from madrc_offboard.config import VehicleLinkConfig, load_config
from madrc_offboard.supervisor import HOVER_IN_FLUX
from madrc_offboard.vehicle import VehicleAgent

# from the first arming: the climb to 1 m is over by 5 s; 4 s without positions, held
# level (stale_land_s raised to 6 s, so that our hold, not the autopilot, has it)
DROPOUT = (
    "autopilot:\n  dropouts_from: arming\n  position_dropouts: [{start_s: 8.0, duration_s: 4.0}]\n"
)
CONFIG = "safety: {stale_land_s: 6.0, shutdown_s: 30.0}\n"


@pytest.mark.parametrize("how", ["land", "sigterm"])
def test_a_landing_asked_during_a_stale_hold_lands_when_the_position_is_back(tmp_path, how):
    scenario = tmp_path / "dropout.yaml"
    scenario.write_text(DROPOUT)
    alpha = Emulator(tmp_path, "alpha", "--scenario", str(scenario))
    daemon = Daemon(tmp_path, {"alpha": alpha.port}, config=CONFIG).start()
    try:
        daemon.wait(lambda: daemon.vehicle("alpha")["link"] == "up", 20, "link")
        assert daemon.cli("takeoff", "--alt", "1.0").returncode == 0
        daemon.wait_phase("alpha", "stale_hold", 60)
        if how == "land":
            answer = control_socket.request(daemon.socket, {"command": "land"}, timeout_s=10.0)
            assert answer["ok"], answer
            daemon.wait_phase("alpha", "idle", 60)
            final = daemon.vehicle("alpha")
            assert final["ending"] == "LANDED", final
            code = daemon.stop()
        else:
            asked = time.monotonic()
            code = daemon.stop()
            took_s = time.monotonic() - asked
            print(f"SIGTERM in a stale hold: the daemon exited after {took_s:.1f} s")
            assert took_s < 25.0  # our landing, well inside the 30 s bound
        assert code == 0
    finally:
        daemon.stop()
        alpha.stop()
    phases = [
        e["phase"]
        for e in daemon.events()
        if e.get("event") == "phase" and e.get("vehicle") == "alpha"
    ]
    held = phases.index("stale_hold")
    assert phases[held + 1 : held + 3] == ["landing", "touchdown"], phases
    truth = alpha.truth
    assert truth[-1]["armed"] == "0" and float(truth[-1]["down_m"]) == 0.0
    airborne = [r for r in truth if float(r["down_m"]) < -0.05]
    assert {r["mode"] for r in airborne} == {"OFFBOARD"}  # landed by us, not the failsafe


# from the first arming: the take-off to 3 m climbs at 0.5 m/s from about 2 s to 8 s; the
# position lost at 4.5 s for 1.8 s
CLIMB_LOST_S, LOST_FOR_S = 4.5, 1.8


def _blind_flight(
    tmp_path, scenario_text: str, altitude_m: float, lost_s, after_s: float, land: bool = True
):
    """A take-off to ``altitude_m`` with ``scenario_text``; the truth's (time, height) rows
    and the daemon's events, once the vehicle has landed (``land``: by us, else by the
    autopilot) after the position came back at ``lost_s() + LOST_FOR_S`` (``lost_s``: from
    the truth so far)."""
    scenario = tmp_path / "blind.yaml"
    scenario.write_text(scenario_text)
    alpha = Emulator(tmp_path, "alpha", "--scenario", str(scenario))
    daemon = Daemon(tmp_path, {"alpha": alpha.port}).start()
    try:
        daemon.wait(lambda: daemon.vehicle("alpha")["link"] == "up", 20, "link")
        assert daemon.cli("takeoff", "--alt", str(altitude_m)).returncode == 0
        daemon.wait_phase("alpha", "flying", 60)

        def back() -> bool:
            rows = alpha.truth_so_far()
            lost = lost_s(rows)
            return lost is not None and float(rows[-2]["time_s"]) > lost + LOST_FOR_S + after_s

        daemon.wait(back, 90, "the position back")
        if land:
            assert daemon.cli("land").returncode == 0
        daemon.wait_phase("alpha", "idle", 60)
    finally:
        daemon.stop()
        alpha.stop()
    rows = alpha.truth
    return rows, [(float(r["time_s"]), -float(r["down_m"])) for r in rows], daemon.events()


def test_a_position_lost_in_the_climb_is_braked(tmp_path):
    """The hold brakes the vertical velocity it began with (the ESO's), at 1 m/s², on the
    model alone: held at hover alone, the climb went on at its 0.5 m/s for the whole hold
    (measured here: 0.71 m in the 1.8 s blind, braked 0.24-0.26 m; the soak of seed 1: 1.5 m)."""
    text = (
        "autopilot:\n  dropouts_from: arming\n"
        f"  position_dropouts: [{{start_s: {CLIMB_LOST_S}, duration_s: {LOST_FOR_S}}}]\n"
    )

    def lost_s(rows):
        armed = armed_at(rows)
        return None if armed is None else armed + CLIMB_LOST_S

    rows, heights, events = _blind_flight(tmp_path, text, 3.0, lost_s, 1.0)
    lost = lost_s(rows)
    at_loss = next(up for t, up in heights if t >= lost)
    blind = [up - at_loss for t, up in heights if lost <= t <= lost + LOST_FOR_S]
    print(f"lost in the climb at {at_loss:.2f} m: {min(blind):+.3f} .. {max(blind):+.3f} m blind")
    assert 0.5 < at_loss < 2.5, at_loss  # in the climb, not before nor after it
    assert "stale_hold" in [e["phase"] for e in events if e.get("event") == "phase"]
    assert max(blind) < 0.5 and min(blind) > -0.2, (min(blind), max(blind))


def test_a_stale_hold_holds_against_a_steady_push(tmp_path):
    """A 1.6 m/s² push down since boot, the hover learnt (κ): the hold holds the core's
    hover thrust, which has it (measured here: up 0.06-0.07 m at most in the 1.8 s blind)."""
    lost_at = 30.0  # since boot: the take-off is hovering by 10-20 s (a loaded machine)
    text = (
        "disturbance:\n  gusts: [{start_s: 0.0, duration_s: 1000.0, "
        "accel_ned_m_s2: [0.0, 0.0, 1.6]}]\n"
        f"autopilot:\n  position_dropouts: [{{start_s: {lost_at}, duration_s: {LOST_FOR_S}}}]\n"
    )
    _, heights, events = _blind_flight(tmp_path, text, 1.0, lambda rows: lost_at, 1.0)
    before = [up for t, up in heights if lost_at - 2.0 <= t < lost_at]
    assert before and min(before) > 0.8, "not hovering before the position was lost"
    at_loss = next(up for t, up in heights if t >= lost_at)
    blind = [up - at_loss for t, up in heights if lost_at <= t <= lost_at + LOST_FOR_S]
    print(f"a steady push: {min(blind):+.3f} .. {max(blind):+.3f} m blind")
    assert "stale_hold" in [e["phase"] for e in events if e.get("event") == "phase"]
    assert max(abs(x) for x in blind) < 0.2, (min(blind), max(blind))


def test_a_position_lost_as_a_gust_ends_goes_to_the_autopilot(tmp_path):
    """A 1.6 m/s² push down for 1.5 s (the soak's gust, seed 1), the position lost as it
    ends: the core's hover thrust is off its steady value, and a blind hold would go on
    compensating the gust — held, this climbed 2.79 m in the 1.8 s blind (the soak's
    two PX4 vehicles: 2.3 and 4.4 m in 2 s, past the 4 m ceiling). The autopilot's
    landing has it instead."""
    lost_at, gust_s = 30.0, 1.5  # since boot: hovering by 10-20 s (a loaded machine)
    text = (
        f"disturbance:\n  gusts: [{{start_s: {lost_at - gust_s}, duration_s: {gust_s}, "
        "accel_ned_m_s2: [0.0, 0.0, 1.6]}]\n"
        f"autopilot:\n  position_dropouts: [{{start_s: {lost_at}, duration_s: {LOST_FOR_S}}}]\n"
    )
    _, heights, events = _blind_flight(tmp_path, text, 1.0, lambda rows: lost_at, 1.0, False)
    before = [up for t, up in heights if lost_at - gust_s - 1.0 <= t < lost_at - gust_s]
    assert before and min(before) > 0.8, "not hovering before the gust"
    at_loss = next(up for t, up in heights if t >= lost_at)
    blind = [up - at_loss for t, up in heights if lost_at <= t <= lost_at + LOST_FOR_S]
    print(f"lost as a gust ends: {min(blind):+.3f} .. {max(blind):+.3f} m blind")
    (ended,) = [e for e in events if e.get("event") == "flight_ended"]
    assert ended["ending"] == "POSITION_LOST" and "off its steady value" in ended["reason"]
    assert "stale_hold" not in [e["phase"] for e in events if e.get("event") == "phase"]
    assert max(blind) < 0.5, max(blind)


# The core's κ on each fresh tick of PX4 SIH's stale scenario (v1.16, config/px4-sih.yaml,
# 2026-12-17), from half a second before its climb ended to the tick its position was
# lost: its control.csv's altitude disturbance, commanded thrust and attitude through
# core.thrust_effectiveness. It swings ±4 % every 2 s or so: EKF2's height on SIH's GPS.
# fmt: off
PX4_SIH_HOVER_KAPPA = (
    0.9987, 0.9936, 0.9883, 0.9852, 0.9834, 0.9803, 0.9769, 0.976, 0.9769, 0.9766,
    0.9783, 0.9767, 0.9763, 0.9775, 0.9767, 0.9789, 0.9795, 0.9835, 0.9847, 0.989,
    0.9958, 1.001, 1.0051, 1.009, 1.0153, 1.0205, 1.0283, 1.0342, 1.0409, 1.045,
    1.049, 1.0505, 1.0522, 1.0521, 1.052, 1.0508, 1.0501, 1.0481, 1.0465, 1.045,
    1.0435, 1.0421, 1.0409, 1.0399, 1.0392, 1.0383, 1.0376, 1.0376, 1.0379, 1.0377,
    1.0361, 1.0325, 1.0288, 1.0255, 1.022, 1.0182, 1.0156, 1.013, 1.0113, 1.0092,
    1.0075, 1.0063, 1.0062, 1.0066, 1.0071, 1.0078, 1.0082, 1.0089, 1.0102, 1.0118,
    1.0135, 1.015, 1.0167, 1.0186, 1.0208, 1.024, 1.0276, 1.0302, 1.0326, 1.0341,
    1.0379, 1.0414, 1.0451, 1.0476, 1.0495, 1.0498, 1.0502, 1.0501, 1.0498, 1.0491,
    1.0481, 1.0469, 1.0437, 1.0395, 1.0342, 1.0298, 1.0254, 1.0225, 1.0205, 1.0159,
    1.0097, 1.0049, 0.9998, 0.9961, 0.9937, 0.9894, 0.9851, 0.9823, 0.9796, 0.9782,
    0.9776, 0.977, 0.9764, 0.9765, 0.9768, 0.9774, 0.9781, 0.9785, 0.9785, 0.9783,
    0.9783, 0.9784, 0.9788, 0.9791, 0.9797, 0.9802, 0.9814, 0.9823, 0.984, 0.9847,
    0.9846, 0.9846, 0.9844, 0.9843, 0.984, 0.9861, 0.989, 0.9937, 0.9982, 1.004,
    1.0088, 1.0145, 1.0191, 1.0248, 1.029, 1.0332, 1.0358, 1.0393, 1.0418, 1.0451,
    1.0475, 1.0501, 1.0516, 1.054, 1.057, 1.0618, 1.0657, 1.0698, 1.0724, 1.0742,
    1.0762, 1.0795, 1.0822, 1.0843, 1.0852, 1.085, 1.0846, 1.0847, 1.0846, 1.0839,
    1.0831, 1.0806,
)
# fmt: on
CLIMB_ENDS = 25  # the index of the tick the climb ended on


def _hover_learnt(kappas, climb_ends: int):
    """An agent's hover learning fed ``kappas`` (one a fresh tick) as a take-off feeds
    it — the steady and recent values from the first, the steady one again from the
    recent at ``climb_ends`` — and ``hover_thrust_change`` after each tick from there."""
    agent = VehicleAgent(VehicleLinkConfig(), load_config(None), None)
    agent.steady_effectiveness = agent.recent_effectiveness = kappas[0]
    changes = []
    for k, kappa in enumerate(kappas):
        agent._learn_hover(kappa)
        if k == climb_ends:
            agent.steady_effectiveness = agent.recent_effectiveness
        elif k > climb_ends:
            changes.append(agent._hover_thrust_change())
    return changes


def test_px4_sihs_hover_is_not_a_gust_and_a_gust_still_is():
    """The gust rule judges the recent κ (over 1 s), not one tick's: PX4 SIH's recorded
    hover never reads as a gust, where its κ tick by tick did (a position lost at one of
    13 of its 146 ticks was handed over at once: "-6 % off its steady value"); a 1.5 s
    push of 1.6 m/s² (the soak's gust: κ falls to 1/1.16) still does."""
    hover = _hover_learnt(PX4_SIH_HOVER_KAPPA, CLIMB_ENDS)
    print(f"PX4 SIH's hover: the recent κ at most {100 * max(map(abs, hover)):.1f} % off")
    assert max(map(abs, hover)) < HOVER_IN_FLUX / 2
    steady = PX4_SIH_HOVER_KAPPA[CLIMB_ENDS]
    by_tick = [steady / kappa - 1.0 for kappa in PX4_SIH_HOVER_KAPPA[CLIMB_ENDS + 1 :]]
    assert max(map(abs, by_tick)) > HOVER_IN_FLUX  # one tick's κ: the hard case it was
    gust = _hover_learnt([1.0] * 300 + [1.0 / 1.16] * 75, 100)
    print(f"a 1.5 s gust: the recent κ {100 * gust[-1]:+.1f} % off")
    assert gust[-1] > HOVER_IN_FLUX
