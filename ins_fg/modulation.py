"""Rotation modulation of a strapdown IMU (book section 3.7): the sensor frame s turns relative
to the hull b about one axis (continuous or indexed) or two axes (indexed).

The sensor frame's motion is a sequence of *moves*: each turns it about one of its own axes by
an angle, with a smooth velocity profile (sine ramps, so the table rate is continuous), followed
by a dwell. ``C_bs(t)`` and ``omega_bs_s(t)`` are exact functions of time and are used both by
the ideal IMU (truth) and by the simulated INS computer (which knows the table angle exactly).

The table as hardware
---------------------
The same motion is that of a gimballed table whose angles its encoders read:

* ``single_axis`` and ``single_axis_indexed``: one gimbal, angle ``alpha`` about the hull's down
  axis; ``C_bs = rot_z(alpha)``.
* ``dual_axis``: an outer gimbal turns by ``alpha`` about the hull's down axis, and the inner
  gimbal, which carries the IMU, turns by ``beta`` about the outer gimbal's forward axis:
  ``C_bs = rot_z(alpha) @ rot_x(beta)``. A move about the sensor's forward axis is a move of the
  inner gimbal (``beta`` changes by the move's angle). A move about the sensor's down axis is made
  with the inner gimbal at 0 or 180 deg, where the sensor's down axis is along or against the
  hull's, so it is a move of the outer gimbal by the angle times ``cos(beta)`` = +1 or -1. The
  schedule's cycle (+180 down, +180 forward, -180 down, -180 forward, all about the sensor's own
  axes) is therefore, in gimbal angles, ``alpha`` 0 -> 180, ``beta`` 0 -> 180, ``alpha``
  180 -> 360, ``beta`` 180 -> 0: the outer gimbal turns one way, one turn per cycle.

:meth:`Modulation.table_angles` gives those angles, :func:`C_bs_from_table` composes them,
:class:`EncoderModel` turns true angles into encoder readings, :class:`TableEncoders` streams the
readings a simulation logs (topic ``/imu/table``), and :func:`table_track` reads them back as a
:class:`TableTrack` that gives ``C_bs`` at any time covered by the log.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .errors import LogError
from .io.records import RecordTable
from .frames import rot_x, rot_y, rot_z
from .units import ARCSEC, DEG, PPM

MODES = ("none", "single_axis", "single_axis_indexed", "dual_axis")
TABLE_AXES = {"single_axis": 1, "single_axis_indexed": 1, "dual_axis": 2}
"""Number of gimbal angles (encoders) of each rotating mode: [alpha] or [alpha, beta]."""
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

    def peak_rate_radps(self) -> float:
        """Largest table rate of the schedule, rad/s (0 if unmodulated)."""
        if self.mode == "none":
            return 0.0
        if self.mode == "single_axis":
            return 2 * np.pi / self.period_s / (1.0 - min(0.05, 10.0 / self.period_s))
        return np.pi / self.move_s / (1.0 - 0.5)

    def _gimbal_schedule(self, duration_s: float):
        """The move table in gimbal terms: which gimbal each move turns, by how much, and the
        gimbal angles (n_moves, n_axes) at each move's start (see the module docstring)."""
        starts, durs, axes, angles, ramp, _ = self._schedule(duration_s)
        k = TABLE_AXES[self.mode]
        gimbal = np.zeros(len(starts), np.int64)
        delta = np.empty(len(starts))
        A0 = np.zeros((len(starts), k))
        a = np.zeros(k)
        for j in range(len(starts)):
            A0[j] = a
            if axes[j] == 2:
                # about the sensor's down axis: the outer gimbal, along or against the hull's down
                sign = 1.0 if k == 1 else float(np.cos(a[1]))
                if abs(abs(sign) - 1.0) > 1e-9:
                    raise RuntimeError(f"move {j} about the sensor's down axis with the inner gimbal at "
                                       f"{a[1] / DEG:.6f} deg, not 0 or 180: not a single gimbal's motion")
                gimbal[j], delta[j] = 0, angles[j] * np.round(sign)
            else:
                gimbal[j], delta[j] = 1, angles[j]
            a[gimbal[j]] += delta[j]
        return starts, durs, gimbal, delta, ramp, A0

    def table_angles(self, t_s: ArrayLike, duration_s: float) -> tuple[NDArray, NDArray] | None:
        """True gimbal angles (n, n_axes), rad, and their rates (n, n_axes), rad/s, at ``t_s``.

        ``single_axis*``: ``[alpha]``; ``dual_axis``: ``[alpha, beta]`` (outer about the hull's
        down axis, inner about the outer gimbal's forward axis). Angles are counted from the start
        position and not wrapped. ``C_bs_from_table(mode, angles)`` equals :meth:`evaluate`'s
        ``C_bs`` to round-off. None if unmodulated.
        """
        if self.mode == "none":
            return None
        starts, durs, gimbal, delta, ramp, A0 = self._gimbal_schedule(duration_s)
        t = np.atleast_1d(np.asarray(t_s, float))
        j = np.clip(np.searchsorted(starts, t, side="right") - 1, 0, len(starts) - 1)
        tau = np.clip((t - starts[j]) / durs[j], 0.0, 1.0)
        s, sd = _profile(tau, ramp)
        rows = np.arange(len(t))
        ang = A0[j].copy()
        rate = np.zeros_like(ang)
        ang[rows, gimbal[j]] += delta[j] * s
        rate[rows, gimbal[j]] = delta[j] * sd / durs[j]
        return ang, rate


def _check_table(mode: str, angles_rad: ArrayLike) -> NDArray:
    if mode not in TABLE_AXES:
        raise ValueError(f"table mode: expected one of {', '.join(TABLE_AXES)}, got {mode!r}")
    a = np.asarray(angles_rad, float)
    k = TABLE_AXES[mode]
    if a.ndim == 1:
        a = a[:, None] if k == 1 else a[None, :]
    if a.ndim != 2 or a.shape[1] != k:
        raise ValueError(f"table angles of mode {mode!r}: expected shape (n, {k}), got {np.shape(angles_rad)}")
    return a


def C_bs_from_table(mode: str, angles_rad: ArrayLike) -> NDArray:
    """Sensor-to-hull rotations ``C_bs`` (n, 3, 3) from rotation-table gimbal angles.

    Parameters
    ----------
    mode : {"single_axis", "single_axis_indexed", "dual_axis"}
        The table (``ins.rotation``).
    angles_rad : array_like, shape (n, 1) or (n, 2)
        ``single_axis*``: ``[alpha]``, the turn about the hull's down axis, rad:
        ``C_bs = rot_z(alpha)``. ``dual_axis``: ``[alpha, beta]``, the outer gimbal's turn about
        the hull's down axis and the inner gimbal's about the outer gimbal's forward axis, rad:
        ``C_bs = rot_z(alpha) @ rot_x(beta)``. Rotations are right-handed (:func:`ins_fg.frames.rot_z`).
        A 1-D array is read as n angles of a single-axis table, or one pair of a dual-axis table.
    """
    a = _check_table(mode, angles_rad)
    C = rot_z(a[:, 0])
    if a.shape[1] == 2:
        C = C @ rot_x(a[:, 1])
    return C


def omega_bs_s_from_table(mode: str, angles_rad: ArrayLike, rates_radps: ArrayLike) -> NDArray:
    """Table rate ``omega_bs_s`` (n, 3), rad/s in sensor axes, from gimbal angles (rad) and their
    rates (rad/s), shapes as :func:`C_bs_from_table`: ``[0, 0, alpha']`` (single axis) or
    ``rot_x(beta).T @ [0, 0, alpha'] + [beta', 0, 0]`` (dual axis)."""
    a = _check_table(mode, angles_rad)
    r = _check_table(mode, rates_radps)
    w = np.zeros((len(a), 3))
    w[:, 2] = r[:, 0]
    if a.shape[1] == 2:
        w = np.einsum("nji,nj->ni", rot_x(a[:, 1]), w)
        w[:, 0] += r[:, 1]
    return w


@dataclass(frozen=True)
class EncoderModel:
    """The rotation table's angle encoders and their errors (one encoder per gimbal axis).

    A reading of a true gimbal angle ``theta`` (counted from the start position, as a counting
    encoder sees it) is ``q * round((theta * (1 + scale) + bias + noise) / q)``: a fixed zero
    offset, a scale-factor error on the angle turned, white Gaussian noise and quantisation to the
    least count ``q``. The axes are ``[alpha]`` or ``[alpha, beta]`` (:func:`C_bs_from_table`);
    a single-axis table uses the first element of ``bias_arcsec`` and ``scale_ppm``.

    Parameters
    ----------
    bias_arcsec : tuple of 2 floats
        Zero offset of each encoder, arcsec.
    scale_ppm : tuple of 2 floats
        Scale-factor error of each encoder, ppm of the angle turned.
    noise_arcsec : float
        1-sigma white noise of each reading, arcsec.
    quantum_arcsec : float
        Least count, arcsec (0: unquantised).
    rate_hz : float
        Reading rate, Hz.
    """

    bias_arcsec: tuple = (0.0, 0.0)
    scale_ppm: tuple = (0.0, 0.0)
    noise_arcsec: float = 1.0
    quantum_arcsec: float = 1.0
    rate_hz: float = 10.0

    @classmethod
    def from_config(cls, ins) -> "EncoderModel":
        """From a scenario's ``[ins]`` section (:class:`ins_fg.scenario.InsCfg`)."""
        return cls(tuple(ins.encoder_bias_arcsec), tuple(ins.encoder_scale_ppm), ins.encoder_noise_arcsec,
                   ins.encoder_quantum_arcsec, ins.encoder_rate_hz)

    @property
    def sigma_arcsec(self) -> float:
        """1-sigma scatter of a reading about ``theta (1 + scale) + bias`` from noise and
        quantisation, arcsec: ``sqrt(noise^2 + q^2 / 12)``."""
        return float(np.hypot(self.noise_arcsec, self.quantum_arcsec / np.sqrt(12.0)))

    def read(self, angles_rad: NDArray, rng: np.random.Generator) -> NDArray:
        """Readings (n, k), rad, of true angles (n, k), rad; the noise is drawn from ``rng``."""
        a = np.asarray(angles_rad, float)
        k = a.shape[1]
        x = a / ARCSEC * (1.0 + np.asarray(self.scale_ppm[:k], float) * PPM) + np.asarray(self.bias_arcsec[:k], float)
        x = x + self.noise_arcsec * rng.standard_normal(a.shape)
        if self.quantum_arcsec > 0:
            x = self.quantum_arcsec * np.round(x / self.quantum_arcsec)
        return x * ARCSEC


class TableEncoders:
    """The encoder readings a simulation logs, produced in time order, window by window.

    Readings fall every ``1 / rate_hz`` from t = 0 up to the voyage's last IMU sample time
    ``t_end_ns``, plus one at ``t_end_ns`` itself when that is not on the grid, so a log's table
    angles cover every IMU sample.

    Parameters
    ----------
    modulation : Modulation
        The schedule (truth).
    model : EncoderModel
        The encoders.
    duration_s : float
        Voyage length, s (for the schedule).
    t_end_ns : int
        Last IMU sample time, ns since the voyage start.
    rng : numpy.random.Generator
        The encoders' own stream.
    """

    def __init__(self, modulation: Modulation, model: EncoderModel, duration_s: float, t_end_ns: int,
                 rng: np.random.Generator) -> None:
        self.modulation, self.model, self.duration_s, self.rng = modulation, model, duration_s, rng
        self.mode = modulation.mode
        self.dt_ns = int(round(1e9 / model.rate_hz))
        self.t_end_ns = int(t_end_ns)
        self._k = 0
        self._end_done = self.t_end_ns % self.dt_ns == 0

    def take(self, t_hi_ns: int) -> tuple[NDArray, NDArray, NDArray]:
        """The readings not yet taken at times up to ``t_hi_ns``: ``t_ns`` (m,) int, the true
        angles (m, k), rad, and the readings (m, k), rad."""
        k1 = min(int(t_hi_ns), self.t_end_ns) // self.dt_ns
        t_ns = np.arange(self._k, k1 + 1, dtype=np.int64) * self.dt_ns
        self._k = max(self._k, k1 + 1)
        if not self._end_done and t_hi_ns >= self.t_end_ns:
            t_ns = np.append(t_ns, np.int64(self.t_end_ns))
            self._end_done = True
        k = TABLE_AXES[self.mode]
        if not len(t_ns):
            return t_ns, np.zeros((0, k)), np.zeros((0, k))
        true = self.modulation.table_angles(t_ns / 1e9, self.duration_s)[0]
        return t_ns, true, self.model.read(true, self.rng)


@dataclass
class TableTrack:
    """Rotation-table angles read from a log, to be evaluated at any time they cover.

    Attributes
    ----------
    mode : str
        ``single_axis``, ``single_axis_indexed`` or ``dual_axis``.
    t_s : ndarray, shape (m,)
        Reading times, s since the voyage start, strictly increasing.
    angles_rad : ndarray, shape (m, k)
        The readings, rad, unwrapped (continuous across whole turns).

    Notes
    -----
    Between readings the angles are interpolated by the cubic through the four nearest readings
    (two on each side where they exist). It is exact at the readings; between them its error is
    at most ``(9/16) h^4 max|d4 theta/dt4| / 24`` for a reading interval ``h``, and it passes
    reading noise on with a gain of at most 1. docs/log_format.md gives the figures for the
    default schedules. Angles are never extrapolated: a time outside ``[t_s[0], t_s[-1]]`` is
    refused.
    """

    mode: str
    t_s: NDArray
    angles_rad: NDArray

    def __post_init__(self) -> None:
        self.angles_rad = _check_table(self.mode, self.angles_rad)
        self.t_s = np.asarray(self.t_s, float)
        if self.t_s.shape != (len(self.angles_rad),):
            raise ValueError(f"table track: {self.t_s.size} times for {len(self.angles_rad)} readings")
        if not len(self.t_s):
            raise ValueError("table track: no readings")
        if np.any(np.diff(self.t_s) <= 0):
            raise ValueError("table track: reading times must be strictly increasing")

    def angles(self, t_s: ArrayLike) -> NDArray:
        """Gimbal angles (n, k), rad, at times ``t_s`` (s since the voyage start)."""
        t = np.atleast_1d(np.asarray(t_s, float))
        lo, hi = self.t_s[0], self.t_s[-1]
        bad = ~((t >= lo - 1e-9) & (t <= hi + 1e-9))
        if np.any(bad):
            raise LogError(f"table angles cover t = {lo:.9g} to {hi:.9g} s; asked for t = {float(t[bad][0])!r} s")
        m = len(self.t_s)
        p = min(4, m)
        i = np.searchsorted(self.t_s, t, side="right") - 1
        j0 = np.clip(i - 1, 0, m - p)
        idx = j0[:, None] + np.arange(p)
        tn = self.t_s[idx]
        w = np.ones((len(t), p))
        for a in range(p):
            for b in range(p):
                if a != b:
                    w[:, a] *= (t - tn[:, b]) / (tn[:, a] - tn[:, b])
        return np.einsum("np,npk->nk", w, self.angles_rad[idx])

    def C_bs(self, t_s: ArrayLike) -> NDArray:
        """Sensor-to-hull rotations (n, 3, 3) at times ``t_s``: :func:`C_bs_from_table` of :meth:`angles`."""
        return C_bs_from_table(self.mode, self.angles(t_s))


def table_track(log, topic: str = "/imu/table") -> TableTrack | None:
    """The rotation-table angles of a voyage log (``ins_fg.TableAngles`` records), or None if the
    log has no such topic.

    Parameters
    ----------
    log : VoyageLog
        From :func:`ins_fg.io.mcap_log.read_log`.
    topic : str
        ``/imu/table`` (the encoder readings) or ``/truth/table`` (a simulation's exact angles).

    Returns
    -------
    TableTrack or None
        Angles unwrapped across whole turns (readings may be logged wrapped, provided the table
        turns less than 180 deg between consecutive readings).

    Raises
    ------
    LogError
        If a record lacks a field, mixes modes, has the wrong number of angles, a non-finite
        value, or a time not after the previous one; the message names the record.
    """
    recs = log.json_topics.get(topic)
    if not recs:
        return None
    where = f"{log.path}: {topic}"
    mode = recs[0].get("mode") if isinstance(recs[0], dict) else None
    if mode not in TABLE_AXES:
        raise LogError(f"{where} record 0: 'mode' must be one of {', '.join(TABLE_AXES)}, got {mode!r}")
    k = TABLE_AXES[mode]
    fast = _table_columns(recs, mode, k)
    if fast is not None:
        return TableTrack(mode, fast[0], np.unwrap(fast[1] * DEG, axis=0))
    t = np.empty(len(recs))
    a = np.empty((len(recs), k))
    for i, r in enumerate(recs):
        try:
            if r["mode"] != mode:
                raise ValueError(f"mode {r['mode']!r} differs from the first record's {mode!r}")
            ang = r["angles_deg"]
            if not isinstance(ang, list) or len(ang) != k:
                raise ValueError(f"'angles_deg' must hold {k} numbers for mode {mode!r}, got {ang!r}")
            t[i] = float(r["t_s"])
            a[i] = [float(x) for x in ang]
        except KeyError as e:
            raise LogError(f"{where} record {i}: missing field {e}") from None
        except (TypeError, ValueError) as e:
            raise LogError(f"{where} record {i}: {e}") from None
        if not (np.isfinite(t[i]) and np.all(np.isfinite(a[i]))):
            raise LogError(f"{where} record {i} (t_s = {r['t_s']!r}): non-finite value")
        if i and t[i] <= t[i - 1]:
            raise LogError(f"{where} record {i}: t_s = {float(t[i])!r} is not after the previous record's "
                           f"{float(t[i - 1])!r}")
    return TableTrack(mode, t, np.unwrap(a * DEG, axis=0))


def _table_columns(recs, mode: str, k: int) -> tuple[NDArray, NDArray] | None:
    """``t_s`` (n,) and ``angles_deg`` (n, k) of a :class:`~ins_fg.io.records.RecordTable` of
    table readings, read by column, if every record is good (one mode, ``k`` numbers, finite
    values, increasing times); else None, and :func:`table_track` goes record by record to name
    the first bad one."""
    if not isinstance(recs, RecordTable) or not all(recs.has(f).all() for f in ("t_s", "mode", "angles_deg")):
        return None
    try:
        t, a = recs.column("t_s"), recs.column("angles_deg")
    except ValueError:  # lists of different lengths
        return None
    if (t.dtype.kind not in "fi" or a.dtype.kind not in "fi" or a.shape != (len(recs), k)
            or not np.all(recs.column("mode", dtype=object) == mode)):
        return None
    t, a = t.astype(float), a.astype(float)
    if not (np.isfinite(t).all() and np.isfinite(a).all() and np.all(np.diff(t) > 0)):
        return None
    return t, a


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
