"""``madrc-offboard study``: the paper's Section 4 without MAVLink, with numbers and plots.

It flies the pure core against the pure plant (``simulate``), batch by batch —
every batch steps all its vehicles at once and draws its noise from the
configured seed, so every controller sees the same noise — and writes:

- ``results.json``: ``{scenario: {controller: {settle_s, sse_cm, overshoot_cm,
  itae, max_tilt_deg, tilt_std_deg}}}`` for the configuration given;
- ``study.json``: that, plus the robustness corners, the Gaussian-noise rerun, the
  predictor-horizon and design-choice tables, the paper reproduction with
  ``config/paper-simulation.yaml`` and the checks of the issue's claims;
- ``results.md``: the same as tables and sentences (``report.py``);
- paper-style figures (``figures.py``).
"""

from __future__ import annotations

import dataclasses
import json
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from madrc_offboard.config import Config, load_config, packaged_config_path

from . import figures
from .report import write_report
from .scenarios import (
    CONTROLLERS,
    CORNERS,
    NOMINAL,
    SCENARIO_BY_NAME,
    SCENARIOS,
    TRACKING_SCENARIOS,
    Batch,
    controller_for,
    fly,
)

Progress = Callable[[str], None]
NOMINAL_RUNS = tuple((s, NOMINAL) for s in SCENARIOS)
ROBUST_RUNS = tuple((SCENARIO_BY_NAME[name], m) for m in CORNERS for name in ("ramp_1", "step"))
HORIZONS = (1, 5, 6, 7, 8)
# Progress reports of run_study: the controllers twice (default, paper), robustness,
# Gaussian noise, horizons, the design choices, NOTES §8 and the figures.
DESIGN_CHOICES = 4
PROGRESS_STEPS = 2 * len(CONTROLLERS) + 3 + DESIGN_CHOICES + 2
VELOCITY_WINDOW_S = (0.0, 4.0)
MAX_LAG_S = 0.5


def _scores(batch: Batch, step_s: float) -> list[dict]:
    return [s.as_dict() for s in batch.scores(step_s)]


def _by_scenario(batch: Batch, step_s: float) -> dict[str, dict]:
    return {s.name: sc for (s, _), sc in zip(batch.runs, _scores(batch, step_s), strict=True)}


def _with_controller(config: Config, **changes: object) -> Config:
    return dataclasses.replace(config, controller=dataclasses.replace(config.controller, **changes))


def _with_horizontal(config: Config, **changes: object) -> Config:
    horizontal = dataclasses.replace(config.controller.horizontal, **changes)
    return _with_controller(config, horizontal=horizontal)


def _summary(scores: dict[str, dict], robust: list[dict] | None = None) -> dict:
    """The worst case of a design over the tracking scenarios (and the corners)."""
    tracking = [scores[name] for name in TRACKING_SCENARIOS]
    settles = [s["settle_s"] for s in tracking]
    result = {
        "worst_settle_s": None if None in settles else max(settles),
        "worst_sse_cm": max(s["sse_cm"] for s in scores.values()),
        "worst_overshoot_cm": max(s["overshoot_cm"] for s in tracking),
        "worst_tilt_std_deg": max(s["tilt_std_deg"] for s in tracking),
        "total_itae": round(sum(s["itae"] for s in scores.values()), 4),
    }
    if robust is not None:
        result["robust_worst_overshoot_cm"] = max(s["overshoot_cm"] for s in robust)
        result["robust_all_settle"] = all(s["settle_s"] is not None for s in robust)
    return result


def lag_s(reference: np.ndarray, signal: np.ndarray, step_s: float) -> tuple[float, float]:
    """(lag in s, RMS deviation) of ``signal`` behind ``reference`` (negative: it leads).

    The lag is the shift that minimises the mean squared difference; the RMS is
    taken at that shift, so it measures noise and shape, not delay.
    """
    max_lag = round(MAX_LAG_S / step_s)
    best = (np.inf, 0)
    n = len(reference) - 2 * max_lag
    for lag in range(-max_lag, max_lag + 1):
        shifted = signal[max_lag + lag : max_lag + lag + n]
        error = float(np.mean((shifted - reference[max_lag : max_lag + n]) ** 2))
        best = min(best, (error, lag))
    return best[1] * step_s, float(np.sqrt(best[0]))


def velocity_comparison(batch: Batch, step_s: float) -> dict:
    """Fig. 6 in numbers: each estimate's lag behind the true velocity on the unit ramp."""
    i = next(k for k, (s, _) in enumerate(batch.runs) if s.name == "ramp_1")
    start = batch.start_tick + round(VELOCITY_WINDOW_S[0] / step_s)
    stop = batch.start_tick + round(VELOCITY_WINDOW_S[1] / step_s)
    tr = batch.trace
    true = tr.velocity_ned_m_s[start:stop, i, 0]
    estimates = {
        "eso": tr.eso_velocity_m_s[start:stop, i, 0],
        "eso_predictor": tr.predicted_velocity_m_s[start:stop, i, 0],
        "kalman": tr.kalman_velocity_m_s[start:stop, i, 0],
    }
    result = {}
    for name, values in estimates.items():
        lag, rms = lag_s(true, values, step_s)
        result[name] = {"lag_s": round(lag, 3), "rms_m_s": round(rms, 4)}
    lead, _ = lag_s(estimates["eso"], estimates["eso_predictor"], step_s)
    result["predictor_lead_over_eso_s"] = round(-lead, 3)
    return result


def _fly_controllers(config: Config, progress: Progress, label: str) -> dict[str, Batch]:
    batches = {}
    for name in CONTROLLERS:
        progress(f"{label}: {name}")
        batches[name] = fly(config, controller_for(config, name), NOMINAL_RUNS)
    return batches


def _horizon_table(config: Config, progress: Progress) -> dict[str, dict]:
    """NOTES §4, decided by measurement: one batch, one horizon per group of vehicles."""
    progress("predictor horizon")
    runs_per_horizon = (
        (SCENARIO_BY_NAME["ramp_1"], NOMINAL),
        (SCENARIO_BY_NAME["step"], NOMINAL),
        *ROBUST_RUNS,
    )
    runs = runs_per_horizon * len(HORIZONS)
    base = controller_for(config, "MADRC")
    horizon = np.repeat(np.asarray(HORIZONS), len(runs_per_horizon))
    per_vehicle = np.stack(
        (horizon, horizon, np.full_like(horizon, int(base.horizon_steps[2]))), axis=1
    )
    batch = fly(config, dataclasses.replace(base, horizon_steps=per_vehicle), runs)
    scores = _scores(batch, base.step_s)
    table = {}
    width = len(runs_per_horizon)
    for j, h in enumerate(HORIZONS):
        group = scores[j * width : (j + 1) * width]
        robust = group[2:]
        table[str(h)] = {
            "ramp_1": group[0],
            "step": group[1],
            "robust_worst_overshoot_cm": max(s["overshoot_cm"] for s in robust),
            "robust_all_settle": all(s["settle_s"] is not None for s in robust),
        }
    return table


TABLE1_ESO = "Table 1 ESO gains (Eq. 14)"


def _ablations(
    config: Config, paper: Config, progress: Progress
) -> tuple[dict[str, dict], dict[str, Batch]]:
    """Each of default.yaml's departures from the paper, switched off one at a time."""
    horizontal = config.controller.horizontal
    variants = {
        "no TD acceleration feed-forward": _with_horizontal(
            config, madrc=dataclasses.replace(horizontal.madrc, accel_feedforward=0.0)
        ),
        "model attitude, not measured (Eq. 7 only)": _with_controller(
            config, use_measured_attitude=False
        ),
        "b = U1/m as modelled (no thrust effectiveness)": _with_controller(
            config, estimate_thrust_effectiveness=False
        ),
        TABLE1_ESO: _with_horizontal(config, eso=paper.controller.horizontal.eso),
    }
    results = {}
    batches = {}
    for name, variant in variants.items():
        progress(f"design choice: {name}")
        batch = fly(variant, controller_for(variant, "MADRC"), NOMINAL_RUNS + ROBUST_RUNS)
        batches[name] = batch
        scores = _scores(batch, 1.0 / config.controller.rate_hz)
        nominal = dict(zip((s.name for s in SCENARIOS), scores[: len(SCENARIOS)], strict=True))
        results[name] = {
            "scores": nominal,
            "summary": _summary(nominal, scores[len(SCENARIOS) :]),
        }
    return results, batches


def checks(results: dict, robustness: dict, paper: dict) -> list[dict]:
    """The issue's claims, each with the figures that decide it."""
    madrc = {s: results[s]["MADRC"] for s in results}
    out = []

    def claim(text: str, passed: bool, figures: str) -> None:
        out.append({"claim": text, "passed": bool(passed), "figures": figures})

    for name in TRACKING_SCENARIOS:
        limit = 3.0 if name == "ramp_0.5" else 2.5
        s = madrc[name]
        claim(
            f"MADRC {name}: settles within {limit} s, SSE ≤ 1 cm, overshoot ≤ 5 cm",
            s["settle_s"] is not None
            and s["settle_s"] <= limit
            and s["sse_cm"] <= 1.0
            and s["overshoot_cm"] <= 5.0,
            f"settle {s['settle_s']} s, SSE {s['sse_cm']} cm, overshoot {s['overshoot_cm']} cm",
        )
    d = madrc["disturbance"]
    claim("MADRC disturbance SSE ≤ 1 cm", d["sse_cm"] <= 1.0, f"SSE {d['sse_cm']} cm")
    for name in results:
        ours = results[name]["MADRC"]["itae"]
        rivals = {c: results[name][c]["itae"] for c in ("P-P", "DOB-P-P")}
        claim(
            f"MADRC ITAE below P-P and DOB-P-P on {name}",
            all(ours < v for v in rivals.values()),
            f"MADRC {ours}, " + ", ".join(f"{c} {v}" for c, v in rivals.items()),
        )
    worst = max(madrc[n]["tilt_std_deg"] for n in TRACKING_SCENARIOS)
    claim(
        "MADRC commanded tilt std ≤ 2° over the last second of every ramp and step",
        worst <= 2.0,
        f"worst {worst}°",
    )
    for label, per in robustness.items():
        for name, s in per.items():
            claim(
                f"robust {label} {name}: settles, overshoot ≤ 10 cm",
                s["settle_s"] is not None and s["overshoot_cm"] <= 10.0,
                f"settle {s['settle_s']} s, overshoot {s['overshoot_cm']} cm",
            )
    out.extend(paper["findings"])
    return out


def paper_findings(results: dict, velocity: dict, delay_s: float) -> list[dict]:
    """The paper's own claims (Section 4), measured on config/paper-simulation.yaml."""
    findings = []
    slopes = ("ramp_0.5", "ramp_1", "ramp_2", "ramp_4")
    dob = [results[s]["DOB-P-P"]["overshoot_cm"] for s in slopes]
    madrc = [results[s]["MADRC"]["overshoot_cm"] for s in slopes]
    findings.append(
        {
            "claim": "paper: DOB-P-P's overshoot grows with the slope while MADRC's stays small "
            "(Figs. 4–5)",
            "passed": dob[-1] > dob[0] and max(madrc) < min(dob[1:]),
            "figures": "DOB-P-P "
            + " / ".join(f"{v}" for v in dob)
            + " cm; MADRC "
            + " / ".join(f"{v}" for v in madrc)
            + " cm at 0.5 / 1 / 2 / 4 m/s",
            "figure": "paper_fig4_dobpp_ramps.png, paper_fig5_madrc_ramps.png",
        }
    )
    adrc = results["ramp_1"]["ADRC"]["overshoot_cm"]
    ours = results["ramp_1"]["MADRC"]["overshoot_cm"]
    findings.append(
        {
            "claim": "paper: classic ADRC overshoots more than MADRC on the unit ramp (Fig. 8)",
            "passed": adrc > ours,
            "figures": f"ADRC {adrc} cm, MADRC {ours} cm",
            "figure": "paper_fig8_adrc.png",
        }
    )
    lead = velocity["predictor_lead_over_eso_s"]
    findings.append(
        {
            "claim": f"paper: the ESO/predictor's velocity leads the ESO's by about the input "
            f"delay τ = {delay_s} s (Fig. 6)",
            "passed": abs(lead - delay_s) <= 0.5 * delay_s,
            "figures": f"lead {lead} s; lags behind the true velocity: ESO "
            f"{velocity['eso']['lag_s']} s, ESO/predictor "
            f"{velocity['eso_predictor']['lag_s']} s, Kalman {velocity['kalman']['lag_s']} s",
            "figure": "paper_fig6_velocity.png",
        }
    )
    pp = results["disturbance"]["P-P"]["sse_cm"]
    findings.append(
        {
            "claim": "paper: P-P cannot hold 2 % (2 cm) under the 0.5 m/s² disturbance (Fig. 9)",
            "passed": pp > 2.0,
            "figures": f"P-P SSE {pp} cm; "
            f"DOB-P-P {results['disturbance']['DOB-P-P']['sse_cm']} cm; "
            f"MADRC {results['disturbance']['MADRC']['sse_cm']} cm",
            "figure": "paper_fig9_disturbance.png",
        }
    )
    return findings


def _figures(
    batches: dict[str, Batch], extra: dict[str, Batch], out: Path, prefix: str, title: str
) -> list[str]:
    paths = [
        figures.unit_ramp(batches, out / f"{prefix}fig3_unit_ramp.png", title),
        figures.slopes(
            batches["DOB-P-P"],
            out / f"{prefix}fig4_dobpp_ramps.png",
            f"{title}: DOB-P-P, ramps and step (Fig. 4)",
        ),
        figures.slopes(
            batches["MADRC"],
            out / f"{prefix}fig5_madrc_ramps.png",
            f"{title}: MADRC, ramps and step (Fig. 5)",
        ),
        figures.velocity(batches["MADRC"], out / f"{prefix}fig6_velocity.png", title),
        figures.attitude_command(
            {**batches, **extra}, out / f"{prefix}fig7_attitude_command.png", title
        ),
        figures.compare(
            {n: batches[n] for n in ("MADRC", "ADRC")},
            "ramp_1",
            out / f"{prefix}fig8_adrc.png",
            f"{title}: MADRC vs classic ADRC (Fig. 8)",
        ),
        figures.compare(
            batches,
            "disturbance",
            out / f"{prefix}fig9_disturbance.png",
            f"{title}: 0.5 m/s² disturbance (Fig. 9)",
        ),
    ]
    return [p.name for p in paths]


def run_study(config_path: str | Path | None, out_dir: Path, progress: Progress) -> dict:
    """Run everything, write the files, return study.json's content."""
    started = time.perf_counter()
    config = load_config(config_path)
    paper_config = load_config(packaged_config_path("paper-simulation.yaml"))
    step_s = 1.0 / config.controller.rate_hz
    out_dir.mkdir(parents=True, exist_ok=True)

    batches = _fly_controllers(config, progress, "scenarios")
    results = {
        s.name: {name: _by_scenario(b, step_s)[s.name] for name, b in batches.items()}
        for s in SCENARIOS
    }

    progress("robustness corners")
    robust_batch = fly(config, controller_for(config, "MADRC"), ROBUST_RUNS)
    robustness: dict[str, dict] = {}
    for (scenario, mismatch), sc in zip(
        robust_batch.runs, _scores(robust_batch, step_s), strict=True
    ):
        robustness.setdefault(mismatch.label, {})[scenario.name] = sc

    progress("Gaussian noise")
    gaussian_config = dataclasses.replace(
        config, simulation=dataclasses.replace(config.simulation, noise_distribution="gaussian")
    )
    gaussian = _by_scenario(
        fly(gaussian_config, controller_for(gaussian_config, "MADRC"), NOMINAL_RUNS), step_s
    )

    horizon = _horizon_table(config, progress)
    ablations, ablation_batches = _ablations(config, paper_config, progress)

    paper_batches = _fly_controllers(paper_config, progress, "paper (Table 1, no tilt limit)")
    paper_results = {
        s.name: {name: _by_scenario(b, step_s)[s.name] for name, b in paper_batches.items()}
        for s in SCENARIOS
    }
    paper_velocity = velocity_comparison(paper_batches["MADRC"], step_s)
    paper = {
        "results": paper_results,
        "velocity": paper_velocity,
        "findings": paper_findings(
            paper_results, paper_velocity, paper_config.vehicle.attitude_delay_s
        ),
    }

    progress("NOTES §8: Table 1 gains under a 30° tilt limit")
    limited = dataclasses.replace(
        paper_config, limits=dataclasses.replace(paper_config.limits, tilt_max_deg=30.0)
    )
    quiet = dataclasses.replace(
        limited,
        simulation=dataclasses.replace(
            limited.simulation, position_noise_m=0.0, attitude_noise_rad=0.0
        ),
    )
    notes8 = {
        label: _by_scenario(fly(c, controller_for(c, "MADRC"), NOMINAL_RUNS), step_s)
        for label, c in (("paper's", limited), ("none", quiet))
    }

    progress("figures")
    figure_names = _figures(
        batches, {"MADRC, Table 1 ESO": ablation_batches[TABLE1_ESO]}, out_dir, "", "default.yaml"
    )
    figure_names.append(
        figures.robustness(robust_batch, out_dir / "robustness.png", "MADRC, model mismatch").name
    )
    figure_names += _figures(paper_batches, {}, out_dir, "paper_", "paper-simulation.yaml")

    tilt_std = {
        name: {s: results[s][name]["tilt_std_deg"] for s in TRACKING_SCENARIOS}
        for name in CONTROLLERS
    }
    tilt_std[f"MADRC, {TABLE1_ESO}"] = {
        s: ablations[TABLE1_ESO]["scores"][s]["tilt_std_deg"] for s in TRACKING_SCENARIOS
    }
    study = {
        "config": str(config_path) if config_path else "(packaged) default.yaml",
        "results": results,
        "tilt_std_deg": tilt_std,
        "robustness": robustness,
        "gaussian_noise": {"MADRC": gaussian},
        "predictor_horizon": horizon,
        "design_choices": {
            "default": {
                "summary": _summary(
                    {s: results[s]["MADRC"] for s in results},
                    [sc for per in robustness.values() for sc in per.values()],
                )
            },
            **ablations,
        },
        "velocity": velocity_comparison(batches["MADRC"], step_s),
        "paper": paper,
        "notes8_table1_with_tilt_limit": notes8,
        "figures": figure_names,
    }
    study["checks"] = checks(results, robustness, paper)
    study["elapsed_s"] = round(time.perf_counter() - started, 2)

    (out_dir / "results.json").write_text(json.dumps(results, indent=2) + "\n")
    (out_dir / "study.json").write_text(json.dumps(study, indent=2) + "\n")
    write_report(study, out_dir / "results.md")
    return study
