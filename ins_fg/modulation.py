"""Rotation modulation of a strapdown IMU (book section 3.7): the sensor frame s turns relative
to the hull b about one axis (continuous or indexed) or two axes (indexed).

The sensor frame's motion is a sequence of *moves*: each turns it about one of its own axes by
an angle, with a smooth velocity profile (sine ramps, so the table rate is continuous), followed
by a dwell. ``C_bs(t)`` and ``omega_bs_s(t)`` are exact functions of time and are used both by
the ideal IMU (truth) and by the INS computer (the table's angle encoder, assumed perfect).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .frames import rot_x, rot_y, rot_z

MODES = ("none", "single_axis", "single_axis_indexed", "dual_axis")
_ROT = (rot_x, rot_y, rot_z)


@dataclass(frozen=True)
class Modulation:
    """A rotation-modulation schedule.

    Parameters
    ----------
    mode : {"none", "single_axis", "single_axis_indexed", "dual_axis"}
        ``single_axis``: continuous rotation about the down axis at one turn per period,
        reversing direction every turn when ``alternate``. ``single_axis_indexed``: two positions,
        0 and 180 deg about the down axis, alternately +180 and -180. ``dual_axis``: four moves
        per period, +180 about down, +180 about forward, -180 about down, -180 about forward.
    period_s : float
        Time of one turn (continuous) or of one indexing cycle, s.
    move_s : float
        Duration of one indexing move, s (indexed modes).
    alternate : bool
        Reverse the direction of continuous rotation every turn (cancels scale factor x rate).
    """

    mode: str = "none"
    period_s: float = 600.0
    move_s: float = 10.0
    alternate: bool = True

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise ValueError(f"ins.rotation: expected one of {MODES}, got {self.mode!r}")
        if not self.period_s > 0:
            raise ValueError(f"ins.rotation_period_s: expected > 0, got {self.period_s!r}")

    def _schedule(self, duration_s: float):
        """Move table: start times, durations, axes, angles, ramp fractions and C_bs at start."""
        if self.mode == "none":
            return None
        if self.mode == "single_axis":
            sign = (1.0, -1.0) if self.alternate else (1.0, 1.0)
            pattern = [(2, 2 * np.pi * sign[0], self.period_s, 0.0), (2, 2 * np.pi * sign[1], self.period_s, 0.0)]
            ramp = min(0.05, 10.0 / self.period_s)
        elif self.mode == "single_axis_indexed":
            dwell = self.period_s / 2 - self.move_s
            pattern = [(2, np.pi, self.move_s, dwell), (2, -np.pi, self.move_s, dwell)]
            ramp = 0.5
        else:
            dwell = self.period_s / 4 - self.move_s
            pattern = [(2, np.pi, self.move_s, dwell), (0, np.pi, self.move_s, dwell),
                       (2, -np.pi, self.move_s, dwell), (0, -np.pi, self.move_s, dwell)]
            ramp = 0.5
        if any(p[3] < 0 for p in pattern):
            raise ValueError(f"ins.rotation_period_s: {self.period_s} s is too short for {self.mode} moves of {self.move_s} s")
        starts, durs, axes, angles = [], [], [], []
        t = 0.0
        i = 0
        while t <= duration_s + self.period_s:
            ax, ang, dur, dwell = pattern[i % len(pattern)]
            starts.append(t)
            durs.append(dur)
            axes.append(ax)
            angles.append(ang)
            t += dur + dwell
            i += 1
        C0 = np.empty((len(starts), 3, 3))
        C = np.eye(3)
        for j in range(len(starts)):
            C0[j] = C
            C = C @ _ROT[axes[j]](angles[j])
        return np.array(starts), np.array(durs), np.array(axes), np.array(angles), ramp, C0

    def evaluate(self, t_s: ArrayLike, duration_s: float) -> tuple[NDArray, NDArray] | None:
        """``C_bs`` (n, 3, 3) and ``omega_bs_s`` (n, 3, rad/s) at times ``t_s``; None if unmodulated."""
        sch = self._schedule(duration_s)
        if sch is None:
            return None
        starts, durs, axes, angles, ramp, C0 = sch
        t = np.atleast_1d(np.asarray(t_s, float))
        j = np.clip(np.searchsorted(starts, t, side="right") - 1, 0, len(starts) - 1)
        tau = np.clip((t - starts[j]) / durs[j], 0.0, 1.0)
        s, sd = _profile(tau, ramp)
        theta = angles[j] * s
        theta_dot = angles[j] * sd / durs[j]
        C = C0[j].copy()
        omega = np.zeros((len(t), 3))
        for ax in range(3):
            m = axes[j] == ax
            if np.any(m):
                C[m] = C0[j[m]] @ _ROT[ax](theta[m])
                omega[m, ax] = theta_dot[m]
        return C, omega


def _profile(tau: NDArray, ramp: float) -> tuple[NDArray, NDArray]:
    """Normalised move s(tau) in [0, 1] and ds/dtau: sine ramps of fraction ``ramp`` at each end."""
    V = 1.0 / (1.0 - ramp)
    up = V / 2 * (tau - ramp / np.pi * np.sin(np.pi * tau / ramp))
    up_d = V / 2 * (1 - np.cos(np.pi * tau / ramp))
    tr = 1.0 - tau
    dn = 1.0 - V / 2 * (tr - ramp / np.pi * np.sin(np.pi * tr / ramp))
    dn_d = V / 2 * (1 - np.cos(np.pi * tr / ramp))
    mid = V * ramp / 2 + V * (tau - ramp)
    s = np.where(tau < ramp, up, np.where(tau > 1 - ramp, dn, mid))
    sd = np.where(tau < ramp, up_d, np.where(tau > 1 - ramp, dn_d, V))
    return s, sd
