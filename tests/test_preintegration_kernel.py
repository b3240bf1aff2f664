"""The numba preintegration kernel (``factors.earth_imu.preintegrate_span``) against GTSAM's
``PreintegratedImuMeasurementsManifold`` (``method="gtsam"``): the same increments, bias
Jacobians and covariance, to 1e-9 relative, on random inputs with large rotations."""
from __future__ import annotations

import numpy as np
import pytest

from factors import earth_imu as fimu

TOL = 1e-9


def _inputs(rng, m, n_factors, rate_sigma):
    dt = rng.uniform(0.02, 0.2, m)
    omg = rng.normal(0.0, rate_sigma, (m, 3))
    acc = rng.normal(0.0, 3.0, (m, 3)) + [0.0, 0.0, -9.8]
    factor_of = np.sort(rng.integers(0, n_factors, m))
    return omg * dt[:, None], acc * dt[:, None], dt, factor_of


def _block_rel(a, b):
    """Largest difference of each 3x3 block over that block's largest entry (0 where both vanish)."""
    out = 0.0
    for i in range(0, a.shape[1], 3):
        for j in range(0, a.shape[2], 3):
            ref = np.max(np.abs(b[:, i:i + 3, j:j + 3]))
            diff = np.max(np.abs(a[:, i:i + 3, j:j + 3] - b[:, i:i + 3, j:j + 3]))
            out = max(out, diff / ref if ref > 0 else diff)
    return out


@pytest.mark.parametrize("rate_sigma", [1e-3, 0.3, 2.0])  # rad/s: a ship, a rolling hull, tumbling (turns of radians)
def test_kernel_equals_gtsam(rate_sigma):
    rng = np.random.default_rng(int(rate_sigma * 1000))
    th, dv, dt, fo = _inputs(rng, 400, 5, rate_sigma)
    noise = fimu.ImuNoise(0.01, 0.05, 1e-3)
    bias_hat = rng.normal(0.0, 1e-3, 6)
    a = fimu.preintegrate(th, dv, dt, fo, 5, noise, bias_hat, method="numba")
    b = fimu.preintegrate(th, dv, dt, fo, 5, noise, bias_hat, method="gtsam")
    angle = np.linalg.norm(fimu.log_so3(b.dR), axis=1)
    if rate_sigma >= 2.0:
        assert angle.max() > 1.0  # the test covers large rotations
    assert np.array_equal(a.dt_s, b.dt_s)
    assert np.max(np.abs(a.dR - b.dR)) < TOL
    assert np.max(np.abs(a.dP_m - b.dP_m)) < TOL * np.max(np.abs(b.dP_m))
    assert np.max(np.abs(a.dV_mps - b.dV_mps)) < TOL * np.max(np.abs(b.dV_mps))
    # GTSAM's bias Jacobians come from differences of its predict(): exact in p and v (linear in
    # the bias), to about 1e-11 in the rotation
    assert _block_rel(a.H_bias, b.H_bias) < TOL
    sd = np.sqrt(np.einsum("nii->ni", b.cov))
    assert np.max(np.abs(a.cov - b.cov) / (sd[:, :, None] * sd[:, None, :])) < TOL
    assert _block_rel(a.cov, b.cov) < TOL
    np.testing.assert_array_equal(a.bias_hat, b.bias_hat)


def test_kernel_by_factor_ranges_equals_whole():
    """Chunk by chunk (the super-samples of factors lo..hi only) gives the same factors."""
    rng = np.random.default_rng(7)
    th, dv, dt, fo = _inputs(rng, 600, 12, 0.5)
    noise = fimu.ImuNoise(0.01, 0.05)
    whole = fimu.preintegrate(th, dv, dt, fo, 12, noise)
    bounds = np.searchsorted(fo, np.arange(13))
    for lo, hi in ((0, 5), (5, 6), (6, 12)):
        s0, s1 = bounds[lo], bounds[hi]
        part = fimu.preintegrate_span(th[s0:s1], dv[s0:s1], dt[s0:s1], bounds[lo:hi + 1] - s0, noise)
        for name in ("dt_s", "dR", "dP_m", "dV_mps", "H_bias", "cov"):
            np.testing.assert_array_equal(getattr(part, name), getattr(whole, name)[lo:hi])


def test_kernel_refuses_bad_input():
    noise = fimu.ImuNoise(0.01, 0.05)
    with pytest.raises(ValueError, match="duration"):
        fimu.preintegrate(np.zeros((2, 3)), np.zeros((2, 3)), np.array([0.1, 0.0]), np.array([0, 0]), 1, noise)
    with pytest.raises(ValueError, match="method"):
        fimu.preintegrate(np.zeros((2, 3)), np.zeros((2, 3)), np.full(2, 0.1), np.array([0, 0]), 1, noise,
                          method="fast")
