"""The active camera mount ``T_co_ca``: one mutable holder that perception reads at each capture.

The configured ``kinematics.T_co_ca`` is the start value; an accepted hand-eye calibration
replaces it (:meth:`CameraMount.set`), and a previous one can be restored the same way. Readers
get a copy, so a later change never alters a pose already in use.
"""

from __future__ import annotations

import threading

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..pose import validate_transform

__all__ = ["CameraMount"]


class CameraMount:
    """The camera optical frame in the flange frame, as currently believed.

    Args:
        T_co_ca: (4, 4) initial mount (m), e.g. ``kinematics.T_co_ca``.
        source: where it came from (``config`` or ``calibration:<id>``).
    """

    def __init__(self, T_co_ca: ArrayLike, *, source: str = "config") -> None:
        self._lock = threading.Lock()
        self._T = validate_transform(T_co_ca, what="T_co_ca").copy()
        self._source = source

    @property
    def T_co_ca(self) -> NDArray[np.float64]:
        """(4, 4) the active mount (a copy), m."""
        with self._lock:
            return self._T.copy()

    @property
    def source(self) -> str:
        with self._lock:
            return self._source

    def set(self, T_co_ca: ArrayLike, *, source: str) -> None:
        """Make ``T_co_ca`` (4, 4, m) the active mount."""
        T = validate_transform(T_co_ca, what="T_co_ca").copy()
        with self._lock:
            self._T = T
            self._source = source
