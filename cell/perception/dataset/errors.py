"""The error of the dataset pipeline."""

from __future__ import annotations

from ...errors import CellError

__all__ = ["DatasetError"]


class DatasetError(CellError, ValueError):
    """A dataset input the user can fix: unreadable video, empty folder, label without image, ...

    The message is one line; the CLI prints it without a traceback.
    """
