"""Voyage logs in MCAP: the project's topics, schemas, writer and reader.

Topics
------
``/truth/nav``, ``/ins/nav``, ``/solution/nav``
    JSON, schema ``ins_fg.NavSolution``: ``t_s`` (s since voyage start), ``lat_deg``,
    ``lon_deg``, ``height_m``, ``vel_ned_mps`` [3], ``rpy_deg`` [3] (roll, pitch, true heading).
``/fix``
    JSON, schema ``foxglove.LocationFix`` (opens on Foxglove's map). ``position_covariance`` is
    the fix's own covariance, row-major ENU in m^2 (Foxglove's convention), type 2 (diagonal known).
``/truth/fix``
    JSON, schema ``ins_fg.FixTruth``: ``t_s``, ``outlier`` (bool), ``error_ned_m`` [3].
``/imu``
    Binary, schema ``ins_fg.ImuBlock`` (message encoding ``ins_fg.imu_block.v1``), one message
    per block of samples; see :func:`encode_imu_block`. A 24 h, 100 Hz log is about 210 MB
    before compression.
``/log``, ``/heading``, ``/depth``
    JSON: ``ins_fg.LogSpeed``, ``ins_fg.Heading``, ``ins_fg.Depth``.
``/sounder``, ``/rot``, ``/log/em``, ``/log/doppler``
    JSON, imported logs only (docs/nmea.md): ``ins_fg.Sounder`` (echo-sounder water depth below
    the transducer), ``ins_fg.RateOfTurn``, ``ins_fg.LogSpeed``.
``/imu/table``, ``/truth/table``
    JSON, schema ``ins_fg.TableAngles`` (strapdown with rotation modulation): ``t_s``, ``mode``,
    ``angles_deg`` [1 or 2], the rotation table's encoder readings and true gimbal angles;
    ``C_bs = rot_z(alpha)`` or ``rot_z(alpha) @ rot_x(beta)`` (:func:`ins_fg.modulation.C_bs_from_table`).

Every JSON topic's schema comes from the registry :data:`ins_fg.io.schemas.SCHEMAS`.
``/ins/state``
    JSON, schema ``ins_fg.InsState`` (platform INS types): ``t_s``, ``phi_ned_rad`` [3] (indicated
    level frame against the true one: vertical errors and azimuth error), ``psi_ned_rad`` [3]
    (true platform against the computer's model of it), ``wander_deg`` (level types),
    ``gyro_error_degph`` [3], ``accel_error_ug`` [3]; see docs/log_format.md.
``/ins/esg``, ``/truth/esg``
    JSON, schemas ``ins_fg.EsgReadout`` and ``ins_fg.EsgTruth`` (ESG INS): pick-off angles, spin
    axes in case axes, the indicated vertical, wander and sidereal angles; the true spin axes and
    drift. The ESG INS writes no ``/imu``. See docs/esg.md and docs/log_format.md.

Metadata record ``ins_fg.start`` (written first, so that a cut log keeps it): ``start_ns``,
``start_utc``. ``ins_fg.run`` (simulated logs, written at close): ``scenario_toml`` (the resolved
scenario, enough to re-run it), ``seed``, ``ins_fg_version``, ``truth_parameters_json`` (the
drawn sensor values), ``start_utc``, ``start_ns``.

Log times are integer nanoseconds: the voyage start epoch plus ``t_ns``, built from integers.
``/imu`` is kept in chunks of its own, so that :func:`read_log` can skip it by the chunk index.
Reading, and what a log written by another program must hold: docs/log_format.md.
"""
from __future__ import annotations

import json
import struct
import threading
from dataclasses import dataclass, field
from itertools import chain
from operator import itemgetter
from pathlib import Path
from typing import Iterator

import numpy as np
from numpy.lib.mixins import NDArrayOperatorsMixin
from numpy.typing import NDArray

try:
    from orjson import loads as _json_loads
except ImportError:  # pragma: no cover - orjson is a dependency; the standard library is slower
    _json_loads = json.loads

from ..errors import LogError
from .atomic import atomic_open
from .records import RecordTable
from .schemas import schema
from .utc import utc_iso

IMU_SCHEMA_TEXT = b"""ins_fg.ImuBlock v1 (little-endian)
header: magic 4s 'IFGI' | version u16 | n u16 | reserved u32 | t0_ns i64 | q_dtheta_rad f64 | q_dv_mps f64
t_off_ns: i32[n]  sample end time = t0_ns + t_off_ns[i] (ns since voyage start)
dtheta:   i32[n,3] counts; dtheta_rad = counts * q_dtheta_rad (sensor axes)
dv:       i32[n,3] counts; dv_mps = counts * q_dv_mps (sensor axes)
Counts carry their rounding remainder, so sums over any span are exact to one count.
"""
_IMU_HDR = struct.Struct("<4sHHIqdd")
_IMU_HDR_DTYPE = np.dtype([("magic", "S4"), ("version", "<u2"), ("n", "<u2"), ("reserved", "<u4"), ("t0_ns", "<i8"),
                           ("q_dtheta_rad", "<f8"), ("q_dv_mps", "<f8")])
Q_DTHETA_RAD = 1e-10
Q_DV_MPS = 1e-8
#: the metadata record :class:`LogWriter` writes first: ``start_ns`` (Unix ns) and ``start_utc``
START_RECORD = "ins_fg.start"
CHUNK_SIZE_BYTES = 1024 * 1024
#: a run of /imu (or of other) messages at least this long ends its chunk when the kind changes
CHUNK_SPLIT_MIN_BYTES = 8 * 1024


def encode_imu_block(t_ns: NDArray, dtheta_counts: NDArray, dv_counts: NDArray,
                     q_dtheta_rad: float = Q_DTHETA_RAD, q_dv_mps: float = Q_DV_MPS) -> bytes:
    """Pack one block of IMU samples (at most 65535) into an ``ins_fg.ImuBlock`` message."""
    n = len(t_ns)
    t0 = int(t_ns[0])
    off = np.asarray(t_ns, np.int64) - t0
    if n > 65535 or off.max(initial=0) > 2**31 - 1:
        raise ValueError("IMU block too long: at most 65535 samples spanning < 2.1 s")
    return (_IMU_HDR.pack(b"IFGI", 1, n, 0, t0, q_dtheta_rad, q_dv_mps) + off.astype("<i4").tobytes()
            + np.asarray(dtheta_counts, "<i4").tobytes() + np.asarray(dv_counts, "<i4").tobytes())


def decode_imu_block(data: bytes) -> tuple[NDArray, NDArray, NDArray]:
    """Unpack an ``ins_fg.ImuBlock``: ``t_ns`` (n,), ``dtheta_rad`` (n, 3), ``dv_mps`` (n, 3).

    Raises
    ------
    LogError
        On a bad magic, version or length.
    """
    if len(data) < _IMU_HDR.size:
        raise LogError(f"IMU block of {len(data)} bytes is shorter than its header")
    magic, ver, n, _, t0, qt, qv = _IMU_HDR.unpack_from(data)
    if magic != b"IFGI" or ver != 1:
        raise LogError(f"IMU block has magic {magic!r} version {ver}; expected b'IFGI' version 1")
    need = _IMU_HDR.size + 4 * n * 7
    if len(data) != need:
        raise LogError(f"IMU block of {n} samples should be {need} bytes, got {len(data)}")
    o = _IMU_HDR.size
    off = np.frombuffer(data, "<i4", n, o)
    dth = np.frombuffer(data, "<i4", 3 * n, o + 4 * n).reshape(n, 3)
    dv = np.frombuffer(data, "<i4", 3 * n, o + 16 * n).reshape(n, 3)
    return t0 + off.astype(np.int64), dth * qt, dv * qv


def _encode_counts(x: NDArray, q: float, residual: NDArray) -> NDArray:
    """Counts of ``x / q`` rounded to the nearest, the remainder carried in ``residual`` (in
    place), one sample after the other (numba)."""
    return _encode_kernel()(x, q, residual)


_KERNEL: list = []


def _encode_kernel():
    if not _KERNEL:
        import numba

        @numba.njit(cache=True)
        def kernel(x, q, residual):  # pragma: no cover - compiled
            out = np.empty(x.shape)
            for i in range(x.shape[0]):
                for j in range(3):
                    c = residual[j] + x[i, j] / q
                    k = np.floor(c + 0.5)
                    residual[j] = c - k
                    out[i, j] = k
            return out

        _KERNEL.append(kernel)
    return _KERNEL[0]


class CountEncoder:
    """Turns float increments into integer counts, carrying the remainder between samples."""

    def __init__(self, q: float) -> None:
        self.q = q
        self.residual = np.zeros(3)

    def encode(self, x: NDArray) -> NDArray:
        """Counts (n, 3) int32 for increments (n, 3); raises if a count overflows int32.

        Sample by sample (:func:`_encode_counts`), so that the counts do not depend on how a
        record is cut into calls: a voyage simulated in blocks of any length is the same."""
        counts = _encode_counts(np.ascontiguousarray(x, float), float(self.q), self.residual)
        if np.abs(counts).max(initial=0) >= 2**31 - 1:
            raise ValueError("IMU increment overflows the log encoding (rate too high for the sample interval)")
        return counts.astype(np.int32)


class LogWriter:
    """Writes a voyage log; the file appears only when the writer closes without error.

    Parameters
    ----------
    path : str or Path
        Output file. An existing file is replaced atomically at close, never half-written.
    start_ns : int
        Voyage start as Unix time, ns (log times are ``start_ns + t_ns``).
    """

    def __init__(self, path: str | Path, start_ns: int) -> None:
        from mcap.writer import CompressionType, Writer

        self.path = Path(path)
        self.start_ns = int(start_ns)
        self._cm = atomic_open(self.path, "wb")
        self._f = self._cm.__enter__()
        try:
            self._w = Writer(self._f, compression=CompressionType.ZSTD, chunk_size=CHUNK_SIZE_BYTES)
            self._w.start(profile="", library="ins_fg")
            # the time base first, so that a log cut anywhere keeps it (the other metadata comes at close)
            self._w.add_metadata(START_RECORD, {"start_ns": str(self.start_ns), "start_utc": utc_iso(self.start_ns)})
        except BaseException as e:  # e.g. a full disk: no temporary file is left behind
            self.abort(e)
            raise
        self._channels: dict[str, int] = {}
        self._schemas: dict[str, int] = {}
        self._seq: dict[str, int] = {}
        self._imu_run: bool | None = None  # whether the chunk in progress is /imu
        self._run_bytes = 0

    # --------------------------------------------------------------- channels
    def _channel(self, topic: str, schema_name: str) -> int:
        if topic in self._channels:
            return self._channels[topic]
        if schema_name not in self._schemas:
            if schema_name == "ins_fg.ImuBlock":
                sid = self._w.register_schema(schema_name, "ins_fg.imu_block.v1", IMU_SCHEMA_TEXT)
            else:
                try:
                    sch = schema(schema_name)
                except KeyError as e:
                    raise LogError(f"{self.path}: topic {topic}: {e.args[0]}") from None
                sid = self._w.register_schema(schema_name, "jsonschema", json.dumps(sch).encode())
            self._schemas[schema_name] = sid
        enc = "ins_fg.imu_block.v1" if schema_name == "ins_fg.ImuBlock" else "json"
        cid = self._w.register_channel(topic, enc, self._schemas[schema_name])
        self._channels[topic] = cid
        self._seq[topic] = 0
        return cid

    def _put(self, topic: str, schema: str, t_ns: int, data: bytes) -> None:
        # /imu blocks go into chunks of their own, so that a reader of the other topics skips
        # them by the chunk index without decompressing them (docs/log_format.md, "Chunks").
        # The chunk is ended before a new channel is registered, so that the channel record
        # lands in the chunk of its own messages.
        imu = schema == "ins_fg.ImuBlock"
        if imu != self._imu_run:
            if self._imu_run is not None and self._run_bytes >= CHUNK_SPLIT_MIN_BYTES:
                self._w.flush()
            self._imu_run, self._run_bytes = imu, 0
        self._run_bytes += len(data)
        cid = self._channel(topic, schema)
        lt = self.start_ns + int(t_ns)
        self._w.add_message(cid, log_time=lt, data=data, publish_time=lt, sequence=self._seq[topic])
        self._seq[topic] += 1

    # --------------------------------------------------------------- messages
    def write_json(self, topic: str, schema: str, t_ns: NDArray, records: list[dict]) -> None:
        """Write JSON records (one per time) on a topic."""
        for tn, rec in zip(t_ns, records):
            self._put(topic, schema, int(tn), json.dumps(rec, separators=(",", ":")).encode())

    def write_nav(self, topic: str, t_ns: NDArray, lat_deg: NDArray, lon_deg: NDArray, height_m: NDArray,
                  vel_ned_mps: NDArray, rpy_deg: NDArray, extra: dict[str, NDArray] | None = None) -> None:
        """Write ``ins_fg.NavSolution`` messages, vectorised over time."""
        t_s = np.asarray(t_ns, np.int64) / 1e9
        lat, lon, h = np.asarray(lat_deg).tolist(), np.asarray(lon_deg).tolist(), np.asarray(height_m).tolist()
        v, a = np.asarray(vel_ned_mps).tolist(), np.asarray(rpy_deg).tolist()
        ex = {k: np.asarray(x).tolist() for k, x in (extra or {}).items()}
        for i, tn in enumerate(t_ns):
            rec = {"t_s": t_s[i], "lat_deg": lat[i], "lon_deg": lon[i], "height_m": h[i],
                   "vel_ned_mps": v[i], "rpy_deg": a[i]}
            for k, x in ex.items():
                rec[k] = x[i]
            self._put(topic, "ins_fg.NavSolution", int(tn), json.dumps(rec, separators=(",", ":")).encode())

    def write_ins_state(self, t_ns: NDArray, fields: dict[str, NDArray], topic: str = "/ins/state") -> None:
        """Write ``ins_fg.InsState`` messages: one per time, each field an (n,) or (n, k) array."""
        t_s = np.asarray(t_ns, np.int64) / 1e9
        cols = {k: np.asarray(v).tolist() for k, v in fields.items() if k != "t_ns"}
        for i, tn in enumerate(t_ns):
            rec = {"t_s": t_s[i]}
            for k, x in cols.items():
                rec[k] = x[i]
            self._put(topic, "ins_fg.InsState", int(tn), json.dumps(rec, separators=(",", ":")).encode())

    def write_table(self, topic: str, t_ns: NDArray, mode: str, angles_deg: NDArray) -> None:
        """Write ``ins_fg.TableAngles`` messages: rotation-table gimbal angles (n, k), deg."""
        t_s = np.asarray(t_ns, np.int64) / 1e9
        a = np.asarray(angles_deg, float).tolist()
        for i, tn in enumerate(t_ns):
            rec = {"t_s": t_s[i], "mode": mode, "angles_deg": a[i]}
            self._put(topic, "ins_fg.TableAngles", int(tn), json.dumps(rec, separators=(",", ":")).encode())

    def write_fixes(self, topic: str, t_ns: NDArray, lat_deg: NDArray, lon_deg: NDArray, height_m: NDArray,
                    cov_enu_m2: NDArray, kind: list[str] | str) -> None:
        """Write ``foxglove.LocationFix`` messages; ``cov_enu_m2`` is (n, 3, 3) or (n, 9)."""
        cov = np.asarray(cov_enu_m2, float).reshape(len(t_ns), 9)
        kinds = [kind] * len(t_ns) if isinstance(kind, str) else list(kind)
        for i, tn in enumerate(t_ns):
            abs_ns = self.start_ns + int(tn)
            rec = {"timestamp": {"sec": abs_ns // 1_000_000_000, "nsec": abs_ns % 1_000_000_000},
                   "frame_id": kinds[i], "latitude": float(lat_deg[i]), "longitude": float(lon_deg[i]),
                   "altitude": float(height_m[i]), "position_covariance": cov[i].tolist(),
                   "position_covariance_type": 2}
            self._put(topic, "foxglove.LocationFix", int(tn), json.dumps(rec, separators=(",", ":")).encode())

    def write_imu(self, t_ns: NDArray, dtheta_counts: NDArray, dv_counts: NDArray, block: int | None = None) -> None:
        """Write IMU samples as ``ins_fg.ImuBlock`` messages of ``block`` samples (default: 1 s each)."""
        if block is None:
            dt_ns = int(t_ns[1] - t_ns[0]) if len(t_ns) > 1 else 1_000_000_000
            block = int(min(max(1, 1_000_000_000 // max(dt_ns, 1)), 65535))
        for k in range(0, len(t_ns), block):
            sl = slice(k, k + block)
            self._put("/imu", "ins_fg.ImuBlock", int(t_ns[sl][0]),
                      encode_imu_block(t_ns[sl], dtheta_counts[sl], dv_counts[sl]))

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        """Add an MCAP metadata record (string to string)."""
        self._w.add_metadata(name, {k: str(v) for k, v in data.items()})

    def close(self) -> None:
        """Finish the MCAP file and move it into place (on an error, discard it and raise)."""
        try:
            self._w.finish()
        except BaseException as e:
            self.abort(e)
            raise
        self._cm.__exit__(None, None, None)

    def abort(self, exc: BaseException) -> None:
        """Discard the partial file (the target is untouched); a second call does nothing."""
        if getattr(self, "_aborted", False):
            return
        self._aborted = True
        self._cm.__exit__(type(exc), exc, exc.__traceback__)

    def __enter__(self) -> "LogWriter":
        return self

    def __exit__(self, et, ev, tb) -> None:
        if et is None:
            self.close()
        else:
            self.abort(ev)


# ============================================================================ reading
#: metadata records whose ``start_ns`` is the voyage start (they must agree)
START_METADATA = ("ins_fg.run", "ins_fg.log", "ins_fg.start")
#: a relative time (``t_s``, an IMU block's ``t0_ns``) may differ from its log time by this much
TIME_TOL_NS = 1_000_000
#: a ``foxglove.LocationFix`` header timestamp may differ from its log time by this much
FIX_CLOCK_TOL_NS = 86_400 * 1_000_000_000

_MAGIC = b"\x89MCAP0\r\n"
_REC = struct.Struct("<BQ")          # opcode, record length
_MSG = struct.Struct("<HIQ")         # channel id, sequence, log time (publish time follows)
_MSG_HDR = 2 + 4 + 8 + 8
_CHUNK = struct.Struct("<QQQI")      # message start, end time, uncompressed size, uncompressed crc
#: a Message record's first 23 bytes: opcode, record length, channel id, sequence, log time
_MSG_REC_DTYPE = np.dtype({"names": ["opcode", "length", "channel_id", "sequence", "log_time"],
                           "formats": ["u1", "<u8", "<u2", "<u4", "<u8"], "offsets": [0, 1, 9, 11, 15], "itemsize": 23})
_MSG_REC_SPAN = np.arange(23)
_OP_SCHEMA, _OP_CHANNEL, _OP_MESSAGE, _OP_CHUNK, _OP_MSG_INDEX = 0x03, 0x04, 0x05, 0x06, 0x07
_OP_FOOTER, _OP_METADATA, _OP_DATA_END = 0x02, 0x0C, 0x0F
_IMU_ENCODING = "ins_fg.imu_block.v1"
_FIX_SCHEMA = "foxglove.LocationFix"


@dataclass
class NavSeries:
    """A navigation-solution topic as arrays (n samples)."""

    t_s: NDArray
    lat_deg: NDArray
    lon_deg: NDArray
    height_m: NDArray
    vel_ned_mps: NDArray
    rpy_deg: NDArray
    extra: dict[str, NDArray] = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.t_s)


@dataclass
class VoyageLog:
    """Everything read from a voyage log, as arrays. IMU samples are kept as decoded increments.

    Every time is on one base: ``start_ns`` (Unix ns). ``t_s`` fields, ``fixes["t_s"]`` and
    ``imu_t_ns`` are relative to it (s or ns); ``log_time_ns`` holds each topic's MCAP log
    times (Unix ns; for ``/imu`` one per block). ``imu_dtheta_rad`` and ``imu_dv_mps`` are
    float64 (n, 3), or with ``read_log(..., compact_imu=True)`` :class:`QuantizedArray` (the
    log's int32 counts, read as the same float64 values). ``start_source`` says where ``start_ns`` came
    from: a metadata record's name (``ins_fg.run``, ``ins_fg.log``, ``ins_fg.start``),
    ``"argument"`` (the ``start_ns`` given to :func:`read_log`),
    ``"earliest log time"`` (with a warning) or ``"none"`` (no start and no message).
    ``json_topics`` holds the JSON topics not read as arrays, each a :class:`RecordTable` (the
    records as columns, read as a sequence of dicts; code that builds a log by hand may put
    plain lists of dicts there).
    """

    path: Path
    start_ns: int
    metadata: dict[str, dict[str, str]]
    nav: dict[str, NavSeries]
    fixes: dict[str, NDArray] | None
    imu_t_ns: NDArray | None
    imu_dtheta_rad: NDArray | None
    imu_dv_mps: NDArray | None
    json_topics: dict[str, RecordTable]
    warnings: list[str]
    start_source: str = "none"
    log_time_ns: dict[str, NDArray] = field(default_factory=dict)


SUM_SPAN = 1 << 20
"""Rows a :meth:`QuantizedArray.sum` over rows adds at a time."""


class QuantizedArray(NDArrayOperatorsMixin):
    """IMU increments held at the log's own precision: int32 counts (n, 3) times a quantum.

    ``read_log(..., compact_imu=True)`` puts these in :attr:`VoyageLog.imu_dtheta_rad` and
    ``imu_dv_mps``: 12 bytes a sample instead of 24 (the ``ins_fg.ImuBlock`` encoding holds
    counts, docs/log_format.md). It reads like the float64 array it stands for: indexing, numpy
    functions and arithmetic give ``counts * q`` as float64, exactly the values the float decode
    gives (the same product), so a slice ``x[a:b]`` costs only that slice. :meth:`rows` and
    :meth:`take` give compact views and subsets instead.

    ``row_index``, ``row_factor`` (optional): rows whose value is further multiplied by a factor
    (:func:`ins_fg.smoothing.raw_imu.prepare` scales the sample after a gap to cover it), applied
    to whatever is read, in the order ``counts * q * factor``.
    """

    __slots__ = ("counts", "q", "row_index", "row_factor")

    def __init__(self, counts: NDArray, q: float, row_index: NDArray | None = None,
                 row_factor: NDArray | None = None) -> None:
        self.counts = counts
        self.q = float(q)
        self.row_index = None if row_index is None else np.asarray(row_index, np.int64)
        self.row_factor = None if row_factor is None else np.asarray(row_factor, float)

    # --------------------------------------------------------------- array protocol
    @property
    def shape(self) -> tuple:
        return self.counts.shape

    @property
    def ndim(self) -> int:
        return self.counts.ndim

    @property
    def dtype(self) -> np.dtype:
        return np.dtype(float)

    @property
    def size(self) -> int:
        return self.counts.size

    def __len__(self) -> int:
        return len(self.counts)

    def __repr__(self) -> str:
        return f"QuantizedArray(shape={self.shape}, q={self.q:g})"

    def __getitem__(self, idx) -> NDArray:
        out = np.multiply(self.counts[idx], self.q)
        ri = self.row_index
        if ri is None or not len(ri):
            return out
        first = idx[0] if isinstance(idx, tuple) else idx
        n = len(self.counts)
        if isinstance(first, slice):
            a, b, step = first.indices(n)
            if step == 1:  # the usual case: a span of rows
                lo, hi = np.searchsorted(ri, [a, max(a, b)])
                if hi > lo:
                    out[ri[lo:hi] - a] *= self.row_factor[lo:hi].reshape((-1,) + (1,) * (out.ndim - 1))
                return out
            rows = np.arange(a, b, step)
        else:
            rows = np.arange(n)[first]
        if np.ndim(rows) == 0:
            j = int(np.searchsorted(ri, rows))
            return out * self.row_factor[j] if j < len(ri) and ri[j] == rows else out
        pos = np.minimum(np.searchsorted(ri, rows), len(ri) - 1)
        hit = ri[pos] == rows
        if hit.any():
            out[hit] *= self.row_factor[pos[hit]].reshape((-1,) + (1,) * (out.ndim - 1))
        return out

    def __array__(self, dtype=None, copy=None) -> NDArray:
        out = self[:]
        return out if dtype is None else out.astype(dtype, copy=False)

    def __array_ufunc__(self, ufunc, method, *inputs, **kwargs):
        inputs = tuple(np.asarray(x) if isinstance(x, QuantizedArray) else x for x in inputs)
        if "out" in kwargs:
            kwargs["out"] = tuple(np.asarray(x) if isinstance(x, QuantizedArray) else x for x in kwargs["out"])
        return getattr(ufunc, method)(*inputs, **kwargs)

    def __array_function__(self, func, types, args, kwargs):
        def conv(a):
            if isinstance(a, QuantizedArray):
                return np.asarray(a)
            if isinstance(a, (list, tuple)):
                return type(a)(conv(x) for x in a)
            return a

        return func(*conv(args), **{k: conv(v) for k, v in kwargs.items()})

    # --------------------------------------------------------------- ndarray methods in use
    def astype(self, dtype, copy: bool = True) -> NDArray:
        return np.asarray(self).astype(dtype, copy=False)

    def copy(self) -> NDArray:
        return np.asarray(self)

    def sum(self, axis=None, **kw):
        if axis == 0 and not kw and self.ndim == 2:  # a span at a time: no full float64 copy
            out = np.zeros(self.shape[1])
            for a in range(0, len(self), SUM_SPAN):
                out += self[a:a + SUM_SPAN].sum(axis=0)
            return out
        return np.asarray(self).sum(axis=axis, **kw)

    def mean(self, axis=None, **kw):
        return np.asarray(self).mean(axis=axis, **kw)

    def __iter__(self):
        return iter(np.asarray(self))

    # --------------------------------------------------------------- compact views
    def rows(self, a: int | None, b: int | None) -> "QuantizedArray":
        """Rows ``[a, b)`` as a compact view (the row factors follow)."""
        a, b, _ = slice(a, b).indices(len(self.counts))
        b = max(a, b)
        ri = rf = None
        if self.row_index is not None:
            m = (self.row_index >= a) & (self.row_index < b)
            ri, rf = self.row_index[m] - a, self.row_factor[m]
        return QuantizedArray(self.counts[a:b], self.q, ri, rf)

    def take(self, keep: NDArray) -> "QuantizedArray":
        """The rows where the boolean mask ``keep`` is True, compact (a copy of their counts)."""
        keep = np.asarray(keep, bool)
        ri = rf = None
        if self.row_index is not None:
            m = keep[self.row_index]
            new = np.cumsum(keep) - 1
            ri, rf = new[self.row_index[m]], self.row_factor[m]
        return QuantizedArray(self.counts[keep], self.q, ri, rf)

    def with_row_factors(self, index: NDArray, factor: NDArray) -> "QuantizedArray":
        """The same counts, rows ``index`` (increasing) multiplied by ``factor`` when read."""
        if self.row_index is not None and len(self.row_index):
            raise ValueError("QuantizedArray: row factors are set already")
        return QuantizedArray(self.counts, self.q, index, factor)

    @property
    def nbytes(self) -> int:
        """Bytes held (the counts)."""
        return self.counts.nbytes


def imu_rows(x, a: int | None, b: int | None):
    """Rows ``[a, b)`` of an increment array: a view of an ndarray, a compact view of a
    :class:`QuantizedArray`."""
    return x.rows(a, b) if isinstance(x, QuantizedArray) else x[a:b]


def _column(recs: list[dict], key: str) -> NDArray:
    """One field of every record as a float array: (n,) for numbers, (n, k) for lists of k."""
    first = recs[0][key]
    get = itemgetter(key)
    if isinstance(first, list):
        vals = list(map(get, recs))
        k = len(first)
        if any(len(v) != k for v in vals):
            raise ValueError(f"{key!r} holds lists of different lengths")
        return np.fromiter(chain.from_iterable(vals), float, k * len(vals)).reshape(len(vals), k)
    return np.fromiter(map(get, recs), float, len(recs))


def _nav_from_records(recs: list[dict], t_s: NDArray | None = None) -> NavSeries:
    keys = ["t_s", "lat_deg", "lon_deg", "height_m", "vel_ned_mps", "rpy_deg"]
    arr = {k: _column(recs, k) for k in keys if not (k == "t_s" and t_s is not None)}
    if t_s is not None:
        arr["t_s"] = t_s
    extra = {k: _column(recs, k) for k in recs[0] if k not in keys}
    return NavSeries(**arr, extra=extra)


class _ChunkError(Exception):
    """A chunk that cannot be used (bad compression, size or CRC); the reader skips it."""


class _Truncated(Exception):
    """The file ends inside a record (or before its footer)."""


class _ImuSink:
    """``/imu`` blocks decoded straight into preallocated arrays (grown geometrically)."""

    def __init__(self, blocks_hint: int, samples_hint: int = 0, compact: bool = False) -> None:
        self.blocks_hint = max(int(blocks_hint), 0)
        self.samples_hint = max(int(samples_hint), 0)  # a first guess where the block count is unknown
        self.n = 0
        self.nb = 0
        self.t_ns = self.dtheta = self.dv = None
        self.blk = np.empty((max(self.blocks_hint, 64), 3), np.int64)  # log time, t0_ns, t_off_ns[0]
        # compact: the counts are kept (int32) with the quanta of the first block; a block with
        # other quanta turns the sink back to float64 increments
        self.compact = bool(compact)
        self.q = None

    def _grow(self, need: int, per_block: int) -> None:
        if self.t_ns is None:
            cap = max(need, per_block * self.blocks_hint if self.blocks_hint else self.samples_hint)
        else:
            cap = max(need, 2 * len(self.t_ns))
        kind = np.int32 if self.compact else float
        t, th, dv = np.empty(cap, np.int64), np.empty((cap, 3), kind), np.empty((cap, 3), kind)
        if self.t_ns is not None:
            t[: self.n], th[: self.n], dv[: self.n] = self.t_ns[: self.n], self.dtheta[: self.n], self.dv[: self.n]
        self.t_ns, self.dtheta, self.dv = t, th, dv

    def _quanta(self, qt, qv) -> bool:
        """Whether blocks of quanta ``qt``, ``qv`` (scalars or arrays) go in as counts; a block
        whose quanta differ from the first block's ends the compact storage."""
        if not self.compact:
            return False
        if self.q is None:
            self.q = (float(np.ravel(qt)[0]), float(np.ravel(qv)[0]))
        if np.all(np.asarray(qt) == self.q[0]) and np.all(np.asarray(qv) == self.q[1]):
            return True
        n = self.n
        if self.t_ns is not None:  # to float64 increments, as the float decode gives them
            th, dv = np.empty((len(self.t_ns), 3)), np.empty((len(self.t_ns), 3))
            np.multiply(self.dtheta[:n], self.q[0], out=th[:n])
            np.multiply(self.dv[:n], self.q[1], out=dv[:n])
            self.dtheta, self.dv = th, dv
        self.compact = False
        return False

    def add(self, buf, a: int, b: int, log_time: int) -> None:
        """Decode the block ``buf[a:b]``; raises LogError on a bad block (caller names it)."""
        size = b - a
        if size < _IMU_HDR.size:
            raise LogError(f"IMU block of {size} bytes is shorter than its header")
        magic, ver, n, _, t0, qt, qv = _IMU_HDR.unpack_from(buf, a)
        if magic != b"IFGI" or ver != 1:
            raise LogError(f"IMU block has magic {magic!r} version {ver}; expected b'IFGI' version 1")
        if size != _IMU_HDR.size + 28 * n:
            raise LogError(f"IMU block of {n} samples should be {_IMU_HDR.size + 28 * n} bytes, got {size}")
        if n == 0:
            raise LogError("IMU block holds no samples")
        k = self.n
        if self.t_ns is None or k + n > len(self.t_ns):
            self._grow(k + n, n)
        o = a + _IMU_HDR.size
        off = np.frombuffer(buf, "<i4", n, o)
        t = self.t_ns[k:k + n]
        t[:] = off
        t += t0
        if self._quanta(qt, qv):
            self.dtheta[k:k + n] = np.frombuffer(buf, "<i4", 3 * n, o + 4 * n).reshape(n, 3)
            self.dv[k:k + n] = np.frombuffer(buf, "<i4", 3 * n, o + 16 * n).reshape(n, 3)
        else:
            np.multiply(np.frombuffer(buf, "<i4", 3 * n, o + 4 * n).reshape(n, 3), qt, out=self.dtheta[k:k + n])
            np.multiply(np.frombuffer(buf, "<i4", 3 * n, o + 16 * n).reshape(n, 3), qv, out=self.dv[k:k + n])
        if self.nb == len(self.blk):
            self.blk = np.concatenate([self.blk, np.empty_like(self.blk)])
        self.blk[self.nb] = (log_time, t0, int(off[0]))
        self.n += n
        self.nb += 1

    def add_run(self, buf, starts: NDArray, ends: NDArray, log_times: NDArray) -> bool:
        """Decode equally spaced blocks of one size (a chunk of /imu as the writer lays it out)
        with strided views of ``buf``, a few array operations for them all. Returns False,
        having decoded nothing, when the blocks are not laid out so (the caller goes block by
        block, which also names a bad block)."""
        m = len(starts)
        size = int(ends[0] - starts[0])
        if m < 2 or size < _IMU_HDR.size or np.any(ends - starts != size):
            return False
        stride = int(starts[1] - starts[0])
        if np.any(np.diff(starts) != stride) or stride < size:
            return False
        a = int(starts[0])
        hdr = np.ndarray((m,), _IMU_HDR_DTYPE, buffer=buf, offset=a, strides=(stride,))
        n = int(hdr["n"][0])
        if (n == 0 or size != _IMU_HDR.size + 28 * n or np.any(hdr["magic"] != b"IFGI") or np.any(hdr["version"] != 1)
                or np.any(hdr["n"] != n)):
            return False
        k, mn = self.n, m * n
        if self.t_ns is None or k + mn > len(self.t_ns):
            self._grow(k + mn, n)
        o = a + _IMU_HDR.size
        off = np.ndarray((m, n), "<i4", buffer=buf, offset=o, strides=(stride, 4))
        dth = np.ndarray((m, n, 3), "<i4", buffer=buf, offset=o + 4 * n, strides=(stride, 12, 4))
        dv = np.ndarray((m, n, 3), "<i4", buffer=buf, offset=o + 16 * n, strides=(stride, 12, 4))
        t0 = hdr["t0_ns"].astype(np.int64)
        np.add(off, t0[:, None], out=self.t_ns[k:k + mn].reshape(m, n))
        if self._quanta(hdr["q_dtheta_rad"], hdr["q_dv_mps"]):
            self.dtheta[k:k + mn].reshape(m, n, 3)[:] = dth
            self.dv[k:k + mn].reshape(m, n, 3)[:] = dv
        else:
            np.multiply(dth, hdr["q_dtheta_rad"][:, None, None], out=self.dtheta[k:k + mn].reshape(m, n, 3))
            np.multiply(dv, hdr["q_dv_mps"][:, None, None], out=self.dv[k:k + mn].reshape(m, n, 3))
        while self.nb + m > len(self.blk):
            self.blk = np.concatenate([self.blk, np.empty_like(self.blk)])
        self.blk[self.nb:self.nb + m] = np.stack([log_times, t0, off[:, 0].astype(np.int64)], axis=1)
        self.n += mn
        self.nb += m
        return True

    def arrays(self) -> tuple[NDArray, NDArray, NDArray, NDArray]:
        """``t_ns``, the angle and velocity increments (float64, or :class:`QuantizedArray` in
        compact storage) and the block table, views of the preallocated arrays (their unused
        tail was never written, so it is not resident)."""
        n = self.n
        t, th, dv = self.t_ns[:n], self.dtheta[:n], self.dv[:n]
        if self.compact:
            th, dv = QuantizedArray(th, self.q[0]), QuantizedArray(dv, self.q[1])
        return t, th, dv, self.blk[: self.nb]


class _Collector:
    """Gathers the messages of the channels asked for: JSON as raw bytes, /imu into arrays."""

    def __init__(self, path: Path, topics, with_imu: bool, time_range: tuple[int, int] | None = None,
                 compact_imu: bool = False) -> None:
        self.path = path
        self.compact_imu = compact_imu
        self.topics = None if topics is None else set(topics)
        # (lo, hi) MCAP log times (Unix ns) of the messages read: JSON in [lo, hi], /imu blocks
        # in [lo - IMU_RANGE_MARGIN_NS, hi] (a block's log time is its first sample's)
        self.time_range = time_range
        self.with_imu = with_imu
        self.schemas: dict[int, tuple[str, str]] = {}   # id -> (name, encoding)
        self.channels: dict[int, tuple[str, str, int]] = {}  # id -> (topic, message encoding, schema id)
        self.kind: dict[int, str | None] = {}           # id -> "json", "imu" or None (not read)
        self.metadata: dict[str, dict[str, str]] = {}
        self.json: dict[str, tuple[list[bytes], list[int]]] = {}
        # long navigation topics, decoded NAV_BATCH messages at a time as they arrive:
        # topic -> [(first message index, NavSeries or the LogError its decoding raised, log times)]
        self.nav_batches: dict[str, list] = {}
        # the other long JSON topics, likewise NAV_BATCH messages at a time, into columns:
        # topic -> [(first message index, RecordTable or the LogError its decoding raised, log times)]
        self.json_tables: dict[str, list] = {}
        self.nav_like: dict[str, bool] = {}
        self.schema_name: dict[str, str] = {}
        self.imu_blocks_hint = 0
        self.imu_samples_hint = 0
        self.imu: _ImuSink | None = None
        self.imu_topic = None
        self.count: dict[str, int] = {}
        self.earliest: int | None = None
        self.last_good = "none (no message could be read)"
        self.warnings: list[str] = []
        self.resolve = None  # streaming: reads the Schema and Channel records of skipped chunks
        self.bad_chunks: list[str] = []
        self.summary_note = ""  # why the summary was not used, where it is damaged

    # ------------------------------------------------------------------ channels
    def add_schema(self, sid: int, name: str, encoding: str) -> None:
        self.schemas[sid] = (name, encoding)

    def add_channel(self, cid: int, topic: str, encoding: str, schema_id: int) -> None:
        self.channels[cid] = (topic, encoding, schema_id)
        kind = None
        if self.topics is None or topic in self.topics:
            # one topic on several channels (a logger restart, a double subscription) is read as
            # one; on channels of different encodings it cannot be
            other = next(((c, e) for c, (t, e, _) in self.channels.items() if t == topic and e != encoding), None)
            if other is not None:
                raise LogError(f"{self.path}: topic {topic} is on channels {other[0]} ({other[1]}) and {cid} "
                               f"({encoding}) of different message encodings; one topic holds one kind of message")
            if encoding == "json":
                kind = "json"
            elif encoding == _IMU_ENCODING and self.with_imu:
                kind = "imu"
        self.kind[cid] = kind

    def wanted(self, cids) -> bool:
        """Whether a chunk holding these channel ids can hold a message we read."""
        return any(self.kind.get(c, "unknown") is not None for c in cids)

    # ------------------------------------------------------------------ messages
    def in_range(self, kind: str, lt):
        """Whether log time(s) ``lt`` of a message of ``kind`` fall in :attr:`time_range`."""
        lo, hi = self.time_range
        if kind == "imu":
            lo -= IMU_RANGE_MARGIN_NS
        return (lt >= lo) & (lt <= hi)

    def message(self, cid: int, log_time: int, buf, a: int, b: int) -> None:
        if self.earliest is None or log_time < self.earliest:
            self.earliest = log_time
        kind = self.kind.get(cid, "unknown")
        if kind == "unknown":
            if self.resolve is not None:
                self.resolve()  # its Channel record may sit in a chunk that was skipped
            if cid not in self.kind:
                if not self.bad_chunks:
                    raise LogError(f"{self.path}: a message at log time {log_time} ns is on channel id {cid}, "
                                   f"which no Channel record defines")
                # its Channel record was in a corrupt chunk: its topic is unknown, so skip it
                self.kind[cid] = None
                self.warnings.append(f"{self.path}: messages on channel id {cid} (first at log time {log_time} ns) "
                                     f"are skipped: its Channel record was in a corrupt chunk ({self.bad_chunks[0]})")
                return
            kind = self.kind[cid]
        if kind is None:
            return
        topic = self.channels[cid][0]
        if self.time_range is not None and not self.in_range(kind, log_time):
            self.count[topic] = self.count.get(topic, 0) + 1
            return
        k = self.count.get(topic, 0) + 1
        self.count[topic] = k
        if kind == "json":
            slot = self._json_slot(cid, topic)
            slot[0].append(buf[a:b])
            slot[1].append(log_time)
            if len(slot[0]) > NAV_BATCH:
                self._decode_nav(topic)
        else:
            self._imu_sink(topic)
            try:
                self.imu.add(buf, a, b, log_time)
            except LogError as e:
                raise LogError(f"{self.path}: message {k} on {topic} at log time {log_time} ns: {e}") from None
        self.last_good = f"message {k} on {topic} at log time {log_time} ns"

    def _json_slot(self, cid: int, topic: str) -> tuple[list, list]:
        """The (payloads, log times) lists of a JSON topic, made on its first message."""
        slot = self.json.get(topic)
        if slot is None:
            slot = self.json[topic] = ([], [])
            self.schema_name[topic] = self.schemas.get(self.channels[cid][2], ("", ""))[0]
        return slot

    def _decode_nav(self, topic: str) -> None:
        """Decode a long JSON topic's messages :data:`NAV_BATCH` at a time as they arrive, so that
        a month of 1 Hz records is never held as millions of raw messages or dicts: a navigation
        topic into :class:`NavSeries` columns, any other into a :class:`RecordTable`. Their times
        are checked against the start at the end (:func:`_nav_batched`, :func:`_table_topic`),
        and so is any error a batch raised, in the order the topic's messages come."""
        parts, lts = self.json[topic]
        like = self.nav_like.get(topic)
        if like is None:  # asked once, while parts[0] is still the topic's first message
            like = self.nav_like[topic] = (topic != "/fix" and self.schema_name.get(topic) != _FIX_SCHEMA
                                           and _looks_like_nav(parts[0]))
        if not like:
            done = self.json_tables.setdefault(topic, [])
            while len(parts) > NAV_BATCH:
                i0 = done[-1][0] + NAV_BATCH if done else 0
                sub, lt = parts[:NAV_BATCH], lts[:NAV_BATCH]
                del parts[:NAV_BATCH], lts[:NAV_BATCH]
                try:
                    tab = RecordTable.from_records(_decode_json(self.path, topic, sub, lt, offset=i0))
                except LogError as e:
                    tab = e
                done.append((i0, tab, np.array(lt, np.int64)))
            return
        done = self.nav_batches.setdefault(topic, [])
        while len(parts) > NAV_BATCH:
            i0 = done[-1][0] + NAV_BATCH if done else 0
            sub, lt = parts[:NAV_BATCH], lts[:NAV_BATCH]
            del parts[:NAV_BATCH], lts[:NAV_BATCH]
            try:
                ns = _nav_batch(self.path, topic, sub, lt, i0)
            except LogError as e:
                ns = e
            done.append((i0, ns, np.array(lt, np.int64)))

    def _imu_sink(self, topic: str) -> None:
        """Make the IMU sink on the first block; refuse blocks on a second topic. A time range
        reads a part of the record: the whole file's counts are no guide, the arrays grow."""
        if self.imu is None:
            hints = (0, 0) if self.time_range is not None else (self.imu_blocks_hint, self.imu_samples_hint)
            self.imu, self.imu_topic = _ImuSink(*hints, compact=self.compact_imu), topic
        elif topic != self.imu_topic:
            raise LogError(f"{self.path}: IMU blocks on two topics ({self.imu_topic} and {topic}); "
                           f"read one of them with topics=[...]")

    def batch(self, cid: int, log_times: NDArray, buf, starts: NDArray, ends: NDArray) -> None:
        """The messages of one channel in one chunk, located by its message index (file order)."""
        kind = self.kind.get(cid)
        if kind is None or not len(starts):
            return
        topic = self.channels[cid][0]
        if self.time_range is not None:
            keep = self.in_range(kind, log_times)
            if not keep.all():
                self.count[topic] = self.count.get(topic, 0) + int((~keep).sum())
                log_times, starts, ends = log_times[keep], starts[keep], ends[keep]
                if not len(starts):
                    return
        k0 = self.count.get(topic, 0)
        m = len(starts)
        lts = log_times.tolist()
        if kind == "json":
            slot = self._json_slot(cid, topic)
            slot[0].extend([buf[a:b] for a, b in zip(starts.tolist(), ends.tolist())])
            slot[1].extend(lts)
            if len(slot[0]) > NAV_BATCH:
                self._decode_nav(topic)
        else:
            self._imu_sink(topic)
            if self.imu.add_run(buf, starts, ends, log_times):
                self.count[topic] = k0 + m
                self.last_good = f"message {k0 + m} on {topic} at log time {lts[-1]} ns"
                return
            add = self.imu.add
            for j, (a, b) in enumerate(zip(starts.tolist(), ends.tolist())):
                try:
                    add(buf, a, b, lts[j])
                except LogError as e:
                    raise LogError(f"{self.path}: message {k0 + j + 1} on {topic} at log time {lts[j]} ns: {e}") from None
        self.count[topic] = k0 + m
        self.last_good = f"message {k0 + m} on {topic} at log time {lts[-1]} ns"

    def record(self, op: int, buf, s: int, e: int) -> None:
        """One record (not a chunk) found at top level or inside a chunk."""
        from io import BytesIO

        from mcap.data_stream import ReadDataStream
        from mcap.records import Channel, Metadata, Schema

        if op == _OP_MESSAGE:
            cid, _, lt = _MSG.unpack_from(buf, s)
            self.message(cid, lt, buf, s + _MSG_HDR, e)
        elif op in (_OP_SCHEMA, _OP_CHANNEL, _OP_METADATA):
            rec = {_OP_SCHEMA: Schema, _OP_CHANNEL: Channel, _OP_METADATA: Metadata}[op].read(
                ReadDataStream(BytesIO(bytes(buf[s:e]))))
            if op == _OP_SCHEMA:
                self.add_schema(rec.id, rec.name, rec.encoding)
            elif op == _OP_CHANNEL:
                self.add_channel(rec.id, rec.topic, rec.message_encoding, rec.schema_id)
            else:
                self.metadata[rec.name] = dict(rec.metadata)

    def chunk(self, body, where: str, index: dict[int, NDArray] | None = None) -> None:
        """Decompress a Chunk record's content and read its records; a bad chunk is skipped
        with a warning (its length field was good, so the records after it are still found).

        ``index`` (channel id to its message index, (m, 2) log time and offset) locates the
        messages of the channels asked for without walking the chunk's records; it is used only
        if every entry points at a message record of its channel with its log time."""
        from mcap.exceptions import McapError

        try:
            buf = _chunk_data(body)
            if index is not None:
                located = _locate(buf, index)
                topics = [self.channels[cid][0] for cid, *_ in located or ()]
                if located is not None and len(set(topics)) == len(topics):  # else walk: file order across channels
                    for cid, lt, a, b in located:
                        self.batch(cid, lt, buf, a, b)
                    return
            o, n = 0, len(buf)
            rec, msg = _REC.unpack_from, _MSG.unpack_from
            while o < n:
                if o + 9 > n:
                    raise _ChunkError(f"a record header at byte {o} runs past the chunk's end")
                op, ln = rec(buf, o)
                s = o + 9
                o = s + ln
                if o > n:
                    raise _ChunkError(f"a record of {ln} bytes at byte {s - 9} runs past the chunk's end")
                if op == _OP_MESSAGE:
                    cid, _, lt = msg(buf, s)
                    self.message(cid, lt, buf, s + _MSG_HDR, o)
                elif op in (_OP_SCHEMA, _OP_CHANNEL):
                    self.record(op, buf, s, o)
        except (_ChunkError, McapError, struct.error, ValueError, EOFError) as e:
            self.bad_chunks.append(f"at {where.split('at ', 1)[-1]}")
            self.warnings.append(f"{self.path}: the chunk {where} is corrupt ({e}); its messages are skipped "
                                 f"(last good message before it: {self.last_good})")


def _locate(buf: bytes, index: dict[int, NDArray]):
    """Data spans of the indexed messages in an uncompressed chunk, checked against the
    records there: ``[(channel id, log times, starts, ends)]`` in file order per channel; None
    if the index does not fit the chunk (the caller then walks it)."""
    parts = [(cid, ent) for cid, ent in index.items() if len(ent)]
    if not parts:
        return []
    if len(parts) == 1:  # one channel asked for in this chunk (the usual case): no merge to sort
        cid, ent = parts[0]
        off = ent[:, 1].astype(np.int64)
        if len(off) > 1 and np.any(off[1:] <= off[:-1]):
            o = np.argsort(off, kind="stable")
            ent, off = ent[o], off[o]
        cids = np.full(len(off), cid, np.int64)
    else:
        ent = np.concatenate([e for _, e in parts])
        cids = np.repeat(np.array([c for c, _ in parts], np.int64), [len(e) for _, e in parts])
        order = np.lexsort((ent[:, 1], cids))  # by channel, then offset
        ent, cids = ent[order], cids[order]
        off = ent[:, 1].astype(np.int64)
    n = len(buf)
    if off.min() < 0 or off.max() + 9 + _MSG_HDR > n:
        return None
    u8 = np.frombuffer(buf, np.uint8)
    hdr = u8[off[:, None] + _MSG_REC_SPAN].view(_MSG_REC_DTYPE).ravel()
    ln = hdr["length"].astype(np.int64)
    lt = hdr["log_time"].astype(np.int64)
    end = off + 9 + ln
    if (np.any(hdr["opcode"] != _OP_MESSAGE) or np.any(hdr["channel_id"] != cids) or np.any(ln < _MSG_HDR)
            or end.max() > n or np.any(lt != ent[:, 0].astype(np.int64))):
        return None
    start = off + 9 + _MSG_HDR
    if len(parts) == 1:
        return [(int(parts[0][0]), lt, start, end)]
    cuts = np.cumsum([len(e) for _, e in sorted(parts)])[:-1]
    return [(int(c[0]), t, a, b) for c, t, a, b in zip(np.split(cids, cuts), np.split(lt, cuts), np.split(start, cuts),
                                                       np.split(end, cuts))]


def _message_index(raw: bytes, base: int, offsets: dict[int, int], cids) -> dict[int, NDArray] | None:
    """Parse the MessageIndex records (``raw`` read from file offset ``base``) of channels ``cids``."""
    out = {}
    for cid in cids:
        o = offsets[cid] - base
        if o < 0 or o + 15 > len(raw):
            return None
        op, ln = _REC.unpack_from(raw, o)
        c, rl = struct.unpack_from("<HI", raw, o + 9)
        if op != _OP_MSG_INDEX or c != cid or rl % 16 or o + 15 + rl > len(raw) or rl + 6 != ln:
            return None
        out[cid] = np.frombuffer(raw, "<u8", rl // 8, o + 15).reshape(-1, 2)
    return out


_ZSTD = threading.local()


def _zstd():
    """One zstd decompressor per thread, made on first use (making one per chunk costs; one
    ``ZstdDecompressor`` must not be used by two threads at once: a study's threaded Dask workers
    read logs side by side, and a shared one corrupted their chunks)."""
    d = getattr(_ZSTD, "d", None)
    if d is None:
        import zstandard

        d = _ZSTD.d = zstandard.ZstdDecompressor()
    return d


def _chunk_data(body) -> bytes:
    """The uncompressed records of a Chunk record's content (``body``), checked."""
    import zlib

    if len(body) < _CHUNK.size + 4:
        raise _ChunkError("its header is cut short")
    _, _, usize, crc = _CHUNK.unpack_from(body, 0)
    (cl,) = struct.unpack_from("<I", body, _CHUNK.size)
    o = _CHUNK.size + 4 + cl
    comp = bytes(body[_CHUNK.size + 4:o]).decode("utf-8", "replace")
    (rl,) = struct.unpack_from("<Q", body, o)
    data = body[o + 8:o + 8 + rl]
    if len(data) != rl:
        raise _ChunkError(f"its records field says {rl} bytes but {len(data)} are there")
    try:
        if comp == "zstd":
            buf = _zstd().decompress(data, max_output_size=usize)
        elif comp == "lz4":
            import lz4.frame

            buf = lz4.frame.decompress(bytes(data))
        elif comp == "":
            buf = bytes(data)
        else:
            raise _ChunkError(f"unknown compression {comp!r}")
    except _ChunkError:
        raise
    except Exception as e:  # the codecs raise their own error types
        raise _ChunkError(f"{comp} decompression failed: {type(e).__name__}: {e}") from None
    if len(buf) != usize:
        raise _ChunkError(f"it decompresses to {len(buf)} bytes, its header says {usize}")
    if crc and zlib.crc32(buf) != crc:
        raise _ChunkError(f"CRC of its records is {zlib.crc32(buf):#010x}, its header says {crc:#010x}")
    return buf


@dataclass(frozen=True, eq=False)
class LogIndex:
    """A log file's summary, read once (:func:`log_index`) for many :func:`read_log` calls on
    the same file (``read_log(..., index=...)``): the fixed-lag smoothers read a month-long log
    window by window, and parsing its chunk index afresh, twice a window, cost ~0.3 s of CPU and
    ~21 MB of short-lived Python objects per 20 days of a 1 Hz log each time; those fragmented
    the interpreter's small-object arenas (the resident set crept up window after window, issue
    13).

    The chunk index is kept as arrays, sorted by file offset: per chunk its offset and length,
    the length of its message indexes and its messages' first and last log times (Unix ns); the
    message index offsets of its channels as one flat list (``mi_start[i]:mi_start[i + 1]``).
    ``size`` and ``mtime_ns`` are the file's when it was indexed: a :func:`read_log` of a file
    that has changed since ignores the index and reads the file's own summary.
    """

    path: Path
    size: int
    mtime_ns: int
    metadata: dict[str, dict[str, str]]
    schemas: dict[int, tuple[str, str]]            # id -> (name, encoding)
    channels: dict[int, tuple[str, str, int]]      # id -> (topic, message encoding, schema id)
    message_counts: dict[int, int] | None          # channel id -> messages (the summary's statistics)
    message_end_ns: int | None                     # the statistics' last message log time
    chunk_offset: NDArray                          # (m,) uint64, ascending
    chunk_length: NDArray                          # (m,) uint64
    message_index_length: NDArray                  # (m,) uint64
    chunk_start_ns: NDArray                        # (m,) uint64, first message log time
    chunk_end_ns: NDArray                          # (m,) uint64, last message log time
    mi_start: NDArray                              # (m + 1,) int64
    mi_channel: NDArray                            # (k,) int64, channel ids, in the summary's order
    mi_offset: NDArray                             # (k,) uint64, file offsets of their MessageIndex records

    def topics(self) -> set[str]:
        """The topics of the log's channels."""
        return {ch[0] for ch in self.channels.values()}

    def topic_counts(self) -> dict[str, int]:
        """Messages per topic (from the summary's statistics; empty without them)."""
        out: dict[str, int] = {}
        for cid, n in (self.message_counts or {}).items():
            if cid in self.channels:
                t = self.channels[cid][0]
                out[t] = out.get(t, 0) + int(n)
        return out

    def current(self, path: Path, size: int) -> bool:
        """Whether this index is of ``path`` as it is now (same file, size and modification time)."""
        try:
            st = path.stat()
        except OSError:
            return False
        return (size == self.size and st.st_mtime_ns == self.mtime_ns and
                (path == self.path or path.resolve() == self.path.resolve()))


def _summary_index(f, path: Path, size: int) -> tuple[LogIndex | None, str]:
    """The file's summary as a :class:`LogIndex`, or None (with why, where the summary is
    there but damaged) when it has no usable one."""
    from mcap.exceptions import McapError
    from mcap.reader import SeekingReader

    import zlib

    if size < 2 * len(_MAGIC) + 29:
        return None, ""
    f.seek(size - len(_MAGIC) - 29)
    tail = f.read(29 + len(_MAGIC))
    if tail[29:] != _MAGIC:
        return None, ""
    op, ln = _REC.unpack_from(tail, 0)
    summary_start, _, summary_crc = struct.unpack_from("<QQI", tail, 9)
    if op != _OP_FOOTER or ln != 20 or summary_start == 0:
        return None, ""
    foot = size - len(_MAGIC) - 29
    if not len(_MAGIC) <= summary_start <= foot:
        return None, f"the footer puts the summary at byte {summary_start}, outside the file"
    if summary_crc:
        # the summary drives every seek: a damaged one must not be used (its CRC runs from the
        # summary's start through the footer's summary_offset_start field)
        f.seek(summary_start)
        crc = zlib.crc32(f.read(foot + 9 + 16 - summary_start))
        if crc != summary_crc:
            return None, (f"the summary section (bytes {summary_start} to {foot}) fails its CRC "
                          f"({crc:#010x}, the footer says {summary_crc:#010x})")
    try:
        f.seek(0)
        rd = SeekingReader(f)
        summ = rd.get_summary()
        if summ is None or not summ.chunk_indexes:
            return None, ""
        for ci in summ.chunk_indexes:
            if not (len(_MAGIC) <= ci.chunk_start_offset
                    and ci.chunk_start_offset + ci.chunk_length + ci.message_index_length <= summary_start):
                return None, (f"the chunk index puts a chunk of {ci.chunk_length} bytes at byte "
                              f"{ci.chunk_start_offset}, outside the data section")
        if summ.statistics is not None and summ.statistics.metadata_count > len(summ.metadata_indexes):
            return None, ""  # metadata the summary does not index: only a full pass finds it
        meta = {m.name: dict(m.metadata) for m in rd.iter_metadata()}
    except (McapError, struct.error, ValueError, EOFError, KeyError, IndexError):
        return None, ""
    chunks = sorted(summ.chunk_indexes, key=lambda c: c.chunk_start_offset)
    u64 = np.uint64
    try:
        cols = [np.array([getattr(c, k) for c in chunks], u64) for k in
                ("chunk_start_offset", "chunk_length", "message_index_length", "message_start_time",
                 "message_end_time")]
        mi_n = np.array([len(c.message_index_offsets) for c in chunks], np.int64)
        mi_channel = np.fromiter(chain.from_iterable(c.message_index_offsets.keys() for c in chunks), np.int64,
                                 int(mi_n.sum()))
        mi_offset = np.fromiter(chain.from_iterable(c.message_index_offsets.values() for c in chunks), u64,
                                int(mi_n.sum()))
    except (OverflowError, TypeError, ValueError):
        return None, ""
    st = summ.statistics
    idx = LogIndex(path=path, size=size, mtime_ns=path.stat().st_mtime_ns, metadata=meta,
                   schemas={sid: (sch.name, sch.encoding) for sid, sch in summ.schemas.items()},
                   channels={cid: (ch.topic, ch.message_encoding, ch.schema_id) for cid, ch in summ.channels.items()},
                   message_counts=None if st is None else {int(c): int(n) for c, n in st.channel_message_counts.items()},
                   message_end_ns=None if st is None else int(st.message_end_time),
                   chunk_offset=cols[0], chunk_length=cols[1], message_index_length=cols[2], chunk_start_ns=cols[3],
                   chunk_end_ns=cols[4], mi_start=np.concatenate([[0], np.cumsum(mi_n)]).astype(np.int64),
                   mi_channel=mi_channel, mi_offset=mi_offset)
    return idx, ""


def log_index(path: str | Path) -> LogIndex | None:
    """A log's summary (its chunk index, channels, schemas, metadata and statistics), read once,
    for :func:`read_log` ``(..., index=...)`` calls on the same file; None when the file has
    no usable summary (e.g. a truncated file: :func:`read_log` then reads it front to back)."""
    p = Path(path)
    if not p.is_file():
        raise LogError(f"{p}: no such file")
    with open(p, "rb") as f:
        if f.read(8) != _MAGIC:
            return None
        return _summary_index(f, p, p.stat().st_size)[0]


def _in_range_chunks(idx: LogIndex, time_range: tuple[int, int] | None) -> NDArray:
    """Positions (ascending file offset) of the chunks that can hold a message of ``time_range``
    (Unix ns; /imu blocks up to :data:`IMU_RANGE_MARGIN_NS` before it): all without one."""
    m = len(idx.chunk_offset)
    if time_range is None:
        return np.arange(m)
    lo, hi = time_range[0] - IMU_RANGE_MARGIN_NS, time_range[1]
    top = (1 << 64) - 1
    if hi < 0 or lo > top:
        return np.zeros(0, np.int64)
    keep = np.ones(m, bool)
    if lo > 0:
        keep &= ~(idx.chunk_end_ns < np.uint64(lo))
    if hi < top:
        keep &= ~(idx.chunk_start_ns > np.uint64(hi))
    return np.flatnonzero(keep)


def _read_indexed(f, size: int, col: _Collector, index: LogIndex | None = None) -> bool:
    """Read through the summary's chunk index (``index``, or the file's own summary read now),
    decompressing only the chunks that hold a channel asked for. Returns False (having read
    nothing) when the file has no usable summary."""
    idx = index
    if idx is None or not idx.current(col.path, size):
        idx, note = _summary_index(f, col.path, size)
        if idx is None:
            col.summary_note = note
            return False
    col.metadata.update({k: dict(v) for k, v in idx.metadata.items()})
    for sid, (name, enc) in idx.schemas.items():
        col.add_schema(sid, name, enc)
    for cid, (topic, enc, sid) in idx.channels.items():
        col.add_channel(cid, topic, enc, sid)
    col.imu_samples_hint = size // 28
    if idx.message_counts is not None:  # a hint only: no more blocks than the file has room for
        col.imu_blocks_hint = min(size // _IMU_HDR.size, sum(n for c, n in idx.message_counts.items()
                                                             if col.kind.get(c) == "imu"))
    col.earliest = int(idx.chunk_start_ns.min())
    mi_start, mi_channel, mi_offset = idx.mi_start, idx.mi_channel, idx.mi_offset
    for i in _in_range_chunks(idx, col.time_range).tolist():
        a, b = int(mi_start[i]), int(mi_start[i + 1])
        ids = mi_channel[a:b].tolist()
        if ids and not col.wanted(ids):
            continue
        off, clen, mlen = int(idx.chunk_offset[i]), int(idx.chunk_length[i]), int(idx.message_index_length[i])
        where = (f"at byte {off} (log times {int(idx.chunk_start_ns[i])} to "
                 f"{int(idx.chunk_end_ns[i])} ns)")
        f.seek(off)
        raw = f.read(clen + mlen)
        if len(raw) < clen or raw[0] != _OP_CHUNK:
            col.warnings.append(f"{col.path}: the chunk index points at byte {off}, where no "
                                f"chunk of {clen} bytes is; that chunk is skipped")
            continue
        index_ = None
        if ids:
            offsets = dict(zip(ids, mi_offset[a:b].tolist()))
            mine = [c for c in ids if col.kind.get(c) is not None]
            index_ = _message_index(raw, off, offsets, mine)
            if index_ is not None and any(c not in col.kind for c in ids):
                index_ = None  # a channel the summary does not know: walk the chunk
        col.chunk(memoryview(raw)[9:clen], where, index_)
    return True


def _read_stream(f, size: int, col: _Collector) -> None:
    """Read the file front to back (no summary: e.g. a truncated file). A chunk whose message
    indexes (which follow it) name no channel asked for is not decompressed."""
    from mcap.exceptions import McapError

    f.seek(len(_MAGIC))
    pos = len(_MAGIC)
    # np.empty memory is not resident until written: guess high (28 bytes a sample uncompressed)
    col.imu_samples_hint = size // 28
    pending = None  # a chunk's content, held until the message indexes after it are read

    skipped: list[tuple[int, int]] = []  # (file offset, length) of the chunks not decompressed

    def flush_pending():
        nonlocal pending
        body, at, ids = pending
        pending = None
        if ids and all(c in col.kind for c in ids) and not col.wanted(ids):
            st = _CHUNK.unpack_from(body, 0)[0]
            col.earliest = st if col.earliest is None else min(col.earliest, st)
            skipped.append((at + 9, len(body)))
            return
        col.chunk(memoryview(body), f"at byte {at}")

    def resolve():
        """Schema and Channel records of the skipped chunks (a writer may put a channel's record
        in whatever chunk is open when it registers it)."""
        here = f.tell()
        for at, ln in skipped:
            f.seek(at)
            try:
                buf = _chunk_data(f.read(ln))
            except (_ChunkError, struct.error, ValueError):
                continue
            o = 0
            while o + 9 <= len(buf):
                op, rl = _REC.unpack_from(buf, o)
                if op in (_OP_SCHEMA, _OP_CHANNEL) and o + 9 + rl <= len(buf):
                    col.record(op, buf, o + 9, o + 9 + rl)
                o += 9 + rl
        skipped.clear()
        f.seek(here)

    col.resolve = resolve

    try:
        while True:
            hdr = f.read(9)
            if len(hdr) < 9:
                raise _Truncated(f"the file ends at byte {pos} without its footer")
            op, ln = _REC.unpack(hdr)
            if ln > size - pos - 9:
                raise _Truncated(f"a record of {ln} bytes at byte {pos} runs past the end of the file ({size} bytes)")
            body = f.read(ln)
            if op == _OP_MSG_INDEX and pending is not None:
                pending[2].add(struct.unpack_from("<H", body, 0)[0])
            else:
                if pending is not None:
                    flush_pending()
                if op == _OP_CHUNK:
                    pending = (body, pos, set())
                elif op in (_OP_DATA_END, _OP_FOOTER):
                    f.seek(size - len(_MAGIC))
                    if f.read(len(_MAGIC)) != _MAGIC:
                        col.warnings.append(f"{col.path}: the file is cut after its data (byte {pos + 9 + ln} of "
                                            f"{size} is the end of the data section): every message was read, "
                                            f"but its summary and footer are missing")
                    break
                else:
                    col.record(op, body, 0, ln)
            pos += 9 + ln
    except _Truncated as e:
        if pending is not None:
            flush_pending()
        col.warnings.insert(0, f"{col.path}: truncated or corrupt after {col.last_good} ({e}); read up to there")
    except (McapError, struct.error, ValueError, EOFError) as e:
        col.warnings.insert(0, f"{col.path}: truncated or corrupt after {col.last_good} "
                               f"({type(e).__name__}: {e}); read up to there")
    if pending is not None:
        flush_pending()


def _time_base(col: _Collector, start_ns: int | None) -> tuple[int, str]:
    """The voyage start (Unix ns) and where it came from (docs/log_format.md, foreign logs)."""
    found: list[tuple[str, int]] = []
    for name in START_METADATA:
        v = col.metadata.get(name, {}).get("start_ns")
        if v is None:
            continue
        try:
            found.append((name, int(v)))
        except ValueError:
            raise LogError(f"{col.path}: metadata {name}/start_ns = {v!r} is not an integer (Unix ns)") from None
    if found:
        name, s = found[0]
        for other, s2 in found[1:]:
            if s2 != s:
                raise LogError(f"{col.path}: metadata {name}/start_ns = {s} but {other}/start_ns = {s2}")
        if start_ns is not None and int(start_ns) != s:
            raise LogError(f"{col.path}: start_ns = {int(start_ns)} was given but metadata {name}/start_ns says {s}")
        return s, name
    if start_ns is not None:
        return int(start_ns), "argument"
    if col.earliest is None:
        return 0, "none"
    note = (f"no start time in the file (metadata {' or '.join(n + '/start_ns' for n in START_METADATA[:2])}), so "
            f"the earliest log time, {col.earliest} ns, is taken as the start")
    if col.warnings and col.warnings[0].startswith(f"{col.path}: truncated"):
        col.warnings[0] += f"; {note}"
    else:
        col.warnings.append(f"{col.path}: {note}")
    return col.earliest, "earliest log time"


def _no_start_hint(source: str) -> str:
    if source == "earliest log time":
        return (" (the file has no start time, metadata ins_fg.run/start_ns or ins_fg.log/start_ns, so its "
                "earliest log time was taken as the start: add the metadata, or pass start_ns)")
    return f" (start from {source})"


def _decode_json(path: Path, topic: str, parts: list[bytes], lts: list[int], offset: int = 0) -> list[dict]:
    """All JSON messages of a topic in one parse (orjson; the standard library where orjson
    refuses, e.g. ``NaN``, which ``json.dumps`` writes); a bad message is named (``offset``: the
    number of the topic's messages before ``parts``)."""
    blob = b"[" + b",".join(parts) + b"]"
    n = len(parts)
    for loads in (_json_loads, json.loads):
        try:
            recs = loads(blob)
        except ValueError:
            continue
        if len(recs) == n and all(type(r) is dict for r in recs):
            parts.clear()
            return recs
        break
    recs = []
    for i, p in enumerate(parts):
        try:
            r = json.loads(p)
        except ValueError as e:
            raise LogError(f"{path}: message {offset + i + 1} on {topic} at log time {lts[i]} ns is not valid JSON: "
                           f"{e}") from None
        if not isinstance(r, dict):
            raise LogError(f"{path}: message {offset + i + 1} on {topic} at log time {lts[i]} ns is JSON "
                           f"{type(r).__name__}, not an object")
        recs.append(r)
    return recs


def _check_offsets(path: Path, what: str, d_ns: NDArray, bad: NDArray, detail, source: str) -> None:
    """Raise for the first bad time; say so when the whole topic is off by one constant."""
    i = int(np.argmax(bad))
    if np.ptp(d_ns) <= TIME_TOL_NS:
        raise LogError(f"{path}: {what} looks relative to another start: on every message it is "
                       f"{d_ns[i] / 1e9:+.6f} s off its log time; first, {detail(i)}{_no_start_hint(source)}")
    raise LogError(f"{path}: {detail(i)}: they differ by {d_ns[i] / 1e9:+.6f} s (more than "
                   f"{TIME_TOL_NS / 1e6:g} ms){_no_start_hint(source)}")


def _relative_times(path: Path, topic: str, recs: list[dict], lt: NDArray, start: int, source: str,
                    offset: int = 0) -> NDArray:
    """Give every record a ``t_s`` (s since the start) from its log time, or check the one it
    has; returns them all, (n,) s (``offset``: the topic's messages before ``recs``, for the
    message numbers in errors)."""
    rel_s = (lt - start) / 1e9
    ts = _finite_t_s(path, topic, recs, lt, offset)
    for i in np.nonzero(np.isnan(ts))[0].tolist():  # records without a t_s
        recs[i]["t_s"] = ts[i] = rel_s[i]
    _check_t_s(path, topic, ts, lt, start, source, offset)
    return ts


def _finite_t_s(path: Path, topic: str, recs: list[dict], lt, offset: int = 0) -> NDArray:
    """The records' ``t_s`` (s), NaN where a record has none; a value that is not a finite
    number is refused by message (``offset``: the topic's messages before ``recs``)."""
    return _finite_t_s_values(path, topic, [r.get("t_s") for r in recs], lt, offset)


def _finite_t_s_values(path: Path, topic: str, vals: list, lt, offset: int = 0) -> NDArray:
    """:func:`_finite_t_s` of the values (None: no ``t_s``)."""
    kinds = set(map(type, vals))
    ts = np.array(vals, float) if kinds <= {float, int, type(None)} else None
    if ts is None or not np.isfinite(ts).all():
        for i, v in enumerate(vals):
            if v is not None and not (type(v) in (int, float) and np.isfinite(v)):
                raise LogError(f"{path}: message {offset + i + 1} on {topic} at log time {lt[i]} ns: t_s = {v!r} "
                               f"is not a finite number")
    return ts


def _table_relative_times(path: Path, topic: str, table: RecordTable, lt: NDArray, start: int, source: str) -> NDArray:
    """:func:`_relative_times` of a :class:`RecordTable`: a record without ``t_s`` (or with
    ``null``) is given its log time (s since the start), in the table's column; the others are
    checked against theirs. Returns every record's ``t_s``, (n,) s."""
    rel_s = (lt - start) / 1e9
    col = table._cols.get("t_s")
    has = table.has("t_s")
    if col is not None and col.kind == "array" and col.data.ndim == 1 and col.data.dtype.kind in "fi" \
            and col.ov_idx is None:  # numbers throughout, the usual case: no Python value made
        ts = col.data.astype(float)
        ts[~has] = np.nan
        bad = has & ~np.isfinite(ts)
        if bad.any():
            i = int(np.argmax(bad))
            raise LogError(f"{path}: message {i + 1} on {topic} at log time {lt[i]} ns: t_s = {table[i]['t_s']!r} "
                           f"is not a finite number")
    else:
        ts = _finite_t_s_values(path, topic, table.column("t_s", default=None, dtype=object).tolist(), lt)
    miss = np.nonzero(np.isnan(ts))[0]
    ts[miss] = rel_s[miss]
    table._set_rows("t_s", miss, rel_s[miss])
    _check_t_s(path, topic, ts, lt, start, source)
    return ts


def _table_topic(p: Path, topic: str, schema_name: str | None, parts: list[bytes], lts: list[int], batches: list,
                 start: int, source: str) -> tuple[NDArray, RecordTable | None, dict | None]:
    """A long JSON topic decoded in batches of :data:`NAV_BATCH` messages while reading
    (``batches``, :meth:`_Collector._decode_nav`), then ``parts``, the rest: its log times, and
    its :class:`RecordTable` (times checked and filled in as :func:`_relative_times` does), or
    for ``/fix`` its arrays. Errors come in the order of one parse: bad JSON first, by message."""
    for b in batches:
        if isinstance(b[1], LogError):
            raise b[1]
    i_rest = batches[-1][0] + NAV_BATCH
    tabs = [b[1] for b in batches]
    if parts:
        tabs.append(RecordTable.from_records(_decode_json(p, topic, parts, lts, offset=i_rest)))
    lt = np.concatenate([b[2] for b in batches] + [np.array(lts, np.int64)])
    batches.clear()
    table = RecordTable.concat(tabs)
    del tabs
    if schema_name == _FIX_SCHEMA or topic == "/fix":
        recs = list(table)
        t_abs = _fix_times(p, topic, recs, lt)
        return (lt, None, _fixes(p, topic, recs, t_abs, start, lt)) if topic == "/fix" else (lt, table, None)
    _table_relative_times(p, topic, table, lt, start, source)
    return lt, table, None


def _check_t_s(path: Path, topic: str, ts: NDArray, lt: NDArray, start: int, source: str, offset: int = 0) -> None:
    """Refuse the first ``t_s`` (s since the start) that is more than :data:`TIME_TOL_NS` off
    its message's log time (``offset``: the topic's messages before these)."""
    rel_s = (lt - start) / 1e9
    d_ns = (ts - rel_s) * 1e9
    bad = np.abs(d_ns) > TIME_TOL_NS
    if bad.any():
        _check_offsets(path, f"{topic} t_s", d_ns, bad,
                       lambda i: f"message {offset + i + 1} on {topic}: t_s = {float(ts[i])!r} s but its log time "
                                 f"{lt[i]} ns is "
                                 f"{rel_s[i]:.6f} s after the start {start} ns", source)


def _fix_times(path: Path, topic: str, recs: list[dict], lt: NDArray) -> NDArray:
    """Header timestamps (Unix ns) of ``foxglove.LocationFix`` records, each within a day of its log time."""
    t = np.empty(len(recs), np.int64)
    for i, r in enumerate(recs):
        ts = r.get("timestamp")
        try:
            sec, nsec = ts["sec"], ts["nsec"]
            if not all(isinstance(x, int) and not isinstance(x, bool) for x in (sec, nsec)):
                raise TypeError
            t[i] = sec * 1_000_000_000 + nsec
        except (TypeError, KeyError, OverflowError):
            raise LogError(f"{path}: message {i + 1} on {topic} at log time {lt[i]} ns: timestamp = {ts!r}; "
                           f"expected {{\"sec\": int, \"nsec\": int}} (Unix time of the fix)") from None
    d = t - lt
    bad = np.abs(d) > FIX_CLOCK_TOL_NS
    if bad.any():
        i = int(np.argmax(bad))
        raise LogError(f"{path}: message {i + 1} on {topic}: its header timestamp {t[i] // 1_000_000_000}."
                       f"{t[i] % 1_000_000_000:09d} s is {d[i] / 8.64e13:+.1f} days from its log time {lt[i]} ns; "
                       f"a foxglove.LocationFix timestamp is the Unix time of the fix (relative seconds or 0 there?)")
    return t


def _fixes(path: Path, topic: str, recs: list[dict], t_abs: NDArray, start: int, lt: NDArray) -> dict[str, NDArray]:
    def col(key, fn):
        try:
            return np.array([fn(r[key]) for r in recs], float)
        except (KeyError, TypeError, ValueError):
            for i, r in enumerate(recs):
                try:
                    fn(r[key])
                except (KeyError, TypeError, ValueError):
                    raise LogError(f"{path}: message {i + 1} on {topic} at log time {lt[i]} ns: field {key!r} "
                                   f"is {'missing' if key not in r else repr(r[key])}") from None
            raise

    def cov9(v):
        if len(v) != 9:
            raise ValueError
        return [float(x) for x in v]

    return {"t_s": (t_abs - start) / 1e9,
            "lat_deg": col("latitude", float), "lon_deg": col("longitude", float), "height_m": col("altitude", float),
            "cov_enu_m2": col("position_covariance", cov9).reshape(-1, 3, 3),
            "kind": np.array([r.get("frame_id", "") for r in recs])}


IMU_RANGE_MARGIN_NS = 600_000_000_000
"""With ``time_range_s``, /imu blocks whose first sample lies up to this long before the range are
decoded too (and their samples before the range dropped): a block longer than this (the writer's
are 1 s) would lose the samples at the range's start."""


def read_log(path: str | Path, topics: list[str] | None = None, with_imu: bool = True, *,
             start_ns: int | None = None, time_range_s: tuple[float, float] | None = None,
             compact_imu: bool = False, index: LogIndex | None = None) -> VoyageLog:
    """Read a voyage log, decoding only the topics asked for.

    With a summary (any complete MCAP file), the reader seeks by the chunk index and decompresses
    only the chunks that hold a channel asked for (the writer keeps ``/imu`` in chunks of its
    own, so a reader of the other topics never decompresses it). Without one (e.g. a truncated
    file) it streams the file front to back, up to the last complete record, with a warning that
    names the last good message. A chunk that fails its CRC or does not decompress is skipped
    with a warning that names it. ``/imu`` blocks are decoded straight into preallocated arrays.

    All times are put on one base, ``start_ns`` (docs/log_format.md, "What a foreign log must
    hold"): the ``start_ns`` of metadata ``ins_fg.run`` (simulated logs), ``ins_fg.log``
    (imported) or ``ins_fg.start`` (the record :class:`LogWriter` writes first, so that a cut
    log keeps it); they must agree. Else the ``start_ns`` argument, else the
    earliest message log time, with a warning. The MCAP log time is the authority: a JSON record
    without ``t_s`` gets ``(log_time - start_ns) / 1e9``, and one whose ``t_s`` disagrees with
    that by more than 1 ms is refused; ``/fix`` keeps its header timestamp (Unix) as the fix time,
    which must lie within a day of its log time; an ``/imu`` block's first sample,
    ``start_ns + t0_ns + t_off_ns[0]``, must equal its log time within 1 ms.

    Parameters
    ----------
    path : str or Path
        The MCAP file.
    topics : list of str, optional
        Only these topics (default: all).
    with_imu : bool
        Decode ``/imu`` (the largest part of a log).
    start_ns : int, optional
        The voyage start, Unix ns, for a file whose metadata has none (e.g. a solution file
        written before :class:`LogWriter` recorded ``ins_fg.start``, read next to its voyage
        log). If the metadata has one that differs, :class:`LogError`.
    time_range_s : (lo, hi), optional
        Read only this span of the voyage (s since the start): JSON messages whose log time lies
        in ``[lo, hi]`` and /imu samples whose time lies in ``(lo, hi]``, decompressing only the
        chunks that can hold them (by the chunk index; a file without one is read front to back).
        The start must be known from the metadata or ``start_ns`` (:class:`LogError` otherwise).
        This is how the fixed-lag smoother reads a month-long log window by window.
    compact_imu : bool
        Keep the ``/imu`` increments at the log's own precision: ``imu_dtheta_rad`` and
        ``imu_dv_mps`` are then :class:`QuantizedArray` (int32 counts times the quantum, 12
        bytes a sample instead of 24, read as the same float64 values). Blocks whose quanta
        differ from the first block's are decoded to float64 as usual.
    index : LogIndex, optional
        The file's summary read once by :func:`log_index`, for many reads of one file (the
        fixed-lag windows): the chunk index is then not parsed again. Ignored if the file has
        changed since (its size or modification time).

    Returns
    -------
    VoyageLog

    Raises
    ------
    LogError
        A missing file, one that is not MCAP, a bad IMU block or JSON message, or times that do
        not fit one base (the message names the topic, the message number and both times).
    """
    p = Path(path)
    if not p.is_file():
        raise LogError(f"{p}: no such file")
    rng_ns = None
    if time_range_s is not None:
        base = start_ns if start_ns is not None else log_start_ns(p, index=index)
        if base is None:
            raise LogError(f"{p}: time_range_s needs the voyage start, and the log's metadata has none "
                           f"(give start_ns)")
        rng_ns = (base + int(round(time_range_s[0] * 1e9)), base + int(round(time_range_s[1] * 1e9)))
    col = _Collector(p, topics, with_imu, rng_ns, compact_imu)
    with open(p, "rb") as f:
        head = f.read(8)
        if head != _MAGIC:
            raise LogError(f"{p}: not an MCAP file (bad magic {head!r})")
        size = p.stat().st_size
        if not (_read_indexed(f, size, col) if index is None else _read_indexed(f, size, col, index)):
            note = col.summary_note
            col = _Collector(p, topics, with_imu, rng_ns, compact_imu)
            _read_stream(f, size, col)
            if note:
                col.warnings.append(f"{p}: {note}; the file was read front to back instead")
    start, source = _time_base(col, start_ns)
    nav: dict[str, NavSeries] = {}
    json_recs: dict[str, RecordTable] = {}
    log_times: dict[str, NDArray] = {}
    fixes = None
    for topic in list(col.json):
        parts, lts = col.json.pop(topic)
        done = col.nav_batches.pop(topic, [])
        if done or (len(parts) > NAV_BATCH and topic != "/fix" and col.schema_name.get(topic) != _FIX_SCHEMA and
                    _looks_like_nav(parts[0])):
            log_times[topic] = np.concatenate([b[2] for b in done] + [np.array(lts, np.int64)])
            nav[topic] = _nav_batched(p, topic, parts, lts, start, source, done)
            continue
        tables = col.json_tables.pop(topic, [])
        if tables:
            log_times[topic], tab, fx = _table_topic(p, topic, col.schema_name.get(topic), parts, lts, tables, start,
                                                     source)
            if fx is not None:
                fixes = fx
            elif tab is not None:
                json_recs[topic] = tab
            continue
        recs = _decode_json(p, topic, parts, lts)
        lt = np.array(lts, np.int64)
        log_times[topic] = lt
        if col.schema_name.get(topic) == _FIX_SCHEMA or topic == "/fix":
            t_abs = _fix_times(p, topic, recs, lt)
            if topic == "/fix":
                fixes = _fixes(p, topic, recs, t_abs, start, lt)
                continue
            t_s = None
        else:
            t_s = _relative_times(p, topic, recs, lt, start, source)
        if recs and all(k in recs[0] for k in ("t_s", "lat_deg", "lon_deg", "height_m", "vel_ned_mps", "rpy_deg")):
            try:
                nav[topic] = _nav_from_records(recs, t_s)
                continue
            except (KeyError, TypeError, ValueError) as e:
                raise LogError(f"{p}: {topic}: a navigation record lacks a field or has a bad one "
                               f"({type(e).__name__}: {e})") from None
        json_recs[topic] = RecordTable.from_records(recs)
    imu = (None, None, None)
    if col.imu is not None and col.imu.n:
        t, th, dv, blk = col.imu.arrays()
        log_times[col.imu_topic] = blk[:, 0].copy()
        d_ns = blk[:, 0] - (start + blk[:, 1] + blk[:, 2])
        bad = np.abs(d_ns) > TIME_TOL_NS
        if bad.any():
            _check_offsets(p, f"{col.imu_topic} t0_ns", d_ns, bad,
                           lambda i: f"block {i + 1} on {col.imu_topic} (log time {blk[i, 0]} ns): t0_ns {blk[i, 1]} + "
                                     f"t_off_ns[0] {blk[i, 2]} puts its first sample at {start + blk[i, 1] + blk[i, 2]} ns "
                                     f"(start {start} ns + those)", source)
        if rng_ns is not None:  # the samples of blocks that begin before the range
            keep = (t > rng_ns[0] - start) & (t <= rng_ns[1] - start)
            if not keep.all():
                t = t[keep]
                th, dv = (th.take(keep), dv.take(keep)) if isinstance(th, QuantizedArray) else (th[keep], dv[keep])
        imu = (t, th, dv) if len(t) else (None, None, None)
    return VoyageLog(p, start, col.metadata, nav, fixes, *imu, json_recs, col.warnings, source, log_times)


def iter_imu(path: str | Path, span_s: float, t0_s: float = 0.0, t1_s: float | None = None,
             topic: str = "/imu", compact_imu: bool = False) -> Iterator[tuple[NDArray, NDArray, NDArray]]:
    """The ``/imu`` samples of a log in spans of ``span_s`` seconds, ``(t_ns, dtheta_rad,
    dv_mps)`` per span (times since the voyage start), each read by :func:`read_log` with
    ``time_range_s`` (only the chunks of the span are decompressed), so a month-long record is
    never held whole. Spans cover ``(t0_s, t0_s + span_s]``, ... up to ``t1_s`` (default: the last
    message of the log, from its summary; without one, until a span holds no sample); an empty
    span yields nothing. ``compact_imu``: the increments as :class:`QuantizedArray` (see
    :func:`read_log`)."""
    if not span_s > 0:
        raise ValueError(f"iter_imu: span_s must be > 0, got {span_s}")
    idx = log_index(path)  # the summary, read once for every span
    base = log_start_ns(path, index=idx)
    if t1_s is None:
        end = log_end_ns(path) if idx is None else idx.message_end_ns
        t1_s = (end - (base or 0)) / 1e9 + 1e-9 if end is not None else None
    lo = t0_s
    while t1_s is None or lo < t1_s:
        hi = lo + span_s if t1_s is None else min(lo + span_s, t1_s)
        part = read_log(path, topics=[topic], time_range_s=(lo, hi), start_ns=base, compact_imu=compact_imu,
                        index=idx)
        if part.imu_t_ns is not None:
            yield part.imu_t_ns, part.imu_dtheta_rad, part.imu_dv_mps
        elif t1_s is None and lo > t0_s:
            return  # no summary to say where the record ends: the first empty span ends it
        lo = hi


def log_end_ns(path: str | Path) -> int | None:
    """The last message log time of a log with a summary (its statistics), else None."""
    from mcap.reader import SeekingReader

    try:
        with open(path, "rb") as f:
            summ = SeekingReader(f).get_summary()
    except Exception:  # no usable summary: the caller reads on until the record ends
        return None
    if summ is None or summ.statistics is None:
        return None
    return int(summ.statistics.message_end_time)


def log_start_ns(path: str | Path, index: LogIndex | None = None) -> int | None:
    """The voyage start (Unix ns) a log's metadata states, or None (no chunk is decompressed when
    the file has its summary; ``index``: the summary already read, :func:`log_index`)."""
    lg = read_log(path, topics=[], with_imu=False, index=index)
    return lg.start_ns if lg.start_source in START_METADATA else None


NAV_BATCH = 8192
"""Navigation topics longer than this are decoded this many messages at a time straight into
columns, so that a month of 1 Hz output never holds millions of decoded records at once. A
batch's raw messages and decoded records are short-lived small Python objects (about 1.3 kB a
1 Hz record): 65,536 at a time made ~90 MB of them on every read of a day, and the interpreter's
arenas they left part-used were most of the fixed-lag memory curve's creep (issue 13); 8,192
keeps that near 10 MB and reads a 20-day log's 1.7 M records in 20 % less CPU."""
_NAV_KEYS = ("t_s", "lat_deg", "lon_deg", "height_m", "vel_ned_mps", "rpy_deg")


def _looks_like_nav(part: bytes) -> bool:
    try:
        r = _json_loads(part)
    except ValueError:
        try:
            r = json.loads(part)  # e.g. NaN, which json.dumps writes and orjson refuses
        except ValueError:
            return False
    return isinstance(r, dict) and all(k in r for k in _NAV_KEYS)


def _nav_batch(p: Path, topic: str, sub: list[bytes], lts: list[int], i0: int) -> NavSeries:
    """One batch of a long navigation topic (messages ``i0 + 1 ..``) as columns; ``t_s`` is NaN
    where a record has none (it is given its log time, and checked, by :func:`_nav_batched`)."""
    recs = _decode_json(p, topic, sub, lts, offset=i0)
    t_s = _finite_t_s(p, topic, recs, lts, offset=i0)
    try:
        return _nav_from_records(recs, t_s)
    except (KeyError, TypeError, ValueError) as e:
        raise LogError(f"{p}: {topic}: a navigation record in messages {i0 + 1} to {i0 + len(recs)} lacks a field "
                       f"or has a bad one ({type(e).__name__}: {e})") from None


def _nav_batched(p: Path, topic: str, parts: list[bytes], lts: list[int], start: int, source: str,
                 done: list | None = None) -> NavSeries:
    """A long navigation topic decoded in batches of :data:`NAV_BATCH` messages: ``done``, the
    batches decoded while reading (:meth:`_Collector._decode_nav`), then ``parts``, the rest."""
    batches = list(done or [])
    i_rest = batches[-1][0] + NAV_BATCH if batches else 0
    for k0 in range(0, len(parts), NAV_BATCH):
        batches.append((i_rest + k0, None, parts[k0:k0 + NAV_BATCH], lts[k0:k0 + NAV_BATCH]))
    parts.clear()
    cols: list[NavSeries] = []
    for b in batches:
        i0, ns = b[0], b[1]
        if len(b) == 4:  # not decoded yet
            ns = _nav_batch(p, topic, b[2], b[3], i0)
            lt = np.array(b[3], np.int64)
        else:
            lt = b[2]
        if isinstance(ns, LogError):
            raise ns
        miss = np.isnan(ns.t_s)
        if miss.any():
            ns.t_s[miss] = (lt[miss] - start) / 1e9
        _check_t_s(p, topic, ns.t_s, lt, start, source, offset=i0)
        if cols and set(ns.extra) != set(cols[0].extra):
            raise LogError(f"{p}: {topic}: messages {i0 + 1} to {i0 + len(ns)} have the extra fields "
                           f"{sorted(ns.extra)}, the earlier ones {sorted(cols[0].extra)}")
        cols.append(ns)
    batches.clear()
    cat = {k: np.concatenate([getattr(c, k) for c in cols]) for k in _NAV_KEYS}
    extra = {k: np.concatenate([c.extra[k] for c in cols]) for k in cols[0].extra}
    return NavSeries(**cat, extra=extra)

def iter_records(f) -> Iterator[tuple]:
    """Messages and metadata in file order, streamed (so a truncated file reads up to the cut)."""
    from mcap.records import Channel, Message, Metadata, Schema
    from mcap.stream_reader import StreamReader

    schemas, channels = {}, {}
    for record in StreamReader(f).records:
        if isinstance(record, Schema):
            schemas[record.id] = record
        elif isinstance(record, Channel):
            channels[record.id] = record
        elif isinstance(record, Message):
            ch = channels[record.channel_id]
            yield ("msg", schemas.get(ch.schema_id), ch, record)
        elif isinstance(record, Metadata):
            yield ("meta", record.name, dict(record.metadata))


class MemoryLog:
    """A voyage log kept in memory: the writing side of :class:`LogWriter`, the reading side of
    :func:`read_log`.

    It takes the same ``write_*`` and ``add_metadata`` calls as :class:`LogWriter` and, after
    :meth:`close`, :meth:`voyage_log` gives the :class:`VoyageLog` that :func:`read_log` would
    return for the file the writer would have written, on the topics kept: the same arrays (the
    JSON and IMU encodings are exact: floats round-trip, IMU counts are integers), the same JSON
    records, metadata, time base and log times. Nothing is encoded or decoded, so a simulation
    that hands its log straight to the smoother (:func:`ins_fg.simulate.simulate` with
    ``in_memory``) skips writing and reading the file.

    Parameters
    ----------
    start_ns : int
        Voyage start as Unix time, ns.
    topics : sequence of str, optional
        Only these topics are kept (default: all), as :func:`read_log`'s ``topics``.
    with_imu : bool
        Keep ``/imu`` (if asked for by ``topics``).
    path : str or Path
        What :attr:`VoyageLog.path` says (messages name it); default ``<in-memory log>``.
    """

    def __init__(self, start_ns: int, topics=None, with_imu: bool = True, path: str | Path = "<in-memory log>") -> None:
        self.path = Path(path)
        self.start_ns = int(start_ns)
        self._topics = None if topics is None else set(topics)
        self._with_imu = bool(with_imu) and self._wanted("/imu")
        self._meta: dict[str, dict[str, str]] = {START_RECORD: {"start_ns": str(self.start_ns),
                                                               "start_utc": utc_iso(self.start_ns)}}
        self._json: dict[str, list] = {}      # topic -> [(t_ns array, records or a function giving them)]
        self._nav: dict[str, list] = {}       # topic -> [(t_ns, lat, lon, h, vel, rpy, extra)]
        self._fix: dict[str, list] = {}       # topic -> [(t_ns, lat, lon, h, cov9, kinds)]
        self._imu: list = []                  # [(t_ns, dtheta counts, dv counts, block start times)]
        self._closed = False

    def _wanted(self, topic: str) -> bool:
        return self._topics is None or topic in self._topics

    # --------------------------------------------------------------- the LogWriter calls
    def write_json(self, topic: str, schema: str, t_ns: NDArray, records: list[dict]) -> None:
        """Keep JSON records (one per time) on a topic (see :meth:`LogWriter.write_json`)."""
        if self._wanted(topic):
            self._json.setdefault(topic, []).append((np.array(t_ns, np.int64), [_plain(r) for r in records]))

    def write_nav(self, topic: str, t_ns: NDArray, lat_deg: NDArray, lon_deg: NDArray, height_m: NDArray,
                  vel_ned_mps: NDArray, rpy_deg: NDArray, extra: dict[str, NDArray] | None = None) -> None:
        """Keep ``ins_fg.NavSolution`` samples (see :meth:`LogWriter.write_nav`)."""
        if self._wanted(topic) and len(t_ns):
            f = lambda x: np.array(x, float)  # noqa: E731 - a copy: the caller may reuse its arrays
            self._nav.setdefault(topic, []).append((np.array(t_ns, np.int64), f(lat_deg), f(lon_deg), f(height_m),
                                                    f(vel_ned_mps).reshape(-1, 3), f(rpy_deg).reshape(-1, 3),
                                                    {k: f(v) for k, v in (extra or {}).items()}))

    def write_ins_state(self, t_ns: NDArray, fields: dict[str, NDArray], topic: str = "/ins/state") -> None:
        """Keep ``ins_fg.InsState`` samples (records are made when :meth:`voyage_log` is called)."""
        if self._wanted(topic) and len(t_ns):
            cols = {k: np.array(v) for k, v in fields.items() if k != "t_ns"}
            t = np.array(t_ns, np.int64)

            def records(t=t, cols=cols):
                t_s = t / 1e9
                lists = {k: v.tolist() for k, v in cols.items()}
                return [{"t_s": float(t_s[i]), **{k: x[i] for k, x in lists.items()}} for i in range(len(t))]

            self._json.setdefault(topic, []).append((t, records))

    def write_table(self, topic: str, t_ns: NDArray, mode: str, angles_deg: NDArray) -> None:
        """Keep ``ins_fg.TableAngles`` samples (see :meth:`LogWriter.write_table`)."""
        if self._wanted(topic) and len(t_ns):
            t_s = np.asarray(t_ns, np.int64) / 1e9
            a = np.asarray(angles_deg, float).tolist()
            self.write_json(topic, "ins_fg.TableAngles", t_ns,
                            [{"t_s": float(t_s[i]), "mode": mode, "angles_deg": a[i]} for i in range(len(t_s))])

    def write_fixes(self, topic: str, t_ns: NDArray, lat_deg: NDArray, lon_deg: NDArray, height_m: NDArray,
                    cov_enu_m2: NDArray, kind: list[str] | str) -> None:
        """Keep ``foxglove.LocationFix`` samples (see :meth:`LogWriter.write_fixes`)."""
        if not (self._wanted(topic) and len(t_ns)):
            return
        n = len(t_ns)
        kinds = [kind] * n if isinstance(kind, str) else list(kind)
        if topic != "/fix":  # read_log keeps only /fix as arrays; other fix topics are records
            cov = np.asarray(cov_enu_m2, float).reshape(n, 9)
            recs = []
            for i, tn in enumerate(t_ns):
                a = self.start_ns + int(tn)
                recs.append({"timestamp": {"sec": a // 1_000_000_000, "nsec": a % 1_000_000_000}, "frame_id": kinds[i],
                             "latitude": float(lat_deg[i]), "longitude": float(lon_deg[i]), "altitude": float(height_m[i]),
                             "position_covariance": cov[i].tolist(), "position_covariance_type": 2})
            self.write_json(topic, _FIX_SCHEMA, t_ns, recs)
            return
        self._fix.setdefault(topic, []).append((np.array(t_ns, np.int64), np.array(lat_deg, float),
                                                np.array(lon_deg, float), np.array(height_m, float),
                                                np.array(cov_enu_m2, float).reshape(n, 3, 3), kinds))

    def write_imu(self, t_ns: NDArray, dtheta_counts: NDArray, dv_counts: NDArray, block: int | None = None) -> None:
        """Keep IMU samples (counts); the log times are those of :meth:`LogWriter.write_imu`'s blocks."""
        if not (self._with_imu and len(t_ns)):
            return
        if block is None:
            dt_ns = int(t_ns[1] - t_ns[0]) if len(t_ns) > 1 else 1_000_000_000
            block = int(min(max(1, 1_000_000_000 // max(dt_ns, 1)), 65535))
        t = np.array(t_ns, np.int64)
        self._imu.append((t, np.array(dtheta_counts, np.int32), np.array(dv_counts, np.int32), t[::block].copy()))

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        """Add a metadata record (string to string)."""
        self._meta[name] = {k: str(v) for k, v in data.items()}

    def close(self) -> None:
        """Finish the log (:meth:`voyage_log` may be called from now on)."""
        self._closed = True

    def abort(self, exc: BaseException) -> None:
        """Drop everything kept."""
        self._json.clear()
        self._nav.clear()
        self._fix.clear()
        self._imu.clear()
        self._closed = False

    # --------------------------------------------------------------- the read_log side
    def voyage_log(self) -> VoyageLog:
        """The log as :func:`read_log` would return it (on the topics kept).

        Raises
        ------
        LogError
            Before :meth:`close`, or for records whose ``t_s`` disagrees with their time.
        """
        if not self._closed:
            raise LogError(f"{self.path}: the in-memory log is not closed yet")
        start = self.start_ns
        _, source = _time_base_of(self._meta, start)
        log_times: dict[str, NDArray] = {}
        nav: dict[str, NavSeries] = {}
        json_recs: dict[str, RecordTable] = {}
        for topic, parts in self._nav.items():
            t = np.concatenate([p[0] for p in parts])
            log_times[topic] = start + t
            cat = [np.concatenate([p[i] for p in parts]) for i in range(1, 6)]
            extra = {k: np.concatenate([p[6][k] for p in parts]) for k in parts[0][6]}
            nav[topic] = NavSeries(t / 1e9, *cat, extra=extra)
        for topic, parts in self._json.items():
            t = np.concatenate([p[0] for p in parts])
            recs = [r for p in parts for r in (p[1]() if callable(p[1]) else p[1])]
            log_times[topic] = start + t
            if recs and all(k in recs[0] for k in _NAV_KEYS):
                nav[topic] = _nav_from_records(recs, _relative_times(self.path, topic, recs, start + t, start, source))
                continue
            _relative_times(self.path, topic, recs, start + t, start, source)
            json_recs[topic] = RecordTable.from_records(recs)
        fixes = None
        for topic, parts in self._fix.items():
            t = np.concatenate([p[0] for p in parts])
            log_times[topic] = start + t
            fixes = {"t_s": t / 1e9, "lat_deg": np.concatenate([p[1] for p in parts]),
                     "lon_deg": np.concatenate([p[2] for p in parts]), "height_m": np.concatenate([p[3] for p in parts]),
                     "cov_enu_m2": np.concatenate([p[4] for p in parts]),
                     "kind": np.array([k for p in parts for k in p[5]])}
        imu = (None, None, None)
        if self._imu:
            t = np.concatenate([p[0] for p in self._imu])
            th = np.concatenate([p[1] for p in self._imu]) * Q_DTHETA_RAD
            dv = np.concatenate([p[2] for p in self._imu]) * Q_DV_MPS
            log_times["/imu"] = start + np.concatenate([p[3] for p in self._imu])
            imu = (t, th, dv)
        meta = {k: dict(v) for k, v in self._meta.items()}
        return VoyageLog(self.path, start, meta, nav, fixes, *imu, json_recs, [], source, log_times)


def _plain(rec: dict) -> dict:
    """A record with numpy scalars and arrays at its top level made plain Python (as JSON gives them back)."""
    for k, v in rec.items():
        if isinstance(v, np.generic):
            rec[k] = v.item()
        elif isinstance(v, np.ndarray):
            rec[k] = v.tolist()
    return rec


def _time_base_of(metadata: dict[str, dict[str, str]], start_ns: int) -> tuple[int, str]:
    """The start and the metadata record it comes from, as :func:`read_log` picks them."""
    for name in START_METADATA:
        v = metadata.get(name, {}).get("start_ns")
        if v is not None:
            if int(v) != start_ns:
                raise LogError(f"metadata {name}/start_ns = {v} but the log starts at {start_ns} ns")
            return start_ns, name
    return start_ns, "argument"
