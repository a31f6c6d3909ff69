"""``rog-cell train-segmenter``: train the built-in root segmenter on simulated D405 renders.

Renders its own training set once (kept in memory, nothing written to the repository), prints
one line per epoch (loss terms, validation IoU per class at the network resolution), then
evaluates the result at full resolution on held-out scenes and writes the checkpoint plus a JSON
with the training metadata beside it. Seed ranges are documented in
:mod:`rog_cell.cell.perception.training`. The shipped weights were made with the defaults::

    nice -n 10 rog-cell train-segmenter
"""

from __future__ import annotations

import argparse
import json
import sys
import time

DEFAULTS = {"epochs": 22, "scenes": 1000, "val_scenes": 40, "eval_scenes": 24, "seed": 0, "threads": 2}


def add_parser(parser: argparse.ArgumentParser) -> None:
    """Register the options on the subcommand's own parser."""
    parser.add_argument("--epochs", type=int, default=DEFAULTS["epochs"], help="passes over the training set")
    parser.add_argument("--scenes", type=int, default=DEFAULTS["scenes"], help="training scenes to render")
    parser.add_argument("--val-scenes", type=int, default=DEFAULTS["val_scenes"], help="validation scenes")
    parser.add_argument(
        "--eval-scenes",
        type=int,
        default=DEFAULTS["eval_scenes"],
        help="held-out scenes for the final evaluation",
    )
    parser.add_argument(
        "--seed", type=int, default=DEFAULTS["seed"], help="run seed, 0..49 (scene seeds, init)"
    )
    parser.add_argument("--out", default=None, help="checkpoint path (default: the shipped weights file)")
    parser.add_argument(
        "--from",
        dest="init",
        default="scratch",
        help="start from this checkpoint, or 'scratch' (default) for a fresh network",
    )
    parser.add_argument("--threads", type=int, default=DEFAULTS["threads"], help="torch threads")
    parser.add_argument("--workers", type=int, default=2, help="rendering processes")
    parser.add_argument("--batch-size", type=int, default=8)
    parser.add_argument("--lr", type=float, default=3e-3, help="peak learning rate")


def run(args: argparse.Namespace) -> int:
    """Train, evaluate and save; returns the exit status."""
    import torch

    from rog_cell.cell.perception.builtin_segmenter import (
        DEFAULT_WEIGHTS,
        BuiltinSegmenter,
        load_checkpoint,
        save_checkpoint,
    )
    from rog_cell.cell.perception.training import evaluate_segmenter, heldout_seeds, train

    for name in ("epochs", "scenes", "threads", "workers", "batch_size"):
        if getattr(args, name) < 1:
            print(
                f"rog-cell train-segmenter: error: --{name.replace('_', '-')} must be >= 1", file=sys.stderr
            )
            return 2
    torch.set_num_threads(args.threads)
    init = None
    if args.init != "scratch":
        init, _ = load_checkpoint(args.init)  # WeightsError (a CellError) → one-line error in the CLI
    out = args.out or str(DEFAULT_WEIGHTS)
    t0 = time.perf_counter()
    try:
        result = train(
            scenes=args.scenes,
            val_scenes=max(args.val_scenes, 0),
            epochs=args.epochs,
            seed=args.seed,
            batch_size=args.batch_size,
            lr=args.lr,
            init=init,
            workers=args.workers,
            log=lambda line: print(line, flush=True),
        )
    except ValueError as exc:
        print(f"rog-cell train-segmenter: error: {exc}", file=sys.stderr)
        return 2
    meta = result.meta
    if args.eval_scenes > 0:
        seeds = heldout_seeds(args.eval_scenes)
        report = evaluate_segmenter(BuiltinSegmenter(result.net, meta), seeds)
        meta.extra["heldout_eval"] = report.to_json()
        print(
            f"held-out ({report.n_frames} scenes, seeds {seeds[0]}..{seeds[-1]}, 848x480): "
            f"body IoU {report.body_iou:.3f}  root IoU {report.root_iou:.3f}  "
            f"instance body IoU {report.instance_body_iou:.3f}  kind acc {report.kind_accuracy:.3f}",
            flush=True,
        )
    meta.extra["init"] = args.init
    meta.extra["command"] = (
        f"rog-cell train-segmenter --epochs {args.epochs} --scenes {args.scenes} --seed {args.seed} "
        f"--threads {args.threads}" + ("" if args.init == "scratch" else f" --from {args.init}")
    )
    meta.extra["wall_seconds"] = round(time.perf_counter() - t0, 1)
    save_checkpoint(out, result.net, meta)
    print(
        json.dumps(
            {"out": out, "wall_seconds": meta.extra["wall_seconds"], **meta.extra.get("heldout_eval", {})}
        )
    )
    return 0
