"""The smoothed voyage (:class:`Solution`) and its summary: fit status, parameter warnings,
runtime and memory.

:func:`make_solution` turns the raw-IMU problem's solution into a :class:`Solution`; it uses the
problem only through its attributes and methods (no import of :mod:`.raw_imu`, which imports
this module).
"""
from __future__ import annotations

import time
from dataclasses import asdict, dataclass

import numpy as np
from numpy.typing import NDArray

from .. import frames
from ..io.mcap_log import VoyageLog
from ..rotations import exp_so3
from ..units import DEG, DEG_PER_H, MICRO_G, PPM
from .chi_square import chi2_ppf


@dataclass
class Solution:
    """A smoothed voyage: node states, their marginal sigmas, the IMU errors, and a summary.

    Attributes
    ----------
    t_s : (n,) node times since the start of the log, s.
    r_e_m, v_e_mps : (n, 3) ECEF position (m) and velocity (m/s).
    C_eb : (n, 3, 3) body-to-ECEF attitude.
    pos_sigma_ned_m : (n, 3) marginal 1-sigma of position, NED, m.
    vel_sigma_ned_mps : (n, 3) marginal 1-sigma of velocity, NED, m/s.
    rpy_sigma_deg : (n, 3) marginal 1-sigma of roll, pitch, heading, deg.
    gyro_bias_degph, gyro_bias_sigma_degph : (n, 3) gyro bias and sigma, deg/h.
    accel_bias_ug, accel_bias_sigma_ug : (n, 3) accelerometer bias and sigma, micro-g.
    current_ned_mps, current_sigma_ned_mps : (n, 2) or None, water current N, E, m/s.
    log_scale_ppm, log_scale_sigma_ppm : (n,) or None, log scale-factor error, ppm.
    fixes : dict, the fixes the smoother saw, with ``used`` flags.
    summary : dict, see :func:`smooth`.
    start_ns : int, the log's start time (Unix ns).
    """

    t_s: NDArray
    r_e_m: NDArray
    v_e_mps: NDArray
    C_eb: NDArray
    pos_sigma_ned_m: NDArray
    vel_sigma_ned_mps: NDArray
    rpy_sigma_deg: NDArray
    gyro_bias_degph: NDArray
    gyro_bias_sigma_degph: NDArray
    accel_bias_ug: NDArray
    accel_bias_sigma_ug: NDArray
    current_ned_mps: NDArray | None
    current_sigma_ned_mps: NDArray | None
    log_scale_ppm: NDArray | None
    log_scale_sigma_ppm: NDArray | None
    summary: dict
    start_ns: int = 0

    def position_at(self, t_s: NDArray) -> NDArray:
        """ECEF position (m), (n, 3), at times ``t_s`` (s since the log's start) within the nodes:
        the cubic Hermite curve through the node positions with the node velocities as its
        slopes (exact for constant acceleration between nodes). Times outside are refused."""
        t_s = np.atleast_1d(np.asarray(t_s, float))
        if len(self.t_s) < 2:
            raise ValueError("Solution.position_at: the solution has fewer than two nodes")
        if t_s.size and (t_s.min() < self.t_s[0] - 1e-9 or t_s.max() > self.t_s[-1] + 1e-9):
            raise ValueError(f"Solution.position_at: times {t_s.min():.3f} to {t_s.max():.3f} s lie outside the "
                             f"nodes ({self.t_s[0]:.3f} to {self.t_s[-1]:.3f} s)")
        j = np.clip(np.searchsorted(self.t_s, t_s, side="right") - 1, 0, len(self.t_s) - 2)
        h = (self.t_s[j + 1] - self.t_s[j])[:, None]
        u = (t_s[:, None] - self.t_s[j][:, None]) / h
        h00, h10 = 2 * u**3 - 3 * u**2 + 1, u**3 - 2 * u**2 + u
        h01, h11 = -2 * u**3 + 3 * u**2, u**3 - u**2
        return (h00 * self.r_e_m[j] + h10 * h * self.v_e_mps[j] + h01 * self.r_e_m[j + 1]
                + h11 * h * self.v_e_mps[j + 1])

    def geodetic(self) -> tuple[NDArray, NDArray, NDArray, NDArray, NDArray]:
        """lat_deg, lon_deg, height_m, vel_ned_mps (n, 3), rpy_deg (n, 3), heading in [0, 360)."""
        lat, lon, h = frames.lla_from_ecef(self.r_e_m)
        C_en = frames.C_en(lat, lon)
        v_n = np.einsum("nji,nj->ni", C_en, self.v_e_mps)
        rpy = frames.rpy_from_C_nb(np.swapaxes(C_en, -1, -2) @ self.C_eb) / DEG
        rpy[:, 2] %= 360.0
        return lat / DEG, lon / DEG, h, v_n, rpy

    def to_mcap(self, path: str) -> None:
        """Write ``/solution/nav``, ``/solution/imu_errors``, ``/solution/fix`` (atomically), with
        the summary and its convergence and fit status (:func:`ensure_status`) as metadata."""
        from ..solution_io import write_solution

        ensure_status(self.summary)
        write_solution(self, path)


FIT_OK_COST_PER_DOF = 2.0
"""The fit is called poor when the chi-square per degree of freedom exceeds this..."""
FIT_OK_TOPIC_CHI2 = 4.0
"""... or any topic's mean squared whitened residual per scalar row exceeds this."""
TOPIC_OF = {"between": "imu_and_bias_model", "prior": "initial_prior", "height": "height", "fix": "/fix",
            "heading": "/heading", "log": "/log", "current_level": "current_level", "zupt": "zupt"}
"""The summary's topic of each block kind (a kind not listed is its own topic)."""


def fit_status(blocks: list, counts: dict | None = None, topic_of: dict | None = None) -> dict:
    """Goodness of fit at the solution, from the unweighted whitened residual blocks of every
    factor (the measurements listed as rejected weighted zero).

    Parameters
    ----------
    blocks : list of ``(kind, keys, A_list, b)`` (:mod:`.solver`), at the solution.
    counts : dict, ``{kind: (n, rows)}``: the measurement count and scalar row count of a kind
        whose live rows are not all of its block's (rejected measurements, unused vertical rows);
        other kinds count ``len(keys)`` measurements and ``b.size`` rows.
    topic_of : dict, ``{kind: topic}`` for the summary (default :data:`TOPIC_OF`).

    Returns ``{"fit": {...}, "final_error": float, "warnings": [...]}`` where ``fit`` has
    ``cost`` (the chi-square: sum of squared whitened residuals), ``dof`` (scalar measurement
    rows; the process-model and prior rows balance the unknowns), ``cost_per_dof``,
    ``by_topic`` ``{TOPIC: {"n", "rows", "chi2_per_n"}}`` (``chi2_per_n``: the mean squared
    whitened residual per scalar row; about 1 or less for a model that fits) and ``ok``.
    ``final_error`` is half the chi-square, GTSAM's ``error`` of the graph without robust kernels.
    """
    counts = counts or {}
    topic_of = TOPIC_OF if topic_of is None else topic_of
    by, total, rows_meas = {}, 0.0, 0
    for kind, keys, _, b in blocks:
        topic = topic_of.get(kind, kind)
        sq = b**2
        if kind in counts:
            n, n_rows = counts[kind]
        else:
            n = len(keys)
            n_rows = b.size
        c = float(np.sum(sq))
        total += c
        if kind not in ("between", "prior"):
            rows_meas += n_rows
        e = by.setdefault(topic, {"n": 0, "rows": 0, "chi2": 0.0})
        e["n"] += n
        e["rows"] += n_rows
        e["chi2"] += c
    out_by = {t: {"n": e["n"], "rows": e["rows"], "chi2_per_n": e["chi2"] / max(e["rows"], 1)} for t, e in by.items()}
    dof = max(rows_meas, 1)
    cpd = total / dof
    bad = [t for t, e in out_by.items() if e["rows"] and e["chi2_per_n"] > FIT_OK_TOPIC_CHI2]
    ok = bool(cpd <= FIT_OK_COST_PER_DOF and not bad)
    warnings = []
    if not ok:
        worst = ", ".join(f"{t} {out_by[t]['chi2_per_n']:.1f}" for t in bad) or "none alone"
        warnings.append(f"poor fit: chi-square per degree of freedom {cpd:.2f} (limit {FIT_OK_COST_PER_DOF}); "
                        f"topics over {FIT_OK_TOPIC_CHI2} per row: {worst}. The estimates and their sigmas are not "
                        f"to be trusted: the assumed IMU grade or noise model does not fit this data "
                        f"(see ins-fg allan, --imu-grade)")
    return {"fit": {"cost": total, "dof": dof, "cost_per_dof": cpd, "by_topic": out_by, "ok": ok},
            "final_error": 0.5 * total, "warnings": warnings}


def parameter_warnings(params: dict) -> list[str]:
    """A warning for every estimated parameter more than 3 sigma (of the prior) from its prior
    mean (zero)."""
    out = []
    for name, v in params.items():
        ps = v.get("prior_sigma")
        if ps and ps > 0 and abs(v["estimate"]) > 3.0 * ps:
            out.append(f"{name} = {v['estimate']:.4g} lies {abs(v['estimate']) / ps:.1f} prior sigmas from its prior "
                       f"mean 0: the assumed IMU grade does not fit this data")
    return out


def ensure_status(summary: dict) -> None:
    """Every solution states whether it converged and how it fits (in place):
    ``summary["converged"]`` (bool) and ``summary["fit"]`` with ``ok`` (bool) and ``status``:
    "good" (the fit test passed), "poor" (it failed), or "untested" (no measurement to test
    against, e.g. an ESG prediction without fixes). A path that evaluated neither is reported as
    not converged and a poor fit, with a warning."""
    warn = summary.setdefault("warnings", [])
    if not isinstance(summary.get("converged"), (bool, np.bool_)):
        summary["converged"] = False
        warn.append("the solver did not report convergence: treat the solution as not converged")
    summary["converged"] = bool(summary["converged"])
    fit = summary.get("fit")
    if not isinstance(fit, dict) or "ok" not in fit:
        summary["fit"] = fit = dict(fit or {}, ok=False)
        warn.append("the fit was not evaluated: treat it as poor")
    fit["ok"] = bool(fit["ok"])
    fit["status"] = "poor" if not fit["ok"] else "untested" if fit.get("dof", 1) == 0 else "good"


def finish_summary(summary: dict, wall0: float) -> None:
    """Runtime and peak memory into a summary, and its convergence and fit status
    (:func:`ensure_status`); every smoothing path calls it last."""
    ensure_status(summary)
    summary["runtime_s"] = time.perf_counter() - wall0
    try:
        import resource

        # the process's peak resident set (Linux reports KiB)
        summary["peak_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    except ImportError:  # pragma: no cover
        summary["peak_rss_mb"] = None


def euler_jacobian(C_nb: NDArray) -> NDArray:
    """d(roll, pitch, yaw) / d(phi_n), nav-frame small rotations, by central differences (n, 3, 3)."""
    h = 1e-6
    J = np.zeros((len(C_nb), 3, 3))
    for c in range(3):
        e = np.zeros(3)
        e[c] = h
        a = frames.rpy_from_C_nb(exp_so3(e) @ C_nb)
        b = frames.rpy_from_C_nb(exp_so3(-e) @ C_nb)
        d = (a - b + np.pi) % (2 * np.pi) - np.pi
        J[:, :, c] = d / (2 * h)
    return J


def make_solution(problem, x, cov: NDArray, log: VoyageLog, stats: dict, noise_src: str) -> Solution:
    """Assemble a :class:`Solution` of the raw-IMU problem (sigmas in NED and Euler angles, IMU
    errors, measurement bookkeeping, fit status, parameters against the log's truth, summary).

    Parameters
    ----------
    problem : :class:`ins_fg.smoothing.raw_imu.RawImuProblem` (used through its attributes ``p``,
        ``L``, ``weights``, ``cfg`` and its methods ``body_attitude``, ``measurement_norms`` and
        ``fit_status``).
    x : its state at the solution.
    cov : (n, D, D) marginal covariance of every node, natural units.
    log : VoyageLog, for the truth parameters and the start time.
    stats : dict, the solver's counters (:func:`ins_fg.smoothing.solver.new_stats`) plus
        ``fix_active``.
    noise_src : str, where the IMU noise came from.
    """
    import json


    p, L, wts, cfg = problem.p, problem.L, problem.weights, problem.cfg

    lat, lon, _ = frames.lla_from_ecef(x.r)
    C_en = frames.C_en(lat, lon)
    C_ne = np.swapaxes(C_en, -1, -2)
    P_r = C_ne @ cov[:, 3:6, 3:6] @ C_en
    P_v = C_ne @ cov[:, 6:9, 6:9] @ C_en
    C_eb = problem.body_attitude(x, np.arange(len(x.r)))
    C_nb = C_ne @ C_eb
    Jrpy = euler_jacobian(C_nb) @ C_nb
    if p.C_sb is not None:
        Jrpy = Jrpy @ np.swapaxes(p.C_sb, -1, -2)
    P_a = Jrpy @ cov[:, 0:3, 0:3] @ np.swapaxes(Jrpy, -1, -2)
    sd = lambda P: np.sqrt(np.maximum(np.diagonal(P, axis1=1, axis2=2), 0.0))
    Hb = L.H_b
    b6 = x.z @ Hb.T
    Pz = cov[:, L.za.start:L.zg.stop, L.za.start:L.zg.stop]
    Pb = Hb @ Pz @ Hb.T
    sb = sd(Pb)
    cur = cur_s = ks = kss = None
    if p.use_aux:
        c_n = np.einsum("nij,nj->ni", C_ne, x.aux[:, 0:3])
        cur = c_n[:, :2]
        Pc = C_ne @ cov[:, L.aux.start:L.aux.start + 3, L.aux.start:L.aux.start + 3] @ C_en
        cur_s = sd(Pc)[:, :2]
        ks = x.aux[:, 3] / PPM
        kss = np.sqrt(np.maximum(cov[:, L.aux.start + 3, L.aux.start + 3], 0)) / PPM

    # measurement bookkeeping and rejection by the final residuals
    fix_active = stats.get("fix_active", np.ones(len(p.fixes["node"]), bool))
    norms = {}
    for kind, n in (("fix", len(p.fixes["node"])), ("heading", len(wts.head)), ("log", len(wts.log))):
        if n:
            norms[kind] = problem.measurement_norms(x, kind, np.ones(n, bool))
    rejected = list(p.rejected)
    meas = {}
    rej_mask: dict[str, NDArray] = {}
    for kind, topic, tt in (("fix", "/fix", p.fixes.get("t_s", np.zeros(0))),
                            ("heading", "/heading", p.headm["t_s"] if p.headm else np.zeros(0)),
                            ("log", "/log", p.logm["t_s"] if p.logm else np.zeros(0))):
        u = norms.get(kind, np.zeros(0))
        dof = 2 + p.fixes["use_v"] if kind == "fix" else np.ones(len(u))
        thr = np.sqrt(chi2_ppf(cfg.reject_probability, dof)) if len(u) else np.zeros(0)
        rej = u > thr
        gate = np.zeros(len(u), bool)
        if kind == "fix" and len(u):
            gate = ~fix_active
            rej &= fix_active
            for i in np.nonzero(gate)[0]:
                rejected.append({"topic": topic, "t_s": float(tt[i]),
                                 "reason": f"forward-filter test: horizontal innovation chi2 "
                                           f"{p.fixes['gate_chi2_h'][i]:.1f} exceeds "
                                           f"{chi2_ppf(cfg.reject_probability, 2):.1f} (2 dof)"})
        rej_mask[kind] = rej | gate
        for i in np.nonzero(rej)[0]:
            rejected.append({"topic": topic, "t_s": float(tt[i]),
                             "reason": f"residual {u[i]:.1f} sigma exceeds {thr[i]:.1f} ({cfg.robust} kernel)"})
        pre_rej = sum(1 for r in p.rejected if r["topic"] == topic)
        if kind == "fix" or len(u):
            meas[topic] = {"used": int((~rej & ~gate).sum()), "rejected": int(rej.sum() + gate.sum() + pre_rej)}
    if len(p.fixes["node"]) and "vertical_refused" in p.fixes:
        vr = p.fixes["vertical_refused"] & fix_active
        meas["/fix"]["vertical_refused"] = int(vr.sum())
        for i in np.nonzero(vr)[0][:1000]:
            rejected.append({"topic": "/fix", "t_s": float(p.fixes["t_s"][i]), "vertical_only": True,
                             "reason": f"altitude refused (vertical innovation chi2 {p.fixes['gate_chi2_v'][i]:.1f}); "
                                       f"the horizontal position is used"})
    if p.heightm["topic"] == "/depth":
        meas["/depth"] = {"used": len(p.heightm["node"]), "rejected": 0}
    if p.fixes_thinned:
        meas["/fix"]["thinned"] = int(p.fixes_thinned)
    totals = p.imu_totals()
    meas["/imu"] = {"used": totals["n"], "rejected": 0, "gaps": len(p.gaps)}
    rejected.sort(key=lambda r: (r["t_s"], r["topic"]))
    fit = problem.fit_status(x, rej_mask)

    # parameters against truth
    truth = {}
    run = log.metadata.get("ins_fg.run", {})
    if "truth_parameters_json" in run:
        truth = json.loads(run["truth_parameters_json"])
    params = {}

    T_rec = float(np.sum(p.pre.dt_s))
    mean_input = {"accel": totals["dv_mps"] / T_rec, "gyro": totals["dtheta_rad"] / T_rec}
    sf_est = L.sf is not None

    def sf_truth(sensor: str, axis: int) -> float:
        terms = truth.get(sensor, {})
        return float(np.asarray(terms.get("ScaleFactor", {}).get("scale_factor", [0.0] * 3))[axis])

    def bias_truth(sensor: str, axis: int, scale: float):
        """The constant bias the smoother can see: the turn-on bias, plus (when scale factors are
        not estimated) scale factor times the mean input on that axis (for the vertical
        accelerometer, SF x g then looks exactly like a bias)."""
        if not truth:
            return None, None
        terms = truth.get(sensor, {})
        b = float(np.asarray(terms.get("ConstantBias", {}).get("bias", [0.0, 0.0, 0.0]))[axis])
        if sf_est:
            return b / scale, b / scale
        sf = terms.get("ScaleFactor", {})
        u = float(mean_input[sensor][axis])
        k = sf_truth(sensor, axis) + float(np.asarray(sf.get("scale_factor_asym", [0.0] * 3))[axis]) * np.sign(u)
        return (b + k * u) / scale, b / scale

    for sensor, sl, proc, scale, unit in (("accel", L.za, p.acc_proc, MICRO_G, "ug"),
                                          ("gyro", L.zg, p.gyr_proc, DEG_PER_H, "degph")):
        for ax, name in enumerate("xyz"):
            j = sl.start + ax  # the constant part (constant_markov) or the bias itself, at the first node
            eff, turn_on = bias_truth(sensor, ax, scale)
            params[f"{sensor}_bias_{name}_{unit}"] = {
                "estimate": float(x.z[0, j - 9] / scale), "sigma": float(np.sqrt(cov[0, j, j]) / scale),
                "prior_sigma": float(proc.prior_sigma()[ax] / scale), "truth": eff, "truth_turn_on": turn_on}
    if sf_est:
        for sensor, cols in (("gyro", L.sf_g_cols), ("accel", L.sf_a_cols)):
            for ax, name in enumerate("xyz"):
                c = cols.start + ax
                j = L.aux.start + c
                params[f"{sensor}_scale_factor_{name}_ppm"] = {
                    "estimate": float(x.aux[0, c] / PPM), "sigma": float(np.sqrt(cov[0, j, j]) / PPM),
                    "prior_sigma": float(L.aux_prior_sigma[c] / PPM),
                    "truth": sf_truth(sensor, ax) / PPM if truth else None}
    j = L.aux.start + L.hs
    if p.heightm["topic"] == "sea_level":
        params["sea_surface_height_m"] = {"estimate": float(np.mean(x.aux[:, L.hs])),
                                          "sigma": float(np.sqrt(cov[len(cov) // 2, j, j])),
                                          "prior_sigma": cfg.sea_surface_sigma_m,
                                          "truth": 0.0 if truth else None}
    if p.use_aux:
        sc_toml = {}
        if "scenario_toml" in run:
            import tomllib

            sc_toml = tomllib.loads(run["scenario_toml"]).get("log", {})
        k_est = float(np.mean(ks))
        params["log_scale_factor_ppm"] = {"estimate": k_est, "sigma": float(kss[len(kss) // 2]),
                                          "prior_sigma": cfg.log_scale_sigma_ppm,
                                          "truth": sc_toml.get("scale_factor_ppm") if sc_toml else None}
        cur_truth = sc_toml.get("current_ned_mps") if sc_toml and sc_toml.get("kind", "em") == "em" else None
        for a, nm in enumerate(("north", "east")):
            params[f"current_{nm}_mps"] = {"estimate": float(np.mean(cur[:, a])), "sigma": float(cur_s[len(cur_s) // 2, a]),
                                           "prior_sigma": cfg.current_sigma_mps,
                                           "truth": float(cur_truth[a]) if cur_truth else None}
    summary = {
        "method": cfg.method, "nodes": len(p.node_t), "node_interval_s": cfg.node_interval_s,
        "iterations": int(stats["iterations"]), "final_cost": float(stats["cost"]),
        "final_error": fit["final_error"], "converged": bool(stats.get("converged", False)), "fit": fit["fit"],
        "time_split_s": {k: float(stats.get(k, 0.0)) for k in ("read_s", "preintegrate_s", "initial_guess_s", "build_s",
                                                              "graph_s", "solve_s", "line_search_s", "marginals_s")},
        "solver": {k: int(stats.get(k, 0)) for k in ("qr_solves", "qr_marginals", "refinements")},
        "imu_noise_from": noise_src,
        "initial_state_from": p.x0["source"],
        "measurements": meas, "rejected": rejected,
        "imu_gaps": [{k: g[k] for k in ("t_s", "duration_s")} for g in p.gaps],
        "parameters": params, "warnings": p.warnings + stats["warnings"] + fit["warnings"] +
        parameter_warnings(params),
        "config": {k: v for k, v in asdict(cfg).items()},
    }
    return Solution(p.node_t.copy(), x.r, x.v, C_eb, sd(P_r), sd(P_v), sd(P_a) / DEG,
                    b6[:, 3:6] / DEG_PER_H, sb[:, 3:6] / DEG_PER_H, b6[:, 0:3] / MICRO_G, sb[:, 0:3] / MICRO_G,
                    cur, cur_s, ks, kss, summary, log.start_ns)

