"""Hierarchical QP collision avoidance for two surgical manipulators.

The package is laid out by responsibility:

- :mod:`app.model`     pinocchio arm+tool models, coal collision geometry, kinematic state;
- :mod:`app.tasks`     task residuals and Jacobians (RCM, pose, collision, manipulability);
- :mod:`app.limits`    joint limits and the velocity damper (inequalities);
- :mod:`app.hqp`       the prioritised cascade of proxsuite QPs;
- :mod:`app.controller` the two-arm hierarchy wired from tasks and limits;
- :mod:`app.scenario`  TOML scenario files, trajectories and obstacle motion;
- :mod:`app.sim`       headless runs, metrics, plots and the report;
- :mod:`app.web`       the viser teleoperation front end (the only UI code).
"""

import os as _os

# The controller works on matrices of at most ~30 x 30: multi-threaded BLAS only
# adds wake-up latency and steals the second core from the control loop.  Set
# before numpy is first imported (``python -m app`` imports this package first);
# an explicit environment setting wins.
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    _os.environ.setdefault(_var, "1")

__version__ = "0.1.0"
