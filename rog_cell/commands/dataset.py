"""``rog-cell dataset``: build a training set from a backdrop video (the paper's §III-A).

Sub-subcommands, run in this order on one dataset folder ``DIR``::

    rog-cell dataset extract --video V --out DIR [--every N | --fps F]
    rog-cell dataset automask DIR [--backdrop auto|green|blue|white|black|R,G,B]
    rog-cell dataset import-roots DIR --from labelme|coco|yolo FILE...
    rog-cell dataset augment DIR --copies K
    rog-cell dataset split DIR --val 0.2 --seed S [--produce tomato|onion]

Each prints progress on stderr and a summary on stdout (counts, skipped and why); bad inputs are a
one-line error and exit status 2. The code lives in :mod:`rog_cell.cell.perception.dataset`.
"""

from __future__ import annotations

import argparse

__all__ = ["add_parser", "run"]


def add_parser(parser: argparse.ArgumentParser) -> None:
    """Register the sub-subcommands on the ``dataset`` parser."""
    sub = parser.add_subparsers(dest="dataset_step", metavar="STEP")
    sub.required = True

    p = sub.add_parser("extract", help="frames from a video, skipping near-duplicates and blurred frames")
    p.add_argument("--video", required=True, help="video file (any format OpenCV reads)")
    p.add_argument("--out", required=True, help="dataset folder (frames go to OUT/images)")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--every", type=int, default=None, help="keep every N-th frame")
    g.add_argument("--fps", type=float, default=None, help="sample F frames per second of video")
    p.add_argument(
        "--blur-ratio", type=float, default=0.5, help="blurred below this × recent median sharpness"
    )
    p.add_argument(
        "--min-change", type=float, default=0.002, help="near-duplicate below this changed fraction"
    )
    p.add_argument("--max-frames", type=int, default=None, help="stop after writing this many frames")

    p = sub.add_parser("automask", help="body polygons from the contrast against the backdrop")
    p.add_argument("dir", help="dataset folder")
    p.add_argument(
        "--backdrop", default="auto", help="auto, green, blue, white, black or R,G,B (default auto)"
    )
    p.add_argument("--low", type=float, default=5.0, help="hysteresis low threshold (backdrop spreads)")
    p.add_argument("--high", type=float, default=10.0, help="hysteresis high threshold (backdrop spreads)")
    p.add_argument("--no-previews", action="store_true", help="do not write overlay previews")

    p = sub.add_parser("import-roots", help="merge hand-drawn root polygons (labelme, COCO, YOLO)")
    p.add_argument("dir", help="dataset folder")
    p.add_argument("--from", dest="fmt", required=True, choices=("labelme", "coco", "yolo"))
    p.add_argument("files", nargs="+", metavar="FILE", help="annotation files or folders of them")
    p.add_argument(
        "--class",
        dest="cls",
        default="root",
        help="label / category / class (name or YOLO index) of the roots (default: root)",
    )

    p = sub.add_parser("augment", help="lighting and orientation copies with polygons transformed alike")
    p.add_argument("dir", help="dataset folder")
    p.add_argument("--copies", type=int, required=True, help="copies per labelled frame")
    p.add_argument("--seed", type=int, default=0)

    p = sub.add_parser("split", help="train/val split and data.yaml in the YOLO layout")
    p.add_argument("dir", help="dataset folder")
    p.add_argument("--val", type=float, default=0.2, help="validation fraction of source frames")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument(
        "--produce",
        choices=("tomato", "onion"),
        default=None,
        help="produce type, for the built-in segmenter",
    )


def run(args: argparse.Namespace) -> int:
    """Run one step; :class:`~rog_cell.cell.perception.dataset.errors.DatasetError` (a CellError)
    reaches the CLI as a one-line error."""
    from rog_cell.cell.perception.dataset.progress import stderr_progress

    step = args.dataset_step
    progress = stderr_progress(step)
    if step == "extract":
        from rog_cell.cell.perception.dataset.extract import ExtractOptions, extract_frames

        opts = ExtractOptions(
            every=args.every,
            fps=args.fps,
            blur_ratio=args.blur_ratio,
            min_change=args.min_change,
            max_frames=args.max_frames,
        )
        summary = extract_frames(args.video, args.out, opts, progress=progress)
    elif step == "automask":
        from rog_cell.cell.perception.dataset.automask import AutomaskOptions, automask_folder, parse_backdrop

        summary = automask_folder(
            args.dir,
            parse_backdrop(args.backdrop),
            AutomaskOptions(low=args.low, high=args.high),
            previews=not args.no_previews,
            progress=progress,
        )
    elif step == "import-roots":
        from rog_cell.cell.perception.dataset.import_roots import import_roots

        summary = import_roots(args.dir, args.fmt, args.files, cls=args.cls, progress=progress)
    elif step == "augment":
        from rog_cell.cell.perception.dataset.augment import augment_folder

        summary = augment_folder(args.dir, args.copies, seed=args.seed, progress=progress)
    elif step == "split":
        from rog_cell.cell.perception.dataset.split import split_dataset

        summary = split_dataset(
            args.dir, val=args.val, seed=args.seed, produce=args.produce, progress=progress
        )
    else:  # pragma: no cover - argparse restricts the choices
        raise AssertionError(step)
    for line in summary.lines():
        print(line, flush=True)
    return 0
