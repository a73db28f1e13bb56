"""The hand segmentation of the depth surface term (handtrack/tracking/hand_segment.py and the
data-to-model points of surface_term.select_surface_data): the skin colour model, what it rejects, and
the far points that pull a finger the model holds away from its pixels."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from handtrack.model.conventions import JOINT_INDEX, SLICE_THETA, STATE_DIM
from handtrack.model.kinematics import named_pose_deg
from handtrack.model.surface import fallback_sizes, model_depth_mm
from handtrack.tracking.hand_segment import HandSegmentConfig, SkinColour, chroma
from handtrack.tracking.surface_term import (JOINT_PRIMITIVES, SurfacePixels, SurfaceTermConfig, refine_with_surface,
                                             select_surface_data, skin_samples, state_capsules)
from tests.fixtures.fk_clips import hand_setup

SKIN = np.array([0.86, 0.64, 0.52])          # the renderer's skin albedo
ORANGE = np.array([0.78, 0.30, 0.20])        # the grasped cylinder's
BLUE = np.array([0.10, 0.24, 0.74])          # a marker's / a pen's
GREY = np.array([0.62, 0.60, 0.55])          # the bar over the fingers / a table


def _shaded(albedo: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    """``n`` uint8 pixels of ``albedo`` under shading 0.35–1 and 3 DN noise."""
    shade = rng.uniform(0.35, 1.0, (n, 1))
    return np.clip(255 * albedo * shade + rng.normal(0, 3, (n, 3)), 0, 255).astype(np.uint8)


@settings(max_examples=30, deadline=None)
@given(st.floats(0.5, 1.0), st.tuples(*[st.integers(60, 250)] * 3))
def test_chroma_ignores_brightness(scale, rgb):
    """c(s · RGB) ≈ c(RGB): shading scales the channels alike (the +1 matters only near black)."""
    rgb = np.array(rgb, float)
    np.testing.assert_allclose(chroma(rgb * scale), chroma(rgb), atol=0.03)


def test_skin_model_learns_skin_and_rejects_object_marker_and_grey():
    rng = np.random.default_rng(0)
    skin = SkinColour()
    assert not skin.ready and skin.is_skin(_shaded(BLUE, 5, rng)).all()   # nothing learnt: no evidence
    # a frame's samples: skin with a few marker and edge pixels among them (the robust estimate drops them)
    samples = np.vstack([_shaded(SKIN, 300, rng), _shaded(BLUE, 15, rng), _shaded(GREY, 10, rng)])
    assert skin.learn(samples) and skin.ready
    assert skin.is_skin(_shaded(SKIN, 200, rng)).mean() > 0.95
    for other in (ORANGE, BLUE, GREY):
        assert skin.is_skin(_shaded(other, 200, rng)).mean() < 0.02
    assert not SkinColour().learn(_shaded(SKIN, 5, rng))                   # too few samples: nothing learnt


def test_config_is_validated():
    with pytest.raises(ValueError):
        HandSegmentConfig(reach_mm=0.0)
    with pytest.raises(ValueError):
        HandSegmentConfig(learn_rate=1.5)


# ---- a rendered frame: the model's skin in skin colour over a grey table -------------------------------

def _state(theta_rad: np.ndarray) -> np.ndarray:
    x = np.zeros(STATE_DIM)
    x[SLICE_THETA] = theta_rad
    return x


def _render(geometry, sizes, g, intr, x, table_mm=680.0, extra=None, table_albedo=GREY):
    """(depth uint16, rgb uint8) of the capsule model at ``x`` over a table; ``extra``: (capsules, albedo)
    of an object drawn in front where nearer."""
    vv, uu = np.mgrid[0:intr.height, 0:intr.width]
    pix = np.column_stack([uu.ravel(), vv.ravel()]).astype(float)
    z, _ = model_depth_mm(pix, intr, state_capsules(geometry, sizes, g, x))
    z = z[0]
    colour = np.where(np.isfinite(z)[:, None], 255 * SKIN * 0.8, 255 * table_albedo * 0.8)
    if extra is not None:
        caps, albedo = extra
        zo, _ = model_depth_mm(pix, intr, caps)
        front = zo[0] < np.minimum(z, table_mm)
        z = np.where(front, zo[0], z)
        colour[front] = 255 * albedo * 0.8
    depth = np.rint(np.minimum(z, table_mm)).reshape(intr.height, intr.width).astype(np.uint16)
    return depth, colour.reshape(intr.height, intr.width, 3).astype(np.uint8)


@pytest.fixture(scope="module")
def extended_index():
    """The index straight in the data (calibration pose), the prior holding it flexed by 55° at the MCP."""
    geometry, g, intr = hand_setup()
    sizes = fallback_sizes(geometry)
    theta = np.deg2rad(named_pose_deg("calibration"))
    x_true = _state(theta)
    j = JOINT_INDEX["index_mcp_flex"]
    x_prior = x_true.copy()
    x_prior[SLICE_THETA.start + j] += np.deg2rad(55.0)
    free = np.zeros(17, bool)
    free[[j, JOINT_INDEX["index_pip_flex"]]] = True
    return geometry, sizes, g, intr, x_true, x_prior, free


def _learnt_skin(geometry, sizes, g, intr, depth, rgb, x, free):
    skin = SkinColour()
    caps = state_capsules(geometry, sizes, g, x)
    measured = ~JOINT_PRIMITIVES[free].any(axis=0)
    assert skin.learn(skin_samples(depth, rgb, intr, caps, measured, SurfacePixels(), 4.0))
    return skin


def _data(extended_index, rgb_on: bool, off_silhouette: bool, extra=None, table_albedo=GREY):
    geometry, sizes, g, intr, x_true, x_prior, free = extended_index
    depth, rgb = _render(geometry, sizes, g, intr, x_true, extra=extra, table_albedo=table_albedo)
    skin = _learnt_skin(geometry, sizes, g, intr, depth, rgb, x_prior, free)
    caps = state_capsules(geometry, sizes, g, x_prior)
    seg = HandSegmentConfig(off_silhouette=off_silhouette)
    return select_surface_data(depth, intr, caps, JOINT_PRIMITIVES[free].any(axis=0), SurfacePixels(edge_jump_mm=0.0),
                               np.random.default_rng(0), rgb=rgb if rgb_on else None, skin=skin, segment=seg)


def test_skin_samples_come_from_the_hand_not_the_table(extended_index):
    geometry, sizes, g, intr, x_true, x_prior, free = extended_index
    depth, rgb = _render(geometry, sizes, g, intr, x_true)
    caps = state_capsules(geometry, sizes, g, x_true)
    samples = skin_samples(depth, rgb, intr, caps, ~JOINT_PRIMITIVES[free].any(axis=0), SurfacePixels(), 4.0)
    assert len(samples) > 100
    np.testing.assert_allclose(np.median(chroma(samples), axis=0), chroma(255 * SKIN * 0.8)[0], atol=0.02)


def test_a_point_on_the_fingers_extension_becomes_a_far_point_and_pulls_the_free_joint(extended_index):
    geometry, sizes, g, intr, x_true, x_prior, free = extended_index
    data = _data(extended_index, rgb_on=True, off_silhouette=True)
    assert len(data.far_points_mm) > 10
    j = SLICE_THETA.start + JOINT_INDEX["index_mcp_flex"]
    P = np.diag(np.full(STATE_DIM, 1e-6))
    P[j, j] = P[j + 2, j + 2] = np.deg2rad(30.0) ** 2
    cfg = SurfaceTermConfig(enabled=True, start_shift_sigma=0.0)
    out = refine_with_surface(geometry, sizes, g, intr, x_prior, P, free, data, cfg)
    err_before, err_after = abs(x_prior[j] - x_true[j]), abs(out.x[j] - x_true[j])
    assert err_after < 0.6 * err_before
    # without the far points (no colour: off the silhouette is an occluder) nothing pulls it back
    plain = _data(extended_index, rgb_on=False, off_silhouette=True)
    assert len(plain.far_points_mm) == 0
    out0 = refine_with_surface(geometry, sizes, g, intr, x_prior, P, free, plain, cfg)
    assert abs(out0.x[j] - x_true[j]) > 0.8 * err_before


@pytest.mark.parametrize("albedo, expect_kept", [(ORANGE, False), (BLUE, False), (SKIN, True)])
def test_an_object_where_the_finger_could_be_is_no_hand_unless_skin_coloured(extended_index, albedo, expect_kept):
    """A thin cylinder lying across the extended finger, just over it, where the flexed model finger is not:
    orange or blue it gives no points; skin-coloured it would (the colour test is what rejects it)."""
    from handtrack.model.surface import HandCapsules
    geometry, sizes, g, intr, x_true, x_prior, free = extended_index
    caps = state_capsules(geometry, sizes, g, x_true)
    mid = 0.5 * (caps.a_mm[0, 3] + caps.b_mm[0, 3])         # index proximal phalanx (chain 1, segment 0)
    along = caps.b_mm[0, 3] - caps.a_mm[0, 3]
    across = np.cross(along, [0.0, 0.0, 1.0])
    across /= np.linalg.norm(across)
    centre = mid - [0.0, 0.0, 20.0]                           # towards the camera, over the finger
    obj = HandCapsules((centre - 12 * across)[None, None], (centre + 12 * across)[None, None], np.array([6.0]))
    data = _data(extended_index, rgb_on=True, off_silhouette=True, extra=(obj, albedo))
    pts = np.vstack([data.points_mm, data.far_points_mm])
    from handtrack.model.surface import surface_distance_mm
    on_object = np.abs(surface_distance_mm(pts, obj).distance_mm[0]) < 2.0
    assert on_object.any() == expect_kept


def test_table_pixels_are_no_far_points(extended_index):
    """A skin-coloured table: the plane, not the colour, keeps it out (no far point within its margin)."""
    geometry, sizes, g, intr, x_true, x_prior, free = extended_index
    data = _data(extended_index, rgb_on=True, off_silhouette=True, table_albedo=SKIN)
    assert len(data.far_points_mm) and np.all(data.far_points_mm[:, 2] < 680.0 - SurfacePixels().table_margin_mm)
