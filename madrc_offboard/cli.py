"""The ``madrc-offboard`` command line.

Each command returns an exit status; failures print one line naming what was
wrong and exit non-zero (2 for bad input such as a configuration error).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from . import __version__
from .errors import ConfigError

EXIT_OK = 0
EXIT_BAD_INPUT = 2
DEFAULT_TUNE_BUDGET = 600  # tuning.run.DEFAULT_BUDGET (not imported: the CLI starts fast)
DEFAULT_TUNE_SAMPLES = 8  # tuning.run.DEFAULT_SAMPLES


def _study(args: argparse.Namespace) -> int:
    from .progress import ProgressBar
    from .study.run import PROGRESS_STEPS, run_study

    progress = ProgressBar(PROGRESS_STEPS)
    study = run_study(args.config, Path(args.out), progress)
    progress.finish(f"wrote {args.out}/results.md")
    failed = [c for c in study["checks"] if not c["passed"]]
    print(
        f"study: {len(study['checks']) - len(failed)}/{len(study['checks'])} checks passed "
        f"in {study['elapsed_s']} s; tables in {Path(args.out) / 'results.md'}"
    )
    for check in failed:
        print(f"  not met: {check['claim']} — {check['figures']}")
    return EXIT_OK


def _fly(args: argparse.Namespace) -> int:
    import asyncio

    from . import scheduling
    from .config import load_config
    from .fly import fly
    from .logs import configure
    from .mission import load_mission

    configure()
    config = load_config(args.config)
    mission = load_mission(args.mission)
    scheduling.take(config.service.realtime_priority, config.service.cpu_latency_us)
    result = asyncio.run(fly(config, mission, args.connect, args.log_dir))
    where = f"; log {result.log_directory}" if result.log_directory else ""
    loop = result.status["loop"]
    timing = (
        f"; tick latency p50 {loop['latency_ms']['p50']} ms, p99 {loop['latency_ms']['p99']} ms"
        if loop["latency_ms"]["p50"] is not None
        else ""
    )
    line = f"fly: {result.ending} after {result.duration_s:.1f} s"
    if result.ending != "LANDED" or result.reason:
        line += f": {result.reason}"
    print(line + where + timing, file=sys.stdout if result.exit_code == 0 else sys.stderr)
    return result.exit_code


# identify's own exit (fly's endings keep theirs: 13 is OSCILLATION): the flight landed
# without the whole excitation (the box was left, or its time budget spent)
EXIT_IDENTIFICATION_INCOMPLETE = 14


def _identify(args: argparse.Namespace) -> int:
    """``identify --connect URL --out DIR`` flies the identification flight, then fits;
    ``identify LOG_DIR... --out DIR`` fits flights already recorded."""
    from .config import load_config

    name = "madrc-offboard identify"
    if bool(args.connect) == bool(args.log_dirs):
        print(
            f"{name}: give either --connect URL (fly an identification flight) or "
            "LOG_DIR... (fit flights already recorded), not both and not neither",
            file=sys.stderr,
        )
        return EXIT_BAD_INPUT
    if args.fly_only and not args.connect:
        print(f"{name}: --fly-only needs --connect URL", file=sys.stderr)
        return EXIT_BAD_INPUT
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        print(f"{name}: --out {out} exists and is not a directory", file=sys.stderr)
        return EXIT_BAD_INPUT
    log_dirs = [Path(d) for d in args.log_dirs]
    for directory in log_dirs:
        missing = [f for f in ("control.csv", "flight.tlog") if not (directory / f).is_file()]
        if missing:
            print(
                f"{name}: {directory} is not a flight log directory (no {', '.join(missing)})",
                file=sys.stderr,
            )
            return EXIT_BAD_INPUT
    config = load_config(args.config)  # a bad configuration is refused before any flight
    if args.altitude is not None and not 0.5 <= args.altitude <= config.safety.ceiling_m:
        print(
            f"{name}: --altitude {args.altitude} m must be in [0.5, {config.safety.ceiling_m}] "
            "(safety.ceiling_m)",
            file=sys.stderr,
        )
        return EXIT_BAD_INPUT
    if args.connect:
        code, flown = _identification_flight(args, config, out)
        if code != EXIT_OK or args.fly_only:
            return code
        log_dirs = [flown]
    from .identify.fit import IdentifyError, identify_flights
    from .identify.report import write_results

    try:
        identification = identify_flights(log_dirs, config)
    except IdentifyError as error:
        print(f"{name}: cannot fit: {error}", file=sys.stderr)
        return EXIT_BAD_INPUT
    identified = write_results(identification, config, out)
    v = identified.vehicle
    print(
        f"identify: T {identification.time_constant_s:.3f} s, τ {identification.delay_s:.3f} s, "
        f"N_U {v.thrust_delay_steps}, hover thrust {identification.hover_thrust.value:.3f}, "
        f"drag {identification.translation.drag_per_s.value:.3f} /s; wrote "
        f"{out / 'vehicle.yaml'} and {out / 'identify.md'} (+ attitude.png, translation.png)"
    )
    return EXIT_OK


def _identification_flight(args: argparse.Namespace, config, out: Path) -> tuple[int, Path | None]:
    import asyncio

    from . import scheduling
    from .identify.flight import Plan, identification_flight
    from .logs import configure

    configure()
    out.mkdir(parents=True, exist_ok=True)
    plan = Plan() if args.altitude is None else Plan(altitude_m=args.altitude)
    scheduling.take(config.service.realtime_priority, config.service.cpu_latency_us)
    outcome = asyncio.run(identification_flight(config, args.connect, out, plan))
    result = outcome.result
    where = f"; log {result.log_directory}" if result.log_directory else ""
    excursion = (
        f"; largest excursion from the hover point {outcome.largest_excursion_m:.3f} m"
        if outcome.largest_excursion_m is not None
        else ""
    )
    line = f"identify: flight {result.ending} after {result.duration_s:.1f} s"
    if result.reason:
        line += f": {result.reason}"
    if result.exit_code != 0:
        print(line + where, file=sys.stderr)
        return result.exit_code, None
    if not outcome.complete:
        why = (
            outcome.aborted
            or (outcome.excitation.reason if outcome.excitation else "")
            or "the excitation or the drag pass did not run to its end"
        )
        print(f"{line}; identification incomplete: {why}{excursion}{where}", file=sys.stderr)
        return EXIT_IDENTIFICATION_INCOMPLETE, None
    print(line + excursion + where)
    return EXIT_OK, result.log_directory


def _tune(args: argparse.Namespace) -> int:
    import os

    from .config import load_config
    from .progress import ProgressBar
    from .tuning import run
    from .tuning.search import batches, population_size
    from .tuning.space import search_space

    for name in ("budget", "samples", "workers"):
        if getattr(args, name) is not None and getattr(args, name) < 1:
            print(
                f"madrc-offboard tune: --{name} must be >= 1, got {getattr(args, name)}",
                file=sys.stderr,
            )
            return EXIT_BAD_INPUT
    config = load_config(args.config)
    workers = args.workers or os.cpu_count() or 1
    progress = ProgressBar(batches(args.budget, population_size(search_space(config))))
    try:
        with run.dask_evaluator(args.scheduler, workers) as (map_chunks, threads):
            outcome = run.tune(
                config, args.budget, args.seed, args.samples, map_chunks, threads, progress
            )
    except OSError as error:  # an unreachable scheduler: distributed's TimeoutError/OSError
        print(f"madrc-offboard tune: cannot use the Dask cluster: {error}", file=sys.stderr)
        return EXIT_BAD_INPUT
    lines = run.table(outcome, args.config, args.budget, args.seed)
    run.write_tuned(Path(args.out), outcome, lines)
    result = outcome.result
    progress.finish(f"objective {result.best_objective:.4f} (start {result.start_objective:.4f})")
    print("\n".join(lines))
    return EXIT_OK


def _report(args: argparse.Namespace) -> int:
    from .flight_report import report, summary_lines

    figures, paths = report(Path(args.log_dir), Path(args.out) if args.out else None)
    for line in summary_lines(figures):
        print(line)
    print("plots: " + ", ".join(str(p) for p in paths))
    return EXIT_OK


def _demo(args: argparse.Namespace) -> int:
    from .demo import run_demo
    from .logs import configure

    configure("warning")
    return run_demo(Path(args.out))


EXIT_REFUSED = 3
EXIT_DAEMON_DOWN = 4


def _serve(args: argparse.Namespace) -> int:
    from .config import load_config
    from .logs import configure
    from .service import serve

    configure()
    return serve(load_config(args.config), Path(args.socket) if args.socket else None)


def _socket_for(args: argparse.Namespace) -> Path:
    from .control_socket import socket_path

    if args.socket:
        return Path(args.socket)
    if args.config:
        from .config import load_config

        return socket_path(load_config(args.config).service.control_socket)
    return socket_path()


def _ask(args: argparse.Namespace, request: dict) -> dict | int:
    from .control_socket import DaemonUnavailable
    from .control_socket import request as send

    if args.vehicle:
        request["vehicle"] = args.vehicle
    try:
        answer = send(_socket_for(args), request, args.timeout)
    except DaemonUnavailable as error:
        print(f"madrc-offboard {args.command}: {error}", file=sys.stderr)
        return EXIT_DAEMON_DOWN
    if not answer.get("ok"):
        print(f"madrc-offboard {args.command}: {answer.get('error', 'refused')}", file=sys.stderr)
        return EXIT_REFUSED
    return answer


def _format_status(answer: dict) -> list[str]:
    service = answer["service"]
    latency = service.get("cpu_latency", "not asked")
    lines = [
        f"service: {service['status']} (up {service['uptime_s']} s, "
        f"logs in {service['log_dir']}"
        + ("" if latency == "not asked" else f"; CPUs' wake-up latency: {latency}")
        + ")"
    ]
    for w in service.get("workers", []):
        if not w.get("alive", True):
            lines.append(f"worker {w['worker']}: down ({', '.join(w['vehicles'])})")
            continue
        batch, lag = w.get("batch_ms") or {}, w.get("lag_ms") or {}
        lines.append(
            f"worker {w['worker']} (pid {w['pid']}): {len(w['vehicles'])} vehicles, load "
            f"{w.get('load', 0):.0%} of a core, batch p50/p99 {batch.get('p50')}/"
            f"{batch.get('p99')} ms, wait p99 {lag.get('p99')} ms, overruns "
            f"{w.get('overruns', 0)} s"
            + (f", restarts {w['restarts']}" if w.get("restarts") else "")
        )
    for v in answer["vehicles"]:
        where = (
            "no position"
            if v["position_ned_m"] is None
            else (f"at {v['position_ned_m']} ({v['position_age_s']} s old)")
        )
        lat, per = v["loop"]["latency_ms"], v["loop"]["period_ms"]
        lines.append(
            f"{v['name']}: {v['phase']}"
            + (f" ({v['preparing']})" if v.get("preparing") else "")
            + f", link {v['link']} ({v['connect']}), {v['autopilot']} "
            f"mode {v['mode']}, {'armed' if v['armed'] else 'disarmed'}, {where}"
            + (f", mission {v['mission']}" if v["mission"] else "")
            + (f", last flight {v['ending']}: {v['reason']}" if v["ending"] else "")
        )
        lines.append(
            f"  loop latency p50/p99/max {lat['p50']}/{lat['p99']}/{lat['max']} ms, "
            f"period p50/p99/max {per['p50']}/{per['p99']}/{per['max']} ms"
        )
        signing = v.get("signing")
        if signing:
            refused = ", ".join(
                f"{reason} {kind} {count}"
                for reason, kinds in signing["refused"].items()
                for kind, count in kinds.items()
            )
            lines.append(
                f"  signing {signing['mode']} (key {signing['key_fingerprint']}): "
                f"{signing['signed_in']} signed in, {signing['refused_total']} refused"
                + (f" ({refused})" if refused else "")
                + (
                    f", {sum(signing['accepted_unsigned'].values())} unsigned accepted"
                    if signing["accepted_unsigned"]
                    else ""
                )
            )
    return lines


def _status(args: argparse.Namespace) -> int:
    import json

    answer = _ask(args, {"command": "status"})
    if isinstance(answer, int):
        return answer
    print(json.dumps(answer, indent=2) if args.json else "\n".join(_format_status(answer)))
    return EXIT_OK


def _takeoff(args: argparse.Namespace) -> int:
    answer = _ask(args, {"command": "takeoff", "altitude_m": args.alt})
    if isinstance(answer, int):
        return answer
    print(f"takeoff: {', '.join(answer['taking_off'])} to {args.alt} m")
    return EXIT_OK


def _simple(name: str, key: str, verb: str):
    def handler(args: argparse.Namespace) -> int:
        answer = _ask(args, {"command": name})
        if isinstance(answer, int):
            return answer
        print(f"{args.command}: {', '.join(answer[key])} {verb}")
        return EXIT_OK

    return handler


def _mission(args: argparse.Namespace) -> int:
    if args.action == "stop":
        return _simple("mission_stop", "holding", "holding where they are")(args)
    from .mission import load_mission, mission_to_json

    if not args.file:
        print("madrc-offboard mission start: needs a mission FILE", file=sys.stderr)
        return EXIT_BAD_INPUT
    mission = load_mission(args.file)  # file, line and reason on a bad file: exit 2
    answer = _ask(args, {"command": "mission_start", "mission": mission_to_json(mission)})
    if isinstance(answer, int):
        return answer
    print(f"mission: {answer['mission']} started on {', '.join(answer['vehicles'])}")
    return EXIT_OK


def _keys(args: argparse.Namespace) -> int:
    from . import keys
    from .config import load_config

    config = load_config(args.config, check_keys=False)  # new makes the file it names
    if args.action == "new":
        outcome = keys.new(config, args.vehicle, args.force)
    elif args.action == "show":
        outcome = keys.show(config, args.vehicle)
    else:
        outcome = keys.install(config, args.vehicle, args.connect, args.timeout)
    stream = sys.stdout if outcome.code == EXIT_OK else sys.stderr
    for line in outcome.lines:
        print(line, file=stream)
    return outcome.code


def _emulator(args: argparse.Namespace) -> int:
    from sim_bridge.cli import main

    return main(args)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="madrc-offboard",
        description="Ground-station MAVLink flight controller for quadrotors (modified ADRC).",
    )
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    commands = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    study = commands.add_parser(
        "study",
        help="reproduce the paper's simulation section (Figs. 3-9) without MAVLink",
        description="Fly the paper's scenarios against the simulated delayed quadrotor and "
        "write results.md, results.json, study.json and PNG figures.",
    )
    study.add_argument("--out", default="study-out", help="output directory (default: study-out)")
    study.add_argument("--config", help="configuration file (default: the packaged default.yaml)")
    study.set_defaults(handler=_study)
    serve = commands.add_parser(
        "serve",
        help="the daemon (systemd's ExecStart)",
        description="Connect to the configured vehicles, run their control "
        "loops, serve the control socket.",
    )
    serve.add_argument("--config", help="configuration file (default: the packaged default.yaml)")
    serve.add_argument("--socket", help="control socket path (default: from the configuration)")
    serve.set_defaults(handler=_serve)

    def client(name: str, help_text: str) -> argparse.ArgumentParser:
        sub = commands.add_parser(name, help=help_text, description=help_text)
        sub.add_argument("--vehicle", help="the vehicle (default: every vehicle)")
        sub.add_argument(
            "--socket",
            help="control socket (default: the configuration's, else "
            "$RUNTIME_DIRECTORY/control.sock, else /run/madrc-offboard/control.sock)",
        )
        sub.add_argument("--config", help="read the control socket path from this configuration")
        sub.add_argument(
            "--timeout", type=float, default=10.0, help="seconds to wait for the daemon"
        )
        return sub

    status = client("status", "state of the daemon and each vehicle")
    status.add_argument("--json", action="store_true", help="the daemon's answer, as JSON")
    status.set_defaults(handler=_status)
    takeoff = client("takeoff", "take off (pre-stream, mode, arm, climb) and hover")
    takeoff.add_argument(
        "--alt", type=float, default=1.0, help="metres above the ground (default 1)"
    )
    takeoff.set_defaults(handler=_takeoff)
    client("land", "land where it is and disarm").set_defaults(
        handler=_simple("land", "landing", "landing")
    )
    client("kill", "emergency: forced disarm at once, in the air too").set_defaults(
        handler=_simple("kill", "killed", "disarmed (forced)")
    )
    mission = client("mission", "mission start FILE / mission stop (hold where it is)")
    mission.add_argument("action", choices=("start", "stop"))
    mission.add_argument("file", nargs="?", help="the mission file (for start)")
    mission.set_defaults(handler=_mission)
    fly = commands.add_parser(
        "fly",
        help="one process, no daemon: take off, fly a mission, land, disarm, exit",
        description="Connect, take off, fly the mission, land and disarm; exit 0, or non-zero "
        "with one line saying why.",
    )
    fly.add_argument("--mission", required=True, help="mission file (YAML)")
    fly.add_argument("--config", help="configuration file (default: the packaged default.yaml)")
    fly.add_argument(
        "--connect",
        help="pymavlink connection string (default: the first vehicle's in the configuration)",
    )
    fly.add_argument("--log-dir", help="where the flight log directory goes")
    fly.set_defaults(handler=_fly)
    identify = commands.add_parser(
        "identify",
        help="identify the vehicle's model: fly an identification flight (--connect) or fit "
        "recorded flights (LOG_DIR...)",
        description="With --connect: take off, excite roll, pitch and thrust on top of the "
        "closed loop (conservative gains) inside a 1 m box, fly a slow pass for the drag, "
        "land and disarm; then fit. With LOG_DIR...: fit flights already recorded. Writes "
        "OUT/vehicle.yaml (a site configuration) and OUT/identify.md with plots; the "
        "flight's logs go to OUT/flight-logs/.",
    )
    identify.add_argument(
        "log_dirs", nargs="*", metavar="LOG_DIR", help="flight log directories to fit"
    )
    identify.add_argument("--connect", help="pymavlink connection string: fly the flight")
    identify.add_argument(
        "--config",
        help="configuration file: the model and link flown with (default: the packaged one)",
    )
    identify.add_argument("--out", required=True, help="output directory")
    identify.add_argument(
        "--altitude", type=float, help="hover height above the take-off point (default 1.5 m)"
    )
    identify.add_argument(
        "--fly-only",
        action="store_true",
        help="fly the identification flight and keep its logs; fit later with identify LOG_DIR",
    )
    identify.set_defaults(handler=_identify)
    tune = commands.add_parser(
        "tune",
        help="search the controller's gains by batch simulation (Dask) for a configuration",
        description="Search the horizontal gains (TD r0, ESO poles, k_p, k_v, α_p, δ, horizon) "
        "with CMA-ES over the study's scenarios, robust over a Monte Carlo of the identified "
        "vehicle, on a Dask cluster; write the configuration with the tuned gains.",
    )
    tune.add_argument(
        "--config", required=True, help="the site configuration to tune (e.g. DIR/vehicle.yaml)"
    )
    tune.add_argument("--out", required=True, help="where the tuned configuration goes")
    tune.add_argument(
        "--budget",
        type=int,
        default=DEFAULT_TUNE_BUDGET,
        help=f"candidate evaluations (default {DEFAULT_TUNE_BUDGET})",
    )
    tune.add_argument("--seed", type=int, default=1, help="Monte Carlo, noise and search seed")
    tune.add_argument(
        "--scheduler", help="a Dask scheduler, tcp://HOST:8786 (default: a LocalCluster)"
    )
    tune.add_argument(
        "--workers",
        type=int,
        help="LocalCluster worker processes (default: one per core)",
    )
    tune.add_argument(
        "--samples",
        type=int,
        default=DEFAULT_TUNE_SAMPLES,
        help=f"Monte Carlo vehicles per candidate (default {DEFAULT_TUNE_SAMPLES})",
    )
    tune.set_defaults(handler=_tune)
    report = commands.add_parser(
        "report",
        help="figures and plots from a flight log",
        description="Score a flight log directory and plot it.",
    )
    report.add_argument("log_dir", metavar="LOG_DIR", help="a flight's log directory")
    report.add_argument("--out", help="where the plots go (default: LOG_DIR)")
    report.set_defaults(handler=_report)
    demo = commands.add_parser(
        "demo",
        help="the emulator plus fly of the unit ramp, with figures",
        description="Fly the unit ramp against the emulator and report.",
    )
    demo.add_argument("--out", default="demo-out", help="output directory (default: demo-out)")
    demo.set_defaults(handler=_demo)
    keys = commands.add_parser(
        "keys",
        help="a vehicle's MAVLink 2 signing key: new, show, install (SETUP_SIGNING)",
        description="new: a random 32-byte key, 64 hex characters, mode 0600, at the "
        "vehicle's signing_key (default $STATE_DIRECTORY/keys/NAME.key, else "
        "./keys/NAME.key). show: the file, the key and its fingerprint. install: "
        "SETUP_SIGNING over the vehicle's link (or --connect: a link you trust), then "
        "wait for a HEARTBEAT signed with the key.",
    )
    keys.add_argument("action", choices=("new", "show", "install"))
    keys.add_argument("--vehicle", required=True, help="the vehicle's name (vehicles[i].name)")
    keys.add_argument("--config", help="configuration file (default: the packaged default.yaml)")
    keys.add_argument("--connect", help="install: this link instead of the vehicle's")
    keys.add_argument("--force", action="store_true", help="new: replace an existing key")
    keys.add_argument(
        "--timeout",
        type=float,
        default=10.0,
        help="install: seconds to wait for the vehicle, then for its signed HEARTBEAT",
    )
    keys.set_defaults(handler=_keys)
    emulator = commands.add_parser(
        "emulator",
        help="the bundled MAVLink vehicle: the delayed quadrotor behind a PX4 or ArduPilot",
        description="Fly the simulated delayed quadrotor behind an emulated PX4 (default) or "
        "ArduPilot Copter, over a real MAVLink 2 link.",
    )
    from sim_bridge.cli import add_arguments

    add_arguments(emulator)
    emulator.set_defaults(handler=_emulator)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.handler(args)
    except ConfigError as error:
        print(f"madrc-offboard {args.command}: {error}", file=sys.stderr)
        return EXIT_BAD_INPUT


if __name__ == "__main__":
    sys.exit(main())
