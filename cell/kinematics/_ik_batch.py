"""Nearest-branch IK for many flange poses at once (numpy over poses and branches).

The planner ranks the placement yaws by the joints each needs: ten poses solved from one
reference, where a scalar solve per pose costs more than all of them together as arrays.
:func:`ik_nearest_batch` runs the closed-form solution of :mod:`._ik` on every pose and all
eight branches in one pass, with the same FK check, the same limit wrapping and the same choice
(the preferred branch when it has an in-limit solution, else the nearest). Where the scalar
solver would make a judgement call (a cosine clamped onto ±1, the shoulder or wrist singularity,
where branches merge or q6 follows the reference, or a multi-turn joint range) the pose is left
undecided and the caller asks :func:`~._ik.ik_nearest` for it. A decided row is what
``ik_nearest(model, T, q_ref, branch=branch)`` returns, to a few ulp (numpy's and ``math``'s
transcendental functions may round differently).

Frames and units as in :mod:`._ik`: ``T_base_co`` flange poses in ``base`` (m), joints rad.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..pose import PoseError
from ._ik import _CLAMP_TOL, _DEGENERATE_SIN, _LIMIT_TOL, _POS_TOL2, _ROT_TOL2
from ._model import Fr5Model, JointVectorError

__all__ = ["NearestBatch", "ik_nearest_batch"]

_TWO_PI = 2.0 * math.pi
_SIGNS = (
    np.array([1.0, 1.0, 1.0, 1.0, -1.0, -1.0, -1.0, -1.0]),  # shoulder: psi + phi, psi - phi
    np.array([1.0, 1.0, -1.0, -1.0, 1.0, 1.0, -1.0, -1.0]),  # wrist: s5 > 0, s5 < 0
    np.array([1.0, -1.0, 1.0, -1.0, 1.0, -1.0, 1.0, -1.0]),  # elbow: s3 > 0, s3 < 0
)
_RIGID_TOL = 1e-6
"""Largest entry of ``RᵀR − I`` and of the last row's error accepted as a rigid transform."""


@dataclass(frozen=True)
class NearestBatch:
    """The nearest in-limit solutions of N poses.

    Attributes:
        q: (N, 6) joints, rad, where ``ok`` (undefined elsewhere).
        ok: (N,) whether the pose has an in-limit solution (meaningful where ``decided``).
        branch: (N,) the analytic branch of each solution (-1 where none).
        decided: (N,) whether the row is settled here; elsewhere ask ``ik_nearest``.
    """

    q: NDArray[np.float64]
    ok: NDArray[np.bool_]
    branch: NDArray[np.int64]
    decided: NDArray[np.bool_]


def _validated_poses(T_base_co: ArrayLike) -> NDArray[np.float64]:
    T = np.asarray(T_base_co, dtype=np.float64)
    if T.ndim != 3 or T.shape[1:] != (4, 4):
        raise PoseError(f"T_base_co: expected shape (N, 4, 4), got {T.shape}")
    if not np.isfinite(T).all():
        raise PoseError("T_base_co: contains NaN or infinity")
    if T.shape[0]:
        R = T[:, :3, :3]
        gram = np.einsum("nji,njk->nik", R, R) - np.eye(3)
        last = T[:, 3] - (0.0, 0.0, 0.0, 1.0)
        x, y, z = R[:, :, 0], R[:, :, 1], R[:, :, 2]  # det R = x · (y × z): +1 for a rotation
        det = (
            x[:, 0] * (y[:, 1] * z[:, 2] - y[:, 2] * z[:, 1])
            - x[:, 1] * (y[:, 0] * z[:, 2] - y[:, 2] * z[:, 0])
            + x[:, 2] * (y[:, 0] * z[:, 1] - y[:, 1] * z[:, 0])
        )
        if max(float(np.abs(gram).max()), float(np.abs(last).max())) > _RIGID_TOL or float(det.min()) < 0.0:
            raise PoseError("T_base_co: every pose must be a rigid transform (orthonormal, det +1)")
    return T


def ik_nearest_batch(
    model: Fr5Model, T_base_co: ArrayLike, q_ref: ArrayLike, *, branch: int | None = None
) -> NearestBatch:
    """The in-limit IK solution nearest ``q_ref`` of each flange pose (see the module docstring).

    Args:
        model: the FR5 model.
        T_base_co: (N, 4, 4) flange poses in ``base`` (m).
        q_ref: (6,) reference joints, rad.
        branch: a branch to prefer (0..7): taken where it has an in-limit solution, as
            :func:`~._ik.ik_nearest` does with ``branch``.

    Returns:
        A :class:`NearestBatch`; undecided rows need the scalar :func:`~._ik.ik_nearest`.

    Raises:
        PoseError: the poses are not (N, 4, 4) finite rigid transforms.
        JointVectorError: ``q_ref`` is not a finite (6,) vector.
    """
    T = _validated_poses(T_base_co)
    ref = np.asarray(q_ref, dtype=np.float64)
    if ref.shape != (6,) or not np.isfinite(ref).all():
        raise JointVectorError(f"q_ref: expected a finite (6,) vector, got shape {ref.shape}")
    n = T.shape[0]
    if n == 0 or not model.single_turn:
        return NearestBatch(np.zeros((n, 6)), np.zeros(n, bool), np.full(n, -1), np.zeros(n, bool))
    dh = model.dh
    d1, a2, a3, d4, d5, d6 = dh.d[0], dh.a[1], dh.a[2], dh.d[3], dh.d[4], dh.d[5]
    # Every array is (N, 8): pose entries broadcast as (N, 1) columns against the branch signs,
    # branch index 4 i1 + 2 i5 + i3 (i = 0: the + solution).
    xx, yx, zx, px = (T[:, 0, i, None] for i in range(4))
    xy, yy, zy, py = (T[:, 1, i, None] for i in range(4))
    xz, yz, zz, pz = (T[:, 2, i, None] for i in range(4))
    sign1, sign5, sign3 = _SIGNS

    # 1. shoulder: both solutions exist off the shoulder singularity (h > 0)
    wx = px - d6 * zx
    wy = py - d6 * zy
    wz = pz - d6 * zz
    h2 = wx * wx + wy * wy - d4 * d4
    reach = h2 >= -2.0 * d4 * _CLAMP_TOL  # beyond this the scalar solver finds nothing either
    decided = (h2 > 0.0) | ~reach
    q1 = (np.arctan2(wy, wx) + 0.5 * math.pi) + sign1 * np.arctan2(np.sqrt(np.maximum(h2, 0.0)), d4)
    c1 = np.cos(q1)
    s1 = np.sin(q1)
    # 2. wrist: both signs of s5, off the wrist singularity
    valid = reach & (np.abs((px * s1 - py * c1 - d4) / d6) - 1.0 <= _CLAMP_TOL)
    xz1 = xx * s1 - xy * c1
    yz1 = yx * s1 - yy * c1
    c5 = zx * s1 - zy * c1
    s5abs = np.hypot(xz1, yz1)
    decided &= ~(valid & (s5abs < _DEGENERATE_SIN)).any(axis=1, keepdims=True)
    s5 = sign5 * s5abs
    q5 = np.arctan2(s5, c5)
    fc5 = np.cos(q5)
    fs5 = np.sin(q5)
    # 3. q6: atan2(-y6.z1, x6.z1) for s5 > 0, atan2(y6.z1, -x6.z1) for s5 < 0
    q6 = np.arctan2(-sign5 * yz1, sign5 * xz1)
    c6 = np.cos(q6)
    s6 = np.sin(q6)
    # 4. q234 and the joint-4 origin
    c5c6 = c5 * c6
    c5s6 = c5 * s6
    q234 = np.arctan2(
        c5c6 * xz - c5s6 * yz - s5 * zz,
        c1 * (c5c6 * xx - c5s6 * yx - s5 * zx) + s1 * (c5c6 * xy - c5s6 * yy - s5 * zy),
    )
    c234 = np.cos(q234)
    s234 = np.sin(q234)
    X = c1 * (wx + d5 * (s6 * xx + c6 * yx)) + s1 * (wy + d5 * (s6 * xy + c6 * yy))
    Y = wz + d5 * (s6 * xz + c6 * yz) - d1
    # 5. planar elbow: both signs of s3 while |c3| < 1; a clamped |c3| = 1 is the scalar's call
    c3 = (X * X + Y * Y - (a2 * a2 + a3 * a3)) / (2.0 * a2 * a3)
    abs_c3 = np.abs(c3)
    valid &= abs_c3 - 1.0 <= _CLAMP_TOL
    decided &= ~(valid & (abs_c3 >= 1.0)).any(axis=1, keepdims=True)
    s3 = sign3 * np.sqrt(np.maximum((1.0 - c3) * (1.0 + c3), 0.0))
    q3 = np.arctan2(s3, c3)
    q2 = np.arctan2(Y, X) - np.arctan2(a3 * s3, a2 + a3 * c3)
    q4 = q234 - q2 - q3
    # FK check of the returned joints (as the scalar solver)
    q23 = q2 + q3
    fxx = fc5 * c6 * c234 - s6 * s234
    fxz = fs5 * c6
    fzx = -fs5 * c234
    fzy = -fs5 * s234
    fpx = a2 * np.cos(q2) + a3 * np.cos(q23) + d5 * s234 + d6 * fzx
    fpy = a2 * np.sin(q2) + a3 * np.sin(q23) - d5 * c234 + d6 * fzy
    fpz = d4 + d6 * fc5
    e_p = (c1 * fpx + s1 * fpz - px) ** 2 + (s1 * fpx - c1 * fpz - py) ** 2 + (fpy + d1 - pz) ** 2
    fxy = fc5 * c6 * s234 + s6 * c234
    e_x = (c1 * fxx + s1 * fxz - xx) ** 2 + (s1 * fxx - c1 * fxz - xy) ** 2 + (fxy - xz) ** 2
    e_z = (c1 * fzx + s1 * fc5 - zx) ** 2 + (s1 * fzx - c1 * fc5 - zy) ** 2 + (fzy - zz) ** 2
    valid &= (e_p <= _POS_TOL2) & (e_x <= _ROT_TOL2) & (e_z <= _ROT_TOL2)

    # Limits: wrap to [-pi, pi], shift once by 2 pi into a single-turn range, clamp round-off.
    q = np.stack([q1, q2, q3, q4, q5, q6], axis=2)  # (N, 8, 6)
    q = q - _TWO_PI * np.round(q / _TWO_PI)
    lo, hi = model.lower, model.upper
    q = np.where(q < lo - _LIMIT_TOL, q + _TWO_PI, np.where(q > hi + _LIMIT_TOL, q - _TWO_PI, q))
    valid &= ((q >= lo - _LIMIT_TOL) & (q <= hi + _LIMIT_TOL)).all(axis=2)
    q = np.clip(q, lo, hi)

    dist = np.where(valid, ((q - ref) ** 2).sum(axis=2), np.inf)
    best = np.argmin(dist, axis=1)  # the first smallest, as the scalar loop keeps
    if branch is not None and branch >= 0:
        best = np.where(valid[:, branch], branch, best)
    rows = np.arange(n)
    ok = valid[rows, best]
    decided = decided[:, 0]
    return NearestBatch(q[rows, best], ok, np.where(ok, best, -1), decided)
