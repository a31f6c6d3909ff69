"""The Jodell gripper through the FR5 tool port, against the controller emulator."""

from __future__ import annotations

import asyncio

import numpy as np
import pytest

from rog_cell.cell.config import CellConfig, GripperFr5ToolConfig
from rog_cell.cell.devices import Gripper, GripperFault
from rog_cell.cell.kinematics import load_fr5_model
from rog_cell.drivers.fr5 import Fr5Client, RpcSettings, SafetyLimits
from rog_cell.drivers.fr5.emulator import EmulatorOptions, Fr5Emulator
from rog_cell.drivers.gripper.jodell_tool import JodellToolPortGripper

CFG = CellConfig()
MODEL = load_fr5_model(CFG)


async def _rig(**gripper: object) -> tuple[Fr5Emulator, Fr5Client, JodellToolPortGripper]:
    emu = await Fr5Emulator(CFG, EmulatorOptions(time_scale=10.0)).start()
    limits = SafetyLimits(MODEL, np.full(3, -1.0), np.full(3, 1.2))
    client = Fr5Client(RpcSettings("127.0.0.1", emu.ports["rpc"]), text_port=emu.ports["text"], limits=limits)
    g = JodellToolPortGripper(GripperFr5ToolConfig(kind="fr5_tool", poll_period_s=0.005, **gripper), client)
    return emu, client, g


def test_grasp_reports_held_object_and_miss() -> None:
    async def scenario() -> None:
        emu, client, g = await _rig(company=1)
        try:
            assert isinstance(g, Gripper)
            await g.start()
            assert [c.method for c in emu.calls[:3]] == ["SetGripperConfig", "ActGripper", "ActGripper"]
            await g.open()
            assert g.state().width_m == pytest.approx(0.05)
            emu.set_gripper_object(60.0)  # an object 20 mm wide stops the fingers at 60 % closed
            out = await g.grasp(force_pct=30.0)
            assert out.holding and out.width_m == pytest.approx(0.02, abs=0.001)
            move = [c for c in emu.calls if c.method == "MoveGripper"][-1]
            assert move.params[1:4] == (100, 100, 30) and len(move.params) == 10
            await g.open()
            assert not g.state().holding
            emu.set_gripper_object(None)
            miss = await g.grasp()
            assert not miss.holding and miss.width_m == pytest.approx(0.0, abs=1e-6)
        finally:
            await client.close()
            await emu.close()

    asyncio.run(scenario())


def test_inactive_gripper_is_a_fault() -> None:
    async def scenario() -> None:
        emu, client, g = await _rig()
        try:
            with pytest.raises(GripperFault) as info:
                await g.grasp()
            assert info.value.code == 73
        finally:
            await client.close()
            await emu.close()

    asyncio.run(scenario())
