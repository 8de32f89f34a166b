"""A family of emulated vehicles for the bring-up tests (issue 8).

Each is an emulator scenario (``sim_bridge/scenario.py``): the truth the
identification must recover. Together they span the issue's ranges — attitude lag
T 0.05–0.2 s, delay τ 0.06–0.25 s, mass ±30 % of the thrust map's 0.69 kg, linear
drag 0–0.4 /s — with headings all round the compass (the excitation is in body
roll and pitch) and thrust delays of 1–4 periods; ``ISSUE_8`` is the vehicle of the
issue itself (T 0.15 s, τ 0.20 s, mass 0.897 kg, drag 0.3 /s, heading −60°).

    from vehicles import FAMILY, ISSUE_8  # tests/ is on the path (conftest)
    fly_mission(tmp_path, mission, scenario=ISSUE_8.scenario_yaml())
"""

from __future__ import annotations

from dataclasses import dataclass

MAP_MASS_KG = 0.69  # the mass Eq. 32's thrust map and the default configuration assume


@dataclass(frozen=True)
class EmulatedVehicle:
    name: str
    attitude_time_constant_s: float  # T (Eq. 6)
    attitude_delay_s: float  # τ (Eq. 6)
    mass_kg: float
    linear_drag_per_s: float
    yaw_deg: float
    thrust_delay_s: float = 0.04  # N_U·h at 50 Hz
    zero_drift_deg: tuple[float, float] = (0.0, 0.0)  # thrust axis off the reported attitude
    position_noise_m: float = 0.005  # Section 4's levels
    attitude_noise_rad: float = 0.02
    noise_seed: int = 1

    @property
    def mass_ratio(self) -> float:
        return self.mass_kg / MAP_MASS_KG

    def scenario_yaml(self, **extra_sections: str) -> str:
        """The emulator's ``--scenario`` file for this vehicle. ``extra_sections``:
        whole further top-level sections as YAML text (``link=...``, ``wind=...``)."""
        roll_drift, pitch_drift = self.zero_drift_deg
        text = (
            f"# emulated vehicle {self.name} (tests/vehicles.py)\n"
            "vehicle:\n"
            f"  mass_kg: {self.mass_kg}\n"
            f"  attitude_time_constant_s: {self.attitude_time_constant_s}\n"
            f"  attitude_delay_s: {self.attitude_delay_s}\n"
            f"  thrust_delay_s: {self.thrust_delay_s}\n"
            f"  linear_drag_per_s: {self.linear_drag_per_s}\n"
            "initial:\n"
            f"  yaw_deg: {self.yaw_deg}\n"
            "noise:\n"
            f"  position_m: {self.position_noise_m}\n"
            f"  attitude_rad: {self.attitude_noise_rad}\n"
            f"  seed: {self.noise_seed}\n"
            "disturbance:\n"
            f"  attitude_zero_drift_deg: [{roll_drift}, {pitch_drift}]\n"
        )
        return text + "".join(
            f"{section}:\n{body if body.endswith(chr(10)) else body + chr(10)}"
            for section, body in extra_sections.items()
        )


ISSUE_8 = EmulatedVehicle("issue-8", 0.15, 0.20, 0.897, 0.3, -60.0)

FAMILY: tuple[EmulatedVehicle, ...] = (
    # the paper's identified Hummingbird (Section 2): the default configuration's model
    EmulatedVehicle("paper", 0.08, 0.12, 0.69, 0.0, 0.0),
    # small, quick and light: the low corner of every range, one-period thrust delay
    EmulatedVehicle("light-quick", 0.05, 0.06, 0.483, 0.0, 30.0, thrust_delay_s=0.02),
    # big, slow, heavy and draggy: the high corner of every range
    EmulatedVehicle("heavy-slow", 0.20, 0.25, 0.897, 0.4, 135.0, thrust_delay_s=0.08, noise_seed=2),
    # mid lag and delay, high drag, a zero-drift (Section 5.1's 2.5° order)
    EmulatedVehicle(
        "draggy",
        0.10,
        0.16,
        0.76,
        0.4,
        -150.0,
        thrust_delay_s=0.06,
        zero_drift_deg=(1.5, -1.0),
        noise_seed=3,
    ),
    # slow lag on a short delay, light, facing east
    EmulatedVehicle("slow-lag", 0.20, 0.08, 0.55, 0.2, 90.0, noise_seed=4),
    ISSUE_8,
)


def by_name(name: str) -> EmulatedVehicle:
    return next(v for v in FAMILY if v.name == name)
