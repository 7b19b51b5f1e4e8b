"""Pinocchio model of one surgical manipulator: Franka Panda (no hand) + 3-DOF tool.

Joint order in ``q`` (10 entries, radians): the seven Panda joints, then the tool
``pitch``, ``yaw`` and ``grasp``.  The controller drives the first nine
(:data:`N_CONTROLLED`); grasp is set by the user and never moves the tool-tip frame.

Frames are expressed in the world: the arm base placement ``T_world_base`` is
folded into the model's first joint placement, so ``data.oMf`` is ``T_world_frame``.
"""

from __future__ import annotations

from dataclasses import dataclass
from importlib import metadata
from pathlib import Path

import numpy as np
import pinocchio as pin

from app.errors import ModelError
from app.resources import assets_dir

TOOL_URDF_NAME = "surgical_tool.urdf"
"""The tool's URDF, a package data file (:func:`app.resources.assets_dir`)."""

N_ARM = 7
"""Panda joints."""
N_CONTROLLED = 9
"""Joints the HQP drives: 7 arm joints + tool pitch + tool yaw."""
GRASP_INDEX = 9
"""Index of the grasp (jaw half-opening) in ``q``."""

# Franka's "ready" posture, a sensible nominal start for the initial IK [rad].
PANDA_READY_RAD = np.array([0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785])


@dataclass(frozen=True)
class ToolGeometry:
    """Collision capsules of the tool, matching ``assets/surgical_tool.urdf`` [m]."""

    shaft_length_m: float = 0.28
    shaft_radius_m: float = 0.0025
    wrist_length_m: float = 0.0115
    jaw_length_m: float = 0.015
    jaw_radius_m: float = 0.0025


@dataclass
class ArmModel:
    """A pinocchio model of one arm+tool with its frame ids and limits.

    Attributes:
        name: arm name (``left`` / ``right``), used for scene paths and metrics.
        model: pinocchio model, base placement included (world frame).
        T_world_base: placement of the Panda base in the world.
        tip_frame: frame id of the jaw tip (tracked pose).
        shaft_frame: frame id of the tool base (shaft starts here, axis = local z).
        wrist_frame: frame id of the pitch-joint link (shaft end).
        jaw_frame: frame id of the jaw link (yaw axis origin, jaw along local z).
        q_lower, q_upper: joint position limits [rad], length ``model.nq``.
        v_max: joint velocity limits [rad/s], length ``model.nv``.
        geometry: tool capsule dimensions.
    """

    name: str
    model: pin.Model
    T_world_base: pin.SE3
    tip_frame: int
    shaft_frame: int
    wrist_frame: int
    jaw_frame: int
    link_frames: list[int]
    q_lower: np.ndarray
    q_upper: np.ndarray
    v_max: np.ndarray
    geometry: ToolGeometry

    @property
    def nq(self) -> int:
        return int(self.model.nq)

    def neutral(self) -> np.ndarray:
        """Nominal configuration: Panda ready posture, tool straight, jaws closed [rad]."""
        q = np.zeros(self.nq)
        q[:N_ARM] = PANDA_READY_RAD
        return q


def panda_description_dir() -> Path:
    """Folder of the Panda description installed by the ``example-robot-data`` wheel."""
    try:
        dist = metadata.distribution("example-robot-data")
    except metadata.PackageNotFoundError as exc:  # pragma: no cover - install problem
        raise ModelError(
            "example-robot-data is not installed (pip install example-robot-data)") from exc
    rel = "cmeel.prefix/share/example-robot-data/robots/panda_description"
    path = Path(str(dist.locate_file(rel)))
    if not (path / "urdf" / "panda.urdf").is_file():  # pragma: no cover - install problem
        raise ModelError(f"Panda URDF not found under {path}")
    return path


_BASE_MODEL_CACHE: dict[str, pin.Model] = {}


def _arm_tool_model() -> pin.Model:
    """Panda without fingers with the tool appended at the flange (base at origin)."""
    if "arm_tool" in _BASE_MODEL_CACHE:
        return _BASE_MODEL_CACHE["arm_tool"]
    panda = pin.buildModelFromUrdf(str(panda_description_dir() / "urdf" / "panda.urdf"))
    fingers = [panda.getJointId(n) for n in ("panda_finger_joint1", "panda_finger_joint2")]
    panda = pin.buildReducedModel(panda, fingers, pin.neutral(panda))
    tool_urdf = assets_dir() / TOOL_URDF_NAME
    if not tool_urdf.is_file():
        raise ModelError(f"tool URDF not found: {tool_urdf}")
    tool = pin.buildModelFromUrdf(str(tool_urdf))
    flange = panda.getFrameId("panda_link8")
    model = pin.appendModel(panda, tool, flange, pin.SE3.Identity())
    if model.nq != N_CONTROLLED + 1:
        raise ModelError(f"expected 10 joints in arm+tool model, got {model.nq}")
    _BASE_MODEL_CACHE["arm_tool"] = model
    return model


def build_arm_model(name: str, T_world_base: pin.SE3) -> ArmModel:
    """Build the arm+tool model of arm ``name`` with its base at ``T_world_base``."""
    model = _arm_tool_model().copy()
    model.name = name
    # Fold the base placement into every placement attached to the universe.
    for j in range(1, model.njoints):
        if model.parents[j] == 0:
            model.jointPlacements[j] = T_world_base * model.jointPlacements[j]
    for f in model.frames:
        if f.parentJoint == 0:
            f.placement = T_world_base * f.placement
    link_frames = [model.getFrameId(f"panda_link{i}") for i in range(8)]
    return ArmModel(
        name=name,
        model=model,
        T_world_base=T_world_base,
        tip_frame=model.getFrameId("tool_tip"),
        shaft_frame=model.getFrameId("tool_base"),
        wrist_frame=model.getFrameId("tool_wrist"),
        jaw_frame=model.getFrameId("tool_jaw"),
        link_frames=link_frames,
        q_lower=model.lowerPositionLimit.copy(),
        q_upper=model.upperPositionLimit.copy(),
        v_max=model.velocityLimit.copy(),
        geometry=ToolGeometry(),
    )
