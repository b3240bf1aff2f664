"""The shared solver (ins_fg.smoothing.solver) on linear chains with and without a static variable:
the step and the marginal covariances equal the dense least-squares solution and the inverse of
its information matrix; the marginal prior of a fixed-lag window reproduces the batch answer."""
import numpy as np
import pytest

from ins_fg.smoothing import solver as sv


class Chain:
    """A random linear chain problem: x_{k+1} = F x_k + G theta + w, measurements of each node."""

    def __init__(self, n, D, P, seed):
        rng = np.random.default_rng(seed)
        self.n_nodes, self.D, self.P = n, D, P
        self.space = sv.Space(D, 10.0 ** rng.uniform(-4, 2, D), P, 10.0 ** rng.uniform(-6, 0, P))
        s, ss = self.space.scale, self.space.static_scale
        self.F = np.eye(D) + 0.1 * rng.normal(size=(n - 1, D, D))
        self.G = 0.3 * rng.normal(size=(n - 1, D, P)) * s[None, :, None] / ss[None, None, :] if P else None
        self.Wq = 1.0 / s  # process noise sigma = scale
        self.H = rng.normal(size=(n, 2, D)) / s[None, None, :]
        self.z = rng.normal(size=(n, 2))
        self.has_meas = rng.random(n) < 0.7
        self.sp0 = 3.0 * s
        self.spt = 2.0 * ss

    def blocks(self, x, lo, hi, prior):
        xn, th = x
        out = []
        i = np.arange(lo, hi - 1)
        if len(i):
            W = np.diag(self.Wq)
            pred = np.einsum("nij,nj->ni", self.F[i], xn[i])
            if self.P:
                pred += np.einsum("nij,j->ni", self.G[i], th)
            b = (xn[i + 1] - pred) * self.Wq
            Ai = -(W[None] @ self.F[i])
            Aj = np.repeat(W[None], len(i), 0)
            keys = np.stack([i, i + 1], 1)
            As = [Ai, Aj]
            if self.P:
                keys = np.c_[keys, np.full(len(i), sv.STATIC)]
                As.append(-(W[None] @ self.G[i]))
            out.append(("between", keys, As, b))
        if lo == 0:
            out.append(("prior", np.array([[0]]), [np.diag(1 / self.sp0)[None]], (xn[0] / self.sp0)[None]))
        elif prior is not None:
            out.append(prior(x))
        if self.P:
            out.append(("prior", np.array([[sv.STATIC]]), [np.diag(1 / self.spt)[None]], (th / self.spt)[None]))
        k = np.arange(lo, hi)[self.has_meas[lo:hi]]
        if len(k):
            res = np.einsum("nij,nj->ni", self.H[k], xn[k]) - self.z[k]
            out.append(("meas", k[:, None], [self.H[k]], res))
        return out

    def retract(self, x, d, ds, lo):
        xn = x[0].copy()
        xn[lo:lo + len(d)] += d
        return (xn, x[1] + ds if ds is not None else x[1])

    def update_weights(self, x, lo, hi):
        pass

    def local(self, x, k, x_lin):
        return x[0][k] - x_lin[0][k], (x[1] - x_lin[1]) if self.P else None

    def dense(self):
        """The whole problem as one dense least-squares system in [x_0 .. x_n-1, theta]."""
        x0 = (np.zeros((self.n_nodes, self.D)), np.zeros(self.P))
        nv = self.n_nodes * self.D + self.P
        rows, rhs = [], []
        for kind, keys, As, b in self.blocks(x0, 0, self.n_nodes, None):
            for r in range(len(keys)):
                A = np.zeros((b.shape[1], nv))
                for kk, Ak in zip(keys[r], As):
                    c = self.n_nodes * self.D if kk == sv.STATIC else kk * self.D
                    A[:, c:c + Ak.shape[2]] += Ak[r]
                rows.append(A)
                rhs.append(-b[r])
        A, y = np.vstack(rows), np.concatenate(rhs)
        sol = np.linalg.lstsq(A, y, rcond=None)[0]
        return sol, np.linalg.inv(A.T @ A)


@pytest.mark.parametrize("P", [0, 3])
def test_chain_solution_and_covariances_equal_dense_least_squares(P):
    pb = Chain(40, 5, P, seed=1 + P)
    x0 = (np.zeros((40, 5)), np.zeros(P))
    st = sv.new_stats()
    x = sv.gauss_newton(pb, x0, stats=st)
    assert st["converged"] and st["iterations"] <= 2
    sol, cov = pb.dense()
    D = 5
    np.testing.assert_allclose(x[0].ravel(), sol[:40 * D], rtol=1e-8, atol=1e-10 * np.abs(sol).max())
    m = sv.marginals(pb, x)
    for k in (0, 17, 39):
        ref = cov[k * D:(k + 1) * D, k * D:(k + 1) * D]
        np.testing.assert_allclose(m.nodes[k], ref, rtol=1e-7, atol=1e-9 * np.abs(ref).max())
    if P:
        np.testing.assert_allclose(x[1], sol[40 * D:], rtol=1e-8)
        np.testing.assert_allclose(m.static, cov[40 * D:, 40 * D:], rtol=1e-7)
        np.testing.assert_allclose(m.cross[17], cov[17 * D:18 * D, 40 * D:], rtol=1e-6,
                                   atol=1e-9 * np.abs(cov[17 * D:18 * D, 40 * D:]).max())


@pytest.mark.parametrize("P", [0, 2])
def test_marginal_prior_carries_the_past(P):
    """Eliminating the first nodes into a marginal prior and solving the rest gives the batch
    solution of the rest (a linear problem: exact)."""
    pb = Chain(30, 4, P, seed=7)
    x0 = (np.zeros((30, 4)), np.zeros(P))
    xb = sv.gauss_newton(pb, x0)
    cut = 12
    # the factors that involve nodes [0, cut): their measurements and the between factors up to cut
    full = pb.blocks(x0, 0, cut + 1, None)
    blocks = []
    for kind, keys, As, b in full:
        if kind == "meas":
            m = keys[:, 0] < cut
            blocks.append((kind, keys[m], [A[m] for A in As], b[m]))
        else:
            blocks.append((kind, keys, As, b))
    prior = sv.marginalise(pb, x0, 0, cut, None, blocks)
    # the static prior is already in the marginal: drop it from the window's blocks
    pb.blocks_orig = pb.blocks

    def blocks_rest(x, lo, hi, pr):
        return [b for b in pb.blocks_orig(x, lo, hi, pr) if not (b[0] == "prior" and b[1][0, 0] == sv.STATIC)]
    pb.blocks = blocks_rest
    xr = sv.gauss_newton(pb, x0, lo=cut, hi=30, prior=prior)
    np.testing.assert_allclose(xr[0][cut:], xb[0][cut:], rtol=1e-7, atol=1e-9 * np.abs(xb[0]).max())
    if P:
        np.testing.assert_allclose(xr[1], xb[1], rtol=1e-7)


def test_block_cholesky_step_equals_gtsam_qr():
    """A plain chain goes through its normal equations (block Cholesky, one refinement); the
    step equals GTSAM's QR of the same blocks, and a rank-deficient chain is left to GTSAM."""
    pb = Chain(20, 6, 0, seed=11)
    x0 = (np.random.default_rng(3).normal(size=(20, 6)) * pb.space.scale, np.zeros(0))
    B = pb.blocks(x0, 0, 20, None)
    system = sv.chain_system(B, pb.space, 0, 20)
    factors = sv.factor_chain(system)
    assert factors is not None
    d_chol = sv.solve_chain(system, factors, pb.space, B, 0)
    g = sv.graph(B, pb.space, 0, 20)
    d_qr, _, promise = sv.solve(g, 20, pb.space, with_model=True)
    s = pb.space.scale
    # normal equations with one refinement from the rows: here about 3e-8 of the step
    np.testing.assert_allclose(d_chol / s, d_qr / s, rtol=0, atol=1e-6 * np.max(np.abs(d_qr / s)))
    # the model decrease of the step equals GTSAM's error difference
    assert sv.model_decrease(B, d_chol, None, 0) == pytest.approx(promise, rel=1e-8)
    assert sv.model_decrease(B, d_qr, None, 0) == pytest.approx(promise, rel=1e-9)
    # the process model alone leaves the chain's start free: not positive definite, no step
    holed = [blk for blk in B if blk[0] == "between"]
    assert sv.factor_chain(sv.chain_system(holed, pb.space, 0, 20)) is None
    # a static variable: not a plain chain
    pb3 = Chain(10, 3, 2, seed=2)
    B3 = pb3.blocks((np.zeros((10, 3)), np.zeros(2)), 0, 10, None)
    assert sv.chain_system(B3, pb3.space, 0, 10) is None


def test_badly_conditioned_chain_step_is_accurate_or_left_to_qr():
    """60 nodes of a growing random chain: the information's condition number is far beyond
    1e12. The block-Cholesky step is either within 1e-5 of GTSAM's QR step (here about 1e-7) or
    refused."""
    pb = Chain(60, 6, 0, seed=11)
    x0 = (np.random.default_rng(3).normal(size=(60, 6)) * pb.space.scale, np.zeros(0))
    B = pb.blocks(x0, 0, 60, None)
    system = sv.chain_system(B, pb.space, 0, 60)
    d_chol = sv.solve_chain(system, sv.factor_chain(system), pb.space, B, 0)
    d_qr, _ = sv.solve(sv.graph(B, pb.space, 0, 60), 60, pb.space)
    s = pb.space.scale
    if d_chol is not None:
        assert np.max(np.abs(d_chol - d_qr) / s) <= 1e-5 * np.max(np.abs(d_qr / s))


@pytest.mark.parametrize("n, seed, stiff", [(40, 1, None), (200, 5, None), (300, 4, 1e-5)])
def test_cholesky_marginals_equal_gtsam_qr_marginals(n, seed, stiff):
    """The marginals of a plain chain from its block Cholesky factors (factored_marginals) equal
    GTSAM's QR marginals of the same blocks: to 1e-6 of each sigma on random chains (information
    condition numbers 1e15 to 1e17 in scaled units), 1e-5 with two nearly static states whose
    random walks are 1e5 times tighter than their scale (the raw-IMU scale factors' kind)."""
    pb = Chain(n, 6, 0, seed=seed)
    if stiff is not None:
        pb.Wq = pb.Wq.copy()
        pb.Wq[4:] /= stiff
        pb.F[:, 4:, :] = 0.0
        pb.F[:, 4:, 4:] = np.eye(2)
    x0 = (np.zeros((n, 6)), np.zeros(0))
    B = pb.blocks(x0, 0, n, None)
    factors = sv.factor_chain(sv.chain_system(B, pb.space, 0, n))
    assert factors is not None
    m_c = sv.factored_marginals(factors, pb.space).nodes
    m_q = sv.chain_covariances(sv.eliminate(sv.graph(B, pb.space, 0, n)), n, pb.space).nodes
    s_c, s_q = np.sqrt(np.einsum("nii->ni", m_c)), np.sqrt(np.einsum("nii->ni", m_q))
    tol = 1e-6 if stiff is None else 1e-5
    assert np.max(np.abs(s_c - s_q) / s_q) <= tol
    # the correlations too (the full blocks, relative to the diagonal)
    assert np.max(np.abs(m_c - m_q) / (s_q[:, :, None] * s_q[:, None, :])) <= tol
    # marginals() takes this path for a plain chain, and counts no QR marginals
    st = {}
    m = sv.marginals(pb, x0, stats=st)
    np.testing.assert_allclose(m.nodes, m_c, rtol=1e-12, atol=1e-14 * np.abs(m_c).max())
    assert st.get("qr_marginals", 0) == 0


def test_refinement_runs_until_the_correction_is_negligible():
    """solve_chain refines until a correction is worth at most CHOLESKY_ERROR_TOL of the cost
    (|A c|^2 / 2): the step it returns is then within that of GTSAM's QR step in the posterior's
    metric, whatever its length (here 1e3 state scales, 1e-5 of it in scale units); with a
    tolerance the first correction misses, a second one is made; with one correction allowed
    and missed, the step is refused (QR decides); the promised decrease it reports is
    model_decrease's."""
    pb = Chain(60, 6, 0, seed=11)
    x0 = (np.random.default_rng(3).normal(size=(60, 6)) * pb.space.scale * 1e3, np.zeros(0))
    B = pb.blocks(x0, 0, 60, None)
    zero_b = [(kind, keys, As, np.zeros_like(b)) for kind, keys, As, b in B]

    def run(steps, tol):
        old = sv.REFINE_STEPS, sv.CHOLESKY_ERROR_TOL
        sv.REFINE_STEPS, sv.CHOLESKY_ERROR_TOL = steps, tol
        try:
            system = sv.chain_system(B, pb.space, 0, 60)
            info = {}
            return sv.solve_chain(system, sv.factor_chain(system), pb.space, B, 0, info), info
        finally:
            sv.REFINE_STEPS, sv.CHOLESKY_ERROR_TOL = old

    d_qr, _ = sv.solve(sv.graph(B, pb.space, 0, 60), 60, pb.space)

    def err(d):  # |A (d - d_qr)|^2 / 2
        return -sv.model_decrease(zero_b, d - d_qr, None, 0)

    d, info = run(sv.REFINE_STEPS, sv.CHOLESKY_ERROR_TOL)
    assert d is not None and info["worth"] <= sv.CHOLESKY_ERROR_TOL
    assert err(d) <= sv.CHOLESKY_ERROR_TOL
    assert info["promise"] == pytest.approx(sv.model_decrease(B, d, None, 0), rel=1e-8)
    _, one = run(1, 0.0)  # what the first correction was worth
    assert one["refinements"] == 1 and 0.0 < one["worth"] < 1e-3
    d2, two = run(3, 0.5 * one["worth"])
    assert two["refinements"] >= 2 and d2 is not None and two["worth"] <= 0.5 * one["worth"]
    assert err(d2) <= one["worth"]
    d1, _ = run(1, 0.5 * one["worth"])
    assert d1 is None
    # Gauss-Newton on the plain chain: no QR step, the counters in the stats
    st = sv.new_stats()
    sv.gauss_newton(pb, x0, stats=st)
    assert st["qr_solves"] == 0 and st["refinements"] >= st["iterations"]
