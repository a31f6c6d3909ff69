"""The cell state machine on the simulated cell: picks end root-down, Stop/Hold/Abort stop the robot
first, faults abort with the reason, starvation suspends, events are sequenced."""

from __future__ import annotations

import asyncio
import time
from collections.abc import Callable
from dataclasses import replace

import numpy as np
import pytest

from rog_cell.assembly import SceneSpec, SimCell, build_sim_cell, make_scene
from rog_cell.cell import pick as pick_module
from rog_cell.cell.config import load_config
from rog_cell.cell.controller import ConfirmationRequired
from rog_cell.cell.jobs import JobSpec, JobStatus
from rog_cell.cell.packml import Command, CommandRefused, State
from rog_cell.cell.perception.segmentation import Instance
from rog_cell.cell.perception.truth_segmenter import TruthSegmenter
from rog_cell.cell.records import PickOutcome, PickPhase
from rog_cell.cell.rgbd import RgbdFrame

ENV = {
    "ROG_CELL_ROBOT__TIME_SCALE": "10",
    "ROG_CELL_PERCEPTION__SEGMENTER__BACKEND": "truth",
    "ROG_CELL_SIM__WORLD": "kinematic",
}
"""The state machine's tests run on the kinematic world (fast, no contacts); the physical world
has its own tests (``test_physics_world.py``) and a cell test below."""


def make_cell(seed: int = 3, **kw: object) -> SimCell:
    cfg = load_config(None, env=ENV)
    return build_sim_cell(cfg, scene=make_scene(cfg, SceneSpec(kind="tomato"), seed), seed=seed, **kw)  # type: ignore[arg-type]


async def wait_for(pred: Callable[[], bool], timeout_s: float = 30.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not pred():
        if time.monotonic() > deadline:
            raise AssertionError("condition not reached in time")
        await asyncio.sleep(0.002)


async def ready(cell: SimCell) -> None:
    await cell.start()
    await cell.controller.command(Command.RESET)
    await wait_for(lambda: cell.controller.state is State.IDLE)


async def run_one_tomato_job(cell: SimCell) -> str:
    """Start ``cell`` (made with ``complete_when_idle``), run one one-tomato job until the cell is
    Complete, close it; returns the job's id."""
    ctl = cell.controller
    await ready(cell)
    job = await ctl.submit(JobSpec(produce="tomato", holder="h1", count=1))
    await ctl.command(Command.START)
    await wait_for(lambda: ctl.state is State.COMPLETE)
    await cell.close()
    return job.id


def test_seeded_job_places_produce_root_down() -> None:
    async def scenario() -> None:
        cell = make_cell(complete_when_idle=True)
        ctl = cell.controller
        job_id = await run_one_tomato_job(cell)
        assert cell.jobs.get(job_id).status is JobStatus.SUCCEEDED
        record = ctl.records[-1]
        assert record.outcome is PickOutcome.SUCCESS
        assert record.score is not None and record.score["root_down_error_deg"] < 20.0
        phases = [p.phase for p in record.phases]
        assert phases == list(PickPhase)  # observe … home, in order
        assert all(p.end_s is not None and p.end_s >= p.start_s for p in record.phases)
        assert record.plan is not None and set(record.plan["waypoints"]) >= {"wp0", "wp1", "wp2", "wp5"}
        assert record.truth["normal_err_deg"] < 10.0
        assert ctl.counters.succeeded == 1 and ctl.counters.per_produce == {"tomato": 1}
        # Every state, phase, pick and job event has a strictly increasing sequence number.
        seqs = [e.seq for e in cell.events.since(0)]
        assert seqs == sorted(seqs) and len(set(seqs)) == len(seqs)
        kinds = {e.kind for e in cell.events.since(0)}
        assert {"state", "phase", "pick", "job"} <= kinds

    asyncio.run(scenario())


def test_refused_command_leaves_the_state_unchanged() -> None:
    async def scenario() -> None:
        cell = make_cell()
        await cell.start()
        with pytest.raises(CommandRefused) as info:
            await cell.controller.command(Command.START)
        assert info.value.state is State.STOPPED
        assert Command.RESET in info.value.allowed
        assert cell.controller.state is State.STOPPED
        await cell.close()

    asyncio.run(scenario())


async def _mid_reorient(cell: SimCell) -> None:
    """Start a one-produce job and wait until the arm carries the produce (reorient, moving)."""
    ctl = cell.controller
    await ctl.command(Command.START)
    await wait_for(lambda: ctl.phase is PickPhase.REORIENT and cell.robot.is_moving())
    assert cell.gripper.state().holding


async def _still(cell: SimCell) -> np.ndarray:
    """The arm is at rest and stays where it is (nothing moves by itself)."""
    assert not cell.robot.is_moving()
    assert np.all(cell.robot.state().qd == 0.0)
    q = cell.robot.state().q.copy()
    await asyncio.sleep(0.2)
    assert np.array_equal(cell.robot.state().q, q)
    return q


def test_hold_pauses_the_pick_with_the_produce_and_unhold_finishes_the_same_pick() -> None:
    async def scenario() -> None:
        cell = make_cell()
        ctl = cell.controller
        await ready(cell)
        job = await ctl.submit(JobSpec(produce="tomato", holder="h1", count=1))
        await _mid_reorient(cell)
        await ctl.command(Command.HOLD)
        # The command returns once the robot has stopped; the gripper keeps the produce.
        await _still(cell)
        await wait_for(lambda: ctl.state is State.HELD)
        assert cell.gripper.state().holding and cell.world.carried_index is not None
        assert cell.jobs.get(job.id).status is JobStatus.RUNNING
        assert ctl.records == [] and ctl.phase is PickPhase.REORIENT
        await ctl.command(Command.UNHOLD)
        await wait_for(lambda: cell.jobs.get(job.id).status is JobStatus.SUCCEEDED)
        # One attempt, the same pick, placed root-down into the holder.
        assert len(ctl.records) == 1
        record = ctl.records[0]
        assert record.outcome is PickOutcome.SUCCESS and record.placed, record.reason
        assert [p.phase for p in record.phases] == list(PickPhase)
        assert cell.jobs.get(job.id).attempts == 1
        await cell.close()

    asyncio.run(scenario())


@pytest.mark.parametrize(
    ("command", "put_down"),
    [(Command.STOP, "auto"), (Command.ABORT, "table"), (Command.ABORT, "release_here")],
)
def test_stop_and_abort_halt_at_once_keep_the_produce_and_reset_puts_it_down(
    command: Command, put_down: str
) -> None:
    """Stop / Abort mid-motion: the robot stops first and the gripper stays closed. Reset needs the
    operator's confirmation; then Stop's way back finishes the pick into its holder, Abort's (asked
    for the table) sets the produce down on the table spot. Neither opens the gripper in the air."""

    async def scenario() -> None:
        cell = make_cell()
        ctl = cell.controller
        await ready(cell)
        job = await ctl.submit(JobSpec(produce="tomato", holder="h1", count=1))
        await _mid_reorient(cell)
        await ctl.command(command)
        await _still(cell)
        final = State.STOPPED if command is Command.STOP else State.ABORTED
        await wait_for(lambda: ctl.state is final)
        assert cell.gripper.state().holding and cell.world.carried_index is not None
        assert ctl.holding_produce and ctl.parked_job_id == job.id
        # Stop queues the job again; Abort interrupts it (the MES or an operator may resume it).
        expected = JobStatus.QUEUED if command is Command.STOP else JobStatus.INTERRUPTED
        assert cell.jobs.get(job.id).status is expected
        if command is Command.ABORT:
            await ctl.command(Command.CLEAR)
            await wait_for(lambda: ctl.state is State.STOPPED)
        with pytest.raises(ConfirmationRequired):
            await ctl.command(Command.RESET)
        assert ctl.state is State.STOPPED and cell.gripper.state().holding
        if command is Command.STOP:
            # The local confirm input (a push button at the cell) confirms in place of the dashboard.
            ctl.confirm_input = lambda: True
            await ctl.command(Command.RESET)
            await wait_for(lambda: ctl.state is State.IDLE)
            job_now = cell.jobs.get(job.id)
            assert job_now.succeeded == 1 and job_now.status is JobStatus.SUCCEEDED
            record = ctl.records[-1]
            assert record.outcome is PickOutcome.SUCCESS and record.placed, record.reason
            assert cell.world.judgements[-1].holder == "h1" and cell.world.judgements[-1].success
        elif put_down == "release_here":
            # Only on the operator's explicit request: the gripper opens where the arm stands.
            index = cell.world.carried_index
            q = cell.robot.state().q.copy()
            await ctl.command(Command.RESET, confirm_put_down=True, put_down="release_here")
            await wait_for(lambda: ctl.state is State.IDLE)
            assert np.array_equal(cell.robot.state().q, q) and index in cell.world.placed
            assert "released where the arm stood" in ctl.records[-1].reason
            await cell.close()
            return
        else:
            index = cell.world.carried_index
            await ctl.command(Command.RESET, confirm_put_down=True, put_down="table")
            await wait_for(lambda: ctl.state is State.IDLE)
            assert cell.world.carried_index is None and not cell.gripper.state().holding
            holder, produce = cell.world.placed[index]
            spot = np.asarray(cell.config.recovery.put_down_xy_m)
            assert holder is None and np.linalg.norm(produce.center_base[:2] - spot) < 0.03
            r = float(np.max(produce.semi_axes_m))
            assert produce.center_base[2] < cell.config.planning.table.height_m + 2 * r + 0.01
            record = ctl.records[-1]
            assert record.outcome is PickOutcome.INTERRUPTED and "table" in record.reason
            assert cell.jobs.get(job.id).status is JobStatus.INTERRUPTED
        # The way back ends at the observation pose, at rest.
        assert np.allclose(cell.robot.state().q, cell.planner.q_observe, atol=1e-6)
        assert not cell.robot.is_moving()
        await cell.close()

    asyncio.run(scenario())


def test_driver_fault_ends_in_aborted_with_the_reason_and_clear_reset_recover() -> None:
    async def scenario() -> None:
        cell = make_cell()
        ctl = cell.controller
        await ready(cell)
        job = await ctl.submit(JobSpec(produce="tomato", holder="h1", count=1))
        await ctl.command(Command.START)
        await wait_for(lambda: ctl.phase is PickPhase.TRANSFER)
        cell.robot.inject_fault("protective_stop")
        await wait_for(lambda: ctl.state is State.ABORTED)
        assert ctl.reason is not None and "protective stop" in ctl.reason and "1001" in ctl.reason
        assert not cell.robot.is_moving()
        assert cell.jobs.get(job.id).status is JobStatus.FAILED
        fault_events = [e for e in cell.events.since(0) if e.kind == "fault"]
        assert fault_events and fault_events[-1].data["code"] == 1001
        # The cut-short attempt is kept (parked: the gripper holds its produce), with the fault as
        # its reason and its open phase closed.
        assert ctl.parked_job_id == job.id and ctl.records == []
        record = ctl._parked.record  # type: ignore[union-attr]
        assert record.job_id == job.id and record.outcome is PickOutcome.INTERRUPTED
        assert "protective stop" in record.reason and record.phases[-1].end_s is not None
        # Reset is refused until Clear; Clear → Stopped (the arm never moves); the gripper kept the
        # produce, so Reset needs a confirmation and then finishes the pick into its holder.
        q = cell.robot.state().q.copy()
        assert cell.gripper.state().holding
        with pytest.raises(CommandRefused):
            await ctl.command(Command.RESET)
        await ctl.command(Command.CLEAR)
        await wait_for(lambda: ctl.state is State.STOPPED)
        assert cell.robot.state().fault is None
        assert np.array_equal(cell.robot.state().q, q)
        with pytest.raises(ConfirmationRequired):
            await ctl.command(Command.RESET)
        await ctl.command(Command.RESET, confirm_put_down=True)
        await wait_for(lambda: ctl.state is State.IDLE)
        assert not cell.gripper.state().holding and cell.world.judgements[-1].holder == "h1"
        assert ctl.records[-1].placed and cell.jobs.get(job.id).succeeded == 1
        await cell.close()

    asyncio.run(scenario())


def test_starved_cell_suspends_and_unsuspend_retries() -> None:
    async def scenario() -> None:
        cfg = load_config(None, env=ENV)
        empty = make_scene(cfg, SceneSpec(kind="tomato"), 5)
        cell = build_sim_cell(cfg, scene=empty, seed=5, restock=False)
        cell.world.load_scene(type(empty)(table=empty.table, lighting=empty.lighting, produce=()))
        ctl = cell.controller
        await ready(cell)
        job = await ctl.submit(JobSpec(produce="any", holder="h1", count=1))
        await ctl.command(Command.START)
        await wait_for(lambda: ctl.state is State.SUSPENDED)
        assert ctl.reason is not None and "starved" in ctl.reason
        assert ctl.records[-1].outcome is PickOutcome.NO_PRODUCE
        # Produce arrives; Unsuspend retries and the job completes.
        cell.world.load_scene(make_scene(cfg, SceneSpec(kind="onion"), 6))
        await ctl.command(Command.UNSUSPEND)
        await wait_for(lambda: cell.jobs.get(job.id).status is JobStatus.SUCCEEDED)
        assert ctl.records[-1].outcome is PickOutcome.SUCCESS
        await cell.close()

    asyncio.run(scenario())


def test_cancelling_the_running_job_stops_the_robot_and_sets_its_produce_down() -> None:
    async def scenario() -> None:
        cell = make_cell()
        ctl = cell.controller
        await ready(cell)
        job = await ctl.submit(JobSpec(produce="tomato", holder="h1", count=2))
        await ctl.command(Command.START)
        await wait_for(lambda: ctl.phase is PickPhase.REORIENT and cell.robot.is_moving())
        index = cell.world.carried_index
        assert index is not None
        cancelled = await ctl.cancel_job(job.id)
        assert cancelled.status is JobStatus.CANCELLED
        assert ctl.state is State.EXECUTE  # the cell waits for the next job
        # The cancelled job's produce goes down on the table spot (planned), then the arm waits at
        # the observation pose.
        await wait_for(lambda: index in cell.world.placed and not cell.robot.is_moving())
        assert cell.world.placed[index][0] is None and not cell.gripper.state().holding
        await wait_for(lambda: bool(ctl.records) and ctl.parked_job_id is None)
        assert np.allclose(cell.robot.state().q, cell.planner.q_observe, atol=1e-6)
        assert ctl.records[-1].outcome is PickOutcome.INTERRUPTED
        assert cell.jobs.get(job.id).status is JobStatus.CANCELLED
        await cell.close()

    asyncio.run(scenario())


def test_unknown_holder_is_refused_at_submit() -> None:
    async def scenario() -> None:
        cell = make_cell()
        from rog_cell.cell.controller import UnknownHolder

        with pytest.raises(UnknownHolder):
            await cell.controller.submit(JobSpec(produce="tomato", holder="nope", count=1))

    asyncio.run(scenario())


class _FewRootPixels:
    """Ground-truth masks, except that produce 1 (scored highest, so chosen first) keeps only a
    few root pixels: too few for a plane fit."""

    @classmethod
    def for_frame(cls, frame: RgbdFrame) -> _FewRootPixels:
        return cls(frame)

    def __init__(self, frame: RgbdFrame) -> None:
        assert frame.truth is not None
        self._truth = frame.truth
        self._inner = TruthSegmenter(frame.truth)

    def segment(self, rgb: np.ndarray, depth_m: np.ndarray) -> list[Instance]:
        out = []
        first_root = self._truth.root_mask == 1
        first_body = (self._truth.instance_mask == 1) | first_root
        for inst in self._inner.segment(rgb, depth_m):
            if inst.cls == "root" and np.array_equal(inst.mask, first_root):
                vs, us = np.nonzero(inst.mask)
                few = np.zeros_like(inst.mask)
                few[vs[:10], us[:10]] = True
                inst = replace(inst, mask=few)
            elif inst.cls == "body":
                inst = replace(inst, score=1.0 if np.array_equal(inst.mask, first_body) else 0.9)
            out.append(inst)
        return out


@pytest.mark.parametrize("count", [1, 2])
def test_a_produce_whose_root_cannot_be_measured_is_skipped_for_the_next(
    monkeypatch: pytest.MonkeyPatch, count: int
) -> None:
    """The first choice's root has too few points: the next produce of the same capture is picked;
    with nothing else on the table the pick still says why (``too_few_points``)."""
    monkeypatch.setattr(pick_module, "TruthSegmenter", _FewRootPixels)

    async def scenario() -> None:
        cfg = load_config(None, env=ENV)
        first = make_scene(cfg, SceneSpec(kind="tomato"), 3)
        second = make_scene(cfg, SceneSpec(kind="tomato"), 4).produce[0]
        T = second.T_base_obj.copy()
        T[1, 3] -= 0.09  # well apart: neither is in the other's way
        scene = replace(first, produce=(first.produce[0], second.with_pose(T))[:count])
        cell = build_sim_cell(cfg, scene=scene, seed=3, complete_when_idle=True)
        ctl = cell.controller
        await ready(cell)
        await ctl.submit(JobSpec(produce="tomato", holder="h1", count=1))
        await ctl.command(Command.START)
        await wait_for(lambda: bool(ctl.records))
        await cell.close()
        record = ctl.records[0]
        if count == 2:
            assert record.outcome is PickOutcome.SUCCESS, record.reason
            assert record.truth["instance_id"] == 2  # the second produce, from the first capture
            assert record.perception["status"] == "ok"
            # Target building and planning are timed apart; planning is the plan_pick call.
            assert record.perception["target_ms"] > 0.0 and record.plan is not None
            assert record.perception["plan_ms"] >= record.plan["plan_ms"] > 0.0
        else:
            assert record.outcome is PickOutcome.TOO_FEW_POINTS
            assert "root points" in str(record.reason) and record.perception["status"] == "too_few_points"

    asyncio.run(scenario())


def test_the_attempt_is_durable_before_it_observes_and_every_write_of_the_release_says_placed() -> None:
    """What a crash could leave in the store: the attempt is made durable before its first phase
    (a crash while observing, before any motion's checkpoint, still finds it), and no write shows
    the release phase without the placement it stands for."""

    async def scenario() -> tuple[list[tuple[list[str], bool]], list[list[str]]]:
        cell = make_cell(complete_when_idle=True)
        ctl = cell.controller
        writes: list[tuple[list[str], bool]] = []
        durable_at: list[list[str]] = []  # the attempt's phases at each wait for the store
        ctl.progress_listeners.append(lambda r: writes.append(([p.phase.value for p in r.phases], r.placed)))

        async def durable() -> None:
            if writes:  # the attempt as just written (a checkpoint writes, then waits)
                durable_at.append(writes[-1][0])

        ctl.durable = durable
        job_id = await run_one_tomato_job(cell)
        assert cell.jobs.get(job_id).status is JobStatus.SUCCEEDED
        return writes, durable_at

    writes, durable_at = asyncio.run(scenario())
    assert durable_at and durable_at[0] == []  # durable before "observe" began
    released = [placed for phases, placed in writes if "release" in phases]
    assert released and all(released)
