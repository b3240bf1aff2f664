"""INS-output smoothing benchmarks (issue 9): accuracy of every INS type on a 72 h voyage, speed
and memory at 3 and 30 days with 60 s nodes, and the shared solver against GTSAM's own
Levenberg-Marquardt on the same 10,000-node graph of Python custom factors.

Run: ``.venv/bin/python benchmarks/bench_ins_output.py [--quick] [--repeat N] [--days30 PATH]``.
Prints one line per figure; speed figures are medians of ``--repeat`` runs in this process.
The 30-day log is simulated on first use (about 5 min) and kept at ``--days30``.

``--part month --days30 PATH [--base TREE]`` (issue 13): the month-long INS-output figures, each
in a fresh subprocess: the read of what ``ins-fg smooth`` reads and the smooth, timed apart, with
the peak RSS of each (VmHWM, reset between them), then ``ins-fg smooth`` end to end (its peak
RSS). With ``--base`` (a checkout of other code, e.g. ``git worktree add /tmp/base 600ea96``) the
same is run with that code on the same log, and the two solutions are compared (largest
difference of the means in sigmas, and of the sigmas relative).

``--part fixedlag90 [--days 90] [--long PATH] [--window H --lag H] [--split]`` (issue 13): the
streamed fixed-lag smooth (``ins_fg.smooth(path, method="fixed-lag")``, read window by window) of
a long semi-analytic voyage with 1 Hz INS output, simulated on first use at ``--long`` (a day
takes about 25 s of CPU to simulate); prints the resident set after every window (the memory
curve) and the peak within it, the wall and CPU time, and the process peak; ``--split`` adds
where the resident set is (glibc's heap, anonymous mappings, CPython's small-object arenas).
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from ins_fg import frames  # noqa: E402
from ins_fg.progress import resident_mb  # noqa: E402
from ins_fg.io.mcap_log import read_log  # noqa: E402
from ins_fg.scenario import from_dict  # noqa: E402
from ins_fg.simulate import simulate  # noqa: E402
from ins_fg.smoother import SmootherConfig  # noqa: E402
from ins_fg.smoothing import solver as sv  # noqa: E402
from ins_fg.smoothing.ins_output import InsOutputOptions, InsOutputProblem, smooth_ins_output  # noqa: E402
from ins_fg.units import DEG  # noqa: E402

ROUTE = [[45.0, -30.0], [46.0, -20.0], [44.0, -10.0], [45.0, 0.0], [40.0, 10.0]]


def scenario(ins_type: str, hours: float, nav_rate_hz: float, seed: int = 1):
    g = {"bias_sigma_degph": 0.007, "markov_sigma_degph": 0.004, "markov_tau_h": 6.0}
    if ins_type != "strapdown":
        g["model"] = "floated"
    sc = from_dict({"voyage": {"duration_h": hours, "route": ROUTE, "speed_kn": 15.0},
                    "ins": {"type": ins_type, "rate_hz": 1.0 if ins_type != "strapdown" else 10.0,
                            "nav_rate_hz": nav_rate_hz},
                    "gyro": g, "accel": {"bias_sigma_ug": 30.0},
                    "init": {"pos_error_ned_m": [30.0, -20.0, 0.0], "vel_error_ned_mps": [0.02, -0.01, 0.0],
                             "att_error_deg": [0.002, -0.002, 0.05]},
                    "fixes": {"enabled": True, "interval_h": 4.0, "sigma_m": 30.0},
                    "reset": {"at_fixes": True, "kind": "position", "gate_m": 1e6}})
    return dataclasses.replace(sc, seed=seed)


def horizontal_rms(log, t_s, r_e_m) -> float:
    tru = log.nav["/truth/nav"]
    r_t = frames.ecef_from_lla(np.interp(t_s, tru.t_s, tru.lat_deg) * DEG, np.interp(t_s, tru.t_s, tru.lon_deg) * DEG,
                               np.interp(t_s, tru.t_s, tru.height_m))
    e = frames.error_ned_m(r_e_m, r_t)
    return float(np.sqrt(np.mean(e[:, 0] ** 2 + e[:, 1] ** 2)))


def ins_at(log, t_s):
    ins = log.nav["/ins/nav"]
    return frames.ecef_from_lla(np.interp(t_s, ins.t_s, ins.lat_deg) * DEG, np.interp(t_s, ins.t_s, ins.lon_deg) * DEG,
                                np.interp(t_s, ins.t_s, ins.height_m))


def accuracy(tmp: Path, hours: float) -> None:
    print(f"# accuracy: {hours:g} h, drift 0.007 deg/h constant + 0.004 deg/h Markov (6 h), 30 m fixes every 4 h, "
          f"position resets at the fixes")
    for typ in ("semi_analytic", "geometric", "analytic", "strapdown"):
        p = tmp / f"acc_{typ}_{hours:g}.mcap"
        if not p.exists():
            simulate(scenario(typ, hours, 0.1), p)
        log = read_log(p, with_imu=False)
        sol = smooth_ins_output(log, SmootherConfig())
        rs, ri = horizontal_rms(log, sol.t_s, sol.r_e_m), horizontal_rms(log, sol.t_s, ins_at(log, sol.t_s))
        within = []
        for name, v in sol.summary["parameters"].items():
            if v["truth"] is not None and v["sigma"] < 0.7 * v["prior_sigma"]:
                within.append(abs(v["estimate"] - v["truth"]) / v["sigma"])
        print(f"{typ:14s} smoothed RMS {rs:8.1f} m   reset INS RMS {ri:8.1f} m   ratio {rs / ri:.3f}   "
              f"observed drifts |est - truth| / sigma max {max(within) if within else float('nan'):.2f} "
              f"({len(within)} params)   fit ok {sol.summary['fit']['ok']}   {sol.summary['runtime_s']:.2f} s")


def _reset_peak() -> bool:
    """Reset the process's peak resident set (Linux: ``/proc/self/clear_refs``), so that the next
    reading of VmHWM is the peak of what follows."""
    try:
        with open("/proc/self/clear_refs", "w") as f:
            f.write("5")
        return True
    except OSError:
        return False


def _peak_mb() -> float:
    try:
        for line in open("/proc/self/status"):
            if line.startswith("VmHWM:"):
                return float(line.split()[1]) / 1024.0
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def speed(path3: Path, path30: Path, repeat: int) -> None:
    print("# speed: semi-analytic, 1 Hz INS output, 60 s nodes (the log read is timed apart: issue 13)")
    res = {}
    for label, p in (("3 d", path3), ("30 d", path30)):
        if not p.exists():
            t0 = time.perf_counter()
            simulate(scenario("semi_analytic", 24.0 * (3 if label == "3 d" else 30), 1.0), p)
            print(f"(simulated {label} in {time.perf_counter() - t0:.0f} s)")
        t0 = time.perf_counter()
        log = read_log(p, with_imu=False, topics=["/ins/nav", "/fix", "/ins/reset", "/log", "/heading", "/truth/nav"])
        read_s = time.perf_counter() - t0
        rss_read = _peak_mb()
        ts, peaks = [], []
        for _ in range(repeat):
            sol = None
            exact = _reset_peak()
            t0 = time.perf_counter()
            sol = smooth_ins_output(log, SmootherConfig())
            ts.append(time.perf_counter() - t0)
            peaks.append(_peak_mb())
        res[label] = float(np.median(ts))
        print(f"{label:5s} nodes {sol.summary['nodes']:6d}  smooth median {res[label]:6.2f} s (of {repeat})  "
              f"peak RSS while smoothing {max(peaks):7.0f} MB{'' if exact else ' (process peak)'}  "
              f"read {read_s:6.1f} s (peak {rss_read:.0f} MB with /truth/nav)  split {sol.summary['time_s']}  "
              f"RMS {horizontal_rms(log, sol.t_s, sol.r_e_m):.0f} m")
        del log, sol
    print(f"30 d / 3 d time ratio {res['30 d'] / res['3 d']:.2f} (target <= 11)")


def lm_versus_solver(path: Path, nodes: int) -> None:
    import gtsam

    print(f"# GTSAM Levenberg-Marquardt on Python CustomFactors against the shared solver, same {nodes}-node graph")
    log = read_log(path, with_imu=False, topics=["/ins/nav", "/fix", "/ins/reset"])
    nav = log.nav["/ins/nav"]
    keep = nav.t_s <= nav.t_s[0] + 60.0 * (nodes - 1) + 1e-6
    log.nav["/ins/nav"] = dataclasses.replace(nav, t_s=nav.t_s[keep], lat_deg=nav.lat_deg[keep],
                                              lon_deg=nav.lon_deg[keep], height_m=nav.height_m[keep],
                                              vel_ned_mps=nav.vel_ned_mps[keep], rpy_deg=nav.rpy_deg[keep], extra={})
    cfg = SmootherConfig(robust="none")
    pb = InsOutputProblem(log, cfg, InsOutputOptions())
    x0 = pb.zero_state()
    t0 = time.perf_counter()
    st = sv.new_stats()
    x = sv.gauss_newton(pb, x0, max_iterations=5, stats=st)
    ours = time.perf_counter() - t0
    c_ours = sv.cost(pb.blocks(x, 0, pb.n_nodes, None))
    g, vals, to_steps = sv.linear_custom_graph(pb, x0)
    for solver_type in ("MULTIFRONTAL_CHOLESKY", "MULTIFRONTAL_QR"):
        t0 = time.perf_counter()
        params = gtsam.LevenbergMarquardtParams()
        params.setLinearSolverType(solver_type)
        try:
            opt = gtsam.LevenbergMarquardtOptimizer(g, vals, params)
            res = opt.optimize()
            lm = time.perf_counter() - t0
            d, ds = to_steps(res)
            c_lm = sv.cost(pb.blocks(pb.retract(x0, d, ds, 0), 0, pb.n_nodes, None))
            note = f"{opt.iterations()} iterations, cost {c_lm:.6g}"
        except RuntimeError as e:
            lm = time.perf_counter() - t0
            note = f"failed: {str(e).strip().splitlines()[0]}"
        print(f"nodes {pb.n_nodes}, factors {g.size()}: shared solver {ours:.3f} s ({st['iterations']} iterations, "
              f"cost {c_ours:.6g}); GTSAM LM ({solver_type}) on CustomFactors {lm:.3f} s ({note}); "
              f"LM / ours = {lm / ours:.1f}x (goal >= 50)")


_CHILD = r"""
import dataclasses, json, sys, time
import numpy as np
from ins_fg.io.mcap_log import read_log
from ins_fg.smoother import INPUT_TOPICS, SmootherConfig
from ins_fg.smoothing.ins_output import smooth_ins_output


def hwm_mb():
    for line in open("/proc/self/status"):
        if line.startswith("VmHWM:"):
            return int(line.split()[1]) / 1024.0


t0 = time.perf_counter()
log = read_log(sys.argv[1], topics=list(INPUT_TOPICS))
read_s, read_mb = time.perf_counter() - t0, hwm_mb()
with open("/proc/self/clear_refs", "w") as f:
    f.write("5")
t0 = time.perf_counter()
sol = smooth_ins_output(log, SmootherConfig())
smooth_s, smooth_mb = time.perf_counter() - t0, hwm_mb()
out = {f.name: getattr(sol, f.name) for f in dataclasses.fields(sol) if isinstance(getattr(sol, f.name), np.ndarray)}
out.update({"ie_" + k: v for k, v in sol.ins_errors.items()})
np.savez(sys.argv[2], **out)
print(json.dumps({"read_s": read_s, "read_peak_mb": read_mb, "smooth_s": smooth_s, "smooth_peak_mb": smooth_mb,
                  "nodes": sol.summary["nodes"], "split": sol.summary["time_s"]}))
"""

_E2E = r"""
import resource, subprocess, sys, time
t0 = time.perf_counter()
rc = subprocess.run(sys.argv[1:], stdout=subprocess.DEVNULL).returncode
print(rc, time.perf_counter() - t0, resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024.0)
"""

_PAIRS = [("gyro_bias_degph", "gyro_bias_sigma_degph"), ("accel_bias_ug", "accel_bias_sigma_ug"),
          ("ie_dr_ned_m", "ie_dr_sigma_ned_m"), ("ie_dv_ned_mps", "ie_dv_sigma_ned_mps"),
          ("ie_phi_ned_arcsec", "ie_phi_sigma_ned_arcsec"), ("ie_heading_error_deg", "ie_heading_error_sigma_deg")]
"""Estimates (the INS errors and drifts, NED) and their sigmas, compared between two runs."""


def _run_tree(tree: Path, log: Path, npz: Path) -> dict:
    env = dict(os.environ, PYTHONPATH=str(tree))
    r = subprocess.run([sys.executable, "-c", _CHILD, str(log), str(npz)], env=env, capture_output=True, text=True,
                       cwd=str(tree))
    if r.returncode:
        raise RuntimeError(f"{tree}: {r.stderr.strip().splitlines()[-1] if r.stderr.strip() else r.returncode}")
    return json.loads(r.stdout.strip().splitlines()[-1])


def _run_cli(tree: Path, log: Path, out: Path) -> tuple[int, float, float]:
    env = dict(os.environ, PYTHONPATH=str(tree))
    cmd = [sys.executable, "-c", _E2E, sys.executable, "-m", "ins_fg", "smooth", str(log), "-o", str(out)]
    r = subprocess.run(cmd, env=env, capture_output=True, text=True, cwd=str(tree))
    rc, wall, mb = r.stdout.split()
    return int(rc), float(wall), float(mb)


def compare(a_npz: Path, b_npz: Path) -> tuple[float, float, float]:
    """Largest difference of the estimates in their sigmas, largest relative difference of the
    sigmas (every sigma of the solution), and largest distance between the corrected positions, m."""
    a, b = np.load(a_npz), np.load(b_npz)
    dm = ds = 0.0
    for m, s in _PAIRS:
        sig = np.maximum(a[s], 1e-300)
        dm = max(dm, float(np.max(np.abs(a[m] - b[m]) / sig)))
    for s in a.files:
        if "sigma" in s:
            ds = max(ds, float(np.max(np.abs(a[s] - b[s]) / np.maximum(a[s], 1e-300))))
    return dm, ds, float(np.max(np.linalg.norm(a["r_e_m"] - b["r_e_m"], axis=1)))


def month(log: Path, base: Path | None) -> None:
    print(f"# month: semi-analytic 30 d, 1 Hz INS output, 60 s nodes ({log}); each figure in a fresh process "
          f"(2 shared cores: times vary with the load)")
    tmp = Path(tempfile.mkdtemp(prefix="bench_month_"))
    trees = [("this", ROOT)] + ([("base", base)] if base else [])
    res = {}
    for name, tree in trees:
        r = _run_tree(tree, log, tmp / f"{name}.npz")
        res[name] = r
        print(f"{name:5s} nodes {r['nodes']}  read {r['read_s']:6.1f} s (peak {r['read_peak_mb']:6.0f} MB)  "
              f"smooth {r['smooth_s']:6.1f} s (peak while smoothing {r['smooth_peak_mb']:6.0f} MB)  "
              f"split {json.dumps({k: round(v, 1) for k, v in r['split'].items()})}", flush=True)
    for name, tree in trees:
        rc, wall, mb = _run_cli(tree, log, tmp / f"{name}_sol.mcap")
        print(f"{name:5s} ins-fg smooth end to end: exit {rc}, {wall:6.1f} s, peak RSS {mb:6.0f} MB", flush=True)
    if base:
        dm, ds, dr = compare(tmp / "base.npz", tmp / "this.npz")
        print(f"this against base: the estimates (INS errors, drifts) differ by at most {dm:.2e} sigma, the sigmas by "
              f"at most {ds:.2e} relative, the corrected positions by at most {dr:.2e} m")


def _rss_mb() -> float:
    r = resident_mb()
    return float("nan") if r is None else r


def memory_split() -> dict:
    """Where the resident set is (Linux), MB: ``heap`` (glibc's main arena, the ``[heap]``
    mapping), ``anon`` (anonymous mappings: CPython's 1 MiB small-object arenas, glibc's mmapped
    blocks, numba/LLVM), ``file`` (libraries and other mapped files); ``arenas``, CPython's
    small-object arenas in use now (1 MiB each), and ``malloc_used`` / ``malloc_free``, glibc's
    bytes in use and free in its heap (``mallinfo2``). Empty where ``/proc`` is not."""
    import ctypes
    import re

    out: dict = {}
    try:
        cur = None
        heap = anon = files = 0.0
        for line in open("/proc/self/smaps"):
            f = line.split()
            if f and "-" in f[0] and not f[0].endswith(":"):
                cur = f[5] if len(f) > 5 else ""
            elif f and f[0] == "Rss:":
                kb = float(f[1]) / 1024.0
                if cur == "[heap]":
                    heap += kb
                elif cur == "" or cur.startswith("[anon"):
                    anon += kb
                elif not cur.startswith("["):
                    files += kb
        out.update(heap=heap, anon=anon, file=files)
    except OSError:
        return out
    with tempfile.TemporaryFile("w+") as tf:  # sys._debugmallocstats writes to the C stderr
        sys.stderr.flush()
        saved = os.dup(2)
        os.dup2(tf.fileno(), 2)
        try:
            sys._debugmallocstats()
        finally:
            os.dup2(saved, 2)
            os.close(saved)
        tf.seek(0)
        m = re.search(r"# arenas allocated current\s*=\s*([\d,]+)", tf.read())
    if m:
        out["arenas"] = int(m.group(1).replace(",", ""))
    try:
        class _MI2(ctypes.Structure):
            _fields_ = [(n, ctypes.c_size_t) for n in ("arena", "ordblks", "smblks", "hblks", "hblkhd", "usmblks",
                                                       "fsmblks", "uordblks", "fordblks", "keepcost")]
        fn = ctypes.CDLL("libc.so.6").mallinfo2
        fn.restype = _MI2
        mi = fn()
        out.update(malloc_used=mi.uordblks / 2 ** 20, malloc_free=mi.fordblks / 2 ** 20)
    except (OSError, AttributeError):
        pass
    return out


def fixed_lag_curve(log_path: Path, window_h: float, lag_h: float, every: int) -> None:
    """RSS every ``every`` windows of solver.fixed_lag over the INS-output problem (least squares,
    then the robust stage, in each window), after the whole-voyage problem is built."""
    print(f"# fixed-lag memory curve: solver.fixed_lag over InsOutputProblem ({log_path}), window {window_h:g} h, "
          f"lag {lag_h:g} h; the problem's per-node arrays (transitions, measurements) are the voyage's")
    t0 = time.perf_counter()
    log = read_log(log_path, topics=["/ins/nav", "/fix", "/ins/reset", "/log", "/heading"], with_imu=False)
    print(f"read {time.perf_counter() - t0:.1f} s, RSS {_rss_mb():.0f} MB", flush=True)
    cfg = SmootherConfig()
    t0 = time.perf_counter()
    pb = InsOutputProblem(log, cfg, InsOutputOptions())
    gate = pb.gate_fixes()
    every_fix = np.ones(len(pb.fixes["node"]), bool)
    print(f"problem built ({pb.n_nodes} nodes) in {time.perf_counter() - t0:.1f} s, RSS {_rss_mb():.0f} MB", flush=True)
    count = [0]
    t1 = time.perf_counter()

    def optimise(x, lo, hi, prior):
        if count[0] % every == 0:
            print(f"window {count[0]:5d} (nodes {lo}..{hi}, day {pb.node_t[lo] / 86400.0:5.1f}): RSS {_rss_mb():6.0f} MB, "
                  f"{time.perf_counter() - t1:6.1f} s", flush=True)
        count[0] += 1
        pb.fix_active = gate
        x = sv.gauss_newton(pb, x, lo=lo, hi=hi, prior=prior, max_iterations=cfg.max_iterations)
        pb.fix_active = every_fix
        return sv.gauss_newton(pb, x, lo=lo, hi=hi, prior=prior, robust=True, max_iterations=cfg.max_iterations)

    x, marg, info = sv.fixed_lag(pb, pb.zero_state(), pb.node_t, window_h * 3600.0, lag_h * 3600.0, optimise)
    print(f"done: {info['windows']} windows (at most {info['max_window_nodes']} nodes) in {time.perf_counter() - t1:.1f} s, "
          f"RSS {_rss_mb():.0f} MB, peak {_peak_mb():.0f} MB")


def fixed_lag_stream_curve(log_path: Path, window_h: float, lag_h: float, every: int, split: bool = False) -> None:
    """The memory curve of the streamed fixed-lag INS-output smooth: RSS after every window and
    the peak within it (VmHWM, reset after each window); with ``split``, where the resident set
    is (:func:`memory_split`)."""
    from ins_fg.smoothing.ins_output_stream import smooth_ins_output_stream

    print(f"# streamed fixed-lag INS-output smooth of {log_path} ({log_path.stat().st_size / 1e9:.2f} GB), window "
          f"{window_h:g} h, lag {lag_h:g} h: resident set after each window (2 shared cores: wall times vary)",
          flush=True)
    print(f"before: RSS {_rss_mb():.0f} MB", flush=True)
    curve = []
    c0, t0 = time.process_time(), time.perf_counter()

    exact = _reset_peak()

    def on_window(w, info):
        peak = _peak_mb()
        _reset_peak()
        curve.append((w, info["t_s"], info["rss_mb"], time.perf_counter() - t0, time.process_time() - c0, peak))
        if w % every == 0:
            more = ""
            if split:
                more = "  " + "  ".join(f"{k} {v:.0f}" if k == "arenas" else f"{k} {v:.1f}"
                                        for k, v in memory_split().items())
            print(f"window {w:4d}  day {info['t_s'] / 86400.0:6.2f}  RSS {info['rss_mb']:7.1f} MB  "
                  f"peak in it {peak:7.1f} MB{'' if exact else ' (process)'}  "
                  f"wall {curve[-1][3]:7.1f} s  cpu {curve[-1][4]:7.1f} s{more}", flush=True)

    cfg = SmootherConfig(method="fixed-lag", window_s=window_h * 3600.0, lag_s=lag_h * 3600.0)
    sol = smooth_ins_output_stream(log_path, cfg, InsOutputOptions(), on_window=on_window)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    rss = np.array([c[2] for c in curve])
    n = len(rss)
    half = rss[n // 2:]
    slope = float(np.polyfit(np.arange(len(half)), half, 1)[0]) if len(half) > 2 else float("nan")
    s = sol.summary
    print(f"done: {n} windows, {s['nodes']} nodes, wall {wall:.1f} s, cpu {cpu:.1f} s "
          f"({1000.0 * cpu / max(n, 1):.0f} ms cpu a window); RSS after window 1 {rss[0]:.0f} MB, after the last "
          f"{rss[-1]:.0f} MB, min/max after window 1 {rss[1:].min() if n > 1 else rss[0]:.0f}/"
          f"{rss[1:].max() if n > 1 else rss[0]:.0f} MB, slope over the second half {slope:+.3f} MB a window; "
          f"the peak within a window {min(c[5] for c in curve):.0f} to {max(c[5] for c in curve):.0f} MB; "
          f"process peak {_peak_mb():.0f} MB (with the assembled solution)")
    print(f"fit ok {s['fit']['ok']} (chi2/dof {s['fit']['cost_per_dof']:.2f}, {s['fit']['segments']['failed']} of "
          f"{s['fit']['segments']['n']} segments fail), converged {s['converged']}, windows failing their own test "
          f"{s['fixed_lag']['windows_failed']}, time split {json.dumps({k: round(v, 1) for k, v in s['time_s'].items()})}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="24 h accuracy, no 30-day run")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--tmp", default="/tmp/bench_ins_output")
    ap.add_argument("--days30", default=None, help="path of the 30-day log (simulated if missing)")
    ap.add_argument("--part", choices=["all", "month", "fixedlag", "fixedlag90"], default="all",
                    help="month: the 30-day read and smooth in subprocesses; fixedlag: RSS along solver.fixed_lag "
                         "over the INS-output problem of --days30 (issue 13)")
    ap.add_argument("--window", type=float, default=24.0, help="with --part fixedlag: window, h")
    ap.add_argument("--lag", type=float, default=12.0, help="with --part fixedlag: lag, h")
    ap.add_argument("--every", type=int, default=5, help="with --part fixedlag: print RSS every N windows")
    ap.add_argument("--base", default=None, help="with --part month: a checkout of other code to run alike")
    ap.add_argument("--days", type=float, default=90.0, help="with --part fixedlag90: voyage length, days")
    ap.add_argument("--long", default=None, help="with --part fixedlag90: the long log (simulated if missing)")
    ap.add_argument("--split", action="store_true", help="with --part fixedlag90: where the resident set is after "
                    "each window ([heap], anonymous mappings, CPython's arenas, glibc's in-use and free bytes)")
    a = ap.parse_args()
    tmp = Path(a.tmp)
    tmp.mkdir(parents=True, exist_ok=True)
    if a.part == "month":
        p = Path(a.days30) if a.days30 else tmp / "sa_30d.mcap"
        if not p.exists():
            simulate(scenario("semi_analytic", 24.0 * 30, 1.0), p)
        month(p, Path(a.base) if a.base else None)
        return
    if a.part == "fixedlag90":
        p = Path(a.long) if a.long else tmp / f"sa_{a.days:g}d.mcap"
        if not p.exists():
            t0, c0 = time.perf_counter(), time.process_time()
            simulate(scenario("semi_analytic", 24.0 * a.days, 1.0), p)
            print(f"(simulated {a.days:g} d in {time.perf_counter() - t0:.0f} s wall, {time.process_time() - c0:.0f} s "
                  f"cpu)", flush=True)
        fixed_lag_stream_curve(p, a.window, a.lag, a.every, a.split)
        return
    if a.part == "fixedlag":
        fixed_lag_curve(Path(a.days30) if a.days30 else tmp / "sa_30d.mcap", a.window, a.lag, a.every)
        return
    accuracy(tmp, 24.0 if a.quick else 72.0)
    p3 = tmp / "sa_3d.mcap"
    if not a.quick:
        speed(p3, Path(a.days30) if a.days30 else tmp / "sa_30d.mcap", a.repeat)
    elif not p3.exists():
        simulate(scenario("semi_analytic", 72.0, 1.0), p3)
    lm_versus_solver(p3 if a.quick else (Path(a.days30) if a.days30 else tmp / "sa_30d.mcap"), 2000 if a.quick else 10000)


if __name__ == "__main__":
    main()
