"""Full-size figures of the voyage smoother (issue 3), printed, not asserted.

Parts (``--part``, default all):

* ``recovery``: perfect IMU and exact (1 cm) hourly fixes, 24 h at 20 kn with sea state, 100 Hz.
* ``accuracy``: 24 h at 45 N, 15 kn, sea state, nav-grade RLG, hourly 10 m fixes, EM log and
  gyrocompass, over ``--seeds`` seeds: smoothed vs reset-at-fixes vs free-inertial horizontal RMS,
  bias z-scores, sigma consistency.
* ``speed``: the same voyage, 24 h and 48 h at 100 Hz, batch: time, peak RSS, time split, ratio.
* ``versus``: the demo voyage (``ins-fg simulate default --reset-at-fixes``, 24 h, 100 Hz
  strapdown) smoothed by this tree and by another (``--base-tree``, e.g. a git worktree of an
  older commit), alternately in fresh processes on the same log (``ins-fg smooth``, then this
  tree's ``ins-fg evaluate``): median wall and CPU time, peak RSS, their ratios, horizontal and
  heading RMS, fit status, iterations.
* ``lm``: GTSAM's LevenbergMarquardtOptimizer run naively on the same graph (every factor a
  Python ``gtsam.CustomFactor``), against the project's Python-side Gauss-Newton, 0.5 h and 1 h.
* ``pyins``: python-ins's feedback Kalman filter (``pyins.filters.run_feedback_filter``) on the
  same simulated IMU data and fixes, 6 h (pip install -e '.[bench]').

Run: ``.venv/bin/python benchmarks/bench_smoother.py --part accuracy --seeds 5``.
Each simulation is cached under ``out/bench/`` by its parameters.
"""
from __future__ import annotations

import argparse
import resource
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from ins_fg import frames
from ins_fg.io.mcap_log import read_log
from ins_fg.scenario import from_dict
from ins_fg.simulate import simulate
from ins_fg.smoother import SmootherConfig, smooth

SEA = {"roll_amp_deg": 5.0, "pitch_amp_deg": 2.0, "yaw_amp_deg": 1.0, "heave_amp_m": 1.0}
OUT = ROOT / "out" / "bench"


def voyage(hours: float, seed: int, grade: str = "nav_rlg", reset: bool = False, rate: float = 100.0,
           fix_sigma: float = 10.0, aid: bool = True, speed_kn: float = 15.0) -> Path:
    """Simulate (or reuse) a voyage log; returns its path."""
    OUT.mkdir(parents=True, exist_ok=True)
    name = f"v_{hours:g}h_s{seed}_{grade}_r{int(reset)}_{rate:g}hz_f{fix_sigma:g}_a{int(aid)}_{speed_kn:g}kn.mcap"
    path = OUT / name
    if not path.exists():
        route = [[45.0, -30.0], [45.5, -22.0], [45.0, -14.0]] if speed_kn <= 15 else [[45.0, -30.0], [46.0, -20.0], [44.0, -10.0]]
        d = {"scenario": {"seed": seed}, "voyage": {"duration_h": hours, "route": route, "speed_kn": speed_kn},
             "sea": SEA, "ins": {"rate_hz": rate}, "gyro": {"preset": grade}, "accel": {"preset": grade},
             "fixes": {"interval_h": 1.0, "sigma_m": fix_sigma}, "log": {"enabled": aid}, "heading": {"enabled": aid},
             "reset": {"at_fixes": reset}}
        simulate(from_dict(d), path)
    return path


def errors(sol_t_s, sol_r, log):
    tr = log.nav["/truth/nav"]
    tt = np.round(tr.t_s * 1e3).astype(np.int64)
    ts = np.round(np.asarray(sol_t_s) * 1e3).astype(np.int64)
    _, i1, i2 = np.intersect1d(tt, ts, return_indices=True)
    rt = frames.ecef_from_lla(np.radians(tr.lat_deg[i1]), np.radians(tr.lon_deg[i1]), tr.height_m[i1])
    return frames.error_ned_m(sol_r[i2], rt), i2


def nav_rms(log, topic="/ins/nav") -> float:
    n = log.nav[topic]
    r = frames.ecef_from_lla(np.radians(n.lat_deg), np.radians(n.lon_deg), n.height_m)
    e, _ = errors(n.t_s, r, log)
    return float(np.sqrt(np.mean(e[:, 0] ** 2 + e[:, 1] ** 2)))


def part_recovery() -> None:
    log = read_log(voyage(24, 1, "perfect", rate=100.0, fix_sigma=0.01, aid=False, speed_kn=20.0))
    sol = smooth(log)
    e, _ = errors(sol.t_s, sol.r_e_m, log)
    h = np.hypot(e[:, 0], e[:, 1])
    print(f"[recovery] perfect IMU, 1 cm fixes, 24 h 20 kn sea state 100 Hz: horizontal RMS {np.sqrt(np.mean(h**2)):.3f} m, "
          f"max {h.max():.3f} m, vertical max {np.abs(e[:, 2]).max():.3f} m ({sol.summary['runtime_s']:.1f} s)")


def part_accuracy(seeds: int) -> None:
    zs, fr, rms_s, rms_r, rms_f, bias_ok = [], [], [], [], [], []
    for seed in range(1, seeds + 1):
        log = read_log(voyage(24, seed, reset=True))
        free = read_log(voyage(24, seed, reset=False), with_imu=False)
        sol = smooth(log)
        e, i2 = errors(sol.t_s, sol.r_e_m, log)
        rms_s.append(float(np.sqrt(np.mean(e[:, 0] ** 2 + e[:, 1] ** 2))))
        rms_r.append(nav_rms(log))
        rms_f.append(nav_rms(free))
        z = e / sol.pos_sigma_ned_m[i2]
        zs.append(z)
        fr.append(np.mean(np.abs(z) < 3, axis=0))
        p = sol.summary["parameters"]
        zb = {k.replace("_bias_", "_").rsplit("_", 1)[0]: (v["estimate"] - v["truth"]) / v["sigma"]
              for k, v in p.items() if "bias" in k and v["truth"] is not None}
        bias_ok.append(all(abs(x) <= 3 for x in zb.values()))
        print(f"[accuracy] seed {seed}: smoothed {rms_s[-1]:.1f} m, reset {rms_r[-1]:.1f} m, free {rms_f[-1]:.1f} m, "
              f"ratio {rms_s[-1] / rms_r[-1]:.3f}; in 3 sigma N/E/D {fr[-1].round(3).tolist()}; "
              f"RMS(e/sigma) {np.sqrt(np.mean(z**2, axis=0)).round(2).tolist()}; "
              f"bias z " + ", ".join(f"{k} {v:+.2f}" for k, v in zb.items()))
    Z = np.concatenate(zs)
    print(f"[accuracy] {seeds} seeds: smoothed/reset median {np.median(np.array(rms_s) / np.array(rms_r)):.3f}, "
          f"max {np.max(np.array(rms_s) / np.array(rms_r)):.3f}; all biases within 3 sigma in {sum(bias_ok)}/{seeds}; "
          f"pooled in-3-sigma N/E/D {np.mean(np.abs(Z) < 3, axis=0).round(3).tolist()}, "
          f"RMS(e/sigma) {np.sqrt(np.mean(Z**2, axis=0)).round(3).tolist()}")


def _timed_child(path: Path) -> tuple[float, float, dict]:
    """Smooth in a fresh process so peak RSS belongs to this run alone."""
    code = ("import json,sys,time;from ins_fg.smoother import smooth;t=time.perf_counter();s=smooth(sys.argv[1]);"
            "print(json.dumps({'t':time.perf_counter()-t,'rss':s.summary['peak_rss_mb'],'split':s.summary['time_split_s'],"
            "'it':s.summary['iterations'],'nodes':s.summary['nodes']}))")
    out = subprocess.run([sys.executable, "-c", code, str(path)], capture_output=True, text=True, check=True, cwd=ROOT)
    import json

    d = json.loads(out.stdout.strip().splitlines()[-1])
    return d["t"], d["rss"], d


def part_speed(repeat: int) -> None:
    res = {}
    for hours in (24, 48):
        path = voyage(hours, 1, reset=False)
        runs = [_timed_child(path) for _ in range(repeat)]
        t = float(np.median([r[0] for r in runs]))
        res[hours] = t
        d = runs[0][2]
        split = ", ".join(f"{k[:-2]} {v:.1f}" for k, v in d["split"].items())
        print(f"[speed] {hours} h 100 Hz batch: median {t:.1f} s over {repeat}, peak RSS {max(r[1] for r in runs):.0f} MB, "
              f"{d['nodes']} nodes, {d['it']} iterations; split s: {split}")
    print(f"[speed] 48 h / 24 h time ratio {res[48] / res[24]:.2f}")


def _cli_child(tree: Path, args: list[str]) -> tuple[float, float, float]:
    """Run ``ins-fg ARGS`` with ``tree`` first on the path, in a fresh process: (wall s, CPU s,
    peak RSS MB) of that process alone (``os.wait4``)."""
    import os

    env = dict(os.environ, PYTHONPATH=str(tree))
    t0 = time.perf_counter()
    proc = subprocess.Popen([sys.executable, "-m", "ins_fg", *args], cwd=tree, env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    _, status, ru = os.wait4(proc.pid, 0)
    wall = time.perf_counter() - t0
    err = proc.stderr.read().decode()
    proc.stderr.close()
    proc.returncode = os.waitstatus_to_exitcode(status)
    if proc.returncode:
        raise RuntimeError(f"ins-fg {' '.join(args)} in {tree} failed ({proc.returncode}): {err[-2000:]}")
    return wall, ru.ru_utime + ru.ru_stime, ru.ru_maxrss / 1024.0


def part_versus(base_tree: Path, repeat: int) -> None:
    import json

    OUT.mkdir(parents=True, exist_ok=True)
    log = OUT / "demo_24h.mcap"
    if not log.exists():
        _cli_child(ROOT, ["simulate", "default", "-o", str(log), "--reset-at-fixes", "-q"])
    trees = {"base": Path(base_tree).resolve(), "new": ROOT}
    # warm the numba caches of both trees (compilation is not the smoother's time)
    for name, tree in trees.items():
        _cli_child(tree, ["smooth", str(log), "-o", str(OUT / f"versus_{name}.mcap"),
                          "--summary", str(OUT / f"versus_{name}.json")])
    res = {name: [] for name in trees}
    for _ in range(repeat):
        for name, tree in trees.items():  # alternately, so both see the same machine load
            sol, summ = OUT / f"versus_{name}.mcap", OUT / f"versus_{name}.json"
            res[name].append(_cli_child(tree, ["smooth", str(log), "-o", str(sol), "--summary", str(summ)]))
    for name in trees:
        print(f"[versus] {name}: runs (wall s, CPU s, peak RSS MB): {[tuple(round(q, 1) for q in r) for r in res[name]]}",
              flush=True)
    out = {}
    for name in trees:
        sol, summ, met = OUT / f"versus_{name}.mcap", OUT / f"versus_{name}.json", OUT / f"versus_{name}_metrics.json"
        _cli_child(ROOT, ["evaluate", str(log), str(sol), "--json", str(met)])
        m = json.loads(met.read_text())["topics"]["/solution/nav"]
        s = json.loads(summ.read_text())
        r = np.array(res[name])
        out[name] = {"wall": float(np.median(r[:, 0])), "cpu": float(np.median(r[:, 1])), "rss": float(r[:, 2].max()),
                     "rms": m["rms_m"], "head": m["heading_rms_deg"], "fit": f"{'ok' if s['fit'].get('ok') else 'NOT ok'} (cost/dof {s['fit']['cost_per_dof']:.4f})",
                     "it": s["iterations"], "split": s["time_split_s"]}
        o = out[name]
        split = ", ".join(f"{k[:-2]} {v:.1f}" for k, v in o["split"].items())
        print(f"[versus] {name} ({trees[name]}): median wall {o['wall']:.1f} s, CPU {o['cpu']:.1f} s over {repeat}, "
              f"peak RSS {o['rss']:.0f} MB, {o['it']} iterations, horizontal RMS {o['rms']:.3f} m, "
              f"heading RMS {o['head']:.5f} deg, fit {o['fit']}; split s: {split}")
    b, n = out["base"], out["new"]
    print(f"[versus] new / base: wall {n['wall'] / b['wall']:.3f}, CPU {n['cpu'] / b['cpu']:.3f}, "
          f"peak RSS {n['rss'] / b['rss']:.3f}; horizontal RMS change {n['rms'] - b['rms']:+.4f} m, "
          f"heading RMS change {n['head'] - b['head']:+.6f} deg")


def part_lm() -> None:
    import gtsam

    from factors.custom import custom_graph
    from ins_fg.smoothing import raw_imu, solver

    for hours in (0.5, 1.0):
        log = read_log(voyage(hours, 1, reset=False, rate=100.0))
        cfg, _ = raw_imu.fill_imu_defaults(SmootherConfig(robust="none"), log)
        p = raw_imu.prepare(log, cfg)
        prob = raw_imu.RawImuProblem(p)
        x, fa, stats = raw_imu.start_state(p, cfg, prob.L)
        fa[:] = True
        prob.fix_active = fa
        t0 = time.perf_counter()
        xg = solver.gauss_newton(prob, x, max_iterations=10, stats=stats)
        t_gn = time.perf_counter() - t0
        c_gn = solver.cost(prob.blocks(xg, 0, prob.n_nodes, None))
        graph, values, to_state = custom_graph(prob, x)
        params = gtsam.LevenbergMarquardtParams()
        params.setLinearSolverType("MULTIFRONTAL_QR")
        params.setMaxIterations(stats["iterations"])
        t0 = time.perf_counter()
        opt = gtsam.LevenbergMarquardtOptimizer(graph, values, params)
        result = opt.optimize()
        t_lm = time.perf_counter() - t0
        c_lm = solver.cost(prob.blocks(to_state(result), 0, prob.n_nodes, None))
        print(f"[lm] {hours:g} h, {len(p.node_t)} nodes: Python-side Gauss-Newton {t_gn:.2f} s ({stats['iterations']} it, "
              f"cost {c_gn:.1f}); gtsam LM on CustomFactors {t_lm:.2f} s ({opt.iterations()} it, cost {c_lm:.1f}); "
              f"ratio {t_lm / t_gn:.1f}x")


def part_pyins(hours: float) -> None:
    import pandas as pd
    import pyins.filters
    import pyins.inertial_sensor
    import pyins.measurements
    import pyins.strapdown

    from ins_fg.units import DEG_PER_H, DEG_PER_RTH, MICRO_G, UG_PER_RTHZ

    path = voyage(hours, 1, reset=True)
    log = read_log(path)
    ins = log.nav["/ins/nav"]
    t0 = time.perf_counter()
    sol = smooth(log, SmootherConfig(use_log=False, use_heading=False))
    t_ours = time.perf_counter() - t0
    e, _ = errors(sol.t_s, sol.r_e_m, log)
    rms_ours = float(np.sqrt(np.mean(e[:, 0] ** 2 + e[:, 1] ** 2)))
    # the same IMU samples, from the first /ins/nav record on
    t = log.imu_t_ns / 1e9
    k = t > ins.t_s[0] + 1e-6
    imu = pd.DataFrame(np.vstack([np.zeros((1, 6)), np.c_[log.imu_dtheta_rad[k], log.imu_dv_mps[k]]]),
                       index=np.r_[ins.t_s[0], t[k]], columns=["gyro_x", "gyro_y", "gyro_z", "accel_x", "accel_y", "accel_z"])
    t1 = time.perf_counter()
    inc = pyins.strapdown.compute_increments_from_imu(imu, "increment")
    pva = pd.Series({"lat": ins.lat_deg[0], "lon": ins.lon_deg[0], "alt": ins.height_m[0], "VN": ins.vel_ned_mps[0, 0],
                     "VE": ins.vel_ned_mps[0, 1], "VD": ins.vel_ned_mps[0, 2], "roll": ins.rpy_deg[0, 0],
                     "pitch": ins.rpy_deg[0, 1], "heading": ins.rpy_deg[0, 2]}, name=float(ins.t_s[0]))
    fx = log.fixes
    m = fx["t_s"] >= ins.t_s[0]
    pos = pd.DataFrame({"lat": fx["lat_deg"][m], "lon": fx["lon_deg"][m], "alt": fx["height_m"][m]}, index=fx["t_s"][m])
    gyro = pyins.inertial_sensor.EstimationModel(bias_sd=0.003 * DEG_PER_H, noise=0.001 * DEG_PER_RTH)
    accel = pyins.inertial_sensor.EstimationModel(bias_sd=20 * MICRO_G, noise=5 * UG_PER_RTHZ)
    r = pyins.filters.run_feedback_filter(pva, 50.0, 0.5, 0.05, 0.5, inc, gyro, accel,
                                          [pyins.measurements.Position(pos, 10.0)], time_step=1.0, with_altitude=False)
    t_py = time.perf_counter() - t1
    tr = r.trajectory
    rp = frames.ecef_from_lla(np.radians(tr["lat"].values), np.radians(tr["lon"].values), np.zeros(len(tr)))
    ep, _ = errors(tr.index.values, rp, log)
    rms_py = float(np.sqrt(np.mean(ep[:, 0] ** 2 + ep[:, 1] ** 2)))
    print(f"[pyins] {hours:g} h nav-grade, 100 Hz, hourly 10 m fixes (no log, no heading for either): "
          f"ins-fg batch smoother {rms_ours:.1f} m RMS in {t_ours:.1f} s; pyins feedback filter {rms_py:.1f} m RMS "
          f"in {t_py:.1f} s; reset INS {nav_rms(log):.1f} m")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--part", default="all", choices=["all", "recovery", "accuracy", "speed", "versus", "lm", "pyins"])
    ap.add_argument("--base-tree", default=None, help="source tree to compare with (--part versus)")
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--pyins-hours", type=float, default=6.0)
    a = ap.parse_args()
    parts = ["recovery", "accuracy", "speed", "lm", "pyins"] if a.part == "all" else [a.part]
    for part in parts:
        if part == "recovery":
            part_recovery()
        elif part == "accuracy":
            part_accuracy(a.seeds)
        elif part == "speed":
            part_speed(a.repeat)
        elif part == "versus":
            if a.base_tree is None:
                ap.error("--part versus needs --base-tree")
            part_versus(Path(a.base_tree), a.repeat)
        elif part == "lm":
            part_lm()
        else:
            part_pyins(a.pyins_hours)
    print(f"peak RSS of this process {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:.0f} MB")


if __name__ == "__main__":
    main()
