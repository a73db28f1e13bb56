"""The frame loop (:mod:`handtrack.tracking.pipeline`): same answers as the tracker stepped by hand,
stops without reading ahead, the first-frame rule, gap counting, what smoothing keeps."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from drivers.base import Frame
from handtrack.calib.calibration import calibrate_from_pixels
from handtrack.detect.detector import detect_markers
from handtrack.errors import TrackingError
from handtrack.synth.clip import SyntheticClip
from handtrack.synth.scene import SceneConfig
from handtrack.tracking.estimate import QUALITY_FIELDS, TRACK_FIELDS
from handtrack.tracking.pipeline import (FrameGaps, TrackingRun, calibration_pose_holds, check_frame,
                                         track_frames)
from handtrack.tracking.tracker import Tracker, TrackerConfig


@pytest.fixture(scope="module")
def clip_and_cal():
    clip = SyntheticClip(SceneConfig(motion="grasp", seconds=0.7, n_clutter=2, seed=3))
    frames = list(clip)
    f0 = frames[0]
    cal = calibrate_from_pixels(Frame(0, f0.timestamp_us, f0.rgb, f0.depth), clip.truth.pixels[0], clip.intrinsics,
                                handedness="right", source="/recordings/grasp.oni")
    return frames, cal


def test_the_run_gives_the_estimates_of_the_tracker_stepped_by_hand(clip_and_cal):
    frames, cal = clip_and_cal
    tracker = Tracker.from_calibration(cal, TrackerConfig())
    by_hand = []
    for f in frames:
        roi = tracker.search_roi()
        det = detect_markers(f.rgb, cal.detector, roi=roi)
        by_hand.append(tracker.step(det.centroids_px, depth_mm=f.depth, timestamp_us=f.timestamp_us,
                                    frame_index=f.index, roi=roi))
    piped = list(track_frames(frames, cal))
    assert len(piped) == len(by_hand)
    for a, b in zip(piped, by_hand):
        np.testing.assert_array_equal(a.x, b.x)
        np.testing.assert_array_equal(a.labels, b.labels)
        assert (a.status, a.frame_index) == (b.status, b.frame_index)


def test_max_frames_stops_without_reading_another_frame(clip_and_cal):
    frames, cal = clip_and_cal
    read = []

    def source():
        for f in frames:
            read.append(f.index)
            yield f

    run = TrackingRun(cal)
    assert len(list(run.track(source(), max_frames=3))) == 3
    assert read == [0, 1, 2]
    assert run.stats.n_frames == 3 and run.stats.status_counts.sum() == 3


def test_the_first_frame_rule(clip_and_cal):
    frames, cal = clip_and_cal
    first = frames[0]
    assert calibration_pose_holds(cal, first, "/data/grasp.oni")          # same file name, same frame
    assert not calibration_pose_holds(cal, first, "/data/other.oni")
    assert not calibration_pose_holds(cal, first, None)                   # a live sensor
    assert not calibration_pose_holds(cal, dataclasses.replace(first, index=5), "grasp.oni")
    trusted = TrackingRun(cal, start="auto", recording="grasp.oni")
    searched = TrackingRun(cal, start="auto", recording="other.oni")
    trusted.step(first)
    searched.step(first)
    assert not trusted.tracker.reacquiring and searched.tracker.reacquiring
    with pytest.raises(ValueError, match="start"):
        TrackingRun(cal, start="guess")


def test_gaps_count_missing_numbers_and_whole_periods():
    gaps = FrameGaps(fps=30.0)
    period = 1e6 / 30
    for index, ts in ((0, 0), (1, period), (4, 4 * period), (5, 5 * period), (6, 8 * period), (7, 8.4 * period)):
        gaps.see(index, int(ts))
    assert gaps.skipped == 2 + 2     # frames 2, 3 never numbered; two periods lost before frame 6


def test_smoothing_keeps_what_the_file_needs(clip_and_cal):
    frames, cal = clip_and_cal
    with pytest.raises(ValueError, match="keep_history"):
        TrackingRun(cal).smoothed_fields()
    run = TrackingRun(cal, TrackerConfig(keep_history=True))
    estimates = list(run.track(frames))
    fields = run.smoothed_fields()
    given = {f.name for f in TRACK_FIELDS if f.name != "dip_deg"} | {f.name for f in QUALITY_FIELDS}
    assert set(fields) == given
    for f in TRACK_FIELDS + QUALITY_FIELDS:
        if f.name in fields:
            assert np.asarray(fields[f.name]).shape == (len(frames), *f.shape), f.name
    np.testing.assert_array_equal(fields["status"], [e.status for e in estimates])
    assert not np.array_equal(fields["angles_deg"], [e.angles_deg for e in estimates])   # smoothed


def test_a_frame_without_depth_is_an_error(clip_and_cal):
    frames, _ = clip_and_cal
    with pytest.raises(TrackingError, match="frame 0 lacks depth"):
        check_frame(dataclasses.replace(frames[0], depth=None), "clip")
