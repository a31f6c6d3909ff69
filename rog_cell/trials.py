"""Seeded pick-place trials on the simulated cell, through the real state machine.

Each trial puts a fresh seeded scene on the simulated table, submits a one-pick job for the
requested produce and runs the :class:`~rog_cell.cell.controller.CellController` until the job
ends. The simulated world scores the placement (root within 20° of straight down, inside the
holder). Cycle times are in **simulated** seconds (the cell runs faster than real time; the
controller's own computation is charged at its real duration).

Used by ``rog-cell demo`` and ``bench/cell.py``.
"""

from __future__ import annotations

import asyncio
import math
import statistics
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Literal

from rog_cell.assembly import SceneSpec, build_sim_cell, make_scene
from rog_cell.cell.config import CellConfig
from rog_cell.cell.jobs import JobSpec, JobStatus
from rog_cell.cell.packml import Command, State
from rog_cell.cell.records import PickOutcome, PickRecord

__all__ = ["TrialSummary", "run_trials", "with_overrides"]

SceneKind = Literal["single", "cluttered"]

_WAIT_STEP_S = 0.005


@dataclass
class TrialSummary:
    """Outcome of a set of trials (cycle times in simulated seconds)."""

    produce: str
    scene: str
    estimator: str
    trials: int
    successes: int = 0
    cycles_s: list[float] = field(default_factory=list)
    plan_ms: list[float] = field(default_factory=list)
    """Planning (``Planner.plan_pick``: every IK, trajectory and check) of each pick, ms."""
    target_ms: list[float] = field(default_factory=list)
    """Building the planner's input from the frame (body and neighbour points) per pick, ms."""
    normal_err_deg: list[float] = field(default_factory=list)
    failures: Counter[str] = field(default_factory=Counter)
    wall_s: float = 0.0

    @property
    def success_rate(self) -> float:
        return self.successes / self.trials if self.trials else 0.0

    def to_json(self) -> dict[str, Any]:
        def med(v: list[float]) -> float | None:
            return statistics.median(v) if v else None

        return {
            "produce": self.produce,
            "scene": self.scene,
            "estimator": self.estimator,
            "trials": self.trials,
            "successes": self.successes,
            "success_rate": self.success_rate,
            "cycle_s_mean": statistics.mean(self.cycles_s) if self.cycles_s else None,
            "cycle_s_median": med(self.cycles_s),
            "plan_ms_median": med(self.plan_ms),
            "target_ms_median": med(self.target_ms),
            "normal_err_median_deg": med(self.normal_err_deg),
            "failures": dict(self.failures),
        }


def with_overrides(
    config: CellConfig,
    *,
    time_scale: float | None = None,
    estimator: str | None = None,
    calibrated: bool | None = None,
) -> CellConfig:
    """A copy of ``config`` with the simulated time scale and/or the root estimator replaced.

    ``calibrated=True`` makes the simulated camera's true mount equal the configured one (as
    after a hand-eye calibration); the shipped config starts it slightly off on purpose.
    """
    out = config
    if calibrated and hasattr(out.camera, "true_T_co_ca"):
        out = out.model_copy(update={"camera": out.camera.model_copy(update={"true_T_co_ca": None})})
    if time_scale is not None:
        out = out.model_copy(update={"robot": out.robot.model_copy(update={"time_scale": time_scale})})
    if estimator is not None:
        out = out.model_copy(
            update={"perception": out.perception.model_copy(update={"estimator": estimator})}
        )
    return out


async def _wait(predicate: Callable[[], bool], timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while not predicate():
        if time.monotonic() > deadline:
            return False
        await asyncio.sleep(_WAIT_STEP_S)
    return True


def _failure_key(record: PickRecord) -> str:
    if record.outcome is PickOutcome.MISPLACED and record.score:
        return f"misplaced:{record.score.get('reason')}"
    if record.outcome is PickOutcome.PLAN_FAILED:
        reasons = sorted({r["reason"] for r in (record.plan or {}).get("rejections", [])})
        return "plan_failed:" + "+".join(reasons[:3])
    return record.outcome.value


async def _run(
    config: CellConfig,
    *,
    produce: str,
    scene: SceneKind,
    trials: int,
    seed: int,
    holder: str,
    progress: Callable[[int, PickRecord | None], None] | None,
) -> TrialSummary:
    kind = produce if produce in ("tomato", "onion") else "mixed"
    rng_counts = [1] * trials
    if scene == "cluttered":
        rng_counts = [2 + (seed * 7919 + i * 104729) % 7 for i in range(trials)]  # 2..8, seeded
    spec0 = SceneSpec(kind=kind, count=rng_counts[0] if trials else 1)
    cell = build_sim_cell(config, scene=make_scene(config, spec0, seed), seed=seed, complete_when_idle=True)
    summary = TrialSummary(produce=produce, scene=scene, estimator=config.perception.estimator, trials=trials)
    t_wall = time.monotonic()
    await cell.start()
    ctl = cell.controller
    try:
        for i in range(trials):
            if i > 0:
                cell.world.load_scene(make_scene(config, SceneSpec(kind=kind, count=rng_counts[i]), seed + i))
            if ctl.state in (State.STOPPED, State.COMPLETE):
                await ctl.command(Command.RESET)
                await _wait(lambda: ctl.state is State.IDLE, 30.0)
            if ctl.state is State.SUSPENDED:
                await ctl.command(Command.UNSUSPEND)
            job = await ctl.submit(JobSpec(produce=produce, holder=holder, count=1))  # type: ignore[arg-type]
            if ctl.state is State.IDLE:
                await ctl.command(Command.START)
            n_before = len(ctl.records)
            await _wait(
                lambda job_id=job.id: (
                    cell.jobs.get(job_id).status not in (JobStatus.QUEUED, JobStatus.RUNNING)
                    or ctl.state in (State.SUSPENDED, State.ABORTED, State.COMPLETE)
                ),
                600.0,
            )
            # A starved cell (nothing graspable) ends the attempt; the job is cancelled.
            if cell.jobs.get(job.id).status in (JobStatus.QUEUED, JobStatus.RUNNING):
                await ctl.cancel_job(job.id, "trial ended")
            if ctl.state is State.ABORTED:
                await ctl.command(Command.CLEAR)
                await _wait(lambda: ctl.state is State.STOPPED, 30.0)
            # One trial is one job of one pick: it may take several attempts (a produce skipped,
            # a missed grasp); the cycle time is the device time of all of them.
            new = ctl.records[n_before:]
            record = new[-1] if new else None
            success = next((r for r in new if r.outcome is PickOutcome.SUCCESS), None)
            if success is not None:
                summary.successes += 1
                summary.cycles_s.append(sum(r.cycle_s or 0.0 for r in new))
                record = success
            elif record is not None:
                # The informative failure: a starved cell (nothing left to try) follows the
                # attempt that says why the produce could not be picked.
                telling = [r for r in new if r.outcome is not PickOutcome.NO_PRODUCE] or new
                record = telling[0]
                summary.failures[_failure_key(record)] += 1
            else:
                # The job ended before a pick began (e.g. a fault on the way to the observation
                # pose): say how, from the job and the cell state.
                ended = cell.jobs.get(job.id)
                why = ended.reason or f"{ended.status.value}, cell {ctl.state.value}: {ctl.reason}"
                summary.failures[f"no_record:{why}"] += 1
            if record is not None:
                for key, into in (("plan_ms", summary.plan_ms), ("target_ms", summary.target_ms)):
                    ms = record.perception.get(key)
                    if ms is not None:
                        into.append(float(ms))
                err = record.truth.get("normal_err_deg")
                if err is not None and math.isfinite(err):
                    summary.normal_err_deg.append(float(err))
            if progress is not None:
                progress(i + 1, record)
    finally:
        await cell.close()
    summary.wall_s = time.monotonic() - t_wall
    return summary


def run_trials(
    config: CellConfig,
    *,
    produce: str,
    scene: SceneKind,
    trials: int,
    seed: int,
    holder: str = "h1",
    progress: Callable[[int, PickRecord | None], None] | None = None,
) -> TrialSummary:
    """Run ``trials`` seeded picks (see the module docstring) and summarise them."""
    if trials < 1:
        raise ValueError("trials must be >= 1")
    if holder not in config.planning.holders:
        raise ValueError(f"holder {holder!r} is not configured (have: {', '.join(config.planning.holders)})")
    return asyncio.run(
        _run(config, produce=produce, scene=scene, trials=trials, seed=seed, holder=holder, progress=progress)
    )
