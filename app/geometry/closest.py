"""Closed-form distances of capsule pairs, compiled: what coal's GJK computes for them.

A capsule is a segment ``[a, b]`` swept by a ball of radius ``r`` (a sphere is a
segment of length 0).  The signed distance of two capsules is ``|c2 - c1| - r1 - r2``
with ``c1``, ``c2`` the closest points of their segments; the unit normal from A to B
is ``n = (c2 - c1) / |c2 - c1|`` and the witness points are ``c1 + r1 n`` and
``c2 - r2 n``.  Where the segments (nearly) touch, ``n`` is undefined: the kernel
then reports the pair as not done and the caller asks coal.

The closest points of two segments follow Ericson (Real-Time Collision Detection,
5.1.9): minimise ``|a1 + s d1 - a2 - t d2|`` over ``s, t`` in ``[0, 1]``, clamping ``s``
and recomputing ``t``; ``s`` from cross products, which stay exact for nearly parallel
segments where the book's differences of dot products cancel.  For parallel segments
the closest points are not unique; any pair of them gives the distance, and this
kernel takes ``s = 0`` (as the book does).
``tests/core/test_closest.py`` holds distances and witness points to coal's within 1e-9 m
at random poses, penetrating ones included.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

TOUCHING_M = 1e-9
"""Segments closer than this leave the normal undefined (the pair goes to coal) [m]."""
_PARALLEL = 1e-280
"""``|d1 x d2|^2`` relative to ``|d1|^2 |d2|^2`` at or below which segments count as
parallel (any pair of closest points then gives the distance; ``s = 0``): only where
the quotient would no longer be a number."""


@njit(cache=True)
def segment_closest(a1: np.ndarray, b1: np.ndarray, a2: np.ndarray, b2: np.ndarray,
                    c1: np.ndarray, c2: np.ndarray) -> None:
    """Closest points ``c1`` on ``[a1, b1]`` and ``c2`` on ``[a2, b2]`` (written in place)."""
    d1x, d1y, d1z = b1[0] - a1[0], b1[1] - a1[1], b1[2] - a1[2]
    d2x, d2y, d2z = b2[0] - a2[0], b2[1] - a2[1], b2[2] - a2[2]
    rx, ry, rz = a1[0] - a2[0], a1[1] - a2[1], a1[2] - a2[2]
    aa = d1x * d1x + d1y * d1y + d1z * d1z
    ee = d2x * d2x + d2y * d2y + d2z * d2z
    f = d2x * rx + d2y * ry + d2z * rz
    s, t = 0.0, 0.0
    if aa <= 1e-30 and ee <= 1e-30:
        s, t = 0.0, 0.0
    elif aa <= 1e-30:
        t = min(max(f / ee, 0.0), 1.0)
    else:
        c = d1x * rx + d1y * ry + d1z * rz
        if ee <= 1e-30:
            s = min(max(-c / aa, 0.0), 1.0)
        else:
            b = d1x * d2x + d1y * d2y + d1z * d2z
            # Ericson's s = (b f - c ee) / (aa ee - b^2), both written with cross
            # products (Lagrange's identity): |d1 x d2|^2 and -(d1 x d2).(r x d2) keep
            # their relative precision for nearly parallel segments, where the
            # differences of products cancel (axes 2.4e-8 rad apart crossing at their
            # centres came out 2.3e-9 m apart instead of touching).
            cx, cy, cz = d1y * d2z - d1z * d2y, d1z * d2x - d1x * d2z, d1x * d2y - d1y * d2x
            denom = cx * cx + cy * cy + cz * cz
            if denom > _PARALLEL * aa * ee:
                ux, uy, uz = ry * d2z - rz * d2y, rz * d2x - rx * d2z, rx * d2y - ry * d2x
                s = min(max(-(cx * ux + cy * uy + cz * uz) / denom, 0.0), 1.0)
            t = (b * s + f) / ee
            if t < 0.0:
                t = 0.0
                s = min(max(-c / aa, 0.0), 1.0)
            elif t > 1.0:
                t = 1.0
                s = min(max((b - c) / aa, 0.0), 1.0)
    c1[0], c1[1], c1[2] = a1[0] + s * d1x, a1[1] + s * d1y, a1[2] + s * d1z
    c2[0], c2[1], c2[2] = a2[0] + t * d2x, a2[1] + t * d2y, a2[2] + t * d2z


@njit(cache=True)
def capsule_distance(a1: np.ndarray, b1: np.ndarray, r1: float, a2: np.ndarray,
                     b2: np.ndarray, r2: float, p_a: np.ndarray, p_b: np.ndarray,
                     normal: np.ndarray) -> float:
    """Signed distance of two capsules [m] (module docstring), witness points and
    normal written in place; NaN where the segments touch (ask coal)."""
    c1 = np.empty(3)
    c2 = np.empty(3)
    segment_closest(a1, b1, a2, b2, c1, c2)
    dx, dy, dz = c2[0] - c1[0], c2[1] - c1[1], c2[2] - c1[2]
    gap = math.sqrt(dx * dx + dy * dy + dz * dz)
    if not gap > TOUCHING_M:
        return math.nan
    nx, ny, nz = dx / gap, dy / gap, dz / gap
    normal[0], normal[1], normal[2] = nx, ny, nz
    p_a[0], p_a[1], p_a[2] = c1[0] + r1 * nx, c1[1] + r1 * ny, c1[2] + r1 * nz
    p_b[0], p_b[1], p_b[2] = c2[0] - r2 * nx, c2[1] - r2 * ny, c2[2] - r2 * nz
    return gap - r1 - r2


PAIR_COAL, PAIR_CAPSULES, PAIR_SPHERE, PAIR_CAPSULE_OBSTACLE = 0, 1, 2, 3
"""Pair kinds of :func:`measure_pairs`: coal's (boxes, meshes), two tool capsules, a
tool capsule and a sphere, a tool capsule and a capsule obstacle."""


@njit(cache=True)
def measure_pairs(idx: np.ndarray, kind: np.ndarray, table: np.ndarray, ends: np.ndarray,
                  capsule_radius_m: np.ndarray, centres_m: np.ndarray, rotations: np.ndarray,
                  obstacle_radius_m: np.ndarray, obstacle_half_m: np.ndarray,
                  distance: np.ndarray, p_a: np.ndarray, p_b: np.ndarray, normal: np.ndarray,
                  rest: np.ndarray) -> int:
    """Measure the pairs ``idx`` whose kind has a closed form (:func:`capsule_distance`);
    the others (coal's, and touching segments) go into ``rest``, whose count is returned.

    ``table[k]`` = (capsule A, capsule B or -1, obstacle or -1); ``ends`` (C, 2, 3) every
    capsule's axis end points [m]; an obstacle's segment is its centre
    +- ``obstacle_half_m`` along its rotation's z axis (0 for a sphere)."""
    a2 = np.empty(3)
    b2 = np.empty(3)
    m = 0
    for k in idx:
        kk = kind[k]
        d = math.nan
        if kk != PAIR_COAL:
            a = table[k, 0]
            if kk == PAIR_CAPSULES:
                b = table[k, 1]
                d = capsule_distance(ends[a, 0], ends[a, 1], capsule_radius_m[a], ends[b, 0],
                                     ends[b, 1], capsule_radius_m[b], p_a[k], p_b[k],
                                     normal[k])
            else:
                o = table[k, 2]
                h = obstacle_half_m[o]
                for i in range(3):
                    a2[i] = centres_m[o, i] - h * rotations[o, i, 2]
                    b2[i] = centres_m[o, i] + h * rotations[o, i, 2]
                d = capsule_distance(ends[a, 0], ends[a, 1], capsule_radius_m[a], a2, b2,
                                     obstacle_radius_m[o], p_a[k], p_b[k], normal[k])
        if math.isnan(d):
            rest[m] = k
            m += 1
        else:
            distance[k] = d
    return m
