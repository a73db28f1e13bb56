"""Live capture from OpenNI2's Dummy device through OpenNI2Device (the real library, no mocks)."""

from __future__ import annotations

import itertools
import warnings

import numpy as np
import pytest

from drivers.base import FrameSource
from drivers.errors import DeviceNotFoundError, OpenNI2NotFoundError
from drivers.openni2_device import DriverWarning, OpenNI2Device, list_devices, nearest_mode
from drivers.openni2_lib import load_openni2
from fixtures.openni2_recordings import match_dummy_depth, match_dummy_rgb


@pytest.fixture(scope="module")
def openni2():
    return load_openni2()


@pytest.fixture(scope="module")
def dummy_frames():
    """12 consecutive pairs from Dummy, plus the device's attributes and notes."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        with OpenNI2Device("Dummy") as device:
            frames = list(itertools.islice(device, 12))
            attrs = dict(width=device.width, height=device.height, fps=device.fps, intrinsics=device.intrinsics,
                         notes=list(device.notes), registration=device.registration, sync=device.sync,
                         stats=device.stats, frame_count=device.frame_count,
                         is_source=isinstance(device, FrameSource))
    attrs["warnings"] = [str(w.message) for w in caught if issubclass(w.category, DriverWarning)]
    return frames, attrs


def test_dummy_opens_at_its_only_mode_and_says_so(dummy_frames):
    _, a = dummy_frames
    assert (a["width"], a["height"], a["fps"]) == (320, 240, 30.0)
    assert a["frame_count"] is None and a["is_source"]
    assert any("640x480@30 is not offered" in n and "320x240@30" in n for n in a["notes"])
    # Dummy cannot register depth to colour: this must be said, not hidden
    assert a["registration"] is False
    assert any("registration is not supported" in n for n in a["notes"])
    assert a["sync"] is True


def test_dummy_intrinsics_fall_back_to_the_documented_default_with_a_warning(dummy_frames):
    _, a = dummy_frames
    intr = a["intrinsics"]
    assert intr.source == "default:xtion_pro_live"
    assert intr.hfov_rad == pytest.approx(1.0145, abs=1e-6)
    assert intr.vfov_rad == pytest.approx(0.7898, abs=1e-6)
    assert (intr.cx, intr.cy) == (160.0, 120.0)
    assert any("field of view" in w for w in a["warnings"])


def test_dummy_frames_are_paired_numpy_arrays_with_the_dummy_picture(dummy_frames):
    frames, a = dummy_frames
    assert [f.index for f in frames] == list(range(12))
    for f in frames:
        assert f.rgb.shape == (240, 320, 3) and f.rgb.dtype == np.uint8 and f.rgb.flags.c_contiguous
        assert f.depth.shape == (240, 320) and f.depth.dtype == np.uint16
        # Dummy stamps frame k with k * 33000 us in both streams: paired frames share it
        assert f.timestamp_us == f.depth_timestamp_us
        assert f.timestamp_us % 33000 == 0
        assert match_dummy_depth(f.depth) is not None
    # Dummy's picture runs on from when the stream was created, not from frame 1: the
    # picture numbers are not the frame numbers, but they advance with them
    pictures = np.array([match_dummy_rgb(f.rgb) or -1 for f in frames])
    assert np.all(pictures > 0)
    assert np.all(np.diff(pictures) > 0)
    ts = np.array([f.timestamp_us for f in frames])
    assert np.all(np.diff(ts) > 0)
    s = a["stats"]
    assert s.pairs == 12 and s.color_frames >= 12 and s.depth_frames >= 12


def test_unknown_uri_is_a_clear_error(openni2):
    with pytest.raises(DeviceNotFoundError, match="no OpenNI2 device answers to URI 'no-such-device'"):
        OpenNI2Device("no-such-device")


def test_no_device_connected_is_a_clear_error(openni2):
    from drivers.openni2_device import connected_uris

    if connected_uris(openni2):
        pytest.skip("a real device is connected")
    assert list_devices() == []
    with pytest.raises(DeviceNotFoundError, match="no OpenNI2 device connected"):
        OpenNI2Device()


def test_explicit_redist_without_library_is_a_clear_error(tmp_path):
    from drivers.openni2_lib import locate

    with pytest.raises(OpenNI2NotFoundError, match="no libOpenNI2.so"):
        locate(tmp_path)


def test_nearest_mode_prefers_resolution_then_fps(openni2):
    VM = openni2.VideoMode
    rgb, depth = openni2.PIXEL_FORMAT_RGB888, openni2.PIXEL_FORMAT_DEPTH_1_MM
    modes = [VM(resolutionX=320, resolutionY=240, fps=30, pixelFormat=rgb),
             VM(resolutionX=640, resolutionY=480, fps=15, pixelFormat=rgb),
             VM(resolutionX=640, resolutionY=480, fps=30, pixelFormat=depth),
             VM(resolutionX=1280, resolutionY=1024, fps=30, pixelFormat=rgb)]
    best = nearest_mode(modes, rgb, 640, 480, 30)
    assert (best.resolutionX, best.resolutionY, best.fps) == (640, 480, 15)
    best = nearest_mode(modes, depth, 320, 240, 30)
    assert (best.resolutionX, best.resolutionY, best.fps) == (640, 480, 30)
    assert nearest_mode(modes, openni2.PIXEL_FORMAT_GRAY16, 640, 480, 30) is None


def test_open_device_gives_a_frame_source():
    from drivers.sources import open_device

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        with open_device("Dummy") as device:
            assert isinstance(device, OpenNI2Device) and isinstance(device, FrameSource)
            frame = next(iter(device))
    assert frame.index == 0 and frame.rgb.shape == (device.height, device.width, 3)
