"""Our own failures end a flight in a defined state, said once: a control core that raises
on every tick, an error in the take-off, a crashed tick loop. The agent runs in this
process (so that a fault can be put into it) against the emulator as a subprocess over
real UDP and MAVLink; the emulator's truth says what the vehicle did.
"""

import asyncio

import numpy as np
import pytest
from services import Emulator, wait_until
from structlog.testing import capture_logs

from madrc_offboard import reference, vehicle
from madrc_offboard.clock import TickClock
from madrc_offboard.config import parse_config
from madrc_offboard.control import one
from madrc_offboard.mission import parse_mission
from madrc_offboard.vehicle import Ending, FlightRefused, Phase, VehicleAgent


def _agent(emulator: Emulator, clock: str = "vehicle") -> VehicleAgent:
    config = parse_config(
        f"service: {{clock: {clock}}}\n"
        f'vehicles: [{{name: alpha, connect: "udpin:127.0.0.1:{emulator.port}"}}]\n'
    )
    return VehicleAgent(config.vehicles[0], config, None)


async def _connected(agent: VehicleAgent) -> None:
    await agent.start()
    await wait_until(
        lambda: agent.heartbeat is not None and agent.sample is not None, 20, "vehicle"
    )


def _flown(emulator: Emulator, run) -> VehicleAgent:
    """``run()``'s agent, within 90 s; the emulator stopped after it whatever happened
    (also when the flight's assertions fail: no emulator left behind)."""
    try:
        return asyncio.run(asyncio.wait_for(run(), 90))
    finally:
        emulator.stop()


def _broken(*args, **kwargs):
    raise RuntimeError("a bug in the core")


def _fly_then_break(emulator: Emulator, monkeypatch, targets, name: str, on_tick=None):
    """Take off, then replace ``target.name`` by a function that raises, for each of
    ``targets``; back once the flight has ended and the vehicle is disarmed (the
    autopilot's landing). Returns the agent and the structlog events."""

    async def run() -> VehicleAgent:
        agent = _agent(emulator)
        agent.on_tick = on_tick
        await _connected(agent)
        try:
            await agent.takeoff(1.0)
            for target in targets:
                monkeypatch.setattr(target, name, _broken)
            await wait_until(lambda: agent.ending is not None, 10, "the flight to end")
            await wait_until(lambda: not agent.armed, 60, "the autopilot's landing to disarm")
        finally:
            await agent.stop()
        return agent

    try:
        with capture_logs() as logs:
            agent = asyncio.run(asyncio.wait_for(run(), 120))
    finally:
        emulator.stop()
    return agent, logs


def test_a_core_that_raises_every_tick_hands_the_vehicle_to_its_landing(tmp_path, monkeypatch):
    """Nothing is sent while the core raises, so the watchdog hears nothing (on_tick runs
    only after a setpoint went out); it is said once, with a count, and five failed
    ticks in a row hand the vehicle to the autopilot's landing. Before, every tick was
    logged, the watchdog was fed, and the vehicle was left to GUID_TIMEOUT or the
    offboard failsafe."""
    emulator = Emulator(tmp_path, "alpha")
    heard: list[tuple[str, int]] = []
    agent, logs = _fly_then_break(
        emulator,
        monkeypatch,
        [vehicle.core, one],  # the step on arrays, and the lone vehicle's on floats
        "step",
        on_tick=lambda a: heard.append((str(a.phase), a.counters["failed_ticks"])),
    )
    assert (
        agent.ending == Ending.FAILED and "5 control ticks in a row failed" in agent.ending_reason
    )
    events = [e["event"] for e in logs]
    assert events.count("tick_failed") == 1 and events.count("ticks_failing") == 1
    assert next(e for e in logs if e["event"] == "ticks_failing")["in_a_row"] == 5
    # the watchdog heard no tick of ours from the first failure to the hand-over
    assert {phase for phase, failed in heard if failed > 0} <= {"released", "idle"}, heard
    modes = [r["mode"] for r in emulator.truth]
    assert "AUTO.LAND" in modes
    assert emulator.truth[-1]["armed"] == "0" and float(emulator.truth[-1]["down_m"]) == 0.0


def test_an_error_in_the_take_off_disarms_on_the_ground(tmp_path, monkeypatch):
    """An error that is not a refusal, after arming (the climb's reference cannot be
    made): disarmed, the flight ends FAILED with the reason. Before, the vehicle stayed
    armed in SPOOL_UP at the hover thrust with setpoints streaming."""
    emulator = Emulator(tmp_path, "alpha")

    def no_climb(self, *args, **kwargs):
        raise RuntimeError("no climb")

    monkeypatch.setattr(reference.Shaper, "line_to", no_climb)

    async def run() -> tuple[VehicleAgent, str]:
        agent = _agent(emulator)
        await _connected(agent)
        try:
            with pytest.raises(FlightRefused, match="take-off failed") as refused:
                await agent.takeoff(1.0)
            await wait_until(lambda: not agent.armed, 10, "disarmed")
        finally:
            await agent.stop()
        return agent, str(refused.value)

    try:
        agent, why = asyncio.run(asyncio.wait_for(run(), 60))
    finally:
        emulator.stop()
    assert agent.ending == Ending.FAILED and "no climb" in agent.ending_reason, why
    truth = emulator.truth
    assert truth[-1]["armed"] == "0"
    assert max(-float(r["down_m"]) for r in truth) < 0.05  # it never left the ground


def test_a_crashed_tick_loop_is_said_and_lands(tmp_path, monkeypatch):
    """The tick loop itself dies in flight (outside the guarded tick): logged as a crash,
    and the vehicle goes to the autopilot's landing; before, the task died silently and
    `stop()` swallowed its exception."""
    emulator = Emulator(tmp_path, "alpha")
    agent, logs = _fly_then_break(emulator, monkeypatch, [TickClock], "vehicle_ticks_due")
    assert agent.ending == Ending.FAILED and "loop crashed" in agent.ending_reason
    crash = next(e for e in logs if e["event"] == "loop_crashed")
    assert crash["log_level"] == "critical" and "a bug in the core" in crash["error"]
    assert agent.phase in (Phase.RELEASED, Phase.IDLE)
    assert "AUTO.LAND" in [r["mode"] for r in emulator.truth]
    assert np.isclose(float(emulator.truth[-1]["down_m"]), 0.0)


def test_a_kill_during_the_take_off_is_not_undone(tmp_path):
    """A kill while the take-off pre-streams (ArduPilot: GUIDED_NOGPS and ARM would both
    be accepted): the take-off stops there — before, it woke after the pre-stream, put
    the vehicle in its mode again, armed it and climbed."""
    emulator = Emulator(tmp_path, "alpha", "--autopilot", "ardupilot", "--guid-options", "8")

    async def run():
        agent = _agent(emulator)
        await _connected(agent)
        try:
            takeoff = asyncio.create_task(agent.takeoff(1.0))
            await wait_until(lambda: agent.phase == Phase.PRESTREAM, 20, "the pre-stream")
            await agent.kill()
            with pytest.raises(FlightRefused, match="take-off ended"):
                await takeoff
            await asyncio.sleep(3.0)  # long enough for a mode change, an arm and a spool
        finally:
            await agent.stop()
        return agent

    agent = _flown(emulator, run)
    assert agent.ending == Ending.KILLED
    assert all(r["armed"] == "0" for r in emulator.truth)


def test_a_kill_sends_its_vehicle_no_setpoint_after_the_forced_disarm(tmp_path):
    """A kill when the vehicle's tick is due (its sample just in): the forced disarm goes
    out and no setpoint after it. A flight's end runs the ticks due first
    (``Ticker.run_due``), but a kill's must not: its own tick would have sent one more
    setpoint after the disarm."""
    emulator = Emulator(tmp_path, "alpha")
    wire: list[str] = []

    async def run():
        agent = _agent(emulator, clock="realtime")  # ticked by the real-time ticker
        await _connected(agent)
        try:
            takeoff = asyncio.create_task(agent.takeoff(1.0))
            await wait_until(lambda: agent.phase == Phase.PRESTREAM, 20, "the pre-stream")
            send_now, setpoint = agent.commander.send_now, agent.link.attitude_target

            def command(spec):
                wire.append(spec.name)
                return send_now(spec)

            def attitude_target(*args):
                wire.append("setpoint")
                return setpoint(*args)

            agent.commander.send_now, agent.link.attitude_target = command, attitude_target
            loop = asyncio.get_running_loop()
            slot = agent.ticker.slots[id(agent)]
            slot.deadline_s = slot.answer_at = loop.time()  # due (sample or not), not yet run
            agent.ticker._schedule(loop.time())
            await agent.kill()  # no turn of the loop before its disarm and flight's end
            with pytest.raises(FlightRefused):
                await takeoff
            await asyncio.sleep(0.5)
        finally:
            await agent.stop()
        return agent

    agent = _flown(emulator, run)
    assert agent.ending == Ending.KILLED
    assert "KILL" in wire, wire
    assert "setpoint" not in wire[wire.index("KILL") :], wire


def test_a_mission_waiting_on_a_crashed_loop_ends(tmp_path, monkeypatch):
    """A mission in flight when the tick loop dies: its wait ends with the flight (the
    waits are woken by the ticks, and the flight's end wakes them too) — not after the
    mission's 24 h bound, with `fly` hanging."""
    emulator = Emulator(tmp_path, "alpha")
    mission = parse_mission("takeoff_altitude: 1.0\nsegments:\n  - hold: {duration: 60.0}\n")

    async def run():
        agent = _agent(emulator)
        await _connected(agent)
        try:
            await agent.takeoff(1.0)
            flying = asyncio.create_task(agent.fly_mission(mission))
            await asyncio.sleep(0.5)
            monkeypatch.setattr(TickClock, "vehicle_ticks_due", _broken)
            with pytest.raises(FlightRefused, match="loop crashed"):
                await asyncio.wait_for(flying, 10.0)
        finally:
            await agent.stop()
        return agent

    agent = _flown(emulator, run)
    assert agent.ending == Ending.FAILED
