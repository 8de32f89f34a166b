"""The Kalman filter of Eqs. 16–21 against a plain matrix implementation of the same equations."""

import numpy as np

from madrc_offboard.control.kalman import KalmanNoise, kalman_initial, kalman_step

H = 0.02
NOISE = KalmanNoise(1e-6, 1.6e-5, 0.005**2, 0.35**2)


def _matrix_filter(samples, accels):
    """Eqs. 16–21 written with 2×2 matrices, one axis; velocity 'measured' by differences."""
    a = np.array([[1.0, H], [0.0, 1.0]])
    b = np.array([0.5 * H * H, H])
    q = np.diag([NOISE.process_position_m2, NOISE.process_velocity_m2_s2])
    r = np.diag([NOISE.measurement_position_m2, NOISE.measurement_velocity_m2_s2])
    chi = np.array([samples[0], 0.0])
    p = r.copy()
    last = samples[0]
    out = []
    for k, sample in enumerate(samples):
        previous_accel = accels[k - 1] if k else 0.0
        chi = a @ chi + b * previous_accel  # (17)
        p = a @ p @ a.T + q  # (18)
        gain = p @ np.linalg.inv(p + r)  # (19), H = I
        zeta = np.array([sample, (sample - last) / H])
        chi = chi + gain @ (zeta - chi)  # (20)
        p = (np.eye(2) - gain) @ p  # (21)
        last = sample
        out.append(chi.copy())
    return np.array(out)


def test_matches_the_matrix_form(rng):
    accels = rng.normal(0.0, 1.0, 300)
    truth = np.cumsum(np.cumsum(accels) * H) * H
    samples = truth + rng.normal(0.0, 0.005, 300)
    expected = _matrix_filter(samples, accels)
    state = kalman_initial(np.array([[samples[0], 0.0, 0.0]]), np.zeros((1, 3)), NOISE)
    previous = np.zeros((1, 3))
    got = []
    for k, sample in enumerate(samples):
        state = kalman_step(
            state, np.array([[sample, 0.0, 0.0]]), np.ones(1, bool), previous, NOISE, H
        )
        previous = np.array([[accels[k], 0.0, 0.0]])
        got.append([state.position_m[0, 0], state.velocity_m_s[0, 0]])
    np.testing.assert_allclose(np.array(got), expected, atol=1e-10)


def test_tracks_a_constant_velocity_and_coasts_without_samples(rng):
    state = kalman_initial(np.zeros((1, 3)), np.zeros((1, 3)), NOISE)
    for k in range(400):
        sample = np.array([[0.5 * k * H, 0.0, 0.0]]) + rng.normal(0, 0.005, (1, 3))
        state = kalman_step(state, sample, np.ones(1, bool), np.zeros((1, 3)), NOISE, H)
    assert abs(state.velocity_m_s[0, 0] - 0.5) < 0.05
    before = state.position_m.copy()
    state = kalman_step(state, np.full((1, 3), 99.0), np.zeros(1, bool), np.zeros((1, 3)), NOISE, H)
    np.testing.assert_allclose(state.position_m, before + H * state.velocity_m_s, atol=1e-12)
