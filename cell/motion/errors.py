"""Typed errors of the motion layer (jerk-limited joint motion and straight Cartesian segments).

Malformed input (NaN targets, wrong shapes, non-positive limits) and trajectory generator failures
raise these errors. An infeasible straight Cartesian segment is an *expected* outcome and is
reported as a value (:class:`~rog_cell.cell.motion.cartesian_line.LineCheck`), not raised.
"""

from __future__ import annotations

from ..errors import CellError

__all__ = [
    "MotionError",
    "MotionInputError",
    "TrajectoryGenerationError",
    "PositionLimitError",
]


class MotionError(CellError):
    """Root of every error raised by ``rog_cell.cell.motion``."""


class MotionInputError(MotionError, ValueError):
    """A motion request is malformed: wrong shape, NaN/inf, non-positive limits, target out of range."""


class TrajectoryGenerationError(MotionError):
    """The trajectory generator (ruckig) could not compute a trajectory for valid-looking input.

    Attributes:
        result: the ruckig result name (e.g. ``"ErrorSynchronizationCalculation"``), or
            ``"RuckigError"`` when ruckig raised.
    """

    def __init__(self, result: str, message: str) -> None:
        self.result = result
        super().__init__(f"trajectory generation failed ({result}): {message}")


class PositionLimitError(MotionError):
    """A planned trajectory leaves a joint's position range between its samples.

    ruckig (community edition) ignores position limits, so :mod:`ruckig_planner` checks the exact
    ``position_extrema`` of every trajectory against the joint range and raises this error.

    Attributes:
        joint: index of the offending joint (0-based, ``0`` = j1).
        value: the extreme position reached, rad.
        bound: the limit it crosses, rad.
        time_s: when the extreme is reached, seconds from the start of the segment.
    """

    def __init__(self, joint: int, value: float, bound: float, time_s: float) -> None:
        self.joint = joint
        self.value = value
        self.bound = bound
        self.time_s = time_s
        side = "upper" if value > bound else "lower"
        super().__init__(
            f"joint {joint + 1} reaches {value:.4f} rad at t={time_s:.3f} s, "
            f"past its {side} limit {bound:.4f} rad"
        )
