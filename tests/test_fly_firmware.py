"""`madrc-offboard fly` against the emulator behaving as the real firmware did (issue 7,
docs/firmware.md): our agent copes with each behaviour. Real processes, real UDP,
lockstep; figures from the emulator's ground truth."""

import subprocess

import numpy as np
import pytest
from flights import fly_mission, read_csv, truth_arrays

HOP = """\
takeoff_altitude: 1.0
segments:
  - hold: {duration: 3.0}
land: true
"""
ARDUPILOT = ("--autopilot", "ardupilot", "--guid-options", "8")


def _landed(flight):
    assert flight.returncode == 0, flight.stderr[-3000:]
    assert "LANDED" in flight.stdout
    _, p, _, _ = truth_arrays(flight)
    assert p[-1, 2] == pytest.approx(0.0, abs=1e-6)  # back on the ground
    assert flight.truth[-1]["armed"] == "0"


def _no_refused_disarm(flight):
    assert '"disarm_refused"' not in flight.stderr, flight.stderr[-3000:]
    assert "Disarming denied" not in flight.stderr


def _takeoff_overshoot_cm(flight, altitude_m: float = 1.0) -> float:
    """Highest point above the take-off altitude before the landing began (truth)."""
    t, p, _, _ = truth_arrays(flight)
    before = t < flight.phase_start("landing")
    return float(100.0 * (-p[before, 2].min() - altitude_m))


def _armed_s(flight) -> float:
    return next(float(r["time_s"]) for r in flight.truth if r["armed"] == "1")


# --- 3. estimator warm-up -------------------------------------------------------------------


@pytest.mark.parametrize(
    ("flags", "ready_s"), [((), 4.4), (ARDUPILOT, 8.0)], ids=["px4", "ardupilot"]
)
def test_take_off_waits_for_the_estimator(tmp_path, flags, ready_s):
    """PX4 UNINIT for 4.4 s (its real warm-up); ArduPilot without a local position for
    8 s (41.5 s on the real one: the same path, shorter): armed only once ready, no
    refused ARM, a normal flight."""
    scenario = f"autopilot: {{estimator_ready_s: {ready_s}, motor_start_s: 0}}\n"
    flight = fly_mission(tmp_path, HOP, *flags, scenario=scenario)
    _landed(flight)
    armed_s = _armed_s(flight)
    print(f"{flags[1] if flags else 'px4'}: ready at {ready_s} s, armed at {armed_s:.2f} s")
    assert armed_s >= ready_s
    assert "Arming denied" not in flight.stderr and "PreArm" not in flight.stderr


# --- 1, 4. ArduPilot's streams and land detector ----------------------------------------------


def test_ardupilot_streams_and_land_detector(tmp_path):
    """Streams only once asked, land detector only at thrust 0: the flight asks for what
    it needs, ramps the thrust to 0 after touchdown and disarms at ON_GROUND (1.05 s)."""
    flight = fly_mission(tmp_path, HOP, *ARDUPILOT, scenario="autopilot: {motor_start_s: 0}\n")
    _landed(flight)
    _no_refused_disarm(flight)
    after_s = _disarmed_after_ground_contact_s(flight)
    print(f"ardupilot: disarmed {after_s:.2f} s after ground contact")
    assert after_s <= 6.0


def _disarmed_after_ground_contact_s(flight) -> float:
    t = np.array([float(r["time_s"]) for r in flight.truth])
    down = np.array([float(r["down_m"]) for r in flight.truth])
    lifted = int(np.argmax(down < -0.1))
    grounded = lifted + int(np.argmax(down[lifted:] >= 0.0))
    disarmed = next(i for i in range(grounded, len(t)) if flight.truth[i]["armed"] == "0")
    return float(t[disarmed] - t[grounded])


def test_ardupilot_land_detector_that_never_agrees_in_guided_nogps(tmp_path):
    """ArduCopter SITL, 21 of 84 touchdowns in fleets: its land detector never said
    ON_GROUND in GUIDED_NOGPS (THROTTLE_MIX_AT_MIN false all flight, its LDET log) and
    agreed 1.0 s after LAND. The ArduPilot dialect waits 1.5 s for it, not
    flight.land_detect_s (4 s): LAND has it then, and the vehicle is disarmed within
    the scorer's 5 s of ground contact (the emulator: 1.5 s + LAND's 1.05 s + its disarm)."""
    flight = fly_mission(
        tmp_path,
        HOP,
        *ARDUPILOT,
        scenario="autopilot: {motor_start_s: 0, guided_land_detector: false}\n",
    )
    _landed(flight)
    _no_refused_disarm(flight)
    assert "its landing mode disarmed it" in flight.stdout, flight.stdout
    assert "LAND" in [r["mode"] for r in flight.truth]
    slow = [line for line in flight.stderr.splitlines() if '"land_detector_slow"' in line]
    assert len(slow) == 1 and '"waited_s": 1.5' in slow[0], slow
    after_s = _disarmed_after_ground_contact_s(flight)
    print(f"ardupilot, its detector off in GUIDED_NOGPS: disarmed {after_s:.2f} s after contact")
    assert after_s <= 5.0


def test_px4_slow_land_detector_gets_no_disarm_it_would_refuse(tmp_path):
    """As tests/test_fly.py::test_a_disarm_refused_for_long_goes_to_the_autopilots_landing,
    with PX4's own refusal (TEMPORARILY_REJECTED): no DISARM is sent before its detector
    agrees, so none is refused; the hand-over to AUTO.LAND at 4 s, NOT_DISARMED at 10 s."""
    flight = fly_mission(
        tmp_path, HOP, scenario="autopilot: {land_detect_s: 13.0, disarm_after_landing_s: 0.0}\n"
    )
    last = flight.stderr.strip().splitlines()[-1]
    assert flight.returncode == 11 and "land detector had not agreed" in last, last
    assert '"disarm_refused"' not in flight.stderr and "Disarming denied" not in flight.stderr
    assert "AUTO.LAND" in [r["mode"] for r in flight.truth]


# --- 5. ArduPilot's motors start late ---------------------------------------------------------


def test_ardupilot_take_off_with_late_motors(tmp_path):
    """ARMING_DELAY_SEC + MOT_SPOOL_TIME: 2.5 s after arming without thrust. Overshoot of
    the take-off with and without it; with it, within 5 cm once the agent waits for the
    motors (dialect motor_start_s)."""
    figures = {}
    for start_s in (0.0, 2.5):
        directory = tmp_path / f"start-{start_s}"
        directory.mkdir()
        flight = fly_mission(
            directory, HOP, *ARDUPILOT, scenario=f"autopilot: {{motor_start_s: {start_s}}}\n"
        )
        _landed(flight)
        figures[start_s] = _takeoff_overshoot_cm(flight)
    print(
        f"ardupilot take-off overshoot: {figures[0.0]:.1f} cm with the motors at once, "
        f"{figures[2.5]:.1f} cm with them 2.5 s late"
    )
    assert figures[2.5] <= 5.0, (
        f"take-off overshoot {figures[2.5]:.1f} cm (vs {figures[0.0]:.1f} cm with the motors "
        "at once): the agent's take-off does not wait for ArduPilot's 2.5 s motor start "
        "(ARMING_DELAY_SEC + MOT_SPOOL_TIME)"
    )


# --- 6. height estimate bias and drift -----------------------------------------------------------


@pytest.mark.parametrize(
    "scenario",
    [
        "autopilot: {touchdown_offset_m: 0.25}\n",
        "autopilot: {touchdown_offset_m: -0.25}\n",
        "autopilot: {ground_drift_m_s: 0.1, height_offset_m: -0.43}\n",
    ],
    ids=["touchdown+0.25", "touchdown-0.25", "drift0.1"],
)
def test_px4_height_estimate_off_at_touchdown(tmp_path, scenario):
    """The reported height jumps at touchdown, or drifts on the ground: the agent still
    touches down, disarms without a refusal and exits 0."""
    try:
        flight = fly_mission(tmp_path, HOP, scenario=scenario, timeout_s=60.0)
    except subprocess.TimeoutExpired:
        control = sorted(tmp_path.glob("logs/*/control.csv"))
        last = read_csv(control[-1])[-1] if control else {}
        raise AssertionError(
            f"{scenario.strip()}: fly did not end within 60 s; still in phase "
            f"{last.get('phase')!r}, measured down {last.get('meas_d')} m, reference "
            f"{last.get('raw_d')} m, thrust {last.get('cmd_thrust')} (PX4's land detector "
            "wants ≤ 0.09): the touchdown is never recognised when the estimate says the "
            "vehicle is still above the ground"
        ) from None
    _landed(flight)
    _no_refused_disarm(flight)
    print(scenario.strip(), f"take-off overshoot {_takeoff_overshoot_cm(flight):.1f} cm")


# --- 7. ACK sequences ------------------------------------------------------------------------------


def test_commands_answered_in_progress_first(tmp_path):
    """ARM/DISARM and DO_SET_MODE answered IN_PROGRESS, the final ACK 0.3 s later; PX4's
    double DO_SET_MODE ACK (default): a normal flight."""
    flight = fly_mission(tmp_path, HOP, scenario="autopilot: {in_progress_s: 0.3}\n")
    _landed(flight)
    _no_refused_disarm(flight)


# --- 9. hover thrust parameter off the truth ---------------------------------------------------


@pytest.mark.parametrize("flavour", ["px4", "ardupilot"])
def test_take_off_with_a_hover_thrust_parameter_5_percent_high(tmp_path, flavour):
    flags = ARDUPILOT if flavour == "ardupilot" else ()
    scenario = "autopilot: {hover_thrust_param_error: 0.05, motor_start_s: 0}\n"
    flight = fly_mission(tmp_path, HOP, *flags, scenario=scenario)
    _landed(flight)
    overshoot = _takeoff_overshoot_cm(flight)
    print(f"{flavour}: hover thrust parameter +5 %: take-off overshoot {overshoot:.1f} cm")
    assert overshoot <= 5.0


LINEAR = "autopilot: {thrust_linear: true}\n"


def test_an_autopilots_linear_thrust_wants_the_linear_map(tmp_path):
    """PX4 and ArduPilot take a normalised thrust linear in force (SIH hovers at 0.485,
    Eq. 32's map at 0.42 with twice SIH's slope). Flown with Eq. 32 the altitude loop
    runs at the wrong gain (3.4 cm over the take-off here); vehicle.thrust_map: linear,
    hovering at the autopilot's MPC_THR_HOVER, flies it as designed (0.6 cm)."""
    (tmp_path / "eq32").mkdir()
    (tmp_path / "linear").mkdir()
    eq32 = fly_mission(tmp_path / "eq32", HOP, scenario=LINEAR)
    linear = fly_mission(
        tmp_path / "linear", HOP, config="vehicle: {thrust_map: linear}\n", scenario=LINEAR
    )
    figures = {}
    for name, flight in (("eq32", eq32), ("linear", linear)):
        assert flight.returncode == 0, flight.stderr[-2000:]
        heights = [-float(r["down_m"]) for r in flight.truth]
        figures[name] = 100 * (max(heights) - 1.0)
    print(f"take-off overshoot with a linear-thrust autopilot: {figures} cm")
    assert figures["linear"] < 3.0 and figures["eq32"] > 2 * figures["linear"]
    assert '"source": "MPC_THR_HOVER"' in linear.stderr
