"""``dataset extract``: frames from a video file, skipping near-duplicates and blurred frames.

Sampling: every ``every``-th frame, or ``fps`` frames per second of video time (from the file's
frame rate), or every frame. Each sampled frame is then

* **blurred** when its sharpness (variance of the Laplacian of the grey image) is below
  ``blur_ratio`` × the median sharpness of the last :data:`SHARPNESS_WINDOW` sampled frames
  (relative, so it works for any scene and camera), or below ``min_sharpness``;
* a **near-duplicate** when, on a 160-pixel-wide grey thumbnail, fewer than ``min_change`` of the
  pixels differ by more than :data:`CHANGE_LEVEL` grey levels from the last frame kept.

Kept frames are written as ``DIR/images/<video stem>_<frame index>.png`` (the index is the frame's
position in the video, from 0).
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from numpy.typing import NDArray

from .errors import DatasetError
from .image_files import write_rgb
from .progress import ProgressFn, StepSummary, no_progress

__all__ = ["ExtractOptions", "extract_frames", "sharpness", "thumbnail", "changed_fraction"]

SHARPNESS_WINDOW = 25
"""Sampled frames in the running median of sharpness."""
CHANGE_LEVEL = 10.0
"""Grey-level difference (0..255) that counts a thumbnail pixel as changed."""
THUMB_WIDTH = 160


@dataclass(frozen=True, slots=True)
class ExtractOptions:
    """How frames are sampled and filtered.

    Attributes:
        every: keep every N-th frame (None: see ``fps``).
        fps: sample this many frames per second of video (None and ``every`` None: every frame).
        blur_ratio: a frame is blurred below this fraction of the recent median sharpness.
        min_sharpness: absolute sharpness floor (Laplacian variance, grey levels²); 0 = off.
        min_change: fraction of thumbnail pixels that must change for a frame to be new.
        max_frames: stop after writing this many frames (None: no limit).
    """

    every: int | None = None
    fps: float | None = None
    blur_ratio: float = 0.5
    min_sharpness: float = 0.0
    min_change: float = 0.002
    max_frames: int | None = None

    def __post_init__(self) -> None:
        if self.every is not None and self.fps is not None:
            raise DatasetError("give --every or --fps, not both")
        if self.every is not None and self.every < 1:
            raise DatasetError(f"--every must be >= 1, got {self.every}")
        if self.fps is not None and not self.fps > 0:
            raise DatasetError(f"--fps must be > 0, got {self.fps}")
        if not 0.0 <= self.blur_ratio < 1.0:
            raise DatasetError(f"blur ratio must be in [0, 1), got {self.blur_ratio}")
        if not 0.0 <= self.min_change < 1.0:
            raise DatasetError(f"min change must be in [0, 1), got {self.min_change}")


def sharpness(grey: NDArray[np.uint8]) -> float:
    """Variance of the Laplacian of a grey image (grey levels²): low for blurred frames."""
    return float(cv2.Laplacian(grey, cv2.CV_32F, ksize=3).var())


def thumbnail(grey: NDArray[np.uint8]) -> NDArray[np.float32]:
    """A 160-pixel-wide float32 grey thumbnail (area averaging)."""
    h, w = grey.shape
    th = max(1, round(h * THUMB_WIDTH / w))
    return cv2.resize(grey, (THUMB_WIDTH, th), interpolation=cv2.INTER_AREA).astype(np.float32)


def changed_fraction(a: NDArray[np.float32], b: NDArray[np.float32]) -> float:
    """Fraction of thumbnail pixels differing by more than :data:`CHANGE_LEVEL` grey levels."""
    return float(np.mean(np.abs(a - b) > CHANGE_LEVEL))


def _open(video: Path) -> cv2.VideoCapture:
    if not video.is_file():
        raise DatasetError(f"video not found: {video}")
    cap = cv2.VideoCapture(str(video))
    if not cap.isOpened():
        raise DatasetError(f"cannot read video {video} (not a video file OpenCV can decode)")
    return cap


def extract_frames(
    video: str | Path,
    out: str | Path,
    options: ExtractOptions | None = None,
    *,
    progress: ProgressFn = no_progress,
) -> StepSummary:
    """Extract frames of ``video`` into the dataset folder ``out``.

    Returns:
        Counts ``frames read``, ``sampled``, ``written``; skipped ``blurred`` / ``near-duplicate``.

    Raises:
        DatasetError: missing or undecodable video, a video with no frames, ``--fps`` on a video
            without a frame rate, or bad options.
    """
    opts = options or ExtractOptions()
    video, out = Path(video), Path(out)
    cap = _open(video)
    try:
        total = int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) or None
        step = 1.0
        if opts.every is not None:
            step = float(opts.every)
        elif opts.fps is not None:
            video_fps = float(cap.get(cv2.CAP_PROP_FPS))
            if not video_fps > 0:
                raise DatasetError(f"{video}: the file has no frame rate; use --every instead of --fps")
            step = max(1.0, video_fps / opts.fps)
        summary = StepSummary("extract", counts={"frames read": 0, "sampled": 0, "written": 0})
        recent: deque[float] = deque(maxlen=SHARPNESS_WINDOW)
        last_thumb: NDArray[np.float32] | None = None
        next_sample = 0.0
        index = -1
        images = out / "images"
        while True:
            ok, bgr = cap.read()
            if not ok or bgr is None:
                break
            index += 1
            summary.add("frames read")
            progress(index + 1, total, "frames")
            if index + 1e-9 < next_sample:
                continue
            next_sample += step
            summary.add("sampled")
            grey = cv2.cvtColor(bgr, cv2.COLOR_BGR2GRAY)
            s = sharpness(grey)
            recent.append(s)
            if s < opts.min_sharpness or (
                len(recent) >= 3 and s < opts.blur_ratio * float(np.median(recent))
            ):
                summary.skip("blurred")
                continue
            thumb = thumbnail(grey)
            if last_thumb is not None and changed_fraction(thumb, last_thumb) < opts.min_change:
                summary.skip("near-duplicate")
                continue
            last_thumb = thumb
            write_rgb(images / f"{video.stem}_{index:06d}.png", np.ascontiguousarray(bgr[:, :, ::-1]))
            summary.add("written")
            if opts.max_frames is not None and summary.counts["written"] >= opts.max_frames:
                summary.notes.append(f"stopped after --max-frames {opts.max_frames}")
                break
    finally:
        cap.release()
    if summary.counts["frames read"] == 0:
        raise DatasetError(f"cannot read video {video} (no decodable frames)")
    return summary
