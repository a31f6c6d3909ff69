"""Read a YOLO-seg dataset (``data.yaml``) back into per-image training masks.

Works for any YOLO segmentation dataset whose classes include ``body`` and ``root`` (names are
matched case-insensitively; ``<produce>_body`` / ``<produce>_root`` count too), e.g. one written
by :mod:`.split` or exported from an annotation tool.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, get_args

import numpy as np
import yaml
from numpy.typing import NDArray

from ...rgbd import ProduceKind
from .errors import DatasetError
from .image_files import read_rgb
from .layout import IMAGE_SUFFIXES
from .polygons import polygons_to_mask, read_labels

__all__ = ["DataSpec", "LabelledImage", "read_data_yaml", "load_split", "split_images"]


@dataclass(frozen=True, slots=True)
class DataSpec:
    """What a ``data.yaml`` says.

    Attributes:
        path: the file itself.
        root: the dataset root (``path:`` key, else the yaml's folder).
        splits: split name → list of image folders or list files (absolute).
        names: class index → name.
        body_classes: indices whose name is ``body`` or ``<x>_body``.
        root_classes: indices whose name is ``root`` or ``<x>_root``.
        produce: the ``produce`` key, when present.
    """

    path: Path
    root: Path
    splits: dict[str, list[Path]]
    names: dict[int, str]
    body_classes: frozenset[int]
    root_classes: frozenset[int]
    produce: ProduceKind | None


@dataclass(frozen=True, slots=True)
class LabelledImage:
    """One image with its masks.

    Attributes:
        name: the image stem.
        rgb: (H, W, 3) uint8 RGB.
        bodies: (H, W) int32 body instance labels (0 none, i = i-th body polygon).
        root: (H, W) bool union of the root polygons.
    """

    name: str
    rgb: NDArray[np.uint8]
    bodies: NDArray[np.int32]
    root: NDArray[np.bool_]


def read_data_yaml(path: str | Path) -> DataSpec:
    """Parse a YOLO ``data.yaml``.

    Raises:
        DatasetError: missing or unreadable file, no ``train`` / ``val``, no ``names``, no body or
            root class, or an unknown ``produce``.
    """
    path = Path(path)
    if not path.is_file():
        raise DatasetError(f"data file not found: {path} (make it with `rog-cell dataset split`)")
    try:
        data: Any = yaml.safe_load(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, yaml.YAMLError) as exc:
        raise DatasetError(f"{path}: not a YAML file ({type(exc).__name__})") from None
    if not isinstance(data, dict):
        raise DatasetError(f"{path}: not a YOLO data.yaml (expected a mapping)")
    root = Path(str(data.get("path") or path.parent))
    if not root.is_absolute():
        root = (path.parent / root).resolve()
    splits: dict[str, list[Path]] = {}
    for split in ("train", "val"):
        v = data.get(split)
        if v is None:
            raise DatasetError(f"{path}: no {split!r} entry")
        entries = v if isinstance(v, list) else [v]
        splits[split] = [(root / str(e)) if not Path(str(e)).is_absolute() else Path(str(e)) for e in entries]
    raw = data.get("names")
    if isinstance(raw, list):
        names = {i: str(n) for i, n in enumerate(raw)}
    elif isinstance(raw, dict):
        names = {int(k): str(n) for k, n in raw.items()}
    else:
        raise DatasetError(f"{path}: no class 'names'")
    roles = {i: n.strip().lower().rpartition("_")[2] for i, n in names.items()}
    body = frozenset(i for i, r in roles.items() if r == "body")
    roots = frozenset(i for i, r in roles.items() if r == "root")
    if not body or not roots:
        raise DatasetError(f"{path}: classes {names} need a 'body' and a 'root' class")
    produce = data.get("produce")
    if produce is not None and produce not in get_args(ProduceKind):
        raise DatasetError(f"{path}: produce must be one of {get_args(ProduceKind)}, got {produce!r}")
    return DataSpec(path, root, splits, names, body, roots, produce)


def split_images(spec: DataSpec, split: str) -> list[Path]:
    """Image files of a split (folders are listed; ``.txt`` files list image paths)."""
    out: list[Path] = []
    for entry in spec.splits[split]:
        if entry.is_dir():
            out += sorted(p for p in entry.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
        elif entry.is_file() and entry.suffix == ".txt":
            for line in entry.read_text(encoding="utf-8").splitlines():
                if line.strip():
                    p = Path(line.strip())
                    out.append(p if p.is_absolute() else spec.root / p)
        else:
            raise DatasetError(f"{spec.path}: {split} entry {entry} is neither a folder nor a list file")
    return out


def _label_for(image: Path) -> Path:
    parts = list(image.parts)
    idx = len(parts) - 1 - parts[::-1].index("images") if "images" in parts else None
    if idx is None:
        return image.with_suffix(".txt")
    parts[idx] = "labels"
    return Path(*parts).with_suffix(".txt")


def load_split(spec: DataSpec, split: str) -> list[LabelledImage]:
    """All images of ``split`` with their body instances and root masks.

    Raises:
        DatasetError: an empty split, an unreadable image, or a malformed label.
    """
    images = split_images(spec, split)
    if not images:
        raise DatasetError(f"{spec.path}: the {split!r} split has no images")
    n_classes = max(spec.names) + 1
    out = []
    for image in images:
        rgb = read_rgb(image)
        h, w = rgb.shape[:2]
        polys = read_labels(_label_for(image), n_classes=n_classes)
        bodies = np.zeros((h, w), np.int32)
        k = 0
        for p in sorted((p for p in polys if p.cls in spec.body_classes), key=lambda p: -len(p.xy)):
            k += 1
            bodies[polygons_to_mask([p.pixels(w, h)], (h, w)) & (bodies == 0)] = k
        root = polygons_to_mask([p.pixels(w, h) for p in polys if p.cls in spec.root_classes], (h, w))
        out.append(LabelledImage(name=image.stem, rgb=rgb, bodies=bodies, root=root))
    return out
