"""Write config/*.yaml from the schema: every field with its meaning, unit, range and source.

How the three packaged configuration files were produced; run it after changing a
default or adding a field (``python tools/write_configs.py``), then review the diff.
tests/test_config.py checks that default.yaml equals the code's defaults and that
every field is written out with its comment.
"""

import dataclasses
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from madrc_offboard import config as C
from madrc_offboard.schema import dump_yaml


def R(obj, **kw):
    return dataclasses.replace(obj, **kw)


def write(name, cfg, header):
    (Path(__file__).resolve().parents[1] / "config" / name).open("w").write(
        header.strip() + "\n\n" + dump_yaml(cfg)
    )


d = C.Config()
write(
    "default.yaml",
    d,
    """
# madrc-offboard — default configuration: our best tuning for a Hummingbird-class
# quadrotor (0.69 kg), with a 30° tilt limit.
#
# Every line: value  # meaning [unit] allowed range; where in the paper.
# Differences from the paper's Table 1, and why (measured by `madrc-offboard study`,
# see its results.md):
# - ESO gains put Eq. 13's linear region at poles 8, 8 and 2 rad/s
#   (control.eso.eso_gains_from_poles) instead of Eq. 14's ~23 and 11 rad/s: with the
#   paper's position noise Table 1's observer makes the tilt command chatter by many
#   degrees; these track as well with a tilt std well under 2°.
# - k_p = 2, k_v = 5, α_p = 0.75, δ = 0.2 m and r0 = 2 m/s²: a cascade that stays
#   damped with T and τ off by ±30 % and the mass by ±20 %.
# - The TD's acceleration is fed forward (accel_feedforward = 1), the predictor starts
#   from the measured attitude (Eq. 8) and looks 8 steps (N_L + 2) ahead, and the
#   thrust shortfall seen by the altitude ESO corrects b = U1/m.
# Found by sweeping these parameters over the study's scenarios and mismatch corners
# (several noise seeds, uniform and Gaussian); the study's design-choice and horizon
# tables show what each choice buys.
""",
)


def paper_controller(eso, madrc, adrc, pp):
    """The paper's horizontal channel (Tables 1 and 2 differ only in these gains): its TD
    r0, Eq. 15's horizon, b = U1/m as modelled; the rest of default.yaml's controller."""
    return R(
        d.controller,
        use_measured_attitude=True,
        estimate_thrust_effectiveness=False,
        horizontal=R(
            d.controller.horizontal,
            td=C.TdConfig(r0_m_s2=2.5),
            eso=eso,
            predictor=C.PredictorConfig(horizon_steps=6),
            madrc=madrc,
            adrc=adrc,
            pp=pp,
        ),
    )


pc = paper_controller(
    eso=C.EsoConfig(beta1=1.0, beta2=3.54, beta3=8.75, alpha1=0.5, alpha2=0.25, delta_m=0.04),
    madrc=C.MadrcConfig(kp=6.0, kv=6.0, alpha_p=0.75, delta_m=0.1, accel_feedforward=0.0),
    adrc=C.AdrcConfig(kp=1.2, kd=5.1, alpha_p=0.75, alpha_d=1.0, delta_m=0.1),
    pp=C.PpConfig(kcp=2.5, kcd=4.0, disturbance_bound_m_s2=0.5),
)
write(
    "paper-simulation.yaml",
    R(d, limits=C.LimitsConfig(tilt_max_deg=89.0, thrust_min=0.0, thrust_max=1.0), controller=pc),
    """
# madrc-offboard — the paper's simulation parameters (Table 1, Section 4).
#
# Faithful to the paper: no tilt limit (89° never binds: full thrust cannot hold
# altitude beyond ~76°), the full thrust range, Eq. 14's ESO gains, Eq. 29 without
# feed-forward, Eq. 15's horizon (N_L − 1 roll-out steps after the ESO update = 6),
# b = U1/m as modelled. The ADRC gains are Section 4's ITAE-tuned k_p = 1.2, k_d = 5.1.
# The paper controls x and y only; the altitude channel is ours (NOTES.md §6).
# Not meant for flight: see config/default.yaml.
""",
)
ec = paper_controller(
    eso=C.EsoConfig(beta1=1.0, beta2=5.0, beta3=0.8, alpha1=0.5, alpha2=0.25, delta_m=0.04),
    madrc=C.MadrcConfig(kp=2.0, kv=5.0, alpha_p=0.9, delta_m=0.04, accel_feedforward=0.0),
    adrc=C.AdrcConfig(kp=2.0, kd=5.0, alpha_p=0.9, alpha_d=1.0, delta_m=0.04),
    pp=C.PpConfig(kcp=2.0, kcd=3.5, disturbance_bound_m_s2=0.5),
)
write(
    "paper-experiment.yaml",
    R(d, controller=ec),
    """
# madrc-offboard — the paper's experimental parameters (Table 2, Section 5).
#
# Table 2 as printed, with a 30° tilt limit (a real vehicle needs one; the paper
# states none). The classic ADRC of the experiments (Fig. 18) has no single
# printed gain pair: "α_p, α_d and δ the same as the MADRC, several values for k_p
# and k_v" — we use Table 2's k_p = 2 and k_v = 5 as its k_p and k_d.
# The altitude channel is ours (NOTES.md §6).
""",
)
