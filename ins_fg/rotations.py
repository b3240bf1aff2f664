"""Rotation helpers on stacked arrays (the numba kernels carry their own scalar versions).

Conventions: ``exp_so3(phi)`` is the matrix of the rotation vector ``phi`` (right-handed,
active), so ``C @ exp_so3(dphi)`` perturbs a direction-cosine matrix on its right (body side).
``jr_inv(phi)`` is the inverse right Jacobian of SO(3): ``log(exp(phi) exp(d)) ~ phi + jr_inv(phi) d``.
"""
from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray


def skew(v: ArrayLike) -> NDArray:
    """Cross-product matrices ``[v]x`` of vectors, shape (..., 3, 3)."""
    v = np.asarray(v, float)
    z = np.zeros(v.shape[:-1])
    return np.stack([np.stack([z, -v[..., 2], v[..., 1]], -1),
                     np.stack([v[..., 2], z, -v[..., 0]], -1),
                     np.stack([-v[..., 1], v[..., 0], z], -1)], -2)


def exp_so3(phi: ArrayLike) -> NDArray:
    """Rotation matrices of rotation vectors ``phi`` (rad), shape (..., 3, 3); exact to round-off."""
    phi = np.asarray(phi, float)
    th2 = np.sum(phi**2, axis=-1)[..., None, None]
    th = np.sqrt(th2)
    small = th2 < 1e-12
    safe = np.where(small, 1.0, th)
    a = np.where(small, 1.0 - th2 / 6.0, np.sin(safe) / safe)
    b = np.where(small, 0.5 - th2 / 24.0, (1.0 - np.cos(safe)) / np.where(small, 1.0, th2))
    K = skew(phi)
    return np.eye(3) + a * K + b * (K @ K)


def log_so3(C: ArrayLike) -> NDArray:
    """Rotation vectors of rotation matrices, shape (..., 3); uses scipy for robustness near pi."""
    from scipy.spatial.transform import Rotation

    C = np.asarray(C, float)
    return Rotation.from_matrix(C.reshape(-1, 3, 3)).as_rotvec().reshape(C.shape[:-1])


def jr_inv(phi: ArrayLike) -> NDArray:
    """Inverse right Jacobians of SO(3) at rotation vectors ``phi``, shape (..., 3, 3)."""
    phi = np.asarray(phi, float)
    th2 = np.sum(phi**2, axis=-1)[..., None, None]
    th = np.sqrt(th2)
    small = th2 < 1e-8
    safe = np.where(small, 1.0, th)
    c = np.where(small, 1.0 / 12.0 + th2 / 720.0,
                 1.0 / np.where(small, 1.0, th2) - (1.0 + np.cos(safe)) / (2.0 * safe * np.sin(safe)))
    K = skew(phi)
    return np.eye(3) + 0.5 * K + c * (K @ K)
