"""The hand filter: process model, Euler handling, limits, measurement model, depth.

The clips come from ``make_fk_clip`` (tests/fixtures/fk_clips.py): measurements straight
from the forward kinematics, no renderer.
"""

from __future__ import annotations

import numpy as np
import pytest

from handtrack.model.conventions import JOINT_INDEX, SLICE_EULER, SLICE_T, SLICE_THETA, SLICE_V
from handtrack.model.geometry import HandGeometry
from handtrack.filter.hand_filter import (HandFilter, HandFilterConfig, ProcessNoise, SigmaPointConfig, depth_sigma_mm,
                                          state_mean)
from handtrack.model.camera import sample_depth
from handtrack.model.kinematics import joint_limits_deg, markers_in_camera, named_pose_deg
from handtrack.model.camera import project
from handtrack.model.rotations import euler_zyx_to_matrix, matrix_to_euler_zyx, so3_exp

from fixtures.fk_clips import hand_setup, make_fk_clip




def _filter(**cfg) -> HandFilter:
    geometry, g, intr = hand_setup()
    return HandFilter(geometry, g, intr, initial_angles_rad=np.deg2rad(named_pose_deg("calibration")),
                      config=HandFilterConfig(**cfg))


def test_process_model_without_noise_is_constant_velocity():
    f = _filter()
    rng = np.random.default_rng(0)
    sx = np.tile(f.x, (5, 1)) + rng.normal(scale=0.1, size=(5, 26))
    sx[:, SLICE_V] = rng.normal(scale=100, size=(5, 3))
    out = f._fx(sx, np.zeros((5, 3)), 0.05)
    np.testing.assert_allclose(out[:, SLICE_T], sx[:, SLICE_T] + 0.05 * sx[:, SLICE_V])
    np.testing.assert_allclose(out[:, SLICE_V], sx[:, SLICE_V])
    np.testing.assert_allclose(out[:, SLICE_EULER], sx[:, SLICE_EULER], atol=1e-12)
    np.testing.assert_allclose(out[:, SLICE_THETA], sx[:, SLICE_THETA])


def test_rotation_noise_right_multiplies_on_so3():
    f = _filter()
    rng = np.random.default_rng(1)
    sx = np.tile(f.x, (4, 1))
    sx[:, SLICE_EULER] = rng.uniform(-1, 1, size=(4, 3))
    w = rng.normal(size=(4, 3))
    out = f._fx(sx, w, 0.1)
    R_expected = euler_zyx_to_matrix(sx[:, SLICE_EULER]) @ so3_exp(w * 0.1)
    np.testing.assert_allclose(euler_zyx_to_matrix(out[:, SLICE_EULER]), R_expected, atol=1e-12)


def test_rotation_noise_only_on_some_sigma_points_matches_all_at_once():
    """Points without rotation noise (most of the augmented set) skip exp(0) = I: the same bits as the
    product on every point."""
    f = _filter()
    rng = np.random.default_rng(2)
    sx = np.tile(f.x, (6, 1))
    sx[:, SLICE_EULER] = rng.uniform(-1, 1, size=(6, 3))
    w = np.zeros((6, 3))
    w[[1, 4]] = rng.normal(size=(2, 3))
    out = f._fx(sx, w, 0.1)
    e_expected = matrix_to_euler_zyx(euler_zyx_to_matrix(sx[:, SLICE_EULER]) @ so3_exp(w * 0.1))
    assert np.array_equal(out[:, SLICE_EULER], e_expected)


def test_markers_follow_a_replaced_geometry():
    f = _filter()
    x = f.x[None]
    before = f.markers_camera_mm(x)
    geometry = f.geometry
    f.geometry = HandGeometry(geometry.link_lengths_mm * 1.2, geometry.base_R, geometry.base_T_mm,
                              geometry.handedness)
    after = f.markers_camera_mm(x)
    np.testing.assert_allclose(after, markers_in_camera(f.geometry, f.g_w0c, x[:, SLICE_THETA], x[:, SLICE_T],
                                                        x[:, SLICE_EULER]), atol=1e-12)
    assert np.abs(after - before).max() > 1.0


def test_euler_wrap_keeps_mean_near_pi():
    """aa at π − 0.01 with rotation noise: sigma points straddle ±π; the circular mean stays at ±π."""
    f = _filter()
    x = f.x.copy()
    x[6] = np.pi - 0.01
    f.reset(theta_rad=x[SLICE_THETA], euler_rad=x[SLICE_EULER])
    f.predict(1 / 30)
    assert abs(abs(f.x[6]) - np.pi) < 0.05
    assert np.all(np.abs(f.ukf.sigmas_f[:, [6, 8]]) <= np.pi)
    assert np.sqrt(f.P[6, 6]) < 0.2  # not a 2π-wide spread


def test_state_mean_is_circular_for_aa_ps():
    s = np.zeros((2, 26))
    s[0, 6], s[1, 6] = np.pi - 0.1, -np.pi + 0.1
    m = state_mean(s, np.array([0.5, 0.5]))
    assert abs(abs(m[6]) - np.pi) < 1e-9


def test_fe_kept_away_from_gimbal_lock_and_joints_in_limits():
    f = _filter()
    x = f.x.copy()
    x[7] = np.deg2rad(84.0)
    x[SLICE_THETA] = np.deg2rad(joint_limits_deg()[:, 1])  # every joint at its upper limit
    f.reset(theta_rad=x[SLICE_THETA], euler_rad=x[SLICE_EULER])
    for _ in range(5):
        f.predict(1 / 30)
        f.update(f.predict_measurements(), np.zeros(0, int), np.zeros((0, 2)))
    upper = np.deg2rad(joint_limits_deg()[:, 1] + f.config.limit_margin_deg)
    assert np.all(f.ukf.sigmas_f[:, SLICE_THETA] <= upper + 1e-12)
    assert np.all(f.x[SLICE_THETA] <= upper + 1e-12)
    assert np.all(np.abs(f.ukf.sigmas_f[:, 7]) <= np.deg2rad(85.0) + 1e-12)


def test_predicted_measurements_match_forward_kinematics():
    f = _filter()
    f.ukf.P = f.ukf.P * 1e-12
    f.predict(0.0)
    pm = f.predict_measurements()
    x = f.x
    P3 = markers_in_camera(f.geometry, f.g_w0c, x[None, SLICE_THETA], x[None, SLICE_T], x[None, SLICE_EULER])[0]
    np.testing.assert_allclose(pm.markers.y_px, project(P3, f.intrinsics), atol=1e-6)
    np.testing.assert_allclose(pm.z_pred_mm, P3[:, 2], atol=1e-6)
    np.testing.assert_allclose(pm.markers.S_px2, np.tile(np.eye(2) * 1.5**2, (21, 1, 1)), atol=1e-6)
    assert pm.uv_px.shape == (f.ukf.sigmas_f.shape[0], 21, 2)


@pytest.mark.parametrize("use_depth", [False, True])
def test_static_hand_converges_from_wrong_start(use_depth):
    """Truth: index flexed 25/30°, wrist shifted 8 mm; start from the calibration pose."""
    geometry, g, intr = hand_setup()
    theta = np.deg2rad(named_pose_deg("calibration"))
    theta[JOINT_INDEX["index_mcp_flex"]] = np.deg2rad(25.0)
    theta[JOINT_INDEX["index_pip_flex"]] = np.deg2rad(30.0)
    T = np.array([8.0, -5.0, 4.0])
    P3 = markers_in_camera(geometry, g, theta[None], T[None], np.zeros((1, 3)))[0]
    uv = project(P3, intr)
    f = _filter(use_depth=use_depth)
    f.reset(P=f.initial_covariance(scale=4.0))
    for _ in range(30):
        f.predict(1 / 30)
        f.update(f.predict_measurements(), np.arange(21), uv, P3[:, 2] if use_depth else None)
    err = np.rad2deg(np.abs(f.x[SLICE_THETA] - theta))
    # 2D-only: small flexions are nearly unobservable from above (projected length ∝ cos θ),
    # and trade off against the hand's distance; depth makes them observable.
    assert err.max() < (2.0 if use_depth else 15.0), err
    assert np.linalg.norm(f.x[SLICE_T] - T) < (2.0 if use_depth else 10.0)


def test_depth_readings_far_from_prediction_are_rejected():
    f = _filter(use_depth=True)
    f.predict(1 / 30)
    pm = f.predict_measurements()
    bad = pm.z_pred_mm + 150.0  # table behind the hand
    info = f.update(pm, np.arange(21), pm.markers.y_px, bad)
    assert info.n_depth == 0 and info.n_2d == 21


def test_sample_depth_holes_edges_and_median():
    D = np.zeros((40, 40), np.uint16)
    D[5:15, 5:15] = 600
    D[7, 7] = 620
    D[20:30, 20:25] = 500
    D[20:30, 25:30] = 700   # a depth edge at column 25
    uv = np.array([[8.0, 8.0], [35.0, 35.0], [25.0, 25.0], [0.0, 0.0], [-10.0, 5.0]])
    z = sample_depth(D, uv, window_px=2, edge_mm=25.0)
    assert z[0] == 600.0
    assert np.isnan(z[1])  # hole
    assert np.isnan(z[2])  # edge
    assert np.isnan(z[3]) and np.isnan(z[4])  # window mostly outside the image / no reading
    assert sample_depth(D, np.zeros((0, 2))).shape == (0,)


def test_depth_noise_grows_quadratically():
    cfg = HandFilterConfig()
    s = depth_sigma_mm(np.array([500.0, 1000.0, 2000.0]), cfg)
    assert np.all(np.diff(s) > 0)
    np.testing.assert_allclose(s - cfg.depth.sigma0_mm, cfg.depth.sigma_k_per_mm * np.array([500.0, 1000.0, 2000.0])**2)


def test_augment_all_matches_rotation_only_on_a_clip():
    clip = make_fk_clip(20, amount=0.4, with_depth=False)
    out = {}
    for aug in ("rotation", "all"):
        f = HandFilter(clip.geometry, clip.g_w0c, clip.intrinsics, initial_angles_rad=clip.initial_angles_rad,
                       config=HandFilterConfig(sigma_points=SigmaPointConfig(augment=aug), use_depth=False))
        assert f.ukf.sigmas_f.shape[1] == 26
        for k in range(20):
            f.predict(1 / 30 if k else 0.0)
            lab = clip.labels[k]
            f.update(f.predict_measurements(), lab - 1, clip.measurements[k])
        out[aug] = f.x.copy()
    assert np.rad2deg(np.abs(out["all"][SLICE_THETA] - out["rotation"][SLICE_THETA])).max() < 1.5


@pytest.mark.parametrize("rho1,rho2", [(0.0, 0.0), (0.5, 0.3), (0.9, 0.8)])
def test_joint_noise_correlation_is_a_valid_correlation(rho1, rho2):
    C = HandFilterConfig(noise=ProcessNoise(rho_mcp_pip=rho1, rho_fingers=rho2)).theta_noise_correlation()
    np.testing.assert_allclose(C, C.T)
    np.testing.assert_allclose(np.diag(C), 1.0)
    assert np.linalg.eigvalsh(C).min() > -1e-12
    j = JOINT_INDEX
    assert C[j["index_mcp_flex"], j["index_pip_flex"]] == rho1
    assert np.isclose(C[j["index_mcp_flex"], j["middle_mcp_flex"]], rho2)
    assert C[j["index_mcp_abd"], j["index_mcp_flex"]] == 0.0


def test_coupled_noise_moves_an_unobserved_pip_with_its_mcp():
    """The index flexes (MCP 35°, PIP 45°) and its DIP and TIP markers disappear: the PIP angle
    is unobservable. With coupled noise it follows the observed MCP towards the truth; without,
    it stays at the calibration pose."""
    geometry, g, intr = hand_setup()
    theta = np.deg2rad(named_pose_deg("calibration"))
    theta[JOINT_INDEX["index_mcp_flex"]] = np.deg2rad(35.0)
    theta[JOINT_INDEX["index_pip_flex"]] = np.deg2rad(45.0)
    P3 = markers_in_camera(geometry, g, theta[None], np.zeros((1, 3)), np.zeros((1, 3)))[0]
    seen = np.array([i for i in range(21) if i not in (7, 8)])
    pip = {}
    for rho in (0.0, 0.6):
        f = _filter(noise=ProcessNoise(rho_mcp_pip=rho, rho_fingers=0.0))
        for _ in range(10):
            f.predict(1 / 30)
            f.update(f.predict_measurements(), seen, project(P3, intr)[seen], P3[seen, 2])
        pip[rho] = np.rad2deg(f.x[9 + JOINT_INDEX["index_pip_flex"]])
    assert abs(pip[0.6] - 45.0) < abs(pip[0.0] - 45.0) - 3.0


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_sample_depth_same_inside_and_at_the_border(seed):
    """The interior shortcut and the clipped border path agree: padding the image and shifting the
    centroids changes nothing, nor does a float copy of the depth image."""
    rng = np.random.default_rng(seed)
    D = rng.integers(580, 590, size=(48, 64)).astype(np.uint16)
    D[rng.random(D.shape) < 0.3] = 0                      # holes
    D[10:20, 30:40] += 100                                # an edge
    uv = np.vstack([rng.uniform([-3, -3], [66, 50], size=(30, 2)), [[0.0, 0.0], [63.4, 47.4], [31.0, 9.5]]])
    z = sample_depth(D, uv)
    pad = 7
    Dp = np.zeros((48 + 2 * pad, 64 + 2 * pad), np.uint16)
    Dp[pad:-pad, pad:-pad] = D
    inside = np.all((uv >= 2.5) & (uv <= [64 - 3.5, 48 - 3.5]), axis=1)
    np.testing.assert_array_equal(sample_depth(Dp, uv + pad)[inside], z[inside])
    np.testing.assert_array_equal(sample_depth(D.astype(float), uv), z)
    assert np.isfinite(z).any() and np.isnan(z).any()
    middle = uv[inside][:4]
    np.testing.assert_array_equal(sample_depth(D, middle), z[inside][:4])     # all rows valid or not alike


def test_additive_noise_scales_with_dt_squared():
    f = _filter()
    f.predict(1 / 30)
    Qa, Q1 = f.ukf.Qa.copy(), f.ukf.Q.copy()
    f.predict(1 / 15)
    np.testing.assert_array_equal(f.ukf.Qa, Qa)
    np.testing.assert_allclose(f.ukf.Q, 4.0 * Q1, rtol=1e-12)
    cfg = f.config
    np.testing.assert_allclose(np.diag(f.ukf.Q)[SLICE_V], (cfg.noise.accel_mm_s2 / 15) ** 2, rtol=1e-12)
    assert np.all(f.ukf.Q[:3] == 0.0) and np.all(f.ukf.Q[SLICE_EULER] == 0.0)


def test_constrain_clamps_fe_and_theta_and_wraps_aa_ps():
    f = _filter()
    s = np.zeros((4, 26))
    s[:, 6] = [4.0, -4.0, 0.5, np.pi]
    s[:, 7] = [2.0, -2.0, 0.1, 0.0]
    s[:, 8] = [7.0, -0.0, -3.5, 1.0]
    s[:, SLICE_THETA] = np.array([[10.0], [-10.0], [0.0], [0.2]])
    c = f.constrain(s)
    assert np.all((c[:, [6, 8]] > -np.pi) & (c[:, [6, 8]] <= np.pi))
    np.testing.assert_allclose(np.cos(c[:, [6, 8]]), np.cos(s[:, [6, 8]]), atol=1e-12)
    np.testing.assert_array_equal(c[:, 7], np.clip(s[:, 7], -f.fe_max_rad, f.fe_max_rad))
    np.testing.assert_array_equal(c[:, SLICE_THETA], np.clip(s[:, SLICE_THETA], f.theta_min_rad, f.theta_max_rad))
    np.testing.assert_array_equal(c[:, :6], s[:, :6])
    assert s[0, 7] == 2.0                                  # the input is not modified


@pytest.mark.parametrize("augment", ["rotation", "all"])
def test_set_joint_noise_changes_the_joint_random_walk_variance(augment):
    """After set_joint_noise(σ) a predict over dt adds σ_j² dt² to each joint's variance (and the
    correlation structure of the configured noise), whichever way the noise enters the filter."""
    cfg = HandFilterConfig(sigma_points=SigmaPointConfig(augment=augment))
    f_def, f_set = _filter(sigma_points=cfg.sigma_points), _filter(sigma_points=cfg.sigma_points)
    sigma = np.linspace(0.2, 1.5, 17)
    f_set.set_joint_noise(sigma)
    dt = 0.05
    f_def.predict(dt)
    f_set.predict(dt)
    th = SLICE_THETA
    d_var = np.diag(f_set.P[th, th]) - np.diag(f_def.P[th, th])
    np.testing.assert_allclose(d_var, (sigma ** 2 - cfg.theta_sigma_rad_s() ** 2) * dt ** 2, rtol=1e-6, atol=1e-12)
    C = cfg.theta_noise_correlation()
    d_cov = f_set.P[th, th] - f_def.P[th, th]
    expected = (C * np.outer(sigma, sigma) - C * np.outer(*[cfg.theta_sigma_rad_s()] * 2)) * dt ** 2
    np.testing.assert_allclose(d_cov, expected, rtol=1e-6, atol=1e-12)


def test_snapshot_and_restore_bring_back_state_and_sigma_points():
    """A correction undone by ``restore`` leaves the filter as it was: mean, covariance and the
    sigma points the next update uses; the snapshot itself is not changed by what follows."""
    clip = make_fk_clip(2, amount=0.3)
    f = HandFilter(clip.geometry, clip.g_w0c, clip.intrinsics, initial_angles_rad=clip.initial_angles_rad)
    f.predict(1 / 30)
    pm = f.predict_measurements()
    snap = f.snapshot()
    x0, P0, sig0 = f.x.copy(), f.P.copy(), f.ukf.sigmas_f.copy()
    idx = np.arange(21)
    f.update(pm, idx, clip.measurements[1][:21] + 5.0)
    f.ukf.redraw_sigma_points()
    assert not np.allclose(f.x, x0)
    f.restore(snap)
    np.testing.assert_array_equal(f.x, x0)
    np.testing.assert_array_equal(f.P, P0)
    np.testing.assert_array_equal(f.ukf.sigmas_f, sig0)
    f.ukf.x[SLICE_V] *= 0.5                     # in-place edits after a restore do not reach the snapshot
    np.testing.assert_array_equal(snap.x, x0)
    with pytest.raises(AttributeError):
        snap.x = x0                             # frozen record


def test_set_state_constrains_the_mean():
    clip = make_fk_clip(1)
    f = HandFilter(clip.geometry, clip.g_w0c, clip.intrinsics, initial_angles_rad=clip.initial_angles_rad)
    x = f.x.copy()
    x[SLICE_THETA] = 10.0                        # far beyond every joint limit
    P2 = f.P * 2.0
    f.set_state(x, P2)
    assert np.all(f.x[SLICE_THETA] <= f.theta_max_rad + 1e-12) and np.all(f.x[SLICE_THETA] < 10.0)
    np.testing.assert_array_equal(f.P, P2)
