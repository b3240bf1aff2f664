"""A real ship log smoothed (issue 10, deliverable 3): NBP1406, held-out GNSS fixes.

Run: ``.venv/bin/python benchmarks/bench_nbp1406.py [--data DIR] [--out out/nbp1406] [--json F]``.

``--data`` holds the NBP1406 files (default: ``../shared/datasets/nbp1406`` if present, else the
excerpt in ``datasets/nbp1406``). The setup and the reasons for it are in docs/real_logs.md:

* **dead reckoning as the INS** (the test, ``tests/test_nbp1406_smoothing.py``): ``import-nmea`` of
  the Garmin GPS, the gyrocompass and the ADCP; ``/ins/nav`` = the dead reckoning of the gyrocompass
  and the ADCP from the first kept fix; every other Garmin fix held out, the rest thinned to one
  every ``keep`` s; smoothed by ``smooth_ins_output`` (strapdown error model, defaults otherwise);
  scored on the held-out fixes, against plain dead reckoning restarted at the kept fixes.
  Rows for ``keep`` = 60, 120 (the issue's) and 300 s, and for the ADCP read as m/s.
* **the Seapath's output as the INS** (for comparison, only with the full shared files): the
  Seapath 200's ``/ins/nav`` smoothed with the same split of the Garmin fixes. Its position is its
  own GNSS receiver's, so this measures how the two receivers agree, not how a drifting output is
  bridged.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from ins_fg.io.mcap_log import LogWriter, read_log  # noqa: E402
from ins_fg.io.nmea_import import import_nmea, load_devices  # noqa: E402
from ins_fg.smoother import SmootherConfig  # noqa: E402
from ins_fg.smoothing.dead_reckoning import (corrected_output_at, holdout_smoothing,  # noqa: E402
                                             horizontal_rms_m, split_fixes)
from ins_fg.smoothing.ins_output import InsOutputOptions, smooth_ins_output  # noqa: E402

AIDS = ("NBP1406_gp02-2014-08-01.txt", "NBP1406_gyr1-2014-08-01.txt", "NBP1406_adcp-2014-08-01.txt")
SEAPATH = "NBP1406_seap-2014-08-01.txt"


def _default_data() -> Path:
    for p in (ROOT.parent / "shared", ROOT.parent.parent / "shared"):
        if (p / "datasets" / "nbp1406" / AIDS[0]).is_file():
            return p / "datasets" / "nbp1406"
    return ROOT / "datasets" / "nbp1406"


def dead_reckoning_rows(data: Path, out: Path) -> list[dict]:
    rows = []
    for unit, keeps in (("kn", (60.0, 120.0, 300.0)), ("mps", (120.0,))):
        dev = load_devices(None)
        dev["log"]["uvh_unit"] = unit
        t0 = time.perf_counter()
        mc = out / f"aids_{unit}.mcap"
        import_nmea([data / f for f in AIDS], mc, devices=dev)
        log = read_log(mc)
        import_s = time.perf_counter() - t0
        for keep in keeps:
            r = holdout_smoothing(log, out / f"work_{unit}_{keep:g}", keep_every_s=keep)
            s = r["summary"]
            rows.append({"setup": "dead reckoning as INS", "uvh_unit": unit, "keep_every_s": keep,
                         "kept": r["n_kept"], "held_out": r["n_held"], "span_s": r["span_s"][1] - r["span_s"][0],
                         "smoothed_rms_m": r["smoothed_rms_m"], "smoothed_max_m": r["smoothed_max_m"],
                         "dr_rms_m": r["dr_rms_m"], "dr_max_m": r["dr_max_m"],
                         "dr_from_first_fix_rms_m": r["dr_from_start_rms_m"],
                         "fixes_refused": s["measurements"]["/fix"]["rejected"],
                         "fit_cost_per_dof": s["fit"]["cost_per_dof"], "fit_ok": s["fit"]["ok"],
                         "current_ne_mps": np.mean(r["solution"].current_ned_mps, axis=0).round(3).tolist(),
                         "import_s": import_s, "smooth_s": r["smooth_runtime_s"]})
    return rows


def seapath_row(data: Path, out: Path, keep: float = 120.0) -> dict | None:
    """The Seapath's own output smoothed with the Garmin fixes (the Seapath's GGA not used as fixes)."""
    if not (data / SEAPATH).is_file():
        return None
    dev = load_devices(None)
    dev["gnss"]["files"], dev["gnss"]["talkers"] = ["*gp02*"], []
    mc = out / "seapath.mcap"
    import_nmea([data / SEAPATH] + [data / f for f in AIDS], mc, devices=dev)
    log = read_log(mc)
    nav, fx = log.nav["/ins/nav"], log.fixes
    kept, held = split_fixes(fx["t_s"], keep, nav.t_s[0], nav.t_s[-1])

    def ns(t):
        return np.round(np.asarray(t, float) * 1e9).astype(np.int64)

    kp = out / "seapath_kept.mcap"
    with LogWriter(kp, log.start_ns) as w:
        w.add_metadata("ins_fg.log", {"start_ns": str(log.start_ns), "source": "bench_nbp1406"})
        w.write_nav("/ins/nav", ns(nav.t_s), nav.lat_deg, nav.lon_deg, nav.height_m, nav.vel_ned_mps, nav.rpy_deg)
        w.write_fixes("/fix", ns(fx["t_s"][kept]), fx["lat_deg"][kept], fx["lon_deg"][kept], fx["height_m"][kept],
                      fx["cov_enu_m2"][kept], "gnss")
        for topic, schema in (("/heading", "ins_fg.Heading"), ("/log", "ins_fg.LogSpeed")):
            recs = log.json_topics[topic]
            w.write_json(topic, schema, ns([r["t_s"] for r in recs]), recs)
    kl = read_log(kp)
    t0 = time.perf_counter()
    sol = smooth_ins_output(kl, SmootherConfig(), InsOutputOptions(ins_type="strapdown"))
    smooth_s = time.perf_counter() - t0
    ht = fx["t_s"][held]
    m = (ht >= sol.t_s[0]) & (ht <= sol.t_s[-1])
    hl, hn = fx["lat_deg"][held][m], fx["lon_deg"][held][m]
    rms, mx, _ = horizontal_rms_m(*corrected_output_at(sol, kl.nav["/ins/nav"], ht[m]), hl, hn)
    raw, _, _ = horizontal_rms_m(np.interp(ht[m], nav.t_s, nav.lat_deg), np.interp(ht[m], nav.t_s, nav.lon_deg),
                                 hl, hn)
    s = sol.summary
    return {"setup": "Seapath output as INS", "uvh_unit": "kn", "keep_every_s": keep, "kept": int(len(kept)),
            "held_out": int(m.sum()), "span_s": float(nav.t_s[-1] - nav.t_s[0]), "smoothed_rms_m": rms,
            "smoothed_max_m": mx, "seapath_vs_garmin_rms_m": raw,
            "fixes_refused": s["measurements"]["/fix"]["rejected"],
            "fit_cost_per_dof": s["fit"]["cost_per_dof"], "fit_ok": s["fit"]["ok"], "smooth_s": smooth_s}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=None)
    ap.add_argument("--out", type=Path, default=ROOT / "out" / "nbp1406")
    ap.add_argument("--json", type=Path, default=None)
    a = ap.parse_args(argv)
    data = a.data or _default_data()
    a.out.mkdir(parents=True, exist_ok=True)
    rows = dead_reckoning_rows(data, a.out)
    sp = seapath_row(data, a.out)
    print(f"data: {data}")
    print("| setup | ADCP unit | keep every | kept / held-out | smoothed RMS (max), m | plain DR RMS (max), m | "
          "fixes refused | fit chi2/dof | smooth, s |")
    print("|---|---|---|---|---|---|---|---|---|")
    for r in rows + ([sp] if sp else []):
        dr = f"{r['dr_rms_m']:.1f} ({r['dr_max_m']:.1f})" if "dr_rms_m" in r else \
            f"Seapath vs Garmin unsmoothed {r['seapath_vs_garmin_rms_m']:.1f}"
        print(f"| {r['setup']} | {r['uvh_unit']} | {r['keep_every_s']:.0f} s | {r['kept']} / {r['held_out']} | "
              f"{r['smoothed_rms_m']:.2f} ({r['smoothed_max_m']:.1f}) | {dr} | {r['fixes_refused']} | "
              f"{r['fit_cost_per_dof']:.2f}{'' if r['fit_ok'] else ' (poor)'} | {r['smooth_s']:.2f} |")
    if a.json:
        a.json.write_text(json.dumps({"data": str(data), "rows": rows + ([sp] if sp else [])}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
