"""Simulated FR5: follows joint trajectories in (scaled) real time and reports joint states.

One background task (:meth:`SimRobot.start`) ticks the arm at ``RobotSimConfig.state_rate_hz``
of **simulated** time (125 Hz, the controller rate) and publishes a
:class:`~rog_cell.cell.devices.RobotState` for **every** period, stamped with its period's
simulated time, as a controller streams its state. With ``time_scale > 1`` several simulated
periods may pass per wall tick (the wall tick is capped at 500 Hz): they are all published, in
order, so a listener (the simulated world) follows the motion period by period. The periods of
one wall tick run inside ``step_window`` (the simulated cell freezes its clock there, so the
world's physics costs no simulated time).

Behaviour a caller can rely on:

* ``execute`` follows a :class:`~rog_cell.cell.motion.JointTrajectory` that starts at the current
  joints; every commanded sample is checked against the joint position limits (a violation is a
  fault, as on the real controller).
* ``stop`` is acted on at the next tick (within one control period): each joint brakes at its
  acceleration limit to standstill, and ``execute`` returns ``completed = False``.
* Faults (:meth:`SimRobot.inject_fault`: a protective stop or a lost connection) halt the arm at
  once, make a running ``execute`` raise :class:`~rog_cell.cell.devices.RobotFault`, and latch
  until :meth:`SimRobot.reset_fault`. Nothing ever moves by itself.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from rog_cell.cell.config import RobotSimConfig
from rog_cell.cell.devices import DeviceTimeout, MotionOutcome, RobotFault, RobotState, Trajectory
from rog_cell.cell.motion import JointLimits, SampledTrajectory
from rog_cell.drivers.sim.clock import SimClock

__all__ = ["SimRobot", "FaultKind", "FAULT_CODES"]

FaultKind = Literal["protective_stop", "connection_lost", "joint_limit"]

FAULT_CODES: dict[FaultKind, int] = {"protective_stop": 1001, "connection_lost": 1002, "joint_limit": 1003}
"""Codes the simulator reports with each fault kind (its own numbering, not the controller's)."""

_MAX_WALL_TICK_HZ = 500.0
_START_TOLERANCE_RAD = 1e-3


@dataclass
class _Active:
    samples: SampledTrajectory
    duration: float
    t0: float
    done: asyncio.Future[MotionOutcome]
    braking_from: float | None = None


class SimRobot:
    """A simulated FR5 that satisfies :class:`~rog_cell.cell.devices.Robot`."""

    def __init__(
        self,
        config: RobotSimConfig,
        clock: SimClock,
        limits: JointLimits,
        q0: ArrayLike,
        *,
        on_state: Callable[[RobotState], None] | None = None,
        step_window: Callable[[], contextlib.AbstractContextManager[None]] = contextlib.nullcontext,
    ) -> None:
        """Args:
        config: state rate and time scale (the clock carries the scale).
        clock: the simulated cell's clock.
        limits: joint position, velocity and acceleration limits (braking uses the latter).
        q0: (6,) initial joints, rad; must lie within the position limits.
        on_state: called with every published joint state, one per period (e.g. the world).
        step_window: wraps the periods of one wall tick (see the module docstring).
        """
        q = np.asarray(q0, dtype=np.float64).reshape(6)
        if not limits.contains(q):
            raise ValueError(f"initial joints {q.tolist()} are outside the joint limits")
        self._cfg = config
        self._clock = clock
        self._limits = limits
        self._q = q.copy()
        self._qd = np.zeros(6)
        self._active: _Active | None = None
        self._brake: tuple[float, NDArray[np.float64], NDArray[np.float64]] | None = None
        self._fault: FaultKind | None = None
        self._fault_msg: str | None = None
        self._on_state = on_state
        self._step_window = step_window
        self._task: asyncio.Task[None] | None = None
        self._closed = False
        self._ticks = 0
        self._next_tick_s = 0.0
        self._last_state = self._make_state()

    # -- lifecycle ---------------------------------------------------------------------------

    async def start(self) -> None:
        """Start the control loop (idempotent)."""
        if self._task is None or self._task.done():
            self._task = asyncio.create_task(self._loop(), name="sim-robot")

    async def close(self) -> None:
        """Stop the control loop; a running motion ends with a fault (idempotent)."""
        self._closed = True
        if self._active is not None and not self._active.done.done():
            self._active.done.set_exception(RobotFault("robot driver closed", device="robot"))
            self._active = None
        if self._task is not None:
            self._task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._task
            self._task = None

    # -- Robot protocol ----------------------------------------------------------------------

    def state(self) -> RobotState:
        return self._last_state

    def is_moving(self) -> bool:
        return self._active is not None or self._brake is not None

    @property
    def ticks(self) -> int:
        """Control periods simulated so far."""
        return self._ticks

    async def execute(self, trajectory: Trajectory, *, timeout_s: float) -> MotionOutcome:
        """Follow ``trajectory``; see the module docstring for stops and faults.

        The trajectory is sampled once at the state rate (as a controller streams it) and played
        with linear interpolation between samples at the exact simulated time.
        """
        self._raise_if_unusable()
        if self.is_moving():
            raise RobotFault("a motion is already running", device="robot")
        samples = trajectory.sample(self._cfg.state_rate_hz)
        start_err = float(np.max(np.abs(samples.q[0] - self._q)))
        if start_err > _START_TOLERANCE_RAD:
            raise ValueError(f"trajectory starts {start_err:.4f} rad away from the current joints")
        if self._task is None:
            await self.start()
        done: asyncio.Future[MotionOutcome] = asyncio.get_running_loop().create_future()
        self._active = _Active(samples=samples, duration=trajectory.duration, t0=self._clock.now(), done=done)
        # The timeout is device (simulated) time: the clock may stand still while the simulator
        # computes, so the wait is re-armed until the simulated deadline has really passed.
        deadline = self._clock.now() + timeout_s
        while not done.done():
            remaining = deadline - self._clock.now()
            if remaining <= 0.0:
                # A stalled host lets the clock run past periods nobody played: play them first.
                self._catch_up()
                if done.done():
                    break
                self._begin_brake()
                raise DeviceTimeout(f"motion did not finish within {timeout_s} s", device="robot")
            await asyncio.wait({done}, timeout=self._clock.wall_period(remaining))
        return done.result()

    async def stop(self, *, timeout_s: float = 1.0) -> None:
        """Brake to standstill; returns once the arm no longer moves."""
        if self._closed:
            return
        self._begin_brake()
        deadline = self._clock.now() + timeout_s
        while self.is_moving() and self._fault is None:
            if self._clock.now() > deadline:
                self._catch_up()
                if not self.is_moving():
                    break
                raise DeviceTimeout(f"robot did not stop within {timeout_s} s", device="robot")
            await self._clock.sleep(1.0 / self._cfg.state_rate_hz)

    async def reset_fault(self, *, timeout_s: float = 2.0) -> None:
        """Clear a latched fault; the arm stays where it is."""
        self._fault = None
        self._fault_msg = None
        self._last_state = self._make_state()

    # -- simulation controls -----------------------------------------------------------------

    def inject_fault(self, kind: FaultKind = "protective_stop", message: str | None = None) -> None:
        """Fault the arm now: it halts, a running ``execute`` raises, the fault latches."""
        text = (
            message
            or {
                "protective_stop": "protective stop",
                "connection_lost": "connection to the controller lost",
                "joint_limit": "joint limit exceeded",
            }[kind]
        )
        self._set_fault(kind, text)

    # -- internals ---------------------------------------------------------------------------

    def _raise_if_unusable(self) -> None:
        if self._closed:
            raise RobotFault("robot driver is closed", device="robot")
        if self._fault is not None:
            raise RobotFault(self._fault_msg or self._fault, code=FAULT_CODES[self._fault], device="robot")

    def _make_state(self, t: float | None = None) -> RobotState:
        return RobotState(
            q=self._q.copy(),
            qd=self._qd.copy(),
            time_s=self._clock.now() if t is None else t,
            moving=self.is_moving(),
            fault=self._fault_msg,
            fault_code=FAULT_CODES[self._fault] if self._fault else None,
        )

    def _set_fault(self, kind: FaultKind, message: str) -> None:
        self._fault = kind
        self._fault_msg = message
        self._qd = np.zeros(6)
        self._brake = None
        active, self._active = self._active, None
        if active is not None and not active.done.done():
            active.done.set_exception(RobotFault(message, code=FAULT_CODES[kind], device="robot"))
        self._last_state = self._make_state()

    def _begin_brake(self) -> None:
        if self._active is None and self._brake is None:
            return
        if self._brake is None:
            self._brake = (self._clock.now(), self._q.copy(), self._qd.copy())

    def _braking_state(self, t: float) -> tuple[NDArray[np.float64], NDArray[np.float64], bool]:
        """Joints and velocities ``t`` s into a brake at the acceleration limits; ``True`` at rest."""
        assert self._brake is not None
        t_brake, q0, v0 = self._brake
        dt = max(0.0, t - t_brake)
        a = self._limits.acceleration
        t_stop = np.abs(v0) / a
        tau = np.minimum(dt, t_stop)
        direction = np.sign(v0)
        q = q0 + v0 * tau - 0.5 * direction * a * tau**2
        v = v0 - direction * a * tau
        return q, v, bool(np.all(dt >= t_stop))

    def _tick(self, now: float) -> None:
        self._ticks += 1
        if self._fault is None:
            if self._brake is not None:
                q, v, at_rest = self._braking_state(now)
                self._q, self._qd = q, v
                if at_rest:
                    self._brake = None
                    self._qd = np.zeros(6)
                    active, self._active = self._active, None
                    if active is not None and not active.done.done():
                        active.done.set_result(
                            MotionOutcome(completed=False, duration_s=now - active.t0, q_final=self._q.copy())
                        )
            elif self._active is not None:
                active = self._active
                t = now - active.t0
                samples = active.samples
                if t >= active.duration:
                    self._q = samples.q[-1].copy()
                    self._qd = np.zeros(6)
                    self._active = None
                    if not active.done.done():
                        active.done.set_result(
                            MotionOutcome(completed=True, duration_s=active.duration, q_final=self._q.copy())
                        )
                else:
                    q, qd = _interpolate(samples, t)
                    if not self._limits.contains(q, tol=1e-9):
                        self._set_fault("joint_limit", f"commanded joints {q.tolist()} outside limits")
                    else:
                        self._q, self._qd = q, qd
        self._last_state = self._make_state(now)
        if self._on_state is not None:
            self._on_state(self._last_state)

    def _catch_up(self) -> None:
        """Play every control period that is due by the clock now (inside ``step_window``)."""
        sim_period = 1.0 / self._cfg.state_rate_hz
        now = self._clock.now()
        with self._step_window():
            while self._next_tick_s <= now + 1e-9 and not self._closed:
                self._tick(self._next_tick_s)
                self._next_tick_s += sim_period

    async def _loop(self) -> None:
        sim_period = 1.0 / self._cfg.state_rate_hz
        wall_period = max(self._clock.wall_period(sim_period), 1.0 / _MAX_WALL_TICK_HZ)
        loop = asyncio.get_running_loop()
        next_wall = loop.time()
        self._next_tick_s = max(self._next_tick_s, self._clock.now())
        while not self._closed:
            next_wall += wall_period
            wake = next_wall
            active = self._active
            if active is not None and self._brake is None:
                # Wake exactly when the motion's last period is due, so a scaled clock adds no
                # dead time after it.
                due = self._next_tick_s + sim_period * max(
                    0.0, math.ceil((active.t0 + active.duration - self._next_tick_s) / sim_period - 1e-9)
                )
                end_wall = loop.time() + self._clock.wall_period(due - self._clock.now())
                wake = min(wake, end_wall)
            await asyncio.sleep(max(0.0, wake - loop.time()))
            self._catch_up()
            if wake < next_wall:
                next_wall = wake


def _interpolate(samples: SampledTrajectory, t: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Joints and velocities at time ``t`` by linear interpolation between uniform samples (the
    start before ``t = 0``: a period that is due before the motion began plays its first sample)."""
    x = max(t, 0.0) * samples.rate_hz
    k = min(int(x), len(samples) - 2) if len(samples) > 1 else 0
    if len(samples) == 1:
        return samples.q[0].copy(), samples.qd[0].copy()
    f = min(max(x - k, 0.0), 1.0)
    q = samples.q[k] + f * (samples.q[k + 1] - samples.q[k])
    qd = samples.qd[k] + f * (samples.qd[k + 1] - samples.qd[k])
    return q, qd
