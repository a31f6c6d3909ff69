"""Built-in segmenter training samples from a YOLO-seg dataset (RGB only: no depth).

Video frames have no depth, so every sample's depth channels are *absent*: relative depth 0 and
valid fraction 0, exactly what :func:`~rog_cell.cell.perception.builtin_segmenter.make_input`
builds from an all-invalid depth image. A network fine-tuned on such samples is saved with
``depth_input: "absent"`` in its metadata, and the built-in segmenter then feeds it absent depth at
run time too (the camera's depth is still used for the root geometry), so training and use see the
same input. The shipped weights were trained with depth and do *not* tolerate its absence (on 20
held-out renders: root IoU 0.91 with depth, 0.13 with depth zeroed; body 0.97 vs 0.77): an
RGB-only fine-tune has to relearn from colour alone, which it does in a few epochs (README).

Frames are letterboxed to the network input (scaled to fit, padded with the median border colour,
i.e. more backdrop) so their aspect ratio is kept. Targets: body and root area fractions at the
network resolution, the produce type (one per dataset, ``produce`` in ``data.yaml``) and the
instance-normalised distance map for ``core``, as for rendered scenes.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING

import cv2
import numpy as np
from numpy.typing import NDArray

from ...rgbd import ProduceKind
from .loader import LabelledImage

if TYPE_CHECKING:
    from ..training import Sample

__all__ = ["DEPTH_ABSENT", "letterbox_to", "sample_from_image", "samples_from_images"]

DEPTH_ABSENT = "absent"
"""Checkpoint metadata value of ``depth_input`` for networks trained without depth."""


def letterbox_to(
    rgb: NDArray[np.uint8], bodies: NDArray[np.int32], root: NDArray[np.bool_], size: tuple[int, int]
) -> tuple[NDArray[np.uint8], NDArray[np.int32], NDArray[np.bool_], float]:
    """Scale an image and its masks to fit ``size`` (``(width, height)``) and pad to it.

    The image is area-averaged and padded with its median border colour; masks are resized with
    nearest neighbour and padded with 0. Returns the three padded arrays and the scale factor.
    """
    w, h = size
    H, W = rgb.shape[:2]
    s = min(w / W, h / H)
    nw, nh = max(1, round(W * s)), max(1, round(H * s))
    x0, y0 = (w - nw) // 2, (h - nh) // 2
    border = np.concatenate([rgb[0], rgb[-1], rgb[:, 0], rgb[:, -1]])
    fill = np.median(border, axis=0).astype(np.uint8)
    out_rgb = np.empty((h, w, 3), np.uint8)
    out_rgb[:] = fill
    out_rgb[y0 : y0 + nh, x0 : x0 + nw] = cv2.resize(rgb, (nw, nh), interpolation=cv2.INTER_AREA)
    out_b = np.zeros((h, w), np.int32)
    out_b[y0 : y0 + nh, x0 : x0 + nw] = cv2.resize(bodies, (nw, nh), interpolation=cv2.INTER_NEAREST)
    out_r = np.zeros((h, w), bool)
    out_r[y0 : y0 + nh, x0 : x0 + nw] = cv2.resize(
        root.astype(np.uint8), (nw, nh), interpolation=cv2.INTER_NEAREST
    ).astype(bool)
    return out_rgb, out_b, out_r, s


def sample_from_image(image: LabelledImage, *, produce: ProduceKind, size: tuple[int, int]) -> Sample:
    """One training :class:`~rog_cell.cell.perception.training.Sample` (depth absent) at ``size``.

    Targets are computed at twice the network resolution and area-averaged down, so mask edges
    are learned to sub-pixel precision, as for rendered scenes.
    """
    from ..builtin_segmenter import make_input
    from ..training import Sample, core_map  # noqa: F811 (torch only when samples are made)

    w, h = size
    rgb2, bodies2, root2, _ = letterbox_to(image.rgb, image.bodies, image.root, (2 * w, 2 * h))
    x = make_input(rgb2, np.zeros(rgb2.shape[:2], np.float32), size)
    body = cv2.resize((bodies2 > 0).astype(np.float32), (w, h), interpolation=cv2.INTER_AREA)
    root = cv2.resize(root2.astype(np.float32), (w, h), interpolation=cv2.INTER_AREA)
    onion = (body > 1e-3).astype(np.float32) * (1.0 if produce == "onion" else 0.0)
    labels = cv2.resize(bodies2, (w, h), interpolation=cv2.INTER_NEAREST)
    f16 = np.float16
    return Sample(
        x=x.astype(f16),
        body=body.astype(f16),
        root=root.astype(f16),
        onion=onion.astype(f16),
        core=core_map(labels).astype(f16),
    )


def samples_from_images(
    images: Sequence[LabelledImage], *, produce: ProduceKind, size: tuple[int, int]
) -> list[Sample]:
    """:func:`sample_from_image` for each image, in order."""
    return [sample_from_image(im, produce=produce, size=size) for im in images]
