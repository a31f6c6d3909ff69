"""The body's shape as a prior on the root direction.

Tomatoes and onions are close to spheres, and their root sits on the axis through the body's
centre. A least-squares sphere through the visible body points gives that centre with the whole
body's points behind it; the direction from it to the root centroid is an estimate of the root
normal that does not depend on the root patch's few, noisy points. :func:`fuse_root_normal`
combines it with the root-plane normal by inverse variance: the plane's variance comes from its
own residuals and extent (``σ_r² / (N λ_mid)``), the prior's is configured
(``perception.body_prior_sigma_deg``). Far, small or noisy root patches lean on the body; large,
clean ones on the plane.

The sphere also gives each root point its surface normal, hence the surface area one camera pixel
covers there (:func:`surface_area_weights`). A camera samples the part of a curved root that faces
it more densely than the part that turns away, so an unweighted fit leans toward the camera (about
1° at a 30° view for a tomato calyx); weighting by area makes the fit describe the root's surface,
as the ground truth does (the area-weighted calyx centroid, the pole axis).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..errors import CellError

__all__ = [
    "BodyEstimate",
    "BodyFitError",
    "fit_body",
    "fit_body_trimmed",
    "exact_median",
    "surface_area_weights",
    "plane_normal_variance",
    "fuse_root_normal",
]


class BodyFitError(CellError, ValueError):
    """Too few or degenerate body points for a sphere fit."""


@dataclass(frozen=True, slots=True)
class BodyEstimate:
    """Sphere fit to the visible body points: centre (3,) and radius, m (frame of the points)."""

    center_base: NDArray[np.float64]
    radius_m: float
    rms_m: float


def fit_body(points: ArrayLike) -> BodyEstimate:
    """Least-squares sphere through the body points (algebraic fit, then the geometric radius).

    Solves ``|p|² = 2 p·o + (r² − |o|²)`` for the centre ``o`` in the least-squares sense. The
    field is named ``center_base`` as the planner uses base-frame points; it is in whatever frame
    the points are.

    Raises:
        BodyFitError: fewer than 10 finite points, or a degenerate (planar) set.
    """
    return _estimate(*_sphere(_body_points(points)))


def fit_body_trimmed(
    points: ArrayLike, *, sigmas: float = 2.5, rounds: int = 8, settled_m: float = 5e-5
) -> BodyEstimate:
    """:func:`fit_body`, refitted without the points far off the sphere.

    A depth camera smears the silhouette: pixels on the mask edge get depths between the body and
    what is behind it (flying pixels), well outside the body's surface; left in, they pull the
    centre away from the camera by millimetres. Points whose distance from the fitted sphere's
    surface exceeds ``sigmas`` robust (MAD) standard deviations are dropped and the sphere
    refitted, until no point is dropped, the centre moves less than ``settled_m`` (m) in a round,
    ``rounds`` refits were made, or fewer than half of the points would remain.

    Raises:
        BodyFitError: fewer than 10 finite points, or a degenerate (planar) set.
    """
    P = _body_points(points)
    least = max(10, P.shape[0] // 2)
    center, radius, dist = _sphere(P)
    for _ in range(rounds):
        resid = dist - radius
        mad = exact_median(np.abs(resid - exact_median(resid)))
        keep = np.abs(resid) <= sigmas * 1.4826 * mad + 1e-6
        n_keep = int(np.count_nonzero(keep))
        if n_keep == P.shape[0] or n_keep < least:
            break
        P = P[keep]
        previous = center.tolist()
        center, radius, dist = _sphere(P)
        if math.dist(center.tolist(), previous) < settled_m:
            break
    return _estimate(center, radius, dist)


def exact_median(x: NDArray[np.generic]) -> float:
    """``np.median`` of a non-empty 1-D array without NaN (the same value), without its generic
    overhead. Integer arrays (depth images) give the float median, as numpy does."""
    n = x.shape[0]
    k = n // 2
    if n % 2:
        return float(np.partition(x, k)[k])
    part = np.partition(x, (k - 1, k))
    return (float(part[k - 1]) + float(part[k])) / 2.0


def _body_points(points: ArrayLike) -> NDArray[np.float64]:
    """The finite points as (N, 3) float64 (``points`` itself when all are finite).

    Raises:
        BodyFitError: fewer than 10 finite points.
    """
    P = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    finite = np.isfinite(P)
    if not finite.all():
        P = P[finite[:, 0] & finite[:, 1] & finite[:, 2]]
    if P.shape[0] < 10:
        raise BodyFitError(f"body fit needs at least 10 points, got {P.shape[0]}")
    return P


def _sphere(P: NDArray[np.float64]) -> tuple[NDArray[np.float64], float, NDArray[np.float64]]:
    """The algebraic sphere fit of finite points ``P`` (N ≥ 10): centre (3,), radius and each
    point's distance from the centre (N,).

    With centred points ``q`` the normal equations of ``|q|² = 2 q·x + k`` split: ``x`` solves
    ``(qᵀq) x = ½ qᵀ|q|²`` (3×3, solved in closed form: the matrix is symmetric) and ``k`` is the
    mean of ``|q|²`` (not needed: the radius is the mean distance from the centre). (Nearly)
    coplanar points make ``qᵀq`` singular or give an absurd radius; both are refused.
    """
    n = P.shape[0]
    mean = (np.ones(n) @ P) / n  # a BLAS dot: numpy's axis-0 sum of (N, 3) is several times slower
    Q = P - mean
    b = np.einsum("ij,ij->i", Q, Q)
    (m00, m01, m02), (_, m11, m12), (_, _, m22) = (Q.T @ Q).tolist()
    r0, r1, r2 = (Q.T @ b).tolist()
    # The adjugate of the symmetric matrix, and its determinant.
    a00 = m11 * m22 - m12 * m12
    a01 = m02 * m12 - m01 * m22
    a02 = m01 * m12 - m02 * m11
    det = m00 * a00 + m01 * a01 + m02 * a02
    if not 0.0 < det < math.inf:
        raise BodyFitError("body points are degenerate (no sphere fits them)")
    a11 = m00 * m22 - m02 * m02
    a12 = m01 * m02 - m00 * m12
    a22 = m00 * m11 - m01 * m01
    half = 0.5 / det
    center = mean + np.array(
        [
            (a00 * r0 + a01 * r1 + a02 * r2) * half,
            (a01 * r0 + a11 * r1 + a12 * r2) * half,
            (a02 * r0 + a12 * r1 + a22 * r2) * half,
        ]
    )
    d = P - center
    dist = np.sqrt(np.einsum("ij,ij->i", d, d))
    radius = float(dist.sum()) / n
    if not np.isfinite(radius) or radius <= 0.0 or radius > 1.0:
        raise BodyFitError("body points are degenerate (no sphere fits them)")
    return center, radius, dist


def _estimate(center: NDArray[np.float64], radius: float, dist: NDArray[np.float64]) -> BodyEstimate:
    """The :class:`BodyEstimate` of a fit: its rms is that of the distances about the radius."""
    r = dist - radius
    rms = math.sqrt(float(np.dot(r, r)) / r.shape[0])
    return BodyEstimate(center_base=center, radius_m=radius, rms_m=rms)


def surface_area_weights(
    points_ca: NDArray[np.float64], body_center_ca: NDArray[np.float64], *, min_cos: float = 0.4
) -> NDArray[np.float64]:
    """Relative surface area each camera pixel's point stands for: ``|p|² / max(|cos i|, min_cos)``.

    Args:
        points_ca: (N, 3) points in the camera frame ``ca`` (camera centre at the origin), metres.
        body_center_ca: (3,) sphere centre of the body in ``ca``; the surface normal at ``p`` is
            taken along ``p − centre``.
        min_cos: floor on ``|cos i|``, ``i`` the angle between the viewing ray and the normal.

    Returns:
        (N,) positive weights with mean 1 (a pixel's footprint grows with ``z²`` and with
        ``1 / cos i``).
    """
    P = np.asarray(points_ca, dtype=np.float64).reshape(-1, 3)
    if P.shape[0] == 0:
        return np.zeros(0)
    r2 = np.einsum("ij,ij->i", P, P)
    radial = P - np.asarray(body_center_ca, dtype=np.float64)
    norm = np.sqrt(np.einsum("ij,ij->i", radial, radial) * r2)
    cos_i = np.abs(np.einsum("ij,ij->i", radial, P)) / np.maximum(norm, 1e-12)
    w = r2 / np.maximum(cos_i, min_cos)
    return w / w.mean()


def plane_normal_variance(
    points: NDArray[np.float64], centroid: NDArray[np.float64], normal: NDArray[np.float64], sigma_mid: float
) -> float:
    """Variance (rad²) of a fitted plane's normal: ``σ_r² / (N · λ_mid)``.

    ``σ_r`` is the robust (MAD) spread of the point-to-plane residuals, ``λ_mid = σ_mid² / N`` the
    in-plane variance along the plane's narrower axis (``σ_mid`` its middle singular value).
    """
    n = points.shape[0]
    if n < 3 or sigma_mid <= 0.0:
        return math.inf
    r = (points - centroid) @ normal
    sigma_r = 1.4826 * float(np.median(np.abs(r - np.median(r)))) + 1e-6
    lam_mid = sigma_mid * sigma_mid / n
    return sigma_r * sigma_r / (n * lam_mid)


def fuse_root_normal(
    n_plane: NDArray[np.float64],
    var_plane: float,
    centroid: NDArray[np.float64],
    body_center: NDArray[np.float64],
    sigma_prior_rad: float,
) -> tuple[NDArray[np.float64], float]:
    """Inverse-variance fusion of the plane normal with the body-centre → root direction.

    Both inputs must point outward. Returns the fused unit normal and the weight (0..1) the
    body prior received.
    """
    d = centroid - body_center
    norm = float(np.linalg.norm(d))
    if norm < 1e-6 or sigma_prior_rad <= 0.0 or not math.isfinite(var_plane):
        return n_plane, 0.0
    d = d / norm
    w_plane = 1.0 / max(var_plane, 1e-12)
    w_prior = 1.0 / (sigma_prior_rad * sigma_prior_rad)
    fused = w_plane * n_plane + w_prior * d
    fused /= np.linalg.norm(fused)
    return fused, w_prior / (w_plane + w_prior)
