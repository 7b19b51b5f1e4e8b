"""The parts of a URDF file every reader shares: the XML read and checked as one tree
of links and joints, joint limits, and pinocchio's model built without urdfdom's own
messages on the terminal.

The rules a valid file is read by are in :mod:`app.model.urdf` (an arm) and
:mod:`app.model.urdf_tool` (a tool).
"""

from __future__ import annotations

import contextlib
import math
import os
import tempfile
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from xml.etree import ElementTree

import pinocchio as pin

from app.errors import ModelError

CONTINUOUS_BOUND_RAD = math.pi
"""A continuous joint's position range for the controller: ``[-pi, pi]`` [rad]."""
MOVING = ("revolute", "continuous", "prismatic")
"""URDF joint types the controller drives (one coordinate each)."""
REFUSED = ("floating", "planar")
"""URDF joint types an arm's chain must not hold (several coordinates)."""
AXIS_TOL_M = 1e-6
"""A tool's next joint (or tip) counts as on its frame's z axis within this [m]."""
MAX_URDF_BYTES = 20_000_000
"""Largest URDF file read [bytes]."""


def _first_line(text: str) -> str:
    return " ".join(str(text).split())


@contextlib.contextmanager
def _quiet_stderr() -> Iterator[list[str]]:
    """Capture what C++ code (urdfdom) prints on file descriptor 2; the lines are
    appended to the yielded list once the block ends."""
    lines: list[str] = []
    try:
        saved = os.dup(2)
    except OSError:  # pragma: no cover - no stderr to redirect
        yield lines
        return
    with tempfile.TemporaryFile(mode="w+b") as sink:
        os.dup2(sink.fileno(), 2)
        try:
            yield lines
        finally:
            os.dup2(saved, 2)
            os.close(saved)
            sink.seek(0)
            lines.extend(sink.read().decode("utf-8", "replace").splitlines())


def build_model(xml: str) -> pin.Model:
    """A pinocchio model of the URDF text ``xml``, urdfdom's own messages kept off the
    terminal (its first error line goes into the :class:`ModelError`)."""
    with _quiet_stderr() as printed:
        try:
            model = pin.buildModelFromXML(xml)
        except (ValueError, RuntimeError) as exc:
            model = None
            error = exc
    if model is None:
        said = next((ln.strip() for ln in printed if ln.strip().startswith("Error")), "")
        raise ModelError(_first_line(f"pinocchio cannot build it: {said or error}"))
    return model


# ------------------------------------------------------------------ the file


def read_urdf(path: Path) -> ElementTree.Element:
    """The ``<robot>`` element of the URDF file at ``path``.

    Raises:
        ModelError: no such file, not XML, or not a ``<robot>`` document.
    """
    if not path.is_file():
        raise ModelError("no such file")
    if path.stat().st_size > MAX_URDF_BYTES:
        raise ModelError(f"the file is larger than {MAX_URDF_BYTES // 1_000_000} MB")
    try:
        root = ElementTree.fromstring(path.read_bytes())
    except ElementTree.ParseError as exc:
        raise ModelError(_first_line(f"the URDF does not parse: {exc}")) from None
    except OSError as exc:
        raise ModelError(_first_line(f"cannot read the URDF: {exc.strerror or exc}")) from None
    if root.tag != "robot":
        raise ModelError(f"the URDF's root element is <{root.tag}>, not <robot>")
    return root


@dataclass(frozen=True)
class _Joint:
    name: str
    type: str
    parent: str
    child: str
    element: ElementTree.Element


class _Tree:
    """The links and joints of a ``<robot>``, checked to form one tree."""

    def __init__(self, root: ElementTree.Element) -> None:
        self.links = [link.get("name", "") for link in root.findall("link")]
        if not self.links:
            raise ModelError("the URDF has no <link>")
        if any(not n for n in self.links):
            raise ModelError("a <link> has no name")
        names = set(self.links)
        self.joints: list[_Joint] = []
        for el in root.findall("joint"):
            name = el.get("name", "")
            parent, child = el.find("parent"), el.find("child")
            p = parent.get("link", "") if parent is not None else ""
            c = child.get("link", "") if child is not None else ""
            for role, link in (("parent", p), ("child", c)):
                if link not in names:
                    raise ModelError(f"joint {name!r}: its {role} link {link!r} is no "
                                     f"<link> of the file")
            self.joints.append(_Joint(name, el.get("type", ""), p, c, el))
        self.parent_joint = {j.child: j for j in self.joints}
        roots = [n for n in self.links if n not in self.parent_joint]
        if len(roots) != 1:
            raise ModelError(f"the URDF must have one root link, it has {len(roots)}"
                             + (f" ({', '.join(roots[:4])})" if roots else " (a loop)"))
        self.root = roots[0]
        self.children: dict[str, list[_Joint]] = {}
        for j in self.joints:
            self.children.setdefault(j.parent, []).append(j)

    def chain(self, link: str) -> list[_Joint]:
        """Joints from the root to ``link``, root first."""
        out: list[_Joint] = []
        seen = set()
        while link in self.parent_joint:
            if link in seen:
                raise ModelError(f"the joints form a loop through link {link!r}")
            seen.add(link)
            j = self.parent_joint[link]
            out.append(j)
            link = j.parent
        return out[::-1]

    def last_link(self, skip_grippers: bool = True) -> str:
        """The link at the end of the chain with the most moving joints (the first in
        file order on a tie): the end of the arm (:mod:`app.model.mount`).

        With ``skip_grippers``, gripper parts (:func:`is_gripper_part`: a joint whose
        name, or a fixed joint whose child link's name, says finger, gripper, jaw or
        thumb) and everything below them are left out, so a chain ends at the link its
        gripper hangs on (the flange): a hand's finger is no mount.  Without any link
        left, the rule is applied to the whole tree.
        """
        best, best_n = self.root, -1
        stack = [(self.root, 0)]
        while stack:
            link, n = stack.pop()
            kids = [j for j in self.children.get(link, [])
                    if not (skip_grippers and is_gripper_part(j))]
            if not kids and n > best_n:
                best, best_n = link, n
            for j in reversed(kids):
                stack.append((j.child, n + (j.type in MOVING)))
        if skip_grippers and best == self.root and self.children.get(self.root):
            return self.last_link(skip_grippers=False)
        return best


GRIPPER_WORDS = ("finger", "gripper", "jaw", "thumb")
"""Words that mark a link (or its joint) as part of a gripper, case ignored."""


def is_gripper_part(j: _Joint) -> bool:
    """Whether joint ``j`` leads into a gripper: a moving joint named so (by its own
    name: a wrist joint may carry a link called ``gripper``, as the SO-100's does), a
    fixed one whose name or child link is named so."""
    names = (j.name.lower(),) if j.type in MOVING else (j.name.lower(), j.child.lower())
    return any(word in name for word in GRIPPER_WORDS for name in names)


def _limit(j: _Joint) -> tuple[float, float, float]:
    """``(lower, upper, velocity)`` of a moving joint, checked: a range and a speed."""
    el = j.element.find("limit")
    if j.type == "continuous":
        lower, upper = -CONTINUOUS_BOUND_RAD, CONTINUOUS_BOUND_RAD
    elif el is None:
        raise ModelError(f"joint {j.name!r} ({j.type}) has no <limit>: its position range "
                         f"and velocity limit come from the URDF")
    else:
        lower, upper = _attr_float(el, "lower", j, 0.0), _attr_float(el, "upper", j, 0.0)
        if not lower < upper:
            raise ModelError(f"joint {j.name!r}: <limit> lower {lower:g} must be below "
                             f"upper {upper:g}")
    velocity = _attr_float(el, "velocity", j, 0.0) if el is not None else 0.0
    if not velocity > 0.0:
        raise ModelError(f"joint {j.name!r}: <limit velocity> must be > 0 (the controller's "
                         f"speed bound comes from the URDF), got {velocity:g}")
    return lower, upper, velocity


def _attr_float(el: ElementTree.Element, key: str, j: _Joint, default: float) -> float:
    text = el.get(key)
    if text is None:
        return default
    try:
        value = float(text)
    except ValueError:
        raise ModelError(f"joint {j.name!r}: <limit {key}> is no number, got "
                         f"{text!r}") from None
    if not math.isfinite(value):
        raise ModelError(f"joint {j.name!r}: <limit {key}> must be finite, got {text!r}")
    return value


def _bound_continuous(j: _Joint) -> None:
    """Make a continuous joint revolute within ``[-pi, pi]`` (its velocity kept)."""
    el = j.element
    el.set("type", "revolute")
    limit = el.find("limit")
    if limit is None:
        limit = ElementTree.SubElement(el, "limit", {"effort": "0", "velocity": "0"})
    limit.set("lower", repr(-CONTINUOUS_BOUND_RAD))
    limit.set("upper", repr(CONTINUOUS_BOUND_RAD))

