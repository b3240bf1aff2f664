"""The voyage smoother: raw IMU increments plus sparse aiding into the best trajectory.

One state per node (every ``node_interval_s`` and at every fix), one GTSAM variable per node:

``[dtheta_b (3), dr_e (3), dv_e (3) | accel bias state | gyro bias state | c_e (3), k (1)]``

(the last block only when a log is used). Between nodes, an Earth-rate IMU preintegration factor
(:mod:`factors.earth_imu`), the bias drift model (:mod:`factors.bias`) and a random walk of the
water current and log scale factor. At nodes: the fixes (with lever arm and their own
covariance), log speed, heading, height (sea level or depth gauge), zero velocity at the dock,
under robust kernels (:mod:`factors.robust`).

The factors are evaluated in Python, vectorised over the voyage, and handed to GTSAM as
whitened ``JacobianFactor``s; GTSAM eliminates the sparse system (QR, in COLAMD order) and
computes the marginal covariances. The Gauss-Newton loop with a backtracking line search runs in
Python. That avoids the quadratic cost of Python factors inside GTSAM's C++ optimisers
(DOMAIN.md section 7) and keeps the cost linear in the voyage length. Unknowns are scaled to
their natural sizes before elimination, so the nav-grade normal equations stay well conditioned.

``method = "fixed-lag"`` runs the same factors in a sliding window (:mod:`ins_fg.fixed_lag`).
"""
from __future__ import annotations

import time
from dataclasses import asdict, dataclass, field, fields
from typing import Any

import numpy as np
from numpy.typing import NDArray

from factors import bias as fbias
from factors import earth_imu as fimu
from factors import measurements as fmeas
from factors import robust as frobust

from . import frames
from .alignment import gyrocompass
from .modulation import table_track
from .errors import InsFgError
from .ins import strapdown
from .io.mcap_log import VoyageLog
from .rotations import exp_so3, log_so3, skew
from .earth import OMEGA_IE_RADPS
from .units import DEG, DEG_PER_H, DEG_PER_RTH, HOUR, MICRO_G, PPM, UG_PER_RTHZ

VRW_FLOOR_UG_RTHZ = 3.0
"""Smallest accelerometer white noise the smoother assumes, micro-g/sqrt(Hz). It also covers the
factor's own model error: gravity is interpolated linearly between nodes, and 1 m of heave
within a 10 s interval changes gravitation by about 3e-6 m/s^2 (3e-5 m/s over the interval)."""
ARW_FLOOR_DEG_RTH = 1e-4
"""Smallest gyro angle random walk the smoother assumes, deg/sqrt(h)."""
INPUT_TOPICS = ("/imu", "/imu/table", "/ins/nav", "/fix", "/log", "/heading", "/depth", "/ins/reset", "/ins/esg")
"""What the smoother reads from a voyage log (the truth is not decoded)."""
STALL_PROMISE = 1e-3
"""When no step along the Gauss-Newton direction lowers the cost, the solution counts as converged
if the linearised problem promised less than this fraction of the cost (a flat direction, such as
a loosely known start, asks for a long step worth nothing)."""
STEP_TOL = 0.02
"""Convergence: the largest step, in units of the state scales (1e-5 rad, 1 m, 1 cm/s, 1e-8 rad/s,
1e-5 m/s^2, 1 cm/s, 1e-4), is below this."""
LOG_SCALE_RW_RTS = 1e-7
"""Random-walk density of the log scale-factor error, 1/sqrt(s) (30 ppm in 24 h)."""
SF_RW_FRACTION = 1e-5
"""The IMU scale factors are static; their random walk is this fraction of the prior sigma per
sqrt(s) (0.3 % of the prior in 24 h): a numerical floor, not a model of drift."""
FILTER_MIN_SEGMENT_S = 60.0
"""The forward filter relinearises (restarts its dead reckoning) at the first fix at least this
long after the last restart, s."""
FILTER_MAX_SEGMENT_S = 600.0
"""... and at the latest after this long, s (short enough that a poor start stays in the linear regime)."""
FILTER_IEKF_ITERATIONS = 4
"""Iterations of the forward filter's node update (an iterated EKF) when its attitude moves."""
FILTER_RELINEARISE_ATT_RAD = 0.2 * np.pi / 180.0
"""... and at once, node by node, while its attitude correction exceeds this, rad."""


class SmootherError(InsFgError):
    """The smoother cannot run on this input (names what is wrong)."""


# ----------------------------------------------------------------------------- configuration
@dataclass
class SmootherConfig:
    """Smoother settings, in the units of their names (TOML section ``[smoother]``).

    IMU noise and bias-model fields left as ``None`` are taken from the log's own scenario when
    the log was simulated (metadata ``ins_fg.run``), otherwise from the ``nav_rlg`` grade.
    """

    method: str = "batch"
    node_interval_s: float = 10.0
    supersample_hz: float = 10.0
    fixes_every_s: float | None = None
    max_iterations: int = 25
    # IMU noise and bias drift (None: from --imu-grade, else the log's scenario, else nav_rlg)
    imu_grade: str | None = None
    arw_deg_rth: float | None = None
    vrw_ug_rthz: float | None = None
    gyro_bias_model: str | None = None
    gyro_bias_sigma_degph: float | None = None
    gyro_markov_sigma_degph: float | None = None
    gyro_markov_tau_h: float | None = None
    gyro_rrw_degph_rth: float | None = None
    accel_bias_model: str | None = None
    accel_bias_sigma_ug: float | None = None
    accel_markov_sigma_ug: float | None = None
    accel_markov_tau_h: float | None = None
    accel_rrw_ug_rth: float | None = None
    # initial state prior (about the INS's own initial output, or the alignment)
    init: str = "log"
    init_pos_sigma_m: float = 50.0
    init_vel_sigma_mps: float = 0.5
    init_level_sigma_deg: float = 0.05
    init_heading_sigma_deg: float = 0.5
    # fixes
    lever_arm_b_m: list = field(default_factory=lambda: [0.0, 0.0, 0.0])
    robust: str = "cauchy"
    robust_k: float = 3.0
    reject_probability: float = 0.9999
    coarse_gate_m: float | None = None
    # other aiding
    use_log: bool = True
    use_heading: bool = True
    aids_at_nodes_only: bool = False
    height_sigma_m: float = 10.0
    sea_surface_sigma_m: float = 100.0
    sea_surface_rw_m_rth: float = 2.0
    estimate_scale_factors: bool = True
    gyro_sf_sigma_ppm: float | None = None
    accel_sf_sigma_ppm: float | None = None
    current_sigma_mps: float = 1.0
    current_rw_mps_rth: float = 0.05
    log_scale_sigma_ppm: float = 10000.0
    dock_s: float = 0.0
    zupt_sigma_mps: float = 0.005
    # IMU data gaps
    gap_rate_sigma_dps: float = 1.0
    gap_accel_sigma_mps2: float = 0.5
    # fixed lag
    window_s: float = 7200.0
    lag_s: float = 3600.0
    # which problem: raw IMU increments or the INS's own output (docs/ins_output_smoothing.md)
    problem: str = "auto"
    ins_type: str | None = None
    ins_output: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.method not in ("batch", "fixed-lag"):
            raise SmootherError(f"smoother.method = {self.method!r}: expected 'batch' or 'fixed-lag'")
        for k in ("node_interval_s", "supersample_hz", "robust_k", "window_s", "lag_s", "height_sigma_m",
                  "zupt_sigma_mps", "init_pos_sigma_m", "init_vel_sigma_mps", "init_level_sigma_deg",
                  "init_heading_sigma_deg", "sea_surface_sigma_m", "sea_surface_rw_m_rth"):
            v = getattr(self, k)
            if not (isinstance(v, (int, float)) and np.isfinite(v) and v > 0):
                raise SmootherError(f"smoother.{k} = {v!r}: expected a positive number")
        if self.robust not in frobust.KERNELS:
            raise SmootherError(f"smoother.robust = {self.robust!r}: expected one of {', '.join(frobust.KERNELS)}")
        if self.init not in ("log", "gyrocompass"):
            raise SmootherError(f"smoother.init = {self.init!r}: expected 'log' or 'gyrocompass'")
        if self.lag_s >= self.window_s:
            raise SmootherError("smoother.lag_s must be shorter than smoother.window_s")
        if self.problem not in ("auto", "raw_imu", "ins_output"):
            raise SmootherError(f"smoother.problem = {self.problem!r}: expected 'auto', 'raw_imu' or 'ins_output'")
        if not isinstance(self.ins_output, dict):
            raise SmootherError("smoother.ins_output: expected a table of INS-output settings")

    @classmethod
    def from_dict(cls, d: dict) -> SmootherConfig:
        """From a ``[smoother]`` table; unknown keys are refused by name."""
        names = {f.name for f in fields(cls)}
        bad = sorted(set(d) - names)
        if bad:
            import difflib

            hint = difflib.get_close_matches(bad[0], names, n=1)
            raise SmootherError(f"unknown key smoother.{bad[0]}" + (f" (did you mean {hint[0]}?)" if hint else ""))
        return cls(**d)

    @classmethod
    def load(cls, path: str) -> SmootherConfig:
        """From a TOML file with a ``[smoother]`` section (or top-level keys)."""
        import tomllib

        try:
            with open(path, "rb") as f:
                d = tomllib.load(f)
        except tomllib.TOMLDecodeError as e:
            raise SmootherError(f"{path}: {e}") from None
        return cls.from_dict(d.get("smoother", d))


def _fill_imu_defaults(cfg: SmootherConfig, log: VoyageLog) -> tuple[SmootherConfig, str]:
    """Fill unset IMU-noise fields from the log's scenario (or the nav_rlg grade)."""
    import tomllib

    from .sensors.presets import ACCEL_PRESETS, GYRO_PRESETS

    src = "nav_rlg grade (the log has no scenario)"
    gy, ac = dict(GYRO_PRESETS["nav_rlg"]), dict(ACCEL_PRESETS["nav_rlg"])
    run = log.metadata.get("ins_fg.run")
    if cfg.imu_grade is not None:
        grades = sorted(set(GYRO_PRESETS) & set(ACCEL_PRESETS))
        if cfg.imu_grade not in grades:
            raise SmootherError(f"IMU grade {cfg.imu_grade!r} does not exist; the grades are: {', '.join(grades)}")
        gy, ac = dict(GYRO_PRESETS[cfg.imu_grade]), dict(ACCEL_PRESETS[cfg.imu_grade])
        src = f"the {cfg.imu_grade} grade (--imu-grade)"
    elif run and "scenario_toml" in run:
        sc = tomllib.loads(run["scenario_toml"])
        gy, ac = sc.get("gyro", gy), sc.get("accel", ac)
        src = "the log's scenario"
    c = SmootherConfig(**asdict(cfg))

    def put(name, value):
        if getattr(c, name) is None:
            setattr(c, name, value)

    put("arw_deg_rth", max(gy.get("arw_deg_rth", 0.0), gy.get("dither_arw_deg_rth", 0.0), ARW_FLOOR_DEG_RTH))
    put("vrw_ug_rthz", max(ac.get("vrw_ug_rthz", 0.0), VRW_FLOOR_UG_RTHZ))
    for s, d, unit, floor in (("gyro", gy, "degph", 1e-4), ("accel", ac, "ug", 1.0)):
        sig = float(np.hypot(d.get(f"bias_sigma_{unit}", 0.0), np.max(np.abs(d.get(f"bias_{unit}", [0.0]))))) \
            if f"bias_{unit}" in d else d.get(f"bias_sigma_{unit}", 0.0)
        put(f"{s}_bias_sigma_{unit}", max(sig, floor))
        put(f"{s}_markov_sigma_{unit}", d.get(f"markov_sigma_{unit}", 0.0))
        put(f"{s}_markov_tau_h", d.get("markov_tau_h", 1.0))
        rrw_key = "rrw_degph_rth" if s == "gyro" else "rrw_ug_rth"
        put(f"{s}_rrw_{unit}_rth", d.get(rrw_key, 0.0))
        put(f"{s}_bias_model", "constant_markov" if getattr(c, f"{s}_markov_sigma_{unit}") > 0 else "random_walk")
        sf = np.abs(np.asarray(d.get("scale_factor_ppm", [0.0]), float))
        put(f"{s}_sf_sigma_ppm", max(float(np.max(sf)) if sf.size else 0.0, 1.0 if s == "gyro" else 5.0))
    return c, src


def _bias_processes(c: SmootherConfig) -> tuple[fbias.BiasProcess, fbias.BiasProcess]:
    try:
        acc = fbias.BiasProcess(c.accel_bias_model, c.accel_bias_sigma_ug * MICRO_G, c.accel_markov_sigma_ug * MICRO_G,
                                c.accel_markov_tau_h * HOUR, c.accel_rrw_ug_rth * MICRO_G / 60.0)
        gyr = fbias.BiasProcess(c.gyro_bias_model, c.gyro_bias_sigma_degph * DEG_PER_H,
                                c.gyro_markov_sigma_degph * DEG_PER_H, c.gyro_markov_tau_h * HOUR,
                                c.gyro_rrw_degph_rth * DEG_PER_H / 60.0)
    except ValueError as e:
        raise SmootherError(f"smoother bias model: {e}") from None
    return acc, gyr


# ----------------------------------------------------------------------------- solution
@dataclass
class Solution:
    """A smoothed voyage: node states, their marginal sigmas, the IMU errors, and a summary.

    Attributes
    ----------
    t_s : (n,) node times since the start of the log, s.
    r_e_m, v_e_mps : (n, 3) ECEF position (m) and velocity (m/s).
    C_eb : (n, 3, 3) body-to-ECEF attitude.
    pos_sigma_ned_m : (n, 3) marginal 1-sigma of position, NED, m.
    vel_sigma_ned_mps : (n, 3) marginal 1-sigma of velocity, NED, m/s.
    rpy_sigma_deg : (n, 3) marginal 1-sigma of roll, pitch, heading, deg.
    gyro_bias_degph, gyro_bias_sigma_degph : (n, 3) gyro bias and sigma, deg/h.
    accel_bias_ug, accel_bias_sigma_ug : (n, 3) accelerometer bias and sigma, micro-g.
    current_ned_mps, current_sigma_ned_mps : (n, 2) or None, water current N, E, m/s.
    log_scale_ppm, log_scale_sigma_ppm : (n,) or None, log scale-factor error, ppm.
    fixes : dict, the fixes the smoother saw, with ``used`` flags.
    summary : dict, see :func:`smooth`.
    start_ns : int, the log's start time (Unix ns).
    """

    t_s: NDArray
    r_e_m: NDArray
    v_e_mps: NDArray
    C_eb: NDArray
    pos_sigma_ned_m: NDArray
    vel_sigma_ned_mps: NDArray
    rpy_sigma_deg: NDArray
    gyro_bias_degph: NDArray
    gyro_bias_sigma_degph: NDArray
    accel_bias_ug: NDArray
    accel_bias_sigma_ug: NDArray
    current_ned_mps: NDArray | None
    current_sigma_ned_mps: NDArray | None
    log_scale_ppm: NDArray | None
    log_scale_sigma_ppm: NDArray | None
    summary: dict
    start_ns: int = 0

    def geodetic(self) -> tuple[NDArray, NDArray, NDArray, NDArray, NDArray]:
        """lat_deg, lon_deg, height_m, vel_ned_mps (n, 3), rpy_deg (n, 3), heading in [0, 360)."""
        lat, lon, h = frames.lla_from_ecef(self.r_e_m)
        C_en = frames.C_en(lat, lon)
        v_n = np.einsum("nji,nj->ni", C_en, self.v_e_mps)
        rpy = frames.rpy_from_C_nb(np.swapaxes(C_en, -1, -2) @ self.C_eb) / DEG
        rpy[:, 2] %= 360.0
        return lat / DEG, lon / DEG, h, v_n, rpy

    def to_mcap(self, path: str) -> None:
        """Write ``/solution/nav``, ``/solution/imu_errors``, ``/solution/fix`` (atomically)."""
        from .solution_io import write_solution

        write_solution(self, path)


# ----------------------------------------------------------------------------- data preparation
@dataclass
class _Problem:
    t0_ns: int
    node_n: NDArray          # (N,) samples consumed at each node
    node_t: NDArray          # (N,) node times, s
    pre: fimu.Preintegrated  # N - 1 factors
    acc_proc: fbias.BiasProcess
    gyr_proc: fbias.BiasProcess
    use_aux: bool
    fixes: dict              # arrays for the fixes attached to nodes
    logm: dict | None
    headm: dict | None
    heightm: dict
    zupt_nodes: NDArray
    x0: dict                 # initial-state prior mean
    prior_sigma_nav: NDArray
    gaps: list
    rejected: list
    warnings: list
    cfg: SmootherConfig
    imu_t_ns: NDArray        # (n,) sample end times used
    dth_rad: NDArray         # (n, 3) increments used (the sample after a gap scaled to cover it)
    dv_mps: NDArray
    dt_nom_s: float
    fixes_thinned: int
    pre_whiten: NDArray = None       # (N - 1, 9, 9) inverse Cholesky factor of each IMU factor's covariance
    mean_input: NDArray = None       # (N - 1, 6) mean measured [specific force, rate] per factor
    sf_prior: tuple | None = None    # (gyro (3,), accel (3,)) scale-factor prior sigmas, or None
    C_sb: NDArray | None = None      # (N, 3, 3) IMU (sensor) to hull at each node; None: fixed IMU
    h_ref_samples: NDArray | None = None  # (n,) depth-gauge height reference per sample, m
    sample_rep: NDArray | None = None     # (n,) nominal sample intervals each sample covers (> 1 after a gap)


def _check_imu(log: VoyageLog) -> tuple[NDArray, NDArray, NDArray, float, list]:
    t, th, dv = log.imu_t_ns, log.imu_dtheta_rad, log.imu_dv_mps
    if t is None or len(t) < 2:
        raise SmootherError(f"{log.path}: no /imu samples (need raw IMU increments to smooth)")
    bad = ~(np.isfinite(th).all(axis=1) & np.isfinite(dv).all(axis=1))
    if bad.any():
        i = int(np.argmax(bad))
        raise SmootherError(f"{log.path}: /imu sample {i} at t = {t[i] / 1e9:.6f} s is not finite (NaN or inf)")
    d = np.diff(t)
    if (d <= 0).any():
        i = int(np.argmax(d <= 0)) + 1
        what = "repeats the previous time stamp" if d[i - 1] == 0 else "goes backwards in time"
        raise SmootherError(f"{log.path}: /imu sample {i} at t = {t[i] / 1e9:.6f} s {what} "
                            f"(previous {t[i - 1] / 1e9:.6f} s)")
    dt_nom = float(np.median(d))
    gap_idx = np.nonzero(d > 1.5 * dt_nom)[0] + 1
    gaps = [{"t_s": float(t[i - 1] / 1e9), "duration_s": float((t[i] - t[i - 1] - dt_nom) / 1e9), "sample": int(i)}
            for i in gap_idx]
    return t, th, dv, dt_nom, gaps


MOVING_SPEED_MPS = 1.0
"""Without INS output, a vehicle whose first fixes show more than this speed starts from the
fixes' track instead of a gyrocompass alignment (which needs it at rest), m/s."""


def _first_motion(fx: dict, keep: NDArray) -> tuple | None:
    """The first two kept fixes 1 to 30 s apart, if they show the vehicle moving: ``(t0_s, r0,
    t1_s, r1)`` (ECEF, m), else None."""
    idx = np.nonzero(keep)[0]
    if len(idx) < 2:
        return None
    t = np.asarray(fx["t_s"], float)[idx]
    r = frames.ecef_from_lla(fx["lat_deg"][idx] * DEG, fx["lon_deg"][idx] * DEG,
                             np.nan_to_num(fx["height_m"][idx]))
    j = int(np.searchsorted(t, t[0] + 1.0))
    if j >= len(t) or t[j] - t[0] > 30.0:
        return None
    if np.linalg.norm(r[j] - r[0]) / (t[j] - t[0]) < MOVING_SPEED_MPS:
        return None
    return float(t[0]), r[0], float(t[j]), r[j]


def _motion_start(dth, dv, imu_t_ns, t0_ns: int, t_a: float, r_a: NDArray, t_b: float, r_b: NDArray) -> dict:
    """Initial state of a moving vehicle from two fixes and the IMU between them: velocity from
    the fixes, attitude from Wahba's problem on two vector pairs, the mean specific force against
    the upward gravity (the vehicle's own acceleration, unknown, tilts it by a/g) and the hull's
    forward axis against the direction of motion (a ship's drift angle, a car's slip, are a few
    degrees). Coarse on purpose: the prior is loose and the forward filter refines it."""
    t_s = np.asarray(imu_t_ns, np.int64) / 1e9
    m = (t_s > t_a) & (t_s <= t_b)
    v = (r_b - r_a) / (t_b - t_a)
    f_b = dv[m].sum(axis=0) / max(t_b - t_a, 1e-9)
    up = -frames.gravity_ecef(r_a[None])[0]
    B = np.outer(up / np.linalg.norm(up), f_b / np.linalg.norm(f_b)) + \
        0.3 * np.outer(v / np.linalg.norm(v), np.array([1.0, 0.0, 0.0]))
    U, _, Vt = np.linalg.svd(B)
    C = U @ np.diag([1.0, 1.0, np.linalg.det(U) * np.linalg.det(Vt)]) @ Vt
    r0 = r_a + v * (t0_ns / 1e9 - t_a)
    return {"C": C, "r": r0, "v": v, "source": f"the fixes' track at {t_a:.1f} to {t_b:.1f} s (moving, no /ins/nav)",
            "motion_start": True}


def _initial_state(log: VoyageLog, cfg: SmootherConfig, dth, dv, dt_nom_s, fix_first, imu_t_ns=None,
                   t0_ns: int = 0, moving: tuple | None = None) -> dict:
    nav = log.nav.get("/ins/nav")
    if cfg.init == "log" and nav is not None and len(nav):
        lat, lon, h = nav.lat_deg[0] * DEG, nav.lon_deg[0] * DEG, nav.height_m[0]
        C_en = frames.C_en(lat, lon)
        r = frames.ecef_from_lla(lat, lon, h)
        v = C_en @ nav.vel_ned_mps[0]
        C = C_en @ frames.C_nb_from_rpy(*(nav.rpy_deg[0] * DEG))
        return {"C": C, "r": r, "v": v, "source": "/ins/nav at the start"}
    if fix_first is None:
        raise SmootherError("no initial position: the log has no /ins/nav and no fix")
    if cfg.init == "log" and moving is not None:
        # no INS output and the vehicle moves: start from the fixes' track (alignment in motion)
        return _motion_start(dth, dv, imu_t_ns, t0_ns, *moving)
    # gyrocompass: inertial-frame coarse alignment over the stationary start
    span = cfg.dock_s if cfg.dock_s > 0 else 60.0
    m = max(1, min(len(dth), int(round(span / dt_nom_s))))
    if m < 10:
        raise SmootherError(f"gyrocompass: only {m} IMU samples in the first {span:.0f} s (need 10)")
    lat, lon, h = fix_first
    t_end = np.asarray(imu_t_ns[:m], np.int64)
    al = gyrocompass(dth[:m], dv[:m], t_end, t0_ns, lat, lon, h)
    return {"C": al.C_eb, "r": frames.ecef_from_lla(lat, lon, h), "v": np.zeros(3),
            "source": f"gyrocompass over the first {al.span_s:.0f} s", "heading_sigma_deg": al.heading_sigma_deg,
            "lat_rad": lat}


def _nearest(t_meas_s: NDArray, node_t_s: NDArray, tol_s: float) -> tuple[NDArray, NDArray]:
    """For each node, the index of the nearest measurement within ``tol_s`` (and a mask)."""
    if len(t_meas_s) == 0:
        return np.zeros(len(node_t_s), int), np.zeros(len(node_t_s), bool)
    j = np.clip(np.searchsorted(t_meas_s, node_t_s), 1, len(t_meas_s) - 1) if len(t_meas_s) > 1 else np.zeros(len(node_t_s), int)
    if len(t_meas_s) > 1:
        left = np.abs(t_meas_s[j - 1] - node_t_s) <= np.abs(t_meas_s[j] - node_t_s)
        j = np.where(left, j - 1, j)
    ok = np.abs(t_meas_s[j] - node_t_s) <= tol_s
    return j, ok


def _attach_aids(t_meas_s: NDArray, node_t_s: NDArray, t_end_s: NDArray, cfg: SmootherConfig, track,
                 dt_nom: float, sample_rep: NDArray, node_n: NDArray) -> dict | None:
    """Attach aiding samples (times ``t_meas_s``, s) to their nearest nodes.

    Returns a dict with ``node``, ``t_s``, ``sample`` (the IMU sample that ends nearest to the
    measurement), ``dC`` and ``dv`` (the hull's rotation and ECEF velocity change from the node to
    the measurement, identity and zero until the forward filter fills them in), ``C_sb`` (IMU to
    hull at the measurement: the rotation table, or identity) and ``keep`` (which of the inputs
    were attached; not those inside an IMU gap). With ``cfg.aids_at_nodes_only`` only samples within half an IMU interval (and
    0.5 s) of a node are kept, as before."""
    inside = (t_meas_s >= node_t_s[0] - 0.5 * cfg.node_interval_s) & (t_meas_s <= node_t_s[-1] + 0.5 * cfg.node_interval_s)
    if len(node_t_s) > 1:
        j = np.clip(np.searchsorted(node_t_s, t_meas_s), 1, len(node_t_s) - 1)
        left = np.abs(node_t_s[j - 1] - t_meas_s) <= np.abs(node_t_s[j] - t_meas_s)
        node = np.where(left, j - 1, j)
    else:
        node = np.zeros(len(t_meas_s), int)
    if cfg.aids_at_nodes_only:
        inside &= np.abs(node_t_s[node] - t_meas_s) <= max(0.5, 0.6 * dt_nom)
    samp_all = np.clip(np.searchsorted(t_end_s, t_meas_s - 0.5 * dt_nom), 0, len(t_end_s) - 1)
    # no IMU gap between a sample and its node: the hull's motion across a gap is not known
    n_gap = np.cumsum(sample_rep > 1)
    node_samp = np.clip(node_n[node] - 1, 0, len(t_end_s) - 1)
    lo, hi = np.minimum(samp_all, node_samp), np.maximum(samp_all, node_samp)
    inside &= (n_gap[hi] - n_gap[lo]) == 0
    inside &= sample_rep[samp_all] == 1
    keep = np.nonzero(inside)[0]
    if len(keep) == 0:
        return None
    tm = t_meas_s[keep]
    samp = samp_all[keep]
    n = len(keep)
    C_sb = np.swapaxes(track.C_bs(np.clip(tm, track.t_s[0], track.t_s[-1])), -1, -2) if track is not None else None
    return {"node": node[keep], "t_s": tm, "sample": samp, "dC": np.repeat(np.eye(3)[None], n, 0),
            "u": np.zeros((n, 3)), "w": np.zeros((n, 3)), "C_sb": C_sb, "keep": keep}


def _aid_attitude(p: "_Problem", x, aid: dict, m: NDArray):
    """For the aids ``m``: the hull attitude C_eb at the measurement, the ECEF velocity there,
    ``M`` with C_eb = C_state(node) @ M (so a state Jacobian is the hull one times M^T), and
    ``dv_dth`` (n, 3, 3), the velocity's Jacobian with respect to the node's attitude: the
    velocity change to the measurement is ``C_node u + w`` (specific force resolved at the node,
    plus gravity and Coriolis), so a tilt of the node turns it."""
    k = aid["node"][m]
    M = aid["dC"][m]
    if aid["C_sb"] is not None:
        M = M @ aid["C_sb"][m]
    Ck = x.C[k]
    u = aid["u"][m]
    return Ck @ M, x.v[k] + np.einsum("nij,nj->ni", Ck, u) + aid["w"][m], M, -Ck @ skew(u)


def _check_ins_kind(log: VoyageLog) -> None:
    """Refuse logs whose /imu is not a hull-fixed strapdown IMU (platform types log torquing
    increments; a rotating IMU needs its table angle, which the log does not hold)."""
    import tomllib

    run = log.metadata.get("ins_fg.run", {})
    if "scenario_toml" not in run:
        return
    ins = tomllib.loads(run["scenario_toml"]).get("ins", {})
    kind = ins.get("type", "strapdown")
    if kind != "strapdown":
        raise SmootherError(f"{log.path}: ins.type = {kind!r}: this smoother takes raw strapdown IMU increments; "
                            f"a {kind} INS logs platform torquing increments (smoothing INS-output logs is a later issue)")
    if ins.get("rotation", "none") != "none" and not log.json_topics.get("/imu/table"):
        raise SmootherError(f"{log.path}: ins.rotation = {ins['rotation']!r}: the log does not hold the rotation-table "
                            f"angles (/imu/table), so the IMU's increments cannot be put in hull axes")


def prepare(log: VoyageLog, cfg: SmootherConfig) -> _Problem:
    """Validate the log, place the nodes, preintegrate, attach measurements (no optimisation)."""
    _check_ins_kind(log)
    t, th, dv, dt_nom_ns, gaps = _check_imu(log)
    nav = log.nav.get("/ins/nav")
    if cfg.init == "log" and nav is not None and len(nav):
        # the smoother starts where the INS's own output starts: that is the state it knows
        i0 = int(np.searchsorted(t, round(nav.t_s[0] * 1e9) + 1, side="right"))  # t is increasing: a view
        if len(t) - i0 < 2:
            raise SmootherError(f"{log.path}: no /imu samples after the first /ins/nav record")
        t, th, dv = t[i0:], th[i0:], dv[i0:]
        gaps = [dict(g, sample=g["sample"] - i0) for g in gaps if g["sample"] - i0 > 0]
    dt_nom = dt_nom_ns / 1e9
    warnings: list[str] = list(log.warnings)
    rejected: list[dict] = []
    t0_ns = int(round(nav.t_s[0] * 1e9)) if (cfg.init == "log" and nav is not None and len(nav)) else int(t[0] - dt_nom_ns)
    n_samp = len(t)
    # scale the sample after each gap to stand for the missing time too (reported, and inflated below)
    dth, dvv = (th.astype(float, copy=True), dv.astype(float, copy=True)) if gaps else \
        (np.asarray(th, float), np.asarray(dv, float))
    sample_rep = np.ones(len(t), np.int64)
    for g in gaps:
        i = g["sample"]
        fac = (t[i] - t[i - 1]) / dt_nom_ns
        dth[i] *= fac
        dvv[i] *= fac
        sample_rep[i] = max(int(round(fac)), 1)
    for g in gaps:
        warnings.append(f"/imu gap of {g['duration_s']:.3f} s after t = {g['t_s']:.3f} s: bridged by holding the "
                        f"last rate, with extra process noise")

    # fixes: validity and thinning
    fx = log.fixes
    fix_t = np.zeros(0)
    fix_keep = np.zeros(0, bool)
    if fx is None or len(fx["t_s"]) == 0:
        warnings.append("the log has no fixes: the solution is free-inertial")
    else:
        fix_t = np.asarray(fx["t_s"], float)
        cov = fx["cov_enu_m2"]
        diag = np.diagonal(cov, axis1=1, axis2=2)
        finite = np.isfinite(fx["lat_deg"]) & np.isfinite(fx["lon_deg"]) & np.isfinite(cov[:, :2, :2]).all(axis=(1, 2))
        pos = finite & (diag[:, :2] > 0).all(axis=1)
        # a fix up to half a node interval before the first node attaches to it, moved by v dt
        inside = (fix_t >= t0_ns / 1e9 - 0.5 * cfg.node_interval_s) & (fix_t <= t[-1] / 1e9 + 1e-9)
        fix_keep = pos & inside
        for i in np.nonzero(~fix_keep)[0]:
            reason = ("non-finite position or covariance" if not finite[i] else
                      "zero or negative sigma" if not pos[i] else "outside the IMU record")
            rejected.append({"topic": "/fix", "t_s": float(fix_t[i]), "reason": reason})
        if cfg.fixes_every_s:
            last = -np.inf
            for i in np.nonzero(fix_keep)[0]:
                if fix_t[i] < last + cfg.fixes_every_s - 1e-6:
                    fix_keep[i] = False
                else:
                    last = fix_t[i]
        # a fix with a vertical sigma of zero or below keeps its horizontal part only
    # nodes: a regular grid, plus every kept fix, snapped to IMU sample ends
    t_end_s = t / 1e9
    grid = np.arange(t0_ns / 1e9, t_end_s[-1] + 1e-9, cfg.node_interval_s)
    extra = np.maximum(fix_t[fix_keep], t0_ns / 1e9) if len(fix_t) else np.zeros(0)
    want = np.unique(np.r_[grid, extra, t_end_s[-1]])
    n_at = np.searchsorted(t_end_s, want - 0.5 * dt_nom, side="left") + 1  # samples consumed
    n_at = np.where(want <= t0_ns / 1e9 + 0.5 * dt_nom, 0, np.clip(n_at, 0, n_samp))
    node_n = np.unique(n_at)
    node_t = np.where(node_n == 0, t0_ns, t[np.maximum(node_n - 1, 0)]) / 1e9
    N = len(node_n)
    if N < 2:
        raise SmootherError(f"{log.path}: the IMU record is too short to smooth")

    # super-samples inside each node interval
    M = max(1, int(round(1.0 / (cfg.supersample_hz * dt_nom))))
    starts, ends, fac_of = [], [], []
    for k in range(N - 1):
        a, b = node_n[k], node_n[k + 1]
        s = np.arange(a, b, M)
        starts.append(s)
        ends.append(np.minimum(s + M, b))
        fac_of.append(np.full(len(s), k))
    starts, ends, fac_of = np.concatenate(starts), np.concatenate(ends), np.concatenate(fac_of)
    ss_th, ss_dv = fimu.supersample(dth, dvv, starts, ends)
    t_begin = np.where(starts > 0, t[np.maximum(starts - 1, 0)], t0_ns)
    ss_dt = (t[ends - 1] - t_begin) / 1e9
    noise = fimu.ImuNoise(cfg.arw_deg_rth * DEG_PER_RTH, cfg.vrw_ug_rthz * UG_PER_RTHZ)
    pre = fimu.preintegrate(ss_th, ss_dv, ss_dt, fac_of, N - 1, noise)
    for g in gaps:
        k = int(np.searchsorted(node_n, g["sample"], side="right") - 1)
        pre.inflate(k, cfg.gap_rate_sigma_dps * DEG, cfg.gap_accel_sigma_mps2, g["duration_s"])
        g["factor"] = k
    pre_whiten = np.linalg.inv(np.linalg.cholesky(pre.cov))
    sums = np.zeros((N - 1, 6))
    np.add.at(sums, fac_of, np.hstack([ss_dv, ss_th]))
    mean_input = sums / pre.dt_s[:, None]

    acc_proc, gyr_proc = _bias_processes(cfg)
    fix_first = None
    if fix_keep.any():
        i = int(np.argmax(fix_keep))
        fix_first = (fx["lat_deg"][i] * DEG, fx["lon_deg"][i] * DEG, fx["height_m"][i])
    moving = _first_motion(fx, fix_keep) if (fx is not None and len(fix_t) and "/ins/nav" not in log.nav) else None
    x0 = _initial_state(log, cfg, dth, dvv, dt_nom, fix_first, t, t0_ns, moving)
    track = table_track(log)
    # a rotating IMU: the state is the sensor frame's attitude; the table turns it against the hull
    C_sb = None
    if track is not None:
        C_sb = np.swapaxes(track.C_bs(node_t), -1, -2)  # refuses (LogError) times the readings do not cover
        if "heading_sigma_deg" not in x0:  # /ins/nav gives the hull's attitude
            x0["C"] = x0["C"] @ np.swapaxes(C_sb[0], -1, -2)
        warnings.append(f"rotating IMU ({track.mode}): biases are estimated in sensor axes; the hull attitude "
                        f"comes through the table angles of /imu/table")

    # fixes attached to their nodes
    fixes = {"node": np.zeros(0, int), "idx": np.zeros(0, int)}
    if len(fix_t):
        ki = np.nonzero(fix_keep)[0]
        node_of = np.searchsorted(node_t, fix_t[ki] - 0.5 * dt_nom)
        node_of = np.clip(node_of, 0, N - 1)
        lat, lon, h = fx["lat_deg"][ki] * DEG, fx["lon_deg"][ki] * DEG, fx["height_m"][ki].copy()
        cov = fx["cov_enu_m2"][ki].copy()
        # no usable altitude or vertical sigma: horizontal fix only (a huge vertical sigma)
        vz = ~(cov[:, 2, 2] > 0) | ~np.isfinite(cov[:, 2]).all(axis=1) | ~np.isfinite(h)
        h[~np.isfinite(h)] = 0.0
        cov[vz, 2, :] = 0.0
        cov[vz, :, 2] = 0.0
        cov[vz, 2, 2] = 1e12
        fixes = {"node": node_of, "idx": ki, "dt_s": fix_t[ki] - node_t[node_of], "lat": lat, "lon": lon, "h": h,
                 "r_e": frames.ecef_from_lla(lat, lon, h), "cov": cov, "t_s": fix_t[ki], "use_v": (~vz).astype(float)}
    else:
        fixes["t_s"] = np.zeros(0)
        fixes["use_v"] = np.zeros(0)
    n_thinned = int((~fix_keep).sum() - len([r for r in rejected if r["topic"] == "/fix"])) if len(fix_t) else 0

    # log speed and heading: every sample, attached to its nearest node; the hull's motion between
    # the node and the sample comes from the forward filter's dead reckoning (offsets dC, dv)
    track = table_track(log)
    logm = headm = None
    t_end_s = t / 1e9
    recs = log.json_topics.get("/log") if cfg.use_log else None
    use_aux = bool(recs)
    if recs:
        lt = np.array([r["t_s"] for r in recs], float)
        fwd = np.array([r["vel_fwd_mps"] if r["vel_fwd_mps"] is not None else np.nan for r in recs], float)
        stb = np.array([r.get("vel_stbd_mps") if r.get("vel_stbd_mps") is not None else np.nan for r in recs], float)
        sig = np.array([r.get("sigma_mps", 0.05) for r in recs], float)
        kind = recs[0].get("kind", "em")
        bad = ~(np.isfinite(fwd) & (sig > 0))
        for i in np.nonzero(bad)[0][:1000]:
            rejected.append({"topic": "/log", "t_s": float(lt[i]), "reason": "non-finite speed or non-positive sigma"})
        idx, axes = [], []
        for ax, arr in ((0, fwd), (1, stb)):
            good = np.isfinite(arr) & (sig > 0)
            idx.append(np.nonzero(good)[0])
            axes.append(np.full(good.sum(), ax))
        idx, axes = np.concatenate(idx), np.concatenate(axes)
        order = np.argsort(lt[idx], kind="stable")
        idx, axes = idx[order], axes[order]
        z = np.where(axes == 0, fwd[idx], stb[idx])
        logm = _attach_aids(lt[idx], node_t, t_end_s, cfg, track, dt_nom, sample_rep, node_n)
        if logm is not None:
            keep = logm.pop("keep")
            logm.update({"axis": axes[keep], "z": z[keep], "sigma": sig[idx][keep], "through_water": kind == "em"})
    recs = log.json_topics.get("/heading") if cfg.use_heading else None
    if recs:
        ht = np.array([r["t_s"] for r in recs], float)
        hd = np.array([r["heading_deg"] for r in recs], float) * DEG
        hs = np.array([r.get("sigma_deg", 0.1) for r in recs], float) * DEG
        good = np.nonzero(np.isfinite(hd) & (hs > 0) & np.isfinite(ht))[0]
        headm = _attach_aids(ht[good], node_t, t_end_s, cfg, track, dt_nom, sample_rep, node_n)
        if headm is not None:
            keep = headm.pop("keep")
            headm.update({"z": hd[good][keep], "sigma": hs[good][keep]})
    recs = log.json_topics.get("/depth")
    if recs:
        dt_ = np.array([r["t_s"] for r in recs], float)
        dd = np.array([r["depth_m"] for r in recs], float)
        ds = np.array([r.get("sigma_m", 0.1) for r in recs], float)
        j, ok = _nearest(dt_, node_t, max(0.5, 0.6 * dt_nom))
        good = ok & np.isfinite(dd[j]) & (ds[j] > 0)
        heightm = {"node": np.nonzero(good)[0], "z": -dd[j][good], "sigma": ds[j][good], "topic": "/depth"}
    else:
        heightm = {"node": np.arange(N), "z": np.zeros(N), "sigma": np.full(N, cfg.height_sigma_m), "topic": "sea_level"}
    h_ref_samples = None
    if heightm["topic"] == "/depth" and len(heightm["node"]):
        h_ref_samples = np.interp(np.arange(n_samp), node_n[heightm["node"]], heightm["z"])
    zupt = np.nonzero(node_t - t0_ns / 1e9 <= cfg.dock_s + 1e-9)[0] if cfg.dock_s > 0 else np.zeros(0, int)
    sf_prior = None
    if cfg.estimate_scale_factors:
        sf_prior = (np.full(3, cfg.gyro_sf_sigma_ppm * PPM), np.full(3, cfg.accel_sf_sigma_ppm * PPM))
    level_sig, head_sig = cfg.init_level_sigma_deg * DEG, cfg.init_heading_sigma_deg * DEG
    vel_sig = cfg.init_vel_sigma_mps
    if x0.get("motion_start"):
        level_sig, head_sig, vel_sig = max(level_sig, 3.0 * DEG), max(head_sig, 15.0 * DEG), max(vel_sig, 2.0)
    if "heading_sigma_deg" in x0:
        # a gyrocompass start is as good as the gyros: heading eps / (Omega cos lat), level bias / g
        eps = float(np.sqrt(np.max((gyr_proc.H**2) @ gyr_proc.prior_sigma()**2)))
        head_sig = max(head_sig, float(np.hypot(x0["heading_sigma_deg"] * DEG,
                                                eps / (OMEGA_IE_RADPS * max(np.cos(x0["lat_rad"]), 0.05)))))
        level_sig = max(level_sig, float(np.sqrt(np.max((acc_proc.H**2) @ acc_proc.prior_sigma()**2))) / 9.8)
        x0["prior_heading_sigma_deg"] = head_sig / DEG
    prior = np.r_[np.full(2, level_sig), head_sig,
                  np.full(3, cfg.init_pos_sigma_m), np.full(3, vel_sig)]
    return _Problem(t0_ns, node_n, node_t, pre, acc_proc, gyr_proc, use_aux, fixes, logm, headm, heightm, zupt, x0,
                    prior, gaps, rejected, warnings, cfg, t, dth, dvv, dt_nom, n_thinned, pre_whiten, mean_input,
                    sf_prior, C_sb, h_ref_samples, sample_rep)


def _dead_reckon(p: _Problem, L: "_Layout", C0: NDArray, r0: NDArray, v0: NDArray, b6: NDArray, aux0: NDArray,
                 k0: int, k1: int, aids: tuple = ()) -> tuple[NDArray, NDArray, NDArray]:
    """Strapdown dead reckoning from node ``k0`` to node ``k1`` with the IMU errors ``b6``
    ([accel, gyro] bias, m/s^2 and rad/s) and the scale factors in ``aux0`` removed: the node
    states ``C, r, v`` of nodes ``k0 .. k1`` (numba kernel, no resets). For each aid dict in
    ``aids``, the offsets ``dC``, ``dv`` of its samples in this span from their nodes are filled
    in (in place)."""
    a, b_node = int(p.node_n[k0]), int(p.node_n[k1])
    # run on past the last node far enough to reach the aids attached to it
    b = b_node
    for aid in aids:
        if aid is not None:
            m = aid["node"] == k1
            if m.any():
                b = max(b, int(aid["sample"][m].max()) + 1)
    dt = p.dt_nom_s
    C = np.empty((k1 - k0 + 1, 3, 3))
    r = np.empty((k1 - k0 + 1, 3))
    v = np.empty((k1 - k0 + 1, 3))
    C[0], r[0], v[0] = C0, r0, v0
    if b_node <= a:
        C[1:], r[1:], v[1:] = C0, r0, v0
        return C, r, v
    rep = p.sample_rep[a:b]
    gap = bool((rep > 1).any())
    dth, dvv = p.dth_rad[a:b], p.dv_mps[a:b]
    h_ref = (p.h_ref_samples[a:b] if p.h_ref_samples is not None else np.zeros(b - a)) + aux0[L.hs]
    if gap:
        # a sample that bridges a gap is integrated as that many nominal samples
        dth = np.repeat(dth / rep[:, None], rep, axis=0)
        dvv = np.repeat(dvv / rep[:, None], rep, axis=0)
        h_ref = np.repeat(h_ref, rep)
    dth = dth - b6[3:6] * dt
    dvv = dvv - b6[0:3] * dt
    if L.sf is not None:
        dvv = dvv / (1.0 + aux0[L.sf_a_cols])
        dth = dth / (1.0 + aux0[L.sf_g_cols])
    gains = np.array(strapdown.HeightAiding().gains())
    x = strapdown.initial_state(r0, v0, C0)
    e3, e33 = np.zeros((0, 3)), np.zeros((0, 3, 3))
    _, R, V, Cs, _ = strapdown.run_kernel(x, dth, dvv, dt, h_ref, gains, np.zeros(0, np.int64), np.zeros(0), np.zeros(0),
                                          1e30, 1, 1, e3, False, False, 0.0, 0.0, np.zeros(0, np.int64), e3, e33,
                                          np.zeros(4))
    end_of = np.cumsum(rep) - 1 if gap else np.arange(b - a)
    ii = end_of[p.node_n[k0 + 1:k1 + 1] - 1 - a]
    C[1:], r[1:], v[1:] = Cs[ii], R[ii], V[ii]
    for aid in aids:
        if aid is None:
            continue
        m = (aid["sample"] >= a) & (aid["sample"] < b) & (aid["node"] >= k0) & (aid["node"] <= k1)
        if m.any():
            q = end_of[aid["sample"][m] - a]
            kn = aid["node"][m] - k0
            aid["dC"][m] = np.swapaxes(C[kn], -1, -2) @ Cs[q]
            # the velocity change, split into the specific-force part (which turns with the node's
            # attitude) and gravity and Coriolis over the time to the node
            tau = (p.imu_t_ns[aid["sample"][m]] / 1e9 - p.node_t[aid["node"][m]])[:, None]
            w = (frames.gravity_ecef(r[kn]) - 2.0 * np.cross(frames.earth_rate_ecef(), v[kn])) * tau
            aid["w"][m] = w
            aid["u"][m] = np.einsum("nji,nj->ni", C[kn], V[q] - v[kn] - w)
    return C, r, v


def _segment_ends(p: _Problem, min_s: float, max_s: float) -> NDArray:
    """For every node ``k0``: the last node of a forward-filter segment that starts there, the
    first fix node at least ``min_s`` later, or the node ``max_s`` later."""
    N = len(p.node_t)
    t = p.node_t
    k_max = np.clip(np.searchsorted(t, t + max_s + 1e-9, side="right") - 1, np.arange(N) + 1, N - 1)
    is_fix = np.zeros(N, bool)
    if len(p.fixes["node"]):
        is_fix[p.fixes["node"]] = True
    fix_nodes = np.nonzero(is_fix)[0]
    if len(fix_nodes) == 0:
        return k_max
    k_min = np.searchsorted(t, t + min_s - 1e-9, side="left")
    j = np.searchsorted(fix_nodes, np.maximum(k_min, np.arange(N) + 1))
    nxt = np.where(j < len(fix_nodes), fix_nodes[np.minimum(j, len(fix_nodes) - 1)], N - 1)
    return np.minimum(nxt, k_max)


def forward_filter(p: _Problem, L: "_Layout", cfg: SmootherConfig) -> dict:
    """A forward Kalman filter over the smoother's own factors: the starting point of the
    optimisation and the statistical test of every fix.

    The voyage is cut into segments that end at fixes (at least ``FILTER_MIN_SEGMENT_S`` long, at
    most ``FILTER_MAX_SEGMENT_S``). In each, the raw increments are dead-reckoned from the filtered
    state at its start, with the estimated IMU errors removed; the between-node factors and the
    measurement rows are linearised about that track, and a Kalman filter in the solver's scaled
    coordinates runs through the nodes (prediction ``dx_j = -A_j^-1 (A_i dx_i + b)``, covariance
    ``A_j^-1 (A_i P A_i^T + I) A_j^-T``, updates with the whitened rows). Each fix is tested
    before it is used: its horizontal innovation against the 2-dof chi-square quantile at
    ``reject_probability`` and, separately, its vertical one against the 1-dof quantile, so an
    inconsistent altitude never costs the fix its horizontal position. The next segment starts
    from the corrected state, so the track follows the fixes however far free dead reckoning
    would drift (a tactical-grade IMU, hundreds of kilometres in an hour).

    Returns
    -------
    dict with ``x`` (a :class:`_State` at every node: the filtered estimates), ``fix_h_ok``,
    ``fix_v_ok`` (per fix), ``fix_chi2_h``, ``fix_chi2_v`` (the innovation statistics).
    """
    from scipy.stats import chi2

    N, D, s = len(p.node_t), L.D, L.scale
    fx = p.fixes
    nf = len(fx["node"])
    ok_h, ok_v = np.ones(nf, bool), np.ones(nf, bool)
    c2h, c2v = np.full(nf, np.nan), np.full(nf, np.nan)
    thr_h, thr_v = chi2.ppf(cfg.reject_probability, 2), chi2.ppf(cfg.reject_probability, 1)
    C = np.zeros((N, 3, 3))
    r = np.zeros((N, 3))
    v = np.zeros((N, 3))
    z = np.zeros((N, L.nz))
    aux = np.zeros((N, L.n_aux))
    ones = {"fix": np.ones(nf), "head": np.ones(len(p.headm["node"])) if p.headm else np.zeros(0),
            "log": np.ones(len(p.logm["node"])) if p.logm else np.zeros(0)}
    # the prior of the first node, in scaled coordinates
    x0 = _State(p.x0["C"][None], p.x0["r"][None], p.x0["v"][None], np.zeros((1, L.nz)), np.zeros((1, L.n_aux)))
    _, _, (A0,), b0 = _prior_block(p, L, x0)
    A0s = A0[0] * s[None, :]
    Pk = np.linalg.inv(A0s.T @ A0s)
    Ck, rk, vk, zk, auxk = p.x0["C"], p.x0["r"], p.x0["v"], np.zeros(L.nz), np.zeros(L.n_aux)
    all_fix = np.ones(nf, bool)
    streak = 0
    reinit: list[int] = []
    ends = _segment_ends(p, FILTER_MIN_SEGMENT_S, FILTER_MAX_SEGMENT_S)
    att_lim = (FILTER_RELINEARISE_ATT_RAD / s[0]) ** 2
    k0, seg = 0, 0
    while k0 < N - 1:
        k1 = int(ends[k0])
        b6 = L.H_b @ zk
        Cs, rs, vs = _dead_reckon(p, L, Ck, rk, vk, b6, auxk, k0, k1, (p.headm, p.logm))
        n = k1 - k0 + 1
        xs = _State(Cs, rs, vs, np.repeat(zk[None], n, 0), np.repeat(auxk[None], n, 0))
        blocks = _blocks(p, L, xs, ones["fix"], ones["head"], ones["log"], all_fix, k0, k1 + 1, bhi=k1, xoff=k0,
                         with_prior=False)
        meas: dict[int, list] = {}
        fix_rows = np.nonzero((fx["node"] >= k0) & (fx["node"] <= k1))[0] if nf else np.zeros(0, int)
        between = None
        for kind, keys, As, bb in blocks:
            if kind == "between":
                between = (As[0] * s[None, None, :], As[1] * s[None, None, :], bb)
                continue
            for q in range(len(keys)):
                kk = int(keys[q, 0])
                if kk == k0 and seg > 0:
                    continue  # used at the end of the previous segment
                fi = int(fix_rows[q]) if kind == "fix" else -1
                meas.setdefault(kk, []).append((kind, As[0][q] * s[None, :], bb[q], fi))
        dx = np.zeros(D)
        P = Pk
        est = np.zeros((n, D))
        for j in range(n):
            k = k0 + j
            if j > 0:
                Ai, Aj, bb = between[0][j - 1], between[1][j - 1], between[2][j - 1]
                Ainv = np.linalg.inv(Aj)
                dx = -Ainv @ (Ai @ dx + bb)
                T = Ainv @ Ai
                P = T @ P @ T.T + Ainv @ Ainv.T
            node_meas = meas.get(k, [])
            aids = [m for m in node_meas if m[0] != "fix"]
            if aids:
                # the aids at this node, as one iterated update (relinearised at the corrected
                # state while the attitude correction is large: a start after a gap is degrees off)
                dx_pred, P_pred = dx, P
                H = np.vstack([m[1] for m in aids])
                bb = np.concatenate([m[2] for m in aids])
                for it in range(FILTER_IEKF_ITERATIONS):
                    nu = -(bb + H @ (dx_pred - dx)) if it else -(bb + H @ dx_pred)
                    S = H @ P_pred @ H.T + np.eye(len(bb))
                    K = np.linalg.solve(S, H @ P_pred).T
                    dx_new = dx_pred + K @ nu
                    moved = float(np.max(np.abs((dx_new - dx)[0:3])) * s[0])
                    dx = dx_new
                    if moved < 1e-4 or it == FILTER_IEKF_ITERATIONS - 1:
                        break
                    xn = xs.sub(j, j + 1).retract((dx * s)[None], L)
                    blk = _blocks(p, L, xn, ones["fix"], ones["head"], ones["log"], all_fix, k, k + 1, bhi=k, xoff=k,
                                  with_prior=False)
                    rows = [(As[0][q] * s[None, :], bq[q]) for kind, keys, As, bq in blk if kind != "fix"
                            for q in range(len(keys))]
                    H = np.vstack([r_[0] for r_ in rows])
                    bb = np.concatenate([r_[1] for r_ in rows])
                IKH = np.eye(D) - K @ H
                P = IKH @ P_pred @ IKH.T + K @ K.T
            for kind, H, bb, fi in [m for m in node_meas if m[0] == "fix"]:
                nu = -(bb + H @ dx)
                S = H @ P @ H.T + np.eye(3)
                # rows 0, 1 are the horizontal residual alone (lower-triangular whitening)
                ch = float(nu[:2] @ np.linalg.solve(S[:2, :2], nu[:2]))
                cv = float(nu[2] ** 2 / S[2, 2])
                c2h[fi], c2v[fi] = ch, cv
                ok_h[fi] = ch <= thr_h
                if not ok_h[fi]:
                    streak += 1
                    if streak >= 2:
                        # two fixes in a row refuse the filter: the filter, not the fixes, is
                        # wrong. Inflate its covariance until this fix fits, and go on from it.
                        P = P * (ch / thr_h)
                        S = H @ P @ H.T + np.eye(3)
                        ok_h[fi] = True
                        reinit.append(fi)
                else:
                    streak = 0
                if cfg.coarse_gate_m:
                    Lc = np.linalg.cholesky(fmeas.ENU_TO_NED @ fx["cov"][fi] @ fmeas.ENU_TO_NED)
                    ok_h[fi] &= float(np.hypot(*(Lc @ nu)[:2])) <= cfg.coarse_gate_m
                ok_v[fi] = cv <= thr_v and bool(fx["use_v"][fi])
                rows = np.nonzero([ok_h[fi], ok_h[fi], ok_h[fi] and ok_v[fi]])[0]
                if len(rows) == 0:
                    continue
                Hm, bm = H[rows], bb[rows]
                nu = -(bm + Hm @ dx)
                S = Hm @ P @ Hm.T + np.eye(len(rows))
                K = np.linalg.solve(S, Hm @ P).T
                dx = dx + K @ nu
                IKH = np.eye(D) - K @ Hm
                P = IKH @ P @ IKH.T + K @ K.T
            est[j] = dx
            if 0 < j < n - 1 and np.max(np.abs(dx[0:3])) ** 2 > att_lim:
                # the attitude has moved too far from the dead-reckoned track (after a gap, from a
                # poor start) for the linearisation to hold: restart the dead reckoning from here
                k1, n = k, j + 1
                xs, est = xs.sub(0, n), est[:n]
                break
        xc = xs.retract(est * s[None, :], L)
        sl = slice(k0, k1 + 1)
        C[sl], r[sl], v[sl], z[sl], aux[sl] = xc.C, xc.r, xc.v, xc.z, xc.aux
        Ck, rk, vk, zk, auxk = xc.C[-1], xc.r[-1], xc.v[-1], xc.z[-1], xc.aux[-1]
        Pk = 0.5 * (P + P.T)
        k0, seg = k1, seg + 1
    if N == 1:
        C[0], r[0], v[0] = p.x0["C"], p.x0["r"], p.x0["v"]
    return {"x": _State(C, r, v, z, aux), "fix_h_ok": ok_h, "fix_v_ok": ok_v, "fix_chi2_h": c2h, "fix_chi2_v": c2v,
            "reinitialised_at": reinit}


# ----------------------------------------------------------------------------- the graph
class _Layout:
    """Where each unknown sits in a node's tangent vector, and its natural scale.

    ``[dtheta (3), dr_e (3), dv_e (3) | accel bias state | gyro bias state | aux]``, where ``aux``
    holds random-walk states: ``[c_e (3), k_log]`` when a log is used, then the sea-surface height
    above the ellipsoid ``h_sea`` (m), then the scale-factor errors ``[gyro (3), accel (3)]``
    (dimensionless) when they are estimated.
    """

    def __init__(self, p: _Problem) -> None:
        self.ma, self.mg = p.acc_proc.dim, p.gyr_proc.dim
        self.za = slice(9, 9 + self.ma)
        self.zg = slice(9 + self.ma, 9 + self.ma + self.mg)
        self.nz = self.ma + self.mg
        cfg = p.cfg
        names, scale, prior, rw = [], [], [], []
        if p.use_aux:
            names += ["current_x", "current_y", "current_z", "log_scale"]
            scale += [1e-2, 1e-2, 1e-2, 1e-4]
            prior += [cfg.current_sigma_mps] * 3 + [cfg.log_scale_sigma_ppm * PPM]
            rw += [cfg.current_rw_mps_rth / 60.0] * 3 + [LOG_SCALE_RW_RTS]
        self.log_cols = slice(0, 4) if p.use_aux else None
        self.hs = len(names)
        names.append("sea_surface_height")
        scale.append(1.0)
        prior.append(cfg.sea_surface_sigma_m)
        rw.append(cfg.sea_surface_rw_m_rth / 60.0)
        self.sf = None
        if p.sf_prior is not None:
            g, a = p.sf_prior
            c = len(names)
            self.sf = slice(9 + self.nz + c, 9 + self.nz + c + 6)
            self.sf_g_cols, self.sf_a_cols = slice(c, c + 3), slice(c + 3, c + 6)
            names += [f"gyro_sf_{c}" for c in "xyz"] + [f"accel_sf_{c}" for c in "xyz"]
            scale += [1e-6] * 6
            prior += list(g) + list(a)
            rw += [max(q * SF_RW_FRACTION, 1e-15) for q in list(g) + list(a)]
        self.aux_names = names
        self.n_aux = len(names)
        self.aux = slice(9 + self.nz, 9 + self.nz + self.n_aux)
        self.aux_prior_sigma = np.array(prior, float)
        self.aux_rw_rts = np.array(rw, float)
        self.D = 9 + self.nz + self.n_aux
        sc = np.ones(self.D)
        sc[0:3], sc[3:6], sc[6:9] = 1e-5, 1.0, 1e-2
        sc[self.za] = 1e-5
        sc[self.zg] = 1e-8
        sc[self.aux] = scale
        self.scale = sc
        self.H_b = np.zeros((6, self.nz))  # bias [accel, gyro] from z
        self.H_b[0:3, 0:self.ma] = p.acc_proc.H
        self.H_b[3:6, self.ma:] = p.gyr_proc.H


@dataclass
class _State:
    C: NDArray
    r: NDArray
    v: NDArray
    z: NDArray
    aux: NDArray

    def retract(self, d: NDArray, L: _Layout) -> _State:
        return _State(self.C @ exp_so3(d[:, 0:3]), self.r + d[:, 3:6], self.v + d[:, 6:9],
                      self.z + d[:, L.za.start:L.zg.stop], self.aux + d[:, L.aux])

    def retract_range(self, d: NDArray, L: _Layout, lo: int) -> _State:
        """A copy with the steps ``d`` (for nodes ``lo, lo + 1, ...``) applied."""
        hi = lo + len(d)
        part = self.sub(lo, hi).retract(d, L)
        out = _State(self.C.copy(), self.r.copy(), self.v.copy(), self.z.copy(), self.aux.copy())
        out.C[lo:hi], out.r[lo:hi], out.v[lo:hi], out.z[lo:hi], out.aux[lo:hi] = part.C, part.r, part.v, part.z, part.aux
        return out

    def sub(self, a: int, b: int) -> _State:
        return _State(self.C[a:b], self.r[a:b], self.v[a:b], self.z[a:b], self.aux[a:b])


class _ShiftedArray:
    def __init__(self, a: NDArray, off: int) -> None:
        self.a, self.off = a, off

    def __getitem__(self, idx):
        if isinstance(idx, tuple):
            return self.a[(np.asarray(idx[0]) - self.off,) + idx[1:]]
        return self.a[np.asarray(idx) - self.off]


class _Shifted:
    """A view of a state that holds nodes ``off, off + 1, ...`` indexed by global node number."""

    def __init__(self, x: _State, off: int) -> None:
        for name in ("C", "r", "v", "z", "aux"):
            setattr(self, name, _ShiftedArray(getattr(x, name), off))


def _prior_block(p: _Problem, L: _Layout, x: _State):
    """The prior of the first node: attitude (level and heading, in the level frame), position,
    velocity about the initial state; the bias and auxiliary states about zero."""
    d = np.zeros(L.D)
    d[0:3] = log_so3(p.x0["C"].T @ x.C[0])
    d[3:6] = x.r[0] - p.x0["r"]
    d[6:9] = x.v[0] - p.x0["v"]
    d[9:9 + L.nz] = x.z[0]
    d[L.aux] = x.aux[0]
    lat, lon, _ = frames.lla_from_ecef(p.x0["r"])
    C_nb = frames.C_en(lat, lon).T @ p.x0["C"]
    sig = np.ones(L.D)
    sig[0:9] = p.prior_sigma_nav
    sig[9:9 + L.ma] = p.acc_proc.prior_sigma()
    sig[9 + L.ma:9 + L.nz] = p.gyr_proc.prior_sigma()
    sig[L.aux] = L.aux_prior_sigma
    A = np.diag(1.0 / sig)
    # rotation prior expressed in the nav frame: phi_n = C_nb dtheta_b
    A[0:3, 0:3] = np.diag(1.0 / p.prior_sigma_nav[0:3]) @ C_nb
    return ("prior", np.array([[0]]), [A[None]], (A @ d)[None])


def _body(p: _Problem, x: _State, k: NDArray) -> NDArray:
    """Hull attitude C_eb at nodes ``k`` (the state holds the IMU's; a rotating IMU turns)."""
    return x.C[k] if p.C_sb is None else x.C[k] @ p.C_sb[k]


def _to_state_tangent(p: _Problem, J: NDArray, k: NDArray) -> NDArray:
    """Jacobian columns for the hull attitude -> for the IMU attitude state (in place)."""
    if p.C_sb is not None:
        J[:, :, 0:3] = J[:, :, 0:3] @ np.swapaxes(p.C_sb[k], -1, -2)
    return J


def _effective_bias(p: _Problem, L: _Layout, x: _State, i: NDArray):
    """Per factor: the IMU error seen as a bias, [accel, gyro] (m/s^2, rad/s), and its Jacobians
    with respect to the scale-factor states (the factor's mean input times the error)."""
    b6 = x.z[i] @ L.H_b.T
    if L.sf is None:
        return b6, None
    f_mean, w_mean = p.mean_input[i, 0:3], p.mean_input[i, 3:6]
    sf = x.aux[i]
    b6 = b6 + np.hstack([f_mean * sf[:, L.sf_a_cols], w_mean * sf[:, L.sf_g_cols]])
    dsf = np.zeros((len(i), 6, 6))
    dsf[:, 3 + np.arange(3), np.arange(3)] = w_mean  # gyro SF first in the aux block
    dsf[:, np.arange(3), 3 + np.arange(3)] = f_mean
    return b6, dsf


def _blocks(p: _Problem, L: _Layout, x: _State, fix_w: NDArray, head_w: NDArray, log_w: NDArray,
            fix_active: NDArray, lo: int = 0, hi: int | None = None, prior: Any = None, bhi: int | None = None,
            xoff: int = 0, with_prior: bool = True):
    """All whitened residual blocks: measurements of nodes ``[lo, hi)`` and the between-node
    factors ``k -> k + 1`` for ``k`` in ``[lo, bhi)`` (default ``hi - 1``). A list of
    ``(kind, keys, A-list, b)`` tuples, vectorised: keys (n, k) node indices, A list of
    (n, rows, D), b (n, rows). ``x`` holds every node, or the nodes from ``xoff`` on."""
    N = len(p.node_t) if hi is None else hi
    if xoff:
        x = _Shifted(x, xoff)
    out = []
    i = np.arange(lo, N - 1 if bhi is None else bhi)
    if len(i):
        pre = fimu.Preintegrated(p.pre.dt_s[i], p.pre.dR[i], p.pre.dP_m[i], p.pre.dV_mps[i], p.pre.H_bias[i],
                                 p.pre.cov[i], p.pre.bias_hat)
        b6, dsf = _effective_bias(p, L, x, i)
        res, Ji, Jj, Jb = fimu.imu_residuals(pre, x.C[i], x.r[i], x.v[i], x.C[i + 1], x.r[i + 1], x.v[i + 1], b6)
        W = p.pre_whiten[i]
        n = len(i)
        R_ = L.D
        Ai = np.zeros((n, R_, L.D))
        Aj = np.zeros((n, R_, L.D))
        bb = np.zeros((n, R_))
        WJb = W @ Jb
        Ai[:, 0:9, 0:9] = W @ Ji
        Ai[:, 0:9, 9:9 + L.nz] = WJb @ L.H_b
        if dsf is not None:
            Ai[:, 0:9, L.sf] = WJb @ dsf
        Aj[:, 0:9, 0:9] = W @ Jj
        bb[:, 0:9] = np.einsum("nij,nj->ni", W, res)
        dt = pre.dt_s
        za_i, zg_i = x.z[i][:, :L.ma], x.z[i][:, L.ma:]
        za_j, zg_j = x.z[i + 1][:, :L.ma], x.z[i + 1][:, L.ma:]
        ra, dia, dja = fbias.bias_residuals(p.acc_proc, za_i, za_j, dt)
        rg, dig, djg = fbias.bias_residuals(p.gyr_proc, zg_i, zg_j, dt)
        idx = np.arange(L.nz)
        Ai[:, 9 + idx, 9 + idx] = np.hstack([dia, dig])
        Aj[:, 9 + idx, 9 + idx] = np.hstack([dja, djg])
        bb[:, 9:9 + L.nz] = np.hstack([ra, rg])
        # the auxiliary states: random walks
        sq = L.aux_rw_rts[None, :] * np.sqrt(dt)[:, None]
        r0 = 9 + L.nz
        ax = np.arange(L.n_aux)
        Ai[:, r0 + ax, L.aux.start + ax] = -1.0 / sq
        Aj[:, r0 + ax, L.aux.start + ax] = 1.0 / sq
        bb[:, r0:] = (x.aux[i + 1] - x.aux[i]) / sq
        out.append(("between", np.stack([i, i + 1], 1), [Ai, Aj], bb))
    nodes = np.arange(lo, N)
    # prior on the first node (batch) or the marginal from the fixed-lag window
    if lo == 0 and prior is None and with_prior:
        out.append(_prior_block(p, L, x))
    elif prior is not None and with_prior:
        out.append(prior(x))
    # height: sea level (the sea-surface state) or minus a depth-gauge depth
    hm = p.heightm
    m = (hm["node"] >= lo) & (hm["node"] < N)
    if m.any():
        k = hm["node"][m]
        res, J = fmeas.height(x.r[k] - 0.0, hm["z"][m] + x.aux[k][:, L.hs], hm["sigma"][m])
        A = _pad(J, L, 0)
        A[:, 0, L.aux.start + L.hs] = -1.0 / hm["sigma"][m]
        out.append(("height", k[:, None], [A], res))
    # fixes (the vertical row only where the fix's altitude is used)
    fx = p.fixes
    m = (fx["node"] >= lo) & (fx["node"] < N) & fix_active if len(fx["node"]) else np.zeros(0, bool)
    if m.any():
        k = fx["node"][m]
        res, J = fmeas.position_fix(_body(p, x, k), x.r[k], fx["r_e"][m], fx["lat"][m], fx["lon"][m], fx["cov"][m],
                                    np.asarray(p.cfg.lever_arm_b_m, float), x.v[k], fx["dt_s"][m])
        J = _to_state_tangent(p, J, k)
        w = np.sqrt(fix_w[m])[:, None] * np.c_[np.ones((len(k), 2)), fx["use_v"][m]]
        out.append(("fix", k[:, None], [_pad(J, L, 0) * w[:, :, None]], res * w))
    hd = p.headm
    if hd is not None:
        m = (hd["node"] >= lo) & (hd["node"] < N)
        if m.any():
            k = hd["node"][m]
            C_use, _, M, _ = _aid_attitude(p, x, hd, m)
            res, J = fmeas.heading(C_use, x.r[k], hd["z"][m], hd["sigma"][m])
            J[:, :, 0:3] = J[:, :, 0:3] @ np.swapaxes(M, -1, -2)
            w = np.sqrt(head_w[m])[:, None]
            out.append(("heading", k[:, None], [_pad(J, L, 0) * w[:, :, None]], res * w))
    lg = p.logm
    if lg is not None:
        m = (lg["node"] >= lo) & (lg["node"] < N)
        if m.any():
            k = lg["node"][m]
            C_use, v_use, M, dv_dth = _aid_attitude(p, x, lg, m)
            res, J, Ja = fmeas.log_speed(C_use, v_use, x.aux[k][:, L.log_cols], lg["z"][m], lg["sigma"][m],
                                         lg["axis"][m], lg["through_water"])
            J[:, :, 0:3] = J[:, :, 0:3] @ np.swapaxes(M, -1, -2) + J[:, :, 6:9] @ dv_dth
            A = _pad(J, L, 0)
            A[:, :, L.aux.start:L.aux.start + 4] = Ja
            w = np.sqrt(log_w[m])[:, None]
            out.append(("log", k[:, None], [A * w[:, :, None]], res * w))
    if p.use_aux:
        lat, lon, _ = frames.lla_from_ecef(x.r[nodes])
        up = frames.up_ecef(lat, lon)
        res = (np.sum(up * x.aux[nodes][:, 0:3], axis=1) / 1e-3)[:, None]
        A = np.zeros((len(nodes), 1, L.D))
        A[:, 0, L.aux.start:L.aux.start + 3] = up / 1e-3
        out.append(("current_level", nodes[:, None], [A], res))
    z = p.zupt_nodes[(p.zupt_nodes >= lo) & (p.zupt_nodes < N)]
    if len(z):
        res, J = fmeas.zero_velocity(x.v[z], p.cfg.zupt_sigma_mps)
        out.append(("zupt", z[:, None], [_pad(J, L, 0)], res))
    return out


def _pad(J: NDArray, L: _Layout, col: int) -> NDArray:
    A = np.zeros((J.shape[0], J.shape[1], L.D))
    A[:, :, col:col + J.shape[2]] = J
    return A


def _cost(blocks) -> float:
    return float(sum(0.5 * np.sum(b**2) for _, _, _, b in blocks))


def _graph(blocks, L: _Layout, key0: int = 0):
    """A GTSAM ``GaussianFactorGraph``: one ``JacobianFactor`` per node interval, which stacks the
    IMU, bias and current rows with the measurement rows of its first node (the last node's go
    to the last interval), plus one factor per prior. Python builds ~N factors, not ~6N."""
    import gtsam

    g = gtsam.GaussianFactorGraph()
    s = L.scale[None, None, :]
    between = [blk for blk in blocks if blk[0] == "between"]
    if not between:
        for _, keys, As, b in blocks:
            mdl = gtsam.noiseModel.Unit.Create(b.shape[1])
            for n in range(len(keys)):
                g.add(gtsam.JacobianFactor(int(keys[n, 0] - key0), As[0][n] * s[0], -b[n], mdl))
        return g
    _, bkeys, (Ai, Aj), bb = between[0]
    lo = int(bkeys[0, 0])
    n_int = len(bkeys)
    parts_i, parts_j, parts_b = [Ai], [Aj], [bb]
    for kind, keys, As, b in blocks:
        if kind == "between":
            continue
        if kind == "prior":
            mdl = gtsam.noiseModel.Unit.Create(b.shape[1])
            for n in range(len(keys)):
                g.add(gtsam.JacobianFactor(int(keys[n, 0] - key0), As[0][n] * s[0], -b[n], mdl))
            continue
        k = keys[:, 0] - lo
        # rank the measurements within their interval (the last interval also carries the last
        # node's): each rank puts at most one measurement in each interval's factor
        slot = np.minimum(k, n_int - 1)
        order = np.argsort(slot, kind="stable")
        ks = slot[order]
        rank = np.empty(len(k), int)
        rank[order] = np.arange(len(ks)) - np.searchsorted(ks, ks)
        r = b.shape[1]
        for rk in range(int(rank.max()) + 1 if len(rank) else 0):
            sel = np.nonzero(rank == rk)[0]
            kk = k[sel]
            onj = kk >= n_int
            itv = np.minimum(kk, n_int - 1)
            Pi = np.zeros((n_int, r, L.D))
            Pj = np.zeros((n_int, r, L.D))
            Pb = np.zeros((n_int, r))
            Pi[itv[~onj]] = As[0][sel[~onj]]
            Pj[itv[onj]] = As[0][sel[onj]]
            Pb[itv] = b[sel]
            parts_i.append(Pi)
            parts_j.append(Pj)
            parts_b.append(Pb)
    A_i = np.concatenate(parts_i, axis=1) * s
    A_j = np.concatenate(parts_j, axis=1) * s
    B = -np.concatenate(parts_b, axis=1)
    mdl = gtsam.noiseModel.Unit.Create(B.shape[1])
    JF = gtsam.JacobianFactor
    for n in range(n_int):
        g.add(JF(int(bkeys[n, 0] - key0), A_i[n], int(bkeys[n, 1] - key0), A_j[n], B[n], mdl))
    return g


def _eliminate(g):
    """QR elimination in time order: the voyage is a chain, so each conditional is on the next node."""
    import gtsam

    return g.eliminateSequential(gtsam.Ordering.NaturalGaussianFactorGraph(g), gtsam.EliminateQR)


def _solve(g, n_keys: int, L: _Layout, key0: int = 0, with_model: bool = False):
    """The Gauss-Newton step of every node (natural units); with ``with_model`` also the decrease
    of the cost the linearised problem promises for that step (GTSAM's ``error`` of the Gaussian
    graph at zero minus at the step)."""
    import gtsam

    vv = _eliminate(g).optimize()
    d = np.zeros((n_keys, L.D))
    for k in range(n_keys):
        d[k] = vv.at(k + key0)
    d *= L.scale[None, :]
    if not with_model:
        return d
    zero = gtsam.VectorValues()
    for k in range(n_keys):
        zero.insert(k + key0, np.zeros(L.D))
    return d, float(g.error(zero) - g.error(vv))


def _chain_covariances(bn, n_keys: int, L: _Layout, key0: int = 0) -> NDArray:
    """Marginal covariances of every node from a chain Bayes net, by the backward recursion
    ``P_k = R^-1 R^-T + G P_k+1 G^T`` with ``G = R^-1 S`` (the Rauch-Tung-Striebel form of the
    square-root smoother): O(N), no normal equations formed."""
    D = L.D
    conds = [bn.at(i) for i in range(bn.size())]
    by_key = {int(c.firstFrontalKey()) - key0: c for c in conds}
    if len(by_key) != n_keys:
        raise SmootherError("internal: the elimination did not give one conditional per node")
    R = np.zeros((n_keys, D, D))
    Sp = np.zeros((n_keys, D, D))
    for k in range(n_keys):
        c = by_key[k]
        A = c.jacobian()[0]
        keys = [int(q) - key0 for q in c.keys()]
        R[k] = A[:, :D]
        if len(keys) > 1:
            if keys != [k, k + 1]:
                raise SmootherError(f"internal: node {k} is conditioned on {keys[1:]}, not on node {k + 1}")
            Sp[k] = A[:, D:]
    Ri = np.linalg.inv(R)  # batched; R is upper triangular and well scaled
    G = Ri @ Sp
    P = Ri @ np.swapaxes(Ri, -1, -2)
    for k in range(n_keys - 2, -1, -1):
        P[k] += G[k] @ P[k + 1] @ G[k].T
    return P * L.scale[None, :, None] * L.scale[None, None, :]


def _measurement_norms(p: _Problem, x: _State, kind: str, m: NDArray) -> NDArray:
    """Unweighted whitened residual norms of the selected fixes, heading or log measurements."""
    if kind == "fix":
        fx = p.fixes
        k = fx["node"][m]
        res, _ = fmeas.position_fix(_body(p, x, k), x.r[k], fx["r_e"][m], fx["lat"][m], fx["lon"][m], fx["cov"][m],
                                    np.asarray(p.cfg.lever_arm_b_m, float), x.v[k], fx["dt_s"][m])
        res = res * np.c_[np.ones((len(k), 2)), fx["use_v"][m]]
    elif kind == "heading":
        hd = p.headm
        k = hd["node"][m]
        C_use, _, _, _ = _aid_attitude(p, x, hd, m)
        res, _ = fmeas.heading(C_use, x.r[k], hd["z"][m], hd["sigma"][m])
    else:
        lg = p.logm
        k = lg["node"][m]
        C_use, v_use, _, _ = _aid_attitude(p, x, lg, m)
        res, _, _ = fmeas.log_speed(C_use, v_use, x.aux[k][:, 0:4], lg["z"][m], lg["sigma"][m], lg["axis"][m],
                                    lg["through_water"])
    return np.linalg.norm(res, axis=1)


class _Weights:
    """Robust (IRLS) weights of the fixes, heading and log measurements."""

    def __init__(self, p: _Problem) -> None:
        self.fix = np.ones(len(p.fixes["node"]))
        self.head = np.ones(len(p.headm["node"])) if p.headm else np.zeros(0)
        self.log = np.ones(len(p.logm["node"])) if p.logm else np.zeros(0)

    def update(self, p: _Problem, L: _Layout, x: _State, cfg: SmootherConfig, lo: int = 0, hi: int | None = None) -> None:
        """Recompute the weights of the measurements on nodes ``[lo, hi)`` from their unweighted
        whitened residuals."""
        hi = len(p.node_t) if hi is None else hi
        for kind, arr, nodes in (("fix", self.fix, p.fixes["node"]),
                                 ("heading", self.head, p.headm["node"] if p.headm else None),
                                 ("log", self.log, p.logm["node"] if p.logm else None)):
            if nodes is None or len(nodes) == 0:
                continue
            m = (nodes >= lo) & (nodes < hi)
            if not m.any():
                continue
            u = _measurement_norms(p, x, kind, m)
            arr[m] = frobust.weights(u, cfg.robust, cfg.robust_k)


def _optimise(p: _Problem, L: _Layout, x: _State, cfg: SmootherConfig, fix_active: NDArray, wts: _Weights,
              robust: bool, max_it: int, stats: dict, lo: int = 0, hi: int | None = None, prior: Any = None) -> _State:
    """Gauss-Newton with a backtracking line search over nodes ``[lo, hi)`` (the others fixed)."""
    hi = len(p.node_t) if hi is None else hi
    n = hi - lo

    def blocks(xx):
        return _blocks(p, L, xx, wts.fix, wts.head, wts.log, fix_active, lo, hi, prior)

    dmax = np.inf
    stats["converged"] = False
    for it in range(max_it):
        if robust:
            wts.update(p, L, x, cfg, lo, hi)
        t0 = time.perf_counter()
        B = blocks(x)
        c0 = _cost(B)
        t1 = time.perf_counter()
        g = _graph(B, L, key0=lo)
        t2 = time.perf_counter()
        d, promise = _solve(g, n, L, with_model=True)
        t3 = time.perf_counter()
        stats["build_s"] += t1 - t0
        stats["graph_s"] += t2 - t1
        stats["solve_s"] += t3 - t2
        stats["iterations"] += 1
        step = 1.0
        decreased = False
        for _ in range(8):
            xn = x.retract_range(step * d, L, lo)
            c1 = _cost(blocks(xn))
            if c1 <= c0 * (1 + 1e-12):
                decreased = True
                break
            step *= 0.5
        stats["line_search_s"] = stats.get("line_search_s", 0.0) + time.perf_counter() - t3
        if not decreased:
            # no decrease even along a short step: converged to round-off (or stuck: say so)
            stats["cost"] = c0
            # converged if the linear model itself promises next to nothing (a flat, nonlinear
            # direction such as a loosely known start can still ask for a long step)
            if np.max(np.abs(d / L.scale[None, :])) > 1.0 and promise > STALL_PROMISE * max(c0, 1.0):
                stats["warnings"].append(f"iteration {stats['iterations']}: no decrease along the Gauss-Newton step, "
                                         f"which promised {promise:.3g} of {c0:.6g}")
                stats["converged"] = False
            else:
                stats["converged"] = True
            break
        x = xn
        stats["cost"] = c1
        dmax = np.max(np.abs(step * d / L.scale[None, :]))
        if dmax < STEP_TOL or (c0 - c1) <= 1e-9 * max(c0, 1.0):
            stats["converged"] = True
            break
    else:
        stats["converged"] = False
        stats["warnings"].append(f"not converged after {max_it} Gauss-Newton iterations (last step "
                                 f"{dmax:.3g} state scales)")
    return x


FIT_OK_COST_PER_DOF = 2.0
"""The fit is called poor when the chi-square per degree of freedom exceeds this..."""
FIT_OK_TOPIC_CHI2 = 4.0
"""... or any topic's mean squared whitened residual per scalar row exceeds this."""
_TOPIC_OF = {"between": "imu_and_bias_model", "prior": "initial_prior", "height": "height", "fix": "/fix",
             "heading": "/heading", "log": "/log", "current_level": "current_level", "zupt": "zupt"}


def fit_status(p: _Problem, L: _Layout, x: _State, rejected: dict[str, NDArray]) -> dict:
    """Goodness of fit at the solution, from the unweighted whitened residuals of every factor
    (the measurements listed as rejected left out).

    Returns ``{"fit": {...}, "final_error": float, "warnings": [...]}`` where ``fit`` has
    ``cost`` (the chi-square: sum of squared whitened residuals), ``dof`` (scalar measurement
    rows; the process-model and prior rows balance the unknowns), ``cost_per_dof``,
    ``by_topic`` ``{TOPIC: {"n", "rows", "chi2_per_n"}}`` (``chi2_per_n``: the mean squared
    whitened residual per scalar row; about 1 or less for a model that fits) and ``ok``.
    ``final_error`` is half the chi-square, GTSAM's ``error`` of the graph without robust kernels.
    """
    nf = len(p.fixes["node"])
    w = {"fix": 1.0 - rejected.get("fix", np.zeros(nf, bool)),
         "heading": 1.0 - rejected.get("heading", np.zeros(len(p.headm["node"]) if p.headm else 0, bool)),
         "log": 1.0 - rejected.get("log", np.zeros(len(p.logm["node"]) if p.logm else 0, bool))}
    blocks = _blocks(p, L, x, w["fix"], w["heading"], w["log"], np.ones(nf, bool))
    by, total, rows_meas = {}, 0.0, 0
    for kind, keys, _, b in blocks:
        topic = _TOPIC_OF.get(kind, kind)
        if p.heightm["topic"] == "/depth" and kind == "height":
            topic = "/depth"
        sq = b**2
        if kind == "fix":
            live = (w["fix"] > 0)
            n_rows = int(np.sum((2 + p.fixes["use_v"])[live]))
            n = int(live.sum())
        elif kind in ("heading", "log"):
            n = int(np.sum(w[kind] > 0))
            n_rows = n * b.shape[1]
        else:
            n = len(keys)
            n_rows = b.size
        c = float(np.sum(sq))
        total += c
        if kind not in ("between", "prior"):
            rows_meas += n_rows
        e = by.setdefault(topic, {"n": 0, "rows": 0, "chi2": 0.0})
        e["n"] += n
        e["rows"] += n_rows
        e["chi2"] += c
    out_by = {t: {"n": e["n"], "rows": e["rows"], "chi2_per_n": e["chi2"] / max(e["rows"], 1)} for t, e in by.items()}
    dof = max(rows_meas, 1)
    cpd = total / dof
    bad = [t for t, e in out_by.items() if e["rows"] and e["chi2_per_n"] > FIT_OK_TOPIC_CHI2]
    ok = bool(cpd <= FIT_OK_COST_PER_DOF and not bad)
    warnings = []
    if not ok:
        worst = ", ".join(f"{t} {out_by[t]['chi2_per_n']:.1f}" for t in bad) or "none alone"
        warnings.append(f"poor fit: chi-square per degree of freedom {cpd:.2f} (limit {FIT_OK_COST_PER_DOF}); "
                        f"topics over {FIT_OK_TOPIC_CHI2} per row: {worst}. The estimates and their sigmas are not "
                        f"to be trusted: the assumed IMU grade or noise model does not fit this data "
                        f"(see ins-fg allan, --imu-grade)")
    return {"fit": {"cost": total, "dof": dof, "cost_per_dof": cpd, "by_topic": out_by, "ok": ok},
            "final_error": 0.5 * total, "warnings": warnings}


def _parameter_warnings(params: dict) -> list[str]:
    """A warning for every estimated parameter more than 3 sigma (of the prior) from its prior
    mean (zero)."""
    out = []
    for name, v in params.items():
        ps = v.get("prior_sigma")
        if ps and ps > 0 and abs(v["estimate"]) > 3.0 * ps:
            out.append(f"{name} = {v['estimate']:.4g} lies {abs(v['estimate']) / ps:.1f} prior sigmas from its prior "
                       f"mean 0: the assumed IMU grade does not fit this data")
    return out


def _marginals(p: _Problem, L: _Layout, x: _State, wts: _Weights, fix_active: NDArray) -> NDArray:
    """Marginal covariance of every node at the solution (square-root form throughout, so the
    nav-grade condition numbers are never squared)."""
    N = len(p.node_t)
    g = _graph(_blocks(p, L, x, wts.fix, wts.head, wts.log, fix_active), L)
    return _chain_covariances(_eliminate(g), N, L)


# ----------------------------------------------------------------------------- entry point
def smooth(log: VoyageLog | str, config: SmootherConfig | None = None) -> Solution:
    """Smooth a strapdown voyage log.

    Parameters
    ----------
    log : VoyageLog or str
        The log (:func:`ins_fg.read_log`) or its path. It must hold raw ``/imu`` increments;
        ``/fix``, ``/log``, ``/heading``, ``/depth`` are used when present.
    config : SmootherConfig, optional

    Returns
    -------
    Solution
        Node states with marginal sigmas, the estimated IMU errors, and ``summary``: node count,
        iterations, final cost, runtime and peak memory, the time split, ``measurements``
        (``{TOPIC: {"used", "rejected"}}``), ``rejected`` (``[{"topic", "t_s", "reason"}]``),
        ``parameters`` (``{NAME: {"estimate", "sigma", "prior_sigma", "truth"}}``), warnings.
    """
    from .io.mcap_log import read_log

    wall0 = time.perf_counter()
    if not isinstance(log, VoyageLog):
        log = read_log(log, topics=list(INPUT_TOPICS))
    t_read = time.perf_counter() - wall0
    cfg0 = config or SmootherConfig()
    sol = _other_problem(log, cfg0, wall0, t_read)
    if sol is not None:
        return sol
    cfg, noise_src = _fill_imu_defaults(cfg0, log)
    if cfg.method == "fixed-lag":
        from .fixed_lag import smooth_fixed_lag

        return smooth_fixed_lag(log, cfg, noise_src, wall0, t_read)
    t_a = time.perf_counter()
    p = prepare(log, cfg)
    t_b = time.perf_counter()
    L = _Layout(p)
    x, fix_active, stats = start_state(p, cfg, L)
    stats["read_s"] = t_read
    stats["preintegrate_s"] = t_b - t_a
    stats["initial_guess_s"] = time.perf_counter() - t_b
    wts = _Weights(p)
    # stage 1: least squares on the fixes that pass the forward filter's test
    x = _optimise(p, L, x, cfg, fix_active, wts, False, cfg.max_iterations, stats)
    # stage 2: every valid fix under the robust kernel (without one, the test's verdict stands)
    if cfg.robust != "none":
        fix_active = np.ones(len(p.fixes["node"]), bool)
        x = _optimise(p, L, x, cfg, fix_active, wts, True, cfg.max_iterations, stats)
    stats["fix_active"] = fix_active
    t_c = time.perf_counter()
    cov = _marginals(p, L, x, wts, fix_active)
    stats["marginals_s"] = time.perf_counter() - t_c
    sol = make_solution(p, L, x, cov, wts, cfg, log, stats, noise_src)
    _finish_summary(sol.summary, wall0)
    return sol


def _other_problem(log: VoyageLog, cfg: SmootherConfig, wall0: float, t_read: float):
    """The INS-output (or ESG) problem when the log needs it (:mod:`ins_fg.smoothing.dispatch`);
    None for the raw-IMU problem."""
    from .smoothing.dispatch import pick_problem

    kind, ins_type = pick_problem(log, cfg.problem, cfg.ins_type)
    if kind == "raw_imu":
        return None
    if kind == "esg":
        raise SmootherError(f"{log.path}: an ESG INS log: its drift-coefficient smoother is not in this build yet")
    from .smoothing.ins_output import InsOutputOptions, smooth_ins_output

    over = dict(cfg.ins_output)
    if ins_type is not None:
        over["ins_type"] = ins_type
    return smooth_ins_output(log, cfg, InsOutputOptions.from_dict(over), wall0, t_read)


def _finish_summary(summary: dict, wall0: float) -> None:
    summary["runtime_s"] = time.perf_counter() - wall0
    try:
        import resource

        # the process's peak resident set (Linux reports KiB)
        summary["peak_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    except ImportError:  # pragma: no cover
        summary["peak_rss_mb"] = None


def start_state(p: _Problem, cfg: SmootherConfig, L: _Layout):
    """The forward filter's estimates (the starting point) and the fixes that pass its test.

    A fix whose vertical innovation fails the test keeps its horizontal rows: its vertical row is
    switched off (``p.fixes["use_v"]``) and the summary says so."""
    f = forward_filter(p, L, cfg)
    fix_active = f["fix_h_ok"].copy()
    if len(p.fixes["node"]):
        p.fixes["vertical_refused"] = (p.fixes["use_v"] > 0) & ~f["fix_v_ok"]
        p.fixes["use_v"] = p.fixes["use_v"] * f["fix_v_ok"]
        p.fixes["gate_chi2_h"], p.fixes["gate_chi2_v"] = f["fix_chi2_h"], f["fix_chi2_v"]
    stats = {"iterations": 0, "build_s": 0.0, "graph_s": 0.0, "solve_s": 0.0, "cost": np.nan, "warnings": [],
             "gate_refused": ~fix_active}
    return f["x"], fix_active, stats


def _euler_jacobian(C_nb: NDArray) -> NDArray:
    """d(roll, pitch, yaw) / d(phi_n), nav-frame small rotations, by central differences (n, 3, 3)."""
    h = 1e-6
    J = np.zeros((len(C_nb), 3, 3))
    for c in range(3):
        e = np.zeros(3)
        e[c] = h
        a = frames.rpy_from_C_nb(exp_so3(e) @ C_nb)
        b = frames.rpy_from_C_nb(exp_so3(-e) @ C_nb)
        d = (a - b + np.pi) % (2 * np.pi) - np.pi
        J[:, :, c] = d / (2 * h)
    return J


def make_solution(p, L: _Layout, x: _State, cov: NDArray, wts: _Weights, cfg: SmootherConfig, log: VoyageLog,
                  stats: dict, noise_src: str) -> Solution:
    """Assemble a :class:`Solution` (sigmas in NED and Euler angles, IMU errors, summary)."""
    import json

    from scipy.stats import chi2

    lat, lon, _ = frames.lla_from_ecef(x.r)
    C_en = frames.C_en(lat, lon)
    C_ne = np.swapaxes(C_en, -1, -2)
    P_r = C_ne @ cov[:, 3:6, 3:6] @ C_en
    P_v = C_ne @ cov[:, 6:9, 6:9] @ C_en
    C_eb = _body(p, x, np.arange(len(x.r)))
    C_nb = C_ne @ C_eb
    Jrpy = _euler_jacobian(C_nb) @ C_nb
    if p.C_sb is not None:
        Jrpy = Jrpy @ np.swapaxes(p.C_sb, -1, -2)
    P_a = Jrpy @ cov[:, 0:3, 0:3] @ np.swapaxes(Jrpy, -1, -2)
    sd = lambda P: np.sqrt(np.maximum(np.diagonal(P, axis1=1, axis2=2), 0.0))
    Hb = L.H_b
    b6 = x.z @ Hb.T
    Pz = cov[:, L.za.start:L.zg.stop, L.za.start:L.zg.stop]
    Pb = Hb @ Pz @ Hb.T
    sb = sd(Pb)
    cur = cur_s = ks = kss = None
    if p.use_aux:
        c_n = np.einsum("nij,nj->ni", C_ne, x.aux[:, 0:3])
        cur = c_n[:, :2]
        Pc = C_ne @ cov[:, L.aux.start:L.aux.start + 3, L.aux.start:L.aux.start + 3] @ C_en
        cur_s = sd(Pc)[:, :2]
        ks = x.aux[:, 3] / PPM
        kss = np.sqrt(np.maximum(cov[:, L.aux.start + 3, L.aux.start + 3], 0)) / PPM

    # measurement bookkeeping and rejection by the final residuals
    fix_active = stats.get("fix_active", np.ones(len(p.fixes["node"]), bool))
    norms = {}
    for kind, n in (("fix", len(p.fixes["node"])), ("heading", len(wts.head)), ("log", len(wts.log))):
        if n:
            norms[kind] = _measurement_norms(p, x, kind, np.ones(n, bool))
    rejected = list(p.rejected)
    meas = {}
    rej_mask: dict[str, NDArray] = {}
    for kind, topic, tt in (("fix", "/fix", p.fixes.get("t_s", np.zeros(0))),
                            ("heading", "/heading", p.headm["t_s"] if p.headm else np.zeros(0)),
                            ("log", "/log", p.logm["t_s"] if p.logm else np.zeros(0))):
        u = norms.get(kind, np.zeros(0))
        dof = 2 + p.fixes["use_v"] if kind == "fix" else np.ones(len(u))
        thr = np.sqrt(chi2.ppf(cfg.reject_probability, dof)) if len(u) else np.zeros(0)
        rej = u > thr
        gate = np.zeros(len(u), bool)
        if kind == "fix" and len(u):
            gate = ~fix_active
            rej &= fix_active
            for i in np.nonzero(gate)[0]:
                rejected.append({"topic": topic, "t_s": float(tt[i]),
                                 "reason": f"forward-filter test: horizontal innovation chi2 "
                                           f"{p.fixes['gate_chi2_h'][i]:.1f} exceeds "
                                           f"{chi2.ppf(cfg.reject_probability, 2):.1f} (2 dof)"})
        rej_mask[kind] = rej | gate
        for i in np.nonzero(rej)[0]:
            rejected.append({"topic": topic, "t_s": float(tt[i]),
                             "reason": f"residual {u[i]:.1f} sigma exceeds {thr[i]:.1f} ({cfg.robust} kernel)"})
        pre_rej = sum(1 for r in p.rejected if r["topic"] == topic)
        if kind == "fix" or len(u):
            meas[topic] = {"used": int((~rej & ~gate).sum()), "rejected": int(rej.sum() + gate.sum() + pre_rej)}
    if len(p.fixes["node"]) and "vertical_refused" in p.fixes:
        vr = p.fixes["vertical_refused"] & fix_active
        meas["/fix"]["vertical_refused"] = int(vr.sum())
        for i in np.nonzero(vr)[0][:1000]:
            rejected.append({"topic": "/fix", "t_s": float(p.fixes["t_s"][i]), "vertical_only": True,
                             "reason": f"altitude refused (vertical innovation chi2 {p.fixes['gate_chi2_v'][i]:.1f}); "
                                       f"the horizontal position is used"})
    if p.heightm["topic"] == "/depth":
        meas["/depth"] = {"used": len(p.heightm["node"]), "rejected": 0}
    if p.fixes_thinned:
        meas["/fix"]["thinned"] = int(p.fixes_thinned)
    meas["/imu"] = {"used": len(p.imu_t_ns), "rejected": 0, "gaps": len(p.gaps)}
    rejected.sort(key=lambda r: (r["t_s"], r["topic"]))
    fit = fit_status(p, L, x, rej_mask)

    # parameters against truth
    truth = {}
    run = log.metadata.get("ins_fg.run", {})
    if "truth_parameters_json" in run:
        truth = json.loads(run["truth_parameters_json"])
    params = {}

    T_rec = float(np.sum(p.pre.dt_s))
    mean_input = {"accel": p.dv_mps.sum(axis=0) / T_rec, "gyro": p.dth_rad.sum(axis=0) / T_rec}
    sf_est = L.sf is not None

    def sf_truth(sensor: str, axis: int) -> float:
        terms = truth.get(sensor, {})
        return float(np.asarray(terms.get("ScaleFactor", {}).get("scale_factor", [0.0] * 3))[axis])

    def bias_truth(sensor: str, axis: int, scale: float):
        """The constant bias the smoother can see: the turn-on bias, plus (when scale factors are
        not estimated) scale factor times the mean input on that axis (for the vertical
        accelerometer, SF x g then looks exactly like a bias)."""
        if not truth:
            return None, None
        terms = truth.get(sensor, {})
        b = float(np.asarray(terms.get("ConstantBias", {}).get("bias", [0.0, 0.0, 0.0]))[axis])
        if sf_est:
            return b / scale, b / scale
        sf = terms.get("ScaleFactor", {})
        u = float(mean_input[sensor][axis])
        k = sf_truth(sensor, axis) + float(np.asarray(sf.get("scale_factor_asym", [0.0] * 3))[axis]) * np.sign(u)
        return (b + k * u) / scale, b / scale

    for sensor, sl, proc, scale, unit in (("accel", L.za, p.acc_proc, MICRO_G, "ug"),
                                          ("gyro", L.zg, p.gyr_proc, DEG_PER_H, "degph")):
        for ax, name in enumerate("xyz"):
            j = sl.start + ax  # the constant part (constant_markov) or the bias itself, at the first node
            eff, turn_on = bias_truth(sensor, ax, scale)
            params[f"{sensor}_bias_{name}_{unit}"] = {
                "estimate": float(x.z[0, j - 9] / scale), "sigma": float(np.sqrt(cov[0, j, j]) / scale),
                "prior_sigma": float(proc.prior_sigma()[ax] / scale), "truth": eff, "truth_turn_on": turn_on}
    if sf_est:
        for sensor, cols in (("gyro", L.sf_g_cols), ("accel", L.sf_a_cols)):
            for ax, name in enumerate("xyz"):
                c = cols.start + ax
                j = L.aux.start + c
                params[f"{sensor}_scale_factor_{name}_ppm"] = {
                    "estimate": float(x.aux[0, c] / PPM), "sigma": float(np.sqrt(cov[0, j, j]) / PPM),
                    "prior_sigma": float(L.aux_prior_sigma[c] / PPM),
                    "truth": sf_truth(sensor, ax) / PPM if truth else None}
    j = L.aux.start + L.hs
    params["sea_surface_height_m"] = {"estimate": float(np.mean(x.aux[:, L.hs])),
                                      "sigma": float(np.sqrt(cov[len(cov) // 2, j, j])),
                                      "prior_sigma": cfg.sea_surface_sigma_m,
                                      "truth": 0.0 if truth else None}
    if p.use_aux:
        sc_toml = {}
        if "scenario_toml" in run:
            import tomllib

            sc_toml = tomllib.loads(run["scenario_toml"]).get("log", {})
        k_est = float(np.mean(ks))
        params["log_scale_factor_ppm"] = {"estimate": k_est, "sigma": float(kss[len(kss) // 2]),
                                          "prior_sigma": cfg.log_scale_sigma_ppm,
                                          "truth": sc_toml.get("scale_factor_ppm") if sc_toml else None}
        cur_truth = sc_toml.get("current_ned_mps") if sc_toml and sc_toml.get("kind", "em") == "em" else None
        for a, nm in enumerate(("north", "east")):
            params[f"current_{nm}_mps"] = {"estimate": float(np.mean(cur[:, a])), "sigma": float(cur_s[len(cur_s) // 2, a]),
                                           "prior_sigma": cfg.current_sigma_mps,
                                           "truth": float(cur_truth[a]) if cur_truth else None}
    summary = {
        "method": cfg.method, "nodes": len(p.node_t), "node_interval_s": cfg.node_interval_s,
        "iterations": int(stats["iterations"]), "final_cost": float(stats["cost"]),
        "final_error": fit["final_error"], "converged": bool(stats.get("converged", False)), "fit": fit["fit"],
        "time_split_s": {k: float(stats.get(k, 0.0)) for k in ("read_s", "preintegrate_s", "initial_guess_s", "build_s",
                                                              "graph_s", "solve_s", "line_search_s", "marginals_s")},
        "imu_noise_from": noise_src,
        "initial_state_from": p.x0["source"],
        "measurements": meas, "rejected": rejected,
        "imu_gaps": [{k: g[k] for k in ("t_s", "duration_s")} for g in p.gaps],
        "parameters": params, "warnings": p.warnings + stats["warnings"] + fit["warnings"] +
        _parameter_warnings(params),
        "config": {k: v for k, v in asdict(cfg).items()},
    }
    return Solution(p.node_t.copy(), x.r, x.v, C_eb, sd(P_r), sd(P_v), sd(P_a) / DEG,
                    b6[:, 3:6] / DEG_PER_H, sb[:, 3:6] / DEG_PER_H, b6[:, 0:3] / MICRO_G, sb[:, 0:3] / MICRO_G,
                    cur, cur_s, ks, kss, summary, log.start_ns)
