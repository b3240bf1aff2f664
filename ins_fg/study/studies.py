"""The accuracy studies: reset interval, error budget, INS-type comparison, rotation modulation.

Each study builds a list of independent runs (:mod:`ins_fg.study.runs`), executes the ones not
finished yet (:mod:`ins_fg.study.executor`), reduces them to tables and curves, and writes the
study directory:

* ``study.json``: the kind, the resolved base scenario, the study options, the run seeds, the
  package versions, the execution record (runs executed, reused, retried, failed), every table,
  the aggregated curves and the notes (written atomically, after the runs);
* ``runs/*.json``: each run's own error series, written as it finishes;
* ``<table>.csv`` per table, ``*.png`` figures, and ``index.html`` that shows them all offline.

Horizontal errors are pooled over every run and every grid time (``sample_s``, 60 s by default)
for ``rms_m`` (root mean square), ``max_m`` and ``p95_m``.
"""
from __future__ import annotations

import csv
import io
import json
import math
import platform
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import ScenarioError
from ..io.atomic import write_text_atomic
from ..units import NMI
from . import covariance as cv
from . import plots
from .executor import ExecutionReport, RunSpec, StudyError, execute, seed_for
from .html import write_index
from .runs import interval_label

KINDS = ("reset-interval", "error-budget", "compare-types", "rotation-modulation")
METHODS = ("free", "reset", "smoothed")
COMPARE_TYPES = ("strapdown", "semi_analytic", "geometric", "analytic", "esg")
ROTATIONS = ("none", "single_axis", "dual_axis")


@dataclass
class StudyOptions:
    """Options shared by the studies (the CLI flags of ``ins-fg study``).

    runs : Monte Carlo runs per case (voyages with different seeds).
    workers : local processes (1: in this process). scheduler : Dask address ``tcp://HOST:PORT``.
    seed : study seed; run r of every case uses the scenario seed ``seed_for(seed, r)`` (common
        random numbers across the cases). intervals_h : fix intervals of ``reset-interval``, h.
    hours : voyage length, h (overrides ``voyage.duration_h``). rate_hz : IMU rate, Hz.
    ins, gyro, accel : INS type and sensor presets (override the scenario's).
    sample_s : study grid, s (a multiple of 10 s). linear_runs : linear-model Monte Carlo runs
        per source (error budget). smoother : ``SmootherConfig`` fields for the smoothed runs.
    types : INS types of ``compare-types``. rotations : modes of ``rotation-modulation``.
    limit_nmi : the error limit of the ``reset-interval`` answer (the longest fix interval whose
        p95 horizontal error stays under it), nmi.
    retries : attempts after a worker dies. progress : progress bar.
    """

    runs: int = 5
    workers: int = 1
    scheduler: str | None = None
    seed: int = 0
    intervals_h: list = field(default_factory=lambda: [1.0, 2.0, 4.0])
    hours: float | None = None
    rate_hz: float | None = None
    ins: str | None = None
    gyro: str | None = None
    accel: str | None = None
    sample_s: float = 60.0
    linear_runs: int = 200
    smoother: dict = field(default_factory=lambda: {"node_interval_s": 60.0})
    types: list = field(default_factory=lambda: list(COMPARE_TYPES))
    rotations: list = field(default_factory=lambda: list(ROTATIONS))
    limit_nmi: float = 1.0
    retries: int = 2
    progress: bool = False

    def check(self) -> None:
        for k in ("runs", "workers", "linear_runs", "retries"):
            v = getattr(self, k)
            lo = 0 if k == "retries" else 1
            if isinstance(v, bool) or not isinstance(v, int) or v < lo:
                raise StudyError(f"--{k.replace('_', '-')} {v!r}: expected a whole number >= {lo}")
        if not (self.sample_s >= 10.0 and abs(self.sample_s / 10.0 - round(self.sample_s / 10.0)) < 1e-9):
            raise StudyError(f"sample_s {self.sample_s!r}: expected a multiple of 10 s")
        if not (isinstance(self.limit_nmi, (int, float)) and self.limit_nmi > 0):
            raise StudyError(f"--limit-nmi {self.limit_nmi!r}: expected a positive number")
        if not self.intervals_h or any(not (isinstance(x, (int, float)) and x > 0) for x in self.intervals_h):
            raise StudyError(f"--intervals {self.intervals_h!r}: expected positive durations")
        if self.scheduler is not None and not str(self.scheduler).startswith(("tcp://", "tls://", "inproc://", "ucx://")):
            raise StudyError(f"--scheduler {self.scheduler!r}: expected an address such as tcp://HOST:PORT")
        for k in ("intervals_h", "types", "rotations"):
            v = list(getattr(self, k))
            if len(set(v)) != len(v):
                raise StudyError(f"{k}: {v!r} repeats an entry")
        node = float(self.smoother.get("node_interval_s", 10.0))
        if abs(self.sample_s / node - round(self.sample_s / node)) > 1e-9:
            raise StudyError(f"smoother node_interval_s {node} s must divide the study grid sample_s {self.sample_s} s")
        bad = [t for t in self.types if t not in COMPARE_TYPES]
        if bad:
            raise StudyError(f"--types: unknown INS type {bad[0]!r}; expected some of {', '.join(COMPARE_TYPES)}")
        from ..modulation import MODES

        bad = [r for r in self.rotations if r not in MODES]
        if bad:
            raise StudyError(f"rotations: unknown mode {bad[0]!r}; expected some of {', '.join(MODES)}")


@dataclass
class StudyResult:
    """What a study returns: its directory, ``study.json`` as a dict, tables, figures and notes.

    ``tables`` maps a name to a list of row dicts (:meth:`frame` gives a pandas DataFrame);
    ``figures`` maps a name to an open matplotlib Figure, ``files`` to the PNG and CSV paths.
    """

    kind: str
    out_dir: Path
    data: dict
    tables: dict[str, list[dict]]
    figures: dict[str, Any]
    files: dict[str, str]
    notes: list[str]
    execution: ExecutionReport

    @property
    def results(self) -> list[dict]:
        """The main table (``data["results"]``)."""
        return self.data["results"]

    def frame(self, name: str = "results"):
        """A table as a pandas DataFrame."""
        import pandas as pd

        return pd.DataFrame(self.tables[name])

    @property
    def index_html(self) -> Path:
        return self.out_dir / "index.html"


# ----------------------------------------------------------------------------- scenario
def base_scenario(scenario, opts: StudyOptions):
    """The study's base scenario: loaded, with the option overrides, a nav output on the 10 s grid."""
    from ..scenario import Scenario, from_dict, load, with_overrides

    sc = scenario if isinstance(scenario, Scenario) else load(scenario)
    d = sc.to_dict()
    from ..sensors.presets import ACCEL_PRESETS, GYRO_PRESETS

    for sec, preset, table in (("gyro", opts.gyro, GYRO_PRESETS), ("accel", opts.accel, ACCEL_PRESETS)):
        if preset is not None:
            # the sensor model stays unless the preset names one (an unknown preset is refused by from_dict)
            keep = {} if "model" in table.get(preset, {}) else {k: d[sec][k] for k in ("model",) if k in d[sec]}
            d[sec] = {"preset": preset, **keep}
    if opts.ins is not None:
        d["ins"] = {**d["ins"], "type": opts.ins}
    if opts.gyro or opts.accel or opts.ins:
        sc = from_dict(d, name=sc.name, seed=sc.seed)
    over: dict = {"scenario.seed": int(opts.seed)}
    if opts.hours is not None:
        over["voyage.duration_h"] = float(opts.hours)
    if opts.rate_hz is not None:
        over["ins.rate_hz"] = float(opts.rate_hz)
    sc = with_overrides(sc, **over)
    # the study grid needs nav output every 10 s (the rate must divide the IMU rate; 10 * rate is whole)
    return with_overrides(sc, **{"ins.nav_rate_hz": 0.1})


def _versions() -> dict:
    from importlib import metadata

    from .. import __version__

    out = {"ins_fg": __version__, "python": platform.python_version()}
    for pkg in ("numpy", "scipy", "gtsam", "matplotlib", "pandas", "dask", "distributed", "numba", "mcap"):
        try:
            out[pkg] = metadata.version(pkg)
        except metadata.PackageNotFoundError:
            out[pkg] = None
    return out


def _mid_lat(sc) -> float:
    lats = [p[0] for p in sc.voyage.route]
    return float(np.mean(lats))


# ----------------------------------------------------------------------------- smoothing probe
_PROBES: dict[tuple[str, str], tuple[bool, str | None]] = {}
"""Probe verdicts of this process, by (resolved scenario TOML, smoother settings)."""


def probe_smoothing(sc, smoother: dict) -> tuple[bool, str | None]:
    """Whether the smoothing hook takes logs of this scenario's kind (INS type, rotation): a 12 min
    voyage of the same kind is simulated and handed to :func:`ins_fg.study.runs.smooth_run`
    (once per scenario and smoother settings in a process)."""
    key = (sc.to_toml(), json.dumps(smoother, sort_keys=True, default=str))
    if key not in _PROBES:
        _PROBES[key] = _probe(sc, smoother)
    return _PROBES[key]


def _probe(sc, smoother: dict) -> tuple[bool, str | None]:
    from ..scenario import with_overrides
    from ..simulate import simulate
    from ..smoother import SmootherConfig
    from .runs import log_topics, smooth_run

    tiny = with_overrides(sc, **{"voyage.duration_h": 0.2, "fixes.interval_h": 0.05, "reset.at_fixes": False})
    log = simulate(tiny, in_memory=log_topics()).log
    try:
        r = smooth_run(log, SmootherConfig(**{**smoother, "node_interval_s": 60.0}))
    except Exception as e:  # noqa: BLE001 - reported as the reason the smoothed curve is missing
        return False, f"smoothed: unavailable: the smoother failed on a 12 min probe voyage ({type(e).__name__}: {e})"
    return (True, None) if r.get("available") else (False, r["note"])


# ----------------------------------------------------------------------------- reduction
def _stats(h: np.ndarray) -> dict:
    if h.size == 0:
        return {"rms_m": None, "max_m": None, "p95_m": None}
    return {"rms_m": float(np.sqrt(np.mean(h**2))), "max_m": float(h.max()), "p95_m": float(np.percentile(h, 95))}


def _stack(results: list[dict], method: str, key: str) -> tuple[np.ndarray, np.ndarray]:
    """Times (n,) and values (runs, n) of one error series over runs (truncated to the common length)."""
    rows = [r[method] for r in results if r.get(method, {}).get("t_s") is not None]
    if not rows:
        return np.zeros(0), np.zeros((0, 0))
    n = min(len(r["t_s"]) for r in rows)
    return np.asarray(rows[0]["t_s"][:n]), np.array([r[key][:n] for r in rows], float)


def _curves(results: list[dict], method: str) -> dict | None:
    t, h = _stack(results, method, "h_m")
    if h.size == 0:
        return None
    _, n = _stack(results, method, "n_m")
    _, e = _stack(results, method, "e_m")
    out = {"t_h": (t / 3600.0).tolist(), "rms_h_m": np.sqrt(np.mean(h**2, axis=0)).tolist(),
           "mean_n_m": n.mean(axis=0).tolist(), "sd_n_m": n.std(axis=0).tolist(),
           "mean_e_m": e.mean(axis=0).tolist(), "sd_e_m": e.std(axis=0).tolist(), "runs": int(h.shape[0])}
    if all("heading_deg" in r[method] for r in results if method in r):
        _, psi = _stack(results, method, "heading_deg")
        out["rms_heading_deg"] = np.sqrt(np.mean(psi**2, axis=0)).tolist()
    return out


def _fit_note(results: list[dict], method: str, gate_m: float | None = None) -> str:
    """For smoothed rows: how many runs the smoother itself flagged (poor fit, not converged); for
    reset rows: how many runs had resets refused by the reset gate (their error then grows free)."""
    if method == "reset":
        refused = [r.get("resets_refused", 0) for r in results if "reset" in r]
        k = sum(1 for x in refused if x)
        if not k:
            return ""
        return (f"resets refused by the gate (reset.gate_m = {gate_m:g} m: the INS was farther than that from the fix) "
                f"in {k} of {len(refused)} runs, {sum(refused)} fixes in all; after a refusal the error grows free")
    if method != "smoothed":
        return ""
    summ = [r["smoothed"].get("summary", {}) for r in results if r.get("smoothed", {}).get("available")]
    poor = sum(1 for x in summ if x.get("fit_ok") is False)
    unconv = sum(1 for x in summ if x.get("converged") is False)
    parts = ([f"poor fit in {poor} of {len(summ)} runs"] if poor else []) + \
        ([f"not converged in {unconv} of {len(summ)} runs"] if unconv else [])
    return ("smoother: " + ", ".join(parts)) if parts else ""


def _n_runs(results: list[dict], method: str) -> int:
    """Runs that have an error series for ``method``."""
    return sum(1 for r in results if r.get(method, {}).get("t_s"))


def _row_stats(results: list[dict], method: str) -> dict:
    _, h = _stack(results, method, "h_m")
    s = _stats(h.ravel())
    if h.size:
        final = np.sqrt(np.mean(h[:, -1] ** 2))
        span_h = max(float(_stack(results, method, "t_s")[0][-1]) / 3600.0, 1e-9)
        s.update({"final_rms_m": float(final), "max_nmi_per_h": float(h.max() / NMI / span_h)})
    else:
        s.update({"final_rms_m": None, "max_nmi_per_h": None})
    return s


def _csv(rows: list[dict]) -> str:
    if not rows:
        return ""
    cols = list(dict.fromkeys(k for r in rows for k in r))
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=cols, lineterminator="\n")
    w.writeheader()
    for r in rows:
        w.writerow({k: ("" if r.get(k) is None else r.get(k)) for k in cols})
    return buf.getvalue()


def _finite(o):
    """NaN and inf become None (JSON)."""
    if isinstance(o, float):
        return o if math.isfinite(o) else None
    if isinstance(o, dict):
        return {k: _finite(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_finite(v) for v in o]
    if isinstance(o, np.generic):
        return _finite(o.item())
    if isinstance(o, np.ndarray):
        return _finite(o.tolist())
    return o


def _finish(kind: str, out_dir: Path, sc, opts: StudyOptions, seeds: list[int], rep: ExecutionReport,
            tables: dict, curves: dict, notes: list[str], figures: dict, extra: dict | None = None,
            main: str = "results") -> StudyResult:
    files = {}
    for name, rows in tables.items():
        p = out_dir / f"{name}.csv"
        write_text_atomic(p, _csv(rows))
        files[f"{name}.csv"] = str(p)
    for name in figures:
        files[f"{name}.png"] = str(out_dir / f"{name}.png")
    if rep.failed:
        notes = notes + [f"{len(rep.failed)} run(s) failed and are left out: " +
                         "; ".join(f"{k}: {v}" for k, v in sorted(rep.failed.items())[:5])]
    data = {"kind": kind, "complete": not rep.failed, "created_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
            "scenario": sc.to_dict(), "options": {k: v for k, v in asdict(opts).items() if k != "progress"},
            "seed": int(opts.seed), "run_seeds": seeds, "versions": _versions(), "execution": rep.to_dict(),
            "results": tables[main], "tables": tables, "curves": curves, "notes": notes,
            "files": sorted([*files, "index.html"]), **(extra or {})}
    write_text_atomic(out_dir / "study.json", json.dumps(_finite(data), indent=1))
    sections = [{"title": "Summary", "text": f"{kind} study of scenario {sc.name!r}: {sc.ins.type} INS, "
                                             f"{sc.voyage.duration_h:g} h, {opts.runs} run(s) per case, seed {opts.seed}; "
                 f"runs executed {rep.executed}, reused {rep.reused}, failed {len(rep.failed)}.", "notes": notes}]
    for name, rows in tables.items():
        sections.append({"title": f"Table: {name}", "table": rows, "links": [(f"{name}.csv", f"{name}.csv")]})
    sections.append({"title": "Figures", "images": [f"{n}.png" for n in figures]})
    sections.append({"title": "Data", "links": [("study.json", "study.json (every number, configuration, seeds, versions)")]})
    write_index(out_dir, f"ins-fg study: {kind}", sections)
    return StudyResult(kind, out_dir, data, tables, figures, files, notes, rep)


def _prepare(out_dir, opts: StudyOptions | None) -> tuple[Path, StudyOptions]:
    opts = opts or StudyOptions()
    opts.check()
    d = Path(out_dir)
    if d.exists() and not d.is_dir():
        raise StudyError(f"-o {d}: exists and is not a directory")
    d.mkdir(parents=True, exist_ok=True)
    return d, opts


# ----------------------------------------------------------------------------- voyage studies
@dataclass
class _Case:
    label: str
    overrides: dict
    methods: list
    notes: dict = field(default_factory=dict)
    """Why a method is missing, by method (``"*"``: every method)."""


def _voyage_specs(sc, cases: list[_Case], opts: StudyOptions, seeds: list[int], prefix: str) -> list[RunSpec]:
    base = sc.to_dict()
    specs = []
    for c in cases:
        if not c.methods:
            continue
        for r, s in enumerate(seeds):
            params = {"scenario": base, "name": sc.name, "overrides": {**c.overrides, "scenario.seed": s},
                      "methods": list(c.methods), "sample_s": opts.sample_s, "smoother": dict(opts.smoother)}
            specs.append(RunSpec(f"{prefix}-{c.label}-r{r}", "ins_fg.study.runs:voyage_run", params))
    return specs


def _by_case(rep: ExecutionReport, cases: list[_Case], prefix: str, runs: int) -> dict[str, list[dict]]:
    return {c.label: [rep.results[f"{prefix}-{c.label}-r{r}"] for r in range(runs)
                      if f"{prefix}-{c.label}-r{r}" in rep.results] for c in cases}


def _smoothing(sc, opts: StudyOptions, notes: list[str]) -> bool:
    ok, note = probe_smoothing(sc, opts.smoother)
    if not ok:
        notes.append(f"{sc.ins.type} INS, rotation {sc.ins.rotation}: {note}")
    return ok


def reset_refusal(sc) -> str | None:
    """Why resets at fixes do not apply to this scenario's INS (the scenario's own error), or None."""
    from ..scenario import with_overrides

    try:
        with_overrides(sc, **{"reset.at_fixes": True})
    except ScenarioError as e:
        return f"reset: not applicable: {e}"
    return None


def _methods_case(label: str, sct, over: dict, opts: StudyOptions, notes: list[str]) -> _Case:
    """A case with the methods its INS and the smoother take, and a note for each one left out."""
    methods, why = ["free"], {}
    r = reset_refusal(sct)
    if r is None:
        methods.append("reset")
    else:
        why["reset"] = f"{label}: {r}"
        notes.append(why["reset"])
    n0 = len(notes)
    if _smoothing(sct, opts, notes):
        methods.append("smoothed")
    else:
        why["smoothed"] = notes[n0]
    return _Case(label, over, methods, why)


def reset_interval(scenario, out_dir, opts: StudyOptions | None = None) -> StudyResult:
    """Position error versus fix interval for the free-inertial INS, the INS reset at fixes, and the
    smoothed log.

    Parameters
    ----------
    scenario : str, Path or Scenario
        Built-in name, TOML path or scenario.
    out_dir : path
        Study directory (created; resumed when it holds finished runs).
    opts : StudyOptions
        ``runs``, ``intervals_h``, ``workers`` / ``scheduler``, ``seed``, ...

    Returns
    -------
    StudyResult
        ``results``: rows ``{"interval_h", "method", "rms_m", "max_m", "p95_m", "final_rms_m",
        "max_nmi_per_h", "runs", "note"}``, horizontal error pooled over every run and grid time.
    """
    d, opts = _prepare(out_dir, opts)
    sc = base_scenario(scenario, opts)
    notes: list[str] = []
    why: dict[str, str] = {}
    reset_note = reset_refusal(sc)
    if reset_note:
        why["reset"] = reset_note
        notes.append(reset_note)
    smooth_ok = _smoothing(sc, opts, notes)
    if not smooth_ok:
        why["smoothed"] = notes[-1]
    seeds = [seed_for(opts.seed, r) for r in range(opts.runs)]
    intervals = [float(x) for x in opts.intervals_h]
    methods = ["free"] + ([] if reset_note else ["reset"]) + (["smoothed"] if smooth_ok else [])
    cases = [_Case(interval_label(ih), {"fixes.interval_h": ih, "fixes.enabled": True}, methods, why)
             for ih in intervals]
    notes.append("free-inertial error does not depend on the fix interval (the same seeds serve every interval): "
                 "one free voyage per run stands for every row" +
                 ("; its log, with each interval's fixes (exactly those a simulation at that interval draws), is what "
                  "is smoothed" if smooth_ok else ""))
    base = sc.to_dict()
    specs = [RunSpec(f"ri-r{r}", "ins_fg.study.runs:reset_interval_run",
                     {"scenario": base, "name": sc.name, "overrides": {"scenario.seed": s}, "intervals_h": intervals,
                      "methods": methods, "sample_s": opts.sample_s, "smoother": dict(opts.smoother)})
             for r, s in enumerate(seeds)]
    rep = execute(specs, d, opts.workers, opts.scheduler, opts.progress, opts.retries)
    runs = [rep.results[f"ri-r{r}"] for r in range(opts.runs) if f"ri-r{r}" in rep.results]
    res = {c.label: [{**({"free": x["free"]} if "free" in x else {}), **x["intervals"].get(c.label, {})} for x in runs]
           for c in cases}
    rows, curves = [], {}
    first = cases[0].label
    for c, ih in zip(cases, intervals):
        for method in METHODS:
            src = res[c.label]
            if method in why:
                rows.append({"interval_h": ih, "method": method, "rms_m": None, "max_m": None, "p95_m": None,
                             "final_rms_m": None, "max_nmi_per_h": None, "runs": 0, "note": why[method]})
                continue
            st = _row_stats(src, method)
            n = _n_runs(src, method)
            rows.append({"interval_h": ih, "method": method, **st, "runs": n,
                         "note": _fit_note(src, method, sc.reset.gate_m)})
            cu = _curves(src, method)
            if cu:
                curves[f"{c.label}/{method}"] = cu
    lat = _mid_lat(sc)
    figs = {}
    groups = {}
    for method in METHODS:
        groups[method] = [r["rms_m"] for r in rows if r["method"] == method]
    figs["error_vs_interval"] = _interval_plot(d / "error_vs_interval.png", intervals, rows,
                                               f"{sc.ins.type}: horizontal error vs fix interval ({opts.runs} runs)")
    figs["rms_by_interval"] = plots.bars(d / "rms_by_interval.png", [f"{x:g} h" for x in intervals], groups,
                                         "horizontal RMS error by fix interval", "RMS error, m", logy=True)
    for c in cases:
        panel_h, panel_n = [], []
        for method in METHODS:
            cu = curves.get(f"{c.label}/{method}") or (curves.get(f"{first}/free") if method == "free" else None)
            if not cu:
                continue
            panel_h.append({"t_h": cu["t_h"], "y": cu["rms_h_m"], "label": f"{method}: RMS over runs"})
            mn, sd = np.asarray(cu["mean_n_m"]), np.asarray(cu["sd_n_m"])
            panel_n.append({"t_h": cu["t_h"], "y": mn, "lo": mn - sd, "hi": mn + sd, "label": f"{method}: mean",
                            "band_label": f"{method}: +-1 sigma over runs"})
        name = f"error_vs_time_{c.label}"
        figs[name] = plots.error_panels(d / f"{name}.png", [
            {"curves": panel_h, "ylabel": "horizontal error, m", "logy": True},
            {"curves": panel_n, "ylabel": "north error, m"}], lat,
            f"{sc.ins.type}, fixes every {c.label}: error vs time")
    answer = []
    for method in METHODS:
        ok = [r["interval_h"] for r in rows if r["method"] == method and r["p95_m"] is not None]
        if not ok:
            continue
        if method == "free":
            p95 = next(r["p95_m"] for r in rows if r["method"] == "free")
            answer.append({"method": "free", "limit_nmi": float(opts.limit_nmi), "longest_interval_h": None,
                           "note": f"uses no fixes: p95 {p95:.0f} m over the {sc.voyage.duration_h:g} h voyage, "
                                   f"{'under' if p95 < opts.limit_nmi * NMI else 'over'} {opts.limit_nmi:g} nmi"})
            continue
        below = [r["interval_h"] for r in rows if r["method"] == method and r["p95_m"] is not None
                 and r["p95_m"] < opts.limit_nmi * NMI]
        answer.append({"method": method, "limit_nmi": float(opts.limit_nmi),
                       "longest_interval_h": max(below) if below else None,
                       "note": "" if below else f"p95 over {opts.limit_nmi:g} nmi at every interval tried"})
    lines = [f"{a['method']}: fixes every {a['longest_interval_h']:g} h keep the p95 error under {a['limit_nmi']:g} nmi"
             if a["longest_interval_h"] is not None else f"{a['method']}: {a['note']}" for a in answer]
    notes.insert(0, "answer: " + "; ".join(lines) + f" (intervals tried: {', '.join(f'{x:g} h' for x in intervals)})")
    return _finish("reset-interval", d, sc, opts, seeds, rep, {"results": rows, "answer": answer}, curves, notes, figs)


def _interval_plot(path, intervals, rows, title):
    fig, ax = plots.figure()
    a = ax[0, 0]
    colors = {"free": "tab:red", "reset": "tab:blue", "smoothed": "tab:green"}
    for method in METHODS:
        rr = [r for r in rows if r["method"] == method and r["rms_m"] is not None]
        if not rr:
            a.plot([], [], color=colors[method], label=f"{method}: unavailable")
            continue
        x = [r["interval_h"] for r in rr]
        a.plot(x, [r["rms_m"] for r in rr], "o-", color=colors[method], label=f"{method} RMS")
        a.plot(x, [r["p95_m"] for r in rr], "s--", color=colors[method], alpha=0.7, label=f"{method} p95")
        a.plot(x, [r["max_m"] for r in rr], "^:", color=colors[method], alpha=0.5, label=f"{method} max")
    a.set_xscale("log")
    a.set_yscale("log")
    from matplotlib.ticker import NullFormatter

    a.set_xticks(intervals)
    a.set_xticklabels([f"{x:g}" for x in intervals])
    a.xaxis.set_minor_formatter(NullFormatter())
    a.set_xlabel("fix interval, h")
    a.set_ylabel("horizontal error, m")
    a.axhline(NMI, color="k", lw=0.8, ls=":", label="1 nmi")
    a.set_title(title)
    a.grid(alpha=0.3, which="both")
    a.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    return plots.save(fig, path)


def _case_study(kind: str, sc, cases: list[_Case], d: Path, opts: StudyOptions, notes: list[str], key: str,
                prefix: str) -> StudyResult:
    seeds = [seed_for(opts.seed, r) for r in range(opts.runs)]
    specs = _voyage_specs(sc, cases, opts, seeds, prefix)
    rep = execute(specs, d, opts.workers, opts.scheduler, opts.progress, opts.retries)
    res = _by_case(rep, cases, prefix, opts.runs)
    rows, curves = [], {}
    for c in cases:
        for method in METHODS:
            if method not in c.methods:
                note = c.notes.get(method) or c.notes.get("*") or "not run"
                rows.append({key: c.label, "method": method, "rms_m": None, "max_m": None, "p95_m": None,
                             "final_rms_m": None, "max_nmi_per_h": None, "runs": 0, "note": note})
                continue
            rows.append({key: c.label, "method": method, **_row_stats(res[c.label], method),
                         "runs": _n_runs(res[c.label], method), "note": _fit_note(res[c.label], method, sc.reset.gate_m)})
            cu = _curves(res[c.label], method)
            if cu:
                curves[f"{c.label}/{method}"] = cu
    lat = _mid_lat(sc)
    figs = {}
    labels = [c.label for c in cases]
    groups = {m: [next(r["rms_m"] for r in rows if r[key] == lb and r["method"] == m) for lb in labels] for m in METHODS}
    figs["rms_by_case"] = plots.bars(d / "rms_by_case.png", labels, groups, f"{kind}: horizontal RMS error",
                                     "RMS error, m", logy=True)
    for method in METHODS:
        cs = [c for c in cases if f"{c.label}/{method}" in curves]
        if not cs:
            continue
        panel_h = [{"t_h": curves[f"{c.label}/{method}"]["t_h"], "y": curves[f"{c.label}/{method}"]["rms_h_m"],
                    "label": c.label} for c in cs]
        panel_n = []
        for c in cs:
            cu = curves[f"{c.label}/{method}"]
            mn, sd = np.asarray(cu["mean_n_m"]), np.asarray(cu["sd_n_m"])
            panel_n.append({"t_h": cu["t_h"], "y": mn, "lo": mn - sd, "hi": mn + sd, "label": f"{c.label}: mean",
                            "band_label": f"{c.label}: +-1 sigma"})
        figs[f"error_vs_time_{method}"] = plots.error_panels(d / f"error_vs_time_{method}.png", [
            {"curves": panel_h, "ylabel": "horizontal RMS error, m", "logy": True},
            {"curves": panel_n, "ylabel": "north error, m"}], lat, f"{kind}, {method}: error vs time ({opts.runs} runs)")
    return _finish(kind, d, sc, opts, seeds, rep, {"results": rows}, curves, notes, figs)


def compare_types(scenario, out_dir, opts: StudyOptions | None = None) -> StudyResult:
    """The INS types with comparable sensors on the same voyage (same seeds): free, reset and
    smoothed. The rate-gyro types keep the scenario's gyros and the ESG INS gets the ``esg_typical``
    rotors (see :data:`ESG_GYRO_PRESET`); a type the scenario cannot take is listed with the
    reason, and a smoother that does not take a type's logs leaves its smoothed row unavailable.

    Returns rows ``{"ins_type", "method", "rms_m", "max_m", "p95_m", "final_rms_m", "max_nmi_per_h",
    "runs", "note"}``.
    """
    d, opts = _prepare(out_dir, opts)
    sc = base_scenario(scenario, opts)
    notes: list[str] = []
    cases = []
    for t in opts.types:
        try:
            sct, over, note = _scenario_for_type(sc, t)
        except ScenarioError as e:
            msg = f"{t}: skipped: {e}"
            notes.append(msg)
            cases.append(_Case(t, {}, [], {"*": msg}))
            continue
        if note:
            notes.append(note)
        cases.append(_methods_case(t, sct, over, opts, notes))
    return _case_study("compare-types", sc, cases, d, opts, notes, "ins_type", "ct")


RATE_GYRO_PRESET = "nav_rlg"
ESG_GYRO_PRESET = "esg_typical"
"""Comparable gyros across the types: an ESG INS gets the ``esg_typical`` rotors (an RMS drift of
about 0.003 deg/h at rest, the ``nav_rlg`` turn-on bias), the rate-gyro types keep the scenario's
gyros (or get ``nav_rlg`` when the scenario's are ESG rotors)."""


def _scenario_for_type(sc, t: str):
    """The base scenario turned into INS type ``t`` with comparable sensors: (scenario, dotted
    overrides for the runs, note or None). Raises ScenarioError when the type cannot take them."""
    from ..scenario import from_dict, with_overrides

    d = sc.to_dict()
    note = None
    esg_gyros = d["gyro"].get("model") == "esg"
    if t == "esg" and not esg_gyros:
        d["gyro"] = {"preset": ESG_GYRO_PRESET}
        note = f"esg: gyro preset {ESG_GYRO_PRESET!r} (electrostatic rotors; RMS drift about 0.003 deg/h at rest)"
    elif t != "esg" and esg_gyros:
        d["gyro"] = {"preset": RATE_GYRO_PRESET}
        note = f"{t}: gyro preset {RATE_GYRO_PRESET!r} in place of the scenario's electrostatic rotors"
    d["ins"] = {**d["ins"], "type": t, "rotation": "none"}
    if t == "strapdown":
        d["gyro"] = {**d["gyro"], "model": "rlg", "torquer_scale_factor_ppm": [0.0] * 3}
    elif t != "semi_analytic":
        d["gyro"] = {**d["gyro"], "torquer_scale_factor_ppm": [0.0] * 3} if "torquer_scale_factor_ppm" in d["gyro"] \
            else d["gyro"]
    sct = from_dict(d, name=sc.name, seed=sc.seed)
    # the runs rebuild each case from its resolved sections
    over = {f"{sec}.{k}": v for sec in ("ins", "gyro") for k, v in asdict(getattr(sct, sec)).items()}
    sct = with_overrides(sc, **over) if over else sct
    return sct, over, note



def rotation_modulation(scenario, out_dir, opts: StudyOptions | None = None) -> StudyResult:
    """A strapdown INS with no, single-axis and dual-axis rotation modulation: free, reset and
    smoothed (the smoothed curve appears once the smoother accepts rotating-IMU logs).

    Returns rows ``{"rotation", "method", "rms_m", "max_m", "p95_m", "final_rms_m", "max_nmi_per_h",
    "runs", "note"}``.
    """
    from ..scenario import with_overrides

    d, opts = _prepare(out_dir, opts)
    sc = base_scenario(scenario, opts)
    if sc.ins.type != "strapdown":
        raise StudyError(f"rotation-modulation: ins.type = {sc.ins.type!r}; rotation modulation is a strapdown technique")
    notes: list[str] = []
    cases = []
    for mode in opts.rotations:
        over = {"ins.rotation": mode}
        sct = with_overrides(sc, **over)
        cases.append(_methods_case(mode, sct, over, opts, notes))
    return _case_study("rotation-modulation", sc, cases, d, opts, notes, "rotation", "rm")


# ----------------------------------------------------------------------------- error budget
def error_budget(scenario, out_dir, opts: StudyOptions | None = None) -> StudyResult:
    """Each error source alone and their root-sum-square over time, for one INS type and scenario:
    covariance analysis with the linear error model, Monte Carlo of the linear model
    (``linear_runs`` per source) and Monte Carlo of the nonlinear simulator (``runs`` per source,
    and ``runs`` with every source at once), side by side.

    Returns
    -------
    StudyResult
        ``results``: one row per source ``{"source", "kind", "label", "t_h", "cov_rms_m",
        "linear_mc_rms_m", "nonlinear_mc_rms_m", "share_pct"}`` at the end of the voyage
        (``share_pct``: the source's share of the RSS variance); ``agreement``: the same per
        reported time with the ratios ``linear_mc_rms_m / cov_rms_m`` and ``nonlinear_mc_rms_m /
        cov_rms_m``.
    """
    d, opts = _prepare(out_dir, opts)
    sc = base_scenario(scenario, opts)
    if sc.ins.type not in ("strapdown", "semi_analytic", "geometric", "analytic"):
        raise StudyError(f"error-budget: the linear error model covers strapdown, semi_analytic, geometric and "
                         f"analytic INS, not {sc.ins.type!r}")
    notes = ["errors are free-inertial (no resets, no damping): the linear error model has neither"]
    if sc.reset.damping:
        notes.append("the scenario's velocity damping is switched off in every run of this study")
    sources = cv.sources_of(sc)
    if not sources:
        raise StudyError(f"error-budget: scenario {sc.name!r} has no error source (perfect sensors, no initial errors)")
    t_s = np.arange(0.0, sc.duration_s + 1e-6, opts.sample_s)
    inp, _ = cv.model_inputs(sc.to_dict(), t_s, sc.name)
    seeds = [seed_for(opts.seed, r) for r in range(opts.runs)]
    base = sc.to_dict()
    specs = []
    batch = 50
    for j, src in enumerate(sources):
        s_use = cv.initial_source(src, inp) if src.kind == "initial" else src
        if src.linear and src.kind not in ("fixed", "initial"):
            for b in range(0, opts.linear_runs, batch):
                specs.append(RunSpec(f"eb-lin-{src.name}-b{b // batch}", "ins_fg.study.runs:linear_mc_run",
                                     {"scenario": base, "name": sc.name, "t_s": t_s.tolist(), "source": asdict(s_use),
                                      "runs": min(batch, opts.linear_runs - b), "seed": seed_for(opts.seed, 1000 + j, b)}))
        n_nl = 1 if src.kind in ("fixed", "initial") else opts.runs
        for r in range(n_nl):
            specs.append(RunSpec(f"eb-nl-{src.name}-r{r}", "ins_fg.study.runs:source_run",
                                 {"scenario": base, "name": sc.name, "sample_s": opts.sample_s,
                                  "overrides": {**cv.alone_overrides(src), "scenario.seed": seeds[r]}}))
    for r in range(opts.runs):
        specs.append(RunSpec(f"eb-nl-all-r{r}", "ins_fg.study.runs:source_run",
                             {"scenario": base, "name": sc.name, "sample_s": opts.sample_s,
                              "overrides": {"reset.at_fixes": False, "reset.damping": False, "scenario.seed": seeds[r]}}))
    rep = execute(specs, d, opts.workers, opts.scheduler, opts.progress, opts.retries)

    t_h = t_s / 3600.0
    report_every = max(1, int(math.ceil(sc.voyage.duration_h / 24.0)))
    rep_idx = [int(np.argmin(np.abs(t_h - k))) for k in np.arange(report_every, sc.voyage.duration_h + 1e-9, report_every)]
    if not rep_idx:
        rep_idx = [len(t_h) - 1]
    curves: dict = {"t_h": t_h.tolist()}
    per = []
    total_var = np.zeros(len(t_s))
    for src in sources:
        s_use = cv.initial_source(src, inp) if src.kind == "initial" else src
        c = {"label": src.label, "kind": src.kind}
        if src.linear:
            cov = cv.covariance(inp, s_use)
            c["cov_rms_h_m"] = cov["rms_h_m"]
            c["cov_sigma_n_m"] = cov["sigma_n_m"]
            c["cov_sigma_e_m"] = cov["sigma_e_m"]
            c["cov_ne_m2"] = cov["cov_ne_m2"]
            c["cov_mean_n_m"] = cov["mean_n_m"]
            total_var += cov["rms_h_m"] ** 2
            if src.kind in ("fixed", "initial"):
                c["linear_mc_rms_h_m"] = cov["rms_h_m"]  # deterministic: one run is the whole distribution
            else:
                parts = [rep.results[s.run_id] for s in specs if s.run_id.startswith(f"eb-lin-{src.name}-b")
                         and s.run_id in rep.results]
                nr = sum(p["runs"] for p in parts)
                if nr:
                    ss = sum(np.asarray(p["sum_sq_n_m2"]) + np.asarray(p["sum_sq_e_m2"]) for p in parts)
                    c["linear_mc_rms_h_m"] = np.sqrt(ss / nr)
                c["linear_mc_runs"] = nr
        nl = [rep.results[s.run_id] for s in specs if s.run_id.startswith(f"eb-nl-{src.name}-r") and s.run_id in rep.results]
        if nl:
            tt, h = _stack(nl, "free", "h_m")
            c["nonlinear_mc_rms_h_m"] = _on_times(tt, np.sqrt(np.mean(h**2, axis=0)), t_s)
            c["nonlinear_mc_runs"] = len(nl)
        per.append((src, c))
        curves[src.name] = c
    rss = np.sqrt(total_var)
    curves["rss"] = {"cov_rms_h_m": rss}
    nl_all = [rep.results[f"eb-nl-all-r{r}"] for r in range(opts.runs) if f"eb-nl-all-r{r}" in rep.results]
    if nl_all:
        tt, h = _stack(nl_all, "free", "h_m")
        curves["rss"]["nonlinear_mc_rms_h_m"] = _on_times(tt, np.sqrt(np.mean(h**2, axis=0)), t_s)
        _, n_all = _stack(nl_all, "free", "n_m")
        curves["rss"]["nonlinear_n_m_runs"] = _on_times(tt, n_all, t_s)
    nl_only = [s.name for s in sources if not s.linear]
    if nl_only:
        notes.append("outside the linear model (nonlinear Monte Carlo only, not in the RSS): " + ", ".join(nl_only))

    def val(c, key, i):
        v = c.get(key)
        return None if v is None else float(np.asarray(v)[i])

    last = len(t_s) - 1
    rows = []
    for src, c in per:
        cv_ = val(c, "cov_rms_h_m", last)
        rows.append({"source": src.name, "kind": src.kind, "label": src.label, "t_h": float(t_h[last]),
                     "cov_rms_m": cv_, "linear_mc_rms_m": val(c, "linear_mc_rms_h_m", last),
                     "nonlinear_mc_rms_m": val(c, "nonlinear_mc_rms_h_m", last),
                     "share_pct": (100.0 * cv_**2 / total_var[last]) if (cv_ is not None and total_var[last] > 0) else None})
    rows.append({"source": "rss", "kind": "all", "label": "root-sum-square of the linear sources", "t_h": float(t_h[last]),
                 "cov_rms_m": float(rss[last]), "linear_mc_rms_m": None,
                 "nonlinear_mc_rms_m": val(curves["rss"], "nonlinear_mc_rms_h_m", last), "share_pct": 100.0})
    agreement = []
    random_kinds = ("constant", "markov", "random_walk", "white")
    P_all = {k: np.zeros(len(t_s)) for k in ("nn", "ee", "ne")}
    for src, c in per:
        if "cov_ne_m2" not in c:
            continue
        for k, key in (("nn", "cov_sigma_n_m"), ("ee", "cov_sigma_e_m")):
            P_all[k] = P_all[k] + np.asarray(c[key]) ** 2
        P_all["ne"] = P_all["ne"] + np.asarray(c["cov_ne_m2"])
    for src, c in per:
        random_src = src.kind in random_kinds
        for i in rep_idx:
            cov_v = val(c, "cov_rms_h_m", i)
            lin, nlv = val(c, "linear_mc_rms_h_m", i), val(c, "nonlinear_mc_rms_h_m", i)
            row = {"source": src.name, "t_h": float(t_h[i]), "cov_rms_m": cov_v, "linear_mc_rms_m": lin,
                   "ratio_linear": (lin / cov_v) if (lin is not None and cov_v) else None,
                   "nonlinear_mc_rms_m": nlv,
                   "ratio_nonlinear": (nlv / cov_v) if (nlv is not None and cov_v) else None,
                   "runs_linear": c.get("linear_mc_runs") if random_src else None,
                   "runs_nonlinear": c.get("nonlinear_mc_runs")}
            if random_src and "cov_ne_m2" in c:
                P = (float(c["cov_sigma_n_m"][i]) ** 2, float(c["cov_sigma_e_m"][i]) ** 2, float(c["cov_ne_m2"][i]))
                row.update(_ratio_band("linear", c.get("linear_mc_runs"), P))
                row.update(_ratio_band("nonlinear", c.get("nonlinear_mc_runs"), P))
            agreement.append(row)
    only_random = all(src.kind in random_kinds or not src.linear for src, _ in per)
    n_all = len(nl_all) if nl_all else None
    for i in rep_idx:
        nlv = val(curves["rss"], "nonlinear_mc_rms_h_m", i)
        row = {"source": "rss", "t_h": float(t_h[i]), "cov_rms_m": float(rss[i]), "linear_mc_rms_m": None,
               "ratio_linear": None, "nonlinear_mc_rms_m": nlv,
               "ratio_nonlinear": (nlv / rss[i]) if (nlv is not None and rss[i] > 0) else None,
               "runs_linear": None, "runs_nonlinear": n_all}
        if only_random:
            row.update(_ratio_band("nonlinear", n_all, (P_all["nn"][i], P_all["ee"][i], P_all["ne"][i])))
        agreement.append(row)
    summary = _agreement_summary(agreement)
    for sm in summary:
        if sm["comparison"] == "nonlinear" and sm["expected_within_15pct"] is not None:
            notes.append(f"covariance vs nonlinear Monte Carlo, {sm['source']} ({sm['runs']} runs): within +-15 % at "
                         f"{sm['within_15pct']} of {sm['times']} reported times (an exact covariance gives about "
                         f"{sm['expected_within_15pct']:.1f}: a {sm['runs']}-run RMS scatters by about "
                         f"{100 / math.sqrt(2 * sm['runs']):.0f} %); inside the 95 % chi-square band at "
                         f"{sm['within_band']} of {sm['times']}")

    lat = _mid_lat(sc)
    figs = {}
    curves_src = []
    for src, c in per:
        if "cov_rms_h_m" in c:
            line = {"t_h": t_h, "y": c["cov_rms_h_m"], "label": f"{src.name}: covariance"}
            curves_src.append(line)
    curves_src.append({"t_h": t_h, "y": rss, "label": "RSS (covariance)", "lw": 2.5, "color": "k"})
    if "nonlinear_mc_rms_h_m" in curves["rss"]:
        curves_src.append({"t_h": t_h, "y": curves["rss"]["nonlinear_mc_rms_h_m"], "label": "all sources: nonlinear MC RMS",
                           "color": "k", "ls": "--"})
    figs["budget_vs_time"] = plots.error_vs_time(d / "budget_vs_time.png", _positive(curves_src), lat,
                                                 f"error budget: {sc.ins.type}, {sc.name}", "horizontal error (RMS), m", True)
    # covariance vs Monte Carlo, one panel per source group
    cmp_curves = []
    for j, (src, c) in enumerate([pc for pc in per if "cov_rms_h_m" in pc[1]]):
        col = f"C{j % 10}"
        cmp_curves.append({"t_h": t_h, "y": c["cov_rms_h_m"], "label": f"{src.name}: covariance", "color": col})
        if "linear_mc_rms_h_m" in c and src.kind not in ("fixed", "initial"):
            cmp_curves.append({"t_h": t_h[rep_idx], "y": np.asarray(c["linear_mc_rms_h_m"])[rep_idx],
                               "label": f"{src.name}: linear MC", "marker": "o", "color": col})
        if "nonlinear_mc_rms_h_m" in c:
            cmp_curves.append({"t_h": t_h[rep_idx], "y": np.asarray(c["nonlinear_mc_rms_h_m"])[rep_idx],
                               "label": f"{src.name}: nonlinear MC", "marker": "x", "color": col})
    figs["covariance_vs_monte_carlo"] = plots.error_vs_time(
        d / "covariance_vs_monte_carlo.png", _positive(cmp_curves), lat,
        "covariance analysis (lines) against Monte Carlo (o linear model, x nonlinear simulator)",
        "horizontal error (RMS), m", True)
    n_sig = np.sqrt(sum(np.asarray(c["cov_sigma_n_m"]) ** 2 + np.asarray(c["cov_mean_n_m"]) ** 2
                        for _, c in per if "cov_sigma_n_m" in c))
    env = [{"t_h": t_h, "y": np.zeros_like(t_h), "lo": -n_sig, "hi": n_sig, "label": "covariance: 0",
            "band_label": "covariance: +-1 sigma north", "color": "tab:blue", "lw": 0.5}]
    if "nonlinear_n_m_runs" in curves["rss"]:
        for k, y in enumerate(np.asarray(curves["rss"]["nonlinear_n_m_runs"])):
            env.append({"t_h": t_h, "y": y, "label": "nonlinear runs" if k == 0 else None, "color": "tab:red", "lw": 0.7})
    figs["north_envelope"] = plots.error_vs_time(d / "north_envelope.png", env, lat,
                                                 "north error: nonlinear runs (all sources) in the +-1 sigma envelope",
                                                 "north error, m")
    figs["budget_bars"] = plots.bars(d / "budget_bars.png", [r["source"] for r in rows],
                                     {"covariance": [r["cov_rms_m"] for r in rows],
                                      "linear MC": [r["linear_mc_rms_m"] for r in rows],
                                      "nonlinear MC": [r["nonlinear_mc_rms_m"] for r in rows]},
                                     f"horizontal RMS error at {t_h[last]:g} h by error source", "RMS error, m", logy=True)
    figs["agreement_ratio"] = _agreement_plot(d / "agreement_ratio.png", agreement, lat,
                                              f"Monte Carlo RMS / covariance sigma: {sc.ins.type}, {sc.name}")
    extra = {"sources": [asdict(s) for s in sources]}
    return _finish("error-budget", d, sc, opts, seeds, rep,
                   {"results": rows, "agreement": agreement, "agreement_summary": summary}, curves, notes, figs, extra)


BAND_PROBABILITY = 0.95
"""Probability of the chi-square band of a Monte Carlo RMS ratio reported by the error budget."""


def _ratio_band(comparison: str, runs, P: tuple[float, float, float]) -> dict:
    """Where the ratio ``Monte Carlo RMS / covariance RMS`` of ``runs`` runs falls when the covariance
    is exact: the two-sided :data:`BAND_PROBABILITY` band and the probability of +-15 %.

    The sum over the runs of ``n^2 + e^2`` is a sum of chi-square(1) terms weighted by the
    eigenvalues of the 2x2 north/east covariance ``P = (P_nn, P_ee, P_ne)``; it is taken as
    ``c chi2(nu)`` with the moments matched (Satterthwaite): ``nu = runs (tr P)^2 / tr(P^2)``,
    between ``runs`` (one axis dominates) and ``2 runs`` (equal, uncorrelated axes)."""
    from scipy import stats

    keys = [f"dof_{comparison}", f"band_{comparison}_lo", f"band_{comparison}_hi", f"p15_{comparison}"]
    nn, ee, ne = P
    tr2 = nn * nn + ee * ee + 2.0 * ne * ne
    if not runs or not (tr2 > 0):
        return dict.fromkeys(keys)
    nu = runs * (nn + ee) ** 2 / tr2
    a = (1.0 - BAND_PROBABILITY) / 2.0
    ch = stats.chi2(nu)
    return dict(zip(keys, [float(nu), math.sqrt(ch.ppf(a) / nu), math.sqrt(ch.ppf(1.0 - a) / nu),
                           float(ch.cdf(1.15**2 * nu) - ch.cdf(0.85**2 * nu))]))


def _agreement_summary(agreement: list[dict]) -> list[dict]:
    """Per source and comparison (linear / nonlinear Monte Carlo against the covariance): at how many
    reported times the RMS ratio is within +-15 %, how many an exact covariance would give on
    average (the sum of the per-time probabilities), and how many fall inside the chi-square band."""
    out = []
    for src in dict.fromkeys(a["source"] for a in agreement):
        rows = [a for a in agreement if a["source"] == src]
        for comp in ("linear", "nonlinear"):
            rr = [a for a in rows if a.get(f"ratio_{comp}") is not None]
            if not rr:
                continue
            r = np.array([a[f"ratio_{comp}"] for a in rr])
            banded = [a for a in rr if a.get(f"band_{comp}_lo") is not None]
            runs_key = "runs_" + comp
            out.append({"source": src, "comparison": comp, "runs": rr[0].get(runs_key), "times": len(rr),
                        "within_15pct": int(np.sum(np.abs(r - 1.0) <= 0.15)),
                        "expected_within_15pct": (float(sum(a[f"p15_{comp}"] for a in banded)) if banded else None),
                        "within_band": (int(sum(a[f"band_{comp}_lo"] <= a[f"ratio_{comp}"] <= a[f"band_{comp}_hi"]
                                                for a in banded)) if banded else None),
                        "band_probability": BAND_PROBABILITY if banded else None,
                        "min_ratio": float(r.min()), "max_ratio": float(r.max())})
    return out


def _agreement_plot(path, agreement: list[dict], lat: float, title: str):
    """Monte Carlo RMS / covariance ratio against time, linear (top) and nonlinear (bottom), with
    the +-15 % lines and the chi-square band an exact covariance gives (grey: the union over the
    sources of their bands, which differ only through the degrees of freedom)."""
    panels = []
    for comp in ("linear", "nonlinear"):
        cs = []
        band: dict[float, list[float]] = {}
        for j, src in enumerate(dict.fromkeys(a["source"] for a in agreement)):
            rr = [a for a in agreement if a["source"] == src and a.get(f"ratio_{comp}") is not None]
            if not rr:
                continue
            cs.append({"t_h": [a["t_h"] for a in rr], "y": [a[f"ratio_{comp}"] for a in rr], "label": src,
                       "marker": "o-", "color": f"C{j % 10}"})
            for a in rr:
                if a.get(f"band_{comp}_lo") is not None:
                    lo, hi = band.get(a["t_h"], [math.inf, -math.inf])
                    band[a["t_h"]] = [min(lo, a[f"band_{comp}_lo"]), max(hi, a[f"band_{comp}_hi"])]
        if not cs:
            continue
        span = max(max(c["t_h"]) for c in cs)
        for y, lab in ((1.15, "+-15 %"), (0.85, None)):
            cs.append({"t_h": [0.0, span], "y": [y, y], "label": lab, "color": "k", "ls": ":", "lw": 1.0})
        runs = next((a.get(f"runs_{comp}") for a in agreement if a.get(f"runs_{comp}")), None)
        if band:
            tb = sorted(band)
            cs.insert(0, {"t_h": tb, "y": [1.0] * len(tb), "lo": [band[t][0] for t in tb], "hi": [band[t][1] for t in tb],
                          "label": "1 (exact)", "color": "0.5", "lw": 0.8,
                          "band_label": f"{BAND_PROBABILITY:.0%} chi-square band, exact covariance"})
        panels.append({"curves": cs, "ylabel": f"{comp} MC RMS / covariance" + (f" ({runs} runs)" if runs else "")})
    if not panels:
        panels = [{"curves": [], "ylabel": "ratio"}]
    return plots.error_panels(path, panels, lat, title)


def _on_times(t_src: np.ndarray, y: np.ndarray, t_dst: np.ndarray) -> np.ndarray:
    """Values at ``t_dst`` (grid times; NaN where the source has none)."""
    y = np.asarray(y, float)
    ms_src = np.round(np.asarray(t_src) * 1e3).astype(np.int64)
    ms_dst = np.round(t_dst * 1e3).astype(np.int64)
    out = np.full(y.shape[:-1] + (len(t_dst),), np.nan)
    _, i_d, i_s = np.intersect1d(ms_dst, ms_src, return_indices=True)
    out[..., i_d] = y[..., i_s]
    return out


def _positive(curves: list[dict]) -> list[dict]:
    """Curves for a log axis: zeros become NaN (not drawn)."""
    out = []
    for c in curves:
        y = np.asarray(c["y"], float).copy()
        y[~(y > 0)] = np.nan
        out.append({**c, "y": y})
    return out


STUDIES = {"reset-interval": reset_interval, "error-budget": error_budget, "compare-types": compare_types,
           "rotation-modulation": rotation_modulation}


def run_study(kind: str, scenario, out_dir, opts: StudyOptions | None = None) -> StudyResult:
    """Run the study named ``kind`` (one of :data:`KINDS`)."""
    if kind not in STUDIES:
        raise StudyError(f"study {kind!r}: expected one of {', '.join(KINDS)}")
    return STUDIES[kind](scenario, out_dir, opts)
