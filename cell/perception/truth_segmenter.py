"""An oracle segmenter that reads the simulator's ground truth (tests and the gt-mask benchmark).

It is not a perception backend for the cell: it needs :class:`~rog_cell.cell.rgbd.FrameTruth`,
which only simulated frames carry. Each produce ``i`` with visible pixels gives a ``body``
instance (its whole silhouette, root included: ``instance_mask == i`` or ``root_mask == i``)
and, when its root is visible, a ``root`` instance (``root_mask == i``), with the produce type.
Optionally the root mask is dilated by a few pixels to imitate a segmenter whose root masks
bleed over the root's edge (onto the body, flying pixels and background).
"""

from __future__ import annotations

import cv2
import numpy as np
from numpy.typing import NDArray

from ..rgbd import FrameTruth, RgbdFrame
from .geometry import PerceptionInputError
from .segmentation import Instance

__all__ = ["TruthSegmenter"]


class TruthSegmenter:
    """Ground-truth instances from a :class:`FrameTruth` (satisfies the ``Segmenter`` Protocol).

    Args:
        truth: the frame's ground truth.
        root_dilate_px: dilate each root mask by this many pixels (3x3 cross steps); 0 = exact.
        score: the score given to every instance, in [0, 1].
    """

    def __init__(self, truth: FrameTruth, *, root_dilate_px: int = 0, score: float = 1.0) -> None:
        if root_dilate_px < 0:
            raise PerceptionInputError(f"root_dilate_px must be >= 0, got {root_dilate_px}")
        if not 0.0 <= score <= 1.0:
            raise PerceptionInputError(f"score must be in [0, 1], got {score}")
        self._truth = truth
        self._dilate = root_dilate_px
        self._score = float(score)

    @classmethod
    def for_frame(cls, frame: RgbdFrame, *, root_dilate_px: int = 0, score: float = 1.0) -> TruthSegmenter:
        """The oracle for a simulated frame; :class:`PerceptionInputError` if it has no truth."""
        if frame.truth is None:
            raise PerceptionInputError("frame has no ground truth (not simulated)")
        return cls(frame.truth, root_dilate_px=root_dilate_px, score=score)

    def segment(self, rgb: NDArray[np.uint8], depth_m: NDArray[np.float32]) -> list[Instance]:
        """Instances of the stored truth; ``rgb`` and ``depth_m`` are only checked for size."""
        inst, root = self._truth.instance_mask, self._truth.root_mask
        if rgb.shape[:2] != inst.shape or depth_m.shape != inst.shape:
            raise PerceptionInputError(
                f"image {rgb.shape[:2]} / depth {depth_m.shape} do not match the truth masks {inst.shape}"
            )
        kernel = cv2.getStructuringElement(cv2.MORPH_CROSS, (3, 3))
        out: list[Instance] = []
        for produce in self._truth.produce:
            i = produce.instance_id
            root_mask = root == i
            body_mask = (inst == i) | root_mask
            if not body_mask.any():
                continue
            out.append(Instance(cls="body", mask=body_mask, score=self._score, produce=produce.kind))
            if root_mask.any():
                if self._dilate:
                    grown = cv2.dilate(root_mask.astype(np.uint8), kernel, iterations=self._dilate)
                    root_mask = grown.astype(bool)
                out.append(Instance(cls="root", mask=root_mask, score=self._score, produce=produce.kind))
        return out
