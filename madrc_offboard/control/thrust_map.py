"""The rotor thrust map of Fig. 11 and its inverse, Eq. 32.

Fig. 11 fits one rotor's thrust against its command Tc ∈ (0, 2):

    Tr = a·Tc² + b·Tc + c          (a = 1.4634 N, b = 0.6537 N, c = 0.1047 N)

and Eq. 32 inverts it for a desired per-rotor thrust Tr = U1/4:

    Tc = (−b + √(b² + 4a(Tr − c))) / (2a) = (−0.6537 + √(5.8536·Tr − 0.1855)) / 2.9268

MAVLink's SET_ATTITUDE_TARGET thrust is normalised to [0, 1]: thrust = Tc/2
(DESIGN.md). Hover of the 0.69 kg Hummingbird (U1 = 6.77 N) needs Tc = 0.842,
thrust ≈ 0.421.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .arrays import clip

ROTOR_COMMAND_MAX = 2.0  # Tc's upper end; MAVLink thrust = Tc / ROTOR_COMMAND_MAX


@dataclass(frozen=True)
class ThrustCurve:
    """Fig. 11's per-rotor quadratic, coefficients in N; ``rotor_count`` rotors share U1."""

    a_n: float = 1.4634
    b_n: float = 0.6537
    c_n: float = 0.1047
    rotor_count: int = 4

    def __post_init__(self) -> None:
        if not self.a_n > 0.0:
            raise ValueError(f"thrust curve a must be > 0 N, got {self.a_n}")
        if self.b_n < 0.0 or self.c_n < 0.0:
            raise ValueError(
                f"thrust curve b and c must be >= 0 N (monotonic on Tc >= 0), got {self.b_n}, "
                f"{self.c_n}"
            )
        if self.rotor_count < 1:
            raise ValueError(f"rotor count must be >= 1, got {self.rotor_count}")


@dataclass(frozen=True)
class ThrustModel:
    """The vehicle's thrust as the controller models it: mass, gravity and Fig. 11's map.

    The one owner of the conversions between specific thrust U1/m (m/s²) and MAVLink
    thrust, and of the hover thrust, for the core and the shell alike. ``κ`` (the
    thrust effectiveness, actual / modelled thrust, ``core.thrust_effectiveness``) is
    the model's correction: the vehicle gives κ·U1 for a commanded U1.
    """

    mass_kg: float
    gravity_m_s2: float
    curve: ThrustCurve = ThrustCurve()
    # None: Eq. 32 (the paper's rotor command, DESIGN.md). A number: the thrust is the
    # autopilot's normalised collective thrust, linear in force, hovering at this value —
    # what PX4 (THR_MDL_FAC) and ArduPilot (MOT_THST_EXPO) make of it. On PX4's SIH the
    # map's slope at hover (41 m/s² per unit) was twice the vehicle's (20 m/s²): the
    # altitude loop flew at half its gain and overshot the take-off by 34 cm.
    linear_hover_thrust: float | None = None

    def mavlink_thrust(self, specific_thrust_m_s2: np.ndarray) -> np.ndarray:
        """Eq. 32, then Tc/2 (or the linear map): MAVLink thrust ∈ [0, 1] for a modelled
        U1/m in m/s²."""
        specific = np.asarray(specific_thrust_m_s2, dtype=float)
        if self.linear_hover_thrust is not None:
            return clip(specific / self.gravity_m_s2 * self.linear_hover_thrust, 0.0, 1.0)
        return mavlink_thrust_from_total(specific * self.mass_kg, self.curve)

    def specific_thrust(self, thrust: np.ndarray) -> np.ndarray:
        """Fig. 11's map (or the linear one): the modelled U1/m (m/s²) of a MAVLink
        thrust ∈ [0, 1]."""
        if self.linear_hover_thrust is not None:
            clipped = np.clip(np.asarray(thrust, dtype=float), 0.0, 1.0)
            return clipped / self.linear_hover_thrust * self.gravity_m_s2
        return total_from_mavlink_thrust(thrust, self.curve) / self.mass_kg

    def hover_specific_thrust(self, effectiveness: np.ndarray | float = 1.0) -> np.ndarray:
        """The modelled U1/m (m/s²) that holds the vehicle level when it gives κ of it."""
        return self.gravity_m_s2 / np.asarray(effectiveness, dtype=float)

    def hover_thrust(self, effectiveness: np.ndarray | float = 1.0) -> np.ndarray:
        """MAVLink thrust that holds the vehicle level at thrust effectiveness κ."""
        return self.mavlink_thrust(self.hover_specific_thrust(effectiveness))


def total_thrust_from_command(rotor_command: np.ndarray, curve: ThrustCurve) -> np.ndarray:
    """Fig. 11 forward map: U1 in N from the rotor command Tc ∈ [0, 2]."""
    tc = np.clip(rotor_command, 0.0, ROTOR_COMMAND_MAX)
    return curve.rotor_count * (curve.a_n * tc * tc + curve.b_n * tc + curve.c_n)


def command_from_total_thrust(total_thrust_n: np.ndarray, curve: ThrustCurve) -> np.ndarray:
    """Eq. 32: the rotor command Tc ∈ [0, 2] that gives total thrust U1 (N).

    Thrust below the curve's value at Tc = 0 maps to 0, above its value at Tc = 2
    to 2: the rotor cannot do better.
    """
    per_rotor = np.asarray(total_thrust_n, dtype=float) / curve.rotor_count
    radicand = curve.b_n * curve.b_n + 4.0 * curve.a_n * (per_rotor - curve.c_n)
    tc = (-curve.b_n + np.sqrt(np.maximum(radicand, 0.0))) / (2.0 * curve.a_n)
    return clip(tc, 0.0, ROTOR_COMMAND_MAX)


def mavlink_thrust_from_total(total_thrust_n: np.ndarray, curve: ThrustCurve) -> np.ndarray:
    """Normalised SET_ATTITUDE_TARGET thrust ∈ [0, 1] for U1 in N (Eq. 32, then Tc/2)."""
    return command_from_total_thrust(total_thrust_n, curve) / ROTOR_COMMAND_MAX


def total_from_mavlink_thrust(thrust: np.ndarray, curve: ThrustCurve) -> np.ndarray:
    """U1 in N for a normalised MAVLink thrust ∈ [0, 1] (Fig. 11's map)."""
    return total_thrust_from_command(np.asarray(thrust, dtype=float) * ROTOR_COMMAND_MAX, curve)
