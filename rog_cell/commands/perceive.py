"""``rog-cell perceive``: the root centroid and outward root normal of one RGB-D frame, as JSON.

Reads an aligned colour PNG, a 16-bit depth PNG (raw units times ``--depth-scale`` metres; D405
units are 1e-4 m) and the intrinsics JSON (``fx, fy, cx, cy, width, height``). With
``--camera-pose`` (a JSON 4x4 ``T_base_ca`` in metres, bare or as ``{"T_base_ca": [...]}``) the
result is also given in ``base``. With ``--body-mask`` and ``--root-mask`` (PNG, non-zero = in)
segmentation is skipped; otherwise the configured segmenter runs.

Prints one JSON object on stdout (:meth:`PerceptionResult.to_json`). Exit status: 0 when a
normal was found, 1 for an expected outcome without one (``no_produce``, ``no_root_visible``,
``too_few_points``; the JSON says which), 2 for bad input (one line on stderr).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

__all__ = ["add_parser", "run"]


def add_parser(parser: argparse.ArgumentParser) -> None:
    """Register the options of ``rog-cell perceive`` on its subparser."""
    parser.add_argument("--rgb", required=True, type=Path, help="colour image (PNG/JPEG), aligned to depth")
    parser.add_argument(
        "--depth", required=True, type=Path, help="16-bit single-channel depth PNG, raw units"
    )
    parser.add_argument(
        "--intrinsics", required=True, type=Path, help="JSON with fx, fy, cx, cy, width, height"
    )
    parser.add_argument(
        "--depth-scale", type=float, default=1e-4, help="metres per depth unit (default 0.0001, the D405's)"
    )
    parser.add_argument("--camera-pose", type=Path, default=None, help="JSON 4x4 T_base_ca in metres")
    parser.add_argument("--body-mask", type=Path, default=None, help="body mask PNG (needs --root-mask)")
    parser.add_argument("--root-mask", type=Path, default=None, help="root mask PNG (needs --body-mask)")
    parser.add_argument(
        "--estimator",
        choices=("robust", "svd"),
        default=None,
        help="plane estimator (default: config, robust)",
    )
    parser.add_argument("--produce", choices=("tomato", "onion"), default=None, help="only this produce type")
    parser.add_argument(
        "--config",
        default=None,
        help="cell YAML file for the perception settings (default: $ROG_CELL_CONFIG or the shipped one)",
    )


def run(args: argparse.Namespace) -> int:
    """Run the command; bad input raises a one-line :class:`~rog_cell.cell.errors.CellError`."""
    from rog_cell.cell.perception.pipeline import MaskSegmenter, perceive

    cfg, base_dir = _perception_config(args.config)
    frame = _read_frame(args.rgb, args.depth, args.intrinsics, args.depth_scale)
    T_base_ca = None if args.camera_pose is None else _read_pose(args.camera_pose)
    if (args.body_mask is None) != (args.root_mask is None):
        raise _input_error("--body-mask and --root-mask go together (give both or neither)")
    if args.body_mask is not None:
        shape = (frame.intrinsics.height, frame.intrinsics.width)
        body = _read_mask(args.body_mask, shape, "body")
        root = _read_mask(args.root_mask, shape, "root")
        segmenter: Any = MaskSegmenter(body, root, produce=args.produce)
    else:
        segmenter = _make_segmenter(cfg, base_dir)
    result = perceive(
        frame, segmenter, produce=args.produce, estimator=args.estimator, T_base_ca=T_base_ca, cfg=cfg
    )
    sys.stdout.write(json.dumps(result.to_json()) + "\n")
    sys.stdout.flush()
    return 0 if result.ok else 1


# --------------------------------------------------------------------------------------------
# Input files: every failure becomes one CellError line.
# --------------------------------------------------------------------------------------------


def _input_error(message: str) -> Exception:
    from rog_cell.cell.perception.geometry import PerceptionInputError

    return PerceptionInputError(message)


def _perception_config(path: str | None) -> tuple[Any, str]:
    import os

    from rog_cell.cell.config import ENV_CONFIG_PATH, PerceptionConfig, default_config_path, load_config

    if path is None and not os.environ.get(ENV_CONFIG_PATH) and not default_config_path().exists():
        return PerceptionConfig(), ""
    cfg = load_config(path)
    return cfg.perception, cfg.base_dir


def _imread(path: Path, flags: int, what: str) -> Any:
    import cv2

    if not path.is_file():
        raise _input_error(f"{what} {path}: file not found")
    img = cv2.imread(str(path), flags)
    if img is None:
        raise _input_error(f"{what} {path}: not a readable image")
    return img


def _read_frame(rgb_path: Path, depth_path: Path, intrinsics_path: Path, depth_scale: float) -> Any:
    import cv2
    import numpy as np

    from rog_cell.cell.rgbd import Intrinsics, RgbdFrame

    if not (np.isfinite(depth_scale) and depth_scale > 0):
        raise _input_error(f"--depth-scale must be > 0, got {depth_scale}")
    if not intrinsics_path.is_file():
        raise _input_error(f"intrinsics {intrinsics_path}: file not found")
    K = Intrinsics.from_json_file(intrinsics_path)
    bgr = _imread(rgb_path, cv2.IMREAD_COLOR, "rgb")
    depth = _imread(depth_path, cv2.IMREAD_UNCHANGED, "depth")
    if depth.ndim != 2 or depth.dtype != np.uint16:
        raise _input_error(
            f"depth {depth_path}: must be a 16-bit single-channel PNG, "
            f"got {depth.dtype} with shape {depth.shape}"
        )
    size = (K.height, K.width)
    if bgr.shape[:2] != size or depth.shape != size:
        raise _input_error(
            f"image sizes disagree: rgb {bgr.shape[1]}x{bgr.shape[0]}, "
            f"depth {depth.shape[1]}x{depth.shape[0]}, intrinsics {K.width}x{K.height}"
        )
    if not depth.any():
        raise _input_error(f"depth {depth_path}: every pixel is 0 (no valid depth)")
    rgb = np.ascontiguousarray(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB))
    return RgbdFrame(rgb=rgb, depth=depth, depth_scale_m=float(depth_scale), intrinsics=K)


def _read_mask(path: Path, shape: tuple[int, int], what: str) -> Any:
    import cv2

    img = _imread(path, cv2.IMREAD_UNCHANGED, f"{what} mask")
    mask = img.any(axis=2) if img.ndim == 3 else img != 0
    if mask.shape != shape:
        raise _input_error(
            f"{what} mask {path}: {mask.shape[1]}x{mask.shape[0]}, image is {shape[1]}x{shape[0]}"
        )
    if not mask.any():
        raise _input_error(f"{what} mask {path}: empty (no non-zero pixel)")
    return mask


def _read_pose(path: Path) -> Any:
    from rog_cell.cell.pose import validate_transform

    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise _input_error(f"camera pose {path}: file not found") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise _input_error(f"camera pose {path}: not valid JSON ({exc})") from None
    if isinstance(data, dict):
        if "T_base_ca" not in data:
            raise _input_error(f"camera pose {path}: expected a 4x4 matrix or an object with 'T_base_ca'")
        data = data["T_base_ca"]
    try:
        return validate_transform(data, what=f"camera pose {path}")
    except (TypeError, ValueError) as exc:
        from rog_cell.cell.errors import CellError

        if isinstance(exc, CellError):
            raise
        raise _input_error(f"camera pose {path}: not a 4x4 matrix of numbers ({exc})") from None


def _make_segmenter(cfg: Any, base_dir: str) -> Any:
    from rog_cell.cell.errors import CellError
    from rog_cell.cell.perception.segmentation import make_segmenter

    try:
        return make_segmenter(cfg.segmenter, base_dir=base_dir)
    except CellError:
        raise
    except Exception as exc:  # noqa: BLE001 - any backend failure is one line for the user
        first = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise _input_error(
            f"cannot start the {cfg.segmenter.backend} segmenter ({first}); pass --body-mask and --root-mask"
        ) from None
