"""Issue 13's test: a closing fist on a synthetic clip (structured-light depth, colour registered) reaches
within 5° of its true MCP and PIP flexion with the depth surface term; without it the tracker holds the
hidden fingers at about two thirds of their flexion (docs/tracker.md#depth-surface-term)."""

from __future__ import annotations

import numpy as np
import pytest

from drivers.base import Frame
from handtrack.calib.calibration import calibrate_from_pixels
from handtrack.model.conventions import JOINT_INDEX, SLICE_THETA
from handtrack.synth.clip import SyntheticClip
from handtrack.synth.motions import default_seconds
from handtrack.synth.scene import SceneConfig
from handtrack.tracking.pipeline import TrackingRun
from handtrack.tracking.surface_term import SurfaceTermConfig
from handtrack.tracking.tracker import TrackerConfig

pytestmark = pytest.mark.slow

LONG = ("index", "middle", "ring", "little")
MCP = np.array([JOINT_INDEX[f"{f}_mcp_flex"] for f in LONG])
PIP = np.array([JOINT_INDEX[f"{f}_pip_flex"] for f in LONG])


@pytest.fixture(scope="module")
def fist_clip():
    clip = SyntheticClip(SceneConfig.from_options(motion="fist", seconds=default_seconds("fist"), seed=1,
                                                  sensor_depth="structured_light"))
    frames = list(clip)
    f0 = frames[0]
    cal = calibrate_from_pixels(Frame(0, f0.timestamp_us, f0.rgb, f0.depth), clip.truth.pixels[0], clip.intrinsics,
                                handedness="right", source="synth:fist")
    return frames, cal, np.rad2deg(clip.truth.theta_rad)


def _peak_errors(fist_clip, config: TrackerConfig) -> tuple[float, float]:
    frames, cal, truth = fist_clip
    run = TrackingRun(cal, config)
    est = np.rad2deg(np.array([run.step(f).estimate.x[SLICE_THETA] for f in frames]))
    err = np.abs(est.max(axis=0) - truth.max(axis=0))
    return float(err[MCP].mean()), float(err[PIP].mean())


@pytest.fixture(scope="module")
def peak_errors(fist_clip):
    """(MCP, PIP) peak errors with the term and without it."""
    on = _peak_errors(fist_clip, TrackerConfig(surface=SurfaceTermConfig(enabled=True)))
    off = _peak_errors(fist_clip, TrackerConfig(surface=SurfaceTermConfig(enabled=False)))
    return on, off


def test_the_clip_is_a_full_fist_and_the_default_tracker_stays_open(fist_clip, peak_errors):
    truth = fist_clip[2]
    assert truth[:, MCP].max(axis=0).mean() > 80 and truth[:, PIP].max(axis=0).mean() > 95
    _, (mcp_off, pip_off) = peak_errors
    assert mcp_off > 20.0 and pip_off > 20.0      # about two thirds of the flexion (issue 13)


def test_the_surface_term_brings_the_fist_closer_to_its_true_flexion(peak_errors):
    """What the term reaches today (docs/tracker.md#depth-surface-term: MCP peak error 49 → 14°, PIP 63 → 30°)."""
    (mcp, pip), (mcp_off, pip_off) = peak_errors
    assert mcp < 0.5 * mcp_off and pip < 0.75 * pip_off


@pytest.mark.xfail(strict=True, reason="issue 13's target is not reached yet: MCP/PIP peak errors ≈ 14/30° on "
                                       "this clip (docs/tracker.md#depth-surface-term); strict, so a pass turns "
                                       "it red and the mark goes with the fix")
def test_a_closing_fist_reaches_within_5_deg_of_its_true_flexion(peak_errors):
    (mcp, pip), (mcp_off, pip_off) = peak_errors
    assert mcp <= 5.0 and pip <= 5.0
    assert max(mcp_off, pip_off) > 5.0          # the test can fail: without the term the fist stays open
