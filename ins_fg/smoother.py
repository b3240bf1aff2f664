"""The voyage smoother's public face: :func:`smooth` picks the smoothing problem a log needs and runs it.

The work is done in :mod:`ins_fg.smoothing`:

* :mod:`~ins_fg.smoothing.config` -- :class:`SmootherConfig` (TOML ``[smoother]``) and :class:`SmootherError`;
* :mod:`~ins_fg.smoothing.raw_imu` -- the raw strapdown problem (preintegration, bias processes,
  forward filter, the whitened blocks), batch or fixed-lag;
* :mod:`~ins_fg.smoothing.solver` -- the shared solver (Gauss-Newton with line search, GTSAM QR
  elimination, chain marginals, the fixed-lag window with marginal priors);
* :mod:`~ins_fg.smoothing.aiding` -- fixes, log, heading and depth attached to the nodes;
* :mod:`~ins_fg.smoothing.solution` -- :class:`Solution`, the fit status and the summary.

Imports run one way: this module -> the problems -> the solver and the aiding -> :mod:`factors`.
"""
from __future__ import annotations

import time

from .io.mcap_log import VoyageLog
from .smoothing import raw_imu, streaming
from .smoothing.config import SmootherConfig, SmootherError
from .smoothing.raw_imu import (ARW_FLOOR_DEG_RTH, VRW_FLOOR_UG_RTHZ, fill_imu_defaults, forward_filter, prepare,
                                start_state)
from .smoothing.solution import Solution

__all__ = ["ARW_FLOOR_DEG_RTH", "INPUT_TOPICS", "VRW_FLOOR_UG_RTHZ", "Solution", "SmootherConfig", "SmootherError",
           "fill_imu_defaults", "forward_filter", "prepare", "smooth", "start_state"]

STREAM_PEEK_S = 600.0
"""A fixed-lag smooth of a log path reads its first this many seconds to pick the problem."""
INPUT_TOPICS = ("/imu", "/imu/table", "/ins/nav", "/fix", "/log", "/heading", "/depth", "/ins/reset", "/ins/esg")
"""What the smoother reads from a voyage log (the truth is not decoded)."""


def smooth(log: VoyageLog | str, config: SmootherConfig | None = None) -> Solution:
    """Smooth a voyage log: raw strapdown IMU increments, or the INS's own output.

    Parameters
    ----------
    log : VoyageLog or str
        The log (:func:`ins_fg.read_log`) or its path. It holds raw ``/imu`` increments (the
        strapdown smoother, docs/smoother.md) or ``/ins/nav`` output (semi-analytic, geometric,
        analytic, or strapdown without ``/imu``: docs/ins_output_smoothing.md); ``/fix``, ``/log``,
        ``/heading``, ``/depth``, ``/ins/reset`` are used when present. The path is picked by
        :func:`ins_fg.smoothing.dispatch.pick_problem` from the log and ``config.problem`` /
        ``config.ins_type``.
    config : SmootherConfig, optional

    Returns
    -------
    Solution
        Node states with marginal sigmas, the estimated IMU errors, and ``summary``: node count,
        iterations, final cost, runtime and peak memory, the time split, ``measurements``
        (``{TOPIC: {"used", "rejected"}}``), ``rejected`` (``[{"topic", "t_s", "reason"}]``),
        ``parameters`` (``{NAME: {"estimate", "sigma", "prior_sigma", "truth"}}``), warnings.

    Raises
    ------
    SmootherError
        The log is not one this smoother takes (it says which path the log needs), or a setting
        is wrong.
    """
    from .io.mcap_log import read_log

    wall0 = time.perf_counter()
    cfg = config or SmootherConfig()
    if not isinstance(log, VoyageLog) and streaming.wants_stream(cfg):
        # fixed lag: a raw-IMU log is read window by window; the first span says which problem it is
        head = read_log(log, topics=list(INPUT_TOPICS), time_range_s=(-1e9, STREAM_PEEK_S))
        if _pick_problem(head, cfg) is _smooth_raw_imu:
            del head
            return streaming.smooth_raw_imu_stream(log, cfg, wall0)
        del head
    if cfg.checkpoint_dir is not None:
        raise SmootherError("smoother.checkpoint_dir (--checkpoint) applies to a streamed fixed-lag smooth of a "
                            "raw-IMU log given by its path")
    if not isinstance(log, VoyageLog):
        log = read_log(log, topics=list(INPUT_TOPICS))
    t_read = time.perf_counter() - wall0
    run = _pick_problem(log, cfg)
    return run(log, cfg, wall0, t_read)


def _pick_problem(log: VoyageLog, cfg: SmootherConfig):
    """The smoothing problem this log needs, as a function ``(log, cfg, wall0, read_s) ->
    Solution``, or an error that says which path the log needs
    (:func:`ins_fg.smoothing.dispatch.pick_problem`)."""
    from .smoothing.dispatch import pick_problem

    kind, ins_type = pick_problem(log, cfg.problem, cfg.ins_type)
    if kind == "raw_imu":
        raw_imu.check_ins_kind(log)  # a rotating IMU needs its table angles
        return _smooth_raw_imu
    if kind == "esg":
        def run_esg(log: VoyageLog, cfg: SmootherConfig, wall0: float, read_s: float) -> Solution:
            from .smoothing.esg import EsgOptions, smooth_esg

            opts = EsgOptions.from_dict(cfg.esg) if cfg.esg else None
            return smooth_esg(log, cfg, opts, wall0, read_s)

        return run_esg

    def run(log: VoyageLog, cfg: SmootherConfig, wall0: float, read_s: float) -> Solution:
        from .smoothing.ins_output import InsOutputOptions, smooth_ins_output

        over = dict(cfg.ins_output)
        if ins_type is not None:
            over["ins_type"] = ins_type
        return smooth_ins_output(log, cfg, InsOutputOptions.from_dict(over), wall0, read_s)

    return run


def _smooth_raw_imu(log: VoyageLog, cfg: SmootherConfig, wall0: float, read_s: float) -> Solution:
    """The raw-IMU problem, with the unset IMU noise taken from the log's scenario or the grade."""
    cfg, noise_src = fill_imu_defaults(cfg, log)
    return raw_imu.smooth_raw_imu(log, cfg, noise_src, wall0, read_s)
