"""``rog-cell demo``: seeded pick-place trials on the simulated cell, reported like the paper's Table I."""

from __future__ import annotations

import argparse
import json
import statistics
import sys


def add_parser(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--produce", choices=("tomato", "onion", "any"), default="tomato")
    parser.add_argument("--scene", choices=("single", "cluttered"), default="single")
    parser.add_argument("--trials", type=int, default=10, help="number of picks (default 10)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the first scene (trial i uses seed + i)")
    parser.add_argument("--estimator", choices=("robust", "svd"), default=None, help="root normal estimator")
    parser.add_argument(
        "--masks",
        choices=("model", "truth"),
        default="model",
        help="segmentation: the configured model, or the renderer's ground-truth masks",
    )
    parser.add_argument(
        "--time-scale",
        type=float,
        default=20.0,
        help="simulated seconds per wall second (results are in simulated seconds; above ~20 the event "
        "loop's timer granularity starts to add dead time after each motion)",
    )
    parser.add_argument("--config", default=None, help="cell YAML file (default: the shipped simulated cell)")
    parser.add_argument(
        "--uncalibrated",
        action="store_true",
        help="keep the simulated camera's true mount off the configured one (as before hand-eye calibration)",
    )
    parser.add_argument("--json", action="store_true", help="print one JSON object as the last line")


def _table(summary_json: dict[str, object], cycles: list[float]) -> str:
    spread = f" ± {statistics.stdev(cycles):.2f}" if len(cycles) > 1 else ""
    mean = f"{statistics.mean(cycles):.2f}{spread}" if cycles else "-"
    rate = f"{100.0 * float(summary_json['success_rate']):.1f} %"  # type: ignore[arg-type]
    head = (
        f"{'produce':<8} {'scene':<10} {'estimator':<9} {'trials':>6} {'success':>8} {'rate':>8}  cycle [s]"
    )
    row = (
        f"{summary_json['produce']!s:<8} {summary_json['scene']!s:<10} {summary_json['estimator']!s:<9} "
        f"{summary_json['trials']!s:>6} {summary_json['successes']!s:>8} {rate:>8}  {mean}"
    )
    return head + "\n" + row


def run(args: argparse.Namespace) -> int:
    from rog_cell.cell.config import load_config
    from rog_cell.cell.errors import ConfigError
    from rog_cell.trials import run_trials, with_overrides

    if args.trials < 1:
        raise ConfigError("--trials", "", "must be >= 1")
    if not args.time_scale > 0:
        raise ConfigError("--time-scale", "", "must be > 0")
    config = with_overrides(
        load_config(args.config),
        time_scale=args.time_scale,
        estimator=args.estimator,
        calibrated=not args.uncalibrated,
    )
    if args.masks == "truth":
        seg = config.perception.segmenter.model_copy(update={"backend": "truth"})
        config = config.model_copy(
            update={"perception": config.perception.model_copy(update={"segmenter": seg})}
        )

    def progress(i: int, record: object) -> None:
        outcome = getattr(record, "outcome", None)
        print(
            f"\r  trial {i}/{args.trials}: {getattr(outcome, 'value', 'no record'):<16}",
            end="",
            file=sys.stderr,
        )

    summary = run_trials(
        config, produce=args.produce, scene=args.scene, trials=args.trials, seed=args.seed, progress=progress
    )
    print(file=sys.stderr)
    data = summary.to_json()
    print(_table(data, summary.cycles_s))
    if summary.failures:
        print("failures:")
        for reason, count in summary.failures.most_common():
            print(f"  {count:>4}  {reason}")
    if summary.normal_err_deg:
        print(f"root normal error vs ground truth: median {statistics.median(summary.normal_err_deg):.2f}°")
    print(f"wall time {summary.wall_s:.1f} s (time scale {args.time_scale:g})")
    if args.json:
        print(json.dumps(data))
    return 0
