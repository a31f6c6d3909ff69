"""Hand-eye solve for a camera on the flange: every OpenCV method, residuals, outliers, degeneracy.

Eye-in-hand: the board is fixed in ``base`` and the camera rides on the flange, so for every
sample ``i``

    T_base_board = T_base_co_i · X · T_ca_board_i,     X = T_co_ca,

the classic ``AX = XB`` problem. :func:`cv2.calibrateHandEye` solves it (``R_gripper2base`` =
``R_base_co``, ``R_target2cam`` = ``R_ca_board``, result ``R_cam2gripper`` = ``R_co_ca``) with each
of Tsai-Lenz, Park-Martin, Horaud, Andreff and Daniilidis (:data:`HAND_EYE_METHODS`).

**Residuals** (the consistency of the board's pose in ``base`` across samples): with a candidate
``X`` every sample predicts a board pose ``T_base_board_i``. The mean board pose has the
chordal mean rotation (SVD projection of the summed rotations) and the mean board centre; a
sample's rotation residual is the angle between its board rotation and the mean, its translation
residual the distance of its board centre from the mean centre. The RMS of each is the method's
score against the configured acceptance limits; the method with the lowest normalised score is
chosen.

**Outliers**: a sample whose residual (either kind) exceeds ``median + k·1.4826·MAD`` of all
samples' residuals, and an absolute floor, is flagged; the mean pose is taken over the
unflagged samples once more so that the flagged ones do not drag it.

**Degenerate motion** is refused before solving: a hand-eye solve needs relative flange rotations
(pure translations leave ``R_co_ca`` unobservable) about at least two distinct axes (rotations
about one axis leave the translation along it unobservable).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Final, Literal

import cv2
import numpy as np
from numpy.typing import NDArray

from ..pose import invert_transform, make_transform, rotation_angle
from .errors import SolveRefused
from .samples import CalibrationSample

__all__ = [
    "HAND_EYE_METHODS",
    "HandEyeMethod",
    "MotionSpread",
    "SampleResidual",
    "MethodSolution",
    "HandEyeResult",
    "SolveLimits",
    "motion_spread",
    "board_poses_in_base",
    "residuals",
    "flag_outliers",
    "solve_hand_eye",
    "mount_error",
]

HandEyeMethod = Literal["tsai", "park", "horaud", "andreff", "daniilidis"]
HAND_EYE_METHODS: Final[dict[HandEyeMethod, int]] = {
    "tsai": cv2.CALIB_HAND_EYE_TSAI,
    "park": cv2.CALIB_HAND_EYE_PARK,
    "horaud": cv2.CALIB_HAND_EYE_HORAUD,
    "andreff": cv2.CALIB_HAND_EYE_ANDREFF,
    "daniilidis": cv2.CALIB_HAND_EYE_DANIILIDIS,
}
"""The OpenCV hand-eye methods, by name."""

_MAD_TO_SIGMA: Final = 1.4826


@dataclass(frozen=True, slots=True)
class SolveLimits:
    """What a solve needs and how its residuals are judged (from ``CalibrationConfig``).

    Attributes:
        min_samples: fewest samples.
        min_rotation_rad: the largest relative flange rotation must reach this, rad.
        min_axis_spread: second/first singular value of the angle-weighted rotation axes.
        max_rotation_residual_rad: acceptance limit of the RMS rotation residual, rad.
        max_translation_residual_m: acceptance limit of the RMS translation residual, m.
        outlier_threshold: robust standard deviations above the median that flag a sample.
        outlier_floor_rad: rotation residuals below this never flag, rad.
        outlier_floor_m: translation residuals below this never flag, m.
    """

    min_samples: int = 6
    min_rotation_rad: float = math.radians(5.0)
    min_axis_spread: float = 0.15
    max_rotation_residual_rad: float = math.radians(0.25)
    max_translation_residual_m: float = 0.0015
    outlier_threshold: float = 3.5
    outlier_floor_rad: float = math.radians(0.05)
    outlier_floor_m: float = 0.0004


@dataclass(frozen=True, slots=True)
class MotionSpread:
    """How well the samples' flange motions constrain the hand-eye problem.

    Attributes:
        max_rotation_rad: largest relative rotation between two samples' flange poses, rad.
        axis_spread: second/first singular value of the angle-weighted relative rotation axes
            (0 = every rotation about one axis, 1 = axes spread in a plane or more).
        max_translation_m: largest distance between two samples' flange origins, m.
    """

    max_rotation_rad: float
    axis_spread: float
    max_translation_m: float


@dataclass(frozen=True, slots=True)
class SampleResidual:
    """One sample's disagreement with the mean board pose.

    Attributes:
        index: the sample's position in the solved list.
        rotation_rad: angle between its board rotation in ``base`` and the mean, rad.
        translation_m: distance of its board centre in ``base`` from the mean, m.
        outlier: flagged as an outlier.
    """

    index: int
    rotation_rad: float
    translation_m: float
    outlier: bool = False


@dataclass(frozen=True, slots=True)
class MethodSolution:
    """The result of one hand-eye method.

    Attributes:
        method: the OpenCV method.
        T_co_ca: (4, 4) camera optical frame in the flange frame (m).
        T_base_board: (4, 4) mean board pose in ``base`` (over unflagged samples), m.
        rotation_rms_rad: RMS rotation residual over unflagged samples, rad.
        translation_rms_m: RMS translation residual over unflagged samples, m.
        rotation_max_rad: largest rotation residual (all samples), rad.
        translation_max_m: largest translation residual (all samples), m.
        residuals: per-sample residuals (with the outlier flags).
        score: ``rotation_rms / limit + translation_rms / limit`` (lower is better).
    """

    method: HandEyeMethod
    T_co_ca: NDArray[np.float64]
    T_base_board: NDArray[np.float64]
    rotation_rms_rad: float
    translation_rms_m: float
    rotation_max_rad: float
    translation_max_m: float
    residuals: tuple[SampleResidual, ...]
    score: float

    @property
    def outliers(self) -> tuple[int, ...]:
        return tuple(r.index for r in self.residuals if r.outlier)

    def within(self, limits: SolveLimits) -> bool:
        """Whether both RMS residuals are inside the acceptance limits."""
        return (
            self.rotation_rms_rad <= limits.max_rotation_residual_rad
            and self.translation_rms_m <= limits.max_translation_residual_m
        )


@dataclass(frozen=True, slots=True)
class HandEyeResult:
    """Every method's solution and the chosen one.

    Attributes:
        solutions: one per method that produced a finite result, in :data:`HAND_EYE_METHODS` order.
        best: the method with the lowest score.
        n_samples: samples solved.
        motion: the motion spread of the samples.
        failed: methods that gave no finite result, with the reason.
    """

    solutions: tuple[MethodSolution, ...]
    best: HandEyeMethod
    n_samples: int
    motion: MotionSpread
    failed: tuple[tuple[HandEyeMethod, str], ...] = ()

    @property
    def best_solution(self) -> MethodSolution:
        return next(s for s in self.solutions if s.method == self.best)

    def solution(self, method: HandEyeMethod) -> MethodSolution | None:
        return next((s for s in self.solutions if s.method == method), None)

    @property
    def outliers(self) -> tuple[int, ...]:
        """Samples flagged by the best method."""
        return self.best_solution.outliers


def motion_spread(T_base_co: Sequence[NDArray[np.float64]]) -> MotionSpread:
    """Relative rotations and axis spread of every pair of flange poses (see :class:`MotionSpread`)."""
    n = len(T_base_co)
    weighted: list[NDArray[np.float64]] = []
    max_angle = 0.0
    max_dist = 0.0
    for i in range(n):
        for j in range(i + 1, n):
            A = invert_transform(T_base_co[i]) @ T_base_co[j]
            rvec, _ = cv2.Rodrigues(A[:3, :3])
            angle = float(np.linalg.norm(rvec))
            max_angle = max(max_angle, angle)
            max_dist = max(max_dist, float(np.linalg.norm(T_base_co[j][:3, 3] - T_base_co[i][:3, 3])))
            if angle > 1e-9:
                weighted.append(rvec.reshape(3))
    if not weighted:
        return MotionSpread(max_angle, 0.0, max_dist)
    s = np.linalg.svd(np.asarray(weighted), compute_uv=False)
    spread = float(s[1] / s[0]) if s.size > 1 and s[0] > 0 else 0.0
    return MotionSpread(max_angle, spread, max_dist)


def _mean_rotation(Rs: NDArray[np.float64]) -> NDArray[np.float64]:
    """Chordal mean of rotations (N, 3, 3): the SO(3) projection of their sum."""
    U, _, Vt = np.linalg.svd(Rs.sum(axis=0))
    D = np.diag([1.0, 1.0, float(np.sign(np.linalg.det(U @ Vt)))])
    return U @ D @ Vt


def board_poses_in_base(
    samples: Sequence[CalibrationSample], T_co_ca: NDArray[np.float64]
) -> NDArray[np.float64]:
    """(N, 4, 4) board poses ``T_base_co_i · T_co_ca · T_ca_board_i`` the samples predict."""
    return np.stack([s.T_base_co @ T_co_ca @ s.T_ca_board for s in samples])


def residuals(
    samples: Sequence[CalibrationSample],
    T_co_ca: NDArray[np.float64],
    center_board: NDArray[np.float64],
    *,
    keep: NDArray[np.bool_] | None = None,
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Board-pose consistency of ``samples`` under ``T_co_ca``.

    Args:
        samples: the samples.
        T_co_ca: (4, 4) candidate camera mount.
        center_board: (3,) board centre in the board frame (m), where translation is measured.
        keep: (N,) samples the mean board pose is taken over (default all).

    Returns:
        ``(rotation_rad (N,), translation_m (N,), T_base_board (4, 4) mean)``.
    """
    T = board_poses_in_base(samples, T_co_ca)
    mask = np.ones(len(samples), bool) if keep is None else np.asarray(keep, bool)
    R_mean = _mean_rotation(T[mask, :3, :3])
    c = T[:, :3, :3] @ center_board + T[:, :3, 3]
    c_mean = c[mask].mean(axis=0)
    rot = np.array([rotation_angle(R, R_mean) for R in T[:, :3, :3]])
    trans = np.linalg.norm(c - c_mean, axis=1)
    T_mean = make_transform(R_mean, c_mean - R_mean @ center_board)
    return rot, trans, T_mean


def flag_outliers(
    rotation_rad: NDArray[np.float64], translation_m: NDArray[np.float64], limits: SolveLimits
) -> NDArray[np.bool_]:
    """(N,) True for samples whose residual is far above the others' (robust: median + k·MAD)."""

    def far(r: NDArray[np.float64], floor: float) -> NDArray[np.bool_]:
        med = float(np.median(r))
        sigma = _MAD_TO_SIGMA * float(np.median(np.abs(r - med)))
        # A floor on sigma keeps near-perfect data (tiny MAD) from flagging its noise.
        sigma = max(sigma, 0.25 * floor)
        return (r > med + limits.outlier_threshold * sigma) & (r > floor)

    return far(rotation_rad, limits.outlier_floor_rad) | far(translation_m, limits.outlier_floor_m)


def _check_motion(samples: Sequence[CalibrationSample], limits: SolveLimits) -> MotionSpread:
    n = len(samples)
    needed = max(limits.min_samples, 3)
    if n < needed:
        raise SolveRefused("too_few_samples", f"{n} sample(s), at least {needed} are needed")
    spread = motion_spread([s.T_base_co for s in samples])
    if spread.max_rotation_rad < limits.min_rotation_rad:
        raise SolveRefused(
            "too_little_rotation",
            f"the flange barely rotates between samples (largest relative rotation "
            f"{math.degrees(spread.max_rotation_rad):.2f}°, at least "
            f"{math.degrees(limits.min_rotation_rad):.1f}° needed): pure translations leave the "
            "camera's rotation on the flange unobservable; tilt the flange between samples",
        )
    if spread.axis_spread < limits.min_axis_spread:
        raise SolveRefused(
            "single_rotation_axis",
            f"every flange rotation between samples is about nearly the same axis (axis spread "
            f"{spread.axis_spread:.3f}, at least {limits.min_axis_spread} needed): tilt about "
            "different axes",
        )
    return spread


def _solve_one(samples: Sequence[CalibrationSample], method: HandEyeMethod) -> NDArray[np.float64] | str:
    R_g2b = [s.T_base_co[:3, :3] for s in samples]
    t_g2b = [s.T_base_co[:3, 3].reshape(3, 1) for s in samples]
    R_t2c = [s.T_ca_board[:3, :3] for s in samples]
    t_t2c = [s.T_ca_board[:3, 3].reshape(3, 1) for s in samples]
    try:
        R, t = cv2.calibrateHandEye(R_g2b, t_g2b, R_t2c, t_t2c, method=HAND_EYE_METHODS[method])
    except cv2.error as exc:
        return f"OpenCV: {str(exc).strip().splitlines()[-1]}"
    R = np.asarray(R, dtype=np.float64)
    t = np.asarray(t, dtype=np.float64).reshape(3)
    if not (np.all(np.isfinite(R)) and np.all(np.isfinite(t))):
        return "no finite solution"
    # Re-orthonormalise (some methods return a slightly non-orthogonal matrix).
    U, _, Vt = np.linalg.svd(R)
    R = U @ np.diag([1.0, 1.0, float(np.sign(np.linalg.det(U @ Vt)))]) @ Vt
    return make_transform(R, t)


def solve_hand_eye(
    samples: Sequence[CalibrationSample],
    center_board: NDArray[np.float64],
    limits: SolveLimits = SolveLimits(),
    *,
    methods: Sequence[HandEyeMethod] = tuple(HAND_EYE_METHODS),
) -> HandEyeResult:
    """Solve ``T_co_ca`` with each OpenCV method, score them by residuals and flag outliers.

    Args:
        samples: the samples (flange pose + board pose in the camera).
        center_board: (3,) board centre in the board frame (m).
        limits: sample and motion requirements, acceptance limits, outlier test.
        methods: the methods to run (default: all five).

    Returns:
        The :class:`HandEyeResult`.

    Raises:
        SolveRefused: too few samples, degenerate motion, or no method gave a solution.
    """
    motion = _check_motion(samples, limits)
    solutions: list[MethodSolution] = []
    failed: list[tuple[HandEyeMethod, str]] = []
    for method in methods:
        X = _solve_one(samples, method)
        if isinstance(X, str):
            failed.append((method, X))
            continue
        rot, trans, _ = residuals(samples, X, center_board)
        flags = flag_outliers(rot, trans, limits)
        keep = ~flags
        if np.count_nonzero(keep) >= 3 and np.any(flags):
            # Re-centre on the unflagged samples, then test again against that mean.
            rot, trans, _ = residuals(samples, X, center_board, keep=keep)
            flags = flag_outliers(rot, trans, limits)
            keep = ~flags if np.count_nonzero(~flags) >= 3 else np.ones(len(samples), bool)
        rot, trans, T_mean = residuals(samples, X, center_board, keep=keep)
        rot_rms = float(np.sqrt(np.mean(rot[keep] ** 2)))
        trans_rms = float(np.sqrt(np.mean(trans[keep] ** 2)))
        solutions.append(
            MethodSolution(
                method=method,
                T_co_ca=X,
                T_base_board=T_mean,
                rotation_rms_rad=rot_rms,
                translation_rms_m=trans_rms,
                rotation_max_rad=float(rot.max()),
                translation_max_m=float(trans.max()),
                residuals=tuple(
                    SampleResidual(i, float(rot[i]), float(trans[i]), bool(flags[i]))
                    for i in range(len(samples))
                ),
                score=rot_rms / limits.max_rotation_residual_rad
                + trans_rms / limits.max_translation_residual_m,
            )
        )
    if not solutions:
        detail = "; ".join(f"{m}: {why}" for m, why in failed)
        raise SolveRefused("solver_failed", f"no hand-eye method gave a solution ({detail})")
    # Rank by the score over all samples a method keeps; fewer flagged samples win ties of quality.
    best = min(solutions, key=lambda s: (s.score * (1.0 + len(s.outliers) / len(samples)), s.method))
    return HandEyeResult(tuple(solutions), best.method, len(samples), motion, tuple(failed))


def mount_error(T_co_ca: NDArray[np.float64], T_co_ca_true: NDArray[np.float64]) -> tuple[float, float]:
    """``(rotation_rad, translation_m)`` between an estimated and a true camera mount."""
    return (
        rotation_angle(T_co_ca[:3, :3], T_co_ca_true[:3, :3]),
        float(np.linalg.norm(T_co_ca[:3, 3] - T_co_ca_true[:3, 3])),
    )
