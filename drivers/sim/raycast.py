"""Exact analytic ray casting of a table scene (numpy, vectorised).

One ray per pixel centre from the camera origin along ``d_ca = ((u - cx)/fx, (v - cy)/fy, 1)``;
because ``d_ca`` has unit z, the ray parameter of a hit **is** its depth ``z_ca`` in metres.
Surfaces: the table plane, each produce's ellipsoid (ray-ellipsoid quadratic in the scaled object
frame), the onion root plate (ray-plane, the ellipsoid is the solid ``z_obj <= plate_z_m``) and the
onion neck (a second ellipsoid). Each produce is only intersected inside the image box that its
bounding sphere projects to. The nearest hit wins (z-buffer).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from typing import Final

import numpy as np
from numpy.typing import NDArray

from rog_cell.cell.rgbd import Intrinsics

from .board import board_hits
from .scene import CalyxRoot, Fixture, PlateRoot, Produce, Scene

__all__ = ["Part", "GeometryBuffers", "pixel_rays", "raycast", "produce_pixel_box"]


class Part:
    """Surface codes of :attr:`GeometryBuffers.part`."""

    NONE: Final = 0
    TABLE: Final = 1
    SKIN: Final = 2
    ROOT: Final = 3
    NECK: Final = 4
    BOARD: Final = 5
    FIXTURE: Final = 6


@dataclass(frozen=True, slots=True)
class GeometryBuffers:
    """Per-pixel results of :func:`raycast`, all (H, W[, 3]).

    Attributes:
        depth_m: true depth ``z_ca`` (m), 0 where the ray hits nothing.
        instance: 0 = table or nothing, ``i + 1`` = ``scene.produce[i]`` (int16).
        root: ``i + 1`` where the visible surface is the root region of produce ``i``, else 0 (int16).
        part: :class:`Part` code (uint8).
        p_local: hit point (m) in the produce's ``obj`` frame, in ``base`` on the table, in the
            ``board`` frame on a board (:class:`~.board.BoardPlane`).
        n_base: unit surface normal in ``base`` (zero where nothing is hit).
        d_base: ray direction in ``base`` (unit z in ``ca``, not unit length).
        o_base: camera origin in ``base`` (3,).
        boxes: per produce, the pixel box ``(v0, v1, u0, u1)`` it was cast in, or ``None``.
    """

    depth_m: NDArray[np.float64]
    instance: NDArray[np.int16]
    root: NDArray[np.int16]
    part: NDArray[np.uint8]
    p_local: NDArray[np.float64]
    n_base: NDArray[np.float64]
    d_base: NDArray[np.float64]
    o_base: NDArray[np.float64]
    boxes: tuple[tuple[int, int, int, int] | None, ...] = ()


@lru_cache(maxsize=8)
def pixel_rays(intrinsics: Intrinsics) -> NDArray[np.float64]:
    """(H, W, 3) ray directions in ``ca`` through the pixel centres, with unit z (read-only)."""
    k = intrinsics
    u = (np.arange(k.width, dtype=np.float64) - k.cx) / k.fx
    v = (np.arange(k.height, dtype=np.float64) - k.cy) / k.fy
    d = np.empty((k.height, k.width, 3))
    d[..., 0] = u[None, :]
    d[..., 1] = v[:, None]
    d[..., 2] = 1.0
    d.setflags(write=False)
    return d


def produce_pixel_box(
    p: Produce, T_ca_base: NDArray[np.float64], intrinsics: Intrinsics
) -> tuple[int, int, int, int] | None:
    """Pixel box ``(v0, v1, u0, u1)`` (half-open) enclosing the produce's projection, ``None`` if
    it is entirely behind the camera or outside the image. Conservative: the projection of the cube
    around the bounding sphere."""
    c = T_ca_base[:3, :3] @ p.T_base_obj[:3, 3] + T_ca_base[:3, 3]
    r = p.bounding_radius_m * 1.001 + 1e-5
    k = intrinsics
    if c[2] + r <= 1e-4:
        return None
    if c[2] - r <= 1e-4:
        return 0, k.height, 0, k.width
    corners = c + r * np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)])
    us = k.fx * corners[:, 0] / corners[:, 2] + k.cx
    vs = k.fy * corners[:, 1] / corners[:, 2] + k.cy
    u0, u1 = max(int(np.floor(us.min())), 0), min(int(np.ceil(us.max())) + 1, k.width)
    v0, v1 = max(int(np.floor(vs.min())), 0), min(int(np.ceil(vs.max())) + 1, k.height)
    if u0 >= u1 or v0 >= v1:
        return None
    return v0, v1, u0, u1


def _ray_ellipsoid(
    o: NDArray[np.float64], d: NDArray[np.float64], semi_axes: NDArray[np.float64]
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.bool_]]:
    """Entry/exit ray parameters of rays ``o + t d`` (o (3,), d (N, 3)) with an origin-centred
    axis-aligned ellipsoid; third output marks rays that hit."""
    inv = 1.0 / semi_axes
    od = o * inv
    dd = d * inv
    A = np.einsum("ij,ij->i", dd, dd)
    B = 2.0 * (dd @ od)
    C = float(od @ od) - 1.0
    disc = B * B - 4.0 * A * C
    hit = disc >= 0.0
    sq = np.sqrt(np.where(hit, disc, 0.0))
    # Numerically stable roots: q = -(B + sign(B) sq)/2, t = q/A and C/q.
    q = -0.5 * (B + np.copysign(sq, B))
    with np.errstate(divide="ignore", invalid="ignore"):
        ta = q / A
        tb = np.where(q != 0.0, C / q, ta)
    return np.minimum(ta, tb), np.maximum(ta, tb), hit


def _intersect_produce(
    p: Produce, o_base: NDArray[np.float64], d_base: NDArray[np.float64]
) -> tuple[NDArray[np.float64], NDArray[np.uint8], NDArray[np.float64], NDArray[np.float64]]:
    """Nearest hit of rays (N, 3) with one produce: depth (inf = miss), part, p_obj, n_obj."""
    R = p.T_base_obj[:3, :3]
    o = R.T @ (o_base - p.T_base_obj[:3, 3])
    d = d_base @ R  # = (R^T d^T)^T
    n = d.shape[0]
    t1, t2, hit = _ray_ellipsoid(o, d, p.semi_axes_m)
    t_best = np.full(n, np.inf)
    part = np.full(n, Part.SKIN, dtype=np.uint8)
    if isinstance(p.root, PlateRoot):
        h = p.root.plate_z_m
        dz = d[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            tp = (h - o[2]) / dz
        lower = np.where(dz < 0, tp, -np.inf)
        upper = np.where(dz > 0, tp, np.inf)
        if o[2] > h:  # rays parallel to the plate from above never enter the half-space
            upper = np.where(dz == 0, -np.inf, upper)
        entry = np.maximum(t1, lower)
        exit_ = np.minimum(t2, upper)
        ok = hit & (entry <= exit_) & (entry > 0)
        t_best = np.where(ok, entry, np.inf)
        part = np.where(ok & (lower > t1), Part.ROOT, Part.SKIN).astype(np.uint8)
    else:
        ok = hit & (t1 > 0)
        t_best = np.where(ok, t1, np.inf)
    if p.neck is not None:
        n1, _, nhit = _ray_ellipsoid(o - p.neck.center_obj, d, p.neck.semi_axes_m)
        nk = nhit & (n1 > 0) & (n1 < t_best)
        t_best = np.where(nk, n1, t_best)
        part = np.where(nk, Part.NECK, part).astype(np.uint8)
    finite = np.isfinite(t_best)
    q = o + np.where(finite, t_best, 0.0)[:, None] * d
    s2 = p.semi_axes_m**2
    n_obj = q / s2
    if p.neck is not None:
        neck_px = part == Part.NECK
        n_obj[neck_px] = (q[neck_px] - p.neck.center_obj) / p.neck.semi_axes_m**2
    if isinstance(p.root, PlateRoot):
        n_obj[part == Part.ROOT] = (0.0, 0.0, 1.0)
    elif isinstance(p.root, CalyxRoot):
        qn = q / p.semi_axes_m
        theta = np.arccos(np.clip(qn[:, 2], -1.0, 1.0))
        phi = np.arctan2(qn[:, 1], qn[:, 0])
        in_root = finite & (theta < p.root.boundary_angle(phi))
        part = np.where(in_root, Part.ROOT, part).astype(np.uint8)
    n_obj /= np.maximum(np.linalg.norm(n_obj, axis=1, keepdims=True), 1e-300)
    return t_best, part, q, n_obj


_BOX_SIGNS: Final = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], float)
"""The eight corners of a unit box, as signs of its half extents."""


def _fixture_pixel_boxes(
    fixtures: tuple[Fixture, ...], T_ca_base: NDArray[np.float64], intrinsics: Intrinsics
) -> list[tuple[int, int, int, int] | None]:
    """Per fixture, the pixel box ``(v0, v1, u0, u1)`` (half-open) that its eight corners project
    to (the whole image when a corner is behind the camera), or ``None`` when it is out of view.
    All fixtures' corners are projected in one batch: most of the cell's boxes are out of view of
    any one frame, and deciding that costs no per-box work."""
    if not fixtures:
        return []
    R = np.stack([f.T_base_box[:3, :3] for f in fixtures])  # (F, 3, 3)
    c = np.stack([f.T_base_box[:3, 3] for f in fixtures])  # (F, 3)
    h = np.stack([f.half_m for f in fixtures])  # (F, 3)
    corners = c[:, None, :] + np.einsum("fij,fkj->fki", R, _BOX_SIGNS[None, :, :] * h[:, None, :])
    pc = corners @ T_ca_base[:3, :3].T + T_ca_base[:3, 3]  # (F, 8, 3) in ``ca``
    k = intrinsics
    z = pc[..., 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        us = k.fx * pc[..., 0] / z + k.cx
        vs = k.fy * pc[..., 1] / z + k.cy
    out: list[tuple[int, int, int, int] | None] = []
    for i in range(len(fixtures)):
        if np.all(z[i] <= 1e-4):
            out.append(None)
        elif np.any(z[i] <= 1e-4):
            out.append((0, k.height, 0, k.width))
        else:
            u0, u1 = max(int(np.floor(us[i].min())), 0), min(int(np.ceil(us[i].max())) + 1, k.width)
            v0, v1 = max(int(np.floor(vs[i].min())), 0), min(int(np.ceil(vs[i].max())) + 1, k.height)
            out.append((v0, v1, u0, u1) if u0 < u1 and v0 < v1 else None)
    return out


def _cast_fixture(
    fixture: Fixture,
    box: tuple[int, int, int, int],
    o_base: NDArray[np.float64],
    d_base: NDArray[np.float64],
    depth: NDArray[np.float64],
    part: NDArray[np.uint8],
    p_local: NDArray[np.float64],
    n_base: NDArray[np.float64],
) -> None:
    """Rays against one box (slabs in its own axes), inside its pixel ``box``; where it is
    nearer, it is what the pixel sees (the buffers are updated in place)."""
    R, c, h = fixture.T_base_box[:3, :3], fixture.T_base_box[:3, 3], fixture.half_m
    v0, v1, u0, u1 = box
    d = d_base[v0:v1, u0:u1] @ R  # the rays in the box's axes
    o = R.T @ (o_base - c)
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / d
        t1 = (-h - o) * inv
        t2 = (h - o) * inv
    entry = np.minimum(t1, t2)
    exit_ = np.maximum(t1, t2)
    # The latest entry and the earliest exit over the three slabs; ``fmax``/``fmin`` skip the NaN
    # of a ray parallel to a slab that starts on its plane, as ``nanmax``/``nanmin`` would (three
    # element-wise passes instead of a reduction along a length-3 axis, which is far slower).
    t_near = np.fmax(np.fmax(entry[..., 0], entry[..., 1]), entry[..., 2])
    t_far = np.fmin(np.fmin(exit_[..., 0], exit_[..., 1]), exit_[..., 2])
    hit = (t_near <= t_far) & (t_near > 1e-6) & (t_near < depth[v0:v1, u0:u1])
    if not np.any(hit):
        return
    t = t_near[hit]
    # The face hit: the axis whose entry slab is the latest.
    axis = np.argmax(entry[hit], axis=-1)
    sign = -np.sign(d[hit][np.arange(axis.size), axis])
    n_box = np.zeros((axis.size, 3))
    n_box[np.arange(axis.size), axis] = sign
    depth[v0:v1, u0:u1][hit] = t
    part[v0:v1, u0:u1][hit] = Part.FIXTURE
    p_local[v0:v1, u0:u1][hit] = o_base + t[:, None] * d_base[v0:v1, u0:u1][hit]
    n_base[v0:v1, u0:u1][hit] = n_box @ R.T


def raycast(scene: Scene, T_base_ca: NDArray[np.float64], intrinsics: Intrinsics) -> GeometryBuffers:
    """Cast one ray per pixel into ``scene`` from the camera at ``T_base_ca``.

    Args:
        scene: the table scene.
        T_base_ca: (4, 4) camera optical frame in ``base`` (m).
        intrinsics: pinhole intrinsics; the image size comes from them.

    Returns:
        The per-pixel :class:`GeometryBuffers` (true, noise-free geometry).
    """
    T = np.asarray(T_base_ca, dtype=np.float64)
    R_base_ca, o_base = T[:3, :3], T[:3, 3].copy()
    T_ca_base = np.eye(4)
    T_ca_base[:3, :3], T_ca_base[:3, 3] = R_base_ca.T, -R_base_ca.T @ o_base
    d_ca = pixel_rays(intrinsics)
    H, W = intrinsics.height, intrinsics.width
    d_base = (d_ca.reshape(-1, 3) @ R_base_ca.T).reshape(H, W, 3)  # one (HW, 3) product: faster

    # Table plane z_base = h.
    h = scene.table.height_m
    dz = d_base[..., 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        t_table = (h - o_base[2]) / dz
    table_hit = np.isfinite(t_table) & (t_table > 0)
    depth = np.where(table_hit, t_table, np.inf)
    part = np.where(table_hit, Part.TABLE, Part.NONE).astype(np.uint8)
    # o + t·d per coordinate: a broadcast over a last axis of length 3 is several times slower.
    t_hit = np.where(table_hit, t_table, 0.0)
    p_local = np.empty((H, W, 3))
    for i in range(3):
        np.multiply(d_base[..., i], t_hit, out=p_local[..., i])
        p_local[..., i] += o_base[i]
    n_base = np.zeros((H, W, 3))
    n_base[..., 2] = np.where(table_hit, 1.0 if o_base[2] >= h else -1.0, 0.0)
    instance = np.zeros((H, W), dtype=np.int16)
    root = np.zeros((H, W), dtype=np.int16)

    # An optional printed board (seen from its printed side only), nearer than the table.
    board = scene.board
    if board is not None:
        t_board, p_board = board_hits(board, o_base, d_base)
        on_board = t_board < depth
        if np.any(on_board):
            depth[on_board] = t_board[on_board]
            part[on_board] = Part.BOARD
            p_local[on_board] = p_board[on_board]
            n_base[on_board] = -board.T_base_board[:3, 2]

    # The cell's fixed boxes (cradles, cups), nearer than what is behind them.
    fixture_boxes = _fixture_pixel_boxes(scene.fixtures, T_ca_base, intrinsics)
    for fixture, fixture_box in zip(scene.fixtures, fixture_boxes, strict=True):
        if fixture_box is not None:
            _cast_fixture(fixture, fixture_box, o_base, d_base, depth, part, p_local, n_base)

    boxes: list[tuple[int, int, int, int] | None] = []
    for idx, p in enumerate(scene.produce, start=1):
        box = produce_pixel_box(p, T_ca_base, intrinsics)
        boxes.append(box)
        if box is None:
            continue
        v0, v1, u0, u1 = box
        sub_d = d_base[v0:v1, u0:u1].reshape(-1, 3)
        t, prt, q, n_obj = _intersect_produce(p, o_base, sub_d)
        cur = depth[v0:v1, u0:u1].reshape(-1)
        win = t < cur
        if not np.any(win):
            continue
        shape = (v1 - v0, u1 - u0)
        win2 = win.reshape(shape)
        depth[v0:v1, u0:u1][win2] = t[win]
        part[v0:v1, u0:u1][win2] = prt[win]
        instance[v0:v1, u0:u1][win2] = idx
        root[v0:v1, u0:u1][win2] = np.where(prt[win] == Part.ROOT, idx, 0)
        p_local[v0:v1, u0:u1][win2] = q[win]
        n_base[v0:v1, u0:u1][win2] = n_obj[win] @ p.T_base_obj[:3, :3].T

    depth[~np.isfinite(depth)] = 0.0
    return GeometryBuffers(
        depth_m=depth,
        instance=instance,
        root=root,
        part=part,
        p_local=p_local,
        n_base=n_base,
        d_base=d_base,
        o_base=o_base,
        boxes=tuple(boxes),
    )
