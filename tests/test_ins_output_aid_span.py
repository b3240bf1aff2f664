"""INS-output smoothing: log and heading records outside the /ins/nav record are not used (their
INS values would be the output's end values, held)."""
import numpy as np

from ins_fg.io.mcap_log import LogWriter, read_log
from ins_fg.smoother import SmootherConfig
from ins_fg.smoothing.ins_output import InsOutputOptions, smooth_ins_output


def _log(path, aid_t_s):
    """A 10-min output steaming north at 5 m/s, fixes every 2 min, and log and heading records at
    ``aid_t_s``: 4.5 m/s through the water (a 0.5 m/s current), heading 0."""
    t = np.arange(0.0, 600.0 + 1e-9, 1.0)
    lat = -22.0 + np.degrees(5.0 * t / 6.3457e6)
    lon = np.full_like(t, -17.0)
    ft = np.arange(0.0, 601.0, 120.0)
    a = np.asarray(aid_t_s, float)
    with LogWriter(path, 1_406_851_200 * 10**9) as w:
        w.write_nav("/ins/nav", (t * 1e9).astype(np.int64), lat, lon, 0 * t, np.tile([5.0, 0.0, 0.0], (len(t), 1)),
                    np.zeros((len(t), 3)))
        w.write_fixes("/fix", (ft * 1e9).astype(np.int64), np.interp(ft, t, lat), np.interp(ft, t, lon), 0 * ft,
                      np.tile(np.diag([25.0, 25.0, 100.0]), (len(ft), 1, 1)), "gnss")
        w.write_json("/log", "ins_fg.LogSpeed", (a * 1e9).astype(np.int64),
                     [{"t_s": float(x), "kind": "em", "vel_fwd_mps": 4.5 if x <= 600 else 9.0, "vel_stbd_mps": None,
                       "sigma_mps": 0.1} for x in a])
        w.write_json("/heading", "ins_fg.Heading", (a * 1e9).astype(np.int64),
                     [{"t_s": float(x), "kind": "gyrocompass", "heading_deg": 0.0 if x <= 600 else 20.0,
                       "sigma_deg": 0.5} for x in a])
    return read_log(path)


def test_aids_after_the_output_are_not_used(tmp_path):
    inside = np.arange(0.0, 600.0 + 1e-9, 1.0)
    after = np.arange(601.0, 630.0, 1.0)        # within half a node interval of the last node
    cfg, opts = SmootherConfig(), InsOutputOptions(ins_type="strapdown")
    a = smooth_ins_output(_log(tmp_path / "a.mcap", inside), cfg, opts)
    b = smooth_ins_output(_log(tmp_path / "b.mcap", np.r_[inside, after]), cfg, opts)
    assert b.summary["measurements"]["/log"]["used"] == a.summary["measurements"]["/log"]["used"] == len(inside)
    assert b.summary["measurements"]["/heading"]["used"] == len(inside)
    np.testing.assert_allclose(b.r_e_m, a.r_e_m, atol=1e-6)
    np.testing.assert_allclose(b.ins_errors["heading_error_deg"], a.ins_errors["heading_error_deg"], atol=1e-9)
