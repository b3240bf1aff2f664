"""Aiding measurements attached to the nodes of a smoothing problem: fixes, log speed, heading and
depth (or sea level).

These functions know the log's topics and the node times, not the problem's state: every
smoothing problem (raw IMU, INS output) calls them to validate its aiding samples and to place
each at its nearest node. They import neither the solver nor any problem.
"""
from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

from .. import frames
from ..io.records import column
from ..units import DEG
from .config import SmootherConfig


def nearest(t_meas_s: NDArray, node_t_s: NDArray, tol_s: float) -> tuple[NDArray, NDArray]:
    """For each node, the index of the nearest measurement within ``tol_s`` (and a mask)."""
    if len(t_meas_s) == 0:
        return np.zeros(len(node_t_s), int), np.zeros(len(node_t_s), bool)
    j = np.clip(np.searchsorted(t_meas_s, node_t_s), 1, len(t_meas_s) - 1) if len(t_meas_s) > 1 else np.zeros(len(node_t_s), int)
    if len(t_meas_s) > 1:
        left = np.abs(t_meas_s[j - 1] - node_t_s) <= np.abs(t_meas_s[j] - node_t_s)
        j = np.where(left, j - 1, j)
    ok = np.abs(t_meas_s[j] - node_t_s) <= tol_s
    return j, ok


def samples_before_ns(t_ns: NDArray, t_s: NDArray) -> NDArray:
    """How many of the sample end times ``t_ns`` (ns, increasing) lie before each time ``t_s``
    (s): ``np.searchsorted(t_ns / 1e9, t_s)``, without the record-long float copy (an integer
    time lies before ``t`` exactly when it lies before ``ceil(t * 1e9)``)."""
    return np.searchsorted(t_ns, np.ceil(np.asarray(t_s, float) * 1e9).astype(np.int64), side="left")


def is_gap_sample(gap_at: NDArray, samp: NDArray) -> NDArray:
    """Which of the sample indices ``samp`` bridge an IMU gap (``gap_at``: those samples, sorted)."""
    pos = np.searchsorted(gap_at, samp)
    return (pos < len(gap_at)) & (gap_at[np.minimum(pos, max(len(gap_at) - 1, 0))] == samp) if len(gap_at) else \
        np.zeros(len(samp), bool)


def attach_aids(t_meas_s: NDArray, node_t_s: NDArray, t_ns: NDArray, cfg: SmootherConfig, track,
                 dt_nom: float, gap_at: NDArray, node_n: NDArray) -> dict | None:
    """Attach aiding samples (times ``t_meas_s``, s) to their nearest nodes.

    Returns a dict with ``node``, ``t_s``, ``sample`` (the IMU sample that ends nearest to the
    measurement), ``dC`` and ``dv`` (the hull's rotation and ECEF velocity change from the node to
    the measurement, identity and zero until the forward filter fills them in), ``C_sb`` (IMU to
    hull at the measurement: the rotation table, or identity) and ``keep`` (which of the inputs
    were attached; not those inside an IMU gap). With ``cfg.aids_at_nodes_only`` only samples within half an IMU interval (and
    0.5 s) of a node are kept, as before."""
    inside = (t_meas_s >= node_t_s[0] - 0.5 * cfg.node_interval_s) & (t_meas_s <= node_t_s[-1] + 0.5 * cfg.node_interval_s)
    if len(node_t_s) > 1:
        j = np.clip(np.searchsorted(node_t_s, t_meas_s), 1, len(node_t_s) - 1)
        left = np.abs(node_t_s[j - 1] - t_meas_s) <= np.abs(node_t_s[j] - t_meas_s)
        node = np.where(left, j - 1, j)
    else:
        node = np.zeros(len(t_meas_s), int)
    if cfg.aids_at_nodes_only:
        inside &= np.abs(node_t_s[node] - t_meas_s) <= max(0.5, 0.6 * dt_nom)
    samp_all = np.clip(samples_before_ns(t_ns, t_meas_s - 0.5 * dt_nom), 0, len(t_ns) - 1)
    # no IMU gap between a sample and its node: the hull's motion across a gap is not known
    # (the samples that bridge a gap, and how many of them lie in (lo, hi]: no record-long count)
    node_samp = np.clip(node_n[node] - 1, 0, len(t_ns) - 1)
    lo, hi = np.minimum(samp_all, node_samp), np.maximum(samp_all, node_samp)
    inside &= np.searchsorted(gap_at, hi, side="right") == np.searchsorted(gap_at, lo, side="right")
    inside &= ~is_gap_sample(gap_at, samp_all)
    keep = np.nonzero(inside)[0]
    if len(keep) == 0:
        return None
    tm = t_meas_s[keep]
    samp = samp_all[keep]
    n = len(keep)
    C_sb = np.swapaxes(track.C_bs(np.clip(tm, track.t_s[0], track.t_s[-1])), -1, -2) if track is not None else None
    return {"node": node[keep], "t_s": tm, "sample": samp, "dC": np.repeat(np.eye(3)[None], n, 0),
            "u": np.zeros((n, 3)), "w": np.zeros((n, 3)), "C_sb": C_sb, "keep": keep}


def select_fixes(fx: dict | None, t0_s: float, t_last_s: float, cfg: SmootherConfig, rejected: list,
                 warnings: list) -> tuple[NDArray, NDArray]:
    """Which of the log's fixes a problem may use.

    A fix is refused (an entry in ``rejected``, with the reason) when its position or horizontal
    covariance is not finite, a horizontal sigma is zero or negative, or it lies outside
    ``[t0_s - node_interval_s / 2, t_last_s]``; ``cfg.fixes_every_s`` then thins the rest.

    Parameters
    ----------
    fx : dict or None, the log's fixes (:attr:`ins_fg.io.mcap_log.VoyageLog.fixes`).
    t0_s, t_last_s : float, the first node's time and the end of the record, s since the log's start.
    cfg : SmootherConfig
    rejected, warnings : list, appended to in place.

    Returns
    -------
    fix_t : (n,) fix times, s. fix_keep : (n,) bool, the fixes kept.
    """
    fix_t = np.zeros(0)
    fix_keep = np.zeros(0, bool)
    if fx is None or len(fx["t_s"]) == 0:
        warnings.append("the log has no fixes: the solution is free-inertial")
        return fix_t, fix_keep
    fix_t = np.asarray(fx["t_s"], float)
    cov = fx["cov_enu_m2"]
    diag = np.diagonal(cov, axis1=1, axis2=2)
    finite = np.isfinite(fx["lat_deg"]) & np.isfinite(fx["lon_deg"]) & np.isfinite(cov[:, :2, :2]).all(axis=(1, 2))
    pos = finite & (diag[:, :2] > 0).all(axis=1)
    # a fix up to half a node interval before the first node attaches to it, moved by v dt
    inside = (fix_t >= t0_s - 0.5 * cfg.node_interval_s) & (fix_t <= t_last_s + 1e-9)
    fix_keep = pos & inside
    for i in np.nonzero(~fix_keep)[0]:
        reason = ("non-finite position or covariance" if not finite[i] else
                  "zero or negative sigma" if not pos[i] else "outside the IMU record")
        rejected.append({"topic": "/fix", "t_s": float(fix_t[i]), "reason": reason})
    if cfg.fixes_every_s:
        last = -np.inf
        for i in np.nonzero(fix_keep)[0]:
            if fix_t[i] < last + cfg.fixes_every_s - 1e-6:
                fix_keep[i] = False
            else:
                last = fix_t[i]
    return fix_t, fix_keep


def attach_fixes(fx: dict | None, fix_t: NDArray, fix_keep: NDArray, node_t: NDArray, dt_nom: float) -> dict:
    """The kept fixes attached to their nodes (each at the node at or just after it, within half
    an IMU interval).

    A fix without a usable altitude or vertical sigma keeps its horizontal part only (``use_v``
    0, a huge vertical sigma).

    Returns
    -------
    dict with ``node``, ``idx`` (index in the log's fixes), ``dt_s`` (fix time minus node time,
    s), ``lat``, ``lon`` (rad), ``h`` (m), ``r_e`` (ECEF, m), ``cov`` (ENU, m^2), ``t_s``,
    ``use_v`` (1.0 where the vertical row is used).
    """
    N = len(node_t)
    if not len(fix_t):
        return {"node": np.zeros(0, int), "idx": np.zeros(0, int), "t_s": np.zeros(0), "use_v": np.zeros(0)}
    ki = np.nonzero(fix_keep)[0]
    node_of = np.searchsorted(node_t, fix_t[ki] - 0.5 * dt_nom)
    node_of = np.clip(node_of, 0, N - 1)
    lat, lon, h = fx["lat_deg"][ki] * DEG, fx["lon_deg"][ki] * DEG, fx["height_m"][ki].copy()
    cov = fx["cov_enu_m2"][ki].copy()
    # no usable altitude or vertical sigma: horizontal fix only (a huge vertical sigma)
    vz = ~(cov[:, 2, 2] > 0) | ~np.isfinite(cov[:, 2]).all(axis=1) | ~np.isfinite(h)
    h[~np.isfinite(h)] = 0.0
    cov[vz, 2, :] = 0.0
    cov[vz, :, 2] = 0.0
    cov[vz, 2, 2] = 1e12
    return {"node": node_of, "idx": ki, "dt_s": fix_t[ki] - node_t[node_of], "lat": lat, "lon": lon, "h": h,
            "r_e": frames.ecef_from_lla(lat, lon, h), "cov": cov, "t_s": fix_t[ki], "use_v": (~vz).astype(float)}


def log_speed_aids(recs: Sequence[dict], node_t: NDArray, t_ns: NDArray, cfg: SmootherConfig, track, dt_nom: float,
                   gap_at: NDArray, node_n: NDArray, rejected: list) -> dict | None:
    """The ``/log`` records (forward and starboard speed, each axis one measurement) attached to
    their nodes by :func:`attach_aids`, with ``axis`` (0 forward, 1 starboard), ``z`` (m/s),
    ``sigma`` (m/s) and ``through_water`` (an EM log, not a Doppler log over ground). Records
    with a non-finite speed or a non-positive sigma are listed in ``rejected``."""
    lt = column(recs, "t_s", dtype=float)
    fwd = column(recs, "vel_fwd_mps", dtype=float)  # null: NaN
    stb = column(recs, "vel_stbd_mps", None, float)
    sig = column(recs, "sigma_mps", 0.05, float)
    kind = recs[0].get("kind", "em")
    bad = ~(np.isfinite(fwd) & (sig > 0))
    for i in np.nonzero(bad)[0][:1000]:
        rejected.append({"topic": "/log", "t_s": float(lt[i]), "reason": "non-finite speed or non-positive sigma"})
    idx, axes = [], []
    for ax, arr in ((0, fwd), (1, stb)):
        good = np.isfinite(arr) & (sig > 0)
        idx.append(np.nonzero(good)[0])
        axes.append(np.full(good.sum(), ax))
    idx, axes = np.concatenate(idx), np.concatenate(axes)
    order = np.argsort(lt[idx], kind="stable")
    idx, axes = idx[order], axes[order]
    z = np.where(axes == 0, fwd[idx], stb[idx])
    logm = attach_aids(lt[idx], node_t, t_ns, cfg, track, dt_nom, gap_at, node_n)
    if logm is not None:
        keep = logm.pop("keep")
        logm.update({"axis": axes[keep], "z": z[keep], "sigma": sig[idx][keep], "through_water": kind == "em"})
    return logm


def heading_aids(recs: Sequence[dict], node_t: NDArray, t_ns: NDArray, cfg: SmootherConfig, track, dt_nom: float,
                 gap_at: NDArray, node_n: NDArray) -> dict | None:
    """The ``/heading`` records attached to their nodes by :func:`attach_aids`, with ``z`` and
    ``sigma`` (rad); records with a non-finite heading or time or a non-positive sigma are left out."""
    ht = column(recs, "t_s", dtype=float)
    hd = column(recs, "heading_deg", dtype=float) * DEG
    hs = column(recs, "sigma_deg", 0.1, float) * DEG
    good = np.nonzero(np.isfinite(hd) & (hs > 0) & np.isfinite(ht))[0]
    headm = attach_aids(ht[good], node_t, t_ns, cfg, track, dt_nom, gap_at, node_n)
    if headm is not None:
        keep = headm.pop("keep")
        headm.update({"z": hd[good][keep], "sigma": hs[good][keep]})
    return headm


def height_aids(recs: Sequence[dict] | None, node_t: NDArray, dt_nom: float, cfg: SmootherConfig) -> dict:
    """The height measurements: minus the ``/depth`` records nearest to each node (within half an
    IMU interval and 0.5 s), or, without a depth gauge, sea level at every node with
    ``cfg.height_sigma_m`` (``cfg.height_reference = "sea_level"``), or none at all
    (``"none"``: a land vehicle, topic ``"none"``). A dict with ``node``, ``z`` (height, m),
    ``sigma`` (m), ``topic``."""
    N = len(node_t)
    if recs:
        dt_ = column(recs, "t_s", dtype=float)
        dd = column(recs, "depth_m", dtype=float)
        ds = column(recs, "sigma_m", 0.1, float)
        j, ok = nearest(dt_, node_t, max(0.5, 0.6 * dt_nom))
        good = ok & np.isfinite(dd[j]) & (ds[j] > 0)
        return {"node": np.nonzero(good)[0], "z": -dd[j][good], "sigma": ds[j][good], "topic": "/depth"}
    if cfg.height_reference == "none":
        return {"node": np.zeros(0, int), "z": np.zeros(0), "sigma": np.zeros(0), "topic": "none"}
    return {"node": np.arange(N), "z": np.zeros(N), "sigma": np.full(N, cfg.height_sigma_m), "topic": "sea_level"}
