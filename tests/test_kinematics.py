"""FR5 kinematics: URDF facts, FK agreement, closed-form IK round trips and edge cases, CLIK."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

from rog_cell.cell.config import CellConfig, KinematicsConfig, PoseConfig
from rog_cell.cell.kinematics import (
    ClikResult,
    Fr5Model,
    IkResult,
    JointVectorError,
    ModelError,
    build_fr5_model,
    clik,
    fk_flange,
    fk_flange_batch,
    fk_flange_pin,
    fk_tcp,
    ik_all,
    ik_all_tcp,
    ik_nearest,
    ik_nearest_tcp,
    jacobian_flange,
    joint_distance,
    load_fr5_model,
    make_data,
)
from rog_cell.cell.pose import PoseError, quat_to_matrix, rotation_angle, wire_to_transform
from rog_cell.config import CONFIG_DIR

URDF = CONFIG_DIR / "fr5.urdf"


@pytest.fixture(scope="module")
def model() -> Fr5Model:
    # The model is immutable (shared safely); scratch data is made per test.
    return load_fr5_model()


def random_q(model: Fr5Model, rng: np.random.Generator, n: int) -> np.ndarray:
    return rng.uniform(model.lower, model.upper, size=(n, 6))


def pose_errors(T_a: np.ndarray, T_b: np.ndarray) -> tuple[float, float]:
    """(position error m, rotation error rad) between two poses."""
    return float(np.linalg.norm(T_a[:3, 3] - T_b[:3, 3])), rotation_angle(T_a[:3, :3], T_b[:3, :3])


def batch_pose_errors(T_a: np.ndarray, T_b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-row position (m) and rotation (rad) errors of two (N, 4, 4) stacks."""
    dp = np.linalg.norm(T_a[:, :3, 3] - T_b[:, :3, 3], axis=1)
    S = np.einsum("nji,njk->nik", T_a[:, :3, :3], T_b[:, :3, :3])
    c = (np.trace(S, axis1=1, axis2=2) - 1.0) / 2.0
    s = 0.5 * np.linalg.norm(
        np.stack([S[:, 2, 1] - S[:, 1, 2], S[:, 0, 2] - S[:, 2, 0], S[:, 1, 0] - S[:, 0, 1]], axis=1), axis=1
    )
    return dp, np.arctan2(s, c)


def wrap(a: np.ndarray) -> np.ndarray:
    return (a + np.pi) % (2 * np.pi) - np.pi


# --------------------------------------------------------------------------------------------
# The URDF and the model
# --------------------------------------------------------------------------------------------


class TestUrdfMatchesVendorFacts:
    def test_joint_limits_velocities_and_efforts(self, model: Fr5Model) -> None:
        # fairino.md §2.1 (vendor fairino5_v6 description), in degrees.
        lower_deg = [-175, -265, -162, -265, -175, -175]
        upper_deg = [175, 85, 162, 85, 175, 175]
        assert np.allclose(np.degrees(model.lower), lower_deg, atol=1e-9)
        assert np.allclose(np.degrees(model.upper), upper_deg, atol=1e-9)
        # the vendor's 4-decimal radian values agree to their rounding
        assert np.allclose(model.lower, [-3.0543, -4.6251, -2.8274, -4.6251, -3.0543, -3.0543], atol=1e-4)
        assert np.allclose(model.velocity_limit, [3.15, 3.15, 3.15, 3.2, 3.2, 3.2])
        assert np.allclose(model.effort_limit, [150, 150, 150, 28, 28, 28])
        assert model.joint_names == ("j1", "j2", "j3", "j4", "j5", "j6")

    def test_dh_parameters_read_back_from_urdf(self, model: Fr5Model) -> None:
        dh = model.dh
        assert np.allclose(dh.d, [0.152, 0, 0, 0.102, 0.102, 0.100], atol=1e-12)
        assert np.allclose(dh.a, [0, -0.425, -0.395, 0, 0, 0], atol=1e-12)
        assert np.allclose(dh.alpha, [np.pi / 2, 0, 0, np.pi / 2, -np.pi / 2, 0], atol=1e-12)

    def test_joints_revolute_and_link_masses(self, model: Fr5Model) -> None:
        pm = model.pin_model
        assert pm.nq == pm.nv == 6
        assert all(pm.joints[i].shortname() == "JointModelRZ" for i in range(1, 7))
        masses = [inertia.mass for inertia in pm.inertias]
        assert np.allclose(masses, [1.6185, 4.3771, 14.458, 7.6737, 1.6266, 1.5812, 0.52542])

    def test_every_link_has_primitive_collision_geometry(self, model: Fr5Model) -> None:
        geom = pin.buildGeomFromUrdf(model.pin_model, str(model.urdf_path), pin.GeometryType.COLLISION)
        parents = {obj.parentJoint for obj in geom.geometryObjects}
        assert parents == set(range(7))  # base (universe) and every moving link
        kinds = {type(obj.geometry).__name__ for obj in geom.geometryObjects}
        assert kinds <= {"Cylinder", "Box", "Sphere"}

    def test_model_is_immutable(self, model: Fr5Model) -> None:
        with pytest.raises(ValueError):
            model.lower[0] = 0.0
        with pytest.raises(ValueError):
            model.T_co_g[0, 3] = 1.0
        with pytest.raises(AttributeError):
            model.dh = None  # type: ignore[misc]


class TestModelLoading:
    def test_mounts_come_from_config(self) -> None:
        kin = KinematicsConfig(T_co_g=PoseConfig(position_m=(0.01, 0.0, 0.2), rpy_deg=(0.0, 0.0, 90.0)))
        for cfg in (kin, CellConfig(kinematics=kin)):
            m = load_fr5_model(cfg)
            assert np.allclose(m.T_co_g[:3, 3], [0.01, 0.0, 0.2])
            assert np.allclose(m.T_co_g[:3, :3] @ [1, 0, 0], [0, 1, 0])
            assert np.allclose(m.T_co_g @ m.T_g_co, np.eye(4))
        default = load_fr5_model()
        assert np.allclose(default.T_co_g[:3, 3], KinematicsConfig().T_co_g.position_m)

    def test_missing_urdf(self, tmp_path: Path) -> None:
        with pytest.raises(ModelError, match="not found"):
            build_fr5_model(tmp_path / "nope.urdf")
        with pytest.raises(ModelError, match="not found"):
            load_fr5_model(KinematicsConfig(urdf=str(tmp_path / "nope.urdf")))

    def test_continuous_joint_refused(self, tmp_path: Path) -> None:
        text = URDF.read_text().replace(
            '<joint name="j6" type="revolute">', '<joint name="j6" type="continuous">'
        )
        bad = tmp_path / "continuous.urdf"
        bad.write_text(text)
        with pytest.raises(ModelError, match="j6"):
            build_fr5_model(bad)

    def test_non_dh_chain_refused(self, tmp_path: Path) -> None:
        text = URDF.read_text().replace(
            '<origin xyz="-0.425 0 0" rpy="0 0 0"/>', '<origin xyz="-0.425 0.05 0" rpy="0 0 0"/>'
        )
        assert text != URDF.read_text()
        bad = tmp_path / "offset.urdf"
        bad.write_text(text)
        with pytest.raises(ModelError, match="standard-DH"):
            build_fr5_model(bad)

    def test_unparseable_urdf(self, tmp_path: Path) -> None:
        bad = tmp_path / "bad.urdf"
        bad.write_text("<robot name='x'><link name='a'/>")
        with pytest.raises(ModelError, match="cannot parse"):
            build_fr5_model(bad)

    def test_non_ur_twist_refused(self, tmp_path: Path) -> None:
        old = '<origin xyz="0 0 0.102" rpy="-1.5707963267948966 0 0"/>'
        text = URDF.read_text()
        assert text.count(old) == 1
        bad = tmp_path / "twist.urdf"
        bad.write_text(text.replace(old, '<origin xyz="0 0 0.102" rpy="1.5707963267948966 0 0"/>'))
        with pytest.raises(ModelError, match="alpha5"):
            build_fr5_model(bad)


# --------------------------------------------------------------------------------------------
# Forward kinematics and Jacobians
# --------------------------------------------------------------------------------------------


class TestForwardKinematicsAgree:
    def test_closed_form_batch_and_pinocchio(self, model: Fr5Model) -> None:
        data = make_data(model)
        Q = random_q(model, np.random.default_rng(1), 1000)
        Tb = fk_flange_batch(model, Q)
        for q, T in zip(Q, Tb, strict=True):
            assert np.allclose(fk_flange(model, q), T, atol=1e-12)
            assert np.allclose(fk_flange_pin(model, data, q), T, atol=1e-12)

    def test_zero_pose_by_hand(self, model: Fr5Model) -> None:
        # q = 0: arm stretched along -x (UR DH zero): p = (a2 + a3, -(d4 + d6), d1 - d5).
        T = fk_flange(model, np.zeros(6))
        assert np.allclose(T[:3, 3], [-0.425 - 0.395, -0.102 - 0.100, 0.152 - 0.102], atol=1e-12)
        # flange z points along -y of base at q = 0 (R = Rx(pi/2) Rx(pi/2) Rx(-pi/2))
        assert np.allclose(T[:3, 2], [0, -1, 0], atol=1e-12)

    def test_tcp_is_flange_times_tool(self, model: Fr5Model) -> None:
        q = np.array([0.3, -1.2, 1.4, -1.5, -1.4, 0.2])
        T_co = fk_flange(model, q)
        T_g = fk_tcp(model, q)
        assert np.allclose(T_g, T_co @ model.T_co_g)
        assert np.isclose(np.linalg.norm(T_g[:3, 3] - T_co[:3, 3]), np.linalg.norm(model.T_co_g[:3, 3]))

    def test_bad_joint_vectors(self, model: Fr5Model) -> None:
        with pytest.raises(JointVectorError, match="shape"):
            fk_flange(model, np.zeros(5))
        with pytest.raises(JointVectorError, match="NaN"):
            fk_flange(model, [0, 0, np.nan, 0, 0, 0])
        with pytest.raises(JointVectorError):
            fk_flange_batch(model, np.zeros((3, 5)))

    def test_jacobian_matches_finite_differences(self, model: Fr5Model) -> None:
        data = make_data(model)
        rng = np.random.default_rng(2)
        for q in random_q(model, rng, 20):
            J = jacobian_flange(model, data, q)  # LOCAL_WORLD_ALIGNED: [v of flange origin; w] in base
            T0 = fk_flange(model, q)
            Jfd = np.zeros((6, 6))
            h = 1e-7
            for i in range(6):
                dq = np.zeros(6)
                dq[i] = h
                T1 = fk_flange(model, q + dq)
                Jfd[:3, i] = (T1[:3, 3] - T0[:3, 3]) / h
                dR = T1[:3, :3] @ T0[:3, :3].T
                w = np.array([dR[2, 1] - dR[1, 2], dR[0, 2] - dR[2, 0], dR[1, 0] - dR[0, 1]]) / 2.0
                Jfd[3:, i] = w / h
            assert np.allclose(J, Jfd, atol=1e-6)
            J_local = jacobian_flange(model, data, q, reference="local")
            R = T0[:3, :3]
            assert np.allclose(J_local[3:], R.T @ J[3:], atol=1e-12)
            assert np.allclose(J_local[:3], R.T @ J[:3], atol=1e-12)

    def test_jacobian_unknown_reference(self, model: Fr5Model) -> None:
        with pytest.raises(ValueError, match="reference"):
            jacobian_flange(model, make_data(model), np.zeros(6), reference="tool")  # type: ignore[arg-type]


class TestVendorTaughtPairs:
    """Joint/Cartesian pairs taught on a real FR5 (tool 0) in the vendor SDK example
    ``linux/example/TestMotionCommand.py`` (fairino.md §2.2). JP2's j5 has an evident typo
    (-91.964 for -92.964) and is used corrected."""

    PAIRS = [
        (
            [117.408, -86.777, 81.499, -87.788, -92.964, 92.959],
            [327.359, -420.973, 518.377, -177.199, 3.209, 114.449],
        ),
        (
            [72.515, -86.774, 81.525, -87.724, -92.964, 92.958],
            [-65.169, -529.17, 518.018, -177.189, 3.119, 69.556],
        ),
        (
            [89.281, -102.959, 81.527, -69.955, -86.755, 92.958],
            [102.939, -378.069, 613.165, 176.687, 1.217, 86.329],
        ),
    ]

    @pytest.mark.parametrize(("jp_deg", "dp"), PAIRS)
    def test_fk_reproduces_controller_pose(
        self, model: Fr5Model, jp_deg: list[float], dp: list[float]
    ) -> None:
        T = fk_flange(model, np.radians(jp_deg))
        dp_m, dr = pose_errors(T, wire_to_transform(dp))
        assert dp_m < 0.05e-3  # 0.05 mm; the joints are given to 0.001 deg (~0.016 mm at the flange)
        assert dr < math.radians(0.01)

    @pytest.mark.parametrize(("jp_deg", "dp"), PAIRS)
    def test_ik_recovers_taught_joints(self, model: Fr5Model, jp_deg: list[float], dp: list[float]) -> None:
        sols = ik_all(model, wire_to_transform(dp))
        assert len(sols) >= 1
        assert np.min(np.max(np.abs(np.degrees(sols) - jp_deg), axis=1)) < 0.01
        res = ik_nearest(model, wire_to_transform(dp), np.radians(jp_deg))
        assert res.ok and np.max(np.abs(np.degrees(res.q) - jp_deg)) < 0.01


# --------------------------------------------------------------------------------------------
# Closed-form IK
# --------------------------------------------------------------------------------------------


class TestIkRoundTrip:
    def test_ten_thousand_random_configurations(self, model: Fr5Model) -> None:
        rng = np.random.default_rng(20240613)
        Q = random_q(model, rng, 10_000)
        Tq = fk_flange_batch(model, Q)
        all_sols: list[np.ndarray] = []
        owners: list[np.ndarray] = []
        for k, T in enumerate(Tq):
            sols = ik_all(model, T)
            assert sols.shape[1] == 6 and 1 <= len(sols) <= 8
            # the original configuration is among the branches (mod 2 pi, though with the vendor
            # limits the in-limit variant is the original itself)
            assert np.min(np.max(np.abs(wrap(sols - Q[k])), axis=1)) < 1e-6
            all_sols.append(sols)
            owners.append(np.full(len(sols), k))
        S = np.concatenate(all_sols)
        idx = np.concatenate(owners)
        assert np.all(np.isfinite(S))
        assert np.all(S >= model.lower) and np.all(S <= model.upper)
        dp, dr = batch_pose_errors(fk_flange_batch(model, S), Tq[idx])
        assert dp.max() < 1e-6 and dr.max() < 1e-6
        assert len(S) > 4 * len(Q)  # most poses have several in-limit branches

    def test_nearest_to_itself_is_itself(self, model: Fr5Model) -> None:
        rng = np.random.default_rng(5)
        for q in random_q(model, rng, 500):
            res = ik_nearest(model, fk_flange(model, q), q)
            assert res.ok and res.q is not None and res.reason is None
            assert np.allclose(res.q, q, atol=1e-9)
            assert res.distance is not None and res.distance < 1e-9
            assert 0 <= res.branch < 8 and res.n_solutions >= 1

    def test_unlimited_branches_are_wrapped_and_at_most_eight(self, model: Fr5Model) -> None:
        rng = np.random.default_rng(6)
        for q in random_q(model, rng, 200):
            T = fk_flange(model, q)
            raw = ik_all(model, T, within_limits=False)
            assert 1 <= len(raw) <= 8
            assert np.all(np.abs(raw) <= np.pi + 1e-12)
            dp, dr = batch_pose_errors(fk_flange_batch(model, raw), np.broadcast_to(T, (len(raw), 4, 4)))
            assert dp.max() < 1e-6 and dr.max() < 1e-6
            assert len(ik_all(model, T)) <= len(raw)

    def test_tcp_pose(self, model: Fr5Model) -> None:
        m = load_fr5_model(
            KinematicsConfig(T_co_g=PoseConfig(position_m=(0.0, 0.02, 0.17), rpy_deg=(0, 0, 30)))
        )
        rng = np.random.default_rng(8)
        for q in random_q(m, rng, 100):
            T_g = fk_tcp(m, q)
            res = ik_nearest_tcp(m, T_g, q)
            assert res.ok and np.allclose(res.q, q, atol=1e-9)
            sols = ik_all_tcp(m, T_g)
            assert np.min(np.max(np.abs(sols - q), axis=1)) < 1e-9


class TestMultiTurnLimits:
    """With a joint range over 2 pi (e.g. j6 +-360 deg, as some FR5 fakes use) every in-limit
    ``q + 2 pi k`` variant is a solution, and the nearest one is chosen."""

    def test_all_variants_and_nearest(self, model: Fr5Model, tmp_path: Path) -> None:
        d175 = repr(math.radians(175))
        old = f'<limit lower="-{d175}" upper="{d175}" effort="28" velocity="3.2"/>'
        text = URDF.read_text()
        assert text.count(old) == 2  # j5 and j6
        head, sep, tail = text.rpartition(old)  # j6 is the last joint
        wide = tmp_path / "wide_j6.urdf"
        wide.write_text(
            head
            + '<limit lower="-6.283185307179586" upper="6.283185307179586" effort="28" velocity="3.2"/>'
            + tail
        )
        m = build_fr5_model(wide)
        assert not m.single_turn
        rng = np.random.default_rng(9)
        for q in random_q(model, rng, 100):
            T = fk_flange(m, q)
            raw = ik_all(m, T, within_limits=False)
            # joints 1-5 keep single-turn ranges: a branch is usable if each has a variant in range
            usable = np.all((raw[:, :5] - m.lower[:5]) % (2 * np.pi) <= (m.upper - m.lower)[:5], axis=1)
            sols = ik_all(m, T)
            assert len(sols) == 2 * int(usable.sum())  # q6 in [-pi, pi] has exactly one more turn
            dp, dr = batch_pose_errors(fk_flange_batch(m, sols), np.broadcast_to(T, (len(sols), 4, 4)))
            assert dp.max() < 1e-6 and dr.max() < 1e-6
            shifted = q.copy()
            shifted[5] += 2 * np.pi if q[5] < 0 else -2 * np.pi
            res = ik_nearest(m, T, shifted)
            assert res.ok and np.allclose(res.q, shifted, atol=1e-9)
            assert res.n_solutions == len(sols)


class TestNearestSelection:
    def test_picks_the_closest_branch(self, model: Fr5Model) -> None:
        rng = np.random.default_rng(11)
        for q in random_q(model, rng, 300):
            T = fk_flange(model, q)
            sols = ik_all(model, T)
            # a reference near another branch must select that branch
            target = sols[rng.integers(len(sols))]
            q_ref = target + rng.normal(0.0, 0.02, 6)
            res = ik_nearest(model, T, q_ref)
            dists = [joint_distance(s, q_ref) for s in sols]
            assert res.ok and np.allclose(res.q, sols[int(np.argmin(dists))])
            assert np.isclose(res.distance, min(dists))

    def test_weights_change_the_choice_consistently(self, model: Fr5Model) -> None:
        rng = np.random.default_rng(12)
        changed = 0
        for q in random_q(model, rng, 300):
            T = fk_flange(model, q)
            sols = ik_all(model, T)
            q_ref = rng.uniform(model.lower, model.upper)
            w = rng.uniform(0.05, 5.0, 6)
            res_w = ik_nearest(model, T, q_ref, weights=w)
            res = ik_nearest(model, T, q_ref)
            wd = [joint_distance(s, q_ref, w) for s in sols]
            assert np.allclose(res_w.q, sols[int(np.argmin(wd))])
            changed += res_w.branch != res.branch
        assert changed > 0  # the weights matter for some poses

    def test_bad_reference_and_weights(self, model: Fr5Model) -> None:
        T = fk_flange(model, np.array([0.3, -1.2, 1.4, -1.5, -1.4, 0.2]))
        with pytest.raises(JointVectorError, match="q_ref"):
            ik_nearest(model, T, [0.0, np.nan, 0, 0, 0, 0])
        with pytest.raises(JointVectorError, match="q_ref"):
            ik_nearest(model, T, np.zeros(7))
        with pytest.raises(JointVectorError, match="weights"):
            ik_nearest(model, T, np.zeros(6), weights=[1, 1, 1, -1, 1, 1])


class TestIkTypedOutcomes:
    def test_unreachable_far_away(self, model: Fr5Model) -> None:
        T = fk_flange(model, np.array([0.3, -1.2, 1.4, -1.5, -1.4, 0.2]))
        T[:3, 3] = [2.0, 0.5, 0.3]
        res = ik_nearest(model, T, np.zeros(6))
        assert isinstance(res, IkResult)
        assert not res.ok and res.reason == "unreachable" and res.q is None and res.branch == -1
        assert "unreachable" in res.message
        assert ik_all(model, T).shape == (0, 6)

    def test_unreachable_wrist_centre_inside_d4_cylinder(self, model: Fr5Model) -> None:
        # flange pointing down with the wrist centre on the base axis: |w_xy| = 0 < d4
        T = np.eye(4)
        T[:3, :3] = np.diag([1.0, -1.0, -1.0])
        T[:3, 3] = [0.0, 0.0, 0.3]
        res = ik_nearest(model, T, np.zeros(6))
        assert not res.ok and res.reason == "unreachable" and res.shoulder_offset_m is None

    def test_reachable_only_outside_joint_limits_constructed(self, model: Fr5Model) -> None:
        # arm straight up (shoulder singular: one q1 only) with q1 = 180 deg, outside +-175 deg
        q = np.array([np.pi, -np.pi / 2, 0.0, -np.pi / 2, 0.6, 0.3])
        assert not model.within_limits(q) and model.within_limits(np.r_[0.0, q[1:]])
        T = fk_flange(model, q)
        assert len(ik_all(model, T, within_limits=False)) >= 1
        assert ik_all(model, T).shape == (0, 6)
        res = ik_nearest(model, T, np.zeros(6))
        assert not res.ok and res.reason == "outside_joint_limits" and res.q is None
        assert res.n_branches >= 1 and res.n_solutions == 0

    def test_reachable_only_outside_joint_limits_random(self, model: Fr5Model) -> None:
        rng = np.random.default_rng(13)
        found = 0
        for q in rng.uniform(-np.pi, np.pi, size=(3000, 6)):
            T = fk_flange(model, q)
            if len(ik_all(model, T)) == 0:
                res = ik_nearest(model, T, np.zeros(6))
                assert res.reason == "outside_joint_limits"
                assert len(ik_all(model, T, within_limits=False)) >= 1
                found += 1
        assert found > 0

    def test_random_poses_never_nan(self, model: Fr5Model) -> None:
        rng = np.random.default_rng(14)
        reasons = set()
        for _ in range(2000):
            qn = rng.normal(size=4)
            T = np.eye(4)
            T[:3, :3] = quat_to_matrix(qn / np.linalg.norm(qn))
            T[:3, 3] = rng.uniform(-1.1, 1.1, 3)
            res = ik_nearest(model, T, np.zeros(6))
            reasons.add(res.reason)
            if res.ok:
                assert np.all(np.isfinite(res.q)) and model.within_limits(res.q)
                dp, dr = pose_errors(fk_flange(model, res.q), T)
                assert dp < 1e-6 and dr < 1e-6
            else:
                assert res.q is None and res.reason in ("unreachable", "outside_joint_limits")
            sols = ik_all(model, T)
            assert np.all(np.isfinite(sols))
        assert {None, "unreachable"} <= reasons


class TestSingularities:
    def test_wrist_singular_q5_zero(self, model: Fr5Model) -> None:
        rng = np.random.default_rng(21)
        other_q6 = 0
        for q in random_q(model, rng, 50):
            q[4] = 0.0
            T = fk_flange(model, q)
            res = ik_nearest(model, T, q)
            assert res.ok and res.singular and res.wrist_sin is not None and res.wrist_sin < 1e-3
            assert np.all(np.isfinite(res.q))
            dp, dr = pose_errors(fk_flange(model, res.q), T)
            assert dp < 1e-6 and dr < 1e-6
            assert res.q[5] == q[5]  # q6 kept from the reference: the wrist does not spin
            assert np.allclose(res.q, q, atol=1e-7)
            # another q6 also works when the arm can still reach the moved wrist-1 point
            sols = ik_all(model, T, q6_free=q[5] + 0.1, within_limits=False)
            assert np.all(np.isfinite(sols))
            singular = np.abs(np.sin(sols[:, 4])) < 1e-9  # the other shoulder branch is regular
            assert np.allclose(sols[singular, 5], wrap(np.asarray(q[5] + 0.1)))
            other_q6 += bool(singular.any())
            for s in sols:
                dp, dr = pose_errors(fk_flange(model, s), T)
                assert dp < 1e-6 and dr < 1e-6
        assert other_q6 > 25

    def test_reject_singular(self, model: Fr5Model) -> None:
        # q5 = 0: the nearest solution is the singular one; rejecting picks a regular branch
        q = np.array([0.4, -1.3, 1.2, -1.0, 0.0, 0.5])
        T = fk_flange(model, q)
        near = ik_nearest(model, T, q)
        assert near.ok and near.singular and np.allclose(near.q, q, atol=1e-9)
        res = ik_nearest(model, T, q, reject_singular=True)
        assert res.ok and not res.singular and res.wrist_sin >= 1e-3
        assert res.branch != near.branch
        # arm straight up: every branch is shoulder-singular, nothing is left
        q_up = np.array([0.3, -np.pi / 2, 0.0, -np.pi / 2, 0.7, 0.2])
        res_up = ik_nearest(model, fk_flange(model, q_up), q_up, reject_singular=True)
        assert not res_up.ok and res_up.reason == "singular" and res_up.q is None

    def test_shoulder_singular_arm_straight_up(self, model: Fr5Model) -> None:
        q = np.array([0.3, -np.pi / 2, 0.0, -np.pi / 2, 0.7, 0.2])
        T = fk_flange(model, q)
        res = ik_nearest(model, T, q)
        assert res.ok and res.singular
        assert res.shoulder_offset_m is not None and res.shoulder_offset_m < 1e-6
        dp, dr = pose_errors(fk_flange(model, res.q), T)
        assert dp < 1e-6 and dr < 1e-6
        assert np.allclose(res.q, q, atol=1e-6)

    def test_elbow_stretched(self, model: Fr5Model) -> None:
        q = np.array([0.5, -0.8, 0.0, -1.0, 1.1, -0.4])
        T = fk_flange(model, q)
        sols = ik_all(model, T)
        assert np.min(np.max(np.abs(sols - q), axis=1)) < 1e-6
        for s in sols:
            dp, dr = pose_errors(fk_flange(model, s), T)
            assert dp < 1e-6 and dr < 1e-6


class TestMalformedPoses:
    @pytest.mark.parametrize("kind", ["nan", "inf", "shape", "scaled", "skewed", "reflection", "last_row"])
    def test_pose_error(self, model: Fr5Model, kind: str) -> None:
        T = fk_flange(model, np.array([0.3, -1.2, 1.4, -1.5, -1.4, 0.2]))
        if kind == "nan":
            T[0, 3] = np.nan
        elif kind == "inf":
            T[1, 1] = np.inf
        elif kind == "shape":
            T = T[:3]
        elif kind == "scaled":
            T[:3, :3] *= 1.01
        elif kind == "skewed":
            T[0, 1] += 1e-3
        elif kind == "reflection":
            T[:3, 0] *= -1.0
        else:
            T[3, 0] = 0.5
        for call in (
            lambda: ik_all(model, T),
            lambda: ik_nearest(model, T, np.zeros(6)),
            lambda: ik_nearest_tcp(model, T, np.zeros(6)),
            lambda: ik_all_tcp(model, T),
        ):
            with pytest.raises(PoseError):
                call()
        assert issubclass(PoseError, ValueError)

    def test_not_numeric(self, model: Fr5Model) -> None:
        with pytest.raises(PoseError):
            ik_all(model, [["a"] * 4] * 4)


# --------------------------------------------------------------------------------------------
# CLIK
# --------------------------------------------------------------------------------------------


class TestClik:
    def test_converges_from_a_warm_start(self, model: Fr5Model) -> None:
        data = make_data(model)
        rng = np.random.default_rng(31)
        converged = 0
        for q in random_q(model, rng, 100):
            T = fk_flange(model, q)
            res = clik(model, data, T, q + rng.normal(0.0, 0.1, 6))
            assert isinstance(res, ClikResult) and np.all(np.isfinite(res.q))
            if res.converged:
                converged += 1
                dp, dr = pose_errors(fk_flange(model, res.q), T)
                assert dp < 1e-8 and dr < 1e-8 and res.residual < 1e-9
        assert converged >= 95

    def test_refines_a_closed_form_solution_in_zero_iterations(self, model: Fr5Model) -> None:
        q = np.array([0.3, -1.2, 1.4, -1.5, -1.4, 0.2])
        T = fk_flange(model, q)
        res = clik(model, make_data(model), T, ik_nearest(model, T, q).q)
        assert res.converged and res.iterations == 0 and res.within_limits

    def test_unreachable_target_is_a_value(self, model: Fr5Model) -> None:
        T = np.eye(4)
        T[:3, 3] = [2.0, 0.0, 0.5]
        res = clik(model, make_data(model), T, np.zeros(6), it_max=30)
        assert not res.converged and res.iterations == 30 and np.all(np.isfinite(res.q))
        assert res.within_limits  # iterates are clamped to the limits

    def test_bad_arguments(self, model: Fr5Model) -> None:
        data = make_data(model)
        with pytest.raises(ValueError):
            clik(model, data, np.eye(4), np.zeros(6), eps=0.0)
        with pytest.raises(PoseError):
            clik(model, data, np.full((4, 4), np.nan), np.zeros(6))
        with pytest.raises(JointVectorError):
            clik(model, data, np.eye(4), np.zeros(3))
