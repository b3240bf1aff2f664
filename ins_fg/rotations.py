"""Rotation helpers on stacked arrays (the numba kernels carry their own scalar versions)."""
from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray


def log_so3(C: ArrayLike) -> NDArray:
    """Rotation vectors of rotation matrices, shape (..., 3); uses scipy for robustness near pi."""
    from scipy.spatial.transform import Rotation

    C = np.asarray(C, float)
    return Rotation.from_matrix(C.reshape(-1, 3, 3)).as_rotvec().reshape(C.shape[:-1])
