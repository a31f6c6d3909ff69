"""Device drivers (robot, gripper, camera) implementing the Protocols in ``rog_cell.cell.devices``."""
