"""The smoother's settings (:class:`SmootherConfig`, TOML section ``[smoother]``) and its error.

Shared by every smoothing problem; it imports no problem and no solver.
"""
from __future__ import annotations

from dataclasses import dataclass, field, fields

import numpy as np

from factors import robust as frobust

from ..errors import InsFgError


class SmootherError(InsFgError):
    """The smoother cannot run on this input (names what is wrong)."""


HEIGHT_REFERENCES = ("sea_level", "none")
"""``smoother.height_reference`` without a depth gauge: ``"sea_level"`` (a surface ship: height is
the sea surface, a slowly varying state, ``height_sigma_m``), ``"none"`` (a land vehicle or an
aircraft: no height pseudo-measurement, the vertical channel follows the fixes' heights alone).
A ``/depth`` record is used either way."""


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
    height_reference: str = "sea_level"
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
    # fixed lag: a 6 h window with a 1 h lag reads, preintegrates and solves each sample in 1.2
    # windows (a 2 h window: in 2), for the same lag of later data behind every output node
    window_s: float = 21600.0
    lag_s: float = 3600.0
    streaming: bool = True
    """A fixed-lag smooth of a log given by its path reads it window by window (flat memory)."""
    checkpoint_dir: str | None = None
    """Streamed fixed lag: store each window's result here and resume from it (``--checkpoint``)."""
    # which problem: raw IMU increments or the INS's own output (docs/ins_output_smoothing.md)
    problem: str = "auto"
    ins_type: str | None = None
    ins_output: dict = field(default_factory=dict)
    esg: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.method not in ("batch", "fixed-lag"):
            raise SmootherError(f"smoother.method = {self.method!r}: expected 'batch' or 'fixed-lag'")
        for k in ("node_interval_s", "supersample_hz", "robust_k", "window_s", "lag_s", "height_sigma_m",
                  "zupt_sigma_mps", "init_pos_sigma_m", "init_vel_sigma_mps", "init_level_sigma_deg",
                  "init_heading_sigma_deg", "sea_surface_sigma_m", "sea_surface_rw_m_rth"):
            v = getattr(self, k)
            if not (isinstance(v, (int, float)) and np.isfinite(v) and v > 0):
                raise SmootherError(f"smoother.{k} = {v!r}: expected a positive number")
        if self.height_reference not in HEIGHT_REFERENCES:
            raise SmootherError(f"smoother.height_reference = {self.height_reference!r}: expected one of "
                                f"{', '.join(repr(h) for h in HEIGHT_REFERENCES)}")
        if self.robust not in frobust.KERNELS:
            raise SmootherError(f"smoother.robust = {self.robust!r}: expected one of {', '.join(frobust.KERNELS)}")
        if self.init not in ("log", "gyrocompass"):
            raise SmootherError(f"smoother.init = {self.init!r}: expected 'log' or 'gyrocompass'")
        if self.lag_s >= self.window_s:
            raise SmootherError("smoother.lag_s must be shorter than smoother.window_s")
        if self.checkpoint_dir is not None and self.method != "fixed-lag":
            raise SmootherError("smoother.checkpoint_dir (--checkpoint) needs method = 'fixed-lag': a batch smooth "
                                "has no windows to resume from")
        if self.checkpoint_dir is not None and not self.streaming:
            raise SmootherError("smoother.checkpoint_dir (--checkpoint) needs streaming = true")
        if self.problem not in ("auto", "raw_imu", "ins_output"):
            raise SmootherError(f"smoother.problem = {self.problem!r}: expected 'auto', 'raw_imu' or 'ins_output'")
        if not isinstance(self.ins_output, dict):
            raise SmootherError("smoother.ins_output: expected a table of INS-output settings")
        if not isinstance(self.esg, dict):
            raise SmootherError("smoother.esg: expected a table of ESG settings")

    @classmethod
    def from_dict(cls, d: dict) -> SmootherConfig:
        """From a ``[smoother]`` table; unknown keys are refused by name."""
        return from_table(cls, d, "smoother", SmootherError)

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


def from_table(cls, d: dict, section: str, error: type[Exception]):
    """A settings dataclass from a TOML table; an unknown key is refused by name, with the closest
    known one as a hint (``error`` is raised; ``section`` prefixes the key in the message)."""
    names = {f.name for f in fields(cls)}
    bad = sorted(set(d) - names)
    if bad:
        import difflib

        hint = difflib.get_close_matches(bad[0], names, n=1)
        raise error(f"unknown key {section}.{bad[0]}" + (f" (did you mean {hint[0]}?)" if hint else ""))
    return cls(**d)
