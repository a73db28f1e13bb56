"""Inverse kinematics: exact recovery, degenerate joints, noise, missing markers, calibration frame."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from handtrack.model.conventions import CHAIN_MARKERS, JOINT_INDEX, MARKER_INDEX, N_JOINTS
from handtrack.model.geometry import HandGeometry, RigidTransform
from handtrack.model.ik import IKError, joint_sensitivity_mm_per_rad, solve_ik
from handtrack.model.kinematics import (
    JOINT_LIMITS_DEG, NAMED_POSES_DEG, joint_limits_deg, markers_in_camera, markers_in_w0,
    named_pose_deg, synthetic_calibration_points,
)
from handtrack.model.rotations import euler_zyx_to_matrix, so3_exp, wrap_angle

OBSERVABLE_MM_PER_RAD = 2.0     # joints seen less than this are not required to be recovered


def camera_above(rng: np.random.Generator) -> RigidTransform:
    R = so3_exp(rng.normal(size=3) * 1.5)
    return RigidTransform(R, -R @ np.array([rng.uniform(40, 120), rng.uniform(-40, 40), 650.0]))


def random_case(rng: np.random.Generator, handedness: str = "right", scale: float = 1.0):
    geometry = HandGeometry.from_points_w0(synthetic_calibration_points(scale, handedness), handedness)
    lim = np.deg2rad(joint_limits_deg(handedness))
    theta = rng.uniform(lim[:, 0], lim[:, 1])
    T = rng.normal(scale=40.0, size=3)
    euler = np.array([rng.uniform(-0.5, 0.5), rng.uniform(-np.pi / 2, np.pi / 2), rng.uniform(-1.5, 1.5)])
    g = camera_above(rng)
    y = markers_in_camera(geometry, g, theta[None], T[None], euler[None])[0]
    return geometry, g, theta, T, euler, y


def angle_error_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.rad2deg(np.abs(wrap_angle(a - b)))


@settings(deadline=None, max_examples=30)
@given(seed=st.integers(0, 2**32 - 1), handedness=st.sampled_from(["right", "left"]),
       scale=st.floats(0.75, 1.3))
def test_recovers_random_pose_from_exact_markers(seed, handedness, scale):
    rng = np.random.default_rng(seed)
    geometry, g, theta, T, euler, y = random_case(rng, handedness, scale)
    res = solve_ik(geometry, g, y)
    assert res.rms_mm < 1e-6
    seen = joint_sensitivity_mm_per_rad(geometry, theta) > OBSERVABLE_MM_PER_RAD
    assert seen.sum() >= 15
    err = angle_error_deg(res.theta_rad, theta)
    assert np.all(err[seen] < 0.1), err
    np.testing.assert_allclose(res.T_mm, T, atol=1e-4)
    np.testing.assert_allclose(euler_zyx_to_matrix(res.euler_rad), euler_zyx_to_matrix(euler), atol=1e-7)
    assert res.theta_rad.shape == (17,) and res.euler_rad.shape == (3,) and res.T_mm.shape == (3,)


@pytest.mark.parametrize("handedness", ["right", "left"])
def test_calibration_frame_without_wrist(handedness):
    """The synthetic calibration hand (MCPs off the palm plane, fingers tilted against x0) is fitted exactly."""
    p_w0 = synthetic_calibration_points(handedness=handedness)
    g = camera_above(np.random.default_rng(7))
    geometry, g_est = HandGeometry.from_points(g.apply(p_w0), handedness)
    res = solve_ik(geometry, g_est, g.apply(p_w0), solve_wrist=False)
    assert res.rms_mm < 1e-6
    np.testing.assert_allclose(np.rad2deg(res.theta_rad), named_pose_deg("calibration", handedness), atol=1e-6)
    np.testing.assert_allclose(res.T_mm, 0.0)
    np.testing.assert_allclose(res.euler_rad, 0.0)
    tm_abd = np.rad2deg(res.theta_rad[JOINT_INDEX["thumb_tm_abd"]])
    assert (tm_abd < -10) if handedness == "right" else (tm_abd > 10)     # adducted thumb, docs/conventions.md#hand-model


def test_calibration_frame_with_noisy_points_fits_what_it_can():
    rng = np.random.default_rng(3)
    p_w0 = synthetic_calibration_points()
    g = camera_above(rng)
    sigma = 0.5
    noisy = g.apply(p_w0) + rng.normal(scale=sigma, size=(21, 3))
    geometry, g_est = HandGeometry.from_points(noisy)
    res = solve_ik(geometry, g_est, noisy, solve_wrist=False)
    # Link lengths and palm come from the same points, so only directions are off: rms below σ√3.
    assert 0.0 < res.rms_mm < sigma * np.sqrt(3)
    # The thumb's x0 rests on the short WRIST→THUMB_TM vector (≈ 40 mm): ≈ 1.4° of tm_abd per mm there.
    assert np.max(angle_error_deg(res.theta_rad, np.deg2rad(NAMED_POSES_DEG["calibration"]))) < 8.0


def test_unobservable_abduction_keeps_start_but_fits_markers():
    """MCP flexed 90° with a straight PIP: the finger points along the abduction axis (degenerate)."""
    geometry = HandGeometry.from_points_w0(synthetic_calibration_points())
    theta = np.deg2rad(NAMED_POSES_DEG["calibration"]).copy()
    i_abd, i_mcp, i_pip = (JOINT_INDEX[n] for n in ("index_mcp_abd", "index_mcp_flex", "index_pip_flex"))
    theta[[i_abd, i_mcp, i_pip]] = np.deg2rad([10.0, 90.0, 0.0])
    s = joint_sensitivity_mm_per_rad(geometry, theta)
    assert s[i_abd] < 0.01 and s[i_mcp] > 10
    g = camera_above(np.random.default_rng(1))
    y = markers_in_camera(geometry, g, theta[None], np.zeros((1, 3)), np.zeros((1, 3)))[0]
    theta0 = theta.copy()
    theta0[i_abd] = np.deg2rad(-3.0)
    res = solve_ik(geometry, g, y, theta0_rad=theta0)
    assert res.rms_mm < 1e-6
    # The markers pin everything except the abduction, which stays near its start value.
    assert angle_error_deg(res.theta_rad[i_mcp], theta[i_mcp]) < 0.1
    assert angle_error_deg(res.theta_rad[i_pip], theta[i_pip]) < 0.1


def test_thumb_degenerate_cases_documented():
    geometry = HandGeometry.from_points_w0(synthetic_calibration_points())
    straight = joint_sensitivity_mm_per_rad(geometry, np.zeros(N_JOINTS))
    assert np.all(straight > 10)          # a straight thumb is fully observable from 3D markers
    theta = np.zeros(N_JOINTS)
    theta[JOINT_INDEX["thumb_mcp_flex"]] = np.pi / 2
    assert joint_sensitivity_mm_per_rad(geometry, theta)[JOINT_INDEX["thumb_mcp_abd"]] < 0.01
    theta = np.zeros(N_JOINTS)
    theta[JOINT_INDEX["thumb_tm_flex"]] = np.pi / 2
    assert joint_sensitivity_mm_per_rad(geometry, theta)[JOINT_INDEX["thumb_tm_abd"]] < 0.01


def test_degrades_gracefully_with_noise():
    rng = np.random.default_rng(11)
    cases = [random_case(rng) for _ in range(12)]
    errors, rms = {}, {}
    for sigma in (0.25, 1.0, 3.0):
        e, r = [], []
        for geometry, g, theta, T, euler, y in cases:
            res = solve_ik(geometry, g, y + rng.normal(scale=sigma, size=y.shape))
            seen = joint_sensitivity_mm_per_rad(geometry, theta) > 10.0
            e.append(angle_error_deg(res.theta_rad, theta)[seen])
            r.append(res.rms_mm)
        errors[sigma] = float(np.sqrt(np.mean(np.concatenate(e) ** 2)))
        rms[sigma] = float(np.median(r))
    assert errors[0.25] < errors[1.0] < errors[3.0]
    assert errors[1.0] < 5.0 and errors[3.0] < 15.0
    for sigma, value in rms.items():
        # Residual of a 23-parameter fit to 63 noisy coordinates: ≈ σ √3 √(40/63).
        assert 0.6 * sigma < value < 1.6 * sigma


def test_missing_markers():
    rng = np.random.default_rng(5)
    geometry, g, theta, T, euler, y = random_case(rng)
    y = y.copy()
    y[MARKER_INDEX["INDEX_TIP"]] = np.nan
    y[list(CHAIN_MARKERS["ring"][1:])] = np.nan          # whole ring finger unseen
    y[MARKER_INDEX["LITTLE_MCP"]] = np.nan               # a palm marker missing
    theta0 = np.deg2rad(NAMED_POSES_DEG["calibration"])
    res = solve_ik(geometry, g, y, theta0_rad=theta0)
    assert res.rms_mm < 1e-6
    ring = [JOINT_INDEX[n] for n in ("ring_mcp_abd", "ring_mcp_flex", "ring_pip_flex")]
    np.testing.assert_allclose(res.theta_rad[ring], theta0[ring], atol=1e-6)   # unseen: keep the start
    observed = np.all(np.isfinite(y), axis=1)
    seen = joint_sensitivity_mm_per_rad(geometry, theta, observed=observed) > OBSERVABLE_MM_PER_RAD
    assert not seen[ring].any()
    assert np.all(angle_error_deg(res.theta_rad, theta)[seen] < 0.1)


def test_theta0_is_used_when_it_fits_better():
    rng = np.random.default_rng(8)
    geometry, g, theta, T, euler, y = random_case(rng)
    res = solve_ik(geometry, g, y, theta0_rad=theta + 0.01, T0_mm=T, euler0_rad=euler)
    seen = joint_sensitivity_mm_per_rad(geometry, theta) > OBSERVABLE_MM_PER_RAD
    assert np.all(angle_error_deg(res.theta_rad, theta)[seen] < 0.1)


def test_fixed_wrist_does_not_move_the_wrist():
    rng = np.random.default_rng(9)
    geometry, g, theta, T, euler, y = random_case(rng)
    res = solve_ik(geometry, g, y, solve_wrist=False)
    np.testing.assert_allclose(res.T_mm, 0.0)
    np.testing.assert_allclose(res.euler_rad, 0.0)
    assert res.rms_mm > 1.0               # the palm moved, a fixed wrist cannot fit it


def test_errors():
    geometry = HandGeometry.from_points_w0(synthetic_calibration_points())
    g = RigidTransform.identity()
    with pytest.raises(IKError, match=r"\(21, 3\)"):
        solve_ik(geometry, g, np.zeros((20, 3)))
    y = np.full((21, 3), np.nan)
    y[:2] = 1.0
    with pytest.raises(IKError, match="only 2 of 21"):
        solve_ik(geometry, g, y)
    with pytest.raises(IKError, match="theta0_rad"):
        solve_ik(geometry, g, markers_in_w0(geometry, np.zeros(17))[0] + [0, 0, 500], theta0_rad=np.zeros(3))


def test_named_poses_round_trip_through_ik():
    geometry = HandGeometry.from_points_w0(synthetic_calibration_points())
    g = camera_above(np.random.default_rng(4))
    for name in NAMED_POSES_DEG:
        theta = np.deg2rad(NAMED_POSES_DEG[name])
        y = g.apply(markers_in_w0(geometry, theta)[0])
        res = solve_ik(geometry, g, y, solve_wrist=False)
        seen = joint_sensitivity_mm_per_rad(geometry, theta, solve_wrist=False) > OBSERVABLE_MM_PER_RAD
        assert np.all(angle_error_deg(res.theta_rad, theta)[seen] < 0.1), name
    assert JOINT_LIMITS_DEG.shape == (17, 2)


@settings(deadline=None, max_examples=30)
@given(seed=st.integers(0, 2**32 - 1))
def test_canonical_branch_keeps_markers_and_abduction_within_90(seed):
    from handtrack.model.ik import canonical_branch
    rng = np.random.default_rng(seed)
    geometry = HandGeometry.from_points_w0(synthetic_calibration_points())
    theta = rng.uniform(-np.pi, np.pi, size=(8, N_JOINTS))
    canon = canonical_branch(theta)
    np.testing.assert_allclose(markers_in_w0(geometry, canon), markers_in_w0(geometry, theta), atol=1e-9)
    abd = [i for i, n in enumerate(JOINT_INDEX) if n.endswith("_abd")]
    assert np.all(np.abs(canon[:, abd]) <= np.pi / 2 + 1e-12)
    inside = rng.uniform(np.deg2rad(JOINT_LIMITS_DEG[:, 0]), np.deg2rad(JOINT_LIMITS_DEG[:, 1]))
    np.testing.assert_allclose(canonical_branch(inside), inside)     # physiological poses are untouched
