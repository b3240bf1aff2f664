"""The in-memory voyage log (``simulate(..., in_memory=...)``, ``MemoryLog``) is what ``read_log``
gives for the written file: the same arrays, records, metadata, time base and log times."""
from __future__ import annotations

import numpy as np
import pytest

from ins_fg import read_log, smooth
from ins_fg.errors import LogError
from ins_fg.io.mcap_log import MemoryLog
from ins_fg.scenario import from_dict, load, with_overrides
from ins_fg.simulate import simulate
from ins_fg.smoother import INPUT_TOPICS, SmootherConfig

from helpers import assert_same_log

CASES = {
    "semi_analytic, resets, depth gauge": {"ins.type": "semi_analytic", "reset.at_fixes": True,
                                           "height.source": "depth_gauge"},
    "strapdown, single-axis rotation": {"ins.type": "strapdown", "ins.rotation": "single_axis"},
    "esg": {"ins.type": "esg"},
}


def case_scenario(over: dict):
    d = load("default").to_dict()
    if over.get("ins.type") == "esg":
        d["gyro"] = {"preset": "esg_typical"}
        d["ins"]["type"] = "esg"
    sc = from_dict(d, name="default")
    return with_overrides(sc, **{"voyage.duration_h": 0.3, "ins.rate_hz": 10.0, "fixes.interval_h": 0.05, **over})


@pytest.mark.parametrize("case", list(CASES))
def test_in_memory_log_equals_read_log(tmp_path, case):
    sc = case_scenario(CASES[case])
    p = tmp_path / "v.mcap"
    res = simulate(sc, p, in_memory=True)
    assert_same_log(read_log(p), res.log)
    # what the smoother reads, and the truth a study scores against
    topics = [*INPUT_TOPICS, "/truth/nav"]
    only = simulate(sc, in_memory=topics).log
    assert_same_log(read_log(p, topics=topics), only)
    assert "/truth/fix" not in only.json_topics and "/ins/state" not in only.json_topics


def test_smoother_gives_the_same_solution_from_memory(tmp_path):
    """The smoother's answer does not depend on whether it read the file or got the log in memory."""
    sc = with_overrides(load("default"), **{"voyage.duration_h": 1.0, "ins.rate_hz": 1.0, "ins.nav_rate_hz": 0.1,
                                            "ins.type": "semi_analytic", "fixes.interval_h": 0.25})
    p = tmp_path / "v.mcap"
    res = simulate(sc, p, in_memory=[*INPUT_TOPICS, "/truth/nav"])
    cfg = SmootherConfig(node_interval_s=60.0)
    a, b = smooth(str(p), cfg), smooth(res.log, cfg)
    np.testing.assert_array_equal(a.t_s, b.t_s)
    np.testing.assert_array_equal(a.r_e_m, b.r_e_m)
    np.testing.assert_array_equal(a.pos_sigma_ned_m, b.pos_sigma_ned_m)


def test_memory_log_before_close_and_after_abort():
    m = MemoryLog(10**18, topics=["/ins/nav"])
    m.write_nav("/ins/nav", np.array([0, 10**9]), np.zeros(2), np.zeros(2), np.zeros(2), np.zeros((2, 3)),
                np.zeros((2, 3)))
    m.write_json("/log", "ins_fg.LogSpeed", np.array([0]), [{"t_s": 0.0}])  # not kept
    with pytest.raises(LogError, match="not closed"):
        m.voyage_log()
    m.close()
    log = m.voyage_log()
    assert list(log.nav) == ["/ins/nav"] and log.json_topics == {} and log.start_source == "ins_fg.start"
    m.abort(RuntimeError("x"))
    with pytest.raises(LogError, match="not closed"):
        m.voyage_log()
