"""A scenario's own URDF files: an arm (``arms.<name>.urdf``) or a tool (``tool_urdf``).

Everything a URDF can get wrong is found here, before pinocchio sees the file, and
reported as a one-line :class:`~app.errors.ModelError` naming the joint or link
(the scenario loader prefixes the file and the field):

- the file does not parse (XML), has no single root link, names a parent or child
  link that does not exist;
- the mount frame is no link of the file, or its chain from the root has a floating,
  planar or mimic joint, or a moving joint without a position range or a velocity
  limit above 0;
- a tool's moving joints are not its named pitch, yaw and grasp, or its shaft, wrist
  and jaw do not lie along their frames' z axes (the collision capsules and the RCM
  assume so).

Rules applied to a valid file:

- *Driven joints* are the moving joints (revolute, continuous, prismatic) on the
  chain from the root link to the mount frame; every other moving joint (a gripper's
  fingers, a second branch) is locked at 0 and dropped from the model, its links
  still drawn.  Mimic joints off the chain are dropped the same way.
- A *continuous* joint is bounded to ``[-pi, pi]`` (:data:`CONTINUOUS_BOUND_RAD`) for
  the controller (its joint-limit rows need a range); its velocity limit is the URDF's.
- *Meshes* (``<visual><geometry><mesh filename>``): ``package://pkg/rest`` is looked
  up in each package folder (``dir/pkg/rest``, then ``dir/rest``), then in the URDF's
  own folder (the same two forms, and the folder above it when that is ``pkg``); a
  relative name is relative to the URDF's folder.  A visual whose mesh cannot be
  found is drawn as the link's collision shape when that can be found, otherwise it
  is not drawn; :func:`resolve_visuals` names the missing meshes so the caller warns
  once.

Nothing here downloads anything or reads outside the given files and folders.
"""

from __future__ import annotations

import contextlib
import math
import os
import tempfile
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from xml.etree import ElementTree

import numpy as np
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
        file order on a tie): the default mount frame.

        With ``skip_grippers``, gripper parts (:func:`is_gripper_part`: a link whose
        name or whose joint's name says finger, gripper, jaw or thumb) and everything
        below them are left out, so a chain ends at the link its gripper hangs on (the
        flange): a hand's finger is no mount.  Without any link left, the rule is
        applied to the whole tree.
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
    """Whether joint ``j`` or its child link is named like a gripper's part."""
    names = (j.name.lower(), j.child.lower())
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


@dataclass(frozen=True)
class UrdfArm:
    """A scenario's arm URDF after the checks.

    Attributes:
        xml: the URDF text pinocchio builds (continuous joints bounded, mimic elements
            of dropped joints removed).
        mount_frame: the link the tool is mounted on.
        driven: names of the joints on the chain to it (root first).
        dropped: moving joints off that chain (locked at 0, removed from the model), by
            their names in ``xml`` (a joint named like a link is renamed there,
            :func:`_rename_joints_named_like_links`).
        continuous: driven joints that were continuous (now ``[-pi, pi]``), by their
            names in ``xml``.
        middle_rad: the middle of each driven joint's range (the default ready posture).
        lower_rad, upper_rad: the driven joints' ranges.
    """

    xml: str
    mount_frame: str
    driven: tuple[str, ...]
    dropped: tuple[str, ...]
    continuous: tuple[str, ...]
    middle_rad: tuple[float, ...]
    lower_rad: tuple[float, ...]
    upper_rad: tuple[float, ...]


def _rename_joints_named_like_links(tree: _Tree) -> dict[str, str]:
    """Give every joint that shares its name with a link (z1's ``gripperStator``) a name
    of its own in the XML (``<name>_joint``, then ``<name>_joint2`` ...): pinocchio's
    ``appendModel`` looks frames up by name alone and refuses a name held by both a
    link's and a joint's frame.  Links keep their names (``mount_frame``, meshes).

    Returns:
        The new name of each renamed joint.
    """
    taken = set(tree.links) | {j.name for j in tree.joints}
    links = set(tree.links)
    renamed: dict[str, str] = {}
    for j in tree.joints:
        if j.name not in links:
            continue
        new, k = f"{j.name}_joint", 2
        while new in taken:
            new, k = f"{j.name}_joint{k}", k + 1
        taken.add(new)
        j.element.set("name", new)
        renamed[j.name] = new
    return renamed


def read_arm(path: Path, mount_frame: str | None) -> UrdfArm:
    """Read and check an arm URDF (module docstring) up to ``mount_frame`` (default: the
    last link of its longest chain).

    Raises:
        ModelError: one line naming the fault.
    """
    root = read_urdf(path)
    tree = _Tree(root)
    mount = mount_frame if mount_frame is not None else tree.last_link()
    if mount not in tree.links:
        close = ", ".join(tree.links[-6:])
        raise ModelError(f"mount_frame {mount!r} is no link of the URDF (its last links: "
                         f"{close})")
    chain = tree.chain(mount)
    on_chain = {j.name for j in chain}
    for j in chain:
        if j.type in REFUSED:
            raise ModelError(f"joint {j.name!r} on the chain to {mount!r} is {j.type}: "
                             f"only revolute, continuous, prismatic and fixed joints are "
                             f"supported")
        if j.type not in (*MOVING, "fixed"):
            raise ModelError(f"joint {j.name!r} has an unknown type {j.type!r}")
        if j.type in MOVING and j.element.find("mimic") is not None:
            raise ModelError(f"joint {j.name!r} on the chain to {mount!r} is a mimic joint: "
                             f"mimic joints are not supported (each driven joint moves "
                             f"on its own)")
    moving = [j for j in chain if j.type in MOVING]
    limits = [_limit(j) for j in moving]
    dropped = []
    for j in tree.joints:
        if j.name in on_chain:
            continue
        if j.type in REFUSED:
            raise ModelError(f"joint {j.name!r} is {j.type}: only revolute, continuous, "
                             f"prismatic and fixed joints are supported")
        mimic = j.element.find("mimic")
        if mimic is not None:
            j.element.remove(mimic)
        if j.type in MOVING:
            dropped.append(j.name)
    continuous = tuple(j.name for j in tree.joints if j.type == "continuous")
    for j in tree.joints:
        if j.type == "continuous":
            _bound_continuous(j)
    renamed = _rename_joints_named_like_links(tree)
    xml = ElementTree.tostring(root, encoding="unicode")
    return UrdfArm(xml=xml, mount_frame=mount, driven=tuple(j.name for j in moving),
                   dropped=tuple(renamed.get(n, n) for n in dropped),
                   continuous=tuple(renamed.get(n, n) for n in continuous if n in on_chain),
                   middle_rad=tuple(0.5 * (lo + hi) for lo, hi, _ in limits),
                   lower_rad=tuple(lo for lo, _, _ in limits),
                   upper_rad=tuple(hi for _, hi, _ in limits))


# ------------------------------------------------------------------ meshes


def resolve_mesh(filename: str, urdf_dir: Path, package_dirs: Sequence[Path]) -> Path | None:
    """Where a URDF's mesh reference is on disk (rules: module docstring), or ``None``."""
    if filename.startswith("package://"):
        rest = filename[len("package://"):]
        package, _, inner = rest.partition("/")
        candidates = []
        for d in (*package_dirs, urdf_dir):
            candidates += [d / package / inner, d / inner]
        if urdf_dir.parent.name == package:
            candidates.append(urdf_dir.parent / inner)
    elif filename.startswith("file://"):
        candidates = [Path(filename[len("file://"):])]
    else:
        p = Path(filename)
        candidates = [p if p.is_absolute() else urdf_dir / p]
    return next((c.resolve() for c in candidates if c.is_file()), None)


def resolve_visuals(xml: str, urdf_dir: Path, package_dirs: Sequence[Path]
                    ) -> tuple[str, tuple[str, ...]]:
    """The URDF text with every mesh reference made an absolute path.

    A visual whose mesh is not found takes the link's collision geometry (found, or a
    primitive) or is removed.

    Returns:
        The text, and the mesh references that were not found (in file order, once each).
    """
    root = ElementTree.fromstring(xml)
    missing: list[str] = []

    def fix(geometry_owner: ElementTree.Element) -> bool:
        ok = True
        for mesh in geometry_owner.iter("mesh"):
            name = mesh.get("filename", "")
            found = resolve_mesh(name, urdf_dir, package_dirs)
            if found is None:
                ok = False
            else:
                mesh.set("filename", str(found))
        return ok

    for link in root.findall("link"):
        collisions = link.findall("collision")
        for visual in link.findall("visual"):
            names = [m.get("filename", "") for m in visual.iter("mesh")]
            if fix(visual):
                continue
            missing += [n for n in names if resolve_mesh(n, urdf_dir, package_dirs) is None]
            link.remove(visual)
            for col in collisions:
                if fix(col):
                    replacement = ElementTree.SubElement(link, "visual")
                    for part in col:
                        if part.tag in ("origin", "geometry"):
                            replacement.append(part)
                    break
    for col in root.iter("collision"):
        fix(col)
    return ElementTree.tostring(root, encoding="unicode"), tuple(dict.fromkeys(missing))


def visual_links(xml: str) -> set[str]:
    """Names of the links that carry a ``<visual>``."""
    root = ElementTree.fromstring(xml)
    return {link.get("name", "") for link in root.findall("link")
            if link.find("visual") is not None}


# ------------------------------------------------------------------ tools


@dataclass(frozen=True)
class UrdfTool:
    """A scenario's tool URDF in the app's tool layout.

    Attributes:
        xml: a URDF with the app's tool names (``tool_base`` .. ``tool_tip``, joints
            ``tool_pitch``, ``tool_yaw``, ``tool_grasp``), the file's placements, axes
            and limits; a missing wrist or grasp is a locked joint (zero range and speed).
        shaft_length_m, wrist_length_m, jaw_length_m: base to pitch axis, pitch to yaw
            axis, yaw axis to tip, along the frames' z axes [m].
        wrist: the tool has pitch and yaw joints.
    """

    xml: str
    shaft_length_m: float
    wrist_length_m: float
    jaw_length_m: float
    wrist: bool


_LOCKED_WRIST_M = 0.002
"""A straight tool's locked wrist and jaw lengths (as the laparoscope's) [m]."""


def read_tool(path: Path, pitch: str | None, yaw: str | None, grasp: str | None,
              tip: str | None) -> UrdfTool:
    """Read a tool URDF whose root link mounts on the flange (shaft along its z axis).

    ``pitch``, ``yaw``, ``grasp`` name its joints (default: ``tool_pitch``, ``tool_yaw``,
    ``tool_grasp`` when the file has them); ``tip`` its tip link (default ``tool_tip``
    when present, else the last link).  A tool without pitch and yaw is straight (RCM
    and position only); one without grasp has none.

    Raises:
        ModelError: one line naming the fault.
    """
    root = read_urdf(path)
    tree = _Tree(root)
    joints = {j.name: j for j in tree.joints}
    moving = [j.name for j in tree.joints if j.type in MOVING]

    def named(given: str | None, default: str, role: str) -> str | None:
        if given is None:
            return default if default in joints and joints[default].type in MOVING else None
        if given not in joints:
            raise ModelError(f"tool_{role}_joint {given!r} is no joint of the tool URDF "
                             f"(its moving joints: {', '.join(moving) or 'none'})")
        if joints[given].type not in ("revolute", "continuous"):
            raise ModelError(f"tool_{role}_joint {given!r} must be revolute, it is "
                             f"{joints[given].type}")
        return given

    p, y, g = (named(pitch, "tool_pitch", "pitch"), named(yaw, "tool_yaw", "yaw"),
               named(grasp, "tool_grasp", "grasp"))
    if (p is None) != (y is None):
        raise ModelError("a tool's wrist needs both tool_pitch_joint and tool_yaw_joint "
                         "(or neither: a straight tool)")
    extra = [n for n in moving if n not in (p, y, g)]
    if extra:
        raise ModelError(f"tool joint {extra[0]!r} is not its pitch, yaw or grasp joint: "
                         f"name it (tool_pitch_joint, tool_yaw_joint, tool_grasp_joint) or "
                         f"make it fixed")
    for j in tree.joints:
        if j.element.find("mimic") is not None:
            raise ModelError(f"tool joint {j.name!r} is a mimic joint: not supported")
        if j.type in REFUSED:
            raise ModelError(f"tool joint {j.name!r} is {j.type}: not supported")
        if j.type == "continuous":
            _bound_continuous(j)
        if j.name in (p, y):
            _limit(j)
    tip_link = tip if tip is not None else ("tool_tip" if "tool_tip" in tree.links
                                            else tree.last_link(skip_grippers=False))
    if tip_link not in tree.links:
        raise ModelError(f"tool_tip_frame {tip_link!r} is no link of the tool URDF")
    model = build_model(ElementTree.tostring(root, encoding="unicode"))
    jid = {n: model.getJointId(n) for n in (p, y, g) if n is not None}
    tip_frame = model.frames[model.getFrameId(tip_link, pin.FrameType.BODY)]  # a link

    def on_z(M: pin.SE3, what: str, positive: bool = True) -> float:
        x, yy, z = (float(v) for v in M.translation)
        if math.hypot(x, yy) > AXIS_TOL_M or (z <= 0.0 if positive else z < 0.0):
            raise ModelError(f"{what} must lie on the +z axis of the frame before it (the "
                             f"shaft, wrist and jaw capsules run along z), it is at "
                             f"({x:.4g}, {yy:.4g}, {z:.4g}) m")
        return z

    def axis(name: str) -> str:
        el = joints[name].element.find("axis")
        a = np.array([float(v) for v in (el.get("xyz", "1 0 0") if el is not None
                                         else "1 0 0").split()], float)
        if a.shape != (3,) or not np.linalg.norm(a) > 0:
            raise ModelError(f"tool joint {name!r}: <axis xyz> must be a nonzero 3-vector")
        return " ".join(repr(float(v)) for v in a / np.linalg.norm(a))

    def lim(name: str | None) -> tuple[float, float, float]:
        if name is None:
            return 0.0, 0.0, 0.0
        j = model.joints[jid[name]]
        return (float(model.lowerPositionLimit[j.idx_q]), float(model.upperPositionLimit[j.idx_q]),
                float(model.velocityLimit[j.idx_v]))

    if p is not None and y is not None:
        if model.parents[jid[p]] != 0:
            raise ModelError(f"tool_pitch_joint {p!r} must be the first moving joint after "
                             f"the tool's root link")
        if model.parents[jid[y]] != jid[p]:
            raise ModelError(f"tool_yaw_joint {y!r} must follow tool_pitch_joint {p!r}")
        if tip_frame.parentJoint != jid[y]:
            raise ModelError(f"tool_tip_frame {tip_link!r} must be on the yaw joint's link "
                             f"(the grasp must not move the tracked tip)")
        M_pitch, M_yaw = model.jointPlacements[jid[p]], model.jointPlacements[jid[y]]
        shaft = on_z(M_pitch, f"the pitch joint {p!r}")
        wrist = on_z(M_yaw, f"the yaw joint {y!r}", positive=False)
        jaw = on_z(tip_frame.placement, f"the tip {tip_link!r}")
        pitch_axis, yaw_axis = axis(p), axis(y)
        M_tip = tip_frame.placement
    else:
        if tip_frame.parentJoint != 0:
            raise ModelError(f"tool_tip_frame {tip_link!r} of a tool without a wrist must not "
                             f"move (it hangs on joint "
                             f"{model.names[tip_frame.parentJoint]!r})")
        length = on_z(tip_frame.placement, f"the tip {tip_link!r}")
        if length <= 3 * _LOCKED_WRIST_M:
            raise ModelError(f"the tip {tip_link!r} is {length * 1e3:.1f} mm from the tool's "
                             f"root: too short for a shaft")
        shaft, wrist, jaw = length - 2 * _LOCKED_WRIST_M, _LOCKED_WRIST_M, _LOCKED_WRIST_M
        M_pitch = pin.SE3(np.eye(3), np.array([0.0, 0.0, shaft]))
        M_yaw = pin.SE3(np.eye(3), np.array([0.0, 0.0, wrist]))
        M_tip = pin.SE3(tip_frame.placement.rotation, np.array([0.0, 0.0, jaw]))
        pitch_axis, yaw_axis = "1 0 0", "0 1 0"
    if g is not None:
        if model.parents[jid[g]] != (jid[y] if y is not None else 0):
            raise ModelError(f"tool_grasp_joint {g!r} must follow the yaw joint (or, without "
                             f"a wrist, the tool's root link)")
        M_grasp = model.jointPlacements[jid[g]]
        if y is None:
            M_grasp = pin.SE3(np.eye(3), np.array([0.0, 0.0, -wrist - shaft])) * M_grasp
        grasp_axis = axis(g)
    else:
        M_grasp, grasp_axis = pin.SE3.Identity(), "0 1 0"
    xml = _TOOL_TEMPLATE.format(
        name=root.get("name", "tool"),
        pitch=_origin(M_pitch), pitch_axis=pitch_axis, pitch_limit=_limit_xml(lim(p)),
        yaw=_origin(M_yaw), yaw_axis=yaw_axis, yaw_limit=_limit_xml(lim(y)),
        grasp=_origin(M_grasp), grasp_axis=grasp_axis, grasp_limit=_limit_xml(lim(g)),
        tip=_origin(M_tip))
    return UrdfTool(xml, shaft, wrist, jaw, p is not None)


def _origin(M: pin.SE3) -> str:
    xyz = " ".join(repr(float(v)) for v in M.translation)
    rpy = " ".join(repr(float(v)) for v in pin.rpy.matrixToRpy(M.rotation))
    return f'<origin xyz="{xyz}" rpy="{rpy}"/>'


def _limit_xml(limit: tuple[float, float, float]) -> str:
    lo, hi, v = limit
    return f'<limit lower="{lo!r}" upper="{hi!r}" velocity="{v!r}" effort="1.0"/>'


_TOOL_TEMPLATE = """<?xml version="1.0"?>
<robot name="{name}">
  <link name="tool_base"/>
  <link name="tool_shaft"/>
  <joint name="tool_shaft_joint" type="fixed">
    <parent link="tool_base"/><child link="tool_shaft"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
  </joint>
  <link name="tool_wrist"/>
  <joint name="tool_pitch" type="revolute">
    <parent link="tool_shaft"/><child link="tool_wrist"/>
    {pitch}<axis xyz="{pitch_axis}"/>{pitch_limit}
  </joint>
  <link name="tool_jaw"/>
  <joint name="tool_yaw" type="revolute">
    <parent link="tool_wrist"/><child link="tool_jaw"/>
    {yaw}<axis xyz="{yaw_axis}"/>{yaw_limit}
  </joint>
  <link name="tool_jaw_a"/>
  <joint name="tool_grasp" type="revolute">
    <parent link="tool_jaw"/><child link="tool_jaw_a"/>
    {grasp}<axis xyz="{grasp_axis}"/>{grasp_limit}
  </joint>
  <link name="tool_tip"/>
  <joint name="tool_tip_joint" type="fixed">
    <parent link="tool_jaw"/><child link="tool_tip"/>
    {tip}
  </joint>
</robot>
"""
