"""Camera drivers implementing :class:`rog_cell.cell.devices.Camera`.

* :class:`~rog_cell.drivers.camera.sim.SimD405` — simulated D405 rendering the table scene.
"""

from __future__ import annotations

from .sim import SimD405

__all__ = ["SimD405"]
