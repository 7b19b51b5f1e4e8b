"""The pinocchio model of an arm with its tool appended at the flange (base at the
origin), built once per arm and tool kind."""

from __future__ import annotations

import pinocchio as pin

from app.errors import ModelError
from app.model import urdf as urdf_files
from app.model.kinds import TOOL_JOINTS, TOOLS, RobotKind, ToolKind, robot_urdf
from app.resources import assets_dir

_BASE_MODEL_CACHE: dict[tuple[RobotKind, ToolKind], pin.Model] = {}


def arm_alone(kind: RobotKind) -> pin.Model:
    """The arm's model without its tool and its dropped joints (base at the origin)."""
    arm = (urdf_files.build_model(kind.xml) if kind.xml
           else pin.buildModelFromUrdf(str(robot_urdf(kind))))
    if kind.drop_joints:
        drop = [arm.getJointId(n) for n in kind.drop_joints]
        arm = pin.buildReducedModel(arm, drop, pin.neutral(arm))
    return arm


def _tool_model(tool: ToolKind) -> pin.Model:
    if tool.xml:
        return urdf_files.build_model(tool.xml)
    tool_urdf = assets_dir() / tool.urdf
    if not tool_urdf.is_file():
        raise ModelError(f"tool URDF not found: {tool_urdf}")
    return pin.buildModelFromUrdf(str(tool_urdf))


def _arm_tool_model(kind: RobotKind, tool: ToolKind | None = None) -> pin.Model:
    """The arm without its hand, the tool appended at the flange (base at origin)."""
    tool = tool or TOOLS["instrument"]
    key = (kind, tool)
    if key in _BASE_MODEL_CACHE:
        return _BASE_MODEL_CACHE[key]
    arm = arm_alone(kind)
    if len(kind.ready_rad) != arm.nq:
        raise ModelError(f"{kind.name}: ready posture has {len(kind.ready_rad)} joints, "
                         f"the model {arm.nq}")
    flange = body_frame(arm, kind.flange_frame, kind.name)
    tool_model = _tool_model(tool)
    clash = ({f.name for f in arm.frames} & {f.name for f in tool_model.frames}) - {"universe"}
    if clash:
        raise ModelError(f"the arm URDF's link or joint {sorted(clash)[0]!r} has the name of a "
                         f"frame of the tool ({', '.join(f.name for f in tool_model.frames[1:])}"
                         f"): rename it")
    try:
        model = pin.appendModel(arm, tool_model, flange, kind.mount)
    except (ValueError, RuntimeError) as exc:  # pragma: no cover - checked above
        raise ModelError(" ".join(f"cannot mount the tool on {kind.flange_frame!r}: "
                                  f"{exc}".split())) from None
    if model.nq != arm.nq + TOOL_JOINTS or model.nv != model.nq:
        raise ModelError(f"{kind.name}: expected {arm.nq + TOOL_JOINTS} revolute joints in "
                         f"the arm+tool model, got nq={model.nq}, nv={model.nv}")
    _BASE_MODEL_CACHE[key] = model
    return model


def body_frame(model: pin.Model, name: str, owner: str = "the model") -> int:
    """The id of the BODY frame (a URDF link) called ``name``: a link may share its name
    with a joint (a JOINT or FIXED_JOINT frame), which a lookup by name alone cannot
    tell apart.

    Raises:
        ModelError: the model has no such link.
    """
    if not model.existFrame(name, pin.FrameType.BODY):
        raise ModelError(f"{owner}: no link {name!r} in the model")
    return int(model.getFrameId(name, pin.FrameType.BODY))



__all__ = ["arm_alone", "body_frame"]
