"""Fixed-lag smoothing of an INS-output log, window by window: memory flat however long the log.

``smoother.method = "fixed-lag"`` (``ins-fg smooth LOG --method fixed-lag``) of a semi-analytic,
geometric, analytic or strapdown INS's ``/ins/nav`` output. The log is never held whole: each
window reads the span of the voyage it covers (``read_log(..., time_range_s=...)``, only the
chunks that hold it; a log already in memory is sliced instead), builds the INS-output problem of
that span (:class:`~.ins_output.InsOutputProblem` with a :class:`~.ins_output.WindowStart`: the
voyage's time origin, node grid and drift model), and solves it as the batch does (the gate of the
fixes, least squares, the robust stage, the marginals by the windowed chain elimination,
:func:`.ins_output.solve`). The nodes older than ``window_s - lag_s`` are then final: their
corrected states, INS errors and sigmas are stored (in the checkpoint directory, or a temporary
one), and they are marginalised (:func:`.solver.marginalise`) into a linear prior on the first
node that stays and on the static drift parameters (:class:`~.ins_output.CarriedPrior`). The next
window starts at that node. The problem is linear, so each window's solution is exact for the data
it holds; a node differs from the batch's only by the fixes and aids after the window's end.

A window's problem is the voyage's over its span: the error model's time origin and the inertial
platforms' alignment frame are the voyage's first output record, the node and sub-step grids run
from it, the wander frame (the error state's axes) and a free-azimuth platform's angle are carried
from the cut node, the output is read from two sub-steps and three output intervals before the
first node (the sub-step mean velocity and the acceleration there are the batch's), and the drift
model, current model and clock offset are the first window's. Each measurement is final in exactly one window: a fix, an aid
record (nearest node) or a reset is the later window's when it belongs to the cut node or after.
With least squares (``robust = "none"``) the last window's nodes and the static parameters equal
the batch's to 1e-6 of their sigma (tests/test_ins_output_fixed_lag.py); with the robust kernel
each window reweights its own fixes, and the last window stays within a few hundredths of a sigma.

The summary's fit is the sum, over the windows, of the chi-square of the rows each window made
final (per topic, per row; the segments between used fixes across window seams too), judged
as the batch judges one solution (:func:`.ins_output.fit_verdict`); ``fixed_lag.windows_fit``
lists each window's own verdict. The static parameters and their sigmas are the last window's,
which has seen the whole voyage (they equal the batch's).

The batch re-solves with an added gyro Markov drift when the assumed drift model fails its test
(``smoother.ins_output.adapt``). A fixed-lag smooth can do that only in its first window: every
later window carries the marginal of that model's state. Later windows that fail are counted and
reported in a warning.

With ``checkpoint_dir`` (``--checkpoint DIR``) every window's final nodes and the carried state
are written there atomically; a run that stops resumes from the last window written. The
checkpoint records a fingerprint of the log and the settings (:func:`.streaming.fingerprint`).
"""
from __future__ import annotations

import dataclasses
import pickle
import tempfile
import time
from pathlib import Path
from typing import Any, Callable

import numpy as np
from numpy.typing import NDArray

from .. import progress as prog
from ..ins import error_model as em
from ..io.atomic import atomic_open
from ..io.mcap_log import START_METADATA, VoyageLog, log_end_ns, log_index, read_log
from ..io.records import column, select
from ..log_checks import check_log, counts_from_events
from ..units import HOUR
from . import solver as sv
from .config import SmootherConfig, SmootherError
from .ins_output import (CarriedPrior, InsOutputOptions, InsOutputProblem, WindowStart, misfit, fit_parts,
                         fit_status, fit_verdict, make_solution, solve)
from .streaming import fingerprint

TOPICS = ("/ins/nav", "/fix", "/log", "/heading", "/ins/reset")
"""What a window reads."""
FIRST_SPAN_S = 600.0
"""The first window is read to ``window_s`` plus this; the ``/ins/nav`` record must start within it, s."""
READ_MARGIN_S = 60.0
"""A window's read reaches this far past its span (a fix's log time may trail its own time), s."""
CHECKPOINT_VERSION = 1
_SOL = ("t_s", "r_e_m", "v_e_mps", "C_eb", "pos_sigma_ned_m", "vel_sigma_ned_mps", "rpy_sigma_deg", "gyro_bias_degph",
        "gyro_bias_sigma_degph", "accel_bias_ug", "accel_bias_sigma_ug", "current_ned_mps", "current_sigma_ned_mps")
_TIMES = ("read_s", "build_problem_s", "transitions_s", "gate_s", "build_s", "graph_s", "solve_s", "line_search_s",
          "marginals_s", "marginalise_s")
_VARYING = ("the log has no /ins/reset topic", "/heading: ")
"""Warnings whose numbers are each window's own: kept once (the first window's), marked as such."""


def _topics_of(path: Path) -> tuple[set[str], dict[str, int]]:
    """The log's channels' topics and message counts, from its summary (empty without one)."""
    from mcap.reader import SeekingReader

    try:
        with open(path, "rb") as f:
            summ = SeekingReader(f).get_summary()
    except Exception:  # no usable summary: the windows' own reads decide
        return set(), {}
    if summ is None:
        return set(), {}
    by_id = {cid: ch.topic for cid, ch in summ.channels.items()}
    counts: dict[str, int] = {}
    if summ.statistics is not None:
        for cid, n in summ.statistics.channel_message_counts.items():
            if cid in by_id:
                counts[by_id[cid]] = counts.get(by_id[cid], 0) + int(n)
    return set(by_id.values()), counts


class _PathSource:
    """Spans of a log file, read as they are needed.

    The file's summary is read once (:func:`.mcap_log.log_index`) and handed to every window's
    read, as is the voyage start its metadata states: a window's read then parses neither again
    (issue 13: on a 90-day log each parse of the chunk index made about 100 MB of short-lived
    Python objects, twice a window, and the interpreter's arenas they fragmented were the memory
    curve's creep). A file without a usable summary is read as before."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.index = log_index(path)
        if self.index is not None:
            self.topics, self.counts = self.index.topics(), self.index.topic_counts()
            end = self.index.message_end_ns
        else:
            self.topics, self.counts = _topics_of(path)
            end = log_end_ns(path)
        head = read_log(path, topics=[], with_imu=False, index=self.index)
        self.start_ns = head.start_ns
        # the start the metadata states (None: a window's read_log refuses the time range)
        self._meta_start_ns = head.start_ns if head.start_source in START_METADATA else None
        self.end_s = None if end is None else (end - self.start_ns) / 1e9

    def read(self, lo_s: float, hi_s: float) -> VoyageLog:
        return read_log(self.path, topics=list(TOPICS), with_imu=False, time_range_s=(lo_s, hi_s),
                        start_ns=self._meta_start_ns, index=self.index)

    def n_fixes(self) -> int | None:
        return self.counts.get("/fix")


class _MemorySource:
    """Spans of a log already in memory (sliced views)."""

    def __init__(self, log: VoyageLog) -> None:
        self.log = log
        self.topics = set(log.nav) | set(log.json_topics) | ({"/fix"} if log.fixes is not None else set())
        self.start_ns = log.start_ns
        nav = log.nav.get("/ins/nav")
        self.end_s = float(nav.t_s[-1]) if nav is not None and len(nav) else None

    def read(self, lo_s: float, hi_s: float) -> VoyageLog:
        lg = self.log
        nav = {}
        for k, ns in lg.nav.items():
            m = (ns.t_s >= lo_s) & (ns.t_s <= hi_s)
            nav[k] = dataclasses.replace(ns, t_s=ns.t_s[m], lat_deg=ns.lat_deg[m], lon_deg=ns.lon_deg[m],
                                         height_m=ns.height_m[m], vel_ned_mps=ns.vel_ned_mps[m],
                                         rpy_deg=ns.rpy_deg[m], extra={e: v[m] for e, v in ns.extra.items()})
        fixes = None
        if lg.fixes is not None:
            m = (lg.fixes["t_s"] >= lo_s) & (lg.fixes["t_s"] <= hi_s)
            fixes = {k: v[m] for k, v in lg.fixes.items()}
        js = {}
        for k, v in lg.json_topics.items():
            t_s = column(v, "t_s", -np.inf, float)
            js[k] = select(v, (lo_s <= t_s) & (t_s <= hi_s))
        return VoyageLog(lg.path, lg.start_ns, lg.metadata, nav, fixes, None, None, None, js, list(lg.warnings),
                         lg.start_source)

    def n_fixes(self) -> int | None:
        return None if self.log.fixes is None else len(self.log.fixes["t_s"])


def _trim(sub: VoyageLog, t_cut: float | None, t_prev: float | None, hi_s: float, has_reset: bool,
          last_hint: bool, lead_s: float = 0.0, t_aid: float | None = None) -> tuple[VoyageLog, bool]:
    """A window's log: ``/ins/nav`` from ``lead_s`` before the cut node of the window before
    (``t_cut``; None: the first window) to ``hi_s``; fixes after that window's last final output
    record (``t_prev``); log and heading records after ``t_aid`` (the midpoint between the cut
    node and the node before it: those nearer the cut node); resets after the cut; none of them
    past the window's last output record unless the window is the voyage's last. Returns the log
    and whether it is the last."""
    nav = sub.nav.get("/ins/nav")
    if nav is None or len(nav) < 2:
        return sub, True
    lo = -np.inf if t_cut is None else t_cut - lead_s - 1e-9
    m = (nav.t_s >= lo) & (nav.t_s <= hi_s + 1e-9)
    sub.nav = {"/ins/nav": dataclasses.replace(nav, t_s=nav.t_s[m], lat_deg=nav.lat_deg[m], lon_deg=nav.lon_deg[m],
                                               height_m=nav.height_m[m], vel_ned_mps=nav.vel_ned_mps[m],
                                               rpy_deg=nav.rpy_deg[m], extra={})}
    t = sub.nav["/ins/nav"].t_s
    if len(t) < 2:
        return sub, True
    dt = float(np.median(np.diff(t)))
    last = last_hint or float(t[-1]) < hi_s - 2.0 * dt
    top = np.inf if last else float(t[-1])
    if sub.fixes is not None:
        f = sub.fixes["t_s"]
        m = (f > (-np.inf if t_prev is None else t_prev)) & (f <= top)
        sub.fixes = {k: v[m] for k, v in sub.fixes.items()}
    for topic in ("/log", "/heading", "/ins/reset"):
        if topic in sub.json_topics:
            # a reset at the cut time is in the interval before it; an aid record half-way between
            # two nodes goes to the earlier (InsOutputProblem._aid_nodes)
            lo_t = None if t_cut is None else t_cut if topic == "/ins/reset" else t_aid
            recs = sub.json_topics[topic]
            t_s = column(recs, "t_s", dtype=float)
            sub.json_topics[topic] = select(recs, ((t_s > lo_t) if lo_t is not None else True) & (t_s <= top))
    if has_reset:
        sub.json_topics.setdefault("/ins/reset", [])
    return sub, last


class _Store:
    """The final nodes of every window, as files (the checkpoint directory, or a temporary one)."""

    def __init__(self, cdir: Path | None) -> None:
        self._tmp = None
        if cdir is None:
            self._tmp = tempfile.TemporaryDirectory(prefix="ins_fg_fixed_lag_")
            cdir = Path(self._tmp.name)
        self.cdir = cdir

    def put(self, w: int, piece: dict) -> str:
        name = f"window_{w:06d}.npz"
        with atomic_open(self.cdir / name, "wb") as f:
            np.savez(f, **{k: v for k, v in piece.items() if v is not None})
        return name

    def load(self, names: list[str]) -> list[dict]:
        out = []
        for name in names:
            with np.load(self.cdir / name) as z:
                out.append({k: z[k] for k in z.files})
        return out

    def close(self) -> None:
        if self._tmp is not None:
            self._tmp.cleanup()


def _free_azimuth_at(pb: InsOutputProblem, k: int) -> float:
    """A free-azimuth platform's angle at node ``k`` (the integral of the Earth rate's vertical
    component along the sub-step grid, as :func:`ins_fg.ins.error_model.nav_inputs` takes it)."""
    g0 = int(np.searchsorted(pb.g_idx, pb.node_samp[0]))
    g = int(np.searchsorted(pb.g_idx, pb.node_samp[k]))
    t, lat = pb.inp.t_s[g0:g + 1], pb.inp.lat_rad[g0:g + 1]
    y = em.OMEGA_IE_RADPS * np.sin(lat)
    a0 = 0.0 if pb.start is None else pb.start.free_azimuth0_rad
    return float(a0 + np.sum(0.5 * np.diff(t) * (y[1:] + y[:-1])))


def _piece(sol, pb: InsOutputProblem, used: NDArray, n: int) -> dict:
    """The arrays of the final nodes ``[0, n)`` of a window's solution and its fixes there."""
    out = {k: np.ascontiguousarray(getattr(sol, k)[:n]) for k in _SOL if getattr(sol, k) is not None}
    for k, v in sol.ins_errors.items():
        out["ie_" + k] = np.ascontiguousarray(v[:n])
    m = pb.fixes["node"] < n if len(pb.fixes["node"]) else np.zeros(0, bool)
    out["fix_t_s"] = np.asarray(pb.fixes["t_s"])[m] if len(m) else np.zeros(0)
    out["fix_used"] = used[m] if len(m) else np.zeros(0, bool)
    return out


def _counts(pb: InsOutputProblem, used: NDArray, cut: int, t_final: float) -> dict:
    """Measurements of the final nodes ``[0, cut)``: used and rejected, per topic."""
    fx = pb.fixes
    m = fx["node"] < cut if len(fx["node"]) else np.zeros(0, bool)
    pre = [r for r in pb.rejected if r["t_s"] < t_final]
    out = {"/fix": {"used": int(np.sum(used[m])), "rejected": int(np.sum(~used[m])) +
                    sum(1 for r in pre if r["topic"] == "/fix")}}
    for topic, mm in (("/log", pb.logm), ("/heading", pb.headm)):
        if mm:
            sel = mm["node"] < cut
            out[topic] = {"used": int(np.sum(mm["count"][sel])), "rejected": sum(1 for r in pre if r["topic"] == topic),
                          "nodes": int(np.sum(sel))}
            if topic == "/log":
                out[topic]["kind"] = mm["kind"]
    return out


def _adapt_first(pb: InsOutputProblem, x, marg, used, stats: dict, sub: VoyageLog, cfg, start: WindowStart):
    """The batch's adaptation (:func:`.ins_output.smooth_ins_output`) in the first window: when the
    assumed drift model fails its fit, solve again with an added gyro Markov drift (1, 3 and 10
    times the constant drift's sigma) until it passes. Returns the problem, solution and what
    was adapted (None: nothing) with the assumed model's fit."""
    fit0 = fit_status(pb, x, used)
    if not (pb.opts.adapt and misfit(fit0["fit"]) and len(pb.fixes["node"]) >= 3):
        return pb, x, marg, used, None, None
    ft = pb.fixes["t_s"]
    tau_h = max(2.0 * float(np.median(np.diff(ft))) / HOUR, 0.25)
    base = pb.opts.gyro_bias_sigma_degph
    adapted = None
    for fac in (1.0, 3.0, 10.0):
        sig = max(pb.opts.gyro_markov_sigma_degph, fac * base)
        o2 = dataclasses.replace(pb.opts, gyro_markov_sigma_degph=sig, gyro_markov_tau_h=tau_h)
        pb2 = InsOutputProblem(sub, cfg, o2, start)
        st2 = sv.new_stats()
        x2, m2, u2 = solve(pb2, cfg, st2)
        f2 = fit_status(pb2, x2, u2)
        pb, x, marg, used = pb2, x2, m2, u2
        adapted = {"gyro_markov_sigma_degph": sig, "gyro_markov_tau_h": tau_h}
        for k in ("iterations", "build_s", "graph_s", "solve_s", "marginals_s"):
            stats[k] = stats.get(k, 0.0) + st2.get(k, 0.0)
        stats["converged"] = st2["converged"]
        if not misfit(f2["fit"]):
            break
    return pb, x, marg, used, adapted, fit0["fit"]


def _new_state(fp: str, path: str) -> dict:
    return {"version": CHECKPOINT_VERSION, "fingerprint": fp, "log_path": path, "window": 0, "done": False,
            "carry": None, "begin": None, "opts": None, "pieces": [], "windows": [], "times": {k: 0.0 for k in _TIMES},
            "iterations": 0, "max_window_nodes": 0, "warnings": [], "rejected": [], "log_events": [],
            "log_counts": {}, "log_warnings": [], "n_fix_before": 0, "adapted": None, "fit_assumed_model": None,
            "last": None}


def _load_state(cdir: Path, fp: str, path: str) -> dict | None:
    f = cdir / "state.pkl"
    if not f.exists():
        return None
    try:
        with open(f, "rb") as fh:
            state = pickle.load(fh)
    except Exception as e:  # a damaged checkpoint is refused, never half-used
        raise SmootherError(f"checkpoint {f}: cannot be read ({type(e).__name__}: {e}); remove the directory "
                            f"to start afresh") from None
    if not isinstance(state, dict) or state.get("kind") != "ins_output":
        raise SmootherError(f"checkpoint {cdir}: not a checkpoint of an INS-output fixed-lag smooth; remove it or "
                            f"give another directory")
    if state.get("version") != CHECKPOINT_VERSION:
        raise SmootherError(f"checkpoint {cdir}: written by another version of ins-fg; remove it to start afresh")
    if state.get("fingerprint") != fp:
        raise SmootherError(f"checkpoint {cdir}: made from another log or other settings than {path} with these; "
                            f"remove it or give another directory")
    return state


def _save_state(cdir: Path, state: dict) -> None:
    with atomic_open(cdir / "state.pkl", "wb") as f:
        pickle.dump(state, f, protocol=pickle.HIGHEST_PROTOCOL)


def _add_warnings(have: list[str], new: list[str]) -> None:
    for s in new:
        if s in have:
            continue
        group = next((g for g in _VARYING if s.startswith(g)), None)
        if group is not None:
            if any(h.startswith(group) for h in have):
                continue
            s = s + " (the first window's figures: each window reports its own)"
        have.append(s)


def smooth_ins_output_stream(source: str | Path | VoyageLog, cfg: SmootherConfig, opts: InsOutputOptions,
                             wall0: float | None = None, on_window: Callable[[int, dict], None] | None = None,
                             add_checks: Callable[[dict, dict], None] | None = None):
    """Fixed-lag smoothing of an INS-output log, window by window (see the module docstring).

    Parameters
    ----------
    source : str, Path or VoyageLog
        The log's path (read one window's span at a time) or the log itself (sliced).
    cfg : SmootherConfig, with ``window_s`` and ``lag_s`` (s); ``checkpoint_dir`` to store and
        resume from (a path source only).
    opts : InsOutputOptions, the INS-output settings.
    wall0 : float, ``time.perf_counter()`` at the start of the run.
    on_window : callable ``(window index, info)``, optional, called after each window is stored;
        ``info`` has ``t_s`` (the end of its final span, s), ``rss_mb``, ``nodes`` and ``seconds``
        (since the start).
    add_checks : callable ``(summary, checks)``, optional, puts the log check's rejections into the
        summary (:func:`ins_fg.smoother.add_log_checks`); each window's fixes are checked by
        :func:`ins_fg.log_checks.check_log`.

    Returns
    -------
    Solution, with ``ins_errors`` and ``fixes`` as the batch's, ``summary["method"] = "fixed-lag"``
    and ``summary["fixed_lag"]`` (``windows``, ``max_window_nodes``, ``streamed``, ``windows_fit``:
    per window its span, chi-square per dof, fit verdict, failed segments and ``converged``).
    """
    wall0 = time.perf_counter() if wall0 is None else wall0
    in_memory = isinstance(source, VoyageLog)
    cdir = Path(cfg.checkpoint_dir) if cfg.checkpoint_dir else None
    if in_memory and cdir is not None:
        raise SmootherError("smoother.checkpoint_dir (--checkpoint) needs the log's path, not a log read into memory")
    src = _MemorySource(source) if in_memory else _PathSource(Path(source))
    path = str(source.path if in_memory else source)
    fp = fingerprint(path, cfg) if cdir is not None else ""
    state = None
    if cdir is not None:
        cdir.mkdir(parents=True, exist_ok=True)
        state = _load_state(cdir, fp, path)
    if state is None:
        state = _new_state(fp, path)
        state["kind"] = "ins_output"
    store = _Store(cdir)
    try:
        _run(src, state, store, cfg, opts, cdir, wall0, on_window)
        return _assemble(state, store, src, cfg, wall0, add_checks)
    finally:
        store.close()


def _run(src, state: dict, store: _Store, cfg: SmootherConfig, opts: InsOutputOptions, cdir: Path | None,
         wall0: float, on_window) -> None:
    W, lag = float(cfg.window_s), float(cfg.lag_s)
    has_reset = "/ins/reset" in src.topics
    while not state["done"]:
        w = state["window"]
        carry = state["carry"]
        t_r = time.perf_counter()
        if carry is None:
            sub = src.read(-1e9, W + FIRST_SPAN_S)
            nav = sub.nav.get("/ins/nav")
            if nav is None or len(nav) < 2:
                raise SmootherError(f"{path_of(src)}: no /ins/nav output in the log's first {W + FIRST_SPAN_S:.0f} s: "
                                    f"the fixed-lag smoother reads the log window by window from its first output "
                                    f"(smooth it in batch, method = 'batch')")
            t_first = float(nav.t_s[np.isfinite(nav.t_s)][0])
            hi_s = t_first + W
            if t_first > FIRST_SPAN_S:  # the output starts late: read the first window's span itself
                sub = src.read(t_first - READ_MARGIN_S, hi_s + READ_MARGIN_S)
            sub, last = _trim(sub, None, None, hi_s, has_reset, False)
        else:
            hi_s = carry["t_cut"] + W
            lead = _lead_s(state["opts"], state["begin"])
            sub = src.read(carry["t_cut"] - lead - READ_MARGIN_S, hi_s + READ_MARGIN_S)
            sub, last = _trim(sub, carry["t_cut"], carry["t_prev"], hi_s, has_reset, False, lead, carry["t_aid"])
        read_s = time.perf_counter() - t_r
        nav = sub.nav.get("/ins/nav")
        if carry is not None and (nav is None or len(nav) < 2):
            raise SmootherError(f"{path_of(src)}: the /ins/nav record ends at the cut node of window {w} "
                                f"({carry['t_cut']:.1f} s); smooth it in batch")
        n_fix_raw = 0 if sub.fixes is None else len(sub.fixes["t_s"])
        raw_fix_t = np.zeros(0) if sub.fixes is None else np.array(sub.fixes["t_s"])
        warn0 = list(sub.warnings)
        sub, checks = check_log(sub, imu=False)
        sub.warnings = warn0
        n_est = None
        if src.end_s is not None:
            t0w = float(nav.t_s[0])
            n_est = w + 1 + max(int(np.ceil((src.end_s - t0w - W) / (W - lag) - 1e-9)), 0)
        prog.report("fixed-lag window", w + 1, w + 1 if last else max(n_est or 0, w + 2))
        # the window's cut: the first grid node at or after window_s - lag_s from its start
        t = nav.t_s[np.isfinite(nav.t_s)]
        if carry is not None:
            t = t[t >= carry["t_cut"] - 1e-9]
        begin = state["begin"]
        o = opts if state["opts"] is None else InsOutputOptions(**state["opts"])
        dt_node = o.node_interval_s
        t_org = float(t[0]) if begin is None else begin["t_origin_s"]
        t_cut = None
        if not last:
            g_c = t_org + np.ceil((float(t[0]) + W - lag - t_org) / dt_node - 1e-9) * dt_node
            j = int(np.searchsorted(t, g_c - 1e-9))
            if j >= len(t) - 1:
                last = True
            else:
                t_cut = float(t[j])
        if begin is None:
            nv = sub.nav["/ins/nav"]
            ok = np.isfinite(nv.t_s) & np.isfinite(nv.lat_deg) & np.isfinite(nv.lon_deg)
            i0 = int(np.argmax(ok))
            nfx = src.n_fixes()
            start = WindowStart(t_origin_s=float(nv.t_s[i0]), lat0_rad=float(np.radians(nv.lat_deg[i0])),
                                lon0_rad=float(np.radians(nv.lon_deg[i0])),
                                clock=None if nfx is None else bool(o.clock_offset_sigma_s > 0 and nfx >= 3))
        else:
            start = WindowStart(begin["t_origin_s"], begin["lat0_rad"], begin["lon0_rad"], carry["free_azimuth0_rad"],
                                begin["current"], begin["damping_log"], begin["clock"],
                                CarriedPrior(**carry["prior"]), carry["t_cut"], carry["pre_node_t_s"], carry["C_ew0"])
        t_a = time.perf_counter()
        pb = InsOutputProblem(sub, cfg, o, start)
        stats = sv.new_stats()
        stats["read_s"] = read_s
        stats["build_problem_s"] = time.perf_counter() - t_a
        stats["transitions_s"] = pb.transition_s
        x, marg, used = solve(pb, cfg, stats)
        if begin is None:
            pb, x, marg, used, adapted, fit0 = _adapt_first(pb, x, marg, used, stats, sub, cfg, start)
            if adapted is not None:
                state["adapted"], state["fit_assumed_model"] = adapted, fit0
            state["opts"] = dataclasses.asdict(pb.opts)
            state["begin"] = begin = {"t_origin_s": start.t_origin_s, "lat0_rad": start.lat0_rad,
                                      "lon0_rad": start.lon0_rad, "current": pb.current_mode,
                                      "damping_log": pb.damping_log, "clock": bool(pb.clock),
                                      "nav_dt_s": float(np.median(np.diff(pb.nav["t"])))}
        N = pb.n_nodes
        if last:
            cut = N
        else:
            cut = int(np.searchsorted(pb.node_t, t_cut - 1e-9))
            cut = min(max(cut, 1), N - 2)
        t_final = float(pb.node_t[cut]) if cut < N else np.inf
        pending = None if carry is None else carry["pending"]
        parts = fit_parts(pb, x, used, None if last else cut, pending)
        verdict = fit_verdict(parts)["fit"]
        sol = make_solution(pb, x, marg, used, stats, wall0)
        state["pieces"].append(store.put(w, _piece(sol, pb, used, cut)))
        fails = [s for s in parts["segments"] if not s["ok"]]
        meta = {"t0_s": float(pb.node_t[0]), "t_end_s": float(pb.node_t[cut - 1]), "nodes": int(cut),
                "by": parts["by"], "total": parts["total"], "meas_rows": parts["meas_rows"], "n_fix": parts["n_fix"],
                "refused": parts["refused"], "n_segments": len(parts["segments"]), "failed": fails[:50],
                "n_failed": len(fails), "ok": bool(verdict["ok"]), "cost_per_dof": float(verdict["cost_per_dof"]),
                "converged": bool(stats["converged"]), "iterations": int(stats["iterations"]),
                "counts": _counts(pb, used, cut, t_final),
                "resets": int(np.sum(pb.reset_t <= t_final)) if len(pb.reset_t) else 0}
        state["windows"].append(meta)
        for k in _TIMES:
            state["times"][k] += float(stats.get(k, 0.0))
        state["iterations"] += int(stats["iterations"])
        state["max_window_nodes"] = max(state["max_window_nodes"], N)
        _add_warnings(state["warnings"], list(pb.warnings) + list(stats["warnings"]))
        state["rejected"].extend(r for r in sol.summary["rejected"] if r["t_s"] < t_final)
        for e in checks["events"]:
            ts = e.get("t_s")
            if (ts is None and w == 0) or (ts is not None and ts < t_final):
                state["log_events"].append(dict(e, index=int(e["index"]) + state["n_fix_before"]))
                if e["reason"] != "clock step":
                    state["log_warnings"].append(f"/fix: fix {int(e['index']) + state['n_fix_before']}"
                                                 + (f" at t = {ts:.3f} s" if ts is not None else "")
                                                 + f" rejected: {e['reason']}")
        for k, v in checks["counts"].items():
            state["log_counts"][k] = state["log_counts"].get(k, 0) + int(v)
        if last:
            nfit = len(fit_status(pb, x, used)["warnings"])
            extra = sol.summary["warnings"][len(pb.warnings) + len(stats["warnings"]) + nfit:]
            s_ = sol.summary
            state["last"] = {"parameters": s_["parameters"], "parameter_correlations": s_["parameter_correlations"],
                             "warnings": extra, "drift_model": s_["drift_model"],
                             "drift_model_source": s_["drift_model_source"], "state_dim": s_["state_dim"],
                             "static_dim": s_["static_dim"], "reset_source": pb.reset_source,
                             "ins_type": pb.opts.ins_type, "azimuth": pb.opts.azimuth, "substep_s": pb.opts.substep_s}
            state["done"] = True
            state["carry"] = None
        else:
            t_m = time.perf_counter()
            blocks = sv.without_node(pb.blocks(x, 0, cut + 1, None), cut)
            mp = sv.marginalise(pb, x, 0, cut, None, blocks)
            state["times"]["marginalise_s"] += time.perf_counter() - t_m
            t_nav = pb.nav["t"]
            t_prev = float(t_nav[pb.node_samp[cut] - 1])
            state["n_fix_before"] += int(np.sum(raw_fix_t <= t_prev)) if n_fix_raw else 0
            lead = _lead_s(state["opts"], state["begin"])
            nt = pb.node_t
            state["carry"] = {"t_cut": float(pb.node_t[cut]), "t_prev": t_prev,
                              "t_aid": 0.5 * float(nt[cut - 1] + nt[cut]),
                              "pre_node_t_s": np.array(nt[(nt >= nt[cut] - lead - 1e-9) & (nt < nt[cut] - 1e-9)]),
                              "free_azimuth0_rad": _free_azimuth_at(pb, cut), "pending": parts["pending"],
                              "C_ew0": np.array(pb.inp.C_ew[int(np.searchsorted(pb.g_idx, pb.node_samp[cut]))]),
                              "prior": {"A_n": np.array(mp.A_n), "A_s": np.array(mp.A_s), "b": np.array(mp.b),
                                        "X_lin": np.array(x[0][cut]), "th_lin": np.array(x[1])}}
        state["window"] = w + 1
        if cdir is not None:
            _save_state(cdir, state)
        if on_window is not None:
            on_window(w, {"t_s": meta["t_end_s"], "rss_mb": prog.resident_mb(), "nodes": N,
                          "seconds": time.perf_counter() - wall0})
        del sub, pb, x, marg, sol


def _lead_s(opts: dict, begin: dict) -> float:
    """How far before its first node a window's output is read: two sub-steps and three output
    intervals (the mean velocity over a sub-step, the acceleration from the sub-step points either
    side, and the output records those need when they are sparser than the sub-steps), s."""
    return 2.0 * float(opts["substep_s"]) + 3.0 * float(begin["nav_dt_s"]) + 2.0


def path_of(src) -> str:
    return str(src.path) if isinstance(src, _PathSource) else str(src.log.path)


def _assemble(state: dict, store: _Store, src, cfg: SmootherConfig, wall0: float, add_checks=None):
    """The Solution from the windows' final nodes and their bookkeeping."""
    from .solution import Solution, finish_summary

    pieces = store.load(state["pieces"])
    arr = {k: np.concatenate([pc[k] for pc in pieces]) if all(k in pc for pc in pieces) else None
           for k in pieces[0]}
    wins = state["windows"]
    by: dict[str, dict] = {}
    for wm in wins:
        for t, e in wm["by"].items():
            b = by.setdefault(t, {"n": 0, "rows": 0, "chi2": 0.0})
            for k in b:
                b[k] += e[k]
    failed = [s for wm in wins for s in wm["failed"]]
    q = InsOutputOptions(**state["opts"]).segment_test_probability
    parts = {"by": by, "total": sum(wm["total"] for wm in wins), "meas_rows": sum(wm["meas_rows"] for wm in wins),
             "segments": failed, "n_segments": sum(wm["n_segments"] for wm in wins),
             "n_failed": sum(wm["n_failed"] for wm in wins), "n_fix": sum(wm["n_fix"] for wm in wins),
             "refused": sum(wm["refused"] for wm in wins), "probability": q}
    verdict = fit_verdict(parts)
    fit = verdict["fit"]
    fit["windows_summed"] = len(wins)
    meas: dict = {}
    for wm in wins:
        for topic, e in wm["counts"].items():
            m = meas.setdefault(topic, {})
            for k, v in e.items():
                m[k] = v if isinstance(v, str) else m.get(k, 0) + v
    last = state["last"]
    warnings: list[str] = []
    if state["adapted"] is not None:
        a, f0 = state["adapted"], state["fit_assumed_model"]
        warnings.append(f"the assumed drift model does not fit this log's first window (chi-square per dof "
                        f"{f0['cost_per_dof']:.2f}, {f0['segments']['failed']} of {f0['segments']['n']} segments "
                        f"between fixes fail): every window solved with an added gyro Markov drift of "
                        f"{a['gyro_markov_sigma_degph']:.3g} deg/h, {a['gyro_markov_tau_h']:.3g} h "
                        f"(summary.adapted_drift_model)")
    n_bad = sum(1 for wm in wins if not wm["ok"])
    o = InsOutputOptions(**state["opts"])
    if n_bad:
        warnings.append(f"{n_bad} of {len(wins)} fixed-lag windows fail their own fit test (fixed_lag.windows_fit)"
                        + (": the drift model is adapted in the first window only (every later window carries the "
                           "marginal of its state); smooth this log in batch to adapt it to the whole voyage"
                           if o.adapt else ""))
    warnings += state["warnings"] + verdict["warnings"] + last["warnings"]
    times = state["times"]
    summary = {
        "problem": "ins_output", "method": "fixed-lag", "ins_type": last["ins_type"], "azimuth": last["azimuth"],
        "nodes": int(len(arr["t_s"])), "node_interval_s": o.node_interval_s, "substep_s": last["substep_s"],
        "state_dim": last["state_dim"], "static_dim": last["static_dim"],
        "drift_model_source": last["drift_model_source"], "drift_model": last["drift_model"],
        "resets": {"n": sum(wm["resets"] for wm in wins), "source": last["reset_source"]},
        "iterations": int(state["iterations"]), "converged": all(wm["converged"] for wm in wins),
        "final_cost": float(fit["cost"]), "fit": fit, "measurements": meas,
        "rejected": sorted(state["rejected"], key=lambda r: (r["t_s"], r["topic"])),
        "parameters": last["parameters"], "parameter_correlations": last["parameter_correlations"],
        "warnings": warnings, "time_s": {k: float(v) for k, v in times.items()},
        "fixed_lag": {"window_s": cfg.window_s, "lag_s": cfg.lag_s, "windows": len(wins),
                      "max_window_nodes": int(state["max_window_nodes"]), "streamed": isinstance(src, _PathSource),
                      "checkpoint_dir": cfg.checkpoint_dir, "windows_failed": n_bad,
                      "adaptation": "first window only",
                      "windows_fit": [{"t0_s": wm["t0_s"], "t_end_s": wm["t_end_s"], "nodes": wm["nodes"],
                                       "cost_per_dof": wm["cost_per_dof"], "ok": wm["ok"],
                                       "segments_failed": wm["n_failed"], "converged": wm["converged"]}
                                      for wm in wins]},
    }
    if state["adapted"] is not None:
        summary["fit_assumed_model"] = state["fit_assumed_model"]
        summary["adapted_drift_model"] = state["adapted"]
    if add_checks is not None:
        # each event once (the window that made its time final), and the counts from those events:
        # the windows overlap by lag_s, and a rejected fix in an overlap is seen by both
        add_checks(summary, {"events": state["log_events"],
                             "counts": counts_from_events(state["log_events"], state["log_counts"]),
                             "warnings": state["log_warnings"]})
    sol = Solution(*(arr.get(k) for k in _SOL), None, None, summary, src.start_ns)
    sol.ins_errors = {k[3:]: v for k, v in arr.items() if k.startswith("ie_")}
    sol.fixes = {"t_s": arr["fix_t_s"], "used": arr["fix_used"].astype(bool)}
    finish_summary(summary, wall0)
    return sol


def wants_fixed_lag(cfg: Any) -> bool:
    """Whether an INS-output smooth runs the fixed-lag windows (``method = "fixed-lag"``)."""
    return getattr(cfg, "method", "batch") == "fixed-lag"





def stream_options(head: VoyageLog, cfg: Any) -> InsOutputOptions:
    """The INS-output settings of a smooth (``cfg.ins_output``, and the INS type that
    :func:`.dispatch.pick_problem` finds for the log from its first span ``head``)."""
    from .dispatch import pick_problem

    over = dict(cfg.ins_output)
    ins_type = pick_problem(head, cfg.problem, cfg.ins_type)[1]
    if ins_type is not None:
        over["ins_type"] = ins_type
    return InsOutputOptions.from_dict(over)
__all__ = ["smooth_ins_output_stream", "stream_options", "wants_fixed_lag", "TOPICS"]
