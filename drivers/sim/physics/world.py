"""The physical world of the simulated cell: MuJoCo makes every contact and judges every pick.

:class:`PhysicsWorld` owns one ``MjModel``/``MjData`` (:func:`~.model.build_world_model`) and
steps it only as the simulated robot reports its joints (:meth:`PhysicsWorld.follow`): every
reported state is a servo target, interpolated (cubic Hermite in position and velocity) over the
physics steps up to its time stamp, so the arm follows the trajectory the driver executes and
its contacts register (it never teleports). Everything else is dynamics: produce settle, fingers
push what they touch, a closing grasp can shift or turn the produce, a weak grasp slips, a released
produce falls into its cup and settles.

The world answers the simulated devices:

* the gripper commands the fingers (:meth:`command_fingers`: a target opening ramped at a speed,
  squeezing with at most a force) and reads their opening back (:meth:`finger_width`);
* the camera renders :meth:`camera_scene`: the produce on the table and in the gripper at their
  simulated poses (holder cups stand beside the table, out of the observation view, and are not
  drawn, so produce in them is left out too).

Each pick is judged from what happened, never from what the planner expected
(:meth:`judge`, after :meth:`wait_released_at_rest`):

* **collisions** — a robot part (link, camera, gripper body, finger) deeper than
  ``physics.collision_depth_m`` in the table or a holder; a produce other than the grasped one
  that a robot part touched and that moved farther than ``physics.moved_produce_m`` since the pick
  began. The grasped produce is the one between the pads when the fingers start to close (nearest
  the TCP), whatever the planner meant to grasp. Fingers touching it are not collisions;
* the **settled** pose of the produce that was released: success = its root within
  ``success_tilt_deg`` of straight down and its centre inside a cup; else ``not_root_down``,
  ``outside_holder``, ``dropped`` (it came to rest on the table), ``lost`` (off the table) or
  ``nothing_released``. A collision fails the pick as ``collision:<robot part>:<object>``.

A produce judged in a cup is then taken away with its cup (a filled cup moves on down the line
and an empty one takes its place), so every placement lands in an empty cup.
"""

from __future__ import annotations

import asyncio
import math
from collections.abc import Awaitable, Callable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import Any, Final

import mujoco
import numpy as np
from numpy.typing import NDArray

from rog_cell.cell.pose import angle_between, pos_quat_to_transform

from ..board import BoardPlane
from ..scene import Fixture, Produce, Scene
from .model import CellLayout, HolderCradle, HolderCup, WorldModel, build_world_model

__all__ = ["Collision", "PickJudgement", "PhysicsWorld"]

_ROLE_CODES: Final = {"table": 0, "floor": 1, "holder": 2, "robot": 3, "finger": 4, "produce": 5}
_QUIESCENT_SPEED: Final = 1e-4
"""Below this speed (m/s, rad/s) of every body, with nothing driven to move, the world holds
its state instead of stepping (a produce creeping slower would move under 0.2 mm in 2 s)."""
_GRASP_REACH_M: Final = 0.05
"""A close whose pads enclose no produce still targets the produce nearest the TCP within this, m."""
_LOST_BELOW_M: Final = 0.05
"""A produce whose centre is this far below the table top has left the table (``lost``)."""


@dataclass(frozen=True, slots=True)
class Collision:
    """One collision of a pick: which robot part hit what, how deep (or how far it moved a produce).

    Attributes:
        link: the robot part (``link1`` … ``link6``, ``camera``, ``gripper``, ``finger_left``,
            ``finger_right``).
        object: ``table``, ``holder:<id>`` or ``produce:<i>``.
        depth_m: deepest penetration (table, holder), or how far the produce moved, m.
        position_m: (3,) where, ``base`` (the deepest contact point, or the produce's centre).
        time_s: simulated time of the deepest contact (or of the judgement), s.
    """

    link: str
    object: str
    depth_m: float
    position_m: tuple[float, float, float]
    time_s: float

    @property
    def key(self) -> str:
        return f"collision:{self.link}:{self.object}"

    def to_json(self) -> dict[str, Any]:
        return {
            "link": self.link,
            "object": self.object,
            "depth_m": self.depth_m,
            "position_m": list(self.position_m),
            "time_s": self.time_s,
        }


@dataclass
class PickJudgement:
    """How one pick ended in the world.

    Attributes:
        success: no collision, and the released produce settled root-down inside a cup.
        reason: ``ok`` or why not (see the module docstring).
        produce_index: the grasped produce (scene index), or ``None``.
        kind: its kind.
        holder: the cup it settled in, or ``None``.
        root_down_error_deg: its settled root's angle from straight down (``nan`` if none).
        offset_m: its horizontal distance from the cup's axis (``nan`` outside any cup).
        settled: it came to rest within ``physics.settle_max_s`` of the release.
        collisions: every collision of the pick.
        waited_s: how long the judge waited after the attempt for the produce to settle, s
            (simulated time the cell would not have spent).
        peak_grip_force_n: the largest squeeze of one finger on a produce during the attempt
            (the normal forces of its contacts with the produce, summed), N.
        drop_height_m: the largest fall of a released produce's lowest point, from where it was
            let go to where it came to rest (into the cup, or a cradle on the way), m; ``nan``
            without a release.
    """

    success: bool
    reason: str
    produce_index: int | None
    kind: str | None
    holder: str | None
    root_down_error_deg: float
    offset_m: float
    settled: bool
    collisions: list[Collision] = field(default_factory=list)
    waited_s: float = 0.0
    peak_grip_force_n: float = 0.0
    drop_height_m: float = math.nan

    def to_json(self) -> dict[str, Any]:
        def num(v: float) -> float | None:
            return None if math.isnan(v) else v

        return {
            "success": self.success,
            "reason": self.reason,
            "produce_index": self.produce_index,
            "kind": self.kind,
            "holder": self.holder,
            "root_down_error_deg": num(self.root_down_error_deg),
            "offset_m": num(self.offset_m),
            "settled": self.settled,
            "collisions": [c.to_json() for c in self.collisions],
            "waited_s": self.waited_s,
            "peak_grip_force_n": self.peak_grip_force_n,
            "drop_height_m": num(self.drop_height_m),
        }


@dataclass
class _FingerCommand:
    t0: float
    start_m: float
    goal_m: float
    speed_m_s: float

    def target(self, t: float) -> float:
        span = self.goal_m - self.start_m
        travel = self.speed_m_s * max(0.0, t - self.t0)
        return self.goal_m if travel >= abs(span) else self.start_m + math.copysign(travel, span)


def _as_index(ids: Sequence[int]) -> slice | NDArray[np.int64]:
    """A slice when ``ids`` are consecutive (cheap to index with every step), else an index array."""
    if ids and list(ids) == list(range(ids[0], ids[0] + len(ids))):
        return slice(ids[0], ids[0] + len(ids))
    return np.asarray(ids, dtype=np.int64)


class PhysicsWorld:
    """The simulated cell's physics (see the module docstring).

    Args:
        layout: table, holders, mounts, fingers, contact parameters, produce profiles.
        scene: the table's first scene; its produce poses should be settled
            (:func:`~rog_cell.drivers.sim.settle.settle_scene`).
        q0: (6,) the arm's joints at the start, rad.
        success_tilt_deg: root-down tolerance of a successful placement.
        restock: when set, an empty table is refilled with ``restock(n)`` (n = 1, 2, ...) the
            next time the camera looks, like a feeder.
        sleep: sleeps simulated seconds (the cell's clock), for :meth:`wait_released_at_rest`.
    """

    def __init__(
        self,
        layout: CellLayout,
        scene: Scene,
        *,
        q0: Sequence[float],
        success_tilt_deg: float = 20.0,
        restock: Callable[[int], Scene] | None = None,
        sleep: Callable[[float], Awaitable[None]] = asyncio.sleep,
    ) -> None:
        self.layout = layout
        self._success_tilt = success_tilt_deg
        self._restock = restock
        self._restocks = 0
        self._sleep = sleep
        self.board: BoardPlane | None = None
        """A printed board lying on the table (calibration), seen by the camera in every scene."""
        self.judgements: list[PickJudgement] = []
        self._time0 = 0.0
        self._q_arm = np.asarray(q0, dtype=np.float64).reshape(6).copy()
        self._qd_arm = np.zeros(6)
        self._target: tuple[float, NDArray[np.float64], NDArray[np.float64]] | None = None
        self._fingers = _FingerCommand(0.0, layout.stroke_m, layout.stroke_m, 1.0)
        self._finger_force = 1.0
        self._last_motion_s = -math.inf
        self.load_scene(scene)

    # -- model lifecycle -------------------------------------------------------------------

    def load_scene(self, scene: Scene) -> None:
        """Put a new scene on the table (produce carried or in cups are taken away)."""
        self.scene = scene
        self._shapes: list[Produce] = list(scene.produce)
        self._build([p.T_base_obj for p in self._shapes])

    def set_holders(
        self, holders: Mapping[str, HolderCup], cradles: Mapping[str, HolderCradle] | None = None
    ) -> None:
        """Rebuild the cups and the cradles (holders were taught or changed; ``None`` keeps the
        cradles); produce keep their poses."""
        self.layout = replace(
            self.layout,
            holders=dict(holders),
            cradles=dict(self.layout.cradles if cradles is None else cradles),
        )
        self._build([self.produce_pose(i) for i in range(len(self._shapes))], gone=set(self._gone))

    def _build(self, poses: Sequence[NDArray[np.float64]], gone: set[int] | None = None) -> None:
        old = getattr(self, "_data", None)
        if old is not None:
            self._time0 = self.time
            self._q_arm = np.array([old.qpos[a] for a in self._wm.arm_qpos])
            self._qd_arm = np.array([old.qvel[a] for a in self._wm.arm_dof])
            width = self.finger_width()
        else:
            width = self.layout.stroke_m
        shapes = [p.with_pose(T) for p, T in zip(self._shapes, poses, strict=True)]
        self._wm: WorldModel = build_world_model(self.layout, shapes, q_ref=self._q_arm)
        self._model = self._wm.model
        self._data = mujoco.MjData(self._model)
        self._ghost = mujoco.MjData(self._model)
        """The arm where the robot reports it (the kinematic pose), for penetrations a blocked
        arm would hide (see :meth:`_ghost_check`)."""
        m, d, wm = self._model, self._data, self._wm
        for k in range(6):
            d.qpos[wm.arm_qpos[k]] = self._q_arm[k]
            d.qvel[wm.arm_dof[k]] = self._qd_arm[k]
            d.ctrl[wm.arm_act[k]] = self._q_arm[k] + wm.arm_lead_s[k] * self._qd_arm[k]
        for k in range(2):
            d.qpos[wm.finger_qpos[k]] = width / 2.0
            d.ctrl[wm.finger_act[k]] = width / 2.0
        self._fingers = _FingerCommand(self.time, width, width, self._fingers.speed_m_s)
        self._set_finger_force(self._finger_force)
        self._stirred = True
        mujoco.mj_forward(m, d)
        self._role = np.array([_ROLE_CODES[r] for r in wm.geom_role], dtype=np.int64)
        self._fixtures: tuple[Fixture, ...] | None = None
        self._robot_geom = (self._role == _ROLE_CODES["robot"]) | (self._role == _ROLE_CODES["finger"])
        self._arm_act = _as_index(wm.arm_act)
        self._finger_act = _as_index(wm.finger_act)
        self._arm_dof = _as_index(wm.arm_dof)
        self._arm_qpos = _as_index(wm.arm_qpos)
        self._labels = wm.geom_label
        self._robot_in_contact = False
        self._rest_since = np.full(len(shapes), math.nan)
        self._gone: set[int] = set()
        for i in gone or ():
            self._take_away(i)
        self._begin_episode()

    # -- time and stepping -----------------------------------------------------------------

    @property
    def time(self) -> float:
        """Simulated time of the world, s (the cell's clock)."""
        return self._time0 + float(self._data.time)

    @property
    def last_motion_s(self) -> float:
        """Simulated time at which the arm's reported joints last moved, s."""
        return self._last_motion_s

    def follow(self, t: float, q: NDArray[np.float64], qd: NDArray[np.float64]) -> None:
        """The robot reports joints ``q`` (rad) and velocities ``qd`` (rad/s) at time ``t`` (s):
        step the world up to ``t``, the arm servos tracking the reported motion.

        Between two reports the servo target is the cubic Hermite spline through both (position
        and velocity); its acceleration, through the joint-space inertia, plus the Coriolis and
        centrifugal forces of the current motion are fed forward, so the servos correct only the
        residue (gravity is compensated by the bodies' ``gravcomp``). The targets of the span's
        steps are computed together; each step only copies its row.
        """
        q = np.asarray(q, dtype=np.float64)
        qd = np.asarray(qd, dtype=np.float64)
        if self._target is None:
            # The first report sets the world's clock: nothing happened before the robot spoke.
            self._time0 = t - float(self._data.time)
            self._target = (t, q, qd)
        t_prev, q_prev, qd_prev = self._target
        if np.any(np.abs(qd) > 1e-6) or np.any(q_prev != q):
            self._last_motion_s = t
        m, d, wm = self._model, self._data, self._wm
        dt = float(m.opt.timestep)
        t_now = self.time
        n = int(math.floor((t - t_now) / dt + 0.5))
        if n > 0 and self._quiescent(t_prev, q_prev, qd_prev, q, qd, t_now + n * dt):
            # Nothing moves and nothing is driven to move: the state stays as it is.
            d.time += n * dt
        elif n > 0:
            # Step k starts at t_now + k·dt: the servos act on the state at the step's start.
            tau = t_now + dt * np.arange(n)
            h = t - t_prev
            if h > 1e-9:
                sv = np.clip((tau - t_prev) / h, 0.0, 1.0)[:, None]
                a1 = h * qd_prev
                a2 = 3.0 * (q - q_prev) - h * (2.0 * qd_prev + qd)
                a3 = 2.0 * (q_prev - q) + h * (qd_prev + qd)
                qs = q_prev + sv * (a1 + sv * (a2 + sv * a3))
                qds = (a1 + sv * (2.0 * a2 + 3.0 * sv * a3)) / h
                qdds = (2.0 * a2 + 6.0 * sv * a3) / (h * h)
            else:
                qs = np.broadcast_to(q, (n, 6))
                qds = np.broadcast_to(qd, (n, 6))
                qdds = np.zeros((n, 6))
            ctrl = qs + wm.arm_lead_s * qds
            M = np.zeros((m.nv, m.nv))
            mujoco.mj_fullM(m, d, M)
            arm = self._arm_dof
            ff = qdds @ M[arm, arm].T + (d.qfrc_bias[arm] - d.qfrc_passive[arm])
            fingers = np.array([self._fingers.target(x) / 2.0 for x in tau])
            arm_act, finger_act = self._arm_act, self._finger_act
            last = n - 1
            for k in range(n):
                d.ctrl[arm_act] = ctrl[k]
                d.ctrl[finger_act] = fingers[k]
                d.qfrc_applied[arm] = ff[k]
                mujoco.mj_step(m, d)
                # Contacts are looked at every step while the robot touches something, else once a
                # report (a touch that starts and ends between two reports, 8 ms, goes unseen).
                if d.ncon and (self._robot_in_contact or k == last):
                    self._monitor()
            self._stirred = False
            self._ghost_check(q)
        self._target = (t, q, qd)

    def _quiescent(
        self,
        t_prev: float,
        q_prev: NDArray[np.float64],
        qd_prev: NDArray[np.float64],
        q: NDArray[np.float64],
        qd: NDArray[np.float64],
        t_end: float,
    ) -> bool:
        """Whether the coming steps would change nothing: the arm holds still where it is, the
        fingers' target and force stand (no command since the last step), and no body moves
        faster than ``_QUIESCENT_SPEED``."""
        if self._stirred or np.any(q != q_prev) or np.any(qd != 0.0) or np.any(qd_prev != 0.0):
            return False
        f = self._fingers
        if f.target(self.time) != f.target(t_end):
            return False
        return float(np.max(np.abs(self._data.qvel))) < _QUIESCENT_SPEED

    # -- fingers ---------------------------------------------------------------------------

    def _set_finger_force(self, force_n: float) -> None:
        self._finger_force = float(force_n)
        for a in self._wm.finger_act:
            self._model.actuator_forcerange[a] = (-self._finger_force, self._finger_force)

    def command_fingers(self, width_m: float, speed_m_s: float, force_n: float) -> None:
        """Drive the opening toward ``width_m`` at ``speed_m_s``, pushing with at most ``force_n``.

        A close starts a new pick's grasp: the produce between the pads nearest the TCP is the
        grasped one; an open while a produce is held releases it.
        """
        start = self.finger_width()  # the fingers move on from where they are
        if width_m < start - 1e-6:
            self._grasp_target = self._between_pads()
        elif width_m > start + 1e-6:
            held = self.held_index()
            if held is not None:
                self._note_drop()  # an earlier release has come to rest by now
                self._released = (held, self.time)
                self._release_low_z = self._lowest_z(held)
        self._fingers = _FingerCommand(self.time, start, float(width_m), float(speed_m_s))
        self._set_finger_force(force_n)
        self._stirred = True

    def finger_width(self) -> float:
        """Opening between the pads, m."""
        d = self._data
        return float(sum(d.qpos[a] for a in self._wm.finger_qpos))

    def finger_time(self) -> float:
        """The time the fingers' state belongs to: the world's (its last step), s."""
        return self.time

    def finger_speed(self) -> float:
        """Rate of change of the opening, m/s."""
        d = self._data
        return float(sum(d.qvel[a] for a in self._wm.finger_dof))

    def finger_target(self) -> float:
        """The opening the finger servos aim at now, m."""
        return self._fingers.target(self.time)

    def held_index(self) -> int | None:
        """The produce touched by both fingers, or ``None``."""
        d = self._data
        n = d.ncon
        if n == 0:
            return None
        geom = d.contact.geom[:n]
        touched: dict[int, set[str]] = {}
        for g0, g1 in geom:
            for a, b in ((g0, g1), (g1, g0)):
                if self._role[a] == _ROLE_CODES["finger"] and self._role[b] == _ROLE_CODES["produce"]:
                    touched.setdefault(int(self._wm.geom_produce[b]), set()).add(self._labels[a])
        both = [j for j, fingers in touched.items() if len(fingers) == 2]
        return both[0] if both else None

    def touched_by_fingers(self, i: int) -> bool:
        """Whether a finger touches produce ``i`` now."""
        d = self._data
        n = d.ncon
        if n == 0:
            return False
        geom = d.contact.geom[:n]
        roles = self._role[geom]
        finger = roles == _ROLE_CODES["finger"]
        owner = self._wm.geom_produce[geom]
        return bool(np.any((finger[:, 0] & (owner[:, 1] == i)) | (finger[:, 1] & (owner[:, 0] == i))))

    def _between_pads(self) -> int | None:
        """The produce being grasped as the fingers start to close: the one whose centre lies
        between the pads (in the TCP frame) nearest the TCP, else the one nearest the TCP within
        ``_GRASP_REACH_M`` (a grasp that misses still has a target), else ``None``."""
        T_g = self.tcp_pose()
        R, p = T_g[:3, :3], T_g[:3, 3]
        half_open = self.finger_width() / 2.0
        f = self.layout.fingers
        between: tuple[float, int] | None = None
        near: tuple[float, int] | None = None
        for i, shape in enumerate(self._shapes):
            c = R.T @ (self.produce_pose(i)[:3, 3] - p)
            r = float(np.max(shape.semi_axes_m))
            dist = float(np.linalg.norm(c))
            if abs(c[0]) < half_open and abs(c[1]) < f.width_m / 2 + r and abs(c[2]) < f.pad_height_m / 2 + r:
                if between is None or dist < between[0]:
                    between = (dist, i)
            if dist < _GRASP_REACH_M and (near is None or dist < near[0]):
                near = (dist, i)
        best = between or near
        return None if best is None else best[1]

    # -- poses -----------------------------------------------------------------------------

    def push_produce(self, i: int, dx_m: float, dy_m: float) -> None:
        """Something outside the cell moves produce ``i`` across the table by ``(dx, dy)`` (m,
        ``base``), at rest where it ends (a hand, a jolt of the table)."""
        a, b = self._wm.produce_qpos[i], self._wm.produce_dof[i]
        self._data.qpos[a] += dx_m
        self._data.qpos[a + 1] += dy_m
        self._data.qvel[b : b + 6] = 0.0
        mujoco.mj_forward(self._model, self._data)
        self._stirred = True

    def produce_pose(self, i: int) -> NDArray[np.float64]:
        """``T_base_obj`` of produce ``i`` now."""
        a = self._wm.produce_qpos[i]
        qpos = self._data.qpos
        return pos_quat_to_transform(qpos[a : a + 3], qpos[a + 3 : a + 7])

    def produce_speed(self, i: int) -> tuple[float, float]:
        """Linear (m/s) and angular (rad/s) speed of produce ``i``."""
        a = self._wm.produce_dof[i]
        v = self._data.qvel[a : a + 6]
        return float(np.linalg.norm(v[:3])), float(np.linalg.norm(v[3:]))

    def tcp_pose(self) -> NDArray[np.float64]:
        """``T_base_g`` of the simulated arm now (its joints, not the reported ones)."""
        d, b = self._data, self._wm.flange_body
        mujoco.mj_kinematics(self._model, d)
        T = np.eye(4)
        T[:3, :3] = d.xmat[b].reshape(3, 3)
        T[:3, 3] = d.xpos[b]
        return T @ self.layout.T_co_g

    def arm_joints(self) -> NDArray[np.float64]:
        """The simulated arm's joints now, rad."""
        return np.array([self._data.qpos[a] for a in self._wm.arm_qpos])

    def cup_of(self, i: int) -> tuple[str, float] | None:
        """``(holder id, horizontal offset from its axis)`` if produce ``i`` is in a cup."""
        if i in self._gone:
            return None
        c = self.produce_pose(i)[:3, 3]
        for hid, cup in self.layout.holders.items():
            offset = float(np.hypot(*(c[:2] - cup.p_g_star[:2])))
            if (
                offset <= cup.radius_m + 0.01
                and cup.floor_z - 0.01 <= c[2] <= cup.floor_z + cup.depth_m + 0.03
            ):
                return hid, offset
        return None

    def on_table(self, i: int) -> bool:
        """Whether produce ``i`` lies on the table top (not lost, not in a cup, not held up high)."""
        if i in self._gone:
            return False
        c = self.produce_pose(i)[:3, 3]
        t = self.layout.table
        inside = abs(c[0] - t.center_m[0]) <= t.size_m[0] / 2 and abs(c[1] - t.center_m[1]) <= t.size_m[1] / 2
        return inside and c[2] > t.height_m - _LOST_BELOW_M and self.cup_of(i) is None

    def lost(self, i: int) -> bool:
        """Whether produce ``i`` fell off the table."""
        if i in self._gone:
            return False
        return float(self.produce_pose(i)[2, 3]) < self.layout.table.height_m - _LOST_BELOW_M

    # -- what the camera sees --------------------------------------------------------------

    def in_cradle(self, i: int) -> str | None:
        """The cradle produce ``i`` rests in (or is being set into), or ``None``."""
        if i in self._gone:
            return None
        c = self.produce_pose(i)[:3, 3]
        for cid, cr in self.layout.cradles.items():
            p = cr.T_base_cr[:3, :3].T @ (c - cr.T_base_cr[:3, 3])
            if (
                abs(p[0]) <= cr.length_m / 2 + 0.04
                and abs(p[1]) <= 0.06
                and -0.01 <= p[2] <= cr.face_height_m + 0.06
            ):
                return cid
        return None

    def visible_indices(self) -> list[int]:
        """Scene indices of the produce the camera can see: every one still in the cell (on the
        table, held, in a cradle or in a cup not yet taken away), none that fell to the floor."""
        return [i for i in range(len(self._shapes)) if i not in self._gone and not self.lost(i)]

    def fixtures(self) -> tuple[Fixture, ...]:
        """The cups and cradles as the camera sees them: every box of theirs as built, every
        cylinder (a cup's floor, a post) as its bounding box."""
        if self._fixtures is None:
            m, d = self._model, self._data
            out = []
            for g in np.flatnonzero(self._role == _ROLE_CODES["holder"]).tolist():
                size = m.geom_size[g]
                if m.geom_type[g] == mujoco.mjtGeom.mjGEOM_BOX:
                    half = size.copy()
                elif m.geom_type[g] == mujoco.mjtGeom.mjGEOM_CYLINDER:
                    half = np.array([size[0], size[0], size[1]])
                else:
                    continue
                T = np.eye(4)
                T[:3, :3] = d.geom_xmat[g].reshape(3, 3)
                T[:3, 3] = d.geom_xpos[g]
                out.append(Fixture(T, half))
            self._fixtures = tuple(out)
        return self._fixtures

    def table_indices(self) -> list[int]:
        """Scene indices of the produce on the table (in :meth:`camera_scene` order)."""
        return self.visible_indices()

    def camera_scene(self) -> Scene:
        """The scene as the camera sees it now (see the module docstring); an empty table is
        restocked first when a feeder is set."""
        waiting = any(self.on_table(i) or self.in_cradle(i) for i in range(len(self._shapes)))
        if self._restock is not None and not waiting:
            if self.held_index() is None:
                self._restocks += 1
                self.load_scene(self._restock(self._restocks))
        produce = tuple(self._shapes[i].with_pose(self.produce_pose(i)) for i in self.visible_indices())
        board = self.board if self.board is not None else self.scene.board
        return replace(self.scene, produce=produce, board=board, fixtures=self.fixtures())

    # -- judging ---------------------------------------------------------------------------

    def _begin_episode(self) -> None:
        n = len(self._shapes)
        self._ref_positions = np.array([self.produce_pose(i)[:3, 3] for i in range(n)]).reshape(n, 3)
        self._touched: dict[int, set[str]] = {}
        self._hits: dict[tuple[str, str], Collision] = {}
        self._grasp_target: int | None = None
        self._released: tuple[int, float] | None = None
        self._release_low_z = math.nan
        self._peak_grip_n = 0.0
        self._max_drop_m = math.nan

    def _lowest_z(self, i: int) -> float:
        """Base z of produce ``i``'s lowest point now, m."""
        T = self.produce_pose(i)
        return float(T[2, 3]) + self._shapes[i].lowest_point_offset_m(T[:3, :3])

    def _note_drop(self) -> None:
        """The fall of the last release's produce, from its lowest point when let go to now."""
        if self._released is None or math.isnan(self._release_low_z):
            return
        i = self._released[0]
        if i in self._gone:
            return
        drop = max(0.0, self._release_low_z - self._lowest_z(i))
        self._max_drop_m = drop if math.isnan(self._max_drop_m) else max(self._max_drop_m, drop)
        self._release_low_z = math.nan

    def _monitor(self) -> None:
        """After a step with contacts: robot penetrations into the table and holders, robot
        touches of produce."""
        d = self._data
        n = d.ncon
        geom = d.contact.geom[:n]
        robotish = self._robot_geom[geom]
        involved = robotish[:, 0] ^ robotish[:, 1]
        self._robot_in_contact = bool(involved.any())
        if not self._robot_in_contact:
            return
        roles = self._role[geom]
        envish = roles <= _ROLE_CODES["holder"]
        producish = roles == _ROLE_CODES["produce"]
        pair_env = involved & (envish[:, 0] | envish[:, 1])
        pair_prod = involved & (producish[:, 0] | producish[:, 1])
        if pair_env.any():
            dist = d.contact.dist[:n]
            for k in np.flatnonzero(pair_env & (dist < -self.layout.physics.collision_depth_m)):
                self._record_hit(
                    int(geom[k, 0]), int(geom[k, 1]), bool(robotish[k, 0]), float(-dist[k]), d.contact.pos[k]
                )
        squeeze: dict[int, float] = {}
        force = np.zeros(6)
        for k in np.flatnonzero(pair_prod):
            g0, g1 = int(geom[k, 0]), int(geom[k, 1])
            rob, prod = (g0, g1) if robotish[k, 0] else (g1, g0)
            self._touched.setdefault(int(self._wm.geom_produce[prod]), set()).add(self._labels[rob])
            if self._role[rob] == _ROLE_CODES["finger"]:
                mujoco.mj_contactForce(self._model, d, int(k), force)
                squeeze[rob] = squeeze.get(rob, 0.0) + abs(float(force[0]))
        if squeeze:
            self._peak_grip_n = max(self._peak_grip_n, max(squeeze.values()))

    def _ghost_check(self, q: NDArray[np.float64]) -> None:
        """Robot parts at the **reported** joints against the table and the holders.

        A soft contact lets a kinematically driven part into the table by less than where the robot
        put it: an arm blocked by the table penetrates it little while its reported pose is deep
        inside. So the reported pose is checked too, with the fingers where they physically are;
        the deeper of the two penetrations counts.
        """
        m, d, g = self._model, self._data, self._ghost
        g.qpos[:] = d.qpos
        g.qpos[self._arm_qpos] = q
        mujoco.mj_kinematics(m, g)
        mujoco.mj_collision(m, g)
        n = g.ncon
        if n == 0:
            return
        geom = g.contact.geom[:n]
        robotish = self._robot_geom[geom]
        involved = robotish[:, 0] ^ robotish[:, 1]
        if not involved.any():
            return
        roles = self._role[geom]
        envish = roles <= _ROLE_CODES["holder"]
        dist = g.contact.dist[:n]
        hit = involved & (envish[:, 0] | envish[:, 1]) & (dist < -self.layout.physics.collision_depth_m)
        for k in np.flatnonzero(hit):
            self._record_hit(
                int(geom[k, 0]), int(geom[k, 1]), bool(robotish[k, 0]), float(-dist[k]), g.contact.pos[k]
            )

    def _record_hit(
        self, g0: int, g1: int, first_is_robot: bool, depth: float, pos: NDArray[np.float64]
    ) -> None:
        rob, env = (g0, g1) if first_is_robot else (g1, g0)
        key = (self._labels[rob], self._labels[env])
        old = self._hits.get(key)
        if old is None or depth > old.depth_m:
            where = (float(pos[0]), float(pos[1]), float(pos[2]))
            self._hits[key] = Collision(key[0], key[1], depth, where, self.time)

    def _take_away(self, i: int) -> None:
        """Produce ``i`` leaves the cell with its cup: parked far off, floating, touching nothing."""
        m, d = self._model, self._data
        a, b = self._wm.produce_qpos[i], self._wm.produce_dof[i]
        d.qpos[a : a + 3] = (5.0, 5.0 + 0.2 * i, 1.0)
        d.qpos[a + 3 : a + 7] = (1.0, 0.0, 0.0, 0.0)
        d.qvel[b : b + 6] = 0.0
        m.body_gravcomp[self._wm.produce_body[i]] = 1.0
        self._gone.add(i)
        self._stirred = True

    def at_rest(self, i: int) -> bool:
        """Whether produce ``i`` has been still for ``physics.rest_time_s``."""
        phys = self.layout.physics
        v, w = self.produce_speed(i)
        if v < phys.rest_speed_m_s and w < phys.rest_angular_rad_s:
            if math.isnan(self._rest_since[i]):
                self._rest_since[i] = self.time
            return self.time - self._rest_since[i] >= phys.rest_time_s
        self._rest_since[i] = math.nan
        return False

    async def wait_released_at_rest(self, poll_s: float = 0.02) -> bool:
        """Wait (simulated time) until the released produce has come to rest, at most
        ``physics.settle_max_s`` after its release; returns whether it did."""
        if self._released is None:
            return True
        index, t_release = self._released
        while self.touched_by_fingers(index) or not self.at_rest(index):
            if self.time - t_release > self.layout.physics.settle_max_s:
                return False
            await self._sleep(poll_s)
        return True

    def judge(self, *, settled: bool = True, waited_s: float = 0.0) -> PickJudgement:
        """Judge the pick since the last judgement (see the module docstring) and begin the next."""
        self._note_drop()
        collisions = sorted(self._hits.values(), key=lambda c: -c.depth_m)
        grasped = self._grasp_target
        if self._released is not None:
            grasped = self._released[0]
        for j, parts in sorted(self._touched.items()):
            if j == grasped:
                continue
            moved = float(np.linalg.norm(self.produce_pose(j)[:3, 3] - self._ref_positions[j]))
            if moved > self.layout.physics.moved_produce_m:
                link = sorted(parts)[0]
                c = tuple(float(v) for v in self.produce_pose(j)[:3, 3])
                collisions.append(Collision(link, f"produce:{j}", moved, c, self.time))  # type: ignore[arg-type]
        kind = None if grasped is None else self._shapes[grasped].kind
        holder: str | None = None
        err = offset = math.nan
        if self._released is None or grasped is None:
            reason = "nothing_released"
        else:
            T = self.produce_pose(grasped)
            err = math.degrees(angle_between(T[:3, 2], [0.0, 0.0, -1.0]))
            cup = self.cup_of(grasped)
            if cup is not None:
                holder, offset = cup
                radius = self.layout.holders[holder].radius_m
                reason = (
                    "outside_holder"
                    if offset > radius
                    else ("not_root_down" if err > self._success_tilt else "ok")
                )
            elif self.lost(grasped):
                reason = "lost"
            else:
                reason = "dropped"
        if collisions:
            reason = collisions[0].key
        if holder is not None and grasped is not None:
            self._take_away(grasped)
        judgement = PickJudgement(
            success=reason == "ok",
            reason=reason,
            produce_index=grasped,
            kind=kind,
            holder=holder,
            root_down_error_deg=err,
            offset_m=offset,
            settled=settled,
            collisions=collisions,
            waited_s=waited_s,
            peak_grip_force_n=self._peak_grip_n,
            drop_height_m=self._max_drop_m,
        )
        self.judgements.append(judgement)
        self._begin_episode()
        return judgement
