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
from .log_checks import check_log
from .smoothing import raw_imu, streaming
from .smoothing.config import SmootherConfig, SmootherError
from .smoothing.raw_imu import (ARW_FLOOR_DEG_RTH, VRW_FLOOR_UG_RTHZ, fill_imu_defaults, forward_filter, prepare,
                                start_state)
from .smoothing.solution import Solution, ensure_status

__all__ = ["ARW_FLOOR_DEG_RTH", "INPUT_TOPICS", "VRW_FLOOR_UG_RTHZ", "Solution", "SmootherConfig", "SmootherError",
           "add_log_checks", "ensure_status", "fill_imu_defaults", "forward_filter", "prepare", "smooth",
           "start_state"]

STREAM_PEEK_S = 600.0
"""A fixed-lag smooth of a log path reads its first this many seconds to pick the problem."""
INPUT_TOPICS = ("/imu", "/imu/table", "/ins/nav", "/fix", "/log", "/heading", "/depth", "/ins/reset", "/ins/esg")
"""What the smoother reads from a voyage log (the truth is not decoded)."""


def smooth(log: VoyageLog | str, config: SmootherConfig | None = None, progress=None) -> Solution:
    """Smooth a voyage log: raw strapdown IMU increments, or the INS's own output.

    The log is checked first (:func:`ins_fg.log_checks.check_log`, docs/faults.md): NaN or Inf
    ``/imu`` samples, a frozen or saturated IMU and duplicate samples are dropped (gaps the
    smoother bridges); fixes with a zero sigma, out of range, in a burst of disagreeing fixes
    with one timestamp, or out of reach of their neighbours at any ship's speed are rejected.
    Every such rejection is in the summary (``rejected``, ``measurements``, ``log_checks``,
    ``warnings``); ``/imu`` time going backwards is a :class:`~ins_fg.errors.LogError`. The
    INS-output and ESG paths check ``/fix`` only (their ``/imu``, if any, is not used).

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
    progress : callable, optional
        ``progress(stage, done, total)``, called as the smooth goes: ``stage`` a short text
        ("read", "check", "preintegrate", "solve", "fixed-lag window", ..., and "done" at the end,
        after an error too), ``done`` and ``total`` counts (the
        fixed-lag windows; ``total`` an estimate) or None. The CLI draws it on a TTY.

    Returns
    -------
    Solution
        Node states with marginal sigmas, the estimated IMU errors, and ``summary``: node count,
        iterations, final cost, runtime and peak memory, the time split, ``measurements``
        (``{TOPIC: {"used", "rejected"}}``), ``rejected`` (``[{"topic", "t_s", "reason"}]``),
        ``parameters`` (``{NAME: {"estimate", "sigma", "prior_sigma", "truth"}}``), warnings,
        ``log_checks`` (the counts of :func:`~ins_fg.log_checks.check_log`), and always
        ``converged`` (bool) and ``fit`` (with ``ok`` and ``status``, "good" or "poor").

    Raises
    ------
    SmootherError
        The log is not one this smoother takes (it says which path the log needs), or a setting
        is wrong.
    LogError
        The log is damaged beyond repair (``/imu`` time going backwards, two different samples
        with one time, no usable sample), named by topic, time and sample index.
    """
    from .io.mcap_log import read_log
    from . import progress as prog

    wall0 = time.perf_counter()
    cfg = config or SmootherConfig()
    with prog.reporting(progress):
        prog.report("read")
        if not isinstance(log, VoyageLog) and streaming.wants_stream(cfg):
            # fixed lag: a raw-IMU log is read window by window (each window checked by
            # check_log); its first span says which problem it is
            head = read_log(log, topics=list(INPUT_TOPICS), time_range_s=(-1e9, STREAM_PEEK_S))
            kind = _pick_problem(head, cfg)[1]
            if kind == "raw_imu":
                del head
                sol = streaming.smooth_raw_imu_stream(log, cfg, wall0, add_checks=add_log_checks)
                ensure_status(sol.summary)
                return sol
            if kind == "ins_output":  # the INS's output, read window by window too
                from .smoothing.ins_output_stream import smooth_ins_output_stream, stream_options

                opts = stream_options(head, cfg)
                del head
                sol = smooth_ins_output_stream(log, cfg, opts, wall0, add_checks=add_log_checks)
                ensure_status(sol.summary)
                return sol
            del head
        if cfg.checkpoint_dir is not None:
            raise SmootherError("smoother.checkpoint_dir (--checkpoint) applies to a streamed fixed-lag smooth of a "
                                "raw-IMU or INS-output log given by its path")
        owned = not isinstance(log, VoyageLog)  # read here: the caller never sees it
        if owned:
            # the /imu increments at the log's own precision (int32 counts): half the memory of float64
            log = read_log(log, topics=list(INPUT_TOPICS), compact_imu=True)
        t_read = time.perf_counter() - wall0
        run, kind = _pick_problem(log, cfg)
        prog.report("check")
        log, checks = check_log(log, imu=kind == "raw_imu")
        if kind != "raw_imu":  # the raw-IMU problem reports its own stages
            prog.report("solve")
        sol = run(log, cfg, wall0, t_read, owned) if kind == "raw_imu" else run(log, cfg, wall0, t_read)
        add_log_checks(sol.summary, checks)
        ensure_status(sol.summary)
    return sol


def add_log_checks(summary: dict, checks: dict) -> None:
    """Put what :func:`~ins_fg.log_checks.check_log` rejected into a solution's summary (in place).

    Each rejected fix and each run of dropped ``/imu`` samples becomes an entry of
    ``summary["rejected"]`` (``topic``, ``t_s``, ``reason``, ``index`` in the log's arrays,
    ``check: "log"``; an ``/imu`` run also ``n`` and ``t_end_s``), and is counted in
    ``summary["measurements"][TOPIC]["rejected"]``; ``summary["log_checks"]`` holds the counts;
    the check's warning lines are in ``summary["warnings"]`` (once)."""
    rej = summary.setdefault("rejected", [])
    meas = summary.setdefault("measurements", {})
    n_of = {"/fix": 0, "/imu": 0}
    for e in checks["events"]:
        if e["reason"] == "clock step":
            continue
        r = {"topic": e["topic"], "t_s": e["t_s"], "reason": e["reason"], "index": e["index"], "check": "log"}
        if e["topic"] == "/imu":
            r.update(n=e["n"], t_end_s=e["t_end_s"])
        rej.append(r)
        n_of[e["topic"]] += e.get("n", 1)
    for topic, n in n_of.items():
        if n:
            m = meas.setdefault(topic, {"used": 0, "rejected": 0})
            m["rejected"] = m.get("rejected", 0) + n
    rej.sort(key=lambda r: (r["t_s"] if r.get("t_s") is not None else float("inf"), r["topic"]))
    summary["log_checks"] = dict(checks["counts"])
    warn = summary.setdefault("warnings", [])
    have = set(warn)
    warn.extend(w for w in checks["warnings"] if w not in have)


def _pick_problem(log: VoyageLog, cfg: SmootherConfig):
    """The smoothing problem this log needs, as a function ``(log, cfg, wall0, read_s) ->
    Solution`` and its kind ("raw_imu", "ins_output", "esg"), or an error that says which path the log needs
    (:func:`ins_fg.smoothing.dispatch.pick_problem`)."""
    from .smoothing.dispatch import pick_problem

    kind, ins_type = pick_problem(log, cfg.problem, cfg.ins_type)
    if kind == "raw_imu":
        raw_imu.check_ins_kind(log)  # a rotating IMU needs its table angles
        return _smooth_raw_imu, kind
    if kind == "esg":
        def run_esg(log: VoyageLog, cfg: SmootherConfig, wall0: float, read_s: float) -> Solution:
            from .smoothing.esg import EsgOptions, smooth_esg

            opts = EsgOptions.from_dict(cfg.esg) if cfg.esg else None
            return smooth_esg(log, cfg, opts, wall0, read_s)

        return run_esg, kind

    def run(log: VoyageLog, cfg: SmootherConfig, wall0: float, read_s: float) -> Solution:
        from .smoothing.ins_output import InsOutputOptions, smooth_ins_output
        from .smoothing.ins_output_stream import smooth_ins_output_stream

        over = dict(cfg.ins_output)
        if ins_type is not None:
            over["ins_type"] = ins_type
        if cfg.method == "fixed-lag":  # a log in memory (or streaming = false): its windows are sliced
            return smooth_ins_output_stream(log, cfg, InsOutputOptions.from_dict(over), wall0)
        return smooth_ins_output(log, cfg, InsOutputOptions.from_dict(over), wall0, read_s)

    return run, kind


def _smooth_raw_imu(log: VoyageLog, cfg: SmootherConfig, wall0: float, read_s: float, owned: bool = False) -> Solution:
    """The raw-IMU problem, with the unset IMU noise taken from the log's scenario or the grade.
    ``owned``: the log was read by this run (its raw record is dropped once no longer needed)."""
    cfg, noise_src = fill_imu_defaults(cfg, log)
    return raw_imu.smooth_raw_imu(log, cfg, noise_src, wall0, read_s, release_imu=owned)
