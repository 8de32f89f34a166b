"""The fault soak (issue 10, benchmarks/soak.py): its checks on made-up records (each
must catch what it is for), then a short soak — two simulated minutes of four vehicles
in lockstep under faults, hostile datagrams, a pilot and a daemon SIGKILLed and
restarted — that must end with no unsafe outcome and no failed check."""

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))

import soak


def _truth(down_m, vd_m_s=None, north_m=None, tilt_deg=0.0, armed=None, mode="OFFBOARD"):
    down = np.asarray(down_m, dtype=float)
    n = down.size
    p = np.zeros((n, 3))
    p[:, 2] = down
    if north_m is not None:
        p[:, 0] = north_m
    v = np.zeros((n, 3))
    if vd_m_s is not None:
        v[:, 2] = vd_m_s
    return soak.Truth(
        t=np.arange(n) * soak.STEP_S,
        p=p,
        v=v,
        tilt_rad=np.full(n, np.radians(tilt_deg)),
        armed=np.ones(n, dtype=bool) if armed is None else np.asarray(armed),
        mode=np.full(n, mode),
    )


def _record(tmp_path, **fields):
    plan = soak.make_plan(1, 60.0)
    slots = [soak.VehicleSlot("v1", 1, "px4", 0)]
    record = soak.Record(plan, tmp_path, slots)
    for key, value in fields.items():
        setattr(record, key, value)
    return record


def _findings(**truths):
    return soak.Findings(truths, {}, {})


def test_a_log_line_that_is_not_one_json_object_is_a_violation(tmp_path):
    """Two events on one line (two processes' writes interleaved) are lost to every reader:
    the log's reader keeps the events it can and the check names the broken lines."""
    path = tmp_path / "daemon-0.log"
    path.write_text('{"event": "a"}\n{"event": "b"}{"event": "c"}\n[1]\n{"event": "d"}\n')
    record = _record(tmp_path, lifetimes=[soak.Lifetime(0, None, path, 0.0)])
    found = soak.gather(record)
    assert [e["event"] for e in found.events[0]] == ["a", "d"]
    (violation,) = soak.check_logs(record, found)
    assert violation.startswith("daemon 0: 2 of 4 log lines not JSON"), violation
    path.write_text('{"event": "a"}\n')
    assert soak.check_logs(record, soak.gather(record)) == []


def test_a_landing_passes_and_a_fall_is_a_crash(tmp_path):
    record = _record(tmp_path)
    landing = _truth([-0.02, -0.01, 0.0, 0.0], vd_m_s=[0.5, 0.5, 0.0, 0.0])
    assert soak.check_touchdowns(record, _findings(v1=landing)) == []
    fall = _truth([-0.2, -0.1, 0.0, 0.0], vd_m_s=[2.0, 2.2, 0.0, 0.0])
    (crash,) = soak.check_touchdowns(record, _findings(v1=fall))
    assert "hit the ground at 2.20 m/s" in crash


def test_a_hard_touchdown_is_explained_by_the_truth_and_the_daemon_s_log(tmp_path):
    """A failure seen once (a CI run) must say its cause: the moment's truth rows and the
    rows of the daemon's control.csv on the vehicle's clock before it, with the phase."""
    t = np.arange(400) * soak.STEP_S
    down = np.where(t < 7.0, -0.3, np.minimum(-0.3 + 0.5 * 9.81 * (t - 7.0) ** 2, 0.0))
    rows = ["time_s,down_m,vd_m_s,cmd_thrust,armed,mode,landed_state"]
    rows += [
        f"{a:.3f},{d:.5f},{9.81 * max(a - 7.0, 0.0):.3f},0.4,1,GUIDED_NOGPS,2"
        for a, d in zip(t, down, strict=True)
    ]
    (tmp_path / "truth-1.csv").write_text("\n".join(rows) + "\n")
    flight = tmp_path / "flights" / "v1-20261217T000000Z"
    flight.mkdir(parents=True)
    control = ["vehicle_time_s,phase,fresh,meas_d,cmd_thrust"]
    control += [f"{a:.3f},{'flying' if a < 7.0 else 'touchdown'},1,-0.3,0.4" for a in t]
    (flight / "control.csv").write_text("\n".join(control) + "\n")
    truth = soak.Truth(
        t,
        np.column_stack([0 * t, 0 * t, down]),
        np.column_stack([0 * t, 0 * t, np.gradient(down, t)]),
        0 * t,
        np.ones(t.size, dtype=bool),
        np.full(t.size, "GUIDED_NOGPS"),
    )
    record = _record(tmp_path)
    text = soak.explain(record, _findings(v1=truth))
    (moment,) = soak.unsafe_moments(_findings(v1=truth))
    assert moment[0] == "v1" and 7.2 < moment[1] < 7.3, moment
    assert text.startswith("v1 (px4, system id 1): touchdown 2.")
    assert "daemon, v1-20261217T000000Z" in text
    # the phase change is shown, whatever the decimation
    assert "7.000 touchdown" in text and "6.980 flying" in text
    assert soak.explain(record, _findings(v1=_truth([-1.0, -0.5, 0.0], [0.5, 0.5, 0.0]))) == ""
    # a flight that ended before the moment (the vehicle released): how it ended is said
    (flight / "control.csv").write_text("\n".join(control[:200]) + "\n")  # to 3.96 s
    metas = {flight: {"ending": "PILOT_TOOK_OVER", "reason": "the vehicle left our mode"}}
    text = soak.explain(record, soak.Findings({"v1": truth}, {}, metas))
    assert "daemon, " not in text
    assert (
        "its last flight before, v1-20261217T000000Z, ended at 3.96 s: PILOT_TOOK_OVER "
        "(the vehicle left our mode)" in text
    ), text


def test_the_fence_the_tilt_and_a_fly_away_are_caught(tmp_path):
    record = _record(tmp_path)
    edge = soak.GEOFENCE_MAX_NED_M[0]
    inside = _truth([-1.0, -1.0], north_m=[edge - 0.1, edge - 0.1], tilt_deg=30.0)
    for check in (soak.check_fence, soak.check_tilt, soak.check_flyaway):
        assert check(record, _findings(v1=inside)) == []
    outside = _truth([-1.0, -1.0], north_m=[edge - 0.1, edge + 0.1])
    assert "outside the fence" in soak.check_fence(record, _findings(v1=outside))[0]
    high = _truth([-1.0, -soak.CEILING_M - 0.1])
    assert "ceiling" in soak.check_fence(record, _findings(v1=high))[0]
    flipped = _truth([-1.0, -1.0], tilt_deg=70.0)
    assert "tilted 70°" in soak.check_tilt(record, _findings(v1=flipped))[0]
    fast = _truth([-1.0, -1.0])
    fast.v[1, 0] = 6.0
    assert "6.0 m/s" in soak.check_flyaway(record, _findings(v1=fast))[0]


def test_an_excursion_with_no_daemon_alive_is_the_failsafes_and_counted_apart(tmp_path):
    edge = soak.GEOFENCE_MAX_NED_M[0]
    away = _truth([-1.0] * 4, north_m=[edge - 1.0, edge + 0.5, edge + 2.0, edge + 1.0])
    record = _record(tmp_path)
    assert soak.check_fence(record, _findings(v1=away))  # a daemon was flying it
    record.unflown["v1"].append([0.0, 0.01])  # killed, heard again at 0.01 s
    assert soak.check_fence(record, _findings(v1=away)) == []
    ((t, farthest, unflown),) = soak.excursions(record, away, "v1")
    assert unflown and farthest == edge + 2.0 and t == soak.STEP_S


def test_setpoints_to_a_released_vehicle_are_fighting_the_pilot(tmp_path):
    def look(t, phase, sent):
        return (t, 0, {"name": "v1", "phase": phase, "setpoints_sent": sent})

    calm = [look(1.0, "flying", 10), look(2.0, "released", 60), look(3.0, "released", 60)]
    record = _record(tmp_path, statuses=calm)
    assert soak.check_not_fought(record, _findings()) == []
    record.statuses = [*calm, look(4.0, "released", 75)]
    assert "15 setpoints sent while released" in soak.check_not_fought(record, _findings())[0]
    # a PX4 vehicle taken over and handed back: OFFBOARD must not come back
    held = _truth([-1.0] * 6, mode="AUTO.LOITER")
    record.statuses = calm
    record.pilot = [{"vehicle": "v1", "manoeuvre": "hand_back", "mode": "ours", "t": 0.05}]
    assert soak.check_not_fought(record, _findings(v1=held)) == []
    held.mode[3:] = "OFFBOARD"
    assert "OFFBOARD again" in soak.check_not_fought(record, _findings(v1=held))[0]


def test_memory_growth_and_descriptor_leaks_are_caught(tmp_path):
    class Process:
        pid = 100

    def life(rss_mb, fds):
        samples = [
            {"t": float(t), "pids": {100: {"rss_kb": r * 1024, "fds": f, "log_fds": 0}}}
            for t, (r, f) in enumerate(zip(rss_mb, fds, strict=True))
        ]
        return soak.Lifetime(0, Process(), tmp_path / "d.log", 0.0, samples=samples)

    warm = round(soak.warm_up_s(_record(tmp_path))) + 1
    flat = life([50.0] * (warm + 20), [14] * (warm + 20))
    record = _record(tmp_path, lifetimes=[flat])
    assert soak.check_memory(record, _findings()) == []
    assert soak.check_descriptors(record, _findings()) == []
    growing = life(
        [50.0] * warm + list(np.linspace(50, 60, 20)), [14] * warm + [14] * 10 + [16] * 10
    )
    record.lifetimes = [growing]
    assert "RSS grew" in soak.check_memory(record, _findings())[0]
    assert "grew by 2 (14..16)" in soak.check_descriptors(record, _findings())[0]
    # a moment with one more (a connection of ours, a worker's restart) is not a leak
    blip = life([50.0] * (warm + 20), [14] * (warm + 10) + [15] + [14] * 9)
    record.lifetimes = [blip]
    assert soak.check_descriptors(record, _findings()) == []


def test_the_plan_is_the_seed_s(tmp_path):
    first, again = soak.make_plan(7, 600.0), soak.make_plan(7, 600.0)
    assert first.events == again.events and first.scenarios == again.scenarios
    assert first.events != soak.make_plan(8, 600.0).events
    kinds = {name for _, name in first.events}
    assert {"pilot", "hostile_burst", "daemon_sigkill"} <= kinds
    # each fault kind lands in the scenario the emulator validates
    import yaml

    from sim_bridge.scenario import parse_scenario

    for data in first.scenarios.values():
        parse_scenario(yaml.safe_dump(data))


def test_a_short_soak_has_no_unsafe_outcome(tmp_path):
    """Two simulated minutes (about 45 s of wall time here): every check of the long
    soak, and what it was put through."""
    result, violations = soak.run_soak(seed=3, minutes=2.0, out=tmp_path / "soak")
    print(soak.table(result))
    moments = tmp_path / "soak" / "moments.txt"
    if moments.exists():  # what the daemon did before each unsafe moment: its cause
        print(moments.read_text())
    bad = [f"{name}: {v}" for name, found in violations.items() for v in found]
    assert not bad, "\n".join(bad)
    assert result["unsafe_outcomes"] == 0
    assert result["simulated_s"] >= 118.0
    assert result["flights"] >= 4 and result["endings"].get("LANDED", 0) >= 1
    assert result["daemon_sigkills"] >= 1 and result["daemon_lifetimes"] >= 2
    assert result["hostile_total"] > 0 and result["pilot_commands"] >= 1
    assert result["rss_growth_max_mb"] <= soak.RSS_GROWTH_MB
