"""`make sitl-test`: fly scenarios on the real autopilot SITLs the user built, and score them.

Opt-in, never part of `make test` (CI has no firmware). Nothing here builds firmware: it
runs binaries from source trees that the user built, named by environment variables:

- ``PX4_SITL``: a PX4-Autopilot tree with ``build/px4_sitl_default/bin/px4`` (SIH, headless)
- ``ARDUPILOT_SITL``: an ArduPilot tree with ``build/sitl/bin/arducopter``

A firmware whose variable is unset or whose binary is missing is "not found, skipped";
none found exits 2. Each run (firmware × scenario) is a fresh SITL in its own network
namespace (``unshare -n -m``: loopback up, so that ports never clash, and a private
/tmp, where PX4 keeps its instance lock), under ``nice -n 5``:
this script re-executes itself there with ``--run-one``. In the namespace, the SITL, the
harness's second MAVLink link (scorer.Recorder), `fly` (or the daemon) and the relay live
together. Figures come from the firmware's own LOCAL_POSITION_NED, HEARTBEAT and
STATUSTEXT on the harness's link, never from what `fly` says about itself (except its
exit code, its one-line reason, and its tlog for setpoints sent after a take-over).

    python tools/sitl/sitl_test.py [--firmware px4|ardupilot]... [--scenario NAME]...
                                   [--out DIR] [--json] [--config F] [--bring-up]

``--signing`` (issue 10): before the scenario, a fresh key (``keys new``) is installed with
``keys install`` over a link of its own (ArduPilot: TCP 5763, SERIAL2; ArduPilot takes an
unsigned SETUP_SIGNING on any link while it has no key), confirmed by a HEARTBEAT
signed with it; then `fly` flies with that key and ``security.signing: required``. The
harness's own link (TCP 5760, SERIAL0: ArduPilot's "USB", where it always accepts
unsigned frames) keeps recording and commanding unsigned.

``--bring-up`` is issue 8's bring-up, per firmware: ``identify --connect`` (from
``--config``), ``tune`` of the vehicle.yaml it wrote, then the ramp and diagonal flights
on the tuned.yaml — the commands a user would run, nothing edited by hand.

Exit status: 0 every check passed, 1 some check failed, 2 no firmware found.
"""

from __future__ import annotations

import argparse
import glob
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(Path(__file__).resolve().parent))

import scorer  # noqa: E402
from relay import Relay  # noqa: E402

from madrc_offboard.autopilots import dialect_for  # noqa: E402
from madrc_offboard.demo import stop_process  # noqa: E402

SCENARIOS = ("ramp", "diagonal", "sigterm", "kill", "stale", "takeover")
# opt-in (--scenario identify, or --bring-up): `identify --connect`'s flight and fit;
# a fleet of --vehicles SITL instances behind one `serve` (issue 9)
FLEET_SCENARIOS = ("fleet", "fleet-kill")
EXTRA_SCENARIOS = ("identify", *FLEET_SCENARIOS)
FLEET_VEHICLES = 4  # --vehicles' default: two a worker
FLEET_WORKERS = 2
FLEET_HOVER_S = 3.0  # all hovering, their ticks measured, before the missions are asked
FLEET_TAKEOFF_ROUNDS = 3  # take-offs refused are asked again once the others hover
FLEET_KILL_AFTER_S = 2.0  # into the missions' first hold (3 s): the ramps come after it
IDENTIFY_TIMEOUT_S = 420  # the flight (≤ 2 min armed) after the readiness wait, then the fit
BRING_UP_FLIGHTS = ("ramp", "diagonal")  # flown on tune's output after identify
TUNE_TIMEOUT_S = 1800  # tune's default budget takes 1–4 min on 2 cores
TARGET_M = 1.0
FLY_TIMEOUT_S = 300  # generous: `fly` itself waits for the vehicle to be ready
RUN_TIMEOUT_S = 600
RELAY_FLY_PORT = 14541
# `fly` (or `takeoff`) starts once the harness hears the vehicle, and no earlier than this
# after the SITL started (--fly-after; 0 by default: waiting is fly's job)
FLY_AFTER_S = float(os.environ.get("SITL_FLY_AFTER_S", "0"))
TRIGGER_HEIGHT_M = 0.5  # mid-mission actions start this long after passing this height …
TRIGGER_DELAY_S = 4.0  # … plus this delay (the vehicle is holding at 1 m by then)
KILL_HEIGHT_M = 0.5
# the scenario's move: its goal (absolute local NED, as in the mission) and how long the
# mission gives it, the ramp at 1 m/s and the 5 s hold after it (the landing follows)
MOVES = {"ramp": ((1.0, 0.0, -1.0), 1.0 + 5.0), "diagonal": ((1.0, 1.0, -1.0), 2**0.5 + 5.0)}
EXPECTED_EXIT = {  # fly's exit code (madrc_offboard/fly.py) each scenario should end with
    "ramp": (0, "0 LANDED"),
    "diagonal": (0, "0 LANDED"),
    "sigterm": (10, "10 SIGTERM"),
    "stale": (6, "6 POSITION_LOST"),
    "takeover": (7, "7 PILOT_TOOK_OVER"),
    "kill": (None, "-"),
    "identify": (0, "0 identified"),
}
LIMITS = {  # the "must show"
    "takeoff overshoot (cm)": 5.0,
    "hover reached (s)": 5.0,
    "SSE (cm)": 1.0,
    "settle after moving (s)": 2.5,
    "move overshoot (cm)": 5.0,
    "cross-track (cm)": 3.0,
    "touchdown to disarm (s)": 5.0,
    "kill to disarm (s)": 2.0,
    "stale drift (cm)": 50.0,
    "identification armed (s)": 120.0,  # issue 8: "all within 2 minutes of flight"
    "identification excursion (m)": 0.5,  # … "inside a 1 m box around the hover point"
}


@dataclass(frozen=True)
class Firmware:
    name: str
    variable: str
    binary: str  # inside the tree
    scorer_url: str  # the harness's link
    fly_url: str  # the link `fly` uses
    relay_vehicle: str  # the relay's side towards the vehicle
    install_url: str  # the link `keys install` uses (--signing)
    hold_mode: tuple[int, int]  # DO_SET_MODE custom main (and sub) of the take-over
    hold_custom_mode: int  # … as HEARTBEAT.custom_mode shows it
    setup: dict = field(default_factory=dict)  # parameters the site sets once

    def tree(self) -> Path | None:
        value = os.environ.get(self.variable)
        return Path(value) if value else None

    def missing(self) -> str | None:
        tree = self.tree()
        if tree is None:
            return f"{self.variable} is unset"
        if not (tree / self.binary).is_file():
            return f"no {tree / self.binary}"
        return None

    def start(self, run_dir: Path, instance: int = 0) -> subprocess.Popen:
        """The SITL, instance ``instance`` of a fleet (system id ``instance`` + 1, ports
        of its own, as PX4's ``-i`` and ArduPilot's ``-I`` give them)."""
        tree, work = self.tree(), run_dir / "work"
        work.mkdir()
        console = (run_dir / "sitl.log").open("w")
        if self.name == "px4":
            etc = tree / "build/px4_sitl_default/etc"
            command = [str(tree / self.binary), "-i", str(instance), "-d", "-w", str(work)]
            command.append(str(etc))
            env = {**os.environ, "PX4_SIM_MODEL": "sihsim_quadx", "PX4_SIMULATOR": "sihsim"}
            cwd = tree
        else:
            parm = tree / "Tools/autotest/default_params/copter.parm"
            command = [str(tree / self.binary), "--model", "quad", "--speedup", "1"]
            command += ["--defaults", str(parm), f"-I{instance}", "--sysid", str(instance + 1)]
            env, cwd = dict(os.environ), work
        return subprocess.Popen(
            command,
            cwd=cwd,
            env=env,
            stdin=subprocess.DEVNULL,
            stdout=console,
            stderr=subprocess.STDOUT,
            start_new_session=True,
        )

    def fleet_links(self, instance: int) -> tuple[str, str]:
        """(the harness's link, the daemon's) to instance ``instance`` of a fleet. PX4's
        GCS links all send to 14550 until they hear from someone: the harness speaks to
        each instance's own port, which it then answers."""
        if self.name == "px4":
            return f"udpout:127.0.0.1:{18570 + instance}", f"udpin:127.0.0.1:{14540 + instance}"
        return f"tcp:127.0.0.1:{5760 + 10 * instance}", f"tcp:127.0.0.1:{5762 + 10 * instance}"

    def land(self, recorder: scorer.Recorder) -> None:
        """The other GCS lands it: PX4 MAV_CMD_NAV_LAND, ArduPilot mode LAND (9)."""
        if self.name == "px4":
            recorder.command(21)
        else:
            recorder.set_mode(9)


FIRMWARES = {
    "px4": Firmware(
        "px4",
        "PX4_SITL",
        "build/px4_sitl_default/bin/px4",
        "udpin:127.0.0.1:14550",
        "udpin:127.0.0.1:14540",
        "udpin:127.0.0.1:14540",
        "udpin:127.0.0.1:14540",
        (4, 3),  # AUTO.LOITER
        (4 << 16) | (3 << 24),
    ),
    "ardupilot": Firmware(
        "ardupilot",
        "ARDUPILOT_SITL",
        "build/sitl/bin/arducopter",
        "tcp:127.0.0.1:5760",  # first: the SITL waits for this connection
        "tcp:127.0.0.1:5762",
        "tcp:127.0.0.1:5762",
        "tcp:127.0.0.1:5763",  # SERIAL2: a link of its own for SETUP_SIGNING
        (5, 0),  # LOITER
        5,
        {"GUID_OPTIONS": 8},  # `fly` refuses without it (DESIGN.md)
    ),
}


def mission_text(scenario: str) -> str:
    """The mission of a scenario (ramp flies the packaged unit-ramp.yaml)."""
    if scenario == "diagonal":
        segments = [
            "  - hold: {duration: 3.0}",
            "  - ramp: {to: [1.0, 1.0, -1.0], speed: 1.0, yaw_deg: 45}",
            "  - hold: {duration: 5.0}",
        ]
    else:  # a long hold, interrupted mid-mission
        segments = ["  - hold: {duration: 30.0}"]
    return f"takeoff_altitude: {TARGET_M}\nsegments:\n" + "\n".join(segments) + "\nland: true\n"


# ---- one run, inside its network namespace ----------------------------------------------


class Run:
    def __init__(self, firmware: Firmware, scenario: str, run_dir: Path) -> None:
        self.firmware, self.scenario, self.dir = firmware, scenario, run_dir
        self.t0 = time.monotonic()
        self.wall0 = time.time()
        self.observed: dict = {}
        self.children: list[subprocess.Popen] = []
        self.recorder: scorer.Recorder | None = None
        self.env = {**os.environ, "PYTHONPATH": str(ROOT), "MAVLINK20": "1"}

    def now(self) -> float:
        return round(time.monotonic() - self.t0, 2)

    def cli(self, *args: str, name: str) -> subprocess.Popen:
        """``madrc-offboard ARGS`` from this tree; stdout/stderr into the run directory.
        No `timeout` wrapper: a SIGTERM must reach `fly` itself (`timeout -k` would
        SIGKILL it while it lands); the harness times it out (finish_fly)."""
        command = [sys.executable, "-m", "madrc_offboard.cli", *args]
        process = subprocess.Popen(
            command,
            cwd=self.dir,
            env=self.env,
            stdin=subprocess.DEVNULL,
            stdout=(self.dir / f"{name}.stdout").open("a"),
            stderr=(self.dir / f"{name}.stderr").open("a"),
        )
        self.children.append(process)
        return process

    def fly(self, mission: Path, connect: str) -> subprocess.Popen:
        time.sleep(max(0.0, FLY_AFTER_S - (time.monotonic() - self.t0)))
        self.observed["fly_started_s"] = self.now()
        args = ["fly", "--mission", str(mission), "--connect", connect, *site_config()]
        return self.cli(*args, "--log-dir", str(self.dir / "logs"), name="fly")

    def finish_fly(self, process: subprocess.Popen, timeout_s: float = FLY_TIMEOUT_S) -> None:
        try:
            code = process.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            code = stop_process(process, 90.0)  # it lands, then exits; past 90 s, killed
            self.observed["fly_timed_out"] = True
        self.observed["fly_exit"] = code
        self.observed["fly_ended_s"] = self.now()
        lines = [
            line
            for name in ("fly.stdout", "fly.stderr")
            for line in (self.dir / name).read_text().splitlines()
            if line.startswith("fly:") or line.startswith("madrc-offboard fly:")
        ]
        self.observed["fly_line"] = lines[-1] if lines else None

    def wait_trigger(self, process: subprocess.Popen | None, height_m: float, timeout_s: float):
        """Until the vehicle is above ``height_m`` (True), or the process ended / timed out."""
        r = self.recorder
        return r.wait(
            lambda: (
                (r.height_m() or 0.0) > height_m
                or (process is not None and process.poll() is not None)
            ),
            timeout_s,
        ) and (process is None or process.poll() is None)

    def settle_down(self, timeout_s: float = 60.0) -> None:
        """Wait for the vehicle to be disarmed (the autopilot may still be landing it)."""
        r = self.recorder
        self.observed["disarmed_at_end"] = r.wait(lambda: not r.armed(), timeout_s)
        time.sleep(2.0)

    def execute(self) -> dict:
        namespace_up()
        sitl = self.firmware.start(self.dir)
        try:
            self.recorder = scorer.Recorder(self.firmware.scorer_url, self.dir, self.t0)
            if not self.recorder.heard.wait(60.0):
                self.observed["error"] = "no HEARTBEAT from the SITL within 60 s"
                return self.observed
            self.observed["heard_s"] = self.now()
            for name, value in self.firmware.setup.items():
                ok = self.recorder.set_param(name, value)
                self.observed[f"set {name}"] = value if ok else "not confirmed"
            if os.environ.get("SITL_SIGNING"):
                self.install_signing()
            getattr(self, f"scenario_{self.scenario}")()
        except Exception as error:  # reported as the run's error
            self.observed["error"] = f"harness: {error!r}"
        finally:
            for process in self.children:
                stop_process(process, 30.0)
            if self.recorder is not None:
                self.recorder.close()
            stop_sitl(sitl)
        return self.observed

    def install_signing(self) -> None:
        """--signing: a site configuration with a fresh key and ``required`` (the run's
        own: SITL_CONFIG is this process's), ``keys new``, ``keys install``."""
        import yaml

        base = os.environ.get("SITL_CONFIG")
        data = yaml.safe_load(Path(base).read_text()) if base else {}
        data = data or {}
        vehicles = data.get("vehicles") or [{"name": "vehicle1"}]
        key = self.dir / "keys" / f"{vehicles[0].get('name', 'vehicle1')}.key"
        vehicles[0] = {**vehicles[0], "signing_key": str(key)}
        data["vehicles"] = vehicles
        data["security"] = {**(data.get("security") or {}), "signing": "required"}
        config = self.dir / "signed.yaml"
        config.write_text(yaml.safe_dump(data, sort_keys=False))
        os.environ["SITL_CONFIG"] = str(config)
        name = vehicles[0].get("name", "vehicle1")
        for action in ("new", "install"):
            extra = ["--connect", self.firmware.install_url, "--timeout", "30"]
            process = self.cli(
                "keys",
                action,
                "--vehicle",
                name,
                "--config",
                str(config),
                *(extra if action == "install" else []),
                name="keys",
            )
            code = process.wait(timeout=120)
            self.observed[f"keys_{action}_exit"] = code
            if code != 0:
                break
        self.observed["keys_output"] = (self.dir / "keys.stdout").read_text().strip()

    # ---- the scenarios --------------------------------------------------------------

    def mission_file(self) -> Path:
        if self.scenario == "ramp":
            return ROOT / "madrc_offboard/missions/unit-ramp.yaml"
        path = self.dir / "mission.yaml"
        path.write_text(mission_text(self.scenario))
        return path

    def scenario_ramp(self) -> None:
        self.finish_fly(self.fly(self.mission_file(), self.firmware.fly_url))
        self.settle_down(20.0)

    scenario_diagonal = scenario_ramp

    def _interrupted(self, connect: str, action) -> None:
        """fly a long hold; ``action`` mid-mission; then wait for fly and the disarm."""
        process = self.fly(self.mission_file(), connect)
        if self.wait_trigger(process, TRIGGER_HEIGHT_M, FLY_TIMEOUT_S):
            time.sleep(TRIGGER_DELAY_S)
            action(process)
        else:
            self.observed["action"] = "not reached: fly ended before the vehicle was up"
        self.finish_fly(process, 180.0)
        self.settle_down(60.0)

    def scenario_identify(self) -> None:
        """`identify --connect` flies its own flight and fits; its outputs stay in the run."""
        args = ["identify", "--connect", self.firmware.fly_url, *site_config()]
        self.observed["fly_started_s"] = self.now()
        process = self.cli(*args, "--out", str(self.dir / "identified"), name="fly")
        self.finish_fly(process, IDENTIFY_TIMEOUT_S)
        self.settle_down(20.0)

    def scenario_sigterm(self) -> None:
        def terminate(process):
            self.observed["signal_s"] = self.now()
            process.send_signal(signal.SIGTERM)

        self._interrupted(self.firmware.fly_url, terminate)

    def scenario_stale(self) -> None:
        relay = Relay(self.firmware.relay_vehicle, RELAY_FLY_PORT).start()

        def drop(process):
            self.observed["drop_s"] = self.now()
            relay.drop()

        try:
            self._interrupted(f"udpin:127.0.0.1:{RELAY_FLY_PORT}", drop)
        finally:
            self.observed["relay"] = {"forwarded": relay.forwarded, "dropped": relay.dropped}
            relay.stop()

    def scenario_takeover(self) -> None:
        r, fw = self.recorder, self.firmware

        def take_over(process):
            self.observed["switch_sent_s"] = self.now()
            for _ in range(3):
                r.set_mode(*fw.hold_mode)
                if r.wait(lambda: r.heartbeat.custom_mode == fw.hold_custom_mode, 2.0):
                    break
            self.observed["switch_seen_s"] = self.now()
            time.sleep(7.0)  # the mode must stay ≥ 5 s (1 Hz HEARTBEATs): not fought
            self.observed["land_sent_s"] = self.now()
            fw.land(r)

        self._interrupted(fw.fly_url, take_over)

    def scenario_kill(self) -> None:
        r = self.recorder
        config = serve_site(self.dir, [{"name": "sitl", "connect": self.firmware.fly_url}])
        serve = self.cli("serve", "--config", str(config), name="serve")
        site = ("--config", str(config))
        attempts = []
        deadline = time.monotonic() + FLY_TIMEOUT_S
        time.sleep(max(0.0, FLY_AFTER_S - (time.monotonic() - self.t0)))
        while time.monotonic() < deadline and serve.poll() is None and not r.armed():
            code = subprocess.run(
                [sys.executable, "-m", "madrc_offboard.cli", "takeoff", *site, "--alt", "1.0"],
                env=self.env,
                capture_output=True,
                text=True,
            )
            attempts.append([self.now(), code.returncode, (code.stdout + code.stderr).strip()])
            r.wait(r.armed, 15.0)
        self.observed["takeoff_attempts"] = attempts
        if not self.wait_trigger(serve, KILL_HEIGHT_M, 60.0):
            self.observed["action"] = "not reached: never above the kill height"
        else:
            self.observed["kill_height_m"] = round(r.height_m(), 3)
            self.observed["kill_s"] = self.now()
            code = subprocess.run(
                [sys.executable, "-m", "madrc_offboard.cli", "kill", *site],
                env=self.env,
                capture_output=True,
                text=True,
            )
            self.observed["kill_answer"] = [code.returncode, (code.stdout + code.stderr).strip()]
        self.settle_down(15.0)
        time.sleep(3.0)  # the fall, recorded
        serve.send_signal(signal.SIGTERM)
        try:
            self.observed["serve_exit"] = serve.wait(timeout=90)
        except subprocess.TimeoutExpired:
            serve.kill()
            self.observed["serve_exit"] = "killed after 90 s"


def daemon_events(path: Path, *names: str) -> list[dict]:
    """The daemon's JSON log lines whose event is one of ``names``, in order."""
    events = []
    if not path.exists():
        return events
    for line in path.read_text().splitlines():
        try:
            event = json.loads(line)
        except ValueError:
            continue
        if isinstance(event, dict) and event.get("event") in names:
            events.append(event)
    return events


class FleetRun(Run):
    """A fleet (issue 9) on the real firmware: ``--vehicles`` SITL instances, system ids
    1..N, each with its own ports and its own recorder (``vN/``); one ``serve`` with
    FLEET_WORKERS workers flies them all through its control socket — the take-offs
    together (those the tick budget refuses asked again once the others hover), the unit
    ramp for all those hovering, each landing at its mission's end.
    ``fleet-kill``: worker 0 SIGKILLed FLEET_KILL_AFTER_S into the missions; the other
    worker's vehicles must fly their ramps as if nothing happened, the killed worker's
    are its restarted self's orphans (their autopilots land them)."""

    def __init__(self, firmware: Firmware, scenario: str, run_dir: Path, count: int) -> None:
        super().__init__(firmware, scenario, run_dir)
        self.count = count
        self.names = [f"v{i + 1}" for i in range(count)]
        self.recorders: list[scorer.Recorder] = []
        self.socket = run_dir / "control.sock"

    def ask(self, request: dict) -> dict:
        from madrc_offboard import control_socket

        return control_socket.request(self.socket, request, timeout_s=30.0)

    def vehicles(self) -> dict[str, dict]:
        return {v["name"]: v for v in self.ask({"command": "status"})["vehicles"]}

    def until(self, predicate, timeout_s: float) -> bool:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            try:
                if predicate():
                    return True
            except (OSError, KeyError, ValueError):
                pass  # the daemon starting, or a worker restarting
            time.sleep(0.5)
        return False

    def execute(self) -> dict:
        namespace_up()
        sitls = []
        try:
            for i, name in enumerate(self.names):
                (self.dir / name).mkdir()
                sitls.append(self.firmware.start(self.dir / name, i))
            for i, name in enumerate(self.names):
                url = self.firmware.fleet_links(i)[0]
                self.recorders.append(scorer.Recorder(url, self.dir / name, self.t0))
            for name, recorder in zip(self.names, self.recorders, strict=True):
                if not recorder.heard.wait(60.0):
                    self.observed["error"] = f"{name}: no HEARTBEAT from its SITL within 60 s"
                    return self.observed
                for parameter, value in self.firmware.setup.items():
                    if not recorder.set_param(parameter, value):
                        self.observed[f"{name}: set {parameter}"] = "not confirmed"
            self.observed["heard_s"] = self.now()
            self.fly_fleet()
        except Exception as error:  # reported as the run's error
            self.observed["error"] = f"harness: {error!r}"
        finally:
            for process in self.children:
                stop_process(process, 90.0)
            for recorder in self.recorders:
                recorder.close()
            for sitl in sitls:
                stop_sitl(sitl)
        return self.observed

    def fly_fleet(self) -> None:
        from madrc_offboard.mission import load_mission, mission_to_json

        vehicles = [
            {"name": name, "connect": self.firmware.fleet_links(i)[1], "system_id": i + 1}
            for i, name in enumerate(self.names)
        ]
        site = serve_site(self.dir, vehicles, workers=FLEET_WORKERS)
        serve = self.cli("serve", "--config", str(site), name="serve")
        observed = self.observed
        if not self.until(lambda: self.ask({"command": "status"})["ok"], 60.0):
            observed["error"] = "serve did not answer on its socket within 60 s"
            return
        if not self.until(
            lambda: all(v["link"] == "up" for v in self.vehicles().values()), FLY_TIMEOUT_S
        ):
            observed["error"] = "not every vehicle's link came up"
            return
        observed["links_up_s"] = self.now()
        # every vehicle's take-off asked, as an operator would: the daemon waits for each
        # autopilot's readiness itself (its EKF, its GPS: flight.ready_timeout_s), and
        # what the tick budget cannot serve it refuses at once, saying why. Those refused
        # are asked again once the others hover and their answers are measured (the
        # first round is judged on the budget's prior), until a round takes none
        refused = {}
        asking = list(self.names)
        for _ in range(FLEET_TAKEOFF_ROUNDS):
            refused = {}
            for name in asking:
                answer = self.ask({"command": "takeoff", "vehicle": name, "altitude_m": 1.0})
                if not answer.get("ok"):
                    refused[name] = answer.get("error")
            accepted = set(asking) - set(refused)

            def settled(accepted=accepted) -> bool:  # each hovering, or ended otherwise
                events = daemon_events(self.dir / "serve.stderr", "hovering")
                hovering = {e["vehicle"] for e in events}
                vehicles = self.vehicles()
                return all(
                    name in hovering
                    or (vehicles[name]["phase"] == "idle" and vehicles[name]["ending"])
                    for name in accepted
                )

            self.until(settled, FLY_TIMEOUT_S)
            if not refused or not accepted:
                break
            time.sleep(FLEET_HOVER_S)  # their ticks measured
            asking = list(refused)
        observed["takeoffs_refused"] = refused
        hovering = {e["vehicle"] for e in daemon_events(self.dir / "serve.stderr", "hovering")}
        observed["hovering"] = sorted(hovering, key=lambda n: int(n[1:]))
        if not hovering:
            observed["error"] = "no vehicle reached its hover"
            return
        time.sleep(FLEET_HOVER_S)
        workers = self.ask({"command": "status"})["service"]["workers"]
        observed["workers"] = {str(w["worker"]): w["vehicles"] for w in workers}
        mission = mission_to_json(load_mission(ROOT / "madrc_offboard/missions/unit-ramp.yaml"))
        observed["missions_asked_s"] = self.now()
        answers = {
            name: self.ask({"command": "mission_start", "vehicle": name, "mission": mission})
            for name in observed["hovering"]
        }
        observed["missions"] = {n: a.get("ok") or a.get("error") for n, a in answers.items()}
        if self.scenario == "fleet-kill":
            time.sleep(FLEET_KILL_AFTER_S)
            killed = workers[0]  # its vehicles flying or not: a restart finds them as they are
            observed["kill_s"] = self.now()
            os.kill(killed["pid"], signal.SIGKILL)
            observed["killed_worker"] = {"pid": killed["pid"], "vehicles": killed["vehicles"]}
        landed = self.until(
            lambda: all(v["phase"] == "idle" and not v["armed"] for v in self.vehicles().values()),
            120.0,
        )
        observed["all_landed_s"] = self.now() if landed else None
        time.sleep(2.0)
        observed["endings"] = {n: [v["ending"], v["reason"]] for n, v in self.vehicles().items()}
        observed["worker_events"] = [
            {k: e.get(k) for k in ("event", "worker", "why", "vehicles", "vehicle", "mode")}
            for e in daemon_events(
                self.dir / "serve.stderr",
                "worker_died",
                "worker_restarted",
                "worker_given_up",
                "orphan_landing",
            )
        ]
        serve.send_signal(signal.SIGTERM)
        try:
            observed["serve_exit"] = serve.wait(timeout=90)
        except subprocess.TimeoutExpired:
            serve.kill()
            observed["serve_exit"] = "killed after 90 s"


def namespace_up() -> None:
    """In the run's own namespaces: loopback up, and a private /tmp — PX4 keeps its
    instance lock and socket there (/tmp/px4_lock-0), so a second PX4 on the machine
    refuses to start."""
    subprocess.run(["ip", "link", "set", "lo", "up"], check=True)
    subprocess.run(["mount", "-t", "tmpfs", "tmpfs", "/tmp"], check=True)


def serve_site(directory: Path, vehicles: list[dict], **service) -> Path:
    """``serve``'s configuration in ``directory``: the site's (--config) with its control
    socket and logs in the run, ``service`` beside them, and ``vehicles``."""
    import yaml

    user = site_config()
    data = (yaml.safe_load(Path(user[1]).read_text()) if user else None) or {}
    data["service"] = {
        **(data.get("service") or {}),
        "control_socket": str(directory / "control.sock"),
        "log_dir": str(directory / "logs"),
        **service,
    }
    data["vehicles"] = vehicles
    path = directory / "site.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def stop_sitl(sitl: subprocess.Popen) -> None:
    try:
        os.killpg(sitl.pid, signal.SIGTERM)
        sitl.wait(timeout=10)
    except (ProcessLookupError, subprocess.TimeoutExpired):
        os.killpg(sitl.pid, signal.SIGKILL)


# ---- judging a run from its recordings -------------------------------------------------


def check(checks: list, name: str, value, ok: bool, limit: str = "") -> None:
    if not limit and name in LIMITS:
        limit = f"≤ {LIMITS[name]:g}"
    checks.append({"figure": name, "value": value, "limit": limit, "ok": bool(ok)})


def info(checks: list, name: str, value) -> None:
    """A figure shown without a limit (neither ok nor FAIL)."""
    checks.append({"figure": name, "value": value, "limit": "", "ok": None})


def within(value, name: str) -> bool:
    return value is not None and value <= LIMITS[name]


def judge(scenario: str, observed: dict, run_dir: Path, firmware: Firmware) -> dict:
    """Figures and pass/fail from the recorder's CSVs and what the run observed; with
    --signing, the key's installation and fly's signing counters too."""
    judged = judge_flight(scenario, observed, run_dir, firmware)
    if "keys_new_exit" not in observed:
        return judged
    checks = judged["checks"]
    installed = observed.get("keys_install_exit")
    check(checks, "keys install (signed HEARTBEAT)", installed, installed == 0, "exit 0")
    metas = sorted((run_dir / "logs").glob("*/meta.json"))
    signing = json.loads(metas[-1].read_text()).get("signing") if metas else None
    judged["figures"]["signing"] = signing
    mode = None if signing is None else signing["mode"]
    check(checks, "fly signing", mode, mode == "required", "required")
    if signing is not None:
        info(checks, "signed frames in", signing["signed_in"])
        info(checks, "refused in", signing["refused"])
    return judged


def judge_flight(scenario: str, observed: dict, run_dir: Path, firmware: Firmware) -> dict:
    """Figures and pass/fail from the recorder's CSVs and what the run observed."""
    load = {n: scorer.load_csv(run_dir / f"{n}.csv") for n in scorer.RECORDINGS}
    position, heartbeat = load["position"], load["heartbeat"]
    checks: list = []
    figures: dict = {}
    if observed.get("error"):
        check(checks, "run", observed["error"], False)
    code = observed.get("fly_exit")
    if len(position.get("arrival_s", [])) < 10:
        check(checks, "LOCAL_POSITION_NED on the harness link", "none", False, "recorded")
        if code is not None:
            check(
                checks,
                "fly exit",
                code,
                code == EXPECTED_EXIT[scenario][0],
                EXPECTED_EXIT[scenario][1],
            )
        return {"figures": figures, "checks": checks}
    if scenario == "identify":
        figures = scorer.identification_box(position, heartbeat)
        armed = figures.get("armed_s")
        check(checks, "identification armed (s)", armed, within(armed, "identification armed (s)"))
        excursion = figures.get("excursion_n_e_d_m")
        worst = None if excursion is None else max(excursion)
        name = "identification excursion (m)"
        check(checks, name, excursion, within(worst, name), "≤ 0.5 per axis")
        written = (run_dir / "identified" / "vehicle.yaml").is_file()
        check(checks, "vehicle.yaml written", written, written, "yes")
        check(checks, "identify exit", code, code == 0, EXPECTED_EXIT[scenario][1])
        return {"figures": figures, "checks": checks}
    goal, move_s = MOVES.get(scenario, (None, 0.0))
    figures = scorer.score_flight(position, heartbeat, TARGET_M, goal, move_s)
    refusals = scorer.refused_disarms(load["statustext"], load["acks"])
    figures["refused_disarms"] = refusals
    down_s, disarm_s = landing(figures, load)
    landed = down_s is not None and disarm_s is not None
    if landed:
        info(checks, "touchdown seen by", figures["touchdown_seen_by"])
    if scenario in ("ramp", "diagonal"):
        move = takeoff_and_move_checks(checks, figures, scenario == "ramp")
        if move is not None and scenario == "diagonal":
            x = move["cross_track_max_cm"]
            check(checks, "cross-track (cm)", x, within(x, "cross-track (cm)"))
            attitude = load["attitude"]
            if move and len(attitude.get("arrival_s", [])):
                # heading over the last second of the hold (arrival clock of the move's end)
                end = figures["move_end_arrival_s"]
                last = (attitude["arrival_s"] > end - 1.0) & (attitude["arrival_s"] <= end)
                error = scorer.heading_error_deg(attitude["yaw"][last], 45.0)
                check(checks, "heading error (deg)", error, error <= 5.0, "≤ 5")
        landing_checks(checks, figures, down_s, disarm_s)
        check(checks, "fly exit", code, code == 0, EXPECTED_EXIT[scenario][1])
    elif scenario == "sigterm":
        after = observed.get("signal_s")
        disarm = scorer.first_disarm_after(heartbeat, after) if after is not None else None
        check(checks, "signal sent mid-air", after is not None, after is not None, "yes")
        check(checks, "landed and disarmed", landed and disarm is not None, landed, "yes")
        if disarm is not None:
            figures["signal_to_disarm_s"] = round(disarm - after, 2)
            info(checks, "signal to disarm (s)", figures["signal_to_disarm_s"])
        check(checks, "fly exit", code, code == 10, EXPECTED_EXIT[scenario][1])
    elif scenario == "kill":
        at = observed.get("kill_s")
        disarm = scorer.first_disarm_after(heartbeat, at) if at is not None else None
        gap = None if disarm is None else round(disarm - at, 2)
        check(checks, "kill sent mid-air", observed.get("kill_height_m"), at is not None, "yes")
        check(checks, "kill to disarm (s)", gap, within(gap, "kill to disarm (s)"))
    elif scenario == "stale":
        at = observed.get("drop_s")
        check(checks, "positions dropped mid-air", at is not None, at is not None, "yes")
        if at is not None:
            drift = scorer.drift_after(position, at, 2.0)
            figures["stale"] = drift
            d = drift["horizontal_cm"]
            check(checks, "stale drift (cm)", d, within(d, "stale drift (cm)"))
            info(checks, "stale height change (cm)", drift["vertical_cm"])
        check(checks, "landed and disarmed", landed, landed, "yes")
        check(checks, "fly exit", code, code == 6, EXPECTED_EXIT[scenario][1])
    elif scenario == "takeover":
        at = observed.get("switch_seen_s")
        check(checks, "mode switched", at is not None, at is not None, "yes")
        if at is not None:
            held = scorer.mode_held_s(heartbeat, firmware.hold_custom_mode, at)
            check(checks, "hold mode kept (s)", held, held >= 5.0, "≥ 5")
            sent = setpoints_after(run_dir / "logs", observed["wall0"] + at + 1.0)
            check(checks, "setpoints after switch+1 s", sent, sent == 0, "0")
        check(checks, "landed and disarmed", landed, landed, "yes")
        check(checks, "fly exit", code, code == 7, EXPECTED_EXIT[scenario][1])
    return {"figures": figures, "checks": checks}


def judge_fleet(scenario: str, observed: dict, run_dir: Path, firmware: Firmware) -> dict:
    """Each vehicle of a fleet from its own recordings: the unit ramp's figures for every
    vehicle flown to its end; under ``fleet-kill``, the killed worker's vehicles were
    its orphans — landed and disarmed by their autopilots — and the others' ramps are
    judged as any. The daemon's own answer and period (each flight's control.csv) are
    shown beside them."""
    checks: list = []
    figures: dict = {}
    if observed.get("error"):
        check(checks, "run", observed["error"], False)
    killed = set((observed.get("killed_worker") or {}).get("vehicles", []))
    kill_s = observed.get("kill_s")
    events = [e["event"] for e in observed.get("worker_events", [])]
    if scenario == "fleet-kill":
        check(checks, "worker 0 killed mid-mission", kill_s, kill_s is not None, "yes")
        restarted = events.count("worker_restarted")
        check(checks, "worker restarted", restarted, restarted == 1, "once")
    else:
        died = events.count("worker_died")
        check(checks, "workers died", died, died == 0, "0")
    refused = observed.get("takeoffs_refused", {})
    flown = observed.get("hovering", [])
    count = len(flown) + len(refused)
    check(checks, "vehicles flown", f"{len(flown)} of {count}", bool(flown), "≥ 1")
    for name, why in refused.items():  # the tick budget's word: not a failure, a limit
        info(checks, f"{name}: take-off refused", why)
    goal, move_s = MOVES["ramp"]
    endings = observed.get("endings", {})
    for name in flown:
        load = {n: scorer.load_csv(run_dir / name / f"{n}.csv") for n in scorer.RECORDINGS}
        flight = scorer.score_flight(load["position"], load["heartbeat"], TARGET_M, goal, move_s)
        flight["refused_disarms"] = scorer.refused_disarms(load["statustext"], load["acks"])
        down_s, disarm_s = landing(flight, load)
        flight["daemon"] = loop_figures(run_dir / "logs", name)
        figures[name] = flight
        prefix = f"{name}: "
        if name in killed and kill_s is not None:
            disarm = scorer.first_disarm_after(load["heartbeat"], kill_s)
            ok = disarm is not None and down_s is not None
            check(checks, prefix + "orphan landed and disarmed", ok, ok, "yes")
            # the autopilot's own mode after ours: its landing, handed over by the
            # restarted worker (the orphan rule), or its offboard-loss failsafe's choice
            change = scorer.first_mode_change_after(load["heartbeat"], kill_s)
            if change is not None:
                at_s, custom_mode = change
                flight["kill_to_mode_change_s"] = round(at_s - kill_s, 2)
                flight["mode_after_kill"] = dialect_for(firmware.name).mode_name(custom_mode)
                flight["until_mode_change"] = scorer.drift_after(
                    load["position"], kill_s, at_s - kill_s
                )
                info(
                    checks,
                    prefix + "kill to the autopilot's mode (s)",
                    f"{flight['kill_to_mode_change_s']} ({flight['mode_after_kill']})",
                )
                info(
                    checks,
                    prefix + "drift until then (cm)",
                    flight["until_mode_change"]["horizontal_cm"],
                )
            if disarm is not None:
                info(checks, prefix + "kill to disarm (s)", round(disarm - kill_s, 2))
            continue
        takeoff_and_move_checks(checks, flight, True, prefix)
        landing_checks(checks, flight, down_s, disarm_s, prefix)
        ending = (endings.get(name) or [None])[0]
        check(checks, prefix + "ending", ending, ending == "LANDED", "LANDED")
        daemon = flight["daemon"]
        if daemon:
            info(checks, prefix + "daemon latency p50 / p99 (ms)", daemon["latency_p50_p99_ms"])
            info(checks, prefix + "longest setpoint period (ms)", daemon["period_max_ms"])
    return {"figures": figures, "checks": checks}


def loop_figures(log_root: Path, name: str) -> dict | None:
    """The daemon's answers and setpoint periods while flying (its last flight of
    ``name``'s control.csv): latency p50 / p99 and the longest period, ms."""
    import csv

    import numpy as np

    logs = sorted(log_root.glob(f"{name}-*/control.csv"))
    if not logs:
        return None
    with logs[-1].open(newline="") as handle:
        rows = [r for r in csv.DictReader(handle) if r["phase"] == "flying"]
    latency = [float(r["latency_ms"]) for r in rows if r["latency_ms"]]
    periods = [float(r["period_ms"]) for r in rows if r["period_ms"]]
    if not latency or not periods:
        return None
    return {
        "latency_p50_p99_ms": [round(float(np.percentile(latency, q)), 3) for q in (50, 99)],
        "period_max_ms": round(max(periods), 1),
        "flying_ticks": len(rows),
    }


def landing(figures: dict, load: dict) -> tuple[float | None, float | None]:
    """(touchdown, disarm) arrival times after the first arming, None where not seen. The
    touchdown is the position's, or where it shows none (PX4's estimate can drift 0.8 m
    in a landing) the autopilot's land detector's; ``figures`` records which."""
    down_s, seen_by = figures.get("touchdown_arrival_s"), "position"
    armed_s = figures.get("armed_arrival_s")
    if down_s is None and armed_s is not None:
        down_s, seen_by = scorer.land_detected_after(load["statustext"], armed_s), "land detector"
    figures["touchdown_seen_by"] = None if down_s is None else seen_by
    disarm_s = scorer.first_disarm_after(load["heartbeat"], down_s) if down_s is not None else None
    return down_s, disarm_s


def takeoff_and_move_checks(
    checks: list, figures: dict, ramp: bool, prefix: str = ""
) -> dict | None:
    """The take-off's checks, and the ramp's (``ramp``) once it was flown: its move."""
    take = figures["takeoff"]
    o, h = take["overshoot_cm"], take["hover_reached_s"]
    check(
        checks,
        prefix + "takeoff overshoot (cm)",
        o,
        within(o, "takeoff overshoot (cm)"),
        limit_of("takeoff overshoot (cm)"),
    )
    check(
        checks,
        prefix + "hover reached (s)",
        h,
        within(h, "hover reached (s)"),
        limit_of("hover reached (s)"),
    )
    move = figures.get("move")
    if move is None:
        check(checks, prefix + "move", "not flown", False, "flown")
    elif ramp:
        for name, key in (
            ("SSE (cm)", "sse_cm"),
            ("settle after moving (s)", "settle_after_moving_s"),
            ("move overshoot (cm)", "overshoot_cm"),
        ):
            check(checks, prefix + name, move[key], within(move[key], name), limit_of(name))
    return move


def landing_checks(
    checks: list, figures: dict, down_s: float | None, disarm_s: float | None, prefix: str = ""
) -> None:
    """A flight's end: touchdown to disarm, the peak height, no disarm refused."""
    gap = None if down_s is None or disarm_s is None else round(disarm_s - down_s, 2)
    name = "touchdown to disarm (s)"
    check(checks, prefix + name, gap, within(gap, name), limit_of(name))
    info(checks, prefix + "peak height (m)", figures["takeoff"]["peak_m"])
    n = figures["refused_disarms"]["statustext"] + figures["refused_disarms"]["acks_seen"]
    check(checks, prefix + "refused disarms", n, n == 0, "0")


def limit_of(name: str) -> str:
    return f"≤ {LIMITS[name]:g}"


def setpoints_after(log_root: Path, wall_s: float) -> int | None:
    """SET_ATTITUDE_TARGETs `fly` sent after ``wall_s`` (its own flight.tlog), or None."""
    from pymavlink import mavutil

    logs = sorted(glob.glob(str(log_root / "**/flight.tlog"), recursive=True))
    if not logs:
        return None
    count = 0
    log = mavutil.mavlink_connection(logs[-1])
    while (m := log.recv_match(type="SET_ATTITUDE_TARGET")) is not None:
        count += m._timestamp > wall_s
    return count


def site_config() -> tuple[str, ...]:
    """``--config F`` for fly and the daemon, the same for every firmware (--config)."""
    path = os.environ.get("SITL_CONFIG", "")
    return ("--config", path) if path else ()


def run_one(firmware_name: str, scenario: str, run_dir: Path) -> int:
    firmware = FIRMWARES[firmware_name]
    fleet = scenario in FLEET_SCENARIOS
    if fleet:
        run = FleetRun(firmware, scenario, run_dir, int(os.environ["SITL_FLEET_VEHICLES"]))
    else:
        run = Run(firmware, scenario, run_dir)
    observed = run.execute()
    observed["wall0"] = run.wall0
    result = {"firmware": firmware_name, "scenario": scenario, "observed": observed}
    result.update((judge_fleet if fleet else judge)(scenario, observed, run_dir, firmware))
    (run_dir / "result.json").write_text(json.dumps(result, indent=2, default=str) + "\n")
    return 0


# ---- the harness: every firmware found × every scenario ----------------------------------


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--firmware", action="append", choices=sorted(FIRMWARES))
    parser.add_argument("--scenario", action="append", choices=SCENARIOS + EXTRA_SCENARIOS)
    parser.add_argument(
        "--bring-up",
        action="store_true",
        help="per firmware: identify (from --config), tune its vehicle.yaml, then fly "
        + " and ".join(BRING_UP_FLIGHTS)
        + " on the tuned configuration — the bring-up of issue 8, nothing edited by hand",
    )
    parser.add_argument("--tune-args", default="", help="extra arguments for tune (--bring-up)")
    parser.add_argument("--out", default="sitl-out", help="per-run logs (default: sitl-out)")
    parser.add_argument("--json", action="store_true", help="print the summary as JSON")
    parser.add_argument(
        "--fly-after",
        type=float,
        default=0.0,
        metavar="S",
        help="start fly no earlier than S s after the SITL (default 0: readiness is fly's job)",
    )
    parser.add_argument(
        "--config",
        metavar="F",
        help="a site configuration for every flight (default: the packaged default)",
    )
    parser.add_argument(
        "--signing",
        action="store_true",
        help="install a fresh key (keys new, keys install) and fly with security.signing: required",
    )
    parser.add_argument(
        "--vehicles",
        type=int,
        default=FLEET_VEHICLES,
        metavar="N",
        help=f"SITL instances of the fleet scenarios (default {FLEET_VEHICLES})",
    )
    parser.add_argument("--run-one", nargs=2, metavar=("FIRMWARE", "SCENARIO"), help="internal")
    args = parser.parse_args(argv)
    out = Path(args.out).resolve()
    if not args.run_one:  # for the runs, re-executed with --run-one alone
        os.environ["SITL_FLY_AFTER_S"] = str(args.fly_after)
        os.environ["SITL_FLEET_VEHICLES"] = str(args.vehicles)
    if args.config:
        os.environ["SITL_CONFIG"] = str(Path(args.config).resolve())
    if args.signing:
        os.environ["SITL_SIGNING"] = "1"
    if args.run_one:
        # a SIGTERM (the harness's own timeout) ends the run through its clean-up
        signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))
        return run_one(*args.run_one, out)

    results, found = [], 0
    for name in args.firmware or list(FIRMWARES):
        missing = FIRMWARES[name].missing()
        if missing:
            print(f"{name}: not found, skipped ({missing})", flush=True)
            results.append({"firmware": name, "skipped": missing})
            continue
        found += 1
        if args.bring_up:
            results.extend(bring_up(name, out, args.tune_args.split()))
            continue
        for scenario in args.scenario or SCENARIOS:
            results.append(run_scenario(name, scenario, out / f"{name}-{scenario}"))
    if args.json:
        print(json.dumps(results, indent=2, default=str))
    else:
        print(table(results))
    if not found:
        print("sitl-test: no firmware found (set PX4_SITL and/or ARDUPILOT_SITL)")
        return 2
    failed = any(c["ok"] is False for r in results for c in r.get("checks", []))
    return 1 if failed else 0


def run_scenario(name: str, scenario: str, run_dir: Path) -> dict:
    """One run in its own namespace (this script, re-executed with --run-one): its result."""
    shutil.rmtree(run_dir, ignore_errors=True)
    run_dir.mkdir(parents=True)
    print(f"{name} {scenario}: flying (logs in {run_dir})", flush=True)
    command = ["unshare", "-n", "-m", "nice", "-n", "5", sys.executable, __file__]
    command += ["--run-one", name, scenario, "--out", str(run_dir)]
    run = subprocess.Popen(command)  # unshare and nice exec: this is the run itself
    timeout_s = RUN_TIMEOUT_S + (IDENTIFY_TIMEOUT_S if scenario == "identify" else 0)
    try:
        run.wait(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        run.terminate()  # it stops its SITL and children, then writes its result
        try:
            run.wait(timeout=120)
        except subprocess.TimeoutExpired:
            run.kill()
            run.wait()
    path = run_dir / "result.json"
    if path.exists():
        return json.loads(path.read_text())
    return {
        "firmware": name,
        "scenario": scenario,
        "checks": [{"figure": "run", "value": "no result", "limit": "", "ok": False}],
    }


def bring_up(name: str, out: Path, tune_args: list[str]) -> list[dict]:
    """identify → tune → fly on one firmware, each step the CLI a user would run. The
    identification flies the site configuration (--config); the flights, the tuned file."""
    base = os.environ.get("SITL_CONFIG")
    try:
        return _bring_up(name, out, tune_args)
    finally:  # the next firmware's identification starts from the site's file again
        if base is None:
            os.environ.pop("SITL_CONFIG", None)
        else:
            os.environ["SITL_CONFIG"] = base


def _bring_up(name: str, out: Path, tune_args: list[str]) -> list[dict]:
    identified = run_scenario(name, "identify", out / f"{name}-identify")
    vehicle = out / f"{name}-identify" / "identified" / "vehicle.yaml"
    if not vehicle.is_file():
        return [identified]
    tuned = vehicle.with_name("tuned.yaml")
    print(f"{name}: tune --config {vehicle} --out {tuned}", flush=True)
    started = time.monotonic()
    command = [sys.executable, "-m", "madrc_offboard.cli", "tune", "--config", str(vehicle)]
    try:
        done = subprocess.run(
            [*command, "--out", str(tuned), *tune_args],
            env={**os.environ, "PYTHONPATH": str(ROOT)},
            capture_output=True,
            text=True,
            timeout=TUNE_TIMEOUT_S,
        )
    except subprocess.TimeoutExpired as expired:
        done = subprocess.CompletedProcess(expired.cmd, "timed out", "", str(expired))
    (out / f"{name}-identify" / "tune.stdout").write_text(done.stdout + done.stderr)
    tune = {
        "firmware": name,
        "scenario": "tune",
        "checks": [
            {
                "figure": "tune exit",
                "value": done.returncode,
                "limit": "0",
                "ok": done.returncode == 0,
            },
            {
                "figure": "tune wall time (s)",
                "value": round(time.monotonic() - started, 1),
                "limit": "",
                "ok": None,
            },
        ],
    }
    if done.returncode != 0:
        return [identified, tune]
    os.environ["SITL_CONFIG"] = str(tuned)  # the flights after it fly the tuned file
    flown = [run_scenario(name, s, out / f"{name}-{s}") for s in BRING_UP_FLIGHTS]
    return [identified, tune, *flown]


def table(results: list[dict]) -> str:
    """The figures, one row each, with their limits; then what `fly` said, per run."""
    rows = [("firmware", "scenario", "figure", "value", "limit", "")]
    notes = []
    for r in results:
        if "skipped" in r:
            rows.append((r["firmware"], "-", "not found, skipped", r["skipped"], "", ""))
            continue
        for c in r["checks"]:
            ok = "" if c["ok"] is None else "ok" if c["ok"] else "FAIL"
            rows.append(
                (r["firmware"], r["scenario"], c["figure"], str(c["value"]), c["limit"], ok)
            )
        line = r.get("observed", {}).get("fly_line")
        if line:
            notes.append(f"{r['firmware']} {r['scenario']}: {line.split('; log ')[0]}")
    widths = [max(len(str(row[i])) for row in rows) for i in range(len(rows[0]))]
    lines = [
        "  ".join(str(cell).ljust(width) for cell, width in zip(row, widths, strict=True)).rstrip()
        for row in rows
    ]
    return "\n".join([*lines, "", *notes])


if __name__ == "__main__":
    sys.exit(main())
