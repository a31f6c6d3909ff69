"""The D405 driver against the RealSense SDK's software device (no hardware).

Skipped, with the reason, where pyrealsense2 is not installed or cannot load (it needs libusb).
The software device produces real SDK frames (Z16 depth with depth units 1e-4 m, RGB8 colour)
through a syncer; a small pipeline stand-in hands them to the driver, which runs its real SDK
calls: depth scale from the sensor, colour intrinsics, alignment decision, filters.
"""

from __future__ import annotations

import asyncio
from typing import Any

import numpy as np
import pytest

try:
    import pyrealsense2 as rs
except ImportError as exc:  # not installed, or libusb missing
    pytest.skip(f"pyrealsense2 not usable: {exc}", allow_module_level=True)

from rog_cell.cell.config import CameraD405Config
from rog_cell.cell.devices import Camera, CameraFault
from rog_cell.drivers.camera.realsense import RealSenseD405

W, H = 64, 48


class SoftwarePipeline:
    """Enough of ``rs.pipeline`` for the driver, backed by ``rs.software_device``."""

    def __init__(self, depth_m: float, color_shift_px: float = 0.0) -> None:
        self.sdev = rs.software_device()
        self.ds = self.sdev.add_sensor("Depth")
        self.cs = self.sdev.add_sensor("Color")
        intr = rs.intrinsics()
        intr.width, intr.height, intr.fx, intr.fy, intr.ppx, intr.ppy = W, H, 50.0, 51.0, 31.2, 23.4
        intr.model, intr.coeffs = rs.distortion.none, [0.0] * 5
        self.dp = self.ds.add_video_stream(self._stream(rs.stream.depth, 1, 2, rs.format.z16, intr))
        cintr = rs.intrinsics()
        cintr.width, cintr.height, cintr.fx, cintr.fy = W, H, 50.0, 51.0
        cintr.ppx, cintr.ppy = 31.2 + color_shift_px, 23.4
        cintr.model, cintr.coeffs = rs.distortion.none, [0.0] * 5
        self.cp = self.cs.add_video_stream(self._stream(rs.stream.color, 2, 3, rs.format.rgb8, cintr))
        self.ds.add_read_only_option(rs.option.depth_units, 0.0001)
        self.sdev.create_matcher(rs.matchers.default)
        identity = rs.extrinsics()
        identity.rotation = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
        identity.translation = [0.0, 0.0, 0.0]
        self.dp.register_extrinsics_to(self.cp, identity)
        self.sync = rs.syncer()
        self.depth = np.full((H, W), int(round(depth_m / 1e-4)), np.uint16)
        self.color = np.zeros((H, W, 3), np.uint8)
        self.color[..., 0] = 200
        self.n = 0
        self.stopped = False

    @staticmethod
    def _stream(kind: Any, uid: int, bpp: int, fmt: Any, intr: Any) -> Any:
        vs = rs.video_stream()
        vs.type, vs.index, vs.uid, vs.width, vs.height, vs.fps, vs.bpp, vs.fmt = (
            kind,
            0,
            uid,
            W,
            H,
            30,
            bpp,
            fmt,
        )
        vs.intrinsics = intr
        return vs

    def start(self, _config: Any) -> Any:
        self.ds.open(self.dp)
        self.cs.open(self.cp)
        self.ds.start(self.sync)
        self.cs.start(self.sync)
        pipe = self

        class Profile:
            def get_device(self) -> Any:
                return pipe.sdev

            def get_stream(self, kind: Any) -> Any:
                return pipe.dp if kind == rs.stream.depth else pipe.cp

        return Profile()

    def wait_for_frames(self, timeout_ms: int) -> Any:
        for sensor, profile, pixels, bpp in (
            (self.ds, self.dp, self.depth, 2),
            (self.cs, self.cp, self.color, 3),
        ):
            f = rs.software_video_frame()
            f.pixels, f.bpp, f.stride = pixels, bpp, bpp * W
            f.timestamp, f.frame_number = self.n * 33.0, self.n
            f.domain = rs.timestamp_domain.hardware_clock
            f.profile = profile.as_video_stream_profile()
            if bpp == 2:
                f.depth_units = 0.0001
            sensor.on_video_frame(f)
        self.n += 1
        return self.sync.wait_for_frames(timeout_ms)

    def stop(self) -> None:
        self.stopped = True


@pytest.mark.parametrize(("filters", "shift_px"), [((), 0.0), (("spatial", "hole_filling"), 0.0), ((), 4.0)])
def test_software_device_frames(filters: tuple[str, ...], shift_px: float) -> None:
    async def scenario() -> None:
        pipe = SoftwarePipeline(depth_m=0.25, color_shift_px=shift_px)
        cfg = CameraD405Config(kind="d405", width=W, height=H, warmup_frames=2, filters=filters)  # type: ignore[arg-type]
        cam = RealSenseD405(cfg, rs=rs, pipeline=pipe, stream_config=object())
        with pytest.raises(CameraFault):
            await cam.capture()
        await cam.start()
        assert isinstance(cam, Camera)
        assert cam.depth_scale_m == pytest.approx(1e-4)
        i = cam.intrinsics
        assert (i.fx, i.fy, i.cx, i.cy, i.width, i.height) == pytest.approx(
            (50.0, 51.0, 31.2 + shift_px, 23.4, W, H)
        )
        assert cam._needs_align == (shift_px != 0.0)  # same viewpoint and intrinsics: no re-projection
        frame = await cam.capture(timeout_s=1.0)
        assert frame.rgb.shape == (H, W, 3) and int(frame.rgb[0, 0, 0]) == 200
        assert frame.depth.dtype == np.uint16
        np.testing.assert_allclose(np.median(frame.depth_m), 0.25, atol=1e-4)
        assert cam.latest(max_age_s=10.0) is frame
        await cam.close()
        assert pipe.stopped

    asyncio.run(scenario())
