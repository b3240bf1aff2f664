"""Linearised error model of every INS type: state-space ``x' = F(t) x + G(t) u`` along a trajectory.

The model is the psi-angle form (Benson 1975; Titterton & Weston 12.3), which holds for every
mechanisation: what differs between INS types is only how the sensor errors resolve into the
navigation frame, i.e. which frame the gyros and accelerometers are fixed in.

States (``STATE_NAMES``), all resolved in the true local-level NED frame
    ``dr_n, dr_e`` horizontal position error, m; ``dv_n, dv_e`` horizontal velocity error, m/s;
    ``psi_n, psi_e, psi_d`` the rotation of the true sensor platform relative to the computer's model
    of it (``psi_ned_rad`` of ``/ins/state``), rad. The vertical channel is held by the height
    aiding and is left out.
Inputs (``INPUT_NAMES``)
    gyro errors in gyro-platform axes (measured minus true, rad/s) and accelerometer errors in
    accelerometer-platform axes (m/s^2).
Equations
    ``dr' = dv - rho x dr``;
    ``dv' = -psi x f + C_na nabla - (2 Omega + rho) x dv - (g/R) dr``;
    ``psi' = -omega_in x psi - C_ng eps``,
    with ``rho`` the transport rate and ``omega_in = Omega + rho`` of the north-pointing frame along
    the truth, ``f`` the true specific force in NED, and ``C_ng``, ``C_na`` the gyro and accelerometer
    platform orientations: a level platform turned by the wander angle (semi-analytic gyros and
    accelerometers, geometric accelerometers), a platform fixed in inertial space (geometric gyros,
    analytic), or the hull (strapdown).
Outputs
    latitude and longitude errors ``dr_n / R_N``, ``dr_e / (R_E cos lat)``; the vertical errors and the
    azimuth error of the indicated level frame, ``phi = psi + dtheta`` with
    ``dtheta = (dr_e / R_E, -dr_n / R_N, -dr_e tan(lat) / R_E)``; the heading error ``-phi_d``.

The NED resolution is singular at the poles, like the north-pointing frame; use the model away
from them. Damping loops are not part of it.

Typical use::

    inp = trajectory_inputs(traj, t_s, "semi_analytic", "wander")
    x = propagate(inp, initial_state(inp, pos_error_ned_m, vel_error_ned_mps), u)
    err = outputs(inp, x)
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .. import earth, frames
from ..earth import OMEGA_IE_RADPS
from ..rotations import skew
from ..voyage import Trajectory

STATE_NAMES = ("dr_n_m", "dr_e_m", "dv_n_mps", "dv_e_mps", "psi_n_rad", "psi_e_rad", "psi_d_rad")
INPUT_NAMES = ("gyro_x_radps", "gyro_y_radps", "gyro_z_radps", "accel_x_mps2", "accel_y_mps2", "accel_z_mps2")
N_STATES, N_INPUTS = 7, 6
INS_TYPES = ("strapdown", "semi_analytic", "geometric", "analytic")


@dataclass
class TrajectoryInputs:
    """What the error model needs from the trajectory, at times ``t_s`` (n,).

    Attributes
    ----------
    t_s : (n,) s. lat_rad, height_m : (n,) true geodetic latitude (rad) and height (m).
    vel_ned_mps : (n, 3) true velocity. f_ned_mps2 : (n, 3) true specific force.
    C_n_gyro, C_n_accel : (n, 3, 3) gyro- and accelerometer-platform axes -> NED.
    """

    t_s: NDArray
    lat_rad: NDArray
    height_m: NDArray
    vel_ned_mps: NDArray
    f_ned_mps2: NDArray
    C_n_gyro: NDArray
    C_n_accel: NDArray


def wander_angle_rad(lat_rad: NDArray, height_m: NDArray, vel_ned_mps: NDArray, t_s: NDArray, azimuth: str,
                     alpha0_rad: float = 0.0) -> NDArray:
    """Wander angle of the ideal level platform along a trajectory (trapezoid rule), rad.

    ``north``: 0; ``wander``: ``alpha' = lon' sin(lat)``; ``free``: ``alpha' = (Omega + lon') sin(lat)``.
    """
    if azimuth == "north":
        return np.full(len(t_s), float(alpha0_rad))
    _, R_E = earth.radii_of_curvature(lat_rad)
    rate = vel_ned_mps[:, 1] * np.tan(lat_rad) / (R_E + height_m)
    if azimuth == "free":
        rate = rate + OMEGA_IE_RADPS * np.sin(lat_rad)
    return alpha0_rad + np.concatenate([[0.0], np.cumsum(0.5 * np.diff(t_s) * (rate[1:] + rate[:-1]))])


def trajectory_inputs(traj: Trajectory, t_s: ArrayLike, ins_type: str, azimuth: str = "wander") -> TrajectoryInputs:
    """Evaluate the trajectory for the error model of ``ins_type`` (platforms aligned at t = 0).

    Parameters
    ----------
    traj : Trajectory
        The truth.
    t_s : array_like, shape (n,)
        Times, s (starting at 0 for the wander angle and the inertial platform).
    ins_type : {"strapdown", "semi_analytic", "geometric", "analytic"}
    azimuth : {"north", "free", "wander"}
        Level-platform mechanisation (semi-analytic, geometric).
    """
    if ins_type not in INS_TYPES:
        raise ValueError(f"ins_type: expected one of {', '.join(INS_TYPES)}, got {ins_type!r}")
    t = np.asarray(t_s, float)
    st = traj.evaluate(t)
    lat, lon, h = frames.lla_from_ecef(st.r_e_m)
    C_en = frames.C_en(lat, lon)
    C_ne = np.swapaxes(C_en, -1, -2)
    v_n = np.einsum("nij,nj->ni", C_ne, st.v_e_mps)
    W = np.array([0.0, 0.0, OMEGA_IE_RADPS])
    f_e = st.a_e_mps2 + 2.0 * np.cross(W, st.v_e_mps) - frames.gravity_ecef(st.r_e_m)
    f_n = np.einsum("nij,nj->ni", C_ne, f_e)
    level = frames.rot_z(wander_angle_rad(lat, h, v_n, t, azimuth))
    C_en0 = frames.C_en(lat[0], lon[0])
    inertial = C_ne @ frames.rot_z(-OMEGA_IE_RADPS * t) @ C_en0  # platform fixed in inertial space
    hull = C_ne @ st.C_eb
    C_ng = {"strapdown": hull, "semi_analytic": level, "geometric": inertial, "analytic": inertial}[ins_type]
    C_na = {"strapdown": hull, "semi_analytic": level, "geometric": level, "analytic": inertial}[ins_type]
    return TrajectoryInputs(t, lat, h, v_n, f_n, C_ng, C_na)


def system_matrices(inp: TrajectoryInputs) -> tuple[NDArray, NDArray]:
    """F (n, 7, 7) and G (n, 7, 6) of the error model at the trajectory samples.

    ``x' = F x + G u`` with ``x`` ordered as ``STATE_NAMES`` and ``u`` as ``INPUT_NAMES``.
    """
    lat, h, v, f = inp.lat_rad, inp.height_m, inp.vel_ned_mps, inp.f_ned_mps2
    n = len(lat)
    R_N, R_E = earth.radii_of_curvature(lat)
    g = earth.normal_gravity_mps2(lat, h)
    rho = frames.transport_rate_ned(lat, h, v)
    w_ie = frames.earth_rate_ned(lat)
    w_in = w_ie + rho
    cor = 2.0 * w_ie + rho
    F = np.zeros((n, N_STATES, N_STATES))
    # position: dr' = dv - rho x dr (horizontal rows, dr_d = 0)
    F[:, 0, 2] = F[:, 1, 3] = 1.0
    F[:, 0, 1] = rho[:, 2]
    F[:, 1, 0] = -rho[:, 2]
    # velocity: -psi x f = f x psi; Coriolis; gravity from the position error
    Sf = skew(f)
    F[:, 2:4, 4:7] = Sf[:, 0:2, :]
    F[:, 2, 3] = cor[:, 2]
    F[:, 3, 2] = -cor[:, 2]
    F[:, 2, 0] = -g / (R_N + h)
    F[:, 3, 1] = -g / (R_E + h)
    # platform: psi' = -omega_in x psi
    F[:, 4:7, 4:7] = -skew(w_in)
    G = np.zeros((n, N_STATES, N_INPUTS))
    G[:, 2:4, 3:6] = inp.C_n_accel[:, 0:2, :]
    G[:, 4:7, 0:3] = -inp.C_n_gyro
    return F, G


def initial_state(inp: TrajectoryInputs, pos_error_ned_m: ArrayLike = (0.0, 0.0, 0.0),
                  vel_error_ned_mps: ArrayLike = (0.0, 0.0, 0.0), att_error_ned_rad: ArrayLike = (0.0, 0.0, 0.0)) -> NDArray:
    """State at t = 0 from the scenario's ``[init]`` errors (SI units), shape (7,).

    The simulators align the sensor platform to the true level frame (turned by the attitude
    error, computed minus true) while the computer takes it to be its level frame at its own
    position, so ``psi = -att_error - dtheta(dr)``: the indicated attitude error ``phi`` is
    ``-att_error`` and a position error alone does not excite the Schuler loop.
    """
    x = np.zeros(N_STATES)
    x[0:2] = np.asarray(pos_error_ned_m, float)[:2]
    x[2:4] = np.asarray(vel_error_ned_mps, float)[:2]
    lat, h = inp.lat_rad[0], inp.height_m[0]
    R_N, R_E = earth.radii_of_curvature(lat)
    dtheta = np.array([x[1] / (R_E + h), -x[0] / (R_N + h), -x[1] * np.tan(lat) / (R_E + h)])
    x[4:7] = -np.asarray(att_error_ned_rad, float) - dtheta
    return x


def expm_stack(M: NDArray) -> NDArray:
    """Matrix exponentials of a stack (n, m, m): scaling and squaring with a 12th-order Taylor series
    (relative error about 1e-15 after scaling to norm <= 0.5), vectorised over the stack."""
    M = np.asarray(M, float)
    norm = np.abs(M).sum(axis=-1).max(initial=0.0)
    s = int(max(0, np.ceil(np.log2(norm / 0.5)))) if norm > 0 else 0
    A = M / 2.0**s
    E = np.broadcast_to(np.eye(M.shape[-1]), M.shape).copy()
    term = E.copy()
    for k in range(1, 13):
        term = term @ A / k
        E = E + term
    for _ in range(s):
        E = E @ E
    return E


def propagate(inp: TrajectoryInputs, x0: ArrayLike, u: ArrayLike) -> NDArray:
    """States (n, 7) along the trajectory for constant or per-sample inputs ``u`` ((6,) or (n, 6)).

    Each interval uses F and G at its midpoint (mean of the end values) and is propagated exactly
    with the matrix exponential of ``[[F, G u], [0, 0]]``.
    """
    F, G = system_matrices(inp)
    n = len(inp.t_s)
    U = np.broadcast_to(np.asarray(u, float), (n, N_INPUTS))
    dt = np.diff(inp.t_s)
    Fm = 0.5 * (F[1:] + F[:-1])
    bm = 0.5 * (np.einsum("nij,nj->ni", G[1:], U[1:]) + np.einsum("nij,nj->ni", G[:-1], U[:-1]))
    M = np.zeros((n - 1, N_STATES + 1, N_STATES + 1))
    M[:, :N_STATES, :N_STATES] = Fm * dt[:, None, None]
    M[:, :N_STATES, N_STATES] = bm * dt[:, None]
    E = expm_stack(M)
    x = np.empty((n, N_STATES))
    x[0] = x0
    for k in range(n - 1):
        x[k + 1] = E[k, :N_STATES, :N_STATES] @ x[k] + E[k, :N_STATES, N_STATES]
    return x


def outputs(inp: TrajectoryInputs, x: NDArray) -> dict[str, NDArray]:
    """Navigation errors from states (n, 7): ``dlat_rad``, ``dlon_rad``, ``phi_ned_rad`` (n, 3)
    (vertical and azimuth errors of the indicated level frame) and ``heading_error_rad``."""
    lat, h = inp.lat_rad, inp.height_m
    R_N, R_E = earth.radii_of_curvature(lat)
    dtheta = np.stack([x[:, 1] / (R_E + h), -x[:, 0] / (R_N + h), -x[:, 1] * np.tan(lat) / (R_E + h)], axis=-1)
    phi = x[:, 4:7] + dtheta
    return {"dlat_rad": x[:, 0] / (R_N + h), "dlon_rad": x[:, 1] / ((R_E + h) * np.cos(lat)), "phi_ned_rad": phi,
            "heading_error_rad": -phi[:, 2]}
