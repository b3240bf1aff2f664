"""Gross outlier fixes (issue 13): with 5 % of the fixes off by 1 to 50 km, the smoothed RMS error
stays within 20 % of the clean-data result, and every outlier is flagged in the summary with its
time (``summary["rejected"]``), against the simulator's own record of them (``/truth/fix``).

The same seed is simulated twice, with ``fixes.outlier_rate`` 0 and 0.05: the noise is the same,
only the outliers differ. The simulator draws an outlier's error in a random direction with a
magnitude uniform in ``[max(outlier_min_m, 50 sigma), 10 max(...)]``: ``outlier_min_m`` 1,000 m
gives 1 to 10 km, 5,000 m gives 5 to 50 km.

* raw strapdown IMU (10 Hz, 60 s nodes): fixes every 10 s (1 to 10 km) and every 60 s (5 to 50
  km). Most outliers are caught by the log check (out of reach of their neighbours at 50 m/s),
  the rest (under about 1.6 km at 10 s, 4 km at 60 s) by the forward filter's gate and the robust
  kernel.
* INS output, semi-analytic (0.007 deg/h class gyros): fixes every 10 min, where the INS error
  between fixes (tens of metres) is far below 1 km, so a 1 km outlier is plain. With 4 h fixes
  the INS error between fixes reaches kilometres and a 1 to 5 km outlier cannot be told from
  the truth; benchmarks/bench_robust.py runs hourly fixes over 24 h.
"""
from __future__ import annotations

import numpy as np
import pytest

import ins_fg
from ins_fg.scenario import load, with_overrides
from ins_fg.simulate import simulate
from ins_fg.smoother import SmootherConfig

from helpers import node_errors

RMS_REL = 1.2
"""The smoothed RMS horizontal error with outliers, at most this times the clean-data one."""
FALSE_MAX = 0.01
"""At most this fraction of the good fixes rejected."""


def _pair(tmp_path, overrides: dict):
    """The clean and the outlier voyage of one seed: ``{rate: (path, log)}``."""
    out = {}
    for rate in (0.0, 0.05):
        sc = with_overrides(load("default"), **{**overrides, "fixes.outlier_rate": rate})
        p = tmp_path / f"v_{rate}.mcap"
        simulate(sc, p)
        out[rate] = ins_fg.read_log(p)
    return out


def _rms(sol, log) -> float:
    e, _, _ = node_errors(sol, log)
    return float(np.sqrt(np.mean(np.sum(e[:, :2] ** 2, axis=1))))


def _check(logs: dict, cfg: SmootherConfig, min_outliers: int) -> dict:
    clean, dirty = logs[0.0], logs[0.05]
    truth = dirty.json_topics["/truth/fix"]
    t_out = np.array([r["t_s"] for r in truth if r["outlier"]])
    mag_m = np.array([np.hypot(*r["error_ned_m"][:2]) for r in truth if r["outlier"]])
    assert len(t_out) >= min_outliers and mag_m.min() >= 1000.0
    assert not any(r["outlier"] for r in clean.json_topics["/truth/fix"])
    s_clean = ins_fg.smooth(clean, cfg)
    s_dirty = ins_fg.smooth(dirty, cfg)
    rms_clean, rms_dirty = _rms(s_clean, clean), _rms(s_dirty, dirty)
    assert rms_dirty <= RMS_REL * rms_clean, (rms_dirty, rms_clean)
    rej = s_dirty.summary["rejected"]
    flagged = {round(r["t_s"], 3) for r in rej if r["topic"] == "/fix" and not r.get("vertical_only")}
    missed = [(float(t), float(m)) for t, m in zip(t_out, mag_m) if round(float(t), 3) not in flagged]
    assert not missed, f"outliers not flagged (t_s, error m): {missed}"
    every = {round(r["t_s"], 3) for r in truth}
    false = flagged - {round(float(t), 3) for t in t_out}
    assert false <= every and len(false) <= FALSE_MAX * (len(truth) - len(t_out)), sorted(false)
    m = s_dirty.summary["measurements"]["/fix"]
    assert m["rejected"] == len(flagged) and m["used"] + m["rejected"] == len(truth)
    for s in (s_clean.summary, s_dirty.summary):
        assert s["converged"] and s["fit"]["ok"] and s["fit"]["status"] == "good"
    return {"rms": (rms_clean, rms_dirty), "n_out": len(t_out), "summary": s_dirty.summary}


@pytest.mark.parametrize("fix_s, outlier_min_m, hours, seed", [(10.0, 1000.0, 1.0, 5), (60.0, 5000.0, 1.5, 1)])
def test_raw_imu_smoother_with_5_percent_gross_outlier_fixes(tmp_path, fix_s, outlier_min_m, hours, seed):
    logs = _pair(tmp_path, {"voyage.duration_h": hours, "ins.rate_hz": 10.0, "fixes.interval_h": fix_s / 3600.0,
                            "fixes.outlier_min_m": outlier_min_m, "scenario.seed": seed})
    r = _check(logs, SmootherConfig(node_interval_s=60.0), min_outliers=5)
    # the log check catches most; the smoother's gate and kernel flag the rest
    assert 0 < r["summary"]["log_checks"]["fix_gross"] <= r["n_out"]


def test_ins_output_smoother_with_5_percent_gross_outlier_fixes(tmp_path):
    logs = _pair(tmp_path, {"voyage.duration_h": 8.0, "ins.type": "semi_analytic", "ins.rate_hz": 1.0,
                            "fixes.interval_h": 1.0 / 6.0, "fixes.outlier_min_m": 1000.0, "scenario.seed": 5})
    r = _check(logs, SmootherConfig(), min_outliers=3)
    # the fixes are 10 min apart: a ship covers 30 km at 50 m/s, so the log check cannot see 1 to
    # 10 km outliers; the INS-output smoother's chi-square test flags every one
    assert r["summary"]["log_checks"]["fix_gross"] == 0
    assert all("chi-square" in x["reason"] for x in r["summary"]["rejected"] if x["topic"] == "/fix")
