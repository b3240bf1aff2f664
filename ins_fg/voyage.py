"""Voyage generator: a route and a sea state become a smooth, self-consistent true trajectory.

How the truth is built
----------------------
1. A ship model sails the route on the WGS-84 ellipsoid. Its state is the surface point ``p``,
   the unit heading vector ``u`` (tangent to the surface), the speed ``V`` and the rate of turn
   ``r``. ``p_dot = V u``; ``u_dot = r (u x n) - (u . n_dot) n`` keeps ``u`` tangent;
   speed and rate of turn follow first-order (Nomoto) responses to a smooth, saturating
   autopilot: ``r_cmd = r_max tanh(err / (tau_steer r_max))``. With ``r = 0`` the ship sails
   a geodesic. Great-circle legs steer toward the great ellipse through the centre, ``p`` and
   the next waypoint; rhumb legs steer the loxodrome bearing. Everything is vector-valued in
   ECEF, so a route over the pole has no singular step. The model is integrated by RK4 at 1 s.
2. Every ``knot_s`` (10 s, aligned with the IMU samples) the integrator stores ``p, p_dot,
   p_ddot`` and ``u, u_dot``. The *truth* is the piecewise quintic Hermite interpolant of ``p``
   and the cubic Hermite interpolant of ``u``: position, velocity and acceleration are exact
   derivatives of one polynomial, so the ideal IMU derived from them integrates back to them.
3. Heave ``h(t)`` (and a constant depth) is added along the ellipsoid normal, and the sea-state
   roll, pitch and yaw oscillations turn the hull relative to the track frame (x along ``u``,
   z down). Their rates are analytic.

The body frame b is the hull (forward, starboard, down). :meth:`Trajectory.evaluate` returns
position, velocity, acceleration, ``C_eb`` and ``omega_eb_b`` at any times, vectorised.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numba
import numpy as np
from numpy.typing import ArrayLike, NDArray

from . import frames
from .earth import A_M, B_M, E2
from .units import DEG, KNOT

_DIAG = np.array([1.0 / A_M**2, 1.0 / A_M**2, 1.0 / B_M**2])


@dataclass(frozen=True)
class Route:
    """A ship's route.

    Parameters
    ----------
    waypoints_deg : list of (lat_deg, lon_deg)
        One point means a stationary ship.
    speed_kn : float or list of float
        Speed through the water on each leg, kn (one value for every leg, or one per leg).
    heading_deg : float
        True heading of a stationary ship, deg.
    track : {"great_circle", "rhumb"}
        How legs are sailed.
    turn_rate_dps : float
        Largest rate of turn, deg/s.
    accel_mps2 : float
        Largest speed change rate, m/s^2.
    start_at_rest : bool
        Start with zero speed and accelerate (otherwise already under way at leg speed).
    depth_m : float
        Constant keel depth below sea level, m (a submarine); 0 for a surface ship.
    """

    waypoints_deg: tuple[tuple[float, float], ...]
    speed_kn: tuple[float, ...] = (12.0,)
    heading_deg: float = 0.0
    track: str = "great_circle"
    turn_rate_dps: float = 0.5
    accel_mps2: float = 0.05
    start_at_rest: bool = False
    depth_m: float = 0.0

    @property
    def stationary(self) -> bool:
        """True when the route is one point."""
        return len(self.waypoints_deg) == 1


@dataclass(frozen=True)
class SeaState:
    """Regular sea-state ship motion: one sinusoid per degree of freedom (amplitudes, periods)."""

    roll_amp_deg: float = 0.0
    roll_period_s: float = 10.0
    pitch_amp_deg: float = 0.0
    pitch_period_s: float = 7.0
    yaw_amp_deg: float = 0.0
    yaw_period_s: float = 12.0
    heave_amp_m: float = 0.0
    heave_period_s: float = 9.0
    phases_rad: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
    """Phases of roll, pitch, yaw and heave, rad (drawn from the seed by the simulator)."""


@dataclass
class TrueState:
    """True kinematics at a set of times (all arrays share the leading length n).

    Attributes
    ----------
    t_s : (n,) times, s since voyage start.
    r_e_m, v_e_mps, a_e_mps2 : (n, 3) ECEF position, velocity and acceleration (relative to
        Earth, differentiated in ECEF).
    C_eb : (n, 3, 3) hull attitude, body -> ECEF.
    omega_eb_b_radps : (n, 3) hull angular rate relative to Earth, in body axes.
    """

    t_s: NDArray
    r_e_m: NDArray
    v_e_mps: NDArray
    a_e_mps2: NDArray
    C_eb: NDArray
    omega_eb_b_radps: NDArray


# ----------------------------------------------------------------------------- ship model
_geodetic = frames.geodetic_from_xyz


@numba.njit(cache=True)
def _cross(a, b):
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])


@numba.njit(cache=True)
def _normal(p):
    g = p * _DIAG
    return g / np.sqrt(np.sum(g * g))


@numba.njit(cache=True)
def _isometric_lat(lat):
    e = np.sqrt(E2)
    s = np.sin(lat)
    return np.log(np.tan(np.pi / 4 + lat / 2) * ((1 - e * s) / (1 + e * s)) ** (e / 2))


@numba.njit(cache=True)
def _desired_dir(p, n, wp, wp_lat, wp_lon, mode):
    if mode == 0:  # great ellipse through the centre
        k = _cross(p, wp)
        d = _cross(k, n)
    else:  # rhumb line
        lat, lon, _ = _geodetic(p[0], p[1], p[2])
        dlon = (wp_lon - lon + np.pi) % (2 * np.pi) - np.pi
        chi = np.arctan2(dlon, _isometric_lat(wp_lat) - _isometric_lat(lat))
        sl, cl, so, co = np.sin(lat), np.cos(lat), np.sin(lon), np.cos(lon)
        north = np.array([-sl * co, -sl * so, cl])
        east = np.array([-so, co, 0.0])
        d = np.cos(chi) * north + np.sin(chi) * east
    nd = np.sqrt(np.sum(d * d))
    return d / nd


@numba.njit(cache=True)
def _rhs(x, leg, steering, wps, wp_lat, wp_lon, modes, v_cmd, r_max, tau_steer, tau_r, a_max, tau_v):
    p = x[0:3]
    u = x[3:6]
    V = x[6]
    r = x[7]
    n = _normal(p)
    pd = V * u
    g = p * _DIAG
    gn = np.sqrt(np.sum(g * g))
    gd = pd * _DIAG
    nd = (gd - n * np.sum(n * gd)) / gn
    s = _cross(u, n)  # starboard
    ud = r * s - np.sum(u * nd) * n
    Vd = a_max * np.tanh((v_cmd - V) / (tau_v * a_max))
    if steering:
        d = _desired_dir(p, n, wps[leg + 1], wp_lat[leg + 1], wp_lon[leg + 1], modes[leg])
        err = np.arctan2(np.sum(_cross(u, d) * (-n)), np.sum(u * d))
        r_cmd = r_max * np.tanh(err / (tau_steer * r_max))
    else:
        r_cmd = 0.0
    rd = (r_cmd - r) / tau_r
    out = np.empty(8)
    out[0:3] = pd
    out[3:6] = ud
    out[6] = Vd
    out[7] = rd
    return out


@numba.njit(cache=True)
def _sail(x0, wps, wp_lat, wp_lon, modes, speeds, r_max, tau_steer, tau_r, a_max, tau_v,
          n_knots, steps_per_knot, h):
    """RK4 integration of the ship model; returns knot arrays p, pd, pdd, u, ud and leg index."""
    P = np.empty((n_knots, 3))
    PD = np.empty((n_knots, 3))
    PDD = np.empty((n_knots, 3))
    U = np.empty((n_knots, 3))
    UD = np.empty((n_knots, 3))
    LEG = np.empty(n_knots, dtype=np.int64)
    x = x0.copy()
    leg = 0
    n_legs = wps.shape[0] - 1
    for k in range(n_knots):
        steering = leg < n_legs
        vc = speeds[min(leg, n_legs - 1)]
        f = _rhs(x, leg, steering, wps, wp_lat, wp_lon, modes, vc, r_max, tau_steer, tau_r, a_max, tau_v)
        P[k] = x[0:3]
        PD[k] = f[0:3]
        PDD[k] = f[6] * x[3:6] + x[6] * f[3:6]
        U[k] = x[3:6]
        UD[k] = f[3:6]
        LEG[k] = leg
        if k == n_knots - 1:
            break
        for _ in range(steps_per_knot):
            steering = leg < n_legs
            vc = speeds[min(leg, n_legs - 1)]
            k1 = _rhs(x, leg, steering, wps, wp_lat, wp_lon, modes, vc, r_max, tau_steer, tau_r, a_max, tau_v)
            k2 = _rhs(x + 0.5 * h * k1, leg, steering, wps, wp_lat, wp_lon, modes, vc, r_max, tau_steer, tau_r, a_max, tau_v)
            k3 = _rhs(x + 0.5 * h * k2, leg, steering, wps, wp_lat, wp_lon, modes, vc, r_max, tau_steer, tau_r, a_max, tau_v)
            k4 = _rhs(x + h * k3, leg, steering, wps, wp_lat, wp_lon, modes, vc, r_max, tau_steer, tau_r, a_max, tau_v)
            x = x + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
            # project back onto the ellipsoid and the tangent plane (round-off control only)
            p = x[0:3]
            p = p / np.sqrt(np.sum(p * p * _DIAG))
            n = _normal(p)
            u = x[3:6]
            u = u - np.sum(u * n) * n
            u = u / np.sqrt(np.sum(u * u))
            x[0:3] = p
            x[3:6] = u
            # leg switching: within the turn-anticipation distance, or past the waypoint
            if leg < n_legs:
                w = wps[leg + 1]
                dist = np.sqrt(np.sum((w - p) ** 2))
                if leg + 1 < n_legs:
                    d_next = _desired_dir(w, _normal(w), wps[leg + 2], wp_lat[leg + 2], wp_lon[leg + 2], modes[leg + 1])
                    turn = np.arccos(min(1.0, max(-1.0, np.sum(u * d_next))))
                else:
                    turn = 0.0
                radius = max(x[6], 0.5) / r_max
                d_sw = max(radius * np.tan(min(turn, 2.5) / 2.0), 3.0 * max(x[6], 0.5) * tau_steer)
                ahead = np.sum((w - p) * u)
                if dist < d_sw or (ahead < 0.0 and dist < 50.0 * d_sw + 1000.0):
                    leg += 1
    return P, PD, PDD, U, UD, LEG


# ----------------------------------------------------------------------------- Hermite bases
@dataclass
class Trajectory:
    """A true voyage trajectory, evaluable at any time in ``[0, duration_s]``.

    Build it with :func:`generate`. ``knot_s`` is the Hermite knot spacing, s.
    """

    duration_s: float
    knot_s: float
    p_m: NDArray
    pd_mps: NDArray
    pdd_mps2: NDArray
    u: NDArray
    ud_ps: NDArray
    leg: NDArray
    route: Route
    sea: SeaState = field(default_factory=SeaState)

    # ------------------------------------------------------------------ evaluation
    def evaluate(self, t_s: ArrayLike) -> TrueState:
        """True kinematics at times ``t_s`` (s since start), vectorised.

        Parameters
        ----------
        t_s : array_like, shape (n,)
            Times within ``[0, duration_s]``, s.
        """
        t = np.ascontiguousarray(np.atleast_1d(np.asarray(t_s, float)))
        sea = self.sea
        sea_par = np.array([sea.roll_amp_deg * DEG, sea.roll_period_s, sea.phases_rad[0],
                            sea.pitch_amp_deg * DEG, sea.pitch_period_s, sea.phases_rad[1],
                            sea.yaw_amp_deg * DEG, sea.yaw_period_s, sea.phases_rad[2],
                            sea.heave_amp_m, sea.heave_period_s, sea.phases_rad[3]])
        r, v, a, C_eb, w = _evaluate(t, self.knot_s, self.p_m, self.pd_mps, self.pdd_mps2, self.u, self.ud_ps,
                                     sea_par, self.route.depth_m)
        return TrueState(t, r, v, a, C_eb, w)


@numba.njit(cache=True)
def _sin3(t, amp, period, phase):
    """Value and first two derivatives of amp sin(2 pi t / period + phase)."""
    if amp == 0.0:
        return 0.0, 0.0, 0.0
    w = 2 * np.pi / period
    s, c = np.sin(w * t + phase), np.cos(w * t + phase)
    return amp * s, amp * w * c, -amp * w * w * s


@numba.njit(cache=True, inline="always")
def _tc(a, b):
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


@numba.njit(cache=True, inline="always")
def _td(a, b):
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


@numba.njit(cache=True, inline="always")
def _tl(ca, a, cb, b):
    """Linear combination ca*a + cb*b of 3-tuples."""
    return (ca * a[0] + cb * b[0], ca * a[1] + cb * b[1], ca * a[2] + cb * b[2])


@numba.njit(cache=True, inline="always")
def _herm(P, PD, PDD, U, UD, k, j, d, hb):
    """Component j of the Hermite interpolants (p, p_dot, p_ddot, u, u_dot) in knot interval k."""
    h1, h2, h3, h4, h5, g1, g2, g3, g4, g5, f1, f2, f3, f4, f5, c0, c1, c2, c3, e0, e1, e3 = hb
    dp = P[k + 1, j] - P[k, j]
    v0, v1 = d * PD[k, j], d * PD[k + 1, j]
    a0, a1 = d * d * PDD[k, j], d * d * PDD[k + 1, j]
    p = P[k, j] + h1 * v0 + h2 * a0 + h3 * dp + h4 * v1 + h5 * a1
    pd = g1 * v0 + g2 * a0 + g3 * dp + g4 * v1 + g5 * a1
    pdd = f1 * v0 + f2 * a0 + f3 * dp + f4 * v1 + f5 * a1
    u = c0 * U[k, j] + c1 * d * UD[k, j] + c2 * U[k + 1, j] + c3 * d * UD[k + 1, j]
    ud = e0 * (U[k, j] - U[k + 1, j]) + e1 * d * UD[k, j] + e3 * d * UD[k + 1, j]
    return p, pd, pdd, u, ud


@numba.njit(cache=True)
def _evaluate(t, d, P, PD, PDD, U, UD, sea, depth):
    """Kernel of :meth:`Trajectory.evaluate`; see the module docstring for the construction."""
    n_t = t.shape[0]
    R = np.empty((n_t, 3))
    V = np.empty((n_t, 3))
    A = np.empty((n_t, 3))
    C = np.empty((n_t, 3, 3))
    W = np.empty((n_t, 3))
    kmax = P.shape[0] - 2
    q0, q1, q2 = _DIAG[0], _DIAG[1], _DIAG[2]
    for i in range(n_t):
        k = int(np.floor(t[i] / d))
        k = min(max(k, 0), kmax)
        tau = (t[i] - k * d) / d
        t2 = tau * tau
        t3 = t2 * tau
        t4 = t3 * tau
        t5 = t4 * tau
        # quintic Hermite basis for position (value, d/dt, d2/dt2); h0 = 1 - h3 is folded in
        h1 = tau - 6 * t3 + 8 * t4 - 3 * t5
        h2 = 0.5 * (t2 - 3 * t3 + 3 * t4 - t5)
        h3 = 10 * t3 - 15 * t4 + 6 * t5
        h4 = -4 * t3 + 7 * t4 - 3 * t5
        h5 = 0.5 * (t3 - 2 * t4 + t5)
        g1 = (1 - 18 * t2 + 32 * t3 - 15 * t4) / d
        g2 = 0.5 * (2 * tau - 9 * t2 + 12 * t3 - 5 * t4) / d
        g3 = (30 * t2 - 60 * t3 + 30 * t4) / d
        g4 = (-12 * t2 + 28 * t3 - 15 * t4) / d
        g5 = 0.5 * (3 * t2 - 8 * t3 + 5 * t4) / d
        f1 = (-36 * tau + 96 * t2 - 60 * t3) / (d * d)
        f2 = 0.5 * (2 - 18 * tau + 36 * t2 - 20 * t3) / (d * d)
        f3 = (60 * tau - 180 * t2 + 120 * t3) / (d * d)
        f4 = (-24 * tau + 84 * t2 - 60 * t3) / (d * d)
        f5 = 0.5 * (6 * tau - 24 * t2 + 20 * t3) / (d * d)
        # cubic Hermite basis for the heading vector
        c1 = t3 - 2 * t2 + tau
        c2 = -2 * t3 + 3 * t2
        c3 = t3 - t2
        c0 = 1.0 - c2
        e0 = (6 * t2 - 6 * tau) / d
        e1 = (3 * t2 - 4 * tau + 1) / d
        e3 = (3 * t2 - 2 * tau) / d
        hb = (h1, h2, h3, h4, h5, g1, g2, g3, g4, g5, f1, f2, f3, f4, f5, c0, c1, c2, c3, e0, e1, e3)
        x0_ = _herm(P, PD, PDD, U, UD, k, 0, d, hb)
        x1_ = _herm(P, PD, PDD, U, UD, k, 1, d, hb)
        x2_ = _herm(P, PD, PDD, U, UD, k, 2, d, hb)
        p = (x0_[0], x1_[0], x2_[0])
        pd = (x0_[1], x1_[1], x2_[1])
        pdd = (x0_[2], x1_[2], x2_[2])
        uu = (x0_[3], x1_[3], x2_[3])
        ud = (x0_[4], x1_[4], x2_[4])
        # ellipsoid normal and its derivatives
        g = (p[0] * q0, p[1] * q1, p[2] * q2)
        gd = (pd[0] * q0, pd[1] * q1, pd[2] * q2)
        gdd = (pdd[0] * q0, pdd[1] * q1, pdd[2] * q2)
        s = np.sqrt(_td(g, g))
        n = (g[0] / s, g[1] / s, g[2] / s)
        sd = _td(n, gd)
        nd = _tl(1.0 / s, gd, -sd / s, n)
        sdd = _td(nd, gd) + _td(n, gdd)
        ndd = _tl(1.0 / s, _tl(1.0, gdd, -2.0 * sd, nd), -sdd / s, n)
        # heave and depth along the normal
        h, hd, hdd = _sin3(t[i], sea[9], sea[10], sea[11])
        h -= depth
        rr = _tl(1.0, p, h, n)
        vv = _tl(1.0, _tl(1.0, pd, hd, n), h, nd)
        aa = _tl(1.0, _tl(1.0, pdd, hdd, n), 1.0, _tl(2.0 * hd, nd, h, ndd))
        for j in range(3):
            R[i, j] = rr[j]
            V[i, j] = vv[j]
            A[i, j] = aa[j]
        # track frame
        un = _td(uu, n)
        w = _tl(1.0, uu, -un, n)
        wd = _tl(1.0, _tl(1.0, ud, -(_td(ud, n) + _td(uu, nd)), n), -un, nd)
        wn = np.sqrt(_td(w, w))
        x = (w[0] / wn, w[1] / wn, w[2] / wn)
        xd = _tl(1.0 / wn, wd, -_td(x, wd) / wn, x)
        z = (-n[0], -n[1], -n[2])
        zd = (-nd[0], -nd[1], -nd[2])
        y = _tc(z, x)
        yd = _tl(1.0, _tc(zd, x), 1.0, _tc(z, xd))
        om = _tl(0.5, _tl(1.0, _tc(x, xd), 1.0, _tc(y, yd)), 0.5, _tc(z, zd))
        # hull oscillation (ZYX Euler) relative to the track frame
        rl, rld, _ = _sin3(t[i], sea[0], sea[1], sea[2])
        pt, ptd, _ = _sin3(t[i], sea[3], sea[4], sea[5])
        yw, ywd, _ = _sin3(t[i], sea[6], sea[7], sea[8])
        sr, cr, sp, cp, sy, cy = np.sin(rl), np.cos(rl), np.sin(pt), np.cos(pt), np.sin(yw), np.cos(yw)
        # rows of C_tb
        r0 = (cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr)
        r1 = (sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr)
        r2 = (-sp, cp * sr, cp * cr)
        for a_ in range(3):
            for b_ in range(3):
                C[i, a_, b_] = x[a_] * r0[b_] + y[a_] * r1[b_] + z[a_] * r2[b_]
        W[i, 0] = C[i, 0, 0] * om[0] + C[i, 1, 0] * om[1] + C[i, 2, 0] * om[2] + rld - ywd * sp
        W[i, 1] = C[i, 0, 1] * om[0] + C[i, 1, 1] * om[1] + C[i, 2, 1] * om[2] + ptd * cr + ywd * sr * cp
        W[i, 2] = C[i, 0, 2] * om[0] + C[i, 1, 2] * om[1] + C[i, 2, 2] * om[2] - ptd * sr + ywd * cr * cp
    return R, V, A, C, W


# ----------------------------------------------------------------------------- generation
def generate(route: Route, sea: SeaState, duration_s: float, knot_s: float = 10.0) -> Trajectory:
    """Sail a route and return the true trajectory.

    Parameters
    ----------
    route : Route
        Waypoints, speeds, track kind and ship-handling limits.
    sea : SeaState
        Sea-state motion (amplitudes, periods, phases).
    duration_s : float
        Voyage length, s.
    knot_s : float
        Hermite knot spacing, s (choose a multiple of the IMU sample interval).

    Raises
    ------
    ValueError
        If the route cannot be sailed (a stationary ship at a pole, a rhumb line through a pole,
        antipodal waypoints), naming the problem.
    """
    if not (duration_s > 0 and np.isfinite(duration_s)):
        raise ValueError(f"duration_s: expected a positive finite number, got {duration_s!r}")
    n_knots = int(np.ceil(duration_s / knot_s)) + 2
    wps_deg = np.asarray(route.waypoints_deg, float).reshape(-1, 2)
    lat = wps_deg[:, 0] * DEG
    lon = wps_deg[:, 1] * DEG
    wps = frames.ecef_from_lla(lat, lon, np.zeros_like(lat)).reshape(-1, 3)
    if route.stationary:
        if abs(wps_deg[0, 0]) > 90.0 - 1e-9:
            raise ValueError("route: a stationary ship exactly at a pole has no defined heading; move it off the pole")
        Cen = frames.C_en(lat[0], lon[0])
        hd = route.heading_deg * DEG
        u0 = Cen[:, 0] * np.cos(hd) + Cen[:, 1] * np.sin(hd)
        P = np.repeat(wps[:1], n_knots, 0)
        Z = np.zeros_like(P)
        return Trajectory(duration_s, knot_s, P, Z, Z.copy(), np.repeat(u0[None], n_knots, 0), Z.copy(),
                          np.zeros(n_knots, np.int64), route, sea)
    modes = np.array([0 if route.track == "great_circle" else 1] * (len(wps) - 1), np.int64)
    for i in range(len(wps) - 1):
        cosang = np.dot(wps[i], wps[i + 1]) / (np.linalg.norm(wps[i]) * np.linalg.norm(wps[i + 1]))
        if cosang < np.cos(179.0 * DEG):
            raise ValueError(f"route: leg {i + 1} joins nearly antipodal waypoints; its great circle is undefined")
        if modes[i] == 1 and (abs(wps_deg[i, 0]) >= 89.999 or abs(wps_deg[i + 1, 0]) >= 89.999):
            raise ValueError(f"route: leg {i + 1} is a rhumb line to or from a pole, which is undefined")
    speeds = np.asarray(route.speed_kn, float) * KNOT
    if speeds.size == 1:
        speeds = np.repeat(speeds, len(wps) - 1)
    n0 = wps[0] * _DIAG
    n0 /= np.linalg.norm(n0)
    d0 = _desired_dir(wps[0], n0, wps[1], lat[1], lon[1], modes[0])
    v0 = 0.0 if route.start_at_rest else speeds[0]
    x0 = np.concatenate([wps[0], d0, [v0, 0.0]])
    h = 1.0
    steps = int(round(knot_s / h))
    r_max = route.turn_rate_dps * DEG
    P, PD, PDD, U, UD, LEG = _sail(x0, wps, lat, lon, modes, speeds, r_max, 20.0, 8.0,
                                   route.accel_mps2, 30.0, n_knots, steps, knot_s / steps)
    return Trajectory(duration_s, knot_s, P, PD, PDD, U, UD, LEG, route, sea)
