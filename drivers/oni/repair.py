"""Make OpenNI2-Recorder files play back in OpenNI2's own player.

OpenNI2's player drops every frame of a stream whose recording has no
``xnCropping`` property (its per-frame callback asks for the cropping and
gives up when it is unknown). The Recorder writes that property only when the
device answers the cropping query, which the ``Dummy`` device (and some
others) does not. :func:`ensure_playable` inserts a disabled cropping record
after each stream's NODE_ADDED record and shifts every file offset stored in
the file (undo positions, seek-table positions, seek-table entries) by the
bytes inserted before it. Every layout is written back in its own form: the
old32 layouts (before 1.0.1.0) get 24-byte record headers and 32-bit
seek-table positions and entries, as OpenNI2's player reads them. The file is
rewritten to a temporary name and renamed over the original, so it is never
left half-written.
"""

from __future__ import annotations

__all__ = ["CROPPING_DISABLED", "ensure_playable", "plan_repairs"]

import os

import numpy as np

from drivers.errors import OniFormatError, RecordingError
from drivers.fileio import atomic_path
from drivers.oni import records as R

CROPPING_DISABLED = R.CROPPING.pack(0, 0, 0, 0, 0)
_COPY_CHUNK = 1 << 22


def plan_repairs(path: str | os.PathLike[str]) -> tuple[R.FileHeader, list[tuple[R.RecordHeader, bytes]], dict[int, list[bytes]], list[str]]:
    """Parse ``path`` and decide what to insert.

    Returns (file header, [(record header, fields)], {offset: [record bytes to insert before it]},
    [what OpenNI2's player lacks, one sentence each]).
    """
    p = str(path)
    size = os.path.getsize(p)
    with open(p, "rb") as f:
        header = R.read_file_header(f, p)
        recs = list(R.iter_records(f, size, header.record_header_size, path=p))
    nodes: dict[int, tuple[R.RecordHeader, R.NodeAdded]] = {}
    has_cropping: set[int] = set()
    for rh, fields in recs:
        if rh.type in R.NODE_ADDED_TYPES:
            nodes[rh.node_id] = (rh, R.decode_fields(rh, fields, p))
        elif rh.type == R.RecordType.GENERAL_PROPERTY:
            prop = R.decode_fields(rh, fields, p)
            if prop.name == "xnCropping":
                has_cropping.add(rh.node_id)
    inserts: dict[int, list[bytes]] = {}
    messages: list[str] = []
    for node_id, (rh, node) in nodes.items():
        if node.node_type in R.GENERATOR_TYPES and node_id not in has_cropping:
            fields = R.general_property_fields("xnCropping", CROPPING_DISABLED)
            rec = R.pack_record_header(R.RecordType.GENERAL_PROPERTY, node_id, len(fields), 0, 0,
                                       header.old32) + fields
            inserts.setdefault(rh.end, []).append(rec)
            messages.append(f"stream '{node.name}' (node {node_id}) has no cropping property")
    return header, recs, inserts, messages


def ensure_playable(path: str | os.PathLike[str]) -> list[str]:
    """Add what OpenNI2's player needs to play every frame of ``path``.

    Returns the repairs made (``[]`` when the file already plays back).
    Raises :class:`OniFormatError` when the file is not a complete ``.oni``
    recording (it is then left untouched) and :class:`RecordingError` when it
    cannot be rewritten.
    """
    p = str(path)
    if not os.path.isfile(p):
        raise RecordingError(f"{p}: no such recording")
    header, recs, inserts, problems = plan_repairs(p)
    if not inserts:
        return []
    messages = [m.replace(" has no cropping property", ": added the missing cropping property (disabled)")
                for m in problems]
    points = np.array(sorted(inserts), dtype=np.int64)
    added = np.cumsum([sum(len(b) for b in inserts[int(pt)]) for pt in points])

    def moved(offsets: np.ndarray | int) -> np.ndarray:
        """New offset of an original record offset (0 means 'none' and stays 0)."""
        o = np.asarray(offsets, dtype=np.int64)
        k = np.searchsorted(points, o, side="right")
        shift = np.where(k > 0, added[np.maximum(k - 1, 0)], 0)
        return np.where(o == 0, 0, o + shift)

    try:
        # keep the recording's own permissions
        with atomic_path(p, prefix=".repair-", suffix=".oni.tmp", mode=os.stat(p).st_mode & 0o7777) as tmp:
            with open(tmp, "wb") as out, open(p, "rb") as src:
                out.write(header.pack())
                for rh, fields in recs:
                    for rec in inserts.get(rh.offset, []):
                        out.write(rec)
                    out.write(_rewrite(rh, fields, moved, header, p))
                    if rh.type == R.RecordType.SEEK_TABLE:
                        table = R.read_seek_table(src, rh, header.old32, p).copy()
                        table["pos"] = moved(table["pos"].astype(np.int64)).astype(np.uint64)
                        out.write(table.tobytes() if not header.old32 else
                                  table.astype(R.SEEK_ENTRY_OLD32).tobytes())
                    elif rh.payload_size:
                        src.seek(rh.payload_offset)
                        left = rh.payload_size
                        while left:
                            chunk = src.read(min(left, _COPY_CHUNK))
                            if not chunk:
                                raise OniFormatError("file ends inside a payload", path=p, offset=rh.offset,
                                                     record=rh.describe())
                            out.write(chunk)
                            left -= len(chunk)
                out.flush()
                os.fsync(out.fileno())
    except OSError as exc:
        raise RecordingError(f"{p}: cannot rewrite the recording: {exc.strerror or exc}") from exc
    return messages


def _rewrite(rh: R.RecordHeader, fields: bytes, moved, header: R.FileHeader, path: str) -> bytes:
    """The record's header and fields with every stored offset moved."""
    undo = int(moved(rh.undo_pos))
    if header.old32:
        head = R.RECORD_HEADER_OLD32.pack(R.RECORD_MAGIC, rh.type, rh.node_id, rh.fields_size,
                                          rh.payload_size, undo)
    else:
        head = R.RECORD_HEADER.pack(R.RECORD_MAGIC, rh.type, rh.node_id, rh.fields_size, rh.payload_size, undo)
    if rh.type == R.RecordType.NODE_ADDED:   # the seek-table position: u32 in the old32 layouts
        node = R.decode_fields(rh, fields, path)
        at = 4 + int.from_bytes(fields[:4], "little") + 28  # name, type, codec, frames, min/max ts
        width = 4 if header.old32 else 8
        seek = int(moved(node.seek_table_pos or 0))
        if seek >= 1 << (8 * width):
            raise OniFormatError(f"after the repair the seek table would start at byte {seek}, past what "
                                 f"the older .oni layout {R.version_text(header.version)} can store",
                                 path=path, offset=rh.offset, record=rh.describe())
        fields = fields[:at] + seek.to_bytes(width, "little") + fields[at + width:]
    return head + fields
