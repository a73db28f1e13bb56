"""Missed markers as negative information (handtrack/tracking/missed_markers.py): the predicted
visibility of a marker disc (facing the camera, not behind the skin), the cost of not detecting it, the
markers it applies to, and its pull on a too-straight hidden finger in the MAP refinement."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from handtrack.model.conventions import JOINT_INDEX, MARKER_INDEX, N_MARKERS, SLICE_THETA, STATE_DIM
from handtrack.model.kinematics import markers_in_camera, named_pose_deg
from handtrack.model.surface import N_PRIMITIVES, HandCapsules, fallback_sizes
from handtrack.tracking.missed_markers import (OWN_PRIMITIVES, MissedMarkerConfig, marker_visibility,
                                               markers_and_normals_in_camera, missed_marker_cost,
                                               missed_marker_residuals, missed_markers, occluder_factor,
                                               sight_margin_mm)
from handtrack.tracking.surface_term import SurfaceData, SurfaceTermConfig, refine_with_surface
from tests.fixtures.fk_clips import hand_setup

CFG = MissedMarkerConfig()
INDEX = [MARKER_INDEX[n] for n in ("INDEX_PIP", "INDEX_DIP", "INDEX_TIP")]


def _state(theta_deg: np.ndarray) -> np.ndarray:
    x = np.zeros(STATE_DIM)
    x[SLICE_THETA] = np.deg2rad(theta_deg)
    return x


def _index_flexed(mcp_deg: float, pip_deg: float) -> np.ndarray:
    theta = named_pose_deg("calibration")
    theta[JOINT_INDEX["index_mcp_flex"]], theta[JOINT_INDEX["index_pip_flex"]] = mcp_deg, pip_deg
    return _state(theta)


def test_marker_positions_are_the_forward_kinematics_and_normals_unit():
    geometry, g, _ = hand_setup()
    X = np.stack([_state(named_pose_deg("calibration")), _state(named_pose_deg("fist"))])
    pos, nrm = markers_and_normals_in_camera(geometry, g, X)
    np.testing.assert_allclose(pos, markers_in_camera(geometry, g, X[:, SLICE_THETA], X[:, :3], X[:, 6:9]),
                               atol=1e-9)
    np.testing.assert_allclose(np.linalg.norm(nrm, axis=-1), 1.0)


def test_every_marker_of_the_open_hand_facing_the_camera_is_visible():
    geometry, g, _ = hand_setup()
    vis = marker_visibility(geometry, fallback_sizes(geometry), g, _state(named_pose_deg("calibration")), CFG)
    assert vis.v.shape == (1, N_MARKERS)
    assert np.all(vis.facing_cos > 0.8)
    assert np.all(vis.v > 0.9), vis.v


def test_the_discs_of_a_flexed_finger_turn_away_and_lose_their_visibility():
    geometry, g, _ = hand_setup()
    sizes = fallback_sizes(geometry)
    X = np.stack([_index_flexed(mcp, pip) for mcp, pip in ((0, 0), (30, 40), (60, 80), (85, 105))])
    v = marker_visibility(geometry, sizes, g, X, CFG, INDEX).v
    assert np.all(v[0] > 0.9)
    assert np.all(np.diff(v, axis=0) <= 1e-4), v           # flexing turns them away (a fist: all ≈ 0)
    assert np.all(v[-1] < 0.05), v[-1]                      # the fist: PIP, DIP, TIP face away


def test_a_capsule_on_the_line_of_sight_blocks_the_marker_and_an_own_capsule_does_not():
    point = np.array([[[0.0, 0.0, 600.0]]])                             # (K=1, n=1, 3)
    a, b = np.zeros((1, N_PRIMITIVES, 3)), np.zeros((1, N_PRIMITIVES, 3))
    a[:] = b[:] = [500.0, 0.0, 300.0]                                    # far from the sight line
    a[0, 3], b[0, 3] = [-30.0, 0.0, 400.0], [30.0, 0.0, 400.0]          # across the sight line at 400 mm
    radius = np.full(N_PRIMITIVES, 8.0)
    caps = HandCapsules(a, b, radius)
    assert sight_margin_mm(point, caps, np.zeros((1, N_PRIMITIVES), bool))[0, 0] == pytest.approx(-8.0)
    own = np.zeros((1, N_PRIMITIVES), bool)
    own[0, 3] = True
    assert sight_margin_mm(point, caps, own)[0, 0] > 100.0
    b[0, 3] = a[0, 3] = [20.0, 0.0, 400.0]                              # a sphere 20 mm beside it
    assert sight_margin_mm(point, caps, np.zeros((1, N_PRIMITIVES), bool))[0, 0] == pytest.approx(12.0)


@settings(max_examples=40, deadline=None)
@given(st.lists(st.floats(-80.0, 80.0), min_size=9, max_size=9))
def test_the_sight_margin_is_the_segment_to_segment_distance(c):
    """Against a brute-force minimum over points of the two segments."""
    p = np.array([c[0], c[1], 400.0 + 2.0 * c[2]])
    a, b = np.array(c[3:6]) + [0, 0, 300.0], np.array(c[6:9]) + [0, 0, 300.0]
    caps = HandCapsules(np.tile(a, (1, N_PRIMITIVES, 1)), np.tile(b, (1, N_PRIMITIVES, 1)), np.full(N_PRIMITIVES, 5.0))
    got = sight_margin_mm(p[None, None], caps, np.zeros((1, N_PRIMITIVES), bool))[0, 0]
    s = np.linspace(0.0, 1.0, 801)
    d = np.linalg.norm((s[:, None, None] * p)[:, None] - (a + s[:, None] * (b - a))[None], axis=-1).min() - 5.0
    assert got <= d + 1e-6 and got >= d - 0.3


def test_own_capsules_are_the_ones_a_marker_sits_on():
    assert OWN_PRIMITIVES.shape == (N_MARKERS, N_PRIMITIVES)
    assert OWN_PRIMITIVES.sum(axis=1).min() >= 1
    assert OWN_PRIMITIVES[MARKER_INDEX["INDEX_TIP"]].sum() == 1           # the distal phalanx only


def test_the_cost_is_zero_without_visibility_and_grows_with_it():
    v = np.linspace(0.0, 1.0, 11)
    c = missed_marker_cost(v, 0.9)
    assert c[0] == 0.0 and np.all(np.diff(c) > 0)
    assert c[-1] == pytest.approx(-np.log(0.1))
    with pytest.raises(ValueError):
        MissedMarkerConfig(p_detect=1.0)


def test_a_blob_that_might_be_the_marker_exempts_it():
    in_view, associated = np.ones(N_MARKERS, bool), np.zeros(N_MARKERS, bool)
    associated[:5] = True
    y_pred = np.column_stack([np.arange(N_MARKERS) * 100.0, np.zeros(N_MARKERS)])
    Y = np.array([[600.0 + 5.0, 0.0],           # unassociated, 5 px from marker 6, inside its gate
                  [1000.0 + 20.0, 0.0],         # unassociated, outside the gate but within 30 px of marker 10
                  [1500.0, 0.0]])               # the blob of marker 15 (associated to it)
    labels = np.array([0, 0, 16])
    d2 = np.full((3, N_MARKERS), 1e3)
    d2[0, 6] = 2.0
    missed = missed_markers(associated, in_view, labels, d2, 13.8, Y, y_pred, candidate_px=30.0)
    assert not missed[:5].any() and not missed[6] and not missed[10]
    assert missed[7] and missed[15] and missed[20]             # an associated blob explains nothing else
    assert missed_markers(associated, in_view, labels, d2, 13.8, Y, y_pred, candidate_px=0.0)[10]
    not_in_view = in_view.copy()
    not_in_view[7] = False
    assert not missed_markers(associated, not_in_view, labels, d2, 13.8, Y, y_pred)[7]


def test_a_reading_in_front_of_the_marker_is_an_occluder():
    depth = np.full((480, 640), 600, np.uint16)
    depth[:, 320:] = 540                                     # something 60 mm in front on the right half
    depth[:, :100] = 0                                       # no reading on the left
    o = occluder_factor(depth, np.array([[200.0, 240.0], [400.0, 240.0], [50.0, 240.0]]),
                        np.array([598.0, 598.0, 598.0]), CFG)
    assert o[0] > 0.99 and o[1] < 0.01 and o[2] == 1.0
    np.testing.assert_array_equal(occluder_factor(None, np.zeros((2, 2)), np.zeros(2), CFG), 1.0)


def _refine_index(prior: np.ndarray, occluder: float):
    geometry, g, intr = hand_setup()
    sizes = fallback_sizes(geometry)
    free = np.zeros(17, bool)
    free[[JOINT_INDEX["index_mcp_flex"], JOINT_INDEX["index_pip_flex"]]] = True
    sd = np.full(STATE_DIM, 1e-3)
    sd[SLICE_THETA] = np.where(free, np.deg2rad(20.0), np.deg2rad(0.5))
    rows = missed_marker_residuals(geometry, sizes, g, np.array(INDEX), np.full(3, occluder), CFG)
    empty = SurfaceData(np.zeros((0, 3)), np.zeros((0, 2)), np.zeros(0))
    out = refine_with_surface(geometry, sizes, g, intr, prior, np.diag(sd ** 2), free, empty,
                              SurfaceTermConfig(enabled=True, iterations=5), extra_residuals=rows)
    return out, rows


def test_missing_markers_push_a_too_straight_hidden_finger_towards_flexion():
    """The index's PIP, DIP and TIP were not detected; the prior holds the finger at 20°/25° where the
    model shows them to the camera: the MAP step flexes it until they turn away, and lowers the cost."""
    prior = _index_flexed(20.0, 25.0)
    out, rows = _refine_index(prior, 1.0)
    flex = SLICE_THETA.start + np.array([JOINT_INDEX["index_mcp_flex"], JOINT_INDEX["index_pip_flex"]])
    moved = np.rad2deg(out.x[flex] - prior[flex])
    assert np.all(moved > 0.0) and moved.sum() > 15.0, moved
    assert out.cost_after < out.cost_before
    assert (rows(out.x) ** 2).sum() < 0.5 * (rows(prior) ** 2).sum()
    others = np.setdiff1d(np.arange(STATE_DIM), flex)
    np.testing.assert_array_equal(out.x[others], prior[others])


def test_an_occluded_or_already_turned_away_finger_is_not_pushed():
    for prior, occ in ((_index_flexed(20.0, 25.0), 0.0), (_index_flexed(80.0, 100.0), 1.0)):
        out, _ = _refine_index(prior, occ)
        assert np.rad2deg(np.abs(out.x - prior)).max() < 0.5


@pytest.mark.parametrize("with_depth", [False, True])
def test_the_rows_alone_flex_a_finger_whose_turned_away_markers_vanish(with_depth):
    """A closing fist from the forward kinematics: a marker is measured only while its disc faces the
    camera (facing cosine > 0.3). The missed-marker rows alone (no depth surface term; with or without a
    depth image) bring the hidden long-finger flexions nearer the truth than the tracker without them,
    and mark no joint as measured by depth (evidence 1): a one-sided bound is not a measurement."""
    from handtrack.tracking.config import TrackerConfig
    from handtrack.tracking.tracker import Tracker
    from tests.fixtures.fk_clips import make_fk_clip

    clip = make_fk_clip(45, seed=2, with_depth=with_depth, period_s=3.0, wrist_amp=0.3)
    X = np.zeros((len(clip.theta_rad), STATE_DIM))
    X[:, :3], X[:, 6:9], X[:, SLICE_THETA] = clip.T_mm, clip.euler_rad, clip.theta_rad
    _, normals = markers_and_normals_in_camera(clip.geometry, clip.g_w0c, X)
    facing = -np.sum(normals * clip.markers_cam_mm / np.linalg.norm(clip.markers_cam_mm, axis=-1, keepdims=True),
                     axis=-1)
    shown = facing > 0.3

    def run(config):
        tracker = Tracker(clip.geometry, clip.g_w0c, clip.intrinsics, initial_angles_rad=clip.initial_angles_rad,
                          config=config)
        out = []
        for k, (m, lab) in enumerate(zip(clip.measurements, clip.labels)):
            keep = (lab == 0) | shown[k, np.maximum(lab - 1, 0)]
            out.append(tracker.step(m[keep], depth_mm=clip.depth[k], timestamp_us=int(clip.timestamps_us[k])))
        return out

    default = run(TrackerConfig(missed_markers=MissedMarkerConfig(enabled=False)))
    missed = run(TrackerConfig(missed_markers=MissedMarkerConfig(enabled=True)))
    flex = [JOINT_INDEX[f"{f}_{j}"] for f in ("index", "middle", "ring", "little") for j in ("mcp_flex", "pip_flex")]
    hidden = ~shown[:, [MARKER_INDEX[f"{f}_TIP"] for f in ("INDEX", "MIDDLE", "RING", "LITTLE")]].any(axis=1)
    assert hidden.sum() >= 5, "the clip must hide the fingertips for a while"
    err = lambda est: np.rad2deg(np.abs(np.array([e.x[SLICE_THETA] for e in est])[hidden][:, flex]  # noqa: E731
                                        - clip.theta_rad[hidden][:, flex])).mean()
    assert err(missed) < 0.8 * err(default), (err(missed), err(default))
    assert not any(np.any(e.evidence == 1) for e in missed)          # 1 = "depth surface"
