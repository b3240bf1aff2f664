"""The reader in threads: a study's threaded Dask workers read logs side by side.

One ``zstandard.ZstdDecompressor`` shared by threads corrupted their chunks (the CRC check then
dropped them as damaged, and a strapdown smooth in a threaded LocalCluster came out at 43 km).
"""
from __future__ import annotations

import threading

import numpy as np

from ins_fg import read_log
from ins_fg.scenario import load, with_overrides
from ins_fg.simulate import simulate


def test_threads_reading_at_once_get_the_same_log(tmp_path):
    sc = with_overrides(load("default"), **{"voyage.duration_h": 0.5, "ins.rate_hz": 50.0})
    p = tmp_path / "v.mcap"
    simulate(sc, p)
    ref = read_log(p, topics=["/imu", "/fix", "/log"])
    out: list = [None] * 6
    errors: list = []
    barrier = threading.Barrier(len(out))

    def work(i: int) -> None:
        try:
            barrier.wait()
            for _ in range(3):
                out[i] = read_log(p, topics=["/imu", "/fix", "/log"])
        except Exception as e:  # noqa: BLE001 - reported below
            errors.append(e)

    threads = [threading.Thread(target=work, args=(i,)) for i in range(len(out))]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert not errors, errors
    for log in out:
        assert not log.warnings, log.warnings  # no chunk refused as damaged
        assert np.array_equal(log.imu_t_ns, ref.imu_t_ns)
        assert np.array_equal(log.imu_dtheta_rad, ref.imu_dtheta_rad)
        assert np.array_equal(log.imu_dv_mps, ref.imu_dv_mps)
