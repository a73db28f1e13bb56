"""The correction of one frame: update with the associated markers; an impossible innovation is
undone and retried with the palm alone, then the fingers chain by chain."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from handtrack.filter.hand_filter import HandFilter, PredictedMeasurements, UpdateInfo
from handtrack.model.conventions import CHAIN_MARKERS, N_MARKERS, PALM_MARKERS, SLICE_V
from handtrack.filter.marker_prediction import MarkerPrediction
from handtrack.tracking.association import Association
from handtrack.tracking.estimate import STATUS_OK, STATUS_PREDICTED

__all__ = ["Correction", "correct", "no_correction"]


@dataclass(frozen=True)
class Correction:
    """What a correction used: ``status`` (ok / predicted), ``labels`` (M,) marker + 1 per blob (0:
    clutter or unused), ``observed_px`` (21, 2) the blob of each used marker (NaN: none),
    ``n_associated`` markers used, ``n_depth`` depth readings used, ``nis`` and its ``dof``;
    ``depth_joints`` (17,) bool the joints a depth-surface term measured (None: no surface term)."""

    status: int
    labels: np.ndarray
    observed_px: np.ndarray
    n_associated: int
    n_depth: int
    nis: float
    dof: int
    depth_joints: np.ndarray | None = None


def no_correction(status: int, n_blobs: int, *, nis: float = 0.0, dof: int = 0) -> Correction:
    """A frame that keeps the prediction (nothing used)."""
    return Correction(status, np.zeros(n_blobs, dtype=np.int64), np.full((N_MARKERS, 2), np.nan), 0, 0, nis, dof)


def _implausible(info: UpdateInfo, reject_nis_ratio: float) -> bool:
    return bool(info.dof and info.nis / info.dof > reject_nis_ratio)


def correct(f: HandFilter, pm: PredictedMeasurements, Y: np.ndarray, blob_depth: np.ndarray | None,
            labels: np.ndarray, idx: np.ndarray, meas_idx: np.ndarray, *, min_associated: int,
            reject_nis_ratio: float, velocity_decay: float,
            reassociate: Callable[[MarkerPrediction], Association]) -> Correction:
    """Correct ``f`` with markers ``idx`` on blobs ``meas_idx`` of ``Y`` (M, 2) (``labels`` (M,) as associated).

    Fewer than ``min_associated`` markers: the prediction is kept and the wrist velocity decays by
    ``velocity_decay`` (a hand that is not seen comes to rest; its covariance keeps growing). A
    correction with NIS/dof above ``reject_nis_ratio`` (no consistent filter produces it, a wrong
    association does) is undone and retried with the palm markers alone (rigid, the most reliable);
    after it ``reassociate(markers)`` associates the blobs again with the new prediction and the
    fingers are corrected chain by chain. If the palm fails too, the frame keeps the prediction.
    """
    uv = Y[meas_idx]
    depth = None if blob_depth is None else blob_depth[meas_idx]
    if len(idx) < min_associated:
        f.update(pm, idx[:0], uv[:0])
        f.ukf.x[SLICE_V] *= velocity_decay
        return no_correction(STATUS_PREDICTED, len(Y))
    prior = f.snapshot()
    info = f.update(pm, idx, uv, depth)
    if not _implausible(info, reject_nis_ratio):
        observed = np.full((N_MARKERS, 2), np.nan)
        observed[idx] = uv
        return Correction(STATUS_OK, labels, observed, len(idx), info.n_depth, info.nis, info.dof)
    # an impossible innovation: some association is wrong
    f.restore(prior)
    palm = np.isin(idx, PALM_MARKERS)
    if palm.sum() >= min_associated:
        palm_info = f.update(pm, idx[palm], uv[palm], None if depth is None else depth[palm])
        if not _implausible(palm_info, reject_nis_ratio):
            return _correct_fingers(f, Y, blob_depth, idx[palm], palm_info, reject_nis_ratio, reassociate)
        f.restore(prior)
    return no_correction(STATUS_PREDICTED, len(Y), nis=info.nis, dof=info.dof)


def _correct_fingers(f: HandFilter, Y: np.ndarray, blob_depth: np.ndarray | None, palm_idx: np.ndarray,
                     palm_info: UpdateInfo, reject_nis_ratio: float,
                     reassociate: Callable[[MarkerPrediction], Association]) -> Correction:
    """After a palm-only correction: redraw the sigma points, associate again, and correct chain by
    chain, keeping only the chains whose own NIS is plausible (the next chain sees the corrected
    state through freshly drawn sigma points)."""
    ukf = f.ukf
    ukf.redraw_sigma_points()
    pm = f.predict_measurements()
    assoc = reassociate(pm.markers)
    labels = np.zeros(len(Y), dtype=np.int64)
    for j in palm_idx:
        i = assoc.marker_to_measurement[j]
        if i >= 0:
            labels[i] = j + 1
    n_depth, nis_sum, dof_sum = palm_info.n_depth, palm_info.nis, palm_info.dof
    for chain in CHAIN_MARKERS.values():
        idx = np.array([j for j in chain if j not in PALM_MARKERS and assoc.marker_to_measurement[j] >= 0])
        if len(idx) == 0:
            continue
        meas = assoc.marker_to_measurement[idx]
        before = f.snapshot()
        info = f.update(pm, idx, Y[meas], None if blob_depth is None else blob_depth[meas])
        if _implausible(info, reject_nis_ratio):
            f.restore(before)
        else:
            labels[meas] = idx + 1
            n_depth, nis_sum, dof_sum = n_depth + info.n_depth, nis_sum + info.nis, dof_sum + info.dof
            ukf.redraw_sigma_points()
        pm = f.predict_measurements()
    observed = np.full((N_MARKERS, 2), np.nan)
    for j in np.flatnonzero(labels > 0):
        observed[labels[j] - 1] = Y[j]
    return Correction(STATUS_OK, labels, observed, int(np.count_nonzero(labels)), n_depth,
                      float(nis_sum), int(dof_sum))
