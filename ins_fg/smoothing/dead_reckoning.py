"""Dead reckoning from a heading reference and a speed log, and a voyage log whose ``/ins/nav`` is
that dead reckoning.

A ship without an INS of its own, or whose INS output is itself locked to the GNSS (a GNSS
attitude system such as the Kongsberg Seapath 200, whose position *is* its GNSS position), still
has a navigation output that drifts between fixes: the dead reckoning of its gyrocompass and its
speed log. :func:`dead_reckoning_nav_log` writes that output as ``/ins/nav`` so that the
INS-output smoother (:mod:`ins_fg.smoothing.ins_output`) can correct it with sparse fixes, and
:func:`dead_reckoning_between_fixes` is the plain baseline: the dead reckoning restarted at every
fix, with no estimate of the current, the log's scale or the heading error.

The track is integrated on the ellipsoid with the meridian and prime-vertical radii at the
running latitude (:func:`ins_fg.earth.radii_of_curvature`), at zero height. The speed log is
taken as the speed along the heading: the forward speed of ``/log`` (a transverse speed, where a
Doppler log gives one, is not used); an EM log or a water-track ADCP gives speed through the
water, so the current is an error of the dead reckoning, not of the log.
"""
from __future__ import annotations

import time
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from .. import earth, frames
from ..errors import InsFgError
from ..io.mcap_log import LogWriter, VoyageLog, read_log
from ..io.records import column
from ..units import DEG


class DeadReckoningError(InsFgError):
    """A log that cannot be dead-reckoned (no heading, no log, no overlap)."""


def _aid_series(log: VoyageLog) -> tuple[NDArray, NDArray, NDArray, NDArray]:
    """Heading times (s) and unwrapped headings (rad), log times (s) and forward speeds (m/s)."""
    hd = log.json_topics.get("/heading")
    lg = log.json_topics.get("/log")
    if not hd:
        raise DeadReckoningError(f"{log.path}: no /heading topic: dead reckoning needs a heading reference")
    if not lg:
        raise DeadReckoningError(f"{log.path}: no /log topic: dead reckoning needs a speed log")
    ht = column(hd, "t_s", dtype=float)
    h = column(hd, "heading_deg", dtype=float) * DEG
    lt = column(lg, "t_s", dtype=float)
    u = column(lg, "vel_fwd_mps", None, float)  # missing or null: NaN
    okh, okl = np.isfinite(ht) & np.isfinite(h), np.isfinite(lt) & np.isfinite(u)
    ht, h, lt, u = ht[okh], h[okh], lt[okl], u[okl]
    oh, ol = np.argsort(ht, kind="stable"), np.argsort(lt, kind="stable")
    if len(ht) < 2 or len(lt) < 2:
        raise DeadReckoningError(f"{log.path}: fewer than two finite /heading or /log records")
    return ht[oh], np.unwrap(h[oh]), lt[ol], u[ol]


def aid_span(log: VoyageLog) -> tuple[float, float]:
    """The time span (s) covered by both ``/heading`` and ``/log``."""
    ht, _, lt, _ = _aid_series(log)
    a, b = max(ht[0], lt[0]), min(ht[-1], lt[-1])
    if b <= a:
        raise DeadReckoningError(f"{log.path}: /heading ({ht[0]:.1f} to {ht[-1]:.1f} s) and /log ({lt[0]:.1f} to "
                                 f"{lt[-1]:.1f} s) do not overlap")
    return float(a), float(b)


def dr_velocity(log: VoyageLog, t_s: NDArray) -> tuple[NDArray, NDArray]:
    """Dead-reckoning velocity at ``t_s`` (s): NED (n, 3), m/s (vertical zero), and heading (n,), rad.

    Heading and speed are interpolated linearly (the heading unwrapped) from ``/heading`` and
    ``/log``; times outside their common span are refused."""
    ht, h, lt, u = _aid_series(log)
    t_s = np.asarray(t_s, float)
    a, b = max(ht[0], lt[0]), min(ht[-1], lt[-1])
    if len(t_s) and (t_s.min() < a - 1e-9 or t_s.max() > b + 1e-9):
        raise DeadReckoningError(f"{log.path}: dead reckoning asked for {t_s.min():.1f} to {t_s.max():.1f} s, outside "
                                 f"the span of both /heading and /log ({a:.1f} to {b:.1f} s)")
    psi = np.interp(t_s, ht, h)
    spd = np.interp(t_s, lt, u)
    v = np.stack([spd * np.cos(psi), spd * np.sin(psi), np.zeros_like(spd)], 1)
    return v, psi


def _integrate(t_s: NDArray, v_ned: NDArray, lat0_rad: float, lon0_rad: float) -> tuple[NDArray, NDArray]:
    """Latitude and longitude (rad) of the track from (lat0, lon0) at ``t_s[0]`` along ``v_ned``
    (trapezoids; radii at the running latitude, zero height)."""
    dt = np.diff(t_s)
    dn = 0.5 * (v_ned[1:, 0] + v_ned[:-1, 0]) * dt
    de = 0.5 * (v_ned[1:, 1] + v_ned[:-1, 1]) * dt
    lat = lat0_rad + np.r_[0.0, np.cumsum(dn)] / earth.radii_of_curvature(lat0_rad)[0]
    for _ in range(2):          # radii at the running latitude (a second pass changes nothing measurable)
        lat_mid = 0.5 * (lat[1:] + lat[:-1])
        R_N, R_E = earth.radii_of_curvature(lat_mid)
        lat = lat0_rad + np.r_[0.0, np.cumsum(dn / R_N)]
    lon = lon0_rad + np.r_[0.0, np.cumsum(de / (R_E * np.cos(lat_mid)))]
    return lat, lon


def dead_reckoning_track(log: VoyageLog, t_s: NDArray, lat0_deg: float, lon0_deg: float
                         ) -> tuple[NDArray, NDArray, NDArray, NDArray]:
    """Dead reckoning from (lat0, lon0) at ``t_s[0]``, evaluated at the increasing times ``t_s`` (s).

    Returns
    -------
    lat_deg, lon_deg : (n,) the track, deg.
    vel_ned_mps : (n, 3) the dead-reckoning velocity, NED, m/s.
    heading_rad : (n,) the heading used, rad (unwrapped).
    """
    t_s = np.asarray(t_s, float)
    if len(t_s) < 1 or np.any(np.diff(t_s) <= 0):
        raise DeadReckoningError("dead_reckoning_track: times must be given and increase")
    v, psi = dr_velocity(log, t_s)
    lat, lon = _integrate(t_s, v, lat0_deg * DEG, lon0_deg * DEG)
    return lat / DEG, lon / DEG, v, psi


def dead_reckoning_between_fixes(log: VoyageLog, t_eval_s: NDArray, fix_t_s: NDArray, fix_lat_deg: NDArray,
                                 fix_lon_deg: NDArray, step_s: float = 1.0) -> tuple[NDArray, NDArray]:
    """Plain dead reckoning restarted at every fix: the position at each ``t_eval_s`` is the latest
    fix at or before it, moved along the heading and log speed (no current, no scale, no heading
    error estimated).

    Parameters
    ----------
    t_eval_s : (m,) times to evaluate, s; each must lie at or after the first fix.
    fix_t_s, fix_lat_deg, fix_lon_deg : (k,) the fixes (increasing times, s; deg).
    step_s : integration step, s.

    Returns
    -------
    lat_deg, lon_deg : (m,) the dead-reckoned positions, deg.
    """
    t_eval_s, fix_t_s = np.asarray(t_eval_s, float), np.asarray(fix_t_s, float)
    if len(fix_t_s) == 0 or np.any(np.diff(fix_t_s) <= 0):
        raise DeadReckoningError("dead_reckoning_between_fixes: fixes must be given with increasing times")
    if len(t_eval_s) and t_eval_s.min() < fix_t_s[0]:
        raise DeadReckoningError("dead_reckoning_between_fixes: a time before the first fix")
    j = np.searchsorted(fix_t_s, t_eval_s, side="right") - 1
    lat = np.empty(len(t_eval_s))
    lon = np.empty(len(t_eval_s))
    for k in np.unique(j):
        sel = np.nonzero(j == k)[0]
        tt = np.unique(np.r_[np.arange(fix_t_s[k], t_eval_s[sel].max(), step_s), t_eval_s[sel], fix_t_s[k]])
        la, lo, _, _ = dead_reckoning_track(log, tt, fix_lat_deg[k], fix_lon_deg[k])
        lat[sel] = np.interp(t_eval_s[sel], tt, la)
        lon[sel] = np.interp(t_eval_s[sel], tt, lo)
    return lat, lon


def dead_reckoning_nav_log(log: VoyageLog, out_path: str | Path, t0_s: float, t1_s: float, lat0_deg: float,
                           lon0_deg: float, fixes: dict | None = None, rate_hz: float = 1.0) -> Path:
    """Write a voyage log whose ``/ins/nav`` is the dead reckoning of ``log``'s ``/heading`` and
    ``/log`` from (lat0, lon0) at ``t0_s`` to ``t1_s`` (s, on ``log``'s time base), at ``rate_hz``,
    with roll and pitch zero and the heading as yaw; the ``/fix`` given (``fixes``: a dict like
    :attr:`VoyageLog.fixes`, default ``log.fixes``) and ``log``'s ``/heading`` and ``/log`` are
    copied. The output keeps ``log``'s ``start_ns``. Written atomically."""
    if not t1_s > t0_s:
        raise DeadReckoningError(f"dead_reckoning_nav_log: empty span {t0_s} to {t1_s} s")
    t = np.arange(t0_s, t1_s + 1e-9, 1.0 / rate_hz)
    lat, lon, v, psi = dead_reckoning_track(log, t, lat0_deg, lon0_deg)
    rpy = np.stack([np.zeros_like(psi), np.zeros_like(psi), (psi / DEG + 180.0) % 360.0 - 180.0], 1)
    fx = log.fixes if fixes is None else fixes
    out_path = Path(out_path)
    with LogWriter(out_path, log.start_ns) as w:
        w.add_metadata("ins_fg.log", {"start_ns": str(log.start_ns), "source": "dead-reckoning",
                                      "dead_reckoning": "/ins/nav = /heading + /log integrated from "
                                                        f"({lat0_deg:.7f}, {lon0_deg:.7f}) at t = {t0_s:.3f} s"})
        w.write_nav("/ins/nav", np.round(t * 1e9).astype(np.int64), lat, lon, np.zeros_like(lat), v, rpy)
        if fx is not None and len(fx["t_s"]):
            w.write_fixes("/fix", np.round(np.asarray(fx["t_s"]) * 1e9).astype(np.int64), fx["lat_deg"], fx["lon_deg"],
                          fx["height_m"], fx["cov_enu_m2"], "gnss")
        for topic, schema in (("/heading", "ins_fg.Heading"), ("/log", "ins_fg.LogSpeed")):
            recs = log.json_topics.get(topic) or []
            if recs:
                w.write_json(topic, schema, np.round(column(recs, "t_s") * 1e9).astype(np.int64), recs)
    return out_path


def split_fixes(fix_t_s: NDArray, keep_every_s: float = 120.0, t0_s: float = -np.inf, t1_s: float = np.inf
                ) -> tuple[NDArray, NDArray]:
    """The hold-out split of a fix record: every other fix (in time order) within ``[t0_s, t1_s]``
    is held out; of the others, one every ``keep_every_s`` (the first, then the first at least
    ``keep_every_s`` after the last kept) is kept. The rest are unused.

    Returns
    -------
    kept, held : int arrays, indices into ``fix_t_s``.
    """
    t = np.asarray(fix_t_s, float)
    if not keep_every_s > 0:
        raise DeadReckoningError(f"split_fixes: keep_every_s = {keep_every_s!r}: expected a positive number")
    order = np.argsort(t, kind="stable")
    inside = order[(t[order] >= t0_s) & (t[order] <= t1_s)]
    held = inside[1::2]
    kept, last = [], -np.inf
    for i in inside[0::2]:
        if t[i] >= last + keep_every_s - 1e-6:
            kept.append(i)
            last = t[i]
    return np.array(kept, int), held


def corrected_output_at(sol, nav, t_s: NDArray) -> tuple[NDArray, NDArray]:
    """Latitude and longitude (deg) of an INS-output solution at any times within its nodes: the
    output (``nav``, the ``/ins/nav`` :class:`~ins_fg.io.mcap_log.NavSeries`) interpolated to
    ``t_s``, minus the estimated position error (``sol.ins_errors["dr_ned_m"]``, NED) interpolated
    linearly between the nodes."""
    t_s = np.asarray(t_s, float)
    if len(t_s) and (t_s.min() < sol.t_s[0] - 1e-9 or t_s.max() > sol.t_s[-1] + 1e-9):
        raise DeadReckoningError(f"corrected_output_at: times {t_s.min():.1f} to {t_s.max():.1f} s outside the "
                                 f"solution's nodes ({sol.t_s[0]:.1f} to {sol.t_s[-1]:.1f} s)")
    lat = np.interp(t_s, nav.t_s, nav.lat_deg) * DEG
    lon = np.interp(t_s, nav.t_s, nav.lon_deg) * DEG
    d = sol.ins_errors["dr_ned_m"]
    dn, de = np.interp(t_s, sol.t_s, d[:, 0]), np.interp(t_s, sol.t_s, d[:, 1])
    R_N, R_E = earth.radii_of_curvature(lat)
    return (lat - dn / R_N) / DEG, (lon - de / (R_E * np.cos(lat))) / DEG


def horizontal_rms_m(lat_deg, lon_deg, ref_lat_deg, ref_lon_deg) -> tuple[float, float, NDArray]:
    """Horizontal distances (m) of positions from reference positions (deg, same length): their
    RMS, their maximum and the distances."""
    e, _ = frames.horizontal_error_m(frames.ecef_from_lla(lat_deg * DEG, lon_deg * DEG, 0.0 * lat_deg),
                                     frames.ecef_from_lla(ref_lat_deg * DEG, ref_lon_deg * DEG, 0.0 * lat_deg))
    return float(np.sqrt(np.mean(e**2))), float(np.max(e)), e


def holdout_smoothing(aid_log: VoyageLog, work_dir: str | Path, cfg=None, opts=None, keep_every_s: float = 120.0
                      ) -> dict:
    """The hold-out test of a real log without an independent INS: smooth the dead reckoning of
    ``/heading`` and ``/log`` with a thinned half of the ``/fix`` record, and score it, and the
    plain dead reckoning restarted at the same fixes, on the other half.

    Steps: :func:`split_fixes` over the span of both aids; :func:`dead_reckoning_nav_log` from the
    first kept fix to the end of that span, with the kept fixes; the INS-output smoother on it
    (``cfg``: :class:`ins_fg.smoother.SmootherConfig`, default; ``opts``:
    :class:`~ins_fg.smoothing.ins_output.InsOutputOptions`, default ``ins_type = "strapdown"``);
    the solution at every held-out fix in the smoothed span (:func:`corrected_output_at`); and
    :func:`dead_reckoning_between_fixes` at the same times.

    Returns
    -------
    dict: ``span_s`` (t0, t1), ``n_fixes`` (in the span), ``n_kept``, ``n_held`` (scored),
    ``smoothed_rms_m``, ``smoothed_max_m``, ``dr_rms_m``, ``dr_max_m``, ``dr_from_start_rms_m``
    (the dead reckoning from the first fix alone), ``smooth_runtime_s``, ``solution``,
    ``summary`` (the smoother's), and the per-fix errors ``smoothed_err_m``, ``dr_err_m`` with
    ``held_t_s``.
    """
    from .config import SmootherConfig
    from .ins_output import InsOutputOptions, smooth_ins_output

    fx = aid_log.fixes
    if fx is None or len(fx["t_s"]) < 4:
        raise DeadReckoningError(f"{aid_log.path}: fewer than four fixes: nothing to hold out")
    a, b = aid_span(aid_log)
    kept, held = split_fixes(fx["t_s"], keep_every_s, a, b)
    if len(kept) < 2:
        raise DeadReckoningError(f"{aid_log.path}: fewer than two fixes kept in {a:.0f} to {b:.0f} s")
    K = {k: np.asarray(v)[kept] for k, v in fx.items()}
    t0 = float(K["t_s"][0])
    work = Path(work_dir)
    work.mkdir(parents=True, exist_ok=True)
    dr_log_path = dead_reckoning_nav_log(aid_log, work / "dead_reckoning.mcap", t0, b, float(K["lat_deg"][0]),
                                         float(K["lon_deg"][0]), fixes=K)
    dl = read_log(dr_log_path)
    cfg = cfg or SmootherConfig()
    opts = opts or InsOutputOptions(ins_type="strapdown")
    w0 = time.perf_counter()
    sol = smooth_ins_output(dl, cfg, opts)
    runtime = time.perf_counter() - w0
    ht = np.asarray(fx["t_s"], float)[held]
    m = (ht >= sol.t_s[0]) & (ht <= sol.t_s[-1])
    ht = ht[m]
    hlat, hlon = np.asarray(fx["lat_deg"])[held][m], np.asarray(fx["lon_deg"])[held][m]
    nav = dl.nav["/ins/nav"]
    s_rms, s_max, s_err = horizontal_rms_m(*corrected_output_at(sol, nav, ht), hlat, hlon)
    dr_lat, dr_lon = dead_reckoning_between_fixes(aid_log, ht, K["t_s"], K["lat_deg"], K["lon_deg"])
    d_rms, d_max, d_err = horizontal_rms_m(dr_lat, dr_lon, hlat, hlon)
    r0, _, _ = horizontal_rms_m(np.interp(ht, nav.t_s, nav.lat_deg), np.interp(ht, nav.t_s, nav.lon_deg), hlat,
                                hlon)
    n_in = int(np.sum((fx["t_s"] >= a) & (fx["t_s"] <= b)))
    return {"span_s": (a, b), "n_fixes": n_in, "n_kept": int(len(kept)), "n_held": int(len(ht)),
            "smoothed_rms_m": s_rms, "smoothed_max_m": s_max, "dr_rms_m": d_rms, "dr_max_m": d_max,
            "dr_from_start_rms_m": r0, "smooth_runtime_s": runtime, "solution": sol, "summary": sol.summary,
            "held_t_s": ht, "smoothed_err_m": s_err, "dr_err_m": d_err}


__all__ = ["DeadReckoningError", "aid_span", "dr_velocity", "dead_reckoning_track", "dead_reckoning_between_fixes",
           "dead_reckoning_nav_log", "split_fixes", "corrected_output_at", "horizontal_rms_m",
           "holdout_smoothing"]
