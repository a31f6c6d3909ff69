"""Verification beyond residuals: the board's corners predicted through a calibration result and
compared with a fresh view at a new pose.

With the accepted mount ``X = T_co_ca`` and the board pose in ``base`` that the samples agree on
(``T_base_board``), a new flange pose ``T_base_co`` predicts where each ChArUco corner appears:
``p_ca = (T_base_co · X)⁻¹ · T_base_board · p_board``, projected with the intrinsics. The pixel
distance to the corners detected in the new image is the end-to-end error of the calibration
(mount, robot accuracy and board pose together), in the units an integrator can see.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from ..pose import invert_transform
from ..rgbd import Intrinsics
from .board import BoardSpec, charuco_board
from .detection import BoardView, project_points

__all__ = ["Verification", "verify_view"]


@dataclass(frozen=True, slots=True)
class Verification:
    """Predicted against detected corners in a fresh view.

    Attributes:
        rms_px: RMS pixel distance, px.
        max_px: largest pixel distance, px.
        corner_count: corners compared.
        T_base_co: (4, 4) flange pose of the fresh view (m).
        rotation_error_rad: simulation only: rotation error of the mount against the truth, rad.
        translation_error_m: simulation only: translation error against the truth, m.
    """

    rms_px: float
    max_px: float
    corner_count: int
    T_base_co: NDArray[np.float64]
    rotation_error_rad: float | None = None
    translation_error_m: float | None = None


def verify_view(
    T_co_ca: NDArray[np.float64],
    T_base_board: NDArray[np.float64],
    T_base_co: NDArray[np.float64],
    view: BoardView,
    spec: BoardSpec,
    intrinsics: Intrinsics,
) -> Verification:
    """Compare the corners of ``view`` (taken at flange pose ``T_base_co``) with their prediction.

    Args:
        T_co_ca: (4, 4) the calibration result (m).
        T_base_board: (4, 4) the board pose in ``base`` the samples agree on (m).
        T_base_co: (4, 4) flange pose of the fresh view (m).
        view: the board detected in the fresh image.
        spec: the board definition.
        intrinsics: the camera intrinsics.
    """
    p_board = np.asarray(charuco_board(spec).getChessboardCorners(), dtype=np.float64)[view.corner_ids]
    T_ca_board = invert_transform(T_base_co @ T_co_ca) @ T_base_board
    predicted = project_points(T_ca_board, p_board, intrinsics)
    err = np.linalg.norm(predicted - view.corners_px, axis=1)
    return Verification(
        rms_px=float(np.sqrt(np.mean(err**2))),
        max_px=float(err.max()),
        corner_count=int(err.size),
        T_base_co=np.asarray(T_base_co, dtype=np.float64).copy(),
    )
