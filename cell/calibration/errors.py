"""Calibration errors: one root, and refusals that carry a machine-readable reason."""

from __future__ import annotations

from ..errors import CellError

__all__ = [
    "CalibrationError",
    "CalibrationInvalid",
    "SampleRefused",
    "SolveRefused",
    "AcceptRefused",
    "CalibrationStateError",
]


class CalibrationError(CellError):
    """Root of the calibration errors."""


class CalibrationInvalid(CalibrationError, ValueError):
    """A calibration request is malformed (bad board definition, unknown sample index, ...).

    Attributes:
        field: the request field at fault.
    """

    def __init__(self, field: str, message: str) -> None:
        self.field = field
        super().__init__(message)


class _Refusal(CalibrationError):
    """A refusal with a stable ``reason`` code and a sentence for the operator."""

    def __init__(self, reason: str, message: str) -> None:
        self.reason = reason
        super().__init__(message)


class SampleRefused(_Refusal):
    """A sample was not taken. Reasons: ``no_board``, ``too_few_corners``, ``pose_failed``,
    ``reprojection_too_large``, ``robot_moving``, ``robot_fault``, ``duplicate_pose``, ``cell_busy``,
    ``session_full``."""


class SolveRefused(_Refusal):
    """No hand-eye solution. Reasons: ``too_few_samples``, ``too_little_rotation``,
    ``single_rotation_axis``, ``solver_failed``."""


class AcceptRefused(_Refusal):
    """A solution was not accepted. Reasons: ``not_solved``, ``residuals_too_large``,
    ``stale_solution``."""


class CalibrationStateError(CalibrationError):
    """The request does not fit the session's state (e.g. no pose plan, session closed)."""
