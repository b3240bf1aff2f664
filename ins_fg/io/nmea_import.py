"""NMEA 0183 import: ship navigation logs into a voyage log (MCAP).

:func:`import_nmea` reads NMEA files line by line (:func:`~ins_fg.io.nmea.parse_line`), times
each file's records (ZDA/RMC dates, time of day with midnight rollover, the receive prefix,
jumps back skipped), gives them roles with a device map (INS, GNSS, gyrocompass, speed log,
echo sounder, depth gauge), builds ``/ins/nav``, ``/fix``, ``/heading``, ``/log``,
``/sounder``, ``/depth`` and ``/rot``, sorts them by time and writes them with
:class:`~ins_fg.io.mcap_log.LogWriter`. Bad lines never stop an import: each is skipped and
counted by reason. See docs/nmea.md.
"""
from __future__ import annotations

import datetime as _dt
import fnmatch
import json
import math
import re
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .. import __version__
from ..errors import DeviceMapError, NmeaError
from ..units import KNOT, NS_PER_S
from .nmea import DAY_NS, ParsedLine, Record, Skip, days_ns, parse_line
from .utc import utc_iso

BACK_TOLERANCE_NS = NS_PER_S
BACK_RESET_RUN = 20
"""After this many lines of one time source in a row that jumped back, its clock is taken as reset."""

UERE_M = {1: 4.0, 2: 1.0, 3: 2.0, 4: 0.02, 5: 0.25, 9: 1.0}
"""1-sigma user-equivalent range error (m) by GGA fix quality: the HDOP-based sigma model."""
HDOP_ASSUMED = 2.0
NO_ALT_SIGMA_M = 100.0
REJECTED_QUALITY = {0: "quality 0 (invalid)", 6: "quality 6 (dead reckoning)", 7: "quality 7 (manual)",
                    8: "quality 8 (simulator)"}


# ============================================================================ device map
ROLES = ("ins", "gnss", "gyrocompass", "log", "sounder", "depth")
_GNSS_TALKERS = ["GP", "GN", "GL", "GA", "GB", "BD", "GQ", "GI"]
DEFAULT_DEVICES: dict[str, dict[str, Any]] = {
    "ins": {"files": ["*seap*", "*seapath*", "*phins*", "*octans*", "*ixblue*", "*posmv*", "*pos_mv*"],
            "talkers": ["IN", "PSXN", "PASHR", "PHTRO", "PIXSE"], "infer": True, "max_gap_s": 1.0},
    "gnss": {"files": ["*gps*", "*gnss*"], "talkers": list(_GNSS_TALKERS)},
    "gyrocompass": {"files": ["*gyr*"], "talkers": ["HE", "HN"], "kind": "gyrocompass", "sigma_deg": 0.5},
    "log": {"files": ["*adcp*", "*dvl*", "*speedlog*"], "talkers": ["VW", "VD", "VM", "PUHAW"],
            "kind": "auto", "uvh_reference": "water", "uvh_unit": "kn", "sigma_mps": 0.1},
    "sounder": {"files": ["*sounder*", "*echo*", "*sbes*"], "talkers": ["SD", "SS"], "sigma_m": 0.0},
    "depth": {"files": [], "talkers": ["PIXSE"], "sigma_m": 0.1},
}
"""Roles, what identifies each (file-name globs, talker IDs) and their options; see docs/nmea.md."""

_CHOICES = {("gyrocompass", "kind"): ("gyrocompass", "gnss"), ("log", "kind"): ("auto", "em", "doppler"),
            ("log", "uvh_reference"): ("water", "ground"), ("log", "uvh_unit"): ("mps", "kn")}


def load_devices(path: str | Path | None) -> dict[str, dict[str, Any]]:
    """The device map: the defaults, with each key given in ``path`` (TOML) replacing its default.

    Raises
    ------
    DeviceMapError
        A missing file, invalid TOML, an unknown role or key, or a value of the wrong type,
        naming the key.
    """
    dev = {r: {k: (list(v) if isinstance(v, list) else v) for k, v in d.items()} for r, d in DEFAULT_DEVICES.items()}
    if path is None:
        return dev
    p = Path(path)
    if not p.is_file():
        raise DeviceMapError(f"device map {p}: no such file")
    try:
        data = tomllib.loads(p.read_text())
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as e:
        raise DeviceMapError(f"device map {p}: invalid TOML: {e}") from None
    for role, tab in data.items():
        if role not in dev:
            raise DeviceMapError(f"device map {p}: unknown key '{role}' (roles: {', '.join(ROLES)})")
        if not isinstance(tab, dict):
            raise DeviceMapError(f"device map {p}: '{role}' must be a table [{role}]")
        for key, val in tab.items():
            where = f"device map {p}: key '{role}.{key}'"
            if key not in dev[role]:
                raise DeviceMapError(f"{where}: unknown key (keys of [{role}]: {', '.join(dev[role])})")
            default = dev[role][key]
            if isinstance(default, list):
                if not isinstance(val, list) or not all(isinstance(x, str) for x in val):
                    raise DeviceMapError(f"{where}: expected a list of strings, got {val!r}")
                val = [x.upper() for x in val] if key == "talkers" else list(val)
            elif isinstance(default, bool):
                if not isinstance(val, bool):
                    raise DeviceMapError(f"{where}: expected true or false, got {val!r}")
            elif isinstance(default, float):
                if isinstance(val, bool) or not isinstance(val, (int, float)) or not val >= 0 or \
                        (key != "sigma_m" and not val > 0):
                    raise DeviceMapError(f"{where}: expected a positive number, got {val!r}")
                val = float(val)
            elif isinstance(default, str):
                ch = _CHOICES[(role, key)]
                if val not in ch:
                    raise DeviceMapError(f"{where}: expected one of {', '.join(ch)}, got {val!r}")
            dev[role][key] = val
    return dev


def _file_roles(name: str, dev: dict) -> set[str]:
    low = name.lower()
    return {r for r in ROLES if any(fnmatch.fnmatchcase(low, g.lower()) for g in dev[r]["files"])}


# ============================================================================ time assembly
@dataclass
class _Timed:
    t_ns: int
    rec: Record
    stream: int
    dev_ns: int | None = None


@dataclass
class _FileStats:
    name: str
    lines: int = 0
    used: int = 0
    skipped: dict[str, int] = field(default_factory=dict)
    no_checksum: int = 0
    prefix_unparsed: int = 0
    offsets_ns: list[int] = field(default_factory=list)
    roles: list[str] = field(default_factory=list)

    def skip(self, reason: str) -> None:
        self.skipped[reason] = self.skipped.get(reason, 0) + 1


def _nearest_day(ref_ns: int, tod_ns: int) -> int:
    """The time with this time of day nearest to ``ref_ns`` (handles midnight either way)."""
    day0 = (ref_ns // DAY_NS) * DAY_NS
    cands = (day0 - DAY_NS + tod_ns, day0 + tod_ns, day0 + DAY_NS + tod_ns)
    return min(cands, key=lambda c: abs(c - ref_ns))


def _time_file(parsed: list[ParsedLine], st: _FileStats, stream: int, date_hint: _dt.date | None,
               time_source: str) -> list[_Timed]:
    """Absolute times for one file's records, in file order; skipped ones are counted in ``st``."""
    ref0 = None
    for pl in parsed:
        r = pl.record
        if r.date is not None and r.tod_ns is not None:
            ref0 = days_ns(r.date) + r.tod_ns
            break
        if pl.prefix_ns is not None:
            ref0 = pl.prefix_ns
            break
    if ref0 is None and date_hint is not None:
        ref0 = days_ns(date_hint) + DAY_NS // 2
    out: list[_Timed] = []
    last_dev: int | None = None
    maxima: dict[str, int] = {}
    back_run: dict[str, int] = {}
    for pl in parsed:
        r = pl.record
        dev_ns = None
        if r.tod_ns is not None:
            if r.date is not None:
                dev_ns = days_ns(r.date) + r.tod_ns
            else:
                ref = pl.prefix_ns if pl.prefix_ns is not None else (last_dev if last_dev is not None else ref0)
                if ref is None:
                    st.skip("no_date")
                    continue
                dev_ns = _nearest_day(ref, r.tod_ns)
        if time_source == "receive" and pl.prefix_ns is not None:
            t, src = pl.prefix_ns, "prefix"
        elif dev_ns is not None:
            t, src = dev_ns, "device"
        elif pl.prefix_ns is not None:
            t, src = pl.prefix_ns, "prefix"
        elif last_dev is not None:
            t, src = last_dev, "device"
        else:
            st.skip("no_time")
            continue
        mx = maxima.get(src)
        if mx is not None and t < mx - BACK_TOLERANCE_NS:
            back_run[src] = back_run.get(src, 0) + 1
            if back_run[src] <= BACK_RESET_RUN:
                st.skip("time_jumped_back")
                continue
            mx = None                   # the clock was reset: follow it
        back_run[src] = 0
        maxima[src] = t if mx is None else max(mx, t)
        if dev_ns is not None:
            last_dev = dev_ns
            if pl.prefix_ns is not None:
                st.offsets_ns.append(pl.prefix_ns - dev_ns)
        out.append(_Timed(t, r, stream, dev_ns))
    return out


# ============================================================================ outputs
def _nearest_idx(t_src: np.ndarray, t_q: np.ndarray, tol_ns: int) -> tuple[np.ndarray, np.ndarray]:
    """Index of the nearest ``t_src`` (sorted) to each ``t_q``, and whether it is within ``tol_ns``."""
    if len(t_src) == 0:
        return np.zeros(len(t_q), int), np.zeros(len(t_q), bool)
    j = np.clip(np.searchsorted(t_src, t_q), 1, max(len(t_src) - 1, 1))
    j0 = np.clip(j - 1, 0, len(t_src) - 1)
    j1 = np.clip(j, 0, len(t_src) - 1)
    pick = np.where(np.abs(t_src[j0] - t_q) <= np.abs(t_src[j1] - t_q), j0, j1)
    return pick, np.abs(t_src[pick] - t_q) <= tol_ns


def _height(rec: Record, counts: dict) -> tuple[float, bool]:
    """Ellipsoidal height (m) of a position record, and whether it is known."""
    v = rec.values
    if rec.stype == "GGA" and v.get("alt_msl_m") is not None:
        if v.get("geoid_sep_m") is None:
            counts["geoid_separation_absent"].add(id(rec))
            return v["alt_msl_m"], True
        return v["alt_msl_m"] + v["geoid_sep_m"], True
    if rec.stype == "PIXSE,POSITI" and v.get("height_m") is not None:
        return v["height_m"], True
    counts["no_altitude"].add(id(rec))
    return 0.0, False


def _dedupe(items: list[_Timed], prio: dict[str, int]) -> list[_Timed]:
    """One record per (stream, device time or else log time): the type ranking first in ``prio``."""
    best: dict[tuple[int, int], _Timed] = {}
    for it in items:
        k = (it.stream, it.t_ns if it.dev_ns is None else it.dev_ns)
        if k not in best or prio.get(it.rec.stype, 9) < prio.get(best[k].rec.stype, 9):
            best[k] = it
    return sorted(best.values(), key=lambda x: x.t_ns)


_POS_PRIO = {"GGA": 0, "PIXSE,POSITI": 1, "RMC": 2, "GLL": 3}


def _fix_quality(rec: Record) -> int:
    if rec.stype == "GGA":
        return rec.values["quality"]
    mode = rec.values.get("mode", "")
    return {"D": 2, "R": 4, "F": 5, "E": 6, "M": 7, "S": 8, "P": 3}.get(mode, 1)


def _build_fixes(items: list[_Timed], gst: list[_Timed], counts: dict) -> list[tuple]:
    out = []
    gst_by_stream: dict[int, tuple[np.ndarray, list[_Timed]]] = {}
    for k in {g.stream for g in gst}:
        gs = sorted((g for g in gst if g.stream == k), key=lambda x: x.t_ns)
        gst_by_stream[k] = (np.array([g.t_ns for g in gs], np.int64), gs)
    for it in _dedupe(items, _POS_PRIO):
        r = it.rec
        q = _fix_quality(r)
        if q in REJECTED_QUALITY:
            key = REJECTED_QUALITY[q]
            counts["fixes_rejected"][key] = counts["fixes_rejected"].get(key, 0) + 1
            continue
        h, known = _height(r, counts)
        g = None
        if it.stream in gst_by_stream:
            tg, gs = gst_by_stream[it.stream]
            j, ok = _nearest_idx(tg, np.array([it.t_ns], np.int64), NS_PER_S // 2)
            g = gs[j[0]] if ok[0] else None
        if g is not None:
            se, sn = g.rec.values["sigma_east_m"], g.rec.values["sigma_north_m"]
            su = g.rec.values["sigma_up_m"] or 2.0 * max(se, sn)
            counts["fix_sigma"]["gst"] += 1
        else:
            hdop = r.values.get("hdop")
            if hdop is None or hdop <= 0:
                hdop = HDOP_ASSUMED
                counts["fix_sigma"]["hdop_assumed"] += 1
            else:
                counts["fix_sigma"]["hdop"] += 1
            uere = UERE_M.get(q, UERE_M[1])
            se = sn = hdop * uere / math.sqrt(2.0)
            su = 1.5 * hdop * uere
        if not known:
            su = NO_ALT_SIGMA_M
        out.append((it.t_ns, "/fix", (r.values["lat_deg"], r.values["lon_deg"], h, (se ** 2, sn ** 2, su ** 2))))
    return out


def _series(items: list[_Timed], get) -> tuple[np.ndarray, list]:
    items = sorted(items, key=lambda x: x.t_ns)
    return np.array([i.t_ns for i in items], np.int64), [get(i.rec) for i in items]


def _apply_psxn20(items: list[_Timed], counts: dict) -> list[_Timed]:
    """Drop INS values that the Seapath's latest PSXN,20 quality flags call invalid (2)."""
    q: dict[int, dict] = {}
    out = []
    for it in sorted(items, key=lambda x: x.t_ns):
        r = it.rec
        if r.kind == "quality":
            q[it.stream] = r.values
            continue
        fl = q.get(it.stream)
        if fl is not None:
            bad = (r.kind in ("position", "velocity_cog", "velocity_ned") and fl["horiz_q"] == 2) or \
                  (r.kind == "heading" and fl["heading_q"] == 2) or \
                  (r.kind == "attitude" and fl["roll_pitch_q"] == 2)
            if bad:
                counts["ins_flagged_invalid"] += 1
                continue
            if r.kind == "attitude" and fl["heading_q"] == 2 and "heading_deg" in r.values:
                counts["ins_flagged_invalid"] += 1          # keep roll and pitch, drop the heading
                vals = {k: v for k, v in r.values.items() if k != "heading_deg"}
                it = _Timed(it.t_ns, Record(r.stype, r.talker, r.kind, vals, r.tod_ns, r.date), it.stream, it.dev_ns)
        out.append(it)
    return out


def _build_ins(items: list[_Timed], max_gap_s: float, counts: dict) -> list[tuple]:
    items = _apply_psxn20(items, counts)
    pos = _dedupe([i for i in items if i.rec.kind == "position"], _POS_PRIO)
    if not pos:
        return []
    tol = int(round(max_gap_s * 1e9))
    ned = [i for i in items if i.rec.kind == "velocity_ned"]
    if ned:
        tv, vv = _series(ned, lambda r: r.values["vel_ned_mps"])
    else:
        cog = [i for i in items if "sog_mps" in i.rec.values]
        tv, vv = _series(cog, lambda r: [r.values["sog_mps"] * math.cos(math.radians(r.values["cog_deg"])),
                                         r.values["sog_mps"] * math.sin(math.radians(r.values["cog_deg"])), 0.0])
    th, hv = _series([i for i in items if "heading_deg" in i.rec.values and i.rec.kind in ("heading", "attitude")],
                     lambda r: r.values["heading_deg"])
    ta, av = _series([i for i in items if i.rec.kind == "attitude"], lambda r: (r.values["roll_deg"], r.values["pitch_deg"]))
    tp = np.array([p.t_ns for p in pos], np.int64)
    jv, okv = _nearest_idx(tv, tp, tol)
    jh, okh = _nearest_idx(th, tp, tol)
    ja, oka = _nearest_idx(ta, tp, tol)
    out = []
    for k, p in enumerate(pos):
        missing = [n for n, ok in (("velocity", okv[k]), ("heading", okh[k]), ("attitude", oka[k])) if not ok]
        if missing:
            for n in missing:
                counts["ins_epochs_dropped"][f"no {n}"] = counts["ins_epochs_dropped"].get(f"no {n}", 0) + 1
            continue
        h, _ = _height(p.rec, counts)
        roll, pitch = av[ja[k]]
        out.append((p.t_ns, "/ins/nav", (p.rec.values["lat_deg"], p.rec.values["lon_deg"], h, list(vv[jv[k]]),
                                         [roll, pitch, hv[jh[k]]])))
    return out


def _build_log(items: list[_Timed], opt: dict, counts: dict) -> list[tuple]:
    rows = []
    for it in items:
        r = it.rec
        if r.kind == "speed_log":
            for ref, kind in (("water", "em"), ("ground", "doppler")):
                if ref in r.values:
                    rows.append((it.t_ns, kind, r.values[ref][0], r.values[ref][1]))
        elif r.kind == "velocity_body":
            kind = "em" if opt["uvh_reference"] == "water" else "doppler"
            scale = KNOT if opt["uvh_unit"] == "kn" else 1.0
            rows.append((it.t_ns, kind, r.values["vel_fwd"] * scale, r.values["vel_stbd"] * scale))
    if not rows:
        return []
    primary = opt["kind"]
    if primary == "auto":
        n_dop = sum(1 for x in rows if x[1] == "doppler")
        primary = "doppler" if n_dop >= len(rows) - n_dop else "em"
    out = []
    for t, kind, fwd, stbd in rows:
        topic = "/log" if kind == primary else f"/log/{kind}"
        rec = {"kind": kind, "vel_fwd_mps": fwd, "vel_stbd_mps": None if kind == "em" else stbd,
               "sigma_mps": opt["sigma_mps"]}
        out.append((t, topic, rec))
    counts["log_kind"] = primary
    return out


# ============================================================================ import
def _new_counts() -> dict:
    return {"geoid_separation_absent": set(), "no_altitude": set(), "fixes_rejected": {}, "ins_flagged_invalid": 0,
            "ins_epochs_dropped": {}, "fix_sigma": {"gst": 0, "hdop": 0, "hdop_assumed": 0}}


def _read_lines(path: Path) -> list[str]:
    data = path.read_bytes()
    return [b.decode("latin-1") for b in re.split(rb"\r\n|\n|\r", data)]


def import_nmea(paths: list[str | Path], out_path: str | Path | None, devices: str | Path | dict | None = None,
                date: _dt.date | None = None, time_source: str = "device") -> dict:
    """Import NMEA 0183 files into a voyage log.

    Parameters
    ----------
    paths : list of str or Path
        NMEA files, one sentence a line, each optionally prefixed by a receive time.
    out_path : str or Path or None
        Output MCAP (written atomically); None parses and summarises only.
    devices : str or Path or dict, optional
        Device-map TOML (see :func:`load_devices`), or an already loaded map; default roles if None.
    date : datetime.date, optional
        UTC date of the first line, for files with neither ZDA/RMC nor receive prefixes.
    time_source : {"device", "receive"}
        Prefer the sentence's own UTC time (``device``) or the receive prefix (``receive``).

    Returns
    -------
    dict
        The summary (docs/nmea.md lists its keys).

    Raises
    ------
    NmeaError
        No file could be read, or nothing usable was found (no output record).
    DeviceMapError
        A bad device map.
    """
    if time_source not in ("device", "receive"):
        raise NmeaError(f"time_source {time_source!r}: expected 'device' or 'receive'")
    dev = devices if isinstance(devices, dict) else load_devices(devices)
    paths = [Path(p) for p in paths]
    if not paths:
        raise NmeaError("no input files")
    stats: list[_FileStats] = []
    timed: list[_Timed] = []
    stream_roles: list[set[str]] = []
    unused: dict[str, int] = {}
    for k, p in enumerate(paths):
        if not p.is_file():
            raise NmeaError(f"{p}: no such file")
        st = _FileStats(p.name)
        parsed: list[ParsedLine] = []
        for line in _read_lines(p):
            if not line.strip():
                continue
            st.lines += 1
            try:
                pl = parse_line(line)
            except Skip as e:
                st.skip(e.reason)
                continue
            except Exception:           # a defect of a parser must not stop an import: count it
                st.skip("parser_error")
                continue
            st.no_checksum += not pl.has_checksum
            st.prefix_unparsed += pl.prefix_unparsed
            parsed.append(pl)
        roles = _file_roles(p.name, dev)
        if dev["ins"]["infer"] and any(pl.record.kind == "attitude" for pl in parsed):
            roles.add("ins")
        st.roles = sorted(roles)
        stream_roles.append(roles)
        tt = _time_file(parsed, st, k, date, time_source)
        st.used = len(tt)
        timed.extend(tt)
        stats.append(st)

    counts = _new_counts()
    by_role: dict[str, list[_Timed]] = {r: [] for r in ROLES}
    gst: list[_Timed] = []
    wanted = {"ins": ("position", "velocity_cog", "velocity_ned", "heading", "attitude", "quality"),
              "gnss": ("position",), "gyrocompass": ("heading",), "log": ("speed_log", "velocity_body"),
              "sounder": ("sounder",), "depth": ("vehicle_depth",)}
    rot: list[_Timed] = []
    for it in timed:
        r = it.rec
        roles = {ro for ro in ROLES if ro in stream_roles[it.stream] or r.talker in dev[ro]["talkers"]}
        used = r.kind in ("time", "gyro_calib")
        if r.kind == "gst" and "gnss" in roles:
            gst.append(it)
            used = True
        if r.kind == "rot" and roles & {"ins", "gyrocompass"}:
            rot.append(it)
            used = True
        for ro in roles:
            if r.kind in wanted[ro] and not (ro == "gnss" and r.stype == "PIXSE,POSITI"):
                by_role[ro].append(it)
                used = True
        if not used:
            key = f"{r.talker}{r.stype}" if len(r.talker) == 2 else r.stype
            unused[key] = unused.get(key, 0) + 1

    msgs: list[tuple] = []
    msgs += _build_ins(by_role["ins"], dev["ins"]["max_gap_s"], counts)
    msgs += _build_fixes(by_role["gnss"], gst, counts)
    go = dev["gyrocompass"]
    for it in by_role["gyrocompass"]:
        msgs.append((it.t_ns, "/heading", {"kind": go["kind"], "heading_deg": it.rec.values["heading_deg"],
                                           "sigma_deg": go["sigma_deg"]}))
    msgs += _build_log(by_role["log"], dev["log"], counts)
    for it in by_role["sounder"]:
        v = it.rec.values
        d, off = v["depth_below_transducer_m"], v["transducer_offset_m"]
        sig = dev["sounder"]["sigma_m"] or max(0.1, 0.01 * d)
        msgs.append((it.t_ns, "/sounder", {"depth_below_transducer_m": d, "transducer_offset_m": off,
                                           "depth_below_surface_m": d + off if off is not None and off >= 0 else None,
                                           "sigma_m": sig}))
    for it in by_role["depth"]:
        msgs.append((it.t_ns, "/depth", {"depth_m": it.rec.values["depth_m"], "sigma_m": dev["depth"]["sigma_m"]}))
    for it in rot:
        msgs.append((it.t_ns, "/rot", {"rot_degpmin": it.rec.values["rot_degpmin"]}))

    summary = _summary(paths, stats, counts, unused, msgs)
    if not msgs:
        tot = summary["skipped"]
        why = ", ".join(f"{k} {v}" for k, v in sorted(tot.items(), key=lambda kv: -kv[1])) or "no sentence lines"
        raise NmeaError(f"nothing usable in {len(paths)} file(s), {summary['lines']} lines ({why})")
    if out_path is not None:
        _write(out_path, msgs, summary, [p.name for p in paths])
    return summary


_SCHEMA = {"/heading": "ins_fg.Heading", "/log": "ins_fg.LogSpeed", "/log/em": "ins_fg.LogSpeed",
           "/log/doppler": "ins_fg.LogSpeed", "/sounder": "ins_fg.Sounder", "/depth": "ins_fg.Depth",
           "/rot": "ins_fg.RateOfTurn"}


def _write(out_path, msgs: list[tuple], summary: dict, files: list[str]) -> None:
    from .mcap_log import LogWriter

    msgs = sorted(msgs, key=lambda m: m[0])            # stable: equal times keep their order
    start_ns = int(msgs[0][0])
    with LogWriter(out_path, start_ns) as w:
        w.add_metadata("ins_fg.log", {"start_ns": str(start_ns), "source": "import-nmea", "start_utc": utc_iso(start_ns),
                                      "ins_fg_version": __version__, "files": json.dumps(files),
                                      "summary_json": json.dumps(summary)})
        for t_abs, topic, payload in msgs:
            t = int(t_abs) - start_ns
            if topic == "/ins/nav":
                lat, lon, h, v, rpy = payload
                w.write_nav("/ins/nav", [t], [lat], [lon], [h], [v], [rpy])
            elif topic == "/fix":
                lat, lon, h, var = payload
                w.write_fixes("/fix", [t], [lat], [lon], [h], np.diag(var)[None], "gnss")
            else:
                w.write_json(topic, _SCHEMA[topic], [t], [{"t_s": t / 1e9, **payload}])


def _summary(paths, stats: list[_FileStats], counts: dict, unused: dict, msgs: list[tuple]) -> dict:
    skipped: dict[str, int] = {}
    files = {}
    for st in stats:
        for k, v in st.skipped.items():
            skipped[k] = skipped.get(k, 0) + v
        off = float(np.median(st.offsets_ns)) / 1e9 if st.offsets_ns else None
        files[st.name] = {"lines": st.lines, "used": st.used, "skipped": dict(sorted(st.skipped.items())),
                          "without_checksum": st.no_checksum, "prefix_not_a_time": st.prefix_unparsed,
                          "roles": st.roles, "receive_minus_device_s": off}
    records: dict[str, int] = {}
    for m in msgs:
        records[m[1]] = records.get(m[1], 0) + 1
    counts = dict(counts, geoid_separation_absent=len(counts["geoid_separation_absent"]),
                  no_altitude=len(counts["no_altitude"]))
    warnings = []
    if counts["geoid_separation_absent"]:
        warnings.append(f"{counts['geoid_separation_absent']} GGA positions have no geoid separation: their "
                        "height is the altitude above mean sea level, not above the ellipsoid (off by the "
                        "geoid undulation, up to about 100 m)")
    if counts["no_altitude"]:
        warnings.append(f"{counts['no_altitude']} positions (GLL/RMC) carry no altitude: height set to 0 m, "
                        f"fix vertical sigma {NO_ALT_SIGMA_M:g} m")
    for k, v in counts["ins_epochs_dropped"].items():
        warnings.append(f"{v} INS position epochs dropped: {k} within the INS max_gap_s")
    lines = sum(st.lines for st in stats)
    t = [m[0] for m in msgs]
    return {"files": files, "lines": lines, "used": sum(st.used for st in stats),
            "skipped_total": sum(skipped.values()), "skipped": dict(sorted(skipped.items())),
            "records": dict(sorted(records.items())), "unused_sentences": dict(sorted(unused.items())),
            "start_utc": utc_iso(min(t)) if t else None, "end_utc": utc_iso(max(t)) if t else None,
            "duration_s": (max(t) - min(t)) / 1e9 if t else 0.0,
            "geoid_separation_absent": counts["geoid_separation_absent"], "no_altitude": counts["no_altitude"],
            "fix_sigma_source": counts["fix_sigma"], "fixes_rejected": counts["fixes_rejected"],
            "ins_epochs_dropped": counts["ins_epochs_dropped"], "ins_flagged_invalid": counts["ins_flagged_invalid"],
            "log_kind": counts.get("log_kind"), "warnings": warnings}


def format_summary(s: dict, out: str | None = None) -> str:
    """One paragraph for the terminal: records written, lines read, skipped by reason."""
    rec = ", ".join(f"{v} {k}" for k, v in s["records"].items())
    sk = ", ".join(f"{k} {v}" for k, v in sorted(s["skipped"].items(), key=lambda kv: -kv[1]))
    head = f"wrote {out}: " if out else ""
    return (f"{head}{rec}; {s['lines']} lines, {s['used']} used, {s['skipped_total']} skipped"
            + (f" ({sk})" if sk else "") + f"; {s['start_utc']} to {s['end_utc']}")
