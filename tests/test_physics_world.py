"""The physical world (MuJoCo): settled scenes, contacts, collisions, release and judgement.

The tests drive :class:`PhysicsWorld` directly as the simulated robot would: joint states at the
control rate along planned joint motions (:func:`_drive`), finger commands as the gripper sends
them. Nothing here reads the planner's estimates: poses come from the world's own produce.
"""

from __future__ import annotations

import asyncio
import math

import numpy as np
import pytest

from rog_cell.assembly import cell_layout
from rog_cell.cell.config import CellConfig, load_config
from rog_cell.cell.kinematics import Fr5Model, fk_flange, ik_nearest, load_fr5_model
from rog_cell.cell.motion import CartesianLimits, fr5_joint_limits, plan_joint_motion, plan_linear_motion
from rog_cell.cell.motion.fr5_line_kinematics import Fr5LineKinematics
from rog_cell.cell.pose import make_transform, rot_x, rot_y, rot_z, rotation_angle
from rog_cell.drivers.sim.physics.model import CellLayout
from rog_cell.drivers.sim.physics.world import PhysicsWorld
from rog_cell.drivers.sim.scene import Scene, make_onion, make_tomato, random_lighting, random_table
from rog_cell.drivers.sim.settle import settle_produce, settle_scene

RATE_HZ = 125.0


@pytest.fixture(scope="module")
def config() -> CellConfig:
    return load_config(None)


@pytest.fixture(scope="module")
def fr5(config: CellConfig) -> Fr5Model:
    return load_fr5_model(config)


@pytest.fixture(scope="module")
def layout(config: CellConfig, fr5: Fr5Model) -> CellLayout:
    return cell_layout(config, fr5)


def _tilt_deg(T: np.ndarray) -> float:
    """The root axis' angle from straight up, degrees."""
    return math.degrees(math.acos(max(-1.0, min(1.0, float(T[2, 2])))))


def _scene(produce: tuple, seed: int = 0) -> Scene:
    rng = np.random.default_rng(seed)
    return Scene(table=random_table(rng, 0.0), lighting=random_lighting(rng), produce=produce, seed=seed)


class _Arm:
    """Reports joints to a world at the control rate, as the simulated robot does."""

    def __init__(self, world: PhysicsWorld, config: CellConfig, fr5: Fr5Model) -> None:
        self.world = world
        self.fr5 = fr5
        self.limits = fr5_joint_limits(fr5, config.motion)
        self.cartesian = CartesianLimits.from_config(config.motion)
        self.line_kinematics = Fr5LineKinematics(fr5)
        self.q = np.asarray(config.motion.home_joints_rad, dtype=np.float64)
        self.t = 0.0
        world.follow(self.t, self.q, np.zeros(6))

    def wait(self, seconds: float) -> None:
        for _ in range(int(round(seconds * RATE_HZ))):
            self.t += 1.0 / RATE_HZ
            self.world.follow(self.t, self.q, np.zeros(6))

    def move_to(self, T_base_g: np.ndarray) -> None:
        """A joint motion to the flange pose that puts the TCP at ``T_base_g``."""
        T_co = T_base_g @ np.linalg.inv(self.fr5.T_co_g)
        ik = ik_nearest(self.fr5, T_co, self.q)
        assert ik.ok and ik.q is not None, ik.message
        self._play(plan_joint_motion(self.q, ik.q, self.limits))

    def line_to(self, T_base_g: np.ndarray) -> None:
        """A straight TCP move to ``T_base_g`` (as the planner's descents and lifts)."""
        motion = plan_linear_motion(
            self.q, T_base_g, self.line_kinematics, self.limits, self.cartesian, T_co_tcp=self.fr5.T_co_g
        )
        assert motion.kind == "line", motion.detail
        self._play(motion.line)

    def _play(self, trajectory: object) -> None:
        samples = trajectory.sample(RATE_HZ)  # type: ignore[attr-defined]
        for k in range(1, len(samples)):
            self.world.follow(self.t + samples.t[k], samples.q[k], samples.qd[k])
        self.t += samples.t[-1]
        self.q = samples.q[-1].copy()


def _top_down(p: np.ndarray, yaw: float = 0.0) -> np.ndarray:
    """A TCP pose at ``p`` approaching straight down (z_g = -z_base), closing axis at ``yaw``."""
    return make_transform(rot_z(yaw) @ rot_x(math.pi), p)


def test_a_dropped_tomato_comes_to_rest_on_a_flat_side(layout: CellLayout, config: CellConfig) -> None:
    tilts = []
    for seed in range(30):
        scene, report = settle_scene(layout, seed, config.sim.scene, count=1, kind="tomato")
        assert report.at_rest
        tilts.append(_tilt_deg(scene.produce[0].T_base_obj))
    flat = [t for t in tilts if t <= 25.0 or t >= 155.0]
    assert len(flat) >= 0.9 * len(tilts), tilts
    # Both flat sides occur: stem up and stem down.
    assert any(t <= 25.0 for t in tilts) and any(t >= 155.0 for t in tilts)


def _onion_pose(T: np.ndarray, p) -> str:
    """How an onion rests: on its root plate, on its neck (root up) or on its side."""
    tilt = _tilt_deg(T)
    if tilt >= 150.0:
        return "plate"
    if tilt <= 60.0:
        return "neck"
    return "side"


def test_an_onion_comes_to_rest_in_a_stable_pose_and_stays_there(
    layout: CellLayout, config: CellConfig
) -> None:
    poses = []
    for seed in range(16):
        scene, report = settle_scene(layout, seed, config.sim.scene, count=1, kind="onion")
        assert report.at_rest
        onion = scene.produce[0]
        poses.append(_onion_pose(onion.T_base_obj, onion))
        later, _ = settle_produce(layout, scene.produce, max_s=1.0)
        moved = float(np.linalg.norm(later[0].center_base - onion.center_base))
        turned = math.degrees(
            math.acos(max(-1.0, min(1.0, float(later[0].root_normal_base @ onion.root_normal_base))))
        )
        assert moved < 0.002 and turned < 3.0, (seed, moved, turned)
    assert {"side", "plate"} <= set(poses), poses


def test_the_same_seed_gives_the_same_settled_scene(layout: CellLayout, config: CellConfig) -> None:
    a, _ = settle_scene(layout, 42, config.sim.scene, count=5)
    b, _ = settle_scene(layout, 42, config.sim.scene, count=5)
    c, _ = settle_scene(layout, 43, config.sim.scene, count=5)
    assert all(np.array_equal(p.T_base_obj, q.T_base_obj) for p, q in zip(a.produce, b.produce, strict=True))
    assert not np.array_equal(a.produce[0].T_base_obj, c.produce[0].T_base_obj)


def _tomato_stem_up(seed: int, at: tuple[float, float], diameter_m: float = 0.036) -> object:
    """A tomato resting stem up at ``at`` on the table."""
    t = make_tomato(np.random.default_rng(seed), diameter_m=diameter_m)
    c = float(t.semi_axes_m[2])
    return t.with_pose(make_transform(np.eye(3), [at[0], at[1], c]))


def test_fingers_closing_off_centre_move_the_produce(
    layout: CellLayout, config: CellConfig, fr5: Fr5Model
) -> None:
    tomato = _tomato_stem_up(1, (0.45, 0.05))
    world = PhysicsWorld(layout, _scene((tomato,)), q0=config.motion.home_joints_rad)
    arm = _Arm(world, config, fr5)
    start = world.produce_pose(0)[:3, 3].copy()
    # The TCP 4 mm off the tomato's centre along the closing axis (x_g = x_base here): the open
    # pads (50 mm apart) clear the 36 mm tomato by 3 mm on the left, 11 mm on the right; the
    # left one reaches it first when closing.
    tcp = start + np.array([0.004, 0.0, 0.0])
    arm.move_to(_top_down(tcp + np.array([0.0, 0.0, 0.08])))
    arm.line_to(_top_down(tcp))
    assert np.linalg.norm(world.produce_pose(0)[:3, 3] - start) < 0.001  # the open fingers cleared it
    world.command_fingers(0.0, 0.0625, 15.0)
    arm.wait(1.5)
    moved = world.produce_pose(0)[:3, 3] - start
    assert moved[0] > 0.0025, moved  # pushed toward the middle of the pads
    assert world.held_index() == 0


def test_slip_begins_near_the_coulomb_limit(layout: CellLayout, config: CellConfig, fr5: Fr5Model) -> None:
    """A tomato held in the air slips once the grip force falls below m g / (2 μ)."""
    tomato = _tomato_stem_up(2, (0.45, -0.05))
    world = PhysicsWorld(layout, _scene((tomato,)), q0=config.motion.home_joints_rad)
    arm = _Arm(world, config, fr5)
    c = world.produce_pose(0)[:3, 3].copy()
    arm.move_to(_top_down(c + np.array([0.0, 0.0, 0.08])))
    arm.line_to(_top_down(c))
    world.command_fingers(0.0, 0.0625, 10.0)
    arm.wait(1.0)
    arm.line_to(_top_down(c + np.array([0.0, 0.0, 0.10])))
    arm.wait(0.5)
    mass = float(world._model.body_subtreemass[world._wm.produce_body[0]])
    mu = max(config.sim.physics.pad_friction[0], config.planning.profiles["tomato"].friction[0])
    coulomb_n = mass * 9.81 / (2.0 * mu)
    slipped_at = None
    for force in np.geomspace(4.0 * coulomb_n, 0.25 * coulomb_n, 24):
        world.command_fingers(0.0, 0.0625, float(force))
        T_before = np.linalg.inv(world.tcp_pose()) @ world.produce_pose(0)
        arm.wait(0.4)
        T_after = np.linalg.inv(world.tcp_pose()) @ world.produce_pose(0)
        if np.linalg.norm(T_after[:3, 3] - T_before[:3, 3]) > 0.002 or world.held_index() is None:
            slipped_at = float(force)
            break
    assert slipped_at is not None, "never slipped"
    print(f"slip at {slipped_at:.3f} N, Coulomb limit {coulomb_n:.3f} N")
    assert 0.6 * coulomb_n <= slipped_at <= 1.4 * coulomb_n, (slipped_at, coulomb_n)


@pytest.mark.parametrize(("seed", "tilt_rad", "offset_m"), [(4, 1.2, 0.003), (5, 0.3, 0.006)])
def test_a_produce_held_still_stays_put_in_the_fingers(
    layout: CellLayout, config: CellConfig, fr5: Fr5Model, seed: int, tilt_rad: float, offset_m: float
) -> None:
    """Static friction holds: a tilted tomato gripped off its centre, held up at 15 N for 20 s (an
    operator's Hold mid-pick), neither turns nor slides in the fingers. (MuJoCo's friction is soft:
    under a steady load, such as the squeeze of an oblate body gripped off its axis, it creeps;
    soft pads let these turn 26–42° in the 20 s.)"""
    t = make_tomato(np.random.default_rng(seed), diameter_m=0.045)
    tomato = t.with_pose(make_transform(rot_y(tilt_rad), [0.45, -0.05, float(t.semi_axes_m[0]) + 0.001]))
    world = PhysicsWorld(layout, _scene((tomato,)), q0=config.motion.home_joints_rad)
    arm = _Arm(world, config, fr5)
    arm.wait(1.0)  # it comes to rest on the table
    g = world.produce_pose(0)[:3, 3] + np.array([offset_m, 0.0, 0.0])
    arm.move_to(_top_down(g + np.array([0.0, 0.0, 0.08])))
    arm.line_to(_top_down(g))
    world.command_fingers(0.0, 0.0625, 15.0)
    arm.wait(1.0)
    arm.line_to(_top_down(g + np.array([0.0, 0.0, 0.15])))
    in_hand = np.linalg.inv(world.tcp_pose()) @ world.produce_pose(0)
    arm.wait(20.0)
    now = np.linalg.inv(world.tcp_pose()) @ world.produce_pose(0)
    turned = math.degrees(rotation_angle(in_hand[:3, :3], now[:3, :3]))
    slid = float(np.linalg.norm(now[:3, 3] - in_hand[:3, 3]))
    assert world.held_index() == 0
    assert turned < 5.0 and slid < 0.0005, (turned, slid)


def test_a_finger_driven_into_a_neighbour_is_a_collision(
    layout: CellLayout, config: CellConfig, fr5: Fr5Model
) -> None:
    target = _tomato_stem_up(3, (0.45, 0.0))
    neighbour = _tomato_stem_up(4, (0.45 + 0.047, 0.0))
    world = PhysicsWorld(layout, _scene((target, neighbour)), q0=config.motion.home_joints_rad)
    arm = _Arm(world, config, fr5)
    c = world.produce_pose(0)[:3, 3].copy()
    # The right finger comes down on the neighbour (its pad 24 mm from the TCP, the neighbour's
    # centre 47 mm away, 20 mm in radius).
    world.command_fingers(0.048, 0.0625, 15.0)
    arm.wait(0.5)
    arm.move_to(_top_down(c + np.array([0.0, 0.0, 0.08])))
    arm.line_to(_top_down(c))
    world.command_fingers(0.0, 0.0625, 15.0)
    arm.wait(1.0)
    judgement = world.judge()
    assert not judgement.success
    objects = {(x.link, x.object) for x in judgement.collisions}
    assert any(obj == "produce:1" and link.startswith("finger") for link, obj in objects), objects
    assert judgement.reason.startswith("collision:finger")


def test_the_camera_driven_below_the_table_top_is_a_collision(
    layout: CellLayout, config: CellConfig, fr5: Fr5Model
) -> None:
    world = PhysicsWorld(layout, _scene(()), q0=config.motion.home_joints_rad)
    arm = _Arm(world, config, fr5)
    # Approach horizontal along +x_base with the camera side (−y of the flange) facing down:
    # the camera body hangs 75 mm + 21 mm below the flange axis, 60 mm behind the flange face.
    R = rot_y(math.pi / 2) @ rot_z(math.pi / 2)
    R_co = R @ np.linalg.inv(fr5.T_co_g)[:3, :3]
    camera_low = R_co @ np.array([0.0, -0.075 - 0.021, 0.06])
    assert camera_low[2] < -0.09  # the camera is the lowest part of this pose
    p_co = np.array([0.40, 0.0, 0.0]) - camera_low - np.array([0.0, 0.0, 0.004])
    T_co = make_transform(R_co, p_co)
    arm.move_to(T_co @ fr5.T_co_g)
    arm.wait(0.2)
    judgement = world.judge()
    hits = {x.link: x for x in judgement.collisions if x.object == "table"}
    assert "camera" in hits and hits["camera"].depth_m > config.sim.physics.collision_depth_m
    assert judgement.reason == "collision:camera:table" or "camera" in judgement.reason


def test_a_produce_released_over_a_cup_settles_inside_and_is_judged_settled(
    layout: CellLayout, config: CellConfig, fr5: Fr5Model
) -> None:
    cup = layout.holders["h1"]
    world = PhysicsWorld(layout, _scene(()), q0=config.motion.home_joints_rad)
    arm = _Arm(world, config, fr5)
    arm.move_to(_top_down(cup.p_g_star))
    world.command_fingers(0.0405, 0.0625, 15.0)
    arm.wait(0.3)
    # A tomato between the pads, root down but tilted 12° in the hand, its centre at the taught
    # gripper point; the fingers close on it.
    tomato = make_tomato(np.random.default_rng(5), diameter_m=0.040)
    R = rot_x(math.pi - math.radians(12.0))
    world.load_scene(_scene((tomato.with_pose(make_transform(R, world.tcp_pose()[:3, 3])),)))
    world.command_fingers(0.0, 0.0625, 15.0)
    arm.wait(0.6)
    assert world.held_index() == 0
    held_tilt = _tilt_deg(world.produce_pose(0))
    world.command_fingers(0.048, 0.0625, 50.0)

    async def settle() -> bool:
        async def sleep(s: float) -> None:
            arm.wait(s)

        world._sleep = sleep
        return await world.wait_released_at_rest()

    assert asyncio.run(settle())
    T = world.produce_pose(0)
    judgement = world.judge(settled=True)
    assert judgement.holder == "h1" and judgement.success, judgement
    # The filled cup moves on: the produce is gone from the cell, the cup is empty again.
    assert world.cup_of(0) is None and world.visible_indices() == []
    assert T[2, 3] < cup.p_g_star[2] - 0.005  # it dropped to the floor of the cup
    assert judgement.root_down_error_deg == pytest.approx(180.0 - _tilt_deg(T), abs=1e-6)
    assert abs(judgement.root_down_error_deg - (180.0 - held_tilt)) > 2.0  # not the release pose


def test_the_flange_follows_the_reported_joints_within_a_fraction_of_a_millimetre(
    layout: CellLayout, config: CellConfig, fr5: Fr5Model
) -> None:
    world = PhysicsWorld(layout, _scene(()), q0=config.motion.home_joints_rad)
    arm = _Arm(world, config, fr5)
    limits = fr5_joint_limits(fr5, config.motion)
    T_co = fk_flange(fr5, arm.q)
    goal = make_transform(T_co[:3, :3] @ rot_z(1.0), T_co[:3, 3] + np.array([0.05, 0.25, -0.2]))
    ik = ik_nearest(fr5, goal, arm.q)
    assert ik.ok and ik.q is not None
    samples = plan_joint_motion(arm.q, ik.q, limits).sample(RATE_HZ)
    worst = 0.0
    for k in range(1, len(samples)):
        world.follow(samples.t[k], samples.q[k], samples.qd[k])
        err = np.linalg.norm(fk_flange(fr5, world.arm_joints())[:3, 3] - fk_flange(fr5, samples.q[k])[:3, 3])
        worst = max(worst, float(err))
    assert worst < 0.0005, worst


def test_produce_shapes_match_the_drawn_ones(layout: CellLayout) -> None:
    """The world's produce collide as the renderer draws them: a tomato resting stem down stands on
    its calyx at the ellipsoid's pole; an onion on its root plate stands on the plate."""
    rng = np.random.default_rng(9)
    tomato = make_tomato(rng, diameter_m=0.042)
    onion = make_onion(rng, diameter_m=0.044)
    down = rot_x(math.pi)
    poses = []
    for i, p in enumerate((tomato, onion)):
        low = p.lowest_point_offset_m(down)
        poses.append(p.with_pose(make_transform(down, [0.40 + 0.08 * i, 0.0, -low + 0.002])))
    settled, report = settle_produce(layout, tuple(poses))
    assert report.at_rest
    for p in settled:
        assert _tilt_deg(p.T_base_obj) > 178.0
        lowest = p.T_base_obj[2, 3] + p.lowest_point_offset_m(p.T_base_obj[:3, :3])
        assert abs(lowest) < 0.0006  # the drawn surface touches the table (within contact softness)


def test_a_simulated_cell_on_the_physical_world_is_judged_by_it() -> None:
    """A job on a settled table, through the real state machine: the record's score is the world's
    judgement of what happened, and device time is charged as on the real cell."""
    from rog_cell.assembly import build_sim_cell
    from rog_cell.cell.jobs import JobSpec, JobStatus
    from rog_cell.cell.packml import Command, State
    from rog_cell.cell.records import PickOutcome
    from rog_cell.trials import with_overrides

    cfg = load_config(None, env={"ROG_CELL_PERCEPTION__SEGMENTER__BACKEND": "truth"})
    cfg = with_overrides(cfg, time_scale=30.0, calibrated=True)

    async def scenario() -> None:
        cell = build_sim_cell(cfg, seed=109, complete_when_idle=True, restock=False)
        assert isinstance(cell.world, PhysicsWorld)
        ctl = cell.controller
        await cell.start()
        try:
            moved = None
            for seed in (109, 101, 106, 107, 102):
                cell.new_scene(seed, kind="onion", count=1)
                if ctl.state in (State.STOPPED, State.COMPLETE):
                    await ctl.command(Command.RESET)
                    while ctl.state is not State.IDLE:
                        await asyncio.sleep(0.01)
                job = await ctl.submit(JobSpec(produce="onion", holder="h1", count=1))
                if ctl.state is State.IDLE:
                    await ctl.command(Command.START)
                n0 = len(ctl.records)
                while cell.jobs.get(job.id).status in (
                    JobStatus.QUEUED,
                    JobStatus.RUNNING,
                ) and ctl.state not in (
                    State.SUSPENDED,
                    State.COMPLETE,
                    State.ABORTED,
                ):
                    await asyncio.sleep(0.01)
                if ctl.state is State.SUSPENDED:
                    await ctl.cancel_job(job.id, "next scene")
                moved = next((r for r in ctl.records[n0:] if r.score is not None), None)
                if moved is not None:
                    break
            assert moved is not None, "no seed gave a pick that moved"
            judgement = cell.world.judgements[-1]
            assert moved.score == judgement.to_json()
            assert moved.score["produce_index"] == 0 and moved.score["kind"] == "onion"
            # Two gripper actions through the tool port (~1.8 s each) and a capture at least.
            assert moved.cycle_s is not None and moved.cycle_s > 3.6
            if moved.outcome is PickOutcome.SUCCESS:
                # Judged in h1's cup, then taken away with it (the next cup stands ready).
                assert judgement.holder == "h1" and cell.world.cup_of(0) is None
                assert judgement.root_down_error_deg <= cfg.sim.success_tilt_deg and judgement.settled
            else:
                assert moved.reason == judgement.reason
        finally:
            await cell.close()

    asyncio.run(scenario())
