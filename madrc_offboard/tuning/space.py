"""What ``tune`` searches: the horizontal channel's gains, as a point of the unit cube.

A candidate (``Gains``) holds the configuration's own values — TD r0 (Eq. 26), the
ESO's β1..β3 (Eq. 13), k_p, k_v, α_p and δ of Eq. 29, the predictor horizon H
(Eq. 15) — so that the start is the input configuration exactly. The optimiser
moves in [0, 1]^d (``SearchSpace.decode``): scale gains on a log axis, α_p on a
linear one, the horizon as an integer. The ESO is searched through the two poles
of its linear region (``eso.eso_gains_from_poles``: a double velocity pole and a
disturbance pole), which keeps every candidate observer stable; the start's β's
are mapped back onto the nearest poles (``encode``) only to place the optimiser.

Every range lies inside its configuration field's range, r0 also under Remark 2's
g·tan(tilt_max) (the loader's cross-check), so a tuned file always loads.
The vertical channel is not searched: the bring-up issue's failures are horizontal.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares

from madrc_offboard.config import Config, controller_params
from madrc_offboard.control.core import HORIZONTAL, ControllerParams
from madrc_offboard.control.eso import EsoGains, eso_gains_from_poles

# Search ranges (config units). Wide enough to hold default.yaml, paper-experiment.yaml
# and what a much slower or faster vehicle needs; narrower than the config's ranges where
# those admit gains no real vehicle flies (k_p = 50, a 1000 (m/s²)/m^α2 β3).
TD_R0_M_S2 = (0.5, 6.0)
ESO_VELOCITY_POLE_RAD_S = (2.0, 25.0)
ESO_DISTURBANCE_POLE_RAD_S = (0.3, 10.0)
KP = (0.3, 10.0)
KV = (1.0, 20.0)
ALPHA_P = (0.4, 1.0)
DELTA_M = (0.03, 1.0)
HORIZON_BELOW_N_L = 2  # H searched over N_L − 2 … N_L + 6 (the default's rule: N_L + 2)
HORIZON_ABOVE_N_L = 6
HORIZON_MAX = 30  # controller.horizontal.predictor.horizon_steps's range
BETA_MAX = (2.0, 100.0, 1000.0)  # controller.horizontal.eso.beta1..3's ranges
REMARK2_MARGIN = 0.999  # r0 strictly under g·tan(tilt_max)
# k_v·(T + τ) at most this: the velocity loop no faster than the attitude loop's lag and
# delay allow without trusting the predictor beyond the identified model (Eq. 6 is
# fitted to ±4° doublets; a real autopilot's rate and acceleration limits slow its
# larger steps). Measured on ArduPilot's SITL (T 0.153 s, τ 0.04 s): k_v 11.4 (2.2)
# flew the unit ramp (settle 1.24 s); k_v 19.8 (3.8), whose simulated tilt std was
# 0.43°, limit-cycled on it (tilt RMS 16°; the guard landed it). The default: 1.0.
KV_LAG_PRODUCT_MAX = 2.0


@dataclass(frozen=True)
class Gains:
    """One candidate: the horizontal channel's gains, in the configuration's units
    (r0 m/s², β1 -, β2 (m/s)/m^α1, β3 (m/s²)/m^α2, k_p (m/s)/m^αp, k_v 1/s, α_p -,
    δ m, H control periods)."""

    td_r0_m_s2: float
    eso_beta1: float
    eso_beta2: float
    eso_beta3: float
    kp: float
    kv: float
    alpha_p: float
    delta_m: float
    horizon_steps: int


@dataclass(frozen=True)
class Dimension:
    """One axis of the unit cube: u ∈ [0, 1] ↔ a value in [low, high]."""

    name: str
    low: float
    high: float
    log: bool = True
    integer: bool = False

    def decode(self, u: float) -> float:
        u = min(max(float(u), 0.0), 1.0)
        if self.integer:
            # each integer gets an equal share of the axis
            return float(
                min(self.high, max(self.low, math.floor(self.low + u * (self.high - self.low + 1))))
            )
        if self.log:
            return math.exp(math.log(self.low) + u * (math.log(self.high) - math.log(self.low)))
        return self.low + u * (self.high - self.low)

    def encode(self, value: float) -> float:
        if self.integer:
            u = (value - self.low + 0.5) / (self.high - self.low + 1)
        elif self.log:
            u = (math.log(max(value, 1e-12)) - math.log(self.low)) / (
                math.log(self.high) - math.log(self.low)
            )
        else:
            u = (value - self.low) / (self.high - self.low)
        return min(max(u, 0.0), 1.0)


@dataclass(frozen=True)
class SearchSpace:
    """The dimensions, and the ESO constants the poles are turned into β's with."""

    dimensions: tuple[Dimension, ...]
    step_s: float
    eso_delta_m: float
    eso_alpha1: float
    eso_alpha2: float

    @property
    def size(self) -> int:
        return len(self.dimensions)

    def decode(self, point: np.ndarray) -> Gains:
        """The candidate at a point of [0, 1]^d (clipped into it), rounded as the tuned
        file will hold it (``rounded``), so that what is scored is what is written."""
        v = {d.name: d.decode(u) for d, u in zip(self.dimensions, point, strict=True)}
        betas = self._betas(v["eso_velocity_pole_rad_s"], v["eso_disturbance_pole_rad_s"])
        candidate = Gains(
            td_r0_m_s2=v["td_r0_m_s2"],
            eso_beta1=betas[0],
            eso_beta2=betas[1],
            eso_beta3=betas[2],
            kp=v["kp"],
            kv=v["kv"],
            alpha_p=v["alpha_p"],
            delta_m=v["delta_m"],
            horizon_steps=int(v["horizon_steps"]),
        )
        return rounded(candidate)

    def encode(self, gains: Gains) -> np.ndarray:
        """The point nearest to a candidate: exact for every value but the ESO's, whose
        β's are fitted by the two poles (exact when they came from poles, as default.yaml's)."""
        velocity_pole, disturbance_pole = self._poles(
            (gains.eso_beta1, gains.eso_beta2, gains.eso_beta3)
        )
        values = {
            "td_r0_m_s2": gains.td_r0_m_s2,
            "eso_velocity_pole_rad_s": velocity_pole,
            "eso_disturbance_pole_rad_s": disturbance_pole,
            "kp": gains.kp,
            "kv": gains.kv,
            "alpha_p": gains.alpha_p,
            "delta_m": gains.delta_m,
            "horizon_steps": gains.horizon_steps,
        }
        return np.array([d.encode(values[d.name]) for d in self.dimensions])

    def _betas(self, velocity_pole: float, disturbance_pole: float) -> tuple[float, ...]:
        betas = eso_gains_from_poles(
            velocity_pole,
            disturbance_pole,
            self.step_s,
            self.eso_delta_m,
            self.eso_alpha1,
            self.eso_alpha2,
        )
        return tuple(min(b, high) for b, high in zip(betas, BETA_MAX, strict=True))

    def _poles(self, betas: tuple[float, float, float]) -> tuple[float, float]:
        """The (velocity, disturbance) poles in rad/s whose β's are nearest (in log) to
        ``betas``; the middle of the ranges when a β is 0 (no pole fits an observer off)."""
        low = np.log([ESO_VELOCITY_POLE_RAD_S[0], ESO_DISTURBANCE_POLE_RAD_S[0]])
        high = np.log([ESO_VELOCITY_POLE_RAD_S[1], ESO_DISTURBANCE_POLE_RAD_S[1]])
        if min(betas) <= 0.0:
            return tuple(float(p) for p in np.exp((low + high) / 2.0))
        target = np.log(betas)

        def residual(log_poles: np.ndarray) -> np.ndarray:
            return np.log(self._betas(*np.exp(log_poles))) - target

        fit = least_squares(residual, (low + high) / 2.0, bounds=(low, high), xtol=1e-12)
        return tuple(float(p) for p in np.exp(fit.x))


def search_space(config: Config) -> SearchSpace:
    """The space for a configuration: its horizon range follows the model's N_L."""
    params = controller_params(config)
    n_l = params.attitude_delay_steps
    reachable = config.vehicle.gravity_m_s2 * math.tan(math.radians(config.limits.tilt_max_deg))
    r0_high = min(TD_R0_M_S2[1], REMARK2_MARGIN * reachable)
    eso = config.controller.horizontal.eso
    horizon_low = max(1, n_l - HORIZON_BELOW_N_L)
    lag_and_delay_s = config.vehicle.attitude_time_constant_s + config.vehicle.attitude_delay_s
    kv_high = KV_LAG_PRODUCT_MAX / lag_and_delay_s
    return SearchSpace(
        dimensions=(
            Dimension("td_r0_m_s2", min(TD_R0_M_S2[0], r0_high / 2.0), r0_high),
            Dimension("eso_velocity_pole_rad_s", *ESO_VELOCITY_POLE_RAD_S),
            Dimension("eso_disturbance_pole_rad_s", *ESO_DISTURBANCE_POLE_RAD_S),
            Dimension("kp", *KP),
            Dimension("kv", KV[0], max(2.0 * KV[0], min(KV[1], kv_high))),
            Dimension("alpha_p", *ALPHA_P, log=False),
            Dimension("delta_m", *DELTA_M),
            Dimension(
                "horizon_steps",
                horizon_low,
                min(HORIZON_MAX, n_l + HORIZON_ABOVE_N_L),
                log=False,
                integer=True,
            ),
        ),
        step_s=params.step_s,
        eso_delta_m=eso.delta_m,
        eso_alpha1=eso.alpha1,
        eso_alpha2=eso.alpha2,
    )


def gains_of(config: Config) -> Gains:
    """The configuration's horizontal gains: the optimiser's start."""
    h = config.controller.horizontal
    return Gains(
        td_r0_m_s2=h.td.r0_m_s2,
        eso_beta1=h.eso.beta1,
        eso_beta2=h.eso.beta2,
        eso_beta3=h.eso.beta3,
        kp=h.madrc.kp,
        kv=h.madrc.kv,
        alpha_p=h.madrc.alpha_p,
        delta_m=h.madrc.delta_m,
        horizon_steps=h.predictor.horizon_steps,
    )


def with_gains(config: Config, gains: Gains) -> Config:
    """The configuration flying ``gains`` on its horizontal channel; all else unchanged."""
    r = dataclasses.replace
    h = config.controller.horizontal
    horizontal = r(
        h,
        td=r(h.td, r0_m_s2=gains.td_r0_m_s2),
        eso=r(h.eso, beta1=gains.eso_beta1, beta2=gains.eso_beta2, beta3=gains.eso_beta3),
        predictor=r(h.predictor, horizon_steps=gains.horizon_steps),
        madrc=r(h.madrc, kp=gains.kp, kv=gains.kv, alpha_p=gains.alpha_p, delta_m=gains.delta_m),
    )
    return r(config, controller=r(config.controller, horizontal=horizontal))


def rounded(gains: Gains, digits: int = 4) -> Gains:
    """The gains to ``digits`` significant figures: a tuned file people can read."""

    def significant(value: float) -> float:
        return float(f"{value:.{digits}g}")

    return Gains(
        **{
            f.name: (
                getattr(gains, f.name)
                if f.name == "horizon_steps"
                else significant(getattr(gains, f.name))
            )
            for f in dataclasses.fields(Gains)
        }
    )


def batch_controller(
    base: ControllerParams, candidates: Sequence[Gains], repeat: int
) -> ControllerParams:
    """``base`` with candidate i's gains on vehicles i·repeat … (i+1)·repeat − 1, on the
    horizontal axes; the vertical axis keeps ``base``'s. Arrays (vehicles, 3)."""

    def per_vehicle(base_values: np.ndarray, name: str, dtype: type = float) -> np.ndarray:
        values = np.repeat(np.array([getattr(c, name) for c in candidates], dtype=dtype), repeat)
        out = np.array(
            np.broadcast_to(base_values, (values.size, 3)), dtype=dtype
        )  # vertical from base
        out[:, HORIZONTAL] = values[:, None]
        return out

    eso = base.eso
    return dataclasses.replace(
        base,
        td_r0_m_s2=per_vehicle(base.td_r0_m_s2, "td_r0_m_s2"),
        eso=EsoGains(
            beta1=per_vehicle(eso.beta1, "eso_beta1"),
            beta2=per_vehicle(eso.beta2, "eso_beta2"),
            beta3=per_vehicle(eso.beta3, "eso_beta3"),
            alpha1=eso.alpha1,
            alpha2=eso.alpha2,
            delta_m=eso.delta_m,
        ),
        horizon_steps=per_vehicle(base.horizon_steps, "horizon_steps", int),
        kp=per_vehicle(base.kp, "kp"),
        kv=per_vehicle(base.kv, "kv"),
        alpha_p=per_vehicle(base.alpha_p, "alpha_p"),
        delta_m=per_vehicle(base.delta_m, "delta_m"),
    )
