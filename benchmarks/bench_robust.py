"""Gross outlier fixes (issue 13, robust estimates): the smoothed RMS error with 5 % gross outlier
fixes against the clean-data result, and whether every outlier is flagged in the summary with its
time (against ``/truth/fix``), over several seeds.

Run: ``.venv/bin/python benchmarks/bench_robust.py [--quick]``. One line per case and seed:
the clean and the outlier RMS horizontal error at the nodes (m), their ratio, the outliers (and
how many the log check caught), the outliers missed, and the good fixes rejected.

Cases: raw strapdown IMU (1 h at 10 Hz, fixes every 10 s, 1 to 10 km; 3 h, fixes every 60 s, 5 to
50 km); semi-analytic INS output (48 h at 1 Hz, hourly fixes, 1 to 10 km).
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
sys.path.insert(0, str(ROOT / "tests"))

import ins_fg  # noqa: E402
from ins_fg.scenario import load, with_overrides  # noqa: E402
from ins_fg.simulate import simulate  # noqa: E402
from ins_fg.smoother import SmootherConfig  # noqa: E402

from helpers import node_errors  # noqa: E402

CASES = {
    "raw_imu 10 s fixes, 1-10 km": ({"voyage.duration_h": 1.0, "ins.rate_hz": 10.0, "fixes.interval_h": 10 / 3600,
                                     "fixes.outlier_min_m": 1000.0}, SmootherConfig(node_interval_s=60.0)),
    "raw_imu 60 s fixes, 5-50 km": ({"voyage.duration_h": 3.0, "ins.rate_hz": 10.0, "fixes.interval_h": 60 / 3600,
                                     "fixes.outlier_min_m": 5000.0}, SmootherConfig(node_interval_s=60.0)),
    "semi_analytic hourly fixes, 1-10 km": ({"voyage.duration_h": 48.0, "ins.type": "semi_analytic", "ins.rate_hz": 1.0,
                                             "fixes.interval_h": 1.0, "fixes.outlier_min_m": 1000.0}, SmootherConfig()),
}


def rms(sol, log) -> float:
    e, _, _ = node_errors(sol, log)
    return float(np.sqrt(np.mean(np.sum(e[:, :2] ** 2, axis=1))))


def run(name: str, over: dict, cfg: SmootherConfig, seed: int, d: Path) -> None:
    out = {}
    t0 = time.perf_counter()
    for rate in (0.0, 0.05):
        sc = with_overrides(load("default"), **{**over, "fixes.outlier_rate": rate, "scenario.seed": seed})
        p = d / f"v_{rate}.mcap"
        simulate(sc, p)
        log = ins_fg.read_log(p)
        out[rate] = (log, ins_fg.smooth(log, cfg))
    (lc, sc_), (ld, sd) = out[0.0], out[0.05]
    truth = ld.json_topics["/truth/fix"]
    t_out = {round(r["t_s"], 3) for r in truth if r["outlier"]}
    flagged = {round(r["t_s"], 3) for r in sd.summary["rejected"] if r["topic"] == "/fix" and not r.get("vertical_only")}
    a, b = rms(sc_, lc), rms(sd, ld)
    print(f"{name:38s} seed {seed}: rms clean {a:7.2f} m, outliers {b:7.2f} m, ratio {b / a:5.3f}; outliers "
          f"{len(t_out):3d} (log check {sd.summary['log_checks']['fix_gross']:3d}), missed {len(t_out - flagged)}, "
          f"good fixes rejected {len(flagged - t_out)} of {len(truth) - len(t_out)}; {time.perf_counter() - t0:.0f} s",
          flush=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="one seed per case")
    ap.add_argument("--case", choices=["raw", "ins"], help="only the raw-IMU or only the INS-output cases")
    a = ap.parse_args()
    seeds = [1] if a.quick else [1, 2, 3]
    with tempfile.TemporaryDirectory() as tmp:
        for name, (over, cfg) in CASES.items():
            if a.case and name.startswith("raw") != (a.case == "raw"):
                continue
            for seed in seeds:
                run(name, over, cfg, seed, Path(tmp))


if __name__ == "__main__":
    main()
