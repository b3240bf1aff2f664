"""Log reading speed and memory (issue 13, deliverable 1): the reader against the one before it.

Run: ``.venv/bin/python benchmarks/bench_read.py [--log out/bench24.mcap] [--repeat 3]``.

Uses (or first simulates, ~40 s) the 24 h, 100 Hz strapdown log of ``ins-fg simulate default``.
A log written before the writer kept ``/imu`` in chunks of its own is simulated again. Each case
runs in a fresh process, ``--repeat`` times; the table gives medians of the read time (wall and
CPU: the machine may be shared) and of the process's peak RSS:

* ``read_log`` of everything, of ``/imu`` only, and of everything but ``/imu``;
* ``ins-fg evaluate LOG``: the whole command, interpreter start and imports included.

``old`` is the reader of the commit before the indexed one, kept below as :func:`old_read_log`
(evaluate is run with it patched in).

JSON topics as columns (issue 13, month-long voyages): ``--json-log LOG [--month LOG]`` instead
compares the reader of another source tree (``--old-tree DIR``, default ``git archive main``,
i.e. the records as one dict each) with this one, each run in a fresh process with that tree
first on ``sys.path``, alternating old and new, ``--repeat`` times: wall and CPU time and peak
RSS (VmHWM) of ``read_log(LOG, with_imu=False)`` (every JSON topic), of ``read_log(LOG,
topics=["/log", "/heading"])`` and, with ``--month``, of ``read_log(MONTH, compact_imu=True)``
(the raw-IMU batch smoother's read of a month-long log). Example::

    .venv/bin/python benchmarks/bench_read.py --json-log /tmp/d3.mcap --month /tmp/month_30d_50hz.mcap
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import struct
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from ins_fg.errors import LogError  # noqa: E402
from ins_fg.io.mcap_log import NavSeries, VoyageLog, decode_imu_block  # noqa: E402

CASES = {
    "all": {},
    "imu": {"topics": ["/imu"]},
    "no_imu": {"with_imu": False},
}


# ------------------------------------------------------------- the reader before (baseline)
def _old_nav_from_records(recs):
    keys = ["t_s", "lat_deg", "lon_deg", "height_m", "vel_ned_mps", "rpy_deg"]
    arr = {k: np.array([r[k] for r in recs], float) for k in keys}
    extra = {k: np.array([r[k] for r in recs], float) for k in recs[0] if k not in keys}
    return NavSeries(**arr, extra=extra)


def _old_iter_records(f):
    from mcap.records import Channel, Message, Metadata, Schema
    from mcap.stream_reader import StreamReader

    schemas, channels = {}, {}
    for record in StreamReader(f).records:
        if isinstance(record, Schema):
            schemas[record.id] = record
        elif isinstance(record, Channel):
            channels[record.id] = record
        elif isinstance(record, Message):
            ch = channels[record.channel_id]
            yield ("msg", schemas.get(ch.schema_id), ch, record)
        elif isinstance(record, Metadata):
            yield ("meta", record.name, dict(record.metadata))


def old_read_log(path, topics=None, with_imu=True, **_):
    """``read_log`` as it was at commit 20b6de9: streams every record, decodes per message."""
    from mcap.exceptions import McapError

    p = Path(path)
    warnings, metadata, json_recs = [], {}, {}
    imu_t, imu_th, imu_v = [], [], []
    last_good, n_msgs = "none", 0
    with open(p, "rb") as f:
        if f.read(8) != b"\x89MCAP0\r\n":
            raise LogError(f"{p}: not an MCAP file")
        f.seek(0)
        try:
            for rec in _old_iter_records(f):
                if rec[0] == "meta":
                    metadata[rec[1]] = rec[2]
                    continue
                _, schema, channel, msg = rec
                topic = channel.topic
                if topics is not None and topic not in topics:
                    continue
                n_msgs += 1
                if channel.message_encoding == "ins_fg.imu_block.v1":
                    if with_imu:
                        t, th, v = decode_imu_block(msg.data)
                        imu_t.append(t)
                        imu_th.append(th)
                        imu_v.append(v)
                elif channel.message_encoding == "json":
                    json_recs.setdefault(topic, []).append(json.loads(msg.data))
                last_good = f"message {n_msgs} on {topic} at log time {msg.log_time} ns"
        except (McapError, struct.error, EOFError, ValueError) as e:
            warnings.append(f"{p}: truncated or corrupt after {last_good} ({type(e).__name__}: {e})")
    start_ns = int(metadata.get("ins_fg.run", {}).get("start_ns", 0))
    nav = {}
    for topic in list(json_recs):
        recs = json_recs[topic]
        if recs and all(k in recs[0] for k in ("t_s", "lat_deg", "lon_deg", "vel_ned_mps", "rpy_deg")):
            nav[topic] = _old_nav_from_records(recs)
            del json_recs[topic]
    fixes = None
    if "/fix" in json_recs:
        recs = json_recs.pop("/fix")
        t_abs = np.array([r["timestamp"]["sec"] * 1_000_000_000 + r["timestamp"]["nsec"] for r in recs], np.int64)
        fixes = {"t_s": (t_abs - start_ns) / 1e9, "lat_deg": np.array([r["latitude"] for r in recs], float),
                 "lon_deg": np.array([r["longitude"] for r in recs], float),
                 "height_m": np.array([r["altitude"] for r in recs], float),
                 "cov_enu_m2": np.array([r["position_covariance"] for r in recs], float).reshape(-1, 3, 3),
                 "kind": np.array([r.get("frame_id", "") for r in recs])}
    imu = (np.concatenate(imu_t), np.concatenate(imu_th), np.concatenate(imu_v)) if imu_t else (None, None, None)
    return VoyageLog(p, start_ns, metadata, nav, fixes, *imu, json_recs, warnings)


# ------------------------------------------------------------------------------- one case
def child(reader: str, case: str, log: str) -> None:
    """Run one case in this (fresh) process and print its figures as JSON."""
    import resource

    if case == "evaluate":
        from ins_fg import cli, evaluate

        if reader == "old":
            evaluate.read_log = old_read_log
        t, c = time.perf_counter(), time.process_time()
        with open(os.devnull, "w") as null:
            so, sys.stdout = sys.stdout, null
            try:
                rc = cli.main(["evaluate", log])
            finally:
                sys.stdout = so
        if rc != 0:
            raise SystemExit(f"evaluate exited {rc}")
    else:
        from ins_fg.io.mcap_log import read_log

        fn = read_log if reader == "new" else old_read_log
        t, c = time.perf_counter(), time.process_time()
        out = fn(log, **CASES[case])
        n_imu = 0 if out.imu_t_ns is None else len(out.imu_t_ns)
        if case != "no_imu" and n_imu == 0:
            raise SystemExit("no /imu read")
    wall, cpu = time.perf_counter() - t, time.process_time() - c
    print(json.dumps({"wall_s": wall, "cpu_s": cpu, "rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}))


def run_case(reader: str, case: str, log: Path) -> dict:
    t = time.perf_counter()
    out = subprocess.run([sys.executable, __file__, "--child", reader, case, "--log", str(log)], capture_output=True,
                         text=True, cwd=ROOT, env={**os.environ, "PYTHONPATH": str(ROOT)})
    total = time.perf_counter() - t
    if out.returncode != 0:
        raise SystemExit(f"{reader} {case} failed:\n{out.stderr}")
    res = json.loads(out.stdout.strip().splitlines()[-1])
    res["process_s"] = total
    return res


def ensure_log(log: Path) -> None:
    from mcap.reader import make_reader

    if log.exists():
        with open(log, "rb") as f:
            s = make_reader(f).get_summary()
        topics = {cid: ch.topic for cid, ch in s.channels.items()}
        mixed = any("/imu" in {topics[c] for c in ci.message_index_offsets} and len(ci.message_index_offsets) > 1
                    for ci in s.chunk_indexes)
        if not mixed:
            print(f"reusing {log}")
            return
        print(f"{log}: its chunks mix /imu with other topics (an older writer); simulating it again")
    log.parent.mkdir(parents=True, exist_ok=True)
    t = time.perf_counter()
    subprocess.run([sys.executable, "-m", "ins_fg", "simulate", "default", "-o", str(log), "-q"], check=True, cwd=ROOT,
                   env={**os.environ, "PYTHONPATH": str(ROOT)})
    print(f"simulated {log} in {time.perf_counter() - t:.1f} s")


# ------------------------------------------------------------- JSON topics as columns
JSON_CASES = {
    "json": "read_log(LOG, with_imu=False)",
    "aids": "read_log(LOG, topics=['/log', '/heading'])",
    "month": "read_log(LOG, compact_imu=True)",
}
_JSON_CHILD = """
import json, resource, sys, time
sys.path.insert(0, {tree!r})
import ins_fg
assert ins_fg.__file__.startswith({tree!r}), ins_fg.__file__
from ins_fg.io.mcap_log import read_log
LOG = {log!r}
t, c = time.perf_counter(), time.process_time()
out = {call}
wall, cpu = time.perf_counter() - t, time.process_time() - c
n = sum(len(v) for v in out.json_topics.values())
hwm = next(int(line.split()[1]) for line in open("/proc/self/status") if line.startswith("VmHWM:"))
print(json.dumps({{"wall_s": wall, "cpu_s": cpu, "hwm_mb": hwm / 1024, "records": n,
                  "kind": type(next(iter(out.json_topics.values()), [])).__name__}}))
"""


def run_json_case(tree: Path, case: str, log: Path) -> dict:
    """One JSON-topics case in a fresh process that imports ``ins_fg`` from ``tree``."""
    code = _JSON_CHILD.format(tree=str(tree), log=str(log), call=JSON_CASES[case])
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=str(tree), env=env)
    if out.returncode != 0:
        raise SystemExit(f"{tree} {case} failed:\n{out.stderr}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def old_tree(ref: str = "main") -> Path:
    """The source tree of ``ref`` (``git archive``) in a temporary directory."""
    import tempfile

    d = Path(tempfile.mkdtemp(prefix="bench_read_old_"))
    arch = subprocess.run(["git", "-C", str(ROOT), "archive", ref], capture_output=True, check=True).stdout
    subprocess.run(["tar", "-x", "-C", str(d)], input=arch, check=True)
    return d


def json_main(a) -> None:
    old = Path(a.old_tree) if a.old_tree else old_tree(a.old_ref)
    cases = [("json", Path(a.json_log)), ("aids", Path(a.json_log))] + ([("month", Path(a.month))] if a.month else [])
    if a.cases:
        cases = [c for c in cases if c[0] in a.cases.split(",")]
    print(f"old: {old}; new: {ROOT}; load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} CPUs; "
          f"medians of {a.repeat} runs (old and new alternating), each in a fresh process")
    print(f"{'case':<50}{'reader':<8}{'wall s':>8}{'cpu s':>8}{'peak RSS MB':>13}{'records':>10}  kind")
    for case, log in cases:
        runs: dict[str, list] = {"old": [], "new": []}
        for _ in range(a.repeat if case != "month" else a.month_repeat):
            for name, tree in (("old", old), ("new", ROOT)):
                runs[name].append(run_json_case(tree, case, log))
        for name in ("old", "new"):
            r = runs[name]
            med = {k: statistics.median(x[k] for x in r) for k in ("wall_s", "cpu_s", "hwm_mb")}
            label = JSON_CASES[case].replace("LOG", log.name)
            print(f"{label:<50}{name:<8}{med['wall_s']:>8.2f}{med['cpu_s']:>8.2f}{med['hwm_mb']:>13.0f}"
                  f"{r[0]['records']:>10}  {r[0]['kind']}", flush=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--log", default=str(ROOT / "out" / "bench24.mcap"))
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--child", nargs=2, metavar=("READER", "CASE"), help=argparse.SUPPRESS)
    ap.add_argument("--json-log", help="compare the JSON-topic reading of --old-tree with this tree's on this log")
    ap.add_argument("--month", help="with --json-log: also read_log(MONTH, compact_imu=True)")
    ap.add_argument("--month-repeat", type=int, default=1)
    ap.add_argument("--old-tree", help="the source tree to compare with (default: git archive --old-ref)")
    ap.add_argument("--old-ref", default="main")
    ap.add_argument("--cases", help="with --json-log: only these cases (comma-separated: json, aids, month)")
    a = ap.parse_args()
    if a.child:
        child(a.child[0], a.child[1], a.log)
        return
    if a.json_log:
        json_main(a)
        return
    log = Path(a.log)
    ensure_log(log)
    print(f"{log}: {log.stat().st_size / 1e6:.0f} MB; load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} CPUs; "
          f"medians of {a.repeat} runs, each in a fresh process")
    print(f"{'case':<22}{'reader':<8}{'wall s':>8}{'cpu s':>8}{'peak RSS MB':>13}")
    rows = {}
    for case in (*CASES, "evaluate"):
        for reader in ("old", "new"):
            runs = [run_case(reader, case, log) for _ in range(a.repeat)]
            key = "process_s" if case == "evaluate" else "wall_s"
            med = {k: statistics.median(r[k] for r in runs) for k in ("wall_s", "cpu_s", "rss_mb", "process_s")}
            rows[(case, reader)] = med
            label = "ins-fg evaluate" if case == "evaluate" else f"read_log {case}"
            print(f"{label:<22}{reader:<8}{med[key]:>8.2f}{med['cpu_s']:>8.2f}{med['rss_mb']:>13.0f}", flush=True)
    ev = rows[("evaluate", "new")]
    print(f"ins-fg evaluate (new): {ev['process_s']:.2f} s for the whole command "
          f"({'meets' if ev['process_s'] <= 2.0 else 'misses'} the 2 s target); "
          f"evaluate's own work {ev['wall_s']:.2f} s wall, {ev['cpu_s']:.2f} s CPU")


if __name__ == "__main__":
    main()
