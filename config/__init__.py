"""Shipped configuration files (data only): the default simulated cell and the FR5 model."""

from pathlib import Path

CONFIG_DIR = Path(__file__).resolve().parent
"""Folder holding ``cell.yaml``, ``fr5.urdf`` and the other shipped files."""
