"""Import IMU, GNSS and INS tables (CSV or whitespace-separated) into a voyage log.

A column map (TOML, see docs/csv_import.md) says, for each table, which file it is, which
columns hold what, in which unit, in which sensor axes, and how the time column counts. The
importer converts everything to the log's conventions and writes an MCAP voyage log with
:class:`ins_fg.io.mcap_log.LogWriter`:

* ``/imu``: ``ins_fg.ImuBlock``, angle and velocity increments over ``(t_{k-1}, t_k]`` in the
  body frame (forward, right, down) after the map's axis rotation, stamped with the sample end
  time ``t_k``;
* ``/fix``: ``foxglove.LocationFix`` with the ENU covariance from the map's sigmas;
* ``/ins/nav``: ``ins_fg.NavSolution``.

Time base: ``start_ns`` is the integer Unix time (ns) of the earliest record written; every
``t_ns`` is relative to it; metadata ``ins_fg.log`` holds ``start_ns`` (as a string),
``source = "import-csv"``, the map and the file names. Times are parsed from the text of the
time column into integer nanoseconds without passing through a float.

Every mistake in the map (an unknown key, a column the file lacks, a unit the importer does not
know) raises :class:`InputTableError` naming the key; a bad value in a table names the file,
line and column.
"""
from __future__ import annotations

import csv
import difflib
import fnmatch
import io
import json
import tomllib
from dataclasses import dataclass
from datetime import datetime, timezone
from decimal import ROUND_HALF_EVEN, Decimal, InvalidOperation
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .. import __version__, frames
from ..errors import InputTableError
from ..units import ARCSEC, DEG, DEG_PER_H, G0, KNOT, NS_PER_S
from .mcap_log import Q_DTHETA_RAD, Q_DV_MPS, CountEncoder, LogWriter
from .utc import utc_iso

MAP_DIR = Path(__file__).resolve().parent.parent.parent / "datasets" / "maps"
"""Built-in column maps (``--map NAME`` resolves to ``MAP_DIR / NAME.toml``)."""

GPS_EPOCH_UNIX_S = 315_964_800
"""1980-01-06T00:00:00Z as Unix seconds (the GPS time origin)."""

# unit name -> (kind, factor to SI). "rate" is per second (rad/s, m/s^2), "increment" is per sample.
GYRO_UNITS: dict[str, tuple[str, float]] = {
    "rad/s": ("rate", 1.0), "mrad/s": ("rate", 1e-3), "deg/s": ("rate", DEG), "deg/h": ("rate", DEG_PER_H),
    "rad": ("increment", 1.0), "mrad": ("increment", 1e-3), "urad": ("increment", 1e-6), "deg": ("increment", DEG),
    "arcsec": ("increment", ARCSEC), "pulse": ("increment", float("nan")),
}
ACCEL_UNITS: dict[str, tuple[str, float]] = {
    "m/s^2": ("rate", 1.0), "g": ("rate", G0), "mg": ("rate", 1e-3 * G0), "ug": ("rate", 1e-6 * G0),
    "ft/s^2": ("rate", 0.3048), "m/s": ("increment", 1.0), "mm/s": ("increment", 1e-3), "ft/s": ("increment", 0.3048),
    "pulse": ("increment", float("nan")),
}
GYRO_PULSE_UNITS = {k: f for k, (kind, f) in GYRO_UNITS.items() if kind == "increment" and k != "pulse"}
ACCEL_PULSE_UNITS = {k: f for k, (kind, f) in ACCEL_UNITS.items() if kind == "increment" and k != "pulse"}
ANGLE_UNITS = {"deg": DEG, "rad": 1.0}
SPEED_UNITS = {"m/s": 1.0, "kn": KNOT, "km/h": 1000.0 / 3600.0}
TIME_UNITS = {"s": 1_000_000_000, "ms": 1_000_000, "us": 1_000, "ns": 1}
EPOCHS = ("unix", "gps", "seconds_from")
START_GAP_FACTOR = 1.5
"""Without a ``dt`` column, leading IMU samples whose interval exceeds this many median intervals
are dropped (the record pauses after its first rows; the smoother's gap test uses the same factor)."""

_TABLE_KEYS = {"file", "format", "delimiter", "header", "columns", "comment", "skip_rows", "time", "week"}
_POS_KEYS = {"position", "lat", "lon", "height", "height_m", "angle_unit", "xyz"}
_KEYS = {
    "": {"time", "local", "imu", "gnss", "ins"},
    "time": {"epoch", "start", "unit", "gps_utc_offset_s"},
    "local": {"frame", "origin_lat_deg", "origin_lon_deg", "origin_height_m"},
    "imu": _TABLE_KEYS | {"gyro", "gyro_unit", "gyro_pulse_weight", "gyro_pulse_unit", "accel", "accel_unit",
                          "accel_pulse_weight", "accel_pulse_unit", "dt", "axes", "C_bs"},
    "gnss": _TABLE_KEYS | _POS_KEYS | {"sigma_m", "sigma_up_m", "sigma_enu", "kind", "topic"},
    "ins": _TABLE_KEYS | _POS_KEYS | {"vel", "vel_frame", "vel_unit", "rpy", "rpy_unit", "topic"},
}
TABLES = ("imu", "gnss", "ins")


# =========================================================================== the column map
def load_map(source: str | Path) -> tuple[dict, str, str]:
    """Read a column map: a TOML path or a built-in name (``datasets/maps/NAME.toml``).

    Returns
    -------
    data : dict
        The parsed map, with every key checked against the known ones.
    text : str
        The TOML text (kept in the log's metadata).
    name : str
        Where it came from.
    """
    p = Path(source)
    if not p.suffix and not p.exists():
        cand = MAP_DIR / f"{source}.toml"
        if not cand.exists():
            names = sorted(x.stem for x in MAP_DIR.glob("*.toml"))
            raise InputTableError(f"column map {str(source)!r}: no such file or built-in map (built-in: {', '.join(names)})")
        p = cand
    if not p.is_file():
        raise InputTableError(f"column map {str(source)!r}: no such file")
    text = p.read_text()
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise InputTableError(f"column map {p}: invalid TOML: {e}") from None
    _check_keys(data)
    return data, text, str(p)


def _check_keys(data: dict) -> None:
    for k, v in data.items():
        _known(k, "", _KEYS[""])
        if not isinstance(v, dict):
            raise InputTableError(f"column map: [{k}] must be a table, got {v!r}")
        for kk in v:
            _known(kk, k, _KEYS[k])
    if not any(t in data for t in TABLES):
        raise InputTableError("column map: no [imu], [gnss] or [ins] table")


def _known(key: str, section: str, known: set[str]) -> None:
    if key not in known:
        full = f"{section}.{key}" if section else key
        near = difflib.get_close_matches(key, sorted(known), 1)
        hint = f"; did you mean {near[0]!r}?" if near else ""
        raise InputTableError(f"column map: {full}: unknown key{hint} (known: {', '.join(sorted(known))})")


def _get(sec: dict, name: str, key: str, kind: type | tuple, default: Any = ..., choices=None) -> Any:
    if key not in sec:
        if default is ...:
            raise InputTableError(f"column map: {name}.{key}: required")
        return default
    v = sec[key]
    if kind is float and isinstance(v, int) and not isinstance(v, bool):
        v = float(v)
    if not isinstance(v, kind) or isinstance(v, bool) and kind is not bool:
        raise InputTableError(f"column map: {name}.{key}: expected {getattr(kind, '__name__', kind)}, got {v!r}")
    if choices is not None and v not in choices:
        raise InputTableError(f"column map: {name}.{key}: unknown value {v!r}; expected one of {', '.join(map(str, choices))}")
    return v


def _columns(sec: dict, name: str, key: str, n: int) -> list[str]:
    v = _get(sec, name, key, list)
    if len(v) != n or not all(isinstance(c, str) for c in v):
        raise InputTableError(f"column map: {name}.{key}: expected {n} column names, got {v!r}")
    return v


# =========================================================================== tables
@dataclass
class Table:
    """One input file as text cells: ``header`` names, ``rows`` of cells, their line numbers."""

    path: Path
    header: list[str]
    rows: list[list[str]]
    lines: list[int]

    def col(self, name: str, key: str) -> list[str]:
        """The cells of column ``name``; ``key`` is the map key that named it (for errors)."""
        try:
            j = self.header.index(name)
        except ValueError:
            raise InputTableError(f"column map: {key}: column {name!r} not in {self.path.name} "
                                  f"(columns: {', '.join(self.header)})") from None
        return [r[j] for r in self.rows]

    def floats(self, name: str, key: str) -> NDArray:
        """Column ``name`` as floats; a cell that is not a number names its line."""
        cells = self.col(name, key)
        try:
            return np.array(cells, dtype=float)
        except ValueError:
            for ln, c in zip(self.lines, cells):
                try:
                    float(c)
                except ValueError:
                    raise InputTableError(f"{self.path}:{ln}: column {name!r}: {c!r} is not a number") from None
            raise


def read_table(path: Path, sec: dict, name: str) -> Table:
    """Read a CSV or whitespace-separated file as described by the map section ``sec``."""
    fmt = _get(sec, name, "format", str, "auto", ("auto", "csv", "whitespace"))
    comment = _get(sec, name, "comment", str, "#")
    has_header = _get(sec, name, "header", bool, True)
    skip = _get(sec, name, "skip_rows", int, 0)
    try:
        text = path.read_text(encoding="utf-8-sig")
    except UnicodeDecodeError as e:
        raise InputTableError(f"{path}: not a UTF-8 text file ({e})") from None
    lines = [(i + 1, ln) for i, ln in enumerate(text.splitlines())][skip:]
    lines = [(i, ln) for i, ln in lines if ln.strip() and not (comment and ln.lstrip().startswith(comment))]
    if not lines:
        raise InputTableError(f"{path}: no data lines")
    if fmt == "auto":
        first = lines[0][1]
        fmt = "csv" if ("," in first or ";" in first) else "whitespace"
        delim = _get(sec, name, "delimiter", str, ";" if ";" in first and "," not in first else ",")
    else:
        delim = _get(sec, name, "delimiter", str, ",")
    if fmt == "csv":
        cells = [[c.strip() for c in row] for row in csv.reader(io.StringIO("\n".join(ln for _, ln in lines)),
                                                                 delimiter=delim)]
    else:
        cells = [ln.split() for _, ln in lines]
    nums = [i for i, _ in lines]
    if has_header:
        if "columns" in sec:
            raise InputTableError(f"column map: {name}.columns: only with {name}.header = false")
        header, cells, nums = cells[0], cells[1:], nums[1:]
    else:
        header = _get(sec, name, "columns", list)
        if not all(isinstance(c, str) for c in header):
            raise InputTableError(f"column map: {name}.columns: expected column names (strings), got {header!r}")
    if len(set(header)) != len(header):
        raise InputTableError(f"{path}: repeated column names in {header}")
    for ln, row in zip(nums, cells):
        if len(row) != len(header):
            raise InputTableError(f"{path}:{ln}: {len(row)} fields, the header has {len(header)}")
    if not cells:
        raise InputTableError(f"{path}: no data rows after the header")
    return Table(path, header, cells, nums)


# =========================================================================== time
@dataclass(frozen=True)
class TimeBase:
    """How a table's time column maps to Unix ns: ``epoch``, ``start_ns``, ``unit_ns``, GPS offset."""

    epoch: str
    start_ns: int
    unit_ns: int
    gps_utc_offset_s: int

    @classmethod
    def from_map(cls, data: dict) -> "TimeBase":
        sec = data.get("time", {})
        epoch = _get(sec, "time", "epoch", str, "unix", EPOCHS)
        unit = _get(sec, "time", "unit", str, "s", tuple(TIME_UNITS))
        off = _get(sec, "time", "gps_utc_offset_s", int, 18)
        start_ns = 0
        if epoch == "seconds_from":
            start_ns = _utc_ns(_get(sec, "time", "start", (str, datetime)), "time.start")
        elif "start" in sec:
            raise InputTableError(f"column map: time.start: only with time.epoch = 'seconds_from' (epoch is {epoch!r})")
        return cls(epoch, start_ns, TIME_UNITS[unit], off)

    def unix_ns(self, tab: Table, sec: dict, name: str) -> NDArray:
        """Unix time (int64 ns) of every row of ``tab``."""
        col = _get(sec, name, "time", str)
        v = _decimal_ns(tab, col, f"{name}.time", self.unit_ns)
        if "week" in sec:
            if self.epoch != "gps":
                raise InputTableError(f"column map: {name}.week: only with time.epoch = 'gps'")
            wk = _decimal_ns(tab, _get(sec, name, "week", str), f"{name}.week", 1)
            v = v + wk * 604_800 * NS_PER_S
        if self.epoch == "unix":
            return v
        if self.epoch == "gps":
            return v + (GPS_EPOCH_UNIX_S - self.gps_utc_offset_s) * NS_PER_S
        return v + self.start_ns


def _utc_ns(v: str | datetime, key: str) -> int:
    try:
        dt = v if isinstance(v, datetime) else datetime.fromisoformat(v.replace("Z", "+00:00"))
    except ValueError:
        raise InputTableError(f"column map: {key}: {v!r} is not an ISO-8601 date-time (e.g. 2011-09-30T00:00:00Z)") from None
    if dt.tzinfo is None:
        dt = dt.replace(tzinfo=timezone.utc)
    epoch = datetime(1970, 1, 1, tzinfo=timezone.utc)
    d = dt - epoch
    return (d.days * 86400 + d.seconds) * NS_PER_S + d.microseconds * 1000


def _decimal_ns(tab: Table, col: str, key: str, scale: int) -> NDArray:
    """Column cells (decimal text) times ``scale``, rounded to integers exactly (no float)."""
    cells = tab.col(col, key)
    out = np.empty(len(cells), np.int64)
    q = Decimal(1)
    for i, c in enumerate(cells):
        try:
            d = Decimal(c)
            if not d.is_finite():
                raise InvalidOperation
            out[i] = int((d * scale).quantize(q, rounding=ROUND_HALF_EVEN))
        except (InvalidOperation, OverflowError):
            raise InputTableError(f"{tab.path}:{tab.lines[i]}: column {col!r}: {c!r} is not a time") from None
    return out


# =========================================================================== positions
@dataclass(frozen=True)
class LocalFrame:
    """The origin and axes of local XYZ positions (``[local]``): ENU or NED at a geodetic origin."""

    frame: str
    r0_e_m: NDArray
    C_en0: NDArray

    @classmethod
    def from_map(cls, data: dict) -> "LocalFrame | None":
        if "local" not in data:
            return None
        sec = data["local"]
        frame = _get(sec, "local", "frame", str, choices=("enu", "ned"))
        lat = _get(sec, "local", "origin_lat_deg", float)
        lon = _get(sec, "local", "origin_lon_deg", float)
        h = _get(sec, "local", "origin_height_m", float, 0.0)
        if not -90.0 <= lat <= 90.0:
            raise InputTableError(f"column map: local.origin_lat_deg: expected -90..90, got {lat}")
        if not -180.0 <= lon <= 360.0:
            raise InputTableError(f"column map: local.origin_lon_deg: expected -180..360, got {lon}")
        return cls(frame, frames.ecef_from_lla(lat * DEG, lon * DEG, h), frames.C_en(lat * DEG, lon * DEG))

    def to_ecef(self, xyz_m: NDArray) -> NDArray:
        """ECEF positions (n, 3), m, of local positions (n, 3) in this frame, m (exact rigid transform)."""
        p_ned = xyz_m if self.frame == "ned" else xyz_m[:, [1, 0, 2]] * np.array([1.0, 1.0, -1.0])
        return self.r0_e_m + p_ned @ self.C_en0.T

    def from_ecef(self, r_e_m: NDArray) -> NDArray:
        """Local positions (n, 3), m, of ECEF positions (n, 3), m (the inverse of :meth:`to_ecef`)."""
        p_ned = (np.asarray(r_e_m) - self.r0_e_m) @ self.C_en0
        return p_ned if self.frame == "ned" else p_ned[:, [1, 0, 2]] * np.array([1.0, 1.0, -1.0])


def _positions(tab: Table, sec: dict, name: str, local: LocalFrame | None) -> tuple[NDArray, NDArray, NDArray]:
    """Latitude (deg), longitude (deg) and height (m) of every row."""
    kind = _get(sec, name, "position", str, "geodetic", ("geodetic", "local", "ecef"))
    if kind == "geodetic":
        au = ANGLE_UNITS[_get(sec, name, "angle_unit", str, "deg", tuple(ANGLE_UNITS))]
        lat = tab.floats(_get(sec, name, "lat", str), f"{name}.lat") * au / DEG
        lon = tab.floats(_get(sec, name, "lon", str), f"{name}.lon") * au / DEG
        if "height" in sec and "height_m" in sec:
            raise InputTableError(f"column map: {name}.height_m: give {name}.height (a column) or height_m, not both")
        if "height" in sec:
            h = tab.floats(_get(sec, name, "height", str), f"{name}.height")
        else:
            h = np.full(len(lat), _get(sec, name, "height_m", float, 0.0))
        bad = np.flatnonzero(~(np.abs(lat) <= 90.0) | ~((lon >= -180.0) & (lon <= 360.0)))
        if len(bad):
            i = bad[0]
            raise InputTableError(f"{tab.path}:{tab.lines[i]}: latitude {lat[i]} or longitude {lon[i]} deg out of range")
        return lat, np.where(lon > 180.0, lon - 360.0, lon), h
    cols = _columns(sec, name, "xyz", 3)
    xyz = np.stack([tab.floats(c, f"{name}.xyz") for c in cols], axis=1)
    if kind == "local":
        if local is None:
            raise InputTableError(f"column map: {name}.position = 'local' needs a [local] table (origin and frame)")
        r = local.to_ecef(xyz)
    else:
        r = xyz
    lat, lon, h = frames.lla_from_ecef(r)
    return lat / DEG, lon / DEG, h


# =========================================================================== IMU
def axes_matrix(sec: dict, name: str = "imu") -> NDArray:
    """``C_bs`` (3, 3): body (forward, right, down) from sensor axes, from ``axes`` or ``C_bs``.

    ``axes = ["x", "-y", "-z"]`` says the body's forward axis is the sensor's +x, its right axis
    the sensor's -y and its down axis the sensor's -z (a signed permutation). ``C_bs`` gives the
    matrix itself, rows = body axes in sensor coordinates. Either must be a proper rotation.
    """
    if "axes" in sec and "C_bs" in sec:
        raise InputTableError(f"column map: {name}.C_bs: give {name}.axes or {name}.C_bs, not both")
    if "axes" in sec:
        ax = _get(sec, name, "axes", list)
        C = np.zeros((3, 3))
        ok = len(ax) == 3 and all(isinstance(a, str) for a in ax)
        for i, a in enumerate(ax if ok else []):
            s = a.strip().lower()
            sign = -1.0 if s.startswith("-") else 1.0
            s = s.lstrip("+-")
            if s not in ("x", "y", "z"):
                ok = False
                break
            C[i, "xyz".index(s)] = sign
        if not ok:
            raise InputTableError(f"column map: {name}.axes: expected three of 'x', 'y', 'z' with optional sign "
                                  f"(forward, right, down in sensor axes), got {ax!r}")
        key = f"{name}.axes"
    elif "C_bs" in sec:
        try:
            C = np.array(sec["C_bs"], dtype=float)
        except (TypeError, ValueError):
            C = np.zeros(0)
        if C.shape != (3, 3):
            raise InputTableError(f"column map: {name}.C_bs: expected a 3x3 matrix of numbers, got {sec['C_bs']!r}")
        key = f"{name}.C_bs"
    else:
        return np.eye(3)
    if not np.allclose(C @ C.T, np.eye(3), atol=1e-6) or np.linalg.det(C) < 0:
        raise InputTableError(f"column map: {key}: not a proper rotation (orthonormal, determinant +1): {C.tolist()}; "
                              "a determinant of -1 means a left-handed axis set")
    return C


def _sensor_scale(sec: dict, name: str, which: str, units: dict, pulse_units: dict) -> tuple[str, float]:
    unit = _get(sec, name, f"{which}_unit", str, choices=tuple(units))
    kind, f = units[unit]
    if unit == "pulse":
        w = _get(sec, name, f"{which}_pulse_weight", float)
        pu = _get(sec, name, f"{which}_pulse_unit", str, choices=tuple(pulse_units))
        if not w > 0:
            raise InputTableError(f"column map: {name}.{which}_pulse_weight: expected > 0, got {w}")
        f = w * pulse_units[pu]
    else:
        for k in (f"{which}_pulse_weight", f"{which}_pulse_unit"):
            if k in sec:
                raise InputTableError(f"column map: {name}.{k}: only with {name}.{which}_unit = 'pulse'")
    return kind, f


def _imu(tab: Table, sec: dict, t_ns: NDArray, name: str = "imu") -> tuple[NDArray, NDArray, NDArray, int]:
    """Sample end times (Unix ns), angle and velocity increments in body axes (rad, m/s), rows dropped."""
    gk, gf = _sensor_scale(sec, name, "gyro", GYRO_UNITS, GYRO_PULSE_UNITS)
    ak, af = _sensor_scale(sec, name, "accel", ACCEL_UNITS, ACCEL_PULSE_UNITS)
    C_bs = axes_matrix(sec, name)
    gyro = np.stack([tab.floats(c, f"{name}.gyro") for c in _columns(sec, name, "gyro", 3)], axis=1) * gf
    acc = np.stack([tab.floats(c, f"{name}.accel") for c in _columns(sec, name, "accel", 3)], axis=1) * af
    for arr, key in ((gyro, "gyro"), (acc, "accel")):
        bad = np.flatnonzero(~np.isfinite(arr).all(axis=1))
        if len(bad):
            raise InputTableError(f"{tab.path}:{tab.lines[bad[0]]}: {name}.{key}: non-finite value")
    dt_ns = np.diff(t_ns)
    back = np.flatnonzero(dt_ns <= 0)
    if len(back):
        i = back[0] + 1
        raise InputTableError(f"{tab.path}:{tab.lines[i]}: IMU time does not increase ({t_ns[i - 1]} then {t_ns[i]} ns)")
    if "dt" in sec:
        dt_s = tab.floats(_get(sec, name, "dt", str), f"{name}.dt")
        bad = np.flatnonzero(~(dt_s > 0))
        if len(bad):
            raise InputTableError(f"{tab.path}:{tab.lines[bad[0]]}: {name}.dt: interval {dt_s[bad[0]]} s is not positive")
        keep = slice(0, None)
    else:
        # the interval of sample k is (t_{k-1}, t_k]: the first sample has none and is dropped;
        # so are the samples before the record settles to its rate: a rate read at one instant
        # after a pause at the start (KITTI: 1.9 s) would stand for the whole pause, and a reader
        # takes the first sample as one nominal interval long
        dt_s = np.concatenate([[np.nan], dt_ns / 1e9])
        first = 1
        if len(dt_ns) >= 2:
            long_ = dt_ns > START_GAP_FACTOR * np.median(dt_ns)
            while first < len(dt_ns) and long_[first - 1]:
                first += 1
        keep = slice(first, None)
    dth = gyro if gk == "increment" else gyro * dt_s[:, None]
    dv = acc if ak == "increment" else acc * dt_s[:, None]
    dth, dv = dth[keep] @ C_bs.T, dv[keep] @ C_bs.T
    if not len(dth):
        raise InputTableError(f"{tab.path}: one IMU sample and no {name}.dt column: no interval to integrate over")
    return t_ns[keep], dth, dv, keep.start


def _imu_blocks(t_ns: NDArray) -> list[slice]:
    """Consecutive sample ranges each spanning under 1 s and at most 65535 samples (ImuBlock limits)."""
    out, k, n = [], 0, len(t_ns)
    while k < n:
        e = int(np.searchsorted(t_ns, t_ns[k] + NS_PER_S, side="left"))
        e = min(max(e, k + 1), k + 65535)
        out.append(slice(k, e))
        k = e
    return out


# =========================================================================== import
@dataclass
class ImportResult:
    """What :func:`import_csv` wrote: counts per topic, the start (Unix ns), the span (s) and notes."""

    path: Path
    start_ns: int
    counts: dict[str, int]
    duration_s: float
    notes: list[str]

    @property
    def start_utc(self) -> str:
        """``start_ns`` as ISO-8601 UTC."""
        return utc_iso(self.start_ns)


def import_csv(files: list[str | Path], map_source: str | Path, out_path: str | Path) -> ImportResult:
    """Import tables into an MCAP voyage log.

    Parameters
    ----------
    files : list of path
        Input tables. Each is assigned to the map's table whose ``file`` pattern (a glob on the
        file name) it matches; a map with a single table takes every file.
    map_source : path or str
        The column map (TOML path, or the name of a built-in map such as ``kitti``).
    out_path : path
        The MCAP log to write (atomically).

    Returns
    -------
    ImportResult

    Raises
    ------
    InputTableError
        A key of the map, or a file, line and column of a table, that is wrong.
    """
    data, map_text, map_name = load_map(map_source)
    tb = TimeBase.from_map(data)
    local = LocalFrame.from_map(data)
    paths = [Path(f) for f in files]
    if not paths:
        raise InputTableError("no input files")
    for p in paths:
        if not p.is_file():
            raise InputTableError(f"{p}: no such file")
    assign = _assign(paths, data)
    notes: list[str] = []
    imu = fix = nav = None
    for name, ps in assign.items():
        sec = data[name]
        parts = []
        for p in ps:
            tab = read_table(p, sec, name)
            t = tb.unix_ns(tab, sec, name)
            if name == "imu":
                t, dth, dv, dropped = _imu(tab, sec, t)
                if dropped == 1:
                    notes.append(f"{p.name}: first IMU sample dropped (no interval before it; an imu.dt column would give one)")
                elif dropped > 1:
                    notes.append(f"{p.name}: first {dropped} IMU samples dropped (no interval before the first; the "
                                 f"record pauses after the first {dropped - 1} for more than {START_GAP_FACTOR:g} "
                                 f"median intervals, so their rates cannot stand for the pause)")
                parts.append((t, dth, dv))
            elif name == "gnss":
                parts.append((t, *_positions(tab, sec, name, local), _fix_cov(tab, sec, name)))
            else:
                parts.append((t, *_positions(tab, sec, name, local), *_vel_rpy(tab, sec, name)))
        cat = [np.concatenate(x) for x in zip(*parts)]
        order = np.argsort(cat[0], kind="stable")
        cat = [x[order] for x in cat]
        if name == "imu":
            if len(parts) > 1 and np.any(np.diff(cat[0]) <= 0):
                raise InputTableError("imu: the IMU files overlap in time")
            imu = cat
        elif name == "gnss":
            fix = cat
        else:
            nav = cat
    starts = [int(x[0][0]) for x in (imu, fix, nav) if x is not None and len(x[0])]
    if not starts:
        raise InputTableError("no records in the input files")
    start_ns = min(starts)
    end_ns = max(int(x[0][-1]) for x in (imu, fix, nav) if x is not None and len(x[0]))
    counts = _write(out_path, start_ns, imu, fix, nav, data, tb, map_text, map_name, paths, notes)
    return ImportResult(Path(out_path), start_ns, counts, (end_ns - start_ns) / 1e9, notes)


def _assign(paths: list[Path], data: dict) -> dict[str, list[Path]]:
    tables = [t for t in TABLES if t in data]
    out: dict[str, list[Path]] = {t: [] for t in tables}
    for t in tables:
        if len(tables) > 1 and "file" not in data[t]:
            raise InputTableError(f"column map: {t}.file: required when the map has several tables")
        _get(data[t], t, "file", str, "*")
    for p in paths:
        hits = [t for t in tables if fnmatch.fnmatch(p.name, data[t].get("file", "*"))]
        if not hits:
            pats = ", ".join(f"{t}.file = {data[t].get('file', '*')!r}" for t in tables)
            raise InputTableError(f"{p}: matches no table of the column map ({pats})")
        if len(hits) > 1:
            raise InputTableError(f"{p}: matches several tables of the column map ({', '.join(hits)}); make the file patterns distinct")
        out[hits[0]].append(p)
    for t, ps in out.items():
        if not ps:
            raise InputTableError(f"column map: {t}.file: no input file matches {data[t].get('file', '*')!r}")
    return out


def _fix_cov(tab: Table, sec: dict, name: str) -> NDArray:
    """ENU covariance (n, 9), m^2, from the map's sigmas."""
    n = len(tab.rows)
    if "sigma_enu" in sec:
        if "sigma_m" in sec or "sigma_up_m" in sec:
            raise InputTableError(f"column map: {name}.sigma_enu: give sigma_enu (columns) or sigma_m/sigma_up_m, not both")
        s = np.stack([tab.floats(c, f"{name}.sigma_enu") for c in _columns(sec, name, "sigma_enu", 3)], axis=1)
    else:
        if "sigma_m" not in sec:
            raise InputTableError(f"column map: {name}.sigma_m: required (the horizontal 1-sigma of the fixes, m), "
                                  f"or {name}.sigma_enu columns")
        sh = _get(sec, name, "sigma_m", float)
        sv = _get(sec, name, "sigma_up_m", float, sh)
        for key, x in (("sigma_m", sh), ("sigma_up_m", sv)):
            if not x > 0:
                raise InputTableError(f"column map: {name}.{key}: expected > 0, got {x}")
        s = np.tile([sh, sh, sv], (n, 1))
    bad = np.flatnonzero(~(s > 0).all(axis=1))
    if len(bad):
        raise InputTableError(f"{tab.path}:{tab.lines[bad[0]]}: {name}.sigma_enu: sigma must be > 0, got {s[bad[0]].tolist()}")
    cov = np.zeros((n, 9))
    cov[:, 0], cov[:, 4], cov[:, 8] = s[:, 0] ** 2, s[:, 1] ** 2, s[:, 2] ** 2
    return cov


def _vel_rpy(tab: Table, sec: dict, name: str) -> tuple[NDArray, NDArray]:
    """NED velocity (n, 3), m/s, and roll, pitch, heading (n, 3), deg."""
    vu = SPEED_UNITS[_get(sec, name, "vel_unit", str, "m/s", tuple(SPEED_UNITS))]
    vf = _get(sec, name, "vel_frame", str, "ned", ("ned", "enu"))
    v = np.stack([tab.floats(c, f"{name}.vel") for c in _columns(sec, name, "vel", 3)], axis=1) * vu
    if vf == "enu":
        v = v[:, [1, 0, 2]] * np.array([1.0, 1.0, -1.0])
    au = ANGLE_UNITS[_get(sec, name, "rpy_unit", str, "deg", tuple(ANGLE_UNITS))]
    rpy = np.stack([tab.floats(c, f"{name}.rpy") for c in _columns(sec, name, "rpy", 3)], axis=1) * au / DEG
    rpy[:, 2] %= 360.0
    return v, rpy


def _write(out_path, start_ns, imu, fix, nav, data, tb, map_text, map_name, paths, notes) -> dict[str, int]:
    """Write every record in time order across topics."""
    fix_topic = data.get("gnss", {}).get("topic", "/fix")
    nav_topic = data.get("ins", {}).get("topic", "/ins/nav")
    kind = data.get("gnss", {}).get("kind", "gnss")
    # one event per IMU block, fix and nav record: (time, source, index)
    ev_t, ev_src, ev_i = [], [], []
    blocks: list[slice] = []
    if imu is not None:
        blocks = _imu_blocks(imu[0])
        ev_t.append(np.array([imu[0][b.start] for b in blocks], np.int64))
        ev_src.append(np.zeros(len(blocks), int))
        ev_i.append(np.arange(len(blocks)))
        try:
            th_c = CountEncoder(Q_DTHETA_RAD).encode(imu[1])
            v_c = CountEncoder(Q_DV_MPS).encode(imu[2])
        except ValueError as e:
            raise InputTableError(f"imu: {e}; check imu.gyro_unit, imu.accel_unit and imu.dt") from None
    for src, tab in ((1, fix), (2, nav)):
        if tab is not None:
            ev_t.append(tab[0])
            ev_src.append(np.full(len(tab[0]), src))
            ev_i.append(np.arange(len(tab[0])))
    t_all, s_all, i_all = (np.concatenate(x) for x in (ev_t, ev_src, ev_i))
    order = np.lexsort((i_all, s_all, t_all))
    s_all, i_all = s_all[order], i_all[order]
    run_starts = np.flatnonzero(np.r_[True, s_all[1:] != s_all[:-1]])
    run_ends = np.r_[run_starts[1:], len(s_all)]
    with LogWriter(out_path, start_ns) as w:
        for a, b in zip(run_starts, run_ends):
            src, idx = s_all[a], i_all[a:b]
            if src == 0:
                for k in idx:
                    sl = blocks[k]
                    w.write_imu(imu[0][sl] - start_ns, th_c[sl], v_c[sl], block=sl.stop - sl.start)
            elif src == 1:
                t, lat, lon, h, cov = (x[idx] for x in fix)
                w.write_fixes(fix_topic, t - start_ns, lat, lon, h, cov, kind)
            else:
                t, lat, lon, h, v, rpy = (x[idx] for x in nav)
                w.write_nav(nav_topic, t - start_ns, lat, lon, h, v, rpy)
        meta = {"start_ns": str(start_ns), "source": "import-csv", "start_utc": utc_iso(start_ns),
                "ins_fg_version": __version__, "map_toml": map_text, "map": map_name,
                "files_json": json.dumps([p.name for p in paths]), "notes_json": json.dumps(notes)}
        if imu is not None and len(imu[0]) > 1:
            meta["imu_dt_ns"] = str(int(np.median(np.diff(imu[0]))))
            meta["imu_axes"] = "frd"
            meta["C_bs_json"] = json.dumps(axes_matrix(data["imu"]).tolist())
        w.add_metadata("ins_fg.log", meta)
    counts = {}
    if imu is not None:
        counts["/imu"] = int(len(imu[0]))
    if fix is not None:
        counts[fix_topic] = int(len(fix[0]))
    if nav is not None:
        counts[nav_topic] = int(len(nav[0]))
    return counts

