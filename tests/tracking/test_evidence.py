"""Evidence per joint and the reported status: what measured each joint, and a frame held by the prior
is not "ok" (docs/tracker.md#evidence-and-status)."""

from __future__ import annotations

import numpy as np
import pytest

from handtrack.filter.hand_filter import MARKER_DEPENDS
from handtrack.model.conventions import CHAIN_JOINTS, JOINT_INDEX, MARKER_INDEX, N_JOINTS, N_MARKERS, PALM_MARKERS
from handtrack.tracking.correction import Correction
from handtrack.tracking.estimate import (EVIDENCE_DEPTH, EVIDENCE_MARKERS, EVIDENCE_PRIOR, INFERRED_PRIOR_SHARE,
                                         STATUS_INFERRED, STATUS_NAMES, STATUS_OK, STATUS_PREDICTED, STATUS_RESET,
                                         reported_status)
from handtrack.tracking.outputs import joint_evidence
from handtrack.tracking.tracker import Tracker
from fixtures.fk_clips import make_fk_clip


def _correction(used: list[str], depth_joints: np.ndarray | None = None) -> Correction:
    observed = np.full((N_MARKERS, 2), np.nan)
    for name in used:
        observed[MARKER_INDEX[name]] = (100.0, 200.0)
    return Correction(STATUS_OK, np.zeros(0, np.int64), observed, len(used), 0, 1.0, 2 * len(used),
                      depth_joints=depth_joints)


def test_a_joint_is_measured_by_the_markers_it_moves():
    ev = joint_evidence(_correction(["WRIST", "INDEX_MCP", "INDEX_PIP", "MIDDLE_TIP"]), STATUS_OK)
    assert ev.dtype == np.uint8 and ev.shape == (N_JOINTS,)
    # INDEX_PIP moves with the index MCP joints, not with its PIP
    assert ev[JOINT_INDEX["index_mcp_flex"]] == ev[JOINT_INDEX["index_mcp_abd"]] == EVIDENCE_MARKERS
    assert ev[JOINT_INDEX["index_pip_flex"]] == EVIDENCE_PRIOR
    # the tip moves with every joint of its chain
    assert np.all(ev[list(CHAIN_JOINTS["middle"])] == EVIDENCE_MARKERS)
    assert np.all(ev[list(CHAIN_JOINTS["thumb"]) + list(CHAIN_JOINTS["ring"]) + list(CHAIN_JOINTS["little"])]
                  == EVIDENCE_PRIOR)


def test_depth_surface_counts_where_no_marker_measured():
    depth = np.zeros(N_JOINTS, bool)
    depth[[JOINT_INDEX["index_mcp_flex"], JOINT_INDEX["ring_pip_flex"]]] = True
    ev = joint_evidence(_correction(["INDEX_PIP"], depth), STATUS_OK)
    assert ev[JOINT_INDEX["index_mcp_flex"]] == EVIDENCE_MARKERS      # markers win over depth
    assert ev[JOINT_INDEX["ring_pip_flex"]] == EVIDENCE_DEPTH
    assert ev[JOINT_INDEX["little_pip_flex"]] == EVIDENCE_PRIOR


def test_a_reset_frame_keeps_no_measurement():
    ev = joint_evidence(_correction(["INDEX_TIP", "MIDDLE_TIP"]), STATUS_RESET)
    assert np.all(ev == EVIDENCE_PRIOR)


def test_reported_status_rule():
    assert STATUS_NAMES[STATUS_INFERRED] == "inferred"
    ev = np.zeros(N_JOINTS, np.uint8)
    n_limit = int(np.floor(INFERRED_PRIOR_SHARE * N_JOINTS))   # 8 of 17 prior: still ok
    ev[:n_limit] = EVIDENCE_PRIOR
    assert reported_status(STATUS_OK, ev) == STATUS_OK
    ev[n_limit] = EVIDENCE_PRIOR
    assert reported_status(STATUS_OK, ev) == STATUS_INFERRED
    ev[:] = EVIDENCE_DEPTH          # measured by the surface: not the prior
    assert reported_status(STATUS_OK, ev) == STATUS_OK
    assert reported_status(STATUS_PREDICTED, np.full(N_JOINTS, EVIDENCE_PRIOR)) == STATUS_PREDICTED


def test_a_stretch_with_every_finger_marker_hidden_is_inferred_not_ok():
    """Frames 20..39 show only the six palm markers: the fingers are held by the prior there."""
    clip = make_fk_clip(60, amount=0.5, seed=11)
    palm_labels = np.asarray(PALM_MARKERS) + 1
    meas = [m if not (20 <= k < 40) else m[np.isin(clip.labels[k], palm_labels)]
            for k, m in enumerate(clip.measurements)]
    tr = Tracker(clip.geometry, clip.g_w0c, clip.intrinsics, initial_angles_rad=clip.initial_angles_rad)
    est = [tr.step(meas[k], depth_mm=clip.depth[k], timestamp_us=int(clip.timestamps_us[k]), frame_index=k)
           for k in range(len(meas))]
    status = np.array([e.status for e in est])
    evidence = np.array([e.evidence for e in est])
    assert np.all(status[20:40] == STATUS_INFERRED), status[20:40]
    assert np.all(evidence[20:40] == EVIDENCE_PRIOR)
    assert np.all(status[:20] == STATUS_OK) and np.all(status[45:] == STATUS_OK)
    # everywhere: a joint is measured exactly where a marker it moves was used
    used = np.array([np.all(np.isfinite(e.markers_observed_px), axis=1) for e in est])     # (N, 21)
    direct = np.where(np.any(MARKER_DEPENDS[None] & used[:, None, :], axis=2), EVIDENCE_MARKERS, EVIDENCE_PRIOR)
    np.testing.assert_array_equal(evidence, direct)
    assert np.mean(evidence[:20] == EVIDENCE_MARKERS) > 0.95
    # the frames keep their estimate: held by the prior, still finite
    assert all(np.all(np.isfinite(e.angles_deg)) for e in est[20:40])


@pytest.mark.parametrize("field", ["evidence"])
def test_evidence_is_a_declared_output_field(field):
    from handtrack.tracking.estimate import QUALITY_FIELDS
    spec = {f.name: f for f in QUALITY_FIELDS}[field]
    assert spec.path == "joints/evidence" and spec.shape == (N_JOINTS,) and spec.dtype == "uint8"
    assert spec.codes == ("markers", "depth", "prior") and spec.fill == EVIDENCE_PRIOR
