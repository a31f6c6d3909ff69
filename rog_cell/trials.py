"""Seeded pick-place trials on the simulated cell, through the real state machine.

Each trial puts a fresh seeded scene on the simulated table, submits a job for the requested
produce and runs the :class:`~rog_cell.cell.controller.CellController` until the job ends or the
cell starves. The simulated world judges every attempt (:mod:`rog_cell.drivers.sim.physics.world`
for ``sim.world: physics``): success = the settled root within 20° of straight down inside the
holder, with no collision. Cases:

* ``single`` — one produce, dropped and settled (physical world; the kinematic world draws one);
  a one-pick job. Per-pick success over **every** produce, wide ones included.
* ``clear`` — clear the table: a cluster of 2–8 produce, dropped and settled; one clear-the-table
  job (it ends when the table is empty, or with a reason for each produce left). The fraction
  placed root-down, the attempts per produce and the collisions.
* ``drawn`` — the old drawn scenes (root tilted 30–70°, at most 47 mm wide; not settled), one
  pick: a **pickable-only** subset, reported only as such.

Cycle times are **simulated** seconds with the devices timed as the real ones (gripper, camera,
arm at the configured limits; the controller's own computation at its real duration): a produce's
cycle runs from the start of its first observation to the start of the next, retries included.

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

from rog_cell.assembly import SceneSpec, SimCell, build_sim_cell, make_scene
from rog_cell.cell.config import CellConfig
from rog_cell.cell.jobs import JobSpec, JobStatus
from rog_cell.cell.packml import ACTING_STATES, Command, State
from rog_cell.cell.records import PickOutcome, PickRecord

__all__ = ["Case", "TrialSummary", "run_trials", "with_overrides", "clutter_counts"]

Case = Literal["single", "clear", "drawn"]

_WAIT_STEP_S = 0.005
_UP_DOWN_DEG = 25.0


@dataclass
class TrialSummary:
    """Outcome of a set of trials of one case (cycle times in simulated seconds)."""

    produce: str
    case: str
    estimator: str
    world: str
    trials: int
    produce_total: int = 0
    """Produce put on the tables (``trials`` for one-produce cases)."""
    placed_ok: int = 0
    """Produce placed root-down inside a holder, without a collision."""
    trial_successes: int = 0
    """Trials whose job placed every produce it asked for."""
    cycles_s: list[float] = field(default_factory=list)
    """Per placed produce: its attempts' device time (observation to next observation)."""
    plan_ms: list[float] = field(default_factory=list)
    """Planning (``Planner.plan_pick``: every IK, trajectory and check) of each planned attempt, ms."""
    target_ms: list[float] = field(default_factory=list)
    """Building the planner's input from the frame (body and neighbour points) per attempt, ms."""
    normal_err_deg: list[float] = field(default_factory=list)
    failures: Counter[str] = field(default_factory=Counter)
    """Why produce were not placed root-down: the telling failure of each (see :func:`failure_key`)."""
    attempts: int = 0
    """Pick attempts (records), retries and skips included."""
    collisions_per_trial: list[int] = field(default_factory=list)
    """Collisions (robot part, object) the world recorded in each trial."""
    widths_m: list[float] = field(default_factory=list)
    """True width of every produce put on the tables, m."""
    settled_tilt_deg: dict[str, list[float]] = field(default_factory=dict)
    """Per produce kind: the root's angle from straight up of every produce at the trial's start."""
    scene_cpu_s: list[float] = field(default_factory=list)
    """CPU time to make each table scene (for the physical world: drop and settle), s."""
    judge_wait_s: list[float] = field(default_factory=list)
    """Simulated time the judge waited after an attempt for the released produce to settle, s."""
    trial_sim_wall_moved: list[tuple[float, float, bool]] = field(default_factory=list)
    """Per trial: simulated s, wall s, and whether the arm moved past the observation (a pick
    that got as far as a grasp); for the real-time factor of trials that moved."""
    spannable_total: int = 0
    """Produce the gripper can span (true width at most its stroke)."""
    spannable_ok: int = 0
    """Of those, placed root-down without a collision."""
    wider_than_stroke: int = 0
    """Produce wider than the stroke (truth)."""
    refused_too_wide: int = 0
    """Produce the cell refused before any motion as too wide (the MES is told)."""
    regrasped: int = 0
    """Placed root-down produce turned in two grasps through a cradle."""
    cycles_direct_s: list[float] = field(default_factory=list)
    """Cycles of placed produce placed in one grasp."""
    cycles_regrasp_s: list[float] = field(default_factory=list)
    """Cycles of placed produce turned in two grasps."""
    regrasp_plan_ms: list[float] = field(default_factory=list)
    """Planning of a two-grasp sequence (both grasps, before any motion), ms."""
    peak_grip_force_n: list[float] = field(default_factory=list)
    """Per judged attempt: the world's largest finger squeeze on a produce, N."""
    drop_height_m: list[float] = field(default_factory=list)
    """Per judged release: the fall of the produce's lowest point to where it came to rest, m."""
    grip_force_over: int = 0
    """Judged attempts whose peak squeeze exceeded the produce profile's ``max_grip_force_n``."""
    drop_over: int = 0
    """Judged releases whose fall exceeded the produce profile's ``max_drop_height_m``."""
    sim_s: float = 0.0
    wall_s: float = 0.0

    @property
    def success_rate(self) -> float:
        """Produce placed root-down over produce put on the tables."""
        return self.placed_ok / self.produce_total if self.produce_total else 0.0

    @property
    def sim_rtf(self) -> float:
        """Simulated seconds per wall second of the whole run."""
        return self.sim_s / self.wall_s if self.wall_s > 0 else 0.0

    @property
    def sim_rtf_moved(self) -> float | None:
        """Simulated over wall seconds of the trials in which the arm went for a grasp."""
        moved = [(s, w) for s, w, m in self.trial_sim_wall_moved if m]
        wall = sum(w for _, w in moved)
        return sum(s for s, _ in moved) / wall if wall > 0 else None

    def to_json(self) -> dict[str, Any]:
        def med(v: list[float]) -> float | None:
            return statistics.median(v) if v else None

        return {
            "produce": self.produce,
            "case": self.case,
            "estimator": self.estimator,
            "world": self.world,
            "trials": self.trials,
            "produce_total": self.produce_total,
            "placed_ok": self.placed_ok,
            "success_rate": self.success_rate,
            "trial_successes": self.trial_successes,
            "attempts_per_produce": self.attempts / self.produce_total if self.produce_total else None,
            "collisions_per_trial": statistics.mean(self.collisions_per_trial)
            if self.collisions_per_trial
            else 0.0,
            "cycle_s_mean": statistics.mean(self.cycles_s) if self.cycles_s else None,
            "cycle_s_median": med(self.cycles_s),
            "plan_ms_median": med(self.plan_ms),
            "target_ms_median": med(self.target_ms),
            "normal_err_median_deg": med(self.normal_err_deg),
            "judge_wait_s_mean": statistics.mean(self.judge_wait_s) if self.judge_wait_s else 0.0,
            "scene_cpu_s_median": med(self.scene_cpu_s),
            "scene_cpu_s_max": max(self.scene_cpu_s) if self.scene_cpu_s else None,
            "sim_rtf": self.sim_rtf,
            "sim_rtf_moved": self.sim_rtf_moved,
            "spannable_total": self.spannable_total,
            "spannable_ok": self.spannable_ok,
            "success_spannable": self.spannable_ok / self.spannable_total if self.spannable_total else None,
            "wider_than_stroke": self.wider_than_stroke,
            "refused_too_wide": self.refused_too_wide,
            "regrasped": self.regrasped,
            "cycle_s_direct_median": med(self.cycles_direct_s),
            "cycle_s_regrasp_median": med(self.cycles_regrasp_s),
            "regrasp_plan_ms_median": med(self.regrasp_plan_ms),
            "peak_grip_force_n_max": max(self.peak_grip_force_n) if self.peak_grip_force_n else None,
            "drop_height_mm_max": 1e3 * max(self.drop_height_m) if self.drop_height_m else None,
            "grip_force_over": self.grip_force_over,
            "drop_over": self.drop_over,
            "failures": dict(self.failures),
        }


def settled_tilt_fractions(tilts_deg: list[float]) -> dict[str, float]:
    """Fractions of roots within 25° of straight up, within 25° of straight down, and between."""
    n = len(tilts_deg)
    if n == 0:
        return {"up": 0.0, "down": 0.0, "between": 0.0}
    up = sum(1 for t in tilts_deg if t <= _UP_DOWN_DEG) / n
    down = sum(1 for t in tilts_deg if t >= 180.0 - _UP_DOWN_DEG) / n
    return {"up": up, "down": down, "between": 1.0 - up - down}


def with_overrides(
    config: CellConfig,
    *,
    time_scale: float | None = None,
    estimator: str | None = None,
    calibrated: bool | None = None,
    world: str | None = None,
    gripper_timing: str | None = None,
) -> CellConfig:
    """A copy of ``config`` with the simulated time scale, the root estimator, the simulated world
    and/or the simulated gripper's timing replaced.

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
    if world is not None:
        out = out.model_copy(update={"sim": out.sim.model_copy(update={"world": world})})
    if gripper_timing is not None:
        out = out.model_copy(update={"gripper": out.gripper.model_copy(update={"timing": gripper_timing})})
    return out


def clutter_counts(seed: int, trials: int) -> list[int]:
    """Produce per cluttered table, 2..8, seeded."""
    return [2 + (seed * 7919 + i * 104729) % 7 for i in range(trials)]


async def _wait(predicate: Callable[[], bool], timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while not predicate():
        if time.monotonic() > deadline:
            return False
        await asyncio.sleep(_WAIT_STEP_S)
    return True


def failure_key(record: PickRecord) -> str:
    """A short key for why an attempt did not place its produce root-down."""
    score = record.score or {}
    reason = str(score.get("reason", ""))
    if reason.startswith("collision:"):
        return reason
    if record.outcome is PickOutcome.MISPLACED:
        return f"misplaced:{reason}"
    if record.outcome is PickOutcome.PLAN_FAILED:
        reasons = sorted({r["reason"] for r in (record.plan or {}).get("rejections", [])})
        return "plan_failed:" + "+".join(reasons[:3])
    return record.outcome.value


def _collisions(record: PickRecord) -> int:
    return len((record.score or {}).get("collisions", []))


async def _run_job(
    cell: SimCell, produce: str, holder: str, count: int, *, clear_table: bool = False
) -> tuple[list[PickRecord], str | None]:
    """Submit one job and run it to its end (or until the cell starves or aborts); with
    ``clear_table`` a clear-the-table job (``count`` bounds its placements)."""
    ctl = cell.controller
    # The previous job's end may still be on its way (Completing after the queue ran empty): a job
    # submitted then would find the cell Complete a moment later, never started. Wait it out.
    await _wait(lambda: ctl.state not in ACTING_STATES, 30.0)
    if ctl.state in (State.STOPPED, State.COMPLETE):
        await ctl.command(Command.RESET)
        await _wait(lambda: ctl.state is State.IDLE, 30.0)
    if ctl.state is State.SUSPENDED:
        await ctl.command(Command.UNSUSPEND)
        await _wait(lambda: ctl.state is not State.SUSPENDED, 30.0)
    job = await ctl.submit(
        JobSpec(produce=produce, holder=holder, count=count, clear_table=clear_table)  # type: ignore[arg-type]
    )
    if ctl.state is State.IDLE:
        await ctl.command(Command.START)
    n_before = len(ctl.records)
    await _wait(
        lambda: (
            cell.jobs.get(job.id).status not in (JobStatus.QUEUED, JobStatus.RUNNING)
            or ctl.state in (State.SUSPENDED, State.ABORTED, State.COMPLETE)
        ),
        1800.0,
    )
    # A starved cell (nothing graspable) ends the trial; the job is cancelled.
    if cell.jobs.get(job.id).status in (JobStatus.QUEUED, JobStatus.RUNNING):
        await ctl.cancel_job(job.id, "trial ended")
    why = None
    ended = cell.jobs.get(job.id)
    if ctl.state is State.ABORTED:
        why = f"aborted: {ctl.reason}"
        await ctl.command(Command.CLEAR)
        await _wait(lambda: ctl.state is State.STOPPED, 30.0)
    elif ended.reason:
        why = ended.reason
    return list(ctl.records[n_before:]), why


def _scene_for(cell: SimCell, config: CellConfig, case: Case, kind: str, count: int, seed: int) -> None:
    if case == "drawn":
        cell.world.load_scene(make_scene(config, SceneSpec(kind=kind, count=count), seed))
    else:
        cell.new_scene(seed, kind=kind, count=count)


async def _run(
    config: CellConfig,
    *,
    produce: str,
    case: Case,
    trials: int,
    seed: int,
    holder: str,
    progress: Callable[[int, PickRecord | None], None] | None,
) -> TrialSummary:
    kind = produce if produce in ("tomato", "onion") else "mixed"
    counts = clutter_counts(seed, trials) if case == "clear" else [1] * trials
    cell = build_sim_cell(config, seed=seed, complete_when_idle=True, restock=False)
    summary = TrialSummary(
        produce=produce,
        case=case,
        estimator=config.perception.estimator,
        world=config.sim.world,
        trials=trials,
    )
    await cell.start()
    t_wall = time.monotonic()
    t_sim = cell.clock.now()
    try:
        for i in range(trials):
            t_cpu = time.process_time()
            _scene_for(cell, config, case, kind, counts[i], seed + i)
            summary.scene_cpu_s.append(time.process_time() - t_cpu)
            for p in cell.world.scene.produce:
                summary.widths_m.append(p.width_m)
                tilt = math.degrees(math.acos(max(-1.0, min(1.0, float(p.T_base_obj[2, 2])))))
                summary.settled_tilt_deg.setdefault(p.kind, []).append(tilt)
            summary.produce_total += counts[i]
            t_trial_wall, t_trial_sim = time.monotonic(), cell.clock.now()
            records, why = await _run_job(cell, produce, holder, counts[i], clear_table=case == "clear")
            summary.trial_sim_wall_moved.append(
                (
                    cell.clock.now() - t_trial_sim,
                    time.monotonic() - t_trial_wall,
                    any(r.score is not None for r in records),
                )
            )
            summary.attempts += len(records)
            ok = [r for r in records if r.outcome is PickOutcome.SUCCESS]
            summary.placed_ok += len(ok)
            stroke = float(getattr(config.gripper, "stroke_m", 0.05))
            widths = [p.width_m for p in cell.world.scene.produce]
            placed_idx = {
                int(r.score["produce_index"])
                for r in ok
                if r.score is not None and r.score.get("produce_index") is not None
            }
            for j, w in enumerate(widths):
                if w <= stroke:
                    summary.spannable_total += 1
                    summary.spannable_ok += int(j in placed_idx)
                else:
                    summary.wider_than_stroke += 1
            summary.refused_too_wide += sum(1 for r in records if r.outcome is PickOutcome.TOO_WIDE)
            summary.regrasped += sum(1 for r in ok if r.regrasp)
            for r in records:
                scores = [*r.checks.get("missed_scores", []), *([r.score] if r.score is not None else [])]
                profile = config.planning.profiles.get(str(r.produce))
                for sc in {id(x): x for x in scores}.values():
                    peak = sc.get("peak_grip_force_n")
                    if peak is not None:
                        summary.peak_grip_force_n.append(float(peak))
                        summary.grip_force_over += int(
                            profile is not None and peak > profile.max_grip_force_n
                        )
                    drop = sc.get("drop_height_m")
                    if drop is not None:
                        summary.drop_height_m.append(float(drop))
                        summary.drop_over += int(profile is not None and drop > profile.max_drop_height_m)
                ms = r.perception.get("regrasp_plan_ms")
                if ms is not None:
                    summary.regrasp_plan_ms.append(float(ms))
            summary.trial_successes += int(len(ok) >= counts[i])
            summary.collisions_per_trial.append(sum(_collisions(r) for r in records))
            # Each placed produce's cycle: its attempts since the previous placement.
            pending = 0.0
            for r in records:
                pending += r.cycle_s or 0.0
                if r.outcome is PickOutcome.SUCCESS:
                    summary.cycles_s.append(pending)
                    (summary.cycles_regrasp_s if r.regrasp else summary.cycles_direct_s).append(pending)
                    pending = 0.0
            failed = [r for r in records if r.outcome is not PickOutcome.SUCCESS]
            telling = [r for r in failed if r.outcome is not PickOutcome.NO_PRODUCE] or failed
            left = counts[i] - len(ok)
            if left > 0:
                if telling:
                    for r in telling[:left]:
                        summary.failures[failure_key(r)] += 1
                    if len(telling) < left:
                        summary.failures[failure_key(telling[-1])] += left - len(telling)
                else:
                    summary.failures[f"no_record:{why}"] += left
            for r in records:
                for key, into in (("plan_ms", summary.plan_ms), ("target_ms", summary.target_ms)):
                    ms = r.perception.get(key)
                    single_grasp_plan = r.plan is not None and "segments" in r.plan and not r.regrasp
                    if ms is not None and (key != "plan_ms" or single_grasp_plan):
                        into.append(float(ms))  # single-grasp plans (regrasps: regrasp_plan_ms)
                if r.score is not None:
                    summary.judge_wait_s.append(float(r.score.get("waited_s", 0.0)))
                err = r.truth.get("normal_err_deg")
                if err is not None and math.isfinite(err):
                    summary.normal_err_deg.append(float(err))
            if progress is not None:
                progress(i + 1, records[-1] if records else None)
    finally:
        summary.sim_s = cell.clock.now() - t_sim
        summary.wall_s = time.monotonic() - t_wall
        await cell.close()
    return summary


def run_trials(
    config: CellConfig,
    *,
    produce: str,
    case: Case,
    trials: int,
    seed: int,
    holder: str = "h1",
    progress: Callable[[int, PickRecord | None], None] | None = None,
) -> TrialSummary:
    """Run ``trials`` seeded trials of ``case`` (see the module docstring) and summarise them."""
    if trials < 1:
        raise ValueError("trials must be >= 1")
    if case not in ("single", "clear", "drawn"):
        raise ValueError(f"case must be single, clear or drawn, got {case!r}")
    if holder not in config.planning.holders:
        raise ValueError(f"holder {holder!r} is not configured (have: {', '.join(config.planning.holders)})")
    return asyncio.run(
        _run(config, produce=produce, case=case, trials=trials, seed=seed, holder=holder, progress=progress)
    )
