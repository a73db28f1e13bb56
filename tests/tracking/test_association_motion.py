"""Motion coherence: blobs followed from frame to frame, and the moving-clutter map that keeps a blob moving
unlike any marker off the hand (and off a hidden marker it passes)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from fixtures.fk_clips import make_fk_clip
from handtrack.filter.hand_filter import HandFilterConfig
from handtrack.model.conventions import N_MARKERS
from handtrack.tracking.blob_tracks import BlobTracks
from handtrack.tracking.clutter import ClutterConfig, MovingClutterMap, combine_log_ratios
from handtrack.tracking.tracker import Tracker, TrackerConfig

AREA = 640.0 * 480.0


def test_blob_tracks_follow_moving_and_still_blobs_and_forget_lost_ones():
    tracks = BlobTracks()
    for k in range(6):
        Y = np.array([[100.0 + 4.0 * k, 200.0], [300.0, 300.0]])   # one moves 4 px/frame, one lies still
        index = tracks.advance(Y, tracks.match(Y))
        assert index.tolist() == [0, 1]
    np.testing.assert_allclose(tracks.velocity_px[0], [4.0, 0.0], atol=0.3)
    np.testing.assert_allclose(tracks.predicted_px()[1], [300.0, 300.0])
    assert tracks.match(np.array([[124.0, 200.0], [340.0, 300.0]])).tolist() == [0, -1]   # a jump: no track
    for _ in range(4):                                              # the moving one vanishes
        tracks.advance(np.array([[300.0, 300.0]]), tracks.match(np.array([[300.0, 300.0]])))
        tracks.prune()
    assert len(tracks) == 1 and tracks.positions_px[0].tolist() == [300.0, 300.0]


def _certify(mm: MovingClutterMap, Y: np.ndarray, depth=None) -> None:
    """One confident frame in which every blob is clutter and lies in no free marker's gate."""
    mm.log_ratio(Y, depth)
    mm.update(Y, np.zeros(len(Y), np.int64), np.full((len(Y), N_MARKERS), 1e3), 13.8, np.ones(N_MARKERS, bool),
              certify=True, depth_mm=depth)


def test_a_certified_moving_blob_raises_the_clutter_density_where_it_goes_next():
    mm = MovingClutterMap(AREA)
    for k in range(5):
        _certify(mm, np.array([[100.0 + 5.0 * k, 200.0]]), np.array([640.0]))
    ahead = np.array([[125.0, 200.0], [125.0, 225.0]])              # where it will be, and 25 px off
    r = mm.log_ratio(ahead)
    assert r[0] > 7.0 and r[1] < 0.1
    # the blob continuing the track at its own depth is clutter all the more; at another depth less so
    same = mm.log_ratio(ahead[:1], np.array([641.0]))[0]
    other = mm.log_ratio(ahead[:1], np.array([560.0]))[0]
    assert same > r[0] + 3.0 and other < r[0]
    # taken as a marker, the track loses its count again frame by frame
    for _ in range(4):
        Y = np.array([[mm.tracks.predicted_px()[0, 0], 200.0]])
        mm.log_ratio(Y)
        mm.update(Y, np.array([3]), np.full((1, N_MARKERS), 0.5), 13.8, np.ones(N_MARKERS, bool), certify=True)
    assert mm.tracks.counts[0] < 3 and mm.log_ratio(np.array([[mm.tracks.predicted_px()[0, 0], 200.0]])) is None


def test_blobs_inside_a_free_gate_are_not_certified_unless_clearly_clutter():
    mm = MovingClutterMap(AREA)
    Y = np.array([[100.0, 100.0]])
    m2 = np.full((1, N_MARKERS), 1e3)
    m2[0, 4] = 2.0                                                   # marker 4 is free and could be it
    for _ in range(5):
        mm.log_ratio(Y)
        mm.update(Y, np.zeros(1, np.int64), m2, 13.8, np.ones(N_MARKERS, bool), certify=True,
                  clutter_posterior=np.array([0.6]))
    assert mm.tracks.counts[0] == 0
    mm.log_ratio(Y)
    mm.update(Y, np.zeros(1, np.int64), m2, 13.8, np.ones(N_MARKERS, bool), certify=True,
              clutter_posterior=np.array([0.995]))
    assert mm.tracks.counts[0] == 1
    assert combine_log_ratios(None, None) is None
    np.testing.assert_array_equal(combine_log_ratios(np.array([1.0, 0.0]), np.array([0.5, 2.0])), [1.0, 2.0])


def test_a_bead_rolling_across_a_hidden_fingertip_is_not_taken_for_it():
    """INDEX_TIP is hidden for 25 frames while a blue bead rolls (3 px/frame, 2D only so depth cannot
    tell) from beside the hand across where the tip is predicted: the moving map, which saw it move as
    clutter, keeps it off the tip; without the map it is taken for the tip."""
    clip = make_fk_clip(50, amount=0.6, period_s=4.0, wrist_amp=0.0, with_depth=False)
    hidden = range(20, 50)
    tip = clip.pixels[35, 8]
    meas = []
    for k, (m, lab) in enumerate(zip(clip.measurements, clip.labels)):
        keep = ~np.isin(lab - 1, [8]) if k in hidden else np.ones(len(m), bool)
        bead = tip + np.array([3.0 * (k - 35), 1.0])
        meas.append(np.vstack([m[keep], bead[None]]))
    cfg = TrackerConfig(filter=HandFilterConfig(use_depth=False))
    wrong = {}
    for moving in (False, True):
        tr = Tracker(clip.geometry, clip.g_w0c, clip.intrinsics, initial_angles_rad=clip.initial_angles_rad,
                     config=replace(cfg, clutter=ClutterConfig(moving_map=moving, static_map=False)))
        est = [tr.step(meas[k], timestamp_us=int(clip.timestamps_us[k]), frame_index=k) for k in range(len(meas))]
        wrong[moving] = sum(int(e.labels[-1] > 0) for e in est[20:])
        assert all(np.all(np.isfinite(e.angles_deg)) for e in est)
    assert wrong[True] == 0 and wrong[False] > 0, wrong


def test_an_established_track_coasts_through_a_short_gap_and_a_new_one_does_not():
    tracks = BlobTracks(established_count=3, coast_frames=15, coast_gate_px=2.0)
    for k in range(6):                                    # both move 3 px/frame; only track 0 is established
        Y = np.array([[100.0 + 3.0 * k, 200.0], [300.0 + 3.0 * k, 300.0]])
        tracks.advance(Y, tracks.match(Y))
    tracks.counts[:] = [5.0, 0.0]
    for _ in range(8):                                    # both vanish for 8 frames (behind the hand)
        tracks.advance(np.zeros((0, 2)), np.zeros(0, np.int64))
        tracks.prune()
    assert len(tracks) == 1 and tracks.n_missed[0] == 8
    back = np.array([[100.0 + 3.0 * 14 + 4.0, 202.0]])   # 4.5 px off the coasted prediction: continues it
    assert tracks.match(back).tolist() == [0]
    plain = BlobTracks()                                  # the default: every track is dropped after 3
    for k in range(6):
        Y = np.array([[100.0 + 3.0 * k, 200.0]])
        plain.advance(Y, plain.match(Y))
    plain.counts[:] = 5.0
    for _ in range(4):
        plain.advance(np.zeros((0, 2)), np.zeros(0, np.int64))
        plain.prune()
    assert len(plain) == 0


def test_a_certified_bead_that_vanishes_still_makes_clutter_where_it_comes_back():
    """A bead certified as clutter rolls under the hand (no blob for 8 frames) and comes back where its
    motion says, without a depth reading: with coasting the clutter density there is still high, wider
    than before the gap; without, the map has forgotten it."""
    ratios = {}
    for coast in (0, 15):
        mm = MovingClutterMap(AREA, ClutterConfig(moving_coast_frames=coast))
        for k in range(10):
            _certify(mm, np.array([[100.0 + 3.0 * k, 200.0]]), np.array([640.0]))
        before = mm.log_ratio(np.array([[130.0, 200.0]]))[0]
        for _ in range(8):
            _certify(mm, np.zeros((0, 2)))
        r = mm.log_ratio(np.array([[100.0 + 3.0 * 18 + 3.0, 201.0], [300.0, 400.0]]), np.array([np.nan, np.nan]))
        ratios[coast] = (before, r)
    assert ratios[0][1] is None
    before, r = ratios[15]
    assert 4.0 < r[0] < before and r[1] < 0.01


GONE = (33, 43)


def test_a_bead_that_comes_back_from_under_the_hand_next_to_a_hidden_tip_is_not_taken_for_it():
    """INDEX_TIP hidden from frame 20; a bead rolls (3 px/frame, 2D only) towards where the tip is predicted,
    is learnt as clutter, vanishes for 8 frames (under the hand) and comes back next to the tip's
    prediction: with the coasting track it stays clutter, without it the tip takes it."""
    clip = make_fk_clip(60, amount=0.6, period_s=4.0, wrist_amp=0.0, with_depth=False)
    tip = clip.pixels[45, 8]
    meas = []
    for k, (m, lab) in enumerate(zip(clip.measurements, clip.labels)):
        keep = ~np.isin(lab - 1, [8]) if k >= 20 else np.ones(len(m), bool)
        bead = tip + np.array([3.0 * (k - 45), 1.0])
        gone = GONE[0] <= k < GONE[1]
        meas.append(m[keep] if gone else np.vstack([m[keep], bead[None]]))
    cfg = TrackerConfig(filter=HandFilterConfig(use_depth=False))
    wrong = {}
    for coast in (0, 15):
        tr = Tracker(clip.geometry, clip.g_w0c, clip.intrinsics, initial_angles_rad=clip.initial_angles_rad,
                     config=replace(cfg, clutter=ClutterConfig(static_map=False, moving_coast_frames=coast)))
        est = [tr.step(meas[k], timestamp_us=int(clip.timestamps_us[k]), frame_index=k) for k in range(len(meas))]
        wrong[coast] = sum(int(e.labels[-1] == 9) for k, e in enumerate(est) if k >= GONE[1])
        assert all(np.all(np.isfinite(e.angles_deg)) for e in est)
    assert wrong[15] == 0 and wrong[0] > 0, wrong


def test_a_coasting_track_is_continued_only_at_its_depth_and_a_still_one_does_not_coast():
    tracks = BlobTracks(established_count=3, coast_frames=15, coast_gate_px=1.0, coast_depth_gate_mm=24.0,
                        coast_min_speed_px=1.0)
    for k in range(6):                           # a bead rolling on the table (640 mm), a still one beside it
        Y = np.array([[100.0 + 3.0 * k, 200.0], [300.0, 300.0]])
        tracks.advance(Y, tracks.match(Y), np.array([640.0, 650.0]))
    tracks.counts[:] = 5.0
    for _ in range(5):                           # both covered by the hand
        tracks.advance(np.zeros((0, 2)), np.zeros(0, np.int64))
        tracks.prune()
    assert len(tracks) == 1                      # the still one is dropped (the static map's business)
    back = np.array([[100.0 + 3.0 * 10, 200.0]])
    assert tracks.match(back, np.array([641.0])).tolist() == [0]       # the bead, at its depth
    assert tracks.match(back, np.array([560.0])).tolist() == [-1]      # a fingertip above it: not the bead
    assert tracks.match(back, np.array([np.nan])).tolist() == [0]      # no reading: by position alone
