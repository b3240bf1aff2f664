"""The vectorised run finding of the /imu checks (ins_fg/log_checks.py) against plain loops."""
import numpy as np
import pytest

from ins_fg import log_checks as lc


def _runs_loop(mask):
    out, start = [], None
    for i, m in enumerate(mask):
        if m and start is None:
            start = i
        if not m and start is not None:
            out.append((start, i))
            start = None
    if start is not None:
        out.append((start, len(mask)))
    return out


def _frozen_loop(kept, q, flat):
    """The per-run check as it was written before it was vectorised."""
    frozen = np.zeros(len(flat), bool)
    for a, b in _runs_loop(flat):
        if b - a + 1 < lc.FROZEN_MIN_SAMPLES:
            continue
        if all((np.abs(c[a:b] - c[a - 1]) <= 1.5 * qc).all() for c, qc in zip(kept, q)):
            frozen[a:b] = True
    return frozen


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_runs_equal_a_loop(seed):
    rng = np.random.default_rng(seed)
    for n, p in ((0, 0.5), (1, 1.0), (1, 0.0), (50, 0.5), (2000, 0.9), (2000, 0.05)):
        mask = rng.random(n) < p
        assert lc._runs(mask) == _runs_loop(mask)
    assert lc._runs(np.ones(7, bool)) == [(0, 7)]
    assert lc._runs(np.zeros(7, bool)) == []


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_frozen_equals_the_per_run_loop(seed):
    """Six channels that stick for runs of random length (some long enough, some one count off
    on one channel, some too short), in float64 and float32."""
    rng = np.random.default_rng(seed)
    n = 20000
    q = [lc.Q_DTHETA_RAD] * 3 + [lc.Q_DV_MPS] * 3
    cols = [np.cumsum(rng.normal(0, 20 * qc, n)) for qc in q]
    for a in rng.integers(1, n - 40, 60):
        ln = int(rng.integers(3, 30))
        for c, qc in zip(cols, q):
            c[a:a + ln] = c[a - 1] + rng.uniform(-0.7, 0.7, ln) * qc
        if rng.random() < 0.3:  # one channel two counts off in the middle of the run
            ch = int(rng.integers(0, 6))
            cols[ch][a + ln // 2] = cols[ch][a - 1] + 2.0 * q[ch]
    for dtype in (np.float64, np.float32):
        kept = [c.astype(dtype) for c in cols]
        L = 0
        flat = lc._flat_steps(kept[L], 1.5 * q[L])
        ref_flat = np.r_[False, np.abs(np.diff(kept[L])) <= 1.5 * q[L]]
        assert np.array_equal(flat, ref_flat)
        got = lc._frozen(kept, q, flat)
        assert np.array_equal(got, _frozen_loop(kept, q, flat))
        if dtype is np.float64:
            assert got.sum() > 100  # the test has frozen runs to find


def test_nonfinite_rows_and_time_steps():
    rng = np.random.default_rng(5)
    th, dv = rng.normal(size=(1000, 3)), rng.normal(size=(1000, 3))
    th[10, 1], dv[500, 2], th[999, 0] = np.nan, np.inf, -np.inf
    assert np.flatnonzero(lc._nonfinite_rows(th, dv)).tolist() == [10, 500, 999]
    assert np.flatnonzero(lc._nonfinite_rows(th.astype(np.float32), dv.astype(np.float32))).tolist() == [10, 500, 999]
    t = np.arange(0, 10_000_000, 10_000, dtype=np.int64)
    assert lc.first_not_increasing(t) == -1
    t2 = t.copy()
    t2[300] = t2[299]
    assert lc.first_not_increasing(t2) == 299
    t3 = t.copy()
    t3[700:] += 2_000_000_000
    assert lc.steps_at_least(t3, 10_000, 1e9 - 5_000).tolist() == [699]
