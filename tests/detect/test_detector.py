"""Detector on synthetic frames drawn here: blue discs at known sub-pixel centres
on a textured, noisy table-and-skin background (anti-aliased by 8×8 supersampling).
(the painting lives in tests/fixtures/images.py; the calibration tests draw with it too).
"""

from __future__ import annotations

import functools

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from handtrack.detect.detector import ColorModel, DetectorConfig, Detections, default_area_limits_px, detect_markers
from handtrack.errors import CalibrationError

from fixtures.images import MARKER_RGB, finish, paint_discs, paint_scene, random_centres, textured_background


def match(found: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """Distance from each true centre to the nearest detection (px)."""
    if len(found) == 0:
        return np.full(len(truth), np.inf)
    return np.linalg.norm(truth[:, None, :] - found[None, :, :], axis=2).min(axis=1)


def test_discs_found_within_half_pixel():
    rng = np.random.default_rng(1)
    centres = random_centres(21, rng)
    radii = rng.uniform(4.0, 7.0, len(centres))
    det = detect_markers(paint_scene(centres, radii, seed=2))
    assert len(det) == 21
    err = match(det.centroids_px, centres)
    assert err.max() < 0.5, err
    # areas close to the discs' (π r²)
    order = np.argmin(np.linalg.norm(centres[:, None] - det.centroids_px[None], axis=2), axis=1)
    np.testing.assert_allclose(det.areas_px[order], np.pi * radii ** 2, rtol=0.35)


@settings(max_examples=15, deadline=None)
@given(st.floats(30, 600), st.floats(30, 450), st.floats(3.8, 7.0), st.integers(0, 10_000))
def test_single_disc_subpixel(cu, cv, r, seed):
    det = detect_markers(paint_scene([[cu, cv]], r, seed=seed))
    assert len(det) == 1
    assert np.hypot(*(det.centroids_px[0] - (cu, cv))) < 0.5


def test_clutter_is_reported_not_dropped():
    rng = np.random.default_rng(5)
    allc = random_centres(26, rng)
    markers, clutter = allc[:21], allc[21:]
    det = detect_markers(paint_scene(markers, 5.0, clutter_px=clutter, seed=3))
    assert len(det) == 26
    assert match(det.centroids_px, clutter).max() < 0.6


def test_empty_and_blank_images_give_fixed_shape_result():
    for img in (np.zeros((480, 640, 3), np.uint8), paint_scene(np.zeros((0, 2)), seed=4)):
        det = detect_markers(img)
        assert isinstance(det, Detections)
        assert det.centroids_px.shape == (0, 2) and det.areas_px.shape == (0,) and len(det) == 0


def test_area_and_shape_limits():
    rng = np.random.default_rng(7)
    img = textured_background(480, 640, rng)
    img = paint_discs(img, [[100.5, 100.25]], 5.0)       # marker
    img = paint_discs(img, [[300, 200]], 40.0)            # big blue thing (a shirt)
    img = paint_discs(img, [[500, 400]], 1.0)             # speck
    img[300:303, 50:150] = MARKER_RGB                      # thin blue line (cable)
    det = detect_markers(finish(img, rng))
    assert len(det) == 1 and np.hypot(*(det.centroids_px[0] - (100.5, 100.25))) < 0.5
    lo, hi = default_area_limits_px(320)
    assert lo < default_area_limits_px(640)[0] and hi == pytest.approx(default_area_limits_px(640)[1] / 4)


def test_learnt_model_adapts_to_dim_cyan_light():
    """Under a dim, greenish light the blue prior misses markers; the model
    learnt from the labelled markers finds them all again."""
    rng = np.random.default_rng(11)
    centres = random_centres(21, rng)
    dim = (25.0, 75.0, 70.0)  # blue paper under a dim greenish lamp
    img = finish(paint_discs(textured_background(480, 640, rng) * 0.45, centres, 5.5, colour=dim), rng)
    assert len(detect_markers(img)) < 21
    model = ColorModel.learn(img, centres)
    det = detect_markers(img, DetectorConfig(color_model=model))
    assert len(det) == 21 and match(det.centroids_px, centres).max() < 0.5
    again = ColorModel.from_dict(model.to_dict())
    assert again == model
    np.testing.assert_array_equal(again.score(img), model.score(img))


def test_color_model_validation_names_field():
    d = ColorModel().to_dict()
    d["d_max"] = "x"
    with pytest.raises(CalibrationError, match="color_model.d_max"):
        ColorModel.from_dict(d)
    with pytest.raises(CalibrationError, match="mean_rg"):
        ColorModel.from_dict({**ColorModel().to_dict(), "mean_rg": [1]})


def test_detector_config_validates_and_round_trips_the_calibration_block():
    for bad in (dict(min_area_px=0.0), dict(min_area_px=50.0, max_area_px=10.0), dict(max_aspect=0.5),
                dict(min_fill=1.5), dict(threshold=0.2, low_threshold=0.3), dict(low_threshold=0.0)):
        with pytest.raises(ValueError):
            DetectorConfig(**bad)
    # the block a calibration writes: only the colour model, the limits and the record fields
    cfg = DetectorConfig(min_area_px=5.0, max_area_px=900.0, marker_area_px=80.0, learn_radius_px=3.5)
    block = cfg.to_dict()
    assert list(block) == ["color_model", "min_area_px", "max_area_px", "marker_area_px", "learn_radius_px"]
    assert DetectorConfig.from_dict(block) == cfg
    tuned = DetectorConfig(min_area_px=5.0, max_area_px=900.0, threshold=0.6, split_merged=False)
    assert tuned.to_dict()["threshold"] == 0.6 and DetectorConfig.from_dict(tuned.to_dict()) == tuned
    # an old file's block (three keys and extra ones) loads
    old = {"color_model": ColorModel().to_dict(), "min_area_px": 12, "max_area_px": 700, "note": "x"}
    assert DetectorConfig.from_dict(old).area_limits_px(1280) == (12.0, 700.0)
    assert DetectorConfig().area_limits_px(320) == default_area_limits_px(320)
    for key, value, name in (("min_area_px", "small", "detector.min_area_px"),
                             ("max_area_px", 1.0, "detector.max_area_px"),
                             ("split_merged", 1, "detector.split_merged")):
        with pytest.raises(CalibrationError, match=name):
            DetectorConfig.from_dict({**old, key: value})
    with pytest.raises(CalibrationError, match="detector.color_model: missing"):
        DetectorConfig.from_dict({"min_area_px": 1, "max_area_px": 2})


def test_detector_config_limits_are_applied():
    rng = np.random.default_rng(7)
    img = finish(paint_discs(textured_background(480, 640, rng), [[100.5, 100.25], [300.0, 200.0]], [5.0, 9.0]), rng)
    assert len(detect_markers(img)) == 2
    assert len(detect_markers(img, DetectorConfig(max_area_px=150.0))) == 1


def test_bad_image_rejected():
    with pytest.raises(ValueError):
        detect_markers(np.zeros((10, 10), np.uint8))


def test_rendered_frames_unoccluded_markers_within_half_pixel():
    """Frames of H4's renderer (handtrack.synth): every marker whose disc is fully drawn
    (not partly hidden) and not touching another blob is found within 0.5 px; the
    visible clutter blobs are reported as extra blobs."""
    from handtrack.synth.clip import SyntheticClip
    from handtrack.synth.scene import SceneConfig

    checked = 0
    for motion, seed, frames in (("flex_ext", 1, (0, 30)), ("grasp", 2, (0, 45)), ("abd_add", 3, (40,))):
        clip = SyntheticClip(SceneConfig(motion=motion, seconds=2.0, seed=seed, n_clutter=6))
        for k in frames:
            res = clip.render_clean(k)
            frame = clip.frame(k)
            truth = clip.truth.pixels[k]
            det = detect_markers(frame.rgb)
            full = clip.truth.visible[k] & (res.disc_drawn_px >= 0.97 * res.disc_front_px)
            others = np.linalg.norm(truth[:, None] - truth[None], axis=2) + np.eye(21) * 1e9
            isolated = others[:, clip.truth.visible[k]].min(axis=1) > 16.0
            sel = full & isolated
            err = match(det.centroids_px, truth[sel])
            assert err.max() < 0.5, (motion, k, err)
            checked += int(sel.sum())
            assert len(det) >= int(full.sum()) + int(clip.truth.n_clutter_visible[k]) - 2
    assert checked >= 60


# --- foreshortened, small, touching markers; roi; a marker-ish background -------------------------

def paint_ellipses(img: np.ndarray, centres_px, axes_px, angles_rad, colour=MARKER_RGB,
                   *, supersample: int = 8) -> np.ndarray:
    """Blend ellipses (semi-axes (a, b) px, major axis at ``angle`` from +u) into float ``img``
    by pixel coverage (a disc seen at a slant: a foreshortened marker)."""
    out = img.copy()
    offs = (np.arange(supersample) + 0.5) / supersample - 0.5
    h, w = out.shape[:2]
    for (cu, cv), (a, b), ang in zip(np.reshape(centres_px, (-1, 2)), np.reshape(axes_px, (-1, 2)),
                                     np.ravel(angles_rad)):
        u0, u1 = max(int(np.floor(cu - a - 1)), 0), min(int(np.ceil(cu + a + 1)), w - 1)
        v0, v1 = max(int(np.floor(cv - a - 1)), 0), min(int(np.ceil(cv + a + 1)), h - 1)
        uu = np.arange(u0, u1 + 1)[None, :, None, None] + offs[None, None, None, :] - cu
        vv = np.arange(v0, v1 + 1)[:, None, None, None] + offs[None, None, :, None] - cv
        p = uu * np.cos(ang) + vv * np.sin(ang)
        q = -uu * np.sin(ang) + vv * np.cos(ang)
        cover = ((p / a) ** 2 + (q / b) ** 2 <= 1.0).mean(axis=(2, 3))
        patch = out[v0:v1 + 1, u0:u1 + 1]
        out[v0:v1 + 1, u0:u1 + 1] = patch * (1 - cover[..., None]) + np.asarray(colour) * cover[..., None]
    return out


def test_foreshortened_thin_markers_found_within_half_pixel():
    """Markers seen at a slant during flexion: ellipses only 2.4-3.2 px thick (the previous
    detector's opening erased such blobs)."""
    rng = np.random.default_rng(21)
    centres = random_centres(16, rng)
    a = rng.uniform(4.5, 7.0, len(centres))
    b = rng.uniform(1.2, 1.6, len(centres))
    ang = rng.uniform(0, np.pi, len(centres))
    img = finish(paint_ellipses(textured_background(480, 640, rng), centres, np.c_[a, b], ang), rng)
    det = detect_markers(img)
    assert len(det) == len(centres)
    assert match(det.centroids_px, centres).max() < 0.5


@settings(max_examples=12, deadline=None)
@given(st.floats(40, 600), st.floats(40, 440), st.floats(3.0, 7.0), st.floats(0.3, 1.0),
       st.floats(0, np.pi), st.integers(0, 10_000))
def test_single_ellipse_subpixel(cu, cv, a, ratio, ang, seed):
    rng = np.random.default_rng(seed)
    # at least the default minimum blob area (12 px at 640 wide) plus a margin: smaller
    # blobs are rejected as specks by design
    b = max(1.2, a * ratio, 14.0 / (np.pi * a))
    img = finish(paint_ellipses(textured_background(480, 640, rng), [[cu, cv]], [[a, b]], [ang]), rng)
    det = detect_markers(img)
    assert len(det) == 1
    assert np.hypot(*(det.centroids_px[0] - (cu, cv))) < 0.5


def test_small_far_markers_found():
    """Markers of 2.2-3 px radius (a far camera, a small hand) are kept; 1 px specks are not."""
    rng = np.random.default_rng(22)
    pts = random_centres(24, rng)
    img = paint_discs(textured_background(480, 640, rng), pts[:20], rng.uniform(2.2, 3.0, 20))
    img = paint_discs(img, pts[20:], 0.9)
    det = detect_markers(finish(img, rng))
    assert len(det) == 20
    assert match(det.centroids_px, pts[:20]).max() < 0.5


@pytest.mark.parametrize("gap_factor", [2.0, 1.75])
def test_touching_markers_are_split(gap_factor):
    """Two markers touching (centres 2 r apart) or overlapping (1.75 r) in a fist give two blobs
    near their centres, not one blob between them; with split_merged=False they give one."""
    rng = np.random.default_rng(23)
    r = 5.0
    pairs = np.array([[100.3, 120.6], [300.8, 260.1], [480.2, 380.7], [200.5, 400.2]])
    angles = rng.uniform(0, np.pi, len(pairs))
    offs = 0.5 * gap_factor * r * np.c_[np.cos(angles), np.sin(angles)]
    centres = np.concatenate([pairs + offs, pairs - offs])
    img = finish(paint_discs(textured_background(480, 640, rng), centres, r), rng)
    det = detect_markers(img)
    assert len(det) == len(centres)
    assert match(det.centroids_px, centres).max() < 1.0
    assert len(detect_markers(img, DetectorConfig(split_merged=False))) == len(pairs)


def test_roi_limits_the_search_and_keeps_image_coordinates():
    rng = np.random.default_rng(24)
    centres = random_centres(21, rng)
    img = paint_scene(centres, 5.0, seed=6)
    full = detect_markers(img)
    roi = (150.0, 100.0, 450.0, 380.0)
    inside = ((full.centroids_px[:, 0] > roi[0] + 8) & (full.centroids_px[:, 0] < roi[2] - 8)
              & (full.centroids_px[:, 1] > roi[1] + 8) & (full.centroids_px[:, 1] < roi[3] - 8))
    part = detect_markers(img, roi=roi)
    assert inside.sum() >= 3
    assert np.all((part.centroids_px >= np.array(roi[:2]) - 1) & (part.centroids_px <= np.array(roi[2:]) + 1))
    d = np.linalg.norm(full.centroids_px[inside][:, None] - part.centroids_px[None], axis=2).min(axis=1)
    assert d.max() < 1e-9
    empty = detect_markers(img, roi=(700, 500, 900, 600))
    assert empty.centroids_px.shape == (0, 2)
    with pytest.raises(ValueError, match="roi"):
        detect_markers(img, roi=(0, 0, np.nan, 10))


def test_marker_ish_background_does_not_flood_the_markers():
    """A bluish-grey table that the wide blue prior scores about 0.4 (below the seed threshold):
    the faint growth must not spread into it, so markers keep their size and sub-pixel centres."""
    rng = np.random.default_rng(25)
    base = np.empty((480, 640, 3))
    base[:] = (128.0, 130.0, 150.0)
    s_bg = ColorModel().score_values(np.array([[128, 130, 150]], np.uint8))[0]
    assert 0.3 < s_bg < 0.45
    centres = random_centres(21, rng)
    img = finish(paint_discs(base, centres, 5.0), rng, noise=2.0)
    det = detect_markers(img)
    assert len(det) == 21
    assert match(det.centroids_px, centres).max() < 0.5
    assert np.all(det.areas_px < 3 * np.pi * 25)


def test_exact_score_matches_the_table_within_quantisation():
    rng = np.random.default_rng(26)
    img = rng.integers(0, 256, (50, 60, 3), dtype=np.uint8)
    model = ColorModel()
    exact = model.score_values(img.reshape(-1, 3)).reshape(50, 60)
    table = model.score(img)
    assert exact.dtype == np.float32 and exact.min() >= 0 and exact.max() <= 1
    assert np.mean(np.abs(exact - table) < 0.25) > 0.97


def test_learnt_model_gives_no_score_to_a_grey_table_despite_blurred_edges():
    """Small, blurred markers on a grey table: a plain fit of the pixels around
    the markers stretches towards grey; the learnt model must still leave the
    table at zero score (else every frame floods with candidates)."""
    import cv2
    rng = np.random.default_rng(5)
    centres = random_centres(21, rng)
    table = np.empty((480, 640, 3))
    table[:] = (148.0, 144.0, 136.0)
    img = paint_discs(table, centres, 3.5)
    img = cv2.GaussianBlur(img.astype(np.float32), (0, 0), 1.2).astype(float)
    img = finish(img, rng)
    model = ColorModel.learn(img, centres, radius_px=3.5)
    assert float((model.score(img) > 0).mean()) < 0.02
    det = detect_markers(img, DetectorConfig(color_model=model))
    assert len(det) == 21 and match(det.centroids_px, centres).max() < 0.5


# --- fast paths of the detector: equal to the plain formulas ---------------------------------------

@functools.cache
def _model(learnt: bool) -> ColorModel:
    if not learnt:
        return ColorModel()
    return ColorModel(mean_rg=(0.181, 0.243), cov_rg=((0.00179, 0.00027), (0.00027, 0.00066)),
                      min_brightness=34.9, source="learnt")


@settings(max_examples=25, deadline=None)
@given(st.integers(1, 40), st.integers(1, 40), st.integers(0, 2 ** 32 - 1), st.booleans())
def test_coarse_score_equals_the_cell_table(h, w, seed, learnt):
    """The RGB565 lookup of coarse_score_u8 gives the 5-bit cell table's value of every pixel,
    and that is the maximum of the 6-bit score table over the cell (an upper bound of the table)."""
    model = _model(learnt)
    rng = np.random.default_rng(seed)
    img = rng.integers(0, 256, (h, w, 3), dtype=np.uint8)
    img[rng.random((h, w)) < 0.3] = (35, 70, 185)                 # some marker colour
    q = img.astype(np.int64) >> 3
    expected = model._coarse_lut[(q[..., 0] << 10) | (q[..., 1] << 5) | q[..., 2]]
    got = model.coarse_score_u8(img)
    assert got.dtype == np.uint8 and got.shape == (h, w)
    np.testing.assert_array_equal(got, expected)
    np.testing.assert_array_equal(model.coarse_score_u8(img[None]), expected[None])   # generic path
    np.testing.assert_array_equal(model.coarse_score_u8(img[:, ::-1]), expected[:, ::-1])   # a view
    assert np.all(got.astype(float) >= np.floor(model.score(img) * 255.0))


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 2 ** 32 - 1), st.booleans())
def test_score_values_is_the_documented_formula(seed, learnt):
    """score_values (float32, in place) against the model's formula in float64 on random colours."""
    model = _model(learnt)
    rng = np.random.default_rng(seed)
    rgb = rng.integers(0, 256, (500, 3)).astype(np.uint8)
    rgb[::4] = np.clip(rng.normal((35, 70, 185), 25, (125, 3)), 0, 255)
    got = model.score_values(rgb)
    x = rgb.astype(float)
    total = x.sum(axis=1)
    diff = x[:, :2] / np.maximum(total, 1e-6)[:, None] - np.array(model.mean_rg)
    d = np.sqrt(np.einsum("ni,ij,nj->n", diff, np.linalg.inv(np.array(model.cov_rg)), diff))
    want = np.clip((model.d_max - d) / (model.d_max - model.d_core), 0, 1) * (total >= 3 * model.min_brightness)
    assert got.dtype == np.float32 and got.shape == (500,)
    np.testing.assert_allclose(got, want, atol=2e-4)


def test_roi_at_the_border_and_empty_roi():
    """A box reaching past the image edges is clipped (same blobs as the clipped box); blobs of
    the whole image well inside a border box are found at the same centres; an empty or
    inverted box, or one smaller than 4x4 px, gives no blobs."""
    rng = np.random.default_rng(27)
    centres = np.array([[8.3, 9.6], [631.2, 470.4], [320.5, 6.7], [5.5, 300.2], [600.4, 240.8], [50.2, 60.7]])
    img = paint_scene(centres, 4.5, seed=7)
    full = detect_markers(img)
    assert len(full) == len(centres)
    for roi, clipped in (((-30.0, -20.0, 120.0, 140.0), (0, 0, 120, 140)),
                         ((500.0, 200.0, 700.0, 520.0), (500, 200, 640, 480))):
        a, b = detect_markers(img, roi=roi), detect_markers(img, roi=clipped)
        np.testing.assert_array_equal(a.centroids_px, b.centroids_px)
        np.testing.assert_array_equal(a.areas_px, b.areas_px)
        inside = np.all((full.centroids_px > np.array(clipped[:2]) + 8)
                        | (np.array(clipped[:2]) == 0), axis=1) & np.all(
            (full.centroids_px < np.array(clipped[2:]) - 8) | (np.array(clipped[2:]) == (640, 480)), axis=1)
        assert inside.sum() >= 1
        d = np.linalg.norm(full.centroids_px[inside][:, None] - a.centroids_px[None], axis=2).min(axis=1)
        assert d.max() < 1e-9
    for roi in ((100, 100, 100, 300), (300, 200, 100, 100), (10, 10, 13, 13), (640, 0, 700, 480)):
        det = detect_markers(img, roi=roi)
        assert len(det) == 0 and det.centroids_px.shape == (0, 2)


def test_non_contiguous_image_gives_the_same_blobs():
    """A view (e.g. BGR read as RGB via [..., ::-1], or a flipped image) is read like its copy."""
    rng = np.random.default_rng(28)
    centres = random_centres(21, rng)
    img = paint_scene(centres, 5.0, seed=8)
    flipped = img[:, ::-1]
    a = detect_markers(flipped, roi=(100, 50, 500, 400))
    b = detect_markers(np.ascontiguousarray(flipped), roi=(100, 50, 500, 400))
    assert len(a) >= 5
    np.testing.assert_array_equal(a.centroids_px, b.centroids_px)
    np.testing.assert_array_equal(a.scores, b.scores)


def test_tens_of_thousands_of_specks_and_markers():
    """More than 65535 one-pixel seeds (isolated bright blue pixels on a dark blue cloth): the
    labels no longer fit 16 bits; the specks are rejected and the markers in a clear part of the
    image are found exactly as when only that part is searched."""
    rng = np.random.default_rng(29)
    img = np.empty((480, 640, 3))
    img[:] = (6.0, 12.0, 30.0)                                    # dark: below the brightness floor
    img[0::2, 0::2] = MARKER_RGB                                  # a seed in every 2x2 cell
    img[300:420, 400:560] = (150.0, 120.0, 90.0)                 # a clear patch of table
    centres = np.array([[430.3, 330.6], [480.7, 350.2], [520.4, 390.9]])
    img = np.clip(np.rint(paint_discs(img, centres, 5.0)), 0, 255).astype(np.uint8)
    full = detect_markers(img)
    part = detect_markers(img, roi=(400, 300, 560, 420))
    assert len(part) == 3 and match(part.centroids_px, centres).max() < 0.5
    np.testing.assert_allclose(full.centroids_px, part.centroids_px, rtol=0, atol=1e-9)
    np.testing.assert_array_equal(full.areas_px, part.areas_px)


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2 ** 32 - 1), st.integers(5, 14), st.integers(5, 14))
def test_blobs_below_the_split_size_are_never_split(seed, h, w):
    """_split_parts needs two cores of radius MIN_SPLIT_RADIUS_PX: a blob with fewer than
    _MIN_SPLIT_SEEDS pixels is never cut (so the detector skips trying), while two touching discs
    are."""
    from handtrack.detect.detector import _MIN_SPLIT_SEEDS, _split_parts
    rng = np.random.default_rng(seed)
    blob = np.zeros((h, w), np.uint8)
    flat = blob.reshape(-1)
    flat[rng.permutation(h * w)[: min(h * w, _MIN_SPLIT_SEEDS - 1)]] = 1
    assert _split_parts(blob) == []
    yy, xx = np.mgrid[0:12, 0:22]
    pair = (((xx - 5.5) ** 2 + (yy - 5.5) ** 2 <= 25) | ((xx - 15.5) ** 2 + (yy - 5.5) ** 2 <= 25)).astype(np.uint8)
    assert pair.sum() >= _MIN_SPLIT_SEEDS and len(_split_parts(pair)) == 2
