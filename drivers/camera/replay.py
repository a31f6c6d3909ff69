"""A replay camera: a folder of recorded RGB-D frames played back as a cell ``Camera``.

Folder layout (written by :class:`FrameRecorder` and ``rog-cell record``):

* ``intrinsics.json`` — ``{fx, fy, cx, cy, width, height}`` (pixels), shared by every frame;
* ``index.json`` — ``{"version": 1, "depth_scale_m": s, "frames": [{"file", "captured_at",
  "T_base_ca"}]}``; ``T_base_ca`` is the camera pose in ``base`` at capture (4x4, metres) or
  ``null`` when the recorder did not know it;
* ``frame_NNNNNN.npz`` — ``rgb`` (H, W, 3) uint8 and ``depth`` (H, W) uint16 raw units.

Each :meth:`ReplayCamera.capture` returns the next frame with ``captured_at`` re-stamped to the
replay clock (so "fresh after this call" holds); the recorded stamp stays in the index.
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from rog_cell.cell.devices import CameraFault
from rog_cell.cell.rgbd import FrameError, Intrinsics, RgbdFrame

__all__ = ["INDEX_FILE", "INTRINSICS_FILE", "FrameRecorder", "ReplayCamera"]

INDEX_FILE = "index.json"
INTRINSICS_FILE = "intrinsics.json"


def _atomic_write(path: Path, text: str) -> None:
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(text, encoding="utf-8")
    os.replace(tmp, path)


class FrameRecorder:
    """Writes frames into a replay folder; the index is rewritten atomically after each frame."""

    def __init__(self, folder: str | os.PathLike[str]) -> None:
        self.folder = Path(folder)
        self.folder.mkdir(parents=True, exist_ok=True)
        self._entries: list[dict[str, Any]] = []
        self._intrinsics: Intrinsics | None = None
        self._scale: float | None = None

    def add(self, frame: RgbdFrame) -> Path:
        """Store ``frame``; every frame must share the first one's intrinsics and depth scale."""
        if self._intrinsics is None:
            self._intrinsics, self._scale = frame.intrinsics, frame.depth_scale_m
            _atomic_write(self.folder / INTRINSICS_FILE, json.dumps(frame.intrinsics.to_json(), indent=2))
        elif frame.intrinsics != self._intrinsics or frame.depth_scale_m != self._scale:
            raise FrameError("a recording needs one set of intrinsics and one depth scale")
        name = f"frame_{len(self._entries):06d}.npz"
        np.savez_compressed(self.folder / name, rgb=frame.rgb, depth=frame.depth)
        pose = None if frame.T_base_ca is None else np.asarray(frame.T_base_ca, dtype=float).tolist()
        self._entries.append({"file": name, "captured_at": float(frame.captured_at), "T_base_ca": pose})
        index = {"version": 1, "depth_scale_m": self._scale, "frames": self._entries}
        _atomic_write(self.folder / INDEX_FILE, json.dumps(index, indent=1))
        return self.folder / name

    @property
    def count(self) -> int:
        return len(self._entries)


class ReplayCamera:
    """Plays a recorded folder; satisfies :class:`~rog_cell.cell.devices.Camera`.

    Args:
        folder: the recording.
        loop: start again after the last frame (else :class:`CameraFault` at the end).
        clock: monotonic clock for the re-stamped ``captured_at``, s.

    Raises:
        CameraFault: the folder is missing, malformed or empty.
    """

    def __init__(
        self,
        folder: str | os.PathLike[str],
        *,
        loop: bool = True,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.folder = Path(folder)
        try:
            self._intrinsics = Intrinsics.from_json_file(self.folder / INTRINSICS_FILE)
            index = json.loads((self.folder / INDEX_FILE).read_text(encoding="utf-8"))
            self._scale = float(index["depth_scale_m"])
            self._entries: list[dict[str, Any]] = list(index["frames"])
        except (OSError, FrameError, KeyError, TypeError, ValueError) as exc:
            raise CameraFault(f"replay camera: cannot read {self.folder} ({exc})", device="camera") from None
        if not self._entries:
            raise CameraFault(f"replay camera: {self.folder} holds no frames", device="camera")
        self._loop = loop
        self._clock = clock
        self._next = 0
        self._latest: RgbdFrame | None = None
        self._closed = False

    @property
    def intrinsics(self) -> Intrinsics:
        return self._intrinsics

    def __len__(self) -> int:
        return len(self._entries)

    def _load(self, entry: dict[str, Any]) -> RgbdFrame:
        try:
            with np.load(self.folder / entry["file"]) as data:
                rgb, depth = data["rgb"], data["depth"]
            pose = entry.get("T_base_ca")
            return RgbdFrame(
                rgb=rgb,
                depth=depth,
                depth_scale_m=self._scale,
                intrinsics=self._intrinsics,
                captured_at=self._clock(),
                T_base_ca=None if pose is None else np.asarray(pose, dtype=np.float64),
            )
        except (OSError, KeyError, ValueError, FrameError) as exc:
            raise CameraFault(
                f"replay camera: bad frame {entry.get('file')} ({exc})", device="camera"
            ) from None

    async def capture(self, *, timeout_s: float = 1.0) -> RgbdFrame:
        """The next recorded frame (wrapping when ``loop``)."""
        if self._closed:
            raise CameraFault("replay camera is closed", device="camera")
        if self._next >= len(self._entries):
            if not self._loop:
                raise CameraFault("replay camera: end of the recording", device="camera")
            self._next = 0
        frame = self._load(self._entries[self._next])
        self._next += 1
        self._latest = frame
        return frame

    def latest(self, max_age_s: float) -> RgbdFrame | None:
        frame = self._latest
        if frame is None or self._clock() - frame.captured_at > max_age_s:
            return None
        return frame

    async def close(self) -> None:
        self._closed = True
        self._latest = None
