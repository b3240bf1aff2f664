"""A solution is never reported without its convergence and fit status (issue 13): every path
(raw IMU batch and fixed-lag, INS output, ESG smoothing and prediction) carries ``converged`` and
``fit`` with ``ok`` and ``status`` in its summary, the CLI prints them, and the summary JSON and the
solution MCAP's metadata hold them. A fixed-lag smooth of a clean log reports a good fit (the
between factors at the window seams are evaluated at their own window's solution). And a long
smooth shows its progress on a terminal only."""
from __future__ import annotations

import io
import json

import numpy as np
import pytest

import ins_fg
from helpers import scenario
from ins_fg.cli import main
from ins_fg.io.mcap_log import read_log
from ins_fg.scenario import load, with_overrides
from ins_fg.simulate import simulate
from ins_fg.smoother import SmootherConfig
from ins_fg.smoothing.esg import predict
from ins_fg.progress import TtyProgress, report, reporting
from ins_fg.smoothing.solution import ensure_status

FL = SmootherConfig(node_interval_s=60.0, method="fixed-lag", window_s=300.0, lag_s=120.0)


@pytest.fixture(scope="module")
def logs(tmp_path_factory):
    d = tmp_path_factory.mktemp("status")
    out = {}
    sc = with_overrides(load("default"), **{"voyage.duration_h": 0.25, "ins.rate_hz": 10.0, "fixes.interval_h": 2 / 60,
                                             "scenario.seed": 3})
    simulate(sc, d / "raw.mcap")
    sc = with_overrides(load("default"), **{"voyage.duration_h": 2.0, "ins.type": "semi_analytic", "ins.rate_hz": 1.0,
                                             "fixes.interval_h": 0.5, "scenario.seed": 3})
    simulate(sc, d / "semi.mcap")
    sc = scenario(voyage={"duration_h": 8.0, "route": [[45.0, -30.0], [47.0, -28.0], [46.0, -24.0]], "speed_kn": 15.0},
                  ins={"type": "esg", "rate_hz": 1.0, "nav_rate_hz": 0.1, "esg_pickoff_noise_arcsec": 0.05},
                  gyro={"preset": "esg_typical"}, accel={"preset": "nav_rlg"},
                  fixes={"enabled": True, "interval_h": 1.0, "sigma_m": 10.0, "outages_h": [[4.01, 9.0]]},
                  scenario={"seed": 3})
    simulate(sc, d / "esg.mcap")
    for k in ("raw", "semi", "esg"):
        out[k] = d / f"{k}.mcap"
    return out


def _has_status(s: dict) -> None:
    assert isinstance(s["converged"], bool)
    assert isinstance(s["fit"]["ok"], bool) and s["fit"]["status"] in ("good", "poor", "untested")
    assert (s["fit"]["status"] == "poor") == (not s["fit"]["ok"])


def test_every_path_reports_convergence_and_fit(logs):
    raw = read_log(logs["raw"])
    batch = ins_fg.smooth(raw, SmootherConfig(node_interval_s=60.0))
    fixed = ins_fg.smooth(raw, FL)
    semi = ins_fg.smooth(logs["semi"])
    esg_cfg = SmootherConfig(esg={"node_interval_s": 600.0, "t_end_s": 4 * 3600.0})
    esg = ins_fg.smooth(logs["esg"], esg_cfg)
    pred = predict(read_log(logs["esg"], with_imu=False), esg.summary)
    for sol in (batch, fixed, semi, esg, pred):
        _has_status(sol.summary)
    for sol in (batch, fixed, semi, esg):
        assert sol.summary["converged"] and sol.summary["fit"]["status"] == "good", sol.summary["fit"]
        assert "log_checks" in sol.summary
    assert pred.summary["problem"] == "esg_predict" and pred.summary["fit"]["status"] == "untested"


def test_a_fixed_lag_smooth_of_a_clean_log_reports_a_good_fit(logs):
    raw = read_log(logs["raw"])
    b = ins_fg.smooth(raw, SmootherConfig(node_interval_s=60.0)).summary
    f = ins_fg.smooth(raw, FL).summary
    assert f["fixed_lag"]["windows"] >= 3 and f["fixed_lag"]["seams_fit_at_window_solution"] == f["fixed_lag"]["windows"] - 1
    assert f["fit"]["ok"] and f["fit"]["status"] == "good"
    # the process model fits as in the batch solution: the seams are no longer a jump between windows
    bb, fb = b["fit"]["by_topic"]["imu_and_bias_model"], f["fit"]["by_topic"]["imu_and_bias_model"]
    assert fb["n"] == bb["n"] and fb["chi2_per_n"] < 10 * bb["chi2_per_n"] + 0.01
    assert f["fit"]["cost_per_dof"] == pytest.approx(b["fit"]["cost_per_dof"], rel=0.1)


def test_a_missing_status_is_reported_as_not_converged_and_poor():
    s = {"warnings": []}
    ensure_status(s)
    assert s["converged"] is False and s["fit"]["ok"] is False and s["fit"]["status"] == "poor" and len(s["warnings"]) == 2
    s = {"converged": np.bool_(True), "fit": {"ok": np.bool_(True), "dof": 12}}
    ensure_status(s)
    assert s["converged"] is True and s["fit"]["status"] == "good"


def test_cli_summary_json_and_solution_metadata_carry_the_status(logs, tmp_path, capsys):
    for k, extra in (("raw", ["--node-interval", "60s"]), ("raw", ["--node-interval", "60s", "--method", "fixed-lag",
                                                                   "--window", "300s", "--lag", "120s"]),
                     ("semi", [])):
        out, summ = tmp_path / "sol.mcap", tmp_path / "summary.json"
        assert main(["smooth", str(logs[k]), "-o", str(out), "--summary", str(summ), *extra]) == 0
        r = capsys.readouterr()
        assert "converged" in r.out and "fit ok (good, chi2/dof" in r.out
        assert "\r" not in r.err                  # no progress line: stderr is not a terminal here
        s = json.loads(summ.read_text())
        _has_status(s)
        meta = read_log(out, with_imu=False).metadata["ins_fg.solution"]
        assert (meta["converged"], meta["fit_ok"], meta["fit_status"]) == ("true", "true", "good")
        _has_status(json.loads(meta["summary_json"]))


class _Tty(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_progress_on_a_terminal_only_and_quiet_silences_it(logs, tmp_path, monkeypatch, capsys):
    args = ["smooth", str(logs["raw"]), "-o", str(tmp_path / "s.mcap"), "--node-interval", "60s",
            "--method", "fixed-lag", "--window", "300s", "--lag", "120s"]
    tty = _Tty()
    monkeypatch.setattr("sys.stderr", tty)
    assert main(args) == 0
    err = tty.getvalue()
    assert "\rins-fg smooth: read" in err and "\rins-fg smooth: preintegrate" in err
    assert "\rins-fg smooth: fixed-lag window 1/" in err and "fixed-lag window 4/4" in err
    assert err.endswith("\r") and "\n" not in err.split("\r")[-2]   # the line is cleared at the end
    tty = _Tty()
    monkeypatch.setattr("sys.stderr", tty)
    assert main([*args, "-q"]) == 0
    assert "ins-fg smooth:" not in tty.getvalue()


def test_progress_line_is_cleared_after_an_error():
    buf = io.StringIO()
    with pytest.raises(RuntimeError):
        with reporting(TtyProgress(buf)):
            report("solve")
            raise RuntimeError("boom")
    assert buf.getvalue().startswith("\rins-fg smooth: solve") and buf.getvalue().endswith("\r")
    report("nobody listens")   # no callback installed: nothing happens
