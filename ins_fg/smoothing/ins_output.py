"""The INS-output smoothing problem: a log with the INS's own position, velocity and attitude, its
fixes, log speed, heading and reset events, and no raw IMU data.

The unknowns are the INS's **error state** (its output minus the truth) at nodes every
``node_interval_s`` on the output's time grid, and the **static drift parameters** (constant gyro
drift, accelerometer bias, harmonic drift, floated-gyro mass unbalance, a constant current, the
fixes' clock offset), as in :mod:`factors.ins_drift`:

* the **transitions** ``x_{k+1} = Phi_k x_k + Psi_k theta + u_k + w_k`` come from the linear error
  model of the INS type (:mod:`ins_fg.ins.error_model`), evaluated along the INS's own output (the
  error of an error is second order), discretised exactly on a sub-step grid;
* the **reset events** of ``/ins/reset`` are the known inputs ``u_k``: the error state jumps by the
  logged correction. A log without the topic has its resets detected as jumps of the output;
* **measurements**: INS position minus the fix (2 rows, 3 with the fix's altitude; the fix's time
  offset from its node is carried by the velocity error, and a clock offset between the fixes
  and the INS output is a static parameter), INS speed along the hull minus the EM log's (or the
  INS velocity minus a Doppler log's, two rows), INS heading minus the reference heading. Log and
  heading samples are averaged per node.

Every factor is linear, so the graph is linear: the solver's Gauss-Newton converges in one step,
and robust reweighting (IRLS) of the fixes, log and heading takes a few more. A forward Kalman
filter over the same factors tests each fix before it is used (its innovation against the
chi-square of ``reject_probability``), so a gross outlier never starts the iteration.

The corrected trajectory is the INS output minus the estimated error; its sigma comes from the
marginal covariances, with the static parameters' cross-covariance.
"""
from __future__ import annotations

import json
import time
import tomllib
from dataclasses import asdict, dataclass
from dataclasses import replace as dataclasses_replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from factors import ins_drift as dr
from factors import robust as frobust

from .. import earth, frames
from ..errors import InsFgError
from ..ins import error_model as em
from ..io.mcap_log import VoyageLog
from ..io.records import column
from ..rotations import exp_so3
from ..units import DEG, HOUR, MICRO_G
from . import solver as sv
from .chi_square import chi2_ppf
from .config import from_table

G0 = 9.80665
DEG_PER_H = DEG / HOUR
ARCSEC = DEG / 3600.0
NAV_TYPES = ("semi_analytic", "geometric", "analytic", "strapdown")
STRAPDOWN_SUBSTEP_S = 5.0
"""Default sub-step of the strapdown error model: the hull's attitude (its gyro and accelerometer
axes) turns at the roll period, so the transitions need a finer grid than the nodes."""


class InsOutputError(InsFgError):
    """A log or setting that the INS-output smoother cannot use."""


@dataclass
class InsOutputOptions:
    """Settings of the INS-output problem (TOML table ``[smoother.ins_output]``; SI units in the
    names). ``None`` means: from the log's scenario when the log was simulated, else the default
    said in each field.

    Attributes
    ----------
    ins_type : the INS type (semi_analytic, geometric, analytic, strapdown); None: the scenario's.
    azimuth : level-platform mechanisation (north, free, wander); None: the scenario's, else wander.
    node_interval_s : time between nodes, s (default 60).
    substep_s : sub-step of the transitions, s; None: the node interval for platform types,
        :data:`STRAPDOWN_SUBSTEP_S` for strapdown.
    damping : "auto" (the scenario's ``reset.damping``, else none), "none" or "on".
    damping_ratio, damping_k2 : the damped Schuler loop's zeta and K2 (with ``damping = "on"``).
    height_tau_s : the INS's height-aiding time constant, s (None: scenario, else 100).
    height_ref_noise_m_rts : white-noise density of the INS's height reference (sea level: waves,
        tide, squat), m sqrt(s) (default 0.3). A reference taken as nearly exact makes the vertical
        channel's transitions so stiff that the backward covariance recursion loses precision
        (5e-5 of the prior at 1 mm sqrt(s) over 24 h of 300 s nodes, 2e-9 at 0.3).
    gyro_* / accel_* / mass_unbalance_* : the drift model's priors (None: scenario, else nav grade):
        constant drift 1-sigma (deg/h), Markov sigma (deg/h) and tau (h), rate random walk
        ((deg/h)/sqrt(h)), harmonic amplitude (deg/h) and period (h), angle random walk
        (deg/sqrt(h)), floated-gyro mass unbalance (deg/h per g); accelerometer bias (micro-g),
        Markov (micro-g, h), white noise (micro-g/sqrt(Hz)).
    init_tilt_sigma_arcsec, init_azimuth_sigma_arcmin : prior of the INS's initial platform errors.
    current : "auto" (a random-walk current when an EM log is used or damps the INS, else none),
        "none", "static" or "random_walk"; current_sigma_mps, current_rw_mps_rth.
    use_fix_altitude : also use the fixes' altitude (default: horizontal only).
    clock_offset_sigma_s : prior 1-sigma of a clock offset of the fixes relative to the INS output,
        s (0: not estimated).
    aid_correlation_s : correlation time of the log and heading errors, s: their per-node means
        count as ``node_interval_s / aid_correlation_s`` independent samples at most.
    reset_detect_m : without ``/ins/reset``, a jump of the output position beyond its velocity's
        prediction by more than this is a reset, m.
    segment_test_probability : a segment between fixes whose chi-square exceeds this quantile is
        reported (a missing or mistimed reset, a wrong drift model).
    adapt : when the assumed drift model fails the fit (poor fit, or more than 10 % of the segments
        between fixes fail), solve again with an added gyro Markov drift (correlation time twice
        the median fix interval; sigma 1, 3 and 10 times the constant drift's) until the fit
        passes. The summary keeps the assumed model's fit (``fit_assumed_model``) and says so.
    """

    ins_type: str | None = None
    azimuth: str | None = None
    node_interval_s: float = 60.0
    substep_s: float | None = None
    damping: str = "auto"
    damping_ratio: float = 0.5
    damping_k2: float = 0.0
    height_tau_s: float | None = None
    height_ref_noise_m_rts: float = 0.3
    gyro_bias_sigma_degph: float | None = None
    gyro_markov_sigma_degph: float | None = None
    gyro_markov_tau_h: float | None = None
    gyro_rrw_degph_rth: float | None = None
    gyro_harmonic_sigma_degph: float | None = None
    gyro_harmonic_period_h: float | None = None
    arw_deg_rth: float | None = None
    mass_unbalance_sigma_degph_per_g: float | None = None
    accel_bias_sigma_ug: float | None = None
    accel_markov_sigma_ug: float | None = None
    accel_markov_tau_h: float | None = None
    vrw_ug_rthz: float | None = None
    init_tilt_sigma_arcsec: float = 30.0
    init_azimuth_sigma_arcmin: float = 10.0
    current: str = "auto"
    current_sigma_mps: float = 1.0
    current_rw_mps_rth: float = 0.05
    use_fix_altitude: bool = False
    clock_offset_sigma_s: float = 1.0
    aid_correlation_s: float = 1.0
    reset_detect_m: float = 10.0
    segment_test_probability: float = 0.999
    adapt: bool = True

    def __post_init__(self) -> None:
        if self.ins_type is not None and self.ins_type not in NAV_TYPES:
            raise InsOutputError(f"smoother.ins_output.ins_type = {self.ins_type!r}: expected one of "
                                 f"{', '.join(NAV_TYPES)}")
        if self.azimuth is not None and self.azimuth not in em.AZIMUTHS:
            raise InsOutputError(f"smoother.ins_output.azimuth = {self.azimuth!r}: expected one of "
                                 f"{', '.join(em.AZIMUTHS)}")
        if self.damping not in ("auto", "none", "on"):
            raise InsOutputError(f"smoother.ins_output.damping = {self.damping!r}: expected auto, none or on")
        if self.current not in ("auto", "none", "static", "random_walk"):
            raise InsOutputError(f"smoother.ins_output.current = {self.current!r}: expected auto, none, static or "
                                 f"random_walk")
        for k in ("node_interval_s", "init_tilt_sigma_arcsec", "init_azimuth_sigma_arcmin", "current_sigma_mps",
                  "aid_correlation_s", "reset_detect_m"):
            v = getattr(self, k)
            if not (isinstance(v, (int, float)) and np.isfinite(v) and v > 0):
                raise InsOutputError(f"smoother.ins_output.{k} = {v!r}: expected a positive number")
        for k in ("substep_s", "height_tau_s", "gyro_markov_tau_h", "accel_markov_tau_h", "gyro_harmonic_period_h"):
            v = getattr(self, k)
            if v is not None and not (isinstance(v, (int, float)) and np.isfinite(v) and v > 0):
                raise InsOutputError(f"smoother.ins_output.{k} = {v!r}: expected a positive number")
        if not 0.5 < self.segment_test_probability < 1.0:
            raise InsOutputError("smoother.ins_output.segment_test_probability: expected a probability in (0.5, 1)")

    @classmethod
    def from_dict(cls, d: dict) -> InsOutputOptions:
        """From a ``[smoother.ins_output]`` table; unknown keys are refused by name."""
        return from_table(cls, d, "smoother.ins_output", InsOutputError)


# ----------------------------------------------------------------------------- the log
def scenario_of(log: VoyageLog) -> dict | None:
    run = log.metadata.get("ins_fg.run", {})
    if "scenario_toml" not in run:
        return None
    return tomllib.loads(run["scenario_toml"])


def log_ins_type(log: VoyageLog) -> str | None:
    """The INS type a simulated log says it holds (``None`` for a foreign log)."""
    sc = scenario_of(log)
    return None if sc is None else sc.get("ins", {}).get("type", "strapdown")


def _fill(opts: InsOutputOptions, log: VoyageLog) -> tuple[InsOutputOptions, str]:
    """Fill the unset fields from the log's scenario, else from the nav grade."""
    from ..sensors.presets import ACCEL_PRESETS, GYRO_PRESETS

    o = InsOutputOptions(**asdict(opts))
    sc = scenario_of(log)
    src = "the log's scenario" if sc else "the nav_rlg grade (the log has no scenario)"
    gy = sc.get("gyro", {}) if sc else dict(GYRO_PRESETS["nav_rlg"])
    ac = sc.get("accel", {}) if sc else dict(ACCEL_PRESETS["nav_rlg"])
    ins = sc.get("ins", {}) if sc else {}
    rs = sc.get("reset", {}) if sc else {}
    if o.ins_type is None:
        if not sc:
            raise InsOutputError(f"{log.path}: the log does not say which INS type wrote it: give --ins TYPE "
                                 f"({', '.join(NAV_TYPES)})")
        o.ins_type = ins.get("type", "strapdown")
    if o.ins_type not in NAV_TYPES:
        raise InsOutputError(f"{log.path}: ins.type = {o.ins_type!r}: the INS-output smoother takes "
                             f"{', '.join(NAV_TYPES)} (the esg INS has its own problem)")
    if o.azimuth is None:
        o.azimuth = ins.get("azimuth", "wander")
    if o.height_tau_s is None:
        o.height_tau_s = float(ins.get("height_tau_s", 100.0))
    if o.damping == "auto":
        o.damping = "on" if rs.get("damping", False) else "none"
        o.damping_ratio = float(rs.get("damping_ratio", o.damping_ratio))
        o.damping_k2 = float(rs.get("damping_k2", o.damping_k2))

    def put(name, value):
        if getattr(o, name) is None:
            setattr(o, name, float(value))

    bias = float(np.max(np.abs(gy.get("bias_degph", [0.0]))))
    put("gyro_bias_sigma_degph", max(np.hypot(gy.get("bias_sigma_degph", 0.0), bias), 1e-4))
    put("gyro_markov_sigma_degph", gy.get("markov_sigma_degph", 0.0))
    put("gyro_markov_tau_h", gy.get("markov_tau_h", 1.0))
    put("gyro_rrw_degph_rth", gy.get("rrw_degph_rth", 0.0))
    put("gyro_harmonic_sigma_degph", float(np.max(np.abs(gy.get("harmonic_amp_degph", [0.0])))))
    put("gyro_harmonic_period_h", gy.get("harmonic_period_h", 24.0))
    put("arw_deg_rth", max(gy.get("arw_deg_rth", 0.0), gy.get("dither_arw_deg_rth", 0.0)))
    mu = float(np.max(np.abs(gy.get("mass_unbalance_degph_per_g", [0.0]))))
    put("mass_unbalance_sigma_degph_per_g", mu if gy.get("model", "rlg") == "floated" else 0.0)
    abias = float(np.max(np.abs(ac.get("bias_ug", [0.0]))))
    put("accel_bias_sigma_ug", max(np.hypot(ac.get("bias_sigma_ug", 0.0), abias), 1.0))
    put("accel_markov_sigma_ug", ac.get("markov_sigma_ug", 0.0))
    put("accel_markov_tau_h", ac.get("markov_tau_h", 1.0))
    put("vrw_ug_rthz", ac.get("vrw_ug_rthz", 0.0))
    if o.substep_s is None:
        o.substep_s = STRAPDOWN_SUBSTEP_S if o.ins_type == "strapdown" else o.node_interval_s
    return o, src


def nav_arrays(log: VoyageLog) -> dict:
    nav = log.nav.get("/ins/nav")
    if nav is None or len(nav) < 2:
        raise InsOutputError(f"{log.path}: no /ins/nav output to smooth (the INS-output smoother needs the INS's "
                             f"position, velocity and attitude)")
    t = np.asarray(nav.t_s, float)
    ok = np.isfinite(t) & np.isfinite(nav.lat_deg) & np.isfinite(nav.lon_deg) & np.isfinite(nav.height_m) & \
        np.isfinite(nav.vel_ned_mps).all(axis=1) & np.isfinite(nav.rpy_deg).all(axis=1)
    dropped = int((~ok).sum())
    t = t[ok]
    if len(t) < 2:
        raise InsOutputError(f"{log.path}: /ins/nav has fewer than two finite records")
    back = np.nonzero(np.diff(t) <= 0)[0]
    if len(back):
        i = int(back[0]) + 1
        raise InsOutputError(f"{log.path}: /ins/nav time does not increase at record {i} (t = {t[i]:.3f} s after "
                             f"{t[i - 1]:.3f} s)")
    lat, lon, h = nav.lat_deg[ok] * DEG, nav.lon_deg[ok] * DEG, nav.height_m[ok]
    r = frames.ecef_from_lla(lat, lon, h)
    v_n = nav.vel_ned_mps[ok]
    v_e = _ned_to_ecef(lat, lon, v_n)
    rpy = nav.rpy_deg[ok] * DEG
    # attitude matrices only where they are needed (C_nb_at, C_eb_at): a month of 1 Hz output
    # would hold 2.6 M of each
    return {"t": t, "lat": lat, "lon": lon, "h": h, "r": r, "v_e": v_e, "v_n": v_n, "rpy": rpy, "dropped": dropped}


def _ned_to_ecef(lat_rad: NDArray, lon_rad: NDArray, v_n: NDArray) -> NDArray:
    """NED vectors (n, 3) at geodetic positions -> ECEF, without forming the (n, 3, 3) matrices."""
    sl, cl, so, co = np.sin(lat_rad), np.cos(lat_rad), np.sin(lon_rad), np.cos(lon_rad)
    n_, e_, d_ = v_n[:, 0], v_n[:, 1], v_n[:, 2]
    return np.stack([-sl * co * n_ - so * e_ - cl * co * d_, -sl * so * n_ + co * e_ - cl * so * d_, cl * n_ - sl * d_],
                    axis=1)


def _ecef_to_ne(lat_rad: NDArray, lon_rad: NDArray, v_e: NDArray) -> NDArray:
    """North and east components (n, 2) of ECEF vectors at geodetic positions."""
    sl, cl, so, co = np.sin(lat_rad), np.cos(lat_rad), np.sin(lon_rad), np.cos(lon_rad)
    x, y, z = v_e[:, 0], v_e[:, 1], v_e[:, 2]
    return np.stack([-sl * co * x - sl * so * y + cl * z, -so * x + co * y], axis=1)


def C_nb_at(nav: dict, idx: NDArray) -> NDArray:
    """The INS's hull attitude (n, 3, 3), body to its NED, at output samples ``idx``."""
    rpy = nav["rpy"][idx]
    return frames.C_nb_from_rpy(rpy[:, 0], rpy[:, 1], rpy[:, 2])


def C_eb_at(nav: dict, idx: NDArray) -> NDArray:
    """The INS's hull attitude (n, 3, 3), body to ECEF, at output samples ``idx``."""
    return frames.C_en(nav["lat"][idx], nav["lon"][idx]) @ C_nb_at(nav, idx)


TURN_RATE_MAX_RADPS = 0.02
"""The largest turn rate the jump detector allows for: the trapezoidal prediction of a position step
errs by ``v w^2 dt^3 / 12`` in a turn."""


def _jumps(nav: dict, thr_m: float) -> tuple[NDArray, NDArray]:
    """Jumps of the output position beyond its velocity's trapezoidal prediction: times (s, of the
    sample after the jump) and the jumps (n, 3), NED at the INS position, horizontal only."""
    t = nav["t"]
    dt = np.diff(t)
    pred = 0.5 * (nav["v_e"][1:] + nav["v_e"][:-1]) * dt[:, None]
    jump_e = np.diff(nav["r"], axis=0) - pred
    jump_n = np.zeros_like(jump_e)
    jump_n[:, :2] = _ecef_to_ne(nav["lat"][1:], nav["lon"][1:], jump_e)
    speed = np.linalg.norm(nav["v_n"][1:, :2], axis=1)
    lim = thr_m + speed * TURN_RATE_MAX_RADPS**2 * dt**3 / 12.0
    big = np.nonzero(np.hypot(jump_n[:, 0], jump_n[:, 1]) > lim)[0]
    return t[big + 1], jump_n[big]


def _resets(log: VoyageLog, nav: dict, opts: InsOutputOptions, warnings: list) -> tuple[NDArray, NDArray, NDArray, str]:
    """Reset times (s), position and velocity corrections (NED at the INS, m and m/s), and where
    they came from.

    The output's own jumps are checked against the logged resets: a logged reset with a large
    correction and no jump is looked for as a mistimed one (a jump of the same size elsewhere) and
    otherwise reported; a jump with no logged reset is added as a reset and reported, by time."""
    thr = opts.reset_detect_m
    tj, jn = _jumps(nav, thr)
    med = float(np.median(np.diff(nav["t"])))
    recs = log.json_topics.get("/ins/reset")
    if recs is None or "/ins/reset" not in log.json_topics:
        warnings.append(f"the log has no /ins/reset topic: {len(tj)} resets detected as jumps of the /ins/nav "
                        f"position of more than {thr:g} m beyond its velocity's prediction (velocity jumps are not "
                        f"detected)")
        return tj, jn, np.zeros_like(jn), "detected"
    acc = [r for r in recs if r.get("accepted", True)]
    t = np.array([r["t_s"] for r in acc], float)
    dp = np.array([r["dpos_ned_m"] for r in acc], float).reshape(-1, 3)
    dv = np.array([r.get("dvel_ned_mps", [0.0, 0.0, 0.0]) for r in acc], float).reshape(-1, 3)
    used_j = np.zeros(len(tj), bool)
    source = "/ins/reset"
    notes = []
    for i in range(len(t)):
        size = float(np.hypot(dp[i, 0], dp[i, 1]))
        near = np.nonzero(~used_j & (np.abs(tj - t[i]) <= 1.5 * med + 1e-6))[0]
        if len(near):
            used_j[near[np.argmin(np.abs(tj[near] - t[i]))]] = True
            continue
        if size <= 2.0 * thr:
            continue
        same = np.nonzero(~used_j & (np.linalg.norm(jn[:, :2] - dp[i, :2], axis=1) <= 0.2 * size + thr))[0]
        if len(same):
            j = same[np.argmin(np.abs(tj[same] - t[i]))]
            used_j[j] = True
            notes.append(f"the reset logged at {t[i] / HOUR:.2f} h ({size:.0f} m) shows in /ins/nav at "
                         f"{tj[j] / HOUR:.2f} h: mistimed in the log, applied at {tj[j] / HOUR:.2f} h")
            t[i] = tj[j]
            source = "/ins/reset, corrected"
        else:
            notes.append(f"the reset logged at {t[i] / HOUR:.2f} h ({size:.0f} m) shows no jump in /ins/nav: applied "
                         f"as logged")
    extra = np.nonzero(~used_j)[0]
    for j in extra[:10]:
        notes.append(f"/ins/nav jumps by {np.hypot(jn[j, 0], jn[j, 1]):.0f} m at {tj[j] / HOUR:.2f} h with no reset "
                     f"logged: treated as a reset of that size")
    if len(extra) > 10:
        notes.append(f"... and {len(extra) - 10} more unlogged jumps")
    if len(extra):
        source = "/ins/reset, corrected"
        t = np.r_[t, tj[extra]]
        dp = np.vstack([dp, jn[extra]])
        dv = np.vstack([dv, np.zeros((len(extra), 3))])
        o = np.argsort(t, kind="stable")
        t, dp, dv = t[o], dp[o], dv[o]
    warnings.extend(notes)
    return t, dp, dv, source


def _drift_model(o: InsOutputOptions, damping: tuple[float, float] | None, current: str, damping_log: str
                 ) -> dr.DriftModel:
    return dr.DriftModel(
        o.ins_type, azimuth=o.azimuth, gyro_constant_sigma_radps=o.gyro_bias_sigma_degph * DEG_PER_H,
        gyro_rw_rts=o.gyro_rrw_degph_rth * DEG_PER_H / 60.0,
        gyro_markov_sigma_radps=o.gyro_markov_sigma_degph * DEG_PER_H, gyro_markov_tau_s=o.gyro_markov_tau_h * HOUR,
        gyro_harmonic_sigma_radps=o.gyro_harmonic_sigma_degph * DEG_PER_H,
        gyro_harmonic_period_s=o.gyro_harmonic_period_h * HOUR, gyro_white_rts=o.arw_deg_rth * DEG / 60.0,
        mass_unbalance_sigma_radps_per_mps2=o.mass_unbalance_sigma_degph_per_g * DEG_PER_H / G0,
        accel_bias_sigma_mps2=o.accel_bias_sigma_ug * MICRO_G, accel_markov_sigma_mps2=o.accel_markov_sigma_ug * MICRO_G,
        accel_markov_tau_s=o.accel_markov_tau_h * HOUR, accel_white_rts=o.vrw_ug_rthz * MICRO_G,
        current=current, damping_log=damping_log, current_sigma_mps=o.current_sigma_mps,
        current_rw_rts=o.current_rw_mps_rth / 60.0, damping=damping, height_tau_s=o.height_tau_s,
        href_white_m_rts=o.height_ref_noise_m_rts)


def _node_mean(node: NDArray, n_nodes: int, vals: NDArray) -> tuple[NDArray, NDArray]:
    """Per-node means of ``vals`` (m, ...) grouped by ``node`` (m,), and the counts."""
    cnt = np.bincount(node, minlength=n_nodes).astype(float)
    out = np.zeros((n_nodes,) + vals.shape[1:])
    np.add.at(out, node, vals)
    nz = cnt > 0
    out[nz] /= cnt[nz].reshape((-1,) + (1,) * (vals.ndim - 1))
    return out, cnt


# ----------------------------------------------------------------------------- fixed-lag windows
@dataclass
class CarriedPrior:
    """What a fixed-lag window hands on: the marginal of its final nodes (and of everything before
    them) on its cut node and the static parameters, ``| A_n (X_0 - X_lin) + A_s (theta - theta_lin)
    - b |`` in natural units (the next window's node 0 is that cut node)."""

    A_n: NDArray
    A_s: NDArray
    b: NDArray
    X_lin: NDArray
    th_lin: NDArray

    def block(self, x) -> tuple:
        """The prior as a solver block on node 0 and the static variable."""
        X, th = x
        res = self.A_n @ (X[0] - self.X_lin) + self.A_s @ (th - self.th_lin) - self.b
        return ("prior", np.array([[0, sv.STATIC]]), [self.A_n[None], self.A_s[None]], res[None])

    def mean_cov(self, scale: NDArray) -> tuple[NDArray, NDArray]:
        """Mean and covariance of ``(X_0, theta) / scale`` (the forward filter's coordinates)."""
        d = self.A_n.shape[1]
        A = np.hstack([self.A_n * scale[None, :d], self.A_s * scale[None, d:]])
        Ai = np.linalg.pinv(A)
        return np.r_[self.X_lin, self.th_lin] / scale + Ai @ self.b, Ai @ Ai.T


@dataclass
class WindowStart:
    """How one window of a fixed-lag smooth sits in its voyage (:mod:`.ins_output_stream`).

    Attributes
    ----------
    t_origin_s : the voyage's first ``/ins/nav`` time, s since the log's start (the error model's
        t = 0, and the origin of the node and sub-step grids).
    lat0_rad, lon0_rad : the position of that record (the inertial platforms' alignment frame, the
        damping gains' latitude).
    free_azimuth0_rad : a free-azimuth platform's angle at the window's first record.
    current, damping_log, clock : the first window's current model, log kind and whether the fixes'
        clock offset is estimated (None: decided from this window's data).
    prior : the marginal of the windows before, or None (the first window: the initial priors).
    t_first_node_s : the window's first node time (its output may start earlier, so that the
        sub-step means and accelerations at that node are the voyage's); None: the first record.
    pre_node_t_s : the window before's node times in that lead-in (they are sub-step points).
    C_ew0 : (3, 3) the wander frame (the error state's axes) at the first node, as the window
        before carried it there.
    """

    t_origin_s: float
    lat0_rad: float
    lon0_rad: float
    free_azimuth0_rad: float = 0.0
    current: str | None = None
    damping_log: str | None = None
    clock: bool | None = None
    prior: CarriedPrior | None = None
    t_first_node_s: float | None = None
    pre_node_t_s: NDArray | None = None
    C_ew0: NDArray | None = None


# ----------------------------------------------------------------------------- the problem
class InsOutputProblem:
    """The linear smoothing problem of an INS-output log (a :class:`~.solver.Problem`).

    The state is a pair ``(X, theta)``: ``X`` (n_nodes, d) the error state at every node,
    ``theta`` (p,) the static parameters (the drift model's, then the fixes' clock offset).
    Every factor is linear: each kind is kept as ``r0 + A_node x_node (+ A_static theta)``.

    ``start`` (a :class:`WindowStart`) makes the problem of one window of a fixed-lag smooth
    (:mod:`.ins_output_stream`): the log is a span of the voyage, its times and node grid are the
    voyage's, the model is the one the first window settled, and the first node's prior is the
    marginal of the windows before.
    """

    linear = True
    """Every residual is affine in the state: the solver solves once (and reweights)."""
    start: WindowStart | None = None
    """A fixed-lag window's place in its voyage (None: the whole log; subclasses that build their
    own state, :class:`~.esg.EsgProblem`, keep it so)."""

    def __init__(self, log: VoyageLog, cfg: Any, opts: InsOutputOptions, start: WindowStart | None = None) -> None:
        self.cfg = cfg
        self.start = start
        self.log = log
        self.warnings: list[str] = list(log.warnings)
        self.rejected: list[dict] = []
        o, self.param_source = _fill(opts, log)
        self.opts = o
        nav = nav_arrays(log)
        if nav["dropped"]:
            self.warnings.append(f"/ins/nav: {nav['dropped']} records with non-finite fields dropped")
        self.nav = nav
        t = nav["t"]
        # the nodes: every node interval on the output's own grid, plus the output samples nearest the fixes
        fx = log.fixes
        fix_t = np.zeros(0) if fx is None else np.asarray(fx["t_s"], float)
        # times from the voyage's first output record (the platforms' t = 0 of the error model)
        t_org = t[0] if start is None else start.t_origin_s
        self.t_origin_s = float(t_org)
        # a fixed-lag window's output starts before its first node (the sub-step means and the
        # acceleration there are then the voyage's)
        i0 = 0 if start is None or start.t_first_node_s is None else \
            int(np.searchsorted(t, start.t_first_node_s - 1e-9))
        if i0 >= len(t) - 1:
            raise InsOutputError(f"{log.path}: the /ins/nav record is too short to smooth")
        k0 = np.floor((t[i0] - t_org) / o.node_interval_s + 1e-9)
        grid_t = t_org + np.arange(k0, np.floor((t[-1] - t_org) / o.node_interval_s + 1e-9) + 1) * o.node_interval_s
        want = np.searchsorted(t, grid_t - 1e-9)
        fix_ok = np.zeros(len(fix_t), bool)
        if len(fix_t):
            fix_ok = self._fix_validity(fx, fix_t, t)
        fsamp = np.clip(np.searchsorted(t, fix_t[fix_ok]), 0, len(t) - 1) if fix_ok.any() else np.zeros(0, int)
        # gaps in the output: a node on each side, and the summary says so
        dt = np.diff(t)
        med = float(np.median(dt))
        gap = np.nonzero(dt > max(5.0 * med, 2.0 * o.node_interval_s))[0]
        for i in gap:
            self.warnings.append(f"/ins/nav gap of {dt[i]:.1f} s after t = {t[i]:.1f} s: the error state is propagated "
                                 f"across it by the model alone, with its growing uncertainty")
        node_samp = np.unique(np.r_[i0, want, fsamp, gap, gap + 1, len(t) - 1].astype(int))
        node_samp = node_samp[(node_samp >= i0) & (node_samp < len(t))]
        self.node_samp = node_samp
        self.node_t = t[node_samp]
        self.n_nodes = N = len(node_samp)
        if N < 2:
            raise InsOutputError(f"{log.path}: the /ins/nav record is too short to smooth")
        # sub-step grid for the transitions: every substep_s on the output grid, plus the nodes
        j0 = np.floor((t[0] - t_org) / o.substep_s + 1e-9)
        sub = np.searchsorted(t, t_org + np.arange(j0, np.floor((t[-1] - t_org) / o.substep_s + 1e-9) + 1) * o.substep_s
                              - 1e-9)
        pre = np.zeros(0, int) if start is None or start.pre_node_t_s is None else \
            np.searchsorted(t, np.asarray(start.pre_node_t_s, float) - 1e-9)  # the window before's nodes there
        g_idx = np.unique(np.r_[sub, node_samp, pre].astype(int))
        g_idx = g_idx[g_idx < len(t)]
        self.g_idx = g_idx
        node_in_g = np.searchsorted(g_idx, node_samp)
        # velocity on the sub-step grid: the mean over each sub-step (the sea's motion averages out)
        v_s = window_mean(t, nav["v_e"], t[g_idx], o.substep_s)
        damping = None
        if o.damping == "on":
            from ..ins.platform import damping_gains

            damping = damping_gains(o.damping_ratio, o.damping_k2,
                                    float(nav["lat"][0]) if start is None else start.lat0_rad)
        self.inp = em.nav_inputs(t[g_idx] - t_org, nav["r"][g_idx], v_s, C_eb_at(nav, g_idx), o.ins_type, o.azimuth,
                                 damping=damping, height_tau_s=o.height_tau_s,
                                 origin_lat_lon_rad=None if start is None else (start.lat0_rad, start.lon0_rad),
                                 free_azimuth0_rad=0.0 if start is None else self._free_azimuth_g0(t[g_idx], nav, g_idx,
                                                                                                    node_in_g[0]),
                                 C_ew_at=None if start is None or start.C_ew0 is None else
                                 (int(node_in_g[0]), start.C_ew0))
        # aids
        self.log_recs = log.json_topics.get("/log") if cfg.use_log else None
        log_kind = self.log_recs[0].get("kind", "em") if self.log_recs else None
        current = o.current
        if current == "auto":
            current = "random_walk" if (log_kind == "em" or (damping is not None and log_kind != "doppler")) else "none"
        damping_log = "doppler" if log_kind == "doppler" else "em"
        if start is not None and start.current is not None:  # the first window's: every window has one state
            current, damping_log = start.current, start.damping_log
        self.current_mode, self.damping_log = current, damping_log
        self.model = _drift_model(o, damping, current, damping_log)
        self.lay = dr.layout(self.model)
        d, p0 = self.lay.d, self.lay.p
        self.clock = (o.clock_offset_sigma_s > 0 and fix_ok.sum() >= 3) if start is None or start.clock is None \
            else start.clock
        self.p = p0 + (1 if self.clock else 0)
        t_a = time.perf_counter()
        self.tr = dr.transitions(self.model, self.inp, node_in_g)
        self.transition_s = time.perf_counter() - t_a
        if self.tr.n_floored:
            self.warnings.append(f"{self.tr.n_floored} process-noise eigenvalues raised to the floor "
                                 f"(factors.ins_drift.EIG_FLOOR)")
        # resets
        nav_r = nav if i0 == 0 else {k: (v[i0:] if isinstance(v, np.ndarray) else v) for k, v in nav.items()}
        rt, rdp, rdv, self.reset_source = _resets(log, nav_r, o, self.warnings)
        inside = (rt > self.node_t[0]) & (rt <= self.node_t[-1])
        if (~inside).any():
            self.warnings.append(f"{int((~inside).sum())} resets outside the smoothed span ignored")
        rt, rdp, rdv = rt[inside], rdp[inside], rdv[inside]
        self.reset_t = rt
        u = np.zeros((N - 1, d))
        if len(rt):
            lat_r = np.interp(rt, t, nav["lat"])
            lon_r = np.interp(rt, t, nav["lon"])
            kr = np.clip(np.searchsorted(self.tr.t_s + t_org, rt, side="left"), 1, N - 1)
            C_ew_r = self.inp.C_ew[node_in_g[kr]]
            dpos_w = dr.ned_to_w(rdp, lat_r, lon_r, C_ew_r)
            dvel_w = dr.ned_to_w(rdv, lat_r, lon_r, C_ew_r)
            T = em.transport_matrix(self.inp)[node_in_g[kr]]
            u = dr.reset_inputs(self.tr, rt - t_org, dr.reset_jump(dpos_w, dvel_w, T, d))
        self.u = u
        self.tr.A_mid = None  # only the reset inputs need it: (N, d, d) less to hold
        # the space: node scales and static scales
        nav_sig = self._nav_prior_sigma()
        xs, ts = dr.prior_sigmas(self.model, nav_sig)
        if self.clock:
            ts = np.r_[ts, o.clock_offset_sigma_s]
        self.x_prior_sigma, self.theta_prior_sigma = xs, ts
        self.space = sv.Space(d, xs.copy(), self.p, ts.copy())
        self.static_names = list(self.lay.static_names) + (["fix_clock_offset_s"] if self.clock else [])
        # linear factors
        self._build_between()
        self.fixes = self._build_fixes(fx, fix_t, fix_ok, fsamp)
        self.logm = self._build_log()
        self.headm = self._build_heading()
        self.w = {"fix": np.ones(len(self.fixes["node"])), "log": np.ones(len(self.logm["node"]) if self.logm else 0),
                  "heading": np.ones(len(self.headm["node"]) if self.headm else 0)}
        self.fix_active = np.ones(len(self.fixes["node"]), bool)

    # --- construction
    def _free_azimuth_g0(self, t_g: NDArray, nav: dict, g_idx: NDArray, g_node0: int) -> float:
        """A free-azimuth platform's angle at the first sub-step point, from the window start's
        angle at its first node (the trapezoids of :func:`ins_fg.ins.error_model.nav_inputs`)."""
        y = em.OMEGA_IE_RADPS * np.sin(nav["lat"][g_idx[:g_node0 + 1]])
        return float(self.start.free_azimuth0_rad - np.sum(0.5 * np.diff(t_g[:g_node0 + 1]) * (y[1:] + y[:-1])))

    def _fix_validity(self, fx: dict, fix_t: NDArray, t: NDArray) -> NDArray:
        cov = fx["cov_enu_m2"]
        diag = np.diagonal(cov, axis1=1, axis2=2)
        finite = np.isfinite(fx["lat_deg"]) & np.isfinite(fx["lon_deg"]) & np.isfinite(cov[:, :2, :2]).all(axis=(1, 2))
        pos = finite & (diag[:, :2] > 0).all(axis=1)
        half = 0.5 * self.opts.node_interval_s
        inside = (fix_t >= t[0] - half) & (fix_t <= t[-1] + half)
        keep = pos & inside
        for i in np.nonzero(~keep)[0]:
            reason = ("non-finite position or covariance" if not finite[i] else
                      "zero or negative sigma" if not pos[i] else "outside the /ins/nav record")
            self.rejected.append({"topic": "/fix", "t_s": float(fix_t[i]), "reason": reason})
        if self.cfg.fixes_every_s:
            last = -np.inf
            for i in np.nonzero(keep)[0]:
                if fix_t[i] < last + self.cfg.fixes_every_s - 1e-6:
                    keep[i] = False
                else:
                    last = fix_t[i]
        return keep

    def _nav_prior_sigma(self) -> NDArray:
        c, o = self.cfg, self.opts
        tilt = o.init_tilt_sigma_arcsec * ARCSEC
        az = o.init_azimuth_sigma_arcmin * DEG / 60.0
        return np.array([c.init_pos_sigma_m, c.init_pos_sigma_m, 10.0, c.init_vel_sigma_mps, c.init_vel_sigma_mps,
                         0.05, tilt, tilt, az, max(o.accel_bias_sigma_ug, 10.0) * MICRO_G])

    def _build_between(self) -> None:
        tr = self.tr
        W = tr.W
        Ai = -W @ tr.Phi
        Aj = W  # shared with the transitions (no block writes into its Jacobians)
        As = -W @ tr.Psi
        if self.clock:
            As = np.concatenate([As, np.zeros((len(W), W.shape[1], 1))], axis=2)
        r0 = -np.einsum("nij,nj->ni", W, self.u)
        self.between = (Ai, Aj, As, r0)

    def _node_frames(self, k: NDArray) -> tuple[NDArray, NDArray, NDArray]:
        """C_ew, C_nw (true-frame approximations at the INS position) and v_w at nodes ``k``."""
        gi = np.searchsorted(self.g_idx, self.node_samp[k])
        C_ew = self.inp.C_ew[gi]
        C_nw = self.inp.C_nw[gi]
        v_w = np.einsum("nji,nj->ni", C_ew, self.nav["v_e"][self.node_samp[k]])
        return C_ew, C_nw, v_w

    def _build_fixes(self, fx, fix_t, fix_ok, fsamp) -> dict:
        ki = np.nonzero(fix_ok)[0]
        N = self.n_nodes
        if not len(ki):
            self.warnings.append("the log has no usable fixes: the solution is the INS output with its model's "
                                 "uncertainty")
            return {"node": np.zeros(0, int), "t_s": np.zeros(0), "idx": ki}
        node = np.clip(np.searchsorted(self.node_samp, fsamp), 0, N - 1)
        nav = self.nav
        s = self.node_samp[node]
        dt = fix_t[ki] - nav["t"][s]
        # INS position at the fix time: the node's output moved by its velocity
        r_ins = nav["r"][s] + nav["v_e"][s] * dt[:, None]
        lat, lon = fx["lat_deg"][ki] * DEG, fx["lon_deg"][ki] * DEG
        h = np.where(np.isfinite(fx["height_m"][ki]), fx["height_m"][ki], 0.0)
        r_fix = frames.ecef_from_lla(lat, lon, h)
        C_ew, C_nw, v_w = self._node_frames(node)
        z = dr.fix_measurement(r_ins, r_fix, C_ew)
        cov_w = dr.enu_cov_to_w(fx["cov_enu_m2"][ki], C_nw)
        vz = np.isfinite(fx["height_m"][ki]) & (fx["cov_enu_m2"][ki][:, 2, 2] > 0)
        rr = 3 if self.opts.use_fix_altitude else 2
        d, p = self.lay.d, self.p
        n = len(ki)
        H = np.zeros((n, rr, d))
        H[:, :, 0:rr] = np.eye(rr)
        H[:, :, 3:3 + rr] = np.eye(rr) * dt[:, None, None]
        Hs = np.zeros((n, rr, p))
        if self.clock:
            Hs[:, :, -1] = v_w[:, :rr]
        cw = cov_w[:, :rr, :rr].copy()
        if rr == 3:
            bad = ~vz
            cw[bad, 2, :] = 0.0
            cw[bad, :, 2] = 0.0
            cw[bad, 2, 2] = 1e12
        Wm = np.linalg.inv(np.linalg.cholesky(cw))
        return {"node": node, "t_s": fix_t[ki], "idx": ki, "A": Wm @ H, "As": Wm @ Hs,
                "r0": -np.einsum("nij,nj->ni", Wm, z[:, :rr]), "z_w": z, "cov_w": cov_w}

    def _aid_nodes(self, t_meas: NDArray) -> tuple[NDArray, NDArray]:
        """Nearest node of each measurement, and which lie within half a node interval of it and
        within the output's record (the INS values an aid is compared with are interpolated from
        the output, which does not extend past its ends)."""
        nt = self.node_t
        j = np.clip(np.searchsorted(nt, t_meas), 1, len(nt) - 1)
        left = np.abs(nt[j - 1] - t_meas) <= np.abs(nt[j] - t_meas)
        node = np.where(left, j - 1, j)
        t = self.nav["t"]
        ok = (np.abs(nt[node] - t_meas) <= 0.5 * self.opts.node_interval_s + 1e-6) & (t_meas >= t[0]) & \
            (t_meas <= t[-1])
        return node, ok

    def _eff_sigma(self, sig: NDArray, cnt: NDArray, span_s: float) -> NDArray:
        n_eff = np.minimum(cnt, max(span_s / self.opts.aid_correlation_s, 1.0))
        return sig / np.sqrt(np.maximum(n_eff, 1.0))

    def _build_log(self) -> dict | None:
        recs = self.log_recs
        if not recs:
            return None
        nav = self.nav
        lt = column(recs, "t_s", dtype=float)
        fwd = column(recs, "vel_fwd_mps", None, float)  # missing or null: NaN
        stb = column(recs, "vel_stbd_mps", None, float)
        sig = column(recs, "sigma_mps", 0.05, float)
        kind = recs[0].get("kind", "em")
        doppler = kind == "doppler" and np.isfinite(stb).any()
        good = np.isfinite(lt) & np.isfinite(fwd) & (sig > 0) & (np.isfinite(stb) if doppler else True)
        nbad = int((~good).sum())
        if nbad:
            self.rejected.append({"topic": "/log", "t_s": float(lt[~good][0]), "reason":
                                  f"{nbad} records with a non-finite speed or non-positive sigma"})
        lt, fwd, stb, sig = lt[good], fwd[good], stb[good], sig[good]
        node, ok = self._aid_nodes(lt)
        node, lt, fwd, stb, sig = node[ok], lt[ok], fwd[ok], stb[ok], sig[ok]
        if not len(node):
            return None
        # the INS's hull axes and velocity at each sample (interpolated output)
        t = nav["t"]
        j = np.clip(np.searchsorted(t, lt), 0, len(t) - 1)
        C_eb = C_eb_at(nav, j)
        v_e = np.stack([np.interp(lt, t, nav["v_e"][:, a]) for a in range(3)], 1)
        C_ew, C_nw, _ = self._node_frames(node)
        C_wb = np.swapaxes(C_ew, -1, -2) @ C_eb
        v_w = np.einsum("nji,nj->ni", C_ew, v_e)
        d, p = self.lay.d, self.p
        N = self.n_nodes
        if doppler:
            # z = v_ins - C_wb,ins v_log (horizontal, w): dv - v x psi + e (ground-relative: no current)
            v_log_w = np.einsum("nij,nj->ni", C_wb[:, :, :2], np.stack([fwd, stb], 1))
            z = v_w - v_log_w
            zm, cnt = _node_mean(node, N, z[:, :2])
            vm, _ = _node_mean(node, N, v_w)
            sm, _ = _node_mean(node, N, sig)
            use = np.nonzero(cnt > 0)[0]
            se = self._eff_sigma(sm[use], cnt[use], self.opts.node_interval_s)
            cov = np.zeros((len(use), 2, 2))
            cov[:, 0, 0] = cov[:, 1, 1] = se**2
            X0 = np.zeros((len(use), d))
            lay_nc = self.lay
            res, Jx, Jt = dr.velocity_residuals(lay_nc, X0, np.zeros(self.lay.p), zm[use], vm[use], cov,
                                                self._node_frames(use)[1])
            rows = 2
        else:
            # z = fwd_ins . v_ins - u_log: fwd . dv - (fwd x v) . psi + fwd . c - e
            f_w = C_wb[:, :, 0]
            z = np.einsum("ni,ni->n", f_w, v_w) - fwd
            zm, cnt = _node_mean(node, N, z)
            fm, _ = _node_mean(node, N, f_w)
            vm, _ = _node_mean(node, N, v_w)
            sm, _ = _node_mean(node, N, sig)
            use = np.nonzero(cnt > 0)[0]
            se = self._eff_sigma(sm[use], cnt[use], self.opts.node_interval_s)
            C_nw_u = self._node_frames(use)[1]
            X0 = np.zeros((len(use), d))
            res, Jx, Jt = dr.log_speed_residuals(self.lay, X0, np.zeros(self.lay.p), zm[use], vm[use], fm[use], se,
                                                 C_nw_u)
            rows = 1
        As = np.zeros((len(use), rows, p))
        As[:, :, :self.lay.p] = Jt
        return {"node": use, "t_s": self.node_t[use], "A": Jx, "As": As, "r0": res, "kind": "doppler" if doppler else "em",
                "samples": int(len(lt)), "count": cnt[use].astype(int)}

    def _build_heading(self) -> dict | None:
        recs = self.log.json_topics.get("/heading") if self.cfg.use_heading else None
        if not recs:
            return None
        nav = self.nav
        ht = column(recs, "t_s", dtype=float)
        hd = column(recs, "heading_deg", dtype=float) * DEG
        hs = column(recs, "sigma_deg", 0.1, float) * DEG
        good = np.isfinite(ht) & np.isfinite(hd) & (hs > 0)
        if (~good).any():
            self.rejected.append({"topic": "/heading", "t_s": float(ht[~good][0]),
                                  "reason": f"{int((~good).sum())} records with a non-finite heading or sigma"})
        ht, hd, hs = ht[good], hd[good], hs[good]
        t = nav["t"]
        keep = heading_at_output(t, ht)
        if keep is not None:
            self.warnings.append(f"/heading: {len(ht)} samples, /ins/nav every {np.median(np.diff(t)):.3g} s: only the "
                                 f"{int(keep.sum())} samples at INS output times are used (the INS heading between "
                                 f"its records is not known: the ship yaws)")
            ht, hd, hs = ht[keep], hd[keep], hs[keep]
        node, ok = self._aid_nodes(ht)
        node, ht, hd, hs = node[ok], ht[ok], hd[ok], hs[ok]
        if not len(node):
            return None
        # INS heading at each sample: unwrap, interpolate
        yaw = np.unwrap(nav["rpy"][:, 2])
        yi = np.interp(ht, t, yaw)
        z = (yi - hd + np.pi) % (2 * np.pi) - np.pi
        N = self.n_nodes
        zm, cnt = _node_mean(node, N, z)
        sm, _ = _node_mean(node, N, hs)
        use = np.nonzero(cnt > 0)[0]
        se = self._eff_sigma(sm[use], cnt[use], self.opts.node_interval_s)
        _, C_nw, _ = self._node_frames(use)
        s = self.node_samp[use]
        res, J = dr.heading_residuals(self.lay, np.zeros((len(use), self.lay.d)), zm[use], se, nav["lat"][s],
                                      nav["h"][s], C_nw)
        return {"node": use, "t_s": self.node_t[use], "A": J, "As": np.zeros((len(use), 1, self.p)), "r0": res,
                "samples": int(len(ht)), "count": cnt[use].astype(int)}

    # --- the solver's interface
    def zero_state(self) -> tuple[NDArray, NDArray]:
        return np.zeros((self.n_nodes, self.lay.d)), np.zeros(self.p)

    def _meas_block(self, name: str, m: dict, X: NDArray, th: NDArray, lo: int, hi: int, w: NDArray,
                    active: NDArray | None = None) -> tuple | None:
        sel = (m["node"] >= lo) & (m["node"] < hi)
        if active is not None:
            sel &= active
        if not sel.any():
            return None
        k = m["node"][sel]
        sw = np.sqrt(w[sel])[:, None]
        A = m["A"][sel] * sw[:, :, None]
        As = m["As"][sel] * sw[:, :, None]
        b = (m["r0"][sel] + np.einsum("nij,nj->ni", m["A"][sel], X[k]) + np.einsum("nij,j->ni", m["As"][sel], th)) * sw
        return (name, np.c_[k, np.full(len(k), sv.STATIC)], [A, As], b)

    def blocks(self, x, lo: int, hi: int, prior: Any, weights: dict | None = None, active: NDArray | None = None
               ) -> list:
        X, th = x
        w = self.w if weights is None else weights
        act = self.fix_active if active is None else active
        out = []
        Ai, Aj, As, r0 = self.between
        i = np.arange(lo, hi - 1)
        if len(i):
            sl, sl1 = slice(lo, hi - 1), slice(lo + 1, hi)  # views, not copies: a month is 43k intervals
            b = r0[sl] + np.einsum("nij,nj->ni", Ai[sl], X[sl]) + np.einsum("nij,nj->ni", Aj[sl], X[sl1]) + \
                np.einsum("nij,j->ni", As[sl], th)
            out.append(("between", np.c_[i, i + 1, np.full(len(i), sv.STATIC)], [Ai[sl], Aj[sl], As[sl]], b))
        if lo == 0 and self.start is not None and self.start.prior is not None:
            out.append(self.start.prior.block(x))
        elif lo == 0:
            xs = self.x_prior_sigma
            out.append(("prior", np.array([[0]]), [np.diag(1.0 / xs)[None]], (X[0] / xs)[None]))
            ts = self.theta_prior_sigma
            out.append(("prior", np.array([[sv.STATIC]]), [np.diag(1.0 / ts)[None]], (th / ts)[None]))
        elif prior is not None:
            out.append(prior(x))
        for name, m, ww, a in (("fix", self.fixes, w["fix"], act), ("log", self.logm, w["log"], None),
                               ("heading", self.headm, w["heading"], None)):
            if m is None or not len(m["node"]):
                continue
            blk = self._meas_block(name, m, X, th, lo, hi, ww, a)
            if blk is not None:
                out.append(blk)
        return out

    def retract(self, x, d_nodes: NDArray, d_static: NDArray | None, lo: int):
        X = x[0].copy()
        X[lo:lo + len(d_nodes)] += d_nodes
        th = x[1] + d_static if d_static is not None else x[1]
        return X, th

    def local(self, x, k: int, x_lin):
        return x[0][k] - x_lin[0][k], x[1] - x_lin[1]

    def norms(self, name: str, x) -> NDArray:
        """Unweighted whitened residual norms of the measurements of one kind."""
        m = {"fix": self.fixes, "log": self.logm, "heading": self.headm}[name]
        if m is None or not len(m["node"]):
            return np.zeros(0)
        X, th = x
        r = m["r0"] + np.einsum("nij,nj->ni", m["A"], X[m["node"]]) + np.einsum("nij,j->ni", m["As"], th)
        return np.linalg.norm(r, axis=1)

    def update_weights(self, x, lo: int, hi: int) -> None:
        for name in ("fix", "log", "heading"):
            u = self.norms(name, x)
            if len(u):
                self.w[name] = frobust.weights(u, self.cfg.robust, self.cfg.robust_k)

    # --- the forward filter that tests each fix
    def gate_fixes(self) -> NDArray:
        """A forward Kalman filter over the problem's own factors (scaled coordinates): each fix's
        innovation is tested against the chi-square quantile ``cfg.reject_probability`` (2 or 3
        dof); two refusals in a row inflate the filter's covariance (the filter, not the fixes, is
        then wrong). Returns which fixes pass."""
        d, p = self.lay.d, self.p
        n = d + p
        s = np.r_[self.space.scale, self.space.static_scale]
        Ai, Aj, As, r0 = self.between
        P = np.diag(np.r_[self.x_prior_sigma, self.theta_prior_sigma] / s) ** 2
        m = np.zeros(n)
        if self.start is not None and self.start.prior is not None:
            m, P = self.start.prior.mean_cov(s)  # the windows before, in the scaled coordinates
        fx = self.fixes
        nf = len(fx["node"])
        ok = np.ones(nf, bool)
        if not nf:
            return ok
        rows = fx["A"].shape[1]
        thr = float(chi2_ppf(self.cfg.reject_probability, rows))
        by_node: dict[int, list] = {}
        for name, mm in (("log", self.logm), ("heading", self.headm)):
            if mm is not None:
                for j, k in enumerate(mm["node"]):
                    by_node.setdefault(int(k), []).append((name, mm, j))
        for j, k in enumerate(fx["node"]):
            by_node.setdefault(int(k), []).append(("fix", fx, j))
        # transition in scaled state: x_{k+1} = Phi x_k + Psi th + u + w, W^T W = Qd^-1 (scaled
        # node by node: a month's (N, d, d) copies are not made)
        isc, sc, ssc = 1.0 / self.space.scale, self.space.scale, self.space.static_scale
        p0 = self.lay.p
        refused_run = 0
        F = np.eye(n)
        for k in range(self.n_nodes):
            if k > 0:
                F[:d, :d] = self.tr.Phi[k - 1] * isc[:, None] * sc[None, :]
                F[:d, d:d + p0] = self.tr.Psi[k - 1] * isc[:, None] * ssc[None, :p0]
                m = F @ m
                m[:d] += self.u[k - 1] / sc
                P = F @ P @ F.T
                P[:d, :d] += self.tr.Qd[k - 1] / sc[:, None] / sc[None, :]
            for name, mm, j in by_node.get(k, []):
                H = np.hstack([mm["A"][j] * self.space.scale[None, :], mm["As"][j] * self.space.static_scale[None, :]])
                nu = -(mm["r0"][j] + H @ m)
                S = H @ P @ H.T + np.eye(len(nu))
                if name == "fix":
                    c2 = float(nu @ np.linalg.solve(S, nu))
                    if c2 > thr:
                        refused_run += 1
                        if refused_run < 2:
                            ok[j] = False
                            continue
                        P[:d, :d] *= 100.0
                        S = H @ P @ H.T + np.eye(len(nu))
                        c2 = float(nu @ np.linalg.solve(S, nu))
                        if c2 > thr:
                            ok[j] = False
                            continue
                    refused_run = 0
                K = np.linalg.solve(S, H @ P).T
                m = m + K @ nu
                IKH = np.eye(n) - K @ H
                P = IKH @ P @ IKH.T + K @ K.T
                P = 0.5 * (P + P.T)
        return ok


HEADING_AT_OUTPUT_S = 0.05
"""How close (s) a heading sample must be to an ``/ins/nav`` record to be compared with it, when
the INS output is sparser than the heading samples (:func:`heading_at_output`)."""


def heading_at_output(t_nav_s: NDArray, t_head_s: NDArray) -> NDArray | None:
    """Which heading samples to compare with the INS heading, when its output is sparser.

    A ship yaws in a seaway by a degree or so over seconds, so the INS heading interpolated
    between ``/ins/nav`` records tens of seconds apart is wrong by far more than a heading
    sensor's sigma. When the INS output interval is over 1.5 times the heading samples', only the
    samples within :data:`HEADING_AT_OUTPUT_S` of an output record are kept.

    Parameters
    ----------
    t_nav_s, t_head_s : (n,), (m,) float, increasing, s

    Returns
    -------
    (m,) bool or None
        The samples to keep, or None when all are kept (the output is as dense as the
        samples, or no sample falls on an output time).
    """
    if len(t_nav_s) < 2 or len(t_head_s) < 2:
        return None
    if np.median(np.diff(t_nav_s)) <= 1.5 * np.median(np.diff(t_head_s)):
        return None
    j = np.clip(np.searchsorted(t_nav_s, t_head_s), 1, len(t_nav_s) - 1)
    near = np.minimum(np.abs(t_head_s - t_nav_s[j - 1]), np.abs(t_nav_s[j] - t_head_s))
    keep = near <= HEADING_AT_OUTPUT_S
    return keep if keep.any() else None


def window_mean(t: NDArray, y: NDArray, at: NDArray, width_s: float) -> NDArray:
    """Mean of ``y`` (n, k) over ``[at - width/2, at + width/2]`` by cumulative trapezoids."""
    if width_s <= 0 or len(t) < 3:
        return np.stack([np.interp(at, t, y[:, a]) for a in range(y.shape[1])], 1)
    c = np.vstack([np.zeros((1, y.shape[1])), np.cumsum(0.5 * (y[1:] + y[:-1]) * np.diff(t)[:, None], axis=0)])
    a = np.clip(at - 0.5 * width_s, t[0], t[-1])
    b = np.clip(at + 0.5 * width_s, t[0], t[-1])
    ca = np.stack([np.interp(a, t, c[:, j]) for j in range(y.shape[1])], 1)
    cb = np.stack([np.interp(b, t, c[:, j]) for j in range(y.shape[1])], 1)
    wdt = (b - a)[:, None]
    point = np.stack([np.interp(at, t, y[:, j]) for j in range(y.shape[1])], 1)
    return np.where(wdt > 1e-9, (cb - ca) / np.maximum(wdt, 1e-9), point)


# ----------------------------------------------------------------------------- fit and outputs
FIT_OK_COST_PER_DOF = 2.0
FIT_OK_TOPIC_CHI2 = 4.0
_TOPIC = {"between": "drift_model", "prior": "initial_prior", "fix": "/fix", "log": "/log", "heading": "/heading"}


def fit_parts(pb: InsOutputProblem, x, used: NDArray, cut: int | None = None, pending: dict | None = None) -> dict:
    """The chi-square sums of a solution (unweighted, the rejected fixes left out): per topic, per
    segment between used fixes, and the counts :func:`fit_verdict` judges.

    Parameters
    ----------
    pb, x, used : the problem, its solution and which fixes are used.
    cut : int, optional
        Only the rows of the nodes ``[0, cut)`` (the nodes a fixed-lag window makes final: each
        row is then counted in exactly one window); the carried prior of a window is left out (it
        sums rows counted before). None: every node.
    pending : dict, optional
        The open segment handed on by the window before (``t0_s`` of its last used fix, ``chi2``,
        ``rows`` up to this window's node 0); the first segment here closes it.

    Returns
    -------
    dict: ``by`` (``{topic: {"n", "rows", "chi2"}}``), ``total``, ``meas_rows``, ``segments`` (the
    segments that end at a fix of ``[0, cut)``), ``pending`` (the segment left open at ``cut``,
    or None), ``n_fix`` and ``refused`` (the fixes of ``[0, cut)``), ``probability``.
    """
    N = pb.n_nodes
    c_end = N if cut is None else int(cut)
    w1 = {"fix": used.astype(float), "log": np.ones_like(pb.w["log"]), "heading": np.ones_like(pb.w["heading"])}
    blocks = pb.blocks(x, 0, N, None, weights=w1, active=used)
    carried = pb.start is not None and pb.start.prior is not None
    by: dict[str, dict] = {}
    total, meas_rows = 0.0, 0
    for kind, keys, _, b in blocks:
        if kind == "prior" and carried:
            continue
        if c_end < N:
            sel = keys[:, 0] < c_end
            if not sel.any():
                continue
            keys, b = keys[sel], b[sel]
        t = _TOPIC.get(kind, kind)
        e = by.setdefault(t, {"n": 0, "rows": 0, "chi2": 0.0})
        e["n"] += len(keys)
        e["rows"] += b.size
        c = float(np.sum(b**2))
        e["chi2"] += c
        total += c
        if kind not in ("between", "prior"):
            meas_rows += b.size
    # per segment between consecutive used fixes: the transitions and the aids in it, the fix at its end
    segs = []
    fx = pb.fixes
    fn = fx["node"][used] if len(fx["node"]) else np.zeros(0, int)
    ft = fx["t_s"][used] if len(fx["node"]) else np.zeros(0)
    q = pb.opts.segment_test_probability
    out_pending = pending
    if len(fn) >= 2 or (len(fn) and cut is not None) or pending is not None:
        Ai, Aj, As, r0 = pb.between
        X, th = x
        i = np.arange(N - 1)
        bt = r0 + np.einsum("nij,nj->ni", Ai, X[i]) + np.einsum("nij,nj->ni", Aj, X[i + 1]) + \
            np.einsum("nij,j->ni", As, th)
        c_tr = np.r_[0.0, np.cumsum(np.sum(bt**2, axis=1))]
        if len(fn):
            rf = fx["r0"] + np.einsum("nij,nj->ni", fx["A"], X[fx["node"]]) + np.einsum("nij,j->ni", fx["As"], th)
            c_fix = np.sum(rf**2, axis=1)[used]
            rows_fix = rf.shape[1]
        aid_c = np.zeros(N)
        aid_r = np.zeros(N)
        for m in (pb.logm, pb.headm):
            if m is not None and len(m["node"]):
                r = m["r0"] + np.einsum("nij,nj->ni", m["A"], X[m["node"]]) + np.einsum("nij,j->ni", m["As"], th)
                np.add.at(aid_c, m["node"], np.sum(r**2, axis=1))
                np.add.at(aid_r, m["node"], r.shape[1])
        ca, cr = np.r_[0.0, np.cumsum(aid_c)], np.r_[0.0, np.cumsum(aid_r)]
        last = None
        for s in range(len(fn)):
            b = int(fn[s])
            if b >= c_end:
                break
            if last is not None:
                a = int(fn[last])
                last_t = float(ft[last])
                if b <= a:
                    continue
                chi2 = float(c_tr[b] - c_tr[a] + c_fix[s] + ca[b + 1] - ca[a + 1])
                rows = int(rows_fix + cr[b + 1] - cr[a + 1])
            elif pending is not None:
                last_t = float(pending["t0_s"])
                chi2 = float(pending["chi2"] + c_tr[b] + c_fix[s] + ca[b + 1])
                rows = int(pending["rows"] + rows_fix + cr[b + 1])
            else:
                last = s
                continue
            last = s
            lim = float(chi2_ppf(q, rows))
            segs.append({"t0_s": last_t, "t1_s": float(ft[s]), "chi2": chi2, "dof": rows,
                         "limit": lim, "ok": bool(chi2 <= lim)})
        if cut is not None:
            if last is not None:
                a = int(fn[last])
                out_pending = {"t0_s": float(ft[last]), "chi2": float(c_tr[c_end] - c_tr[a] + ca[c_end] - ca[a + 1]),
                               "rows": int(cr[c_end] - cr[a + 1])}
            elif pending is not None:
                out_pending = {"t0_s": float(pending["t0_s"]), "chi2": float(pending["chi2"] + c_tr[c_end] + ca[c_end]),
                               "rows": int(pending["rows"] + cr[c_end])}
    in_span = fx["node"] < c_end if len(fx["node"]) else np.zeros(0, bool)
    n_fix = int(in_span.sum())
    refused = n_fix - int(np.sum(used[in_span])) if n_fix else 0
    return {"by": by, "total": total, "meas_rows": int(meas_rows), "segments": segs, "pending": out_pending,
            "n_fix": n_fix, "refused": refused, "probability": q}


def fit_verdict(parts: dict) -> dict:
    """Whether a fit is acceptable, from the sums of :func:`fit_parts` (of one solution, or added
    over the windows of a fixed-lag smooth): the chi-square per degree of freedom, per topic, the
    share of fixes refused and the segments that fail their test; with the warnings that say so."""
    by = parts["by"]
    total = parts["total"]
    out_by = {t: {"n": e["n"], "rows": e["rows"], "chi2_per_n": e["chi2"] / max(e["rows"], 1)} for t, e in by.items()}
    dof = max(parts["meas_rows"], 1)
    cpd = total / dof
    bad = [t for t, e in out_by.items() if e["rows"] and t not in ("drift_model", "initial_prior")
           and e["chi2_per_n"] > FIT_OK_TOPIC_CHI2]
    segs = parts["segments"]
    q = parts["probability"]
    n_fix, refused = parts["n_fix"], parts["refused"]
    most_refused = n_fix >= 2 and refused > 0.5 * n_fix
    ok = bool(cpd <= FIT_OK_COST_PER_DOF and not bad and not most_refused)
    warnings = []
    if most_refused:
        warnings.append(f"poor fit: {refused} of {n_fix} fixes refused; the INS output, its drift model or the "
                        f"fixes are wrong (a water current left out of the model, a wrong INS type, fixes from "
                        f"another datum?)")
    if not ok and not most_refused:
        worst = ", ".join(f"{t} {out_by[t]['chi2_per_n']:.1f}" for t in bad) or "none alone"
        warnings.append(f"poor fit: chi-square per degree of freedom {cpd:.2f} (limit {FIT_OK_COST_PER_DOF}); topics "
                        f"over {FIT_OK_TOPIC_CHI2} per row: {worst}. The estimates and their sigmas are not to be "
                        f"trusted: the drift model does not fit this log")
    failed = [s for s in segs if not s["ok"]]
    n_seg = parts.get("n_segments", len(segs))
    n_failed = parts.get("n_failed", len(failed))
    if n_failed:
        lst = "; ".join(f"{s['t0_s'] / 3600:.2f} h to {s['t1_s'] / 3600:.2f} h (chi2 {s['chi2']:.0f} on {s['dof']} "
                        f"rows, limit {s['limit']:.0f})" for s in failed[:10])
        warnings.append(f"{n_failed} of {n_seg} segments between fixes fail the chi-square test at "
                        f"{q:g}: {lst}{' ...' if n_failed > 10 else ''}. A reset missing from or mistimed in the "
                        f"log, or a drift law the model does not have, is the likely cause there")
    return {"fit": {"cost": total, "dof": dof, "cost_per_dof": cpd, "by_topic": out_by, "ok": ok,
                    "segments": {"n": n_seg, "failed": n_failed, "probability": q,
                                 "failed_list": failed[:50]}},
            "warnings": warnings}


def fit_status(pb: InsOutputProblem, x, used: NDArray) -> dict:
    """The chi-square of every kind (unweighted, the rejected fixes left out), per segment between
    used fixes, and whether the fit is acceptable (:func:`fit_parts`, :func:`fit_verdict`)."""
    return fit_verdict(fit_parts(pb, x, used))


def _unit_of(name: str) -> tuple[str, float]:
    """Output name and factor from the SI static-parameter name."""
    if name.endswith("_radps_per_mps2"):
        return name.replace("_radps_per_mps2", "_degph_per_g"), G0 / DEG_PER_H
    if name.endswith("_radps"):
        return name.replace("_radps", "_degph"), 1.0 / DEG_PER_H
    if name.endswith("_mps2"):
        return name.replace("_mps2", "_ug"), 1.0 / MICRO_G
    return name, 1.0


def _truth_parameters(pb: InsOutputProblem) -> dict:
    """The simulated values of the static parameters, in their SI names (simulated logs only)."""
    run = pb.log.metadata.get("ins_fg.run", {})
    if "truth_parameters_json" not in run:
        return {}
    tp = json.loads(run["truth_parameters_json"])
    out: dict[str, float] = {}
    lay = pb.lay
    g, a = tp.get("gyro", {}), tp.get("accel", {})
    names = lay.static_names
    if "gyro_const" in lay.static and "ConstantBias" in g:
        for n, v in zip(names[lay.static["gyro_const"]], g["ConstantBias"]["bias"]):
            out[n] = float(v)
    if "accel_bias" in lay.static and "ConstantBias" in a:
        for n, v in zip(names[lay.static["accel_bias"]], a["ConstantBias"]["bias"]):
            out[n] = float(v)
    if "gyro_harmonic" in lay.static and "Harmonic" in g:
        h = g["Harmonic"]
        for n, v in zip(names[lay.static["gyro_harmonic"]], dr.harmonic_theta(h["harmonic_amp"], h["harmonic_phase_rad"])):
            out[n] = float(v)
    if "mass_unbalance" in lay.static and "GSensitiveDrift" in g:
        gs = g["GSensitiveDrift"]
        mu = np.zeros(6)
        mu[0::2] = gs["mass_unbalance_input_radps_per_mps2"]
        mu[1::2] = gs["mass_unbalance_spin_radps_per_mps2"]
        for n, v in zip(names[lay.static["mass_unbalance"]], mu):
            out[n] = float(v)
    return out


def solve(pb: InsOutputProblem, cfg: Any, stats: dict) -> tuple[Any, sv.Marginals, NDArray]:
    """Gate the fixes, solve (least squares on the passed fixes, then every fix under the robust
    kernel), and the marginals. Returns the state, the marginals and which fixes were used."""
    t0 = time.perf_counter()
    gate = pb.gate_fixes()
    stats["gate_s"] = time.perf_counter() - t0
    x = pb.zero_state()
    pb.fix_active = gate.copy()
    stats["keep_conditionals"] = True
    x = sv.gauss_newton(pb, x, max_iterations=cfg.max_iterations, stats=stats)
    if cfg.robust != "none":
        pb.fix_active = np.ones(len(pb.fixes["node"]), bool)
        x = sv.gauss_newton(pb, x, robust=True, max_iterations=cfg.max_iterations, stats=stats)
    del stats["keep_conditionals"]
    t1 = time.perf_counter()
    # the last solve's conditionals (the weights and active fixes are still those it used): the
    # windowed elimination, so the whole Bayes net is never held, and not done twice
    cond = stats.pop("conditionals", None)
    marg = sv.chain_marginals(cond if cond is not None else sv.chain_eliminate(pb, x))
    stats["marginals_s"] = time.perf_counter() - t1
    # a fix is used when it passed the gate (least squares) or keeps a weight under the robust kernel
    if cfg.robust != "none" and len(pb.fixes["node"]):
        u = pb.norms("fix", x)
        lim = np.sqrt(chi2_ppf(cfg.reject_probability, pb.fixes["A"].shape[1]))
        used = u <= lim
    else:
        used = gate.copy()
    stats["gate_refused"] = ~gate
    return x, marg, used


def smooth_ins_output(log: VoyageLog, cfg: Any, opts: InsOutputOptions | None = None, wall0: float | None = None,
                      read_s: float = 0.0):
    """Smooth an INS-output log (see the module docstring).

    Parameters
    ----------
    log : VoyageLog, with ``/ins/nav`` and (usually) ``/fix``; ``/log``, ``/heading`` and
        ``/ins/reset`` are used when present.
    cfg : SmootherConfig, the shared settings (robust kernel, fixes_every_s, init sigmas,
        use_log, use_heading, max_iterations).
    opts : InsOutputOptions, the INS-output settings.

    This is the batch: ``cfg.method = "fixed-lag"`` is run by :func:`ins_fg.smooth` (through
    :func:`.ins_output_stream.smooth_ins_output_stream`); here it is solved as a batch, with a
    warning that says so.

    Returns
    -------
    Solution
        With ``ins_errors`` (the arrays of ``/solution/ins_errors``, :data:`ins_fg.solution_io.INS_ERRORS_FIELDS`)
        and ``fixes`` (``t_s``, ``used``) besides the usual fields.
    """
    wall0 = time.perf_counter() if wall0 is None else wall0
    opts = opts or InsOutputOptions()
    t_a = time.perf_counter()
    pb = InsOutputProblem(log, cfg, opts)
    stats = sv.new_stats()
    stats["read_s"] = read_s
    stats["build_problem_s"] = time.perf_counter() - t_a
    stats["transitions_s"] = pb.transition_s
    x, marg, used = solve(pb, cfg, stats)
    fit0 = fit_status(pb, x, used)
    adapted = None
    if pb.opts.adapt and misfit(fit0["fit"]) and len(pb.fixes["node"]) >= 3:
        ft = pb.fixes["t_s"]
        tau_h = max(2.0 * float(np.median(np.diff(ft))) / HOUR, 0.25)
        base = pb.opts.gyro_bias_sigma_degph
        for fac in (1.0, 3.0, 10.0):
            sig = max(pb.opts.gyro_markov_sigma_degph, fac * base)
            o2 = dataclasses_replace(pb.opts, gyro_markov_sigma_degph=sig, gyro_markov_tau_h=tau_h)
            pb2 = InsOutputProblem(log, cfg, o2)
            st2 = sv.new_stats()
            x2, m2, u2 = solve(pb2, cfg, st2)
            f2 = fit_status(pb2, x2, u2)
            pb, x, marg, used, adapted = pb2, x2, m2, u2, {"gyro_markov_sigma_degph": sig, "gyro_markov_tau_h": tau_h}
            for k in ("iterations", "build_s", "graph_s", "solve_s", "marginals_s"):
                stats[k] = stats.get(k, 0.0) + st2.get(k, 0.0)
            stats["converged"] = st2["converged"]
            if not misfit(f2["fit"]):
                break
    sol = make_solution(pb, x, marg, used, stats, wall0)
    if getattr(cfg, "method", "batch") == "fixed-lag":
        sol.summary["warnings"].insert(0, "method = 'fixed-lag' asked of smooth_ins_output, which solves the batch: "
                                       "ins_fg.smooth runs the fixed lag (ins_output_stream)")
    if adapted is not None:
        s = sol.summary
        s["fit_assumed_model"] = fit0["fit"]
        s["adapted_drift_model"] = adapted
        s["warnings"].insert(0, f"the assumed drift model does not fit this log (chi-square per dof "
                             f"{fit0['fit']['cost_per_dof']:.2f}, {fit0['fit']['segments']['failed']} of "
                             f"{fit0['fit']['segments']['n']} segments between fixes fail): solved again with an added "
                             f"gyro Markov drift of {adapted['gyro_markov_sigma_degph']:.3g} deg/h, "
                             f"{adapted['gyro_markov_tau_h']:.3g} h (summary.adapted_drift_model)")
    return sol


def misfit(fit: dict) -> bool:
    """Whether a fit calls for the drift model's adaptation: a poor fit, or more than 10 % of the
    segments between fixes failing their test."""
    seg = fit["segments"]
    return (not fit["ok"]) or (seg["n"] > 0 and seg["failed"] > 0.1 * seg["n"])


def make_solution(pb: InsOutputProblem, x, marg: sv.Marginals, used: NDArray, stats: dict, wall0: float):
    """The corrected trajectory (INS output minus the error), the INS errors and drifts with sigma,
    and the summary."""
    from .solution import Solution, euler_jacobian, finish_summary

    X, th = x
    lay = pb.lay
    N = pb.n_nodes
    nav = pb.nav
    s = pb.node_samp
    k = np.arange(N)
    C_ew, C_nw, _ = pb._node_frames(k)
    P = marg.nodes
    # position, velocity
    dr_w, dv_w = X[:, 0:3], X[:, 3:6]
    r_corr = nav["r"][s] - np.einsum("nij,nj->ni", C_ew, dr_w)
    # height: dr_z = -dh exactly; horizontal through ECEF
    lat_c, lon_c, h_c = frames.lla_from_ecef(r_corr)
    h_c = nav["h"][s] + dr_w[:, 2]
    r_corr = frames.ecef_from_lla(lat_c, lon_c, h_c)
    v_corr = nav["v_e"][s] - np.einsum("nij,nj->ni", C_ew, dv_w)
    # attitude: phi = psi + dtheta(dr), C_nb,true = exp(phi) C_nb,ins
    out = em.outputs(_inputs_at(pb, k), X[:, :em.N_STATES])
    phi = out["phi_ned_rad"]
    C_nb_corr = exp_so3(phi) @ C_nb_at(nav, s)
    C_eb = frames.C_en(lat_c, lon_c) @ C_nb_corr
    # sigmas: map the node covariance
    Hr = np.zeros((N, 3, lay.d))
    Hr[:, :, 0:3] = C_nw
    Hv = np.zeros((N, 3, lay.d))
    Hv[:, :, 3:6] = C_nw
    lat, h = nav["lat"][s], nav["h"][s]
    R_N, R_E = earth.radii_of_curvature(lat)
    Hphi = np.zeros((N, 3, lay.d))
    Hphi[:, :, 6:9] = C_nw
    # dtheta(dr) in NED: [dr_e / (R_E + h), -dr_n / (R_N + h), -dr_e tan(lat) / (R_E + h)]
    Hphi[:, 0, 0:3] += C_nw[:, 1, :] / (R_E + h)[:, None]
    Hphi[:, 1, 0:3] += -C_nw[:, 0, :] / (R_N + h)[:, None]
    Hphi[:, 2, 0:3] += -(np.tan(lat) / (R_E + h))[:, None] * C_nw[:, 1, :]

    def sig(H):
        return np.sqrt(np.maximum(np.einsum("nij,njk,nik->ni", H, P, H), 0.0))

    pos_sig, vel_sig = sig(Hr), sig(Hv)
    Je = euler_jacobian(C_nb_corr)
    rpy_sig = sig(Je @ Hphi) / DEG
    # drifts per node: the static part through E(t) (and Psi's frames), the dynamic states
    E = dr.static_transition(pb.model, pb.node_t - pb.t_origin_s)
    p0 = lay.p
    xi = np.einsum("nij,j->ni", E, th[:p0])
    Pxi = E @ marg.static[:p0, :p0] @ np.swapaxes(E, -1, -2)
    Cxxi = marg.cross[:, :, :p0] @ np.swapaxes(E, -1, -2)  # (N, d, p0)

    def total(dyn_key: str | None, stat_keys: list[str]):
        """Sum of a dynamic triad and static triads (harmonic: the cos component of each oscillator)."""
        Hx = np.zeros((3, lay.d))
        Hs = np.zeros((3, p0))
        if dyn_key and dyn_key in lay.dyn:
            Hx[:, lay.dyn[dyn_key]] = np.eye(3)
        for sk in stat_keys:
            if sk in lay.static:
                sl = lay.static[sk]
                if sk == "gyro_harmonic":
                    for a in range(3):
                        Hs[a, sl.start + 2 * a] = 1.0
                else:
                    Hs[:, sl] = np.eye(3)
        val = X @ Hx.T + xi @ Hs.T
        var = np.einsum("ij,njk,ik->ni", Hx, P, Hx) + np.einsum("ij,njk,ik->ni", Hs, Pxi, Hs) + \
            2.0 * np.einsum("ij,njk,ik->ni", Hx, Cxxi, Hs)
        return val, np.sqrt(np.maximum(var, 0.0))

    gyro = np.zeros((N, 3))
    gyro_var = np.zeros((N, 3))
    for dk, sks in (("gyro_markov", ["gyro_const", "gyro_harmonic"]), ("gyro_rw", [])):
        v, sg = total(dk, sks)
        gyro += v
        gyro_var += sg**2
    gyro_sig = np.sqrt(gyro_var)
    acc, acc_sig = total("accel_markov", ["accel_bias"])
    cur = cur_sig = None
    if "current" in lay.dyn:
        sl = lay.dyn["current"]
        cur = X[:, sl]
        cur_sig = np.sqrt(np.maximum(np.einsum("nii->ni", P[:, sl, sl]), 0.0))
    elif "current" in lay.static:
        sl = lay.static["current"]
        cur = np.repeat(th[sl][None], N, 0)
        cur_sig = np.repeat(np.sqrt(np.diag(marg.static)[sl])[None], N, 0)
    # summary
    truth = _truth_parameters(pb)
    params = {}
    sd = np.sqrt(np.maximum(np.diag(marg.static), 0.0))
    for j, name in enumerate(pb.static_names):
        oname, f = _unit_of(name)
        params[oname] = {"estimate": float(th[j] * f), "sigma": float(sd[j] * f),
                         "prior_sigma": float(pb.theta_prior_sigma[j] * f),
                         "truth": (float(truth[name] * f) if name in truth else None)}
    corr = marg.static / np.outer(np.maximum(sd, 1e-300), np.maximum(sd, 1e-300))
    strong = []
    for i in range(len(sd)):
        for j in range(i + 1, len(sd)):
            if abs(corr[i, j]) > 0.9:
                strong.append({"a": _unit_of(pb.static_names[i])[0], "b": _unit_of(pb.static_names[j])[0],
                               "correlation": float(corr[i, j])})
    fit = fit_status(pb, x, used)
    fx = pb.fixes
    rejected = list(pb.rejected)
    for j in np.nonzero(~used)[0] if len(fx["node"]) else []:
        rejected.append({"topic": "/fix", "t_s": float(fx["t_s"][j]), "reason": "outlier: its residual fails the "
                         f"chi-square test at {pb.cfg.reject_probability}"})
    warnings = list(pb.warnings) + list(stats["warnings"]) + fit["warnings"]
    if pb.clock:
        j = pb.static_names.index("fix_clock_offset_s")
        if abs(th[j]) > 3.0 * sd[j] and abs(th[j]) > 0.05:
            warnings.append(f"the fixes' clock is offset from the INS output's by {th[j]:+.3f} s (sigma {sd[j]:.3f} s): "
                            f"estimated and removed; check the logging clocks")
    for name, v in params.items():
        if v["prior_sigma"] > 0 and abs(v["estimate"]) > 3.0 * v["prior_sigma"]:
            warnings.append(f"{name} = {v['estimate']:.4g} lies {abs(v['estimate']) / v['prior_sigma']:.1f} prior "
                            f"sigmas from its prior mean 0: the assumed sensor grade does not fit this data")
    meas = {"/fix": {"used": int(used.sum()), "rejected": int(len(used) - used.sum()) +
                     len([r for r in pb.rejected if r["topic"] == "/fix"])}}
    if pb.logm:
        meas["/log"] = {"used": pb.logm["samples"], "rejected": 0, "nodes": int(len(pb.logm["node"])),
                        "kind": pb.logm["kind"]}
    if pb.headm:
        meas["/heading"] = {"used": pb.headm["samples"], "rejected": 0, "nodes": int(len(pb.headm["node"]))}
    summary = {
        "problem": "ins_output", "method": "batch", "ins_type": pb.opts.ins_type, "azimuth": pb.opts.azimuth,
        "nodes": N, "node_interval_s": pb.opts.node_interval_s, "substep_s": pb.opts.substep_s,
        "state_dim": lay.d, "static_dim": pb.p, "drift_model_source": pb.param_source,
        "drift_model": {k: v for k, v in asdict(pb.model).items()},
        "resets": {"n": int(len(pb.reset_t)), "source": pb.reset_source},
        "iterations": stats["iterations"], "converged": bool(stats["converged"]), "final_cost": stats["cost"],
        "fit": fit["fit"], "measurements": meas, "rejected": rejected, "parameters": params,
        "parameter_correlations": strong, "warnings": warnings,
        "time_s": {k: stats[k] for k in ("read_s", "build_problem_s", "transitions_s", "gate_s", "build_s", "graph_s",
                                          "solve_s", "line_search_s", "marginals_s") if k in stats},
    }
    ins_err = {"dr_ned_m": out["dr_ned_m"], "dr_sigma_ned_m": pos_sig, "dv_ned_mps": out["dv_ned_mps"],
               "dv_sigma_ned_mps": vel_sig, "phi_ned_arcsec": phi / ARCSEC, "phi_sigma_ned_arcsec": sig(Hphi) / ARCSEC,
               "heading_error_deg": out["heading_error_rad"] / DEG, "heading_error_sigma_deg": sig(Hphi)[:, 2] / DEG,
               "gyro_drift_degph": gyro / DEG_PER_H, "gyro_drift_sigma_degph": gyro_sig / DEG_PER_H,
               "accel_bias_ug": acc / MICRO_G, "accel_bias_sigma_ug": acc_sig / MICRO_G}
    sol = Solution(pb.node_t, r_corr, v_corr, C_eb, pos_sig, vel_sig, rpy_sig, gyro / DEG_PER_H, gyro_sig / DEG_PER_H,
                   acc / MICRO_G, acc_sig / MICRO_G, cur, cur_sig, None, None, summary, pb.log.start_ns)
    sol.ins_errors = ins_err  # written as /solution/ins_errors by Solution.to_mcap
    finish_summary(summary, wall0)
    sol.fixes = {"t_s": fx["t_s"], "used": used}
    return sol


def _inputs_at(pb: InsOutputProblem, k: NDArray) -> em.TrajectoryInputs:
    return em.take_inputs(pb.inp, np.searchsorted(pb.g_idx, pb.node_samp[k]))


__all__ = ["InsOutputOptions", "InsOutputProblem", "InsOutputError", "smooth_ins_output", "fit_status",
           "fit_parts", "fit_verdict", "misfit", "CarriedPrior", "WindowStart",
           "scenario_of", "nav_arrays", "window_mean", "C_nb_at", "C_eb_at",
           "log_ins_type", "NAV_TYPES"]
