"""``dataset automask``: body masks from the contrast against a backdrop, as YOLO polygons.

Per frame (RGB, any size):

1. **Features** per pixel: the chromaticity ``r = R/(R+G+B)``, ``g = G/(R+G+B)`` (unchanged by
   shading, vignetting and soft shadows) and the log brightness ``log((R+G+B)/3)`` relative to the
   image's illumination field (a wide median of it), so vignetting and lighting gradients across
   the backdrop cancel.
2. **Backdrop model.** The starting colour is the named backdrop's (``green``, ``blue``,
   ``white``, ``black`` or ``R,G,B``) or, for ``auto``, the median of a border band
   (:data:`BORDER_FRACTION` of the shorter side). The half of the border pixels nearest to it are
   the first backdrop sample (so produce touching the border does not bias it); its per-channel
   median and robust spread (1.4826·MAD, floored) are the model. After a first segmentation the
   model is refitted to every pixel outside the (dilated) foreground, so it covers the whole
   backdrop's variation (lighting gradients, noise).
3. **Colour distance** of every pixel to the model, per channel in units of the spread, with the
   brightness weighted by :data:`LIGHTNESS_WEIGHT` where the pixel is brighter than the backdrop
   and by :data:`DARKER_WEIGHT` where it is darker (shadows darken without changing chromaticity;
   produce darker than the backdrop and of the same chromaticity is not found, so pick a backdrop
   that contrasts in colour).
4. **Hysteresis threshold**: pixels above ``low`` that are connected to pixels above ``high``.
5. **Morphology**: an opening removes speckle, a closing bridges small gaps (kernels scale with
   the image), components below ``keep_ratio`` × the largest (or ``min_area_frac`` of the image)
   are dropped and holes are filled.
6. **Edge placement.** Video codecs store colour at half resolution (4:2:0), which smears the
   object's chromaticity a few pixels into the backdrop, so a fixed threshold grows a halo.
   Within :data:`EDGE_BAND_PX` of each component's edge a pixel is re-decided by where its
   features lie between the backdrop model and the component's interior colour (median of the
   eroded component): foreground when more than halfway (the edge of a symmetric blur).

Each remaining component becomes one ``body`` polygon. Root polygons already in the label file
are kept, so automask can be rerun after ``import-roots``.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from numpy.typing import NDArray

from .errors import DatasetError
from .image_files import read_rgb, write_rgb
from .layout import BODY, ROOT, preview_path_for, require_items, source_stem
from .polygons import Polygon, class_mask, mask_to_polygons, read_labels, write_labels
from .progress import ProgressFn, StepSummary, no_progress

__all__ = [
    "NAMED_BACKDROPS",
    "Backdrop",
    "BackdropModel",
    "AutomaskOptions",
    "parse_backdrop",
    "fit_backdrop",
    "spread_floor",
    "features",
    "illumination",
    "backdrop_distance",
    "body_mask",
    "draw_preview",
    "automask_folder",
]

NAMED_BACKDROPS: dict[str, tuple[int, int, int]] = {
    "green": (0, 177, 64),
    "blue": (0, 71, 187),
    "white": (255, 255, 255),
    "black": (0, 0, 0),
}
"""Nominal RGB of the named backdrops (chroma-key green and blue)."""
BORDER_FRACTION = 0.04
LIGHTNESS_WEIGHT = 0.5
"""Weight of the log brightness, relative to chromaticity, for pixels brighter than the backdrop."""
DARKER_WEIGHT = 0.1
"""The same for pixels darker than the backdrop: a cast shadow only darkens the backdrop (an
oblique light's hard shadow, 30 % brightness, stays below the low threshold)."""
SPREAD_FLOOR = np.array([0.004, 0.004, 0.05], np.float32)
"""Smallest per-channel spread of the backdrop model (chromaticity r, g; log brightness)."""
EDGE_BAND_PX = 3
"""Half-width of the band around each component's edge that step 6 re-decides (pixels)."""
BRIGHTNESS_OFFSET = 2.0
NOISE_LEVELS = 4.0
"""Noise of one 8-bit channel (sensor and compression), levels: sets the chromaticity spread floor."""
ILLUMINATION_KERNEL_FRAC = 0.45
"""Median kernel of the illumination field, fraction of the image width."""
"""Added to the mean 8-bit level before the log (keeps dark pixels' features finite and calm)."""


@dataclass(frozen=True, slots=True)
class Backdrop:
    """A backdrop specification: ``auto`` (``rgb`` None) or a nominal colour.

    Attributes:
        name: as given (``auto``, ``green``, …, or ``R,G,B``).
        rgb: nominal colour 0..255, or None for ``auto``.
    """

    name: str
    rgb: tuple[int, int, int] | None


@dataclass(frozen=True, slots=True)
class BackdropModel:
    """The fitted backdrop colour of one frame.

    Attributes:
        centre: (3,) median features (chromaticity r, g; log brightness), see :func:`features`.
        spread: (3,) per-channel robust spread, same units.
    """

    centre: NDArray[np.float32]
    spread: NDArray[np.float32]


@dataclass(frozen=True, slots=True)
class AutomaskOptions:
    """Thresholds of :func:`body_mask`.

    Attributes:
        low: hysteresis low threshold (colour distance, spread units).
        high: hysteresis high threshold.
        keep_ratio: components smaller than this fraction of the largest are dropped.
        min_area_frac: components smaller than this fraction of the image are dropped.
    """

    low: float = 5.0
    high: float = 10.0
    keep_ratio: float = 0.15
    min_area_frac: float = 0.0005

    def __post_init__(self) -> None:
        if not 0 < self.low <= self.high:
            raise DatasetError(f"automask thresholds need 0 < low <= high, got {self.low}, {self.high}")
        if not 0.0 <= self.keep_ratio <= 1.0:
            raise DatasetError(f"keep ratio must be in [0, 1], got {self.keep_ratio}")


def parse_backdrop(spec: str) -> Backdrop:
    """Parse ``auto``, a named backdrop, or ``R,G,B`` (0..255 each).

    Raises:
        DatasetError: anything else.
    """
    key = spec.strip().lower()
    if key == "auto":
        return Backdrop("auto", None)
    if key in NAMED_BACKDROPS:
        return Backdrop(key, NAMED_BACKDROPS[key])
    parts = key.replace(" ", "").split(",")
    try:
        r, g, b = (int(p) for p in parts)
    except ValueError:
        raise DatasetError(
            f"--backdrop must be auto, green, blue, white, black or R,G,B; got {spec!r}"
        ) from None
    if not all(0 <= c <= 255 for c in (r, g, b)):
        raise DatasetError(f"--backdrop R,G,B values must be 0..255, got {spec!r}")
    return Backdrop(spec, (r, g, b))


def illumination(log_brightness: NDArray[np.float32]) -> NDArray[np.float32]:
    """The slowly varying part of a log-brightness image (vignetting, lighting gradients).

    A median over :data:`ILLUMINATION_KERNEL_FRAC` of the image width, computed on an 80-pixel-wide
    copy and upsampled: objects smaller than about half the kernel leave it unchanged.
    """
    h, w = log_brightness.shape
    small_w = min(80, w)
    small_h = max(1, round(h * small_w / w))
    lo, hi = float(log_brightness.min()), float(log_brightness.max())
    span = max(hi - lo, 1e-6)
    q = np.round((log_brightness - lo) * (255.0 / span)).astype(np.uint8)
    small = cv2.resize(q, (small_w, small_h), interpolation=cv2.INTER_AREA)
    k = max(3, int(ILLUMINATION_KERNEL_FRAC * small_w) | 1)
    field = cv2.resize(cv2.medianBlur(small, k), (w, h), interpolation=cv2.INTER_LINEAR)
    return (field.astype(np.float32) * np.float32(span / 255.0) + np.float32(lo)).astype(np.float32)


def features(rgb: NDArray[np.uint8]) -> NDArray[np.float32]:
    """(H, W, 3) float32 per-pixel features (step 1): chromaticity r, g and the log brightness
    relative to the illumination field (:func:`illumination`; images under 16 px: absolute)."""
    c = rgb.astype(np.float32)
    total = c.sum(axis=2) + np.float32(3.0 * BRIGHTNESS_OFFSET)
    out = np.empty(c.shape, np.float32)
    out[..., 0] = (c[..., 0] + np.float32(BRIGHTNESS_OFFSET)) / total
    out[..., 1] = (c[..., 1] + np.float32(BRIGHTNESS_OFFSET)) / total
    log_b = np.log(total * np.float32(1.0 / 3.0))
    out[..., 2] = log_b - illumination(log_b) if min(c.shape[:2]) >= 16 else log_b
    return out


def _border(h: int, w: int) -> NDArray[np.bool_]:
    band = max(2, round(BORDER_FRACTION * min(h, w)))
    m = np.zeros((h, w), bool)
    m[:band], m[-band:], m[:, :band], m[:, -band:] = True, True, True, True
    return m


def _robust_model(px: NDArray[np.float32], floor: NDArray[np.float32]) -> BackdropModel:
    centre = np.median(px, axis=0)
    spread = np.maximum(1.4826 * np.median(np.abs(px - centre), axis=0), floor)
    return BackdropModel(centre=centre.astype(np.float32), spread=spread.astype(np.float32))


def spread_floor(rgb_sum: float) -> NDArray[np.float32]:
    """Smallest spread of the backdrop model for a backdrop of mean ``R+G+B`` = ``rgb_sum``.

    Chromaticity noise grows as the backdrop darkens: :data:`NOISE_LEVELS` of noise on one channel
    moves ``r`` or ``g`` by about ``NOISE_LEVELS / (R+G+B)``.
    """
    chroma = max(float(SPREAD_FLOOR[0]), NOISE_LEVELS / max(rgb_sum, 1.0))
    return np.array([chroma, chroma, SPREAD_FLOOR[2]], np.float32)


def fit_backdrop(
    feat: NDArray[np.float32], backdrop: Backdrop, floor: NDArray[np.float32] | None = None
) -> BackdropModel:
    """The first backdrop model from the border band of a feature image (step 2 above).

    Args:
        feat: features (:func:`features`).
        backdrop: the backdrop specification.
        floor: smallest spreads (default :data:`SPREAD_FLOOR`; see :func:`spread_floor`).
    """
    floor = SPREAD_FLOOR if floor is None else floor
    h, w = feat.shape[:2]
    px = feat[_border(h, w)]
    if backdrop.rgb is None:
        start = np.median(px, axis=0)
    else:
        start = features(np.array([[backdrop.rgb]], np.uint8))[0, 0]
        start[2] = np.median(px[:, 2])  # the nominal colour says nothing about the exposure
    scale = np.array([1.0, 1.0, LIGHTNESS_WEIGHT], np.float32) / floor
    d = np.linalg.norm((px - start) * scale, axis=1)
    return _robust_model(px[d <= np.median(d)], floor)


def backdrop_distance(feat: NDArray[np.float32], model: BackdropModel) -> NDArray[np.float32]:
    """Per-pixel distance to the backdrop model, in spread units (step 3 above)."""
    return np.linalg.norm(_scaled(feat, model), axis=2).astype(np.float32)


def _kernel(size: int) -> NDArray[np.uint8]:
    return cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (size, size))


def _fill_holes(mask: NDArray[np.uint8]) -> NDArray[np.uint8]:
    h, w = mask.shape
    padded = np.pad(mask, 1)
    flood = padded.copy()
    cv2.floodFill(flood, np.zeros((h + 4, w + 4), np.uint8), (0, 0), 1)
    holes = flood[1:-1, 1:-1] == 0
    out = mask.copy()
    out[holes] = 1
    return out


def _hysteresis(d: NDArray[np.float32], low: float, high: float) -> NDArray[np.uint8]:
    weak = (d > low).astype(np.uint8)
    n, lab_cc = cv2.connectedComponents(weak, connectivity=8)
    strong_ids = np.unique(lab_cc[d > high])
    keep = np.zeros(n, np.uint8)
    keep[strong_ids[strong_ids > 0]] = 1
    return keep[lab_cc]


def _clean(mask: NDArray[np.uint8], opts: AutomaskOptions) -> NDArray[np.uint8]:
    h, w = mask.shape
    k = max(3, (min(h, w) // 160) | 1)
    mask = cv2.morphologyEx(mask, cv2.MORPH_OPEN, _kernel(k))
    mask = cv2.morphologyEx(mask, cv2.MORPH_CLOSE, _kernel(2 * k + 1))
    n, lab_cc, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
    if n <= 1:
        return np.zeros((h, w), np.uint8)
    areas = stats[1:, cv2.CC_STAT_AREA]
    floor = max(opts.keep_ratio * float(areas.max()), opts.min_area_frac * h * w)
    keep = np.zeros(n, np.uint8)
    keep[1:][areas >= floor] = 1
    return _fill_holes(keep[lab_cc])


def _scaled(feat: NDArray[np.float32], model: BackdropModel) -> NDArray[np.float32]:
    """Features relative to the backdrop, per channel in spread units (brightness weighted)."""
    z = (feat - model.centre) / model.spread
    z[..., 2] *= np.where(z[..., 2] > 0, np.float32(LIGHTNESS_WEIGHT), np.float32(DARKER_WEIGHT))
    return z


def _place_edges(mask: NDArray[np.uint8], z: NDArray[np.float32]) -> NDArray[np.uint8]:
    """Step 6: re-decide the pixels near each component's edge by the halfway rule."""
    h, w = mask.shape
    n, lab_cc, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
    out = mask.copy()
    band_k = _kernel(2 * EDGE_BAND_PX + 1)
    inner_k = _kernel(4 * EDGE_BAND_PX + 1)
    for k in range(1, n):
        x, y, bw, bh = stats[k, :4]
        m = EDGE_BAND_PX + 1
        x0, y0, x1, y1 = max(x - m, 0), max(y - m, 0), min(x + bw + m, w), min(y + bh + m, h)
        comp = (lab_cc[y0:y1, x0:x1] == k).astype(np.uint8)
        interior = cv2.erode(comp, inner_k).astype(bool)
        if np.count_nonzero(interior) < 30:
            continue
        zc = z[y0:y1, x0:x1]
        colour = np.median(zc[interior], axis=0)
        norm2 = float(colour @ colour)
        if norm2 < 1e-6:
            continue
        band = cv2.dilate(comp, band_k).astype(bool) & ~cv2.erode(comp, band_k).astype(bool)
        band &= (lab_cc[y0:y1, x0:x1] == 0) | (lab_cc[y0:y1, x0:x1] == k)
        alpha = (zc[band] @ colour) / norm2
        sub = out[y0:y1, x0:x1]
        sub[band] = (alpha > 0.5).astype(np.uint8)
    return out


def body_mask(
    rgb: NDArray[np.uint8], backdrop: Backdrop, options: AutomaskOptions | None = None
) -> tuple[NDArray[np.bool_], BackdropModel]:
    """The foreground (produce body) mask of one frame against its backdrop.

    Args:
        rgb: (H, W, 3) uint8 RGB.
        backdrop: the backdrop specification.
        options: thresholds (defaults: :class:`AutomaskOptions`).

    Returns:
        (H, W) bool mask (holes filled) and the final backdrop model.
    """
    opts = options or AutomaskOptions()
    if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
        raise DatasetError(f"automask: expected (H, W, 3) uint8 RGB, got {rgb.dtype} {rgb.shape}")
    h, w = rgb.shape[:2]
    feat = features(rgb)
    floor = spread_floor(float(rgb[_border(h, w)].astype(np.float32).sum(axis=1).mean()))
    model = fit_backdrop(feat, backdrop, floor)
    first = _clean(_hysteresis(backdrop_distance(feat, model), opts.low, opts.high), opts)
    margin = max(3, min(h, w) // 40)
    outside = cv2.dilate(first, _kernel(2 * margin + 1)) == 0
    if np.count_nonzero(outside) >= 0.1 * h * w:
        model = _robust_model(feat[outside], floor)
    mask = _clean(_hysteresis(backdrop_distance(feat, model), opts.low, opts.high), opts)
    mask = _fill_holes(_place_edges(mask, _scaled(feat, model)))
    return mask.astype(bool), model


def draw_preview(rgb: NDArray[np.uint8], polygons: list[Polygon]) -> NDArray[np.uint8]:
    """An overlay for checking labels: bodies tinted and outlined in cyan, roots outlined in magenta."""
    h, w = rgb.shape[:2]
    out = rgb.copy()
    body = class_mask(polygons, BODY, w, h)
    out[body] = (0.6 * out[body] + 0.4 * np.array([0, 255, 255])).astype(np.uint8)
    thick = max(1, min(h, w) // 240)
    for p in polygons:
        colour = (0, 255, 255) if p.cls == BODY else (255, 0, 255)
        pts = np.round(p.pixels(w, h)).astype(np.int32)
        cv2.polylines(out, [pts], True, colour, thick, lineType=cv2.LINE_AA)
    return out


def automask_folder(
    root: str | Path,
    backdrop: Backdrop,
    options: AutomaskOptions | None = None,
    *,
    previews: bool = True,
    progress: ProgressFn = no_progress,
) -> StepSummary:
    """Label every (non-augmented) frame of a dataset folder with its body polygons.

    Returns:
        Counts ``frames``, ``masks`` (frames with a body), ``bodies`` (polygons), ``roots kept``;
        skipped ``no body found`` and ``augmented copy``.

    Raises:
        DatasetError: the folder has no images, or an image cannot be read.
    """
    root = Path(root)
    items = require_items(root)
    summary = StepSummary("automask", counts={"frames": 0, "masks": 0, "bodies": 0, "roots kept": 0})
    for i, item in enumerate(items, start=1):
        progress(i, len(items), "frames")
        if source_stem(item.stem) != item.stem:
            summary.skip("augmented copy")
            continue
        summary.add("frames")
        rgb = read_rgb(item.image)
        h, w = rgb.shape[:2]
        mask, _ = body_mask(rgb, backdrop, options)
        bodies = [
            Polygon.from_pixels(BODY, xy, w, h)
            for xy in mask_to_polygons(mask, min_area_px=max(20.0, 1e-4 * h * w))
        ]
        roots = [p for p in read_labels(item.label) if p.cls == ROOT]
        summary.add("roots kept", len(roots))
        if not bodies:
            summary.skip("no body found")
        else:
            summary.add("masks")
            summary.add("bodies", len(bodies))
        write_labels(item.label, bodies + roots)
        if previews:
            write_rgb(preview_path_for(root, item.stem), draw_preview(rgb, bodies + roots))
    return summary
