"""Small rotation helpers on stacked arrays: skew matrices, exponential map, quaternion-free.

``scipy.spatial.transform.Rotation`` is used where a user-facing conversion is needed; these
helpers exist for the vectorised inner loops where building Rotation objects would cost more
than the arithmetic.
"""
from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray


def skew(v: ArrayLike) -> NDArray:
    """Skew-symmetric matrix ``[v x]`` of vectors, shape (..., 3, 3)."""
    v = np.asarray(v, float)
    z = np.zeros_like(v[..., 0])
    return np.stack([np.stack([z, -v[..., 2], v[..., 1]], -1),
                     np.stack([v[..., 2], z, -v[..., 0]], -1),
                     np.stack([-v[..., 1], v[..., 0], z], -1)], -2)


def exp_so3(phi: ArrayLike) -> NDArray:
    """Rotation matrices of rotation vectors (Rodrigues), shape (..., 3, 3); exact for small angles."""
    phi = np.asarray(phi, float)
    th2 = np.sum(phi * phi, axis=-1)[..., None, None]
    th = np.sqrt(th2)
    small = th2 < 1e-12
    with np.errstate(invalid="ignore", divide="ignore"):
        a = np.where(small, 1.0 - th2 / 6.0, np.sin(th) / np.where(small, 1.0, th))
        b = np.where(small, 0.5 - th2 / 24.0, (1.0 - np.cos(th)) / np.where(small, 1.0, th2))
    K = skew(phi)
    return np.eye(3) + a * K + b * (K @ K)


def log_so3(C: ArrayLike) -> NDArray:
    """Rotation vectors of rotation matrices, shape (..., 3); uses scipy for robustness near pi."""
    from scipy.spatial.transform import Rotation

    C = np.asarray(C, float)
    return Rotation.from_matrix(C.reshape(-1, 3, 3)).as_rotvec().reshape(C.shape[:-1])


def orthonormalize(C: ArrayLike) -> NDArray:
    """Nearest rotation matrices (polar decomposition by SVD), shape (..., 3, 3)."""
    U, _, Vt = np.linalg.svd(np.asarray(C, float))
    return U @ Vt
