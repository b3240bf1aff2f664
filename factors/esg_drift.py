"""ESG drift factor: the drift coefficients of free electrostatic gyros and the error state of the
ESG INS, linked across the nodes of a graph (issue 11 part 3; DOMAIN.md section 3 item 5).

The ESG INS (:mod:`ins_fg.ins.esg`) computes its attitude in inertial space from two free rotors'
spin axes, and its position from that attitude, the vertical and sidereal time. Its linear error
model (:mod:`ins_fg.ins.esg_error_model`) has no dynamics of its own: with ``theta_j`` the turn of
rotor j's spin axis from the direction the computer stores for it (inertial axes, rad),

``theta_j' = C_ic(t) omega_j(t)``, ``omega_j = s_j x D_j(s_j, f)`` (case axes, rad/s),

and the deterministic drift ``D_j`` is linear in the rotor's coefficients (``k1, k3, q0, q1,
mass_unbalance, anisoelastic``; :func:`ins_fg.sensors.esg.drift_basis`). Evaluated along the
*known* spin-axis history (the pick-off readouts in case axes, the computed platform attitude in
inertial axes, the specific force from the INS's own output), the transition between nodes is

``x_{k+1} = Phi_k x_k + Psi_k c + w_k``, ``w_k ~ N(0, Qd_k)``,

with ``c`` the static coefficients and ``Psi_k = int_{t_k}^{t_k+1} C_ic (s x B(s, f)) dt`` per rotor.

Variables (:class:`EsgLayout`)
    Per node (dynamic): ``theta_1``, ``theta_2`` (6, rad, inertial axes); when the model has them,
    the random drift rates per rotor in case axes, a first-order Markov rate ``m_j`` (6, rad/s)
    and a rate random walk ``w_j`` (6, rad/s), which drive ``theta_j`` through ``C_ic P_j`` (``P_j``
    the projection perpendicular to the spin axis); and a first-order Markov accelerometer error
    in platform x, y (2, m/s^2), which tilts the indicated vertical. Static: the 12 drift
    coefficients (rotor 1 then rotor 2, in the order of ``COEF_NAMES``, SI), the accelerometer
    bias in platform x, y (2, m/s^2) and, when their prior is not zero, the four pick-off zero
    offsets ``[az1, el1, az2, el2]`` (rad).

Discretisation (stated accuracy)
    On a sub-step grid (the caller's: every ``substep_s`` of the INS output plus the nodes) the
    integrands are evaluated at the grid points and integrated by the trapezoid rule, summed per
    node interval (``numpy.add.reduceat``, vectorised over the whole voyage). The integrands turn
    with the case attitude in inertial space (Earth rate plus the wander rate), so the error is
    ``(omega h)^2 / 12`` relative, 2e-6 for 60 s sub-steps. The process noise of the random
    states is integrated the same way: for a rate driven by white noise of density ``q`` the
    covariance of the angle it adds is ``q^2 int H H^T dt`` with ``H(t) = int_t^{t_k+1} C_ic P dt``,
    exactly for the random walk and to first order in ``h / tau`` for the Markov rate (whose
    decay over the interval is kept exactly in ``Phi``). A white angle noise floor
    :data:`THETA_WHITE_FLOOR_RTS` keeps ``Qd`` positive definite along the spin axes (which no
    drift turns).

Measurements (:func:`fix_jacobians`)
    INS position minus a fix, north and east (m), is linear in the state:
    ``dlat = -phi_e - dd_n``, ``dlon cos(lat) = phi_n - dd_e`` with ``phi = -A^-1 (P_1 theta_1 +
    P_2 theta_2)`` the error of the two-vector attitude (plus the pick-off offsets' turns of the
    read axes) and ``dd = -nabla_perp / g`` the tilt of the indicated down from the accelerometer
    error, as in :func:`ins_fg.ins.esg_error_model.outputs`.

Units and frames: SI (rad, rad/s, m/s^2, m, s); vectors in inertial (i), case = platform (c), NED
(n) axes as named. Arrays are vectorised over grid points, intervals or nodes.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from factors import ins_drift as dr
from ins_fg import earth
from ins_fg.sensors.esg import COEF_NAMES, COEF_SCALE_SI, COEF_UNITS, N_ROTORS, drift_basis

THETA_WHITE_FLOOR_RTS = 1e-10
"""White angle noise on each spin-axis state, rad/sqrt(s) (a longitude random walk of about 1 m over
30 days): keeps Qd positive definite along the spin axes, which no drift turns."""
ARCSEC = np.pi / 180.0 / 3600.0
UNIT_SUFFIX = {"deg/h": "degph", "deg/h/g": "degph_per_g", "deg/h/g^2": "degph_per_g2"}


@dataclass
class EsgDriftModel:
    """What the estimator assumes of the ESG INS's errors (SI units; zero switches a term off).

    Attributes
    ----------
    coef_sigma : (2, 6) prior 1-sigma of each rotor's drift coefficients (order ``COEF_NAMES``),
        SI (rad/s, rad/s per m/s^2, rad/s per (m/s^2)^2). The prior mean is zero.
    rrw_rts : rate random walk of each rotor's drift, rad/s per sqrt(s).
    markov_sigma_radps, markov_tau_s : first-order Markov drift rate, 1-sigma (rad/s) and
        correlation time (s).
    accel_bias_sigma_mps2 : prior 1-sigma of the accelerometer bias in platform x, y, m/s^2.
    accel_markov_sigma_mps2, accel_markov_tau_s : first-order Markov accelerometer error, m/s^2, s.
    pickoff_bias_sigma_rad : prior 1-sigma of the pick-off zero offsets ``[az1, el1, az2, el2]``,
        rad (all zero: not estimated).
    theta_white_rts : white angle noise on each spin axis, rad/sqrt(s) (floor, see module).
    """

    coef_sigma: NDArray
    rrw_rts: float = 0.0
    markov_sigma_radps: float = 0.0
    markov_tau_s: float = 86400.0
    accel_bias_sigma_mps2: float = 0.0
    accel_markov_sigma_mps2: float = 0.0
    accel_markov_tau_s: float = 3600.0
    pickoff_bias_sigma_rad: NDArray = field(default_factory=lambda: np.zeros(4))
    theta_white_rts: float = THETA_WHITE_FLOOR_RTS

    def __post_init__(self) -> None:
        self.coef_sigma = np.broadcast_to(np.asarray(self.coef_sigma, float), (N_ROTORS, len(COEF_NAMES))).copy()
        self.pickoff_bias_sigma_rad = np.broadcast_to(np.asarray(self.pickoff_bias_sigma_rad, float), (4,)).copy()
        if np.any(self.coef_sigma <= 0):
            raise ValueError("EsgDriftModel.coef_sigma: every drift coefficient needs a positive prior sigma "
                             "(a coefficient the voyage cannot observe then keeps its prior)")
        for k in ("markov_tau_s", "accel_markov_tau_s"):
            if not getattr(self, k) > 0:
                raise ValueError(f"EsgDriftModel.{k} = {getattr(self, k)!r}: expected a positive time")

    def to_dict(self) -> dict:
        d = asdict(self)
        return {k: (np.asarray(v).tolist() if isinstance(v, np.ndarray) else v) for k, v in d.items()}

    @classmethod
    def from_dict(cls, d: dict) -> "EsgDriftModel":
        return cls(**{k: (np.asarray(v, float) if isinstance(v, list) else v) for k, v in d.items()})


@dataclass
class EsgLayout:
    """Where each variable sits: ``dyn`` slices of the node state (``d`` wide), ``static`` slices of
    the static variable (``p`` wide), and the static parameters' names in named units with the
    factors from SI (``value_named = value_si * static_factor``)."""

    d: int
    p: int
    dyn: dict
    static: dict
    static_names: list
    static_factor: NDArray
    dyn_names: list


def layout(model: EsgDriftModel) -> EsgLayout:
    """The variables of ``model`` (see the module docstring)."""
    dyn, names = {"theta": slice(0, 6)}, [f"theta{j + 1}_{a}_rad" for j in range(2) for a in "xyz"]
    d = 6
    if model.markov_sigma_radps > 0:
        dyn["markov"] = slice(d, d + 6)
        names += [f"markov{j + 1}_{a}_radps" for j in range(2) for a in "xyz"]
        d += 6
    if model.rrw_rts > 0:
        dyn["rw"] = slice(d, d + 6)
        names += [f"rw{j + 1}_{a}_radps" for j in range(2) for a in "xyz"]
        d += 6
    if model.accel_markov_sigma_mps2 > 0:
        dyn["accel_markov"] = slice(d, d + 2)
        names += ["accel_markov_x_mps2", "accel_markov_y_mps2"]
        d += 2
    static = {"coef": slice(0, 12)}
    snames, fac = [], []
    for j in range(N_ROTORS):
        for k in COEF_NAMES:
            snames.append(f"rotor{j + 1}_{k}_{UNIT_SUFFIX[COEF_UNITS[k]]}")
            fac.append(1.0 / COEF_SCALE_SI[k])
    p = 12
    static["accel_bias"] = slice(p, p + 2)
    snames += ["accel_bias_x_ug", "accel_bias_y_ug"]
    fac += [1.0 / (1e-6 * 9.80665)] * 2
    p += 2
    if np.any(model.pickoff_bias_sigma_rad > 0):
        static["pickoff_bias"] = slice(p, p + 4)
        snames += ["pickoff_bias_az1_arcsec", "pickoff_bias_el1_arcsec", "pickoff_bias_az2_arcsec",
                   "pickoff_bias_el2_arcsec"]
        fac += [1.0 / ARCSEC] * 4
        p += 4
    return EsgLayout(d, p, dyn, static, snames, np.array(fac), names)


def prior_sigmas(model: EsgDriftModel, lay: EsgLayout, theta0_sigma_rad: float) -> tuple[NDArray, NDArray]:
    """Prior 1-sigma of the first node's state (d,) and of the static parameters (p,), SI.

    ``theta0_sigma_rad`` is the alignment error of the stored spin axes (each component); the
    random rates start at their stationary sigma (Markov) or at a small fraction of the
    coefficient prior (random walk: it starts at zero, the floor only keeps the prior proper).
    """
    xs = np.zeros(lay.d)
    xs[lay.dyn["theta"]] = theta0_sigma_rad
    if "markov" in lay.dyn:
        xs[lay.dyn["markov"]] = model.markov_sigma_radps
    if "rw" in lay.dyn:
        xs[lay.dyn["rw"]] = max(model.rrw_rts * 60.0, 1e-3 * float(model.coef_sigma.min()))
    if "accel_markov" in lay.dyn:
        xs[lay.dyn["accel_markov"]] = model.accel_markov_sigma_mps2
    ts = np.zeros(lay.p)
    ts[lay.static["coef"]] = model.coef_sigma.reshape(-1)
    ts[lay.static["accel_bias"]] = max(model.accel_bias_sigma_mps2, 1e-7)
    if "pickoff_bias" in lay.static:
        ts[lay.static["pickoff_bias"]] = np.maximum(model.pickoff_bias_sigma_rad, 1e-3 * ARCSEC)
    return xs, ts


@dataclass
class EsgGeometry:
    """The known spin-axis history on a time grid (n points).

    Attributes
    ----------
    t_s : (n,) s. C_ic : (n, 3, 3) case (= platform) -> inertial. C_ni : (n, 3, 3) inertial -> NED.
    s_c : (n, 2, 3) unit spin axes in case axes. f_c_mps2 : (n, 3) specific force, case axes.
    lat_rad, height_m : (n,) position. g_mps2 : (n,) the magnitude of the specific force the level
        reference sees (the gravity).
    """

    t_s: NDArray
    C_ic: NDArray
    C_ni: NDArray
    s_c: NDArray
    f_c_mps2: NDArray
    lat_rad: NDArray
    height_m: NDArray
    g_mps2: NDArray

    @property
    def s_i(self) -> NDArray:
        """(n, 2, 3) spin axes in inertial axes."""
        return np.einsum("nij,nkj->nki", self.C_ic, self.s_c)

    def take(self, idx: ArrayLike) -> "EsgGeometry":
        idx = np.asarray(idx)
        return EsgGeometry(*(getattr(self, f)[idx] for f in ("t_s", "C_ic", "C_ni", "s_c", "f_c_mps2", "lat_rad",
                                                              "height_m", "g_mps2")))


def _cross_cols(s: NDArray, B: NDArray) -> NDArray:
    """``s x B[:, :, c]`` for every column c: s (n, 3), B (n, 3, m) -> (n, 3, m)."""
    return np.swapaxes(np.cross(s[:, None, :], np.swapaxes(B, 1, 2)), 1, 2)


def coefficient_rates(geo: EsgGeometry) -> NDArray:
    """``d theta / dt`` per unit coefficient: (n, 6, 12), rows theta_1, theta_2 (inertial), columns
    the coefficients of rotor 1 then rotor 2 (SI)."""
    n = len(geo.t_s)
    B = np.zeros((n, 6, 12))
    for j in range(N_ROTORS):
        s = geo.s_c[:, j]
        Bj = drift_basis(s, geo.f_c_mps2)  # (n, 3, 6): D = Bj c
        B[:, 3 * j:3 * j + 3, 6 * j:6 * j + 6] = geo.C_ic @ _cross_cols(s, Bj)  # omega = s x D
    return B


def rate_coupling(geo: EsgGeometry) -> NDArray:
    """``d theta / dt`` per unit random drift rate in case axes: (n, 6, 6) = blockdiag(C_ic P_1,
    C_ic P_2), ``P_j = I - s_j s_j^T`` (case axes)."""
    n = len(geo.t_s)
    G = np.zeros((n, 6, 6))
    for j in range(N_ROTORS):
        s = geo.s_c[:, j]
        P = np.eye(3)[None] - s[:, :, None] * s[:, None, :]
        G[:, 3 * j:3 * j + 3, 3 * j:3 * j + 3] = geo.C_ic @ P
    return G


def transitions(model: EsgDriftModel, geo: EsgGeometry, node_idx: ArrayLike) -> dr.Transitions:
    """Discrete transitions between consecutive nodes, vectorised over the voyage.

    Parameters
    ----------
    model : EsgDriftModel
    geo : EsgGeometry on the sub-step grid (the nodes among its points; the first and last points
        are nodes).
    node_idx : (N,) int, increasing indices of the nodes in ``geo``.

    Returns
    -------
    factors.ins_drift.Transitions
        ``Phi`` (N-1, d, d), ``Psi`` (N-1, d, p), ``Qd``, ``W`` (``W^T W = Qd^-1``), ``t_s`` the
        node times (s, from the first node), ``A_mid`` zeros (no continuous dynamics to carry).
    """
    lay = layout(model)
    d, p = lay.d, lay.p
    ni = np.asarray(node_idx, int)
    t = geo.t_s
    if len(ni) < 2 or np.any(np.diff(ni) <= 0) or ni[0] != 0 or ni[-1] != len(t) - 1:
        raise ValueError("esg_drift.transitions: node_idx must be increasing, start at the grid's first point and "
                         "end at its last")
    h = np.diff(t)
    starts = ni[:-1]
    N1 = len(starts)
    Delta = t[ni[1:]] - t[ni[:-1]]
    sub_iv = np.searchsorted(ni, np.arange(len(h)), side="right") - 1  # interval of each sub-step
    hh = 0.5 * h[:, None, None]

    def per_interval(inc: NDArray) -> NDArray:
        return np.add.reduceat(inc, starts, axis=0)

    Bc = coefficient_rates(geo)
    Phi = np.repeat(np.eye(d)[None], N1, axis=0)
    Psi = np.zeros((N1, d, p))
    Psi[:, 0:6, lay.static["coef"]] = per_interval(hh * (Bc[1:] + Bc[:-1]))
    Qd = np.zeros((N1, d, d))
    th = lay.dyn["theta"]
    Qd[:, th, th] += model.theta_white_rts**2 * Delta[:, None, None] * np.eye(6)[None]
    if "markov" in lay.dyn or "rw" in lay.dyn:
        G = rate_coupling(geo)
        inc = hh * (G[1:] + G[:-1])  # (ns, 6, 6)
        cum = np.concatenate([np.zeros((1, 6, 6)), np.cumsum(inc, axis=0)])  # at the grid points
        Gam = cum[ni[1:]] - cum[ni[:-1]]  # the integral of C_ic P over each interval
        # H(t) = int_t^{t_k+1} C_ic P, at each sub-step's two ends
        end = cum[ni[1:]][sub_iv]
        H0 = end - cum[:-1]
        H1 = end - cum[1:]
        HH_k = per_interval(hh * (H0 @ np.swapaxes(H0, 1, 2) + H1 @ np.swapaxes(H1, 1, 2)))
        Hint_k = per_interval(hh * (H0 + H1))
        if "markov" in lay.dyn:
            sl = lay.dyn["markov"]
            tau = model.markov_tau_s
            ref = t[ni[sub_iv]]
            e0 = np.exp(-(t[:-1] - ref) / tau)[:, None, None]
            e1 = np.exp(-(t[1:] - ref) / tau)[:, None, None]
            e_end = np.exp(-Delta / tau)
            Phi[:, th, sl] = per_interval(hh * (e0 * G[:-1] + e1 * G[1:]))
            Phi[:, sl, sl] = e_end[:, None, None] * np.eye(6)[None]
            q2 = 2.0 * model.markov_sigma_radps**2 / tau
            Qd[:, th, th] += q2 * HH_k
            Qd[:, th, sl] += q2 * Hint_k
            Qd[:, sl, th] += q2 * np.swapaxes(Hint_k, 1, 2)
            Qd[:, sl, sl] += (model.markov_sigma_radps**2 * (1.0 - e_end**2))[:, None, None] * np.eye(6)
        if "rw" in lay.dyn:
            sl = lay.dyn["rw"]
            K2 = model.rrw_rts**2
            Phi[:, th, sl] = Gam
            Qd[:, th, th] += K2 * HH_k
            Qd[:, th, sl] += K2 * Hint_k
            Qd[:, sl, th] += K2 * np.swapaxes(Hint_k, 1, 2)
            Qd[:, sl, sl] += K2 * Delta[:, None, None] * np.eye(6)
    if "accel_markov" in lay.dyn:
        sl = lay.dyn["accel_markov"]
        ea = np.exp(-Delta / model.accel_markov_tau_s)
        Phi[:, sl, sl] = ea[:, None, None] * np.eye(2)
        Qd[:, sl, sl] = (model.accel_markov_sigma_mps2**2 * (1.0 - ea**2))[:, None, None] * np.eye(2)
    W, Qeff, n_fl = dr.whitening(Qd)
    return dr.Transitions(t[ni] - t[ni[0]], Phi, Psi, Qeff, W, np.zeros((N1, d, d)), n_fl)


def output_jacobians(lay: EsgLayout, geo: EsgGeometry) -> tuple[NDArray, NDArray, NDArray, NDArray]:
    """Linear maps from the variables to the INS's output errors at the points of ``geo``.

    Returns
    -------
    Jr_x : (n, 2, d), Jr_s : (n, 2, p)
        North and east position error (INS minus truth), m.
    Je_x : (n, 3, d), Je_s : (n, 3, p)
        Attitude error ``eps`` (computed = ``exp(eps)`` true, NED), rad: roll and pitch from the
        level error, heading from the two-vector attitude.
    """
    n = len(geo.t_s)
    s_i = geo.s_i
    P = np.eye(3)[None, None] - s_i[..., :, None] * s_i[..., None, :]  # (n, 2, 3, 3)
    Ainv = np.linalg.inv(P[:, 0] + P[:, 1])
    # phi_i = M_x x + M_s c
    M_x = np.zeros((n, 3, lay.d))
    M_x[:, :, 0:3] = -Ainv @ P[:, 0]
    M_x[:, :, 3:6] = -Ainv @ P[:, 1]
    M_s = np.zeros((n, 3, lay.p))
    if "pickoff_bias" in lay.static:
        from ins_fg.ins.esg import pickoff_angles

        az, el = pickoff_angles(geo.s_c)  # (n, 2)
        d_az = np.stack([-np.cos(el) * np.sin(az), np.cos(el) * np.cos(az), np.zeros_like(az)], axis=-1)
        d_el = np.stack([-np.sin(el) * np.cos(az), -np.sin(el) * np.sin(az), np.cos(el)], axis=-1)
        c0 = lay.static["pickoff_bias"].start
        for j in range(N_ROTORS):
            for a, dv in enumerate((d_az[:, j], d_el[:, j])):
                turn = np.cross(s_i[:, j], np.einsum("nij,nj->ni", geo.C_ic, dv))
                M_s[:, :, c0 + 2 * j + a] = -np.einsum("nij,nj->ni", Ainv, turn)
    phi_x = geo.C_ni @ M_x  # NED
    phi_s = geo.C_ni @ M_s
    # the level error: dd_ned = C_np dd_p, dd_p = -(nabla_x, nabla_y, 0) / g
    C_np = geo.C_ni @ geo.C_ic
    L = -C_np[:, :, 0:2] / geo.g_mps2[:, None, None]  # (n, 3, 2)
    dd_x = np.zeros((n, 3, lay.d))
    dd_s = np.zeros((n, 3, lay.p))
    if "accel_markov" in lay.dyn:
        dd_x[:, :, lay.dyn["accel_markov"]] = L
    dd_s[:, :, lay.static["accel_bias"]] = L
    R_N, R_E = earth.radii_of_curvature(geo.lat_rad)
    rn = (R_N + geo.height_m)[:, None]
    re = (R_E + geo.height_m)[:, None]
    # dr_n = (R_N + h) dlat = -(R_N + h)(phi_e + dd_n); dr_e = (R_E + h)(phi_n - dd_e)
    Jr_x = np.stack([-rn * (phi_x[:, 1] + dd_x[:, 0]), re * (phi_x[:, 0] - dd_x[:, 1])], axis=1)
    Jr_s = np.stack([-rn * (phi_s[:, 1] + dd_s[:, 0]), re * (phi_s[:, 0] - dd_s[:, 1])], axis=1)
    # eps = (dd_e, -dd_n, phi_d + (phi_n - dd_e) tan(lat))
    tl = np.tan(geo.lat_rad)[:, None]
    Je_x = np.stack([dd_x[:, 1], -dd_x[:, 0], phi_x[:, 2] + tl * (phi_x[:, 0] - dd_x[:, 1])], axis=1)
    Je_s = np.stack([dd_s[:, 1], -dd_s[:, 0], phi_s[:, 2] + tl * (phi_s[:, 0] - dd_s[:, 1])], axis=1)
    return Jr_x, Jr_s, Je_x, Je_s


def fix_residuals(lay: EsgLayout, geo: EsgGeometry, z_ned_m: ArrayLike, cov_ne_m2: ArrayLike
                  ) -> tuple[NDArray, NDArray, NDArray]:
    """Whitened fix residuals at zero state and their Jacobians, at the fix nodes (points of ``geo``).

    Parameters
    ----------
    z_ned_m : (n, 2) INS position minus the fix, north and east, m.
    cov_ne_m2 : (n, 2, 2) covariance of that difference, m^2.

    Returns
    -------
    r0 : (n, 2), A_x : (n, 2, d), A_s : (n, 2, p); the residual is ``r0 + A_x x + A_s c``.
    """
    Jr_x, Jr_s, _, _ = output_jacobians(lay, geo)
    Wm = np.linalg.inv(np.linalg.cholesky(np.asarray(cov_ne_m2, float)))
    return -np.einsum("nij,nj->ni", Wm, np.asarray(z_ned_m, float)), Wm @ Jr_x, Wm @ Jr_s


def frame_drift_rates(lay: EsgLayout, geo: EsgGeometry) -> NDArray:
    """The computed platform frame's drift angular velocity per unit static parameter, inertial
    axes: (n, 3, p) (``d phi / dt`` from the coefficients: ``-A^-1 (P_1 omega_1 + P_2 omega_2)``)."""
    s_i = geo.s_i
    P = np.eye(3)[None, None] - s_i[..., :, None] * s_i[..., None, :]
    Ainv = np.linalg.inv(P[:, 0] + P[:, 1])
    B = coefficient_rates(geo)
    out = np.zeros((len(geo.t_s), 3, lay.p))
    out[:, :, lay.static["coef"]] = -Ainv @ (P[:, 0] @ B[:, 0:3] + P[:, 1] @ B[:, 3:6])
    return out


__all__ = ["EsgDriftModel", "EsgLayout", "EsgGeometry", "layout", "prior_sigmas", "coefficient_rates",
           "rate_coupling", "transitions", "output_jacobians", "fix_residuals", "frame_drift_rates",
           "THETA_WHITE_FLOOR_RTS"]
