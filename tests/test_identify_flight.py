"""`madrc-offboard identify --connect`: the identification flight (issue 8), flown by the
real CLI against the lockstep emulator on vehicles of the family (tests/vehicles.py),
judged on the emulator's truth file; and its refusals of bad arguments."""

import json
import subprocess
import sys

import numpy as np
import pytest
from flights import fly_identification
from pymavlink import mavutil
from vehicles import FAMILY, ISSUE_8

from madrc_offboard.config import controller_params, load_config
from madrc_offboard.flightlog import CONTROL_FIELDS
from madrc_offboard.identify.fit import identify_flights
from sim_bridge import plant

MODEL = controller_params(load_config(None)).thrust_model  # the flights' (default) model
SEGMENTS = {"hover", "roll", "pitch", "thrust", "drag_pass"}
STEP_RAD = np.radians(4.0)


def _truth(flight):
    t = np.array([float(r["time_s"]) for r in flight.truth])
    p = np.array(
        [[float(r["north_m"]), float(r["east_m"]), float(r["down_m"])] for r in flight.truth]
    )
    armed = np.array([r["armed"] in ("1", "True", "true") for r in flight.truth])
    return t, p, armed


def _identification_rows(flight):
    return [r for r in flight.control if r["ident_segment"] and r["vehicle_time_s"]]


def _check_flight(flight, vehicle):
    """The issue's rules for the flight, from the emulator's truth; the figures it measured."""
    assert flight.returncode == 0, flight.stderr[-2000:]
    assert "identify: flight LANDED" in flight.stdout
    t, p, armed = _truth(flight)
    assert armed.any() and not armed[-1], "armed, then disarmed at the end"
    flight_s = float(t[armed][-1] - t[armed][0])
    assert flight_s < 120.0
    ground = p[0, 2]
    assert abs(p[-1, 2] - ground) < 0.05, "back on the ground"
    rows = _identification_rows(flight)
    assert {r["ident_segment"] for r in rows} >= SEGMENTS
    start, end = float(rows[0]["vehicle_time_s"]), float(rows[-1]["vehicle_time_s"])
    hover = np.array([float(rows[0][k]) for k in ("raw_n", "raw_e", "raw_d")])
    window = (t >= start) & (t <= end)
    excursion = np.abs(p[window] - hover).max(axis=0)
    assert np.all(excursion < 0.5), f"left the 1 m box: {excursion}"
    pass_start = next(float(r["vehicle_time_s"]) for r in rows if r["ident_segment"] == "drag_pass")
    excited = (t >= start) & (t < pass_start)
    excitation_excursion = np.abs(p[excited] - hover).max(axis=0)
    # the excitation went out: offsets of 4° in the sent command, each axis in its turn
    for axis in ("roll", "pitch"):
        offsets = np.array([float(r[f"exc_{axis}_rad"]) for r in rows])
        in_segment = np.array([r["ident_segment"] == axis for r in rows])
        assert np.isclose(offsets.max(), STEP_RAD, atol=1e-5)
        assert np.isclose(offsets.min(), -STEP_RAD, atol=1e-5)
        assert np.all(offsets[~in_segment] == 0.0)
    # thrust: ±8 % of the hover thrust, in the model's specific thrust (heavier: more)
    thrust = np.array([float(r["exc_thrust_m_s2"]) for r in rows])
    hover_thrust = np.mean([float(r["cmd_thrust"]) for r in rows if r["ident_segment"] == "hover"])
    hover_specific = float(MODEL.specific_thrust(np.array(hover_thrust)))
    assert thrust.max() == pytest.approx(0.08 * hover_specific, rel=0.05)
    assert thrust.min() == pytest.approx(-0.08 * hover_specific, rel=0.05)
    return flight_s, excursion, excitation_excursion


@pytest.mark.parametrize("vehicle", FAMILY, ids=[v.name for v in FAMILY])
def test_identify_keeps_to_its_box_and_time_and_recovers_the_vehicle(tmp_path, vehicle):
    """The issue's bounds on every vehicle of the family: the flight inside the 1 m box
    and 2 min; T and τ within 10 %, hover thrust within 3 %, drag within 25 % (0.03 /s
    where it is 0), from the logs the flight left (the same fit the CLI ran)."""
    flight = fly_identification(tmp_path, vehicle.scenario_yaml())
    flight_s, excursion, excitation_excursion = _check_flight(flight, vehicle)
    written = load_config(tmp_path / "out" / "vehicle.yaml")
    ident = identify_flights([flight.log_directory], load_config(tmp_path / "config.yaml"))
    hover = float(plant.PlantParams(mass_kg=vehicle.mass_kg).hover_thrust()[0])
    errors = {
        "T": ident.time_constant_s.value / vehicle.attitude_time_constant_s - 1.0,
        "τ": ident.delay_s.value / vehicle.attitude_delay_s - 1.0,
        "hover": ident.hover_thrust.value / hover - 1.0,
    }
    drag = ident.translation.drag_per_s.value
    print(
        f"{vehicle.name}: flight {flight_s:.1f} s armed; largest excursion from the hover "
        f"point N/E/D {np.round(excursion, 3).tolist()} m, "
        f"{np.round(excitation_excursion, 3).tolist()} m before the drag pass; "
        + ", ".join(f"{k} {v:+.1%}" for k, v in errors.items())
        + f", drag {drag:.3f} /s (true {vehicle.linear_drag_per_s}), N_U "
        f"{written.vehicle.thrust_delay_steps}"
    )
    assert abs(errors["T"]) < 0.10 and abs(errors["τ"]) < 0.10 and abs(errors["hover"]) < 0.03
    assert abs(drag - vehicle.linear_drag_per_s) <= max(0.25 * vehicle.linear_drag_per_s, 0.03)
    assert written.vehicle.thrust_delay_steps == round(vehicle.thrust_delay_s / 0.02)
    assert written.vehicle.mass_kg == pytest.approx(vehicle.mass_kg, rel=0.03)
    assert written.vehicle.drag_per_s == pytest.approx(drag, abs=1e-3)
    # the logs stay behind, for `identify LOG_DIR` to fit again
    directory = flight.log_directory
    assert directory is not None and directory.parent == tmp_path / "out" / "flight-logs"
    assert {"control.csv", "flight.tlog", "meta.json"} <= {p.name for p in directory.iterdir()}
    assert list(flight.control[0]) == list(CONTROL_FIELDS)


def test_identify_connect_flies_then_fits_and_the_tlog_has_the_fits_messages(tmp_path):
    """Without --fly-only the fit follows the flight, and `identify LOG_DIR` fits the logs
    it left behind again."""
    flight = fly_identification(tmp_path, ISSUE_8.scenario_yaml())
    out = tmp_path / "out"
    _check_flight(flight, ISSUE_8)
    assert (out / "vehicle.yaml").is_file() and (out / "identify.md").is_file()
    assert "identify: flight LANDED" in flight.stdout and "wrote" in flight.stdout
    meta = json.loads((flight.log_directory / "meta.json").read_text())
    summary = meta["identification"]
    assert summary["excitation"] == {"verdict": "done", "reason": "", "pauses": 0}
    assert summary["drag_pass"]["flown"] and not summary["aborted"]
    assert summary["heading_rad"] == pytest.approx(np.radians(ISSUE_8.yaw_deg), abs=0.02)
    assert len(summary["programme"]) == 28 and meta["ending"] == "LANDED"
    # flown on core.conservative's horizontal gains, the default's vertical ones
    assert summary["gains"]["kp"][:2] == [1.0, 1.0] and summary["gains"]["kv"][:2] == [3.0, 3.0]
    assert summary["gains"]["td_r0_m_s2"] == [1.0, 1.0, 2.0]
    # the same fit again from the logs left behind
    refit = subprocess.run(
        [
            sys.executable,
            "-m",
            "madrc_offboard",
            "identify",
            str(flight.log_directory),
            "--config",
            str(tmp_path / "config.yaml"),  # the flight's own
            "--out",
            str(tmp_path / "refit"),
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert refit.returncode == 0, refit.stderr
    assert (tmp_path / "refit" / "vehicle.yaml").read_text() == (out / "vehicle.yaml").read_text()
    log = mavutil.mavlink_connection(str(flight.log_directory / "flight.tlog"))
    counts = {"ATTITUDE": 0, "LOCAL_POSITION_NED": 0, "SET_ATTITUDE_TARGET": 0}
    while (message := log.recv_match(type=list(counts))) is not None:
        counts[message.get_type()] += 1
    log.close()  # else its file is closed by the collector: a ResourceWarning, an error here
    assert min(counts.values()) > 1000, counts  # 50 Hz over the flight, in and out
    # `report` reads the identification flight's log too (ident_segment is text)
    report = subprocess.run(
        [sys.executable, "-m", "madrc_offboard", "report", str(flight.log_directory)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert report.returncode == 0, report.stderr


def _run(*args, cwd=None):
    return subprocess.run(
        [sys.executable, "-m", "madrc_offboard", "identify", *args],
        capture_output=True,
        text=True,
        timeout=60,
        cwd=cwd,
    )


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--out", "o"], "give either --connect URL"),
        (["--connect", "udpin:127.0.0.1:9", "logs", "--out", "o"], "not both"),
        (["--fly-only", "logs", "--out", "o"], "--fly-only needs --connect"),
        (["empty", "--out", "o"], "empty is not a flight log directory (no control.csv, "),
        (["--connect", "udpin:127.0.0.1:9", "--out", "afile"], "exists and is not a directory"),
        (["--connect", "udpin:127.0.0.1:9", "--out", "o", "--altitude", "0.1"], "--altitude 0.1"),
        (["--connect", "udpin:127.0.0.1:9", "--out", "o", "--config", "bad.yaml"], "bad.yaml:1"),
        (["--connect", "udpin:no-such-host.invalid:5", "--out", "o"], "cannot open"),
    ],
)
def test_bad_arguments_are_one_line_and_exit_2(tmp_path, args, message):
    (tmp_path / "empty").mkdir()
    (tmp_path / "afile").write_text("")
    (tmp_path / "bad.yaml").write_text("limits: {tilt_max_deg: 120}\n")
    result = _run(*args, cwd=tmp_path)
    assert result.returncode == 2, result.stderr
    assert "Traceback" not in result.stderr
    lines = result.stderr.strip().splitlines()
    assert message in lines[-1]
    assert not (tmp_path / "o" / "flight-logs").exists()


def _with_gust(vehicle, accel_east_m_s2: float, duration_s: float) -> str:
    """The vehicle's scenario with an eastward gust from 10.5 s after boot: in the quiet
    hover that opens the excitation (≈ 9.5-12.5 s after boot; the phase between the
    emulator's boot and our take-off varies by ±0.5 s from run to run, and a gust on a
    doublet would add to or take from it as the phase falls)."""
    gust = (
        f"  gusts:\n    - {{start_s: 10.5, duration_s: {duration_s}, "
        f"accel_ned_m_s2: [0.0, {accel_east_m_s2}, 0.0]}}\n"
    )
    return vehicle.scenario_yaml().replace("disturbance:\n", "disturbance:\n" + gust)


def test_a_gust_pauses_the_excitation_and_the_flight_still_completes(tmp_path):
    """1.2 m/s² for 1.5 s pushes it past 0.35 m (measured 0.42-0.43 m in four runs): the
    offsets stop, the loop brings it back within 0.15 m, the interrupted level is flown
    again from its start, and the rest follows."""
    flight = fly_identification(tmp_path, _with_gust(ISSUE_8, 1.2, 1.5), "--fly-only")
    _check_flight(flight, ISSUE_8)
    rows = _identification_rows(flight)
    segments = [r["ident_segment"] for r in rows]
    last_pause = len(segments) - 1 - segments[::-1].index("paused")
    after = segments[last_pause + 1 :]
    assert after[0] == "hover"
    assert after.index("roll") == 150  # the whole 3 s quiet hover again, at 50 Hz
    assert all(float(r["exc_roll_rad"]) == 0.0 for r in rows if r["ident_segment"] == "paused")
    excursions = [
        json.loads(line)["largest_excursion_m"]
        for line in flight.stderr.splitlines()
        if line.startswith("{") and '"excitation_ended"' in line
    ]
    assert 0.35 < excursions[0] < 0.5


def test_leaving_the_box_abandons_the_identification_and_lands(tmp_path):
    flight = fly_identification(tmp_path, _with_gust(ISSUE_8, 4.0, 2.0), "--fly-only")
    assert flight.returncode == 14, flight.stderr[-2000:]
    last = flight.stderr.strip().splitlines()[-1]
    assert "identify: flight LANDED" in last
    assert "identification incomplete: left the 1 m box around the hover point" in last
    _, p, armed = _truth(flight)
    assert armed.any() and not armed[-1] and abs(p[-1, 2] - p[0, 2]) < 0.05
    segments = {r["ident_segment"] for r in flight.control}
    assert "drag_pass" not in segments and "thrust" not in segments
    assert (flight.log_directory / "control.csv").is_file()
    meta = json.loads((flight.log_directory / "meta.json").read_text())
    assert "left the 1 m box" in meta["identification"]["aborted"]
    assert not meta["identification"]["drag_pass"]["flown"]
