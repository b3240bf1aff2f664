"""The KITTI drive of the gtsam wheel, smoothed by ins-fg and by GTSAM's own example
(gtsam/examples/IMUKittiExampleGPS.py, patched at run time: CHOLESKY -> QR), on the example's
default split: the first fix, then every 10th used, the other nine withheld.

Measured here (benchmarks/bench_kitti.py): GTSAM's example 0.769 m held-out horizontal RMS
(max 2.67 m), ins-fg 0.722 m (max 2.70 m), every fix used, fit 0.83 per degree of freedom. The
test runs both and asserts that ins-fg is at least as accurate as the example, and that the
example's figure is the one above (so the bound cannot drift with it unnoticed).
"""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

from ins_fg.smoother import SmootherConfig, SmootherError, fill_imu_defaults, forward_filter, prepare, smooth
from ins_fg.smoothing.raw_imu import Layout

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "benchmarks"))
import bench_kitti as bk  # noqa: E402

GTSAM_RMS_M = 0.769
"""GTSAM's example, QR, every 10th fix: held-out horizontal RMS, m (0.7686 on these machines)."""


@pytest.fixture(scope="module")
def kitti(tmp_path_factory):
    log, _ = bk.kitti_log(tmp_path_factory.mktemp("kitti"))
    return log


@pytest.fixture(scope="module")
def cfg():
    return SmootherConfig.load(str(bk.CONFIG))


@pytest.fixture(scope="module")
def sol10(kitti, cfg):
    return smooth(bk.with_fixes(kitti, bk.split(len(kitti.fixes["t_s"]), 10)[0]), cfg)


def test_ins_fg_is_at_least_as_accurate_as_gtsams_example_on_kitti(kitti, sol10):
    used, held = bk.split(len(kitti.fixes["t_s"]), 10)
    assert used.sum() == 47 and held.sum() == 422
    g = bk.run_gtsam(10, repeat=1)
    assert g["held_out"] == 422 and g["rms_m"] == pytest.approx(GTSAM_RMS_M, abs=0.01)
    sol = sol10
    e = bk.score_ins_fg(sol, kitti, held)
    rms = float(np.sqrt(np.mean(e**2)))
    s = sol.summary
    assert rms <= g["rms_m"], f"ins-fg {rms:.3f} m against GTSAM's example {g['rms_m']:.3f} m"
    assert s["converged"] and s["measurements"]["/fix"]["rejected"] == 0
    assert s["fit"]["ok"] and s["fit"]["cost_per_dof"] < 2.0
    assert "height" not in s["fit"]["by_topic"] and "sea_surface_height_m" not in s["parameters"]


def test_a_land_vehicle_has_no_sea_level_aid_and_a_bad_height_reference_is_refused(kitti, cfg):
    used, _ = bk.split(len(kitti.fixes["t_s"]), 10)
    lg = bk.with_fixes(kitti, used)
    c, _ = fill_imu_defaults(cfg, lg)
    p = prepare(lg, c)
    assert p.heightm["topic"] == "none" and len(p.heightm["node"]) == 0
    ship = prepare(lg, SmootherConfig(**{**c.__dict__, "height_reference": "sea_level"}))
    assert ship.heightm["topic"] == "sea_level" and len(ship.heightm["node"]) == len(ship.node_t)
    with pytest.raises(SmootherError, match="smoother.height_reference = 'ground'"):
        SmootherConfig(height_reference="ground")


def test_the_forward_filter_takes_the_vertical_back_after_it_has_gone_wrong(kitti, cfg):
    """The log as import-csv wrote it before it dropped the samples before KITTI's 1.9 s pause: its
    first sample holds one rate over the pause, which the smoother takes as one 10 ms interval, so
    the vertical velocity starts 19 m/s wrong and the first vertical innovations fail the test.
    Without a height reference nothing but the fixes can bring the vertical channel back, so after
    two refusals in a row the filter, not the fixes, is taken to be wrong (as for the horizontal);
    before, every later vertical fix was refused."""
    import dataclasses

    rows = np.loadtxt(bk.KITTI_IMU, skiprows=1)
    frd = np.array([1.0, -1.0, -1.0])
    dt_pause = rows[1, 0] - rows[0, 0]
    t_first_ns = kitti.imu_t_ns[0] - int(round((rows[2, 0] - rows[1, 0]) * 1e9))
    lg = dataclasses.replace(bk.with_fixes(kitti, bk.split(len(kitti.fixes["t_s"]), 10)[0]),
                             imu_t_ns=np.r_[t_first_ns, kitti.imu_t_ns],
                             imu_dtheta_rad=np.vstack([rows[1, 5:8] * frd * dt_pause, kitti.imu_dtheta_rad]),
                             imu_dv_mps=np.vstack([rows[1, 2:5] * frd * dt_pause, kitti.imu_dv_mps]))
    c, _ = fill_imu_defaults(cfg, lg)
    p = prepare(lg, c)
    f = forward_filter(p, Layout(p), c)
    refused = ~f["fix_v_ok"]
    # the second fix's vertical is refused (chi-square 82), the third's too (71) and then taken
    # (before: 18 of 47 refused, and the height 8 km off)
    assert refused[1] and refused.sum() == 1 and f["vertical_reinitialised_at"] == [2]
    k = p.fixes["node"]
    h_err = np.abs(np.linalg.norm(f["x"].r[k], axis=1) - np.linalg.norm(p.fixes["r_e"], axis=1))
    assert h_err[2:].max() < 0.5


def test_a_moving_start_across_a_turn_points_the_car_by_its_gyros_not_by_the_chord(kitti, cfg, sol10):
    """With every 20th fix the start comes from fixes 1 and 20, 19 s apart, while the car turns
    (heading 27 to 118 to 62 deg): the chord cuts the corner. The start now points the car by the
    mean of its forward axis over the chord (from the gyros) and turns the chord velocity back by
    the same rotation: heading 23 deg against the smoothed 29.5 deg (the chord gave 69 deg), speed
    6.5 against 8.3 m/s (the chord gave 4.8)."""
    from ins_fg import frames
    from ins_fg.units import DEG

    lat, lon, _, vn, rpy = sol10.geodetic()
    C_en = frames.C_en(lat[0] * DEG, lon[0] * DEG)
    lg = bk.with_fixes(kitti, bk.split(len(kitti.fixes["t_s"]), 20)[0])
    c, _ = fill_imu_defaults(cfg, lg)
    p = prepare(lg, c)
    assert "2.9 to 21.9 s" in p.x0["source"] and p.x0["motion_start"]
    head = frames.rpy_from_C_nb(C_en.T @ p.x0["C"])[2] / DEG
    assert abs((head - rpy[0, 2] + 180.0) % 360.0 - 180.0) < 10.0
    assert np.linalg.norm(C_en.T @ p.x0["v"] - vn[0]) < 2.5
