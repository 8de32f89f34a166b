"""The hover thrust a take-off starts from: the autopilot's MPC_THR_HOVER on the first
flight, what the controller learned in the air on the next (with κ estimated), and the
autopilot's again when κ is not estimated — in-process agent, lockstep emulator over UDP."""

import asyncio

import pytest
from services import Emulator, wait_until

from madrc_offboard.config import parse_config
from madrc_offboard.mission import parse_mission
from madrc_offboard.vehicle import Phase, VehicleAgent

HOLD = parse_mission("takeoff_altitude: 1.0\nsegments:\n  - hold: {duration: 4.0}\n")


def _two_flights(emulator: Emulator, extra: str = "") -> list[tuple[str, float]]:
    config = parse_config(
        "service: {clock: vehicle}\n"
        f'vehicles: [{{name: alpha, connect: "udpin:127.0.0.1:{emulator.port}"}}]\n' + extra
    )

    async def run():
        agent = VehicleAgent(config.vehicles[0], config, None)
        await agent.start()
        seen = []
        try:
            await wait_until(lambda: agent.sample is not None, 20, "the vehicle")
            for _ in range(2):
                await agent.takeoff(1.0)
                seen.append((agent.hover_source, agent.hover_thrust))
                await agent.fly_mission(HOLD)
                await agent.land()
                await wait_until(lambda: agent.phase == Phase.IDLE, 20, "idle after landing")
        finally:
            await agent.stop()
        return seen

    return asyncio.run(asyncio.wait_for(run(), 120))


def test_the_next_take_off_starts_from_what_the_last_flight_learned(tmp_path):
    """The autopilot's MPC_THR_HOVER is 10 % below the vehicle's true hover: the first
    take-off starts from it, the second from the κ learned before the landing — nearer
    the truth (learned on the ground, the ESO had read the ground's push as thrust)."""
    scenario = tmp_path / "scenario.yaml"
    scenario.write_text("autopilot: {hover_thrust_param_error: -0.1}\n")
    emulator = Emulator(tmp_path, "alpha", "--scenario", str(scenario))
    try:
        (first, first_thrust), (second, second_thrust) = _two_flights(emulator)
    finally:
        emulator.stop()
    true_hover = first_thrust / 0.9
    print(f"hover thrust: parameter {first_thrust:.3f}, learned {second_thrust:.3f}")
    assert first == "MPC_THR_HOVER" and second == "last flight"
    assert abs(second_thrust - true_hover) < 0.5 * abs(first_thrust - true_hover)


def test_without_kappa_the_autopilots_hover_is_read_every_take_off(tmp_path):
    emulator = Emulator(tmp_path, "alpha")
    try:
        flights = _two_flights(emulator, "controller: {estimate_thrust_effectiveness: false}\n")
    finally:
        emulator.stop()
    assert [source for source, _ in flights] == ["MPC_THR_HOVER", "MPC_THR_HOVER"]
    assert flights[0][1] == pytest.approx(flights[1][1])
