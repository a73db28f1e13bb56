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
from handtrack.kinematics import project
from handtrack.synth.clip import SyntheticClip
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
    return SyntheticClip(SceneConfig(motion="flex_ext", seconds=4.5, depth_noise=True, color_noise=False))


@pytest.fixture(scope="module")
def wrist_clip() -> SyntheticClip:
    return SyntheticClip(SceneConfig(motion="wrist", seconds=9.0, seed=3, color_noise=False))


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

def _check_centroids(clip: SyntheticClip, k: int) -> int:
    """Every fully visible marker has a blue blob within 0.5 px of its model projection; returns their count."""
    res = clip.render_clean(k)
    clip._record_visibility(k, res)
    blobs = _blob_centroids(res.colour)
    truth = clip.truth.pixels[k]
    full = clip.truth.visible[k] & (res.disc_drawn_px >= 0.9 * res.disc_front_px)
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
    from handtrack.geometry import HandGeometry
    from handtrack.ik import solve_ik
    from handtrack.kinematics import markers_in_camera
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
    k = int(1.5 * 30)                                          # wrist flexed, arm still
    again = markers_in_camera(geometry, g_w0c, tr.theta_rad[k:k + 1], tr.T_w0_mm[k:k + 1], tr.euler_rad[k:k + 1])
    np.testing.assert_allclose(again[0], tr.markers_cam_mm[k], atol=1e-9)
    assert np.rad2deg(abs(tr.euler_rad[k, 1])) > 30 and np.linalg.norm(tr.T_w0_mm[k]) > 5.0
    np.testing.assert_allclose(clip.arm_mm[k], 0.0)


def test_the_project_detector_finds_the_rendered_markers():
    from handtrack.detector import detect_markers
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
    sharp = SyntheticClip(SceneConfig(motion="wrist", seconds=4.0, color_noise=False))
    blurred = SyntheticClip(SceneConfig(motion="wrist", seconds=4.0, color_noise=False, exposure_ms=20.0))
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
