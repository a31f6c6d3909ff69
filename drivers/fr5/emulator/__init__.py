"""The shipped FR5 controller emulator (``rog-cell emulator``): see :mod:`.controller`."""

from .controller import EmulatorOptions, Fr5Emulator, RecordedCall

__all__ = ["EmulatorOptions", "Fr5Emulator", "RecordedCall"]
