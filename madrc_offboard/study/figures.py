"""Paper-style figures of the study (Figs. 3–9 and the robustness corners), as PNG."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from .scenarios import Batch

NORTH = 0


def _time(batch: Batch) -> np.ndarray:
    return batch.trace.time_s - batch.trace.time_s[batch.start_tick]


def _index(batch: Batch, scenario: str, mismatch_label: str | None = None) -> int:
    for i, (s, m) in enumerate(batch.runs):
        if s.name == scenario and (mismatch_label is None or m.label == mismatch_label):
            return i
    raise KeyError(scenario)


def _save(fig: plt.Figure, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def _finish(ax: plt.Axes, ylabel: str) -> None:
    ax.set_xlabel("time since the reference started (s)")
    ax.set_ylabel(ylabel)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)


def unit_ramp(batches: dict[str, Batch], path: Path, title: str) -> Path:
    """Fig. 3: MADRC and DOB-P-P on the unit ramp, with the TD and the prediction."""
    madrc, dob = batches["MADRC"], batches["DOB-P-P"]
    i = _index(madrc, "ramp_1")
    t = _time(madrc)
    tr = madrc.trace
    fig, ax = plt.subplots(figsize=(8, 4.5))
    ax.plot(t, tr.reference_ned_m[:, i, NORTH], "k--", label="raw reference")
    ax.plot(t, tr.td_position_m[:, i, NORTH], label="TD x1*")
    ax.plot(t, tr.predicted_position_m[:, i, NORTH], label="ESO/predictor ẑ1")
    ax.plot(t, tr.position_ned_m[:, i, NORTH], label="MADRC")
    ax.plot(t, dob.trace.position_ned_m[:, i, NORTH], label="DOB-P-P")
    ax.set_xlim(-0.5, 6)
    ax.set_title(f"{title}: unit ramp (Fig. 3)")
    _finish(ax, "north (m)")
    return _save(fig, path)


def slopes(batch: Batch, path: Path, title: str) -> Path:
    """Figs. 4–5: one controller on every ramp slope and the step."""
    t = _time(batch)
    fig, ax = plt.subplots(figsize=(8, 4.5))
    for i, (scenario, _) in enumerate(batch.runs):
        if scenario.disturbance_m_s2:
            continue
        (line,) = ax.plot(t, batch.trace.position_ned_m[:, i, NORTH], label=scenario.name)
        ax.plot(
            t, batch.trace.reference_ned_m[:, i, NORTH], "--", color=line.get_color(), alpha=0.4
        )
    ax.set_xlim(-0.5, 8)
    ax.set_title(title)
    _finish(ax, "north (m)")
    return _save(fig, path)


def velocity(batch: Batch, path: Path, title: str) -> Path:
    """Fig. 6: the velocity seen by the ESO, the ESO/predictor and the Kalman filter."""
    i = _index(batch, "ramp_1")
    t = _time(batch)
    tr = batch.trace
    fig, ax = plt.subplots(figsize=(8, 4.5))
    ax.plot(t, tr.velocity_ned_m_s[:, i, NORTH], "k", lw=2, label="true")
    ax.plot(t, tr.eso_velocity_m_s[:, i, NORTH], label="ESO z2")
    ax.plot(t, tr.predicted_velocity_m_s[:, i, NORTH], label="ESO/predictor ẑ2")
    ax.plot(t, tr.kalman_velocity_m_s[:, i, NORTH], label="Kalman filter", alpha=0.7)
    ax.set_xlim(-0.5, 4)
    ax.set_title(f"{title}: velocity on the unit ramp (Fig. 6)")
    _finish(ax, "north velocity (m/s)")
    return _save(fig, path)


def attitude_command(batches: dict[str, Batch], path: Path, title: str) -> Path:
    """Fig. 7: the pitch command on the unit ramp, per controller."""
    fig, ax = plt.subplots(figsize=(8, 4.5))
    for name, batch in batches.items():
        i = _index(batch, "ramp_1")
        ax.plot(
            _time(batch), np.degrees(batch.trace.command_pitch_rad[:, i]), label=name, alpha=0.8
        )
    ax.set_xlim(-0.5, 8)
    ax.set_title(f"{title}: pitch command, unit ramp (Fig. 7)")
    _finish(ax, "pitch command (deg)")
    return _save(fig, path)


def compare(batches: dict[str, Batch], scenario: str, path: Path, title: str) -> Path:
    """Figs. 8–9: several controllers on one scenario."""
    fig, ax = plt.subplots(figsize=(8, 4.5))
    first = next(iter(batches.values()))
    i = _index(first, scenario)
    t = _time(first)
    ax.plot(t, first.trace.reference_ned_m[:, i, NORTH], "k--", label="raw reference")
    for name, batch in batches.items():
        ax.plot(_time(batch), batch.trace.position_ned_m[:, i, NORTH], label=name)
    ax.axhspan(0.98, 1.02, color="green", alpha=0.1, label="±2 cm")
    ax.set_xlim(-0.5, 8)
    ax.set_title(title)
    _finish(ax, "north (m)")
    return _save(fig, path)


def robustness(batch: Batch, path: Path, title: str) -> Path:
    """MADRC on the unit ramp and the step with the plant's T, τ and mass off."""
    t = _time(batch)
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.5), sharey=True)
    for ax, name in zip(axes, ("ramp_1", "step"), strict=True):
        for i, (scenario, mismatch) in enumerate(batch.runs):
            if scenario.name == name:
                ax.plot(t, batch.trace.position_ned_m[:, i, NORTH], label=mismatch.label)
        ax.axhspan(0.98, 1.02, color="green", alpha=0.1)
        ax.set_xlim(-0.5, 8)
        ax.set_title(f"{title}: {name}")
        _finish(ax, "north (m)")
    return _save(fig, path)
