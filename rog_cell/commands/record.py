"""``rog-cell record``: save RGB-D frames from the configured camera into a replay folder.

Works with any camera kind (simulated, D405, even a replay); the folder plays back through the
``replay`` camera kind for debugging a real cell offline.
"""

from __future__ import annotations

import argparse
import asyncio
import sys

__all__ = ["add_parser", "run"]


def add_parser(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", default=None, help="cell config YAML (default: the simulated cell)")
    parser.add_argument("--out", required=True, help="folder to write the recording into")
    parser.add_argument("--frames", type=int, default=10, help="number of frames to record")
    parser.add_argument("--interval-s", type=float, default=0.0, help="pause between captures, s")


async def _record(args: argparse.Namespace) -> int:
    from rog_cell.cell.config import load_config
    from rog_cell.drivers.camera.replay import FrameRecorder
    from rog_cell.drivers.factory import make_camera

    config = load_config(args.config)
    camera = make_camera(config)
    recorder = FrameRecorder(args.out)
    try:
        start = getattr(camera, "start", None)
        if start is not None:
            await start()
        for _ in range(max(0, args.frames)):
            frame = await camera.capture(timeout_s=5.0)
            path = recorder.add(frame)
            print(f"saved {path}", file=sys.stderr)
            if args.interval_s > 0:
                await asyncio.sleep(args.interval_s)
    finally:
        await camera.close()
    print(f"{recorder.count} frames in {recorder.folder}")
    return 0


def run(args: argparse.Namespace) -> int:
    return asyncio.run(_record(args))
