"""Chi-square quantiles for the smoothers' statistical tests, without importing :mod:`scipy.stats`.

``scipy.stats`` takes about a second to import (its distribution machinery), which a batch smooth
of a 24 h log would pay on every run; :func:`scipy.special.chdtri` gives the same quantile
(``tests/test_chi_square.py`` compares the two).
"""
from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.special import chdtri


def chi2_ppf(prob: ArrayLike, dof: ArrayLike) -> float | NDArray:
    """The ``prob`` quantile of the chi-square distribution with ``dof`` degrees of freedom.

    Parameters
    ----------
    prob : float or array, probability in [0, 1) (e.g. ``reject_probability``).
    dof : float or array, degrees of freedom (> 0).

    Returns
    -------
    float or array: ``x`` with ``P(chi2_dof <= x) = prob`` (``scipy.stats.chi2.ppf(prob, dof)``).
    """
    out = chdtri(np.asarray(dof, float), 1.0 - np.asarray(prob, float))
    return float(out) if np.ndim(out) == 0 else out
