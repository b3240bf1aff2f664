"""What one study run does, in a worker: simulate, smooth, and reduce to error series.

Every function here is a run function of :mod:`ins_fg.study.executor`: module level, one dict of
JSON values in, one dict of JSON values out.

The smoothing hook
------------------
:func:`smooth_run` is the single place where a study calls a smoother. It hands the voyage log to
:func:`ins_fg.smooth` and compares the solution with the log's own ``/truth/nav``. When the
smoother refuses the log because of its INS type or a rotating IMU (the raw-IMU smoother takes
only hull-fixed strapdown increments today), it returns ``{"available": False, "note": ...}`` with
the smoother's own reason, and the study marks the smoothed curve as unavailable. Once
``ins_fg.smooth`` accepts platform-INS or rotating-IMU logs, the refusal goes away and the same
studies show smoothed results with no change here.
"""
from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from .. import frames
from ..units import DEG

REFUSAL_KEYS = ("ins.type", "ins.rotation")
"""Scenario keys a smoother names when it refuses a log it cannot take (not an error of the study)."""


def log_topics() -> list[str]:
    """The topics a study keeps of a voyage log: what the smoother reads and the truth it is scored against."""
    from ..smoother import INPUT_TOPICS

    return [*INPUT_TOPICS, "/truth/nav"]


# ----------------------------------------------------------------------------- error series
def on_grid(t_s: NDArray, sample_s: float) -> NDArray:
    """Indices of the times that fall on the study grid (whole multiples of ``sample_s``, to 1 ms)."""
    t_ms = np.round(np.asarray(t_s) * 1e3).astype(np.int64)
    step = int(round(sample_s * 1e3))
    return np.flatnonzero(t_ms % step == 0)


def nav_errors(t_ns: NDArray, r_est_e_m: NDArray, r_true_e_m: NDArray, C_eb_est=None, C_eb_true=None,
               sample_s: float = 60.0) -> dict:
    """North, east, horizontal position error (m) and heading error (deg) on the study grid.

    Errors are computed minus true, resolved in the true NED frame.
    """
    t_s = np.asarray(t_ns) / 1e9
    i = on_grid(t_s, sample_s)
    ned = frames.error_ned_m(r_est_e_m[i], r_true_e_m[i])
    h, _ = frames.horizontal_error_m(r_est_e_m[i], r_true_e_m[i])
    out = {"t_s": t_s[i].tolist(), "n_m": ned[:, 0].tolist(), "e_m": ned[:, 1].tolist(), "h_m": h.tolist()}
    if C_eb_est is not None:
        out["heading_deg"] = heading_error_deg(r_true_e_m[i], C_eb_est[i], C_eb_true[i]).tolist()
    return out


def heading_error_deg(r_true_e_m: NDArray, C_eb_est: NDArray, C_eb_true: NDArray) -> NDArray:
    """Heading error (computed minus true) wrapped to [-180, 180), deg, both resolved at the true position."""
    lat, lon, _ = frames.lla_from_ecef(r_true_e_m)
    C_ne = np.swapaxes(frames.C_en(lat, lon), -1, -2)
    y_est = frames.rpy_from_C_nb(C_ne @ C_eb_est)[:, 2]
    y_true = frames.rpy_from_C_nb(C_ne @ C_eb_true)[:, 2]
    return ((y_est - y_true) / DEG + 180.0) % 360.0 - 180.0


def smooth_run(log, cfg=None) -> dict:
    """Smooth a voyage log and return the solution's errors against the log's ``/truth/nav``.

    Parameters
    ----------
    log : VoyageLog or path
        A simulated voyage log (it must hold ``/truth/nav``): in memory
        (``simulate(..., in_memory=...)``, :func:`log_topics`) or an MCAP file.
    cfg : SmootherConfig, optional

    Returns
    -------
    dict
        ``{"available": True, "t_s", "n_m", "e_m", "h_m", "heading_deg"`` (at the solution nodes
        that share a time with the truth), ``"sigma_n_m", "sigma_e_m"`` (the smoother's marginal
        1-sigma), ``"summary"`` (fit status, rejected-fix count, iterations, runtime)``}``; or
        ``{"available": False, "note": reason}`` when the smoother does not take this kind of log.
    """
    from .. import read_log, smooth
    from ..io.mcap_log import VoyageLog
    from ..smoother import SmootherError

    try:
        sol = smooth(log if isinstance(log, VoyageLog) else str(log), cfg)
    except SmootherError as e:
        msg = str(e)
        if any(k in msg for k in REFUSAL_KEYS):
            return {"available": False, "note": "smoothed: unavailable: " + msg.split(": ", 1)[-1]}
        raise
    if isinstance(log, VoyageLog):
        truth = log.nav["/truth/nav"]
    else:
        truth = read_log(log, topics=["/truth/nav"], with_imu=False).nav["/truth/nav"]
    t_sol = np.round(sol.t_s * 1e3).astype(np.int64)
    t_tru = np.round(truth.t_s * 1e3).astype(np.int64)
    _, i_s, i_t = np.intersect1d(t_sol, t_tru, return_indices=True)
    r_true = frames.ecef_from_lla(truth.lat_deg[i_t] * DEG, truth.lon_deg[i_t] * DEG, truth.height_m[i_t])
    ned = frames.error_ned_m(sol.r_e_m[i_s], r_true)
    h, _ = frames.horizontal_error_m(sol.r_e_m[i_s], r_true)
    lat, lon, _ = frames.lla_from_ecef(r_true)
    C_en = frames.C_en(lat, lon)
    y_est = frames.rpy_from_C_nb(np.swapaxes(C_en, -1, -2) @ sol.C_eb[i_s])[:, 2] / DEG
    dpsi = (y_est - truth.rpy_deg[i_t, 2] + 180.0) % 360.0 - 180.0
    s = sol.summary
    fit = s.get("fit") or {}
    return {"available": True, "t_s": (t_sol[i_s] / 1e3).tolist(), "n_m": ned[:, 0].tolist(), "e_m": ned[:, 1].tolist(),
            "h_m": h.tolist(), "heading_deg": dpsi.tolist(), "sigma_n_m": sol.pos_sigma_ned_m[i_s, 0].tolist(),
            "sigma_e_m": sol.pos_sigma_ned_m[i_s, 1].tolist(),
            "summary": {"fit_ok": fit.get("ok"), "cost_per_dof": fit.get("cost_per_dof"),
                        "rejected": len(s.get("rejected", [])), "iterations": s.get("iterations"),
                        "converged": s.get("converged"), "runtime_s": s.get("runtime_s")}}


def _regrid(res: dict, sample_s: float) -> dict:
    """The smoothed errors on the study grid: the whole multiples of ``sample_s`` inside the solution's
    span, linearly interpolated between the solution's nodes (errors change slowly over a node
    interval; the node times need not fall on the grid)."""
    if not res.get("available"):
        return res
    t = np.asarray(res["t_s"], float)
    if len(t) < 2:
        return {**res, **{k: [] for k in ("t_s", "n_m", "e_m", "h_m", "heading_deg", "sigma_n_m", "sigma_e_m")}}
    k0, k1 = int(np.ceil(t[0] / sample_s - 1e-9)), int(np.floor(t[-1] / sample_s + 1e-9))
    grid = np.arange(max(k0, 1), k1 + 1) * sample_s
    out = dict(res)
    for k in ("n_m", "e_m", "h_m", "heading_deg", "sigma_n_m", "sigma_e_m"):
        out[k] = np.interp(grid, t, np.asarray(res[k], float)).tolist()
    out["t_s"] = grid.tolist()
    return out


# ----------------------------------------------------------------------------- nonlinear runs
def _scenario(params: dict, **extra):
    from ..scenario import from_dict, with_overrides

    sc = from_dict(params["scenario"], name=params.get("name", "scenario"))
    over = {**params.get("overrides", {}), **extra}
    return with_overrides(sc, **over) if over else sc


def voyage_run(params: dict) -> dict:
    """One voyage of a study: the free-inertial INS, the INS reset at fixes, and the smoothed log.

    ``params``: ``scenario`` (a scenario dict, :meth:`Scenario.to_dict`), ``overrides`` (dotted
    keys), ``methods`` (any of ``"free"``, ``"reset"``, ``"smoothed"``), ``sample_s`` (study grid,
    s), ``smoother`` (``SmootherConfig`` fields). Returns ``{METHOD: errors}`` (see
    :func:`nav_errors`, :func:`smooth_run`) and ``fixes`` (the count). The smoothed log is kept
    in memory (:func:`log_topics`), never written.
    """
    from ..simulate import simulate

    sample_s = float(params.get("sample_s", 60.0))
    methods = params.get("methods", ["free", "reset", "smoothed"])
    out: dict = {}
    need_log = "smoothed" in methods
    if "free" in methods or need_log:
        sc = _scenario(params, **{"reset.at_fixes": False})
        res = simulate(sc, in_memory=log_topics() if need_log else False)
        out["fixes"] = int(len(res.fixes.t_ns))
        if "free" in methods:
            out["free"] = _ins_errors(res, sample_s)
        if need_log:
            out["smoothed"] = _regrid(smooth_run(res.log, _smoother_cfg(params)), sample_s)
    if "reset" in methods:
        out.update(_reset(_scenario(params, **{"reset.at_fixes": True}), sample_s))
    return out


def _ins_errors(res, sample_s: float) -> dict:
    return nav_errors(res.ins.t_ns, res.ins.r_e_m, res.truth.r_e_m, res.ins.C_eb, res.truth.C_eb, sample_s)


def _smoother_cfg(params: dict):
    """The ``SmootherConfig`` of a run. A ``node_interval_s`` applies to the INS-output problem too
    (``ins_output.node_interval_s``, unless that is given), as ``ins-fg smooth --node-interval`` does."""
    from ..smoother import SmootherConfig

    d = dict(params.get("smoother", {}))
    if "node_interval_s" in d:
        d["ins_output"] = {"node_interval_s": d["node_interval_s"], **d.get("ins_output", {})}
    return SmootherConfig(**d)


def _reset(sc, sample_s: float) -> dict:
    """The INS reset at the scenario's fixes: its errors and reset counts."""
    from ..simulate import simulate

    res = simulate(sc)
    return {"reset": _ins_errors(res, sample_s), "resets": int(res.summary.get("resets_applied", 0)),
            "resets_refused": int(res.summary.get("resets_refused_by_gate", 0))}


def log_with_fixes(log, sc, traj=None):
    """A free-inertial voyage log with its fixes and scenario record replaced by those of ``sc``.

    ``log`` is the in-memory log (:func:`log_topics`) of a free-inertial simulation of a scenario
    that differs from ``sc`` only in ``[fixes]``. The free-inertial INS does not use the fixes
    and no other random stream depends on them (:func:`ins_fg.simulate.fixes_of`), so the result
    is exactly the log ``simulate(sc, in_memory=log_topics())`` would give: the same ``/ins/nav``,
    ``/truth/nav``, ``/log``, ``/heading``, ``/depth`` and ``/imu``, the fixes ``simulate(sc)``
    draws, and ``sc``'s TOML in the ``ins_fg.run`` metadata.

    Parameters
    ----------
    log : VoyageLog
    sc : Scenario
        The scenario with the wanted ``[fixes]`` (and ``reset.at_fixes`` off).
    traj : Trajectory, optional
        ``ins_fg.simulate.truth_of(sc)``, when at hand.
    """
    from dataclasses import replace

    from ..io.mcap_log import MemoryLog
    from ..simulate import fixes_of

    if sc.reset.at_fixes:
        raise ValueError("log_with_fixes: the scenario resets at fixes, so its INS output depends on them")
    f = fixes_of(sc, traj)
    m = MemoryLog(log.start_ns, topics=["/fix"])
    if len(f.t_ns):
        m.write_fixes("/fix", f.t_ns, f.lat_rad / DEG, f.lon_rad / DEG, f.height_m, f.cov_enu_m2(), f.kind)
    m.close()
    fl = m.voyage_log()
    times = {k: v for k, v in log.log_time_ns.items() if k != "/fix"}
    if fl.fixes is not None:
        times["/fix"] = fl.log_time_ns["/fix"]
    meta = dict(log.metadata)
    if "ins_fg.run" in meta:
        meta["ins_fg.run"] = {**meta["ins_fg.run"], "scenario_toml": sc.to_toml()}
    return replace(log, fixes=fl.fixes, log_time_ns=times, metadata=meta)


def interval_label(interval_h: float) -> str:
    """The label of a fix interval in run results and study curves (``"4h"``)."""
    return f"{float(interval_h):g}h"


def reset_interval_run(params: dict) -> dict:
    """One seed of a reset-interval study, every fix interval: one free-inertial voyage, its log
    smoothed with each interval's fixes, and one reset voyage per interval.

    The free-inertial INS does not depend on the fixes, so one simulation (its log kept in
    memory) serves every interval: for each, :func:`log_with_fixes` gives exactly the log a
    simulation at that interval would have written (the fixes that seed draws at that interval),
    and :func:`smooth_run` smooths it. The INS reset at fixes does depend on them: one
    simulation per interval.

    ``params``: ``scenario``, ``name``, ``overrides`` (with ``scenario.seed``), ``intervals_h``
    (list, h), ``methods`` (any of ``"free"``, ``"reset"``, ``"smoothed"``), ``sample_s``,
    ``smoother``. Returns ``{"free": errors, "intervals": {LABEL: {"fixes", "reset", "resets",
    "resets_refused", "smoothed"}}}`` with LABEL from :func:`interval_label`.
    """
    from ..simulate import simulate, truth_of

    sample_s = float(params.get("sample_s", 60.0))
    methods = params.get("methods", ["free", "reset", "smoothed"])
    intervals = [float(x) for x in params["intervals_h"]]
    cases = {ih: _scenario(params, **{"fixes.enabled": True, "fixes.interval_h": ih, "reset.at_fixes": False})
             for ih in intervals}
    out: dict = {"intervals": {interval_label(ih): {} for ih in intervals}}
    smoothed = "smoothed" in methods
    if "free" in methods or smoothed:
        res = simulate(cases[intervals[0]], in_memory=log_topics() if smoothed else False)
        if "free" in methods:
            out["free"] = _ins_errors(res, sample_s)
        if smoothed:
            cfg = _smoother_cfg(params)
            traj = truth_of(cases[intervals[0]])
            for ih, sc in cases.items():
                log = res.log if ih == intervals[0] else log_with_fixes(res.log, sc, traj)
                r = out["intervals"][interval_label(ih)]
                r["fixes"] = 0 if log.fixes is None else int(len(log.fixes["t_s"]))
                r["smoothed"] = _regrid(smooth_run(log, cfg), sample_s)
            del res
    if "reset" in methods:
        from ..scenario import with_overrides

        for ih, sc in cases.items():
            out["intervals"][interval_label(ih)].update(_reset(with_overrides(sc, **{"reset.at_fixes": True}), sample_s))
    return out


def source_run(params: dict) -> dict:
    """One free-inertial voyage of the nonlinear simulator with one error source alone (error budget)."""
    from ..simulate import simulate

    sc = _scenario(params)
    res = simulate(sc)
    return {"free": nav_errors(res.ins.t_ns, res.ins.r_e_m, res.truth.r_e_m, sample_s=float(params.get("sample_s", 60.0)))}


def linear_mc_run(params: dict) -> dict:
    """A batch of Monte Carlo runs of the linear error model for one source (error budget)."""
    from .covariance import linear_monte_carlo, model_inputs, source_from_dict

    inp, _ = model_inputs(params["scenario"], params["t_s"], params.get("name", "scenario"))
    src = source_from_dict(params["source"])
    rng = np.random.default_rng(int(params["seed"]))
    x = linear_monte_carlo(inp, src, int(params["runs"]), rng)
    return {"sum_sq_n_m2": np.sum(x[:, :, 0] ** 2, axis=0).tolist(), "sum_sq_e_m2": np.sum(x[:, :, 1] ** 2, axis=0).tolist(),
            "runs": int(params["runs"])}
