import numpy as np
import pytest

from ins_fg import frames, imu, voyage
from ins_fg.rotations import log_so3
from ins_fg.units import DEG, KNOT

SEA = voyage.SeaState(5, 10, 2, 7, 1, 12, 1, 9, (0.1, 0.2, 0.3, 0.4))


@pytest.fixture(scope="module")
def route_traj():
    r = voyage.Route(((45.0, -30.0), (45.2, -29.0), (44.8, -28.0)), (20.0,))
    return voyage.generate(r, SEA, 8 * 3600.0)


def test_derivatives_consistent(route_traj):
    t = np.array([123.4, 5000.0, 20001.3])
    e = 1e-3
    a, b, c = route_traj.evaluate(t + e), route_traj.evaluate(t - e), route_traj.evaluate(t)
    assert np.abs((a.r_e_m - b.r_e_m) / (2 * e) - c.v_e_mps).max() < 1e-5
    assert np.abs((a.v_e_mps - b.v_e_mps) / (2 * e) - c.a_e_mps2).max() < 1e-5
    w = log_so3(np.einsum("nji,njk->nik", b.C_eb, a.C_eb)) / (2 * e)
    assert np.abs(w - c.omega_eb_b_radps).max() < 1e-7
    assert np.allclose(c.C_eb @ np.swapaxes(c.C_eb, 1, 2), np.eye(3), atol=1e-12)


def test_route_visits_waypoints_at_speed(route_traj):
    t = np.arange(0, 8 * 3600, 10.0)
    s = route_traj.evaluate(t)
    lat, lon, h = frames.lla_from_ecef(s.r_e_m)
    for wlat, wlon in [(45.2, -29.0), (44.8, -28.0)]:
        d = np.hypot((lat / DEG - wlat) * 111e3, (lon / DEG - wlon) * 111e3 * np.cos(wlat * DEG))
        assert d.min() < 2500.0  # turns start ahead of the waypoint (turn anticipation)
    speed = np.linalg.norm(s.v_e_mps, axis=1)
    assert np.median(speed) == pytest.approx(20 * KNOT, rel=0.01)
    assert np.abs(h).max() < 1.0 + 1e-3  # heave only


def test_stationary_ship_holds_position_and_heading():
    tr = voyage.generate(voyage.Route(((45.0, 10.0),), heading_deg=30.0), voyage.SeaState(), 3600.0)
    s = tr.evaluate(np.array([0.0, 1800.0, 3600.0]))
    assert np.abs(s.v_e_mps).max() == 0.0
    lat, lon, _ = frames.lla_from_ecef(s.r_e_m[0])
    rpy = frames.rpy_from_C_nb(frames.C_en(lat, lon).T @ s.C_eb[0])
    assert rpy[2] == pytest.approx(30 * DEG)


def test_route_across_the_pole_is_smooth():
    tr = voyage.generate(voyage.Route(((89.5, 0.0), (89.5, 180.0)), (15.0,)), SEA, 3 * 3600.0)
    t = np.arange(0, 3 * 3600, 0.5)
    s = tr.evaluate(t)
    lat, _, _ = frames.lla_from_ecef(s.r_e_m)
    assert lat.max() / DEG > 89.999
    assert np.all(np.isfinite(s.omega_eb_b_radps)) and np.abs(s.omega_eb_b_radps).max() < 0.1


def test_ideal_imu_stationary_senses_earth_rate_and_gravity():
    lat = 45.0
    tr = voyage.generate(voyage.Route(((lat, 0.0),), heading_deg=0.0), voyage.SeaState(), 100.0)
    m = imu.ideal_increments(tr, np.arange(1, 11) * 0.1, 0.1)
    from ins_fg.earth import OMEGA_IE_RADPS, normal_gravity_mps2

    w = m.dtheta_rad / 0.1
    f = m.dv_mps / 0.1
    assert np.allclose(w, OMEGA_IE_RADPS * np.array([np.cos(lat * DEG), 0, -np.sin(lat * DEG)]), atol=1e-15)
    assert np.allclose(f, [0, 0, -normal_gravity_mps2(lat * DEG)], atol=1e-12)


def test_rhumb_line_keeps_course():
    tr = voyage.generate(voyage.Route(((40.0, -30.0), (42.0, -20.0)), (15.0,), track="rhumb"), voyage.SeaState(), 10 * 3600.0)
    s = tr.evaluate(np.arange(600, 10 * 3600, 600.0))
    lat, lon, _ = frames.lla_from_ecef(s.r_e_m)
    vn = np.einsum("nji,nj->ni", frames.C_en(lat, lon), s.v_e_mps)
    course = np.degrees(np.arctan2(vn[:, 1], vn[:, 0]))
    moving = np.linalg.norm(vn, axis=1) > 1
    # a loxodrome has constant course until the last waypoint
    before = lat / DEG < 41.9
    assert np.ptp(course[moving & before]) < 0.5


def test_impossible_routes_are_refused():
    with pytest.raises(ValueError, match="pole"):
        voyage.generate(voyage.Route(((90.0, 0.0),)), voyage.SeaState(), 10.0)
    with pytest.raises(ValueError, match="rhumb"):
        voyage.generate(voyage.Route(((80.0, 0.0), (90.0, 0.0)), track="rhumb"), voyage.SeaState(), 10.0)
    with pytest.raises(ValueError, match="antipodal"):
        voyage.generate(voyage.Route(((0.0, 0.0), (0.0, 180.0))), voyage.SeaState(), 10.0)
