"""Commands to one vehicle, and waiting for what they should change.

A thin layer over ``VehicleLink``: COMMAND_LONG with the configured timeout and
retries, done when the telemetry shows the change (a mode, the armed flag) even
if every ACK was lost; PARAM_REQUEST_READ answered from the telemetry's
PARAM_VALUEs; waits on a condition with a bound. Errors are ``FlightRefused``
with one line saying why, the vehicle's name first.
"""

from __future__ import annotations

import asyncio
import math
import time

from .autopilots import CommandSpec
from .config import FlightConfig
from .link import LinkError, VehicleLink
from .mavlink import mavlink
from .telemetry import Telemetry


class FlightRefused(Exception):
    """A request that cannot be carried out now; the message says why, in one line."""


class Commander:
    def __init__(
        self,
        name: str,
        link: VehicleLink,
        telemetry: Telemetry,
        flight: FlightConfig,
        poll_s: float,
    ) -> None:
        self.name = name
        self.link = link
        self.telemetry = telemetry
        self.flight = flight
        self.poll_s = poll_s

    @property
    def budget_s(self) -> float:
        """The longest one command may take, every retry included."""
        return self.flight.command_timeout_s * (self.flight.command_retries + 1)

    async def until(self, condition, timeout_s: float, what: str) -> None:
        deadline = time.monotonic() + timeout_s
        while not condition():
            if time.monotonic() > deadline:
                raise FlightRefused(f"{self.name}: {what}")
            await asyncio.sleep(self.poll_s)

    async def command(self, spec: CommandSpec, done=None, retry_rejected: bool = True) -> None:
        f = self.flight
        try:
            await self.link.command(
                spec.name,
                spec.command,
                spec.params,
                f.command_timeout_s,
                f.command_retries,
                done,
                retry_rejected,
            )
        except LinkError as error:
            raise FlightRefused(f"{self.name}: {error}") from None
        if done is not None:
            await self.until(
                done, self.budget_s, f"{spec.name} accepted, but the vehicle never showed it"
            )

    def send_now(self, spec: CommandSpec) -> None:
        """Once, now, no ACK awaited: for the paths that cannot wait (they resend, or
        hand the vehicle over)."""
        self.link.command_long(spec.command, spec.params)

    async def read_param(self, name: str) -> float:
        """The parameter's value: asked, retried, answered by a PARAM_VALUE that came
        after the question (an older one may be stale)."""
        f = self.flight
        asked = time.monotonic()  # a value heard before the question does not answer it
        for _ in range(f.command_retries + 1):
            self.link.send(
                mavlink.MAVLink_param_request_read_message(
                    self.link.target_system, self.link.target_component, name.encode(), -1
                )
            )
            deadline = time.monotonic() + f.command_timeout_s
            while time.monotonic() < deadline:
                value, heard = self.telemetry.params.get(name, (math.nan, -math.inf))
                if heard >= asked:
                    return value
                await asyncio.sleep(self.poll_s)
        raise FlightRefused(f"{self.name}: no answer to PARAM_REQUEST_READ {name}")
