"""The delayed quadrotor of Section 2, in NED/FRD, for N vehicles at once.

Pure: ``step(params, state, command, attitude_noise)`` returns the next state;
noise comes in as arrays (``draw_noise``), so a run is reproducible from its
seed and every controller in a study can be flown through the same noise.

Model, integrated at ``substeps`` per control period (default 10 → 500 Hz):

- Translation, rigid body in NED: the thrust force F_body = (0, 0, −U1) acts
  along body −z (FRD), rotated into NED by R = Rz(ψ)·Ry(θ+δθ)·Rx(φ+δφ)
  (``ned_from_body``): a = g·e_D + R·F_body/m + d + a_wind,
  semi-implicit Euler. (δφ, δθ) is the attitude zero-drift of Section 5.1: the
  thrust axis is off the attitude the autopilot regulates, by a constant angle.
- Attitude loop (Eq. 6): each of roll, pitch and yaw follows its command through
  1/(Ts+1)·e^(−τs), T = 0.08 s, τ = 0.12 s. Commands are held for one control
  period; the delay is applied at substep resolution, so τ need not be a
  multiple of the period. The attitude noise of Section 4 ("white noise of
  amplitude 0.02 on the dynamics of the attitude") enters the loop's input,
  one sample per control period, on roll and pitch (see ``draw_noise``).
- Thrust: MAVLink thrust ∈ [0, 1] → rotor command Tc = 2·thrust → U1 by Fig. 11's
  quadratic (``RotorCurve``), delayed by N_U periods (Section 2.2), scaled by
  ``thrust_scale`` to model a wrong thrust map. Zero when disarmed. With
  ``linear_full_thrust_n`` the thrust is instead an autopilot's normalised thrust
  (PX4, ArduPilot), linear in force: U1 = thrust·linear_full_thrust_n, so a
  vehicle of mass m hovering at thrust h has linear_full_thrust_n = m·g/h.
- Constant disturbance acceleration d (Fig. 9) and the wind of a draft blower
  (Section 5.3, Fig. 19): a round jet whose centreline speed is constant over a
  core length and then decays as 1/distance, with a Gaussian cross-section that
  widens linearly; drag ½ρ·CdA·|w − v|(w − v)/m.
- Ground contact at down = ``ground_down_m``: the vehicle rests there and does
  not slide while the thrust cannot lift it.

Measurement (``observe``): position with white noise (Section 4: amplitude 0.005 m),
true velocity, the attitude the autopilot reports (without the zero-drift).

The plant is the controller's test oracle, so it shares none of its code: the
rotation, the thrust force and the rotor curve are written here from first
principles, not imported from ``madrc_offboard.control`` (whose frames, signs
and thrust map are what an emulated flight checks; tests/test_plant_oracle.py
checks the two derivations agree and that none of sim_bridge's emulator
modules imports the controller). The rotation is applied as three plane
rotations of the thrust vector's components, not as stacked 3×3 matrix
products, which numpy multiplies slowly: a step measured about as fast as the
controller's closed-form equations were (~0.1 ms for one vehicle, ~0.3 ms for
100, one call for all: the study flies every run of a batch at once).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

ROTOR_COMMAND_MAX = 2.0  # rotor command Tc at MAVLink thrust 1 (DESIGN.md: thrust = Tc / 2)


@dataclass(frozen=True)
class RotorCurve:
    """The true vehicle's rotors (Fig. 11): one rotor gives Tr = a·Tc² + b·Tc + c (N)
    at the rotor command Tc = 2·(MAVLink thrust) ∈ [0, 2]; ``rotor_count`` rotors
    share U1 = rotor_count·Tr. Coefficients in N."""

    a_n: float = 1.4634
    b_n: float = 0.6537
    c_n: float = 0.1047
    rotor_count: int = 4

    def __post_init__(self) -> None:
        # a > 0 with b, c >= 0 makes Tr increase on Tc >= 0: the inverse has one root there
        if not (self.a_n > 0.0 and self.b_n >= 0.0 and self.c_n >= 0.0):
            raise ValueError(
                f"rotor curve needs a > 0 N and b, c >= 0 N, got a={self.a_n}, "
                f"b={self.b_n}, c={self.c_n}"
            )
        if self.rotor_count < 1:
            raise ValueError(f"rotor curve needs rotor_count >= 1, got {self.rotor_count}")

    def total_thrust_n(self, mavlink_thrust: np.ndarray) -> np.ndarray:
        """Fig. 11 forward: U1 in N at a MAVLink thrust, clipped to [0, 1]."""
        tc = ROTOR_COMMAND_MAX * np.clip(mavlink_thrust, 0.0, 1.0)
        return self.rotor_count * ((self.a_n * tc + self.b_n) * tc + self.c_n)

    def mavlink_thrust(self, total_thrust_n: np.ndarray) -> np.ndarray:
        """Fig. 11 inverted: the MAVLink thrust ∈ [0, 1] that gives U1 (N).

        Tc is the root ≥ 0 of a·Tc² + b·Tc − e = 0, e = U1/rotor_count − c, written
        Tc = 2e / (b + √(b² + 4ae)) (no cancellation near Tc = 0); thrust = Tc/2,
        clipped to what the rotors can do (U1 below the idle thrust gives 0).
        """
        excess = np.asarray(total_thrust_n, dtype=float) / self.rotor_count - self.c_n
        root = np.sqrt(np.maximum(self.b_n * self.b_n + 4.0 * self.a_n * excess, 0.0))
        tc = 2.0 * excess / np.maximum(self.b_n + root, 1e-12)
        return np.clip(tc / ROTOR_COMMAND_MAX, 0.0, 1.0)


@dataclass(frozen=True)
class Blower:
    """A draft blower's jet (Section 5.3, Fig. 19). Positions NED m, speeds m/s."""

    position_ned_m: tuple[float, float, float] = (-1.4, 0.0, -0.5)
    direction_ned: tuple[float, float, float] = (1.0, 0.0, 0.0)
    exit_speed_m_s: float = 20.8
    core_length_m: float = 0.3
    exit_radius_m: float = 0.15
    spread_per_m: float = 0.1
    drag_area_m2: float = 0.01
    air_density_kg_m3: float = 1.225

    def __post_init__(self) -> None:
        norm = math.sqrt(sum(c * c for c in self.direction_ned))
        if not norm > 0.0:
            raise ValueError(f"blower direction must be non-zero, got {self.direction_ned}")
        for name in ("core_length_m", "exit_radius_m", "drag_area_m2", "air_density_kg_m3"):
            if not getattr(self, name) > 0.0:
                raise ValueError(f"blower {name} must be > 0, got {getattr(self, name)}")
        for name in ("exit_speed_m_s", "spread_per_m"):
            if not getattr(self, name) >= 0.0:
                raise ValueError(f"blower {name} must be >= 0, got {getattr(self, name)}")

    def wind_m_s(self, position_ned_m: np.ndarray) -> np.ndarray:
        """Wind velocity (N, 3) in NED m/s at the given positions."""
        direction = np.asarray(self.direction_ned, dtype=float)
        direction = direction / np.linalg.norm(direction)
        offset = position_ned_m - np.asarray(self.position_ned_m, dtype=float)
        axial = offset @ direction
        radial = np.linalg.norm(offset - axial[:, None] * direction, axis=1)
        centreline = self.exit_speed_m_s * np.minimum(
            1.0, self.core_length_m / np.maximum(axial, 1e-9)
        )
        width = self.exit_radius_m + self.spread_per_m * np.maximum(axial, 0.0)
        speed = np.where(axial > 0.0, centreline * np.exp(-((radial / width) ** 2)), 0.0)
        return speed[:, None] * direction


NOISE_DISTRIBUTIONS = ("uniform", "gaussian")
MAX_SUBSTEP_S = 0.002  # the attitude loop and translation integrate at >= 500 Hz


def substeps_for(step_s: float) -> int:
    """The fewest substeps of a control period ``step_s`` (s) that keep them <= MAX_SUBSTEP_S."""
    return max(1, math.ceil(step_s / MAX_SUBSTEP_S - 1e-9))


def _per_vehicle(value: object, vehicles: int, width: int | None = None) -> np.ndarray:
    shape = (vehicles,) if width is None else (vehicles, width)
    return np.broadcast_to(np.asarray(value, dtype=float), shape).copy()


@dataclass(frozen=True)
class PlantParams:
    """The plant of N vehicles. Per-vehicle fields broadcast to (N,) or (N, k).

    Units: kg, s, rad, m/s², m. Defaults are the paper's Hummingbird.
    ``thrust_curve`` may be any object with RotorCurve's four fields (the study
    passes its configuration's curve): the plant reads the numbers (``rotors``).
    """

    vehicles: int = 1
    step_s: float = 0.02
    substeps: int = 10
    gravity_m_s2: float = 9.81
    thrust_curve: RotorCurve = field(default_factory=RotorCurve)
    mass_kg: object = 0.69
    thrust_scale: object = 1.0
    attitude_time_constant_s: object = 0.08
    attitude_delay_s: object = 0.12
    thrust_delay_s: object = 0.04
    attitude_zero_drift_rad: object = (0.0, 0.0)
    disturbance_accel_m_s2: object = (0.0, 0.0, 0.0)
    linear_drag_per_s: object = 0.0  # a = … − d·v (PX4's SIH quadrotor: 1.0 /s)
    # None: Fig. 11's rotor curve; else U1 (N) at MAVLink thrust 1 of a thrust linear in force
    linear_full_thrust_n: object = None
    blower: Blower | None = None
    ground_down_m: float = 0.0
    position_noise_m: float = 0.005
    attitude_noise_rad: float = 0.02
    noise_distribution: str = "uniform"

    def __post_init__(self) -> None:
        n = self.vehicles
        if n < 1:
            raise ValueError(f"plant vehicles must be >= 1, got {n}")
        if not self.step_s > 0.0:
            raise ValueError(f"plant step_s must be > 0 s, got {self.step_s}")
        if self.substeps < 1 or self.step_s / self.substeps > MAX_SUBSTEP_S + 1e-12:
            raise ValueError(
                f"plant substeps must integrate at >= 500 Hz, got {self.substeps} per "
                f"{self.step_s} s"
            )
        checks = {
            "mass_kg": (_per_vehicle(self.mass_kg, n), 0.0),
            "thrust_scale": (_per_vehicle(self.thrust_scale, n), 0.0),
            "attitude_time_constant_s": (_per_vehicle(self.attitude_time_constant_s, n), 0.0),
        }
        if self.linear_full_thrust_n is not None:
            checks["linear_full_thrust_n"] = (_per_vehicle(self.linear_full_thrust_n, n), 0.0)
        for name, (values, low) in checks.items():
            if not np.all(np.isfinite(values)) or np.any(values <= low):
                raise ValueError(f"plant {name} must be finite and > {low}, got {values}")
        for name in ("attitude_delay_s", "thrust_delay_s", "linear_drag_per_s"):
            values = _per_vehicle(getattr(self, name), n)
            if not np.all(np.isfinite(values)) or np.any(values < 0.0):
                raise ValueError(f"plant {name} must be finite and >= 0 s, got {values}")
        for name, width in (("attitude_zero_drift_rad", 2), ("disturbance_accel_m_s2", 3)):
            values = _per_vehicle(getattr(self, name), n, width)
            if not np.all(np.isfinite(values)):
                raise ValueError(f"plant {name} must be finite, got {values}")
        if self.noise_distribution not in NOISE_DISTRIBUTIONS:
            raise ValueError(
                f"plant noise_distribution must be one of {NOISE_DISTRIBUTIONS}, "
                f"got {self.noise_distribution!r}"
            )
        for name in ("position_noise_m", "attitude_noise_rad"):
            if not getattr(self, name) >= 0.0:
                raise ValueError(f"plant {name} must be >= 0, got {getattr(self, name)}")
        self.rotors  # noqa: B018 - validates the curve now, not at the first step

    @cached_property
    def rotors(self) -> RotorCurve:
        """``thrust_curve`` as the plant's own RotorCurve (its numbers, never its functions)."""
        c = self.thrust_curve
        return c if isinstance(c, RotorCurve) else RotorCurve(c.a_n, c.b_n, c.c_n, c.rotor_count)

    @property
    def substep_s(self) -> float:
        return self.step_s / self.substeps

    @cached_property
    def arrays(self) -> dict[str, np.ndarray]:
        """Per-vehicle parameters as arrays, and the per-substep delay indices."""
        n = self.vehicles
        tau = _per_vehicle(self.attitude_delay_s, n)
        tau_thrust = _per_vehicle(self.thrust_delay_s, n)
        offsets = np.arange(self.substeps) * self.substep_s
        # Command index (periods back) whose hold interval contains t − delay.
        attitude_back = np.ceil((tau[None, :] - offsets[:, None]) / self.step_s - 1e-9)
        thrust_back = np.ceil((tau_thrust[None, :] - offsets[:, None]) / self.step_s - 1e-9)
        time_constant = _per_vehicle(self.attitude_time_constant_s, n)
        lag_gain = 1.0 - np.exp(-self.substep_s / time_constant)
        return {
            "mass_kg": _per_vehicle(self.mass_kg, n),
            "thrust_scale": _per_vehicle(self.thrust_scale, n),
            "lag_gain": lag_gain,
            **_lag_weights(lag_gain, self.substeps),
            "attitude_back": np.maximum(attitude_back, 0).astype(int),
            "thrust_back": np.maximum(thrust_back, 0).astype(int),
            "drift_rad": _per_vehicle(self.attitude_zero_drift_rad, n, 2),
            "disturbance_m_s2": _per_vehicle(self.disturbance_accel_m_s2, n, 3),
            "linear_drag_per_s": _per_vehicle(self.linear_drag_per_s, n),
            "linear_full_thrust_n": (
                None
                if self.linear_full_thrust_n is None
                else _per_vehicle(self.linear_full_thrust_n, n)
            ),
        }

    @cached_property
    def history_length(self) -> int:
        a = self.arrays
        return int(max(a["attitude_back"].max(), a["thrust_back"].max())) + 1

    def thrust_for(self, specific_thrust_m_s2: float | np.ndarray) -> np.ndarray:
        """MAVLink thrust (N,) that gives each vehicle the specific thrust U1/m (m/s²):
        U1 = specific·m / thrust_scale through the true rotors' inverse."""
        a = self.arrays
        total = np.asarray(specific_thrust_m_s2) * a["mass_kg"] / a["thrust_scale"]
        if a["linear_full_thrust_n"] is not None:
            return np.clip(total / a["linear_full_thrust_n"], 0.0, 1.0)
        return self.rotors.mavlink_thrust(total)

    def total_thrust_n(self, mavlink_thrust: np.ndarray) -> np.ndarray:
        """U1 (N) of each vehicle (the last axis) at a MAVLink thrust, before
        ``thrust_scale``: the rotor curve, or the linear map."""
        full = self.arrays["linear_full_thrust_n"]
        if full is None:
            return self.rotors.total_thrust_n(mavlink_thrust)
        return full * np.clip(mavlink_thrust, 0.0, 1.0)

    def hover_thrust(self) -> np.ndarray:
        """MAVLink thrust that holds each vehicle level (N,): U1 = m·g."""
        return self.thrust_for(self.gravity_m_s2)


@dataclass(frozen=True)
class PlantCommand:
    """Commands of one control period (N,): attitude in rad, MAVLink thrust ∈ [0, 1]."""

    roll_rad: np.ndarray
    pitch_rad: np.ndarray
    yaw_rad: np.ndarray
    thrust: np.ndarray
    armed: np.ndarray


@dataclass(frozen=True)
class PlantState:
    """``history[:, j]`` holds the command of period k−j: roll, pitch, yaw, thrust."""

    time_s: float
    position_ned_m: np.ndarray
    velocity_ned_m_s: np.ndarray
    attitude_rad: np.ndarray
    history: np.ndarray
    armed: np.ndarray


@dataclass(frozen=True)
class PlantOutput:
    """What the vehicle reports: noisy position, velocity, attitude (no drift)."""

    position_ned_m: np.ndarray
    velocity_ned_m_s: np.ndarray
    attitude_rad: np.ndarray
    on_ground: np.ndarray


def initial_state(
    params: PlantParams,
    position_ned_m: np.ndarray,
    yaw_rad: np.ndarray | float = 0.0,
    hovering: bool = True,
) -> PlantState:
    """Vehicles at rest: hovering (armed, hover thrust in every history slot) or
    disarmed on the ground."""
    n = params.vehicles
    position = _per_vehicle(position_ned_m, n, 3)
    yaw = _per_vehicle(yaw_rad, n)
    history = np.zeros((n, params.history_length, 4))
    history[:, :, 2] = yaw[:, None]
    if hovering:
        history[:, :, 3] = params.hover_thrust()[:, None]
    attitude = np.zeros((n, 3))
    attitude[:, 2] = yaw
    return PlantState(
        time_s=0.0,
        position_ned_m=position,
        velocity_ned_m_s=np.zeros((n, 3)),
        attitude_rad=attitude,
        history=history,
        armed=np.full(n, hovering),
    )


def draw_noise(
    rng: np.random.Generator, params: PlantParams, steps: int
) -> tuple[np.ndarray, np.ndarray]:
    """(position noise (steps, N, 3) in m, attitude noise (steps, N, 2) in rad).

    ``uniform``: white noise of the given amplitude, uniform on [−A, A] (std A/√3)
    — the paper gives amplitudes, and its "amplified up to 0.25 m/s" is
    0.005 m / 0.02 s, a peak value. ``gaussian``: std = A, a harsher reading.
    """
    n = params.vehicles
    shapes = ((steps, n, 3), (steps, n, 2))
    amplitudes = (params.position_noise_m, params.attitude_noise_rad)
    if params.noise_distribution == "uniform":
        return tuple(rng.uniform(-a, a, size=s) for a, s in zip(amplitudes, shapes, strict=True))
    return tuple(rng.normal(0.0, a, size=s) for a, s in zip(amplitudes, shapes, strict=True))


def _turned(vector: np.ndarray, *turns: tuple[int, np.ndarray]) -> np.ndarray:
    """``vector`` (..., 3) turned right-handedly by each (axis, angle in rad) in turn,
    axis 0 x, 1 y, 2 z: the matrix Rx = [[1, 0, 0], [0, c, −s], [0, s, c]] or its cyclic
    shift (x → y → z → x) applied as the plane rotation of the other two components
    (no 3×3 products: numpy multiplies stacks of small matrices slowly)."""
    v = [vector[..., 0], vector[..., 1], vector[..., 2]]
    for axis, angle_rad in turns:
        c, s = np.cos(angle_rad), np.sin(angle_rad)
        i, j = (axis + 1) % 3, (axis + 2) % 3
        v[i], v[j] = c * v[i] - s * v[j], s * v[i] + c * v[j]
    return np.stack(np.broadcast_arrays(*v), axis=-1)


def ned_from_body(
    vector_body: np.ndarray, roll_rad: np.ndarray, pitch_rad: np.ndarray, yaw_rad: np.ndarray
) -> np.ndarray:
    """R·v with R = Rz(ψ)·Ry(θ)·Rx(φ): a body FRD vector (..., 3) in NED, ZYX Euler in rad.

    The body is reached from NED by yaw ψ about down, then pitch θ about the new
    right axis, then roll φ about the new forward axis (intrinsic z-y′-x″); so
    its coordinates are turned back by roll first, then pitch, then yaw.
    """
    return _turned(vector_body, (0, roll_rad), (1, pitch_rad), (2, yaw_rad))


def body_from_ned(
    vector_ned: np.ndarray, roll_rad: np.ndarray, pitch_rad: np.ndarray, yaw_rad: np.ndarray
) -> np.ndarray:
    """Rᵀ·v = Rx(−φ)·Ry(−θ)·Rz(−ψ)·v: a NED vector (..., 3) in body FRD (``ned_from_body``
    undone)."""
    return _turned(vector_ned, (2, -yaw_rad), (1, -pitch_rad), (0, -roll_rad))


def _wrap(angle: np.ndarray) -> np.ndarray:
    return (angle + np.pi) % (2.0 * np.pi) - np.pi


def _lag_weights(gain: np.ndarray, substeps: int) -> dict[str, np.ndarray]:
    """The first-order lag x ← x + g(u − x) over ``substeps``, in closed form.

    After substep j: x_j = (1−g)^(j+1)·x_0 + Σ_{m≤j} g(1−g)^(j−m)·u_m, so one
    multiply-add (``lag_decay``, ``lag_input``: (N, j, m)) replaces a Python loop.
    """
    keep = 1.0 - gain  # (N,)
    j = np.arange(substeps)
    power = j[:, None] - j[None, :]  # j − m
    weights = np.where(
        power >= 0, gain[:, None, None] * keep[:, None, None] ** np.maximum(power, 0), 0.0
    )
    return {"lag_decay": keep[None, :] ** (j[:, None] + 1), "lag_input": weights}


def _translate(
    params: PlantParams, position: np.ndarray, velocity: np.ndarray, accels: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Semi-implicit Euler over the substeps: v += a·dt, then p += v·dt.

    In closed form (cumulative sums) unless the wind, which depends on where the
    vehicle is, or the ground, which stops it, needs the substeps one by one.
    """
    dt = params.substep_s
    if params.blower is None and not params.arrays["linear_drag_per_s"].any():
        velocities = velocity + dt * np.cumsum(accels, axis=0)
        positions = position + dt * np.cumsum(velocities, axis=0)
        if not (positions[:, :, 2] >= params.ground_down_m).any():
            return positions[-1], velocities[-1]
    return _translate_stepwise(params, position, velocity, accels)


def _translate_stepwise(
    params: PlantParams, position: np.ndarray, velocity: np.ndarray, accels: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    dt = params.substep_s
    mass = params.arrays["mass_kg"]
    linear_drag = params.arrays["linear_drag_per_s"][:, None]
    for accel in accels:
        accel = accel - linear_drag * velocity
        if params.blower is not None:
            relative = params.blower.wind_m_s(position) - velocity
            drag = 0.5 * params.blower.air_density_kg_m3 * params.blower.drag_area_m2 / mass
            accel = accel + (drag * np.linalg.norm(relative, axis=1))[:, None] * relative
        velocity = velocity + dt * accel
        position = position + dt * velocity
        contact = position[:, 2] >= params.ground_down_m
        if contact.any():
            position[:, 2] = np.minimum(position[:, 2], params.ground_down_m)
            resting = contact & (velocity[:, 2] > 0.0)
            velocity = np.where(resting[:, None], 0.0, velocity)
    return position, velocity


def step(
    params: PlantParams,
    state: PlantState,
    command: PlantCommand,
    attitude_noise_rad: np.ndarray | None = None,
) -> PlantState:
    """Advance one control period under ``command`` (held for the period)."""
    a = params.arrays
    rows = np.arange(params.vehicles)
    new_command = np.stack(
        (command.roll_rad, command.pitch_rad, command.yaw_rad, command.thrust), axis=-1
    )
    history = np.concatenate((new_command[:, None, :], state.history[:, :-1, :]), axis=1)
    armed = np.asarray(command.armed, dtype=bool)
    mass = a["mass_kg"]

    # The attitude loop does not depend on the translation: solve it over the period first.
    # (substeps, N, 3); advanced indexing copies, so it is ours to write into
    delayed = history[rows, a["attitude_back"], :3]
    if attitude_noise_rad is not None:
        delayed[:, :, :2] += attitude_noise_rad
    attitude_0 = state.attitude_rad
    # yaw commands taken the short way round from where the vehicle points
    delayed[:, :, 2] = attitude_0[:, 2] + _wrap(delayed[:, :, 2] - attitude_0[:, 2])
    attitudes = a["lag_decay"][:, :, None] * attitude_0 + np.matmul(
        a["lag_input"], delayed.transpose(1, 0, 2)
    ).transpose(1, 0, 2)
    thrust = history[rows, a["thrust_back"], 3]  # (substeps, N)
    total = np.where(armed, a["thrust_scale"] * params.total_thrust_n(thrust), 0.0)
    # a = g·e_D + R·F_body/m + d, with the thrust along body −z: F_body = (0, 0, −U1)
    thrust_body = np.zeros((*total.shape, 3))  # F_body/m, m/s²
    thrust_body[..., 2] = -total / mass
    accels = ned_from_body(
        thrust_body,
        attitudes[..., 0] + a["drift_rad"][:, 0],
        attitudes[..., 1] + a["drift_rad"][:, 1],
        attitudes[..., 2],
    )  # (substeps, N, 3)
    accels[..., 2] += params.gravity_m_s2
    accels += a["disturbance_m_s2"]

    position, velocity = _translate(params, state.position_ned_m, state.velocity_ned_m_s, accels)
    attitude = attitudes[-1].copy()
    attitude[:, 2] = _wrap(attitude[:, 2])
    return PlantState(
        time_s=state.time_s + params.step_s,
        position_ned_m=position,
        velocity_ned_m_s=velocity,
        attitude_rad=attitude,
        history=history,
        armed=armed,
    )


def observe(
    params: PlantParams, state: PlantState, position_noise_m: np.ndarray | None = None
) -> PlantOutput:
    """The vehicle's report of its state: position + noise, velocity, attitude."""
    noise = 0.0 if position_noise_m is None else position_noise_m
    return PlantOutput(
        position_ned_m=state.position_ned_m + noise,
        velocity_ned_m_s=state.velocity_ned_m_s.copy(),
        attitude_rad=state.attitude_rad.copy(),
        on_ground=state.position_ned_m[:, 2] >= params.ground_down_m - 1e-6,
    )
