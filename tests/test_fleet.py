"""Real time (issue 9): each sample answered at once, the 50 Hz kept when samples are
lost, a fleet behind one `emulator --vehicles M` flown by one daemon's workers, and the
tick budget refusing and shedding what it cannot serve. Real processes, real UDP, the
emulator's truth and its outside-view timing (kernel receive stamps)."""

import json
import os
import re
import signal
import subprocess
import time

import numpy as np
import pytest
from flights import EXECUTABLE, read_csv
from services import Daemon

from madrc_offboard import budget
from madrc_offboard import fleet as fleet_module
from madrc_offboard.budget import prior_tick_s
from madrc_offboard.config import parse_config
from madrc_offboard.demo import free_udp_ports
from madrc_offboard.flight_report import score_move
from madrc_offboard.mission import load_mission, mission_to_json

UNIT_RAMP = load_mission(EXECUTABLE.parents[2] / "madrc_offboard" / "missions" / "unit-ramp.yaml")
# The longest setpoint gap a test allows. The vehicle's failsafe sees 500 ms (PX4's offboard
# loss, the emulator's). A CI VM has held every process at once: in stop 24's run v1's
# setpoints and the emulator's states to it stopped together for 165 ms (its latency max
# 18 ms: no state waited), another vehicle's setpoints for 191 ms, and the ramp limits held.
# Such stalls are the machine's; gaps over 40 ms on a quiet one are bench_fleet.py's figure.
MAX_GAP_MS = 300.0


class Fleet:
    """`emulator --vehicles M` in real time, and a daemon with a link to each vehicle."""

    def __init__(self, tmp_path, vehicles: int, *flags: str, service: str = "", config=""):
        self.tmp_path = tmp_path
        self.base = free_udp_ports(vehicles)
        self.timing = tmp_path / "timing.json"
        self.names = [f"v{k + 1}" for k in range(vehicles)]
        self.emulator = subprocess.Popen(
            [
                str(EXECUTABLE),
                "emulator",
                "--vehicles",
                str(vehicles),
                "--connect",
                f"udpout:127.0.0.1:{self.base}",
                "--truth",
                str(tmp_path / "truth.csv"),
                "--timing-out",
                str(self.timing),
                *flags,
            ],
            stderr=subprocess.PIPE,
            text=True,
        )
        ports = {name: self.base + k for k, name in enumerate(self.names)}
        self.daemon = Daemon(tmp_path, ports, config, clock="realtime", service=service)

    def start(self) -> "Fleet":
        self.daemon.start(timeout_s=60)
        self.daemon.wait(
            lambda: all(v["link"] == "up" and v["position_ned_m"] for v in self.status()),
            60,
            "every link",
        )
        return self

    def status(self) -> list[dict]:
        return self.daemon.status()["vehicles"]

    def ask(self, request: dict) -> dict:
        from madrc_offboard import control_socket

        return control_socket.request(self.daemon.socket, request, timeout_s=20.0)

    def stop(self) -> list[dict]:
        """Both stopped; each vehicle's outside-view timing, in system-id order."""
        code = self.daemon.stop() if self.daemon.process else 0
        if self.emulator.poll() is None:
            self.emulator.terminate()
        self.emulator.communicate(timeout=60)
        assert code == 0, self.daemon.stderr[-2000:]
        timing = json.loads(self.timing.read_text())
        return timing if isinstance(timing, list) else [timing]

    def truth(self, k: int) -> list[dict]:
        return read_csv(self.tmp_path / f"truth-{k + 1}.csv")

    def control(self, name: str) -> list[dict]:
        directory = sorted((self.tmp_path / "flights").glob(f"{name}-*"))[-1]
        return read_csv(directory / "control.csv")


def _ramp_figures(fleet: Fleet, k: int) -> dict:
    """The unit ramp's figures on vehicle k's truth, from the move's start to the
    landing's (vehicle time, from its control log), as tests/flights.py scores one."""
    control = fleet.control(fleet.names[k])
    flying = [r for r in control if r["phase"] == "flying" and r["raw_n"]]
    first = float(flying[0]["raw_n"])
    t0 = next(float(r["vehicle_time_s"]) for r in flying if abs(float(r["raw_n"]) - first) > 1e-4)
    t1 = next(float(r["vehicle_time_s"]) for r in control if r["phase"] == "landing")
    truth = fleet.truth(k)
    t = np.array([float(r["time_s"]) for r in truth])
    p = np.array([[float(r["north_m"]), float(r["east_m"]), float(r["down_m"])] for r in truth])
    window = (t >= t0) & (t < t1)
    goal = np.array([float(flying[-1][f"raw_{axis}"]) for axis in "ned"])  # the ramp's end
    return score_move(t[window], p[window], p[np.searchsorted(t, t0)], goal)


def test_a_fleet_flies_the_ramp_together(tmp_path):
    """Six vehicles behind one emulator, two workers, one socket: all take off, fly the
    unit ramp and land together; they hold the ramp limits on their own truth, the
    setpoints keep their period, and each worker ticks several vehicles in one batch."""
    fleet = Fleet(tmp_path, 6, service="workers: 2").start()
    try:
        workers = fleet.daemon.status()["service"]["workers"]
        assert [len(w["vehicles"]) for w in workers] == [3, 3]
        assert fleet.ask({"command": "takeoff", "altitude_m": 1.0})["ok"]
        fleet.daemon.wait(lambda: all(v["phase"] == "flying" for v in fleet.status()), 90)
        time.sleep(2.0)
        started = fleet.ask({"command": "mission_start", "mission": mission_to_json(UNIT_RAMP)})
        assert started["ok"] and sorted(started["vehicles"]) == sorted(fleet.names), started
        fleet.daemon.wait(lambda: all(v["phase"] == "idle" for v in fleet.status()), 120)
        workers = fleet.daemon.status()["service"]["workers"]
        endings = [v["ending"] for v in fleet.status()]
    finally:
        timing = fleet.stop()
    loads = [
        {k: w[k] for k in ("largest_batch", "overruns", "late_ticks", "load", "lag_ms", "batch_ms")}
        for w in workers
    ]
    # every vehicle landed of its own flight: none shed by a sustained overrun. A transient
    # overrun second is counted by design (budget.py), and a VM's timer bursts (time.sleep
    # up to 9 ms late at p99) can make one: how often is bench_fleet.py's figure, not a test's
    assert endings == ["LANDED"] * 6, endings
    assert all(w["largest_batch"] >= 2 for w in workers), loads
    figures = [_ramp_figures(fleet, k) for k in range(6)]
    settles = [f["settle_after_moving_s"] for f in figures]
    for k in range(6):
        assert figures[k]["sse_cm"] <= 1.0 and figures[k]["overshoot_cm"] <= 5.0, (k, figures)
        assert fleet.truth(k)[-1]["armed"] == "0"
    # the ramp's settle limit, 2.5 s, on the fleet's median; every vehicle within 3.5 s.
    # The overshoot (1.4-1.8 cm) is close to the 2 cm settle band: a scheduling hiccup's
    # extra 3 mm crosses it and a vehicle's settle time jumps from 1.26 s to 2.7-2.8 s
    # (two vehicles of six, in 2 of 11 runs on this 2-core VM). bench_fleet.py measures
    # every vehicle against 2.5 s on a quiet machine.
    assert None not in settles and np.median(settles) <= 2.5, figures
    assert max(settles) <= 3.5, figures
    # the setpoints keep their period: a vehicle ticked at a doubled period would put p50
    # at 40 ms, one doubled once in a few would make a fifth of its gaps 40 ms or more.
    # On a 2-core VM shared by the emulator and two workers the scheduler holds a worker
    # past a period now and then (gaps of 36-42 ms; a CI VM's timers have come back 15 ms
    # late in bursts): how often is bench_fleet.py's figure on a quiet machine, not a
    # test's. MAX_GAP_MS: a gap no failsafe sees, and the machine's stalls.
    for t in timing:
        periods = t["setpoint_period_ms"]
        assert periods["count"] > 500 and 18.0 < periods["p50"] < 22.0, (timing, loads)
        assert t["max_gap_ms"] < MAX_GAP_MS, (timing, loads)
        assert t["gaps_over_40ms"] <= 0.03 * periods["count"], (timing, loads)


def test_lost_samples_keep_the_period_and_the_rest_are_answered_at_once(tmp_path):
    """One vehicle, 20 % of its datagrams lost: each sample that comes is answered within
    a few ms of its arrival (the daemon's own stamps), a lost one is replaced by a tick
    at the deadline — the vehicle sees no setpoint gap of two periods."""
    fleet = Fleet(tmp_path, 1, "--loss", "0.2", service="workers: 1")
    fleet.truth = lambda k: read_csv(tmp_path / "truth.csv")
    fleet.start()
    hold = "takeoff_altitude: 1.0\nsegments:\n  - hold: {duration: 6.0}\nland: true\n"
    try:
        assert fleet.ask({"command": "takeoff", "altitude_m": 1.0})["ok"]
        fleet.daemon.wait(lambda: fleet.status()[0]["phase"] == "flying", 90)
        from madrc_offboard.mission import parse_mission

        mission = mission_to_json(parse_mission(hold))
        assert fleet.ask({"command": "mission_start", "mission": mission})["ok"]
        fleet.daemon.wait(lambda: fleet.status()[0]["phase"] == "idle", 90)
    finally:
        timing = fleet.stop()
    rows = [r for r in fleet.control("v1") if r["phase"] == "flying" and r["period_ms"]]
    fresh = [float(r["latency_ms"]) for r in rows if r["fresh"] == "1" and r["latency_ms"]]
    stale = [r for r in rows if r["fresh"] == "0"]
    assert len(stale) > 0.05 * len(rows)  # the loss was there …
    # … and each sample that came was answered at once: at a deadline's phase instead
    # (uniform over the period) the median would be 10 ms. At once it is the tick's cost
    # and the loop's wake-up (0.5-1 ms here; 2.6 ms seen on a loaded 2-core CI VM)
    assert np.percentile(fresh, 50) < 6.0
    periods = np.array([float(r["period_ms"]) for r in rows])
    assert 18.0 < np.percentile(periods, 50) < 22.0
    # a lost sample's deadline: 23 ms, not 40 (a doubled period). 20 % of the periods
    # follow a loss: doubled, p90 would be 40 ms. The margin is for the machine's timers
    # (a 2-core VM's sleep(5 ms) has come back 9-15 ms late in bursts)
    assert np.percentile(periods, 90) < 32.0
    # as the vehicle saw it: setpoint losses (20 % of them) make the only long gaps
    assert timing[0]["setpoint_period_ms"]["p50"] < 22.0


def test_a_vehicle_gone_silent_alone_is_ticked_on_its_deadline(tmp_path):
    """The emulator stopped (SIGSTOP) for 200 ms, three times in a hover — under the stale
    hold's 0.3 s: the daemon ticks every period on its deadline, without a sample. So a
    setpoint gap in which the vehicle sent no state either (sim_bridge/timing.py's
    unasked gaps, bench_fleet.py's "with the emulator held too") is the machine holding
    both processes, not the daemon waiting for its samples."""
    fleet = Fleet(tmp_path, 1, service="workers: 1").start()
    try:
        assert fleet.ask({"command": "takeoff", "altitude_m": 1.0})["ok"]
        fleet.daemon.wait(lambda: fleet.status()[0]["phase"] == "flying", 90)
        time.sleep(2.0)
        for _ in range(3):
            os.kill(fleet.emulator.pid, signal.SIGSTOP)
            time.sleep(0.2)
            os.kill(fleet.emulator.pid, signal.SIGCONT)
            time.sleep(1.0)
        assert fleet.ask({"command": "land"})["ok"]
        fleet.daemon.wait(lambda: fleet.status()[0]["phase"] == "idle", 60)
    finally:
        fleet.stop()
    rows = [r for r in fleet.control("v1") if r["phase"] == "flying" and r["period_ms"]]
    silences, run = [], []  # runs of ticks without a fresh sample
    for row in rows:
        if row["fresh"] == "0":
            run.append(float(row["period_ms"]))
        elif run:
            silences.append(run)
            run = []
    # 200 ms is 10 periods: a silence of 6 ticks or more is a stop (a late sample makes 1)
    stops = [s for s in silences if len(s) >= 6]
    assert len(stops) == 3, [len(s) for s in silences]
    for periods in stops:  # each period ticked on its deadline, not waited through
        assert len(periods) <= 12 and np.median(periods) < 23.0, periods


def test_vehicles_on_the_ground_stream_at_the_idle_rate(tmp_path):
    """service.idle_stream_hz: a vehicle on the ground streams its position at 10 Hz (a
    fleet's idle vehicles cost their datagrams); a take-off asks for 50 Hz first, the
    flight answers its samples as they come, and the landing brings the rate down again
    — the other vehicle's stays at 10 Hz throughout."""
    fleet = Fleet(tmp_path, 2, service="workers: 1, idle_stream_hz: 10").start()

    def rates() -> dict:
        return {v["name"]: v["stream_hz"] for v in fleet.status()}

    def near(rate, hz) -> bool:
        return rate is not None and abs(rate - hz) < 0.1 * hz

    def worker() -> dict:
        return fleet.daemon.status()["service"]["workers"][0]

    try:
        fleet.daemon.wait(lambda: all(near(r, 10) for r in rates().values()), 20, "10 Hz")
        answer = fleet.ask({"command": "takeoff", "vehicle": "v1", "altitude_m": 1.0})
        assert answer["ok"], answer
        fleet.daemon.wait(lambda: fleet.status()[0]["phase"] == "flying", 60, "v1 flying")
        time.sleep(2.0)  # a hover's worth of ticks for the log (landed at once: 0-2 rows)
        flying = rates()
        # v2 on the ground is measured as such: its load is in the budget, not free
        # and not v1's tick
        fleet.daemon.wait(lambda: (worker().get("ground_load") or 0) > 0, 10, "ground load")
        ground = worker()
        fleet.ask({"command": "land", "vehicle": "v1"})
        fleet.daemon.wait(lambda: fleet.status()[0]["phase"] == "idle", 60, "v1 landed")
        fleet.daemon.wait(lambda: near(rates()["v1"], 10), 20, "v1 back at 10 Hz")
        after = rates()
    finally:
        fleet.stop()
    assert near(flying["v1"], 50) and near(flying["v2"], 10), flying
    assert 0 < ground["ground_load"] < ground["load"], ground
    assert near(after["v2"], 10), after
    rows = [r for r in fleet.control("v1") if r["phase"] == "flying"]
    fresh = sum(r["fresh"] == "1" for r in rows)
    assert len(rows) > 50 and fresh > 0.9 * len(rows), (fresh, len(rows))  # each its sample


def test_a_takeoff_whose_stream_stays_at_the_idle_rate_is_refused(tmp_path):
    """The flight's rate is asked and measured before the take-off goes on: a vehicle
    that streams no faster than 20 Hz (the emulator's max_stream_hz) is refused after
    two asks, with the rate it comes at, never armed — and goes back to the idle rate."""
    scenario = tmp_path / "slow.yaml"
    scenario.write_text("autopilot: {max_stream_hz: 20}\n")
    fleet = Fleet(
        tmp_path, 1, "--scenario", str(scenario), service="workers: 1, idle_stream_hz: 10"
    ).start()

    def at_idle_rate() -> bool:
        rate = fleet.status()[0]["stream_hz"]  # read once: it is None again once refused
        return rate is not None and abs(rate - 10) < 1

    try:
        fleet.daemon.wait(at_idle_rate, 20, "10 Hz")
        assert fleet.ask({"command": "takeoff", "vehicle": "v1", "altitude_m": 1.0})["ok"]
        fleet.daemon.wait(lambda: fleet.status()[0]["ending"] == "REFUSED", 30, "refused")
        reason = fleet.status()[0]["reason"]
        fleet.daemon.wait(at_idle_rate, 20, "10 Hz")
    finally:
        fleet.stop()
    assert "did not come to service.stream_hz 50 Hz for the flight (it comes at" in reason, reason
    assert "asked twice" in reason and re.search(r"at (19|20|21)\.\d Hz", reason), reason
    assert all(r["armed"] == "0" for r in read_csv(tmp_path / "truth.csv"))  # one vehicle


def test_a_takeoff_asked_before_the_vehicle_has_a_position_measures_its_rate_after(tmp_path):
    """ArduCopter sends no LOCAL_POSITION_NED before its EKF is ready (the emulator: 6 s
    after boot). A take-off asked before then waits for the vehicle, and only then
    measures the flight's stream rate — measured at once, SITL's take-off was refused
    for "no measured rate" (``service.idle_stream_hz`` set)."""
    scenario = tmp_path / "warming.yaml"
    scenario.write_text("autopilot: {estimator_ready_s: 6}\n")
    flags = ("--autopilot", "ardupilot", "--guid-options", "8", "--scenario", str(scenario))
    fleet = Fleet(tmp_path, 1, *flags, service="workers: 1, idle_stream_hz: 10")
    fleet.daemon.start(timeout_s=60)
    try:
        fleet.daemon.wait(lambda: fleet.status()[0]["link"] == "up", 30, "the link")
        assert fleet.status()[0]["position_ned_m"] is None  # not yet: its EKF warms up
        assert fleet.ask({"command": "takeoff", "vehicle": "v1", "altitude_m": 1.0})["ok"]
        fleet.daemon.wait(
            lambda: fleet.status()[0]["phase"] == "flying" or fleet.status()[0]["ending"],
            90,
            "the take-off",
        )
        status = fleet.status()[0]
        if status["phase"] == "flying":
            fleet.ask({"command": "land", "vehicle": "v1"})
            fleet.daemon.wait(lambda: fleet.status()[0]["phase"] == "idle", 60, "landed")
    finally:
        fleet.stop()
    assert status["phase"] == "flying", status


def test_takeoffs_past_the_budget_are_refused(tmp_path):
    """A budget of 5 % of a core: six take-offs at once are refused, all of them, with
    the figures (even at the prior cost of a tick, six need more)."""
    fleet = Fleet(tmp_path, 6, service="workers: 1, tick_budget: 0.05").start()
    try:
        refused = fleet.daemon.cli("takeoff", "--alt", "1.0")
        status = fleet.status()
    finally:
        fleet.stop()
    assert refused.returncode == 3 and "cannot serve 6 vehicles at 50 Hz" in refused.stderr
    assert "service.tick_budget 5%" in refused.stderr
    assert all(v["phase"] == "idle" for v in status)
    assert all(r["armed"] == "0" for k in range(6) for r in fleet.truth(k))


def test_takeoffs_that_could_not_be_answered_in_time_are_refused(tmp_path):
    """Within its CPU budget, a worker whose vehicles' samples, arriving together, would
    be answered past service.tick_late_ms refuses the take-offs, with the figures: within
    80 % of 1.4 ms, a lone vehicle is answered (the prior cost of a tick: 0.4 ms, and the
    idle load's share of a period), three are not."""
    fleet = Fleet(tmp_path, 3, service="workers: 1, tick_late_ms: 1.4").start()
    try:
        refused = fleet.daemon.cli("takeoff", "--alt", "1.0")
        # the worker's figures as the refusal judged them (a take-off may time the step
        # again: once more than fleet.RECALIBRATE_S after the worker's start)
        judged = fleet.daemon.status()["service"]["workers"][0]
        status = fleet.status()
        one = fleet.ask({"command": "takeoff", "vehicle": "v1", "altitude_m": 1.0})
    finally:
        fleet.stop()
    assert refused.returncode == 3, refused.stderr
    assert "cannot answer 3 vehicles within service.tick_late_ms (1.4 ms)" in refused.stderr
    # fewer than the three asked; how many depends on the idle load the worker measured
    # (a loaded CI machine's left room for none by the model: "it answers 0")
    answers = re.search(r"it answers (\d+) \(it flies 0\)", refused.stderr)
    assert answers and int(answers[1]) < 3, refused.stderr
    assert all(v["phase"] == "idle" for v in status)
    assert one["ok"], one
    # judged on the prior, from this machine's float step as the worker timed it
    assert judged["step_us"] > 0 and not judged["tick_learned"], judged
    prior_ms = 1000 * prior_tick_s(judged["step_us"] / 1e6)
    assert judged["tick_ms"] == pytest.approx(prior_ms, rel=0.01), judged
    said = re.search(r"\(([\d.]+) ms a tick each, before any is measured", refused.stderr)
    assert said and float(said[1]) == pytest.approx(prior_ms, abs=0.006), refused.stderr


def test_a_sustained_overrun_lands_the_vehicle_and_stops_new_ones(tmp_path):
    """One vehicle costs more than a 5 % budget once it flies: each second over it is
    said and counted (status, STATUS line); after three in a row it is landed by our
    controller, and no take-off is taken until the worker has recovered. It flies the
    P-P law, on ``core.step``: on floats (control/one.py) the MADRC vehicle costs 3-4.6 %
    of a core, too close to the 2 % a take-off is judged on before its cost is known."""
    fleet = Fleet(
        tmp_path, 2, service="workers: 1, tick_budget: 0.05", config="controller: {law: pp}\n"
    )
    fleet.start()
    try:
        answer = fleet.ask({"command": "takeoff", "vehicle": "v1", "altitude_m": 1.0})
        assert answer["ok"], answer
        # the overrun is sustained before the climb ends: v1 may be shed within a poll of
        # reaching its hover, so the wait is for its landing (or its end), not its hover
        fleet.daemon.wait(
            lambda: (
                fleet.daemon.vehicle("v1")["phase"] in ("landing", "touchdown")
                or fleet.daemon.vehicle("v1")["ending"] is not None
            ),
            120,
            "the overrun's landing",
        )
        service = fleet.daemon.status()["service"]
        again = fleet.ask({"command": "takeoff", "vehicle": "v2", "altitude_m": 1.0})
        fleet.daemon.wait(lambda: fleet.daemon.vehicle("v1")["phase"] == "idle", 60)
        ending = fleet.daemon.vehicle("v1")["ending"]
    finally:
        fleet.stop()
    assert service["workers"][0]["overruns"] >= 3 and service["workers"][0]["shed"] >= 1
    assert "tick overruns" in service["status"]
    assert not again["ok"] and "overrun" in again["error"], again
    events = fleet.daemon.events()
    assert any(e["event"] == "tick_overrun" for e in events)
    shed = next(e for e in events if e["event"] == "tick_overrun_landing")
    assert shed["vehicle"] == "v1" and shed["budget"] == 0.05 and shed["load"] > 0.05
    landing = next(e for e in events if e["event"] == "phase" and e["phase"] == "landing")
    assert landing["reason"].startswith(
        "landed by the tick budget, the newest first: the daemon is overrun ("
    ), landing
    # shed in its climb, its take-off fails saying so (before: "take-off ended: ")
    for failed in (e for e in events if e["event"] == "request_failed"):
        assert failed["error"].startswith("v1: take-off ended: landing (landed by the tick")
    assert ending == "LANDED", ending
    assert fleet.truth(0)[-1]["armed"] == "0" and float(fleet.truth(0)[-1]["down_m"]) == 0.0
    assert all(r["armed"] == "0" for r in fleet.truth(1))


def test_a_worker_killed_in_real_time_leaves_the_other_workers_vehicle_flying(tmp_path):
    """Real time, two workers behind one emulator: worker 0 SIGKILLed while both vehicles
    hover. v2 (worker 1) keeps its hover and its setpoint stream — as the emulator saw
    it — through the kill and the restart (a new worker importing beside it on two
    cores); v1 is landed, by its autopilot's failsafe or the restarted worker's orphan
    rule."""
    fleet = Fleet(tmp_path, 2, service="workers: 2").start()
    try:
        workers = fleet.daemon.status()["service"]["workers"]
        assert [w["vehicles"] for w in workers] == [["v1"], ["v2"]]
        assert fleet.ask({"command": "takeoff", "altitude_m": 1.0})["ok"]
        # hovering: the climb goes on in the phase "flying" until the reference reaches
        # the hover point (CI once killed mid-climb, and v2's hover before the land was 3 s)
        fleet.daemon.wait(
            lambda: all(
                v["phase"] == "flying" and abs(v["position_ned_m"][2] + 1.0) < 0.02
                for v in fleet.status()
            ),
            90,
            "both hovering",
        )
        time.sleep(2.0)
        os.kill(workers[0]["pid"], signal.SIGKILL)
        killed_at = time.monotonic()
        fleet.daemon.wait(
            lambda: (
                fleet.daemon.status()["service"]["workers"][0]["alive"]
                and fleet.daemon.status()["service"]["workers"][0]["restarts"] == 1
            ),
            30,
            "worker 0 restarted",
        )
        time.sleep(max(0.0, 4.0 - (time.monotonic() - killed_at)))
        v2 = fleet.daemon.vehicle("v2")
        fleet.daemon.wait(lambda: not fleet.daemon.vehicle("v1")["armed"], 60, "v1 landed")
        assert fleet.ask({"command": "land", "vehicle": "v2"})["ok"]
        fleet.daemon.wait(lambda: fleet.daemon.vehicle("v2")["phase"] == "idle", 60)
        ending = fleet.daemon.vehicle("v2")["ending"]
    finally:
        timing = fleet.stop()
    assert v2["phase"] == "flying" and abs(v2["position_ned_m"][2] + 1.0) < 0.05, v2
    assert ending == "LANDED", ending
    # v2 through the kill and the restart (its whole hover, as its control log measured
    # it, from 1 s after the climb's reference reached the hover point): within 5 cm of it
    flying = [r for r in fleet.control("v2") if r["phase"] == "flying"]
    hover_at = next(float(r["time_s"]) for r in flying if r["raw_d"] == flying[-1]["raw_d"])
    window = [r for r in flying if float(r["time_s"]) > hover_at + 1.0]
    errors = [
        np.linalg.norm([float(r[f"meas_{a}"]) - float(r[f"raw_{a}"]) for a in "ned"])
        for r in window
    ]
    # the kill came 2 s into the hover (1 s into this window) and the land 4 s or more
    # after it: the window spans the kill and the restart, a row each tick of it
    span_s = float(window[-1]["time_s"]) - float(window[0]["time_s"])
    assert span_s > 4.5 and len(window) > 45 * span_s, (span_s, len(window))
    assert max(errors) < 0.05, max(errors)
    # its setpoints, as the emulator received them: never a gap the failsafe would see
    # (MAX_GAP_MS), nor a doubled period at the median — the kill and the new worker's
    # import share the two cores with it (gaps to 40-60 ms may come then)
    assert timing[1]["max_gap_ms"] < MAX_GAP_MS, timing[1]
    assert 18.0 < timing[1]["setpoint_period_ms"]["p50"] < 22.0, timing[1]
    v1 = fleet.truth(0)  # v1's setpoints stopped: its autopilot landed it
    assert {r["mode"] for r in v1} & {"AUTO.LAND", "AUTO.LOITER"}, {r["mode"] for r in v1}
    assert v1[-1]["armed"] == "0" and float(v1[-1]["down_m"]) == 0.0
    died = next(e for e in fleet.daemon.events() if e["event"] == "worker_died")
    assert died["worker"] == 0 and died["died"] == "killed by signal 9"


def test_a_takeoff_times_the_machine_again_while_nothing_flies(tmp_path, monkeypatch):
    """The fleet's shell (no link opened): a take-off judged on the prior times the
    core's float step again, at most once in RECALIBRATE_S, and not while a vehicle of
    the worker flies (the timing holds its loop) nor once a tick is learnt."""
    config = parse_config('vehicles: [{name: alpha, connect: "udpin:127.0.0.1:14999"}]\n')
    timed = []
    monkeypatch.setattr(
        fleet_module, "float_step_s", lambda params: timed.append(1) or 2 * budget.NOMINAL_STEP_S
    )
    clock = [1000.0]
    monkeypatch.setattr(fleet_module.time, "monotonic", lambda: clock[0])
    fleet = fleet_module.Fleet([(0, config.vehicles[0])], config, tmp_path)
    assert len(timed) == 1 and fleet.budget.tick_s == pytest.approx(2 * budget.PRIOR_TICK_S)
    fleet._calibrate_prior(0)  # within RECALIBRATE_S of the last timing
    assert len(timed) == 1
    clock[0] += fleet_module.RECALIBRATE_S
    fleet._calibrate_prior(1)  # one flies
    assert len(timed) == 1
    fleet._calibrate_prior(0)
    assert len(timed) == 2
    clock[0] += fleet_module.RECALIBRATE_S
    fleet.budget.learned = True
    fleet._calibrate_prior(0)
    assert len(timed) == 2
