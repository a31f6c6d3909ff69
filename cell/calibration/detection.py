"""Finding the ChArUco board in a colour image and estimating its pose with the camera intrinsics.

:func:`detect_board` runs OpenCV's :class:`cv2.aruco.CharucoDetector` (markers, then the
chessboard corners interpolated between them and refined to sub-pixel accuracy), then
:func:`cv2.solvePnP` (IPPE for planar targets, refined with Levenberg-Marquardt) on the matched
corners. A view the calibration cannot use is a :class:`BoardRejection` value, not an exception.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import cv2
import numpy as np
from numpy.typing import NDArray

from ..pose import make_transform
from ..rgbd import Intrinsics
from .board import BoardSpec, charuco_board

__all__ = [
    "BoardView",
    "BoardRejection",
    "RejectionReason",
    "camera_matrix",
    "detect_board",
    "project_points",
]

RejectionReason = Literal["no_board", "too_few_corners", "pose_failed", "reprojection_too_large"]


@dataclass(frozen=True, slots=True)
class BoardView:
    """The board seen in one image.

    Attributes:
        corner_ids: (N,) ids of the detected ChArUco corners.
        corners_px: (N, 2) sub-pixel corner positions (u, v), px.
        marker_count: ArUco markers detected.
        T_ca_board: (4, 4) board pose in the camera optical frame (m).
        reprojection_rms_px: RMS distance between the detected corners and the board's corners
            projected through ``T_ca_board``, px.
    """

    corner_ids: NDArray[np.int32]
    corners_px: NDArray[np.float64]
    marker_count: int
    T_ca_board: NDArray[np.float64]
    reprojection_rms_px: float

    @property
    def corner_count(self) -> int:
        return int(self.corner_ids.size)


@dataclass(frozen=True, slots=True)
class BoardRejection:
    """Why an image gives no usable board view.

    Attributes:
        reason: ``no_board``, ``too_few_corners``, ``pose_failed`` or ``reprojection_too_large``.
        message: one sentence for the operator.
        corner_count: ChArUco corners found (0 if none).
        marker_count: ArUco markers found.
    """

    reason: RejectionReason
    message: str
    corner_count: int = 0
    marker_count: int = 0


def camera_matrix(intrinsics: Intrinsics) -> NDArray[np.float64]:
    """The (3, 3) pinhole matrix K of ``intrinsics`` (px)."""
    k = intrinsics
    return np.array([[k.fx, 0.0, k.cx], [0.0, k.fy, k.cy], [0.0, 0.0, 1.0]])


def project_points(
    T_ca_x: NDArray[np.float64], p_x: NDArray[np.float64], intrinsics: Intrinsics
) -> NDArray[np.float64]:
    """Project points ``p_x`` (N, 3) given in frame x, with ``T_ca_x`` (4, 4), to pixels (N, 2)."""
    p_ca = p_x @ T_ca_x[:3, :3].T + T_ca_x[:3, 3]
    k = intrinsics
    z = p_ca[:, 2]
    return np.stack([k.fx * p_ca[:, 0] / z + k.cx, k.fy * p_ca[:, 1] / z + k.cy], axis=1)


def detect_board(
    rgb: NDArray[np.uint8],
    spec: BoardSpec,
    intrinsics: Intrinsics,
    *,
    min_corners: int = 12,
    max_reprojection_px: float = 1.0,
) -> BoardView | BoardRejection:
    """Detect the ChArUco board ``spec`` in ``rgb`` and estimate its pose ``T_ca_board``.

    Args:
        rgb: (H, W, 3) uint8 colour image (RGB order).
        spec: the board definition.
        intrinsics: the camera's pinhole intrinsics (no distortion; rectified images).
        min_corners: fewest ChArUco corners accepted (at least 4 are needed for a pose).
        max_reprojection_px: largest accepted RMS reprojection error of the pose, px.

    Returns:
        A :class:`BoardView`, or a :class:`BoardRejection` naming the reason.
    """
    grey = cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2GRAY)
    board = charuco_board(spec)
    detector = cv2.aruco.CharucoDetector(board)
    ch_corners, ch_ids, _marker_corners, marker_ids = detector.detectBoard(grey)
    markers = 0 if marker_ids is None else len(marker_ids)
    if markers == 0:
        return BoardRejection("no_board", "no ArUco marker of the board is visible")
    n = 0 if ch_ids is None else len(ch_ids)
    needed = max(int(min_corners), 4)
    if n < needed:
        return BoardRejection(
            "too_few_corners",
            f"only {n} ChArUco corners found ({markers} markers), at least {needed} are needed",
            corner_count=n,
            marker_count=markers,
        )
    ids = np.asarray(ch_ids, dtype=np.int32).reshape(-1)
    img = np.asarray(ch_corners, dtype=np.float64).reshape(-1, 2)
    obj = np.asarray(board.getChessboardCorners(), dtype=np.float64)[ids]
    K = camera_matrix(intrinsics)
    dist = np.zeros(5)
    ok, rvec, tvec = cv2.solvePnP(obj, img, K, dist, flags=cv2.SOLVEPNP_IPPE)
    if not ok:
        return BoardRejection(
            "pose_failed", "the board pose could not be estimated", corner_count=n, marker_count=markers
        )
    rvec, tvec = cv2.solvePnPRefineLM(obj, img, K, dist, rvec, tvec)
    R, _ = cv2.Rodrigues(rvec)
    T = make_transform(R, tvec.reshape(3))
    if T[2, 3] <= 0:
        return BoardRejection(
            "pose_failed",
            "the estimated board pose lies behind the camera",
            corner_count=n,
            marker_count=markers,
        )
    rms = float(np.sqrt(np.mean(np.sum((project_points(T, obj, intrinsics) - img) ** 2, axis=1))))
    if not rms <= max_reprojection_px:
        return BoardRejection(
            "reprojection_too_large",
            f"the board pose reprojects with {rms:.2f} px RMS (limit {max_reprojection_px} px)",
            corner_count=n,
            marker_count=markers,
        )
    return BoardView(
        corner_ids=ids, corners_px=img, marker_count=markers, T_ca_board=T, reprojection_rms_px=rms
    )
