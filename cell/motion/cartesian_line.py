"""Straight-line Cartesian segments (the vertical descent, the placement) with joint-motion fallback.

A straight segment moves a tool frame ``tcp`` (the flange ``co`` by default, or e.g. the gripper TCP
``g`` through ``T_co_tcp = T_co_g``) from its pose at the start joints to a goal pose ``T_base_tcp``:

1. Time-parametrise the path length ``s ∈ [0, L]`` (m) and the rotation angle ``a ∈ [0, θ]`` (rad)
   with a 2-DoF ruckig trajectory under the linear and angular v/a/j limits (time-synchronised).
2. At each sample, ``p = p0 + (p1 − p0)·s/L`` and ``R = R0·exp3(w·a/θ)`` with ``w = log3(R0ᵀR1)``,
   ``θ = |w|``: the position stays on the line and the rotation turns about one fixed axis.
3. Analytic IK per sample, the solution nearest the previous sample's joints (branch continuity).
4. Checks, in this order, per sample: IK found (``unreachable``), joint range (``joint_limit``),
   singularity proximity (``singular``: wrist ``|sin q5|`` or elbow ``|sin q3|`` below a threshold,
   or the wrist centre near the j1 axis when the IK reports it),
   a joint step above ``branch_jump_rad`` between samples (``branch_jump``), FK deviation from the
   line above the tolerance (``deviation``). Then finite-difference joint velocity and acceleration
   against the joint limits; when they are exceeded the Cartesian limits are time-scaled down
   (v·k, a·k², j·k³) and the segment replanned, a bounded number of times (``velocity``,
   ``acceleration`` when that fails).

An infeasible segment is a value (:class:`LineCheck` with a reason), not an exception.
:func:`plan_linear_motion` falls back to a jerk-limited joint motion to the goal pose (IK nearest
the start joints), which arcs in Cartesian space, and reports that it fell back and why (paper
Fig. 6: joint 4 reaches its limit on the straight line).

Frames: every pose is ``T_base_*`` (4, 4), metres; joints rad, j1..j6.
"""

from __future__ import annotations

import inspect
import math
from dataclasses import dataclass, replace
from typing import Literal, Protocol

import numpy as np
import pinocchio as pin
from numpy.typing import ArrayLike, NDArray

from ..pose import PoseError, invert_transform, validate_transform
from .errors import MotionError, MotionInputError, PositionLimitError
from .joint_motion import plan_joint_motion
from .joint_trajectory import JointTrajectory, SampledTrajectory, sample_times
from .limits import NUM_JOINTS, CartesianLimits, JointLimits, as_joint_vector
from .ruckig_planner import BoundaryState, RuckigSegment, calculate

__all__ = [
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
]

LineFailure = Literal[
    "unreachable", "joint_limit", "singular", "branch_jump", "deviation", "velocity", "acceleration"
]
"""Why a straight segment is infeasible."""


class IkSolution(Protocol):
    """What the planner needs from an IK result: success flag, joints (6,) rad, and a reason."""

    @property
    def ok(self) -> bool: ...

    @property
    def q(self) -> NDArray[np.float64] | None: ...

    @property
    def reason(self) -> str | None: ...


class LineKinematics(Protocol):
    """Forward and nearest-branch inverse kinematics of the arm (flange frame ``co``)."""

    def fk(self, q: NDArray[np.float64]) -> NDArray[np.float64]:
        """``T_base_co`` (4, 4) for joints ``q`` (6,), rad."""
        ...

    def ik_nearest(self, T_base_co: NDArray[np.float64], q_ref: NDArray[np.float64]) -> IkSolution:
        """The in-range IK solution for ``T_base_co`` nearest ``q_ref`` (wrap-aware), or a failure."""
        ...


# Optional, found by attribute: ``fk_batch(q (N, 6)) -> (N, 4, 4)`` (vectorised FK for the
# per-sample checks), ``ik_nearest(..., branch=b)`` (try the previous sample's branch first) and
# ``branch_of(q) -> int | None`` (the branch the start joints are on, so the first knot, the start
# pose itself, solves one branch instead of all).


@dataclass(frozen=True)
class LineOptions:
    """Thresholds of the straight-segment checks.

    Attributes:
        rate_hz: sampling rate the segment is checked (and streamed) at, Hz.
        line_tolerance_m: largest FK distance of the tool point from the line, m.
        orientation_tolerance_rad: largest FK rotation error from the interpolated rotation, rad.
        branch_jump_rad: a joint step between two samples larger than this is a branch change, rad.
        singular_sin: ``|sin q5|`` (wrist) or ``|sin q3|`` (elbow) below this is too near a singularity.
        shoulder_singular_m: a wrist-centre distance from the j1 axis below this is too near the
            shoulder singularity, m (used when the IK result reports ``shoulder_offset_m``).
        max_replans: how many times the Cartesian limits may be scaled down for joint v/a limits.
        scale_margin: safety factor applied on each rescale (the new peak is this fraction of the limit).
        ik_stride: solve IK on every ``ik_stride``-th sample (and the last) and interpolate the joints
            in between with a cubic Hermite spline; every sample is then still checked by FK against
            the line; if that check fails the segment is re-tracked with knots four times closer,
            then with IK on every sample.
    """

    rate_hz: float = 125.0
    line_tolerance_m: float = 0.0005
    orientation_tolerance_rad: float = 1e-3
    branch_jump_rad: float = 0.2
    singular_sin: float = 0.05
    shoulder_singular_m: float = 0.01
    max_replans: int = 4
    scale_margin: float = 0.95
    ik_stride: int = 24

    def __post_init__(self) -> None:
        positive = {
            "rate_hz": self.rate_hz,
            "line_tolerance_m": self.line_tolerance_m,
            "orientation_tolerance_rad": self.orientation_tolerance_rad,
            "branch_jump_rad": self.branch_jump_rad,
        }
        for name, value in positive.items():
            if not math.isfinite(value) or value <= 0.0:
                raise MotionInputError(f"line options {name}: must be finite and > 0, got {value}")
        if not math.isfinite(self.shoulder_singular_m) or self.shoulder_singular_m < 0.0:
            raise MotionInputError(
                f"line options shoulder_singular_m: must be >= 0, got {self.shoulder_singular_m}"
            )
        if not 0.0 <= self.singular_sin < 1.0:
            raise MotionInputError(f"line options singular_sin: must be in [0, 1), got {self.singular_sin}")
        if self.ik_stride < 1:
            raise MotionInputError(f"line options ik_stride: must be >= 1, got {self.ik_stride}")
        if self.max_replans < 0:
            raise MotionInputError(f"line options max_replans: must be >= 0, got {self.max_replans}")
        if not 0.0 < self.scale_margin <= 1.0:
            raise MotionInputError(f"line options scale_margin: must be in (0, 1], got {self.scale_margin}")


@dataclass(frozen=True)
class LineCheck:
    """The verdict on a straight segment.

    Attributes:
        feasible: whether the segment can be executed as a straight line.
        reason: why not (``None`` when feasible).
        joint: the offending joint, 0-based (``3`` = j4), where the reason names one.
        time_s: when along the segment the problem occurs, s.
        detail: a one-line human-readable explanation.
        replans: how many times the Cartesian limits were scaled down.
    """

    feasible: bool
    reason: LineFailure | None = None
    joint: int | None = None
    time_s: float | None = None
    detail: str = ""
    replans: int = 0


@dataclass(frozen=True)
class _LineGeometry:
    """The line ``p0 → p1`` and rotation ``R0 → R1`` of the tool frame, plus the mount."""

    T_base_tcp_start: NDArray[np.float64]
    T_base_tcp_goal: NDArray[np.float64]
    T_tcp_co: NDArray[np.float64]
    T_tcp_co_inv: NDArray[np.float64]
    length_m: float
    axis_angle: NDArray[np.float64]  # w = log3(R0^T R1), rad
    angle_rad: float

    def tool_pose(self, s: float, a: float) -> NDArray[np.float64]:
        """``T_base_tcp`` at path length ``s`` (m) and rotation angle ``a`` (rad)."""
        T = np.eye(4)
        p0 = self.T_base_tcp_start[:3, 3]
        p1 = self.T_base_tcp_goal[:3, 3]
        T[:3, 3] = p0 if self.length_m == 0.0 else p0 + (p1 - p0) * (s / self.length_m)
        R0 = self.T_base_tcp_start[:3, :3]
        T[:3, :3] = R0 if self.angle_rad == 0.0 else R0 @ pin.exp3(self.axis_angle * (a / self.angle_rad))
        return T


@dataclass(frozen=True)
class CartesianLineTrajectory:
    """A feasible straight segment, sampled at ``samples.rate_hz``.

    Attributes:
        samples: joints from IK per sample; ``qd``/``qdd`` by central finite differences (zero at
            the ends, where the path is at rest).
        p_base: (N, 3) commanded tool positions on the line, m.
        path_s: (N,) path length along the line, m.
        path_angle: (N,) rotation angle about the fixed axis, rad.
        length_m: line length L, m.
        angle_rad: total rotation θ, rad.
        limits: the Cartesian limits finally used (after any scaling).
        max_line_deviation_m: largest FK distance of the tool point from the line, m.
        max_orientation_error_rad: largest FK rotation error from the interpolated rotation, rad.
        profile: the 2-DoF ruckig profile of ``(s, a)``.
    """

    samples: SampledTrajectory
    p_base: NDArray[np.float64]
    path_s: NDArray[np.float64]
    path_angle: NDArray[np.float64]
    length_m: float
    angle_rad: float
    limits: CartesianLimits
    max_line_deviation_m: float
    max_orientation_error_rad: float
    profile: RuckigSegment

    @property
    def duration(self) -> float:
        """Length of the segment, s."""
        return self.profile.duration

    def sample(self, rate_hz: float | None = None) -> SampledTrajectory:
        """The joint samples (only at the planned rate: the IK checks were done on that grid)."""
        if rate_hz is not None and not math.isclose(rate_hz, self.samples.rate_hz):
            raise MotionInputError(
                f"a straight segment is sampled at its planning rate {self.samples.rate_hz} Hz; "
                f"replan with LineOptions(rate_hz={rate_hz})"
            )
        return self.samples


@dataclass(frozen=True)
class LinePlan:
    """The result of :func:`plan_straight_line`: a verdict and, when feasible, the trajectory."""

    check: LineCheck
    trajectory: CartesianLineTrajectory | None


@dataclass(frozen=True)
class _Tracked:
    t: NDArray[np.float64]
    q: NDArray[np.float64]
    s: NDArray[np.float64]
    a: NDArray[np.float64]
    p_base: NDArray[np.float64]
    deviation_m: float
    orientation_error_rad: float


def _fail(
    reason: LineFailure, detail: str, *, joint: int | None = None, time_s: float | None = None
) -> LineCheck:
    return LineCheck(feasible=False, reason=reason, joint=joint, time_s=time_s, detail=detail)


def _ik_failure_reason(reason: str | None) -> LineFailure:
    text = (reason or "").lower()
    if "limit" in text or "range" in text:
        return "joint_limit"
    if "singular" in text:
        return "singular"
    return "unreachable"


def _heading_past_limit(q: NDArray[np.float64], k: int, limits: JointLimits) -> tuple[int, float] | None:
    """The joint (and its predicted position, rad) that the samples before ``k`` drive out of range.

    Linear extrapolation of the last two accepted samples, ``2 q[k-1] - q[k-2]``: when the IK loses
    the branch it was on, this tells a joint limit (the branch continues outside the range) from a
    genuine branch change or an unreachable pose.
    """
    if k < 2:
        return None
    q_pred = 2.0 * q[k - 1] - q[k - 2]
    excess = np.maximum(limits.position_lower - q_pred, q_pred - limits.position_upper)
    j = int(np.argmax(excess))
    return (j, float(q_pred[j])) if excess[j] > 0.0 else None


def _limit_failure(limit: tuple[int, float], time_s: float, why: str) -> LineCheck:
    """A ``joint_limit`` verdict for joint ``limit[0]`` heading to ``limit[1]`` rad."""
    j, value = limit
    return _fail(
        "joint_limit",
        f"joint {j + 1} would reach {value:.4f} rad at t={time_s:.3f} s, outside its range ({why})",
        joint=j,
        time_s=time_s,
    )


def _profile(geometry: _LineGeometry, limits: CartesianLimits) -> RuckigSegment:
    return calculate(
        BoundaryState(np.zeros(2)),
        BoundaryState(np.array([geometry.length_m, geometry.angle_rad])),
        max_velocity=[limits.linear_velocity, limits.angular_velocity],
        max_acceleration=[limits.linear_acceleration, limits.angular_acceleration],
        max_jerk=[limits.linear_jerk, limits.angular_jerk],
    )


def _tool_poses(
    geometry: _LineGeometry, s: NDArray[np.float64], a: NDArray[np.float64]
) -> NDArray[np.float64]:
    """``T_base_tcp`` (N, 4, 4) along the line at path lengths ``s`` (m) and angles ``a`` (rad)."""
    n = s.shape[0]
    T = np.broadcast_to(np.eye(4), (n, 4, 4)).copy()
    p0 = geometry.T_base_tcp_start[:3, 3]
    p1 = geometry.T_base_tcp_goal[:3, 3]
    T[:, :3, 3] = p0 if geometry.length_m == 0.0 else p0 + np.outer(s / geometry.length_m, p1 - p0)
    R0 = geometry.T_base_tcp_start[:3, :3]
    if geometry.angle_rad == 0.0:
        T[:, :3, :3] = R0
        return T
    k = geometry.axis_angle / geometry.angle_rad
    K = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    th = a
    R_rel = np.eye(3) + np.sin(th)[:, None, None] * K + (1.0 - np.cos(th))[:, None, None] * (K @ K)
    T[:, :3, :3] = R0 @ R_rel
    return T


def _hermite(
    x_knots: NDArray[np.float64], q_knots: NDArray[np.float64], x: NDArray[np.float64]
) -> NDArray[np.float64]:
    """Cubic Hermite interpolation of joint knots ``q(x)`` at the path parameters ``x``.

    ``x`` is the path parameter (fraction of the line), not time: the samples' exact ruckig path
    positions are kept, and only the joint configuration between two IK knots is interpolated.
    Tangents are central differences of the knots (one-sided at the ends).
    """
    m = np.empty_like(q_knots)
    m[1:-1] = (q_knots[2:] - q_knots[:-2]) / (x_knots[2:] - x_knots[:-2])[:, None]
    m[0] = (q_knots[1] - q_knots[0]) / (x_knots[1] - x_knots[0])
    m[-1] = (q_knots[-1] - q_knots[-2]) / (x_knots[-1] - x_knots[-2])
    seg = np.clip(np.searchsorted(x_knots, x, side="right") - 1, 0, x_knots.size - 2)
    h = (x_knots[seg + 1] - x_knots[seg])[:, None]
    u = (x[:, None] - x_knots[seg][:, None]) / h
    u2, u3 = u * u, u * u * u
    return (
        (2 * u3 - 3 * u2 + 1) * q_knots[seg]
        + (u3 - 2 * u2 + u) * h * m[seg]
        + (-2 * u3 + 3 * u2) * q_knots[seg + 1]
        + (u3 - u2) * h * m[seg + 1]
    )


def _track(
    profile: RuckigSegment,
    geometry: _LineGeometry,
    q_start: NDArray[np.float64],
    kinematics: LineKinematics,
    joint_limits: JointLimits,
    options: LineOptions,
    *,
    stride: int | None = None,
) -> _Tracked | LineCheck:
    """IK along the sampled profile with branch continuity and the per-sample checks.

    IK runs on every ``stride``-th sample (the knots, the last sample included) with the
    per-knot checks; the joints in between are interpolated (:func:`_hermite`). Every sample is
    then checked for the joint range, singularity proximity and, by FK, its distance from the line.
    With ``stride > 1`` a failed FK check re-tracks the segment with a quarter of the stride (IK on
    every sample once the stride is below 8); a failed knot (no IK, a jump) re-tracks it with IK on
    every sample, to report exactly which joint fails and when.
    """
    step = options.ik_stride if stride is None else stride
    if geometry.length_m > 0.0 and geometry.angle_rad > 0.0:
        step = 1  # translation and rotation follow different profiles: no single path parameter
    t = sample_times(profile.duration, options.rate_hz)
    sa = profile.positions(t)
    n = t.size
    poses = _tool_poses(geometry, sa[:, 0], sa[:, 1])
    knots = np.arange(0, n, step, dtype=np.int64)
    if knots[-1] != n - 1:
        knots = np.append(knots, n - 1)
    q_knots = np.empty((knots.size, NUM_JOINTS))
    q_prev = q_start
    k_prev = 0
    branch_prev: int | None = None
    tracks_branch = _tracks_branch(kinematics)
    if tracks_branch:
        branch_of = getattr(kinematics, "branch_of", None)
        # Knot 0 is the start pose itself: its nearest solution is q_start, on q_start's branch.
        branch_prev = branch_of(q_start) if callable(branch_of) else None
    T_tcp_co = geometry.T_tcp_co
    for i, k in enumerate(knots.tolist()):
        tk = float(t[k])
        T_k = poses[k] @ T_tcp_co
        ik = (
            kinematics.ik_nearest(T_k, q_prev, branch=branch_prev)
            if tracks_branch
            else kinematics.ik_nearest(T_k, q_prev)
        )
        # Scalar per-knot checks (the same values as the array forms, without array overhead).
        jump: list[float] = []
        max_jump = 0.0
        if ik.ok and ik.q is not None:
            qk = np.asarray(ik.q, dtype=np.float64)
            jump = [abs(a - b) for a, b in zip(qk.tolist(), q_prev.tolist(), strict=True)]
            max_jump = max(jump)
        if step > 1 and (not ik.ok or ik.q is None or max_jump > options.branch_jump_rad * step):
            # Diagnose the failure precisely (which joint, when) with IK on every sample.
            return _track(profile, geometry, q_start, kinematics, joint_limits, options, stride=1)
        if not ik.ok or ik.q is None:
            limit = _heading_past_limit(q_knots, i, joint_limits)
            if limit is not None:
                return _limit_failure(limit, tk, "the continuing IK branch leaves the range")
            return _fail(
                _ik_failure_reason(ik.reason), f"no IK solution at t={tk:.3f} s ({ik.reason})", time_s=tk
            )
        for j in (4, 2):  # _singular of this one sample
            value = abs(math.sin(float(qk[j])))
            if value < options.singular_sin:
                return _singular_failure(j, value, options, tk)
        shoulder = getattr(ik, "shoulder_offset_m", None)
        if shoulder is not None and shoulder < options.shoulder_singular_m:
            return _fail(
                "singular",
                f"shoulder singularity: wrist centre {shoulder * 1e3:.1f} mm from the j1 axis",
                joint=0,
                time_s=tk,
            )
        j = jump.index(max_jump)  # the first largest, as argmax
        if max_jump > options.branch_jump_rad * max(1, k - k_prev):
            # A wrist that spins next to a singularity is the singularity, not a branch choice.
            near = _singular(
                np.vstack([q_prev, qk]), replace(options, singular_sin=2.0 * options.singular_sin)
            )
            if near is not None:
                return _singular_failure(near[0], near[2], options, tk)
            if shoulder is not None and shoulder < _SHOULDER_SPIN_FACTOR * options.shoulder_singular_m:
                return _fail(
                    "singular",
                    f"shoulder singularity: joints spin as the wrist centre passes "
                    f"{shoulder * 1e3:.1f} mm from the j1 axis",
                    joint=0,
                    time_s=tk,
                )
            limit = _heading_past_limit(q_knots, i, joint_limits)
            if limit is not None:  # the branch we were on ends at a joint limit (paper Fig. 6)
                return _limit_failure(
                    limit, tk, f"IK had to change branch (joint {j + 1} jumps {jump[j]:.3f} rad)"
                )
            return _fail(
                "branch_jump",
                f"joint {j + 1} jumps {jump[j]:.3f} rad between samples (IK branch change)",
                joint=j,
                time_s=tk,
            )
        q_knots[i] = qk
        q_prev = qk
        k_prev = k
        branch_prev = getattr(ik, "branch", None)
    if knots.size == n:
        q = q_knots
    else:
        if geometry.length_m > 0.0:
            x = sa[:, 0] / geometry.length_m
        else:
            x = sa[:, 1] / geometry.angle_rad if geometry.angle_rad > 0.0 else np.linspace(0.0, 1.0, n)
        x_knots = x[knots]
        if np.any(np.diff(x_knots) <= 0.0):  # a rest inside the profile: no unique parameter
            return _track(profile, geometry, q_start, kinematics, joint_limits, options, stride=1)
        q = _hermite(x_knots, q_knots, x)
        q[knots] = q_knots

    below = q < joint_limits.position_lower
    above = q > joint_limits.position_upper
    if np.any(below | above):
        k, j = np.argwhere(below | above)[0]
        return _fail(
            "joint_limit",
            f"joint {j + 1} at {q[k, j]:.4f} rad is outside its range",
            joint=int(j),
            time_s=float(t[k]),
        )
    singular = _singular(q, options)
    if singular is not None:
        j, k, value = singular
        return _singular_failure(j, value, options, float(t[k]))

    deviation, orientation_error = _line_errors(kinematics, q, geometry, poses)
    if deviation > options.line_tolerance_m or orientation_error > options.orientation_tolerance_rad:
        if step > 1:
            # The spline between knots strays from the line: knots closer together (a quarter
            # of the stride) usually suffice; IK on every sample is the last resort.
            finer = step // _REFINE_FACTOR if step >= 2 * _REFINE_FACTOR else 1
            return _track(profile, geometry, q_start, kinematics, joint_limits, options, stride=finer)
        return _fail(
            "deviation",
            f"FK leaves the line by {deviation * 1e3:.3f} mm / {orientation_error:.2e} rad",
        )
    return _Tracked(
        t=t,
        q=q,
        s=sa[:, 0],
        a=sa[:, 1],
        p_base=poses[:, :3, 3].copy(),
        deviation_m=deviation,
        orientation_error_rad=orientation_error,
    )


_REFINE_FACTOR = 4
"""A stride whose interpolated samples fail the FK check is retried this many times finer."""

_BRANCH_AWARE: dict[object, bool] = {}


def _tracks_branch(kinematics: LineKinematics) -> bool:
    """Whether ``kinematics.ik_nearest`` takes a ``branch`` hint (cached per method)."""
    method = kinematics.ik_nearest
    key = getattr(method, "__func__", None)
    cached = _BRANCH_AWARE.get(key) if key is not None else None
    if cached is None:
        cached = "branch" in inspect.signature(method).parameters
        if key is not None:
            _BRANCH_AWARE[key] = cached
    return cached


def _line_errors(
    kinematics: LineKinematics, q: NDArray[np.float64], geometry: _LineGeometry, poses: NDArray[np.float64]
) -> tuple[float, float]:
    """Largest distance (m) of the FK tool point from the line and largest angle (rad) between the
    FK tool rotation and the commanded one ``poses[:, :3, :3]``, over the joint samples ``q``.

    The tool pose is ``T_co · T_co_tcp``; its rotation error angle comes from
    ``tr(R_tcpᵀ R_cmd) = Σ R_co ⊙ (R_cmd R_co_tcpᵀ)`` without forming the tool rotations.
    """
    T_co = _fk_many(kinematics, q)
    R_co = T_co[:, :3, :3]
    T_co_tcp = geometry.T_tcp_co_inv
    p_tcp = R_co @ T_co_tcp[:3, 3] + T_co[:, :3, 3]
    p0 = geometry.T_base_tcp_start[:3, 3]
    direction = geometry.T_base_tcp_goal[:3, 3] - p0
    direction = direction / geometry.length_m if geometry.length_m > 0.0 else direction
    offset = p_tcp - p0
    off_line = offset - np.outer(offset @ direction, direction)
    deviation = math.sqrt(float(np.max(np.einsum("ij,ij->i", off_line, off_line))))
    R_ct = T_co_tcp[:3, :3]
    if geometry.angle_rad == 0.0:  # one commanded rotation for every sample
        trace = np.einsum("nij,ij->n", R_co, poses[0, :3, :3] @ R_ct.T)
    else:
        trace = np.einsum("nij,nij->n", R_co, poses[:, :3, :3] @ R_ct.T)
    # arccos falls as its argument grows: the largest angle is that of the smallest trace.
    cos = min(max((float(trace.min()) - 1.0) / 2.0, -1.0), 1.0)
    return deviation, math.acos(cos)


def _singular(q: NDArray[np.float64], options: LineOptions) -> tuple[int, int, float] | None:
    """``(joint, sample, |sin q|)`` of the first wrist (q5) or elbow (q3) sample too near singular."""
    for j in (4, 2):
        s_abs = np.abs(np.sin(q[:, j]))
        k = int(np.argmin(s_abs))
        if s_abs[k] < options.singular_sin:
            return j, k, float(s_abs[k])
    return None


def _singular_failure(j: int, value: float, options: LineOptions, time_s: float) -> LineCheck:
    what = "wrist" if j == 4 else "elbow"
    return _fail(
        "singular",
        f"{what} singularity: |sin q{j + 1}| = {value:.4f} < {options.singular_sin}",
        joint=j,
        time_s=time_s,
    )


def _fk_many(kinematics: LineKinematics, q: NDArray[np.float64]) -> NDArray[np.float64]:
    """FK of every row of ``q``: the kinematics' batch FK when it has one."""
    batch = getattr(kinematics, "fk_batch", None)
    if callable(batch):
        return np.asarray(batch(q), dtype=np.float64)
    return np.stack([kinematics.fk(row) for row in q])


def _derivatives(q: NDArray[np.float64], rate_hz: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Central finite-difference velocity and acceleration; zero at the rest ends."""
    if q.shape[0] < 3:
        return np.zeros_like(q), np.zeros_like(q)
    dt = 1.0 / rate_hz
    qd = np.zeros_like(q)
    qd[1:-1] = (q[2:] - q[:-2]) / (2.0 * dt)  # np.gradient's interior formula
    qdd = np.zeros_like(q)
    qdd[1:-1] = (q[2:] - 2.0 * q[1:-1] + q[:-2]) / dt**2
    return qd, qdd


_NEGLIGIBLE_ANGLE_RAD = 1e-9
_SHOULDER_SPIN_FACTOR = 10.0
"""A branch jump with the wrist centre within this many ``shoulder_singular_m`` of the j1 axis is
reported as the shoulder singularity."""


def _geometry(
    T_base_tcp_start: NDArray[np.float64], T_base_tcp_goal: NDArray[np.float64], T_co_tcp: NDArray[np.float64]
) -> _LineGeometry:
    R0 = T_base_tcp_start[:3, :3]
    R1 = T_base_tcp_goal[:3, :3]
    w = np.asarray(pin.log3(R0.T @ R1), dtype=np.float64)
    if float(np.linalg.norm(w)) < _NEGLIGIBLE_ANGLE_RAD:
        # Round-off rotations (1e-16 rad) would make ruckig synchronise a vanishing DoF, which
        # its step-1 solver can reject; treat them as no rotation.
        w = np.zeros(3)
    return _LineGeometry(
        T_base_tcp_start=T_base_tcp_start,
        T_base_tcp_goal=T_base_tcp_goal,
        T_tcp_co=invert_transform(T_co_tcp),
        T_tcp_co_inv=np.asarray(T_co_tcp, dtype=np.float64),
        length_m=float(np.linalg.norm(T_base_tcp_goal[:3, 3] - T_base_tcp_start[:3, 3])),
        axis_angle=w,
        angle_rad=float(np.linalg.norm(w)),
    )


def _validated_pose(T: ArrayLike, what: str) -> NDArray[np.float64]:
    try:
        return validate_transform(T, what=what)
    except PoseError as exc:
        raise MotionInputError(str(exc)) from None


def plan_straight_line(
    q_start: ArrayLike,
    T_base_tcp_goal: ArrayLike,
    kinematics: LineKinematics,
    joint_limits: JointLimits,
    cartesian_limits: CartesianLimits,
    *,
    T_co_tcp: ArrayLike | None = None,
    options: LineOptions | None = None,
) -> LinePlan:
    """Plan and check a straight Cartesian segment of the tool frame from the start joints.

    Args:
        q_start: (6,) start joints, rad (at rest).
        T_base_tcp_goal: (4, 4) goal pose of the tool frame in ``base``, m.
        kinematics: FK/IK of the arm (flange ``co``).
        joint_limits: joint range and v/a limits the IK samples must respect.
        cartesian_limits: linear/angular v/a/j limits of the path (speed override applied).
        T_co_tcp: (4, 4) the tool frame in the flange frame (default identity: the flange itself).
        options: check thresholds and sampling rate.

    Returns:
        A :class:`LinePlan`: ``check.feasible`` and the sampled trajectory, or the reason.

    Raises:
        MotionInputError: malformed input (shapes, NaN, a non-rigid pose, a start outside the range).
    """
    opts = options or LineOptions()
    q0 = as_joint_vector(q_start, "q_start")
    if not joint_limits.contains(q0):
        raise MotionInputError(f"q_start {q0.tolist()} is outside the joint range")
    T_goal = _validated_pose(T_base_tcp_goal, "T_base_tcp_goal")
    T_co_t = np.eye(4) if T_co_tcp is None else _validated_pose(T_co_tcp, "T_co_tcp")
    T_start = _validated_pose(kinematics.fk(q0), "FK(q_start)") @ T_co_t
    geometry = _geometry(T_start, T_goal, T_co_t)

    limits = cartesian_limits
    for replans in range(opts.max_replans + 1):
        profile = _profile(geometry, limits)
        tracked = _track(profile, geometry, q0, kinematics, joint_limits, opts)
        if isinstance(tracked, LineCheck):
            return LinePlan(check=_with_replans(tracked, replans), trajectory=None)
        dt = 1.0 / opts.rate_hz
        steps = np.abs(np.diff(tracked.q, axis=0)) / dt  # the speed the controller will see per period
        v_peak = steps.max(axis=0) if steps.size else np.zeros(NUM_JOINTS)
        qd, qdd = _derivatives(tracked.q, opts.rate_hz)
        a_peak = np.abs(qdd).max(axis=0)
        v_ratio = v_peak / joint_limits.velocity
        a_ratio = a_peak / joint_limits.acceleration
        if np.all(v_ratio <= 1.0) and np.all(a_ratio <= 1.0):
            samples = SampledTrajectory(t=tracked.t, q=tracked.q, qd=qd, qdd=qdd, rate_hz=opts.rate_hz)
            trajectory = CartesianLineTrajectory(
                samples=samples,
                p_base=tracked.p_base,
                path_s=tracked.s,
                path_angle=tracked.a,
                length_m=geometry.length_m,
                angle_rad=geometry.angle_rad,
                limits=limits,
                max_line_deviation_m=tracked.deviation_m,
                max_orientation_error_rad=tracked.orientation_error_rad,
                profile=profile,
            )
            return LinePlan(check=LineCheck(feasible=True, replans=replans), trajectory=trajectory)
        if replans == opts.max_replans:
            break
        # Time scaling by k multiplies joint speeds by k and accelerations by k² along the same path.
        k = opts.scale_margin * min(1.0 / float(v_ratio.max()), 1.0 / math.sqrt(float(a_ratio.max())), 1.0)
        limits = limits.time_scaled(k)

    j_v = int(np.argmax(v_ratio))
    j_a = int(np.argmax(a_ratio))
    if v_ratio[j_v] > 1.0:
        check = _fail(
            "velocity",
            f"joint {j_v + 1} needs {v_peak[j_v]:.3f} rad/s > {joint_limits.velocity[j_v]:.3f} rad/s "
            f"after {opts.max_replans} slow-downs",
            joint=j_v,
        )
    else:
        check = _fail(
            "acceleration",
            f"joint {j_a + 1} needs {a_peak[j_a]:.3f} rad/s² > {joint_limits.acceleration[j_a]:.3f} rad/s² "
            f"after {opts.max_replans} slow-downs",
            joint=j_a,
        )
    return LinePlan(check=_with_replans(check, opts.max_replans), trajectory=None)


def _with_replans(check: LineCheck, replans: int) -> LineCheck:
    return LineCheck(
        feasible=check.feasible,
        reason=check.reason,
        joint=check.joint,
        time_s=check.time_s,
        detail=check.detail,
        replans=replans,
    )


@dataclass(frozen=True)
class LinearMotion:
    """A requested straight move: the straight segment if feasible, else the joint-motion fallback.

    Attributes:
        kind: ``"line"`` (straight), ``"joint"`` (fell back to joint motion, which may arc) or
            ``"none"`` (the goal pose itself has no IK solution in range: no motion).
        line_check: the verdict on the straight segment (why it was not used, when it was not).
        line: the straight trajectory when ``kind == "line"``.
        joint: the fallback joint trajectory when ``kind == "joint"``.
        q_goal: (6,) the final joints, rad, or ``None`` for ``"none"``.
        detail: a one-line summary for logs and the operator.
    """

    kind: Literal["line", "joint", "none"]
    line_check: LineCheck
    line: CartesianLineTrajectory | None
    joint: JointTrajectory | None
    q_goal: NDArray[np.float64] | None
    detail: str

    @property
    def fell_back(self) -> bool:
        """Whether the straight segment was infeasible and a joint motion is used instead."""
        return self.kind == "joint"

    @property
    def duration(self) -> float:
        """Length of the motion, s (0 for ``"none"``)."""
        if self.line is not None:
            return self.line.duration
        return self.joint.duration if self.joint is not None else 0.0

    def sample(self, rate_hz: float) -> SampledTrajectory:
        """Joint samples at ``rate_hz`` (a straight segment only at its planning rate)."""
        if self.line is not None:
            return self.line.sample(rate_hz)
        if self.joint is not None:
            return self.joint.sample(rate_hz)
        raise MotionError(f"no motion to sample: {self.detail}")


def plan_linear_motion(
    q_start: ArrayLike,
    T_base_tcp_goal: ArrayLike,
    kinematics: LineKinematics,
    joint_limits: JointLimits,
    cartesian_limits: CartesianLimits,
    *,
    T_co_tcp: ArrayLike | None = None,
    options: LineOptions | None = None,
) -> LinearMotion:
    """A straight move to ``T_base_tcp_goal`` if feasible, else a joint motion to it.

    The fallback goal is the in-range IK solution of the goal flange pose nearest ``q_start``; the
    joint motion is time-optimal and jerk-limited but its tool path arcs (paper Fig. 6).
    Arguments as :func:`plan_straight_line`.

    Raises:
        MotionInputError: malformed input.
    """
    plan = plan_straight_line(
        q_start,
        T_base_tcp_goal,
        kinematics,
        joint_limits,
        cartesian_limits,
        T_co_tcp=T_co_tcp,
        options=options,
    )
    if plan.trajectory is not None:
        q_goal = plan.trajectory.samples.q[-1].copy()
        return LinearMotion("line", plan.check, plan.trajectory, None, q_goal, "straight line")
    q0 = as_joint_vector(q_start, "q_start")
    T_co_t = np.eye(4) if T_co_tcp is None else _validated_pose(T_co_tcp, "T_co_tcp")
    T_base_co_goal = _validated_pose(T_base_tcp_goal, "T_base_tcp_goal") @ invert_transform(T_co_t)
    ik = kinematics.ik_nearest(T_base_co_goal, q0)
    why = f"straight line infeasible ({plan.check.reason}: {plan.check.detail})"
    if not ik.ok or ik.q is None:
        return LinearMotion(
            "none", plan.check, None, None, None, f"{why}; goal has no IK solution ({ik.reason})"
        )
    q_goal = as_joint_vector(ik.q, "IK goal")
    try:
        joint = plan_joint_motion(q0, q_goal, joint_limits)
    except (MotionInputError, PositionLimitError) as exc:
        return LinearMotion("none", plan.check, None, None, None, f"{why}; joint fallback failed ({exc})")
    return LinearMotion("joint", plan.check, None, joint, q_goal, f"{why}; fell back to joint motion")
