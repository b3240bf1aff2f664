"""Fixed-lag smoothing of a raw-IMU log read window by window: memory flat however long the log.

The log is never held whole. Window by window, :func:`smooth_raw_imu_stream` reads the span of
the voyage the window covers (:class:`ReadAhead`: ``read_log(..., time_range_s=...)`` of
:data:`READ_AHEAD_WINDOWS` windows at a time, only the chunks that hold that span decompressed,
and each window sliced from it: every read parses the log's summary, about 2 s on a 30-day
log), preintegrates it, attaches its aiding, runs the forward filter from the state
the window before handed on, and optimises the window (the two stages of the batch smoother).
The nodes older than ``window_s - lag_s`` are then final: their states and marginal sigmas are
kept (in memory, or in the checkpoint directory), and they are marginalised into a linear prior
on the first node that stays (:func:`.solver.marginalise`). The next window starts at that node,
reads on from there, and the samples of the window before are dropped.

Between windows only the carried prior (one node's mean, its linearisation point and a D x D
factor) crosses over; the aids that the window before attached to its cut node from earlier
times are handed to the node before it, so that each measurement takes part in exactly one
marginalisation (a heading or log record in the half node interval before a cut is neither lost
nor counted twice).

With ``checkpoint_dir`` (``ins-fg smooth --checkpoint DIR``), every window's final nodes and
the carried state are written there atomically after the window; a run that stops (Ctrl-C,
SIGTERM, a crash) resumes from the last window written, and its solution equals that of an
uninterrupted run. A checkpoint records a fingerprint of the log (its size and its first and last
MiB, which hold the start metadata and the summary with every chunk's CRC) and of the settings;
a checkpoint of another log or other settings is refused.
"""
from __future__ import annotations

import hashlib
import json
import pickle
import time
from dataclasses import asdict
from pathlib import Path
from typing import Callable

import numpy as np

from .. import progress as prog
from ..io.atomic import atomic_open
from ..io.mcap_log import (IMU_RANGE_MARGIN_NS, NavSeries, VoyageLog, log_end_ns, log_index, log_start_ns,
                           read_log)
from ..io.records import column, select
from ..log_checks import check_log, counts_from_events
from . import raw_imu, solver
from .config import SmootherConfig, SmootherError
from .solution import Solution, finish_summary, make_solution

STREAM_TOPICS = ("/imu", "/imu/table", "/fix", "/log", "/heading", "/depth")
"""What a window after the first reads (the first also reads ``/ins/nav``, for its start)."""
FIRST_SPAN_S = 600.0
"""The first window is read to ``window_s`` plus this; the record must start within it, s."""
READ_AHEAD_WINDOWS = 6
"""A window after the first is sliced from one read of up to this many windows' span (each read
parses the log's summary: 86,401 chunk-index records, about 2 s, on a 30-day, 50 Hz log)..."""
READ_AHEAD_SAMPLES = 4_000_000
"""... and of no more IMU samples than this (224 MB decoded; 21 h, four 6 h windows at 50 Hz), unless one
window holds more."""
CHECKPOINT_VERSION = 1
_ARRAYS = ("t_s", "r_e_m", "v_e_mps", "C_eb", "pos_sigma_ned_m", "vel_sigma_ned_mps", "rpy_sigma_deg",
           "gyro_bias_degph", "gyro_bias_sigma_degph", "accel_bias_ug", "accel_bias_sigma_ug", "current_ned_mps",
           "current_sigma_ned_mps", "log_scale_ppm", "log_scale_sigma_ppm")
_STATS = ("iterations", "build_s", "graph_s", "solve_s", "line_search_s", "marginals_s", "read_s",
          "preintegrate_s", "initial_guess_s")


def fingerprint(path: str | Path, cfg: SmootherConfig) -> str:
    """A hash of the log (size, first and last MiB) and of the settings (without ``checkpoint_dir``)."""
    p = Path(path)
    h = hashlib.sha256()
    size = p.stat().st_size
    h.update(str(size).encode())
    with open(p, "rb") as f:
        h.update(f.read(1 << 20))
        f.seek(max(size - (1 << 20), 0))
        h.update(f.read(1 << 20))
    c = asdict(cfg)
    c.pop("checkpoint_dir", None)
    h.update(json.dumps(c, sort_keys=True, default=str).encode())
    return h.hexdigest()


def _window_log(sub: VoyageLog, t0_ns: int | None, t_cut_s: float, dt_nom_s: float, hi_ns: int) -> VoyageLog:
    """A window's log, less what the window before used: samples after its first node
    (``t0_ns``; None: the first window), the fixes of that node and later, the heading, log and
    depth records from the node's time on (the table angles are kept whole); and nothing after
    ``hi_ns`` (the window's end, ns since the start)."""
    t = sub.imu_t_ns
    hi_s = hi_ns / 1e9
    if t is not None:
        m = (t > (t0_ns if t0_ns is not None else np.iinfo(np.int64).min)) & (t <= hi_ns)
        sub.imu_t_ns, sub.imu_dtheta_rad, sub.imu_dv_mps = t[m], sub.imu_dtheta_rad[m], sub.imu_dv_mps[m]
    if sub.fixes is not None:
        m = (sub.fixes["t_s"] >= t_cut_s - 0.5 * dt_nom_s) & (sub.fixes["t_s"] <= hi_s)
        sub.fixes = {k: v[m] for k, v in sub.fixes.items()}
    for topic, early in (("/log", 0.0), ("/heading", 0.0), ("/depth", 0.5)):
        if topic in sub.json_topics:
            recs = sub.json_topics[topic]
            t_s = column(recs, "t_s", dtype=float)
            sub.json_topics[topic] = select(recs, (t_cut_s - early <= t_s) & (t_s <= hi_s))
    return sub


def _first_node_ns(sub: VoyageLog, cfg: SmootherConfig) -> int | None:
    """The voyage's first node time, ns since the start, as :func:`.raw_imu.prepare` places it:
    the first ``/ins/nav`` record with ``init = "log"``, else one sample interval before the first
    sample; None without samples."""
    nav = sub.nav.get("/ins/nav")
    if cfg.init == "log" and nav is not None and len(nav):
        return int(round(nav.t_s[0] * 1e9))
    t = sub.imu_t_ns
    if t is None or len(t) < 2:
        return None
    return int(t[0] - np.median(np.diff(t[:1000])))


def _check_line(e: dict) -> str:
    """One warning line of a log-check event (with the log's own sample or fix index)."""
    if e["topic"] == "/imu":
        what = f"sample {e['index']}" if e.get("n", 1) == 1 else f"{e['n']} samples from {e['index']}"
        return f"/imu: {what} at t = {e['t_s']:.6f} s dropped: {e['reason']}"
    at = f" at t = {e['t_s']:.3f} s" if e.get("t_s") is not None else ""
    return f"/fix: fix {e['index']}{at} rejected: {e['reason']}"


def _hand_back_aids(p: raw_imu.Prepared, cut: int) -> None:
    """Heading and log records attached to node ``cut`` from before its time go to node
    ``cut - 1``: the marginalisation at ``cut`` takes them, and the next window (which starts
    at ``cut``) does not read them."""
    for aid in (p.headm, p.logm):
        if aid is None:
            continue
        m = (aid["node"] == cut) & (aid["t_s"] < p.node_t[cut])
        aid["node"][m] = cut - 1


def _piece(sol: Solution, n: int) -> dict:
    return {k: (None if getattr(sol, k) is None else np.ascontiguousarray(getattr(sol, k)[:n])) for k in _ARRAYS}


def _final_counts(p: raw_imu.Prepared, cut: int, t_end: float, rejected: list) -> dict:
    """Per topic: measurements attached to the final nodes ``[0, cut)`` (time ``< t_end``) and
    those of them rejected; the ``rejected`` entries of that span."""
    out = {}
    for topic, aid in (("/fix", p.fixes), ("/heading", p.headm), ("/log", p.logm)):
        if aid is None or (topic != "/fix" and not len(aid["node"])):
            continue
        out[topic] = {"attached": int(np.sum(aid["node"] < cut))}
    if p.heightm["topic"] == "/depth":
        out["/depth"] = {"attached": int(np.sum(p.heightm["node"] < cut))}
    pre = [r for r in p.rejected if r["t_s"] < t_end]
    for topic, e in out.items():
        e["rejected"] = sum(1 for r in rejected if r["topic"] == topic and not r.get("vertical_only"))
        e["pre_rejected"] = sum(1 for r in pre if r["topic"] == topic)
        e["vertical_refused"] = sum(1 for r in rejected if r["topic"] == topic and r.get("vertical_only"))
    out["/imu"] = {"attached": int(p.node_n[min(cut, len(p.node_n) - 1)]), "rejected": 0, "pre_rejected": 0,
                   "vertical_refused": 0}
    return out


class _Store:
    """The final nodes of every window: in memory, or as files in the checkpoint directory."""

    def __init__(self, cdir: Path | None) -> None:
        self.cdir = cdir
        self.mem: list[dict] = []

    def put(self, w: int, piece: dict) -> str:
        if self.cdir is None:
            self.mem.append(piece)
            return ""
        name = f"window_{w:06d}.npz"
        with atomic_open(self.cdir / name, "wb") as f:
            np.savez(f, **{k: v for k, v in piece.items() if v is not None})
        return name

    def load(self, names: list[str]) -> list[dict]:
        if self.cdir is None:
            return self.mem
        out = []
        for name in names:
            with np.load(self.cdir / name) as z:
                out.append({k: (z[k] if k in z.files else None) for k in _ARRAYS})
        return out


def _save_state(cdir: Path, state: dict) -> None:
    with atomic_open(cdir / "state.pkl", "wb") as f:
        pickle.dump(state, f, protocol=pickle.HIGHEST_PROTOCOL)


def _load_state(cdir: Path, fp: str, path) -> dict | None:
    f = cdir / "state.pkl"
    if not f.exists():
        return None
    try:
        with open(f, "rb") as fh:
            state = pickle.load(fh)
    except Exception as e:  # a damaged checkpoint is refused, never half-used
        raise SmootherError(f"checkpoint {f}: cannot be read ({type(e).__name__}: {e}); remove the directory "
                            f"to start afresh") from None
    if state.get("version") != CHECKPOINT_VERSION:
        raise SmootherError(f"checkpoint {cdir}: version {state.get('version')!r}, this ins-fg writes "
                            f"{CHECKPOINT_VERSION}; remove the directory to start afresh")
    if state.get("fingerprint") != fp:
        raise SmootherError(f"checkpoint {cdir} was written for another log or other smoother settings (it is "
                            f"for {state.get('log_path')!r}; this run smooths {str(path)!r}); give another "
                            f"--checkpoint directory or remove this one")
    return state


def smooth_raw_imu_stream(path: str | Path, cfg: SmootherConfig, wall0: float,
                          on_window: Callable[[int, dict], None] | None = None,
                          add_checks: Callable[[dict, dict], None] | None = None) -> Solution:
    """Fixed-lag smoothing of a strapdown log, read window by window (see the module docstring).

    Parameters
    ----------
    path : str or Path, the MCAP log (raw ``/imu`` increments).
    cfg : SmootherConfig, ``method = "fixed-lag"``; ``window_s``, ``lag_s``; ``checkpoint_dir``
        to store and resume from (None: nothing is stored).
    wall0 : float, ``time.perf_counter()`` at the start of the run.
    on_window : callable ``(window index, info)``, optional, called after each window is stored
        (a progress hook; ``info`` has ``t_s``, the end of the final span, and ``rss_mb``).
    add_checks : callable ``(summary, checks)``, optional, puts the log check's rejections into
        the summary (:func:`ins_fg.smoother.add_log_checks`); each window's span is checked by
        :func:`ins_fg.log_checks.check_log`, and each rejection is reported once.

    Returns
    -------
    Solution, with ``summary["fixed_lag"]["streamed"] = True``. Measurement counts and rejections
    are of the nodes each window made final; ``fit`` sums the windows' fits (the windows overlap by
    ``lag_s``, so a measurement counts in each window that holds it); ``parameters`` are the
    first window's (the voyage start's) estimates.
    """
    path = Path(path)
    cdir = Path(cfg.checkpoint_dir) if cfg.checkpoint_dir else None
    fp = fingerprint(path, cfg) if cdir is not None else ""
    state = None
    if cdir is not None:
        cdir.mkdir(parents=True, exist_ok=True)
        state = _load_state(cdir, fp, path)
    store = _Store(cdir)
    W, lag = cfg.window_s, cfg.lag_s
    end_ns = log_end_ns(path)  # for the progress line's estimate of the window count
    ahead = ReadAhead(path, list(STREAM_TOPICS), W + 4.0)
    if state is None:
        state = {"version": CHECKPOINT_VERSION, "fingerprint": fp, "log_path": str(path), "window": 0,
                 "carry": None, "pieces": [], "stats": {k: 0 for k in _STATS}, "windows": [], "done": False,
                 "max_window_nodes": 0, "first_summary": None, "last_summary": None, "noise_src": None,
                 "cfg": None, "n_imu_before": 0, "n_fix_before": 0}
    while not state["done"]:
        w = state["window"]
        carry = state["carry"]
        t_r = time.perf_counter()
        if carry is None:
            # the first window: to its first node (found in the first span read) + window_s
            sub = read_log(path, topics=list(STREAM_TOPICS) + ["/ins/nav"], time_range_s=(-1e9, W + FIRST_SPAN_S),
                           start_ns=ahead.start_ns)
            t0 = _first_node_ns(sub, cfg)
            if t0 is not None and t0 / 1e9 > FIRST_SPAN_S:
                raise SmootherError(f"{path}: the record starts {t0 / 1e9:.0f} s after the log's start time; the "
                                    f"streamed fixed-lag smoother needs it to start within {FIRST_SPAN_S:.0f} s "
                                    f"(set streaming = false)")
            hi_ns = (t0 if t0 is not None else 0) + int(round(W * 1e9))
            sub = _window_log(sub, None, -np.inf, 0.0, hi_ns)
        else:
            lo_s = carry["t0_ns"] / 1e9
            ahead.span_s = read_ahead_span(W, lag, carry["dt_nom_s"])
            hi_ns = carry["t0_ns"] + int(round(W * 1e9))
            sub = ahead.read((lo_s - 1.0, hi_ns / 1e9 + 1.0))
            sub = _window_log(sub, carry["t0_ns"], carry["t_cut_s"], carry["dt_nom_s"], hi_ns)
        hi_s = hi_ns / 1e9
        read_s = time.perf_counter() - t_r
        # the log check (ins_fg.log_checks) of the window's span; its indices made the log's own
        raw_t = sub.imu_t_ns
        raw_fix_t = sub.fixes["t_s"] if sub.fixes is not None else np.zeros(0)
        warn0 = list(sub.warnings)
        if raw_t is not None and len(raw_t):
            sub, checks = check_log(sub, imu=True)
            sub.warnings = warn0  # the check's lines, with the log's indices, go to the summary below
        else:
            checks = {"counts": {}, "events": [], "warnings": []}
        n_est = None
        if end_ns is not None:
            span = (end_ns - sub.start_ns) / 1e9 - (carry["t0_ns"] / 1e9 if carry is not None else 0.0)
            n_est = w + 1 + max(int(np.ceil((span - W) / (W - lag) - 1e-9)), 0)
        prog.report("fixed-lag window", w + 1, n_est)
        prog.report("preintegrate")
        if w == 0:
            wcfg, noise_src = raw_imu.fill_imu_defaults(cfg, sub)
            state["cfg"], state["noise_src"] = wcfg, noise_src
        wcfg, noise_src = state["cfg"], state["noise_src"]
        if carry is not None and (sub.imu_t_ns is None or len(sub.imu_t_ns) < 2):
            # the window before ended the record after all: its last nodes are final too
            store_name = store.put(w, carry["tail"])
            state["pieces"].append(store_name)
            state["windows"].append(carry["tail_meta"])
            state["done"] = True
            break
        stats = solver.new_stats()
        stats["read_s"] = read_s
        t_a = time.perf_counter()
        start = None
        if carry is not None:
            start = {k: carry[k] for k in ("t0_ns", "x", "prior", "use_aux", "voyage_t0_ns")}
            start["source"] = f"the fixed-lag window before (at {carry['t0_ns'] / 1e9:.3f} s)"
        p = raw_imu.prepare(sub, wcfg, start)
        N = len(p.node_t)
        last = float(p.imu_t_ns[-1]) / 1e9 < hi_s - 2.0 * p.dt_nom_s  # the record ends inside the window
        cut = N
        if last:
            prog.report("fixed-lag window", w + 1, w + 1)
        else:
            cut = int(np.searchsorted(p.node_t, p.node_t[0] + W - lag, side="right"))
            cut = min(max(cut, 1), N - 1)
            _hand_back_aids(p, cut)
        t_b = time.perf_counter()
        prob = raw_imu.RawImuProblem(p)
        x, fix_gate, st0 = raw_imu.start_state(p, wcfg, prob.L)
        stats["preintegrate_s"] = t_b - t_a
        stats["initial_guess_s"] = time.perf_counter() - t_b
        x = raw_imu.solve_stages(prob, x, fix_gate, wcfg, stats)
        t_c = time.perf_counter()
        M = solver.marginals(prob, x)
        stats["marginals_s"] = time.perf_counter() - t_c
        sol = make_solution(prob, x, M.nodes, sub, stats, noise_src)
        t_final = float(p.node_t[cut]) if cut < N else np.inf
        rej = [r for r in sol.summary["rejected"] if r["t_s"] < t_final]
        events = []
        for e in checks["events"]:
            ts = e.get("t_s")
            if (ts is None and w == 0) or (ts is not None and ts < t_final):
                e = dict(e, index=int(e["index"]) + (state["n_imu_before"] if e["topic"] == "/imu"
                                                     else state["n_fix_before"]))
                events.append(e)
        lines = [_check_line(e) for e in events if e["reason"] != "clock step"]
        meta = {"t0_s": float(p.node_t[0]), "t_end_s": float(p.node_t[cut - 1] if cut < N else p.node_t[-1]),
                "nodes": int(cut), "rejected": rej, "counts": _final_counts(p, cut, t_final, rej),
                "fit": sol.summary["fit"], "converged": bool(stats["converged"]), "cost": float(stats["cost"]),
                "warnings": sol.summary["warnings"],
                "gaps": [g for g in sol.summary["imu_gaps"] if g["t_s"] < t_final],
                "log_events": events, "log_warnings": lines, "log_counts": dict(checks["counts"])}
        for k in _STATS:
            state["stats"][k] += stats.get(k, 0.0)
        state["max_window_nodes"] = max(state["max_window_nodes"], N)
        if w == 0:
            state["first_summary"] = {k: sol.summary[k] for k in ("parameters", "initial_state_from")}
        state["last_summary"] = {k: sol.summary[k] for k in ("config",)}
        state["pieces"].append(store.put(w, _piece(sol, cut)))
        state["windows"].append(meta)
        if last:
            state["done"] = True
            state["carry"] = None
        else:
            blocks = solver.without_node(prob.blocks(x, 0, cut + 1, None), cut)
            mp = solver.marginalise(prob, x, 0, cut, None, blocks)
            node = {k: np.array(getattr(x, k)[cut]) for k in ("C", "r", "v", "z", "aux")}
            x_lin = raw_imu.State(*(node[k][None] for k in ("C", "r", "v", "z", "aux")))
            # the prior's mean: the linearisation point moved by the factor's least-squares step
            d = np.linalg.lstsq(mp.A_n, mp.b, rcond=None)[0]
            mean = x_lin.retract(d[None], prob.L)
            tail = {k: (None if v is None else v[cut:]) for k, v in
                    ((k, getattr(sol, k)) for k in _ARRAYS)}
            tail_meta = dict(meta, t0_s=float(p.node_t[cut]), t_end_s=float(p.node_t[-1]), nodes=int(N - cut),
                             log_events=[], log_warnings=[], log_counts={},
                             rejected=[r for r in sol.summary["rejected"] if r["t_s"] >= t_final],
                             counts=_final_counts(p, N, np.inf, [r for r in sol.summary["rejected"]
                                                                 if r["t_s"] >= t_final]))
            for topic, e in tail_meta["counts"].items():  # the tail's counts: all less the final span's
                for k2 in e:
                    e[k2] -= meta["counts"].get(topic, {}).get(k2, 0)
            t_next = int(p.imu_t_ns[p.node_n[cut] - 1])
            if raw_t is not None:  # the log's samples and fixes before the next window
                state["n_imu_before"] += int(np.searchsorted(raw_t, t_next, side="right"))
            state["n_fix_before"] += int(np.sum(raw_fix_t < float(p.node_t[cut]) - 0.5 * p.dt_nom_s))
            state["carry"] = {
                "t0_ns": t_next, "t_cut_s": float(p.node_t[cut]), "dt_nom_s": p.dt_nom_s,
                "x": {k: np.array(getattr(mean, k)[0]) for k in ("C", "r", "v", "z", "aux")},
                "prior": (np.array(mp.A_n), np.array(mp.b), node), "use_aux": bool(p.use_aux),
                "voyage_t0_ns": int(carry["voyage_t0_ns"]) if carry is not None else int(p.t0_ns),
                "tail": tail, "tail_meta": tail_meta}
        state["window"] = w + 1
        if cdir is not None:
            _save_state(cdir, state)
        if on_window is not None:
            on_window(w, {"t_s": meta["t_end_s"], "rss_mb": prog.resident_mb(), "nodes": N})
        del sub, p, prob, x, M, sol
    return _assemble(state, store, cfg, wall0, add_checks, ahead.start_ns)


def read_ahead_span(window_s: float, lag_s: float, dt_s: float) -> float:
    """The span a :class:`ReadAhead` holds, s: :data:`READ_AHEAD_WINDOWS` windows (each starts
    ``window_s - lag_s`` after the one before), at most :data:`READ_AHEAD_SAMPLES` samples of
    ``dt_s`` each, at least one window (with the 2 s the windows' reads add)."""
    n = READ_AHEAD_WINDOWS - 1
    if dt_s > 0:
        n = min(n, int((READ_AHEAD_SAMPLES * dt_s - window_s) // (window_s - lag_s)))
    return window_s + max(n, 0) * (window_s - lag_s) + 4.0


class ReadAhead:
    """Time-range reads of a log (``read_log(path, topics, time_range_s=...)``), each served from
    one read of a longer span (``span_s``) held until a range runs past it.

    A range's log equals ``read_log(path, topics, time_range_s=range)``: JSON records and fixes
    whose log time lies in ``[lo, hi]``, /imu samples whose time lies in ``(lo, hi]``
    (tests/test_streaming.py). The voyage start of the log's metadata is looked up once and given
    to every read, and so is the file's summary (:func:`.mcap_log.log_index`, read once): a read
    parses neither again."""

    def __init__(self, path: str | Path, topics: list[str], span_s: float) -> None:
        self.path, self.topics, self.span_s = Path(path), list(topics), float(span_s)
        self.index = log_index(self.path)
        self.start_ns = log_start_ns(self.path, index=self.index)
        self.held: VoyageLog | None = None
        self.held_range = (0.0, -1.0)

    def read(self, rng: tuple[float, float]) -> VoyageLog:
        """The log of ``rng`` (s since the voyage start)."""
        lo, hi = rng
        if self.start_ns is None:  # no start in the metadata: read_log says so
            return read_log(self.path, topics=self.topics, time_range_s=rng)
        if not (self.held is not None and self.held_range[0] <= lo and hi <= self.held_range[1]):
            self.held = None  # the span read before is dropped before the next is read
            self.held_range = (lo, max(hi, lo + self.span_s))
            self.held = read_log(self.path, topics=self.topics, time_range_s=self.held_range, start_ns=self.start_ns,
                                 index=self.index)
        return self._slice(self.held, lo, hi)

    def _slice(self, g: VoyageLog, lo: float, hi: float) -> VoyageLog:
        base = g.start_ns
        lo_ns, hi_ns = base + int(round(lo * 1e9)), base + int(round(hi * 1e9))
        lt = dict(g.log_time_ns)
        json_topics = {}
        for topic, recs in g.json_topics.items():
            m = (lt[topic] >= lo_ns) & (lt[topic] <= hi_ns)
            lt[topic] = lt[topic][m]
            if m.any():  # read_log has no entry for a topic without a message in the range
                json_topics[topic] = select(recs, m)
            else:
                del lt[topic]
        fixes = g.fixes
        if fixes is not None:
            m = (lt["/fix"] >= lo_ns) & (lt["/fix"] <= hi_ns)
            fixes = {k: v[m] for k, v in fixes.items()} if m.any() else None
            lt["/fix"] = lt["/fix"][m]
            if fixes is None:
                del lt["/fix"]
        imu = (None, None, None)
        if g.imu_t_ns is not None:
            t = g.imu_t_ns
            m = (t > lo_ns - base) & (t <= hi_ns - base)
            if m.any():
                imu = (t[m], g.imu_dtheta_rad[m], g.imu_dv_mps[m])
            # the blocks read_log decodes for the range: those from IMU_RANGE_MARGIN_NS before it on
            imu_lt = lt.get("/imu")
            if imu_lt is not None:
                lt["/imu"] = imu_lt[(imu_lt >= lo_ns - IMU_RANGE_MARGIN_NS) & (imu_lt <= hi_ns)]
                if not len(lt["/imu"]):
                    del lt["/imu"]
        nav = {}
        for topic, ns in g.nav.items():
            m = (lt[topic] >= lo_ns) & (lt[topic] <= hi_ns)
            if not m.any():
                del lt[topic]
                continue
            nav[topic] = NavSeries(*(getattr(ns, f)[m] for f in ("t_s", "lat_deg", "lon_deg", "height_m", "vel_ned_mps",
                                                                  "rpy_deg")), {k: v[m] for k, v in ns.extra.items()})
            lt[topic] = lt[topic][m]
        return VoyageLog(g.path, g.start_ns, g.metadata, nav, fixes, *imu, json_topics, list(g.warnings),
                         g.start_source, lt)


def _assemble(state: dict, store: _Store, cfg: SmootherConfig, wall0: float, add_checks=None,
              start_ns: int | None = None) -> Solution:
    """The Solution from the windows' final nodes and bookkeeping (``start_ns``: the voyage start
    of the log's metadata, if known)."""
    pieces = store.load(state["pieces"])
    arrs = {}
    for k in _ARRAYS:
        vals = [pc[k] for pc in pieces]
        arrs[k] = None if any(v is None for v in vals) else np.concatenate(vals)
    wins = state["windows"]
    meas: dict = {}
    for wm in wins:
        for topic, e in wm["counts"].items():
            m = meas.setdefault(topic, {"used": 0, "rejected": 0})
            m["used"] += e["attached"] - (e["rejected"] - e["pre_rejected"])
            m["rejected"] += e["rejected"]
            if e.get("vertical_refused"):
                m["vertical_refused"] = m.get("vertical_refused", 0) + e["vertical_refused"]
    meas.setdefault("/imu", {"used": 0, "rejected": 0})["gaps"] = sum(len(wm["gaps"]) for wm in wins)
    by: dict = {}
    cost = dof = 0.0
    ok = True
    for wm in wins:
        f = wm["fit"]
        cost += f["cost"]
        dof += f["dof"]
        ok &= bool(f["ok"])
        for t, e in f["by_topic"].items():
            b = by.setdefault(t, {"n": 0, "rows": 0, "chi2": 0.0})
            b["n"] += e["n"]
            b["rows"] += e["rows"]
            b["chi2"] += e["chi2_per_n"] * max(e["rows"], 1)
    fit = {"cost": cost, "dof": int(dof), "cost_per_dof": cost / max(dof, 1), "ok": bool(ok),
           "by_topic": {t: {"n": e["n"], "rows": e["rows"], "chi2_per_n": e["chi2"] / max(e["rows"], 1)}
                        for t, e in by.items()},
           "windows_summed": len(wins)}
    warnings: list[str] = []
    for wm in wins:
        for s_ in wm["warnings"]:
            if s_ not in warnings:
                warnings.append(s_)
    st = state["stats"]
    rejected = sorted([r for wm in wins for r in wm["rejected"]], key=lambda r: (r["t_s"], r["topic"]))
    first = state["first_summary"]
    summary = {
        "method": "fixed-lag", "nodes": int(len(arrs["t_s"])), "node_interval_s": cfg.node_interval_s,
        "iterations": int(st["iterations"]), "final_cost": float(wins[-1]["cost"]),
        "final_error": 0.5 * fit["cost"], "converged": all(wm["converged"] for wm in wins), "fit": fit,
        "time_split_s": {k: float(st[k]) for k in ("read_s", "preintegrate_s", "initial_guess_s", "build_s",
                                                   "graph_s", "solve_s", "line_search_s", "marginals_s")},
        "imu_noise_from": state["noise_src"], "initial_state_from": first["initial_state_from"],
        "measurements": meas, "rejected": rejected,
        "imu_gaps": [g for wm in wins for g in wm["gaps"]],
        "parameters": first["parameters"], "warnings": warnings, "config": state["last_summary"]["config"],
        "fixed_lag": {"window_s": cfg.window_s, "lag_s": cfg.lag_s, "windows": len(wins),
                      "max_window_nodes": int(state["max_window_nodes"]), "streamed": True,
                      "checkpoint_dir": cfg.checkpoint_dir},
    }
    # the log check's rejections, once each (the window that made their time final)
    counts: dict = {}
    for wm in wins:
        for k, v in wm.get("log_counts", {}).items():
            counts[k] = counts.get(k, 0) + int(v)
    if add_checks is not None:
        events = [e for wm in wins for e in wm.get("log_events", [])]
        # each event once (the window that made its time final), and the counts from those events:
        # the windows overlap by lag_s, and a fault in an overlap is seen by both
        add_checks(summary, {"events": events, "counts": counts_from_events(events, counts),
                             "warnings": [ln for wm in wins for ln in wm.get("log_warnings", [])]})
        summary["log_checks_note"] = ("log_checks counts each rejected sample or fix once; fix_reordered alone is "
                                      "the sum over the windows, which overlap by lag_s")
    if start_ns is None:
        start_ns = read_log(state["log_path"], topics=[], with_imu=False).start_ns
    sol = Solution(**arrs, summary=summary, start_ns=start_ns)
    finish_summary(sol.summary, wall0)
    return sol


def wants_stream(cfg: SmootherConfig) -> bool:
    """Whether a raw-IMU smooth of a log given by its path is streamed: fixed-lag (unless
    ``streaming = false``) or any run with a checkpoint directory."""
    return cfg.method == "fixed-lag" and cfg.streaming


__all__ = ["smooth_raw_imu_stream", "fingerprint", "wants_stream", "STREAM_TOPICS"]
