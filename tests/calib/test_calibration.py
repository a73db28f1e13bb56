"""Calibration from labelled pixels on synthetic frames.

The frames are ``hand_scene`` (tests/fixtures/scenes.py): the hand model's calibration
posture drawn palm down over a textured table at a known ``g_w0c``, with depth; the
self-contradicting files are ``INCONSISTENT`` (tests/fixtures/calibration_docs.py).
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from drivers.base import Frame, Intrinsics
from handtrack.calib.calibration import (calibrate_from_pixels, calibration_from_dict, load_calibration,
    parse_points_csv, points_csv_text, read_points_csv, save_calibration, write_points_csv)
from handtrack.model.camera import backproject, marker_depths_mm
from handtrack.errors import CalibrationError, InputFileError

from fixtures.calibration_docs import INCONSISTENT, mutated, reprojected
from fixtures.cli import REPO
from fixtures.scenes import hand_scene, rotation_angle_deg



def test_depth_window_median_and_missing():
    depth = np.zeros((20, 30), np.uint16)
    depth[5:10, 5:10] = 600
    depth[7, 7] = 9000                                         # one outlier in the window
    depth[8, 8] = 603                                          # one close reading: averaged in
    z = marker_depths_mm(depth, np.array([[7.2, 6.8], [20.0, 15.0], [-3.0, 0.0]]))
    assert z[0] == pytest.approx(600 + 3 / 24) and np.isnan(z[1]) and np.isnan(z[2])


def test_depth_window_split_between_two_surfaces_is_nan_without_a_warning():
    import warnings
    depth = np.zeros((20, 30), np.uint16)
    depth[7, 7], depth[7, 8] = 600, 700                        # two readings, median 650 near neither
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        z = marker_depths_mm(depth, np.array([[7.5, 7.0], [20.0, 15.0]]))
    assert np.all(np.isnan(z))


def test_backproject_inverts_projection():
    intr = Intrinsics.default_for(640, 480)
    rng = np.random.default_rng(0)
    pts = rng.uniform([-200, -150, 400], [200, 150, 900], (50, 3))
    uv = np.stack([intr.fx * pts[:, 0] / pts[:, 2] + intr.cx, intr.fy * pts[:, 1] / pts[:, 2] + intr.cy], 1)
    np.testing.assert_allclose(backproject(uv, pts[:, 2], intr), pts, atol=1e-9)


@pytest.mark.parametrize("hand_scale,handedness,yaw,tilt", [
    (1.0, "right", -90.0, 0.0), (0.8, "left", -60.0, 8.0), (1.2, "right", -120.0, -5.0)])
def test_calibration_recovers_geometry_and_pose(hand_scale, handedness, yaw, tilt):
    sc = hand_scene(hand_scale=hand_scale, handedness=handedness, yaw_deg=yaw, tilt_deg=tilt, seed=3)
    cal = calibrate_from_pixels(sc.frame, sc.pixels, sc.intrinsics, handedness=handedness, source="synthetic")
    np.testing.assert_allclose(cal.geometry.link_lengths_mm, sc.geometry.link_lengths_mm, atol=2.0)
    assert np.linalg.norm(cal.g_w0c.T_mm - sc.g_w0c.T_mm) <= 2.0
    assert rotation_angle_deg(cal.g_w0c.R, sc.g_w0c.R) <= 1.0
    from handtrack.model.kinematics import named_pose_deg
    assert np.abs(cal.initial_angles_deg - named_pose_deg("calibration", handedness)).max() < 6.0
    assert cal.warnings == (), cal.warnings
    assert cal.detector.color_model.source == "learnt"


def test_missing_depth_names_marker():
    sc = hand_scene(seed=1)
    depth = sc.frame.depth.copy()
    u, v = np.rint(sc.pixels[7]).astype(int)
    depth[v - 8:v + 9, u - 8:u + 9] = 0
    frame = Frame(0, 0, sc.frame.rgb, depth)
    with pytest.raises(CalibrationError, match="INDEX_DIP"):
        calibrate_from_pixels(frame, sc.pixels, sc.intrinsics, handedness="right", source="x")


def test_small_depth_hole_at_a_marker_uses_the_skin_around_it():
    """A hole 9 px wide over INDEX_DIP: its depth is read from the skin within 6 px (the finger is
    wider than the marker), within a few mm of the depth without the hole, with a warning."""
    sc = hand_scene(seed=1)
    good = calibrate_from_pixels(sc.frame, sc.pixels, sc.intrinsics, handedness="right", source="x")
    depth = sc.frame.depth.copy()
    u, v = np.rint(sc.pixels[7]).astype(int)
    depth[v - 4:v + 5, u - 4:u + 5] = 0
    cal = calibrate_from_pixels(Frame(0, 0, sc.frame.rgb, depth), sc.pixels, sc.intrinsics,
                                handedness="right", source="x")
    assert any("INDEX_DIP" in w and "around it" in w for w in cal.warnings)
    assert not any("INDEX_DIP" in w and "around it" in w for w in good.warnings)
    assert abs(cal.points_mm[7, 2] - good.points_mm[7, 2]) < 6.0


def test_swapped_labels_warn_and_coincident_labels_fail():
    sc = hand_scene(seed=2)
    pix = sc.pixels.copy()
    pix[[6, 7]] = pix[[7, 6]]                                  # INDEX_PIP <-> INDEX_DIP
    cal = calibrate_from_pixels(sc.frame, pix, sc.intrinsics, handedness="right", source="x")
    assert any("INDEX_DIP" in w and "out of order" in w for w in cal.warnings), cal.warnings
    pix = sc.pixels.copy()
    pix[[5, 13]] = pix[[13, 5]]                                # INDEX_MCP <-> RING_MCP
    cal = calibrate_from_pixels(sc.frame, pix, sc.intrinsics, handedness="right", source="x")
    assert any("not in the order INDEX, MIDDLE, RING, LITTLE" in w for w in cal.warnings), cal.warnings
    cal = calibrate_from_pixels(sc.frame, sc.pixels, sc.intrinsics, handedness="left", source="x")
    assert any("is this a right hand" in w for w in cal.warnings), cal.warnings
    pix = sc.pixels.copy()
    pix[12] = pix[11] + 0.3
    with pytest.raises(CalibrationError, match="MIDDLE_DIP and MIDDLE_TIP"):
        calibrate_from_pixels(sc.frame, pix, sc.intrinsics, handedness="right", source="x")


def test_json_round_trip_and_validation(tmp_path):
    sc = hand_scene(seed=4)
    cal = calibrate_from_pixels(sc.frame, sc.pixels, sc.intrinsics, handedness="right", source="clip.oni")
    path = tmp_path / "calibration.json"
    save_calibration(cal, path)
    again = load_calibration(path)
    assert again.to_dict() == cal.to_dict()
    doc = json.loads(path.read_text())
    assert doc["format"] == "handtrack-calibration" and doc["version"] == 1
    assert set(doc["chains"]) == {"thumb", "index", "middle", "ring", "little"}
    assert again.detector.color_model == cal.detector.color_model
    # every corrupted field is named
    cases = [
        (("version",), 2, "version"),
        (("image_size",), [640], "image_size"),
        (("intrinsics", "fx"), -1, "intrinsics.fx"),
        (("source", "frame_index"), -2, "source.frame_index"),
        (("handedness",), "both", "handedness"),
        (("markers", "names"), ["WRIST"], "markers.names"),
        (("markers", "pixels"), [[1, 2]] * 20, "markers.pixels"),
        (("markers", "points_mm"), [[0, 0, "x"]] * 21, "markers.points_mm"),
        (("g_w0c", "R"), [[1, 0, 0], [0, 1, 0], [0, 0, 2]], "g_w0c.R"),
        (("chains", "ring", "link_lengths_mm"), [1, 2], "chains.ring.link_lengths_mm"),
        (("initial_angles_deg",), [0] * 16, "initial_angles_deg"),
        (("detector", "color_model", "d_max"), None, "detector.color_model.d_max"),
        (("detector", "min_area_px"), "small", "detector.min_area_px"),
    ]
    for keys, value, name in cases:
        bad = json.loads(path.read_text())
        node = bad
        for k in keys[:-1]:
            node = node[k]
        node[keys[-1]] = value
        with pytest.raises(CalibrationError, match=name.replace(".", r"\.")):
            calibration_from_dict(bad)
    bad = json.loads(path.read_text())
    del bad["chains"]["thumb"]
    with pytest.raises(CalibrationError, match="chains.thumb"):
        calibration_from_dict(bad)
    path.write_text(path.read_text()[:200])
    with pytest.raises(CalibrationError, match="not valid JSON"):
        load_calibration(path)
    with pytest.raises(InputFileError, match="not found"):
        load_calibration(tmp_path / "nope.json")


def test_points_csv_round_trip_and_errors(tmp_path):
    rng = np.random.default_rng(0)
    pix = rng.uniform(0, 400, (21, 2))
    write_points_csv(tmp_path / "p.csv", pix)
    np.testing.assert_allclose(read_points_csv(tmp_path / "p.csv"), pix, atol=1e-3)
    text = points_csv_text(pix)
    lines = text.splitlines()
    # order of rows does not matter
    shuffled = "\n".join([lines[0]] + lines[1:][::-1])
    np.testing.assert_allclose(parse_points_csv(shuffled), pix, atol=1e-3)
    with pytest.raises(InputFileError, match="missing marker.*LITTLE_TIP"):
        parse_points_csv("\n".join(lines[:-1]))
    with pytest.raises(InputFileError, match="line 3: unknown marker 'THUMB_CMC'"):
        parse_points_csv(text.replace("THUMB_TM", "THUMB_CMC"))
    with pytest.raises(InputFileError, match="given twice"):
        parse_points_csv(text + lines[1] + "\n")
    with pytest.raises(InputFileError, match="header"):
        parse_points_csv(text.replace("marker,u,v", "name,x,y"))
    with pytest.raises(InputFileError, match="must be numbers"):
        parse_points_csv(text.replace(lines[2], "THUMB_TM,abc,3"))


from hypothesis import given, settings, strategies as st  # noqa: E402
from hypothesis.extra.numpy import arrays  # noqa: E402


@settings(max_examples=40, deadline=None)
@given(arrays(np.float64, (21, 2), elements=st.floats(-1e4, 1e4, allow_nan=False)))
def test_points_csv_round_trips_exactly(pix):
    np.testing.assert_array_equal(parse_points_csv(points_csv_text(pix)), pix)


@settings(max_examples=40, deadline=None)
@given(st.integers(300, 4000), st.lists(st.integers(1, 12), max_size=12), st.integers(0, 24), st.integers(0, 24))
def test_depth_ignores_a_minority_of_outliers_and_holes(z, outliers, n_holes, seed):
    """Constant depth z in the 5×5 window with fewer than half of its readings replaced
    by far-off values or holes (0): the robust depth is exactly z."""
    rng = np.random.default_rng(seed)
    depth = np.full((9, 9), z, np.uint16)
    window = [(r, c) for r in range(2, 7) for c in range(2, 7)]
    picks = rng.permutation(len(window))[: min(12, len(outliers) + n_holes)]
    for k, idx in enumerate(picks):
        r, c = window[idx]
        depth[r, c] = 0 if k >= len(outliers) else z + 100 * outliers[k]
    assert marker_depths_mm(depth, np.array([[4.3, 3.8]]))[0] == z


# ---------------------------------------------------------------------------
# Loading checks that the file agrees with itself: every derived field is recomputed from markers.points_mm.


@pytest.fixture(scope="module")
def good_doc() -> dict:
    sc = hand_scene(seed=4)
    cal = calibrate_from_pixels(sc.frame, sc.pixels, sc.intrinsics, handedness="right", source="clip.oni")
    return json.loads(cal.to_json())


@pytest.mark.parametrize("keys,value,message", INCONSISTENT, ids=[".".join(c[0]) + f"-{i}"
                                                                   for i, c in enumerate(INCONSISTENT)])
def test_inconsistent_files_are_refused_naming_the_field(good_doc, tmp_path, keys, value, message):
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(mutated(good_doc, keys, value)))
    with pytest.raises(CalibrationError, match=f"^{path}: {message}"):
        load_calibration(path)


def test_consistent_files_load_also_when_rounded(good_doc, tmp_path):
    """A file written by us loads; so does one whose mm and px numbers were rounded to 3 decimals."""
    calibration_from_dict(good_doc)
    d = json.loads(json.dumps(good_doc))
    d["markers"]["points_mm"] = np.round(d["markers"]["points_mm"], 3).tolist()
    d["markers"]["pixels"] = np.round(d["markers"]["pixels"], 3).tolist()
    for block in d["chains"].values():
        block["base_T_mm"] = np.round(block["base_T_mm"], 3).tolist()
        block["link_lengths_mm"] = np.round(block["link_lengths_mm"], 3).tolist()
    d["g_w0c"]["T_mm"] = d["markers"]["points_mm"][0]
    assert calibration_from_dict(d).warnings == ()


def test_off_centre_principal_point_is_a_warning_once(good_doc, tmp_path):
    d = reprojected(good_doc, cx=good_doc["intrinsics"]["cx"] + 80.0)
    cal = calibration_from_dict(d)
    assert [w for w in cal.warnings if "intrinsics.cx" in w and "far from the image centre" in w], cal.warnings
    path = tmp_path / "c.json"
    save_calibration(cal, path)
    assert load_calibration(path).warnings == cal.warnings           # not added again on every load
    assert calibration_from_dict(reprojected(good_doc, cx=good_doc["intrinsics"]["cx"] + 20.0)).warnings == ()


@pytest.mark.parametrize("handedness,seed", [("right", 1), ("left", 2)])
def test_true_synthetic_calibrations_are_consistent(handedness, seed):
    from handtrack.synth.clip import SceneConfig, SyntheticClip
    from handtrack.synth.truth import calibration_dict
    from handtrack.synth.variety import randomize_scene
    for config in (SceneConfig(motion="grasp", seconds=0.2, handedness=handedness, seed=seed),
                   randomize_scene(seed + 10, seconds=0.2)):
        cal = calibration_from_dict(calibration_dict(SyntheticClip(config), "clip.oni"))
        assert cal.warnings == ()


SAMPLE_TRUTH = REPO / "recordings" / "sample_grasp.truth.calibration.json"


@pytest.mark.skipif(not SAMPLE_TRUTH.exists(), reason="sample recording not in the checkout")
def test_sample_recording_truth_calibration_loads():
    cal = load_calibration(SAMPLE_TRUTH)
    assert cal.handedness in ("right", "left") and cal.warnings == ()


@settings(max_examples=30, deadline=None)
@given(st.sampled_from(["thumb", "index", "middle", "ring", "little"]),
       st.sampled_from(["base_R", "base_T_mm", "link_lengths_mm"]),
       arrays(np.float64, 3, elements=st.floats(-1, 1)).filter(lambda v: np.linalg.norm(v) > 0.1),
       st.floats(0.02, 50.0))
def test_any_visible_change_of_a_chain_is_named(good_doc, chain, key, direction, size):
    """Moving a chain's base by ≥ 0.02 mm, turning it by ≥ 0.02 rad or changing a link by ≥ 0.02 mm
    (both directions) is refused, naming chains.<chain>.<key>."""
    block = good_doc["chains"][chain]
    u = direction / np.linalg.norm(direction)
    if key == "base_R":
        from scipy.spatial.transform import Rotation
        value = (Rotation.from_rotvec(u * min(size, 3.0)).as_matrix() @ np.asarray(block["base_R"])).tolist()
    elif key == "base_T_mm":
        value = (np.asarray(block["base_T_mm"]) + u * size).tolist()
    else:
        value = np.maximum(np.asarray(block["link_lengths_mm"]) + u * size, 0.5).tolist()
    with pytest.raises(CalibrationError, match=rf"^chains\.{chain}\.{key}: "):
        calibration_from_dict(mutated(good_doc, ("chains", chain, key), value))
