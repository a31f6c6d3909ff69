"""FR5 driver over loopback against the emulator: call latency and motion overhead.

Prints figures; the last line is one JSON object. Measures, on this machine:
* XML-RPC getter round trip (``GetActualJointPosDegree``), median and p99 [ms];
* ``StopMotion`` over the separate stop connection while a blocking MoveJ holds the command one [ms];
* state-stream age (time from a frame's send to its decode is not visible, so the inter-frame gap) [ms];
* joint-move wall time against the planned duration at time scale 1 (ratio; ≥ 1 by the polling overhead).
"""

from __future__ import annotations

import asyncio
import json
import statistics
import time

import numpy as np

from rog_cell.cell.config import CellConfig, RobotFr5Config
from rog_cell.cell.kinematics import load_fr5_model
from rog_cell.cell.motion import fr5_joint_limits, plan_joint_motion
from rog_cell.drivers.fr5 import Fr5Robot
from rog_cell.drivers.fr5.emulator import EmulatorOptions, Fr5Emulator


async def main() -> dict[str, float]:
    cfg = CellConfig()
    model = load_fr5_model(cfg)
    limits = fr5_joint_limits(model, cfg.motion)
    emu = await Fr5Emulator(cfg, EmulatorOptions(time_scale=1.0)).start()
    p = emu.ports
    rc = RobotFr5Config(
        kind="fr5", host="127.0.0.1", rpc_port=p["rpc"], cnde_port=p["cnde"], legacy_port=p["legacy"],
        text_port=p["text"],
    )  # fmt: skip
    robot = Fr5Robot(rc, model)
    await robot.start()
    lat = []
    for _ in range(300):
        t = time.perf_counter()
        await robot.client.joints()
        lat.append((time.perf_counter() - t) * 1e3)
    gaps = []
    last = robot.sample().received_at
    for _ in range(100):
        s = await robot.stream.wait_sample(after=last, timeout_s=1.0)
        gaps.append((s.received_at - last) * 1e3)
        last = s.received_at
    q0 = robot.state().q
    q1 = q0 + np.array([0.4, 0.3, -0.3, 0.2, 0.2, 0.3])
    traj = plan_joint_motion(q0, q1, limits)
    t = time.monotonic()
    await robot.execute(traj, timeout_s=10.0)
    ratio = (time.monotonic() - t) / traj.duration
    rc_block = rc.model_copy(update={"motion_mode": "blocking"})
    blocking = Fr5Robot(rc_block, model)
    await blocking.start()
    q2 = q0 + np.array([-0.5, 0.35, -0.25, 0.45, 0.15, -0.6])
    traj2 = plan_joint_motion(blocking.state().q, q2, limits)
    task = asyncio.create_task(blocking.execute(traj2, timeout_s=10.0))
    await asyncio.sleep(0.2)
    t = time.perf_counter()
    await blocking.client.stop_motion()
    stop_ms = (time.perf_counter() - t) * 1e3
    await task
    await blocking.close()
    await robot.close()
    await emu.close()
    lat.sort()
    return {
        "getter_median_ms": statistics.median(lat),
        "getter_p99_ms": lat[int(0.99 * len(lat)) - 1],
        "stop_during_blocking_move_ms": stop_ms,
        "state_gap_median_ms": statistics.median(gaps),
        "move_wall_over_planned": ratio,
        "planned_move_s": traj.duration,
    }


if __name__ == "__main__":
    figures = asyncio.run(main())
    for k, v in figures.items():
        print(f"{k}: {v:.3f}")
    print(json.dumps(figures))
