"""What the tracker says about one frame: the status codes and the :class:`FrameEstimate` record.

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

__all__ = ["FrameEstimate", "QUALITY_EXTRA", "STATUS_NAMES", "STATUS_NUMERICAL", "STATUS_OK", "STATUS_PREDICTED",
           "STATUS_REACQUIRING", "STATUS_RESET", "writer_values"]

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


QUALITY_EXTRA: dict[str, tuple[tuple[int, ...], str, str]] = {
    "quality/status": ((), "int8", "1"),
    "quality/nis": ((), "float32", "1"),
    "quality/nis_dof": ((), "int32", "1"),
    "quality/n_depth": ((), "int32", "1"),
}


def writer_values(est: FrameEstimate) -> dict[str, Any]:
    """Keyword arguments of ``TrackWriter.append`` for one estimate (with the quality extras)."""
    return dict(frame_index=est.frame_index, timestamp_us=est.timestamp_us, angles_deg=est.angles_deg,
                angles_std_deg=est.angles_std_deg, wrist_position_mm=est.wrist_position_mm,
                wrist_velocity_mm_s=est.wrist_velocity_mm_s, wrist_euler_deg=est.wrist_euler_deg,
                markers_position_mm=est.markers_position_mm, markers_observed_px=est.markers_observed_px,
                n_associated=est.n_associated, n_clutter=est.n_clutter,
                extra_values={"quality/status": est.status, "quality/nis": est.nis,
                              "quality/nis_dof": est.nis_dof, "quality/n_depth": est.n_depth})
