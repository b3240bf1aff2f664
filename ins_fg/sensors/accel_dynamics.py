"""Accelerometer dynamics of the axial spring-mass and the vibrating-string accelerometer
(book 1.2, DOMAIN.md section 4).

Axial spring-mass
    The proof mass obeys ``x'' + 2 d0 w0 x' + w0^2 x = -W`` (seed/ chapter 1.2). The output is the
    displacement scaled to unit static gain, ``y = -w0^2 x``, so
    ``y'' + 2 d0 w0 y' + w0^2 y = w0^2 W``: a second-order low-pass of natural frequency ``w0``
    and damping ratio ``d0``. :class:`AxialDynamics` discretises it exactly for an input that is
    constant over each sample (the sample mean) and returns the exact integral of ``y`` over the
    sample, so a sequence of increments is the output a velocity-counting electronics delivers.
Vibrating string
    A string tensioned by the proof mass vibrates at ``f = f0 sqrt(1 + kappa W)``, with
    ``kappa = 2 S / f0`` for a scale factor ``S = df/dW`` at zero input. The electronics convert
    the frequency back with the linear scale factor, so a single string reads
    ``W - kappa W^2 / 4 + kappa^2 W^3 / 8 - ...``. A differential pair (one string tensioned by
    +W, the other by -W) reads ``(f1 - f2) / (2 S) = W + kappa^2 W^3 / 8 + ...``: the even orders
    cancel.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numba
import numpy as np
from numpy.typing import NDArray
from scipy.linalg import expm

from .terms import Term


def axial_discretisation(omega0_radps: float, zeta: float, dt_s: float) -> tuple[NDArray, NDArray, NDArray, float]:
    """Exact zero-order-hold discretisation of the axial accelerometer with output integral.

    Returns
    -------
    Phi : (2, 2) state transition of ``[y, y']`` over one sample.
    Gam : (2,) input gain (per m/s^2 of sample-mean input).
    H : (2,) map from the state at the sample start to the integral of ``y`` over the sample, s.
    J : float, input gain of that integral, s.
    """
    w0, z = float(omega0_radps), float(zeta)
    M = np.zeros((4, 4))
    M[0, 1] = 1.0
    M[1, 0] = -w0 * w0
    M[1, 1] = -2.0 * z * w0
    M[1, 3] = w0 * w0
    M[2, 0] = 1.0
    E = expm(M * dt_s)
    return E[:2, :2].copy(), E[:2, 3].copy(), E[2, :2].copy(), float(E[2, 3])


@numba.njit(cache=True)
def _axial_run(u, state, Phi, Gam, H, J):
    n = u.shape[0]
    out = np.empty_like(u)
    for j in range(3):
        y, yd = state[j, 0], state[j, 1]
        for i in range(n):
            a = u[i, j]
            out[i, j] = H[0] * y + H[1] * yd + J * a
            y, yd = Phi[0, 0] * y + Phi[0, 1] * yd + Gam[0] * a, Phi[1, 0] * y + Phi[1, 1] * yd + Gam[1] * a
        state[j, 0], state[j, 1] = y, yd
    return out


@dataclass
class AxialDynamics(Term):
    """Second-order response of axial spring-mass accelerometers (one per axis).

    Parameters
    ----------
    omega0_radps : float
        Natural frequency, rad/s (> 0).
    zeta : float
        Damping ratio (>= 0).
    state : (3, 2) array, optional
        ``[y, y']`` per axis at the start of the next block; ``None`` starts settled at the first
        sample's input (no start-up transient), zeros start from rest.
    """

    omega0_radps: float
    zeta: float
    state: NDArray | None = None
    _cache: dict = field(default_factory=dict, repr=False)

    def apply(self, x, t_s, dt_s):
        key = float(dt_s)
        if key not in self._cache:
            self._cache = {key: axial_discretisation(self.omega0_radps, self.zeta, dt_s)}
        Phi, Gam, H, J = self._cache[key]
        u = np.ascontiguousarray(x / dt_s)
        if self.state is None:
            self.state = np.zeros((3, 2))
            self.state[:, 0] = u[0] if len(u) else 0.0
        return _axial_run(u, self.state, Phi, Gam, H, J)

    def truth(self):
        return {"natural_freq_radps": self.omega0_radps, "damping_ratio": self.zeta}


def step_response(t_s: NDArray, omega0_radps: float, zeta: float) -> NDArray:
    """Closed-form unit-step response ``y(t)`` of the axial accelerometer from rest (zeta < 1)."""
    w0, z = omega0_radps, zeta
    wd = w0 * np.sqrt(1.0 - z * z)
    t = np.asarray(t_s, float)
    return 1.0 - np.exp(-z * w0 * t) * (np.cos(wd * t) + z / np.sqrt(1.0 - z * z) * np.sin(wd * t))


@dataclass
class VibratingString(Term):
    """Vibrating-string accelerometers with frequency output (one per axis).

    Parameters
    ----------
    f0_hz : float
        Frequency of an unloaded string, Hz.
    scale_hz_per_mps2 : float
        Frequency change per unit input at zero input, ``S``, Hz per m/s^2.
    differential : bool
        A differential pair of strings (even orders cancel) rather than one string.
    """

    f0_hz: float
    scale_hz_per_mps2: float
    differential: bool = True

    @property
    def kappa_per_mps2(self) -> float:
        """Tension sensitivity ``kappa = 2 S / f0``, 1/(m/s^2)."""
        return 2.0 * self.scale_hz_per_mps2 / self.f0_hz

    def frequencies_hz(self, W_mps2: NDArray) -> tuple[NDArray, NDArray | None]:
        """String frequencies for input ``W``: the +W string, and the -W string of a pair (or None)."""
        k = self.kappa_per_mps2
        f1 = self.f0_hz * np.sqrt(1.0 + k * W_mps2)
        f2 = self.f0_hz * np.sqrt(1.0 - k * W_mps2) if self.differential else None
        return f1, f2

    def reading_mps2(self, W_mps2: NDArray) -> NDArray:
        """What the electronics report for a true input ``W``, m/s^2 (linear frequency conversion)."""
        f1, f2 = self.frequencies_hz(np.asarray(W_mps2, float))
        if self.differential:
            return (f1 - f2) / (2.0 * self.scale_hz_per_mps2)
        return (f1 - self.f0_hz) / self.scale_hz_per_mps2

    def apply(self, x, t_s, dt_s):
        return self.reading_mps2(x / dt_s) * dt_s

    def truth(self):
        return {"f0_hz": self.f0_hz, "scale_hz_per_mps2": self.scale_hz_per_mps2, "differential": self.differential}
