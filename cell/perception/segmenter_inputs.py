"""Input checks and the checkpoint error shared by the segmentation backends (no torch import).

Both backends accept ``rgb`` (H, W, 3) uint8 and ``depth_m`` (H, W) float metres of the same
size; anything else is a :class:`~rog_cell.cell.rgbd.FrameError` (a ``ValueError``) with a
one-line message. A model file that is missing or unusable is a :class:`WeightsError`.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..errors import CellError
from ..rgbd import FrameError

__all__ = ["WeightsError", "validate_rgbd"]


class WeightsError(CellError, ValueError):
    """A segmenter model file is missing, unreadable or does not fit the backend."""


def validate_rgbd(rgb: NDArray[Any], depth_m: NDArray[Any]) -> tuple[int, int]:
    """Check a segmenter input pair and return its ``(height, width)`` in pixels.

    Raises:
        FrameError: rgb not (H, W, 3) uint8, depth not (H, W) floating point, sizes differ, or the
            image is smaller than 16×16.
    """
    if not isinstance(rgb, np.ndarray) or rgb.dtype != np.uint8 or rgb.ndim != 3 or rgb.shape[2] != 3:
        what = f"{rgb.dtype} {rgb.shape}" if isinstance(rgb, np.ndarray) else type(rgb).__name__
        raise FrameError(f"segment: rgb must be (H, W, 3) uint8, got {what}")
    if not isinstance(depth_m, np.ndarray) or depth_m.ndim != 2 or depth_m.dtype.kind != "f":
        what = (
            f"{depth_m.dtype} {depth_m.shape}" if isinstance(depth_m, np.ndarray) else type(depth_m).__name__
        )
        raise FrameError(f"segment: depth_m must be (H, W) float metres, got {what}")
    if depth_m.shape != rgb.shape[:2]:
        raise FrameError(f"segment: rgb is {rgb.shape[:2]} but depth_m is {depth_m.shape}")
    if rgb.shape[0] < 16 or rgb.shape[1] < 16:
        raise FrameError(f"segment: image too small ({rgb.shape[1]}x{rgb.shape[0]}, need >= 16x16)")
    return int(rgb.shape[0]), int(rgb.shape[1])
