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

    from .config import load_config
    from .fly import fly
    from .logs import configure
    from .mission import load_mission

    configure()
    config = load_config(args.config)
    mission = load_mission(args.mission)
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
