"""results.md: the study's tables and the sentences that read them.

Every number here comes from ``study.json``; the sentences that compare with the
paper are written around the measured values, not in place of them.
"""

from __future__ import annotations

from pathlib import Path

from .scenarios import CONTROLLERS, DISTURBANCE_M_S2, PREROLL_S, SCORED_S, TRACKING_SCENARIOS

METRICS = (
    ("settle_s", "settle (s)"),
    ("sse_cm", "SSE (cm)"),
    ("overshoot_cm", "overshoot (cm)"),
    ("itae", "ITAE"),
    ("max_tilt_deg", "max tilt (°)"),
    ("tilt_std_deg", "tilt std (°)"),
)


def _cell(value: object) -> str:
    if value is None:
        return "—"
    if isinstance(value, bool):
        return "yes" if value else "**no**"
    if isinstance(value, float):
        return f"{value:.3g}" if abs(value) < 100 else f"{value:.0f}"
    return str(value)


def _table(header: list[str], rows: list[list[object]]) -> list[str]:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(_cell(v) for v in row) + " |" for row in rows]
    return [*lines, ""]


def _scenario_table(results: dict) -> list[str]:
    rows = []
    for scenario, per in results.items():
        for controller in CONTROLLERS:
            s = per[controller]
            rows.append([scenario, controller, *(s[key] for key, _ in METRICS)])
    return _table(["scenario", "controller", *(label for _, label in METRICS)], rows)


def _summary_table(designs: dict[str, dict]) -> list[str]:
    header = [
        "design",
        "worst settle (s)",
        "worst SSE (cm)",
        "worst overshoot (cm)",
        "worst tilt std (°)",
        "total ITAE",
        "corners: worst overshoot (cm)",
        "corners: all settle",
    ]
    rows = []
    for name, entry in designs.items():
        s = entry["summary"]
        rows.append(
            [
                name,
                s["worst_settle_s"],
                s["worst_sse_cm"],
                s["worst_overshoot_cm"],
                s["worst_tilt_std_deg"],
                s["total_itae"],
                s.get("robust_worst_overshoot_cm"),
                s.get("robust_all_settle"),
            ]
        )
    return _table(header, rows)


def _paper_differences(study: dict) -> list[str]:
    paper = study["paper"]["results"]
    ours = study["results"]
    madrc = {s: paper[s]["MADRC"] for s in paper}
    settled = [
        s
        for s in TRACKING_SCENARIOS
        if madrc[s]["settle_s"] is not None and madrc[s]["settle_s"] <= 2.5
    ]
    worst_settle = max((madrc[s]["settle_s"] or float("inf")) for s in TRACKING_SCENARIOS)
    worst_sse = max(madrc[s]["sse_cm"] for s in TRACKING_SCENARIOS)
    tilt = max(madrc[s]["tilt_std_deg"] for s in TRACKING_SCENARIOS)
    ours_tilt = max(ours[s]["MADRC"]["tilt_std_deg"] for s in TRACKING_SCENARIOS)
    dob4 = paper["ramp_4"]["DOB-P-P"]
    dob1, madrc1 = paper["ramp_1"]["DOB-P-P"], paper["ramp_1"]["MADRC"]
    lead = study["paper"]["velocity"]["predictor_lead_over_eso_s"]
    worst_text = "never, within the run" if worst_settle == float("inf") else f"{worst_settle} s"
    sse_text = "inside" if worst_sse <= 2.0 else "outside"
    quiet = study["notes8_table1_with_tilt_limit"]["none"]
    quiet_text = (
        "without noise the same gains settle every scenario"
        if all(quiet[s]["settle_s"] is not None for s in TRACKING_SCENARIOS)
        else "even without noise the same gains do not settle every scenario"
    )
    dob_settle = (
        "does not settle within the run either"
        if dob4["settle_s"] is None
        else f"settles after {dob4['settle_s']} s, unlike the paper's"
    )
    return [
        f"- **Settling.** The paper: MADRC settles in < 2.5 s with < 2 % error on every slope. "
        f"With Table 1 we settle (2 cm band) within 2.5 s in {len(settled)} of "
        f"{len(TRACKING_SCENARIOS)} ramp/step scenarios (worst {worst_text}); the worst SSE is "
        f"{worst_sse} cm, {sse_text} the paper's 2 % (2 cm). What keeps it out of the band is "
        f"the wobble Table 1's observer causes (next point): {quiet_text}, even under a 30° "
        f"tilt limit (NOTES §8 section).",
        f"- **Command smoothness.** Table 1's observer (Eq. 14, poles near 23 and 11 rad/s) "
        f"passes the position noise into the command: tilt std up to {tilt}° over the last "
        f"second, against {ours_tilt}° with default.yaml. The paper's Fig. 7 shows a smooth "
        f"MADRC command; with its stated noise amplitudes we cannot reproduce that with its "
        f"gains, which is why default.yaml moves the observer poles (design-choice table).",
        f"- **DOB-P-P on the unit ramp.** The paper (Fig. 3) finds it nearly the same as "
        f"MADRC, both being tuned by ITAE on that ramp. With Table 1's k_cp = 2.5, k_cd = 4 "
        f"and the Kalman filter's velocity we measure {dob1['overshoot_cm']} cm overshoot "
        f"and ITAE {dob1['itae']} (MADRC: {madrc1['overshoot_cm']} cm, {madrc1['itae']}): "
        f"the P-P cascade has no prediction, and 0.2 s of delay and lag in its inner loop "
        f"leave it lightly damped. The paper does not say which velocity its DOB-P-P used.",
        f"- **DOB-P-P at 4 m/s.** The paper reports oscillations that never settle; we measure "
        f"{dob4['overshoot_cm']} cm overshoot, and it {dob_settle}. Its DOB estimate is the "
        f"running mean of Eq. 31, clipped to M_w = 0.5 m/s² (our reading, NOTES §3), which "
        f"limits how far it can wind up; the paper does not say how it bounds ŵ.",
        f"- **Prediction.** The ESO/predictor leads the ESO by {lead} s; the paper's Fig. 6 "
        f"shows a lead of about the 0.12 s input delay without a number. Our horizon counts "
        f"from the measurement instant (NOTES §4), so H = 6 predicts 0.12 s ahead of the "
        f"sample, and the ESO itself already lags the true velocity (velocity table).",
        "- **Units of the noise.** The paper gives noise *amplitudes*; we draw uniform noise "
        "on ±amplitude (its 'amplified up to 0.25 m/s' is 0.005 m / 0.02 s, a peak). The "
        "Gaussian reading (std = amplitude) is harsher; default.yaml's results under it are "
        "in their own table.",
    ]


def write_report(study: dict, path: Path) -> None:
    results = study["results"]
    lines = [
        "# madrc-offboard study — results",
        "",
        f"Configuration: `{study['config']}`. Produced by `madrc-offboard study` in "
        f"{study['elapsed_s']} s.",
        "",
        f"Every run hovers {PREROLL_S:g} s at (0, 0, −1) m NED, then the reference starts; the "
        f"scores cover the {SCORED_S:g} s from there, on the simulated vehicle's true position. "
        f"Ramps move 1 m north at the given speed, `step` jumps 1 m, `disturbance` is the unit "
        f"ramp with a constant {DISTURBANCE_M_S2} m/s² push north from the start. Settling: "
        f"until the position stays within 2 cm of the goal; SSE: mean |error| over the last "
        f"second; tilt std: √(var φ* + var θ*) of the command over the last second. Every "
        f"controller flies through the same noise (configured seed). MADRC uses the "
        f"ESO/predictor, ADRC the plain ESO, P-P and DOB-P-P the Kalman filter, as in the paper.",
        "",
        "## Scenarios",
        "",
        *_scenario_table(results),
        "## Checks",
        "",
    ]
    for check in study["checks"]:
        mark = "✅" if check["passed"] else "❌"
        lines.append(f"- {mark} {check['claim']} — {check['figures']}")
    lines += ["", "## Command smoothness (Fig. 7): tilt std over the last second (°)", ""]
    tilt = study["tilt_std_deg"]
    lines += _table(
        ["controller", *TRACKING_SCENARIOS],
        [[name, *(per[s] for s in TRACKING_SCENARIOS)] for name, per in tilt.items()],
    )
    lines += [
        "## Robustness: MADRC with the plant's T, τ and mass off the model",
        "",
        "The controller keeps the identified model (T = 0.08 s, τ = 0.12 s, 0.69 kg); the "
        "simulated vehicle does not. Figure: robustness.png.",
        "",
    ]
    rows = []
    for label, per in study["robustness"].items():
        ramp, step = per["ramp_1"], per["step"]
        rows.append(
            [
                label,
                ramp["settle_s"],
                ramp["overshoot_cm"],
                ramp["sse_cm"],
                step["settle_s"],
                step["overshoot_cm"],
                step["sse_cm"],
                max(ramp["max_tilt_deg"], step["max_tilt_deg"]),
            ]
        )
    lines += _table(
        [
            "plant",
            "ramp_1 settle (s)",
            "ramp_1 overshoot (cm)",
            "ramp_1 SSE (cm)",
            "step settle (s)",
            "step overshoot (cm)",
            "step SSE (cm)",
            "max tilt (°)",
        ],
        rows,
    )
    lines += [
        "## Gaussian noise (std = the paper's amplitudes): MADRC",
        "",
        *_table(
            ["scenario", *(label for _, label in METRICS)],
            [
                [s, *(v[key] for key, _ in METRICS)]
                for s, v in study["gaussian_noise"]["MADRC"].items()
            ],
        ),
        "## Decisions on NOTES.md's open points",
        "",
        "**Predictor horizon (NOTES §4), by measurement.** H counts from the measurement "
        "instant k: the law acts on x̂(k+H). H = 1 is the plain ESO; Eq. 15 (N_L − 1 roll-out "
        "steps after the ESO update) is H = N_L = 6; H = N_L + 1 = 7 is the last instant "
        "fully determined by commands already sent. The roll-out starts from the corrected "
        "ESO state, which holds the newest sample. Same seed, default.yaml otherwise:",
        "",
    ]
    rows = []
    for h, entry in study["predictor_horizon"].items():
        ramp, step = entry["ramp_1"], entry["step"]
        rows.append(
            [
                h,
                ramp["settle_s"],
                ramp["overshoot_cm"],
                ramp["itae"],
                ramp["tilt_std_deg"],
                step["settle_s"],
                step["overshoot_cm"],
                entry["robust_worst_overshoot_cm"],
                entry["robust_all_settle"],
            ]
        )
    lines += _table(
        [
            "H",
            "ramp_1 settle (s)",
            "ramp_1 overshoot (cm)",
            "ramp_1 ITAE",
            "ramp_1 tilt std (°)",
            "step settle (s)",
            "step overshoot (cm)",
            "corners: worst overshoot (cm)",
            "corners: all settle",
        ],
        rows,
    )
    lines += [
        "**default.yaml's departures from the paper, each switched off in turn** (nominal "
        "scenarios, then the eight mismatch corners on ramp_1 and step):",
        "",
        *_summary_table(study["design_choices"]),
        "Other points: §1 fhan uses (a0 − d)/2 (tests pin the time-optimal step); §2 the β's "
        "multiply e and fal directly; §3 δ is the law's fal δ, d the ESO's, M_w bounds the DOB's "
        "|ŵ|; §5–6 the altitude channel is the same TD + ESO/predictor + cascade on the thrust, "
        "its predictor rolling the N_U = 2 delayed thrust commands (H = 2); §7 everything is "
        "NED/FRD (DESIGN.md); §8 the limits act in the inversion, the ESO, the predictor and the "
        "DOB see the commands actually sent, and r0 is refused above g·tan(tilt_max).",
        "",
        "## Velocity estimates on the unit ramp (Fig. 6)",
        "",
        "Lag behind the true velocity (the shift that best aligns them) and the RMS deviation "
        "left at that shift.",
        "",
    ]
    for title, velocity in (
        ("default.yaml", study["velocity"]),
        ("paper-simulation.yaml", study["paper"]["velocity"]),
    ):
        lines += [
            f"{title}: the ESO/predictor leads the ESO by "
            f"{velocity['predictor_lead_over_eso_s']} s.",
            "",
        ]
        lines += _table(
            ["estimate", "lag (s)", "RMS (m/s)"],
            [
                [n, velocity[n]["lag_s"], velocity[n]["rms_m_s"]]
                for n in ("eso", "eso_predictor", "kalman")
            ],
        )
    lines += [
        "## The paper's own findings, with config/paper-simulation.yaml (no tilt limit)",
        "",
        *_scenario_table(study["paper"]["results"]),
    ]
    for finding in study["paper"]["findings"]:
        mark = "✅" if finding["passed"] else "❌"
        lines.append(f"- {mark} {finding['claim']}: {finding['figures']} ({finding['figure']}).")
    lines += ["", "### Where our numbers differ from the paper's, and why", ""]
    lines += _paper_differences(study)
    notes8 = study["notes8_table1_with_tilt_limit"]
    lines += [
        "",
        "## NOTES §8: Table 1's gains under a 30° tilt limit",
        "",
        "NOTES.md warns that Table 1's gains with r0 = 2.5 can fall into a limit cycle on a "
        "step once the tilt is limited. With the limits handled as above (saturated commands "
        "rolled out, clipped in the inversion), MADRC with paper-simulation.yaml and a 30° "
        "limit, with the paper's noise and without any (a limit cycle would show without "
        "noise too; chatter from noise would not):",
        "",
    ]
    rows = []
    for noise, per in notes8.items():
        rows += [[s, noise, *(v[key] for key, _ in METRICS)] for s, v in per.items()]
    lines += [
        *_table(["scenario", "noise", *(label for _, label in METRICS)], rows),
        "## Figures",
        "",
        *(f"- {name}" for name in study["figures"]),
        "",
    ]
    path.write_text("\n".join(lines))
