"""Exceptions raised by the driver layer; the CLI turns them into one-line messages."""

from __future__ import annotations

__all__ = ["DeviceNotFoundError", "DriverError", "OniFormatError", "OpenNI2NotFoundError", "RecordingError"]


class DriverError(Exception):
    """Base class: anything the driver layer cannot do, said in one sentence."""


class OpenNI2NotFoundError(DriverError):
    """libOpenNI2 (or its drivers) could not be found or loaded."""


class DeviceNotFoundError(DriverError):
    """No device is connected, or none answers to the given URI."""


class RecordingError(DriverError):
    """A recording could not be written, or does not play back complete."""


class OniFormatError(DriverError):
    """A file is not an ``.oni`` recording, or is damaged.

    ``offset`` is the byte offset of the damaged record when known, ``record``
    a short description of it (e.g. ``"NEW_DATA #12 of stream 2"``).
    """

    def __init__(self, message: str, *, path: str | None = None,
                 offset: int | None = None, record: str | None = None) -> None:
        self.path = path
        self.offset = offset
        self.record = record
        parts = [message]
        if record is not None:
            parts.append(f"record {record}")
        if offset is not None:
            parts.append(f"at byte {offset}")
        text = ", ".join(parts)
        super().__init__(f"{path}: {text}" if path else text)


def plain_warning(message: Warning | str, category: type[Warning], filename: str, lineno: int,
                  line: str | None = None) -> str:
    """A warning as the console shows it: ``warning: <message>``, one line, no source location."""
    return f"warning: {message}\n"


def use_plain_warnings() -> None:
    """Show every warning of this process as :func:`plain_warning` (for the command line only)."""
    import warnings

    warnings.formatwarning = plain_warning
