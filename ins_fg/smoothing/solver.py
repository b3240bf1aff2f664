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

A plain chain (no static variable, every block on one node or on two neighbours) takes its
Gauss-Newton steps from its normal equations, block-tridiagonal, accumulated from the rows and
factored by block Cholesky in time order, with iterative refinement from the rows
(:func:`chain_system`, :func:`factor_chain`, :func:`solve_chain`, numba); an iteration whose
refinement does not settle (a condition number near the limit of the squared system), or whose
information is not positive definite, goes to GTSAM's QR below. Its marginals come from the
same factors (:func:`factored_marginals`: ``L L^T`` is the square-root information of a chain
Bayes net). A static variable is carried by every node as a copy tied to the next node's
(:func:`augment`), so the graph is always a chain. Elimination is QR in time order: each conditional is on the next
node, so the Bayes net is a chain and the marginal covariances follow by an O(n) backward
recursion (the Rauch-Tung-Striebel form of the square-root smoother), with no normal equations
formed.

:func:`gauss_newton` runs Gauss-Newton with a backtracking line search over the nodes
``[lo, hi)`` of a :class:`Problem`; a linear problem converges in one step (the second only
confirms it; a ``promise_tol`` on the linear model's promised decrease,
:func:`model_decrease`, can end a nonlinear problem one iteration earlier), and robust reweighting (IRLS) is the problem's ``update_weights`` called before
each step. :func:`marginalise` eliminates the oldest nodes of a fixed-lag window into one linear
factor on the first node that stays, and :func:`fixed_lag` runs the window loop over a whole
voyage with the problem's own optimisation of each window.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any, Protocol

import numba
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
REFINE_STEPS = 3
"""At most this many iterative-refinement steps of the block-Cholesky solve of a chain
(:func:`solve_chain`): it stops at the first whose correction passes :data:`CHOLESKY_ERROR_TOL`."""
CHOLESKY_ERROR_TOL = 1e-6
"""The block-Cholesky step is used when a refinement ``c`` was worth at most this much of the
cost, ``|A c|^2 / 2`` (the error left then moves no state by more than ``sqrt(2e-6)``, 0.14 %,
of its sigma); else GTSAM's QR solves that iteration."""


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


def model_decrease(blocks: list, d_nodes: NDArray, d_static: NDArray | None, lo: int) -> float:
    """The decrease of the cost that the linearised blocks promise for the step: ``cost(b) -
    cost(b + A d)``, natural units (the same number as GTSAM's ``error`` of the Gaussian graph
    at zero minus at the step, without a pass over the graph). Twice it is the step's squared
    Mahalanobis length under the linear model's information, so every state moved by at most
    ``sqrt(2 * decrease)`` of its marginal sigma."""
    total = 0.0
    for _, keys, As, b in blocks:
        lin = b.copy()
        for c, A in enumerate(As):
            kc = keys[:, c]
            if np.all(kc == STATIC):
                lin += np.einsum("nrp,p->nr", A, d_static)
            else:
                lin += np.einsum("nrd,nd->nr", A, d_nodes[kc - lo])
        total += 0.5 * (float(np.sum(b * b)) - float(np.sum(lin * lin)))
    return total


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
    _chain_covariance_recursion(R, Sn)  # R becomes the covariances
    Pn = R
    del Sn
    sc = sp.scale
    Pn *= sc[None, :, None]
    Pn *= sc[None, None, :]
    if not space.P:
        return Marginals(Pn)
    d = space.D
    return Marginals(Pn[:, :d, :d].copy(), Pn[0, d:, d:].copy(), Pn[:, :d, d:].copy())


# ----------------------------------------------------------------------------- the chain's normal equations
@numba.njit(cache=True)
def _row_groups(A1, A2, two):
    """The sparsity of a block's rows, shared by its ``n`` factors: for each row ``t`` the
    columns ``c1[t, :n1[t]]`` of ``A1`` (and ``c2[t, :n2[t]]`` of ``A2``) that are non-zero in
    any factor, and the groups of consecutive rows with the same columns (rows
    ``g[j] .. g[j + 1] - 1``): a process model's whitened IMU rows form one group, its random
    walks a group each."""
    n, r, D = A1.shape
    nz1 = np.zeros((r, D), np.bool_)
    nz2 = np.zeros((r, D), np.bool_)
    for q in range(n):
        for t in range(r):
            for c in range(D):
                if A1[q, t, c] != 0.0:
                    nz1[t, c] = True
                if two and A2[q, t, c] != 0.0:
                    nz2[t, c] = True
    c1 = np.zeros((r, D), np.int64)
    c2 = np.zeros((r, D), np.int64)
    n1 = np.zeros(r, np.int64)
    n2 = np.zeros(r, np.int64)
    for t in range(r):
        for c in range(D):
            if nz1[t, c]:
                c1[t, n1[t]] = c
                n1[t] += 1
            if nz2[t, c]:
                c2[t, n2[t]] = c
                n2[t] += 1
    g = np.zeros(r + 1, np.int64)
    ng = 0
    for t in range(r):
        same = t > 0
        if same:
            for c in range(D):
                if nz1[t, c] != nz1[t - 1, c] or nz2[t, c] != nz2[t - 1, c]:
                    same = False
                    break
        if not same:
            g[ng] = t
            ng += 1
    g[ng] = r
    return c1, n1, c2, n2, g[:ng + 1].copy()


@numba.njit(cache=True)
def _gather(A, q, t0, t1, cols, m, scale, G):
    """``G[:t1 - t0, :m]`` = the rows ``t0 .. t1 - 1`` of factor ``q`` at the columns ``cols``,
    scaled."""
    for t in range(t0, t1):
        for x in range(m):
            c = cols[x]
            G[t - t0, x] = A[q, t, c] * scale[c]


@numba.njit(cache=True)
def _accumulate(Hd, Ho, v, keys, A1, A2, two, b, scale, c1, n1, c2, n2, g):
    """Add the rows ``b + A1 dx_k1 (+ A2 dx_k2)`` (``k2 = k1 + 1``) to the chain's information
    ``Hd`` (node blocks), ``Ho`` (blocks ``k, k + 1``) and ``v = A^T b``, in scaled coordinates,
    on the non-zero columns of each group of rows (:func:`_row_groups`): the products are formed
    on the group's columns and added to the blocks once per group."""
    n, r, D = A1.shape
    G1 = np.zeros((r, D))
    G2 = np.zeros((r, D))
    H11 = np.empty((D, D))
    H12 = np.empty((D, D))
    H22 = np.empty((D, D))
    for q in range(n):
        k1 = keys[q, 0]
        k2 = keys[q, 1] if two else k1
        for j in range(len(g) - 1):
            t0, t1 = g[j], g[j + 1]
            nt = t1 - t0
            m1 = n1[t0]
            m2 = n2[t0] if two else 0
            if nt == 1 and m1 == 1 and m2 <= 1:
                # one row on one column of each node (a random walk): its products directly
                i1 = c1[t0, 0]
                a1 = A1[q, t0, i1] * scale[i1]
                bt = b[q, t0]
                if a1 != 0.0:
                    v[k1, i1] += a1 * bt
                    Hd[k1, i1, i1] += a1 * a1
                if m2:
                    i2 = c2[t0, 0]
                    a2 = A2[q, t0, i2] * scale[i2]
                    if a1 != 0.0:
                        Ho[k1, i1, i2] += a1 * a2
                    if a2 != 0.0:
                        v[k2, i2] += a2 * bt
                        Hd[k2, i2, i2] += a2 * a2
                continue
            if nt == 1:
                # a group of one row (a random walk, most measurements): its products added
                # directly, without staging them in H11, H12, H22 (the same sums)
                bt = b[q, t0]
                _gather(A1, q, t0, t1, c1[t0], m1, scale, G1)
                if m2:
                    _gather(A2, q, t0, t1, c2[t0], m2, scale, G2)
                for x in range(m1):
                    ax = G1[0, x]
                    if ax != 0.0:
                        ix = c1[t0, x]
                        v[k1, ix] += ax * bt
                        for y in range(x):
                            h = ax * G1[0, y]
                            Hd[k1, ix, c1[t0, y]] += h
                            Hd[k1, c1[t0, y], ix] += h
                        Hd[k1, ix, ix] += ax * ax
                        for y in range(m2):
                            Ho[k1, ix, c2[t0, y]] += ax * G2[0, y]
                for x in range(m2):
                    ax = G2[0, x]
                    if ax != 0.0:
                        ix = c2[t0, x]
                        v[k2, ix] += ax * bt
                        for y in range(x):
                            h = ax * G2[0, y]
                            Hd[k2, ix, c2[t0, y]] += h
                            Hd[k2, c2[t0, y], ix] += h
                        Hd[k2, ix, ix] += ax * ax
                continue
            _gather(A1, q, t0, t1, c1[t0], m1, scale, G1)
            if m2:
                _gather(A2, q, t0, t1, c2[t0], m2, scale, G2)
            H11[:m1, :m1] = 0.0
            H12[:m1, :m2] = 0.0
            H22[:m2, :m2] = 0.0
            for t in range(nt):
                bt = b[q, t0 + t]
                for x in range(m1):
                    ax = G1[t, x]
                    if ax != 0.0:
                        v[k1, c1[t0, x]] += ax * bt
                        for y in range(x + 1):  # the lower triangle: H11 is symmetric
                            H11[x, y] += ax * G1[t, y]
                        for y in range(m2):
                            H12[x, y] += ax * G2[t, y]
                for x in range(m2):
                    ax = G2[t, x]
                    if ax != 0.0:
                        v[k2, c2[t0, x]] += ax * bt
                        for y in range(x + 1):
                            H22[x, y] += ax * G2[t, y]
            for x in range(m1):
                ix = c1[t0, x]
                for y in range(x):
                    h = H11[x, y]
                    Hd[k1, ix, c1[t0, y]] += h
                    Hd[k1, c1[t0, y], ix] += h
                Hd[k1, ix, ix] += H11[x, x]
                for y in range(m2):
                    Ho[k1, ix, c2[t0, y]] += H12[x, y]
            for x in range(m2):
                ix = c2[t0, x]
                for y in range(x):
                    h = H22[x, y]
                    Hd[k2, ix, c2[t0, y]] += h
                    Hd[k2, c2[t0, y], ix] += h
                Hd[k2, ix, ix] += H22[x, x]


@numba.njit(cache=True)
def _cholesky(S, L):
    """Lower Cholesky factor of the symmetric ``S`` into ``L``; False if not positive definite."""
    D = S.shape[0]
    for j in range(D):
        s = S[j, j]
        for p in range(j):
            s -= L[j, p] * L[j, p]
        if not s > 0.0:
            return False
        ljj = np.sqrt(s)
        L[j, j] = ljj
        for i in range(j + 1, D):
            s = S[i, j]
            for p in range(j):
                s -= L[i, p] * L[j, p]
            L[i, j] = s / ljj
        for i in range(j):
            L[i, j] = 0.0
    return True


@numba.njit(cache=True)
def _forward(L, B):
    """``L^-1 B`` for lower-triangular ``L`` and a (D, m) ``B`` (in place, row by row)."""
    D, m = B.shape
    for i in range(D):
        for p in range(i):
            lip = L[i, p]
            if lip != 0.0:
                for c in range(m):
                    B[i, c] -= lip * B[p, c]
        lii = L[i, i]
        for c in range(m):
            B[i, c] /= lii


@numba.njit(cache=True)
def _factor_chain(Hd, Ho, L, MT):
    """Block Cholesky of the block-tridiagonal information: ``L[k]`` the node blocks,
    ``MT[k] = L[k]^-1 Ho[k]`` (so that the block below the diagonal is ``MT[k]^T``); ``L`` and
    ``MT`` may be ``Hd`` and ``Ho`` themselves (in place). Returns the first node whose block is
    not positive definite, or -1. (The loops run along rows, contiguous in memory.)"""
    n, D, _ = Hd.shape
    S = np.empty((D, D))
    for k in range(n):
        S[:, :] = Hd[k]
        if k > 0:
            M = MT[k - 1]
            for p in range(D):  # S -= M^T M, lower triangle
                for i in range(D):
                    mpi = M[p, i]
                    if mpi != 0.0:
                        for j in range(i + 1):
                            S[i, j] -= mpi * M[p, j]
            for i in range(D):
                for j in range(i):
                    S[j, i] = S[i, j]
        if not _cholesky(S, L[k]):
            return k
        if k < n - 1:
            MT[k] = Ho[k]
            _forward(L[k], MT[k])
    return -1


@numba.njit(cache=True)
def _forward_chain(L, MT, v, y):
    """``y = -L^-1 v`` of :func:`_factor_chain`'s block-bidiagonal ``L`` (rows ``L[k]`` on the
    diagonal, ``MT[k - 1]^T`` below it)."""
    n, D, _ = L.shape
    w = np.empty(D)
    for k in range(n):
        for i in range(D):
            w[i] = -v[k, i]
        if k > 0:
            for p in range(D):
                yp = y[k - 1, p]
                if yp != 0.0:
                    for i in range(D):
                        w[i] -= MT[k - 1, p, i] * yp
        for i in range(D):
            s = w[i]
            for p in range(i):
                s -= L[k, i, p] * y[k, p]
            y[k, i] = s / L[k, i, i]


@numba.njit(cache=True)
def _back_chain(T, S, d, x, transposed):
    """Back-substitution of a block upper-bidiagonal system, ``U_k x_k + S_k x_{k+1} = d_k`` from
    the last node back, into ``x``: ``U_k`` is ``T[k]`` (upper triangular) or, with
    ``transposed``, ``T[k]^T`` (``T[k]`` lower triangular, as :func:`_factor_chain` leaves it);
    ``S`` holds ``n - 1`` blocks or more (the last node's is not read)."""
    n, D = d.shape
    w = np.empty(D)
    for k in range(n - 1, -1, -1):
        for i in range(D):
            s = d[k, i]
            if k < n - 1:
                for p in range(D):
                    s -= S[k, i, p] * x[k + 1, p]
            w[i] = s
        if transposed:  # column-oriented: row i of T[k] is column i of U_k
            for i in range(D - 1, -1, -1):
                xi = w[i] / T[k, i, i]
                x[k, i] = xi
                for p in range(i):
                    w[p] -= T[k, i, p] * xi
        else:
            for i in range(D - 1, -1, -1):
                s = w[i]
                for p in range(i + 1, D):
                    s -= T[k, i, p] * x[k, p]
                x[k, i] = s / T[k, i, i]


def _solve_factored(L: NDArray, MT: NDArray, v: NDArray) -> NDArray:
    """The chain's Gauss-Newton step ``-H^-1 v`` from :func:`_factor_chain` (scaled coordinates):
    the forward pass, then the same back-substitution as a chain Bayes net's
    (:func:`chain_step`)."""
    y = np.empty_like(v)
    _forward_chain(L, MT, v, y)
    x = np.empty_like(v)
    _back_chain(L, MT, y, x, True)
    return x


@numba.njit(cache=True)
def _apply_rows(out, keys, A1, A2, two, scale, x, c1, n1, c2, n2, g):
    """Add ``A^T A x`` of the rows (as :func:`_accumulate` takes them) to ``out``, scaled
    coordinates, on the non-zero columns of each row (:func:`_row_groups`)."""
    n, r, D = A1.shape
    for q in range(n):
        k1 = keys[q, 0]
        k2 = keys[q, 1] if two else k1
        for t in range(r):
            m1 = n1[t]
            m2 = n2[t] if two else 0
            s = 0.0
            for i in range(m1):
                c = c1[t, i]
                s += A1[q, t, c] * scale[c] * x[k1, c]
            for i in range(m2):
                c = c2[t, i]
                s += A2[q, t, c] * scale[c] * x[k2, c]
            if s == 0.0:
                continue
            for i in range(m1):
                c = c1[t, i]
                out[k1, c] += A1[q, t, c] * scale[c] * s
            for i in range(m2):
                c = c2[t, i]
                out[k2, c] += A2[q, t, c] * scale[c] * s


def _chain_rows(blocks: list, lo: int):
    """The blocks as :func:`_accumulate` takes them: ``(keys - lo, A1, A2, two, b, groups)``
    with ``groups`` the rows' sparsity (:func:`_row_groups`)."""
    for _, keys, As, b in blocks:
        if len(keys) == 0:
            continue
        two = keys.shape[1] == 2
        A1 = np.ascontiguousarray(As[0], float)
        A2 = np.ascontiguousarray(As[1], float) if two else A1
        yield (np.asarray(keys, np.int64) - lo, A1, A2, two, np.ascontiguousarray(b, float), _row_groups(A1, A2, two))


def chain_system(blocks: list, space: Space, lo: int, n: int, work: dict | None = None):
    """The normal equations of the blocks of window ``[lo, lo + n)`` as a block-tridiagonal
    system in scaled coordinates, ``(Hd (n, D, D), Ho (n - 1, D, D), v (n, D))`` with
    ``H = A^T A`` and ``v = A^T b``; None when the blocks are not a plain chain (a static
    variable, a factor on two nodes that are not neighbours, no between block): those go
    through GTSAM's QR (:func:`graph`).

    ``work`` (a dict, optional) carries arrays from one call to the next: an earlier system's
    arrays of the same shape are zeroed and filled again (fresh pages of a voyage's ``Hd`` and
    ``Ho`` cost more than their arithmetic), and ``work["rows"]`` keeps these blocks' rows as
    :func:`solve_chain` takes them (pop it once solved: it holds the blocks)."""
    if space.P or n < 2 or not any(kind == "between" for kind, _, _, _ in blocks):
        return None
    for _, keys, _, _ in blocks:
        k = np.asarray(keys) - lo
        if len(k) and (np.any(k < 0) or np.any(k >= n) or k.shape[1] > 2 or
                       (k.shape[1] == 2 and np.any(k[:, 1] != k[:, 0] + 1))):
            return None
    D = space.D
    old = work.get("system") if work is not None else None
    if old is not None and old[0].shape == (n, D, D):
        Hd, Ho, v = old
        Hd.fill(0.0)
        Ho.fill(0.0)
        v.fill(0.0)
    else:
        Hd = np.zeros((n, D, D))
        Ho = np.zeros((n - 1, D, D))
        v = np.zeros((n, D))
    scale = np.asarray(space.scale, float)
    rows = list(_chain_rows(blocks, lo))
    for k, A1, A2, two, b, grp in rows:
        _accumulate(Hd, Ho, v, k, A1, A2, two, b, scale, *grp)
    if work is not None:
        work["system"] = (Hd, Ho, v)
        work["rows"] = (blocks, lo, rows)
    return Hd, Ho, v


def factor_chain(system) -> tuple[NDArray, NDArray] | None:
    """The block Cholesky factors ``(L, MT)`` of a :func:`chain_system`, in place of its ``Hd``
    and ``Ho`` (memory), or None when the information is not positive definite (to rounding):
    then GTSAM's QR decides."""
    Hd, Ho, _ = system
    if _factor_chain(Hd, Ho, Hd, Ho) >= 0:
        return None
    return Hd, Ho


def solve_chain(system, factors, space: Space, blocks: list, lo: int, info: dict | None = None,
                work: dict | None = None) -> NDArray | None:
    """The Gauss-Newton step of every node (natural units) from :func:`factor_chain`, with
    iterative refinement (the residual ``A^T (A x) + v`` from the rows of ``blocks``, window from
    node ``lo``) until a correction ``c`` is worth at most :data:`CHOLESKY_ERROR_TOL` of the cost,
    ``|A c|^2 / 2``, or :data:`REFINE_STEPS` corrections were made: the normal equations square
    the condition number (a plain solve of the navigation-grade strapdown problem is good to about
    1e-4 of the step); one refinement brings it to about 1e-8 of the step, a second one a long
    first step (``tests/test_solver.py``: GTSAM's QR as the reference). None when the last
    correction was still worth more: the caller takes GTSAM's QR instead.

    ``info`` (optional) receives ``refinements`` (the corrections made), ``worth`` (the last
    one's, ``|A c|^2 / 2``) and, for a step returned, ``promise``, the
    decrease of the cost the linear model promises for the step, ``-(x . v) - x . H x / 2``
    (scaled coordinates; :func:`model_decrease` of the step, from the products the refinement
    formed, without a pass over the blocks). ``work``: :func:`chain_system`'s, whose rows of
    the same ``blocks`` are taken instead of preparing them again."""
    v = system[2]
    L, MT = factors
    scale = np.asarray(space.scale, float)
    kept = work.get("rows") if work is not None else None
    rows = kept[2] if kept is not None and kept[0] is blocks and kept[1] == lo else list(_chain_rows(blocks, lo))
    x = _solve_factored(L, MT, v)
    Hx = np.zeros_like(x)
    for k, A1, A2, two, _b, grp in rows:
        _apply_rows(Hx, k, A1, A2, two, scale, x, *grp)
    ok = False
    steps = 0
    worth = np.inf
    for steps in range(1, REFINE_STEPS + 1):
        c = _solve_factored(L, MT, v + Hx)  # H x = -v: the residual, as a right-hand side "v"
        if not np.all(np.isfinite(c)):
            break
        x += c
        Hc = np.zeros_like(c)
        for k, A1, A2, two, _b, grp in rows:
            _apply_rows(Hc, k, A1, A2, two, scale, c, *grp)
        Hx += Hc
        # what the correction was worth, |A c|^2 / 2: a bound on the size of the error left, in
        # the metric of the posterior (near convergence the gradient A^T b is small and its
        # rounding large relative to it, but not relative to the sigmas)
        worth = 0.5 * float(np.sum(c * Hc))
        if worth <= CHOLESKY_ERROR_TOL:
            ok = True
            break
    if info is not None:
        info["refinements"] = steps
        info["worth"] = worth
    if not ok or not np.all(np.isfinite(x)):
        return None
    if info is not None:
        info["promise"] = -float(np.sum(x * v)) - 0.5 * float(np.sum(x * Hx))
    return x * scale[None, :]


def factored_marginals(factors, space: Space) -> Marginals:
    """Marginal covariances of every node from :func:`factor_chain`'s block Cholesky factors of a
    plain chain: ``H = L L^T = R^T R`` with the block upper-bidiagonal ``R`` (``R_k = L_k^T`` on
    the diagonal, ``MT_k`` beside it) is the square-root information of a chain Bayes net, so the
    backward recursion of :func:`chain_marginals` gives the diagonal blocks of ``H^-1`` in O(n)
    (``tests/test_solver.py``: GTSAM's QR marginals as the reference). The factors are
    overwritten."""
    L, MT = factors
    n, D, _ = L.shape
    _transpose_blocks(L)  # in place: R_k = L_k^T (no copy of the voyage's blocks)
    del factors
    return chain_marginals(ChainConditionals(L, MT, np.zeros((n, D)), space))


@numba.njit(cache=True)
def _transpose_blocks(A):
    """Each square block ``A[k]`` transposed in place."""
    n, D, _ = A.shape
    for k in range(n):
        for i in range(D):
            for j in range(i):
                t = A[k, i, j]
                A[k, i, j] = A[k, j, i]
                A[k, j, i] = t


def marginals(problem: Problem, x: Any, lo: int = 0, hi: int | None = None, prior: Any = None,
              stats: dict | None = None) -> Marginals:
    """Marginal covariances of the nodes ``[lo, hi)`` at ``x``: of a plain chain from the block
    Cholesky factors of its normal equations (:func:`factored_marginals`), else (a static
    variable, or an information not positive definite to rounding) from GTSAM's QR
    (:func:`chain_covariances`); ``stats["qr_marginals"]``, if given, counts the latter."""
    hi = problem.n_nodes if hi is None else hi  # type: ignore[attr-defined]
    B = problem.blocks(x, lo, hi, prior)
    system = chain_system(B, problem.space, lo, hi - lo)
    factors = factor_chain(system) if system is not None else None
    del system
    if factors is not None:
        del B
        return factored_marginals(factors, problem.space)
    if stats is not None:
        stats["qr_marginals"] = stats.get("qr_marginals", 0) + 1
    g = graph(B, problem.space, lo, hi - lo)
    del B
    return chain_covariances(eliminate(g), hi - lo, problem.space)


def new_stats() -> dict:
    """The solver's counters: iterations, cost and time split (s), convergence, warnings;
    ``qr_solves``, the Gauss-Newton steps of a plain chain that GTSAM's QR took because its normal
    equations could not (not positive definite, or the refinement did not settle), and
    ``refinements``, the block-Cholesky refinement steps (:func:`solve_chain`)."""
    return {"iterations": 0, "build_s": 0.0, "graph_s": 0.0, "solve_s": 0.0, "line_search_s": 0.0, "cost": np.nan,
            "converged": False, "warnings": [], "qr_solves": 0, "refinements": 0}


def gauss_newton(problem: Problem, x: Any, *, lo: int = 0, hi: int | None = None, prior: Any = None,
                 robust: bool = False, max_iterations: int = 20, stats: dict | None = None,
                 promise_tol: float | None = None) -> Any:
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
    promise_tol : float, optional. Also converged once a step that decreased the cost had been
        promised at most this decrease by the linear model (:func:`model_decrease`): the step moved
        no state by more than ``sqrt(2 promise_tol)`` of its marginal sigma, and Gauss-Newton's
        next step is smaller still. None: only the step-size and cost tests below.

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
    B_next = None
    work: dict = {}  # the chain's normal-equation arrays, reused from one iteration to the next
    for _ in range(max_iterations):
        if robust:
            problem.update_weights(x, lo, hi)
        t0 = time.perf_counter()
        # without reweighting, the blocks at the accepted step of the line search are this one's
        B = B_next if B_next is not None and not robust else problem.blocks(x, lo, hi, prior)
        B_next = None
        c0 = cost(B)
        t1 = time.perf_counter()
        # a plain chain: its normal equations in scaled coordinates, by block Cholesky; else
        # (a static variable, or not positive definite to rounding) GTSAM's QR
        system = chain_system(B, sp, lo, n, work)
        factors = factor_chain(system) if system is not None else None
        t2 = time.perf_counter()
        info: dict = {}
        d = solve_chain(system, factors, sp, B, lo, info, work) if factors is not None else None
        work.pop("rows", None)  # it holds the blocks
        stats["refinements"] += info.get("refinements", 0)
        ds = None
        if d is None:
            if system is not None:  # a plain chain the normal equations could not solve
                stats["qr_solves"] += 1
            g = graph(B, sp, lo, n)
            t2 = time.perf_counter()
            d, ds = solve(g, n, sp)
            del g
        del system, factors
        promise = info["promise"] if "promise" in info and d is not None and ds is None else model_decrease(B, d, ds, lo)
        del B  # the line search builds its own
        t3 = time.perf_counter()
        stats["build_s"] += t1 - t0
        stats["graph_s"] += t2 - t1
        stats["solve_s"] += t3 - t2
        stats["iterations"] += 1
        step = 1.0
        decreased = False
        for _ in range(8):
            xn = problem.retract(x, step * d, None if ds is None else step * ds, lo)
            B_next = None  # memory: a refused trial's blocks go before the next trial's are built
            B_next = problem.blocks(xn, lo, hi, prior)
            c1 = cost(B_next)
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
        if dmax < STEP_TOL or (c0 - c1) <= 1e-9 * max(c0, 1.0) or (promise_tol is not None and promise <= promise_tol):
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
    :data:`STEP_TOL` state scales. Each solve is :func:`chain_eliminate` (the graph built and
    eliminated a window at a time; ``graph_s`` counts both) and :func:`chain_step`. With
    ``stats["keep_conditionals"]`` the last solve's conditionals are left in
    ``stats["conditionals"]``: their ``R`` and ``S`` depend on the weights only, not on the state,
    so :func:`chain_marginals` of them are the marginals at the result."""
    n = hi - lo
    sp = problem.space
    stats["converged"] = False
    rel = np.inf
    prev = None
    for _ in range(max_iterations if robust else 1):
        if robust:
            problem.update_weights(x, lo, hi)
        # the chain eliminated a window at a time (bounded memory), then back-substituted
        prev = stats.pop("conditionals", None) or prev  # an earlier solve's: its arrays are reused
        t1 = time.perf_counter()
        cond = chain_eliminate(problem, x, lo, hi, prior, reuse=prev)
        t2 = time.perf_counter()
        d, ds = chain_step(cond)
        if stats.get("keep_conditionals"):  # the marginals at the result need the same R and S
            stats["conditionals"] = cond
        prev = cond
        del cond
        t3 = time.perf_counter()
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


# ----------------------------------------------------------------------------- windowed chain elimination
CHAIN_WINDOW_NODES = 1024
"""Nodes per window of :func:`chain_eliminate`: GTSAM holds one window's graph at a time."""


@dataclass
class ChainConditionals:
    """The Bayes net of a chain, as numpy arrays: the conditional of node ``k`` (scaled
    coordinates ``y = x / scale``, with each node's copy of the static variable, :func:`augment`)
    is ``R_k y_k + S_k y_{k+1} = d_k``; the last node's ``S`` is zero.

    Attributes
    ----------
    R : (n, D, D) upper triangular. S : (n, D, D), or (n - 1, D, D) (the last node's zero block
    left out). d : (n, D).
    space : Space, the problem's (not augmented) space.
    """

    R: NDArray
    S: NDArray
    d: NDArray
    space: Space


def _window_prior(A: NDArray, b: NDArray, key: int, space: Space):
    """The remainder of a window's elimination (``|A y - b|`` on node ``key``, scaled and
    augmented) as a prior block in natural units, for :meth:`Problem.blocks`."""
    D = space.D
    A_n = A[:, :D] / space.scale[None, :]
    if not space.P:
        blk = ("prior", np.array([[key]]), [A_n[None]], -b[None])
    else:
        A_s = A[:, D:] / space.static_scale[None, :]
        blk = ("prior", np.array([[key, STATIC]]), [A_n[None], A_s[None]], -b[None])
    return lambda x: blk


def chain_eliminate(problem: Problem, x: Any, lo: int = 0, hi: int | None = None, prior: Any = None,
                    window_nodes: int = CHAIN_WINDOW_NODES, reuse: ChainConditionals | None = None
                    ) -> ChainConditionals:
    """QR elimination of the chain ``[lo, hi)`` in time order, one window of ``window_nodes`` at a
    time: the same Bayes net as :func:`eliminate` of the whole :func:`graph` (to rounding), with
    memory bounded by one window's graph plus the compact conditionals.

    Each window ``[a, b)`` is the problem's blocks with the measurements of node ``b - 1`` left out
    (:func:`without_node`); its nodes ``a .. b - 2`` are eliminated, and the factor left on node
    ``b - 1`` is the prior of the next window ``[b - 1, ...)``, which has that node's measurements.
    The problem's state ``x`` is the linearisation point of every window (a linear problem's
    blocks are exact there). ``reuse``: conditionals of the same chain whose arrays are
    overwritten (fresh pages cost: a month's ``R`` and ``S`` are 0.3 GB).
    """
    import gtsam

    hi = problem.n_nodes if hi is None else hi  # type: ignore[attr-defined]
    n = hi - lo
    sp = problem.space
    D = sp.D + sp.P
    if reuse is not None and reuse.R is not None and reuse.S is not None and reuse.R.shape == (n, D, D):
        R, S, dv = reuse.R, reuse.S, reuse.d  # every entry is written below but the last node's S
        S[n - 1] = 0.0
        reuse.R = reuse.S = None
    else:
        R = np.zeros((n, D, D))
        S = np.zeros((n, D, D))
        dv = np.zeros((n, D))
    w = max(int(window_nodes), 2)
    a, pr = lo, prior
    while True:
        b = min(a + w, hi)
        last = b == hi
        blocks = problem.blocks(x, a, b, pr)
        if not last:
            blocks = without_node(blocks, b - 1)
        g = graph(blocks, sp, a, b - a)
        del blocks
        if last:
            bn = g.eliminateSequential(gtsam.Ordering.NaturalGaussianFactorGraph(g), gtsam.EliminateQR)
        else:
            order = gtsam.Ordering()
            for k in range(b - 1 - a):
                order.push_back(k)
            bn, rest = g.eliminatePartialSequential(order, gtsam.EliminateQR)
        for i in range(bn.size()):
            c = bn.at(i)
            k = int(c.firstFrontalKey())
            keys = [int(q) for q in c.keys()]
            A, rhs = c.jacobian()
            if A.shape[0] != D:
                raise SolverError(f"internal: the conditional of node {a + k} has {A.shape[0]} rows, not {D}")
            R[a - lo + k] = A[:, :D]
            dv[a - lo + k] = rhs
            if len(keys) > 1:
                if keys != [k, k + 1]:
                    raise SolverError(f"internal: node {a + k} is conditioned on {keys[1:]}, not on node {a + k + 1}")
                S[a - lo + k] = A[:, D:2 * D]
        del g, bn
        if last:
            break
        jf = gtsam.JacobianFactor(rest)
        keys = [int(q) for q in jf.keys()]
        if keys != [b - 1 - a]:
            raise SolverError(f"internal: the marginal after node {b - 2} is on {keys}, not on node {b - 1}")
        A, rhs = jf.jacobian()
        pr = _window_prior(A, rhs, b - 1, sp)
        del rest, jf
        a = b - 1
    return ChainConditionals(R, S, dv, sp)


def chain_step(cond: ChainConditionals) -> tuple[NDArray, NDArray | None]:
    """Back-substitution of :func:`chain_eliminate`'s conditionals: the step of every node
    (n, D) and of the static variable (P,) or None, natural units (as :func:`solve`)."""
    sp = cond.space
    y = np.zeros_like(cond.d)
    _back_chain(cond.R, cond.S, cond.d, y, False)
    scale = np.r_[sp.scale, sp.static_scale] if sp.P else sp.scale
    y *= scale[None, :]
    ds = y[0, sp.D:].copy() if sp.P else None
    return y[:, :sp.D], ds


@numba.njit(cache=True)
def _chain_covariance_recursion(R, S):
    """In place: ``R[k]`` (upper triangular) becomes the covariance ``P_k = R^-1 R^-T + G P_{k+1}
    G^T`` of node ``k``, ``G = -R_k^-1 S_k``, from the last node back; ``S[k]`` is overwritten
    (by ``R_k^-1 S_k``; ``S`` holds ``n`` blocks or ``n - 1``, the last node's being unused). Triangular solves, no explicit inverse of a general matrix; the loops
    run along rows (contiguous)."""
    n, D, _ = R.shape
    Ri = np.empty((D, D))
    T = np.empty((D, D))
    Pk = np.empty((D, D))
    for k in range(n - 1, -1, -1):
        U = R[k]
        last = k == n - 1
        G = S[k] if k < len(S) else U  # the last node's is not used: S may hold n - 1 blocks
        # Ri = U^-1 and G = U^-1 S_k, row by row from the bottom
        for i in range(D - 1, -1, -1):
            for j in range(D):
                Ri[i, j] = 0.0
            Ri[i, i] = 1.0
            for p in range(i + 1, D):
                uip = U[i, p]
                if uip != 0.0:
                    for j in range(p, D):
                        Ri[i, j] -= uip * Ri[p, j]
                    if not last:
                        for j in range(D):
                            G[i, j] -= uip * G[p, j]
            uii = U[i, i]
            for j in range(i, D):
                Ri[i, j] /= uii
            if not last:
                for j in range(D):
                    G[i, j] /= uii
        # Pk = Ri Ri^T: row i is sum_p Ri[i, p] (row p of Ri^T, lower triangular)
        for p in range(D):
            for j in range(D):
                T[p, j] = Ri[j, p]
        for i in range(D):
            for j in range(D):
                Pk[i, j] = 0.0
            for p in range(i, D):
                rip = Ri[i, p]
                for j in range(p + 1):
                    Pk[i, j] += rip * T[p, j]
        if not last:
            Pn = R[k + 1]
            # T = G P_{k+1}; Pk += T G^T, i.e. Pk[i, :] += sum_p T[i, p] G[:, p]
            for i in range(D):
                for j in range(D):
                    T[i, j] = 0.0
                for p in range(D):
                    gip = G[i, p]
                    if gip != 0.0:
                        for j in range(D):
                            T[i, j] += gip * Pn[p, j]
            for p in range(D):  # Ri is free: it holds G^T
                for j in range(D):
                    Ri[p, j] = G[j, p]
            for i in range(D):
                for p in range(D):
                    tip = T[i, p]
                    if tip != 0.0:
                        for j in range(D):
                            Pk[i, j] += tip * Ri[p, j]
        for i in range(D):  # symmetric to rounding: keep the mean of the two triangles
            U[i, i] = Pk[i, i]
            for j in range(i):
                U[i, j] = U[j, i] = 0.5 * (Pk[i, j] + Pk[j, i])


def chain_marginals(cond: ChainConditionals) -> Marginals:
    """Marginal covariances from :func:`chain_eliminate`'s conditionals by the backward recursion
    of :func:`chain_covariances`, ``P_k = R^-1 R^-T + G P_{k+1} G^T``, ``G = -R^-1 S``
    (:func:`_chain_covariance_recursion`, numba). The conditionals' arrays are overwritten
    (``R`` by the covariances)."""
    sp = cond.space
    R, S = cond.R, cond.S
    _chain_covariance_recursion(R, S)
    Pn = R
    cond.S = S = None
    sc = np.r_[sp.scale, sp.static_scale] if sp.P else sp.scale
    Pn *= sc[None, :, None]
    Pn *= sc[None, None, :]
    cond.R = None
    if not sp.P:
        return Marginals(Pn)
    d = sp.D
    return Marginals(Pn[:, :d, :d].copy(), Pn[0, d:, d:].copy(), Pn[:, :d, d:].copy())
