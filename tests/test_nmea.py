"""NMEA 0183 import: sentence parsers, time assembly, device map, bad input, the NBP1406 logs."""
from __future__ import annotations

import datetime as dt
import glob
import json
import math
import tempfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from ins_fg.cli import main
from ins_fg.errors import DeviceMapError, NmeaError
from ins_fg.io.mcap_log import iter_records, read_log
from ins_fg.io.nmea import SKIP_REASONS, Skip, parse_line, parse_prefix_ns, parse_sentence
from ins_fg.io.nmea_import import import_nmea, load_devices
from ins_fg.units import KNOT
from test_schemas import FOXGLOVE_LOCATION_FIX, _check_file

_ROOT = Path(__file__).resolve().parents[1]
# shared/ lies beside the repository (CI, /work/main) or two levels up (a worktree under /work/wt)
NBP = next((p for p in (_ROOT.parent / "shared", _ROOT.parent.parent / "shared")
            if (p / "datasets" / "nbp1406").is_dir()), _ROOT.parent / "shared") / "datasets" / "nbp1406"
NBP_FILES = sorted(glob.glob(str(NBP / "NBP1406_*.txt")))


def cs(body: str) -> str:
    """A sentence with its checksum, computed here independently of the importer."""
    x = 0
    for ch in body:
        x ^= ord(ch)
    return f"${body}*{x:02X}"


def rec(body: str, checksum: bool = True):
    r, has = parse_sentence(cs(body) if checksum else "$" + body)
    assert has is checksum
    return r


def reason(line: str) -> str:
    with pytest.raises(Skip) as e:
        parse_line(line)
    return e.value.reason


# ============================================================================ sentences
def test_checksum_of_published_examples():
    # the GGA example from pynmea2's docstring, a NBP1406 gyro line (lower-case hex)
    assert cs("GPGGA,184353.07,1929.045,S,02410.506,E,1,04,2.6,100.00,M,-33.9,M,,0000").endswith("*6D")
    assert parse_line("2014-08-01T00:00:02.184000Z $HEHDT,218.19,T*1c").record.values["heading_deg"] == 218.19


@pytest.mark.parametrize("talker", ["GP", "GN", "IN", "GL"])
def test_gga(talker):
    r = rec(f"{talker}GGA,123519.50,4807.038,N,01131.000,E,4,08,0.9,545.4,M,46.9,M,,")
    assert (r.stype, r.talker, r.kind) == ("GGA", talker, "position")
    assert r.values["lat_deg"] == pytest.approx(48 + 7.038 / 60, abs=1e-12)
    assert r.values["lon_deg"] == pytest.approx(11 + 31.0 / 60, abs=1e-12)
    assert (r.values["quality"], r.values["hdop"], r.values["alt_msl_m"], r.values["geoid_sep_m"]) == (4, 0.9, 545.4, 46.9)
    assert r.tod_ns == (12 * 3600 + 35 * 60 + 19) * 10**9 + 500_000_000


def test_rmc_southwest_and_date():
    r = rec("GPRMC,235959.25,A,4807.038,S,01131.000,W,022.4,084.4,230394,003.1,W,A")
    assert r.values["lat_deg"] == pytest.approx(-(48 + 7.038 / 60)) and r.values["lon_deg"] == pytest.approx(-(11 + 31 / 60))
    assert r.values["sog_mps"] == pytest.approx(22.4 * KNOT) and r.values["cog_deg"] == 84.4
    assert r.date == dt.date(1994, 3, 23) and r.tod_ns == 86399 * 10**9 + 250_000_000
    assert reason(cs("GPRMC,235959.25,V,4807.038,S,01131.000,W,022.4,084.4,230394,003.1,W,A")) == "invalid_status"


def test_gll_vtg_with_and_without_optional_fields():
    r = rec("GPGLL,4916.45,N,12311.12,W,225444,A,A")
    assert r.values["lat_deg"] == pytest.approx(49 + 16.45 / 60) and r.values["lon_deg"] == pytest.approx(-(123 + 11.12 / 60))
    assert r.tod_ns == (22 * 3600 + 54 * 60 + 44) * 10**9
    old = rec("GPGLL,2200.097,S,01756.346,W", checksum=False)          # NMEA 1.5: no time, no status
    assert old.tod_ns is None and old.values["lat_deg"] == pytest.approx(-(22 + 0.097 / 60))
    v = rec("GPVTG,054.7,T,034.4,M,005.5,N,010.2,K,A")
    assert v.values["cog_deg"] == 54.7 and v.values["sog_mps"] == pytest.approx(5.5 * KNOT)
    k = rec("GPVTG,054.7,T,,M,,N,018.52,K,A")
    assert k.values["sog_mps"] == pytest.approx(10 * KNOT)
    assert reason(cs("GPVTG,054.7,T,034.4,M,005.5,N,010.2,K,N")) == "invalid_status"


def test_headings_hdt_hdg_ths():
    assert rec("HEHDT,274.07,T").values["heading_deg"] == 274.07
    assert rec("GPHDT,360.00,T").values["heading_deg"] == 0.0
    h = rec("HCHDG,101.1,2.0,E,3.5,W").values["heading_deg"]
    assert h == pytest.approx(101.1 + 2.0 - 3.5)
    assert reason(cs("HCHDG,101.1,,,,")) == "magnetic_only"
    t = rec("INTHS,123.45,A")
    assert (t.stype, t.talker, t.values["heading_deg"]) == ("THS", "IN", 123.45)
    assert reason(cs("GPTHS,123.45,V")) == "invalid_status"


def test_zda_gst():
    z = rec("GPZDA,201530.00,04,07,2002,00,00")
    assert z.date == dt.date(2002, 7, 4) and z.tod_ns == (20 * 3600 + 15 * 60 + 30) * 10**9
    g = rec("GPGST,172814.0,0.006,0.023,0.020,273.6,0.023,0.020,0.031")
    assert (g.values["sigma_north_m"], g.values["sigma_east_m"], g.values["sigma_up_m"]) == (0.023, 0.020, 0.031)
    assert reason(cs("GPZDA,201530.00,31,02,2002,00,00")) == "out_of_range"


def test_speed_logs_depth_rot():
    b = rec("VDVBW,10.0,-0.5,A,9.5,0.3,A")
    assert b.values["water"] == pytest.approx((10 * KNOT, -0.5 * KNOT))
    assert b.values["ground"] == pytest.approx((9.5 * KNOT, 0.3 * KNOT))
    assert "ground" not in rec("VDVBW,10.0,-0.5,A,9.5,0.3,V").values
    assert reason(cs("VDVBW,10.0,-0.5,V,9.5,0.3,V")) == "invalid_status"
    w = rec("VWVHW,245.1,T,,M,12.5,N,23.2,K")
    assert w.values["water"][0] == pytest.approx(12.5 * KNOT)
    d = rec("SDDPT,25.3,0.5,100")
    assert (d.kind, d.values["depth_below_transducer_m"], d.values["transducer_offset_m"]) == ("sounder", 25.3, 0.5)
    r = rec("HEROT,-12.3,A")
    assert r.values["rot_degpmin"] == -12.3
    assert reason(cs("HEROT,-12.3,V")) == "invalid_status"


def test_seapath_psxn():
    q = rec("PSXN,20,1,0,2,0")
    assert (q.kind, q.values["horiz_q"], q.values["heading_q"]) == ("quality", 1, 2)
    c = rec("PSXN,22,0.29,0.83")
    assert (c.values["gyro_calib_deg"], c.values["gyro_offset_deg"]) == (0.29, 0.83)
    a = rec("PSXN,23,0.58,-1.09,218.83,0.78")
    assert (a.kind, a.values["roll_deg"], a.values["pitch_deg"], a.values["heading_deg"], a.values["heave_m"]) == \
        ("attitude", 0.58, -1.09, 218.83, 0.78)
    assert reason(cs("PSXN,26,0,44.5,0.78,-0.9,NRP")) == "unknown_sentence"


def test_pashr_phtro():
    a = rec("PASHR,163029.000,158.09,T,-0.30,+0.31,+0.01,0.029,0.030,0.059,1,1")
    assert (a.values["heading_deg"], a.values["roll_deg"], a.values["pitch_deg"]) == (158.09, -0.30, 0.31)
    assert a.values["rpy_sigma_deg"] == [0.029, 0.030, 0.059]
    assert a.tod_ns == (16 * 3600 + 30 * 60 + 29) * 10**9
    assert reason(cs("PASHR,ATT,88536.0,345.96,0.039,-0.905,0.0024,0.0144,0")) == "unknown_sentence"
    p = rec("PHTRO,10.37,P,177.62,T")
    assert (p.values["pitch_deg"], p.values["roll_deg"]) == (-10.37, 177.62)
    p = rec("PHTRO,1.50,M,2.25,B")
    assert (p.values["pitch_deg"], p.values["roll_deg"]) == (1.50, -2.25)


def test_uvh_rotated_into_the_hull():
    r = rec("PUHAW,UVH,3.0,4.0,90.0", checksum=False)       # heading east: forward is east, starboard south
    assert r.values["vel_fwd"] == pytest.approx(3.0) and r.values["vel_stbd"] == pytest.approx(-4.0)
    r = rec("PUHAW,UVH,-4.87,-6.04,219.2", checksum=False)
    assert math.hypot(r.values["vel_fwd"], r.values["vel_stbd"]) == pytest.approx(math.hypot(4.87, 6.04))
    assert abs(r.values["vel_stbd"]) < 0.05


def test_pixse():
    a = rec("PIXSE,ATITUD,-1.641,-0.490")
    assert (a.values["roll_deg"], a.values["pitch_deg"]) == (-1.641, 0.490)    # iXblue pitch is bow down
    p = rec("PIXSE,POSITI,53.10245714,350.5,-0.115")
    assert (p.values["lat_deg"], p.values["lon_deg"], p.values["height_m"]) == (53.10245714, -9.5, -0.115)
    s = rec("PIXSE,SPEED_,-0.802,-1.243,0.100")
    assert s.values["vel_ned_mps"] == [-1.243, -0.802, -0.100]
    assert rec("PIXSE,TIME__,003356.016693").tod_ns == (33 * 60 + 56) * 10**9 + 16_693_000
    assert rec("PIXSE,DEPIN_,12.5,003356.01").values["depth_m"] == 12.5
    assert rec("PIXSE,STDHRP,1.997,0.082,0.101").kind == "unused"
    assert reason(cs("PIXSE,WHATEVR,1")) == "unknown_sentence"
    assert reason(cs("PIXSE,POSITI,95.0,10.0,0.0")) == "out_of_range"


def test_prefixes():
    t0 = (dt.date(2014, 8, 1).toordinal() - dt.date(1970, 1, 1).toordinal()) * 86400 * 10**9
    assert parse_prefix_ns("2014-08-01T00:00:00.814000Z") == t0 + 814_000_000
    assert parse_prefix_ns("seapath 2014-08-01 01:00:00.5+01:00") == t0 + 500_000_000
    assert parse_prefix_ns("1406851200.25") == 1406851200 * 10**9 + 250_000_000
    assert parse_prefix_ns("logger-7") is None
    pl = parse_line("logger-7 " + cs("HEHDT,10.0,T"))
    assert pl.prefix_ns is None and pl.prefix_unparsed
    pl = parse_line("\x00\x00\xfe2014-08-01T00:00:00.814000Z " + cs("HEHDT,10.0,T") + "\x00\x00")   # serial noise
    assert pl.prefix_ns == t0 + 814_000_000 and pl.record.values["heading_deg"] == 10.0


@pytest.mark.parametrize("line, why", [
    ("", "empty_line"),
    ("no dollar here", "no_sentence"),
    ("$GPHDT,218.0,T*FF", "bad_checksum"),
    ("$GPHDT,218.0,T*0", "truncated"),
    ("$GPGGA,000001.70,2200.11", "truncated"),
    ("$GPGGA,000001.70,,S,01756.3,W,1,08,1.0,5.0,M,,M,,", "missing_field"),
    ("$GPHDT", "truncated"),
    ("$GPGSV,3,1,11,03,03,111,00", "unknown_sentence"),
    ("!AIVDM,1,1,,A,15M67FC000G?ufbE`FepT@3n00Sa,0", "unknown_sentence"),
    ("$gpgga,1", "bad_address"),
    ("$GPHDT,21x.0,T", "bad_field"),
    ("$GPGLL,9100.000,N,01756.346,W", "out_of_range"),
    ("$GPGLL,2260.000,S,01756.346,W", "out_of_range"),
    ("$GPGLL,2200.000,S,18100.000,W", "out_of_range"),
    ("$GPHDT,361.0,T", "out_of_range"),
    ("$GPHDT,nan,T", "bad_field"),
    ("$GPGGA,000000.70,2200.1,S,01756.3,W,0,00,,,M,,M,,", "invalid_status"),
    ("$GPHDT,1.0,T*2C$GPHDT,1.0,T*2C", "multiple_sentences"),
    ("$GPHDT,1\x01.0,T", "garbage_bytes"),
    ("\x01\x02\xff", "garbage_bytes"),
    ("$GPHDT,1.0,T\xff\xfe", "garbage_bytes"),
    ("x" * 2000, "line_too_long"),
])
def test_bad_lines_by_reason(line, why):
    assert reason(line) == why
    assert why in SKIP_REASONS


# ============================================================================ importer
def _write(tmp: Path, name: str, lines: list[str]) -> Path:
    p = tmp / name
    p.write_text("\n".join(lines) + "\n")
    return p


def _messages(path: Path) -> list[tuple[str, int, dict]]:
    with open(path, "rb") as f:
        return [(r[2].topic, r[3].log_time, json.loads(r[3].data)) for r in iter_records(f) if r[0] == "msg"]


@pytest.fixture(scope="module")
def nbp(tmp_path_factory):
    if len(NBP_FILES) != 4:
        pytest.fail(f"NBP1406 files missing under {NBP}")
    out = tmp_path_factory.mktemp("nbp") / "voyage.mcap"
    return import_nmea(NBP_FILES, out), out


def test_nbp1406_imports_with_default_devices(nbp):
    s, out = nbp
    # 715 Seapath GGA epochs (INS and GNSS), 1667 Garmin GLL fixes, 5000 gyro HDT, 5000 ADCP UVH
    assert s["records"] == {"/fix": 715 + 1667, "/heading": 5000, "/ins/nav": 715, "/log": 5000}
    assert s["lines"] == 20000 and s["skipped_total"] == 0
    assert s["files"]["NBP1406_seap-2014-08-01.txt"]["roles"] == ["ins"]
    assert s["geoid_separation_absent"] == 715 and any("geoid separation" in w for w in s["warnings"])
    msgs = _messages(out)
    lt = np.array([m[1] for m in msgs])
    assert np.all(np.diff(lt) >= 0), "messages out of time order across topics"
    log = read_log(out)
    meta = log.metadata["ins_fg.log"]
    start_ns = int(meta["start_ns"])
    assert meta["source"] == "import-nmea" and json.loads(meta["files"]) == [Path(f).name for f in NBP_FILES]
    assert start_ns == lt[0] == 1406851200 * 10**9 + 183_000_000        # first gyro line, 00:00:00.183
    nav = log.nav["/ins/nav"]
    assert np.all(np.diff(nav.t_s) > 0) and nav.t_s[0] == pytest.approx(0.517)   # GGA at 00:00:00.70
    assert np.all((nav.lat_deg > -22.2) & (nav.lat_deg < -21.9)) and np.all((nav.lon_deg > -18.1) & (nav.lon_deg < -17.8))
    sog = np.hypot(nav.vel_ned_mps[:, 0], nav.vel_ned_mps[:, 1])
    cog = np.degrees(np.arctan2(nav.vel_ned_mps[:, 1], nav.vel_ned_mps[:, 0])) % 360
    vtg = np.array([[float(x) for x in ln.split(",")[1:6:4]] for ln in open(NBP_FILES[3]) if "GPVTG" in ln])
    assert np.median(sog) == pytest.approx(np.median(vtg[:, 1]) * KNOT) and np.median(cog) == pytest.approx(np.median(vtg[:, 0]), abs=0.05)  # 714 VTG for 715 epochs
    assert np.median(nav.rpy_deg[:, 2]) == pytest.approx(218, abs=3) and np.all(np.abs(nav.rpy_deg[:, :2]) < 15)
    # the position track agrees with the velocity: distance run over the Seapath span
    from ins_fg.frames import ecef_from_lla, horizontal_error_m
    r = ecef_from_lla(np.radians(nav.lat_deg), np.radians(nav.lon_deg), 0 * nav.height_m)
    run, _ = horizontal_error_m(r[-1:], r[:1])
    assert run[0] == pytest.approx(np.trapezoid(sog, nav.t_s), rel=0.03)
    fx = [m for m in msgs if m[0] == "/fix"]
    fix_t = np.array([m[1] for m in fx])
    assert np.all(np.diff(fix_t) >= 0)
    glls = [m[2] for m in fx if m[2]["position_covariance"][8] == 100.0 ** 2]
    assert len(glls) == 1667                                   # no altitude: vertical sigma 100 m
    for topic in ("/heading", "/log"):
        t = np.array([r["t_s"] for r in log.json_topics[topic]])
        assert np.all(np.diff(t) >= 0) and t[0] >= 0
    assert np.median([r["heading_deg"] for r in log.json_topics["/heading"]]) == pytest.approx(218, abs=3)


def test_uvh_default_unit_is_knots(tmp_path):
    lines = [cs("GPZDA,000000.00,01,08,2014,,"), "$PUHAW,UVH,-4.87,-6.04,219.2", "$PUHAW,UVH,3.0,4.0,90.0"]
    out = tmp_path / "v.mcap"
    import_nmea([_write(tmp_path, "ship_adcp.txt", lines)], out)
    fwd = [r["vel_fwd_mps"] for r in read_log(out).json_topics["/log"]]
    assert fwd[0] == pytest.approx(math.hypot(4.87, 6.04) * KNOT, rel=1e-3) and fwd[1] == pytest.approx(3.0 * KNOT)
    m = tmp_path / "m.toml"
    m.write_text('[log]\nuvh_unit = "mps"\n')
    import_nmea([tmp_path / "ship_adcp.txt"], out, devices=m)
    assert read_log(out).json_topics["/log"][1]["vel_fwd_mps"] == pytest.approx(3.0)


def test_nbp1406_uvh_speed_is_knots(nbp):
    """The ADCP speed with the default unit against the GNSS track's speed over ground, over the
    Garmin's 28 min: 0.88 in knots (a 0.6 m/s following current or ADCP scale error); m/s would give
    1.70, i.e. 17 kn through the water against 10 kn over the ground."""
    from ins_fg.frames import ecef_from_lla, horizontal_error_m

    _, out = nbp
    log = read_log(out)
    fx = log.fixes
    g = np.nonzero(fx["height_m"] == 0.0)[0]                    # the Garmin GLL fixes (no altitude)
    t = fx["t_s"][g]
    r = ecef_from_lla(np.radians(fx["lat_deg"][g]), np.radians(fx["lon_deg"][g]), 0.0 * t)
    run, _ = horizontal_error_m(r[-1:], r[:1])
    sog = run[0] / (t[-1] - t[0])
    lt = np.array([x["t_s"] for x in log.json_topics["/log"]])
    fwd = np.array([x["vel_fwd_mps"] for x in log.json_topics["/log"]])
    stw = float(np.mean(fwd[(lt >= t[0]) & (lt <= t[-1])]))
    assert 0.8 < stw / sog < 1.0, f"ADCP speed {stw:.2f} m/s against GNSS speed over ground {sog:.2f} m/s"


def _check_schemas(out: Path) -> dict[str, int]:
    """Every JSON message satisfies its declared (registry) schema; fixes also Foxglove's own."""
    import jsonschema

    counts, fixes = _check_file(out)
    fox = jsonschema.Draft202012Validator(json.loads(FOXGLOVE_LOCATION_FIX.read_text()))
    for f in fixes:
        fox.validate(f)
    return counts


def test_nbp1406_messages_satisfy_their_schemas(nbp):
    s, out = nbp
    assert _check_schemas(out) == s["records"]


def test_midnight_rollover_bare_lines(tmp_path):
    lines = [cs("GPZDA,235958.00,31,12,2014,00,00"), cs("GPGGA,235958.00,2200.0,S,01756.0,W,1,08,1.0,5.0,M,10.0,M,,")]
    for tod in ("235959.00", "000000.00", "000001.00", "000002.00"):
        lines.append(cs(f"GPGGA,{tod},2200.0,S,01756.0,W,1,08,1.0,5.0,M,10.0,M,,"))
        lines.append(cs("HEHDT,10.0,T"))                   # untimed: takes the latest device time
    out = tmp_path / "v.mcap"
    s = import_nmea([_write(tmp_path, "bare.txt", lines)], out)
    fixes = [m for m in _messages(out) if m[0] == "/fix"]
    t = np.array([m[2]["timestamp"]["sec"] for m in fixes])
    t0 = (dt.date(2014, 12, 31).toordinal() - dt.date(1970, 1, 1).toordinal()) * 86400 + 86398
    assert list(t - t0) == [0, 1, 2, 3, 4]
    assert s["start_utc"].startswith("2014-12-31T23:59:58") and s["end_utc"].startswith("2015-01-01T00:00:02")
    head = [m[1] for m in _messages(out) if m[0] == "/heading"]
    assert [(h - head[0]) // 10**9 for h in head] == [0, 1, 2, 3]
    assert fixes[0][2]["altitude"] == 15.0                   # MSL 5 m + geoid separation 10 m


def test_midnight_rollover_gga_only_with_date_and_with_prefix(tmp_path):
    gga = [cs(f"GNGGA,{tod},4807.0,N,01131.0,E,2,08,1.2,5.0,M,,M,,") for tod in ("235959.50", "000000.50")]
    with pytest.raises(NmeaError, match="no_date 2"):
        import_nmea([_write(tmp_path, "g.txt", gga)], None)
    s = import_nmea([_write(tmp_path, "g.txt", gga)], None, date=dt.date(2020, 2, 28))
    assert s["start_utc"].startswith("2020-02-28T23:59:59.5") and s["end_utc"].startswith("2020-02-29T00:00:00.5")
    pre = [f"2020-02-29T00:00:00.1Z {gga[0]}", f"2020-02-29T00:00:01.1Z {gga[1]}"]   # device clock on day before
    s = import_nmea([_write(tmp_path, "p.txt", pre)], None)
    assert s["start_utc"].startswith("2020-02-28T23:59:59.5") and s["files"]["p.txt"]["receive_minus_device_s"] == pytest.approx(0.6)
    s = import_nmea([_write(tmp_path, "p.txt", pre)], None, time_source="receive")
    assert s["start_utc"].startswith("2020-02-29T00:00:00.1")


def test_bad_lines_counted_and_skipped_not_fatal(tmp_path):
    good = [f"2014-08-01T00:00:{k:02d}.5Z " + cs(f"HEHDT,{200 + k}.0,T") for k in range(10)]
    bad = ["2014-08-01T00:00:10.5Z $HEHDT,210.0,T*00",              # bad_checksum
           "2014-08-01T00:00:11.5Z $HEHDT,211.0,T*4",               # truncated
           "2014-08-01T00:00:12.5Z \x01\x02\x03garbage",             # garbage_bytes
           "2014-08-01T00:00:13.5Z " + cs("GPGSV,3,1,11"),           # unknown_sentence
           "2014-08-01T00:00:01.5Z " + cs("HEHDT,201.0,T"),          # time_jumped_back
           "2014-08-01T00:00:14.5Z " + cs("HEHDT,400.0,T"),          # out_of_range
           "2014-08-01T00:00:15.5Z " + cs("GPGLL,9300.0,N,01756.3,W"),  # out_of_range (latitude)
           "2014-08-01T00:00:16.5Z " + cs("GNGLL,2200.0,S,01756.3,W"),  # mixed talker: fine
           ]
    p = _write(tmp_path, "gyro_mixed.txt", good + bad)
    s = import_nmea([p], tmp_path / "o.mcap")
    assert s["skipped"] == {"bad_checksum": 1, "truncated": 1, "garbage_bytes": 1, "unknown_sentence": 1,
                            "time_jumped_back": 1, "out_of_range": 2}
    assert s["records"] == {"/heading": 10, "/fix": 1} and s["used"] + s["skipped_total"] == s["lines"] == 18


def test_clock_reset_is_followed_after_a_run(tmp_path):
    lines = [f"2014-08-01T01:00:{k:02d}.0Z " + cs("HEHDT,10.0,T") for k in range(5)]
    lines += [f"2014-08-01T00:00:{k:02d}.0Z " + cs("HEHDT,10.0,T") for k in range(30)]
    s = import_nmea([_write(tmp_path, "gyro.txt", lines)], None)
    assert s["skipped"] == {"time_jumped_back": 20} and s["records"]["/heading"] == 15
    # interleaved device-timed (GGA) and prefix-timed (HDT) lines: each source resets on its own
    both = []
    for hh, n in ((1, 5), (0, 30)):
        for k in range(n):
            pre = f"2014-08-01T0{hh}:00:{k:02d}.1Z "
            both += [pre + cs(f"GPGGA,0{hh}00{k:02d}.00,2200.0,S,01756.0,W,1,08,1.0,5.0,M,3,M,,"), pre + cs("HEHDT,1.0,T")]
    s = import_nmea([_write(tmp_path, "gyro_gps.txt", both)], None)
    assert s["skipped"] == {"time_jumped_back": 40} and s["records"] == {"/fix": 15, "/heading": 15}


def test_gnss_sigma_from_gst_or_hdop_and_quality(tmp_path):
    pre = "2014-08-01T00:00:0{}.0Z "
    lines = [pre.format(0) + cs("GPGGA,000000.00,2200.0,S,01756.0,W,1,08,1.5,5.0,M,12.0,M,,"),
             pre.format(0) + cs("GPGST,000000.00,0.5,0.3,0.2,10.0,0.30,0.40,0.90"),
             pre.format(1) + cs("GPGGA,000001.00,2200.0,S,01756.0,W,2,08,1.2,5.0,M,12.0,M,,"),
             pre.format(2) + cs("GPGGA,000002.00,2200.0,S,01756.0,W,6,08,1.2,5.0,M,12.0,M,,")]
    out = tmp_path / "f.mcap"
    s = import_nmea([_write(tmp_path, "gps.txt", lines)], out)
    fx = [m[2] for m in _messages(out) if m[0] == "/fix"]
    assert len(fx) == 2 and s["fixes_rejected"] == {"quality 6 (dead reckoning)": 1}
    assert fx[0]["position_covariance"][0::4] == pytest.approx([0.40 ** 2, 0.30 ** 2, 0.90 ** 2])   # E, N, U
    sig = 1.2 * 1.0 / math.sqrt(2)                            # HDOP x UERE(DGPS = 1 m) / sqrt 2 per axis
    assert fx[1]["position_covariance"][0::4] == pytest.approx([sig ** 2, sig ** 2, (1.5 * 1.2) ** 2])
    assert fx[1]["altitude"] == 17.0 and s["fix_sigma_source"] == {"gst": 1, "hdop": 1, "hdop_assumed": 0}


def test_ins_from_pixse_and_phins_talkers_log_kinds_sounder(tmp_path):
    lines = []
    for k in range(5):
        tod = f"0000{k:02d}.00"
        pre = f"2021-06-01T00:00:{k:02d}.05Z "
        lines += [pre + cs("HEHDT,45.0,T"), pre + cs("PIXSE,ATITUD,1.0,-2.0"),
                  pre + cs("PIXSE,POSITI,43.1,5.9,10.0"), pre + cs("PIXSE,SPEED_,1.0,2.0,0.0"),
                  pre + cs("PIXSE,DEPIN_,3.5," + tod), pre + cs("VDVBW,6.0,0.1,A,5.0,0.2,A"),
                  pre + cs("SDDPT,40.0,0.5,")]
    out = tmp_path / "ph.mcap"
    s = import_nmea([_write(tmp_path, "ship_nav.txt", lines)], out)   # no glob matches: talkers and inference
    log = read_log(out)
    nav = log.nav["/ins/nav"]
    assert len(nav) == 5 and nav.rpy_deg[0] == pytest.approx([1.0, 2.0, 45.0])
    assert nav.vel_ned_mps[0] == pytest.approx([2.0, 1.0, 0.0]) and nav.height_m[0] == 10.0
    assert s["files"]["ship_nav.txt"]["roles"] == ["ins"]
    assert [r["depth_m"] for r in log.json_topics["/depth"]] == [3.5] * 5
    snd = log.json_topics["/sounder"][0]
    assert (snd["depth_below_transducer_m"], snd["depth_below_surface_m"]) == (40.0, 40.5)
    lg, em = log.json_topics["/log"][0], log.json_topics["/log/em"][0]
    assert (lg["kind"], em["kind"]) == ("doppler", "em") and lg["vel_fwd_mps"] == pytest.approx(5.0 * KNOT)
    assert em["vel_stbd_mps"] is None and lg["vel_stbd_mps"] == pytest.approx(0.2 * KNOT)
    assert len(log.json_topics["/heading"]) == 5           # HE talker: also a gyrocompass heading
    assert _check_schemas(out) == s["records"]


def test_psxn20_invalid_flags_drop_ins_epochs(tmp_path):
    lines = []
    for k in range(4):
        pre = f"2014-08-01T00:00:{k:02d}.10Z "
        lines += [pre + cs(f"GPGGA,0000{k:02d}.00,2200.0,S,01756.0,W,1,08,1.0,5.0,M,,M,,"),
                  pre + cs("GPVTG,214.0,T,,M,9.4,N,,K,A"), pre + cs("PSXN,20,0,0,%d,0" % (2 if k == 2 else 0)),
                  pre + cs("PSXN,23,0.5,-1.0,218.0,0.1")]
    dev = load_devices(None)
    dev["ins"]["max_gap_s"] = 0.5              # the flagged second's neighbours are 0.9 s away
    s = import_nmea([_write(tmp_path, "seapath.txt", lines)], None, devices=dev)
    assert s["records"]["/ins/nav"] == 3 and s["ins_flagged_invalid"] == 1    # the PSXN,23 heading only
    assert s["ins_epochs_dropped"] == {"no heading": 1}


def test_device_map_roles_and_errors(tmp_path):
    nav = [f"2014-08-01T00:00:{k:02d}.10Z " + cs(f"GPGGA,0000{k:02d}.00,2200.0,S,01756.0,W,1,08,1.0,5.0,M,3,M,,")
           for k in range(3)]
    p = _write(tmp_path, "bridge.txt", nav)
    assert import_nmea([p], None)["records"] == {"/fix": 3}
    m = tmp_path / "d.toml"
    m.write_text('[gnss]\ntalkers = []\nfiles = []\n[sounder]\nfiles = ["bridge*"]\n')
    with pytest.raises(NmeaError, match="nothing usable"):
        import_nmea([p], None, devices=m)
    for text, key in [('[gyro]\nfiles = ["*"]\n', "'gyro'"), ('[log]\nkindd = "em"\n', "'log.kindd'"),
                      ('[log]\nkind = "radar"\n', "'log.kind'"), ('[gnss]\nfiles = "x*"\n', "'gnss.files'"),
                      ('[ins]\nmax_gap_s = -1\n', "'ins.max_gap_s'"), ('[ins]\ninfer = 1\n', "'ins.infer'"),
                      ("gnss = 3\n", "'gnss'"), ("[gnss\n", "invalid TOML")]:
        m.write_text(text)
        with pytest.raises(DeviceMapError, match=key):
            load_devices(m)
    with pytest.raises(DeviceMapError, match="no such file"):
        load_devices(tmp_path / "missing.toml")
    m.write_text('[log]\nuvh_unit = "kn"\nsigma_mps = 0.05\n[gyrocompass]\ntalkers = ["he"]\n')
    d = load_devices(m)
    assert d["log"]["uvh_unit"] == "kn" and d["log"]["sigma_mps"] == 0.05 and d["gyrocompass"]["talkers"] == ["HE"]
    assert d["log"]["files"] == load_devices(None)["log"]["files"]           # keys not given keep their default


def test_cli_exit_codes_and_summary(tmp_path, capsys):
    good = _write(tmp_path, "gyro.txt", [f"2014-08-01T00:00:0{k}.0Z " + cs("HEHDT,1.0,T") for k in range(3)]
                  + ["2014-08-01T00:00:04.0Z $HEHDT,1.0,T*00"])
    out, summ = tmp_path / "o.mcap", tmp_path / "s.json"
    assert main(["import-nmea", str(good), "-o", str(out), "--summary", str(summ)]) == 0
    assert "3 /heading" in capsys.readouterr().out and out.is_file()
    s = json.loads(summ.read_text())
    assert s["skipped"] == {"bad_checksum": 1} and s["records"] == {"/heading": 3}
    junk = _write(tmp_path, "junk.txt", ["hello", "$GPHDT,1.0,T*00", "\x00\x01"])
    assert main(["import-nmea", str(junk), "-o", str(tmp_path / "j.mcap")]) == 2
    err = capsys.readouterr().err
    assert "nothing usable" in err and "bad_checksum 1" in err and not (tmp_path / "j.mcap").exists()
    assert main(["import-nmea", str(tmp_path / "none.txt"), "-o", str(out)]) == 2
    assert "none.txt: no such file" in capsys.readouterr().err
    bad_map = tmp_path / "m.toml"
    bad_map.write_text("[gnss]\nfile = []\n")
    assert main(["import-nmea", str(good), "-o", str(out), "--devices", str(bad_map)]) == 2
    assert "'gnss.file'" in capsys.readouterr().err
    assert main(["import-nmea", str(good), "-o", str(out), "--date", "2014-13-01"]) == 2


# ============================================================================ fuzz
VALID = [cs("GPGGA,000000.70,2200.112071,S,01756.360200,W,1,10,0.9,1.04,M,,M,,"), cs("GPZDA,000000.70,01,08,2014,,"),
         cs("GPVTG,213.66,T,,M,9.4,N,,K,A"), cs("PSXN,23,0.58,-1.09,218.83,0.78"), cs("HEHDT,218.53,T"),
         cs("GPRMC,235959.25,A,4807.038,S,01131.000,W,022.4,084.4,230394,003.1,W,A"), "$PUHAW,UVH,-4.87,-6.04,219.2",
         cs("PASHR,163029.000,158.09,T,-0.30,+0.31,+0.01,0.029,0.030,0.059,1,1"), cs("PHTRO,10.37,P,177.62,T"),
         cs("PIXSE,POSITI,53.1,8.8,-0.1"), cs("VDVBW,10.0,-0.5,A,9.5,0.3,A"), cs("SDDPT,25.3,0.5,100"),
         cs("GPGST,172814.0,0.006,0.023,0.020,273.6,0.023,0.020,0.031"), cs("HCHDG,101.1,2.0,E,3.5,W"),
         cs("INTHS,123.45,A"), cs("HEROT,-12.3,A"), cs("VWVHW,245.1,T,,M,12.5,N,23.2,K"), "$GPGLL,2200.097,S,01756.346,W"]


@st.composite
def mutated(draw):
    """A valid sentence with its fields mutated, then re-checksummed, left bare, or with the old checksum."""
    s = draw(st.sampled_from(VALID))
    body, star, old = s[1:].partition("*")
    for _ in range(draw(st.integers(0, 4))):
        op = draw(st.sampled_from(["del", "ins", "rep", "cut", "dup", "field"]))
        i = draw(st.integers(0, max(len(body) - 1, 0)))
        c = draw(st.characters(codec="latin-1")) if draw(st.booleans()) else draw(st.sampled_from(",.*$-09NSEWAVTMPB"))
        if op == "field":                                   # replace one whole field
            f = body.split(",")
            f[i % len(f)] = draw(st.sampled_from(["", "-1", "1e309", "nan", "999999", "99.99.9", "A", "235960", "-0"]))
            body = ",".join(f)
        else:
            body = {"del": body[:i] + body[i + 1:], "ins": body[:i] + c + body[i:], "rep": body[:i] + c + body[i + 1:],
                    "cut": body[:i], "dup": body + body[i:]}[op]
    s = draw(st.sampled_from([cs(body), "$" + body, "$" + body + star + old]))
    if draw(st.booleans()):
        s = draw(st.sampled_from(["2014-08-01T00:00:00.814000Z ", "1406851200.5 ", "junk ", "2014-13-45T99:00:00Z "])) + s
    return s


LINES = st.one_of(mutated(), st.text(max_size=120), st.binary(max_size=120).map(lambda b: b.decode("latin-1")))


@settings(max_examples=300, deadline=None)
@given(LINES)
def test_fuzz_line_parser_only_skips(line):
    try:
        pl = parse_line(line)
    except Skip as e:
        assert e.reason in SKIP_REASONS
        return
    assert pl.record.kind and isinstance(pl.record.values, dict)
    for v in pl.record.values.values():
        if isinstance(v, float):
            assert math.isfinite(v)


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(LINES, max_size=40), st.lists(st.sampled_from(VALID), max_size=10))
def test_fuzz_importer_never_crashes(bad, good):
    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / "fuzz_seap_gyr.txt"
        p.write_bytes("\n".join(bad + good).encode("latin-1", errors="replace"))
        out = Path(d) / "o.mcap"
        try:
            s = import_nmea([p], out)
        except NmeaError as e:
            assert "nothing usable" in str(e) and not out.exists()
            return
        assert s["used"] + s["skipped_total"] == s["lines"]
        assert set(s["skipped"]) <= set(SKIP_REASONS) and "parser_error" not in s["skipped"]
        msgs = _messages(out)
        assert msgs and all(a[1] <= b[1] for a, b in zip(msgs, msgs[1:]))
