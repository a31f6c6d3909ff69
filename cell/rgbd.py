"""Typed RGB-D frames: intrinsics, an aligned colour + depth capture, and simulation ground truth.

A camera driver returns one :class:`RgbdFrame` per capture. Depth is kept as the sensor's raw
``uint16`` units together with its scale (``depth_scale_m`` metres per unit, 1e-4 m on a D405),
so nothing downstream guesses units; :attr:`RgbdFrame.depth_m` gives metres. Pixel ``(u, v)`` is
column ``u``, row ``v``; the camera optical frame ``ca`` has x right, y down, z forward.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from .errors import CellError

__all__ = ["ProduceKind", "Intrinsics", "ProduceTruth", "FrameTruth", "RgbdFrame", "FrameError"]

ProduceKind = Literal["tomato", "onion"]


class FrameError(CellError, ValueError):
    """An RGB-D frame or intrinsics file is malformed (sizes disagree, wrong dtype, ...)."""


@dataclass(frozen=True, slots=True)
class Intrinsics:
    """Pinhole intrinsics in pixels (no distortion: D405 depth is rectified)."""

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int

    def __post_init__(self) -> None:
        vals = (self.fx, self.fy, self.cx, self.cy)
        if not all(np.isfinite(v) for v in vals):
            raise FrameError("intrinsics: fx, fy, cx, cy must be finite")
        if self.fx <= 0 or self.fy <= 0:
            raise FrameError(f"intrinsics: fx and fy must be > 0 (got {self.fx}, {self.fy})")
        if self.width <= 0 or self.height <= 0:
            raise FrameError(f"intrinsics: width and height must be > 0 (got {self.width}x{self.height})")

    @classmethod
    def from_fov(cls, width: int, height: int, hfov_deg: float) -> Intrinsics:
        """Square pixels, principal point at the image centre, horizontal FOV ``hfov_deg``."""
        fx = width / (2.0 * np.tan(np.radians(hfov_deg) / 2.0))
        return cls(fx=fx, fy=fx, cx=(width - 1) / 2.0, cy=(height - 1) / 2.0, width=width, height=height)

    def scaled(self, width: int, height: int) -> Intrinsics:
        """The same camera at another resolution (pixel-centre convention preserved)."""
        sx, sy = width / self.width, height / self.height
        return Intrinsics(
            fx=self.fx * sx,
            fy=self.fy * sy,
            cx=(self.cx + 0.5) * sx - 0.5,
            cy=(self.cy + 0.5) * sy - 0.5,
            width=width,
            height=height,
        )

    def matrix(self) -> NDArray[np.float64]:
        """The 3x3 camera matrix K."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    def to_json(self) -> dict[str, float | int]:
        return {
            "fx": self.fx,
            "fy": self.fy,
            "cx": self.cx,
            "cy": self.cy,
            "width": self.width,
            "height": self.height,
        }

    @classmethod
    def from_json_file(cls, path: str | Path) -> Intrinsics:
        """Read ``{fx, fy, cx, cy, width, height}`` from a JSON file; :class:`FrameError` if bad."""
        try:
            data = json.loads(Path(path).read_text(encoding="utf-8"))
        except (OSError, json.JSONDecodeError) as exc:
            raise FrameError(f"{path}: cannot read intrinsics ({exc})") from None
        try:
            return cls(
                fx=float(data["fx"]),
                fy=float(data["fy"]),
                cx=float(data["cx"]),
                cy=float(data["cy"]),
                width=int(data["width"]),
                height=int(data["height"]),
            )
        except (KeyError, TypeError, ValueError) as exc:
            raise FrameError(f"{path}: intrinsics need fx, fy, cx, cy, width, height ({exc})") from None


@dataclass(frozen=True, slots=True)
class ProduceTruth:
    """Ground truth of one simulated produce in a frame.

    ``instance_id`` is the value of this produce in :attr:`FrameTruth.instance_mask` (1-based).
    Vectors are given both in ``base`` and in the camera frame ``ca``; the root normal points
    **outward** from the produce (away from its centre).
    """

    instance_id: int
    kind: ProduceKind
    center_base: NDArray[np.float64]
    root_centroid_base: NDArray[np.float64]
    root_normal_base: NDArray[np.float64]
    root_centroid_ca: NDArray[np.float64]
    root_normal_ca: NDArray[np.float64]
    width_m: float
    """Largest diameter of the produce, metres."""
    visible_root_pixels: int = 0


@dataclass(frozen=True, slots=True)
class FrameTruth:
    """Per-pixel ground truth: ``instance_mask`` (0 = none, i = produce i) and ``root_mask``
    (0 = none, i = root of produce i), both (H, W) int16, plus one :class:`ProduceTruth` each."""

    instance_mask: NDArray[np.int16]
    root_mask: NDArray[np.int16]
    produce: tuple[ProduceTruth, ...]


@dataclass(frozen=True, slots=True)
class RgbdFrame:
    """One aligned RGB-D capture.

    Attributes:
        rgb: (H, W, 3) uint8, RGB order.
        depth: (H, W) uint16 raw depth units; 0 = invalid.
        depth_scale_m: metres per depth unit.
        intrinsics: shared by colour and depth (aligned).
        captured_at: monotonic capture time, seconds.
        T_base_ca: camera pose in ``base`` at capture, when the capturing side knows it.
        truth: simulation ground truth, ``None`` for real cameras.
    """

    rgb: NDArray[np.uint8]
    depth: NDArray[np.uint16]
    depth_scale_m: float
    intrinsics: Intrinsics
    captured_at: float = 0.0
    T_base_ca: NDArray[np.float64] | None = None
    truth: FrameTruth | None = field(default=None, repr=False)

    def __post_init__(self) -> None:
        h, w = self.intrinsics.height, self.intrinsics.width
        if self.rgb.dtype != np.uint8 or self.rgb.shape != (h, w, 3):
            raise FrameError(f"rgb must be uint8 ({h}, {w}, 3), got {self.rgb.dtype} {self.rgb.shape}")
        if self.depth.dtype != np.uint16 or self.depth.shape != (h, w):
            raise FrameError(f"depth must be uint16 ({h}, {w}), got {self.depth.dtype} {self.depth.shape}")
        if not (np.isfinite(self.depth_scale_m) and self.depth_scale_m > 0):
            raise FrameError(f"depth_scale_m must be > 0, got {self.depth_scale_m}")

    @property
    def depth_m(self) -> NDArray[np.float32]:
        """Depth in metres, (H, W) float32; invalid pixels are 0."""
        return np.multiply(self.depth, np.float32(self.depth_scale_m), dtype=np.float32)
