"""Ctrl-C and SIGTERM part-way through ``ins-fg simulate``: a clean exit (130 or 143, one line on
stderr, no traceback), no partial output and no temporary file; an older output survives."""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from faultlib import leftovers

ROOT = Path(__file__).resolve().parents[2]
OLD = b"yesterday's voyage\n"


def _start(out: Path) -> subprocess.Popen:
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}
    # a day at 50 Hz: a minute or so of work, of which the test lets a second or two go by
    return subprocess.Popen([sys.executable, "-m", "ins_fg", "simulate", "default", "-o", str(out), "--hours", "24",
                             "--rate", "50", "-q"], cwd=out.parent, env=env, stdin=subprocess.DEVNULL,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)


def _wait_for_writing(proc: subprocess.Popen, d: Path, timeout_s: float = 60.0) -> None:
    """Until the temporary output holds data (the simulation is under way)."""
    t_end = time.monotonic() + timeout_s
    while time.monotonic() < t_end:
        parts = [p for p in d.iterdir() if p.name.endswith(".part")]
        if parts and parts[0].stat().st_size > 20_000:
            return
        if proc.poll() is not None:
            pytest.fail(f"simulate ended before it was interrupted: {proc.communicate()}")
        time.sleep(0.05)
    proc.kill()
    pytest.fail("simulate wrote nothing within a minute")


def _wait_for_handler(proc: subprocess.Popen, timeout_s: float = 60.0) -> None:
    """Until the process catches SIGTERM (the CLI's handler is in place; Linux /proc)."""
    t_end = time.monotonic() + timeout_s
    while time.monotonic() < t_end:
        try:
            status = Path(f"/proc/{proc.pid}/status").read_text()
        except FileNotFoundError:
            break
        caught = int(next(ln.split()[1] for ln in status.splitlines() if ln.startswith("SigCgt:")), 16)
        if caught >> (signal.SIGTERM - 1) & 1:
            return
        time.sleep(0.02)
    pytest.fail(f"the CLI never installed its SIGTERM handler: {proc.poll()}")


@pytest.mark.parametrize("sig,pre_existing", [(signal.SIGINT, False), (signal.SIGTERM, True)],
                         ids=["SIGINT-new", "SIGTERM-over_old"])
def test_an_interrupted_simulation_leaves_nothing_behind(tmp_path, sig, pre_existing):
    out = tmp_path / "voyage.mcap"
    if pre_existing:
        out.write_bytes(OLD)
    proc = _start(out)
    try:
        _wait_for_writing(proc, tmp_path)
        proc.send_signal(sig)
        stdout, stderr = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    err = stderr.decode()
    assert proc.returncode == 128 + sig, (proc.returncode, err)
    assert err == f"ins-fg simulate: interrupted by {sig.name}; the output being written was discarded\n"
    assert stdout == b""
    assert leftovers(tmp_path) == []
    assert (out.read_bytes() == OLD) if pre_existing else not out.exists()


def test_a_second_signal_does_not_cut_the_clean_up_short(tmp_path):
    out = tmp_path / "voyage.mcap"
    proc = _start(out)
    try:
        _wait_for_writing(proc, tmp_path)
        proc.send_signal(signal.SIGTERM)
        time.sleep(0.02)
        proc.send_signal(signal.SIGINT)
        _, stderr = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    # whichever Python saw first (both may be pending when it next runs a handler) ends it; the
    # other is ignored
    name = {130: "SIGINT", 143: "SIGTERM"}[proc.returncode]
    assert stderr.decode() == f"ins-fg simulate: interrupted by {name}; the output being written was discarded\n"
    assert leftovers(tmp_path) == [] and not out.exists()


def test_an_interrupted_smooth_leaves_the_old_solution_alone(tmp_path):
    """SIGTERM while the smoother works (its output is written only at the end)."""
    from ins_fg.cli import main

    log = tmp_path / "voyage.mcap"
    assert main(["simulate", "default", "-o", str(log), "--hours", "2", "--rate", "10", "--seed", "4", "-q"]) == 0
    out = tmp_path / "solution.mcap"
    out.write_bytes(OLD)
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}
    proc = subprocess.Popen([sys.executable, "-m", "ins_fg", "smooth", str(log), "-o", str(out)], cwd=tmp_path, env=env,
                            stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        _wait_for_handler(proc)
        time.sleep(0.5)  # into the imports and the first stages: a 2 h log takes several seconds more
        assert proc.poll() is None, f"smooth finished before it could be interrupted: {proc.communicate()}"
        proc.send_signal(signal.SIGTERM)
        stdout, stderr = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 143, stderr.decode()
    assert stderr.decode() == "ins-fg smooth: interrupted by SIGTERM; the output being written was discarded\n"
    assert out.read_bytes() == OLD and leftovers(tmp_path) == []
