"""Sensor and logger faults in /imu and /fix: check_log's verdicts, and the smoother end to end.

Each case checks a clear error or a correct result (every node within Z_MAX of its own sigma),
that every sample or fix is either kept or counted, and that the input log is left alone.
``ins_fg.smooth`` calls ``check_log`` first: the end-to-end cases smooth the damaged log itself and
check that what was dropped is in the summary (``rejected``, ``measurements``, ``log_checks``).
"""
from __future__ import annotations

import dataclasses
import re

import numpy as np
import pytest

import ins_fg
from ins_fg.errors import LogError
from ins_fg.io.mcap_log import Q_DTHETA_RAD, Q_DV_MPS, CountEncoder, VoyageLog
from ins_fg.log_checks import COUNT_KEYS, check_log, counts_from_events
from ins_fg.smoother import SmootherConfig

from faultlib import Z_MAX, fix_cols, normalised_error, same_as, sha256, snapshot, with_fixes, with_imu

CFG = SmootherConfig(node_interval_s=60.0)
IMU_DROPS = ("imu_nonfinite", "imu_duplicates", "imu_frozen", "imu_saturated")
FIX_DROPS = ("fix_nonfinite", "fix_out_of_range", "fix_zero_sigma", "fix_duplicates", "fix_timestamp_burst", "fix_gross")


def checked(log, **kw):
    """check_log, with the checks every case shares: the input is left alone, the counts have
    every key, and each sample and fix is either kept or counted."""
    snap = snapshot(log)
    out, rep = check_log(log, **kw)
    assert same_as(log, snap)
    assert set(rep["counts"]) == set(COUNT_KEYS)
    c = rep["counts"]
    assert len(out.imu_t_ns) + sum(c[k] for k in IMU_DROPS) == len(log.imu_t_ns)
    assert len(out.fixes["t_s"]) + sum(c[k] for k in FIX_DROPS) == len(log.fixes["t_s"])
    assert out.warnings[:len(log.warnings)] == log.warnings and out.warnings[len(log.warnings):] == rep["warnings"]
    # the events make up the counts (a streamed smoother recounts its windows' events, each once)
    assert counts_from_events(rep["events"], rep["counts"]) == rep["counts"]
    return out, rep


def test_a_clean_log_passes_unchanged(voyage_log, clean_solution):
    out, rep = checked(voyage_log)
    assert not any(rep["counts"].values()) and rep["events"] == [] and out.imu_t_ns is voyage_log.imu_t_ns
    assert normalised_error(clean_solution, voyage_log) < Z_MAX


def test_the_fault_voyage_file_is_never_modified(voyage_path, voyage_log):
    before = sha256(voyage_path)
    checked(ins_fg.read_log(voyage_path))
    assert sha256(voyage_path) == before


# ------------------------------------------------------------------------------------------ /imu
@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_nonfinite_imu_bursts_are_dropped_as_gaps_and_reported_with_their_times(voyage_log, bad):
    th, dv = voyage_log.imu_dtheta_rad.copy(), voyage_log.imu_dv_mps.copy()
    th[3000:3050, 1] = bad
    dv[6000, 2] = bad
    log = with_imu(voyage_log, dtheta_rad=th, dv_mps=dv)
    out, rep = checked(log)
    assert rep["counts"]["imu_nonfinite"] == 51
    ev = [e for e in rep["events"] if e["reason"].startswith("non-finite")]
    assert [(e["index"], e["n"]) for e in ev] == [(3000, 50), (6000, 1)]
    assert ev[0]["t_s"] == pytest.approx(300.1) and ev[0]["t_end_s"] == pytest.approx(305.0)
    assert any("samples 3000 to 3049 at t = 300.100000 to 305.000000 s" in w for w in rep["warnings"])
    assert np.isfinite(out.imu_dtheta_rad).all() and np.isfinite(out.imu_dv_mps).all()
    # the smoother checks the log itself: the bad samples are gaps, each run listed with its time
    sol = ins_fg.smooth(log, CFG)
    s = sol.summary
    assert s["measurements"]["/imu"]["gaps"] == 2 and s["measurements"]["/imu"]["rejected"] == 51
    assert s["log_checks"]["imu_nonfinite"] == 51
    rej = [(r["t_s"], r["n"]) for r in s["rejected"] if r["topic"] == "/imu"]
    assert rej == [(pytest.approx(300.1), 50), (pytest.approx(600.1), 1)]
    assert set(rep["warnings"]) <= set(s["warnings"])
    assert normalised_error(sol, voyage_log) < Z_MAX


def test_a_frozen_imu_is_dropped_as_a_gap(voyage_log):
    th, dv = voyage_log.imu_dtheta_rad.copy(), voyage_log.imu_dv_mps.copy()
    th[3000:3050], dv[3000:3050] = th[2999], dv[2999]          # 5 s of the last output repeated
    log = with_imu(voyage_log, dtheta_rad=th, dv_mps=dv)
    out, rep = checked(log)
    assert rep["counts"]["imu_frozen"] == 50
    (ev,) = [e for e in rep["events"] if e["reason"].startswith("frozen")]
    assert (ev["index"], ev["n"]) == (3000, 50) and ev["t_s"] == pytest.approx(300.1)
    sol = ins_fg.smooth(log, CFG)
    assert sol.summary["log_checks"]["imu_frozen"] == 50 and sol.summary["measurements"]["/imu"]["rejected"] == 50
    assert normalised_error(sol, voyage_log) < Z_MAX


def test_a_frozen_imu_re_quantised_within_one_count_is_found():
    """A frozen float output re-encoded by the log's count encoder differs by one count now and then."""
    rng = np.random.default_rng(5)
    n = 400
    x = rng.normal(0.0, 1e-5, (n, 3)) + np.array([1e-4, -2e-4, 3e-5])
    x[100:160] = x[99]
    th = CountEncoder(Q_DTHETA_RAD).encode(x) * Q_DTHETA_RAD
    assert len(np.unique(th[100:160, 0])) > 1                   # not bit-identical
    dv = CountEncoder(Q_DV_MPS).encode(x * 50) * Q_DV_MPS
    t = np.arange(1, n + 1, dtype=np.int64) * 10_000_000
    log = VoyageLog("mem", 0, {}, {}, None, t, th, dv, {}, [])
    out, rep = check_log(log)
    assert rep["counts"]["imu_frozen"] >= 55 and len(out.imu_t_ns) == n - rep["counts"]["imu_frozen"]


def test_a_noiseless_simulated_imu_is_not_called_frozen(tmp_path):
    from helpers import stationary
    from ins_fg.simulate import simulate

    p = tmp_path / "still.mcap"
    simulate(stationary(0.03), p)
    out, rep = check_log(ins_fg.read_log(p))
    assert not any(rep["counts"].values())


def _clipped_gyro_x(log, pct=90.0):
    """Gyro x clipped at its ``pct`` percentile rate, re-encoded as the IMU would: (log, range deg/s, clipped mask)."""
    dt = float(np.median(np.diff(log.imu_t_ns))) / 1e9
    rate = log.imu_dtheta_rad / dt
    lim = float(np.percentile(np.abs(rate[:, 0]), pct))
    r = rate.copy()
    r[:, 0] = np.clip(r[:, 0], -lim, lim)
    th = CountEncoder(Q_DTHETA_RAD).encode(r * dt) * Q_DTHETA_RAD
    return with_imu(log, dtheta_rad=th), np.degrees(lim), np.abs(rate[:, 0]) > lim


def test_a_saturated_axis_at_its_full_scale_is_dropped_and_the_smoother_is_no_longer_fooled(voyage_log):
    log, range_dps, clipped = _clipped_gyro_x(voyage_log)
    z_raw = normalised_error(ins_fg.smooth(log, CFG), voyage_log)
    assert z_raw > Z_MAX                     # the fault matters: clipped rates make a confident wrong track
    out, rep = checked(log, gyro_range_dps=range_dps)
    sat = np.zeros(len(log.imu_t_ns), bool)
    for e in rep["events"]:
        if e["reason"].startswith("saturated"):
            sat[e["index"]:e["index"] + e["n"]] = True
    assert sat[clipped].all()                               # every clipped sample is found
    rate_dps = np.degrees(np.abs(log.imu_dtheta_rad[:, 0])) / 0.1
    assert (rate_dps[sat] >= range_dps * (1 - 1e-3)).all()  # and only samples at the full scale
    assert normalised_error(ins_fg.smooth(out, CFG), voyage_log) < Z_MAX
    # the range may come from the log's metadata; without a range there is no saturation check
    meta = dataclasses.replace(log, metadata={**log.metadata, "ins_fg.imu": {"gyro_range_dps": str(range_dps)}})
    assert check_log(meta)[1]["counts"]["imu_saturated"] == rep["counts"]["imu_saturated"]
    # the smoother reads the range from the metadata itself
    sol = ins_fg.smooth(meta, CFG)
    assert sol.summary["log_checks"]["imu_saturated"] == rep["counts"]["imu_saturated"]
    assert normalised_error(sol, voyage_log) < Z_MAX
    assert check_log(log)[1]["counts"]["imu_saturated"] == 0
    with pytest.raises(LogError, match="gyro_range_dps"):
        check_log(log, gyro_range_dps=-1.0)


def test_imu_time_going_backwards_is_refused_naming_the_sample(voyage_log):
    t = voyage_log.imu_t_ns.copy()
    t[4000:] -= 1_500_000_000                  # the logger's clock stepped back 1.5 s
    log = with_imu(voyage_log, t_ns=t)
    with pytest.raises(LogError, match=r"/imu sample 4000 at t = 398\.600000 s goes back in time from sample 3999 "
                                       r"at t = 400\.000000 s"):
        check_log(log)
    # the smoother refuses it with the same message (a LogError: the CLI's one line, exit code 2)
    with pytest.raises(LogError, match=r"/imu sample 4000 at t = 398\.600000 s goes back in time from sample 3999"):
        ins_fg.smooth(log, CFG)


def test_duplicate_imu_samples_are_dropped_and_two_different_samples_for_one_time_refused(voyage_log):
    i = np.r_[np.arange(4010), np.arange(4000, len(voyage_log.imu_t_ns))]   # a block of 10 written twice
    log = with_imu(voyage_log, voyage_log.imu_t_ns[i], voyage_log.imu_dtheta_rad[i], voyage_log.imu_dv_mps[i])
    out, rep = checked(log)
    assert rep["counts"]["imu_duplicates"] == 10
    assert np.array_equal(out.imu_t_ns, voyage_log.imu_t_ns) and np.array_equal(out.imu_dv_mps, voyage_log.imu_dv_mps)
    th = log.imu_dtheta_rad.copy()
    th[4012] *= 1.001
    with pytest.raises(LogError, match=r"/imu sample 4012 at t = 400\.300000 s goes back in time"):
        check_log(with_imu(log, dtheta_rad=th))
    t = voyage_log.imu_t_ns.copy()
    t[5000] = t[4999]
    with pytest.raises(LogError, match=r"/imu sample 5000 at t = 500\.000000 s has the time of sample 4999 but other"):
        check_log(with_imu(voyage_log, t_ns=t))


def _shift_after(log, t0_s: float, step_s: float):
    """Every topic's times after ``t0_s`` moved by ``step_s`` (a logger clock step)."""
    step_ns = int(round(step_s * 1e9))
    t = log.imu_t_ns.copy()
    t[t > t0_s * 1e9] += step_ns
    fx = fix_cols(log)
    fx["t_s"] = np.where(fx["t_s"] > t0_s, fx["t_s"] + step_s, fx["t_s"])
    nav = {k: dataclasses.replace(v, t_s=np.where(v.t_s > t0_s, v.t_s + step_s, v.t_s)) for k, v in log.nav.items()}
    js = {k: [{**r, "t_s": r["t_s"] + step_s} if r.get("t_s", 0) > t0_s else r for r in v]
          for k, v in log.json_topics.items()}
    return dataclasses.replace(log, imu_t_ns=t, fixes=fx, nav=nav, json_topics=js)


def test_a_leap_second_like_clock_step_is_reported_and_bridged(voyage_log):
    log = _shift_after(voyage_log, 400.0, 1.0)
    out, rep = checked(log)
    assert rep["counts"]["imu_clock_steps"] == 1 and len(out.imu_t_ns) == len(log.imu_t_ns)
    (ev,) = [e for e in rep["events"] if e["reason"] == "clock step"]
    assert ev["index"] == 4000 and ev["step_s"] == pytest.approx(1.0)
    assert any("clock step of +1.000 s before sample 4000 at t = 401.100000 s" in w for w in rep["warnings"])
    # today's smoother bridges it as a 1 s gap, and the result holds (against the shifted truth)
    sol = ins_fg.smooth(log, CFG)
    assert sol.summary["measurements"]["/imu"]["gaps"] == 1
    assert normalised_error(sol, log) < Z_MAX


# ------------------------------------------------------------------------------------------ /fix
def test_fixes_with_zero_sigma_are_rejected_and_counted(voyage_log):
    fx = fix_cols(voyage_log)
    fx["cov_enu_m2"][2] = 0.0
    fx["cov_enu_m2"][5, 1, 1] = 0.0
    log = with_fixes(voyage_log, **fx)
    out, rep = checked(log)
    assert rep["counts"]["fix_zero_sigma"] == 2 and [e["index"] for e in rep["events"]] == [2, 5]
    assert (np.diagonal(out.fixes["cov_enu_m2"], axis1=1, axis2=2)[:, :2] > 0).all()
    # the smoother's log check rejects them, and lists them with their times
    sol = ins_fg.smooth(log, CFG)
    rej = [r for r in sol.summary["rejected"] if r["topic"] == "/fix"]
    assert [(r["t_s"], r["reason"], r["check"]) for r in rej] == [(240.0, "zero or negative horizontal sigma", "log"),
                                                                  (600.0, "zero or negative horizontal sigma", "log")]
    m = sol.summary["measurements"]["/fix"]
    assert m["rejected"] == 2 and m["used"] + m["rejected"] == len(log.fixes["t_s"])
    assert normalised_error(sol, voyage_log) < Z_MAX


@pytest.mark.parametrize("which", [[3], [3, 4]])
def test_fixes_1000_km_off_are_rejected_and_counted(voyage_log, which):
    fx = fix_cols(voyage_log)
    fx["lat_deg"][which] += 9.0                                 # 1,000 km north
    log = with_fixes(voyage_log, **fx)
    out, rep = checked(log)
    assert rep["counts"]["fix_gross"] == len(which) and [e["index"] for e in rep["events"]] == which
    assert re.search(r"fix 3 at t = 360\.000 s rejected: at least 99\d\.\d km from [34] of its 4 neighbours \(that "
                     r"one \d+ s away\): farther than 50 m/s allows", rep["warnings"][0])
    assert np.allclose(np.sort(out.fixes["lat_deg"]), np.sort(np.delete(voyage_log.fixes["lat_deg"], which)))
    sol = ins_fg.smooth(log, CFG)
    rej = [r for r in sol.summary["rejected"] if r["topic"] == "/fix" and not r.get("vertical_only")]
    assert [(r["t_s"], r["check"]) for r in rej] == [(120.0 * i, "log") for i in which]
    assert normalised_error(sol, voyage_log) < Z_MAX


def test_fixes_out_of_range_or_not_finite_are_rejected(voyage_log):
    fx = fix_cols(voyage_log)
    fx["lat_deg"][1] = 95.0
    fx["lon_deg"][2] = np.nan
    out, rep = checked(with_fixes(voyage_log, **fx))
    assert rep["counts"]["fix_out_of_range"] == 1 and rep["counts"]["fix_nonfinite"] == 1


def test_a_burst_of_fixes_sharing_one_timestamp_is_rejected_whole(voyage_log):
    fx = fix_cols(voyage_log)
    fx["t_s"][3:6] = fx["t_s"][3]            # three fixes, 2 min apart, all stamped 360 s
    log = with_fixes(voyage_log, **fx)
    out, rep = checked(log)
    assert rep["counts"]["fix_timestamp_burst"] == 3 and [e["index"] for e in rep["events"]] == [3, 4, 5]
    assert 360.0 not in out.fixes["t_s"].tolist()
    sol = ins_fg.smooth(log, CFG)
    assert sol.summary["log_checks"]["fix_timestamp_burst"] == 3
    assert [r["t_s"] for r in sol.summary["rejected"] if r.get("check") == "log"] == [360.0] * 3
    assert normalised_error(sol, voyage_log) < Z_MAX


def test_fixes_sharing_a_timestamp_that_agree_are_kept_and_exact_copies_collapse(voyage_log):
    fx = {k: np.concatenate([v, v[2:3], v[4:5]]) for k, v in fix_cols(voyage_log).items()}
    fx["lat_deg"][-1] += 5.0 / 111_000.0     # a second receiver, 5 m off (sigma 10 m)
    order = np.argsort(fx["t_s"], kind="stable")[::-1]        # and the fixes out of time order
    fx = {k: v[order] for k, v in fx.items()}
    out, rep = checked(with_fixes(voyage_log, **fx))
    assert rep["counts"]["fix_duplicates"] == 1 and rep["counts"]["fix_timestamp_burst"] == 0
    assert rep["counts"]["fix_reordered"] > 0 and (np.diff(out.fixes["t_s"]) >= 0).all()
    assert len(out.fixes["t_s"]) == len(voyage_log.fixes["t_s"]) + 1

