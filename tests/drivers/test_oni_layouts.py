"""Older .oni layouts, mirroring, pixel formats and stream sizes: writer-made files read by
our reader and by OpenNI2's own player (the player is the reference, never our reader)."""

from __future__ import annotations

import struct
import warnings

import numpy as np
import pytest

from drivers.errors import OniFormatError
from drivers.oni import records as R
from drivers.oni.codecs import decode_jpeg, decode_yuv422, encode_yuv422
from drivers.oni.player_dump import player_frames
from drivers.oni.grid import depth_step, resample_depth
from drivers.oni.reader import OniFileReader, OniWarning
from fixtures.oni_files import HFOV, oni_records, synthetic_frames, two_size_file, write_file

LAYOUTS = ["1.0.0.5", "1.0.0.6", "1.0.1.0"]


@pytest.fixture(scope="module")
def frames():
    return synthetic_frames(64, 48, 4, seed=3)


@pytest.mark.parametrize("layout", LAYOUTS)
@pytest.mark.parametrize("mirror", [False, True])
def test_every_layout_reads_the_same_frames_through_openni2_and_our_reader(tmp_path, frames, layout, mirror):
    path = tmp_path / f"l{layout}_{mirror}.oni"
    write_file(path, frames, layout=layout, mirror=mirror, depth_codec="16zT", color_codec="none")
    played = player_frames(path, timeout=120)
    n = len(frames)
    assert int(played["color_count"]) == n and int(played["depth_count"]) == n
    want_rgb = np.stack([f[0] for f in frames])
    want_depth = np.stack([f[1] for f in frames])
    stored = (slice(None), slice(None), slice(None, None, -1) if mirror else slice(None))
    # the player gives the frames as stored (mirrored when xnMirror = 1) ...
    np.testing.assert_array_equal(played["color"], want_rgb[stored])
    np.testing.assert_array_equal(played["depth"], want_depth[stored])
    np.testing.assert_array_equal(played["depth_ts"], [t for _, _, t in frames])
    # ... and our reader un-mirrors them, so the hand's side stays true
    with OniFileReader(path) as reader:
        assert reader.version == layout and len(reader) == n
        assert all(s.mirrored == mirror for s in reader.streams.values())
        for k, (rgb, depth, ts) in enumerate(frames):
            fr = reader.read(k)
            np.testing.assert_array_equal(fr.rgb, rgb)
            np.testing.assert_array_equal(fr.depth, depth)
            assert fr.timestamp_us == ts


@pytest.mark.parametrize("layout, header_size, node_added, seek_bytes, entry_size", [
    ("1.0.0.5", 24, R.RecordType.NODE_ADDED_1_0_0_5, 0, None),
    ("1.0.0.6", 24, R.RecordType.NODE_ADDED, 4, 16),
    ("1.0.1.0", 28, R.RecordType.NODE_ADDED, 8, 20),
])
def test_writer_layouts_have_the_documentedoni_records(tmp_path, frames, layout, header_size, node_added,
                                                    seek_bytes, entry_size):
    path = tmp_path / "l.oni"
    write_file(path, frames[:2], layout=layout)
    header, recs = oni_records(path)
    assert header.version == tuple(map(int, layout.split("."))) and header.record_header_size == header_size
    added = [(rh, f) for rh, f in recs if rh.type in R.NODE_ADDED_TYPES]
    assert {rh.type for rh, _ in added} == {node_added}
    for rh, fields in added:
        name_len = struct.unpack_from("<I", fields)[0]
        assert len(fields) == 4 + name_len + 28 + seek_bytes
    tables = [rh for rh, _ in recs if rh.type == R.RecordType.SEEK_TABLE]
    if entry_size is None:
        assert tables == []
    else:
        assert tables and all(rh.payload_size == 3 * entry_size for rh in tables)  # empty entry + 2 frames
    props = {R.decode_fields(rh, f).name for rh, f in recs if rh.type in R.PROPERTY_TYPES}
    assert ("oniPixelFormat" in props) == (layout == "1.0.1.0") and "xnPixelFormat" in props


def test_old_layout_damage_is_named_an_older_layout_not_plain_damage(tmp_path, frames):
    path = tmp_path / "old.oni"
    write_file(path, frames[:2], layout="1.0.0.6")
    data = bytearray(path.read_bytes())
    # a NODE_ADDED that ends early (the 32-bit seek field cut off): structure, not frames, is wrong
    _, recs = oni_records(path)
    rh = next(rh for rh, _ in recs if rh.type == R.RecordType.NODE_ADDED and rh.node_id == 2)
    struct.pack_into("<I", data, rh.offset + 12, rh.fields_size - 4)
    struct.pack_into("<I", data, rh.offset + 16, rh.payload_size + 4)
    path.write_bytes(bytes(data))
    with pytest.raises(OniFormatError, match="older .oni layout 1.0.0.6"):
        OniFileReader(path)


def test_a_layout_before_1_0_0_4_is_refused_as_older(tmp_path):
    path = tmp_path / "ancient.oni"
    path.write_bytes(R.FileHeader((1, 0, 0, 3), 0, 1).pack())
    with pytest.raises(OniFormatError, match="older .oni layout"):
        OniFileReader(path)


def test_yuv422_and_mjpeg_colour_decode_and_the_player_gives_the_same_bytes(tmp_path, frames):
    rgb = frames[0][0]
    path = tmp_path / "yuv.oni"
    write_file(path, frames, layout="1.0.0.6", color_format="yuv422", color_codec="none")
    with OniFileReader(path) as reader:
        assert reader.streams["color"].pixel_format == R.ONI_PIXEL_FORMAT_YUV422
        got = [reader.read(k).rgb for k in range(len(frames))]
    # smooth frames (even k) survive the 4:2:2 chroma subsampling closely
    assert np.abs(got[0].astype(int) - rgb).mean() < 6
    played = player_frames(path, timeout=120, streams=("color",))
    assert int(played["color_format"]) == R.ONI_PIXEL_FORMAT_YUV422
    for k in range(len(frames)):
        raw = played["color_raw"][k, : played["color_raw_size"][k]].tobytes()
        np.testing.assert_array_equal(decode_yuv422(raw, 64, 48), got[k])
    path = tmp_path / "mjpeg.oni"
    write_file(path, frames, layout="1.0.0.6", color_format="mjpeg", color_codec="none", jpeg_quality=95)
    with OniFileReader(path) as reader:
        assert reader.streams["color"].pixel_format == R.ONI_PIXEL_FORMAT_JPEG
        got = [reader.read(k).rgb for k in range(len(frames))]
    assert np.abs(got[0].astype(int) - rgb).mean() < 4
    played = player_frames(path, timeout=120, streams=("color",))
    assert int(played["color_format"]) == R.ONI_PIXEL_FORMAT_JPEG
    for k in range(len(frames)):
        raw = played["color_raw"][k, : played["color_raw_size"][k]].tobytes()
        np.testing.assert_array_equal(decode_jpeg(raw, 64, 48), got[k])


def test_yuv422_codec_round_trip_is_close_and_needs_an_even_width():
    y, x = np.mgrid[0:8, 0:16]
    rgb = np.stack([x // 2 * 32, y * 30, 255 - x // 2 * 32], axis=-1).astype(np.uint8)  # pairs alike
    back = decode_yuv422(encode_yuv422(rgb), 16, 8)
    assert np.abs(back.astype(int) - rgb).max() <= 2
    grey = np.full((2, 4, 3), 128, np.uint8)
    np.testing.assert_allclose(decode_yuv422(encode_yuv422(grey), 4, 2), grey, atol=1)
    with pytest.raises(ValueError):
        encode_yuv422(np.zeros((2, 3, 3), np.uint8))


def _patch_int_property(path, node_id, name, value):
    """Rewrite an 8-byte integer property in place."""
    data = bytearray(path.read_bytes())
    _, recs = oni_records(path)
    for rh, fields in recs:
        if rh.type == R.RecordType.INT_PROPERTY and rh.node_id == node_id and R.decode_fields(rh, fields).name == name:
            struct.pack_into("<Q", data, rh.offset + rh.header_size + len(fields) - 8, value)
    path.write_bytes(bytes(data))


def test_grey_colour_is_reported_not_tracked(tmp_path, frames):
    path = tmp_path / "grey.oni"
    write_file(path, frames[:2], layout="1.0.0.6", color_codec="none")
    _patch_int_property(path, 2, "xnPixelFormat", R.XN_PIXEL_FORMAT_GRAYSCALE_8_BIT)
    with pytest.raises(OniFormatError, match="GRAY8"):
        OniFileReader(path)
    with OniFileReader(path, describe_only=True) as reader:
        assert reader.streams["color"].pixel_format_name == "GRAY8"
        assert "tracking needs colour" in reader.problem
        with pytest.raises(OniFormatError, match="GRAY8"):
            reader.read(0)


def test_registration_comes_from_alternative_viewpoint_not_registration_type(tmp_path, frames):
    path = tmp_path / "reg.oni"
    write_file(path, frames[:2], layout="1.0.0.6")
    with OniFileReader(path) as reader:
        assert reader.registration.registered is None
    # an OpenNI 1.x file says it on the depth node: add AlternativeViewPoint = 0 and RegistrationType = 2
    for value, expected in ((0, False), (1, True)):
        patched = tmp_path / f"reg{value}.oni"
        _append_depth_properties(path, patched, {"AlternativeViewPoint": value, "RegistrationType": 2})
        with warnings.catch_warnings(record=True):
            warnings.simplefilter("always")
            reader = OniFileReader(patched)
        with reader:
            assert reader.registration.registered is expected
            assert reader.registration.registration_type == 2
            assert any("not registered" in w for w in reader.warnings) == (not expected)


def _append_depth_properties(src, dst, values: dict[str, int | bytes]) -> None:
    """Copy ``src`` with integer properties added right after the depth NODE_ADDED; the
    seek-table positions (stale once shifted) are zeroed, so the reader indexes by scanning."""
    header, recs = oni_records(src)
    data = src.read_bytes()
    seek_bytes = 4 if header.old32 else 8
    out = bytearray(data[:R.FILE_HEADER.size])
    for rh, _ in recs:
        body = bytearray(data[rh.offset:rh.end])
        if rh.type == R.RecordType.NODE_ADDED:
            body[rh.fields_size - seek_bytes:rh.fields_size] = bytes(seek_bytes)
        out += body
        if rh.type in R.NODE_ADDED_TYPES and rh.node_id == 3:
            for name, value in values.items():
                general = isinstance(value, bytes)
                f = R.general_property_fields(name, value) if general else R.int_property_fields(name, value)
                rtype = R.RecordType.GENERAL_PROPERTY if general else R.RecordType.INT_PROPERTY
                out += R.pack_record_header(rtype, 3, len(f), 0, 0, header.old32) + f
    dst.write_bytes(bytes(out))


def test_fov_is_taken_from_the_depth_stream_when_colour_has_none(tmp_path, frames):
    path = tmp_path / "fov.oni"
    write_file(path, frames[:2])
    data = bytearray(path.read_bytes())
    _, recs = oni_records(path)
    for rh, fields in recs:   # rename the colour stream's xnFOV so only depth has one
        if rh.type == R.RecordType.GENERAL_PROPERTY and rh.node_id == 2 and b"xnFOV\0" in fields:
            at = rh.offset + rh.header_size + fields.index(b"xnFOV\0")
            data[at:at + 5] = b"xnFoX"
    path.write_bytes(bytes(data))
    with OniFileReader(path) as reader:
        assert "xnFOV" not in reader.streams["color"].properties
        assert reader.intrinsics.source == "recording"
        assert abs(reader.intrinsics.hfov_rad - HFOV) < 1e-9
        assert not any("field of view" in w for w in reader.warnings)


def test_resample_depth_is_nearest_and_invents_no_value():
    depth = np.arange(16, dtype=np.uint16).reshape(4, 4)
    down = resample_depth(depth, "down", 2)
    np.testing.assert_array_equal(down, [[0, 2], [8, 10]])
    up = resample_depth(down, "up", 2)
    assert up.shape == (4, 4) and set(np.unique(up)) <= set(np.unique(depth))
    np.testing.assert_array_equal(up[:2, :2], 0)
    assert depth_step((320, 240), (640, 480)) == ("down", 2)
    assert depth_step((640, 480), (320, 240)) == ("up", 2)
    assert depth_step((640, 480), (640, 480)) is None and depth_step((400, 300), (640, 480)) is None


def test_depth_twice_the_colour_size_is_resampled_onto_the_colour_grid(tmp_path):
    path = tmp_path / "sizes.oni"
    rgb, depth = two_size_file(path, (32, 24), (64, 48))
    with pytest.warns(OniWarning, match="resampled onto the colour grid"):
        reader = OniFileReader(path)
    with reader:
        assert (reader.width, reader.height) == (32, 24)
        assert reader.depth_resampled and "resampled onto the colour grid" in reader.depth_resampled
        fr = reader.read(1)
        np.testing.assert_array_equal(fr.rgb, rgb)
        np.testing.assert_array_equal(fr.depth, depth[::2, ::2])


def test_sizes_not_an_integer_factor_apart_are_refused_but_described(tmp_path):
    path = tmp_path / "odd.oni"
    two_size_file(path, (40, 30), (64, 48))
    with pytest.raises(OniFormatError, match="not an integer factor"):
        OniFileReader(path)
    with OniFileReader(path, describe_only=True) as reader:
        assert reader.streams["color"].width == 40 and reader.streams["depth"].width == 64


@pytest.mark.parametrize("layout", LAYOUTS)
def test_repair_writes_each_layout_in_its_own_form_and_the_player_reads_it(tmp_path, frames, layout):
    from drivers.oni.repair import ensure_playable, plan_repairs

    path = tmp_path / f"crop{layout}.oni"
    write_file(path, frames, layout=layout, color_codec="none")
    data = path.read_bytes()
    path.write_bytes(data.replace(b"xnCropping\0", b"xnCroppinX\0"))  # same size: no offset moves
    assert len(plan_repairs(path)[2]) == 2
    assert len(ensure_playable(path)) == 2
    assert ensure_playable(path) == []
    header, recs = oni_records(path)
    assert R.version_text(header.version) == layout
    assert {rh.header_size for rh, _ in recs} == {header.record_header_size}
    played = player_frames(path, timeout=120)
    np.testing.assert_array_equal(played["color"], np.stack([f[0] for f in frames]))
    np.testing.assert_array_equal(played["depth"], np.stack([f[1] for f in frames]))
    with OniFileReader(path) as reader:
        assert reader.complete and not reader.warnings
        np.testing.assert_array_equal(reader.read(3).depth, frames[3][1])


def _replay_frames(path):
    from drivers.oni_replay import OniReplay

    with OniReplay(path) as replay:
        return replay, list(replay)


def test_openni2_replay_unmirrors_and_resamples_like_our_reader(tmp_path, frames):
    path = tmp_path / "mirrored.oni"
    write_file(path, frames, layout="1.0.0.6", mirror=True, color_codec="none")
    replay, got = _replay_frames(path)
    assert replay.mirrored == (True, True) and len(got) == len(frames)
    for fr, (rgb, depth, _) in zip(got, frames):
        np.testing.assert_array_equal(fr.rgb, rgb)
        np.testing.assert_array_equal(fr.depth, depth)
    path = tmp_path / "sizes.oni"
    rgb, depth = two_size_file(path, (32, 24), (64, 48))
    with pytest.warns(UserWarning, match="resampled onto the colour grid"):
        replay, got = _replay_frames(path)
    assert (replay.width, replay.height) == (32, 24)
    np.testing.assert_array_equal(got[1].rgb, rgb)
    np.testing.assert_array_equal(got[1].depth, depth[::2, ::2])


def test_fov_from_real_world_translation_data_of_older_recordings(tmp_path, frames):
    path = tmp_path / "rwt.oni"
    write_file(path, frames[:2], layout="1.0.0.6")
    path.write_bytes(path.read_bytes().replace(b"xnFOV\0", b"xnFoX\0"))   # no xnFOV anywhere
    patched = tmp_path / "rwt2.oni"
    _append_depth_properties(path, patched, {"xnRealWorldTranslationData": struct.pack("<ddd", 120.0, 0.1042, 2.0)})
    with OniFileReader(patched) as reader:
        assert reader.intrinsics.source == "recording"
        assert abs(reader.intrinsics.hfov_rad - 2 * np.arctan(0.1042 * 2 * 64 / 2 / 120)) < 1e-12
        assert abs(reader.intrinsics.vfov_rad - 2 * np.arctan(0.1042 * 2 * 48 / 2 / 120)) < 1e-12
