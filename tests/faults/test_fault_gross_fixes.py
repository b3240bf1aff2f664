"""check_log's gross-fix rule is time-aware: sparse fixes hours apart on a moving ship pass, a
fix out of reach of its neighbours at any ship's speed is rejected, dense or sparse; and no fix
whose covariance would weigh infinitely is let through."""
from __future__ import annotations

import numpy as np
import pytest

from ins_fg import frames
from ins_fg.io.mcap_log import VoyageLog
from ins_fg.log_checks import GROSS_MARGIN_M, MAX_SPEED_MPS, MIN_FIX_SIGMA_M, check_log
from ins_fg.units import DEG


def _track(t_s, speed_mps, turn_every_s, rng):
    """Lat, lon (deg) of a ship at ``speed_mps`` that changes course by up to 120 deg every
    ``turn_every_s``, from 40 N, 10 W."""
    heading = np.cumsum(np.where(np.diff(np.floor(np.r_[-1.0, t_s] / turn_every_s)) > 0,
                                 rng.uniform(-120, 120, len(t_s)), 0.0)) * DEG
    dt = np.diff(np.r_[t_s[0], t_s])
    north = np.cumsum(speed_mps * dt * np.cos(heading))
    east = np.cumsum(speed_mps * dt * np.sin(heading))
    lat = 40.0 + north / 111_000.0
    lon = -10.0 + east / (111_000.0 * np.cos(40.0 * DEG))
    return lat, lon


def _log(t_s, lat, lon, sigma_m):
    n = len(t_s)
    cov = np.zeros((n, 3, 3))
    cov[:, 0, 0] = cov[:, 1, 1] = np.asarray(sigma_m, float) ** 2
    cov[:, 2, 2] = 4 * np.asarray(sigma_m, float) ** 2
    fx = {"t_s": np.asarray(t_s, float), "lat_deg": np.asarray(lat, float), "lon_deg": np.asarray(lon, float),
          "height_m": np.zeros(n), "cov_enu_m2": cov}
    return VoyageLog("mem", 0, {}, {}, fx, None, None, None, {}, [])


def _noisy(lat, lon, sigma_m, rng):
    n = len(lat)
    return (lat + sigma_m * rng.standard_normal(n) / 111_000.0,
            lon + sigma_m * rng.standard_normal(n) / (111_000.0 * np.cos(40.0 * DEG)))


def _move(lat, lon, i, dist_m, bearing_deg):
    lat, lon = lat.copy(), lon.copy()
    lat[i] += dist_m * np.cos(bearing_deg * DEG) / 111_000.0
    lon[i] += dist_m * np.sin(bearing_deg * DEG) / (111_000.0 * np.cos(lat[i] * DEG))
    return lat, lon


@pytest.mark.parametrize("speed_mps", [10.4, 20.0])
def test_sparse_fixes_hours_apart_on_a_moving_ship_all_pass(speed_mps):
    """Celestial fixes every 4 h for 20 days (150 km or more between them, course changes of up
    to 120 deg at every fix, sigma 1 nm): none is rejected. A fix out of reach of its neighbours
    (4,000 km off: farther than 50 m/s allows from three of its four neighbours, 4 to 16 h away)
    is, and only it; one 1,000 km off is not out of reach of fixes 8 h away, and is left to the
    smoother, which sees the INS between the fixes."""
    rng = np.random.default_rng(11)
    t = np.arange(0.0, 20 * 86400.0, 4 * 3600.0)
    lat, lon = _noisy(*_track(t, speed_mps, 4 * 3600.0, rng), 1852.0, rng)
    step = np.linalg.norm(np.diff(frames.ecef_from_lla(lat * DEG, lon * DEG, 0 * lat), axis=0), axis=1)
    assert step.min() > 100e3                           # the ship moves far between fixes
    out, rep = check_log(_log(t, lat, lon, 1852.0))
    assert rep["counts"]["fix_gross"] == 0 and len(out.fixes["t_s"]) == len(t)
    for i in (0, 1, 37, len(t) - 1):                    # the first two, a middle and the last fix
        la, lo = _move(lat, lon, i, 4.0e6, 45.0)
        out, rep = check_log(_log(t, la, lo, 1852.0))
        assert [e["index"] for e in rep["events"]] == [i] and rep["counts"]["fix_gross"] == 1
    la, lo = _move(lat, lon, 37, 1.0e6, 45.0)
    assert check_log(_log(t, la, lo, 1852.0))[1]["counts"]["fix_gross"] == 0


def test_dense_fixes_a_gross_one_is_rejected_and_the_speed_bound_holds():
    """GNSS fixes every 10 s at 10 m/s (sigma 10 m): none rejected; fixes 3 km and 50 km off are
    (beyond 50 m/s x 10 s + 1 km + 5 sigmas); a 1 km one is within the bound and left to the
    smoother; two neighbouring outliers are both caught, and their good neighbours kept."""
    rng = np.random.default_rng(12)
    t = np.arange(0.0, 3600.0, 10.0)
    lat, lon = _noisy(*_track(t, 10.0, 600.0, rng), 10.0, rng)
    assert check_log(_log(t, lat, lon, 10.0))[1]["counts"]["fix_gross"] == 0
    reach = MAX_SPEED_MPS * 10.0 + GROSS_MARGIN_M + 5.0 * np.hypot(10.0, 10.0)
    la, lo = _move(lat, lon, 100, 3000.0, 200.0)
    la, lo = _move(la, lo, 200, 50e3, 10.0)
    la, lo = _move(la, lo, 300, 1000.0, 90.0)
    assert 1000.0 + 200.0 < reach < 3000.0 - 200.0
    la, lo = _move(la, lo, [150, 151], 8000.0, 300.0)
    out, rep = check_log(_log(t, la, lo, 10.0))
    assert sorted(e["index"] for e in rep["events"]) == [100, 150, 151, 200]
    assert rep["counts"]["fix_gross"] == 4 and len(out.fixes["t_s"]) == len(t) - 4
    # a cluster: three outliers among five fixes outvote the good one between them, but not in rounds
    la, lo = _move(lat, lon, 250, 2600.0, 30.0)
    la, lo = _move(la, lo, 251, 4500.0, 150.0)
    la, lo = _move(la, lo, 254, 2400.0, 270.0)
    rep = check_log(_log(t, la, lo, 10.0))[1]
    assert sorted(e["index"] for e in rep["events"]) == [250, 251, 254]


def test_an_outlier_at_either_end_and_with_few_fixes():
    rng = np.random.default_rng(13)
    t = np.arange(0.0, 60.0, 10.0)[:3]
    lat, lon = _noisy(*_track(t, 10.0, 1e9, rng), 10.0, rng)
    for i in range(3):
        la, lo = _move(lat, lon, i, 20e3, 0.0)
        assert [e["index"] for e in check_log(_log(t, la, lo, 10.0))[1]["events"]] == [i]
    # two fixes cannot outvote each other: no verdict
    assert check_log(_log(t[:2], *_move(lat[:2], lon[:2], 1, 20e3, 0.0), 10.0))[1]["counts"]["fix_gross"] == 0


def test_a_fix_that_would_weigh_infinitely_is_rejected():
    """Zero sigma, a sigma below 1 mm, and a horizontal covariance that is not positive definite."""
    rng = np.random.default_rng(14)
    t = np.arange(0.0, 100.0, 10.0)
    lat, lon = _noisy(*_track(t, 10.0, 1e9, rng), 10.0, rng)
    log = _log(t, lat, lon, 10.0)
    cov = log.fixes["cov_enu_m2"]
    cov[1, :2, :2] = 0.0
    cov[3, 1, 1] = (0.5 * MIN_FIX_SIGMA_M) ** 2
    cov[5, 0, 1] = cov[5, 1, 0] = 150.0                 # |rho| > 1: not positive definite
    cov[7, 2, 2] = 0.0                                  # no vertical sigma: horizontal use only, kept
    out, rep = check_log(log)
    assert rep["counts"]["fix_zero_sigma"] == 3 and [e["index"] for e in rep["events"]] == [1, 3, 5]
    c = out.fixes["cov_enu_m2"][:, :2, :2]
    assert (np.linalg.eigvalsh(c) >= MIN_FIX_SIGMA_M**2).all()
    assert np.isfinite(np.linalg.inv(np.linalg.cholesky(c))).all()
