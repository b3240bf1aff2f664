"""Strapdown INS computer: ECEF-frame mechanisation of measured IMU increments.

The navigation frame is ECEF, so there is no singularity anywhere, poles included; the output
is converted to geodetic position, NED velocity and roll/pitch/true heading afterwards. Per
sample k (interval ``dt``):

* attitude: rotation vector with two-sample coning, ``phi = dth_k + dth_{k-1} x dth_k / 12``,
  and the exact Earth-rotation step ``C_es <- R_z(-Omega dt) C_es exp(phi)``;
* velocity: two-sample sculling, ``dv_b = dv_k + dth_k x dv_k / 2 + (dth_{k-1} x dv_k +
  dv_{k-1} x dth_k) / 12``, resolved with the start attitude and the first-order Earth-rotation
  term, plus gravity and Coriolis at the mid-interval state;
* position: trapezoidal integration of velocity;
* height: the vertical channel is unstable, so a third-order loop ties it to an external height
  (sea level, or a depth gauge) with a triple pole at ``-1/tau`` and the ``2 g / R`` term
  compensated.

Optional position resets replace latitude and longitude at given samples. As in platform
practice (DOMAIN.md 5.3) the INS keeps its velocity error and its tilt: velocity and attitude are
carried with the local-level frame from the old to the new position, so that only the position
error is removed and the Schuler loop (which in ECEF closes through the gravity direction at the
computed position) is not excited by the jump. A full reset also replaces the horizontal velocity
with a reference. Velocity damping from a log (DOMAIN.md 5.3) subtracts ``K1 (v - v_ref)`` from
the horizontal velocity rate and turns the computed attitude by the transport rate of
``K2 (v - v_ref)``.
"""
from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np
from numpy.typing import NDArray

from .. import frames
from ..earth import A_M, E2, OMEGA_IE_RADPS, R_MEAN_M, normal_gravity_mps2

_geo = frames.geodetic_from_xyz
_xyz = frames.xyz_from_geodetic

# state vector layout
_R, _V, _C, _DTH, _DV, _HL = 0, 3, 6, 15, 18, 21
STATE_SIZE = 23
STATE_OFFSETS = (_R, _V, _C, _DTH, _DV, _HL)
"""Where the state vector holds the ECEF position (3, m), velocity (3, m/s), attitude C_es (9, row
by row), the previous sample's angle and velocity increments (3 + 3) and the height loop's
acceleration correction (1, m/s^2), for kernels that share the state (:mod:`.lean_strapdown`)."""


@dataclass(frozen=True)
class HeightAiding:
    """External height for the vertical channel.

    Parameters
    ----------
    tau_s : float
        Time constant of the critically damped third-order loop, s.
    """

    tau_s: float = 100.0

    def gains(self) -> tuple[float, float, float]:
        """Loop gains k1 (1/s), k2 (1/s^2, with 2 g/R compensated) and k3 (1/s^3)."""
        t = self.tau_s
        ws2 = 9.81 / R_MEAN_M
        return 3.0 / t, 3.0 / t**2 + 2.0 * ws2, 1.0 / t**3


def initial_state(r_e_m: NDArray, v_e_mps: NDArray, C_es: NDArray) -> NDArray:
    """Pack an initial INS state (position, velocity, attitude; zero history and loop)."""
    x = np.zeros(STATE_SIZE)
    x[_R:_R + 3] = r_e_m
    x[_V:_V + 3] = v_e_mps
    x[_C:_C + 9] = np.asarray(C_es).reshape(9)
    return x


@numba.njit(cache=True)
def expm_entries(p0, p1, p2):
    """The nine entries (row by row) of the rotation matrix of the rotation vector ``p`` (rad),
    with no allocation: for the inner loops."""
    th2 = p0 * p0 + p1 * p1 + p2 * p2
    if th2 < 1e-12:
        a = 1.0 - th2 / 6.0
        b = 0.5 - th2 / 24.0
    else:
        th = np.sqrt(th2)
        a = np.sin(th) / th
        b = (1.0 - np.cos(th)) / th2
    return (1.0 - b * (p1 * p1 + p2 * p2), -a * p2 + b * p0 * p1, a * p1 + b * p0 * p2,
            a * p2 + b * p0 * p1, 1.0 - b * (p0 * p0 + p2 * p2), -a * p0 + b * p1 * p2,
            -a * p1 + b * p0 * p2, a * p0 + b * p1 * p2, 1.0 - b * (p0 * p0 + p1 * p1))


@numba.njit(cache=True)
def expm_matrix(p0, p1, p2):
    """The rotation matrix exp([p]x) of the rotation vector (p0, p1, p2), rad (numba)."""
    E00, E01, E02, E10, E11, E12, E20, E21, E22 = expm_entries(p0, p1, p2)
    E = np.empty((3, 3))
    E[0, 0], E[0, 1], E[0, 2] = E00, E01, E02
    E[1, 0], E[1, 1], E[1, 2] = E10, E11, E12
    E[2, 0], E[2, 1], E[2, 2] = E20, E21, E22
    return E


@numba.njit(cache=True)
def ecef_velocity_step(r, v, e0, e1, e2, dt, h_ref, k2, a_corr, damp, vref, K1, K2):
    """One ECEF velocity step shared by the ECEF computers (strapdown, analytic platform).

    ``e`` is the specific-force velocity increment in ECEF. Gravity and Coriolis are taken at the
    mid-interval state; the height loop acts along the vertical at the mid-interval position
    (``dh`` is the mid-interval height error); with ``damp``, the horizontal part of ``v - vref``
    is fed back with gain ``K1`` (1/s) and ``K2`` turns the level frame by the transport rate of
    ``K2 (v - vref)``.

    Returns
    -------
    nv0, nv1, nv2 : the new ECEF velocity, m/s.
    dh : mid-interval height error, m.
    up0, up1, up2 : the mid-interval vertical (ECEF unit vector).
    x0, x1, x2 : the ECEF rotation vector of the K2 correction over the step, rad (zero without
        damping); the caller turns its attitude model by ``exp(-x)``.
    """
    Om = OMEGA_IE_RADPS
    rm0 = r[0] + 0.5 * dt * v[0]
    rm1 = r[1] + 0.5 * dt * v[1]
    rm2 = r[2] + 0.5 * dt * v[2]
    lat, lon, h = _geo(rm0, rm1, rm2)
    cl, sl, co, so = np.cos(lat), np.sin(lat), np.cos(lon), np.sin(lon)
    up0, up1, up2 = cl * co, cl * so, sl
    g = normal_gravity_mps2(lat, h)
    gx, gy, gz = -g * up0, -g * up1, -g * up2
    vm0 = v[0] + 0.5 * (e0 + (gx + 2.0 * Om * v[1]) * dt)
    vm1 = v[1] + 0.5 * (e1 + (gy - 2.0 * Om * v[0]) * dt)
    vm2 = v[2] + 0.5 * (e2 + gz * dt)
    dh = h + 0.5 * dt * (vm0 * up0 + vm1 * up1 + vm2 * up2) - h_ref
    av = -(k2 * dh + a_corr) * dt
    nv0 = v[0] + e0 + (gx + 2.0 * Om * vm1) * dt + av * up0
    nv1 = v[1] + e1 + (gy - 2.0 * Om * vm0) * dt + av * up1
    nv2 = v[2] + e2 + gz * dt + av * up2
    x0 = x1 = x2 = 0.0
    if damp:
        d0, d1, d2 = vm0 - vref[0], vm1 - vref[1], vm2 - vref[2]
        du = d0 * up0 + d1 * up1 + d2 * up2
        d0, d1, d2 = d0 - du * up0, d1 - du * up1, d2 - du * up2
        nv0 -= K1 * d0 * dt
        nv1 -= K1 * d1 * dt
        nv2 -= K1 * d2 * dt
        dn = -sl * co * d0 - sl * so * d1 + cl * d2
        de = -so * d0 + co * d1
        w2 = 1.0 - E2 * sl * sl
        R_E = A_M / np.sqrt(w2)
        R_N = R_E * (1.0 - E2) / w2
        rn, re = K2 * de / (R_E + h), -K2 * dn / (R_N + h)
        x0 = (-sl * co * rn - so * re) * dt
        x1 = (-sl * so * rn + co * re) * dt
        x2 = (cl * rn) * dt
    return nv0, nv1, nv2, dh, up0, up1, up2, x0, x1, x2


@numba.njit(cache=True)
def advance_position(r, v, nv0, nv1, nv2, dh, k1, dt, up0, up1, up2):
    """Trapezoidal position step with the height loop's position feedback; sets ``v`` to ``nv`` (in place)."""
    r[0] += 0.5 * (v[0] + nv0) * dt - k1 * dh * dt * up0
    r[1] += 0.5 * (v[1] + nv1) * dt - k1 * dh * dt * up1
    r[2] += 0.5 * (v[2] + nv2) * dt - k1 * dh * dt * up2
    v[0], v[1], v[2] = nv0, nv1, nv2


@numba.njit(cache=True)
def run_kernel(x, dth, dv, dt, h_ref, gains, reset_idx, reset_lat, reset_lon, reset_gate_m, out_every, out_offset,
               reset_vel_e, reset_full, damp_on, K1, K2, log_idx, log_vb, log_Csb, vref_state):
    """Advance the state ``x`` (in place) through a block of increments: :func:`run_kernel_resets`
    without the record of the corrections the resets applied (same arguments and returns)."""
    return run_kernel_resets(x, dth, dv, dt, h_ref, gains, reset_idx, reset_lat, reset_lon, reset_gate_m, out_every,
                             out_offset, reset_vel_e, reset_full, damp_on, K1, K2, log_idx, log_vb, log_Csb,
                             vref_state, np.zeros((reset_idx.shape[0], 9)))


@numba.njit(cache=True)
def run_kernel_resets(x, dth, dv, dt, h_ref, gains, reset_idx, reset_lat, reset_lon, reset_gate_m, out_every,
                      out_offset, reset_vel_e, reset_full, damp_on, K1, K2, log_idx, log_vb, log_Csb, vref_state,
                      reset_delta):
    """Advance the state ``x`` (in place) through a block of increments.

    Parameters
    ----------
    x : (STATE_SIZE,) state, updated in place.
    dth, dv : (n, 3) measured increments, rad and m/s, sensor axes.
    dt : float, sample interval, s.
    h_ref : (n,) external height reference at each sample end, m.
    gains : (3,) height-loop gains; all zero disables the loop.
    reset_idx : (m,) sample indices (within the block, sorted) after which to reset position.
    reset_lat, reset_lon : (m,) reset latitude and longitude, rad.
    reset_gate_m : float, a reset farther than this from the INS position is refused, m.
    out_every : int, output decimation; outputs after samples with (i + out_offset) % out_every == 0.
    out_offset : int
    reset_vel_e : (m, 3) ECEF velocity references of the resets; reset_full : bool, a full reset
        also replaces the horizontal velocity.
    damp_on : bool; K1 (1/s), K2 velocity-damping gains (DOMAIN.md 5.3): the horizontal velocity
        rate gets ``-K1 (v - v_ref)`` and the attitude is turned by the transport rate of
        ``K2 (v - v_ref)``.
    log_idx : (l,) sample indices after which a log velocity arrives; log_vb (l, 3) hull-axis
        log velocity; log_Csb (l, 3, 3) hull -> sensor rotation then.
    vref_state : (4,) the held damping reference (ECEF, m/s) and a validity flag; in place.
    reset_delta : (m, 9) in place: for each applied reset, the ECEF position before it (m), the
        position correction (after minus before, m) and the velocity correction (m/s), all ECEF;
        rows of refused resets are left alone.

    Returns
    -------
    out_idx : (k,) sample indices of the outputs.
    R, V : (k, 3) ECEF position (m) and velocity (m/s).
    C : (k, 3, 3) attitude C_es.
    accepted : (m,) bool, which resets were applied.
    """
    n = dth.shape[0]
    n_out = 0
    for i in range(n):
        if (i + out_offset) % out_every == 0:
            n_out += 1
    out_idx = np.empty(n_out, np.int64)
    R = np.empty((n_out, 3))
    V = np.empty((n_out, 3))
    Cout = np.empty((n_out, 3, 3))
    k1, k2, k3 = gains[0], gains[1], gains[2]
    Om = OMEGA_IE_RADPS
    cw, sw = np.cos(Om * dt), np.sin(Om * dt)
    r = x[_R:_R + 3].copy()
    v = x[_V:_V + 3].copy()
    C = x[_C:_C + 9].copy().reshape(3, 3)
    pth = x[_DTH:_DTH + 3].copy()
    pdv = x[_DV:_DV + 3].copy()
    a_corr = x[_HL]
    j_out = 0
    j_res = 0
    j_log = 0
    accepted = np.zeros(reset_idx.shape[0], np.bool_)
    vref = vref_state[0:3].copy()
    have_vref = vref_state[3] > 0.5
    for i in range(n):
        t0, t1, t2 = dth[i, 0], dth[i, 1], dth[i, 2]
        u0, u1, u2 = dv[i, 0], dv[i, 1], dv[i, 2]
        # coning-compensated rotation vector
        ph0 = t0 + (pth[1] * t2 - pth[2] * t1) / 12.0
        ph1 = t1 + (pth[2] * t0 - pth[0] * t2) / 12.0
        ph2 = t2 + (pth[0] * t1 - pth[1] * t0) / 12.0
        # rotation + sculling compensated velocity increment in sensor axes
        w0 = u0 + 0.5 * (t1 * u2 - t2 * u1) + ((pth[1] * u2 - pth[2] * u1) + (pdv[1] * t2 - pdv[2] * t1)) / 12.0
        w1 = u1 + 0.5 * (t2 * u0 - t0 * u2) + ((pth[2] * u0 - pth[0] * u2) + (pdv[2] * t0 - pdv[0] * t2)) / 12.0
        w2 = u2 + 0.5 * (t0 * u1 - t1 * u0) + ((pth[0] * u1 - pth[1] * u0) + (pdv[0] * t1 - pdv[1] * t0)) / 12.0
        # to ECEF with the start attitude, plus the first-order Earth-rotation term
        e0 = C[0, 0] * w0 + C[0, 1] * w1 + C[0, 2] * w2
        e1 = C[1, 0] * w0 + C[1, 1] * w1 + C[1, 2] * w2
        e2 = C[2, 0] * w0 + C[2, 1] * w1 + C[2, 2] * w2
        c0 = C[0, 0] * u0 + C[0, 1] * u1 + C[0, 2] * u2
        c1 = C[1, 0] * u0 + C[1, 1] * u1 + C[1, 2] * u2
        e0 += 0.5 * Om * dt * c1
        e1 -= 0.5 * Om * dt * c0
        nv0, nv1, nv2, dh, up0, up1, up2, x0, x1, x2 = ecef_velocity_step(
            r, v, e0, e1, e2, dt, h_ref[i], k2, a_corr, damp_on and have_vref, vref, K1, K2)
        if damp_on and have_vref:
            C = expm_matrix(-x0, -x1, -x2) @ C
        a_corr += k3 * dh * dt
        advance_position(r, v, nv0, nv1, nv2, dh, k1, dt, up0, up1, up2)
        # attitude
        E = expm_matrix(ph0, ph1, ph2)
        M = C @ E
        for c in range(3):
            a0, a1 = M[0, c], M[1, c]
            C[0, c] = cw * a0 + sw * a1
            C[1, c] = -sw * a0 + cw * a1
            C[2, c] = M[2, c]
        if i % 1000 == 999:  # re-orthonormalise (first-order correction)
            C = 1.5 * C - 0.5 * (C @ C.T) @ C
        pth[0], pth[1], pth[2] = t0, t1, t2
        pdv[0], pdv[1], pdv[2] = u0, u1, u2
        # position reset
        while j_res < reset_idx.shape[0] and reset_idx[j_res] == i:
            la0, lo0, hh = _geo(r[0], r[1], r[2])
            xx, yy, zz = _xyz(reset_lat[j_res], reset_lon[j_res], hh)
            if (xx - r[0]) ** 2 + (yy - r[1]) ** 2 + (zz - r[2]) ** 2 < reset_gate_m**2:
                for j in range(3):
                    reset_delta[j_res, j] = r[j]
                    reset_delta[j_res, 6 + j] = -v[j]
                # carry velocity and attitude with the local-level frame from the old to the new
                # position: the INS keeps its velocity error and its tilt relative to its own
                # level (the Schuler-loop state), and only the position error is removed
                a0, a1, a2 = np.cos(la0) * np.cos(lo0), np.cos(la0) * np.sin(lo0), np.sin(la0)
                la1, lo1 = reset_lat[j_res], reset_lon[j_res]
                b0, b1, b2 = np.cos(la1) * np.cos(lo1), np.cos(la1) * np.sin(lo1), np.sin(la1)
                ax0, ax1, ax2 = a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0
                sn = np.sqrt(ax0 * ax0 + ax1 * ax1 + ax2 * ax2)
                if sn > 0.0:
                    ang = np.arctan2(sn, a0 * b0 + a1 * b1 + a2 * b2) / sn
                    Rr = expm_matrix(ax0 * ang, ax1 * ang, ax2 * ang)
                    C = Rr @ C
                    vv = Rr @ v
                    v[0], v[1], v[2] = vv[0], vv[1], vv[2]
                r[0], r[1], r[2] = xx, yy, zz
                if reset_full:
                    la1, lo1 = reset_lat[j_res], reset_lon[j_res]
                    q0, q1, q2 = np.cos(la1) * np.cos(lo1), np.cos(la1) * np.sin(lo1), np.sin(la1)
                    vu = v[0] * q0 + v[1] * q1 + v[2] * q2
                    ru = reset_vel_e[j_res, 0] * q0 + reset_vel_e[j_res, 1] * q1 + reset_vel_e[j_res, 2] * q2
                    v[0] = reset_vel_e[j_res, 0] + (vu - ru) * q0
                    v[1] = reset_vel_e[j_res, 1] + (vu - ru) * q1
                    v[2] = reset_vel_e[j_res, 2] + (vu - ru) * q2
                for j in range(3):
                    reset_delta[j_res, 3 + j] = r[j] - reset_delta[j_res, j]
                    reset_delta[j_res, 6 + j] += v[j]
                accepted[j_res] = True
            j_res += 1
        while j_log < log_idx.shape[0] and log_idx[j_log] == i:
            # hull-axis log velocity -> sensor axes -> ECEF with the computed attitude
            vs = log_Csb[j_log] @ log_vb[j_log]
            ve = C @ vs
            vref[0], vref[1], vref[2] = ve[0], ve[1], ve[2]
            have_vref = True
            j_log += 1
        if (i + out_offset) % out_every == 0:
            out_idx[j_out] = i
            R[j_out] = r
            V[j_out] = v
            Cout[j_out] = C
            j_out += 1
    x[_R:_R + 3] = r
    x[_V:_V + 3] = v
    x[_C:_C + 9] = C.reshape(9)
    x[_DTH:_DTH + 3] = pth
    x[_DV:_DV + 3] = pdv
    x[_HL] = a_corr
    vref_state[0:3] = vref
    vref_state[3] = 1.0 if have_vref else 0.0
    return out_idx, R, V, Cout, accepted
