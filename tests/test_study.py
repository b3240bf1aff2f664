"""Accuracy studies: covariance analysis against Monte Carlo, study outputs, resume, Dask, bad input."""
from __future__ import annotations

import csv
import json
import os
import re
from pathlib import Path

import numpy as np
import pytest

from ins_fg.cli import main
from ins_fg.scenario import load, with_overrides
from ins_fg.study import RunSpec, StudyOptions, compare_types, error_budget, execute, reset_interval
from ins_fg.study import covariance as cv
from ins_fg.study.plots import close_all


@pytest.fixture(autouse=True)
def _close_figures():
    """The studies return open figures (for notebooks); close them after each test."""
    yield
    close_all()

# ----------------------------------------------------------------------------- covariance vs linear MC
LINEAR_RUNS = 200
# The RMS over N runs of a zero-mean Gaussian error has a relative standard deviation of at most
# 1/sqrt(2N) (one axis; the horizontal RMS pools two axes and scatters less): 5 % at N = 200.
# The check is at 4 reported times per source and type, so +-15 % (3 sd) keeps the family-wise
# false-alarm chance of the 12 random-source curves per type near 12 x 4 x 0.27 % at worst, and far
# less because the curves of one source are strongly correlated in time; the seeds are fixed.
TOL = 3.0 / np.sqrt(2 * LINEAR_RUNS)


@pytest.mark.parametrize("ins_type", ["strapdown", "semi_analytic"])
def test_covariance_matches_linear_monte_carlo(ins_type):
    sc = with_overrides(load("default"), **{"voyage.duration_h": 4.0, "ins.type": ins_type})
    t = np.arange(0.0, 4 * 3600.0 + 1, 60.0)
    inp, _ = cv.model_inputs(sc.to_dict(), t)
    rng = np.random.default_rng(12)
    report = np.arange(60, len(t), 60)  # every hour
    random_sources = [s for s in cv.sources_of(sc) if s.kind in ("constant", "markov", "random_walk", "white")]
    assert {s.name for s in random_sources} >= {"gyro_bias", "gyro_markov", "gyro_arw", "accel_bias", "accel_markov",
                                                "accel_vrw"}
    for src in random_sources:
        c = cv.covariance(inp, src)["rms_h_m"]
        x = cv.linear_monte_carlo(inp, src, LINEAR_RUNS, rng)
        mc = np.sqrt(np.mean(x[:, :, 0] ** 2 + x[:, :, 1] ** 2, axis=0))
        ratio = mc[report] / c[report]
        assert np.all(np.abs(ratio - 1.0) < TOL), (src.name, ratio)


def test_covariance_of_deterministic_sources_is_the_propagated_error():
    """A fixed bias and initial errors: the covariance analysis's 'RMS' is the propagated mean, equal
    to error_model.propagate with the same input."""
    from ins_fg.ins import error_model as em
    from ins_fg.units import DEG_PER_H

    sc = with_overrides(load("stationary_45n"), **{"voyage.duration_h": 6.0, "gyro.bias_degph": [0.01, 0.0, 0.0],
                                                    "init.vel_error_ned_mps": [0.1, 0.0, 0.0]})
    t = np.arange(0.0, 6 * 3600.0 + 1, 60.0)
    inp, _ = cv.model_inputs(sc.to_dict(), t)
    srcs = {s.name: s for s in cv.sources_of(sc)}
    assert set(srcs) == {"gyro_bias_fixed", "initial"}
    x = em.outputs(inp, em.propagate(inp, np.zeros(em.N_STATES),
                                     np.r_[np.array([0.01, 0.0, 0.0]) * DEG_PER_H, np.zeros(3)]))["dr_ned_m"]
    got = cv.covariance(inp, srcs["gyro_bias_fixed"])
    np.testing.assert_allclose(got["rms_h_m"], np.hypot(x[:, 0], x[:, 1]), rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(got["mean_n_m"], x[:, 0], rtol=1e-6, atol=1e-6)
    assert got["rms_h_m"][-1] > 1000.0  # 0.01 deg/h on the north gyro: kilometres in 6 h
    ini = cv.initial_source(srcs["initial"], inp)
    x = em.outputs(inp, em.propagate(inp, np.asarray(ini.mean), np.zeros(6)))["dr_ned_m"]
    np.testing.assert_allclose(cv.covariance(inp, ini)["rms_h_m"], np.hypot(x[:, 0], x[:, 1]), rtol=1e-6, atol=1e-6)


# ----------------------------------------------------------------------------- study outputs and resume
def _index_refs_exist(d: Path) -> list[str]:
    html = (d / "index.html").read_text()
    refs = re.findall(r"(?:src|href)='([^']+)'", html)
    assert refs
    for r in refs:
        assert "://" not in r and not r.startswith("/"), r
        assert (d / r).is_file(), r
    assert "<script" not in html and "http" not in html
    return refs


def test_reset_interval_outputs_consistent_and_resume(tmp_path):
    d = tmp_path / "ri"
    opts = StudyOptions(runs=2, intervals_h=[0.25, 0.5], hours=1.0, rate_hz=5.0, seed=4)
    r = reset_interval("default", d, opts)
    assert r.execution.executed == 2 and r.execution.reused == 0  # one run per seed, every interval
    data = json.loads((d / "study.json").read_text())
    assert data["kind"] == "reset-interval" and data["complete"]
    assert data["run_seeds"] == r.data["run_seeds"] and len(set(data["run_seeds"])) == 2
    assert data["versions"]["ins_fg"] and data["versions"]["numpy"]
    assert data["scenario"]["ins"]["type"] == "strapdown" and data["scenario"]["voyage"]["duration_h"] == 1.0
    rows = data["results"]
    assert len(rows) == 6 and {(x["interval_h"], x["method"]) for x in rows} == \
        {(i, m) for i in (0.25, 0.5) for m in ("free", "reset", "smoothed")}
    for x in rows:
        assert set(x) >= {"interval_h", "method", "rms_m", "max_m", "p95_m"}
        assert 0 < x["rms_m"] <= x["max_m"] and x["p95_m"] <= x["max_m"]
    by = {(x["interval_h"], x["method"]): x for x in rows}
    # the same seeds: free-inertial errors do not depend on the fix interval
    assert by[(0.25, "free")]["rms_m"] == pytest.approx(by[(0.5, "free")]["rms_m"], rel=1e-12)
    for i in (0.25, 0.5):
        assert by[(i, "reset")]["rms_m"] < by[(i, "free")]["rms_m"]
        assert by[(i, "smoothed")]["rms_m"] < by[(i, "reset")]["rms_m"]
    assert by[(0.25, "reset")]["rms_m"] < by[(0.5, "reset")]["rms_m"]
    # the answer: the longest interval whose p95 stays under 1 nmi, per method
    ans = {a["method"]: a["longest_interval_h"] for a in data["tables"]["answer"]}
    assert ans["free"] is None  # the free-inertial INS uses no fixes
    for m in ("reset", "smoothed"):
        ok = [i for i in (0.25, 0.5) if by[(i, m)]["p95_m"] < 1852.0]
        assert ans[m] == (max(ok) if ok else None)
    assert data["notes"][0].startswith("answer: ")
    # the numbers are recomputable from the stored runs
    run = json.loads((d / "runs" / "ri-r0.json").read_text())["result"]["intervals"]["0.5h"]
    run1 = json.loads((d / "runs" / "ri-r1.json").read_text())["result"]["intervals"]["0.5h"]
    h = np.concatenate([run["reset"]["h_m"], run1["reset"]["h_m"]])
    assert by[(0.5, "reset")]["rms_m"] == pytest.approx(np.sqrt(np.mean(h**2)), rel=1e-9)
    # the CSV holds the same table
    with open(d / "results.csv") as f:
        csv_rows = list(csv.DictReader(f))
    assert len(csv_rows) == 6 and float(csv_rows[0]["rms_m"]) == pytest.approx(rows[0]["rms_m"])
    for name in ("error_vs_interval", "rms_by_interval", "error_vs_time_0.25h", "error_vs_time_0.5h"):
        assert (d / f"{name}.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    _index_refs_exist(d)
    # resume: nothing to redo; after losing one run file, exactly that run is executed again
    r2 = reset_interval("default", d, opts)
    assert r2.execution.executed == 0 and r2.execution.reused == 2
    (d / "runs" / "ri-r1.json").unlink()
    r3 = reset_interval("default", d, opts)
    assert r3.execution.executed == 1 and r3.execution.reused == 1
    assert r3.results == rows  # deterministic: the re-run reproduces the lost run bit for bit


def test_one_free_voyage_serves_every_fix_interval(tmp_path):
    """The free voyage's in-memory log with an interval's fixes is exactly the log a simulation at
    that interval gives, so the one-seed-every-interval run reproduces the per-interval runs."""
    from ins_fg.simulate import simulate, truth_of
    from ins_fg.study import runs
    from ins_fg.study.studies import base_scenario
    from helpers import assert_same_log

    sc = base_scenario("default", StudyOptions(hours=2.0, rate_hz=1.0, ins="semi_analytic", seed=3))
    a = with_overrides(sc, **{"fixes.interval_h": 0.25})
    b = with_overrides(sc, **{"fixes.interval_h": 0.75, "fixes.outages_h": [[1.0, 1.3]]})
    free = simulate(a, in_memory=runs.log_topics()).log
    want = simulate(b, in_memory=runs.log_topics()).log
    got = runs.log_with_fixes(free, b, truth_of(b))
    assert_same_log(want, got)
    assert got.fixes["t_s"].tolist() == [0.0, 2700.0, 5400.0] and len(free.fixes["t_s"]) == 9
    with pytest.raises(ValueError, match="resets at fixes"):
        runs.log_with_fixes(free, with_overrides(b, **{"reset.at_fixes": True}))
    params = {"scenario": sc.to_dict(), "name": sc.name, "overrides": {"scenario.seed": 3}, "sample_s": 60.0,
              "smoother": {"node_interval_s": 60.0}}
    one = runs.reset_interval_run({**params, "intervals_h": [0.25, 0.5]})
    old = runs.voyage_run({**params, "overrides": {"scenario.seed": 3, "fixes.interval_h": 0.5}})
    got = one["intervals"]["0.5h"]
    assert got["smoothed"]["available"] and got["fixes"] == old["fixes"] == 5
    for m in ("smoothed", "reset"):
        assert got[m]["h_m"] == old[m]["h_m"], m
    assert one["free"] == old["free"]


def test_study_node_interval_reaches_the_ins_output_smoother():
    """``--node-interval`` (StudyOptions.smoother) sets the INS-output problem's nodes too, as
    ``ins-fg smooth --node-interval`` does; it used to reach only the raw-IMU problem."""
    from ins_fg.simulate import simulate
    from ins_fg.study import runs
    from ins_fg.study.studies import base_scenario

    assert runs._smoother_cfg({"smoother": {"node_interval_s": 30.0}}).ins_output == {"node_interval_s": 30.0}
    own = runs._smoother_cfg({"smoother": {"node_interval_s": 30.0, "ins_output": {"node_interval_s": 60.0}}})
    assert own.node_interval_s == 30.0 and own.ins_output["node_interval_s"] == 60.0
    sc = base_scenario("default", StudyOptions(hours=0.5, rate_hz=1.0, ins="semi_analytic"))
    log = simulate(with_overrides(sc, **{"fixes.interval_h": 0.1}), in_memory=runs.log_topics()).log
    r = runs.smooth_run(log, runs._smoother_cfg({"smoother": {"node_interval_s": 30.0}}))
    assert r["available"] and np.median(np.diff(r["t_s"])) == 30.0


def test_compare_types_through_a_dask_local_cluster(tmp_path):
    distributed = pytest.importorskip("distributed")
    with distributed.LocalCluster(n_workers=1, threads_per_worker=2, processes=False, host="127.0.0.1", protocol="tcp",
                                  dashboard_address=None) as cluster:
        opts = StudyOptions(runs=1, hours=1.0, rate_hz=5.0, scheduler=cluster.scheduler_address,
                            types=["strapdown", "semi_analytic", "esg"])
        sc = with_overrides(load("default"), **{"fixes.interval_h": 0.25})
        r = compare_types(sc, tmp_path / "ct", opts)
    assert r.execution.backend == "dask" and r.execution.executed == 3 and not r.execution.failed
    by = {(x["ins_type"], x["method"]): x for x in r.results}
    assert by[("strapdown", "smoothed")]["rms_m"] < by[("strapdown", "free")]["rms_m"]
    assert by[("semi_analytic", "free")]["rms_m"] > 0 and by[("semi_analytic", "reset")]["rms_m"] > 0
    assert by[("esg", "free")]["rms_m"] > 0
    # what does not apply, or what no smoother takes yet, is said in the row, not hidden
    assert by[("esg", "reset")]["rms_m"] is None and "not applicable" in by[("esg", "reset")]["note"]
    for t in ("semi_analytic", "esg"):
        row = by[(t, "smoothed")]
        if row["rms_m"] is None:  # until ins_fg.smooth takes this type's logs
            assert "unavailable" in row["note"] and "ins.type" in row["note"]
    assert any("esg_typical" in n for n in r.notes)
    _index_refs_exist(tmp_path / "ct")


def test_error_budget_study_in_two_processes(tmp_path):
    d = tmp_path / "eb"
    r = error_budget("default", d, StudyOptions(runs=2, hours=2.0, rate_hz=5.0, linear_runs=40, workers=2))
    assert r.execution.backend == "processes" and not r.execution.failed
    rows = {x["source"]: x for x in r.results}
    lin = [x for x in r.results if x["kind"] not in ("nonlinear_only", "all")]
    assert rows["rss"]["cov_rms_m"] == pytest.approx(np.sqrt(sum(x["cov_rms_m"] ** 2 for x in lin)), rel=1e-9)
    assert sum(x["share_pct"] for x in lin) == pytest.approx(100.0)
    assert rows["gyro_scale_factor"]["cov_rms_m"] is None and rows["gyro_scale_factor"]["nonlinear_mc_rms_m"] > 0
    # 40 linear runs: the RMS scatters by at most 1/sqrt(80) = 11 % (1 sd); 4 sd here
    for a in r.tables["agreement"]:
        if a["ratio_linear"] is not None:
            assert abs(a["ratio_linear"] - 1.0) < 4.0 / np.sqrt(80), a
    for name in ("budget_vs_time", "covariance_vs_monte_carlo", "north_envelope", "budget_bars", "agreement_ratio"):
        assert (d / f"{name}.png").is_file()
    assert (d / "agreement.csv").is_file() and (d / "agreement_summary.csv").is_file()
    # the agreement in numbers: per source, how many reported times are within +-15 %, against what an
    # exact covariance gives on average, and how many fall inside the chi-square band of the RMS ratio
    summ = {(x["source"], x["comparison"]): x for x in r.tables["agreement_summary"]}
    g = summ[("gyro_bias", "nonlinear")]
    assert g["runs"] == 2 and g["times"] == 2 and 0 <= g["within_15pct"] <= 2 and 0 <= g["within_band"] <= 2
    # two runs of a turn-on bias: the RMS ratio is wide open (2 to 4 dof); +-15 % is likely to miss
    assert 0.0 < g["expected_within_15pct"] < 0.5 * g["times"]
    lb = summ[("gyro_bias", "linear")]
    assert lb["runs"] == 40 and lb["expected_within_15pct"] > 0.5 * lb["times"]
    for a in r.tables["agreement"]:
        if a.get("band_linear_lo") is not None:
            assert a["band_linear_lo"] < 1.0 < a["band_linear_hi"] and 40 <= a["dof_linear"] <= 80
    assert not {k for k in summ if k[0] == "gyro_scale_factor"}  # no covariance for a term outside the linear model
    assert any("within +-15 %" in n for n in r.notes)
    html = (d / "index.html").read_text()
    assert "agreement_ratio.png" in html and "Table: agreement_summary" in html
    _index_refs_exist(d)


# ----------------------------------------------------------------------------- executor robustness
def _die_once(params: dict) -> dict:
    """Kill the worker process the first time (a marker file remembers), then succeed."""
    marker = Path(params["marker"])
    if params.get("die") and not marker.exists():
        marker.write_text("died")
        os._exit(3)
    return {"value": params["k"] * 2}


def _raise(params: dict) -> dict:
    raise RuntimeError("this run is broken")


def test_a_dead_worker_is_retried_and_a_failing_run_reported(tmp_path):
    d = tmp_path / "ex"
    mod = __name__
    specs = [RunSpec(f"k{k}", f"{mod}:_die_once", {"k": k, "die": k == 1, "marker": str(tmp_path / "m")})
             for k in range(3)]
    specs.append(RunSpec("bad", f"{mod}:_raise", {}))
    rep = execute(specs, d, workers=2, retries=2)
    assert (tmp_path / "m").exists()  # the worker did die
    assert {k: v["value"] for k, v in rep.results.items()} == {"k0": 0, "k1": 2, "k2": 4}
    assert rep.retried >= 1 and list(rep.failed) == ["bad"] and "this run is broken" in rep.failed["bad"]
    for k in range(3):
        json.loads((d / "runs" / f"k{k}.json").read_text())  # complete, valid files
    assert not (d / "runs" / "bad.json").exists()
    assert not list((d / "runs").glob("*.part"))
    # in this process too, a failing run is reported; a study whose every run fails is an error
    rep1 = execute([RunSpec("ok", f"{mod}:_die_once", {"k": 5, "marker": "x"}), RunSpec("bad", f"{mod}:_raise", {})],
                   tmp_path / "ex1", workers=1)
    assert rep1.results == {"ok": {"value": 10}} and list(rep1.failed) == ["bad"]
    from ins_fg.study import StudyError

    with pytest.raises(StudyError, match="every run failed.*this run is broken"):
        execute([RunSpec("bad", f"{mod}:_raise", {})], tmp_path / "ex2", workers=1)


# ----------------------------------------------------------------------------- bad input
@pytest.mark.parametrize("args,needle", [
    (["--ins", "gimbal"], "ins.type"),
    (["--ins", "esg"], "gyro.model"),  # the ESG INS needs electrostatic rotors
    (["--gyro", "nosuch"], "gyro.preset"),
    (["--accel", "nosuch"], "accel.preset"),
    (["--workers", "0"], "--workers"),
    (["--intervals", "1h,zz"], "duration"),
    (["--scheduler", "nonsense"], "--scheduler"),
])
def test_bad_study_input_is_one_clear_line_and_exit_2(tmp_path, capsys, args, needle):
    rc = main(["study", "reset-interval", "default", "--hours", "1", "--rate", "5", "--runs", "1", "-q",
               "-o", str(tmp_path / "s"), *args])
    err = capsys.readouterr().err
    assert rc == 2 and needle in err and err.startswith("ins-fg study: error:"), err
    assert not (tmp_path / "s" / "study.json").exists()


def test_a_failed_run_is_reported_in_a_valid_study_json_and_redone_on_resume(tmp_path, monkeypatch, capsys):
    import ins_fg.study.runs as runs

    real = runs.reset_interval_run

    def flaky(params):
        if params["overrides"]["scenario.seed"] == seeds[1]:
            raise MemoryError("simulated: the run ran out of memory")
        return real(params)

    from ins_fg.study.executor import seed_for

    seeds = [seed_for(0, r) for r in range(2)]
    monkeypatch.setattr(runs, "reset_interval_run", flaky)
    d = tmp_path / "ri"
    args = ["study", "reset-interval", "default", "--hours", "1", "--rate", "5", "--runs", "2", "--intervals", "0.5h",
            "-q", "-o", str(d)]
    assert main(args) == 1
    assert "1 run(s) failed" in capsys.readouterr().err
    data = json.loads((d / "study.json").read_text())
    assert data["complete"] is False and [f["run_id"] for f in data["execution"]["failed"]] == ["ri-r1"]
    assert "out of memory" in data["execution"]["failed"][0]["error"]
    assert all(r["runs"] == 1 for r in data["results"])
    monkeypatch.setattr(runs, "reset_interval_run", real)
    assert main(args) == 0
    data = json.loads((d / "study.json").read_text())
    assert data["complete"] is True and data["execution"]["executed"] == 1 and data["execution"]["reused"] == 1
    assert all(r["runs"] == 2 for r in data["results"])
