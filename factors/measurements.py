"""Measurement factors of the voyage smoother, vectorised over measurements.

Every function takes the node states the measurements attach to and returns *whitened*
residuals ``W (h(x) - z)`` and Jacobians ``W dh/dx`` with respect to the node tangent
``[dtheta_b, dr_e, dv_e]`` (see :mod:`factors.earth_imu`) and, for the log, the auxiliary state
``[c_e (3), k]``: the water current in ECEF (m/s) and the log scale-factor error. Shapes:
``res (n, d)``, ``J_nav (n, d, 9)``.
"""
from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from ins_fg import frames
from ins_fg.rotations import skew

AUX_DIM = 4
ENU_TO_NED = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])


def position_fix(C_eb: NDArray, r_e_m: NDArray, fix_r_e_m: NDArray, fix_lat_rad: NDArray, fix_lon_rad: NDArray,
                 cov_enu_m2: NDArray, lever_arm_b_m: NDArray, v_e_mps: NDArray | None = None,
                 dt_s: NDArray | None = None) -> tuple[NDArray, NDArray]:
    """Geodetic position fix of an antenna at ``lever_arm_b_m`` (body axes) from the IMU.

    The residual is the antenna position minus the fix, in the fix's NED frame, whitened with the
    fix's own covariance (``cov_enu_m2``, as ``foxglove.LocationFix`` gives it). A fix taken
    ``dt_s`` after its node is compared with the node position moved on by ``v_e_mps * dt_s``.
    """
    C_ne = np.swapaxes(frames.C_en(fix_lat_rad, fix_lon_rad), -1, -2)
    cov_ned = ENU_TO_NED @ cov_enu_m2 @ ENU_TO_NED
    W = np.linalg.inv(np.linalg.cholesky(cov_ned))
    l_b = np.asarray(lever_arm_b_m, float)
    r_ant = r_e_m + np.einsum("nij,j->ni", C_eb, l_b)
    J = np.zeros((len(r_e_m), 3, 9))
    if dt_s is not None:
        r_ant = r_ant + v_e_mps * dt_s[:, None]
        J[:, :, 6:9] = np.eye(3) * dt_s[:, None, None]
    res = np.einsum("nij,nj->ni", W @ C_ne, r_ant - fix_r_e_m)
    J[:, :, 0:3] = -C_eb @ skew(l_b)
    J[:, :, 3:6] = np.eye(3)
    return res, W @ C_ne @ J


def height(r_e_m: NDArray, height_ref_m: NDArray, sigma_m: NDArray,
           lla: tuple[NDArray, NDArray, NDArray] | None = None) -> tuple[NDArray, NDArray]:
    """Geodetic height against a reference (sea level, or minus a depth-gauge depth). ``lla``:
    the geodetic latitude, longitude (rad) and height (m) of ``r_e_m`` when the caller has them
    (else computed here)."""
    lat, lon, h = frames.lla_from_ecef(r_e_m) if lla is None else lla
    s = np.asarray(sigma_m, float)
    res = ((h - height_ref_m) / s)[:, None]
    J = np.zeros((len(h), 1, 9))
    J[:, 0, 3:6] = frames.up_ecef(lat, lon) / s[:, None]
    return res, J


def heading(C_eb: NDArray, r_e_m: NDArray, heading_rad: NDArray, sigma_rad: NDArray,
            C_ne: NDArray | None = None) -> tuple[NDArray, NDArray]:
    """True heading (gyrocompass or GNSS compass), wrapped residual.

    The dependence of heading on position (the north direction moves with the ship) is left out
    of the Jacobian: about 1.6e-7 rad per metre at 45 deg, far below any compass's noise.
    ``C_ne`` (n, 3, 3): ECEF to the NED frame at ``r_e_m``, when the caller has it (else
    computed here from the geodetic latitude and longitude of ``r_e_m``).
    """
    if C_ne is None:
        lat, lon, _ = frames.lla_from_ecef(r_e_m)
        C_ne = np.swapaxes(frames.C_en(lat, lon), -1, -2)
    c = C_ne @ C_eb
    psi = np.arctan2(c[:, 1, 0], c[:, 0, 0])
    s = np.asarray(sigma_rad, float)
    res = (((psi - heading_rad + np.pi) % (2 * np.pi)) - np.pi) / s
    den = c[:, 0, 0] ** 2 + c[:, 1, 0] ** 2
    J = np.zeros((len(psi), 1, 9))
    # d c[i,0] = c[i,1] dth_z - c[i,2] dth_y
    J[:, 0, 1] = (-c[:, 0, 0] * c[:, 1, 2] + c[:, 1, 0] * c[:, 0, 2]) / den
    J[:, 0, 2] = (c[:, 0, 0] * c[:, 1, 1] - c[:, 1, 0] * c[:, 0, 1]) / den
    return res[:, None], J / s[:, None, None]


def log_speed(C_eb: NDArray, v_e_mps: NDArray, aux: NDArray, meas_mps: NDArray, sigma_mps: NDArray,
              axes: NDArray, through_water: bool) -> tuple[NDArray, NDArray, NDArray]:
    """Log speed in hull axes: ``(1 + k) * (C_eb^T (v - c))[axis]``.

    ``through_water`` (EM log) subtracts the water current ``c``; a Doppler log over ground does
    not. ``axes`` (n,) is 0 (forward) or 1 (starboard). Returns ``res, J_nav, J_aux``.
    """
    n = len(v_e_mps)
    c_e, k = aux[:, 0:3], aux[:, 3]
    rel = v_e_mps - c_e if through_water else v_e_mps
    CbeT = np.swapaxes(C_eb, -1, -2)
    v_b = np.einsum("nij,nj->ni", CbeT, rel)
    idx = np.arange(n)
    s = np.asarray(sigma_mps, float)
    pred = (1.0 + k) * v_b[idx, axes]
    res = ((pred - meas_mps) / s)[:, None]
    J = np.zeros((n, 1, 9))
    # d v_b = [v_b]x dtheta: the row of the skew matrix on each log's axis, without the matrices
    zero = np.zeros(n)
    rows = ((zero, -v_b[:, 2], v_b[:, 1]), (v_b[:, 2], zero, -v_b[:, 0]), (-v_b[:, 1], v_b[:, 0], zero))
    dvb_dth = np.stack([np.choose(axes, [rows[0][c], rows[1][c], rows[2][c]]) for c in range(3)], axis=1)
    J[:, 0, 0:3] = (1.0 + k)[:, None] * dvb_dth
    J[:, 0, 6:9] = (1.0 + k)[:, None] * CbeT[idx, axes, :]
    Ja = np.zeros((n, 1, AUX_DIM))
    if through_water:
        Ja[:, 0, 0:3] = -(1.0 + k)[:, None] * CbeT[idx, axes, :]
    Ja[:, 0, 3] = v_b[idx, axes]
    return res, J / s[:, None, None], Ja / s[:, None, None]


def zero_velocity(v_e_mps: NDArray, sigma_mps: float) -> tuple[NDArray, NDArray]:
    """Zero velocity relative to the Earth (a ship at the dock)."""
    n = len(v_e_mps)
    J = np.zeros((n, 3, 9))
    J[:, :, 6:9] = np.eye(3) / sigma_mps
    return v_e_mps / sigma_mps, J
