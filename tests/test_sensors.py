"""Sensor error terms against their defining statistics (DOMAIN.md section 4)."""
import numpy as np
import pytest

from ins_fg.sensors import terms as T
from ins_fg.sensors.model import GyroConfig, AccelConfig, build_gyro, build_accel
from ins_fg.units import DEG_PER_H, DEG_PER_RTH, MICRO_G


def _blocks(term, n=200_000, dt=0.01, nblocks=4, x=None):
    out = []
    per = n // nblocks
    for b in range(nblocks):
        t = (np.arange(b * per, (b + 1) * per) + 1) * dt
        xi = np.zeros((per, 3)) if x is None else x[b * per:(b + 1) * per]
        out.append(term.apply(xi.copy(), t, dt))
    return np.vstack(out)


def test_white_noise_density():
    N = 0.001 * DEG_PER_RTH
    y = _blocks(T.WhiteNoise(N, np.random.default_rng(1)))
    # angle increments have std N sqrt(dt); chi-square bound on the sample std at n = 6e5
    assert np.std(y) == pytest.approx(N * np.sqrt(0.01), rel=5 / np.sqrt(y.size))


def test_markov_stationary_sigma_and_correlation():
    sigma, tau = 1e-6, 50.0
    y = _blocks(T.Markov(sigma, tau, np.random.default_rng(2)), n=400_000) / 0.01
    # 4000 s / 50 s = 80 correlation times per axis, 240 in all: ~ 1/sqrt(120) relative error
    assert np.std(y) == pytest.approx(sigma, rel=0.25)
    lag = int(tau / 0.01)
    r = np.mean([np.corrcoef(y[:-lag, i], y[lag:, i])[0, 1] for i in range(3)])
    assert r == pytest.approx(np.exp(-1), abs=0.15)


def test_random_walk_growth():
    K = 1e-7
    runs = np.array([_blocks(T.RandomWalk(K, np.random.default_rng(s)), n=20_000)[-1] / 0.01 for s in range(200)])
    # after 200 s the bias has std K sqrt(200 s); 600 samples
    assert np.std(runs) == pytest.approx(K * np.sqrt(200.0), rel=0.15)


def test_quantisation_carries_remainder():
    rng = np.random.default_rng(3)
    x = rng.uniform(0, 3e-6, (10_000, 3))
    q = 1e-6
    y = _blocks(T.Quantisation(q), n=10_000, x=x)
    assert np.allclose(np.round(y / q), y / q)
    assert np.abs(np.cumsum(y, 0) - np.cumsum(x, 0)).max() <= q + 1e-15


def test_lock_in_dead_band_and_dither():
    rate = np.array([[0.5, 2.0, -3.0]]) * 1e-4
    li = T.LockIn(1e-4, False, 0.0, np.random.default_rng(0))
    y = li.apply(rate * 0.01, np.array([0.01]), 0.01) / 0.01
    assert y[0, 0] == 0.0
    assert y[0, 1] == pytest.approx(np.sqrt(3) * 1e-4)
    assert y[0, 2] == pytest.approx(-np.sqrt(8) * 1e-4)
    d = T.LockIn(1e-4, True, 0.0, np.random.default_rng(0))
    assert np.allclose(d.apply(rate * 0.01, np.array([0.01]), 0.01), rate * 0.01)


def test_scale_factor_asymmetry_and_misalignment():
    x = np.array([[1.0, -1.0, 2.0]])
    y = T.ScaleFactor(np.array([1e-3, 1e-3, 0.0]), np.array([1e-4, 1e-4, 0.0])).apply(x, None, 0.01)
    assert np.allclose(y, [[1.0011, -1.0009, 2.0]])
    M = np.zeros((3, 3))
    M[0, 1] = 1e-3
    assert np.allclose(T.Misalignment(M).apply(x, None, 0.01), [[1.0 - 1e-3, -1.0, 2.0]])


def test_harmonic_integrates_exactly():
    h = T.Harmonic(np.array([1.0, 0, 0]), 100.0, np.zeros(3))
    t = (np.arange(3730) + 1) * 0.01
    y = h.apply(np.zeros((3730, 3)), t, 0.01)
    assert np.sum(y[:, 0]) == pytest.approx((1 - np.cos(2 * np.pi * 37.3 / 100.0)) * 100 / (2 * np.pi), abs=1e-11)


def test_pendulous_cross_coupling():
    cc = T.CrossCoupling(np.array([1e-6, 0, 0]), (2, 2, 0))
    f = np.array([[1.0, 0.0, -9.8]]) * 0.01
    y = cc.apply(f, None, 0.01) / 0.01
    assert y[0, 0] == pytest.approx(1.0 + 1e-6 * 1.0 * -9.8)


def test_presets_and_turn_on_bias_repeatable():
    from ins_fg.scenario import from_dict

    sc = from_dict({"voyage": {"duration_h": 1.0}, "gyro": {"preset": "nav_rlg"}, "accel": {"preset": "nav_rlg"}})
    assert sc.gyro.bias_sigma_degph == 0.003 and sc.gyro.arw_deg_rth == 0.001 and sc.accel.bias_sigma_ug == 20.0
    a = build_gyro(sc.gyro, np.random.default_rng(7)).truth()
    b = build_gyro(sc.gyro, np.random.default_rng(7)).truth()
    assert a["ConstantBias"] == b["ConstantBias"]
    assert build_gyro(GyroConfig(), np.random.default_rng(0)).is_perfect
    assert build_accel(AccelConfig(), np.random.default_rng(0)).is_perfect
    bias = np.array([build_gyro(sc.gyro, np.random.default_rng(s)).truth()["ConstantBias"]["bias"] for s in range(300)])
    assert np.std(bias) / DEG_PER_H == pytest.approx(0.003, rel=0.1)
    assert MICRO_G == pytest.approx(9.80665e-6)
