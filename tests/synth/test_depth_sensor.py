"""The structured-light depth model: window matching, flying pixels, holes, Z² quantisation, misregistration.

Hand-made depth images (a table at 800 mm with a thin bar or a block at 700 mm) whose effect is known,
and synthetic clips (the option is off by default and leaves the frames as they were).
"""

from __future__ import annotations

import dataclasses

import cv2
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from handtrack.synth.depth_sensor import (
    KINECT_INVERSE_DEPTH_STEP_PER_MM, StructuredLightConfig, quantise_inverse_depth, structured_light_depth,
)

QUIET = StructuredLightConfig(flying_p=0.0, edge_hole_p=0.0, dropout_p=0.0, shift_px=(0, 0))
TABLE_MM, NEAR_MM = 800, 700


def _scene(bar_px: int = 3, block: bool = False) -> np.ndarray:
    z = np.full((120, 160), TABLE_MM, np.uint16)
    if block:
        z[40:80, 50:110] = NEAR_MM
    else:
        z[20:100, 80:80 + bar_px] = NEAR_MM
    return z


def _near(d: np.ndarray) -> np.ndarray:
    return (d > 0) & (np.abs(d.astype(float) - NEAR_MM) < 10)


def test_a_thin_bar_widens_over_the_correlation_window():
    out = structured_light_depth(_scene(3), np.random.default_rng(0), QUIET)
    width = _near(out)[40:80].sum(axis=1)
    h = QUIET.window_px // 2
    assert np.all(width > 3) and np.all(width <= 3 + 2 * h)
    # a bar thinner than the locking share of the window vanishes into the table
    thin = structured_light_depth(_scene(1), np.random.default_rng(0), dataclasses.replace(QUIET, near_share=0.5))
    assert not _near(thin)[40:80].any()


def test_a_block_grows_along_its_edges_but_not_at_its_corners():
    src = _scene(block=True)                                            # rows 40-79, columns 50-109
    out = _near(structured_light_depth(src, np.random.default_rng(0), QUIET))
    assert out[40:80, 50:110].all()
    assert out[39, 80] and out[80, 80] and out[60, 49] and out[60, 110]  # one pixel wider at mid-edges
    assert not out[38, 80] and not out[60, 47]
    assert not out[39, 49] and not out[39, 110] and not out[80, 49] and not out[80, 110]   # corners rounded


def test_flying_pixels_appear_only_at_depth_edges():
    src = _scene(block=True)
    cfg = dataclasses.replace(QUIET, flying_p=1.0)
    out = structured_light_depth(src, np.random.default_rng(1), cfg).astype(float)
    between = (out > NEAR_MM + 5) & (out < TABLE_MM - 5)
    assert between.sum() > 50
    edge = cv2.morphologyEx((src == NEAR_MM).astype(np.uint8), cv2.MORPH_GRADIENT, np.ones((3, 3), np.uint8))
    band = cv2.dilate(edge, np.ones((2 * cfg.window_px + 1,) * 2, np.uint8)) > 0
    assert not between[~band].any()
    flat = structured_light_depth(np.full((60, 80), TABLE_MM, np.uint16), np.random.default_rng(1), cfg)
    assert np.ptp(flat[(flat > 0)]) <= 4


@settings(max_examples=30, deadline=None)
@given(st.floats(500.0, 3900.0))
def test_quantisation_step_grows_with_depth_squared(z):
    q = KINECT_INVERSE_DEPTH_STEP_PER_MM
    level = np.round(1.0 / (q * z))
    step = 1.0 / (q * (level - 1)) - 1.0 / (q * level)
    assert step == pytest.approx(q * z * z, rel=0.05)
    zq = quantise_inverse_depth(np.array([z]))[0]
    assert abs(zq - z) <= 0.55 * step + 1e-9
    levels = np.unique(quantise_inverse_depth(np.linspace(z - 3 * q * z * z, z + 3 * q * z * z, 400)))
    assert len(levels) in (6, 7, 8)


def test_quantised_output_has_the_kinect_resolution():
    cfg = dataclasses.replace(QUIET, window_px=1)
    steps = []
    for z in (1000.0, 3000.0):
        ramp = np.tile(np.linspace(z - 100, z + 100, 2000), (3, 1)).astype(np.uint16)
        levels = np.unique(structured_light_depth(ramp, np.random.default_rng(0), cfg))
        steps.append(np.diff(levels).mean())
    assert steps[0] == pytest.approx(2.85, abs=0.3)                 # Khoshelham & Elberink: 2.85 mm at 1 m
    assert steps[1] / steps[0] == pytest.approx(9.0, rel=0.1)       # ∝ Z²


@pytest.mark.parametrize("shift", [(1, 0), (3, -2), (-2, 1)])
def test_misregistration_shifts_the_image_by_the_asked_pixels(shift):
    src = _scene(block=True)
    cfg = dataclasses.replace(QUIET, window_px=1, shift_px=shift)
    out = structured_light_depth(src, np.random.default_rng(0), cfg)
    ref = structured_light_depth(src, np.random.default_rng(0), dataclasses.replace(cfg, shift_px=(0, 0)))
    du, dv = shift
    np.testing.assert_array_equal(out[max(dv, 0):120 + min(dv, 0), max(du, 0):160 + min(du, 0)],
                                  ref[max(-dv, 0):120 - max(dv, 0), max(-du, 0):160 - max(du, 0)])
    vv, uu = np.nonzero(_near(out))
    vr, ur = np.nonzero(_near(ref))
    assert (uu.mean() - ur.mean(), vv.mean() - vr.mean()) == pytest.approx(shift, abs=1e-9)


def test_same_seed_same_output_and_dropouts_are_random():
    src = _scene(block=True)
    a = structured_light_depth(src, np.random.default_rng(5))
    b = structured_light_depth(src, np.random.default_rng(5))
    c = structured_light_depth(src, np.random.default_rng(6))
    np.testing.assert_array_equal(a, b)
    assert np.any(a != c)
    assert 0.0 < np.mean(a == 0) < 0.05


def test_bad_parameters_are_rejected():
    with pytest.raises(ValueError, match="window_px"):
        StructuredLightConfig(window_px=6)
    with pytest.raises(ValueError, match="flying_p"):
        StructuredLightConfig(flying_p=0.8, edge_hole_p=0.5)


# -- in a clip -------------------------------------------------------------------------------------

def test_default_clip_depth_is_the_renderers_sensor_and_the_option_adds_the_model():
    from handtrack.synth.clip import SyntheticClip
    from handtrack.synth.scene import SceneConfig

    base = SceneConfig(motion="flex_ext", seconds=0.2, seed=2)
    assert base.imaging.sensor_depth == "ideal"
    clip = SyntheticClip(base)
    k = 3
    frame = clip.frame(k)
    # the default frame is exactly the renderer's sensor model, as before the option existed
    res = clip.render_clean(k)
    rng = np.random.default_rng([base.seed, 7, k])
    clip.sensor.rgb(res.colour, rng)
    np.testing.assert_array_equal(frame.depth, clip.sensor.depth(res.z_mm, rng))
    sl = SyntheticClip(base.replace(sensor_depth="structured_light")).frame(k)
    np.testing.assert_array_equal(sl.rgb, frame.rgb)
    np.testing.assert_array_equal(sl.depth, structured_light_depth(frame.depth, np.random.default_rng([2, 13, k])))
    assert np.mean(sl.depth != frame.depth) > 0.2
    with pytest.raises(ValueError, match="sensor_depth"):
        SceneConfig.from_options(sensor_depth="tof")


@pytest.mark.slow
def test_synth_option_reaches_the_scene(tmp_path, cli):
    import json

    from handtrack.io.trackio import read_track

    outs = {}
    for mode in ("ideal", "structured-light"):
        out = tmp_path / f"{mode}.oni"
        res = cli("synth", "-o", out, "--motion", "tapping", "--seconds", "0.2", "--sensor-depth", mode)
        assert res.returncode == 0, res.stderr
        outs[mode] = out
        cfg = json.loads(read_track(tmp_path / f"{mode}.truth.h5").attrs["synthetic"])
        assert cfg["sensor_depth"] == mode.replace("-", "_")
    assert outs["ideal"].read_bytes() != outs["structured-light"].read_bytes()
    bad = cli("synth", "-o", tmp_path / "x.oni", "--sensor-depth", "tof")
    assert bad.returncode == 2 and "Traceback" not in bad.stderr
