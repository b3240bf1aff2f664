"""Drift factors for INS-output logs: the INS error state linked across nodes, and what observes it.

The error state of an INS (its output minus the truth) obeys the linear model of
:mod:`ins_fg.ins.error_model`, driven by the sensor drifts. This module augments it with the drift
time laws, discretises it exactly between the nodes of a graph, and gives the whitened residuals
and Jacobians of

* the **transition** ``x_{k+1} = Phi_k x_k + Psi_k theta + u_k + w_k``, ``w_k ~ N(0, Qd_k)``;
* the **measurements**: INS position minus a fix, INS velocity minus the log velocity (a two-axis
  log, or the forward speed of an EM log), INS heading minus a reference heading;
* the **reset events** of ``/ins/reset``: the logged correction is a known jump of the error
  state, a deterministic input ``u_k`` of the transition across the reset.

Variables (see :class:`Layout`)
    ``x_k`` at every node, the *dynamic* state: the 10 navigation error states of the error model
    (``dr``, ``dv``, ``psi`` in the wander frame w, and the height-loop integrator), then the
    drift states that have process noise: gyro rate random walk (3), gyro first-order Markov (3),
    accelerometer Markov (3), water-current random walk (2: north and east, Earth-fixed).
    ``theta``, one variable for the whole voyage, the *static* parameters: constant gyro drift
    (3), accelerometer bias (3), the harmonic drift's oscillator state at t = 0 (2 per axis), the
    floated gyros' mass-unbalance coefficients (6: input-axis and spin-axis terms), a constant
    water current (2: north and east; a constant current is constant in NED, not in the wander
    frame, which turns about the vertical relative to north as the ship moves).

Singular Qd, and how it is avoided
    Static parameters have no process noise. Putting them in the per-node state would make Qd
    singular, with no square root to whiten by. They are kept as the separate variable ``theta``
    instead, and enter each transition through ``Psi_k`` (exact: the augmented system is
    discretised as a whole, so the harmonic oscillator turns exactly and the constants integrate
    exactly). The navigation states have process noise only from white sensor noise; with a
    noise-free model Qd would again be singular, so a documented floor is added:
    :data:`GYRO_WHITE_FLOOR_RTS` (1e-6 deg/sqrt(h)), :data:`ACCEL_WHITE_FLOOR_RTS` (0.01 ug/sqrt(Hz))
    and :data:`HREF_WHITE_FLOOR_M_RTS` (1 mm sqrt(s)) for the height reference. They are two to
    three orders of magnitude below the best navigation-grade sensors (the gyro floor alone is a
    longitude random walk of about 2 m over 30 days, against about 1 km for 5e-4 deg/sqrt(h)). Whitening uses the eigen-decomposition of Qd scaled to unit
    diagonal; eigenvalues below :data:`EIG_FLOOR` times the largest are raised to that value (none
    are with the floors above: the count is returned in :attr:`Transitions.n_floored`).

Units and frames: SI throughout (m, m/s, rad, rad/s, m/s^2, s); vectors in the true wander frame w
of :mod:`ins_fg.ins.error_model` (level, z down). Residuals are ``(n, r)`` and Jacobians ``(n, r, d)``,
vectorised over nodes or intervals, as in :mod:`factors.bias`; a solver stacks them into
``gtsam.JacobianFactor`` objects (each linear residual is ``J x + r(0)``, i.e. ``b = -r(0)``).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ins_fg import earth
from ins_fg.ins import error_model as em
from ins_fg.rotations import skew
from ins_fg.units import DEG, HOUR, MICRO_G

GYRO_WHITE_FLOOR_RTS = 1e-6 * DEG / 60.0
"""Smallest gyro white-noise density, rad/sqrt(s) (1e-6 deg/sqrt(h)): keeps Qd positive definite."""
ACCEL_WHITE_FLOOR_RTS = 0.01 * MICRO_G
"""Smallest accelerometer white-noise density, m/s/sqrt(s) (0.01 micro-g/sqrt(Hz))."""
HREF_WHITE_FLOOR_M_RTS = 1e-3
"""Smallest white-noise density of the external height reference, m sqrt(s)."""
EIG_FLOOR = 1e-14
"""Eigenvalues of the unit-diagonal Qd below this fraction of the largest are raised to it."""
SPIN_AXES = (2, 2, 0)
"""Spin axis (triad axis index) of the x, y, z floated gyros, as :mod:`ins_fg.sensors.floated_gyro`."""
N_NAV = em.N_STATES


@dataclass(frozen=True)
class DriftModel:
    """What the estimator assumes about the INS and its sensors (SI units; zero switches a term off).

    Attributes
    ----------
    ins_type : {"strapdown", "semi_analytic", "geometric", "analytic"}
    azimuth : {"north", "free", "wander"}
        Level-platform mechanisation.
    gyro_constant_sigma_radps : prior 1-sigma of the constant (turn-on) gyro drift, rad/s (static).
    gyro_rw_rts : gyro rate random walk density, rad/s/sqrt(s) (dynamic).
    gyro_markov_sigma_radps, gyro_markov_tau_s : first-order Markov drift, rad/s and s (dynamic).
    gyro_harmonic_sigma_radps, gyro_harmonic_period_s : harmonic drift amplitude prior (per
        oscillator component) and period, rad/s and s (static: the oscillator's state at t = 0).
    gyro_white_rts : gyro white noise (angle random walk), rad/sqrt(s); floored.
    mass_unbalance_sigma_radps_per_mps2 : prior 1-sigma of each floated-gyro mass-unbalance
        coefficient (input and spin axis), rad/s per m/s^2 (static).
    accel_bias_sigma_mps2 : prior 1-sigma of the constant accelerometer bias, m/s^2 (static).
    accel_markov_sigma_mps2, accel_markov_tau_s : accelerometer Markov bias (dynamic).
    accel_white_rts : accelerometer white noise, m/s/sqrt(s); floored.
    current : {"none", "static", "random_walk"}
        Water-current model for a water-relative log (north and east, m/s).
    damping_log : {"em", "doppler"}
        The log the INS damps with (as the simulator's ``log.kind``): ``em`` reads the speed through
        the water along the hull's forward axis only (the INS takes the sideways speed as zero), so
        the reference is off by minus the current's forward component; ``doppler`` reads both axes
        over the ground, and the current does not enter the damping.
    current_sigma_mps : prior 1-sigma of the current, m/s.
    current_rw_rts : current random-walk density, m/s/sqrt(s) (``random_walk``).
    damping : (K1 1/s, K2) velocity damping of the INS, or None.
    height_tau_s : the INS's height-aiding time constant, s.
    href_white_m_rts : white-noise density of the height reference, m sqrt(s); floored.
    """

    ins_type: str
    azimuth: str = "wander"
    gyro_constant_sigma_radps: float = 0.0
    gyro_rw_rts: float = 0.0
    gyro_markov_sigma_radps: float = 0.0
    gyro_markov_tau_s: float = 4.0 * HOUR
    gyro_harmonic_sigma_radps: float = 0.0
    gyro_harmonic_period_s: float = 24.0 * HOUR
    gyro_white_rts: float = 0.0
    mass_unbalance_sigma_radps_per_mps2: float = 0.0
    accel_bias_sigma_mps2: float = 0.0
    accel_markov_sigma_mps2: float = 0.0
    accel_markov_tau_s: float = 4.0 * HOUR
    accel_white_rts: float = 0.0
    current: str = "none"
    damping_log: str = "em"
    current_sigma_mps: float = 0.0
    current_rw_rts: float = 0.0
    damping: tuple[float, float] | None = None
    height_tau_s: float = 100.0
    href_white_m_rts: float = 0.0

    def __post_init__(self) -> None:
        if self.ins_type not in em.INS_TYPES:
            raise ValueError(f"DriftModel.ins_type: expected one of {', '.join(em.INS_TYPES)}, got {self.ins_type!r}")
        if self.current not in ("none", "static", "random_walk"):
            raise ValueError(f"DriftModel.current: expected 'none', 'static' or 'random_walk', got {self.current!r}")
        if self.damping_log not in ("em", "doppler"):
            raise ValueError(f"DriftModel.damping_log: expected 'em' or 'doppler', got {self.damping_log!r}")
        for name in ("gyro_markov_tau_s", "accel_markov_tau_s", "gyro_harmonic_period_s", "height_tau_s"):
            if not getattr(self, name) > 0:
                raise ValueError(f"DriftModel.{name}: expected > 0, got {getattr(self, name)}")
        for name, val in self.__dict__.items():
            if isinstance(val, float) and val < 0:
                raise ValueError(f"DriftModel.{name}: expected >= 0, got {val}")


@dataclass(frozen=True)
class Layout:
    """Names and slices of the dynamic state ``x`` (per node) and the static parameters ``theta``.

    Attributes
    ----------
    dyn_names, static_names : tuple of str
    dyn : dict name -> slice into x; static : dict name -> slice into theta. Keys among
        ``nav, gyro_rw, gyro_markov, accel_markov, current`` and
        ``gyro_const, accel_bias, gyro_harmonic, mass_unbalance, current``.
    """

    dyn_names: tuple
    static_names: tuple
    dyn: dict = field(default_factory=dict)
    static: dict = field(default_factory=dict)

    @property
    def d(self) -> int:
        """Dimension of x."""
        return len(self.dyn_names)

    @property
    def p(self) -> int:
        """Dimension of theta."""
        return len(self.static_names)


def layout(model: DriftModel) -> Layout:
    """The state layout of a drift model."""
    dyn_names = list(em.STATE_NAMES)
    dyn = {"nav": slice(0, N_NAV)}
    stat_names: list[str] = []
    stat: dict[str, slice] = {}

    def add(names, table, key, labels):
        table[key] = slice(len(names), len(names) + len(labels))
        names.extend(labels)

    xyz = ("x", "y", "z")
    if model.gyro_rw_rts > 0:
        add(dyn_names, dyn, "gyro_rw", [f"gyro_rw_{a}_radps" for a in xyz])
    if model.gyro_markov_sigma_radps > 0:
        add(dyn_names, dyn, "gyro_markov", [f"gyro_markov_{a}_radps" for a in xyz])
    if model.accel_markov_sigma_mps2 > 0:
        add(dyn_names, dyn, "accel_markov", [f"accel_markov_{a}_mps2" for a in xyz])
    if model.current == "random_walk":
        add(dyn_names, dyn, "current", ["current_n_mps", "current_e_mps"])
    if model.gyro_constant_sigma_radps > 0:
        add(stat_names, stat, "gyro_const", [f"gyro_const_{a}_radps" for a in xyz])
    if model.accel_bias_sigma_mps2 > 0:
        add(stat_names, stat, "accel_bias", [f"accel_bias_{a}_mps2" for a in xyz])
    if model.gyro_harmonic_sigma_radps > 0:
        add(stat_names, stat, "gyro_harmonic", [f"gyro_harm_{a}_{c}_radps" for a in xyz for c in ("cos", "sin")])
    if model.mass_unbalance_sigma_radps_per_mps2 > 0:
        add(stat_names, stat, "mass_unbalance", [f"mu_{a}_{k}_radps_per_mps2" for a in xyz for k in ("input", "spin")])
    if model.current == "static":
        add(stat_names, stat, "current", ["current_n_mps", "current_e_mps"])
    return Layout(tuple(dyn_names), tuple(stat_names), dyn, stat)


def prior_sigmas(model: DriftModel, nav_sigma: ArrayLike) -> tuple[NDArray, NDArray]:
    """Prior 1-sigmas of x at the first node and of theta.

    Parameters
    ----------
    nav_sigma : (10,) prior sigmas of the navigation error states (``error_model.STATE_NAMES``).

    Returns
    -------
    x_sigma : (d,), theta_sigma : (p,).
    """
    lay = layout(model)
    xs = np.zeros(lay.d)
    xs[:N_NAV] = np.asarray(nav_sigma, float)
    # the random-walk state starts near zero (a constant part belongs in theta): its prior is the
    # sigma the walk reaches in one hour
    vals = {"gyro_rw": model.gyro_rw_rts * np.sqrt(HOUR),
            "gyro_markov": model.gyro_markov_sigma_radps, "accel_markov": model.accel_markov_sigma_mps2,
            "current": model.current_sigma_mps}
    for k, s in lay.dyn.items():
        if k != "nav":
            xs[s] = vals[k]
    ts = np.zeros(lay.p)
    svals = {"gyro_const": model.gyro_constant_sigma_radps, "accel_bias": model.accel_bias_sigma_mps2,
             "gyro_harmonic": model.gyro_harmonic_sigma_radps, "mass_unbalance": model.mass_unbalance_sigma_radps_per_mps2,
             "current": model.current_sigma_mps}
    for k, s in lay.static.items():
        ts[s] = svals[k]
    if np.any(xs <= 0):
        raise ValueError(f"prior_sigmas: every prior sigma must be > 0; got {dict(zip(lay.dyn_names, xs))}")
    if np.any(ts <= 0):
        raise ValueError(f"prior_sigmas: every static prior sigma must be > 0 (set current_sigma_mps for a "
                         f"modelled current); got {dict(zip(lay.static_names, ts))}")
    return xs, ts


def _static_dynamics(model: DriftModel, lay: Layout) -> NDArray:
    """A_xi (p, p): the deterministic states' dynamics (only the harmonic oscillators move)."""
    A = np.zeros((lay.p, lay.p))
    if "gyro_harmonic" in lay.static:
        w = 2.0 * np.pi / model.gyro_harmonic_period_s
        s0 = lay.static["gyro_harmonic"].start
        for a in range(3):
            i = s0 + 2 * a
            A[i, i + 1] = w
            A[i + 1, i] = -w
    return A


def static_state(model: DriftModel, theta: ArrayLike, t_s: ArrayLike) -> NDArray:
    """xi(t) = E(t) theta: the deterministic drift states at times t (n, p) from theta (p,)."""
    return np.einsum("nij,j->ni", static_transition(model, t_s), np.asarray(theta, float))


def static_transition(model: DriftModel, t_s: ArrayLike) -> NDArray:
    """E(t) (n, p, p), ``xi(t) = E(t) theta``: identity, and a rotation for each harmonic oscillator
    (``[a, b]' = w [b, -a]``, drift ``a = a0 cos(w t) + b0 sin(w t)``)."""
    lay = layout(model)
    t = np.atleast_1d(np.asarray(t_s, float))
    E = np.broadcast_to(np.eye(lay.p), (len(t), lay.p, lay.p)).copy()
    if "gyro_harmonic" in lay.static:
        w = 2.0 * np.pi / model.gyro_harmonic_period_s
        c, s = np.cos(w * t), np.sin(w * t)
        s0 = lay.static["gyro_harmonic"].start
        for a in range(3):
            i = s0 + 2 * a
            E[:, i, i], E[:, i, i + 1], E[:, i + 1, i], E[:, i + 1, i + 1] = c, s, -s, c
    return E


def harmonic_theta(amp_radps: ArrayLike, phase_rad: ArrayLike) -> NDArray:
    """Oscillator states at t = 0, (6,), of a drift ``amp sin(2 pi t / T + phase)`` per axis (the
    simulator's :class:`ins_fg.sensors.terms.Harmonic`): ``a0 = amp sin(phase)``, ``b0 = amp cos(phase)``."""
    a = np.broadcast_to(np.asarray(amp_radps, float), (3,))
    p = np.broadcast_to(np.asarray(phase_rad, float), (3,))
    return np.stack([a * np.sin(p), a * np.cos(p)], axis=-1).reshape(6)


def continuous_model(model: DriftModel, inp: em.TrajectoryInputs) -> tuple[NDArray, NDArray, NDArray]:
    """The augmented continuous-time system ``s' = A s + B w`` with ``s = [x; xi]``.

    Returns
    -------
    A : (n, d + p, d + p) at the samples of ``inp`` (with the model's damping gains and height-loop
        time constant, whatever ``inp`` holds).
    B : (n, d + p, q) noise input.
    Qc : (q, q) spectral density of w (white gyro, accelerometer, height-reference noise, then the
        drift-state drives).
    """
    from dataclasses import replace

    from ins_fg.ins.strapdown import HeightAiding

    lay = layout(model)
    d, p = lay.d, lay.p
    # the loops are what the estimator assumes (the model's damping and height time constant)
    inp = replace(inp, damping=model.damping, height_gains=HeightAiding(model.height_tau_s).gains())
    F, G = em.system_matrices(inp)
    n = len(inp.t_s)
    A = np.zeros((n, d + p, d + p))
    A[:, :N_NAV, :N_NAV] = F
    Gg, Ga, Gv = G[:, :, em.IDX_GYRO], G[:, :, em.IDX_ACCEL], G[:, :, em.IDX_VREF]
    for key, Gm in (("gyro_rw", Gg), ("gyro_markov", Gg), ("accel_markov", Ga)):
        if key in lay.dyn:
            A[:, :N_NAV, lay.dyn[key]] = Gm
    if "gyro_markov" in lay.dyn:
        s = lay.dyn["gyro_markov"]
        A[:, s, s] = -np.eye(3) / model.gyro_markov_tau_s
    if "accel_markov" in lay.dyn:
        s = lay.dyn["accel_markov"]
        A[:, s, s] = -np.eye(3) / model.accel_markov_tau_s
    # the damping reference error from the current (c north and east, turned into w): an EM log
    # reads the forward component of v - c, so the error is -fwd (fwd . c); a Doppler log reads the
    # ground: none
    if model.damping_log == "em" and model.damping is not None:
        if inp.C_wb is None:
            raise ValueError("continuous_model: an EM-log damping model needs the hull attitude (TrajectoryInputs.C_wb)")
        fwd = inp.C_wb[:, :, 0]
        Gc = -Gv @ (fwd[:, :, None] * fwd[:, None, :]) @ np.swapaxes(inp.C_nw, -1, -2)[:, :, :2]
    else:
        Gc = np.zeros((n, N_NAV, 2))
    if "current" in lay.dyn:
        A[:, :N_NAV, lay.dyn["current"]] = Gc
    o = d  # static columns
    if "gyro_const" in lay.static:
        A[:, :N_NAV, o + lay.static["gyro_const"].start:o + lay.static["gyro_const"].stop] = Gg
    if "accel_bias" in lay.static:
        A[:, :N_NAV, o + lay.static["accel_bias"].start:o + lay.static["accel_bias"].stop] = Ga
    if "gyro_harmonic" in lay.static:
        s0 = o + lay.static["gyro_harmonic"].start
        for a in range(3):
            A[:, :N_NAV, s0 + 2 * a] = Gg[:, :, a]
    if "mass_unbalance" in lay.static:
        f_g = np.einsum("nji,nj->ni", inp.C_w_gyro, inp.f_w_mps2)  # specific force in gyro axes
        s0 = o + lay.static["mass_unbalance"].start
        for a in range(3):
            A[:, :N_NAV, s0 + 2 * a] = Gg[:, :, a] * f_g[:, a:a + 1]
            A[:, :N_NAV, s0 + 2 * a + 1] = Gg[:, :, a] * f_g[:, SPIN_AXES[a]:SPIN_AXES[a] + 1]
    if "current" in lay.static:
        A[:, :N_NAV, o + lay.static["current"].start:o + lay.static["current"].stop] = Gc
    A[:, d:, d:] = _static_dynamics(model, lay)
    # noise inputs
    cols = [("gyro_white", 3), ("accel_white", 3), ("href", 1)]
    for key in ("gyro_rw", "gyro_markov", "accel_markov", "current"):
        if key in lay.dyn:
            cols.append((key, lay.dyn[key].stop - lay.dyn[key].start))
    q = sum(c for _, c in cols)
    B = np.zeros((n, d + p, q))
    dens = np.zeros(q)
    j = 0
    for key, c in cols:
        if key == "gyro_white":
            B[:, :N_NAV, j:j + c] = Gg
            dens[j:j + c] = max(model.gyro_white_rts, GYRO_WHITE_FLOOR_RTS) ** 2
        elif key == "accel_white":
            B[:, :N_NAV, j:j + c] = Ga
            dens[j:j + c] = max(model.accel_white_rts, ACCEL_WHITE_FLOOR_RTS) ** 2
        elif key == "href":
            B[:, :N_NAV, j] = G[:, :, em.IDX_HREF]
            dens[j] = max(model.href_white_m_rts, HREF_WHITE_FLOOR_M_RTS) ** 2
        else:
            B[:, lay.dyn[key], j:j + c] = np.eye(c)
            dens[j:j + c] = {"gyro_rw": model.gyro_rw_rts ** 2,
                             "gyro_markov": 2.0 * model.gyro_markov_sigma_radps ** 2 / model.gyro_markov_tau_s,
                             "accel_markov": 2.0 * model.accel_markov_sigma_mps2 ** 2 / model.accel_markov_tau_s,
                             "current": model.current_rw_rts ** 2}[key]
        j += c
    return A, B, np.diag(dens)


@dataclass
class Transitions:
    """The discrete transitions between consecutive nodes (N intervals).

    ``x_{k+1} = Phi[k] x_k + Psi[k] theta + u_k + w_k``, ``w_k ~ N(0, Qd[k])``; ``W[k]`` whitens:
    ``W^T W = Qd^-1``.

    Attributes
    ----------
    t_s : (N + 1,) node times, s.
    Phi : (N, d, d). Psi : (N, d, p). Qd : (N, d, d) (what W represents, after the eigenvalue floor).
    W : (N, d, d). A_mid : (N, d, d) the dynamic block of the continuous system at each interval's
        last sub-step (for propagating a reset jump to the node after it).
    n_floored : int, eigenvalues raised to ``EIG_FLOOR`` (0 means Qd is used exactly).
    """

    t_s: NDArray
    Phi: NDArray
    Psi: NDArray
    Qd: NDArray
    W: NDArray
    A_mid: NDArray
    n_floored: int


def whitening(Qd: NDArray) -> tuple[NDArray, NDArray, int]:
    """W (n, d, d) with ``W^T W = Qd_eff^-1``, Qd_eff, and the number of floored eigenvalues.

    The eigen-decomposition is taken of Qd scaled to unit diagonal (``D^-1 Qd D^-1``), so states of
    very different units (m against rad) do not limit the precision.
    """
    Qd = np.asarray(Qd, float)
    D = np.sqrt(np.maximum(np.einsum("nii->ni", Qd), 1e-300))
    S = Qd / D[:, :, None] / D[:, None, :]
    lam, V = np.linalg.eigh(S)
    lo = EIG_FLOOR * lam[:, -1:]
    n_fl = int(np.sum(lam < lo))
    lam = np.maximum(lam, lo)
    W = (np.swapaxes(V, -1, -2) / np.sqrt(lam)[:, :, None]) / D[:, None, :]
    Qeff = (V * lam[:, None, :]) @ np.swapaxes(V, -1, -2) * D[:, :, None] * D[:, None, :]
    return W, Qeff, n_fl


def transitions(model: DriftModel, inp: em.TrajectoryInputs, node_idx: ArrayLike | None = None,
                chunk_samples: int = 2000) -> Transitions:
    """Exact discrete transitions between nodes.

    Each sample interval of ``inp`` is discretised exactly (Van Loan, with the continuous system at
    the interval's midpoint: the mean of its end values), and the sub-steps between consecutive
    nodes are composed: ``Phi = prod Phi_j``, ``Qd = sum Phi_(j..) Qd_j Phi_(j..)^T``. The accuracy is
    that of the midpoint rule on the sample grid of ``inp`` (second order in the sample interval
    times the rate of change of the system; see docs/ins_output_model.md).

    Parameters
    ----------
    model : DriftModel
    inp : TrajectoryInputs
        The error model's inputs on a grid at least as fine as the nodes.
    node_idx : (N + 1,) int, optional
        Indices of the nodes in ``inp``'s samples (increasing); default every sample.
    chunk_samples : int
        Samples processed at a time (memory is about ``chunk_samples (d + p)^2`` times a few
        dozen bytes).
    """
    lay = layout(model)
    n = len(inp.t_s)
    idx = np.arange(n) if node_idx is None else np.asarray(node_idx, int)
    if idx.ndim != 1 or len(idx) < 2 or np.any(np.diff(idx) <= 0) or idx[0] < 0 or idx[-1] >= n:
        raise ValueError(f"node_idx: expected >= 2 increasing sample indices in [0, {n}), got {idx}")
    if np.any(np.diff(inp.t_s) <= 0):
        raise ValueError("inp.t_s: expected increasing times")
    # chunks of node intervals, so that memory stays bounded on month-long voyages
    parts = []
    a = 0
    while a < len(idx) - 1:
        b = a + 1
        while b < len(idx) - 1 and idx[b + 1] - idx[a] <= chunk_samples:
            b += 1
        parts.append(_transitions_chunk(model, lay, _slice_inputs(inp, idx[a], idx[b] + 1), idx[a:b + 1] - idx[a]))
        a = b
    Phi, Psi, Qdd, A_end = (np.concatenate([q[i] for q in parts]) for i in range(4))
    W, Qeff, n_fl = whitening(Qdd)
    return Transitions(inp.t_s[idx], Phi, Psi, Qeff, W, A_end, n_fl)


def _slice_inputs(inp: em.TrajectoryInputs, lo: int, hi: int) -> em.TrajectoryInputs:
    """The samples lo .. hi - 1 of the error model's inputs."""
    return em.take_inputs(inp, slice(lo, hi))


def _transitions_chunk(model: DriftModel, lay: Layout, inp: em.TrajectoryInputs, idx: NDArray):
    """Phi (N, d, d), Psi (N, d, p), Qd (N, d, d) and the last sub-step's dynamics (N, d, d) of the
    node intervals ``idx`` (indices into this chunk's samples).

    The augmented transition ``expm(A dt)`` is block-triangular (the static states do not depend
    on x), and noise enters only the dynamic states, so Qd is Van Loan's on the dynamic block
    alone (half the matrix size of Van Loan on the whole)."""
    d, p = lay.d, lay.p
    A, B, Qc = continuous_model(model, inp)
    dt = np.diff(inp.t_s)
    Am = 0.5 * (A[1:] + A[:-1])
    Bm = 0.5 * (B[1:] + B[:-1])
    Phi_s = em.expm_stack(Am * dt[:, None, None])
    _, Qd_s = em.discretise(Am[:, :d, :d], Bm[:, :d, :], Qc, dt)
    N = len(idx) - 1
    m = d + p
    Phi = np.broadcast_to(np.eye(m), (N, m, m)).copy()
    Q = np.zeros((N, d, d))
    steps = np.diff(idx)
    for j in range(int(steps.max())):
        sel = steps > j
        k = idx[:-1][sel] + j
        Phi[sel] = Phi_s[k] @ Phi[sel]
        Pd = Phi_s[k, :d, :d]
        Q[sel] = Pd @ Q[sel] @ np.swapaxes(Pd, -1, -2) + Qd_s[k]
    E0 = static_transition(model, inp.t_s[idx[:-1]])
    Psi = Phi[:, :d, d:] @ E0
    return (Phi[:, :d, :d].copy(), Psi, 0.5 * (Q + np.swapaxes(Q, -1, -2)), Am[idx[1:] - 1, :d, :d].copy())


def transition_residuals(tr: Transitions, x_i: ArrayLike, x_j: ArrayLike, theta: ArrayLike,
                         u: ArrayLike | None = None) -> tuple[NDArray, NDArray, NDArray, NDArray]:
    """Whitened transition residuals ``W (x_j - Phi x_i - Psi theta - u)`` and Jacobians.

    Parameters
    ----------
    tr : Transitions (N intervals)
    x_i, x_j : (N, d) states at the first and second node of each interval.
    theta : (p,) static parameters.
    u : (N, d), optional deterministic inputs (reset jumps, :func:`reset_inputs`).

    Returns
    -------
    res : (N, d); J_i, J_j : (N, d, d); J_theta : (N, d, p).
    """
    x_i = np.asarray(x_i, float)
    x_j = np.asarray(x_j, float)
    th = np.asarray(theta, float)
    pred = np.einsum("nij,nj->ni", tr.Phi, x_i) + np.einsum("nij,j->ni", tr.Psi, th)
    if u is not None:
        pred = pred + np.asarray(u, float)
    res = np.einsum("nij,nj->ni", tr.W, x_j - pred)
    return res, -tr.W @ tr.Phi, tr.W.copy(), -tr.W @ tr.Psi


# ---------------------------------------------------------------------------------- measurements
ENU_TO_NED = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])


def ned_to_w(vec_ned: ArrayLike, lat_rad: ArrayLike, lon_rad: ArrayLike, C_ew: ArrayLike) -> NDArray:
    """Vectors (n, 3) resolved in NED at a given position (e.g. the INS's own: its velocity, the
    logged reset corrections) -> the wander frame ``C_ew`` (n, 3, 3), through ECEF.

    Go through ECEF rather than through the true NED: NED at the INS position is turned relative
    to NED at the true position by the position-error angle, whose azimuth part
    ``dr_e tan(lat) / R_E`` grows without bound near the poles, while two wander frames at nearby
    positions differ only by the small tilt ``|dr| / R`` (tests/test_ins_drift_vs_simulator.py shows the
    difference: 3e-4 m/s against 3e-6 m/s in a velocity measurement after 24 h).
    """
    from ins_fg import frames

    C = np.swapaxes(np.asarray(C_ew, float), -1, -2) @ frames.C_en(lat_rad, lon_rad)
    return np.einsum("nij,nj->ni", C, np.asarray(vec_ned, float))


def fix_measurement(r_ins_e_m: ArrayLike, r_fix_e_m: ArrayLike, C_ew: ArrayLike) -> NDArray:
    """``z = p_ins - p_fix`` (n, 3) in the wander frame, m: the ECEF difference turned into w, with the
    vertical replaced by minus the height difference (so the Earth's curvature over the horizontal
    distance, ``d^2 / 2R``, is not read as a height error)."""
    from ins_fg import frames

    r_i = np.asarray(r_ins_e_m, float)
    r_f = np.asarray(r_fix_e_m, float)
    z = np.einsum("nji,nj->ni", np.asarray(C_ew, float), r_i - r_f)
    z[:, 2] = -(frames.lla_from_ecef(r_i)[2] - frames.lla_from_ecef(r_f)[2])
    return z


def enu_cov_to_w(cov_enu_m2: ArrayLike, C_nw: ArrayLike) -> NDArray:
    """A covariance (n, 3, 3) in ENU (m^2, a fix's ``position_covariance``) resolved in w."""
    C = np.swapaxes(np.asarray(C_nw, float), -1, -2) @ ENU_TO_NED
    return C @ np.asarray(cov_enu_m2, float) @ np.swapaxes(C, -1, -2)


def _whiten(cov: NDArray) -> NDArray:
    L = np.linalg.cholesky(cov)
    return np.linalg.inv(L)


def fix_residuals(lay: Layout, x: ArrayLike, z_w_m: ArrayLike, cov_w_m2: ArrayLike,
                  vertical: bool = False) -> tuple[NDArray, NDArray]:
    """A fix: ``z = p_ins - p_fix`` (w axes, m) observes the position error, ``z = dr + e``.

    Parameters
    ----------
    lay : Layout
    x : (n, d) states at the fix nodes.
    z_w_m : (n, 3) INS position minus fix, w axes, m (:func:`fix_measurement`).
    cov_w_m2 : (n, 3, 3) the fix's covariance in w (:func:`enu_cov_to_w`).
    vertical : bool
        Also use the vertical (height) component; default horizontal only.

    Returns
    -------
    res : (n, r) whitened ``h(x) - z``; J : (n, r, d), with r = 2 (or 3).
    """
    r = 3 if vertical else 2
    x = np.asarray(x, float)
    n = len(x)
    H = np.zeros((n, r, lay.d))
    H[:, :, 0:r] = np.eye(r)
    Wm = _whiten(np.asarray(cov_w_m2, float)[:, :r, :r])
    res = np.einsum("nij,nj->ni", Wm, np.einsum("nij,nj->ni", H, x) - np.asarray(z_w_m, float)[:, :r])
    return res, Wm @ H


def velocity_residuals(lay: Layout, x: ArrayLike, theta: ArrayLike, z_w_mps: ArrayLike, vel_w_mps: ArrayLike,
                       cov_w_m2ps2: ArrayLike, C_nw: ArrayLike | None = None) -> tuple[NDArray, NDArray, NDArray]:
    """A two-axis log velocity: ``z = v_ins - C_nb,ins v_log`` (horizontal, w axes, m/s).

    The log velocity is turned into the navigation frame with the INS's own attitude, so
    ``z = dv - v x psi + c + e`` (``c`` the water current for a water-relative log, ``e`` the log
    error; ``v`` the velocity, from the INS output). For a ground-relative (bottom-track Doppler)
    log use a model without a current. For a forward-axis (EM) log use :func:`log_speed_residuals`.

    Parameters
    ----------
    x : (n, d); theta : (p,).
    z_w_mps : (n, 2 or 3) the measurement, w axes (first two used): compute it in NED at the INS
        position and turn it with :func:`ned_to_w`.
    vel_w_mps : (n, 3) the ship's velocity, w axes.
    cov_w_m2ps2 : (n, 2, 2) log error covariance, w axes.
    C_nw : (n, 3, 3) w -> NED at the nodes; needed when the model has a current (north, east).

    Returns
    -------
    res : (n, 2); J_x : (n, 2, d); J_theta : (n, 2, p).
    """
    x = np.asarray(x, float)
    n = len(x)
    Hx = np.zeros((n, 2, lay.d))
    Hx[:, :, 3:5] = np.eye(2)
    Hx[:, :, 6:9] = -skew(np.asarray(vel_w_mps, float))[:, :2, :]
    Ht = np.zeros((n, 2, lay.p))
    _current_columns(lay, Hx, Ht, None if C_nw is None else np.swapaxes(np.asarray(C_nw, float), -1, -2)[:, :2, :2])
    Wm = _whiten(np.asarray(cov_w_m2ps2, float))
    h = np.einsum("nij,nj->ni", Hx, x) + np.einsum("nij,j->ni", Ht, np.asarray(theta, float))
    res = np.einsum("nij,nj->ni", Wm, h - np.asarray(z_w_mps, float)[:, :2])
    return res, Wm @ Hx, Wm @ Ht


def _current_columns(lay: Layout, Hx: NDArray, Ht: NDArray, Hc: NDArray | None) -> None:
    """Put the current's Jacobian block ``Hc`` (n, r, 2) into the x or theta Jacobian (in place)."""
    if "current" in lay.dyn or "current" in lay.static:
        if Hc is None:
            raise ValueError("the model has a water current (north, east): pass C_nw")
        if "current" in lay.dyn:
            Hx[:, :, lay.dyn["current"]] = Hc
        else:
            Ht[:, :, lay.static["current"]] = Hc


def log_speed_residuals(lay: Layout, x: ArrayLike, theta: ArrayLike, z_mps: ArrayLike, vel_w_mps: ArrayLike,
                        fwd_w: ArrayLike, sigma_mps: ArrayLike, C_nw: ArrayLike | None = None
                        ) -> tuple[NDArray, NDArray, NDArray]:
    """A forward-axis (EM) log speed through the water: ``z = fwd_ins . v_ins - u_log`` (m/s).

    With ``fwd`` the hull's forward axis (the INS's, ``(I - [psi x]) fwd``), ``u_log = fwd . (v - c) + e``:
    ``z = fwd . dv - (fwd x v) . psi + fwd . c - e``.

    Parameters
    ----------
    x : (n, d); theta : (p,).
    z_mps : (n,) the measurement.
    vel_w_mps : (n, 3) the ship's velocity, w axes. fwd_w : (n, 3) the hull's forward axis in w.
    sigma_mps : (n,) or scalar, the log's 1-sigma.
    C_nw : (n, 3, 3), needed when the model has a current.

    Returns
    -------
    res : (n, 1); J_x : (n, 1, d); J_theta : (n, 1, p).
    """
    x = np.asarray(x, float)
    n = len(x)
    f = np.asarray(fwd_w, float)
    Hx = np.zeros((n, 1, lay.d))
    Hx[:, 0, 3:6] = f
    Hx[:, 0, 6:9] = -np.cross(f, np.asarray(vel_w_mps, float))
    Ht = np.zeros((n, 1, lay.p))
    Hc = None
    if C_nw is not None:
        Hc = np.einsum("ni,nij->nj", f, np.swapaxes(np.asarray(C_nw, float), -1, -2)[:, :, :2])[:, None, :]
    _current_columns(lay, Hx, Ht, Hc)
    s = np.broadcast_to(np.asarray(sigma_mps, float), (n,))
    h = np.einsum("nij,nj->ni", Hx, x)[:, 0] + np.einsum("nij,j->ni", Ht, np.asarray(theta, float))[:, 0]
    res = ((h - np.asarray(z_mps, float).reshape(n)) / s)[:, None]
    return res, Hx / s[:, None, None], Ht / s[:, None, None]


def heading_residuals(lay: Layout, x: ArrayLike, z_rad: ArrayLike, sigma_rad: ArrayLike, lat_rad: ArrayLike,
                      height_m: ArrayLike, C_nw: ArrayLike) -> tuple[NDArray, NDArray]:
    """A reference heading: ``z = heading_ins - heading_ref`` (wrapped to (-pi, pi], rad).

    The INS heading error is ``-phi_d = -(psi_z + dtheta_d)`` with ``dtheta_d = -dr_e tan(lat) / R_E``
    (heading is defined from north, so this is singular at the poles like heading itself).

    Returns
    -------
    res : (n, 1); J : (n, 1, d).
    """
    x = np.asarray(x, float)
    n = len(x)
    lat = np.asarray(lat_rad, float)
    _, R_E = earth.radii_of_curvature(lat)
    H = np.zeros((n, 1, lay.d))
    C = np.asarray(C_nw, float)
    H[:, 0, 0:3] = (np.tan(lat) / (R_E + np.asarray(height_m, float)))[:, None] * C[:, 1, :]
    H[:, 0, 8] = -1.0
    s = np.broadcast_to(np.asarray(sigma_rad, float), (n,))
    z = (np.asarray(z_rad, float) + np.pi) % (2 * np.pi) - np.pi
    res = ((np.einsum("nij,nj->ni", H, x)[:, 0] - z) / s)[:, None]
    return res, H / s[:, None, None]


# ---------------------------------------------------------------------------------- resets
def reset_jump(dpos_w_m: ArrayLike, dvel_w_mps: ArrayLike, T_w: ArrayLike, d: int) -> NDArray:
    """The jump (n, d) of the error state at logged resets (``/ins/reset``).

    The INS moved its computed position by ``dpos`` and changed its velocity by ``dvel``, so
    ``dr += dpos`` and ``dv += dvel``; it carried its platform (or computed attitude) with the
    level frame, so ``psi`` (platform relative to the computer's frame) turns by minus the
    position angle, ``psi -= T dpos`` (``phi = psi + dtheta`` is unchanged).

    Parameters
    ----------
    dpos_w_m, dvel_w_mps : (n, 3) the logged corrections in the wander frame (turn the logged NED
        values with :func:`ned_to_w` at the INS position), m and m/s.
    T_w : (n, 3, 3) the transport-rate map in w at the reset (:func:`ins_fg.ins.error_model.transport_matrix`).
    d : int, the state dimension.
    """
    dp = np.asarray(dpos_w_m, float)
    J = np.zeros((len(dp), d))
    J[:, 0:3] = dp
    J[:, 3:6] = np.asarray(dvel_w_mps, float)
    J[:, 6:9] = -np.einsum("nij,nj->ni", np.asarray(T_w, float), dp)
    return J


def reset_inputs(tr: Transitions, t_reset_s: ArrayLike, jumps: ArrayLike) -> NDArray:
    """Deterministic transition inputs u (N, d) of reset jumps.

    A jump at ``t_r`` in ``(t_k, t_{k+1}]`` enters interval k propagated to its end:
    ``u_k += expm(A (t_{k+1} - t_r)) jump`` (A the interval's continuous dynamics at its last
    sub-step). A reset before the first node or after the last raises ValueError.
    """
    t_r = np.atleast_1d(np.asarray(t_reset_s, float))
    J = np.asarray(jumps, float).reshape(len(t_r), -1)
    N, d = tr.Phi.shape[0], tr.Phi.shape[1]
    u = np.zeros((N, d))
    if len(t_r) == 0:
        return u
    k = np.searchsorted(tr.t_s, t_r, side="left") - 1
    if np.any(k < 0) or np.any(k >= N):
        bad = t_r[(k < 0) | (k >= N)]
        raise ValueError(f"reset_inputs: resets at t = {bad.tolist()} s lie outside the nodes "
                         f"({tr.t_s[0]} .. {tr.t_s[-1]} s]")
    E = em.expm_stack(tr.A_mid[k] * (tr.t_s[k + 1] - t_r)[:, None, None])
    np.add.at(u, k, np.einsum("nij,nj->ni", E, J))
    return u


def prior_residuals(mean: ArrayLike, sigma: ArrayLike, x: ArrayLike) -> tuple[NDArray, NDArray]:
    """A diagonal Gaussian prior: residual ``(x - mean) / sigma`` (r,) and Jacobian (r, r)."""
    s = np.asarray(sigma, float)
    return (np.asarray(x, float) - np.asarray(mean, float)) / s, np.diag(1.0 / s)


__all__ = ["DriftModel", "Layout", "Transitions", "layout", "prior_sigmas", "continuous_model", "transitions",
           "transition_residuals", "static_transition", "static_state", "harmonic_theta", "whitening", "enu_cov_to_w",
           "ned_to_w", "fix_measurement", "log_speed_residuals",
           "fix_residuals", "velocity_residuals", "heading_residuals", "reset_jump", "reset_inputs", "prior_residuals",
           "GYRO_WHITE_FLOOR_RTS", "ACCEL_WHITE_FLOOR_RTS", "HREF_WHITE_FLOOR_M_RTS", "EIG_FLOOR"]
