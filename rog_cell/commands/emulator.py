"""``rog-cell emulator``: run the FR5 controller emulator on loopback until interrupted.

With ``--config`` pointing at a cell config whose ``robot.kind`` is ``fr5``, the emulator
listens on that section's ports (so ``rog-cell serve`` with the same file talks to it);
otherwise on the controller defaults 20003/20004/20005/8080. ``--port-offset`` shifts all four.
"""

from __future__ import annotations

import argparse
import asyncio

__all__ = ["add_parser", "run"]


def add_parser(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", default=None, help="cell config YAML (kinematics, limits, robot ports)")
    parser.add_argument("--host", default="127.0.0.1", help="address to listen on (default loopback)")
    parser.add_argument("--port-offset", type=int, default=0, help="added to every port")
    parser.add_argument("--time-scale", type=float, default=1.0, help="simulated seconds per wall second")
    parser.add_argument("--movel-format", choices=["v33", "v12"], default=None, help="MoveL form accepted")
    parser.add_argument(
        "--duration-s", type=float, default=0.0, help="stop after this long (0 = run forever)"
    )


async def _serve(args: argparse.Namespace) -> int:
    from rog_cell.cell.config import RobotFr5Config, load_config
    from rog_cell.drivers.fr5.emulator import EmulatorOptions, Fr5Emulator

    config = load_config(args.config)
    robot = config.robot
    ports = {"rpc": 20003, "legacy": 20004, "cnde": 20005, "text": 8080}
    movel = "v33"
    if isinstance(robot, RobotFr5Config):
        ports = {
            "rpc": robot.rpc_port,
            "legacy": robot.legacy_port,
            "cnde": robot.cnde_port,
            "text": robot.text_port,
        }
        movel = robot.movel_format
    o = args.port_offset
    options = EmulatorOptions(
        host=args.host,
        rpc_port=ports["rpc"] + o,
        legacy_port=ports["legacy"] + o,
        cnde_port=ports["cnde"] + o,
        text_port=ports["text"] + o,
        time_scale=args.time_scale,
        movel_format=args.movel_format or movel,
    )
    emulator = await Fr5Emulator(config, options).start()
    bound = ", ".join(f"{k} {v}" for k, v in emulator.ports.items())
    print(f"FR5 emulator on {args.host}: {bound} (time scale {args.time_scale})", flush=True)
    try:
        if args.duration_s > 0:
            await asyncio.sleep(args.duration_s)
        else:
            await asyncio.Event().wait()
    finally:
        await emulator.close()
    return 0


def run(args: argparse.Namespace) -> int:
    return asyncio.run(_serve(args))
