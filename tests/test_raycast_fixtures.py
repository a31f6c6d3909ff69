"""The renderer's fixture boxes: culled in one batch, and the culling loses no pixel.

Reference: every box cast over the whole image (no culling at all) must give the same buffers as
:func:`raycast`, which casts each box only inside the pixel box its corners project to.
"""

from __future__ import annotations

import dataclasses
import importlib

import numpy as np

from rog_cell.cell.rgbd import Intrinsics
from rog_cell.drivers.sim import generate_scene, look_at_pose
from rog_cell.drivers.sim.scene import Fixture, Scene

raycast_module = importlib.import_module("rog_cell.drivers.sim.raycast")


def _box(center: tuple[float, float, float], half: tuple[float, float, float], yaw_deg: float) -> Fixture:
    c, s = np.cos(np.radians(yaw_deg)), np.sin(np.radians(yaw_deg))
    T = np.eye(4)
    T[:3, :3] = [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]
    T[:3, 3] = center
    return Fixture(T, np.asarray(half, dtype=float))


def _reference(scene: Scene, T_base_ca: np.ndarray, K: Intrinsics) -> object:
    """The same cast with every fixture tried over the whole image."""
    plain = raycast_module.raycast(dataclasses.replace(scene, fixtures=()), T_base_ca, K)
    depth = np.where(plain.depth_m > 0, plain.depth_m, np.inf)
    part, p_local, n_base = plain.part.copy(), plain.p_local.copy(), plain.n_base.copy()
    whole = (0, K.height, 0, K.width)
    for f in scene.fixtures:
        raycast_module._cast_fixture(f, whole, plain.o_base, plain.d_base, depth, part, p_local, n_base)
    return dataclasses.replace(plain, depth_m=depth, part=part, p_local=p_local, n_base=n_base)


def test_culled_fixtures_match_the_whole_image_cast() -> None:
    K = Intrinsics.from_fov(848, 480, 87.0)
    scene = generate_scene(7, kind="tomato", count=1, center_xy_base=(0.45, 0.0))
    fixtures = (
        _box((0.30, -0.40, 0.07), (0.033, 0.033, 0.002), 0.0),  # a cup's floor, in view
        _box((0.33, -0.40, 0.09), (0.002, 0.007, 0.015), 30.0),  # a wall
        _box((0.60, -0.45, 0.14), (0.01, 0.023, 0.003), 45.0),  # a cradle face
        _box((-2.0, 3.0, 0.1), (0.05, 0.05, 0.05), 0.0),  # far out of view
        _box((0.50, 0.08, 0.55), (0.02, 0.02, 0.25), 10.0),  # a post beside the camera: partly behind
    )
    scene = dataclasses.replace(scene, fixtures=fixtures)
    poses = [
        look_at_pose(np.array([0.40, -0.20, 0.55]), np.array([0.35, -0.35, 0.08])),
        look_at_pose(np.array([0.45, 0.05, 0.60]), np.array([0.45, 0.0, 0.0])),
    ]
    boxes = raycast_module._fixture_pixel_boxes(fixtures, np.linalg.inv(poses[0]), K)
    assert boxes[3] is None  # out of view: no work at all
    assert boxes[0] is not None and boxes[0] != (0, K.height, 0, K.width)
    assert boxes[4] == (0, K.height, 0, K.width)  # a corner behind the camera: the whole image
    for T in poses:
        got = raycast_module.raycast(scene, T, K)
        ref = _reference(scene, T, K)
        seen = got.depth_m > 0
        fixture_px = got.part == raycast_module.Part.FIXTURE
        assert fixture_px.any()
        # Where no produce is in front, the culled cast is the whole-image one, exactly.
        free = got.instance == 0
        assert np.array_equal(got.part[free], ref.part[free])
        assert np.array_equal(got.depth_m[free & seen], ref.depth_m[free & seen])
        assert np.array_equal(got.n_base[free], ref.n_base[free])
