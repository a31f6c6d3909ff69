"""The segmentation interface: one call from an aligned RGB-D image to produce instances.

Two instance classes, as in the paper: a produce **body** (the whole visible silhouette of one
tomato or onion, its root region included) and a **root** (stem scar / calyx / root plate).
Backends are chosen in config (``perception.segmenter.backend``):

* ``builtin`` — the small pure-torch model shipped with the project
  (:mod:`rog_cell.cell.perception.builtin_segmenter`);
* ``onnx`` — an exported YOLO-seg model on onnxruntime (:mod:`rog_cell.cell.perception.onnx_segmenter`,
  extra ``onnx``).

Backend modules are imported only when selected.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal, Protocol, runtime_checkable

import numpy as np
from numpy.typing import NDArray

from ..config import SegmenterConfig
from ..rgbd import ProduceKind

__all__ = ["InstanceClass", "Instance", "Segmenter", "make_segmenter"]

InstanceClass = Literal["body", "root"]


@dataclass(frozen=True, slots=True)
class Instance:
    """One segmented instance.

    Attributes:
        cls: ``"body"`` or ``"root"``.
        mask: (H, W) bool at the resolution of the image passed to ``segment``.
        score: confidence in [0, 1].
        produce: the produce type of a body (``None`` when the backend cannot tell, and for roots
            unless the backend classifies them).
        box: a half-open pixel box ``(y0, y1, x0, x1)`` that holds every pixel of ``mask`` (not
            necessarily the tightest), when the backend knows one; ``None``: unknown. It saves
            the pipeline scanning full-frame masks, and it is trusted: a box that misses pixels
            makes the pipeline miss them.
    """

    cls: InstanceClass
    mask: NDArray[np.bool_]
    score: float
    produce: ProduceKind | None = None
    box: tuple[int, int, int, int] | None = None

    @property
    def area_px(self) -> int:
        """Pixels in the mask (counted in ``box`` when there is one)."""
        if self.box is None:
            return int(np.count_nonzero(self.mask))
        y0, y1, x0, x1 = self.box
        return int(np.count_nonzero(self.mask[y0:y1, x0:x1]))


@runtime_checkable
class Segmenter(Protocol):
    """Anything that turns an aligned RGB-D image into instances."""

    def segment(self, rgb: NDArray[np.uint8], depth_m: NDArray[np.float32]) -> list[Instance]:
        """Segment one frame.

        Args:
            rgb: (H, W, 3) uint8, RGB order.
            depth_m: (H, W) float32 depth in metres, 0 where invalid; same size as ``rgb``.

        Returns:
            Body and root instances, any order; masks are (H, W) bool.
        """
        ...


def make_segmenter(cfg: SegmenterConfig, *, base_dir: str = "") -> Segmenter:
    """Build the configured backend (imports its module only now).

    Args:
        cfg: the ``perception.segmenter`` section.
        base_dir: folder that a relative ``cfg.weights`` path is resolved against.
    """
    if cfg.backend == "builtin":
        from .builtin_segmenter import BuiltinSegmenter

        return BuiltinSegmenter.from_config(cfg, base_dir=base_dir)
    if cfg.backend == "onnx":
        from .onnx_segmenter import OnnxSegmenter

        return OnnxSegmenter.from_config(cfg, base_dir=base_dir)
    if cfg.backend == "truth":
        raise ValueError("the 'truth' backend needs each frame's ground truth; use TruthSegmenter.for_frame")
    raise ValueError(f"unknown segmenter backend {cfg.backend!r}")  # pragma: no cover - Literal-checked
