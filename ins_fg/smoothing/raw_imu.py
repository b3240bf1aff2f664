"""The raw-IMU smoothing problem: strapdown increments plus sparse aiding into the best trajectory.

One state per node (every ``node_interval_s`` and at every fix), one GTSAM variable per node:

``[dtheta_b (3), dr_e (3), dv_e (3) | accel bias state | gyro bias state | c_e (3), k (1)]``

(the last block only when a log is used). Between nodes, an Earth-rate IMU preintegration factor
(:mod:`factors.earth_imu`), the bias drift model (:mod:`factors.bias`) and a random walk of the
water current and log scale factor. At nodes: the fixes (with lever arm and their own
covariance), log speed, heading, height (sea level or depth gauge), zero velocity at the dock,
under robust kernels (:mod:`factors.robust`).

:func:`prepare` validates the log, places the nodes, preintegrates and attaches the aiding
(:mod:`.aiding`); :func:`forward_filter` gives the starting point and the fix test;
:class:`RawImuProblem` hands the shared solver (:mod:`.solver`) its whitened blocks
(:func:`residual_blocks`), vectorised over the voyage; :func:`smooth_raw_imu` runs the batch or
fixed-lag smoother and builds the :class:`~.solution.Solution`.
"""
from __future__ import annotations

import sys
import time
from dataclasses import asdict, dataclass
from typing import Any

import numba
import numpy as np
from numpy.typing import NDArray

from factors import bias as fbias
from factors import earth_imu as fimu
from factors import measurements as fmeas
from factors import robust as frobust

from .. import frames, progress
from ..alignment import gyrocompass
from ..earth import OMEGA_IE_RADPS
from ..ins import strapdown
from ..ins.lean_strapdown import dead_reckon_kernel
from ..io.mcap_log import QuantizedArray, VoyageLog, imu_rows
from ..log_checks import first_not_increasing, steps_at_least
from ..modulation import table_track
from ..rotations import exp_so3, log_so3
from ..units import DEG, DEG_PER_H, DEG_PER_RTH, HOUR, MICRO_G, PPM, UG_PER_RTHZ
from . import aiding, solver
from .chi_square import chi2_ppf
from .config import SmootherConfig, SmootherError
from .solution import TOPIC_OF, Solution, finish_summary, fit_status, make_solution

VRW_FLOOR_UG_RTHZ = 3.0
"""Smallest accelerometer white noise the smoother assumes, micro-g/sqrt(Hz). It also covers the
factor's own model error: gravity is interpolated linearly between nodes, and 1 m of heave
within a 10 s interval changes gravitation by about 3e-6 m/s^2 (3e-5 m/s over the interval)."""
ARW_FLOOR_DEG_RTH = 1e-4
"""Smallest gyro angle random walk the smoother assumes, deg/sqrt(h)."""
LOG_SCALE_RW_RTS = 1e-7
"""Random-walk density of the log scale-factor error, 1/sqrt(s) (30 ppm in 24 h)."""
SF_RW_FRACTION = 1e-5
"""The IMU scale factors are static; their random walk is this fraction of the prior sigma per
sqrt(s) (0.3 % of the prior in 24 h): a numerical floor, not a model of drift."""
FILTER_MIN_SEGMENT_S = 60.0
"""The forward filter relinearises (restarts its dead reckoning) at the first fix at least this
long after the last restart, s."""
FILTER_MAX_SEGMENT_S = 600.0
"""... and at the latest after this long, s (short enough that a poor start stays in the linear regime)."""
FILTER_IEKF_ITERATIONS = 4
"""Iterations of the forward filter's node update (an iterated EKF) when its attitude moves."""
FILTER_RELINEARISE_ATT_RAD = 0.2 * np.pi / 180.0
"""... and at once, node by node, while its attitude correction exceeds this, rad."""
STAGE1_PROMISE = 1.0
"""Batch: the least-squares stage that precedes the robust one stops once a step was promised
at most this decrease of the cost (:func:`.solver.model_decrease`: no state moved by more than
1.4 of its sigma, and the next step, quadratically smaller, would not be seen in the robust
weights; the robust stage goes on from there)."""
FINAL_PROMISE = 1e-2
"""... and the last stage once a step was promised at most this (no state moved by more than
0.14 of its sigma; the next step, a fraction of that, is not worth a solve)."""


def fill_imu_defaults(cfg: SmootherConfig, log: VoyageLog) -> tuple[SmootherConfig, str]:
    """Fill unset IMU-noise fields from the log's scenario (or the nav_rlg grade)."""
    import tomllib

    from ..sensors.presets import ACCEL_PRESETS, GYRO_PRESETS

    src = "nav_rlg grade (the log has no scenario)"
    gy, ac = dict(GYRO_PRESETS["nav_rlg"]), dict(ACCEL_PRESETS["nav_rlg"])
    run = log.metadata.get("ins_fg.run")
    if cfg.imu_grade is not None:
        grades = sorted(set(GYRO_PRESETS) & set(ACCEL_PRESETS))
        if cfg.imu_grade not in grades:
            raise SmootherError(f"IMU grade {cfg.imu_grade!r} does not exist; the grades are: {', '.join(grades)}")
        gy, ac = dict(GYRO_PRESETS[cfg.imu_grade]), dict(ACCEL_PRESETS[cfg.imu_grade])
        src = f"the {cfg.imu_grade} grade (--imu-grade)"
    elif run and "scenario_toml" in run:
        sc = tomllib.loads(run["scenario_toml"])
        gy, ac = sc.get("gyro", gy), sc.get("accel", ac)
        src = "the log's scenario"
    c = SmootherConfig(**asdict(cfg))

    def put(name, value):
        if getattr(c, name) is None:
            setattr(c, name, value)

    put("arw_deg_rth", max(gy.get("arw_deg_rth", 0.0), gy.get("dither_arw_deg_rth", 0.0), ARW_FLOOR_DEG_RTH))
    put("vrw_ug_rthz", max(ac.get("vrw_ug_rthz", 0.0), VRW_FLOOR_UG_RTHZ))
    for s, d, unit, floor in (("gyro", gy, "degph", 1e-4), ("accel", ac, "ug", 1.0)):
        sig = float(np.hypot(d.get(f"bias_sigma_{unit}", 0.0), np.max(np.abs(d.get(f"bias_{unit}", [0.0]))))) \
            if f"bias_{unit}" in d else d.get(f"bias_sigma_{unit}", 0.0)
        put(f"{s}_bias_sigma_{unit}", max(sig, floor))
        put(f"{s}_markov_sigma_{unit}", d.get(f"markov_sigma_{unit}", 0.0))
        put(f"{s}_markov_tau_h", d.get("markov_tau_h", 1.0))
        rrw_key = "rrw_degph_rth" if s == "gyro" else "rrw_ug_rth"
        put(f"{s}_rrw_{unit}_rth", d.get(rrw_key, 0.0))
        put(f"{s}_bias_model", "constant_markov" if getattr(c, f"{s}_markov_sigma_{unit}") > 0 else "random_walk")
        sf = np.abs(np.asarray(d.get("scale_factor_ppm", [0.0]), float))
        put(f"{s}_sf_sigma_ppm", max(float(np.max(sf)) if sf.size else 0.0, 1.0 if s == "gyro" else 5.0))
    return c, src


def bias_processes(c: SmootherConfig) -> tuple[fbias.BiasProcess, fbias.BiasProcess]:
    """The accelerometer and gyro bias processes of the settings (SI units), or a
    :class:`SmootherError` naming the bad setting."""
    try:
        acc = fbias.BiasProcess(c.accel_bias_model, c.accel_bias_sigma_ug * MICRO_G, c.accel_markov_sigma_ug * MICRO_G,
                                c.accel_markov_tau_h * HOUR, c.accel_rrw_ug_rth * MICRO_G / 60.0)
        gyr = fbias.BiasProcess(c.gyro_bias_model, c.gyro_bias_sigma_degph * DEG_PER_H,
                                c.gyro_markov_sigma_degph * DEG_PER_H, c.gyro_markov_tau_h * HOUR,
                                c.gyro_rrw_degph_rth * DEG_PER_H / 60.0)
    except ValueError as e:
        raise SmootherError(f"smoother bias model: {e}") from None
    return acc, gyr


# ----------------------------------------------------------------------------- data preparation
@dataclass
class Prepared:
    """A raw-IMU log made ready to smooth (:func:`prepare`): the nodes, the preintegrated IMU
    factors, the bias processes, the aiding attached to nodes, the initial-state prior, and what
    was refused or bridged. Arrays are per node (N), per factor (N - 1) or per IMU sample (n), as
    commented."""

    t0_ns: int
    node_n: NDArray          # (N,) samples consumed at each node
    node_t: NDArray          # (N,) node times, s
    pre: fimu.Preintegrated  # N - 1 factors
    acc_proc: fbias.BiasProcess
    gyr_proc: fbias.BiasProcess
    use_aux: bool
    fixes: dict              # arrays for the fixes attached to nodes
    logm: dict | None
    headm: dict | None
    heightm: dict
    zupt_nodes: NDArray
    x0: dict                 # initial-state prior mean
    prior_sigma_nav: NDArray
    gaps: list
    rejected: list
    warnings: list
    cfg: SmootherConfig
    imu_t_ns: NDArray        # (n,) sample end times used
    dth_rad: NDArray         # (n, 3) increments used (the sample after a gap scaled to cover it)
    dv_mps: NDArray
    dt_nom_s: float
    fixes_thinned: int
    pre_whiten: NDArray = None       # (N - 1, 9, 9) inverse Cholesky factor of each IMU factor's covariance
    mean_input: NDArray = None       # (N - 1, 6) mean measured [specific force, rate] per factor
    sf_prior: tuple | None = None    # (gyro (3,), accel (3,)) scale-factor prior sigmas, or None
    C_sb: NDArray | None = None      # (N, 3, 3) IMU (sensor) to hull at each node; None: fixed IMU
    h_ref_samples: NDArray | None = None  # (n,) depth-gauge height reference per sample, m
    gap_reps: tuple | None = None         # (sample indices, nominal intervals each covers (> 1)): the samples after a gap
    start: dict | None = None             # a fixed-lag window's start (:func:`prepare`), else None
    record_totals: dict | None = None     # kept by :func:`release_record` once the raw record is dropped

    def imu_totals(self) -> dict:
        """The raw record's sample count and sums: ``{"n": int, "dv_mps": (3,), "dtheta_rad": (3,)}``
        (m/s and rad; what :func:`release_record` keeps)."""
        if self.record_totals is not None:
            return self.record_totals
        return {"n": len(self.imu_t_ns), "dv_mps": _column_sums(self.dv_mps), "dtheta_rad": _column_sums(self.dth_rad)}


def _column_sums(a) -> NDArray:
    """Column sums (3,) of a record's increments; of the log's counts (:class:`QuantizedArray`)
    as the exact integer sums times the quantum, with the rows scaled after a gap corrected (no
    float copy of the record)."""
    if not isinstance(a, QuantizedArray):
        return np.asarray(a.sum(axis=0), float)
    out = np.sum(a.counts, axis=0, dtype=np.int64) * a.q
    if a.row_index is not None and len(a.row_index):
        rows = a.counts[a.row_index].astype(float) * a.q
        out = out + np.sum(rows * (a.row_factor[:, None] - 1.0), axis=0)
    return np.asarray(out, float)


@numba.njit(cache=True)
def _diff_rank(t, m):
    """How many of the intervals ``t[i] - t[i - 1]`` are below ``m`` and how many equal it."""
    below = 0
    same = 0
    for i in range(1, len(t)):
        d = t[i] - t[i - 1]
        if d < m:
            below += 1
        elif d == m:
            same += 1
    return below, same


def median_interval_ns(t: NDArray) -> float:
    """``np.median(np.diff(t))`` of increasing times (ns), exactly, without the record-long
    differences in the usual case: the median of an evenly strided sample of the intervals is
    tested against every interval (:func:`_diff_rank`) and taken when it is the exact median
    (of a regular record it is); else the full ``np.median``."""
    n = len(t) - 1
    step = max(1, n // 200_000)
    sub = t[step::step] - t[step - 1:-1:step][:len(t[step::step])]
    m = np.int64(np.median(sub)) if len(sub) and float(np.median(sub)).is_integer() else None
    if m is not None:
        below, same = _diff_rank(t, m)
        lo_rank, hi_rank = (n - 1) // 2, n // 2  # the middle order statistics (0-based)
        if below <= lo_rank and hi_rank < below + same:
            return float(m)
    return float(np.median(np.diff(t)))


def check_imu(log: VoyageLog) -> tuple[NDArray, NDArray, NDArray, float, list]:
    """The log's ``/imu`` samples checked (present, finite, strictly increasing in time): ``(t_ns,
    dtheta_rad, dv_mps, median interval in ns, gaps)``, each gap ``{"t_s", "duration_s", "sample"}``.
    The time checks are numba passes over the record (no record-long temporaries)."""
    t, th, dv = log.imu_t_ns, log.imu_dtheta_rad, log.imu_dv_mps
    if t is None or len(t) < 2:
        raise SmootherError(f"{log.path}: no /imu samples (need raw IMU increments to smooth)")
    # the log's counts (QuantizedArray) are finite by construction
    if not (isinstance(th, QuantizedArray) and isinstance(dv, QuantizedArray)):
        bad = ~(np.isfinite(th).all(axis=1) & np.isfinite(dv).all(axis=1))
        if bad.any():
            i = int(np.argmax(bad))
            raise SmootherError(f"{log.path}: /imu sample {i} at t = {t[i] / 1e9:.6f} s is not finite (NaN or inf)")
    t = np.ascontiguousarray(t, np.int64)
    i = int(first_not_increasing(t)) + 1  # the first sample not after the one before, or 0
    if i > 0:
        what = "repeats the previous time stamp" if t[i] == t[i - 1] else "goes backwards in time"
        raise SmootherError(f"{log.path}: /imu sample {i} at t = {t[i] / 1e9:.6f} s {what} "
                            f"(previous {t[i - 1] / 1e9:.6f} s)")
    dt_nom = median_interval_ns(t)
    # an interval d is a gap when d > 1.5 dt_nom; for integer d that is d >= floor(1.5 dt_nom) + 1
    gap_idx = steps_at_least(t, 0, np.int64(np.floor(1.5 * dt_nom)) + 1) + 1
    gaps = [{"t_s": float(t[i - 1] / 1e9), "duration_s": float((t[i] - t[i - 1] - dt_nom) / 1e9), "sample": int(i)}
            for i in gap_idx.tolist()]
    return log.imu_t_ns, th, dv, dt_nom, gaps


MOVING_SPEED_MPS = 1.0
"""Without INS output, a vehicle whose first fixes show more than this speed starts from the
fixes' track instead of a gyrocompass alignment (which needs it at rest), m/s."""


def first_motion(fx: dict, keep: NDArray) -> tuple | None:
    """The first two kept fixes 1 to 30 s apart, if they show the vehicle moving: ``(t0_s, r0,
    t1_s, r1)`` (ECEF, m), else None."""
    idx = np.nonzero(keep)[0]
    if len(idx) < 2:
        return None
    t = np.asarray(fx["t_s"], float)[idx]
    r = frames.ecef_from_lla(fx["lat_deg"][idx] * DEG, fx["lon_deg"][idx] * DEG,
                             np.nan_to_num(fx["height_m"][idx]))
    j = int(np.searchsorted(t, t[0] + 1.0))
    if j >= len(t) or t[j] - t[0] > 30.0:
        return None
    if np.linalg.norm(r[j] - r[0]) / (t[j] - t[0]) < MOVING_SPEED_MPS:
        return None
    return float(t[0]), r[0], float(t[j]), r[j]


def motion_start(dth, dv, imu_t_ns, t0_ns: int, t_a: float, r_a: NDArray, t_b: float, r_b: NDArray) -> dict:
    """Initial state of a moving vehicle from two fixes and the IMU up to the second: attitude from
    Wahba's problem on two vector pairs, velocity from the fixes' chord.

    The gyros give the hull's attitude over ``[t0, t_b]`` relative to its attitude at the start
    (super-samples of about 0.1 s, composed exactly). Resolved in the start frame, the mean
    specific force over the chord is matched with the upward gravity (the vehicle's own
    acceleration, unknown, tilts it by a/g), and the mean of the hull's forward axis over the chord
    with the chord's direction (a ship's drift angle, a car's slip, are a few degrees). On a straight
    run that mean is the forward axis itself; a car that turns between the fixes is pointed by the
    mean, not by the chord, which cuts the corner. The start velocity is the chord velocity
    turned back by the same rotation (the mean forward axis to the start's), divided by the mean
    axis' length (a turn shortens the chord against the distance run). Coarse on purpose: the
    prior is loose and the forward filter refines it."""
    t_s = np.asarray(imu_t_ns, np.int64) / 1e9
    nb = int(np.searchsorted(t_s, t_b, side="right"))
    dt_nom = float(np.median(np.diff(t_s[:max(nb, 2)]))) if nb > 1 else 0.01
    step = max(1, int(round(0.1 / max(dt_nom, 1e-6))))
    starts = np.arange(0, nb, step)
    ends = np.minimum(starts + step, nb)
    ss_th, ss_dv = fimu.supersample(dth[:nb], dv[:nb], starts, ends)
    E = exp_so3(ss_th)
    R = np.empty((len(starts) + 1, 3, 3))  # body at each super-sample boundary, in start-body axes
    R[0] = np.eye(3)
    for q in range(len(starts)):
        R[q + 1] = R[q] @ E[q]
    t_end = t_s[ends - 1]
    m = (t_end > t_a) & (t_end <= t_b)
    if not m.any():
        m = np.zeros(len(starts), bool)
        m[-1] = True
    v = (r_b - r_a) / (t_b - t_a)
    f_b = np.einsum("nij,nj->i", R[:-1][m], ss_dv[m]) / max(t_b - t_a, 1e-9)
    w = R[1:][m][:, :, 0].mean(axis=0)  # the mean forward axis over the chord
    w_len = float(np.linalg.norm(w))
    w_dir = w / w_len if w_len > 1e-9 else np.array([1.0, 0.0, 0.0])
    up = -frames.gravity_ecef(r_a[None])[0]
    B = np.outer(up / np.linalg.norm(up), f_b / np.linalg.norm(f_b)) + \
        0.3 * np.outer(v / np.linalg.norm(v), w_dir)
    U, _, Vt = np.linalg.svd(B)
    C = U @ np.diag([1.0, 1.0, np.linalg.det(U) * np.linalg.det(Vt)]) @ Vt
    # the rotation (start-body axes) that takes the mean forward axis to the start's forward axis
    ax = np.cross(w_dir, [1.0, 0.0, 0.0])
    ang = float(np.arctan2(np.linalg.norm(ax), w_dir[0]))
    turn = exp_so3(ax / np.linalg.norm(ax) * ang) if np.linalg.norm(ax) > 1e-12 else np.eye(3)
    v0 = C @ turn @ C.T @ v / max(w_len, 0.5)
    r0 = r_a + v0 * (t0_ns / 1e9 - t_a)
    return {"C": C, "r": r0, "v": v0, "source": f"the fixes' track at {t_a:.1f} to {t_b:.1f} s (moving, no /ins/nav)",
            "motion_start": True}


def initial_state(log: VoyageLog, cfg: SmootherConfig, dth, dv, dt_nom_s, fix_first, imu_t_ns=None,
                   t0_ns: int = 0, moving: tuple | None = None) -> dict:
    """The initial state ``{"C", "r", "v", "source", ...}`` (ECEF): the INS's first output with
    ``init = "log"``, else a start from the fixes' track when the vehicle moves
    (:func:`motion_start`), else a gyrocompass alignment over the stationary start at the first fix."""
    nav = log.nav.get("/ins/nav")
    if cfg.init == "log" and nav is not None and len(nav):
        lat, lon, h = nav.lat_deg[0] * DEG, nav.lon_deg[0] * DEG, nav.height_m[0]
        C_en = frames.C_en(lat, lon)
        r = frames.ecef_from_lla(lat, lon, h)
        v = C_en @ nav.vel_ned_mps[0]
        C = C_en @ frames.C_nb_from_rpy(*(nav.rpy_deg[0] * DEG))
        return {"C": C, "r": r, "v": v, "source": "/ins/nav at the start"}
    if fix_first is None:
        raise SmootherError("no initial position: the log has no /ins/nav and no fix")
    if cfg.init == "log" and moving is not None:
        # no INS output and the vehicle moves: start from the fixes' track (alignment in motion)
        return motion_start(dth, dv, imu_t_ns, t0_ns, *moving)
    # gyrocompass: inertial-frame coarse alignment over the stationary start
    span = cfg.dock_s if cfg.dock_s > 0 else 60.0
    m = max(1, min(len(dth), int(round(span / dt_nom_s))))
    if m < 10:
        raise SmootherError(f"gyrocompass: only {m} IMU samples in the first {span:.0f} s (need 10)")
    lat, lon, h = fix_first
    t_end = np.asarray(imu_t_ns[:m], np.int64)
    al = gyrocompass(dth[:m], dv[:m], t_end, t0_ns, lat, lon, h)
    return {"C": al.C_eb, "r": frames.ecef_from_lla(lat, lon, h), "v": np.zeros(3),
            "source": f"gyrocompass over the first {al.span_s:.0f} s", "heading_sigma_deg": al.heading_sigma_deg,
            "lat_rad": lat}


def aid_attitude(p: Prepared, x, aid: dict, m: NDArray):
    """For the aids ``m``: the hull attitude C_eb at the measurement, the ECEF velocity there,
    ``M`` with C_eb = C_state(node) @ M (so a state Jacobian is the hull one times M^T), and
    ``dv_dth`` (n, 3, 3), the velocity's Jacobian with respect to the node's attitude: the
    velocity change to the measurement is ``C_node u + w`` (specific force resolved at the node,
    plus gravity and Coriolis), so a tilt of the node turns it."""
    i = np.flatnonzero(m) if np.asarray(m).dtype == bool else np.asarray(m)  # gather once, not mask each array
    i, M, iM = _aid_offsets(aid, i)
    C_all, v_all, _, off = _node_arrays(x)
    C_use, v_use, dv_dth = _aid_products(C_all, v_all, off, aid["node"], i, M, iM, aid["u"], aid["w"])
    return C_use, v_use, M, dv_dth


def _aid_offsets(aid: dict, i: NDArray) -> tuple[NDArray, NDArray, NDArray]:
    """For the aids ``i`` (indices): ``(i, M, iM)``, the attitude offset of aid ``i[q]`` being
    ``M[iM[q]]`` (the log's ``dC``, with a rotating IMU's table turn; no copy for every aid)."""
    i = np.ascontiguousarray(i, np.int64)
    full = len(i) == len(aid["node"]) and (len(i) == 0 or (i[0] == 0 and i[-1] == len(i) - 1))  # every aid, in order
    if aid["C_sb"] is not None:
        return i, aid["dC"][i] @ aid["C_sb"][i], np.arange(len(i))
    return (i, aid["dC"], i) if full else (i, aid["dC"][i], np.arange(len(i)))


def _node_arrays(x) -> tuple[NDArray, NDArray, NDArray, int]:
    """``(C, v, aux, off)``: the node arrays of a :class:`State` (``off = 0``) or of a
    :class:`_Shifted` one (row ``k - off`` holds node ``k``)."""
    if isinstance(x.C, _ShiftedArray):
        return x.C.a, x.v.a, x.aux.a, x.C.off
    return x.C, x.v, x.aux, 0


@numba.njit(cache=True)
def _heading_block(C, off, node, i, M, iM, C_ne, lo, z, sigma, sw, A, res):
    """The heading block's rows (as :func:`factors.measurements.heading` and the attitude offset
    of :func:`aid_attitude` give them), weighted by ``sw``, into ``A`` (n, 1, D) (every entry)
    and ``res`` (n, 1): ``C_ne`` of the nodes from ``lo`` on, the node arrays from ``off``."""
    n = len(i)
    Cu = np.empty((3, 3))
    c = np.empty((3, 3))
    for q in range(n):
        a = i[q]
        k = node[a]
        mq = iM[q]
        for r in range(3):
            for e in range(3):
                Cu[r, e] = C[k - off, r, 0] * M[mq, 0, e] + C[k - off, r, 1] * M[mq, 1, e] + C[k - off, r, 2] * M[mq, 2, e]
        for r in range(2):
            for e in range(3):
                c[r, e] = C_ne[k - lo, r, 0] * Cu[0, e] + C_ne[k - lo, r, 1] * Cu[1, e] + C_ne[k - lo, r, 2] * Cu[2, e]
        psi = np.arctan2(c[1, 0], c[0, 0])
        s = sigma[a]
        w = sw[a]
        res[q, 0] = ((((psi - z[a] + np.pi) % (2 * np.pi)) - np.pi) / s) * w
        den = c[0, 0] ** 2 + c[1, 0] ** 2
        j1 = (-c[0, 0] * c[1, 2] + c[1, 0] * c[0, 2]) / den / s
        j2 = (c[0, 0] * c[1, 1] - c[1, 0] * c[0, 1]) / den / s
        for col in range(A.shape[2]):
            A[q, 0, col] = 0.0
        for col in range(3):  # the hull Jacobian times M^T (its first entry is zero)
            A[q, 0, col] = (0.0 * M[mq, col, 0] + j1 * M[mq, col, 1] + j2 * M[mq, col, 2]) * w


@numba.njit(cache=True)
def _log_block(C, v, aux, off, node, i, M, iM, u, wv, z, sigma, axes, through, sw, aux0, A, res):
    """The log block's rows (as :func:`factors.measurements.log_speed` with the velocity and
    attitude offsets of :func:`aid_attitude` give them), weighted by ``sw``, into ``A`` (n, 1, D)
    (every entry) and ``res`` (n, 1); the log's current and scale factor at ``aux[:, 0:4]``,
    columns ``aux0 ..`` of ``A``."""
    n = len(i)
    Cu = np.empty((3, 3))
    dv = np.empty((3, 3))
    vu = np.empty(3)
    rel = np.empty(3)
    vb = np.empty(3)
    jt = np.empty(3)
    jv = np.empty(3)
    for q in range(n):
        a = i[q]
        kk = node[a] - off
        mq = iM[q]
        u0, u1, u2 = u[a, 0], u[a, 1], u[a, 2]
        for r in range(3):
            c0, c1, c2 = C[kk, r, 0], C[kk, r, 1], C[kk, r, 2]
            for e in range(3):
                Cu[r, e] = c0 * M[mq, 0, e] + c1 * M[mq, 1, e] + c2 * M[mq, 2, e]
            vu[r] = v[kk, r] + (c0 * u0 + c1 * u1 + c2 * u2) + wv[a, r]
            dv[r, 0] = -(c1 * u2 - c2 * u1)
            dv[r, 1] = -(c2 * u0 - c0 * u2)
            dv[r, 2] = -(c0 * u1 - c1 * u0)
        for r in range(3):
            rel[r] = vu[r] - aux[kk, r] if through else vu[r]
        for r in range(3):
            vb[r] = Cu[0, r] * rel[0] + Cu[1, r] * rel[1] + Cu[2, r] * rel[2]
        ax = axes[a]
        f = 1.0 + aux[kk, 3]
        s = sigma[a]
        w = sw[a]
        res[q, 0] = ((f * vb[ax] - z[a]) / s) * w
        if ax == 0:  # the skew matrix's row on the log's axis
            jt[0], jt[1], jt[2] = 0.0, -vb[2], vb[1]
        elif ax == 1:
            jt[0], jt[1], jt[2] = vb[2], 0.0, -vb[0]
        else:
            jt[0], jt[1], jt[2] = -vb[1], vb[0], 0.0
        for e in range(3):
            jt[e] = f * jt[e] / s
            jv[e] = f * Cu[e, ax] / s
        for col in range(A.shape[2]):
            A[q, 0, col] = 0.0
        for col in range(3):
            A[q, 0, col] = ((jt[0] * M[mq, col, 0] + jt[1] * M[mq, col, 1] + jt[2] * M[mq, col, 2])
                            + (jv[0] * dv[0, col] + jv[1] * dv[1, col] + jv[2] * dv[2, col])) * w
            A[q, 0, 6 + col] = jv[col] * w
            A[q, 0, aux0 + col] = (-f * Cu[col, ax] / s if through else 0.0) * w
        A[q, 0, aux0 + 3] = vb[ax] / s * w


@numba.njit(cache=True)
def _aid_products(C, v, off, node, i, M, iM, u, w):
    """:func:`aid_attitude`'s products for the aids ``i`` (node ``node[i]``, row ``node[i] - off``
    of the node arrays ``C``, ``v``; ``M[iM]``): ``C_k M``, ``v_k + C_k u + w`` and
    ``-C_k [u]x`` (row ``r`` of ``C [u]x`` is ``C[r] x u``), in one pass without gathered copies."""
    n = len(i)
    C_use = np.empty((n, 3, 3))
    v_use = np.empty((n, 3))
    dv = np.empty((n, 3, 3))
    for q in range(n):
        a = i[q]
        k = node[a] - off
        mq = iM[q]
        u0, u1, u2 = u[a, 0], u[a, 1], u[a, 2]
        for r in range(3):
            c0, c1, c2 = C[k, r, 0], C[k, r, 1], C[k, r, 2]
            for c in range(3):
                C_use[q, r, c] = c0 * M[mq, 0, c] + c1 * M[mq, 1, c] + c2 * M[mq, 2, c]
            v_use[q, r] = v[k, r] + (c0 * u0 + c1 * u1 + c2 * u2) + w[a, r]
            dv[q, r, 0] = -(c1 * u2 - c2 * u1)
            dv[q, r, 1] = -(c2 * u0 - c0 * u2)
            dv[q, r, 2] = -(c0 * u1 - c1 * u0)
    return C_use, v_use, dv


def check_ins_kind(log: VoyageLog) -> None:
    """Refuse logs whose /imu is not a hull-fixed strapdown IMU (platform types log torquing
    increments; a rotating IMU needs its table angle, which the log does not hold)."""
    import tomllib

    run = log.metadata.get("ins_fg.run", {})
    if "scenario_toml" not in run:
        return
    ins = tomllib.loads(run["scenario_toml"]).get("ins", {})
    kind = ins.get("type", "strapdown")
    if kind != "strapdown":
        raise SmootherError(f"{log.path}: ins.type = {kind!r}: this smoother takes raw strapdown IMU increments; "
                            f"a {kind} INS logs platform torquing increments: its log needs the INS-output path "
                            f"(docs/ins_output_smoothing.md)")
    if ins.get("rotation", "none") != "none" and not log.json_topics.get("/imu/table"):
        raise SmootherError(f"{log.path}: ins.rotation = {ins['rotation']!r}: the log does not hold the rotation-table "
                            f"angles (/imu/table), so the IMU's increments cannot be put in hull axes")


def prepare(log: VoyageLog, cfg: SmootherConfig, start: dict | None = None) -> Prepared:
    """Validate the log, place the nodes, preintegrate, attach measurements (no optimisation).

    ``start`` makes the problem of one window of a streamed fixed-lag smooth
    (:mod:`.streaming`): ``log`` then holds that window's part of the voyage, and ``start`` the
    state its first node starts from: ``t0_ns`` (the first node's time; the samples must begin
    after it), ``x`` (``{"C", "r", "v", "z", "aux"}``, the prior mean), ``prior`` (``(A, b,
    x_lin)``: the marginal prior of everything before, :func:`carried_prior_block`), ``use_aux``
    (the voyage's), ``voyage_t0_ns`` (the node grid and the dock span run from it) and
    ``source``."""
    check_ins_kind(log)
    t, th, dv, dt_nom_ns, gaps = check_imu(log)
    nav = log.nav.get("/ins/nav")
    if start is None and cfg.init == "log" and nav is not None and len(nav):
        # the smoother starts where the INS's own output starts: that is the state it knows
        i0 = int(np.searchsorted(t, round(nav.t_s[0] * 1e9) + 1, side="right"))  # t is increasing: a view
        if len(t) - i0 < 2:
            raise SmootherError(f"{log.path}: no /imu samples after the first /ins/nav record")
        t, th, dv = t[i0:], imu_rows(th, i0, None), imu_rows(dv, i0, None)
        gaps = [dict(g, sample=g["sample"] - i0) for g in gaps if g["sample"] - i0 > 0]
    dt_nom = dt_nom_ns / 1e9
    warnings: list[str] = list(log.warnings)
    rejected: list[dict] = []
    t0_ns = int(round(nav.t_s[0] * 1e9)) if (cfg.init == "log" and nav is not None and len(nav)) else int(t[0] - dt_nom_ns)
    if start is not None:
        t0_ns = int(start["t0_ns"])
        if t[0] <= t0_ns:
            raise SmootherError(f"{log.path}: internal: the window's samples begin at {t[0] / 1e9:.6f} s, not after "
                                f"its first node at {t0_ns / 1e9:.6f} s")
    grid_t0_ns = int(start["voyage_t0_ns"]) if start is not None else t0_ns
    n_samp = len(t)
    # scale the sample after each gap to stand for the missing time too (reported, and inflated
    # below). The log's counts (QuantizedArray) stay compact: the factors apply when read.
    compact = isinstance(th, QuantizedArray) and isinstance(dv, QuantizedArray)
    gap_at = np.array([g["sample"] for g in gaps], np.int64)
    gap_fac = (t[gap_at] - t[gap_at - 1]) / dt_nom_ns if len(gap_at) else np.zeros(0)
    if compact:
        dth, dvv = (th.with_row_factors(gap_at, gap_fac), dv.with_row_factors(gap_at, gap_fac)) if gaps else (th, dv)
    else:
        dth, dvv = (th.astype(float, copy=True), dv.astype(float, copy=True)) if gaps else \
            (np.asarray(th, float), np.asarray(dv, float))
        for i, fac in zip(gap_at.tolist(), gap_fac.tolist()):
            dth[i] *= fac
            dvv[i] *= fac
    # the samples after a gap and how many nominal intervals each stands for (no per-sample array)
    reps = np.array([max(int(round(fac)), 1) for fac in gap_fac.tolist()], np.int32)
    big = reps > 1
    gap_reps = (gap_at[big].astype(np.int64), reps[big])
    for g in gaps:
        warnings.append(f"/imu gap of {g['duration_s']:.3f} s after t = {g['t_s']:.3f} s: bridged by holding the "
                        f"last rate, with extra process noise")

    # fixes: validity and thinning
    fx = log.fixes
    fix_t, fix_keep = aiding.select_fixes(fx, t0_ns / 1e9, t[-1] / 1e9, cfg, rejected, warnings)
    # nodes: a regular grid, plus every kept fix, snapped to IMU sample ends
    # the grid runs from the voyage's first node (a fixed-lag window keeps the voyage's grid)
    k_first = int(np.ceil((t0_ns - grid_t0_ns) / 1e9 / cfg.node_interval_s - 1e-9))
    grid = grid_t0_ns / 1e9 + cfg.node_interval_s * np.arange(
        k_first, int(np.floor((t[-1] / 1e9 - grid_t0_ns / 1e9) / cfg.node_interval_s + 1e-9)) + 1)
    grid = np.r_[t0_ns / 1e9, grid]
    extra = np.maximum(fix_t[fix_keep], t0_ns / 1e9) if len(fix_t) else np.zeros(0)
    want = np.unique(np.r_[grid, extra, t[-1] / 1e9])
    n_at = aiding.samples_before_ns(t, want - 0.5 * dt_nom) + 1  # samples consumed
    n_at = np.where(want <= t0_ns / 1e9 + 0.5 * dt_nom, 0, np.clip(n_at, 0, n_samp))
    node_n = np.unique(n_at)
    node_t = np.where(node_n == 0, t0_ns, t[np.maximum(node_n - 1, 0)]) / 1e9
    N = len(node_n)
    if N < 2:
        raise SmootherError(f"{log.path}: the IMU record is too short to smooth")

    # super-samples inside each node interval, preintegrated factor range by factor range
    noise = fimu.ImuNoise(cfg.arw_deg_rth * DEG_PER_RTH, cfg.vrw_ug_rthz * UG_PER_RTHZ)
    pre, mean_input = _preintegrate_ranges(dth, dvv, t, t0_ns, node_n, max(1, int(round(1.0 / (cfg.supersample_hz * dt_nom)))),
                                           noise)
    for g in gaps:
        k = int(np.searchsorted(node_n, g["sample"], side="right") - 1)
        pre.inflate(k, cfg.gap_rate_sigma_dps * DEG, cfg.gap_accel_sigma_mps2, g["duration_s"])
        g["factor"] = k
    pre_whiten = np.linalg.inv(np.linalg.cholesky(pre.cov))

    acc_proc, gyr_proc = bias_processes(cfg)
    fix_first = None
    if fix_keep.any():
        i = int(np.argmax(fix_keep))
        fix_first = (fx["lat_deg"][i] * DEG, fx["lon_deg"][i] * DEG, fx["height_m"][i])
    moving = first_motion(fx, fix_keep) if (fx is not None and len(fix_t) and "/ins/nav" not in log.nav) else None
    if start is None:
        x0 = initial_state(log, cfg, dth, dvv, dt_nom, fix_first, t, t0_ns, moving)
    else:
        x0 = {k: np.array(start["x"][k], float) for k in ("C", "r", "v", "z", "aux")}
        x0["source"] = start["source"]
    track = table_track(log)
    # a rotating IMU: the state is the sensor frame's attitude; the table turns it against the hull
    C_sb = None
    if track is not None:
        C_sb = np.swapaxes(track.C_bs(node_t), -1, -2)  # refuses (LogError) times the readings do not cover
        if "heading_sigma_deg" not in x0 and start is None:  # /ins/nav gives the hull's attitude
            x0["C"] = x0["C"] @ np.swapaxes(C_sb[0], -1, -2)
        warnings.append(f"rotating IMU ({track.mode}): biases are estimated in sensor axes; the hull attitude "
                        f"comes through the table angles of /imu/table")

    # fixes attached to their nodes
    fixes = aiding.attach_fixes(fx, fix_t, fix_keep, node_t, dt_nom)
    n_thinned = int((~fix_keep).sum() - len([r for r in rejected if r["topic"] == "/fix"])) if len(fix_t) else 0

    # log speed and heading: every sample, attached to its nearest node; the hull's motion between
    # the node and the sample comes from the forward filter's dead reckoning (offsets dC, dv)
    logm = headm = None
    recs = log.json_topics.get("/log") if cfg.use_log else None
    if start is not None and not start["use_aux"]:
        recs = None  # a window keeps the voyage's state layout: no log in its first window, none at all
    use_aux = bool(recs) if start is None else bool(start["use_aux"])
    if recs:
        logm = aiding.log_speed_aids(recs, node_t, t, cfg, track, dt_nom, gap_reps[0], node_n, rejected)
    recs = log.json_topics.get("/heading") if cfg.use_heading else None
    if recs:
        headm = aiding.heading_aids(recs, node_t, t, cfg, track, dt_nom, gap_reps[0], node_n)
    heightm = aiding.height_aids(log.json_topics.get("/depth"), node_t, dt_nom, cfg)
    h_ref_samples = None
    if heightm["topic"] == "/depth" and len(heightm["node"]):
        h_ref_samples = np.interp(np.arange(n_samp), node_n[heightm["node"]], heightm["z"])
    zupt = np.nonzero(node_t - grid_t0_ns / 1e9 <= cfg.dock_s + 1e-9)[0] if cfg.dock_s > 0 else np.zeros(0, int)
    sf_prior = None
    if cfg.estimate_scale_factors:
        sf_prior = (np.full(3, cfg.gyro_sf_sigma_ppm * PPM), np.full(3, cfg.accel_sf_sigma_ppm * PPM))
    level_sig, head_sig = cfg.init_level_sigma_deg * DEG, cfg.init_heading_sigma_deg * DEG
    vel_sig = cfg.init_vel_sigma_mps
    if x0.get("motion_start"):
        level_sig, head_sig, vel_sig = max(level_sig, 3.0 * DEG), max(head_sig, 15.0 * DEG), max(vel_sig, 2.0)
    if "heading_sigma_deg" in x0:
        # a gyrocompass start is as good as the gyros: heading eps / (Omega cos lat), level bias / g
        eps = float(np.sqrt(np.max((gyr_proc.H**2) @ gyr_proc.prior_sigma()**2)))
        head_sig = max(head_sig, float(np.hypot(x0["heading_sigma_deg"] * DEG,
                                                eps / (OMEGA_IE_RADPS * max(np.cos(x0["lat_rad"]), 0.05)))))
        level_sig = max(level_sig, float(np.sqrt(np.max((acc_proc.H**2) @ acc_proc.prior_sigma()**2))) / 9.8)
        x0["prior_heading_sigma_deg"] = head_sig / DEG
    prior = np.r_[np.full(2, level_sig), head_sig,
                  np.full(3, cfg.init_pos_sigma_m), np.full(3, vel_sig)]
    return Prepared(t0_ns, node_n, node_t, pre, acc_proc, gyr_proc, use_aux, fixes, logm, headm, heightm, zupt, x0,
                    prior, gaps, rejected, warnings, cfg, t, dth, dvv, dt_nom, n_thinned, pre_whiten, mean_input,
                    sf_prior, C_sb, h_ref_samples, gap_reps, start)


PREINTEGRATE_SPAN = 1 << 20
"""Raw samples :func:`prepare` super-samples and preintegrates at a time (whole node intervals)."""


def _preintegrate_ranges(dth, dvv, t: NDArray, t0_ns: int, node_n: NDArray, M: int, noise: fimu.ImuNoise):
    """Super-samples of ``M`` raw samples inside each node interval, preintegrated (one factor per
    interval), a range of whole intervals of about :data:`PREINTEGRATE_SPAN` samples at a time, so
    that neither a float64 copy of the record nor the super-samples of the whole voyage are held.
    Returns the :class:`factors.earth_imu.Preintegrated` of the ``N - 1`` factors and their mean
    input ``(N - 1, 6)``, ``[specific force (m/s^2), rate (rad/s)]`` (the super-samples' sums over
    each interval's duration). Each factor's numbers do not depend on the ranges."""
    N = len(node_n)
    parts, sums = [], []
    k0 = 0
    while k0 < N - 1:
        k1 = int(np.searchsorted(node_n, node_n[k0] + PREINTEGRATE_SPAN, side="right")) - 1
        k1 = min(max(k1, k0 + 1), N - 1)
        a_n, b_n = node_n[k0:k1], node_n[k0 + 1:k1 + 1]
        cnt = (b_n - a_n + M - 1) // M  # super-samples per interval
        fac_of = np.repeat(np.arange(k0, k1), cnt)
        first = np.cumsum(cnt) - cnt
        starts = np.repeat(a_n, cnt) + M * (np.arange(len(fac_of)) - np.repeat(first, cnt))
        ends = np.minimum(starts + M, np.repeat(b_n, cnt))
        ss_th, ss_dv = fimu.supersample(dth, dvv, starts, ends)
        t_begin = np.where(starts > 0, t[np.maximum(starts - 1, 0)], t0_ns)
        ss_dt = (t[ends - 1] - t_begin) / 1e9
        bounds = np.searchsorted(fac_of, np.arange(k0, k1 + 1))
        parts.append(fimu.preintegrate_span(ss_th, ss_dv, ss_dt, bounds, noise))
        s = np.zeros((k1 - k0, 6))
        np.add.at(s, fac_of - k0, np.hstack([ss_dv, ss_th]))
        sums.append(s)
        k0 = k1
    pre = parts[0] if len(parts) == 1 else fimu.Preintegrated(
        *[np.concatenate([getattr(q, f) for q in parts]) for f in ("dt_s", "dR", "dP_m", "dV_mps", "H_bias", "cov")],
        parts[0].bias_hat)
    return pre, np.concatenate(sums) / pre.dt_s[:, None]


_NO_REP = np.zeros(0, np.int64)  # dead_reckon_kernel: every sample one nominal interval


def sample_reps(gap_reps: tuple, a: int, b: int) -> NDArray:
    """The nominal intervals each of the samples ``[a, b)`` stands for (:attr:`Prepared.gap_reps`:
    1, or more for a sample after a gap), as :func:`dead_reckon_kernel` takes them: ``_NO_REP``
    when every one is 1."""
    at, rep = gap_reps
    i, j = np.searchsorted(at, [a, b])
    if i == j:
        return _NO_REP
    out = np.ones(b - a, np.int32)
    out[at[i:j] - a] = rep[i:j]
    return out
_NO_H = np.zeros(0)  # ... no height reference per sample


def dead_reckon(p: Prepared, L: Layout, C0: NDArray, r0: NDArray, v0: NDArray, b6: NDArray, aux0: NDArray,
                 k0: int, k1: int, aids: tuple = (), state: NDArray | None = None, return_state: bool = False,
                 aid_index: list | None = None):
    """Strapdown dead reckoning from node ``k0`` to node ``k1`` with the IMU errors ``b6``
    ([accel, gyro] bias, m/s^2 and rad/s) and the scale factors in ``aux0`` removed: the node
    states ``C, r, v`` of nodes ``k0 .. k1`` (numba kernel, no resets). For each aid dict in
    ``aids``, the offsets ``dC``, ``dv`` of its samples in this span from their nodes are filled
    in (in place).

    The kernel is :func:`..ins.lean_strapdown.dead_reckon_kernel`: the mechanisation of
    :func:`..ins.strapdown.run_kernel`, recording only the samples of the nodes and the aids.

    ``state``: the kernel state at node ``k0`` of an earlier call (``C0, r0, v0`` its node state),
    to continue that dead reckoning exactly (its sample history and height loop included); with
    ``return_state`` the kernel state at node ``k1`` is returned as a fourth value. ``aid_index``:
    :func:`_aid_index` of each of ``aids`` (made here when not given)."""
    a, b_node = int(p.node_n[k0]), int(p.node_n[k1])
    N = len(p.node_t)
    if aid_index is None:
        aid_index = [_aid_index(aid, N) for aid in aids]
    # the aids of nodes k0 .. k1 (indices into each aid's arrays)
    idx = [ix[0][ix[1][k0]:ix[1][k1 + 1]] for aid, ix in zip(aids, aid_index) if aid is not None]
    aids = [aid for aid in aids if aid is not None]
    # run on past the last node far enough to reach the aids attached to it
    b = b_node
    for aid, ix in zip(aids, idx):
        at_last = ix[aid["node"][ix] == k1]
        if len(at_last):
            b = max(b, int(aid["sample"][at_last].max()) + 1)
    dt = p.dt_nom_s
    C = np.empty((k1 - k0 + 1, 3, 3))
    r = np.empty((k1 - k0 + 1, 3))
    v = np.empty((k1 - k0 + 1, 3))
    C[0], r[0], v[0] = C0, r0, v0
    if b_node <= a:
        C[1:], r[1:], v[1:] = C0, r0, v0
        x0 = strapdown.initial_state(r0, v0, C0) if state is None else state.copy()
        return (C, r, v, x0) if return_state else (C, r, v)
    rep = sample_reps(p.gap_reps, a, b)  # a sample that bridges a gap counts as that many
    dth, dvv = p.dth_rad[a:b], p.dv_mps[a:b]
    h_ref = p.h_ref_samples[a:b] if p.h_ref_samples is not None else _NO_H
    sf6 = np.zeros(6) if L.sf is None else np.r_[aux0[L.sf_g_cols], aux0[L.sf_a_cols]]
    # the vertical channel is held to the height reference; without one (a land vehicle) it runs free
    gains = np.array(strapdown.HeightAiding().gains()) if len(p.heightm["node"]) else np.zeros(3)
    x = strapdown.initial_state(r0, v0, C0) if state is None else state.copy()
    # the samples after which the state is wanted: the nodes', and the aids' in this span
    sel = [ix[(aid["sample"][ix] >= a) & (aid["sample"][ix] < b)] for aid, ix in zip(aids, idx)]
    node_rows = p.node_n[k0 + 1:k1 + 1] - 1 - a
    want = np.unique(np.concatenate([node_rows] + [aid["sample"][m] - a for aid, m in zip(aids, sel)]))
    Rw, Vw, Cw = np.empty((len(want), 3)), np.empty((len(want), 3)), np.empty((len(want), 3, 3))
    b6 = np.ascontiguousarray(b6, float)
    h_off = float(aux0[L.hs])

    def run(lo: int, hi: int, w_lo: int, w_hi: int) -> None:
        dead_reckon_kernel(x, dth[lo:hi], dvv[lo:hi], rep[lo:hi], b6, sf6, dt, h_ref[lo:hi], h_off, gains,
                           want[w_lo:w_hi] - lo, Rw[w_lo:w_hi], Vw[w_lo:w_hi], Cw[w_lo:w_hi])

    # to node k1, then (for the aids attached to it) on past it; the kernel state at k1 in between
    n_node = b_node - a
    w_node = int(np.searchsorted(want, n_node))
    run(0, n_node, 0, w_node)
    x_node = x.copy()
    if b > b_node:
        run(n_node, b - a, w_node, len(want))
    ii = np.searchsorted(want, node_rows)
    C[1:], r[1:], v[1:] = Cw[ii], Rw[ii], Vw[ii]
    for aid, m in zip(aids, sel):
        if len(m):
            q = np.searchsorted(want, aid["sample"][m] - a)
            kn = aid["node"][m] - k0
            aid["dC"][m] = np.swapaxes(C[kn], -1, -2) @ Cw[q]
            # the velocity change, split into the specific-force part (which turns with the node's
            # attitude) and gravity and Coriolis over the time to the node
            tau = (p.imu_t_ns[aid["sample"][m]] / 1e9 - p.node_t[aid["node"][m]])[:, None]
            nodes, kn_u = np.unique(kn, return_inverse=True)  # gravity and Coriolis once per node
            gc = frames.gravity_ecef(r[nodes]) - 2.0 * np.cross(frames.earth_rate_ecef(), v[nodes])
            w = gc[kn_u.reshape(-1)] * tau
            aid["w"][m] = w
            aid["u"][m] = np.einsum("nji,nj->ni", C[kn], Vw[q] - v[kn] - w)
    return (C, r, v, x_node) if return_state else (C, r, v)


def segment_ends(p: Prepared, min_s: float, max_s: float) -> NDArray:
    """For every node ``k0``: the last node of a forward-filter segment that starts there, the
    first fix node at least ``min_s`` later, or the node ``max_s`` later."""
    N = len(p.node_t)
    t = p.node_t
    k_max = np.clip(np.searchsorted(t, t + max_s + 1e-9, side="right") - 1, np.arange(N) + 1, N - 1)
    is_fix = np.zeros(N, bool)
    if len(p.fixes["node"]):
        is_fix[p.fixes["node"]] = True
    fix_nodes = np.nonzero(is_fix)[0]
    if len(fix_nodes) == 0:
        return k_max
    k_min = np.searchsorted(t, t + min_s - 1e-9, side="left")
    j = np.searchsorted(fix_nodes, np.maximum(k_min, np.arange(N) + 1))
    nxt = np.where(j < len(fix_nodes), fix_nodes[np.minimum(j, len(fix_nodes) - 1)], N - 1)
    return np.minimum(nxt, k_max)


_FILTER_DONE, _FILTER_ITERATE, _FILTER_FIX, _FILTER_RESTART = 0, 1, 2, 3
"""What :func:`_filter_nodes` stopped at: the last node asked for done; an aid update that moved
the attitude too far for one iteration; a node with a fix; the attitude limit (restart)."""


def _aid_index(aid: dict | None, N: int) -> tuple[NDArray, NDArray] | None:
    """The aids of every node: ``(order, start)``, the aids of node ``k`` being
    ``order[start[k]:start[k + 1]]`` (in their own order)."""
    if aid is None:
        return None
    order = np.argsort(aid["node"], kind="stable")
    return order, np.searchsorted(aid["node"][order], np.arange(N + 1))


def _aid_rows(blocks: list, first: int, a: int, last: int, s: NDArray, k0: int):
    """The measurement rows of nodes ``first .. last`` (``blocks``: ``(node (n,), A (n, rows, D),
    b (n, rows))`` each), scaled by ``s`` and ordered by node (then block, then measurement):
    ``(a - k0, ptr, H, b)``, the rows of segment node ``j`` (node ``k0 + j``, from ``a`` on) being
    ``ptr[j - a + k0] .. ptr[j - a + k0 + 1]``."""
    D = len(s)
    Hs, bs, ns = [np.zeros((0, D))], [np.zeros(0)], [np.zeros(0, np.int64)]
    for node, A, b in blocks:
        m = node >= first
        if m.any():
            rows = A.shape[1]
            Hs.append((A[m] * s[None, None, :]).reshape(-1, D))
            bs.append(b[m].reshape(-1))
            ns.append(np.repeat(node[m], rows))
    node = np.concatenate(ns)
    order = np.argsort(node, kind="stable")
    ptr = np.searchsorted(node[order], np.arange(a, last + 2)).astype(np.int64)
    return a - k0, ptr, np.ascontiguousarray(np.concatenate(Hs)[order]), np.concatenate(bs)[order]


@numba.njit(cache=True)
def _inverse(A, nb):
    """``inv(A)``; quicker where ``A`` is block diagonal, a full ``nb x nb`` block then a
    diagonal (the between factor's ``A_j``: the IMU factor's rows, then the bias and auxiliary
    random walks)."""
    D = A.shape[0]
    for r in range(D):
        for c in range(D):
            if r != c and (r >= nb or c >= nb) and A[r, c] != 0.0:
                return np.ascontiguousarray(np.linalg.inv(A))
    out = np.zeros((D, D))
    out[:nb, :nb] = np.linalg.inv(A[:nb, :nb].copy())
    for r in range(nb, D):
        out[r, r] = 1.0 / A[r, r]
    return out


@numba.njit(cache=True)
def _spd_solve(S, B):
    """``S^-1 B`` for a symmetric positive-definite ``S`` (m, m) by Cholesky factorisation and
    substitution, row by row over the columns of ``B`` (m, n); ``np.linalg.solve`` if ``S`` is
    not positive definite. Quicker than LAPACK's general solver for the forward filter's small
    systems (m about 20)."""
    m = S.shape[0]
    L = np.zeros((m, m))
    for j in range(m):
        d = S[j, j]
        for k in range(j):
            d -= L[j, k] * L[j, k]
        if not d > 0.0:
            return np.linalg.solve(S, B)
        ljj = np.sqrt(d)
        L[j, j] = ljj
        for i in range(j + 1, m):
            e = S[i, j]
            for k in range(j):
                e -= L[i, k] * L[j, k]
            L[i, j] = e / ljj
    Y = B.copy()
    n = B.shape[1]
    for i in range(m):  # L Y = B
        for k in range(i):
            lik = L[i, k]
            for c in range(n):
                Y[i, c] -= lik * Y[k, c]
        for c in range(n):
            Y[i, c] /= L[i, i]
    for i in range(m - 1, -1, -1):  # L^T X = Y
        for k in range(i + 1, m):
            lki = L[k, i]
            for c in range(n):
                Y[i, c] -= lki * Y[k, c]
        for c in range(n):
            Y[i, c] /= L[i, i]
    return Y


@numba.njit(cache=True)
def _filter_nodes(j, j_last, dx, P, Ai, Aj, bb, j_first, ptr, H, b, has_fix, est, att_lim, s0, n):
    """The forward filter (:func:`forward_filter`) through segment nodes ``j .. j_last``:
    prediction, then one update with the node's aid rows ``H dx + b`` (row pointer ``ptr`` from
    node ``j_first``). ``dx``, ``P`` are updated in place and the estimates put in ``est``.

    Returns ``(j, code)``: ``(j_last + 1, _FILTER_DONE)``; or ``(j, _FILTER_ITERATE)`` with ``dx``,
    ``P`` the prediction at ``j`` (its update moved the attitude by 1e-4 rad or more: the caller
    iterates it with relinearised rows); ``(j, _FILTER_FIX)`` after node ``j``'s aid update (the
    caller tests and applies its fix); ``(j, _FILTER_RESTART)``, the attitude estimate at node
    ``j`` beyond ``att_lim`` (squared, scaled)."""
    D = dx.shape[0]
    x = dx.copy()
    Pc = P.copy()
    while j <= j_last:
        if j > 0:
            Ainv = _inverse(Aj[j - 1], 9)
            x = -(Ainv @ (Ai[j - 1] @ x + bb[j - 1]))
            T = Ainv @ Ai[j - 1]
            Pc = (T @ Pc) @ T.T + Ainv @ Ainv.T
        r0, r1 = ptr[j - j_first], ptr[j - j_first + 1]
        if r1 > r0:
            Hh = H[r0:r1]
            nu = -(b[r0:r1] + Hh @ x)
            HP = Hh @ Pc
            S = HP @ Hh.T + np.eye(r1 - r0)
            K = _spd_solve(S, HP).T.copy()
            dxk = K @ nu
            moved = 0.0
            for c in range(3):
                moved = max(moved, abs(dxk[c]))
            if moved * s0 >= 1e-4 and FILTER_IEKF_ITERATIONS > 1:
                dx[:] = x
                P[:, :] = Pc
                return j, _FILTER_ITERATE
            x = x + dxk
            IKH = np.eye(D) - K @ Hh
            Pc = IKH @ Pc @ IKH.T + K @ K.T
        if has_fix[j]:
            dx[:] = x
            P[:, :] = Pc
            return j, _FILTER_FIX
        est[j] = x
        if 0 < j < n - 1:
            a = 0.0
            for c in range(3):
                a = max(a, abs(x[c]))
            if a * a > att_lim:
                dx[:] = x
                P[:, :] = Pc
                return j, _FILTER_RESTART
        j += 1
    dx[:] = x
    P[:, :] = Pc
    return j, _FILTER_DONE


def _filter_breakdown(p: Prepared, k: int, k_end: int, between: tuple, Hs: NDArray, bs: NDArray, P: NDArray,
                      err: Exception) -> str:
    """The message of a forward filter that met non-finite numbers between nodes ``k`` and
    ``k_end``: where, and which of its inputs were not finite."""
    bad = [name for name, a in (("the IMU factors' rows of their first node", between[0]),
                                ("the IMU factors' rows of their second node", between[1]),
                                ("the IMU factors' residuals", between[2]), ("the aid rows", Hs),
                                ("the aid residuals", bs), ("the covariance", P)) if not np.all(np.isfinite(a))]
    t_a, t_b = float(p.node_t[k]), float(p.node_t[min(k_end, len(p.node_t) - 1)])
    return (f"the forward filter (the initial guess) met non-finite numbers between nodes {k} and {k_end} "
            f"(t = {t_a:.3f} to {t_b:.3f} s; {'non-finite: ' + ', '.join(bad) if bad else 'its inputs are finite'}; "
            f"{type(err).__name__}: {err}); this is a fault of the smoother, please report it with the log; a "
            f"shorter smoother.node_interval_s (--node-interval) may avoid it")


def forward_filter(p: Prepared, L: Layout, cfg: SmootherConfig) -> dict:
    """A forward Kalman filter over the smoother's own factors: the starting point of the
    optimisation and the statistical test of every fix.

    The voyage is cut into segments that end at fixes (at least ``FILTER_MIN_SEGMENT_S`` long, at
    most ``FILTER_MAX_SEGMENT_S``). In each, the raw increments are dead-reckoned from the filtered
    state at its start, with the estimated IMU errors removed; the between-node factors and the
    measurement rows are linearised about that track, and a Kalman filter in the solver's scaled
    coordinates runs through the nodes (prediction ``dx_j = -A_j^-1 (A_i dx_i + b)``, covariance
    ``A_j^-1 (A_i P A_i^T + I) A_j^-T``, updates with the whitened rows). Each fix is tested
    before it is used: its horizontal innovation against the 2-dof chi-square quantile at
    ``reject_probability`` and, separately, its vertical one against the 1-dof quantile, so an
    inconsistent altitude never costs the fix its horizontal position. The next segment starts
    from the corrected state, so the track follows the fixes however far free dead reckoning
    would drift (a tactical-grade IMU, hundreds of kilometres in an hour).

    Returns
    -------
    dict with ``x`` (a :class:`State` at every node: the filtered estimates), ``fix_h_ok``,
    ``fix_v_ok`` (per fix), ``fix_chi2_h``, ``fix_chi2_v`` (the innovation statistics).
    """

    N, D, s = len(p.node_t), L.D, L.scale
    fx = p.fixes
    nf = len(fx["node"])
    ok_h, ok_v = np.ones(nf, bool), np.ones(nf, bool)
    c2h, c2v = np.full(nf, np.nan), np.full(nf, np.nan)
    thr_h, thr_v = chi2_ppf(cfg.reject_probability, 2), chi2_ppf(cfg.reject_probability, 1)
    C = np.zeros((N, 3, 3))
    r = np.zeros((N, 3))
    v = np.zeros((N, 3))
    z = np.zeros((N, L.nz))
    aux = np.zeros((N, L.n_aux))
    ones = {"fix": np.ones(nf), "head": np.ones(len(p.headm["node"])) if p.headm else np.zeros(0),
            "log": np.ones(len(p.logm["node"])) if p.logm else np.zeros(0)}
    # the prior of the first node, in scaled coordinates
    z0 = np.asarray(p.x0.get("z", np.zeros(L.nz)), float)  # a fixed-lag window carries them on
    aux0 = np.asarray(p.x0.get("aux", np.zeros(L.n_aux)), float)
    x0 = State(p.x0["C"][None], p.x0["r"][None], p.x0["v"][None], z0[None], aux0[None])
    _, _, (A0,), b0 = prior_block(p, L, x0)
    A0s = A0[0] * s[None, :]
    Pk = np.linalg.pinv(A0s.T @ A0s) if p.start is not None else np.linalg.inv(A0s.T @ A0s)
    Ck, rk, vk, zk, auxk = p.x0["C"], p.x0["r"], p.x0["v"], z0, aux0
    all_fix = np.ones(nf, bool)
    streak = streak_v = 0
    reinit: list[int] = []
    reinit_v: list[int] = []
    ends = segment_ends(p, FILTER_MIN_SEGMENT_S, FILTER_MAX_SEGMENT_S)
    att_lim = (FILTER_RELINEARISE_ATT_RAD / s[0]) ** 2
    k0, seg = 0, 0
    fix_node_set = np.unique(fx["node"]) if nf else np.zeros(0, int)
    aid_index = [_aid_index(aid, N) for aid in (p.headm, p.logm)]

    def _fix_update(dx: NDArray, P: NDArray, H: NDArray, bb: NDArray, fi: int):
        """Test fix ``fi`` (whitened rows ``H dx + bb``) against the filter, and update with the
        rows that pass: ``(dx, P)`` after it."""
        nonlocal streak, streak_v
        nu = -(bb + H @ dx)
        S = H @ P @ H.T + np.eye(3)
        # rows 0, 1 are the horizontal residual alone (lower-triangular whitening)
        ch = float(nu[:2] @ np.linalg.solve(S[:2, :2], nu[:2]))
        cv = float(nu[2] ** 2 / S[2, 2])
        c2h[fi], c2v[fi] = ch, cv
        ok_h[fi] = ch <= thr_h
        if not ok_h[fi]:
            streak += 1
            if streak >= 2:
                # two fixes in a row refuse the filter: the filter, not the fixes, is
                # wrong. Inflate its covariance until this fix fits, and go on from it.
                P = P * (ch / thr_h)
                S = H @ P @ H.T + np.eye(3)
                ok_h[fi] = True
                reinit.append(fi)
        else:
            streak = 0
        if cfg.coarse_gate_m:
            Lc = np.linalg.cholesky(fmeas.ENU_TO_NED @ fx["cov"][fi] @ fmeas.ENU_TO_NED)
            ok_h[fi] &= float(np.hypot(*(Lc @ nu)[:2])) <= cfg.coarse_gate_m
        ok_v[fi] = cv <= thr_v and bool(fx["use_v"][fi])
        if fx["use_v"][fi] and ok_h[fi]:
            if not ok_v[fi]:
                streak_v += 1
                if streak_v >= 2:
                    # the same for the vertical channel: without a height reference (a land
                    # vehicle) nothing else would ever bring it back to the fixes
                    P = P * (cv / thr_v)
                    ok_v[fi] = True
                    reinit_v.append(fi)
            else:
                streak_v = 0
        rows = np.nonzero([ok_h[fi], ok_h[fi], ok_h[fi] and ok_v[fi]])[0]
        if len(rows) == 0:
            return dx, P
        Hm, bm = H[rows], bb[rows]
        nu = -(bm + Hm @ dx)
        S = Hm @ P @ Hm.T + np.eye(len(rows))
        K = np.linalg.solve(S, Hm @ P).T
        dx = dx + K @ nu
        IKH = np.eye(D) - K @ Hm
        return dx, IKH @ P @ IKH.T + K @ K.T

    while k0 < N - 1:
        k1 = int(ends[k0])
        b6 = L.H_b @ zk
        n = k1 - k0 + 1
        # the segment's dead-reckoned track and its linearised rows, built chunk by chunk (to each
        # fix node in turn) as the filter reaches them: a restart at a fix then costs no dead
        # reckoning of the rest of the segment. Each chunk continues the one before exactly.
        xs = State(np.empty((n, 3, 3)), np.empty((n, 3)), np.empty((n, 3)), np.repeat(zk[None], n, 0),
                   np.repeat(auxk[None], n, 0))
        xs.C[0], xs.r[0], xs.v[0] = Ck, rk, vk
        between = (np.empty((n - 1, D, D)), np.empty((n - 1, D, D)), np.empty((n - 1, D)))
        fix_meas: dict[int, list] = {}  # node -> [(H, b, fix index)], scaled coordinates
        has_fix = np.zeros(n, bool)
        aid_rows: list = []  # per chunk: (first node of the segment it holds rows of, row pointer, H, b)
        cuts = fix_node_set[(fix_node_set > k0) & (fix_node_set < k1)]
        chunk_ends = list(np.r_[cuts, k1].astype(int))
        kstate = None

        def build(a: int, b: int) -> None:
            """Dead-reckon nodes ``a .. b`` of the segment on from node ``a`` and linearise their
            rows: the between factors, and the measurement rows of nodes ``a + 1 .. b`` (and of
            ``a`` at the start of the voyage; else node ``a``'s were used at the end of the previous
            segment or chunk), the aids' in node order (:func:`_aid_rows`), the fixes' apart."""
            nonlocal kstate
            ja, jb = a - k0, b - k0
            Cs, rs, vs, kstate = dead_reckon(p, L, xs.C[ja], xs.r[ja], xs.v[ja], b6, auxk, a, b, (p.headm, p.logm),
                                             state=kstate, return_state=True, aid_index=aid_index)
            xs.C[ja:jb + 1], xs.r[ja:jb + 1], xs.v[ja:jb + 1] = Cs, rs, vs
            blocks = residual_blocks(p, L, xs.sub(ja, jb + 1), ones["fix"], ones["head"], ones["log"], all_fix, a,
                                     b + 1, bhi=b, xoff=a, with_prior=False)
            first = a if (seg == 0 and a == k0) else a + 1
            aid_blocks = []
            for kind, keys, As, bb in blocks:
                if kind == "between":
                    between[0][ja:jb] = As[0] * s[None, None, :]
                    between[1][ja:jb] = As[1] * s[None, None, :]
                    between[2][ja:jb] = bb
                elif kind == "fix":
                    fix_rows = np.nonzero((fx["node"] >= a) & (fx["node"] <= b))[0]
                    for q in range(len(keys)):
                        kk = int(keys[q, 0])
                        if kk >= first:
                            fix_meas.setdefault(kk, []).append((As[0][q] * s[None, :], bb[q], int(fix_rows[q])))
                            has_fix[kk - k0] = True
                else:
                    aid_blocks.append((keys[:, 0], As[0], bb))
            aid_rows.append(_aid_rows(aid_blocks, first, a, b, s, k0))

        def iterated_update(j: int, k: int, dx_pred: NDArray, P_pred: NDArray):
            """The aids of node ``k`` (segment node ``j``) as one iterated update from the
            prediction, relinearised at the corrected state while the attitude correction is large
            (a start after a gap is degrees off)."""
            j_first, ptr, Hs, bs = aid_rows[-1]
            H, bb = Hs[ptr[j - j_first]:ptr[j - j_first + 1]], bs[ptr[j - j_first]:ptr[j - j_first + 1]]
            dx = dx_pred
            for it in range(FILTER_IEKF_ITERATIONS):
                nu = -(bb + H @ (dx_pred - dx)) if it else -(bb + H @ dx_pred)
                S = H @ P_pred @ H.T + np.eye(len(bb))
                K = np.linalg.solve(S, H @ P_pred).T
                dx_new = dx_pred + K @ nu
                moved = float(np.max(np.abs((dx_new - dx)[0:3])) * s[0])
                dx = dx_new
                if moved < 1e-4 or it == FILTER_IEKF_ITERATIONS - 1:
                    break
                xn = xs.sub(j, j + 1).retract((dx * s)[None], L)
                blk = residual_blocks(p, L, xn, ones["fix"], ones["head"], ones["log"], all_fix, k, k + 1,
                                      bhi=k, xoff=k, with_prior=False)
                rows = [(As[0][q] * s[None, :], bq[q]) for kind, keys, As, bq in blk if kind != "fix"
                        for q in range(len(keys))]
                H = np.vstack([r_[0] for r_ in rows])
                bb = np.concatenate([r_[1] for r_ in rows])
            IKH = np.eye(D) - K @ H
            return dx, IKH @ P_pred @ IKH.T + K @ K.T

        built = int(chunk_ends.pop(0))
        build(k0, built)
        dx = np.zeros(D)
        P = np.array(Pk, float, order="C")
        est = np.zeros((n, D))
        j = 0
        restart = False
        while j < n:
            k = k0 + j
            if k > built:
                b_end = int(chunk_ends.pop(0))
                build(built, b_end)
                built = b_end
            # through the nodes of the chunk in numba, back here at a fix, a large attitude
            # correction (to iterate with relinearised rows) or the attitude limit
            j_first, ptr, Hs, bs = aid_rows[-1]
            try:
                j, code = _filter_nodes(j, built - k0, dx, P, between[0], between[1], between[2], j_first, ptr, Hs,
                                        bs, has_fix, est, att_lim, float(s[0]), n)
            except (np.linalg.LinAlgError, ZeroDivisionError) as e:
                raise SmootherError(_filter_breakdown(p, k, k0 + built - k0, between, Hs, bs, P, e)) from None
            if code == _FILTER_DONE:
                continue
            if code == _FILTER_RESTART:
                restart = True
            else:
                if code == _FILTER_ITERATE:
                    dx[:], P[:] = iterated_update(j, k0 + j, dx.copy(), P.copy())
                dxn, Pn = dx.copy(), P.copy()
                for H, bb, fi in fix_meas.get(k0 + j, []):
                    dxn, Pn = _fix_update(dxn, Pn, H, bb, fi)
                dx[:], P[:] = dxn, Pn
                est[j] = dx
                restart = 0 < j < n - 1 and np.max(np.abs(dx[0:3])) ** 2 > att_lim
            if restart:
                # the attitude has moved too far from the dead-reckoned track (after a gap, from a
                # poor start) for the linearisation to hold: restart the dead reckoning from here
                k1, n = k0 + j, j + 1
                xs, est = xs.sub(0, n), est[:n]
                break
            j += 1
        xc = xs.retract(est * s[None, :], L)
        sl = slice(k0, k1 + 1)
        C[sl], r[sl], v[sl], z[sl], aux[sl] = xc.C, xc.r, xc.v, xc.z, xc.aux
        Ck, rk, vk, zk, auxk = xc.C[-1], xc.r[-1], xc.v[-1], xc.z[-1], xc.aux[-1]
        Pk = 0.5 * (P + P.T)
        k0, seg = k1, seg + 1
    if N == 1:
        C[0], r[0], v[0] = p.x0["C"], p.x0["r"], p.x0["v"]
    return {"x": State(C, r, v, z, aux), "fix_h_ok": ok_h, "fix_v_ok": ok_v, "fix_chi2_h": c2h, "fix_chi2_v": c2v,
            "reinitialised_at": reinit, "vertical_reinitialised_at": reinit_v}

# ----------------------------------------------------------------------------- the graph
class Layout:
    """Where each unknown sits in a node's tangent vector, and its natural scale.

    ``[dtheta (3), dr_e (3), dv_e (3) | accel bias state | gyro bias state | aux]``, where ``aux``
    holds random-walk states: ``[c_e (3), k_log]`` when a log is used, then the sea-surface height
    above the ellipsoid ``h_sea`` (m), then the scale-factor errors ``[gyro (3), accel (3)]``
    (dimensionless) when they are estimated.
    """

    def __init__(self, p: Prepared) -> None:
        self.ma, self.mg = p.acc_proc.dim, p.gyr_proc.dim
        self.za = slice(9, 9 + self.ma)
        self.zg = slice(9 + self.ma, 9 + self.ma + self.mg)
        self.nz = self.ma + self.mg
        cfg = p.cfg
        names, scale, prior, rw = [], [], [], []
        if p.use_aux:
            names += ["current_x", "current_y", "current_z", "log_scale"]
            scale += [1e-2, 1e-2, 1e-2, 1e-4]
            prior += [cfg.current_sigma_mps] * 3 + [cfg.log_scale_sigma_ppm * PPM]
            rw += [cfg.current_rw_mps_rth / 60.0] * 3 + [LOG_SCALE_RW_RTS]
        self.log_cols = slice(0, 4) if p.use_aux else None
        self.hs = len(names)
        names.append("sea_surface_height")
        scale.append(1.0)
        prior.append(cfg.sea_surface_sigma_m)
        rw.append(cfg.sea_surface_rw_m_rth / 60.0)
        self.sf = None
        if p.sf_prior is not None:
            g, a = p.sf_prior
            c = len(names)
            self.sf = slice(9 + self.nz + c, 9 + self.nz + c + 6)
            self.sf_g_cols, self.sf_a_cols = slice(c, c + 3), slice(c + 3, c + 6)
            names += [f"gyro_sf_{c}" for c in "xyz"] + [f"accel_sf_{c}" for c in "xyz"]
            scale += [1e-6] * 6
            prior += list(g) + list(a)
            rw += [max(q * SF_RW_FRACTION, 1e-15) for q in list(g) + list(a)]
        self.aux_names = names
        self.n_aux = len(names)
        self.aux = slice(9 + self.nz, 9 + self.nz + self.n_aux)
        self.aux_prior_sigma = np.array(prior, float)
        self.aux_rw_rts = np.array(rw, float)
        self.D = 9 + self.nz + self.n_aux
        sc = np.ones(self.D)
        sc[0:3], sc[3:6], sc[6:9] = 1e-5, 1.0, 1e-2
        sc[self.za] = 1e-5
        sc[self.zg] = 1e-8
        sc[self.aux] = scale
        self.scale = sc
        self.H_b = np.zeros((6, self.nz))  # bias [accel, gyro] from z
        self.H_b[0:3, 0:self.ma] = p.acc_proc.H
        self.H_b[3:6, self.ma:] = p.gyr_proc.H


@dataclass
class State:
    """The smoother's state at every node: ``C`` (N, 3, 3) IMU-to-ECEF attitude, ``r``, ``v``
    (N, 3) ECEF position (m) and velocity (m/s), ``z`` (N, nz) bias states, ``aux`` (N, n_aux)
    auxiliary states (:class:`Layout`)."""

    C: NDArray
    r: NDArray
    v: NDArray
    z: NDArray
    aux: NDArray

    def retract(self, d: NDArray, L: Layout) -> State:
        return State(self.C @ exp_so3(d[:, 0:3]), self.r + d[:, 3:6], self.v + d[:, 6:9],
                     self.z + d[:, L.za.start:L.zg.stop], self.aux + d[:, L.aux])

    def retract_range(self, d: NDArray, L: Layout, lo: int) -> State:
        """A copy with the steps ``d`` (for nodes ``lo, lo + 1, ...``) applied."""
        hi = lo + len(d)
        part = self.sub(lo, hi).retract(d, L)
        out = State(self.C.copy(), self.r.copy(), self.v.copy(), self.z.copy(), self.aux.copy())
        out.C[lo:hi], out.r[lo:hi], out.v[lo:hi], out.z[lo:hi], out.aux[lo:hi] = part.C, part.r, part.v, part.z, part.aux
        return out

    def sub(self, a: int, b: int) -> State:
        return State(self.C[a:b], self.r[a:b], self.v[a:b], self.z[a:b], self.aux[a:b])


class _ShiftedArray:
    def __init__(self, a: NDArray, off: int) -> None:
        self.a, self.off = a, off

    def __getitem__(self, idx):
        if isinstance(idx, tuple):
            return self.a[(np.asarray(idx[0]) - self.off,) + idx[1:]]
        return self.a[np.asarray(idx) - self.off]


def _node_rows(x, a: int, b: int) -> "State":
    """Nodes ``a .. b - 1`` of a :class:`State` or a :class:`_Shifted` one, as views."""
    if isinstance(x, _Shifted):
        o = x.C.off
        return State(x.C.a[a - o:b - o], x.r.a[a - o:b - o], x.v.a[a - o:b - o], x.z.a[a - o:b - o],
                     x.aux.a[a - o:b - o])
    return x.sub(a, b)


class _Shifted:
    """A view of a state that holds nodes ``off, off + 1, ...`` indexed by global node number."""

    def __init__(self, x: State, off: int) -> None:
        for name in ("C", "r", "v", "z", "aux"):
            setattr(self, name, _ShiftedArray(getattr(x, name), off))


def node_local(L: Layout, x, k: int, x_lin, k_lin: int = 0) -> NDArray:
    """``x (-) x_lin`` of node ``k`` of ``x`` against node ``k_lin`` of ``x_lin``: rotation (body
    axes, rad), position, velocity, bias and auxiliary states (natural units)."""
    d = np.zeros(L.D)
    d[0:3] = log_so3(x_lin.C[k_lin].T @ x.C[k])
    d[3:6] = x.r[k] - x_lin.r[k_lin]
    d[6:9] = x.v[k] - x_lin.v[k_lin]
    d[L.za.start:L.zg.stop] = x.z[k] - x_lin.z[k_lin]
    if L.aux.stop > L.aux.start:
        d[L.aux] = x.aux[k] - x_lin.aux[k_lin]
    return d


def carried_prior_block(p: Prepared, L: Layout, x: State):
    """A fixed-lag window's first-node prior: the marginal ``| A (x (-) x_lin) - b |`` of the
    voyage before the window (``p.start["prior"]``, natural units), carried over from the window
    before (:mod:`.streaming`)."""
    A, b, xl = p.start["prior"]
    x_lin = State(np.asarray(xl["C"])[None], np.asarray(xl["r"])[None], np.asarray(xl["v"])[None],
                  np.asarray(xl["z"])[None], np.asarray(xl["aux"])[None])
    res = A @ node_local(L, x, 0, x_lin) - b
    return ("prior", np.array([[0]]), [np.asarray(A)[None]], res[None])


def prior_block(p: Prepared, L: Layout, x: State):
    """The prior of the first node: attitude (level and heading, in the level frame), position,
    velocity about the initial state; the bias and auxiliary states about zero. In a fixed-lag
    window of a streamed smooth, the marginal prior carried over (:func:`carried_prior_block`)."""
    if p.start is not None:
        return carried_prior_block(p, L, x)
    d = np.zeros(L.D)
    d[0:3] = log_so3(p.x0["C"].T @ x.C[0])
    d[3:6] = x.r[0] - p.x0["r"]
    d[6:9] = x.v[0] - p.x0["v"]
    d[9:9 + L.nz] = x.z[0]
    d[L.aux] = x.aux[0]
    lat, lon, _ = frames.lla_from_ecef(p.x0["r"])
    C_nb = frames.C_en(lat, lon).T @ p.x0["C"]
    sig = np.ones(L.D)
    sig[0:9] = p.prior_sigma_nav
    sig[9:9 + L.ma] = p.acc_proc.prior_sigma()
    sig[9 + L.ma:9 + L.nz] = p.gyr_proc.prior_sigma()
    sig[L.aux] = L.aux_prior_sigma
    A = np.diag(1.0 / sig)
    # rotation prior expressed in the nav frame: phi_n = C_nb dtheta_b
    A[0:3, 0:3] = np.diag(1.0 / p.prior_sigma_nav[0:3]) @ C_nb
    return ("prior", np.array([[0]]), [A[None]], (A @ d)[None])


def body_attitude(p: Prepared, x: State, k: NDArray) -> NDArray:
    """Hull attitude C_eb at nodes ``k`` (the state holds the IMU's; a rotating IMU turns)."""
    return x.C[k] if p.C_sb is None else x.C[k] @ p.C_sb[k]


def to_state_tangent(p: Prepared, J: NDArray, k: NDArray) -> NDArray:
    """Jacobian columns for the hull attitude -> for the IMU attitude state (in place)."""
    if p.C_sb is not None:
        J[:, :, 0:3] = J[:, :, 0:3] @ np.swapaxes(p.C_sb[k], -1, -2)
    return J


def effective_bias(p: Prepared, L: Layout, x: State, i: NDArray):
    """Per factor: the IMU error seen as a bias, [accel, gyro] (m/s^2, rad/s), and its Jacobians
    with respect to the scale-factor states (the factor's mean input times the error)."""
    b6 = x.z[i] @ L.H_b.T
    if L.sf is None:
        return b6, None
    f_mean, w_mean = p.mean_input[i, 0:3], p.mean_input[i, 3:6]
    sf = x.aux[i]
    b6 = b6 + np.hstack([f_mean * sf[:, L.sf_a_cols], w_mean * sf[:, L.sf_g_cols]])
    dsf = np.zeros((len(i), 6, 6))
    dsf[:, 3 + np.arange(3), np.arange(3)] = w_mean  # gyro SF first in the aux block
    dsf[:, np.arange(3), 3 + np.arange(3)] = f_mean
    return b6, dsf


@numba.njit(cache=True)
def _fill_between(W, Ji, Jj, Jb, res, H_b, dsf, has_sf, sf0, dz_i, dz_j, r_z, inv_sq, r_aux, aux0, Ai, Aj, bb):
    """The between block's rows, in one pass: the whitened IMU rows ``W [J_i | J_b H_b | J_b dsf]``,
    ``W J_j`` and ``W res`` (rows 0-8), the bias transitions (diagonals ``dz_i``, ``dz_j``,
    residual ``r_z``: rows and columns ``9 ..``) and the auxiliary random walks (``-+inv_sq``,
    residual ``r_aux``, columns from ``aux0``), into ``Ai``, ``Aj``, ``bb``: every entry is
    written (the structural zeros too), so they may come uninitialised or from an earlier call."""
    n = W.shape[0]
    nz = H_b.shape[1]
    na = inv_sq.shape[1]
    D = Ai.shape[2]
    wjb = np.empty(6)
    for q in range(n):
        for r in range(Ai.shape[1]):
            for c in range(D):
                Ai[q, r, c] = 0.0
                Aj[q, r, c] = 0.0
            bb[q, r] = 0.0
        for r in range(9):
            for c in range(9):
                si = 0.0
                sj = 0.0
                for e in range(9):
                    w = W[q, r, e]
                    si += w * Ji[q, e, c]
                    sj += w * Jj[q, e, c]
                Ai[q, r, c] = si
                Aj[q, r, c] = sj
            sb = 0.0
            for e in range(9):
                sb += W[q, r, e] * res[q, e]
            bb[q, r] = sb
            for c in range(6):
                sb = 0.0
                for e in range(9):
                    sb += W[q, r, e] * Jb[q, e, c]
                wjb[c] = sb
            for c in range(nz):
                sb = 0.0
                for e in range(6):
                    sb += wjb[e] * H_b[e, c]
                Ai[q, r, 9 + c] = sb
            if has_sf:
                for c in range(6):
                    sb = 0.0
                    for e in range(6):
                        sb += wjb[e] * dsf[q, e, c]
                    Ai[q, r, sf0 + c] = sb
        for t in range(nz):
            Ai[q, 9 + t, 9 + t] = dz_i[q, t]
            Aj[q, 9 + t, 9 + t] = dz_j[q, t]
            bb[q, 9 + t] = r_z[q, t]
        for t in range(na):
            Ai[q, 9 + nz + t, aux0 + t] = -inv_sq[q, t]
            Aj[q, 9 + nz + t, aux0 + t] = inv_sq[q, t]
            bb[q, 9 + nz + t] = r_aux[q, t]


BLOCK_KINDS = ("between", "prior", "height", "fix", "heading", "log", "current_level", "zupt")
"""The kinds of :func:`residual_blocks`, in the order it lists them."""

AID_KINDS = ("heading", "log")
"""The blocks :meth:`RawImuProblem.blocks` makes afresh with their weights at every call."""

KEPT_KINDS = tuple(k for k in BLOCK_KINDS if k not in AID_KINDS)
"""The blocks :meth:`RawImuProblem.blocks` keeps, unweighted, for the last whole-voyage state."""


def residual_blocks(p: Prepared, L: Layout, x: State, fix_w: NDArray, head_w: NDArray, log_w: NDArray,
                    fix_active: NDArray, lo: int = 0, hi: int | None = None, prior: Any = None,
                    bhi: int | None = None, xoff: int = 0, with_prior: bool = True, kinds=None,
                    between_out: tuple | None = None):
    """All whitened residual blocks: measurements of nodes ``[lo, hi)`` and the between-node
    factors ``k -> k + 1`` for ``k`` in ``[lo, bhi)`` (default ``hi - 1``). A list of
    ``(kind, keys, A-list, b)`` tuples, vectorised: keys (n, k) node indices, A list of
    (n, rows, D), b (n, rows), in the order of :data:`BLOCK_KINDS`. ``x`` holds every node, or
    the nodes from ``xoff`` on. ``kinds`` (a collection of :data:`BLOCK_KINDS`, optional): only
    the blocks of those kinds (the same arrays as in the full list). ``between_out``: arrays
    ``(A_i, A_j, b)`` no longer used, which the between block is written into when their shapes
    fit (else it gets new ones)."""
    N = len(p.node_t) if hi is None else hi
    if xoff:
        x = _Shifted(x, xoff)
    want = (lambda kind: True) if kinds is None else (lambda kind: kind in kinds)
    out = []
    i = np.arange(lo, N - 1 if bhi is None else bhi)
    if len(i) and want("between"):
        a, b = int(i[0]), int(i[-1]) + 1  # i is a range: views of the factors' and the nodes' arrays
        pre = fimu.Preintegrated(p.pre.dt_s[a:b], p.pre.dR[a:b], p.pre.dP_m[a:b], p.pre.dV_mps[a:b],
                                 p.pre.H_bias[a:b], p.pre.cov[a:b], p.pre.bias_hat)
        b6, dsf = effective_bias(p, L, x, i)
        xi, xj = _node_rows(x, a, b), _node_rows(x, a + 1, b + 1)
        res, Ji, Jj, Jb = fimu.imu_residuals_kernel(pre, xi.C, xi.r, xi.v, xj.C, xj.r, xj.v, b6)
        n = len(i)
        if between_out is not None and between_out[0].shape == (n, L.D, L.D):
            Ai, Aj, bb = between_out  # overwritten (fresh pages of a voyage's rows cost more than their arithmetic)
        else:
            Ai, Aj, bb = np.empty((n, L.D, L.D)), np.empty((n, L.D, L.D)), np.empty((n, L.D))
        dt = pre.dt_s
        za_i, zg_i = xi.z[:, :L.ma], xi.z[:, L.ma:]
        za_j, zg_j = xj.z[:, :L.ma], xj.z[:, L.ma:]
        ra, dia, dja = fbias.bias_residuals(p.acc_proc, za_i, za_j, dt)
        rg, dig, djg = fbias.bias_residuals(p.gyr_proc, zg_i, zg_j, dt)
        # the auxiliary states: random walks
        sq = L.aux_rw_rts[None, :] * np.sqrt(dt)[:, None]
        _fill_between(p.pre_whiten[a:b], Ji, Jj, Jb, res, L.H_b, dsf if dsf is not None else np.zeros((1, 6, 6)),
                      dsf is not None, L.sf.start if L.sf is not None else 0, np.hstack([dia, dig]),
                      np.hstack([dja, djg]), np.hstack([ra, rg]), 1.0 / sq, (xj.aux - xi.aux) / sq,
                      L.aux.start, Ai, Aj, bb)
        out.append(("between", np.stack([i, i + 1], 1), [Ai, Aj], bb))
    nodes = np.arange(lo, N)
    geo: list = []

    def node_geodetic():
        """Geodetic latitude, longitude (rad), height (m) and C_ne of the nodes ``[lo, N)``, once."""
        if not geo:
            lat, lon, h = frames.lla_from_ecef(x.r[nodes])
            geo.extend([lat, lon, h, None])
        return geo

    def node_C_ne():
        g = node_geodetic()
        if g[3] is None:
            g[3] = np.swapaxes(frames.C_en(g[0], g[1]), -1, -2)
        return g[3]

    # prior on the first node (batch) or the marginal from the fixed-lag window
    if lo == 0 and prior is None and with_prior and want("prior"):
        out.append(prior_block(p, L, x))
    elif prior is not None and with_prior and want("prior"):
        out.append(prior(x))
    # height: sea level (the sea-surface state) or minus a depth-gauge depth
    hm = p.heightm
    m = (hm["node"] >= lo) & (hm["node"] < N)
    if m.any() and want("height"):
        k = hm["node"][m]
        lat, lon, h = node_geodetic()[:3]
        res, J = fmeas.height(x.r[k] - 0.0, hm["z"][m] + x.aux[k][:, L.hs], hm["sigma"][m],
                              lla=(lat[k - lo], lon[k - lo], h[k - lo]))
        A = _pad(J, L, 0)
        A[:, 0, L.aux.start + L.hs] = -1.0 / hm["sigma"][m]
        out.append(("height", k[:, None], [A], res))
    # fixes (the vertical row only where the fix's altitude is used)
    fx = p.fixes
    m = (fx["node"] >= lo) & (fx["node"] < N) & fix_active if len(fx["node"]) else np.zeros(0, bool)
    if m.any() and want("fix"):
        k = fx["node"][m]
        res, J = fmeas.position_fix(body_attitude(p, x, k), x.r[k], fx["r_e"][m], fx["lat"][m], fx["lon"][m], fx["cov"][m],
                                    np.asarray(p.cfg.lever_arm_b_m, float), x.v[k], fx["dt_s"][m])
        J = to_state_tangent(p, J, k)
        w = np.sqrt(fix_w[m])[:, None] * np.c_[np.ones((len(k), 2)), fx["use_v"][m]]
        out.append(("fix", k[:, None], [_pad(J * w[:, :, None], L, 0)], res * w))
    hd = p.headm
    if hd is not None and want("heading"):
        m = (hd["node"] >= lo) & (hd["node"] < N)
        if m.any():
            k = hd["node"][m]
            ia, M, iM = _aid_offsets(hd, np.flatnonzero(m))
            C_all, _, _, off = _node_arrays(x)
            A, res = np.empty((len(ia), 1, L.D)), np.empty((len(ia), 1))
            _heading_block(C_all, off, hd["node"], ia, M, iM, node_C_ne(), lo, hd["z"], hd["sigma"],
                           np.sqrt(head_w), A, res)
            out.append(("heading", k[:, None], [A], res))
    lg = p.logm
    if lg is not None and want("log"):
        m = (lg["node"] >= lo) & (lg["node"] < N)
        if m.any():
            k = lg["node"][m]
            ia, M, iM = _aid_offsets(lg, np.flatnonzero(m))
            C_all, v_all, aux_all, off = _node_arrays(x)
            A, res = np.empty((len(ia), 1, L.D)), np.empty((len(ia), 1))
            _log_block(C_all, v_all, aux_all[:, L.log_cols], off, lg["node"], ia, M, iM, lg["u"], lg["w"], lg["z"],
                       lg["sigma"], np.ascontiguousarray(lg["axis"], np.int64), bool(lg["through_water"]),
                       np.sqrt(log_w), L.aux.start, A, res)
            out.append(("log", k[:, None], [A], res))
    if p.use_aux and want("current_level"):
        lat, lon = node_geodetic()[:2]
        up = frames.up_ecef(lat, lon)
        res = (np.sum(up * x.aux[nodes][:, 0:3], axis=1) / 1e-3)[:, None]
        A = np.zeros((len(nodes), 1, L.D))
        A[:, 0, L.aux.start:L.aux.start + 3] = up / 1e-3
        out.append(("current_level", nodes[:, None], [A], res))
    z = p.zupt_nodes[(p.zupt_nodes >= lo) & (p.zupt_nodes < N)]
    if len(z) and want("zupt"):
        res, J = fmeas.zero_velocity(x.v[z], p.cfg.zupt_sigma_mps)
        out.append(("zupt", z[:, None], [_pad(J, L, 0)], res))
    return out


def _pad(J: NDArray, L: Layout, col: int) -> NDArray:
    A = np.zeros((J.shape[0], J.shape[1], L.D))
    A[:, :, col:col + J.shape[2]] = J
    return A

def measurement_norms(p: Prepared, x: State, kind: str, m: NDArray) -> NDArray:
    """Unweighted whitened residual norms of the selected fixes, heading or log measurements."""
    if kind == "fix":
        fx = p.fixes
        k = fx["node"][m]
        res, _ = fmeas.position_fix(body_attitude(p, x, k), x.r[k], fx["r_e"][m], fx["lat"][m], fx["lon"][m], fx["cov"][m],
                                    np.asarray(p.cfg.lever_arm_b_m, float), x.v[k], fx["dt_s"][m])
        res = res * np.c_[np.ones((len(k), 2)), fx["use_v"][m]]
    elif kind in ("heading", "log"):
        # the rows of residual_blocks (_heading_block, _log_block) at unit weight; their Jacobian
        # rows go to a small scratch array
        aid = p.headm if kind == "heading" else p.logm
        ia, M, iM = _aid_offsets(aid, np.flatnonzero(m) if np.asarray(m).dtype == bool else np.asarray(m))
        C_all, v_all, aux_all, off = _node_arrays(x)
        res, scratch, ones = np.empty((len(ia), 1)), np.empty((len(ia), 1, 13)), np.ones(len(aid["node"]))
        if kind == "heading":
            rr = x.r.a if isinstance(x.r, _ShiftedArray) else x.r
            lat, lon, _ = frames.lla_from_ecef(rr)
            _heading_block(C_all, off, aid["node"], ia, M, iM, np.swapaxes(frames.C_en(lat, lon), -1, -2), off,
                           aid["z"], aid["sigma"], ones, scratch, res)
        else:
            _log_block(C_all, v_all, aux_all[:, 0:4], off, aid["node"], ia, M, iM, aid["u"], aid["w"], aid["z"],
                       aid["sigma"], np.ascontiguousarray(aid["axis"], np.int64), bool(aid["through_water"]), ones, 9,
                       scratch, res)
    else:
        raise ValueError(f"measurement_norms: unknown kind {kind!r}")
    return np.linalg.norm(res, axis=1)


class Weights:
    """Robust (IRLS) weights of the fixes, heading and log measurements."""

    def __init__(self, p: Prepared) -> None:
        self.fix = np.ones(len(p.fixes["node"]))
        self.head = np.ones(len(p.headm["node"])) if p.headm else np.zeros(0)
        self.log = np.ones(len(p.logm["node"])) if p.logm else np.zeros(0)

    def update(self, p: Prepared, L: Layout, x: State, cfg: SmootherConfig, lo: int = 0, hi: int | None = None) -> None:
        """Recompute the weights of the measurements on nodes ``[lo, hi)`` from their unweighted
        whitened residuals."""
        hi = len(p.node_t) if hi is None else hi
        for kind, arr, nodes in (("fix", self.fix, p.fixes["node"]),
                                 ("heading", self.head, p.headm["node"] if p.headm else None),
                                 ("log", self.log, p.logm["node"] if p.logm else None)):
            if nodes is None or len(nodes) == 0:
                continue
            m = (nodes >= lo) & (nodes < hi)
            if not m.any():
                continue
            u = measurement_norms(p, x, kind, m)
            arr[m] = frobust.weights(u, cfg.robust, cfg.robust_k)

def start_state(p: Prepared, cfg: SmootherConfig, L: Layout):
    """The forward filter's estimates (the starting point) and the fixes that pass its test.

    A fix whose vertical innovation fails the test keeps its horizontal rows: its vertical row is
    switched off (``p.fixes["use_v"]``) and the summary says so."""
    f = forward_filter(p, L, cfg)
    fix_active = f["fix_h_ok"].copy()
    if len(p.fixes["node"]):
        p.fixes["vertical_refused"] = (p.fixes["use_v"] > 0) & ~f["fix_v_ok"]
        p.fixes["use_v"] = p.fixes["use_v"] * f["fix_v_ok"]
        p.fixes["gate_chi2_h"], p.fixes["gate_chi2_v"] = f["fix_chi2_h"], f["fix_chi2_v"]
    stats = {"iterations": 0, "build_s": 0.0, "graph_s": 0.0, "solve_s": 0.0, "cost": np.nan, "warnings": [],
             "gate_refused": ~fix_active}
    return f["x"], fix_active, stats



# ----------------------------------------------------------------------------- the solver's problem
class RawImuProblem:
    """The raw-IMU smoothing problem as the solver sees it (:class:`.solver.Problem`).

    Parameters
    ----------
    p : Prepared, from :func:`prepare`.
    layout : Layout, optional (built from ``p`` when not given).

    Attributes
    ----------
    p, L, cfg : the prepared data, the state layout and the settings.
    space : :class:`.solver.Space`, ``D = L.D`` node states at ``L.scale``, no static variable.
    n_nodes : int
    weights : Weights, the robust (IRLS) weights of the fixes, heading and log measurements.
    fix_active : (n_fixes,) bool, the fixes that take part (set per optimisation stage).
    seams : dict, ``{k: State of nodes k, k + 1}``: after a fixed-lag smooth, the window
        solution at each seam between windows (for :meth:`fit_status`); empty after a batch.
    """

    def __init__(self, p: Prepared, layout: Layout | None = None) -> None:
        self.p = p
        self.L = Layout(p) if layout is None else layout
        self.cfg = p.cfg
        self.space = solver.Space(self.L.D, self.L.scale)
        self.n_nodes = len(p.node_t)
        self.weights = Weights(p)
        self.fix_active = np.ones(len(p.fixes["node"]), bool)
        self.seams: dict[int, State] = {}
        self._unweighted = None  # (x, fix_active, blocks) of the last whole-voyage call
        self._residuals = None  # (x, fix_active, [(kind, keys, b)]) of those blocks, after forget()

    def blocks(self, x: State, lo: int, hi: int, prior: Any) -> list:
        """Whitened blocks of nodes ``[lo, hi)`` (:func:`residual_blocks`) under the current
        weights and active fixes.

        For the whole voyage, the blocks at the last state asked for are kept unweighted (but
        the heading and log rows, :data:`AID_KINDS`), so that reweighting at the same state (the
        robust stage's next iteration, at the line search's accepted point; the marginals at the
        solution) only rescales the fixes' rows by the square roots of their new weights. The
        heading and log rows are made with their weights at every call (one numba pass each):
        kept beside a weighted copy, they were a long voyage's largest arrays (4 GB for 30 days
        of 1 Hz log and heading)."""
        w = self.weights
        if lo != 0 or hi != self.n_nodes or prior is not None:
            return residual_blocks(self.p, self.L, x, w.fix, w.head, w.log, self.fix_active, lo, hi, prior)
        c = self._unweighted
        p = self.p
        ones = (np.ones(len(p.fixes["node"])), np.ones(len(w.head)), np.ones(len(w.log)))
        if c is not None and c[0] is x and not np.array_equal(c[1], self.fix_active):
            # the same state, other fixes active (the robust stage after the least-squares one):
            # only the fixes' block changes
            fresh = residual_blocks(p, self.L, x, *ones, self.fix_active, lo, hi, prior, kinds=("fix",))
            kept = [blk for blk in c[2] if blk[0] != "fix"]
            c = (x, self.fix_active.copy(), sorted(kept + fresh, key=lambda blk: BLOCK_KINDS.index(blk[0])))
            self._unweighted = c
        elif c is None or c[0] is not x:
            spare = self._spare_between()
            self._unweighted = c = None  # memory: the old blocks go before the new ones are built
            c = (x, self.fix_active.copy(), residual_blocks(p, self.L, x, *ones, self.fix_active, lo, hi, prior,
                                                            between_out=spare, kinds=KEPT_KINDS))
            del spare
            self._unweighted = c
        sw = {"fix": np.sqrt(w.fix[self.fix_active]) if len(w.fix) else None}
        out = []
        for kind, keys, As, b in c[2]:
            if kind in sw and not np.all(sw[kind] == 1.0):  # unit weights (no reweighting yet): no copy
                f = sw[kind]
                As, b = [A * f[:, None, None] for A in As], b * f[:, None]
            out.append((kind, keys, As, b))
        # the heading and log rows, made with their weights at every call (one numba pass each):
        # kept unweighted beside a weighted copy they were the largest arrays of a long voyage
        aids = residual_blocks(p, self.L, x, ones[0], w.head, w.log, self.fix_active, lo, hi, prior, kinds=AID_KINDS)
        return sorted(out + aids, key=lambda blk: BLOCK_KINDS.index(blk[0]))

    def _spare_between(self) -> tuple | None:
        """The kept blocks' between arrays ``(A_i, A_j, b)`` if nothing but the kept blocks holds
        them (the caller let go of every list :meth:`blocks` returned at that state), for the
        next state's between block to be written into; else None (they stay as they are)."""
        c = self._unweighted
        if c is None:
            return None
        blk = [t for t in c[2] if t[0] == "between"]
        if len(blk) != 1:
            return None
        As, b = blk[0][2], blk[0][3]
        del blk
        # held by the kept tuple only (plus this frame's name and the call's argument); each
        # array by its list (or the tuple) only: no other list of these blocks is alive
        if sys.getrefcount(As) != 3 or len(As) != 2 or sys.getrefcount(b) != 3:
            return None
        Ai, Aj = As
        if sys.getrefcount(Ai) != 3 or sys.getrefcount(Aj) != 3:
            return None
        return Ai, Aj, b

    def forget(self) -> None:
        """Drop the blocks kept by :meth:`blocks` (memory), all but their residuals: at the same
        state, :meth:`fit_status` needs no more."""
        c = self._unweighted
        self._unweighted = None
        self._residuals = None if c is None else (c[0], c[1], [(kind, keys, b) for kind, keys, _, b in c[2]])

    def retract(self, x: State, d_nodes: NDArray, d_static: NDArray | None, lo: int) -> State:
        """A copy of ``x`` with the steps ``d_nodes`` (nodes ``lo, lo + 1, ...``) applied."""
        return x.retract_range(d_nodes, self.L, lo)

    def update_weights(self, x: State, lo: int, hi: int) -> None:
        """Robust weights of the measurements of nodes ``[lo, hi)`` from their residuals at ``x``."""
        self.weights.update(self.p, self.L, x, self.cfg, lo, hi)

    def local(self, x: State, k: int, x_lin: State) -> tuple[NDArray, None]:
        """``x (-) x_lin`` at node ``k``: rotation (body axes, rad), position, velocity, bias and
        auxiliary states (natural units)."""
        return node_local(self.L, x, k, x_lin, k), None

    # for the Solution and for factors.custom
    def body_attitude(self, x: State, k: NDArray) -> NDArray:
        """Hull attitude C_eb at nodes ``k`` (:func:`body_attitude`)."""
        return body_attitude(self.p, x, k)

    def measurement_norms(self, x: State, kind: str, m: NDArray) -> NDArray:
        """Unweighted whitened residual norms of the selected measurements (:func:`measurement_norms`)."""
        return measurement_norms(self.p, x, kind, m)

    def fit_status(self, x: State, rejected: dict[str, NDArray]) -> dict:
        """:func:`.solution.fit_status` of every factor at ``x``, unweighted, the measurements
        flagged in ``rejected`` (``{"fix" | "heading" | "log": (n,) bool}``) left out."""
        p = self.p
        nf = len(p.fixes["node"])
        w = {"fix": 1.0 - rejected.get("fix", np.zeros(nf, bool)),
             "heading": 1.0 - rejected.get("heading", np.zeros(len(p.headm["node"]) if p.headm else 0, bool)),
             "log": 1.0 - rejected.get("log", np.zeros(len(p.logm["node"]) if p.logm else 0, bool))}
        kept = self._residuals
        if kept is not None and kept[0] is x and kept[1].all() and not self.seams:
            # the unweighted residuals at this state are known (every fix was active): a rejected
            # measurement's weight is zero, the others' one, so its rows are scaled by 0 or 1
            blocks = [(kind, keys, [], b * w[kind][:, None] if kind in w else b) for kind, keys, b in kept[2]]
            if not any(kind in AID_KINDS for kind, _, _ in kept[2]):  # those are not kept (blocks())
                aids = residual_blocks(p, self.L, x, w["fix"], w["heading"], w["log"], np.ones(nf, bool),
                                       kinds=AID_KINDS)
                blocks = sorted(blocks + aids, key=lambda blk: BLOCK_KINDS.index(blk[0]))
        else:
            blocks = residual_blocks(p, self.L, x, w["fix"], w["heading"], w["log"], np.ones(nf, bool))
        if self.seams:
            blocks = self._seams_at_window_solutions(blocks)
        counts = {}
        for kind, _, _, b in blocks:
            if kind == "fix":
                live = w["fix"] > 0
                counts[kind] = (int(live.sum()), int(np.sum((2 + p.fixes["use_v"])[live])))
            elif kind in ("heading", "log"):
                n = int(np.sum(w[kind] > 0))
                counts[kind] = (n, n * b.shape[1])
        topic_of = None
        if p.heightm["topic"] == "/depth":
            topic_of = dict(TOPIC_OF, height="/depth")
        return fit_status(blocks, counts, topic_of)

    def _seams_at_window_solutions(self, blocks: list) -> list:
        """``blocks`` with the between rows of every fixed-lag seam (the interval ``k -> k + 1``
        whose node ``k`` became final in one window and node ``k + 1`` in the next) evaluated at
        the solution of the window that marginalised it (:attr:`seams`), where the two nodes were
        solved together; the final chain holds node ``k`` of one window and ``k + 1`` of the next."""
        w = self.weights
        none = np.zeros(len(self.p.fixes["node"]), bool)
        out = []
        for kind, keys, A, b in blocks:
            if kind == "between":
                b = b.copy()
                row = {int(k): j for j, k in enumerate(keys[:, 0])}
                for k, xs in self.seams.items():
                    if k in row:
                        (blk,) = [bb for kd, _, _, bb in residual_blocks(
                            self.p, self.L, xs, w.fix, w.head, w.log, none, k, k + 1, None, bhi=k + 1, xoff=k,
                            with_prior=False) if kd == "between"]
                        b[row[k]] = blk[0]
            out.append((kind, keys, A, b))
        return out

    def interval_blocks(self, x_local: State, k: int) -> list:
        """The rows of node interval ``k -> k + 1`` alone: its between factor and the
        measurements of node ``k`` (and of node ``k + 1`` for the last interval), no prior;
        ``x_local`` holds nodes ``k`` and ``k + 1`` only (for :mod:`factors.custom`)."""
        w = self.weights
        hi = k + 2 if k == self.n_nodes - 2 else k + 1
        return residual_blocks(self.p, self.L, x_local, w.fix, w.head, w.log, self.fix_active, k, hi, None,
                               bhi=k + 1, xoff=k)

    def retract_local(self, x: State, d: NDArray, k0: int) -> State:
        """The nodes ``k0 .. k0 + len(d) - 1`` of ``x`` moved by the steps ``d`` (natural units)."""
        return x.sub(k0, k0 + len(d)).retract(d, self.L)


# ----------------------------------------------------------------------------- running it
def solve_stages(prob: RawImuProblem, x: State, fix_gate: NDArray, cfg: SmootherConfig, stats: dict) -> State:
    """The two optimisation stages of a batch smooth (and of each streamed window).

    Stage 1 is least squares on the fixes that pass the forward filter's test; stage 2 takes
    every valid fix under the robust kernel (without one, the test's verdict stands). Each stops
    on the step's promised decrease (:data:`STAGE1_PROMISE`, :data:`FINAL_PROMISE`). Sets
    ``prob.fix_active`` and ``stats["fix_active"]`` to the fixes of the last stage.
    """
    prob.fix_active = fix_gate
    x = solver.gauss_newton(prob, x, robust=False, max_iterations=cfg.max_iterations, stats=stats,
                            promise_tol=STAGE1_PROMISE if cfg.robust != "none" else FINAL_PROMISE)
    if cfg.robust != "none":
        prob.fix_active = np.ones(len(prob.p.fixes["node"]), bool)
        x = solver.gauss_newton(prob, x, robust=True, max_iterations=cfg.max_iterations, stats=stats,
                                promise_tol=FINAL_PROMISE)
    stats["fix_active"] = prob.fix_active
    return x


def release_record(p: Prepared, log: VoyageLog) -> None:
    """Drop the raw ``/imu`` record and its per-sample arrays from ``p`` and ``log`` (memory: a
    batch smooth needs them only for preintegration and the initial guess), keeping what the
    summary reports of them (:meth:`Prepared.imu_totals`)."""
    p.record_totals = p.imu_totals()
    p.dth_rad = p.dv_mps = p.imu_t_ns = None  # type: ignore[assignment]
    p.h_ref_samples = None
    log.imu_t_ns = log.imu_dtheta_rad = log.imu_dv_mps = None


def smooth_raw_imu(log: VoyageLog, cfg: SmootherConfig, noise_src: str, wall0: float, read_s: float = 0.0,
                   release_imu: bool = False) -> Solution:
    """Smooth a strapdown log's raw increments (``cfg.method``: ``"batch"`` or ``"fixed-lag"``).

    Parameters
    ----------
    log : VoyageLog
    cfg : SmootherConfig, with the IMU noise filled in (:func:`fill_imu_defaults`).
    noise_src : str, where the IMU noise came from (for the summary).
    wall0 : float, ``time.perf_counter()`` at the start of the run (for ``runtime_s``).
    read_s : float, the time spent reading the log, s.
    release_imu : bool, a batch smooth drops the raw ``/imu`` arrays of ``log`` (and its own)
        once the initial guess is made (:func:`release_record`): for a log this run read itself,
        whose caller never sees it.

    Returns
    -------
    Solution, see :func:`ins_fg.smoother.smooth`.
    """
    t_a = time.perf_counter()
    progress.report("preintegrate")
    p = prepare(log, cfg)
    t_b = time.perf_counter()
    prob = RawImuProblem(p)
    progress.report("initial guess")
    x, fix_gate, stats = start_state(p, cfg, prob.L)
    stats["read_s"] = read_s
    stats["preintegrate_s"] = t_b - t_a
    stats["initial_guess_s"] = time.perf_counter() - t_b
    if cfg.method == "fixed-lag":
        return _fixed_lag(prob, log, x, fix_gate, stats, noise_src, wall0)
    if release_imu:
        release_record(p, log)
    progress.report("solve")
    x = solve_stages(prob, x, fix_gate, cfg, stats)
    t_c = time.perf_counter()
    progress.report("marginals")
    cov = solver.marginals(prob, x, stats=stats).nodes
    prob.forget()
    stats["marginals_s"] = time.perf_counter() - t_c
    sol = make_solution(prob, x, cov, log, stats, noise_src)
    finish_summary(sol.summary, wall0)
    return sol


def _fixed_lag(prob: RawImuProblem, log: VoyageLog, x: State, fix_gate: NDArray, stats: dict, noise_src: str,
               wall0: float) -> Solution:
    """The same factors in a sliding window (:func:`.solver.fixed_lag`): the two stages of the
    batch run in every window, then its oldest nodes are marginalised."""
    cfg, p = prob.cfg, prob.p
    stats["marginals_s"] = 0.0
    # under a robust kernel every fix takes part; without one, the forward filter's test stands
    fix_all = np.ones(len(p.fixes["node"]), bool) if cfg.robust != "none" else fix_gate.copy()
    stats["fix_active"] = fix_all

    def optimise(xw: State, lo: int, hi: int, prior: Any) -> State:
        prob.fix_active = fix_gate
        xw = solver.gauss_newton(prob, xw, lo=lo, hi=hi, prior=prior, max_iterations=cfg.max_iterations, stats=stats)
        prob.fix_active = fix_all
        if cfg.robust != "none":
            xw = solver.gauss_newton(prob, xw, lo=lo, hi=hi, prior=prior, robust=True,
                                     max_iterations=cfg.max_iterations, stats=stats)
        return xw

    seams: dict[int, State] = {}

    def on_final(xw: State, lo: int, cut: int) -> None:
        # the interval cut - 1 -> cut at this window's solution (the next one moves node cut only)
        if cut < prob.n_nodes:
            seams[cut - 1] = xw.sub(cut - 1, cut + 1)

    x, marg, info = solver.fixed_lag(prob, x, p.node_t, cfg.window_s, cfg.lag_s, optimise, stats, on_final)
    prob.seams = seams
    sol = make_solution(prob, x, marg.nodes, log, stats, noise_src)
    sol.summary["fixed_lag"] = {"window_s": cfg.window_s, "lag_s": cfg.lag_s, **info,
                                "seams_fit_at_window_solution": len(seams)}
    finish_summary(sol.summary, wall0)
    return sol
