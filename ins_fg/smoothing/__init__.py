"""Smoothing: one solver (:mod:`.solver`) and the problems that hand it their blocks.

* :mod:`.solver` -- Gauss-Newton with line search, GTSAM elimination, marginal covariances,
  robust reweighting hooks, the fixed-lag marginal prior and window loop; it knows no IMU, INS
  type or topic.
* :mod:`.config` -- :class:`~.config.SmootherConfig` and :class:`~.config.SmootherError`.
* :mod:`.aiding` -- fixes, log speed, heading and depth attached to the nodes, for every problem.
* :mod:`.raw_imu` -- the problem of a strapdown log's raw ``/imu`` increments.
* :mod:`.ins_output` -- the problem of an INS-output log (the INS's error state and its drifts,
  :mod:`factors.ins_drift`), for every INS type.
* :mod:`.solution` -- :class:`~.solution.Solution`, the fit status and the summary.

Imports run one way: the problems -> :mod:`.solution`, :mod:`.solver`, :mod:`.aiding` ->
:mod:`.config` -> :mod:`factors`; no problem imports another. The public entry point stays
:func:`ins_fg.smooth` (:mod:`ins_fg.smoother`), which picks the problem by what the log holds.
"""
