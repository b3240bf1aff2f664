"""Ideal IMU: exact gyro and accelerometer increments from the true trajectory.

A sample k covers ``(t_{k-1}, t_k]`` and holds the integrals a real strapdown IMU delivers:
``dtheta_k = int omega_is^s dt`` (rad) and ``dv_k = int f^s dt`` (m/s), both in sensor axes.
The integrands are smooth, so two-point Gauss-Legendre quadrature is exact to O(dt^5)
(relative error about 1e-11 for the sea-state motion at 100 Hz). With

* ``omega_is^s = C_sb omega_eb^b + C_se Omega_ie^e + omega_bs^s`` and
* ``f^s = C_se (a_e + 2 Omega x v_e - g(r_e))``,

where ``a_e, v_e`` are the ECEF-frame derivatives and ``g`` the model's normal gravity.
Coning and sculling are inside the integrals; the INS computer compensates them
(see :mod:`ins_fg.ins.strapdown`).
"""
from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np
from numpy.typing import NDArray

from . import frames
from .earth import OMEGA_IE_RADPS
from .modulation import Modulation
from .voyage import Trajectory

_GL = 0.5 / np.sqrt(3.0)


@dataclass
class ImuIncrements:
    """A block of IMU samples.

    Attributes
    ----------
    t_s : (n,) sample end times, s since voyage start.
    dtheta_rad : (n, 3) angle increments in sensor axes, rad.
    dv_mps : (n, 3) velocity increments in sensor axes, m/s.
    """

    t_s: NDArray
    dtheta_rad: NDArray
    dv_mps: NDArray


_gravity_xyz = frames.gravity_xyz


@numba.njit(cache=True)
def _body_rate_and_force(R, V, A, C, W):
    """omega_ib^b and f^b from ECEF kinematics (kernel of :func:`sensor_kinematics`)."""
    n = R.shape[0]
    wb = np.empty((n, 3))
    fb = np.empty((n, 3))
    Om = OMEGA_IE_RADPS
    for i in range(n):
        gx, gy, gz = _gravity_xyz(R[i, 0], R[i, 1], R[i, 2])
        fx = A[i, 0] - 2.0 * Om * V[i, 1] - gx
        fy = A[i, 1] + 2.0 * Om * V[i, 0] - gy
        fz = A[i, 2] - gz
        for j in range(3):
            fb[i, j] = C[i, 0, j] * fx + C[i, 1, j] * fy + C[i, 2, j] * fz
            wb[i, j] = W[i, j] + C[i, 2, j] * Om
    return wb, fb


def sensor_kinematics(traj: Trajectory, t_s: NDArray, modulation: Modulation | None):
    """Angular rate omega_is^s (rad/s), specific force f^s (m/s^2) and C_es at times ``t_s``."""
    st = traj.evaluate(t_s)
    w_b, f_b = _body_rate_and_force(st.r_e_m, st.v_e_mps, st.a_e_mps2, st.C_eb, st.omega_eb_b_radps)
    mod = modulation.evaluate(t_s, traj.duration_s) if modulation is not None else None
    if mod is None:
        return w_b, f_b, st.C_eb
    C_bs, w_bs_s = mod
    w_s = np.einsum("nji,nj->ni", C_bs, w_b) + w_bs_s
    f_s = np.einsum("nji,nj->ni", C_bs, f_b)
    return w_s, f_s, st.C_eb @ C_bs


def ideal_increments(traj: Trajectory, t_end_s: NDArray, dt_s: float,
                     modulation: Modulation | None = None) -> ImuIncrements:
    """Exact increments of an error-free IMU for samples ending at ``t_end_s``.

    Parameters
    ----------
    traj : Trajectory
        The truth.
    t_end_s : ndarray, shape (n,)
        Sample end times, s; each sample spans ``dt_s`` before it.
    dt_s : float
        Sample interval, s.
    modulation : Modulation, optional
        Rotation of the sensor frame relative to the hull.
    """
    t_mid = t_end_s - 0.5 * dt_s
    t_nodes = np.concatenate([t_mid - _GL * dt_s, t_mid + _GL * dt_s])
    w, f, _ = sensor_kinematics(traj, t_nodes, modulation)
    n = len(t_end_s)
    dth = 0.5 * dt_s * (w[:n] + w[n:])
    dv = 0.5 * dt_s * (f[:n] + f[n:])
    return ImuIncrements(np.asarray(t_end_s, float), dth, dv)
