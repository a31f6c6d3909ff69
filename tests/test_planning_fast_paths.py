"""The planner's fast paths give what the straightforward computations give.

Each optimisation behind ``Planner.plan_pick`` (issue 4's planning-time target) is checked here
against a reference computed the plain way: numpy's percentile for the grasp width, explicit box
corners for the table check, a brute-force neighbour count, ``ik_nearest`` for the shared IK
branches, dense sampling and the exact extrema for the ruckig limit check, and plain per-waypoint
IK for whole plans.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from rog_cell.cell.config import CellConfig
from rog_cell.cell.kinematics import (
    fk_flange,
    fk_flange_batch,
    fk_flange_closed_batch,
    ik_branch_of,
    ik_branches,
    ik_nearest,
    ik_nearest_batch,
    ik_nearest_of,
    load_fr5_model,
)
from rog_cell.cell.motion import BoundaryState, PositionLimitError, calculate, ruckig_planner
from rog_cell.cell.planning import PickTarget, Plan, Planner, fit_body, frame_from_z, grasp_candidates
from rog_cell.cell.planning import grasp as grasp_module
from rog_cell.cell.planning.grasp import GraspCheckCache, check_grasp
from rog_cell.cell.pose import PoseError, validate_transform

CFG = CellConfig()


@pytest.fixture(scope="module")
def planner() -> Planner:
    return Planner(load_fr5_model(CFG), CFG, stroke_m=0.05)


def _sphere_target(
    center: tuple[float, float, float], radius: float, tilt_deg: float, azimuth_deg: float, seed: int = 0
) -> PickTarget:
    t, a = math.radians(tilt_deg), math.radians(azimuth_deg)
    n = np.array([math.sin(t) * math.cos(a), math.sin(t) * math.sin(a), math.cos(t)])
    rng = np.random.default_rng(seed)
    d = rng.normal(size=(900, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    d = d[d[:, 2] > -0.2]
    b = np.asarray(center)
    return PickTarget("tomato", b + radius * n, n, b + radius * d, np.zeros((0, 3)))


# --------------------------------------------------------------------------- grasp checks


@pytest.mark.parametrize("n", [1, 2, 3, 7, 100, 557, 600, 1001])
def test_robust_extent_is_numpys_percentile_spread(n: int) -> None:
    rng = np.random.default_rng(n)
    for _ in range(20):
        x = rng.normal(scale=0.02, size=n)
        assert grasp_module._robust_extent(x) == float(np.ptp(np.percentile(x, [1.0, 99.0])))
    x[n // 2] = np.nan
    assert math.isnan(grasp_module._robust_extent(x))
    assert grasp_module._robust_extent(np.zeros(0)) == 0.0


def _corner_lowest(T: np.ndarray, centre: np.ndarray, half: np.ndarray) -> float:
    signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=float)
    return float(((centre + signs * half) @ T[:3, :3].T + T[:3, 3])[:, 2].min())


def test_finger_lowest_z_is_the_lowest_box_corner() -> None:
    rng = np.random.default_rng(3)
    fingers = CFG.planning.fingers
    for _ in range(200):
        q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
        T = np.eye(4)
        T[:3, :3] = q * np.sign(np.linalg.det(q))
        T[:3, 3] = rng.uniform(-0.5, 0.5, 3)
        opening = float(rng.uniform(0.0, 0.05))
        plus, minus = grasp_module._fingers_lowest_z(T, opening, fingers)
        (c_plus, h), (c_minus, _) = grasp_module._finger_boxes(opening, fingers)
        assert plus == pytest.approx(_corner_lowest(T, c_plus, h), abs=1e-12)
        assert minus == pytest.approx(_corner_lowest(T, c_minus, h), abs=1e-12)


def _brute_force_neighbours(candidate, target, opening: float) -> list[int]:  # type: ignore[no-untyped-def]
    """Neighbour points in each finger box (+x_g first), every point tested (the reference)."""
    T = candidate.T_base_g
    local = (target.obstacle_points_base - T[:3, 3]) @ T[:3, :3]
    boxes = grasp_module._finger_boxes(opening, CFG.planning.fingers, back_m=CFG.planning.approach_distance_m)
    margin = grasp_module._NEIGHBOUR_MARGIN_M
    return [int(np.count_nonzero(np.all(np.abs(local - c) <= h + margin, axis=1))) for c, h in boxes]


def test_neighbour_check_agrees_with_testing_every_point() -> None:
    """The slab pre-filter keeps every point that can be in a finger box: same verdicts, same counts;
    and the check cache (finger swaps share their counts) changes neither."""
    rng = np.random.default_rng(5)
    planning = CFG.planning
    profile = planning.profiles["tomato"]
    verdicts = set()
    for k in range(12):
        base = _sphere_target((0.42, 0.02, 0.022), 0.022, 40.0 + 4 * k, 30.0 * k, seed=k)
        body = fit_body(base.body_points_base)
        # Neighbour clusters around the produce: some candidates' fingers sweep through one.
        spots = rng.normal(size=(4, 3))
        spots *= rng.uniform(0.035, 0.09, (4, 1)) / np.linalg.norm(spots, axis=1, keepdims=True)
        cloud = body.center_base + np.repeat(spots, 500, axis=0) + rng.normal(scale=0.008, size=(2000, 3))
        target = replace(base, obstacle_points_base=cloud[cloud[:, 2] > 0.006])
        cache = GraspCheckCache()
        for c in grasp_candidates(target, body, profile, planning, 0.05):
            check = check_grasp(c, target, body, profile, planning, 0.05)
            cached = check_grasp(c, target, body, profile, planning, 0.05, cache=cache)
            assert (cached.ok, cached.reason, cached.detail) == (check.ok, check.reason, check.detail)
            assert cached.width_m == pytest.approx(check.width_m, abs=1e-12)  # one width per axis line
            if check.reason not in (None, "neighbour_in_fingers"):
                continue
            opening = min(0.05, check.width_m + planning.fingers.preshape_margin_m)
            counts = _brute_force_neighbours(c, target, opening)
            over = [n for n in counts if n > 3]
            assert (check.reason == "neighbour_in_fingers") == bool(over)
            if over:  # the first box over the threshold is reported, with its count
                assert check.detail.startswith(f"{over[0]} points")
            verdicts.add(check.ok)
    assert verdicts == {True, False}  # both outcomes were exercised


def test_frame_from_z_matches_the_vector_formula() -> None:
    rng = np.random.default_rng(11)
    for _ in range(200):
        z, x = rng.normal(size=3), rng.normal(size=3)
        zz = z / np.linalg.norm(z)
        xx = x - (x @ zz) * zz
        xx /= np.linalg.norm(xx)
        reference = np.column_stack([xx, np.cross(zz, xx), zz])
        np.testing.assert_allclose(frame_from_z(z, x), reference, atol=1e-14)
    with pytest.raises(ValueError, match="parallel"):
        frame_from_z([0.0, 0.0, 1.0], [0.0, 0.0, 2.0])


def test_validate_transform_rejects_what_numpy_checks_reject() -> None:
    rng = np.random.default_rng(2)
    for scale in (1e-8, 1e-7, 2e-6, 1e-3):
        T = np.eye(4)
        T[:3, :3] += rng.normal(scale=scale, size=(3, 3))
        R = T[:3, :3]
        bad = float(np.max(np.abs(R.T @ R - np.eye(3)))) > 1e-6 or abs(np.linalg.det(R) - 1.0) > 1e-6
        if bad:
            with pytest.raises(PoseError):
                validate_transform(T)
        else:
            validate_transform(T)
    mirrored = np.diag([1.0, 1.0, -1.0, 1.0])
    with pytest.raises(PoseError, match="proper rotation"):
        validate_transform(mirrored)
    bottom = np.eye(4)
    bottom[3, 0] = 1e-6
    with pytest.raises(PoseError, match="last row"):
        validate_transform(bottom)


def test_side_rotation_is_the_rodrigues_matrix_rotation() -> None:
    """The scalar side-grasp frame: approach = d0 rolled about n by the matrix exponential."""
    rng = np.random.default_rng(13)
    for _ in range(50):
        n = rng.normal(size=3)
        n /= np.linalg.norm(n)
        d0 = np.cross(n, rng.normal(size=3))
        d0 /= np.linalg.norm(d0)
        roll = float(rng.uniform(-90.0, 90.0))
        flip = float(rng.choice([1.0, -1.0]))
        R = grasp_module._side_rotation(n, d0, roll, flip)
        K = np.array([[0.0, -n[2], n[1]], [n[2], 0.0, -n[0]], [-n[1], n[0], 0.0]])
        a = math.radians(roll)
        z = (np.eye(3) + math.sin(a) * K + (1.0 - math.cos(a)) * (K @ K)) @ d0
        np.testing.assert_allclose(R[:, 2], z, atol=1e-12)
        x = np.cross(z, n)
        np.testing.assert_allclose(R[:, 0], flip * x / np.linalg.norm(x), atol=1e-12)
        np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)


# --------------------------------------------------------------------------- IK branches


def test_ik_nearest_of_shared_branches_is_ik_nearest() -> None:
    model = load_fr5_model(CFG)
    rng = np.random.default_rng(8)
    for k in range(150):
        q = rng.uniform(model.lower, model.upper) * 0.8
        if k % 10 == 0:
            q[4] = 0.0  # the wrist singularity: q6 follows the reference
        T = fk_flange(model, q)
        branches = ik_branches(model, T)
        for _ in range(3):
            ref = np.clip(q + rng.normal(scale=0.8, size=6), model.lower, model.upper)
            a = ik_nearest(model, T, ref)
            b = ik_nearest_of(model, branches, ref)
            assert (a.ok, a.reason, a.branch, a.n_solutions, a.n_branches) == (
                b.ok,
                b.reason,
                b.branch,
                b.n_solutions,
                b.n_branches,
            )
            if a.ok:
                assert np.array_equal(a.q, b.q) and a.distance == b.distance
    far = np.eye(4)
    far[:3, 3] = [3.0, 0.0, 0.0]
    assert not ik_nearest_of(model, ik_branches(model, far), np.zeros(6)).ok


def test_ik_nearest_batch_is_ik_nearest_per_pose() -> None:
    """Every pose the batch decides gets ``ik_nearest``'s answer (branch preference included):
    reachable, unreachable, out-of-limit and near-singular poses alike; singular ones are left
    to the scalar solver."""
    model = load_fr5_model(CFG)
    rng = np.random.default_rng(9)
    q = rng.uniform(model.lower, model.upper, size=(400, 6))
    q[::25, 4] = 0.0  # the wrist singularity: the scalar solver's call (q6 follows the reference)
    q[1::25, 4] = 1e-9  # next to it, still decided
    T = np.array([fk_flange(model, qk) for qk in q])
    T[::40, :3, 3] *= 2.5  # out of reach
    undecided = 0
    for branch in (None, 0, 3, 6):
        ref = rng.uniform(model.lower, model.upper)
        batch = ik_nearest_batch(model, T, ref, branch=branch)
        for i in range(T.shape[0]):
            r = ik_nearest(model, T[i], ref, branch=branch)
            if not batch.decided[i]:
                undecided += 1
                continue
            assert bool(batch.ok[i]) == r.ok
            if r.ok:
                assert batch.branch[i] == r.branch
                np.testing.assert_allclose(batch.q[i], r.q, atol=1e-9)
    assert 0 < undecided <= 4 * 20
    with pytest.raises(PoseError):
        ik_nearest_batch(model, np.full((2, 4, 4), np.nan), np.zeros(6))
    with pytest.raises(PoseError):
        ik_nearest_batch(model, np.stack([np.diag([1.0, 1.0, -1.0, 1.0])]), np.zeros(6))


def test_ik_branch_of_is_the_branch_ik_nearest_reports() -> None:
    model = load_fr5_model(CFG)
    rng = np.random.default_rng(10)
    for q in rng.uniform(model.lower, model.upper, size=(500, 6)):
        r = ik_nearest(model, fk_flange(model, q), q)
        assert r.ok and np.abs(r.q - q).max() < 1e-6
        assert ik_branch_of(model, q) == r.branch
    q = np.array([0.3, -1.2, 1.5, -1.9, 0.0, 0.4])  # sin q5 = 0: the wrist singularity
    assert ik_branch_of(model, q) is None


# --------------------------------------------------------------------------- ruckig limit check


def _random_segment(rng: np.random.Generator, n: int) -> tuple[BoundaryState, BoundaryState]:
    start = BoundaryState(rng.uniform(-1, 1, n), rng.uniform(-3, 3, n) * rng.integers(0, 2))
    target = BoundaryState(rng.uniform(-1, 1, n), rng.uniform(-1, 1, n) * rng.integers(0, 2))
    return start, target


def test_position_limit_check_is_the_exact_extrema_check() -> None:
    """Whatever shortcut proves a segment inside, the verdict is the exact extrema's verdict."""
    rng = np.random.default_rng(21)
    kept = raised = 0
    for _ in range(300):
        start, target = _random_segment(rng, 3)
        limits = {"max_velocity": 3.2, "max_acceleration": 12.0, "max_jerk": 90.0}
        seg = calculate(start, target, **limits)
        lower = np.minimum(start.position, target.position) - rng.uniform(0.0, 0.4, 3)
        upper = np.maximum(start.position, target.position) + rng.uniform(0.0, 0.4, 3)
        exact_inside = bool(
            np.all(seg.position_min >= lower - ruckig_planner.POSITION_LIMIT_TOL)
            and np.all(seg.position_max <= upper + ruckig_planner.POSITION_LIMIT_TOL)
        )
        if ruckig_planner._inside_by_bound(seg._trajectory, lower.tolist(), upper.tolist()):
            assert exact_inside  # the bound never passes what the exact check refuses
        try:
            calculate(start, target, position_lower=lower, position_upper=upper, **limits)
        except PositionLimitError:
            assert not exact_inside
            raised += 1
        else:
            assert exact_inside
            kept += 1
    assert kept > 20 and raised > 20


def test_segment_sample_is_at_time_per_sample() -> None:
    rng = np.random.default_rng(4)
    for _ in range(20):
        start, target = _random_segment(rng, 6)
        seg = calculate(start, target, max_velocity=3.2, max_acceleration=12.0, max_jerk=90.0)
        times = np.concatenate([[-0.1, 0.0], np.linspace(0.0, seg.duration + 0.2, 57)])
        q, qd, qdd = seg.sample(times)
        for k, t in enumerate(times):
            p, v, a = seg.at_time(float(t))
            assert np.array_equal(q[k], p) and np.array_equal(qd[k], v) and np.array_equal(qdd[k], a)


def test_segment_positions_are_the_sampled_positions() -> None:
    """The array evaluation of the phases gives ruckig's ``at_time`` positions, bit for bit (a
    resting DoF, a start velocity and the brake pre-phase included)."""
    rng = np.random.default_rng(5)
    braked = 0
    for n in range(60):
        start, target = _random_segment(rng, 1 + n % 3)
        if n % 5 == 0:  # a start faster than the limit: ruckig brakes first
            start = BoundaryState(start.position, np.full(start.dofs, 4.0))
        if n % 7 == 0:  # one DoF already at its goal, at rest
            pos = target.position.copy()
            pos[0] = start.position[0]
            start = BoundaryState(start.position)
            target = BoundaryState(pos)
        seg = calculate(start, target, max_velocity=3.2, max_acceleration=12.0, max_jerk=90.0)
        braked += any(p.brake.duration > 0.0 for p in seg._trajectory.profiles[0])
        times = np.concatenate([[-0.1, 0.0], np.linspace(0.0, seg.duration + 0.2, 61)])
        assert np.array_equal(seg.positions(times), seg.sample(times)[0])
    assert braked > 0


# --------------------------------------------------------------------------- whole plans


@pytest.mark.parametrize(
    ("tilt_deg", "azimuth_deg"), [(35.0, 0.0), (50.0, 120.0), (70.0, 250.0), (60.0, 300.0)]
)
def test_plan_waypoints_are_plain_ik_of_their_frames(
    planner: Planner, tilt_deg: float, azimuth_deg: float
) -> None:
    """Every waypoint's joints are ``ik_nearest`` of its flange pose from the documented reference."""
    target = _sphere_target((0.42, 0.03, 0.022), 0.022, tilt_deg, azimuth_deg)
    plan = planner.plan_pick(target, "h1", CFG.planning.holders["h1"])
    assert isinstance(plan, Plan), getattr(plan, "detail", "")
    model = planner.model
    wp = plan.waypoints
    chain = [("wp1", wp["wp0"].q), ("wp2", wp["wp1"].q), ("wp3", wp["wp1"].q), ("wp4", wp["wp3"].q)]
    chain.append(("wp5", wp["wp4"].q))
    for name, q_ref in chain:
        # The flange pose solved is the TCP pose moved to the flange (wp5: eq. 3, the same pose).
        np.testing.assert_allclose(wp[name].T_base_co, wp[name].T_base_g @ model.T_g_co, atol=1e-12)
        reference = ik_nearest(model, wp[name].T_base_co, q_ref)
        assert reference.ok and np.array_equal(reference.q, wp[name].q), name
    # The straight descent's samples stay on the line (checked by FK at every sample).
    descend = plan.segment("descend")
    q = descend.motion.sample(125.0).q
    p = np.array([(fk_flange(model, row) @ model.T_co_g)[:3, 3] for row in q])
    a, b = wp["wp1"].T_base_g[:3, 3], wp["wp2"].T_base_g[:3, 3]
    u = (b - a) / np.linalg.norm(b - a)
    off = p - a
    assert np.max(np.linalg.norm(off - np.outer(off @ u, u), axis=1)) <= CFG.motion.line_tolerance_m


def test_a_target_that_carries_its_body_fit_plans_the_same(planner: Planner) -> None:
    """The pick runner fits the body when it builds the target; the plan is the one the planner
    makes fitting it itself."""
    target = _sphere_target((0.42, 0.03, 0.022), 0.022, 50.0, 120.0)
    fitted = replace(target, body=fit_body(target.body_points_base))
    a = planner.plan_pick(target, "h1", CFG.planning.holders["h1"])
    b = planner.plan_pick(fitted, "h1", CFG.planning.holders["h1"])
    assert isinstance(a, Plan) and isinstance(b, Plan)
    assert np.array_equal(a.body.center_base, b.body.center_base) and a.body.radius_m == b.body.radius_m
    assert a.grasp.label == b.grasp.label and a.place_yaw_deg == b.place_yaw_deg
    for name in a.waypoints:
        assert np.array_equal(a.waypoints[name].q, b.waypoints[name].q)


def test_closed_form_batch_fk_is_the_dh_product_and_the_scalar_fk() -> None:
    model = load_fr5_model(CFG)
    Q = np.random.default_rng(12).uniform(model.lower, model.upper, size=(300, 6))
    closed = fk_flange_closed_batch(model, Q)
    np.testing.assert_allclose(closed, fk_flange_batch(model, Q), atol=1e-12)
    for q, T in zip(Q[:50], closed[:50], strict=True):
        np.testing.assert_allclose(T, fk_flange(model, q), atol=1e-15)
    with pytest.raises(ValueError, match="NaN"):
        fk_flange_closed_batch(model, np.full((2, 6), np.nan))


def test_frame_from_z_refuses_a_zero_axis() -> None:
    with pytest.raises(ValueError, match="non-zero"):
        frame_from_z([0.0, 0.0, 0.0], [1.0, 0.0, 0.0])
