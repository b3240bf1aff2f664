import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ins_fg import earth, frames
from ins_fg.units import DEG


def test_wgs84_constants_pinned():
    assert earth.A_M == 6378137.0
    assert earth.F == pytest.approx(1 / 298.257223563, rel=1e-15)
    assert earth.E2 == pytest.approx(2 * earth.F - earth.F**2, rel=1e-9)
    assert earth.GM_M3PS2 == 3.986004418e14
    assert earth.OMEGA_IE_RADPS == 7.292115e-5
    assert earth.SIDEREAL_DAY_S == pytest.approx(86164.1, abs=0.1)


def test_normal_gravity_equator_pole_and_height():
    assert earth.normal_gravity_mps2(0.0) == pytest.approx(9.7803253359, abs=1e-10)
    assert earth.normal_gravity_mps2(np.pi / 2) == pytest.approx(9.8321849378, abs=1e-9)
    # free-air gradient about 3.086e-6 s^-2
    g0, g1 = earth.normal_gravity_mps2(0.7, 0.0), earth.normal_gravity_mps2(0.7, 100.0)
    assert (g0 - g1) / 100.0 == pytest.approx(3.086e-6, rel=0.01)


def test_radii_of_curvature():
    R_N, R_E = earth.radii_of_curvature(0.0)
    assert R_E == pytest.approx(earth.A_M)
    assert R_N == pytest.approx(earth.A_M * (1 - earth.E2))
    R_N, R_E = earth.radii_of_curvature(np.pi / 2)
    assert R_N == pytest.approx(R_E)  # the pole is umbilic


def test_schuler_and_foucault_periods():
    ws = earth.schuler_omega_radps(45 * DEG)
    assert 2 * np.pi / ws / 60 == pytest.approx(84.4, abs=0.5)
    wf = earth.foucault_omega_radps(45 * DEG)
    assert 2 * np.pi / wf / 3600 == pytest.approx(33.9, rel=0.03)


@settings(max_examples=300, deadline=None)
@given(st.floats(-90, 90), st.floats(-180, 180), st.floats(-12000, 100000))
def test_geodetic_roundtrip(lat, lon, h):
    r = frames.ecef_from_lla(lat * DEG, lon * DEG, h)
    la, lo, hh = frames.lla_from_ecef(r)
    r2 = frames.ecef_from_lla(la, lo, hh)
    assert np.all(np.isfinite([la, lo, hh]))
    assert np.abs(r2 - r).max() < 1e-6
    assert hh == pytest.approx(h, abs=1e-6)


def test_poles_no_nan():
    r = np.array([[0.0, 0.0, earth.B_M + 5.0], [0.0, 0.0, -earth.B_M - 5.0]])
    lat, lon, h = frames.lla_from_ecef(r)
    assert np.allclose(lat, [np.pi / 2, -np.pi / 2]) and np.allclose(h, 5.0)
    g = frames.gravity_ecef(r)
    assert np.all(np.isfinite(g)) and np.allclose(np.linalg.norm(g, axis=1), earth.normal_gravity_mps2(np.pi / 2, 5.0))


def test_gravitation_is_gravity_plus_centrifugal():
    r = frames.ecef_from_lla(30 * DEG, 40 * DEG, 0.0)
    G = frames.gravitation_ecef(r)
    W = np.array([0, 0, earth.OMEGA_IE_RADPS])
    assert np.allclose(G, frames.gravity_ecef(r) + np.cross(W, np.cross(W, r)), atol=1e-12)
    # gravitation is close to GM/r^2 toward the centre (J2 aside)
    assert np.linalg.norm(G) == pytest.approx(earth.GM_M3PS2 / np.dot(r, r), rel=3e-3)


def test_level_frames_orthonormal_and_consistent():
    lat = np.radians([0, 45, 89.99, -60])
    lon = np.radians([0, 100, -170, 20])
    C = frames.C_en(lat, lon)
    assert np.allclose(C @ np.swapaxes(C, 1, 2), np.eye(3), atol=1e-14)
    assert np.allclose(np.linalg.det(C), 1.0)
    assert np.allclose(-C[:, :, 2], frames.up_ecef(lat, lon))
    Cng = frames.C_ng(lat[1:3], lon[1:3])
    Ceg = frames.C_eg_from_ecef(frames.ecef_from_lla(lat[1:3], lon[1:3], 0 * lat[1:3]))
    assert np.allclose(C[1:3] @ Cng, Ceg, atol=1e-12)
    # at the north pole the grid angle equals the east longitude
    assert frames.grid_angle_rad(np.pi / 2, 0.7) == pytest.approx(0.7)


def test_transport_rates():
    lat, h, v = 45 * DEG, 0.0, np.array([10.0, 5.0, 0.0])
    rho = frames.transport_rate_ned(lat, h, v)
    R_N, R_E = earth.radii_of_curvature(lat)
    assert rho[0] == pytest.approx(5 / R_E) and rho[1] == pytest.approx(-10 / R_N)
    alpha = 0.3
    v_w = frames.C_nw(alpha).T @ v
    rho_w = frames.transport_rate_wander(lat, h, v_w, alpha)
    assert rho_w[2] == 0.0
    assert np.allclose(frames.C_nw(alpha) @ rho_w, [rho[0], rho[1], 0.0])
    # bounded at the pole, where the NED vertical component is not
    rho_p = frames.transport_rate_wander(np.pi / 2, 0.0, np.array([10.0, 0, 0]), 1.0)
    assert np.all(np.isfinite(rho_p)) and np.linalg.norm(rho_p) < 2e-6
    assert frames.earth_rate_ned(lat) == pytest.approx(earth.OMEGA_IE_RADPS * np.array([np.cos(lat), 0, -np.sin(lat)]))


def test_euler_roundtrip():
    rpy = np.array([[0.1, -0.2, 3.0], [-0.5, 0.3, -1.0]])
    assert np.allclose(frames.rpy_from_C_nb(frames.C_nb_from_rpy(*rpy.T)), rpy)


def test_horizontal_error_at_pole():
    r_true = frames.ecef_from_lla(np.pi / 2, 0.0, 0.0)
    r_est = r_true + np.array([3.0, 4.0, 2.0])
    h, up = frames.horizontal_error_m(r_est[None], r_true[None])
    assert h[0] == pytest.approx(5.0) and up[0] == pytest.approx(2.0)
