"""The voyage smoother end to end: simulate -> smooth -> compare with the truth.

Runs are short (6 h) and at 20 Hz so the suite stays fast; the full-size 24 h, 100 Hz figures
are in benchmarks/bench_smoother.py.
"""
from __future__ import annotations

import copy
import json

import numpy as np
import pytest

from helpers import node_errors, scenario

from ins_fg import frames
from ins_fg.cli import main
from ins_fg.errors import LogError
from ins_fg.evaluate import evaluate_log
from ins_fg.io.mcap_log import read_log
from ins_fg.simulate import simulate
from ins_fg.smoother import SmootherConfig, smooth

SEA = {"roll_amp_deg": 5.0, "pitch_amp_deg": 2.0, "yaw_amp_deg": 1.0, "heave_amp_m": 1.0}
ROUTE = [[45.0, -30.0], [45.5, -22.0]]


def _sim(tmp_path_factory, name, **sections):
    path = tmp_path_factory.mktemp("sm") / f"{name}.mcap"
    res = simulate(scenario(**sections), path)
    return path, res


@pytest.fixture(scope="module")
def nav6(tmp_path_factory):
    """Nav-grade RLG, 6 h at 15 kn with sea state, hourly 10 m fixes, EM log and gyrocompass;
    the INS resets its position at each fix (the baseline the smoother must beat)."""
    path, res = _sim(tmp_path_factory, "nav6", voyage={"duration_h": 6.0, "route": ROUTE, "speed_kn": 15.0},
                     sea=SEA, ins={"rate_hz": 20.0}, gyro={"preset": "nav_rlg"}, accel={"preset": "nav_rlg"},
                     fixes={"interval_h": 1.0, "sigma_m": 10.0}, log={"enabled": True}, heading={"enabled": True},
                     reset={"at_fixes": True})
    log = read_log(path)
    return path, log, smooth(log)


def _errors(sol, log):
    return node_errors(sol, log)


def _ins_rms(log):
    ins, tr = log.nav["/ins/nav"], log.nav["/truth/nav"]
    a = frames.ecef_from_lla(np.radians(ins.lat_deg), np.radians(ins.lon_deg), ins.height_m)
    b = frames.ecef_from_lla(np.radians(tr.lat_deg), np.radians(tr.lon_deg), tr.height_m)
    return float(np.sqrt(np.mean(frames.horizontal_error_m(a, b)[0] ** 2)))


def test_perfect_sensors_recover_the_truth(tmp_path_factory):
    """Perfect IMU, exact (1 cm, altitude 1 mm) hourly fixes, 20 kn with sea-state motion: under 1 m
    everywhere. (With no heading aid the heading between hourly fixes is weakly determined, sigma
    about 7 m east at mid-interval from the model's noise floors, and a 1.5 cm altitude noise
    alone moves the track by about 1 m there: noiseless recovery needs noiseless altitudes.)"""
    path, _ = _sim(tmp_path_factory, "perfect", voyage={"duration_h": 6.0, "route": [[45.0, -30.0], [46.0, -20.0]],
                                                         "speed_kn": 20.0},
                   sea=SEA, ins={"rate_hz": 20.0}, fixes={"interval_h": 1.0, "sigma_m": 0.01, "vertical_sigma_m": 0.001})
    log = read_log(path)
    sol = smooth(log)
    e, _, _ = _errors(sol, log)
    assert np.hypot(e[:, 0], e[:, 1]).max() < 1.0
    assert {k: sol.summary["measurements"]["/fix"][k] for k in ("used", "rejected")} == {"used": 7, "rejected": 0}


def test_smoothing_beats_resets_and_recovers_the_gyro_biases(nav6):
    _, log, sol = nav6
    e, _, _ = _errors(sol, log)
    rms = float(np.sqrt(np.mean(e[:, 0] ** 2 + e[:, 1] ** 2)))
    assert rms <= 0.3 * _ins_rms(log)
    for ax in "xyz":
        p = sol.summary["parameters"][f"gyro_bias_{ax}_degph"]
        assert abs(p["estimate"] - p["truth"]) <= 3 * p["sigma"]
        assert p["sigma"] < p["prior_sigma"]  # the fixes taught it something
    for ax in "xyz":
        p = sol.summary["parameters"][f"accel_bias_{ax}_ug"]
        assert abs(p["estimate"] - p["truth"]) <= 3 * p["sigma"]


def test_sigmas_are_honest(nav6):
    """90 % of horizontal node errors inside 3 sigma and RMS(error / sigma) in [0.5, 1.6]."""
    _, log, sol = nav6
    e, i2, _ = _errors(sol, log)
    z = e[:, :2] / sol.pos_sigma_ned_m[i2, :2]
    assert np.mean(np.abs(z) < 3.0) >= 0.9
    assert 0.5 <= np.sqrt(np.mean(z**2)) <= 1.6


def test_outliers_and_bad_sigmas_are_rejected_and_listed(nav6):
    _, log, _ = nav6
    bad = copy.deepcopy(log)
    fx = bad.fixes
    fx["lat_deg"][3] += 50e3 / 111e3            # a fix 50 km north
    fx["cov_enu_m2"][4] = np.diag([-1.0, -1.0, 1.0])  # negative variance
    sol = smooth(bad)
    rej = {(r["t_s"], r["reason"].split()[0]) for r in sol.summary["rejected"] if r["topic"] == "/fix"}
    t = fx["t_s"]
    assert (t[3], "residual") in rej and (t[4], "zero") in rej
    assert sol.summary["measurements"]["/fix"]["rejected"] == 2
    # the outlier does no harm: the solution is the one without those two fixes at all
    ref = copy.deepcopy(log)
    keep = np.ones(len(ref.fixes["t_s"]), bool)
    keep[[3, 4]] = False
    ref.fixes = {k: v[keep] for k, v in ref.fixes.items()}
    e0, _, _ = _errors(smooth(ref), ref)
    e1, _, _ = _errors(sol, bad)
    rms0, rms1 = (float(np.sqrt(np.mean(x[:, 0] ** 2 + x[:, 1] ** 2))) for x in (e0, e1))
    assert abs(rms1 - rms0) < 0.05 * rms0


def test_bad_imu_samples_are_named(nav6):
    """A non-finite sample is dropped by the log check (a gap) and listed with its time; two
    different samples for one time and time going backwards are refused, naming the sample."""
    _, log, _ = nav6
    bad = copy.deepcopy(log)
    bad.imu_dv_mps[1234, 1] = np.nan
    s = smooth(bad).summary
    (r,) = [r for r in s["rejected"] if r["topic"] == "/imu"]
    assert (r["index"], r["n"], r["t_s"]) == (1234, 1, pytest.approx(bad.imu_t_ns[1234] / 1e9))
    assert s["measurements"]["/imu"]["rejected"] == 1 and s["measurements"]["/imu"]["gaps"] == 1
    bad = copy.deepcopy(log)
    bad.imu_t_ns[500] = bad.imu_t_ns[499]
    with pytest.raises(LogError, match="sample 500 .* has the time of sample 499 but other increments"):
        smooth(bad)
    bad = copy.deepcopy(log)
    bad.imu_t_ns[600] = bad.imu_t_ns[598] - 1
    with pytest.raises(LogError, match="sample 600 .* goes back in time from sample 599"):
        smooth(bad)


def test_an_imu_gap_is_reported_and_inflated(nav6):
    _, log, clean = nav6
    gap = copy.deepcopy(log)
    keep = np.ones(len(gap.imu_t_ns), bool)
    keep[20000:20040] = False  # 2 s lost at 20 Hz
    gap.imu_t_ns, gap.imu_dtheta_rad, gap.imu_dv_mps = gap.imu_t_ns[keep], gap.imu_dtheta_rad[keep], gap.imu_dv_mps[keep]
    sol = smooth(gap)
    assert len(sol.summary["imu_gaps"]) == 1
    assert sol.summary["imu_gaps"][0]["duration_s"] == pytest.approx(2.0, abs=0.06)
    assert any("gap" in w for w in sol.summary["warnings"])
    e, _, _ = _errors(sol, gap)
    e0, _, _ = _errors(clean, log)
    assert np.sqrt(np.mean(e[:, 0] ** 2 + e[:, 1] ** 2)) < 2.0 * np.sqrt(np.mean(e0[:, 0] ** 2 + e0[:, 1] ** 2))


def test_no_fixes_gives_a_free_inertial_solution_with_a_warning(nav6):
    _, log, _ = nav6
    nofix = copy.deepcopy(log)
    nofix.fixes = None
    sol = smooth(nofix, SmootherConfig(use_log=False, use_heading=False))
    assert any("no fixes" in w for w in sol.summary["warnings"])
    assert {k: sol.summary["measurements"]["/fix"][k] for k in ("used", "rejected")} == {"used": 0, "rejected": 0}
    assert np.all(np.isfinite(sol.r_e_m)) and np.all(np.isfinite(sol.pos_sigma_ned_m))


def test_fixed_lag_is_close_to_batch_with_a_bounded_window(nav6):
    _, log, batch = nav6
    sol = smooth(log, SmootherConfig(method="fixed-lag", window_s=7200.0, lag_s=3600.0))
    assert sol.summary["fixed_lag"]["windows"] >= 4
    assert sol.summary["fixed_lag"]["max_window_nodes"] <= 7200 / 10 + 10
    e, i2, _ = _errors(sol, log)
    eb, _, _ = _errors(batch, log)
    rms, rms_b = (float(np.sqrt(np.mean(x[:, 0] ** 2 + x[:, 1] ** 2))) for x in (e, eb))
    assert rms <= 0.5 * _ins_rms(log)
    assert rms >= 0.9 * rms_b  # it cannot beat the batch smoother by much: it sees less
    z = e[:, :2] / sol.pos_sigma_ned_m[i2, :2]
    assert np.mean(np.abs(z) < 3.0) >= 0.9


def test_gyrocompassing_at_the_dock(tmp_path_factory):
    """Stationary at 45 N with no heading aid and a 0.5 deg initial heading error: the smoother
    finds north from Earth rate. With east gyro bias eps_E the heading error is eps_E/(Omega cos
    lat), 0.02 deg for 0.003 deg/h; we require 0.1 deg and consistency with its sigma."""
    path, _ = _sim(tmp_path_factory, "dock", voyage={"duration_h": 2.0, "route": [[45.0, 10.0]], "heading_deg": 30.0},
                   ins={"rate_hz": 20.0}, gyro={"preset": "nav_rlg"}, accel={"preset": "nav_rlg"},
                   init={"att_error_deg": [0.02, -0.02, 0.5]}, fixes={"interval_h": 1.0, "sigma_m": 5.0})
    log = read_log(path)
    for init in ("log", "gyrocompass"):
        sol = smooth(log, SmootherConfig(dock_s=7200.0, init=init, init_heading_sigma_deg=2.0))
        _, i2, dpsi = _errors(sol, log)
        assert np.abs(dpsi).max() < 0.1, init
        assert np.all(np.abs(dpsi) < 3 * sol.rpy_sigma_deg[i2, 2] + 1e-3), init


def test_cli_smooth_writes_solution_and_summary(nav6, tmp_path, capsys):
    path, _, _ = nav6
    out, summ = tmp_path / "sol.mcap", tmp_path / "summary.json"
    assert main(["smooth", str(path), "-o", str(out), "--summary", str(summ), "--node-interval", "20s",
                 "--fixes-every", "2h"]) == 0
    s = json.loads(summ.read_text())
    for key in ("nodes", "iterations", "final_cost", "runtime_s", "peak_rss_mb", "time_split_s", "measurements",
                "rejected", "parameters"):
        assert key in s
    assert s["measurements"]["/fix"]["used"] == 4 and s["measurements"]["/fix"]["thinned"] == 3
    assert set(s["parameters"]["gyro_bias_x_degph"]) >= {"estimate", "sigma", "prior_sigma", "truth"}
    sol = read_log(out)
    assert {"/solution/nav"} <= set(sol.nav) and "/solution/imu_errors" in sol.json_topics
    assert len(sol.nav["/solution/nav"].extra["pos_sigma_ned_m"][0]) == 3
    rep = evaluate_log(path, out)
    assert set(rep["topics"]) == {"/ins/nav", "/solution/nav"}
    assert rep["topics"]["/solution/nav"]["rms_m"] < rep["topics"]["/ins/nav"]["rms_m"]
    capsys.readouterr()
    assert main(["evaluate", str(path), str(out)]) == 0
    assert "/solution/nav" in capsys.readouterr().out


def test_cli_smooth_bad_input_exits_2_and_writes_nothing(tmp_path, capsys):
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"not an mcap at all")
    out = tmp_path / "sol.mcap"
    assert main(["smooth", str(junk), "-o", str(out)]) == 2
    assert "error" in capsys.readouterr().err and not out.exists()
    assert main(["smooth", str(tmp_path / "missing.mcap"), "-o", str(out)]) == 2
    assert not out.exists()


def test_truncated_log_is_smoothed_up_to_the_cut_with_a_warning(nav6, tmp_path):
    path, _, _ = nav6
    data = path.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) // 2])
    log = read_log(cut)
    assert log.warnings and "truncated" in log.warnings[0]
    sol = smooth(log)
    assert any("truncated" in w for w in sol.summary["warnings"])
    assert sol.t_s[-1] < 6 * 3600 - 600


def test_platform_ins_logs_take_the_ins_output_path(tmp_path_factory):
    """A platform INS's log is smoothed on the INS-output path; asked onto the raw-IMU path, it is
    refused with the path it needs."""
    from ins_fg.smoothing.dispatch import ProblemChoiceError

    path, _ = _sim(tmp_path_factory, "semi", voyage={"duration_h": 0.05, "route": [[45.0, 10.0]]},
                   ins={"type": "semi_analytic", "rate_hz": 10.0}, fixes={"interval_h": 0.01})
    assert smooth(read_log(path)).summary["problem"] == "ins_output"
    with pytest.raises(ProblemChoiceError, match="semi_analytic INS's.*INS-output path"):
        smooth(read_log(path), SmootherConfig(problem="raw_imu"))


def test_an_empty_log_is_a_clear_error(tmp_path, capsys):
    from ins_fg.io.mcap_log import LogWriter

    empty = tmp_path / "empty.mcap"
    with LogWriter(empty, 0):
        pass
    out = tmp_path / "sol.mcap"
    assert main(["smooth", str(empty), "-o", str(out)]) == 2
    assert "nothing to smooth" in capsys.readouterr().err and not out.exists()
