"""The .oni payload codecs: exact byte layouts, round trips, and damage that must not decode.

The vectorised 16z codec is cross-checked against a straightforward sequential
reference (one value / one byte at a time, as OpenNI2's XnStreamCompression
does it), written from the format description in docs/oni-format.md.
"""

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


# --------------------------------------------------------------------------- sequential reference


def reference_encode_16z(values) -> bytes:
    """16z, one value at a time (OpenNI2's algorithm; a pending zero run is written before
    a final half byte, so that the stream decodes to the input)."""
    vals = [int(x) for x in values]
    if not vals:
        return b""
    out = bytearray(vals[0].to_bytes(2, "little"))
    half = None                                          # pending high nibble
    zeros = 0                                            # pending 0x66 bytes

    def flush_zeros():
        nonlocal zeros
        if zeros:
            out.append(0xE0 + zeros)
            zeros = 0

    for prev, cur in zip(vals, vals[1:]):
        d = prev - cur
        if abs(d) <= 6:
            if half is None:
                half = d + 6
                continue
            byte = (half << 4) | (d + 6)
            half = None
            if byte == 0x66:
                zeros += 1
                if zeros == 15:
                    out.append(0xEF)
                    zeros = 0
            else:
                flush_zeros()
                out.append(byte)
            continue
        flush_zeros()
        out.append(0xFF if half is None else (half << 4) | 0x0F)
        half = None
        if abs(d) <= 63:
            out.append(d + 192)
        else:
            out += cur.to_bytes(2, "big")
    flush_zeros()
    if half is not None:
        out.append((half << 4) | 0x0D)
    return bytes(out)


def reference_decode_16z(data: bytes, n_values: int | None = None) -> np.ndarray:
    """16z, one byte at a time, as the player; CodecError where the player would run off the end
    or the count is not ``n_values`` (any count when None)."""
    if len(data) < 2:
        raise CodecError("short")
    last = data[0] | (data[1] << 8)
    out = [last]
    i = 2
    while i < len(data):
        c = data[i]
        i += 1
        if c < 0xE0:
            last = (last - ((c >> 4) - 6)) & 0xFFFF
            out.append(last)
            lo = c & 0x0F
            if lo == 0x0D:
                continue
            if lo != 0x0F:
                last = (last - (lo - 6)) & 0xFFFF
                out.append(last)
                continue
        elif c != 0xFF:
            out += [last] * (2 * (c - 0xE0))
            continue
        if i >= len(data):                                # escape payload
            raise CodecError("cut escape")
        p = data[i]
        if p & 0x80:
            last = (last - (p - 192)) & 0xFFFF
            i += 1
        else:
            if i + 1 >= len(data):
                raise CodecError("cut escape")
            last = (p << 8) | data[i + 1]
            i += 2
        out.append(last)
    if n_values is not None and len(out) != n_values:
        raise CodecError("count")
    return np.array(out, dtype=np.uint16)


def realistic_depth(rng: np.random.Generator, h: int, w: int, noise_mm: float = 2.5) -> np.ndarray:
    """A tilted wall, a nearer blob with a sharp edge, Gaussian sensor noise, shadow and dropout holes."""
    y, x = np.mgrid[0:h, 0:w]
    depth = 1300 + 0.6 * x - 0.2 * y
    blob = (x - w / 2) ** 2 + (y - h / 2) ** 2 < (min(h, w) / 3) ** 2
    depth = np.where(blob, 650 + 0.01 * ((x - w / 2) ** 2 + (y - h / 2) ** 2), depth)
    depth = np.round(depth + rng.normal(0, noise_mm, depth.shape))
    depth[np.roll(blob, 5, axis=1) & ~blob] = 0
    depth[rng.random(depth.shape) < 0.02] = 0
    return np.clip(depth, 0, 10000).astype(np.uint16)


depth_like = st.one_of(
    arrays(np.uint16, st.integers(1, 400), elements=st.integers(0, 10000)),
    arrays(np.uint16, st.integers(1, 400), elements=st.sampled_from([0, 0, 0, 500, 501, 502, 2000])),
    st.builds(lambda start, steps: np.clip(start + np.cumsum(steps), 0, 10000).astype(np.uint16),
              st.integers(0, 10000), arrays(np.int64, st.integers(1, 400), elements=st.integers(-70, 70))),
)


# escape-marker-heavy slopes (differences 15, 31, 63, -17, -33, -49 code as 0x?F payloads),
# long zero runs, alternating large jumps, holes in noisy surfaces
edge_cases = st.one_of(
    st.builds(lambda start, step, n: np.clip(start - step * np.arange(n), 0, 32767).astype(np.uint16),
              st.integers(5000, 32767), st.sampled_from([15, 31, 63, -17, -33, -49, 7, -7, 64, -64]),
              st.integers(1, 400)),
    st.builds(lambda v, n, tail: np.concatenate([np.full(n, v), tail]).astype(np.uint16),
              st.integers(0, 32767), st.integers(1, 700),
              arrays(np.uint16, st.integers(0, 5), elements=st.integers(0, 32767))),
    st.builds(lambda a, b, n: np.resize(np.array([a, b], np.uint16), n),
              st.integers(0, 32767), st.integers(0, 32767), st.integers(1, 300)),
    st.builds(lambda seed, h, w: realistic_depth(np.random.default_rng(seed), h, w).ravel(),
              st.integers(0, 2 ** 32 - 1), st.integers(1, 24), st.integers(1, 24)),
    arrays(np.uint16, st.integers(1, 300), elements=st.sampled_from([0, 32767, 32766, 1, 63, 64, 70])),
)


@settings(max_examples=150, deadline=None)
@given(depth_like)
def test_16z_and_16zt_round_trip(values):
    np.testing.assert_array_equal(decode_16z(encode_16z(values), values.size), values)
    np.testing.assert_array_equal(decode_16zt(encode_16zt(values, 10000), values.size), values)


@settings(max_examples=300, deadline=None)
@given(st.one_of(depth_like, edge_cases))
def test_16z_matches_the_sequential_reference(values):
    stream = encode_16z(values)
    assert stream == reference_encode_16z(values)
    np.testing.assert_array_equal(decode_16z(stream, values.size), reference_decode_16z(stream, values.size))
    np.testing.assert_array_equal(decode_16z(stream, values.size), values)
    table_stream = encode_16zt(values, 32767)
    np.testing.assert_array_equal(decode_16zt(table_stream, values.size), values)


@pytest.mark.parametrize("values", [
    np.zeros(1, np.uint16), np.full(1, 32767, np.uint16), np.zeros(640 * 480, np.uint16),
    np.full(640 * 480, 10000, np.uint16), np.resize(np.array([0, 10000], np.uint16), 640 * 480),
    (30000 - 63 * np.arange(470)).astype(np.uint16),      # 0xFF 0xFF 0xFF ...: every byte a marker
    (17 * np.arange(640 * 480) % 32000).astype(np.uint16),  # 0xFF 0xAF ...: a frame of markers
])
def test_16z_edge_case_frames(values):
    for codec, enc in ((R.CODEC_16Z, encode_16z), (R.CODEC_16ZT, lambda d: encode_16zt(d, 32767))):
        np.testing.assert_array_equal(decode_payload(enc(values), codec, values.size, 1, 1).ravel(), values)


def test_16z_realistic_frame_matches_the_sequential_reference():
    depth = realistic_depth(np.random.default_rng(7), 120, 160).ravel()
    stream = encode_16z(depth)
    assert stream == reference_encode_16z(depth)
    np.testing.assert_array_equal(decode_16z(stream, depth.size), reference_decode_16z(stream, depth.size))


def _decoded_or_error(decode, data, n):
    try:
        return decode(data, n)
    except CodecError:
        return None


@settings(max_examples=300, deadline=None)
@given(st.one_of(st.binary(min_size=0, max_size=120),
                 st.builds(lambda v, flips: bytes(b ^ flips[i % len(flips)] if i % 7 == 3 else b
                                                  for i, b in enumerate(encode_16z(v))),
                           edge_cases, st.lists(st.integers(0, 255), min_size=1, max_size=4))))
def test_16z_decodes_any_byte_stream_like_the_sequential_reference(data):
    counts = {1, 2, 3, len(data), 2 * len(data)}
    try:
        counts.add(len(reference_decode_16z(data)))     # the count of a stream that parses
    except CodecError:
        pass
    for n in counts:
        ours = _decoded_or_error(decode_16z, data, n)
        ref = _decoded_or_error(reference_decode_16z, data, n)
        assert (ours is None) == (ref is None), (data, n)
        if ref is not None:
            np.testing.assert_array_equal(ours, ref)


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
