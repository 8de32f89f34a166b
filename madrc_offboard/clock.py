"""When the control loop ticks: pure decisions over the telemetry's time stamps.

Two clocks (``service.clock``):
- ``realtime``: a monotonic 50 Hz deadline, phase-locked, gently, to a position
  stream at our own rate so that it ticks just after each sample
  (``TickClock.phase_correction``); a locked tick waits up to PHASE_GRACE_S for a
  sample that is a little late rather than using it a period later. Measured in
  real time against the emulator: position-in → setpoint-out latency p50 3 ms
  instead of the ~10 ms a free-running clock gives; on PX4 SITL, whose clock runs
  1-3 % slow, p50 1.9 ms locked, 10.7 ms not.
- ``vehicle``: the vehicle's time_boot_ms says which ticks are due
  (``TickClock.vehicle_ticks_due``), so that a lockstep vehicle, faster than real
  time, sees the same flight.

The agent owns the loop and the sockets; this only decides.
"""

from __future__ import annotations

import math

import numpy as np

from .telemetry import Telemetry

PHASE_LEAD_S = 0.002  # real-time clock: tick this long after a position arrives …
PHASE_GAIN = 0.2  # … pulled there by this share of the phase error per sample …
PHASE_SLEW_S = 0.002  # … by at most this much per tick: PX4 SITL's clock runs 1-3 % slow
PHASE_GRACE_S = 0.003  # a locked tick waits this long for a sample that is late
VEHICLE_SILENT_S = 0.2  # clock: vehicle — supervision alone after this much wall-time silence
MAX_CATCH_UP_TICKS = 10  # clock: vehicle — a longer gap restarts the count instead


class TickClock:
    def __init__(self, step_s: float) -> None:
        self.step_s = step_s
        self.tick_boot_ms: float | None = None  # clock: vehicle — the last tick's vehicle time
        self._phased_seq = 0  # the sample the real-time clock last locked to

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
        packet), predict-only ticks for them first, so that the control period stays
        20 ms of vehicle time. With no position, ATTITUDE's time stamp keeps the clock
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
            if behind < 1 or behind > MAX_CATCH_UP_TICKS:  # a reboot, or a long gap: restart
                return [True]
            return [False] * (behind - 1) + [True]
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

    def phase_correction(self, telemetry: Telemetry, next_tick: float) -> float:
        """Seconds to move the next real-time tick so that it lands just after a sample.

        A free-running 50 Hz clock beside a 50 Hz stream would use each position up
        to 20 ms old (10 ms on average). Pulled gently towards PHASE_LEAD_S after the
        arrivals — by at most PHASE_SLEW_S a tick, so the control period stays 20 ms
        within that — it keeps the period steady and the latency small. Locks only to
        a stream at our own rate.
        """
        sample = telemetry.sample
        if sample is None or sample.seq == self._phased_seq or not self.locked(telemetry):
            return 0.0
        self._phased_seq = sample.seq
        target = sample.arrived + PHASE_LEAD_S
        error = math.remainder(next_tick - target, self.step_s)  # in (-h/2, h/2]
        return float(np.clip(-PHASE_GAIN * error, -PHASE_SLEW_S, PHASE_SLEW_S))
