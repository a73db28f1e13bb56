"""Calibration from labelled pixels on synthetic frames.

``hand_scene`` draws a frame of its own: the hand model's calibration posture
(H3's forward kinematics, ``synthetic_calibration_points``) placed palm down
under the camera at a known ``g_w0c``, skin-coloured fingers and palm over a
textured table, a blue disc (9 mm) at each marker's projection, and a depth
image with the table behind and each marker's true depth (plus 1 mm noise)
under its disc. Optional blue clutter discs lie on the table.
"""

from __future__ import annotations

import json
from dataclasses import dataclass

import cv2
import numpy as np
import pytest

from drivers.base import Frame, Intrinsics
from handtrack.calib.calibration import (calibrate_from_pixels, calibration_from_dict, load_calibration,
    parse_points_csv, points_csv_text, read_points_csv, save_calibration, write_points_csv)
from handtrack.model.camera import backproject, marker_depths_mm
from handtrack.model.conventions import CHAIN_MARKERS
from handtrack.errors import CalibrationError, InputFileError
from handtrack.model.geometry import HandGeometry, RigidTransform
from test_detector import finish, paint_discs

MARKER_DIAMETER_MM = 9.0


@dataclass(frozen=True)
class Scene:
    frame: Frame
    intrinsics: Intrinsics
    pixels: np.ndarray          # (21, 2) true marker projections
    points_mm: np.ndarray       # (21, 3) camera frame
    geometry: HandGeometry
    g_w0c: RigidTransform
    clutter_px: np.ndarray


def true_pose(yaw_deg: float, tilt_deg: float, T_mm) -> RigidTransform:
    """W0 → camera for a hand palm down under a camera looking down (Z of W0 towards the camera)."""
    a, t = np.radians(yaw_deg), np.radians(tilt_deg)
    x = np.array([np.cos(a), np.sin(a), 0.0])
    z = np.array([0.0, 0.0, -1.0])
    y = np.cross(z, x)
    R = np.column_stack([x, y, z])
    c, s = np.cos(t), np.sin(t)
    tilt = R @ np.array([[1, 0, 0], [0, c, -s], [0, s, c]]) @ R.T   # about W0's X axis
    return RigidTransform(tilt @ R, np.asarray(T_mm, float))


def hand_scene(*, hand_scale=1.0, handedness="right", yaw_deg=-90.0, tilt_deg=0.0,
               distance_mm=620.0, offset_px=(0.0, 40.0), n_clutter=0, clutter_near=False,
               seed=0, width=640, height=480, points_w0=None) -> Scene:
    from handtrack.model.kinematics import synthetic_calibration_points
    rng = np.random.default_rng(seed)
    intr = Intrinsics.default_for(width, height)
    p_w0 = synthetic_calibration_points(hand_scale, handedness) if points_w0 is None else points_w0
    geometry = HandGeometry.from_points_w0(p_w0, handedness)
    # put the hand's centre (≈ 80 mm along X) at the requested pixel offset from the image centre
    centre_w0 = np.array([80.0 * hand_scale, 0.0, 0.0])
    g0 = true_pose(yaw_deg, tilt_deg, np.zeros(3))
    target = np.array([offset_px[0] * distance_mm / intr.fx, offset_px[1] * distance_mm / intr.fy, distance_mm])
    g = RigidTransform(g0.R, target - g0.R @ centre_w0)
    pts = g.apply(p_w0)
    uv = np.stack([intr.fx * pts[:, 0] / pts[:, 2] + intr.cx, intr.fy * pts[:, 1] / pts[:, 2] + intr.cy], 1)
    table_mm = pts[:, 2].max() + 35.0
    low = cv2.GaussianBlur(rng.normal(0, 1, (height, width)).astype(np.float32), (0, 0), 6) * 120.0
    img = np.array([150.0, 120.0, 90.0]) + low[..., None] * np.array([1.0, 0.8, 0.6])   # wooden table
    skin = np.zeros((height, width), np.uint8)
    scale_px = intr.fx / distance_mm
    for idx in CHAIN_MARKERS.values():
        for a, b in zip((0,) + idx[:-1], idx):
            cv2.line(skin, tuple(np.rint(uv[a] * 4).astype(int)), tuple(np.rint(uv[b] * 4).astype(int)), 255,
                     max(3, int(16 * scale_px * hand_scale)), lineType=cv2.LINE_AA, shift=2)
    palm = np.rint(uv[[0, 1, 5, 9, 13, 17]]).astype(np.int32)
    cv2.fillConvexPoly(skin, cv2.convexHull(palm), 255)
    alpha = skin.astype(float)[..., None] / 255.0
    img = img * (1 - alpha) + np.array([200.0, 150.0, 125.0]) * alpha
    radius_px = MARKER_DIAMETER_MM / 2 * intr.fx / pts[:, 2]
    img = paint_discs(img, uv, radius_px)
    depth = np.full((height, width), table_mm, float)
    depth[skin > 0] = np.median(pts[:, 2]) + 5.0
    for (u, v), zz, r in zip(uv, pts[:, 2], radius_px):
        cv2.circle(depth, (int(round(u)), int(round(v))), int(np.ceil(r + 2)), float(zz), -1)
    clutter = np.zeros((0, 2))
    if n_clutter:
        far = []
        while len(far) < n_clutter:
            if clutter_near:
                c = uv[rng.integers(21)] + rng.uniform(-45, 45, 2)
            else:
                c = rng.uniform([15, 15], [width - 15, height - 15])
            dmin = np.min(np.hypot(*(uv - c).T))
            if dmin > 14 and all(np.hypot(*(c - q)) > 14 for q in far):
                far.append(c)
        clutter = np.array(far)
        img = paint_discs(img, clutter, rng.uniform(3.5, 6.0, len(clutter)), colour=(45.0, 65.0, 175.0))
        for u, v in clutter:
            if skin[int(round(v)), int(round(u))] == 0:
                cv2.circle(depth, (int(round(u)), int(round(v))), 8, table_mm - 2.0, -1)
    depth = np.rint(depth + rng.normal(0, 1.0, depth.shape)).astype(np.uint16)
    rgb = finish(img, rng)
    return Scene(Frame(0, 0, rgb, depth), intr, uv, pts, geometry, g, clutter)


def rotation_angle_deg(Ra: np.ndarray, Rb: np.ndarray) -> float:
    c = (np.trace(Ra.T @ Rb) - 1) / 2
    return float(np.degrees(np.arccos(np.clip(c, -1, 1))))


# ---------------------------------------------------------------------------


def test_depth_window_median_and_missing():
    depth = np.zeros((20, 30), np.uint16)
    depth[5:10, 5:10] = 600
    depth[7, 7] = 9000                                         # one outlier in the window
    depth[8, 8] = 603                                          # one close reading: averaged in
    z = marker_depths_mm(depth, np.array([[7.2, 6.8], [20.0, 15.0], [-3.0, 0.0]]))
    assert z[0] == pytest.approx(600 + 3 / 24) and np.isnan(z[1]) and np.isnan(z[2])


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


def _flip_z0(R) -> list:
    """The same frame turned 180° about x0: a rotation (det +1) whose z0 is −Z."""
    return (np.asarray(R) @ np.diag([1.0, -1.0, -1.0])).tolist()


def _scaled_point(doc, i, factor) -> list:
    """markers.points_mm with point i moved along its viewing ray (its pixel stays right)."""
    p = np.asarray(doc["markers"]["points_mm"], float)
    p[i] *= factor
    return p.tolist()


def _reprojected(doc, **intr) -> dict:
    """doc with new intrinsics and the pixels recomputed from the points (a consistent file)."""
    d = json.loads(json.dumps(doc))
    d["intrinsics"].update(intr)
    K = d["intrinsics"]
    p = np.asarray(d["markers"]["points_mm"], float)
    d["markers"]["pixels"] = np.stack([K["fx"] * p[:, 0] / p[:, 2] + K["cx"],
                                       K["fy"] * p[:, 1] / p[:, 2] + K["cy"]], 1).tolist()
    return d


# (field path, new value or function of the document, expected message regex)
INCONSISTENT = [
    (("chains", "index", "base_T_mm"), [0.0, 0.0, 99.0],
     r"chains\.index\.base_T_mm: \[0, 0, 99\] does not match the marker points: INDEX_MCP"),
    (("chains", "index", "base_R"), lambda d: _flip_z0(d["chains"]["index"]["base_R"]),
     r"chains\.index\.base_R: does not match the marker points .*z0 = W0's Z"),
    (("chains", "ring", "link_lengths_mm"), lambda d: (np.asarray(d["chains"]["ring"]["link_lengths_mm"]) * 1.1
                                                       ).tolist(),
     r"chains\.ring\.link_lengths_mm: .* does not match the marker points"),
    (("markers", "pixels"), lambda d: d["markers"]["pixels"][:2] + [[1e6, 5.0]] + d["markers"]["pixels"][3:],
     r"markers\.pixels\[2\] \(THUMB_MCP\): \(1e\+06, 5\) lies outside the 640x480 image"),
    (("markers", "pixels"), lambda d: d["markers"]["pixels"][:20] + [[320.0, 481.0]],
     r"markers\.pixels\[20\] \(LITTLE_TIP\).*outside"),
    (("markers", "pixels"), lambda d: d["markers"]["pixels"][:7] + [(np.asarray(d["markers"]["pixels"][7]) + 3
                                                                     ).tolist()] + d["markers"]["pixels"][8:],
     r"markers\.points_mm\[7\] \(INDEX_DIP\): projects to .* not to markers\.pixels\[7\]"),
    (("intrinsics", "fx"), lambda d: d["intrinsics"]["fx"] * 1.05, r"markers\.points_mm\[\d+\].*check the intrinsics"),
    (("intrinsics", "cx"), 700.0, r"intrinsics\.cx: principal point 700 px lies outside the 640x480 image"),
    (("intrinsics", "cy"), float("nan"), r"intrinsics\.cy: expected a finite number"),
    (("intrinsics", "cy"), 0, r"intrinsics\.cy: must be positive"),
    (("intrinsics", "width"), 320, r"intrinsics\.width: 320 differs from image_size"),
    (("markers", "points_mm"), lambda d: _scaled_point(d, 8, 1.02),
     r"chains\.index\.link_lengths_mm: .* does not match the marker points"),
    (("markers", "points_mm"), lambda d: _scaled_point(d, 0, 1.01), r"g_w0c\.T_mm: .* is not the WRIST point"),
    (("g_w0c", "R"), lambda d: _flip_z0(d["g_w0c"]["R"]),
     r"g_w0c\.R: does not match the wrist frame W0 built from markers\.points_mm"),
    (("g_w0c", "T_mm"), lambda d: (np.asarray(d["g_w0c"]["T_mm"]) + [0, 0, 5]).tolist(), r"g_w0c\.T_mm"),
    (("initial_angles_deg",), lambda d: d["initial_angles_deg"][:3] + [400.0] + d["initial_angles_deg"][4:],
     r"initial_angles_deg\[3\] \(thumb_mcp_flex\): 400° is outside"),
    (("initial_angles_deg",), lambda d: d["initial_angles_deg"] + [0.0], r"initial_angles_deg: expected shape \(17,\)"),
    (("initial_angles_deg",), lambda d: d["initial_angles_deg"][:16] + [float("inf")],
     r"initial_angles_deg\[16\]: not a finite number"),
]


def _mutated(doc: dict, keys, value) -> dict:
    bad = json.loads(json.dumps(doc))
    node = bad
    for k in keys[:-1]:
        node = node[k]
    node[keys[-1]] = value(bad) if callable(value) else value
    return bad


@pytest.mark.parametrize("keys,value,message", INCONSISTENT, ids=[".".join(c[0]) + f"-{i}"
                                                                   for i, c in enumerate(INCONSISTENT)])
def test_inconsistent_files_are_refused_naming_the_field(good_doc, tmp_path, keys, value, message):
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(_mutated(good_doc, keys, value)))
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
    d = _reprojected(good_doc, cx=good_doc["intrinsics"]["cx"] + 80.0)
    cal = calibration_from_dict(d)
    assert [w for w in cal.warnings if "intrinsics.cx" in w and "far from the image centre" in w], cal.warnings
    path = tmp_path / "c.json"
    save_calibration(cal, path)
    assert load_calibration(path).warnings == cal.warnings           # not added again on every load
    assert calibration_from_dict(_reprojected(good_doc, cx=good_doc["intrinsics"]["cx"] + 20.0)).warnings == ()


@pytest.mark.parametrize("handedness,seed", [("right", 1), ("left", 2)])
def test_true_synthetic_calibrations_are_consistent(handedness, seed):
    from handtrack.synth.clip import SceneConfig, SyntheticClip
    from handtrack.synth.truth import calibration_dict
    from handtrack.synth.variety import randomize_scene
    for config in (SceneConfig(motion="grasp", seconds=0.2, handedness=handedness, seed=seed),
                   randomize_scene(seed + 10, seconds=0.2)):
        cal = calibration_from_dict(calibration_dict(SyntheticClip(config), "clip.oni"))
        assert cal.warnings == ()


from pathlib import Path  # noqa: E402

SAMPLE_TRUTH = Path(__file__).resolve().parents[1] / "recordings" / "sample_grasp.truth.calibration.json"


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
        calibration_from_dict(_mutated(good_doc, ("chains", chain, key), value))
