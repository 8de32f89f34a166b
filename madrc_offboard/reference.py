"""Reference shaping for flights: every raw reference goes through the TD (Eqs. 25–26).

Straight pieces — ramps, steps, waypoint legs, the take-off climb, the landing
descent, a brake — are shaped *along their path*: the TD runs on the distance
travelled along the line, and the shaped point is start + s*·û. Shaping each axis
on its own would bend a diagonal, because each axis would finish when its own
distance allows. The TD's bound along the line is the largest r0 whose
components respect every axis's r0 (Remark 2 per axis). Curves — a sine, a
sampled file — are shaped axis by axis.

Every piece begins and ends at rest (fhan arrives exactly), so pieces join
without jumps; ``stop()`` brakes time-optimally along the current velocity and
holds there. Pure: no clock; ``step()`` advances one control period.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from .control.tracking_differentiator import td_step
from .mission import FileReference, Hold, Ramp, Segment, Sine, Step, Waypoints

ARRIVED = 1e-6


@dataclass(frozen=True)
class Shaped:
    """The reference of one tick: position (m), velocity (m/s), acceleration (m/s²), NED;
    heading (rad)."""

    position_ned_m: np.ndarray
    velocity_ned_m_s: np.ndarray
    accel_ned_m_s2: np.ndarray
    yaw_rad: float


class _Line:
    def __init__(self, start, end, speed_m_s: float, r0_axes: np.ndarray, initial_speed=0.0):
        self.start = np.asarray(start, dtype=float)
        delta = np.asarray(end, dtype=float) - self.start
        self.length = float(np.linalg.norm(delta))
        self.unit = delta / self.length if self.length > 0 else np.zeros(3)
        self.speed = speed_m_s
        horizontal, vertical = math.hypot(self.unit[0], self.unit[1]), abs(self.unit[2])
        bounds = [
            r0_axes[0] / horizontal if horizontal > 1e-9 else math.inf,
            r0_axes[2] / vertical if vertical > 1e-9 else math.inf,
        ]
        self.r0 = min(bounds) if self.length > 0 else float(r0_axes[0])
        self.s = 0.0
        self.rate = float(initial_speed)
        self.t = 0.0

    def step(self, h: float):
        self.t += h
        raw = self.length if math.isinf(self.speed) else min(self.speed * self.t, self.length)
        self.raw_point = self.start + raw * self.unit
        s, rate, accel = td_step(self.s, self.rate, raw, self.r0, h)
        self.s, self.rate = float(s), float(rate)
        done = (
            raw >= self.length and abs(self.s - self.length) < ARRIVED and abs(self.rate) < ARRIVED
        )
        return (
            self.start + self.s * self.unit,
            self.rate * self.unit,
            float(accel) * self.unit,
            done,
        )


class _Curve:
    def __init__(self, raw, duration_s: float, position, velocity, r0_axes: np.ndarray):
        self.raw = raw
        self.duration = duration_s
        self.position = np.asarray(position, dtype=float).copy()
        self.velocity = np.asarray(velocity, dtype=float).copy()
        self.r0 = r0_axes
        self.t = 0.0

    def step(self, h: float):
        self.t += h
        target = self.raw(min(self.t, self.duration))
        self.raw_point = target
        self.position, self.velocity, accel = td_step(
            self.position, self.velocity, target, self.r0, h
        )
        done = (
            self.t >= self.duration
            and np.all(np.abs(self.position - target) < ARRIVED)
            and np.all(np.abs(self.velocity) < ARRIVED)
        )
        return self.position, self.velocity, accel, done


class _Dwell:
    def __init__(self, position, duration_s: float):
        self.position = np.asarray(position, dtype=float).copy()
        self.raw_point = self.position
        self.duration = duration_s
        self.t = 0.0

    def step(self, h: float):
        self.t += h
        return self.position, np.zeros(3), np.zeros(3), self.t >= self.duration - 1e-9


def _sine(start: np.ndarray, segment: Sine):
    def raw(t: float) -> np.ndarray:
        point = start.copy()
        point[segment.axis] += segment.amplitude_m * math.sin(segment.omega_rad_s * t)
        return point

    return raw


def _sampled(segment: FileReference):
    times = np.asarray(segment.times_s)
    points = np.asarray(segment.points_ned_m)

    def raw(t: float) -> np.ndarray:
        return np.array([np.interp(t, times, points[:, i]) for i in range(3)])

    return raw


class Shaper:
    """The reference generator of one vehicle."""

    def __init__(
        self,
        position_ned_m,
        yaw_rad: float,
        r0_horizontal_m_s2: float,
        r0_vertical_m_s2: float,
        step_s: float,
        yaw_rate_rad_s: float,
    ) -> None:
        self.r0 = np.array([r0_horizontal_m_s2, r0_horizontal_m_s2, r0_vertical_m_s2])
        self.step_s = step_s
        self.yaw_rate = yaw_rate_rad_s
        self.position = np.asarray(position_ned_m, dtype=float).copy()
        self.velocity = np.zeros(3)
        self.accel = np.zeros(3)
        self.yaw = yaw_rad
        self.yaw_target = yaw_rad
        self._queue: deque = deque()
        self._piece = None
        self.raw_target = self.position.copy()  # the raw reference of the last step, for logs

    @property
    def idle(self) -> bool:
        """Nothing left to fly: holding still at the end of the last piece."""
        return self._piece is None and not self._queue

    def fly(self, segments: tuple[Segment, ...]) -> None:
        self._queue.extend(segments)

    def line_to(self, point_ned_m, speed_m_s: float) -> None:
        self._queue.append(("line", np.asarray(point_ned_m, dtype=float), speed_m_s))

    def descend_to(self, down_m: float, speed_m_s: float) -> None:
        """Straight down (or up) to ``down_m`` from wherever the queue has brought it."""
        self._queue.append(("vertical", down_m, speed_m_s))

    def stop(self) -> None:
        """Forget the rest; brake time-optimally along the current velocity and hold."""
        self._queue.clear()
        self._brake()

    def _brake(self) -> None:
        """The current piece becomes a time-optimal brake along the current velocity."""
        speed = float(np.linalg.norm(self.velocity))
        if speed < ARRIVED:
            self._piece = None
            self.velocity = np.zeros(3)
            self.accel = np.zeros(3)
            return
        unit = self.velocity / speed
        probe = _Line(self.position, self.position + unit, math.inf, self.r0)
        # fhan's discrete braking (Eq. 25: x1 advances on the old x2) covers half a step
        # more than the continuous v²/(2·r0); aiming short would make it back up.
        distance = speed * speed / (2.0 * probe.r0) + 0.5 * self.step_s * speed
        self._piece = _Line(
            self.position, self.position + distance * unit, math.inf, self.r0, initial_speed=speed
        )

    def held(self) -> Shaped:
        """The reference frozen where it is, at rest, without advancing the flight plan:
        while the position is stale nothing may move on, or it arrives as a jump."""
        return Shaped(self.position.copy(), np.zeros(3), np.zeros(3), self.yaw)

    def resume_from(self, position_ned_m, velocity_ned_m_s) -> None:
        """After a hold: the reference restarts where the vehicle is, moving as it moves,
        brakes time-optimally (as ``stop``), and goes on with the flight plan from there,
        shaped like any piece — no step in position or velocity for the controller.

        A line (a ramp, a leg, the climb, the descent, a brake) is flown again to its
        end; a dwell first returns to its point, then dwells what was left of it; a
        curve's shaping state starts here and catches up with its raw reference; with
        nothing in flight, the reference returns to the point it held.
        """
        piece, here = self._piece, np.asarray(position_ned_m, dtype=float).copy()
        velocity = np.asarray(velocity_ned_m_s, dtype=float)
        self._piece = None
        if isinstance(piece, _Line):
            self._queue.appendleft(("line", piece.start + piece.length * piece.unit, piece.speed))
        elif isinstance(piece, _Dwell):
            self._queue.appendleft(("dwell", piece.position, piece.duration - piece.t))
            self._queue.appendleft(("line", piece.position, math.inf))
        elif isinstance(piece, _Curve):
            piece.position, piece.velocity = here.copy(), velocity.copy()
            self.position, self.velocity, self.accel = here, velocity.copy(), np.zeros(3)
            self._piece = piece
            return
        elif not self._queue:
            self._queue.append(("line", self.position.copy(), math.inf))
        self.position, self.velocity, self.accel = here, velocity.copy(), np.zeros(3)
        self._brake()

    def _begin(self, item):
        if isinstance(item, tuple):  # (kind, where, speed in m/s or a dwell's length in s)
            kind, target, value = item
            if kind == "dwell":
                return _Dwell(target, value)
            if kind == "vertical":
                point = self.position.copy()
                point[2] = target
                return _Line(self.position, point, value, self.r0)
            return _Line(self.position, target, value, self.r0)
        if item.yaw_deg is not None:
            self.yaw_target = math.radians(item.yaw_deg)
        if isinstance(item, Hold):
            return _Dwell(self.position, item.duration_s)
        if isinstance(item, Ramp):
            return _Line(self.position, item.to_ned_m, item.speed_m_s, self.r0)
        if isinstance(item, Step):
            return _Line(self.position, item.to_ned_m, math.inf, self.r0)
        if isinstance(item, Waypoints):
            legs = [("line", np.asarray(p, dtype=float), item.speed_m_s) for p in item.points_ned_m]
            self._queue.extendleft(reversed(legs[1:]))
            return _Line(self.position, legs[0][1], item.speed_m_s, self.r0)
        if isinstance(item, Sine):
            return _Curve(
                _sine(self.position.copy(), item),
                item.duration_s,
                self.position,
                self.velocity,
                self.r0,
            )
        if isinstance(item, FileReference):
            return _Curve(_sampled(item), item.times_s[-1], self.position, self.velocity, self.r0)
        raise TypeError(f"not a segment: {item!r}")

    def step(self) -> Shaped:
        h = self.step_s
        if self._piece is None and self._queue:
            self._piece = self._begin(self._queue.popleft())
        accel_now = np.zeros(3)
        if self._piece is not None:
            position, velocity, accel, done = self._piece.step(h)
            self.raw_target = np.asarray(self._piece.raw_point, dtype=float).copy()
            self.position = np.asarray(position, dtype=float).copy()
            self.velocity = np.asarray(velocity, dtype=float).copy()
            self.accel = np.asarray(accel, dtype=float).copy()
            # the arriving step still decelerates (fst(k) brings x2 to 0): its
            # acceleration is fed forward too, or the vehicle overshoots by its lack
            accel_now = self.accel
            if done:
                self._piece = None
                self.velocity = np.zeros(3)
                self.accel = np.zeros(3)
        else:
            self.raw_target = self.position.copy()
        turn = math.remainder(self.yaw_target - self.yaw, math.tau)
        limit = self.yaw_rate * h
        self.yaw = math.remainder(self.yaw + max(-limit, min(limit, turn)), math.tau)
        return Shaped(self.position.copy(), self.velocity.copy(), accel_now.copy(), self.yaw)
