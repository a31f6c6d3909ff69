"""Pose helpers: conversions round-trip, the FR5 wire convention, and validation errors."""

from __future__ import annotations

import numpy as np
import pytest

from rog_cell.cell import pose
from rog_cell.cell.pose import PoseError


def random_rotation(rng: np.random.Generator) -> np.ndarray:
    q = rng.normal(size=4)
    return pose.quat_to_matrix(q / np.linalg.norm(q))


def test_rpy_is_rz_ry_rx() -> None:
    rx, ry, rz = 0.3, -0.7, 2.1
    expected = pose.rot_z(rz) @ pose.rot_y(ry) @ pose.rot_x(rx)
    assert np.allclose(pose.rpy_to_matrix(rx, ry, rz), expected)
    # Elementary rotations, by hand: Rz(90°) takes x to y.
    assert np.allclose(pose.rot_z(np.pi / 2) @ [1, 0, 0], [0, 1, 0])


def test_conversions_round_trip() -> None:
    rng = np.random.default_rng(7)
    for _ in range(500):
        R = random_rotation(rng)
        p = rng.uniform(-1, 1, size=3)
        T = pose.make_transform(R, p)
        assert np.allclose(pose.rpy_to_matrix(*pose.matrix_to_rpy(R)), R, atol=1e-12)
        pos, q = pose.transform_to_pos_quat(T)
        assert q[0] >= 0 and np.isclose(np.linalg.norm(q), 1)
        assert np.allclose(pose.pos_quat_to_transform(pos, q), T, atol=1e-12)
        wire = pose.transform_to_wire(T)
        assert np.allclose(pose.wire_to_transform(wire), T, atol=1e-12)
        assert np.allclose(pose.invert_transform(T) @ T, np.eye(4), atol=1e-12)


def test_wire_pose_units_and_vendor_convention() -> None:
    T = pose.wire_to_transform([100.0, -200.0, 300.0, 180.0, 0.0, 90.0])
    assert np.allclose(T[:3, 3], [0.1, -0.2, 0.3])
    # rx = 180° flips z down, then rz = 90° turns x onto y.
    assert np.allclose(T[:3, :3] @ [0, 0, 1], [0, 0, -1])
    assert np.allclose(T[:3, :3] @ [1, 0, 0], [0, 1, 0])


def test_gimbal_lock_reproduces_rotation() -> None:
    for ry in (np.pi / 2, -np.pi / 2):
        R = pose.rpy_to_matrix(0.4, ry, -1.1)
        assert np.allclose(pose.rpy_to_matrix(*pose.matrix_to_rpy(R)), R, atol=1e-9)


@pytest.mark.parametrize(
    ("value", "match"),
    [
        (np.full((4, 4), np.nan), "NaN"),
        (np.eye(3), "shape"),
        (np.diag([1.0, 1.0, 2.0, 1.0]), "not orthonormal"),
        (np.diag([1.0, 1.0, -1.0, 1.0]), "det"),
        (np.vstack([np.eye(4)[:3], [0, 0, 1, 1]]), "last row"),
        ([["a"] * 4] * 4, "not numeric"),
    ],
)
def test_bad_transforms_are_refused(value: object, match: str) -> None:
    with pytest.raises(PoseError, match=match):
        pose.validate_transform(value)


def test_bad_quaternions_and_wire_poses() -> None:
    with pytest.raises(PoseError, match="norm"):
        pose.quat_to_matrix([1.0, 1.0, 0.0, 0.0])
    with pytest.raises(PoseError, match="NaN"):
        pose.wire_to_transform([0, 0, 0, float("inf"), 0, 0])
    with pytest.raises(PoseError, match="shape"):
        pose.wire_to_transform([0, 0, 0])


def test_angles() -> None:
    assert pose.angle_between([1, 0, 0], [0, 1, 0]) == pytest.approx(np.pi / 2)
    assert pose.angle_between([1, 0, 0], [1, 1e-9, 0]) == pytest.approx(1e-9, rel=1e-3)
    assert pose.rotation_angle(np.eye(3), pose.rot_y(0.25)) == pytest.approx(0.25)
