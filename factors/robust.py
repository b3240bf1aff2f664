"""Robust kernels as iteratively reweighted least squares (IRLS) weights.

A measurement with whitened residual norm ``u`` gets weight ``w(u)`` on its squared residual;
rows are scaled by ``sqrt(w)``. ``huber``: ``w = 1`` for ``u <= k``, ``k / u`` beyond (bounded
influence). ``cauchy``: ``w = 1 / (1 + (u/k)^2)`` (redescending: a gross outlier has almost no
influence). ``none``: least squares.
"""
from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

KERNELS = ("huber", "cauchy", "none")


def weights(u: NDArray, kernel: str, k: float) -> NDArray:
    """IRLS weights of whitened residual norms ``u`` (dimensionless)."""
    u = np.abs(np.asarray(u, float))
    if kernel == "none":
        return np.ones_like(u)
    if kernel == "huber":
        return np.where(u <= k, 1.0, k / np.maximum(u, 1e-300))
    if kernel == "cauchy":
        return 1.0 / (1.0 + (u / k) ** 2)
    raise ValueError(f"robust kernel {kernel!r}: expected one of {', '.join(KERNELS)}")


def loss(u: NDArray, kernel: str, k: float) -> NDArray:
    """The robust loss rho(u) (equals u^2/2 for small u)."""
    u = np.abs(np.asarray(u, float))
    if kernel == "none":
        return 0.5 * u**2
    if kernel == "huber":
        return np.where(u <= k, 0.5 * u**2, k * u - 0.5 * k**2)
    return 0.5 * k**2 * np.log1p((u / k) ** 2)
