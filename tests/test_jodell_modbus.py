"""The Jodell gripper over Modbus RTU (pymodbus client) against a pymodbus server on loopback.

The server is a small Jodell model on the documented register map: a move written at 0x03E8
runs the fingers at a constant speed; an object between them stops a close with status 2
(blocked while closing). RTU framing is carried over TCP, as through a serial gateway.
"""

from __future__ import annotations

import asyncio
import contextlib
import socket
import time
from collections.abc import AsyncIterator

import pytest

pymodbus = pytest.importorskip("pymodbus")

from pymodbus import FramerType  # noqa: E402
from pymodbus.server import ModbusTcpServer  # noqa: E402
from pymodbus.simulator import DataType, SimData, SimDevice  # noqa: E402

from rog_cell.cell.config import GripperModbusConfig  # noqa: E402
from rog_cell.cell.devices import Gripper  # noqa: E402
from rog_cell.drivers.gripper.jodell_modbus import REG_CONTROL, REG_STATUS, JodellModbusGripper  # noqa: E402

SLAVE = 9
FULL_STROKE_S = 0.3


class JodellModel:
    """Finger position 0..255 (255 = closed, the default direction), moving at constant speed."""

    def __init__(self) -> None:
        self.active = False
        self.pos = 0.0
        self.pos0 = 0.0
        self.target = 0.0
        self.t0 = 0.0
        self.object_raw: float | None = None
        self.blocked = False
        self.writes: list[list[int]] = []

    def now_pos(self) -> float:
        if self.pos == self.target:
            return self.pos
        step = 255.0 / FULL_STROKE_S * (time.monotonic() - self.t0)
        direction = 1.0 if self.target > self.pos0 else -1.0
        pos = self.pos0 + direction * step
        if (direction > 0 and pos >= self.target) or (direction < 0 and pos <= self.target):
            pos = self.target
        if direction > 0 and self.object_raw is not None and self.pos0 < self.object_raw <= pos:
            pos = self.target = self.object_raw
            self.blocked = True
        self.pos = pos
        return pos

    async def action(
        self, fc: int, start: int, address: int, count: int, regs: list[int], values: list[int] | None
    ) -> None:
        if values is not None and address == REG_CONTROL:
            self.writes.append(list(values))
            ctrl = values[0]
            if ctrl == 0x0000:
                self.active = False
            elif ctrl & 0x0001:
                self.active = True
            if ctrl == 0x0009 and len(values) >= 2:
                self.pos0 = self.now_pos()
                self.pos = self.pos0
                self.target = float(values[1] >> 8)
                self.t0 = time.monotonic()
                self.blocked = False
        elif values is None and address == REG_STATUS:
            pos = self.now_pos()
            moving = pos != self.target
            obj = 0 if moving else (2 if self.blocked else 3)
            act = 3 if self.active else 0
            i = REG_STATUS - start
            regs[i] = (obj << 6) | (act << 4)
            regs[i + 1] = int(round(pos)) << 8
            regs[i + 2] = 0


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@contextlib.asynccontextmanager
async def jodell_server() -> AsyncIterator[tuple[JodellModel, int]]:
    model = JodellModel()
    device = SimDevice(
        SLAVE,
        simdata=[
            SimData(REG_CONTROL, count=3, values=0, datatype=DataType.REGISTERS),
            SimData(REG_STATUS, count=3, values=0, datatype=DataType.REGISTERS),
        ],
        action=model.action,
    )
    port = _free_port()
    server = ModbusTcpServer(device, framer=FramerType.RTU, address=("127.0.0.1", port))
    task = asyncio.create_task(server.serve_forever())
    for _ in range(100):
        with contextlib.suppress(OSError):
            _, w = await asyncio.open_connection("127.0.0.1", port)
            w.close()
            break
        await asyncio.sleep(0.02)
    try:
        yield model, port
    finally:
        await server.shutdown()
        task.cancel()
        with contextlib.suppress(BaseException):
            await task


def test_grasp_open_and_miss_over_modbus() -> None:
    async def scenario() -> None:
        async with jodell_server() as (model, port):
            cfg = GripperModbusConfig(
                kind="jodell_modbus", port=f"tcp://127.0.0.1:{port}", poll_period_s=0.01
            )
            g = JodellModbusGripper(cfg)
            assert isinstance(g, Gripper)
            try:
                await g.start()
                assert model.writes[:2] == [[0x0000], [0x0001]]
                await g.open()
                assert g.state().width_m == pytest.approx(0.05)
                model.object_raw = 153.0  # 60 % closed: a 20 mm object
                out = await g.grasp(force_pct=40.0, speed_pct=100.0)
                assert out.holding
                assert out.width_m == pytest.approx(0.05 * (1 - 153 / 255), abs=1e-3)
                ctrl, pos, sf = model.writes[-1]
                assert (ctrl, pos >> 8, sf >> 8, sf & 0xFF) == (0x0009, 255, 102, 255)
                await g.open()
                model.object_raw = None
                miss = await g.grasp()
                assert not miss.holding and miss.width_m == pytest.approx(0.0, abs=1e-6)
            finally:
                await g.close()

    asyncio.run(asyncio.wait_for(scenario(), 30.0))


def test_swapped_byte_orders() -> None:
    async def scenario() -> None:
        async with jodell_server() as (model, port):
            cfg = GripperModbusConfig(
                kind="jodell_modbus",
                port=f"tcp://127.0.0.1:{port}",
                poll_period_s=0.01,
                force_high_byte=False,
                position_closed_high=False,
            )
            g = JodellModbusGripper(cfg)
            try:
                await g.start()
                model.pos = model.pos0 = model.target = 255.0  # raw 255 = open in this direction
                await g.open()
                assert model.writes[-1][1] >> 8 == 255
                _ = await g.grasp(force_pct=20.0, speed_pct=40.0)
                ctrl, pos, sf = model.writes[-1]
                assert (pos >> 8, sf >> 8, sf & 0xFF) == (0, 102, 51)
            finally:
                await g.close()

    asyncio.run(asyncio.wait_for(scenario(), 30.0))
