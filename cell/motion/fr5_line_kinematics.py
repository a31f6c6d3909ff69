"""The FR5 kinematic model seen through the motion layer's small interfaces.

:class:`Fr5LineKinematics` adapts :mod:`rog_cell.cell.kinematics` (closed-form FK of the flange
``co`` and nearest-branch analytic IK) to :class:`~.cartesian_line.LineKinematics`;
:func:`fr5_joint_limits` combines the model's joint range with the v/a/j limits of
``MotionConfig``. Nothing else; the kinematics live in ``cell/kinematics``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..config import MotionConfig
from ..kinematics import Fr5Model, IkResult, fk_flange, fk_flange_closed_batch, ik_branch_of, ik_nearest
from .limits import JointLimits

__all__ = ["Fr5LineKinematics", "fr5_joint_limits"]


@dataclass(frozen=True)
class Fr5LineKinematics:
    """FK/IK of the FR5 flange for straight-line planning (satisfies ``LineKinematics``).

    Attributes:
        model: the immutable FR5 model (shared, read-only).
    """

    model: Fr5Model

    def fk(self, q: ArrayLike) -> NDArray[np.float64]:
        """``T_base_co`` (4, 4), m, of joints ``q`` (6,), rad."""
        return fk_flange(self.model, q)

    def fk_batch(self, q: ArrayLike) -> NDArray[np.float64]:
        """``T_base_co`` (N, 4, 4), m, of joint rows ``q`` (N, 6), rad (closed form, vectorised)."""
        return fk_flange_closed_batch(self.model, q)

    def ik_nearest(self, T_base_co: ArrayLike, q_ref: ArrayLike, *, branch: int | None = None) -> IkResult:
        """The in-limit IK solution of the flange pose ``T_base_co`` nearest ``q_ref`` (rad).

        ``branch`` (the previous sample's analytic branch) is tried first, which makes tracking a
        continuous path several times cheaper.
        """
        return ik_nearest(self.model, T_base_co, q_ref, branch=branch)

    def branch_of(self, q: ArrayLike) -> int | None:
        """The analytic IK branch joints ``q`` (6,) rad are on (``None`` next to a singularity)."""
        return ik_branch_of(self.model, q)


def fr5_joint_limits(
    model: Fr5Model, motion: MotionConfig, *, apply_speed_override: bool = True
) -> JointLimits:
    """Joint limits: the model's position range plus ``motion``'s v/a/j (speed override applied)."""
    return JointLimits.from_config(
        motion, model.lower, model.upper, apply_speed_override=apply_speed_override
    )
