"""Linearised error model of every INS type: state space ``x' = F(t) x + G(t) u`` along a trajectory.

The model is the psi-angle form (Benson 1975; Titterton & Weston 12.3), which holds for every
mechanisation: what differs between INS types is only how the sensor errors resolve into the
navigation frame, i.e. which frame the gyros and accelerometers are fixed in.

Resolution frame
    Every state is resolved in the true **wander-azimuth frame** ``w`` at the true position: level,
    z down, and not turned about the vertical relative to the Earth (``omega_ew^w . z = 0``). It is
    carried along the trajectory by the minimal rotation that takes each local vertical to the
    next (:func:`wander_frame`), starting from NED at t = 0, so nothing in the model is singular at
    the poles: a route across 89.9 N is fine. ``C_nw`` (wander -> NED at the true position) turns
    the states into NED for output where NED exists.
States (``STATE_NAMES``, 10)
    ``dr`` (3) position error, m (z down: ``dr_z = -dh``); ``dv`` (3) velocity error, m/s (the
    ECEF velocity difference resolved in w); ``psi`` (3) the rotation of the true sensor platform
    relative to the computer's model of it, rad (``psi_ned_rad`` of ``/ins/state``, here in w
    axes); ``da_h`` the error of the height loop's acceleration integrator, m/s^2.
Inputs (``INPUT_NAMES``, 10)
    gyro errors in gyro-platform axes (measured minus true, rad/s); accelerometer errors in
    accelerometer-platform axes (m/s^2); the error of the damping velocity reference (the log
    velocity as the INS uses it, minus the true velocity, w axes, m/s; only x and y act); the error
    of the external height reference (reference minus true height, m).
Equations (``P_h = diag(1, 1, 0)``, ``T`` the transport-rate map ``rho = T v``)
    ``dr' = dv - rho x dr - k1 P_z (dr_z + e_h)``;
    ``dv' = f x psi + C_wa nabla + dg(dr) - (2 Omega + rho) x dv
    - K1 P_h (dv - v x psi - e_log) + P_z (-k2 (dr_z + e_h) + da_h)``;
    ``psi' = -(Omega + rho) x psi - C_wg eps + K2 T P_h (dv - v x psi - e_log)``;
    ``da_h' = -k3 (dr_z + e_h)``,
    with ``rho = omega_ew^w`` the transport rate of the wander frame, ``f`` the true specific
    force, ``dg`` the gravity difference between the computed and the true position (``-g/R`` on
    the horizontal, the free-air gradient and the latitude gradient of normal gravity on the
    vertical), ``k1, k2, k3`` the height-aiding gains of :class:`ins_fg.ins.strapdown.HeightAiding`
    (the vertical channel, which every simulator ties to its external height), and ``K1, K2`` the
    velocity-damping gains (DOMAIN.md 5.3; zero without damping). The damping term compares the
    computed velocity with the log velocity turned into the navigation frame through the INS's
    own attitude, ``v_ref = v - psi x v``, hence ``dv - v x psi``.
    ``C_wg``, ``C_wa`` are the gyro and accelerometer platform orientations: a level platform
    (semi-analytic gyros and accelerometers, geometric accelerometers; north, free or wander
    azimuth), a platform fixed in inertial space (geometric gyros, analytic), or the hull
    (strapdown).
Outputs (:func:`outputs`)
    NED position, velocity and psi; latitude, longitude and height errors; the vertical and azimuth
    errors of the indicated level frame ``phi = psi + dtheta`` with
    ``dtheta = (dr_e / R_E, -dr_n / R_N, -dr_e tan(lat) / R_E)``, and the heading error ``-phi_d``.
    Those NED quantities are singular at the poles by their nature (heading is); the states are not.

Typical use::

    inp = trajectory_inputs(traj, t_s, "semi_analytic", "wander", damping=(K1, K2))
    x = propagate(inp, initial_state(inp, pos_error_ned_m, vel_error_ned_mps), u)
    err = outputs(inp, x)
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .. import earth, frames
from ..earth import OMEGA_IE_RADPS
from ..rotations import exp_so3, log_so3, skew
from ..voyage import Trajectory
from .strapdown import HeightAiding

STATE_NAMES = ("dr_x_m", "dr_y_m", "dr_z_m", "dv_x_mps", "dv_y_mps", "dv_z_mps", "psi_x_rad", "psi_y_rad",
               "psi_z_rad", "da_h_mps2")
INPUT_NAMES = ("gyro_x_radps", "gyro_y_radps", "gyro_z_radps", "accel_x_mps2", "accel_y_mps2", "accel_z_mps2",
               "vref_x_mps", "vref_y_mps", "vref_z_mps", "href_m")
N_STATES, N_INPUTS = 10, 10
N_SENSOR_INPUTS = 6
"""The first six inputs (gyro, accelerometer); :func:`propagate` accepts u of this length too."""
IDX_DR, IDX_DV, IDX_PSI, IDX_DA = slice(0, 3), slice(3, 6), slice(6, 9), 9
IDX_GYRO, IDX_ACCEL, IDX_VREF, IDX_HREF = slice(0, 3), slice(3, 6), slice(6, 9), 9
INS_TYPES = ("strapdown", "semi_analytic", "geometric", "analytic")
AZIMUTHS = ("north", "free", "wander")


@dataclass
class TrajectoryInputs:
    """What the error model needs from the trajectory, at times ``t_s`` (n,).

    Attributes
    ----------
    t_s : (n,) s.
    lat_rad, height_m : (n,) true geodetic latitude (rad) and height (m).
    C_nw : (n, 3, 3) true wander frame -> true NED.
    vel_w_mps : (n, 3) true velocity, w axes, m/s.
    f_w_mps2 : (n, 3) true specific force, w axes, m/s^2.
    C_w_gyro, C_w_accel : (n, 3, 3) gyro- and accelerometer-platform axes -> w.
    omega_ie_w_radps : (n, 3) Earth rate in w, rad/s.
    damping : (K1 1/s, K2) velocity-damping gains, or None.
    height_gains : (k1 1/s, k2 1/s^2, k3 1/s^3) of the height-aiding loop.
    C_ew : (n, 3, 3) true wander frame -> ECEF (None if not given).
    C_wb : (n, 3, 3) hull -> w (None if not given).
    """

    t_s: NDArray
    lat_rad: NDArray
    height_m: NDArray
    C_nw: NDArray
    vel_w_mps: NDArray
    f_w_mps2: NDArray
    C_w_gyro: NDArray
    C_w_accel: NDArray
    omega_ie_w_radps: NDArray
    damping: tuple[float, float] | None = None
    height_gains: tuple[float, float, float] = HeightAiding().gains()
    C_ew: NDArray | None = None
    C_wb: NDArray | None = None

    @property
    def vel_ned_mps(self) -> NDArray:
        """(n, 3) true velocity in NED, m/s."""
        return np.einsum("nij,nj->ni", self.C_nw, self.vel_w_mps)

    @property
    def f_ned_mps2(self) -> NDArray:
        """(n, 3) true specific force in NED, m/s^2."""
        return np.einsum("nij,nj->ni", self.C_nw, self.f_w_mps2)

    @property
    def C_n_gyro(self) -> NDArray:
        """(n, 3, 3) gyro-platform axes -> NED."""
        return self.C_nw @ self.C_w_gyro

    @property
    def C_n_accel(self) -> NDArray:
        """(n, 3, 3) accelerometer-platform axes -> NED."""
        return self.C_nw @ self.C_w_accel


def wander_frame(r_e_m: NDArray, C_ew0: NDArray | None = None) -> NDArray:
    """The wander-azimuth frame along a sampled path: C_ew (n, 3, 3), w -> ECEF.

    Each step turns the frame by the minimal rotation taking the geodetic vertical at one sample to
    the next, so the frame never turns about the vertical relative to the Earth (wander azimuth,
    ``omega_ew . z = 0`` to second order in the step) and is defined everywhere, poles included.

    Parameters
    ----------
    r_e_m : (n, 3) ECEF positions, m.
    C_ew0 : (3, 3), optional
        The frame at the first sample; default NED there (wander angle 0).
    """
    r = np.asarray(r_e_m, float)
    lat, lon, _ = frames.lla_from_ecef(r)
    up = frames.up_ecef(lat, lon)
    ax = np.cross(up[:-1], up[1:])
    s = np.linalg.norm(ax, axis=-1)
    ang = np.arctan2(s, np.sum(up[:-1] * up[1:], axis=-1))
    k = np.where(s > 0, ang / np.where(s > 0, s, 1.0), 0.0)
    steps = exp_so3(ax * k[:, None])
    C = np.empty((len(r), 3, 3))
    C[0] = frames.C_en(lat[0], lon[0]) if C_ew0 is None else C_ew0
    for i in range(len(r) - 1):
        C[i + 1] = steps[i] @ C[i]
    return C


def wander_angle_rad(lat_rad: NDArray, height_m: NDArray, vel_ned_mps: NDArray, t_s: NDArray, azimuth: str,
                     alpha0_rad: float = 0.0) -> NDArray:
    """Wander angle of the ideal level platform along a trajectory (trapezoid rule), rad.

    ``north``: 0; ``wander``: ``alpha' = lon' sin(lat)``; ``free``: ``alpha' = (Omega + lon') sin(lat)``.
    Singular at the poles (it is an angle from north); :func:`trajectory_inputs` does not use it.
    """
    if azimuth == "north":
        return np.full(len(t_s), float(alpha0_rad))
    _, R_E = earth.radii_of_curvature(lat_rad)
    rate = vel_ned_mps[:, 1] * np.tan(lat_rad) / (R_E + height_m)
    if azimuth == "free":
        rate = rate + OMEGA_IE_RADPS * np.sin(lat_rad)
    return alpha0_rad + np.concatenate([[0.0], np.cumsum(0.5 * np.diff(t_s) * (rate[1:] + rate[:-1]))])


def _cumtrapz(y: NDArray, t: NDArray) -> NDArray:
    return np.concatenate([[0.0], np.cumsum(0.5 * np.diff(t) * (y[1:] + y[:-1]))])


def trajectory_inputs(traj: Trajectory, t_s: ArrayLike, ins_type: str, azimuth: str = "wander", *,
                      damping: tuple[float, float] | None = None, height_tau_s: float = 100.0) -> TrajectoryInputs:
    """Evaluate the trajectory for the error model of ``ins_type`` (platforms aligned at t = 0).

    Parameters
    ----------
    traj : Trajectory
        The truth.
    t_s : array_like, shape (n,)
        Times, s (starting at 0 for the platforms' alignment and the wander frame).
    ins_type : {"strapdown", "semi_analytic", "geometric", "analytic"}
    azimuth : {"north", "free", "wander"}
        Level-platform mechanisation (semi-analytic, geometric).
    damping : (K1, K2), optional
        Velocity-damping gains, 1/s and dimensionless (``ins_fg.ins.platform.damping_gains``).
    height_tau_s : float
        Time constant of the height-aiding loop, s (``ins.height_tau_s``).
    """
    t = np.asarray(t_s, float)
    if t.ndim != 1 or len(t) < 1:
        raise ValueError(f"t_s: expected shape (n,) with n >= 1, got {t.shape}")
    st = traj.evaluate(t)
    return nav_inputs(t, st.r_e_m, st.v_e_mps, st.C_eb, ins_type, azimuth, a_e_mps2=st.a_e_mps2, damping=damping,
                      height_tau_s=height_tau_s)


def nav_inputs(t_s: ArrayLike, r_e_m: ArrayLike, v_e_mps: ArrayLike, C_eb: ArrayLike, ins_type: str,
               azimuth: str = "wander", *, a_e_mps2: ArrayLike | None = None, damping: tuple[float, float] | None = None,
               height_tau_s: float = 100.0, origin_lat_lon_rad: tuple[float, float] | None = None,
               free_azimuth0_rad: float = 0.0, C_ew_at: tuple[int, NDArray] | None = None) -> TrajectoryInputs:
    """The error model's inputs from sampled navigation states (the truth, or an INS's own output:
    the error of an error is second order).

    Parameters
    ----------
    t_s : (n,) s, from the platforms' alignment (t = 0).
    r_e_m, v_e_mps : (n, 3) ECEF position (m) and velocity (m/s).
    C_eb : (n, 3, 3) hull -> ECEF (used by the strapdown type).
    ins_type, azimuth, damping, height_tau_s : as :func:`trajectory_inputs`.
    a_e_mps2 : (n, 3), optional
        ECEF acceleration, m/s^2; default the derivative of ``v_e_mps`` (``numpy.gradient``).
    origin_lat_lon_rad : (lat, lon), rad, optional
        Where the platforms were aligned (t = 0): the inertial platforms' frame is the NED there
        at t = 0. Default the first sample's position (a span of a voyage that does not start at
        its alignment gives the voyage's first position).
    free_azimuth0_rad : float
        A free-azimuth platform's angle at the first sample, rad (0 at alignment).
    C_ew_at : (k, C_ew), optional
        The wander frame (w -> ECEF) at sample ``k``, for a span of a longer path (the frame is
        carried along the path from its first sample: :func:`wander_frame`). Default NED at the
        first sample.
    """
    if ins_type not in INS_TYPES:
        raise ValueError(f"ins_type: expected one of {', '.join(INS_TYPES)}, got {ins_type!r}")
    if azimuth not in AZIMUTHS:
        raise ValueError(f"azimuth: expected one of {', '.join(AZIMUTHS)}, got {azimuth!r}")
    t = np.asarray(t_s, float)
    r = np.asarray(r_e_m, float)
    v = np.asarray(v_e_mps, float)
    C_eb = np.asarray(C_eb, float)
    n = len(t)
    if r.shape != (n, 3) or v.shape != (n, 3) or C_eb.shape != (n, 3, 3):
        raise ValueError(f"nav_inputs: expected r_e_m, v_e_mps (n, 3) and C_eb (n, 3, 3) with n = {n}, got "
                         f"{r.shape}, {v.shape}, {C_eb.shape}")
    if a_e_mps2 is None:
        a = np.gradient(v, t, axis=0) if n > 1 else np.zeros_like(v)
    else:
        a = np.asarray(a_e_mps2, float)
    lat, lon, h = frames.lla_from_ecef(r)
    C_en = frames.C_en(lat, lon)
    C_ew = wander_frame(r)
    if C_ew_at is not None:  # the same minimal-rotation steps from another start: a constant turn on the right
        C_ew = C_ew @ (C_ew[C_ew_at[0]].T @ np.asarray(C_ew_at[1], float))
    C_we = np.swapaxes(C_ew, -1, -2)
    C_nw = np.swapaxes(C_en, -1, -2) @ C_ew
    v_w = np.einsum("nij,nj->ni", C_we, v)
    W = np.array([0.0, 0.0, OMEGA_IE_RADPS])
    f_e = a + 2.0 * np.cross(W, v) - frames.gravity_ecef(r)
    f_w = np.einsum("nij,nj->ni", C_we, f_e)
    w_ie = np.einsum("nij,j->ni", C_we, W)
    # level platforms: wander = the w frame; free = turned at Omega sin(lat) relative to it; north = NED
    if azimuth == "wander":
        level = np.broadcast_to(np.eye(3), (len(t), 3, 3)).copy()
    elif azimuth == "free":
        level = frames.rot_z(free_azimuth0_rad + _cumtrapz(OMEGA_IE_RADPS * np.sin(lat), t))
    else:
        level = np.swapaxes(C_nw, -1, -2)
    C_en0 = frames.C_en(lat[0], lon[0]) if origin_lat_lon_rad is None else frames.C_en(*origin_lat_lon_rad)
    inertial = C_we @ frames.rot_z(-OMEGA_IE_RADPS * t) @ C_en0  # platform fixed in inertial space
    hull = C_we @ C_eb
    C_wg = {"strapdown": hull, "semi_analytic": level, "geometric": inertial, "analytic": inertial}[ins_type]
    C_wa = {"strapdown": hull, "semi_analytic": level, "geometric": level, "analytic": inertial}[ins_type]
    gains = HeightAiding(height_tau_s).gains()
    damp = None if damping is None else (float(damping[0]), float(damping[1]))
    return TrajectoryInputs(t, lat, h, C_nw, v_w, f_w, C_wg, C_wa, w_ie, damp, gains, C_ew, hull)


def take_inputs(inp: TrajectoryInputs, idx) -> TrajectoryInputs:
    """The samples ``idx`` (an index array or a slice) of the error model's inputs."""
    from dataclasses import fields, replace

    n = len(inp.t_s)
    kw = {f.name: getattr(inp, f.name)[idx] for f in fields(inp)
          if isinstance(getattr(inp, f.name), np.ndarray) and len(getattr(inp, f.name)) == n}
    return replace(inp, **kw)


def transport_matrix(inp: TrajectoryInputs) -> NDArray:
    """T (n, 3, 3) with ``omega_ew^w = T v^w``: the horizontal transport rate of a velocity in w.

    ``T = C_wn [[0, 1/(R_E+h), 0], [-1/(R_N+h), 0, 0], [0, 0, 0]] C_nw`` (bounded at the poles,
    where R_N = R_E and T is the same in every horizontal orientation).
    """
    R_N, R_E = earth.radii_of_curvature(inp.lat_rad)
    n = len(inp.t_s)
    Tn = np.zeros((n, 3, 3))
    Tn[:, 0, 1] = 1.0 / (R_E + inp.height_m)
    Tn[:, 1, 0] = -1.0 / (R_N + inp.height_m)
    return np.swapaxes(inp.C_nw, -1, -2) @ Tn @ inp.C_nw


def system_matrices(inp: TrajectoryInputs) -> tuple[NDArray, NDArray]:
    """F (n, 10, 10) and G (n, 10, 10) of the error model at the trajectory samples.

    ``x' = F x + G u`` with ``x`` ordered as ``STATE_NAMES`` and ``u`` as ``INPUT_NAMES``.
    """
    lat, h, v, f = inp.lat_rad, inp.height_m, inp.vel_w_mps, inp.f_w_mps2
    n = len(lat)
    R_N, R_E = earth.radii_of_curvature(lat)
    g = earth.normal_gravity_mps2(lat, h)
    T = transport_matrix(inp)
    rho = np.einsum("nij,nj->ni", T, v)
    w_iw = inp.omega_ie_w_radps + rho
    cor = 2.0 * inp.omega_ie_w_radps + rho
    k1, k2, k3 = inp.height_gains
    K1, K2 = inp.damping if inp.damping is not None else (0.0, 0.0)
    C_nw, C_wn = inp.C_nw, np.swapaxes(inp.C_nw, -1, -2)
    F = np.zeros((n, N_STATES, N_STATES))
    G = np.zeros((n, N_STATES, N_INPUTS))
    I3 = np.eye(3)
    # position: dr' = dv - rho x dr; the height loop feeds the height error back with k1
    F[:, 0:3, 3:6] = I3
    F[:, 0:3, 0:3] = -skew(rho)
    F[:, 2, 2] -= k1
    G[:, 2, IDX_HREF] = -k1
    # velocity: f x psi; accelerometer error; gravity of the position error; Coriolis and transport
    F[:, 3:6, 6:9] = skew(f)
    G[:, 3:6, IDX_ACCEL] = inp.C_w_accel
    gn = np.zeros((n, 3, 3))
    gn[:, 0, 0] = -g / (R_N + h)
    gn[:, 1, 1] = -g / (R_E + h)
    dgdh = 0.5 * (earth.normal_gravity_mps2(lat, h + 1.0) - earth.normal_gravity_mps2(lat, h - 1.0))
    dgdlat = 0.5e6 * (earth.normal_gravity_mps2(lat + 1e-6, h) - earth.normal_gravity_mps2(lat - 1e-6, h))
    gn[:, 2, 2] = -dgdh  # computed gravity (down) at the computed height: dr_z = -dh
    gn[:, 2, 0] = dgdlat / (R_N + h)
    F[:, 3:6, 0:3] = C_wn @ gn @ C_nw
    F[:, 3:6, 3:6] = -skew(cor)
    # vertical channel: dv_z' += k2 dh + da_h with dh = -dr_z - e_h (computed minus reference)
    F[:, 5, 2] -= k2
    F[:, 5, 9] = 1.0
    G[:, 5, IDX_HREF] = -k2
    F[:, 9, 2] = -k3
    G[:, 9, IDX_HREF] = -k3
    # platform: psi' = -omega_iw x psi - C_wg eps
    F[:, 6:9, 6:9] = -skew(w_iw)
    G[:, 6:9, IDX_GYRO] = -inp.C_w_gyro
    if K1 or K2:
        # damping on the horizontal difference d = dv - v x psi - e_log
        Ph = np.diag([1.0, 1.0, 0.0])
        Dv = np.broadcast_to(Ph, (n, 3, 3))
        Dpsi = -Ph @ skew(v)
        F[:, 3:6, 3:6] -= K1 * Dv
        F[:, 3:6, 6:9] -= K1 * Dpsi
        G[:, 3:6, IDX_VREF] += K1 * Dv
        KT = K2 * T
        F[:, 6:9, 3:6] += KT @ Dv
        F[:, 6:9, 6:9] += KT @ Dpsi
        G[:, 6:9, IDX_VREF] -= KT @ Dv
    return F, G


def _dtheta_ned(lat_rad, height_m, dr_ned_m) -> NDArray:
    """Position-error angle of the NED frame (n, 3), rad (singular at the poles in its d component)."""
    R_N, R_E = earth.radii_of_curvature(lat_rad)
    dr = np.asarray(dr_ned_m, float)
    return np.stack([dr[..., 1] / (R_E + height_m), -dr[..., 0] / (R_N + height_m),
                     -dr[..., 1] * np.tan(lat_rad) / (R_E + height_m)], axis=-1)


def initial_state(inp: TrajectoryInputs, pos_error_ned_m: ArrayLike = (0.0, 0.0, 0.0),
                  vel_error_ned_mps: ArrayLike = (0.0, 0.0, 0.0), att_error_ned_rad: ArrayLike = (0.0, 0.0, 0.0)) -> NDArray:
    """State at t = 0 from the scenario's ``[init]`` errors (SI units, NED at the true position), shape (10,).

    The simulators align the sensor platform to the true level frame (turned by the attitude
    error, computed minus true) while the computer takes it to be its level frame at its own
    position, so ``psi = -att_error - dtheta(dr)``, with ``dtheta`` the rotation of the NED frame at
    the computed position relative to the one at the true position (computed exactly from the two
    frames): a position error alone does not excite the Schuler loop.
    """
    dr_n = np.asarray(pos_error_ned_m, float)
    lat, h = inp.lat_rad[0], inp.height_m[0]
    C_wn = inp.C_nw[0].T
    x = np.zeros(N_STATES)
    x[0:3] = C_wn @ dr_n
    x[3:6] = C_wn @ np.asarray(vel_error_ned_mps, float)
    # dtheta from the frames (exact: no tan(lat))
    r_t = frames.ecef_from_lla(lat, 0.0, h)
    C_en_t = frames.C_en(lat, 0.0)
    lat_c, lon_c, _ = frames.lla_from_ecef(r_t + C_en_t @ dr_n)
    dtheta_n = log_so3(C_en_t.T @ frames.C_en(lat_c, lon_c))
    x[6:9] = C_wn @ (-np.asarray(att_error_ned_rad, float) - dtheta_n)
    return x


def expm_stack(M: NDArray) -> NDArray:
    """Matrix exponentials of a stack (n, m, m): scaling and squaring with a 12th-order Taylor series
    (relative error about 1e-15 after scaling to norm <= 0.5), vectorised over the stack.

    Each matrix is scaled by its own power of two (the squarings of the smaller ones are skipped
    by masking), so a stack with a few large members stays accurate for the rest.
    """
    M = np.asarray(M, float)
    if M.ndim == 2:
        return expm_stack(M[None])[0]
    norm = np.abs(M).sum(axis=-1).max(axis=-1) if M.size else np.zeros(M.shape[:-2])
    s = np.where(norm > 0.5, np.ceil(np.log2(np.maximum(norm, 1e-300) / 0.5)), 0.0).astype(int)
    A = M / (2.0 ** s)[..., None, None]
    E = np.broadcast_to(np.eye(M.shape[-1]), M.shape).copy()
    term = E.copy()
    nxt = np.empty_like(E)
    for k in range(1, 13):  # in place: the same arithmetic, without fresh (n, m, m) arrays per term
        np.matmul(term, A, out=nxt)
        nxt /= k
        term, nxt = nxt, term
        E += term
    del term, nxt, A
    for j in range(int(s.max(initial=0))):
        sel = s > j
        if sel.all():
            np.matmul(E, E.copy(), out=E)
        else:
            E[sel] = E[sel] @ E[sel]
    return E


def discretise(F: ArrayLike, G: ArrayLike, Q: ArrayLike, dt_s: ArrayLike) -> tuple[NDArray, NDArray]:
    """Exact discretisation of ``x' = F x + G w`` (w white, spectral density Q) over intervals dt.

    Van Loan (1978): ``expm([[-F, G Q G^T], [0, F^T]] dt) = [[., E12], [0, E22]]`` gives
    ``Phi = E22^T`` and ``Qd = Phi E12 = int_0^dt e^{Fs} G Q G^T e^{F^T s} ds``. F, G and Q are
    constant over each interval (use their midpoint values for a time-varying system: the error of
    that is second order in dt times the rate of change of F, see docs/ins_output_model.md).

    Parameters
    ----------
    F : (n, m, m) or (m, m)
    G : (n, m, p) or (m, p)
    Q : (n, p, p) or (p, p) spectral density of w (units of w squared times s).
    dt_s : (n,) or scalar, s.

    Returns
    -------
    Phi : (n, m, m) transition matrices.
    Qd : (n, m, m) process-noise covariances (symmetrised).
    """
    dt = np.atleast_1d(np.asarray(dt_s, float))
    F = np.asarray(F, float)
    G = np.asarray(G, float)
    Q = np.asarray(Q, float)
    n = len(dt)
    F = np.broadcast_to(F, (n,) + F.shape[-2:])
    G = np.broadcast_to(G, (n,) + G.shape[-2:])
    Q = np.broadcast_to(Q, (n,) + Q.shape[-2:])
    m = F.shape[-1]
    if F.shape[-2] != m or G.shape[-2] != m or Q.shape[-1] != Q.shape[-2] or G.shape[-1] != Q.shape[-1]:
        raise ValueError(f"discretise: F {F.shape}, G {G.shape}, Q {Q.shape} do not fit x' = F x + G w")
    M = np.zeros((n, 2 * m, 2 * m))
    M[:, :m, :m] = -F * dt[:, None, None]
    M[:, :m, m:] = (G @ Q @ np.swapaxes(G, -1, -2)) * dt[:, None, None]
    M[:, m:, m:] = np.swapaxes(F, -1, -2) * dt[:, None, None]
    E = expm_stack(M)
    Phi = np.swapaxes(E[:, m:, m:], -1, -2)
    Qd = Phi @ E[:, :m, m:]
    return Phi, 0.5 * (Qd + np.swapaxes(Qd, -1, -2))


def discretise_input(F: ArrayLike, B: ArrayLike, dt_s: ArrayLike) -> tuple[NDArray, NDArray]:
    """Exact zero-order-hold discretisation of ``x' = F x + B u`` (u constant over each interval).

    Returns ``Phi = e^{F dt}`` (n, m, m) and ``Gamma = int_0^dt e^{F s} ds B`` (n, m, p), from the
    exponential of ``[[F, B], [0, 0]] dt``.
    """
    dt = np.atleast_1d(np.asarray(dt_s, float))
    n = len(dt)
    F = np.broadcast_to(np.asarray(F, float), (n,) + np.shape(F)[-2:])
    B = np.broadcast_to(np.asarray(B, float), (n,) + np.shape(B)[-2:])
    m, p = B.shape[-2], B.shape[-1]
    M = np.zeros((n, m + p, m + p))
    M[:, :m, :m] = F * dt[:, None, None]
    M[:, :m, m:] = B * dt[:, None, None]
    E = expm_stack(M)
    return E[:, :m, :m], E[:, :m, m:]


def _inputs(u: ArrayLike, n: int) -> NDArray:
    U = np.asarray(u, float)
    if U.shape[-1] == N_SENSOR_INPUTS:
        U = np.concatenate([U, np.zeros(U.shape[:-1] + (N_INPUTS - N_SENSOR_INPUTS,))], axis=-1)
    if U.shape[-1] != N_INPUTS:
        raise ValueError(f"u: expected (..., {N_SENSOR_INPUTS}) or (..., {N_INPUTS}) inputs, got {np.shape(u)}")
    return np.broadcast_to(U, (n, N_INPUTS))


def propagate(inp: TrajectoryInputs, x0: ArrayLike, u: ArrayLike) -> NDArray:
    """States (n, 10) along the trajectory for constant or per-sample inputs ``u``.

    ``u`` is (6,) / (n, 6) (gyro and accelerometer errors) or (10,) / (n, 10) (all ``INPUT_NAMES``).
    Each interval uses F and G at its midpoint (mean of the end values) and is propagated exactly
    with the matrix exponential of ``[[F, G u], [0, 0]]``.
    """
    F, G = system_matrices(inp)
    n = len(inp.t_s)
    U = _inputs(u, n)
    x = np.empty((n, N_STATES))
    x[0] = x0
    if n == 1:
        return x
    dt = np.diff(inp.t_s)
    Fm = 0.5 * (F[1:] + F[:-1])
    bm = 0.5 * (np.einsum("nij,nj->ni", G[1:], U[1:]) + np.einsum("nij,nj->ni", G[:-1], U[:-1]))
    Phi, Gam = discretise_input(Fm, bm[:, :, None], dt)
    for k in range(n - 1):
        x[k + 1] = Phi[k] @ x[k] + Gam[k, :, 0]
    return x


def outputs(inp: TrajectoryInputs, x: NDArray) -> dict[str, NDArray]:
    """Navigation errors from states (n, 10).

    Returns
    -------
    dict with ``dr_ned_m``, ``dv_ned_mps``, ``psi_ned_rad`` (n, 3) (NED at the true position);
    ``dlat_rad``, ``dlon_rad``, ``dh_m`` (n,); ``phi_ned_rad`` (n, 3) (vertical and azimuth errors
    of the indicated level frame) and ``heading_error_rad`` (n,). Latitude/longitude and the
    azimuth terms are singular at the poles, like the quantities themselves.
    """
    x = np.asarray(x, float)
    lat, h = inp.lat_rad, inp.height_m
    C = inp.C_nw
    dr = np.einsum("nij,nj->ni", C, x[:, 0:3])
    dv = np.einsum("nij,nj->ni", C, x[:, 3:6])
    psi = np.einsum("nij,nj->ni", C, x[:, 6:9])
    R_N, R_E = earth.radii_of_curvature(lat)
    phi = psi + _dtheta_ned(lat, h, dr)
    return {"dr_ned_m": dr, "dv_ned_mps": dv, "psi_ned_rad": psi, "dlat_rad": dr[:, 0] / (R_N + h),
            "dlon_rad": dr[:, 1] / ((R_E + h) * np.cos(lat)), "dh_m": -dr[:, 2], "phi_ned_rad": phi,
            "heading_error_rad": -phi[:, 2]}
