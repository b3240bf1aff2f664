"""ESG drift calibration from fixes and the free-running prediction (issue 11 part 4), at reduced
size: 24 h with fixes every 2 h over three legs, then 24 h free (benchmarks/bench_esg.py runs the
72 h + 72 h case over 5 seeds)."""
import copy
import json
import math

import numpy as np
import pytest
from helpers import scenario

from ins_fg import cli, frames
from ins_fg.io.mcap_log import read_log
from ins_fg.simulate import simulate
from ins_fg.smoother import SmootherConfig
from ins_fg.smoothing import solver as sv
from ins_fg.smoothing.esg import EsgOptions, EsgProblem, EsgSmoothError, predict, smooth_esg
from ins_fg.solution_io import summary_json

ROUTE = [[45.0, -30.0], [47.0, -28.0], [46.0, -24.0], [44.0, -25.0]]
H = 24.0


def _voyage(path, seed, hours=2 * H, fixes_until_h=H, **gyro):
    sc = scenario(voyage={"duration_h": hours, "route": ROUTE, "speed_kn": 15.0},
                  ins={"type": "esg", "rate_hz": 1.0, "nav_rate_hz": 0.1, "esg_pickoff_noise_arcsec": 0.05},
                  gyro={"preset": "esg_typical", **gyro}, accel={"preset": "nav_rlg"},
                  fixes={"enabled": True, "interval_h": 2.0, "sigma_m": 10.0,
                         "outages_h": [[fixes_until_h + 0.01, hours + 1.0]]},
                  scenario={"seed": seed})
    simulate(sc, path)
    return read_log(path, with_imu=False)


@pytest.fixture(scope="module")
def voyages(tmp_path_factory):
    d = tmp_path_factory.mktemp("esgcal")
    out = []
    for seed in (1, 2):
        log = _voyage(d / f"v{seed}.mcap", seed)
        sol = smooth_esg(log, None, EsgOptions(node_interval_s=600.0, t_end_s=H * 3600.0))
        out.append((log, sol))
    return d, out


def _truth_track(log):
    tn = log.nav["/truth/nav"]
    return tn.t_s, frames.ecef_from_lla(np.radians(tn.lat_deg), np.radians(tn.lon_deg), tn.height_m)


def _horizontal_error(log, t_s, r_e_m):
    tt, rt = _truth_track(log)
    rti = np.stack([np.interp(t_s, tt, rt[:, a]) for a in range(3)], 1)
    return frames.horizontal_error_m(r_e_m, rti)[0]


def test_coefficients_within_3_sigma_and_summary(voyages):
    _, runs = voyages
    z = []
    for log, sol in runs:
        s = sol.summary
        assert s["problem"] == "esg" and s["converged"] and s["fit"]["ok"], s["fit"]
        assert s["fit"]["segments"]["failed"] == 0
        params = s["parameters"]
        assert len(params) == 14 and {"rotor1_k1_degph", "rotor2_mass_unbalance_degph_per_g",
                                      "rotor2_anisoelastic_degph_per_g2", "accel_bias_x_ug"} <= set(params)
        for name, v in params.items():
            assert set(v) == {"estimate", "sigma", "prior_sigma", "truth"}
            assert all(math.isfinite(v[k]) for k in ("estimate", "sigma", "prior_sigma")) and v["truth"] is not None
            assert 0 < v["sigma"] <= v["prior_sigma"] * (1 + 1e-9)
            z.append((v["estimate"] - v["truth"]) / v["sigma"])
        # the fixes inform the coefficients that the geometry lets them see, and the summary names the rest
        informed = [n for n, v in params.items() if v["sigma"] < 0.5 * v["prior_sigma"]]
        assert len(informed) >= 4, informed
        assert set(s["unobservable_parameters"]) == set(params) - set(informed)
        assert any("stay near their prior" in w for w in s["warnings"])
        for pair in s["parameter_correlations"]:
            assert abs(pair["correlation"]) > 0.9 and pair["a"] in params and pair["b"] in params
        json.loads(summary_json(s))  # serialisable
        # relinearised along the output with the first pass's spin-axis errors removed, until the
        # second-order term is below a metre
        assert len(s["passes"]) >= 2 and s["passes"][0]["second_order_m"] > 1.0
        assert s["passes"][-1]["second_order_m"] <= 1.0
    z = np.abs(np.array(z))
    assert np.mean(z < 3.0) >= 0.9, z


def test_calibrated_prediction_cuts_the_free_leg_error(voyages):
    """On the free 24 h after the calibration, the calibrated model's correction cuts the position
    error at least 3x (RMS over the leg) against the same start state with no drift correction
    (the 72 h benchmark asks for 5x: a 24 h calibration sees less of the geometry), and its sigma
    covers the error."""
    for log, sol in voyages[1]:
        p = predict(log, sol.summary)
        pz = predict(log, sol.summary, coefficients="zero")
        assert p.summary["prediction"]["from_calibration_end"] and p.summary["problem"] == "esg_predict"
        assert p.t_s[0] == pytest.approx(H * 3600.0, abs=10.0) and p.t_s[-1] > 2 * H * 3600.0 - 20.0
        e = _horizontal_error(log, p.t_s, p.r_e_m)
        ez = _horizontal_error(log, pz.t_s, pz.r_e_m)
        rms, rms_z = np.sqrt(np.mean(e**2)), np.sqrt(np.mean(ez**2))
        assert rms_z > 3.0 * rms, (rms_z, rms)
        sig = np.hypot(p.pos_sigma_ned_m[:, 0], p.pos_sigma_ned_m[:, 1])
        assert np.mean(e < 3.0 * sig) > 0.9
        assert np.isfinite(p.pos_sigma_ned_m).all() and np.isfinite(p.r_e_m).all()


def test_smoothed_track_against_truth(voyages):
    log, sol = voyages[1][0]
    e = _horizontal_error(log, sol.t_s, sol.r_e_m)
    ins = log.nav["/ins/nav"]
    m = ins.t_s <= H * 3600.0
    r_ins = frames.ecef_from_lla(np.radians(ins.lat_deg[m]), np.radians(ins.lon_deg[m]), ins.height_m[m])
    e_ins = _horizontal_error(log, ins.t_s[m], r_ins)
    assert np.sqrt(np.mean(e**2)) < 0.1 * np.sqrt(np.mean(e_ins**2))
    sig = np.hypot(sol.pos_sigma_ned_m[:, 0], sol.pos_sigma_ned_m[:, 1])
    assert np.mean(e < 3.0 * sig) > 0.9


def test_cli_predict_writes_the_corrected_output(voyages, capsys):
    d, runs = voyages
    log, sol = runs[0]
    cal = d / "summary.json"
    cal.write_text(summary_json(sol.summary))
    out = d / "predicted.mcap"
    summ = d / "pred.json"
    assert cli.main(["predict", str(log.path), "--calibration", str(cal), "-o", str(out), "--summary", str(summ)]) == 0
    assert "from 24.00 h (the calibration end)" in capsys.readouterr().out
    pl = read_log(out, with_imu=False)
    nav = pl.nav["/solution/nav"]
    p = predict(log, sol.summary)
    assert len(nav.t_s) == len(p.t_s)
    np.testing.assert_allclose(nav.lat_deg, p.geodetic()[0], atol=1e-9)
    assert json.loads(summ.read_text())["prediction"]["coefficients"] == "calibrated"


def test_cli_predict_bad_calibration(voyages, capsys, tmp_path):
    d, runs = voyages
    log = runs[0][0]
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"parameters": {}}))
    assert cli.main(["predict", str(log.path), "--calibration", str(bad), "-o", str(tmp_path / "p.mcap")]) == 2
    err = capsys.readouterr().err
    assert "ins-fg predict: error:" in err and "'version'" in err and "ins-fg smooth" in err
    bad.write_text("{not json")
    assert cli.main(["predict", str(log.path), "--calibration", str(bad), "-o", str(tmp_path / "p.mcap")]) == 2
    assert "not JSON" in capsys.readouterr().err
    assert not (tmp_path / "p.mcap").exists()


def test_predict_on_another_log_starts_from_the_alignment_prior(voyages):
    d, runs = voyages
    log1, sol1 = runs[0]
    log2 = runs[1][0]
    p = predict(log2, sol1.summary)
    assert not p.summary["prediction"]["from_calibration_end"]
    assert p.t_s[0] < 20.0
    assert any("not the continuation" in w for w in p.summary["warnings"])


def test_more_coefficients_than_the_voyage_observes(tmp_path):
    """A 6 h voyage on one leg with three fixes: 14 parameters, most of them unobservable. The
    solution converges, nothing is NaN, the unobservable ones keep about their prior sigma and the
    summary says so."""
    log = _voyage(tmp_path / "short.mcap", 4, hours=6.0, fixes_until_h=6.0)
    sol = smooth_esg(log, SmootherConfig(), EsgOptions(node_interval_s=900.0))
    s = sol.summary
    assert s["converged"]
    vals = [v[k] for v in s["parameters"].values() for k in ("estimate", "sigma", "prior_sigma")]
    assert np.all(np.isfinite(vals))
    assert len(s["unobservable_parameters"]) >= 8
    for n in s["unobservable_parameters"]:
        v = s["parameters"][n]
        assert 0.5 * v["prior_sigma"] < v["sigma"] <= v["prior_sigma"] * (1 + 1e-9)
    assert np.isfinite(sol.r_e_m).all() and np.isfinite(sol.pos_sigma_ned_m).all()
    assert any("stay near their prior" in w for w in s["warnings"])


def test_solver_graph_and_gtsam_lm_agree(voyages):
    """The ESG problem's graph through GTSAM's own LM (CustomFactors of the same rows, QR) reaches
    the shared solver's cost (a linear problem: both are its least-squares solution)."""
    import gtsam

    log = voyages[1][0][0]
    pb = EsgProblem(log, SmootherConfig(robust="none"), EsgOptions(node_interval_s=1800.0, t_end_s=12 * 3600.0))
    x0 = pb.zero_state()
    x = sv.gauss_newton(pb, x0)
    c_ours = sv.cost(pb.blocks(x, 0, pb.n_nodes, None))
    g, vals, to_steps = sv.linear_custom_graph(pb, x0)
    params = gtsam.LevenbergMarquardtParams()
    params.setLinearSolverType("MULTIFRONTAL_QR")
    res = gtsam.LevenbergMarquardtOptimizer(g, vals, params).optimize()
    dn, ds = to_steps(res)
    c_lm = sv.cost(pb.blocks(pb.retract(x0, dn, ds, 0), 0, pb.n_nodes, None))
    assert c_lm == pytest.approx(c_ours, rel=1e-6)


def test_non_esg_log_is_refused(voyages):
    log = copy.copy(voyages[1][0][0])
    run = dict(log.metadata["ins_fg.run"])
    run["scenario_toml"] = run["scenario_toml"].replace('type = "esg"', 'type = "semi_analytic"')
    log.metadata = {**log.metadata, "ins_fg.run": run}
    with pytest.raises(EsgSmoothError, match="ins.type = 'semi_analytic'"):
        smooth_esg(log)
    log.json_topics = {k: v for k, v in log.json_topics.items() if k != "/ins/esg"}
    log.metadata = voyages[1][0][0].metadata
    with pytest.raises(EsgSmoothError, match="no /ins/esg readouts"):
        smooth_esg(log)
    with pytest.raises(EsgSmoothError, match="unknown key smoother.esg.node_intervall_s"):
        EsgOptions.from_dict({"node_intervall_s": 60.0})


def test_coarse_relinearisation_passes_give_the_fine_solution(voyages):
    """Relinearising on coarse nodes (with the robust weights found there) and solving once at the
    nodes gives the solution of relinearising at the nodes throughout."""
    log = voyages[1][0][0]
    cfg = SmootherConfig()
    base = dict(node_interval_s=300.0, t_end_s=H * 3600.0)
    a = smooth_esg(log, cfg, EsgOptions(**base, coarse_node_interval_s=1800.0)).summary
    b = smooth_esg(log, cfg, EsgOptions(**base, coarse_node_interval_s=300.0)).summary
    assert a["passes"][0]["node_interval_s"] == 1800.0 and a["passes"][-1]["node_interval_s"] == 300.0
    assert all(p["node_interval_s"] == 300.0 for p in b["passes"])
    for n, v in a["parameters"].items():
        w = b["parameters"][n]
        assert abs(v["estimate"] - w["estimate"]) < 0.05 * w["sigma"], n
        assert v["sigma"] == pytest.approx(w["sigma"], rel=1e-3)


def test_ins_fg_smooth_takes_the_esg_path(voyages, tmp_path):
    """ins_fg.smooth and `ins-fg smooth` send an ESG log to the ESG problem (settings from
    [smoother.esg]), with the same answer as smooth_esg."""
    import ins_fg
    from ins_fg.cli import main

    d, runs = voyages
    log, ref = runs[0]
    cfg = ins_fg.SmootherConfig(esg={"node_interval_s": 600.0, "t_end_s": H * 3600.0})
    sol = ins_fg.smooth(d / "v1.mcap", cfg)
    assert sol.summary["ins_type"] == "esg"
    np.testing.assert_allclose(sol.r_e_m, ref.r_e_m, rtol=0, atol=1e-6)
    toml = tmp_path / "s.toml"
    toml.write_text(f"[smoother.esg]\nnode_interval_s = 600.0\nt_end_s = {H * 3600.0}\n")
    assert main(["smooth", str(d / "v1.mcap"), "-o", str(tmp_path / "sol.mcap"), "--config", str(toml)]) == 0
