"""Sensor models of the platform INS types (book 1.2, 3.4) and scenario refusals."""
import numpy as np
import pytest
from helpers import ned_error, run, stationary

from ins_fg import cli
from ins_fg.errors import ScenarioError
from ins_fg.scenario import loads
from ins_fg.sensors.accel_dynamics import AxialDynamics, VibratingString, step_response
from ins_fg.sensors.floated_gyro import GSensitiveDrift
from ins_fg.sensors.model import AccelConfig, GyroConfig, build_accel, build_gyro
from ins_fg.units import DEG_PER_H, G0


@pytest.mark.parametrize("zeta", [0.2, 0.7])
def test_axial_step_response_matches_closed_form(zeta):
    w0 = 2 * np.pi * 50.0
    dt = 1e-4
    n = 1000
    term = AxialDynamics(w0, zeta, state=np.zeros((3, 2)))
    x = np.ones((n, 3)) * dt  # unit step in acceleration from rest, 0.1 s
    t = (np.arange(n) + 1) * dt
    # split into two blocks: the filter state carries over
    y = np.vstack([term.apply(x[:400], t[:400], dt), term.apply(x[400:], t[400:], dt)])
    # the output increments integrate y exactly: compare cumulative sums with the closed-form integral
    tf = np.linspace(0, t[-1], 200001)
    yc = step_response(tf, w0, zeta)
    integral = np.concatenate([[0.0], np.cumsum(0.5 * (yc[1:] + yc[:-1]) * np.diff(tf))])
    assert np.allclose(np.cumsum(y[:, 0]), np.interp(t, tf, integral), rtol=0, atol=1e-8)
    # overshoot of the closed form is exp(-zeta pi / sqrt(1 - zeta^2))
    over = y[:, 1].max() / dt - 1.0
    assert over == pytest.approx(np.exp(-zeta * np.pi / np.sqrt(1 - zeta**2)), rel=0.02)


def test_axial_settled_start_has_no_transient():
    term = AxialDynamics(2 * np.pi * 300.0, 0.7)
    x = np.tile([0.0, 0.0, -9.8 * 0.1], (50, 1))
    y = term.apply(x, None, 0.1)
    assert np.allclose(y, x, rtol=1e-12, atol=1e-15)


def test_string_differential_pair_cancels_even_orders():
    single = VibratingString(40000.0, 400.0 / G0, differential=False)
    pair = VibratingString(40000.0, 400.0 / G0, differential=True)
    k = pair.kappa_per_mps2
    W = np.linspace(-3 * G0, 3 * G0, 61)
    e_pair = pair.reading_mps2(W) - W
    e_single = single.reading_mps2(W) - W
    # even part of the error: zero for the pair (to round-off), -kappa W^2/4 (+ 4th order) for one string
    even_pair = 0.5 * (e_pair + e_pair[::-1])
    even_single = 0.5 * (e_single + e_single[::-1])
    assert np.abs(even_pair).max() < 1e-12 * G0
    assert even_single[-1] == pytest.approx(-k * W[-1] ** 2 / 4 - 5 * k**3 * W[-1] ** 4 / 64, rel=1e-3)
    # the pair's leading error is the cubic kappa^2 W^3 / 8
    assert e_pair[-1] == pytest.approx(k**2 * W[-1] ** 3 / 8, rel=0.01)
    f1, f2 = pair.frequencies_hz(np.array([G0]))
    assert f1[0] > 40000.0 > f2[0] and (f1 - f2)[0] == pytest.approx(2 * 400.0, rel=1e-3)


def test_floated_gyro_g_sensitive_drift():
    D_I, D_S, D_IS = np.array([1e-8, 2e-8, 3e-8]), np.array([4e-8, 5e-8, 6e-8]), np.array([1e-9, 2e-9, 3e-9])
    term = GSensitiveDrift(D_I, D_S, D_IS)
    f = np.array([[0.3, -0.2, -9.8], [0.0, 1.0, -9.8]])
    d = term.drift_radps(f)
    fs = f[:, [2, 2, 0]]
    assert np.allclose(d, D_I * f + D_S * fs + D_IS * f * fs)
    # scenario units: deg/h per g and deg/h per g^2; x-gyro on a level platform sees f_S = -g
    cfg = GyroConfig(model="floated", mass_unbalance_degph_per_g=[0.0, 0.01, 0, 0, 0, 0])
    m = build_gyro(cfg, np.random.default_rng(0))
    y = m.corrupt(np.zeros((1, 3)), np.array([1.0]), 1.0, f_mps2=np.array([[0.0, 0.0, -G0]]))
    assert y[0, 0] == pytest.approx(-0.01 * DEG_PER_H)
    with pytest.raises(ValueError, match="f_mps2"):
        m.corrupt(np.zeros((1, 3)), np.array([1.0]), 1.0)


def test_floated_gyro_on_platform_drifts_like_its_equivalent_bias():
    """Mass unbalance along the spin axis (vertical) of the east gyro on a level platform is a
    constant drift -D_S g: the INS errors equal those of a bias of that size."""
    D = 0.01
    a = run(stationary(6.0, rate_hz=2.0, ins={"type": "semi_analytic", "azimuth": "north"},
                       gyro={"model": "floated", "mass_unbalance_degph_per_g": [0, 0, 0, D, 0, 0]}))
    b = run(stationary(6.0, rate_hz=2.0, ins={"type": "semi_analytic", "azimuth": "north"},
                       gyro={"bias_degph": [0.0, -D, 0.0]}))
    ea, _ = ned_error(a)
    eb, _ = ned_error(b)
    assert np.abs(eb).max() > 1000.0
    assert np.abs(ea - eb).max() < 0.01 * np.abs(eb).max()


def test_torquer_scale_factor_acts_on_the_command():
    """A torquer reading 1000 ppm high turns the platform 1000 ppm faster than Earth rate: an
    extra drift k Omega_ie in the level frame, like a gyro bias of -k Omega."""
    k = 1000.0
    a = run(stationary(6.0, rate_hz=2.0, ins={"type": "semi_analytic", "azimuth": "north"},
                       gyro={"model": "floated", "torquer_scale_factor_ppm": [k, 0.0, 0.0]}))
    W = 7.292115e-5 * np.cos(np.radians(45.0))
    b = run(stationary(6.0, rate_hz=2.0, ins={"type": "semi_analytic", "azimuth": "north"},
                       gyro={"bias_degph": [-k * 1e-6 * W / DEG_PER_H, 0.0, 0.0]}))
    ea, _ = ned_error(a)
    eb, _ = ned_error(b)
    assert np.abs(ea - eb).max() < 0.01 * np.abs(eb).max()


def test_accel_models_compose_with_error_terms():
    for model in ("axial", "string", "pendulous"):
        m = build_accel(AccelConfig(model=model, bias_ug=[100.0, 0, 0]), np.random.default_rng(0))
        x = np.tile([0.0, 0.0, -G0 * 0.01], (100, 1))
        y = m.corrupt(x.copy(), (np.arange(100) + 1) * 0.01, 0.01)
        assert y[-1, 0] / 0.01 == pytest.approx(100e-6 * G0, rel=1e-6)


@pytest.mark.parametrize("text,key", [
    ("[ins]\ntype = 'strapdown'\n[gyro]\nmodel = 'esg'\n", "gyro.model"),
    ("[ins]\ntype = 'semi_analytic'\n[gyro]\nmodel = 'esg'\n", "gyro.model"),
    ("[ins]\ntype = 'semi_analytic'\n[accel]\nmodel = 'axial'\ndamping_ratio = -0.2\n", "accel.damping_ratio"),
    ("[ins]\ntype = 'semi_analytic'\n[accel]\nmodel = 'axial'\nnatural_freq_hz = 0.0\n", "accel.natural_freq_hz"),
    ("[accel]\nmodel = 'string'\nstring_scale_hz_per_g = 2000.0\n", "accel.string_scale_hz_per_g"),
    ("[accel]\nmodel = 'string'\nstring_f0_hz = -1.0\n", "accel.string_f0_hz"),
    ("[accel]\nmodel = 'axial'\ncross_coupling_ug_per_g2 = 10.0\n", "accel.cross_coupling_ug_per_g2"),
    ("[gyro]\nmass_unbalance_degph_per_g = 0.01\n", "gyro.mass_unbalance_degph_per_g"),
    ("[gyro]\ntorquer_scale_factor_ppm = 10.0\n", "gyro.torquer_scale_factor_ppm"),
    ("[ins]\ntype = 'semi_analytic'\n[gyro]\nlock_in_degph = 100.0\ndither = false\n", "gyro.lock_in_degph"),
    ("[ins]\ntype = 'geometric'\nrotation = 'single_axis'\n", "ins.rotation"),
    ("[ins]\ntype = 'geometric'\n[gyro]\ntorquer_scale_factor_ppm = 10.0\n", "gyro.torquer_scale_factor_ppm"),
    ("[reset]\ndamping = true\n", "reset.damping"),
    ("[reset]\ndamping_ratio = -0.5\n", "reset.damping_ratio"),
    ("[reset]\ndamping_k2 = -2.0\n", "reset.damping_k2"),
    ("[reset]\nkind = 'half'\n", "reset.kind"),
    ("[ins]\ntype = 'semi_analytic'\nazimuth = 'north'\n[voyage]\nduration_h = 1\nroute = [[89.0, 0.0], [89.0, 180.0]]\n",
     "ins.azimuth"),
])
def test_bad_platform_scenarios_name_the_key(text, key):
    if "[voyage]" not in text:
        text = "[voyage]\nduration_h = 1\n" + text
    with pytest.raises(ScenarioError, match=key.replace(".", r"\.")):
        loads(text)


def test_cli_refuses_north_pointing_over_the_pole(tmp_path, capsys):
    p = tmp_path / "polar.toml"
    p.write_text("[voyage]\nduration_h = 1\nroute = [[89.0, 0.0], [89.9, 90.0], [89.0, 180.0]]\n"
                 "[ins]\ntype = 'semi_analytic'\nazimuth = 'north'\n")
    assert cli.main(["simulate", str(p), "-o", str(tmp_path / "x.mcap"), "-q"]) == 2
    err = capsys.readouterr().err
    assert "ins.azimuth" in err and "wander" in err and "Traceback" not in err
    assert not (tmp_path / "x.mcap").exists()
    assert cli.main(["simulate", "polar", "--ins", "semi_analytic", "-o", str(tmp_path / "y.mcap"), "-q", "--hours", "0.02",
                     "--rate", "5"]) == 0


def test_platform_log_has_state_topic_and_reruns_bit_identical(tmp_path):
    from ins_fg.io.mcap_log import read_log

    out = tmp_path / "semi.mcap"
    assert cli.main(["simulate", "default", "--ins", "semi_analytic", "-o", str(out), "--hours", "0.1", "--rate", "5",
                     "--seed", "4", "-q"]) == 0
    log = read_log(out)
    assert not log.warnings and {"/truth/nav", "/ins/nav"} <= set(log.nav)
    st = log.json_topics["/ins/state"]
    assert len(st) == len(log.nav["/ins/nav"]) == 360
    assert {"t_s", "phi_ned_rad", "psi_ned_rad", "wander_deg", "gyro_error_degph", "accel_error_ug"} <= set(st[0])
    assert log.imu_dv_mps.shape == (1800, 3)
    # the accelerometers of a level platform read -g along its down axis
    assert np.mean(log.imu_dv_mps[:, 2]) / 0.2 == pytest.approx(-9.806, rel=1e-3)
    p = tmp_path / "again.toml"
    p.write_text(log.metadata["ins_fg.run"]["scenario_toml"])
    again = tmp_path / "again.mcap"
    assert cli.main(["simulate", str(p), "-o", str(again), "-q"]) == 0
    assert again.read_bytes() == out.read_bytes()
