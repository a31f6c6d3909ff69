"""Joint and Cartesian motion limits, and the global speed override.

The speed override ``k`` (``MotionConfig.speed_override_pct / 100``) scales velocity by ``k``,
acceleration by ``k²`` and jerk by ``k³``. This is the exact time scaling ``t → t / k``: a
rest-to-rest time-optimal trajectory planned under the scaled limits is the full-speed one played
``1/k`` times slower, so the path in joint space is unchanged, the duration grows by ``1/k`` and
the velocity, acceleration and jerk peaks shrink by ``k``, ``k²``, ``k³``.

Units are SI: rad, rad/s, rad/s², rad/s³ for joints; m, m/s, m/s², m/s³ and rad, rad/s, ... for the
Cartesian limits. This module holds limits only; planning is in ``joint_motion`` and
``cartesian_line``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..config import MotionConfig
from .errors import MotionInputError

__all__ = ["NUM_JOINTS", "JointLimits", "CartesianLimits", "as_joint_vector"]

NUM_JOINTS = 6
"""Degrees of freedom of the FR5."""


def as_joint_vector(value: ArrayLike, what: str, *, size: int = NUM_JOINTS) -> NDArray[np.float64]:
    """Return ``value`` as a finite, read-only float64 vector of shape ``(size,)``.

    A vector this function already returned (read-only, owning its data) is returned as it is:
    the motion layer never writes to these, so each is validated and copied once.

    Raises:
        MotionInputError: not numeric, wrong shape, or NaN/inf entries.
    """
    if (
        type(value) is np.ndarray
        and value.dtype == np.float64
        and value.shape == (size,)
        and value.base is None
        and not value.flags.writeable
    ):
        if not np.isfinite(value).all():
            raise MotionInputError(f"{what}: contains NaN or infinity ({value.tolist()})")
        return value
    try:
        arr = np.array(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise MotionInputError(f"{what}: not numeric ({exc})") from None
    if arr.shape != (size,):
        raise MotionInputError(f"{what}: expected shape ({size},), got {arr.shape}")
    if not np.isfinite(arr).all():
        raise MotionInputError(f"{what}: contains NaN or infinity ({arr.tolist()})")
    arr.setflags(write=False)
    return arr


def _positive(arr: NDArray[np.float64], what: str) -> None:
    if np.any(arr <= 0.0):
        raise MotionInputError(f"{what}: every limit must be > 0, got {arr.tolist()}")


def _override_factor(speed_override_pct: float) -> float:
    if not np.isfinite(speed_override_pct) or not 0.0 < speed_override_pct <= 100.0:
        raise MotionInputError(f"speed override must be in (0, 100] %, got {speed_override_pct}")
    return speed_override_pct / 100.0


@dataclass(frozen=True)
class JointLimits:
    """Per-joint position range and velocity, acceleration and jerk bounds (all shape (6,)).

    Attributes:
        position_lower: lowest allowed joint position, rad.
        position_upper: highest allowed joint position, rad.
        velocity: largest ``|q̇|``, rad/s.
        acceleration: largest ``|q̈|``, rad/s².
        jerk: largest ``|q⃛|``, rad/s³.
    """

    position_lower: NDArray[np.float64]
    position_upper: NDArray[np.float64]
    velocity: NDArray[np.float64]
    acceleration: NDArray[np.float64]
    jerk: NDArray[np.float64]

    def __post_init__(self) -> None:
        for name in ("position_lower", "position_upper", "velocity", "acceleration", "jerk"):
            object.__setattr__(self, name, as_joint_vector(getattr(self, name), f"joint limits {name}"))
        if np.any(self.position_lower >= self.position_upper):
            raise MotionInputError(
                f"joint limits: position_lower must be < position_upper, got "
                f"{self.position_lower.tolist()} / {self.position_upper.tolist()}"
            )
        _positive(self.velocity, "joint limits velocity")
        _positive(self.acceleration, "joint limits acceleration")
        _positive(self.jerk, "joint limits jerk")

    @classmethod
    def from_config(
        cls,
        motion: MotionConfig,
        position_lower: ArrayLike,
        position_upper: ArrayLike,
        *,
        apply_speed_override: bool = True,
    ) -> JointLimits:
        """Limits from ``MotionConfig`` plus the joint range (from the kinematic model).

        Args:
            motion: the motion section of the cell config.
            position_lower: (6,) lowest joint positions, rad (e.g. the URDF lower limits).
            position_upper: (6,) highest joint positions, rad.
            apply_speed_override: scale by ``motion.speed_override_pct`` (see module docstring).
        """
        limits = cls(
            position_lower=np.asarray(position_lower, dtype=np.float64),
            position_upper=np.asarray(position_upper, dtype=np.float64),
            velocity=np.asarray(motion.max_velocity_rad_s, dtype=np.float64),
            acceleration=np.asarray(motion.max_acceleration_rad_s2, dtype=np.float64),
            jerk=np.asarray(motion.max_jerk_rad_s3, dtype=np.float64),
        )
        return limits.with_speed_override(motion.speed_override_pct) if apply_speed_override else limits

    def with_speed_override(self, speed_override_pct: float) -> JointLimits:
        """These limits at ``speed_override_pct`` % speed: v·k, a·k², j·k³ with ``k = pct/100``."""
        k = _override_factor(speed_override_pct)
        return JointLimits(
            position_lower=self.position_lower,
            position_upper=self.position_upper,
            velocity=self.velocity * k,
            acceleration=self.acceleration * k**2,
            jerk=self.jerk * k**3,
        )

    def contains(self, q: ArrayLike, *, tol: float = 0.0) -> bool:
        """Whether every joint of ``q`` (6,) lies in ``[lower - tol, upper + tol]``."""
        arr = np.asarray(q, dtype=np.float64)
        return bool(np.all(arr >= self.position_lower - tol) and np.all(arr <= self.position_upper + tol))


@dataclass(frozen=True)
class CartesianLimits:
    """Bounds on the path speed of a straight Cartesian segment.

    The linear limits bound the path length ``s`` (m) of the tool point along the line, the angular
    ones bound the rotation angle ``a`` (rad) about the fixed axis of the segment.

    Attributes:
        linear_velocity: m/s. linear_acceleration: m/s². linear_jerk: m/s³.
        angular_velocity: rad/s. angular_acceleration: rad/s². angular_jerk: rad/s³.
    """

    linear_velocity: float
    linear_acceleration: float
    linear_jerk: float
    angular_velocity: float
    angular_acceleration: float
    angular_jerk: float

    def __post_init__(self) -> None:
        values = np.array(
            [
                self.linear_velocity,
                self.linear_acceleration,
                self.linear_jerk,
                self.angular_velocity,
                self.angular_acceleration,
                self.angular_jerk,
            ],
            dtype=np.float64,
        )
        if not np.all(np.isfinite(values)) or np.any(values <= 0.0):
            raise MotionInputError(
                f"Cartesian limits: every limit must be finite and > 0, got {values.tolist()}"
            )

    @classmethod
    def from_config(cls, motion: MotionConfig, *, apply_speed_override: bool = True) -> CartesianLimits:
        """Limits from ``MotionConfig`` (optionally scaled by its speed override)."""
        limits = cls(
            linear_velocity=motion.max_linear_velocity_m_s,
            linear_acceleration=motion.max_linear_acceleration_m_s2,
            linear_jerk=motion.max_linear_jerk_m_s3,
            angular_velocity=motion.max_angular_velocity_rad_s,
            angular_acceleration=motion.max_angular_acceleration_rad_s2,
            angular_jerk=motion.max_angular_jerk_rad_s3,
        )
        return limits.with_speed_override(motion.speed_override_pct) if apply_speed_override else limits

    def with_speed_override(self, speed_override_pct: float) -> CartesianLimits:
        """These limits at ``speed_override_pct`` % speed: v·k, a·k², j·k³ with ``k = pct/100``."""
        return self.time_scaled(_override_factor(speed_override_pct))

    def time_scaled(self, k: float) -> CartesianLimits:
        """Limits for the same motion ``1/k`` times slower: v·k, a·k², j·k³ (``0 < k``)."""
        if not np.isfinite(k) or k <= 0.0:
            raise MotionInputError(f"time scale factor must be > 0, got {k}")
        return CartesianLimits(
            linear_velocity=self.linear_velocity * k,
            linear_acceleration=self.linear_acceleration * k**2,
            linear_jerk=self.linear_jerk * k**3,
            angular_velocity=self.angular_velocity * k,
            angular_acceleration=self.angular_acceleration * k**2,
            angular_jerk=self.angular_jerk * k**3,
        )
