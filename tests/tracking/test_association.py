"""Association on constructed frames: known predictions, blobs placed by hand."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from handtrack.tracking.association import AssociationConfig, associate, label_log_weights
from handtrack.filter.marker_prediction import MarkerPrediction, predict_markers

AREA = 640.0 * 480.0


def _grid_prediction(sigma_px: float = 2.0) -> MarkerPrediction:
    """21 markers on a 7x3 grid 40 px apart, isotropic innovation covariance."""
    jj = np.arange(21)
    y = np.stack([100.0 + 40.0 * (jj % 7), 150.0 + 40.0 * (jj // 7)], axis=1)
    S = np.tile(np.eye(2) * sigma_px**2, (21, 1, 1))
    return MarkerPrediction(y_px=y, S_px2=S, in_view=np.ones(21, bool))


@pytest.mark.parametrize("method", ["joint", "map", "nn"])
def test_exact_measurements_in_shuffled_order(method):
    pred = _grid_prediction()
    rng = np.random.default_rng(0)
    perm = rng.permutation(21)
    meas = pred.y_px[perm] + rng.normal(scale=0.5, size=(21, 2))
    a = associate(meas, pred, image_area_px2=AREA, config=AssociationConfig(method=method))
    np.testing.assert_array_equal(a.labels, perm + 1)
    np.testing.assert_array_equal(a.marker_to_measurement[perm], np.arange(21))
    assert a.n_associated == 21 and a.n_clutter == 0


def test_swapped_blobs_between_close_markers_joint_beats_map():
    """Two markers 10 px apart; both blobs closer to A than to B. MAP gives both to A
    (one is then dropped as clutter), the joint assignment gives one to each."""
    pred = _grid_prediction(sigma_px=4.0)
    y = pred.y_px.copy()
    y[1] = y[0] + [10.0, 0.0]  # marker 1 next to marker 0
    pred = MarkerPrediction(y, pred.S_px2, pred.in_view)
    meas = np.array([y[0] + [1.0, 0.0], y[0] + [4.0, 0.0]])
    joint = associate(meas, pred, image_area_px2=AREA)
    np.testing.assert_array_equal(joint.labels, [1, 2])
    m = associate(meas, pred, image_area_px2=AREA, config=AssociationConfig(method="map"))
    assert sorted(m.labels.tolist()) == [0, 1]
    assert m.labels[0] == 1  # the better one keeps marker 0


@pytest.mark.parametrize("method", ["joint", "map", "nn"])
def test_duplicate_blobs_never_share_a_marker(method):
    pred = _grid_prediction()
    meas = np.vstack([pred.y_px[5], pred.y_px[5], pred.y_px[5] + [0.3, 0.0], pred.y_px[9]])
    a = associate(meas, pred, image_area_px2=AREA, config=AssociationConfig(method=method))
    assert np.count_nonzero(a.labels == 6) == 1
    assert a.labels[3] == 10
    assert a.n_associated + a.n_clutter == 4
    # marker_to_measurement agrees with labels
    for j, i in enumerate(a.marker_to_measurement):
        if i >= 0:
            assert a.labels[i] == j + 1


def test_clutter_next_to_a_marker():
    """A clutter blob 3 px from marker 7's blob and a far clutter blob: marker 7 keeps the
    blob on its prediction, both clutter blobs are labelled 0."""
    pred = _grid_prediction(sigma_px=2.0)
    meas = np.vstack([pred.y_px[7] + [3.0, 0.0], pred.y_px[7] + [0.2, -0.1], [600.0, 20.0],
                      pred.y_px[np.r_[0:7, 8:21]]])
    a = associate(meas, pred, image_area_px2=AREA)
    assert a.labels[1] == 8 and a.labels[0] == 0 and a.labels[2] == 0
    np.testing.assert_array_equal(a.labels[3:], np.r_[1:8, 9:22])
    assert a.n_clutter == 2


def test_nn_baseline_is_fooled_by_clutter_when_the_marker_is_hidden():
    pred = _grid_prediction(sigma_px=2.0)
    both = np.vstack([pred.y_px[7] + [0.4, 0.0], pred.y_px[7] + [10.0, 0.0]])
    nn = associate(both, pred, image_area_px2=AREA, config=AssociationConfig(method="nn"))
    assert nn.labels.tolist() == [8, 0]
    # marker 7's blob hidden: NN takes the clutter 10 px (5 sigma) away, the probabilistic rule calls it clutter
    only_clutter = both[1:]
    assert associate(only_clutter, pred, image_area_px2=AREA,
                     config=AssociationConfig(method="nn")).labels.tolist() == [8]
    assert associate(only_clutter, pred, image_area_px2=AREA).labels.tolist() == [0]
    assert associate(only_clutter, pred, image_area_px2=AREA,
                     config=AssociationConfig(method="map")).labels.tolist() == [0]


@pytest.mark.parametrize("method", ["joint", "map", "nn"])
def test_all_markers_hidden(method):
    pred = _grid_prediction()
    cfg = AssociationConfig(method=method)
    empty = associate(np.zeros((0, 2)), pred, image_area_px2=AREA, config=cfg)
    assert empty.labels.shape == (0,) and empty.n_associated == 0
    assert np.all(empty.marker_to_measurement == -1)
    far = np.array([[5.0, 5.0], [630.0, 470.0], [320.0, 20.0]])
    a = associate(far, pred, image_area_px2=AREA, config=cfg)
    np.testing.assert_array_equal(a.labels, [0, 0, 0])


def test_out_of_view_markers_are_not_assigned():
    pred = _grid_prediction()
    in_view = np.ones(21, bool)
    in_view[3] = False
    pred = MarkerPrediction(pred.y_px, pred.S_px2, in_view)
    a = associate(pred.y_px[[3]], pred, image_area_px2=AREA)
    assert a.labels.tolist() == [0]


def test_posteriors_normalised_and_gate_widening():
    pred = _grid_prediction(sigma_px=2.0)
    meas = pred.y_px[[4]] + [[9.0, 0.0]]  # Mahalanobis² = 20 > default gate
    a = associate(meas, pred, image_area_px2=AREA, config=AssociationConfig(p_clutter=1e-6))
    np.testing.assert_allclose(a.posteriors.sum(axis=1), 1.0)
    assert a.labels.tolist() == [0]
    wide = associate(meas, pred, image_area_px2=AREA, config=AssociationConfig(p_clutter=1e-6), gate_chi2=50.0)
    assert wide.labels.tolist() == [5]


def test_predict_markers_mean_and_covariance():
    rng = np.random.default_rng(3)
    K = 11
    Wm = np.full(K, 1.0 / K)
    Y = rng.normal(size=(K, 21, 2)) * 3 + 200
    p = predict_markers(Y, Wm, Wm, 1.5, width=640, height=480)
    np.testing.assert_allclose(p.y_px, Y.mean(axis=0))
    j = 4
    d = Y[:, j] - Y[:, j].mean(axis=0)
    np.testing.assert_allclose(p.S_px2[j], d.T @ d / K + 1.5 * np.eye(2))
    assert p.in_view.all()
    Y[:, 2] = [-50.0, 10.0]
    assert not predict_markers(Y, Wm, Wm, 1.5, width=640, height=480).in_view[2]


@settings(deadline=None, max_examples=40)
@given(seed=st.integers(0, 2**31 - 1), n_markers=st.integers(0, 21), n_clutter=st.integers(0, 8))
def test_joint_is_a_valid_assignment_with_best_total_posterior(seed, n_markers, n_clutter):
    rng = np.random.default_rng(seed)
    pred = _grid_prediction(sigma_px=6.0)
    pred = MarkerPrediction(pred.y_px + rng.normal(scale=8, size=(21, 2)), pred.S_px2, pred.in_view)
    vis = rng.choice(21, n_markers, replace=False)
    meas = np.vstack([pred.y_px[vis] + rng.normal(scale=6, size=(n_markers, 2)),
                      rng.uniform([0, 0], [640, 480], size=(n_clutter, 2))])
    cfg_j = AssociationConfig(gate_chi2=np.inf)
    j = associate(meas, pred, image_area_px2=AREA, config=cfg_j)
    m = associate(meas, pred, image_area_px2=AREA, config=AssociationConfig(method="map"))
    for a in (j, m):
        lab = a.labels[a.labels > 0]
        assert len(np.unique(lab)) == len(lab)
    logw, _ = label_log_weights(meas, pred, image_area_px2=AREA, p_clutter=cfg_j.p_clutter)
    rows = np.arange(len(meas))
    assert logw[rows, j.labels].sum() >= logw[rows, m.labels].sum() - 1e-9


def test_marker_weights_make_a_long_hidden_marker_less_eager_for_clutter():
    """A marker with a wide prediction (hidden for a while) and a blob 1.5 σ away: with equal
    weights the blob is taken for it; when the marker's detection prior is low (it was not seen in
    the last frame) the blob is clutter — a clear match still wins."""
    pred = _grid_prediction(sigma_px=2.0)
    S = pred.S_px2.copy()
    S[3] = np.eye(2) * 30.0 ** 2
    pred = MarkerPrediction(pred.y_px, S, pred.in_view)
    seen = np.delete(np.arange(21), 3)
    meas = np.vstack([pred.y_px[seen], pred.y_px[3] + [45.0, 0.0]])
    cfg = AssociationConfig(p_clutter=0.05)
    equal = associate(meas, pred, image_area_px2=AREA, config=cfg)
    assert equal.labels[-1] == 4
    w = np.full(21, 0.9)
    w[3] = 0.05
    low = associate(meas, pred, image_area_px2=AREA, config=cfg, marker_weights=w)
    assert low.labels[-1] == 0
    np.testing.assert_array_equal(low.labels[:-1], seen + 1)
    close = np.vstack([pred.y_px[seen], pred.y_px[3] + [3.0, 0.0]])
    assert associate(close, pred, image_area_px2=AREA, config=cfg, marker_weights=w).labels[-1] == 4


def test_clutter_map_keeps_a_static_blob_off_a_hidden_marker():
    """A blob 1 σ from a marker's prediction is taken for it under uniform clutter; where the clutter
    map says a blue object lies (log density ratio) it is clutter. A zero ratio changes nothing."""
    pred = _grid_prediction(sigma_px=4.0)
    seen = np.delete(np.arange(21), 3)
    meas = np.vstack([pred.y_px[seen], pred.y_px[3] + [4.0, 0.0]])
    cfg = AssociationConfig(p_clutter=0.2)
    plain = associate(meas, pred, image_area_px2=AREA, config=cfg)
    assert plain.labels[-1] == 4
    same = associate(meas, pred, image_area_px2=AREA, config=cfg, clutter_log_ratio=np.zeros(len(meas)))
    np.testing.assert_array_equal(same.labels, plain.labels)
    ratio = np.zeros(len(meas))
    ratio[-1] = np.log1p(AREA * 0.5 / (2 * np.pi * 2.0 ** 2))      # q = 0.5, σ = 2 px, at the item
    mapped = associate(meas, pred, image_area_px2=AREA, config=cfg, clutter_log_ratio=ratio)
    assert mapped.labels[-1] == 0
    np.testing.assert_array_equal(mapped.labels[:-1], seen + 1)


def test_predict_markers_symmetric_covariance_and_non_finite_out_of_view():
    rng = np.random.default_rng(5)
    K = 9
    Wm = rng.dirichlet(np.ones(K))
    Wc = Wm + 0.01
    Y = rng.normal(size=(K, 21, 2)) * 4 + 300
    Y[:, 5, 0] = np.nan
    Y[:, 6, 1] = np.inf
    with np.errstate(invalid="ignore"):                   # inf − inf in the marker at infinity
        p = predict_markers(Y, Wm, Wc, np.array([[2.0, 0.3], [0.3, 1.0]]), width=640, height=480)
        d = Y - np.einsum("k,kjd->jd", Wm, Y)
    ok = np.ones(21, bool)
    ok[[5, 6]] = False
    np.testing.assert_allclose(p.S_px2[ok], np.einsum("k,kjd,kje->jde", Wc, d, d)[ok] + [[2.0, 0.3], [0.3, 1.0]],
                               rtol=1e-12)
    np.testing.assert_array_equal(p.S_px2, np.swapaxes(p.S_px2, 1, 2))
    assert p.in_view.tolist() == ok.tolist()
