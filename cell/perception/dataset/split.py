"""``dataset split``: a train/val split and ``data.yaml`` in the YOLO layout.

Images move to ``DIR/images/train`` or ``DIR/images/val`` and their labels to the matching
``DIR/labels/...`` folder (the layout Ultralytics expects), previews stay. The split is made per
*source frame*: a frame and its augmented copies always land on the same side, so validation
never sees a copy of a training frame. Rerunning re-splits everything (any earlier split is
undone first), deterministically for a given ``seed``.

``data.yaml``::

    path: /abs/DIR          # dataset root
    train: images/train
    val: images/val
    nc: 2
    names: {0: body, 1: root}
    produce: tomato         # optional: the produce type, for the built-in segmenter
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import yaml

from ...rgbd import ProduceKind
from .errors import DatasetError
from .layout import CLASS_NAMES, DatasetItem, label_path_for, require_items, source_stem
from .polygons import read_labels
from .progress import ProgressFn, StepSummary, no_progress

__all__ = ["split_dataset", "write_data_yaml", "DATA_YAML"]

DATA_YAML = "data.yaml"


def write_data_yaml(root: Path, *, produce: ProduceKind | None = None) -> Path:
    """Write ``root/data.yaml`` (absolute ``path``, class names, optional produce) and return it."""
    data: dict[str, object] = {
        "path": str(root.resolve()),
        "train": "images/train",
        "val": "images/val",
        "nc": len(CLASS_NAMES),
        "names": dict(enumerate(CLASS_NAMES)),
    }
    if produce is not None:
        data["produce"] = produce
    path = root / DATA_YAML
    path.write_text(yaml.safe_dump(data, sort_keys=False), encoding="utf-8")
    return path


def _move(root: Path, item: DatasetItem, split: str) -> None:
    dest = root / "images" / split / item.image.name
    if dest == item.image:
        return
    dest.parent.mkdir(parents=True, exist_ok=True)
    item.image.replace(dest)
    if item.label.is_file():
        label_dest = label_path_for(root, dest)
        label_dest.parent.mkdir(parents=True, exist_ok=True)
        item.label.replace(label_dest)


def split_dataset(
    root: str | Path,
    *,
    val: float = 0.2,
    seed: int = 0,
    produce: ProduceKind | None = None,
    progress: ProgressFn = no_progress,
) -> StepSummary:
    """Split a dataset folder into train and val and write ``data.yaml``.

    Args:
        root: the dataset folder.
        val: fraction of source frames for validation, in (0, 1); at least one source frame goes to
            each side when there are two or more.
        seed: shuffle seed.
        produce: recorded in ``data.yaml`` for the built-in segmenter (``tomato`` or ``onion``).

    Returns:
        Counts ``train images``, ``val images``, ``source frames``, ``bodies``, ``roots``;
        skipped ``no labels`` (images kept as background images, counted).

    Raises:
        DatasetError: ``val`` outside (0, 1), no images, or fewer than two source frames.
    """
    if not 0.0 < val < 1.0:
        raise DatasetError(f"--val must be in (0, 1), got {val}")
    root = Path(root)
    items = require_items(root)
    # Label files whose image is gone would be silently ignored by every trainer: refuse them.
    images = {label_path_for(root, it.image).resolve() for it in items}
    labels_dir = root / "labels"
    if labels_dir.is_dir():
        for lab in sorted(labels_dir.rglob("*.txt")):
            if lab.resolve() not in images:
                raise DatasetError(f"label file {lab} has no image (expected it under {root / 'images'})")
    groups: dict[str, list[DatasetItem]] = {}
    for it in items:
        groups.setdefault(source_stem(it.stem), []).append(it)
    keys = sorted(groups)
    if len(keys) < 2:
        raise DatasetError(f"{root}: need at least 2 source frames to split, found {len(keys)}")
    rng = np.random.default_rng(seed)
    order = [keys[i] for i in rng.permutation(len(keys))]
    n_val = min(max(1, round(val * len(keys))), len(keys) - 1)
    val_keys = set(order[:n_val])
    summary = StepSummary(
        "split",
        counts={"train images": 0, "val images": 0, "source frames": len(keys), "bodies": 0, "roots": 0},
    )
    for i, key in enumerate(keys, start=1):
        progress(i, len(keys), "source frames")
        split = "val" if key in val_keys else "train"
        for it in groups[key]:
            polys = read_labels(it.label)
            if not polys:
                summary.skip("no labels (kept as background)")
            summary.add("bodies", sum(p.cls == 0 for p in polys))
            summary.add("roots", sum(p.cls == 1 for p in polys))
            _move(root, it, split)
            summary.add(f"{split} images")
    path = write_data_yaml(root, produce=produce)
    summary.notes.append(f"wrote {path}")
    return summary
