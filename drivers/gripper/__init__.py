"""Gripper drivers: the simulated Jodell RG52-050 (more in the hardware issue)."""
