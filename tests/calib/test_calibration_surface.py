"""The skin sizes measured at calibration (docs/calibration.md#surface-sizes): on rendered calibration
frames (handtrack.synth) against the renderer's radii, the ``"surface"`` block of calibration.json
(round trip, old files with the fall-backs, malformed blocks named), and the tracker built from it."""

from __future__ import annotations

import json

import numpy as np
import pytest

from handtrack.calib.calibration import (calibrate_from_pixels, calibration_from_dict, load_calibration,
                                         save_calibration, still_depth_mm)
from handtrack.errors import CalibrationError
from handtrack.model.surface import fallback_sizes

from fixtures.calibration_docs import mutated
from fixtures.scenes import hand_scene

N_DEPTH_FRAMES = 10                       # `handtrack calibrate --depth-frames` default


@pytest.fixture(scope="module", params=[(0, 1.0), (1, 1.25)], ids=["seed0", "thick"])
def rendered(request):
    """A calibration from the rendered first frame of a synthetic clip (the hand holds still at first)
    and its 10 depth frames, with the clip (its hand has the true radii)."""
    from handtrack.synth.clip import SyntheticClip
    from handtrack.synth.scene import SceneConfig

    seed, thickness = request.param
    clip = SyntheticClip(SceneConfig.from_options(motion="flex_ext", seconds=0.4, seed=seed,
                                                  finger_thickness=thickness, color_noise=False))
    frames = [clip.frame(k) for k in range(N_DEPTH_FRAMES)]
    assert np.abs(clip.pose.theta_rad[:N_DEPTH_FRAMES] - clip.pose.theta_rad[0]).max() == 0.0
    cal = calibrate_from_pixels(frames[0], clip.truth.pixels[0], clip.intrinsics, handedness=clip.config.handedness,
                                source="clip.oni", extra_depths=[f.depth for f in frames[1:]])
    return clip, cal


def test_radii_measured_at_calibration_match_the_renderer(rendered):
    """Tolerances as tests/model/test_surface.py (measured on one frame there, on 10 here)."""
    clip, cal = rendered
    sizes = cal.surface_sizes
    long = sizes.measured[1:]
    assert long.sum() >= 10
    err = (sizes.phalanx_radius_mm - clip.hand.radii_mm)[1:]
    assert abs(err[long].mean()) < 0.5
    assert np.median(np.abs(err[long])) < 0.6
    if clip.config.variety.finger_thickness != 1.0:             # closer than the fall-back on the thick hand
        fb_err = (fallback_sizes(clip.hand.geometry).phalanx_radius_mm - clip.hand.radii_mm)[1:]
        assert np.abs(err).mean() < 0.5 * np.abs(fb_err).mean()
    assert cal.to_dict()["surface"] == sizes.to_dict()


def test_still_depth_is_the_median_of_the_readings_per_pixel():
    a = np.array([[600, 0, 0], [700, 0, 5]], np.uint16)
    b = np.array([[604, 0, 650], [702, 0, 7]], np.uint16)
    c = np.array([[900, 0, 0], [0, 0, 9]], np.uint16)
    np.testing.assert_array_equal(still_depth_mm([a, b, c]), [[604, 0, 650], [701, 0, 7]])
    assert still_depth_mm([a]) is a


@pytest.fixture(scope="module")
def saved(tmp_path_factory):
    sc = hand_scene(seed=4)
    cal = calibrate_from_pixels(sc.frame, sc.pixels, sc.intrinsics, handedness="right", source="clip.oni")
    path = tmp_path_factory.mktemp("surface") / "calibration.json"
    save_calibration(cal, path)
    return cal, path


def test_surface_block_round_trips(saved):
    cal, path = saved
    doc = json.loads(path.read_text())
    assert set(doc["surface"]["phalanx_radius_mm"]) == {"thumb", "index", "middle", "ring", "little"}
    back = load_calibration(path).surface_sizes
    np.testing.assert_array_equal(back.phalanx_radius_mm, cal.surface_sizes.phalanx_radius_mm)
    np.testing.assert_array_equal(back.measured, cal.surface_sizes.measured)
    assert back.measured.any() and back.to_dict() == cal.surface_sizes.to_dict()


def test_old_file_without_the_block_loads_with_the_fallbacks(saved):
    cal, path = saved
    doc = json.loads(path.read_text())
    del doc["surface"]
    old = calibration_from_dict(doc)
    fb = fallback_sizes(old.geometry)
    np.testing.assert_array_equal(old.surface_sizes.phalanx_radius_mm, fb.phalanx_radius_mm)
    assert not old.surface_sizes.measured.any() and not old.surface_sizes.palm_measured
    doc["surface"] = {"palm_half_thickness_mm": 14.5}                  # a partial block: the rest falls back
    part = calibration_from_dict(doc).surface_sizes
    assert part.palm_half_thickness_mm == 14.5
    np.testing.assert_array_equal(part.phalanx_radius_mm, fb.phalanx_radius_mm)


@pytest.mark.parametrize("keys,value,field", [
    (("surface",), [1, 2], "surface"),
    (("surface", "phalanx_radius_mm"), [9.0] * 15, "surface.phalanx_radius_mm"),
    (("surface", "phalanx_radius_mm", "ring"), [8.0, 7.0], "surface.phalanx_radius_mm.ring"),
    (("surface", "phalanx_radius_mm", "index"), [8.0, -7.0, 6.0], "surface.phalanx_radius_mm.index"),
    (("surface", "phalanx_radius_mm", "thumb"), [8.0, "x", 6.0], "surface.phalanx_radius_mm.thumb"),
    (("surface", "phalanx_radius_mm", "pinky"), [8.0, 7.0, 6.0], "surface.phalanx_radius_mm.pinky"),
    (("surface", "phalanx_radius_measured", "middle"), [1, 0, 1], "surface.phalanx_radius_measured.middle"),
    (("surface", "palm_half_thickness_mm"), 0.0, "surface.palm_half_thickness_mm"),
    (("surface", "knuckle_radius_mm"), "9", "surface.knuckle_radius_mm"),
    (("surface", "thenar_radius_mm"), None, "surface.thenar_radius_mm"),
    (("surface", "fingertip_overhang_mm"), -1.0, "surface.fingertip_overhang_mm"),
    (("surface", "palm_measured"), "yes", "surface.palm_measured"),
])
def test_malformed_surface_block_is_refused_naming_the_field(saved, tmp_path, keys, value, field):
    _, path = saved
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps(mutated(json.loads(path.read_text()), keys, value)))
    with pytest.raises(CalibrationError, match=f"^{bad}: {field.replace('.', chr(92) + '.')}: "):
        load_calibration(bad)


def test_tracker_from_calibration_takes_the_measured_sizes(saved):
    from handtrack.tracking.tracker import Tracker
    cal, _ = saved
    assert Tracker.from_calibration(cal).surface_sizes is cal.surface_sizes
