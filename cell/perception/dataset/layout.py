"""The dataset folder layout (YOLO segmentation layout) and how its files are found.

A dataset folder ``DIR`` holds::

    DIR/images/<stem>.png          frames (after ``split``: DIR/images/train/…, DIR/images/val/…)
    DIR/labels/<stem>.txt          YOLO-seg labels, one polygon a line (same sub-folder as the image)
    DIR/previews/<stem>.jpg        overlay previews for checking (never trained on)
    DIR/data.yaml                  written by ``split``

A label file sits where the image's path has ``labels`` instead of ``images`` and ``.txt`` instead
of the image suffix (the rule Ultralytics uses). Augmented copies are named
``<source stem>_aug<k>``; :func:`source_stem` recovers the source so a split never separates a frame
from its copies.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

from .errors import DatasetError

__all__ = [
    "CLASS_NAMES",
    "BODY",
    "ROOT",
    "IMAGE_SUFFIXES",
    "SPLITS",
    "DatasetItem",
    "label_path_for",
    "preview_path_for",
    "find_items",
    "require_items",
    "source_stem",
    "augmented_stem",
]

CLASS_NAMES: tuple[str, ...] = ("body", "root")
"""YOLO class index → name."""
BODY = 0
"""Class index of a produce body polygon (its root region included)."""
ROOT = 1
"""Class index of a root polygon."""
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp")
SPLITS = ("train", "val")
_AUG_RE = re.compile(r"^(?P<src>.+)_aug\d+$")


@dataclass(frozen=True, slots=True)
class DatasetItem:
    """One image of a dataset folder.

    Attributes:
        image: the image file.
        label: its label file (may not exist yet).
        split: ``"train"``, ``"val"`` or ``""`` (not split yet).
    """

    image: Path
    label: Path
    split: str

    @property
    def stem(self) -> str:
        return self.image.stem


def label_path_for(root: Path, image: Path) -> Path:
    """The label file of ``image`` (inside ``root/images``): ``root/labels/<same sub-path>.txt``."""
    rel = image.relative_to(root / "images")
    return (root / "labels" / rel).with_suffix(".txt")


def preview_path_for(root: Path, stem: str) -> Path:
    """The overlay preview of the image ``stem``."""
    return root / "previews" / f"{stem}.jpg"


def find_items(root: str | Path) -> list[DatasetItem]:
    """All images of a dataset folder, flat or split, sorted by stem.

    Raises:
        DatasetError: ``root`` is not a folder, or two images share a stem.
    """
    root = Path(root)
    if not root.is_dir():
        raise DatasetError(f"not a dataset folder: {root}")
    images_dir = root / "images"
    items: list[DatasetItem] = []
    if images_dir.is_dir():
        candidates = [p for p in images_dir.iterdir() if p.is_file()]
        for split in SPLITS:
            sub = images_dir / split
            if sub.is_dir():
                candidates += [p for p in sub.iterdir() if p.is_file()]
        for p in candidates:
            if p.suffix.lower() in IMAGE_SUFFIXES:
                split = p.parent.name if p.parent != images_dir else ""
                items.append(DatasetItem(image=p, label=label_path_for(root, p), split=split))
    items.sort(key=lambda it: it.stem)
    for a, b in zip(items, items[1:], strict=False):
        if a.stem == b.stem:
            raise DatasetError(f"{root}: two images named {a.stem!r} ({a.image} and {b.image})")
    return items


def require_items(root: str | Path) -> list[DatasetItem]:
    """:func:`find_items`, but an empty folder is an error.

    Raises:
        DatasetError: no images under ``root/images``.
    """
    items = find_items(root)
    if not items:
        raise DatasetError(f"no images in {Path(root) / 'images'} (run `rog-cell dataset extract` first)")
    return items


def source_stem(stem: str) -> str:
    """The stem of the frame an image was made from (itself unless it is an augmented copy)."""
    m = _AUG_RE.match(stem)
    return m.group("src") if m else stem


def augmented_stem(stem: str, k: int) -> str:
    """Name of the ``k``-th augmented copy of ``stem``."""
    return f"{stem}_aug{k:02d}"
