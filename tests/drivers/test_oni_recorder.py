"""Files from OpenNI2's own Recorder (Dummy device): our reader against OpenNI2's player, and the repair."""

from __future__ import annotations

import subprocess

import numpy as np
import pytest

from drivers.oni.player_dump import player_frames
from drivers.oni.reader import OniFileReader
from drivers.oni.repair import ensure_playable, plan_repairs
from fixtures.openni2_recordings import record_pair_with_copies

N_FRAMES = 8
pytestmark = pytest.mark.filterwarnings("ignore:.*no field of view recorded")


@pytest.fixture(scope="module")
def recordings(tmp_path_factory):
    """Raw Recorder files and copies the tests repair: {"lossless": (raw, copy), "lossy": (...)}."""
    return record_pair_with_copies(tmp_path_factory.mktemp("recorder"), frames=N_FRAMES)


@pytest.mark.parametrize("name, codecs", [("lossless", {"color": "none", "depth": "16zT"}),
                                          ("lossy", {"color": "jpeg", "depth": "16zT"})])
def test_reader_matches_openni2_player_frame_for_frame(recordings, name, codecs):
    raw, fixed = recordings[name]
    repairs = ensure_playable(fixed)
    assert len(repairs) == 2 and all("cropping" in m for m in repairs)
    assert ensure_playable(fixed) == []                       # idempotent
    played = player_frames(fixed, timeout=120)
    assert int(played["color_count"]) == int(played["depth_count"]) == N_FRAMES
    for path in (raw, fixed):                                  # the raw file reads the same
        with OniFileReader(path) as reader:
            assert len(reader) == N_FRAMES and reader.codecs == codecs
            assert reader.intrinsics.source.startswith("default:")   # Dummy records no FOV
            for k, frame in enumerate(reader):
                assert frame.index == k
                np.testing.assert_array_equal(frame.rgb, played["color"][k])
                np.testing.assert_array_equal(frame.depth, played["depth"][k])
                assert frame.timestamp_us == played["color_ts"][k]
                assert frame.depth_timestamp_us == played["depth_ts"][k]
                assert frame.meta["color_frame"] == played["color_frame"][k] == k + 1


def test_seeking_equals_sequential_reading_on_recorder_files(recordings):
    raw, _ = recordings["lossless"]
    with OniFileReader(raw) as reader:
        sequential = list(reader)
        for k in (5, 0, 7, 3, 3):
            f = reader.read(k)
            np.testing.assert_array_equal(f.rgb, sequential[k].rgb)
            np.testing.assert_array_equal(f.depth, sequential[k].depth)
        assert [f.index for f in reader.iter(start=6)] == [6, 7]


def test_repair_keeps_every_record_and_offset_consistent(recordings):
    raw, fixed = recordings["lossy"]
    ensure_playable(fixed)
    _, raw_recs, _, problems = plan_repairs(raw)
    _, fixed_recs, inserts, _ = plan_repairs(fixed)
    assert len(problems) == 2 and inserts == {}
    assert len(fixed_recs) == len(raw_recs) + 2
    with OniFileReader(fixed) as reader:
        assert reader.complete and reader.damage is None
        assert reader.properties["Image"]["xnCropping"] == {"enabled": False, "x": 0, "y": 0,
                                                            "width": 0, "height": 0}


@pytest.mark.slow
def test_the_raw_recorder_file_does_not_play_in_openni2(recordings):
    """Why the repair exists: OpenNI2's player delivers no frame of the unrepaired file."""
    raw, _ = recordings["lossless"]
    with pytest.raises((RuntimeError, subprocess.TimeoutExpired)):
        player_frames(raw, limit=1, timeout=10, streams=("color",))
