"""The solver shared by every smoothing problem: it knows no IMU, no INS type and no topic.

A problem is a chain of ``n`` node variables of one tangent dimension ``D`` (node ``k`` linked to
``k + 1`` by its process model), plus optionally one *static* variable of dimension ``P`` shared by
all of them (constant drifts, calibration coefficients). A problem hands the solver its residuals
as **blocks**, vectorised over the rows of one kind:

``(kind, keys, A_list, b)``
    ``kind`` (str) names the factor kind (``"between"`` for the process model, ``"prior"`` for
    a prior, anything else for a measurement). ``keys`` is ``(n, m)``: node indices, or
    :data:`STATIC` for the static variable. ``A_list`` holds ``m`` Jacobians, ``(n, r, D)`` for a
    node key and ``(n, r, P)`` for the static one, in *natural* units. ``b`` is ``(n, r)``, the
    whitened residual at the current state: the linearised residual is ``b + A dx``.

``"between"`` blocks have keys ``(k, k + 1)`` or ``(k, k + 1, STATIC)``; they define the chain's
intervals. The graph stacks each interval's rows with the measurement rows of its first node (the
last node's go to the last interval) into one ``gtsam.JacobianFactor``, so Python builds about
``n`` factors rather than ``6 n``. Every column is multiplied by its scale (:class:`Space`) before
GTSAM sees it, so that states in metres and in radians per second keep their precision.

A static variable is carried by every node as a copy tied to the next node's (:func:`augment`),
so the graph is always a chain. Elimination is QR in time order: each conditional is on the next
node, so the Bayes net is a chain and the marginal covariances follow by an O(n) backward
recursion (the Rauch-Tung-Striebel form of the square-root smoother), with no normal equations
formed.

:func:`gauss_newton` runs Gauss-Newton with a backtracking line search over the nodes
``[lo, hi)`` of a :class:`Problem`; a linear problem converges in one step (the second only
confirms it), and robust reweighting (IRLS) is the problem's ``update_weights`` called before
each step. :func:`marginalise` eliminates the oldest nodes of a fixed-lag window into one linear
factor on the first node that stays, and :func:`fixed_lag` runs the window loop over a whole
voyage with the problem's own optimisation of each window.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from .. import progress
from ..errors import InsFgError

STATIC = -1
"""Key of the static variable in a block's ``keys``."""
STALL_PROMISE = 1e-3
"""Without a decrease along the step, the solver has converged if the linear model promised less
than this fraction of the cost."""
STEP_TOL = 0.02
"""Converged when the largest step is below this many state scales."""


class SolverError(InsFgError):
    """An internal inconsistency of a problem's blocks (a bug, not bad input)."""


@dataclass(frozen=True)
class Space:
    """The variables' dimensions and natural scales.

    Attributes
    ----------
    D : int, node tangent dimension.
    scale : (D,) natural scale of each node state (its unit of order one).
    P : int, static variable dimension (0: no static variable).
    static_scale : (P,) natural scale of each static parameter.
    """

    D: int
    scale: NDArray
    P: int = 0
    static_scale: NDArray = field(default_factory=lambda: np.zeros(0))


class Problem(Protocol):
    """What the solver needs from a smoothing problem."""

    space: Space

    def blocks(self, x: Any, lo: int, hi: int, prior: Any) -> list:
        """Whitened residual blocks of nodes ``[lo, hi)`` (between-node factors ``k -> k + 1`` for
        ``lo <= k < hi - 1``), with ``prior`` (a :class:`MarginalPrior` or None) in place of the
        first node's prior when ``lo > 0``."""

    def retract(self, x: Any, d_nodes: NDArray, d_static: NDArray | None, lo: int) -> Any:
        """A copy of ``x`` with the steps ``d_nodes`` (nodes ``lo, lo + 1, ...``, natural units)
        and ``d_static`` applied."""

    def update_weights(self, x: Any, lo: int, hi: int) -> None:
        """Robust reweighting of the measurements of nodes ``[lo, hi)`` (may do nothing)."""

    def local(self, x: Any, k: int, x_lin: Any) -> tuple[NDArray, NDArray | None]:
        """The tangent difference ``x (-) x_lin`` at node ``k`` and of the static variable."""


def cost(blocks: list) -> float:
    """Half the sum of squared whitened residuals."""
    return float(sum(0.5 * np.sum(b**2) for _, _, _, b in blocks))


def _sep_factor(g, keys_row: NDArray, As_row: list, b_row: NDArray, space: Space, key_of) -> None:
    import gtsam

    terms = []
    for kk, A in zip(keys_row, As_row):
        s = space.static_scale if kk == STATIC else space.scale
        terms.append((key_of(int(kk)), A * s[None, :]))
    mdl = gtsam.noiseModel.Unit.Create(len(b_row))
    if len(terms) == 1:
        g.add(gtsam.JacobianFactor(terms[0][0], terms[0][1], -b_row, mdl))
    elif len(terms) == 2:
        g.add(gtsam.JacobianFactor(terms[0][0], terms[0][1], terms[1][0], terms[1][1], -b_row, mdl))
    else:
        g.add(gtsam.JacobianFactor(terms[0][0], terms[0][1], terms[1][0], terms[1][1], terms[2][0], terms[2][1],
                                   -b_row, mdl))


STATIC_TIE = 1e-6
"""With a static variable, every node carries a copy of it, tied to the next node's copy by rows
``(theta_{k+1} - theta_k) / (STATIC_TIE * static_scale)``: the graph stays a chain (GTSAM's
elimination of one variable shared by every factor costs O(n^2) in its variable index: 30x the
time for 10x the nodes), and the copies differ by a random walk of ``STATIC_TIE`` scales per
interval (1e-6: a relative change below 1e-4 over 10^4 intervals, in the sigmas below 1e-8)."""


def augmented_space(space: Space) -> Space:
    """The chain's space when each node carries the static variable: ``D + P``, no static."""
    return Space(space.D + space.P, np.r_[space.scale, space.static_scale], 0, np.zeros(0))


def augment(blocks: list, space: Space, lo: int) -> list:
    """Blocks with the static variable moved into each node's copy (see :data:`STATIC_TIE`): a
    static column goes to the row's (first) node, a static-only row to node ``lo``, and each
    between factor gets the tie rows."""
    D, P = space.D, space.P
    out = []
    for kind, keys, As, b in blocks:
        cols = list(range(keys.shape[1]))
        stat = [c for c in cols if np.all(keys[:, c] == STATIC)]
        node = [c for c in cols if c not in stat]
        m, r = b.shape
        A_st = sum(As[c] for c in stat) if stat else None
        if not node:
            A = np.zeros((m, r, D + P))
            A[:, :, D:] = A_st
            out.append((kind, np.full((m, 1), lo), [A], b))
            continue
        extra = P if kind == "between" else 0  # a between factor also gets the tie rows
        newA = []
        for i, c in enumerate(node):
            A = np.zeros((m, r + extra, D + P))
            A[:, :r, :D] = As[c]
            if i == 0 and A_st is not None:
                A[:, :r, D:] = A_st
            newA.append(A)
        keys2 = keys[:, node]
        if extra:
            tie = 1.0 / (STATIC_TIE * space.static_scale)
            idx = np.arange(P)
            newA[0][:, r + idx, D + idx] = -tie
            newA[1][:, r + idx, D + idx] = tie
            b2 = np.zeros((m, r + P))
            b2[:, :r] = b
            b = b2
        out.append((kind, keys2, newA, b))
    return out


def graph(blocks: list, space: Space, lo: int, n: int):
    """A ``gtsam.GaussianFactorGraph`` of the blocks of the window ``[lo, lo + n)``: node ``k`` is
    GTSAM key ``k - lo``. With a static variable, each node carries a copy of it
    (:func:`augment`), so every variable has dimension ``D + P``.

    Parameters
    ----------
    blocks : list of ``(kind, keys, A_list, b)``, see the module docstring.
    space : Space
    lo, n : int, the window's first node and its node count.
    """
    import gtsam

    if space.P:
        return graph(augment(blocks, space, lo), augmented_space(space), lo, n)
    D = space.D

    def key_of(k: int) -> int:
        if k == STATIC:
            raise SolverError("internal: a static key in a space without a static variable")
        return k - lo

    g = gtsam.GaussianFactorGraph()
    between = [blk for blk in blocks if blk[0] == "between"]
    if len(between) > 1:
        raise SolverError("internal: more than one between block")
    if not between:
        for _, keys, As, b in blocks:
            for r in range(len(keys)):
                _sep_factor(g, keys[r], [A[r] for A in As], b[r], space, key_of)
        return g
    _, bkeys, Bs, bb = between[0]
    n_int = len(bkeys)
    if n_int != n - 1 or int(bkeys[0, 0]) != lo:
        raise SolverError(f"internal: the between block covers {n_int} intervals from node {int(bkeys[0, 0])}, "
                          f"the window {n - 1} from node {lo}")
    parts_i, parts_j, parts_b = [Bs[0]], [Bs[1]], [bb]
    for kind, keys, As, b in blocks:
        if kind == "between":
            continue
        if kind == "prior" or keys.shape[1] != 1:
            for r in range(len(keys)):
                _sep_factor(g, keys[r], [A[r] for A in As], b[r], space, key_of)
            continue
        k = keys[:, 0] - lo
        A_node = As[0]
        # rank the rows within their interval (the last interval also carries the last node's):
        # each rank puts at most one measurement in each interval's factor
        slot = np.minimum(k, n_int - 1)
        order = np.argsort(slot, kind="stable")
        ks = slot[order]
        rank = np.empty(len(k), int)
        rank[order] = np.arange(len(ks)) - np.searchsorted(ks, ks)
        r = b.shape[1]
        for rk in range(int(rank.max()) + 1 if len(rank) else 0):
            sel = np.nonzero(rank == rk)[0]
            kk = k[sel]
            onj = kk >= n_int
            itv = np.minimum(kk, n_int - 1)
            Pi = np.zeros((n_int, r, D))
            Pj = np.zeros((n_int, r, D))
            Pb = np.zeros((n_int, r))
            Pi[itv[~onj]] = A_node[sel[~onj]]
            Pj[itv[onj]] = A_node[sel[onj]]
            Pb[itv] = b[sel]
            parts_i.append(Pi)
            parts_j.append(Pj)
            parts_b.append(Pb)
    s = space.scale[None, None, :]
    A_i = np.concatenate(parts_i, axis=1)
    A_i *= s
    A_j = np.concatenate(parts_j, axis=1)
    A_j *= s
    del parts_i, parts_j
    B = -np.concatenate(parts_b, axis=1)
    mdl = gtsam.noiseModel.Unit.Create(B.shape[1])
    JF = gtsam.JacobianFactor
    for m in range(n_int):
        g.add(JF(m, A_i[m], m + 1, A_j[m], B[m], mdl))
    return g


def eliminate(g):
    """QR elimination in natural (time) order: a chain Bayes net."""
    import gtsam

    return g.eliminateSequential(gtsam.Ordering.NaturalGaussianFactorGraph(g), gtsam.EliminateQR)


def solve(g, n: int, space: Space, with_model: bool = False):
    """The Gauss-Newton step of every node and of the static variable, natural units.

    Returns
    -------
    d_nodes : (n, D). d_static : (P,) or None.
    promise : float, only with ``with_model``: the decrease of the cost that the linear model
        promises for the step (GTSAM's ``error`` of the Gaussian graph at zero minus at the step).
    """
    import gtsam

    sp = augmented_space(space) if space.P else space
    vv = eliminate(g).optimize()
    d = np.zeros((n, sp.D))
    for k in range(n):
        d[k] = vv.at(k)
    d *= sp.scale[None, :]
    ds = d[0, space.D:].copy() if space.P else None
    d = d[:, :space.D]
    if not with_model:
        return d, ds
    zero = gtsam.VectorValues()
    for k in range(n):
        zero.insert(k, np.zeros(sp.D))
    return d, ds, float(g.error(zero) - g.error(vv))


@dataclass
class Marginals:
    """Marginal covariances, natural units.

    Attributes
    ----------
    nodes : (n, D, D) of every node.
    static : (P, P) of the static variable, or None.
    cross : (n, D, P) cross-covariance of each node with the static variable, or None.
    """

    nodes: NDArray
    static: NDArray | None = None
    cross: NDArray | None = None


def chain_covariances(bn, n: int, space: Space) -> Marginals:
    """Marginal covariances of every node (and of the static variable) from a chain Bayes net.

    With ``x_k = R^-1 (d - S x_{k+1}) + R^-1 e`` the backward recursion is
    ``P_k = R^-1 R^-T + G P_{k+1} G^T``, ``G = -R^-1 S`` (the Rauch-Tung-Striebel form of the
    square-root smoother): O(n), no normal equations. With a static variable the nodes carry its
    copies (:func:`augment`): its covariance is the copy's at the first node, the cross-covariance
    each node's with its own copy.
    """
    sp = augmented_space(space) if space.P else space
    D = sp.D
    conds = [bn.at(i) for i in range(bn.size())]
    by_key = {int(c.firstFrontalKey()): c for c in conds}
    if len(by_key) != n:
        raise SolverError("internal: the elimination did not give one conditional per node")
    R = np.zeros((n, D, D))
    Sn = np.zeros((n, D, D))
    for k in range(n):
        c = by_key[k]
        A = c.jacobian()[0]
        keys = [int(q) for q in c.keys()]
        R[k] = A[:, :D]
        if len(keys) > 1:
            if keys != [k, k + 1]:
                raise SolverError(f"internal: node {k} is conditioned on {keys[1:]}, not on node {k + 1}")
            Sn[k] = A[:, D:2 * D]
    del conds, by_key
    Ri = np.linalg.inv(R)
    del R
    Gx = Ri @ Sn
    del Sn
    Pn = Ri @ np.swapaxes(Ri, -1, -2)
    del Ri
    for k in range(n - 2, -1, -1):  # G = -Gx: the sign cancels in G P G^T
        Pn[k] += Gx[k] @ Pn[k + 1] @ Gx[k].T
    del Gx
    sc = sp.scale
    Pn *= sc[None, :, None]
    Pn *= sc[None, None, :]
    if not space.P:
        return Marginals(Pn)
    d = space.D
    return Marginals(Pn[:, :d, :d].copy(), Pn[0, d:, d:].copy(), Pn[:, :d, d:].copy())


def marginals(problem: Problem, x: Any, lo: int = 0, hi: int | None = None, prior: Any = None) -> Marginals:
    """Marginal covariances of the nodes ``[lo, hi)`` at ``x``."""
    hi = problem.n_nodes if hi is None else hi  # type: ignore[attr-defined]
    g = graph(problem.blocks(x, lo, hi, prior), problem.space, lo, hi - lo)
    return chain_covariances(eliminate(g), hi - lo, problem.space)


def new_stats() -> dict:
    """The solver's counters: iterations, cost and time split (s), convergence, warnings."""
    return {"iterations": 0, "build_s": 0.0, "graph_s": 0.0, "solve_s": 0.0, "line_search_s": 0.0, "cost": np.nan,
            "converged": False, "warnings": []}


def gauss_newton(problem: Problem, x: Any, *, lo: int = 0, hi: int | None = None, prior: Any = None,
                 robust: bool = False, max_iterations: int = 20, stats: dict | None = None) -> Any:
    """Gauss-Newton with a backtracking line search over nodes ``[lo, hi)`` (the others fixed).

    Parameters
    ----------
    problem : Problem
    x : the problem's state (every node; only ``[lo, hi)`` move).
    lo, hi : int, the window.
    prior : MarginalPrior or None, the marginal of everything before ``lo``.
    robust : bool, reweight (``problem.update_weights``) before every step.
    max_iterations : int
    stats : dict, updated in place (see :func:`new_stats`).

    Returns
    -------
    The new state. ``stats["converged"]`` says whether it converged; a warning says why not.
    """
    hi = problem.n_nodes if hi is None else hi  # type: ignore[attr-defined]
    stats = new_stats() if stats is None else stats
    for key, val in new_stats().items():
        stats.setdefault(key, val)
    n = hi - lo
    sp = problem.space
    if getattr(problem, "linear", False):
        return _linear(problem, x, lo, hi, prior, robust, max_iterations, stats)
    dmax = np.inf
    stats["converged"] = False
    for _ in range(max_iterations):
        if robust:
            problem.update_weights(x, lo, hi)
        t0 = time.perf_counter()
        B = problem.blocks(x, lo, hi, prior)
        c0 = cost(B)
        t1 = time.perf_counter()
        g = graph(B, sp, lo, n)
        t2 = time.perf_counter()
        d, ds, promise = solve(g, n, sp, with_model=True)
        t3 = time.perf_counter()
        stats["build_s"] += t1 - t0
        stats["graph_s"] += t2 - t1
        stats["solve_s"] += t3 - t2
        stats["iterations"] += 1
        step = 1.0
        decreased = False
        for _ in range(8):
            xn = problem.retract(x, step * d, None if ds is None else step * ds, lo)
            c1 = cost(problem.blocks(xn, lo, hi, prior))
            if c1 <= c0 * (1 + 1e-12):
                decreased = True
                break
            step *= 0.5
        stats["line_search_s"] += time.perf_counter() - t3
        rel = np.max(np.abs(d / sp.scale[None, :])) if n else 0.0
        if ds is not None and sp.P:
            rel = max(rel, float(np.max(np.abs(ds / sp.static_scale))))
        if not decreased:
            stats["cost"] = c0
            # converged if the linear model itself promises next to nothing (a flat, nonlinear
            # direction such as a loosely known start can still ask for a long step)
            if rel > 1.0 and promise > STALL_PROMISE * max(c0, 1.0):
                stats["warnings"].append(f"iteration {stats['iterations']}: no decrease along the Gauss-Newton step, "
                                         f"which promised {promise:.3g} of {c0:.6g}")
                stats["converged"] = False
            else:
                stats["converged"] = True
            break
        x = xn
        stats["cost"] = c1
        dmax = step * rel
        if dmax < STEP_TOL or (c0 - c1) <= 1e-9 * max(c0, 1.0):
            stats["converged"] = True
            break
    else:
        stats["warnings"].append(f"not converged after {max_iterations} Gauss-Newton iterations (last step "
                                 f"{dmax:.3g} state scales)")
    return x


def _linear(problem: Problem, x: Any, lo: int, hi: int, prior: Any, robust: bool, max_iterations: int,
            stats: dict) -> Any:
    """A problem whose residuals are affine in the state (``problem.linear``): one exact solve, no
    line search; under a robust kernel, iteratively reweighted solves until the step is below
    :data:`STEP_TOL` state scales."""
    n = hi - lo
    sp = problem.space
    stats["converged"] = False
    rel = np.inf
    for _ in range(max_iterations if robust else 1):
        if robust:
            problem.update_weights(x, lo, hi)
        t0 = time.perf_counter()
        B = problem.blocks(x, lo, hi, prior)
        t1 = time.perf_counter()
        g = graph(B, sp, lo, n)
        t2 = time.perf_counter()
        d, ds = solve(g, n, sp)
        t3 = time.perf_counter()
        stats["build_s"] += t1 - t0
        stats["graph_s"] += t2 - t1
        stats["solve_s"] += t3 - t2
        stats["iterations"] += 1
        x = problem.retract(x, d, ds, lo)
        rel = float(np.max(np.abs(d / sp.scale[None, :]))) if n else 0.0
        if ds is not None and sp.P:
            rel = max(rel, float(np.max(np.abs(ds / sp.static_scale))))
        if not robust or rel < STEP_TOL:
            stats["converged"] = True
            break
    else:
        stats["warnings"].append(f"the reweighting did not settle in {max_iterations} solves (last step {rel:.3g} "
                                 f"state scales)")
    t0 = time.perf_counter()
    stats["cost"] = cost(problem.blocks(x, lo, hi, prior))
    stats["build_s"] += time.perf_counter() - t0
    return x


class MarginalPrior:
    """A linear Gaussian factor on one node (and the static variable), from the nodes before it.

    ``| A_n (dx / scale) + A_s (ds / static_scale) - b |`` with ``(dx, ds) = problem.local(x, key,
    x_lin)``: linear about the linearisation point of that node when it was made, evaluated at
    the difference when the node moves later, in the way of GTSAM's ``LinearContainerFactor``.
    """

    def __init__(self, problem: Problem, key: int, A: NDArray, b: NDArray, x_lin: Any) -> None:
        self.problem, self.key, self.b, self.x_lin = problem, key, b, x_lin
        sp = problem.space
        self.A_n = A[:, :sp.D] / sp.scale[None, :]
        self.A_s = A[:, sp.D:] / sp.static_scale[None, :] if sp.P else None

    def __call__(self, x: Any) -> tuple:
        dn, dsv = self.problem.local(x, self.key, self.x_lin)
        res = self.A_n @ dn - self.b
        if self.A_s is None:
            return ("prior", np.array([[self.key]]), [self.A_n[None]], res[None])
        res = res + self.A_s @ dsv
        return ("prior", np.array([[self.key, STATIC]]), [self.A_n[None], self.A_s[None]], res[None])


def marginalise(problem: Problem, x: Any, lo: int, cut: int, prior: Any, blocks: list) -> MarginalPrior:
    """Eliminate nodes ``[lo, cut)`` into a :class:`MarginalPrior` on node ``cut`` (and on the
    static variable, when there is one: the node's copy of it, :func:`augment`).

    ``blocks`` are the problem's blocks of nodes ``[lo, cut + 1)`` with the between factors of
    ``[lo, cut)`` only: the factors that involve a node to be eliminated, and no others (the
    measurements of node ``cut`` stay in the window).
    """
    import gtsam

    n = cut + 1 - lo
    g = graph(blocks, problem.space, lo, n)
    order = gtsam.Ordering()
    for k in range(cut - lo):
        order.push_back(k)
    _, rest = g.eliminatePartialSequential(order, gtsam.EliminateQR)
    jf = gtsam.JacobianFactor(rest)
    A, b = jf.jacobian()
    keys = [int(q) for q in jf.keys()]
    if keys != [cut - lo]:
        raise SolverError(f"internal: the marginal after node {cut - 1} is on {keys}, not on node {cut}")
    return MarginalPrior(problem, cut, A, b, x)


def linear_custom_graph(problem: Problem, x0: Any):
    """The problem's factors, linearised at ``x0``, as ``gtsam.CustomFactor`` objects over the steps
    from ``x0`` (node ``k`` is key ``k`` with a ``D`` vector, the static variable key ``n``): the same
    rows that :func:`graph` stacks (each node with its copy of the static variable), one factor per
    node interval and one per prior, for GTSAM's own
    nonlinear optimisers (``benchmarks/bench_ins_output.py`` times
    ``gtsam.LevenbergMarquardtOptimizer`` on it). For a linear problem this is the problem itself.

    Returns
    -------
    graph : gtsam.NonlinearFactorGraph
    values : gtsam.Values, zero steps
    to_steps : callable(Values) -> (d_nodes (n, D), d_static (P,) or None), natural units
    """
    import gtsam

    n = problem.n_nodes  # type: ignore[attr-defined]
    sp = problem.space
    g = graph(problem.blocks(x0, 0, n, None), sp, 0, n)
    out = gtsam.NonlinearFactorGraph()

    def make(keys, As, b):
        keys = list(keys)
        As = [np.array(A) for A in As]
        b = np.array(b)

        def error(this, values, H):
            r = -b.copy()
            for q, A in zip(keys, As):
                r += A @ values.atVector(q)
            if H is not None:
                for i, A in enumerate(As):
                    H[i] = A
            return r

        return gtsam.CustomFactor(gtsam.noiseModel.Unit.Create(len(b)), keys, error)

    spa = augmented_space(sp) if sp.P else sp
    for i in range(g.size()):
        f = g.at(i)
        keys = [int(q) for q in f.keys()]
        A, b = f.jacobian()
        blocks = [A[:, j * spa.D:(j + 1) * spa.D] for j in range(len(keys))]
        out.add(make(keys, blocks, b))
    values = gtsam.Values()
    for k in range(n):
        values.insert(k, np.zeros(spa.D))

    def to_steps(result):
        d = np.stack([result.atVector(k) for k in range(n)]) * spa.scale[None, :]
        ds = d[0, sp.D:].copy() if sp.P else None
        return d[:, :sp.D], ds

    return out, values, to_steps


def without_node(blocks: list, k: int) -> list:
    """The blocks less the measurement and prior rows that involve node ``k`` (the between rows
    stay): with ``problem.blocks(x, lo, cut + 1, prior)`` and ``k = cut``, the factors that
    :func:`marginalise` eliminates."""
    out = []
    for kind, keys, As, b in blocks:
        if kind == "between":
            out.append((kind, keys, As, b))
            continue
        keep = ~np.any(keys == k, axis=1)
        if keep.all():
            out.append((kind, keys, As, b))
        elif keep.any():
            out.append((kind, keys[keep], [A[keep] for A in As], b[keep]))
    return out


def fixed_lag(problem: Problem, x: Any, t_s: NDArray, window_s: float, lag_s: float, optimise,
              stats: dict | None = None, on_final=None) -> tuple[Any, Marginals, dict]:
    """Fixed-lag smoothing: the problem's factors in a sliding window of bounded size.

    The window holds the nodes of ``window_s``. After ``optimise`` has solved it, the nodes older
    than ``window_s - lag_s`` are final: each has seen at least ``lag_s`` of later data. Their
    marginal covariances are taken inside the window (whose first node carries the marginal prior
    of everything before it), and then they are marginalised (:func:`marginalise`) into one linear
    factor on the first node that stays, and on the static variable. Work and memory per window
    are bounded by the window, so the cost grows linearly with the voyage.

    Parameters
    ----------
    problem : Problem
    x : the problem's starting state (every node).
    t_s : (n_nodes,) node times, s, increasing.
    window_s, lag_s : float, window length and lag, s (``0 < lag_s < window_s``).
    optimise : callable ``(x, lo, hi, prior) -> x``, the problem's optimisation of the window
        ``[lo, hi)`` (for example one or two :func:`gauss_newton` stages); it leaves the problem
        in the state its marginals are to be taken in (weights, active measurements).
    stats : dict, ``marginals_s`` (s) is added to.
    on_final : callable ``(x, lo, cut)``, optional, called after each window ``[lo, hi)`` is
        solved with the nodes ``[lo, cut)`` that become final in it (``cut = n_nodes`` for the
        last window), before they are marginalised: ``x`` is the window's solution, in which the
        between factor ``cut - 1 -> cut`` is still evaluated consistently (the next window moves
        node ``cut`` but not ``cut - 1``). The raw-IMU problem keeps those seams for its fit status.

    Returns
    -------
    x : the final state.
    marginals : Marginals, every node's from the window in which it became final; the static
        variable's from the last window.
    info : dict, ``windows`` (count) and ``max_window_nodes``.
    """
    stats = {} if stats is None else stats
    stats.setdefault("marginals_s", 0.0)
    N = problem.n_nodes  # type: ignore[attr-defined]
    sp = problem.space
    t = np.asarray(t_s, float)
    cov = np.zeros((N, sp.D, sp.D))
    cross = np.zeros((N, sp.D, sp.P)) if sp.P else None
    static = None
    prior = None
    lo = 0
    windows = 0
    max_nodes = 0
    # an estimate of the window count, for the progress line: each window moves on by about
    # window - lag, and the last one reaches to within a node of the end
    n_est = 1 + max(0, int(np.ceil((t[max(N - 2, 0)] - t[0] - window_s) / max(window_s - lag_s, 1e-9))))
    while lo < N:
        hi = int(np.searchsorted(t, t[lo] + window_s, side="right"))
        hi = min(max(hi, lo + 2), N)
        if hi >= N - 1:
            hi = N
        progress.report("fixed-lag window", windows + 1, windows + 1 if hi == N else max(n_est, windows + 2))
        max_nodes = max(max_nodes, hi - lo)
        x = optimise(x, lo, hi, prior)
        t_c = time.perf_counter()
        M = marginals(problem, x, lo, hi, prior)
        stats["marginals_s"] += time.perf_counter() - t_c
        windows += 1
        static = M.static
        if hi == N:
            if on_final is not None:
                on_final(x, lo, N)
            cov[lo:N] = M.nodes
            if cross is not None:
                cross[lo:N] = M.cross
            break
        cut = int(np.searchsorted(t, t[lo] + window_s - lag_s, side="right"))
        cut = min(max(cut, lo + 1), hi - 1)
        if on_final is not None:
            on_final(x, lo, cut)
        cov[lo:cut] = M.nodes[: cut - lo]
        if cross is not None:
            cross[lo:cut] = M.cross[: cut - lo]
        prior = marginalise(problem, x, lo, cut, prior, without_node(problem.blocks(x, lo, cut + 1, prior), cut))
        lo = cut
    return x, Marginals(cov, static, cross), {"windows": windows, "max_window_nodes": max_nodes}
