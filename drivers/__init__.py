"""Sensor and file access for handtrack: frames in, plain numpy arrays out.

This package knows OpenNI2 devices and ``.oni`` files and nothing of hands.
Every source implements the small protocol in :mod:`drivers.base`; OpenNI2 is
imported lazily, so ``import drivers`` works on a machine without it.
"""

from drivers.base import Frame, FrameSource, Intrinsics, DEVICE_DEFAULT_FOV_RAD
from drivers.errors import (
    DriverError,
    OpenNI2NotFoundError,
    DeviceNotFoundError,
    RecordingError,
    OniFormatError,
)

__all__ = [
    "Frame",
    "FrameSource",
    "Intrinsics",
    "DEVICE_DEFAULT_FOV_RAD",
    "DriverError",
    "OpenNI2NotFoundError",
    "DeviceNotFoundError",
    "RecordingError",
    "OniFormatError",
]
