"""Month-long strapdown voyages (issue 13): time and peak memory of simulation, fixed-lag and batch
smoothing, and the fixed-lag memory curve, printed and written as JSON, not asserted.

Parts (``--part``, default ``simulate,fixed-lag``):

* ``simulate``: ``ins-fg simulate default`` for ``--days`` days at ``--rate`` Hz with fixes every
  ``--fix-interval`` (no resets; the default scenario's EM log and gyrocompass), into ``--dir``.
* ``fixed-lag``: the streamed fixed-lag smoother on that log (``--window``, ``--lag``; default
  6 h and 1 h, the smoother's defaults), in a child process; the child reports after every window
  its resident set (the memory curve), its CPU time and the wall time. ``--windows N`` stops it
  after N windows and projects the whole run from the CPU and wall time per voyage hour of the
  windows after the first. ``--tree DIR`` runs another source tree's smoother (e.g. a git
  worktree of an older commit: before and after in one run); ``--repeat-trees`` alternates.
* ``batch``: ``ins-fg smooth`` (batch) on the same log, in a child process.
* ``accuracy``: the batch and the streamed fixed lag at each ``--accuracy-windows`` pair (window /
  lag, h; default ``6/1,2/1``) on a log the batch can hold (e.g. 2 days at 50 Hz), in one child:
  the fixed lag's differences from the batch in units of the batch's sigmas (horizontal position,
  heading, velocity; max, median, 99th percentile), its sigmas over the batch's, and both RMS
  errors against ``/truth/nav``.

Every child runs under a resident-set guard: the parent reads its ``VmRSS`` every second and
stops it (SIGKILL) above ``--mem-limit-gb``; each child's peak (``VmHWM``, ``ru_maxrss`` from
``wait4``) and wall time are recorded. For the 90-day curve use ``--days 90 --rate 10``.

Run: ``.venv/bin/python benchmarks/bench_month.py --dir /tmp/month --days 30 --rate 50``.
"""
from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PY = sys.executable

FIXED_LAG_CHILD = r"""
import sys, time
sys.path.insert(0, {root!r})
from ins_fg.smoother import SmootherConfig
from ins_fg.smoothing import streaming
wall0 = time.perf_counter()
cfg = SmootherConfig(method="fixed-lag", window_s={window}, lag_s={lag}, checkpoint_dir={ckpt!r})
class Enough(Exception):
    pass
def hook(w, info):
    print(f"WINDOW {{w}} {{info['t_s']:.1f}} {{info['rss_mb']:.1f}} {{time.perf_counter() - wall0:.2f}} "
          f"{{time.process_time():.2f}}", flush=True)
    if {windows} and w + 1 >= {windows}:
        raise Enough
try:
    sol = streaming.smooth_raw_imu_stream({log!r}, cfg, wall0, on_window=hook)
except Enough:
    print("STOPPED after {windows} windows", flush=True)
    raise SystemExit(0)
sol.to_mcap({out!r})
import json
s = sol.summary
print("SUMMARY " + json.dumps({{k: s[k] for k in ("nodes", "iterations", "converged", "runtime_s", "peak_rss_mb",
                                             "time_split_s", "measurements", "fixed_lag")}}, default=str), flush=True)
"""


ACCURACY_CHILD = r"""
import sys, time, json
sys.path.insert(0, {root!r})
import numpy as np
from ins_fg import frames
from ins_fg.io.mcap_log import read_log
from ins_fg.smoother import SmootherConfig, smooth

def truth_errors(sol, log):
    tr = log.nav["/truth/nav"]
    _, i1, i2 = np.intersect1d(np.round(tr.t_s * 1e3).astype(np.int64), np.round(sol.t_s * 1e3).astype(np.int64),
                               return_indices=True)
    e = frames.error_ned_m(sol.r_e_m[i2], frames.ecef_from_lla(np.radians(tr.lat_deg[i1]), np.radians(tr.lon_deg[i1]),
                                                               tr.height_m[i1]))
    dpsi = (sol.geodetic()[4][i2, 2] - tr.rpy_deg[i1, 2] + 180.0) % 360.0 - 180.0
    return float(np.sqrt(np.mean(e[:, 0] ** 2 + e[:, 1] ** 2))), float(np.sqrt(np.mean(dpsi ** 2)))

def stats(z):
    return {{"max": float(z.max()), "median": float(np.median(z)), "p99": float(np.percentile(z, 99))}}

log = read_log({log!r})
t = time.process_time()
batch = smooth(log, SmootherConfig())
rb = truth_errors(batch, log)
print("RESULT " + json.dumps({{"run": "batch", "cpu_s": time.process_time() - t, "nodes": len(batch.t_s),
                               "horiz_rms_m": rb[0], "heading_rms_deg": rb[1]}}), flush=True)
psi_b = batch.geodetic()[4][:, 2]
for W, lag in {pairs!r}:
    t = time.process_time()
    s = smooth({log!r}, SmootherConfig(method="fixed-lag", window_s=W * 3600.0, lag_s=lag * 3600.0))
    cpu = time.process_time() - t
    if not np.array_equal(s.t_s, batch.t_s):
        raise SystemExit("the fixed lag's nodes are not the batch's")
    d = frames.error_ned_m(s.r_e_m, batch.r_e_m)
    zh = np.hypot(d[:, 0], d[:, 1]) / np.hypot(batch.pos_sigma_ned_m[:, 0], batch.pos_sigma_ned_m[:, 1])
    zpsi = np.abs((s.geodetic()[4][:, 2] - psi_b + 180.0) % 360.0 - 180.0) / batch.rpy_sigma_deg[:, 2]
    zv = np.linalg.norm(s.v_e_mps - batch.v_e_mps, axis=1) / np.linalg.norm(batch.vel_sigma_ned_mps, axis=1)
    ratio = s.pos_sigma_ned_m[:, :2] / batch.pos_sigma_ned_m[:, :2]
    r = truth_errors(s, log)
    print("RESULT " + json.dumps({{"run": f"fixed-lag {{W:g}} h / {{lag:g}} h", "cpu_s": cpu,
                                   "windows": s.summary["fixed_lag"]["windows"], "horiz_pos_over_sigma": stats(zh),
                                   "heading_over_sigma": stats(zpsi), "vel_over_sigma": stats(zv),
                                   "pos_sigma_ratio": [float(ratio.min()), float(ratio.max())], "horiz_rms_m": r[0],
                                   "heading_rms_deg": r[1], "converged": bool(s.summary["converged"]),
                                   "fit_ok": bool(s.summary["fit"]["ok"])}}), flush=True)
"""


def _status(pid: int) -> dict:
    out = {}
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith(("VmRSS:", "VmHWM:")):
                    out[line.split(":")[0]] = int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return out


def run_child(cmd: list[str], limit_mb: float, log_path: Path, every_s: float = 1.0, pythonpath: Path = ROOT) -> dict:
    """Run ``cmd``; sample its resident set; kill it above ``limit_mb``. Returns wall time, exit
    status, peak RSS (MiB), the RSS samples ``[(t_s, rss_mb)]`` and its stdout lines."""
    t0 = time.perf_counter()
    with open(log_path, "w") as logf:
        proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=logf, text=True, cwd=ROOT,
                                env={**os.environ, "PYTHONPATH": str(pythonpath)})
        os.set_blocking(proc.stdout.fileno(), False)
        samples, lines, hwm, killed = [], [], 0.0, False
        buf = ""
        while True:
            st = _status(proc.pid)
            if "VmRSS" in st:
                samples.append((round(time.perf_counter() - t0, 1), st["VmRSS"]))
                hwm = max(hwm, st.get("VmHWM", 0.0))
                if st["VmRSS"] > limit_mb and not killed:
                    proc.send_signal(signal.SIGKILL)
                    killed = True
            try:
                chunk = proc.stdout.read()
            except (BlockingIOError, TypeError):
                chunk = None
            if chunk:
                buf += chunk
                *done, buf = buf.split("\n")
                for ln in done:
                    lines.append(ln)
                    logf.write(ln + "\n")
                    logf.flush()
            pid, status, ru = os.wait4(proc.pid, os.WNOHANG)
            if pid:
                rest = proc.stdout.read() or ""
                lines.extend((buf + rest).splitlines())
                break
            time.sleep(every_s)
    return {"cmd": " ".join(cmd[:4]), "wall_s": time.perf_counter() - t0, "exit": os.waitstatus_to_exitcode(status),
            "killed_over_limit": killed, "peak_rss_mb": max(hwm, ru.ru_maxrss / 1024.0), "rss_samples": samples,
            "lines": lines}


def fixed_lag_run(a, tree: Path, log: Path, d: Path, tag: str, limit: float) -> dict:
    """One streamed fixed-lag child of source tree ``tree``: its windows ``(index, end of the
    final span s, RSS MiB, wall s, CPU s)``, summary, and the projection of the whole run."""
    code = FIXED_LAG_CHILD.format(root=str(tree), window=a.window, lag=a.lag, ckpt=a.checkpoint, log=str(log),
                                  out=str(d / f"fixed_lag_{tag}.mcap"), windows=int(a.windows))
    r = run_child([PY, "-c", code], limit, d / f"fixed_lag_{tag}.log", pythonpath=tree)
    curve = [tuple(float(x) for x in ln.split()[1:]) for ln in r["lines"] if ln.startswith("WINDOW")]
    summ = next((json.loads(ln[8:]) for ln in r["lines"] if ln.startswith("SUMMARY ")), None)
    out = {**{k: v for k, v in r.items() if k not in ("lines",)}, "windows": curve, "summary": summ,
           "window_s": a.window, "lag_s": a.lag}
    if len(curve) >= 3:
        (_, t_a, _, w_a, c_a), (_, t_b, _, w_b, c_b) = curve[0], curve[-1]
        hours = (t_b - t_a) / 3600.0
        end_h = _log_hours(log)
        out["after_first"] = {"windows": len(curve) - 1, "voyage_h": hours, "cpu_s_per_window": (c_b - c_a) / (len(curve) - 1),
                              "wall_s_per_window": (w_b - w_a) / (len(curve) - 1),
                              "cpu_s_per_voyage_h": (c_b - c_a) / hours, "wall_s_per_voyage_h": (w_b - w_a) / hours}
        if end_h is not None:
            rest = end_h - t_b / 3600.0
            out["projected_whole_run"] = {"log_h": end_h, "cpu_s": c_b + rest * (c_b - c_a) / hours,
                                          "wall_s": w_b + rest * (w_b - w_a) / hours}
    return out


def _log_hours(log: Path) -> float | None:
    """The log's span, h (its summary's last message time against the metadata's start)."""
    sys.path.insert(0, str(ROOT))
    from ins_fg.io.mcap_log import log_end_ns, log_start_ns

    s, e = log_start_ns(log), log_end_ns(log)
    return None if s is None or e is None else (e - s) / 3.6e12


def report_run(r: dict, tag: str, every: int) -> None:
    curve = r["windows"]
    print(f"fixed-lag {tag} [{r.get('name', '')}]: {r['wall_s']:.0f} s, peak {r['peak_rss_mb']:.0f} MiB, exit "
          f"{r['exit']}, {len(curve)} windows", flush=True)
    if "after_first" in r:
        f = r["after_first"]
        print(f"  after the first window: {f['cpu_s_per_window']:.2f} s CPU and {f['wall_s_per_window']:.2f} s wall a "
              f"window, {f['cpu_s_per_voyage_h']:.3f} s CPU a voyage hour")
    if "projected_whole_run" in r:
        pj = r["projected_whole_run"]
        print(f"  whole {pj['log_h']:.0f} h log, projected: {pj['cpu_s'] / 60:.1f} min CPU, {pj['wall_s'] / 60:.1f} min wall")
    print("  window  voyage_h  rss_MiB  wall_s   cpu_s")
    for i, (w, t, rss, wall, cpu) in enumerate(curve):
        if i % every == 0 or i == len(curve) - 1:
            print(f"  {int(w):6d}  {t / 3600:8.1f}  {rss:7.0f}  {wall:6.0f}  {cpu:6.0f}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dir", default="/tmp/ins_fg_month", help="where the logs and results go")
    ap.add_argument("--days", type=float, default=30.0)
    ap.add_argument("--rate", type=float, default=50.0, help="IMU rate, Hz")
    ap.add_argument("--fix-interval", default="1h")
    ap.add_argument("--window", type=float, default=21600.0, help="fixed-lag window, s")
    ap.add_argument("--lag", type=float, default=3600.0, help="fixed-lag lag, s")
    ap.add_argument("--part", default="simulate,fixed-lag", help="comma-separated: simulate, fixed-lag, batch, accuracy")
    ap.add_argument("--log", help="an existing log to smooth (skips simulate)")
    ap.add_argument("--checkpoint", help="fixed-lag checkpoint directory (resumes a stopped benchmark run)")
    ap.add_argument("--accuracy-windows", default="6/1,2/1", help="accuracy: window/lag pairs, h, comma-separated")
    ap.add_argument("--windows", type=int, default=0, help="fixed lag: stop after this many windows (0: all)")
    ap.add_argument("--tree", action="append", default=None,
                    help="source tree(s) whose smoother the fixed-lag part runs (default: this one); repeat it to "
                         "compare trees in one run")
    ap.add_argument("--repeat-trees", type=int, default=1, help="with several --tree: alternate them this often")
    ap.add_argument("--mem-limit-gb", type=float, default=10.0)
    ap.add_argument("--node-interval", type=float, default=None, help="batch: the smoother's node interval, s "
                    "(default: its own, 10 s)")
    ap.add_argument("--curve-every", type=int, default=24, help="print the RSS every N windows")
    a = ap.parse_args(argv)
    d = Path(a.dir)
    d.mkdir(parents=True, exist_ok=True)
    parts = set(a.part.split(","))
    tag = Path(a.log).stem if a.log else f"{a.days:g}d_{a.rate:g}hz"
    log = Path(a.log) if a.log else d / f"month_{tag}.mcap"
    res_path = d / f"bench_month_{tag}.json"
    results = json.loads(res_path.read_text()) if res_path.exists() else {}
    limit = a.mem_limit_gb * 1024.0
    if "simulate" in parts and not a.log:
        r = run_child([PY, "-m", "ins_fg", "simulate", "default", "-o", str(log), "--hours", str(24 * a.days), "--rate",
                       str(a.rate), "--fix-interval", a.fix_interval, "--summary", str(d / f"sim_{tag}.json"), "-q"],
                      limit, d / f"sim_{tag}.log", every_s=5.0)
        results["simulate"] = {k: v for k, v in r.items() if k not in ("lines", "rss_samples")}
        results["simulate"]["log_bytes"] = log.stat().st_size if log.exists() else None
        print(f"simulate {tag}: {r['wall_s']:.0f} s, peak {r['peak_rss_mb']:.0f} MiB, exit {r['exit']}", flush=True)
    if "fixed-lag" in parts:
        trees = [Path(t).resolve() for t in (a.tree or [str(ROOT)])]
        runs = []
        for rep in range(a.repeat_trees if len(trees) > 1 else 1):
            for tree in trees:
                name = "new" if tree == ROOT else tree.name
                r = fixed_lag_run(a, tree, log, d, tag, limit)
                r.update(tree=str(tree), name=name, repeat=rep)
                runs.append(r)
                report_run(r, tag, a.curve_every)
        results["fixed_lag"] = runs[-1] if len(runs) == 1 else runs
    if "batch" in parts:
        ni = [] if a.node_interval is None else ["--node-interval", f"{a.node_interval:g}s"]
        r = run_child([PY, "-m", "ins_fg", "smooth", str(log), "-o", str(d / f"batch_{tag}.mcap"), "--summary",
                       str(d / f"batch_{tag}.json"), *ni], limit, d / f"batch_{tag}.log", every_s=2.0)
        results["batch"] = {k: v for k, v in r.items() if k not in ("lines",)}
        print(f"batch {tag}: {r['wall_s']:.0f} s, peak {r['peak_rss_mb']:.0f} MiB, exit {r['exit']}"
              f"{' (stopped at the memory limit)' if r['killed_over_limit'] else ''}", flush=True)
    if "accuracy" in parts:
        pairs = [tuple(float(v) for v in pr.split("/")) for pr in a.accuracy_windows.split(",")]
        r = run_child([PY, "-c", ACCURACY_CHILD.format(root=str(ROOT), log=str(log), pairs=pairs)], limit,
                      d / f"accuracy_{tag}.log", every_s=2.0)
        rows = [json.loads(ln[7:]) for ln in r["lines"] if ln.startswith("RESULT ")]
        results["accuracy"] = {"rows": rows, "peak_rss_mb": r["peak_rss_mb"], "exit": r["exit"]}
        print(f"accuracy {tag} (exit {r['exit']}, peak {r['peak_rss_mb']:.0f} MiB):")
        for row in rows:
            print("  " + json.dumps(row))
    res_path.write_text(json.dumps(results, indent=1, default=str))
    print(f"results: {res_path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
