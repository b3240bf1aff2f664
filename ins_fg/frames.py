"""Navigation frames and the rotations between them.

Frames (DOMAIN.md section 2): ``e`` ECEF, ``n`` local level NED, ``w`` wander azimuth (level,
x axis rotated from north by the wander angle ``alpha`` about the down axis), ``g`` grid (level,
grid north parallel to the Greenwich meridian plane), ``b`` body (forward, starboard, down).
A rotation matrix ``C_ab`` takes a vector from frame b to frame a: ``v_a = C_ab @ v_b``.

All functions are vectorised over leading axes: a position is shape (3,) or (n, 3), a rotation
(3, 3) or (n, 3, 3). Geodetic conversions are exact to well below a millimetre and have no
singularity at the poles: the height formula ``h = p cos(lat) + z sin(lat) - a sqrt(1 - e^2
sin^2 lat)`` holds everywhere and longitude at the pole is defined as ``atan2(0, 0) = 0``.
The scalar kernels ``geodetic_from_xyz`` and ``xyz_from_geodetic`` take and return separate
components and compile under numba.
"""
from __future__ import annotations

import numpy as np
from numba.extending import register_jitable
from numpy.typing import ArrayLike, NDArray

from . import earth
from .earth import A_M, B_M, E2, EP2, OMEGA_IE_RADPS


# --------------------------------------------------------------------------- geodetic <-> ECEF
@register_jitable
def xyz_from_geodetic(lat_rad, lon_rad, height_m):
    """ECEF coordinates of a geodetic position (componentwise kernel), m."""
    sl = np.sin(lat_rad)
    cl = np.cos(lat_rad)
    N = A_M / np.sqrt(1.0 - E2 * sl * sl)
    x = (N + height_m) * cl * np.cos(lon_rad)
    y = (N + height_m) * cl * np.sin(lon_rad)
    z = (N * (1.0 - E2) + height_m) * sl
    return x, y, z


@register_jitable
def geodetic_from_xyz(x, y, z):
    """Geodetic latitude (rad), longitude (rad) and height (m) of ECEF coordinates (componentwise).

    Bowring's parametric-latitude method with two refinement passes, accurate to about 1e-15 rad
    for terrestrial heights; valid at the poles and the equator.
    """
    p = np.sqrt(x * x + y * y)
    lon = np.arctan2(y, x)
    beta = np.arctan2(z * A_M, p * B_M)
    lat = np.arctan2(z + EP2 * B_M * np.sin(beta) ** 3, p - E2 * A_M * np.cos(beta) ** 3)
    for _ in range(2):
        beta = np.arctan2((1.0 - earth.F) * np.sin(lat), np.cos(lat))
        lat = np.arctan2(z + EP2 * B_M * np.sin(beta) ** 3, p - E2 * A_M * np.cos(beta) ** 3)
    sl = np.sin(lat)
    h = p * np.cos(lat) + z * sl - A_M * np.sqrt(1.0 - E2 * sl * sl)
    return lat, lon, h


def ecef_from_lla(lat_rad: ArrayLike, lon_rad: ArrayLike, height_m: ArrayLike = 0.0) -> NDArray:
    """ECEF position of geodetic coordinates.

    Parameters
    ----------
    lat_rad, lon_rad : float or array_like, shape (n,)
        Geodetic latitude and longitude, rad.
    height_m : float or array_like, shape (n,)
        Height above the ellipsoid, m.

    Returns
    -------
    r_e_m : ndarray, shape (3,) or (n, 3)
        ECEF position, m.
    """
    x, y, z = xyz_from_geodetic(np.asarray(lat_rad, float), np.asarray(lon_rad, float), np.asarray(height_m, float))
    return np.stack(np.broadcast_arrays(x, y, z), axis=-1)


def lla_from_ecef(r_e_m: ArrayLike) -> tuple[NDArray, NDArray, NDArray]:
    """Geodetic latitude (rad), longitude (rad, in (-pi, pi]) and height (m) of ECEF positions.

    Parameters
    ----------
    r_e_m : array_like, shape (3,) or (n, 3)
        ECEF position, m.
    """
    r = np.asarray(r_e_m, float)
    return geodetic_from_xyz(r[..., 0], r[..., 1], r[..., 2])


# --------------------------------------------------------------------------- level frames
def up_ecef(lat_rad: ArrayLike, lon_rad: ArrayLike) -> NDArray:
    """Unit ellipsoid normal (up) in ECEF, shape (..., 3)."""
    cl, sl = np.cos(lat_rad), np.sin(lat_rad)
    return np.stack(np.broadcast_arrays(cl * np.cos(lon_rad), cl * np.sin(lon_rad), sl), axis=-1)


def C_en(lat_rad: ArrayLike, lon_rad: ArrayLike) -> NDArray:
    """Rotation NED -> ECEF, shape (..., 3, 3). Columns are north, east and down in ECEF.

    At the pole the NED frame is defined through the longitude passed in (the limit along that
    meridian); it is singular only in the sense that every longitude gives another frame.
    """
    lat = np.asarray(lat_rad, float)
    lon = np.asarray(lon_rad, float)
    sl, cl = np.sin(lat), np.cos(lat)
    so, co = np.sin(lon), np.cos(lon)
    z = np.zeros(np.broadcast(lat, lon).shape)
    north = np.stack(np.broadcast_arrays(-sl * co, -sl * so, cl), axis=-1)
    east = np.stack(np.broadcast_arrays(-so, co, z), axis=-1)
    down = np.stack(np.broadcast_arrays(-cl * co, -cl * so, -sl), axis=-1)
    return np.stack([north, east, down], axis=-1)


def C_nw(wander_rad: ArrayLike) -> NDArray:
    """Rotation wander -> NED for a wander angle alpha (from north to the w x-axis, positive east).

    ``x_w = cos(alpha) north + sin(alpha) east``; the z axes coincide (down).
    """
    return rot_z(wander_rad)


def grid_angle_rad(lat_rad: ArrayLike, lon_rad: ArrayLike) -> NDArray:
    """Angle from true north to grid north, rad, positive clockwise (toward east).

    Grid north is the horizontal projection of ``-x_e`` (parallel to the Greenwich meridian
    plane, pointing across the pole toward 180 deg). Its NED components are ``(sin(lat) cos(lon),
    sin(lon))``, so the angle is ``atan2(sin lon, sin lat cos lon)``: equal to the east longitude
    at the north pole. It is undefined only on the equator at 0 and 180 deg longitude.
    Grid heading = true heading - grid angle.
    """
    return np.arctan2(np.sin(lon_rad), np.sin(lat_rad) * np.cos(lon_rad))


def C_ng(lat_rad: ArrayLike, lon_rad: ArrayLike) -> NDArray:
    """Rotation grid -> NED, shape (..., 3, 3)."""
    return rot_z(grid_angle_rad(lat_rad, lon_rad))


def C_eg_from_ecef(r_e_m: ArrayLike) -> NDArray:
    """Rotation grid -> ECEF computed directly from ECEF position (no longitude needed at the pole).

    Grid north is ``normalize(-x_e - (-x_e . u) u)``, down is ``-u``, grid east completes the
    right-handed frame.
    """
    r = np.asarray(r_e_m, float)
    lat, lon, _ = lla_from_ecef(r)
    u = up_ecef(lat, lon)
    mx = np.zeros_like(u)
    mx[..., 0] = -1.0
    gn = mx - np.sum(mx * u, axis=-1, keepdims=True) * u
    gn /= np.linalg.norm(gn, axis=-1, keepdims=True)
    d = -u
    ge = np.cross(d, gn)
    return np.stack([gn, ge, d], axis=-1)


def rot_z(angle_rad: ArrayLike) -> NDArray:
    """Rotation matrix of a frame turned by ``angle`` about its z axis (child -> parent), (..., 3, 3)."""
    a = np.asarray(angle_rad, float)
    c, s = np.cos(a), np.sin(a)
    o, z = np.ones_like(a), np.zeros_like(a)
    return np.stack([np.stack([c, -s, z], -1), np.stack([s, c, z], -1), np.stack([z, z, o], -1)], -2)


def rot_x(angle_rad: ArrayLike) -> NDArray:
    """Rotation matrix of a frame turned by ``angle`` about its x axis (child -> parent), (..., 3, 3)."""
    a = np.asarray(angle_rad, float)
    c, s = np.cos(a), np.sin(a)
    o, z = np.ones_like(a), np.zeros_like(a)
    return np.stack([np.stack([o, z, z], -1), np.stack([z, c, -s], -1), np.stack([z, s, c], -1)], -2)


def rot_y(angle_rad: ArrayLike) -> NDArray:
    """Rotation matrix of a frame turned by ``angle`` about its y axis (child -> parent), (..., 3, 3)."""
    a = np.asarray(angle_rad, float)
    c, s = np.cos(a), np.sin(a)
    o, z = np.ones_like(a), np.zeros_like(a)
    return np.stack([np.stack([c, z, s], -1), np.stack([z, o, z], -1), np.stack([-s, z, c], -1)], -2)


def C_nb_from_rpy(roll_rad: ArrayLike, pitch_rad: ArrayLike, yaw_rad: ArrayLike) -> NDArray:
    """Body -> level rotation from ZYX Euler angles (yaw, then pitch, then roll), (..., 3, 3)."""
    return rot_z(yaw_rad) @ rot_y(pitch_rad) @ rot_x(roll_rad)


def rpy_from_C_nb(C_nb: ArrayLike) -> NDArray:
    """ZYX Euler angles (roll, pitch, yaw), rad, of body -> level rotations, shape (..., 3).

    Yaw is in (-pi, pi]; pitch is clipped to [-pi/2, pi/2] so rounding cannot produce NaN.
    """
    C = np.asarray(C_nb, float)
    roll = np.arctan2(C[..., 2, 1], C[..., 2, 2])
    pitch = -np.arcsin(np.clip(C[..., 2, 0], -1.0, 1.0))
    yaw = np.arctan2(C[..., 1, 0], C[..., 0, 0])
    return np.stack([roll, pitch, yaw], axis=-1)


# --------------------------------------------------------------------------- angular rates
def earth_rate_ecef() -> NDArray:
    """Earth rotation vector in ECEF, rad/s, shape (3,)."""
    return np.array([0.0, 0.0, OMEGA_IE_RADPS])


def earth_rate_ned(lat_rad: ArrayLike) -> NDArray:
    """Earth rate in NED, ``Omega [cos lat, 0, -sin lat]``, rad/s, shape (..., 3)."""
    lat = np.asarray(lat_rad, float)
    return OMEGA_IE_RADPS * np.stack([np.cos(lat), np.zeros_like(lat), -np.sin(lat)], axis=-1)


def transport_rate_ned(lat_rad: ArrayLike, height_m: ArrayLike, vel_ned_mps: ArrayLike) -> NDArray:
    """Transport rate omega_en^n of the north-pointing frame, rad/s, shape (..., 3).

    ``[v_E/(R_E+h), -v_N/(R_N+h), -v_E tan(lat)/(R_E+h)]``. The vertical component is unbounded
    at the pole: use :func:`transport_rate_wander` there.
    """
    v = np.asarray(vel_ned_mps, float)
    R_N, R_E = earth.radii_of_curvature(lat_rad)
    return np.stack([v[..., 1] / (R_E + height_m), -v[..., 0] / (R_N + height_m),
                     -v[..., 1] * np.tan(lat_rad) / (R_E + height_m)], axis=-1)


def transport_rate_wander(lat_rad: ArrayLike, height_m: ArrayLike, vel_w_mps: ArrayLike,
                          wander_rad: ArrayLike) -> NDArray:
    """Transport rate omega_ew^w of the wander-azimuth frame, rad/s, shape (..., 3).

    The wander frame has no vertical transport rate by definition (``rho_z = 0``), so the
    result is bounded everywhere, poles included. Horizontal components follow from the NED
    ones by rotating through the wander angle.
    """
    v_w = np.asarray(vel_w_mps, float)
    Cnw = C_nw(wander_rad)
    v_n = np.einsum("...ij,...j->...i", Cnw, v_w)
    R_N, R_E = earth.radii_of_curvature(lat_rad)
    rho_n = np.stack([v_n[..., 1] / (R_E + height_m), -v_n[..., 0] / (R_N + height_m), np.zeros_like(v_n[..., 0])], -1)
    return np.einsum("...ji,...j->...i", Cnw, rho_n)


def wander_angle_rate_radps(lat_rad: ArrayLike, lon_rate_radps: ArrayLike, mode: str = "wander") -> NDArray:
    """Rate of the wander angle alpha (north -> w x-axis, positive east), rad/s.

    ``wander``: the w frame is not turned about the vertical relative to Earth, so
    ``alpha_dot = lon_dot sin(lat)``. ``free``: not turned relative to inertial space,
    ``alpha_dot = (Omega + lon_dot) sin(lat)``. ``north``: zero.
    """
    s = np.sin(lat_rad)
    if mode == "wander":
        return np.asarray(lon_rate_radps) * s
    if mode == "free":
        return (OMEGA_IE_RADPS + np.asarray(lon_rate_radps)) * s
    if mode == "north":
        return np.zeros_like(s)
    raise ValueError(f"mode: expected 'north', 'free' or 'wander', got {mode!r}")


# --------------------------------------------------------------------------- gravity vectors
@register_jitable
def gravity_xyz(x, y, z):
    """Normal-gravity vector in ECEF (componentwise kernel), m/s^2: ``-gamma(lat, h) * up``."""
    lat, lon, h = geodetic_from_xyz(x, y, z)
    g = earth.normal_gravity_mps2(lat, h)
    cl = np.cos(lat)
    return -g * cl * np.cos(lon), -g * cl * np.sin(lon), -g * np.sin(lat)


def gravity_ecef(r_e_m: ArrayLike) -> NDArray:
    """Normal-gravity vector in ECEF at ECEF positions, m/s^2, shape (..., 3)."""
    r = np.asarray(r_e_m, float)
    gx, gy, gz = gravity_xyz(r[..., 0], r[..., 1], r[..., 2])
    return np.stack([gx, gy, gz], axis=-1)


def gravitation_ecef(r_e_m: ArrayLike) -> NDArray:
    """Gravitation (mass attraction only) in ECEF, m/s^2: ``g + Omega x (Omega x r)``.

    This is what GTSAM's preintegration wants as ``n_gravity`` in an Earth-fixed frame
    (DOMAIN.md section 7).
    """
    r = np.asarray(r_e_m, float)
    w2 = OMEGA_IE_RADPS**2
    cent = np.stack([-w2 * r[..., 0], -w2 * r[..., 1], np.zeros_like(r[..., 2])], axis=-1)
    return gravity_ecef(r) + cent


def horizontal_error_m(r_est_e_m: ArrayLike, r_true_e_m: ArrayLike) -> tuple[NDArray, NDArray]:
    """Horizontal and vertical position error of estimates against truth, m.

    The ECEF difference is split along the true ellipsoid normal, so the result is exact and
    pole-safe (no longitude differences).

    Returns
    -------
    horiz_m : ndarray, shape (n,)
        Norm of the horizontal error.
    up_m : ndarray, shape (n,)
        Signed vertical error (estimate above truth is positive).
    """
    d = np.asarray(r_est_e_m, float) - np.asarray(r_true_e_m, float)
    lat, lon, _ = lla_from_ecef(r_true_e_m)
    u = up_ecef(lat, lon)
    up = np.sum(d * u, axis=-1)
    horiz = np.linalg.norm(d - up[..., None] * u, axis=-1)
    return horiz, up


def error_ned_m(r_est_e_m: ArrayLike, r_true_e_m: ArrayLike) -> NDArray:
    """Position error (estimate minus truth) resolved in the true NED frame, m, shape (..., 3)."""
    d = np.asarray(r_est_e_m, float) - np.asarray(r_true_e_m, float)
    lat, lon, _ = lla_from_ecef(r_true_e_m)
    return np.einsum("...ji,...j->...i", C_en(lat, lon), d)
