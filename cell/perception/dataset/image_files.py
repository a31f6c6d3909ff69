"""Reading and writing dataset images (RGB in memory, BGR on disk as OpenCV writes them)."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
from numpy.typing import NDArray

from .errors import DatasetError

__all__ = ["read_rgb", "write_rgb", "image_size"]


def read_rgb(path: str | Path) -> NDArray[np.uint8]:
    """An image file as (H, W, 3) uint8 RGB.

    Raises:
        DatasetError: missing or not an image OpenCV can decode.
    """
    bgr = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if bgr is None:
        raise DatasetError(f"cannot read image {path}")
    return np.ascontiguousarray(bgr[:, :, ::-1])


def write_rgb(path: str | Path, rgb: NDArray[np.uint8], *, jpeg_quality: int = 90) -> None:
    """Write (H, W, 3) uint8 RGB (format from the suffix), creating the folder.

    Raises:
        DatasetError: OpenCV could not write the file.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    params = [cv2.IMWRITE_JPEG_QUALITY, int(jpeg_quality)] if path.suffix.lower() in (".jpg", ".jpeg") else []
    if not cv2.imwrite(str(path), np.ascontiguousarray(rgb[:, :, ::-1]), params):
        raise DatasetError(f"cannot write image {path}")


def image_size(path: str | Path) -> tuple[int, int]:
    """``(width, height)`` of an image file, pixels.

    Raises:
        DatasetError: unreadable image.
    """
    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise DatasetError(f"cannot read image {path}")
    return int(img.shape[1]), int(img.shape[0])
