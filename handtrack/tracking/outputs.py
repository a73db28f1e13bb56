"""The tracker's outputs from filter states: one frame's :class:`FrameEstimate`, or many states batched."""

from __future__ import annotations

import numpy as np

from handtrack.filter.hand_filter import HandFilter
from handtrack.model.conventions import SLICE_EULER, SLICE_T, SLICE_THETA, SLICE_V
from handtrack.model.kinematics import dip_from_pip
from handtrack.tracking.correction import Correction
from handtrack.tracking.estimate import FrameEstimate

__all__ = ["frame_estimate", "outputs_from_states"]


def frame_estimate(f: HandFilter, frame_index: int, timestamp_us: int | None, status: int,
                   corr: Correction, n_blobs: int) -> FrameEstimate:
    """The estimate of the current state of ``f`` (camera frame) with what correction ``corr`` used
    among ``n_blobs`` blobs (the others are clutter); ``timestamp_us`` None is written as −1."""
    x, P = f.x.copy(), f.P.copy()
    g = f.g_w0c
    theta = x[SLICE_THETA]
    std = np.sqrt(np.maximum(np.diag(P)[SLICE_THETA], 0.0))
    return FrameEstimate(
        frame_index=frame_index, timestamp_us=int(timestamp_us if timestamp_us is not None else -1),
        status=status, x=x, P=P,
        angles_deg=np.rad2deg(theta), angles_std_deg=np.rad2deg(std),
        dip_deg=np.rad2deg(dip_from_pip(theta)),
        wrist_position_mm=g.R @ x[SLICE_T] + g.T_mm,
        wrist_velocity_mm_s=g.R @ x[SLICE_V],
        wrist_euler_deg=np.rad2deg(x[SLICE_EULER]),
        markers_position_mm=f.markers_camera_mm(x[None])[0], markers_observed_px=corr.observed_px,
        labels=corr.labels, n_associated=int(corr.n_associated), n_clutter=int(n_blobs - corr.n_associated),
        n_depth=int(corr.n_depth), nis=float(corr.nis), nis_dof=int(corr.dof))


def outputs_from_states(f: HandFilter, xs: np.ndarray, Ps: np.ndarray) -> dict[str, np.ndarray]:
    """Camera-frame outputs (TrackWriter names) of (N, 26) states ``xs`` with covariances ``Ps``."""
    g = f.g_w0c
    theta = xs[:, SLICE_THETA]
    std = np.sqrt(np.maximum(np.diagonal(Ps, axis1=1, axis2=2)[:, SLICE_THETA], 0.0))
    return dict(angles_deg=np.rad2deg(theta), angles_std_deg=np.rad2deg(std),
                wrist_position_mm=xs[:, SLICE_T] @ g.R.T + g.T_mm,
                wrist_velocity_mm_s=xs[:, SLICE_V] @ g.R.T,
                wrist_euler_deg=np.rad2deg(xs[:, SLICE_EULER]),
                markers_position_mm=f.markers_camera_mm(xs))
