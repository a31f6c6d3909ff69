"""Taking one calibration sample from the robot and the camera.

The flange pose and the frame must belong together, so a sample is refused while the arm moves:
the joints are read before and after the capture and must agree (and the arm report standstill).
The board is then detected and its pose estimated (:func:`~.detection.detect_board`); a view
that cannot be used is refused with the reason.
"""

from __future__ import annotations

import numpy as np

from ..devices import Camera, Robot
from ..kinematics import Fr5Model, fk_flange
from ..rgbd import RgbdFrame
from .board import BoardSpec
from .detection import BoardRejection, BoardView, detect_board
from .errors import SampleRefused
from .samples import CalibrationSample

__all__ = ["STANDSTILL_TOLERANCE_RAD", "capture_sample", "sample_from_frame"]

STANDSTILL_TOLERANCE_RAD = 1e-5
"""Largest joint change between the reads before and after a capture, rad."""


def sample_from_frame(
    frame: RgbdFrame,
    q_rad: np.ndarray,
    model: Fr5Model,
    spec: BoardSpec,
    *,
    min_corners: int,
    max_reprojection_px: float,
) -> tuple[CalibrationSample, BoardView]:
    """Detect the board in ``frame`` taken at joints ``q_rad`` and build the sample.

    Raises:
        SampleRefused: no board, too few corners, no pose, or a poor pose fit.
    """
    view = detect_board(
        frame.rgb, spec, frame.intrinsics, min_corners=min_corners, max_reprojection_px=max_reprojection_px
    )
    if isinstance(view, BoardRejection):
        raise SampleRefused(view.reason, f"sample refused: {view.message}")
    q = np.asarray(q_rad, dtype=np.float64).copy()
    sample = CalibrationSample(
        T_base_co=fk_flange(model, q),
        T_ca_board=view.T_ca_board,
        q_rad=q,
        corner_count=view.corner_count,
        reprojection_rms_px=view.reprojection_rms_px,
        captured_at=frame.captured_at,
        corner_ids=view.corner_ids,
        corners_px=view.corners_px,
    )
    return sample, view


async def capture_sample(
    robot: Robot,
    camera: Camera,
    model: Fr5Model,
    spec: BoardSpec,
    *,
    min_corners: int,
    max_reprojection_px: float,
    timeout_s: float = 2.0,
) -> tuple[CalibrationSample, BoardView]:
    """Read the flange pose, capture a frame and detect the board (the arm must stand still).

    Raises:
        SampleRefused: ``robot_moving`` / ``robot_fault``, or the view's rejection reason.
        DeviceFault: the camera failed.
    """
    before = robot.state()
    if before.fault is not None:
        raise SampleRefused("robot_fault", f"sample refused: the robot is faulted ({before.fault})")
    if robot.is_moving() or before.moving:
        raise SampleRefused("robot_moving", "sample refused: the robot is moving; wait for standstill")
    frame = await camera.capture(timeout_s=timeout_s)
    after = robot.state()
    q0 = np.asarray(before.q, dtype=np.float64)
    q1 = np.asarray(after.q, dtype=np.float64)
    if robot.is_moving() or after.moving or float(np.max(np.abs(q1 - q0))) > STANDSTILL_TOLERANCE_RAD:
        raise SampleRefused("robot_moving", "sample refused: the robot moved during the capture")
    return sample_from_frame(
        frame, q0, model, spec, min_corners=min_corners, max_reprojection_px=max_reprojection_px
    )
