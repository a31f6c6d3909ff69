"""Benchmark: pick-place success and cycle time on the simulated cell, like the paper's Table I.

Runs seeded trials through the real state machine (``rog_cell.trials.run_trials``) for
tomato/onion × single/cluttered, with the ``robust`` root estimator and the paper's ``svd`` side
by side on the same scenes, with the configured segmenter (the shipped built-in model by
default; ``--masks truth`` uses the renderer's ground-truth masks). Cycle times are simulated
seconds at the default config's FR5 limits; a success is the true root within 20° of straight
down inside the holder.

The camera mount is taken as calibrated (the simulated camera's true mount equals the
configured one; the shipped config starts it ~1° / 4.7 mm off so that hand-eye calibration has
something to correct). Scenes are the "pickable" distribution of
``rog_cell.assembly.SceneSpec``: root tilt 30–70°
from vertical (a root facing straight up cannot be turned root-down from one grasp with a
parallel gripper on a flat table) and produce up to 47 mm wide (the stroke is 50 mm).

Prints a table; the LAST line is one JSON object.

    .venv/bin/python bench/cell.py              # 50 trials per case
    .venv/bin/python bench/cell.py --quick      # 5 trials per case
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time

from rog_cell.cell.config import load_config
from rog_cell.trials import TrialSummary, run_trials, with_overrides

CASES = [("tomato", "single"), ("tomato", "cluttered"), ("onion", "single"), ("onion", "cluttered")]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=50, help="trials per case and estimator (default 50)")
    ap.add_argument("--quick", action="store_true", help="5 trials per case")
    ap.add_argument("--seed", type=int, default=10_000)
    ap.add_argument("--time-scale", type=float, default=20.0)
    ap.add_argument("--masks", choices=("model", "truth"), default="model")
    args = ap.parse_args(argv)
    trials = 5 if args.quick else args.trials

    base = load_config(None)
    if args.masks == "truth":
        seg = base.perception.segmenter.model_copy(update={"backend": "truth"})
        base = base.model_copy(update={"perception": base.perception.model_copy(update={"segmenter": seg})})

    results: list[TrialSummary] = []
    t0 = time.monotonic()
    for estimator in ("robust", "svd"):
        config = with_overrides(base, time_scale=args.time_scale, estimator=estimator, calibrated=True)
        for k, (produce, scene) in enumerate(CASES):
            seed = args.seed + 1000 * k
            print(f"running {produce}/{scene}/{estimator} ({trials} trials) ...", file=sys.stderr, flush=True)
            results.append(run_trials(config, produce=produce, scene=scene, trials=trials, seed=seed))

    print(
        f"{'produce':<8} {'scene':<10} {'estimator':<9} {'trials':>6} {'success':>8} {'rate':>8} "
        f"{'cycle mean [s]':>15} {'plan med [ms]':>14} {'normal med [°]':>15}"
    )
    for r in results:
        d = r.to_json()
        cyc = f"{d['cycle_s_mean']:.2f}" if d["cycle_s_mean"] is not None else "-"
        plan = f"{d['plan_ms_median']:.1f}" if d["plan_ms_median"] is not None else "-"
        err = f"{d['normal_err_median_deg']:.2f}" if d["normal_err_median_deg"] is not None else "-"
        print(
            f"{r.produce:<8} {r.scene:<10} {r.estimator:<9} {r.trials:>6} {r.successes:>8} "
            f"{100 * r.success_rate:>7.1f}% {cyc:>15} {plan:>14} {err:>15}"
        )
        for reason, count in r.failures.most_common():
            print(f"{'':<20} {count:>4} x {reason}")

    def rate(estimator: str, scene: str) -> float:
        sel = [r for r in results if r.estimator == estimator and r.scene == scene]
        return sum(r.successes for r in sel) / max(1, sum(r.trials for r in sel))

    robust = [r for r in results if r.estimator == "robust"]
    cycles = [c for r in robust for c in r.cycles_s]
    plans = [p for r in robust for p in r.plan_ms]
    targets = [p for r in robust for p in r.target_ms]
    summary = {
        "trials_per_case": trials,
        "masks": args.masks,
        "success_single": rate("robust", "single"),
        "success_cluttered": rate("robust", "cluttered"),
        "svd_success_single": rate("svd", "single"),
        "svd_success_cluttered": rate("svd", "cluttered"),
        "cycle_s_mean": statistics.mean(cycles) if cycles else None,
        "cycle_s_median": statistics.median(cycles) if cycles else None,
        "plan_ms_median": statistics.median(plans) if plans else None,
        "target_ms_median": statistics.median(targets) if targets else None,
        "cases": [r.to_json() for r in results],
        "wall_s": time.monotonic() - t0,
    }
    print(json.dumps(summary))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
