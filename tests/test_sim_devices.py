"""The simulated arm and gripper: timing, stops within one control period, faults, detection."""

from __future__ import annotations

import asyncio
import math
import time

import numpy as np
import pytest

from rog_cell.cell.config import GripperSimConfig, MotionConfig, RobotSimConfig
from rog_cell.cell.devices import Gripper, GripperFault, Robot, RobotFault, RobotState
from rog_cell.cell.motion import JointLimits, plan_joint_motion
from rog_cell.drivers.gripper.sim import SimGripper
from rog_cell.drivers.robot.sim import FAULT_CODES, SimRobot
from rog_cell.drivers.sim.clock import SimClock

# FR5 joint ranges (docs/devices.md §1.6), rad.
LOWER = np.radians([-175.0, -265.0, -162.0, -265.0, -175.0, -175.0])
UPPER = np.radians([175.0, 85.0, 162.0, 85.0, 175.0, 175.0])
HOME = np.array(MotionConfig().home_joints_rad)
GOAL = HOME + np.array([0.8, 0.3, -0.4, 0.2, 0.5, -0.6])


def limits() -> JointLimits:
    return JointLimits.from_config(MotionConfig(), LOWER, UPPER)


def make_robot(time_scale: float = 20.0, states: list[RobotState] | None = None) -> SimRobot:
    cfg = RobotSimConfig(kind="sim", time_scale=time_scale)
    return SimRobot(
        cfg, SimClock(time_scale), limits(), HOME, on_state=states.append if states is not None else None
    )


def test_satisfies_protocols() -> None:
    assert isinstance(make_robot(), Robot)
    clock = SimClock()
    assert isinstance(SimGripper(GripperSimConfig(kind="sim"), clock, _Fingers(clock, None)), Gripper)


def test_follows_trajectory_in_simulated_time_and_publishes_states() -> None:
    async def scenario() -> None:
        states: list[RobotState] = []
        robot = make_robot(time_scale=10.0, states=states)
        await robot.start()
        traj = plan_joint_motion(HOME, GOAL, limits())
        outcome = await robot.execute(traj, timeout_s=30)
        await robot.close()
        assert outcome.completed
        assert outcome.duration_s == pytest.approx(traj.duration)
        assert np.allclose(robot.state().q, GOAL)
        assert not robot.is_moving()
        # Every published sample lies on the planned trajectory.
        moving = [s for s in states if s.moving]
        assert len(moving) > 5
        t0 = moving[0].time_s
        for s in moving[1:-1]:
            dist = np.min(
                [np.max(np.abs(traj.at_time(t).q - s.q)) for t in np.linspace(0, traj.duration, 400)]
            )
            assert dist < 0.05
        assert moving[-1].time_s - t0 <= traj.duration + 0.1

    asyncio.run(scenario())


def test_stop_mid_motion_brakes_from_the_next_control_period() -> None:
    async def scenario() -> None:
        robot = make_robot(time_scale=2.0)
        await robot.start()
        traj = plan_joint_motion(HOME, GOAL, limits())
        run = asyncio.create_task(robot.execute(traj, timeout_s=30))
        await asyncio.sleep(traj.duration / 2 / 2.0)  # half-way, in wall seconds
        ticks_before = robot.ticks
        q_at_stop = robot.state().q
        stop_time = robot.state().time_s
        await robot.stop()
        outcome = await run
        await robot.close()
        assert not outcome.completed
        assert not robot.is_moving()
        assert np.all(robot.state().qd == 0.0)
        # Standstill is reached in the braking time of the fastest joint, far before the goal.
        v_max = limits().velocity
        brake_bound = float(np.max(v_max / limits().acceleration)) + 2.0 / 125.0
        assert robot.state().time_s - stop_time <= brake_bound + 0.05
        assert not np.allclose(robot.state().q, GOAL, atol=1e-2)
        assert robot.ticks > ticks_before
        assert np.max(np.abs(robot.state().q - q_at_stop)) < 0.5

    asyncio.run(scenario())


def test_fault_halts_motion_and_latches_until_reset() -> None:
    async def scenario() -> None:
        robot = make_robot(time_scale=5.0)
        await robot.start()
        traj = plan_joint_motion(HOME, GOAL, limits())
        run = asyncio.create_task(robot.execute(traj, timeout_s=30))
        await asyncio.sleep(0.05)
        robot.inject_fault("protective_stop")
        with pytest.raises(RobotFault) as info:
            await run
        assert info.value.code == FAULT_CODES["protective_stop"]
        assert robot.state().fault == "protective stop"
        assert not robot.is_moving()
        q_fault = robot.state().q
        await asyncio.sleep(0.05)
        assert np.array_equal(robot.state().q, q_fault)  # nothing moves by itself
        with pytest.raises(RobotFault):
            await robot.execute(plan_joint_motion(q_fault, HOME, limits()), timeout_s=30)
        await robot.reset_fault()
        assert robot.state().fault is None
        outcome = await robot.execute(plan_joint_motion(q_fault, HOME, limits()), timeout_s=30)
        assert outcome.completed
        await robot.close()

    asyncio.run(scenario())


def test_refuses_trajectory_that_does_not_start_here() -> None:
    async def scenario() -> None:
        robot = make_robot()
        await robot.start()
        with pytest.raises(ValueError, match="away from the current joints"):
            await robot.execute(plan_joint_motion(GOAL, HOME, limits()), timeout_s=5)
        await robot.close()

    asyncio.run(scenario())


class _Fingers:
    """Fingers that travel at the commanded speed and stop on an object ``object_m`` wide."""

    def __init__(self, clock: SimClock, object_m: float | None, stroke_m: float = 0.05) -> None:
        self.clock, self.object_m = clock, object_m
        self.t0, self.start, self.goal, self.speed = clock.now(), stroke_m, stroke_m, 1.0
        self.forces: list[float] = []

    def command_fingers(self, width_m: float, speed_m_s: float, force_n: float) -> None:
        self.start, self.t0 = self.finger_width(), self.clock.now()
        self.goal, self.speed = width_m, speed_m_s
        self.forces.append(force_n)

    def finger_width(self) -> float:
        span = self.goal - self.start
        travel = min(abs(span), self.speed * (self.clock.now() - self.t0))
        w = self.start + math.copysign(travel, span)
        if span < 0 and self.object_m is not None:
            w = max(w, self.object_m)
        return w

    def finger_speed(self) -> float:
        w0 = self.finger_width()
        moving = abs(w0 - self.goal) > 1e-9 and not (self.object_m is not None and w0 <= self.object_m)
        return self.speed if moving else 0.0

    def finger_time(self) -> float:
        return self.clock.now()


@pytest.mark.parametrize("timing", ["tool_port", "modbus"])
def test_gripper_actions_take_the_real_gripper_time(timing: str) -> None:
    async def scenario() -> None:
        clock = SimClock(5.0)
        cfg = GripperSimConfig(kind="sim", timing=timing)
        figures = cfg.timing_figures()
        fingers = _Fingers(clock, 0.042)
        gripper = SimGripper(cfg, clock, fingers)
        outcome = await gripper.grasp(force_pct=30.0)
        assert outcome.holding and outcome.width_m == pytest.approx(0.042)
        assert fingers.forces[-1] == pytest.approx(0.3 * cfg.max_force_n)
        # Latency, 8 mm of travel, settle (plus ~25 ms to tell the fingers are blocked, and the
        # scaled clock's granularity).
        expected = figures.command_latency_s + 0.008 / figures.speed_m_s + figures.settle_s
        assert expected <= outcome.duration_s <= expected + 0.08
        t0 = clock.now()
        state = await gripper.open()
        assert not state.holding and state.width_m == pytest.approx(0.05)
        expected = figures.command_latency_s + 0.008 / figures.speed_m_s + figures.settle_s
        assert expected <= clock.now() - t0 <= expected + 0.08
        fingers.object_m = None
        outcome = await gripper.grasp()
        assert not outcome.holding and outcome.width_m == 0.0

    asyncio.run(scenario())


def test_the_tool_port_action_takes_about_the_vendor_example_time() -> None:
    cfg = GripperSimConfig(kind="sim")
    assert cfg.timing == "tool_port"
    f = cfg.tool_port
    action = f.command_latency_s + 0.006 / f.speed_m_s + f.settle_s  # a close over the 6 mm preshape margin
    assert 1.6 <= action <= 2.0  # MoveGripper ~1.84 s in the vendor's example


def test_gripper_fault_refuses_moves() -> None:
    async def scenario() -> None:
        clock = SimClock(50.0)
        gripper = SimGripper(GripperSimConfig(kind="sim", timing="modbus"), clock, _Fingers(clock, None))
        gripper.inject_fault("finger jammed")
        with pytest.raises(GripperFault, match="finger jammed"):
            await gripper.grasp()
        gripper.reset_fault()
        assert not (await gripper.grasp()).holding
        with pytest.raises(ValueError):
            await gripper.open(width_m=0.2)

    asyncio.run(scenario())


def test_stop_takes_effect_within_one_control_period() -> None:
    """Stopped while still accelerating, the arm's speed never rises again after one period."""

    async def scenario() -> None:
        states: list[RobotState] = []
        robot = make_robot(time_scale=1.0, states=states)
        await robot.start()
        traj = plan_joint_motion(HOME, GOAL, limits())
        run = asyncio.create_task(robot.execute(traj, timeout_s=30))
        await asyncio.sleep(0.08)  # inside the acceleration phase of a ~1 s move
        t_stop = robot.state().time_s
        await robot.stop()
        await run
        await robot.close()
        period = 1.0 / 125.0
        after = [s for s in states if s.time_s > t_stop + period]
        speeds = [float(np.linalg.norm(s.qd)) for s in after]
        assert speeds and speeds[-1] == 0.0
        assert all(b <= a + 1e-9 for a, b in zip(speeds, speeds[1:], strict=False))
        # Had it kept following the plan, the speed would still be rising there.
        planned = float(np.linalg.norm(traj.at_time(t_stop - states[0].time_s + 2 * period).qd))
        assert planned > float(np.linalg.norm(traj.at_time(t_stop - states[0].time_s).qd))

    asyncio.run(scenario())


# -- a stalled host is not device time ---------------------------------------------------------
#
# A garbage collection or a busy machine can hold the event loop for a few hundred ms; at a time
# scale of 30 the simulated clock runs on for seconds meanwhile, with nothing simulated. The
# devices' timeouts must not count that as time the device had.


class _StallingFingers(_Fingers):
    """Fingers whose first close stalls the host (the event loop) for ``stall_s`` wall seconds."""

    def __init__(self, clock: SimClock, object_m: float | None, stall_s: float) -> None:
        super().__init__(clock, object_m)
        self.stall_s = stall_s

    def command_fingers(self, width_m: float, speed_m_s: float, force_n: float) -> None:
        super().command_fingers(width_m, speed_m_s, force_n)
        if width_m < self.start and self.stall_s > 0.0:
            asyncio.get_running_loop().call_soon(time.sleep, self.stall_s)
            self.stall_s = 0.0


class _SteppedFingers(_Fingers):
    """Fingers of a stepped world: their state stands at the last :meth:`step` (behind the clock),
    and they have not started to move before the first step after a command."""

    def __init__(self, clock: SimClock, object_m: float | None) -> None:
        super().__init__(clock, object_m)
        self.t = clock.now()

    def step(self) -> None:
        self.t = self.clock.now()

    def command_fingers(self, width_m: float, speed_m_s: float, force_n: float) -> None:
        self.start, self.t0 = self.finger_width(), self.t
        self.goal, self.speed = width_m, speed_m_s

    def finger_width(self) -> float:
        span = self.goal - self.start
        travel = min(abs(span), self.speed * (self.t - self.t0))
        w = self.start + math.copysign(travel, span)
        return max(w, self.object_m) if span < 0 and self.object_m is not None else w

    def finger_speed(self) -> float:
        if self.t <= self.t0:
            return 0.0
        return super().finger_speed()

    def finger_time(self) -> float:
        return self.t


def test_a_host_stall_during_a_close_is_not_a_gripper_timeout() -> None:
    async def scenario() -> None:
        clock = SimClock(30.0)
        fingers = _StallingFingers(clock, 0.042, stall_s=0.3)  # 9 s of the clock, timeout 5 s
        gripper = SimGripper(GripperSimConfig(kind="sim", timing="modbus"), clock, fingers)
        t0 = clock.now()
        outcome = await gripper.grasp(timeout_s=5.0)
        assert clock.now() - t0 > 5.0  # the clock did run past the timeout
        assert outcome.holding and outcome.width_m == pytest.approx(0.042)

    asyncio.run(scenario())


def test_the_gripper_judges_blocking_on_the_worlds_time_not_the_clocks() -> None:
    """A world stepped every 10 ms of wall time (300 ms of the clock) shows fingers standing still
    between its steps; that is not an object blocking them."""

    async def scenario() -> None:
        clock = SimClock(30.0)
        fingers = _SteppedFingers(clock, 0.042)

        async def world() -> None:
            while True:
                await asyncio.sleep(0.010)
                fingers.step()

        stepping = asyncio.create_task(world())
        try:
            gripper = SimGripper(GripperSimConfig(kind="sim", timing="modbus"), clock, fingers)
            outcome = await gripper.grasp()
            assert outcome.holding and outcome.width_m == pytest.approx(0.042)
            fingers.object_m = None
            state = await gripper.open()
            # Arrived (within the gripper's arrival tolerance), as the world last stepped it.
            assert abs(state.width_m - 0.05) <= 0.0003
        finally:
            stepping.cancel()

    asyncio.run(scenario())


def test_a_host_stall_while_braking_is_not_a_stop_timeout() -> None:
    async def scenario() -> None:
        robot = make_robot(time_scale=10.0)
        await robot.start()
        traj = plan_joint_motion(HOME, GOAL, limits())
        run = asyncio.create_task(robot.execute(traj, timeout_s=60))
        while robot.state().time_s < 0.3 * traj.duration:
            await asyncio.sleep(0.001)
        assert robot.is_moving()
        asyncio.get_running_loop().call_later(0.001, time.sleep, 0.3)  # 3 s of the clock; stop allows 1 s
        await robot.stop(timeout_s=1.0)
        assert not robot.is_moving()
        assert not (await run).completed
        await robot.close()

    asyncio.run(scenario())


def test_a_host_stall_at_the_end_of_a_motion_is_not_a_motion_timeout() -> None:
    async def scenario() -> None:
        robot = make_robot(time_scale=30.0)
        await robot.start()
        traj = plan_joint_motion(HOME, GOAL, limits())
        # The loop is held from before the motion ends until well past its timeout.
        stall = traj.duration / 30.0 + 0.15
        asyncio.get_running_loop().call_later(0.005, time.sleep, stall)
        outcome = await robot.execute(traj, timeout_s=traj.duration + 1.0)
        assert outcome.completed and np.allclose(robot.state().q, GOAL)
        await robot.close()

    asyncio.run(scenario())
