"""Factor-level checks: the Earth-rate IMU factor against the exact truth, and every factor's
Jacobian against finite differences."""
from __future__ import annotations

import numpy as np
import pytest
from helpers import scenario

from factors import bias as fbias
from factors import earth_imu as F
from factors import measurements as M
from factors import robust
from ins_fg import frames
from ins_fg.io.mcap_log import read_log
from ins_fg.rotations import exp_so3, jr_inv, log_so3
from ins_fg.simulate import build_truth, simulate


@pytest.fixture(scope="module")
def rolling_ship(tmp_path_factory):
    """Perfect IMU at 100 Hz, 20 kn with sea-state roll, pitch, yaw and heave, 20 min."""
    sc = scenario(voyage={"duration_h": 1 / 3, "route": [[45.0, -30.0], [46.0, -20.0]], "speed_kn": 20.0},
                  sea={"roll_amp_deg": 5.0, "pitch_amp_deg": 2.0, "yaw_amp_deg": 1.0, "heave_amp_m": 1.0},
                  ins={"rate_hz": 100.0})
    path = tmp_path_factory.mktemp("imu") / "roll.mcap"
    simulate(sc, path)
    log = read_log(path)
    traj = build_truth(sc, np.random.default_rng(sc.seed).spawn(7)[0])
    return log, traj


def _preintegrate(log, node_s=10.0, ss_hz=10.0):
    t = log.imu_t_ns
    dt = int(np.median(np.diff(t)))
    per_node = int(round(node_s * 1e9 / dt))
    M_ = int(round(1e9 / (ss_hz * dt)))
    n = (len(t) // per_node) * per_node
    starts = np.arange(0, n, M_)
    ends = starts + M_
    th, dv = F.supersample(log.imu_dtheta_rad, log.imu_dv_mps, starts, ends)
    pre = F.preintegrate(th, dv, np.full(len(starts), M_ * dt / 1e9), starts // per_node, n // per_node,
                         F.ImuNoise(1e-6, 1e-5))
    t_nodes = np.arange(n // per_node + 1) * node_s
    return pre, t_nodes


def test_imu_factor_is_exact_on_a_rolling_ship(rolling_ship):
    """With a perfect IMU the factor's residual at the true states is at round-off in rotation
    and sub-millimetre in position: Earth rotation is composed, not added, and the start-of-sample
    rotation pitfall is gone."""
    log, traj = rolling_ship
    pre, tn = _preintegrate(log)
    st = traj.evaluate(tn)
    res = F.imu_residuals(pre, st.C_eb[:-1], st.r_e_m[:-1], st.v_e_mps[:-1], st.C_eb[1:], st.r_e_m[1:],
                          st.v_e_mps[1:], np.zeros((len(pre), 6)), jacobians=False)
    assert np.abs(res[:, 0:3]).max() < 1e-9          # rad per 10 s
    assert np.abs(res[:, 3:6]).max() < 1e-3          # m
    assert np.abs(res[:, 6:9]).max() < 1e-4          # m/s


def test_additive_earth_rate_would_be_wrong(rolling_ship):
    """The tangent-space shortcut ``R_i Exp(log dR - R_i^T Omega dt)`` (what omegaCoriolis does in
    the wheel) misses the true rotation by about |log dR| |Omega dt| / 2 on this ship: far more
    than a nav-grade tilt. This is why the factor composes the Earth rotation itself."""
    log, traj = rolling_ship
    pre, tn = _preintegrate(log)
    st = traj.evaluate(tn)
    Ci, Cj = st.C_eb[:-1], st.C_eb[1:]
    om = np.array([0, 0, 7.292115e-5]) * pre.dt_s[:, None]
    naive = Ci @ exp_so3(log_so3(pre.dR) - np.einsum("nji,nj->ni", Ci, om))
    err = np.linalg.norm(log_so3(np.swapaxes(naive, -1, -2) @ Cj), axis=1)
    assert err.max() > 1e-6


def _fd_check(fun, args, which, dims, steps, retract):
    r0 = fun(*args)
    J = np.zeros(r0.shape + (dims,))
    for c in range(dims):
        a = [np.array(x, copy=True) for x in args]
        a[which] = retract(a[which], c, steps[c])
        J[..., c] = (fun(*a) - r0) / steps[c]
    return J


def rot(C, c, h):
    """Perturb rotations on the body side by h rad about axis c."""
    e = np.zeros(3)
    e[c] = h
    return C @ exp_so3(e)


def add(x, c, h):
    """Perturb column c of stacked vectors by h."""
    x[:, c] += h
    return x


def test_imu_factor_jacobians_match_finite_differences(rolling_ship):
    log, traj = rolling_ship
    pre, tn = _preintegrate(log)
    k = slice(3, 6)
    pk = F.Preintegrated(pre.dt_s[k], pre.dR[k], pre.dP_m[k], pre.dV_mps[k], pre.H_bias[k], pre.cov[k], pre.bias_hat)
    st = traj.evaluate(tn[3:7])
    rng = np.random.default_rng(4)
    Ci = st.C_eb[:-1] @ exp_so3(rng.normal(0, 1e-3, (3, 3)))
    ri, vi = st.r_e_m[:-1] + rng.normal(0, 50, (3, 3)), st.v_e_mps[:-1] + rng.normal(0, 0.5, (3, 3))
    Cj, rj, vj = st.C_eb[1:], st.r_e_m[1:] + rng.normal(0, 50, (3, 3)), st.v_e_mps[1:]
    b = np.c_[rng.normal(0, 1e-4, (3, 3)), rng.normal(0, 1e-7, (3, 3))]
    _, Ji, Jj, Jb = F.imu_residuals(pk, Ci, ri, vi, Cj, rj, vj, b)

    def f(Ci, ri, vi, Cj, rj, vj, b):
        return F.imu_residuals(pk, Ci, ri, vi, Cj, rj, vj, b, jacobians=False)

    args = [Ci, ri, vi, Cj, rj, vj, b]
    for node, J in ((0, Ji), (1, Jj)):
        base = 3 * node
        num = np.concatenate([_fd_check(f, args, base, 3, [1e-7] * 3, rot),
                              _fd_check(f, args, base + 1, 3, [1e-2] * 3, add),
                              _fd_check(f, args, base + 2, 3, [1e-4] * 3, add)], axis=2)
        np.testing.assert_allclose(J, num, atol=2e-6 * np.abs(num).max() + 1e-9)
    num_b = _fd_check(f, args, 6, 6, [1e-4] * 3 + [1e-7] * 3, add)
    np.testing.assert_allclose(Jb, num_b, atol=1e-6 * np.abs(num_b).max() + 1e-9)


def test_imu_factor_kernel_equals_the_vectorised_factor(rolling_ship):
    """The numba pass the smoother uses (imu_residuals_kernel) gives the vectorised factor's
    residuals and Jacobians to rounding: at the truth, off it, and with the end attitude turned by
    up to nearly pi (the rotation residual's logarithm on every branch)."""
    log, traj = rolling_ship
    pre, tn = _preintegrate(log)
    st = traj.evaluate(tn)
    n = len(pre)
    rng = np.random.default_rng(11)
    Ci, ri, vi = st.C_eb[:-1], st.r_e_m[:-1] + rng.normal(0, 30, (n, 3)), st.v_e_mps[:-1]
    b = np.c_[rng.normal(0, 1e-4, (n, 3)), rng.normal(0, 1e-7, (n, 3))]
    axis = rng.normal(size=(n, 3))
    axis /= np.linalg.norm(axis, axis=1)[:, None]
    angle = np.linspace(0.0, np.pi - 1e-6, n)
    for Cj in (st.C_eb[1:], st.C_eb[1:] @ exp_so3(axis * angle[:, None])):
        args = (pre, Ci, ri, vi, Cj, st.r_e_m[1:], st.v_e_mps[1:] + rng.normal(0, 0.1, (n, 3)), b)
        ref, new = F.imu_residuals(*args), F.imu_residuals_kernel(*args)
        for r, q in zip(ref, new):
            np.testing.assert_allclose(q, r, rtol=0, atol=1e-11 * max(np.abs(r).max(), 1.0))


def test_measurement_jacobians_match_finite_differences():
    rng = np.random.default_rng(2)
    n = 4
    lat, lon = np.radians(rng.uniform(-80, 89.9, n)), np.radians(rng.uniform(-180, 180, n))
    r = frames.ecef_from_lla(lat, lon, rng.uniform(-5, 5, n))
    C = frames.C_en(lat, lon) @ frames.C_nb_from_rpy(*np.radians(rng.uniform(-20, 20, (3, n))))
    v = rng.normal(0, 8, (n, 3))
    aux = np.c_[rng.normal(0, 0.3, (n, 3)), rng.normal(0, 1e-3, n)]
    lever = np.array([5.0, -2.0, -20.0])
    fix_r = r + rng.normal(0, 10, (n, 3))
    cov = np.array([np.diag([25.0, 16.0, 100.0])] * n)
    dt = rng.uniform(-1, 1, n)

    def nav_num(f, C, r, v):
        args = [C, r, v]
        return np.concatenate([_fd_check(f, args, 0, 3, [1e-5] * 3, rot), _fd_check(f, args, 1, 3, [1e-2] * 3, add),
                               _fd_check(f, args, 2, 3, [1e-5] * 3, add)], axis=2)

    cases = [
        (lambda C, r, v: M.position_fix(C, r, fix_r, lat, lon, cov, lever, v, dt)[0],
         M.position_fix(C, r, fix_r, lat, lon, cov, lever, v, dt)[1]),
        (lambda C, r, v: M.height(r, np.zeros(n), np.full(n, 0.5))[0], M.height(r, np.zeros(n), np.full(n, 0.5))[1]),
        (lambda C, r, v: M.zero_velocity(v, 0.01)[0], M.zero_velocity(v, 0.01)[1]),
        (lambda C, r, v: M.log_speed(C, v, aux, np.full(n, 5.0), np.full(n, 0.05), np.array([0, 1, 0, 1]), True)[0],
         M.log_speed(C, v, aux, np.full(n, 5.0), np.full(n, 0.05), np.array([0, 1, 0, 1]), True)[1]),
    ]
    for f, J in cases:
        np.testing.assert_allclose(J, nav_num(f, C, r, v), atol=1e-5 * max(np.abs(J).max(), 1.0))
    # heading: the position term is left out on purpose (tiny); check the attitude columns
    fh = lambda C, r, v: M.heading(C, r, np.zeros(n), np.full(n, 1e-3))[0]
    J = M.heading(C, r, np.zeros(n), np.full(n, 1e-3))[1]
    np.testing.assert_allclose(J[:, :, 0:3], nav_num(fh, C, r, v)[:, :, 0:3], rtol=1e-5, atol=1e-3)
    # log: the auxiliary (current, scale factor) columns
    fa = lambda a: M.log_speed(C, v, a, np.full(n, 5.0), np.full(n, 0.05), np.array([0, 1, 0, 1]), True)[0]
    Ja = M.log_speed(C, v, aux, np.full(n, 5.0), np.full(n, 0.05), np.array([0, 1, 0, 1]), True)[2]
    num = _fd_check(fa, [aux], 0, 4, [1e-6] * 4, add)
    np.testing.assert_allclose(Ja, num, atol=1e-5 * np.abs(num).max())


def test_lever_arm_moves_the_fix_with_attitude():
    lat, lon = np.radians([45.0]), np.radians([10.0])
    r = frames.ecef_from_lla(lat, lon, 0.0)
    C = frames.C_en(lat, lon) @ frames.C_nb_from_rpy(0.0, 0.0, np.radians(90.0))
    # an antenna 10 m forward on a ship heading east sits 10 m east of the IMU
    fix = frames.ecef_from_lla(lat, lon, 0.0) + frames.C_en(lat, lon)[0] @ np.array([0.0, 10.0, 0.0])
    res, _ = M.position_fix(C, r, fix, lat, lon, np.eye(3)[None], np.array([10.0, 0.0, 0.0]))
    assert np.abs(res).max() < 1e-6


def test_gauss_markov_transition_is_stationary():
    p = fbias.BiasProcess("gauss_markov", 1.0, 1.0, 100.0)
    phi, q = p.transition(np.array([10.0]))
    # the stationary variance s^2 is preserved: phi^2 s^2 + q^2 = s^2
    np.testing.assert_allclose(phi**2 + q**2, 1.0, rtol=1e-12)
    cm = fbias.BiasProcess("constant_markov", 2.0, 0.5, 3600.0)
    assert cm.dim == 6 and np.allclose(cm.H, np.hstack([np.eye(3), np.eye(3)]))
    with pytest.raises(ValueError):
        fbias.BiasProcess("brownian", 1.0)


def test_robust_weights():
    u = np.array([0.5, 3.0, 5000.0])
    assert np.allclose(robust.weights(u, "none", 3.0), 1.0)
    h = robust.weights(u, "huber", 3.0)
    assert h[0] == 1.0 and h[1] == 1.0 and h[2] == pytest.approx(3.0 / 5000.0)
    c = robust.weights(u, "cauchy", 3.0)
    assert c[2] < 1e-6 < c[1] < c[0] <= 1.0
    # the loss is quadratic near zero for every kernel
    for k in robust.KERNELS:
        assert robust.loss(np.array([1e-3]), k, 3.0)[0] == pytest.approx(0.5e-6, rel=1e-3)


def test_jr_inv_inverts_the_right_jacobian():
    rng = np.random.default_rng(0)
    phi = rng.normal(0, 0.5, 3)
    d = rng.normal(0, 1e-7, 3)
    lhs = log_so3(exp_so3(phi) @ exp_so3(d))
    np.testing.assert_allclose(lhs, phi + jr_inv(phi) @ d, atol=1e-13)
