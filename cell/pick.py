"""One pick-place cycle, phase by phase: observe → approach → descend → grasp → lift → reorient →
transfer → place → release → retreat → home.

:class:`PickRunner` drives the devices through one pick and fills a
:class:`~rog_cell.cell.records.PickRecord`. It knows nothing of PackML: the controller runs it
inside Execute and cancels it on Stop, Abort or a cancelled job (after stopping the robot).
Device faults propagate as :class:`~rog_cell.cell.devices.DeviceFault`; a motion cut short by a
stop raises :class:`PickInterrupted`.

**Held, not abandoned.** While the controller holds the cell (``held()``: Hold or Suspend), no new
motion starts; a motion the controller braked (a robot without a pause) is resumed on release from
the joints the arm stopped at, along the rest of the same planned segment
(:func:`~rog_cell.cell.recovery.resume_segment`), so Unhold continues the same pick with the
produce still in the gripper. A robot with a controller-side pause (``robot.pause``) is paused
instead, and its motion simply continues.

**Written as it goes.** :attr:`PickRunner.progress` says how far the pick got (the plan, the
segment, whether the gripper holds the produce); ``checkpoint()`` is awaited before every motion
and before the gripper opens at the holder, so the stored record is current before the arm moves
and the release is recorded (``record.placed``) before it happens.

**Off the loop.** Perception and planning run in ``ctx.executor`` (a worker thread; the
controller provides one), never on the event loop.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import time
from collections.abc import Awaitable, Callable
from concurrent.futures import Executor
from dataclasses import dataclass, field, replace
from typing import Any, TypeVar

import numpy as np
from numpy.typing import NDArray

from .calibration.mount import CameraMount
from .config import CellConfig, PerceptionConfig
from .devices import Camera, Gripper, Robot, Trajectory
from .kinematics import Fr5Model, fk_flange, ik_nearest
from .line import LineSignals
from .motion import plan_joint_motion
from .perception.body_prior import exact_median
from .perception.geometry import backproject_pixels, transform_points
from .perception.pipeline import PerceptionResult, perceive
from .perception.root_evidence import RootEvidence, infer_root
from .perception.segmentation import Instance, Segmenter
from .perception.truth_segmenter import TruthSegmenter
from .planning import (
    BodyEstimate,
    CollisionHit,
    PickTarget,
    Plan,
    PlanFailure,
    Planner,
    PlanningError,
    RegraspPlan,
    fit_body,
)
from .pose import invert_transform, look_at
from .records import PhaseTiming, PickOutcome, PickPhase, PickRecord
from .recovery import resume_segment
from .rgbd import Intrinsics, ProduceKind, RgbdFrame

__all__ = [
    "PickInterrupted",
    "PickContext",
    "PickProgress",
    "PickRunner",
    "PhaseListener",
    "CachedSegmenter",
    "ExcludingSegmenter",
    "MAX_PRODUCE_PER_CAPTURE",
]

PhaseListener = Callable[[PickPhase, dict[str, Any]], None]
"""Called at the start of each phase with details (the controller publishes events from it)."""

T = TypeVar("T")
Marks = tuple[tuple[str, float], ...]
"""Phases that begin while a motion runs: ``(phase, seconds after its start)``."""
Resume = Callable[[NDArray[np.float64], int], tuple[Trajectory, Marks]]
"""The rest of a braked motion from the joints the arm stopped at (and the marks already passed)."""

_MOTION_TIMEOUT_MARGIN_S = 5.0
_OBSTACLE_MIN_HEIGHT_M = 0.006
_OBSTACLE_STRIDE = 2
_MAX_BODY_POINTS = 600
MAX_PRODUCE_PER_CAPTURE = 8
"""How many produce of one capture are tried (as many as a cluttered scene holds) before the pick
reports why none could be picked."""
_FLIPPED_CONFIDENCE = 0.7
"""A root seen from behind a cradle (the produce turned over in it) must be this sure."""
_KEEP_PLAN_SHIFTS = 2.5
"""Seen from wp1 within this many ``replan_shift_m`` of where it was planned, and no new plan
reaches it: the first plan is kept (two views' estimates differ by millimetres)."""
_ROOT_SIDE_MIN_OFFSET = 0.3
"""A root seen in a cradle counts only this far (a fraction of the body's radius) off the body's
centre along the groove: nearer the middle it says neither end."""
_CRADLE_REACH_M = 0.035
"""Body points farther than this from a cradle's seat are not the produce in it (the largest
produce the stroke can span reaches 25 mm from its centre, plus the seat's uncertainty)."""
_ON_CELL_M = 0.004
"""Points this near the cell's own objects (cups, cradles) belong to them."""
_OBSTACLE_WINDOW_M = 0.06
"""Neighbour points are gathered this far (at the body's depth) around the chosen body."""


class PickInterrupted(Exception):  # noqa: N818 - a control-flow signal, not an error
    """A motion ended early because the robot was stopped."""


@dataclass
class PickContext:
    """What one pick may use (the cell's devices and planning objects)."""

    config: CellConfig
    model: Fr5Model
    planner: Planner
    robot: Robot
    gripper: Gripper
    camera: Camera
    segmenter: Segmenter | None
    """``None`` uses each simulated frame's ground-truth masks (backend ``truth``)."""
    clock: Callable[[], float]
    """Device clock, s (simulated seconds in simulation)."""
    truth_hook: Callable[[RgbdFrame, PerceptionResult], dict[str, Any]] | None = None
    """Simulation: compare the perception result with ground truth (normal error, ...)."""
    score_hook: Callable[[], Awaitable[dict[str, Any] | None]] | None = None
    """Simulation: the simulated world's judgement of the attempt that just moved (placed, or
    a missed grasp): ``success``, ``reason``, ``collisions``, ...; ``None`` when it has none."""
    camera_mount: CameraMount | None = None
    """The active camera mount ``T_co_ca`` (config or accepted calibration); ``None`` uses the
    model's configured one."""
    compute: Callable[[], contextlib.AbstractContextManager[None]] = contextlib.nullcontext
    """Wraps the controller's own computation (perception, planning); the simulator uses it to
    charge that computation its real duration on the simulated clock."""
    excluded_px: list[NDArray[np.float64]] = field(default_factory=list)
    """Image positions (u, v) of produce that could not be planned (skipped until the table changes)."""
    line: LineSignals | None = None
    """The line's signals: a pick waits for the infeed before it observes and for a tray before it
    starts and before it carries produce towards the holders; ``None``: no line."""
    cradles_in_use: dict[str, ProduceKind] = field(default_factory=dict)
    """Regrasp cradles holding a produce (and its kind) set down by a pick not yet done with it."""
    cradles_blocked: set[str] = field(default_factory=set)
    """Cradles holding a produce no grasp reached: not used until the operator clears them."""
    executor: Executor | None = None
    """Where perception and planning run (a worker thread; ``None`` runs them inline)."""


@dataclass
class PickProgress:
    """How far a pick got (the controller keeps it when the pick is cut short).

    Attributes:
        plan: the grasp being carried out (one leg of a regrasp), once planned.
        segment: index of its segment in progress (or last begun).
        passed_marks: how many of that segment's marked waypoints the arm has passed.
        holding: the gripper closed on the produce and has not released it.
        released: the gripper began to open at the holder.
        holder_id: the holder the plan places into.
    """

    plan: Plan | None = None
    segment: int | None = None
    passed_marks: int = 0
    holding: bool = False
    released: bool = False
    holder_id: str | None = None


@dataclass(frozen=True)
class _Chosen:
    """The produce a pick goes for: what perception saw, where its root is, the plan."""

    result: PerceptionResult
    frame: RgbdFrame
    T_base_ca: NDArray[np.float64]
    target: PickTarget
    evidence: RootEvidence
    plan: Plan | RegraspPlan


class CachedSegmenter:
    """Segments each frame once (keyed on the image array), for retries on the same capture."""

    def __init__(self, inner: Segmenter) -> None:
        self._inner = inner
        self._key: int | None = None
        self._instances: list[Instance] = []

    def segment(self, rgb: NDArray[np.uint8], depth_m: NDArray[np.float32]) -> list[Instance]:
        if self._key != id(rgb):
            self._instances = self._inner.segment(rgb, depth_m)
            self._key = id(rgb)
        return list(self._instances)


class ExcludingSegmenter:
    """Hides bodies (and their roots) whose mask contains an excluded pixel."""

    def __init__(self, inner: Segmenter, excluded: list[NDArray[np.float64]]) -> None:
        self._inner = inner
        self._excluded = excluded

    def segment(self, rgb: NDArray[np.uint8], depth_m: NDArray[np.float32]) -> list[Instance]:
        instances = self._inner.segment(rgb, depth_m)
        if not self._excluded:
            return instances
        h, w = depth_m.shape
        hidden = np.zeros((h, w), dtype=bool)
        for inst in instances:
            if inst.cls != "body":
                continue
            for u, v in self._excluded:
                ui, vi = int(round(u)), int(round(v))
                if 0 <= vi < h and 0 <= ui < w and inst.mask[vi, ui]:
                    hidden |= inst.mask
        return [i for i in instances if not np.any(i.mask & hidden)]


class NearSegmenter:
    """Keeps the bodies whose 3-D centre (the depth at their mask's centre pixel, back-projected)
    lies within ``radius_m`` of ``centre_base``, and the roots that touch them: a look at one
    place (a produce from wp1, a cradle, a cup) sees only what is there."""

    def __init__(
        self,
        inner: Segmenter,
        frame: RgbdFrame,
        T_base_ca: NDArray[np.float64],
        centre_base: NDArray[np.float64],
        radius_m: float,
    ) -> None:
        self._inner = inner
        self._frame = frame
        self._T = T_base_ca
        self._centre = np.asarray(centre_base, dtype=np.float64)
        self._radius = float(radius_m)

    def segment(self, rgb: NDArray[np.uint8], depth_m: NDArray[np.float32]) -> list[Instance]:
        instances = self._inner.segment(rgb, depth_m)
        h, w = depth_m.shape
        kept = np.zeros((h, w), dtype=bool)
        bodies: list[Instance] = []
        for inst in instances:
            if inst.cls != "body" or not inst.mask.any():
                continue
            vs, us = np.nonzero(inst.mask)
            z = depth_m[vs, us]
            z = z[(z > 0) & np.isfinite(z)]
            if z.size == 0:
                continue
            u, v = _mask_centre(inst.mask)
            p_ca = backproject_pixels(
                np.array([u]), np.array([v]), np.array([float(np.median(z))]), self._frame.intrinsics
            )
            p = transform_points(self._T, p_ca)[0]
            if float(np.linalg.norm(p - self._centre)) <= self._radius:
                bodies.append(inst)
                kept |= inst.mask
        if not bodies:
            return []
        near = _dilate(kept, 3).view(bool)
        roots = [i for i in instances if i.cls == "root" and bool(np.any(i.mask & near))]
        return [*bodies, *roots]


def _too_wide(failure: PlanFailure) -> bool:
    """Every grasp that could have let the produce go the right way up was too wide for the stroke."""
    grasp = [r for r in failure.rejections if r.stage == "grasp"]
    return bool(grasp) and all(r.reason == "too_wide" for r in grasp)


def _in_view(
    point_base: NDArray[np.float64],
    T_base_ca: NDArray[np.float64],
    intrinsics: Intrinsics,
    cfg: PerceptionConfig,
) -> bool:
    """Whether a point is in the camera's image (a margin of 4 % of it) and depth range."""
    p = transform_points(invert_transform(T_base_ca), point_base)
    if not cfg.depth_min_m <= float(p[2]) <= cfg.depth_max_m:
        return False
    u = intrinsics.fx * p[0] / p[2] + intrinsics.cx
    v = intrinsics.fy * p[1] / p[2] + intrinsics.cy
    mu, mv = 0.04 * intrinsics.width, 0.04 * intrinsics.height
    return bool(mu <= u <= intrinsics.width - mu and mv <= v <= intrinsics.height - mv)


class PickRunner:
    """Runs one pick and records it."""

    def __init__(
        self,
        ctx: PickContext,
        on_phase: PhaseListener,
        *,
        halted: Callable[[], bool] = lambda: False,
        on_perceived: Callable[[RgbdFrame, PerceptionResult], None] | None = None,
        held: Callable[[], bool] = lambda: False,
        until_released: Callable[[], Awaitable[None]] | None = None,
        checkpoint: Callable[[], Awaitable[None]] | None = None,
    ) -> None:
        """Args:
        ctx: the devices and planning objects.
        on_phase: called at the start of every phase.
        halted: ``True`` once a stop was requested: no further motion starts.
        on_perceived: called with the frame and the perception result as soon as they exist.
        held: ``True`` while the controller holds the cell (no new motion starts).
        until_released: waits until ``held()`` is false again.
        checkpoint: awaited before every motion and before the release (the record is stored).
        """
        self.ctx = ctx
        self._on_phase = on_phase
        self._halted = halted
        self._on_perceived = on_perceived
        self._held = held
        self._until_released = until_released
        self._checkpoint = checkpoint
        self.progress = PickProgress()
        self.plan: Plan | RegraspPlan | None = None
        self.perception: PerceptionResult | None = None
        self.frame: RgbdFrame | None = None
        self.holder_frame: RgbdFrame | None = None
        """The look into the cup after the release (``None`` before it, or without one)."""
        self.notes: list[str] = []

    # -- helpers -------------------------------------------------------------------------------

    def _begin(self, record: PickRecord, phase: PickPhase, **details: Any) -> PhaseTiming:
        now = self.ctx.clock()
        if record.phases and record.phases[-1].end_s is None:
            record.phases[-1].end_s = now
        timing = PhaseTiming(phase, now)
        record.phases.append(timing)
        self._on_phase(phase, details)
        return timing

    def _end(self, record: PickRecord) -> None:
        if record.phases and record.phases[-1].end_s is None:
            record.phases[-1].end_s = self.ctx.clock()

    async def _compute(self, fn: Callable[[], T]) -> T:
        """Run ``fn`` (perception or planning) in the context's worker, charged as computation."""
        with self.ctx.compute():
            if self.ctx.executor is None:
                return fn()
            return await asyncio.get_running_loop().run_in_executor(self.ctx.executor, fn)

    async def _wait_while_held(self) -> None:
        while self._held() and not self._halted():
            if self._until_released is None:
                await asyncio.sleep(0.01)
            else:
                await self._until_released()

    async def _before_motion(self) -> None:
        await self._wait_while_held()
        if self._halted():
            raise PickInterrupted("stop requested")
        if self._checkpoint is not None:
            with self.ctx.compute():
                await self._checkpoint()
        if self._halted():
            raise PickInterrupted("stop requested")

    async def _execute(
        self, motion: Trajectory, record: PickRecord | None, marks: tuple[tuple[str, float], ...]
    ) -> tuple[bool, int]:
        """Execute one motion; phases in ``marks`` begin at their times into it.

        Returns:
            Whether it completed, and how many of ``marks`` were passed.
        """
        timeout = motion.duration + _MOTION_TIMEOUT_MARGIN_S
        passed = 0
        if not marks or record is None:
            outcome = await self.ctx.robot.execute(motion, timeout_s=timeout)
        else:
            run = asyncio.ensure_future(self.ctx.robot.execute(motion, timeout_s=timeout))
            t0 = self.ctx.clock()
            try:
                for phase, at_s in marks:
                    while not run.done() and self.ctx.clock() - t0 < at_s:
                        # Wakes at once when the motion ends (or faults), else checks the clock again.
                        await asyncio.wait({run}, timeout=0.002)
                    if run.done():
                        break
                    self._begin(record, PickPhase(phase))
                    passed += 1
                    self.progress.passed_marks += 1
                outcome = await run
            finally:
                if not run.done():
                    run.cancel()
        return outcome.completed, passed

    async def _move(
        self,
        motion: Trajectory,
        record: PickRecord | None = None,
        marks: tuple[tuple[str, float], ...] = (),
        resume: Resume | None = None,
    ) -> None:
        """Execute one motion; held on the way, resumed with ``resume(q_now, marks_passed)``."""
        passed = 0
        while True:
            await self._before_motion()
            completed, n = await self._execute(motion, record, marks)
            passed += n
            if completed:
                return
            if not self._held() or resume is None:
                raise PickInterrupted("motion stopped")
            await self._wait_while_held()
            if self._halted():
                raise PickInterrupted("stop requested")
            with self.ctx.compute():
                motion, marks = resume(np.asarray(self.ctx.robot.state().q, dtype=np.float64), passed)

    async def move_to_joints(self, q_goal: NDArray[np.float64]) -> None:
        """A joint motion from the current joints to ``q_goal`` (no-op when already there)."""
        q_now = self.ctx.robot.state().q
        if np.max(np.abs(q_now - q_goal)) < 1e-4:
            return
        limits = self.ctx.planner.joint_limits

        def resume(q: NDArray[np.float64], _: int) -> tuple[Trajectory, Marks]:
            return plan_joint_motion(q, q_goal, limits), ()

        await self._move(plan_joint_motion(q_now, q_goal, limits), resume=resume)

    def pick_target(
        self,
        result: PerceptionResult,
        frame: RgbdFrame,
        T_base_ca: NDArray[np.float64],
        evidence: RootEvidence | None = None,
    ) -> PickTarget:
        """What the planner gets for one perceived produce: root centroid and normal, the body's
        points (at most ``_MAX_BODY_POINTS``) and the sphere fit to them, and the neighbours'
        points near the body, in ``base`` (m), from a perception ``result`` on ``frame`` taken at
        camera pose ``T_base_ca``. The root is the evidence's (a hidden root, an onion's neck, a
        second view: :mod:`~.perception.root_evidence`), else the measured one. A body whose
        points fit no sphere is left to the planner, which reports it (``body_fit``)."""
        if evidence is not None and evidence.known:
            assert evidence.direction_base is not None and evidence.point_base is not None
            c, n = evidence.point_base, evidence.direction_base
            source, confidence = evidence.source, evidence.confidence
        else:
            assert result.centroid_base is not None and result.normal_base is not None
            c, n = result.centroid_base, result.normal_base
            source, confidence = "seen", float(result.confidence)
        assert result.produce is not None
        body_ca = result.body_points_ca
        if body_ca.shape[0] > _MAX_BODY_POINTS:  # plenty for the sphere fit and the width check
            body_ca = body_ca[:: int(np.ceil(body_ca.shape[0] / _MAX_BODY_POINTS))]
        collisions = self.ctx.planner.collisions
        body_base = transform_points(T_base_ca, body_ca)
        # Points on the cell's own objects (a cradle's faces, a cup's wall, the mask bleeding onto
        # them) are not the produce, nor neighbours: the planner's model has them already.
        on_cell = collisions.near_objects(body_base, _ON_CELL_M)
        if np.count_nonzero(~on_cell) >= 20:
            body_base = body_base[~on_cell]
        obstacles = np.zeros((0, 3))
        if result.body_mask is not None:
            obstacles = self._neighbour_points(result.body_mask, frame, T_base_ca, result.body_box)
        if obstacles.shape[0]:
            obstacles = obstacles[~collisions.near_objects(obstacles, _ON_CELL_M)]
        try:
            body: BodyEstimate | None = fit_body(body_base)
        except PlanningError:
            body = None
        return PickTarget(
            produce=result.produce,
            c_base=np.asarray(c, dtype=np.float64),
            n_base=np.asarray(n, dtype=np.float64),
            body_points_base=body_base,
            obstacle_points_base=obstacles,
            score=float(result.score or 0.0),
            body=body,
            root_source=source,
            root_confidence=float(confidence),
        )

    def _neighbour_points(
        self,
        body_mask: NDArray[np.bool_],
        frame: RgbdFrame,
        T_base_ca: NDArray[np.float64],
        box: tuple[int, int, int, int] | None = None,
    ) -> NDArray[np.float64]:
        """Points (``base``, m) of everything above the table near the body but not on it.

        Neighbours matter only near the grasp: the search covers a window around the body's box
        that spans the finger volume and the approach (``_OBSTACLE_WINDOW_M`` at the body's
        depth), sampled every ``_OBSTACLE_STRIDE`` pixels along rows and columns, off the body
        dilated by 3 px. Only that window of the frame is read (and ``box``, a half-open pixel box
        ``(y0, y1, x0, x1)`` holding the body's pixels, spares scanning the whole mask for it).
        """
        h, w = body_mask.shape
        by0, by1, bx0, bx1 = (0, h, 0, w) if box is None else box
        inner = body_mask[by0:by1, bx0:bx1]
        rows = np.flatnonzero(inner.any(axis=1))
        if rows.size == 0:
            return np.zeros((0, 3))
        cols = np.flatnonzero(inner[rows[0] : rows[-1] + 1].any(axis=0))
        r0, r1, c0, c1 = (
            by0 + int(rows[0]),
            by0 + int(rows[-1]) + 1,
            bx0 + int(cols[0]),
            bx0 + int(cols[-1]) + 1,
        )
        scale = frame.depth_scale_m
        box_depth = frame.depth[r0:r1, c0:c1][body_mask[r0:r1, c0:c1]]
        box_depth = box_depth[box_depth > 0]
        z = exact_median(box_depth) * scale if box_depth.size else 0.3
        margin = int(frame.intrinsics.fx * _OBSTACLE_WINDOW_M / max(z, 0.05))
        y0, y1 = max(r0 - margin, 0), min(r1 + margin, h)
        x0, x1 = max(c0 - margin, 0), min(c1 + margin, w)
        s = _OBSTACLE_STRIDE
        off_body = _dilate(body_mask[y0:y1, x0:x1], 3)[::s, ::s] == 0
        z_m = frame.depth[y0:y1:s, x0:x1:s].astype(np.float64) * scale
        # Height above base of each sample: z_base = (r₂·ray)·z + t_z, with the ray (u−cx)/fx,
        # (v−cy)/fy, 1 separable in u and v; most of the window is table and drops out here.
        K, r2 = frame.intrinsics, T_base_ca[2, :3]
        u = np.arange(x0, x1, s, dtype=np.float64)
        v = np.arange(y0, y1, s, dtype=np.float64)
        ray_z = (r2[0] * (u - K.cx) / K.fx)[None, :] + (r2[1] * (v - K.cy) / K.fy + r2[2])[:, None]
        min_z = self.ctx.config.planning.table.height_m + _OBSTACLE_MIN_HEIGHT_M
        cfg = self.ctx.config.perception
        keep = off_body & (z_m >= cfg.depth_min_m) & (z_m <= cfg.depth_max_m)
        keep &= ray_z * z_m + T_base_ca[2, 3] > min_z
        idx = np.flatnonzero(keep)  # row-major, as np.nonzero
        iv, iu = np.divmod(idx, keep.shape[1])
        pts = backproject_pixels(u[iu], v[iv], z_m.ravel()[idx], K)
        return transform_points(T_base_ca, pts)

    # -- looking -------------------------------------------------------------------------------

    def _camera_pose(self) -> NDArray[np.float64]:
        """``T_base_ca`` now: the arm's reported joints and the active camera mount."""
        ctx = self.ctx
        T_co_ca = ctx.model.T_co_ca if ctx.camera_mount is None else ctx.camera_mount.T_co_ca
        return fk_flange(ctx.model, ctx.robot.state().q) @ T_co_ca

    def _inner_segmenter(self, frame: RgbdFrame) -> Segmenter:
        return self.ctx.segmenter if self.ctx.segmenter is not None else TruthSegmenter.for_frame(frame)

    async def _checked_move(self, q_goal: NDArray[np.float64], what: str) -> bool:
        """A joint motion to ``q_goal`` that the planner's collision model clears (the fingers at
        the full stroke); ``False`` (and no motion) when it does not."""
        ctx = self.ctx
        q_now = np.asarray(ctx.robot.state().q, dtype=np.float64)
        if np.max(np.abs(q_now - q_goal)) < 1e-4:
            return True

        def plan_and_check() -> tuple[Trajectory, CollisionHit | None]:
            motion = plan_joint_motion(q_now, q_goal, ctx.planner.joint_limits)
            return motion, ctx.planner.collisions.check(motion)

        motion, hit = await self._compute(plan_and_check)
        if hit is not None:
            self._note(f"{what}: not moving there, {hit.describe()}")
            return False
        await self._move(motion)
        return True

    def _note(self, text: str) -> None:
        self.notes.append(text)

    def _view_joints(self, T_base_ca: NDArray[np.float64]) -> NDArray[np.float64] | None:
        """The joints that put the camera at ``T_base_ca`` (nearest the current ones), or ``None``."""
        ctx = self.ctx
        T_co_ca = ctx.model.T_co_ca if ctx.camera_mount is None else ctx.camera_mount.T_co_ca
        T_flange = T_base_ca @ invert_transform(T_co_ca)
        return ctx.planner.ik_in_posture(T_flange, np.asarray(ctx.robot.state().q, dtype=np.float64))

    async def _look_from(
        self, T_base_ca: NDArray[np.float64], what: str
    ) -> tuple[RgbdFrame, NDArray[np.float64]] | None:
        """Move the camera to ``T_base_ca`` (a checked joint motion) and capture there."""
        q = self._view_joints(T_base_ca)
        if q is None:
            self._note(f"{what}: the view is out of reach")
            return None
        if not await self._checked_move(q, what):
            return None
        frame = await self.ctx.camera.capture(timeout_s=2.0)
        return frame, self._camera_pose()

    async def _perceive_near(
        self,
        frame: RgbdFrame,
        T_base_ca: NDArray[np.float64],
        centre_base: NDArray[np.float64],
        radius_m: float,
        produce: ProduceKind | None,
    ) -> PerceptionResult:
        near = NearSegmenter(self._inner_segmenter(frame), frame, T_base_ca, centre_base, radius_m)
        cfg = self.ctx.config.perception
        return await self._compute(
            lambda: perceive(frame, near, produce=produce, T_base_ca=T_base_ca, cfg=cfg)
        )

    def _evidence(self, result: PerceptionResult, frame: RgbdFrame) -> RootEvidence:
        with self.ctx.compute():
            return infer_root(
                result,
                self.ctx.config.perception.root_evidence,
                table_height_m=self.ctx.config.planning.table.height_m,
                intrinsics=frame.intrinsics,
            )

    async def _second_view(self, result: PerceptionResult, evidence: RootEvidence) -> RootEvidence:
        """Look at a produce whose root one frame could not place from the side, around it (the
        view nearest the camera's first), until one shows the root."""
        cl = self.ctx.config.planning.closed_loop
        body = evidence.body
        if not cl.second_view or body is None:
            return evidence
        c = body.center_base
        here = self._camera_pose()[:3, 3]
        start = math.atan2(here[1] - c[1], here[0] - c[0])
        el = math.radians(cl.second_view_elevation_deg)
        for k in range(cl.second_view_azimuths):
            az = start + 2.0 * math.pi * k / cl.second_view_azimuths
            back = np.array([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)])
            looked = await self._look_from(
                look_at(c + cl.second_view_distance_m * back, c), f"second view {k + 1}"
            )
            if looked is None:
                continue
            frame, T_base_ca = looked
            near = await self._perceive_near(frame, T_base_ca, c, body.radius_m + 0.02, result.produce)
            if near.status != "ok":
                continue
            seen = self._evidence(near, frame)
            if seen.known and seen.confidence >= self.ctx.config.perception.root_evidence.min_confidence:
                source = "second_view" if seen.source == "seen" else seen.source
                return replace(seen, source=source, detail=f"side view {k + 1}: {seen.detail}")
        return evidence

    # -- choosing --------------------------------------------------------------------------------

    async def _choose(
        self,
        record: PickRecord,
        frame: RgbdFrame,
        T_base_ca: NDArray[np.float64],
        produce: ProduceKind | None,
        holder_id: str,
        T_base_co_star: NDArray[np.float64],
    ) -> _Chosen | None:
        """The produce of ``frame`` to pick and its plan, or ``None`` with the record saying why.

        Bodies come in perception's order; each gets its root evidence (a second view from the
        side when one frame is not enough), then a plan in one grasp, else in two through a free
        cradle. A produce that cannot be planned is skipped for the next one in the same frame.
        """
        ctx = self.ctx
        planner = ctx.planner
        cached = CachedSegmenter(self._inner_segmenter(frame))  # the frame is segmented once
        skipped: list[dict[str, Any]] = []
        unmeasured: list[NDArray[np.float64]] = []
        first_result: tuple[PerceptionResult, dict[str, Any], dict[str, Any]] | None = None
        result: PerceptionResult | None = None
        min_conf = ctx.config.perception.root_evidence.min_confidence
        tried_all = False
        for _ in range(MAX_PRODUCE_PER_CAPTURE):
            segmenter = ExcludingSegmenter(cached, [*ctx.excluded_px, *unmeasured])
            result = await self._compute(
                lambda seg=segmenter: perceive(  # type: ignore[misc]
                    frame, seg, produce=produce, T_base_ca=T_base_ca, cfg=ctx.config.perception
                )
            )
            self.frame, self.perception = frame, result
            if self._on_perceived is not None:
                self._on_perceived(frame, result)
            record.perception = result.to_json()
            if ctx.truth_hook is not None:
                record.truth = ctx.truth_hook(frame, result)
            if result.status == "no_produce" or result.body_mask is None:
                tried_all = True  # every produce this frame shows was tried (or there is none)
                break
            if first_result is None:
                first_result = (result, record.perception, record.truth)
            evidence = self._evidence(result, frame)
            if result.status == "too_few_points" and evidence.source != "neck":
                # A root this frame does not measure well enough: the next produce of the frame.
                unmeasured.append(_mask_centre(result.body_mask))
                skipped.append({"reason": "too_few_points", "detail": result.reason, "rejections": []})
                continue
            if not evidence.known or evidence.confidence < min_conf:
                evidence = await self._second_view(result, evidence)
            record.perception["root_evidence"] = evidence.to_json()
            true_n = record.truth.get("root_normal_base")
            if true_n is not None and evidence.direction_base is not None:
                cos = float(np.clip(np.dot(true_n, evidence.direction_base), -1.0, 1.0))
                record.truth["root_err_deg"] = math.degrees(math.acos(cos))
            if not evidence.known or evidence.confidence < min_conf:
                skipped.append({"reason": "root_unknown", "detail": evidence.detail, "rejections": []})
                ctx.excluded_px.append(_mask_centre(result.body_mask))
                continue
            record.produce = result.produce
            q_start = np.asarray(ctx.robot.state().q, dtype=np.float64).copy()
            free = tuple(
                c for c in planner.cradles if c not in ctx.cradles_in_use and c not in ctx.cradles_blocked
            )

            def target_and_plan(
                result: PerceptionResult = result,
                evidence: RootEvidence = evidence,
                q_start: NDArray[np.float64] = q_start,
                free: tuple[str, ...] = free,
            ) -> tuple[PickTarget, Plan | RegraspPlan | PlanFailure, float, float, float, float | None]:
                t_target = time.perf_counter()
                target = self.pick_target(result, frame, T_base_ca, evidence)
                t_plan = time.perf_counter()
                plan: Plan | RegraspPlan | PlanFailure = planner.plan_pick(
                    target, holder_id, T_base_co_star, q_start=q_start
                )
                t_done = time.perf_counter()
                regrasp_ms = None
                if (
                    isinstance(plan, PlanFailure)
                    and ctx.config.planning.regrasp
                    and free
                    and not _too_wide(plan)
                ):
                    regrasp = planner.plan_regrasp(
                        target, holder_id, T_base_co_star, q_start=q_start, cradle_ids=free
                    )
                    regrasp_ms = (time.perf_counter() - t_done) * 1e3
                    if isinstance(regrasp, RegraspPlan):
                        plan = regrasp
                    else:
                        plan = replace(plan, rejections=(*plan.rejections, *regrasp.rejections))
                return target, plan, t_target, t_plan, t_done, regrasp_ms

            target, plan, t_target, t_plan, t_done, regrasp_ms = await self._compute(target_and_plan)
            if regrasp_ms is not None:
                record.perception["regrasp_plan_ms"] = regrasp_ms
            # Building the planner's input from the frame (body and neighbour points, the body's
            # sphere fit) and planning (every IK, trajectory and check), ms.
            record.perception["target_ms"] = (t_plan - t_target) * 1e3
            record.perception["plan_ms"] = (t_done - t_plan) * 1e3
            if not isinstance(plan, PlanFailure):
                if skipped:
                    record.perception["skipped_produce"] = skipped
                return _Chosen(result, frame, T_base_ca, target, evidence, plan)
            skipped.append(
                {
                    "reason": "too_wide" if _too_wide(plan) else plan.reason,
                    "detail": plan.detail,
                    "rejections": [r.__dict__ for r in plan.rejections],
                }
            )
            ctx.excluded_px.append(_mask_centre(result.body_mask))

        self._end(record)
        if skipped:
            last = skipped[-1]
            if first_result is not None:
                _, record.perception, record.truth = first_result
                record.perception["skipped_produce"] = skipped
            if all(s["reason"] == "too_wide" for s in skipped):
                record.outcome = PickOutcome.TOO_WIDE
                record.reason = f"too wide for the gripper's stroke: {last['detail']}"
            else:
                record.outcome = {
                    "root_unknown": PickOutcome.NO_ROOT_VISIBLE,
                    "too_few_points": PickOutcome.TOO_FEW_POINTS,
                }.get(last["reason"], PickOutcome.PLAN_FAILED)
                record.reason = f"{last['reason']}: {last['detail']} ({len(skipped)} produce tried)"
            record.plan = {"rejections": last["rejections"], "skipped": skipped}
        else:
            status = "no_produce" if result is None else result.status
            record.outcome = (
                PickOutcome(status) if status in PickOutcome._value2member_map_ else PickOutcome.NO_PRODUCE
            )
            record.reason = "no produce found" if result is None else result.reason
        record.perception["tried_all"] = tried_all
        return None

    # -- the cycle -----------------------------------------------------------------------------

    async def run(
        self,
        record: PickRecord,
        *,
        produce: ProduceKind | None,
        holder_id: str,
        T_base_co_star: NDArray[np.float64],
    ) -> PickRecord:
        """Run one pick into ``record`` (which it returns); see the module docstring.

        A missed grasp (an empty close, a slip: never carried on) is observed and planned again,
        up to ``planning.closed_loop.max_grasp_retries`` times, inside the same pick.
        """
        ctx = self.ctx
        line = ctx.line
        if line is not None:  # nothing is picked for a tray that is not there
            await line.wait_for_infeed()
            await line.wait_for_tray()
        t_start = ctx.clock()
        retries = ctx.config.planning.closed_loop.max_grasp_retries
        while True:
            done = await self._attempt(record, produce, holder_id, T_base_co_star)
            if done or record.retries >= retries:
                break
            record.retries += 1
        self._end(record)
        record.cycle_s = ctx.clock() - t_start
        record.checks["notes"] = list(self.notes)
        return record

    async def _attempt(
        self,
        record: PickRecord,
        produce: ProduceKind | None,
        holder_id: str,
        T_base_co_star: NDArray[np.float64],
    ) -> bool:
        """One try: observe, choose, carry out. ``False``: the grasp missed (retry)."""
        ctx = self.ctx
        planner = ctx.planner
        for cid in sorted(ctx.cradles_in_use):
            # A produce a pick left in a cradle goes first (nothing else can use the cradle).
            cleared = await self._from_cradle(record, cid, holder_id, T_base_co_star)
            if cleared is not None:
                return cleared
        self._begin(record, PickPhase.OBSERVE)
        await self.move_to_joints(planner.q_observe)
        frame = await ctx.camera.capture(timeout_s=2.0)
        chosen = await self._choose(record, frame, self._camera_pose(), produce, holder_id, T_base_co_star)
        if chosen is None:
            return True
        plan = chosen.plan
        self.plan = plan
        record.plan = plan.summary()
        record.regrasp = isinstance(plan, RegraspPlan)
        if isinstance(plan, RegraspPlan):
            ctx.cradles_in_use[plan.cradle_id] = plan.target.produce
            first = await self._leg(record, plan.first, chosen)
            if first is None:
                ctx.cradles_in_use.pop(plan.cradle_id, None)
                return await self._missed(record)
            self._begin(record, PickPhase.LOOK)
            second = await self._plan_from_cradle(
                record, plan.cradle_id, plan.first.body.radius_m, holder_id, T_base_co_star
            )
            if second is None:
                return True  # the record says why; the produce waits in the cradle
            plan = plan.with_second(second)
            self.plan = plan
            record.plan = plan.summary()
            final = await self._leg(record, second, None, last=True)
            if final is not None:
                ctx.cradles_in_use.pop(plan.cradle_id, None)
        else:
            final = await self._leg(record, plan, chosen, last=True)
        if final is None:
            return await self._missed(record)
        return await self._finish(record, final, holder_id)

    async def _from_cradle(
        self, record: PickRecord, cradle_id: str, holder_id: str, T_base_co_star: NDArray[np.float64]
    ) -> bool | None:
        """Pick the produce a pick left in a cradle (its second grasp failed or missed) into the
        cup. ``None``: the cradle is empty (freed); ``True``: the record is complete; ``False``:
        the grasp missed (try again)."""
        ctx = self.ctx
        cradle = ctx.planner.cradles.get(cradle_id)
        kind = ctx.cradles_in_use.get(cradle_id)
        if cradle is None or kind is None:
            ctx.cradles_in_use.pop(cradle_id, None)
            return None
        record.produce = kind
        self._begin(record, PickPhase.LOOK)
        radius = 0.02
        q_view = self._view_joints(cradle.camera_view(radius))
        if q_view is None or not await self._checked_move(q_view, f"cradle {cradle_id}"):
            record.outcome = PickOutcome.PLAN_FAILED
            record.reason = f"cradle {cradle_id} holds a produce and its view is out of reach"
            return True
        plan = await self._plan_from_cradle(
            record, cradle_id, radius, holder_id, T_base_co_star, empty_ok=True
        )
        if plan is None:
            ctx.cradles_in_use.pop(cradle_id, None)
            if record.outcome is not PickOutcome.NO_PRODUCE:
                # Left for the operator: the cradle is not used again until it is cleared.
                ctx.cradles_blocked.add(cradle_id)
                self._note(
                    f"cradle {cradle_id} holds a produce no grasp reaches ({record.reason}): not used again"
                )
            record.outcome, record.reason = PickOutcome.INTERRUPTED, ""
            return None
        self.plan = plan
        record.plan = plan.summary()
        record.regrasp = True
        final = await self._leg(record, plan, None, last=True)
        if final is None:
            return await self._missed(record)
        ctx.cradles_in_use.pop(cradle_id, None)
        return await self._finish(record, final, holder_id)

    async def _finish(self, record: PickRecord, final: Plan, holder_id: str) -> bool:
        """After the release into the cup: the look into it, home, the judgement."""
        ctx = self.ctx
        if ctx.line is not None:
            ctx.line.placed()
        ctx.excluded_px.clear()  # the table changed
        await self._look_into_holder(record, final, holder_id)
        self._begin(record, PickPhase.HOME)
        await self._home()
        self._end(record)
        score = await ctx.score_hook() if ctx.score_hook is not None else None
        look = record.checks.get("holder", {}).get("verdict")
        if score is None:
            record.outcome = PickOutcome.MISPLACED if look == "misplaced" else PickOutcome.PLACED
            record.reason = f"placed into {holder_id}" + (f" ({look})" if look else "")
        else:
            record.score = score
            ok = bool(score.get("success"))
            record.outcome = PickOutcome.SUCCESS if ok else PickOutcome.MISPLACED
            record.reason = "placed root-down" if ok else str(score.get("reason"))
        return True

    async def _missed(self, record: PickRecord) -> bool:
        """A grasp missed: scored (the simulated world judges the attempt), then tried again."""
        record.outcome = PickOutcome.GRASP_MISSED
        self._begin(record, PickPhase.HOME)
        await self._home()
        self._end(record)
        if self.ctx.score_hook is not None:
            score = await self.ctx.score_hook()
            record.score = score
            if score is not None:
                record.checks.setdefault("missed_scores", []).append(score)
        return False

    async def _home(self) -> None:
        q_obs = self.ctx.planner.q_observe
        if not await self._checked_move(q_obs, "home"):
            # Straight up first, then home (the model found the direct way blocked).
            ctx = self.ctx
            T_up = fk_flange(ctx.model, ctx.robot.state().q)
            T_up[2, 3] += 0.1
            ik = ik_nearest(ctx.model, T_up, np.asarray(ctx.robot.state().q, dtype=np.float64))
            if ik.ok and ik.q is not None and await self._checked_move(ik.q, "home, up"):
                if await self._checked_move(q_obs, "home"):
                    return
            await self.move_to_joints(q_obs)  # the last resort: the unchecked way home

    async def _leg(
        self,
        record: PickRecord,
        plan: Plan,
        chosen: _Chosen | None,
        *,
        last: bool = False,
        start: int = 0,
        resumed: bool = False,
    ) -> Plan | None:
        """Carry out one grasp and its placement (the plan's segments), with the closed-loop
        checks: a fresh look from wp1 (planned again if the produce moved), the gripper's width
        after closing and after the lift. Returns the plan carried out (planned again, maybe), or
        ``None`` when the grasp missed (the gripper is open, the arm back at wp1). With ``last``,
        the final joint motion home is left out (the holder look comes first).

        ``start``: the segment to begin with; with ``resumed`` it was cut short and continues
        from where the arm stopped (:meth:`finish`). Every motion is held and resumed with the
        cell (``held()``), and the record is checkpointed before it and before the release.
        """
        ctx = self.ctx
        cl = ctx.config.planning.closed_loop
        profile = plan.profile
        tol = cl.grasp_width_tolerance_m
        progress = self.progress
        opening = min(
            ctx.gripper.stroke_m, plan.grasp_width_m + ctx.config.planning.fingers.preshape_margin_m
        )
        segments = list(plan.segments)
        if last and segments and segments[-1].phase == "home":
            segments = segments[:-1]
        progress.plan, progress.holder_id = plan, plan.holder_id
        record.checks.setdefault("legs", []).append({"site": plan.site, "holder": plan.holder_id})
        check = record.checks["legs"][-1]
        relooked, slip_checked = start > 0, start > 0
        held_width = ctx.gripper.state().width_m if progress.holding else 0.0
        i = start
        while i < len(segments):
            seg = segments[i]
            motion, marks = seg.motion, seg.marks
            if resumed and i == start:
                await self._wait_while_held()
                with ctx.compute():
                    motion, marks = resume_segment(
                        ctx.planner,
                        plan,
                        i,
                        np.asarray(ctx.robot.state().q, dtype=np.float64),
                        progress.passed_marks,
                    )
            else:
                progress.passed_marks = 0
                self._begin(record, PickPhase(seg.phase), **({"plan": plan} if i == 0 else {}))
            progress.segment = i
            if i == 0 and not resumed:
                # Pre-shape the fingers a little wider than the produce while the arm approaches
                # (the checks cleared that opening).
                preshape = asyncio.ensure_future(ctx.gripper.open(width_m=opening))
                try:
                    await self._move(motion, record, marks, resume=self._resume(plan, i))
                finally:
                    if not preshape.done():
                        await asyncio.wait([preshape])
                preshape.result()
            else:
                if seg.phase == "reorient" and ctx.line is not None:
                    # The reorient motion carries the produce on towards the holders: held at wp1
                    # until a tray is in place.
                    await ctx.line.wait_for_tray()
                await self._move(motion, record, marks, resume=self._resume(plan, i))
            if seg.phase == "approach" and cl.relook and chosen is not None and not relooked:
                relooked = True
                again = await self._relook(record, plan, chosen, check)
                if again is False:
                    return None  # gone from where it was: observe again
                if isinstance(again, Plan):
                    plan = again
                    progress.plan = plan
                    opening = min(
                        ctx.gripper.stroke_m,
                        plan.grasp_width_m + ctx.config.planning.fingers.preshape_margin_m,
                    )
                    await ctx.gripper.open(width_m=opening)
                    segments = list(plan.segments)
                    if last and segments and segments[-1].phase == "home":
                        segments = segments[:-1]
                    i = 0
                    continue
            if seg.phase == "descend":
                self._begin(record, PickPhase.GRASP)
                grasp = await ctx.gripper.grasp(
                    force_pct=profile.grasp_force_pct, speed_pct=profile.grasp_speed_pct
                )
                expected = plan.grasp_width_m
                # An empty close reads far narrower than the produce (its width is estimated
                # from one view: a quarter off is still a grasp).
                held = grasp.holding and grasp.width_m >= expected - max(tol, 0.25 * expected)
                progress.holding = held
                held_width = grasp.width_m
                check["grasp"] = {"holding": grasp.holding, "width_m": grasp.width_m, "expected_m": expected}
                if not held:
                    check["grasp"]["missed"] = True
                    await ctx.gripper.open(width_m=opening)
                    lift = next((s for s in segments[i + 1 :] if s.phase == "lift"), None)
                    if lift is not None:
                        self._begin(record, PickPhase.LIFT)
                        await self._move(lift.motion)
                    record.reason = (
                        f"the gripper closed to {grasp.width_m * 1000:.1f} mm, the produce is "
                        f"{expected * 1000:.1f} mm: missed"
                    )
                    return None
            elif seg.phase == "lift" and not slip_checked:
                slip_checked = True
                state = ctx.gripper.state()
                check["after_lift"] = {"holding": state.holding, "width_m": state.width_m}
                if not state.holding or state.width_m < held_width - tol:
                    check["after_lift"]["slipped"] = True
                    progress.holding = False
                    await ctx.gripper.open(width_m=opening)
                    record.reason = f"slipped out on the lift (width {state.width_m * 1000:.1f} mm)"
                    return None
            elif seg.phase == "place":
                into_cup = plan.site == "cup"
                if into_cup:
                    # The release is recorded before the gripper opens, together with its phase
                    # (one write holds both): after a crash from here on the produce counts as
                    # placed and is never placed a second time.
                    record.placed = True
                    progress.released = True
                self._begin(record, PickPhase.RELEASE)
                if into_cup and self._checkpoint is not None:
                    with ctx.compute():
                        await self._checkpoint()
                # Wider than what the fingers hold (the plan's width is an estimate from a view).
                margin = ctx.config.planning.fingers.preshape_margin_m
                await ctx.gripper.open(width_m=min(ctx.gripper.stroke_m, max(opening, held_width + margin)))
                progress.holding = False
            i += 1
        return plan

    def _resume(self, plan: Plan, index: int) -> Resume:
        def resume(q_now: NDArray[np.float64], passed: int) -> tuple[Trajectory, Marks]:
            return resume_segment(self.ctx.planner, plan, index, q_now, passed)

        return resume

    async def finish(self, record: PickRecord, progress: PickProgress) -> PickRecord:
        """Finish a pick that was cut short with the produce in the gripper: the rest of its
        interrupted segment from where the arm stopped, then the grasp's plan to its site, the
        release, the retreat (the way back after Stop, Abort or a fault). Into a cup it ends
        with the look and the judgement as a pick does; into a cradle (the first grasp of a
        regrasp) the produce waits there for the next pick."""
        assert progress.plan is not None and progress.segment is not None and progress.holder_id is not None
        ctx = self.ctx
        self.plan = progress.plan
        self.progress = progress
        t_start = record.phases[0].start_s if record.phases else ctx.clock()
        plan = progress.plan
        done = await self._leg(record, plan, None, last=True, start=progress.segment, resumed=True)
        if done is not None and plan.site == "cradle":
            ctx.cradles_in_use[plan.holder_id] = plan.target.produce
            await self._home()
            self._end(record)
            record.outcome, record.reason = PickOutcome.INTERRUPTED, f"left in cradle {plan.holder_id}"
        elif done is not None:
            await self._finish(record, done, plan.holder_id)
        record.cycle_s = ctx.clock() - t_start
        return record

    async def _relook(
        self, record: PickRecord, plan: Plan, chosen: _Chosen, check: dict[str, Any]
    ) -> Plan | bool | None:
        """A fresh frame from wp1: ``None`` (as planned, or the camera cannot see it from here),
        a new :class:`Plan` (it moved more than ``replan_shift_m``), or ``False`` (not found where
        it was, or no plan reaches it now)."""
        ctx = self.ctx
        cl = ctx.config.planning.closed_loop
        body = plan.body
        T_base_ca = self._camera_pose()
        if not _in_view(body.center_base, T_base_ca, ctx.camera.intrinsics, ctx.config.perception):
            check["relook"] = {"skipped": "not in the camera's view from wp1"}
            return None
        frame = await ctx.camera.capture(timeout_s=2.0)
        result = await self._perceive_near(
            frame, T_base_ca, body.center_base, body.radius_m + 0.03, chosen.result.produce
        )
        if result.body_points_ca.shape[0] < 20:
            check["relook"] = {"found": False}
            record.reason = "the produce was not where it was planned at wp1"
            return False
        body_now = self._body(result)
        if body_now is None:
            check["relook"] = {"found": False}
            return False
        shift = float(np.linalg.norm(body_now.center_base - body.center_base))
        check["relook"] = {"found": True, "shift_m": shift, "replanned": shift > cl.replan_shift_m}
        if shift <= cl.replan_shift_m:
            return None
        evidence = self._evidence(result, frame)
        if not evidence.known:  # moved, not turned over: the root is where it was, relative to the body
            evidence = replace(
                chosen.evidence,
                point_base=None
                if chosen.evidence.point_base is None
                else chosen.evidence.point_base + (body_now.center_base - body.center_base),
            )
        q_now = np.asarray(ctx.robot.state().q, dtype=np.float64)

        def replanned() -> Plan | PlanFailure:
            return ctx.planner.replan(
                plan, self.pick_target(result, frame, T_base_ca, evidence), q_start=q_now
            )

        again = await self._compute(replanned)
        if isinstance(again, PlanFailure):
            check["relook"]["failure"] = f"{again.reason}: {again.detail}"
            if shift <= _KEEP_PLAN_SHIFTS * cl.replan_shift_m:
                # A shift this small is as likely the other view's estimate as a move: the
                # checked plan stands.
                check["relook"]["kept"] = True
                return None
            record.reason = f"moved {shift * 1000:.0f} mm and no plan reaches it now ({again.reason})"
            return False
        record.checks.setdefault("replans", 0)
        record.checks["replans"] += 1
        return again

    def _body(self, result: PerceptionResult) -> BodyEstimate | None:
        if result.T_base_ca is None or result.body_points_ca.shape[0] < 20:
            return None
        try:
            return fit_body(transform_points(result.T_base_ca, result.body_points_ca))
        except PlanningError:
            return None

    async def _plan_from_cradle(
        self,
        record: PickRecord,
        cradle_id: str,
        radius_m: float,
        holder_id: str,
        T_base_co_star: NDArray[np.float64],
        *,
        empty_ok: bool = False,
    ) -> Plan | None:
        """At a cradle's view: look, and plan the grasp from the cradle into the cup afresh from
        what the camera sees. The produce is what the depth shows in the seat (within
        ``_CRADLE_REACH_M`` of it, off the cradle's own faces: the cradle's shape is known, a
        segmenter's mask in front of it is not needed); its root as segmented when it shows
        there, else as the first grasp set it down (facing the cradle's root direction).
        ``None``: the record says why (the produce stays in the cradle, the cradle stays in use);
        with ``empty_ok``, an empty cradle is ``NO_PRODUCE``."""
        ctx = self.ctx
        cradle = ctx.planner.cradles[cradle_id]
        frame = await ctx.camera.capture(timeout_s=2.0)
        T_base_ca = self._camera_pose()
        profile = ctx.config.planning.profiles.get(record.produce or "")
        seat = cradle.seat(radius_m, 1.0 if profile is None else profile.oblateness)
        points = await self._compute(lambda: self._region_points(frame, T_base_ca, seat, _CRADLE_REACH_M))
        result = await self._perceive_near(frame, T_base_ca, seat, radius_m + 0.03, record.produce)  # type: ignore[arg-type]
        if not self._root_in_seat(result, seat, radius_m):
            # Set down facing the camera, its root does not show: turned the other way? Looking
            # from behind says (and the depth there is as good).
            behind = await self._look_from(
                cradle.camera_view(radius_m, 1.0 if profile is None else profile.oblateness, side=-1.0),
                f"cradle {cradle_id} from behind",
            )
            if behind is not None:
                other = await self._perceive_near(behind[0], behind[1], seat, radius_m + 0.03, record.produce)  # type: ignore[arg-type]
                # Turned over in the groove is rare: only a clear root from behind says so.
                if self._root_in_seat(other, seat, radius_m) and other.confidence >= _FLIPPED_CONFIDENCE:
                    frame, T_base_ca, result = behind[0], behind[1], other
                    points = await self._compute(
                        lambda: self._region_points(behind[0], behind[1], seat, _CRADLE_REACH_M)
                    )
                record.perception["cradle_behind"] = other.to_json()
        self.frame, self.perception = frame, result
        if self._on_perceived is not None:
            self._on_perceived(frame, result)
        record.perception["cradle"] = {**result.to_json(), "seat_points": int(points.shape[0])}
        failure: str | None = None
        second: Plan | PlanFailure | None = None
        try:
            body = fit_body(points) if points.shape[0] >= 30 else None
        except PlanningError:
            body = None
        if body is None:
            failure = f"nothing in the cradle's seat ({points.shape[0]} points)"
            if empty_ok:
                record.outcome = PickOutcome.NO_PRODUCE
                return None
        else:
            # The groove holds the root axis across it and level: the root faces one way or the
            # other. Seen, the root says which (its measured tilt, in a view this oblique, is
            # worse than the groove's); unseen, it faces the way it was set down.
            n = cradle.root_direction
            side = self._seen_root_side(result, body, n)
            if side != 0:
                n = side * n
                source, conf = "seen", result.confidence
            else:
                source, conf = "predicted", 0.5
            c = body.center_base + body.radius_m * n
            record.perception["cradle"]["root_source"] = source
            target = PickTarget(
                produce=record.produce or result.produce or "tomato",  # type: ignore[arg-type]
                c_base=c,
                n_base=n,
                body_points_base=points,
                obstacle_points_base=np.zeros((0, 3)),  # nothing but the cradle (modelled) is there
                score=float(result.score or 1.0),
                body=body,
                root_source=source,
                root_confidence=float(conf),
            )
            q_now = np.asarray(ctx.robot.state().q, dtype=np.float64)
            second = await self._compute(
                lambda: ctx.planner.plan_pick(target, holder_id, T_base_co_star, q_start=q_now)
            )
            if isinstance(second, PlanFailure) and source == "seen":
                # No grasp for the root as seen from here: as it was set down, then.
                d = cradle.root_direction
                again = replace(
                    target, c_base=body.center_base + body.radius_m * d, n_base=d, root_source="predicted"
                )
                retry = await self._compute(
                    lambda: ctx.planner.plan_pick(again, holder_id, T_base_co_star, q_start=q_now)
                )
                if isinstance(retry, Plan):
                    second = retry
                    record.perception["cradle"]["root_source"] = "predicted"
            if isinstance(second, PlanFailure):
                failure = f"{second.reason}: {second.detail}"
        if failure is not None or not isinstance(second, Plan):
            self._end(record)
            record.outcome = PickOutcome.PLAN_FAILED
            record.reason = f"the grasp from cradle {cradle_id}: {failure}"
            if isinstance(second, PlanFailure):
                record.plan = {**(record.plan or {}), "rejections": [r.__dict__ for r in second.rejections]}
            await self._home()
            return None
        return second

    def _seen_root_side(self, result: PerceptionResult, body: BodyEstimate, axis: NDArray[np.float64]) -> int:
        """Which end of the groove's axis (``axis``: the way the first grasp set the root down) the
        seen root is at: ``+1``, ``-1``, or ``0`` (not seen, or the evidence disagrees). Where the
        root's points lie (their centroid off the body's centre, along the axis) decides; the
        fitted normal, whose sign a steep view of a small patch can get wrong, must agree with
        it. Turned over in the groove is rare, so seen the other way (``-1``) counts only at
        ``_FLIPPED_CONFIDENCE``: the segmenter also marks the far pole of a tomato lying in the
        groove as a root now and then, and the set-down prediction is right far more often."""
        if not self._root_in_seat(result, body.center_base, body.radius_m):
            return 0
        assert result.normal_base is not None and result.centroid_base is not None
        along = float((result.centroid_base - body.center_base) @ axis) / body.radius_m
        facing = float(result.normal_base @ axis)
        if abs(along) < _ROOT_SIDE_MIN_OFFSET or along * facing <= 0.0:
            return 0
        if along < 0.0 and result.confidence < _FLIPPED_CONFIDENCE:
            return 0
        return 1 if along > 0.0 else -1

    def _root_in_seat(self, result: PerceptionResult, centre: NDArray[np.float64], radius_m: float) -> bool:
        """A measured root, confident enough, on the produce in a cradle's seat."""
        return (
            result.status == "ok"
            and result.normal_base is not None
            and result.centroid_base is not None
            and float(np.linalg.norm(result.centroid_base - centre)) <= radius_m + 0.015
            and result.confidence >= self.ctx.config.perception.root_evidence.min_confidence
        )

    def _region_points(
        self,
        frame: RgbdFrame,
        T_base_ca: NDArray[np.float64],
        centre_base: NDArray[np.float64],
        radius_m: float,
    ) -> NDArray[np.float64]:
        """(N, 3) the frame's depth points within ``radius_m`` of ``centre_base`` that are not on
        the cell's own objects, ``base`` (m): what lies in a known place (a cradle's seat, a cup)."""
        K = frame.intrinsics
        p = transform_points(invert_transform(T_base_ca), centre_base)
        if p[2] <= 0.01:
            return np.zeros((0, 3))
        u0, v0 = K.fx * p[0] / p[2] + K.cx, K.fy * p[1] / p[2] + K.cy
        r_px = K.fx * radius_m / max(p[2] - radius_m, 0.02)
        x0, x1 = max(int(u0 - r_px), 0), min(int(u0 + r_px) + 1, K.width)
        y0, y1 = max(int(v0 - r_px), 0), min(int(v0 + r_px) + 1, K.height)
        if x0 >= x1 or y0 >= y1:
            return np.zeros((0, 3))
        z = frame.depth[y0:y1, x0:x1].astype(np.float64) * frame.depth_scale_m
        vs, us = np.nonzero(z > 0)
        pts = backproject_pixels(us + float(x0), vs + float(y0), z[vs, us], K)
        pts = transform_points(T_base_ca, pts)
        pts = pts[np.linalg.norm(pts - centre_base, axis=1) <= radius_m]
        return pts[~self.ctx.planner.collisions.near_objects(pts, _ON_CELL_M)]

    async def _look_into_holder(self, record: PickRecord, plan: Plan, holder_id: str) -> None:
        """After the release: the camera looks straight down into the cup. ``placed_root_down``
        (the produce there, no root on its top: a root-down tomato shows no calyx, an onion its
        neck up), or ``misplaced`` (nothing there, or a root showing); kept in the record, the
        frame in :attr:`holder_frame`."""
        ctx = self.ctx
        cl = ctx.config.planning.closed_loop
        if not cl.holder_look:
            return
        self._begin(record, PickPhase.LOOK)
        p = plan.p_g_star
        floor = p[2] - ctx.planner.cup_floor_below(holder_id)
        inside = np.array([p[0], p[1], floor + plan.body.radius_m])
        here = self._camera_pose()
        if _in_view(inside, here, ctx.camera.intrinsics, ctx.config.perception) and here[2, 2] < -0.7:
            # Retreated above the cup with the camera looking down into it: look from here.
            looked: tuple[RgbdFrame, NDArray[np.float64]] | None = (
                await ctx.camera.capture(timeout_s=2.0),
                here,
            )
        else:
            eye = np.array([p[0], p[1], floor + cl.holder_view_height_m])
            looked = await self._look_from(look_at(eye, np.array([p[0], p[1], floor])), "holder look")
        if looked is None:
            record.checks["holder"] = {"verdict": None, "detail": self.notes[-1] if self.notes else "no view"}
            return
        frame, T_base_ca = looked
        self.holder_frame = frame
        result = await self._perceive_near(
            frame, T_base_ca, np.array([p[0], p[1], floor + plan.body.radius_m]), 0.05, None
        )
        # What is in the cup is what was placed (a segmenter may name it otherwise out of context).
        result = replace(result, produce=plan.target.produce)
        if result.body_mask is None or result.body_points_ca.shape[0] < 20:
            verdict, detail = "misplaced", "nothing in the cup"
        elif result.status == "no_root_visible":
            evidence = self._evidence(result, frame)
            verdict, detail = "placed_root_down", f"no root on its top ({evidence.source}: {evidence.detail})"
        else:
            evidence = self._evidence(result, frame)
            sure = evidence.confidence >= ctx.config.perception.root_evidence.min_confidence
            down = evidence.direction_base is not None and float(evidence.direction_base[2]) < -0.85
            # A root patch is a small part of what shows from above; a "root" as large as half the
            # body is a mask that does not know the cup.
            root_px = 0 if result.root_mask is None else int(np.count_nonzero(result.root_mask))
            share = root_px / max(int(np.count_nonzero(result.body_mask)), 1)
            verdict = "misplaced" if sure and not down and share < 0.4 else "placed_root_down"
            detail = f"{evidence.source} ({evidence.confidence:.2f}, root {share:.0%}): {evidence.detail}"
        record.checks["holder"] = {"verdict": verdict, "detail": detail, "status": result.status}


def _mask_centre(mask: NDArray[np.bool_]) -> NDArray[np.float64]:
    """The mask pixel (u, v) nearest the mask's mean, px (inside the mask even when it is not
    convex, e.g. a body partly hidden by a neighbour)."""
    vs, us = np.nonzero(mask)
    u0, v0 = us.mean(), vs.mean()
    k = int(np.argmin((us - u0) ** 2 + (vs - v0) ** 2))
    return np.array([float(us[k]), float(vs[k])])


def _dilate(mask: NDArray[np.bool_], px: int) -> NDArray[np.uint8]:
    """The mask dilated by a square of ``2 px + 1`` pixels, as 0/1 ``uint8``."""
    import cv2

    kernel = np.ones((2 * px + 1, 2 * px + 1), np.uint8)
    return cv2.dilate(mask.view(np.uint8), kernel)
