"""``dataset augment``: lighting and orientation copies of labelled frames, polygons transformed alike.

Each copy of a frame applies

* **orientation** — one homography ``H`` (3×3, source pixels → copy pixels) composed of a rotation
  about the image centre (up to ``max_rotation_deg``), a scale, an optional horizontal flip and a
  small perspective (image corners moved by up to ``perspective`` of the image size); the image is
  warped with ``H`` (bilinear), and every polygon's vertices are mapped with ``H`` (a homography
  keeps straight edges straight) and clipped to the image; the area outside the source is filled
  by replicating the source's edge pixels (a smooth continuation of the backdrop, no seam), or
  with the median border colour when a polygon touches the image edge (replication would smear
  the object outward, unlabelled);
* **lighting** — gain (brightness), contrast about the mean, gamma, hue shift and saturation gain.

Copies are ``<stem>_aug<k>`` beside their source (same split folder); ``DIR/augment.json`` records
each copy's source, ``H`` and lighting. Rerunning replaces all earlier copies. Draws are seeded by
``seed``, the source stem and ``k``, so a rerun gives the same copies.
"""

from __future__ import annotations

import json
import zlib
from dataclasses import asdict, dataclass
from pathlib import Path

import cv2
import numpy as np
from numpy.typing import NDArray

from .errors import DatasetError
from .image_files import read_rgb, write_rgb
from .layout import augmented_stem, preview_path_for, require_items, source_stem
from .polygons import Polygon, read_labels, write_labels
from .progress import ProgressFn, StepSummary, no_progress

__all__ = [
    "AugmentOptions",
    "Lighting",
    "Augmentation",
    "draw_augmentation",
    "apply_lighting",
    "warp_image",
    "warp_polygons",
    "clip_polygon",
    "touches_edge",
    "augment_folder",
    "MANIFEST",
]

MANIFEST = "augment.json"


@dataclass(frozen=True, slots=True)
class AugmentOptions:
    """Ranges of the random draws.

    Attributes:
        max_rotation_deg: rotations uniform in ±this (degrees).
        scale: ``(min, max)`` zoom factor.
        flip_probability: chance of a horizontal flip.
        perspective: corner displacement, fraction of the image size (uniform in ±this).
        gain: ``(min, max)`` brightness gain.
        contrast: ``(min, max)`` contrast factor about the image mean.
        gamma: ``(min, max)`` gamma (output = input^gamma on [0, 1]).
        hue_deg: hue shift uniform in ±this (degrees).
        saturation: ``(min, max)`` saturation gain.
    """

    max_rotation_deg: float = 180.0
    scale: tuple[float, float] = (0.85, 1.15)
    flip_probability: float = 0.5
    perspective: float = 0.05
    gain: tuple[float, float] = (0.7, 1.3)
    contrast: tuple[float, float] = (0.75, 1.25)
    gamma: tuple[float, float] = (0.7, 1.4)
    hue_deg: float = 8.0
    saturation: tuple[float, float] = (0.7, 1.3)


@dataclass(frozen=True, slots=True)
class Lighting:
    """One lighting change (see :func:`apply_lighting`)."""

    gain: float
    contrast: float
    gamma: float
    hue_deg: float
    saturation: float


@dataclass(frozen=True, slots=True)
class Augmentation:
    """One drawn augmentation.

    Attributes:
        H: (3, 3) homography from source pixels to copy pixels (same image size).
        lighting: the lighting change.
    """

    H: NDArray[np.float64]
    lighting: Lighting

    def to_json(self) -> dict[str, object]:
        return {"H": self.H.tolist(), "lighting": asdict(self.lighting)}


def draw_augmentation(
    rng: np.random.Generator, width: int, height: int, options: AugmentOptions
) -> Augmentation:
    """Draw one augmentation for a ``width × height`` image."""
    o = options
    cx, cy = (width - 1) / 2.0, (height - 1) / 2.0
    angle = float(rng.uniform(-o.max_rotation_deg, o.max_rotation_deg))
    scale = float(rng.uniform(*o.scale))
    A = np.eye(3)
    A[:2] = cv2.getRotationMatrix2D((cx, cy), angle, scale)
    if rng.uniform() < o.flip_probability:
        A = np.array([[-1.0, 0.0, width - 1.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]) @ A
    src = np.array([[0, 0], [width - 1, 0], [width - 1, height - 1], [0, height - 1]], np.float32)
    jitter = rng.uniform(-o.perspective, o.perspective, size=(4, 2)) * np.array([width, height])
    P = cv2.getPerspectiveTransform(src, (src + jitter).astype(np.float32))
    lighting = Lighting(
        gain=float(rng.uniform(*o.gain)),
        contrast=float(rng.uniform(*o.contrast)),
        gamma=float(rng.uniform(*o.gamma)),
        hue_deg=float(rng.uniform(-o.hue_deg, o.hue_deg)),
        saturation=float(rng.uniform(*o.saturation)),
    )
    return Augmentation(H=P @ A, lighting=lighting)


def apply_lighting(rgb: NDArray[np.uint8], lighting: Lighting) -> NDArray[np.uint8]:
    """Apply hue / saturation, then gamma, contrast about the mean and gain, to uint8 RGB."""
    hsv = cv2.cvtColor(rgb, cv2.COLOR_RGB2HSV_FULL).astype(np.float32)
    hsv[..., 0] = np.mod(hsv[..., 0] + lighting.hue_deg * 256.0 / 360.0, 256.0)
    hsv[..., 1] = np.clip(hsv[..., 1] * lighting.saturation, 0, 255)
    x = cv2.cvtColor(np.round(hsv).clip(0, 255).astype(np.uint8), cv2.COLOR_HSV2RGB_FULL).astype(np.float32)
    x = np.power(x / 255.0, lighting.gamma)
    x = (x - x.mean()) * lighting.contrast + x.mean()
    x = x * lighting.gain
    return np.clip(np.round(x * 255.0), 0, 255).astype(np.uint8)


def _border_colour(rgb: NDArray[np.uint8]) -> tuple[int, int, int]:
    border = np.concatenate([rgb[0], rgb[-1], rgb[:, 0], rgb[:, -1]])
    r, g, b = (int(v) for v in np.median(border, axis=0))
    return r, g, b


def warp_image(
    rgb: NDArray[np.uint8], H: NDArray[np.float64], *, replicate: bool = True
) -> NDArray[np.uint8]:
    """Warp an RGB image with ``H`` (bilinear).

    Uncovered pixels replicate the nearest source edge pixel (``replicate``) or get the median
    border colour.
    """
    h, w = rgb.shape[:2]
    if replicate:
        return cv2.warpPerspective(rgb, H, (w, h), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    return cv2.warpPerspective(
        rgb,
        H,
        (w, h),
        flags=cv2.INTER_LINEAR,
        borderMode=cv2.BORDER_CONSTANT,
        borderValue=_border_colour(rgb),
    )


def touches_edge(polygons: list[Polygon], *, margin: float = 0.005) -> bool:
    """Whether any polygon comes within ``margin`` (normalised) of the image edge."""
    return any(p.xy.min() <= margin or p.xy.max() >= 1.0 - margin for p in polygons)


def clip_polygon(xy: NDArray[np.float64], x_max: float, y_max: float) -> NDArray[np.float64]:
    """Clip a polygon (N, 2) to the rectangle ``[0, x_max] × [0, y_max]`` (Sutherland–Hodgman).

    Exact for any simple polygon; a concave one cut into pieces comes back as one polygon joined
    by zero-area bridges along the rectangle's edge, which rasterise to nothing extra.
    """
    pts = [tuple(p) for p in np.asarray(xy, np.float64)]
    for axis, limit, keep_below in ((0, 0.0, False), (0, x_max, True), (1, 0.0, False), (1, y_max, True)):
        if not pts:
            break

        def inside(
            p: tuple[float, ...], axis: int = axis, limit: float = limit, below: bool = keep_below
        ) -> bool:
            return p[axis] <= limit if below else p[axis] >= limit

        out: list[tuple[float, ...]] = []
        for i, cur in enumerate(pts):
            prev = pts[i - 1]
            if inside(cur) != inside(prev):
                t = (limit - prev[axis]) / (cur[axis] - prev[axis])
                out.append(tuple(prev[k] + t * (cur[k] - prev[k]) for k in range(2)))
            if inside(cur):
                out.append(cur)
        pts = out
    return np.asarray(pts, np.float64).reshape(-1, 2)


def _area(xy: NDArray[np.float64]) -> float:
    x, y = xy[:, 0], xy[:, 1]
    return 0.5 * abs(float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))))


def warp_polygons(
    polygons: list[Polygon], H: NDArray[np.float64], width: int, height: int, *, min_area_px: float = 4.0
) -> list[Polygon]:
    """Map polygons of a ``width × height`` image with ``H`` and clip them to the image.

    Vertices are transformed exactly (a homography keeps straight edges straight) and clipped to
    the image rectangle (:func:`clip_polygon`); polygons left with less than ``min_area_px`` of
    area (pushed out of the image) disappear.
    """
    out: list[Polygon] = []
    for p in polygons:
        xy = cv2.perspectiveTransform(p.pixels(width, height).reshape(-1, 1, 2), H).reshape(-1, 2)
        clipped = clip_polygon(xy, width - 1.0, height - 1.0)
        if len(clipped) >= 3 and _area(clipped) >= min_area_px:
            out.append(Polygon.from_pixels(p.cls, clipped, width, height))
    return out


def _remove_copies(root: Path) -> int:
    n = 0
    for item in require_items(root):
        if source_stem(item.stem) != item.stem:
            for f in (item.image, item.label, preview_path_for(root, item.stem)):
                f.unlink(missing_ok=True)
            n += 1
    return n


def augment_folder(
    root: str | Path,
    copies: int,
    *,
    seed: int = 0,
    options: AugmentOptions | None = None,
    progress: ProgressFn = no_progress,
) -> StepSummary:
    """Write ``copies`` augmented copies of every labelled frame of a dataset folder.

    Returns:
        Counts ``source frames``, ``copies``, ``polygons``, ``removed old copies``; skipped
        ``no labels`` and ``all polygons left the image``.

    Raises:
        DatasetError: ``copies < 1``, or the folder has no images.
    """
    if copies < 1:
        raise DatasetError(f"--copies must be >= 1, got {copies}")
    root = Path(root)
    opts = options or AugmentOptions()
    removed = _remove_copies(root)
    sources = require_items(root)
    summary = StepSummary(
        "augment", counts={"source frames": 0, "copies": 0, "polygons": 0, "removed old copies": removed}
    )
    manifest: dict[str, object] = {}
    for i, item in enumerate(sources, start=1):
        progress(i, len(sources), "frames")
        polys = read_labels(item.label)
        if not polys:
            summary.skip("no labels")
            continue
        summary.add("source frames")
        rgb = read_rgb(item.image)
        h, w = rgb.shape[:2]
        edge = touches_edge(polys)
        for k in range(1, copies + 1):
            rng = np.random.default_rng([seed, zlib.crc32(item.stem.encode()), k])
            aug = draw_augmentation(rng, w, h, opts)
            new = warp_polygons(polys, aug.H, w, h)
            if not new:
                summary.skip("all polygons left the image")
                continue
            out_img = apply_lighting(warp_image(rgb, aug.H, replicate=not edge), aug.lighting)
            stem = augmented_stem(item.stem, k)
            image_path = item.image.with_name(stem + item.image.suffix)
            write_rgb(image_path, out_img)
            write_labels(item.label.with_name(stem + ".txt"), new)
            manifest[stem] = {"source": item.stem, **aug.to_json()}
            summary.add("copies")
            summary.add("polygons", len(new))
    (root / MANIFEST).write_text(json.dumps(manifest, indent=1) + "\n", encoding="utf-8")
    return summary
