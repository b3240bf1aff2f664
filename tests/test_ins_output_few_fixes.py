"""INS-output smoothing with fewer than two usable fixes: no segments to test, and no crash."""
import numpy as np

from ins_fg.io.mcap_log import LogWriter, read_log
from ins_fg.smoother import SmootherConfig
from ins_fg.smoothing.ins_output import InsOutputOptions, smooth_ins_output


def _straight_log(path, fix_times_s):
    """A 10-min output steaming north at 5 m/s from 22 S 17 W, and fixes on its track."""
    t = np.arange(0.0, 600.0 + 1e-9, 1.0)
    lat = -22.0 + np.degrees(5.0 * t / 6.3457e6)
    lon = np.full_like(t, -17.0)
    with LogWriter(path, 1_406_851_200 * 10**9) as w:
        w.write_nav("/ins/nav", (t * 1e9).astype(np.int64), lat, lon, 0 * t, np.tile([5.0, 0.0, 0.0], (len(t), 1)),
                    np.zeros((len(t), 3)))
        ft = np.asarray(fix_times_s, float)
        if len(ft):
            w.write_fixes("/fix", (ft * 1e9).astype(np.int64), np.interp(ft, t, lat), np.interp(ft, t, lon), 0 * ft,
                          np.tile(np.diag([25.0, 25.0, 100.0]), (len(ft), 1, 1)), "gnss")
    return read_log(path)


def test_one_fix_smooths_with_no_segments(tmp_path):
    log = _straight_log(tmp_path / "one.mcap", [300.0])
    sol = smooth_ins_output(log, SmootherConfig(), InsOutputOptions(ins_type="strapdown"))
    fit = sol.summary["fit"]
    assert fit["segments"]["n"] == 0 and fit["segments"]["failed"] == 0
    assert sol.summary["measurements"]["/fix"]["used"] == 1
    assert np.all(np.isfinite(sol.pos_sigma_ned_m))


def test_no_fix_smooths_with_no_segments(tmp_path):
    log = _straight_log(tmp_path / "none.mcap", [])
    sol = smooth_ins_output(log, SmootherConfig(), InsOutputOptions(ins_type="strapdown"))
    assert sol.summary["fit"]["segments"]["n"] == 0
    assert any("no usable fixes" in w for w in sol.summary["warnings"])


def test_most_fixes_refused_is_a_poor_fit(tmp_path):
    """When most fixes are refused the fit is not ok, whatever the chi-square of what is left."""
    import copy

    import numpy as np

    from ins_fg.io.mcap_log import read_log
    from ins_fg.simulate import simulate
    from ins_fg.smoother import SmootherConfig
    from ins_fg.smoothing.ins_output import smooth_ins_output
    from helpers import scenario

    p = tmp_path / "v.mcap"
    simulate(scenario(voyage={"duration_h": 8.0, "route": [[45.0, -30.0], [46.0, -20.0]], "speed_kn": 15.0},
                      ins={"type": "analytic", "rate_hz": 1.0, "nav_rate_hz": 0.1},
                      fixes={"enabled": True, "interval_h": 1.0, "sigma_m": 30.0}), p)
    log = read_log(p, with_imu=False)
    lg = copy.copy(log)
    fx = {k: (v.copy() if isinstance(v, np.ndarray) else v) for k, v in log.fixes.items()}
    fx["lat_deg"][2::1] += np.arange(len(fx["lat_deg"]) - 2) * 0.5  # every fix after the second walks away
    lg.fixes = fx
    s = smooth_ins_output(lg, SmootherConfig()).summary
    assert not s["fit"]["ok"] and any("fixes refused" in w for w in s["warnings"])
