"""The cell state machine: one asyncio task owns the cell, its drivers and its jobs.

Two observable levels (``docs/packml.md``):

* the **PackML state** (:mod:`.packml`), changed by commands and by the end of acting states;
* the **pick phase** inside Execute (:class:`~rog_cell.cell.records.PickPhase`).

Rules this module keeps:

* Stop, Hold, Suspend, Abort (and cancelling the running job) **stop the robot first** — a pause
  where the robot has one (Hold, Suspend), else a motion stop on the driver — then change state.
* **Hold and Suspend keep the pick.** The pick waits where it is with the produce in the gripper;
  Unhold (Unsuspend) continues the same pick from where the arm stopped (the paused robot resumes;
  a braked one follows the rest of the planned segment, see :mod:`.recovery`).
* **Stop, Abort and a fault halt the motion at once and keep the gripper closed** on what it
  holds. The cut-short pick is *parked*. The way back puts the produce down with planned, checked
  motions, never by opening the gripper where the arm stands: Reset (from Stopped) finishes the
  parked pick into its holder when it can, else sets the produce down on the table spot
  (``recovery.put_down_xy_m``); a cancelled running job's produce goes to the table spot at once.
  A Reset that would move produce still in the gripper needs the operator's confirmation
  (``confirm_put_down`` from the dashboard, or the configured local input); ``put_down`` can ask
  for ``table`` or, explicitly, ``release_here``.
* A device fault in any phase stops the robot and ends in Aborted with the reason; Clear
  (→ Stopped) and Reset (→ Idle) bring the cell back; nothing resumes motion by itself.
* **Never a dead task.** Any error in the cell's own task or the pick task ends in Aborted with
  the reason (the traceback is logged); a supervisor restarts the cell's task if it ever dies and
  :attr:`CellController.task_error` says so. :meth:`CellController.abort` lets the service fault
  the cell from outside (a failing database).
* No produce found → Suspended (starved); Unsuspend retries.
* Safety, always: where the robot driver watches its controller's safety state
  (:class:`~.devices.SafetyWatch`), an e-stop, protective stop, collision, latched fault or lost
  state stream — whenever it happens, not only when a motion starts — ends the running pick
  (the driver has already stopped the arm) and the cell goes to Aborted with the controller's
  reason; a pause raised at the controller goes to Held (Unhold continues).
* Every state change, phase change, pick result and job change is published on the event bus
  (:mod:`.events`) with a sequence number; every attempt is handed to ``progress_listeners`` when
  it starts (before any motion) and at every phase, and to ``record_listeners`` when it ends.

Work arrives through :class:`~rog_cell.cell.jobs.JobQueue`. A job is done when it has
``count`` successful placements; it fails after ``max_failed_attempts`` consecutive failed
attempts. When the queue is empty the cell waits in Execute (phase ``None``), unless
``complete_when_idle`` is set, in which case Execute completes (→ Completing → Complete).
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import time
from collections import deque
from collections.abc import Awaitable, Callable, Mapping
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field, replace
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray

from .devices import DeviceFault, RobotFault, SafetyEvent, SafetyWatch
from .errors import CellError
from .events import EventBus
from .jobs import Job, JobNotFound, JobQueue, JobSpec, JobStateError, JobStatus
from .packml import Command, CommandRefused, State, allowed_commands, apply_command, state_complete
from .pick import PickContext, PickInterrupted, PickProgress, PickRunner
from .records import STARVED_OUTCOMES, PickOutcome, PickPhase, PickRecord
from .recovery import ProduceInGripper, RecoveryStep, put_down_motions, retreat_motions

__all__ = [
    "CellController",
    "CellStatus",
    "ConfirmationRequired",
    "Counters",
    "PutDown",
    "ResetRefused",
    "SpeedOverrideRefused",
    "UnknownHolder",
]

PutDown = Literal["auto", "table", "release_here"]
"""How the way back puts down produce still in the gripper: ``auto`` (into the pick's holder when
the rest of its plan can run, else the table spot), ``table`` (the table spot), ``release_here``
(open the gripper where the arm is: only on the operator's explicit request)."""
StopKind = Literal["hold", "stop"]
"""What asked for a stop: ``hold`` (Hold, Suspend) or ``stop`` (Stop, Abort, a fault, a cancelled job)."""

log = logging.getLogger("rog_cell.cell")


class UnknownHolder(JobStateError):
    """A job names a holder that is not taught."""


class SpeedOverrideRefused(CellError):
    """A speed override outside (0, the configured maximum] %.

    Attributes:
        maximum_pct: the configured maximum (``motion.speed_override_pct``).
    """

    def __init__(self, requested_pct: float, maximum_pct: float) -> None:
        self.requested_pct = requested_pct
        self.maximum_pct = maximum_pct
        super().__init__(
            f"speed override {requested_pct:g} % refused: a remote override may only lower the speed "
            f"within (0, {maximum_pct:g}] % (motion.speed_override_pct)"
        )


class ResetRefused(CellError):
    """Reset is refused while something it needs is missing (e.g. the database is failing)."""


class ConfirmationRequired(CellError):
    """Reset would move produce still in the gripper and nobody confirmed it."""


@dataclass
class _Parked:
    """A pick cut short with the produce in the gripper: its job, its record and how far it got."""

    job_id: str
    record: PickRecord
    progress: PickProgress


@dataclass
class Counters:
    """Production counters (PackML-style): picks processed and defective, per produce."""

    processed: int = 0
    succeeded: int = 0
    defective: int = 0
    per_produce: dict[str, int] = field(default_factory=dict)

    def to_json(self) -> dict[str, Any]:
        return {
            "processed": self.processed,
            "succeeded": self.succeeded,
            "defective": self.defective,
            "per_produce": dict(self.per_produce),
        }


@dataclass(frozen=True)
class CellStatus:
    """A snapshot of the cell for the API and the streams."""

    state: State
    phase: PickPhase | None
    job_id: str | None
    allowed: tuple[Command, ...]
    reason: str | None
    counters: dict[str, Any]
    last_seq: int
    holding_produce: bool = False
    """The gripper holds produce (a Reset then needs the operator's confirmation)."""


class CellController:
    """The PackML cell: owns the pick runner, the job loop and the state.

    Args:
        ctx: devices, planner and hooks a pick uses.
        jobs: where work comes from.
        holders: holder id → taught flange pose ``T_base_co*`` (read at the start of each pick).
        events: the bus everything is published on.
        complete_when_idle: Execute completes when the queue is empty (demo runs).
        max_failed_attempts: consecutive failed attempts after which a job fails.
        records_kept: recent pick records held in :attr:`records` (``None``: all of them, for
            a bounded run such as a demo; the long-running service bounds it).
    """

    def __init__(
        self,
        ctx: PickContext,
        jobs: JobQueue,
        holders: Callable[[], Mapping[str, NDArray[np.float64]]],
        events: EventBus,
        *,
        complete_when_idle: bool = False,
        max_failed_attempts: int = 3,
        records_kept: int | None = None,
    ) -> None:
        self.ctx = ctx
        self.jobs = jobs
        self._holders = holders
        self.events = events
        self.complete_when_idle = complete_when_idle
        self.max_failed_attempts = max_failed_attempts
        self.state = State.STOPPED
        self.phase: PickPhase | None = None
        self.reason: str | None = None
        self.counters = Counters()
        self.records: list[PickRecord] | deque[PickRecord] = (
            [] if records_kept is None else deque(maxlen=records_kept)
        )
        """The most recent attempts (the service bounds it; its store keeps them all)."""
        self._faulted_pick: tuple[Job, PickRecord, PickProgress] | None = None
        """The attempt a fault cut short, until :meth:`_fault` has stopped the robot and kept it."""
        self._parked: _Parked | None = None
        self._current_record: PickRecord | None = None
        self.current_job_id: str | None = None
        self.last_plan: Any = None
        self.last_perception: Any = None
        self.last_frame: Any = None
        self.record_listeners: list[Callable[[PickRecord], None]] = []
        """Called with every attempt when it has ended (and the job has counted it)."""
        self.progress_listeners: list[Callable[[PickRecord], None]] = []
        """Called with the attempt in progress: at its start (before any motion) and every phase."""
        self.stop_listeners: list[Callable[[StopKind, float], None]] = []
        """Called after every commanded stop with its kind (:data:`StopKind`) and how long it took
        to stand still, wall s (the arm; for ``stop`` the gripper's stop too)."""
        self.durable: Callable[[], Awaitable[None]] | None = None
        """Awaited before every motion of a pick: the attempt's record is stored by then."""
        self.reset_checks: list[Callable[[], str | None]] = []
        """Each returns why a Reset must be refused now, or ``None``."""
        self.confirm_input: Callable[[], bool] | None = None
        """A local confirmation input (``True`` while pressed) accepted in place of the dashboard's."""
        self.task_error: str | None = None
        """The last error that ended the cell's own task (the supervisor restarted it)."""
        self.task_restarts = 0
        self._wake = asyncio.Event()
        self._work = asyncio.Event()
        self._released = asyncio.Event()
        self._released.set()
        """Set while not held: Hold and Suspend clear it, Unhold and Unsuspend set it again."""
        self._paused = False
        """The robot was paused (controller-side) by Hold or Suspend."""
        self._task: asyncio.Task[None] | None = None
        self._execute_task: asyncio.Task[None] | None = None
        self._lock = asyncio.Lock()
        self._failed_in_a_row = 0
        self._interrupt_reason = "stopped"
        self._put_down: PutDown = "auto"
        self._own_executor: ThreadPoolExecutor | None = None
        self._closing = False
        self._halt = False
        """Set by a stop, abort or cancel: the pick loop starts nothing new."""
        self._safety_tasks: set[asyncio.Task[None]] = set()

    # -- lifecycle -----------------------------------------------------------------------------

    async def start(self) -> None:
        """Start the cell's task (the cell starts in Stopped and waits for Reset)."""
        if self.ctx.executor is None:
            self._own_executor = ThreadPoolExecutor(1, thread_name_prefix="cell-compute")
            self.ctx.executor = self._own_executor
            warm_up = getattr(self.ctx.segmenter, "warm_up", None)
            if callable(warm_up):  # build the segmenter's fast path before the first frame
                self._own_executor.submit(_logged, warm_up, "segmenter warm-up")
        if self._task is None:
            self._spawn_run()
            self._publish_state()
            if isinstance(self.ctx.robot, SafetyWatch):
                self.ctx.robot.add_safety_listener(self._safety_seen)

    def _spawn_run(self) -> None:
        self._task = asyncio.create_task(self._run(), name="cell")
        self._task.add_done_callback(self._run_ended)

    def _run_ended(self, task: asyncio.Task[None]) -> None:
        """The supervisor: the cell's task never ends by itself; if it dies, abort and restart it."""
        if task.cancelled() or self._closing or task is not self._task:
            return
        exc = task.exception()
        self.task_error = f"{type(exc).__name__}: {exc}" if exc is not None else "the cell task ended"
        self.task_restarts += 1
        log.error("cell: the cell task died (%s); restarting it in Aborted", self.task_error, exc_info=exc)
        self._halt = True
        self.phase = None
        with contextlib.suppress(Exception):
            self._set_state(State.ABORTED, f"internal error: {self.task_error}")
        self._spawn_run()

    @property
    def task_alive(self) -> bool:
        """The cell's own task runs."""
        return self._task is not None and not self._task.done()

    async def close(self) -> None:
        """Stop the robot and end the cell's task (idempotent)."""
        # The pick loop must end even if a cancellation is lost (Python 3.11's asyncio.wait_for
        # can swallow one that arrives as its wait ends): it starts nothing more once closing.
        self._closing = True
        self._halt = True
        await self._stop_motion()
        for task in (self._execute_task, self._task, *self._safety_tasks):
            if task is not None:
                task.cancel()
                with contextlib.suppress(asyncio.CancelledError, Exception):
                    await task
        self._execute_task = None
        self._task = None
        if self._own_executor is not None:
            self._own_executor.shutdown(wait=False, cancel_futures=True)
            self._own_executor = None
            self.ctx.executor = None

    # -- safety ----------------------------------------------------------------------------------

    def _safety_seen(self, event: SafetyEvent) -> None:
        """The robot driver saw a safety condition (it has already stopped the arm)."""
        if self._task is None:
            return
        task = asyncio.get_running_loop().create_task(self._on_safety(event), name="cell-safety")
        self._safety_tasks.add(task)
        task.add_done_callback(self._safety_tasks.discard)

    async def _on_safety(self, event: SafetyEvent) -> None:
        """A stop condition: the running pick ends, then Aborting → Aborted with the controller's
        reason. A pause at the controller: Holding → Held (from Execute)."""
        self.events.publish("safety", event.to_json())
        if event.stops:
            if self.state in (State.ABORTING, State.ABORTED):
                return
            async with self._lock:
                self._interrupt_reason = event.reason
                self._halt = True
                await self._cancel_execute()
                await self._fault(DeviceFault(event.reason, code=event.code, device=event.device))
        elif self.state in (State.EXECUTE, State.UNHOLDING):
            async with self._lock:
                self._interrupt_reason = event.reason
                self._halt = True
                await self._stop_motion()
                await self._cancel_execute()
                self._set_state(State.HOLDING, event.reason)

    # -- observation ---------------------------------------------------------------------------

    @property
    def holding_produce(self) -> bool:
        """Whether the gripper holds produce now (or a parked pick does)."""
        try:
            holding = bool(self.ctx.gripper.state().holding)
        except Exception:  # noqa: BLE001 - a gripper that cannot answer holds nothing we know of
            holding = False
        return holding or (self._parked is not None and self._parked.progress.holding)

    @property
    def parked_job_id(self) -> str | None:
        """The job of a pick cut short with the produce in the gripper, if any."""
        return None if self._parked is None else self._parked.job_id

    def status(self) -> CellStatus:
        return CellStatus(
            state=self.state,
            phase=self.phase,
            job_id=self.current_job_id,
            allowed=allowed_commands(self.state),
            reason=self.reason,
            counters=self.counters.to_json(),
            last_seq=self.events.last_seq,
            holding_produce=self.holding_produce,
        )

    def _publish_state(self) -> None:
        self.events.publish(
            "state",
            {
                "state": self.state.value,
                "reason": self.reason,
                "allowed": [c.value for c in allowed_commands(self.state)],
            },
        )

    def _set_state(self, state: State, reason: str | None = None) -> None:
        if state is self.state and reason == self.reason:
            return
        log.info("cell: %s -> %s%s", self.state.value, state.value, f" ({reason})" if reason else "")
        self.state = state
        if reason is not None or state in (State.IDLE, State.EXECUTE, State.STOPPED):
            self.reason = reason
        self._publish_state()
        self._wake.set()

    def _set_phase(self, phase: PickPhase | None, details: Mapping[str, Any] | None = None) -> None:
        self.phase = phase
        data: dict[str, Any] = {
            "phase": None if phase is None else phase.value,
            "job_id": self.current_job_id,
        }
        if details and "plan" in details:
            self.last_plan = details["plan"]
        data["time_s"] = self.ctx.clock()
        self.events.publish("phase", data)
        if phase is not None and self._current_record is not None:
            self._progress(self._current_record)

    def _progress(self, record: PickRecord) -> None:
        for listener in self.progress_listeners:
            try:
                listener(record)
            except Exception:  # noqa: BLE001 - recording must never stop the pick
                log.exception("cell: a progress listener failed")

    async def _checkpoint(self) -> None:
        """Store the attempt as it is now and wait (briefly) until it is durable."""
        if self._current_record is not None:
            self._progress(self._current_record)
        if self.durable is not None:
            try:
                await self.durable()
            except Exception:  # noqa: BLE001 - a slow store must not stop the pick
                log.exception("cell: waiting for the store failed")

    # -- commands ------------------------------------------------------------------------------

    async def command(
        self, command: Command | str, *, confirm_put_down: bool = False, put_down: PutDown = "auto"
    ) -> State:
        """Apply a PackML command.

        Args:
            confirm_put_down: Reset only: the operator confirms the motion that puts down produce
                still in the gripper.
            put_down: Reset only: how to put it down (:data:`PutDown`).

        Returns:
            The state the command led to (an acting state; it completes by itself).

        Raises:
            CommandRefused: not accepted in the current state (the state is unchanged).
            ResetRefused: Reset while a reset check fails (e.g. the database is failing).
            ConfirmationRequired: Reset with produce in the gripper and no confirmation.
        """
        cmd = Command(command)
        async with self._lock:
            new_state = apply_command(self.state, cmd)
            if cmd is Command.RESET:
                self._check_reset(confirm_put_down)
                self._put_down = put_down
            if cmd in (Command.HOLD, Command.SUSPEND):
                # The robot stops first (paused where it can be); the pick waits with its produce.
                self._interrupt_reason = f"{cmd.value} command"
                await self._hold_motion()
            elif cmd in (Command.STOP, Command.ABORT):
                # The robot stops first, then the running pick is cancelled (and parked when the
                # gripper holds its produce), then the state changes. The halt flag keeps the pick
                # loop from starting anything new in between.
                self._interrupt_reason = f"{cmd.value} command"
                self._halt = True
                self._paused = False
                await self._stop_motion()
                self._released.set()
                await self._cancel_execute()
            self._set_state(new_state, reason=f"{cmd.value} command")
            return new_state

    @property
    def speed_override_pct(self) -> float:
        """The speed override motions are planned at now, %."""
        return self.ctx.planner.speed_override_pct

    @property
    def max_speed_override_pct(self) -> float:
        """The configured maximum (``motion.speed_override_pct``): no remote request exceeds it."""
        return float(self.ctx.config.motion.speed_override_pct)

    def set_speed_override(self, speed_override_pct: float, *, source: str) -> float:
        """Set the speed override for every motion planned from now on (safety-relevant: only
        values in (0, the configured maximum] are accepted, so a remote request can only lower
        the speed, or raise it back up to the maximum).

        Returns:
            The new override, %.

        Raises:
            SpeedOverrideRefused: outside (0, ``max_speed_override_pct``].
        """
        pct = float(speed_override_pct)
        maximum = self.max_speed_override_pct
        if not (0.0 < pct <= maximum):  # NaN fails too
            raise SpeedOverrideRefused(pct, maximum)
        self.ctx.planner.set_speed_override(pct)
        self.events.publish("speed", {"speed_override_pct": pct, "source": source})
        log.info("cell: speed override %.1f %% (%s)", pct, source)
        return pct

    async def abort(self, reason: str, *, device: str = "cell") -> None:
        """Fault the cell from outside (e.g. a failing database): stop, then Aborted with ``reason``.
        The stop goes out before anything waits (a command holding the cell's lock included)."""
        if self.state not in (State.ABORTING, State.ABORTED):
            self._halt = True
            await self._stop_motion()
        async with self._lock:
            if self.state in (State.ABORTING, State.ABORTED):
                return
            self._interrupt_reason = reason
            self._halt = True
            self._paused = False
            await self._stop_motion()
            self._released.set()
            await self._cancel_execute()
            await self._fault(DeviceFault(reason, device=device))

    def _check_reset(self, confirmed: bool) -> None:
        for check in self.reset_checks:
            why = check()
            if why is not None:
                raise ResetRefused(f"reset refused: {why}")
        if self.holding_produce and not (confirmed or self._local_confirmation()):
            raise ConfirmationRequired(
                "produce is still in the gripper: Reset moves it (into its holder or onto the table "
                "spot); confirm the put-down in the dashboard or with the local confirm input"
            )

    def _local_confirmation(self) -> bool:
        if self.confirm_input is None:
            return False
        try:
            return bool(self.confirm_input())
        except Exception:  # noqa: BLE001 - an unreadable input confirms nothing
            log.exception("cell: the local confirm input could not be read")
            return False

    async def submit(self, spec: JobSpec) -> Job:
        """Queue a job (the holder must be taught)."""
        if spec.holder not in self._holders():
            raise UnknownHolder(f"holder {spec.holder!r} is not taught")
        job = self.jobs.submit(spec)
        self._publish_job(job)
        self._work.set()
        return job

    async def cancel_job(self, job_id: str, reason: str = "cancelled") -> Job:
        """Cancel a job; if it is running, the robot stops first and the pick is cut short (its
        produce, if held, is then set down on the table spot by a planned motion)."""
        async with self._lock:
            job = self.jobs.get(job_id)
            if job.status is JobStatus.RUNNING and self.current_job_id == job_id:
                self._interrupt_reason = f"job cancelled ({reason})"
                self._halt = True
                self._paused = False
                await self._stop_motion()
                await self._cancel_execute()
                job = self.jobs.cancel(job_id, reason)
                self.current_job_id = None
                self._publish_job(job)
                if self.state is State.EXECUTE:
                    self._spawn_execute()
                return job
            job = self.jobs.cancel(job_id, reason)
            self._publish_job(job)
            return job

    def _publish_job(self, job: Job) -> None:
        self.events.publish(
            "job",
            {
                "job_id": job.id,
                "status": job.status.value,
                "succeeded": job.succeeded,
                "attempts": job.attempts,
                "count": job.spec.count,
                "reason": job.reason,
                "external_ref": job.spec.external_ref,
            },
        )

    async def _stop_motion(self) -> None:
        """Stop the robot and the gripper, each in isolation so one failure cannot block the other.

        The gripper stops where it is: it never opens on a stop."""
        t0 = time.perf_counter()
        for name, stop in (("robot", self.ctx.robot.stop), ("gripper", self.ctx.gripper.stop)):
            try:
                await stop()
            except Exception as exc:  # noqa: BLE001 - a stop must never raise past here
                log.error("cell: %s stop failed: %s", name, exc)
        self._stopped("stop", time.perf_counter() - t0)

    def _stopped(self, kind: StopKind, seconds: float) -> None:
        for listener in self.stop_listeners:
            try:
                listener(kind, seconds)
            except Exception:  # noqa: BLE001 - a listener must never fail a stop
                log.exception("cell: a stop listener failed")

    async def _hold_motion(self) -> None:
        """Hold: no new motion starts; the arm pauses (controller-side) or brakes to standstill."""
        self._released.clear()
        robot = self.ctx.robot
        pause = getattr(robot, "pause", None)
        t0 = time.perf_counter()
        try:
            if callable(pause) and getattr(robot, "can_pause", True) and robot.is_moving():
                await pause()
                self._paused = True
            else:
                await robot.stop()
        except Exception as exc:  # noqa: BLE001 - the arm must stop even if the pause fails
            log.error("cell: pausing the robot failed (%s); stopping it", exc)
            self._paused = False
            with contextlib.suppress(Exception):
                await robot.stop()
        self._stopped("hold", time.perf_counter() - t0)

    async def _release_hold(self) -> None:
        """Unhold/Unsuspend: a paused robot resumes its motion; a held pick continues."""
        if self._paused:
            self._paused = False
            resume = getattr(self.ctx.robot, "resume", None)
            if callable(resume):
                await resume()
        self._released.set()

    async def _cancel_execute(self) -> None:
        task = self._execute_task
        self._execute_task = None
        if task is not None and not task.done():
            task.cancel()
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await task
        self.phase = None

    # -- the cell's task -----------------------------------------------------------------------

    async def _run(self) -> None:
        while True:
            self._wake.clear()
            state = self.state
            try:
                if state is State.RESETTING:
                    await self._do_reset()
                elif state is State.STARTING:
                    self._set_state(state_complete(state))
                elif state is State.EXECUTE:
                    if self._execute_task is None or self._execute_task.done():
                        self._spawn_execute()
                elif state in (State.HOLDING, State.SUSPENDING):
                    self._set_state(state_complete(state), self.reason)
                elif state in (State.STOPPING, State.ABORTING):
                    await self._stop_motion()
                    if state is State.STOPPING:
                        self._requeue_current()
                    else:
                        self._interrupt_current()
                    self._set_state(state_complete(state), self.reason)
                elif state in (State.UNHOLDING, State.UNSUSPENDING, State.COMPLETING):
                    if state is not State.COMPLETING:
                        await self._release_hold()
                    if state is State.UNSUSPENDING:
                        self.ctx.excluded_px.clear()  # Unsuspend retries every produce
                    self._set_state(state_complete(state))
                elif state is State.CLEARING:
                    await self._do_clear()
            except DeviceFault as exc:
                await self._fault(exc)
            except Exception as exc:  # an internal error must never leave the cell wedged
                log.exception("cell: internal error in state %s", state.value)
                await self._fault(DeviceFault(f"internal error: {type(exc).__name__}: {exc}", device="cell"))
            await self._wake.wait()

    async def _do_reset(self) -> None:
        """Resetting: refuse while the robot still reports a fault; put down produce still in the
        gripper (confirmed with the command); then → Idle."""
        state = self.ctx.robot.state()
        if state.fault is not None:
            raise DeviceFault(f"robot still faulted: {state.fault}", code=state.fault_code, device="robot")
        for check in self.reset_checks:
            why = check()
            if why is not None:
                raise DeviceFault(f"reset refused: {why}", device="cell")
        self._halt = False
        try:
            await self._put_down_held(self._put_down)
        except PickInterrupted:
            return  # Stop or Abort during the put-down: that command sets the state
        finally:
            self._put_down = "auto"
        if self.state is not State.RESETTING:
            return
        self._failed_in_a_row = 0
        self._set_state(state_complete(State.RESETTING))

    async def _do_clear(self) -> None:
        """Clearing: reset latched device faults (the arm does not move)."""
        await self.ctx.robot.reset_fault()
        reset_gripper = getattr(self.ctx.gripper, "reset_fault", None)
        if callable(reset_gripper):
            reset_gripper()
        self._set_state(state_complete(State.CLEARING))

    def _requeue_current(self) -> None:
        if self.current_job_id is None:
            return
        with contextlib.suppress(JobNotFound):
            job = self.jobs.get(self.current_job_id)
            if job.status is JobStatus.RUNNING:
                job = self.jobs.update(replace(job, status=JobStatus.QUEUED, reason="stopped; queued again"))
                self._publish_job(job)
        self.current_job_id = None

    def _interrupt_current(self) -> None:
        """Abort: the running job is interrupted (the MES or an operator may resume it)."""
        if self.current_job_id is None:
            return
        with contextlib.suppress(JobNotFound):
            job = self.jobs.get(self.current_job_id)
            if job.status is JobStatus.RUNNING:
                ended = replace(
                    job, status=JobStatus.INTERRUPTED, finished_at=time.time(), reason=self._interrupt_reason
                )
                job = self.jobs.update(ended)
                self._publish_job(job)
        self.current_job_id = None

    async def _fault(self, exc: BaseException) -> None:
        """A fault: stop motion first, then Aborting → Aborted with the reason (never raises)."""
        await self._stop_motion()
        self._paused = False
        self._released.set()
        reason = f"{getattr(exc, 'device', '') or 'device'} fault: {exc}"
        code = getattr(exc, "code", None)
        if code is not None:
            reason += f" (code {code})"
        try:
            self.events.publish("fault", {"reason": reason, "code": code})
            faulted, self._faulted_pick = self._faulted_pick, None
            if faulted is not None:  # the pick the fault cut short (the robot is stopped by now)
                job, record, progress = faulted
                record.reason = reason
                self._park_or_account(job, record, progress)
            if self.current_job_id is not None:
                with contextlib.suppress(JobNotFound):
                    job = self.jobs.get(self.current_job_id)
                    if job.status is JobStatus.RUNNING:
                        job = self.jobs.update(
                            replace(job, status=JobStatus.FAILED, finished_at=time.time(), reason=reason)
                        )
                        self._publish_job(job)
        except Exception:  # noqa: BLE001 - the cell must reach Aborted whatever the bookkeeping does
            log.exception("cell: bookkeeping of a fault failed")
        self.current_job_id = None
        self.phase = None
        if self.state not in (State.ABORTING, State.ABORTED):
            self._set_state(State.ABORTING, reason)
        self._set_state(State.ABORTED, reason)

    # -- Execute -------------------------------------------------------------------------------

    def _spawn_execute(self) -> None:
        self._halt = False
        self._execute_task = asyncio.create_task(self._execute(), name="cell-execute")

    async def _execute(self) -> None:
        try:
            await self._execute_loop()
        except asyncio.CancelledError:
            raise
        except DeviceFault as exc:
            self._execute_task = None
            await self._fault(exc)
        except Exception as exc:  # an internal error must not leave the robot moving
            log.exception("cell: internal error in Execute")
            self._execute_task = None
            await self._fault(DeviceFault(f"internal error: {type(exc).__name__}: {exc}", device="cell"))

    def _runner(self) -> PickRunner:
        return PickRunner(
            self.ctx,
            self._set_phase,
            halted=lambda: self._halt,
            on_perceived=self._perceived,
            held=lambda: not self._released.is_set(),
            until_released=self._released.wait,
            checkpoint=self._checkpoint,
        )

    async def _return_to_work(self) -> None:
        """Before the first pick after a start: put down a parked pick's produce (a cancelled
        job's), then go to the observation pose with checked motions."""
        if self._parked is not None:
            await self._put_down_held("auto")
        if self.ctx.gripper.state().holding:
            raise DeviceFault(
                "produce is in the gripper at the start of Execute: Stop, then Reset with a confirmed "
                "put-down",
                device="gripper",
            )
        steps = retreat_motions(self.ctx.planner, np.asarray(self.ctx.robot.state().q, dtype=np.float64))
        # The last leg (checked above) is the runner's own joint motion to the observation pose,
        # so a Hold on the way waits and resumes like any pick motion.
        await self._run_steps([s for s in steps if s.label != "observation pose"])
        await self._runner().move_to_joints(self.ctx.planner.q_observe)

    async def _run_steps(self, steps: list[RecoveryStep]) -> None:
        """Execute a checked way back; a stop cuts it short (:class:`PickInterrupted`)."""
        for step in steps:
            if self._halt:
                raise PickInterrupted("stop requested")
            if step.kind == "open":
                await self.ctx.gripper.open()
                continue
            assert step.motion is not None
            outcome = await self.ctx.robot.execute(step.motion, timeout_s=step.motion.duration + 5.0)
            if not outcome.completed:
                raise PickInterrupted(f"{step.label}: motion stopped")

    async def _put_down_held(self, how: PutDown) -> None:
        """Put down whatever the gripper holds (a parked pick's produce first) — see the module
        docstring. Raises :class:`PickInterrupted` when a stop cuts it short."""
        parked = self._parked
        holding_now = bool(self.ctx.gripper.state().holding)
        if not holding_now:
            # Nothing in the fingers any more (it slipped, or someone took it): nothing to put down.
            self._resolve_parked("the gripper no longer holds the produce", placed=False)
            return
        q_now = np.asarray(self.ctx.robot.state().q, dtype=np.float64)
        if how == "release_here":
            self.events.publish("put_down", {"how": "release_here", "job_id": self.parked_job_id})
            await self.ctx.gripper.open()
            self._resolve_parked("released where the arm stood (the operator asked for it)", placed=False)
            return
        progress = parked.progress if parked is not None else None
        if parked is not None and progress is not None and how == "auto" and self._can_finish(parked):
            job = self.jobs.get(parked.job_id)
            previous, self.current_job_id = self.current_job_id, job.id
            self._current_record = parked.record
            runner = self._runner()
            self.events.publish("put_down", {"how": "holder", "job_id": job.id, "holder": progress.holder_id})
            try:
                await runner.finish(parked.record, progress)
            finally:
                self._current_record = None
                self.current_job_id = previous
            self._parked = None
            self._set_phase(None)
            self._account(job, parked.record)
            return
        produce = (
            ProduceInGripper.from_plan(progress.plan)
            if progress is not None and progress.plan is not None
            else ProduceInGripper.from_width(self.ctx.gripper.state().width_m)
        )
        steps = put_down_motions(self.ctx.planner, q_now, produce)
        spot = [float(v) for v in self.ctx.config.recovery.put_down_xy_m]
        self.events.publish("put_down", {"how": "table", "job_id": self.parked_job_id, "spot_xy_m": spot})
        await self._run_steps(steps)
        self._resolve_parked(f"set down on the table at {spot} m during recovery", placed=False)

    def _can_finish(self, parked: _Parked) -> bool:
        """Whether a parked pick can still be finished into its holder."""
        progress = parked.progress
        if progress.plan is None or progress.segment is None or progress.released or not progress.holding:
            return False
        if progress.holder_id not in self._holders():
            return False
        try:
            job = self.jobs.get(parked.job_id)
        except JobNotFound:
            return False
        return job.status is not JobStatus.CANCELLED

    def _resolve_parked(self, reason: str, *, placed: bool) -> None:
        parked, self._parked = self._parked, None
        if parked is None:
            return
        record = parked.record
        record.outcome = PickOutcome.PLACED if placed else PickOutcome.INTERRUPTED
        record.reason = f"{record.reason}; {reason}" if record.reason else reason
        with contextlib.suppress(JobNotFound):
            self._account(self.jobs.get(parked.job_id), record)

    def _park_or_account(self, job: Job, record: PickRecord, progress: PickProgress) -> None:
        """A cut-short attempt: parked while the gripper holds its produce, else counted now."""
        if record.phases and record.phases[-1].end_s is None:
            record.phases[-1].end_s = self.ctx.clock()
        if progress.holding and not progress.released:
            self._parked = _Parked(job.id, record, progress)
            self._progress(record)
            return
        with contextlib.suppress(JobNotFound):
            self._account(job, record)

    async def _execute_loop(self) -> None:
        recovered = False
        while not self._halt and not self._closing:
            await self._released.wait()  # held or suspended between picks: nothing new starts
            if self.state is not State.EXECUTE or self._halt or self._closing:
                return
            if self._parked is not None and not recovered:
                # A cut-short pick's produce (a cancelled job's) goes down before anything else.
                try:
                    await self._return_to_work()
                except PickInterrupted:
                    return
                recovered = True
                continue
            job = self._current_or_next_job()
            if job is None:
                if self.complete_when_idle:
                    self._set_phase(None)
                    self._set_state(state_complete(State.EXECUTE), "queue empty")
                    return
                await self._wait_for_work()
                continue
            holders = self._holders()
            if job.spec.holder not in holders:
                self._finish_job(job, JobStatus.FAILED, f"holder {job.spec.holder!r} is not taught")
                continue
            if not recovered:
                try:
                    await self._return_to_work()
                except PickInterrupted:
                    return  # a stop arrived during the way back
                recovered = True
                continue  # the way back may have ended the job in hand: look again
            line = self.ctx.line
            if line is not None:
                # Wait for the line before the attempt exists: no record, no motion without a tray.
                await line.wait_for_infeed()
                await line.wait_for_tray()
                if self._halt or self.state is not State.EXECUTE:
                    return
            runner = self._runner()
            record = PickRecord(job_id=job.id, attempt=job.attempts + 1, started_at=time.time())
            self._current_record = record
            # The attempt exists, durably, before anything happens: a crash while observing (no
            # motion yet, so no motion's checkpoint) still leaves its record.
            await self._checkpoint()
            produce = None if job.spec.produce == "any" else job.spec.produce
            try:
                await runner.run(
                    record,
                    produce=produce,
                    holder_id=job.spec.holder,
                    T_base_co_star=holders[job.spec.holder],
                )
            except PickInterrupted:
                record.outcome, record.reason = PickOutcome.INTERRUPTED, "motion stopped"
                self._current_record = None
                self._park_or_account(job, record, runner.progress)
                continue
            except asyncio.CancelledError:
                # Stop, Abort or a cancelled job: the robot is already stopped. Keep the record
                # of the cut-short pick (parked with its produce), then let the cancellation through.
                record.outcome = PickOutcome.INTERRUPTED
                record.reason = f"interrupted: {self._interrupt_reason}"
                self._current_record = None
                self._park_or_account(job, record, runner.progress)
                raise
            except Exception as exc:
                # A device fault or an internal error: _execute stops the robot first, then
                # _fault keeps this cut-short attempt with the fault as its reason.
                record.outcome, record.reason = PickOutcome.INTERRUPTED, f"fault: {exc}"
                if record.phases and record.phases[-1].end_s is None:
                    record.phases[-1].end_s = self.ctx.clock()
                self._current_record = None
                self._faulted_pick = (job, record, runner.progress)
                raise
            finally:
                self.last_perception = runner.perception
                self.last_frame = runner.frame
                if runner.plan is not None:
                    self.last_plan = runner.plan
            self._current_record = None
            self._set_phase(None)
            self._account(job, record)
            if job.spec.clear_table and record.outcome in STARVED_OUTCOMES:
                continue  # the table is empty: that job is done, the next one runs
            if record.outcome in STARVED_OUTCOMES and self.state is State.EXECUTE:
                self._set_state(State.SUSPENDING, f"starved: {record.reason}")
                self._set_state(state_complete(State.SUSPENDING), f"starved: {record.reason}")
                return

    def _perceived(self, frame: Any, result: Any) -> None:
        """The newest capture and its perception result, for the viewer (before the pick moves)."""
        self.last_frame = frame
        self.last_perception = result
        self.events.publish(
            "perception",
            {"job_id": self.current_job_id, "status": result.status, "reason": result.reason},
        )

    def _current_or_next_job(self) -> Job | None:
        if self.current_job_id is not None:
            with contextlib.suppress(JobNotFound):
                job = self.jobs.get(self.current_job_id)
                if job.status is JobStatus.RUNNING:
                    return job
            self.current_job_id = None
        job = self.jobs.next_queued()
        if job is None:
            return None
        job = self.jobs.update(
            replace(job, status=JobStatus.RUNNING, started_at=job.started_at or time.time())
        )
        self.current_job_id = job.id
        self._failed_in_a_row = 0
        self._publish_job(job)
        return job

    async def _wait_for_work(self) -> None:
        # asyncio.wait, not wait_for: on Python 3.11 a cancellation that meets wait_for's timeout
        # can come out as a TimeoutError (and be lost), leaving the task running after close().
        self._work.clear()
        waiter = asyncio.ensure_future(self._work.wait())
        try:
            await asyncio.wait({waiter}, timeout=0.5)
        finally:
            waiter.cancel()
        # Idle in Execute nothing moves, so no motion reports a fault: look at the arm itself
        # (an e-stop pressed between jobs must abort the cell, not wait for the next job).
        robot = self.ctx.robot.state()
        if robot.fault is not None:
            raise RobotFault(f"while idle: {robot.fault}", code=robot.fault_code, device="robot")

    def _account(self, job: Job, record: PickRecord) -> None:
        """Count an ended attempt: the record first (listeners store it), then the job."""
        self.records.append(record)
        for listener in self.record_listeners:
            try:
                listener(record)
            except Exception:  # noqa: BLE001 - recording must never stop the cell
                log.exception("cell: a record listener failed")
        c = self.counters
        placed = record.outcome in (PickOutcome.SUCCESS, PickOutcome.PLACED, PickOutcome.MISPLACED)
        if placed:
            c.processed += 1
            if record.produce:
                c.per_produce[record.produce] = c.per_produce.get(record.produce, 0) + 1
        if record.succeeded:
            c.succeeded += 1
            self._failed_in_a_row = 0
        elif record.outcome is not PickOutcome.INTERRUPTED:
            if placed:
                c.defective += 1
            self._failed_in_a_row += 1
        self.events.publish("pick", record.to_json() | {"plan": None, "perception": record.perception})
        job = self.jobs.get(job.id)
        job = self.jobs.update(
            replace(job, attempts=job.attempts + 1, succeeded=job.succeeded + (1 if record.succeeded else 0))
        )
        if job.status not in (JobStatus.RUNNING, JobStatus.QUEUED):
            # A parked pick of a job that ended meanwhile: counted; an interrupted or failed job
            # whose placements now reach its count has succeeded.
            if job.succeeded >= job.spec.count and job.status in (JobStatus.INTERRUPTED, JobStatus.FAILED):
                self._finish_job(job, JobStatus.SUCCEEDED, None)
            else:
                self._publish_job(job)
        elif job.succeeded >= job.spec.count:
            self._finish_job(job, JobStatus.SUCCEEDED, None)
        elif job.spec.clear_table and record.outcome in STARVED_OUTCOMES:
            self._finish_job(job, JobStatus.SUCCEEDED, "table cleared")
        elif job.spec.clear_table and _nothing_pickable(record):
            left = tuple(
                {"reason": str(s.get("reason", "")), "detail": str(s.get("detail", ""))}
                for s in (record.plan or {}).get("skipped", [])
            ) or ({"reason": record.outcome.value, "detail": record.reason},)
            reasons = ", ".join(sorted({x["reason"] for x in left}))
            job = self.jobs.update(replace(job, left=left))
            self._finish_job(job, JobStatus.FAILED, f"{len(left)} produce left on the table ({reasons})")
        elif self._failed_in_a_row >= self.max_failed_attempts and record.outcome not in STARVED_OUTCOMES:
            self._finish_job(
                job, JobStatus.FAILED, f"{self._failed_in_a_row} failed attempts: {record.reason}"
            )
        else:
            self._publish_job(job)

    def _finish_job(self, job: Job, status: JobStatus, reason: str | None) -> None:
        job = self.jobs.update(replace(job, status=status, finished_at=time.time(), reason=reason))
        if self.current_job_id == job.id:
            self.current_job_id = None
        self.ctx.excluded_px.clear()
        self._failed_in_a_row = 0
        self._publish_job(job)


def _logged(fn: Callable[[], object], what: str) -> None:
    """Run ``fn`` in a worker; an error is logged (the work it prepares is redone when needed)."""
    try:
        fn()
    except Exception:  # noqa: BLE001 - background preparation must never surface
        log.exception("cell: %s failed", what)


__all__ += ["CommandRefused"]


_UNPICKABLE = frozenset(
    {PickOutcome.PLAN_FAILED, PickOutcome.TOO_WIDE, PickOutcome.NO_ROOT_VISIBLE, PickOutcome.TOO_FEW_POINTS}
)


def _nothing_pickable(record: PickRecord) -> bool:
    """An attempt that tried every produce its frame showed and could pick none of them."""
    return record.outcome in _UNPICKABLE and bool(record.perception.get("tried_all"))
