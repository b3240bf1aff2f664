"""Damaged MCAP files: cut at random byte offsets, chunk CRCs corrupted, duplicate channels.

Each case: a LogError that names what is wrong, or the log with a warning, never a raw exception
from mcap, struct or zstd; what is read is exactly what the file still holds (nothing made up,
nothing lost that was whole); the input file is never modified.
"""
from __future__ import annotations

import json
import struct
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

import ins_fg.io.mcap_log as ml
from ins_fg.cli import main
from ins_fg.errors import LogError
from ins_fg.io.mcap_log import read_log
from ins_fg.log_checks import check_log

from faultlib import sha256, small_log

TOPICS = ("/fix", "/truth/fix", "/log", "/heading", "/imu", "/truth/nav", "/ins/nav")


def _summary(path):
    with open(path, "rb") as f:
        return make_reader(f).get_summary()


def _counts_in_chunks(path, chunks) -> dict[str, int]:
    """Messages per topic in these chunk indexes (from their message index records' lengths)."""
    s = _summary(path)
    out = dict.fromkeys(TOPICS, 0)
    data = Path(path).read_bytes()
    for c in chunks:
        for cid, off in c.message_index_offsets.items():
            (ln,) = np.frombuffer(data, "<u8", 1, off + 1)
            out[s.channels[cid].topic] += (int(ln) - 6) // 16
    return out


def _counts(log) -> dict[str, int]:
    """Messages per topic read (blocks for /imu)."""
    return {t: len(log.log_time_ns.get(t, ())) for t in TOPICS}


def _read(path):
    """read_log, allowed to raise LogError only; the file is not modified."""
    before = sha256(path)
    try:
        return read_log(path)
    except LogError as e:
        assert str(path) in str(e)
        return e
    finally:
        assert sha256(path) == before


def _is_prefix(part, full) -> None:
    """Every array read from a cut file is the start of the full file's."""
    n = len(part.imu_t_ns) if part.imu_t_ns is not None else 0
    if n:
        assert np.array_equal(part.imu_t_ns, full.imu_t_ns[:n]) and np.array_equal(part.imu_dv_mps, full.imu_dv_mps[:n])
    for t, s in part.nav.items():
        assert np.array_equal(s.t_s, full.nav[t].t_s[:len(s)]) and np.array_equal(s.lat_deg, full.nav[t].lat_deg[:len(s)])
    if part.fixes is not None:
        k = len(part.fixes["t_s"])
        assert np.array_equal(part.fixes["lat_deg"], full.fixes["lat_deg"][:k])
    for t, recs in part.json_topics.items():
        assert recs == full.json_topics[t][:len(recs)]


def test_a_log_cut_at_random_offsets_reads_what_is_there_or_says_what_is_wrong(voyage_path, voyage_log, tmp_path):
    data = voyage_path.read_bytes()
    rng = np.random.default_rng(13)
    cuts = sorted({0, 1, 8, 9, 20, 60, len(data) - 1, len(data) - 8, len(data) - 30,
                   *rng.integers(0, len(data), 40).tolist()})
    summ = _summary(voyage_path)
    last_imu = 0
    for cut in cuts:
        p = tmp_path / f"cut_{cut}.mcap"
        p.write_bytes(data[:cut])
        r = _read(p)
        if isinstance(r, LogError):
            # only a file too short to hold its magic, or whose only chunk is cut, may fail
            assert cut < 8 + 200 or "not an MCAP file" in str(r), (cut, r)
            continue
        assert any(("truncated" in w and "read up to there" in w) or "summary and footer are missing" in w
                   for w in r.warnings), (cut, r.warnings)
        _is_prefix(r, voyage_log)
        # nothing lost that was whole: every chunk that ends (with its message indexes) before the
        # cut is read in full
        whole = [c for c in summ.chunk_indexes if c.chunk_start_offset + c.chunk_length + c.message_index_length <= cut]
        want = _counts_in_chunks(voyage_path, whole)
        got = _counts(r)
        assert all(got[t] >= want[t] for t in TOPICS), (cut, got, want)
        n = 0 if r.imu_t_ns is None else len(r.imu_t_ns)
        assert n >= last_imu
        last_imu = n


def test_a_cut_log_goes_through_the_cli_with_a_warning_or_one_line(voyage_path, tmp_path, capsys):
    data = voyage_path.read_bytes()
    for cut, code in ((len(data) // 2, 0), (5, 2)):
        p = tmp_path / f"cut{cut}.mcap"
        p.write_bytes(data[:cut])
        assert main(["evaluate", str(p)]) == code
        err = capsys.readouterr().err
        if code:
            assert err.count("\n") == 1 and "not an MCAP file" in err and "Traceback" not in err


@pytest.mark.parametrize("streaming", [False, True])
def test_each_chunk_with_a_corrupt_crc_costs_exactly_its_own_messages(voyage_path, voyage_log, tmp_path, monkeypatch,
                                                                     streaming):
    if streaming:
        monkeypatch.setattr(ml, "_read_indexed", lambda f, size, col: False)
    data = voyage_path.read_bytes()
    chunks = sorted(_summary(voyage_path).chunk_indexes, key=lambda c: c.chunk_start_offset)
    full = _counts(voyage_log)
    # a chunk that holds a channel's first message holds its Channel record: streaming, without the
    # summary, that channel's later messages cannot be attributed (test_log_reader covers it)
    defines = {min((c for c in chunks if cid in c.message_index_offsets), key=lambda c: c.chunk_start_offset).chunk_start_offset
               for cid in _summary(voyage_path).channels}
    for k, c in enumerate(chunks):
        if streaming and c.chunk_start_offset in defines:
            continue
        bad = bytearray(data)
        bad[c.chunk_start_offset + 9 + 24] ^= 0x5A            # the uncompressed CRC
        p = tmp_path / f"crc{k}.mcap"
        p.write_bytes(bytes(bad))
        r = _read(p)
        assert not isinstance(r, LogError)
        assert [w for w in r.warnings if "CRC" in w and f"chunk at byte {c.chunk_start_offset}" in w], r.warnings
        lost = _counts_in_chunks(voyage_path, [c])
        assert _counts(r) == {t: full[t] - lost[t] for t in TOPICS}, k


def test_corrupt_chunk_payload_bytes_are_caught_as_well(voyage_path, voyage_log, tmp_path):
    """A flipped byte inside the compressed records (not the CRC): zstd fails or the CRC does."""
    data = voyage_path.read_bytes()
    c = sorted(_summary(voyage_path).chunk_indexes, key=lambda c: c.chunk_start_offset)[3]
    rng = np.random.default_rng(4)
    for at in rng.integers(c.chunk_start_offset + 60, c.chunk_start_offset + c.chunk_length, 8).tolist():
        bad = bytearray(data)
        bad[at] ^= 0xFF
        p = tmp_path / "payload.mcap"
        p.write_bytes(bytes(bad))
        r = _read(p)
        assert not isinstance(r, LogError) and any(f"chunk at byte {c.chunk_start_offset}" in w for w in r.warnings)


def test_a_corrupt_imu_chunk_gives_an_imu_gap_that_the_smoother_reports(voyage_path, tmp_path):
    from ins_fg import smooth
    from ins_fg.smoother import SmootherConfig

    data = bytearray(voyage_path.read_bytes())
    s = _summary(voyage_path)
    imu = next(i for i, ch in s.channels.items() if ch.topic == "/imu")
    c = [c for c in sorted(s.chunk_indexes, key=lambda c: c.chunk_start_offset) if set(c.message_index_offsets) == {imu}][4]
    data[c.chunk_start_offset + 9 + 24] ^= 0x01
    p = tmp_path / "imu_crc.mcap"
    p.write_bytes(bytes(data))
    sol = smooth(str(p), SmootherConfig(node_interval_s=60.0))
    w = sol.summary["warnings"]
    assert any(f"chunk at byte {c.chunk_start_offset}" in x for x in w) and any("/imu gap of 60" in x for x in w)
    assert sol.summary["measurements"]["/imu"]["gaps"] == 1


# ------------------------------------------------------------------------------ duplicate channels
def _fix_payload(t_ns, start_ns, lat):
    a = start_ns + t_ns
    return json.dumps({"timestamp": {"sec": a // 1_000_000_000, "nsec": a % 1_000_000_000}, "frame_id": "gnss",
                       "latitude": lat, "longitude": 10.0, "altitude": 0.0,
                       "position_covariance": [25.0, 0, 0, 0, 25.0, 0, 0, 0, 56.25],
                       "position_covariance_type": 2}).encode()


def _write_two_channels(path, plan, start_ns=1_780_000_000_000_000_000):
    """A log whose topics sit on several channels: ``plan`` is [(channel key, topic, encoding,
    schema, [(t_ns, payload bytes)])]; channels are registered as the plan names them."""
    from mcap.writer import CompressionType, Writer

    with open(path, "wb") as f:
        w = Writer(f, compression=CompressionType.ZSTD)
        w.start(profile="", library="test")
        w.add_metadata(ml.START_RECORD, {"start_ns": str(start_ns)})
        sids: dict[str, int] = {}
        for _, topic, enc, sch, msgs in plan:
            if sch not in sids:
                text = ml.IMU_SCHEMA_TEXT if sch == "ins_fg.ImuBlock" else json.dumps(ml.schema(sch)).encode()
                sids[sch] = w.register_schema(sch, "ins_fg.imu_block.v1" if sch == "ins_fg.ImuBlock" else "jsonschema", text)
            cid = w.register_channel(topic, enc, sids[sch])
            for seq, (t, payload) in enumerate(msgs):
                w.add_message(cid, log_time=start_ns + t, data=payload, publish_time=start_ns + t, sequence=seq)
        w.finish()
    return start_ns


def test_one_topic_on_two_channels_after_a_logger_restart_is_read_whole(tmp_path):
    s0 = 1_780_000_000_000_000_000
    first = [(k * 1_000_000_000, _fix_payload(k * 1_000_000_000, s0, 45.0 + k * 1e-4)) for k in range(5)]
    second = [(k * 1_000_000_000, _fix_payload(k * 1_000_000_000, s0, 45.0 + k * 1e-4)) for k in range(5, 9)]
    p = tmp_path / "restart.mcap"
    _write_two_channels(p, [("a", "/fix", "json", "foxglove.LocationFix", first),
                            ("b", "/fix", "json", "foxglove.LocationFix", second)], s0)
    before = sha256(p)
    log = read_log(p)
    assert sha256(p) == before and log.warnings == []
    assert np.allclose(log.fixes["t_s"], np.arange(9)) and np.allclose(log.fixes["lat_deg"], 45.0 + np.arange(9) * 1e-4)


def test_one_topic_recorded_twice_on_two_channels_is_deduplicated_by_check_log(voyage_log, tmp_path):
    """A logger that subscribed twice: every /fix and /imu block on two channels of one topic."""
    s0 = voyage_log.start_ns
    n = 3000
    t = voyage_log.imu_t_ns[:n]
    th = np.round(voyage_log.imu_dtheta_rad[:n] / ml.Q_DTHETA_RAD)
    dv = np.round(voyage_log.imu_dv_mps[:n] / ml.Q_DV_MPS)
    blocks = [(int(t[k]), ml.encode_imu_block(t[k:k + 10], th[k:k + 10], dv[k:k + 10])) for k in range(0, n, 10)]
    fixes = [(int(round(ts * 1e9)), _fix_payload(int(round(ts * 1e9)), s0, float(la)))
             for ts, la in zip(voyage_log.fixes["t_s"][:3], voyage_log.fixes["lat_deg"][:3])]
    p = tmp_path / "twice.mcap"
    _write_two_channels(p, [("i1", "/imu", "ins_fg.imu_block.v1", "ins_fg.ImuBlock", blocks),
                            ("i2", "/imu", "ins_fg.imu_block.v1", "ins_fg.ImuBlock", blocks),
                            ("f1", "/fix", "json", "foxglove.LocationFix", fixes),
                            ("f2", "/fix", "json", "foxglove.LocationFix", fixes)], s0)
    log = read_log(p)
    assert len(log.imu_t_ns) == 2 * n and len(log.fixes["t_s"]) == 6          # read as written: nothing lost
    out, rep = check_log(log)
    assert rep["counts"]["imu_duplicates"] == n and rep["counts"]["fix_duplicates"] == 3
    assert np.array_equal(out.imu_t_ns, t) and np.allclose(out.imu_dtheta_rad, th * ml.Q_DTHETA_RAD)
    assert np.array_equal(out.fixes["t_s"], voyage_log.fixes["t_s"][:3])


def test_one_topic_on_channels_of_different_encodings_is_refused(tmp_path):
    s0 = 1_780_000_000_000_000_000
    t = np.arange(1, 11, dtype=np.int64) * 100_000_000
    blk = ml.encode_imu_block(t, np.ones((10, 3)), np.ones((10, 3)))
    p = tmp_path / "mixed.mcap"
    _write_two_channels(p, [("a", "/fix", "json", "foxglove.LocationFix", [(0, _fix_payload(0, s0, 45.0))]),
                            ("b", "/fix", "ins_fg.imu_block.v1", "ins_fg.ImuBlock", [(int(t[0]), blk)])], s0)
    with pytest.raises(LogError, match=r"/fix.* channels .* encodings"):
        read_log(p)


# ------------------------------------------------------------------------------ the summary section
def _footer(data: bytes) -> tuple[int, int, int]:
    """(footer offset, summary start, summary CRC) of a complete MCAP file."""
    at = len(data) - 8 - 29
    start, _, crc = struct.unpack_from("<QQI", data, at + 9)
    return at, start, crc


def _summary_channel_topic_at(data: bytes, topic: bytes) -> int:
    _, start, _ = _footer(data)
    return data.index(topic, start)


def test_a_damaged_summary_is_not_trusted_the_file_is_read_front_to_back(voyage_path, voyage_log, tmp_path):
    """A flipped bit in the summary's /imu Channel record once lost /imu without a word."""
    data = bytearray(voyage_path.read_bytes())
    data[_summary_channel_topic_at(bytes(data), b"/imu") + 3] ^= 0x02          # "/imu" -> "/imw"
    p = tmp_path / "summary.mcap"
    p.write_bytes(bytes(data))
    log = _read(p)
    assert len(log.warnings) == 1 and "summary section" in log.warnings[0] and "fails its CRC" in log.warnings[0]
    assert np.array_equal(log.imu_t_ns, voyage_log.imu_t_ns) and _counts(log) == _counts(voyage_log)


@pytest.mark.parametrize("what", ["chunk index", "statistics"])
def test_a_summary_without_crc_is_still_checked_against_the_file(voyage_path, voyage_log, tmp_path, what):
    """With no summary CRC (0: allowed by MCAP), a chunk index outside the file falls back to the
    stream, and an absurd message count is only a hint (it once asked for terabytes)."""
    from mcap.records import Statistics

    data = bytearray(voyage_path.read_bytes())
    at, start, _ = _footer(bytes(data))
    struct.pack_into("<I", data, at + 9 + 16, 0)
    s = _summary(voyage_path)
    if what == "chunk index":
        ci = sorted(s.chunk_indexes, key=lambda c: c.chunk_start_offset)[2]
        key = struct.pack("<QQQ", ci.message_start_time, ci.message_end_time, ci.chunk_start_offset)
        i = data.index(key, start)
        struct.pack_into("<Q", data, i + 16, 2**40)                           # chunk start offset
    else:
        imu = next(c for c, ch in s.channels.items() if ch.topic == "/imu")
        assert isinstance(s.statistics, Statistics)
        n = s.statistics.channel_message_counts[imu]
        i = data.index(struct.pack("<HQ", imu, n), start)
        struct.pack_into("<Q", data, i + 2, 2**60)
    p = tmp_path / "nocrc.mcap"
    p.write_bytes(bytes(data))
    log = _read(p)
    if what == "chunk index":
        assert any("outside the data section" in w and "read front to back" in w for w in log.warnings)
    assert _counts(log) == _counts(voyage_log) and np.array_equal(log.imu_dv_mps, voyage_log.imu_dv_mps)


def test_single_bit_flips_across_a_whole_log_never_pass_in_silence(tmp_path):
    """Every 5th byte of a small log, one bit flipped: a LogError, or a log that is either the
    original or says what it lost."""
    src = tmp_path / "small.mcap"
    small_log(src)
    ref = read_log(src)
    data = src.read_bytes()
    p = tmp_path / "flip.mcap"
    for i in range(0, len(data), 5):
        b = bytearray(data)
        b[i] ^= 0x10
        p.write_bytes(bytes(b))
        r = _read(p)
        if isinstance(r, LogError) or r.warnings:
            continue
        assert np.array_equal(r.imu_t_ns, ref.imu_t_ns) and np.array_equal(r.imu_dtheta_rad, ref.imu_dtheta_rad), i
        assert all(np.array_equal(r.fixes[k], ref.fixes[k]) for k in ref.fixes), i
        assert r.json_topics == ref.json_topics and set(r.nav) == set(ref.nav), i
        assert all(np.array_equal(r.nav[t].lat_deg, ref.nav[t].lat_deg) for t in r.nav), i
