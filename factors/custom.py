"""The smoother's factors as ``gtsam.CustomFactor``s, for use inside GTSAM's own optimisers.

This is the graph the smoother solves, one nonlinear factor per node interval (the same rows as
:func:`ins_fg.smoothing.solver.graph` stacks), over one ``Vector`` variable per node: the
tangent-space offset ``delta`` of that node from a reference state (``x = x_ref (+) delta``). It
lets a user drop the factors into their own GTSAM pipeline, and it is what
``benchmarks/bench_smoother.py`` hands to ``gtsam.LevenbergMarquardtOptimizer`` to measure the
cost of Python factors inside GTSAM's C++ optimisers (DOMAIN.md section 7). The rotation Jacobian
is taken at ``delta = 0`` (exact there; off by ``O(|delta_theta|)`` elsewhere), which is enough
for LM to converge.

The problem is used only through its methods (no import of :mod:`ins_fg`): ``n_nodes``,
``space.D``, ``interval_blocks(x_local, k)`` (the rows of interval ``k -> k + 1`` over a state
of nodes ``k, k + 1``) and ``retract_local(x, d, k0)``, as
:class:`ins_fg.smoothing.raw_imu.RawImuProblem` has them.
"""
from __future__ import annotations

import numpy as np


def custom_graph(problem, x_ref):
    """A ``gtsam.NonlinearFactorGraph`` of CustomFactors, zero initial ``Values``, and a function
    that turns a solution ``Values`` back into a state of the problem.

    Parameters
    ----------
    problem : RawImuProblem (see the module docstring); its weights and active fixes are used.
    x_ref : the problem's state at every node, the reference of the offsets.
    """
    import gtsam

    N = problem.n_nodes
    D = problem.space.D

    def local_state(values, k0: int, k1: int):
        d = np.stack([values.atVector(k) for k in range(k0, k1)])
        return problem.retract_local(x_ref, d, k0)

    def make(k: int):
        def error(this, values, H):
            xs = local_state(values, k, k + 2)
            res, Ai, Aj = [], [], []
            for kind, keys, As, b in problem.interval_blocks(xs, k):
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

        rows = len(error(None, _zero_values(k, k + 2, D), None))
        return gtsam.CustomFactor(gtsam.noiseModel.Unit.Create(rows), [k, k + 1], error)

    graph = gtsam.NonlinearFactorGraph()
    for k in range(N - 1):
        graph.add(make(k))
    values = gtsam.Values()
    for k in range(N):
        values.insert(k, np.zeros(D))

    def to_state(result):
        return local_state(result, 0, N)

    return graph, values, to_state


def _zero_values(k0: int, k1: int, D: int):
    import gtsam

    v = gtsam.Values()
    for k in range(k0, k1):
        v.insert(k, np.zeros(D))
    return v
