"""Recording RGB-D frames and playing them back through the replay camera (and ``rog-cell record``)."""

from __future__ import annotations

import asyncio
import json
from pathlib import Path

import numpy as np
import pytest

from rog_cell.cell.config import CameraSimConfig, CellConfig, load_config
from rog_cell.cell.devices import Camera, CameraFault
from rog_cell.cell.rgbd import FrameError, Intrinsics, RgbdFrame
from rog_cell.cli import main
from rog_cell.drivers.camera.replay import FrameRecorder, ReplayCamera
from rog_cell.drivers.factory import make_camera


def _frames(n: int, seed: int = 0) -> list[RgbdFrame]:
    rng = np.random.default_rng(seed)
    intr = Intrinsics(fx=100.0, fy=101.0, cx=31.5, cy=23.5, width=64, height=48)
    out = []
    for k in range(n):
        T = np.eye(4)
        T[:3, 3] = [0.1 * k, 0.0, 0.4]
        out.append(
            RgbdFrame(
                rgb=rng.integers(0, 256, (48, 64, 3), dtype=np.uint8),
                depth=rng.integers(0, 6000, (48, 64), dtype=np.uint16),
                depth_scale_m=1e-4,
                intrinsics=intr,
                captured_at=10.0 + k,
                T_base_ca=T if k != 1 else None,
            )
        )
    return out


def test_record_and_replay_round_trip(tmp_path: Path) -> None:
    frames = _frames(3)
    rec = FrameRecorder(tmp_path / "rec")
    for f in frames:
        rec.add(f)
    index = json.loads((tmp_path / "rec" / "index.json").read_text())
    assert [e["captured_at"] for e in index["frames"]] == [10.0, 11.0, 12.0]

    async def scenario() -> None:
        cam = ReplayCamera(tmp_path / "rec", loop=True)
        assert isinstance(cam, Camera) and len(cam) == 3
        assert cam.intrinsics == frames[0].intrinsics
        got = [await cam.capture() for _ in range(4)]
        for a, b in zip(got[:3], frames, strict=True):
            np.testing.assert_array_equal(a.rgb, b.rgb)
            np.testing.assert_array_equal(a.depth, b.depth)
            assert a.depth_scale_m == 1e-4
        np.testing.assert_allclose(got[0].T_base_ca, frames[0].T_base_ca)
        assert got[1].T_base_ca is None
        np.testing.assert_array_equal(got[3].rgb, frames[0].rgb)  # looped
        assert got[3].captured_at >= got[2].captured_at
        assert cam.latest(max_age_s=60.0) is got[3]
        await cam.close()
        with pytest.raises(CameraFault):
            await cam.capture()

    asyncio.run(scenario())


def test_end_of_recording_and_bad_folders(tmp_path: Path) -> None:
    rec = FrameRecorder(tmp_path / "one")
    rec.add(_frames(1)[0])
    other = _frames(1)[0]
    wrong = RgbdFrame(other.rgb, other.depth, 1e-3, other.intrinsics)
    with pytest.raises(FrameError):
        rec.add(wrong)

    async def scenario() -> None:
        cam = ReplayCamera(tmp_path / "one", loop=False)
        await cam.capture()
        with pytest.raises(CameraFault, match="end of the recording"):
            await cam.capture()

    asyncio.run(scenario())
    with pytest.raises(CameraFault):
        ReplayCamera(tmp_path / "missing")


def test_record_command_and_replay_config(tmp_path: Path) -> None:
    cfg_file = tmp_path / "cell.yaml"
    cfg_file.write_text("camera:\n  kind: sim\n  width: 160\n  height: 120\n", encoding="utf-8")
    assert main(["record", "--config", str(cfg_file), "--out", str(tmp_path / "rec"), "--frames", "2"]) == 0
    replay_file = tmp_path / "replay.yaml"
    replay_file.write_text("camera:\n  kind: replay\n  folder: rec\n", encoding="utf-8")
    config = load_config(replay_file, env={})
    cam = make_camera(config)
    assert isinstance(cam, ReplayCamera) and len(cam) == 2
    sim_intr = make_camera(CellConfig(camera=CameraSimConfig(kind="sim", width=160, height=120))).intrinsics
    assert cam.intrinsics == sim_intr

    async def scenario() -> None:
        frame = await cam.capture()
        assert frame.depth.shape == (120, 160) and np.count_nonzero(frame.depth) > 0

    asyncio.run(scenario())
