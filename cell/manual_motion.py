"""Bounded manual motion for teaching: joint and Cartesian jog steps, moves to joints or a flange pose.

This is what an operator uses to bring the arm over a holder before teaching it. It is not the pick
path (that is :mod:`.pick`) and it knows nothing of HTTP.

Pre-flight checks, in this order, before anything is sent to the robot:

1. **Cell state.** Manual motion is accepted only in Stopped, Idle, Complete and Aborted
   (:data:`MANUAL_MOTION_STATES`) and only while no job is current: never in Execute or an acting
   state, and not in Held or Suspended either, since there a job is still running and Unhold /
   Unsuspend would continue it from wherever the arm was jogged to. One manual motion at a time.
2. **Robot.** Not faulted and not already moving.
3. **Step bounds.** One jog step moves at most ``max_jog_step_m`` (translation) or
   ``max_jog_step_rad`` (a joint, or the tool rotation).
4. **Speed.** ``speed_pct`` ≤ ``max_speed_pct``: the joint and Cartesian limits are scaled by
   ``k = speed_pct / 100`` (v·k, a·k², j·k³) on top of the configured motion limits.
5. **Trajectory.** Joint range (ruckig's position extrema), a straight line for Cartesian jogs
   (no joint-interpolated fallback), and every sample of the trajectory keeps the TCP inside the
   configured workspace box (``base`` frame).

:meth:`ManualMotion.stop` brakes the arm at once; a stopped motion reports ``completed = False``.
Units: metres, radians, seconds; poses are ``T_base_co`` (flange) unless named ``_g`` (TCP).
"""

from __future__ import annotations

import asyncio
from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .config import ManualMotionConfig
from .devices import MotionOutcome, Robot, Trajectory
from .errors import CellError
from .kinematics import fk_flange, fk_flange_batch, ik_nearest
from .motion import MotionError, plan_joint_motion, plan_straight_line
from .packml import State
from .planning import Planner
from .pose import make_transform, rot_x, rot_y, rot_z, validate_transform

__all__ = [
    "MANUAL_MOTION_STATES",
    "CartesianAxis",
    "ManualMotion",
    "ManualMotionInvalid",
    "ManualMotionRefused",
    "ManualMotionResult",
]

MANUAL_MOTION_STATES = frozenset({State.STOPPED, State.IDLE, State.COMPLETE, State.ABORTED})
"""Cell states in which manual motion is accepted (see the module docstring)."""

CartesianAxis = Literal["x", "y", "z", "rx", "ry", "rz"]


class ManualMotionRefused(CellError):
    """Manual motion is not allowed now (cell state, a running job, a busy or faulted robot).

    Attributes:
        state: the cell state at the time.
    """

    def __init__(self, message: str, state: State) -> None:
        self.state = state
        super().__init__(message)


class ManualMotionInvalid(CellError, ValueError):
    """The requested motion is out of bounds or cannot be planned.

    Attributes:
        field: the request field at fault (e.g. ``delta``, ``speed_pct``, ``q_rad``).
    """

    def __init__(self, field: str, message: str) -> None:
        self.field = field
        super().__init__(message)


@dataclass(frozen=True)
class ManualMotionResult:
    """How a manual motion ended.

    Attributes:
        completed: the whole motion ran (``False``: stopped on request).
        duration_s: device time of the motion, s.
        q_rad: (6,) joints at the end, rad.
        T_base_co: (4, 4) flange pose at the end, m.
    """

    completed: bool
    duration_s: float
    q_rad: NDArray[np.float64]
    T_base_co: NDArray[np.float64]


class ManualMotion:
    """Jog and move the arm within bounds (one motion at a time).

    Args:
        robot: the arm driver.
        planner: the cell's planner (model, joint and Cartesian limits, line kinematics).
        config: bounds of manual motion.
        cell_state: returns the current PackML state.
        job_running: returns whether the cell has a current job.
    """

    def __init__(
        self,
        robot: Robot,
        planner: Planner,
        config: ManualMotionConfig,
        *,
        cell_state: Callable[[], State],
        job_running: Callable[[], bool],
    ) -> None:
        self._robot = robot
        self._planner = planner
        self._model = planner.model
        self._cfg = config
        self._cell_state = cell_state
        self._job_running = job_running
        self._busy = False
        lo = np.asarray(config.workspace_min_m, dtype=np.float64)
        hi = np.asarray(config.workspace_max_m, dtype=np.float64)
        if np.any(lo >= hi):
            raise ValueError("manual_motion.workspace_min_m must be below workspace_max_m on every axis")
        self._box = (lo, hi)

    @property
    def active(self) -> bool:
        """A manual motion is running."""
        return self._busy

    def in_workspace(self, T_base_co: ArrayLike) -> bool:
        """Whether the TCP of flange pose ``T_base_co`` lies inside the workspace box."""
        p_base_g = (np.asarray(T_base_co, dtype=np.float64) @ self._model.T_co_g)[:3, 3]
        lo, hi = self._box
        return bool(np.all(p_base_g >= lo) and np.all(p_base_g <= hi))

    # -- requests ----------------------------------------------------------------------------

    async def jog_joint(
        self, joint: int, delta_rad: float, *, speed_pct: float | None = None
    ) -> ManualMotionResult:
        """Move one joint (1..6) by ``delta_rad`` (|delta| ≤ ``max_jog_step_rad``)."""
        if not 1 <= joint <= 6:
            raise ManualMotionInvalid("joint", f"joint must be 1..6, got {joint}")
        if abs(delta_rad) > self._cfg.max_jog_step_rad:
            raise ManualMotionInvalid(
                "delta", f"a joint jog step is at most {self._cfg.max_jog_step_rad} rad, got {delta_rad}"
            )
        q0 = self._preflight()
        q1 = q0.copy()
        q1[joint - 1] += delta_rad
        return await self._run_joint(q0, q1, speed_pct, "delta")

    async def jog_cartesian(
        self,
        axis: CartesianAxis,
        delta: float,
        *,
        frame: Literal["base", "tool"] = "base",
        speed_pct: float | None = None,
    ) -> ManualMotionResult:
        """Move the TCP along a straight line: ``delta`` m along x/y/z or rad about rx/ry/rz.

        ``frame`` ``base`` moves along (and rotates about, at the TCP) the base axes; ``tool``
        uses the TCP's own axes.
        """
        rotation = axis.startswith("r")
        bound = self._cfg.max_jog_step_rad if rotation else self._cfg.max_jog_step_m
        if abs(delta) > bound:
            unit = "rad" if rotation else "m"
            raise ManualMotionInvalid("delta", f"a Cartesian jog step is at most {bound} {unit}, got {delta}")
        q0 = self._preflight()
        k = self._speed(speed_pct)
        T_base_g = fk_flange(self._model, q0) @ self._model.T_co_g
        index = "xyz".index(axis[-1])
        if rotation:
            R_step = (rot_x, rot_y, rot_z)[index](delta)
            if frame == "base":
                R = R_step @ T_base_g[:3, :3]
            else:
                R = T_base_g[:3, :3] @ R_step
            T_goal_g = make_transform(R, T_base_g[:3, 3])
        else:
            step = np.zeros(3)
            step[index] = delta
            step_base = step if frame == "base" else T_base_g[:3, :3] @ step
            T_goal_g = T_base_g.copy()
            T_goal_g[:3, 3] += step_base
        plan = plan_straight_line(
            q0,
            T_goal_g,
            self._planner.kinematics,
            self._planner.joint_limits.with_speed_override(100.0 * k),
            self._planner.cartesian_limits.time_scaled(k),
            T_co_tcp=self._model.T_co_g,
            options=self._planner.line_options,
        )
        if not plan.check.feasible or plan.trajectory is None:
            raise ManualMotionInvalid("delta", f"no straight line to the jog target: {plan.check.detail}")
        return await self._execute(plan.trajectory, "delta")

    async def move_joints(self, q_rad: ArrayLike, *, speed_pct: float | None = None) -> ManualMotionResult:
        """Move to joints ``q_rad`` (6,) rad along a joint-space motion."""
        q1 = np.asarray(q_rad, dtype=np.float64).reshape(6)
        q0 = self._preflight()
        return await self._run_joint(q0, q1, speed_pct, "q_rad")

    async def move_flange(
        self, T_base_co: ArrayLike, *, speed_pct: float | None = None
    ) -> ManualMotionResult:
        """Move to the flange pose ``T_base_co`` (4, 4) m: the IK solution nearest the current joints."""
        try:
            T = validate_transform(T_base_co, what="T_base_co")
        except ValueError as exc:
            raise ManualMotionInvalid("flange_pose", str(exc)) from None
        if not self.in_workspace(T):
            raise ManualMotionInvalid(
                "flange_pose", "the TCP of this flange pose is outside the workspace box"
            )
        q0 = self._preflight()
        ik = ik_nearest(self._model, T, q0)
        if not ik.ok or ik.q is None:
            raise ManualMotionInvalid("flange_pose", f"flange pose is not reachable: {ik.message}")
        return await self._run_joint(q0, ik.q, speed_pct, "flange_pose")

    async def stop(self) -> None:
        """Brake the arm now if a manual motion runs (never raises)."""
        if self._busy:
            try:
                await self._robot.stop()
            except Exception:  # noqa: BLE001 - a stop request must not fail
                pass

    # -- internals ---------------------------------------------------------------------------

    def _preflight(self) -> NDArray[np.float64]:
        state = self._cell_state()
        if state not in MANUAL_MOTION_STATES:
            allowed = ", ".join(sorted(s.value for s in MANUAL_MOTION_STATES))
            raise ManualMotionRefused(
                f"manual motion is refused in state {state.value} (allowed: {allowed})", state
            )
        if self._job_running():
            raise ManualMotionRefused("manual motion is refused while a job runs", state)
        if self._busy:
            raise ManualMotionRefused("another manual motion is running", state)
        robot_state = self._robot.state()
        if robot_state.fault is not None:
            raise ManualMotionRefused(f"the robot is faulted ({robot_state.fault}); clear it first", state)
        if self._robot.is_moving():
            raise ManualMotionRefused("the robot is moving", state)
        return np.asarray(robot_state.q, dtype=np.float64).copy()

    def _speed(self, speed_pct: float | None) -> float:
        pct = self._cfg.default_speed_pct if speed_pct is None else float(speed_pct)
        if not 0.0 < pct <= self._cfg.max_speed_pct:
            raise ManualMotionInvalid(
                "speed_pct", f"speed_pct must be in (0, {self._cfg.max_speed_pct}], got {speed_pct}"
            )
        return pct / 100.0

    async def _run_joint(
        self, q0: NDArray[np.float64], q1: NDArray[np.float64], speed_pct: float | None, field: str
    ) -> ManualMotionResult:
        k = self._speed(speed_pct)
        if not self._planner.joint_limits.contains(q1):
            raise ManualMotionInvalid(
                field, f"target joints {np.round(q1, 4).tolist()} are outside the joint range"
            )
        try:
            trajectory = plan_joint_motion(q0, q1, self._planner.joint_limits.with_speed_override(100.0 * k))
        except MotionError as exc:
            raise ManualMotionInvalid(field, f"no joint motion to the target: {exc}") from None
        return await self._execute(trajectory, field)

    def _check_workspace(self, trajectory: Trajectory, field: str) -> None:
        # Sampled at the planning rate (a straight segment can only be sampled at its own rate).
        samples = trajectory.sample(self._planner.line_options.rate_hz)
        T_base_co = fk_flange_batch(self._model, samples.q)
        p_base_g = (T_base_co @ self._model.T_co_g)[:, :3, 3]
        lo, hi = self._box
        outside = np.any((p_base_g < lo) | (p_base_g > hi), axis=1)
        if np.any(outside):
            first = int(np.argmax(outside))
            p = np.round(p_base_g[first], 3).tolist()
            raise ManualMotionInvalid(
                field, f"the TCP would leave the workspace box (at {p} m, t = {samples.t[first]:.2f} s)"
            )

    async def _execute(self, trajectory: Trajectory, field: str) -> ManualMotionResult:
        self._check_workspace(trajectory, field)
        # Re-check right before sending: planning ran synchronously, but be strict about the lock.
        if self._busy:
            raise ManualMotionRefused("another manual motion is running", self._cell_state())
        self._busy = True
        try:
            timeout_s = min(self._cfg.timeout_s, trajectory.duration * 2.0 + 5.0)
            outcome: MotionOutcome = await self._robot.execute(trajectory, timeout_s=timeout_s)
        except asyncio.CancelledError:
            await self._robot.stop()
            raise
        finally:
            self._busy = False
        q = np.asarray(outcome.q_final, dtype=np.float64)
        return ManualMotionResult(
            completed=outcome.completed,
            duration_s=outcome.duration_s,
            q_rad=q,
            T_base_co=fk_flange(self._model, q),
        )
