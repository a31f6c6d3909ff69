"""Joint-space trajectories: a chain of ruckig segments, and its samples at a controller rate.

A :class:`JointTrajectory` is a sequence of :class:`~.ruckig_planner.RuckigSegment` played one
after the other; each starts in the exact state (position, velocity, acceleration) its
predecessor ends in, so ``q``, ``q̇`` and ``q̈`` are continuous across junctions. It is sampled on
the uniform grid ``t_k = k / rate_hz`` into a :class:`SampledTrajectory`. Joint order is j1..j6,
units rad, rad/s, rad/s²; time is seconds from the start of the trajectory.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from .errors import MotionInputError
from .limits import NUM_JOINTS, JointLimits
from .ruckig_planner import RuckigSegment


class _Sampled(Protocol):
    @property
    def duration(self) -> float: ...

    def sample(self, rate_hz: float) -> SampledTrajectory: ...


__all__ = ["JointState", "SampledTrajectory", "JointTrajectory", "ReversedMotion", "sample_times"]


@dataclass(frozen=True)
class JointState:
    """Joint positions (rad), velocities (rad/s) and accelerations (rad/s²), each (6,)."""

    q: NDArray[np.float64]
    qd: NDArray[np.float64]
    qdd: NDArray[np.float64]


@dataclass(frozen=True)
class SampledTrajectory:
    """A trajectory sampled on a uniform time grid (what a controller streams).

    Attributes:
        t: (N,) sample times, s, ``t[k] = k / rate_hz``; the last sample is at or just after the end
            (at most one period), where the motion has come to its final state.
        q: (N, 6) joint positions, rad.
        qd: (N, 6) joint velocities, rad/s.
        qdd: (N, 6) joint accelerations, rad/s².
        rate_hz: sampling rate, Hz.
    """

    t: NDArray[np.float64]
    q: NDArray[np.float64]
    qd: NDArray[np.float64]
    qdd: NDArray[np.float64]
    rate_hz: float

    def __post_init__(self) -> None:
        n = self.t.shape[0]
        for name in ("q", "qd", "qdd"):
            arr = getattr(self, name)
            if arr.shape != (n, NUM_JOINTS):
                raise MotionInputError(f"sampled trajectory {name}: expected shape ({n}, 6), got {arr.shape}")
        for name in ("t", "q", "qd", "qdd"):
            getattr(self, name).setflags(write=False)

    def __len__(self) -> int:
        return int(self.t.shape[0])


def sample_times(duration_s: float, rate_hz: float) -> NDArray[np.float64]:
    """The uniform grid ``k / rate_hz`` from 0 until the first time at or after ``duration_s``.

    Raises:
        MotionInputError: ``rate_hz`` is not finite and > 0.
    """
    if not math.isfinite(rate_hz) or rate_hz <= 0.0:
        raise MotionInputError(f"sampling rate must be finite and > 0 Hz, got {rate_hz}")
    count = math.ceil(duration_s * rate_hz - 1e-9) + 1
    return np.arange(max(count, 1), dtype=np.float64) / rate_hz


class JointTrajectory:
    """A jerk-limited joint motion made of chained ruckig segments.

    Attributes:
        segments: the chained segments, in order.
        start_times: (M,) time at which each segment starts, s.
        duration: total length, s.
        limits: the joint limits it was planned under (after any speed override).
    """

    def __init__(self, segments: Sequence[RuckigSegment], limits: JointLimits) -> None:
        if not segments:
            raise MotionInputError("a joint trajectory needs at least one segment")
        if any(seg.dofs != NUM_JOINTS for seg in segments):
            raise MotionInputError("every joint trajectory segment must have 6 DoFs")
        self.segments: tuple[RuckigSegment, ...] = tuple(segments)
        starts = [0.0]
        for seg in self.segments[:-1]:
            starts.append(starts[-1] + seg.duration)  # the running sum, as np.cumsum
        self.start_times = np.array(starts)
        self.start_times.setflags(write=False)
        self.duration = float(np.sum([seg.duration for seg in self.segments]))
        self.limits = limits

    @property
    def q_start(self) -> NDArray[np.float64]:
        """(6,) joint positions at t = 0, rad."""
        return self.segments[0].start.position

    @property
    def q_end(self) -> NDArray[np.float64]:
        """(6,) joint positions at the end, rad."""
        return self.segments[-1].target.position

    @property
    def waypoints(self) -> NDArray[np.float64]:
        """(M + 1, 6) the start and every segment target, rad."""
        return np.vstack([self.q_start] + [seg.target.position for seg in self.segments])

    def _locate(self, t: float) -> tuple[RuckigSegment, float]:
        i = int(np.searchsorted(self.start_times, t, side="right")) - 1
        i = min(max(i, 0), len(self.segments) - 1)
        return self.segments[i], t - float(self.start_times[i])

    def at_time(self, t: float) -> JointState:
        """The state at ``t`` s from the start (start state before 0, final state after the end)."""
        if not math.isfinite(t):
            raise MotionInputError(f"time must be finite, got {t}")
        segment, local = self._locate(t)
        q, qd, qdd = segment.at_time(local)
        return JointState(q=q, qd=qd, qdd=qdd)

    def sample(self, rate_hz: float) -> SampledTrajectory:
        """Sample on ``t_k = k / rate_hz`` (see :func:`sample_times`).

        Args:
            rate_hz: sampling rate, Hz (the controller rate, 125 Hz by default in config).
        """
        t = sample_times(self.duration, rate_hz)
        q = np.empty((t.size, NUM_JOINTS))
        qd = np.empty_like(q)
        qdd = np.empty_like(q)
        index = np.clip(np.searchsorted(self.start_times, t, side="right") - 1, 0, len(self.segments) - 1)
        for i, segment in enumerate(self.segments):
            mask = index == i
            if np.any(mask):
                q[mask], qd[mask], qdd[mask] = segment.sample(t[mask] - self.start_times[i])
        return SampledTrajectory(t=t, q=q, qd=qd, qdd=qdd, rate_hz=float(rate_hz))


class ReversedMotion:
    """A motion played backwards: the same joint path from its end to its start, in the same time.

    Valid for any motion that starts and ends at rest (velocity limits are symmetric and the
    acceleration profile mirrors): the lift is the descent reversed, the retreat the placement
    reversed, so each straight segment is planned and checked once.
    """

    def __init__(self, motion: _Sampled) -> None:
        self.motion = motion

    @property
    def duration(self) -> float:
        return float(self.motion.duration)

    def sample(self, rate_hz: float) -> SampledTrajectory:
        fwd = self.motion.sample(rate_hz)
        return SampledTrajectory(
            t=fwd.t.copy(),
            q=fwd.q[::-1].copy(),
            qd=-fwd.qd[::-1],
            qdd=fwd.qdd[::-1].copy(),
            rate_hz=fwd.rate_hz,
        )
