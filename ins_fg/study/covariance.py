"""Covariance analysis of an INS with the linear error model, one error source at a time.

Each error source of a scenario's ``[gyro]``, ``[accel]`` and ``[init]`` sections becomes a
:class:`Source`. Random sources are propagated as covariances through the error model of
:mod:`ins_fg.ins.error_model` (``x' = F x + G u``: position, velocity and platform errors in the
true wander frame, and the height loop's integrator; the height-aiding gains of the scenario's
``ins.height_tau_s``), augmented with the source's own state where it has one:

=============  ==================================================  ===============================
kind           model (per axis, in the sensor-platform axes)        augmented state, noise PSD
=============  ==================================================  ===============================
constant       random turn-on bias, 1-sigma ``sigma``               ``b' = 0``, ``P_b(0) = sigma^2``
markov         first-order Markov, ``sigma``, ``tau``               ``b' = -b/tau + w``, ``2 sigma^2/tau``
random_walk    rate random walk, ``q`` (unit^2/s^3)                 ``b' = w``, ``q``
white          angle / velocity random walk, PSD ``q``              none: ``u = w``, ``q``
fixed          a known bias vector (deterministic)                  mean propagated, no covariance
initial        the ``[init]`` errors (deterministic)                mean propagated, no covariance
=============  ==================================================  ===============================

Over each interval the system matrix is taken at the interval's midpoint (the mean of the end
values, as :func:`ins_fg.ins.error_model.propagate` does) and discretised exactly with Van
Loan's method, ``expm([[-A, Q], [0, A^T]] dt)``. The reported numbers are the 1-sigma of the
north and east position errors (the position covariance turned into NED with ``C_nw``) and the
horizontal RMS ``sqrt(P_nn + P_ee)`` (plus the mean for the deterministic sources).

:func:`linear_monte_carlo` samples the same sources and runs them through
:func:`ins_fg.ins.error_model.propagate`, an independent path: the covariance recursion and the
sampled runs share only ``F`` and ``G``.

Not in the linear model (scale factors, misalignments, quantisation, harmonic drift, lock-in,
g-sensitive drift, pick-off errors, damping) are listed as *nonlinear-only* sources: the error
budget shows them from the nonlinear simulator's Monte Carlo alone.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass, field

import numpy as np
from numpy.typing import NDArray

from ..ins import error_model as em
from ..units import DEG, DEG_PER_H, DEG_PER_H_RTH, DEG_PER_RTH, HOUR, MICRO_G, UG_PER_RTHZ

N_X = em.N_STATES
I_POS = slice(0, 3)
"""Position-error states (wander frame) of the error model."""

GYRO_ERROR_KEYS = {"bias_degph": [0.0] * 3, "bias_sigma_degph": 0.0, "arw_deg_rth": 0.0, "markov_sigma_degph": 0.0,
                   "rrw_degph_rth": 0.0, "harmonic_amp_degph": [0.0] * 3, "scale_factor_ppm": [0.0] * 3,
                   "scale_factor_asym_ppm": [0.0] * 3, "misalignment_arcsec": [0.0] * 6, "quantum_arcsec": 0.0,
                   "lock_in_degph": 0.0, "dither_arw_deg_rth": 0.0, "mass_unbalance_degph_per_g": [0.0] * 6,
                   "anisoelastic_degph_per_g2": [0.0] * 3, "torquer_scale_factor_ppm": [0.0] * 3}
ACCEL_ERROR_KEYS = {"bias_ug": [0.0] * 3, "bias_sigma_ug": 0.0, "vrw_ug_rthz": 0.0, "markov_sigma_ug": 0.0,
                    "scale_factor_ppm": [0.0] * 3, "misalignment_arcsec": [0.0] * 6, "quantum_mps": 0.0,
                    "cross_coupling_ug_per_g2": [0.0] * 3}
INIT_KEYS = {"pos_error_ned_m": [0.0] * 3, "vel_error_ned_mps": [0.0] * 3, "att_error_deg": [0.0] * 3}
INS_ERROR_KEYS = {"pickoff_bias_arcsec": [0.0] * 3, "pickoff_noise_arcsec": 0.0}


@dataclass
class Source:
    """One error source of the budget.

    Attributes
    ----------
    name : str
        e.g. ``"gyro_bias"``.
    label : str
        Human-readable, with the value and unit.
    kind : {"constant", "markov", "random_walk", "white", "fixed", "initial", "nonlinear_only"}
    sensor : {"gyro", "accel", None}
    sigma : float
        1-sigma per axis (SI: rad/s, m/s^2) of constant and Markov sources.
    tau_s : float
        Markov correlation time, s.
    q : float
        Noise PSD of white and random-walk sources (SI: rad^2/s or (m/s)^2/s; rad^2/s^3 or m^2/s^5).
    mean : list
        The fixed bias (3,) in SI, or the initial state (7,) in error-model units.
    keys : dict
        Scenario keys (dotted) that switch this source on alone in the nonlinear simulator.
    """

    name: str
    label: str
    kind: str
    sensor: str | None = None
    sigma: float = 0.0
    tau_s: float = 0.0
    q: float = 0.0
    mean: list = field(default_factory=list)
    keys: dict = field(default_factory=dict)

    @property
    def linear(self) -> bool:
        """Whether the linear error model covers this source."""
        return self.kind != "nonlinear_only"


def source_from_dict(d: dict) -> Source:
    return Source(**d)


def sources_of(sc) -> list[Source]:
    """The error sources of a scenario, in a fixed order; zero terms are left out."""
    g, a, i = sc.gyro, sc.accel, sc.init
    out: list[Source] = []

    def add(name, label, kind, sensor=None, keys=None, **kw):
        out.append(Source(name, label, kind, sensor, keys=keys or {}, **kw))

    if g.bias_sigma_degph > 0:
        add("gyro_bias", f"gyro turn-on bias {g.bias_sigma_degph:g} deg/h", "constant", "gyro",
            {"gyro.bias_sigma_degph": g.bias_sigma_degph}, sigma=g.bias_sigma_degph * DEG_PER_H)
    if any(g.bias_degph):
        add("gyro_bias_fixed", f"gyro fixed bias {list(g.bias_degph)} deg/h", "fixed", "gyro",
            {"gyro.bias_degph": list(g.bias_degph)}, mean=(np.asarray(g.bias_degph) * DEG_PER_H).tolist())
    if g.markov_sigma_degph > 0:
        add("gyro_markov", f"gyro Markov {g.markov_sigma_degph:g} deg/h, {g.markov_tau_h:g} h", "markov", "gyro",
            {"gyro.markov_sigma_degph": g.markov_sigma_degph, "gyro.markov_tau_h": g.markov_tau_h},
            sigma=g.markov_sigma_degph * DEG_PER_H, tau_s=g.markov_tau_h * HOUR)
    if g.rrw_degph_rth > 0:
        add("gyro_rrw", f"gyro rate random walk {g.rrw_degph_rth:g} deg/h/sqrt(h)", "random_walk", "gyro",
            {"gyro.rrw_degph_rth": g.rrw_degph_rth}, q=(g.rrw_degph_rth * DEG_PER_H_RTH) ** 2)
    if g.arw_deg_rth > 0:
        add("gyro_arw", f"gyro angle random walk {g.arw_deg_rth:g} deg/sqrt(h)", "white", "gyro",
            {"gyro.arw_deg_rth": g.arw_deg_rth}, q=(g.arw_deg_rth * DEG_PER_RTH) ** 2)
    if a.bias_sigma_ug > 0:
        add("accel_bias", f"accelerometer turn-on bias {a.bias_sigma_ug:g} micro-g", "constant", "accel",
            {"accel.bias_sigma_ug": a.bias_sigma_ug}, sigma=a.bias_sigma_ug * MICRO_G)
    if any(a.bias_ug):
        add("accel_bias_fixed", f"accelerometer fixed bias {list(a.bias_ug)} micro-g", "fixed", "accel",
            {"accel.bias_ug": list(a.bias_ug)}, mean=(np.asarray(a.bias_ug) * MICRO_G).tolist())
    if a.markov_sigma_ug > 0:
        add("accel_markov", f"accelerometer Markov {a.markov_sigma_ug:g} micro-g, {a.markov_tau_h:g} h", "markov",
            "accel", {"accel.markov_sigma_ug": a.markov_sigma_ug, "accel.markov_tau_h": a.markov_tau_h},
            sigma=a.markov_sigma_ug * MICRO_G, tau_s=a.markov_tau_h * HOUR)
    if a.vrw_ug_rthz > 0:
        add("accel_vrw", f"accelerometer white noise {a.vrw_ug_rthz:g} micro-g/sqrt(Hz)", "white", "accel",
            {"accel.vrw_ug_rthz": a.vrw_ug_rthz}, q=(a.vrw_ug_rthz * UG_PER_RTHZ) ** 2)
    if any(i.pos_error_ned_m) or any(i.vel_error_ned_mps) or any(i.att_error_deg):
        add("initial", f"initial errors pos {list(i.pos_error_ned_m)} m, vel {list(i.vel_error_ned_mps)} m/s, "
                       f"att {list(i.att_error_deg)} deg", "initial", None,
            {"init.pos_error_ned_m": list(i.pos_error_ned_m), "init.vel_error_ned_mps": list(i.vel_error_ned_mps),
             "init.att_error_deg": list(i.att_error_deg)})
    # terms outside the linear model: nonlinear Monte Carlo only
    for key, label in (("scale_factor_ppm", "gyro scale factor {} ppm"), ("misalignment_arcsec", "gyro misalignment {} arcsec"),
                       ("harmonic_amp_degph", "gyro harmonic drift {} deg/h")):
        v = getattr(g, key)
        if any(v):
            keys = {f"gyro.{key}": list(v)}
            if key == "harmonic_amp_degph":
                keys["gyro.harmonic_period_h"] = g.harmonic_period_h
            add(f"gyro_{key.rsplit('_', 1)[0]}", label.format(list(v)), "nonlinear_only", "gyro", keys)
    if g.quantum_arcsec > 0:
        add("gyro_quantum", f"gyro quantisation {g.quantum_arcsec:g} arcsec", "nonlinear_only", "gyro",
            {"gyro.quantum_arcsec": g.quantum_arcsec})
    for key, label in (("scale_factor_ppm", "accelerometer scale factor {} ppm"),
                       ("misalignment_arcsec", "accelerometer misalignment {} arcsec")):
        v = getattr(a, key)
        if any(v):
            add(f"accel_{key.rsplit('_', 1)[0]}", label.format(list(v)), "nonlinear_only", "accel", {f"accel.{key}": list(v)})
    return out


def alone_overrides(src: Source) -> dict:
    """Dotted-key overrides that leave ``src`` as the only error of a scenario."""
    over = {f"gyro.{k}": v for k, v in GYRO_ERROR_KEYS.items()}
    over.update({f"accel.{k}": v for k, v in ACCEL_ERROR_KEYS.items()})
    over.update({f"init.{k}": v for k, v in INIT_KEYS.items()})
    over.update({f"ins.{k}": v for k, v in INS_ERROR_KEYS.items()})
    over.update({"reset.at_fixes": False, "reset.damping": False})
    over.update(src.keys)
    return over


def model_inputs(scenario: dict, t_s, name: str = "scenario"):
    """The error model's trajectory inputs for a scenario dict at times ``t_s`` (the simulator's own
    truth for the scenario's seed), and the scenario."""
    from ..scenario import from_dict
    from ..simulate import build_truth

    sc = from_dict(scenario, name=name)
    traj = build_truth(sc, np.random.default_rng(sc.seed).spawn(7)[0])
    return em.trajectory_inputs(traj, np.asarray(t_s, float), sc.ins.type, sc.ins.azimuth,
                                height_tau_s=sc.ins.height_tau_s), sc


def _G_cols(G: NDArray, sensor: str) -> NDArray:
    return G[..., em.IDX_GYRO] if sensor == "gyro" else G[..., em.IDX_ACCEL]


def position_ned(inp, x: NDArray) -> NDArray:
    """North, east, down position errors (..., n, 3), m, from error-model states (..., n, N_STATES)."""
    return np.einsum("nij,...nj->...ni", inp.C_nw, np.asarray(x)[..., I_POS])


def _van_loan(A: NDArray, Qc: NDArray, dt: NDArray) -> tuple[NDArray, NDArray]:
    """Discrete transition and process noise of ``x' = A x + w`` (E[w w^T] = Qc delta) over ``dt``;
    stacks (n, m, m)."""
    n, m, _ = A.shape
    M = np.zeros((n, 2 * m, 2 * m))
    M[:, :m, :m] = -A * dt[:, None, None]
    M[:, :m, m:] = Qc * dt[:, None, None]
    M[:, m:, m:] = np.swapaxes(A, -1, -2) * dt[:, None, None]
    E = em.expm_stack(M)
    Phi = np.swapaxes(E[:, m:, m:], -1, -2)
    Qd = Phi @ E[:, :m, m:]
    return Phi, 0.5 * (Qd + np.swapaxes(Qd, -1, -2))


def augmented(inp, src: Source) -> tuple[NDArray, NDArray, NDArray, NDArray]:
    """Midpoint system ``A`` (n-1, m, m), noise PSD ``Qc`` (n-1, m, m), initial covariance ``P0`` (m, m) and
    initial mean ``z0`` (m,) of one source."""
    F, G = em.system_matrices(inp)
    Fm = 0.5 * (F[1:] + F[:-1])
    Gm = 0.5 * (G[1:] + G[:-1])
    n = len(Fm)
    if src.kind in ("constant", "markov", "random_walk", "fixed"):
        m = N_X + 3
        A = np.zeros((n, m, m))
        A[:, :N_X, :N_X] = Fm
        A[:, :N_X, N_X:] = _G_cols(Gm, src.sensor)
        Qc = np.zeros((n, m, m))
        P0 = np.zeros((m, m))
        z0 = np.zeros(m)
        if src.kind == "markov":
            A[:, N_X:, N_X:] = -np.eye(3) / src.tau_s
            Qc[:, N_X:, N_X:] = np.eye(3) * 2.0 * src.sigma**2 / src.tau_s
        if src.kind in ("constant", "markov"):
            P0[N_X:, N_X:] = np.eye(3) * src.sigma**2
        if src.kind == "random_walk":
            Qc[:, N_X:, N_X:] = np.eye(3) * src.q
        if src.kind == "fixed":
            z0[N_X:] = src.mean
        return A, Qc, P0, z0
    if src.kind == "white":
        Gs = _G_cols(Gm, src.sensor)
        return Fm, src.q * Gs @ np.swapaxes(Gs, -1, -2), np.zeros((N_X, N_X)), np.zeros(N_X)
    if src.kind == "initial":
        return Fm, np.zeros_like(Fm), np.zeros((N_X, N_X)), np.asarray(src.mean, float)
    raise ValueError(f"source {src.name!r}: kind {src.kind!r} is not in the linear model")


def covariance(inp, src: Source) -> dict:
    """Covariance analysis of one source along the trajectory inputs ``inp`` (times ``inp.t_s``).

    Returns
    -------
    dict
        ``sigma_n_m``, ``sigma_e_m`` (n,) 1-sigma of the north and east position errors (m),
        ``cov_ne_m2`` (n,) their covariance (m^2),
        ``mean_n_m``, ``mean_e_m`` (n,) the mean (deterministic sources), and ``rms_h_m`` (n,)
        ``sqrt(P_nn + P_ee + mean_n^2 + mean_e^2)``, m.
    """
    if src.kind == "initial" and len(src.mean) != N_X:
        raise ValueError("initial source needs its 7-state mean (see initial_source)")
    A, Qc, P0, z0 = augmented(inp, src)
    dt = np.diff(inp.t_s)
    Phi, Qd = _van_loan(A, Qc, dt)
    n = len(inp.t_s)
    P = P0.copy()
    z = z0.copy()
    Ppos = np.zeros((n, 3, 3))
    zpos = np.zeros((n, 3))
    Ppos[0], zpos[0] = P[I_POS, I_POS], z[I_POS]
    for k in range(n - 1):
        P = Phi[k] @ P @ Phi[k].T + Qd[k]
        z = Phi[k] @ z
        Ppos[k + 1], zpos[k + 1] = P[I_POS, I_POS], z[I_POS]
    C = inp.C_nw
    P_ned = C @ Ppos @ np.swapaxes(C, -1, -2)
    m_ned = np.einsum("nij,nj->ni", C, zpos)
    var = np.maximum(np.stack([P_ned[:, 0, 0], P_ned[:, 1, 1]], axis=-1), 0.0)
    mean = m_ned[:, :2]
    return {"sigma_n_m": np.sqrt(var[:, 0]), "sigma_e_m": np.sqrt(var[:, 1]), "cov_ne_m2": P_ned[:, 0, 1],
            "mean_n_m": mean[:, 0], "mean_e_m": mean[:, 1], "rms_h_m": np.sqrt(var.sum(axis=1) + (mean**2).sum(axis=1))}


def initial_source(src: Source, inp) -> Source:
    """The ``initial`` source with its mean set to the error-model state at t = 0."""
    k = src.keys
    x0 = em.initial_state(inp, k.get("init.pos_error_ned_m", [0] * 3), k.get("init.vel_error_ned_mps", [0] * 3),
                          np.asarray(k.get("init.att_error_deg", [0] * 3), float) * DEG)
    return Source(**{**asdict(src), "mean": x0.tolist()})


def linear_monte_carlo(inp, src: Source, runs: int, rng: np.random.Generator) -> NDArray:
    """Sampled runs of the linear error model for one source: NED position errors (runs, n, 3), m,
    at ``inp.t_s``.

    Sensor errors are drawn at the times ``inp.t_s`` and fed to
    :func:`ins_fg.ins.error_model.propagate` as per-sample inputs: a white input of PSD ``q`` as
    independent samples of variance ``q / dt``, a Markov bias by its exact first-order recursion
    started in its steady state, a random walk by its cumulative sum.
    """
    t = np.asarray(inp.t_s, float)
    n = len(t)
    dt = np.diff(t)
    out = np.zeros((runs, n, 3))
    col = slice(0, 3) if src.sensor == "gyro" else slice(3, 6)
    x0 = np.asarray(src.mean, float) if src.kind == "initial" else np.zeros(N_X)
    for r in range(runs):
        u = np.zeros((n, em.N_SENSOR_INPUTS))
        if src.kind == "constant":
            u[:, col] = src.sigma * rng.standard_normal(3)
        elif src.kind == "fixed":
            u[:, col] = src.mean
        elif src.kind == "markov":
            b = np.zeros((n, 3))
            b[0] = src.sigma * rng.standard_normal(3)
            phi = np.exp(-dt / src.tau_s)
            w = rng.standard_normal((n - 1, 3)) * (src.sigma * np.sqrt(1.0 - phi**2))[:, None]
            for k in range(n - 1):
                b[k + 1] = phi[k] * b[k] + w[k]
            u[:, col] = b
        elif src.kind == "random_walk":
            w = rng.standard_normal((n - 1, 3)) * np.sqrt(src.q * dt)[:, None]
            u[1:, col] = np.cumsum(w, axis=0)
        elif src.kind == "white":
            dtk = np.concatenate([dt[:1], 0.5 * (dt[1:] + dt[:-1]), dt[-1:]])
            u[:, col] = rng.standard_normal((n, 3)) * np.sqrt(src.q / dtk)[:, None]
        elif src.kind != "initial":
            raise ValueError(f"source {src.name!r}: kind {src.kind!r} is not in the linear model")
        out[r] = position_ned(inp, em.propagate(inp, x0, u))
    return out
