"""IMU preintegration factor for long voyages, in the Earth-fixed (ECEF) frame.

Why not GTSAM's ``ImuFactor`` with ``omegaCoriolis`` as it stands? Three measured or derived
pitfalls (DOMAIN.md section 7, and one more found here):

1. ``n_gravity`` must be gravitation (the wheel adds the centrifugal term itself), and it is one
   constant per factor, with no derivative with respect to position. The gravity gradient
   (``-g/R`` horizontally) is what closes the Schuler loop; without its Jacobian a Gauss-Newton
   step that moves the track by kilometres gets the Schuler dynamics wrong.
2. The preintegration resolves each specific-force sample with the attitude at the *start* of
   the sample: a bias of ``(dt/2) w x f``.
3. The Earth-rate correction is *added* to the preintegrated rotation vector in the tangent
   space, ``R_i Exp(log dR - R_i^T Omega dt)``, instead of composed with it. For a ship whose
   rolling turns it 0.1 rad within a 10 s node interval the difference, about
   ``|log dR| |Omega dt| / 2 = 4e-5 rad`` per factor, is larger than a navigation-grade tilt.

So this module keeps GTSAM's preintegration (``gtsam.PreintegratedImuMeasurementsManifold``:
the increments, the first-order noise covariance and the bias Jacobians), computed by a numba
kernel that performs the same sums (:func:`preintegrate_span`, equal to GTSAM's to rounding,
``tests/test_preintegration_kernel.py``; ``method="gtsam"`` runs GTSAM itself), and computes
the factor's residual itself, exactly, in an inertial frame: the ECEF frame frozen at
the start time ``t_i`` of each factor. With ``E = R_z(Omega tau)`` (the Earth's rotation over
``tau = t_j - t_i``, taking ECEF coordinates at ``t_j`` to those at ``t_i``):

* rotation: ``C_eb(t_j) = E^T C_eb(t_i) dR``, residual ``log(dR^T C_i^T E C_j)``;
* inertial velocity ``u = v + Omega x r``: ``E u_j = u_i + Gamma_v + C_i dV``;
* inertial position: ``E r_j = r_i + u_i tau + Gamma_p + C_i dP``;

where ``Gamma_v = tau (G_i + E G_j) / 2`` and ``Gamma_p = tau^2 (G_i / 3 + E G_j / 6)`` are the
single and double integrals of gravitation ``G`` (``frames.gravitation_ecef``) along the
segment, linear in time between the two nodes' values. The Jacobians carry the gravity
gradient. Pitfall 2 is removed before GTSAM sees the data: the raw increments are combined
(two-sample coning and sculling) into super-samples whose velocity increment is resolved
exactly in the super-sample's start frame, so GTSAM's start-of-sample resolution is exact.

State tangent (``NAV_DIM = 9``), the smoother's convention: ``[dtheta_b, dr_e, dv_e]`` with
``C_eb <- C_eb exp(dtheta_b)``, ``r_e <- r_e + dr_e``, ``v_e <- v_e + dv_e``. Residual order
``[theta, p, v]``, the order of GTSAM's ``preintMeasCov``. Bias order ``[accel, gyro]``, the order
of ``gtsam.imuBias.ConstantBias``.
"""
from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np
from numpy.typing import NDArray

from ins_fg import frames
from ins_fg.earth import GM_M3PS2, OMEGA_IE_RADPS
from ins_fg.ins.strapdown import expm_entries
from ins_fg.rotations import exp_so3, jr_inv, log_so3, skew

NAV_DIM = 9
OMEGA_E = np.array([0.0, 0.0, OMEGA_IE_RADPS])


@numba.njit(cache=True, inline="always")
def _cross(a0, a1, a2, b0, b1, b2):
    return a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0


@numba.njit(cache=True)
def _supersample_kernel(dth, dv, seg_start, seg_end):
    """Combine raw increments ``[seg_start[k], seg_end[k])`` into one rotation vector and one
    velocity increment resolved in the segment's start frame (two-sample coning and sculling)."""
    n = len(seg_start)
    th_out = np.zeros((n, 3))
    v_out = np.zeros((n, 3))
    C = np.empty((3, 3))
    T = np.empty((3, 3))
    for k in range(n):
        C[:, :] = 0.0
        C[0, 0] = C[1, 1] = C[2, 2] = 1.0
        vs0 = vs1 = vs2 = 0.0
        # the coning and sculling terms couple to the previous raw sample, if any
        j = seg_start[k] - 1 if seg_start[k] > 0 else seg_start[k]
        p0, p1, p2 = dth[j, 0], dth[j, 1], dth[j, 2]
        q0, q1, q2 = dv[j, 0], dv[j, 1], dv[j, 2]
        for i in range(seg_start[k], seg_end[k]):
            a0, a1, a2 = dth[i, 0], dth[i, 1], dth[i, 2]
            b0, b1, b2 = dv[i, 0], dv[i, 1], dv[i, 2]
            x0, x1, x2 = _cross(a0, a1, a2, b0, b1, b2)
            y0, y1, y2 = _cross(p0, p1, p2, b0, b1, b2)
            z0, z1, z2 = _cross(q0, q1, q2, a0, a1, a2)
            s0 = b0 + 0.5 * x0 + (y0 + z0) / 12.0
            s1 = b1 + 0.5 * x1 + (y1 + z1) / 12.0
            s2 = b2 + 0.5 * x2 + (y2 + z2) / 12.0
            vs0 += C[0, 0] * s0 + C[0, 1] * s1 + C[0, 2] * s2
            vs1 += C[1, 0] * s0 + C[1, 1] * s1 + C[1, 2] * s2
            vs2 += C[2, 0] * s0 + C[2, 1] * s1 + C[2, 2] * s2
            c0, c1, c2 = _cross(p0, p1, p2, a0, a1, a2)
            f0, f1, f2 = a0 + c0 / 12.0, a1 + c1 / 12.0, a2 + c2 / 12.0
            E00, E01, E02, E10, E11, E12, E20, E21, E22 = expm_entries(f0, f1, f2)
            for r in range(3):
                T[r, 0] = C[r, 0] * E00 + C[r, 1] * E10 + C[r, 2] * E20
                T[r, 1] = C[r, 0] * E01 + C[r, 1] * E11 + C[r, 2] * E21
                T[r, 2] = C[r, 0] * E02 + C[r, 1] * E12 + C[r, 2] * E22
            C[:, :] = T
            p0, p1, p2 = a0, a1, a2
            q0, q1, q2 = b0, b1, b2
        tr = min(max((C[0, 0] + C[1, 1] + C[2, 2] - 1.0) / 2.0, -1.0), 1.0)
        w0, w1, w2 = C[2, 1] - C[1, 2], C[0, 2] - C[2, 0], C[1, 0] - C[0, 1]
        sn = 0.5 * np.sqrt(w0 * w0 + w1 * w1 + w2 * w2)
        ang = np.arctan2(sn, tr)
        sc = 0.5 if sn < 1e-12 else ang / (2.0 * sn)
        th_out[k, 0], th_out[k, 1], th_out[k, 2] = sc * w0, sc * w1, sc * w2
        v_out[k, 0], v_out[k, 1], v_out[k, 2] = vs0, vs1, vs2
    return th_out, v_out


def supersample(dth_rad: NDArray, dv_mps: NDArray, seg_start: NDArray, seg_end: NDArray) -> tuple[NDArray, NDArray]:
    """Combine raw IMU increments into super-samples.

    Parameters
    ----------
    dth_rad, dv_mps : (n, 3) raw angle and velocity increments, sensor axes, rad and m/s.
    seg_start, seg_end : (m,) int, each super-sample spans raw samples ``[seg_start, seg_end)``.

    Returns
    -------
    dtheta_rad : (m, 3) rotation vector of each super-sample (start frame to end frame).
    dv_mps : (m, 3) velocity increment of each super-sample, resolved in its start frame.

    The raw increments may be any array-like whose ``[a:b]`` slices are float arrays (a
    :class:`ins_fg.io.mcap_log.QuantizedArray`, the log's counts): they are read
    :data:`SUPERSAMPLE_SPAN` samples at a time, so no float64 copy of a whole record is made.
    The super-samples are the same, bit for bit, however the record is cut.
    """
    s0 = np.asarray(seg_start, np.int64)
    s1 = np.asarray(seg_end, np.int64)
    ordered = len(s0) < 2 or (np.all(np.diff(s0) >= 0) and np.all(np.diff(s1) >= 0))
    if (isinstance(dth_rad, np.ndarray) and isinstance(dv_mps, np.ndarray)) or not ordered:
        return _supersample_kernel(np.ascontiguousarray(dth_rad, float), np.ascontiguousarray(dv_mps, float), s0, s1)
    th_out, v_out = np.zeros((len(s0), 3)), np.zeros((len(s0), 3))
    k = 0
    while k < len(s0):
        # super-samples k .. j - 1, whose raw samples (and the one before the first, which the
        # coning and sculling terms use) fit in one span
        lo = max(int(s0[k]) - 1, 0)
        j = int(np.searchsorted(s1, lo + SUPERSAMPLE_SPAN, side="right"))
        j = max(j, k + 1)
        hi = int(s1[k:j].max())
        th = np.ascontiguousarray(dth_rad[lo:hi], float)
        dv = np.ascontiguousarray(dv_mps[lo:hi], float)
        th_out[k:j], v_out[k:j] = _supersample_kernel(th, dv, s0[k:j] - lo, s1[k:j] - lo)
        k = j
    return th_out, v_out


SUPERSAMPLE_SPAN = 1 << 20
"""Raw samples :func:`supersample` converts and combines at a time (longer records go span by span)."""


@numba.njit(cache=True)
def _preintegrate_kernel(acc, omg, dt, bounds, bias_hat, var_a, var_g, var_i):
    """Preintegrate factors ``k`` over super-samples ``[bounds[k], bounds[k + 1])`` exactly as
    GTSAM's ``PreintegratedImuMeasurementsManifold`` does (ManifoldPreintegration::update, the
    first-order covariance propagation of ``integrateMeasurement``), but with the error state
    resolved in the interval's start frame: there the transition matrix is
    ``[[I, 0, 0], [-h [f]x, I, dt I], [-dt [f]x, 0, I]]`` (``f = R a``, ``h = dt^2 / 2``), and
    the isotropic accelerometer and integration noises stay isotropic, so no 9x9 products are
    needed. The end-frame quantities GTSAM keeps follow by one rotation at the end."""
    nf = len(bounds) - 1
    out_dt = np.zeros(nf)
    dR = np.zeros((nf, 3, 3))
    dP = np.zeros((nf, 3))
    dV = np.zeros((nf, 3))
    H = np.zeros((nf, 9, 6))
    cov = np.zeros((nf, 9, 9))
    R = np.empty((3, 3))
    Rn = np.empty((3, 3))
    P = np.empty((9, 9))
    Q = np.empty((9, 9))
    JR = np.empty((3, 3))    # d theta / d b_gyro, start frame (R times GTSAM's delRdelBiasOmega)
    JPa = np.empty((3, 3))
    JPg = np.empty((3, 3))
    JVa = np.empty((3, 3))
    JVg = np.empty((3, 3))
    Dg = np.empty((3, 3))
    G = np.empty((3, 3))     # R' Jr(w dt)
    for k in range(nf):
        R[:, :] = 0.0
        R[0, 0] = R[1, 1] = R[2, 2] = 1.0
        p = np.zeros(3)
        v = np.zeros(3)
        P[:, :] = 0.0
        JR[:, :] = 0.0
        JPa[:, :] = 0.0
        JPg[:, :] = 0.0
        JVa[:, :] = 0.0
        JVg[:, :] = 0.0
        T = 0.0
        for s in range(bounds[k], bounds[k + 1]):
            h = dt[s]
            T += h
            a0, a1, a2 = acc[s, 0] - bias_hat[0], acc[s, 1] - bias_hat[1], acc[s, 2] - bias_hat[2]
            w0, w1, w2 = omg[s, 0] - bias_hat[3], omg[s, 1] - bias_hat[4], omg[s, 2] - bias_hat[5]
            h22 = 0.5 * h * h
            # specific force in the start frame, with the rotation at the start of the sample
            f0 = R[0, 0] * a0 + R[0, 1] * a1 + R[0, 2] * a2
            f1 = R[1, 0] * a0 + R[1, 1] * a1 + R[1, 2] * a2
            f2 = R[2, 0] * a0 + R[2, 1] * a1 + R[2, 2] * a2
            # NavState::update: p += v dt + R a dt^2/2, v += R a dt, R <- R Exp(w dt)
            bv0 = R[0, 0] * v[0] + R[1, 0] * v[1] + R[2, 0] * v[2]
            bv1 = R[0, 1] * v[0] + R[1, 1] * v[1] + R[2, 1] * v[2]
            bv2 = R[0, 2] * v[0] + R[1, 2] * v[1] + R[2, 2] * v[2]
            x0, x1, x2 = h * bv0 + h22 * a0, h * bv1 + h22 * a1, h * bv2 + h22 * a2
            p[0] += R[0, 0] * x0 + R[0, 1] * x1 + R[0, 2] * x2
            p[1] += R[1, 0] * x0 + R[1, 1] * x1 + R[1, 2] * x2
            p[2] += R[2, 0] * x0 + R[2, 1] * x1 + R[2, 2] * x2
            v[0] += h * f0
            v[1] += h * f1
            v[2] += h * f2
            # Exp(w dt) and its right Jacobian
            t0, t1, t2 = w0 * h, w1 * h, w2 * h
            th2 = t0 * t0 + t1 * t1 + t2 * t2
            if th2 < 1e-10:
                sa = 1.0 - th2 / 6.0
                sb = 0.5 - th2 / 24.0
                sc = 1.0 / 6.0 - th2 / 120.0
            else:
                th = np.sqrt(th2)
                sa = np.sin(th) / th
                sb = (1.0 - np.cos(th)) / th2
                sc = (th - np.sin(th)) / (th2 * th)
            E00 = 1.0 - sb * (t1 * t1 + t2 * t2)
            E01 = -sa * t2 + sb * t0 * t1
            E02 = sa * t1 + sb * t0 * t2
            E10 = sa * t2 + sb * t0 * t1
            E11 = 1.0 - sb * (t0 * t0 + t2 * t2)
            E12 = -sa * t0 + sb * t1 * t2
            E20 = -sa * t1 + sb * t0 * t2
            E21 = sa * t0 + sb * t1 * t2
            E22 = 1.0 - sb * (t0 * t0 + t1 * t1)
            # Jr = I - sb [t]x + sc [t]x^2
            J00 = 1.0 - sc * (t1 * t1 + t2 * t2)
            J01 = sb * t2 + sc * t0 * t1
            J02 = -sb * t1 + sc * t0 * t2
            J10 = -sb * t2 + sc * t0 * t1
            J11 = 1.0 - sc * (t0 * t0 + t2 * t2)
            J12 = sb * t0 + sc * t1 * t2
            J20 = sb * t1 + sc * t0 * t2
            J21 = -sb * t0 + sc * t1 * t2
            J22 = 1.0 - sc * (t0 * t0 + t1 * t1)
            for r in range(3):
                Rn[r, 0] = R[r, 0] * E00 + R[r, 1] * E10 + R[r, 2] * E20
                Rn[r, 1] = R[r, 0] * E01 + R[r, 1] * E11 + R[r, 2] * E21
                Rn[r, 2] = R[r, 0] * E02 + R[r, 1] * E12 + R[r, 2] * E22
            for r in range(3):
                G[r, 0] = (Rn[r, 0] * J00 + Rn[r, 1] * J10 + Rn[r, 2] * J20) * h
                G[r, 1] = (Rn[r, 0] * J01 + Rn[r, 1] * J11 + Rn[r, 2] * J21) * h
                G[r, 2] = (Rn[r, 0] * J02 + Rn[r, 1] * J12 + Rn[r, 2] * J22) * h
            # bias Jacobians (ManifoldPreintegration::update, start frame): D = -[f]x JR (old JR)
            for c in range(3):
                Dg[0, c] = -(f1 * JR[2, c] - f2 * JR[1, c])
                Dg[1, c] = -(f2 * JR[0, c] - f0 * JR[2, c])
                Dg[2, c] = -(f0 * JR[1, c] - f1 * JR[0, c])
            for r in range(3):
                for c in range(3):
                    JPa[r, c] += JVa[r, c] * h - h22 * R[r, c]
                    JPg[r, c] += h * JVg[r, c] + h22 * Dg[r, c]
                    JVa[r, c] += -R[r, c] * h
                    JVg[r, c] += Dg[r, c] * h
                    JR[r, c] -= G[r, c]
            # covariance, start frame: Q = A P, P = Q A^T + noise
            for c in range(9):
                q0, q1, q2 = P[0, c], P[1, c], P[2, c]
                # [f]x applied to the rotation rows
                u0 = f1 * q2 - f2 * q1
                u1 = f2 * q0 - f0 * q2
                u2 = f0 * q1 - f1 * q0
                Q[0, c], Q[1, c], Q[2, c] = q0, q1, q2
                Q[3, c] = P[3, c] - h22 * u0 + h * P[6, c]
                Q[4, c] = P[4, c] - h22 * u1 + h * P[7, c]
                Q[5, c] = P[5, c] - h22 * u2 + h * P[8, c]
                Q[6, c] = P[6, c] - h * u0
                Q[7, c] = P[7, c] - h * u1
                Q[8, c] = P[8, c] - h * u2
            for r in range(9):
                q0, q1, q2 = Q[r, 0], Q[r, 1], Q[r, 2]
                u0 = f1 * q2 - f2 * q1
                u1 = f2 * q0 - f0 * q2
                u2 = f0 * q1 - f1 * q0
                P[r, 0], P[r, 1], P[r, 2] = q0, q1, q2
                P[r, 3] = Q[r, 3] - h22 * u0 + h * Q[r, 6]
                P[r, 4] = Q[r, 4] - h22 * u1 + h * Q[r, 7]
                P[r, 5] = Q[r, 5] - h22 * u2 + h * Q[r, 8]
                P[r, 6] = Q[r, 6] - h * u0
                P[r, 7] = Q[r, 7] - h * u1
                P[r, 8] = Q[r, 8] - h * u2
            ca = var_a / h
            cg = var_g / h
            for r in range(3):
                P[3 + r, 3 + r] += ca * h22 * h22 + var_i * h
                P[3 + r, 6 + r] += ca * h22 * h
                P[6 + r, 3 + r] += ca * h22 * h
                P[6 + r, 6 + r] += ca * h * h
                for c in range(3):
                    P[r, c] += cg * (G[r, 0] * G[c, 0] + G[r, 1] * G[c, 1] + G[r, 2] * G[c, 2])
            R[:, :] = Rn
        out_dt[k] = T
        dR[k] = R
        dP[k] = p
        dV[k] = v
        # back to GTSAM's end frame for theta (R^T), the residuals' start frame for p and v
        for r in range(3):
            for c in range(3):
                H[k, r, 3 + c] = R[0, r] * JR[0, c] + R[1, r] * JR[1, c] + R[2, r] * JR[2, c]
                H[k, 3 + r, c] = JPa[r, c]
                H[k, 3 + r, 3 + c] = JPg[r, c]
                H[k, 6 + r, c] = JVa[r, c]
                H[k, 6 + r, 3 + c] = JVg[r, c]
        for r in range(9):
            for c in range(9):
                Q[r, c] = P[r, c]
        for c in range(9):  # rows 0..2 <- R^T rows
            x0, x1, x2 = Q[0, c], Q[1, c], Q[2, c]
            for r in range(3):
                Q[r, c] = R[0, r] * x0 + R[1, r] * x1 + R[2, r] * x2
        for r in range(9):  # columns 0..2 <- times R
            x0, x1, x2 = Q[r, 0], Q[r, 1], Q[r, 2]
            for c in range(3):
                cov[k, r, c] = x0 * R[0, c] + x1 * R[1, c] + x2 * R[2, c]
            for c in range(3, 9):
                cov[k, r, c] = Q[r, c]
    return out_dt, dR, dP, dV, H, cov


@dataclass
class ImuNoise:
    """Continuous-time noise densities of the IMU, SI units.

    Attributes
    ----------
    arw_rad_rts : float, gyro angle random walk, rad/sqrt(s).
    vrw_mps_rts : float, accelerometer velocity random walk, m/s/sqrt(s).
    integration_sigma_m_rts : float, GTSAM's integration (position) noise, m/sqrt(s).
    """

    arw_rad_rts: float
    vrw_mps_rts: float
    integration_sigma_m_rts: float = 1e-7


@dataclass
class Preintegrated:
    """Preintegrated IMU measurements of ``n`` factors (one per node interval).

    Attributes
    ----------
    dt_s : (n,) interval length, s.
    dR : (n, 3, 3) body rotation from the start to the end of the interval (inertial rates).
    dP_m, dV_mps : (n, 3) preintegrated position and velocity, start body frame.
    H_bias : (n, 9, 6) Jacobian of ``[log dR, dP, dV]`` with respect to the bias ``[accel, gyro]``.
    cov : (n, 9, 9) covariance of ``[theta, p, v]`` (theta in the end frame, p and v in the start
        body frame, as :func:`imu_residuals` forms them).
    bias_hat : (6,) the bias the increments were preintegrated with (``[accel, gyro]``).
    """

    dt_s: NDArray
    dR: NDArray
    dP_m: NDArray
    dV_mps: NDArray
    H_bias: NDArray
    cov: NDArray
    bias_hat: NDArray

    def __len__(self) -> int:
        return len(self.dt_s)

    def inflate(self, k: int, rate_sigma_radps: float, accel_sigma_mps2: float, gap_s: float | None = None,
                g_mps2: float = 9.81) -> None:
        """Add the uncertainty of motion that nothing measured to factor ``k``: a data gap of
        ``gap_s`` (default: the whole interval) bridged by holding the last rate and specific force.

        The attitude is off by ``rate_sigma * gap``; the velocity by ``accel_sigma * gap`` and by
        that tilt times gravity over the rest of the interval; the position by both integrated.
        """
        T = float(self.dt_s[k])
        g = T if gap_s is None else min(float(gap_s), T)
        rest = T - g
        th = rate_sigma_radps * g
        dv = accel_sigma_mps2 * g
        add = np.zeros(9)
        add[0:3] = th**2
        add[6:9] = dv**2 + (g_mps2 * th * rest) ** 2
        add[3:6] = (0.5 * accel_sigma_mps2 * g**2 + dv * rest) ** 2 + (0.5 * g_mps2 * th * rest**2) ** 2
        self.cov[k] += np.diag(add)


def preintegrate(dtheta_rad: NDArray, dv_mps: NDArray, dt_s: NDArray, factor_of: NDArray, n_factors: int,
                 noise: ImuNoise, bias_hat: NDArray | None = None, method: str = "numba") -> Preintegrated:
    """Preintegrate super-samples, one factor per node interval.

    Parameters
    ----------
    dtheta_rad, dv_mps : (m, 3) super-sample increments (see :func:`supersample`).
    dt_s : (m,) super-sample durations, s.
    factor_of : (m,) int, the factor (node interval) each super-sample belongs to, non-decreasing.
    n_factors : int
    noise : ImuNoise
    bias_hat : (6,) bias to preintegrate with, ``[accel m/s^2, gyro rad/s]`` (default zero).
    method : ``"numba"`` (default, :func:`preintegrate_span`) or ``"gtsam"`` (one
        ``gtsam.PreintegratedImuMeasurementsManifold`` per factor, bias Jacobians by differences
        of its ``predict``: the reference the numba kernel is tested against).
    """
    bounds = np.searchsorted(np.asarray(factor_of), np.arange(n_factors + 1))
    if method == "numba":
        return preintegrate_span(dtheta_rad, dv_mps, dt_s, bounds, noise, bias_hat)
    if method == "gtsam":
        return _preintegrate_gtsam(dtheta_rad, dv_mps, dt_s, bounds, noise, bias_hat)
    raise ValueError(f"preintegration method {method!r}: use 'numba' or 'gtsam'")


def preintegrate_span(dtheta_rad: NDArray, dv_mps: NDArray, dt_s: NDArray, bounds: NDArray, noise: ImuNoise,
                      bias_hat: NDArray | None = None) -> Preintegrated:
    """Preintegrate the factors whose super-samples are ``[bounds[k], bounds[k + 1])`` (numba).

    The same sums as GTSAM's ``PreintegratedImuMeasurementsManifold`` (rotation, position and
    velocity increments, their bias Jacobians, ``preintMeasCov``; the covariance turned into the
    start frame as :class:`Preintegrated` holds it), equal to rounding (``tests/test_preintegration_kernel.py``),
    with no per-sample Python call. Chunk-friendly: the arrays need only hold the super-samples of
    the factors asked for (``bounds`` indexes into them), so a caller can preintegrate a long log
    factor range by factor range.

    Parameters
    ----------
    dtheta_rad, dv_mps : (m, 3) super-sample increments (see :func:`supersample`), rad and m/s.
    dt_s : (m,) super-sample durations, s.
    bounds : (n + 1,) int, non-decreasing: factor ``k`` integrates super-samples ``bounds[k]`` to
        ``bounds[k + 1] - 1``.
    noise : ImuNoise, isotropic densities.
    bias_hat : (6,) bias to preintegrate with, ``[accel m/s^2, gyro rad/s]`` (default zero).
    """
    bias_hat = np.zeros(6) if bias_hat is None else np.asarray(bias_hat, float)
    dt = np.ascontiguousarray(dt_s, float)
    if len(dt) and not np.all(dt > 0):
        raise ValueError("preintegration: every super-sample duration must be positive")
    acc = np.ascontiguousarray(dv_mps, float) / dt[:, None]
    omg = np.ascontiguousarray(dtheta_rad, float) / dt[:, None]
    out_dt, dR, dP, dV, H, cov = _preintegrate_kernel(acc, omg, dt, np.asarray(bounds, np.int64), bias_hat,
                                                      noise.vrw_mps_rts**2, noise.arw_rad_rts**2,
                                                      noise.integration_sigma_m_rts**2)
    return Preintegrated(out_dt, dR, dP, dV, H, cov, bias_hat)


def _preintegrate_gtsam(dtheta_rad: NDArray, dv_mps: NDArray, dt_s: NDArray, bounds: NDArray, noise: ImuNoise,
                        bias_hat: NDArray | None = None) -> Preintegrated:
    """:func:`preintegrate_span` with GTSAM, one ``PreintegratedImuMeasurementsManifold`` per factor."""
    import gtsam

    n_factors = len(bounds) - 1
    bias_hat = np.zeros(6) if bias_hat is None else np.asarray(bias_hat, float)
    p = gtsam.PreintegrationParams.MakeSharedU(0.0)
    p.setGyroscopeCovariance(noise.arw_rad_rts**2 * np.eye(3))
    p.setAccelerometerCovariance(noise.vrw_mps_rts**2 * np.eye(3))
    p.setIntegrationCovariance(noise.integration_sigma_m_rts**2 * np.eye(3))
    bh = gtsam.imuBias.ConstantBias(bias_hat[:3], bias_hat[3:])
    pim = gtsam.PreintegratedImuMeasurementsManifold(p, bh)
    acc = dv_mps / dt_s[:, None]
    omg = dtheta_rad / dt_s[:, None]
    out_dt = np.zeros(n_factors)
    dR = np.zeros((n_factors, 3, 3))
    dP = np.zeros((n_factors, 3))
    dV = np.zeros((n_factors, 3))
    H = np.zeros((n_factors, 9, 6))
    cov = np.zeros((n_factors, 9, 9))
    origin = gtsam.NavState()
    step = np.array([1e-3, 1e-3, 1e-3, 1e-6, 1e-6, 1e-6])  # m/s^2 and rad/s: the model is linear in the bias
    integrate = pim.integrateMeasurement
    for k in range(n_factors):
        pim.resetIntegration()
        for s in range(bounds[k], bounds[k + 1]):
            integrate(acc[s], omg[s], dt_s[s])
        out_dt[k] = pim.deltaTij()
        ns0 = pim.predict(origin, bh)
        R0 = ns0.attitude().matrix()
        dR[k], dP[k], dV[k] = R0, ns0.position(), ns0.velocity()
        # GTSAM's covariance is of the NavState tangent, whose position and velocity parts are in
        # the frame at the END of the interval (R exp(dtheta), p + R dp, v + R dv); the residuals
        # here are formed in the start frame, so turn those blocks by dR
        T = np.eye(9)
        T[3:6, 3:6] = R0
        T[6:9, 6:9] = R0
        cov[k] = T @ pim.preintMeasCov() @ T.T
        for c in range(6):
            db = bias_hat.copy()
            db[c] += step[c]
            ns = pim.predict(origin, gtsam.imuBias.ConstantBias(db[:3], db[3:]))
            H[k, 0:3, c] = _log_small(R0.T @ ns.attitude().matrix()) / step[c]
            H[k, 3:6, c] = (ns.position() - dP[k]) / step[c]
            H[k, 6:9, c] = (ns.velocity() - dV[k]) / step[c]
    return Preintegrated(out_dt, dR, dP, dV, H, cov, bias_hat)


def _log_small(C: NDArray) -> NDArray:
    """Rotation vector of one rotation matrix, accurate for small angles (not near pi)."""
    w = 0.5 * np.array([C[2, 1] - C[1, 2], C[0, 2] - C[2, 0], C[1, 0] - C[0, 1]])
    s = np.sqrt(w @ w)
    if s < 1e-300:
        return w
    ang = np.arctan2(s, 0.5 * (C[0, 0] + C[1, 1] + C[2, 2] - 1.0))
    return w * (ang / s)


def gravity_gradient(r_e_m: NDArray) -> NDArray:
    """Gradient of gravitation with respect to ECEF position (point-mass term), 1/s^2, (n, 3, 3)."""
    r = np.asarray(r_e_m, float)
    rn = np.linalg.norm(r, axis=-1)[..., None, None]
    u = r[..., :, None] / rn
    return -GM_M3PS2 / rn**3 * (np.eye(3) - 3.0 * u * np.swapaxes(u, -1, -2))


def _skew_rows(v: NDArray) -> NDArray:
    """``skew`` of (n, 3) vectors into a fresh (n, 3, 3) array (without the stacking of
    :func:`ins_fg.rotations.skew`, whose copies cost more than the factor's arithmetic)."""
    out = np.zeros((len(v), 3, 3))
    out[:, 0, 1], out[:, 0, 2] = -v[:, 2], v[:, 1]
    out[:, 1, 0], out[:, 1, 2] = v[:, 2], -v[:, 0]
    out[:, 2, 0], out[:, 2, 1] = -v[:, 1], v[:, 0]
    return out


def imu_residuals(pre: Preintegrated, C_i: NDArray, r_i: NDArray, v_i: NDArray, C_j: NDArray, r_j: NDArray,
                  v_j: NDArray, bias_i: NDArray, jacobians: bool = True):
    """Residuals (and Jacobians) of ``n`` IMU factors between consecutive node states.

    Parameters
    ----------
    pre : Preintegrated, n factors.
    C_i, C_j : (n, 3, 3) body-to-ECEF attitude at the start and end nodes.
    r_i, r_j : (n, 3) ECEF position, m.  v_i, v_j : (n, 3) ECEF velocity, m/s.
    bias_i : (n, 6) IMU bias over the interval, ``[accel m/s^2, gyro rad/s]``.
    jacobians : bool

    Returns
    -------
    res : (n, 9) residual ``[theta, p, v]`` (rad, m, m/s).
    J_i, J_j : (n, 9, 9) Jacobians with respect to the node tangents ``[dtheta_b, dr_e, dv_e]``.
    J_b : (n, 9, 6) Jacobian with respect to the bias.
    """
    tau = pre.dt_s
    E = frames.rot_z(OMEGA_IE_RADPS * tau)  # ECEF at t_j -> ECEF at t_i
    db = bias_i - pre.bias_hat
    corr = np.einsum("nij,nj->ni", pre.H_bias, db)
    dR = pre.dR @ exp_so3(corr[:, 0:3])
    dP = pre.dP_m + corr[:, 3:6]
    dV = pre.dV_mps + corr[:, 6:9]
    G_i = frames.gravitation_ecef(r_i)
    EG_j = np.einsum("nij,nj->ni", E, frames.gravitation_ecef(r_j))
    u_i = v_i + np.cross(OMEGA_E, r_i)
    u_j = v_j + np.cross(OMEGA_E, r_j)
    Er_j = np.einsum("nij,nj->ni", E, r_j)
    Eu_j = np.einsum("nij,nj->ni", E, u_j)
    t1 = tau[:, None]
    w_p = Er_j - r_i - u_i * t1 - t1**2 * (G_i / 3.0 + EG_j / 6.0)
    w_v = Eu_j - u_i - 0.5 * t1 * (G_i + EG_j)
    CiT = np.swapaxes(C_i, -1, -2)
    M = np.swapaxes(dR, -1, -2) @ CiT @ E @ C_j
    r_th = log_so3(M)
    r_p = np.einsum("nij,nj->ni", CiT, w_p) - dP
    r_v = np.einsum("nij,nj->ni", CiT, w_v) - dV
    res = np.concatenate([r_th, r_p, r_v], axis=1)
    if not jacobians:
        return res
    n = len(tau)
    Jri = jr_inv(r_th)
    W = skew(OMEGA_E)
    I3 = np.eye(3)
    Gg_i = gravity_gradient(r_i)
    Gg_j = gravity_gradient(r_j)
    J_i = np.zeros((n, 9, 9))
    J_j = np.zeros((n, 9, 9))
    J_b = np.zeros((n, 9, 6))
    MT = np.swapaxes(M, -1, -2)
    dRT = np.swapaxes(dR, -1, -2)
    J_i[:, 0:3, 0:3] = -Jri @ MT @ dRT
    J_j[:, 0:3, 0:3] = Jri
    J_b[:, 0:3, :] = -Jri @ MT @ pre.H_bias[:, 0:3, :]
    t2 = t1[:, :, None]
    # position rows
    J_i[:, 3:6, 0:3] = _skew_rows(np.einsum("nij,nj->ni", CiT, w_p))
    J_i[:, 3:6, 3:6] = CiT @ (-I3 - t2 * W - t2**2 / 3.0 * Gg_i)
    J_i[:, 3:6, 6:9] = -t2 * CiT
    J_j[:, 3:6, 3:6] = CiT @ E @ (I3 - t2**2 / 6.0 * Gg_j)
    J_b[:, 3:6, :] = -pre.H_bias[:, 3:6, :]
    # velocity rows
    J_i[:, 6:9, 0:3] = _skew_rows(np.einsum("nij,nj->ni", CiT, w_v))
    J_i[:, 6:9, 3:6] = CiT @ (-W - 0.5 * t2 * Gg_i)
    J_i[:, 6:9, 6:9] = -CiT
    J_j[:, 6:9, 3:6] = CiT @ E @ (W - 0.5 * t2 * Gg_j)
    J_j[:, 6:9, 6:9] = CiT @ E
    J_b[:, 6:9, :] = -pre.H_bias[:, 6:9, :]
    return res, J_i, J_j, J_b


# ----------------------------------------------------------------------------- the same factor, in one numba pass
@numba.njit(cache=True, inline="always")
def _mat3(A, B, out):
    """``out = A @ B`` (3 x 3)."""
    for r in range(3):
        for c in range(3):
            out[r, c] = A[r, 0] * B[0, c] + A[r, 1] * B[1, c] + A[r, 2] * B[2, c]


@numba.njit(cache=True)
def _log_rotation(M, out):
    """Rotation vector of a rotation matrix ``M`` into ``out`` (3,): its unit quaternion by the
    largest of the trace and the diagonal (stable at any angle, also near pi), then twice the
    half angle along the quaternion's axis, as ``scipy.spatial.transform.Rotation.from_matrix(M)
    .as_rotvec()`` computes it."""
    tr = M[0, 0] + M[1, 1] + M[2, 2]
    best, dmax = 3, tr
    for i in range(3):
        if M[i, i] > dmax:
            best, dmax = i, M[i, i]
    q = np.empty(4)  # x, y, z, w
    if best == 3:
        q[0] = M[2, 1] - M[1, 2]
        q[1] = M[0, 2] - M[2, 0]
        q[2] = M[1, 0] - M[0, 1]
        q[3] = 1.0 + tr
    else:
        i = best
        j = (i + 1) % 3
        k = (j + 1) % 3
        q[i] = 1.0 - tr + 2.0 * M[i, i]
        q[j] = M[j, i] + M[i, j]
        q[k] = M[k, i] + M[i, k]
        q[3] = M[k, j] - M[j, k]
    nq = np.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    for c in range(4):
        q[c] /= nq
    if q[3] < 0.0:
        for c in range(4):
            q[c] = -q[c]
    sv = np.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2])
    angle = 2.0 * np.arctan2(sv, q[3])
    if angle <= 1e-3:
        a2 = angle * angle
        scale = 2.0 + a2 / 12.0 + 7.0 * a2 * a2 / 2880.0
    else:
        scale = angle / np.sin(angle / 2.0)
    for c in range(3):
        out[c] = scale * q[c]


@numba.njit(cache=True)
def _skew_into(v, K):
    K[0, 0], K[0, 1], K[0, 2] = 0.0, -v[2], v[1]
    K[1, 0], K[1, 1], K[1, 2] = v[2], 0.0, -v[0]
    K[2, 0], K[2, 1], K[2, 2] = -v[1], v[0], 0.0


@numba.njit(cache=True)
def _gravitation(r, omega, out):
    """Gravitation (normal gravity less the centrifugal term) at ECEF ``r`` into ``out``."""
    gx, gy, gz = frames.gravity_xyz(r[0], r[1], r[2])
    w2 = omega * omega
    out[0] = gx - w2 * r[0]
    out[1] = gy - w2 * r[1]
    out[2] = gz


@numba.njit(cache=True)
def _gravity_gradient_into(r, gm, out):
    rn = np.sqrt(r[0] * r[0] + r[1] * r[1] + r[2] * r[2])
    f = -gm / rn**3
    for a in range(3):
        for b in range(3):
            out[a, b] = f * ((1.0 if a == b else 0.0) - 3.0 * (r[a] / rn) * (r[b] / rn))


@numba.njit(cache=True)
def _imu_residual_kernel(tau, dR0, dP0, dV0, H, bias_hat, C_i, r_i, v_i, C_j, r_j, v_j, bias, omega, gm,
                         res, J_i, J_j, J_b):
    """:func:`imu_residuals` of every factor, one factor at a time: the same formulas into
    ``res`` (n, 9), ``J_i``, ``J_j`` (n, 9, 9) and ``J_b`` (n, 9, 6), every entry written."""
    n = len(tau)
    corr = np.empty(9)
    phi = np.empty(3)
    K = np.empty((3, 3))
    K2 = np.empty((3, 3))
    Ex = np.empty((3, 3))
    dR = np.empty((3, 3))
    E = np.zeros((3, 3))
    CiT = np.empty((3, 3))
    T1 = np.empty((3, 3))
    T2 = np.empty((3, 3))
    M = np.empty((3, 3))
    Jri = np.empty((3, 3))
    MtdRt = np.empty((3, 3))
    Gi = np.empty(3)
    Gj = np.empty(3)
    EGj = np.empty(3)
    ui = np.empty(3)
    uj = np.empty(3)
    wp = np.empty(3)
    wv = np.empty(3)
    rth = np.empty(3)
    Ggi = np.empty((3, 3))
    Ggj = np.empty((3, 3))
    CiTE = np.empty((3, 3))
    a3 = np.empty(3)
    for q in range(n):
        t = tau[q]
        for a in range(9):
            for b in range(9):
                J_i[q, a, b] = 0.0
                J_j[q, a, b] = 0.0
            for b in range(6):
                J_b[q, a, b] = 0.0
        c, s = np.cos(omega * t), np.sin(omega * t)
        E[0, 0], E[0, 1], E[1, 0], E[1, 1], E[2, 2] = c, -s, s, c, 1.0
        # the bias correction of the increments
        for a in range(9):
            acc = 0.0
            for b in range(6):
                acc += H[q, a, b] * (bias[q, b] - bias_hat[b])
            corr[a] = acc
        phi[0], phi[1], phi[2] = corr[0], corr[1], corr[2]
        th2 = phi[0] * phi[0] + phi[1] * phi[1] + phi[2] * phi[2]
        if th2 < 1e-12:
            ca, cb = 1.0 - th2 / 6.0, 0.5 - th2 / 24.0
        else:
            th = np.sqrt(th2)
            ca, cb = np.sin(th) / th, (1.0 - np.cos(th)) / th2
        _skew_into(phi, K)
        _mat3(K, K, K2)
        for a in range(3):
            for b in range(3):
                Ex[a, b] = (1.0 if a == b else 0.0) + ca * K[a, b] + cb * K2[a, b]
        _mat3(dR0[q], Ex, dR)
        # gravitation at both ends, inertial velocities, the integrals
        _gravitation(r_i[q], omega, Gi)
        _gravitation(r_j[q], omega, Gj)
        for a in range(3):
            EGj[a] = E[a, 0] * Gj[0] + E[a, 1] * Gj[1] + E[a, 2] * Gj[2]
        ui[0] = v_i[q, 0] - omega * r_i[q, 1]
        ui[1] = v_i[q, 1] + omega * r_i[q, 0]
        ui[2] = v_i[q, 2]
        uj[0] = v_j[q, 0] - omega * r_j[q, 1]
        uj[1] = v_j[q, 1] + omega * r_j[q, 0]
        uj[2] = v_j[q, 2]
        for a in range(3):
            Erj = E[a, 0] * r_j[q, 0] + E[a, 1] * r_j[q, 1] + E[a, 2] * r_j[q, 2]
            Euj = E[a, 0] * uj[0] + E[a, 1] * uj[1] + E[a, 2] * uj[2]
            wp[a] = Erj - r_i[q, a] - ui[a] * t - t * t * (Gi[a] / 3.0 + EGj[a] / 6.0)
            wv[a] = Euj - ui[a] - 0.5 * t * (Gi[a] + EGj[a])
        for a in range(3):
            for b in range(3):
                CiT[a, b] = C_i[q, b, a]
        # rotation residual log(dR^T C_i^T E C_j)
        for a in range(3):
            for b in range(3):
                T1[a, b] = dR[0, a] * CiT[0, b] + dR[1, a] * CiT[1, b] + dR[2, a] * CiT[2, b]
        _mat3(CiT, E, CiTE)
        _mat3(T1, E, T2)
        _mat3(T2, C_j[q], M)
        _log_rotation(M, rth)
        for a in range(3):
            res[q, a] = rth[a]
            res[q, 3 + a] = CiT[a, 0] * wp[0] + CiT[a, 1] * wp[1] + CiT[a, 2] * wp[2] - (dP0[q, a] + corr[3 + a])
            res[q, 6 + a] = CiT[a, 0] * wv[0] + CiT[a, 1] * wv[1] + CiT[a, 2] * wv[2] - (dV0[q, a] + corr[6 + a])
        # Jacobians: the inverse right Jacobian at the residual rotation
        th2 = rth[0] * rth[0] + rth[1] * rth[1] + rth[2] * rth[2]
        if th2 < 1e-8:
            cj = 1.0 / 12.0 + th2 / 720.0
        else:
            th = np.sqrt(th2)
            cj = 1.0 / th2 - (1.0 + np.cos(th)) / (2.0 * th * np.sin(th))
        _skew_into(rth, K)
        _mat3(K, K, K2)
        for a in range(3):
            for b in range(3):
                Jri[a, b] = (1.0 if a == b else 0.0) + 0.5 * K[a, b] + cj * K2[a, b]
        # M^T dR^T
        for a in range(3):
            for b in range(3):
                MtdRt[a, b] = M[0, a] * dR[b, 0] + M[1, a] * dR[b, 1] + M[2, a] * dR[b, 2]
        for a in range(3):
            for b in range(3):
                s1 = 0.0
                for e in range(3):
                    s1 += Jri[a, e] * MtdRt[e, b]
                J_i[q, a, b] = -s1
                J_j[q, a, b] = Jri[a, b]
            for b in range(6):
                s1 = 0.0
                for e in range(3):
                    me = Jri[a, 0] * M[e, 0] + Jri[a, 1] * M[e, 1] + Jri[a, 2] * M[e, 2]  # (Jri M^T)[a, e]
                    s1 += me * H[q, e, b]
                J_b[q, a, b] = -s1
        _gravity_gradient_into(r_i[q], gm, Ggi)
        _gravity_gradient_into(r_j[q], gm, Ggj)
        # position rows
        for a in range(3):
            a3[a] = CiT[a, 0] * wp[0] + CiT[a, 1] * wp[1] + CiT[a, 2] * wp[2]
        _skew_into(a3, K)
        for a in range(3):
            for b in range(3):
                J_i[q, 3 + a, b] = K[a, b]
        for a in range(3):
            for b in range(3):
                # W = [Omega e_z]x: W[0, 1] = -omega, W[1, 0] = omega
                w_ab = -omega if (a == 0 and b == 1) else (omega if (a == 1 and b == 0) else 0.0)
                T1[a, b] = -(1.0 if a == b else 0.0) - t * w_ab - t * t / 3.0 * Ggi[a, b]
                T2[a, b] = (1.0 if a == b else 0.0) - t * t / 6.0 * Ggj[a, b]
        _mat3(CiT, T1, K)
        _mat3(CiTE, T2, K2)
        for a in range(3):
            for b in range(3):
                J_i[q, 3 + a, 3 + b] = K[a, b]
                J_i[q, 3 + a, 6 + b] = -t * CiT[a, b]
                J_j[q, 3 + a, 3 + b] = K2[a, b]
            for b in range(6):
                J_b[q, 3 + a, b] = -H[q, 3 + a, b]
        # velocity rows
        for a in range(3):
            a3[a] = CiT[a, 0] * wv[0] + CiT[a, 1] * wv[1] + CiT[a, 2] * wv[2]
        _skew_into(a3, K)
        for a in range(3):
            for b in range(3):
                J_i[q, 6 + a, b] = K[a, b]
        for a in range(3):
            for b in range(3):
                w_ab = -omega if (a == 0 and b == 1) else (omega if (a == 1 and b == 0) else 0.0)
                T1[a, b] = -w_ab - 0.5 * t * Ggi[a, b]
                T2[a, b] = w_ab - 0.5 * t * Ggj[a, b]
        _mat3(CiT, T1, K)
        _mat3(CiTE, T2, K2)
        for a in range(3):
            for b in range(3):
                J_i[q, 6 + a, 3 + b] = K[a, b]
                J_i[q, 6 + a, 6 + b] = -CiT[a, b]
                J_j[q, 6 + a, 3 + b] = K2[a, b]
                J_j[q, 6 + a, 6 + b] = CiTE[a, b]
            for b in range(6):
                J_b[q, 6 + a, b] = -H[q, 6 + a, b]


def imu_residuals_kernel(pre: Preintegrated, C_i: NDArray, r_i: NDArray, v_i: NDArray, C_j: NDArray, r_j: NDArray,
                         v_j: NDArray, bias_i: NDArray):
    """:func:`imu_residuals` with its Jacobians, in one numba pass over the factors (no stacked
    temporaries; equal to rounding, ``tests/test_smoother_factors.py``). The inputs may be views
    (slices of the voyage's arrays). Returns ``res, J_i, J_j, J_b`` as :func:`imu_residuals`."""
    n = len(pre.dt_s)
    res = np.empty((n, 9))
    J_i = np.empty((n, 9, 9))
    J_j = np.empty((n, 9, 9))
    J_b = np.empty((n, 9, 6))
    _imu_residual_kernel(np.asarray(pre.dt_s, float), pre.dR, pre.dP_m, pre.dV_mps, pre.H_bias,
                         np.asarray(pre.bias_hat, float), C_i, r_i, v_i, C_j, r_j, v_j, np.asarray(bias_i, float),
                         float(OMEGA_IE_RADPS), float(GM_M3PS2), res, J_i, J_j, J_b)
    return res, J_i, J_j, J_b
