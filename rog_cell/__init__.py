"""ROG-Cell: cell controller for orientation-aware produce pick-and-place.

The import package ``rog_cell`` bundles the repository's top-level folders:
``rog_cell.cell`` (``cell/``, the domain), ``rog_cell.drivers`` (``drivers/``),
``rog_cell.server`` (``server/``), ``rog_cell.web`` (``web/``) and ``rog_cell.config``
(``config/``, shipped YAML and URDF files).
"""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("rog-cell")
except PackageNotFoundError:  # pragma: no cover - running from a bare source tree
    __version__ = "0.0.0+source"

__all__ = ["__version__"]
