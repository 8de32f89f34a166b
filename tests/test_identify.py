"""identify's fit (madrc_offboard/identify): exact model pieces, and recovery of emulated
vehicles it was not told about, from the logs of real flights (fly + lockstep emulator)."""

from __future__ import annotations

import math
from concurrent.futures import ThreadPoolExecutor
from dataclasses import replace

import numpy as np
import pytest
from flights import fly_mission

from madrc_offboard.config import load_config
from madrc_offboard.identify import fit, report
from sim_bridge import plant

# Sine and steps at the conservative gains (core.conservative): every vehicle below flies it
# damped; what identify's own excitation adds is tested with its flight.
MISSION = """takeoff_altitude: 1.0
segments:
  - hold: {duration: 2.0}
  - sine: {axis: x, amplitude: 0.4, omega: 2.0, periods: 4}
  - step: {to: [0.3, 0.3, -1.0]}
  - hold: {duration: 3.0}
  - step: {to: [0.0, 0.0, -1.3]}
  - hold: {duration: 2.0}
  - step: {to: [0.0, 0.0, -0.8]}
  - hold: {duration: 2.0}
land: true
"""
CONSERVATIVE = "controller: {horizontal: {td: {r0_m_s2: 1.0}, madrc: {kp: 1.0, kv: 3.0}}}\n"

# identify's own flight covers the family (test_identify_flight.py); here, logs of
# ordinary flights (`identify LOG_DIR`): the low and the high corner of the ranges
FAMILY = (
    dict(T=0.05, tau=0.06, mass=0.69 * 0.7, drag=0.0, yaw=0.0),
    dict(T=0.20, tau=0.25, mass=0.69 * 1.3, drag=0.4, yaw=90.0),
)


def scenario_yaml(v: dict) -> str:
    return (
        f"vehicle: {{attitude_time_constant_s: {v['T']}, attitude_delay_s: {v['tau']}, "
        f"mass_kg: {v['mass']}, linear_drag_per_s: {v['drag']}}}\n"
        f"initial: {{yaw_deg: {v['yaw']}}}\n"
    )


def test_lag_delay_response_is_eq6_exactly():
    """A unit step at t = 0 through 1/(Ts+1)·e^(−τs): 1 − e^(−(t−τ)/T) after τ, 0 before."""
    command_time = np.arange(0.0, 1.0, 0.02)
    command = np.ones_like(command_time)
    query = np.linspace(0.0, 0.9, 200)
    y = fit.lag_delay_response(command_time, command, 0.1, 0.05, 0.0, query)
    expected = np.where(query > 0.05, 1.0 - np.exp(-(query - 0.05) / 0.1), 0.0)
    assert np.max(np.abs(y - expected)) < 1e-12


def test_a_directory_without_logs_is_refused_by_name(tmp_path):
    with pytest.raises(fit.IdentifyError, match=r"no control\.csv"):
        fit.load_flight(tmp_path)


def test_identify_fits_the_logs_of_ordinary_flights(tmp_path, capsys):
    """Two vehicles the controller's model does not know, flown on a sine and steps (no
    excitation): T and τ within 10 %, hover thrust within 3 %, drag within 25 % (0.03 /s
    where it is 0) — issue 8's bounds — and the noise levels."""

    def one(index: int):
        directory = tmp_path / f"vehicle{index}"
        directory.mkdir()
        flight = fly_mission(
            directory, MISSION, scenario=scenario_yaml(FAMILY[index]), config=CONSERVATIVE
        )
        assert flight.returncode == 0, flight.stderr[-2000:]
        return flight

    with ThreadPoolExecutor(2) as pool:
        flights = list(pool.map(one, range(len(FAMILY))))
    config = load_config(None)
    for index, (truth, flight) in enumerate(zip(FAMILY, flights, strict=True)):
        ident = fit.identify_flights([flight.log_directory], config)
        hover = float(plant.PlantParams(mass_kg=truth["mass"]).hover_thrust()[0])
        errors = {
            "T": ident.time_constant_s.value / truth["T"] - 1.0,
            "tau": ident.delay_s.value / truth["tau"] - 1.0,
            "hover": ident.hover_thrust.value / hover - 1.0,
            "drag": ident.translation.drag_per_s.value - truth["drag"],
        }
        with capsys.disabled():
            print(
                f"\nvehicle {index} {truth}: T {ident.time_constant_s:.4f} "
                f"({errors['T']:+.1%}), τ {ident.delay_s:.4f} ({errors['tau']:+.1%}), hover "
                f"{ident.hover_thrust.value:.4f} ({errors['hover']:+.2%}), drag "
                f"{ident.translation.drag_per_s:.4f}, τ_U "
                f"{ident.translation.thrust_delay_s.value:.4f} s"
            )
        assert abs(errors["T"]) < 0.10 and abs(errors["tau"]) < 0.10
        assert abs(errors["hover"]) < 0.03
        assert abs(errors["drag"]) < max(0.25 * truth["drag"], 0.03)
        assert ident.translation.thrust_delay_s.value == pytest.approx(0.04, abs=0.005)
        # the emulator's noise: uniform ±0.005 m (std 2.9 mm), ±0.02 rad (std 11.5 mrad)
        assert ident.position_noise_m == pytest.approx(0.005 / math.sqrt(3), rel=0.2)
        assert ident.attitude_noise_rad == pytest.approx(0.02 / math.sqrt(3), rel=0.3)

        out = report.write_results(ident, config, tmp_path / f"identified{index}")
        written = load_config(tmp_path / f"identified{index}" / "vehicle.yaml")
        assert written == out
        assert written.vehicle.mass_kg == pytest.approx(truth["mass"], rel=0.03)
        # N_L + 2 of the written delay (τ = 0.25 s is 12.5 periods: either side is right)
        delay_steps = round(written.vehicle.attitude_delay_s / 0.02)
        assert abs(delay_steps - truth["tau"] / 0.02) <= 0.5 + 1e-9
        assert written.controller.horizontal.predictor.horizon_steps == delay_steps + 2
        assert written.vehicle.drag_per_s == pytest.approx(truth["drag"], abs=0.03)
        for name in ("identify.md", "attitude.png", "translation.png"):
            assert (tmp_path / f"identified{index}" / name).stat().st_size > 0


def test_identified_config_of_a_linear_thrust_vehicle_writes_its_hover_thrust():
    """thrust_map linear: the scale is the hover thrust's, not the mass's."""
    base = load_config(None)
    base = replace(base, vehicle=replace(base.vehicle, thrust_map="linear", hover_thrust=0.5))
    zero = fit.Estimate(0.0, 0.0)
    translation = fit.TranslationFit(
        thrust_delay_s=fit.Estimate(0.06, 0.001),
        thrust_scale=fit.Estimate(0.8, 0.01),
        drag_per_s=fit.Estimate(0.25, 0.01),
        zero_drift_rad=(fit.Estimate(0.01, 0.001), zero),
        residual_rms_m_s=(0.0, 0.0, 0.0),
        intervals=1,
        time_s=np.zeros(1),
        measured_m_s=np.zeros((1, 3)),
        model_m_s=np.zeros((1, 3)),
    )
    attitude = fit.AttitudeFit(
        0, fit.Estimate(0.1, 0.002), fit.Estimate(0.2, 0.004), zero, 0.003, 500, (), (), ()
    )
    ident = fit.Identification(
        flights=("f",),
        flying_s=60.0,
        roll=attitude,
        pitch=replace(attitude, axis=1),
        translation=translation,
        position_noise_m=0.002,
        attitude_noise_rad=0.01,
        hover_thrust=fit.Estimate(0.625, 0.008),
        thrust_map="linear",
    )
    out = report.identified_config(base, ident)
    assert out.vehicle.hover_thrust == 0.625 and out.vehicle.mass_kg == base.vehicle.mass_kg
    assert (
        out.vehicle.thrust_delay_steps == 3 and out.controller.vertical.predictor.horizon_steps == 3
    )
    assert out.controller.horizontal.predictor.horizon_steps == 12
    assert out.simulation.attitude_zero_drift_deg[0] == pytest.approx(math.degrees(0.01), abs=1e-3)
    assert out.uncertainty.thrust_scale == pytest.approx(0.0125)
