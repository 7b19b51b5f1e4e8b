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

from dataclasses import dataclass
from pathlib import Path
from xml.etree import ElementTree

from app.errors import ModelError
from app.model.mount import DefaultMount, default_mount
from app.model.urdf_meshes import resolve_mesh, resolve_visuals, visual_links
from app.model.urdf_tool import ToolVisual, UrdfTool, read_tool
from app.model.urdf_tree import (
    AXIS_TOL_M,
    CONTINUOUS_BOUND_RAD,
    GRIPPER_WORDS,
    MAX_URDF_BYTES,
    MOVING,
    REFUSED,
    _bound_continuous,
    _limit,
    _Tree,
    build_model,
    is_gripper_part,
    read_urdf,
)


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
        default: how the mount frame was chosen, when no ``mount_frame`` was given
            (:func:`app.model.mount.default_mount`), else ``None``.
    """

    xml: str
    mount_frame: str
    driven: tuple[str, ...]
    dropped: tuple[str, ...]
    continuous: tuple[str, ...]
    middle_rad: tuple[float, ...]
    lower_rad: tuple[float, ...]
    upper_rad: tuple[float, ...]
    default: DefaultMount | None = None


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
    """Read and check an arm URDF (module docstring) up to ``mount_frame`` (default:
    :func:`app.model.mount.default_mount`).

    Raises:
        ModelError: one line naming the fault.
    """
    root = read_urdf(path)
    tree = _Tree(root)
    default = default_mount(tree) if mount_frame is None else None
    mount = mount_frame if default is None else default.frame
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
                   upper_rad=tuple(hi for _, hi, _ in limits), default=default)


__all__ = ["AXIS_TOL_M", "CONTINUOUS_BOUND_RAD", "GRIPPER_WORDS", "MAX_URDF_BYTES", "MOVING",
           "REFUSED", "ToolVisual", "UrdfArm", "UrdfTool", "build_model", "is_gripper_part",
           "read_arm", "read_tool", "read_urdf", "resolve_mesh", "resolve_visuals",
           "visual_links"]
