"""Month-long logs: time-range reads, the streamed fixed-lag smoother and its checkpoints.

A 2 h, 10 Hz voyage with fixes every 30 min, log and heading, smoothed in 50 min windows with a
20 min lag (four windows): the streamed smoother (which reads the log window by window) against
the in-memory fixed-lag and batch smoothers, and a run stopped after its second window and
resumed from its checkpoint against an uninterrupted one.
"""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from helpers import node_errors, scenario

from ins_fg.cli import main
from ins_fg.io.mcap_log import read_log
from ins_fg.simulate import simulate
from ins_fg.smoother import SmootherConfig, SmootherError, smooth
from ins_fg.smoothing import streaming

SEA = {"roll_amp_deg": 5.0, "pitch_amp_deg": 2.0, "yaw_amp_deg": 1.0, "heave_amp_m": 1.0}
CFG = dict(method="fixed-lag", window_s=3000.0, lag_s=1200.0, node_interval_s=30.0)
ARRAYS = ("t_s", "r_e_m", "v_e_mps", "C_eb", "pos_sigma_ned_m", "vel_sigma_ned_mps", "rpy_sigma_deg",
          "gyro_bias_degph", "accel_bias_ug", "current_ned_mps", "log_scale_ppm")


@pytest.fixture(scope="module")
def voyage(tmp_path_factory):
    path = tmp_path_factory.mktemp("stream") / "v2h.mcap"
    sc = scenario(voyage={"duration_h": 2.0, "route": [[45.0, -30.0], [45.5, -22.0]], "speed_kn": 15.0}, sea=SEA,
                  ins={"rate_hz": 10.0}, gyro={"preset": "nav_rlg"}, accel={"preset": "nav_rlg"},
                  fixes={"interval_h": 0.5, "sigma_m": 10.0}, log={"enabled": True}, heading={"enabled": True})
    simulate(sc, path)
    return path


@pytest.fixture(scope="module")
def streamed(voyage):
    return smooth(str(voyage), SmootherConfig(**CFG))


def test_a_time_range_read_is_the_slice_of_the_full_read(voyage):
    full = read_log(voyage)
    part = read_log(voyage, time_range_s=(1800.0, 3600.0))
    m = (full.imu_t_ns > 1800e9) & (full.imu_t_ns <= 3600e9)
    assert np.array_equal(part.imu_t_ns, full.imu_t_ns[m])
    assert np.array_equal(part.imu_dtheta_rad, full.imu_dtheta_rad[m])
    assert np.array_equal(part.imu_dv_mps, full.imu_dv_mps[m])
    for topic in ("/log", "/heading"):
        want = [r for r in full.json_topics[topic] if 1800.0 <= r["t_s"] <= 3600.0]
        assert part.json_topics[topic] == want
    np.testing.assert_array_equal(part.fixes["t_s"], [1800.0, 3600.0])
    assert np.all((part.nav["/ins/nav"].t_s >= 1800.0) & (part.nav["/ins/nav"].t_s <= 3600.0))


def test_streamed_fixed_lag_against_batch_smoothing(voyage, streamed):
    log = read_log(voyage)
    batch = smooth(log, SmootherConfig(node_interval_s=30.0))
    s = streamed.summary
    assert s["fixed_lag"]["streamed"] and s["fixed_lag"]["windows"] == 4
    assert s["fixed_lag"]["max_window_nodes"] <= 3000 / 30 + 3
    np.testing.assert_array_equal(streamed.t_s, batch.t_s)
    # every measurement is counted once, in the window that made its node final
    for topic in ("/fix", "/log", "/heading"):
        a, b = s["measurements"][topic], batch.summary["measurements"][topic]
        assert a["used"] + a["rejected"] == b["used"] + b["rejected"], topic
    assert s["measurements"]["/imu"]["used"] == batch.summary["measurements"]["/imu"]["used"]
    # the nodes the first window made final (t < 1801 s) are the batch solution of its data
    first = smooth(read_log(voyage, time_range_s=(-1e9, 3001.0)), SmootherConfig(node_interval_s=30.0))
    n = int(np.searchsorted(streamed.t_s, 1801.0))
    assert np.all(np.abs(streamed.r_e_m[:n] - first.r_e_m[:n]).max(axis=1) < 0.02 * first.pos_sigma_ned_m[:n].min(axis=1))
    np.testing.assert_allclose(streamed.pos_sigma_ned_m[:n], first.pos_sigma_ned_m[:n], rtol=0.01)
    e, i2, _ = node_errors(streamed, log)
    eb, _, _ = node_errors(batch, log)
    rms, rms_b = (float(np.sqrt(np.mean(x[:, 0] ** 2 + x[:, 1] ** 2))) for x in (e, eb))
    assert rms <= 1.5 * rms_b
    z = e[:, :2] / streamed.pos_sigma_ned_m[i2, :2]
    assert np.mean(np.abs(z) < 3.0) >= 0.9
    assert s["converged"] and s["fit"]["ok"]


def test_one_streamed_window_is_the_batch_solution_bit_for_bit(voyage):
    one = smooth(str(voyage), SmootherConfig(**dict(CFG, window_s=36000.0)))
    batch = smooth(read_log(voyage), SmootherConfig(node_interval_s=30.0))
    assert one.summary["fixed_lag"]["windows"] == 1
    for k in ARRAYS:
        np.testing.assert_array_equal(getattr(one, k), getattr(batch, k), err_msg=k)


def test_a_stopped_run_resumes_from_its_checkpoint(voyage, streamed, tmp_path, monkeypatch):
    cdir = tmp_path / "ckpt"
    cfg = SmootherConfig(**CFG, checkpoint_dir=str(cdir))
    saved = streaming._save_state
    calls = []

    def save_then_stop(d, state):
        saved(d, state)
        calls.append(state["window"])
        if len(calls) == 2:
            raise KeyboardInterrupt  # as Ctrl-C after the second window

    monkeypatch.setattr(streaming, "_save_state", save_then_stop)
    with pytest.raises(KeyboardInterrupt):
        smooth(str(voyage), cfg)
    monkeypatch.setattr(streaming, "_save_state", saved)
    assert sorted(p.name for p in cdir.iterdir() if p.suffix == ".npz") == ["window_000000.npz", "window_000001.npz"]
    done = []
    resumed = streaming.smooth_raw_imu_stream(voyage, cfg, 0.0, on_window=lambda w, info: done.append(w))
    assert done == [2, 3]  # only the windows not yet stored were run
    for k in ARRAYS:
        np.testing.assert_allclose(getattr(resumed, k), getattr(streamed, k), rtol=1e-9, atol=1e-12, err_msg=k)
    for k in ("measurements", "rejected", "iterations", "fit", "parameters"):
        assert resumed.summary[k] == streamed.summary[k], k


def test_a_checkpoint_of_other_settings_is_refused(voyage, tmp_path, monkeypatch):
    cdir = tmp_path / "ckpt"
    saved = streaming._save_state

    def save_then_stop(d, state):
        saved(d, state)
        raise KeyboardInterrupt

    monkeypatch.setattr(streaming, "_save_state", save_then_stop)
    with pytest.raises(KeyboardInterrupt):
        smooth(str(voyage), SmootherConfig(**CFG, checkpoint_dir=str(cdir)))
    monkeypatch.setattr(streaming, "_save_state", saved)
    with pytest.raises(SmootherError, match="another log or other smoother settings"):
        smooth(str(voyage), SmootherConfig(**dict(CFG, lag_s=1800.0), checkpoint_dir=str(cdir)))


def test_cli_checkpoint_needs_fixed_lag(voyage, tmp_path, capsys):
    out = tmp_path / "sol.mcap"
    assert main(["smooth", str(voyage), "-o", str(out), "--checkpoint", str(tmp_path / "c")]) == 2
    assert "fixed-lag" in capsys.readouterr().err and not out.exists()


def test_sigterm_then_resume_from_the_command_line(voyage, streamed, tmp_path):
    """``ins-fg smooth --checkpoint DIR`` stopped by SIGTERM after its first window: it exits 143
    with no partial file, and the same command started again finishes with the solution of an
    uninterrupted run."""
    import signal
    import subprocess
    import sys
    import time
    from pathlib import Path

    cdir, out = tmp_path / "ckpt", tmp_path / "sol.mcap"
    cmd = [sys.executable, "-m", "ins_fg", "smooth", str(voyage), "-o", str(out), "--method", "fixed-lag",
           "--window", "3000s", "--lag", "1200s", "--node-interval", "30s", "--checkpoint", str(cdir)]
    root = str(Path(__file__).resolve().parent.parent)
    env = {**__import__("os").environ, "PYTHONPATH": root}
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env, cwd=root)
    t0 = time.time()
    while not (cdir / "state.pkl").exists() and proc.poll() is None and time.time() - t0 < 300:
        time.sleep(0.05)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=300)
    assert proc.returncode == 143, err.decode()
    assert not out.exists() and not [p for p in tmp_path.rglob("*.part")]
    assert (cdir / "state.pkl").exists()
    done = subprocess.run(cmd, capture_output=True, env=env, cwd=root, timeout=600)
    assert done.returncode == 0, done.stderr.decode()
    nav = read_log(out).nav["/solution/nav"]
    lat, lon, h, _, _ = streamed.geodetic()
    np.testing.assert_allclose(nav.t_s, streamed.t_s, atol=1e-9)
    np.testing.assert_allclose(nav.lat_deg, lat, rtol=0, atol=1e-9)
    np.testing.assert_allclose(nav.lon_deg, lon, rtol=0, atol=1e-9)
    np.testing.assert_allclose(nav.height_m, h, rtol=0, atol=1e-6)


def test_iter_imu_gives_the_record_span_by_span(voyage):
    from ins_fg.io.mcap_log import iter_imu

    full = read_log(voyage, topics=["/imu"])
    parts = list(iter_imu(voyage, 1000.0))
    assert len(parts) == 8  # 7200 s in spans of 1000 s
    t = np.concatenate([p[0] for p in parts])
    assert np.array_equal(t, full.imu_t_ns)
    assert np.array_equal(np.concatenate([p[1] for p in parts]), full.imu_dtheta_rad)
    assert np.array_equal(np.concatenate([p[2] for p in parts]), full.imu_dv_mps)
    assert all(p[0][-1] - p[0][0] < 1000e9 for p in parts)


@pytest.mark.parametrize("span_s", [2000.0, 5000.0])
def test_a_read_ahead_range_is_read_log_of_that_range(voyage, span_s):
    """The streamed smoother's windows are sliced from longer reads: each equals ``read_log`` of
    its own range, and the log's summary is read once per held span, not once per window."""
    from helpers import assert_same_log

    topics = list(streaming.STREAM_TOPICS)
    ahead = streaming.ReadAhead(voyage, topics, span_s)
    reads = []
    orig = streaming.read_log
    for lo in np.arange(-1.0, 7000.0, 700.0):
        rng = (float(lo), float(lo) + 1234.5)
        streaming.read_log = lambda *a, **k: reads.append(k["time_range_s"]) or orig(*a, **k)
        try:
            got = ahead.read(rng)
        finally:
            streaming.read_log = orig
        want = read_log(voyage, topics=topics, time_range_s=rng)
        assert_same_log(got, want)
        assert got.start_ns == want.start_ns and got.warnings == want.warnings
        assert sorted(got.log_time_ns) == sorted(want.log_time_ns)
        for k in want.log_time_ns:
            np.testing.assert_array_equal(got.log_time_ns[k], want.log_time_ns[k], err_msg=k)
    assert len(reads) == (6 if span_s == 2000.0 else 2)  # 11 ranges: two to a held span of 2000 s, 6 and 5 to 5000 s


def test_a_fault_in_a_window_overlap_is_counted_once(voyage, monkeypatch):
    """The windows overlap by the lag (window 1 starts at 1800 s, window 0 ends at 3000 s), so
    both check a frozen IMU run at 2000-2005 s: it is one event and 50 samples in the summary,
    as in the batch, not 100."""
    real = streaming.check_log
    seen = []

    def freeze(sub, **kw):
        t = np.asarray(sub.imu_t_ns)
        m = (t > 2000e9) & (t <= 2005e9)
        if m.any():
            seen.append(int(m.sum()))
            th, dv = np.array(sub.imu_dtheta_rad, float), np.array(sub.imu_dv_mps, float)
            i0 = int(np.argmax(m))
            th[m], dv[m] = th[i0 - 1], dv[i0 - 1]
            sub = dataclasses.replace(sub, imu_dtheta_rad=th, imu_dv_mps=dv)
        return real(sub, **kw)

    monkeypatch.setattr(streaming, "check_log", freeze)
    s = smooth(str(voyage), SmootherConfig(**CFG)).summary
    assert seen == [50, 50]  # two windows saw the run
    assert s["log_checks"]["imu_frozen"] == 50
    assert [(r["t_s"], r["n"]) for r in s["rejected"] if r["topic"] == "/imu"] == [(pytest.approx(2000.1), 50)]
    assert s["measurements"]["/imu"]["rejected"] == 50
