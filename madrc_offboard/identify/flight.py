"""The identification flight of ``madrc-offboard identify --connect`` (issue 8).

The imperative shell around ``excitation``: the ordinary flight machinery
(``fly.run_flight``, ``VehicleAgent``'s take-off, missions and landing) with

1. the controller slowed to ``core.conservative``'s gains (the default's limit-cycle
   on a vehicle with τ = 0.2 s; these stay damped up to T 0.2 s, τ 0.25 s), on
   whatever model the user's configuration gives;
2. take-off to ``altitude_m``, a short settle, then the box kept around the hover
   point (``VehicleAgent.begin_identification``);
3. the excitation programme (``excitation.default_programme``) on top of the loop,
   paused when the vehicle strays, abandoned — the flight lands — when it leaves
   the box;
4. the slow forward-and-back pass for the linear drag, along the heading;
5. the landing and the disarm.

The flight's ordinary logs (``control.csv`` with the excitation's columns,
``flight.tlog``, ``meta.json``) go to ``OUT/flight-logs/<vehicle>-<time>/``, where
``identify LOG_DIR`` can fit them again.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from ..config import Config
from ..control import core
from ..fly import FlightResult, run_flight, wait_for_vehicle
from ..mission import Hold, Mission, Ramp
from ..vehicle import FlightRefused, Phase, VehicleAgent
from . import excitation as exc

FLIGHT_LOGS = "flight-logs"  # under OUT: the identification flight's log directory
ALTITUDE_M = 1.5  # clear of the ground's effect, low enough to stay in a small room
SETTLE_S = 2.0  # after the climb, before the box is drawn around the hover point
PASS_AMPLITUDE_M = 0.35  # the drag pass: ± this along the heading, inside the 0.35 m pause
PASS_SPEED_M_S = 0.4  # drag 0.1–0.4 /s at 0.4 m/s: 0.04–0.16 m/s² to measure
PASS_ROUND_TRIPS = 2
PASS_REST_S = 1.0  # held at the hover point at the end of the pass
EXCITATION_BUDGET_S = 60.0  # the programme (27 s) with room for pauses; the flight < 2 min


@dataclass(frozen=True)
class Plan:
    """What the identification flight flies (defaults: the module's constants)."""

    altitude_m: float = ALTITUDE_M
    settle_s: float = SETTLE_S
    programme: exc.Programme = field(default_factory=exc.default_programme)
    box: exc.Box = field(default_factory=exc.Box)
    excitation_budget_s: float = EXCITATION_BUDGET_S
    pass_amplitude_m: float = PASS_AMPLITUDE_M
    pass_speed_m_s: float = PASS_SPEED_M_S
    pass_round_trips: int = PASS_ROUND_TRIPS

    def __post_init__(self) -> None:
        if not 0.0 < self.pass_amplitude_m < self.box.abort_m:
            raise ValueError(
                f"the drag pass ({self.pass_amplitude_m} m) must stay inside the box "
                f"(±{self.box.abort_m} m)"
            )


@dataclass
class Outcome:
    """What the identification flight did, beside the flight's own result."""

    result: FlightResult | None = None
    aborted: str = ""  # why the identification was abandoned (the vehicle landed)
    excitation: exc.Progress | None = None
    largest_excursion_m: float | None = None
    hover_ned_m: list[float] | None = None
    drag_pass_flown: bool = False

    @property
    def complete(self) -> bool:
        return (
            self.result is not None
            and self.result.exit_code == 0
            and not self.aborted
            and self.excitation is not None
            and self.excitation.verdict == exc.DONE
            and not self.excitation.reason  # the whole programme, not cut by its budget
            and self.drag_pass_flown
        )


def drag_pass(
    hover_ned_m: np.ndarray, yaw_rad: float, amplitude_m: float, speed_m_s: float, round_trips: int
) -> Mission:
    """Forward and back along the heading (body forward), about the hover point, ending
    on it: ramps at a constant speed, where the drag is d·v against a known v."""
    forward = np.array([math.cos(yaw_rad), math.sin(yaw_rad), 0.0])
    hover = np.asarray(hover_ned_m, dtype=float)
    segments = []
    for _ in range(round_trips):
        for sign in (1.0, -1.0):
            point = hover + sign * amplitude_m * forward
            segments.append(Ramp(tuple(float(v) for v in point), speed_m_s))
    segments.append(Ramp(tuple(float(v) for v in hover), speed_m_s))
    segments.append(Hold(PASS_REST_S))
    return Mission(0.0, tuple(segments), False, "identification: drag pass")


async def _identification(agent: VehicleAgent, plan: Plan, outcome: Outcome) -> None:
    await wait_for_vehicle(agent)
    agent.params = core.conservative(agent.params)
    await agent.takeoff(plan.altitude_m)
    await agent.fly_mission(Mission(0.0, (Hold(plan.settle_s),), False, "identification: settle"))
    agent.begin_identification(plan.box)
    outcome.hover_ned_m = np.round(agent.identification.hover_ned_m, 3).tolist()
    refused: FlightRefused | None = None
    try:
        outcome.excitation = await agent.excite(plan.programme, plan.excitation_budget_s)
        if outcome.excitation.verdict == exc.DONE and agent.phase == Phase.FLYING:
            agent.identification.segment = "drag_pass"
            yaw = agent.shaper.yaw
            mission = drag_pass(
                agent.identification.hover_ned_m,
                yaw,
                plan.pass_amplitude_m,
                plan.pass_speed_m_s,
                plan.pass_round_trips,
            )
            await agent.fly_mission(mission)
            outcome.drag_pass_flown = not agent.identification.aborted
    except FlightRefused as error:
        if not (agent.identification and agent.identification.aborted):
            refused = error  # the flight's own ending (link, pilot, …): run_flight reports it
            if agent.identification is not None:
                agent.identification.aborted = str(error)
    finally:
        identification = agent.end_identification()
        if identification is not None:
            outcome.aborted = identification.aborted
            outcome.largest_excursion_m = round(identification.largest_excursion_m, 3)
            if agent.flight is not None:  # meta.json, written as the flight's log closes
                agent.flight.meta["identification"] = _summary(
                    plan, identification, outcome, agent.shaper.yaw, agent.params
                )
    if agent.phase in (Phase.FLYING, Phase.LANDING, Phase.STALE_HOLD):
        await agent.land()  # also after a refusal: never leave it in the air
    if refused is not None:
        raise refused


def _summary(
    plan: Plan, identification, outcome: Outcome, yaw_rad: float, params: core.ControllerParams
) -> dict:
    """What was flown, for meta.json: the fit and a reader can see the design."""
    progress = outcome.excitation
    return {
        # core.conservative's, per axis (north, east, down)
        "gains": {
            "kp": np.asarray(params.kp, dtype=float).round(4).tolist(),
            "kv": np.asarray(params.kv, dtype=float).round(4).tolist(),
            "td_r0_m_s2": np.asarray(params.td_r0_m_s2, dtype=float).round(4).tolist(),
        },
        "hover_ned_m": outcome.hover_ned_m,
        "heading_rad": round(yaw_rad, 5),
        "hover_specific_thrust_m_s2": round(identification.hover_specific_m_s2, 5),
        "box_m": {
            "pause": plan.box.pause_m,
            "resume": plan.box.resume_m,
            "abort": plan.box.abort_m,
        },
        "programme": [
            {
                "segment": level.segment,
                "roll_rad": round(level.roll_rad, 6),
                "pitch_rad": round(level.pitch_rad, 6),
                "thrust_share": level.thrust_share,
                "duration_s": level.duration_s,
            }
            for level in plan.programme.levels
        ],
        "drag_pass": {
            "amplitude_m": plan.pass_amplitude_m,
            "speed_m_s": plan.pass_speed_m_s,
            "round_trips": plan.pass_round_trips,
            "flown": outcome.drag_pass_flown,
        },
        "excitation": None
        if progress is None
        else {"verdict": progress.verdict, "reason": progress.reason, "pauses": progress.pauses},
        "aborted": outcome.aborted,
        "largest_excursion_m": outcome.largest_excursion_m,
    }


async def identification_flight(
    config: Config, connect: str | None, out_dir: Path, plan: Plan | None = None
) -> Outcome:
    """Fly the identification flight; its logs go to ``out_dir/flight-logs/``."""
    plan = plan or Plan()
    outcome = Outcome()

    async def procedure(agent: VehicleAgent) -> None:
        await _identification(agent, plan, outcome)

    outcome.result = await run_flight(config, procedure, connect, out_dir / FLIGHT_LOGS)
    return outcome


def with_plan_altitude(plan: Plan, altitude_m: float | None) -> Plan:
    return plan if altitude_m is None else replace(plan, altitude_m=altitude_m)
