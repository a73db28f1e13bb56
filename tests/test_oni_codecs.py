"""The .oni payload codecs: exact byte layouts, round trips, and damage that must not decode."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st
from hypothesis.extra.numpy import arrays

from drivers.oni import records as R
from drivers.oni.codecs import (CodecError, decode_16z, decode_16zt, decode_jpeg, decode_payload,
                                encode_16z, encode_16zt, encode_jpeg)


@pytest.mark.parametrize("values, stream", [
    ([7], b"\x07\x00"),
    ([5, 5, 5], b"\x05\x00\xe1"),                       # one pair of zero differences -> run of 1
    ([10, 9], b"\x0a\x00\x7d"),                          # d = prev - cur = 1 -> nibble 7, padded with D
    ([100, 50], b"\x64\x00\xff\xf2"),                    # |d| = 50 -> escape, d + 192
    ([100, 5000], b"\x64\x00\xff\x13\x88"),              # |d| > 63 -> escape, big-endian value
    ([10, 9, 50], b"\x0a\x00\x7f\x97"),                  # escape in the low nibble, d = -41 -> 151
    ([3] * 33, b"\x03\x00\xef\xe1"),                     # 16 zero pairs -> 0xEF (15) + 0xE1 (1)
])
def test_16z_byte_layout(values, stream):
    v = np.array(values, dtype=np.uint16)
    assert encode_16z(v) == stream
    np.testing.assert_array_equal(decode_16z(stream, v.size), v)


def test_16z_decodes_like_the_player_when_a_zero_run_follows_the_last_nibble():
    # OpenNI2's encoder writes a pending half byte before the zero run that preceded
    # it; the player's decoder takes the bytes in file order and so do we.
    np.testing.assert_array_equal(decode_16z(b"\x01\x00\x5d\xe1", 4), [1, 2, 2, 2])


def test_16zt_layout_holds_the_sorted_table_then_indices():
    v = np.array([900, 900, 30, 900], dtype=np.uint16)
    out = encode_16zt(v, max_value=10000)
    assert out[:6] == b"\x02\x00\x1e\x00\x84\x03"       # 2 entries: 30, 900
    np.testing.assert_array_equal(decode_16zt(out, 4), v)


depth_like = st.one_of(
    arrays(np.uint16, st.integers(1, 400), elements=st.integers(0, 10000)),
    arrays(np.uint16, st.integers(1, 400), elements=st.sampled_from([0, 0, 0, 500, 501, 502, 2000])),
    st.builds(lambda start, steps: np.clip(start + np.cumsum(steps), 0, 10000).astype(np.uint16),
              st.integers(0, 10000), arrays(np.int64, st.integers(1, 400), elements=st.integers(-70, 70))),
)


@settings(max_examples=150, deadline=None)
@given(depth_like)
def test_16z_and_16zt_round_trip(values):
    np.testing.assert_array_equal(decode_16z(encode_16z(values), values.size), values)
    np.testing.assert_array_equal(decode_16zt(encode_16zt(values, 10000), values.size), values)


def test_round_trip_of_full_frames():
    rng = np.random.default_rng(3)
    y, x = np.mgrid[0:480, 0:640]
    smooth = (900 + 300 * np.sin(x / 50) + 200 * np.cos(y / 35)).astype(np.uint16)
    smooth[200:260, 300:380] = 0
    noisy = rng.integers(0, 10001, (480, 640)).astype(np.uint16)
    for depth in (smooth, noisy, np.zeros((480, 640), np.uint16)):
        for codec, enc in ((R.CODEC_16Z, encode_16z), (R.CODEC_16ZT, lambda d: encode_16zt(d, 10000))):
            np.testing.assert_array_equal(decode_payload(enc(depth), codec, 640, 480, 1), depth)
    assert len(encode_16z(smooth)) < smooth.nbytes // 2


@settings(max_examples=200, deadline=None)
@given(st.binary(min_size=0, max_size=300), st.integers(1, 200))
def test_16z_garbage_gives_codec_error_or_exactly_n_values(data, n):
    for decode in (decode_16z, decode_16zt):
        try:
            out = decode(data, n)
        except CodecError:
            continue
        assert out.shape == (n,) and out.dtype == np.uint16


def test_16z_rejects_wrong_counts_and_cut_streams():
    stream = encode_16z(np.array([100, 5000, 5001, 5001, 5001], dtype=np.uint16))
    with pytest.raises(CodecError, match="expected 6"):
        decode_16z(stream, 6)
    with pytest.raises(CodecError):
        decode_16z(stream[:3], 5)          # cut inside the escape
    with pytest.raises(CodecError):
        decode_16z(b"\x01", 1)


def test_16zt_rejects_indices_outside_its_table():
    bad = b"\x01\x00\x05\x00" + b"\x02\x00"   # one-entry table, first index 2
    with pytest.raises(CodecError, match="outside"):
        decode_16zt(bad, 1)


def test_encoders_refuse_values_they_cannot_store():
    with pytest.raises(CodecError):
        encode_16z(np.array([0, 40000], dtype=np.uint16))
    with pytest.raises(CodecError):
        encode_16zt(np.array([10001], dtype=np.uint16), 10000)


def test_jpeg_round_trip_within_tolerance_and_errors():
    y, x = np.mgrid[0:240, 0:320]
    rgb = np.stack([x * 255 // 319, y * 255 // 239, (x + y) % 256 // 2], axis=-1).astype(np.uint8)
    out = decode_jpeg(encode_jpeg(rgb, 90), 320, 240)
    assert out.shape == rgb.shape and out.dtype == np.uint8
    assert np.abs(out.astype(int) - rgb).mean() < 2.0
    with pytest.raises(CodecError):
        decode_jpeg(b"not a jpeg", 320, 240)
    with pytest.raises(CodecError, match="expected 640x480"):
        decode_jpeg(encode_jpeg(rgb), 640, 480)


def test_uncompressed_payload_size_is_checked():
    with pytest.raises(CodecError, match="expected 230400"):
        decode_payload(b"\0" * 100, R.CODEC_NONE, 320, 240, 3)
    with pytest.raises(CodecError, match="not supported"):
        decode_payload(b"\0" * 100, R.CODEC_8Z, 10, 10, 1)
