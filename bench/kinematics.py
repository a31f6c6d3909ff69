"""Benchmark of the FR5 kinematics: closed-form IK (all branches) against Pinocchio CLIK, FK.

Usage::

    .venv/bin/python bench/kinematics.py [--quick] [--poses N] [--seed S]

Poses come from seeded random joint configurations inside the joint limits. Figures are medians
of per-call wall times on this machine (single thread), in microseconds, with means and p95
beside them. The CLIK baseline runs on the same poses, warm-started at the true joints plus
N(0, 0.05 rad) noise per joint, as a controller tracking nearby targets would be.

The last printed line is one JSON object with at least ``ik_us_per_pose``, ``clik_us_per_pose``,
``fk_us``, ``traj_calc_us`` (a ruckig point-to-point joint trajectory calculation from
:mod:`rog_cell.cell.motion`, ``null`` when that module is unavailable),
``roundtrip_max_pos_err_m`` and ``roundtrip_max_rot_err_rad``.
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

from rog_cell.cell.kinematics import (
    Fr5Model,
    clik,
    fk_flange,
    fk_flange_batch,
    fk_flange_pin,
    ik_all,
    ik_nearest,
    load_fr5_model,
    make_data,
)

CLIK_WARM_START_SIGMA_RAD = 0.05


def _timed(fn: Callable[[Any], object], items: Sequence[Any]) -> NDArray[np.float64]:
    """Per-call wall times (µs) of ``fn(item)`` for each item."""
    out = np.empty(len(items))
    clock = time.perf_counter_ns
    for i, item in enumerate(items):
        t0 = clock()
        fn(item)
        out[i] = (clock() - t0) / 1000.0
    return out


def _stats(name: str, us: NDArray[np.float64]) -> dict[str, float]:
    med, mean, p95 = float(np.median(us)), float(np.mean(us)), float(np.percentile(us, 95))
    print(f"  {name:<34} median {med:9.2f} µs   mean {mean:9.2f} µs   p95 {p95:9.2f} µs")
    return {"median": med, "mean": mean, "p95": p95}


def _rot_errors(R_a: NDArray[np.float64], R_b: NDArray[np.float64]) -> NDArray[np.float64]:
    S = np.einsum("nji,njk->nik", R_a, R_b)
    c = (np.trace(S, axis1=1, axis2=2) - 1.0) / 2.0
    v = np.stack([S[:, 2, 1] - S[:, 1, 2], S[:, 0, 2] - S[:, 2, 0], S[:, 1, 0] - S[:, 0, 1]], axis=1)
    return np.arctan2(0.5 * np.linalg.norm(v, axis=1), c)


def _traj_calc_us(model: Fr5Model, rng: np.random.Generator, n: int) -> float | None:
    """Median µs of one ruckig point-to-point calculation, or ``None`` without the motion module."""
    try:
        from rog_cell.cell.config import MotionConfig
        from rog_cell.cell.motion import fr5_joint_limits, plan_joint_motion
    except ImportError as exc:
        print(f"  traj_calc: motion module not available ({exc})")
        return None
    limits = fr5_joint_limits(model, MotionConfig())
    pairs = list(
        zip(
            rng.uniform(model.lower, model.upper, (n, 6)),
            rng.uniform(model.lower, model.upper, (n, 6)),
            strict=True,
        )
    )
    us = _timed(lambda ab: plan_joint_motion(ab[0], ab[1], limits), pairs)
    return _stats("ruckig point-to-point (motion)", us)["median"]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer poses (CI smoke run)")
    parser.add_argument("--poses", type=int, default=None, help="number of random poses")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    n = args.poses or (500 if args.quick else 5000)
    n_clik = min(n, 300 if args.quick else 2000)

    model = load_fr5_model()
    data = make_data(model)
    rng = np.random.default_rng(args.seed)
    Q = rng.uniform(model.lower, model.upper, size=(n, 6))
    T = fk_flange_batch(model, Q)
    poses = list(T)
    print(f"FR5 kinematics benchmark: {n} poses (seed {args.seed}), Python {platform.python_version()}")

    # warm-up (imports, caches)
    for k in range(min(50, n)):
        ik_all(model, poses[k])
        ik_nearest(model, poses[k], Q[k])
        fk_flange(model, Q[k])
        clik(model, data, poses[k], Q[k])

    print("forward kinematics")
    fk = _stats("fk_flange (closed form)", _timed(lambda q: fk_flange(model, q), list(Q)))
    fk_pin = _stats("fk_flange_pin (Pinocchio)", _timed(lambda q: fk_flange_pin(model, data, q), list(Q)))

    print("inverse kinematics")
    ik = _stats("ik_all (closed form, all branches)", _timed(lambda Tk: ik_all(model, Tk), poses))
    pairs = list(zip(poses, Q, strict=True))
    ikn = _stats("ik_nearest (closed form)", _timed(lambda p: ik_nearest(model, p[0], p[1]), pairs))

    Q0 = Q[:n_clik] + rng.normal(0.0, CLIK_WARM_START_SIGMA_RAD, size=(n_clik, 6))
    clik_results = []

    def run_clik(k: int) -> None:
        clik_results.append(clik(model, data, poses[k], Q0[k]))

    ck = _stats(
        f"clik (Pinocchio DLS, warm σ={CLIK_WARM_START_SIGMA_RAD})", _timed(run_clik, list(range(n_clik)))
    )
    clik_ok = float(np.mean([r.converged for r in clik_results]))
    clik_iters = float(np.mean([r.iterations for r in clik_results]))
    print(f"  clik converged {clik_ok * 100:.1f} %, mean {clik_iters:.2f} iterations (eps 1e-9)")
    print(f"  clik / ik_all median ratio: {ck['median'] / ik['median']:.1f}x")

    print("round trip (every in-limit branch of every pose, FK by the generic DH product)")
    sols, owner, n_branches, found = [], [], [], 0
    for k, Tk in enumerate(poses):
        S = ik_all(model, Tk)
        sols.append(S)
        owner.append(np.full(len(S), k))
        n_branches.append(len(S))
        found += bool(len(S)) and float(np.min(np.max(np.abs(S - Q[k]), axis=1))) < 1e-6
    S_all = np.concatenate(sols)
    idx = np.concatenate(owner)
    T_sol = fk_flange_batch(model, S_all)
    pos_err = float(np.max(np.linalg.norm(T_sol[:, :3, 3] - T[idx, :3, 3], axis=1)))
    rot_err = float(np.max(_rot_errors(T_sol[:, :3, :3], T[idx, :3, :3])))
    print(
        f"  {len(S_all)} solutions, {np.mean(n_branches):.2f} in-limit per pose, original found {found}/{n}"
    )
    print(f"  max position error {pos_err:.3g} m, max rotation error {rot_err:.3g} rad")

    print("motion")
    traj = _traj_calc_us(model, rng, 300 if args.quick else 2000)

    summary = {
        "bench": "kinematics",
        "poses": n,
        "ik_us_per_pose": round(ik["median"], 3),
        "ik_us_mean": round(ik["mean"], 3),
        "ik_us_p95": round(ik["p95"], 3),
        "ik_nearest_us": round(ikn["median"], 3),
        "clik_us_per_pose": round(ck["median"], 3),
        "clik_us_mean": round(ck["mean"], 3),
        "clik_converged_frac": round(clik_ok, 4),
        "clik_mean_iterations": round(clik_iters, 3),
        "clik_over_ik_ratio": round(ck["median"] / ik["median"], 2),
        "fk_us": round(fk["median"], 3),
        "fk_pin_us": round(fk_pin["median"], 3),
        "traj_calc_us": None if traj is None else round(traj, 3),
        "ik_solutions_per_pose": round(float(np.mean(n_branches)), 3),
        "roundtrip_original_found_frac": round(found / n, 4),
        "roundtrip_max_pos_err_m": pos_err,
        "roundtrip_max_rot_err_rad": rot_err,
    }
    print(json.dumps(summary))
    return 0


if __name__ == "__main__":
    sys.exit(main())
