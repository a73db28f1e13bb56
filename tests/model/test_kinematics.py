"""Hand geometry, W0 and batched forward kinematics against the contract (docs/conventions.md#wrist-frame-w0, #hand-model)."""

from __future__ import annotations

import json

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from drivers.base import Intrinsics
from handtrack.model.conventions import CHAIN_MARKERS, CHAIN_NAMES, JOINT_INDEX, MARKER_INDEX, N_JOINTS
from handtrack.errors import CalibrationError
from handtrack.model.geometry import HandGeometry, RigidTransform, w0_from_points
from handtrack.model.kinematics import (CHAINS, JOINT_LIMITS_DEG, NAMED_POSES_DEG, TYPICAL_LINK_LENGTHS_MM,
    chain_frames, dip_from_pip, joint_limits_deg, markers_in_camera, markers_in_w0, mirror_angles,
    named_pose_deg, synthetic_calibration_points)
from handtrack.model.camera import project
from handtrack.model.rotations import euler_zyx_to_matrix, so3_exp

# ---- reference: the DH tables of docs/conventions.md#hand-model typed in again, one 4×4 product per row ----------
DEG90 = np.pi / 2
# rows: (link index or None, alpha, joint name, coefficient); markers after these rows (0 = base)
REFERENCE_TABLES = {
    "thumb": ([(None, -DEG90, "thumb_tm_abd", 1.0), (0, +DEG90, "thumb_tm_flex", 1.0),
               (None, -DEG90, "thumb_mcp_abd", 1.0), (1, 0.0, "thumb_mcp_flex", 1.0),
               (2, 0.0, "thumb_ip_flex", 1.0)], (0, 2, 4, 5)),
    **{f: ([(None, -DEG90, f"{f}_mcp_abd", 1.0), (0, 0.0, f"{f}_mcp_flex", 1.0),
            (1, 0.0, f"{f}_pip_flex", 1.0), (2, 0.0, f"{f}_pip_flex", 2.0 / 3.0)], (0, 2, 3, 4))
       for f in ("index", "middle", "ring", "little")},
}


def dh_matrix(theta: float, d: float, a: float, alpha: float) -> np.ndarray:
    """Standard DH: Rz(θ) Tz(d) Tx(a) Rx(α)."""
    ct, st_, ca, sa = np.cos(theta), np.sin(theta), np.cos(alpha), np.sin(alpha)
    Rz = np.array([[ct, -st_, 0, 0], [st_, ct, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1.0]])
    Tz = np.eye(4); Tz[2, 3] = d
    Tx = np.eye(4); Tx[0, 3] = a
    Rx = np.array([[1.0, 0, 0, 0], [0, ca, -sa, 0], [0, sa, ca, 0], [0, 0, 0, 1]])
    return Rz @ Tz @ Tx @ Rx


def reference_markers(geometry: HandGeometry, theta: np.ndarray) -> np.ndarray:
    """(21, 3) markers in W0 by explicit per-row products for one set of 17 angles."""
    out = np.zeros((21, 3))
    for c, name in enumerate(CHAIN_NAMES):
        rows, marker_after = REFERENCE_TABLES[name]
        T = np.eye(4)
        T[:3, :3] = geometry.base_R[c]
        T[:3, 3] = geometry.base_T_mm[c]
        origins = [T[:3, 3].copy()]
        for link, alpha, joint, coef in rows:
            a = 0.0 if link is None else geometry.link_lengths_mm[c, link]
            T = T @ dh_matrix(coef * theta[JOINT_INDEX[joint]], 0.0, a, alpha)
            origins.append(T[:3, 3].copy())
        for m, k in zip(CHAIN_MARKERS[name], marker_after):
            out[m] = origins[k]
    return out


# ---- fixtures -----------------------------------------------------------------------------------
RIGHT = HandGeometry.from_points_w0(synthetic_calibration_points())
LEFT = HandGeometry.from_points_w0(synthetic_calibration_points(handedness="left"), "left")
LIMITS_RAD = np.deg2rad(JOINT_LIMITS_DEG)


def random_theta(rng: np.random.Generator, k: int, margin_deg: float = 0.0) -> np.ndarray:
    lo, hi = LIMITS_RAD[:, 0] + np.deg2rad(margin_deg), LIMITS_RAD[:, 1] - np.deg2rad(margin_deg)
    return rng.uniform(lo, hi, size=(k, N_JOINTS))


def random_rotation(rng: np.random.Generator) -> np.ndarray:
    return so3_exp(rng.normal(size=3) * 1.5)


def camera_pose_above(rng: np.random.Generator, height_mm: float = 600.0) -> RigidTransform:
    """A g_w0c with the camera centre ``height_mm`` above the back of the hand (+Z of W0)."""
    R = random_rotation(rng)
    c_w0 = np.array([rng.uniform(40, 120), rng.uniform(-40, 40), height_mm])
    return RigidTransform(R, -R @ c_w0)


seeds = st.integers(0, 2**32 - 1)


# ---- forward kinematics ---------------------------------------------------------------------------
@settings(deadline=None, max_examples=30)
@given(seed=seeds)
def test_batched_fk_equals_per_row_reference(seed):
    rng = np.random.default_rng(seed)
    theta = rng.uniform(-np.pi, np.pi, size=(7, N_JOINTS))
    for geometry in (RIGHT, LEFT):
        batched = markers_in_w0(geometry, theta)
        assert batched.shape == (7, 21, 3)
        for k in range(7):
            np.testing.assert_allclose(batched[k], reference_markers(geometry, theta[k]), atol=1e-9)


def test_fk_accepts_single_vector_and_large_batch():
    theta = np.deg2rad(NAMED_POSES_DEG["fist"])
    single = markers_in_w0(RIGHT, theta)
    assert single.shape == (1, 21, 3)
    big = markers_in_w0(RIGHT, np.tile(theta, (1000, 1)))
    np.testing.assert_allclose(big, np.broadcast_to(single, big.shape), atol=1e-12)
    with pytest.raises(ValueError, match=r"\(K, 17\)"):
        markers_in_w0(RIGHT, np.zeros((3, 16)))


@pytest.mark.parametrize("geometry", [RIGHT, LEFT], ids=["right", "left"])
def test_zero_angles_every_chain_straight_along_x0(geometry):
    p = markers_in_w0(geometry, np.zeros((1, N_JOINTS)))[0]
    assert np.all(p[MARKER_INDEX["WRIST"]] == 0)
    for c, name in enumerate(CHAIN_NAMES):
        along = np.concatenate([[0.0], np.cumsum(geometry.link_lengths_mm[c])])
        expected = geometry.base_T_mm[c] + along[:, None] * geometry.base_R[c][:, 0]
        np.testing.assert_allclose(p[list(CHAIN_MARKERS[name])], expected, atol=1e-12)


@settings(deadline=None, max_examples=50)
@given(seed=seeds, scale=st.floats(0.6, 1.5))
def test_marker_distances_equal_link_lengths_for_any_angles(seed, scale):
    rng = np.random.default_rng(seed)
    geometry = HandGeometry.from_points_w0(synthetic_calibration_points(scale))
    np.testing.assert_allclose(geometry.link_lengths_mm, TYPICAL_LINK_LENGTHS_MM * scale, rtol=1e-12)
    p = markers_in_w0(geometry, rng.uniform(-2 * np.pi, 2 * np.pi, size=(20, N_JOINTS)))
    for c, name in enumerate(CHAIN_NAMES):
        seg = np.linalg.norm(np.diff(p[:, list(CHAIN_MARKERS[name])], axis=1), axis=-1)
        np.testing.assert_allclose(seg, np.broadcast_to(geometry.link_lengths_mm[c], seg.shape), rtol=1e-12)
    # The palm is rigid: WRIST, THUMB_TM and the MCPs do not move with the joints.
    np.testing.assert_allclose(p[:, [0, 1, 5, 9, 13, 17]],
                               np.broadcast_to(geometry.palm_points_w0(), (20, 6, 3)), atol=1e-12)


def _angle_between(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    cos = np.sum(u * v, axis=-1) / (np.linalg.norm(u, axis=-1) * np.linalg.norm(v, axis=-1))
    return np.arccos(np.clip(cos, -1, 1))


@settings(deadline=None, max_examples=50)
@given(seed=seeds)
def test_dip_is_two_thirds_of_pip(seed):
    rng = np.random.default_rng(seed)
    theta = random_theta(rng, 20)
    p = markers_in_w0(RIGHT, theta)
    for f in ("index", "middle", "ring", "little"):
        mcp, pip, dip, tip = (p[:, m] for m in CHAIN_MARKERS[f])
        pip_angle = theta[:, JOINT_INDEX[f"{f}_pip_flex"]]
        np.testing.assert_allclose(_angle_between(pip - mcp, dip - pip), np.abs(pip_angle), atol=1e-6)
        np.testing.assert_allclose(_angle_between(dip - pip, tip - dip), np.abs(pip_angle) * 2 / 3, atol=1e-6)
    dip_rad = dip_from_pip(theta)
    assert dip_rad.shape == (20, 4)
    np.testing.assert_allclose(dip_rad[:, 1], theta[:, JOINT_INDEX["middle_pip_flex"]] * 2 / 3)


FLEXION_JOINTS = [n for n in JOINT_INDEX if n.endswith("_flex")]


@pytest.mark.parametrize("geometry", [RIGHT, LEFT], ids=["right", "left"])
@settings(deadline=None, max_examples=25)
@given(seed=seeds)
def test_flexion_moves_fingertip_towards_palm_side(geometry, seed):
    """From a straight chain, positive flexion of any one joint lowers the tip along −Z of W0."""
    rng = np.random.default_rng(seed)
    base = np.zeros(N_JOINTS)
    abd = [i for i, n in enumerate(JOINT_INDEX) if n.endswith("_abd")]
    base[abd] = rng.uniform(np.deg2rad(-20), np.deg2rad(20), size=len(abd))
    flex_rad = rng.uniform(np.deg2rad(0.5), np.deg2rad(90))
    thetas = np.tile(base, (len(FLEXION_JOINTS) + 1, 1))
    for k, name in enumerate(FLEXION_JOINTS):
        thetas[k + 1, JOINT_INDEX[name]] = flex_rad
    p = markers_in_w0(geometry, thetas)
    for k, name in enumerate(FLEXION_JOINTS):
        chain = name.split("_")[0]
        tip = CHAIN_MARKERS[chain][3]
        assert p[k + 1, tip, 2] < p[0, tip, 2] - 0.1 * flex_rad, name


@pytest.mark.parametrize("finger", ["index", "middle", "ring", "little"])
def test_abduction_moves_towards_plus_y0_radial_for_right_hand(finger):
    c = CHAIN_NAMES.index(finger)
    theta = np.zeros((2, N_JOINTS))
    theta[1, JOINT_INDEX[f"{finger}_mcp_abd"]] = np.deg2rad(15)
    tip = markers_in_w0(RIGHT, theta)[:, CHAIN_MARKERS[finger][3]]
    y0 = RIGHT.base_R[c][:, 1]
    assert (tip[1] - tip[0]) @ y0 > 10.0
    assert tip[1, 1] > tip[0, 1]            # +Y of W0 is the thumb (radial) side of a right hand
    tip_left = markers_in_w0(LEFT, theta)[:, CHAIN_MARKERS[finger][3]]
    # A left hand's thumb is on −Y, so the same positive abduction (+Y) is ulnar for it.
    assert tip_left[1, 1] > tip_left[0, 1] and LEFT.base_T_mm[0, 1] < 0


@settings(deadline=None, max_examples=20)
@given(seed=seeds)
def test_left_hand_is_mirror_of_right_hand(seed):
    theta = random_theta(np.random.default_rng(seed), 10)
    mirror = np.array([1.0, -1.0, 1.0])
    np.testing.assert_allclose(markers_in_w0(LEFT, mirror_angles(theta)), markers_in_w0(RIGHT, theta) * mirror,
                               atol=1e-9)


def test_chain_frames_are_rotations_and_carry_the_markers():
    R, origins = chain_frames(RIGHT, random_theta(np.random.default_rng(1), 5))
    assert R.shape == (5, 5, 6, 3, 3) and origins.shape == (5, 5, 6, 3)
    np.testing.assert_allclose(R @ np.swapaxes(R, -1, -2), np.broadcast_to(np.eye(3), R.shape), atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-12)


# ---- camera and projection ------------------------------------------------------------------------
@settings(deadline=None, max_examples=20)
@given(seed=seeds)
def test_markers_in_camera_composes_wrist_pose_and_g_w0c(seed):
    rng = np.random.default_rng(seed)
    g = camera_pose_above(rng)
    theta = random_theta(rng, 6)
    T = rng.normal(scale=50, size=(6, 3))
    euler = rng.uniform(-1, 1, size=(6, 3))
    cam = markers_in_camera(RIGHT, g, theta, T, euler)
    for k in range(6):
        wrist = RigidTransform(euler_zyx_to_matrix(euler[k]), T[k])
        expected = g.compose(wrist).apply(reference_markers(RIGHT, theta[k]))
        np.testing.assert_allclose(cam[k], expected, atol=1e-9)


def test_precomputed_fk_tables_give_the_same_markers():
    """The geometry's FK constants derived once (as HandFilter holds them) change no bit, for K = 1 and K > 1."""
    from handtrack.model.kinematics import _fk_tables
    rng = np.random.default_rng(5)
    g = camera_pose_above(rng)
    for geometry in (RIGHT, LEFT):
        tables = _fk_tables(geometry)
        for K in (1, 7):
            theta = random_theta(rng, K)
            T = rng.normal(scale=50, size=(K, 3))
            euler = rng.uniform(-1, 1, size=(K, 3))
            assert np.array_equal(markers_in_w0(tables, theta), markers_in_w0(geometry, theta))
            assert np.array_equal(markers_in_camera(tables, g, theta, T, euler),
                                  markers_in_camera(geometry, g, theta, T, euler))


def test_project_matches_conventions_pinhole():
    intr = Intrinsics.from_fov(640, 480, np.deg2rad(58.0), np.deg2rad(45.0))
    Z = 700.0
    pts = np.array([[0.0, 0.0, Z],
                     [Z * np.tan(np.deg2rad(29.0)), 0.0, Z],        # right edge of the horizontal FOV
                     [0.0, -Z * np.tan(np.deg2rad(22.5)), Z],       # top edge (y down)
                     [10.0, 20.0, Z],
                     [0.0, 0.0, -5.0]])
    uv = project(pts, intr)
    np.testing.assert_allclose(uv[0], [320.0, 240.0])
    np.testing.assert_allclose(uv[1], [640.0, 240.0])
    np.testing.assert_allclose(uv[2], [320.0, 0.0], atol=1e-9)
    np.testing.assert_allclose(uv[3], [intr.fx * 10 / Z + 320, intr.fy * 20 / Z + 240])
    assert np.all(np.isnan(uv[4]))
    # Batched shapes and the camera matrix agree.
    many = np.random.default_rng(0).uniform([-200, -200, 400], [200, 200, 900], size=(4, 53, 21, 3))
    uv_many = project(many, intr)
    assert uv_many.shape == (4, 53, 21, 2)
    h = many @ intr.matrix.T
    np.testing.assert_allclose(uv_many, h[..., :2] / h[..., 2:], rtol=1e-12)


# ---- geometry and W0 ------------------------------------------------------------------------------
@settings(deadline=None, max_examples=25)
@given(seed=seeds, handedness=st.sampled_from(["right", "left"]), scale=st.floats(0.7, 1.3))
def test_from_points_recovers_geometry_and_g_w0c(seed, handedness, scale):
    rng = np.random.default_rng(seed)
    p_w0 = synthetic_calibration_points(scale, handedness)
    g = camera_pose_above(rng)
    geometry, g_est = HandGeometry.from_points(g.apply(p_w0), handedness)
    np.testing.assert_allclose(g_est.R, g.R, atol=1e-9)
    np.testing.assert_allclose(g_est.T_mm, g.T_mm, atol=1e-9)
    expected = HandGeometry.from_points_w0(p_w0, handedness)
    np.testing.assert_allclose(geometry.link_lengths_mm, expected.link_lengths_mm, atol=1e-9)
    np.testing.assert_allclose(geometry.base_R, expected.base_R, atol=1e-9)
    np.testing.assert_allclose(geometry.base_T_mm, expected.base_T_mm, atol=1e-9)
    assert geometry.handedness == handedness


@settings(deadline=None, max_examples=40)
@given(seed=seeds)
def test_w0_axes_follow_the_contract_for_any_point_cloud(seed):
    rng = np.random.default_rng(seed)
    pts = rng.uniform(-100, 100, size=(21, 3)) + [0, 0, 600]
    g = w0_from_points(pts)
    X, Y, Z = g.R.T
    np.testing.assert_allclose(g.R.T @ g.R, np.eye(3), atol=1e-12)
    np.testing.assert_allclose(np.cross(Z, X), Y, atol=1e-12)
    np.testing.assert_allclose(X, (pts[9] - pts[0]) / np.linalg.norm(pts[9] - pts[0]), atol=1e-12)
    np.testing.assert_allclose(g.T_mm, pts[0])
    palm = pts[[0, 1, 5, 9, 13, 17]]
    n = np.linalg.svd(palm - palm.mean(axis=0))[2][2]
    n = n if n @ (np.zeros(3) - palm.mean(axis=0)) > 0 else -n     # plane normal signed to the camera
    assert Z @ n > 0                                                # ... then made orthogonal to X
    assert abs(np.linalg.det(np.stack([Z, X, n]))) < 1e-9           # Z in span{n, X}


def test_base_frames_follow_the_contract():
    p = synthetic_calibration_points()
    for c, name in enumerate(CHAIN_NAMES):
        R, T = RIGHT.base_R[c], RIGHT.base_T_mm[c]
        np.testing.assert_allclose(T, p[CHAIN_MARKERS[name][0]])
        np.testing.assert_allclose(R[:, 2], [0, 0, 1])
        d = T.copy(); d[2] = 0
        np.testing.assert_allclose(R[:, 0], d / np.linalg.norm(d), atol=1e-12)
        np.testing.assert_allclose(np.linalg.det(R), 1.0)
    # Right hand palm-down: thumb and index on +Y (radial), ring and little on −Y.
    assert RIGHT.base_T_mm[0, 1] > 0 and RIGHT.base_T_mm[1, 1] > 0
    assert RIGHT.base_T_mm[3, 1] < 0 and RIGHT.base_T_mm[4, 1] < 0
    assert LEFT.base_T_mm[0, 1] < 0


def test_geometry_dict_round_trip_and_validation():
    d = json.loads(json.dumps(RIGHT.to_dict()))
    assert set(d) == set(CHAIN_NAMES) and set(d["thumb"]) == {"base_R", "base_T_mm", "link_lengths_mm"}
    back = HandGeometry.from_dict(d, "right")
    np.testing.assert_allclose(back.base_R, RIGHT.base_R)
    np.testing.assert_allclose(back.link_lengths_mm, RIGHT.link_lengths_mm)
    bad = json.loads(json.dumps(d))
    bad["ring"]["link_lengths_mm"] = [40.0, -1.0, 20.0]
    with pytest.raises(CalibrationError, match=r"chains\.ring\.link_lengths_mm"):
        HandGeometry.from_dict(bad)
    bad = json.loads(json.dumps(d))
    bad["index"]["base_R"] = [[1, 0, 0], [0, 1, 0], [0, 0, 2]]
    with pytest.raises(CalibrationError, match=r"chains\.index\.base_R"):
        HandGeometry.from_dict(bad)
    bad = json.loads(json.dumps(d))
    del bad["little"]
    with pytest.raises(CalibrationError, match=r"chains\.little"):
        HandGeometry.from_dict(bad)
    with pytest.raises(CalibrationError, match="handedness"):
        HandGeometry.from_dict(d, "both")
    g = RigidTransform(random_rotation(np.random.default_rng(2)), [1.0, 2.0, 3.0])
    g2 = RigidTransform.from_dict(json.loads(json.dumps(g.to_dict())))
    np.testing.assert_allclose(g2.as_matrix(), g.as_matrix())
    with pytest.raises(CalibrationError, match=r"g_w0c\.T_mm"):
        RigidTransform.from_dict({"R": np.eye(3).tolist(), "T_mm": [1, 2]})


def test_from_points_names_missing_markers():
    p = synthetic_calibration_points() + [0, 0, -600]
    p[MARKER_INDEX["RING_MCP"]] = np.nan
    with pytest.raises(CalibrationError, match="RING_MCP"):
        HandGeometry.from_points(p)
    p = synthetic_calibration_points() + [0, 0, -600]
    p[MARKER_INDEX["INDEX_TIP"]] = np.nan
    with pytest.raises(CalibrationError, match="INDEX_TIP"):
        HandGeometry.from_points(p)


def test_rigid_transform_algebra():
    rng = np.random.default_rng(5)
    a = RigidTransform(random_rotation(rng), rng.normal(size=3))
    b = RigidTransform(random_rotation(rng), rng.normal(size=3))
    pts = rng.normal(size=(4, 7, 3))
    np.testing.assert_allclose(a.compose(b).apply(pts), a.apply(b.apply(pts)), atol=1e-12)
    np.testing.assert_allclose(a.inverse().apply(a.apply(pts)), pts, atol=1e-12)
    np.testing.assert_allclose(a.compose(b).as_matrix(), a.as_matrix() @ b.as_matrix(), atol=1e-12)
    with pytest.raises(Exception):
        a.R[0, 0] = 5.0   # frozen and read-only


# ---- limits and named poses ---------------------------------------------------------------------
def test_named_poses_within_limits_and_mirrored_for_left():
    for name, pose in NAMED_POSES_DEG.items():
        assert pose.shape == (N_JOINTS,)
        assert np.all(pose >= JOINT_LIMITS_DEG[:, 0]) and np.all(pose <= JOINT_LIMITS_DEG[:, 1]), name
        left = named_pose_deg(name, "left")
        lim = joint_limits_deg("left")
        assert np.all(left >= lim[:, 0]) and np.all(left <= lim[:, 1]), name
    assert NAMED_POSES_DEG["calibration"][JOINT_INDEX["thumb_tm_abd"]] < 0
    assert named_pose_deg("calibration", "left")[JOINT_INDEX["thumb_tm_abd"]] > 0
    lim_left = joint_limits_deg("left")
    i = JOINT_INDEX["thumb_tm_abd"]
    assert tuple(lim_left[i]) == (-JOINT_LIMITS_DEG[i, 1], -JOINT_LIMITS_DEG[i, 0])
    j = JOINT_INDEX["index_pip_flex"]
    assert tuple(lim_left[j]) == tuple(JOINT_LIMITS_DEG[j])


def test_fist_tips_lie_below_palm_and_near_it():
    p = markers_in_w0(RIGHT, np.deg2rad(NAMED_POSES_DEG["fist"]))[0]
    for f in ("index", "middle", "ring", "little"):
        mcp, tip = p[CHAIN_MARKERS[f][0]], p[CHAIN_MARKERS[f][3]]
        assert tip[2] < mcp[2] - 10.0
        assert tip[0] < mcp[0]            # curled back towards the wrist


def test_synthetic_hand_is_plausible():
    p = synthetic_calibration_points()
    assert p.shape == (21, 3)
    np.testing.assert_allclose(p[0], 0.0)
    np.testing.assert_allclose(p[MARKER_INDEX["MIDDLE_MCP"], 1:], 0.0, atol=1e-12)   # on W0's X axis
    assert 160 < p[MARKER_INDEX["MIDDLE_TIP"], 0] < 210                               # wrist→tip ≈ 18 cm
    # Thumb adducted: its tip lies radially (+Y) of the index, but closer to it than to the thumb base.
    thumb_tip, index_pip = p[MARKER_INDEX["THUMB_TIP"]], p[MARKER_INDEX["INDEX_PIP"]]
    assert thumb_tip[1] > index_pip[1]
    left = synthetic_calibration_points(handedness="left")
    np.testing.assert_allclose(left, p * [1, -1, 1], atol=1e-9)
    big = synthetic_calibration_points(1.2)
    np.testing.assert_allclose(big, p * 1.2, atol=1e-9)
    with pytest.raises(ValueError):
        synthetic_calibration_points(0.0)


def test_golden_fk_by_hand():
    """Positions worked out on paper for unit base frames at the origin and lengths 10/20/30 mm."""
    geometry = HandGeometry(np.tile([10.0, 20.0, 30.0], (5, 1)), np.tile(np.eye(3), (5, 1, 1)), np.zeros((5, 3)))
    theta = np.zeros(N_JOINTS)
    theta[JOINT_INDEX["index_mcp_flex"]] = np.deg2rad(90)
    theta[JOINT_INDEX["index_pip_flex"]] = np.deg2rad(90)      # DIP follows with 60°
    theta[JOINT_INDEX["middle_mcp_abd"]] = np.deg2rad(90)
    theta[JOINT_INDEX["thumb_tm_abd"]] = np.deg2rad(90)        # metacarpal along +y0
    theta[JOINT_INDEX["thumb_mcp_flex"]] = np.deg2rad(90)      # then bends to −z0
    p = markers_in_w0(geometry, theta)[0]
    np.testing.assert_allclose(p[list(CHAIN_MARKERS["index"])],
                               [[0, 0, 0], [0, 0, -10], [-20, 0, -10], [-35, 0, -10 + 15 * np.sqrt(3)]], atol=1e-12)
    np.testing.assert_allclose(p[list(CHAIN_MARKERS["middle"])],
                               [[0, 0, 0], [0, 10, 0], [0, 30, 0], [0, 60, 0]], atol=1e-12)
    np.testing.assert_allclose(p[list(CHAIN_MARKERS["thumb"])],
                               [[0, 0, 0], [0, 10, 0], [0, 10, -20], [0, 10, -50]], atol=1e-12)


@settings(deadline=None, max_examples=20)
@given(seed=seeds)
def test_complex_fk_equals_real_frames_at_every_frame(seed):
    """The marker FK (complex columns, α as y/z swaps, pad rows skipped) equals the real-arithmetic frames of
    chain_frames at the marker frames, for random angles well outside the joint limits and any batch size."""
    rng = np.random.default_rng(seed)
    theta = rng.uniform(-2 * np.pi, 2 * np.pi, size=(rng.integers(1, 9), N_JOINTS))
    for geometry in (RIGHT, LEFT):
        _, origins = chain_frames(geometry, theta)
        markers = markers_in_w0(geometry, theta)
        for c, chain in enumerate(CHAINS):
            np.testing.assert_allclose(markers[:, list(chain.markers)], origins[:, c, list(chain.marker_after)],
                                       atol=1e-9)
        np.testing.assert_array_equal(markers[:, 0], 0.0)
