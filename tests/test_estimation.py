"""StateEstimator: filtered q̇ and q̈ from encoder samples (real filter, no mocks)."""

import math

import numpy as np
import pytest

from exo_rt.control.estimation import EstimatorSettings, StateEstimator


def _run(est, w, amp, dt, steps, noise=0.0, seed=0):
    rng = np.random.default_rng(seed)
    err = []
    for k in range(steps):
        t = k * dt
        v = np.array([amp * w * math.cos(w * t)]) + noise * rng.standard_normal(1)
        q = np.array([amp * math.sin(w * t)])
        _, a = est.step(q, v)
        if t > 0.5:
            err.append(a[0] + amp * w * w * math.sin(w * t))
    return np.array(err)


def test_acceleration_of_a_gait_frequency_sinusoid_is_recovered():
    dt, w, amp = 1e-3, 2 * math.pi / 1.1, 0.5
    est = StateEstimator(1, dt)
    err = _run(est, w, amp, dt, 2000)
    # Group delay ≈ 5.6 ms at 40 Hz: error ≈ ω·delay·|q̈| ≈ 3 % of the 16 rad/s² amplitude.
    assert np.sqrt(np.mean(err ** 2)) < 0.06 * amp * w * w


def test_noise_is_attenuated_compared_with_a_raw_difference():
    dt, sigma = 1e-3, 2e-3
    est = StateEstimator(1, dt)
    err = _run(est, 1.0, 0.0, dt, 3000, noise=sigma)
    raw = math.sqrt(2) * sigma / dt  # a backward difference of the same noise
    assert np.std(err) < 0.2 * raw


def test_differencing_q_without_drive_velocity():
    dt, w, amp = 1e-3, 5.0, 0.2
    est = StateEstimator(1, dt, EstimatorSettings(use_drive_velocity=False))
    for k in range(3000):
        t = k * dt
        v_est, a = est.step(np.array([amp * math.sin(w * t)]), None)
    assert v_est[0] == pytest.approx(amp * w * math.cos(w * t), abs=0.05 * amp * w)
    assert a[0] == pytest.approx(-amp * w * w * math.sin(w * t), abs=0.08 * amp * w * w)


def test_bad_settings_name_the_field():
    with pytest.raises(ValueError, match="cutoff_hz"):
        EstimatorSettings(cutoff_hz=-1)
    with pytest.raises(ValueError, match="Nyquist"):
        StateEstimator(3, 1e-3, EstimatorSettings(cutoff_hz=600))
    with pytest.raises(ValueError, match="v is None"):
        StateEstimator(1, 1e-3).step(np.zeros(1), None)
