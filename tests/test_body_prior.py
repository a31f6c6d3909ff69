"""The body-shape prior on the root normal: sphere fit, plane-normal variance, fusion."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rog_cell.cell.perception.body_prior import (
    BodyFitError,
    fit_body,
    fit_body_trimmed,
    fuse_root_normal,
    plane_normal_variance,
    surface_area_weights,
)
from rog_cell.cell.pose import angle_between


def test_sphere_fit_from_a_noisy_cap() -> None:
    rng = np.random.default_rng(0)
    d = rng.normal(size=(2000, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    d = d[d[:, 2] < -0.3]  # the part facing a camera looking along +z
    pts = np.array([0.01, -0.02, 0.25]) + 0.022 * d + rng.normal(scale=0.0003, size=d.shape)
    body = fit_body(pts)
    assert np.linalg.norm(body.center_base - [0.01, -0.02, 0.25]) < 0.001
    assert body.radius_m == pytest.approx(0.022, abs=0.0005)
    with pytest.raises(BodyFitError):
        fit_body(pts[:5])


def test_plane_variance_shrinks_with_more_points_and_grows_with_noise() -> None:
    rng = np.random.default_rng(1)

    def var(n: int, noise: float) -> float:
        xy = rng.uniform(-0.01, 0.01, size=(n, 2))
        pts = np.column_stack([xy, rng.normal(scale=noise, size=n)])
        s = np.linalg.svd(pts - pts.mean(0), compute_uv=False)
        return plane_normal_variance(pts, pts.mean(0), np.array([0.0, 0.0, 1.0]), float(s[1]))

    assert var(1000, 0.0005) < var(100, 0.0005) < var(100, 0.002)
    # σ_r / (extent·√N): 0.5 mm over a ±10 mm patch (σ_xy = 5.8 mm), 100 points → ~0.0086 rad
    assert math.sqrt(var(100, 0.0005)) == pytest.approx(0.0005 / (0.02 / math.sqrt(12) * 10), rel=0.3)


def test_fusion_weights_by_inverse_variance() -> None:
    c = np.array([0.0, 0.0, 0.2])
    n_plane = np.array([0.0, math.sin(0.1), -math.cos(0.1)])  # 0.1 rad off the true -z
    body_centre = c + np.array([0.0, 0.0, 0.03])  # the prior says exactly -z
    same, w = fuse_root_normal(n_plane, 0.01**2, c, body_centre, 0.01)
    assert w == pytest.approx(0.5)
    assert angle_between(same, [0, 0, -1]) == pytest.approx(0.05, abs=1e-3)
    trusted, w = fuse_root_normal(n_plane, 1e-8, c, body_centre, 0.01)
    assert w < 0.01 and angle_between(trusted, n_plane) < 1e-3
    off, w = fuse_root_normal(n_plane, 0.01**2, c, body_centre, 0.0)
    assert w == 0.0 and np.array_equal(off, n_plane)


def test_surface_area_weights_follow_range_and_incidence() -> None:
    centre = np.array([0.0, 0.0, 0.3])
    facing = centre + np.array([0.0, 0.0, -0.02])  # seen head-on: cos i = 1
    tilted = centre + 0.02 * np.array([np.sin(1.0), 0.0, -np.cos(1.0)])  # normal 1 rad off the ray
    grazing = centre + np.array([0.02, 0.0, 0.0])  # seen edge-on: floored
    pts = np.stack([facing, tilted, grazing])
    w = surface_area_weights(pts, centre, min_cos=0.4)
    assert w.mean() == pytest.approx(1.0)
    raw = np.einsum("ij,ij->i", pts, pts)
    ray = tilted / np.linalg.norm(tilted)
    cos_t = abs(float(ray @ (tilted - centre))) / 0.02
    expected = raw / np.array([1.0, max(cos_t, 0.4), 0.4])
    np.testing.assert_allclose(w, expected / expected.mean(), rtol=1e-9)
    assert w[2] > w[1] > w[0]
    assert surface_area_weights(np.zeros((0, 3)), centre).shape == (0,)


def test_sphere_fit_matches_the_full_least_squares_solution() -> None:
    rng = np.random.default_rng(3)
    pts = rng.normal(size=(300, 3)) * [0.02, 0.03, 0.01] + [0.1, -0.2, 0.5]
    body = fit_body(pts)
    A = np.hstack([2.0 * pts, np.ones((len(pts), 1))])
    sol, *_ = np.linalg.lstsq(A, (pts**2).sum(axis=1), rcond=None)
    np.testing.assert_allclose(body.center_base, sol[:3], atol=1e-9)
    with pytest.raises(BodyFitError):
        fit_body(np.column_stack([rng.uniform(size=(50, 2)), np.zeros(50)]))  # coplanar


def test_trimmed_sphere_fit_ignores_points_behind_the_silhouette() -> None:
    rng = np.random.default_rng(4)
    d = rng.normal(size=(1500, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    d = d[d[:, 2] < -0.2]
    centre = np.array([0.0, 0.01, 0.3])
    pts = centre + 0.02 * d + rng.normal(scale=0.0002, size=d.shape)
    rim = pts[np.abs(d[:, 2]) < 0.35][:80]
    flying = rim + np.array([0.0, 0.0, 1.0]) * rng.uniform(0.005, 0.03, size=(len(rim), 1))
    noisy = np.vstack([pts, flying])
    plain, trimmed = fit_body(noisy), fit_body_trimmed(noisy)
    assert np.linalg.norm(plain.center_base - centre) > 0.001
    assert np.linalg.norm(trimmed.center_base - centre) < 0.0003
    clean = fit_body_trimmed(pts)
    assert np.linalg.norm(clean.center_base - centre) < 0.0003
    with pytest.raises(BodyFitError):
        fit_body_trimmed(pts[:5])


@pytest.mark.parametrize("n", [1, 2, 3, 10, 11, 600, 601])
def test_median_helper_is_numpys_median(n: int) -> None:
    from rog_cell.cell.perception import body_prior

    rng = np.random.default_rng(n)
    depth = rng.integers(30000, 65535, size=n).astype(np.uint16)  # the sum of two overflows uint16
    for x in (rng.normal(size=n), rng.integers(0, 3, size=n).astype(np.float64), depth):  # ties too
        assert body_prior.exact_median(x) == float(np.median(x))
