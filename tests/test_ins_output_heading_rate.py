"""INS output sparser than the heading samples: the heading is compared only at output times.

A ship yaws in a seaway; the INS heading interpolated between ``/ins/nav`` records 10 s apart is
off by far more than the heading sensor's 0.1 deg, and the old rule (interpolate at every 1 Hz
heading sample) made every segment between fixes fail its chi-square test (``/heading`` 5.4 per
row on a 72 h study voyage), so the smoother re-solved with an added drift model it did not need.
"""
from __future__ import annotations

import numpy as np

from ins_fg import smooth
from ins_fg.scenario import load, with_overrides
from ins_fg.simulate import simulate
from ins_fg.smoother import SmootherConfig
from ins_fg.smoothing.ins_output import HEADING_AT_OUTPUT_S, heading_at_output


def test_heading_at_output_keeps_the_samples_on_output_times():
    t_nav = np.arange(0.0, 100.0, 10.0)
    t_head = np.arange(0.0, 100.0, 1.0) + 0.01
    keep = heading_at_output(t_nav, t_head)
    assert keep is not None and np.array_equal(t_head[keep], t_nav + 0.01)
    # as dense as the samples: all kept; nothing on an output time: all kept (None)
    assert heading_at_output(t_head, t_head) is None
    assert heading_at_output(t_nav, t_head + 3 * HEADING_AT_OUTPUT_S) is None


def test_sparse_output_in_a_seaway_fits():
    sc = with_overrides(load("default"), **{"voyage.duration_h": 12.0, "ins.type": "semi_analytic", "ins.rate_hz": 1.0,
                                            "ins.nav_rate_hz": 0.1, "reset.at_fixes": False, "fixes.interval_h": 2.0})
    res = simulate(sc, in_memory=True)
    sol = smooth(res.log, SmootherConfig(node_interval_s=60.0))
    fit = sol.summary["fit"]
    # 720 node means of about 6 samples each: chi2 per row near 1 (4 is the fit status's own limit)
    assert fit["by_topic"]["/heading"]["chi2_per_n"] < 2.0, fit
    assert fit["ok"] and "adapted_drift_model" not in sol.summary
    assert any("only the" in w and "INS output times" in w for w in sol.summary["warnings"])
