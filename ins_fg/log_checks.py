"""Input checks of a voyage log before smoothing: what a damaged sensor or logger does to ``/imu``
and ``/fix``, and what is done about it (docs/faults.md).

:func:`check_log` returns a cleaned copy of the log and a report of what it rejected and why; it
never changes the log it is given. Each fault is either repaired in a way that cannot mislead the
smoother (a bad sample is dropped, which the smoother sees as a gap and bridges with extra process
noise) or refused with :class:`~ins_fg.errors.LogError` naming the topic, the time and the sample
index:

* ``/imu`` samples with NaN or Inf: dropped (a gap), counted, their time ranges reported.
* exact duplicate ``/imu`` samples (same time, same increments, e.g. a block written twice):
  the copies are dropped. Two different samples with one time: refused.
* ``/imu`` time going backwards (after duplicates are removed): refused.
* a frozen IMU (all six channels repeating one output, to within one count of the log's
  quantisation, for :data:`FROZEN_MIN_SAMPLES` samples or more): the repeats are dropped (a gap).
* a saturated axis (a rate at the sensor's full-scale range, given as arguments or by metadata
  :data:`RANGE_METADATA`): those samples are dropped (a gap). Without a known range the check is
  not made: a clipped axis cannot be told from a true plateau (a steady turn, or a roll peak held
  by a ring-laser gyro's pulse weight) by the data alone.
* a clock step (a gap in ``/imu`` of a whole number of seconds, as at a leap second): kept as a
  gap, counted, with a warning.
* fixes with a non-finite position or covariance, a latitude or longitude out of range, or a
  horizontal sigma below :data:`MIN_FIX_SIGMA_M` (zero, negative, or a horizontal covariance that
  is not positive definite): rejected, counted. No fix reaches a smoother with an infinite weight.
* fixes out of time order: sorted. Exact duplicate fixes: one is kept. A burst of different fixes
  that share one timestamp: kept if they agree within their sigmas (two receivers), else all of
  them are rejected (a logger that stamped buffered fixes with one time).
* fixes farther from their neighbours than any ship can sail in the time between them
  (:data:`MAX_SPEED_MPS`): rejected. The test is pairwise and time-aware: a fix is gross when it
  is out of reach of most of its :data:`NEIGHBOURS` neighbours each side, each pair allowed
  ``MAX_SPEED_MPS * |dt| + GROSS_MARGIN_M`` plus five of their combined sigmas. So fixes hours
  apart on a moving ship (150 km between them) pass; a fix 1,000 km off is caught among fixes
  minutes apart, but among fixes 4 h apart only errors beyond about 2,000 km are out of reach.
  Smaller gross errors are left to the smoother's gate and robust kernel, which see the INS
  between the fixes.

The frozen check acts only on an IMU whose output varies from sample to sample (noise or motion:
any real sensor); a noiseless simulated IMU on a calm sea is left alone.
"""
from __future__ import annotations

import dataclasses

import numba
import numpy as np
from numpy.typing import NDArray

from . import frames
from .errors import LogError
from .io.mcap_log import Q_DTHETA_RAD, Q_DV_MPS, QuantizedArray, VoyageLog
from .units import DEG

FROZEN_MIN_SAMPLES = 10
"""A frozen IMU: this many consecutive samples (or more) with all six channels within one count
of the first of them."""
SATURATED_REL_TOL = 1e-3
"""A sample is saturated where an axis's rate (increment over its interval) is within this
fraction of the sensor's full-scale range, or beyond it."""
RANGE_METADATA = "ins_fg.imu"
"""Metadata record that may give the IMU's full-scale ranges: ``gyro_range_dps`` (deg/s) and
``accel_range_mps2`` (m/s^2)."""
ALIVE_MIN_COUNTS = 10.0
"""The frozen and saturation checks apply to an IMU whose median sample-to-sample change, on its
liveliest channel, exceeds this many counts of the log's quantisation."""
CLOCK_STEP_MIN_S = 1.0
"""A gap in ``/imu`` of a whole number of seconds, at least this long, is reported as a clock step."""
MAX_SPEED_MPS = 50.0
"""No ship moves faster than this (about 97 kn): a fix that is farther from most of its
neighbours than this speed allows over the time between them (plus :data:`GROSS_MARGIN_M` and
five of their combined sigmas) is rejected."""
GROSS_MARGIN_M = 1000.0
"""Slack of the neighbour test, m."""
MIN_FIX_SIGMA_M = 1e-3
"""A fix whose smallest horizontal sigma (the square root of the smaller eigenvalue of its
horizontal covariance) is below this (1 mm: no positioning system is better) is rejected as a
zero sigma: it would weigh (nearly) infinitely."""
BURST_CHI = 3.0
"""Fixes that share a timestamp agree if their distance is within this many combined sigmas."""
NEIGHBOURS = 2
"""Fixes each side of a fix that it is tested against (the other side makes up the number at the
ends of the record)."""

COUNT_KEYS = ("imu_nonfinite", "imu_duplicates", "imu_frozen", "imu_saturated", "imu_clock_steps",
              "fix_nonfinite", "fix_out_of_range", "fix_zero_sigma", "fix_reordered", "fix_duplicates",
              "fix_timestamp_burst", "fix_gross")
"""The keys of ``report["counts"]`` (every one is present)."""

EVENTLESS_KEYS = ("fix_reordered",)
"""The counts no event stands for (a reordered fix is kept, and not reported one by one)."""


def check_log(log: VoyageLog, *, gyro_range_dps: float | None = None,
              accel_range_mps2: float | None = None, imu: bool = True) -> tuple[VoyageLog, dict]:
    """Check a voyage log's ``/imu`` and ``/fix`` for sensor and logger faults.

    Parameters
    ----------
    log : VoyageLog
        As read by :func:`ins_fg.read_log`. It is not modified.
    gyro_range_dps, accel_range_mps2 : float, optional
        The IMU's full-scale range per axis (deg/s, m/s^2), for the saturation check. Default:
        metadata :data:`RANGE_METADATA` of the log, if it has them; else no saturation check.
    imu : bool
        Check ``/imu`` (default). False for a smoothing path that does not use it (the INS-output
        and ESG paths, whose ``/imu``, if any, holds a platform's torquing increments).

    Returns
    -------
    VoyageLog
        A copy without the rejected samples and fixes (fixes in time order; arrays where nothing
        was dropped are the log's own, not copies). Its ``warnings`` are the log's own followed by
        one line per event below.
    dict
        ``counts``: ``{KEY: n}`` for every key of :data:`COUNT_KEYS` (samples, fixes or clock
        steps); ``events``: ``[{"topic", "reason", "index", "t_s", "count", ...}]``, one per
        rejected fix, per clock step and per run of rejected ``/imu`` samples (with ``n`` and
        ``t_end_s``; ``index`` is the position in the log's arrays; ``count`` the key of
        ``counts`` it is counted under, so that :func:`counts_from_events` of the events gives
        ``counts`` back); ``warnings``: the lines added to the log's warnings.

    Raises
    ------
    LogError
        ``/imu`` time goes backwards, two different samples share one time, or no usable sample
        is left; the message names the topic, the time (s since the voyage start) and the index.
    """
    counts = dict.fromkeys(COUNT_KEYS, 0)
    events: list[dict] = []
    changes: dict = {}
    meta = log.metadata.get(RANGE_METADATA, {})
    ranges = []
    for key, v in (("gyro_range_dps", gyro_range_dps), ("accel_range_mps2", accel_range_mps2)):
        if v is None and key in meta:
            try:
                v = float(meta[key])
            except ValueError:
                raise LogError(f"{log.path}: metadata {RANGE_METADATA}/{key} = {meta[key]!r} is not a number") from None
        if v is not None and not (np.isfinite(v) and v > 0):
            raise LogError(f"{log.path}: {key} = {v!r}: expected a positive number")
        ranges.append(v)
    if imu and log.imu_t_ns is not None and len(log.imu_t_ns):
        changes.update(_check_imu(log, counts, events, *ranges))
    if log.fixes is not None and len(log.fixes.get("t_s", ())):
        changes["fixes"] = _check_fixes(log, counts, events)
    lines = [e["warning"] if e["reason"] == "clock step" else _event_line(e) for e in events]
    report = {"counts": counts, "events": [{k: v for k, v in e.items() if k != "warning"} for e in events],
              "warnings": lines}
    out = dataclasses.replace(log, warnings=list(log.warnings) + lines, **changes)
    return out, report


# ----------------------------------------------------------------------------- /imu
def _run_bounds(mask: NDArray) -> tuple[NDArray, NDArray]:
    """Starts and ends (exclusive) of the runs of True in a boolean array, as two int64 arrays."""
    m = np.asarray(mask, bool)
    if len(m) == 0 or not m.any():
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    edges = np.flatnonzero(m[1:] != m[:-1]) + 1
    bounds = np.concatenate([[0] if m[0] else [], edges, [len(m)] if m[-1] else []]).astype(np.int64)
    return bounds[0::2], bounds[1::2]


def _runs(mask: NDArray) -> list[tuple[int, int]]:
    """Start and end (exclusive) of every run of True in a boolean array."""
    a, b = _run_bounds(mask)
    return list(zip(a.tolist(), b.tolist()))


def _long_runs(mask: NDArray, min_len: int) -> NDArray:
    """``mask`` with only its runs of at least ``min_len`` kept."""
    out = np.zeros(len(mask), bool)
    for a, b in _runs(mask):
        if b - a >= min_len:
            out[a:b] = True
    return out


def _frozen(kept: list, q: list, flat: NDArray) -> NDArray:
    """The frozen samples (positions in ``kept``'s arrays): within each run of ``flat`` whose
    run, with the sample before it, is :data:`FROZEN_MIN_SAMPLES` long or longer, and in which
    every channel of ``kept`` stays within 1.5 counts (``q``) of that sample before (the last good
    output), the run's samples. Vectorised over the runs."""
    out = np.zeros(len(flat), bool)
    a, b = _run_bounds(flat)
    long = b - a + 1 >= FROZEN_MIN_SAMPLES
    a, b = a[long], b[long]
    if len(a) == 0:
        return out
    lens = b - a
    first = np.cumsum(lens) - lens  # where each run starts in the concatenation of the runs
    idx = np.arange(int(lens.sum())) + np.repeat(a - first, lens)  # every sample of every run
    ref = np.repeat(a - 1, lens)  # ... and the sample before its run
    ok = np.ones(len(idx), bool)
    for c, qc in zip(kept, q):
        ci, cr = (c[idx], c[ref]) if c.dtype.kind == "f" else (c[idx].astype(np.int64), c[ref].astype(np.int64))
        ok &= np.abs(ci - cr) <= 1.5 * qc
    run_ok = np.logical_and.reduceat(ok, first)
    out[idx[np.repeat(run_ok, lens)]] = True
    return out


def _check_imu(log: VoyageLog, counts: dict, events: list, gyro_range_dps, accel_range_mps2) -> dict:
    """The /imu checks, channel by channel (no (n, 6) copies: a month-long record is large)."""
    t = np.asarray(log.imu_t_ns, np.int64)
    th_in, dv_in = log.imu_dtheta_rad, log.imu_dv_mps
    compact = _plain_counts(th_in) and _plain_counts(dv_in)
    if compact:
        # the log's int32 counts (read_log(compact_imu=True)), tested as they are: the same verdicts
        # as on their float values (counts times the quantum), without a float copy of the record
        th, dv = th_in.counts, dv_in.counts
        unit = [th_in.q] * 3 + [dv_in.q] * 3  # the value of one count in each column
    else:
        th, dv = np.asarray(th_in), np.asarray(dv_in)  # float64 or float32, as stored
        if th.dtype.kind != "f" or dv.dtype.kind != "f":
            th, dv = th.astype(float), dv.astype(float)
        unit = [1.0] * 6
    n = len(t)
    cols = [th[:, 0], th[:, 1], th[:, 2], dv[:, 0], dv[:, 1], dv[:, 2]]
    q = [qc / u for qc, u in zip([Q_DTHETA_RAD] * 3 + [Q_DV_MPS] * 3, unit)]  # one count, in the columns' units

    # duplicates: a later sample with the time and the increments of an earlier one (a block
    # written twice); two different samples for one time are refused below, with the order
    dup = np.zeros(n, bool)
    j_back = first_not_increasing(t)
    if j_back >= 0:
        order = np.lexsort((np.arange(n), t))
        same_t = np.r_[False, np.diff(t[order]) == 0]
        if same_t.any():
            first = order[np.maximum.accumulate(np.where(~same_t, np.arange(n), 0))]
            js = np.nonzero(same_t)[0]
            i, i0 = order[js], first[js]
            eq = np.ones(len(i), bool)
            for c in cols:
                eq &= (c[i] == c[i0]) | (np.isnan(c[i]) & np.isnan(c[i0]))
            dup[i[eq]] = True
    _drop_event(events, "/imu", "duplicate", dup, t, "imu_duplicates")
    counts["imu_duplicates"] = int(dup.sum())

    # time must go forward
    keep = ~dup
    any_dup = bool(dup.any())
    ik = np.nonzero(keep)[0] if any_dup else None  # None: every sample (no index array)
    tk = t[ik] if any_dup else t
    j = (first_not_increasing(tk) if any_dup else j_back) + 1
    if j > 0:
        a, b = (int(ik[j - 1]), int(ik[j])) if any_dup else (j - 1, j)
        if tk[j] == tk[j - 1]:
            raise LogError(f"{log.path}: /imu sample {b} at t = {tk[j] / 1e9:.6f} s has the time of sample {a} "
                           f"but other increments: two samples for one time")
        raise LogError(f"{log.path}: /imu sample {b} at t = {tk[j] / 1e9:.6f} s goes back in time from sample "
                       f"{a} at t = {tk[j - 1] / 1e9:.6f} s ({(tk[j] - tk[j - 1]) / 1e9:+.6f} s)")

    # clock steps: a gap of a whole number of seconds
    nk = len(tk) - 1
    if nk > 0:
        st = max(1, nk // 200_000)  # the intervals _sub would take, without the array of them all
        dt_nom = int(np.median(tk[1::st][:len(range(0, nk, st))] - tk[0:nk:st]))
    else:
        dt_nom = 0
    if nk > 0:
        cand = steps_at_least(tk, dt_nom, CLOCK_STEP_MIN_S * 1e9 - 0.5 * dt_nom)
        extra_c = tk[cand + 1] - tk[cand] - dt_nom
        extra = dict(zip(cand.tolist(), extra_c.tolist()))
        whole = np.round(extra_c / 1e9)
        for j, w in zip(cand.tolist(), whole.tolist()):
            if w < CLOCK_STEP_MIN_S or abs(extra[j] - w * 1e9) > 0.5 * dt_nom:
                continue
            i = int(ik[j + 1]) if any_dup else j + 1
            counts["imu_clock_steps"] += 1
            events.append({"topic": "/imu", "reason": "clock step", "index": i, "t_s": float(tk[j + 1] / 1e9),
                           "step_s": float(extra[j] / 1e9), "count": "imu_clock_steps",
                           "warning": f"/imu: a clock step of {extra[j] / 1e9:+.3f} s before sample {i} at "
                                      f"t = {tk[j + 1] / 1e9:.6f} s (a leap second or a logger clock reset?); "
                                      f"kept as a gap"})

    if not compact:  # counts are finite
        nonfinite = _nonfinite_rows(th, dv)
        nonfinite &= keep
        _drop_event(events, "/imu", "non-finite (NaN or Inf)", nonfinite, t, "imu_nonfinite")
        counts["imu_nonfinite"] = int(nonfinite.sum())
        _clear(keep, nonfinite)
        del nonfinite

    # frozen output, on an IMU whose output moves: a sample within one count (every channel) of
    # the one before it starts or extends a flat run; the run's first sample is the last good
    # output, its repeats (all within one count of it) are frozen. Runs are sought on the
    # liveliest channel, then checked on all six.
    frozen = np.zeros(n, bool)
    every = bool(keep.all())
    ik = None if every else np.nonzero(keep)[0]
    if (n if every else len(ik)) > 2:
        kept = cols if every else [c[ik] for c in cols]
        lively = [float(np.median(np.abs(np.diff(_sub(c).astype(float))))) / qc for c, qc in zip(kept, q)]
        L = int(np.argmax(lively))
        if lively[L] > ALIVE_MIN_COUNTS:
            flat = _flat_steps(kept[L], 1.5 * q[L]) if kept[L].dtype.kind == "f" else _flat_steps_int(kept[L], 1.5 * q[L])
            fz = _frozen(kept, q, flat)
            if every:
                frozen = fz
            else:
                frozen[ik[fz]] = True
        del kept
    _drop_event(events, "/imu", "frozen output (every channel repeats one value)", frozen, t, "imu_frozen")
    _clear(keep, frozen)

    # a saturated axis: a sample's rate (its increment over the nominal interval) at the full scale
    saturated = np.zeros(n, bool)
    lims = [gyro_range_dps * DEG if gyro_range_dps else None] * 3 + [accel_range_mps2] * 3
    for c, lim, u in zip(cols, lims, unit):
        if lim:
            # |c| >= thr, NaN never (and no abs of INT32_MIN), marked in place
            _mark_at_least(saturated, keep, c, (1.0 - SATURATED_REL_TOL) * lim * (dt_nom / 1e9) / u)
    _drop_event(events, "/imu", "saturated axis (at the sensor's full scale)", saturated, t, "imu_saturated")
    _clear(keep, saturated)
    counts["imu_frozen"] = int(frozen.sum())
    counts["imu_saturated"] = int(saturated.sum())
    if keep.sum() < 2:
        raise LogError(f"{log.path}: /imu: {int(keep.sum())} of its {n} samples left after the checks "
                       f"(samples 0 to {n - 1}, t = {t[0] / 1e9:.6f} to {t[-1] / 1e9:.6f} s): "
                       + ", ".join(f"{k} {v}" for k, v in counts.items() if k.startswith("imu_") and v))
    if keep.all():
        return {}
    if compact:
        return {"imu_t_ns": t[keep], "imu_dtheta_rad": th_in.take(keep), "imu_dv_mps": dv_in.take(keep)}
    return {"imu_t_ns": t[keep], "imu_dtheta_rad": th[keep], "imu_dv_mps": dv[keep]}


def _plain_counts(x) -> bool:
    """Is ``x`` a :class:`~ins_fg.io.mcap_log.QuantizedArray` with no row factors (counts times
    one quantum, as read)?"""
    return isinstance(x, QuantizedArray) and (x.row_index is None or not len(x.row_index))


@numba.njit(cache=True)
def first_not_increasing(t):
    """The first ``j`` with ``t[j + 1] <= t[j]``, or -1."""
    for j in range(len(t) - 1):
        if t[j + 1] <= t[j]:
            return j
    return -1


@numba.njit(cache=True)
def steps_at_least(t, dt_nom, min_extra):
    """The ``j`` (int64) with ``t[j + 1] - t[j] - dt_nom >= min_extra``."""
    n = 0
    for j in range(len(t) - 1):
        if t[j + 1] - t[j] - dt_nom >= min_extra:
            n += 1
    out = np.empty(n, np.int64)
    n = 0
    for j in range(len(t) - 1):
        if t[j + 1] - t[j] - dt_nom >= min_extra:
            out[n] = j
            n += 1
    return out


@numba.njit(cache=True)
def _nonfinite_rows(th, dv):
    """Per sample: is the sum of its six increments (in the arrays' dtype, in channel order) not
    finite (a NaN or an Inf in any channel, or an overflow)."""
    n = th.shape[0]
    out = np.empty(n, np.bool_)
    for i in range(n):
        s = th[i, 0] + th[i, 1]
        s = s + th[i, 2]
        s = s + dv[i, 0]
        s = s + dv[i, 1]
        s = s + dv[i, 2]
        out[i] = not np.isfinite(s)
    return out


@numba.njit(cache=True)
def _flat_steps(c, tol):
    """Per sample: is it within ``tol`` of the sample before (False for the first)."""
    n = len(c)
    out = np.empty(n, np.bool_)
    if n:
        out[0] = False
    for i in range(1, n):
        out[i] = abs(c[i] - c[i - 1]) <= tol
    return out


@numba.njit(cache=True)
def _clear(keep, mask):
    """``keep &= ~mask`` in place, without a record-long temporary."""
    for i in range(len(keep)):
        if mask[i]:
            keep[i] = False


@numba.njit(cache=True)
def _mark_at_least(out, keep, c, thr):
    """``out |= keep & ((c >= thr) | (c <= -thr))`` in place (NaN is never marked)."""
    for i in range(len(out)):
        if keep[i] and (c[i] >= thr or c[i] <= -thr):
            out[i] = True


@numba.njit(cache=True)
def _flat_steps_int(c, tol):
    """:func:`_flat_steps` of integer counts (any width), their differences taken in int64 (no
    wrap-around, no int64 copy of the column)."""
    n = len(c)
    out = np.empty(n, np.bool_)
    if n:
        out[0] = False
    for i in range(1, n):
        out[i] = abs(np.int64(c[i]) - np.int64(c[i - 1])) <= tol
    return out


def _sub(x: NDArray, m: int = 200_000) -> NDArray:
    """An evenly strided subsample of at most about ``m`` values (for a median of a long record)."""
    return x[:: max(1, len(x) // m)]


def _drop_event(events: list, topic: str, reason: str, mask: NDArray, t_ns: NDArray, key: str) -> None:
    """One event per run of rejected samples (``key``: the count they go to)."""
    for a, b in _runs(mask):
        events.append({"topic": topic, "reason": reason, "index": a, "n": b - a, "t_s": float(t_ns[a] / 1e9),
                       "t_end_s": float(t_ns[b - 1] / 1e9), "count": key})


def counts_from_events(events: list[dict], counts: dict | None = None) -> dict:
    """The counts (:data:`COUNT_KEYS`) that a list of events makes up: each event adds its ``n``
    (samples; 1 when absent) to its ``count`` key. The keys no event stands for (``fix_reordered``)
    are taken from ``counts``, if given, else 0. A streamed smoother checks overlapping windows
    and keeps each event once (by its time): this gives its counts once too."""
    out = dict.fromkeys(COUNT_KEYS, 0)
    for k in EVENTLESS_KEYS:
        out[k] = int((counts or {}).get(k, 0))
    for e in events:
        k = e.get("count")
        if k in out and k not in EVENTLESS_KEYS:
            out[k] += int(e.get("n", 1))
    return out


# ----------------------------------------------------------------------------- /fix
def _check_fixes(log: VoyageLog, counts: dict, events: list) -> dict:
    fx = log.fixes
    t = np.asarray(fx["t_s"], float)
    n = len(t)
    lat, lon = np.asarray(fx["lat_deg"], float), np.asarray(fx["lon_deg"], float)
    cov = np.asarray(fx["cov_enu_m2"], float)
    h = np.asarray(fx["height_m"], float)
    reject: dict[int, str] = {}
    key_of: dict[int, str] = {}  # the count each rejection went to

    def out(mask, key, reason):
        for i in np.nonzero(mask)[0].tolist():
            if i not in reject:
                reject[i] = reason
                key_of[i] = key
                counts[key] += 1

    finite = np.isfinite(t) & np.isfinite(lat) & np.isfinite(lon) & np.isfinite(cov[:, :2, :2]).all(axis=(1, 2))
    out(~finite, "fix_nonfinite", "non-finite time, position or covariance")
    with np.errstate(invalid="ignore"):
        out(finite & ((np.abs(lat) > 90.0) | (np.abs(lon) > 180.0)), "fix_out_of_range",
            "latitude or longitude out of range")
        var_h = np.diagonal(cov[:, :2, :2], axis1=1, axis2=2)
        out(finite & ~(var_h > 0).all(axis=1), "fix_zero_sigma", "zero or negative horizontal sigma")
        # the smaller eigenvalue of the (symmetrised) horizontal covariance
        c2 = np.where(finite[:, None, None], cov[:, :2, :2], 0.0)
        tr2, det2 = c2[:, 0, 0] + c2[:, 1, 1], c2[:, 0, 0] * c2[:, 1, 1] - 0.25 * (c2[:, 0, 1] + c2[:, 1, 0])**2
        lam_min = 0.5 * tr2 - np.sqrt(np.maximum(0.25 * tr2**2 - det2, 0.0))
        out(finite & ~(lam_min >= MIN_FIX_SIGMA_M**2), "fix_zero_sigma",
            f"horizontal covariance not positive definite or a sigma below {MIN_FIX_SIGMA_M * 1000:g} mm")

    live = np.array(sorted(set(range(n)) - set(reject)), int)
    order = live[np.argsort(t[live], kind="stable")]
    counts["fix_reordered"] = int(np.sum(order != live))
    sig_h = np.sqrt(np.where(var_h > 0, var_h, 0.0).max(axis=1))
    r = frames.ecef_from_lla(np.where(np.isfinite(lat), lat, 0.0) * DEG, np.where(np.isfinite(lon), lon, 0.0) * DEG,
                             np.nan_to_num(h))

    # fixes that share a timestamp
    kept: list[int] = []
    j = 0
    while j < len(order):
        k = j
        while k + 1 < len(order) and t[order[k + 1]] == t[order[j]]:
            k += 1
        grp = order[j:k + 1].tolist()
        j = k + 1
        uniq: list[int] = []
        for i in grp:
            same = next((u for u in uniq if lat[u] == lat[i] and lon[u] == lon[i] and
                         (h[u] == h[i] or (np.isnan(h[u]) and np.isnan(h[i]))) and np.array_equal(cov[u], cov[i])), None)
            if same is None:
                uniq.append(i)
            else:
                reject[i] = f"duplicate of fix {same}"
                key_of[i] = "fix_duplicates"
                counts["fix_duplicates"] += 1
        if len(uniq) > 1:
            u = np.array(uniq)
            dist = np.linalg.norm(r[u][:, None, :] - r[u][None, :, :], axis=2)
            lim = BURST_CHI * np.hypot(sig_h[u][:, None], sig_h[u][None, :])
            if (dist > lim).any():
                for i in uniq:
                    reject[i] = (f"one of {len(uniq)} fixes stamped t = {t[i]:.3f} s that disagree by up to "
                                 f"{dist.max():.0f} m")
                    key_of[i] = "fix_timestamp_burst"
                    counts["fix_timestamp_burst"] += 1
                continue
        kept.extend(uniq)

    # gross errors: out of reach of most of the neighbours at any ship's speed
    kept_a = np.array(kept, int)
    gross = _gross(t[kept_a], r[kept_a], sig_h[kept_a]) if len(kept_a) >= 3 else []
    for p, n_far, n_nb, d_min, dt_of in gross:
        i = int(kept_a[p])
        reject[i] = (f"at least {d_min / 1000:.1f} km from {n_far} of its {n_nb} neighbours (that one {dt_of:.0f} s "
                     f"away): farther than {MAX_SPEED_MPS:g} m/s allows")
        key_of[i] = "fix_gross"
        counts["fix_gross"] += 1
    if gross:
        kept_a = np.array([i for i in kept_a.tolist() if i not in reject], int)

    for i in sorted(reject):
        events.append({"topic": "/fix", "reason": reject[i], "index": i,
                       "t_s": float(t[i]) if np.isfinite(t[i]) else None, "count": key_of[i]})
    return {k: np.asarray(v)[kept_a] for k, v in fx.items()}


def _gross(t: NDArray, r: NDArray, sig: NDArray) -> list[tuple[int, int, int, float, float]]:
    """The fixes (in time order, times ``t`` s, ECEF ``r`` m, horizontal sigmas ``sig`` m) that
    are out of reach of more than half of their neighbours: ``(position, n_out_of_reach,
    n_neighbours, smallest such distance m, time to that neighbour s)`` for each.

    A cluster of outliers can outvote a good fix among them, so the verdicts are reached in
    rounds: in each, only a flagged fix that is worse (more neighbours out of reach, then more
    excess distance) than every flagged fix among its neighbours is rejected; the test is then
    repeated on the fixes left."""
    alive = np.arange(len(t))
    out = []
    while len(alive) >= 3:
        ta, ra, sa = t[alive], r[alive], sig[alive]
        m = len(alive)
        n_nb = min(2 * NEIGHBOURS, m - 1)
        p = np.arange(m)
        # the neighbours of p: the n_nb + 1 consecutive fixes around it (shifted inwards at the
        # ends), without p itself
        win = np.clip(p - n_nb // 2, 0, m - 1 - n_nb)[:, None] + np.arange(n_nb + 1)[None, :]
        nb = np.sort(np.where(win == p[:, None], -1, win), axis=1)[:, 1:]
        d = np.linalg.norm(ra[nb] - ra[:, None, :], axis=2)
        dt = np.abs(ta[nb] - ta[:, None])
        reach = MAX_SPEED_MPS * dt + GROSS_MARGIN_M + 5.0 * np.hypot(sa[:, None], sa[nb])
        far = d > reach
        n_far = far.sum(axis=1)
        flagged = 2 * n_far > n_nb
        if not flagged.any():
            break
        score = n_far + np.sum(np.maximum(d - reach, 0.0), axis=1) / (1.0 + np.sum(np.maximum(d - reach, 0.0), axis=1))
        nb_score = np.where(flagged[nb], score[nb], -np.inf)
        worst = flagged & (score >= nb_score.max(axis=1))
        for q in np.nonzero(worst)[0].tolist():
            j = int(np.argmin(np.where(far[q], d[q], np.inf)))
            out.append((int(alive[q]), int(n_far[q]), n_nb, float(d[q, j]), float(dt[q, j])))
        alive = alive[~worst]
    return sorted(out)


def _event_line(e: dict) -> str:
    if e["topic"] == "/imu":
        what = (f"sample {e['index']}" if e["n"] == 1 else
                f"{e['n']} samples {e['index']} to {e['index'] + e['n'] - 1}")
        when = f"t = {e['t_s']:.6f} s" if e["n"] == 1 else f"t = {e['t_s']:.6f} to {e['t_end_s']:.6f} s"
        tail = "" if e["reason"] == "duplicate" else "; the smoother bridges the gap"
        return f"/imu: {what} at {when} dropped, {e['reason']}{tail}"
    when = f"t = {e['t_s']:.3f} s" if e["t_s"] is not None else "no valid time"
    return f"/fix: fix {e['index']} at {when} rejected: {e['reason']}"
