"""The running service: the stores, the cell (hardware or simulated) and the streams, started together.

:meth:`CellService.open` (the app lifespan) does, in order:

1. open the database (migrations, files 0600); mark jobs left ``running`` by a previous process
   ``interrupted`` and close the pick attempts a crash cut short (an attempt whose produce was
   already released counts as placed, so it is never placed twice), recounting those jobs from
   their records; queued jobs stay queued; then start the store's writer thread;
2. seed the holders from the config into an empty database;
3. build the cell the config describes with :func:`~rog_cell.assembly.build_cell` — hardware
   drivers (a :class:`~rog_cell.assembly.Cell` with no world, against a real or emulated FR5),
   or the simulated cell — around the SQLite job queue and the persistent event bus (sequence
   numbers continue from the database);
4. keep the cell's holder map (cups), the planner's cups and cradles and, in a simulated cell,
   the world's in step with the holder store, store every pick attempt as it goes (before any
   motion, at every phase, at its end) with its annotated image (drawn off the loop), give the
   cell its line signals (``line``), start the cell — it starts in **Stopped** and waits for
   Reset/Start; nothing moves by itself — the status stream, the loop-lag probe, the robot-state
   watch and the retention pruning.

A store that fails for good (disk full, read-only, a lock held too long, the write buffer full)
faults the cell into Aborted with the reason; Reset is refused until the store answers again.

:meth:`CellService.close` stops the background tasks, the status stream and any manual motion,
closes the cell (the controller stops the robot first), writes what is buffered and closes the
database.
"""

from __future__ import annotations

import asyncio
import contextlib
import hashlib
import logging
import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from rog_cell.assembly import Cell, build_cell
from rog_cell.cell.calibration import CalibrationManager, CameraMount
from rog_cell.cell.config import CameraSimConfig, CellConfig
from rog_cell.cell.controller import UnknownHolder
from rog_cell.cell.jobs import Job, JobSpec, JobStateError
from rog_cell.cell.kinematics import fk_flange, ik_nearest
from rog_cell.cell.line import LineSignals
from rog_cell.cell.manual_motion import MANUAL_MOTION_STATES, ManualMotion, ManualMotionInvalid
from rog_cell.cell.records import PickRecord

from .auth import TokenRegistry, load_tokens
from .loop_lag import LoopLagProbe
from .metrics import Metrics, ServiceGauges
from .schemas import JobCreate
from .sessions import SessionStore
from .store import (
    Database,
    HolderKind,
    HolderRecord,
    HolderStore,
    IdempotencyConflict,
    PersistentEventBus,
    PickStore,
    PruneResult,
    SqliteJobQueue,
    StoreFull,
    StoreHealth,
    prune_op,
)
from .store.calibration import CalibrationStore
from .store.images import PickImageStore
from .store.json import dumps
from .streams import StatusBroadcaster

__all__ = ["CellService", "HolderInUse", "StoreUnavailable"]

log = logging.getLogger("rog_cell.server")

_STATE_STALE_S = 1.0
"""A robot state older than this (wall seconds) makes readiness degraded."""
_CLEAR_TABLE_MAX = 1000
"""A clear-the-table job without a ``count`` places at most this many."""
_DURABLE_WAIT_S = 0.5
"""How long a pick waits, before each motion, for its record to reach the database (when the
store is healthy; never while it is retrying or failing)."""


class HolderInUse(JobStateError):
    """A holder edit while the running job places into that holder."""


class StoreUnavailable(JobStateError):
    """The store is failing: new work is not taken (it could not be kept)."""


@dataclass
class CellService:
    """Everything the routes use (held in ``app.state.service``)."""

    config: CellConfig
    db: Database
    jobs: SqliteJobQueue
    events: PersistentEventBus
    picks: PickStore
    holders: HolderStore
    cell: Cell
    """The cell: hardware drivers, or the simulated cell (a subclass that adds the world)."""
    manual: ManualMotion
    status: StatusBroadcaster
    metrics: Metrics
    tokens: TokenRegistry
    calibration: CalibrationManager
    camera_mount: CameraMount
    """The active ``T_co_ca`` (configured, or the accepted hand-eye calibration)."""
    sessions: SessionStore = field(default_factory=lambda: SessionStore(12 * 3600.0))
    """Browser sessions (the cookie the dashboard gets at login)."""
    line: LineSignals = field(default_factory=lambda: LineSignals(CellConfig().line))
    """Tray present, tray full and infeed ready (the cell waits on them)."""
    images: PickImageStore = field(default_factory=lambda: PickImageStore(None))
    """The annotated image of each pick attempt."""
    line_io: Any = None
    """The FR5 digital I/O behind the line signals (``line.source: fr5_io``), else ``None``."""
    loop_lag: LoopLagProbe = field(default_factory=LoopLagProbe)
    """The event loop's lag (readiness and the metrics read its p99)."""
    pruned: PruneResult = field(default_factory=PruneResult)
    """What the last retention prune deleted."""
    interrupted_on_start: list[str] = field(default_factory=list)
    started_at: float = field(default_factory=time.time)
    _state_seen: tuple[int, float] = (0, 0.0)
    _background: list[asyncio.Task[None]] = field(default_factory=list)
    _store_faults: deque[str] = field(default_factory=lambda: deque(maxlen=20))
    _drawing: set[asyncio.Future[Any]] = field(default_factory=set)
    _observation_cache: tuple[tuple[int, int, int], bytes] | None = None

    @classmethod
    async def open(cls, config: CellConfig, *, metrics: Metrics | None = None) -> CellService:
        """Open the stores, recover, build and start the cell (see the module docstring).

        Args:
            metrics: the app's registry (the HTTP middleware observes into it); a new one if ``None``.
        """
        tokens = load_tokens(config)
        box: dict[str, CellService] = {}
        _limit_compute_threads(config)

        def on_health(health: StoreHealth) -> None:
            if "s" in box:
                box["s"]._on_store_health(health)

        dbc = config.database
        db = Database(
            dbc.path, max_pending=dbc.write_buffer, lock_tolerance_s=dbc.lock_tolerance_s, on_health=on_health
        )
        try:
            jobs = SqliteJobQueue(db, max_queued=config.server.max_queued_jobs)
            interrupted = jobs.recover()
            picks = PickStore(db)
            jobs.apply_counts(picks.recover(interrupted))
            holders = HolderStore(db)
            holders.seed(config.planning.holders)
            events = PersistentEventBus(db)
            calibration_store = CalibrationStore(db)
            db.writer.start()
            cell = build_cell(config, jobs=jobs, events=events)
        except BaseException:
            await db.writer.close(timeout_s=1.0)
            db.close()
            raise
        controller = cell.controller
        controller.records = deque(controller.records, maxlen=config.retention.records_in_memory)
        manual = ManualMotion(
            cell.robot,
            cell.planner,
            config.manual_motion,
            cell_state=lambda: controller.state,
            job_running=lambda: controller.current_job_id is not None,
        )
        metrics = metrics or Metrics()
        line = LineSignals(config.line, events)
        controller.ctx.line = line
        images = PickImageStore(None if db.path == ":memory:" else Path(db.path).parent / "pick-images")
        camera_mount, calibration = _calibration(config, cell, manual, calibration_store)
        status = StatusBroadcaster(
            lambda tick: box["s"].status_sample(tick),
            dumps,
            rate_hz=config.server.status_rate_hz,
            queue_size=config.server.status_queue_size,
            slow_client_timeout_s=config.server.slow_client_timeout_s,
        )
        service = cls(
            config=config,
            db=db,
            jobs=jobs,
            events=events,
            picks=picks,
            holders=holders,
            cell=cell,
            manual=manual,
            status=status,
            metrics=metrics,
            tokens=tokens,
            calibration=calibration,
            camera_mount=camera_mount,
            sessions=SessionStore(config.server.session_ttl_s),
            line=line,
            images=images,
            interrupted_on_start=interrupted,
        )
        box["s"] = service
        metrics.bind(
            ServiceGauges(
                state=lambda: controller.state,
                robot_link_up=service.robot_link_up,
                loop_lag_p99_s=service.loop_lag_p99_s,
                queue_depth=jobs.queued_count,
                speed_override_pct=lambda: controller.speed_override_pct,
                status_clients=lambda: status.client_count,
                event_write_errors=lambda: events.write_errors,
            )
        )
        service.sync_holders()
        controller.progress_listeners.append(service._on_progress)
        controller.record_listeners.append(service._on_record)
        controller.stop_listeners.append(service.metrics.observe_stop)
        controller.durable = service._durable
        controller.reset_checks.append(service._store_problem)
        if config.recovery.confirm_input_path is not None:
            controller.confirm_input = _file_input(Path(config.recovery.confirm_input_path).expanduser())
        events.publish("service", {"event": "started", "interrupted_jobs": interrupted})
        if config.line.source == "fr5_io":
            from rog_cell.drivers.fr5.line_io import Fr5LineIo

            service.line_io = Fr5LineIo(cell.robot.client, config.line.io, line)
            await service.line_io.start()
        await cell.start()
        status.start()
        service.loop_lag.start()
        service._background = [
            asyncio.create_task(service._watch_robot_state(), name="robot-state-watch"),
            asyncio.create_task(service._retention(), name="retention"),
        ]
        log.info("service: started (%d interrupted job(s), db %s)", len(interrupted), db.path)
        return service

    async def close(self) -> None:
        """Stop the streams and manual motion, close the cell (robot stopped first) and the database."""
        for task in self._background:
            task.cancel()
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await task
        await self.loop_lag.close()
        if self.line_io is not None:
            await self.line_io.close()
        await self.status.close()
        await self.manual.stop()
        try:
            await self.cell.close()
        finally:
            try:
                self.events.publish("service", {"event": "stopped"})
            finally:
                await self.db.writer.close()
                self.db.close()

    # -- the store -----------------------------------------------------------------------------

    def _on_store_health(self, health: StoreHealth) -> None:
        """The writer's health changed: tell everyone; a lasting failure faults the cell."""
        self.events.publish("store", health.to_json())
        if health.status == "failing":
            reason = f"database: {health.reason}"
            self._store_faults.append(reason)
            task = asyncio.create_task(self.cell.controller.abort(reason, device="database"))
            self._background.append(task)

    def _store_problem(self) -> str | None:
        health = self.db.writer.health
        if health.status == "failing":
            return f"the database is failing ({health.reason})"
        return None

    async def written(self) -> bool:
        """Wait (up to ``server.job_ack_timeout_s``) until every write so far is in the database;
        an operator's change is then durable when its answer goes out. Never waits while the
        store is retrying or failing (the write stays buffered). Returns whether it is written."""
        timeout = self.config.server.job_ack_timeout_s
        if timeout <= 0 or self.db.writer.health.status != "ok":
            return False
        return await self.db.writer.flushed(timeout_s=timeout)

    async def _durable(self) -> None:
        if self.db.writer.health.status == "ok":
            await self.db.writer.flushed(timeout_s=_DURABLE_WAIT_S)

    def _on_progress(self, record: PickRecord) -> None:
        try:
            self.picks.save(record, counted=False)
        except StoreFull as exc:
            log.error("picks: could not store attempt %d of job %s: %s", record.attempt, record.job_id, exc)

    def _on_record(self, record: PickRecord) -> None:
        try:
            self.picks.save(record, counted=True)
        except StoreFull as exc:
            log.error("picks: could not store attempt %d of job %s: %s", record.attempt, record.job_id, exc)
        self.metrics.observe_pick(record)
        self._store_image(record)

    async def _retention(self) -> None:
        cfg = self.config.retention
        while True:
            try:
                self.db.writer.submit(prune_op(cfg, self.pruned))
            except StoreFull as exc:
                log.warning("retention: skipped (%s)", exc)
            await asyncio.sleep(cfg.interval_s)

    # -- jobs --------------------------------------------------------------------------------

    async def submit_job(self, body: JobCreate, idempotency_key: str | None = None) -> tuple[Job, bool]:
        """Queue a job; returns it and whether it was created (``False``: an idempotent retry).

        The answer waits up to ``server.job_ack_timeout_s`` for the job to be in the database.

        Raises:
            IdempotencyConflict: the key was used with another body.
            StoreUnavailable: the store is failing (the job could not be kept).
            QueueFull: the queue holds ``server.max_queued_jobs`` jobs.
            UnknownHolder: the holder is a regrasp cradle (the controller refuses one not taught).
        """
        record = self.holders.get(body.holder)
        if record is not None and record.kind != "cup":
            raise UnknownHolder(f"holder {body.holder!r} is a regrasp cradle: jobs place into cups")
        digest = hashlib.sha256(body.model_dump_json().encode()).hexdigest()
        if idempotency_key is not None:
            found = self.jobs.find_by_key(idempotency_key)
            if found is not None:
                job, stored = found
                if stored != digest:
                    raise IdempotencyConflict(idempotency_key, job.id)
                return job, False
        if not self.db.writer.accepting:
            why = self._store_problem() or "the write buffer is full"
            raise StoreUnavailable(f"new jobs are refused: {why}")
        spec = JobSpec(
            produce=body.produce,
            holder=body.holder,
            count=_CLEAR_TABLE_MAX if body.count is None else body.count,
            priority=body.priority,
            external_ref=body.external_ref,
            clear_table=body.clear_table,
        )
        controller = self.cell.controller
        if idempotency_key is not None:
            with self.jobs.idempotent(idempotency_key, digest):
                job = await controller.submit(spec)
        else:
            job = await controller.submit(spec)
        await self.written()
        return job, True

    async def resume_job(self, job_id: str, *, at_end: bool) -> Job:
        """Put an interrupted or failed job back into the queue (see :meth:`SqliteJobQueue.resume`)."""
        controller = self.cell.controller
        if controller.parked_job_id == job_id:
            raise JobStateError(
                f"job {job_id} has a pick with its produce still in the gripper: Reset (confirmed) first"
            )
        job = self.jobs.resume(job_id, at_end=at_end)
        controller._publish_job(job)
        controller._work.set()
        return job

    # -- holders -----------------------------------------------------------------------------

    def sync_holders(self) -> None:
        """Make the cell's holder map (cups), the planner's cups and cradles and the simulated
        world's match the store."""
        records = self.holders.all()
        poses = self.cell.holders
        poses.clear()
        poses.update(self.holders.poses())
        self.cell.planner.set_holders(records)
        self.cell.set_holders(records)

    def _refuse_if_in_use(self, holder_id: str) -> None:
        controller = self.cell.controller
        running = self.jobs.uses_holder(holder_id, running_only=True)
        parked = controller.parked_job_id
        if parked is not None:
            with contextlib.suppress(Exception):
                if self.jobs.get(parked).spec.holder == holder_id:
                    running.append(parked)
        if running:
            raise HolderInUse(
                f"holder {holder_id!r} is in use by the running job {running[0]}: edit it when no job "
                "places into it"
            )

    def teach_holder(
        self,
        holder_id: str,
        radius_m: float,
        depth_m: float = 0.03,
        floor_below_m: float = 0.045,
        kind: HolderKind = "cup",
    ) -> HolderRecord:
        """Record the robot's current flange pose ``T_base_co*`` and joints from ONE state sample.

        Raises:
            HolderInUse: the running job places into this holder.
        """
        self._refuse_if_in_use(holder_id)
        state = self.cell.robot.state()
        q = np.asarray(state.q, dtype=np.float64).copy()
        T_base_co = fk_flange(self.cell.model, q)
        record = self.holders.put(
            holder_id,
            T_base_co,
            joints_rad=q,
            radius_m=radius_m,
            depth_m=depth_m,
            floor_below_m=floor_below_m,
            source="taught",
            kind=kind,
        )
        self.sync_holders()
        self.events.publish("holder", {"holder": holder_id, "action": "taught", "joints_rad": q})
        return record

    def put_holder(
        self,
        holder_id: str,
        T_base_co: NDArray[np.float64],
        radius_m: float,
        depth_m: float = 0.03,
        floor_below_m: float = 0.045,
        kind: HolderKind = "cup",
    ) -> HolderRecord:
        """Set a holder from an explicit flange pose, refused outside the workspace or IK.

        Raises:
            ManualMotionInvalid: the pose's TCP is outside the workspace box or not reachable.
            HolderInUse: the running job places into this holder.
        """
        self._refuse_if_in_use(holder_id)
        if not self.manual.in_workspace(T_base_co):
            raise ManualMotionInvalid(
                "flange_pose", "the TCP of this flange pose is outside the workspace box"
            )
        q_ref = np.asarray(self.config.motion.home_joints_rad, dtype=np.float64)
        ik = ik_nearest(self.cell.model, T_base_co, q_ref)
        if not ik.ok:
            raise ManualMotionInvalid("flange_pose", f"flange pose is not reachable: {ik.message}")
        record = self.holders.put(
            holder_id,
            T_base_co,
            joints_rad=None,
            radius_m=radius_m,
            depth_m=depth_m,
            floor_below_m=floor_below_m,
            source="explicit",
            kind=kind,
        )
        self.sync_holders()
        self.events.publish("holder", {"holder": holder_id, "action": "set"})
        return record

    def delete_holder(self, holder_id: str) -> bool:
        existed = self.holders.delete(holder_id)
        if existed:
            self.sync_holders()
            self.events.publish("holder", {"holder": holder_id, "action": "deleted"})
        return existed

    # -- streams and records -----------------------------------------------------------------

    def _store_image(self, record: PickRecord) -> None:
        """Draw and store the attempt's annotated observation in a worker thread."""
        frame, perception, plan = self._last_observation()
        if frame is None:
            return
        job_id, attempt = record.job_id, record.attempt

        def work() -> None:
            from rog_cell.web.observation import annotate_observation, encode_jpeg

            try:
                self.images.put(job_id, attempt, encode_jpeg(annotate_observation(frame, perception, plan)))
            except Exception as exc:  # noqa: BLE001 - a picture must never stop the cell
                log.error("picks: no image for attempt %d of job %s: %s", attempt, job_id, exc)

        future = asyncio.get_running_loop().run_in_executor(None, work)
        self._drawing.add(future)
        future.add_done_callback(self._drawing.discard)

    def _last_observation(self) -> tuple[Any, Any, Any]:
        """The newest frame, its perception result and the plan made from it (``None`` when the
        controller's last plan belongs to an earlier observation)."""
        controller = self.cell.controller
        frame, perception, plan = controller.last_frame, controller.last_perception, controller.last_plan
        if plan is not None and perception is not None:
            c = perception.centroid_base
            if c is None or not np.allclose(plan.target.c_base, c):
                plan = None
        return frame, perception, plan

    async def observation_jpeg(self) -> bytes | None:
        """The last observation, annotated (:mod:`rog_cell.web.observation`), as JPEG; drawn in a
        worker thread once per new observation. ``None`` before the first capture."""
        frame, perception, plan = self._last_observation()
        if frame is None:
            return None
        key = (id(frame), id(perception), id(plan))
        cached = self._observation_cache
        if cached is not None and cached[0] == key:
            return cached[1]

        def draw() -> bytes:
            from rog_cell.web.observation import annotate_observation, encode_jpeg

            return encode_jpeg(annotate_observation(frame, perception, plan))

        jpeg = await asyncio.to_thread(draw)
        self._observation_cache = (key, jpeg)
        return jpeg

    # -- health ------------------------------------------------------------------------------

    async def _watch_robot_state(self) -> None:
        """Note when the robot state last changed (every driver publishes a new sample object)."""
        last: object = None
        while True:
            state = self.cell.robot.state()
            if state is not last:
                last = state
                self._state_seen = (self._state_seen[0] + 1, time.monotonic())
            await asyncio.sleep(0.05)

    def robot_link_up(self) -> bool:
        """Whether the robot's link (its state stream) is up."""
        link_up = getattr(self.cell.robot, "link_up", None)
        if callable(link_up):
            return bool(link_up())
        fault = (self.cell.robot.state().fault or "").lower()
        return "connection" not in fault and "stream lost" not in fault

    def safety_json(self) -> dict[str, Any] | None:
        """The safety condition the robot driver reports now (e-stop, protective stop, collision,
        fault, lost stream), ``None`` when there is none or the driver watches none."""
        read = getattr(self.cell.robot, "safety_state", None)
        event = read() if callable(read) else None
        return None if event is None else event.to_json()

    def loop_lag_p99_s(self) -> float:
        """The event loop's recent lag, p99, s (this service's :class:`LoopLagProbe`)."""
        return self.loop_lag.p99_s()

    def readiness(self) -> tuple[bool, dict[str, Any]]:
        """Whether the service can do its work, and why not: the database, the robot link and its
        state stream, the robot, the cell's task, and the loop's lag (reported, not judged)."""
        store = self.db.writer.health
        robot_state = self.cell.robot.state()
        seen, at = self._state_seen
        age = time.monotonic() - at if seen else None
        controller = self.cell.controller
        checks: dict[str, dict[str, Any]] = {
            "database": {"ok": store.status == "ok", **store.to_json()},
            "robot_link": {"ok": self.robot_link_up()},
            "state_stream": {"ok": age is not None and age < _STATE_STALE_S, "age_s": age},
            "robot": {"ok": robot_state.fault is None, "fault": robot_state.fault},
            "cell_task": {
                "ok": controller.task_alive and controller.task_error is None,
                "alive": controller.task_alive,
                "error": controller.task_error,
                "restarts": controller.task_restarts,
                "state": controller.state.value,
                "reason": controller.reason,
            },
            "loop": {"ok": True, **self.loop_lag.snapshot(10.0)},
        }
        return all(c["ok"] for c in checks.values()), checks

    def status_sample(self, tick: int) -> dict[str, Any]:
        """One status-stream sample (state, phase, joints), without the per-client drop count."""
        controller = self.cell.controller
        robot_state = self.cell.robot.state()
        q = robot_state.q
        p_base_co = fk_flange(self.cell.model, q)[:3, 3]
        return {
            "type": "status",
            "seq": tick,
            "time": time.time(),
            "state": controller.state.value,
            "reason": controller.reason,
            "safety": self.safety_json(),
            "phase": None if controller.phase is None else controller.phase.value,
            "job_id": controller.current_job_id,
            "joints_rad": [float(v) for v in q],
            "moving": bool(robot_state.moving),
            "p_base_co_m": [float(v) for v in p_base_co],
            "holding_produce": controller.holding_produce,
        }


def _limit_compute_threads(config: CellConfig) -> None:
    """Apply ``perception.compute_threads`` to torch (the service owns the process's threads)."""
    threads = config.perception.compute_threads
    if threads is None or config.perception.segmenter.backend == "truth":
        return
    import torch

    if torch.get_num_threads() != threads:
        torch.set_num_threads(threads)


def _file_input(path: Path) -> Any:
    """A local confirm input read from a file (e.g. a sysfs GPIO ``value``): pressed when its first
    character is ``1``."""

    def pressed() -> bool:
        try:
            with path.open("rb") as fh:
                return fh.read(1) == b"1"
        except OSError:
            return False

    return pressed


def _calibration(
    config: CellConfig, cell: Cell, manual: ManualMotion, store: CalibrationStore
) -> tuple[CameraMount, CalibrationManager]:
    """The active camera mount and the calibration flow of the cell.

    In simulation the camera renders from the camera's *true* mount (``camera.true_T_co_ca``),
    so that hand-eye calibration has something to find, and a calibration session lays its
    ChArUco board on the simulated table.
    """
    T_config = config.kinematics.T_co_ca.matrix()
    mount = CameraMount(T_config, source="config")
    model, robot, controller = cell.model, cell.robot, cell.controller
    # Perception reads the active mount at every capture (the simulated camera itself renders
    # from its true mount, set up by the assembly).
    controller.ctx.camera_mount = mount
    sim_truth = None
    on_board = None
    if isinstance(config.camera, CameraSimConfig):
        true_pose = config.camera.true_T_co_ca
        sim_truth = T_config if true_pose is None else true_pose.matrix()

        on_board = cell.lay_board

    def busy() -> str | None:
        if controller.state not in MANUAL_MOTION_STATES:
            return f"calibration is refused in state {controller.state.value}"
        if controller.current_job_id is not None:
            return "a job is running"
        return None

    cal = config.calibration
    limits = cell.planner.joint_limits.with_speed_override(
        min(cal.auto_speed_pct, config.manual_motion.max_speed_pct)
    )
    manager = CalibrationManager(
        robot=robot,
        camera=cell.camera,
        model=model,
        limits=limits,
        mover=manual,
        mount=mount,
        store=store,
        config=cal,
        T_co_ca_config=T_config,
        table_z_m=config.planning.table.height_m,
        busy=busy,
        on_board=on_board,
        sim_truth=sim_truth,
        workspace=(config.manual_motion.workspace_min_m, config.manual_motion.workspace_max_m),
    )
    manager.load_active()
    return mount, manager
