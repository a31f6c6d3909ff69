"""Simulated Jodell RG52-050: a 50 mm parallel gripper whose fingers live in the simulated world,
timed like the real gripper.

Every action (open to a width, or close until blocked) costs what it costs on the real cell, on
the command path ``GripperSimConfig.timing`` names (:class:`~rog_cell.cell.config.GripperTimingConfig`):
a command latency before the fingers start, their travel at the rated speed (scaled by the
action's speed %), and a settle after they stop (the force builds up, the status is read). Through
the FR5 tool port that is about 1.8 s per action; directly over Modbus RTU a few tens of
milliseconds plus the travel.

The fingers themselves belong to the world (:class:`SimFingers`): the physical world drives
force-limited finger servos (an action at ``force_pct`` squeezes with ``force_pct`` % of
``max_force_n``) and reports the opening the contacts allow; the kinematic world stops them at
the width of the produce between them. ``holding`` is the object-detected signal of the real
gripper ("blocked while closing"): the fingers stopped more than ``HOLDING_MARGIN_M`` short of
closed.

Faults can be injected (:meth:`SimGripper.inject_fault`); a faulted gripper refuses every move
with :class:`~rog_cell.cell.devices.GripperFault` until :meth:`SimGripper.reset_fault`.
"""

from __future__ import annotations

from typing import Final, Protocol

from rog_cell.cell.config import GripperSimConfig
from rog_cell.cell.devices import DeviceTimeout, GraspOutcome, GripperFault, GripperState
from rog_cell.drivers.sim.clock import SimClock

__all__ = ["SimFingers", "SimGripper", "HOLDING_MARGIN_M"]

HOLDING_MARGIN_M: Final = 0.001
"""A close that stops this far short of fully closed reports an object, m."""
_POLL_S: Final = 0.005
"""Simulated seconds between looks at the fingers while they move."""
_ARRIVED_M: Final = 0.0003
"""Fingers this close to the goal opening have arrived, m."""
_STILL_M_S: Final = 0.002
_BLOCKED_FOR_S: Final = 0.02
"""Fingers slower than ``_STILL_M_S`` for this long short of the goal are blocked by an object."""
_MAX_POLL_GAP_S: Final = 0.25
"""The most device time one poll counts toward a timeout, s: a host stall (a garbage collection,
a busy machine) lets a scaled clock leap seconds while nothing polled the fingers, and is not
time the gripper had to finish."""


class SimFingers(Protocol):
    """The two fingers in the simulated world (openings in m between the pads)."""

    def command_fingers(self, width_m: float, speed_m_s: float, force_n: float) -> None:
        """Drive the opening toward ``width_m`` at ``speed_m_s``, pushing with at most ``force_n``."""
        ...

    def finger_width(self) -> float:
        """The opening now, m."""
        ...

    def finger_speed(self) -> float:
        """Rate of change of the opening now, m/s."""
        ...

    def finger_time(self) -> float:
        """The simulated time the fingers' state belongs to, s (the cell clock's timebase; a
        stepped world lags the clock until its next step)."""
        ...


class SimGripper:
    """A simulated parallel gripper that satisfies :class:`~rog_cell.cell.devices.Gripper`."""

    def __init__(self, config: GripperSimConfig, clock: SimClock, fingers: SimFingers) -> None:
        """Args:
        config: stroke, grip force and the timing of the real command path.
        clock: the simulated cell's clock.
        fingers: the fingers in the simulated world.
        """
        self._cfg = config
        self._timing = config.timing_figures()
        self._clock = clock
        self._fingers = fingers
        self._holding = False
        self._moving = False
        self._fault: str | None = None
        self._stop_requested = False
        self._closed = False

    @property
    def stroke_m(self) -> float:
        return self._cfg.stroke_m

    def state(self) -> GripperState:
        return GripperState(
            width_m=self._fingers.finger_width(),
            holding=self._holding,
            moving=self._moving,
            fault=self._fault,
        )

    def is_moving(self) -> bool:
        return self._moving

    def inject_fault(self, message: str = "gripper fault (injected)") -> None:
        """Latch a fault: the fingers stop and every move is refused until :meth:`reset_fault`."""
        self._fault = message
        self._stop_requested = True

    def reset_fault(self) -> None:
        self._fault = None

    def _check(self) -> None:
        if self._closed:
            raise GripperFault("gripper is closed (driver shut down)", device="gripper")
        if self._fault is not None:
            raise GripperFault(self._fault, device="gripper")

    def _pct(self, name: str, value: float) -> float:
        if not 0.0 < value <= 100.0:
            raise ValueError(f"{name} must be in (0, 100], got {value}")
        return value / 100.0

    async def _act(self, goal_m: float, speed_pct: float, force_pct: float, timeout_s: float) -> float:
        """One action: latency, travel until the fingers arrive or are blocked, settle.

        Returns the opening where the fingers stopped, m.
        """
        self._check()
        speed = self._timing.speed_m_s * self._pct("speed_pct", speed_pct)
        force = self._cfg.max_force_n * self._pct("force_pct", force_pct)
        self._moving = True
        self._stop_requested = False
        t0 = self._clock.now()
        try:
            await self._clock.sleep(self._timing.command_latency_s)
            self._check()
            self._fingers.command_fingers(goal_m, speed, force)
            # Blocking is judged on the fingers' own time (a stepped world is behind the clock
            # until its next step), the timeout on the clock, a host stall counted as one poll.
            t_cmd = self._fingers.finger_time()
            polled = self._clock.now()
            waited = min(polled - t0, self._timing.command_latency_s + _MAX_POLL_GAP_S)
            still_since: float | None = None
            while not self._stop_requested:
                width = self._fingers.finger_width()
                if abs(width - goal_m) <= _ARRIVED_M:
                    break
                seen = self._fingers.finger_time()
                # Still short of the goal for a while (the fingers have had time to start): an
                # object blocks them.
                if abs(self._fingers.finger_speed()) < _STILL_M_S and seen - t_cmd >= _BLOCKED_FOR_S:
                    if still_since is None:
                        still_since = seen
                    elif seen - still_since >= _BLOCKED_FOR_S:
                        break
                else:
                    still_since = None
                now = self._clock.now()
                waited += min(now - polled, _MAX_POLL_GAP_S)
                polled = now
                if waited > timeout_s:
                    raise DeviceTimeout(f"gripper move did not finish within {timeout_s} s", device="gripper")
                await self._clock.sleep(_POLL_S)
            if self._fault is not None:
                raise GripperFault(self._fault, device="gripper")
            await self._clock.sleep(self._timing.settle_s)
            return self._fingers.finger_width()
        finally:
            self._moving = False

    async def open(self, *, width_m: float | None = None, timeout_s: float = 5.0) -> GripperState:
        """Open to ``width_m`` (default: full stroke); any held object is let go."""
        target = self._cfg.stroke_m if width_m is None else float(width_m)
        if not 0.0 <= target <= self._cfg.stroke_m:
            raise ValueError(f"width_m must be within [0, {self._cfg.stroke_m}] m, got {width_m}")
        self._holding = False
        await self._act(target, 100.0, 100.0, timeout_s)
        return self.state()

    async def grasp(
        self, *, force_pct: float = 50.0, speed_pct: float = 100.0, timeout_s: float = 5.0
    ) -> GraspOutcome:
        """Close until blocked or fully closed; ``holding`` is the object-detected signal."""
        self._pct("force_pct", force_pct)
        self._holding = False
        t0 = self._clock.now()
        width = await self._act(0.0, speed_pct, force_pct, timeout_s)
        self._holding = width > HOLDING_MARGIN_M
        return GraspOutcome(holding=self._holding, width_m=width, duration_s=self._clock.now() - t0)

    async def stop(self) -> None:
        self._stop_requested = True

    async def close(self) -> None:
        self._stop_requested = True
        self._closed = True
