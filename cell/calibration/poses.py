"""Automatic calibration poses around the board: varied tilts, rolls and distances, reachable and
clear of the table.

Each camera pose looks at the board centre from ``distance`` along a direction tilted ``tilt``
from the board normal toward azimuth ``azimuth`` (so the camera is tilted about the horizontal
axis ``⟂ azimuth``), and is rolled by ``±roll`` about its optical axis; the image "up" direction
otherwise keeps that of the reference pose, so the wrist does not wind up. Tilts and rolls lie in
``tilt_range_rad`` (15–30° by default), distances span ``distance_range_m`` and azimuths go once
around the board, which gives relative rotations about every axis. The flange pose follows
from the believed mount: ``T_base_co = T_base_ca · T_co_ca⁻¹``.

A pose is kept when closed-form IK reaches it inside the joint limits (the solution nearest the
previous pose's joints) and the joint motion from the previous pose keeps the flange, camera and
TCP at least ``clearance_m`` above the table (and the TCP inside the optional workspace box).
Otherwise the pose is retried with a smaller tilt and a distance nearer the middle of the range,
then skipped with the reason. One extra pose (between the others, mid-range) is kept apart for
verification.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..kinematics import Fr5Model, fk_flange_batch, ik_nearest
from ..motion import JointLimits, MotionError, plan_joint_motion
from ..pose import invert_transform, make_transform, rot_z
from .errors import CalibrationInvalid

__all__ = ["PlannedPose", "PosePlan", "look_at", "generate_poses"]

_CHECK_RATE_HZ = 50.0


@dataclass(frozen=True, slots=True)
class PlannedPose:
    """One automatic pose.

    Attributes:
        T_base_co: (4, 4) flange pose (m).
        T_base_ca: (4, 4) camera pose it gives with the believed mount (m).
        q_rad: (6,) IK joints, rad.
        distance_m: camera-to-board-centre distance, m.
        tilt_rad: tilt from the board normal, rad.
        azimuth_rad: direction of the tilt about the board normal, rad.
        roll_rad: roll about the optical axis, rad.
    """

    T_base_co: NDArray[np.float64]
    T_base_ca: NDArray[np.float64]
    q_rad: NDArray[np.float64]
    distance_m: float
    tilt_rad: float
    azimuth_rad: float
    roll_rad: float


@dataclass(frozen=True, slots=True)
class PosePlan:
    """The generated poses, in visiting order, and what was skipped.

    Attributes:
        poses: the sample poses.
        verification: a further pose for the verification view (``None`` if none was reachable).
        skipped: one line per candidate that could not be used.
    """

    poses: tuple[PlannedPose, ...]
    verification: PlannedPose | None
    skipped: tuple[str, ...] = ()


def look_at(
    eye_base: NDArray[np.float64], target_base: NDArray[np.float64], up_base: NDArray[np.float64]
) -> NDArray[np.float64]:
    """``T_base_ca`` at ``eye_base`` looking at ``target_base`` with image up (``-y_ca``) toward ``up_base``.

    Raises:
        CalibrationInvalid: eye and target coincide or ``up_base`` is along the viewing direction.
    """
    z = target_base - eye_base
    nz = float(np.linalg.norm(z))
    if nz < 1e-9:
        raise CalibrationInvalid("pose", "eye and target coincide")
    z = z / nz
    up = up_base - float(up_base @ z) * z
    n_up = float(np.linalg.norm(up))
    if n_up < 1e-6:
        raise CalibrationInvalid("pose", "image up is parallel to the viewing direction")
    y = -up / n_up
    return make_transform(np.stack([np.cross(y, z), y, z], axis=1), eye_base)


def _clear(
    model: Fr5Model,
    q: NDArray[np.float64],
    T_co_ca: NDArray[np.float64],
    table_z_m: float,
    clearance_m: float,
    workspace: tuple[NDArray[np.float64], NDArray[np.float64]] | None,
) -> str | None:
    """Why the joint samples ``q`` (N, 6) are not clear of the table (``None`` = clear)."""
    T = fk_flange_batch(model, q)
    p_co = T[:, :3, 3]
    p_ca = T[:, :3, :3] @ T_co_ca[:3, 3] + p_co
    p_g = T[:, :3, :3] @ model.T_co_g[:3, 3] + p_co
    low = min(float(p_co[:, 2].min()), float(p_ca[:, 2].min()), float(p_g[:, 2].min()))
    if low < table_z_m + clearance_m:
        return f"comes within {low - table_z_m:.3f} m of the table (clearance {clearance_m} m)"
    if workspace is not None:
        lo, hi = workspace
        if np.any(p_g < lo) or np.any(p_g > hi):
            return "the TCP leaves the workspace box"
    return None


def generate_poses(
    model: Fr5Model,
    T_co_ca: ArrayLike,
    board_center_base: ArrayLike,
    q_start: ArrayLike,
    limits: JointLimits,
    *,
    count: int = 14,
    distance_range_m: tuple[float, float] = (0.22, 0.38),
    tilt_range_rad: tuple[float, float] = (math.radians(15.0), math.radians(30.0)),
    table_z_m: float = 0.0,
    clearance_m: float = 0.05,
    up_base: ArrayLike | None = None,
    workspace: tuple[ArrayLike, ArrayLike] | None = None,
    seed: int = 0,
) -> PosePlan:
    """Plan ``count`` reachable, collision-free flange poses around a board lying on the table.

    Args:
        model: the FR5 model (joint limits, ``T_co_g``).
        T_co_ca: (4, 4) believed camera mount on the flange (m).
        board_center_base: (3,) board centre in ``base`` (m).
        q_start: (6,) joints the first motion starts from, rad.
        limits: joint limits of the motions (range and v/a/j).
        count: sample poses wanted.
        distance_range_m: camera-to-board distances to span, m.
        tilt_range_rad: tilts (and roll magnitudes) to span, rad.
        table_z_m: table height in ``base``, m.
        clearance_m: flange, camera and TCP stay this far above the table, m.
        up_base: (3,) image-up direction to keep (default: that of the pose at ``q_start``).
        workspace: optional ``(lo, hi)`` box (``base``, m) the TCP must stay in.
        seed: seeds the small jitter of distances and tilts.

    Returns:
        The :class:`PosePlan` (fewer than ``count`` poses when some were unreachable).
    """
    if count < 1:
        raise CalibrationInvalid("count", "count must be >= 1")
    X = np.asarray(T_co_ca, dtype=np.float64)
    X_inv = invert_transform(X)
    c = np.asarray(board_center_base, dtype=np.float64).reshape(3)
    q_prev = np.asarray(q_start, dtype=np.float64).reshape(6).copy()
    if up_base is None:
        T0 = fk_flange_batch(model, q_prev[None, :])[0] @ X
        up = -T0[:3, 1]
    else:
        up = np.asarray(up_base, dtype=np.float64).reshape(3)
    up = np.array([up[0], up[1], 0.0])
    if np.linalg.norm(up) < 1e-6:
        up = np.array([1.0, 0.0, 0.0])
    up /= np.linalg.norm(up)
    box = None if workspace is None else (np.asarray(workspace[0], float), np.asarray(workspace[1], float))
    rng = np.random.default_rng(seed)
    d_lo, d_hi = distance_range_m
    t_lo, t_hi = tilt_range_rad
    # Stratified distances and tilts, visited in a shuffled order; azimuths go once around.
    n = count + 1
    d_levels = d_lo + (d_hi - d_lo) * (np.arange(n) + rng.uniform(0.2, 0.8, n)) / n
    t_levels = t_lo + (t_hi - t_lo) * (np.arange(n) + rng.uniform(0.2, 0.8, n)) / n
    distances = rng.permutation(d_levels)
    tilts = rng.permutation(t_levels)
    rolls = rng.permutation(t_levels) * np.where(np.arange(n) % 2 == 0, 1.0, -1.0)
    azimuth0 = float(rng.uniform(0.0, 2.0 * math.pi))
    azimuths = azimuth0 + 2.0 * math.pi * np.arange(n) / n
    order = list(range(count)) + [count]  # the last one (between the others) is the verification
    poses: list[PlannedPose] = []
    verification: PlannedPose | None = None
    skipped: list[str] = []
    for k in order:
        found: PlannedPose | None = None
        why = ""
        for attempt in range(4):
            shrink = 1.0 - 0.25 * attempt
            tilt = max(t_lo, tilts[k] * shrink) if attempt < 3 else t_lo
            roll = rolls[k] * shrink
            dist = float(distances[k] + (0.5 * (d_lo + d_hi) - distances[k]) * (attempt / 3.0))
            az = float(azimuths[k])
            eye = c + dist * np.array(
                [math.sin(tilt) * math.cos(az), math.sin(tilt) * math.sin(az), math.cos(tilt)]
            )
            T_base_ca = look_at(eye, c, up)
            T_base_ca[:3, :3] = T_base_ca[:3, :3] @ rot_z(roll)
            T_base_co = T_base_ca @ X_inv
            ik = ik_nearest(model, T_base_co, q_prev)
            if not ik.ok or ik.q is None:
                why = f"unreachable ({ik.reason})"
                continue
            try:
                traj = plan_joint_motion(q_prev, ik.q, limits)
            except MotionError as exc:
                why = f"no joint motion ({exc})"
                continue
            problem = _clear(model, traj.sample(_CHECK_RATE_HZ).q, X, table_z_m, clearance_m, box)
            if problem is not None:
                why = problem
                continue
            found = PlannedPose(T_base_co, T_base_ca, ik.q.copy(), dist, float(tilt), az, float(roll))
            break
        if found is None:
            skipped.append(f"pose {k}: {why}")
            continue
        if k == count:
            verification = found
        else:
            poses.append(found)
            q_prev = found.q_rad
    return PosePlan(tuple(poses), verification, tuple(skipped))
