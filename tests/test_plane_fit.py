"""Plane fits to synthetic root point clouds: the paper's SVD fit and the robust estimator."""

from __future__ import annotations

import numpy as np
import pytest

from rog_cell.cell.perception.geometry import PerceptionInputError
from rog_cell.cell.perception.plane_fit import (
    PlaneFit,
    RobustParams,
    TooFewPoints,
    fit_plane,
    fit_plane_robust,
    fit_plane_svd,
    orient_outward,
    weighted_plane,
)
from rog_cell.cell.pose import angle_between


def _basis(n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    a = np.cross(n, [1.0, 0.0, 0.0] if abs(n[0]) < 0.9 else [0.0, 1.0, 0.0])
    a /= np.linalg.norm(a)
    return a, np.cross(n, a)


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v)


def _axis_err_deg(estimate: np.ndarray, truth: np.ndarray) -> float:
    """Angle between two lines (sign ignored), degrees."""
    return float(np.degrees(angle_between(estimate * np.sign(estimate @ truth), truth)))


def _plane_points(
    rng: np.random.Generator, n: np.ndarray, c: np.ndarray, count: int, half: float
) -> np.ndarray:
    a, b = _basis(n)
    uv = rng.uniform(-half, half, (count, 2))
    return c + uv[:, :1] * a + uv[:, 1:] * b


def _cap_points(
    rng: np.random.Generator,
    axis: np.ndarray,
    *,
    radii: tuple[float, float, float],
    center: np.ndarray,
    cap_deg: float,
    count: int,
) -> np.ndarray:
    """Points on an ellipsoid (semi-axes ``radii`` along (a, b, axis)) within ``cap_deg`` of ``axis``."""
    a, b = _basis(axis)
    cos_max = np.cos(np.radians(cap_deg))
    cz = rng.uniform(cos_max, 1.0, count)  # uniform on the spherical cap
    phi = rng.uniform(0.0, 2 * np.pi, count)
    sz = np.sqrt(1.0 - cz * cz)
    local = np.stack([radii[0] * sz * np.cos(phi), radii[1] * sz * np.sin(phi), radii[2] * cz], axis=1)
    return center + local @ np.stack([a, b, axis])


def _ray_noise(rng: np.random.Generator, p: np.ndarray, sigma: float) -> np.ndarray:
    """Displace each point along its camera ray (origin at 0) by N(0, sigma) metres."""
    rays = p / np.linalg.norm(p, axis=1, keepdims=True)
    return p + rays * rng.normal(0.0, sigma, (p.shape[0], 1))


class TestBothExactOnCleanPlanes:
    @pytest.mark.parametrize("seed", range(6))
    def test_recover_normal_and_centroid(self, seed: int) -> None:
        rng = np.random.default_rng(seed)
        n = _unit(rng.normal(size=3))
        c = np.array([0.01, -0.02, 0.25])
        pts = _plane_points(rng, n, c, 400, 0.012)
        for fit in (fit_plane_svd(pts), fit_plane_robust(pts)):
            assert isinstance(fit, PlaneFit)
            assert _axis_err_deg(fit.normal, n) < 1e-6
            assert abs((fit.centroid - c) @ n) < 1e-12
            assert fit.n_points == 400
            assert fit.rms_residual_m < 1e-12
            assert fit.planarity == pytest.approx(1.0, abs=1e-9)
            assert np.linalg.norm(fit.normal) == pytest.approx(1.0)

    def test_svd_is_the_papers_fit(self) -> None:
        rng = np.random.default_rng(7)
        pts = rng.normal(size=(300, 3)) * [0.01, 0.006, 0.001] + [0.0, 0.0, 0.2]
        fit = fit_plane_svd(pts)
        c = pts.mean(axis=0)
        q = pts - c
        _, s, vt = np.linalg.svd(q)
        np.testing.assert_allclose(fit.centroid, c)
        assert _axis_err_deg(fit.normal, vt[2]) < 1e-9
        np.testing.assert_allclose(fit.singular_values, s)
        assert fit.estimator == "svd" and fit.iterations == 0
        # Smallest-variance direction: the covariance's smallest eigenvector.
        w, v = np.linalg.eigh(q.T @ q)
        assert _axis_err_deg(fit.normal, v[:, 0]) < 1e-6
        assert fit.planarity == pytest.approx(1.0 - s[2] / s[1])


class TestCapsWithNoise:
    @pytest.mark.parametrize(
        ("radii", "tilt_deg"),
        [
            ((0.03, 0.03, 0.03), 0.0),
            ((0.03, 0.03, 0.03), 35.0),
            ((0.035, 0.03, 0.025), 20.0),
            ((0.04, 0.04, 0.03), 50.0),
        ],
    )
    def test_spherical_and_ellipsoidal_caps(self, radii: tuple[float, float, float], tilt_deg: float) -> None:
        rng = np.random.default_rng(int(tilt_deg) + 11)
        t = np.radians(tilt_deg)
        axis = np.array([np.sin(t), 0.0, -np.cos(t)])  # faces the camera at origin
        center = np.array([0.0, 0.0, 0.25])
        pts = _cap_points(rng, axis, radii=radii, center=center, cap_deg=18.0, count=800)
        pts = _ray_noise(rng, pts, 0.0004)
        for fit in (fit_plane_svd(pts), fit_plane_robust(pts)):
            assert isinstance(fit, PlaneFit)
            assert _axis_err_deg(fit.normal, axis) < 1.5, fit.estimator
            assert 0.8 < fit.planarity < 1.0

    def test_robust_beats_svd_with_outliers(self) -> None:
        """Flying pixels and background bleeding (points far behind along their rays)."""
        errs: dict[str, list[float]] = {"svd": [], "robust": []}
        for seed in range(10):
            rng = np.random.default_rng(100 + seed)
            t = np.radians(rng.uniform(20.0, 55.0))
            axis = np.array([np.sin(t), 0.0, -np.cos(t)])
            pts = _cap_points(
                rng, axis, radii=(0.03, 0.03, 0.03), center=np.array([0.0, 0.0, 0.25]), cap_deg=18, count=600
            )
            pts = _ray_noise(rng, pts, 0.0003)
            k = 45  # ~7 % outliers on one side, as a bleeding mask edge gives
            side = np.argsort(pts @ np.array([1.0, 0.0, 0.0]))[-k:]
            bad = pts[side].copy()
            bad *= (1.0 + rng.uniform(0.05, 0.3, (k, 1)))[:, :]  # pushed back along the ray by 1-7 cm
            cloud = np.vstack([pts, bad])
            for name, fit in (("svd", fit_plane_svd(cloud)), ("robust", fit_plane_robust(cloud))):
                assert isinstance(fit, PlaneFit)
                errs[name].append(_axis_err_deg(fit.normal, axis))
        assert max(errs["robust"]) < 1.5
        assert np.median(errs["svd"]) > 5.0
        assert all(r < s for r, s in zip(errs["robust"], errs["svd"], strict=True))

    def test_robust_rejects_outliers_into_inliers_mask(self) -> None:
        rng = np.random.default_rng(3)
        n = np.array([0.0, 0.0, -1.0])
        good = _plane_points(rng, n, np.array([0.0, 0.0, 0.2]), 300, 0.01)
        bad = good[:20] * 1.3
        fit = fit_plane_robust(np.vstack([good, bad]))
        assert isinstance(fit, PlaneFit)
        assert fit.n_input == 320
        assert fit.inliers[:300].all() and not fit.inliers[300:].any()
        assert fit.n_points == 300
        assert _axis_err_deg(fit.normal, n) < 1e-6

    def test_irls_improves_on_gate_alone_for_in_gate_outliers(self) -> None:
        """Outliers inside the depth gate but off the plane are left to the Tukey refit."""
        rng = np.random.default_rng(5)
        n = _unit(np.array([0.5, 0.0, -1.0]))
        good = _ray_noise(rng, _plane_points(rng, n, np.array([0.0, 0.0, 0.25]), 500, 0.012), 0.0002)
        off = good[:40] + n * 0.004  # 4 mm off the plane: within the gate of a tilted patch
        cloud = np.vstack([good, off])
        gate_only = fit_plane_robust(cloud, params=RobustParams(iterations=0))
        refit = fit_plane_robust(cloud)
        assert isinstance(gate_only, PlaneFit) and isinstance(refit, PlaneFit)
        assert refit.iterations >= 1
        assert _axis_err_deg(refit.normal, n) < 0.5 * _axis_err_deg(gate_only.normal, n)


class TestOrientation:
    def test_outward_from_body(self) -> None:
        c = np.array([0.0, 0.0, 0.22])
        b = np.array([0.0, 0.01, 0.25])  # body centre behind and below the root
        true = _unit(c - b)
        for sign in (1.0, -1.0):
            n = orient_outward(sign * true, c, b)
            assert n @ (c - b) > 0
            np.testing.assert_allclose(n, true)

    def test_falls_back_to_camera_without_body(self) -> None:
        c = np.array([0.02, 0.0, 0.3])
        for sign in (1.0, -1.0):
            n = orient_outward(sign * np.array([0.0, 0.0, 1.0]), c, None)
            assert n @ (-c) > 0
        # A body centroid in the plane of the root is ambiguous: the camera decides.
        n = orient_outward(np.array([0.0, 0.0, 1.0]), c, c + np.array([0.01, 0.0, 0.0]))
        np.testing.assert_allclose(n, [0.0, 0.0, -1.0])

    def test_outward_even_when_facing_away_from_camera(self) -> None:
        """The body rule wins over the camera: a root seen edge-on keeps its outward sign."""
        c = np.array([0.0, 0.0, 0.3])
        b = np.array([-0.03, 0.0, 0.3 - 0.001])
        n = orient_outward(np.array([-1.0, 0.0, 0.0]), c, b)
        np.testing.assert_allclose(n, [1.0, 0.0, 0.0])


class TestTypedOutcomes:
    def test_too_few_points_input(self) -> None:
        pts = np.random.default_rng(0).normal(size=(20, 3))
        for est in ("svd", "robust"):
            out = fit_plane(pts, estimator=est, min_points=50)
            assert isinstance(out, TooFewPoints)
            assert (out.n_points, out.min_points, out.stage) == (20, 50, "input")

    def test_too_few_after_gate(self) -> None:
        rng = np.random.default_rng(1)
        near = _plane_points(rng, np.array([0.0, 0.0, 1.0]), np.array([0.0, 0.0, 0.2]), 36, 0.01)
        far = _plane_points(rng, np.array([0.0, 0.0, 1.0]), np.array([0.0, 0.0, 0.3]), 14, 0.01)
        far[:, 2] += rng.uniform(0.0, 0.1, 14)  # background bleeding, 10-20 cm behind
        out = fit_plane(np.vstack([near, far]), estimator="robust", min_points=40)
        assert isinstance(out, TooFewPoints)
        assert (out.stage, out.n_points) == ("gate", 36)
        assert isinstance(fit_plane(np.vstack([near, far]), estimator="svd", min_points=40), PlaneFit)

    def test_bad_input_raises_value_error(self) -> None:
        with pytest.raises(PerceptionInputError):
            fit_plane_svd(np.zeros((10, 2)))
        with pytest.raises(ValueError):
            fit_plane_svd(np.full((10, 3), np.nan))
        with pytest.raises(PerceptionInputError):
            fit_plane_svd(np.zeros((2, 3)))
        with pytest.raises(PerceptionInputError, match="estimator"):
            fit_plane(np.zeros((10, 3)), estimator="ransac")  # type: ignore[arg-type]
        with pytest.raises(PerceptionInputError):
            RobustParams(iterations=-1)

    def test_isotropic_blob_has_low_planarity(self) -> None:
        pts = np.random.default_rng(2).normal(size=(2000, 3)) * 0.01 + [0.0, 0.0, 0.3]
        fit = fit_plane_svd(pts)
        assert fit.planarity < 0.15


def test_weighted_plane_matches_svd_and_ignores_zero_weights() -> None:
    rng = np.random.default_rng(7)
    n_true = _unit(np.array([0.2, -0.3, -1.0]))
    pts = _plane_points(rng, n_true, np.array([0.01, 0.0, 0.2]), 300, 0.01)
    c, n, s = weighted_plane(pts, np.ones(len(pts)))
    ref = fit_plane_svd(pts)
    np.testing.assert_allclose(c, ref.centroid, atol=1e-12)
    assert _axis_err_deg(n, ref.normal) < 1e-9 and s.shape == (3,)
    outliers = pts[:30] + 0.01 * n_true  # 1 cm off the plane
    both = np.vstack([pts, outliers])
    w = np.concatenate([np.ones(len(pts)), np.zeros(len(outliers))])
    c2, n2, _ = weighted_plane(both, w)
    np.testing.assert_allclose(c2, ref.centroid, atol=1e-12)
    assert _axis_err_deg(n2, n_true) < 1e-6
    assert _axis_err_deg(weighted_plane(both, np.ones(len(both)))[1], n_true) > 1.0
    for bad in (np.ones(3), -np.ones(len(pts)), np.r_[np.ones(2), np.zeros(len(pts) - 2)]):
        with pytest.raises(PerceptionInputError):
            weighted_plane(pts, bad)


def test_robust_fit_reports_its_weights() -> None:
    rng = np.random.default_rng(8)
    pts = _plane_points(rng, np.array([0.0, 0.0, -1.0]), np.array([0.0, 0.0, 0.2]), 200, 0.01)
    far = pts[:10] + np.array([0.0, 0.0, 0.05])  # outside the depth gate
    fit = fit_plane_robust(np.vstack([pts, far]))
    assert isinstance(fit, PlaneFit) and fit.weights is not None
    assert fit.weights.shape == (210,) and np.all(fit.weights[200:] == 0.0)
    np.testing.assert_array_equal(fit.inliers, fit.weights > 0)
    assert np.all(fit_plane_svd(pts).weights == 1.0)  # type: ignore[union-attr]
