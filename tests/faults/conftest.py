"""Fixtures of the fault suite: one short simulated voyage (and its smoothed solution), shared."""
from __future__ import annotations

from pathlib import Path

import pytest

#: the fault suite's voyage: 15 min at 10 Hz on the default route (sea state, nav-grade RLG IMU),
#: a fix every 2 min (sigma 10 m), log speed and heading
VOYAGE_ARGS = ["default", "--hours", "0.25", "--seed", "3", "--fix-interval", "2min", "--rate", "10", "-q"]

@pytest.fixture(scope="session")
def voyage_path(tmp_path_factory) -> Path:
    """The fault suite's voyage log (read it, never write it)."""
    from ins_fg.cli import main

    p = tmp_path_factory.mktemp("fault_voyage") / "voyage.mcap"
    assert main(["simulate", *VOYAGE_ARGS[:1], "-o", str(p), *VOYAGE_ARGS[1:]]) == 0
    return p


@pytest.fixture(scope="session")
def voyage_log(voyage_path):
    """The voyage log as read (treat as read-only: copy before changing an array)."""
    from ins_fg import read_log

    return read_log(voyage_path)


@pytest.fixture(scope="session")
def clean_solution(voyage_log):
    """Today's smoother on the clean voyage (60 s nodes)."""
    import ins_fg
    from ins_fg.smoother import SmootherConfig

    return ins_fg.smooth(voyage_log, SmootherConfig(node_interval_s=60.0))
