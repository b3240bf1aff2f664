"""The simulator works block by block (``ins_fg.simulate.BLOCK_S`` of samples at a time, so that a
month-long voyage fits in memory): the sensor random processes and the INS state carry across
block boundaries, so the block length does not change a single bit of the voyage."""
from __future__ import annotations

import numpy as np
import pytest
from helpers import scenario

from ins_fg import simulate as sim
from ins_fg.io.mcap_log import read_log

SEA = {"roll_amp_deg": 5.0, "pitch_amp_deg": 2.0, "yaw_amp_deg": 1.0, "heave_amp_m": 1.0}


@pytest.mark.parametrize("reset", [False, True])
def test_the_block_length_does_not_change_the_voyage(tmp_path, monkeypatch, reset):
    sc = scenario(voyage={"duration_h": 1.0, "route": [[45.0, -30.0], [45.5, -22.0]], "speed_kn": 15.0}, sea=SEA,
                  ins={"rate_hz": 10.0}, gyro={"preset": "nav_rlg"}, accel={"preset": "nav_rlg"},
                  fixes={"interval_h": 0.25, "sigma_m": 10.0}, log={"enabled": True}, heading={"enabled": True},
                  reset={"at_fixes": reset})
    logs = []
    for block_s in (3600.0, 700.0):  # one block, and blocks that end off the fix and output times
        monkeypatch.setattr(sim, "BLOCK_S", block_s)
        path = tmp_path / f"b{block_s:g}.mcap"
        sim.simulate(sc, path)
        logs.append(read_log(path))
    a, b = logs
    assert np.array_equal(a.imu_t_ns, b.imu_t_ns)
    assert np.array_equal(a.imu_dtheta_rad, b.imu_dtheta_rad) and np.array_equal(a.imu_dv_mps, b.imu_dv_mps)
    for topic in ("/ins/nav", "/truth/nav"):
        for k in ("t_s", "lat_deg", "lon_deg", "height_m", "vel_ned_mps", "rpy_deg"):
            assert np.array_equal(getattr(a.nav[topic], k), getattr(b.nav[topic], k)), (topic, k)
    for topic in ("/log", "/heading", "/ins/reset"):
        assert a.json_topics.get(topic) == b.json_topics.get(topic), topic
    assert all(np.array_equal(a.fixes[k], b.fixes[k]) for k in a.fixes)
