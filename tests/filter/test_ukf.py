"""The generic augmented UKF: sigma-point invariants and cross-checks against filterpy."""

from __future__ import annotations

import numpy as np
import pytest
from filterpy.kalman import KalmanFilter, MerweScaledSigmaPoints as FpPoints, UnscentedKalmanFilter
from hypothesis import given, settings, strategies as st

from handtrack.filter.ukf import AugmentedUKF, FilterNumericalError, MerweScaledSigmaPoints, psd_sqrt, unscented_transform


def _random_spd(rng: np.random.Generator, n: int) -> np.ndarray:
    A = rng.normal(size=(n, n))
    return A @ A.T + n * 0.1 * np.eye(n)


@settings(deadline=None, max_examples=40)
@given(n=st.integers(1, 12), alpha=st.floats(0.05, 1.5), beta=st.floats(0.0, 3.0),
       kappa=st.floats(0.0, 3.0), seed=st.integers(0, 2**31 - 1))
def test_weights_sum_to_one_and_transform_returns_mean_and_cov(n, alpha, beta, kappa, seed):
    rng = np.random.default_rng(seed)
    pts = MerweScaledSigmaPoints(n, alpha=alpha, beta=beta, kappa=kappa)
    assert np.isclose(pts.Wm.sum(), 1.0)
    assert np.isclose(pts.Wc.sum(), 1.0 + 1.0 - alpha**2 + beta)
    x = rng.normal(size=n)
    P = _random_spd(rng, n)
    sig = pts.sigma_points(x, P)
    assert sig.shape == (2 * n + 1, n)
    # Mean weights recover x; the covariance from the symmetric points (Wc_0 multiplies a zero residual) is P.
    xm, Pm = unscented_transform(sig, pts.Wm, pts.Wc)
    np.testing.assert_allclose(xm, x, atol=1e-9 * (1 + np.abs(x).max()))
    np.testing.assert_allclose(Pm, P, rtol=1e-8, atol=1e-8)


@settings(deadline=None, max_examples=20)
@given(n=st.integers(1, 8), alpha=st.floats(0.1, 1.0), seed=st.integers(0, 2**31 - 1))
def test_sigma_points_equal_filterpy(n, alpha, seed):
    rng = np.random.default_rng(seed)
    x, P = rng.normal(size=n), _random_spd(rng, n)
    ours = MerweScaledSigmaPoints(n, alpha=alpha, beta=2.0, kappa=3.0 - n)
    ref = FpPoints(n, alpha=alpha, beta=2.0, kappa=3.0 - n)
    np.testing.assert_allclose(ours.Wm, ref.Wm)
    np.testing.assert_allclose(ours.Wc, ref.Wc)
    np.testing.assert_allclose(ours.sigma_points(x, P), ref.sigma_points(x, P), rtol=1e-10, atol=1e-10)


def test_unscented_transform_with_angle_residual():
    """A circular mean/residual keeps a cloud straddling ±π centred at π, not at 0."""
    pts = MerweScaledSigmaPoints(1, alpha=1.0, beta=0.0, kappa=2.0)
    sig = pts.sigma_points(np.array([np.pi - 0.05]), np.array([[0.01]]))
    sig = (sig + np.pi) % (2 * np.pi) - np.pi  # wrapped: some points near -π

    def mean_fn(s, w):
        return np.array([np.arctan2(w @ np.sin(s[:, 0]), w @ np.cos(s[:, 0]))])

    def resid(a, b):
        return (a - b + np.pi) % (2 * np.pi) - np.pi

    xm, Pm = unscented_transform(sig, pts.Wm, pts.Wc, mean_fn=mean_fn, residual_fn=resid)
    assert abs(resid(xm[None], np.array([np.pi - 0.05]))[0, 0]) < 1e-3
    assert np.isclose(Pm[0, 0], 0.01, rtol=1e-2)


def _cv_model(dt=0.1):
    F = np.array([[1, dt, 0, 0], [0, 1, 0, 0], [0, 0, 1, dt], [0, 0, 0, 1.0]])
    H = np.array([[1.0, 0, 0, 0], [0, 0, 1.0, 0]])
    G = np.array([[0.5 * dt**2, 0], [dt, 0], [0, 0.5 * dt**2], [0, dt]])
    return F, H, G


def test_additive_ukf_equals_filterpy_ukf_and_kalman_filter():
    rng = np.random.default_rng(1)
    F, H, G = _cv_model()
    Q = G @ np.diag([4.0, 9.0]) @ G.T
    R = np.diag([0.3, 0.5])
    x0 = np.array([0.0, 1.0, 0.0, -1.0])
    P0 = np.diag([1.0, 2.0, 1.0, 2.0])

    kf = KalmanFilter(4, 2)
    kf.x, kf.P, kf.F, kf.H, kf.Q, kf.R = x0.copy(), P0.copy(), F, H, Q, R
    fp = UnscentedKalmanFilter(4, 2, 0.1, hx=lambda x: H @ x, fx=lambda x, dt: F @ x,
                               points=FpPoints(4, alpha=0.5, beta=2.0, kappa=-1.0))
    fp.x, fp.P, fp.Q, fp.R = x0.copy(), P0.copy(), Q, R
    ours = AugmentedUKF(4, 0, lambda sx, sw, dt: sx @ F.T,
                        points=MerweScaledSigmaPoints(4, alpha=0.5, beta=2.0, kappa=-1.0))
    ours.x, ours.P, ours.Q, ours.R = x0.copy(), P0.copy(), Q, R
    for _ in range(30):
        z = rng.normal(size=2) * 3
        kf.predict(); kf.update(z)
        fp.predict(); fp.update(z)
        ours.predict(0.1)
        ours.update(z, hx=lambda s: s @ H.T)
        np.testing.assert_allclose(ours.x, fp.x, rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(ours.P, fp.P, rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(ours.x, kf.x, rtol=1e-8, atol=1e-8)
        np.testing.assert_allclose(ours.P, kf.P, rtol=1e-8, atol=1e-8)
        expected_nis = float(kf.y @ np.linalg.solve(kf.S, kf.y))
        assert np.isclose(ours.nis, expected_nis, rtol=1e-7)


def test_augmented_noise_equals_kalman_filter_with_mapped_q():
    """x' = F x + G w with w ~ N(0, Qa) drawn as augmented sigma points = KF with Q = G Qa Gᵀ."""
    rng = np.random.default_rng(2)
    F, H, G = _cv_model()
    Qa = np.diag([4.0, 9.0])
    R = np.diag([0.3, 0.5])
    kf = KalmanFilter(4, 2)
    kf.x, kf.P, kf.F, kf.H, kf.Q, kf.R = np.zeros(4), np.eye(4), F, H, G @ Qa @ G.T, R
    ours = AugmentedUKF(4, 2, lambda sx, sw, dt: sx @ F.T + sw @ G.T,
                        points=MerweScaledSigmaPoints(6, alpha=0.7, beta=2.0, kappa=0.0))
    ours.x, ours.P, ours.Qa = np.zeros(4), np.eye(4), Qa
    for k in range(25):
        z = rng.normal(size=2)
        kf.predict(); ours.predict(0.1)
        np.testing.assert_allclose(ours.P, kf.P, rtol=1e-8, atol=1e-10)
        if k % 5 == 4:  # some frames have no measurement: the prediction stands
            ours.update(np.zeros(0), np.zeros((ours.sigmas_f.shape[0], 0)))
            continue
        kf.update(z)
        ours.update(z, hx=lambda s: s @ H.T, R=R)
        np.testing.assert_allclose(ours.x, kf.x, rtol=1e-8, atol=1e-10)
        np.testing.assert_allclose(ours.P, kf.P, rtol=1e-8, atol=1e-10)


def test_update_on_subset_of_precomputed_measurement_columns():
    """Updating with two of four precomputed columns equals a filter whose hx gives those two."""
    F, H, G = _cv_model()
    H4 = np.vstack([H, [[0, 1.0, 0, 0], [0, 0, 0, 1.0]]])
    a = AugmentedUKF(4, 0, lambda sx, sw, dt: sx @ F.T, points=MerweScaledSigmaPoints(4, 0.5, 2.0, 0.0))
    b = AugmentedUKF(4, 0, lambda sx, sw, dt: sx @ F.T, points=MerweScaledSigmaPoints(4, 0.5, 2.0, 0.0))
    for f in (a, b):
        f.x, f.P, f.Q = np.ones(4), np.eye(4), 0.01 * np.eye(4)
        f.predict(0.1)
    z_all = np.array([1.1, 0.9, 1.3, 0.7])
    cols = np.array([0, 3])
    a.update(z_all[cols], (a.sigmas_f @ H4.T)[:, cols], R=0.2 * np.eye(2))
    b.update(z_all[cols], hx=lambda s: s @ H4[cols].T, R=0.2 * np.eye(2))
    np.testing.assert_allclose(a.x, b.x, atol=1e-12)
    np.testing.assert_allclose(a.P, b.P, atol=1e-12)


def test_predict_record_cross_covariance_linear():
    F, _, _ = _cv_model()
    f = AugmentedUKF(4, 0, lambda sx, sw, dt: sx @ F.T, points=MerweScaledSigmaPoints(4, 0.5, 2.0, 0.0))
    P0 = np.diag([1.0, 2.0, 3.0, 4.0])
    f.P = P0.copy()
    f.predict(0.1, keep_record=True)
    np.testing.assert_allclose(f.last_predict.C, P0 @ F.T, atol=1e-10)


def test_psd_sqrt_repairs_slightly_indefinite_and_rejects_nan():
    P = np.array([[1.0, 1.0], [1.0, 1.0 - 1e-14]])
    L = psd_sqrt(P)
    np.testing.assert_allclose(L @ L.T, P, atol=1e-6)
    with pytest.raises(FilterNumericalError):
        psd_sqrt(np.array([[np.nan, 0.0], [0.0, 1.0]]))


def test_constraint_applied_to_redrawn_points_and_means_without_drift():
    f = AugmentedUKF(1, 0, lambda sx, sw, dt: sx, points=MerweScaledSigmaPoints(1, 1.0, 0.0, 2.0),
                     state_constraint=lambda s: np.clip(s, -1.0, 1.0))
    f.x, f.P = np.array([0.9]), np.array([[1.0]])
    for _ in range(5):
        f.predict(1.0)
    assert f.sigmas_f.max() <= 1.0
    assert f.x[0] == 0.9  # no measurement: a wide cloud next to the limit does not move the mean
    f.update(np.array([5.0]), hx=lambda s: s, R=np.array([[1e-6]]))
    assert f.x[0] == 1.0


def test_rts_smoother_equals_filterpy_on_linear_model():
    from handtrack.filter.smoother import rts_smooth

    rng = np.random.default_rng(5)
    F, H, G = _cv_model()
    Q = G @ np.diag([4.0, 9.0]) @ G.T
    R = np.diag([0.3, 0.5])
    kf = KalmanFilter(4, 2)
    kf.x, kf.P, kf.F, kf.H, kf.Q, kf.R = np.zeros(4), np.eye(4), F, H, Q, R
    ours = AugmentedUKF(4, 0, lambda sx, sw, dt: sx @ F.T, points=MerweScaledSigmaPoints(4, 0.5, 2.0, 0.0))
    ours.x, ours.P, ours.Q, ours.R = np.zeros(4), np.eye(4), Q, R
    zs = rng.normal(size=(30, 2))
    xf, Pf, recs = [], [], []
    kx, kP = [], []
    for z in zs:
        kf.predict(); kf.update(z)
        kx.append(kf.x.copy()); kP.append(kf.P.copy())
        ours.predict(0.1, keep_record=True)
        ours.update(z, hx=lambda s: s @ H.T)
        xf.append(ours.x.copy()); Pf.append(ours.P.copy()); recs.append(ours.last_predict)
    xs_ref, Ps_ref, _, _ = kf.rts_smoother(np.array(kx), np.array(kP))
    xs, Ps = rts_smooth(np.array(xf), np.array(Pf), recs, [True] + [False] * 29)
    np.testing.assert_allclose(xs, xs_ref, rtol=1e-7, atol=1e-9)
    np.testing.assert_allclose(Ps, Ps_ref, rtol=1e-7, atol=1e-9)
    # a segment boundary leaves the frame before it at its filtered value
    xs2, _ = rts_smooth(np.array(xf), np.array(Pf), recs, [True] + [False] * 14 + [True] + [False] * 14)
    np.testing.assert_allclose(xs2[14], xf[14])
    np.testing.assert_allclose(xs2[15:], xs_ref[15:], rtol=1e-7, atol=1e-9)


def test_gain_matches_kalman_filter():
    F, H, G = _cv_model()
    R = np.diag([0.3, 0.5])
    kf = KalmanFilter(4, 2)
    kf.x, kf.P, kf.F, kf.H, kf.Q, kf.R = np.zeros(4), np.eye(4), F, H, 0.01 * np.eye(4), R
    ours = AugmentedUKF(4, 0, lambda sx, sw, dt: sx @ F.T, points=MerweScaledSigmaPoints(4, 0.5, 2.0, 0.0))
    ours.x, ours.P, ours.Q, ours.R = np.zeros(4), np.eye(4), 0.01 * np.eye(4), R
    assert ours.K.shape == (4, 0)
    kf.predict(); kf.update(np.array([1.0, 2.0]))
    ours.predict(0.1); ours.update(np.array([1.0, 2.0]), hx=lambda s: s @ H.T)
    np.testing.assert_allclose(ours.K, kf.K, atol=1e-10)
