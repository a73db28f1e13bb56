"""The ``.oni`` recording format (OpenNI 1.x/2.x) in pure Python.

``records``  record-level parsing and writing (file header, record header, fields)
``codecs``   the payload codecs (uncompressed, 16z, 16z with embedded tables, JPEG)
``reader``   :class:`~drivers.oni.reader.OniFileReader`, a seekable frame source
``writer``   :class:`~drivers.oni.writer.OniWriter`, files OpenNI2's player plays back
``repair``   :func:`~drivers.oni.repair.ensure_playable` for OpenNI2-Recorder files
``player_dump`` every frame as OpenNI2's player decodes it (cross-checks)

See ``docs/oni-format.md`` for the layout.
"""

__all__: list[str] = []
