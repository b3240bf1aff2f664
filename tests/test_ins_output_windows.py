"""INS-output smoothing with bounded memory (issue 13): the windowed chain elimination equals the
whole graph's, and the solver's fixed-lag loop over the INS-output problem equals the batch where
it has seen the same data."""
import dataclasses

import numpy as np
import pytest
from helpers import scenario

from ins_fg.io.mcap_log import read_log
from ins_fg.simulate import simulate
from ins_fg.smoother import SmootherConfig
from ins_fg.smoothing import solver as sv
from ins_fg.smoothing.ins_output import InsOutputOptions, InsOutputProblem

ROUTE = {"route": [[45.0, -30.0], [46.0, -20.0], [44.0, -10.0]], "speed_kn": 15.0}


@pytest.fixture(scope="module")
def log(tmp_path_factory):
    p = tmp_path_factory.mktemp("insmem") / "v.mcap"
    sc = scenario(voyage={"duration_h": 12.0, **ROUTE},
                  ins={"type": "semi_analytic", "rate_hz": 1.0, "nav_rate_hz": 0.1},
                  gyro={"model": "floated", "bias_sigma_degph": 0.007, "markov_sigma_degph": 0.004,
                        "markov_tau_h": 6.0},
                  accel={"bias_sigma_ug": 30.0}, fixes={"enabled": True, "interval_h": 2.0, "sigma_m": 30.0},
                  reset={"at_fixes": True, "kind": "position", "gate_m": 1e6})
    simulate(dataclasses.replace(sc, seed=3), p)
    return read_log(p, with_imu=False)


@pytest.mark.parametrize("window", [2, 7, 64, 10_000])
def test_windowed_elimination_equals_the_whole_graph(log, window):
    """Step and marginals of chain_eliminate (any window, down to two nodes) against GTSAM's
    elimination of the whole graph (solver.graph, solve, marginals)."""
    pb = InsOutputProblem(log, SmootherConfig(robust="none"), InsOutputOptions())
    x = pb.zero_state()
    n = pb.n_nodes
    d0, s0 = sv.solve(sv.graph(pb.blocks(x, 0, n, None), pb.space, 0, n), n, pb.space)
    m0 = sv.marginals(pb, x)
    cond = sv.chain_eliminate(pb, x, window_nodes=window)
    d1, s1 = sv.chain_step(cond)
    m1 = sv.chain_marginals(cond)
    sig = np.sqrt(np.einsum("nii->ni", m0.nodes))
    assert np.max(np.abs(d1 - d0) / sig) < 1e-6
    ssig = np.sqrt(np.diag(m0.static))
    assert np.max(np.abs(s1 - s0) / ssig) < 1e-6
    np.testing.assert_allclose(np.sqrt(np.einsum("nii->ni", m1.nodes)), sig, rtol=1e-7)
    np.testing.assert_allclose(m1.static, m0.static, rtol=1e-7, atol=1e-7 * np.max(np.abs(m0.static)))
    np.testing.assert_allclose(m1.cross, m0.cross, rtol=1e-6, atol=1e-7 * np.max(np.abs(m0.cross)))


def test_solver_fixed_lag_on_the_ins_output_problem(log):
    """solver.fixed_lag over the INS-output problem (least squares; each window eliminated by
    chain_eliminate with the marginal prior of the windows before): the last window's nodes, which
    have seen the whole voyage, and the static parameters equal the batch's; every node lies within
    a few sigma of the batch."""
    pb = InsOutputProblem(log, SmootherConfig(robust="none"), InsOutputOptions())
    x0 = pb.zero_state()
    xb = sv.gauss_newton(pb, x0)
    mb = sv.chain_marginals(sv.chain_eliminate(pb, xb))

    def optimise(x, lo, hi, prior):
        return sv.gauss_newton(pb, x, lo=lo, hi=hi, prior=prior)

    xf, mf, info = sv.fixed_lag(pb, x0, pb.node_t, 4 * 3600.0, 2 * 3600.0, optimise)
    assert info["windows"] >= 4 and info["max_window_nodes"] <= 4 * 60 + 1 + 3  # the grid, the fixes' nodes
    sig = np.sqrt(np.einsum("nii->ni", mb.nodes))
    e = np.abs(xf[0] - xb[0]) / sig
    last = pb.node_t >= pb.node_t[-1] - 2 * 3600.0
    assert np.max(e[last]) < 1e-6
    assert np.max(np.abs(xf[1] - xb[1]) / np.sqrt(np.diag(mb.static))) < 1e-6
    np.testing.assert_allclose(mf.static, mb.static, rtol=1e-6, atol=1e-7 * np.max(np.abs(mb.static)))
    np.testing.assert_allclose(np.sqrt(np.einsum("nii->ni", mf.nodes[last])), sig[last], rtol=1e-6)
    assert 1e-3 < np.max(e) < 5.0  # the earlier nodes have not seen the later fixes
