"""The fixed-lag smoother of an INS-output log (issue 13): ``method = "fixed-lag"`` really runs
windows, read from the file as it goes. The last window's nodes and the static drift parameters
equal the batch's (the problem is linear: only the data after a window's end is missing from its
earlier nodes); each window reads only its span; memory stays flat across windows; a stopped run
resumes from its checkpoint; the summary carries the windows' summed fit and each window's own."""
import dataclasses
import json
import subprocess
import sys

import numpy as np
import pytest
from helpers import scenario

from ins_fg import smooth
from ins_fg.io import mcap_log
from ins_fg.simulate import simulate
from ins_fg import smoother
from ins_fg.smoother import SmootherConfig
from ins_fg.smoothing import ins_output_stream as ios

ROUTE = {"route": [[45.0, -30.0], [46.0, -20.0], [44.0, -10.0]], "speed_kn": 15.0}
HOURS = 12.0


@pytest.fixture(scope="module")
def voyage(tmp_path_factory):
    """12 h of semi-analytic INS output at 1 Hz, fixes every 2 h with position resets at them, an
    EM log and a gyrocompass heading at 0.2 Hz."""
    p = tmp_path_factory.mktemp("insfl") / "v.mcap"
    sc = scenario(voyage={"duration_h": HOURS, **ROUTE},
                  ins={"type": "semi_analytic", "rate_hz": 1.0, "nav_rate_hz": 1.0},
                  gyro={"model": "floated", "bias_sigma_degph": 0.007, "markov_sigma_degph": 0.004,
                        "markov_tau_h": 6.0},
                  accel={"bias_sigma_ug": 30.0}, fixes={"enabled": True, "interval_h": 2.0, "sigma_m": 30.0},
                  reset={"at_fixes": True, "kind": "position", "gate_m": 1e6},
                  log={"enabled": True, "kind": "em", "rate_hz": 0.2, "sigma_mps": 0.1,
                       "current_ned_mps": [0.2, -0.1]},
                  heading={"enabled": True, "rate_hz": 0.2, "sigma_deg": 0.2})
    simulate(dataclasses.replace(sc, seed=5), p)
    return p


FL = dict(method="fixed-lag", window_s=3 * 3600.0, lag_s=1.5 * 3600.0)


@pytest.fixture(scope="module")
def pair(voyage):
    cfg = SmootherConfig(robust="none")
    stages.clear()
    f = smoother.smooth(str(voyage), dataclasses.replace(cfg, **FL), progress=lambda *a: stages.append(a))
    return smooth(str(voyage), cfg), f


stages: list = []


SIGMA = {"dr_ned_m": "dr_sigma_ned_m", "dv_ned_mps": "dv_sigma_ned_mps", "phi_ned_arcsec": "phi_sigma_ned_arcsec",
         "gyro_drift_degph": "gyro_drift_sigma_degph", "accel_bias_ug": "accel_bias_sigma_ug"}


def _sigmas(sol, k):
    return sol.ins_errors[SIGMA[k]]


def test_fixed_lag_runs_windows_and_its_last_window_is_the_batch(pair):
    """The states of the last window (the last lag_s, which have seen every fix) and the static
    parameters equal the batch's to 1e-6 of their sigma; every earlier node lies within 2 sigma of
    the batch (it has not seen the data after its window) and its sigma is no smaller."""
    b, f = pair
    s = f.summary
    assert s["method"] == "fixed-lag" and s["fixed_lag"]["streamed"] and b.summary["method"] == "batch"
    assert s["fixed_lag"]["windows"] >= 6 and s["fixed_lag"]["max_window_nodes"] <= 3 * 60 + 12
    np.testing.assert_array_equal(f.t_s, b.t_s)
    last = b.t_s >= f.summary["fixed_lag"]["windows_fit"][-1]["t0_s"]
    assert last.sum() >= 90
    worst = 0.0
    for k in ("dr_ned_m", "dv_ned_mps", "phi_ned_arcsec", "gyro_drift_degph", "accel_bias_ug"):
        sig = _sigmas(b, k)
        d = np.abs(f.ins_errors[k] - b.ins_errors[k])
        assert np.all(d[sig == 0] < 1e-9), k  # a drift the model does not have (zero sigma): zero in both
        e = np.where(sig > 0, d / np.where(sig > 0, sig, 1.0), 0.0)
        assert np.max(e[last]) < 1e-6, k
        assert np.max(e) < 2.0, k
        worst = max(worst, float(np.max(e)))
        assert np.all(_sigmas(f, k) >= _sigmas(b, k) * (1 - 1e-6)), k
    assert worst > 1e-3  # the earlier nodes have not seen the later fixes: it is not the batch run again
    for name, v in b.summary["parameters"].items():
        w = s["parameters"][name]
        assert abs(w["estimate"] - v["estimate"]) < 1e-6 * v["sigma"], name
        assert abs(w["sigma"] - v["sigma"]) < 1e-6 * v["sigma"], name


def test_every_measurement_counts_once_and_the_fit_is_summed(pair):
    b, f = pair
    sb, sf = b.summary, f.summary
    for topic in ("/fix", "/log", "/heading"):
        assert sf["measurements"][topic]["used"] == sb["measurements"][topic]["used"], topic
    assert sf["resets"]["n"] == sb["resets"]["n"]
    fb, ff = sb["fit"], sf["fit"]
    assert ff["windows_summed"] == sf["fixed_lag"]["windows"]
    for topic in ("/fix", "/log", "/heading", "drift_model"):
        assert ff["by_topic"][topic]["rows"] == fb["by_topic"][topic]["rows"], topic
        assert ff["by_topic"][topic]["n"] == fb["by_topic"][topic]["n"], topic
    assert ff["dof"] == fb["dof"]
    assert ff["segments"]["n"] == fb["segments"]["n"] == 6  # fixes at 0, 2, ..., 12 h
    # each window's chi-square is its final nodes' at its own solution: near the batch's, not equal
    assert 0.3 < ff["cost_per_dof"] / fb["cost_per_dof"] < 3.0
    assert ff["ok"] and sf["converged"] and sf["fit"]["status"] == "good"
    wf = sf["fixed_lag"]["windows_fit"]
    assert len(wf) == sf["fixed_lag"]["windows"] and all(w["ok"] and w["converged"] for w in wf)
    assert sum(w["nodes"] for w in wf) == sf["nodes"]
    assert sf["fixed_lag"]["adaptation"] == "first window only"
    assert len(f.fixes["t_s"]) == len(b.fixes["t_s"]) and f.fixes["used"].all()
    # the progress callback (the CLI's line on a terminal) hears every window, the last as done
    win = [a for a in stages if a[0] == "fixed-lag window"]
    assert [a[1] for a in win] == list(range(1, sf["fixed_lag"]["windows"] + 1))
    assert win[-1][2] == win[-1][1] and stages[-1][0] == "done"


def test_robust_fixed_lag_is_close_to_the_batch(voyage, pair):
    """With the default robust kernel (each window reweights its own fixes) the solution stays
    within 0.05 sigma of the batch's in the last window."""
    b = smooth(str(voyage), SmootherConfig())
    f = smooth(str(voyage), SmootherConfig(**FL))
    last = b.t_s >= f.summary["fixed_lag"]["windows_fit"][-1]["t0_s"]
    e = np.abs(f.ins_errors["dr_ned_m"] - b.ins_errors["dr_ned_m"]) / b.ins_errors["dr_sigma_ned_m"]
    assert np.max(e[last]) < 0.05 and np.max(e) < 2.0
    # a log read into memory is windowed too (sliced), with the same answer as the file's
    g = smooth(mcap_log.read_log(voyage), SmootherConfig(**FL))
    assert g.summary["method"] == "fixed-lag" and not g.summary["fixed_lag"]["streamed"]
    np.testing.assert_allclose(g.r_e_m, f.r_e_m, rtol=0, atol=1e-6)


def test_each_window_reads_its_span_and_memory_stays_flat(voyage, monkeypatch):
    """Windows of 1 h: each read covers one window (plus the lead-in and margins), never the
    log; the log's summary is parsed once for the whole run, not again for every window (issue
    13: on a 90-day log those parses were ~100 MB of short-lived objects each, whose fragmented
    arenas made the memory creep); the resident set after every window from the third on stays
    within 25 MB of the third's."""
    import mcap.reader

    spans, rss, parses = [], [], [0]
    real = ios.read_log
    parse = mcap.reader._read_summary_from_stream_reader

    def count(*a, **kw):
        parses[0] += 1
        return parse(*a, **kw)

    monkeypatch.setattr(mcap.reader, "_read_summary_from_stream_reader", count)

    def spy(path, topics=None, with_imu=True, **kw):
        lg = real(path, topics=topics, with_imu=with_imu, **kw)
        if topics:
            nav = lg.nav.get("/ins/nav")
            spans.append((kw.get("time_range_s"), 0 if nav is None else len(nav)))
        return lg

    monkeypatch.setattr(ios, "read_log", spy)
    cfg = SmootherConfig(method="fixed-lag", window_s=3600.0, lag_s=1800.0)
    sol = ios.smooth_ins_output_stream(voyage, cfg, ios.InsOutputOptions(),
                                       on_window=lambda w, info: rss.append(info["rss_mb"]))
    n = sol.summary["fixed_lag"]["windows"]
    assert n >= 20 and len(rss) == n and len(spans) == n
    assert all(r is not None for r, _ in spans)
    assert max(k for _, k in spans) <= 3600 + ios.FIRST_SPAN_S + 2 * ios.READ_MARGIN_S + 200
    assert parses[0] == 1, parses
    assert max(rss[2:]) - rss[2] < 25.0, rss


def test_checkpoint_resume_equals_an_uninterrupted_run(voyage, tmp_path, monkeypatch):
    cfg = SmootherConfig(robust="none", **FL)
    whole = smooth(str(voyage), cfg)
    ck = tmp_path / "ck"
    c2 = dataclasses.replace(cfg, checkpoint_dir=str(ck))

    class Stop(Exception):
        pass

    def stop(w, info):
        if w == 2:
            raise Stop

    with pytest.raises(Stop):
        ios.smooth_ins_output_stream(voyage, c2, ios.InsOutputOptions(), on_window=stop)
    assert (ck / "state.pkl").exists() and len(list(ck.glob("window_*.npz"))) == 3
    seen = []
    again = ios.smooth_ins_output_stream(voyage, c2, ios.InsOutputOptions(), on_window=lambda w, i: seen.append(w))
    assert seen[0] == 3  # resumed after the third window
    np.testing.assert_array_equal(again.t_s, whole.t_s)
    np.testing.assert_allclose(again.r_e_m, whole.r_e_m, rtol=0, atol=1e-9)
    np.testing.assert_allclose(again.pos_sigma_ned_m, whole.pos_sigma_ned_m, rtol=1e-12)
    assert again.summary["fit"]["cost"] == pytest.approx(whole.summary["fit"]["cost"], rel=1e-12)
    # another setting refuses the checkpoint
    with pytest.raises(ios.SmootherError, match="another log or other settings"):
        ios.smooth_ins_output_stream(voyage, dataclasses.replace(c2, lag_s=3600.0), ios.InsOutputOptions())


def test_cli_fixed_lag_of_an_ins_output_log(voyage, tmp_path):
    out, summ = tmp_path / "s.mcap", tmp_path / "s.json"
    cmd = [sys.executable, "-m", "ins_fg", "smooth", str(voyage), "-o", str(out), "--summary", str(summ),
           "--method", "fixed-lag", "--window", "3h", "--lag", "1.5h", "--checkpoint", str(tmp_path / "ck")]
    r = subprocess.run(cmd, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    s = json.loads(summ.read_text())
    assert s["problem"] == "ins_output" and s["method"] == "fixed-lag" and s["fixed_lag"]["windows"] >= 6
    assert s["fit"]["status"] == "good" and s["converged"] is True
    back = mcap_log.read_log(out, with_imu=False)
    assert "/solution/nav" in back.nav and len(back.json_topics["/solution/ins_errors"]) == s["nodes"]


def test_geometric_free_azimuth_windows_are_the_voyages(tmp_path):
    """A geometric INS (its gyros fixed in inertial space from the voyage's alignment) with a
    free-azimuth accelerometer platform: each window keeps the voyage's alignment frame, time
    origin and azimuth angle, so the last window again equals the batch (least squares)."""
    p = tmp_path / "g.mcap"
    sc = scenario(voyage={"duration_h": 10.0, **ROUTE},
                  ins={"type": "geometric", "azimuth": "free", "rate_hz": 1.0, "nav_rate_hz": 0.1},
                  gyro={"model": "floated", "bias_sigma_degph": 0.007}, accel={"bias_sigma_ug": 30.0},
                  fixes={"enabled": True, "interval_h": 2.0, "sigma_m": 30.0},
                  reset={"at_fixes": True, "kind": "position", "gate_m": 1e6})
    simulate(dataclasses.replace(sc, seed=7), p)
    cfg = SmootherConfig(robust="none")
    b = smooth(str(p), cfg)
    f = smooth(str(p), dataclasses.replace(cfg, **FL))
    assert f.summary["ins_type"] == "geometric" and f.summary["azimuth"] == "free"
    last = b.t_s >= f.summary["fixed_lag"]["windows_fit"][-1]["t0_s"]
    for k in ("dr_ned_m", "phi_ned_arcsec"):
        d = np.abs(f.ins_errors[k] - b.ins_errors[k])
        e = d / _sigmas(b, k)
        assert np.max(e[last]) < 1e-6, k
        # earlier, a 1.5 h lag knows far less than the whole voyage about a geometric INS's drifts
        # (its sigma is up to 40 times the batch's): the difference lies within its own sigma
        assert np.max(e) > 1e-3 and np.max(d / _sigmas(f, k)) < 3.0, k
