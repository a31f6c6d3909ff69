"""The pick runner's target builder: body points and the neighbour points near the body.

The neighbour search reads only a window of the frame and drops the table before the full
back-projection; these tests hold it to the plain definition (every sampled pixel of the window
back-projected, moved to ``base`` and kept when above the table) on rendered cluttered scenes.
"""

from __future__ import annotations

import asyncio

import numpy as np
import pytest

from rog_cell.assembly import SceneSpec, build_sim_cell, make_scene
from rog_cell.cell import pick as pick_module
from rog_cell.cell.config import load_config
from rog_cell.cell.kinematics import fk_flange
from rog_cell.cell.perception.geometry import backproject_pixels, transform_points
from rog_cell.cell.perception.pipeline import perceive
from rog_cell.cell.perception.truth_segmenter import TruthSegmenter
from rog_cell.cell.pick import PickRunner
from rog_cell.cell.planning import fit_body


def _reference_neighbours(body_mask: np.ndarray, frame, T_base_ca: np.ndarray, config) -> np.ndarray:  # type: ignore[no-untyped-def]
    """Every stride-th pixel (rows and columns) of the window, off the dilated body, with valid
    depth, back-projected and transformed; kept when above the table (the definition)."""
    vs, us = np.nonzero(body_mask)
    z = float(np.median(frame.depth_m[vs, us][frame.depth_m[vs, us] > 0]))
    margin = int(frame.intrinsics.fx * pick_module._OBSTACLE_WINDOW_M / z)
    h, w = body_mask.shape
    y0, y1 = max(vs.min() - margin, 0), min(vs.max() + 1 + margin, h)
    x0, x1 = max(us.min() - margin, 0), min(us.max() + 1 + margin, w)
    grown = pick_module._dilate(body_mask, 3)
    s = pick_module._OBSTACLE_STRIDE
    pts = []
    depth = frame.depth_m
    cfg = config.perception
    for v in range(y0, y1, s):
        for u in range(x0, x1, s):
            d = float(depth[v, u])
            if grown[v, u] or not cfg.depth_min_m <= d <= cfg.depth_max_m:
                continue
            pts.append(backproject_pixels([u], [v], [d], frame.intrinsics)[0])
    base = transform_points(T_base_ca, np.array(pts).reshape(-1, 3))
    return base[base[:, 2] > config.planning.table.height_m + pick_module._OBSTACLE_MIN_HEIGHT_M]


@pytest.mark.parametrize("seed", [3, 11])
def test_neighbour_points_are_the_window_points_above_the_table(seed: int) -> None:
    config = load_config(None)
    scene = make_scene(config, SceneSpec(kind="tomato", count=5), seed)
    cell = build_sim_cell(config, scene=scene, seed=seed)
    T_base_ca = fk_flange(cell.model, cell.planner.q_observe) @ cell.model.T_co_ca
    cell.camera.set_pose_source(lambda: T_base_ca)
    frame = asyncio.run(cell.camera.capture(timeout_s=10.0))
    result = perceive(frame, TruthSegmenter.for_frame(frame), T_base_ca=T_base_ca, cfg=config.perception)
    assert result.status == "ok" and result.body_mask is not None

    runner = PickRunner(cell.controller.ctx, lambda phase, details: None)
    target = runner.pick_target(result, frame, T_base_ca)

    expected = _reference_neighbours(result.body_mask, frame, T_base_ca, config)
    got = target.obstacle_points_base
    assert got.shape == expected.shape and got.shape[0] > 100  # five touching tomatoes: neighbours
    # The reference goes through float32 metres (``frame.depth_m``): equal within a micrometre.
    np.testing.assert_allclose(np.sort(got, axis=0), np.sort(expected, axis=0), atol=1e-6)
    # A segmenter's box (any box holding the body) gives the same points without the full scan.
    vs, us = np.nonzero(result.body_mask)
    loose = (max(int(vs.min()) - 7, 0), int(vs.max()) + 9, max(int(us.min()) - 4, 0), int(us.max()) + 12)
    boxed = runner._neighbour_points(result.body_mask, frame, T_base_ca, loose)
    np.testing.assert_array_equal(boxed, got)
    assert target.body_points_base.shape[0] <= pick_module._MAX_BODY_POINTS
    # The target carries the body's sphere fit, as the planner would make it from the points.
    body = fit_body(target.body_points_base)
    assert target.body is not None and np.array_equal(target.body.center_base, body.center_base)
    assert (target.body.radius_m, target.body.rms_m) == (body.radius_m, body.rms_m)
    np.testing.assert_allclose(target.c_base, result.centroid_base)
