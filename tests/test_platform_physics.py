"""Platform INS types against the closed forms of DOMAIN.md section 5 and against the truth.

Each case runs the forward simulator (platform physics, sensors, INS computer) with one error
source on a ship moored at 45 N and compares its output with the closed form. The 24-hour terms
are compared after a moving average over one Schuler period (whose gain at the 24-hour frequency
is divided out); Schuler and Foucault terms are compared directly.
"""
import numpy as np
import pytest
from helpers import horiz_error, ned_error, run, scenario, stationary, vel_error_ned

from ins_fg import earth, frames
from ins_fg.errors import ScenarioError
from ins_fg.units import DEG, HOUR

LAT = 45.0 * DEG
W = earth.OMEGA_IE_RADPS
W_S = earth.schuler_omega_radps(LAT)
R_N, R_E = earth.radii_of_curvature(LAT)
EPS_DEGPH = 0.01
EPS = EPS_DEGPH * DEG / HOUR
SEA = {"roll_amp_deg": 5.0, "roll_period_s": 10.0, "pitch_amp_deg": 2.0, "pitch_period_s": 7.0,
       "yaw_amp_deg": 1.0, "yaw_period_s": 12.0, "heave_amp_m": 1.0, "heave_period_s": 9.0}


def _schuler_average(t, y):
    """Moving average over one Schuler period; returns (t, y, gain at the 24 h frequency)."""
    win = int(round(2 * np.pi / W_S / (t[1] - t[0])))
    k = np.ones(win) / win
    gain = np.sinc(win * (t[1] - t[0]) / (2 * np.pi / W))
    return np.convolve(t, k, "valid"), np.convolve(y, k, "valid"), gain


def _fit(y, basis):
    return np.linalg.lstsq(np.stack(basis, axis=1), y, rcond=None)[0]


def _heading_error_deg(res):
    _, _, _, _, rpy = res.ins.geodetic()
    _, _, _, _, rpy_t = res.truth.geodetic()
    return (rpy[:, 2] - rpy_t[:, 2] + 180.0) % 360.0 - 180.0


def _drift_run(ins_type, axis, hours=30.0, rate_hz=2.0, azimuth="north"):
    b = [0.0, 0.0, 0.0]
    b[axis] = EPS_DEGPH
    return run(stationary(hours, rate_hz=rate_hz, ins={"type": ins_type, "azimuth": azimuth}, gyro={"bias_degph": b}))


# ----------------------------------------------------------------------------- semi-analytic, 5.2
@pytest.fixture(scope="module")
def semi_east():
    return _drift_run("semi_analytic", 1)


@pytest.fixture(scope="module")
def semi_north():
    return _drift_run("semi_analytic", 0)


@pytest.fixture(scope="module")
def semi_down():
    return _drift_run("semi_analytic", 2)


def test_semi_east_drift_24h_latitude_oscillation(semi_east):
    """eps_E: delta lat = -(eps_E/Omega) sin(Omega t); 4.24 km at 45 N for 0.01 deg/h."""
    dn, t = ned_error(semi_east)
    tt, y, gain = _schuler_average(t, dn[:, 0])
    a, b, c = _fit(y, [np.sin(W * tt), 1 - np.cos(W * tt), np.ones_like(tt)]) / gain
    expected = -EPS / W * R_N
    assert expected == pytest.approx(-4236, rel=0.01)
    assert a == pytest.approx(expected, rel=0.05)
    assert abs(b) < 0.05 * abs(expected)  # phase: no (1 - cos) part
    # and the longitude: -(eps_E/Omega) tan(lat) (1 - cos(Omega t))
    _, ye, _ = _schuler_average(t, dn[:, 1])
    a, b, c = _fit(ye, [np.sin(W * tt), 1 - np.cos(W * tt), np.ones_like(tt)]) / gain
    exp_e = -EPS / W * np.tan(LAT) * R_E * np.cos(LAT)
    assert b == pytest.approx(exp_e, rel=0.05) and abs(a) < 0.05 * abs(exp_e)


def test_semi_north_drift_longitude_ramp(semi_north):
    """eps_N: delta lon = eps_N cos(lat) t + (eps_N sin^2 lat/(Omega cos lat)) sin(Omega t)."""
    dn, t = ned_error(semi_north)
    tt, ye, gain = _schuler_average(t, dn[:, 1])
    slope, a, b, c = _fit(ye, [tt, np.sin(W * tt), 1 - np.cos(W * tt), np.ones_like(tt)])
    k = R_E * np.cos(LAT)  # metres east per radian of longitude
    assert slope == pytest.approx(EPS * np.cos(LAT) * k, rel=0.05)
    exp_sin = EPS * np.sin(LAT) ** 2 / (W * np.cos(LAT)) * k
    assert a / gain == pytest.approx(exp_sin, rel=0.05) and abs(b / gain) < 0.05 * exp_sin
    # delta lat = -(eps_N sin(lat)/Omega)(1 - cos(Omega t)): bounded
    _, yn, _ = _schuler_average(t, dn[:, 0])
    a, b, c = _fit(yn, [np.sin(W * tt), 1 - np.cos(W * tt), np.ones_like(tt)]) / gain
    exp_lat = -EPS * np.sin(LAT) / W * R_N
    assert b == pytest.approx(exp_lat, rel=0.05) and abs(a) < 0.05 * abs(exp_lat)


def test_semi_vertical_drift_bounded_heading_error(semi_down):
    """eps_D: the azimuth error is -(eps_D/Omega) sin(Omega t); the heading error (computed minus
    true, the opposite sign of the platform's azimuth rotation) is bounded with amplitude eps_D/Omega."""
    dpsi = _heading_error_deg(semi_down) * DEG
    _, t = ned_error(semi_down)
    tt, y, gain = _schuler_average(t, dpsi)
    a, b, c = _fit(y, [np.sin(W * tt), 1 - np.cos(W * tt), np.ones_like(tt)]) / gain
    assert a == pytest.approx(EPS / W, rel=0.05)
    assert abs(b) < 0.05 * EPS / W
    assert np.abs(dpsi).max() < 1.1 * EPS / W  # bounded: no ramp over 30 h
    # its state topic shows the azimuth error itself
    phi_d = semi_down.ins_state["phi_ned_rad"][:, 2]
    _, yp, _ = _schuler_average(t, phi_d)
    a, b, c = _fit(yp, [np.sin(W * tt), 1 - np.cos(W * tt), np.ones_like(tt)]) / gain
    assert a == pytest.approx(-EPS / W, rel=0.05)


def test_semi_initial_velocity_schuler_and_foucault():
    """0.1 m/s north: dr_N = dv0 sin(ws t)/ws, Schuler period 84.4 +- 0.5 min; the oscillation
    plane turns at the Foucault rate Omega sin(lat) (period 33.9 h +- 3 %)."""
    dv0 = 0.1
    res = run(stationary(14.0, rate_hz=2.0, ins={"type": "semi_analytic", "azimuth": "wander"},
                         init={"vel_error_ned_mps": [dv0, 0.0, 0.0]}))
    dn, t = ned_error(res)
    dv = vel_error_ned(res)
    first = t < 1.5 * HOUR
    assert np.abs(dn[first, 0] - dv0 * np.sin(W_S * t[first]) / W_S).max() < 0.05 * dv0 / W_S
    up = t[1:][(dv[:-1, 0] < 0) & (dv[1:, 0] >= 0)]
    down = t[1:][(dv[:-1, 0] > 0) & (dv[1:, 0] <= 0)]
    assert 2 * (up[0] - down[0]) / 60 == pytest.approx(84.4, abs=0.5)
    # Foucault: z = dv_N + i dv_E ~ dv0 cos(ws t) exp(i wF t) (clockwise from above in the northern
    # hemisphere, north toward east); demodulate at the Schuler frequency
    z = (dv[:, 0] + 1j * dv[:, 1]) * np.cos(W_S * t)
    tt, zr, _ = _schuler_average(t, z.real)
    _, zi, _ = _schuler_average(t, z.imag)
    ang = np.unwrap(np.angle(zr + 1j * zi))
    w_f = np.polyfit(tt, ang, 1)[0]
    period_h = 2 * np.pi / w_f / HOUR
    assert 2 * np.pi / earth.foucault_omega_radps(LAT) / HOUR == pytest.approx(33.9, rel=0.01)
    assert period_h == pytest.approx(33.9, rel=0.03)


# ----------------------------------------------------------------------------- analytic and geometric
@pytest.mark.parametrize("ins_type", ["analytic", "geometric"])
def test_inertial_drift_growing_24h_envelope(ins_type):
    """Drift fixed in inertial space: delta lat ~ eps t sin(Omega t + alpha), an envelope growing at
    the equatorial projection of the inertial-frame drift; the semi-analytic INS stays bounded."""
    b = [EPS_DEGPH, EPS_DEGPH, 0.0]  # north and east gyros, aligned with NED at t = 0
    res = run(stationary(48.0, rate_hz=1.0, ins={"type": ins_type}, gyro={"bias_degph": b}))
    dn, t = ned_error(res)
    tt, y, gain = _schuler_average(t, dn[:, 0])
    c0, c1, s0, s1, e = _fit(y, [np.cos(W * tt), tt * np.cos(W * tt), np.sin(W * tt), tt * np.sin(W * tt),
                                 np.ones_like(tt)]) / gain
    # inertial drift vector at t = 0: eps (north + east); its equatorial part has length eps sqrt(1 + sin^2 lat)
    eps_i = EPS * (np.array([-np.sin(LAT), 0.0, np.cos(LAT)]) + np.array([0.0, 1.0, 0.0]))
    slope_expected = np.hypot(eps_i[0], eps_i[1]) * R_N
    assert np.hypot(c1, s1) == pytest.approx(slope_expected, rel=0.05)
    # phase: the east-gyro part gives -eps t cos(Omega t), the north part -eps sin(lat) t sin(Omega t)
    assert c1 == pytest.approx(-EPS * R_N, rel=0.05)
    assert s1 == pytest.approx(-EPS * np.sin(LAT) * R_N, rel=0.05)
    semi = run(stationary(48.0, rate_hz=1.0, ins={"type": "semi_analytic"}, gyro={"bias_degph": b}))
    semi_lat = ned_error(semi)[0][:, 0]
    # DOMAIN 5.2 for the same drifts: -(eps_E/Omega) sin(Omega t) - (eps_N sin(lat)/Omega)(1 - cos(Omega t))
    closed = -EPS / W * R_N * (np.sin(W * t) + np.sin(LAT) * (1 - np.cos(W * t)))
    assert np.abs(semi_lat).max() < 1.1 * np.abs(closed).max()  # bounded (plus the Schuler ripple)...
    assert np.abs(dn[:, 0]).max() > 4.0 * np.abs(semi_lat).max()  # ...against a growing envelope


# ----------------------------------------------------------------------------- truth, poles, bad input
@pytest.mark.parametrize("ins_type,azimuth", [("semi_analytic", "north"), ("semi_analytic", "wander"),
                                              ("semi_analytic", "free"), ("geometric", "wander"), ("analytic", "wander")])
def test_perfect_sensors_72h_route_with_sea_state(ins_type, azimuth):
    sc = scenario(voyage={"duration_h": 72.0, "route": [[45.0, -30.0], [46.0, -20.0], [44.0, -10.0]], "speed_kn": 20.0},
                  sea=SEA, ins={"type": ins_type, "azimuth": azimuth, "rate_hz": 2.0, "nav_rate_hz": 0.1})
    res = run(sc)
    h = horiz_error(res)
    assert len(h) == 72 * 360
    assert h.max() < 10.0
    assert np.abs(_heading_error_deg(res)).max() < 1e-3


POLAR = {"duration_h": 3.0, "route": [[89.5, 0.0], [89.5, 180.0], [89.0, 90.0]], "speed_kn": 15.0}


@pytest.mark.parametrize("ins_type", ["semi_analytic", "geometric", "analytic"])
@pytest.mark.parametrize("azimuth", ["free", "wander"])
def test_polar_route_runs_cleanly(ins_type, azimuth):
    sc = scenario(voyage=POLAR, sea=SEA, ins={"type": ins_type, "azimuth": azimuth, "rate_hz": 5.0},
                  gyro={"model": "floated", "bias_degph": [0.003, -0.002, 0.004], "scale_factor_ppm": 5.0,
                        "mass_unbalance_degph_per_g": 0.001},
                  accel={"bias_ug": [20.0, -30.0, 10.0], "scale_factor_ppm": 20.0})
    res = run(sc)
    lat, _, _ = frames.lla_from_ecef(res.truth.r_e_m)
    assert lat.max() / DEG > 89.95
    g = res.ins.geodetic()
    assert all(np.all(np.isfinite(x)) for x in g)
    assert all(np.all(np.isfinite(v)) for v in res.ins_state.values())
    # bounded by the short-term growth of DOMAIN 5.1 for the largest drift and bias (3 h):
    # R |eps| t (gyro, incl. mass unbalance at 1 g) + 2 |bias| / ws^2 (accelerometer)
    eps = (np.linalg.norm([0.003, 0.002, 0.004]) + 0.001 * np.sqrt(2)) * DEG / HOUR
    bias = np.linalg.norm([20.0, 30.0]) * 9.80665e-6
    assert horiz_error(res).max() < earth.R_MEAN_M * eps * 3 * HOUR + 2 * bias / W_S**2
    perfect = run(scenario(voyage=POLAR, sea=SEA, ins={"type": ins_type, "azimuth": azimuth, "rate_hz": 5.0}))
    assert horiz_error(perfect).max() < 10.0


def test_north_pointing_refuses_polar_route():
    for t in ("semi_analytic", "geometric"):
        with pytest.raises(ScenarioError, match="ins.azimuth"):
            scenario(voyage=POLAR, ins={"type": t, "azimuth": "north"})
    # a route whose waypoints stay low but whose great circle passes the pole
    with pytest.raises(ScenarioError, match="ins.azimuth"):
        scenario(voyage={"duration_h": 1.0, "route": [[80.0, 0.0], [80.0, 180.0]]}, ins={"type": "semi_analytic",
                                                                                      "azimuth": "north"})


def test_same_seed_bit_identical_platform():
    sc = stationary(0.5, rate_hz=10.0, ins={"type": "semi_analytic", "pickoff_noise_arcsec": 2.0},
                    gyro={"model": "floated", "arw_deg_rth": 0.001, "bias_sigma_degph": 0.01},
                    accel={"preset": "nav_rlg"})
    a, b = run(sc), run(sc)
    assert np.array_equal(a.ins.r_e_m, b.ins.r_e_m) and np.array_equal(a.ins.C_eb, b.ins.C_eb)
    assert np.array_equal(a.ins_state["phi_ned_rad"], b.ins_state["phi_ned_rad"])
