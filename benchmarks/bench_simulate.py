"""Foundation benchmarks (issue 2): accuracy with perfect sensors, closed forms, polar route, speed.

Run: ``.venv/bin/python benchmarks/bench_simulate.py [--quick] [--repeat N]``. Prints one line per
figure. ``--quick`` uses 2 h spans instead of 24 h for the accuracy cases.
"""
from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from ins_fg import earth, frames  # noqa: E402
from ins_fg.scenario import from_dict  # noqa: E402
from ins_fg.simulate import simulate  # noqa: E402
from ins_fg.units import DEG, HOUR  # noqa: E402


def horiz(res):
    return frames.horizontal_error_m(res.ins.r_e_m, res.truth.r_e_m)[0]


def case(name, d):
    d.setdefault("fixes", {"enabled": False})
    t = time.perf_counter()
    res = simulate(from_dict(d))
    return res, time.perf_counter() - t


def accuracy(hours: float) -> None:
    res, w = case("stationary", {"voyage": {"duration_h": hours, "route": [[45.0, 10.0]]}, "ins": {"rate_hz": 100.0}})
    h = horiz(res)
    print(f"perfect, stationary 45N, {hours:g} h @100 Hz: max horizontal error {h.max():.4f} m, final {h[-1]:.4f} m ({w:.1f} s)")
    res, w = case("route", {"voyage": {"duration_h": hours, "route": [[45.0, -30.0], [46.0, -20.0], [44.0, -10.0]],
                                       "speed_kn": 20.0}, "ins": {"rate_hz": 100.0}})
    h = horiz(res)
    print(f"perfect, 20 kn route calm, {hours:g} h @100 Hz: max horizontal error {h.max():.4f} m, final {h[-1]:.4f} m ({w:.1f} s)")
    sea = {"roll_amp_deg": 5.0, "pitch_amp_deg": 2.0, "yaw_amp_deg": 1.0, "heave_amp_m": 1.0}
    res, w = case("route_sea", {"voyage": {"duration_h": hours, "route": [[45.0, -30.0], [46.0, -20.0], [44.0, -10.0]],
                                           "speed_kn": 20.0}, "sea": sea, "ins": {"rate_hz": 100.0}})
    h = horiz(res)
    print(f"perfect, 20 kn route with sea state, {hours:g} h @100 Hz: max horizontal error {h.max():.4f} m ({w:.1f} s)")
    res, w = case("polar", {"voyage": {"duration_h": min(hours, 6.0), "route": [[89.0, 0.0], [89.0, 179.0], [88.0, 90.0]],
                                       "speed_kn": 15.0}, "sea": sea, "ins": {"rate_hz": 100.0}})
    lat = frames.lla_from_ecef(res.truth.r_e_m)[0] / DEG
    g = res.ins.geodetic()
    finite = all(np.all(np.isfinite(x)) for x in g)
    print(f"perfect, polar route (max lat {lat.max():.4f} N), {min(hours, 6.0):g} h: max horizontal error {horiz(res).max():.4f} m, "
          f"all finite: {finite}")


def closed_forms() -> None:
    lat = 45 * DEG
    ws = earth.schuler_omega_radps(lat)
    R_N, _ = earth.radii_of_curvature(lat)
    W = earth.OMEGA_IE_RADPS
    base = {"voyage": {"duration_h": 30.0, "route": [[45.0, 10.0]]}, "ins": {"rate_hz": 5.0}}
    res, _ = case("east", {**base, "gyro": {"bias_degph": [0.0, 0.01, 0.0]}})
    dn = frames.error_ned_m(res.ins.r_e_m, res.truth.r_e_m)[:, 0]
    t = res.truth.t_ns / 1e9
    win = int(round(2 * np.pi / ws))
    k = np.ones(win) / win
    y, tt = np.convolve(dn, k, "valid"), np.convolve(t, k, "valid")
    A = np.stack([np.sin(W * tt), 1 - np.cos(W * tt), np.ones_like(tt)], 1)
    a, b, _ = np.linalg.lstsq(A, y, rcond=None)[0] / np.sinc(win / (2 * np.pi / W))
    exp = -(0.01 * DEG / HOUR) / W * R_N
    print(f"east gyro 0.01 deg/h: 24 h latitude amplitude {a:.0f} m (closed form {exp:.0f} m, ratio {a / exp:.4f}); "
          f"(1-cos) term {b:.0f} m")
    res, _ = case("acc", {"voyage": {"duration_h": 1.5, "route": [[45.0, 10.0]]}, "ins": {"rate_hz": 10.0},
                          "accel": {"bias_ug": [100.0, 0, 0]}})
    dn = frames.error_ned_m(res.ins.r_e_m, res.truth.r_e_m)[:, 0]
    t = res.truth.t_ns / 1e9
    bias = 100 * 9.80665e-6
    latr, lonr, _ = frames.lla_from_ecef(res.truth.r_e_m)
    dv = np.einsum("nji,nj->ni", frames.C_en(latr, lonr), res.ins.v_e_mps - res.truth.v_e_mps)[:, 0]
    zc = t[1:][(dv[:-1] > 0) & (dv[1:] <= 0)]
    print(f"north accel 100 ug: peak dr_N {dn.max():.1f} m (closed form {2 * bias / ws**2:.1f}), peak dv_N {dv.max():.4f} m/s "
          f"(closed form {bias / ws:.4f}), Schuler period {2 * zc[0] / 60:.2f} min")
    res, _ = case("vel", {"voyage": {"duration_h": 1.5, "route": [[45.0, 10.0]]}, "ins": {"rate_hz": 10.0},
                          "init": {"vel_error_ned_mps": [0.1, 0, 0]}})
    dn = frames.error_ned_m(res.ins.r_e_m, res.truth.r_e_m)[:, 0]
    print(f"initial velocity error 0.1 m/s: peak dr_N {dn.max():.2f} m (closed form {0.1 / ws:.2f} m)")


def speed(repeat: int) -> None:
    """The default 24 h, 100 Hz voyage, written to MCAP, in a child process (wall time, peak RSS)."""
    walls, rss = [], []
    with tempfile.TemporaryDirectory() as d:
        out = Path(d) / "v.mcap"
        # warm the numba cache once
        subprocess.run([sys.executable, "-m", "ins_fg", "simulate", "default", "-o", str(out), "--hours", "0.05", "-q"],
                       check=True, cwd=ROOT, capture_output=True)
        for _ in range(repeat):
            t = time.perf_counter()
            p = subprocess.Popen([sys.executable, "-m", "ins_fg", "simulate", "default", "-o", str(out), "-q"], cwd=ROOT,
                                 stdout=subprocess.DEVNULL)
            _, status, ru = os.wait4(p.pid, 0)
            walls.append(time.perf_counter() - t)
            rss.append(ru.ru_maxrss / 1024)
            assert status == 0
        size = out.stat().st_size / 1e6
    print(f"speed: default 24 h @100 Hz strapdown voyage with log: median {np.median(walls):.1f} s over {repeat} run(s) "
          f"(target <= 60 s), peak RSS {max(rss):.0f} MB (target < 4096 MB), log {size:.0f} MB (target < 400 MB)")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="2 h spans for the accuracy cases")
    ap.add_argument("--repeat", type=int, default=1, help="runs of the speed case")
    a = ap.parse_args()
    accuracy(2.0 if a.quick else 24.0)
    closed_forms()
    speed(a.repeat)


if __name__ == "__main__":
    main()
