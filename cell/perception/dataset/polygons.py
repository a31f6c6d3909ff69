"""Masks ↔ YOLO segmentation polygons, and reading / writing YOLO-seg label files.

Coordinates: pixel ``(x, y)`` with the centre of the top-left pixel at ``(0, 0)`` (OpenCV's
convention); a YOLO label stores them normalised, ``x / width`` and ``y / height``. One label line
is ``<class> x1 y1 x2 y2 …`` with at least three points.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from numpy.typing import NDArray

from .errors import DatasetError

__all__ = [
    "Polygon",
    "mask_to_polygons",
    "polygons_to_mask",
    "class_mask",
    "read_labels",
    "write_labels",
    "parse_label_line",
]

FILL_SHIFT = 4
"""Sub-pixel bits used when rasterising polygons (1/16 px)."""
COORD_TOLERANCE = 1e-3
"""Normalised coordinates may leave [0, 1] by this much (rounding in other tools) before it is an error."""


@dataclass(frozen=True, slots=True)
class Polygon:
    """One labelled polygon.

    Attributes:
        cls: class index (:data:`~.layout.BODY` or :data:`~.layout.ROOT`).
        xy: (N, 2) float64 vertices, normalised to [0, 1] by the image width and height.
    """

    cls: int
    xy: NDArray[np.float64]

    def pixels(self, width: int, height: int) -> NDArray[np.float64]:
        """The vertices in pixels of a ``width × height`` image."""
        return self.xy * np.array([width, height], np.float64)

    @classmethod
    def from_pixels(cls, class_id: int, xy_px: NDArray[np.floating], width: int, height: int) -> Polygon:
        """A polygon from pixel vertices of a ``width × height`` image (clipped to the image)."""
        xy = np.asarray(xy_px, np.float64).reshape(-1, 2) / np.array([width, height], np.float64)
        return cls(cls=int(class_id), xy=np.clip(xy, 0.0, 1.0))


def mask_to_polygons(
    mask: NDArray[np.bool_], *, min_area_px: float = 20.0, epsilon_px: float = 0.7
) -> list[NDArray[np.float64]]:
    """Outer contours of a mask's connected regions as polygons in pixels.

    Holes are not represented (a body is a filled silhouette). Each contour is simplified with
    Douglas–Peucker at ``epsilon_px``; regions with a polygon area below ``min_area_px`` are dropped.

    Returns:
        One (N, 2) float64 array of pixel vertices (N ≥ 3) per region, largest first.
    """
    m = np.ascontiguousarray(mask, dtype=np.uint8)
    contours, _ = cv2.findContours(m, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    out: list[tuple[float, NDArray[np.float64]]] = []
    for c in contours:
        approx = cv2.approxPolyDP(c, epsilon_px, True) if epsilon_px > 0 else c
        if len(approx) < 3:
            continue
        # A contour through pixel centres encloses (count − perimeter/2) px; judge size by pixels.
        area = float(np.count_nonzero(polygons_to_mask([approx.reshape(-1, 2)], m.shape)))
        if area < min_area_px:
            continue
        out.append((area, approx.reshape(-1, 2).astype(np.float64)))
    out.sort(key=lambda t: -t[0])
    return [xy for _, xy in out]


def polygons_to_mask(polygons: list[NDArray[np.floating]], shape: tuple[int, ...]) -> NDArray[np.bool_]:
    """Rasterise pixel polygons (each (N, 2)) into an (H, W) bool mask (union; boundary included)."""
    h, w = int(shape[0]), int(shape[1])
    canvas = np.zeros((h, w), np.uint8)
    pts = [
        np.round(np.asarray(p, np.float64).reshape(-1, 2) * (1 << FILL_SHIFT)).astype(np.int32)
        for p in polygons
        if len(p) >= 3
    ]
    if pts:
        cv2.fillPoly(canvas, pts, 1, lineType=cv2.LINE_8, shift=FILL_SHIFT)
        cv2.polylines(canvas, pts, True, 1, lineType=cv2.LINE_8, shift=FILL_SHIFT)
    return canvas.astype(bool)


def class_mask(polygons: list[Polygon], cls: int, width: int, height: int) -> NDArray[np.bool_]:
    """Union mask (H, W) of the polygons of class ``cls`` in a ``width × height`` image."""
    return polygons_to_mask([p.pixels(width, height) for p in polygons if p.cls == cls], (height, width))


def parse_label_line(line: str, *, n_classes: int, where: str) -> Polygon:
    """Parse one YOLO-seg label line.

    Args:
        line: ``<class> x1 y1 x2 y2 …`` (normalised coordinates).
        n_classes: valid class indices are ``0 .. n_classes - 1``.
        where: ``file:line`` for error messages.

    Raises:
        DatasetError: not numbers, a bad class, fewer than 3 points, an odd coordinate count, or a
            coordinate outside [0, 1].
    """
    parts = line.split()
    try:
        values = [float(v) for v in parts]
    except ValueError:
        raise DatasetError(
            f"{where}: not a YOLO segmentation line (numbers expected): {line[:60]!r}"
        ) from None
    cls_f, coords = values[0], values[1:]
    if cls_f != int(cls_f) or not 0 <= int(cls_f) < n_classes:
        raise DatasetError(f"{where}: class {parts[0]!r} is not an index 0..{n_classes - 1}")
    if len(coords) % 2 or len(coords) < 6:
        raise DatasetError(
            f"{where}: a polygon needs an even number (>= 6) of coordinates, got {len(coords)}"
            + (" (a 5-number line is a box label, not a segmentation)" if len(coords) == 4 else "")
        )
    xy = np.asarray(coords, np.float64).reshape(-1, 2)
    if not np.all(np.isfinite(xy)) or xy.min() < -COORD_TOLERANCE or xy.max() > 1.0 + COORD_TOLERANCE:
        raise DatasetError(f"{where}: coordinates must be normalised to [0, 1]")
    return Polygon(cls=int(cls_f), xy=np.clip(xy, 0.0, 1.0))


def read_labels(path: str | Path, *, n_classes: int = 2) -> list[Polygon]:
    """All polygons of a YOLO-seg label file (empty lines ignored; a missing file has none).

    Raises:
        DatasetError: a malformed line (see :func:`parse_label_line`).
    """
    path = Path(path)
    if not path.is_file():
        return []
    out = []
    for i, line in enumerate(path.read_text(encoding="utf-8").splitlines(), start=1):
        if line.strip():
            out.append(parse_label_line(line, n_classes=n_classes, where=f"{path}:{i}"))
    return out


def write_labels(path: str | Path, polygons: list[Polygon]) -> None:
    """Write polygons as a YOLO-seg label file (6 decimals), creating the folder."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    lines = []
    for p in polygons:
        if len(p.xy) < 3 or not all(math.isfinite(v) for v in p.xy.ravel()):
            continue
        coords = " ".join(f"{v:.6f}" for v in np.clip(p.xy, 0.0, 1.0).ravel())
        lines.append(f"{p.cls} {coords}")
    path.write_text("".join(f"{ln}\n" for ln in lines), encoding="utf-8")
