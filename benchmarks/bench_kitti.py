"""KITTI side by side with GTSAM's own example (issue 10, deliverable 4).

Run: ``.venv/bin/python benchmarks/bench_kitti.py [--every 5 10 20] [--repeat 3] [--json F]``.

Both programs get the KITTI drive shipped in the gtsam wheel (``gtsam/Data/KittiEquivBiasedImu.txt``,
``KittiGps_converted.txt``, 469 GPS fixes a second apart after the first, which both skip) and the
split of the example's default: the fix ``first_gps_pose = 1`` starts the run, every ``gps_skip``-th
fix is used, and the others are withheld. The score is the horizontal RMS against the withheld
fixes. Per split the script prints one line per program.

* **GTSAM**: ``gtsam/examples/IMUKittiExampleGPS.py`` from the installed wheel, read at run time and
  changed in one place only (:data:`PATCH`): ``isam_params.setFactorization("CHOLESKY")`` becomes
  ``"QR"``. As shipped it stops at its first ISAM2 update with "Indeterminate linear system
  detected" (gtsam 4.3.0): the first pose's prior and every GPS factor give the rotation zero
  precision (``Diagonal.Precisions([0, 0, 0, ...])``), the velocity prior is 1000 m/s and the
  initial guess is a level, east-pointing car at rest, so the heading, linearised about that guess,
  is all but unobserved: the information matrix of that first update has a condition number of
  2e18 (eigenvalues 1.4e-9 to 3e9), beyond the Cholesky factorisation of the normal equations in
  double precision. QR factorises the whitened Jacobian itself (condition number 1.5e9, the
  square root) and goes through. Its ``optimize`` is called as ``main()`` calls it, with only
  ``gps_skip`` varied; its per-step printing goes to /dev/null. The runtime is that of
  ``optimize`` plus the final ``calculateEstimate`` (loading excluded), and also with its printing
  switched off.
* **ins-fg**: ``ins-fg import-csv`` with the ``kitti`` map, the same fixes (the first one, then
  every ``gps_skip``-th) in the log, ``smooth`` with ``datasets/smoother/kitti.toml`` (the
  example's own noise and bias model, see that file), positions at the withheld times from
  :meth:`~ins_fg.smoothing.solution.Solution.position_at`. The runtime is that of ``smooth`` on the
  log in memory (reading excluded).

Runtimes are the median of ``--repeat`` runs after one untimed run of each (numba and gtsam warm).
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import tempfile
import time
import types
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

import gtsam  # noqa: E402

from ins_fg import frames  # noqa: E402
from ins_fg.io.csv_import import import_csv  # noqa: E402
from ins_fg.io.mcap_log import VoyageLog, read_log  # noqa: E402
from ins_fg.smoother import SmootherConfig, smooth  # noqa: E402
from ins_fg.units import DEG  # noqa: E402

EXAMPLE = Path(gtsam.__file__).parent / "examples" / "IMUKittiExampleGPS.py"
DATA = Path(gtsam.__file__).parent / "Data"
KITTI_IMU = DATA / "KittiEquivBiasedImu.txt"
KITTI_GPS = DATA / "KittiGps_converted.txt"
CONFIG = ROOT / "datasets" / "smoother" / "kitti.toml"
PATCH = ('isam_params.setFactorization("CHOLESKY")', 'isam_params.setFactorization("QR")')
"""The one change made to GTSAM's example before running it (text replaced exactly once)."""
FIRST_GPS_POSE = 1
"""The example's ``first_gps_pose``: GPS fix 0 precedes the IMU record's 1.9 s pause and is unused."""


def split(n_fixes: int, gps_skip: int) -> tuple[np.ndarray, np.ndarray]:
    """The example's split of ``n_fixes`` GPS fixes: ``used`` (the first pose's fix and every
    ``gps_skip``-th) and ``held`` (the other fixes from ``FIRST_GPS_POSE`` on), boolean masks."""
    i = np.arange(n_fixes)
    used = (i >= FIRST_GPS_POSE) & ((i == FIRST_GPS_POSE) | (i % gps_skip == 0))
    held = (i >= FIRST_GPS_POSE) & ~used
    return used, held


def gtsam_example(quiet: bool = False) -> types.ModuleType:
    """GTSAM's ``IMUKittiExampleGPS.py`` from the installed wheel with :data:`PATCH` applied, as a
    module. ``quiet`` also silences its printing (``print`` and the graphs' and poses' ``print``)."""
    src = EXAMPLE.read_text(encoding="utf-8")
    if src.count(PATCH[0]) != 1:
        raise RuntimeError(f"{EXAMPLE}: expected exactly one {PATCH[0]!r} to patch; the example has changed")
    mod = types.ModuleType("IMUKittiExampleGPS_qr")
    mod.__file__ = str(EXAMPLE)
    exec(compile(src.replace(PATCH[0], PATCH[1]), str(EXAMPLE), "exec"), mod.__dict__)  # noqa: S102
    if quiet:
        mod.print = lambda *a, **k: None
    return mod


class _Silenced:
    """Send file descriptor 1 (Python's and the C++ library's stdout) to /dev/null."""

    def __enter__(self):
        sys.stdout.flush()
        self.fd = os.dup(1)
        self.null = os.open(os.devnull, os.O_WRONLY)
        os.dup2(self.null, 1)

    def __exit__(self, *exc):
        sys.stdout.flush()
        os.dup2(self.fd, 1)
        os.close(self.fd)
        os.close(self.null)


def run_gtsam(gps_skip: int, repeat: int = 3) -> dict:
    """GTSAM's example (QR) with ``gps_skip``: held-out horizontal RMS and max (m), runtimes (s)."""
    from gtsam import noiseModel
    from gtsam.symbol_shorthand import X

    mod = gtsam_example()
    with _Silenced():
        cal, imu, gps = mod.loadKittiData()
    # main()'s noise models, unchanged
    args = (noiseModel.Diagonal.Precisions(np.asarray([0, 0, 0, 1, 1, 1])),
            noiseModel.Diagonal.Sigmas(np.ones(3) * 1000.0),
            noiseModel.Diagonal.Sigmas(np.asarray([0.1] * 3 + [5.00e-05] * 3)),
            noiseModel.Diagonal.Precisions(np.asarray([0, 0, 0] + [1.0 / 0.07] * 3)))

    def once(m):
        with _Silenced():
            t0 = time.perf_counter()
            isam = m.optimize(gps, imu, *args, cal, FIRST_GPS_POSE, gps_skip)
            est = isam.calculateEstimate()
            return time.perf_counter() - t0, est

    once(mod)
    runs = [once(mod) for _ in range(repeat)]
    quiet = gtsam_example(quiet=True)
    graph_print = gtsam.NonlinearFactorGraph.print
    pose_print = gtsam.Pose3.print
    try:
        gtsam.NonlinearFactorGraph.print = lambda *a, **k: None
        gtsam.Pose3.print = lambda *a, **k: None
        quiet_s = [once(quiet)[0] for _ in range(repeat)]
    finally:
        gtsam.NonlinearFactorGraph.print = graph_print
        gtsam.Pose3.print = pose_print
    est = runs[-1][1]
    used, held = split(len(gps), gps_skip)
    i = np.nonzero(held)[0]
    p_est = np.array([est.atPose3(X(int(k))).translation() for k in i])
    p_gps = np.array([gps[int(k)].position for k in i])
    e = np.hypot(p_est[:, 0] - p_gps[:, 0], p_est[:, 1] - p_gps[:, 1])
    return {"program": "gtsam IMUKittiExampleGPS.py (QR)", "gps_skip": gps_skip, "used": int(used.sum()),
            "held_out": int(len(i)), "rms_m": float(np.sqrt(np.mean(e**2))), "max_m": float(e.max()),
            "runtime_s": float(np.median([r[0] for r in runs])), "runtime_quiet_s": float(np.median(quiet_s))}


def with_fixes(log: VoyageLog, mask: np.ndarray) -> VoyageLog:
    """``log`` with only the fixes ``mask`` (a boolean mask over ``log.fixes``)."""
    n = len(log.fixes["t_s"])
    fx = {k: (np.asarray(v)[mask] if np.ndim(v) and len(v) == n else v) for k, v in log.fixes.items()}
    return dataclasses.replace(log, fixes=fx)


def score_ins_fg(sol, log: VoyageLog, held: np.ndarray) -> np.ndarray:
    """Horizontal distances (m) of the solution from the withheld fixes ``held`` of ``log``."""
    fx = log.fixes
    r_fix = frames.ecef_from_lla(fx["lat_deg"][held] * DEG, fx["lon_deg"][held] * DEG, fx["height_m"][held])
    e, _ = frames.horizontal_error_m(sol.position_at(fx["t_s"][held]), r_fix)
    return e


def run_ins_fg(log: VoyageLog, gps_skip: int, cfg: SmootherConfig, repeat: int = 3) -> dict:
    """ins-fg on the same split: held-out horizontal RMS and max (m), runtime (s), the summary."""
    used, held = split(len(log.fixes["t_s"]), gps_skip)
    kl = with_fixes(log, used)
    smooth(kl, cfg)
    times, sol = [], None
    for _ in range(repeat):
        t0 = time.perf_counter()
        sol = smooth(kl, cfg)
        times.append(time.perf_counter() - t0)
    e = score_ins_fg(sol, log, held)
    s = sol.summary
    return {"program": "ins-fg smooth (raw IMU)", "gps_skip": gps_skip, "used": int(used.sum()),
            "held_out": int(held.sum()), "rms_m": float(np.sqrt(np.mean(e**2))), "max_m": float(e.max()),
            "runtime_s": float(np.median(times)), "fixes_refused": s["measurements"]["/fix"]["rejected"],
            "fit_cost_per_dof": s["fit"]["cost_per_dof"], "converged": bool(s.get("converged")),
            "iterations": s["iterations"]}


def kitti_log(out_dir: Path) -> tuple[VoyageLog, float]:
    """``ins-fg import-csv`` of the wheel's KITTI files with the ``kitti`` map, read back; and the
    time it took (s)."""
    t0 = time.perf_counter()
    out = out_dir / "kitti.mcap"
    import_csv([KITTI_IMU, KITTI_GPS], "kitti", out)
    log = read_log(out)
    return log, time.perf_counter() - t0


def line(r: dict) -> str:
    s = (f"every {r['gps_skip']:>2}th fix ({r['used']} used, {r['held_out']} withheld)  {r['program']:<34} "
         f"held-out RMS {r['rms_m']:6.3f} m  max {r['max_m']:6.2f} m  runtime {r['runtime_s']:.2f} s")
    if "runtime_quiet_s" in r:
        s += f" ({r['runtime_quiet_s']:.2f} s without its printing)"
    if "fixes_refused" in r:
        s += (f"  [{r['fixes_refused']} fixes refused, fit {r['fit_cost_per_dof']:.2f} per dof, "
              f"{r['iterations']} iterations{'' if r['converged'] else ', NOT converged'}]")
    return s


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--every", type=int, nargs="+", default=[5, 10, 20], help="gps_skip values (default 5 10 20)")
    ap.add_argument("--repeat", type=int, default=3, help="timed runs per program (median), default 3")
    ap.add_argument("--json", type=Path, default=None, help="also write the rows as JSON")
    a = ap.parse_args(argv)
    cfg = SmootherConfig.load(str(CONFIG))
    with tempfile.TemporaryDirectory() as d:
        log, import_s = kitti_log(Path(d))
    print(f"# patch to {EXAMPLE.name}: {PATCH[0]} -> {PATCH[1]}; ins-fg config {CONFIG.relative_to(ROOT)}; "
          f"import-csv + read {import_s:.2f} s (not in the runtimes)")
    rows = []
    for k in a.every:
        for r in (run_gtsam(k, a.repeat), run_ins_fg(log, k, cfg, a.repeat)):
            rows.append(r)
            print(line(r), flush=True)
    if a.json:
        a.json.write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
