"""Writing a smoothed solution to MCAP: ``/solution/nav``, ``/solution/imu_errors``, ``/solution/fix``.

* ``/solution/nav``: ``ins_fg.NavSolution`` (the fields of ``/truth/nav``) plus
  ``pos_sigma_ned_m`` [3] (m), ``vel_sigma_ned_mps`` [3] (m/s) and ``rpy_sigma_deg`` [3] (deg),
  the marginal 1-sigma at each node.
* ``/solution/imu_errors``: ``ins_fg.ImuErrors``: ``gyro_bias_degph`` [3],
  ``gyro_bias_sigma_degph`` [3], ``accel_bias_ug`` [3], ``accel_bias_sigma_ug`` [3], and when a
  log was used ``current_ned_mps`` [2], ``current_sigma_ned_mps`` [2], ``log_scale_ppm``,
  ``log_scale_sigma_ppm``.
* ``/solution/fix``: ``foxglove.LocationFix`` of the smoothed track with its ENU covariance, for
  Foxglove's map panel.
* ``/solution/ins_errors`` (INS-output solutions): ``ins_fg.InsErrors``, the INS's position,
  velocity and platform errors and its drifts with sigma (:data:`INS_ERRORS_FIELDS`).
* metadata ``ins_fg.solution``: ``summary_json`` (the summary as JSON) and, to be read without
  parsing it, ``converged`` ("true" or "false"), ``fit_ok`` ("true" or "false") and
  ``fit_status`` ("good", "poor" or "untested").
"""
from __future__ import annotations

import json

import numpy as np

from .io.mcap_log import LogWriter


def write_solution(sol, path) -> None:
    """Write a :class:`ins_fg.smoother.Solution` to ``path`` atomically (its summary's status is
    set by :meth:`~ins_fg.smoother.Solution.to_mcap`; one without it is written as not converged
    and a poor fit)."""
    t_ns = np.round(sol.t_s * 1e9).astype(np.int64)
    lat, lon, h, v_n, rpy = sol.geodetic()
    with LogWriter(path, sol.start_ns) as w:
        w.write_nav("/solution/nav", t_ns, lat, lon, h, v_n, rpy,
                    extra={"pos_sigma_ned_m": sol.pos_sigma_ned_m, "vel_sigma_ned_mps": sol.vel_sigma_ned_mps,
                           "rpy_sigma_deg": sol.rpy_sigma_deg})
        recs = []
        for i in range(len(t_ns)):
            r = {"t_s": float(sol.t_s[i]), "gyro_bias_degph": sol.gyro_bias_degph[i].tolist(),
                 "gyro_bias_sigma_degph": sol.gyro_bias_sigma_degph[i].tolist(),
                 "accel_bias_ug": sol.accel_bias_ug[i].tolist(), "accel_bias_sigma_ug": sol.accel_bias_sigma_ug[i].tolist()}
            if sol.current_ned_mps is not None:
                r.update({"current_ned_mps": sol.current_ned_mps[i].tolist(),
                          "current_sigma_ned_mps": sol.current_sigma_ned_mps[i].tolist()})
            if sol.log_scale_ppm is not None:  # an INS-output solution may estimate a current without it
                r.update({"log_scale_ppm": float(sol.log_scale_ppm[i]), "log_scale_sigma_ppm": float(sol.log_scale_sigma_ppm[i])})
            recs.append(r)
        w.write_json("/solution/imu_errors", "ins_fg.ImuErrors", t_ns, recs)
        s = sol.pos_sigma_ned_m
        cov = np.zeros((len(t_ns), 3, 3))
        cov[:, 0, 0], cov[:, 1, 1], cov[:, 2, 2] = s[:, 1] ** 2, s[:, 0] ** 2, s[:, 2] ** 2
        w.write_fixes("/solution/fix", t_ns, lat, lon, h, cov, "solution")
        if getattr(sol, "ins_errors", None) is not None:
            w.write_json("/solution/ins_errors", "ins_fg.InsErrors", t_ns, ins_error_records(sol))
        fit = sol.summary.get("fit") or {}
        ok = bool(fit.get("ok", False))
        w.add_metadata("ins_fg.solution", {"summary_json": json.dumps(sol.summary, default=_js),
                                           "converged": str(bool(sol.summary.get("converged", False))).lower(),
                                           "fit_ok": str(ok).lower(),
                                           "fit_status": str(fit.get("status", "good" if ok else "poor"))})


INS_ERRORS_FIELDS = ("dr_ned_m", "dr_sigma_ned_m", "dv_ned_mps", "dv_sigma_ned_mps", "phi_ned_arcsec",
                     "phi_sigma_ned_arcsec", "heading_error_deg", "heading_error_sigma_deg", "gyro_drift_degph",
                     "gyro_drift_sigma_degph", "accel_bias_ug", "accel_bias_sigma_ug")
"""Fields of ``/solution/ins_errors`` (``ins_fg.InsErrors``), besides ``t_s``."""


def ins_error_records(sol) -> list[dict]:
    """The ``/solution/ins_errors`` records of an INS-output solution (one per node)."""
    e = sol.ins_errors
    recs = []
    for i in range(len(sol.t_s)):
        r = {"t_s": float(sol.t_s[i])}
        for k in INS_ERRORS_FIELDS:
            v = e[k][i]
            r[k] = v.tolist() if np.ndim(v) else float(v)
        recs.append(r)
    return recs


def summary_json(summary: dict) -> str:
    """The summary as indented JSON (numpy values converted)."""
    return json.dumps(summary, indent=2, default=_js)


def _js(o):
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    return str(o)
