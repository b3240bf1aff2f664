"""JSON topics held as columns (issue 13, month-long voyages): :class:`RecordTable` gives back
exactly the records one JSON parse per message gives (values, Python types, keys and their
order, missing keys), the reader decodes long topics in batches into it, and bad messages are
still named by number, topic and log time."""
from __future__ import annotations

import json
import math
import pickle

import numpy as np
import pytest
from helpers import scenario

import ins_fg.io.mcap_log as ml
from ins_fg.errors import LogError
from ins_fg.io.mcap_log import LogWriter, read_log
from ins_fg.io.records import RecordTable, column, select
from ins_fg.simulate import simulate

START_NS = 1_700_000_000 * 10**9


def _key(v):
    """A value as a comparable form that tells apart types, -0.0 and NaN (which != itself)."""
    if isinstance(v, dict):
        return ("dict", tuple((k, _key(x)) for k, x in v.items()))
    if isinstance(v, list):
        return ("list", tuple(_key(x) for x in v))
    if isinstance(v, float):
        return ("float", "nan" if math.isnan(v) else v.hex())
    return (type(v).__name__, v)


def assert_same_records(got, want) -> None:
    """Record by record: the same keys in the same order, the same types and values (NaN equal)."""
    got = list(got)
    assert len(got) == len(want)
    for i, (a, b) in enumerate(zip(got, want)):
        assert type(a) is dict
        assert _key(a) == _key(b), (i, a, b)


def varied_records(n: int, seed: int = 1) -> list[dict]:
    """Records of one topic with every irregularity a foreign or future writer may produce."""
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        r = {"t_s": float(i)}
        u = rng.random()
        r["speed_mps"] = float(rng.normal()) if u > 0.1 else (float("nan") if u > 0.05 else None)
        if i % 3:
            r["sigma_mps"] = 0.05                                   # an optional key
        r["count"] = int(rng.integers(-2**40, 2**40)) if i % 17 else 2**70  # beyond int64 once in a while
        r["mixed"] = 1 if i % 5 == 0 else 1.5 if i % 5 == 1 else -0.0 if i % 5 == 2 else True if i % 5 == 3 else "x"
        r["flag"] = bool(i % 2)
        r["kind"] = "em" if i % 11 else "doppler"
        r["label"] = f"rec{i}"                                    # a string that varies
        r["vec"] = rng.normal(size=3).tolist() if i % 13 else None
        r["mat"] = rng.normal(size=(2, 2)).tolist()
        r["ragged"] = list(range(i % 4))
        r["ints"] = [i, -i, 2 * i]
        r["inf"] = float("inf") if i % 7 == 0 else -float("inf") if i % 7 == 1 else 0.0
        r["nested"] = {"sec": i, "nsec": i * 7} if i % 9 else {"sec": i}
        if i % 10 == 4:  # another key order
            r = dict(reversed(list(r.items())))
        if i % 23 == 5:
            r["extra"] = {"deep": [[1, 2], [3]], "s": "z"}
        out.append(r)
    return out


def _write(path, topic, recs, t_s=None, raw: dict[int, bytes] | None = None):
    """A log with one JSON topic (``raw``: payloads that replace some messages, as they are)."""
    t = np.arange(len(recs), dtype=np.int64) * 10**9 if t_s is None else np.round(np.asarray(t_s) * 1e9).astype(np.int64)
    with LogWriter(path, START_NS) as w:
        for i, (tn, r) in enumerate(zip(t, recs)):
            data = raw[i] if raw and i in raw else json.dumps(r, separators=(",", ":")).encode()
            w._put(topic, "ins_fg.Depth", int(tn), data)
    return path


# ----------------------------------------------------------------------------- the table itself
def test_table_round_trip_of_varied_records():
    recs = varied_records(300)
    t = RecordTable.from_records(recs)
    assert len(t) == 300 and bool(t) and not RecordTable.from_records([])
    assert_same_records(t, recs)
    assert_same_records([t[i] for i in range(300)], recs)
    assert_same_records([t[-1]], recs[-1:])
    assert_same_records(t[10:50], recs[10:50])
    assert_same_records(t[::7], recs[::7])
    assert_same_records(t[250:1000], recs[250:])
    assert len(t[5:5]) == 0 and list(t[5:5]) == []
    with pytest.raises(IndexError):
        t[300]
    assert_same_records(pickle.loads(pickle.dumps(t)), recs)
    # concatenations of tables whose columns differ in kind (a null-only batch, a batch without a key)
    parts = [RecordTable.from_records(recs[a:b]) for a, b in ((0, 1), (1, 40), (40, 41), (41, 300))]
    assert_same_records(RecordTable.concat(parts), recs)
    # what was read is the table's own: changing a record does not change the table
    r = t[3]
    r["t_s"] = -1.0
    r["ints"].append(9)
    assert t[3]["t_s"] == 3.0 and t[3]["ints"] == [3, -3, 6]


def test_held_compactly():
    """Numbers in arrays, a string that never changes once: a few bytes a record, not a dict."""
    n = 50_000
    recs = [{"t_s": i * 1.0, "kind": "em", "vel_fwd_mps": 5.0 + i * 1e-6, "vel_stbd_mps": None, "sigma_mps": 0.05}
            for i in range(n)]
    t = RecordTable.from_records(recs)
    assert t.nbytes <= 3 * 8 * n + 1000
    assert_same_records(t, recs)


def _same_array_or_error(want_fn, got_fn) -> None:
    try:
        want = want_fn()
    except (KeyError, ValueError, TypeError) as e:
        with pytest.raises(type(e)):
            got_fn()
        return
    got = got_fn()
    assert got.dtype == want.dtype and got.shape == want.shape
    if got.dtype != object:
        assert np.array_equal(got, want, equal_nan=got.dtype.kind == "f")
    assert [_key(x) for x in got.tolist()] == [_key(x) for x in want.tolist()]


def test_columns_as_the_list_comprehension_gives_them():
    recs = varied_records(120)
    t = RecordTable.from_records(recs)
    for key in ("t_s", "speed_mps", "sigma_mps", "count", "mixed", "vec", "mat", "flag", "kind", "label", "inf",
                "ints", "ragged", "nested", "extra", "absent"):
        for dtype in (None, float, object):
            _same_array_or_error(lambda: np.array([r[key] for r in recs], dtype), lambda: t.column(key, dtype=dtype))
            _same_array_or_error(lambda: np.array([r[key] for r in recs], dtype), lambda: column(recs, key, dtype=dtype))
            for default in (None, 0.07, -np.inf):
                want = lambda: np.array([r.get(key, default) for r in recs], dtype)  # noqa: E731
                _same_array_or_error(want, lambda: t.column(key, default, dtype))
                _same_array_or_error(want, lambda: column(t, key, default, dtype))
                _same_array_or_error(lambda: np.array([r.get(key, default) for r in recs[3:90:2]], dtype),
                                     lambda: t[3:90:2].column(key, default, dtype))
    with pytest.raises(KeyError):
        t.column("sigma_mps")                                   # missing in some records, no default
    with pytest.raises(ValueError):
        t.column("label", dtype=float)                          # strings are not numbers
    keep = t.column("t_s") % 4 == 1
    assert_same_records(select(t, keep), [r for r, k in zip(recs, keep) if k])
    assert_same_records(select(recs, keep), [r for r, k in zip(recs, keep) if k])
    assert_same_records(t.take(np.array([5, 2, 2, -1])), [recs[5], recs[2], recs[2], recs[-1]])


def test_equality_and_list_behaviour():
    recs = [{"t_s": 1.0, "a": [1, 2]}, {"t_s": 2.0, "b": "x"}]
    t = RecordTable.from_records(recs)
    assert t == recs and recs == t and t == RecordTable.from_records([dict(r) for r in recs])
    assert t != recs[:1] and t != [{"t_s": 1.0, "a": [1, 3]}, recs[1]]
    assert t + [{"c": 1}] == recs + [{"c": 1}] and [{"c": 1}] + t == [{"c": 1}] + recs
    assert [r for r in t if r["t_s"] > 1.5] == recs[1:]
    assert recs[1] in t and t.index(recs[1]) == 1 and t.count(recs[0]) == 1
    assert {"t_s": 1.0, "a": [1, 2]} == t[0] and list(t[0]) == ["t_s", "a"]


# ----------------------------------------------------------------------------- the reader
@pytest.mark.parametrize("batch", [7, 65536])
def test_reader_round_trip(tmp_path, monkeypatch, batch):
    """A topic written by LogWriter (json.dumps: NaN and Infinity as such) reads back as one
    json.loads per message gives it, whether decoded in batches while reading or at the end."""
    monkeypatch.setattr(ml, "NAV_BATCH", batch)
    recs = varied_records(200)
    p = _write(tmp_path / "v.mcap", "/odd", recs)
    log = read_log(p)
    t = log.json_topics["/odd"]
    assert isinstance(t, RecordTable)
    want = [json.loads(json.dumps(r)) for r in recs]
    assert_same_records(t, want)
    assert np.array_equal(log.log_time_ns["/odd"], START_NS + np.arange(200) * 10**9)


def test_records_without_t_s_get_their_log_time(tmp_path, monkeypatch):
    """As before: a missing (or null) t_s is given the log time, appended as the last key."""
    monkeypatch.setattr(ml, "NAV_BATCH", 5)
    recs = [{"depth_m": float(i)} if i % 3 == 0 else {"t_s": None, "depth_m": 1.0} if i % 3 == 1 else
            {"t_s": i * 0.5, "depth_m": 2.0} for i in range(20)]
    p = _write(tmp_path / "v.mcap", "/depth", recs, t_s=np.arange(20) * 0.5)
    got = list(read_log(p).json_topics["/depth"])
    for i, (g, r) in enumerate(zip(got, recs)):
        want = dict(r)
        want["t_s"] = i * 0.5
        assert list(g) == list(want) and g == want, (i, g)


def test_simulated_log_equals_the_list_decoding(tmp_path_factory, monkeypatch):
    """Every JSON topic of a simulated log, in batches and in one parse, equals the records of one
    json.loads per message (with the t_s read_log fills in), as the reader gave before."""
    from mcap.reader import make_reader

    p = tmp_path_factory.mktemp("sim") / "v.mcap"
    simulate(scenario(voyage={"duration_h": 0.25, "route": [[45.0, -30.0], [45.1, -29.9]], "speed_kn": 12.0},
                      ins={"rate_hz": 10.0}, fixes={"interval_h": 5 / 60, "sigma_m": 5.0}, log={"enabled": True},
                      heading={"enabled": True}, height={"source": "depth_gauge"}), p)
    ref: dict[str, list] = {}
    with open(p, "rb") as f:
        for _, ch, msg in make_reader(f).iter_messages():
            if ch.message_encoding == "json":
                ref.setdefault(ch.topic, []).append(json.loads(msg.data))
    whole = read_log(p, with_imu=False)
    monkeypatch.setattr(ml, "NAV_BATCH", 97)
    part = read_log(p, with_imu=False)
    assert set(whole.json_topics) == set(part.json_topics) >= {"/log", "/heading", "/depth", "/truth/fix"}
    for topic, t in whole.json_topics.items():
        assert len(ref[topic]) > 97 or topic == "/truth/fix"
        assert_same_records(t, ref[topic])
        assert_same_records(part.json_topics[topic], ref[topic])
        assert t == part.json_topics[topic]
    # the aids read by column equal those read record by record
    lg = part.json_topics["/log"]
    assert np.array_equal(column(lg, "vel_stbd_mps", None, float),
                          np.array([r.get("vel_stbd_mps") for r in ref["/log"]], float), equal_nan=True)


@pytest.mark.parametrize("batch", [4, 65536])
@pytest.mark.parametrize("bad, match", [
    (b'{"t_s": 3.0, "depth_m": ', r"message 4 on /depth at log time \d+ ns is not valid JSON"),
    (b'[1, 2]', r"message 4 on /depth at log time \d+ ns is JSON list, not an object"),
    (b'{"t_s": "3", "depth_m": 1.0}', r"message 4 on /depth at log time \d+ ns: t_s = '3' is not a finite number"),
    (b'{"t_s": NaN, "depth_m": 1.0}', r"message 4 on /depth at log time \d+ ns: t_s = nan is not a finite number"),
    (b'{"t_s": 9.0, "depth_m": 1.0}', r"message 4 on /depth: t_s = 9.0 s but its log time"),
])
def test_bad_messages_are_named(tmp_path, monkeypatch, batch, bad, match):
    """In the first batch, a later one or the rest, a bad message is named by its number in the
    topic and its log time (here message 4: in the first batch of 4, and in a later one)."""
    monkeypatch.setattr(ml, "NAV_BATCH", batch)
    recs = [{"t_s": float(i), "depth_m": 1.0} for i in range(12)]
    p = _write(tmp_path / "v.mcap", "/depth", recs, raw={3: bad})
    with pytest.raises(LogError, match=match):
        read_log(p)
    if batch == 4:  # the same fault in the third batch: message 11
        p2 = _write(tmp_path / "w.mcap", "/depth", recs, raw={10: bad})
        with pytest.raises(LogError, match=match.replace("message 4", "message 11")):
            read_log(p2)


def test_table_track_by_column_equals_record_by_record():
    """The rotation-table angles read by column (a table) equal those read record by record (a
    list); a bad record in a table is still named by the record-by-record check."""
    from types import SimpleNamespace

    from ins_fg.modulation import table_track

    recs = [{"t_s": i * 0.1, "mode": "dual_axis", "angles_deg": [i * 7.0 % 360, (i * 3) % 360 - 180.0]}
            for i in range(500)]
    a = table_track(SimpleNamespace(path="f.mcap", json_topics={"/imu/table": recs}))
    b = table_track(SimpleNamespace(path="f.mcap", json_topics={"/imu/table": RecordTable.from_records(recs)}))
    assert a.mode == b.mode == "dual_axis"
    assert np.array_equal(a.t_s, b.t_s) and np.array_equal(a.angles_rad, b.angles_rad)
    for i, change, match in ((123, {"t_s": 12.2}, r"record 123: t_s = 12\.2 is not after"),
                             (7, {"angles_deg": [1.0]}, r"record 7: 'angles_deg' must hold 2 numbers"),
                             (300, {"mode": "single_axis"}, r"record 300: mode 'single_axis' differs"),
                             (42, {"angles_deg": [float("nan"), 0.0]}, r"record 42 \(t_s = 4\.2\): non-finite value")):
        bad = [dict(r) for r in recs]
        bad[i].update(change)
        with pytest.raises(LogError, match=match):
            table_track(SimpleNamespace(path="f.mcap", json_topics={"/imu/table": RecordTable.from_records(bad)}))
