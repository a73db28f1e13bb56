"""Motions: start in the calibration posture, stay within the model's joint limits, move smoothly,
and turn the wrist about its anatomical centre (so the WRIST marker moves)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from handtrack.model.conventions import JOINT_INDEX
from handtrack.model.kinematics import joint_limits_deg
from handtrack.model.rotations import euler_zyx_to_matrix, so3_log
from handtrack.synth.motions import (
    HOLD_S, MOTIONS, default_seconds, min_jerk, sample_motion, wrist_translation_mm,
)
from handtrack.synth.scene import CALIBRATION_POSE_DEG, WRIST_CENTRE_W0_MM, make_hand

FPS = 30.0


def _check_limits_and_still_start(name: str, handedness: str, **kw):
    """Sample ``name`` over twice its default length; assert it stays within the joint limits and
    holds the calibration pose (wrist neutral, arm still) for the first HOLD_S. Returns the motion
    sample, its angles (deg, (n, 17)) and the calibration pose (deg)."""
    t = np.arange(0.0, 2 * default_seconds(name), 1 / FPS)
    m = sample_motion(name, t, handedness=handedness, **kw)
    deg = np.rad2deg(m.theta_rad)
    lim = joint_limits_deg(handedness)
    assert np.all(deg >= lim[:, 0] - 1e-9) and np.all(deg <= lim[:, 1] + 1e-9)
    calib = CALIBRATION_POSE_DEG if handedness == "right" else make_hand(1.0, "left").calibration_deg
    hold = t < HOLD_S
    np.testing.assert_allclose(deg[hold], np.broadcast_to(calib, deg[hold].shape), atol=1e-9)
    np.testing.assert_allclose(m.euler_rad[hold], 0.0, atol=1e-12)
    np.testing.assert_allclose(m.arm_mm[hold], 0.0, atol=1e-12)
    return m, deg, calib


@pytest.mark.parametrize("name", list(MOTIONS))
@pytest.mark.parametrize("handedness", ["right", "left"])
def test_motion_within_joint_limits_and_starting_still_in_calibration_pose(name, handedness):
    m, deg, calib = _check_limits_and_still_start(name, handedness)
    # the calibration posture: thumb adducted (tm_abd < 0 for a right hand), fingers extended
    assert (calib[JOINT_INDEX["thumb_tm_abd"]] < 0) == (handedness == "right")
    assert np.all(np.abs(calib[[6, 7, 9, 10, 12, 13, 15, 16]]) <= 10.0)
    # something happens
    assert np.ptp(deg, axis=0).max() > 20.0 or np.rad2deg(np.ptp(m.euler_rad, axis=0)).max() > 20.0


@pytest.mark.parametrize("name", list(MOTIONS))
def test_motion_is_smooth_and_cycles_back_to_the_start(name):
    spec = MOTIONS[name]
    t = np.arange(0.0, 3 * spec.period_s, 1 / 120.0)
    m = sample_motion(name, t)
    vel = np.diff(np.rad2deg(m.theta_rad), axis=0) * 120.0            # deg/s
    acc = np.diff(vel, axis=0) * 120.0
    vmax = MAX_JOINT_SPEED.get(name, 400.0)
    assert np.abs(vel).max() < vmax                                    # joints, deg/s
    assert np.abs(acc).max() < 5000.0 * (vmax / 400.0) ** 2            # no jumps, even at the cycle wrap
    arm_v = np.linalg.norm(np.diff(m.arm_mm, axis=0), axis=1) * 120.0
    assert arm_v.max() < 600.0                                         # mm/s
    # every joint (the lagging ones too) is back in the calibration pose early in the next cycle's hold
    again = sample_motion(name, np.array([spec.period_s + 0.2, 2 * spec.period_s + 0.3]))
    np.testing.assert_allclose(again.theta_rad, np.broadcast_to(m.theta_rad[0], (2, 17)), atol=1e-9)
    np.testing.assert_allclose(again.euler_rad, 0.0, atol=1e-9)


def test_flexion_couples_mcp_and_pip_and_the_grasp_opposes_the_thumb():
    t = np.arange(0.0, default_seconds("flex_ext"), 1 / FPS)
    deg = np.rad2deg(sample_motion("flex_ext", t).theta_rad)
    for f in ("index", "middle", "ring", "little"):
        mcp, pip = deg[:, JOINT_INDEX[f"{f}_mcp_flex"]], deg[:, JOINT_INDEX[f"{f}_pip_flex"]]
        assert np.corrcoef(mcp, pip)[0, 1] > 0.9
        assert mcp.max() > 70 and pip.max() > 80
    g = np.rad2deg(sample_motion("grasp", np.arange(0.0, default_seconds("grasp"), 1 / FPS)).theta_rad)
    assert g[:, JOINT_INDEX["thumb_tm_flex"]].max() >= 40.0          # opposition: out of the palm plane
    assert g[:, JOINT_INDEX["thumb_tm_abd"]].max() >= 20.0


def test_speed_scales_time_after_the_calibration_hold():
    t = np.linspace(0, 2, 61)
    fast = sample_motion("abd_add", t, speed=2.0)
    slow = sample_motion("abd_add", np.where(t < HOLD_S, t, HOLD_S + 2 * (t - HOLD_S)), speed=1.0)
    # same poses on the doubled clock, apart from the per-joint lags (not scaled down below speed 1)
    np.testing.assert_allclose(fast.theta_rad, slow.theta_rad, atol=np.deg2rad(6.0))
    np.testing.assert_allclose(fast.theta_rad[t < HOLD_S], fast.theta_rad[0:1].repeat((t < HOLD_S).sum(), 0))


@settings(max_examples=40, deadline=None)
@given(aa=st.floats(-40, 40), fe=st.floats(-60, 60), ps=st.floats(-80, 80),
       arm=st.lists(st.floats(-200, 200), min_size=3, max_size=3))
def test_wrist_rotates_about_its_joint_centre_not_the_marker(aa, fe, ps, arm):
    e = np.deg2rad([[aa, fe, ps]])
    a = np.array([arm])
    T = wrist_translation_mm(e, a, WRIST_CENTRE_W0_MM)
    R = euler_zyx_to_matrix(e)[0]
    # the joint centre only follows the arm; the WRIST marker (W0 origin) moves to T
    np.testing.assert_allclose(R @ WRIST_CENTRE_W0_MM + T[0], WRIST_CENTRE_W0_MM + a[0], atol=1e-9)
    omega = so3_log(R)
    angle = np.linalg.norm(omega)
    axis = omega / angle if angle > 1e-12 else np.zeros(3)
    c_perp = WRIST_CENTRE_W0_MM - (WRIST_CENTRE_W0_MM @ axis) * axis
    expected = 2 * np.linalg.norm(c_perp) * np.sin(angle / 2)      # chord of the marker's arc about c
    assert np.linalg.norm(T[0] - a[0]) == pytest.approx(expected, abs=1e-6)


def test_min_jerk_profile():
    tau = np.linspace(-0.5, 1.5, 201)
    s = min_jerk(tau)
    assert s[0] == 0 and s[-1] == 1 and np.all(np.diff(s) >= 0)
    assert min_jerk(np.array([0.5]))[0] == pytest.approx(0.5)


# -- the rehab additions: opposition, tapping, random -------------------------------------------------

from handtrack.synth.motions import motion_spec, random_motion  # noqa: E402
from handtrack.synth.scene import ALL_MOTION_NAMES, EXTRA_MOTION_NAMES  # noqa: E402

# peak joint speed (deg/s) a motion may reach at speed 1: tapping is fast on purpose (a tap in 0.12 s)
MAX_JOINT_SPEED = {"tapping": 800.0}


@pytest.mark.parametrize("name", EXTRA_MOTION_NAMES)
@pytest.mark.parametrize("handedness", ["right", "left"])
@pytest.mark.parametrize("seed", [0, 7])
def test_new_motions_within_limits_and_starting_still_in_calibration_pose(name, handedness, seed):
    _, deg, _ = _check_limits_and_still_start(name, handedness, seed=seed)
    assert np.ptp(deg, axis=0).max() > 30.0


@pytest.mark.parametrize("name", EXTRA_MOTION_NAMES)
def test_new_motions_are_smooth_and_cycle_back(name):
    spec = motion_spec(name, seed=3)
    t = np.arange(0.0, 2 * spec.period_s, 1 / 240.0)
    m = sample_motion(name, t, seed=3)
    vel = np.diff(np.rad2deg(m.theta_rad), axis=0) * 240.0
    acc = np.diff(vel, axis=0) * 240.0
    assert np.abs(vel).max() < MAX_JOINT_SPEED.get(name, 400.0)
    assert np.abs(acc).max() < 30 * MAX_JOINT_SPEED.get(name, 400.0)
    assert np.rad2deg(np.abs(np.diff(m.euler_rad, axis=0))).max() * 240.0 < 300.0
    again = sample_motion(name, np.array([spec.period_s + 0.2]), seed=3)
    np.testing.assert_allclose(again.theta_rad[0], m.theta_rad[0], atol=1e-9)


def test_opposition_brings_the_thumb_tip_to_each_fingertip_in_turn():
    from handtrack.model.kinematics import markers_in_w0
    hand = make_hand(1.0)
    spec = motion_spec("opposition")
    contact_s = spec.theta.times_s[2:-1:3][:4] + 0.15    # the held contact of each finger (after the lags)
    m = sample_motion("opposition", np.concatenate([[0.0], contact_s]))
    P = markers_in_w0(hand.geometry, m.theta_rad)                      # (5, 21, 3)
    d = np.linalg.norm(P[:, 4:5] - P[:, [8, 12, 16, 20]], axis=-1)     # thumb nail to each fingertip nail
    np.testing.assert_array_equal(d[1:].argmin(axis=1), [0, 1, 2, 3])  # index, middle, ring, little in turn
    assert d[1, 0] < 20.0 and d[2, 1] < 32.0                           # contact (pads touch: nails ~14 mm apart)
    # ring and little: as close as the model's thumb limits allow (documented), far closer than at rest
    assert np.all(np.diag(d[1:]) < 0.6 * d[0])


def test_tapping_flexes_one_finger_at_a_time_fast():
    t = np.arange(0.0, default_seconds("tapping"), 1 / 240.0)
    deg = np.rad2deg(sample_motion("tapping", t).theta_rad)
    mcp = deg[:, [JOINT_INDEX[f"{f}_mcp_flex"] for f in ("index", "middle", "ring", "little")]]
    lead = mcp.argmax(axis=1)[mcp.max(axis=1) > 40.0]
    changes = [int(c) for i, c in enumerate(lead) if i == 0 or c != lead[i - 1]]
    assert changes == [0, 1, 2, 3, 0, 1, 2, 3]
    assert np.abs(np.diff(mcp, axis=0)).max() * 240.0 > 300.0          # fast: > 300 deg/s


def test_random_motion_is_seeded_coupled_and_varied():
    t = np.arange(0.0, 10.0, 1 / FPS)
    a, b, c = (sample_motion("random", t, seed=s) for s in (4, 4, 5))
    np.testing.assert_array_equal(a.theta_rad, b.theta_rad)
    assert np.abs(a.theta_rad - c.theta_rad).max() > np.deg2rad(20.0)
    deg = np.rad2deg(random_motion(4).theta.values)
    j = JOINT_INDEX
    for f in ("index", "middle", "ring", "little"):
        assert np.corrcoef(deg[:, j[f"{f}_mcp_flex"]], deg[:, j[f"{f}_pip_flex"]])[0, 1] > 0.6
    assert np.corrcoef(deg[:, j["ring_mcp_flex"]], deg[:, j["little_mcp_flex"]])[0, 1] > 0.6
    assert len(ALL_MOTION_NAMES) == 9


def test_fast_speed_closes_a_fist_in_a_third_of_a_second():
    t = np.arange(0.0, 2.0, 1 / 240.0)
    deg = np.rad2deg(sample_motion("flex_ext", t, speed=4.0).theta_rad)
    pip = deg[:, JOINT_INDEX["middle_pip_flex"]]
    start = np.flatnonzero(pip > 6.0)[0]
    end = np.flatnonzero(pip > 95.0)[0]
    assert (end - start) / 240.0 <= 0.32


# -- the closing fist, one finger at a time, grasps of several sizes (issue 13) -------------------------

from handtrack.synth.motions import FULL_FIST, grasp_pose_deg  # noqa: E402
from handtrack.synth.scene import FLEXION_MOTION_NAMES, HELD_OUT_MOTION_NAMES  # noqa: E402

LONG = ("index", "middle", "ring", "little")


@pytest.mark.parametrize("name", FLEXION_MOTION_NAMES)
@pytest.mark.parametrize("handedness", ["right", "left"])
def test_flexion_motions_within_limits_and_starting_still_in_calibration_pose(name, handedness):
    _, deg, _ = _check_limits_and_still_start(name, handedness)
    assert np.ptp(deg, axis=0).max() > 80.0


def test_the_fist_closes_completely_and_holds_it():
    t = np.arange(0.0, default_seconds("fist"), 1 / FPS)
    deg = np.rad2deg(sample_motion("fist", t).theta_rad)
    for f in LONG:
        mcp, pip = deg[:, JOINT_INDEX[f"{f}_mcp_flex"]], deg[:, JOINT_INDEX[f"{f}_pip_flex"]]
        assert 85.0 <= mcp.max() <= 90.0 and 100.0 <= pip.max() <= 110.0
        assert np.sum(mcp > mcp.max() - 0.5) >= 0.8 * FPS            # held closed for most of a second
    assert deg[:, JOINT_INDEX["thumb_ip_flex"]].max() >= 60.0          # the thumb flexed over the fingers
    np.testing.assert_allclose(deg.max(axis=0), np.maximum(FULL_FIST, CALIBRATION_POSE_DEG), atol=1e-9)
    assert np.all(deg[-3:] - CALIBRATION_POSE_DEG < 1.0)               # open again at the end of the cycle


def test_finger_flex_flexes_one_finger_at_a_time_fully():
    t = np.arange(0.0, default_seconds("finger_flex"), 1 / 120.0)
    deg = np.rad2deg(sample_motion("finger_flex", t).theta_rad)
    moved = np.abs(deg - CALIBRATION_POSE_DEG) > 2.0                   # (n, 17)
    chains = [[JOINT_INDEX[f"thumb_{j}"] for j in ("tm_flex", "mcp_flex", "ip_flex")]] + [
        [JOINT_INDEX[f"{f}_mcp_flex"], JOINT_INDEX[f"{f}_pip_flex"]] for f in LONG]
    chain_moved = np.column_stack([moved[:, c].any(axis=1) for c in chains])
    assert chain_moved.sum(axis=1).max() == 1                          # never two fingers at once
    lead = chain_moved.argmax(axis=1)[chain_moved.any(axis=1)]
    order = [int(c) for i, c in enumerate(lead) if i == 0 or c != lead[i - 1]]
    assert order == [1, 2, 3, 4, 0]                                    # index ... little, then the thumb
    for f in LONG:
        assert deg[:, JOINT_INDEX[f"{f}_mcp_flex"]].max() == pytest.approx(85.0)
        assert deg[:, JOINT_INDEX[f"{f}_pip_flex"]].max() == pytest.approx(100.0)
    abd = [JOINT_INDEX[f"{f}_mcp_abd"] for f in LONG] + [JOINT_INDEX["thumb_tm_abd"], JOINT_INDEX["thumb_mcp_abd"]]
    np.testing.assert_allclose(deg[:, abd], np.broadcast_to(CALIBRATION_POSE_DEG[abd], (len(t), len(abd))))


def test_grasp_pose_closes_more_round_a_thinner_object_and_stays_within_limits():
    lim = joint_limits_deg("right")
    poses = np.array([grasp_pose_deg(d) for d in (20.0, 30.0, 50.0, 70.0, 90.0)])
    assert np.all(poses >= lim[:, 0]) and np.all(poses <= lim[:, 1])
    flex = [JOINT_INDEX[f"{f}_{j}_flex"] for f in LONG for j in ("mcp", "pip")]
    assert np.all(np.diff(poses[:, flex], axis=0) < 0.0)
    # a 50 mm bottle: about the original grasp (MCP 35, PIP 45); the short little finger flexes less
    np.testing.assert_allclose(poses[2, flex[:6]], np.tile([30.0, 48.0], 3), atol=6.0)


@pytest.mark.parametrize("diameter", [20.0, 45.0, 90.0])
@pytest.mark.parametrize("handedness", ["right", "left"])
def test_sized_grasp_starts_in_calibration_pose_within_limits(diameter, handedness):
    _, deg, _ = _check_limits_and_still_start("grasp", handedness, object_diameter_mm=diameter)
    g = grasp_pose_deg(diameter)
    j = JOINT_INDEX["index_pip_flex"]
    assert deg[:, j].max() == pytest.approx(g[j], abs=1e-6)


@pytest.mark.parametrize("diameter", [30.0, 70.0])
def test_the_grasped_object_has_the_requested_size_and_the_fingers_touch_it(diameter):
    from handtrack.model.conventions import CHAIN_MARKERS
    from handtrack.synth.scene import MARKER_LIFT_MM
    clip = SyntheticClip(SceneConfig(motion="grasp", object_diameter_mm=diameter, occluder=True,
                                     seconds=default_seconds("grasp")))
    occ = clip._occluder
    assert occ["radius"] == diameter / 2.0
    at = clip._poses(np.array([clip.spec.grasp_s]))
    P = clip.g_w0c.inverse().apply(at.markers_cam_mm[0])
    idx = [CHAIN_MARKERS[f][k] for f in ("index", "middle", "ring") for k in range(1, 4)]
    gap = np.hypot(P[idx, 0] - occ["a"][0], P[idx, 2] - occ["a"][2]) - occ["radius"]
    skin = 2.0 * clip.hand.radii_mm[1:, 1].mean() + MARKER_LIFT_MM    # finger thickness under a marker
    assert np.all(np.abs(gap - skin) < 10.0)                           # pads on the object, not through it
    assert occ["a"][2] - occ["radius"] >= clip.hand.table_z_mm - 1e-6   # the object stands on the table


def test_object_diameter_is_for_the_grasp_only_and_in_range():
    with pytest.raises(ValueError, match="object_diameter_mm"):
        SceneConfig(motion="fist", object_diameter_mm=40.0)
    with pytest.raises(ValueError, match="object_diameter_mm"):
        SceneConfig(motion="grasp", object_diameter_mm=5.0)
    assert motion_spec("grasp", object_diameter_mm=0.0) is MOTIONS["grasp"]


def test_held_out_scenes_are_drawn_from_the_original_seven_motions():
    from handtrack.synth.variety import randomize_scene
    assert HELD_OUT_MOTION_NAMES == ("flex_ext", "abd_add", "wrist", "grasp", "opposition", "tapping", "random")
    assert set(FLEXION_MOTION_NAMES) <= set(MOTIONS) and set(ALL_MOTION_NAMES) == set(MOTIONS) | {"random"}
    assert {randomize_scene(s).motion for s in range(40)} <= set(HELD_OUT_MOTION_NAMES)


# -- the table is solid: no skin or marker below it, in any motion ---------------------------------

from handtrack.synth.clip import SyntheticClip                      # noqa: E402
from handtrack.synth.scene import SceneConfig                       # noqa: E402

N_PHALANX_CAPSULES = 15


def _lowest_w0_mm(clip: SyntheticClip, frames) -> tuple[np.ndarray, np.ndarray]:
    """Per frame: lowest W0 z of the rendered phalanx capsules (min over ends of z − r) and of the markers."""
    inv = clip.g_w0c.inverse()
    caps, markers = [], []
    for k in frames:
        c, _, _ = clip._primitives(int(k), clip.pose)
        a, b = inv.apply(c.a_mm[:N_PHALANX_CAPSULES]), inv.apply(c.b_mm[:N_PHALANX_CAPSULES])
        r = c.radius_mm[:N_PHALANX_CAPSULES]
        caps.append(min((a[:, 2] - r).min(), (b[:, 2] - r).min()))
        markers.append(inv.apply(clip.truth.markers_cam_mm[k])[:, 2].min())
    return np.array(caps), np.array(markers)


@pytest.mark.parametrize("name", ALL_MOTION_NAMES)
@pytest.mark.parametrize("seed,scale,handedness", [(0, 1.0, "right"), (3, 1.4, "left"), (5, 0.7, "right")])
def test_no_marker_or_phalanx_goes_below_the_table(name, seed, scale, handedness):
    clip = SyntheticClip(SceneConfig(motion=name, seed=seed, hand_scale=scale, handedness=handedness,
                                     seconds=default_seconds(name)))
    frames = np.arange(0, clip.config.n_frames, 2)
    caps, markers = _lowest_w0_mm(clip, frames)
    table = clip.hand.table_z_mm
    assert caps.min() >= table - 1e-6, (name, frames[caps.argmin()], caps.min() - table)
    assert markers.min() >= table - 1e-6
    np.testing.assert_array_equal(clip.arm_mm[0], 0.0)          # the calibration frame is not lifted


def test_palmar_flexion_lifts_the_forearm_instead_of_cutting_the_range():
    clip = SyntheticClip(SceneConfig(motion="wrist", seconds=default_seconds("wrist")))
    fe = np.rad2deg(clip.truth.euler_rad[:, 1])
    k = int(np.argmax(fe))
    assert fe[k] == pytest.approx(45.0, abs=0.5)
    assert clip.arm_mm[k, 2] > 60.0 * clip.hand.scale               # the fingertips would be ~9 cm deep
    # the state convention still holds with the lift: T = a + c − R c
    np.testing.assert_allclose(clip.pose.T_w0_mm, wrist_translation_mm(clip.truth.euler_rad, clip.arm_mm,
                                                                       clip.hand.wrist_centre_w0_mm), atol=1e-9)
    # the lift follows the lowest skin point: per frame it changes no faster than the hand itself moves
    hand_w0 = clip.g_w0c.inverse().apply(clip.truth.markers_cam_mm.reshape(-1, 3)).reshape(-1, 21, 3)
    own_step = np.linalg.norm(np.diff(hand_w0 - clip.arm_mm[:, None], axis=0), axis=2).max(axis=1)
    assert np.all(np.abs(np.diff(clip.arm_mm[:, 2])) <= 1.2 * own_step + 1e-9)
