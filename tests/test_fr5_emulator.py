"""The emulator as a plain XML-RPC client (like the vendor SDK's ServerProxy) sees it: its quirks."""

from __future__ import annotations

import asyncio
import xmlrpc.client
from typing import Any

import numpy as np
import pytest

from rog_cell.cell.config import CellConfig
from rog_cell.cell.kinematics import fk_flange, load_fr5_model
from rog_cell.cell.pose import transform_to_wire
from rog_cell.drivers.fr5.emulator import Fr5Emulator

CFG = CellConfig()
MODEL = load_fr5_model(CFG)
HOME = np.asarray(CFG.motion.home_joints_rad)


def _call(port: int, path: str, method: str, *params: Any) -> Any:
    proxy = xmlrpc.client.ServerProxy(f"http://127.0.0.1:{port}{path}")
    return getattr(proxy, method)(*params)


def test_reply_shapes_faults_and_power_off() -> None:
    async def scenario() -> None:
        emu = await Fr5Emulator(CFG).start()
        port = emu.ports["rpc"]
        try:
            call = lambda *a: asyncio.to_thread(_call, port, *a)  # noqa: E731
            joints = await call("/RPC2", "GetActualJointPosDegree", 1)
            assert joints[0] == 0 and np.allclose(joints[1:], np.degrees(HOME))
            flange = await call("/", "GetActualToolFlangePose", 1)
            assert np.allclose(flange[1:], transform_to_wire(fk_flange(MODEL, HOME)), atol=1e-9)
            assert await call("/RPC2", "SetSpeed", 50) == 0
            assert await call("/RPC2", "GetRobotErrorCode") == [0, 0, 0]
            for method, params, code in (
                ("NoSuch", (), -506),
                ("Mode", (1, 1), -502),
                ("MoveL", ([0.0] * 12,), -502),
            ):
                with pytest.raises(xmlrpc.client.Fault) as info:
                    await call("/RPC2", method, *params)
                assert info.value.faultCode == code
            far = [900.0, 400.0, 300.0, 180.0, 0.0, 0.0]
            assert (await call("/RPC2", "GetInverseKin", 0, far, -1))[0] == 112
            assert await call("/RPC2", "MoveCart", far, 0, 0, 20.0, 0.0, 100.0, -1.0, -1) == 112
            emu.fault(4, 9)
            assert await call("/RPC2", "GetActualTCPPose", 1) == [14, 0, 0, 0, 0, 0, 0]
            assert await call("/RPC2", "GetRobotErrorCode") == [0, 4, 9]
            assert await call("/RPC2", "ResetAllError") == 0
            q_bad = np.degrees(HOME).tolist()
            q_bad[2] = 170.0
            zero = [0.0] * 6
            args = (q_bad, zero, 0, 0, 20.0, 0.0, 100.0, [0.0] * 4, 0.0, 0, zero)
            assert await call("/RPC2", "MoveJ", *args) == 4
            assert await call("/RPC2", "GetRobotErrorCode") == [0, 1, 22], "soft-limit violation latches 1/22"
            with pytest.raises((OSError, xmlrpc.client.ProtocolError)):  # the controller "powers off"
                await call("/RPC2", "system.listMethods")
            assert emu.powered_off
            with pytest.raises((OSError, xmlrpc.client.ProtocolError)):
                await call("/RPC2", "GetRobotErrorCode")
        finally:
            await emu.close()

    asyncio.run(asyncio.wait_for(scenario(), 30.0))
