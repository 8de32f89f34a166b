"""Mission files (DESIGN.md's format): parsed whole, refused with file, line and reason."""

import numpy as np
import pytest

from madrc_offboard.errors import ConfigError
from madrc_offboard.mission import (
    FileReference,
    Hold,
    Ramp,
    Sine,
    Step,
    Waypoints,
    check_mission,
    load_mission,
    parse_mission,
)

DESIGN_EXAMPLE = """\
takeoff_altitude: 1.0          # metres above the take-off point
segments:                       # flown in order; positions in local NED metres
  - hold: {duration: 3.0}
  - ramp: {to: [1.0, 0.0, -1.0], speed: 1.0}            # the seed's ramp reference
  - step: {to: [1.0, 0.0, -1.0]}                         # the raw reference jumps
  - sine: {axis: y, amplitude: 1.0, omega: 1.0, periods: 1}   # y0 + A sin(Ω t) about the current point
  - waypoints: {points: [[0, 0, -1], [1, 1, -1]], speed: 0.5}
  - file: {path: ref.csv}                                # columns t, x, y, z (NED)
land: true
"""


@pytest.fixture
def design_mission(tmp_path):
    (tmp_path / "ref.csv").write_text("t,x,y,z\n0,0,0,-1\n1,0.5,0,-1\n2,1,0,-1\n")
    path = tmp_path / "mission.yaml"
    path.write_text(DESIGN_EXAMPLE)
    return path


def test_the_design_example_parses(design_mission):
    mission = load_mission(design_mission)
    kinds = [type(s) for s in mission.segments]
    assert kinds == [Hold, Ramp, Step, Sine, Waypoints, FileReference]
    assert mission.takeoff_altitude_m == 1.0 and mission.land is True
    sine = mission.segments[3]
    assert (sine.axis, sine.amplitude_m, sine.omega_rad_s) == (1, 1.0, 1.0)
    assert sine.duration_s == pytest.approx(2 * np.pi)
    assert mission.segments[5].points_ned_m[-1] == (1.0, 0.0, -1.0)


def test_yaw_per_segment():
    mission = parse_mission(
        "takeoff_altitude: 1\nsegments:\n  - ramp: {to: [1, 1, -1], speed: 1, yaw_deg: 45}\n"
    )
    assert mission.segments[0].yaw_deg == 45.0


@pytest.mark.parametrize(
    ("text", "pattern"),
    [
        ("segments: []\n", r"m\.yaml:1: takeoff_altitude: .*required"),
        ("takeoff_altitude: -1\n", r"m\.yaml:1: takeoff_altitude = -1: allowed range"),
        (
            "takeoff_altitude: 1\nsegments:\n  - jump: {to: [1, 0, -1]}\n",
            r"m\.yaml:3: segments\[0\]\.jump .*unknown segment",
        ),
        (
            "takeoff_altitude: 1\nsegments:\n  - ramp: {to: [1, 0], speed: 1}\n",
            r"m\.yaml:3: segments\[0\]\.ramp\.to .*3 numbers",
        ),
        (
            "takeoff_altitude: 1\nsegments:\n  - ramp: {to: [1, 0, -1]}\n",
            r"m\.yaml:3: .*speed is required",
        ),
        (
            "takeoff_altitude: 1\nsegments:\n  - ramp: {to: [1, 0, -1], speed: 0}\n",
            r"speed = 0: allowed range \(0\.0",
        ),
        (
            "takeoff_altitude: 1\nsegments:\n\n\n  - ramp: {to: [1, .nan, -1], speed: 1}\n",
            r"m\.yaml:5: .*must be finite",
        ),
        (
            "takeoff_altitude: 1\nsegments:\n  - sine: {axis: w, amplitude: 1, omega: 1, periods: 1}\n",
            r"axis = 'w': must be x, y or z",
        ),
        (
            "takeoff_altitude: 1\nsegments:\n  - hold: {duration: 1, speed: 2}\n",
            r"hold\.speed .*unknown key",
        ),
        (
            "takeoff_altitude: 1\nsegments:\n  - hold: {duration: 1}\n    ramp: {to: [0, 0, -1], speed: 1}\n",
            r"a segment is one of",
        ),
        (
            "takeoff_altitude: 1\nsegments:\n  - waypoints: {points: [], speed: 1}\n",
            r"points .*non-empty",
        ),
        (
            "takeoff_altitude: 1\nsegments:\n  - file: {path: missing.csv}\n",
            r"missing\.csv.*cannot be read",
        ),
        ("takeoff_altitude: 1\nland: maybe\n", r"land = 'maybe': must be true or false"),
        ("takeoff_altitude: 1\nsegmnts: []\n", r"segmnts .*unknown key"),
        ("takeoff_altitude: [1\n", r"not valid YAML"),
    ],
)
def test_bad_missions_are_refused_with_file_line_and_reason(text, pattern, tmp_path):
    path = tmp_path / "m.yaml"
    path.write_text(text)
    with pytest.raises(ConfigError, match=pattern):
        load_mission(path)


@pytest.mark.parametrize(
    ("csv", "pattern"),
    [
        ("x,y,z\n", "header t,x,y,z"),
        ("t,x,y,z\n0,0,0,-1\n0,1,0,-1\n", "line 3: t must increase"),
        ("t,x,y,z\n0,0,0,-1\n1,a,0,-1\n", "line 3: not four numbers"),
        ("t,x,y,z\n0,0,0,-1\n1,inf,0,-1\n", "line 3: must be four finite numbers"),
        ("t,x,y,z\n0,0,0,-1\n", "at least two samples"),
        ("t,x,y,z\n1,0,0,-1\n2,0,0,-1\n", "first t must be 0"),
    ],
)
def test_bad_reference_files(csv, pattern, tmp_path):
    (tmp_path / "r.csv").write_text(csv)
    path = tmp_path / "m.yaml"
    path.write_text("takeoff_altitude: 1\nsegments:\n  - file: {path: r.csv}\n")
    with pytest.raises(ConfigError, match=pattern):
        load_mission(path)


def test_geofence_and_ceiling():
    fence = ((-5.0, -5.0, -10.0), (5.0, 5.0, 1.0))
    start = np.array([0.0, 0.0, -1.0])
    ok = parse_mission("takeoff_altitude: 1\nsegments:\n  - ramp: {to: [4, 0, -1], speed: 1}\n")
    check_mission(ok, start, 0.0, *fence, ceiling_m=5.0)
    out = parse_mission(
        "takeoff_altitude: 1\nsegments:\n  - ramp: {to: [6, 0, -1], speed: 1}\n", "far.yaml"
    )
    with pytest.raises(
        ConfigError, match=r"far\.yaml: segments = \[6\.0, 0\.0, -1\.0\]: leaves the geofence"
    ):
        check_mission(out, start, 0.0, *fence, ceiling_m=5.0)
    high = parse_mission(
        "takeoff_altitude: 1\nsegments:\n  - sine: {axis: z, amplitude: 6, omega: 1, periods: 1}\n"
    )
    with pytest.raises(ConfigError, match=r"(geofence|ceiling)"):
        check_mission(high, start, 0.0, (-5, -5, -100), (5, 5, 10), ceiling_m=5.0)
