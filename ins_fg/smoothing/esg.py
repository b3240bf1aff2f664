"""The ESG smoothing problem: calibrate the drift of an INS on free electrostatic gyros from its
fixes, and apply a calibration forward on a leg without fixes (issue 11 part 4; docs/esg.md
section 6).

The unknowns are the ESG INS's error state at nodes every ``node_interval_s`` (the spin-axis
errors ``theta_j`` of both rotors, and the random drift and accelerometer states the model has)
and the **static** parameters: the 12 drift coefficients (per rotor ``k1, k3, q0, q1``, mass
unbalance, anisoelastic), the accelerometer bias in platform x, y (the level error) and, when
their prior is not zero, the pick-off zero offsets. The factors are those of
:mod:`factors.esg_drift`, evaluated along the spin-axis history the INS itself recorded
(``/ins/esg``: the readouts in case axes, the wander and sidereal angles; ``/ins/nav``: the
computed position and velocity), never the truth:

* transitions ``x_{k+1} = Phi_k x_k + Psi_k c + w_k``;
* fixes: INS position minus the fix (north, east) ``= J_x x + J_s c + noise``, whose covariance is
  the fix's plus the INS position's own sample noise (level and pick-off white noise).

Each pass is a linear problem; the spin-axis errors grow to 0.03 rad over 30 days, so the problem
is relinearised along the output with the previous pass's spin-axis errors removed exactly, until
the second-order term is below ``relinearise_m`` (docs/esg.md section 6.3; the passes before the
last on coarse nodes). It runs on the shared solver (:mod:`.solver`) through the INS-output
problem's machinery: :class:`EsgProblem` is an :class:`~.ins_output.InsOutputProblem` with its own
construction (same state ``(X, c)``, blocks, forward-filter fix gate, robust reweighting, fit
status). :func:`smooth_esg` calibrates; :func:`predict` applies a calibration (its coefficients
with their covariance, and the error state at its end) to a log without fixes: the free-running
ESG monitor.
"""
from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass, fields, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from factors import esg_drift as ef
from factors import ins_drift as dr

from .. import earth, frames
from ..errors import InsFgError
from ..ins.esg import C_ei_from_theta, C_pe_true
from ..io.mcap_log import VoyageLog
from ..io.records import column
from ..rotations import exp_so3
from ..sensors.esg import COEF_NAMES, COEF_SCALE_SI, COEF_UNITS
from ..units import DEG, HOUR
from . import ins_output as io_
from . import solver as sv
from .config import from_table
from .solution import euler_jacobian, finish_summary

G0 = 9.80665
DEG_PER_H = DEG / HOUR
ARCSEC = DEG / 3600.0
MICRO_G = 1e-6 * G0
CALIBRATION_VERSION = 1
VERTICAL_VEL_SIGMA_MPS = 0.1
"""The vertical velocity follows the height reference; its sigma is stated, not estimated, m/s."""


class EsgSmoothError(InsFgError):
    """A log, setting or calibration that the ESG smoother cannot use."""


@dataclass
class EsgOptions:
    """Settings of the ESG problem (TOML table ``[smoother.esg]``; units in the names). ``None``:
    from the log's scenario when the log was simulated, else the ``esg_typical`` / ``nav_rlg`` value.

    Attributes
    ----------
    node_interval_s : time between nodes, s (default 60).
    substep_s : sub-step of the transitions' quadrature, s (default 60; never coarser than the nodes).
    conical_sigma_degph, quadrature_sigma_degph : prior 1-sigma of k1, k3 and of q0, q1, deg/h.
    mass_unbalance_sigma_degph_per_g, anisoelastic_sigma_degph_per_g2 : deg/h/g, deg/h/g^2.
    rrw_degph_rth : rate random walk of the drift, (deg/h)/sqrt(h).
    markov_sigma_degph, markov_tau_h : Markov drift rate, deg/h, h.
    accel_bias_sigma_ug, accel_markov_sigma_ug, accel_markov_tau_h, accel_vrw_ug_rthz : the
        accelerometers of the level reference: turn-on bias, Markov, white noise.
    pickoff_bias_sigma_arcsec : prior of the pick-off zero offsets (0: not estimated).
    pickoff_noise_arcsec : white noise of each pick-off reading, arcsec.
    align_sigma_arcsec : prior 1-sigma of the stored spin axes' alignment error, arcsec (None: the
        smoother's ``init_pos_sigma_m`` over the Earth's radius, at least 1 arcsec).
    t_start_s, t_end_s : smooth only the part of the log in this span (s since the log's start).
    relinearise_m, max_passes : the problem is linearised along the INS output with the spin-axis
        errors of the previous pass removed; another pass follows while the second-order term of
        the last one, ``R max|d theta| max|theta|``, exceeds ``relinearise_m`` (m), at most
        ``max_passes`` passes. The passes before the last use nodes every ``coarse_node_interval_s``
        (s) when that is coarser than ``node_interval_s``, and a plain Gauss-Newton step.
    segment_test_probability : quantile of the per-segment chi-square test.
    unobservable_ratio : a coefficient whose sigma stays above this fraction of its prior sigma
        is reported as not observable on this voyage.
    """

    node_interval_s: float = 60.0
    substep_s: float = 60.0
    conical_sigma_degph: float | None = None
    quadrature_sigma_degph: float | None = None
    mass_unbalance_sigma_degph_per_g: float | None = None
    anisoelastic_sigma_degph_per_g2: float | None = None
    rrw_degph_rth: float | None = None
    markov_sigma_degph: float | None = None
    markov_tau_h: float | None = None
    accel_bias_sigma_ug: float | None = None
    accel_markov_sigma_ug: float | None = None
    accel_markov_tau_h: float | None = None
    accel_vrw_ug_rthz: float | None = None
    pickoff_bias_sigma_arcsec: float | None = None
    pickoff_noise_arcsec: float | None = None
    align_sigma_arcsec: float | None = None
    t_start_s: float | None = None
    t_end_s: float | None = None
    segment_test_probability: float = 0.999
    unobservable_ratio: float = 0.5
    relinearise_m: float = 1.0
    max_passes: int = 6
    coarse_node_interval_s: float = 600.0

    def __post_init__(self) -> None:
        if not (isinstance(self.max_passes, int) and self.max_passes >= 1):
            raise EsgSmoothError(f"smoother.esg.max_passes = {self.max_passes!r}: expected an integer >= 1")
        for k in ("node_interval_s", "substep_s", "relinearise_m", "coarse_node_interval_s"):
            v = getattr(self, k)
            if not (isinstance(v, (int, float)) and np.isfinite(v) and v > 0):
                raise EsgSmoothError(f"smoother.esg.{k} = {v!r}: expected a positive number")
        for f in fields(self):
            v = getattr(self, f.name)
            if f.name.endswith(("_degph", "_per_g", "_per_g2", "_rth", "_ug", "_rthz", "_arcsec")) and v is not None:
                if not (isinstance(v, (int, float)) and np.isfinite(v) and v >= 0):
                    raise EsgSmoothError(f"smoother.esg.{f.name} = {v!r}: expected a non-negative number")
            if f.name.endswith("_tau_h") and v is not None and not (isinstance(v, (int, float)) and v > 0):
                raise EsgSmoothError(f"smoother.esg.{f.name} = {v!r}: expected a positive number")
        if not 0.5 < self.segment_test_probability < 1.0:
            raise EsgSmoothError("smoother.esg.segment_test_probability: expected a probability in (0.5, 1)")

    @classmethod
    def from_dict(cls, d: dict) -> "EsgOptions":
        """From a ``[smoother.esg]`` table; unknown keys are refused by name."""
        return from_table(cls, d, "smoother.esg", EsgSmoothError)


def _fill(opts: EsgOptions, log: VoyageLog) -> tuple[EsgOptions, str]:
    """Fill the unset fields from the log's scenario, else from esg_typical / nav_rlg."""
    from ..sensors.presets import ACCEL_PRESETS, GYRO_PRESETS

    o = EsgOptions(**asdict(opts))
    sc = io_.scenario_of(log)
    src = "the log's scenario" if sc else "the esg_typical and nav_rlg presets (the log has no scenario)"
    if sc is not None and sc.get("ins", {}).get("type", "strapdown") != "esg":
        raise EsgSmoothError(f"{log.path}: ins.type = {sc.get('ins', {}).get('type', 'strapdown')!r}: the ESG smoother "
                             f"takes logs of the esg INS")
    gy = dict(GYRO_PRESETS["esg_typical"])
    ac = dict(ACCEL_PRESETS["nav_rlg"])
    ins: dict = {}
    if sc:
        gp = sc.get("gyro", {}).get("preset")
        gy = {**(dict(GYRO_PRESETS[gp]) if gp in GYRO_PRESETS else {}), **sc.get("gyro", {})}
        ap = sc.get("accel", {}).get("preset")
        ac = {**(dict(ACCEL_PRESETS[ap]) if ap in ACCEL_PRESETS else {}), **sc.get("accel", {})}
        ins = sc.get("ins", {})

    def put(name, value):
        if getattr(o, name) is None:
            setattr(o, name, float(value))

    def spread(fixed_keys, sig_key, floor):
        fixed = max(float(np.max(np.abs(gy.get(k, [0.0])))) for k in fixed_keys)
        return max(float(np.hypot(gy.get(sig_key, 0.0), fixed)), floor)

    put("conical_sigma_degph", spread(["esg_conical_k1_degph", "esg_conical_k3_degph"], "esg_conical_sigma_degph", 1e-4))
    put("quadrature_sigma_degph", spread(["esg_quadrature_q0_degph", "esg_quadrature_q1_degph"],
                                         "esg_quadrature_sigma_degph", 1e-4))
    put("mass_unbalance_sigma_degph_per_g", spread(["esg_mass_unbalance_degph_per_g"],
                                                   "esg_mass_unbalance_sigma_degph_per_g", 1e-4))
    put("anisoelastic_sigma_degph_per_g2", spread(["esg_anisoelastic_degph_per_g2"],
                                                  "esg_anisoelastic_sigma_degph_per_g2", 1e-4))
    put("rrw_degph_rth", gy.get("rrw_degph_rth", 0.0))
    put("markov_sigma_degph", gy.get("markov_sigma_degph", 0.0))
    put("markov_tau_h", gy.get("markov_tau_h", 24.0))
    abias = float(np.max(np.abs(ac.get("bias_ug", [0.0]))))
    put("accel_bias_sigma_ug", max(float(np.hypot(ac.get("bias_sigma_ug", 0.0), abias)), 1.0))
    put("accel_markov_sigma_ug", ac.get("markov_sigma_ug", 0.0))
    put("accel_markov_tau_h", ac.get("markov_tau_h", 1.0))
    put("accel_vrw_ug_rthz", ac.get("vrw_ug_rthz", 0.0))
    pb = ins.get("esg_pickoff_bias_arcsec", [0.0, 0.0, 0.0, 0.0]) if sc else [1.0]
    put("pickoff_bias_sigma_arcsec", float(np.max(np.abs(pb))))
    put("pickoff_noise_arcsec", ins.get("esg_pickoff_noise_arcsec", 0.0) if sc else 0.05)
    return o, src


def drift_model(o: EsgOptions) -> ef.EsgDriftModel:
    """The :class:`factors.esg_drift.EsgDriftModel` of filled options (SI)."""
    per = {"k1": o.conical_sigma_degph, "k3": o.conical_sigma_degph, "q0": o.quadrature_sigma_degph,
           "q1": o.quadrature_sigma_degph, "mass_unbalance": o.mass_unbalance_sigma_degph_per_g,
           "anisoelastic": o.anisoelastic_sigma_degph_per_g2}
    sig = np.array([per[k] * COEF_SCALE_SI[k] for k in COEF_NAMES])
    return ef.EsgDriftModel(
        np.stack([sig, sig]), rrw_rts=o.rrw_degph_rth * DEG_PER_H / 60.0,
        markov_sigma_radps=o.markov_sigma_degph * DEG_PER_H, markov_tau_s=o.markov_tau_h * HOUR,
        accel_bias_sigma_mps2=o.accel_bias_sigma_ug * MICRO_G, accel_markov_sigma_mps2=o.accel_markov_sigma_ug * MICRO_G,
        accel_markov_tau_s=o.accel_markov_tau_h * HOUR, pickoff_bias_sigma_rad=np.full(4, o.pickoff_bias_sigma_arcsec * ARCSEC))


# ----------------------------------------------------------------------------- the log
def _readouts(log: VoyageLog, t: NDArray) -> dict:
    """The ``/ins/esg`` readouts on the /ins/nav times ``t``: spin axes in case axes (n, 2, 3), the
    wander and sidereal angles (rad, unwrapped)."""
    recs = log.json_topics.get("/ins/esg")
    if not recs:
        raise EsgSmoothError(f"{log.path}: no /ins/esg readouts: the ESG smoother needs the spin axes the INS read "
                             f"(ins_fg.EsgReadout)")
    try:
        rt = column(recs, "t_s", dtype=float)
        s1 = column(recs, "spin_case_1", dtype=float)
        s2 = column(recs, "spin_case_2", dtype=float)
        dp = column(recs, "down_platform", dtype=float)
        wa = np.unwrap(column(recs, "wander_deg", dtype=float) * DEG)
        sd = np.unwrap(column(recs, "sidereal_angle_deg", dtype=float) * DEG)
    except (KeyError, TypeError, ValueError) as e:
        raise EsgSmoothError(f"{log.path}: /ins/esg record without a usable field ({e}): expected t_s, spin_case_1, "
                             f"spin_case_2, down_platform, wander_deg, sidereal_angle_deg") from None
    if s1.shape[1:] != (3,) or s2.shape[1:] != (3,) or np.any(np.diff(rt) <= 0):
        raise EsgSmoothError(f"{log.path}: /ins/esg: spin axes must be 3-vectors and the times increase")
    if t[0] < rt[0] - 1e-6 or t[-1] > rt[-1] + 1e-6:
        raise EsgSmoothError(f"{log.path}: /ins/esg covers {rt[0]:.0f} s to {rt[-1]:.0f} s, /ins/nav {t[0]:.0f} s to "
                             f"{t[-1]:.0f} s: the readouts must cover the INS output")

    def at(y):
        return np.stack([np.interp(t, rt, y[:, a]) for a in range(y.shape[1])], axis=1)

    s = np.stack([at(s1), at(s2)], axis=1)
    s /= np.linalg.norm(s, axis=-1, keepdims=True)
    d = at(dp)
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    return {"s_c": s, "down_p": d, "wander": np.interp(t, rt, wa), "sidereal": np.interp(t, rt, sd)}


def computed_attitude(nav: dict, rd: dict, idx: NDArray) -> NDArray:
    """The INS's computed platform attitude in inertial axes, ``C_ic = C_ie(theta) C_ep(lat, lon,
    wander)``, at the /ins/nav samples ``idx``, (n, 3, 3)."""
    C_ep = C_pe_true(nav["lat"][idx], nav["lon"][idx], rd["wander"][idx])
    return np.swapaxes(C_ei_from_theta(rd["sidereal"][idx]), -1, -2) @ C_ep


def corrected_output(nav: dict, rd: dict, idx: NDArray, theta_rad: NDArray | None, s_ref_i: NDArray | None = None
                     ) -> dict:
    """The INS's platform attitude and position with the spin-axis errors ``theta_rad`` (n, 6) removed
    exactly (not to first order): the true spin axes are ``exp(theta_j) s_ref_j``, ``s_ref_i`` (2, 3)
    the directions the computer holds; the two-vector attitude of the read axes against them, and
    the indicated vertical through it, give the corrected attitude and position (the readout errors
    stay).

    Returns ``C_ic`` (n, 3, 3), ``lat``, ``lon`` (n,) rad, ``r`` (n, 3) ECEF m, ``C_en`` (n, 3, 3),
    ``C_ep`` (n, 3, 3).
    """
    from ..ins.esg import wahba

    C_ic = computed_attitude(nav, rd, idx)
    C_ei = C_ei_from_theta(rd["sidereal"][idx])
    if theta_rad is None:
        lat, lon = nav["lat"][idx], nav["lon"][idx]
        C_ep = C_ei @ C_ic
        return {"C_ic": C_ic, "lat": lat, "lon": lon, "r": nav["r"][idx], "C_en": frames.C_en(lat, lon), "C_ep": C_ep}
    s_c = rd["s_c"][idx]
    s_true = np.stack([np.einsum("nij,j->ni", exp_so3(theta_rad[:, 3 * j:3 * j + 3]), s_ref_i[j]) for j in range(2)], 1)
    C_ic = wahba(s_true, s_c)
    C_ep = C_ei @ C_ic
    up_e = -np.einsum("nij,nj->ni", C_ep, rd["down_p"][idx])
    lat = np.arctan2(up_e[:, 2], np.hypot(up_e[:, 0], up_e[:, 1]))
    lon = np.arctan2(up_e[:, 1], up_e[:, 0])
    return {"C_ic": C_ic, "lat": lat, "lon": lon, "r": frames.ecef_from_lla(lat, lon, nav["h"][idx]),
            "C_en": frames.C_en(lat, lon), "C_ep": C_ep}


def geometry(nav: dict, rd: dict, idx: NDArray, substep_s: float, theta_rad: NDArray | None = None,
             s_ref_i: NDArray | None = None) -> ef.EsgGeometry:
    """The spin-axis history at the /ins/nav samples ``idx``, from the INS's own output and readouts:
    the computed platform attitude ``C_ic = C_ie(theta) C_ep(lat, lon, wander)`` (with the spin-axis
    errors ``theta_rad`` (n, 6) of a previous solution removed, :func:`corrected_output`), the read
    spin axes, and the specific force ``a + 2 Omega x v - g`` from the output's velocity (mean over
    ``substep_s``) and position."""
    t = nav["t"]
    co = corrected_output(nav, rd, idx, theta_rad, s_ref_i)
    lat, h = co["lat"], nav["h"][idx]
    C_ei = C_ei_from_theta(rd["sidereal"][idx])
    C_ni = np.swapaxes(co["C_en"], -1, -2) @ C_ei
    tg = t[idx]
    v = io_.window_mean(t, nav["v_e"], tg, substep_s)
    a = np.gradient(v, tg, axis=0) if len(tg) > 2 else np.zeros_like(v)
    f_e = a + 2.0 * np.cross(frames.earth_rate_ecef(), nav["v_e"][idx]) - frames.gravity_ecef(co["r"])
    f_c = np.einsum("nji,nj->ni", co["C_ep"], f_e)
    g = earth.normal_gravity_mps2(lat, h)
    return ef.EsgGeometry(tg, co["C_ic"], C_ni, rd["s_c"][idx], f_c, lat, h, np.asarray(g, float))


def _crop_mask(nav: dict, o: EsgOptions, path) -> NDArray:
    t = nav["t"]
    keep = np.ones(len(t), bool)
    if o.t_start_s is not None:
        keep &= t >= o.t_start_s - 1e-6
    if o.t_end_s is not None:
        keep &= t <= o.t_end_s + 1e-6
    if keep.sum() < 2:
        raise EsgSmoothError(f"{path}: fewer than two /ins/nav records between t_start_s = {o.t_start_s} and "
                             f"t_end_s = {o.t_end_s}")
    return keep


# ----------------------------------------------------------------------------- the problem
class EsgProblem(io_.InsOutputProblem):
    """The linear smoothing problem of an ESG INS log (a :class:`~.solver.Problem`).

    The state is ``(X, c)``: ``X`` (n_nodes, d) the error state at every node, ``c`` (p,) the
    static parameters (:func:`factors.esg_drift.layout`). The blocks, the fix gate and the robust
    reweighting are the INS-output problem's; only the factors differ.

    Parameters
    ----------
    log : VoyageLog with ``/ins/nav`` and ``/ins/esg`` (and ``/fix``).
    cfg : SmootherConfig (robust kernel, reject_probability, fixes_every_s, init_pos_sigma_m,
        init_heading_sigma_deg, max_iterations).
    opts : EsgOptions.
    use_fixes : bool, False for a free-running prediction.
    joint_prior : (mean (d + p,), covariance (d + p, d + p)) of the first node and the static
        parameters, SI, in place of the default priors (a calibration applied forward).
    theta_est : ((m,) times s, (m, 6) rad), optional
        Spin-axis errors of a previous solution (interpolated to this problem's nodes): the problem is linearised along the output
        with them removed (exactly), and its spin-axis states are the remaining errors
        ``theta - theta_est`` (the transitions carry the known input ``-(theta_est,k+1 -
        theta_est,k)``, the first node's prior mean ``-theta_est,0``). ``X[:, :6] + theta_est`` is
        then the full error.
    """

    def __init__(self, log: VoyageLog, cfg: Any, opts: EsgOptions, use_fixes: bool = True,
                 joint_prior: tuple[NDArray, NDArray] | None = None, theta_est: NDArray | None = None,
                 prepared: "EsgProblem | None" = None) -> None:
        t_a = time.perf_counter()
        self.cfg = cfg
        self.log = log
        self.warnings: list[str] = list(log.warnings)
        self.rejected: list[dict] = []
        o, self.param_source = _fill(opts, log)
        self.opts = o
        if prepared is not None:  # a relinearisation of the same log and span: reuse its arrays
            nav, rd, self.s_ref = prepared.nav, prepared.readouts, prepared.s_ref
        else:
            nav = io_.nav_arrays(log)
            if nav["dropped"]:
                self.warnings.append(f"/ins/nav: {nav['dropped']} records with non-finite fields dropped")
            rd = _readouts(log, nav["t"])
            # the directions the computer holds for the spin axes: at the first output the two-vector
            # attitude fits them exactly (an alignment error turns both axes alike)
            self.s_ref = np.einsum("ij,kj->ki", computed_attitude(nav, rd, np.array([0]))[0], rd["s_c"][0])
            keep = _crop_mask(nav, o, log.path)
            nav = {k: (v[keep] if isinstance(v, np.ndarray) and len(v) == len(keep) else v) for k, v in nav.items()}
            rd = {k: v[keep] for k, v in rd.items()}
        self.nav = nav
        t = nav["t"]
        self.readouts = rd
        fx = log.fixes if use_fixes else None
        fix_t = np.zeros(0) if fx is None else np.asarray(fx["t_s"], float)
        fix_ok = self._fix_validity(fx, fix_t, t) if len(fix_t) else np.zeros(0, bool)
        fsamp = np.clip(np.searchsorted(t, fix_t[fix_ok]), 0, len(t) - 1) if fix_ok.any() else np.zeros(0, int)
        want = np.searchsorted(t, np.arange(t[0], t[-1] + 1e-9, o.node_interval_s) - 1e-9)
        node_samp = np.unique(np.r_[want, fsamp, len(t) - 1].astype(int))
        self.node_samp = node_samp
        self.node_t = t[node_samp]
        self.n_nodes = N = len(node_samp)
        if N < 2:
            raise EsgSmoothError(f"{log.path}: the /ins/nav record is too short to smooth")
        step = min(o.substep_s, o.node_interval_s)
        sub = np.searchsorted(t, np.arange(t[0], t[-1] + 1e-9, step) - 1e-9)
        g_idx = np.unique(np.r_[sub, node_samp].astype(int))
        self.g_idx = g_idx
        self.node_in_g = np.searchsorted(g_idx, node_samp)
        if theta_est is not None:
            te_t, te = (np.asarray(a, float) for a in theta_est)
            if te.ndim != 2 or te.shape != (len(te_t), 6):
                raise EsgSmoothError(f"theta_est has shape {te.shape}: expected ({len(te_t)}, 6)")
            th_g = np.stack([np.interp(t[g_idx], te_t, te[:, a]) for a in range(6)], 1)
            theta_est = th_g[self.node_in_g]
        self.theta_est = theta_est
        self.geo = geometry(nav, rd, g_idx, step, None if theta_est is None else th_g, self.s_ref)
        self.node_out = corrected_output(nav, rd, node_samp, theta_est, self.s_ref)
        self.node_C_ep_ins = corrected_output(nav, rd, node_samp, None)["C_ep"]
        self.model = drift_model(o)
        self.lay = ef.layout(self.model)
        d, p = self.lay.d, self.lay.p
        self.p = p
        self.clock = False
        t_b = time.perf_counter()
        self.tr = ef.transitions(self.model, self.geo, self.node_in_g)
        self.transition_s = time.perf_counter() - t_b
        if self.tr.n_floored:
            self.warnings.append(f"{self.tr.n_floored} process-noise eigenvalues raised to the floor "
                                 f"(factors.ins_drift.EIG_FLOOR)")
        self.u = np.zeros((N - 1, d))
        if theta_est is not None:
            self.u[:, 0:6] = -np.diff(theta_est, axis=0)
        R = 6.371e6
        align = o.align_sigma_arcsec * ARCSEC if o.align_sigma_arcsec is not None else \
            max(cfg.init_pos_sigma_m / R, ARCSEC)
        xs, ts = ef.prior_sigmas(self.model, self.lay, align)
        self.x_prior_sigma, self.theta_prior_sigma = xs, ts
        self.space = sv.Space(d, xs.copy(), p, ts.copy())
        self.static_names = list(self.lay.static_names)
        self.joint_prior = None
        if joint_prior is not None:
            mu, S = (np.asarray(a, float) for a in joint_prior)
            if mu.shape != (d + p,) or S.shape != (d + p, d + p):
                raise EsgSmoothError(f"the calibration's state has {len(mu)} variables, this problem {d + p}: the drift "
                                     f"model differs")
        elif theta_est is not None:
            mu, S = np.zeros(d + p), np.diag(np.r_[xs, ts] ** 2)
        if joint_prior is not None or theta_est is not None:
            mu = mu.copy()
            if theta_est is not None:
                mu[0:6] -= theta_est[0]
            W, _, _ = dr.whitening(S[None])
            self.joint_prior = (mu, W[0])
        # the between factors: W (x_{k+1} - Phi x_k - Psi c - u)
        Wt = self.tr.W
        self.between = (-Wt @ self.tr.Phi, Wt.copy(), -Wt @ self.tr.Psi, -np.einsum("nij,nj->ni", Wt, self.u))
        self.fixes = self._esg_fixes(fx, fix_t, fix_ok, fsamp)
        self.logm = None
        self.headm = None
        self.w = {"fix": np.ones(len(self.fixes["node"])), "log": np.zeros(0), "heading": np.zeros(0)}
        self.fix_active = np.ones(len(self.fixes["node"]), bool)
        self.build_s = time.perf_counter() - t_a

    def _esg_fixes(self, fx, fix_t, fix_ok, fsamp) -> dict:
        ki = np.nonzero(fix_ok)[0]
        if not len(ki):
            return {"node": np.zeros(0, int), "t_s": np.zeros(0), "idx": ki, "A": np.zeros((0, 2, self.lay.d)),
                    "As": np.zeros((0, 2, self.p)), "r0": np.zeros((0, 2))}
        nav = self.nav
        node = np.clip(np.searchsorted(self.node_samp, fsamp), 0, self.n_nodes - 1)
        s = self.node_samp[node]
        dt = fix_t[ki] - nav["t"][s]
        r_ins = self.node_out["r"][node] + nav["v_e"][s] * dt[:, None]
        h = np.where(np.isfinite(fx["height_m"][ki]), fx["height_m"][ki], 0.0)
        r_fix = frames.ecef_from_lla(fx["lat_deg"][ki] * DEG, fx["lon_deg"][ki] * DEG, h)
        z = np.einsum("nji,nj->ni", self.node_out["C_en"][node], r_ins - r_fix)[:, :2]
        c = fx["cov_enu_m2"][ki]
        cov = np.stack([np.stack([c[:, 1, 1], c[:, 1, 0]], -1), np.stack([c[:, 0, 1], c[:, 0, 0]], -1)], 1)
        # the INS position's own white noise at one output sample: the level reference's and the pick-offs'
        o = self.opts
        dt_nav = float(np.median(np.diff(nav["t"])))
        R = 6.371e6
        lvl = o.accel_vrw_ug_rthz * MICRO_G / np.sqrt(dt_nav) / G0
        var = (R * lvl) ** 2 + (R * o.pickoff_noise_arcsec * ARCSEC) ** 2
        cov = cov + var * np.eye(2)[None]
        geo = self.geo.take(self.node_in_g[node])
        r0, A, As = ef.fix_residuals(self.lay, geo, z, cov)
        return {"node": node, "t_s": fix_t[ki], "idx": ki, "A": A, "As": As, "r0": r0, "z_ned_m": z}

    def blocks(self, x, lo: int, hi: int, prior: Any, weights: dict | None = None, active: NDArray | None = None
               ) -> list:
        out = super().blocks(x, lo, hi, prior, weights, active)
        if self.joint_prior is None or lo != 0:
            return out
        out = [b for b in out if b[0] != "prior"]
        mu, W = self.joint_prior
        X, c = x
        d = self.lay.d
        r = W @ (np.r_[X[0], c] - mu)
        out.append(("prior", np.array([[0, sv.STATIC]]), [W[None, :, :d], W[None, :, d:]], r[None]))
        return out


# ----------------------------------------------------------------------------- outputs
def _truth(log: VoyageLog, lay: ef.EsgLayout) -> dict:
    run = log.metadata.get("ins_fg.run", {})
    if "truth_parameters_json" not in run:
        return {}
    tp = json.loads(run["truth_parameters_json"])
    out: dict[str, float] = {}
    co = tp.get("esg", {}).get("drift", {}).get("coefficients", {})
    for j in range(2):
        for k in COEF_NAMES:
            key = f"{k}_{ef.UNIT_SUFFIX[COEF_UNITS[k]]}"
            if key in co:
                out[f"rotor{j + 1}_{key}"] = float(co[key][j])
    b = tp.get("accel", {}).get("ConstantBias", {}).get("bias")
    if b is not None:
        out["accel_bias_x_ug"], out["accel_bias_y_ug"] = b[0] / MICRO_G, b[1] / MICRO_G
    pb = tp.get("esg", {}).get("pickoff_bias_rad")
    if pb is not None:
        for j in range(2):
            out[f"pickoff_bias_az{j + 1}_arcsec"] = pb[j][0] / ARCSEC
            out[f"pickoff_bias_el{j + 1}_arcsec"] = pb[j][1] / ARCSEC
    return out


def make_solution(pb: EsgProblem, x, marg: sv.Marginals, used: NDArray, stats: dict, wall0: float,
                  problem_name: str = "esg"):
    """The corrected trajectory (INS output minus the estimated error) with sigma, the drift
    coefficients and the summary (see :func:`smooth_esg`)."""
    from .solution import Solution

    X, c = x
    lay, nav, s = pb.lay, pb.nav, pb.node_samp
    N = pb.n_nodes
    geo = pb.geo.take(pb.node_in_g)
    Jr_x, Jr_s, Je_x, Je_s = ef.output_jacobians(lay, geo)
    P, Ps, Cx = marg.nodes, marg.static, marg.cross

    def mapped(Jx, Js):
        val = np.einsum("nij,nj->ni", Jx, X) + np.einsum("nij,j->ni", Js, c)
        var = np.einsum("nij,njk,nik->ni", Jx, P, Jx) + np.einsum("nij,jk,nik->ni", Js, Ps, Js) + \
            2.0 * np.einsum("nij,njk,nik->ni", Jx, Cx, Js)
        return val, np.sqrt(np.maximum(var, 0.0))

    dr_ne, dr_sig = mapped(Jr_x, Jr_s)
    eps, eps_sig = mapped(Je_x, Je_s)
    # the output with theta_est removed exactly (when relinearised), then the linear rest
    base = pb.node_out
    C_en = base["C_en"]
    r_corr = base["r"] - np.einsum("nij,nj->ni", C_en[:, :, :2], dr_ne)
    lat_c, lon_c, _ = frames.lla_from_ecef(r_corr)
    r_corr = frames.ecef_from_lla(lat_c, lon_c, nav["h"][s])
    tn = pb.node_t
    ddr = np.gradient(dr_ne, tn, axis=0) if N > 2 else np.zeros_like(dr_ne)
    v_corr = nav["v_e"][s] - np.einsum("nij,nj->ni", C_en[:, :, :2], ddr)
    rpy = nav["rpy"][s]
    C_eb_ins = frames.C_en(nav["lat"][s], nav["lon"][s]) @ frames.C_nb_from_rpy(rpy[:, 0], rpy[:, 1], rpy[:, 2])
    C_pb = np.einsum("nji,njk->nik", pb.node_C_ep_ins, C_eb_ins)
    C_nb = exp_so3(-eps) @ np.swapaxes(C_en, -1, -2) @ base["C_ep"] @ C_pb
    C_eb = frames.C_en(lat_c, lon_c) @ C_nb
    pos_sig = np.c_[dr_sig, np.full(N, pb.cfg.height_sigma_m)]
    dtn = np.gradient(tn) if N > 1 else np.ones(N)
    # a bound, not a marginal: the velocity correction is the difference of neighbouring nodes' errors
    vel_sig = np.c_[np.sqrt(2.0) * dr_sig / np.maximum(dtn, 1e-9)[:, None], np.full(N, VERTICAL_VEL_SIGMA_MPS)]
    Je = euler_jacobian(C_nb)
    rpy_sig = np.sqrt(np.maximum(np.einsum("nij,nj->ni", Je**2, eps_sig**2), 0.0)) / DEG
    # the computed frame's drift rate (inertial axes) from the coefficients
    Fd = ef.frame_drift_rates(lay, geo)
    fd = np.einsum("nij,j->ni", Fd, c)
    fd_sig = np.sqrt(np.maximum(np.einsum("nij,jk,nik->ni", Fd, Ps, Fd), 0.0))
    acc = np.zeros((N, 3))
    acc_sig = np.zeros((N, 3))
    sb = lay.static["accel_bias"]
    acc[:, :2] = c[sb]
    acc_var = np.repeat(np.diag(Ps)[sb][None], N, 0)
    if "accel_markov" in lay.dyn:
        sl = lay.dyn["accel_markov"]
        acc[:, :2] += X[:, sl]
        acc_var = acc_var + np.einsum("nii->ni", P[:, sl, sl]) + 2.0 * np.einsum("nii->ni", Cx[:, sl, sb])
    acc_sig[:, :2] = np.sqrt(np.maximum(acc_var, 0.0))
    # summary
    truth = _truth(pb.log, lay)
    sd = np.sqrt(np.maximum(np.diag(Ps), 0.0))
    f = lay.static_factor
    params = {}
    for j, name in enumerate(pb.static_names):
        params[name] = {"estimate": float(c[j] * f[j]), "sigma": float(sd[j] * f[j]),
                        "prior_sigma": float(pb.theta_prior_sigma[j] * f[j]), "truth": truth.get(name)}
    corr = Ps / np.outer(np.maximum(sd, 1e-300), np.maximum(sd, 1e-300))
    strong = [{"a": pb.static_names[i], "b": pb.static_names[j], "correlation": float(corr[i, j])}
              for i in range(len(sd)) for j in range(i + 1, len(sd)) if abs(corr[i, j]) > 0.9]
    ratio = pb.opts.unobservable_ratio
    unobs = [n for n, v in params.items() if v["sigma"] > ratio * v["prior_sigma"]]
    fit = io_.fit_status(pb, x, used) if len(pb.fixes["node"]) else \
        {"fit": {"cost": 0.0, "dof": 0, "cost_per_dof": 0.0, "by_topic": {}, "ok": True,
                 "segments": {"n": 0, "failed": 0, "probability": pb.opts.segment_test_probability,
                              "failed_list": []}}, "warnings": []}
    fx = pb.fixes
    rejected = list(pb.rejected)
    for j in np.nonzero(~used)[0] if len(fx["node"]) else []:
        rejected.append({"topic": "/fix", "t_s": float(fx["t_s"][j]), "reason": "outlier: its residual fails the "
                         f"chi-square test at {pb.cfg.reject_probability}"})
    warnings = list(pb.warnings) + list(stats["warnings"]) + fit["warnings"]
    if unobs and problem_name == "esg":
        warnings.append(f"{len(unobs)} of {len(params)} parameters stay near their prior on this voyage (sigma above "
                        f"{ratio:g} of the prior sigma): {', '.join(unobs)}; their estimates are the prior's")
    if strong and problem_name == "esg":
        warnings.append(f"{len(strong)} parameter pairs correlate beyond 0.9 (summary.parameter_correlations): the "
                        f"voyage's manoeuvres do not separate them")
    # the calibration a prediction needs: the static estimate, and its joint with the last node
    k = N - 1
    x_end = X[k].copy()
    if pb.theta_est is not None:
        x_end[0:6] += pb.theta_est[k]
    d = lay.d
    joint = np.zeros((d + lay.p, d + lay.p))
    joint[:d, :d] = P[k]
    joint[:d, d:] = Cx[k]
    joint[d:, :d] = Cx[k].T
    joint[d:, d:] = Ps
    calibration = {"version": CALIBRATION_VERSION, "start_ns": int(pb.log.start_ns), "t_end_s": float(tn[-1]),
                   "ins_lat_lon_deg_at_end": [float(nav["lat"][s[-1]] / DEG), float(nav["lon"][s[-1]] / DEG)],
                   "options": asdict(pb.opts), "static_names": pb.static_names, "state_names": lay.dyn_names,
                   "static_estimate_si": c.tolist(), "final_state_si": x_end.tolist(), "joint_covariance_si": joint.tolist()}
    summary = {
        "problem": problem_name, "ins_type": "esg", "method": "batch", "nodes": N,
        "node_interval_s": pb.opts.node_interval_s, "substep_s": min(pb.opts.substep_s, pb.opts.node_interval_s),
        "state_dim": d, "static_dim": lay.p, "drift_model_source": pb.param_source,
        "drift_model": pb.model.to_dict(), "span_s": [float(tn[0]), float(tn[-1])],
        "iterations": stats["iterations"], "converged": bool(stats["converged"]), "final_cost": stats["cost"],
        "fit": fit["fit"], "measurements": {"/fix": {"used": int(used.sum()), "rejected": int(len(used) - used.sum()) +
                                                     len([r for r in pb.rejected if r["topic"] == "/fix"])}},
        "rejected": rejected, "parameters": params, "parameter_correlations": strong,
        "unobservable_parameters": unobs, "warnings": warnings, "calibration": calibration,
        "time_s": {kk: stats[kk] for kk in ("read_s", "build_problem_s", "transitions_s", "gate_s", "build_s", "graph_s",
                                            "solve_s", "line_search_s", "marginals_s") if kk in stats},
    }
    sol = Solution(tn, r_corr, v_corr, C_eb, pos_sig, vel_sig, rpy_sig, fd / DEG_PER_H, fd_sig / DEG_PER_H,
                   acc / MICRO_G, acc_sig / MICRO_G, None, None, None, None, summary, pb.log.start_ns)
    sol.ins_errors = None
    sol.esg_errors = {"dr_ne_m": dr_ne, "dr_sigma_ne_m": dr_sig, "att_error_ned_rad": eps, "att_error_sigma_ned_rad": eps_sig}
    finish_summary(summary, wall0)
    sol.fixes = {"t_s": fx["t_s"], "used": used}
    return sol


def smooth_esg(log: VoyageLog | str, cfg: Any = None, opts: EsgOptions | None = None, wall0: float | None = None,
               read_s: float = 0.0):
    """Calibrate the ESG drift from a log's fixes, and smooth its trajectory.

    Parameters
    ----------
    log : VoyageLog or path, with ``/ins/nav``, ``/ins/esg`` and ``/fix``.
    cfg : SmootherConfig, optional: the shared settings (robust kernel, reject_probability,
        fixes_every_s, init_pos_sigma_m, height_sigma_m, max_iterations).
    opts : EsgOptions, optional (``[smoother.esg]``).
    wall0, read_s : float, optional: the caller's start time (``time.perf_counter``) and log read
        time, s, for the summary's ``runtime_s`` and ``time_s``.

    Returns
    -------
    ins_fg.smoother.Solution
        The corrected trajectory at the nodes with sigma; ``gyro_bias_degph`` holds the computed
        frame's drift rate from the coefficients (inertial axes), ``accel_bias_ug`` the level
        reference's accelerometer error (platform x, y). ``summary["parameters"]`` lists every
        coefficient as ``{"estimate", "sigma", "prior_sigma", "truth"}`` in its named unit;
        ``parameter_correlations`` the pairs beyond 0.9; ``unobservable_parameters`` those whose
        sigma stays above ``unobservable_ratio`` of the prior; ``fit`` the chi-square status;
        ``calibration`` what :func:`predict` needs.
    """
    from ..io.mcap_log import read_log
    from .config import SmootherConfig

    wall0 = time.perf_counter() if wall0 is None else wall0
    if not isinstance(log, VoyageLog):
        t0 = time.perf_counter()
        log = read_log(log, with_imu=False)
        read_s = time.perf_counter() - t0
    cfg = cfg or SmootherConfig()
    opts = opts or EsgOptions()
    stats = sv.new_stats()
    stats["read_s"] = read_s
    pb, x, marg, used, passes = _passes(
        lambda th, prev, node_s: EsgProblem(log, cfg, opts if node_s is None else _coarse(opts, node_s),
                                            theta_est=th, prepared=prev),
        lambda pb, coarse: _solve_fine(pb, coarse, cfg, stats), stats, opts)
    sol = make_solution(pb, x, marg, used, stats, wall0)
    sol.summary["passes"] = passes
    return sol


R_EARTH_M = 6.371e6
COARSE_SUBSTEP_FACTOR = 5.0
"""The coarse passes integrate on sub-steps this many times the fine ones (at most their node
interval): 300 s for 60 s, a relative quadrature error of (Omega h)^2 / 12 = 4e-5 in the angles they
only relinearise along."""


def _coarse(o: EsgOptions, node_s: float) -> EsgOptions:
    return replace(o, node_interval_s=node_s, substep_s=min(o.substep_s * COARSE_SUBSTEP_FACTOR, node_s))


def _solve_fine(pb: EsgProblem, coarse: EsgProblem | None, cfg: Any, stats: dict):
    """The last pass: the INS-output problem's staging (fix gate, least squares, robust reweighting,
    marginals). After coarse passes the robust weights are found on the last coarse problem (the
    same fixes, each at a node of both) and kept fixed at the nodes: one least-squares solve there
    instead of one per reweighting."""
    if coarse is None or cfg.robust == "none" or not len(pb.fixes["node"]):
        return io_.solve(pb, cfg, stats)
    st = sv.new_stats()
    _, _, used = io_.solve(coarse, cfg, st)
    stats["coarse_robust_s"] = st["build_s"] + st["graph_s"] + st["solve_s"] + st["line_search_s"]
    pb.w["fix"] = coarse.w["fix"].copy()
    pb.fix_active = np.ones(len(pb.fixes["node"]), bool)
    x = sv.gauss_newton(pb, pb.zero_state(), max_iterations=cfg.max_iterations, stats=stats)
    t1 = time.perf_counter()
    marg = sv.marginals(pb, x)
    stats["marginals_s"] = time.perf_counter() - t1
    stats["gate_refused"] = np.zeros(len(used), bool)
    return x, marg, used


def _passes(build, solve, stats: dict, opts: EsgOptions):
    """Solve, relinearise along the output with the estimated spin-axis errors removed, and solve
    again while the last pass's second-order term ``R max|d theta| max|theta|`` exceeds
    ``opts.relinearise_m`` (see :class:`EsgOptions`). The passes before the last run on nodes every
    ``coarse_node_interval_s`` (when that is coarser than the nodes) with a plain Gauss-Newton step
    (the problem is linear: one step solves it; no robust stage, no marginals); the last runs at the
    nodes with ``solve(problem, last_coarse_problem_or_None)``. Returns the last problem, its state,
    marginals, used fixes and the per-pass record."""
    th, prev, passes = None, None, []
    stats["build_problem_s"] = stats["transitions_s"] = 0.0
    coarse = opts.coarse_node_interval_s > opts.node_interval_s
    fine = not coarse
    prev_coarse = None
    while True:
        if fine:
            pb = build(th, prev or prev_coarse, None)
            prev = pb
        else:
            pb = build(th, prev_coarse, opts.coarse_node_interval_s)
            prev_coarse = pb
        stats["build_problem_s"] += pb.build_s
        stats["transitions_s"] += pb.transition_s
        if fine:
            x, marg, used = solve(pb, prev_coarse)
        else:
            pb.fix_active = pb.gate_fixes()
            st = sv.new_stats()
            x = sv.gauss_newton(pb, pb.zero_state(), max_iterations=1, stats=st)
            for k in ("build_s", "graph_s", "solve_s", "line_search_s"):
                stats[k] = stats.get(k, 0.0) + st[k]
        d = x[0][:, 0:6]
        full = d if pb.theta_est is None else pb.theta_est + d
        second = R_EARTH_M * float(np.abs(d).max()) * float(np.abs(full).max())
        passes.append({"node_interval_s": float(pb.opts.node_interval_s), "max_theta_rad": float(np.abs(full).max()),
                       "max_step_rad": float(np.abs(d).max()), "second_order_m": second})
        th = (pb.node_t, full)
        if fine and (second <= opts.relinearise_m or len(passes) >= opts.max_passes):
            if second > opts.relinearise_m:
                pb.warnings.append(f"after {len(passes)} passes the linearisation's second-order term is still "
                                   f"{second:.1f} m (smoother.esg.relinearise_m {opts.relinearise_m:g} m)")
            return pb, x, marg, used, passes
        if not fine and (second <= opts.relinearise_m or len(passes) >= opts.max_passes - 1):
            fine = True


def _calibration(calibration: dict | str) -> dict:
    if isinstance(calibration, (str, bytes)) or hasattr(calibration, "__fspath__"):
        try:
            with open(calibration, encoding="utf-8") as fh:
                calibration = json.load(fh)
        except json.JSONDecodeError as e:
            raise EsgSmoothError(f"{calibration}: not JSON: {e}") from None
    if not isinstance(calibration, dict):
        raise EsgSmoothError("the calibration must be a summary dict (ins-fg smooth --summary on an ESG log)")
    cal = calibration.get("calibration", calibration)
    need = ("version", "start_ns", "t_end_s", "ins_lat_lon_deg_at_end", "options", "static_names", "static_estimate_si", "final_state_si",
            "joint_covariance_si")
    miss = [k for k in need if k not in cal]
    if miss:
        raise EsgSmoothError(f"the calibration has no {miss[0]!r}: expected the summary.json of `ins-fg smooth` on an "
                             f"ESG log (its \"calibration\" entry)")
    if cal["version"] != CALIBRATION_VERSION:
        raise EsgSmoothError(f"calibration version {cal['version']!r}: this ins-fg reads version {CALIBRATION_VERSION}")
    return cal


def predict(log: VoyageLog | str, calibration: dict | str, cfg: Any = None, coefficients: str = "calibrated"):
    """Apply a calibrated drift model forward on a log without fixes (the free-running ESG monitor).

    When the log is the calibrated voyage itself (same start time) and runs past the calibration's
    end, the prediction starts there, from the calibration's last error state, jointly with the
    coefficients (their full covariance). On another log it starts at the log's start with the
    alignment prior and the calibrated coefficients. The log's fixes are not used.

    Parameters
    ----------
    log : VoyageLog or path.
    calibration : the summary dict of :func:`smooth_esg` (or its ``"calibration"`` entry), or a path
        to its JSON.
    cfg : SmootherConfig, optional.
    coefficients : "calibrated" (default), or "zero" to apply no drift correction (the same start
        state with the coefficients' prior mean, for comparison).

    Returns
    -------
    ins_fg.smoother.Solution, with ``summary["problem"] = "esg_predict"``.
    """
    from ..io.mcap_log import read_log
    from .config import SmootherConfig

    if coefficients not in ("calibrated", "zero"):
        raise EsgSmoothError(f"coefficients = {coefficients!r}: expected calibrated or zero")
    wall0 = time.perf_counter()
    if not isinstance(log, VoyageLog):
        log = read_log(log, with_imu=False)
    cal = _calibration(calibration)
    cfg = cfg or SmootherConfig()
    try:
        o = EsgOptions.from_dict(dict(cal["options"]))
    except TypeError as e:
        raise EsgSmoothError(f"the calibration's options do not fit: {e}") from None
    nav = log.nav.get("/ins/nav")
    if nav is None or len(nav.t_s) < 2:
        raise EsgSmoothError(f"{log.path}: no /ins/nav output to correct")
    t_end = float(cal["t_end_s"])
    # the calibrated voyage itself: same start, and the same INS output at the calibration's end
    same = int(cal["start_ns"]) == int(log.start_ns) and nav.t_s[0] <= t_end < nav.t_s[-1] - o.node_interval_s
    if same:
        lat_e = np.interp(t_end, nav.t_s, nav.lat_deg)
        lon_e = np.interp(t_end, nav.t_s, nav.lon_deg)
        same = bool(np.hypot(lat_e - cal["ins_lat_lon_deg_at_end"][0], lon_e - cal["ins_lat_lon_deg_at_end"][1]) < 1e-6)
    continues = same
    o.t_start_s = t_end if continues else None
    o.t_end_s = None
    names = list(cal["static_names"])
    c = np.asarray(cal["static_estimate_si"], float)
    S = np.asarray(cal["joint_covariance_si"], float)
    x_end = np.asarray(cal["final_state_si"], float)
    d = len(x_end)
    if coefficients == "zero":
        c = c.copy()
        c[:12] = 0.0
    lay = ef.layout(drift_model(_fill(o, log)[0]))
    if lay.static_names != names or lay.d != d:
        raise EsgSmoothError("the calibration's parameters differ from this log's drift model: "
                             f"{len(names)} against {len(lay.static_names)}")
    if continues:
        mu, cov = np.r_[x_end, c], S
    else:
        pbx = EsgProblem(log, cfg, o, use_fixes=False)
        cov = np.zeros_like(S)
        cov[:d, :d] = np.diag(pbx.x_prior_sigma**2)
        cov[d:, d:] = S[d:, d:]
        mu = np.r_[np.zeros(d), c]
    stats = sv.new_stats()

    def solve(pb, coarse):
        x = sv.gauss_newton(pb, pb.zero_state(), max_iterations=cfg.max_iterations, stats=stats)
        return x, sv.marginals(pb, x), np.zeros(0, bool)

    pb, x, marg, used, passes = _passes(
        lambda th, prev, node_s: EsgProblem(log, cfg, o if node_s is None else _coarse(o, node_s),
                                            use_fixes=False, joint_prior=(mu, cov), theta_est=th, prepared=prev),
        solve, stats, o)
    sol = make_solution(pb, x, marg, used, stats, wall0, problem_name="esg_predict")
    s = sol.summary
    s["passes"] = passes
    s["prediction"] = {"from_calibration_end": bool(continues), "start_s": float(pb.node_t[0]),
                       "coefficients": coefficients}
    if not continues:
        s["warnings"].append("the log is not the continuation of the calibrated voyage: the prediction starts at the "
                             "log's start from the alignment prior, with the calibrated coefficients")
    return sol


__all__ = ["EsgOptions", "EsgProblem", "EsgSmoothError", "smooth_esg", "predict", "geometry", "drift_model",
           "make_solution"]
