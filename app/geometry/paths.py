"""Analytic target paths, compiled (numba): a circle run by the tool tip while its
orientation oscillates (the scenario's ``CircleTarget``, :mod:`app.scenario.trajectory`)."""

from __future__ import annotations

import math

import numpy as np
from numba import njit


@njit(cache=True)
def circle_sample(t_s: float, phase_rad: float, direction: float, w_rad_s: float,
                  radius_m: float, amplitude_rad: float, centre: np.ndarray, u: np.ndarray,
                  v: np.ndarray, R0: np.ndarray, axis: np.ndarray
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A circle target at ``t_s`` [s]: its rotation, position [m] and body twist
    ``(v, w)`` [m/s, rad/s] (one compiled call: the numpy version cost 14-22 us a
    target, most of a scripted scene's live-loop overhead).

    The tip runs at angle ``phase + direction w t`` on the circle of centre
    ``centre`` spanned by the unit vectors ``u``, ``v``; the orientation is
    ``R0 exp(axis a sin(w t))`` (``axis`` a unit vector, ``exp`` by Rodrigues'
    formula, its series below 1e-4 rad); the twist is the exact derivative in the
    tip frame.
    """
    th = phase_rad + direction * w_rad_s * t_s
    c, s = math.cos(th), math.sin(th)
    k = radius_m * direction * w_rad_s
    p = np.empty(3)
    v_world = np.empty(3)
    for i in range(3):
        p[i] = centre[i] + radius_m * (c * u[i] + s * v[i])
        v_world[i] = k * (-s * u[i] + c * v[i])
    angle = amplitude_rad * math.sin(w_rad_s * t_s)
    # exp3(axis * angle), |axis| = 1: I + sin(angle) K + (1 - cos(angle)) K^2.
    if abs(angle) < 1e-4:
        a2 = angle * angle
        sa, ca = angle * (1.0 - a2 / 6.0), a2 * (0.5 - a2 / 24.0)
    else:
        sa, ca = math.sin(angle), 1.0 - math.cos(angle)
    x, y, z = axis[0], axis[1], axis[2]
    K = np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])
    E = np.eye(3) + sa * K + ca * (K @ K)
    R = np.empty((3, 3))
    for i in range(3):
        for j in range(3):
            R[i, j] = R0[i, 0] * E[0, j] + R0[i, 1] * E[1, j] + R0[i, 2] * E[2, j]
    twist = np.empty(6)
    spin = amplitude_rad * w_rad_s * math.cos(w_rad_s * t_s)
    for j in range(3):
        twist[j] = R[0, j] * v_world[0] + R[1, j] * v_world[1] + R[2, j] * v_world[2]
        twist[3 + j] = axis[j] * spin
    return R, p, twist
