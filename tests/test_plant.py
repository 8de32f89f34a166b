"""The delayed quadrotor of Section 2 (sim_bridge/plant.py)."""

import math

import numpy as np
import pytest

from sim_bridge import plant

H = 0.02


def _quiet(**kw):
    return plant.PlantParams(position_noise_m=0.0, attitude_noise_rad=0.0, **kw)


def _hold(params, state, roll=0.0, pitch=0.0, yaw=None, thrust=None, armed=True):
    n = params.vehicles
    yaw = state.history[:, 0, 2] if yaw is None else np.full(n, yaw)
    thrust = params.hover_thrust() if thrust is None else np.full(n, thrust)
    return plant.PlantCommand(np.full(n, roll), np.full(n, pitch), yaw, thrust, np.full(n, armed))


def test_hover_is_an_equilibrium():
    params = _quiet()
    state = plant.initial_state(params, (1.0, 2.0, -3.0))
    for _ in range(200):
        state = plant.step(params, state, _hold(params, state))
    np.testing.assert_allclose(state.position_ned_m, [[1.0, 2.0, -3.0]], atol=1e-9)


def test_hover_thrust_is_about_042():
    assert float(plant.PlantParams().hover_thrust()[0]) == pytest.approx(0.421, abs=1e-3)


def test_disarmed_vehicle_falls_at_g_then_rests_on_the_ground():
    params = _quiet()
    state = plant.initial_state(params, (0.0, 0.0, -1.0))
    state = plant.step(params, state, _hold(params, state, armed=False))
    assert state.velocity_ned_m_s[0, 2] == pytest.approx(9.81 * H, rel=1e-9)
    for _ in range(100):
        state = plant.step(params, state, _hold(params, state, pitch=0.3, armed=False))
    assert state.position_ned_m[0, 2] == 0.0
    np.testing.assert_array_equal(state.velocity_ned_m_s, 0.0)
    assert plant.observe(params, state).on_ground[0]


@pytest.mark.parametrize(("time_constant", "delay"), [(0.08, 0.12), (0.056, 0.084), (0.104, 0.156)])
def test_attitude_step_response_is_first_order_with_delay(time_constant, delay):
    """Eq. 6: θ(t) = θ*(1 − e^(−(t−τ)/T)) after the delay; the substeps resolve τ."""
    params = _quiet(attitude_time_constant_s=time_constant, attitude_delay_s=delay)
    state = plant.initial_state(params, (0.0, 0.0, -5.0))
    times, pitch = [], []
    for k in range(40):
        state = plant.step(params, state, _hold(params, state, pitch=0.1))
        times.append((k + 1) * H)
        pitch.append(state.attitude_rad[0, 1])
    times, pitch = np.array(times), np.array(pitch)
    expected = np.where(times > delay, 0.1 * (1 - np.exp(-(times - delay) / time_constant)), 0.0)
    np.testing.assert_allclose(pitch, expected, atol=2e-4)


def test_per_vehicle_parameters():
    params = _quiet(vehicles=2, attitude_time_constant_s=[0.08, 0.2], mass_kg=[0.69, 1.0])
    state = plant.initial_state(params, (0.0, 0.0, -5.0))
    for _ in range(10):
        state = plant.step(params, state, _hold(params, state, pitch=0.1))
    assert state.attitude_rad[0, 1] > state.attitude_rad[1, 1] > 0.0
    np.testing.assert_allclose(state.position_ned_m[:, 2], -5.0, atol=1e-4)  # each at its hover


def test_thrust_delay_is_n_u_periods():
    params = _quiet()
    state = plant.initial_state(params, (0.0, 0.0, -5.0))
    velocities = []
    for _ in range(4):
        state = plant.step(params, state, _hold(params, state, thrust=0.6))
        velocities.append(state.velocity_ned_m_s[0, 2])
    assert abs(velocities[0]) < 1e-12 and abs(velocities[1]) < 1e-12  # two periods at hover
    assert velocities[2] < 0.0  # climbing from the third


@pytest.mark.parametrize("yaw_deg", [0.0, 90.0, 225.0])
def test_pitch_up_goes_backwards_and_roll_right_goes_right(yaw_deg):
    yaw = math.radians(yaw_deg)
    forward = np.array([math.cos(yaw), math.sin(yaw), 0.0])
    right = np.array([-math.sin(yaw), math.cos(yaw), 0.0])
    for roll, pitch, axis, sign in ((0.0, 0.1, forward, -1.0), (0.1, 0.0, right, 1.0)):
        params = _quiet()
        state = plant.initial_state(params, (0.0, 0.0, -5.0), yaw_rad=yaw)
        for _ in range(30):
            state = plant.step(params, state, _hold(params, state, roll, pitch, yaw))
        motion = state.velocity_ned_m_s[0]
        assert sign * motion @ axis > 0.1
        assert abs(motion @ np.cross([0.0, 0.0, 1.0], axis)) < 1e-9


def test_zero_drift_and_disturbance_push_a_level_vehicle():
    params = _quiet(
        attitude_zero_drift_rad=(0.0, math.radians(2.5)), disturbance_accel_m_s2=(0.0, 0.5, 0.0)
    )
    state = plant.initial_state(params, (0.0, 0.0, -5.0))
    state = plant.step(params, state, _hold(params, state))
    accel = state.velocity_ned_m_s[0] / H
    assert accel[0] == pytest.approx(-9.81 * math.sin(math.radians(2.5)), rel=0.01)
    assert accel[1] == pytest.approx(0.5, rel=1e-9)


def test_blower_jet_decays_with_distance_and_pushes_downstream():
    blower = plant.Blower()
    points = np.array(
        [
            [-0.8, 0.0, -0.5],
            [0.0, 0.0, -0.5],
            [1.0, 0.0, -0.5],
            [-2.0, 0.0, -0.5],
            [-0.8, 1.0, -0.5],
        ]
    )
    wind = blower.wind_m_s(points)
    speeds = np.linalg.norm(wind, axis=1)
    assert 9.0 < speeds[0] < 12.0  # Fig. 19: ~9–11 m/s at X = −0.8
    assert 3.5 < speeds[1] < 6.0  # ~5 m/s at the origin
    assert speeds[0] > speeds[1] > speeds[2] > 0.0
    assert speeds[3] == 0.0  # behind the blower
    assert speeds[4] < 0.1 * speeds[0]  # off the jet's axis
    params = _quiet(blower=blower)
    state = plant.initial_state(params, (0.0, 0.0, -0.5))
    state = plant.step(params, state, _hold(params, state))
    assert state.velocity_ned_m_s[0, 0] > 0.0


def test_noise_distributions(rng):
    uniform = plant.PlantParams(vehicles=4)
    pos, att = plant.draw_noise(rng, uniform, 5000)
    assert np.abs(pos).max() <= 0.005 and np.abs(att).max() <= 0.02
    assert pos.std() == pytest.approx(0.005 / math.sqrt(3), rel=0.02)
    gaussian = plant.PlantParams(vehicles=4, noise_distribution="gaussian")
    pos, att = plant.draw_noise(rng, gaussian, 5000)
    assert pos.std() == pytest.approx(0.005, rel=0.02) and att.std() == pytest.approx(
        0.02, rel=0.02
    )


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("mass_kg", -1.0),
        ("mass_kg", float("nan")),
        ("attitude_time_constant_s", 0.0),
        ("attitude_delay_s", -0.1),
        ("thrust_scale", 0.0),
        ("substeps", 2),
        ("noise_distribution", "pink"),
        ("disturbance_accel_m_s2", (0.0, float("inf"), 0.0)),
    ],
)
def test_refuses_bad_parameters_by_name(field, value):
    with pytest.raises(ValueError, match=field):
        plant.PlantParams(**{field: value})


def test_closed_forms_equal_the_stepwise_recursions(rng):
    """The attitude lag and the translation are solved over a period in closed form;
    they must equal the substep-by-substep recursion they replace."""
    params = plant.PlantParams(vehicles=3, attitude_time_constant_s=[0.05, 0.08, 0.2])
    a = params.arrays
    inputs = rng.normal(0.0, 0.3, (params.substeps, 3, 3))
    start = rng.normal(0.0, 0.3, (3, 3))
    x = start.copy()
    expected = []
    for u in inputs:
        x = x + a["lag_gain"][:, None] * (u - x)
        expected.append(x)
    closed = a["lag_decay"][:, :, None] * start + np.matmul(
        a["lag_input"], inputs.transpose(1, 0, 2)
    ).transpose(1, 0, 2)
    np.testing.assert_allclose(closed, np.array(expected), atol=1e-12)
    accels = rng.normal(0.0, 2.0, (params.substeps, 3, 3))
    position, velocity = np.full((3, 3), -5.0), rng.normal(0.0, 1.0, (3, 3))
    fast = plant._translate(params, position, velocity, accels)
    slow = plant._translate_stepwise(params, position.copy(), velocity, accels)
    np.testing.assert_allclose(fast[0], slow[0], atol=1e-12)
    np.testing.assert_allclose(fast[1], slow[1], atol=1e-12)
