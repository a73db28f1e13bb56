"""OniWriter files played back by OpenNI2's own player (and by our reader): frame for frame."""

from __future__ import annotations

import math
import os

import numpy as np
import pytest

from drivers.oni.player_dump import player_frames
from drivers.oni.reader import OniFileReader
from drivers.oni.writer import OniWriter

from fixtures.oni_files import HFOV, VFOV, synthetic_frames, write_file


CODECS = [("16zT", "jpeg"), ("16z", "none"), ("none", "none"), ("16zT", "none")]


def _check_against_player(tmp_path, width, height, depth_codec, color_codec):
    frames = synthetic_frames(width, height, 4, seed=width)
    path = tmp_path / f"w_{depth_codec}_{color_codec}.oni"
    write_file(path, frames, depth_codec=depth_codec, color_codec=color_codec)
    played = player_frames(path, timeout=120)
    n = len(frames)
    assert int(played["color_count"]) == n and int(played["depth_count"]) == n
    assert played["color"].shape == (n, height, width, 3) and played["depth"].shape == (n, height, width)
    ts = [t for _, _, t in frames]
    np.testing.assert_array_equal(played["color_ts"], ts)
    np.testing.assert_array_equal(played["depth_ts"], ts)
    np.testing.assert_array_equal(played["color_frame"], np.arange(1, n + 1))
    np.testing.assert_array_equal(played["depth_frame"], np.arange(1, n + 1))
    assert math.isclose(float(played["color_hfov"]), HFOV, rel_tol=1e-6)
    assert math.isclose(float(played["color_vfov"]), VFOV, rel_tol=1e-6)
    with OniFileReader(path) as reader:
        assert len(reader) == n and reader.codecs == {"color": color_codec, "depth": depth_codec}
        for k, (rgb, depth, t) in enumerate(frames):
            np.testing.assert_array_equal(played["depth"][k], depth)           # lossless depth
            frame = reader.read(k)
            np.testing.assert_array_equal(frame.depth, depth)
            assert frame.timestamp_us == t == frame.depth_timestamp_us
            if color_codec == "none":
                np.testing.assert_array_equal(played["color"][k], rgb)
                np.testing.assert_array_equal(frame.rgb, rgb)
            else:
                # both decoders agree; JPEG itself is close on smooth images
                assert np.abs(frame.rgb.astype(int) - played["color"][k]).max() <= 1
                if k % 2 == 0:
                    assert np.abs(played["color"][k].astype(int) - rgb).mean() < 2.5


@pytest.mark.parametrize("depth_codec, color_codec", CODECS)
def test_openni2_player_plays_every_frame_320x240(tmp_path, depth_codec, color_codec):
    _check_against_player(tmp_path, 320, 240, depth_codec, color_codec)


@pytest.mark.slow
@pytest.mark.parametrize("depth_codec, color_codec", CODECS)
def test_openni2_player_plays_every_frame_640x480(tmp_path, depth_codec, color_codec):
    _check_against_player(tmp_path, 640, 480, depth_codec, color_codec)


def test_writer_records_properties_the_reader_exposes(tmp_path):
    frames = synthetic_frames(64, 48, 3)
    path = tmp_path / "p.oni"
    write_file(path, frames, max_depth_mm=10000, zpd_mm=120, zpps_mm=0.1042)
    with OniFileReader(path) as r:
        assert (r.width, r.height, r.fps, r.frame_count) == (64, 48, 30.0, 3)
        assert r.intrinsics.source == "recording"
        assert math.isclose(r.intrinsics.hfov_rad, HFOV) and math.isclose(r.intrinsics.vfov_rad, VFOV)
        assert math.isclose(r.intrinsics.fx, 64 / (2 * math.tan(HFOV / 2)))
        assert (r.max_depth_mm, r.zpd_mm, r.zpps_mm) == (10000, 120.0, 0.1042)
        assert r.properties["Depth"]["xnCropping"]["enabled"] is False
        assert r.complete and r.warnings == []
        np.testing.assert_array_equal(r.timestamps_us(), [t for _, _, t in frames])


def test_an_exception_inside_the_writer_leaves_no_file(tmp_path):
    path = tmp_path / "crash.oni"
    frames = synthetic_frames(32, 24, 2)
    with pytest.raises(RuntimeError):
        with OniWriter(path, width=32, height=24, hfov_rad=HFOV, vfov_rad=VFOV) as wr:
            wr.write(*frames[0])
            raise RuntimeError("simulated crash")
    assert os.listdir(tmp_path) == []


def test_writer_rejects_bad_input_and_leaves_no_file(tmp_path):
    path = tmp_path / "bad.oni"
    with pytest.raises(ValueError, match="depth_codec"):
        OniWriter(path, width=32, height=24, hfov_rad=HFOV, vfov_rad=VFOV, depth_codec="png")
    with pytest.raises(ValueError, match="field of view"):
        OniWriter(path, width=32, height=24, hfov_rad=0.0, vfov_rad=VFOV)
    wr = OniWriter(path, width=32, height=24, hfov_rad=HFOV, vfov_rad=VFOV)
    rgb, depth, ts = synthetic_frames(32, 24, 1)[0]
    with pytest.raises(ValueError, match="uint16"):
        wr.write(rgb, depth.astype(np.int32), ts)
    with pytest.raises(ValueError, match="max_depth_mm"):
        wr.write(rgb, np.full((24, 32), 20000, np.uint16), ts)
    wr.write(rgb, depth, ts)
    with pytest.raises(ValueError, match="earlier"):
        wr.write(rgb, depth, ts - 1)
    wr.abort()
    assert os.listdir(tmp_path) == []


def test_unwritable_folder_is_a_recording_error(tmp_path):
    from drivers.errors import RecordingError
    with pytest.raises(RecordingError, match="cannot write"):
        OniWriter(tmp_path / "absent" / "x.oni", width=32, height=24, hfov_rad=HFOV, vfov_rad=VFOV)


def test_file_size_grows_with_content_and_codec(tmp_path):
    smooth = synthetic_frames(160, 120, 1)[0]
    frames = [smooth, (smooth[0], smooth[1], smooth[2] + 33333)]
    sizes = {}
    for dc, cc in CODECS:
        write_file(tmp_path / f"{dc}{cc}.oni", frames, depth_codec=dc, color_codec=cc)
        sizes[dc, cc] = (tmp_path / f"{dc}{cc}.oni").stat().st_size
    raw = 2 * 160 * 120 * 5
    assert sizes["none", "none"] > raw
    assert sizes["16zT", "jpeg"] < sizes["16zT", "none"] < sizes["none", "none"]
