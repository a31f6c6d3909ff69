"""Jerk-limited motion: joint trajectories (ruckig) and straight Cartesian segments with fallback.

Public API (SI units: rad, m, s):

* limits: :class:`JointLimits`, :class:`CartesianLimits` (speed override v·k, a·k², j·k³);
* joint motion: :func:`plan_joint_motion` (one 6-DoF calculation), :func:`plan_joint_path`
  (chained, ``"stop"`` or ``"pass_through"``), :func:`via_velocities`, :class:`JointTrajectory`,
  :class:`SampledTrajectory`, :class:`JointState`;
* straight segments: :func:`plan_straight_line` → :class:`LinePlan` (:class:`LineCheck` with a
  typed reason), :func:`plan_linear_motion` → :class:`LinearMotion` (straight, or the joint
  fallback), :class:`LineOptions`, the :class:`LineKinematics` protocol and its FR5 adapter
  :class:`Fr5LineKinematics`; :func:`fr5_joint_limits` (model range + config v/a/j);
* errors: :class:`MotionError` and subclasses.

The only module that imports ruckig is :mod:`.ruckig_planner`.
"""

from .cartesian_line import (
    CartesianLineTrajectory,
    IkSolution,
    LinearMotion,
    LineCheck,
    LineFailure,
    LineKinematics,
    LineOptions,
    LinePlan,
    plan_linear_motion,
    plan_straight_line,
)
from .errors import MotionError, MotionInputError, PositionLimitError, TrajectoryGenerationError
from .fr5_line_kinematics import Fr5LineKinematics, fr5_joint_limits
from .joint_motion import Blend, plan_joint_motion, plan_joint_path, via_velocities
from .joint_trajectory import JointState, JointTrajectory, ReversedMotion, SampledTrajectory, sample_times
from .limits import NUM_JOINTS, CartesianLimits, JointLimits
from .ruckig_planner import BoundaryState, RuckigSegment, calculate

__all__ = [
    "NUM_JOINTS",
    "JointLimits",
    "CartesianLimits",
    "BoundaryState",
    "RuckigSegment",
    "calculate",
    "Blend",
    "plan_joint_motion",
    "plan_joint_path",
    "via_velocities",
    "JointState",
    "JointTrajectory",
    "ReversedMotion",
    "SampledTrajectory",
    "sample_times",
    "LineFailure",
    "IkSolution",
    "LineKinematics",
    "LineCheck",
    "LineOptions",
    "CartesianLineTrajectory",
    "LinePlan",
    "LinearMotion",
    "plan_straight_line",
    "plan_linear_motion",
    "Fr5LineKinematics",
    "fr5_joint_limits",
    "MotionError",
    "MotionInputError",
    "PositionLimitError",
    "TrajectoryGenerationError",
]
