"""Many time-range reads of one log, with its summary parsed once (the streamed fixed-lag smoother).

:func:`.mcap_log.read_log` with ``time_range_s`` parses the file's summary (its chunk index)
on every call, and looks the voyage start up with a second read of the summary: for a 30-day,
50 Hz log (86,401 chunks) that is about 4 s a call, ten times the decoding of a 2 h span.
:class:`IndexedLog` checks and parses the summary once (as ``read_log`` does: the summary's CRC,
every chunk inside the data section, every metadata record indexed), holds the chunk index as
arrays, and then reads spans by it. A span it reads equals ``read_log(path, topics,
time_range_s=...)`` of the same span (tests/test_indexed_log.py); a file without a usable
summary, or a span that holds a long navigation topic, is handed to ``read_log`` itself.
"""
from __future__ import annotations

import struct
import zlib
from pathlib import Path

import numpy as np

from ..errors import LogError
from . import mcap_log as ml
from .mcap_log import VoyageLog, read_log


class IndexedLog:
    """One MCAP log, its summary parsed once, read span by span with :meth:`read`.

    Parameters
    ----------
    path : str or Path, the log (a complete MCAP file has a summary; one without is read by
        :func:`.mcap_log.read_log` on every call).

    Attributes
    ----------
    start_ns : int or None, the voyage start (Unix ns) of the metadata, None if it has none.
    end_ns : int or None, the last message log time (Unix ns) of the summary's statistics.
    indexed : bool, whether the summary is used (else every read goes to ``read_log``).
    """

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        if not self.path.is_file():
            raise LogError(f"{self.path}: no such file")
        self.size = self.path.stat().st_size
        self.indexed = False
        self.end_ns: int | None = None
        with open(self.path, "rb") as f:
            head = f.read(8)
            if head != ml._MAGIC:
                raise LogError(f"{self.path}: not an MCAP file (bad magic {head!r})")
            self._open(f)
        if self.indexed:
            col = ml._Collector(self.path, [], False)
            col.metadata.update(self.meta)
            start, source = ml._time_base(col, None)
            self.start_ns = start if source in ml.START_METADATA else None
        else:
            self.start_ns = ml.log_start_ns(self.path)
            self.end_ns = ml.log_end_ns(self.path)

    def _open(self, f) -> None:
        """Check and parse the summary as ``mcap_log._read_indexed`` does; leave
        :attr:`indexed` False if it cannot be used."""
        from mcap.exceptions import McapError
        from mcap.reader import SeekingReader

        size, magic = self.size, ml._MAGIC
        if size < 2 * len(magic) + 29:
            return
        f.seek(size - len(magic) - 29)
        tail = f.read(29 + len(magic))
        if tail[29:] != magic:
            return
        op, ln = ml._REC.unpack_from(tail, 0)
        summary_start, _, summary_crc = struct.unpack_from("<QQI", tail, 9)
        foot = size - len(magic) - 29
        if op != ml._OP_FOOTER or ln != 20 or summary_start == 0 or not len(magic) <= summary_start <= foot:
            return
        if summary_crc:
            f.seek(summary_start)
            if zlib.crc32(f.read(foot + 9 + 16 - summary_start)) != summary_crc:
                return
        try:
            f.seek(0)
            rd = SeekingReader(f)
            summ = rd.get_summary()
            if summ is None or not summ.chunk_indexes:
                return
            for ci in summ.chunk_indexes:
                if not (len(magic) <= ci.chunk_start_offset
                        and ci.chunk_start_offset + ci.chunk_length + ci.message_index_length <= summary_start):
                    return
            if summ.statistics is not None and summ.statistics.metadata_count > len(summ.metadata_indexes):
                return
            meta = {m.name: dict(m.metadata) for m in rd.iter_metadata()}
        except (McapError, struct.error, ValueError, EOFError, KeyError, IndexError):
            return
        chunks = sorted(summ.chunk_indexes, key=lambda c: c.chunk_start_offset)
        self.meta = meta
        self.schemas = {sid: (s.name, s.encoding) for sid, s in summ.schemas.items()}
        self.channels = {cid: (c.topic, c.message_encoding, c.schema_id) for cid, c in summ.channels.items()}
        self.chunks = chunks
        self.t_first = np.array([c.message_start_time for c in chunks], np.int64)
        self.t_last = np.array([c.message_end_time for c in chunks], np.int64)
        self.earliest = int(self.t_first.min())
        if summ.statistics is not None:
            self.end_ns = int(summ.statistics.message_end_time)
        self.indexed = True

    def read(self, topics: list[str], time_range_s: tuple[float, float]) -> VoyageLog:
        """The span ``time_range_s`` (s since the voyage start) of ``topics``: what
        ``read_log(path, topics, time_range_s=time_range_s)`` returns.

        Raises
        ------
        LogError
            As ``read_log``: the log has no start time in its metadata, or a bad message.
        """
        if not self.indexed or self.start_ns is None:
            return read_log(self.path, topics=topics, time_range_s=time_range_s)
        base = self.start_ns
        rng = (base + int(round(time_range_s[0] * 1e9)), base + int(round(time_range_s[1] * 1e9)))
        col = ml._Collector(self.path, topics, True, rng)
        col.metadata.update(self.meta)
        for sid, (name, enc) in self.schemas.items():
            col.add_schema(sid, name, enc)
        for cid, (topic, enc, sid) in self.channels.items():
            col.add_channel(cid, topic, enc, sid)
        col.earliest = self.earliest
        sel = np.nonzero((self.t_last >= rng[0] - ml.IMU_RANGE_MARGIN_NS) & (self.t_first <= rng[1]))[0]
        with open(self.path, "rb") as f:
            for i in sel.tolist():
                ci = self.chunks[i]
                ids = ci.message_index_offsets.keys()
                if ids and not col.wanted(ids):
                    continue
                where = (f"at byte {ci.chunk_start_offset} (log times {ci.message_start_time} to "
                         f"{ci.message_end_time} ns)")
                f.seek(ci.chunk_start_offset)
                raw = f.read(ci.chunk_length + ci.message_index_length)
                if len(raw) < ci.chunk_length or raw[0] != ml._OP_CHUNK:
                    col.warnings.append(f"{col.path}: the chunk index points at byte {ci.chunk_start_offset}, where "
                                        f"no chunk of {ci.chunk_length} bytes is; that chunk is skipped")
                    continue
                index = None
                if ids:
                    mine = [c for c in ids if col.kind.get(c) is not None]
                    index = ml._message_index(raw, ci.chunk_start_offset, ci.message_index_offsets, mine)
                    if index is not None and any(c not in col.kind for c in ids):
                        index = None
                col.chunk(memoryview(raw)[9:ci.chunk_length], where, index)
        if col.nav_batches or any(len(parts) > ml.NAV_BATCH for parts, _ in col.json.values()):
            return read_log(self.path, topics=topics, time_range_s=time_range_s)  # long navigation: its decoder
        return self._finish(col, rng)

    def _finish(self, col, rng: tuple[int, int]) -> VoyageLog:
        """The VoyageLog of the messages collected (JSON records, fixes, /imu), times checked
        against the start as ``read_log`` checks them."""
        p = self.path
        start, source = ml._time_base(col, None)
        nav, json_recs, log_times, fixes = {}, {}, {}, None
        for topic in list(col.json):
            parts, lts = col.json.pop(topic)
            recs = ml._decode_json(p, topic, parts, lts)
            lt = np.array(lts, np.int64)
            log_times[topic] = lt
            if col.schema_name.get(topic) == ml._FIX_SCHEMA or topic == "/fix":
                t_abs = ml._fix_times(p, topic, recs, lt)
                if topic == "/fix":
                    fixes = ml._fixes(p, topic, recs, t_abs, start, lt)
                    continue
                t_s = None
            else:
                t_s = ml._relative_times(p, topic, recs, lt, start, source)
            if recs and all(k in recs[0] for k in ml._NAV_KEYS):
                try:
                    nav[topic] = ml._nav_from_records(recs, t_s)
                    continue
                except (KeyError, TypeError, ValueError) as e:
                    raise LogError(f"{p}: {topic}: a navigation record lacks a field or has a bad one "
                                   f"({type(e).__name__}: {e})") from None
            json_recs[topic] = recs
        imu = (None, None, None)
        if col.imu is not None and col.imu.n:
            t, th, dv, blk = col.imu.arrays()
            log_times[col.imu_topic] = blk[:, 0].copy()
            d_ns = blk[:, 0] - (start + blk[:, 1] + blk[:, 2])
            bad = np.abs(d_ns) > ml.TIME_TOL_NS
            if bad.any():
                ml._check_offsets(p, f"{col.imu_topic} t0_ns", d_ns, bad,
                                  lambda i: f"block {i + 1} on {col.imu_topic} (log time {blk[i, 0]} ns): t0_ns "
                                            f"{blk[i, 1]} + t_off_ns[0] {blk[i, 2]} puts its first sample at "
                                            f"{start + blk[i, 1] + blk[i, 2]} ns (start {start} ns + those)", source)
            keep = (t > rng[0] - start) & (t <= rng[1] - start)
            if not keep.all():
                t, th, dv = t[keep], th[keep], dv[keep]
            imu = (t, th, dv) if len(t) else (None, None, None)
        return VoyageLog(p, start, col.metadata, nav, fixes, *imu, json_recs, col.warnings, source, log_times)


__all__ = ["IndexedLog"]
