"""``dataset import-roots``: hand-drawn root polygons from annotation tools, merged as class ``root``.

Formats (matched to dataset images by file stem):

* ``labelme`` — one JSON per image: ``shapes`` with ``label`` and ``points`` (polygon, rectangle
  or circle shapes), ``imagePath``, ``imageWidth``, ``imageHeight``;
* ``coco`` — one JSON: ``images`` (``id``, ``file_name``, ``width``, ``height``), ``categories``
  (``id``, ``name``) and ``annotations`` (``image_id``, ``category_id``, ``segmentation`` as
  polygons, uncompressed RLE or compressed RLE);
* ``yolo`` — one ``.txt`` per image in YOLO-seg format; the class index of the roots comes from
  ``--class`` (an integer, or a name looked up in a ``classes.txt``, ``obj.names`` or
  ``data.yaml`` beside the files).

Annotations drawn on an image of another size are scaled to the dataset image. An image's
existing root polygons are replaced by the imported ones; its body polygons are kept. An
annotation for an image the dataset does not have is an error (nothing is written).
"""

from __future__ import annotations

import json
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
import yaml
from numpy.typing import NDArray

from .errors import DatasetError
from .image_files import image_size
from .layout import BODY, ROOT, require_items
from .polygons import Polygon, class_mask, mask_to_polygons, parse_label_line, read_labels, write_labels
from .progress import ProgressFn, StepSummary, no_progress

__all__ = [
    "RootFormat",
    "RootAnnotations",
    "read_labelme",
    "read_coco",
    "read_yolo",
    "decode_coco_rle",
    "import_roots",
]

RootFormat = Literal["labelme", "coco", "yolo"]
ROOT_OUTSIDE_BODY_FRACTION = 0.5
"""A root with less than this fraction of its area on a body is reported."""


@dataclass(slots=True)
class RootAnnotations:
    """Root polygons per image stem, in the pixels of the image they were drawn on.

    Attributes:
        polygons: stem → list of (N, 2) pixel polygons.
        sizes: stem → ``(width, height)`` of the annotated image, when the file says.
        sources: stem → the annotation file it came from.
    """

    polygons: dict[str, list[NDArray[np.float64]]] = field(default_factory=dict)
    sizes: dict[str, tuple[int, int]] = field(default_factory=dict)
    sources: dict[str, str] = field(default_factory=dict)

    def add(self, stem: str, xy: NDArray[np.float64], source: str, size: tuple[int, int] | None) -> None:
        self.polygons.setdefault(stem, []).append(xy)
        self.sources.setdefault(stem, source)
        if size is not None:
            self.sizes[stem] = size

    def touch(self, stem: str, source: str, size: tuple[int, int] | None) -> None:
        """Note an annotated image (even one with no root drawn)."""
        self.polygons.setdefault(stem, [])
        self.sources.setdefault(stem, source)
        if size is not None:
            self.sizes[stem] = size


def _load_json(path: Path) -> Any:
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise DatasetError(f"annotation file not found: {path}") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise DatasetError(f"{path}: not a JSON file ({exc})") from None


def _expand(files: Iterable[str | Path], suffix: str) -> list[Path]:
    out: list[Path] = []
    for f in files:
        p = Path(f)
        if p.is_dir():
            out += sorted(q for q in p.iterdir() if q.suffix.lower() == suffix)
        elif p.is_file():
            out.append(p)
        else:
            raise DatasetError(f"annotation file not found: {p}")
    if not out:
        raise DatasetError(f"no {suffix} annotation files in {', '.join(str(f) for f in files)}")
    return out


def read_labelme(files: Iterable[str | Path], *, label: str = "root") -> RootAnnotations:
    """Root polygons (shapes labelled ``label``, case-insensitive) from labelme JSON files or folders.

    Raises:
        DatasetError: unreadable file or a malformed shape.
    """
    out = RootAnnotations()
    for path in _expand(files, ".json"):
        data = _load_json(path)
        if not isinstance(data, dict) or "shapes" not in data:
            raise DatasetError(f"{path}: not a labelme file (no 'shapes')")
        stem = Path(str(data.get("imagePath") or path.name)).stem
        size = None
        if data.get("imageWidth") and data.get("imageHeight"):
            size = (int(data["imageWidth"]), int(data["imageHeight"]))
        out.touch(stem, str(path), size)
        for i, shape in enumerate(data["shapes"]):
            if str(shape.get("label", "")).strip().lower() != label.lower():
                continue
            try:
                pts = np.asarray(shape["points"], np.float64).reshape(-1, 2)
            except (KeyError, ValueError, TypeError):
                raise DatasetError(f"{path}: shape {i} has no valid 'points'") from None
            kind = shape.get("shape_type") or "polygon"
            if kind == "rectangle" and len(pts) == 2:
                (x0, y0), (x1, y1) = pts
                pts = np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]], np.float64)
            elif kind == "circle" and len(pts) == 2:
                c, r = pts[0], float(np.linalg.norm(pts[1] - pts[0]))
                t = np.linspace(0, 2 * np.pi, 32, endpoint=False)
                pts = c + r * np.stack([np.cos(t), np.sin(t)], axis=1)
            elif kind != "polygon" or len(pts) < 3:
                raise DatasetError(f"{path}: shape {i} ({kind}, {len(pts)} points) is not a polygon")
            out.add(stem, pts, str(path), size)
    return out


def decode_coco_rle(rle: dict[str, Any]) -> NDArray[np.bool_]:
    """Decode a COCO run-length encoding (``counts`` a list, or the compressed string) to (H, W) bool.

    Runs alternate background / foreground starting with background, in column-major order.
    """
    h, w = (int(v) for v in rle["size"])
    counts = rle["counts"]
    if isinstance(counts, str | bytes):
        s = counts.encode() if isinstance(counts, str) else counts
        runs: list[int] = []
        i = 0
        while i < len(s):
            x, k, more = 0, 0, True
            while more:
                c = s[i] - 48
                x |= (c & 0x1F) << (5 * k)
                more = bool(c & 0x20)
                i += 1
                k += 1
                if not more and (c & 0x10):
                    x |= -1 << (5 * k)
            if len(runs) > 2:
                x += runs[-2]
            runs.append(x)
    else:
        runs = [int(c) for c in counts]
    flat = np.zeros(h * w, bool)
    pos = 0
    for j, n in enumerate(runs):
        if n < 0 or pos + n > h * w:
            raise ValueError("RLE runs exceed the image")
        if j % 2:
            flat[pos : pos + n] = True
        pos += n
    return flat.reshape(w, h).T


def read_coco(files: Iterable[str | Path], *, category: str = "root") -> RootAnnotations:
    """Root polygons (category named ``category``) from COCO instance-segmentation JSON files.

    Raises:
        DatasetError: unreadable file, no such category, or a malformed annotation.
    """
    out = RootAnnotations()
    for path in _expand(files, ".json"):
        data = _load_json(path)
        if not isinstance(data, dict) or not {"images", "annotations", "categories"} <= data.keys():
            raise DatasetError(f"{path}: not a COCO file (needs images, annotations, categories)")
        cats = [c["id"] for c in data["categories"] if str(c.get("name", "")).lower() == category.lower()]
        if not cats:
            names = ", ".join(str(c.get("name")) for c in data["categories"])
            raise DatasetError(f"{path}: no category named {category!r} (has: {names})")
        images: dict[Any, tuple[str, tuple[int, int] | None]] = {}
        for im in data["images"]:
            size = (int(im["width"]), int(im["height"])) if im.get("width") and im.get("height") else None
            stem = Path(str(im["file_name"])).stem
            images[im["id"]] = (stem, size)
            out.touch(stem, str(path), size)
        for a in data["annotations"]:
            if a.get("category_id") not in cats:
                continue
            if a.get("image_id") not in images:
                raise DatasetError(
                    f"{path}: annotation {a.get('id')} refers to unknown image {a.get('image_id')}"
                )
            stem, size = images[a["image_id"]]
            seg = a.get("segmentation")
            try:
                if isinstance(seg, list):
                    for poly in seg:
                        xy = np.asarray(poly, np.float64).reshape(-1, 2)
                        if len(xy) >= 3:
                            out.add(stem, xy, str(path), size)
                elif isinstance(seg, dict):
                    for xy in mask_to_polygons(decode_coco_rle(seg), min_area_px=1.0):
                        out.add(stem, xy, str(path), size)
                else:
                    raise ValueError("no segmentation")
            except (ValueError, TypeError, KeyError) as exc:
                raise DatasetError(f"{path}: annotation {a.get('id')}: bad segmentation ({exc})") from None
    return out


def _yolo_class_names(folder: Path) -> list[str] | None:
    for name in ("classes.txt", "obj.names"):
        p = folder / name
        if p.is_file():
            return [ln.strip() for ln in p.read_text(encoding="utf-8").splitlines() if ln.strip()]
    for p in (folder / "data.yaml", folder.parent / "data.yaml"):
        if p.is_file():
            names = (yaml.safe_load(p.read_text(encoding="utf-8")) or {}).get("names")
            if isinstance(names, dict):
                return [str(names[k]) for k in sorted(names)]
            if isinstance(names, list):
                return [str(n) for n in names]
    return None


def _yolo_root_class(folder: Path, cls: str) -> int:
    if cls.strip().isdigit():
        return int(cls)
    names = _yolo_class_names(folder)
    if names is None:
        raise DatasetError(
            f"{folder}: no classes.txt, obj.names or data.yaml to find class {cls!r}; pass --class <index>"
        )
    lowered = [n.lower() for n in names]
    if cls.lower() not in lowered:
        raise DatasetError(f"{folder}: no class named {cls!r} (has: {', '.join(names)})")
    return lowered.index(cls.lower())


def read_yolo(files: Iterable[str | Path], *, cls: str = "root") -> RootAnnotations:
    """Root polygons from YOLO-seg ``.txt`` files (normalised coordinates, so sizes always fit).

    Polygons come back in normalised coordinates and ``sizes`` is ``(1, 1)``: they scale to any image.

    Raises:
        DatasetError: unreadable file, malformed line, or the root class cannot be found.
    """
    out = RootAnnotations()
    paths = [p for p in _expand(files, ".txt") if p.name not in ("classes.txt", "obj.names")]
    for path in paths:
        root_cls = _yolo_root_class(path.parent, cls)
        out.touch(path.stem, str(path), (1, 1))
        for i, line in enumerate(path.read_text(encoding="utf-8").splitlines(), start=1):
            if line.strip():
                poly = parse_label_line(line, n_classes=10**6, where=f"{path}:{i}")
                if poly.cls == root_cls:
                    out.add(path.stem, poly.xy, str(path), (1, 1))
    return out


def import_roots(
    root: str | Path,
    fmt: RootFormat,
    files: Iterable[str | Path],
    *,
    cls: str = "root",
    progress: ProgressFn = no_progress,
) -> StepSummary:
    """Merge root polygons into a dataset folder's label files.

    Args:
        root: the dataset folder.
        fmt: ``labelme``, ``coco`` or ``yolo``.
        files: annotation files or folders of them.
        cls: the label / category / class (name or YOLO index) that marks roots.

    Returns:
        Counts ``annotated frames``, ``roots``, ``frames with body``, ``frames with body and root``;
        notes list frames with a body but no root, and roots mostly off any body.

    Raises:
        DatasetError: bad annotation files, or an annotation for an image not in the dataset
            (checked before anything is written).
    """
    root = Path(root)
    items = {it.stem: it for it in require_items(root)}
    if fmt not in ("labelme", "coco", "yolo"):
        raise DatasetError(f"--from must be labelme, coco or yolo, got {fmt!r}")
    if fmt == "labelme":
        ann = read_labelme(files, label=cls)
    elif fmt == "coco":
        ann = read_coco(files, category=cls)
    else:
        ann = read_yolo(files, cls=cls)
    missing = sorted(s for s in ann.polygons if s not in items)
    if missing:
        more = f" and {len(missing) - 1} more" if len(missing) > 1 else ""
        raise DatasetError(
            f"{ann.sources[missing[0]]}: labels for image {missing[0]!r}, which is not in "
            f"{root / 'images'}{more}"
        )
    summary = StepSummary(
        "import-roots",
        counts={"annotated frames": 0, "roots": 0, "frames with body": 0, "frames with body and root": 0},
    )
    no_root: list[str] = []
    off_body: list[str] = []
    for i, (stem, item) in enumerate(sorted(items.items()), start=1):
        progress(i, len(items), "frames")
        polys = read_labels(item.label)
        if stem in ann.polygons:
            summary.add("annotated frames")
            w, h = image_size(item.image)
            aw, ah = ann.sizes.get(stem, (w, h))
            scale = np.array([w / aw, h / ah], np.float64)
            roots = [Polygon.from_pixels(ROOT, xy * scale, w, h) for xy in ann.polygons[stem]]
            polys = [p for p in polys if p.cls != ROOT] + roots
            write_labels(item.label, polys)
            summary.add("roots", len(roots))
            body = class_mask(polys, BODY, w, h)
            for r in roots:
                rm = class_mask([r], ROOT, w, h)
                if np.count_nonzero(rm & body) < ROOT_OUTSIDE_BODY_FRACTION * max(np.count_nonzero(rm), 1):
                    off_body.append(stem)
                    break
        has_body = any(p.cls == BODY for p in polys)
        has_root = any(p.cls == ROOT for p in polys)
        if has_body:
            summary.add("frames with body")
            if has_root:
                summary.add("frames with body and root")
            else:
                no_root.append(stem)
    if no_root:
        shown = ", ".join(no_root[:10]) + (f" … ({len(no_root)} in all)" if len(no_root) > 10 else "")
        summary.notes.append(f"frames with a body but no root: {shown}")
    if off_body:
        summary.notes.append(f"roots mostly outside any body (check them): {', '.join(off_body[:10])}")
    return summary
