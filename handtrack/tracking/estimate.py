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
5     inferred      corrected, but more than :data:`INFERRED_PRIOR_SHARE` of the 17 joints were
                    measured by nothing this frame (evidence 2): the hand is mostly held by the prior
====  ============  ===========================================================

``inferred`` is a *reported* status only (:func:`reported_status`): the tracker's own logic
(learning, search box, recovery) sees the frame as ``ok``. Evidence per joint
(:data:`EVIDENCE_NAMES`): 0 a marker the joint moves was used in this frame's correction, 1 only
the depth surface measured it, 2 nothing did (the prior) — see docs/tracker.md#evidence-and-status.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from handtrack.model.conventions import DIP_NAMES, EULER_NAMES, JOINT_NAMES, MARKER_NAMES, N_JOINTS, N_MARKERS

__all__ = ["DERIVED_FIELDS", "EVIDENCE_DEPTH", "EVIDENCE_MARKERS", "EVIDENCE_NAMES", "EVIDENCE_PRIOR",
           "FrameEstimate", "INFERRED_PRIOR_SHARE", "OutputField", "QUALITY_EXTRA", "QUALITY_FIELDS", "STATUS_INFERRED",
           "STATUS_NAMES", "STATUS_NUMERICAL", "STATUS_OK", "STATUS_PREDICTED", "STATUS_REACQUIRING", "STATUS_RESET",
           "TRACK_FIELDS", "reported_status", "writer_values"]

STATUS_OK = 0
STATUS_PREDICTED = 1
STATUS_REACQUIRING = 2
STATUS_RESET = 3
STATUS_NUMERICAL = 4
STATUS_INFERRED = 5
STATUS_NAMES: tuple[str, ...] = ("ok", "predicted", "reacquiring", "reset", "numerical", "inferred")

EVIDENCE_MARKERS = 0
EVIDENCE_DEPTH = 1
EVIDENCE_PRIOR = 2
EVIDENCE_NAMES: tuple[str, ...] = ("markers", "depth", "prior")
# A corrected frame is reported ``inferred`` when more than this share of the 17 joints has evidence 2
# (half: e.g. three long fingers hidden, or a fist whose phalanx markers are all out of sight).
INFERRED_PRIOR_SHARE = 0.5


def reported_status(status: int, evidence: np.ndarray) -> int:
    """The status a frame is reported with: ``ok`` becomes ``inferred`` when the share of joints
    with ``evidence`` (17,) == 2 exceeds :data:`INFERRED_PRIOR_SHARE`; any other status is kept."""
    if status != STATUS_OK:
        return status
    share = np.count_nonzero(np.asarray(evidence) == EVIDENCE_PRIOR) / N_JOINTS
    return STATUS_INFERRED if share > INFERRED_PRIOR_SHARE else STATUS_OK


@dataclass(frozen=True)
class FrameEstimate:
    """The tracker's answer for one frame (camera-frame outputs per docs/conventions.md#tracking-output).

    ``x`` (26,) and ``P`` (26, 26) the posterior; ``angles_deg``/``angles_std_deg`` (17,);
    ``dip_deg`` (4,); ``wrist_position_mm``/``wrist_velocity_mm_s`` (3,) camera frame;
    ``wrist_euler_deg`` (3,); ``markers_position_mm`` (21, 3) by FK;
    ``markers_observed_px`` (21, 2) associated measurement (NaN where none);
    ``labels`` (M,) association labels of the frame's blobs (0 clutter, j+1 marker j);
    ``evidence`` (17,) uint8 what measured each joint (:data:`EVIDENCE_NAMES`); ``status`` the
    reported status (:func:`reported_status`).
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
    evidence: np.ndarray


@dataclass(frozen=True)
class OutputField:
    """One per-frame output: the attribute of :class:`FrameEstimate` (and of ``TrackData``, and the
    keyword of ``TrackWriter.append_batch``), its HDF5 dataset, per-frame shape, dtype, units and
    the ``names`` attribute of its last axis (None: no names); ``codes`` the names of its integer
    values (a ``codes`` attribute; None: none); ``fill`` the value of a frame that lacks it (None:
    NaN, −1 or 0 by dtype)."""

    name: str
    path: str
    shape: tuple[int, ...]
    dtype: str
    units: str
    names: tuple[str, ...] | None = None
    codes: tuple[str, ...] | None = None
    fill: int | float | None = None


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

# The tracker's per-frame quality and evidence, written before the track fields (``TrackWriter(extra=...)``);
# files of older versions and truth files lack them. A frame written without evidence counts as prior (2).
QUALITY_FIELDS: tuple[OutputField, ...] = (
    OutputField("status", "quality/status", (), "int8", "1", codes=STATUS_NAMES),
    OutputField("nis", "quality/nis", (), "float32", "1"),
    OutputField("nis_dof", "quality/nis_dof", (), "int32", "1"),
    OutputField("n_depth", "quality/n_depth", (), "int32", "1"),
    OutputField("evidence", "joints/evidence", (N_JOINTS,), "uint8", "1", JOINT_NAMES, codes=EVIDENCE_NAMES,
                fill=EVIDENCE_PRIOR),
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
