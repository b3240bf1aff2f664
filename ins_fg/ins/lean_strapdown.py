"""The smoother's dead reckoning: the strapdown mechanisation of :mod:`.strapdown`, lean.

:func:`dead_reckon_kernel` advances the same kernel state as :func:`.strapdown.run_kernel`
(:data:`.strapdown.STATE_SIZE`: position, velocity, attitude, the previous sample for coning and
sculling, the height loop's acceleration correction) through a block of raw increments with the
same ECEF mechanisation and the same height loop, so its track equals ``run_kernel``'s (with no
resets, no damping, output every sample) to round-off. What it leaves out is what the smoother's
forward filter does not need, and what made ``run_kernel`` cost 0.58 us a sample there:

* the IMU errors are removed on the fly, ``(dth / rep - b_g dt) / (1 + sf_g)`` and the same for
  ``dv``, with no corrected copy of the sample arrays; the samples may be float32 or float64;
* a sample that bridges a gap (``rep > 1`` nominal intervals) is integrated as ``rep`` samples of
  ``1 / rep`` of it, without expanding the arrays;
* the state is recorded only after the samples asked for (the nodes, the aids), not every sample;
* no position resets, no velocity damping, no 3 x 3 temporaries: the attitude is held in nine
  scalars, and the rotation of each step is a series where it is exact to round-off.
"""
from __future__ import annotations

import numba
import numpy as np

from ..earth import A_M, B_M, E2, EP2, F, OMEGA_IE_RADPS, normal_gravity_from_sin2
from .strapdown import STATE_OFFSETS

_R, _V, _C, _DTH, _DV, _HL = STATE_OFFSETS

ROTATION_SERIES_MAX_RAD2 = 1e-4
"""Below this squared step angle (rad^2, a step of 0.01 rad) the rotation's coefficients
``sin(th)/th`` and ``(1 - cos(th))/th^2`` are taken from their series to the ``th^6`` term, whose
first omitted term is below 3e-22: equal to the trigonometric form to round-off."""
WARM_START_MAX_M = 0.25
"""The latitude of a step's mid-interval position is refined from the previous step's (one
Bowring pass, :func:`level_frame`) when the step moves less than this (m: 1/25 000 000 of the
Earth's radius, 4e-8 rad, so the pass leaves an error below 1e-17 rad); else it is computed
afresh. A ship at up to 48 kn logged at 100 Hz always takes the warm start."""


@numba.njit(cache=True)
def _rotation_coefficients(th2):
    """``sin(th)/th`` and ``(1 - cos(th))/th^2`` of the squared angle ``th2`` (rad^2)."""
    if th2 < ROTATION_SERIES_MAX_RAD2:
        a = 1.0 - th2 / 6.0 * (1.0 - th2 / 20.0 * (1.0 - th2 / 42.0))
        b = 0.5 - th2 / 24.0 * (1.0 - th2 / 30.0 * (1.0 - th2 / 56.0))
        return a, b
    th = np.sqrt(th2)
    return np.sin(th) / th, (1.0 - np.cos(th)) / th2


@numba.njit(cache=True)
def _normalised(a, b):
    """``(a, b) / |(a, b)|``: the sine and cosine of ``atan2(a, b)`` without the angle."""
    s = np.sqrt(a * a + b * b)
    if s == 0.0:
        return 0.0, 1.0
    return a / s, b / s


@numba.njit(cache=True)
def _bowring_pass(p, z, sl, cl):
    """One refinement pass of Bowring's method: the sine and cosine of the geodetic latitude of
    the ECEF point at distance ``p`` (m) from the axis and height ``z`` (m) above the equator
    plane, from those (``sl``, ``cl``) of an estimate of it."""
    sb, cb = _normalised((1.0 - F) * sl, cl)
    return _normalised(z + EP2 * B_M * sb * sb * sb, p - E2 * A_M * cb * cb * cb)


@numba.njit(cache=True)
def level_frame(x, y, z, sl0, cl0, warm):
    """The sines and cosines of geodetic latitude and longitude, and the height (m), of an ECEF
    position (m), with no trigonometric call.

    Cold (``warm`` False): :func:`ins_fg.frames.geodetic_from_xyz` (Bowring's parametric start
    and two refinement passes) computed on the sines and cosines themselves, equal to it to
    round-off. Warm: one refinement pass from the latitude whose sine and cosine are ``sl0``,
    ``cl0``; its error is about 0.005 times the square of that latitude's error, below 1e-17 rad
    for a start within :data:`WARM_START_MAX_M` (see :func:`dead_reckon_kernel`). At the pole the
    longitude is 0, as ``atan2(0, 0)``.

    Returns
    -------
    sin_lat, cos_lat, sin_lon, cos_lon, h_m
    """
    p = np.sqrt(x * x + y * y)
    so, co = _normalised(y, x)
    if warm:
        sl, cl = _bowring_pass(p, z, sl0, cl0)
    else:
        sb, cb = _normalised(z * A_M, p * B_M)
        sl, cl = _normalised(z + EP2 * B_M * sb * sb * sb, p - E2 * A_M * cb * cb * cb)
        for _ in range(2):
            sl, cl = _bowring_pass(p, z, sl, cl)
    h = p * cl + z * sl - A_M * np.sqrt(1.0 - E2 * sl * sl)
    return sl, cl, so, co, h


@numba.njit(cache=True)
def dead_reckon_kernel(x, dth, dv, rep, bias6, sf6, dt, h_ref, h_offset, gains, out_at, R, V, C_out):
    """Advance the strapdown state ``x`` (in place) through raw increments, IMU errors removed.

    Parameters
    ----------
    x : (STATE_SIZE,) float64, the kernel state of :mod:`.strapdown`, updated in place.
    dth, dv : (n, 3) float32 or float64, measured angle (rad) and velocity (m/s) increments,
        sensor axes, as logged.
    rep : (n,) int64, the nominal sample intervals each sample covers (> 1 after a gap), or
        empty (every sample one interval).
    bias6 : (6,) accelerometer bias (m/s^2) then gyro bias (rad/s), removed as ``b dt`` per
        nominal interval.
    sf6 : (6,) gyro then accelerometer scale-factor errors (dimensionless), removed by dividing
        by ``1 + sf``.
    dt : float, nominal sample interval, s.
    h_ref : (n,) external height reference per sample (m), or empty (zero); ``h_offset`` (m) is
        added to it (the sea-surface height).
    gains : (3,) height-loop gains (:meth:`.strapdown.HeightAiding.gains`); all zero: free.
    out_at : (m,) int64, sorted sample indices (within the block) after which the state is
        recorded (after the last of its ``rep`` steps).
    R, V : (m, 3) float64, filled with ECEF position (m) and velocity (m/s) there.
    C_out : (m, 3, 3) float64, filled with the attitude C_es there.

    Notes
    -----
    The attitude is re-orthonormalised after every 1000th step of the block (counting a bridged
    sample's steps), as :func:`.strapdown.run_kernel` does.
    """
    n = dth.shape[0]
    has_rep = rep.shape[0] > 0
    has_h = h_ref.shape[0] > 0
    k1, k2, k3 = gains[0], gains[1], gains[2]
    Om = OMEGA_IE_RADPS
    cw, sw = np.cos(Om * dt), np.sin(Om * dt)
    ba0, ba1, ba2 = bias6[0] * dt, bias6[1] * dt, bias6[2] * dt
    bg0, bg1, bg2 = bias6[3] * dt, bias6[4] * dt, bias6[5] * dt
    sg0, sg1, sg2 = 1.0 + sf6[0], 1.0 + sf6[1], 1.0 + sf6[2]
    sa0, sa1, sa2 = 1.0 + sf6[3], 1.0 + sf6[4], 1.0 + sf6[5]
    r0, r1, r2 = x[_R + 0], x[_R + 1], x[_R + 2]
    v0, v1, v2 = x[_V + 0], x[_V + 1], x[_V + 2]
    C00, C01, C02 = x[_C + 0], x[_C + 1], x[_C + 2]
    C10, C11, C12 = x[_C + 3], x[_C + 4], x[_C + 5]
    C20, C21, C22 = x[_C + 6], x[_C + 7], x[_C + 8]
    p0, p1, p2 = x[_DTH + 0], x[_DTH + 1], x[_DTH + 2]
    q0, q1, q2 = x[_DV + 0], x[_DV + 1], x[_DV + 2]
    a_corr = x[_HL]
    sl, cl, have_lat = 0.0, 1.0, False
    dt2, warm2 = dt * dt, WARM_START_MAX_M * WARM_START_MAX_M
    step = 0
    j_out = 0
    m_out = out_at.shape[0]
    for i in range(n):
        m = rep[i] if has_rep else 1
        fm = float(m)
        t0 = (dth[i, 0] / fm - bg0) / sg0
        t1 = (dth[i, 1] / fm - bg1) / sg1
        t2 = (dth[i, 2] / fm - bg2) / sg2
        u0 = (dv[i, 0] / fm - ba0) / sa0
        u1 = (dv[i, 1] / fm - ba1) / sa1
        u2 = (dv[i, 2] / fm - ba2) / sa2
        h_i = (h_ref[i] if has_h else 0.0) + h_offset
        for _ in range(m):
            # coning-compensated rotation vector
            ph0 = t0 + (p1 * t2 - p2 * t1) / 12.0
            ph1 = t1 + (p2 * t0 - p0 * t2) / 12.0
            ph2 = t2 + (p0 * t1 - p1 * t0) / 12.0
            # rotation + sculling compensated velocity increment in sensor axes
            w0 = u0 + 0.5 * (t1 * u2 - t2 * u1) + ((p1 * u2 - p2 * u1) + (q1 * t2 - q2 * t1)) / 12.0
            w1 = u1 + 0.5 * (t2 * u0 - t0 * u2) + ((p2 * u0 - p0 * u2) + (q2 * t0 - q0 * t2)) / 12.0
            w2 = u2 + 0.5 * (t0 * u1 - t1 * u0) + ((p0 * u1 - p1 * u0) + (q0 * t1 - q1 * t0)) / 12.0
            # to ECEF with the start attitude, plus the first-order Earth-rotation term
            e0 = C00 * w0 + C01 * w1 + C02 * w2
            e1 = C10 * w0 + C11 * w1 + C12 * w2
            e2 = C20 * w0 + C21 * w1 + C22 * w2
            c0 = C00 * u0 + C01 * u1 + C02 * u2
            c1 = C10 * u0 + C11 * u1 + C12 * u2
            e0 += 0.5 * Om * dt * c1
            e1 -= 0.5 * Om * dt * c0
            # velocity: gravity and Coriolis at the mid-interval state, the height loop along the
            # mid-interval vertical (:func:`.strapdown.ecef_velocity_step` without damping)
            warm = have_lat and (v0 * v0 + v1 * v1 + v2 * v2) * dt2 < warm2
            sl, cl, so, co, h = level_frame(r0 + 0.5 * dt * v0, r1 + 0.5 * dt * v1, r2 + 0.5 * dt * v2, sl, cl, warm)
            have_lat = True
            up0, up1, up2 = cl * co, cl * so, sl
            g = normal_gravity_from_sin2(sl * sl, h)
            gx, gy, gz = -g * up0, -g * up1, -g * up2
            vm0 = v0 + 0.5 * (e0 + (gx + 2.0 * Om * v1) * dt)
            vm1 = v1 + 0.5 * (e1 + (gy - 2.0 * Om * v0) * dt)
            vm2 = v2 + 0.5 * (e2 + gz * dt)
            dh = h + 0.5 * dt * (vm0 * up0 + vm1 * up1 + vm2 * up2) - h_i
            av = -(k2 * dh + a_corr) * dt
            nv0 = v0 + e0 + (gx + 2.0 * Om * vm1) * dt + av * up0
            nv1 = v1 + e1 + (gy - 2.0 * Om * vm0) * dt + av * up1
            nv2 = v2 + e2 + gz * dt + av * up2
            a_corr += k3 * dh * dt
            # position: trapezoidal, with the height loop's feedback (:func:`.strapdown.advance_position`)
            r0 += 0.5 * (v0 + nv0) * dt - k1 * dh * dt * up0
            r1 += 0.5 * (v1 + nv1) * dt - k1 * dh * dt * up1
            r2 += 0.5 * (v2 + nv2) * dt - k1 * dh * dt * up2
            v0, v1, v2 = nv0, nv1, nv2
            # attitude: C <- R_z(-Omega dt) C exp(phi)
            a, b = _rotation_coefficients(ph0 * ph0 + ph1 * ph1 + ph2 * ph2)
            E00, E01, E02 = 1.0 - b * (ph1 * ph1 + ph2 * ph2), -a * ph2 + b * ph0 * ph1, a * ph1 + b * ph0 * ph2
            E10, E11, E12 = a * ph2 + b * ph0 * ph1, 1.0 - b * (ph0 * ph0 + ph2 * ph2), -a * ph0 + b * ph1 * ph2
            E20, E21, E22 = -a * ph1 + b * ph0 * ph2, a * ph0 + b * ph1 * ph2, 1.0 - b * (ph0 * ph0 + ph1 * ph1)
            M00 = C00 * E00 + C01 * E10 + C02 * E20
            M01 = C00 * E01 + C01 * E11 + C02 * E21
            M02 = C00 * E02 + C01 * E12 + C02 * E22
            M10 = C10 * E00 + C11 * E10 + C12 * E20
            M11 = C10 * E01 + C11 * E11 + C12 * E21
            M12 = C10 * E02 + C11 * E12 + C12 * E22
            C20, C21, C22 = (C20 * E00 + C21 * E10 + C22 * E20, C20 * E01 + C21 * E11 + C22 * E21,
                             C20 * E02 + C21 * E12 + C22 * E22)
            C00, C01, C02 = cw * M00 + sw * M10, cw * M01 + sw * M11, cw * M02 + sw * M12
            C10, C11, C12 = -sw * M00 + cw * M10, -sw * M01 + cw * M11, -sw * M02 + cw * M12
            if step % 1000 == 999:  # re-orthonormalise (first-order correction): C <- 1.5 C - 0.5 (C C^T) C
                S00 = C00 * C00 + C01 * C01 + C02 * C02
                S01 = C00 * C10 + C01 * C11 + C02 * C12
                S02 = C00 * C20 + C01 * C21 + C02 * C22
                S11 = C10 * C10 + C11 * C11 + C12 * C12
                S12 = C10 * C20 + C11 * C21 + C12 * C22
                S22 = C20 * C20 + C21 * C21 + C22 * C22
                N00 = 1.5 * C00 - 0.5 * (S00 * C00 + S01 * C10 + S02 * C20)
                N01 = 1.5 * C01 - 0.5 * (S00 * C01 + S01 * C11 + S02 * C21)
                N02 = 1.5 * C02 - 0.5 * (S00 * C02 + S01 * C12 + S02 * C22)
                N10 = 1.5 * C10 - 0.5 * (S01 * C00 + S11 * C10 + S12 * C20)
                N11 = 1.5 * C11 - 0.5 * (S01 * C01 + S11 * C11 + S12 * C21)
                N12 = 1.5 * C12 - 0.5 * (S01 * C02 + S11 * C12 + S12 * C22)
                N20 = 1.5 * C20 - 0.5 * (S02 * C00 + S12 * C10 + S22 * C20)
                N21 = 1.5 * C21 - 0.5 * (S02 * C01 + S12 * C11 + S22 * C21)
                N22 = 1.5 * C22 - 0.5 * (S02 * C02 + S12 * C12 + S22 * C22)
                C00, C01, C02, C10, C11, C12, C20, C21, C22 = N00, N01, N02, N10, N11, N12, N20, N21, N22
            p0, p1, p2 = t0, t1, t2
            q0, q1, q2 = u0, u1, u2
            step += 1
        while j_out < m_out and out_at[j_out] == i:
            R[j_out, 0], R[j_out, 1], R[j_out, 2] = r0, r1, r2
            V[j_out, 0], V[j_out, 1], V[j_out, 2] = v0, v1, v2
            C_out[j_out, 0, 0], C_out[j_out, 0, 1], C_out[j_out, 0, 2] = C00, C01, C02
            C_out[j_out, 1, 0], C_out[j_out, 1, 1], C_out[j_out, 1, 2] = C10, C11, C12
            C_out[j_out, 2, 0], C_out[j_out, 2, 1], C_out[j_out, 2, 2] = C20, C21, C22
            j_out += 1
    x[_R + 0], x[_R + 1], x[_R + 2] = r0, r1, r2
    x[_V + 0], x[_V + 1], x[_V + 2] = v0, v1, v2
    x[_C + 0], x[_C + 1], x[_C + 2] = C00, C01, C02
    x[_C + 3], x[_C + 4], x[_C + 5] = C10, C11, C12
    x[_C + 6], x[_C + 7], x[_C + 8] = C20, C21, C22
    x[_DTH + 0], x[_DTH + 1], x[_DTH + 2] = p0, p1, p2
    x[_DV + 0], x[_DV + 1], x[_DV + 2] = q0, q1, q2
    x[_HL] = a_corr
    return j_out
