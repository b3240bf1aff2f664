"""Position resets, full resets and velocity damping for every INS type (DOMAIN.md 5.3)."""
import numpy as np
import pytest
from helpers import horiz_error, run, stationary, vel_error_ned

from ins_fg import earth
from ins_fg.units import DEG, HOUR

TYPES = ["strapdown", "semi_analytic", "geometric", "analytic"]
W_S = earth.schuler_omega_radps(45.0 * DEG)


@pytest.mark.parametrize("ins_type", TYPES[1:])
def test_position_reset_bounds_error(ins_type):
    g = {"bias_degph": [0.01, 0.01, 0.0]}
    kw = dict(rate_hz=2.0, ins={"type": ins_type}, gyro=g, fixes={"interval_h": 1.0, "sigma_m": 5.0})
    free = run(stationary(12.0, **kw))
    reset = run(stationary(12.0, **kw, reset={"at_fixes": True}))
    assert reset.summary["resets_applied"] == 12 and reset.summary["resets_refused_by_gate"] == 0
    assert horiz_error(reset).max() < 0.3 * horiz_error(free).max()
    # resets move the computer, not the platform: the vertical error (tilt) is kept across a reset
    t = reset.truth.t_ns / 1e9
    k = np.searchsorted(t, 6 * HOUR)
    phi = reset.ins_state["phi_ned_rad"][:, :2]
    assert np.abs(phi[k] - phi[k - 1]).max() < 1e-3 * np.abs(phi[k - 1]).max() + 1e-9


@pytest.mark.parametrize("ins_type", TYPES)
def test_full_reset_removes_the_velocity_error(ins_type):
    """A 0.5 m/s initial velocity error, reset once per Schuler period (when the tilt it caused is
    back to zero and the position error too): a position reset leaves the Schuler oscillation
    going (amplitude dv/ws = 400 m); a full reset replaces the velocity, leaving only the
    reference error (0.01 m/s, so about 0.01/ws = 8 m)."""
    T_s = 2 * np.pi / W_S
    kw = dict(rate_hz=5.0, ins={"type": ins_type}, init={"vel_error_ned_mps": [0.5, 0.0, 0.0]},
              fixes={"interval_h": T_s / HOUR, "sigma_m": 1.0})
    pos = run(stationary(2.5, **kw, reset={"at_fixes": True, "kind": "position"}))
    full = run(stationary(2.5, **kw, reset={"at_fixes": True, "kind": "full", "vel_sigma_mps": 0.01}))
    after = pos.truth.t_ns / 1e9 > T_s + 1.0
    assert full.summary["resets_applied"] == 1
    assert horiz_error(pos)[after].max() > 300.0
    assert horiz_error(full)[after].max() < 30.0
    assert np.abs(vel_error_ned(full)[after, :2]).max() < 0.05
    # the position reset keeps the velocity error (and the tilt) across the reset
    k = np.argmax(after)
    assert np.abs(vel_error_ned(pos)[k] - vel_error_ned(pos)[k - 1]).max() < 0.01


def _damped(ins_type, zeta, k2, hours=3.0):
    dv0 = 0.1
    res = run(stationary(hours, rate_hz=5.0, ins={"type": ins_type}, init={"vel_error_ned_mps": [dv0, 0.0, 0.0]},
                         log={"enabled": True, "kind": "doppler", "sigma_mps": 0.0},
                         reset={"damping": True, "damping_ratio": zeta, "damping_k2": k2}))
    t = res.truth.t_ns / 1e9
    wn = W_S * np.sqrt(1 + k2)
    s = zeta * wn
    wd = wn * np.sqrt(1 - zeta**2)
    closed = dv0 * np.exp(-s * t) * (np.cos(wd * t) - s / wd * np.sin(wd * t))
    return vel_error_ned(res)[:, 0], closed, dv0


@pytest.mark.parametrize("ins_type", TYPES)
def test_velocity_damping_follows_the_damped_schuler_loop(ins_type):
    """s^2 + K1 s + ws^2 (1 + K2) = 0 with K1 = 2 zeta ws sqrt(1 + K2): the north velocity error
    decays as dv0 e^(-zeta wn t)(cos wd t - (zeta wn / wd) sin wd t)."""
    dv, closed, dv0 = _damped(ins_type, 0.5, 0.0)
    assert np.abs(dv - closed).max() < 0.05 * dv0
    assert np.abs(dv[-600:]).max() < 0.02 * dv0  # undamped it would still swing at full amplitude


def test_velocity_damping_with_k2_raises_the_loop_frequency():
    dv, closed, dv0 = _damped("semi_analytic", 0.3, 1.0, hours=2.0)
    assert np.abs(dv - closed).max() < 0.05 * dv0
