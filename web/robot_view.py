"""The FR5 and its gripper in the 3-D scene, as primitives from the URDF collision model.

The scene mirrors the kinematic tree: one frame per link, ``/base/robot/<link>`` (``base_link``,
``shoulder_link`` … ``wrist3_link``, ``flange``), placed from Pinocchio FK of the joint state, with
the link's collision cylinders as children at their fixed URDF placements. The gripper hangs at
the TCP, ``/base/robot/flange/g``, with two fingers moved apart along ``x_g`` (the closing axis) by
the measured opening, green while holding. Handles are created once and updated by assignment.
(viser's ``ViserUrdf`` needs ``yourdfpy`` and URDF visuals; the FR5 URDF has collision primitives
only, which this draws directly.)
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin
import viser
from numpy.typing import NDArray

from rog_cell.cell.config import FingerGeometryConfig
from rog_cell.cell.kinematics import Fr5Model
from rog_cell.cell.pose import matrix_to_quat

__all__ = ["RobotView", "ROBOT_ROOT"]

ROBOT_ROOT = "/base/robot"
LINK_COLOR = (200, 205, 215)
GRIPPER_COLOR = (70, 75, 85)
FINGER_OPEN_COLOR = (230, 150, 40)
FINGER_HOLDING_COLOR = (60, 190, 90)
GRIPPER_BODY_LENGTH_M = 0.11
"""Gripper housing along the flange z axis, m (the RG52-050 body, approximately)."""


@dataclass(frozen=True)
class _LinkFrame:
    name: str
    joint_id: int
    handle: viser.FrameHandle


def _wxyz(R: NDArray[np.float64]) -> NDArray[np.float64]:
    return np.asarray(matrix_to_quat(R), dtype=np.float64)


class RobotView:
    """Draws the arm once and moves it from joint states.

    Args:
        server: the scene's viser server.
        model: the FR5 model (``pin_model``, ``urdf_path``, ``T_co_g``).
        fingers: finger geometry around the TCP (closing axis ``x_g``), m.
    """

    def __init__(self, server: viser.ViserServer, model: Fr5Model, fingers: FingerGeometryConfig) -> None:
        self._model = model
        self._data = model.pin_model.createData()
        self._fingers = fingers
        scene = server.scene
        pm = model.pin_model
        link_of_joint: dict[int, str] = {}
        for frame in pm.frames:
            if frame.type == pin.FrameType.BODY and frame.parentJoint not in link_of_joint:
                link_of_joint[frame.parentJoint] = frame.name
        self._links: list[_LinkFrame] = []
        for joint_id in range(pm.njoints):
            name = link_of_joint.get(joint_id, "base_link" if joint_id == 0 else pm.names[joint_id])
            handle = scene.add_frame(f"{ROBOT_ROOT}/{name}", show_axes=False)
            self._links.append(_LinkFrame(name, joint_id, handle))
        geoms = pin.buildGeomFromUrdf(pm, str(model.urdf_path), pin.GeometryType.COLLISION)
        by_joint = {lf.joint_id: lf.name for lf in self._links}
        for g in geoms.geometryObjects:
            shape = g.geometry
            if not hasattr(shape, "halfLength"):
                continue  # the FR5 URDF holds cylinders only
            placement = g.placement
            scene.add_cylinder(
                f"{ROBOT_ROOT}/{by_joint[g.parentJoint]}/{g.name}",
                radius=float(shape.radius),
                height=2.0 * float(shape.halfLength),
                color=LINK_COLOR,
                position=np.asarray(placement.translation, dtype=np.float64),
                wxyz=_wxyz(np.asarray(placement.rotation, dtype=np.float64)),
            )
        self.flange = scene.add_frame(f"{ROBOT_ROOT}/flange", show_axes=False)
        scene.add_box(
            f"{ROBOT_ROOT}/flange/gripper_body",
            color=GRIPPER_COLOR,
            dimensions=(0.05, 0.09, GRIPPER_BODY_LENGTH_M),
            position=(0.0, 0.0, GRIPPER_BODY_LENGTH_M / 2.0),
        )
        T_co_g = model.T_co_g
        self.tcp = scene.add_frame(
            f"{ROBOT_ROOT}/flange/g",
            axes_length=0.04,
            axes_radius=0.002,
            position=T_co_g[:3, 3],
            wxyz=_wxyz(T_co_g[:3, :3]),
        )
        finger_len = float(T_co_g[2, 3]) - GRIPPER_BODY_LENGTH_M + fingers.pad_height_m / 2.0
        self._finger_z = fingers.pad_height_m / 2.0 - finger_len / 2.0
        self.fingers = tuple(
            scene.add_box(
                f"{ROBOT_ROOT}/flange/g/finger_{side}",
                color=FINGER_OPEN_COLOR,
                dimensions=(fingers.thickness_m, fingers.width_m, finger_len),
                position=(0.0, 0.0, self._finger_z),
            )
            for side in ("a", "b")
        )
        self._holding: bool | None = None

    @property
    def link_names(self) -> tuple[str, ...]:
        return tuple(lf.name for lf in self._links)

    def update(self, q: NDArray[np.float64], width_m: float, holding: bool) -> None:
        """Move the links to joints ``q`` (rad) and the fingers to opening ``width_m`` (m).

        Call inside the server's ``atomic()`` so one update is one change in the browser.
        """
        pm = self._model.pin_model
        pin.forwardKinematics(pm, self._data, np.asarray(q, dtype=np.float64))
        pin.updateFramePlacements(pm, self._data)
        for lf in self._links:
            oMi = self._data.oMi[lf.joint_id]
            lf.handle.position = np.asarray(oMi.translation, dtype=np.float64)
            lf.handle.wxyz = _wxyz(np.asarray(oMi.rotation, dtype=np.float64))
        oMf = self._data.oMf[self._model.flange_frame_id]
        self.flange.position = np.asarray(oMf.translation, dtype=np.float64)
        self.flange.wxyz = _wxyz(np.asarray(oMf.rotation, dtype=np.float64))
        half = max(float(width_m), 0.0) / 2.0 + self._fingers.thickness_m / 2.0
        self.fingers[0].position = (-half, 0.0, self._finger_z)
        self.fingers[1].position = (half, 0.0, self._finger_z)
        if holding != self._holding:
            color = FINGER_HOLDING_COLOR if holding else FINGER_OPEN_COLOR
            for finger in self.fingers:
                finger.color = color
            self._holding = holding
