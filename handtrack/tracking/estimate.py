"""What the tracker says about one frame: the status codes, the :class:`FrameEstimate` record and the
list of per-frame output fields (:data:`TRACK_FIELDS`, :data:`QUALITY_FIELDS`) that the file writer,
reader, smoothing pass and exports use.

====  ============  ===========================================================
code  name          meaning
====  ============  ===========================================================
0     ok            corrected with enough associated markers
1     predicted     too few associated markers: the estimate is the prediction
2     reacquiring   the track was lost; wide gate, uncertain pose
3     reset         divergence detected at this frame, the filter was reset
4     numerical     the filter failed numerically; last good state restored
====  ============  ===========================================================
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from handtrack.model.conventions import DIP_NAMES, EULER_NAMES, JOINT_NAMES, MARKER_NAMES, N_JOINTS, N_MARKERS

__all__ = ["DERIVED_FIELDS", "FrameEstimate", "OutputField", "QUALITY_EXTRA", "QUALITY_FIELDS", "STATUS_NAMES",
           "STATUS_NUMERICAL", "STATUS_OK", "STATUS_PREDICTED", "STATUS_REACQUIRING", "STATUS_RESET", "TRACK_FIELDS",
           "writer_values"]

STATUS_OK = 0
STATUS_PREDICTED = 1
STATUS_REACQUIRING = 2
STATUS_RESET = 3
STATUS_NUMERICAL = 4
STATUS_NAMES: tuple[str, ...] = ("ok", "predicted", "reacquiring", "reset", "numerical")


@dataclass(frozen=True)
class FrameEstimate:
    """The tracker's answer for one frame (camera-frame outputs per docs/conventions.md#tracking-output).

    ``x`` (26,) and ``P`` (26, 26) the posterior; ``angles_deg``/``angles_std_deg`` (17,);
    ``dip_deg`` (4,); ``wrist_position_mm``/``wrist_velocity_mm_s`` (3,) camera frame;
    ``wrist_euler_deg`` (3,); ``markers_position_mm`` (21, 3) by FK;
    ``markers_observed_px`` (21, 2) associated measurement (NaN where none);
    ``labels`` (M,) association labels of the frame's blobs (0 clutter, j+1 marker j).
    """

    frame_index: int
    timestamp_us: int
    status: int
    x: np.ndarray
    P: np.ndarray
    angles_deg: np.ndarray
    angles_std_deg: np.ndarray
    dip_deg: np.ndarray
    wrist_position_mm: np.ndarray
    wrist_velocity_mm_s: np.ndarray
    wrist_euler_deg: np.ndarray
    markers_position_mm: np.ndarray
    markers_observed_px: np.ndarray
    labels: np.ndarray
    n_associated: int
    n_clutter: int
    n_depth: int
    nis: float
    nis_dof: int


@dataclass(frozen=True)
class OutputField:
    """One per-frame output: the attribute of :class:`FrameEstimate` (and of ``TrackData``, and the
    keyword of ``TrackWriter.append_batch``), its HDF5 dataset, per-frame shape, dtype, units and
    the ``names`` attribute of its last axis (None: no names)."""

    name: str
    path: str
    shape: tuple[int, ...]
    dtype: str
    units: str
    names: tuple[str, ...] | None = None


_XYZ = ("x", "y", "z")

# The per-frame datasets every tracking file holds, in the order they are written at each flush:
# ``time/frame_index`` last, so that its length is the number of complete frames.
TRACK_FIELDS: tuple[OutputField, ...] = (
    OutputField("timestamp_us", "time/timestamp", (), "int64", "us"),
    OutputField("angles_deg", "joints/angles", (N_JOINTS,), "float64", "deg", JOINT_NAMES),
    OutputField("angles_std_deg", "joints/angles_std", (N_JOINTS,), "float64", "deg", JOINT_NAMES),
    OutputField("dip_deg", "joints/dip", (len(DIP_NAMES),), "float64", "deg", DIP_NAMES),
    OutputField("wrist_position_mm", "wrist/position", (3,), "float64", "mm", _XYZ),
    OutputField("wrist_velocity_mm_s", "wrist/velocity", (3,), "float64", "mm/s", _XYZ),
    OutputField("wrist_euler_deg", "wrist/euler", (3,), "float64", "deg", EULER_NAMES),
    OutputField("markers_position_mm", "markers/position", (N_MARKERS, 3), "float64", "mm", MARKER_NAMES),
    OutputField("markers_observed_px", "markers/observed", (N_MARKERS, 2), "float64", "px", MARKER_NAMES),
    OutputField("n_associated", "quality/n_associated", (), "int32", "1"),
    OutputField("n_clutter", "quality/n_clutter", (), "int32", "1"),
    OutputField("frame_index", "time/frame_index", (), "int64", "1"),
)

# Derived by the writer from ``angles_deg`` (``2/3 pip``), so a file's DIP always matches its angles.
DERIVED_FIELDS: frozenset[str] = frozenset({"dip_deg"})

# The tracker's per-frame quality, written before the track fields (``TrackWriter(extra=...)``).
QUALITY_FIELDS: tuple[OutputField, ...] = (
    OutputField("status", "quality/status", (), "int8", "1"),
    OutputField("nis", "quality/nis", (), "float32", "1"),
    OutputField("nis_dof", "quality/nis_dof", (), "int32", "1"),
    OutputField("n_depth", "quality/n_depth", (), "int32", "1"),
)

# The quality fields as ``TrackWriter(extra=...)`` mapping: HDF5 path -> (shape, dtype, units).
QUALITY_EXTRA: dict[str, tuple[tuple[int, ...], str, str]] = {
    f.path: (f.shape, f.dtype, f.units) for f in QUALITY_FIELDS}


def writer_values(est: FrameEstimate) -> dict[str, Any]:
    """Keyword arguments of ``TrackWriter.append_batch`` for one estimate (one frame, no leading axis),
    the quality fields in ``extra_values`` by path."""
    values: dict[str, Any] = {f.name: getattr(est, f.name) for f in TRACK_FIELDS if f.name not in DERIVED_FIELDS}
    values["extra_values"] = {f.path: getattr(est, f.name) for f in QUALITY_FIELDS}
    return values
