"""The synthetic renderer: ray casting, marker discs against the model's projections, occlusion, depth.

Scenes: a clean (noise-free) render of the synthetic hand in the calibration
posture, in a fist and with the wrist rotated; and hand-made primitive scenes
(a disc behind a capsule, a block in front of a wall) whose answers are known.
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from drivers.base import Intrinsics
from handtrack.model.camera import project
from handtrack.synth.clip import N_SKIN_CAPSULES, SyntheticClip
from handtrack.synth.renderer import (
    Capsules, Discs, Renderer, depth_sigma_mm, disparity_step_mm, ray_capsule, ray_squashed_capsule,
    sensor_depth,
)
from handtrack.synth.scene import CameraConfig, SceneConfig

K = Intrinsics.default_for(640, 480)


def _blue_mask(colour: np.ndarray) -> np.ndarray:
    """Marker-blue pixels of a float [0, 1] or uint8 RGB image."""
    c = colour.astype(float) / (255.0 if colour.dtype == np.uint8 else 1.0)
    return (c[..., 2] > 0.3) & (c[..., 2] > c[..., 0] + 0.2) & (c[..., 2] > c[..., 1] + 0.15)


def _blob_centroids(colour: np.ndarray) -> np.ndarray:
    """Blueness-weighted centroids (u, v) of the blue blobs (weight max(0, B − R − 0.05), 1 px around)."""
    mask = _blue_mask(colour)
    c = colour.astype(float) / (255.0 if colour.dtype == np.uint8 else 1.0)
    weight = np.clip(c[..., 2] - c[..., 0] - 0.05, 0.0, None)
    n, lab, stats, _ = cv2.connectedComponentsWithStats(mask.astype(np.uint8), connectivity=8)
    grown = cv2.dilate(lab.astype(np.float32), np.ones((3, 3), np.uint8)).astype(int)
    vv, uu = np.mgrid[0:mask.shape[0], 0:mask.shape[1]]
    out = []
    for j in range(1, n):
        if stats[j, cv2.CC_STAT_AREA] < 3:
            continue
        w = weight * (grown == j)
        out.append([(w * uu).sum() / w.sum(), (w * vv).sum() / w.sum()])
    return np.array(out).reshape(-1, 2)


@pytest.fixture(scope="module")
def flex_clip() -> SyntheticClip:
    return SyntheticClip(SceneConfig.from_options(motion="flex_ext", seconds=4.5, depth_noise=True, color_noise=False))


@pytest.fixture(scope="module")
def wrist_clip() -> SyntheticClip:
    return SyntheticClip(SceneConfig.from_options(motion="wrist", seconds=9.0, seed=3, color_noise=False))


# -- ray casting ------------------------------------------------------------------------------------

@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2**31 - 1))
def test_capsule_hits_lie_on_the_surface_and_misses_stay_outside(seed):
    rng = np.random.default_rng(seed)
    a = np.array([0.0, 0.0, 600.0]) + rng.uniform(-40, 40, 3)
    b = a + rng.uniform(-60, 60, 3)
    r = rng.uniform(3.0, 25.0)
    d = np.column_stack([rng.uniform(-0.12, 0.12, (500, 2)), np.ones(500)])
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    t, n = ray_capsule(d, a, b, r)

    def dist_to_segment(P):
        ba = b - a
        s = np.clip(((P - a) @ ba) / (ba @ ba), 0, 1)
        return np.linalg.norm(P - a - s[..., None] * ba, axis=-1)

    hit = np.isfinite(t)
    P = d[hit] * t[hit, None]
    np.testing.assert_allclose(dist_to_segment(P), r, atol=1e-6 * 600)
    np.testing.assert_allclose(np.linalg.norm(n[hit], axis=1), 1.0, atol=1e-9)
    # nothing of the capsule lies in front of the hit along the ray, and missed rays never enter it
    s = np.linspace(0.0, 1.0, 400)[None, :, None]
    t_far = np.where(hit, t, 1000.0)
    samples = d[:, None, :] * (s * t_far[:, None, None]) * 0.999
    assert np.all(dist_to_segment(samples) >= r - 1e-6)


def test_squashed_capsule_hits_lie_on_the_ellipse():
    a, b = np.array([-50.0, 0.0, 600.0]), np.array([50.0, 0.0, 600.0])
    u = np.array([0.0, 1.0, 0.0])       # wide along y: semi-axes 30 (y) and 15 (z)
    v, uu = np.mgrid[200:280, 250:390]
    d = np.stack([(uu - K.cx) / K.fx, (v - K.cy) / K.fy, np.ones_like(uu, float)], axis=-1).reshape(-1, 3)
    t, _ = ray_squashed_capsule(d, a, b, 15.0, u, 0.5)
    P = d * np.where(np.isfinite(t), t, np.nan)[:, None]
    body = np.isfinite(t) & (np.abs(P[:, 0]) < 50)
    assert body.sum() > 100
    e = (P[body, 1] / 30.0) ** 2 + ((P[body, 2] - 600.0) / 15.0) ** 2
    np.testing.assert_allclose(e, 1.0, atol=1e-6)


def _one_disc_scene(occluder: bool):
    ren = Renderer(K)
    ren.set_table(np.array([0.0, 0.0, 800.0]), np.array([0.0, 0.0, -1.0]), lambda P: np.full(P.shape, 0.6))
    centre = np.array([12.0, -7.0, 600.0])
    if occluder:
        caps = Capsules(np.array([[-40.0, -7.0, 560.0]]), np.array([[40.0, -7.0, 560.0]]), np.array([8.0]),
                        np.array([[0.8, 0.6, 0.5]]), np.array([0.0]))
    else:
        caps = Capsules(np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0), np.zeros((0, 3)), np.zeros(0))
    discs = Discs(centre[None], np.array([[0.0, 0.0, -1.0]]), 4.5, np.array([[0.1, 0.25, 0.75]]),
                  np.array([True]))
    return ren.render(caps, [], discs), centre


def test_a_disc_is_drawn_at_its_projection_and_hidden_behind_a_capsule():
    res, centre = _one_disc_scene(occluder=False)
    (uv,) = _blob_centroids(res.colour)
    np.testing.assert_allclose(uv, project(centre, K), atol=0.05)
    assert res.disc_drawn_px[0] == res.disc_front_px[0] > 40
    np.testing.assert_allclose(res.z_mm[np.rint(uv[1]).astype(int), np.rint(uv[0]).astype(int)], 600.0, atol=1e-6)
    hidden, _ = _one_disc_scene(occluder=True)
    assert not _blue_mask(hidden.colour).any()
    assert hidden.disc_drawn_px[0] == 0 and hidden.disc_front_px[0] > 40


def test_a_disc_facing_away_is_not_drawn():
    ren = Renderer(K)
    discs = Discs(np.array([[0.0, 0.0, 600.0]]), np.array([[0.0, 0.0, 1.0]]), 4.5, np.array([[0.1, 0.25, 0.75]]),
                  np.array([True]))
    caps = Capsules(np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0), np.zeros((0, 3)), np.zeros(0))
    res = ren.render(caps, [], discs)
    assert res.disc_front_px[0] == 0 and not _blue_mask(res.colour).any()


# -- the synthetic hand -----------------------------------------------------------------------------

def _merged_markers(clip: SyntheticClip, res) -> np.ndarray:
    """(21,) bool: the marker's blue blob also holds another marker or blue clutter (blobs touching in the
    image — legitimate when things come close, but then no centroid can be its own)."""
    from handtrack.synth.renderer import MARKER_LABEL0, TABLE_LABEL
    mask = _blue_mask(res.colour)
    n, lab = cv2.connectedComponents(mask.astype(np.uint8), connectivity=8)
    grown = cv2.dilate(lab.astype(np.float32), np.ones((3, 3), np.uint8)).astype(int)
    n_mov = len(clip._moving_clutter["radius"])
    clutter = (((res.label == TABLE_LABEL) & (clip._static_clutter_id != -1))
               | ((res.label >= N_SKIN_CAPSULES) & (res.label < N_SKIN_CAPSULES + n_mov)))
    merged = np.zeros(21, bool)
    for i in range(21):
        ids = np.unique(grown[res.label == MARKER_LABEL0 + i])
        ids = ids[ids > 0]
        if ids.size == 0:
            continue
        blob = np.isin(grown, ids)
        others = np.unique(res.label[blob & (res.label >= MARKER_LABEL0)])
        merged[i] = len(others) > 1 or bool((blob & clutter).any())
    return merged


def _check_centroids(clip: SyntheticClip, k: int, full_frac: float = 0.9) -> int:
    """Every fully visible marker (≥ ``full_frac`` of its disc painted) whose blob is its own has a blue
    blob within 0.5 px of its model projection; returns their count."""
    res = clip.render_clean(k)
    clip._record_visibility(k, res)
    blobs = _blob_centroids(res.colour)
    truth = clip.truth.pixels[k]
    full = clip.truth.visible[k] & (res.disc_drawn_px >= full_frac * res.disc_front_px) & ~_merged_markers(clip, res)
    assert full.sum() >= 1
    dist = np.linalg.norm(truth[full][:, None, :] - blobs[None, :, :], axis=-1).min(axis=1)
    assert np.all(dist < 0.5), (np.flatnonzero(full), dist)
    return int(full.sum())


def test_calibration_frame_shows_all_21_markers_at_their_projections(flex_clip):
    assert _check_centroids(flex_clip, 0) == 21
    assert flex_clip.truth.visible[0].all() and flex_clip.truth.in_view[0].all()


@pytest.mark.parametrize("t_s", [3.0, 5.6, 7.5])   # wrist extended, radially deviated, supinated
def test_markers_at_projections_with_the_wrist_rotated(wrist_clip, t_s):
    assert _check_centroids(wrist_clip, int(t_s * 30)) >= 10


def test_fist_hides_the_fingertips_and_shows_nothing_blue_there(flex_clip):
    k = int(2.0 * 30)                                   # in the fist (flex_ext keyframes)
    res = flex_clip.render_clean(k)
    flex_clip._record_visibility(k, res)
    vis = flex_clip.truth.visible[k]
    tips = [8, 12, 16, 20]
    assert not vis[tips].any()
    assert vis[[0, 5, 9, 13, 17]].all()                 # wrist and knuckles stay visible
    blue = _blue_mask(res.colour)
    px = flex_clip.truth.pixels[k]
    vv, uu = np.mgrid[0:480, 0:640]
    for i in np.flatnonzero(~vis):
        near_visible = np.linalg.norm(px[vis] - px[i], axis=1).min() < 10.0
        if near_visible:
            continue
        around = (uu - px[i, 0]) ** 2 + (vv - px[i, 1]) ** 2 <= 3.0 ** 2
        assert not blue[around].any(), f"marker {i} hidden but blue pixels at its projection"


def test_dropout_hides_markers_in_episodes_but_never_in_the_calibration_frame():
    clip = SyntheticClip(SceneConfig(motion="abd_add", seconds=4.0, dropout=0.3, seed=5))
    hidden = clip._hidden
    assert not hidden[0].any()
    frac = hidden[15:].mean()
    assert 0.15 < frac < 0.45
    starts = (hidden[1:] & ~hidden[:-1]).sum()
    assert hidden.sum() / max(starts, 1) > 3.0          # episodes, not single-frame flicker
    k = int(np.argmax(hidden.sum(axis=1)))
    res = clip.render_clean(k)
    assert np.all(res.disc_drawn_px[hidden[k]] == 0)


def test_depth_at_visible_markers_is_their_z_within_the_noise_model(flex_clip):
    k = 0
    res = flex_clip.render_clean(k)
    px = np.rint(flex_clip.truth.pixels[k]).astype(int)
    z_true = flex_clip.truth.markers_cam_mm[k, :, 2]
    # clean z-buffer: the disc's depth at the pixel centre nearest the marker (tilt: < 1 mm)
    np.testing.assert_allclose(res.z_mm[px[:, 1], px[:, 0]], z_true, atol=1.0)
    errs = []
    for seed in range(8):
        depth = sensor_depth(res.z_mm, K, np.random.default_rng(seed))
        d = depth[px[:, 1], px[:, 0]].astype(float)
        ok = d > 0
        assert ok.mean() > 0.8
        errs.append((d - z_true)[ok])
        tol = 4.0 * depth_sigma_mm(z_true[ok]) + disparity_step_mm(z_true[ok], K.fx, 75.0) + 1.5
        assert np.all(np.abs(d[ok] - z_true[ok]) <= tol)
    e = np.concatenate(errs)
    assert abs(e.mean()) < 0.6
    assert 0.5 * depth_sigma_mm(600.0) < e.std() < 2.0 * depth_sigma_mm(600.0) + 0.5


# -- sensor model -----------------------------------------------------------------------------------

@pytest.mark.parametrize("z0", [600.0, 1500.0])
def test_depth_noise_of_a_flat_wall_follows_sigma_z(z0):
    z = np.full((480, 640), z0)
    depth = sensor_depth(z, K, np.random.default_rng(1)).astype(float)
    err = depth[depth > 0] - z0
    expect = np.hypot(depth_sigma_mm(z0), disparity_step_mm(z0, K.fx, 75.0) / np.sqrt(12))
    assert abs(err.mean()) < 0.15 * expect + 0.3
    assert 0.7 * expect < err.std() < 1.3 * expect + 0.3


def test_projector_shadow_band_left_of_an_object_and_holes_at_its_edges():
    z = np.full((480, 640), 800.0)
    z[200:280, 300:360] = 600.0                         # a block 200 mm in front of the wall
    clean = sensor_depth(z, K, np.random.default_rng(0), noise=False)
    width = K.fx * 75.0 * (1 / 600.0 - 1 / 800.0)
    row = clean[240]
    shadow = np.flatnonzero(row[:300] == 0)
    assert len(shadow) == pytest.approx(width, abs=1.5)
    assert shadow.max() == 299                          # adjacent to the block's left edge
    assert np.all(row[360:] > 0)                        # nothing on the right side
    noisy = sensor_depth(z, K, np.random.default_rng(0))
    right_edge = noisy[205:275, 359:361]
    assert 0.2 < (right_edge == 0).mean() < 0.8


# -- truth conventions ------------------------------------------------------------------------------

@pytest.mark.parametrize("handedness", ["right", "left"])
def test_truth_frame0_is_what_the_tracker_calibrates_from(handedness):
    from handtrack.model.geometry import HandGeometry
    from handtrack.model.ik import solve_ik
    from handtrack.model.kinematics import markers_in_camera
    clip = SyntheticClip(SceneConfig(motion="wrist", seconds=9.0, handedness=handedness, seed=2))
    tr = clip.truth
    geometry, g_w0c = HandGeometry.from_points(tr.markers_cam_mm[0], handedness)
    np.testing.assert_allclose(g_w0c.R, clip.g_w0c.R, atol=1e-9)
    np.testing.assert_allclose(g_w0c.T_mm, clip.g_w0c.T_mm, atol=1e-9)
    np.testing.assert_allclose(geometry.base_T_mm, clip.hand.geometry.base_T_mm, atol=1e-9)
    np.testing.assert_allclose(geometry.link_lengths_mm, clip.hand.geometry.link_lengths_mm, atol=1e-9)
    ik = solve_ik(geometry, g_w0c, tr.markers_cam_mm[0], solve_wrist=False)
    np.testing.assert_allclose(ik.theta_rad, tr.theta_rad[0], atol=np.deg2rad(0.01))
    np.testing.assert_allclose(tr.T_w0_mm[0], 0.0, atol=1e-12)
    # later frames: the truth state reproduces the markers, and a pure wrist rotation moves WRIST
    k = int(1.5 * 30)                                          # wrist flexed, the forearm lifted off the table
    again = markers_in_camera(geometry, g_w0c, tr.theta_rad[k:k + 1], tr.T_w0_mm[k:k + 1], tr.euler_rad[k:k + 1])
    np.testing.assert_allclose(again[0], tr.markers_cam_mm[k], atol=1e-9)
    assert np.rad2deg(abs(tr.euler_rad[k, 1])) > 30 and np.linalg.norm(tr.T_w0_mm[k]) > 5.0
    np.testing.assert_allclose(clip.arm_mm[k, :2], 0.0)        # it only rises (so the fingers stay above the table)


def test_the_project_detector_finds_the_rendered_markers():
    from handtrack.detect.detector import detect_markers
    clip = SyntheticClip(SceneConfig(motion="grasp", seconds=6.5, n_clutter=6, seed=2))
    for k in (0, 45):
        f = clip.frame(k)
        found = detect_markers(f.rgb).centroids_px
        px = clip.truth.pixels[k][clip.truth.visible[k]]
        err = np.linalg.norm(px[:, None] - found[None], axis=-1).min(axis=1)
        assert np.all(err < 0.5)
        assert len(found) >= len(px)


@pytest.mark.parametrize("config", [
    SceneConfig(motion="grasp", hand_scale=1.5, handedness="left", occluder=True, n_clutter=6,
                camera=CameraConfig(height_mm=450.0)),
    SceneConfig(motion="flex_ext", hand_scale=0.6, occluder=True, camera=CameraConfig(height_mm=900.0), seed=9),
    SceneConfig(motion="wrist", dropout=0.5, leave_view=True, n_clutter=30, seed=11),
], ids=["big-left-close-grasp", "small-far-bar", "dropout-leave-clutter"])
def test_frame0_always_shows_all_21_markers(config):
    clip = SyntheticClip(config)
    assert clip.frame0_problems() == []
    assert clip.truth.in_view[0].all()


def test_motion_blur_smears_a_moving_marker_along_its_path():
    k = int(3.65 * 30)                                  # radial deviation at full speed: fingertips sweep
    sharp = SyntheticClip(SceneConfig.from_options(motion="wrist", seconds=4.0, color_noise=False))
    blurred = SyntheticClip(SceneConfig.from_options(motion="wrist", seconds=4.0, color_noise=False, exposure_ms=20.0))
    sharp.frame(k)
    speed_px = np.linalg.norm(sharp.truth.pixels[k + 1] - sharp.truth.pixels[k - 1], axis=1)
    i = int(np.argmax(np.where(sharp.truth.visible[k], speed_px, 0.0)))    # the fastest visible marker
    step = sharp.truth.pixels[k + 1, i] - sharp.truth.pixels[k - 1, i]
    assert np.linalg.norm(step) > 4.0                   # it moves > 2 px a frame
    direction = step / np.linalg.norm(step)

    def extent(clip):
        """Length (px) of the marker's bluish footprint along its direction of motion."""
        rgb = clip.frame(k).rgb.astype(float)
        vv, uu = np.mgrid[0:480, 0:640]
        rel = np.stack([uu, vv], -1) - clip.truth.pixels[k, i]
        bluish = (np.linalg.norm(rel, axis=-1) < 12) & (rgb[..., 2] > rgb[..., 0] + 10)
        along = rel[bluish] @ direction
        return along.max() - along.min()

    exposure_px = np.linalg.norm(step) / 2 * 20.0 / (1000.0 / 30)        # smear length of a 20 ms exposure
    # three sub-exposures at ±e/3 spread the footprint by 2/3 of the smear (minus edge thresholding)
    assert extent(blurred) >= extent(sharp) + 0.3 * exposure_px
    np.testing.assert_array_equal(blurred.truth.pixels, sharp.truth.pixels)


# -- variety options --------------------------------------------------------------------------------

VARIED = SceneConfig.from_options(
    motion="opposition", seconds=7.5, seed=5, color_noise=False, link_variation=0.1, finger_thickness=1.2,
    marker_diameter_mm=9.5, marker_size_spread_mm=2.5, marker_offset_mm=3.0, skin_tone="dark",
    brightness=0.8, white_balance=(1.1, 1.0, 0.88), vignetting=0.3, light_gradient=0.25, n_clutter=4,
    n_clutter_near=4, blue_sleeve=True, n_blue_patches=2,
    camera=CameraConfig(height_mm=560.0, tilt_deg=22.0, roll_deg=35.0, aim_offset_mm=(40.0, -50.0)))


@pytest.fixture(scope="module")
def varied_clip() -> SyntheticClip:
    return SyntheticClip(VARIED)


@pytest.mark.parametrize("t_s", [0.0, 1.1, 2.2])
def test_varied_scene_draws_markers_at_their_projections(varied_clip, t_s):
    k = int(t_s * 30)
    n = _check_centroids(varied_clip, k, full_frac=1.0)  # unoccluded markers only
    assert n >= (15 if k == 0 else 8)
    if k == 0:
        assert varied_clip.truth.visible[0].all()


def test_varied_scene_keeps_the_calibration_contract_and_exact_truth(varied_clip):
    from handtrack.model.geometry import HandGeometry
    from handtrack.model.kinematics import markers_in_w0
    from handtrack.synth.truth import marker_geometry
    clip = varied_clip
    assert clip.frame0_problems() == [] and clip.truth.in_view[0].all()
    # marker sizes vary per marker within the requested spread; the hand's proportions are individual
    d = 2 * clip.marker_radius_mm
    assert np.ptp(d) > 1.5 and d.min() >= 9.5 - 2.5 and d.max() <= 9.5 + 2.5
    typical = make_hand_lengths()
    ratio = clip.hand.geometry.link_lengths_mm / typical
    assert np.ptp(ratio) > 0.1
    # markers off the joint line: a few mm from the model point, never the palm markers
    skeleton = clip.g_w0c.apply(markers_in_w0(clip.hand.geometry, clip.truth.theta_rad[:1])[0])
    off = np.linalg.norm(clip.truth.markers_cam_mm[0] - skeleton, axis=1)
    assert np.all(off <= 3.0 + 1e-9) and off.max() > 1.0
    np.testing.assert_allclose(off[[0, 1, 5, 9, 13, 17]], 0.0, atol=1e-9)
    # the truth calibration is what calibration measures from the markers (same W0, marker link lengths)
    geometry, g = HandGeometry.from_points(clip.truth.markers_cam_mm[0], "right")
    np.testing.assert_allclose(g.R, clip.g_w0c.R, atol=1e-9)
    np.testing.assert_allclose(geometry.link_lengths_mm, marker_geometry(clip).link_lengths_mm, atol=1e-9)
    # truth pixels are the projections of the (offset) markers
    np.testing.assert_allclose(clip.truth.pixels, project(clip.truth.markers_cam_mm, clip.intrinsics), atol=1e-9)


def make_hand_lengths():
    from handtrack.model.kinematics import TYPICAL_LINK_LENGTHS_MM
    return np.asarray(TYPICAL_LINK_LENGTHS_MM)


def test_offset_markers_move_rigidly_with_their_bone(varied_clip):
    """The skin offset is fixed on the finger: distances between a marker and its model point stay constant."""
    from handtrack.model.kinematics import markers_in_camera
    clip = varied_clip
    tr = clip.truth
    model = markers_in_camera(clip.hand.geometry, clip.g_w0c, tr.theta_rad, tr.T_w0_mm, tr.euler_rad)
    dist = np.linalg.norm(tr.markers_cam_mm - model, axis=-1)          # (N, 21)
    np.testing.assert_allclose(dist, np.broadcast_to(dist[0], dist.shape), atol=1e-6)


def test_occlusion_still_hides_markers_behind_fingers_in_a_varied_scene():
    cfg = SceneConfig.from_options(motion="flex_ext", seconds=4.5, color_noise=False, marker_offset_mm=2.5,
                      marker_size_spread_mm=2.0, finger_thickness=1.3, link_variation=0.08, seed=2,
                      camera=CameraConfig(tilt_deg=20.0, roll_deg=-30.0))
    clip = SyntheticClip(cfg)
    k = int(2.0 * 30)                                   # in the fist
    res = clip.render_clean(k)
    clip._record_visibility(k, res)
    vis = clip.truth.visible[k]
    assert not vis[[8, 12, 16, 20]].any() and vis[[0, 5, 9, 13, 17]].all()
    blue = _blue_mask(res.colour)
    vv, uu = np.mgrid[0:480, 0:640]
    px = clip.truth.pixels[k]
    for i in np.flatnonzero(~vis):
        if np.linalg.norm(px[vis] - px[i], axis=1).min() < 12.0:
            continue
        assert not blue[(uu - px[i, 0]) ** 2 + (vv - px[i, 1]) ** 2 <= 9.0].any()


def test_blue_distractors_are_drawn_but_not_counted_as_markers(varied_clip):
    clip = varied_clip
    res = clip.render_clean(0)
    blue = _blue_mask(res.colour)
    n, lab, stats, _ = cv2.connectedComponentsWithStats(blue.astype(np.uint8), connectivity=8)
    areas = stats[1:, cv2.CC_STAT_AREA]
    marker_px = np.pi * (clip.intrinsics.fx * 6.0 / 560.0) ** 2
    assert (areas > 20 * marker_px).sum() >= 2          # the sleeve and at least one patch, far bigger than a marker
    assert len(clip._static_clutter["centre"]) == 4 - 4 // 3 + 2      # near-hand bits added to the table's
    sleeve = clip._primitives(0, clip.pose)[0].albedo[N_SKIN_CAPSULES - 2:N_SKIN_CAPSULES]
    assert np.all(sleeve[:, 2] > sleeve[:, 0] + 0.2)


def test_light_options_scale_the_colour_and_defaults_are_unchanged():
    base = SyntheticClip(SceneConfig(motion="wrist", seconds=1.0, seed=1))
    again = SyntheticClip(SceneConfig.from_options(motion="wrist", seconds=1.0, seed=1, marker_offset_mm=0.0, link_variation=0.0))
    np.testing.assert_array_equal(base.frame(3).rgb, again.frame(3).rgb)
    dim = SyntheticClip(SceneConfig.from_options(motion="wrist", seconds=1.0, seed=1, brightness=0.6, white_balance=(1.0, 1.0, 0.8)))
    a, b = base.frame(3).rgb.astype(float), dim.frame(3).rgb.astype(float)
    ratio = b.reshape(-1, 3).mean(axis=0) / a.reshape(-1, 3).mean(axis=0)
    np.testing.assert_allclose(ratio, [0.6, 0.6, 0.48], rtol=0.06)


@pytest.mark.parametrize("seed", [0, 2, 3, 4, 25])
def test_randomized_scenes_keep_frame0_and_centroids(seed):
    """The calibration contract under randomization: all 21 markers visible at frame 0, drawn at their
    projections, and found as 21 separate blobs by the project detector (big markers on a small hand
    are shrunk to keep them apart: seeds 4 and 25 merged blobs before that)."""
    from handtrack.detect.detector import detect_markers
    from handtrack.synth.variety import randomize_scene
    cfg = randomize_scene(seed, seconds=0.2)
    clip = SyntheticClip(cfg)
    assert clip.frame0_problems() == []                 # all 21 visible in frame 0
    assert _check_centroids(clip, 0, full_frac=1.0) >= 15
    found = detect_markers(clip.frame(0).rgb).centroids_px.reshape(-1, 2)
    err = np.linalg.norm(clip.truth.pixels[0][:, None] - found[None], axis=-1).min(axis=1)
    assert np.all(err < 1.0), err





def test_randomize_is_reproducible_by_seed_and_varies_with_it():
    from handtrack.synth.variety import randomize_scene
    a, b, c = randomize_scene(12, seconds=0.2), randomize_scene(12, seconds=0.2), randomize_scene(13, seconds=0.2)
    assert a == b and a != c
    fa, fb = SyntheticClip(a).frame(3), SyntheticClip(b).frame(3)
    np.testing.assert_array_equal(fa.rgb, fb.rgb)
    np.testing.assert_array_equal(fa.depth, fb.depth)
    draws = [randomize_scene(s) for s in range(40)]
    assert len({d.motion for d in draws}) == 7 and len({d.variety.skin_tone for d in draws}) >= 5
    d_mm = np.array([[d.variety.marker_diameter_mm - d.variety.marker_size_spread_mm,
                      d.variety.marker_diameter_mm + d.variety.marker_size_spread_mm] for d in draws])
    assert d_mm.min() >= 7.0 and d_mm.max() <= 12.0
    cams = np.array([[d.camera.height_mm, d.camera.tilt_deg, d.camera.roll_deg] for d in draws])
    assert cams[:, 0].min() >= 450 and cams[:, 0].max() <= 900 and cams[:, 1].max() <= 25.0
    assert np.ptp(cams, axis=0).min() > 15.0


def test_benchmark_suite_names_valid_scene_sets():
    from handtrack.synth.variety import benchmark_suite
    suite = benchmark_suite(seconds=2.0, seed=1, n_held_out=3)
    assert set(suite) == {"clean", "hard", "stress", "held_out"}
    assert set(suite["clean"]) == {"flex_ext", "abd_add", "wrist", "grasp", "opposition", "tapping", "random"}
    assert len(suite["held_out"]) == 3 and all(c.seconds == 2.0 for s in suite.values() for c in s.values())
    assert suite["hard"]["grasp"].occluder and suite["stress"]["skin_dark"].variety.skin_tone == "dark"
    assert benchmark_suite(seconds=2.0, seed=1, n_held_out=3) == suite


# -- the true calibration and the wrist motion's visibility ---------------------------------------

@pytest.mark.parametrize("handedness", ["right", "left"])
def test_true_calibration_passes_the_calibration_loader(handedness, tmp_path):
    from handtrack.calib.calibration import calibration_from_dict, load_calibration
    from handtrack.detect.detector import default_area_limits_px
    from handtrack.synth.truth import calibration_dict, calibration_json
    clip = SyntheticClip(SceneConfig(motion="abd_add", seconds=0.5, handedness=handedness, seed=1))
    cal = calibration_from_dict(calibration_dict(clip, "clip.oni"))
    assert (cal.detector.min_area_px, cal.detector.max_area_px) == default_area_limits_px(640)
    assert cal.detector.color_model.source == "prior" and cal.handedness == handedness
    np.testing.assert_allclose(cal.points_mm, clip.truth.markers_cam_mm[0])
    np.testing.assert_allclose(cal.g_w0c.R, clip.g_w0c.R, atol=1e-12)
    path = tmp_path / "truth.calibration.json"
    path.write_text(calibration_json(clip, "clip.oni"))
    again = load_calibration(path)
    np.testing.assert_allclose(again.geometry.link_lengths_mm, cal.geometry.link_lengths_mm)
    assert again.extra.get("synthetic") is True


def test_wrist_motion_keeps_the_markers_visible_above_the_table(wrist_clip):
    clip = wrist_clip
    ks = np.arange(0, clip.config.n_frames, 6)
    for k in ks:
        clip.frame(int(k))
    vis = clip.truth.visible[ks]
    euler = np.rad2deg(clip.truth.euler_rad[ks])
    fe_aa = np.abs(euler[:, 2]) < 5.0                        # flexion/extension and deviation phases
    assert vis[fe_aa].sum(axis=1).min() >= 19                # palmar flexion included (the hand was in the table)
    assert vis[np.abs(euler[:, 1]) > 40].sum(axis=1).min() >= 19
    assert vis.mean() >= 0.9                                 # pronation/supination may hide a few


def test_scene_options_are_grouped_and_named_flat():
    from handtrack.synth.scene import ImagingConfig, SceneVariety
    cfg = SceneConfig.from_options(motion="wrist", seconds=1.0, color_noise=False, skin_tone="dark", n_clutter=3)
    assert cfg.imaging == ImagingConfig(color_noise=False) and cfg.variety == SceneVariety(skin_tone="dark")
    assert cfg.n_clutter == 3 and cfg.replace(brightness=0.8).imaging.brightness == 0.8
    flat = cfg.flat_dict()
    assert flat["skin_tone"] == "dark" and flat["color_noise"] is False and "imaging" not in flat
    with pytest.raises(ValueError, match="exposure_ms"):
        SceneConfig.from_options(fps=30.0, exposure_ms=40.0)
    with pytest.raises(ValueError, match="skin_tone"):
        SceneVariety(skin_tone="green")
    with pytest.raises(TypeError):
        cfg.replace(no_such_option=1)
