"""The kinematic world: produce on the table, in the gripper and in holders, without contacts.

A fast stand-in for the physical world (:mod:`rog_cell.drivers.sim.physics`) for unit tests
(``sim.world: kinematic``). It has no dynamics and detects no collision: it shares the planner's
idea of a grasp, so it must never be the judge of a benchmark figure.

* **what the camera sees** — :meth:`KinematicWorld.camera_scene` is the table with the produce
  still on it (carried and placed produce are out of view);
* **the fingers** — :meth:`KinematicWorld.command_fingers` moves them at the commanded speed;
  a close stops at the width, along the closing axis, of the produce the open fingers enclose
  (its centre between the pads, its support width inside the opening) and attaches it to the TCP;
  an open lets it go: into a holder when the TCP is over one, else dropped on the table, in the
  pose it had in the hand.

A placement is judged (:meth:`KinematicWorld.judge`): success = the true root axis within
``success_tilt_deg`` (20°) of straight down **and** the produce centre inside the holder radius.

An optional disturbance model (the paper's main failure: the produce moves as the fingers close
on it) shifts the produce on the table and tilts it in the hand, seeded.
"""

from __future__ import annotations

import asyncio
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import NDArray

from rog_cell.cell.pose import angle_between, invert_transform

from .board import BoardPlane
from .physics.world import PickJudgement
from .scene import Produce, Scene

__all__ = ["HolderSite", "Disturbance", "KinematicWorld", "support_width"]


@dataclass(frozen=True, slots=True)
class HolderSite:
    """Where a holder really is: the gripper point ``p_g*`` (m, ``base``) and its cup radius."""

    p_g_star: NDArray[np.float64]
    radius_m: float


@dataclass(frozen=True, slots=True)
class Disturbance:
    """The produce moving under the closing fingers (off when ``probability`` is 0)."""

    probability: float = 0.0
    max_shift_m: float = 0.008
    max_tilt_deg: float = 25.0


def support_width(produce: Produce, direction_base: NDArray[np.float64]) -> float:
    """Width (m) of the produce's main ellipsoid along a unit direction (its support extent)."""
    R = produce.T_base_obj[:3, :3]
    u = R.T @ direction_base
    return float(2.0 * math.sqrt(float(np.sum((u * produce.semi_axes_m) ** 2))))


@dataclass
class _Fingers:
    t0: float
    start_m: float
    goal_m: float
    speed_m_s: float
    stop_m: float | None = None
    """Where an enclosed produce stops a close, m."""

    def ramp(self, t: float) -> float:
        span = self.goal_m - self.start_m
        travel = self.speed_m_s * max(0.0, t - self.t0)
        return self.goal_m if travel >= abs(span) else self.start_m + math.copysign(travel, span)

    def width(self, t: float) -> float:
        w = self.ramp(t)
        return w if self.stop_m is None else max(w, self.stop_m)


class KinematicWorld:
    """Ground truth of the simulated cell without physics (see the module docstring).

    Args:
        scene: the table scene to start from.
        holders: holder id → where it is.
        tcp_pose: returns the current gripper TCP pose ``T_base_g`` (from the simulated arm).
        now: the cell's clock, s.
        stroke_m: the gripper's stroke (the fingers start open).
        finger_width_m: finger extent along y_g (for the enclosure test).
        pad_height_m: pad extent along z_g.
        success_tilt_deg: root-down tolerance of a successful placement.
        disturbance: optional disturbance model.
        seed: seeds the disturbance model.
        restock: when set, an empty table is refilled with ``restock(n)`` (n = 1, 2, ...) the
            next time the camera looks, like a feeder; without it an empty table starves the cell.
    """

    def __init__(
        self,
        scene: Scene,
        holders: Mapping[str, HolderSite],
        tcp_pose: Callable[[], NDArray[np.float64]],
        *,
        now: Callable[[], float],
        stroke_m: float = 0.05,
        finger_width_m: float = 0.02,
        pad_height_m: float = 0.022,
        success_tilt_deg: float = 20.0,
        disturbance: Disturbance | None = None,
        seed: int = 0,
        restock: Callable[[int], Scene] | None = None,
    ) -> None:
        self.holders = dict(holders)
        self._restock = restock
        self._restocks = 0
        self._tcp_pose = tcp_pose
        self._now = now
        self._finger_width = finger_width_m
        self._pad_height = pad_height_m
        self._success_tilt = success_tilt_deg
        self._disturbance = disturbance or Disturbance()
        self._rng = np.random.default_rng(seed)
        self._fingers = _Fingers(now(), stroke_m, stroke_m, 1.0)
        self._closing: int | None = None
        self.judgements: list[PickJudgement] = []
        self._q_last: NDArray[np.float64] | None = None
        self._last_motion_s = -math.inf
        self._released: list[tuple[int, str | None, float, float, str]] = []
        self.board: BoardPlane | None = None
        """A printed board lying on the table (calibration), seen by the camera in every scene."""
        self.load_scene(scene)

    # -- scene -------------------------------------------------------------------------------

    def load_scene(self, scene: Scene) -> None:
        """Put a new scene on the table (anything carried is dropped from the simulation)."""
        self.scene = scene
        self._on_table: dict[int, Produce] = dict(enumerate(scene.produce))
        self._carried: tuple[int, NDArray[np.float64]] | None = None  # (index, T_g_obj)
        self._closing = None
        self.placed: dict[int, tuple[str | None, Produce]] = {}

    def set_holders(self, holders: Mapping[str, HolderSite]) -> None:
        """Replace the holder sites (taught or changed holders)."""
        self.holders = dict(holders)

    def follow(self, t: float, q: NDArray[np.float64], qd: NDArray[np.float64]) -> None:
        """The robot reports its joints (the kinematic world reads the TCP when it needs it)."""
        if np.any(np.abs(qd) > 1e-6) or (self._q_last is not None and np.any(self._q_last != q)):
            self._last_motion_s = t
        self._q_last = np.array(q, dtype=np.float64)

    @property
    def last_motion_s(self) -> float:
        """Simulated time at which the arm's reported joints last moved, s."""
        return self._last_motion_s

    def camera_scene(self) -> Scene:
        """The scene as the camera sees it: only the produce still on the table.

        Instance ids in renders follow this scene's order; :meth:`table_indices` maps them back.
        """
        if not self._on_table and self._carried is None and self._restock is not None:
            self._restocks += 1
            self.load_scene(self._restock(self._restocks))
        board = self.board if self.board is not None else self.scene.board
        return replace(
            self.scene, produce=tuple(self._on_table[i] for i in sorted(self._on_table)), board=board
        )

    def table_indices(self) -> list[int]:
        """Scene indices of the produce on the table, in :meth:`camera_scene` order."""
        return sorted(self._on_table)

    @property
    def carried_index(self) -> int | None:
        return None if self._carried is None else self._carried[0]

    def carried_pose(self) -> NDArray[np.float64] | None:
        """``T_base_obj`` of the carried produce (it follows the TCP), or ``None``."""
        if self._carried is None:
            return None
        return self._tcp_pose() @ self._carried[1]

    # -- the fingers -------------------------------------------------------------------------

    def _enclosed(self, T_base_g: NDArray[np.float64], opening_m: float) -> tuple[int, float] | None:
        R, p = T_base_g[:3, :3], T_base_g[:3, 3]
        best: tuple[int, float, float] | None = None
        for i, prod in self._on_table.items():
            c_g = R.T @ (prod.center_base - p)
            r = float(np.max(prod.semi_axes_m))
            if (
                abs(c_g[1]) > self._finger_width / 2.0 + 0.6 * r
                or abs(c_g[2]) > self._pad_height / 2.0 + 0.6 * r
            ):
                continue
            width = support_width(prod, R[:, 0])
            # The object must fit in the opening with its centre between the fingers (closing
            # fingers push an off-centre object to the middle).
            if width > opening_m + 1e-4 or abs(c_g[0]) > opening_m / 2.0:
                continue
            dist = float(np.linalg.norm(c_g))
            if best is None or dist < best[2]:
                best = (i, width, dist)
        return None if best is None else (best[0], best[1])

    def command_fingers(self, width_m: float, speed_m_s: float, force_n: float) -> None:
        """Move the fingers toward ``width_m``: a close stops on the enclosed produce and takes it,
        an open lets the carried produce go (``force_n`` plays no part here)."""
        now = self._now()
        start = self.finger_width()
        self._fingers = _Fingers(now, start, float(width_m), float(speed_m_s))
        self._closing = None
        if width_m < start and self._carried is None:
            found = self._enclosed(self._tcp_pose(), start)
            if found is not None:
                self._closing = found[0]
                self._fingers.stop_m = found[1]
        elif width_m > start and self._carried is not None:
            self._release()

    def finger_width(self) -> float:
        """The opening now, m (taking the produce once the fingers reach it)."""
        w = self._fingers.width(self._now())
        if self._closing is not None and self._fingers.stop_m is not None and w <= self._fingers.stop_m:
            self._attach(self._closing)
            self._closing = None
        return w

    def finger_time(self) -> float:
        """The time the fingers' state belongs to: now (the fingers follow the clock), s."""
        return self._now()

    def finger_speed(self) -> float:
        """Rate of change of the opening now, m/s (0 once blocked or arrived)."""
        now = self._now()
        f = self._fingers
        if f.width(now) == f.width(now + 1e-3):
            return 0.0
        return math.copysign(f.speed_m_s, f.goal_m - f.start_m)

    def _attach(self, index: int) -> None:
        T_g = self._tcp_pose()
        prod = self._on_table.pop(index)
        T_obj = prod.T_base_obj
        if self._disturbance.probability > 0.0 and self._rng.uniform() < self._disturbance.probability:
            T_obj = self._disturbed(T_obj, T_g)
        self._carried = (index, invert_transform(T_g) @ T_obj)

    def _disturbed(self, T_obj: NDArray[np.float64], T_g: NDArray[np.float64]) -> NDArray[np.float64]:
        d = self._disturbance
        axis = np.cross(T_g[:3, 0], [0.0, 0.0, 1.0])
        if np.linalg.norm(axis) < 1e-6:
            axis = np.array([1.0, 0.0, 0.0])
        axis /= np.linalg.norm(axis)
        angle = math.radians(self._rng.uniform(-d.max_tilt_deg, d.max_tilt_deg))
        K = np.array([[0.0, -axis[2], axis[1]], [axis[2], 0.0, -axis[0]], [-axis[1], axis[0], 0.0]])
        R_tilt = np.eye(3) + math.sin(angle) * K + (1.0 - math.cos(angle)) * (K @ K)
        out = T_obj.copy()
        out[:3, :3] = R_tilt @ T_obj[:3, :3]
        shift = self._rng.uniform(-d.max_shift_m, d.max_shift_m, size=2)
        out[:2, 3] += shift
        return out

    def _release(self) -> None:
        assert self._carried is not None
        index, T_g_obj = self._carried
        self._carried = None
        T_obj = self._tcp_pose() @ T_g_obj
        prod = self.scene.produce[index].with_pose(T_obj)
        err = math.degrees(angle_between(prod.root_normal_base, [0.0, 0.0, -1.0]))
        holder_id: str | None = None
        offset = math.nan
        for hid, site in self.holders.items():
            d = float(np.linalg.norm(prod.center_base[:2] - site.p_g_star[:2]))
            if d <= site.radius_m + 0.02 and abs(prod.center_base[2] - site.p_g_star[2]) < 0.06:
                holder_id, offset = hid, d
                break
        if holder_id is None:
            reason = "dropped"
        elif offset > self.holders[holder_id].radius_m:
            reason = "outside_holder"
        elif err > self._success_tilt:
            reason = "not_root_down"
        else:
            reason = "ok"
        self.placed[index] = (holder_id, prod)
        self._released.append((index, holder_id, err, offset, reason))

    # -- judging -----------------------------------------------------------------------------

    async def wait_released_at_rest(self, poll_s: float = 0.02) -> bool:
        """A released produce is at rest at once here."""
        await asyncio.sleep(0)
        return True

    def judge(self, *, settled: bool = True, waited_s: float = 0.0) -> PickJudgement:
        """How the last release since the previous judgement ended (no collisions are detected)."""
        if not self._released:
            judgement = PickJudgement(
                False, "nothing_released", None, None, None, math.nan, math.nan, settled
            )
        else:
            index, holder, err, offset, reason = self._released[-1]
            kind = self.scene.produce[index].kind
            judgement = PickJudgement(reason == "ok", reason, index, kind, holder, err, offset, settled)
        self._released.clear()
        self.judgements.append(judgement)
        return judgement
