"""The smoother's factors as ``gtsam.CustomFactor``s, for use inside GTSAM's own optimisers.

This is the graph the smoother solves, one nonlinear factor per node interval (the same rows as
:func:`ins_fg.smoother._graph` stacks), over one ``Vector`` variable per node: the tangent-space
offset ``delta`` of that node from a reference state (``x = x_ref (+) delta``). It lets a user
drop the factors into their own GTSAM pipeline, and it is what ``benchmarks/bench_smoother.py``
hands to ``gtsam.LevenbergMarquardtOptimizer`` to measure the cost of Python factors inside
GTSAM's C++ optimisers (DOMAIN.md section 7). The rotation Jacobian is taken at ``delta = 0``
(exact there; off by ``O(|delta_theta|)`` elsewhere), which is enough for LM to converge.
"""
from __future__ import annotations

import numpy as np


def custom_graph(p, L, x_ref, wts, fix_active):
    """A ``gtsam.NonlinearFactorGraph`` of CustomFactors, zero initial ``Values``, and a function
    that turns a solution ``Values`` back into a smoother state."""
    import gtsam

    from ins_fg import smoother as S

    N = len(p.node_t)

    def local_state(values, k0: int, k1: int):
        d = np.stack([values.atVector(k) for k in range(k0, k1)])
        return x_ref.sub(k0, k1).retract(d, L)

    def make(k: int):
        last = k == N - 2
        hi = k + 2 if last else k + 1

        def error(this, values, H):
            xs = local_state(values, k, k + 2)
            blocks = S._blocks(p, L, xs, wts.fix, wts.head, wts.log, fix_active, k, hi, None, bhi=k + 1, xoff=k)
            res, Ai, Aj = [], [], []
            for kind, keys, As, b in blocks:
                if kind == "between":
                    res.append(b[0])
                    Ai.append(As[0][0])
                    Aj.append(As[1][0])
                    continue
                for n in range(len(keys)):
                    res.append(b[n])
                    A = As[0][n]
                    Z = np.zeros_like(A)
                    (Ai if keys[n, 0] == k else Aj).append(A)
                    (Aj if keys[n, 0] == k else Ai).append(Z)
            if H is not None:
                H[0] = np.vstack(Ai)
                H[1] = np.vstack(Aj)
            return np.concatenate(res)

        rows = len(error(None, _zero_values(k, k + 2, L.D), None))
        return gtsam.CustomFactor(gtsam.noiseModel.Unit.Create(rows), [k, k + 1], error)

    graph = gtsam.NonlinearFactorGraph()
    for k in range(N - 1):
        graph.add(make(k))
    values = gtsam.Values()
    for k in range(N):
        values.insert(k, np.zeros(L.D))

    def to_state(result):
        return local_state(result, 0, N)

    return graph, values, to_state


def _zero_values(k0: int, k1: int, D: int):
    import gtsam

    v = gtsam.Values()
    for k in range(k0, k1):
        v.insert(k, np.zeros(D))
    return v
