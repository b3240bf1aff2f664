"""The raw-IMU smoother's record check without record-long temporaries: the median sample interval
is ``np.median(np.diff(t))`` exactly, gaps and time errors are found as before."""
from __future__ import annotations


import numpy as np
import pytest

from ins_fg.smoothing.config import SmootherError
from ins_fg.smoothing.raw_imu import check_imu, median_interval_ns


@pytest.mark.parametrize("kind", ["regular", "jitter", "three rates", "random", "two samples"])
def test_the_median_interval_is_numpys_exactly(kind):
    rng = np.random.default_rng(7)
    for _ in range(200):
        n = 2 if kind == "two samples" else int(rng.integers(3, 5000))
        d = {"regular": lambda: np.full(n - 1, 20_000_000),
             "jitter": lambda: 20_000_000 + rng.integers(-3, 4, n - 1),
             "three rates": lambda: rng.choice([10, 20, 30], n - 1, p=[0.5, 0.2, 0.3]),
             "random": lambda: rng.integers(1, 100, n - 1),
             "two samples": lambda: rng.integers(1, 100, 1)}[kind]()
        t = np.r_[0, np.cumsum(d)].astype(np.int64) + 10**15
        assert median_interval_ns(t) == float(np.median(np.diff(t)))


class _Log:
    def __init__(self, t):
        self.path = "x.mcap"
        self.imu_t_ns = t
        self.imu_dtheta_rad = np.zeros((len(t), 3))
        self.imu_dv_mps = np.zeros((len(t), 3))


def test_gaps_and_time_errors_as_the_plain_differences_find_them():
    t = np.arange(1, 1001, dtype=np.int64) * 10_000_000
    t[500:] += 25_000_000        # 2.5 intervals missing: a gap
    t[800:] += 5_000_000         # 1.5 intervals exactly: not a gap (d > 1.5 dt_nom)
    t[900:] += 5_000_001         # just over: a gap
    _, _, _, dt, gaps = check_imu(_Log(t))
    d = np.diff(t)
    assert dt == float(np.median(d))
    assert [g["sample"] for g in gaps] == (np.nonzero(d > 1.5 * dt)[0] + 1).tolist() == [500, 900]
    back = t.copy()
    back[300] = back[299] - 1
    with pytest.raises(SmootherError, match=r"sample 300 at t = .* goes backwards in time"):
        check_imu(_Log(back))
    same = t.copy()
    same[300] = same[299]
    with pytest.raises(SmootherError, match=r"sample 300 at t = .* repeats the previous time stamp"):
        check_imu(_Log(same))
