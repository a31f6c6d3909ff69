"""Placement into a taught holder (paper §III-B, eq. 3).

Teaching records the flange pose ``T_base_co*`` with the gripper inside the holder; the gripper
placement point is ``p_g* = T_base_co* · T_co_g · [0, 0, 0, 1]``.

The placement orientation turns the root direction known in the gripper frame at grasp time,
``n_g = R_base_g(grasp)ᵀ · n``, to world −z. Of the one-parameter family of such rotations (any
extra turn about vertical keeps the root down) the candidates are ordered by the size of that
extra turn away from the orientation closest to the taught one (the shortest rotation from the
taught gripper orientation that brings ``n_g`` down); the planner keeps the first that IK can
reach inside the joint limits. The connector position then follows from eq. 3:
``p_base_co = p_g* − R_base_co · t_co_g``.
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..pose import rot_z

__all__ = [
    "holder_gripper_point",
    "root_in_gripper",
    "align_to_down",
    "placement_rotations",
    "connector_pose",
    "place_elevation",
]


def holder_gripper_point(T_base_co_star: ArrayLike, T_co_g: ArrayLike) -> NDArray[np.float64]:
    """``p_g* = T_base_co* · T_co_g · [0, 0, 0, 1]`` (the taught gripper point, m in ``base``)."""
    p = (
        np.asarray(T_base_co_star, dtype=np.float64)
        @ np.asarray(T_co_g, dtype=np.float64)
        @ [0.0, 0.0, 0.0, 1.0]
    )
    return p[:3]


def root_in_gripper(R_base_g_grasp: ArrayLike, n_base: ArrayLike) -> NDArray[np.float64]:
    """``n_g = R_base_g(grasp)ᵀ · n``: the root direction in the gripper frame, fixed once held."""
    return np.asarray(R_base_g_grasp, dtype=np.float64).T @ np.asarray(n_base, dtype=np.float64)


def align_to_down(R_base_g_taught: ArrayLike, n_g: ArrayLike) -> NDArray[np.float64]:
    """The rotation closest to the taught one that points ``n_g`` at world −z.

    Applies to the taught orientation the shortest rotation taking ``R_taught · n_g`` onto −z.
    """
    R_t = np.asarray(R_base_g_taught, dtype=np.float64)
    v = R_t @ np.asarray(n_g, dtype=np.float64)
    v = v / np.linalg.norm(v)
    # axis = v × (0, 0, -1) and c = v · (0, 0, -1), in scalars.
    v0, v1, v2 = v.tolist()
    axis = (-v1, v0, 0.0)
    s = math.hypot(v0, v1)
    c = -v2
    if s < 1e-12:
        if c > 0.0:
            return R_t.copy()
        # v points straight up: turn by pi about any horizontal axis (x of base).
        R_align = np.diag([1.0, -1.0, -1.0])
    else:
        k = (axis[0] / s, axis[1] / s, 0.0)
        K = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
        angle = math.atan2(s, c)
        R_align = np.eye(3) + math.sin(angle) * K + (1.0 - math.cos(angle)) * (K @ K)
    return R_align @ R_t


def placement_rotations(
    R_base_g_taught: ArrayLike, n_g: ArrayLike, yaws_deg: Sequence[float]
) -> Iterator[tuple[float, NDArray[np.float64]]]:
    """``(yaw_deg, R_base_g)`` placement orientations, each with ``R_base_g · n_g = −z``.

    ``yaw_deg`` is the extra turn about vertical from :func:`align_to_down`'s orientation, in the
    order given (smallest first is closest to the taught orientation).
    """
    R0 = align_to_down(R_base_g_taught, n_g)
    for yaw in yaws_deg:
        yield float(yaw), rot_z(math.radians(yaw)) @ R0


def connector_pose(p_g_star: ArrayLike, R_base_g: ArrayLike, T_co_g: ArrayLike) -> NDArray[np.float64]:
    """The flange pose for a gripper orientation at the placement point (paper eq. 3).

    ``R_base_co = R_base_g · R_co_gᵀ`` and ``p_base_co = p_g* − R_base_co · t_co_g``. ``R_base_g``
    may be a stack (N, 3, 3) of orientations: then the result is (N, 4, 4).
    """
    T_cg = np.asarray(T_co_g, dtype=np.float64)
    R_base_co = np.asarray(R_base_g, dtype=np.float64) @ T_cg[:3, :3].T
    T = np.zeros((*R_base_co.shape[:-2], 4, 4))
    T[..., :3, :3] = R_base_co
    T[..., :3, 3] = np.asarray(p_g_star, dtype=np.float64) - R_base_co @ T_cg[:3, 3]
    T[..., 3, 3] = 1.0
    return T


def place_elevation(R_base_g: ArrayLike) -> float:
    """Elevation (rad) of the gripper approach axis z_g above horizontal (−pi/2 = pointing down)."""
    z = np.asarray(R_base_g, dtype=np.float64)[:, 2]
    return float(math.asin(max(-1.0, min(1.0, z[2]))))
