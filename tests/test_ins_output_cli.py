"""INS-output smoothing from the CLI and through ins_fg.smooth: the log picks its path, the solution
file and summary hold what docs/ins_output_smoothing.md promises, and a contradiction gets one line."""
import json
import subprocess
import sys

import pytest
from helpers import scenario

import ins_fg
from ins_fg.io.mcap_log import read_log
from ins_fg.simulate import simulate


@pytest.fixture(scope="module")
def platform_log(tmp_path_factory):
    p = tmp_path_factory.mktemp("cli_io") / "sa.mcap"
    simulate(scenario(voyage={"duration_h": 8.0, "route": [[45.0, -30.0], [46.0, -20.0]], "speed_kn": 15.0},
                      ins={"type": "semi_analytic", "rate_hz": 1.0, "nav_rate_hz": 0.1},
                      gyro={"model": "floated", "bias_sigma_degph": 0.007}, accel={"bias_sigma_ug": 30.0},
                      fixes={"enabled": True, "interval_h": 2.0, "sigma_m": 30.0},
                      reset={"at_fixes": True, "gate_m": 1e6}), p)
    return p


def run(*args):
    return subprocess.run([sys.executable, "-m", "ins_fg", *args], capture_output=True, text=True, timeout=300)


def test_cli_smooths_a_platform_log(platform_log, tmp_path):
    out, summ = tmp_path / "sol.mcap", tmp_path / "s.json"
    r = run("smooth", str(platform_log), "-o", str(out), "--summary", str(summ), "--node-interval", "120s")
    assert r.returncode == 0, r.stderr
    assert "converged" in r.stdout and "fit ok" in r.stdout
    s = json.loads(summ.read_text())
    assert s["problem"] == "ins_output" and s["ins_type"] == "semi_analytic" and s["node_interval_s"] == 120.0
    assert "gyro_const_z_degph" in s["parameters"] and s["resets"]["n"] == 4
    back = read_log(out, with_imu=False)
    assert "/solution/nav" in back.nav and len(back.json_topics["/solution/ins_errors"]) == s["nodes"]


def test_python_api_takes_the_same_path(platform_log):
    sol = ins_fg.smooth(str(platform_log), ins_fg.SmootherConfig(ins_output={"node_interval_s": 300.0}))
    assert sol.summary["problem"] == "ins_output" and sol.summary["node_interval_s"] == 300.0


def test_contradictions_get_one_line(platform_log, tmp_path):
    r = run("smooth", str(platform_log), "-o", str(tmp_path / "x.mcap"), "--problem", "raw-imu")
    assert r.returncode == 2 and "needs the INS-output path" in r.stderr and "Traceback" not in r.stderr
    r = run("smooth", str(platform_log), "-o", str(tmp_path / "x.mcap"), "--ins", "analytic")
    assert r.returncode == 2 and "scenario says its INS is semi_analytic" in r.stderr
    assert not (tmp_path / "x.mcap").exists()
