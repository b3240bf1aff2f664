"""The solver's fixed-lag window loop (ins_fg.smoothing.solver.fixed_lag) on linear chains: the
marginal priors are exact for a linear problem, so the last window and the static variable equal
the batch solution and its marginals, and the nodes made final in the first window equal the
batch solution of the data up to that window's end."""
import numpy as np
import pytest
from test_solver import Chain

from ins_fg.smoothing import solver as sv


class WindowChain(Chain):
    """The test chain, with the static prior only in the first window (later windows carry it in
    their marginal prior, as the Problem protocol asks)."""

    def blocks(self, x, lo, hi, prior):
        out = super().blocks(x, lo, hi, prior)
        if lo > 0:
            out = [b for b in out if not (b[0] == "prior" and np.all(b[1] == sv.STATIC))]
        return out


def _optimise(pb):
    return lambda x, lo, hi, prior: sv.gauss_newton(pb, x, lo=lo, hi=hi, prior=prior)


@pytest.mark.parametrize("P", [0, 2])
def test_fixed_lag_equals_batch_where_it_has_seen_the_same_data(P):
    n, D = 60, 4
    pb = WindowChain(n, D, P, seed=11 + P)
    x0 = (np.zeros((n, D)), np.zeros(P))
    t = np.arange(n) * 10.0
    stats = {}
    x, m, info = sv.fixed_lag(pb, x0, t, 150.0, 60.0, _optimise(pb), stats)
    assert info["max_window_nodes"] == 16
    assert stats["marginals_s"] > 0
    xb = sv.gauss_newton(pb, x0)
    mb = sv.marginals(pb, xb)
    scale = np.abs(xb[0]).max()
    # the windows start every 100 s (window 150 s, lag 60 s, final up to 90 s after the start):
    # [0, 16), [10, 26), ..., [50, 60): the last one has seen everything, it is the batch answer
    assert info["windows"] == 6
    lo = 50
    np.testing.assert_allclose(x[0][lo:], xb[0][lo:], rtol=1e-7, atol=1e-9 * scale)
    for k in (lo, n - 1):
        np.testing.assert_allclose(m.nodes[k], mb.nodes[k], rtol=1e-6, atol=1e-9 * np.abs(mb.nodes[k]).max())
    # an early node has seen less: its covariance is at least the batch one
    ev = np.linalg.eigvalsh(m.nodes[3] - mb.nodes[3])
    assert ev.min() > -1e-9 * np.abs(mb.nodes[3]).max()
    assert np.abs(x[0][3] - xb[0][3]).max() > 1e-6 * scale  # and its estimate differs
    # the first window is [0, 16) (t <= 150 s), final up to t <= 90 s: the batch of those 16 nodes
    x16 = sv.gauss_newton(pb, x0, lo=0, hi=16)
    np.testing.assert_allclose(x[0][:10], x16[0][:10], rtol=1e-7, atol=1e-9 * scale)
    if P:
        np.testing.assert_allclose(x[1], xb[1], rtol=1e-7)
        np.testing.assert_allclose(m.static, mb.static, rtol=1e-6)
        np.testing.assert_allclose(m.cross[n - 1], mb.cross[n - 1], rtol=1e-5,
                                   atol=1e-9 * np.abs(mb.cross[n - 1]).max())


def test_without_node_drops_only_that_nodes_measurements():
    pb = Chain(10, 3, 0, seed=3)
    x0 = (np.zeros((10, 3)), np.zeros(0))
    full = pb.blocks(x0, 0, 6, None)
    cut = sv.without_node(full, 5)
    kinds = {b[0]: b for b in cut}
    assert np.array_equal(kinds["between"][1], next(b for b in full if b[0] == "between")[1])
    meas_full = next(b for b in full if b[0] == "meas")
    if "meas" in kinds:
        assert 5 not in kinds["meas"][1]
        assert len(kinds["meas"][1]) == int(np.sum(meas_full[1][:, 0] != 5))
    assert "prior" in kinds
