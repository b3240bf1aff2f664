"""ESG calibration benchmarks (issue 11 part 4): 72 h with fixes every 2 h over three legs, then
72 h free, over seeds and drift magnitudes; a 30-day ESG voyage smoothed with 60 s nodes; the
shared solver against GTSAM's Levenberg-Marquardt on the same graph of Python custom factors.

The ESG monitor correcting a semi-analytic INS on the same voyage (``--part pairing``).

Run: ``.venv/bin/python benchmarks/bench_esg.py [--part accuracy|speed|lm|pairing|all] [--seeds N] [--quick]``.
Prints one line per figure. The 30-day log is simulated on first use and kept in ``--tmp``.
"""
from __future__ import annotations

import argparse
import resource
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from ins_fg import frames  # noqa: E402
from ins_fg.io.mcap_log import read_log  # noqa: E402
from ins_fg.scenario import from_dict  # noqa: E402
from ins_fg.sensors.esg import rms_drift_degph  # noqa: E402
from ins_fg.simulate import simulate  # noqa: E402
from ins_fg.smoother import SmootherConfig  # noqa: E402
from ins_fg.smoothing import solver as sv  # noqa: E402
from ins_fg.smoothing.esg import EsgOptions, EsgProblem, predict, smooth_esg  # noqa: E402
from ins_fg.units import DEG, NMI  # noqa: E402

ROUTE = [[45.0, -30.0], [47.0, -28.0], [46.0, -24.0], [44.0, -25.0]]
"""The esg_72h route: course changes of about 100 deg and more."""
SPREADS = {"esg_conical_sigma_degph": 0.002, "esg_quadrature_sigma_degph": 0.002,
           "esg_mass_unbalance_sigma_degph_per_g": 0.002, "esg_anisoelastic_sigma_degph_per_g2": 0.0005}
"""esg_typical's turn-on spreads; ``--scales`` multiplies them."""


def scenario(hours: float, fixes_until_h: float, seed: int, scale: float = 1.0, route=ROUTE, random: bool = True):
    g = {"preset": "esg_typical", **{k: v * scale for k, v in SPREADS.items()}}
    if not random:
        g.update({"rrw_degph_rth": 0.0, "markov_sigma_degph": 0.0})
    return from_dict({"voyage": {"duration_h": hours, "route": route, "speed_kn": 15.0},
                      "ins": {"type": "esg", "rate_hz": 1.0, "nav_rate_hz": 0.1, "esg_pickoff_noise_arcsec": 0.05},
                      "gyro": g, "accel": {"preset": "nav_rlg"},
                      "fixes": {"enabled": True, "interval_h": 2.0, "sigma_m": 10.0,
                                "outages_h": [[fixes_until_h + 0.01, hours + 1.0]]},
                      "scenario": {"seed": seed}})


def horizontal_error(log, t_s, r_e_m):
    tru = log.nav["/truth/nav"]
    r_t = frames.ecef_from_lla(np.interp(t_s, tru.t_s, tru.lat_deg) * DEG, np.interp(t_s, tru.t_s, tru.lon_deg) * DEG,
                               np.interp(t_s, tru.t_s, tru.height_m))
    return frames.horizontal_error_m(r_e_m, r_t)[0]


def accuracy(tmp: Path, seeds: list[int], scales: list[float], cal_h: float, node_s: float, random: bool = True) -> None:
    import json

    print(f"# accuracy: {cal_h:g} h with fixes every 2 h (10 m), then {cal_h:g} h free; {node_s:g} s nodes; random drift "
          f"terms (esg_typical: Markov 0.0003 deg/h 24 h, rate random walk 0.0001 (deg/h)/sqrt(h)) "
          f"{'on' if random else 'off'}")
    for scale in scales:
        z_all, inf_all, cut_rms, cut_fin, rows = [], [], [], [], []
        for seed in seeds:
            path = tmp / f"esg_{scale:g}_{seed}{'' if random else '_norandom'}.mcap"
            if not path.exists():
                simulate(scenario(2 * cal_h, cal_h, seed, scale, random=random), path)
            log = read_log(path, with_imu=False)
            t0 = time.perf_counter()
            sol = smooth_esg(log, SmootherConfig(), EsgOptions(node_interval_s=node_s, t_end_s=cal_h * 3600.0))
            t_cal = time.perf_counter() - t0
            s = sol.summary
            drift = json.loads(log.metadata["ins_fg.run"]["truth_parameters_json"])["esg"]["drift"]["coefficients_si"]
            rms = [rms_drift_degph({k: v[j] for k, v in drift.items()}) for j in range(2)]
            coefs = {n: v for n, v in s["parameters"].items() if n.startswith("rotor")}
            z = np.array([(v["estimate"] - v["truth"]) / v["sigma"] for v in s["parameters"].values()])
            zc = np.array([(v["estimate"] - v["truth"]) / v["sigma"] for v in coefs.values()])
            informed = [n for n, v in coefs.items() if v["sigma"] < 0.5 * v["prior_sigma"]]
            z_all.append(zc)
            inf_all.append(len(informed))
            p = predict(log, s)
            pz = predict(log, s, coefficients="zero")
            e = horizontal_error(log, p.t_s, p.r_e_m)
            ez = horizontal_error(log, pz.t_s, pz.r_e_m)
            ins = log.nav["/ins/nav"]
            r_ins = frames.ecef_from_lla(ins.lat_deg * DEG, ins.lon_deg * DEG, ins.height_m)
            e_ins = horizontal_error(log, ins.t_s, r_ins)
            m = ins.t_s <= cal_h * 3600.0
            sig = np.hypot(p.pos_sigma_ned_m[:, 0], p.pos_sigma_ned_m[:, 1])
            rms_c, rms_z = np.sqrt(np.mean(e**2)), np.sqrt(np.mean(ez**2))
            cut_rms.append(rms_z / rms_c)
            cut_fin.append(ez[-1] / max(e[-1], 1e-9))
            free_h = (p.t_s[-1] - p.t_s[0]) / 3600.0
            print(f"scale {scale:g} seed {seed}: rotor RMS drift {rms[0]:.4f}, {rms[1]:.4f} deg/h; calibration "
                  f"{t_cal:.1f} s, {s['nodes']} nodes, fit chi2/dof {s['fit']['cost_per_dof']:.2f} "
                  f"({s['fit']['segments']['failed']}/{s['fit']['segments']['n']} segments fail); coefficients within "
                  f"3 sigma {np.mean(np.abs(zc) < 3):.2f} (all parameters {np.mean(np.abs(z) < 3):.2f}); sigma < prior/2 "
                  f"{len(informed)}/12; unobservable: {', '.join(s['unobservable_parameters']) or 'none'}; "
                  f"correlated pairs {len(s['parameter_correlations'])}")
            print(f"    free leg {free_h:.0f} h: raw INS RMS {np.sqrt(np.mean(e_ins[~m] ** 2)):.0f} m; no drift "
                  f"correction RMS {rms_z:.0f} m final {ez[-1]:.0f} m ({ez[-1] / NMI / free_h:.3f} nmi/h); calibrated "
                  f"RMS {rms_c:.0f} m final {e[-1]:.0f} m ({e[-1] / NMI / free_h:.4f} nmi/h); cut RMS {rms_z / rms_c:.1f}x "
                  f"final {ez[-1] / max(e[-1], 1e-9):.1f}x; calibrated error within 3 sigma {np.mean(e < 3 * sig):.2f}; "
                  f"raw INS over the calibration leg {e_ins[m][-1] / NMI / cal_h:.3f} nmi/h (anchor 0.1)")
            rows.append(rms)
        z = np.concatenate(z_all)
        print(f"scale {scale:g} random {'on' if random else 'off'} ({len(seeds)} seeds, rotor RMS drift {np.min(rows):.4f} to {np.max(rows):.4f} deg/h): "
              f"coefficients within 3 sigma {np.mean(np.abs(z) < 3):.3f} (target >= 0.9); sigma < prior/2 "
              f"{np.mean(inf_all):.1f} of 12 on average; free-leg cut RMS median {np.median(cut_rms):.1f}x "
              f"(min {np.min(cut_rms):.1f}x), final median {np.median(cut_fin):.1f}x (target >= 5)")


def days30_log(tmp: Path) -> Path:
    path = tmp / "esg_30d.mcap"
    if not path.exists():
        t0 = time.perf_counter()
        route = [[45.0, -30.0], [47.0, -20.0], [40.0, -10.0], [35.0, -20.0], [40.0, -35.0], [45.0, -30.0]]
        simulate(scenario(720.0, 720.0, 1, route=route), path)
        print(f"simulated {path} in {time.perf_counter() - t0:.0f} s")
    return path


def speed(tmp: Path, repeat: int) -> None:
    print("# speed: 30-day ESG voyage, 0.1 Hz output, fixes every 2 h, 60 s nodes")
    path = days30_log(tmp)
    t0 = time.perf_counter()
    log = read_log(path, with_imu=False)
    read_s = time.perf_counter() - t0
    ins = log.nav["/ins/nav"]
    e_ins = horizontal_error(log, ins.t_s, frames.ecef_from_lla(ins.lat_deg * DEG, ins.lon_deg * DEG, ins.height_m))
    print(f"30 d INS error: final {e_ins[-1] / 1000:.1f} km, max {e_ins.max() / 1000:.1f} km "
          f"({e_ins[-1] / NMI / 720.0:.3f} nmi/h)")
    for robust in ("cauchy", "none"):
        times = []
        for _ in range(repeat):
            t0 = time.perf_counter()
            sol = smooth_esg(log, SmootherConfig(robust=robust), EsgOptions(node_interval_s=60.0))
            times.append(time.perf_counter() - t0)
        e = horizontal_error(log, sol.t_s, sol.r_e_m)
        rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
        s = sol.summary
        print(f"30 d, robust {robust}: {s['nodes']} nodes, smooth median {np.median(times):.1f} s (of {repeat}; target "
              f"<= 60), log read {read_s:.1f} s apart; passes {[(p['node_interval_s'], round(p['second_order_m'], 2)) for p in s['passes']]}; "
              f"split { {k: round(v, 1) for k, v in s['time_s'].items()} }; peak RSS {rss:.0f} MB; smoothed RMS "
              f"{np.sqrt(np.mean(e**2)):.1f} m; fit chi2/dof {s['fit']['cost_per_dof']:.2f} "
              f"({s['fit']['segments']['failed']}/{s['fit']['segments']['n']} segments fail)")


def lm_versus_solver(tmp: Path, node_counts: list[int]) -> None:
    import gtsam

    print("# GTSAM Levenberg-Marquardt (MULTIFRONTAL_QR) on Python CustomFactors against the shared solver, same graph")
    log = read_log(days30_log(tmp), with_imu=False)
    for nodes in node_counts:
        pb = EsgProblem(log, SmootherConfig(robust="none"), EsgOptions(node_interval_s=60.0,
                                                                        t_end_s=60.0 * (nodes - 1) + 10.0))
        x0 = pb.zero_state()
        t0 = time.perf_counter()
        st = sv.new_stats()
        x = sv.gauss_newton(pb, x0, max_iterations=5, stats=st)
        ours = time.perf_counter() - t0
        c_ours = sv.cost(pb.blocks(x, 0, pb.n_nodes, None))
        g, vals, to_steps = sv.linear_custom_graph(pb, x0)
        params = gtsam.LevenbergMarquardtParams()
        params.setLinearSolverType("MULTIFRONTAL_QR")
        t0 = time.perf_counter()
        opt = gtsam.LevenbergMarquardtOptimizer(g, vals, params)
        res = opt.optimize()
        lm = time.perf_counter() - t0
        d, ds = to_steps(res)
        c_lm = sv.cost(pb.blocks(pb.retract(x0, d, ds, 0), 0, pb.n_nodes, None))
        print(f"nodes {pb.n_nodes}, factors {g.size()}: shared solver {ours:.3f} s ({st['iterations']} iterations, cost "
              f"{c_ours:.6g}); GTSAM LM on CustomFactors {lm:.2f} s ({opt.iterations()} iterations, cost {c_lm:.6g}); "
              f"LM / ours = {lm / ours:.0f}x")


def pairing(tmp: Path, seeds: list[int]) -> None:
    """The ESG monitor correcting a semi-analytic INS (the book's pairing): the same voyage and truth,
    a semi-analytic INS with nav-grade floated gyros and no resets; over the free 72 h the ESG
    monitor's calibrated prediction (hourly, with its sigma) stands in for the fixes of the
    INS-output smoother on the semi-analytic log. The monitor's errors are correlated over hours and
    are taken as independent, so the corrected INS's sigma is optimistic; its error is what counts."""
    import copy

    from ins_fg.smoothing.ins_output import InsOutputOptions, smooth_ins_output

    print("# pairing: semi-analytic INS corrected by the ESG monitor over the free 72 h (fixes every 2 h before)")
    cfg = SmootherConfig()
    for seed in seeds:
        pe = tmp / f"esg_1_{seed}.mcap"
        if not pe.exists():
            simulate(scenario(144.0, 72.0, seed), pe)
        ps = tmp / f"sa_{seed}.mcap"
        if not ps.exists():
            sc = from_dict({"voyage": {"duration_h": 144.0, "route": ROUTE, "speed_kn": 15.0},
                            "ins": {"type": "semi_analytic", "rate_hz": 1.0, "nav_rate_hz": 1 / 60},
                            "gyro": {"model": "floated", "bias_sigma_degph": 0.003, "markov_sigma_degph": 0.0005,
                                     "markov_tau_h": 6.0},
                            "accel": {"preset": "nav_rlg"},
                            "fixes": {"enabled": True, "interval_h": 2.0, "sigma_m": 10.0, "outages_h": [[72.01, 145.0]]},
                            "scenario": {"seed": seed}})
            simulate(sc, ps)
        esg, sa = read_log(pe, with_imu=False), read_log(ps, with_imu=False)
        same = np.abs(np.interp(sa.nav["/truth/nav"].t_s, esg.nav["/truth/nav"].t_s, esg.nav["/truth/nav"].lat_deg)
                      - sa.nav["/truth/nav"].lat_deg).max()
        cal = smooth_esg(esg, cfg, EsgOptions(node_interval_s=60.0, t_end_s=72 * 3600.0))
        p = predict(esg, cal.summary)
        lat, lon, _, _, _ = p.geodetic()
        sel = np.arange(0, len(p.t_s), 60)[1:]  # hourly
        cov = np.zeros((len(sel), 3, 3))
        cov[:, 0, 0], cov[:, 1, 1], cov[:, 2, 2] = p.pos_sigma_ned_m[sel, 1] ** 2, p.pos_sigma_ned_m[sel, 0] ** 2, 1e6
        f0 = sa.fixes
        m = f0["t_s"] <= 72 * 3600.0 + 1.0
        sa_esg = copy.copy(sa)
        sa_esg.fixes = {"t_s": np.r_[f0["t_s"][m], p.t_s[sel]], "lat_deg": np.r_[f0["lat_deg"][m], lat[sel]],
                        "lon_deg": np.r_[f0["lon_deg"][m], lon[sel]],
                        "height_m": np.r_[f0["height_m"][m], np.full(len(sel), np.nan)],
                        "cov_enu_m2": np.concatenate([f0["cov_enu_m2"][m], cov]),
                        "kind": list(np.asarray(f0["kind"])[m]) + ["esg"] * len(sel)}
        s_fix = smooth_ins_output(sa, cfg, InsOutputOptions())
        s_pair = smooth_ins_output(sa_esg, cfg, InsOutputOptions())
        ins = sa.nav["/ins/nav"]
        e_raw = horizontal_error(sa, ins.t_s, frames.ecef_from_lla(ins.lat_deg * DEG, ins.lon_deg * DEG, ins.height_m))
        e_raw = e_raw[ins.t_s > 72 * 3600.0]
        e_fix = horizontal_error(sa, s_fix.t_s, s_fix.r_e_m)[s_fix.t_s > 72 * 3600.0]
        e_pair = horizontal_error(sa, s_pair.t_s, s_pair.r_e_m)[s_pair.t_s > 72 * 3600.0]
        e_esg = horizontal_error(esg, p.t_s, p.r_e_m)

        def rf(e):
            return f"RMS {np.sqrt(np.mean(e ** 2)):.0f} m, final {e[-1]:.0f} m"

        print(f"seed {seed} (same truth: {same:.1e} deg): free 72 h: semi-analytic raw {rf(e_raw)}; smoothed with the "
              f"first 72 h's fixes only {rf(e_fix)}; corrected by the ESG monitor {rf(e_pair)} (fit chi2/dof "
              f"{s_pair.summary['fit']['cost_per_dof']:.2f}); the ESG monitor itself {rf(e_esg)}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--part", choices=["accuracy", "speed", "lm", "pairing", "all"], default="all")
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--scales", default="0.4,1,3", help="multipliers of esg_typical's coefficient spreads")
    ap.add_argument("--quick", action="store_true", help="24 h + 24 h, 2 seeds, one scale; LM at 500 nodes")
    ap.add_argument("--random", choices=["on", "off", "both"], default="both",
                    help="esg_typical's random drift terms in the simulated voyages")
    ap.add_argument("--repeat", type=int, default=1)
    ap.add_argument("--lm-nodes", default="1000,2000,4000")
    ap.add_argument("--tmp", default="/tmp/bench_esg")
    a = ap.parse_args()
    tmp = Path(a.tmp)
    tmp.mkdir(parents=True, exist_ok=True)
    if a.part in ("accuracy", "all"):
        for rnd in ([True, False] if a.random == "both" else [a.random == "on"]):
            if a.quick:
                accuracy(tmp, [1, 2], [1.0], 24.0, 600.0, rnd)
            else:
                accuracy(tmp, list(range(1, a.seeds + 1)), [float(s) for s in a.scales.split(",")], 72.0, 60.0, rnd)
    if a.part in ("speed", "all") and not a.quick:
        speed(tmp, a.repeat)
    if a.part in ("pairing", "all"):
        pairing(tmp, [1, 2] if a.quick else [1, 2, 3])
    if a.part in ("lm", "all"):
        lm_versus_solver(tmp, [500] if a.quick else [int(n) for n in a.lm_nodes.split(",")])


if __name__ == "__main__":
    main()
