"""Covariance analysis against 30 runs of the nonlinear simulator (issue 12, "Covariance matches
Monte Carlo"), strapdown and semi-analytic.

Why not "the 30-run RMS within +-15 % of the predicted sigma at every reported time": the RMS of
30 runs scatters by about 1/sqrt(2 x 30) = 13 % (1 sd) even when the covariance is exact, so an
exact model would fail that check at a single time about 1 time in 8 and at several times far
more often. The claim is split into two checks that can fail only for a real disagreement:

1. **Paired (the nonlinearity itself).** The constant sources (gyro and accelerometer turn-on
   biases) of each nonlinear run are drawn by the simulator and recorded in its summary; the
   linear error model is driven with exactly those values. There is no sampling scatter between
   the two, so the RMS over the runs of (nonlinear minus linear) north/east error must stay under
   1 % of the predicted horizontal sigma at every reported time. Measured: 2e-4 at most (the
   neglected second-order terms of error angles of 1e-5 rad); a wrong frame, sign or gain shows
   as tens of per cent. The check is deterministic (no sampling scatter), so its false-failure
   probability is nil. Together with ``test_covariance_matches_linear_monte_carlo``
   (200 linear-model runs within +-15 %, 3 sd, of the covariance), this ties the nonlinear runs to
   the covariance tightly.
2. **Pooled chi-square (every random linear source at once, Markov and white noise too, whose
   realisations the simulator does not record).** With the predicted 2x2 north/east covariance P,
   ``q = sum_runs d^T P^-1 d`` is chi-square with 2 x 30 = 60 degrees of freedom when the
   covariance is right (the errors are Gaussian: linear in Gaussian inputs). Each reported time is
   checked against the two-sided band of probability 1 - 0.001/K (K reported times, Bonferroni),
   so the chance that a correct covariance fails a curve is at most 0.1 %, whatever the
   correlation between times; with 2 curves per INS type and 2 types, at most 0.4 % for this file.

The voyage is 4 h on the default route (calm sea, so the trajectory is the same for every seed
and the linear model sees exactly the simulator's truth), IMU at 1 Hz, hourly reported times, the
study's default seeds (``seed_for(0, r)``). With other seeds the 30-run RMS ratio moves by the
13 % of sampling (e.g. 1.22 at every time with ``seed_for(7, r)``, whose 30 gyro turn-on biases
happen to have an RMS 1.23 sigma), inside the chi-square band.
"""
from __future__ import annotations

import numpy as np
import pytest
from scipy import stats

from ins_fg.ins import error_model as em
from ins_fg.scenario import load, with_overrides
from ins_fg.simulate import simulate
from ins_fg.study import covariance as cv
from ins_fg.study.executor import seed_for
from ins_fg.study.runs import nav_errors

RUNS = 30
HOURS = 4.0
SAMPLE_S = 60.0
ALPHA = 1e-3  # per curve, over all its reported times
PAIRED_TOL = 0.01  # of the predicted horizontal sigma (measured: 2e-4 at most)
CALM = {"sea.roll_amp_deg": 0.0, "sea.pitch_amp_deg": 0.0, "sea.yaw_amp_deg": 0.0, "sea.heave_amp_m": 0.0}


def _base(ins_type: str):
    return with_overrides(load("default"), **{"voyage.duration_h": HOURS, "ins.type": ins_type, "ins.rate_hz": 1.0,
                                              "ins.nav_rate_hz": 0.1, **CALM})


def _only(sc, sources) -> dict:
    """Overrides that leave exactly ``sources`` switched on."""
    over = cv.alone_overrides(sources[0])
    for s in sources[1:]:
        over.update(s.keys)
    return over


def _runs(sc, over: dict) -> tuple[np.ndarray, np.ndarray, list]:
    """North/east errors (runs, n, 2) on the 60 s grid from 60 s, grid times, summaries."""
    d, summ = [], []
    for r in range(RUNS):
        res = simulate(with_overrides(sc, **{**over, "scenario.seed": seed_for(0, r)}))
        e = nav_errors(res.ins.t_ns, res.ins.r_e_m, res.truth.r_e_m, sample_s=SAMPLE_S)
        d.append(np.c_[e["n_m"], e["e_m"]])
        summ.append(res.summary)
    return np.asarray(d), np.asarray(e["t_s"]), summ


def _cov_ne(inp, sources) -> np.ndarray:
    """Predicted north/east covariance (n, 2, 2) of independent sources together, m^2."""
    P = np.zeros((len(inp.t_s), 2, 2))
    for s in sources:
        c = cv.covariance(inp, s)
        P[:, 0, 0] += c["sigma_n_m"] ** 2
        P[:, 1, 1] += c["sigma_e_m"] ** 2
        P[:, 0, 1] += c["cov_ne_m2"]
    P[:, 1, 0] = P[:, 0, 1]
    return P


def _chi2_band(k: int) -> tuple[float, float]:
    dof = 2 * RUNS
    return stats.chi2.ppf(ALPHA / (2 * k), dof), stats.chi2.ppf(1 - ALPHA / (2 * k), dof)


@pytest.mark.parametrize("ins_type", ["strapdown", "semi_analytic"])
def test_covariance_matches_nonlinear_monte_carlo(ins_type):
    sc = _base(ins_type)
    t = np.arange(0.0, HOURS * 3600.0 + 1, SAMPLE_S)
    inp, _ = cv.model_inputs(sc.to_dict(), t)
    srcs = {s.name: s for s in cv.sources_of(sc)}
    rep = np.arange(60, len(t), 60)  # every hour (model index; the runs' grid starts at 60 s)
    lo, hi = _chi2_band(len(rep))

    # 1. paired: the turn-on biases the simulator drew, through the linear model
    const = [srcs["gyro_bias"], srcs["accel_bias"]]
    d, t_grid, summ = _runs(sc, _only(sc, const))
    np.testing.assert_allclose(t_grid, t[1:])
    lin = np.empty_like(d)
    for r, s in enumerate(summ):
        u = np.r_[s["gyro_truth"]["ConstantBias"]["bias"], s["accel_truth"]["ConstantBias"]["bias"]]
        lin[r] = cv.position_ned(inp, em.propagate(inp, np.zeros(em.N_STATES), u))[1:, :2]
    P = _cov_ne(inp, const)
    sig_h = np.sqrt(P[:, 0, 0] + P[:, 1, 1])[rep]
    diff = np.sqrt(np.mean(np.sum((d - lin) ** 2, axis=2), axis=0))[rep - 1]
    assert np.all(diff < PAIRED_TOL * sig_h), (ins_type, diff / sig_h)
    assert np.sqrt(np.mean(np.sum(d**2, axis=2), axis=0))[-1] > 100.0  # the biases do move the INS

    def q_of(d, P):
        Pi = np.linalg.inv(P[rep])
        x = d[:, rep - 1, :]
        return np.einsum("rki,kij,rkj->k", x, Pi, x)

    q = q_of(d, P)
    assert np.all((q > lo) & (q < hi)), (ins_type, "turn-on biases", q / (2 * RUNS))

    # 2. pooled chi-square: every random source of the linear model at once
    rnd = [s for s in srcs.values() if s.kind in ("constant", "markov", "random_walk", "white")]
    assert {s.name for s in rnd} >= {"gyro_markov", "gyro_arw", "accel_markov", "accel_vrw"}
    d, _, _ = _runs(sc, _only(sc, rnd))
    q = q_of(d, _cov_ne(inp, rnd))
    assert np.all((q > lo) & (q < hi)), (ins_type, "all random sources", q / (2 * RUNS))
