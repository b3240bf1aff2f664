"""Which smoothing problem a log needs: raw strapdown IMU increments, or the INS's own output.

:func:`pick_problem` decides from what the log holds (``/imu``, ``/ins/nav``), from the INS type a
simulated log states in its metadata, and from the user's ``problem`` and ``ins_type`` settings;
a contradiction is refused with a message that says which path the log needs.
"""
from __future__ import annotations

from typing import Any

from ..errors import InsFgError
from ..io.mcap_log import VoyageLog

PROBLEMS = ("auto", "raw_imu", "ins_output")
PLATFORM_TYPES = ("semi_analytic", "geometric", "analytic")


class ProblemChoiceError(InsFgError):
    """The log and the settings ask for different smoothing paths."""


def _has_imu(log: VoyageLog) -> bool:
    return log.imu_t_ns is not None and len(log.imu_t_ns) >= 2


def _has_nav(log: VoyageLog) -> bool:
    nav = log.nav.get("/ins/nav")
    return nav is not None and len(nav) >= 2


def pick_problem(log: VoyageLog, problem: str = "auto", ins_type: str | None = None) -> tuple[str, str | None]:
    """The smoothing path of a log: ``("raw_imu" | "ins_output" | "esg", ins_type)``.

    Parameters
    ----------
    log : VoyageLog (read with ``/imu`` when it may hold it).
    problem : {"auto", "raw_imu", "ins_output"}, the user's choice (``--problem``).
    ins_type : the user's INS type (``--ins``), or None.

    Raises
    ------
    ProblemChoiceError
        When the log cannot be smoothed on the path asked for, naming the path it needs.
    """
    from .ins_output import NAV_TYPES, log_ins_type

    if problem not in PROBLEMS:
        raise ProblemChoiceError(f"smoother.problem = {problem!r}: expected one of {', '.join(PROBLEMS)}")
    if ins_type is not None and ins_type not in NAV_TYPES + ("esg",):
        raise ProblemChoiceError(f"--ins {ins_type!r}: expected one of {', '.join(NAV_TYPES + ('esg',))}")
    stated = log_ins_type(log)
    has_imu, has_nav = _has_imu(log), _has_nav(log)
    where = str(log.path)
    if ins_type is not None and stated is not None and ins_type != stated:
        need = ("the raw-IMU path (no --ins)" if stated == "strapdown" and has_imu else
                f"--ins {stated}")
        raise ProblemChoiceError(f"{where}: --ins {ins_type}, but the log's scenario says its INS is {stated}"
                                 + (" and it holds raw strapdown /imu increments" if stated == "strapdown" and has_imu
                                    else "") + f": smooth it with {need}")
    kind = ins_type or stated
    if problem == "raw_imu":
        if kind is not None and kind != "strapdown":
            raise ProblemChoiceError(f"{where}: the log is a {kind} INS's: its /imu (if any) holds platform torquing "
                                     f"increments, not strapdown IMU increments. It needs the INS-output path "
                                     f"(--problem ins-output, the default for this log)")
        if not has_imu:
            raise ProblemChoiceError(f"{where}: no /imu increments for the raw-IMU path"
                                     + (": the log holds /ins/nav, so it needs the INS-output path "
                                        "(--problem ins-output)" if has_nav else ""))
        return "raw_imu", "strapdown"
    if kind == "esg":
        if problem == "ins_output":
            raise ProblemChoiceError(f"{where}: an ESG INS log is smoothed by its own drift-coefficient problem, not "
                                     f"the INS-output one: leave --problem at auto")
        return "esg", "esg"
    if problem == "ins_output":
        if not has_nav:
            raise ProblemChoiceError(f"{where}: no /ins/nav output for the INS-output path"
                                     + (": the log holds raw /imu increments, so it needs the raw-IMU path "
                                        "(--problem raw-imu)" if has_imu else ""))
        return "ins_output", kind
    # auto
    if kind in PLATFORM_TYPES:
        if not has_nav:
            raise ProblemChoiceError(f"{where}: a {kind} INS log needs its /ins/nav output to be smoothed, and it has "
                                     f"none")
        return "ins_output", kind
    if has_imu:
        return "raw_imu", "strapdown"
    if has_nav:
        if kind is None:
            raise ProblemChoiceError(f"{where}: the log holds INS output but does not say which INS type wrote it: "
                                     f"give --ins TYPE ({', '.join(NAV_TYPES)})")
        return "ins_output", kind
    raise ProblemChoiceError(f"{where}: nothing to smooth: the log holds neither raw /imu increments nor /ins/nav output")


def problem_of_config(cfg: Any) -> tuple[str, str | None]:
    """``(problem, ins_type)`` from a SmootherConfig (fields ``problem`` and ``ins_type``, if present)."""
    return getattr(cfg, "problem", "auto"), getattr(cfg, "ins_type", None)


__all__ = ["pick_problem", "problem_of_config", "ProblemChoiceError", "PROBLEMS"]
