"""The smoother's lean dead-reckoning kernel (ins_fg/ins/lean_strapdown.py) against the
simulator's general strapdown kernel (strapdown.run_kernel) on the same increments: equal to
round-off on a turning, heaving voyage, with IMU errors removed, across a gap, from float32
samples, and for a fast vehicle (no warm start of the latitude)."""
import numpy as np
import pytest
from helpers import scenario

from ins_fg import frames
from ins_fg.ins import strapdown
from ins_fg.ins.lean_strapdown import WARM_START_MAX_M, dead_reckon_kernel, level_frame
from ins_fg.io.mcap_log import read_log
from ins_fg.simulate import simulate
from ins_fg.units import DEG

SEA = {"roll_amp_deg": 5.0, "roll_period_s": 10.0, "pitch_amp_deg": 2.0, "pitch_period_s": 7.0,
       "yaw_amp_deg": 1.0, "yaw_period_s": 12.0, "heave_amp_m": 1.0, "heave_period_s": 9.0}
# round-off over the voyage's 90 000 steps (positions near 6.4e6 m carry 1e-9 m per operation)
TOL_R_M, TOL_V_MPS, TOL_C = 1e-6, 1e-9, 1e-12


@pytest.fixture(scope="module")
def voyage(tmp_path_factory):
    """30 min at 50 Hz, 20 kn, a 90-degree turn, sea state: nav-grade IMU increments and the
    INS's first state."""
    sc = scenario(voyage={"duration_h": 0.5, "route": [[45.0, -30.0], [45.05, -30.0], [45.05, -29.93]],
                          "speed_kn": 20.0},
                  sea=SEA, ins={"rate_hz": 50.0}, gyro={"preset": "nav_rlg"}, accel={"preset": "nav_rlg"})
    path = tmp_path_factory.mktemp("lean") / "v.mcap"
    simulate(sc, path)
    log = read_log(path, topics=["/imu", "/ins/nav", "/truth/nav"])
    nav = log.nav["/truth/nav"]
    lat, lon = nav.lat_deg[0] * DEG, nav.lon_deg[0] * DEG
    C_en = frames.C_en(lat, lon)
    x0 = strapdown.initial_state(frames.ecef_from_lla(lat, lon, nav.height_m[0]), C_en @ nav.vel_ned_mps[0],
                                 C_en @ frames.C_nb_from_rpy(*(nav.rpy_deg[0] * DEG)))
    heading = nav.rpy_deg[:, 2]
    assert np.ptp(np.unwrap(heading * DEG)) > 80 * DEG  # it turns
    return log.imu_dtheta_rad, log.imu_dv_mps, 0.02, x0


def _run_kernel(x, dth, dv, dt, h_ref, gains):
    """strapdown.run_kernel with no resets, no damping, every sample out (as the smoother used it)."""
    e3, e33 = np.zeros((0, 3)), np.zeros((0, 3, 3))
    _, R, V, C, _ = strapdown.run_kernel(x, dth, dv, dt, h_ref, gains, np.zeros(0, np.int64), np.zeros(0), np.zeros(0),
                                         1e30, 1, 1, e3, False, False, 0.0, 0.0, np.zeros(0, np.int64), e3, e33,
                                         np.zeros(4))
    return R, V, C


def _lean(x, dth, dv, dt, at, rep=np.zeros(0, np.int64), bias6=np.zeros(6), sf6=np.zeros(6), h_ref=np.zeros(0),
          h_off=0.0, gains=None):
    gains = np.array(strapdown.HeightAiding().gains()) if gains is None else gains
    R, V, C = np.empty((len(at), 3)), np.empty((len(at), 3)), np.empty((len(at), 3, 3))
    n = dead_reckon_kernel(x, dth, dv, rep, bias6, sf6, dt, h_ref, h_off, gains, at, R, V, C)
    assert n == len(at)
    return R, V, C


def _assert_close(R, V, C, R2, V2, C2):
    assert np.abs(R - R2).max() < TOL_R_M
    assert np.abs(V - V2).max() < TOL_V_MPS
    assert np.abs(C - C2).max() < TOL_C


def test_lean_kernel_equals_run_kernel_errors_removed(voyage):
    dth, dv, dt, x0 = voyage
    n = len(dth)
    bias6 = np.array([3e-4, -2e-4, 1e-4, 2e-8, -1e-8, 3e-8])  # m/s^2, rad/s
    sf6 = np.array([2e-6, -1e-6, 3e-6, 50e-6, -20e-6, 10e-6])  # gyro, accel
    h_ref = 0.5 * np.sin(np.arange(n) * dt / 30.0)  # a varying height reference, m
    h_off = 0.7
    gains = np.array(strapdown.HeightAiding().gains())
    xa = x0.copy()
    R, V, C = _run_kernel(xa, (dth - bias6[3:6] * dt) / (1.0 + sf6[0:3]), (dv - bias6[0:3] * dt) / (1.0 + sf6[3:6]),
                          dt, h_ref + h_off, gains)
    at = np.r_[np.arange(0, n, 97), n - 1]
    xb = x0.copy()
    R2, V2, C2 = _lean(xb, dth, dv, dt, at, bias6=bias6, sf6=sf6, h_ref=h_ref, h_off=h_off, gains=gains)
    _assert_close(R[at], V[at], C[at], R2, V2, C2)
    # the whole kernel state (coning/sculling history, the height loop) carries on alike
    assert np.abs(xa - xb).max() < TOL_R_M
    # and a block continued from that state equals one unbroken run
    xc = x0.copy()
    k = n // 3
    R3a, _, _ = _lean(xc, dth[:k], dv[:k], dt, np.array([k - 1]), bias6=bias6, sf6=sf6, h_ref=h_ref[:k],
                      h_off=h_off, gains=gains)
    R3b, V3b, C3b = _lean(xc, dth[k:], dv[k:], dt, np.array([n - k - 1]), bias6=bias6, sf6=sf6, h_ref=h_ref[k:],
                          h_off=h_off, gains=gains)
    assert np.abs(R3a[0] - R[k - 1]).max() < TOL_R_M
    _assert_close(R[-1:], V[-1:], C[-1:], R3b, V3b, C3b)


def test_lean_kernel_bridges_a_gap_like_repeated_samples(voyage):
    dth, dv, dt, x0 = voyage
    dth, dv = dth[:20000].copy(), dv[:20000].copy()
    rep = np.ones(len(dth), np.int64)
    rep[[5000, 12000]] = [7, 30]  # two samples that stand for 7 and 30 intervals
    dth[rep > 1] *= rep[rep > 1, None]
    dv[rep > 1] *= rep[rep > 1, None]
    xa = x0.copy()
    gains = np.array(strapdown.HeightAiding().gains())
    R, V, C = _run_kernel(xa, np.repeat(dth / rep[:, None], rep, 0), np.repeat(dv / rep[:, None], rep, 0), dt,
                          np.zeros(int(rep.sum())), gains)
    end_of = np.cumsum(rep) - 1
    at = np.array([0, 4999, 5000, 5001, 11999, 12000, 19999])
    R2, V2, C2 = _lean(x0.copy(), dth, dv, dt, at, rep=rep, gains=gains)
    _assert_close(R[end_of[at]], V[end_of[at]], C[end_of[at]], R2, V2, C2)


def test_lean_kernel_float32_samples(voyage):
    dth, dv, dt, x0 = voyage
    th32, dv32 = dth[:30000].astype(np.float32), dv[:30000].astype(np.float32)
    gains = np.array(strapdown.HeightAiding().gains())
    R, V, C = _run_kernel(x0.copy(), th32.astype(float), dv32.astype(float), dt, np.zeros(len(th32)), gains)
    at = np.arange(99, len(th32), 100)
    R2, V2, C2 = _lean(x0.copy(), th32, dv32, dt, at, gains=gains)
    _assert_close(R[at], V[at], C[at], R2, V2, C2)


def test_lean_kernel_fast_vehicle_free_vertical():
    """300 m/s at 10 Hz (30 m a step: the latitude is computed afresh each step), turning, with the
    vertical channel free (no height loop)."""
    n, dt = 6000, 0.1
    lat, lon = 60.0 * DEG, 10.0 * DEG
    C_en = frames.C_en(lat, lon)
    x0 = strapdown.initial_state(frames.ecef_from_lla(lat, lon, 3000.0), C_en @ np.array([300.0, 0.0, 0.0]), C_en)
    assert 300.0 * dt > WARM_START_MAX_M
    rng = np.random.default_rng(7)
    t = np.arange(n) * dt
    dth = np.c_[1e-3 * np.sin(t / 5.0), 5e-4 * np.cos(t / 7.0), np.full(n, 0.02 * dt)] + rng.normal(0, 1e-7, (n, 3))
    dv = np.c_[0.1 * np.sin(t / 9.0) * dt, 6.0 * dt * np.ones(n), -9.81 * dt * np.ones(n)] + rng.normal(0, 1e-5, (n, 3))
    R, V, C = _run_kernel(x0.copy(), dth, dv, dt, np.zeros(n), np.zeros(3))
    at = np.arange(49, n, 50)
    R2, V2, C2 = _lean(x0.copy(), dth, dv, dt, at, gains=np.zeros(3))
    _assert_close(R[at], V[at], C[at], R2, V2, C2)


def test_level_frame_equals_geodetic_from_xyz():
    rng = np.random.default_rng(3)
    lat = np.r_[rng.uniform(-np.pi / 2, np.pi / 2, 2000), np.pi / 2, -np.pi / 2, 0.0]
    lon = np.r_[rng.uniform(-np.pi, np.pi, 2000), 0.0, 0.0, 1.0]
    h = np.r_[rng.uniform(-6000.0, 12000.0, 2000), 0.0, 10.0, -5.0]
    x, y, z = frames.xyz_from_geodetic(lat, lon, h)
    la, lo, hh = frames.geodetic_from_xyz(x, y, z)
    for i in range(len(x)):
        sl, cl, so, co, h_m = level_frame(x[i], y[i], z[i], 0.0, 1.0, False)
        assert abs(np.arctan2(sl, cl) - la[i]) < 1e-15
        if abs(cl) > 1e-9:
            assert abs(np.arctan2(so, co) - lo[i]) < 1e-14
        assert abs(h_m - hh[i]) < 1e-8
        # warm: from a latitude one WARM_START_MAX_M step (4e-8 rad) away
        d = WARM_START_MAX_M / 6.4e6
        sl2, cl2, _, _, h2 = level_frame(x[i], y[i], z[i], np.sin(la[i] + d), np.cos(la[i] + d), True)
        assert abs(np.arctan2(sl2, cl2) - la[i]) < 1e-15
        assert abs(h2 - hh[i]) < 1e-8
