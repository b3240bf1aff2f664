"""Floated integrating gyro: g-sensitive and g^2-sensitive drift (book 3.4, DOMAIN.md section 4).

A single-degree-of-freedom floated rate-integrating gyro has an input axis I, a spin axis S and
an output axis O. A mass unbalance of the float along S (or along I) turns a specific force along
I (or S) into a torque about O, which the gyro reports as a rate about I: the g-sensitive drift
``D_I f_I + D_S f_S``. Unequal compliance of the rotor support along I and S (anisoelasticity)
gives the g^2-sensitive drift ``D_IS f_I f_S``. The g-insensitive drift is the ordinary bias
term of :mod:`.terms`, and the torquer scale factor acts on the platform's command (see
:mod:`ins_fg.ins.platform`).

Gyro axes: the x, y and z gyros have their input axes along the triad's x, y and z axes and
their spin axes along ``spin = (z, z, x)`` by default (the two level gyros of a platform spin
about the vertical).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from .terms import Term


@dataclass
class GSensitiveDrift(Term):
    """Mass-unbalance and anisoelastic drift of three floated gyros.

    Parameters
    ----------
    d_input : (3,) drift per unit specific force along each gyro's input axis, rad/s per m/s^2.
    d_spin : (3,) drift per unit specific force along each gyro's spin axis, rad/s per m/s^2.
    d_aniso : (3,) drift per product ``f_I f_S``, rad/s per (m/s^2)^2.
    spin : (3,) index of the triad axis each gyro's spin axis lies along.
    """

    d_input: NDArray
    d_spin: NDArray
    d_aniso: NDArray
    spin: tuple[int, int, int] = (2, 2, 0)
    needs_force = True

    def drift_radps(self, f_mps2: NDArray) -> NDArray:
        """Drift rate (n, 3), rad/s, for specific force ``f_mps2`` (n, 3) in the triad's axes."""
        f = np.asarray(f_mps2, float)
        fs = f[..., list(self.spin)]
        return self.d_input * f + self.d_spin * fs + self.d_aniso * f * fs

    def apply(self, x, t_s, dt_s):  # pragma: no cover - guarded by SensorModel.corrupt
        raise ValueError("GSensitiveDrift needs the specific force: call SensorModel.corrupt(..., f_mps2=f)")

    def apply_force(self, x: NDArray, t_s: NDArray, dt_s: float, f_mps2: NDArray) -> NDArray:
        """Increments ``x`` (n, 3), rad, plus the g-sensitive drift over each sample."""
        return x + self.drift_radps(f_mps2) * dt_s

    def truth(self):
        return {"mass_unbalance_input_radps_per_mps2": np.asarray(self.d_input).tolist(),
                "mass_unbalance_spin_radps_per_mps2": np.asarray(self.d_spin).tolist(),
                "anisoelastic_radps_per_mps2_sq": np.asarray(self.d_aniso).tolist(), "spin_axes": list(self.spin)}
