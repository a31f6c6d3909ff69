"""Point-to-point and chained jerk-limited joint motion (ruckig, time-synchronised joints).

* :func:`plan_joint_motion` — one 6-DoF ruckig calculation from the current state to a goal at
  rest. This is the call the benchmark times.
* :func:`plan_joint_path` — a chain through several joint waypoints, either stopping at each
  (``blend="stop"``) or passing through them (``blend="pass_through"``) with via velocities from
  :func:`via_velocities`. ruckig's community edition has no waypoints, so the chain is a sequence
  of single-segment calculations joined by their boundary states (exact continuity of ``q``,
  ``q̇``, ``q̈``).

Every trajectory is checked against the joint position range through ruckig's exact extrema. A
pass-through segment that overshoots the range is replanned with zero via velocity at its ends.
Joint units: rad, rad/s, rad/s², rad/s³; time in s. Limits come from :class:`JointLimits`
(already scaled by the speed override).
"""

from __future__ import annotations

from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .errors import MotionInputError, PositionLimitError
from .joint_trajectory import JointTrajectory
from .limits import NUM_JOINTS, JointLimits, as_joint_vector
from .ruckig_planner import BoundaryState, RuckigSegment, calculate

__all__ = ["Blend", "plan_joint_motion", "plan_joint_path", "via_velocities", "VIA_VELOCITY_FRACTION"]

Blend = Literal["stop", "pass_through"]
"""How a chained path treats intermediate waypoints: come to rest, or pass through them."""

VIA_VELOCITY_FRACTION = 0.9
"""Via velocities are capped at this fraction of each joint's velocity limit."""


def _check_in_range(q: NDArray[np.float64], limits: JointLimits, what: str) -> None:
    lower = limits.position_lower.tolist()
    upper = limits.position_upper.tolist()
    for i, x in enumerate(q.tolist()):
        if not lower[i] <= x <= upper[i]:
            raise MotionInputError(
                f"{what}: joint {i + 1} at {x:.4f} rad is outside [{lower[i]:.4f}, {upper[i]:.4f}] rad"
            )


def _segment(start: BoundaryState, target: BoundaryState, limits: JointLimits) -> RuckigSegment:
    return calculate(
        start,
        target,
        max_velocity=limits.velocity,
        max_acceleration=limits.acceleration,
        max_jerk=limits.jerk,
        position_lower=limits.position_lower,
        position_upper=limits.position_upper,
    )


def plan_joint_motion(
    q_start: ArrayLike,
    q_goal: ArrayLike,
    limits: JointLimits,
    *,
    qd_start: ArrayLike | None = None,
    qdd_start: ArrayLike | None = None,
) -> JointTrajectory:
    """Plan the time-optimal jerk-limited motion from ``q_start`` to rest at ``q_goal``.

    One 6-DoF ruckig calculation; the joints are time-synchronised (they start and finish
    together). With a zero start velocity each joint moves monotonically, so it stays between its
    start and goal; with a nonzero start velocity it may overshoot, which the exact position
    extrema check catches.

    Args:
        q_start: (6,) start joint positions, rad.
        q_goal: (6,) goal joint positions, rad.
        limits: joint range and v/a/j limits (speed override already applied).
        qd_start: (6,) start joint velocities, rad/s (default zero).
        qdd_start: (6,) start joint accelerations, rad/s² (default zero).

    Returns:
        A one-segment :class:`JointTrajectory`.

    Raises:
        MotionInputError: malformed input, a start or goal outside the joint range, a start
            velocity above the limit.
        PositionLimitError: the motion would leave the joint range (overshoot).
        TrajectoryGenerationError: ruckig failed.
    """
    q0 = as_joint_vector(q_start, "q_start")
    q1 = as_joint_vector(q_goal, "q_goal")
    _check_in_range(q0, limits, "q_start")
    _check_in_range(q1, limits, "q_goal")
    qd0 = None if qd_start is None else as_joint_vector(qd_start, "qd_start")
    if qd0 is not None and np.any(np.abs(qd0) > limits.velocity):
        raise MotionInputError(
            f"qd_start {qd0.tolist()} exceeds the velocity limits {limits.velocity.tolist()}"
        )
    qdd0 = None if qdd_start is None else as_joint_vector(qdd_start, "qdd_start")
    segment = _segment(BoundaryState(q0, qd0, qdd0), BoundaryState(q1), limits)
    return JointTrajectory([segment], limits)


def _as_waypoints(waypoints: ArrayLike) -> NDArray[np.float64]:
    try:
        arr = np.array(waypoints, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise MotionInputError(f"waypoints: not numeric ({exc})") from None
    if arr.ndim != 2 or arr.shape[1] != NUM_JOINTS or arr.shape[0] < 2:
        raise MotionInputError(f"waypoints: expected shape (M, 6) with M >= 2, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise MotionInputError("waypoints: contain NaN or infinity")
    return arr


def _rest_durations(waypoints: NDArray[np.float64], limits: JointLimits) -> NDArray[np.float64]:
    """Synchronised rest-to-rest duration of each segment between consecutive waypoints, s.

    Only the durations are used, so the position range is not checked here (a rest-to-rest
    segment between in-range waypoints stays between them).
    """
    return np.array(
        [
            calculate(
                BoundaryState(a),
                BoundaryState(b),
                max_velocity=limits.velocity,
                max_acceleration=limits.acceleration,
                max_jerk=limits.jerk,
            ).duration
            for a, b in zip(waypoints[:-1], waypoints[1:], strict=True)
        ]
    )


def via_velocities(
    waypoints: ArrayLike,
    limits: JointLimits,
    *,
    segment_durations: ArrayLike | None = None,
    fraction: float = VIA_VELOCITY_FRACTION,
) -> NDArray[np.float64]:
    """Direction-consistent velocities for passing through the waypoints, rad/s, shape (M, 6).

    For an intermediate waypoint ``w_i`` and joint ``j``: if the joint keeps its direction
    (``(w_i - w_{i-1})·(w_{i+1} - w_i) > 0``), its via velocity is the smaller of the two adjacent
    mean velocities ``|Δw| / T`` (``T`` the synchronised rest-to-rest segment durations), signed with
    the direction and capped at ``fraction · v_max``; if it reverses or pauses, it is 0. The first and
    last rows (start and goal) are 0.

    Args:
        waypoints: (M, 6) joint waypoints, rad, M >= 2.
        limits: joint limits (for the durations and the cap).
        segment_durations: (M - 1,) durations to use instead of the rest-to-rest ones, s.
        fraction: cap as a fraction of the velocity limit, in (0, 1].
    """
    w = _as_waypoints(waypoints)
    if not 0.0 < fraction <= 1.0:
        raise MotionInputError(f"via velocity fraction must be in (0, 1], got {fraction}")
    durations = (
        _rest_durations(w, limits) if segment_durations is None else np.asarray(segment_durations, float)
    )
    if durations.shape != (w.shape[0] - 1,) or not np.all(np.isfinite(durations)) or np.any(durations < 0):
        raise MotionInputError(f"segment durations: expected ({w.shape[0] - 1},) finite values >= 0")
    velocities = np.zeros_like(w)
    for i in range(1, w.shape[0] - 1):
        d_in = w[i] - w[i - 1]
        d_out = w[i + 1] - w[i]
        if durations[i - 1] <= 0.0 or durations[i] <= 0.0:
            continue
        same_direction = d_in * d_out > 0.0
        speed = np.minimum(np.abs(d_in) / durations[i - 1], np.abs(d_out) / durations[i])
        speed = np.minimum(speed, fraction * limits.velocity)
        velocities[i] = np.where(same_direction, np.sign(d_out) * speed, 0.0)
    return velocities


def plan_joint_path(
    waypoints: ArrayLike,
    limits: JointLimits,
    *,
    blend: Blend = "stop",
    velocities: ArrayLike | None = None,
) -> JointTrajectory:
    """Plan a chained jerk-limited motion through joint waypoints, ending at rest.

    Args:
        waypoints: (M, 6) joint positions, rad: the start, the intermediate targets, the goal.
        limits: joint range and v/a/j limits (speed override applied).
        blend: ``"stop"`` comes to rest at every waypoint; ``"pass_through"`` passes through them
            with the velocities of :func:`via_velocities` (or ``velocities``), acceleration 0.
        velocities: (M, 6) explicit via velocities, rad/s, for ``"pass_through"``; the first and last
            rows must be zero. A segment that would overshoot the joint range is replanned with zero
            velocity at both its ends.

    Returns:
        A :class:`JointTrajectory` with M - 1 segments (zero-length ones included).

    Raises:
        MotionInputError: malformed waypoints or velocities, a waypoint outside the joint range.
        PositionLimitError: a segment leaves the joint range even when stopping at its ends.
        TrajectoryGenerationError: ruckig failed.
    """
    w = _as_waypoints(waypoints)
    for i, q in enumerate(w):
        _check_in_range(q, limits, f"waypoint {i}")
    if blend == "stop":
        via = np.zeros_like(w)
    elif blend == "pass_through":
        if velocities is None:
            via = via_velocities(w, limits)
        else:
            via = np.array(velocities, dtype=np.float64)
            if via.shape != w.shape or not np.all(np.isfinite(via)):
                raise MotionInputError(
                    f"velocities: expected finite values of shape {w.shape}, got {via.shape}"
                )
            if np.any(via[0] != 0.0) or np.any(via[-1] != 0.0):
                raise MotionInputError("velocities: the start and goal rows must be zero (rest)")
            if np.any(np.abs(via) > limits.velocity):
                raise MotionInputError("velocities: a via velocity exceeds the joint velocity limit")
    else:
        raise MotionInputError(f"blend must be 'stop' or 'pass_through', got {blend!r}")

    # Each replan zeroes the via velocities at both ends of the offending segment, so this ends
    # after at most M tries with the all-stop chain, whose rest-to-rest segments cannot overshoot.
    for _ in range(w.shape[0] + 1):
        segments: list[RuckigSegment] = []
        start = BoundaryState(w[0])
        try:
            for i in range(1, w.shape[0]):
                segment = _segment(start, BoundaryState(w[i], via[i]), limits)
                segments.append(segment)
                start = segment.target
        except PositionLimitError:
            k = len(segments)  # the failing segment runs from waypoint k to k + 1
            if not np.any(via[k]) and not np.any(via[k + 1]):
                raise
            via[k] = 0.0
            via[k + 1] = 0.0
            continue
        return JointTrajectory(segments, limits)
    raise AssertionError("unreachable: the all-stop chain cannot overshoot")  # pragma: no cover
