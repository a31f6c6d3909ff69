"""The domain: kinematics, motion, perception, planning, the cell state machine, simulation.

``rog_cell.cell`` never imports ``rog_cell.server`` or ``rog_cell.web``. Devices are reached
through the small Protocols in :mod:`rog_cell.cell.devices`; drivers in ``rog_cell.drivers``
implement them.
"""
