"""The raw-IMU problem's blocks as the solver gets them: the numba paths (heading and log rows,
the between rows written into a leaving state's arrays, the fixes' block alone, the fit status
from kept residuals) against the vectorised factors and a fresh build."""
from __future__ import annotations

import weakref

import numpy as np
import pytest
from helpers import scenario

from factors import measurements as fmeas
from ins_fg.io.mcap_log import read_log
from ins_fg.simulate import simulate
from ins_fg.smoothing import raw_imu
from ins_fg.smoothing.config import SmootherConfig


@pytest.fixture(scope="module")
def problem(tmp_path_factory):
    """1 h at 15 kn with sea state, 20 Hz nav-grade IMU, 10-min fixes, EM log and gyrocompass."""
    sc = scenario(voyage={"duration_h": 1.0, "route": [[45.0, -30.0], [45.5, -29.0]], "speed_kn": 15.0},
                  sea={"roll_amp_deg": 5.0, "pitch_amp_deg": 2.0, "yaw_amp_deg": 1.0, "heave_amp_m": 1.0},
                  ins={"rate_hz": 20.0}, gyro={"preset": "nav_rlg"}, accel={"preset": "nav_rlg"},
                  fixes={"interval_h": 1 / 6, "sigma_m": 10.0}, log={"enabled": True}, heading={"enabled": True})
    path = tmp_path_factory.mktemp("blocks") / "v.mcap"
    simulate(sc, path)
    log = read_log(path)
    cfg, _ = raw_imu.fill_imu_defaults(SmootherConfig(), log)
    p = raw_imu.prepare(log, cfg)
    prob = raw_imu.RawImuProblem(p)
    x, gate, _ = raw_imu.start_state(p, cfg, prob.L)
    return p, prob, x, gate


def _reference_aid_blocks(p, L, x, head_w, log_w):
    """The heading and log blocks from the vectorised factors (aid_attitude, measurements)."""
    out = {}
    hd, lg = p.headm, p.logm
    m = np.ones(len(hd["node"]), bool)
    k = hd["node"]
    C_use, _, M, _ = raw_imu.aid_attitude(p, x, hd, m)
    res, J = fmeas.heading(C_use, x.r[k], hd["z"], hd["sigma"])
    J[:, :, 0:3] = J[:, :, 0:3] @ np.swapaxes(M, -1, -2)
    w = np.sqrt(head_w)[:, None]
    out["heading"] = (raw_imu._pad(J * w[:, :, None], L, 0), res * w)
    k = lg["node"]
    m = np.ones(len(k), bool)
    C_use, v_use, M, dv_dth = raw_imu.aid_attitude(p, x, lg, m)
    res, J, Ja = fmeas.log_speed(C_use, v_use, x.aux[k][:, L.log_cols], lg["z"], lg["sigma"], lg["axis"],
                                 lg["through_water"])
    J[:, :, 0:3] = J[:, :, 0:3] @ np.swapaxes(M, -1, -2) + J[:, :, 6:9] @ dv_dth
    w = np.sqrt(log_w)[:, None]
    A = raw_imu._pad(J * w[:, :, None], L, 0)
    A[:, :, L.aux.start:L.aux.start + 4] = Ja * w[:, :, None]
    out["log"] = (A, res * w)
    return out


def test_heading_and_log_rows_equal_the_vectorised_factors(problem):
    p, prob, x, gate = problem
    rng = np.random.default_rng(3)
    nf = len(p.fixes["node"])
    head_w, log_w = rng.uniform(0.0, 1.0, len(p.headm["node"])), rng.uniform(0.0, 1.0, len(p.logm["node"]))
    got = {kind: (As[0], b) for kind, _, As, b in
           raw_imu.residual_blocks(p, prob.L, x, np.ones(nf), head_w, log_w, gate, kinds=("heading", "log"))}
    ref = _reference_aid_blocks(p, prob.L, x, head_w, log_w)
    assert set(got) == {"heading", "log"}
    for kind in ("heading", "log"):
        for g, r in zip(got[kind], ref[kind]):
            np.testing.assert_allclose(g, r, rtol=0, atol=1e-12 * np.abs(r).max())
    # a window of the voyage, from a state that holds its nodes only (the forward filter's calls)
    lo, hi = 40, 90
    blk = raw_imu.residual_blocks(p, prob.L, x.sub(lo, hi), np.ones(nf), head_w, log_w, gate, lo, hi, None,
                                  bhi=hi - 1, xoff=lo, with_prior=False)
    full = raw_imu.residual_blocks(p, prob.L, x, np.ones(nf), head_w, log_w, gate, lo, hi, None, with_prior=False)
    for (k1, K1, A1, b1), (k2, K2, A2, b2) in zip(blk, full):
        assert k1 == k2
        np.testing.assert_array_equal(K1, K2)
        for a1, a2 in zip(A1, A2):
            np.testing.assert_allclose(a1, a2, rtol=0, atol=1e-12 * max(np.abs(a2).max(), 1.0))
        np.testing.assert_allclose(b1, b2, rtol=0, atol=1e-12 * max(np.abs(b2).max(), 1.0))


def _same(b1, b2):
    assert [k for k, _, _, _ in b1] == [k for k, _, _, _ in b2]
    for (_, K1, A1, r1), (_, K2, A2, r2) in zip(b1, b2):
        np.testing.assert_array_equal(K1, K2)
        assert len(A1) == len(A2)
        for a1, a2 in zip(A1, A2):
            np.testing.assert_array_equal(a1, a2)
        np.testing.assert_array_equal(r1, r2)


def test_kept_arrays_and_the_fixes_block_alone_give_a_fresh_build(problem):
    """The problem's whole-voyage blocks at a new state (written into the last state's arrays
    once nothing else holds them), with other fixes active at the same state (the fixes' block
    rebuilt alone), equal a fresh residual_blocks; a list still held is never overwritten."""
    p, _, x, gate = problem
    prob = raw_imu.RawImuProblem(p)
    prob.fix_active = gate.copy()
    N = prob.n_nodes
    d = np.zeros((N, prob.L.D))
    d[:, 3:6] = 0.5
    x1, x2 = prob.retract(x, d, None, 0), prob.retract(x, -d, None, 0)
    ones = (np.ones(len(p.fixes["node"])), np.ones(len(prob.weights.head)), np.ones(len(prob.weights.log)))

    def fresh(xs, active):
        return raw_imu.residual_blocks(p, prob.L, xs, *ones, active)

    held = prob.blocks(x, 0, N, None)
    copy_held = [(k, K, [A.copy() for A in As], b.copy()) for k, K, As, b in held]
    _same(prob.blocks(x1, 0, N, None), fresh(x1, gate))  # `held` is alive: new arrays
    _same(held, copy_held)
    del held
    between_x1 = weakref.ref(prob._unweighted[2][0][2][0])  # (a reference would hold it)
    _same(prob.blocks(x2, 0, N, None), fresh(x2, gate))  # x1's arrays were free: reused
    assert between_x1() is not None and prob._unweighted[2][0][2][0] is between_x1()
    every = np.ones(len(p.fixes["node"]), bool)
    every[0] = not gate[0]
    prob.fix_active = every
    _same(prob.blocks(x2, 0, N, None), fresh(x2, every))


def test_fit_status_from_the_kept_residuals_equals_a_fresh_build(problem):
    p, _, x, _ = problem
    prob = raw_imu.RawImuProblem(p)
    prob.fix_active = np.ones(len(p.fixes["node"]), bool)
    prob.blocks(x, 0, prob.n_nodes, None)
    rejected = {"fix": np.arange(len(p.fixes["node"])) % 3 == 1, "heading": np.arange(len(p.headm["node"])) % 7 == 0,
                "log": np.arange(len(p.logm["node"])) % 5 == 2}
    prob.forget()
    assert prob._unweighted is None and prob._residuals is not None
    kept = prob.fit_status(x, rejected)
    prob._residuals = None
    built = prob.fit_status(x, rejected)
    assert kept == built


def test_measurement_norms_equal_the_vectorised_factors(problem):
    """The robust weights' residual norms (the blocks' numba rows at unit weight) against the
    vectorised heading and log factors, for a subset of the measurements."""
    p, _, x, _ = problem
    for kind, aid in (("heading", p.headm), ("log", p.logm)):
        m = np.arange(len(aid["node"])) % 4 != 1
        k = aid["node"][m]
        C_use, v_use, _, _ = raw_imu.aid_attitude(p, x, aid, m)
        if kind == "heading":
            res, _ = fmeas.heading(C_use, x.r[k], aid["z"][m], aid["sigma"][m])
        else:
            res, _, _ = fmeas.log_speed(C_use, v_use, x.aux[k][:, 0:4], aid["z"][m], aid["sigma"][m], aid["axis"][m],
                                        aid["through_water"])
        ref = np.linalg.norm(res, axis=1)
        np.testing.assert_allclose(raw_imu.measurement_norms(p, x, kind, m), ref, rtol=1e-12, atol=1e-12)


def test_a_forward_filter_breakdown_is_a_clear_error_naming_where(problem, monkeypatch):
    """Non-finite numbers inside the filter's numba loop (LinAlgError from its LAPACK fallback)
    become a SmootherError that names the nodes, their times and which inputs were not finite,
    not a traceback from inside numba."""
    from ins_fg.smoothing.config import SmootherError

    p, prob, _, _ = problem

    def broken(*args):
        args[6][:] = np.nan  # the IMU factors' residuals of the chunk
        raise np.linalg.LinAlgError("Array must not contain infs or NaNs.")

    monkeypatch.setattr(raw_imu, "_filter_nodes", broken)
    with pytest.raises(SmootherError, match=r"forward filter .* between nodes 0 and \d+ \(t = [\d.]+ to [\d.]+ s; "
                                            r"non-finite: the IMU factors' residuals; LinAlgError"):
        raw_imu.start_state(p, p.cfg, prob.L)
