"""Numba loops of the gimballed-platform INS types: the platform physics and the INS computer.

One step per platform-loop sample ``k`` (interval ``(t_{k-1}, t_k]``). Inputs per sample are the
true specific-force increment resolved in ECEF, ``dv_e = int f^e dt`` (m/s), the gyro error
increments in gyro-platform axes ``eg`` (measured minus true, rad) and the accelerometer error
increments in accelerometer-platform axes ``ea`` (m/s). Frames: ``e`` ECEF, ``i`` inertial (equal
to ECEF at t = 0, turning by ``-Omega t`` about z relative to it), ``c`` the computer's level frame
(NED turned by the wander angle), ``p`` the true accelerometer platform.

Semi-analytic (``SEMI``)
    The computer integrates its level frame ``C_ec`` with the rate it commands, ``w = omega_ie^c +
    rho^c`` (Earth rate plus transport rate from its own velocity and position, predicted to the
    mid-step), and its velocity ``v^c`` with Coriolis, gravity and the height loop. The platform
    ``C_ep`` turns at ``(1 + k_T) w - eps``: the stabilisation loop nulls the gyro output, so a gyro
    that reads ``eps`` too much leaves the platform ``eps`` behind. The accelerometers read the
    platform-axis specific force ``C_pe dv_e`` plus their errors, and the computer takes those axes
    to be its level frame.
Geometric (``GEO``)
    The gyro platform ``C_ig`` is not torqued: it drifts at ``-eps``. The accelerometer platform is
    slaved to it through gimbals, ``C_gA``, which the computer turns at the commanded rate (the
    Schuler-tuned loop). The computer reads its level frame from those gimbal angles and sidereal
    time, ``C_ec = R_z(-Omega t) C_ig,model C_gA``, where ``C_ig,model`` is its model of the gyro
    platform (fixed, apart from resets). The true accelerometer platform is
    ``R_z(-Omega t) C_ig C_gA``.
Analytic (``run_analytic``)
    One platform holds gyros and accelerometers fixed in inertial space, ``C_ip`` (drifting at
    ``-eps``). The computer resolves the platform-axis specific force into ECEF with its model of
    the platform and computed Earth rotation, ``R_z(-Omega t) C_ip,model``, and integrates position
    and velocity in ECEF (the vertical is the normal at the computed position).

Damping (DOMAIN.md 5.3) subtracts ``K1 (v - v_ref)`` from the horizontal velocity rate and turns
the computer's platform (by torquing, or in its model) by the transport rate of
``K2 (v - v_ref)``. Resets move only the computer's position (and, for a full reset, its
horizontal velocity); the platforms stay where they are, so the tilt and azimuth errors are kept.
"""
from __future__ import annotations

import numba
import numpy as np

from .. import frames
from ..earth import A_M, B_M, E2, EP2, OMEGA_IE_RADPS, normal_gravity_mps2
from .strapdown import expm_matrix, advance_position, ecef_velocity_step

SEMI, GEO = 0, 1
AZ_NORTH, AZ_FREE, AZ_WANDER = 0, 1, 2
AZIMUTH_CODES = {"north": AZ_NORTH, "free": AZ_FREE, "wander": AZ_WANDER}

# layout of the scalar state vector of the level-frame kernel
_H, _V, _AC, _RP, _HP, _RDV, _RTH, _VR, _HV = 0, 1, 4, 5, 8, 9, 12, 15, 18
LEVEL_SCALARS = 19
# analytic kernel
_AR, _AV, _AAC, _ARDV, _AVR, _AHV = 0, 3, 6, 7, 10, 13
ANALYTIC_SCALARS = 14

_xyz = frames.xyz_from_geodetic
_geo = frames.geodetic_from_xyz


@numba.njit(cache=True)
def _mm(A, B):
    C = np.empty((3, 3))
    for r in range(3):
        for c in range(3):
            C[r, c] = A[r, 0] * B[0, c] + A[r, 1] * B[1, c] + A[r, 2] * B[2, c]
    return C


@numba.njit(cache=True)
def _mtm(A, B):
    """A^T B."""
    C = np.empty((3, 3))
    for r in range(3):
        for c in range(3):
            C[r, c] = A[0, r] * B[0, c] + A[1, r] * B[1, c] + A[2, r] * B[2, c]
    return C


@numba.njit(cache=True)
def _mmt(A, B):
    """A B^T."""
    C = np.empty((3, 3))
    for r in range(3):
        for c in range(3):
            C[r, c] = A[r, 0] * B[c, 0] + A[r, 1] * B[c, 1] + A[r, 2] * B[c, 2]
    return C


@numba.njit(cache=True)
def _rzl(c, s, A):
    """R_z(-theta) A with c = cos(theta), s = sin(theta) (Earth rotation of an ECEF-resolved frame)."""
    B = np.empty((3, 3))
    for j in range(3):
        B[0, j] = c * A[0, j] + s * A[1, j]
        B[1, j] = -s * A[0, j] + c * A[1, j]
        B[2, j] = A[2, j]
    return B


@numba.njit(cache=True)
def _advance(M, c, s, p0, p1, p2):
    """In place: M <- R_z(-theta) M exp([p x]) with c = cos(theta), s = sin(theta), no allocation."""
    th2 = p0 * p0 + p1 * p1 + p2 * p2
    if th2 < 1e-12:
        a = 1.0 - th2 / 6.0
        b = 0.5 - th2 / 24.0
    else:
        th = np.sqrt(th2)
        a = np.sin(th) / th
        b = (1.0 - np.cos(th)) / th2
    e00 = 1.0 - b * (p1 * p1 + p2 * p2)
    e11 = 1.0 - b * (p0 * p0 + p2 * p2)
    e22 = 1.0 - b * (p0 * p0 + p1 * p1)
    e01, e10 = -a * p2 + b * p0 * p1, a * p2 + b * p0 * p1
    e02, e20 = a * p1 + b * p0 * p2, -a * p1 + b * p0 * p2
    e12, e21 = -a * p0 + b * p1 * p2, a * p0 + b * p1 * p2
    for r in range(3):
        m0, m1, m2 = M[r, 0], M[r, 1], M[r, 2]
        M[r, 0] = m0 * e00 + m1 * e10 + m2 * e20
        M[r, 1] = m0 * e01 + m1 * e11 + m2 * e21
        M[r, 2] = m0 * e02 + m1 * e12 + m2 * e22
    if s != 0.0:
        for j in range(3):
            a0, a1 = M[0, j], M[1, j]
            M[0, j] = c * a0 + s * a1
            M[1, j] = -s * a0 + c * a1


@numba.njit(cache=True)
def _gamma(sl, h):
    """Normal gravity (m/s^2) from sin(latitude) and height, as :func:`earth.normal_gravity_mps2`."""
    return normal_gravity_mps2(np.arcsin(sl), h)


@numba.njit(cache=True)
def _orth(C):
    return 1.5 * C - 0.5 * _mm(_mmt(C, C), C)


@numba.njit(cache=True)
def transport_rate_c(C, h, v0, v1, v2, mode):
    """Transport rate rho^c (rad/s) of the level frame C_ec for velocity v^c, pole-safe.

    The horizontal part is ``((a_E + a_N)/2) J v + ((a_E - a_N)/2) S(alpha) v`` with ``a = 1/(R + h)``;
    ``(a_E - a_N)`` carries a factor cos^2(lat) that cancels the 1/cos^2 of the wander-angle terms, so
    no division by cos(lat) occurs. Vertical: ``-v_E tan(lat)/(R_E + h)`` (north), ``Omega sin(lat)``
    (free: no rotation about the vertical in inertial space), 0 (wander).
    """
    c20, c21, c22 = C[2, 0], C[2, 1], C[2, 2]
    sl = -c22
    w2 = 1.0 - E2 * sl * sl
    R_E = A_M / np.sqrt(w2)
    R_N = R_E * (1.0 - E2) / w2
    aE = 1.0 / (R_E + h)
    aN = 1.0 / (R_N + h)
    mean = 0.5 * (aE + aN)
    half = -0.5 * R_E * E2 / w2 * aE * aN  # (aE - aN) / (2 cos^2 lat)
    s2 = -2.0 * c20 * c21
    c2 = c20 * c20 - c21 * c21
    r0 = mean * v1 + half * (s2 * v0 + c2 * v1)
    r1 = -mean * v0 + half * (c2 * v0 - s2 * v1)
    if mode == AZ_WANDER:
        r2 = 0.0
    elif mode == AZ_FREE:
        r2 = OMEGA_IE_RADPS * sl
    else:
        cl = np.sqrt(c20 * c20 + c21 * c21)
        r2 = -v1 * aE * sl / cl
    return r0, r1, r2


@numba.njit(cache=True)
def _lat_lon(C):
    c20, c21, c22 = C[2, 0], C[2, 1], C[2, 2]
    lat = np.arctan2(-c22, np.sqrt(c20 * c20 + c21 * c21))
    lon = np.arctan2(-C[1, 2], -C[0, 2])
    return lat, lon


@numba.njit(cache=True)
def _min_rotation(la0, lo0, la1, lo1):
    """Smallest ECEF rotation taking the normal at (la0, lo0) to the normal at (la1, lo1)."""
    a0, a1, a2 = np.cos(la0) * np.cos(lo0), np.cos(la0) * np.sin(lo0), np.sin(la0)
    b0, b1, b2 = np.cos(la1) * np.cos(lo1), np.cos(la1) * np.sin(lo1), np.sin(la1)
    ax0, ax1, ax2 = a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0
    sn = np.sqrt(ax0 * ax0 + ax1 * ax1 + ax2 * ax2)
    if sn == 0.0:
        return np.eye(3)
    ang = np.arctan2(sn, a0 * b0 + a1 * b1 + a2 * b2) / sn
    return expm_matrix(ax0 * ang, ax1 * ang, ax2 * ang)


@numba.njit(cache=True)
def _quantise3(x0, x1, x2, resid, q, counts, i):
    """Log counts of one increment, carrying the rounding remainder; returns the decoded increment."""
    c = resid[0] + x0 / q
    t0 = np.floor(c + 0.5)
    resid[0] = c - t0
    c = resid[1] + x1 / q
    t1 = np.floor(c + 0.5)
    resid[1] = c - t1
    c = resid[2] + x2 / q
    t2 = np.floor(c + 0.5)
    resid[2] = c - t2
    counts[i, 0], counts[i, 1], counts[i, 2] = t0, t1, t2
    return t0 * q, t1 * q, t2 * q


@numba.njit(cache=True)
def _quantise(x, resid, q, counts, i):
    out = np.empty(3)
    for j in range(3):
        c = resid[j] + x[j] / q
        tot = np.floor(c + 0.5)
        resid[j] = c - tot
        counts[i, j] = tot
        out[j] = tot * q
    return out


@numba.njit(cache=True)
def _gravity_fast(x, y, z):
    """Normal-gravity vector in ECEF (m/s^2) with one Bowring step and no trigonometric calls
    (latitude error below 1e-11 rad for terrestrial heights)."""
    p = np.sqrt(x * x + y * y)
    zb, pb = z * A_M, p * B_M
    nb = np.sqrt(zb * zb + pb * pb)
    sb, cb = zb / nb, pb / nb
    num = z + EP2 * B_M * sb * sb * sb
    den = p - E2 * A_M * cb * cb * cb
    nl = np.sqrt(num * num + den * den)
    sl, cl = num / nl, den / nl
    h = p * cl + z * sl - A_M * np.sqrt(1.0 - E2 * sl * sl)
    lat = np.arctan2(sl, cl)
    g = normal_gravity_mps2(lat, h)
    if p > 0.0:
        co, so = x / p, y / p
    else:
        co, so = 1.0, 0.0
    return -g * cl * co, -g * cl * so, -g * sl


@numba.njit(cache=True)
def specific_force_increments(R, V, dt):
    """True specific-force increments in ECEF (n, 3) between consecutive truth samples (n + 1, 3):
    ``dv - ... = (v_k - v_{k-1}) + 2 Omega x (r_k - r_{k-1}) - dt (g_k + g_{k-1}) / 2``, m/s."""
    n = R.shape[0] - 1
    out = np.empty((n, 3))
    Om = OMEGA_IE_RADPS
    gx0, gy0, gz0 = _gravity_fast(R[0, 0], R[0, 1], R[0, 2])
    for i in range(n):
        gx1, gy1, gz1 = _gravity_fast(R[i + 1, 0], R[i + 1, 1], R[i + 1, 2])
        d0, d1 = R[i + 1, 0] - R[i, 0], R[i + 1, 1] - R[i, 1]
        out[i, 0] = V[i + 1, 0] - V[i, 0] - 2.0 * Om * d1 - 0.5 * dt * (gx0 + gx1)
        out[i, 1] = V[i + 1, 1] - V[i, 1] + 2.0 * Om * d0 - 0.5 * dt * (gy0 + gy1)
        out[i, 2] = V[i + 1, 2] - V[i, 2] - 0.5 * dt * (gz0 + gz1)
        gx0, gy0, gz0 = gx1, gy1, gz1
    return out


@numba.njit(cache=True)
def _geo_fast(x, y, z):
    """sin/cos of geodetic latitude and longitude and the height (one Bowring step, no iteration)."""
    p = np.sqrt(x * x + y * y)
    zb, pb = z * A_M, p * B_M
    nb = np.sqrt(zb * zb + pb * pb)
    sb, cb = zb / nb, pb / nb
    num = z + EP2 * B_M * sb * sb * sb
    den = p - E2 * A_M * cb * cb * cb
    nl = np.sqrt(num * num + den * den)
    sl, cl = num / nl, den / nl
    h = p * cl + z * sl - A_M * np.sqrt(1.0 - E2 * sl * sl)
    if p > 0.0:
        co, so = x / p, y / p
    else:
        co, so = 1.0, 0.0
    return sl, cl, so, co, h


@numba.njit(cache=True)
def geodetic_ned(R, V):
    """Latitude (rad), longitude (rad), height (m) and NED velocity (n, 3) of ECEF states."""
    n = R.shape[0]
    lat = np.empty(n)
    lon = np.empty(n)
    h = np.empty(n)
    vn = np.empty((n, 3))
    for i in range(n):
        sl, cl, so, co, hh = _geo_fast(R[i, 0], R[i, 1], R[i, 2])
        lat[i], lon[i], h[i] = np.arctan2(sl, cl), np.arctan2(so, co), hh
        vn[i, 0] = -sl * co * V[i, 0] - sl * so * V[i, 1] + cl * V[i, 2]
        vn[i, 1] = -so * V[i, 0] + co * V[i, 1]
        vn[i, 2] = -cl * co * V[i, 0] - cl * so * V[i, 1] - sl * V[i, 2]
    return lat, lon, h, vn


@numba.njit(cache=True)
def wander_rate(R, V, mode):
    """Rate of the ideal level platform's wander angle at ECEF states (n,), rad/s."""
    n = R.shape[0]
    out = np.zeros(n)
    if mode == AZ_NORTH:
        return out
    for i in range(n):
        sl, cl, so, co, hh = _geo_fast(R[i, 0], R[i, 1], R[i, 2])
        ve = -so * V[i, 0] + co * V[i, 1]
        R_E = A_M / np.sqrt(1.0 - E2 * sl * sl)
        out[i] = ve * sl / (cl * (R_E + hh))
        if mode == AZ_FREE:
            out[i] += OMEGA_IE_RADPS * sl
    return out


@numba.njit(cache=True)
def level_ideal(R0, R1, V0, V1, alpha, dv_e, mode):
    """What a perfect level platform turned by ``alpha`` (n,) would measure over each sample:
    velocity increments (n, 3), m/s, and its inertial rate (n, 3), rad/s, both in platform axes.
    The mid-sample state is the mean of the end states (R0, V0) and (R1, V1)."""
    n = dv_e.shape[0]
    dvp = np.empty((n, 3))
    wp = np.empty((n, 3))
    Om = OMEGA_IE_RADPS
    for i in range(n):
        x = 0.5 * (R0[i, 0] + R1[i, 0])
        y = 0.5 * (R0[i, 1] + R1[i, 1])
        z = 0.5 * (R0[i, 2] + R1[i, 2])
        sl, cl, so, co, hh = _geo_fast(x, y, z)
        n0, n1, n2 = -sl * co, -sl * so, cl
        e0, e1 = -so, co
        d0, d1, d2 = -cl * co, -cl * so, -sl
        vx = 0.5 * (V0[i, 0] + V1[i, 0])
        vy = 0.5 * (V0[i, 1] + V1[i, 1])
        vz = 0.5 * (V0[i, 2] + V1[i, 2])
        vN = n0 * vx + n1 * vy + n2 * vz
        vE = e0 * vx + e1 * vy
        w2 = 1.0 - E2 * sl * sl
        R_E = A_M / np.sqrt(w2)
        R_N = R_E * (1.0 - E2) / w2
        fN = n0 * dv_e[i, 0] + n1 * dv_e[i, 1] + n2 * dv_e[i, 2]
        fE = e0 * dv_e[i, 0] + e1 * dv_e[i, 1]
        fD = d0 * dv_e[i, 0] + d1 * dv_e[i, 1] + d2 * dv_e[i, 2]
        wN = Om * cl + vE / (R_E + hh)
        wE = -vN / (R_N + hh)
        if mode == AZ_NORTH:
            wD = -Om * sl - vE * sl / (cl * (R_E + hh))
        elif mode == AZ_WANDER:
            wD = -Om * sl
        else:
            wD = 0.0
        ca, sa = np.cos(alpha[i]), np.sin(alpha[i])
        dvp[i, 0] = ca * fN + sa * fE
        dvp[i, 1] = -sa * fN + ca * fE
        dvp[i, 2] = fD
        wp[i, 0] = ca * wN + sa * wE
        wp[i, 1] = -sa * wN + ca * wE
        wp[i, 2] = wD
    return dvp, wp


@numba.njit(cache=True)
def run_level(kind, mode, C, P, G0, sv, dv_e, eg, ea, h_ref, gains, kT, dt, k0,
              damp_on, K1, K2, log_idx, log_vb, log_Ceb,
              reset_idx, reset_lat, reset_lon, reset_vel_e, reset_full, gate_m,
              q_th, q_dv, out_every, out_offset, reset_delta):
    """Advance a semi-analytic (``kind = SEMI``) or geometric (``GEO``) INS through a block.

    Parameters
    ----------
    kind, mode : int
        INS kind and azimuth mode (``AZ_NORTH``, ``AZ_FREE``, ``AZ_WANDER``).
    C : (3, 3) SEMI: the computer's level frame C_ec; GEO: the gimbal orientation C_gA. In place.
    P : (3, 3) SEMI: the true platform C_ep; GEO: the true gyro platform C_ig. In place.
    G0 : (3, 3) GEO: the computer's model of the gyro platform C_ig (changed by resets). In place.
    sv : (LEVEL_SCALARS,) height, velocity v^c, height-loop state, previous transport rate,
        quantiser remainders, damping reference. In place.
    dv_e : (n, 3) true specific-force increments in ECEF, m/s.
    eg, ea : (n, 3) gyro (platform axes, rad) and accelerometer (m/s) error increments.
    h_ref : (n,) external height at each sample end, m.
    gains : (3,) height-loop gains.
    kT : (3,) torquer scale-factor errors (SEMI).
    dt : float, s. k0 : int, global index of the sample before the block.
    damp_on : bool; K1 (1/s), K2 (dimensionless) damping gains.
    log_idx : (m,) block sample indices after which a log velocity arrives; log_vb (m, 3) hull-axis
        velocity; log_Ceb (m, 3, 3) true hull attitude then (the gimbals read it against the platform).
    reset_idx, reset_lat, reset_lon : resets after these samples, rad. reset_vel_e (r, 3) velocity
        reference in ECEF for full resets. reset_full : bool. gate_m : float.
    q_th, q_dv : log quanta of the torquing-angle and velocity increments.
    out_every, out_offset : output decimation.
    reset_delta : (r, 9) in place: for each applied reset, the computed ECEF position before it (m),
        the position correction (after minus before, m) and the velocity correction (m/s), ECEF.

    Returns
    -------
    out_idx, R (k, 3), V (k, 3), Ccomp (k, 3, 3) computer's model of the accelerometer platform
    (C_ec), Ptrue (k, 3, 3) true accelerometer platform, counts_th (n, 3), counts_dv (n, 3),
    accepted (r,) bool.
    """
    n = dv_e.shape[0]
    n_out = 0
    for i in range(n):
        if (i + out_offset) % out_every == 0:
            n_out += 1
    out_idx = np.empty(n_out, np.int64)
    R = np.empty((n_out, 3))
    V = np.empty((n_out, 3))
    Cout = np.empty((n_out, 3, 3))
    Pout = np.empty((n_out, 3, 3))
    cnt_th = np.empty((n, 3))
    cnt_dv = np.empty((n, 3))
    accepted = np.zeros(reset_idx.shape[0], np.bool_)
    k1, k2, k3 = gains[0], gains[1], gains[2]
    Om = OMEGA_IE_RADPS
    ch, sh = np.cos(0.5 * Om * dt), np.sin(0.5 * Om * dt)
    cf, sf = np.cos(Om * dt), np.sin(Om * dt)
    h = sv[_H]
    v = sv[_V:_V + 3].copy()
    a_corr = sv[_AC]
    rp = sv[_RP:_RP + 3].copy()
    has_prev = sv[_HP] > 0.5
    rdv = sv[_RDV:_RDV + 3].copy()
    rth = sv[_RTH:_RTH + 3].copy()
    vref = sv[_VR:_VR + 3].copy()
    have_vref = sv[_HV] > 0.5
    j_out = 0
    j_log = 0
    j_res = 0
    wcmd = np.empty(3)
    for i in range(n):
        k = k0 + i + 1
        t0 = (k - 1) * dt
        if kind == GEO:
            Cc = _rzl(np.cos(Om * t0), np.sin(Om * t0), _mm(G0, C))
        else:
            Cc = C
        # ---- command: Earth rate plus transport rate, predicted to the mid-step
        O0, O1, O2 = Om * Cc[2, 0], Om * Cc[2, 1], Om * Cc[2, 2]
        s0, s1, s2 = transport_rate_c(Cc, h, v[0], v[1], v[2], mode)
        if has_prev:
            m0, m1, m2 = 1.5 * s0 - 0.5 * rp[0], 1.5 * s1 - 0.5 * rp[1], 1.5 * s2 - 0.5 * rp[2]
        else:
            m0, m1, m2 = s0, s1, s2
        rp[0], rp[1], rp[2] = s0, s1, s2
        has_prev = True
        Om0 = O0 - 0.5 * dt * (m1 * O2 - m2 * O1)
        Om1 = O1 - 0.5 * dt * (m2 * O0 - m0 * O2)
        Om2 = O2 - 0.5 * dt * (m0 * O1 - m1 * O0)
        wn0, wn1, wn2 = Om0 + m0, Om1 + m1, Om2 + m2
        wcmd[0], wcmd[1], wcmd[2] = wn0, wn1, wn2
        if damp_on and have_vref:
            d0, d1, _ = transport_rate_c(Cc, h, K2 * (v[0] - vref[0]), K2 * (v[1] - vref[1]), 0.0, AZ_WANDER)
            wcmd[0] += d0
            wcmd[1] += d1
        # ---- platform physics over the step
        if kind == SEMI:
            p0 = wcmd[0] * (1.0 + kT[0]) * dt - eg[i, 0]
            p1 = wcmd[1] * (1.0 + kT[1]) * dt - eg[i, 1]
            p2 = wcmd[2] * (1.0 + kT[2]) * dt - eg[i, 2]
            # mid-step platform C_pe = E_half^T P^T R_z(+Omega dt/2), E_half^T to second order in p
            w0 = ch * dv_e[i, 0] - sh * dv_e[i, 1]
            w1 = sh * dv_e[i, 0] + ch * dv_e[i, 1]
            w2 = dv_e[i, 2]
            u0 = P[0, 0] * w0 + P[1, 0] * w1 + P[2, 0] * w2
            u1 = P[0, 1] * w0 + P[1, 1] * w1 + P[2, 1] * w2
            u2 = P[0, 2] * w0 + P[1, 2] * w1 + P[2, 2] * w2
            c0_, c1_, c2_ = p1 * u2 - p2 * u1, p2 * u0 - p0 * u2, p0 * u1 - p1 * u0
            dvp0 = u0 - 0.5 * c0_ + 0.125 * (p1 * c2_ - p2 * c1_)
            dvp1 = u1 - 0.5 * c1_ + 0.125 * (p2 * c0_ - p0 * c2_)
            dvp2 = u2 - 0.5 * c2_ + 0.125 * (p0 * c1_ - p1 * c0_)
            _advance(P, cf, sf, p0, p1, p2)
        else:
            tm = t0 + 0.5 * dt
            Gm = _mm(P, expm_matrix(-0.5 * eg[i, 0], -0.5 * eg[i, 1], -0.5 * eg[i, 2]))
            Am = _mm(C, expm_matrix(0.5 * wcmd[0] * dt, 0.5 * wcmd[1] * dt, 0.5 * wcmd[2] * dt))
            Pm = _rzl(np.cos(Om * tm), np.sin(Om * tm), _mm(Gm, Am))
            P[:, :] = _mm(P, expm_matrix(-eg[i, 0], -eg[i, 1], -eg[i, 2]))
            C[:, :] = _mm(C, expm_matrix(wcmd[0] * dt, wcmd[1] * dt, wcmd[2] * dt))
            dvp0 = Pm[0, 0] * dv_e[i, 0] + Pm[1, 0] * dv_e[i, 1] + Pm[2, 0] * dv_e[i, 2]
            dvp1 = Pm[0, 1] * dv_e[i, 0] + Pm[1, 1] * dv_e[i, 1] + Pm[2, 1] * dv_e[i, 2]
            dvp2 = Pm[0, 2] * dv_e[i, 0] + Pm[1, 2] * dv_e[i, 1] + Pm[2, 2] * dv_e[i, 2]
        dq0, dq1, dq2 = _quantise3(dvp0 + ea[i, 0], dvp1 + ea[i, 1], dvp2 + ea[i, 2], rdv, q_dv, cnt_dv, i)
        _quantise3(wcmd[0] * dt, wcmd[1] * dt, wcmd[2] * dt, rth, q_th, cnt_th, i)
        # ---- computer: velocity and height in the level frame
        sl_c = -Cc[2, 2]
        g = _gamma(sl_c, h)
        c0, c1, c2 = 2.0 * O0 + s0, 2.0 * O1 + s1, 2.0 * O2 + s2
        a0 = -(c1 * v[2] - c2 * v[1])
        a1 = -(c2 * v[0] - c0 * v[2])
        a2 = g - (c0 * v[1] - c1 * v[0])
        vm0 = v[0] + 0.5 * (dq0 + a0 * dt)
        vm1 = v[1] + 0.5 * (dq1 + a1 * dt)
        vm2 = v[2] + 0.5 * (dq2 + a2 * dt)
        hm = h - 0.5 * dt * vm2
        dh = hm - h_ref[i]
        av = -(k2 * dh + a_corr) * dt
        gm = _gamma(sl_c, hm)
        c0, c1, c2 = 2.0 * Om0 + m0, 2.0 * Om1 + m1, 2.0 * Om2 + m2
        n0 = v[0] + dq0 - (c1 * vm2 - c2 * vm1) * dt
        n1 = v[1] + dq1 - (c2 * vm0 - c0 * vm2) * dt
        n2 = v[2] + dq2 + (gm - (c0 * vm1 - c1 * vm0)) * dt - av
        if damp_on and have_vref:
            n0 -= K1 * (vm0 - vref[0]) * dt
            n1 -= K1 * (vm1 - vref[1]) * dt
        a_corr += k3 * dh * dt
        h = h - 0.5 * (v[2] + n2) * dt - k1 * dh * dt
        v[0], v[1], v[2] = n0, n1, n2
        # ---- computer: level frame (SEMI; GEO turned C_gA above)
        if kind == SEMI:
            _advance(C, cf, sf, wn0 * dt, wn1 * dt, wn2 * dt)
            if k % 1000 == 0:
                C[:, :] = _orth(C)
                P[:, :] = _orth(P)
            Cn = C
        else:
            if k % 1000 == 0:
                C[:, :] = _orth(C)
                P[:, :] = _orth(P)
            Cn = _rzl(np.cos(Om * k * dt), np.sin(Om * k * dt), _mm(G0, C))
        # true accelerometer platform at the sample end (the gimbals read the hull against it)
        if kind == SEMI:
            Pt = P
        else:
            Pt = _rzl(np.cos(Om * k * dt), np.sin(Om * k * dt), _mm(P, C))
        # ---- log velocity for damping: hull-axis velocity turned into platform axes by the gimbals
        while j_log < log_idx.shape[0] and log_idx[j_log] == i:
            ve0 = log_Ceb[j_log, 0, 0] * log_vb[j_log, 0] + log_Ceb[j_log, 0, 1] * log_vb[j_log, 1] + log_Ceb[j_log, 0, 2] * log_vb[j_log, 2]
            ve1 = log_Ceb[j_log, 1, 0] * log_vb[j_log, 0] + log_Ceb[j_log, 1, 1] * log_vb[j_log, 1] + log_Ceb[j_log, 1, 2] * log_vb[j_log, 2]
            ve2 = log_Ceb[j_log, 2, 0] * log_vb[j_log, 0] + log_Ceb[j_log, 2, 1] * log_vb[j_log, 1] + log_Ceb[j_log, 2, 2] * log_vb[j_log, 2]
            for j in range(3):
                vref[j] = Pt[0, j] * ve0 + Pt[1, j] * ve1 + Pt[2, j] * ve2
            have_vref = True
            j_log += 1
        # ---- resets: move the computer's position; the platforms stay put
        while j_res < reset_idx.shape[0] and reset_idx[j_res] == i:
            la0, lo0 = _lat_lon(Cn)
            x0, y0, z0 = _xyz(la0, lo0, h)
            x1, y1, z1 = _xyz(reset_lat[j_res], reset_lon[j_res], h)
            if (x1 - x0) ** 2 + (y1 - y0) ** 2 + (z1 - z0) ** 2 < gate_m**2:
                reset_delta[j_res, 0], reset_delta[j_res, 1], reset_delta[j_res, 2] = x0, y0, z0
                reset_delta[j_res, 3], reset_delta[j_res, 4], reset_delta[j_res, 5] = x1 - x0, y1 - y0, z1 - z0
                for j in range(3):
                    reset_delta[j_res, 6 + j] = -(Cn[j, 0] * v[0] + Cn[j, 1] * v[1] + Cn[j, 2] * v[2])
                Rr = _min_rotation(la0, lo0, reset_lat[j_res], reset_lon[j_res])
                if kind == SEMI:
                    C[:, :] = _mm(Rr, C)
                    Cn = C
                else:
                    tt = Om * k * dt
                    Rz = _rzl(np.cos(tt), np.sin(tt), np.eye(3))
                    G0[:, :] = _mm(_mtm(Rz, Rr), _mm(Rz, G0))
                    Cn = _rzl(np.cos(tt), np.sin(tt), _mm(G0, C))
                if reset_full:
                    for j in range(2):
                        v[j] = Cn[0, j] * reset_vel_e[j_res, 0] + Cn[1, j] * reset_vel_e[j_res, 1] + Cn[2, j] * reset_vel_e[j_res, 2]
                    has_prev = False
                for j in range(3):
                    reset_delta[j_res, 6 + j] += Cn[j, 0] * v[0] + Cn[j, 1] * v[1] + Cn[j, 2] * v[2]
                accepted[j_res] = True
            j_res += 1
        if (i + out_offset) % out_every == 0:
            la, lo = _lat_lon(Cn)
            x, y, z = _xyz(la, lo, h)
            out_idx[j_out] = i
            R[j_out, 0], R[j_out, 1], R[j_out, 2] = x, y, z
            for j in range(3):
                V[j_out, j] = Cn[j, 0] * v[0] + Cn[j, 1] * v[1] + Cn[j, 2] * v[2]
            Cout[j_out] = Cn
            Pout[j_out] = Pt
            j_out += 1
    sv[_H] = h
    sv[_V:_V + 3] = v
    sv[_AC] = a_corr
    sv[_RP:_RP + 3] = rp
    sv[_HP] = 1.0 if has_prev else 0.0
    sv[_RDV:_RDV + 3] = rdv
    sv[_RTH:_RTH + 3] = rth
    sv[_VR:_VR + 3] = vref
    sv[_HV] = 1.0 if have_vref else 0.0
    return out_idx, R, V, Cout, Pout, cnt_th, cnt_dv, accepted


@numba.njit(cache=True)
def run_analytic(Cpc, Pi, sv, dv_e, eg, ea, h_ref, gains, dt, k0,
                 damp_on, K1, K2, log_idx, log_vb, log_Ceb,
                 reset_idx, reset_lat, reset_lon, reset_vel_e, reset_full, gate_m,
                 q_dv, out_every, out_offset, reset_delta):
    """Advance an analytic (space-stabilised) INS through a block.

    ``Cpc`` is the computer's model of the platform C_ip (in place), ``Pi`` the true platform C_ip
    (in place), ``sv`` (ANALYTIC_SCALARS,) the ECEF position and velocity, height-loop state,
    quantiser remainders and damping reference. Other arguments and the returns are those of
    :func:`run_level` (the torquing-angle counts are zero: nothing is torqued).
    """
    n = dv_e.shape[0]
    n_out = 0
    for i in range(n):
        if (i + out_offset) % out_every == 0:
            n_out += 1
    out_idx = np.empty(n_out, np.int64)
    R = np.empty((n_out, 3))
    V = np.empty((n_out, 3))
    Cout = np.empty((n_out, 3, 3))
    Pout = np.empty((n_out, 3, 3))
    cnt_th = np.zeros((n, 3))
    cnt_dv = np.empty((n, 3))
    accepted = np.zeros(reset_idx.shape[0], np.bool_)
    k1, k2, k3 = gains[0], gains[1], gains[2]
    Om = OMEGA_IE_RADPS
    r = sv[_AR:_AR + 3].copy()
    v = sv[_AV:_AV + 3].copy()
    a_corr = sv[_AAC]
    rdv = sv[_ARDV:_ARDV + 3].copy()
    vref = sv[_AVR:_AVR + 3].copy()
    have_vref = sv[_AHV] > 0.5
    j_out = 0
    j_log = 0
    j_res = 0
    for i in range(n):
        k = k0 + i + 1
        tm = (k - 0.5) * dt
        cm, sm = np.cos(Om * tm), np.sin(Om * tm)
        # ---- physics: the platform drifts; the accelerometers read platform-axis specific force
        Pm = _rzl(cm, sm, _mm(Pi, expm_matrix(-0.5 * eg[i, 0], -0.5 * eg[i, 1], -0.5 * eg[i, 2])))
        Pi[:, :] = _mm(Pi, expm_matrix(-eg[i, 0], -eg[i, 1], -eg[i, 2]))
        meas = np.empty(3)
        for j in range(3):
            meas[j] = Pm[0, j] * dv_e[i, 0] + Pm[1, j] * dv_e[i, 1] + Pm[2, j] * dv_e[i, 2] + ea[i, j]
        dq = _quantise(meas, rdv, q_dv, cnt_dv, i)
        # ---- computer: resolve with its platform model and computed Earth rotation
        Cm = _rzl(cm, sm, Cpc)
        e0 = Cm[0, 0] * dq[0] + Cm[0, 1] * dq[1] + Cm[0, 2] * dq[2]
        e1 = Cm[1, 0] * dq[0] + Cm[1, 1] * dq[1] + Cm[1, 2] * dq[2]
        e2 = Cm[2, 0] * dq[0] + Cm[2, 1] * dq[1] + Cm[2, 2] * dq[2]
        nv0, nv1, nv2, dh, up0, up1, up2, x0, x1, x2 = ecef_velocity_step(
            r, v, e0, e1, e2, dt, h_ref[i], k2, a_corr, damp_on and have_vref, vref, K1, K2)
        tk = k * dt
        ck, sk = np.cos(Om * tk), np.sin(Om * tk)
        if damp_on and have_vref:
            # K2: rotate the platform model by -X^e in ECEF, expressed in inertial axes at t_k
            xi0, xi1 = ck * x0 - sk * x1, sk * x0 + ck * x1
            Cpc[:, :] = _mm(expm_matrix(-xi0, -xi1, -x2), Cpc)
        a_corr += k3 * dh * dt
        advance_position(r, v, nv0, nv1, nv2, dh, k1, dt, up0, up1, up2)
        if k % 1000 == 0:
            Pi[:, :] = _orth(Pi)
            Cpc[:, :] = _orth(Cpc)
        Ck = _rzl(ck, sk, Cpc)
        Pk = _rzl(ck, sk, Pi)
        while j_log < log_idx.shape[0] and log_idx[j_log] == i:
            # v_ref^e = C_ep,model C_pe,true C_eb v^b (the gimbals read the hull against the true platform)
            vb = np.empty(3)
            for a in range(3):
                vb[a] = log_Ceb[j_log, a, 0] * log_vb[j_log, 0] + log_Ceb[j_log, a, 1] * log_vb[j_log, 1] + log_Ceb[j_log, a, 2] * log_vb[j_log, 2]
            vp = np.empty(3)
            for a in range(3):
                vp[a] = Pk[0, a] * vb[0] + Pk[1, a] * vb[1] + Pk[2, a] * vb[2]
            for a in range(3):
                vref[a] = Ck[a, 0] * vp[0] + Ck[a, 1] * vp[1] + Ck[a, 2] * vp[2]
            have_vref = True
            j_log += 1
        while j_res < reset_idx.shape[0] and reset_idx[j_res] == i:
            la0, lo0, hh = _geo(r[0], r[1], r[2])
            xx, yy, zz = _xyz(reset_lat[j_res], reset_lon[j_res], hh)
            if (xx - r[0]) ** 2 + (yy - r[1]) ** 2 + (zz - r[2]) ** 2 < gate_m**2:
                for j in range(3):
                    reset_delta[j_res, j] = r[j]
                    reset_delta[j_res, 6 + j] = -v[j]
                Rr = _min_rotation(la0, lo0, reset_lat[j_res], reset_lon[j_res])
                Rz = _rzl(ck, sk, np.eye(3))
                Cpc[:, :] = _mm(_mtm(Rz, Rr), _mm(Rz, Cpc))
                vv = Rr @ v
                v[0], v[1], v[2] = vv[0], vv[1], vv[2]
                r[0], r[1], r[2] = xx, yy, zz
                if reset_full:
                    la1, lo1 = reset_lat[j_res], reset_lon[j_res]
                    u0, u1, u2 = np.cos(la1) * np.cos(lo1), np.cos(la1) * np.sin(lo1), np.sin(la1)
                    vu = v[0] * u0 + v[1] * u1 + v[2] * u2
                    ru = reset_vel_e[j_res, 0] * u0 + reset_vel_e[j_res, 1] * u1 + reset_vel_e[j_res, 2] * u2
                    v[0] = reset_vel_e[j_res, 0] - ru * u0 + vu * u0
                    v[1] = reset_vel_e[j_res, 1] - ru * u1 + vu * u1
                    v[2] = reset_vel_e[j_res, 2] - ru * u2 + vu * u2
                Ck = _rzl(ck, sk, Cpc)
                for j in range(3):
                    reset_delta[j_res, 3 + j] = r[j] - reset_delta[j_res, j]
                    reset_delta[j_res, 6 + j] += v[j]
                accepted[j_res] = True
            j_res += 1
        if (i + out_offset) % out_every == 0:
            out_idx[j_out] = i
            R[j_out] = r
            V[j_out] = v
            Cout[j_out] = Ck
            Pout[j_out] = Pk
            j_out += 1
    sv[_AR:_AR + 3] = r
    sv[_AV:_AV + 3] = v
    sv[_AAC] = a_corr
    sv[_ARDV:_ARDV + 3] = rdv
    sv[_AVR:_AVR + 3] = vref
    sv[_AHV] = 1.0 if have_vref else 0.0
    return out_idx, R, V, Cout, Pout, cnt_th, cnt_dv, accepted
