"""Strapdown INS against the truth and against the closed forms of DOMAIN.md section 5."""
import numpy as np
import pytest
from helpers import horiz_error, ned_error, run, scenario, stationary, vel_error_ned

from ins_fg import earth
from ins_fg.units import DEG, HOUR

LAT = 45.0 * DEG
W_S = earth.schuler_omega_radps(LAT)
R_N, R_E = earth.radii_of_curvature(LAT)
SEA = {"roll_amp_deg": 5.0, "roll_period_s": 10.0, "pitch_amp_deg": 2.0, "pitch_period_s": 7.0,
       "yaw_amp_deg": 1.0, "yaw_period_s": 12.0, "heave_amp_m": 1.0, "heave_period_s": 9.0}


def test_perfect_sensors_stationary_24h():
    res = run(stationary(24.0, rate_hz=10.0))
    assert horiz_error(res).max() < 0.05


def test_perfect_sensors_route_with_sea_state():
    sc = scenario(voyage={"duration_h": 2.0, "route": [[45.0, -30.0], [45.3, -29.0], [45.0, -28.0]], "speed_kn": 20.0},
                  sea=SEA, ins={"rate_hz": 100.0})
    res = run(sc)
    assert horiz_error(res).max() < 0.05


def test_perfect_sensors_polar_route():
    sc = scenario(voyage={"duration_h": 3.0, "route": [[89.5, 0.0], [89.5, 180.0], [89.0, 90.0]], "speed_kn": 15.0},
                  sea=SEA, ins={"rate_hz": 50.0})
    res = run(sc)
    from ins_fg import frames

    lat, _, _ = frames.lla_from_ecef(res.truth.r_e_m)
    assert lat.max() / DEG > 89.95
    lat_d, lon_d, h, v, rpy = res.ins.geodetic()
    assert np.all(np.isfinite(np.c_[lat_d, lon_d, h, v, rpy]))
    assert horiz_error(res).max() < 10.0


def _fit(t, y, basis):
    A = np.stack(basis, axis=1)
    return np.linalg.lstsq(A, y, rcond=None)[0]


def test_east_gyro_drift_24h_latitude_oscillation():
    """0.01 deg/h on the east gyro: delta lat = -(eps/Omega) sin(Omega t), 4.24 km at 45 N."""
    eps = 0.01
    res = run(stationary(30.0, rate_hz=5.0, gyro={"bias_degph": [0.0, eps, 0.0]}))
    dn, t = ned_error(res)
    # average out the Schuler ripple over one Schuler period, then fit the 24 h terms
    win = int(round(2 * np.pi / W_S))
    k = np.ones(win) / win
    y = np.convolve(dn[:, 0], k, mode="valid")
    tt = np.convolve(t, k, mode="valid")
    W = earth.OMEGA_IE_RADPS
    a, b, c = _fit(tt, y, [np.sin(W * tt), 1 - np.cos(W * tt), np.ones_like(tt)])
    atten = np.sinc(win / (2 * np.pi / W))  # the moving average's gain at the 24 h frequency
    expected = -(eps * DEG / HOUR) / W * R_N
    assert expected == pytest.approx(-4236, rel=0.01)
    assert a / atten == pytest.approx(expected, rel=0.05)
    assert abs(b / atten) < 0.05 * abs(expected)  # phase: no (1 - cos) component


def test_north_accel_bias_schuler_response_and_period():
    """100 micro-g on the north accelerometer: dr_N = (b/ws^2)(1 - cos ws t), peak 1276 m."""
    bias = 100.0
    res = run(stationary(1.5, rate_hz=10.0, accel={"bias_ug": [bias, 0.0, 0.0]}))
    dn, t = ned_error(res)
    dv = vel_error_ned(res)
    b = bias * 9.80665e-6
    pred_r = b / W_S**2 * (1 - np.cos(W_S * t))
    pred_v = b / W_S * np.sin(W_S * t)
    assert dn[:, 0].max() == pytest.approx(pred_r.max(), rel=0.05)
    assert 2 * b / W_S**2 == pytest.approx(1276, rel=0.01)
    assert dv[:, 0].max() == pytest.approx(0.79, rel=0.05)
    assert np.abs(dn[:, 0] - pred_r).max() < 0.05 * pred_r.max()
    assert np.abs(dv[:, 0] - pred_v).max() < 0.05 * pred_v.max()
    # Schuler period from the zero crossings of the north velocity error
    s = dv[:, 0]
    zc = t[1:][(s[:-1] > 0) & (s[1:] <= 0)]
    period_min = zc[0] / 60 * 2  # first downward crossing is half a period
    assert period_min == pytest.approx(84.4, abs=0.5)


def test_initial_velocity_error_schuler():
    """0.1 m/s initial north velocity error: dr_N = dv0 sin(ws t)/ws, dv_N = dv0 cos(ws t)."""
    dv0 = 0.1
    res = run(stationary(1.5, rate_hz=10.0, init={"vel_error_ned_mps": [dv0, 0.0, 0.0]}))
    dn, t = ned_error(res)
    dv = vel_error_ned(res)
    pred_r = dv0 * np.sin(W_S * t) / W_S
    pred_v = dv0 * np.cos(W_S * t)
    assert dn[:, 0].max() == pytest.approx(dv0 / W_S, rel=0.05)
    assert np.abs(dn[:, 0] - pred_r).max() < 0.05 * dv0 / W_S
    assert np.abs(dv[:, 0] - pred_v).max() < 0.05 * dv0
    up = t[1:][(dv[:-1, 0] < 0) & (dv[1:, 0] >= 0)]
    down = t[1:][(dv[:-1, 0] > 0) & (dv[1:, 0] <= 0)]
    assert 2 * (up[0] - down[0]) / 60 == pytest.approx(84.4, abs=0.5)


def test_position_reset_bounds_error():
    g = {"bias_degph": [0.01, 0.01, 0.0]}
    free = run(stationary(12.0, rate_hz=5.0, gyro=g, fixes={"interval_h": 1.0, "sigma_m": 5.0}))
    reset = run(stationary(12.0, rate_hz=5.0, gyro=g, fixes={"interval_h": 1.0, "sigma_m": 5.0}, reset={"at_fixes": True}))
    assert reset.summary["resets_applied"] == 12  # every fix after t = 0
    assert reset.summary["resets_refused_by_gate"] == 0
    assert horiz_error(reset).max() < 0.3 * horiz_error(free).max()
