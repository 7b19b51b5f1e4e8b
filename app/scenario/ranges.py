"""Physical ranges of the numeric inputs, shared by scenario files, ``--set`` and the live app.

A value inside its type but outside any physically meaningful range (a 1e100 m
sphere, a 1000 m activation distance, a 100 ms period with 200/s gains) is
refused where it enters, with one line naming the field, the value and the
range, instead of reaching the solver.  The ranges are generous for a surgical
scene (a few metres of workspace, centimetres of distances) and tight enough
that every product of them stays far from floating-point overflow.

Cross-field rules (:func:`collision_problem`) tie the collision distances to
each other and to the control period.
"""

from __future__ import annotations

import math

WORKSPACE_M = 3.0
"""Every point (bases, trocars, targets, obstacles) lies within this of the world
origin, per coordinate [m]."""
ANGLE_RAD = 2.0 * math.pi
"""Roll-pitch-yaw angles and phases lie within +-this [rad]."""

DT_S = (1e-4, 0.02)
"""Control period [s]: 0.1 to 20 ms.  Every rate is capped for the period
(:func:`app.tasks.base.discrete_rate_per_s`), so any period in this range is
stable; longer periods make the first-order (Euler) step itself too coarse for a
0.1 mm RCM under fast motion."""
DURATION_S = 3600.0
"""Longest scenario [s]."""

RATE_PER_S = 1e4
"""Largest convergence rate of a task (RCM, tracking, insertion) [1/s]."""
COLLISION_GAIN_PER_S = 1e3
"""Largest collision-avoidance rate [1/s]."""
WEIGHT_MAX = 100.0
"""Largest relative task weight (the tracking weight is 1)."""
MANIPULABILITY_WEIGHT_MAX = 1.0
"""Largest manipulability weight."""
MANIPULABILITY_GAIN_PER_S = 100.0
"""Largest manipulability growth rate [1/s]."""
DAMPING = (1e-9, 1.0)
"""Level regularisation ``K_d`` (dimensionless, against unit task weights)."""
LINEAR_SPEED_M_S = 1.0
"""Largest corrective tip speed, tip speed of a scripted path, obstacle speed and
damper approach speed [m/s]."""
ANGULAR_SPEED_RAD_S = 10.0
"""Largest corrective and scripted angular tip speed [rad/s]."""

ACTIVATION_M = 0.2
"""Largest activation distance of the priority transition [m]."""
SAFETY_M = 0.05
"""Largest safety distance [m]."""
INFLUENCE_M = 0.2
"""Largest velocity-damper influence distance [m]."""
MIN_GAP_M = 1e-3
"""The activation and damper influence distances exceed the safety distance by at
least this [m]: a narrower ramp makes beta (Lipschitz ``1/gap``) or the damper
(rate ``xi/gap``) switch within one step."""

RADIUS_M = 0.5
"""Largest obstacle radius (sphere, capsule) and path radius [m]."""
SIZE_M = 1.0
"""Largest obstacle edge (box ``size_m``) and capsule ``length_m`` [m]."""
MESH_EXTENT_M = 1.0
"""Every vertex of a scaled obstacle mesh lies within this of the mesh's own origin,
per coordinate [m] (a mesh in millimetres read as metres is 1000 times too big)."""
MESH_SCALE = 1e3
"""Largest mesh ``scale`` (dimensionless; it must also be > 0)."""
MESH_FILE_BYTES_MAX = 20_000_000
"""Largest obstacle mesh file [bytes]: refused before trimesh parses it (an ASCII STL of
:data:`MESH_FACES_MAX` triangles is ~5 MB)."""
MESH_FACES_MAX = 20_000
"""Most triangles of an obstacle mesh after loading (its convex hull is what the
distance queries use, :mod:`app.scenario.obstacles`; a larger file is a mistake)."""
PERIOD_S = 3600.0
"""Longest path period [s]."""


def distance_problem(activation_m: float, safety_m: float) -> tuple[str, str, float] | None:
    """The first range or gap rule the two transition distances break, or ``None``.

    Returns:
        ``(key, requirement, value)`` as :func:`collision_problem`.
    """
    if not 0.0 < activation_m <= ACTIVATION_M:
        return ("activation_distance_m", f"must be > 0 and <= {ACTIVATION_M:g} [m]",
                activation_m)
    if not 0.0 <= safety_m <= SAFETY_M:
        return ("safety_distance_m", f"must be >= 0 and <= {SAFETY_M:g} [m]", safety_m)
    return _gap_problem("activation_distance_m", activation_m, safety_m)


def _gap_problem(name: str, bound_m: float, safety_m: float) -> tuple[str, str, float] | None:
    if not safety_m + MIN_GAP_M <= bound_m:
        return ("safety_distance_m",
                f"must be at least {MIN_GAP_M * 1e3:g} mm below {name} ({bound_m!r} m)",
                safety_m)
    return None


def collision_problem(activation_m: float, safety_m: float, influence_m: float,
                      xi_m_s: float, dt_s: float) -> tuple[str, str, float] | None:
    """The first cross-field rule the collision distances break, or ``None``.

    Rules: ``safety + MIN_GAP <= activation`` and ``safety + MIN_GAP <= influence``;
    the damper's rate ``xi / (influence - safety)`` at most ``1 / dt`` (the distance
    may close at most the remaining margin in one step).

    Returns:
        ``(field, requirement, value)``: the field to blame (``collision.<key>``), what it
        must satisfy, and its value.
    """
    for name, bound in (("activation_distance_m", activation_m),
                        ("damper_influence_distance_m", influence_m)):
        problem = _gap_problem(name, bound, safety_m)
        if problem is not None:
            return problem
    xi_max = (influence_m - safety_m) / dt_s
    if xi_m_s > xi_max:
        return ("damper_xi_m_s",
                f"must be <= (damper_influence_distance_m - safety_distance_m) / dt_s "
                f"= {xi_max:.4g} m/s at dt_s = {dt_s!r} s", xi_m_s)
    return None
