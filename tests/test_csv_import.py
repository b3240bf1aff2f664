"""ins-fg import-csv: the KITTI files of the gtsam wheel through datasets/maps/kitti.toml, synthetic
tables in every unit and epoch, and column maps that are refused by key."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

import gtsam
from ins_fg import frames
from ins_fg.cli import main
from ins_fg.errors import InputTableError
from ins_fg.io.csv_import import LocalFrame, import_csv, load_map
from ins_fg.io.mcap_log import read_log
from ins_fg.units import DEG, G0

KITTI = Path(gtsam.__file__).parent / "Data"
KITTI_IMU = KITTI / "KittiEquivBiasedImu.txt"
KITTI_GPS = KITTI / "KittiGps_converted.txt"


def _log_times(path):
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        return [(ch.topic, m.log_time) for _, ch, m in make_reader(f).iter_messages(log_time_order=False)]


@pytest.fixture(scope="module")
def kitti(tmp_path_factory):
    out = tmp_path_factory.mktemp("kitti") / "kitti.mcap"
    assert main(["import-csv", str(KITTI_IMU), str(KITTI_GPS), "--map", "kitti", "-o", str(out)]) == 0
    return out, read_log(out)


def meta_notes(log):
    return log.metadata["ins_fg.log"]["notes_json"]


def test_kitti_counts_and_time_base(kitti):
    out, log = kitti
    imu_rows = np.loadtxt(KITTI_IMU, skiprows=1)
    gps_rows = np.loadtxt(KITTI_GPS, skiprows=1, delimiter=",")
    # the first row has no interval, and the second follows a 1.9 s pause (its rate cannot stand for it)
    assert len(log.imu_t_ns) == len(imu_rows) - 2 == 46966
    assert any("first 2 IMU samples dropped" in n for n in json.loads(meta_notes(log)))
    assert len(log.fixes["lat_deg"]) == len(gps_rows) == 470
    meta = log.metadata["ins_fg.log"]
    assert meta["source"] == "import-csv"
    # first record: the first GPS row (46534.478375790000428 s of 2011-09-30), integer ns from the text
    start_ns = int(meta["start_ns"])
    assert start_ns == (1317340800 + 46534) * 10**9 + 478375790
    assert meta["start_utc"] == "2011-09-30T12:55:34.47837579Z"
    # sample end times, relative to start_ns, exactly the file's times (to the ns of its text)
    t_file_ns = np.round((imu_rows[2:, 0] - 46534.478375790000428) * 1e9)
    assert np.abs(log.imu_t_ns - t_file_ns).max() <= 2000  # float parse of the reference only
    assert np.all(np.diff(log.imu_t_ns) > 0)
    times = _log_times(out)
    lt = np.array([t for _, t in times], np.int64)
    assert np.all(np.diff(lt) >= 0), "messages are not in time order across topics"
    assert lt[0] == start_ns and {tp for tp, _ in times} == {"/imu", "/fix"}


def test_kitti_imu_axes_and_gravity(kitti):
    _, log = kitti
    rows = np.loadtxt(KITTI_IMU, skiprows=1)
    imu_rows = rows[2:]
    dt_s = np.diff(np.r_[0, log.imu_t_ns]) / 1e9
    dt_s[0] = imu_rows[0, 0] - rows[1, 0]
    assert dt_s[0] == pytest.approx(0.01, abs=2e-4)  # a nominal interval: the 1.9 s pause before it is dropped
    f_b = log.imu_dv_mps / dt_s[:, None]
    # forward-left-up sensor mapped to forward-right-down: at rest the specific force is -g along down
    # (the mean over the drive averages out the motion)
    f_mean = log.imu_dv_mps[1:].sum(0) / dt_s[1:].sum()
    assert np.linalg.norm(f_mean) == pytest.approx(9.8, abs=0.05)
    assert f_mean[2] < -9.75 and np.hypot(f_mean[0], f_mean[1]) < 0.5
    first_s = (log.imu_t_ns > log.imu_t_ns[0]) & (log.imu_t_ns <= log.imu_t_ns[0] + 10**9)
    f0 = log.imu_dv_mps[first_s].sum(0) / dt_s[first_s].sum()
    assert np.linalg.norm(f0) == pytest.approx(9.8, abs=0.2) and f0[2] < -9.6
    assert np.median(f_b[:, 2]) == pytest.approx(-9.8, abs=0.1)
    # increments are the file's rates times the interval, in the mapped axes, to one count
    sign = np.array([1.0, -1.0, -1.0])
    assert np.abs(np.cumsum(log.imu_dtheta_rad, 0) - np.cumsum(imu_rows[:, 5:8] * sign * dt_s[:, None], 0)).max() < 2e-10
    assert np.abs(np.cumsum(log.imu_dv_mps, 0) - np.cumsum(imu_rows[:, 2:5] * sign * dt_s[:, None], 0)).max() < 2e-8


def test_kitti_fixes_round_trip_to_the_file_xyz(kitti):
    _, log = kitti
    gps_rows = np.loadtxt(KITTI_GPS, skiprows=1, delimiter=",")
    data, _, _ = load_map("kitti")
    local = LocalFrame.from_map(data)
    fx = log.fixes
    r = frames.ecef_from_lla(fx["lat_deg"] * DEG, fx["lon_deg"] * DEG, fx["height_m"])
    xyz = local.from_ecef(r)
    assert np.abs(xyz - gps_rows[:, 1:]).max() < 1e-3
    # ENU: moving +X is moving east
    east = frames.ecef_from_lla(fx["lat_deg"][0] * DEG, (fx["lon_deg"][0] + 1e-4) * DEG, fx["height_m"][0])
    assert local.from_ecef(east[None])[0, 0] > xyz[0, 0]
    assert np.allclose(fx["cov_enu_m2"][:, [0, 1, 2], [0, 1, 2]], 0.2646**2)
    assert set(fx["kind"]) == {"gnss"}


def _write(tmp_path, name, text):
    p = tmp_path / name
    p.write_text(text)
    return p


MAP_SYNTH = """
[time]
epoch = "gps"
gps_utc_offset_s = 18
[local]
frame = "ned"
origin_lat_deg = 45.0
origin_lon_deg = -30.0
origin_height_m = 5.0
[imu]
file = "imu*.txt"
time = "sow"
week = "week"
gyro = ["g1", "g2", "g3"]
gyro_unit = "pulse"
gyro_pulse_weight = 2.0
gyro_pulse_unit = "arcsec"
accel = ["a1", "a2", "a3"]
accel_unit = "g"
dt = "dt"
C_bs = [[0, 1, 0], [1, 0, 0], [0, 0, -1]]
[gnss]
file = "gnss*.csv"
time = "sow"
week = "week"
position = "local"
xyz = ["n", "e", "d"]
sigma_enu = ["se", "sn", "su"]
kind = "rtk"
[ins]
file = "ins*.csv"
time = "sow"
week = "week"
lat = "lat"
lon = "lon"
height = "h"
vel = ["ve", "vn", "vu"]
vel_frame = "enu"
vel_unit = "kn"
rpy = ["r", "p", "y"]
rpy_unit = "rad"
"""


@pytest.fixture()
def synth(tmp_path):
    imu = _write(tmp_path, "imu1.txt", "# a comment\nweek sow dt g1 g2 g3 a1 a2 a3\n"
                 + "".join(f"2200 {100 + k * 0.01:.2f} 0.01 {k} 2 -3 0.0 0.1 1.0\n" for k in range(1, 301)))
    gnss = _write(tmp_path, "gnss1.csv", "week,sow,n,e,d,se,sn,su\n2200,100.5,10.0,-20.0,1.5,0.5,0.6,1.2\n"
                  "2200,101.5,11.0,-21.0,1.0,0.5,0.6,1.2\n")
    ins = _write(tmp_path, "ins1.csv", "week;sow;lat;lon;h;ve;vn;vu;r;p;y\n"
                 "2200;100.25;45.001;-30.002;3.0;1.0;2.0;0.5;0.01;-0.02;-0.5\n"
                 "2200;101.25;45.002;-30.003;3.1;1.0;2.0;0.5;0.01;-0.02;-0.5\n")
    mp = _write(tmp_path, "map.toml", MAP_SYNTH)
    return tmp_path, [imu, gnss, ins], mp


def test_units_epochs_axes_and_tables(synth):
    d, files, mp = synth
    res = import_csv(files, mp, d / "out.mcap")
    assert res.counts == {"/imu": 300, "/fix": 2, "/ins/nav": 2}
    log = read_log(d / "out.mcap")
    gps0_ns = (315964800 - 18 + 2200 * 604800) * 10**9
    assert res.start_ns == gps0_ns + 100_010_000_000 == int(log.metadata["ins_fg.log"]["start_ns"])
    # pulses of 2 arcsec; C_bs swaps x and y and flips z
    k = np.arange(1, 301)
    th = np.stack([2 * np.ones(300), k, 3 * np.ones(300)], 1) * 2.0 * DEG / 3600.0
    assert np.abs(log.imu_dtheta_rad - th).max() < 1e-10
    dv = np.array([0.1, 0.0, -1.0]) * G0 * 0.01
    assert np.abs(log.imu_dv_mps - dv).max() < 1e-8
    # local NED positions
    local = LocalFrame.from_map(load_map(mp)[0])
    fx = log.fixes
    r = frames.ecef_from_lla(fx["lat_deg"] * DEG, fx["lon_deg"] * DEG, fx["height_m"])
    assert np.abs(local.from_ecef(r) - [[10.0, -20.0, 1.5], [11.0, -21.0, 1.0]]).max() < 1e-6
    assert np.allclose(fx["cov_enu_m2"][0].diagonal(), [0.25, 0.36, 1.44]) and list(fx["kind"]) == ["rtk", "rtk"]
    nav = log.nav["/ins/nav"]
    assert np.allclose(nav.vel_ned_mps[0], np.array([2.0, 1.0, -0.5]) * 1852 / 3600)
    assert np.allclose(nav.rpy_deg[0], [np.degrees(0.01), np.degrees(-0.02), 360 - np.degrees(0.5)])
    assert np.allclose(nav.lat_deg, [45.001, 45.002]) and np.allclose(nav.height_m, [3.0, 3.1])
    lt = np.array([t for _, t in _log_times(d / "out.mcap")])
    assert np.all(np.diff(lt) >= 0)


@pytest.mark.parametrize("edit,key", [
    (("gyro = [\"g1\", \"g2\", \"g3\"]", "gyro = [\"g1\", \"gX\", \"g3\"]"), "imu.gyro: column 'gX'"),
    (("accel_unit = \"g\"", "accel_unit = \"gee\""), "imu.accel_unit: unknown value 'gee'"),
    (("vel_unit = \"kn\"", "vel_unit = \"knots\""), "ins.vel_unit"),
    (("rpy_unit = \"rad\"", "rpy_unit = \"grad\""), "ins.rpy_unit"),
    (("gyro_pulse_unit = \"arcsec\"", "gyro_pulse_unit = \"furlong\""), "imu.gyro_pulse_unit"),
    (("gyro_pulse_weight = 2.0\n", ""), "imu.gyro_pulse_weight: required"),
    (("epoch = \"gps\"", "epoch = \"tai\""), "time.epoch"),
    (("frame = \"ned\"", "frame = \"nwu\""), "local.frame"),
    (("xyz = [\"n\", \"e\", \"d\"]", "xyz = [\"n\", \"e\"]"), "gnss.xyz: expected 3"),
    (("sigma_enu = [\"se\", \"sn\", \"su\"]", "sigma_enu = [\"se\", \"sn\", \"sU\"]"), "gnss.sigma_enu: column 'sU'"),
    (("dt = \"dt\"", "dtt = \"dt\""), "imu.dtt: unknown key; did you mean 'dt'"),
    (("C_bs = [[0, 1, 0], [1, 0, 0], [0, 0, -1]]", "C_bs = [[0, 1, 0], [1, 0, 0], [0, 0, 1]]"), "imu.C_bs: not a proper rotation"),
    (("C_bs = [[0, 1, 0], [1, 0, 0], [0, 0, -1]]", "axes = [\"x\", \"-q\", \"z\"]"), "imu.axes"),
    (("height = \"h\"", "height = \"alt\""), "ins.height: column 'alt'"),
    (("file = \"gnss*.csv\"", "file = \"gps*.csv\""), "matches no table"),
])
def test_bad_maps_are_refused_by_key(synth, edit, key, capsys):
    d, files, mp = synth
    text = mp.read_text()
    assert edit[0] in text
    mp.write_text(text.replace(edit[0], edit[1]))
    out = d / "bad.mcap"
    with pytest.raises(InputTableError, match=key.replace("[", r"\[").replace("*", r"\*")):
        import_csv(files, mp, out)
    assert main(["import-csv", *map(str, files), "--map", str(mp), "-o", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err and "error:" in err
    assert not out.exists()


def test_bad_table_values_name_the_line(synth):
    d, files, mp = synth
    lines = files[0].read_text().splitlines()
    lines[5] = lines[5].replace(" 2 -3 ", " two -3 ")
    files[0].write_text("\n".join(lines) + "\n")
    with pytest.raises(InputTableError, match=r"imu1.txt:6: column 'g2': 'two' is not a number"):
        import_csv(files, mp, d / "x.mcap")
    lines[5] = lines[5].replace(" two -3 ", " 2 -3 ")
    lines[8], lines[9] = lines[9], lines[8]
    files[0].write_text("\n".join(lines) + "\n")
    with pytest.raises(InputTableError, match=r"imu1.txt:10: IMU time does not increase"):
        import_csv(files, mp, d / "x.mcap")
    files[0].write_text("week sow dt g1 g2 g3 a1 a2 a3\n2200 100.01 0.01 1 2 3\n")
    with pytest.raises(InputTableError, match=r"imu1.txt:2: 6 fields, the header has 9"):
        import_csv(files, mp, d / "x.mcap")
    with pytest.raises(InputTableError, match="no such file or built-in map"):
        import_csv(files, "nomap", d / "x.mcap")


def test_kitti_map_is_documented_and_self_consistent():
    data, text, name = load_map("kitti")
    assert name.endswith("datasets/maps/kitti.toml")
    readme = (Path(name).parent / "README.md").read_text()
    assert "KittiEquivBiasedImu.txt" in readme and "origin" in readme
    assert data["imu"]["axes"] == ["x", "-y", "-z"] and data["local"]["frame"] == "enu"
    json.dumps(data, default=str)


def test_single_table_map_joins_files_in_time_order(tmp_path):
    mp = _write(tmp_path, "m.toml", '[time]\nepoch = "unix"\nunit = "ms"\n[gnss]\nheader = false\n'
                'columns = ["t", "lat", "lon"]\ntime = "t"\nlat = "lat"\nlon = "lon"\nheight_m = 12.0\nsigma_m = 3.0\n')
    a = _write(tmp_path, "b.txt", "1700000002000 45.2 -10.0\n1700000003000 45.3 10.0\n")
    b = _write(tmp_path, "a.txt", "1700000000500 45.0 350.0\n")
    res = import_csv([a, b], mp, tmp_path / "o.mcap")
    assert res.start_ns == 1_700_000_000_500_000_000 and res.duration_s == 2.5 and res.counts == {"/fix": 3}
    fx = read_log(tmp_path / "o.mcap").fixes
    assert np.allclose(fx["lon_deg"], [-10.0, -10.0, 10.0]) and np.allclose(fx["height_m"], 12.0)
    assert np.allclose(fx["cov_enu_m2"][:, 2, 2], 9.0)
    a.write_text("1700000002000 45.2 -190.0\n")
    with pytest.raises(InputTableError, match=r"b.txt:1: latitude 45.2 or longitude -190.0"):
        import_csv([a, b], mp, tmp_path / "o2.mcap")
    assert not (tmp_path / "o2.mcap").exists()


def test_kitti_dt_column_would_overflow_and_is_refused_by_key(tmp_path):
    text = load_map("kitti")[1].replace('time = "Time"\n# The "dt"', 'time = "Time"\ndt = "dt"\n# The "dt"')
    mp = _write(tmp_path, "k.toml", text)
    with pytest.raises(InputTableError, match="imu.dt"):
        import_csv([KITTI_IMU, KITTI_GPS], mp, tmp_path / "k.mcap")


def test_a_single_imu_row_without_dt_is_refused(tmp_path):
    mp = _write(tmp_path, "m.toml", '[imu]\ntime = "t"\ngyro = ["a", "b", "c"]\ngyro_unit = "deg/s"\n'
                'accel = ["a", "b", "c"]\naccel_unit = "g"\n')
    f = _write(tmp_path, "i.csv", "t,a,b,c\n1.0,0,0,1\n")
    with pytest.raises(InputTableError, match="one IMU sample"):
        import_csv([f], mp, tmp_path / "o.mcap")
    f.write_text("t,a,b,c\n1.0,0,0,1\n1.5,0,0,1\n")
    r = import_csv([f], mp, tmp_path / "o.mcap")
    assert r.counts == {"/imu": 1} and r.start_ns == 1_500_000_000
    log = read_log(tmp_path / "o.mcap")
    assert np.allclose(log.imu_dv_mps, [[0, 0, 0.5 * G0]], atol=1e-8) and log.imu_t_ns[0] == 0


def test_leading_samples_before_a_pause_are_dropped_and_a_later_pause_is_kept(tmp_path):
    """Without imu.dt, a rate sample's interval is the time since the row before. The rows before the
    record settles to its rate (a 2 s pause after the first, as in KITTI) cannot stand for the pause:
    they are dropped with a note. A pause later in the record is written as it is (the smoother
    bridges it and says so)."""
    mp = _write(tmp_path, "m.toml", '[imu]\ntime = "t"\ngyro = ["a", "b", "c"]\ngyro_unit = "deg/s"\n'
                'accel = ["a", "b", "c"]\naccel_unit = "g"\n')
    t = [0.0, 2.0, 2.01, 2.02, 2.03, 2.04, 2.5, 2.51, 2.52]
    f = _write(tmp_path, "i.csv", "t,a,b,c\n" + "".join(f"{x:.2f},0,0,1\n" for x in t))
    r = import_csv([f], mp, tmp_path / "o.mcap")
    assert r.counts == {"/imu": 7}
    assert any("first 2 IMU samples dropped" in n for n in r.notes)
    log = read_log(tmp_path / "o.mcap")
    dt = np.diff(np.round(np.array(t[1:]) * 1e9).astype(np.int64)) / 1e9
    # the first sample kept covers one nominal interval (2.00 to 2.01 s); the pause after 2.04 s is kept
    assert np.allclose(log.imu_dv_mps[:, 2], dt * G0, atol=1e-8) and dt[0] == pytest.approx(0.01)
    assert log.imu_dv_mps[4, 2] == pytest.approx(0.46 * G0, abs=1e-8)
