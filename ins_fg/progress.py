"""Progress of a long smooth: the stage it is in and, for the fixed-lag smoother, the windows done.

:func:`ins_fg.smoother.smooth` installs the caller's callback for the length of one run
(:func:`reporting`); the stages call :func:`report`, which does nothing when no callback is
installed. A context variable carries it, so the problems and the solver take no extra argument
(this module imports nothing of the project: any layer may report).
:class:`TtyProgress` is the CLI's callback: one line on stderr, rewritten with a carriage return.
"""
from __future__ import annotations

import contextlib
import contextvars
import sys
import time
from typing import Callable, Iterator, TextIO

ProgressFn = Callable[[str, "int | None", "int | None"], None]

_CURRENT: contextvars.ContextVar[ProgressFn | None] = contextvars.ContextVar("ins_fg_progress", default=None)


def resident_mb() -> float | None:
    """The process's resident set now (``VmRSS``), MiB; None where ``/proc`` is not (not Linux).
    The streamed fixed-lag smoothers report it after every window (their memory curve)."""
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1]) / 1024.0
    except OSError:
        return None
    return None


@contextlib.contextmanager
def reporting(fn: ProgressFn | None) -> Iterator[None]:
    """Send :func:`report` calls to ``fn`` (``fn(stage, done, total)``) inside the ``with`` block;
    on leaving it (an error too), ``fn("done", None, None)``."""
    token = _CURRENT.set(fn)
    try:
        yield
    finally:
        _CURRENT.reset(token)
        if fn is not None:
            fn("done", None, None)


def report(stage: str, done: int | None = None, total: int | None = None) -> None:
    """Tell the installed callback (if any) the stage and, optionally, ``done`` of ``total``."""
    fn = _CURRENT.get()
    if fn is not None:
        fn(stage, done, total)


class TtyProgress:
    """A progress line on a terminal: ``ins-fg smooth: STAGE [DONE/TOTAL] ELAPSED s``, rewritten
    in place with ``\\r`` (and cleared at "done"). Redraws of the same stage are kept to a few a
    second."""

    def __init__(self, stream: TextIO | None = None, prefix: str = "ins-fg smooth") -> None:
        self.stream = stream if stream is not None else sys.stderr
        self.prefix = prefix
        self.t0 = time.perf_counter()
        self._last = (None, -1.0)
        self._width = 0

    def __call__(self, stage: str, done: int | None = None, total: int | None = None) -> None:
        now = time.perf_counter()
        if stage == "done":
            self.stream.write("\r" + " " * self._width + "\r")
            self.stream.flush()
            return
        if stage == self._last[0] and now - self._last[1] < 0.2 and not (done is not None and done == total):
            return
        self._last = (stage, now)
        count = "" if done is None else f" {done}/{total}" if total is not None else f" {done}"
        line = f"{self.prefix}: {stage}{count}  {now - self.t0:.0f} s"
        pad = max(self._width - len(line), 0)
        self._width = max(self._width, len(line))
        self.stream.write("\r" + line + " " * pad)
        self.stream.flush()


__all__ = ["ProgressFn", "TtyProgress", "report", "reporting"]
