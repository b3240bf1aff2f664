"""The /imu record held at the log's own precision (``read_log(..., compact_imu=True)``): int32
counts read as the same float64 increments, and a batch smooth of it equal to the float one bit for
bit, gaps included; super-sampling and preintegration range by range equal to whole-record ones."""
from __future__ import annotations

import copy

import numpy as np
import pytest

from helpers import scenario

from factors import earth_imu as fimu
from ins_fg.io.mcap_log import LogWriter, QuantizedArray, encode_imu_block, iter_imu, read_log
from ins_fg.simulate import simulate
from ins_fg.smoother import INPUT_TOPICS, SmootherConfig, smooth
from ins_fg.smoothing import raw_imu

SEA = {"roll_amp_deg": 5.0, "pitch_amp_deg": 2.0, "yaw_amp_deg": 1.0, "heave_amp_m": 1.0}


@pytest.fixture(scope="module")
def voyage(tmp_path_factory):
    """30 min at 20 Hz with sea state, fixes every 10 min, EM log and gyrocompass."""
    path = tmp_path_factory.mktemp("compact") / "v.mcap"
    simulate(scenario(voyage={"duration_h": 0.5, "route": [[45.0, -30.0], [45.05, -29.5]], "speed_kn": 12.0},
                      sea=SEA, ins={"rate_hz": 20.0}, gyro={"preset": "nav_rlg"}, accel={"preset": "nav_rlg"},
                      fixes={"interval_h": 1.0 / 6.0, "sigma_m": 10.0}, log={"enabled": True},
                      heading={"enabled": True}), path)
    return path


def _same_solution(a, b) -> None:
    for k in ("t_s", "r_e_m", "v_e_mps", "C_eb", "pos_sigma_ned_m", "gyro_bias_degph", "accel_bias_ug"):
        np.testing.assert_array_equal(getattr(a, k), getattr(b, k), err_msg=k)


def test_compact_read_gives_the_float_values_in_half_the_memory(voyage):
    f = read_log(voyage, topics=list(INPUT_TOPICS))
    c = read_log(voyage, topics=list(INPUT_TOPICS), compact_imu=True)
    for name in ("imu_dtheta_rad", "imu_dv_mps"):
        x, q = getattr(f, name), getattr(c, name)
        assert isinstance(q, QuantizedArray) and q.counts.dtype == np.int32
        assert q.nbytes * 2 == x.nbytes and q.shape == x.shape and len(q) == len(x) and q.dtype == x.dtype
        np.testing.assert_array_equal(np.asarray(q), x)
        np.testing.assert_array_equal(q[100:2000], x[100:2000])
        np.testing.assert_array_equal(q[:, 1], x[:, 1])
        np.testing.assert_array_equal(q[[5, 3, 77]], x[[5, 3, 77]])
        np.testing.assert_array_equal(q[17], x[17])
        assert q[17, 2] == x[17, 2]
        np.testing.assert_array_equal(q * 2.0 - x, x)          # arithmetic reads the float values
        np.testing.assert_array_equal(np.isfinite(q), np.isfinite(x))
        np.testing.assert_allclose(q.sum(axis=0), x.sum(axis=0), rtol=1e-12, atol=1e-15)
        np.testing.assert_array_equal(q.mean(axis=0), x.mean(axis=0))
        np.testing.assert_array_equal(np.asarray(q.rows(10, 50)), x[10:50])
        keep = np.arange(len(x)) % 3 != 0
        np.testing.assert_array_equal(np.asarray(q.take(keep)), x[keep])
    np.testing.assert_array_equal(c.imu_t_ns, f.imu_t_ns)
    # a time range reads the same span either way
    fr = read_log(voyage, topics=["/imu"], time_range_s=(600.0, 1200.0))
    cr = read_log(voyage, topics=["/imu"], time_range_s=(600.0, 1200.0), compact_imu=True)
    np.testing.assert_array_equal(cr.imu_t_ns, fr.imu_t_ns)
    np.testing.assert_array_equal(np.asarray(cr.imu_dv_mps), fr.imu_dv_mps)
    spans = list(iter_imu(voyage, 700.0, compact_imu=True))
    assert all(isinstance(s[1], QuantizedArray) for s in spans)
    np.testing.assert_array_equal(np.concatenate([np.asarray(s[2]) for s in spans]), f.imu_dv_mps)


def test_row_factors_scale_what_is_read():
    counts = np.arange(60, dtype=np.int32).reshape(20, 3) - 30
    q = QuantizedArray(counts, 1e-8).with_row_factors(np.array([4, 11]), np.array([2.5, 3.0]))
    ref = counts * 1e-8
    ref[4] *= 2.5
    ref[11] *= 3.0
    np.testing.assert_array_equal(np.asarray(q), ref)
    np.testing.assert_array_equal(q[3:12], ref[3:12])
    np.testing.assert_array_equal(q[::2], ref[::2])
    np.testing.assert_array_equal(q[:, 0], ref[:, 0])
    np.testing.assert_array_equal(q[11], ref[11])
    np.testing.assert_array_equal(np.asarray(q.rows(4, 15)), ref[4:15])
    keep = np.ones(20, bool)
    keep[[0, 5]] = False
    np.testing.assert_array_equal(np.asarray(q.take(keep)), ref[keep])
    with pytest.raises(ValueError, match="already"):
        q.with_row_factors(np.array([1]), np.array([2.0]))


def test_batch_smooth_of_the_compact_record_is_the_float_one(voyage):
    f = read_log(voyage, topics=list(INPUT_TOPICS))
    c = read_log(voyage, topics=list(INPUT_TOPICS), compact_imu=True)
    _same_solution(smooth(c), smooth(f))
    # a 2 s gap: the sample after it is scaled (a row factor) and the result is the same again
    keep = np.ones(len(f.imu_t_ns), bool)
    keep[20000:20040] = False
    fg, cg = copy.copy(f), copy.copy(c)
    fg.imu_t_ns, fg.imu_dtheta_rad, fg.imu_dv_mps = f.imu_t_ns[keep], f.imu_dtheta_rad[keep], f.imu_dv_mps[keep]
    cg.imu_t_ns, cg.imu_dtheta_rad, cg.imu_dv_mps = c.imu_t_ns[keep], c.imu_dtheta_rad.take(keep), c.imu_dv_mps.take(keep)
    a, b = smooth(cg), smooth(fg)
    assert len(a.summary["imu_gaps"]) == 1
    _same_solution(a, b)
    # and the compact log was not changed by it
    np.testing.assert_array_equal(np.asarray(c.imu_dtheta_rad), f.imu_dtheta_rad)


def test_preintegration_range_by_range_equals_the_whole_record(voyage, monkeypatch):
    log = read_log(voyage, topics=list(INPUT_TOPICS), compact_imu=True)
    cfg, _ = raw_imu.fill_imu_defaults(SmootherConfig(), log)
    whole = raw_imu.prepare(log, cfg)
    monkeypatch.setattr(raw_imu, "PREINTEGRATE_SPAN", 5000)   # about 25 node intervals at a time
    monkeypatch.setattr(fimu, "SUPERSAMPLE_SPAN", 777)        # and spans that cut the intervals
    parts = raw_imu.prepare(log, cfg)
    for k in ("dt_s", "dR", "dP_m", "dV_mps", "H_bias", "cov"):
        np.testing.assert_array_equal(getattr(parts.pre, k), getattr(whole.pre, k), err_msg=k)
    np.testing.assert_array_equal(parts.mean_input, whole.mean_input)
    # supersample of a QuantizedArray span by span = of the float array in one piece
    starts = np.arange(0, 20000, 7)
    ends = np.minimum(starts + 7, 20000)
    a = fimu.supersample(log.imu_dtheta_rad, log.imu_dv_mps, starts, ends)
    b = fimu.supersample(np.asarray(log.imu_dtheta_rad), np.asarray(log.imu_dv_mps), starts, ends)
    np.testing.assert_array_equal(a[0], b[0])
    np.testing.assert_array_equal(a[1], b[1])


def test_blocks_with_other_quanta_are_read_as_floats(tmp_path):
    """The compact storage takes the first block's quanta; a block with others turns it to float64."""
    path = tmp_path / "q.mcap"
    t = np.arange(1, 41, dtype=np.int64) * 50_000_000
    rng = np.random.default_rng(5)
    cth, cdv = rng.integers(-10**6, 10**6, (40, 3)), rng.integers(-10**7, 10**7, (40, 3))
    with LogWriter(path, 1_700_000_000_000_000_000) as w:
        w.write_imu(t[:20], cth[:20], cdv[:20])
        w._put("/imu", "ins_fg.ImuBlock", int(t[20]), encode_imu_block(t[20:], cth[20:], cdv[20:], 2e-10, 1e-8))
    c = read_log(path, compact_imu=True)
    f = read_log(path)
    assert isinstance(c.imu_dtheta_rad, np.ndarray) and c.imu_dtheta_rad.dtype == float
    np.testing.assert_array_equal(c.imu_dtheta_rad, f.imu_dtheta_rad)
    np.testing.assert_array_equal(c.imu_dtheta_rad[20:], cth[20:] * 2e-10)
    np.testing.assert_array_equal(c.imu_dv_mps, cdv * 1e-8)
