"""``madrc-offboard emulator``'s flags: a scenario file, then single fields on top.

Every flag that changes the scenario is turned into the same nested mapping a
scenario file holds and validated by the same schema, so ``--loss 2`` is refused
exactly as ``link.uplink.loss: 2`` in a file would be.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import TYPE_CHECKING

from madrc_offboard.errors import ConfigError
from madrc_offboard.schema import build

from .defaults import DEFAULT_CONNECT, FLAVOURS

if TYPE_CHECKING:
    from .scenario import Scenario


def _floats(text: str) -> list[float]:
    try:
        return [float(part) for part in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected comma-separated numbers, got {text!r}"
        ) from None


def _blackout(text: str) -> dict[str, float]:
    start, sep, duration = text.partition(":")
    try:
        if not sep:
            raise ValueError
        return {"start_s": float(start), "duration_s": float(duration)}
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected START:DURATION in seconds, got {text!r}"
        ) from None


def add_arguments(parser: argparse.ArgumentParser) -> None:
    link = parser.add_argument_group("the link and the clock")
    link.add_argument(
        "--connect",
        default=DEFAULT_CONNECT,
        help="pymavlink connection string (default: %(default)s, PX4 SITL's offboard port)",
    )
    link.add_argument(
        "--vehicles",
        type=int,
        default=1,
        metavar="M",
        help="emulate M vehicles from one process, as PX4 SITL's multi-instance: vehicle k "
        "(0..M-1) on the --connect port + k with system id --sysid + k (default: 1)",
    )
    link.add_argument(
        "--phase-groups",
        type=int,
        default=1,
        metavar="G",
        help="with --vehicles M: step the vehicles in G groups, each 1/G of a period after "
        "the one before (vehicle k in group k mod G), as vehicles with clocks of their own "
        "sample at phases of their own (5: 4 ms apart, as PX4 SITL's instances on their "
        "4 ms clocks); 1: all at once, one burst a period, the worst case (default: 1; "
        "real time only)",
    )
    link.add_argument(
        "--sysid",
        type=int,
        default=1,
        help="MAVLink system id (default: 1); of the first vehicle with --vehicles",
    )
    link.add_argument("--compid", type=int, default=1, help="MAVLink component id (default: 1)")
    link.add_argument(
        "--lockstep",
        action="store_true",
        help="step only when the controller has answered the last state (a fleet: every "
        "engaged vehicle's controller)",
    )
    link.add_argument(
        "--lockstep-timeout",
        type=float,
        default=0.25,
        metavar="S",
        help="wall seconds to wait for an answer in lockstep (default: 0.25)",
    )
    link.add_argument(
        "--speed",
        type=float,
        default=None,
        metavar="X",
        help="simulated seconds per wall second (default: real time); with --lockstep a ceiling",
    )
    link.add_argument(
        "--duration", type=float, metavar="S", help="stop after this much simulated time"
    )
    link.add_argument(
        "--truth",
        type=Path,
        metavar="FILE.csv",
        help="write the true state every step (CSV); with --vehicles M > 1 one file per "
        "vehicle, <stem>-<sysid><suffix> (truth-1.csv ... truth-M.csv)",
    )
    link.add_argument(
        "--timing-out",
        type=Path,
        metavar="FILE.json",
        help="at exit, write each vehicle's outside-view timing (position sent -> setpoint "
        'received latency, setpoint period; the summary\'s "timing") to this JSON file',
    )
    link.add_argument(
        "--signing-key",
        type=Path,
        metavar="FILE",
        help="MAVLink 2 signing key (64 hex characters, mode 0600; one for every vehicle): "
        "sign what is sent, ignore (and count) unsigned, badly signed or replayed messages",
    )
    scenario = parser.add_argument_group("the scenario (flags override --scenario)")
    scenario.add_argument("--scenario", type=Path, metavar="FILE.yaml", help="scenario file")
    scenario.add_argument(
        "--autopilot", choices=FLAVOURS, help="behave as PX4 (default) or ArduPilot Copter"
    )
    scenario.add_argument("--seed", type=int, help="seed of all noise and link faults")
    scenario.add_argument(
        "--position",
        type=_floats,
        metavar="N,E,D",
        help="start position, local NED m (the ground is at D)",
    )
    scenario.add_argument("--yaw-deg", type=float, help="start heading")
    scenario.add_argument("--mass-kg", type=float, help="true mass")
    scenario.add_argument("--thrust-scale", type=float, help="true thrust / the thrust map's")
    scenario.add_argument(
        "--noise-position", type=float, metavar="M", help="position noise amplitude"
    )
    scenario.add_argument(
        "--noise-attitude", type=float, metavar="RAD", help="attitude noise amplitude"
    )
    scenario.add_argument(
        "--disturbance",
        type=_floats,
        metavar="N,E,D",
        help="constant disturbance acceleration, m/s²",
    )
    scenario.add_argument(
        "--zero-drift-deg", type=_floats, metavar="ROLL,PITCH", help="attitude zero-drift"
    )
    scenario.add_argument("--loss", type=float, metavar="P", help="packet loss, both directions")
    scenario.add_argument("--latency-ms", type=float, help="added latency, both directions")
    scenario.add_argument("--jitter-ms", type=float, help="added jitter, both directions")
    scenario.add_argument(
        "--blackout",
        type=_blackout,
        action="append",
        metavar="START:DURATION",
        help="no link in this window (repeatable)",
    )
    scenario.add_argument("--guid-options", type=int, help="ArduPilot GUID_OPTIONS")


def _overrides(args: argparse.Namespace) -> dict:
    data: dict = {}

    def put(path: str, value: object) -> None:
        if value is None:
            return
        node = data
        *parents, leaf = path.split(".")
        for key in parents:
            node = node.setdefault(key, {})
        node[leaf] = value

    put("autopilot.flavour", args.autopilot)
    put("autopilot.guid_options", args.guid_options)
    put("noise.seed", args.seed)
    put("noise.position_m", args.noise_position)
    put("noise.attitude_rad", args.noise_attitude)
    put("initial.position_ned_m", args.position)
    put("initial.yaw_deg", args.yaw_deg)
    put("vehicle.mass_kg", args.mass_kg)
    put("vehicle.thrust_scale", args.thrust_scale)
    put("disturbance.accel_ned_m_s2", args.disturbance)
    put("disturbance.attitude_zero_drift_deg", args.zero_drift_deg)
    for direction in ("uplink", "downlink"):
        put(f"link.{direction}.loss", args.loss)
        put(f"link.{direction}.latency_ms", args.latency_ms)
        put(f"link.{direction}.jitter_ms", args.jitter_ms)
    put("link.blackouts", args.blackout)
    return data


def scenario_from_args(args: argparse.Namespace) -> Scenario:
    from .scenario import load_scenario  # here: the parser must stay light (defaults.py)

    return build(load_scenario(args.scenario), _overrides(args), "command line", {})


def main(args: argparse.Namespace) -> int:
    from .emulator import EmulatorOptions, run_emulator

    scenario = scenario_from_args(args)
    if not 1 <= args.vehicles <= 256 - args.sysid:
        raise ConfigError(
            "--vehicles",
            args.vehicles,
            f"must be 1..{256 - args.sysid}: one MAVLink system id each, from --sysid "
            f"{args.sysid} up to 255",
        )
    try:
        options = EmulatorOptions(
            connect=args.connect,
            system_id=args.sysid,
            component_id=args.compid,
            lockstep=args.lockstep,
            lockstep_timeout_s=args.lockstep_timeout,
            speed=args.speed,
            duration_s=args.duration,
            truth_path=args.truth,
            vehicles=args.vehicles,
            timing_path=args.timing_out,
            signing_key=args.signing_key,
            phase_groups=args.phase_groups,
        )
    except ValueError as error:
        raise ConfigError("command line", None, str(error)) from None
    run_emulator(scenario, options)
    return 0
