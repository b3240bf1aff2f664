"""Composable error terms acting on blocks of increments.

Every term transforms a block of increments ``x`` (n, 3) of one sensor triad (rad for gyros,
m/s for accelerometers) sampled every ``dt_s`` and ending at times ``t_s``. Terms are stateful
so that consecutive blocks form one continuous process, and each random term owns its own
``numpy.random.Generator``: the output does not depend on how the voyage is cut into blocks.
Rates and accelerations are written ``rate`` below: rad/s for gyros, m/s^2 for accelerometers.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numba
import numpy as np
from numpy.typing import NDArray


class Term:
    """Base class: ``apply(x, t_s, dt_s) -> x'`` on a block; ``truth()`` describes the term."""

    def apply(self, x: NDArray, t_s: NDArray, dt_s: float) -> NDArray:  # pragma: no cover - interface
        raise NotImplementedError

    def truth(self) -> dict:
        """The term's true parameter values (for logs and estimator comparisons)."""
        return {}


@dataclass
class Misalignment(Term):
    """Non-orthogonality of the sensitive axes: ``x' = (I + M) x`` with M off-diagonal, rad."""

    M: NDArray

    def apply(self, x, t_s, dt_s):
        return x + x @ np.asarray(self.M).T

    def truth(self):
        return {"misalignment_rad": np.asarray(self.M).tolist()}


@dataclass
class ScaleFactor(Term):
    """Scale-factor error and its asymmetry: ``x_i' = x_i (1 + k_i + a_i sign(x_i))``."""

    k: NDArray
    asym: NDArray

    def apply(self, x, t_s, dt_s):
        return x * (1.0 + self.k + self.asym * np.sign(x))

    def truth(self):
        return {"scale_factor": np.asarray(self.k).tolist(), "scale_factor_asym": np.asarray(self.asym).tolist()}


@dataclass
class LockIn(Term):
    """Ring-laser-gyro lock-in, ``psi_dot = K Omega - Omega_L sin(psi)``.

    Without dither the mean beat rate is ``sign(Omega) sqrt(Omega^2 - Omega_L^2)`` for
    ``|Omega| > Omega_L`` and zero inside the dead band. With dither the dead band is removed
    and a residual angle random walk ``dither_arw`` (rad/sqrt(s)) is left.
    """

    lock_in_radps: float
    dithered: bool
    dither_arw_rad_rts: float
    rng: np.random.Generator

    def apply(self, x, t_s, dt_s):
        if self.dithered:
            if self.dither_arw_rad_rts > 0:
                x = x + self.dither_arw_rad_rts * np.sqrt(dt_s) * self.rng.standard_normal(x.shape)
            return x
        rate = x / dt_s
        out = np.sign(rate) * np.sqrt(np.maximum(rate * rate - self.lock_in_radps**2, 0.0))
        return out * dt_s

    def truth(self):
        return {"lock_in_radps": self.lock_in_radps, "dithered": self.dithered,
                "dither_arw_rad_rts": self.dither_arw_rad_rts}


@dataclass
class CrossCoupling(Term):
    """Pendulous-accelerometer cross-coupling: ``f_i' = f_i + k_i f_i f_arm(i)``, k in 1/(m/s^2).

    The pendulum angle beta = (m l W_eta + M)/(I w0^2 - m l W_zeta) (DOMAIN.md 4) makes the
    acceleration W_zeta along the pendulum arm leak into the output in proportion to the input.
    ``arm`` names the arm axis of each accelerometer.
    """

    k_per_mps2: NDArray
    arm: tuple[int, int, int] = (2, 2, 0)

    def apply(self, x, t_s, dt_s):
        f = x / dt_s
        return x + self.k_per_mps2 * f * f[:, list(self.arm)] * dt_s

    def truth(self):
        return {"cross_coupling_per_mps2": np.asarray(self.k_per_mps2).tolist(), "pendulum_arm_axes": list(self.arm)}


@dataclass
class ConstantBias(Term):
    """Turn-on to turn-on constant bias, rate units."""

    b: NDArray

    def apply(self, x, t_s, dt_s):
        return x + self.b * dt_s

    def truth(self):
        return {"bias": np.asarray(self.b).tolist()}


@dataclass
class WhiteNoise(Term):
    """White rate noise: angle (or velocity) random walk with density ``sigma`` (units/sqrt(s))."""

    sigma_rts: float
    rng: np.random.Generator

    def apply(self, x, t_s, dt_s):
        return x + self.sigma_rts * np.sqrt(dt_s) * self.rng.standard_normal(x.shape)

    def truth(self):
        return {"white_noise_rts": self.sigma_rts}


@dataclass
class Markov(Term):
    """First-order Gauss-Markov bias: ``b <- e^(-dt/T) b + sigma sqrt(1 - e^(-2dt/T)) w``."""

    sigma: float
    tau_s: float
    rng: np.random.Generator
    state: NDArray | None = None
    history: list = field(default_factory=list)

    def apply(self, x, t_s, dt_s):
        from scipy.signal import lfilter  # here: scipy.signal takes a second to import; a smooth never needs it

        phi = np.exp(-dt_s / self.tau_s)
        q = self.sigma * np.sqrt(1.0 - phi * phi)
        if self.state is None:
            self.state = self.sigma * self.rng.standard_normal(3)
        w = q * self.rng.standard_normal(x.shape)
        b, zf = lfilter([1.0], [1.0, -phi], w, axis=0, zi=(phi * self.state)[None, :])
        self.state = b[-1].copy()
        self.history.append((float(t_s[-1]), self.state.tolist()))
        return x + b * dt_s

    def truth(self):
        return {"markov_sigma": self.sigma, "markov_tau_s": self.tau_s, "markov_state_history": self.history[::max(1, len(self.history) // 200)]}


@dataclass
class RandomWalk(Term):
    """Rate random walk: ``b <- b + K sqrt(dt) w`` (K in rate units per sqrt(s))."""

    K_rts: float
    rng: np.random.Generator
    state: NDArray = field(default_factory=lambda: np.zeros(3))

    def apply(self, x, t_s, dt_s):
        # summed on from the state in sample order, so that the walk does not depend on the block length
        w = self.K_rts * np.sqrt(dt_s) * self.rng.standard_normal(x.shape)
        b = np.cumsum(np.vstack([self.state[None, :], w]), axis=0)[1:]
        self.state = b[-1].copy()
        return x + b * dt_s

    def truth(self):
        return {"rate_random_walk_rts": self.K_rts}


@dataclass
class Harmonic(Term):
    """Harmonic drift ``A_i sin(2 pi t / T + phi_i)``, integrated exactly over each sample."""

    amp: NDArray
    period_s: float
    phase_rad: NDArray

    def apply(self, x, t_s, dt_s):
        w = 2 * np.pi / self.period_s
        t1 = t_s[:, None]
        t0 = t1 - dt_s
        return x + self.amp * (np.cos(w * t0 + self.phase_rad) - np.cos(w * t1 + self.phase_rad)) / w

    def truth(self):
        return {"harmonic_amp": np.asarray(self.amp).tolist(), "harmonic_period_s": self.period_s,
                "harmonic_phase_rad": np.asarray(self.phase_rad).tolist()}


@numba.njit(cache=True)
def _pulses(x, q, residual):  # pragma: no cover - compiled
    """Whole pulses of weight ``q`` in ``residual + x`` sample by sample, times ``q``; the
    remainder carried in ``residual`` (in place)."""
    out = np.empty(x.shape)
    for i in range(x.shape[0]):
        for j in range(x.shape[1]):
            c = residual[j] + x[i, j]
            k = np.floor(c / q)
            residual[j] = c - k * q
            out[i, j] = k * q
    return out


@dataclass
class Quantisation(Term):
    """Pulse output of weight ``q``: the remainder is carried, so the sum is exact to one pulse."""

    q: float
    residual: NDArray = field(default_factory=lambda: np.zeros(3))

    def apply(self, x, t_s, dt_s):
        # sample by sample, so that the pulses do not depend on the block length
        return _pulses(np.ascontiguousarray(x, float), float(self.q), self.residual)

    def truth(self):
        return {"quantum": self.q}
