"""The disarm after touchdown (procedures.disarm_on_ground) against a vehicle that refuses:
its refusals paced in control time, counted, and the patience kept — no link, no loop
of the agent; the commander and the telemetry are stand-ins of the two calls it makes."""

import asyncio

from madrc_offboard import procedures
from madrc_offboard.commands import FlightRefused
from madrc_offboard.mavlink import mavlink


class _Telemetry:
    armed = True
    landed_state = mavlink.MAV_LANDED_STATE_UNDEFINED
    landed_state_heard = False


class _RefusingCommander:
    """Refuses every DISARM; waits advance a control clock of its own by a tick each."""

    def __init__(self, accept_after_s: float | None = None) -> None:
        self.clock_s = 0.0
        self.disarms = 0
        self.accept_after_s = accept_after_s
        self.telemetry = _Telemetry()

    async def command(self, spec, done=None, retry_rejected=True):
        assert spec is procedures.DISARM and retry_rejected is False
        self.disarms += 1
        if self.accept_after_s is not None and self.clock_s >= self.accept_after_s:
            self.telemetry.armed = False
            return
        raise FlightRefused("v: DISARM refused by the vehicle: TEMPORARILY_REJECTED")

    async def until(self, condition, timeout_s, what):
        while not condition():
            self.clock_s += 0.02
            await asyncio.sleep(0)


class _Log:
    def __init__(self) -> None:
        self.events = []

    def warning(self, event, **fields):
        self.events.append(event)


def _disarm(commander):
    log = _Log()
    outcome, refusals = asyncio.run(
        procedures.disarm_on_ground(
            commander, commander.telemetry, lambda: commander.clock_s, 4.0, 10.0, log
        )
    )
    return outcome, refusals, log


def test_refusals_are_paced_each_second_until_the_patience_ends():
    commander = _RefusingCommander()
    outcome, refusals, log = _disarm(commander)
    assert outcome is procedures.Disarm.REFUSED
    assert len(refusals) == commander.disarms == 11  # at 0, 1, …, 10 s of control time
    assert log.events == ["disarm_refused"] * 11
    assert 10.0 <= commander.clock_s <= 10.0 + 11 * 0.02  # each wait ends within a tick


def test_a_disarm_accepted_later_ends_the_asking():
    commander = _RefusingCommander(accept_after_s=3.0)
    outcome, refusals, _ = _disarm(commander)
    assert outcome is procedures.Disarm.DISARMED and len(refusals) == 3


def test_a_detector_that_never_agrees_gets_no_disarm():
    commander = _RefusingCommander()
    commander.telemetry.landed_state_heard = True
    commander.telemetry.landed_state = mavlink.MAV_LANDED_STATE_IN_AIR
    outcome, refusals, _ = _disarm(commander)
    assert outcome is procedures.Disarm.NOT_DETECTED and refusals == []
    assert commander.disarms == 0
    assert 4.0 <= commander.clock_s < 4.1
