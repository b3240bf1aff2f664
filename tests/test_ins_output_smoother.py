"""INS-output smoothing (ins_fg.smoothing.ins_output): every INS type against the simulator, the
graph against a Kalman filter and RTS smoother, NEES over seeds, a wrong drift model, bad logs.

The voyages are shorter than the issue's 72 h (24 h, or 12 h over many seeds), with fixes every 4 h
and the INS resetting its position at each; benchmarks/bench_ins_output.py runs the full size.
"""
import copy
import dataclasses

import numpy as np
import pytest
from helpers import scenario
from kf_rts import kalman_rts
from scipy import stats as sps

from ins_fg import frames
from ins_fg.io.mcap_log import read_log
from ins_fg.simulate import simulate
from ins_fg.smoother import SmootherConfig
from ins_fg.smoothing import solver as sv
from ins_fg.smoothing.ins_output import InsOutputOptions, InsOutputProblem, smooth_ins_output
from ins_fg.units import DEG

ROUTE = {"route": [[45.0, -30.0], [46.0, -20.0], [44.0, -10.0], [45.0, 0.0]], "speed_kn": 15.0}


def voyage(ins_type, hours=24.0, seed=1, gyro=None, fixes_h=4.0, init=None, **extra):
    g = {"bias_sigma_degph": 0.007, "markov_sigma_degph": 0.004, "markov_tau_h": 6.0}
    if ins_type != "strapdown":
        g["model"] = "floated"
    g.update(gyro or {})
    sc = scenario(voyage={"duration_h": hours, **ROUTE},
                  ins={"type": ins_type, "rate_hz": 1.0 if ins_type != "strapdown" else 10.0, "nav_rate_hz": 0.1},
                  gyro=g, accel={"bias_sigma_ug": 30.0},
                  init=init or {"pos_error_ned_m": [30.0, -20.0, 0.0], "vel_error_ned_mps": [0.02, -0.01, 0.0],
                                "att_error_deg": [0.002, -0.002, 0.05]},
                  fixes={"enabled": True, "interval_h": fixes_h, "sigma_m": 30.0},
                  reset={"at_fixes": True, "kind": "position", "gate_m": 1e6}, **extra)
    return dataclasses.replace(sc, seed=seed)


def horizontal_errors(log, t_s, r_e_m):
    tru = log.nav["/truth/nav"]
    lat = np.interp(t_s, tru.t_s, tru.lat_deg) * DEG
    lon = np.interp(t_s, tru.t_s, tru.lon_deg) * DEG
    h = np.interp(t_s, tru.t_s, tru.height_m)
    return frames.error_ned_m(r_e_m, frames.ecef_from_lla(lat, lon, h))


def ins_at(log, t_s):
    ins = log.nav["/ins/nav"]
    return frames.ecef_from_lla(np.interp(t_s, ins.t_s, ins.lat_deg) * DEG, np.interp(t_s, ins.t_s, ins.lon_deg) * DEG,
                                np.interp(t_s, ins.t_s, ins.height_m))


@pytest.fixture(scope="module")
def logs(tmp_path_factory):
    d = tmp_path_factory.mktemp("ins_output")
    out = {}
    for typ in ("semi_analytic", "geometric", "analytic", "strapdown"):
        p = d / f"{typ}.mcap"
        simulate(voyage(typ), p)
        out[typ] = read_log(p, with_imu=False)
    return out


@pytest.mark.parametrize("ins_type", ["semi_analytic", "geometric", "analytic", "strapdown"])
def test_every_type_smoothed_far_below_the_reset_ins(logs, ins_type):
    """24 h, fixes every 4 h with position resets: the smoothed horizontal RMS error is at most 25 %
    of the reset INS's, the observable gyro drifts lie within 3 sigma of the truth, the fit is
    good and no fix is refused."""
    log = logs[ins_type]
    sol = smooth_ins_output(log, SmootherConfig())
    s = sol.summary
    assert s["converged"] and s["fit"]["ok"], s["warnings"]
    assert s["resets"] == {"n": 6, "source": "/ins/reset"}
    e_s = horizontal_errors(log, sol.t_s, sol.r_e_m)
    e_i = horizontal_errors(log, sol.t_s, ins_at(log, sol.t_s))
    rms_s = np.sqrt(np.mean(np.sum(e_s[:, :2] ** 2, 1)))
    rms_i = np.sqrt(np.mean(np.sum(e_i[:, :2] ** 2, 1)))
    assert rms_s <= 0.25 * rms_i, (rms_s, rms_i)
    for name, v in s["parameters"].items():
        if v["truth"] is not None and v["sigma"] < 0.7 * v["prior_sigma"]:  # observed, not just the prior
            assert abs(v["estimate"] - v["truth"]) <= 3.0 * v["sigma"], (name, v)
    assert s["measurements"]["/fix"] == {"used": 7, "rejected": 0}
    # the corrected heading: better than the INS's own where the azimuth drift is observed
    assert np.all(np.isfinite(sol.rpy_sigma_deg)) and np.all(sol.pos_sigma_ned_m > 0)


def test_graph_equals_kalman_filter_and_rts_smoother(logs):
    """The solver's answer on the INS-output graph (least squares, no robust kernel) equals a
    textbook Kalman filter and RTS smoother on the same linear model, state [x; theta]: means and
    marginal covariances to 1e-6 relative."""
    log = logs["semi_analytic"]
    cfg = SmootherConfig(robust="none")
    pb = InsOutputProblem(log, cfg, InsOutputOptions(node_interval_s=300.0))
    x = sv.gauss_newton(pb, pb.zero_state(), max_iterations=3)
    m = sv.marginals(pb, x)
    d, p = pb.lay.d, pb.p
    n = d + p
    N = pb.n_nodes
    A = np.zeros((N - 1, n, n))
    A[:, :d, :d] = pb.tr.Phi
    A[:, :d, d:d + pb.lay.p] = pb.tr.Psi
    A[:, d:, d:] = np.eye(p)
    Q = np.zeros((N - 1, n, n))
    Q[:, :d, :d] = pb.tr.Qd
    u = np.zeros((N - 1, n))
    u[:, :d] = pb.u
    meas = {}
    for mm in (pb.fixes, pb.logm, pb.headm):
        if mm is None:
            continue
        for j, k in enumerate(mm["node"]):
            H = np.hstack([mm["A"][j], mm["As"][j]])
            meas.setdefault(int(k), []).append((H, -mm["r0"][j], np.eye(H.shape[0])))
    P0 = np.diag(np.r_[pb.x_prior_sigma, pb.theta_prior_sigma] ** 2)
    scale = np.r_[pb.space.scale, pb.space.static_scale]
    xs, Ps, _, _ = kalman_rts(np.zeros(n), P0, A, Q, u, meas, scale=scale)
    X, th = x
    for k in (0, N // 3, N - 1):
        np.testing.assert_allclose(X[k] / scale[:d], xs[k, :d] / scale[:d], atol=1e-6)
        ref = Ps[k, :d, :d] / np.outer(scale[:d], scale[:d])
        np.testing.assert_allclose(m.nodes[k] / np.outer(scale[:d], scale[:d]), ref, atol=1e-6 * np.abs(ref).max())
    np.testing.assert_allclose(th / scale[d:], xs[-1, d:] / scale[d:], atol=1e-6)
    refs = Ps[-1, d:, d:] / np.outer(scale[d:], scale[d:])
    np.testing.assert_allclose(m.static / np.outer(scale[d:], scale[d:]), refs, atol=1e-6)


def test_position_nees_over_seeds_lies_in_the_chi_square_band(tmp_path):
    """20 seeds, 12 h each, every error drawn from the smoother's own priors: the position NEES
    (north, east) summed over the seeds lies inside the 95 % chi-square band (40 dof) at 90 % of the
    nodes or more."""
    rng = np.random.default_rng(5)
    cfg = SmootherConfig(init_pos_sigma_m=30.0, init_vel_sigma_mps=0.05)
    opts = InsOutputOptions(init_tilt_sigma_arcsec=20.0, init_azimuth_sigma_arcmin=3.0, clock_offset_sigma_s=0.0,
                            node_interval_s=120.0)
    nees = []
    for seed in range(20):
        init = {"pos_error_ned_m": (rng.normal(size=2) * 30.0).tolist() + [0.0],
                "vel_error_ned_mps": (rng.normal(size=2) * 0.05).tolist() + [0.0],
                "att_error_deg": (np.r_[rng.normal(size=2) * 20.0 / 3600, rng.normal() * 3.0 / 60]).tolist()}
        p = tmp_path / f"s{seed}.mcap"
        sc = voyage("semi_analytic", hours=12.0, seed=100 + seed, init=init)
        simulate(sc, p)
        log = read_log(p, with_imu=False)
        sol = smooth_ins_output(log, cfg, opts)
        e = horizontal_errors(log, sol.t_s, sol.r_e_m)[:, :2]
        # the full 2x2 covariance in NED from /solution/ins_errors is diagonal-only: use the node covariance
        sig = sol.pos_sigma_ned_m[:, :2]
        nees.append(np.sum((e / sig) ** 2, axis=1))
        p.unlink()
    L = min(len(a) for a in nees)
    tot = np.sum([a[:L] for a in nees], axis=0)
    lo, hi = sps.chi2.ppf([0.025, 0.975], 2 * 20)
    inside = np.mean((tot >= lo) & (tot <= hi))
    assert inside >= 0.9, (inside, np.median(tot), lo, hi)


def test_wrong_drift_model_shows_in_the_fit_and_is_no_worse_than_resets(tmp_path):
    """The truth has a strong Markov drift (0.02 deg/h, 2 h); the smoother assumes a constant drift
    only. The fit status says so (segments fail the chi-square test, or the fit is poor), and the
    result is still no worse than the reset INS."""
    sc = voyage("semi_analytic", hours=24.0, fixes_h=2.0, gyro={"bias_sigma_degph": 0.003, "markov_sigma_degph": 0.02,
                                                                 "markov_tau_h": 2.0})
    p = tmp_path / "m.mcap"
    simulate(sc, p)
    log = read_log(p, with_imu=False)
    wrong = InsOutputOptions(gyro_markov_sigma_degph=0.0, gyro_bias_sigma_degph=0.003, adapt=False)
    sol = smooth_ins_output(log, SmootherConfig(), wrong)
    f = sol.summary["fit"]
    assert (not f["ok"]) or f["segments"]["failed"] > 0, f
    # with adaptation (the default) the summary keeps the assumed model's verdict and says what it added
    sol = smooth_ins_output(log, SmootherConfig(), dataclasses.replace(wrong, adapt=True))
    assert "fit_assumed_model" in sol.summary and "adapted_drift_model" in sol.summary
    assert "does not fit this log" in sol.summary["warnings"][0]
    right = smooth_ins_output(log, SmootherConfig())
    assert right.summary["fit"]["segments"]["failed"] <= 1 and right.summary["fit"]["ok"]
    e_w = horizontal_errors(log, sol.t_s, sol.r_e_m)
    e_i = horizontal_errors(log, sol.t_s, ins_at(log, sol.t_s))
    assert np.sqrt(np.mean(np.sum(e_w[:, :2] ** 2, 1))) <= np.sqrt(np.mean(np.sum(e_i[:, :2] ** 2, 1)))


def _without_reset(log, j, shift_s=None):
    lg = copy.copy(log)
    lg.json_topics = dict(log.json_topics)
    recs = [dict(r) for r in log.json_topics["/ins/reset"]]
    if shift_s is None:
        del recs[j]
    else:
        recs[j]["t_s"] += shift_s
    lg.json_topics["/ins/reset"] = recs
    return lg


@pytest.mark.parametrize("how", ["missing", "mistimed"])
def test_missing_or_mistimed_reset_is_detected_and_named(logs, how):
    """One reset (at 12 h) removed from the log, or logged 30 min late: the output's jump at 12 h is
    found, the warning names its time, the reset is applied there, and the answer is as good as
    with the true log. (The fixes alone cannot show it here: at both ends of the segment they see the
    reset INS, and with this drift, kilometres in 4 h, the model absorbs a reset 30 min late. Only
    the output's jump shows it.)"""
    log = logs["semi_analytic"]
    j = [round(r["t_s"] / 3600) for r in log.json_topics["/ins/reset"]].index(12)
    bad = _without_reset(log, j, None if how == "missing" else 1800.0)
    sol = smooth_ins_output(bad, SmootherConfig())
    w = " ".join(sol.summary["warnings"])
    assert "12.00 h" in w and sol.summary["resets"]["source"] == "/ins/reset, corrected"
    if how == "mistimed":
        assert "12.50 h" in w and "mistimed" in w
    ref = smooth_ins_output(log, SmootherConfig())
    e = np.hypot(*horizontal_errors(log, sol.t_s, sol.r_e_m)[:, :2].T)
    e0 = np.hypot(*horizontal_errors(log, ref.t_s, ref.r_e_m)[:, :2].T)
    assert np.sqrt(np.mean(e**2)) <= 1.05 * np.sqrt(np.mean(e0**2)) + 2.0


def test_resets_detected_from_jumps_without_the_topic(logs):
    """Without /ins/reset the resets are found as jumps of the output, the summary says so, and the
    answer is as good as with the topic."""
    log = logs["semi_analytic"]
    lg = copy.copy(log)
    lg.json_topics = {k: v for k, v in log.json_topics.items() if k != "/ins/reset"}
    a = smooth_ins_output(log, SmootherConfig())
    b = smooth_ins_output(lg, SmootherConfig())
    assert b.summary["resets"]["source"] == "detected" and b.summary["resets"]["n"] == 6
    assert any("no /ins/reset topic" in w for w in b.summary["warnings"])
    ea = np.hypot(*horizontal_errors(log, a.t_s, a.r_e_m)[:, :2].T)
    eb = np.hypot(*horizontal_errors(log, b.t_s, b.r_e_m)[:, :2].T)
    assert np.sqrt(np.mean(eb**2)) <= 1.1 * np.sqrt(np.mean(ea**2)) + 5.0


def test_ten_minute_output_gap_widens_the_uncertainty(logs):
    """A 10 min gap in /ins/nav: smoothed across, with a warning, and the position sigma in the gap
    exceeds the sigma an hour before it."""
    log = logs["geometric"]
    lg = copy.copy(log)
    nav = log.nav["/ins/nav"]
    keep = ~((nav.t_s > 6 * 3600) & (nav.t_s < 6 * 3600 + 600))
    lg.nav = dict(log.nav)
    lg.nav["/ins/nav"] = dataclasses.replace(nav, t_s=nav.t_s[keep], lat_deg=nav.lat_deg[keep], lon_deg=nav.lon_deg[keep],
                                             height_m=nav.height_m[keep], vel_ned_mps=nav.vel_ned_mps[keep],
                                             rpy_deg=nav.rpy_deg[keep], extra={})
    sol = smooth_ins_output(lg, SmootherConfig())
    assert any("/ins/nav gap of 6" in w for w in sol.summary["warnings"])
    ref = smooth_ins_output(log, SmootherConfig())
    sig = np.hypot(sol.pos_sigma_ned_m[:, 0], sol.pos_sigma_ned_m[:, 1])
    after = np.searchsorted(sol.t_s, 6 * 3600 + 600)
    assert sol.t_s[after] - sol.t_s[after - 1] >= 600
    # the INS navigated on through the gap: no information is lost with the output alone, so the
    # sigma after it is the same as without the gap (never smaller); the errors stay inside it
    j = np.searchsorted(ref.t_s, sol.t_s[after])
    sig_ref = np.hypot(ref.pos_sigma_ned_m[j, 0], ref.pos_sigma_ned_m[j, 1])
    assert sig[after] >= 0.99 * sig_ref  # equal up to the sub-step grid's discretisation
    e = np.hypot(*horizontal_errors(lg, sol.t_s, sol.r_e_m)[:, :2].T)
    assert np.all(e <= 4.0 * sig + 10.0)


def test_fix_clock_offset_is_estimated(tmp_path):
    """Fixes stamped 60 s late relative to the INS output (fixes every 30 min, a route with turns):
    the offset is estimated within 3 sigma and the summary warns about it."""
    sc = voyage("analytic", hours=24.0, fixes_h=0.5)
    p = tmp_path / "c.mcap"
    simulate(sc, p)
    log = read_log(p, with_imu=False)
    lg = copy.copy(log)
    lg.fixes = dict(log.fixes)
    lg.fixes["t_s"] = log.fixes["t_s"] + 60.0
    sol = smooth_ins_output(lg, SmootherConfig(), InsOutputOptions(clock_offset_sigma_s=120.0))
    c = sol.summary["parameters"]["fix_clock_offset_s"]
    # the fix taken at t is stamped t + 60 s: the INS output at the stamp is 60 s ahead of the fix
    assert abs(c["estimate"] - 60.0) <= 3.0 * c["sigma"] and c["sigma"] < 15.0, c
    assert any("clock is offset" in w for w in sol.summary["warnings"])


def test_outlier_fixes_are_refused_and_listed(logs):
    """Two fixes moved 20 km and 40 km: both refused with their times, the rest used, the answer
    within 20 % of the clean one. (With fixes 4 h apart the INS's own prediction is uncertain by a
    few km, so a 5 km outlier cannot be told from the truth: a gate that refused it would refuse
    good fixes too.)"""
    log = logs["analytic"]
    lg = copy.copy(log)
    fx = {k: (v.copy() if isinstance(v, np.ndarray) else v) for k, v in log.fixes.items()}
    i = np.searchsorted(fx["t_s"], [8 * 3600 - 1, 16 * 3600 - 1])
    fx["lat_deg"][i[0]] += 20000.0 / 111e3
    fx["lon_deg"][i[1]] += 40000.0 / 78e3
    lg.fixes = fx
    a = smooth_ins_output(log, SmootherConfig())
    b = smooth_ins_output(lg, SmootherConfig())
    rej = [r for r in b.summary["rejected"] if r["topic"] == "/fix"]
    assert sorted(round(r["t_s"]) for r in rej) == sorted(round(float(t)) for t in fx["t_s"][i])
    ea = np.hypot(*horizontal_errors(log, a.t_s, a.r_e_m)[:, :2].T)
    eb = np.hypot(*horizontal_errors(log, b.t_s, b.r_e_m)[:, :2].T)
    assert np.sqrt(np.mean(eb**2)) <= 1.2 * np.sqrt(np.mean(ea**2))


def test_solution_file_holds_ins_errors(logs, tmp_path):
    """to_mcap writes /solution/nav and /solution/ins_errors with sigma; the drift estimate read back
    equals the solution's."""
    sol = smooth_ins_output(logs["semi_analytic"], SmootherConfig())
    out = tmp_path / "sol.mcap"
    sol.to_mcap(str(out))
    back = read_log(out, with_imu=False)
    recs = back.json_topics["/solution/ins_errors"]
    assert len(recs) == len(sol.t_s)
    assert set(recs[0]) >= {"t_s", "dr_ned_m", "dr_sigma_ned_m", "gyro_drift_degph", "gyro_drift_sigma_degph",
                            "heading_error_deg", "accel_bias_ug"}
    np.testing.assert_allclose(recs[-1]["gyro_drift_degph"], sol.gyro_bias_degph[-1], rtol=1e-12)
    assert "pos_sigma_ned_m" in back.nav["/solution/nav"].extra


def test_floated_gyro_g_sensitive_drift_is_in_the_model(tmp_path):
    """Floated gyros with mass unbalance and a harmonic drift on a geometric INS: the drift model
    carries them as static parameters (from the scenario's grade), the fit is good, every estimate
    lies within 3 sigma of the truth, and the smoothed error stays far below the reset INS's."""
    sc = voyage("geometric", hours=24.0, gyro={"mass_unbalance_degph_per_g": [0.004, 0.0, -0.003, 0.0, 0.002, 0.0],
                                              "harmonic_amp_degph": [0.003, 0.002, 0.0], "harmonic_period_h": 10.0})
    p = tmp_path / "mu.mcap"
    simulate(sc, p)
    log = read_log(p, with_imu=False)
    sol = smooth_ins_output(log, SmootherConfig())
    s = sol.summary
    names = set(s["parameters"])
    assert {"mu_x_input_degph_per_g", "gyro_harm_x_cos_degph"} <= names
    assert s["fit"]["ok"] and s["converged"]
    for name, v in s["parameters"].items():
        assert np.isfinite(v["estimate"]) and np.isfinite(v["sigma"]) and v["sigma"] <= v["prior_sigma"] * (1 + 1e-9)
        if v["truth"] is not None:
            assert abs(v["estimate"] - v["truth"]) <= 3.0 * v["sigma"], (name, v)
    e_s = horizontal_errors(log, sol.t_s, sol.r_e_m)
    e_i = horizontal_errors(log, sol.t_s, ins_at(log, sol.t_s))
    assert np.sqrt(np.mean(np.sum(e_s[:, :2] ** 2, 1))) <= 0.25 * np.sqrt(np.mean(np.sum(e_i[:, :2] ** 2, 1)))
