"""One calibration sample: the flange pose and the board pose seen by the camera at that moment."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from ..pose import validate_transform

__all__ = ["CalibrationSample"]


@dataclass(frozen=True)
class CalibrationSample:
    """A flange pose and the board pose in the camera frame, taken together.

    Attributes:
        T_base_co: (4, 4) flange pose in ``base`` from the robot driver (m).
        T_ca_board: (4, 4) board pose in the camera optical frame, from the image (m).
        q_rad: (6,) joints the flange pose was computed from, rad (``None`` if unknown).
        corner_count: ChArUco corners the board pose was estimated from.
        reprojection_rms_px: RMS reprojection error of the board pose, px.
        captured_at: device time of the frame, s.
        corner_ids: (N,) ids of the detected corners (kept with the stored sample).
        corners_px: (N, 2) their pixel positions (u, v).
    """

    T_base_co: NDArray[np.float64]
    T_ca_board: NDArray[np.float64]
    q_rad: NDArray[np.float64] | None = None
    corner_count: int = 0
    reprojection_rms_px: float = 0.0
    captured_at: float = 0.0
    corner_ids: NDArray[np.int32] | None = None
    corners_px: NDArray[np.float64] | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "T_base_co", validate_transform(self.T_base_co, what="T_base_co"))
        object.__setattr__(self, "T_ca_board", validate_transform(self.T_ca_board, what="T_ca_board"))
