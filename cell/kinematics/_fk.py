"""Forward kinematics and Jacobians of the FR5 flange (``co``) and gripper TCP (``g``).

Three FK implementations, kept in agreement by the tests:

* :func:`fk_flange`: closed-form UR-structure FK in scalar ``math`` (the fast single-pose path,
  also the check inside the closed-form IK);
* :func:`fk_flange_batch`: the generic standard-DH product ``T_0_6 = prod Rz(q_i) Tz(d_i)
  Tx(a_i) Rx(alpha_i)`` vectorised over ``(N, 6)`` joint arrays (and
  :func:`fk_flange_closed_batch`, the closed form vectorised, for speed);
* :func:`fk_flange_pin`: Pinocchio ``framesForwardKinematics`` on the URDF model.

All poses are ``T_base_x`` (4, 4) in metres; joint vectors are (6,) in radians.
"""

from __future__ import annotations

import math
from typing import Literal

import numpy as np
import pinocchio as pin
from numpy.typing import ArrayLike, NDArray

from ._model import Fr5Data, Fr5Model, JointVectorError

__all__ = [
    "JacobianFrame",
    "validate_joints",
    "fk_flange",
    "fk_flange_batch",
    "fk_flange_closed_batch",
    "fk_flange_pin",
    "fk_tcp",
    "jacobian_flange",
]

JacobianFrame = Literal["local_world_aligned", "local", "world"]
"""Reference frame of a Jacobian (Pinocchio's names):

* ``local_world_aligned``: velocity of the flange origin, axes of ``base``;
* ``local``: spatial velocity of the flange in the flange frame ``co``;
* ``world``: spatial velocity at the ``base`` origin, axes of ``base``.
"""

_PIN_FRAMES: dict[str, pin.ReferenceFrame] = {
    "local_world_aligned": pin.ReferenceFrame.LOCAL_WORLD_ALIGNED,
    "local": pin.ReferenceFrame.LOCAL,
    "world": pin.ReferenceFrame.WORLD,
}


def validate_joints(q: ArrayLike, *, what: str = "q") -> NDArray[np.float64]:
    """Return ``q`` as a finite (6,) float64 array in radians, or raise :class:`JointVectorError`."""
    try:
        arr = np.asarray(q, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise JointVectorError(f"{what}: not numeric ({exc})") from None
    if arr.shape != (6,):
        raise JointVectorError(f"{what}: expected shape (6,), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise JointVectorError(f"{what}: contains NaN or infinity")
    return arr


def _fk_scalar(
    dh: tuple[float, float, float, float, float, float],
    q1: float,
    q2: float,
    q3: float,
    q4: float,
    q5: float,
    q6: float,
) -> tuple[float, ...]:
    """Closed-form flange pose as 12 floats: rotation row-major, then position (m).

    Works in DH frame 1, where joints 2-4 are parallel (all about z1), then maps to ``base``:
    ``x4 = (c234, s234, 0)``, ``y4 = (0, 0, 1)``, ``z4 = (s234, -c234, 0)``; the columns of
    ``R_4_6 = Rz(q5) Rx(-pi/2) Rz(q6)`` give ``x6, y6, z6``; ``p = a2 x2 + a3 x3 + d4 z1 + d5 z4 +
    d6 z6``; ``R_0_1 = Rz(q1) Rx(pi/2)`` maps ``(vx, vy, vz)`` to ``(c1 vx + s1 vz, s1 vx - c1 vz,
    vy)`` and adds ``d1`` on z.
    """
    d1, a2, a3, d4, d5, d6 = dh
    c1, s1 = math.cos(q1), math.sin(q1)
    q23 = q2 + q3
    q234 = q23 + q4
    c2, s2 = math.cos(q2), math.sin(q2)
    c23, s23 = math.cos(q23), math.sin(q23)
    c234, s234 = math.cos(q234), math.sin(q234)
    c5, s5 = math.cos(q5), math.sin(q5)
    c6, s6 = math.cos(q6), math.sin(q6)
    c5c6 = c5 * c6
    c5s6 = c5 * s6
    # columns of R_1_6 (frame-1 components)
    xx = c5c6 * c234 - s6 * s234
    xy = c5c6 * s234 + s6 * c234
    xz = s5 * c6
    yx = -c5s6 * c234 - c6 * s234
    yy = -c5s6 * s234 + c6 * c234
    yz = -s5 * s6
    zx = -s5 * c234
    zy = -s5 * s234
    zz = c5
    px = a2 * c2 + a3 * c23 + d5 * s234 + d6 * zx
    py = a2 * s2 + a3 * s23 - d5 * c234 + d6 * zy
    pz = d4 + d6 * zz
    return (
        c1 * xx + s1 * xz,
        c1 * yx + s1 * yz,
        c1 * zx + s1 * zz,
        s1 * xx - c1 * xz,
        s1 * yx - c1 * yz,
        s1 * zx - c1 * zz,
        xy,
        yy,
        zy,
        c1 * px + s1 * pz,
        s1 * px - c1 * pz,
        py + d1,
    )


def _dh_tuple(model: Fr5Model) -> tuple[float, float, float, float, float, float]:
    dh = model.dh
    return (dh.d[0], dh.a[1], dh.a[2], dh.d[3], dh.d[4], dh.d[5])


def fk_flange(model: Fr5Model, q: ArrayLike) -> NDArray[np.float64]:
    """Flange pose ``T_base_co`` (4, 4, metres) of joints ``q`` (6,) rad, closed form.

    Raises:
        JointVectorError: ``q`` is not a finite (6,) vector.
    """
    if isinstance(q, np.ndarray) and q.shape == (6,) and q.dtype == np.float64:
        vals = q.tolist()  # fast path: no intermediate array
        if not all(math.isfinite(v) for v in vals):
            raise JointVectorError("q: contains NaN or infinity")
    else:
        vals = validate_joints(q).tolist()
    r = _fk_scalar(_dh_tuple(model), *vals)
    return np.array(
        [
            [r[0], r[1], r[2], r[9]],
            [r[3], r[4], r[5], r[10]],
            [r[6], r[7], r[8], r[11]],
            [0.0, 0.0, 0.0, 1.0],
        ]
    )


def fk_flange_batch(model: Fr5Model, Q: ArrayLike) -> NDArray[np.float64]:
    """Flange poses ``T_base_co`` (N, 4, 4) of joint rows ``Q`` (N, 6) rad: generic DH product.

    Raises:
        JointVectorError: ``Q`` is not a finite (N, 6) array.
    """
    Qa = np.asarray(Q, dtype=np.float64)
    if Qa.ndim != 2 or Qa.shape[1] != 6:
        raise JointVectorError(f"Q: expected shape (N, 6), got {Qa.shape}")
    if not np.all(np.isfinite(Qa)):
        raise JointVectorError("Q: contains NaN or infinity")
    n = Qa.shape[0]
    T = np.broadcast_to(np.eye(4), (n, 4, 4)).copy()
    dh = model.dh
    for i in range(6):
        ct, st = np.cos(Qa[:, i]), np.sin(Qa[:, i])
        ca, sa = math.cos(dh.alpha[i]), math.sin(dh.alpha[i])
        if abs(ca) < 1e-15:  # exact zeros for the +-pi/2 twists
            ca = 0.0
        A = np.zeros((n, 4, 4))
        A[:, 0, 0] = ct
        A[:, 0, 1] = -st * ca
        A[:, 0, 2] = st * sa
        A[:, 0, 3] = dh.a[i] * ct
        A[:, 1, 0] = st
        A[:, 1, 1] = ct * ca
        A[:, 1, 2] = -ct * sa
        A[:, 1, 3] = dh.a[i] * st
        A[:, 2, 1] = sa
        A[:, 2, 2] = ca
        A[:, 2, 3] = dh.d[i]
        A[:, 3, 3] = 1.0
        T = T @ A
    return T


def fk_flange_closed_batch(model: Fr5Model, Q: ArrayLike) -> NDArray[np.float64]:
    """Flange poses ``T_base_co`` (N, 4, 4) of joint rows ``Q`` (N, 6) rad: the closed form of
    :func:`fk_flange` vectorised over the rows (faster than the generic DH product of
    :func:`fk_flange_batch` for the per-sample checks of straight segments).

    Raises:
        JointVectorError: ``Q`` is not a finite (N, 6) array.
    """
    Qa = np.asarray(Q, dtype=np.float64)
    if Qa.ndim != 2 or Qa.shape[1] != 6:
        raise JointVectorError(f"Q: expected shape (N, 6), got {Qa.shape}")
    if not np.isfinite(Qa).all():
        raise JointVectorError("Q: contains NaN or infinity")
    d1, a2, a3, d4, d5, d6 = _dh_tuple(model)
    q1, q2, q3, q4, q5, q6 = Qa.T
    q23 = q2 + q3
    q234 = q23 + q4
    c1, s1 = np.cos(q1), np.sin(q1)
    c234, s234 = np.cos(q234), np.sin(q234)
    c5, s5 = np.cos(q5), np.sin(q5)
    c6, s6 = np.cos(q6), np.sin(q6)
    c5c6 = c5 * c6
    c5s6 = c5 * s6
    # columns of R_1_6 (frame-1 components), as in _fk_scalar
    xx = c5c6 * c234 - s6 * s234
    xy = c5c6 * s234 + s6 * c234
    xz = s5 * c6
    yx = -c5s6 * c234 - c6 * s234
    yy = -c5s6 * s234 + c6 * c234
    yz = -s5 * s6
    zx = -s5 * c234
    zy = -s5 * s234
    px = a2 * np.cos(q2) + a3 * np.cos(q23) + d5 * s234 + d6 * zx
    py = a2 * np.sin(q2) + a3 * np.sin(q23) - d5 * c234 + d6 * zy
    pz = d4 + d6 * c5
    T = np.zeros((Qa.shape[0], 4, 4))
    T[:, 0, 0] = c1 * xx + s1 * xz
    T[:, 0, 1] = c1 * yx + s1 * yz
    T[:, 0, 2] = c1 * zx + s1 * c5
    T[:, 1, 0] = s1 * xx - c1 * xz
    T[:, 1, 1] = s1 * yx - c1 * yz
    T[:, 1, 2] = s1 * zx - c1 * c5
    T[:, 2, 0] = xy
    T[:, 2, 1] = yy
    T[:, 2, 2] = zy
    T[:, 0, 3] = c1 * px + s1 * pz
    T[:, 1, 3] = s1 * px - c1 * pz
    T[:, 2, 3] = py + d1
    T[:, 3, 3] = 1.0
    return T


def fk_flange_pin(model: Fr5Model, data: Fr5Data, q: ArrayLike) -> NDArray[np.float64]:
    """Flange pose ``T_base_co`` (4, 4, metres) via Pinocchio ``framesForwardKinematics``.

    Updates every joint and frame placement in ``data.pin_data``.

    Raises:
        JointVectorError: ``q`` is not a finite (6,) vector.
    """
    data.q[:] = validate_joints(q)
    pin.framesForwardKinematics(model.pin_model, data.pin_data, data.q)
    return data.pin_data.oMf[model.flange_frame_id].homogeneous.copy()


def fk_tcp(model: Fr5Model, q: ArrayLike) -> NDArray[np.float64]:
    """Gripper TCP pose ``T_base_g = T_base_co @ T_co_g`` (4, 4, metres) of joints ``q`` (6,) rad."""
    return fk_flange(model, q) @ model.T_co_g


def jacobian_flange(
    model: Fr5Model,
    data: Fr5Data,
    q: ArrayLike,
    *,
    reference: JacobianFrame = "local_world_aligned",
) -> NDArray[np.float64]:
    """Geometric Jacobian (6, 6) of the flange at ``q`` (6,) rad, rows ``[v (m/s); w (rad/s)]``.

    Args:
        model: The FR5 model.
        data: Caller scratch data (its ``jacobian`` buffer is written and a copy returned).
        q: Joint angles (rad).
        reference: Frame the twist is expressed in (see :data:`JacobianFrame`); the default
            gives the flange-origin velocity in ``base`` axes.

    Raises:
        JointVectorError: ``q`` is not a finite (6,) vector.
        ValueError: unknown ``reference``.
    """
    try:
        rf = _PIN_FRAMES[reference]
    except KeyError:
        raise ValueError(f"reference: expected one of {sorted(_PIN_FRAMES)}, got {reference!r}") from None
    data.q[:] = validate_joints(q)
    data.jacobian[:] = pin.computeFrameJacobian(
        model.pin_model, data.pin_data, data.q, model.flange_frame_id, rf
    )
    return data.jacobian.copy()
