"""What ``identify`` writes: the identified site configuration, its report and plots.

``identified_config`` is pure (a configuration and an identification in, the
configuration that flies the identified vehicle out); ``write_results`` writes
``vehicle.yaml``, ``identify.md``, ``attitude.png`` and ``translation.png``.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import replace
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from ..config import Config, controller_params
from ..schema import dump_yaml
from .fit import Identification

# The default's rule for the predictor (config/default.yaml: 8 = N_L + 2 on the paper's
# vehicle): look two periods past the attitude delay.
HORIZON_PAST_DELAY_STEPS = 2


def _within(value: float, config_class: type, name: str) -> float:
    """``value`` clipped into the configuration field's declared range."""
    meta = {f.name: f.metadata for f in dataclasses.fields(config_class)}[name]
    return float(min(max(value, meta["low"]), meta["high"]))


def identified_config(base: Config, ident: Identification) -> Config:
    """``base`` with its vehicle model, predictor horizons, simulated noise and the model's
    uncertainty replaced by what was identified."""
    step_s = 1.0 / base.controller.rate_hz
    vehicle_class = type(base.vehicle)
    tr = ident.translation
    thrust_delay_steps = max(1, round(tr.thrust_delay_s.value / step_s))
    vehicle = replace(
        base.vehicle,
        attitude_time_constant_s=_within(
            ident.time_constant_s.value, vehicle_class, "attitude_time_constant_s"
        ),
        # Eq. 7 models whole periods (the configuration refuses a τ ±0.25 periods off one):
        # the fitted τ, rounded to N_L·h; identify.md and the header keep the fitted value
        attitude_delay_s=_within(
            round(ident.delay_s.value / step_s) * step_s, vehicle_class, "attitude_delay_s"
        ),
        thrust_delay_steps=int(_within(thrust_delay_steps, vehicle_class, "thrust_delay_steps")),
        drag_per_s=_within(tr.drag_per_s.value, vehicle_class, "drag_per_s"),
    )
    if ident.thrust_map == "linear":
        vehicle = replace(
            vehicle, hover_thrust=_within(ident.hover_thrust.value, vehicle_class, "hover_thrust")
        )
    else:
        # κ folded into the mass: the controller's b = U1/m is what the vehicle gives
        vehicle = replace(
            vehicle,
            mass_kg=_within(base.vehicle.mass_kg / tr.thrust_scale.value, vehicle_class, "mass_kg"),
        )
    modelled = replace(base, vehicle=vehicle)
    attitude_delay_steps = controller_params(modelled).attitude_delay_steps
    horizontal_horizon = min(30, attitude_delay_steps + HORIZON_PAST_DELAY_STEPS)
    c = base.controller
    controller = replace(
        c,
        horizontal=replace(
            c.horizontal,
            predictor=replace(c.horizontal.predictor, horizon_steps=horizontal_horizon),
        ),
        vertical=replace(
            c.vertical,
            predictor=replace(c.vertical.predictor, horizon_steps=vehicle.thrust_delay_steps),
        ),
    )
    simulation = replace(
        base.simulation,
        position_noise_m=round(min(ident.position_noise_m, 1.0), 6),
        attitude_noise_rad=round(min(ident.attitude_noise_rad, 0.5), 6),
        noise_distribution="gaussian",
        attitude_zero_drift_deg=tuple(
            round(
                _within(math.degrees(d.value), type(base.simulation), "attitude_zero_drift_deg"), 4
            )
            for d in tr.zero_drift_rad
        ),
    )
    relative_scale = tr.thrust_scale.std / tr.thrust_scale.value
    u = type(base.uncertainty)

    def sigma(value: float, name: str) -> float:
        # a singular fit's σ is inf: the field's widest, so that the file still loads
        return round(_within(value if math.isfinite(value) else math.inf, u, name), 6)

    uncertainty = replace(
        base.uncertainty,
        attitude_time_constant_s=sigma(ident.time_constant_s.std, "attitude_time_constant_s"),
        attitude_delay_s=sigma(ident.delay_s.std, "attitude_delay_s"),
        thrust_scale=sigma(relative_scale, "thrust_scale"),
        drag_per_s=sigma(tr.drag_per_s.std, "drag_per_s"),
    )
    return replace(
        modelled,
        vehicle=replace(
            vehicle,
            attitude_time_constant_s=round(vehicle.attitude_time_constant_s, 5),
            attitude_delay_s=round(vehicle.attitude_delay_s, 5),
            drag_per_s=round(vehicle.drag_per_s, 4),
            mass_kg=round(vehicle.mass_kg, 4),
            hover_thrust=round(vehicle.hover_thrust, 4),
        ),
        controller=controller,
        simulation=simulation,
        uncertainty=uncertainty,
    )


def _rows(base: Config, ident: Identification, out: Config) -> list[tuple[str, str, str, str]]:
    """(quantity, identified ± 1σ, configuration field = written value, was) per line."""
    tr = ident.translation
    v, b = out.vehicle, base.vehicle
    rows = [
        (
            "attitude time constant T, roll / pitch (Eq. 6)",
            f"{ident.roll.time_constant_s:.4f} / {ident.pitch.time_constant_s:.4f} s",
            f"vehicle.attitude_time_constant_s = {v.attitude_time_constant_s}",
            f"{b.attitude_time_constant_s}",
        ),
        (
            "attitude delay τ, roll / pitch (Eq. 6)",
            f"{ident.roll.delay_s:.4f} / {ident.pitch.delay_s:.4f} s",
            f"vehicle.attitude_delay_s = {v.attitude_delay_s} "
            f"(N_L = {controller_params(out).attitude_delay_steps})",
            f"{b.attitude_delay_s}",
        ),
        (
            "predictor horizon (N_L + 2, NOTES §4)",
            "-",
            f"controller.horizontal.predictor.horizon_steps = "
            f"{out.controller.horizontal.predictor.horizon_steps}",
            f"{base.controller.horizontal.predictor.horizon_steps}",
        ),
        (
            "thrust delay τ_U (Section 2.2)",
            f"{tr.thrust_delay_s:.4f} s",
            f"vehicle.thrust_delay_steps = {v.thrust_delay_steps}",
            f"{b.thrust_delay_steps}",
        ),
        (
            f"thrust scale κ against the {ident.thrust_map} map",
            f"{tr.thrust_scale:.4f}",
            "vehicle.hover_thrust = " + f"{v.hover_thrust}"
            if ident.thrust_map == "linear"
            else f"vehicle.mass_kg = {v.mass_kg} (m/κ)",
            f"{b.hover_thrust}" if ident.thrust_map == "linear" else f"{b.mass_kg}",
        ),
        ("hover thrust (MAVLink)", f"{ident.hover_thrust:.4f}", "-", "-"),
        (
            "linear drag d",
            f"{tr.drag_per_s:.4f} /s",
            f"vehicle.drag_per_s = {v.drag_per_s}",
            f"{b.drag_per_s}",
        ),
        (
            "attitude zero-drift δφ / δθ (Section 5.1)",
            f"{math.degrees(tr.zero_drift_rad[0].value):.3f} / "
            f"{math.degrees(tr.zero_drift_rad[1].value):.3f}° "
            f"(± {math.degrees(tr.zero_drift_rad[0].std):.3f} / "
            f"{math.degrees(tr.zero_drift_rad[1].std):.3f})",
            f"simulation.attitude_zero_drift_deg = {list(out.simulation.attitude_zero_drift_deg)}",
            f"{list(base.simulation.attitude_zero_drift_deg)}",
        ),
        (
            "position noise (std)",
            f"{ident.position_noise_m * 1000:.2f} mm",
            f"simulation.position_noise_m = {out.simulation.position_noise_m} (gaussian)",
            f"{base.simulation.position_noise_m} ({base.simulation.noise_distribution})",
        ),
        (
            "attitude input noise (std per period)",
            f"{ident.attitude_noise_rad:.4f} rad",
            f"simulation.attitude_noise_rad = {out.simulation.attitude_noise_rad}",
            f"{base.simulation.attitude_noise_rad}",
        ),
    ]
    return rows


def report_markdown(base: Config, ident: Identification, out: Config) -> str:
    tr = ident.translation
    lines = [
        "# Vehicle identification",
        "",
        f"Flights: {', '.join(ident.flights)} — {ident.flying_s:.1f} s in the flying phase.",
        "Fitted in continuous time from the vehicle's timestamps (madrc_offboard/identify/fit.py).",
        "",
        "| quantity | identified (± 1σ) | written to vehicle.yaml | was |",
        "|---|---|---|---|",
        *[f"| {a} | {b} | {c} | {d} |" for a, b, c, d in _rows(base, ident, out)],
        "",
        "## Fit quality",
        "",
        f"- Attitude (Eq. 6), output error over {ident.roll.samples} ATTITUDE samples: "
        f"residual RMS roll {math.degrees(ident.roll.residual_rms_rad):.3f}°, "
        f"pitch {math.degrees(ident.pitch.residual_rms_rad):.3f}°; "
        f"bias roll {math.degrees(ident.roll.bias_rad.value):.3f}°, "
        f"pitch {math.degrees(ident.pitch.bias_rad.value):.3f}° (`attitude.png`).",
        f"- Translation (Eq. 2 with drag and zero-drift), velocity change over "
        f"{tr.intervals} intervals of 0.1 s: residual RMS N/E/D "
        + " / ".join(f"{1000 * r:.1f}" for r in tr.residual_rms_m_s)
        + " mm/s (`translation.png`).",
        "- The 1-σ figures come from the least-squares Jacobian and take neighbouring "
        "residuals as independent: they are lower bounds. `tune` flies a Monte Carlo of "
        "them (the `uncertainty` section) plus ±20 % on T, τ and the mass.",
        "- The zero-drift cannot be told from a steady horizontal force (wind) at one heading.",
        "",
    ]
    return "\n".join(lines)


def _plot_attitude(ident: Identification, path: Path) -> None:
    fig, axes = plt.subplots(4, 1, figsize=(10, 9), sharex=True)
    for row, fit, name in ((0, ident.roll, "roll"), (2, ident.pitch, "pitch")):
        for time_s, measured, model in zip(
            fit.time_s, fit.measured_rad, fit.model_rad, strict=True
        ):
            axes[row].plot(time_s, np.degrees(measured), lw=0.8, color="C0")
            axes[row].plot(time_s, np.degrees(model), lw=0.8, color="C1", ls="--")
            axes[row + 1].plot(time_s, np.degrees(measured - model), lw=0.6, color="C2")
        axes[row].set_ylabel(f"{name} (deg)")
        axes[row].legend(["measured (ATTITUDE)", "model (Eq. 6)"], fontsize=8)
        axes[row + 1].set_ylabel(f"{name} residual (deg)")
    for ax in axes:
        ax.grid(True, alpha=0.3)
    axes[-1].set_xlabel("vehicle time (s)")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def _plot_translation(ident: Identification, path: Path) -> None:
    tr = ident.translation
    fig, axes = plt.subplots(3, 2, figsize=(11, 8), sharex=True)
    for i, name in enumerate(("north", "east", "down")):
        axes[i, 0].plot(tr.time_s, tr.measured_m_s[:, i], ".", ms=2, label="measured")
        axes[i, 0].plot(tr.time_s, tr.model_m_s[:, i], ".", ms=2, label="model (Eq. 2)")
        axes[i, 0].set_ylabel(f"Δv {name} per 0.1 s (m/s)")
        axes[i, 0].legend(fontsize=8)
        axes[i, 1].plot(tr.time_s, tr.measured_m_s[:, i] - tr.model_m_s[:, i], ".", ms=2)
        axes[i, 1].set_ylabel("residual (m/s)")
    for ax in axes.ravel():
        ax.grid(True, alpha=0.3)
    axes[-1, 0].set_xlabel("vehicle time (s)")
    axes[-1, 1].set_xlabel("vehicle time (s)")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def write_results(ident: Identification, base: Config, out_dir: Path) -> Config:
    """Write vehicle.yaml, identify.md and the plots into ``out_dir``; return the config."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    out = identified_config(base, ident)
    header = [
        "# madrc-offboard — site configuration of an identified vehicle, written by",
        f"# `madrc-offboard identify` from {', '.join(ident.flights)}.",
        "# The model below (vehicle.*, the predictor horizons, simulation.*, uncertainty.*)",
        "# is what was identified; everything else is the configuration identify flew with.",
        "# Next: `madrc-offboard tune --config vehicle.yaml --out tuned.yaml`.",
        "#",
        *[f"# {a}: {b}" for a, b, _, _ in _rows(base, ident, out)],
    ]
    (out_dir / "vehicle.yaml").write_text("\n".join(header) + "\n\n" + dump_yaml(out))
    (out_dir / "identify.md").write_text(report_markdown(base, ident, out))
    _plot_attitude(ident, out_dir / "attitude.png")
    _plot_translation(ident, out_dir / "translation.png")
    return out
