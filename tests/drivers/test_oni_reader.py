"""OniFileReader on OniWriter files: the frame-source protocol, seeking, and the seek-table-free path."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

from drivers.base import FrameSource
from drivers.oni import records as R
from drivers.oni.reader import OniFileReader
from fixtures.oni_files import synthetic_frames, write_file

N = 6


@pytest.fixture(scope="module")
def sample(tmp_path_factory):
    path = tmp_path_factory.mktemp("reader") / "s.oni"
    frames = synthetic_frames(48, 36, N, seed=11)
    write_file(path, frames, depth_codec="16zT", color_codec="none")
    return path, frames


def test_reader_is_a_frame_source_with_exact_counts(sample):
    path, frames = sample
    with OniFileReader(path) as r:
        assert isinstance(r, FrameSource)
        assert len(r) == r.frame_count == N and (r.width, r.height) == (48, 36)
        got = list(r)
    assert [f.index for f in got] == list(range(N))
    for f, (rgb, depth, ts) in zip(got, frames):
        np.testing.assert_array_equal(f.rgb, rgb)
        np.testing.assert_array_equal(f.depth, depth)
        assert f.timestamp_us == ts


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.lists(st.integers(0, N - 1), min_size=1, max_size=8))
def test_frame_k_by_seeking_equals_frame_k_read_sequentially(sample, order):
    path, frames = sample
    with OniFileReader(path) as r:
        for k in order:
            f = r.read(k)
            assert f.index == k and f.timestamp_us == frames[k][2]
            np.testing.assert_array_equal(f.depth, frames[k][1])
            np.testing.assert_array_equal(f.rgb, frames[k][0])


def test_iter_from_a_start_frame_and_bounds(sample):
    path, _ = sample
    with OniFileReader(path) as r:
        assert [f.index for f in r.iter(start=4)] == [4, 5]
        assert list(r.iter(start=N)) == []
        with pytest.raises(IndexError):
            r.read(N)
    with pytest.raises(ValueError, match="closed"):
        r.read(0)


def test_without_seek_tables_the_file_is_indexed_by_scanning(sample, tmp_path):
    """A NODE_ADDED that still says 'unknown frame count' (a Recorder killed mid-way) forces a scan."""
    path, frames = sample
    data = bytearray(path.read_bytes())
    with open(path, "rb") as f:
        header = R.read_file_header(f)
        for rh, fields in R.iter_records(f, len(data), header.record_header_size):
            if rh.type == R.RecordType.NODE_ADDED:
                node = R.decode_fields(rh, fields)
                new = R.node_added_fields(node.name, node.node_type, node.codec_id, R.UINT32_MAX, 0,
                                          R.UINT64_MAX, 0)
                start = rh.offset + rh.header_size
                data[start:start + len(new)] = new
    copy = tmp_path / "noseek.oni"
    copy.write_bytes(bytes(data))
    with OniFileReader(copy) as r:
        assert len(r) == N and r.complete
        np.testing.assert_array_equal(r.read(3).depth, frames[3][1])
