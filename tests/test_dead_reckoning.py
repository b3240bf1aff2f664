"""Dead reckoning from heading and log (ins_fg.smoothing.dead_reckoning) on synthetic logs."""
import numpy as np
import pytest

from ins_fg import earth, frames
from ins_fg.io.mcap_log import LogWriter, read_log
from ins_fg.smoothing.dead_reckoning import (DeadReckoningError, aid_span, dead_reckoning_between_fixes,
                                             dead_reckoning_nav_log, dead_reckoning_track, split_fixes)
from ins_fg.units import DEG


def _aids(path, heading_deg, speed_mps, t_end=1000.0, fixes=None):
    t = np.arange(0.0, t_end + 1e-9, 0.5)
    h = np.broadcast_to(np.asarray(heading_deg, float), t.shape)
    u = np.broadcast_to(np.asarray(speed_mps, float), t.shape)
    with LogWriter(path, 1_406_851_200 * 10**9) as w:
        w.write_json("/heading", "ins_fg.Heading", (t * 1e9).astype(np.int64),
                     [{"t_s": float(a), "kind": "gyrocompass", "heading_deg": float(b), "sigma_deg": 0.5}
                      for a, b in zip(t, h)])
        w.write_json("/log", "ins_fg.LogSpeed", (t * 1e9).astype(np.int64),
                     [{"t_s": float(a), "kind": "em", "vel_fwd_mps": float(b), "vel_stbd_mps": None, "sigma_mps": 0.1}
                      for a, b in zip(t, u)])
        if fixes is not None:
            ft, la, lo = fixes
            w.write_fixes("/fix", (np.asarray(ft) * 1e9).astype(np.int64), la, lo, 0 * np.asarray(ft),
                          np.tile(np.diag([4.0, 4.0, 100.0]), (len(ft), 1, 1)), "gnss")
    return read_log(path)


def test_straight_track_distance_and_bearing(tmp_path):
    log = _aids(tmp_path / "a.mcap", 45.0, 5.0)
    t = np.arange(0.0, 1000.0 + 1e-9, 1.0)
    lat, lon, v, psi = dead_reckoning_track(log, t, -22.0, -17.0)
    np.testing.assert_allclose(v[:, :2], 5.0 * np.sqrt(0.5), atol=1e-12)
    r = frames.ecef_from_lla(lat * DEG, lon * DEG, 0 * lat)
    ned = frames.error_ned_m(r[-1:], r[:1])[0]
    assert np.hypot(ned[0], ned[1]) == pytest.approx(5000.0, rel=1e-4)        # a rhumb line of 5 km
    assert np.degrees(np.arctan2(ned[1], ned[0])) == pytest.approx(45.0, abs=0.05)
    # north-south: exact through the meridian radius
    log2 = _aids(tmp_path / "b.mcap", 0.0, 5.0)
    lat2, lon2, _, _ = dead_reckoning_track(log2, t, -22.0, -17.0)
    R_N, _ = earth.radii_of_curvature(np.radians(-22.0 + 0.5 * (lat2[-1] + 22.0)))
    assert (lat2[-1] + 22.0) * DEG * R_N == pytest.approx(5000.0, rel=1e-6) and np.all(lon2 == -17.0)


def test_heading_wraps_through_north(tmp_path):
    t = np.arange(0.0, 100.0 + 1e-9, 0.5)
    log = _aids(tmp_path / "w.mcap", np.where(t < 50.0, 359.0, 1.0), 5.0, t_end=100.0)
    _, _, v, _ = dead_reckoning_track(log, np.array([49.75]), -22.0, -17.0)
    assert v[0, 0] == pytest.approx(5.0, rel=1e-3) and abs(v[0, 1]) < 0.1     # interpolated via 0, not 180


def test_between_fixes_restarts_at_each_fix(tmp_path):
    # the ship runs at 5 m/s north but its log reads 4 m/s: the dead reckoning falls 1 m/s behind
    t = np.arange(0.0, 1000.0 + 1e-9, 1.0)
    true_lat = -22.0 + np.degrees(5.0 * t / earth.radii_of_curvature(np.radians(-22.0))[0])
    ft = np.array([0.0, 300.0, 600.0])
    log = _aids(tmp_path / "f.mcap", 0.0, 4.0, fixes=(ft, np.interp(ft, t, true_lat), np.full(3, -17.0)))
    te = np.array([0.0, 100.0, 300.0, 450.0, 900.0])
    lat, lon = dead_reckoning_between_fixes(log, te, ft, np.interp(ft, t, true_lat), np.full(3, -17.0))
    err = (np.interp(te, t, true_lat) - lat) * DEG * earth.radii_of_curvature(np.radians(-22.0))[0]
    np.testing.assert_allclose(err, [0.0, 100.0, 0.0, 150.0, 300.0], atol=0.05)
    with pytest.raises(DeadReckoningError, match="before the first fix"):
        dead_reckoning_between_fixes(log, np.array([-1.0]), ft, ft, ft)


def test_split_fixes():
    t = np.arange(0.0, 600.0, 1.0)
    kept, held = split_fixes(t, 120.0)
    assert list(held[:3]) == [1, 3, 5] and len(held) == 300
    assert list(t[kept]) == [0.0, 120.0, 240.0, 360.0, 480.0]
    assert not set(kept) & set(held)
    kept, held = split_fixes(t, 120.0, 10.0, 100.0)
    assert list(t[kept]) == [10.0] and t[held].min() == 11.0 and t[held].max() == 99.0
    with pytest.raises(DeadReckoningError, match="keep_every_s"):
        split_fixes(t, 0.0)


def test_nav_log_and_span(tmp_path):
    log = _aids(tmp_path / "n.mcap", 90.0, 5.0, t_end=200.0)
    assert aid_span(log) == (0.0, 200.0)
    out = dead_reckoning_nav_log(log, tmp_path / "dr.mcap", 10.0, 110.0, -22.0, -17.0)
    dl = read_log(out)
    nav = dl.nav["/ins/nav"]
    assert len(nav) == 101 and nav.t_s[0] == pytest.approx(10.0) and dl.start_ns == log.start_ns
    np.testing.assert_allclose(nav.rpy_deg[:, 2], 90.0)
    np.testing.assert_allclose(nav.vel_ned_mps[:, 1], 5.0)
    assert len(dl.json_topics["/log"]) == len(log.json_topics["/log"])
    with pytest.raises(DeadReckoningError, match="outside the span"):
        dead_reckoning_nav_log(log, tmp_path / "x.mcap", 10.0, 300.0, -22.0, -17.0)
    assert not (tmp_path / "x.mcap").exists()
