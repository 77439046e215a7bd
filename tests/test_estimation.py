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
    est = StateEstimator(1, dt, EstimatorSettings(mode="filter"))
    err = _run(est, w, amp, dt, 2000)
    # Group delay ≈ 5.6 ms at 40 Hz: error ≈ ω·delay·|q̈| ≈ 3 % of the 16 rad/s² amplitude.
    assert np.sqrt(np.mean(err ** 2)) < 0.06 * amp * w * w


def test_noise_is_attenuated_compared_with_a_raw_difference():
    dt, sigma = 1e-3, 2e-3
    est = StateEstimator(1, dt, EstimatorSettings(mode="filter"))
    err = _run(est, 1.0, 0.0, dt, 3000, noise=sigma)
    raw = math.sqrt(2) * sigma / dt  # a backward difference of the same noise
    assert np.std(err) < 0.2 * raw


def test_differencing_q_without_drive_velocity():
    dt, w, amp = 1e-3, 5.0, 0.2
    est = StateEstimator(1, dt, EstimatorSettings(use_drive_velocity=False, mode="filter"))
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


def test_difference_mode_is_the_backward_difference_of_the_drive_velocity():
    dt = 1e-3
    est = StateEstimator(2, dt, EstimatorSettings(mode="difference"))
    v1, a1 = est.step(np.zeros(2), np.array([0.1, -0.2]))
    assert np.all(a1 == 0.0) and np.allclose(v1, [0.1, -0.2])
    v2, a2 = est.step(np.zeros(2), np.array([0.3, -0.2]))
    assert np.allclose(v2, [0.3, -0.2]) and np.allclose(a2, [200.0, 0.0])
    with pytest.raises(ValueError, match="mode"):
        EstimatorSettings(mode="magic")


def _gait_like(t: float) -> tuple[float, float, float]:
    w = 2 * math.pi / 1.1
    return (0.3 * math.sin(w * t) + 0.05 * math.sin(3 * w * t),
            0.3 * w * math.cos(w * t) + 0.15 * w * math.cos(3 * w * t),
            -0.3 * w * w * math.sin(w * t) - 0.45 * w * w * math.sin(3 * w * t))


def test_user_motion_filter_reduces_imu_noise_without_lag():
    from exo_rt.control.estimation import UserMotionFilter, UserMotionSettings
    dt, sig = 1e-3, (5e-3, 1e-2, 0.5)
    rng = np.random.default_rng(1)
    filt = UserMotionFilter(1, dt, UserMotionSettings(predict_samples=0))
    raw_err, filt_err = [], []
    for k in range(4000):
        q, v, a = _gait_like(k * dt)
        zq = q + sig[0] * rng.standard_normal()
        zv = v + sig[1] * rng.standard_normal()
        za = a + sig[2] * rng.standard_normal()
        fq, _, _ = filt.step(np.array([zq]), np.array([zv]), np.array([za]))
        if k > 500:
            raw_err.append(zq - q)
            filt_err.append(fq[0] - q)
    # Fusing rate and acceleration: angle noise well below the raw 5 mrad, and no mean lag error.
    assert np.std(filt_err) < 0.3 * np.std(raw_err)
    assert abs(np.mean(filt_err)) < 1e-3


def test_user_motion_filter_predicts_ahead_to_cancel_a_known_latency():
    from exo_rt.control.estimation import UserMotionFilter, UserMotionSettings
    dt, lag = 1e-3, 2
    filt = UserMotionFilter(1, dt, UserMotionSettings(predict_samples=lag))
    errs_pred, errs_late = [], []
    for k in range(lag, 3000):
        q_late, v_late, a_late = _gait_like((k - lag) * dt)   # what an IMU `lag` samples late reports
        fq, _, _ = filt.step(np.array([q_late]), np.array([v_late]), np.array([a_late]))
        q_now = _gait_like(k * dt)[0]
        if k > 300:
            errs_pred.append(fq[0] - q_now)
            errs_late.append(q_late - q_now)
    assert np.sqrt(np.mean(np.square(errs_pred))) < 0.05 * np.sqrt(np.mean(np.square(errs_late)))
    with pytest.raises(ValueError, match="predict_samples"):
        UserMotionSettings(predict_samples=-1)
