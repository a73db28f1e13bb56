"""A live OpenNI2 device (Asus Xtion, ``Dummy``, ...) as a frame source.

Opening a device picks the colour (RGB888) and depth (DEPTH_1_MM) video modes
nearest to the requested ``width × height @ fps``, turns depth→colour
registration and depth/colour frame sync on when the device supports them and
mirroring off; everything it could not do is said in :attr:`OpenNI2Device.notes`
(and as a :class:`DriverWarning`), never silently.

Frames are paired by timestamp: a colour and a depth frame form a pair when
``|t_colour − t_depth| ≤ pair_tolerance_us`` (default half a frame period);
a frame that finds no partner is counted in ``stats.unpaired``, gaps in a
stream's ``frameIndex`` in ``stats.dropped``.

The helpers at the bottom (:func:`frame_to_numpy`, :func:`stop_and_destroy`)
are shared with :mod:`drivers.oni_replay` and :mod:`drivers.recorder`.
"""

from __future__ import annotations

__all__ = ["CaptureStats", "DUMMY_URI", "DeviceInfo", "DriverWarning", "OpenNI2Device", "STOP_SETTLE_S",
           "VideoModeInfo", "connected_uris", "describe_device", "frame_to_numpy", "list_devices", "nearest_mode",
           "open_openni2_device", "stop_and_destroy"]

import os
import time
import warnings
from collections import deque
from dataclasses import dataclass
from typing import Any, Iterator, Sequence

import numpy as np

from drivers.base import Frame, Intrinsics
from drivers.errors import DeviceNotFoundError, DriverError
from drivers.openni2_lib import load_openni2

#: time (s) to let a device/player thread finish its current frame after
#: ``stop()`` before the stream is destroyed (destroying it sooner can crash).
STOP_SETTLE_S = 0.1
_PAIR_QUEUE = 4  # frames kept per stream while waiting for a partner


class DriverWarning(UserWarning):
    """Something the driver could not do as asked (the message says what and what it did instead)."""


@dataclass(frozen=True)
class VideoModeInfo:
    """One video mode a sensor offers: ``width × height @ fps`` in ``pixel_format`` (OpenNI2 name)."""

    width: int
    height: int
    fps: int
    pixel_format: str

    def __str__(self) -> str:
        return f"{self.width}x{self.height}@{self.fps} {self.pixel_format}"


@dataclass(frozen=True)
class DeviceInfo:
    """What ``handtrack devices`` lists for one device."""

    uri: str
    vendor: str
    name: str
    usb_vendor_id: int
    usb_product_id: int
    color_modes: tuple[VideoModeInfo, ...]
    depth_modes: tuple[VideoModeInfo, ...]


@dataclass
class CaptureStats:
    """Counters of a live capture (mutable: updated while frames arrive)."""

    color_frames: int = 0
    depth_frames: int = 0
    pairs: int = 0
    unpaired: int = 0
    dropped: int = 0


def _decode(value: Any) -> str:
    return value.decode("utf-8", "replace") if isinstance(value, bytes) else str(value)


def _format_name(pixel_format: Any) -> str:
    return str(pixel_format).rsplit(".", 1)[-1].replace("ONI_PIXEL_FORMAT_", "")


def _modes(device: Any, sensor_type: Any) -> tuple[VideoModeInfo, ...]:
    info = device.get_sensor_info(sensor_type)
    if info is None:
        return ()
    return tuple(VideoModeInfo(int(m.resolutionX), int(m.resolutionY), int(m.fps), _format_name(m.pixelFormat))
                 for m in info.videoModes)


DUMMY_URI = "Dummy"


def connected_uris(openni2: Any) -> list[bytes]:
    """URIs of connected devices. ``Dummy`` (OpenNI2's test device) and recordings are left out:
    OpenNI2 lists them once they have been opened in this process (also after the file is
    gone, hence the path-shape tests; USB URIs look like ``1d27/0601@1/2``)."""
    return [u for u in openni2.Device.enumerate_uris()
            if u != DUMMY_URI.encode() and not _looks_like_file(u)]


def _looks_like_file(uri: bytes) -> bool:
    return os.path.isfile(uri) or uri.startswith(b"/") or uri.lower().endswith((b".oni", b".tmp"))


def open_openni2_device(openni2: Any, uri: str | None) -> Any:
    """Open ``uri`` (``None``: the first connected device) or raise :class:`DeviceNotFoundError`."""
    if uri is None:
        uris = connected_uris(openni2)
        if not uris:
            raise DeviceNotFoundError("no OpenNI2 device connected (plug the sensor in, "
                                      "or use --device Dummy for OpenNI2's test device)")
        raw = uris[0]
    else:
        raw = uri.encode() if isinstance(uri, str) else uri
    try:
        return openni2.Device(raw)
    except Exception as exc:  # the bindings raise OpenNIError with a C status
        raise DeviceNotFoundError(f"no OpenNI2 device answers to URI {_decode(raw)!r} "
                                  f"(connected: {', '.join(map(_decode, connected_uris(openni2))) or 'none'})"
                                  ) from exc


def list_devices(redist: str | None = None) -> list[DeviceInfo]:
    """All connected devices with their colour and depth video modes (``Dummy`` is not listed)."""
    openni2 = load_openni2(redist)
    out: list[DeviceInfo] = []
    for raw in connected_uris(openni2):
        device = openni2.Device(raw)
        try:
            out.append(describe_device(openni2, device))
        finally:
            device.close()
    return out


def describe_device(openni2: Any, device: Any) -> DeviceInfo:
    info = device.get_device_info()
    return DeviceInfo(uri=_decode(info.uri), vendor=_decode(info.vendor), name=_decode(info.name),
                      usb_vendor_id=int(info.usbVendorId), usb_product_id=int(info.usbProductId),
                      color_modes=_modes(device, openni2.SENSOR_COLOR),
                      depth_modes=_modes(device, openni2.SENSOR_DEPTH))


def nearest_mode(modes: Sequence[Any], pixel_format: Any, width: int, height: int, fps: int) -> Any | None:
    """The mode of ``pixel_format`` minimising (|W·H − w·h|, |W − w|, |fps − f|) lexicographically."""
    candidates = [m for m in modes if m.pixelFormat == pixel_format]
    if not candidates:
        return None
    return min(candidates, key=lambda m: (abs(m.resolutionX * m.resolutionY - width * height),
                                          abs(m.resolutionX - width), abs(m.fps - fps)))


def _same_mode(a: Any, b: Any) -> bool:
    return ((a.resolutionX, a.resolutionY, a.fps, a.pixelFormat)
            == (b.resolutionX, b.resolutionY, b.fps, b.pixelFormat))


def frame_to_numpy(frame: Any, channels: int, dtype: type) -> np.ndarray:
    """Copy an OpenNI2 frame into a (H, W[, channels]) array, honouring its stride (bytes per row)."""
    itemsize = np.dtype(dtype).itemsize
    height, width, stride = int(frame.height), int(frame.width), int(frame.stride)
    raw = np.frombuffer(frame.get_buffer_as_uint8(), dtype=np.uint8, count=height * stride)
    rows = raw.reshape(height, stride)[:, : width * channels * itemsize]
    arr = rows.copy().view(dtype)  # always a copy: the buffer is OpenNI2's and is reused after release
    return arr.reshape(height, width, channels) if channels > 1 else arr.reshape(height, width)


def stop_and_destroy(streams: Sequence[Any], fps: float = 30.0) -> None:
    """Stop ``streams``, wait more than one frame period, then destroy them (see :data:`STOP_SETTLE_S`)."""
    live = [s for s in streams if s is not None]
    for s in live:
        try:
            s.stop()
        except Exception:  # already stopped or device gone: destroying still applies
            pass
    if live:
        time.sleep(max(STOP_SETTLE_S, 2.0 / max(fps, 1.0)))
    for s in live:
        try:
            s.close()
        except Exception:
            pass


class OpenNI2Device:
    """Live colour + registered depth from an OpenNI2 device (frame source, ``frame_count = None``).

    ``uri=None`` opens the first connected device; ``"Dummy"`` opens OpenNI2's
    test device (320×240 @ 30). ``read_timeout_s`` bounds the wait for the
    next frame; a device that stays silent longer raises :class:`DriverError`.
    """

    frame_count = None

    def __init__(self, uri: str | None = None, *, width: int = 640, height: int = 480, fps: int = 30,
                 registration: bool = True, sync: bool = True, redist: str | None = None,
                 pair_tolerance_us: int | None = None, read_timeout_s: float = 2.0) -> None:
        self._openni2 = openni2 = load_openni2(redist)
        self._color = self._depth = None
        self._closed = False
        self._started = False
        self.notes: list[str] = []
        self.stats = CaptureStats()
        self.read_timeout_s = float(read_timeout_s)
        self._device = open_openni2_device(openni2, uri)
        try:
            self._configure(width, height, fps, registration, sync)
        except BaseException:
            self.close()
            raise
        self.pair_tolerance_us = (int(pair_tolerance_us) if pair_tolerance_us is not None
                                  else int(0.5e6 / self.fps))

    # -- opening -------------------------------------------------------------------------
    def _note(self, text: str) -> None:
        self.notes.append(text)
        warnings.warn(text, DriverWarning, stacklevel=3)

    def _configure(self, width: int, height: int, fps: int, registration: bool, sync: bool) -> None:
        o, device = self._openni2, self._device
        self.uri = _decode(device.get_device_info().uri)
        if not device.has_sensor(o.SENSOR_COLOR) or not device.has_sensor(o.SENSOR_DEPTH):
            missing = "colour" if not device.has_sensor(o.SENSOR_COLOR) else "depth"
            raise DriverError(f"device {self.uri!r} has no {missing} sensor")
        color_mode = nearest_mode(device.get_sensor_info(o.SENSOR_COLOR).videoModes,
                                  o.PIXEL_FORMAT_RGB888, width, height, fps)
        if color_mode is None:
            raise DriverError(f"device {self.uri!r} offers no RGB888 colour mode")
        depth_mode = nearest_mode(device.get_sensor_info(o.SENSOR_DEPTH).videoModes,
                                  o.PIXEL_FORMAT_DEPTH_1_MM, color_mode.resolutionX, color_mode.resolutionY,
                                  color_mode.fps)
        if depth_mode is None:
            raise DriverError(f"device {self.uri!r} offers no DEPTH_1_MM depth mode")
        for label, mode in (("colour", color_mode), ("depth", depth_mode)):
            if (mode.resolutionX, mode.resolutionY, mode.fps) != (width, height, fps):
                self._note(f"{label}: {width}x{height}@{fps} is not offered by {self.uri!r}, "
                           f"using {mode.resolutionX}x{mode.resolutionY}@{mode.fps}")
        self._color = device.create_color_stream()
        self._depth = device.create_depth_stream()
        for label, stream, mode in (("colour", self._color, color_mode), ("depth", self._depth, depth_mode)):
            if _same_mode(stream.get_video_mode(), mode):
                continue  # some devices (Dummy) refuse to set even their only mode
            try:
                stream.set_video_mode(mode)
            except Exception as exc:
                raise DriverError(f"device {self.uri!r} refused the {label} mode "
                                  f"{mode.resolutionX}x{mode.resolutionY}@{mode.fps} ({exc})") from exc
        self.width, self.height = int(color_mode.resolutionX), int(color_mode.resolutionY)
        self.fps = float(color_mode.fps)
        self.color_mode, self.depth_mode = color_mode, depth_mode

        self.registration = False
        if registration:
            if device.is_image_registration_mode_supported(o.IMAGE_REGISTRATION_DEPTH_TO_COLOR):
                device.set_image_registration_mode(o.IMAGE_REGISTRATION_DEPTH_TO_COLOR)
                self.registration = True
            else:
                self._note(f"depth-to-colour registration is not supported by {self.uri!r}: "
                           "depth is not registered to colour")
        self.sync = False
        if sync:
            try:
                device.set_depth_color_sync_enabled(True)
                self.sync = bool(device.get_depth_color_sync_enabled())
            except Exception:
                self.sync = False
            if not self.sync:
                self._note(f"depth/colour frame sync is not supported by {self.uri!r}")
        for label, stream in (("colour", self._color), ("depth", self._depth)):
            try:
                stream.set_mirroring_enabled(False)
            except Exception:
                self.notes.append(f"{label}: mirroring cannot be set on {self.uri!r} (left as the device has it)")
        self.intrinsics = self._read_intrinsics()

    def _read_intrinsics(self) -> Intrinsics:
        try:
            hfov = float(self._color.get_horizontal_fov())
            vfov = float(self._color.get_vertical_fov())
            return Intrinsics.from_fov(self.width, self.height, hfov, vfov, source="device")
        except Exception:
            intr = Intrinsics.default_for(self.width, self.height)
            self._note(f"{self.uri!r} reports no field of view: using the documented default of "
                       f"{intr.source.split(':', 1)[1]} ({intr.hfov_rad:.4f} x {intr.vfov_rad:.4f} rad)")
            return intr

    # -- raw access for the recorder --------------------------------------------------------
    @property
    def color_stream(self) -> Any:
        """The raw OpenNI2 colour stream (for :mod:`drivers.recorder`)."""
        return self._color

    @property
    def depth_stream(self) -> Any:
        """The raw OpenNI2 depth stream (for :mod:`drivers.recorder`)."""
        return self._depth

    def start(self) -> None:
        """Start both streams (iteration does this on its own)."""
        if self._closed:
            raise DriverError(f"device {self.uri!r} is closed")
        if not self._started:
            self._color.start()
            self._depth.start()
            self._started = True

    def wait_frame(self, timeout_s: float | None = None) -> tuple[str, Any]:
        """The next raw frame of either stream: ``("color" | "depth", VideoFrame)``; caller closes it.

        Raises :class:`DriverError` when neither stream delivers within ``timeout_s``.
        """
        timeout = self.read_timeout_s if timeout_s is None else timeout_s
        ready = self._openni2.wait_for_any_stream([self._color, self._depth], timeout)
        if ready is None:
            raise DriverError(f"device {self.uri!r} delivered no frame for {timeout:g} s")
        kind = "color" if ready is self._color else "depth"
        return kind, ready.read_frame()

    # -- the frame-source protocol ------------------------------------------------------------
    def __iter__(self) -> Iterator[Frame]:
        """Pairs of (colour, depth) frames matched by timestamp, forever (until :meth:`close`)."""
        self.start()
        last_index: dict[str, int | None] = {"color": None, "depth": None}
        queues: dict[str, deque[tuple[int, np.ndarray]]] = {"color": deque(), "depth": deque()}
        while not self._closed:
            kind, raw = self.wait_frame()
            try:
                index, ts = int(raw.frameIndex), int(raw.timestamp)
                data = (frame_to_numpy(raw, 3, np.uint8) if kind == "color"
                        else frame_to_numpy(raw, 1, np.uint16))
            finally:
                raw.close()
            if kind == "color":
                self.stats.color_frames += 1
            else:
                self.stats.depth_frames += 1
            prev = last_index[kind]
            if prev is not None and index > prev + 1:
                self.stats.dropped += index - prev - 1
            last_index[kind] = index
            own, other = queues[kind], queues["depth" if kind == "color" else "color"]
            match = next((k for k, (t, _) in enumerate(other) if abs(t - ts) <= self.pair_tolerance_us), None)
            if match is None:
                own.append((ts, data))
                if len(own) > _PAIR_QUEUE:
                    own.popleft()
                    self.stats.unpaired += 1
                continue
            # older frames on either side can no longer be paired in order
            self.stats.unpaired += match + len(own)
            for _ in range(match):
                other.popleft()
            partner = other.popleft()
            own.clear()
            (tc, rgb), (td, depth) = ((ts, data), partner) if kind == "color" else (partner, (ts, data))
            frame = Frame(index=self.stats.pairs, timestamp_us=tc, rgb=rgb, depth=depth,
                          depth_timestamp_us=td, meta={"uri": self.uri})
            self.stats.pairs += 1
            yield frame

    def close(self) -> None:
        """Stop and destroy the streams (waiting a frame period first), then close the device."""
        if self._closed:
            return
        self._closed = True
        stop_and_destroy([self._color, self._depth], getattr(self, "fps", 30.0))
        self._color = self._depth = None
        device, self._device = getattr(self, "_device", None), None
        if device is not None:
            try:
                device.close()
            except Exception:
                pass

    def __enter__(self) -> "OpenNI2Device":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __del__(self) -> None:  # pragma: no cover - best effort
        try:
            self.close()
        except Exception:
            pass
