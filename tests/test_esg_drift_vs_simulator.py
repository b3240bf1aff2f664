"""The ESG drift factor (factors.esg_drift) against the linear error model and the nonlinear ESG
simulator: transitions evaluated along the INS's own output reproduce the INS's position error."""
import json

import numpy as np
import pytest
from helpers import scenario

from factors import esg_drift as ef
from ins_fg import frames
from ins_fg.ins import esg_error_model as EM
from ins_fg.io.mcap_log import read_log
from ins_fg.sensors.esg import COEF_NAMES, EsgDriftCoefficients
from ins_fg.simulate import build_truth, simulate
from ins_fg.smoother import SmootherConfig
from ins_fg.smoothing.esg import EsgOptions, EsgProblem
from ins_fg.units import DEG, HOUR

ROUTE = [[45.0, -30.0], [47.0, -28.0], [46.0, -24.0], [44.0, -25.0]]
ARCSEC = DEG / 3600.0


def _esg(hours, **sections):
    ins = {"type": "esg", "rate_hz": 1.0, "nav_rate_hz": 0.1, **sections.pop("ins", {})}
    return scenario(voyage={"duration_h": hours, "route": ROUTE, "speed_kn": 18.0}, ins=ins,
                    gyro={"preset": "esg_typical", "rrw_degph_rth": 0.0, "markov_sigma_degph": 0.0,
                          **sections.pop("gyro", {})}, **sections)


def _geometry_from_inputs(inp: EM.EsgTrajectoryInputs) -> ef.EsgGeometry:
    s_c = np.einsum("nji,kj->nki", inp.C_ic, inp.s_i)
    g = np.linalg.norm(inp.f_c_mps2, axis=1)
    return ef.EsgGeometry(inp.t_s, inp.C_ic, inp.C_ni, s_c, inp.f_c_mps2, inp.lat_rad, inp.height_m, g)


def test_transitions_match_the_linear_error_model():
    """Psi_k c summed over the nodes equals the error model's propagation of the drift inputs
    (both trapezoid rules on the same 60 s grid), and the position map equals its outputs."""
    sc = _esg(24.0, scenario={"seed": 3})
    traj = build_truth(sc, np.random.default_rng(sc.seed).spawn(7)[0])
    t = np.arange(0.0, 24 * HOUR + 1, 60.0)
    inp = EM.trajectory_inputs(traj, t, sc.ins.esg_spin_dec_deg, sc.ins.esg_spin_ra_deg, sc.start_ns, sc.ins.azimuth)
    rng = np.random.default_rng(0)
    coef = EsgDriftCoefficients.from_named_units(**{k: rng.normal(0.0, 0.003, 2) for k in COEF_NAMES})
    x_em = EM.propagate(inp, np.zeros(6), EM.drift_inputs(inp, coef))
    geo = _geometry_from_inputs(inp)
    model = ef.EsgDriftModel(np.full((2, 6), 1e-8))
    lay = ef.layout(model)
    nodes = np.r_[np.arange(0, len(t) - 1, 10), len(t) - 1]
    tr = ef.transitions(model, geo, nodes)
    c = np.zeros(lay.p)
    c[:12] = coef.as_array().reshape(-1)
    x = np.concatenate([np.zeros((1, lay.d)), np.cumsum(np.einsum("nij,j->ni", tr.Psi, c), axis=0)])
    peak = np.abs(x_em).max()
    assert peak > 1e-5  # rad: the drift really turns the axes
    np.testing.assert_allclose(x[:, :6], x_em[nodes], atol=1e-9 * peak / 1e-5)
    np.testing.assert_allclose(tr.Phi, np.eye(lay.d)[None].repeat(len(nodes) - 1, 0))
    Jr, _, Je, _ = ef.output_jacobians(lay, geo.take(nodes))
    out = EM.outputs(inp, x_em)
    np.testing.assert_allclose(np.einsum("nij,nj->ni", Jr, x), out["dr_ned_m"][nodes, :2], atol=1e-6 * 6.4e6 * peak)
    np.testing.assert_allclose(np.einsum("nij,nj->ni", Je, x)[:, 2], out["heading_error_rad"][nodes], atol=1e-6 * peak)


def test_random_rate_process_noise_matches_monte_carlo():
    """The random-walk and Markov rates' contribution to the spin-axis angles over a 2 h interval
    (Qd from the sub-step quadrature) matches a Monte Carlo of the continuous model on a fine grid."""
    sc = _esg(2.0)
    traj = build_truth(sc, np.random.default_rng(sc.seed).spawn(7)[0])
    t = np.arange(0.0, 2 * HOUR + 1, 60.0)
    inp = EM.trajectory_inputs(traj, t, sc.ins.esg_spin_dec_deg, sc.ins.esg_spin_ra_deg, sc.start_ns, sc.ins.azimuth)
    geo = _geometry_from_inputs(inp)
    K, sig, tau = 1e-10, 3e-9, 4 * HOUR
    model = ef.EsgDriftModel(np.full((2, 6), 1e-8), rrw_rts=K, markov_sigma_radps=sig, markov_tau_s=tau,
                             theta_white_rts=0.0)
    lay = ef.layout(model)
    assert lay.dyn["markov"] == slice(6, 12) and lay.dyn["rw"] == slice(12, 18) and lay.d == 18
    tr = ef.transitions(model, geo, np.array([0, len(t) - 1]))
    # Monte Carlo: rates start at zero; Euler on the 60 s grid with the coupling at each step's middle
    rng = np.random.default_rng(1)
    M = 6000
    G = ef.rate_coupling(geo)
    Gm = 0.5 * (G[1:] + G[:-1])
    h = 60.0
    m = np.zeros((M, 6))
    w = np.zeros((M, 6))
    th = np.zeros((M, 6))
    a = np.exp(-h / tau)
    for i in range(len(t) - 1):
        dm = sig * np.sqrt(1 - a * a) * rng.standard_normal((M, 6))
        dw = K * np.sqrt(h) * rng.standard_normal((M, 6))
        m_new, w_new = a * m + dm, w + dw
        th += h * (0.5 * (m + m_new) + 0.5 * (w + w_new)) @ Gm[i].T
        m, w = m_new, w_new
    mc = np.cov(np.c_[th, m, w].T)
    Q = tr.Qd[0]
    big = np.diag(Q)[:6] > 1e-3 * np.diag(Q)[:6].max()
    ratio = np.diag(mc)[:6][big] / np.diag(Q)[:6][big]
    assert np.all(np.abs(ratio - 1.0) < 0.1), ratio  # 6000 draws: about 2 % sampling error per variance
    np.testing.assert_allclose(np.diag(mc)[6:12], sig**2 * (1 - np.exp(-2 * 2 * HOUR / tau)), rtol=0.1)
    np.testing.assert_allclose(np.diag(mc)[12:18], K**2 * 2 * HOUR, rtol=0.1)


@pytest.fixture(scope="module")
def esg_log(tmp_path_factory):
    pick_b = [1.0, -2.0, 0.5, 1.5]
    sc = _esg(24.0, ins={"esg_pickoff_bias_arcsec": pick_b}, accel={"bias_ug": [30.0, -20.0, 10.0]},
              scenario={"seed": 5})
    path = tmp_path_factory.mktemp("esgdrift") / "v.mcap"
    simulate(sc, path)
    return read_log(path, with_imu=False), pick_b


def test_drift_factor_matches_the_nonlinear_simulator(esg_log):
    """24 h, three legs at 18 kn, esg_typical coefficients (no random terms), pick-off zero offsets
    and an accelerometer bias: the factor's transitions, evaluated along the INS's own output and
    readouts (not the truth) and propagated with the true coefficients, reproduce /ins/nav minus
    /truth/nav at every 10 min node to 1 % of the peak."""
    log, pick_b = esg_log
    pb = EsgProblem(log, SmootherConfig(), EsgOptions(node_interval_s=600.0))
    lay = pb.lay
    assert "pickoff_bias" in lay.static
    tp = json.loads(log.metadata["ins_fg.run"]["truth_parameters_json"])
    c = np.zeros(lay.p)
    co = tp["esg"]["drift"]["coefficients_si"]
    c[:12] = np.array([[co[k][j] for k in COEF_NAMES] for j in range(2)]).reshape(-1)
    c[lay.static["accel_bias"]] = tp["accel"]["ConstantBias"]["bias"][:2]
    c[lay.static["pickoff_bias"]] = np.array(pick_b) * ARCSEC
    X = np.zeros((pb.n_nodes, lay.d))
    for k in range(pb.n_nodes - 1):
        X[k + 1] = pb.tr.Phi[k] @ X[k] + pb.tr.Psi[k] @ c
    geo = pb.geo.take(pb.node_in_g)
    Jr_x, Jr_s, _, _ = ef.output_jacobians(lay, geo)
    pred = np.einsum("nij,nj->ni", Jr_x, X) + np.einsum("nij,j->ni", Jr_s, c)
    tn = log.nav["/truth/nav"]
    rt = frames.ecef_from_lla(np.radians(tn.lat_deg), np.radians(tn.lon_deg), tn.height_m)
    rt = np.stack([np.interp(pb.node_t, tn.t_s, rt[:, a]) for a in range(3)], 1)
    err = frames.error_ned_m(pb.nav["r"][pb.node_samp], rt)[:, :2]
    peak = np.abs(err).max()
    assert peak > 1000.0
    assert np.abs(pred - err).max() < 0.01 * peak, (np.abs(pred - err).max(), peak)
    # without the readout terms the match is lost: they matter
    pred0 = np.einsum("nij,nj->ni", Jr_x, X) + np.einsum("nij,j->ni", Jr_s[:, :, :12], c[:12])
    assert np.abs(pred0 - err).max() > 0.03 * peak
