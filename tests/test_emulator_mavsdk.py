"""MAVSDK (the native ≥ 4 binding) sees the emulator as a PX4 vehicle and flies it.

Real time: MAVSDK has no lockstep. Its own UDP socket, its own MAVLink stack.
"""

import asyncio
import time

# mavsdk ≥ 4 is in the test extras (pyproject.toml, issue 3: "as a test in `make test`"):
# imported, not importorskip'd, so that a missing or old install fails instead of skipping.
import mavsdk
from flights import free_udp_port
from mavclient import emulator, read_truth
from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.offboard import OffboardAsync
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync
from mavsdk.plugins.offboard import Attitude


async def _fly(port: int) -> dict:
    figures: dict = {}
    config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    async with Mavsdk(config) as sdk:
        await sdk.add_any_connection(f"udpin://127.0.0.1:{port}")
        system = await sdk.first_autopilot(timeout_s=15.0)
        assert system is not None, "MAVSDK did not discover the emulator"
        telemetry, offboard, action = (
            TelemetryAsync(system),
            OffboardAsync(system),
            ActionAsync(system),
        )
        await telemetry.set_rate_position_velocity_ned(50.0)
        count, started = 0, time.monotonic()
        async for _ in telemetry.subscribe_position_velocity_ned():
            count += 1
            if time.monotonic() - started >= 2.0:
                break
        figures["position_rate_hz"] = count / (time.monotonic() - started)
        await offboard.set_attitude(Attitude(0.0, 0.0, 0.0, 0.0))
        await asyncio.sleep(1.5)  # the emulated PX4 wants > 1 s of setpoints first
        await offboard.start()
        await action.arm()
        await offboard.set_attitude(Attitude(0.0, 0.0, 0.0, 0.55))
        await asyncio.sleep(2.0)
        async for pv in telemetry.subscribe_position_velocity_ned():
            figures["down_m"] = pv.position.down_m
            break
        await offboard.set_attitude(Attitude(0.0, 5.0, 0.0, 0.43))  # pitch up 5°
        await asyncio.sleep(1.0)
        async for pv in telemetry.subscribe_position_velocity_ned():
            figures["north_m_s"] = pv.velocity.north_m_s
            break
        await action.kill()
        figures["armed_after_kill"] = True
        for _ in range(40):
            if not await telemetry.armed():
                figures["armed_after_kill"] = False
                break
            await asyncio.sleep(0.1)
    return figures


def test_the_installed_mavsdk_is_the_native_binding_of_version_4():
    """The test extras ask for mavsdk >= 4 (the bundled native library, no mavsdk_server)."""
    assert int(mavsdk.__version__.split(".")[0]) >= 4, mavsdk.__version__


def test_mavsdk_discovers_reads_and_flies(tmp_path):
    port = free_udp_port()
    truth = tmp_path / "truth.csv"
    with emulator(port, "--truth", str(truth)) as run:
        figures = asyncio.run(asyncio.wait_for(_fly(port), 60))
    print(figures)
    assert figures["position_rate_hz"] > 40.0
    assert figures["down_m"] < -0.3  # it climbed
    assert figures["north_m_s"] < -0.1  # pitch up: towards −north
    assert figures["armed_after_kill"] is False
    assert run.summary["autopilot"].get("setpoints", 0) > 50
    t = read_truth(truth)
    assert "OFFBOARD" in set(t["mode"])
