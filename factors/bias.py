"""Linear state-space models of IMU bias drift, for the smoother's per-node bias state.

Each sensor triad (gyro, accelerometer) has a state ``z`` whose three-axis bias is ``b = H z``
and which evolves between nodes ``dt`` apart as ``z_j = Phi(dt) z_i + w``, ``w ~ N(0, Q(dt))``:

* ``random_walk``: ``z = b``; ``Phi = I``, ``Q = q^2 dt`` (rate random walk ``q``);
* ``gauss_markov``: ``z = b``; first-order Markov with correlation time ``T`` and steady-state
  sigma ``s``: ``Phi = exp(-dt/T)``, ``Q = s^2 (1 - Phi^2)``;
* ``constant_markov``: ``z = [c, m]``, ``b = c + m``: a random constant (turn-on bias, plus an
  optional slow random walk ``q``) and a first-order Markov part. This is how the simulator's
  sensors drift (``sensors.terms.ConstantBias`` plus ``Markov``), and it lets the smoother
  report the turn-on bias as a parameter with its own sigma.

All values SI: rad/s for gyros, m/s^2 for accelerometers, s for times.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

KINDS = ("random_walk", "gauss_markov", "constant_markov")
RW_FLOOR = 1e-3 / 60.0
"""Smallest random-walk density, as a fraction of the prior sigma per sqrt(s) (0.1 % per sqrt(h)):
a 'constant' is allowed this much wander, which keeps the equations well posed."""


@dataclass(frozen=True)
class BiasProcess:
    """Bias drift model of one sensor triad (the same on each axis).

    Attributes
    ----------
    kind : str, one of :data:`KINDS`.
    sigma0 : float, prior 1-sigma of the (turn-on) bias, SI.
    markov_sigma : float, steady-state sigma of the Markov part, SI.
    markov_tau_s : float, Markov correlation time, s.
    rw_density : float, random-walk density ``q``, SI per sqrt(s).
    """

    kind: str
    sigma0: float
    markov_sigma: float = 0.0
    markov_tau_s: float = 3600.0
    rw_density: float = 0.0

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise ValueError(f"bias model {self.kind!r}: expected one of {', '.join(KINDS)}")
        if self.kind != "random_walk" and self.markov_tau_s <= 0:
            raise ValueError("bias markov_tau_s must be positive")

    @property
    def dim(self) -> int:
        """State dimension (3 or 6)."""
        return 6 if self.kind == "constant_markov" else 3

    @property
    def H(self) -> NDArray:
        """(3, dim) map from the state to the bias."""
        return np.hstack([np.eye(3), np.eye(3)]) if self.kind == "constant_markov" else np.eye(3)

    def prior_sigma(self) -> NDArray:
        """(dim,) prior 1-sigma of the state at the first node."""
        if self.kind == "constant_markov":
            return np.r_[np.full(3, self.sigma0), np.full(3, max(self.markov_sigma, 1e-30))]
        if self.kind == "gauss_markov":
            return np.full(3, max(self.sigma0, self.markov_sigma))
        return np.full(3, self.sigma0)

    def transition(self, dt_s: NDArray) -> tuple[NDArray, NDArray]:
        """Diagonals of ``Phi`` and ``sqrt(Q)`` for intervals ``dt_s``: two (n, dim) arrays."""
        dt = np.asarray(dt_s, float)[:, None]
        rw = max(self.rw_density, RW_FLOOR * self.sigma0) * np.sqrt(dt) * np.ones((1, 3))
        if self.kind == "random_walk":
            return np.ones((len(dt), 3)), rw
        s = self.markov_sigma if self.kind == "constant_markov" else max(self.sigma0, self.markov_sigma)
        phi = np.exp(-dt / self.markov_tau_s) * np.ones((1, 3))
        q_m = s * np.sqrt(np.maximum(1.0 - phi**2, 0.0))
        if self.kind == "gauss_markov":
            return phi, np.maximum(q_m, RW_FLOOR * s * np.sqrt(dt))
        return np.hstack([np.ones((len(dt), 3)), phi]), np.hstack([rw, np.maximum(q_m, RW_FLOOR * s * np.sqrt(dt))])


def bias_residuals(proc: BiasProcess, z_i: NDArray, z_j: NDArray, dt_s: NDArray) -> tuple[NDArray, NDArray, NDArray]:
    """Whitened transition residuals ``(z_j - Phi z_i) / sqrt(Q)`` and their Jacobians.

    Returns
    -------
    res : (n, dim) whitened residual.
    J_i, J_j : (n, dim) diagonals of the whitened Jacobians with respect to ``z_i`` and ``z_j``.
    """
    phi, sq = proc.transition(dt_s)
    return (z_j - phi * z_i) / sq, -phi / sq, 1.0 / sq
