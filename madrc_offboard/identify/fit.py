"""Fit the vehicle's model (Section 2) to recorded flights, in continuous time.

What is fitted, and from what (all times are the vehicle's, time_boot_ms):

- **Attitude loop (Eq. 6)**, roll and pitch apart: η(t) = 1/(Ts+1)·e^(−τs) η*(t) + bias.
  η* is the command of each control tick (control.csv, held from the vehicle time
  of the sample the tick answered until the next tick's), η the autopilot's
  ATTITUDE (flight.tlog). The lag is solved exactly between the command's steps
  (``lag_delay_response``), so T and τ are continuous parameters, not tick counts.
  N_L = round(τ/h) then follows from the fitted τ (Eq. 7).
- **Translation (Eq. 2 with a linear drag and the zero-drift of Section 5.1)**:
  v̇ = g·e_D − s(t − τ_U)·R(ψ, θ+δθ, φ+δφ)·e_z − d·v, with s = c·f(thrust): f the
  configured map's U1/m (Eq. 32, or the autopilot's linear thrust) and c its scale κ.
  Fitted as the velocity change over 0.1 s intervals, so that no velocity is
  differentiated: the thrust delay τ_U (→ N_U), the scale c (→ hover thrust, and
  the effective mass m/κ), the drag d and the zero-drift (δφ, δθ).
- **Noise**: the position noise is the part of LOCAL_POSITION_NED's second
  differences over 20–200 ms that the fitted Eq. 2 does not explain
  (``position_noise_m``); the attitude noise is the input noise of the fitted attitude
  loop that explains its residual.

Each value comes with a 1-σ confidence from the least-squares Jacobian, σ²·(JᵀJ)⁻¹.
Residuals of neighbouring samples are correlated, so these are lower bounds.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy import optimize

from ..control.thrust_map import ThrustModel
from ..flight_report import read_control
from ..mavlink import mavutil  # MAVLink 2 before pymavlink parses anything

FLYING_PHASE = "flying"
WARM_UP_S = 1.0  # of each flying stretch: the fit's initial state is a guess
MIN_HEIGHT_M = 0.3  # ground effect and the take-off's contact stay out of the thrust fit
INTERVAL_S = 0.1  # the translation fit's velocity-change intervals
GRID_S = 0.005  # the translation fit's integration step
NOISE_SPANS = (1, 5, 10)  # ± samples of the position noise's second differences
DELAY_GRID_S = np.arange(0.0, 0.45, 0.01)  # the attitude delay's coarse search


class IdentifyError(ValueError):
    """A flight that cannot be fitted, with what is missing."""


@dataclass(frozen=True)
class FlightRecord:
    """One flight, as the fit needs it. Times in s of vehicle time, angles in rad,
    NED metres. ``flying`` holds the (start, end) vehicle times of the stretches the
    service flew in its ``flying`` phase."""

    name: str
    command_time_s: np.ndarray  # (K,)
    command_rad: np.ndarray  # (K, 3) roll, pitch, yaw
    command_thrust: np.ndarray  # (K,) MAVLink thrust
    attitude_time_s: np.ndarray  # (J,)
    attitude_rad: np.ndarray  # (J, 3)
    position_time_s: np.ndarray  # (P,)
    position_ned_m: np.ndarray  # (P, 3)
    velocity_ned_m_s: np.ndarray  # (P, 3)
    flying: tuple[tuple[float, float], ...]
    ground_down_m: float

    @property
    def flying_s(self) -> float:
        return float(sum(end - start for start, end in self.flying))


def _stretches(times: np.ndarray, inside: np.ndarray) -> tuple[tuple[float, float], ...]:
    edges = np.flatnonzero(np.diff(np.concatenate([[0], inside.astype(int), [0]])))
    return tuple(
        (float(times[a]), float(times[b - 1])) for a, b in zip(edges[::2], edges[1::2], strict=True)
    )


def load_flight(directory: Path, our_system_id: int = 255) -> FlightRecord:
    """A flight's log directory (DESIGN.md: control.csv and flight.tlog) as a record."""
    directory = Path(directory)
    control_path, tlog_path = directory / "control.csv", directory / "flight.tlog"
    for path in (control_path, tlog_path):
        if not path.is_file():
            raise IdentifyError(f"{directory}: no {path.name} (not a flight log directory)")
    rows = [
        r for r in read_control(control_path) if r.get("vehicle_time_s") and r.get("cmd_thrust")
    ]
    if not rows:
        raise IdentifyError(
            f"{control_path}: no tick with a command and a vehicle time{_ending(directory)}"
        )
    time_s = np.array([float(r["vehicle_time_s"]) for r in rows])
    keep = np.concatenate([[True], np.diff(time_s) > 0.0])  # ticks without a fresh sample
    rows = [r for r, k in zip(rows, keep, strict=True) if k]
    time_s = time_s[keep]
    command = np.array(
        [
            [float(r["cmd_roll_rad"]), float(r["cmd_pitch_rad"]), float(r["cmd_yaw_rad"])]
            for r in rows
        ]
    )
    thrust = np.array([float(r["cmd_thrust"]) for r in rows])
    flying = np.array([r["phase"] == FLYING_PHASE for r in rows])

    attitude_by_source: dict[tuple[int, int], list[tuple[float, ...]]] = {}
    position_by_source: dict[tuple[int, int], list[tuple[float, ...]]] = {}
    log = mavutil.mavlink_connection(str(tlog_path), dialect="common")
    try:
        while (message := log.recv_match(type=["ATTITUDE", "LOCAL_POSITION_NED"])) is not None:
            source = (message.get_srcSystem(), message.get_srcComponent())
            if source[0] == our_system_id:
                continue
            seconds = message.time_boot_ms / 1000.0
            if message.get_type() == "ATTITUDE":
                row = (seconds, message.roll, message.pitch, message.yaw)
                attitude_by_source.setdefault(source, []).append(row)
            else:
                row = (seconds, message.x, message.y, message.z, message.vx, message.vy, message.vz)
                position_by_source.setdefault(source, []).append(row)
    finally:
        log.close()
    # the vehicle is the source of most positions; another system's or component's
    # messages on the same link (a second vehicle, a companion) are not mixed in
    vehicle = max(position_by_source, key=lambda k: len(position_by_source[k]), default=None)
    attitude = attitude_by_source.get(vehicle, [])
    position = position_by_source.get(vehicle, [])
    if len(attitude) < 50 or len(position) < 50:
        raise IdentifyError(
            f"{tlog_path}: {len(attitude)} ATTITUDE and {len(position)} LOCAL_POSITION_NED "
            "messages: too few to fit"
        )
    att = _unique_sorted(np.array(attitude))
    pos = _unique_sorted(np.array(position))
    if not flying.any():
        raise IdentifyError(
            f"{control_path}: the vehicle never flew (no '{FLYING_PHASE}' tick){_ending(directory)}"
        )
    first_flying = time_s[np.argmax(flying)]
    before = pos[:, 0] <= first_flying
    ground = float(pos[before, 3][: max(1, before.sum() // 4)].mean()) if before.any() else 0.0
    return FlightRecord(
        name=directory.name,
        command_time_s=time_s,
        command_rad=command,
        command_thrust=thrust,
        attitude_time_s=att[:, 0],
        attitude_rad=att[:, 1:4],
        position_time_s=pos[:, 0],
        position_ned_m=pos[:, 1:4],
        velocity_ned_m_s=pos[:, 4:7],
        flying=_stretches(time_s, flying),
        ground_down_m=ground,
    )


def _ending(directory: Path) -> str:
    """How the flight ended, from its meta.json, for an error about its logs."""
    try:
        meta = json.loads((directory / "meta.json").read_text())
    except (OSError, ValueError):
        return ""
    if not isinstance(meta, dict) or "ending" not in meta:
        return ""
    return f" (the flight ended {meta['ending']}: {meta.get('reason', '')})"


def _unique_sorted(rows: np.ndarray) -> np.ndarray:
    rows = rows[np.argsort(rows[:, 0], kind="stable")]
    return rows[np.concatenate([[True], np.diff(rows[:, 0]) > 0.0])]


@dataclass(frozen=True)
class Estimate:
    value: float
    std: float  # 1-σ

    def __format__(self, spec: str) -> str:
        return f"{format(self.value, spec)} ± {format(self.std, spec)}"


def lag_delay_response(
    command_time_s: np.ndarray,
    command: np.ndarray,
    time_constant_s: float,
    delay_s: float,
    initial: float,
    query_time_s: np.ndarray,
) -> np.ndarray:
    """Eq. 6 solved exactly: the output at ``query_time_s`` of 1/(Ts+1)·e^(−τs) driven by
    ``command`` held from each ``command_time_s`` to the next (zero-order hold), from
    ``initial`` at the first command's arrival. Before it, the output is ``initial``."""
    breaks = command_time_s + delay_s
    decay = np.exp(-np.diff(breaks) / time_constant_s)
    state = np.empty(len(command))
    state[0] = initial
    y = initial
    for k in range(len(decay)):  # a time-varying recursion: the ticks are not uniform
        u = command[k]
        y = u + (y - u) * decay[k]
        state[k + 1] = y
    index = np.searchsorted(breaks, query_time_s, side="right") - 1
    before = index < 0
    index = np.maximum(index, 0)
    held = command[index]
    out = held + (state[index] - held) * np.exp(-(query_time_s - breaks[index]) / time_constant_s)
    return np.where(before, initial, out)


def _covariance(result: optimize.OptimizeResult) -> np.ndarray:
    residual, jac = result.fun, result.jac
    dof = max(1, residual.size - jac.shape[1])
    sigma2 = float(residual @ residual) / dof
    try:
        return np.linalg.inv(jac.T @ jac) * sigma2
    except np.linalg.LinAlgError:
        return np.full((jac.shape[1], jac.shape[1]), np.inf)


def _in_flight(record: FlightRecord, times: np.ndarray, warm_up_s: float) -> np.ndarray:
    mask = np.zeros(times.shape, dtype=bool)
    for start, end in record.flying:
        mask |= (times >= start + warm_up_s) & (times <= end)
    return mask


@dataclass(frozen=True)
class AttitudeFit:
    """Eq. 6 fitted to one axis (0 roll, 1 pitch) of every flight."""

    axis: int
    time_constant_s: Estimate
    delay_s: Estimate
    bias_rad: Estimate
    residual_rms_rad: float
    samples: int
    # for the plots: every flight's measured and modelled attitude, and their times
    time_s: tuple[np.ndarray, ...]
    measured_rad: tuple[np.ndarray, ...]
    model_rad: tuple[np.ndarray, ...]


def fit_attitude(records: list[FlightRecord], axis: int) -> AttitudeFit:
    """Eq. 6's T and τ for roll (axis 0) or pitch (1): output error, every flight at once."""
    pieces = []
    for r in records:
        keep = _in_flight(r, r.attitude_time_s, WARM_UP_S)
        keep &= r.attitude_time_s >= r.command_time_s[0]
        initial = float(np.interp(r.command_time_s[0], r.attitude_time_s, r.attitude_rad[:, axis]))
        pieces.append((r, keep, initial))
    samples = sum(int(k.sum()) for _, k, _ in pieces)
    if samples < 100:
        raise IdentifyError(f"{samples} attitude samples in flight: too few to fit Eq. 6")

    def model(params: np.ndarray) -> list[np.ndarray]:
        time_constant, delay, bias = params
        return [
            lag_delay_response(
                r.command_time_s,
                r.command_rad[:, axis],
                time_constant,
                delay,
                initial,
                r.attitude_time_s[keep],
            )
            + bias
            for r, keep, initial in pieces
        ]

    def residual(params: np.ndarray) -> np.ndarray:
        return np.concatenate(
            [
                m - r.attitude_rad[keep, axis]
                for m, (r, keep, _) in zip(model(params), pieces, strict=True)
            ]
        )

    # Eq. 6's output error has local minima a period of the loop's motion apart in τ:
    # start from the best delay of a coarse search.
    coarse = [float(np.sum(residual(np.array([0.1, d, 0.0])) ** 2)) for d in DELAY_GRID_S]
    start = np.array([0.1, DELAY_GRID_S[int(np.argmin(coarse))], 0.0])
    result = optimize.least_squares(
        residual,
        start,
        bounds=([0.005, 0.0, -0.5], [1.0, 0.6, 0.5]),
        x_scale=[0.05, 0.05, 0.01],
        diff_step=1e-4,
    )
    std = np.sqrt(np.diag(_covariance(result)))
    fitted = model(result.x)
    return AttitudeFit(
        axis=axis,
        time_constant_s=Estimate(float(result.x[0]), float(std[0])),
        delay_s=Estimate(float(result.x[1]), float(std[1])),
        bias_rad=Estimate(float(result.x[2]), float(std[2])),
        residual_rms_rad=float(np.sqrt(np.mean(result.fun**2))),
        samples=samples,
        time_s=tuple(r.attitude_time_s[keep] for r, keep, _ in pieces),
        measured_rad=tuple(r.attitude_rad[keep, axis] for r, keep, _ in pieces),
        model_rad=tuple(fitted),
    )


@dataclass(frozen=True)
class TranslationFit:
    """Eq. 2 (with drag and zero-drift) fitted to the velocity of every flight."""

    thrust_delay_s: Estimate
    thrust_scale: Estimate  # c: the vehicle's U1/m over the configured map's
    drag_per_s: Estimate
    zero_drift_rad: tuple[Estimate, Estimate]  # (roll, pitch)
    residual_rms_m_s: tuple[float, float, float]  # per NED axis, of 0.1 s velocity changes
    intervals: int
    # for the plots: the measured and modelled velocity change of every interval
    time_s: np.ndarray
    measured_m_s: np.ndarray  # (intervals, 3)
    model_m_s: np.ndarray


@dataclass(frozen=True)
class _Grid:
    """One flight's translation data on a uniform grid, and its fit intervals."""

    time_s: np.ndarray
    velocity: np.ndarray  # (G, 3)
    attitude: np.ndarray  # (G, 3)
    command_time_s: np.ndarray
    command_cumulative: np.ndarray  # ∫ f(thrust) dt at each command time (ZOH)
    command_specific: np.ndarray  # f(thrust) of each command, m/s²
    starts: np.ndarray  # grid index of each interval's start
    stops: np.ndarray


def _translation_grid(record: FlightRecord, specific_of_thrust) -> _Grid | None:
    lo = max(record.command_time_s[0] + 0.5, record.position_time_s[0])
    hi = min(record.command_time_s[-1], record.position_time_s[-1])
    if hi - lo < 2.0:
        return None
    grid = np.arange(lo, hi, GRID_S)
    velocity = np.stack(
        [np.interp(grid, record.position_time_s, record.velocity_ned_m_s[:, i]) for i in range(3)],
        axis=1,
    )
    yaw = np.unwrap(record.attitude_rad[:, 2])
    attitude = np.stack(
        [
            np.interp(grid, record.attitude_time_s, record.attitude_rad[:, 0]),
            np.interp(grid, record.attitude_time_s, record.attitude_rad[:, 1]),
            np.interp(grid, record.attitude_time_s, yaw),
        ],
        axis=1,
    )
    height = record.ground_down_m - np.interp(
        grid, record.position_time_s, record.position_ned_m[:, 2]
    )
    usable = _in_flight(record, grid, WARM_UP_S) & (height > MIN_HEIGHT_M)
    per_interval = round(INTERVAL_S / GRID_S)
    starts, stops = [], []
    index = 0
    while index + per_interval < len(grid):
        if usable[index : index + per_interval + 1].all():
            starts.append(index)
            stops.append(index + per_interval)
        index += per_interval
    if not starts:
        return None
    specific = specific_of_thrust(record.command_thrust)
    cumulative = np.concatenate([[0.0], np.cumsum(specific[:-1] * np.diff(record.command_time_s))])
    return _Grid(
        grid,
        velocity,
        attitude,
        record.command_time_s,
        cumulative,
        specific,
        np.array(starts),
        np.array(stops),
    )


def _held_integral(g: _Grid, times: np.ndarray) -> np.ndarray:
    """∫ f(thrust(t)) dt from the first command to ``times`` (the ZOH'd commands): piecewise
    linear in time, so the delay enters smoothly."""
    index = np.clip(np.searchsorted(g.command_time_s, times, side="right") - 1, 0, None)
    return g.command_cumulative[index] + g.command_specific[index] * (
        times - g.command_time_s[index]
    )


def _thrust_axis(attitude: np.ndarray, drift_roll: float, drift_pitch: float) -> np.ndarray:
    """R(ψ)·R(θ+δθ)·R(φ+δφ)·e_z in NED (ZYX): the body z axis; thrust acts along −it."""
    roll = attitude[:, 0] + drift_roll
    pitch = attitude[:, 1] + drift_pitch
    yaw = attitude[:, 2]
    cr, sr, cp, sp, cy, sy = (np.cos(roll), np.sin(roll), np.cos(pitch), np.sin(pitch),
                              np.cos(yaw), np.sin(yaw))  # fmt: skip
    return np.stack([cy * sp * cr + sy * sr, sy * sp * cr - cy * sr, cp * cr], axis=1)


def _model_acceleration(g: _Grid, params: np.ndarray, gravity: np.ndarray) -> np.ndarray:
    """Eq. 2's acceleration (NED m/s²) over each grid step at (τ_U, c, d, δφ, δθ)."""
    delay, scale, drag, drift_roll, drift_pitch = params
    # the mean of the delayed thrust over each grid step, from its exact integral
    held = _held_integral(g, g.time_s - delay)
    specific = scale * np.diff(held) / GRID_S
    axis = _thrust_axis(g.attitude[:-1] + 0.5 * np.diff(g.attitude, axis=0),
                        drift_roll, drift_pitch)  # fmt: skip
    mid_velocity = 0.5 * (g.velocity[1:] + g.velocity[:-1])
    return gravity - specific[:, None] * axis - drag * mid_velocity


def fit_translation(
    records: list[FlightRecord], thrust_model: ThrustModel, gravity_m_s2: float
) -> TranslationFit:
    """τ_U, c, d and (δφ, δθ) of v̇ = g·e_D − c·f(thrust(t − τ_U))·R·e_z − d·v."""
    grids = [g for r in records if (g := _translation_grid(r, thrust_model.specific_thrust))]
    if not grids:
        raise IdentifyError("no stretch of steady flight above 0.3 m: cannot fit the thrust")
    gravity = np.array([0.0, 0.0, gravity_m_s2])

    def model(params: np.ndarray) -> list[np.ndarray]:
        out = []
        for g in grids:
            accel = _model_acceleration(g, params, gravity)
            cumulative = np.concatenate([np.zeros((1, 3)), np.cumsum(accel * GRID_S, axis=0)])
            out.append(cumulative[g.stops] - cumulative[g.starts])
        return out

    measured = [g.velocity[g.stops] - g.velocity[g.starts] for g in grids]

    def residual(params: np.ndarray) -> np.ndarray:
        return np.concatenate(
            [(m - v).ravel() for m, v in zip(model(params), measured, strict=True)]
        )

    coarse = [
        float(np.sum(residual(np.array([d, 1.0, 0.1, 0.0, 0.0])) ** 2))
        for d in np.arange(0.0, 0.2, 0.01)
    ]
    start = np.array([0.01 * int(np.argmin(coarse)), 1.0, 0.1, 0.0, 0.0])
    result = optimize.least_squares(
        residual,
        start,
        bounds=([0.0, 0.3, 0.0, -0.3, -0.3], [0.4, 3.0, 5.0, 0.3, 0.3]),
        x_scale=[0.02, 0.05, 0.1, 0.01, 0.01],
        diff_step=1e-4,
    )
    std = np.sqrt(np.diag(_covariance(result)))
    fitted = np.concatenate(model(result.x))
    observed = np.concatenate(measured)
    return TranslationFit(
        thrust_delay_s=Estimate(float(result.x[0]), float(std[0])),
        thrust_scale=Estimate(float(result.x[1]), float(std[1])),
        drag_per_s=Estimate(float(result.x[2]), float(std[2])),
        zero_drift_rad=(
            Estimate(float(result.x[3]), float(std[3])),
            Estimate(float(result.x[4]), float(std[4])),
        ),
        residual_rms_m_s=tuple(
            float(x) for x in np.sqrt(np.mean((fitted - observed) ** 2, axis=0))
        ),
        intervals=len(observed),
        time_s=np.concatenate([g.time_s[g.starts] for g in grids]),
        measured_m_s=observed,
        model_m_s=fitted,
    )


def position_noise_m(
    records: list[FlightRecord],
    thrust_model: ThrustModel,
    translation: TranslationFit,
    gravity_m_s2: float,
) -> float:
    """The white position noise (std, m per sample) that explains what the fitted model
    (Eq. 2) does not, in the band the observer listens to.

    For each sample, the second difference of the position over ±k samples less the
    model's double integral of the acceleration over the same span (exact for any
    motion the model explains) is noise: σ²·1.5 for white noise of std σ, whatever k.
    Taken at k = 1, 5 and 10 samples (20–200 ms at 50 Hz: the ESO's poles are 8–20 rad/s)
    and the largest kept. On the emulator (white, ±5 mm uniform: 2.9 mm) it reads
    2.8–3.0 mm at every k; on PX4's SIH, whose estimator wanders, 0.24 mm at 20 ms but
    4.4 mm at 200 ms — the one-sample figure alone let tune raise the observer's gains
    until PX4's own estimate made the tilt oscillate (the guard landed it); ArduPilot's
    SITL 0.07–0.28 mm."""
    params = np.array(
        [
            translation.thrust_delay_s.value,
            translation.thrust_scale.value,
            translation.drag_per_s.value,
            translation.zero_drift_rad[0].value,
            translation.zero_drift_rad[1].value,
        ]
    )
    gravity = np.array([0.0, 0.0, gravity_m_s2])
    worst = 0.0
    for k in NOISE_SPANS:
        residuals = []
        for r in records:
            g = _translation_grid(r, thrust_model.specific_thrust)
            if g is None:
                continue
            accel = _model_acceleration(g, params, gravity)
            # ∫∫a on the grid: exact for a piecewise-constant a, then interpolated
            velocity = np.concatenate([np.zeros((1, 3)), np.cumsum(accel * GRID_S, axis=0)])
            steps = 0.5 * (velocity[1:] + velocity[:-1]) * GRID_S
            double = np.concatenate([np.zeros((1, 3)), np.cumsum(steps, axis=0)])
            t, p = r.position_time_s, r.position_ned_m
            centre = np.arange(k, len(t) - k)
            inside = _in_flight(r, t, WARM_UP_S)
            centre = centre[
                inside[centre - k]
                & inside[centre + k]
                & (t[centre - k] >= g.time_s[0])
                & (t[centre + k] <= g.time_s[-1])
            ]
            if centre.size < 20:
                continue
            before, after = centre - k, centre + k
            w_before = (t[after] - t[centre]) / (t[after] - t[before])
            w_after = (t[centre] - t[before]) / (t[after] - t[before])

            def combination(
                values: np.ndarray, b=before, c=centre, a=after, wb=w_before, wa=w_after
            ):
                return wa[:, None] * values[a] - values[c] + wb[:, None] * values[b]

            modelled = np.stack(
                [np.interp(t, g.time_s, double[:, axis]) for axis in range(3)], axis=1
            )
            residuals.append(combination(p) - combination(modelled))
        if residuals:
            worst = max(worst, float(np.std(np.concatenate(residuals)) / math.sqrt(1.5)))
    if worst == 0.0:
        raise IdentifyError("too few position samples in flight to measure their noise")
    return worst


def attitude_noise_rad(fit: AttitudeFit, step_s: float) -> float:
    """Std of a white input noise, one sample per control period, that passed through
    the fitted lag gives the attitude residual: Var y = σ²·(1 − a)/(1 + a), a = e^(−h/T)."""
    decay = math.exp(-step_s / fit.time_constant_s.value)
    return fit.residual_rms_rad * math.sqrt((1.0 + decay) / (1.0 - decay))


@dataclass(frozen=True)
class Identification:
    """Everything identified from the flights, in the units of the configuration."""

    flights: tuple[str, ...]
    flying_s: float
    roll: AttitudeFit
    pitch: AttitudeFit
    translation: TranslationFit
    position_noise_m: float
    attitude_noise_rad: float
    hover_thrust: Estimate
    thrust_map: str  # the configured map the scale refers to (eq32 | linear)

    @property
    def time_constant_s(self) -> Estimate:
        return _combined(self.roll.time_constant_s, self.pitch.time_constant_s)

    @property
    def delay_s(self) -> Estimate:
        return _combined(self.roll.delay_s, self.pitch.delay_s)


def _combined(a: Estimate, b: Estimate) -> Estimate:
    """The configuration has one T and one τ for both axes: their mean, with a spread
    that covers either axis."""
    mean = 0.5 * (a.value + b.value)
    return Estimate(mean, max(math.hypot(a.std, b.std) / 2.0, abs(a.value - b.value) / 2.0))


def identify(
    records: list[FlightRecord], thrust_model: ThrustModel, gravity_m_s2: float, step_s: float
) -> Identification:
    """Fit every part of the model to the flights (pure: records in, estimates out)."""
    if not records:
        raise IdentifyError("no flight to identify from")
    roll, pitch = fit_attitude(records, 0), fit_attitude(records, 1)
    translation = fit_translation(records, thrust_model, gravity_m_s2)
    scale = translation.thrust_scale
    hover = float(thrust_model.hover_thrust(scale.value))
    # the hover thrust's 1-σ from the scale's, by the map's slope there
    slope = float(
        (thrust_model.hover_thrust(scale.value + 1e-4) - thrust_model.hover_thrust(scale.value))
        / 1e-4
    )
    return Identification(
        flights=tuple(r.name for r in records),
        flying_s=sum(r.flying_s for r in records),
        roll=roll,
        pitch=pitch,
        translation=translation,
        position_noise_m=position_noise_m(records, thrust_model, translation, gravity_m_s2),
        attitude_noise_rad=0.5
        * (attitude_noise_rad(roll, step_s) + attitude_noise_rad(pitch, step_s)),
        hover_thrust=Estimate(hover, abs(slope) * scale.std),
        thrust_map="linear" if thrust_model.linear_hover_thrust is not None else "eq32",
    )


def identify_flights(log_dirs: list[Path], config) -> Identification:
    """``identify`` on flight log directories, with the thrust map and system id of
    ``config`` (a ``madrc_offboard.config.Config``)."""
    from ..config import thrust_curve  # the configuration edge; the fit itself is pure

    v = config.vehicle
    linear = v.hover_thrust if v.thrust_map == "linear" else None
    thrust_model = ThrustModel(v.mass_kg, v.gravity_m_s2, thrust_curve(config), linear)
    records = [load_flight(Path(d), config.service.system_id) for d in log_dirs]
    return identify(records, thrust_model, v.gravity_m_s2, 1.0 / config.controller.rate_hz)
