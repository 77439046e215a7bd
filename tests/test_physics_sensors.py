"""SensorModel: quantisation, noise statistics, bias, latency, determinism, bad config."""

from __future__ import annotations

import numpy as np
import pytest

from plant_emulator.physics.sensors import ENCODER_17BIT, SensorConfig, SensorModel


def _feed(s: SensorModel, k: float, n: int = 2, m: int = 3) -> None:
    s.sample(np.full(n, k), np.full(n, 10 * k), np.full(m, 100 * k), np.full(n, -k), np.full(n, -10 * k), np.full(n, -100 * k))


def test_ideal_is_exact() -> None:
    s = SensorModel(2, 3, SensorConfig.ideal(), np.random.default_rng(0))
    s.reset()
    q = np.array([0.123456789, -1.0])
    s.sample(q, q * 2, np.array([1.0, 2.0, 3.0]), q * 3, q * 4, q * 5)
    m = s.read(0.5)
    assert m.t == 0.5
    assert np.array_equal(m.q, q) and np.array_equal(m.v, 2 * q) and np.array_equal(m.f, [1.0, 2.0, 3.0])
    assert np.array_equal(m.q0, 3 * q) and np.array_equal(m.v0, 4 * q) and np.array_equal(m.a0, 5 * q)


def test_encoder_quantises_to_17_bits() -> None:
    cfg = SensorConfig(**{**SensorConfig.ideal().__dict__, "encoder_resolution": ENCODER_17BIT})
    s = SensorModel(1, 1, cfg, np.random.default_rng(0))
    s.reset()
    q = np.linspace(-1.0, 1.0, 1001)
    errs = []
    for x in q:
        s.sample(np.array([x]), np.zeros(1), np.zeros(1), np.zeros(1), np.zeros(1), np.zeros(1))
        mq = s.read(0.0).q[0]
        counts = mq / ENCODER_17BIT
        assert counts == pytest.approx(round(counts), abs=1e-6)  # on the grid
        errs.append(mq - x)
    errs = np.array(errs)
    assert np.max(np.abs(errs)) <= ENCODER_17BIT / 2 + 1e-15
    assert np.max(np.abs(errs)) > 0.3 * ENCODER_17BIT  # really quantised


@pytest.mark.parametrize("k_enc,k_imu,k_cuff", [(0, 0, 0), (1, 2, 3), (4, 1, 0)])
def test_latency_delays_each_channel_by_k_samples(k_enc: int, k_imu: int, k_cuff: int) -> None:
    cfg = SensorConfig(**{**SensorConfig.ideal().__dict__, "encoder_latency": k_enc, "imu_latency": k_imu, "cuff_latency": k_cuff})
    s = SensorModel(2, 3, cfg, np.random.default_rng(0))
    s.reset()
    for k in range(12):
        _feed(s, float(k))
        m = s.read(float(k))
        # Before k samples exist the initial sample is repeated.
        assert m.q[0] == max(k - k_enc, 0) and m.v[0] == 10 * max(k - k_enc, 0)
        assert m.q0[0] == -max(k - k_imu, 0) and m.a0[1] == -100 * max(k - k_imu, 0)
        assert m.f[2] == 100 * max(k - k_cuff, 0)


def test_noise_and_bias_statistics() -> None:
    cfg = SensorConfig(encoder_latency=0, imu_latency=0, cuff_latency=0, velocity_resolution=0.0, cuff_bias=(1.0, 0.0, -1.0))
    s = SensorModel(2, 3, cfg, np.random.default_rng(3))
    s.reset()
    N = 4000
    f = np.zeros((N, 3))
    v0 = np.zeros((N, 2))
    for i in range(N):
        s.sample(np.zeros(2), np.zeros(2), np.zeros(3), np.zeros(2), np.zeros(2), np.zeros(2))
        m = s.read(0.0)
        f[i] = m.f
        v0[i] = m.v0
    # Bias: the fixed part plus a σ = 0.5 Nm draw, constant over the run.
    assert np.allclose(f.mean(axis=0) - s.bias, 0.0, atol=4 * cfg.cuff_noise / np.sqrt(N))
    drawn = s.bias - np.array(cfg.cuff_bias)
    assert np.all(drawn != 0.0) and np.all(np.abs(drawn) < 4 * cfg.cuff_bias_sigma)
    assert np.std(f, axis=0) == pytest.approx(np.full(3, cfg.cuff_noise), rel=0.1)
    assert np.std(v0, axis=0) == pytest.approx(np.full(2, cfg.imu_rate_noise), rel=0.1)


def test_seeded_determinism_independent_of_read_count() -> None:
    def run(reads: int) -> np.ndarray:
        s = SensorModel(2, 3, SensorConfig(), np.random.default_rng(42))
        s.reset()
        out = []
        for k in range(20):
            _feed(s, 0.01 * k)
            for _ in range(reads):
                m = s.read(0.0)
            out.append(np.concatenate([m.q, m.v, m.f, m.q0, m.v0, m.a0]))
        return np.array(out)

    a, b = run(1), run(3)
    assert np.array_equal(a, b)
    s = SensorModel(2, 3, SensorConfig(), np.random.default_rng(43))
    s.reset()
    _feed(s, 0.0)
    assert not np.array_equal(s.read(0.0).f, a[0, 4:7])


def test_bad_config_is_named() -> None:
    with pytest.raises(ValueError, match="imu_latency"):
        SensorConfig(imu_latency=-1)
    with pytest.raises(ValueError, match="cuff_noise"):
        SensorConfig(cuff_noise=float("nan"))
    with pytest.raises(ValueError, match="cuff_bias has 2 entries"):
        SensorModel(2, 3, SensorConfig(cuff_bias=(0.0, 0.0)), np.random.default_rng(0))
    s = SensorModel(1, 1, SensorConfig(), np.random.default_rng(0))
    with pytest.raises(RuntimeError, match="no sample"):
        s.read(0.0)
