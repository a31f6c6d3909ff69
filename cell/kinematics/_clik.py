"""Iterative IK: Pinocchio damped-least-squares closed-loop IK (CLIK) of the flange.

The baseline against the closed-form solver (``bench/kinematics.py``) and an optional refinement
of a closed-form answer. It finds *one* solution near the start configuration, has no branch
choice and can stall near singularities, so the planner uses the closed-form IK first.

Per iteration (the damped least-squares step of Pinocchio's ``examples/inverse-kinematics.py``;
Nakamura & Hanafusa 1986, Wampler 1986):

* ``iMd = oMi^-1 oMd``, error ``e = log6(iMd)`` (6,) in the current flange frame;
* ``J = -Jlog6(iMd^-1) J_local`` with ``J_local`` the flange Jacobian in ``LOCAL``;
* ``v = -J^T (J J^T + lambda I)^-1 e``; ``q <- integrate(q, v dt)``, optionally clamped to the
  joint limits.

Converged when ``|e| < eps`` (the norm mixes metres and radians, as the Pinocchio example does).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin
from numpy.typing import ArrayLike, NDArray

from ..pose import validate_transform
from ._fk import validate_joints
from ._model import Fr5Data, Fr5Model

__all__ = ["ClikResult", "clik"]


@dataclass(frozen=True, slots=True)
class ClikResult:
    """Outcome of :func:`clik`.

    Attributes:
        converged: ``|log6(T(q)^-1 T_target)| < eps`` was reached.
        q: (6,) last iterate (rad), finite; the solution when ``converged``.
        iterations: Iterations run.
        residual: Final ``|log6|`` error (mixed m / rad norm).
        within_limits: ``q`` lies inside the joint limits.
    """

    converged: bool
    q: NDArray[np.float64]
    iterations: int
    residual: float
    within_limits: bool


def clik(
    model: Fr5Model,
    data: Fr5Data,
    T_base_co: ArrayLike,
    q0: ArrayLike,
    *,
    eps: float = 1e-9,
    it_max: int = 100,
    damping: float = 1e-6,
    dt: float = 1.0,
    clamp_to_limits: bool = True,
) -> ClikResult:
    """Damped least-squares IK of the flange pose, warm-started at ``q0``.

    Args:
        model: The FR5 model.
        data: Caller scratch data (its Pinocchio ``Data`` is overwritten).
        T_base_co: (4, 4) target flange pose in ``base`` (m).
        q0: (6,) start configuration (rad), e.g. the current joints or a closed-form solution.
        eps: Convergence threshold on ``|log6|`` (mixed m / rad).
        it_max: Iteration budget.
        damping: Levenberg-Marquardt damping ``lambda`` of ``J J^T + lambda I``.
        dt: Step scale of the integration (1 = full Gauss-Newton step).
        clamp_to_limits: Clip each iterate to the joint limits.

    Returns:
        A :class:`ClikResult`; not converging is a value (``converged=False``), not an error.

    Raises:
        PoseError: ``T_base_co`` is not a finite rigid transform.
        JointVectorError: ``q0`` is malformed.
        ValueError: a non-positive ``eps``, ``damping``, ``dt`` or ``it_max``.
    """
    if not (eps > 0.0 and damping >= 0.0 and dt > 0.0 and it_max >= 1):
        raise ValueError("clik: eps, dt and it_max must be > 0 and damping >= 0")
    T = validate_transform(np.asarray(T_base_co, dtype=np.float64), what="T_base_co")
    q = validate_joints(q0, what="q0").copy()
    pm = model.pin_model
    pd = data.pin_data
    fid = model.flange_frame_id
    oMdes = pin.SE3(T[:3, :3].copy(), T[:3, 3].copy())
    eye6 = np.eye(6)
    residual = float("inf")
    it = 0
    converged = False
    while True:
        pin.framesForwardKinematics(pm, pd, q)
        iMd = pd.oMf[fid].actInv(oMdes)
        err = pin.log6(iMd).vector
        residual = float(np.linalg.norm(err))
        if residual < eps:
            converged = True
            break
        if it >= it_max:
            break
        J = pin.computeFrameJacobian(pm, pd, q, fid, pin.ReferenceFrame.LOCAL)
        J = -pin.Jlog6(iMd.inverse()) @ J
        v = -J.T @ np.linalg.solve(J @ J.T + damping * eye6, err)
        q = pin.integrate(pm, q, v * dt)
        if clamp_to_limits:
            np.clip(q, model.lower, model.upper, out=q)
        it += 1
    return ClikResult(
        converged=converged,
        q=q,
        iterations=it,
        residual=residual,
        within_limits=model.within_limits(q),
    )
