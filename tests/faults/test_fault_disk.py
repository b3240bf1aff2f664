"""A full disk while writing: simulate, smooth's to_mcap, export and import-nmea.

The atomic writer's file object is replaced by one that raises ENOSPC once a byte budget is spent
(or fsync raises it). The output must not exist half-written, a file already there must survive
byte for byte, no temporary file may be left, and the CLI says so in one line (exit 2).
"""
from __future__ import annotations

import errno
import os

import pytest

import ins_fg.io.atomic as atomic
from helpers import stationary
from ins_fg.cli import main
from ins_fg.io.export import export
from ins_fg.io.nmea_import import import_nmea
from ins_fg.simulate import simulate

from faultlib import leftovers, nmea_lines, sha256

OLD = b"an older file that must survive\n"


class _FullFile:
    """A file that takes ``budget`` bytes (or characters), then raises ENOSPC."""

    def __init__(self, f, budget: int) -> None:
        self._f, self._left = f, budget

    def write(self, b):
        if len(b) > self._left:
            self._f.write(b[:self._left])
            self._left = 0
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        self._left -= len(b)
        return self._f.write(b)

    def __getattr__(self, name):
        return getattr(self._f, name)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return self._f.__exit__(*exc)


@pytest.fixture
def disk(monkeypatch):
    """``disk(budget)``: the next atomic writes fail after ``budget`` bytes; ``disk("fsync")``:
    every write goes through, and fsync fails."""
    real = os.fdopen

    def full(budget):
        if budget == "fsync":
            def no_sync(fd):
                raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
            monkeypatch.setattr(atomic.os, "fsync", no_sync)
        else:
            monkeypatch.setattr(atomic, "_fdopen", lambda fd, mode: _FullFile(real(fd, mode), budget))

    yield full
    monkeypatch.undo()


def _fails_cleanly(out, call, pre_existing: bool) -> None:
    if pre_existing:
        out.write_bytes(OLD)
    elif out.exists():
        out.unlink()
    with pytest.raises(OSError) as e:
        call()
    assert e.value.errno == errno.ENOSPC and e.value.filename == str(out)
    assert (out.read_bytes() == OLD) if pre_existing else not out.exists()
    assert leftovers(out.parent) == []


BUDGETS = [0, 40, "half", "footer", "fsync"]
"""Where the disk fills: at the first byte, in the header, half-way, in the last 20 bytes (the
footer), or at fsync once every byte is written."""


def _budget(b, good_size: int):
    return {"half": good_size // 2, "footer": good_size - 20}.get(b, b)


@pytest.fixture(scope="module")
def small_scenario():
    return stationary(0.05, 10.0)


@pytest.mark.parametrize("budget", BUDGETS)
@pytest.mark.parametrize("pre_existing", [False, True])
def test_simulate(small_scenario, tmp_path, disk, budget, pre_existing):
    good = tmp_path / "good.mcap"
    simulate(small_scenario, good)
    out = tmp_path / "v.mcap"
    disk(_budget(budget, good.stat().st_size))
    _fails_cleanly(out, lambda: simulate(small_scenario, out), pre_existing)


@pytest.mark.parametrize("budget", [40, "fsync"])
def test_the_cli_says_it_in_one_line(tmp_path, disk, capsys, budget):
    out = tmp_path / "v.mcap"
    out.write_bytes(OLD)
    disk(budget)
    assert main(["simulate", "stationary_45n", "-o", str(out), "--hours", "0.02", "--rate", "10", "-q"]) == 2
    err = capsys.readouterr().err
    assert err == f"ins-fg simulate: error: {out}: No space left on device\n"
    assert out.read_bytes() == OLD and leftovers(tmp_path) == []


@pytest.mark.parametrize("budget", BUDGETS)
def test_smooth_to_mcap(clean_solution, tmp_path, disk, budget):
    good = tmp_path / "good.mcap"
    clean_solution.to_mcap(good)
    out = tmp_path / "solution.mcap"
    disk(_budget(budget, good.stat().st_size))
    _fails_cleanly(out, lambda: clean_solution.to_mcap(out), True)
    _fails_cleanly(out, lambda: clean_solution.to_mcap(out), False)


@pytest.mark.parametrize("fmt", ["csv", "geojson", "gpx"])
@pytest.mark.parametrize("budget", [0, "half", "footer", "fsync"])
def test_export(voyage_path, tmp_path, disk, fmt, budget):
    before = sha256(voyage_path)
    good = tmp_path / f"good.{fmt}"
    export([voyage_path], good)
    out = tmp_path / f"track.{fmt}"
    disk(_budget(budget, len(good.read_text())))
    _fails_cleanly(out, lambda: export([voyage_path], out), True)
    assert sha256(voyage_path) == before


@pytest.mark.parametrize("budget", BUDGETS)
def test_import_nmea(tmp_path, disk, budget):
    src = tmp_path / "bridge_gps.txt"
    src.write_text("\n".join(nmea_lines(120)) + "\n")
    before = sha256(src)
    good = tmp_path / "good.mcap"
    import_nmea([src], good)
    out = tmp_path / "voyage.mcap"
    disk(_budget(budget, good.stat().st_size))
    _fails_cleanly(out, lambda: import_nmea([src], out), True)
    assert sha256(src) == before
