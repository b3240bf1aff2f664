"""IndexedLog (the streamed fixed lag's reader): the summary parsed once, each span equal to
``read_log(path, topics, time_range_s=...)`` of that span; a log without a summary is read by
``read_log`` itself."""
from __future__ import annotations

import numpy as np
import pytest
from helpers import assert_same_log, scenario

from ins_fg.errors import LogError
from ins_fg.io import indexed_log
from ins_fg.io.indexed_log import IndexedLog
from ins_fg.io.mcap_log import log_end_ns, log_start_ns, read_log
from ins_fg.simulate import simulate
from ins_fg.smoothing.streaming import STREAM_TOPICS

TOPICS = list(STREAM_TOPICS)


@pytest.fixture(scope="module")
def voyage(tmp_path_factory):
    path = tmp_path_factory.mktemp("ix") / "v1h.mcap"
    sc = scenario(voyage={"duration_h": 1.0, "route": [[45.0, -30.0], [45.2, -27.0]], "speed_kn": 12.0},
                  ins={"rate_hz": 10.0}, fixes={"interval_h": 0.25, "sigma_m": 10.0}, log={"enabled": True},
                  heading={"enabled": True})
    simulate(sc, path)
    return path


def _same(a, b):
    assert_same_log(a, b)
    assert a.start_ns == b.start_ns and a.start_source == b.start_source and a.metadata == b.metadata
    assert a.warnings == b.warnings
    assert sorted(a.log_time_ns) == sorted(b.log_time_ns)
    for k in a.log_time_ns:
        np.testing.assert_array_equal(a.log_time_ns[k], b.log_time_ns[k], err_msg=k)


@pytest.mark.parametrize("rng", [(-1e9, 1200.0), (899.0, 2101.0), (1800.0, 1800.0), (3000.0, 9000.0),
                                 (5000.0, 6000.0), (123.456, 2345.678)])
def test_a_span_equals_read_log_of_it(voyage, rng):
    ix = IndexedLog(voyage)
    assert ix.indexed
    _same(ix.read(TOPICS, rng), read_log(voyage, topics=TOPICS, time_range_s=rng))


def test_the_first_window_with_the_ins_output(voyage):
    ix = IndexedLog(voyage)
    topics = TOPICS + ["/ins/nav"]
    a, b = ix.read(topics, (-1e9, 1800.0)), read_log(voyage, topics=topics, time_range_s=(-1e9, 1800.0))
    _same(a, b)
    assert len(a.nav["/ins/nav"]) and a.imu_t_ns[-1] <= 1800e9


def test_start_and_end_are_those_of_the_log(voyage):
    ix = IndexedLog(voyage)
    assert ix.start_ns == log_start_ns(voyage) and ix.end_ns == log_end_ns(voyage)


def test_the_summary_is_parsed_once(voyage, monkeypatch):
    from mcap.reader import SeekingReader

    calls = []
    orig = SeekingReader.get_summary
    monkeypatch.setattr(SeekingReader, "get_summary", lambda self: calls.append(1) or orig(self))
    ix = IndexedLog(voyage)
    n = len(calls)
    for lo in range(0, 3600, 600):
        ix.read(TOPICS, (lo, lo + 900.0))
    assert n >= 1 and len(calls) == n  # parsed on opening (mcap caches it), never on a read


def test_a_log_without_its_summary_is_read_front_to_back(voyage, tmp_path, monkeypatch):
    cut = tmp_path / "cut.mcap"
    data = voyage.read_bytes()
    cut.write_bytes(data[: int(len(data) * 0.8)])
    ix = IndexedLog(cut)
    assert not ix.indexed and ix.end_ns is None
    seen = []
    monkeypatch.setattr(indexed_log, "read_log", lambda *a, **k: seen.append(k) or read_log(*a, **k))
    a = ix.read(TOPICS, (600.0, 1500.0))
    assert seen and seen[0]["time_range_s"] == (600.0, 1500.0)
    _same(a, read_log(cut, topics=TOPICS, time_range_s=(600.0, 1500.0)))
    assert any("truncated" in w or "front to back" in w for w in a.warnings)


def test_not_a_log_is_refused(tmp_path):
    bad = tmp_path / "x.mcap"
    bad.write_bytes(b"not an mcap file at all")
    with pytest.raises(LogError, match="not an MCAP file"):
        IndexedLog(bad)
    with pytest.raises(LogError, match="no such file"):
        IndexedLog(tmp_path / "missing.mcap")
