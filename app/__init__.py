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

__version__ = "0.1.0"
