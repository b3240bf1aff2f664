"""Where the batch smoother's memory goes: the peak resident set while each stage of
``ins_fg.smooth`` runs (read, check, preintegrate, initial guess, solve, marginals), for this tree
and, with ``--base-tree``, another one (e.g. a git worktree of an older commit), alternating
fresh processes of the two so that both see the same machine. Printed, not asserted.

Each child samples its own ``VmRSS`` every 20 ms in a thread and takes the stage from the
``progress`` callback of :func:`ins_fg.smooth`; it reports the stage peaks, wall and CPU time,
``summary["peak_rss_mb"]``, the iterations and whether the solution converged with a good fit,
and writes its solution, which the parent compares with the first tree's (node by node).

Run: ``.venv/bin/python benchmarks/bench_batch_memory.py out/demo.mcap --base-tree /path/to/old``.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

CHILD = r"""
import json, sys, threading, time
from ins_fg.smoother import SmootherConfig, smooth

def rss_mb():
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0

stage, peaks, order, stop = ["import"], {}, [], []

def sample():
    while not stop:
        r, s = rss_mb(), stage[0]
        if s not in peaks:
            peaks[s] = [r, r]
            order.append(s)
        peaks[s][1] = max(peaks[s][1], r)
        time.sleep(0.02)

threading.Thread(target=sample, daemon=True).start()
c0, t0 = time.process_time(), time.perf_counter()
cfg = SmootherConfig(node_interval_s=float(sys.argv[3])) if len(sys.argv) > 3 else None
sol = smooth(sys.argv[1], cfg, progress=lambda s, done, total: stage.__setitem__(0, s))
wall, cpu = time.perf_counter() - t0, time.process_time() - c0
stop.append(1)
time.sleep(0.05)
sol.to_mcap(sys.argv[2])
s = sol.summary
print("RESULT " + json.dumps({"stages": [[k, round(peaks[k][0]), round(peaks[k][1])] for k in order],
                              "wall_s": round(wall, 1), "cpu_s": round(cpu, 1), "peak_rss_mb": round(s["peak_rss_mb"]),
                              "iterations": s["iterations"], "converged": s["converged"], "fit_ok": s["fit"]["ok"]}))
"""


def run(tree: Path, log: Path, out: Path, node_interval_s: float | None = None) -> dict:
    """One smooth of ``log`` by the code of ``tree`` in a fresh process (``node_interval_s``: the
    smoother's node interval, default its own)."""
    extra = [] if node_interval_s is None else [str(node_interval_s)]
    p = subprocess.run([sys.executable, "-c", CHILD, str(log), str(out), *extra], cwd=tree, capture_output=True, text=True,
                       env={**os.environ, "PYTHONPATH": str(tree)})
    line = [x for x in p.stdout.splitlines() if x.startswith("RESULT ")]
    if p.returncode or not line:
        raise SystemExit(f"{tree}: exit {p.returncode}\n{p.stderr[-2000:]}")
    return json.loads(line[0][7:])


def same_solution(a: Path, b: Path) -> str:
    """``"identical"`` or the largest differences of the two solutions' node states."""
    sys.path.insert(0, str(ROOT))
    import numpy as np

    from ins_fg.io.mcap_log import read_log

    na, nb = read_log(a).nav["/solution/nav"], read_log(b).nav["/solution/nav"]
    diffs = {k: float(np.max(np.abs(getattr(na, k) - getattr(nb, k))))
             for k in ("lat_deg", "lon_deg", "height_m", "vel_ned_mps", "rpy_deg")}
    return "identical" if not any(diffs.values()) else ", ".join(f"{k} {v:.3g}" for k, v in diffs.items())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("log", type=Path)
    ap.add_argument("--base-tree", type=Path, default=None, help="source tree to compare with")
    ap.add_argument("--repeat", type=int, default=1)
    ap.add_argument("--node-interval", type=float, default=None, help="smoother node interval, s (default: its own)")
    a = ap.parse_args()
    trees = {"new": ROOT} if a.base_tree is None else {"base": a.base_tree.resolve(), "new": ROOT}
    with tempfile.TemporaryDirectory() as tmp:
        first = None
        for i in range(a.repeat):
            for name, tree in trees.items():
                out = Path(tmp) / f"{name}_{i}.mcap"
                r = run(tree, a.log.resolve(), out, a.node_interval)
                first = first or out
                print(f"== {name} (run {i + 1}): wall {r['wall_s']} s, CPU {r['cpu_s']} s, peak {r['peak_rss_mb']} MB, "
                      f"{r['iterations']} iterations, converged {r['converged']}, fit ok {r['fit_ok']}; "
                      f"solution vs first: {same_solution(first, out)}")
                for stage, start, peak in r["stages"]:
                    print(f"   {stage:16s} from {start:6d} MB  peak {peak:6d} MB")


if __name__ == "__main__":
    main()
