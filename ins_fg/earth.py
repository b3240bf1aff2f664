"""WGS-84 Earth model: constants, radii of curvature, normal gravity and gravitation.

Every constant is pinned here once (DOMAIN.md section 1). The scalar formulas are written with
elementwise NumPy operations only, so they accept floats or arrays of any shape *and* compile
under :func:`numba.njit` for the sequential INS kernels. Latitudes are geodetic, in radians;
heights are above the ellipsoid, in metres.

Gravity model
-------------
The project's gravity vector is Somigliana normal gravity (with the usual second-order free-air
height correction) acting along the ellipsoid normal of the point's geodetic position. Gravitation
is that gravity minus the centrifugal acceleration: ``G = g + Omega x (Omega x r)``. The truth
model and every INS use this same field, so a perfect IMU reproduces the truth exactly; the small
north component of real normal gravity above the ellipsoid (about 8e-9 g per metre of height) is
not modelled.
"""
from __future__ import annotations

import numpy as np
from numba.extending import register_jitable
from numpy.typing import ArrayLike, NDArray

A_M: float = 6378137.0
"""WGS-84 semi-major axis, m."""
F: float = 1.0 / 298.257223563
"""WGS-84 flattening."""
B_M: float = A_M * (1.0 - F)
"""Semi-minor axis, m."""
E2: float = 6.69437999014e-3
"""First eccentricity squared (WGS-84 published value)."""
EP2: float = E2 / (1.0 - E2)
"""Second eccentricity squared."""
GM_M3PS2: float = 3.986004418e14
"""Geocentric gravitational constant, m^3/s^2."""
OMEGA_IE_RADPS: float = 7.292115e-5
"""Earth rotation rate, rad/s."""
GAMMA_E_MPS2: float = 9.7803253359
"""Normal gravity at the equator, m/s^2."""
GAMMA_P_MPS2: float = 9.8321849378
"""Normal gravity at the poles, m/s^2."""
K_SOMIGLIANA: float = B_M * GAMMA_P_MPS2 / (A_M * GAMMA_E_MPS2) - 1.0
"""Somigliana constant k = b*gamma_p/(a*gamma_e) - 1."""
M_GEODETIC: float = OMEGA_IE_RADPS**2 * A_M**2 * B_M / GM_M3PS2
"""The geodetic parameter m = Omega^2 a^2 b / GM used by the free-air correction."""
SIDEREAL_DAY_S: float = 2.0 * np.pi / OMEGA_IE_RADPS
"""Sidereal day, s (86164.1 s)."""
R_MEAN_M: float = (2.0 * A_M + B_M) / 3.0
"""Mean Earth radius, m, for order-of-magnitude formulas (Schuler, closed forms)."""
G_MEAN_MPS2: float = 9.80665
"""Nominal gravity for the Schuler frequency of closed forms, m/s^2."""


@register_jitable
def radii_of_curvature(lat_rad: ArrayLike) -> tuple[NDArray, NDArray]:
    """Meridian and prime-vertical radii of curvature.

    Parameters
    ----------
    lat_rad : float or array_like
        Geodetic latitude, rad.

    Returns
    -------
    R_N_m, R_E_m : ndarray
        Meridian radius ``a(1-e^2)/(1-e^2 sin^2 lat)^1.5`` and prime-vertical radius
        ``a/sqrt(1-e^2 sin^2 lat)``, m.
    """
    s2 = np.sin(lat_rad) ** 2
    w = np.sqrt(1.0 - E2 * s2)
    R_E_m = A_M / w
    R_N_m = R_E_m * (1.0 - E2) / (w * w)
    return R_N_m, R_E_m


@register_jitable
def normal_gravity_mps2(lat_rad: ArrayLike, height_m: ArrayLike = 0.0) -> NDArray:
    """Magnitude of normal gravity (gravitation plus centrifugal), m/s^2.

    Somigliana's closed formula on the ellipsoid, with the second-order free-air correction
    ``gamma_h = gamma (1 - 2/a (1 + f + m - 2 f sin^2 lat) h + 3 h^2 / a^2)``.

    Parameters
    ----------
    lat_rad : float or array_like
        Geodetic latitude, rad.
    height_m : float or array_like
        Height above the ellipsoid, m.
    """
    return normal_gravity_from_sin2(np.sin(lat_rad) ** 2, height_m)


@register_jitable
def normal_gravity_from_sin2(sin2_lat: ArrayLike, height_m: ArrayLike = 0.0) -> NDArray:
    """:func:`normal_gravity_mps2` of the squared sine of the geodetic latitude (for kernels that
    carry the sine, not the angle), m/s^2.

    Parameters
    ----------
    sin2_lat : float or array_like
        ``sin(lat)**2``.
    height_m : float or array_like
        Height above the ellipsoid, m.
    """
    s2 = sin2_lat
    gamma0 = GAMMA_E_MPS2 * (1.0 + K_SOMIGLIANA * s2) / np.sqrt(1.0 - E2 * s2)
    h = height_m
    return gamma0 * (1.0 - 2.0 / A_M * (1.0 + F + M_GEODETIC - 2.0 * F * s2) * h + 3.0 * h * h / (A_M * A_M))


def schuler_omega_radps(lat_rad: float = np.pi / 4, height_m: float = 0.0) -> float:
    """Schuler angular frequency sqrt(g/R) at a latitude, rad/s, with R the Gaussian mean radius."""
    R_N, R_E = radii_of_curvature(lat_rad)
    g = normal_gravity_mps2(lat_rad, height_m)
    return float(np.sqrt(g / (np.sqrt(R_N * R_E) + height_m)))


def foucault_omega_radps(lat_rad: float, vel_east_mps: float = 0.0) -> float:
    """Foucault angular frequency ``Omega sin(lat) + (V_E/R) tan(lat)``, rad/s."""
    R_N, R_E = radii_of_curvature(lat_rad)
    return float(OMEGA_IE_RADPS * np.sin(lat_rad) + vel_east_mps / R_E * np.tan(lat_rad))
