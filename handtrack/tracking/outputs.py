"""The tracker's outputs from filter states: one frame's :class:`FrameEstimate`, or many states batched."""

from __future__ import annotations

import numpy as np

from handtrack.filter.hand_filter import MARKER_DEPENDS, HandFilter
from handtrack.model.conventions import SLICE_EULER, SLICE_T, SLICE_THETA, SLICE_V
from handtrack.model.kinematics import dip_from_pip
from handtrack.tracking.correction import Correction
from handtrack.tracking.estimate import (EVIDENCE_DEPTH, EVIDENCE_MARKERS, EVIDENCE_PRIOR, STATUS_RESET,
                                         FrameEstimate, reported_status)

__all__ = ["frame_estimate", "joint_evidence", "outputs_from_states"]


def joint_evidence(corr: Correction, status: int) -> np.ndarray:
    """(17,) uint8 what measured each joint in correction ``corr``: 0 a marker it moves
    (``MARKER_DEPENDS``) was used, else 1 the depth surface (``corr.depth_joints``), else 2 the prior.
    A frame whose ``status`` is reset keeps no measurement (the state was reset after the correction)."""
    evidence = np.full(MARKER_DEPENDS.shape[0], EVIDENCE_PRIOR, dtype=np.uint8)
    if status == STATUS_RESET:
        return evidence
    if corr.depth_joints is not None:
        evidence[np.asarray(corr.depth_joints, dtype=bool)] = EVIDENCE_DEPTH
    used = np.all(np.isfinite(corr.observed_px), axis=1)
    evidence[np.any(MARKER_DEPENDS & used[None, :], axis=1)] = EVIDENCE_MARKERS
    return evidence


def frame_estimate(f: HandFilter, frame_index: int, timestamp_us: int | None, status: int,
                   corr: Correction, n_blobs: int) -> FrameEstimate:
    """The estimate of the current state of ``f`` (camera frame) with what correction ``corr`` used
    among ``n_blobs`` blobs (the others are clutter); ``timestamp_us`` None is written as −1.
    ``status`` is the tracker's; the estimate carries the reported one (:func:`reported_status`)."""
    evidence = joint_evidence(corr, status)
    x, P = f.x.copy(), f.P.copy()
    g = f.g_w0c
    theta = x[SLICE_THETA]
    std = np.sqrt(np.maximum(np.diag(P)[SLICE_THETA], 0.0))
    return FrameEstimate(
        frame_index=frame_index, timestamp_us=int(timestamp_us if timestamp_us is not None else -1),
        status=reported_status(status, evidence), x=x, P=P,
        angles_deg=np.rad2deg(theta), angles_std_deg=np.rad2deg(std),
        dip_deg=np.rad2deg(dip_from_pip(theta)),
        wrist_position_mm=g.R @ x[SLICE_T] + g.T_mm,
        wrist_velocity_mm_s=g.R @ x[SLICE_V],
        wrist_euler_deg=np.rad2deg(x[SLICE_EULER]),
        markers_position_mm=f.markers_camera_mm(x[None])[0], markers_observed_px=corr.observed_px,
        labels=corr.labels, n_associated=int(corr.n_associated), n_clutter=int(n_blobs - corr.n_associated),
        n_depth=int(corr.n_depth), nis=float(corr.nis), nis_dof=int(corr.dof),
        evidence=evidence)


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
