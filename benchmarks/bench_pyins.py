"""Side by side with python-ins (nmayorov's pyins, the `bench` extra): generate ideal IMU data for
the same true trajectory and integrate it, then compare time and accuracy with ins-fg.

Run: ``.venv/bin/pip install -e '.[bench]' && .venv/bin/python benchmarks/bench_pyins.py [--hours H]``.
pyins runs with ``with_altitude=False`` (its vertical channel diverges, DOMAIN.md 7).
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from ins_fg import frames  # noqa: E402
from ins_fg.scenario import from_dict  # noqa: E402
from ins_fg.simulate import build_truth, simulate  # noqa: E402
from ins_fg.units import DEG  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--hours", type=float, default=1.0)
    a = ap.parse_args()
    import pyins.sim
    import pyins.strapdown

    d = {"voyage": {"duration_h": a.hours, "route": [[45.0, -30.0], [45.5, -29.0]], "speed_kn": 20.0},
         "sea": {"roll_amp_deg": 5.0, "pitch_amp_deg": 2.0, "yaw_amp_deg": 1.0}, "ins": {"rate_hz": 100.0},
         "fixes": {"enabled": False}}
    sc = from_dict(d)
    simulate(from_dict({**d, "voyage": {**d["voyage"], "duration_h": 0.01}}))  # warm the numba cache
    t0 = time.perf_counter()
    res = simulate(sc)
    t_ours = time.perf_counter() - t0
    h_ours = frames.horizontal_error_m(res.ins.r_e_m, res.truth.r_e_m)[0]

    traj = build_truth(sc, np.random.default_rng(sc.seed).spawn(7)[0])
    t = np.arange(0, int(a.hours * 3600 * 100) + 1) / 100.0
    st = traj.evaluate(t)
    lat, lon, h = frames.lla_from_ecef(st.r_e_m)
    C_nb = np.einsum("nji,njk->nik", frames.C_en(lat, lon), st.C_eb)
    rph = frames.rpy_from_C_nb(C_nb) / DEG
    vn = np.einsum("nji,nj->ni", frames.C_en(lat, lon), st.v_e_mps)
    lla = np.c_[lat / DEG, lon / DEG, h]
    t0 = time.perf_counter()
    ptraj, pimu = pyins.sim.generate_imu(t, lla, rph, vn, sensor_type="increment")
    t_gen = time.perf_counter() - t0
    t0 = time.perf_counter()
    inc = pyins.strapdown.compute_increments_from_imu(pimu, "increment")
    integ = pyins.strapdown.Integrator(ptraj.iloc[0], with_altitude=False)
    out = integ.integrate(inc)
    t_int = time.perf_counter() - t0
    r_p = frames.ecef_from_lla(out["lat"].values * DEG, out["lon"].values * DEG, h[: len(out)])
    h_p = frames.horizontal_error_m(r_p[::100], st.r_e_m[: len(out)][::100])[0]
    print(f"{a.hours:g} h, 20 kn with sea state, 100 Hz, perfect IMU:")
    print(f"  ins-fg : truth+IMU+INS {t_ours:.1f} s, max horizontal error {h_ours.max():.4f} m")
    print(f"  pyins  : generate {t_gen:.1f} s + integrate {t_int:.1f} s = {t_gen + t_int:.1f} s, "
          f"max horizontal error {h_p.max():.4f} m")
    print(f"  speed ratio pyins/ins-fg: {(t_gen + t_int) / t_ours:.1f}x")


if __name__ == "__main__":
    main()
