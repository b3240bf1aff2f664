"""Export navigation topics and fixes to CSV, GeoJSON and GPX 1.1 for GIS and charting tools.

What is exported (see docs/export.md):

* every ``ins_fg.NavSolution`` topic (``/truth/nav``, ``/ins/nav``, ``/solution/nav``, ...): one
  row, vertex or track point per record, with the 1-sigma fields where the record has them
  (``pos_sigma_ned_m``, ``vel_sigma_ned_mps``, ``rpy_sigma_deg``);
* every ``foxglove.LocationFix`` topic (``/fix``, ...): one row, Point or waypoint per fix, with
  the 1-sigma east, north and up from its covariance. A LocationFix topic ``X/fix`` is left out
  when ``X/nav`` is exported, since it repeats that track (``/solution/fix`` is the smoothed
  track drawn for Foxglove's map).

Times: each record's UTC time is its MCAP log time (Unix ns, ``start_ns + t_ns``) for nav records
and its ``timestamp`` for fixes, written as ISO-8601 UTC. ``t_s`` is seconds since the voyage
start: the record's own ``t_s``, or for a fix its time minus ``start_ns`` (metadata
``ins_fg.run`` or ``ins_fg.log`` of its file; a solution file, which has neither, takes the voyage
log's). The output is written atomically.
"""
from __future__ import annotations

import csv
import io
import json
import math
import struct
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from .. import __version__
from ..errors import LogError
from .atomic import write_text_atomic
from .utc import utc_iso

FORMATS = ("csv", "geojson", "gpx")
_EXT = {".csv": "csv", ".geojson": "geojson", ".json": "geojson", ".gpx": "gpx"}
GPX_NS = "http://www.topografix.com/GPX/1/1"
EXT_NS = "https://github.com/ins-fg/ins-fg/gpx-extensions/1"
"""Namespace of the ins-fg GPX extension elements (heading, speed, sigmas)."""

CSV_COLUMNS = ["topic", "type", "t_s", "time_utc", "lat_deg", "lon_deg", "height_m",
               "vel_n_mps", "vel_e_mps", "vel_d_mps", "roll_deg", "pitch_deg", "heading_deg",
               "sigma_n_m", "sigma_e_m", "sigma_d_m", "sigma_vn_mps", "sigma_ve_mps", "sigma_vd_mps",
               "sigma_roll_deg", "sigma_pitch_deg", "sigma_heading_deg", "fix_kind"]
"""The CSV layout: one file, one row per record, sorted by time; empty cells where a record has no value."""


@dataclass
class Track:
    """One exported topic as arrays (n records).

    ``kind`` is ``"nav"`` or ``"fix"``. ``utc_ns`` is Unix time (int64 ns), ``t_s`` seconds since
    the voyage start. ``vel_ned_mps``/``rpy_deg`` are (n, 3) for nav tracks, ``None`` for fixes.
    ``sigma`` maps ``pos_ned_m``, ``vel_ned_mps``, ``rpy_deg`` to (n, 3) 1-sigma arrays; a fix's
    ``pos_ned_m`` is its covariance's north, east and up sigma. ``fix_kind`` is the LocationFix
    ``frame_id``.
    """

    topic: str
    kind: str
    utc_ns: NDArray
    t_s: NDArray
    lat_deg: NDArray
    lon_deg: NDArray
    height_m: NDArray
    vel_ned_mps: NDArray | None = None
    rpy_deg: NDArray | None = None
    sigma: dict[str, NDArray] = field(default_factory=dict)
    fix_kind: list[str] | None = None

    def __len__(self) -> int:
        return len(self.t_s)


def read_tracks(paths: list[str | Path], topics: list[str] | None = None) -> tuple[list[Track], list[str]]:
    """The nav and fix topics of a voyage log and optional solution files, and read warnings.

    Raises
    ------
    LogError
        A file that is missing or not MCAP, a topic in two files, a requested topic that is not
        there, or a file without a start time (metadata ``ins_fg.run`` / ``ins_fg.log``).
    """
    from mcap.exceptions import McapError

    from .mcap_log import iter_records

    warnings: list[str] = []
    nav: dict[str, tuple[list, list]] = {}
    fix: dict[str, tuple[list, list]] = {}
    starts: dict[str, int | None] = {}
    owner: dict[str, str] = {}
    first_start = None
    for path in map(Path, paths):
        if not path.is_file():
            raise LogError(f"{path}: no such file")
        meta: dict[str, dict[str, str]] = {}
        here: dict[str, tuple[str, list, list]] = {}
        with open(path, "rb") as f:
            if f.read(8) != b"\x89MCAP0\r\n":
                raise LogError(f"{path}: not an MCAP file")
            f.seek(0)
            try:
                for rec in iter_records(f):
                    if rec[0] == "meta":
                        meta[rec[1]] = rec[2]
                        continue
                    _, sch, ch, msg = rec
                    name = sch.name if sch is not None else ""
                    if ch.message_encoding != "json" or name not in ("ins_fg.NavSolution", "foxglove.LocationFix"):
                        continue
                    slot = here.setdefault(ch.topic, (name, [], []))
                    slot[1].append(msg.log_time)
                    slot[2].append(json.loads(msg.data))
            except (McapError, struct.error, EOFError, ValueError) as e:
                warnings.append(f"{path}: truncated or corrupt ({type(e).__name__}: {e}); exported what was read")
        start = None
        for m in ("ins_fg.run", "ins_fg.log"):
            if "start_ns" in meta.get(m, {}):
                start = int(meta[m]["start_ns"])
                break
        if first_start is None:
            first_start = start
        for topic, (name, lt, recs) in here.items():
            if topic in owner:
                raise LogError(f"topic {topic} is in both {owner[topic]} and {path}; export them separately")
            owner[topic] = str(path)
            (nav if name == "ins_fg.NavSolution" else fix)[topic] = (lt, recs)
            starts[topic] = start
    chosen = list(nav) + [t for t in fix if not (t.endswith("/fix") and t[: -len("fix")] + "nav" in nav)]
    if topics is not None:
        missing = [t for t in topics if t not in nav and t not in fix]
        if missing:
            raise LogError(f"topics {missing} not in the files (nav and fix topics there: {sorted(nav) + sorted(fix)})")
        chosen = [t for t in topics]
    tracks = []
    for t in chosen:
        if t in nav:
            tracks.append(_nav_track(t, *nav[t]))
        else:
            start = starts[t] if starts[t] is not None else first_start
            if start is None:
                raise LogError(f"{owner[t]}: no start time (metadata ins_fg.run or ins_fg.log start_ns) for the fixes on {t}")
            tracks.append(_fix_track(t, *fix[t], start))
    if not tracks:
        raise LogError(f"{', '.join(map(str, paths))}: no navigation or fix topics to export")
    return tracks, warnings


def _nav_track(topic: str, log_time: list[int], recs: list[dict]) -> Track:
    a = {k: np.array([r[k] for r in recs], float) for k in ("t_s", "lat_deg", "lon_deg", "height_m", "vel_ned_mps", "rpy_deg")}
    sig = {}
    for key, name in (("pos_sigma_ned_m", "pos_ned_m"), ("vel_sigma_ned_mps", "vel_ned_mps"), ("rpy_sigma_deg", "rpy_deg")):
        if all(key in r for r in recs):
            sig[name] = np.array([r[key] for r in recs], float)
    return Track(topic, "nav", np.array(log_time, np.int64), a["t_s"], a["lat_deg"], a["lon_deg"], a["height_m"],
                 a["vel_ned_mps"], a["rpy_deg"], sig)


def _fix_track(topic: str, log_time: list[int], recs: list[dict], start_ns: int) -> Track:
    utc = np.array([r["timestamp"]["sec"] * 1_000_000_000 + r["timestamp"]["nsec"] for r in recs], np.int64)
    cov = np.array([r["position_covariance"] for r in recs], float).reshape(-1, 9)
    s_enu = np.sqrt(cov[:, [0, 4, 8]])
    return Track(topic, "fix", utc, (utc - start_ns) / 1e9, np.array([r["latitude"] for r in recs], float),
                 np.array([r["longitude"] for r in recs], float), np.array([r["altitude"] for r in recs], float),
                 sigma={"pos_ned_m": s_enu[:, [1, 0, 2]]}, fix_kind=[r.get("frame_id", "") for r in recs])


# =========================================================================== writers
def _num(x: float) -> float | None:
    """A JSON-safe number: NaN and infinities become null."""
    x = float(x)
    return x if math.isfinite(x) else None


def _cell(x: float) -> str:
    x = float(x)
    return repr(x) if math.isfinite(x) else ""


def to_csv(tracks: list[Track]) -> str:
    """CSV text, columns :data:`CSV_COLUMNS`, rows sorted by time (then topic order)."""
    rows = []
    for k, tr in enumerate(tracks):
        for i in range(len(tr)):
            r = {"topic": tr.topic, "type": tr.kind, "t_s": _cell(tr.t_s[i]), "time_utc": utc_iso(tr.utc_ns[i]),
                 "lat_deg": _cell(tr.lat_deg[i]), "lon_deg": _cell(tr.lon_deg[i]), "height_m": _cell(tr.height_m[i])}
            if tr.vel_ned_mps is not None:
                r.update(zip(("vel_n_mps", "vel_e_mps", "vel_d_mps"), map(_cell, tr.vel_ned_mps[i])))
                r.update(zip(("roll_deg", "pitch_deg", "heading_deg"), map(_cell, tr.rpy_deg[i])))
            for key, cols in (("pos_ned_m", ("sigma_n_m", "sigma_e_m", "sigma_d_m")),
                              ("vel_ned_mps", ("sigma_vn_mps", "sigma_ve_mps", "sigma_vd_mps")),
                              ("rpy_deg", ("sigma_roll_deg", "sigma_pitch_deg", "sigma_heading_deg"))):
                if key in tr.sigma:
                    r.update(zip(cols, map(_cell, tr.sigma[key][i])))
            if tr.fix_kind is not None:
                r["fix_kind"] = tr.fix_kind[i]
            rows.append((int(tr.utc_ns[i]), k, i, r))
    rows.sort(key=lambda x: x[:3])
    buf = io.StringIO()
    w = csv.DictWriter(buf, CSV_COLUMNS, restval="", lineterminator="\n")
    w.writeheader()
    w.writerows(r for *_, r in rows)
    return buf.getvalue()


def to_geojson(tracks: list[Track]) -> str:
    """GeoJSON (RFC 7946) FeatureCollection: a LineString per nav topic (a Point if it has one
    record), a Point per fix; coordinates [lon, lat, height_m] (WGS-84)."""
    feats = []
    for tr in tracks:
        coords = [[_num(lo), _num(la), _num(h)] for lo, la, h in zip(_lon180(tr.lon_deg), tr.lat_deg, tr.height_m)]
        if tr.kind == "nav":
            props = {"topic": tr.topic, "type": "nav", "records": len(tr), "t_s": [_num(x) for x in tr.t_s],
                     "time_utc": [utc_iso(t) for t in tr.utc_ns],
                     "vel_ned_mps": [[_num(x) for x in v] for v in tr.vel_ned_mps],
                     "rpy_deg": [[_num(x) for x in v] for v in tr.rpy_deg]}
            for key, arr in tr.sigma.items():
                props[f"sigma_{key}"] = [[_num(x) for x in v] for v in arr]
            geom = {"type": "LineString", "coordinates": coords} if len(coords) > 1 else \
                {"type": "Point", "coordinates": coords[0]}
            feats.append({"type": "Feature", "geometry": geom, "properties": props})
        else:
            s = tr.sigma["pos_ned_m"]
            for i, c in enumerate(coords):
                feats.append({"type": "Feature", "geometry": {"type": "Point", "coordinates": c},
                              "properties": {"topic": tr.topic, "type": "fix", "fix_kind": tr.fix_kind[i],
                                             "t_s": _num(tr.t_s[i]), "time_utc": utc_iso(tr.utc_ns[i]),
                                             "sigma_north_m": _num(s[i, 0]), "sigma_east_m": _num(s[i, 1]),
                                             "sigma_up_m": _num(s[i, 2])}})
    fc = {"type": "FeatureCollection", "features": feats}
    return json.dumps(fc, allow_nan=False, separators=(",", ":")) + "\n"


def _lon180(lon_deg: NDArray) -> NDArray:
    """Longitude in [-180, 180), deg (GPX forbids 180); values already in range are unchanged."""
    lon = np.asarray(lon_deg, float)
    return np.where((lon >= 180.0) | (lon < -180.0), (lon + 180.0) % 360.0 - 180.0, lon)


def to_gpx(tracks: list[Track]) -> str:
    """GPX 1.1: a waypoint per fix (``wpt``, first, as the schema orders them), a track per nav
    topic with one ``trkpt`` per record; times ISO-8601 UTC; heading, speed and sigmas in
    ``extensions`` (namespace :data:`EXT_NS`)."""
    ET.register_namespace("", GPX_NS)
    ET.register_namespace("insfg", EXT_NS)
    g, x = f"{{{GPX_NS}}}", f"{{{EXT_NS}}}"
    root = ET.Element(g + "gpx", {"version": "1.1", "creator": f"ins-fg {__version__}"})
    md = ET.SubElement(root, g + "metadata")
    ET.SubElement(md, g + "name").text = ", ".join(t.topic for t in tracks)
    t0 = min(int(t.utc_ns[0]) for t in tracks if len(t))
    ET.SubElement(md, g + "time").text = utc_iso(t0)

    def point(parent, tag, tr, i, lon):
        p = ET.SubElement(parent, g + tag, {"lat": repr(float(tr.lat_deg[i])), "lon": repr(float(lon))})
        if math.isfinite(tr.height_m[i]):
            ET.SubElement(p, g + "ele").text = repr(float(tr.height_m[i]))
        ET.SubElement(p, g + "time").text = utc_iso(tr.utc_ns[i])
        return p

    def extensions(p, values: dict[str, float]):
        vals = {k: v for k, v in values.items() if math.isfinite(v)}
        if vals:
            e = ET.SubElement(p, g + "extensions")
            for k, v in vals.items():
                ET.SubElement(e, x + k).text = repr(float(v))

    for tr in tracks:
        if tr.kind != "fix":
            continue
        s = tr.sigma["pos_ned_m"]
        for i, lon in enumerate(_lon180(tr.lon_deg)):
            p = point(root, "wpt", tr, i, lon)
            ET.SubElement(p, g + "name").text = f"{tr.topic} {i}"
            ET.SubElement(p, g + "src").text = tr.topic
            ET.SubElement(p, g + "type").text = tr.fix_kind[i]
            extensions(p, {"sigma_north_m": s[i, 0], "sigma_east_m": s[i, 1], "sigma_up_m": s[i, 2]})
    for tr in tracks:
        if tr.kind != "nav":
            continue
        trk = ET.SubElement(root, g + "trk")
        ET.SubElement(trk, g + "name").text = tr.topic
        seg = ET.SubElement(trk, g + "trkseg")
        speed = np.hypot(tr.vel_ned_mps[:, 0], tr.vel_ned_mps[:, 1])
        for i, lon in enumerate(_lon180(tr.lon_deg)):
            p = point(seg, "trkpt", tr, i, lon)
            vals = {"t_s": tr.t_s[i], "heading_deg": tr.rpy_deg[i, 2], "speed_mps": speed[i]}
            for key, names in (("pos_ned_m", ("sigma_n_m", "sigma_e_m", "sigma_d_m")),
                               ("rpy_deg", ("sigma_roll_deg", "sigma_pitch_deg", "sigma_heading_deg"))):
                if key in tr.sigma:
                    vals.update(zip(names, tr.sigma[key][i]))
            extensions(p, vals)
    ET.indent(root, space=" ")
    return '<?xml version="1.0" encoding="UTF-8"?>\n' + ET.tostring(root, encoding="unicode") + "\n"


def export(paths: list[str | Path], out_path: str | Path, fmt: str | None = None,
           topics: list[str] | None = None) -> dict:
    """Export a voyage log (and optional solution files) to ``out_path``.

    Parameters
    ----------
    paths : list of path
        The voyage log first, then any solution files.
    out_path : path
        Output file, written atomically.
    fmt : {"csv", "geojson", "gpx"}, optional
        Default: from the extension of ``out_path``.
    topics : list of str, optional
        Only these nav or fix topics (default: every nav topic and every fix topic that does not
        repeat a nav topic).

    Returns
    -------
    dict
        ``format``, ``counts`` (records per topic) and ``warnings``.
    """
    if fmt is None:
        fmt = _EXT.get(Path(out_path).suffix.lower())
        if fmt is None:
            raise LogError(f"{out_path}: cannot tell the format from the extension; give --format csv, geojson or gpx")
    if fmt not in FORMATS:
        raise LogError(f"format {fmt!r}: expected one of {', '.join(FORMATS)}")
    tracks, warnings = read_tracks(list(paths), topics)
    text = {"csv": to_csv, "geojson": to_geojson, "gpx": to_gpx}[fmt](tracks)
    write_text_atomic(out_path, text)
    return {"format": fmt, "counts": {t.topic: len(t) for t in tracks}, "warnings": warnings}
