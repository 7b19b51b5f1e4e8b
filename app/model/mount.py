"""The default mount of an arm URDF without ``mount_frame``: which link carries the tool
and along which direction its shaft runs.

- The *chain* is the one from the root with the most driven joints (revolute,
  continuous, prismatic), gripper parts left out (:func:`is_gripper_part`); its last
  driven joint is the *wrist joint*.
- The shaft runs along the *approach*: the wrist joint's axis, pointing away from the
  arm (towards the links hung on the wrist, or away from the joints before it), or,
  when the links hung on the wrist lie off that axis (a wrist that ends with a pitch
  joint), the direction towards them.
- The *mount link* is the link hung on the wrist joint through fixed joints (gripper
  parts left out) that lies farthest along the approach; on a tie, one whose z axis
  already runs along it, then the deepest.
- Its *flange* is that link turned (the least rotation) so its z axis runs along the
  approach; the turn about z is chosen with the ready posture
  (:mod:`app.model.ready`).

All of it is read off the URDF's joint origins and axes with every joint at 0.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from app.errors import ModelError
from app.model.urdf_tree import GRIPPER_WORDS, MOVING, _Joint, _Tree, is_gripper_part

ON_AXIS_COS = math.cos(math.radians(35.0))
"""Links hung on the wrist within 35 deg of its axis mark the axis as the approach."""
TINY_M = 1e-6
"""Offsets below this count as none [m]."""


@dataclass(frozen=True)
class DefaultMount:
    """Where the tool goes on an arm without ``mount_frame``.

    Attributes:
        frame: the mount link.
        rotation: the flange in that link's frame (z along the approach), row-major.
        wrist_joint: the chain's last driven joint.
        reason: why this link and direction, one phrase (for error messages).
        candidates: links a user may name as ``mount_frame`` instead (the chain's last
            links and those hung on the wrist).
    """

    frame: str
    rotation: tuple[float, ...]
    wrist_joint: str
    reason: str
    candidates: tuple[str, ...]

    @property
    def R(self) -> np.ndarray:
        """:attr:`rotation` as a 3x3 matrix."""
        return np.asarray(self.rotation, float).reshape(3, 3)


def _origin(j: _Joint) -> pin.SE3:
    el = j.element.find("origin")
    xyz = _vector(el.get("xyz") if el is not None else None, (0.0, 0.0, 0.0))
    rpy = _vector(el.get("rpy") if el is not None else None, (0.0, 0.0, 0.0))
    return pin.SE3(pin.rpy.rpyToMatrix(*rpy), np.asarray(xyz, float))


def _vector(text: str | None, default: tuple[float, float, float]) -> tuple[float, ...]:
    if text is None:
        return default
    try:
        v = tuple(float(x) for x in text.split())
    except ValueError:
        return default
    return v if len(v) == 3 and all(math.isfinite(x) for x in v) else default


def _axis(j: _Joint) -> np.ndarray:
    el = j.element.find("axis")
    a = np.asarray(_vector(el.get("xyz") if el is not None else None, (1.0, 0.0, 0.0)))
    n = float(np.linalg.norm(a))
    return a / n if n > 0 else np.array([1.0, 0.0, 0.0])


def _hung(tree: _Tree, link: str, grippers: bool) -> list[tuple[str, pin.SE3, int]]:
    """Links below ``link`` through fixed joints (with ``grippers``: through every joint,
    at 0), with their placements in ``link``'s frame and depths."""
    out: list[tuple[str, pin.SE3, int]] = []
    stack = [(link, pin.SE3.Identity(), 0)]
    while stack:
        name, T, depth = stack.pop()
        out.append((name, T, depth))
        for j in tree.children.get(name, []):
            if grippers or (j.type == "fixed" and not is_gripper_part(j)):
                stack.append((j.child, T * _origin(j), depth + 1))
    return out


def _least_rotation(v: np.ndarray) -> np.ndarray:
    """The least rotation that takes the z axis to the unit vector ``v``."""
    z = np.array([0.0, 0.0, 1.0])
    c = float(np.clip(v @ z, -1.0, 1.0))
    if c > 1.0 - 1e-12:
        return np.eye(3)
    if c < -1.0 + 1e-12:
        return pin.rpy.rpyToMatrix(math.pi, 0.0, 0.0)
    axis = np.cross(z, v)
    return pin.exp3(axis / np.linalg.norm(axis) * math.acos(c))


def default_mount(tree: _Tree) -> DefaultMount:
    """The default mount of the arm in ``tree`` (module docstring).

    Raises:
        ModelError: the tree has no driven joint.
    """
    end = tree.last_link()
    chain = tree.chain(end)
    driven = [j for j in chain if j.type in MOVING]
    if not driven:
        raise ModelError(f"the URDF has no driven (revolute, continuous or prismatic) joint "
                         f"from its root {tree.root!r}")
    wrist = driven[-1]
    base = wrist.child
    axis = _axis(wrist)
    # What hangs on the wrist (gripper parts included): where the arm goes on.
    points = [T.translation for _, T, _ in _hung(tree, base, grippers=True)
              if np.linalg.norm(T.translation) > TINY_M]
    mean = np.mean(points, axis=0) if points else np.zeros(3)
    if np.linalg.norm(mean) > TINY_M:
        c = float(mean @ axis) / float(np.linalg.norm(mean))
        if abs(c) >= ON_AXIS_COS:
            approach, how = math.copysign(1.0, c) * axis, (
                f"along {wrist.name!r}'s axis, towards the links hung on it")
        else:
            approach, how = mean / np.linalg.norm(mean), (
                f"towards the links hung on {wrist.name!r} (off its axis)")
    else:
        approach, how = _away_from_the_arm(tree, chain, wrist, axis), (
            f"along {wrist.name!r}'s axis, away from the joints before it")
    options = _hung(tree, base, grippers=False)

    def score(item: tuple[str, pin.SE3, int]) -> tuple[float, bool, int]:
        _, T, depth = item
        along = round(float(T.translation @ approach), 6)
        return along, float(T.rotation[:, 2] @ approach) > 1.0 - 1e-9, depth

    frame, T, _ = max(options, key=score)
    R = _least_rotation(T.rotation.T @ approach)
    on_chain = [j.child for j in chain]
    last = on_chain[max(0, on_chain.index(base) - 1):on_chain.index(base) + 1]
    candidates = tuple(dict.fromkeys([*last, *(n for n, _, _ in options)]))
    reason = (f"the default mount_frame {frame!r} (hung on the last driven joint "
              f"{wrist.name!r} of the chain with the most driven joints, gripper parts left "
              f"out; the tool's shaft {how})")
    return DefaultMount(frame, tuple(float(x) for x in R.reshape(-1)), wrist.name, reason,
                        candidates)


def _away_from_the_arm(tree: _Tree, chain: list[_Joint], wrist: _Joint,
                       axis: np.ndarray) -> np.ndarray:
    """The wrist axis's sign that points away from the first joint before it off the
    plane normal to the axis (all joints at 0); ``+axis`` when every one lies on it."""
    T = pin.SE3.Identity()  # the wrist link in the frame of the link before the joint
    k = chain.index(wrist)
    for j in reversed(chain[:k + 1]):
        T = _origin(j) * T
        behind = T.actInv(np.zeros(3))  # j's parent link origin, in the wrist link's frame
        along = float(behind @ axis)
        if abs(along) > TINY_M:
            return -math.copysign(1.0, along) * axis
    del tree
    return axis


__all__ = ["DefaultMount", "GRIPPER_WORDS", "default_mount", "is_gripper_part"]
