"""Record-level layout of ``.oni`` files: parse and build headers and fields.

Layout (all little-endian, packed)::

    file header  (24 B)  "NI10", version u8 major, u8 minor, u16 maintenance, u32 build,
                         u64 max timestamp, u32 max node id
    record*              header (28 B; 24 B with a u32 undo position before 1.0.1.0, the "old32" layouts):
                           u32 magic "NIR\\0", u32 type, u32 node id,
                           u32 fields size (INCLUDING this header), u32 payload size,
                           u64 undo position (file offset of the record this one supersedes)
                         fields (fields size - header size bytes), then the payload

Strings inside fields are ``u32 size`` (strlen + 1) followed by the bytes and a NUL.
The old32 layouts (1.0.0.4 to 1.0.0.6) also store 32-bit file positions inside
NODE_ADDED (the seek-table position) and in the seek-table entries.
Every ``OniFormatError`` raised here names the byte offset and the record.
"""

from __future__ import annotations

__all__ = ["CODEC_16Z", "CODEC_16ZT", "CODEC_8Z", "CODEC_IDS", "CODEC_JPEG", "CODEC_NAMES", "CODEC_NONE",
           "CODEC_NULL", "CROPPING", "DataBegin", "FIELD_OF_VIEW", "FILE_HEADER", "FILE_MAGIC", "FILE_VERSION",
           "FieldReader", "FileHeader", "GENERATOR_TYPES", "MAP_OUTPUT_MODE", "MAX_FIELDS_SIZE", "MAX_NAME_LENGTH",
           "MAX_RECORD_SIZE", "NEW_DATA_FIELDS_MAX", "NODE_ADDED_TYPES", "NewData", "NodeAdded", "NodeType",
           "OLDEST_VERSION", "ONI_PIXEL_FORMAT_DEPTH_100_UM", "ONI_PIXEL_FORMAT_DEPTH_1_MM",
           "ONI_PIXEL_FORMAT_GRAY16", "ONI_PIXEL_FORMAT_GRAY8", "ONI_PIXEL_FORMAT_RGB888",
           "ONI_PIXEL_FORMAT_YUV422", "PROPERTY_TYPES", "Property", "RECORD_HEADER", "RECORD_HEADER_OLD32",
           "RECORD_MAGIC", "RecordHeader", "RecordType", "SEEK_ENTRY", "SEEK_ENTRY_OLD32", "UINT32_MAX",
           "UINT64_MAX", "XN_PIXEL_FORMAT_GRAYSCALE_16_BIT", "XN_PIXEL_FORMAT_RGB24", "codec_name",
           "data_begin_fields", "decode_fields", "fourcc", "general_property_fields", "int_property_fields",
           "is_finite_fov", "iter_records", "new_data_fields", "node_added_fields", "pack_record_header",
           "pack_string", "read_file_header", "read_record", "read_seek_table", "real_property_fields",
           "seek_table_payload"]

import math
import struct
from dataclasses import dataclass
from enum import IntEnum
from typing import BinaryIO, Iterator

import numpy as np

from drivers.errors import OniFormatError

FILE_MAGIC = b"NI10"
FILE_VERSION = (1, 0, 1, 0)
OLDEST_VERSION = (1, 0, 0, 4)
# Layouts the writer can produce: 1.0.0.5 (NODE_ADDED_1_0_0_5, no seek tables),
# 1.0.0.6 (NODE_ADDED with a u32 seek-table position, 16-byte seek entries), 1.0.1.0.
WRITABLE_VERSIONS = ((1, 0, 0, 5), (1, 0, 0, 6), FILE_VERSION)
FILE_HEADER = struct.Struct("<4sBBHIQI")
RECORD_MAGIC = 0x0052494E  # "NIR\0"
RECORD_HEADER = struct.Struct("<IIIIIQ")
RECORD_HEADER_OLD32 = struct.Struct("<IIIIII")
UINT32_MAX = 0xFFFFFFFF
UINT64_MAX = 0xFFFFFFFFFFFFFFFF

# The player's per-record buffer: a new-data header plus a 1600x1200x3 frame.
MAX_NAME_LENGTH = 80
NEW_DATA_FIELDS_MAX = RECORD_HEADER.size + MAX_NAME_LENGTH + 1 + 8 + 4
MAX_RECORD_SIZE = NEW_DATA_FIELDS_MAX + 1600 * 1200 * 3
MAX_FIELDS_SIZE = 1 << 20

SEEK_ENTRY = np.dtype({"names": ["timestamp", "config_id", "pos"],
                       "formats": ["<u8", "<u4", "<u8"], "offsets": [0, 8, 12], "itemsize": 20})
SEEK_ENTRY_OLD32 = np.dtype({"names": ["timestamp", "config_id", "pos"],
                             "formats": ["<u8", "<u4", "<u4"], "offsets": [0, 8, 12], "itemsize": 16})


class RecordType(IntEnum):
    NODE_ADDED_1_0_0_4 = 0x02
    INT_PROPERTY = 0x03
    REAL_PROPERTY = 0x04
    STRING_PROPERTY = 0x05
    GENERAL_PROPERTY = 0x06
    NODE_REMOVED = 0x07
    NODE_DATA_BEGIN = 0x08
    NODE_STATE_READY = 0x09
    NEW_DATA = 0x0A
    END = 0x0B
    NODE_ADDED_1_0_0_5 = 0x0C
    NODE_ADDED = 0x0D
    SEEK_TABLE = 0x0E


NODE_ADDED_TYPES = (RecordType.NODE_ADDED, RecordType.NODE_ADDED_1_0_0_5, RecordType.NODE_ADDED_1_0_0_4)
PROPERTY_TYPES = (RecordType.INT_PROPERTY, RecordType.REAL_PROPERTY,
                  RecordType.STRING_PROPERTY, RecordType.GENERAL_PROPERTY)


class NodeType(IntEnum):
    DEVICE = 1
    DEPTH = 2
    IMAGE = 3
    IR = 5


GENERATOR_TYPES = (NodeType.DEPTH, NodeType.IMAGE, NodeType.IR)


def fourcc(text: str) -> int:
    """Codec id as OpenNI packs it: first character in the lowest byte."""
    raw = text.encode("ascii")
    return raw[0] | (raw[1] << 8) | (raw[2] << 16) | (raw[3] << 24)


CODEC_NULL = 0
CODEC_NONE = fourcc("NONE")
CODEC_16Z = fourcc("16zP")
CODEC_16ZT = fourcc("16zT")
CODEC_JPEG = fourcc("JPEG")
CODEC_8Z = fourcc("Im8z")
CODEC_NAMES = {CODEC_NULL: "null", CODEC_NONE: "none", CODEC_16Z: "16z", CODEC_16ZT: "16zT",
               CODEC_JPEG: "jpeg", CODEC_8Z: "8z"}
CODEC_IDS = {name: cid for cid, name in CODEC_NAMES.items()}


def codec_name(codec_id: int) -> str:
    """Short name of a codec id (``"16zT"``), or the raw four characters when unknown."""
    if codec_id in CODEC_NAMES:
        return CODEC_NAMES[codec_id]
    raw = codec_id.to_bytes(4, "little")
    return "unknown:" + raw.decode("latin-1").encode("unicode_escape").decode("ascii")


# OpenNI pixel formats (OniCEnums.h) and the 1.x pixel formats (XnPixelFormat).
ONI_PIXEL_FORMAT_DEPTH_1_MM = 100
ONI_PIXEL_FORMAT_DEPTH_100_UM = 101
ONI_PIXEL_FORMAT_RGB888 = 200
ONI_PIXEL_FORMAT_YUV422 = 201
ONI_PIXEL_FORMAT_GRAY8 = 202
ONI_PIXEL_FORMAT_GRAY16 = 203
ONI_PIXEL_FORMAT_JPEG = 204
ONI_PIXEL_FORMAT_YUYV = 205
XN_PIXEL_FORMAT_RGB24 = 1
XN_PIXEL_FORMAT_YUV422 = 2
XN_PIXEL_FORMAT_GRAYSCALE_8_BIT = 3
XN_PIXEL_FORMAT_GRAYSCALE_16_BIT = 4
XN_PIXEL_FORMAT_MJPEG = 5
# The OpenNI 2 format an OpenNI 1.x ``xnPixelFormat`` stands for (what OpenNI2's player maps it to).
XN_TO_ONI_PIXEL_FORMAT = {XN_PIXEL_FORMAT_RGB24: ONI_PIXEL_FORMAT_RGB888,
                          XN_PIXEL_FORMAT_YUV422: ONI_PIXEL_FORMAT_YUV422,
                          XN_PIXEL_FORMAT_GRAYSCALE_8_BIT: ONI_PIXEL_FORMAT_GRAY8,
                          XN_PIXEL_FORMAT_GRAYSCALE_16_BIT: ONI_PIXEL_FORMAT_GRAY16,
                          XN_PIXEL_FORMAT_MJPEG: ONI_PIXEL_FORMAT_JPEG}
PIXEL_FORMAT_NAMES = {ONI_PIXEL_FORMAT_DEPTH_1_MM: "DEPTH_1_MM", ONI_PIXEL_FORMAT_DEPTH_100_UM: "DEPTH_100_UM",
                      ONI_PIXEL_FORMAT_RGB888: "RGB888", ONI_PIXEL_FORMAT_YUV422: "YUV422",
                      ONI_PIXEL_FORMAT_GRAY8: "GRAY8", ONI_PIXEL_FORMAT_GRAY16: "GRAY16",
                      ONI_PIXEL_FORMAT_JPEG: "JPEG", ONI_PIXEL_FORMAT_YUYV: "YUYV"}


def version_text(version: tuple[int, int, int, int]) -> str:
    return ".".join(map(str, version))


@dataclass(frozen=True)
class FileHeader:
    version: tuple[int, int, int, int]
    max_timestamp: int
    max_node_id: int

    @property
    def old32(self) -> bool:
        """Files before 1.0.1.0 use 32-bit undo positions and seek entries."""
        return self.version < FILE_VERSION

    @property
    def record_header_size(self) -> int:
        return RECORD_HEADER_OLD32.size if self.old32 else RECORD_HEADER.size

    def pack(self) -> bytes:
        major, minor, maintenance, build = self.version
        return FILE_HEADER.pack(FILE_MAGIC, major, minor, maintenance, build,
                                self.max_timestamp, self.max_node_id)

    @classmethod
    def unpack(cls, data: bytes, path: str | None = None) -> "FileHeader":
        if len(data) < FILE_HEADER.size:
            raise OniFormatError(f"not an .oni recording: file has {len(data)} bytes, "
                                 f"shorter than the {FILE_HEADER.size}-byte file header",
                                 path=path, offset=0, record="file header")
        magic, major, minor, maintenance, build, max_ts, max_node = FILE_HEADER.unpack_from(data)
        if magic != FILE_MAGIC:
            raise OniFormatError(f"not an .oni recording (file starts with {magic!r}, expected {FILE_MAGIC!r})",
                                 path=path, offset=0, record="file header")
        version = (major, minor, maintenance, build)
        if version < OLDEST_VERSION:
            raise OniFormatError(f"unsupported .oni format version {version_text(version)}: an older .oni layout "
                                 f"(before 1.0.0.4) that neither this reader nor OpenNI2's player reads",
                                 path=path, offset=4, record="file header")
        if version > FILE_VERSION:
            raise OniFormatError(f"unsupported .oni format version {version_text(version)} (newer than "
                                 f"{version_text(FILE_VERSION)})", path=path, offset=4, record="file header")
        return cls(version=version, max_timestamp=max_ts, max_node_id=max_node)


@dataclass(frozen=True)
class RecordHeader:
    offset: int
    type: int
    node_id: int
    fields_size: int
    payload_size: int
    undo_pos: int
    header_size: int = RECORD_HEADER.size

    @property
    def old32(self) -> bool:
        """The record belongs to an old32 layout (24-byte header, 32-bit positions in fields)."""
        return self.header_size == RECORD_HEADER_OLD32.size

    @property
    def payload_offset(self) -> int:
        return self.offset + self.fields_size

    @property
    def end(self) -> int:
        return self.offset + self.fields_size + self.payload_size

    def describe(self) -> str:
        try:
            name = RecordType(self.type).name
        except ValueError:
            name = f"type {self.type:#x}"
        return f"{name} of node {self.node_id}"

    @classmethod
    def unpack(cls, data: bytes, offset: int, header_size: int, path: str | None = None) -> "RecordHeader":
        layout = RECORD_HEADER if header_size == RECORD_HEADER.size else RECORD_HEADER_OLD32
        if len(data) < layout.size:
            raise OniFormatError(f"file ends inside a record header ({len(data)} of {layout.size} bytes)",
                                 path=path, offset=offset, record="record header")
        magic, rtype, node_id, fields, payload, undo = layout.unpack_from(data)
        header = cls(offset, rtype, node_id, fields, payload, undo, layout.size)
        if magic != RECORD_MAGIC:
            raise OniFormatError(f"bad record magic {magic:#010x}", path=path, offset=offset,
                                 record="record header")
        if fields < layout.size or fields > MAX_FIELDS_SIZE:
            raise OniFormatError(f"impossible fields size {fields}", path=path, offset=offset,
                                 record=header.describe())
        return header


def pack_record_header(rtype: int, node_id: int, fields_len: int, payload_size: int, undo_pos: int,
                       old32: bool = False) -> bytes:
    """Record header (28 bytes; 24 with ``old32``); ``fields_len`` excludes the header itself."""
    layout = RECORD_HEADER_OLD32 if old32 else RECORD_HEADER
    return layout.pack(RECORD_MAGIC, int(rtype), node_id, layout.size + fields_len, payload_size, undo_pos)


# --------------------------------------------------------------------------- fields


class FieldReader:
    """Bounded reader over a record's fields; overruns raise ``OniFormatError``."""

    def __init__(self, data: bytes, header: RecordHeader, path: str | None = None) -> None:
        self.data, self.header, self.path, self.pos = data, header, path, 0

    def _take(self, n: int) -> bytes:
        if n < 0 or self.pos + n > len(self.data):
            raise OniFormatError(f"fields end early (need {n} bytes at field offset {self.pos}, "
                                 f"have {len(self.data) - self.pos})", path=self.path,
                                 offset=self.header.offset, record=self.header.describe())
        out = self.data[self.pos:self.pos + n]
        self.pos += n
        return out

    def u32(self) -> int:
        return int.from_bytes(self._take(4), "little")

    def u64(self) -> int:
        return int.from_bytes(self._take(8), "little")

    def f64(self) -> float:
        return struct.unpack("<d", self._take(8))[0]

    def string(self) -> str:
        size = self.u32()
        raw = self._take(size)
        return raw.split(b"\0", 1)[0].decode("latin-1")

    def rest(self, n: int) -> bytes:
        return self._take(n)


def pack_string(text: str) -> bytes:
    raw = text.encode("latin-1") + b"\0"
    return struct.pack("<I", len(raw)) + raw


@dataclass(frozen=True)
class NodeAdded:
    name: str
    node_type: int
    codec_id: int
    n_frames: int | None = None
    min_timestamp: int | None = None
    max_timestamp: int | None = None
    seek_table_pos: int | None = None


@dataclass(frozen=True)
class Property:
    name: str
    kind: str  # "int", "real", "string", "general"
    value: int | float | str | bytes


@dataclass(frozen=True)
class NewData:
    timestamp: int
    frame_number: int


@dataclass(frozen=True)
class DataBegin:
    n_frames: int
    max_timestamp: int


def decode_fields(header: RecordHeader, fields: bytes, path: str | None = None):
    """Typed content of a record's fields (``None`` for records without fields)."""
    r = FieldReader(fields, header, path)
    t = header.type
    if t in NODE_ADDED_TYPES:
        name, node_type, codec = r.string(), r.u32(), r.u32()
        if t == RecordType.NODE_ADDED_1_0_0_4:
            return NodeAdded(name, node_type, codec)
        n_frames, min_ts, max_ts = r.u32(), r.u64(), r.u64()
        seek = None
        if t == RecordType.NODE_ADDED:
            seek = r.u32() if header.old32 else r.u64()
        return NodeAdded(name, node_type, codec, n_frames, min_ts, max_ts, seek)
    if t in PROPERTY_TYPES:
        name = r.string()
        if t == RecordType.STRING_PROPERTY:
            return Property(name, "string", r.string())
        size = r.u32()
        data = r.rest(size)
        if t == RecordType.INT_PROPERTY:
            if size != 8:
                raise OniFormatError(f"integer property {name!r} has {size} bytes, expected 8", path=path,
                                     offset=header.offset, record=header.describe())
            return Property(name, "int", int.from_bytes(data, "little"))
        if t == RecordType.REAL_PROPERTY:
            if size != 8:
                raise OniFormatError(f"real property {name!r} has {size} bytes, expected 8", path=path,
                                     offset=header.offset, record=header.describe())
            return Property(name, "real", struct.unpack("<d", data)[0])
        return Property(name, "general", bytes(data))
    if t == RecordType.NEW_DATA:
        return NewData(r.u64(), r.u32())
    if t == RecordType.NODE_DATA_BEGIN:
        return DataBegin(r.u32(), r.u64())
    return None


def node_added_fields(name: str, node_type: int, codec_id: int, n_frames: int,
                      min_ts: int, max_ts: int, seek_table_pos: int | None, old32: bool = False) -> bytes:
    """NODE_ADDED fields; ``seek_table_pos=None`` gives the 1.0.0.5 record (no position)."""
    head = pack_string(name) + struct.pack("<IIIQQ", node_type, codec_id, n_frames, min_ts, max_ts)
    if seek_table_pos is None:
        return head
    return head + struct.pack("<I" if old32 else "<Q", seek_table_pos)


def node_added_1_0_0_4_fields(name: str, node_type: int, codec_id: int) -> bytes:
    return pack_string(name) + struct.pack("<II", node_type, codec_id)


def int_property_fields(name: str, value: int) -> bytes:
    return pack_string(name) + struct.pack("<IQ", 8, value & UINT64_MAX)


def real_property_fields(name: str, value: float) -> bytes:
    return pack_string(name) + struct.pack("<Id", 8, value)


def general_property_fields(name: str, data: bytes) -> bytes:
    return pack_string(name) + struct.pack("<I", len(data)) + data


def new_data_fields(timestamp: int, frame_number: int) -> bytes:
    return struct.pack("<QI", timestamp, frame_number)


def data_begin_fields(n_frames: int, max_timestamp: int) -> bytes:
    return struct.pack("<IQ", n_frames, max_timestamp)


# Payload structures of well-known general properties.
MAP_OUTPUT_MODE = struct.Struct("<III")      # xnMapOutputMode: width, height, fps
CROPPING = struct.Struct("<iHHHH")           # xnCropping: enabled, x, y, width, height
FIELD_OF_VIEW = struct.Struct("<dd")         # xnFOV: horizontal, vertical (radians)
# Older recordings: zero-plane distance, pixel size at the zero plane, source-to-depth pixel ratio.
REAL_WORLD_TRANSLATION = struct.Struct("<ddd")  # xnRealWorldTranslationData


def is_finite_fov(hfov: float, vfov: float) -> bool:
    return all(math.isfinite(v) and 0.0 < v < math.pi for v in (hfov, vfov))


# --------------------------------------------------------------------------- scanning


def read_file_header(f: BinaryIO, path: str | None = None) -> FileHeader:
    f.seek(0)
    return FileHeader.unpack(f.read(FILE_HEADER.size), path)


def read_record(f: BinaryIO, offset: int, file_size: int, header_size: int,
                path: str | None = None) -> tuple[RecordHeader, bytes]:
    """Header and fields of the record at ``offset``; checks the record fits in the file."""
    if not 0 <= offset <= file_size - header_size:
        raise OniFormatError(f"record offset {offset} is outside the file ({file_size} bytes)",
                             path=path, offset=offset, record="record header")
    f.seek(offset)
    header = RecordHeader.unpack(f.read(header_size), offset, header_size, path)
    if header.end > file_size:
        raise OniFormatError(f"record runs past the end of the file ({header.end} > {file_size} bytes): "
                             f"the file is truncated", path=path, offset=offset, record=header.describe())
    fields = f.read(header.fields_size - header_size)
    return header, fields


def iter_records(f: BinaryIO, file_size: int, header_size: int, start: int = FILE_HEADER.size,
                 path: str | None = None) -> Iterator[tuple[RecordHeader, bytes]]:
    """Every record from ``start`` up to and including END; payloads are skipped.

    Raises ``OniFormatError`` at the first damaged or truncated record, and when
    the file ends without an END record. Always terminates: offsets strictly grow.
    """
    offset = start
    while True:
        if offset + header_size > file_size:
            raise OniFormatError("file ends without an END record (truncated recording)",
                                 path=path, offset=offset, record="record header")
        header, fields = read_record(f, offset, file_size, header_size, path)
        yield header, fields
        if header.type == RecordType.END:
            return
        offset = header.end


def read_seek_table(f: BinaryIO, header: RecordHeader, old32: bool, path: str | None = None) -> np.ndarray:
    """Seek-table entries (structured ``SEEK_ENTRY`` array, entry 0 is the empty frame 0)."""
    dtype = SEEK_ENTRY_OLD32 if old32 else SEEK_ENTRY
    if header.payload_size % dtype.itemsize:
        raise OniFormatError(f"seek table size {header.payload_size} is not a multiple of {dtype.itemsize}",
                             path=path, offset=header.offset, record=header.describe())
    f.seek(header.payload_offset)
    raw = f.read(header.payload_size)
    if len(raw) != header.payload_size:
        raise OniFormatError("file ends inside the seek table", path=path, offset=header.offset,
                             record=header.describe())
    table = np.frombuffer(raw, dtype=dtype)
    return table.astype(SEEK_ENTRY) if old32 else table


def seek_table_payload(timestamps: np.ndarray, positions: np.ndarray, config_ids: np.ndarray | None = None,
                       old32: bool = False) -> bytes:
    """Seek table with the leading empty entry for frame 0, then one entry per frame."""
    n = len(timestamps)
    table = np.zeros(n + 1, dtype=SEEK_ENTRY_OLD32 if old32 else SEEK_ENTRY)
    table["timestamp"][1:] = timestamps
    table["pos"][1:] = positions
    if config_ids is not None:
        table["config_id"][1:] = config_ids
    return table.tobytes()
