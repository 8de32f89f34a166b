"""When the control loop ticks: pure decisions over the telemetry's time stamps.

Two clocks (``service.clock``):
- ``realtime``: each fresh sample is answered at once, with a deadline that keeps the
  50 Hz when samples are late or lost (``ticker.Ticker``, which asks ``locked``
  here whether the stream runs at our rate). Before issue 9 a deadline
  phase-locked to the stream waited for each tick: position-in → setpoint-out
  latency p50 3 ms, 3.5 ms seen from the vehicle.
- ``vehicle``: the vehicle's time_boot_ms says which ticks are due
  (``TickClock.vehicle_ticks_due``), so that a lockstep vehicle, faster than real
  time, sees the same flight.

The agent owns the loop and the sockets; this only decides.
"""

from __future__ import annotations

from .telemetry import Telemetry

VEHICLE_SILENT_S = 0.2  # clock: vehicle — supervision alone after this much wall-time silence
# clock: vehicle — a gap in the vehicle's time stamps is caught up with predict-only ticks,
# so that the supervisor sees it as the real-time clock would have (a stale hold, then the
# autopilot's landing); beyond this many the outcome is the same, and they are not run
MAX_CATCH_UP_TICKS = 250  # 5 s of vehicle time: past safety.stale_land_s (2 s by default)


class TickClock:
    def __init__(self, step_s: float) -> None:
        self.step_s = step_s
        self.tick_boot_ms: float | None = None  # clock: vehicle — the last tick's vehicle time

    def positions_missing(self, attitude_boot_ms: int) -> bool:
        """clock: vehicle — an ATTITUDE this far past the last tick: positions are
        missing, and the attitude's time stamp keeps the clock."""
        return (
            self.tick_boot_ms is None
            or attitude_boot_ms - self.tick_boot_ms >= 2000.0 * self.step_s
        )

    def vehicle_ticks_due(
        self, telemetry: Telemetry, used_seq: int, silent_s: float
    ) -> list[bool] | None:
        """``clock: vehicle`` — the ticks the vehicle's time_boot_ms says are due, each
        flagged whether it may use the fresh position.

        One per fresh LOCAL_POSITION_NED; where its time stamp skipped periods (a lost
        packet, a link blackout), predict-only ticks for them first, so that the control
        period stays 20 ms of vehicle time and the supervisor sees the gap: a lockstep
        vehicle steps through a blackout at once, and a gap that restarted the count
        instead (as before issue 10) flew on as if the link had never gone — no stale
        hold, no hand-over, the controller closing seconds of drift at full tilt.
        At most MAX_CATCH_UP_TICKS of them. With no position, ATTITUDE's time stamp keeps the clock
        (predict-only ticks: the stale-position hold runs on vehicle time). The wall
        clock never adds ticks — under load, or in lockstep, a late sample is late,
        not a missed period; None when the vehicle has been silent VEHICLE_SILENT_S
        (``silent_s`` of wall time since the last tick): supervision only (a lost link
        is seen by its HEARTBEAT).
        """
        period_ms = 1000.0 * self.step_s
        sample = telemetry.sample
        attitude_boot_ms = telemetry.attitude_boot_ms
        if sample is not None and sample.seq != used_seq:
            stamp = sample.boot_ms
            behind = (
                1 if self.tick_boot_ms is None else round((stamp - self.tick_boot_ms) / period_ms)
            )
            self.tick_boot_ms = stamp
            if behind < 1:  # the vehicle rebooted: count again from its time
                return [True]
            return [False] * min(behind - 1, MAX_CATCH_UP_TICKS) + [True]
        if attitude_boot_ms is not None and self.tick_boot_ms is not None:
            behind = int((attitude_boot_ms - self.tick_boot_ms) // period_ms)
            if behind >= 2:  # positions missing beyond a period: keep vehicle time
                ticks = min(behind - 1, MAX_CATCH_UP_TICKS)
                self.tick_boot_ms += ticks * period_ms
                return [False] * ticks
            if behind < 0:  # the vehicle rebooted
                self.tick_boot_ms = attitude_boot_ms
        if silent_s >= VEHICLE_SILENT_S:
            return None
        return []

    def locked(self, telemetry: Telemetry) -> bool:
        """The position stream runs at our own rate: the real-time clock may lock to it
        (its mean period: PX4's time stamps step by 16-24 ms around a 20 ms mean)."""
        period = telemetry.mean_stream_period_s
        return period is not None and abs(period - self.step_s) <= 0.1 * self.step_s
