"""Study benchmarks (issue 12): the semi-analytic reset-interval study, the covariance-versus-Monte-Carlo
agreement, and Dask throughput with one and two workers.

Run: ``.venv/bin/python benchmarks/bench_study.py --part reset|agreement|dask [--hours H] [--runs N]``.

* ``reset``: a semi-analytic INS on the default route, ``--hours`` (72), ``--runs`` (20), fix
  intervals 1, 2, 4, 8 and 12 h, 2 local workers; prints the wall time (the issue asks for
  <= 5 min), the per-run times (one run = one seed, every interval), the table and whether the
  smoothed RMS lies below the reset RMS at every interval.
* ``agreement``: covariance against 200 runs of the linear model and 30 of the nonlinear
  simulator, strapdown and semi-analytic, every source, every reported hour: the ratio range,
  at how many reported times it is within +-15 % against how many an exact covariance gives on
  average (a 30-run RMS scatters by about 13 %), and how many fall inside the 95 % chi-square
  band (the ``agreement_summary`` table of the study).
* ``dask``: the same runs on a ``distributed.LocalCluster`` of 1 and of 2 worker processes (one
  thread each), measured in the same process; prints the throughput ratio (the issue asks for
  >= 1.6 on 2 free cores; the machine's other load shows in the figure).
"""
from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from ins_fg.study import StudyOptions, error_budget, execute, reset_interval  # noqa: E402
from ins_fg.study.executor import RunSpec  # noqa: E402


def part_reset(hours: float, runs: int, rate: float) -> None:
    import json

    with tempfile.TemporaryDirectory() as d:
        t0 = time.perf_counter()
        r = reset_interval("default", Path(d) / "ri", StudyOptions(runs=runs, hours=hours, rate_hz=rate, workers=2,
                                                                  ins="semi_analytic", intervals_h=[1, 2, 4, 8, 12],
                                                                  progress=True))
        wall = time.perf_counter() - t0
        run_walls = [json.loads(p.read_text())["wall_s"] for p in sorted((Path(d) / "ri" / "runs").glob("*.json"))]
    print(f"semi-analytic reset-interval study: {hours:g} h, {runs} runs, 5 intervals, 2 workers: {wall:.1f} s "
          f"({'within' if wall <= 300 else 'over'} the 5 min target)")
    if run_walls:
        w = np.asarray(run_walls)
        print(f"per run (one seed, every interval: 1 free voyage, 5 smoothings, 5 reset voyages): mean {w.mean():.1f} s, "
              f"min {w.min():.1f} s, max {w.max():.1f} s; sum {w.sum():.0f} s over 2 workers "
              f"(on an otherwise idle machine the study takes about sum / 2 = {w.sum() / 2:.0f} s if each run's "
              f"time was its own; other load on the cores inflates both)")
    for row in r.results:
        print(f"  {row['interval_h']:>5g} h {row['method']:<9} rms {row['rms_m'] or float('nan'):>10.1f} m  "
              f"p95 {row['p95_m'] or float('nan'):>10.1f} m  max {row['max_m'] or float('nan'):>10.1f} m  {row['note'][:60]}")
    by = {(x["interval_h"], x["method"]): x for x in r.results}
    if all(by[(i, "smoothed")]["rms_m"] is not None for i in (1, 2, 4, 8, 12)):
        ok = all(by[(i, "smoothed")]["rms_m"] < by[(i, "reset")]["rms_m"] for i in (1, 2, 4, 8, 12))
        print(f"smoothed below reset (RMS) at every interval: {ok}")
    else:
        print("smoothed: unavailable for this INS type (see the notes)")


def part_agreement(hours: float, runs: int, rate: float) -> None:
    for ins in ("strapdown", "semi_analytic"):
        with tempfile.TemporaryDirectory() as d:
            r = error_budget("default", Path(d) / "eb", StudyOptions(runs=runs, hours=hours, rate_hz=rate, ins=ins,
                                                                    linear_runs=200, workers=2))
        for sm in r.tables["agreement_summary"]:
            exp = sm["expected_within_15pct"]
            band = "" if sm["within_band"] is None else \
                f"; inside the {sm['band_probability']:.0%} chi-square band at {sm['within_band']} of {sm['times']}"
            print(f"{ins:<14} {sm['source']:<14} {sm['comparison']:<9} MC ({sm['runs']} runs) / covariance "
                  f"{sm['min_ratio']:.3f} to {sm['max_ratio']:.3f}; within +-15 % at {sm['within_15pct']} of "
                  f"{sm['times']} reported times" + ("" if exp is None else f" (exact covariance: {exp:.1f} expected)")
                  + band)


def part_dask(n_runs: int, hours: float, rate: float) -> None:
    import distributed

    from ins_fg.scenario import load, with_overrides

    sc = with_overrides(load("default"), **{"voyage.duration_h": hours, "ins.rate_hz": rate, "ins.nav_rate_hz": 0.1})
    specs = lambda tag: [RunSpec(f"{tag}-{k}", "ins_fg.study.runs:voyage_run",  # noqa: E731
                                 {"scenario": sc.to_dict(), "overrides": {"scenario.seed": k}, "methods": ["free", "reset"],
                                  "sample_s": 60.0}) for k in range(n_runs)]
    rates = {}
    for n in (1, 2):
        with distributed.LocalCluster(n_workers=n, threads_per_worker=1, processes=True, host="127.0.0.1",
                                      dashboard_address=None) as cl, tempfile.TemporaryDirectory() as d:
            execute(specs(f"warm{n}")[:n], d, scheduler=cl.scheduler_address)  # numba caches, imports
            t0 = time.perf_counter()
            rep = execute(specs(f"n{n}"), d, scheduler=cl.scheduler_address)
            wall = time.perf_counter() - t0
            rates[n] = rep.executed / wall
            print(f"LocalCluster {n} worker(s): {rep.executed} runs in {wall:.1f} s, {rates[n]:.2f} runs/s")
    print(f"throughput ratio 2 workers / 1 worker: {rates[2] / rates[1]:.2f} (target >= 1.6)")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--part", choices=["reset", "agreement", "dask"], required=True)
    ap.add_argument("--hours", type=float)
    ap.add_argument("--runs", type=int)
    ap.add_argument("--rate", type=float, default=10.0)
    a = ap.parse_args()
    if a.part == "reset":
        part_reset(a.hours or 72.0, a.runs or 20, a.rate)
    elif a.part == "agreement":
        part_agreement(a.hours or 12.0, a.runs or 30, a.rate)
    else:
        part_dask(a.runs or 8, a.hours or 6.0, a.rate)


if __name__ == "__main__":
    np.set_printoptions(precision=3)
    main()
