"""Payload codecs of ``.oni`` recordings, vectorised with numpy.

16z (``16zP``) codes a row-major uint16 image as a difference stream. The
first value is a little-endian u16; each next value ``v`` with ``d = prev - v``:

* ``|d| <= 6``: a nibble ``d + 6``; two nibbles make a byte (high first).
  A byte ``0x66`` (two zero differences) is run-length coded: ``0xE0 + k``
  stands for ``k`` such bytes (``k <= 15``).
* otherwise an escape: low nibble ``0xF`` of a half-filled byte, or a whole
  ``0xFF`` byte, then ``d + 192`` (one byte with the top bit set) when
  ``|d| <= 63``, else the value itself as big-endian u16 (top bit clear).
* a half-filled last byte gets the low nibble ``0xD`` (nothing).

16z with embedded tables (``16zT``, what OpenNI2's Recorder writes for depth):
u16 ``N``, ``N`` u16 distinct values in increasing order, then the 16z stream
of the indices into that table. JPEG colour is a baseline JFIF image (OpenCV).

Decoders raise :class:`CodecError` for anything that is not a well-formed
stream of exactly the expected number of values; they never loop per pixel.
"""

from __future__ import annotations

import cv2
import numpy as np

from drivers.oni import records as R


class CodecError(ValueError):
    """A payload does not decode to a frame of the expected size."""


# --------------------------------------------------------------------------- 16z


def encode_16z(values: np.ndarray) -> bytes:
    """16z stream of a 1-D array of uint16 values (each < 32768)."""
    v = np.ascontiguousarray(values, dtype=np.uint16).ravel().astype(np.int32)
    if v.size == 0:
        return b""
    if int(v.max()) >= 0x8000:
        raise CodecError(f"16z stores values below 32768 only (got {int(v.max())})")
    head = int(v[0]).to_bytes(2, "little")
    d = v[:-1] - v[1:]                                  # prev - curr, per element 1..n-1
    m = d.size
    if m == 0:
        return head
    small = np.abs(d) <= 6
    esc = ~small
    large = np.abs(d) > 63
    idx = np.arange(m)
    last_esc = np.maximum.accumulate(np.where(esc, idx, -1))
    prev_esc = np.concatenate(([-1], last_esc[:-1]))
    even = ((idx - prev_esc - 1) & 1) == 0              # position parity within the nibble run
    nbytes = np.where(small, even, even.astype(np.int64) + 1 + large)
    start = 2 + np.concatenate(([0], np.cumsum(nbytes)[:-1]))
    raw = np.zeros(2 + int(nbytes.sum()), dtype=np.uint8)
    raw[:2] = np.frombuffer(head, np.uint8)
    hi = small & even
    raw[start[hi]] = ((d[hi] + 6) << 4).astype(np.uint8)
    low = ~even                                         # fills the low nibble of element i-1's byte
    low_small = low & small
    raw[start[low_small] - 1] |= (d[low_small] + 6).astype(np.uint8)
    low_esc = low & esc
    raw[start[low_esc] - 1] |= np.uint8(0x0F)
    if hi[-1]:
        raw[start[-1]] |= np.uint8(0x0D)
    full_esc = esc & even
    raw[start[full_esc]] = 0xFF
    pay = np.where(even, start + 1, start)              # first payload byte of an escape
    med = esc & ~large
    raw[pay[med]] = (d[med] + 192).astype(np.uint8)
    cur = v[1:]
    raw[pay[large]] = (cur[large] >> 8).astype(np.uint8)
    raw[pay[large] + 1] = (cur[large] & 0xFF).astype(np.uint8)
    # run-length code the complete 0x66 bytes (pairs of zero differences)
    pair = np.zeros(m, dtype=bool)
    pair[:-1] = hi[:-1] & low_small[1:] & (d[:-1] == 0) & (d[1:] == 0)
    zpos = start[pair]
    if zpos.size == 0:
        return raw.tobytes()
    t = np.arange(zpos.size)
    new_run = np.concatenate(([True], zpos[1:] != zpos[:-1] + 1))
    run_first = np.maximum.accumulate(np.where(new_run, t, 0))
    run_id = np.cumsum(new_run) - 1
    run_len = np.bincount(run_id)[run_id]
    j = t - run_first
    full, rest = run_len // 15, run_len % 15
    keep_z = (j < full) | ((j == full) & (rest > 0))
    raw[zpos] = np.where(j < full, 0xEF, 0xE0 + rest).astype(np.uint8)
    keep = np.ones(raw.size, dtype=bool)
    keep[zpos[~keep_z]] = False
    return raw[keep].tobytes()


def decode_16z(data: bytes | memoryview, n_values: int) -> np.ndarray:
    """Exactly ``n_values`` uint16 values from a 16z stream, or :class:`CodecError`."""
    buf = np.frombuffer(data, dtype=np.uint8)
    if buf.size < 2:
        raise CodecError(f"16z stream of {buf.size} bytes is too short")
    first = int(buf[0]) | (int(buf[1]) << 8)
    b = buf[2:]
    n = b.size
    if n == 0:
        if n_values != 1:
            raise CodecError(f"16z stream holds 1 value, expected {n_values}")
        return np.array([first], dtype=np.uint16)
    padded = np.concatenate((b, np.zeros(2, np.uint8)))
    lo = b & 0x0F
    marker = ((b < 0xE0) & (lo == 0x0F)) | (b == 0xFF)
    length = np.where(marker, np.where(padded[1:n + 1] & 0x80, 2, 3), 1)
    nxt = np.arange(n) + length
    # positions that cannot be inside an escape are certain token starts
    certain = np.ones(n, dtype=bool)
    certain[1:] &= ~marker[:-1]
    certain[2:] &= ~(marker[:-2] & (b[1:-1] < 0x80))
    certain[0] = True
    # follow the token chain from each certain start until it meets the next certain start
    starts = certain.copy()
    inside = nxt < n
    heads = nxt[certain & inside & ~certain[np.where(inside, nxt, 0)]]
    while heads.size:
        starts[heads] = True
        heads = nxt[heads]
        heads = heads[heads < n]
        heads = heads[~starts[heads]]
    s = np.flatnonzero(starts)
    if not (np.array_equal(nxt[s[:-1]], s[1:]) and nxt[s[-1]] == n):
        raise CodecError("16z stream is not a valid token sequence (corrupt or truncated)")
    c = b[s].astype(np.int32)
    lo_s, hi_s = c & 0x0F, c >> 4
    nib = c < 0xE0
    ff = c == 0xFF
    count = np.where(nib, np.where(lo_s == 0x0D, 1, 2), np.where(ff, 1, 2 * (c - 0xE0)))
    total = 1 + int(count.sum())
    if total != n_values:
        raise CodecError(f"16z stream holds {total} values, expected {n_values}")
    off = 1 + np.concatenate(([0], np.cumsum(count)[:-1]))
    delta = np.zeros(total, dtype=np.int32)
    delta[off[nib]] = 6 - hi_s[nib]
    two = nib & (lo_s != 0x0F) & (lo_s != 0x0D)
    delta[off[two] + 1] = 6 - lo_s[two]
    is_esc = (nib & (lo_s == 0x0F)) | ff
    ep = np.where(nib, off + 1, off)[is_esc]
    b1 = padded[s[is_esc] + 1].astype(np.int32)
    b2 = padded[s[is_esc] + 2].astype(np.int32)
    med = (b1 & 0x80) != 0
    delta[ep[med]] = 192 - b1[med]
    is_abs = np.zeros(total, dtype=bool)
    absval = np.zeros(total, dtype=np.int32)
    is_abs[0], absval[0] = True, first
    is_abs[ep[~med]] = True
    absval[ep[~med]] = (b1[~med] << 8) | b2[~med]
    cum = np.cumsum(delta, dtype=np.int32)                 # |sum| <= 192 * 1600 * 1200 < 2**31
    anchor = np.maximum.accumulate(np.where(is_abs, np.arange(total, dtype=np.int32), 0))
    return ((absval[anchor] + cum - cum[anchor]) & 0xFFFF).astype(np.uint16)


def encode_16zt(values: np.ndarray, max_value: int) -> bytes:
    """16z with an embedded table of the distinct values (each <= ``max_value``)."""
    v = np.ascontiguousarray(values, dtype=np.uint16).ravel()
    if v.size and int(v.max()) > max_value:
        raise CodecError(f"16zT stores values below the stream's max depth {max_value} only "
                         f"(got {int(v.max())})")
    present = np.bincount(v, minlength=1) > 0            # distinct values, increasing
    table = np.flatnonzero(present)
    rank = (np.cumsum(present) - 1).astype(np.uint16)
    head = np.array([table.size], dtype="<u2").tobytes() + table.astype("<u2").tobytes()
    return head + encode_16z(rank[v])


def decode_16zt(data: bytes | memoryview, n_values: int) -> np.ndarray:
    buf = np.frombuffer(data, dtype=np.uint8)
    if buf.size < 2:
        raise CodecError(f"16zT stream of {buf.size} bytes is too short")
    n_table = int(buf[0]) | (int(buf[1]) << 8)
    end = 2 + 2 * n_table
    if buf.size < end + 2:
        raise CodecError(f"16zT stream of {buf.size} bytes is shorter than its {n_table}-entry table")
    table = buf[2:end].view("<u2")
    index = decode_16z(buf[end:], n_values)
    if n_values and int(index.max()) >= n_table:
        raise CodecError(f"16zT index {int(index.max())} outside its {n_table}-entry table")
    return table[index].astype(np.uint16)


# --------------------------------------------------------------------------- JPEG


def encode_jpeg(rgb: np.ndarray, quality: int = 90) -> bytes:
    ok, out = cv2.imencode(".jpg", np.ascontiguousarray(rgb[..., ::-1]),
                           [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:
        raise CodecError("JPEG encoding failed")
    return out.tobytes()


def decode_jpeg(data: bytes | memoryview, width: int, height: int) -> np.ndarray:
    buf = np.frombuffer(data, dtype=np.uint8)
    if buf.size < 4 or buf[0] != 0xFF or buf[1] != 0xD8:
        raise CodecError("JPEG payload does not start with a JPEG marker")
    if buf[-2] != 0xFF or buf[-1] != 0xD9:
        raise CodecError("JPEG payload does not end with an end-of-image marker (cut short)")
    bgr = cv2.imdecode(buf, cv2.IMREAD_COLOR)
    if bgr is None:
        raise CodecError("JPEG payload does not decode")
    if bgr.shape != (height, width, 3):
        raise CodecError(f"JPEG image is {bgr.shape[1]}x{bgr.shape[0]}, expected {width}x{height}")
    return np.ascontiguousarray(bgr[..., ::-1])


# --------------------------------------------------------------------------- dispatch

DEPTH_CODECS = ("none", "16z", "16zT")
COLOR_CODECS = ("none", "jpeg")


def encode_depth(depth: np.ndarray, codec: str, max_value: int = 10000) -> bytes:
    if codec == "none":
        return np.ascontiguousarray(depth, dtype="<u2").tobytes()
    if codec == "16z":
        return encode_16z(depth)
    if codec == "16zT":
        return encode_16zt(depth, max_value)
    raise ValueError(f"unknown depth codec {codec!r}; choose one of {', '.join(DEPTH_CODECS)}")


def encode_color(rgb: np.ndarray, codec: str, quality: int = 90) -> bytes:
    if codec == "none":
        return np.ascontiguousarray(rgb, dtype=np.uint8).tobytes()
    if codec == "jpeg":
        return encode_jpeg(rgb, quality)
    raise ValueError(f"unknown colour codec {codec!r}; choose one of {', '.join(COLOR_CODECS)}")


def decode_payload(data: bytes | memoryview, codec_id: int, width: int, height: int,
                   channels: int) -> np.ndarray:
    """Decode a frame payload to (H, W, 3) uint8 (``channels == 3``) or (H, W) uint16."""
    n = width * height
    if codec_id == R.CODEC_JPEG:
        if channels != 3:
            raise CodecError("JPEG is supported for RGB888 colour streams only")
        return decode_jpeg(data, width, height)
    if channels == 3:
        if codec_id not in (R.CODEC_NONE, R.CODEC_NULL):
            raise CodecError(f"colour codec {R.codec_name(codec_id)} is not supported")
        if len(data) != 3 * n:
            raise CodecError(f"uncompressed colour frame has {len(data)} bytes, expected {3 * n}")
        return np.frombuffer(data, dtype=np.uint8).reshape(height, width, 3).copy()
    if codec_id in (R.CODEC_NONE, R.CODEC_NULL):
        if len(data) != 2 * n:
            raise CodecError(f"uncompressed depth frame has {len(data)} bytes, expected {2 * n}")
        return np.frombuffer(data, dtype="<u2").reshape(height, width).astype(np.uint16)
    if codec_id == R.CODEC_16Z:
        return decode_16z(data, n).reshape(height, width)
    if codec_id == R.CODEC_16ZT:
        return decode_16zt(data, n).reshape(height, width)
    raise CodecError(f"depth codec {R.codec_name(codec_id)} is not supported")
