"""chi2_ppf against scipy.stats.chi2.ppf (the import it avoids)."""
import numpy as np
import pytest
from scipy import stats

from ins_fg.smoothing.chi_square import chi2_ppf


@pytest.mark.parametrize("dof", [1, 2, 3, 6, 9, 30, 1000])
@pytest.mark.parametrize("prob", [0.5, 0.9, 0.99, 0.999, 1 - 1e-6])
def test_equals_scipy_stats(prob, dof):
    assert chi2_ppf(prob, dof) == pytest.approx(stats.chi2.ppf(prob, dof), rel=1e-12)


def test_arrays_broadcast():
    got = chi2_ppf(0.99, np.array([1, 2, 3]))
    assert got.shape == (3,)
    np.testing.assert_allclose(got, stats.chi2.ppf(0.99, [1, 2, 3]), rtol=1e-12)
