"""The frame-source protocol every driver implements.

A source yields :class:`Frame` records (``rgb`` H×W×3 uint8, ``depth`` H×W
uint16 millimetres registered to ``rgb``, ``timestamp_us``, ``index``) and
exposes ``width``, ``height``, ``fps``, ``intrinsics`` and ``frame_count``
(``None`` for a live device). Sources are context managers; ``close()`` is
idempotent.
"""

from __future__ import annotations

__all__ = ["DEFAULT_DEVICE", "DEVICE_DEFAULT_FOV_RAD", "Frame", "FrameSource", "Intrinsics"]

import math
from dataclasses import dataclass, field
from typing import Any, Iterator, Mapping, Protocol, runtime_checkable

import numpy as np

# Documented per-device colour-stream fields of view (horizontal, vertical) in
# radians, used only when neither the recording nor the device reports one.
# Values are what OpenNI2's PS1080 driver reports for the colour stream.
DEVICE_DEFAULT_FOV_RAD: Mapping[str, tuple[float, float]] = {
    "xtion_pro_live": (1.0145, 0.7898),
    "carmine": (1.0145, 0.7898),
    "astra": (1.0229, 0.7950),
}
DEFAULT_DEVICE = "xtion_pro_live"


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics of the colour stream (docs/conventions.md#camera-pixels-and-depth).

    ``fx = W / (2 tan(hfov/2))``, ``fy = H / (2 tan(vfov/2))``, ``cx = W/2``,
    ``cy = H/2``; ``u = fx X/Z + cx``, ``v = fy Y/Z + cy`` (pixels, camera
    frame x right, y down, z forward, mm). ``source`` says where the numbers
    came from: ``"recording"``, ``"device"`` or ``"default:<device>"``.
    """

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    source: str = "recording"

    @classmethod
    def from_fov(cls, width: int, height: int, hfov_rad: float, vfov_rad: float,
                 source: str = "recording") -> "Intrinsics":
        if not (0.0 < hfov_rad < math.pi and 0.0 < vfov_rad < math.pi):
            raise ValueError(f"field of view out of range: hfov={hfov_rad!r} rad, vfov={vfov_rad!r} rad")
        return cls(
            width=int(width), height=int(height),
            fx=width / (2.0 * math.tan(hfov_rad / 2.0)),
            fy=height / (2.0 * math.tan(vfov_rad / 2.0)),
            cx=width / 2.0, cy=height / 2.0, source=source,
        )

    @classmethod
    def default_for(cls, width: int, height: int, device: str = DEFAULT_DEVICE) -> "Intrinsics":
        hfov, vfov = DEVICE_DEFAULT_FOV_RAD[device]
        return cls.from_fov(width, height, hfov, vfov, source=f"default:{device}")

    @property
    def hfov_rad(self) -> float:
        return 2.0 * math.atan(self.width / (2.0 * self.fx))

    @property
    def vfov_rad(self) -> float:
        return 2.0 * math.atan(self.height / (2.0 * self.fy))

    @property
    def matrix(self) -> np.ndarray:
        """3×3 camera matrix K."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    def to_dict(self) -> dict[str, float]:
        return {"fx": self.fx, "fy": self.fy, "cx": self.cx, "cy": self.cy}


@dataclass(frozen=True)
class Frame:
    """One colour + depth pair.

    ``index`` is the 0-based position of the pair in the source;
    ``timestamp_us`` the colour frame's timestamp (µs), ``depth_timestamp_us``
    the depth frame's. ``rgb`` (H, W, 3) uint8 RGB order; ``depth`` (H, W)
    uint16 mm, 0 = no reading.
    """

    index: int
    timestamp_us: int
    rgb: np.ndarray
    depth: np.ndarray
    depth_timestamp_us: int | None = None
    meta: Mapping[str, Any] = field(default_factory=dict, compare=False)


@runtime_checkable
class FrameSource(Protocol):
    """What every driver offers (structural: no base class needed)."""

    width: int
    height: int
    fps: float
    intrinsics: Intrinsics
    frame_count: int | None

    def __iter__(self) -> Iterator[Frame]: ...

    def close(self) -> None: ...

    def __enter__(self) -> "FrameSource": ...

    def __exit__(self, *exc: object) -> None: ...
