"""What the vehicle has told us: its messages in, a read-only picture out.

``Telemetry.on_message`` is the only writer; everything else — the supervisor,
the flight procedures, the dialects, ``status`` — reads. It keeps the autopilot's
HEARTBEAT, the last accepted LOCAL_POSITION_NED (a ``Sample``: a position that
is not finite, or further than the safety's speed bound allows from the last
one, is refused and counted), the ATTITUDE, the landed state, the health
(SYS_STATUS, ArduPilot's EKF_STATUS_REPORT), PARAM_VALUEs asked for, and the
rate the position stream really comes at (vehicles give what they give: PX4
streams LOCAL_POSITION_NED at ~30 Hz on its offboard link). It watches for a second
sender behind the vehicle's address (``impostor``): a frame out of its sender's
sequence series is not used; a position off the stream's own track is held back
until the next one shows what it was; once a mixture is proven, no position is used
until CLEAR_S without evidence has passed.

It knows nothing of flights: ``on_message`` returns what happened (``News``) and
the agent decides what it means.
"""

from __future__ import annotations

import math
import statistics
from dataclasses import dataclass
from enum import Enum

import numpy as np

from . import impostor
from .mavlink import mavlink

PLAUSIBLE_SLACK_M = 0.3  # besides max speed × time: noise and one-sample outliers
RATE_SMOOTHING = 0.1  # share of each new sample period in the measured stream period
RATE_FIRST = 5  # periods whose median is the stream's first measured period


class News(Enum):
    FIRST_HEARTBEAT = "first_heartbeat"
    POSITION = "position"
    POSITION_REFUSED = "position_refused"
    ATTITUDE = "attitude"
    TEXT = "text"
    IMPOSTOR = "impostor"  # a second sender is proven: ``Telemetry.impostor`` says why


@dataclass(frozen=True)
class Sample:
    position_ned_m: np.ndarray
    velocity_ned_m_s: np.ndarray
    boot_ms: int
    arrived: float
    seq: int


class Telemetry:
    def __init__(self, max_speed_m_s: float, step_s: float) -> None:
        self.max_speed_m_s = max_speed_m_s
        self.step_s = step_s
        self.heartbeat = None
        self.heartbeat_at = -math.inf
        self.sample: Sample | None = None
        self.attitude = np.zeros(3)
        self.attitude_boot_ms: int | None = None
        self.landed_state = mavlink.MAV_LANDED_STATE_UNDEFINED
        self.landed_state_heard = False
        self.sys_status = None  # the last SYS_STATUS
        self.ekf_flags: int | None = None  # ArduPilot's EKF_STATUS_REPORT.flags
        self.params: dict[str, tuple[float, float]] = {}  # name → (value, arrived)
        self.mean_stream_period_s: float | None = None  # smoothed over the stream
        self._first_periods: list[float] | None = []  # until it is known (``_measure_period``)
        self.samples_refused = 0
        self.last_refusal = ""
        self._seq = 0
        self._series: dict[tuple[int, int], impostor.SeriesWatch] = {}
        self._track = impostor.TrackWatch()
        self._evidence = impostor.Evidence()
        self.out_of_series = 0  # frames that fit no sequence series of their sender
        self.reused_seq = 0  # frames whose number was used already, with other contents
        self.position_outliers = 0  # held-back positions the next sample showed to be foreign

    @property
    def impostor(self) -> str | None:
        """Why the link is held to carry a second sender, or None."""
        return self._evidence.proven

    # --- in ------------------------------------------------------------------------------

    def on_message(self, message, arrived: float) -> News | None:
        key = (message.get_srcSystem(), message.get_srcComponent())
        series = self._series.get(key)
        if series is None:
            series = self._series[key] = impostor.SeriesWatch()
        seen, evident = series.observe(message.get_seq(), message.get_crc(), arrived)
        if self._evidence.proven is not None:
            self._evidence.clear_if_quiet(arrived)
        if seen is not impostor.Seen.IN_SERIES:
            if seen is impostor.Seen.FOREIGN:
                self.out_of_series += 1
            else:
                self.reused_seq += 1
            if evident and self._evidence.add("series", arrived):
                return News.IMPOSTOR
            return None  # not the vehicle's, as far as anyone can tell: not used
        kind = message.get_type()
        if kind == "HEARTBEAT":
            first = self.heartbeat is None
            self.heartbeat = message
            self.heartbeat_at = arrived
            return News.FIRST_HEARTBEAT if first else None
        if kind == "LOCAL_POSITION_NED":
            return self._on_position(message, arrived)
        if kind == "ATTITUDE":
            values = (message.roll, message.pitch, message.yaw)
            if not all(map(math.isfinite, values)):
                return None
            self.attitude = np.array(values)
            self.attitude_boot_ms = message.time_boot_ms
            return News.ATTITUDE
        if kind == "EXTENDED_SYS_STATE":
            self.landed_state = message.landed_state
            self.landed_state_heard = True
        elif kind == "SYS_STATUS":
            self.sys_status = message
        elif kind == "EKF_STATUS_REPORT":
            self.ekf_flags = message.flags
        elif kind == "STATUSTEXT":
            return News.TEXT
        elif kind == "PARAM_VALUE" and math.isfinite(message.param_value):
            self.params[message.param_id] = (float(message.param_value), arrived)
        return None

    def _on_position(self, message, arrived: float) -> News:
        x, y, z = message.x, message.y, message.z
        vx, vy, vz = message.vx, message.vy, message.vz
        if not all(map(math.isfinite, (x, y, z, vx, vy, vz))):  # scalar: every vehicle, 50 Hz
            return self._refuse("not finite")
        previous = self.sample
        if previous is not None:
            elapsed = max(arrived - previous.arrived, self.step_s)
            px, py, pz = previous.position_ned_m.tolist()
            jump = math.sqrt((x - px) ** 2 + (y - py) ** 2 + (z - pz) ** 2)
            limit = self.max_speed_m_s * elapsed + PLAUSIBLE_SLACK_M
            if jump > limit or math.sqrt(vx * vx + vy * vy + vz * vz) > self.max_speed_m_s:
                return self._refuse(f"jump of {jump:.2f} m in {elapsed:.3f} s")
        accept, evident = self._track.observe(
            impostor.TrackPoint((x, y, z), (vx, vy, vz), message.time_boot_ms, arrived)
        )
        if evident:
            self.position_outliers += 1
            if self._evidence.add("track", arrived):
                self._refuse(self._evidence.proven)
                return News.IMPOSTOR
        if self._evidence.proven is not None:
            return self._refuse(self._evidence.proven)
        if self._evidence.suspect(arrived):
            window_s = impostor.EVIDENCE_WINDOW_S
            return self._refuse(f"a sign of a second sender within the last {window_s:g} s")
        if not accept:
            off_m = self._track.threshold_m()
            return self._refuse(f"held back: more than {off_m:.2f} m off the stream's track")
        position = np.array((x, y, z), dtype=float)
        velocity = np.array((vx, vy, vz), dtype=float)
        self._seq += 1
        self.sample = Sample(position, velocity, message.time_boot_ms, arrived, self._seq)
        period = None if previous is None else (message.time_boot_ms - previous.boot_ms) / 1000.0
        if period is not None and 0.0 < period < 1.0:
            self._measure_period(period)
        return News.POSITION

    def _measure_period(self, period: float) -> None:
        """The stream's mean period, from the vehicle's stamps: first the median of the
        first RATE_FIRST periods (after a new rate is asked, the old rate's last ones come
        in among them: taken for the rate, the new one read as samples lost), then
        smoothed, a period past 1.5 means read as k periods with samples lost between."""
        if self._first_periods is not None:
            self._first_periods.append(period)
            if len(self._first_periods) >= RATE_FIRST:
                self.mean_stream_period_s = statistics.median(self._first_periods)
                self._first_periods = None
            return
        mean = self.mean_stream_period_s
        if period > 1.5 * mean:  # samples lost between: k periods
            period /= round(period / mean)
        self.mean_stream_period_s = mean + RATE_SMOOTHING * (period - mean)

    def _refuse(self, why: str) -> News:
        self.samples_refused += 1
        self.last_refusal = why
        return News.POSITION_REFUSED

    # --- out -----------------------------------------------------------------------------

    @property
    def armed(self) -> bool:
        hb = self.heartbeat
        return bool(hb and hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)

    @property
    def custom_mode(self) -> int | None:
        return None if self.heartbeat is None else self.heartbeat.custom_mode

    @property
    def system_status(self) -> int | None:
        return None if self.heartbeat is None else self.heartbeat.system_status

    def link_up(self, now: float, link_lost_s: float) -> bool:
        return now - self.heartbeat_at <= link_lost_s

    def measure_rate_afresh(self) -> None:
        """A new stream rate was asked: measured again from its first samples."""
        self.mean_stream_period_s = None
        self._first_periods = []

    @property
    def stream_hz(self) -> float | None:
        """The position stream's rate as the vehicle's own clock says it comes."""
        mean = self.mean_stream_period_s
        return None if mean is None else 1.0 / mean

    def prearm_healthy(self) -> bool | None:
        """SYS_STATUS's PREARM_CHECK health bit, or None when it does not report one."""
        status = self.sys_status
        bit = mavlink.MAV_SYS_STATUS_PREARM_CHECK
        if status is None or not status.onboard_control_sensors_present & bit:
            return None
        return bool(status.onboard_control_sensors_health & bit)
