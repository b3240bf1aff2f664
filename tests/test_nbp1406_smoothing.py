"""A real ship log smoothed (issue 10, deliverable 3): the NBP1406 Garmin GPS, gyrocompass and ADCP.

The Seapath's position is its own GNSS position, so it cannot be the drifting INS here; the
navigation output smoothed is the dead reckoning of the gyrocompass and the ADCP (docs/real_logs.md).
Every other Garmin fix is held out; the rest are thinned to one every 2 min (9 fixes in the
gyrocompass's 1000 s); the held-out fixes are the test.

Numbers on these files (2 CPU, shared): held-out RMS 5.7 m (max 12.0 m, 500 fixes); plain dead
reckoning restarted at the same 9 fixes 41.0 m (max 79.4 m); the dead reckoning from the first fix
alone 340 m; the smoother 0.5 s.

The logs are read from the shared copy (/work/shared/datasets/nbp1406, beside the repository) if
present, else from the excerpt kept in datasets/nbp1406 (the same lines, README there).
"""
import hashlib
from pathlib import Path

import numpy as np
import pytest

from ins_fg.io.mcap_log import read_log
from ins_fg.io.nmea_import import import_nmea, load_devices
from ins_fg.smoothing.dead_reckoning import holdout_smoothing

_ROOT = Path(__file__).resolve().parents[1]
FILES = ("NBP1406_gp02-2014-08-01.txt", "NBP1406_gyr1-2014-08-01.txt", "NBP1406_adcp-2014-08-01.txt")
SHARED = next((p / "datasets" / "nbp1406" for p in (_ROOT.parent / "shared", _ROOT.parent.parent / "shared")
               if (p / "datasets" / "nbp1406").is_dir()), None)
VENDORED = _ROOT / "datasets" / "nbp1406"
SOURCE = next((d for d in (SHARED, VENDORED) if d is not None and all((d / f).is_file() for f in FILES)), None)
needs_data = pytest.mark.skipif(SOURCE is None, reason=f"the NBP1406 logs are in neither {SHARED or '../shared'}"
                                f"/datasets/nbp1406 nor {VENDORED} ({', '.join(FILES)})")


def _run(tmp, unit="kn", keep_every_s=120.0):
    dev = load_devices(None)
    dev["log"]["uvh_unit"] = unit
    out = tmp / f"aids_{unit}.mcap"
    import_nmea([SOURCE / f for f in FILES], out, devices=dev)
    log = read_log(out)
    r = holdout_smoothing(log, tmp / f"work_{unit}_{keep_every_s:g}", keep_every_s=keep_every_s)
    r["mean_heading_deg"] = float(np.mean([h["heading_deg"] for h in log.json_topics["/heading"]]))
    return r


@pytest.fixture(scope="module")
def result(tmp_path_factory):
    return _run(tmp_path_factory.mktemp("nbp"))


@needs_data
def test_held_out_fixes_rms_under_15_m(result):
    """Held-out RMS 5.7 m over 500 Garmin fixes (the Garmin's own fast noise is about 2 m)."""
    r = result
    assert r["span_s"][1] - r["span_s"][0] == pytest.approx(999.9, abs=0.5)
    assert r["n_kept"] == 9 and r["n_held"] == 500
    assert r["smoothed_rms_m"] < 15.0, f"held-out RMS {r['smoothed_rms_m']:.2f} m"
    s = r["summary"]
    assert s["measurements"]["/fix"] == {"used": 9, "rejected": 0}
    assert s["fit"]["ok"] and s["fit"]["segments"]["failed"] == 0


@needs_data
def test_plain_dead_reckoning_is_far_worse(result):
    """Plain dead reckoning from the same fixes: 41.0 m RMS; it has no current, scale or heading
    estimate, and the ADCP's speed through the water is 0.6 m/s short of the speed over ground
    (the smoother's current along the heading: 0.59 m/s)."""
    r = result
    assert r["dr_rms_m"] > 25.0 and r["smoothed_rms_m"] < 0.25 * r["dr_rms_m"]
    assert r["dr_from_start_rms_m"] > r["dr_rms_m"]
    # what the smoother made of the difference: a current of about 0.6 m/s along the heading (the
    # EM-type log sees only that component; the athwartship one stays near its prior's width)
    c = np.mean(r["solution"].current_ned_mps, axis=0)
    h = np.radians(r["mean_heading_deg"])
    along = c[0] * np.cos(h) + c[1] * np.sin(h)
    assert 0.4 < along < 0.8, f"current along the heading {along:.2f} m/s"


@needs_data
def test_wrong_log_unit_is_much_worse(tmp_path):
    """The ADCP read as m/s (the README's claim) leaves a 3.6 m/s 'current' that the smoother cannot
    follow: held-out RMS 25 m with three of nine fixes refused."""
    r = _run(tmp_path, unit="mps")
    assert r["smoothed_rms_m"] > 15.0 and r["summary"]["measurements"]["/fix"]["rejected"] >= 1


@pytest.mark.skipif(SHARED is None or not VENDORED.is_dir(), reason="needs both the shared NBP1406 copy and "
                    "datasets/nbp1406 to compare them")
def test_vendored_excerpt_is_the_shared_files_cut_at_00_16_41():
    for f in FILES:
        src = (SHARED / f).read_bytes().splitlines(keepends=True)
        cut = b"".join(ln for ln in src if ln[:19] < b"2014-08-01T00:16:41")
        mine = (VENDORED / f).read_bytes()
        assert mine == cut, f
        readme = (VENDORED / "README.md").read_text()
        assert hashlib.sha256(mine).hexdigest() in readme and hashlib.sha256(b"".join(src)).hexdigest() in readme
