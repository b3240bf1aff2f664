"""The log reader (issue 13, deliverable 1): only the topics asked for, by the chunk index; /imu in
chunks of its own, never decompressed for the other topics; the streaming fallback; bad chunks."""
from __future__ import annotations

import numpy as np
import pytest
from helpers import scenario
from mcap.reader import make_reader
from mcap.stream_reader import StreamReader

import ins_fg.io.mcap_log as ml
from ins_fg.io.mcap_log import read_log
from ins_fg.simulate import simulate


@pytest.fixture(scope="module")
def log_path(tmp_path_factory):
    """20 min at 20 Hz with fixes every 5 min, EM log and gyrocompass: several chunks of each kind."""
    path = tmp_path_factory.mktemp("reader") / "v.mcap"
    simulate(scenario(voyage={"duration_h": 1 / 3, "route": [[45.0, -30.0], [45.1, -29.9]], "speed_kn": 12.0},
                      ins={"rate_hz": 20.0}, fixes={"interval_h": 5 / 60, "sigma_m": 5.0}, log={"enabled": True},
                      heading={"enabled": True}), path)
    return path


def _chunks(path):
    with open(path, "rb") as f:
        s = make_reader(f).get_summary()
    topic = {cid: ch.topic for cid, ch in s.channels.items()}
    return [(c, {topic[i] for i in c.message_index_offsets}) for c in s.chunk_indexes]


@pytest.fixture
def decompressed(monkeypatch):
    """Byte offsets of the chunks the reader decompresses."""
    seen = []
    orig = ml._Collector.chunk

    def spy(self, body, where, index=None):
        seen.append(int(where.split("at byte ")[1].split()[0]))
        return orig(self, body, where, index)

    monkeypatch.setattr(ml._Collector, "chunk", spy)
    return seen


def _same(a, b):
    assert a.start_ns == b.start_ns and a.metadata == b.metadata and set(a.nav) == set(b.nav)
    for t in a.nav:
        for k in ("t_s", "lat_deg", "lon_deg", "height_m", "vel_ned_mps", "rpy_deg"):
            assert np.array_equal(getattr(a.nav[t], k), getattr(b.nav[t], k)), (t, k)
    assert a.json_topics == b.json_topics
    for k in a.fixes:
        assert np.array_equal(a.fixes[k], b.fixes[k])
    for k in ("imu_t_ns", "imu_dtheta_rad", "imu_dv_mps"):
        assert np.array_equal(getattr(a, k), getattr(b, k)), k


def test_the_writer_keeps_imu_in_chunks_of_its_own(log_path):
    kinds = [topics for _, topics in _chunks(log_path)]
    assert sum(t == {"/imu"} for t in kinds) >= 10
    assert all(t == {"/imu"} or "/imu" not in t for t in kinds)


def test_other_topics_are_read_without_decompressing_imu(log_path, decompressed):
    imu_at = {c.chunk_start_offset for c, t in _chunks(log_path) if t == {"/imu"}}
    log = read_log(log_path, topics=["/truth/nav", "/ins/nav"], with_imu=False)
    assert decompressed and not imu_at & set(decompressed)
    assert set(log.nav) == {"/truth/nav", "/ins/nav"} and log.imu_t_ns is None and log.json_topics == {}
    decompressed.clear()
    imu = read_log(log_path, topics=["/imu"])
    assert set(decompressed) == imu_at and imu.nav == {} and len(imu.imu_t_ns) == 20 * 60 * 20


def test_the_indexed_and_the_streaming_reader_agree(log_path, monkeypatch):
    a = read_log(log_path)
    assert a.warnings == [] and len(a.imu_t_ns) == 24000 and np.all(np.diff(a.imu_t_ns) == 50_000_000)
    monkeypatch.setattr(ml, "_read_indexed", lambda f, size, col, index=None: False)
    b = read_log(log_path)
    assert b.warnings == []
    _same(a, b)


def test_the_streaming_reader_skips_imu_chunks_by_their_message_indexes(log_path, tmp_path, decompressed):
    data = log_path.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) * 3 // 4])
    imu_at = sorted(c.chunk_start_offset for c, t in _chunks(log_path) if t == {"/imu"})
    log = read_log(cut, with_imu=False)
    # the first /imu chunk holds the /imu channel's record, so it is opened; none after it
    assert decompressed and set(imu_at) & set(decompressed) == {imu_at[0]}
    assert len(log.warnings) == 1 and "truncated or corrupt after message" in log.warnings[0]
    # the cut took ins_fg.run with it, but not the start record the writer puts first
    full = read_log(log_path, with_imu=False)
    assert log.start_source == "ins_fg.start" and full.start_source == "ins_fg.run" and log.start_ns == full.start_ns
    n = len(log.nav["/truth/nav"])
    assert 0 < n < len(full.nav["/truth/nav"]) and np.array_equal(log.nav["/truth/nav"].t_s, full.nav["/truth/nav"].t_s[:n])


@pytest.mark.parametrize("indexed", [True, False])
def test_a_chunk_with_a_bad_crc_is_skipped_with_a_warning_that_names_it(log_path, tmp_path, monkeypatch, indexed):
    nav = [c for c, t in _chunks(log_path) if "/truth/nav" in t]
    c = nav[len(nav) // 2]  # one in the middle, which defines no channel
    data = bytearray(log_path.read_bytes())
    crc_at = c.chunk_start_offset + 9 + 24  # after opcode, length, start and end time, uncompressed size
    data[crc_at] ^= 0xFF
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(data))
    if not indexed:
        monkeypatch.setattr(ml, "_read_indexed", lambda f, size, col, index=None: False)
    log = read_log(bad, with_imu=False)
    assert len(log.warnings) == 1
    w = log.warnings[0]
    assert f"chunk at byte {c.chunk_start_offset}" in w and "CRC" in w and "its messages are skipped" in w
    # exactly the /truth/nav messages of that chunk are missing (its message index lists them)
    with open(log_path, "rb") as f:
        summ = make_reader(f).get_summary()
        cid = next(i for i, ch in summ.channels.items() if ch.topic == "/truth/nav")
        f.seek(c.message_index_offsets[cid])
        idx = next(StreamReader(f, skip_magic=True).records)
    full = read_log(log_path, with_imu=False)
    lost = np.isin(full.log_time_ns["/truth/nav"], [lt for lt, _ in idx.records])
    assert lost.sum() == len(idx.records) > 0
    assert np.array_equal(log.nav["/truth/nav"].t_s, full.nav["/truth/nav"].t_s[~lost])


def test_a_corrupt_chunk_that_defined_a_channel_costs_that_channel_with_a_warning(log_path, tmp_path, monkeypatch):
    """Streaming, the first chunk (which holds the channel records) fails its CRC: the messages
    of the channels it defined cannot be attributed to a topic, so they are skipped, and said so."""
    c = _chunks(log_path)[0][0]
    data = bytearray(log_path.read_bytes())
    data[c.chunk_start_offset + 9 + 24] ^= 0xFF
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(data))
    monkeypatch.setattr(ml, "_read_indexed", lambda f, size, col, index=None: False)
    log = read_log(bad, with_imu=False)
    assert "CRC" in log.warnings[0] and len(log.warnings) >= 2
    assert all("its Channel record was in a corrupt chunk (at byte" in w for w in log.warnings[1:])
    # the indexed reader takes the channels from the summary and loses only that chunk
    monkeypatch.undo()
    assert len(read_log(bad, with_imu=False).warnings) == 1


def test_imu_blocks_of_any_layout_decode_the_same(tmp_path):
    """Blocks of uneven size (the last one short) take the block-by-block path; the result is the
    same as for equal blocks, which take the strided one."""
    from ins_fg.io.mcap_log import LogWriter

    rng = np.random.default_rng(3)
    t = np.arange(1, 1001, dtype=np.int64) * 10_000_000
    th, dv = rng.integers(-9999, 9999, (1000, 3)), rng.integers(-9999, 9999, (1000, 3))
    out = {}
    for block in (100, 37):
        p = tmp_path / f"b{block}.mcap"
        with LogWriter(p, 1_800_000_000 * 10**9) as w:
            w.write_imu(t, th, dv, block=block)
            w.add_metadata("ins_fg.log", {"start_ns": str(1_800_000_000 * 10**9)})
        out[block] = read_log(p)
    for lg in out.values():
        assert np.array_equal(lg.imu_t_ns, t) and np.array_equal(lg.imu_dtheta_rad, th * ml.Q_DTHETA_RAD)
        assert np.array_equal(lg.imu_dv_mps, dv * ml.Q_DV_MPS) and lg.warnings == []
    assert len(out[37].log_time_ns["/imu"]) == 28


def test_a_bad_imu_block_is_named(tmp_path):
    from mcap.writer import Writer

    p = tmp_path / "b.mcap"
    with open(p, "wb") as f:
        w = Writer(f)
        w.start()
        sid = w.register_schema("ins_fg.ImuBlock", "ins_fg.imu_block.v1", ml.IMU_SCHEMA_TEXT)
        cid = w.register_channel("/imu", "ins_fg.imu_block.v1", sid)
        t = np.arange(1, 11, dtype=np.int64) * 10**8
        good = ml.encode_imu_block(t, np.zeros((10, 3)), np.zeros((10, 3)))
        for k in range(3):
            w.add_message(cid, log_time=10**18 + int(t[0]) + k, data=good if k != 1 else good[:-4], publish_time=0)
        w.finish()
    with pytest.raises(ml.LogError, match=r"message 2 on /imu at log time 1000000000100000001 ns: IMU block of 10 "
                                          r"samples should be 316 bytes, got 312"):
        read_log(p)


def test_a_channel_defined_in_a_skipped_chunk_is_found(tmp_path):
    """The plain writer puts a Channel record in whatever chunk is open: here /nav's lands in a
    chunk of /imu messages, which a streaming read of /nav skips and goes back to."""
    import json

    from mcap.writer import Writer

    p = tmp_path / "p.mcap"
    blk = ml.encode_imu_block(np.arange(1, 11, dtype=np.int64) * 10**8, np.ones((10, 3)), np.ones((10, 3)))
    with open(p, "wb") as f:
        w = Writer(f)
        w.start()
        imu = w.register_channel("/imu", "ins_fg.imu_block.v1",
                                 w.register_schema("ins_fg.ImuBlock", "ins_fg.imu_block.v1", ml.IMU_SCHEMA_TEXT))
        for k in range(3):
            w.add_message(imu, log_time=10**8 + k * 10**9, data=blk, publish_time=0)
        w.flush()  # ends the chunk
        nav = w.register_channel("/depth", "json", w.register_schema("ins_fg.Depth", "jsonschema", b"{}"))
        for k in range(3, 6):
            w.add_message(imu, log_time=10**8 + k * 10**9, data=blk, publish_time=0)
        w.flush()
        for k in range(6, 9):
            w.add_message(nav, log_time=k * 10**9, data=json.dumps({"depth_m": 1.0, "sigma_m": 0.1}).encode(),
                          publish_time=0)
        w.finish()
    chunks = _chunks(p)
    assert [t for _, t in chunks] == [{"/imu"}, {"/imu"}, {"/depth"}]
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(p.read_bytes()[:chunks[-1][0].chunk_start_offset + chunks[-1][0].chunk_length + 40])
    log = read_log(cut, topics=["/depth"], start_ns=0)
    assert [r["t_s"] for r in log.json_topics["/depth"]] == [6.0, 7.0, 8.0]
    assert "truncated" in log.warnings[0]


def test_the_message_index_locates_the_messages(log_path, monkeypatch):
    """Chunks of this writer are read through their message indexes (not walked record by
    record), and the /imu chunks take the strided decoder."""
    located, strided = [], []
    loc, run = ml._locate, ml._ImuSink.add_run

    def spy_loc(buf, index):
        out = loc(buf, index)
        located.append(out is not None)
        return out

    def spy_run(self, *a):
        out = run(self, *a)
        strided.append(out)
        return out

    monkeypatch.setattr(ml, "_locate", spy_loc)
    monkeypatch.setattr(ml._ImuSink, "add_run", spy_run)
    walked = read_log(log_path)
    assert located and all(located) and strided and all(strided)
    monkeypatch.setattr(ml, "_locate", lambda buf, index: None)  # force the walk
    _same(read_log(log_path), walked)


def _same_parts(a, b):
    """:func:`_same` for reads that may lack the fixes or the IMU record."""
    if a.fixes is None:
        assert b.fixes is None
        a.fixes = b.fixes = {}
    if a.imu_t_ns is None:
        assert b.imu_t_ns is None
        a.imu_t_ns = a.imu_dtheta_rad = a.imu_dv_mps = b.imu_t_ns = b.imu_dtheta_rad = b.imu_dv_mps = np.zeros(0)
    _same(a, b)


@pytest.fixture
def summaries(monkeypatch):
    """How many times the mcap library parses a summary section."""
    import mcap.reader

    count = [0]
    orig = mcap.reader._read_summary_from_stream_reader

    def spy(*a, **kw):
        count[0] += 1
        return orig(*a, **kw)

    monkeypatch.setattr(mcap.reader, "_read_summary_from_stream_reader", spy)
    return count


def test_a_log_index_read_once_serves_every_time_range_read(log_path, summaries, decompressed):
    """``read_log(..., index=log_index(path))`` is the plain read, span by span, topic by topic,
    and parses the summary no more (issue 13: the fixed-lag windows did, twice a window)."""
    idx = ml.log_index(log_path)
    assert summaries[0] == 1 and len(idx.chunk_offset) == len(_chunks(log_path))
    assert np.all(np.diff(idx.chunk_offset.astype(np.int64)) > 0) and idx.mi_start[-1] == len(idx.mi_channel)
    summaries[0] = 0
    cases = [dict(), dict(with_imu=False), dict(topics=["/imu"], time_range_s=(300.0, 600.0)),
             dict(topics=["/ins/nav", "/fix", "/log"], with_imu=False, time_range_s=(-1e9, 250.0)),
             dict(topics=["/truth/nav", "/imu"], time_range_s=(599.95, 1200.0)),
             dict(topics=["/ins/nav"], time_range_s=(5000.0, 6000.0)), dict(topics=[])]
    for kw in cases:
        decompressed.clear()
        a = read_log(log_path, index=idx, **kw)
        used = list(decompressed)
        assert summaries[0] == 0, kw
        decompressed.clear()
        b = read_log(log_path, **kw)
        summaries[0] = 0
        assert used == decompressed, kw  # the same chunks, in the same order
        assert a.warnings == b.warnings and a.start_source == b.start_source and set(a.log_time_ns) == set(b.log_time_ns)
        assert all(np.array_equal(a.log_time_ns[t], b.log_time_ns[t]) for t in a.log_time_ns)
        _same_parts(a, b)
    assert ml.log_start_ns(log_path, index=idx) == ml.log_start_ns(log_path) and summaries[0] == 1


def test_an_index_of_a_file_that_has_changed_is_not_used(log_path, tmp_path, summaries):
    p = tmp_path / "v.mcap"
    p.write_bytes(log_path.read_bytes())
    idx = ml.log_index(p)
    simulate(scenario(voyage={"duration_h": 0.1, "route": [[44.0, -30.0], [44.1, -29.9]], "speed_kn": 12.0},
                      ins={"rate_hz": 5.0}), p)
    summaries[0] = 0
    a = read_log(p, with_imu=False, index=idx)
    assert summaries[0] == 1  # the file's own summary, read afresh
    _same_parts(a, read_log(p, with_imu=False))
    with pytest.raises(ml.LogError, match="no such file"):
        ml.log_index(tmp_path / "none.mcap")
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(log_path.read_bytes()[:100_000])
    assert ml.log_index(cut) is None  # no summary: read_log reads such a file front to back
