"""Smoothing: one solver (:mod:`.solver`) and the problems that hand it their blocks.

* :mod:`.solver` -- Gauss-Newton with line search, GTSAM elimination, marginal covariances,
  robust reweighting hooks and the fixed-lag marginal prior; it knows no IMU, INS type or topic.
* :mod:`.ins_output` -- the problem of an INS-output log (the INS's error state and its drifts,
  :mod:`factors.ins_drift`), for every INS type.

The public entry point stays :func:`ins_fg.smooth` (:mod:`ins_fg.smoother`), which picks the
problem by what the log holds.
"""
