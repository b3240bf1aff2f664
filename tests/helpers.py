"""Shared test helpers: small scenarios built from dicts."""
from __future__ import annotations

import numpy as np

from ins_fg import frames
from ins_fg.scenario import from_dict
from ins_fg.simulate import simulate


def scenario(**sections):
    """A scenario from keyword sections, e.g. ``scenario(voyage={...}, gyro={...})``."""
    d = {k: v for k, v in sections.items()}
    d.setdefault("fixes", {"enabled": False})
    return from_dict(d)


def stationary(hours: float, rate_hz: float = 10.0, lat: float = 45.0, **sections):
    """Stationary ship at ``lat`` with heading north, calm sea, no fixes."""
    v = {"duration_h": hours, "route": [[lat, 10.0]], "heading_deg": 0.0}
    ins = {"rate_hz": rate_hz, **sections.pop("ins", {})}
    return scenario(voyage=v, ins=ins, **sections)


def ned_error(res):
    """INS minus truth position error in the true NED frame (n, 3), m, and times (s)."""
    return frames.error_ned_m(res.ins.r_e_m, res.truth.r_e_m), res.truth.t_ns / 1e9


def horiz_error(res):
    """Horizontal INS error (n,), m."""
    return frames.horizontal_error_m(res.ins.r_e_m, res.truth.r_e_m)[0]


def run(sc):
    return simulate(sc)


def vel_error_ned(res):
    lat, lon, _ = frames.lla_from_ecef(res.truth.r_e_m)
    C = frames.C_en(lat, lon)
    return np.einsum("nji,nj->ni", C, res.ins.v_e_mps - res.truth.v_e_mps)


def node_errors(sol, log):
    """A solution's errors at its nodes against the log's ``/truth/nav`` (matched to the ms):
    position error NED (n, 3) m, the solution's node indices, heading error (n,) deg."""
    tr = log.nav["/truth/nav"]
    tt = np.round(tr.t_s * 1e3).astype(np.int64)
    ts = np.round(sol.t_s * 1e3).astype(np.int64)
    _, i1, i2 = np.intersect1d(tt, ts, return_indices=True)
    r_true = frames.ecef_from_lla(np.radians(tr.lat_deg[i1]), np.radians(tr.lon_deg[i1]), tr.height_m[i1])
    e = frames.error_ned_m(sol.r_e_m[i2], r_true)
    dpsi = (sol.geodetic()[4][i2, 2] - tr.rpy_deg[i1, 2] + 180.0) % 360.0 - 180.0
    return e, i2, dpsi


NAV_FIELDS = ("t_s", "lat_deg", "lon_deg", "height_m", "vel_ned_mps", "rpy_deg")


def assert_same_log(a, b) -> None:
    """Two VoyageLogs hold the same data (the path aside)."""
    assert sorted(a.nav) == sorted(b.nav)
    for k in a.nav:
        for f in NAV_FIELDS:
            np.testing.assert_array_equal(getattr(a.nav[k], f), getattr(b.nav[k], f), err_msg=f"{k} {f}")
        assert sorted(a.nav[k].extra) == sorted(b.nav[k].extra)
        for f in a.nav[k].extra:
            np.testing.assert_array_equal(a.nav[k].extra[f], b.nav[k].extra[f], err_msg=f"{k} {f}")
    assert (a.fixes is None) == (b.fixes is None)
    if a.fixes is not None:
        assert sorted(a.fixes) == sorted(b.fixes)
        for k in a.fixes:
            np.testing.assert_array_equal(a.fixes[k], b.fixes[k], err_msg=f"/fix {k}")
    for f in ("imu_t_ns", "imu_dtheta_rad", "imu_dv_mps"):
        x, y = getattr(a, f), getattr(b, f)
        assert (x is None) == (y is None), f
        if x is not None:
            assert x.dtype == y.dtype, f
            np.testing.assert_array_equal(x, y, err_msg=f)
    assert a.json_topics == b.json_topics
    assert a.metadata == b.metadata
    assert (a.start_ns, a.start_source, a.warnings) == (b.start_ns, b.start_source, b.warnings)
    assert sorted(a.log_time_ns) == sorted(b.log_time_ns)
    for k in a.log_time_ns:
        np.testing.assert_array_equal(a.log_time_ns[k], b.log_time_ns[k], err_msg=f"log times {k}")
