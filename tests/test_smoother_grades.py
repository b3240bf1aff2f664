"""The smoother outside the nav-grade regime: a tactical-grade IMU aided every 10 s, a grade that
does not fit the data, fix altitudes far from sea level, outliers without a robust kernel, and the
bookkeeping the review found wrong (final_error, read_s, aiding samples between nodes).

Tolerances: with 5 m fixes every 10 s and a tactical IMU the smoothed horizontal error is set by
the fixes themselves, so the RMS must not exceed the fix sigma, and the normalised errors must
have an RMS between 0.6 and 1.5 per axis (the issue's band; for ~300 nodes the RMS of a unit
normal has a sd of about 4 %, so the band holds a consistent estimator with a wide margin).
"""
from __future__ import annotations

import copy

import numpy as np
import pytest
from helpers import node_errors, scenario

from ins_fg.cli import main
from ins_fg.io.mcap_log import read_log
from ins_fg.simulate import simulate
from ins_fg.smoother import SmootherConfig, SmootherError, smooth

SEA = {"roll_amp_deg": 5.0, "pitch_amp_deg": 2.0, "yaw_amp_deg": 1.0, "heave_amp_m": 1.0}
TURNS = [[34.0, -120.0], [34.1, -119.9], [34.1, -119.75], [34.0, -119.65]]


@pytest.fixture(scope="module")
def tactical(tmp_path_factory):
    """1 h at 25 kn with three turns, tactical IMU at 20 Hz, 5 m fixes every 10 s, no aids."""
    path = tmp_path_factory.mktemp("tac") / "tac.mcap"
    simulate(scenario(voyage={"duration_h": 1.0, "route": TURNS, "speed_kn": 25.0}, sea=SEA, ins={"rate_hz": 20.0},
                      gyro={"preset": "tactical"}, accel={"preset": "tactical"},
                      fixes={"interval_h": 10.0 / 3600.0, "sigma_m": 5.0}), path)
    log = read_log(path)
    return path, log, smooth(log)


def _errors(sol, log):
    e, i2, _ = node_errors(sol, log)
    return e, i2


def test_tactical_grade_with_fixes_every_10_s(tactical):
    _, log, sol = tactical
    s = sol.summary
    assert s["converged"] and s["fit"]["ok"], s["warnings"]
    n_fix = len(log.fixes["t_s"])
    assert s["measurements"]["/fix"]["rejected"] == 0 and s["measurements"]["/fix"]["used"] >= n_fix - 1
    e, i2 = _errors(sol, log)
    assert np.sqrt(np.mean(e[:, 0] ** 2 + e[:, 1] ** 2)) <= 5.0
    z = e[:, :2] / sol.pos_sigma_ned_m[i2, :2]
    rz = np.sqrt(np.mean(z**2, axis=0))
    assert np.all((rz > 0.6) & (rz < 1.5)), rz


def test_a_grade_that_does_not_fit_is_flagged(tactical):
    _, log, _ = tactical
    sol = smooth(log, SmootherConfig(imu_grade="nav_rlg"))
    assert sol.summary["fit"]["ok"] is False
    assert any("does not fit" in w for w in sol.summary["warnings"])


def test_an_unknown_grade_is_refused_with_the_list(tactical, capsys, tmp_path):
    _, log, _ = tactical
    with pytest.raises(SmootherError, match="nav_rlg.*tactical"):
        smooth(log, SmootherConfig(imu_grade="strategic_esg"))
    path = tactical[0]
    assert main(["smooth", str(path), "-o", str(tmp_path / "x.mcap"), "--imu-grade", "nope"]) == 2
    assert "grades are" in capsys.readouterr().err
    assert not (tmp_path / "x.mcap").exists()


def test_fix_altitudes_far_from_sea_level_keep_their_horizontal_information(tactical):
    """The fixes' altitudes 380 m above the sea-level reference (a real recording's case): every
    fix still gives its horizontal position, and the horizontal result is unchanged."""
    _, log, sol = tactical
    high = copy.deepcopy(log)
    high.fixes["height_m"] = high.fixes["height_m"] + 380.0
    sh = smooth(high)
    m = sh.summary["measurements"]["/fix"]
    assert m["rejected"] == 0
    e0, _ = _errors(sol, log)
    e1, _ = _errors(sh, high)
    h0 = np.sqrt(np.mean(e0[:, 0] ** 2 + e0[:, 1] ** 2))
    h1 = np.sqrt(np.mean(e1[:, 0] ** 2 + e1[:, 1] ** 2))
    assert h1 < 1.2 * h0 + 0.5


def test_without_a_kernel_a_refused_fix_is_reported_not_used(tactical):
    _, log, _ = tactical
    bad = copy.deepcopy(log)
    i = len(bad.fixes["t_s"]) // 2
    bad.fixes["lat_deg"] = bad.fixes["lat_deg"].copy()
    bad.fixes["lat_deg"][i] += 0.5  # 55 km: out of reach of its neighbours 10 s away, refused by the log check
    s = smooth(bad, SmootherConfig(robust="none")).summary
    assert s["log_checks"]["fix_gross"] == 1 and s["measurements"]["/fix"]["rejected"] == 1
    (r,) = [r for r in s["rejected"] if r["topic"] == "/fix"]
    assert r["check"] == "log" and r["t_s"] == pytest.approx(bad.fixes["t_s"][i])
    # 1.33 km: within the log check's reach (50 m/s x 10 s + 1 km + 5 sigmas), for the smoother's test
    bad.fixes["lat_deg"][i] = log.fixes["lat_deg"][i] + 0.012
    sol = smooth(bad, SmootherConfig(robust="none"))
    assert sol.summary["log_checks"]["fix_gross"] == 0
    m = sol.summary["measurements"]["/fix"]
    assert m["rejected"] == 1 and m["used"] == len(bad.fixes["t_s"]) - 1
    rej = [r for r in sol.summary["rejected"] if r["topic"] == "/fix"]
    assert len(rej) == 1 and "forward-filter test" in rej[0]["reason"]
    assert rej[0]["t_s"] == pytest.approx(bad.fixes["t_s"][i])
    # an absolute bound on top of the test refuses the same fix and no other
    sg = smooth(bad, SmootherConfig(robust="none", coarse_gate_m=1000.0))
    assert sg.summary["measurements"]["/fix"]["rejected"] == 1
    # the final error is the unweighted graph error, half the fit's chi-square
    assert sol.summary["final_error"] == pytest.approx(0.5 * sol.summary["fit"]["cost"])


def test_every_aiding_sample_is_used(tmp_path):
    """1 Hz log and heading with 10 s nodes: all samples are used, not one in ten."""
    path = tmp_path / "aids.mcap"
    simulate(scenario(voyage={"duration_h": 0.5, "route": TURNS[:2], "speed_kn": 15.0}, sea=SEA, ins={"rate_hz": 20.0},
                      gyro={"preset": "nav_rlg"}, accel={"preset": "nav_rlg"}, log={"enabled": True},
                      heading={"enabled": True}, fixes={"interval_h": 0.25, "sigma_m": 5.0}), path)
    log = read_log(path)
    sol = smooth(log)
    m = sol.summary["measurements"]
    n_head = len(log.json_topics["/heading"])
    assert m["/heading"]["used"] + m["/heading"]["rejected"] >= n_head - 2
    assert m["/log"]["used"] + m["/log"]["rejected"] >= len(log.json_topics["/log"]) - 2
    assert sol.summary["fit"]["by_topic"]["/heading"]["chi2_per_n"] < 2.0
    old = smooth(log, SmootherConfig(aids_at_nodes_only=True))
    assert old.summary["measurements"]["/heading"]["used"] < n_head / 5
    # and the fixed-lag summary reports its reading time
    fl = smooth(str(path), SmootherConfig(method="fixed-lag", window_s=900.0, lag_s=300.0))
    assert fl.summary["time_split_s"]["read_s"] > 0.0


@pytest.mark.parametrize("mode", ["single_axis", "dual_axis"])
def test_a_rotating_imu_is_smoothed_through_its_table_angles(tmp_path, mode):
    """A rotation-modulated strapdown log (table encoders on /imu/table): the smoother takes it,
    estimates the biases in sensor axes, and the hull attitude comes out right."""
    path = tmp_path / f"rot_{mode}.mcap"
    simulate(scenario(voyage={"duration_h": 1.0, "route": TURNS[:3], "speed_kn": 15.0}, sea=SEA,
                      ins={"rate_hz": 20.0, "rotation": mode, "rotation_period_s": 600.0},
                      gyro={"preset": "nav_rlg"}, accel={"preset": "nav_rlg"}, heading={"enabled": True},
                      log={"enabled": True}, fixes={"interval_h": 0.25, "sigma_m": 5.0}), path)
    log = read_log(path)
    assert log.json_topics.get("/imu/table")
    sol = smooth(log)
    s = sol.summary
    assert s["converged"] and s["fit"]["ok"], s["warnings"]
    assert any("rotating IMU" in w for w in s["warnings"])
    e, j2, dpsi = node_errors(sol, log)
    assert np.sqrt(np.mean(e[:, 0] ** 2 + e[:, 1] ** 2)) < 10.0
    assert np.abs(dpsi).max() < 0.05
    # the heading error of one voyage is one slowly varying draw (it follows the z-gyro bias
    # estimate: the same run without rotation shows the same 0.006 deg at the start, 2.8 sigma),
    # so it is bounded as one normal draw: within 4 sigma (P = 6e-5 of exceeding)
    assert np.all(np.abs(dpsi) < 4.0 * sol.rpy_sigma_deg[j2, 2])


def test_a_rotating_imu_without_table_angles_is_refused(tmp_path):
    path = tmp_path / "rot.mcap"
    simulate(scenario(voyage={"duration_h": 0.1, "route": TURNS[:2], "speed_kn": 15.0}, ins={"rate_hz": 20.0,
                      "rotation": "single_axis"}, fixes={"interval_h": 0.05, "sigma_m": 5.0}), path)
    log = read_log(path)
    del log.json_topics["/imu/table"]
    with pytest.raises(SmootherError, match="/imu/table"):
        smooth(log)


def test_z_gyro_scale_factor_from_repeated_turns(tmp_path):
    """3 h of 90 deg turns (a zig-zag) with a 100 ppm z-gyro scale factor, log, gyrocompass and
    fixes every 30 min: the z scale factor lands within 3 sigma of the truth, with sigma under half
    its prior (each turn leaves 100 ppm x 90 deg = 0.009 deg of heading for the compass to see)."""
    route = [[34.0, -120.0]]
    for i in range(12):
        la, lo = route[-1]
        route.append([la, lo + 0.1] if i % 2 == 0 else [la + 0.08, lo])
    path = tmp_path / "zigzag.mcap"
    simulate(scenario(voyage={"duration_h": 3.0, "route": route, "speed_kn": 15.0},
                      sea={"roll_amp_deg": 3.0, "pitch_amp_deg": 1.0, "yaw_amp_deg": 0.5, "heave_amp_m": 0.5},
                      ins={"rate_hz": 20.0}, gyro={"preset": "nav_rlg", "scale_factor_ppm": [20.0, -20.0, 100.0]},
                      accel={"preset": "nav_rlg"}, log={"enabled": True}, heading={"enabled": True},
                      fixes={"interval_h": 0.5, "sigma_m": 5.0}), path)
    sol = smooth(read_log(path))
    v = sol.summary["parameters"]["gyro_scale_factor_z_ppm"]
    assert v["truth"] == pytest.approx(100.0)
    assert abs(v["estimate"] - v["truth"]) < 3.0 * v["sigma"]
    assert v["sigma"] < 0.5 * v["prior_sigma"]


def test_a_moving_start_without_ins_output_uses_the_fixes_track(tactical):
    """A log with no /ins/nav that starts under way (a foreign log): the start comes from the
    first fixes' track and the IMU, not from a gyrocompass alignment (which needs the ship at rest)."""
    _, log, sol = tactical
    bare = copy.deepcopy(log)
    del bare.nav["/ins/nav"]
    sb = smooth(bare)
    assert "fixes' track" in sb.summary["initial_state_from"]
    assert sb.summary["converged"] and sb.summary["fit"]["ok"]
    e0, _ = _errors(sol, log)
    e1, _ = _errors(sb, bare)
    assert np.sqrt(np.mean(e1[:, 0] ** 2 + e1[:, 1] ** 2)) < 1.2 * np.sqrt(np.mean(e0[:, 0] ** 2 + e0[:, 1] ** 2)) + 0.5


def test_the_gtsam_graph_is_the_blocks(tmp_path):
    """The JacobianFactors handed to GTSAM hold exactly the whitened rows of the blocks, the last
    node's measurements included (they once shared rows with the second-last node's): the graph's
    error change over a random step equals the blocks' linearised cost change."""
    import gtsam

    from ins_fg.smoothing import raw_imu, solver

    path = tmp_path / "aids.mcap"
    simulate(scenario(voyage={"duration_h": 0.3, "route": TURNS[:2], "speed_kn": 15.0}, sea=SEA, ins={"rate_hz": 20.0},
                      gyro={"preset": "nav_rlg"}, accel={"preset": "nav_rlg"}, log={"enabled": True},
                      heading={"enabled": True}, fixes={"interval_h": 10.0 / 3600.0, "sigma_m": 5.0}), path)
    log = read_log(path)
    cfg, _ = raw_imu.fill_imu_defaults(SmootherConfig(), log)
    p = raw_imu.prepare(log, cfg)
    prob = raw_imu.RawImuProblem(p)
    L = prob.L
    x, fa, _ = raw_imu.start_state(p, cfg, L)
    prob.fix_active = fa
    B = prob.blocks(x, 0, prob.n_nodes, None)
    g = solver.graph(B, prob.space, 0, prob.n_nodes)
    rng = np.random.default_rng(1)
    N = len(p.node_t)
    ds = rng.standard_normal((N, L.D))  # scaled step
    vv = gtsam.VectorValues()
    for k in range(N):
        vv.insert(k, ds[k])
    d = ds * L.scale[None, :]
    zero = gtsam.VectorValues()
    for k in range(N):
        zero.insert(k, np.zeros(L.D))

    def lin_cost(dd):
        c = 0.0
        for kind, keys, As, b in B:
            r = b + sum(np.einsum("nrd,nd->nr", A, dd[keys[:, c_]]) for c_, A in enumerate(As))
            c += 0.5 * float(np.sum(r**2))
        return c
    assert g.error(vv) - g.error(zero) == pytest.approx(lin_cost(d) - lin_cost(0 * d), rel=1e-8)


def test_a_depth_gauge_log_is_smoothed(tmp_path):
    """A submarine's depth gauge instead of sea level: the height follows the gauge, relative to
    the sea-surface state."""
    path = tmp_path / "depth.mcap"
    simulate(scenario(voyage={"duration_h": 0.3, "route": TURNS[:2], "speed_kn": 10.0}, ins={"rate_hz": 20.0},
                      gyro={"preset": "nav_rlg"}, accel={"preset": "nav_rlg"}, height={"source": "depth_gauge"},
                      fixes={"interval_h": 0.1, "sigma_m": 5.0}), path)
    log = read_log(path)
    sol = smooth(log)
    assert sol.summary["measurements"]["/depth"]["used"] > 0
    assert sol.summary["converged"] and sol.summary["fit"]["ok"]
    e, i2, _ = node_errors(sol, log)
    # the gauge fixes the height's changes; its level (the sea surface above the ellipsoid) comes
    # from the fixes' altitudes, so the vertical error is one offset, inside its sigma
    assert np.std(e[:, 2]) < 0.5
    assert np.all(np.abs(e[:, 2]) < 3.0 * sol.pos_sigma_ned_m[i2, 2])
