"""ProcessPrefetch: the reader's frames, decoded in a worker process, and a clean shutdown in every case.

Recordings are small OniWriter files (48x36, 6 pairs, synthetic colour and depth
from ``test_oni_writer.synthetic_frames``); the reference is OniFileReader on the
same file. "Clean" means: the worker process has been reaped (no live child, no
zombie) and the shared-memory segment is gone from /dev/shm.
"""

from __future__ import annotations

import gc
import os
import signal
import time
import warnings

import pytest

from drivers.base import FrameSource
from drivers.errors import DriverError, OniFormatError
from drivers.oni import records as R
from drivers.oni.reader import OniFileReader
from drivers.prefetch import ProcessPrefetch
from fixtures.oni_files import synthetic_frames, write_file

N = 6
pytestmark = pytest.mark.filterwarnings("ignore::drivers.oni.reader.OniWarning")


@pytest.fixture(scope="module")
def recordings(tmp_path_factory):
    """{(depth codec, colour codec): path} of one 6-pair 48x36 recording per codec pair."""
    folder = tmp_path_factory.mktemp("prefetch")
    frames = synthetic_frames(48, 36, N, seed=5)
    out = {}
    for dc, cc in (("16zT", "jpeg"), ("16z", "none")):
        path = folder / f"{dc}_{cc}.oni"
        write_file(path, frames, depth_codec=dc, color_codec=cc)
        out[(dc, cc)] = path
    return out


@pytest.fixture
def sample(recordings):
    return recordings[("16zT", "jpeg")]


def reference(path, start=0):
    with OniFileReader(path) as r:
        return list(r.iter(start=start))


def assert_same_frames(got, expected):
    assert [f.index for f in got] == [f.index for f in expected]
    for g, e in zip(got, expected):
        assert (g.timestamp_us, g.depth_timestamp_us, dict(g.meta)) == (e.timestamp_us, e.depth_timestamp_us,
                                                                      dict(e.meta))
        for a, b in ((g.rgb, e.rgb), (g.depth, e.depth)):
            assert a.dtype == b.dtype and a.shape == b.shape and a.flags.c_contiguous
            assert a.tobytes() == b.tobytes()


def worker_state(p: ProcessPrefetch) -> tuple[int, str]:
    return p._process.pid, p._shm.name


def assert_cleaned_up(pid: int, shm_name: str) -> None:
    """The worker is reaped (its /proc entry is gone: neither running nor a zombie) and the segment unlinked."""
    deadline = time.monotonic() + 5.0
    while os.path.exists(f"/proc/{pid}") and time.monotonic() < deadline:
        time.sleep(0.01)
    assert not os.path.exists(f"/proc/{pid}"), f"worker {pid} still exists"
    assert shm_name.lstrip("/") not in os.listdir("/dev/shm")


@pytest.mark.parametrize("codecs", [("16zT", "jpeg"), ("16z", "none")])
@pytest.mark.parametrize("slots", [1, 3, 8])
def test_frames_are_the_readers_bitwise_and_in_order(recordings, codecs, slots):
    path = recordings[codecs]
    with ProcessPrefetch(path, slots=slots) as p:
        assert isinstance(p, FrameSource)
        state = worker_state(p)
        got = list(p)                          # kept all at once: the arrays are the consumer's own
    assert len(got) == N
    assert_same_frames(got, reference(path))
    assert len({id(f.rgb) for f in got}) == N
    assert_cleaned_up(*state)


def test_metadata_is_the_readers(sample):
    with OniFileReader(sample) as r, ProcessPrefetch(sample, start=2) as p:
        for name in ("width", "height", "fps", "intrinsics", "frame_count", "streams", "codecs", "path",
                     "max_depth_mm", "complete", "stream_frame_counts"):
            assert getattr(p, name) == getattr(r, name), name
        assert len(p) == len(r) == N and p.start_index == 2


def test_a_start_offset_gives_the_frames_from_there(sample):
    with ProcessPrefetch(sample, start=4) as p:
        got = list(p)
    assert_same_frames(got, reference(sample, start=4))
    assert [f.index for f in got] == [4, 5]
    with ProcessPrefetch(sample, start=N) as p:
        assert list(p) == []
    with pytest.raises(DriverError, match="start frame must be >= 0"):
        ProcessPrefetch(sample, start=-1)


def test_the_spawn_start_method_gives_the_same_frames(sample):
    with ProcessPrefetch(sample, slots=2, start_method="spawn") as p:
        state = worker_state(p)
        got = list(p)
    assert_same_frames(got, reference(sample))
    assert_cleaned_up(*state)


def test_a_replay_is_read_once(sample):
    with ProcessPrefetch(sample) as p:
        frames = iter(p)
        next(frames)
        with pytest.raises(DriverError, match="read once"):
            iter(p)
        assert [f.index for f in frames] == list(range(1, N))
        with pytest.raises(DriverError, match="closed"):       # the end of the pass closed it
            iter(p)


def test_an_early_break_stops_the_worker_and_frees_the_memory(sample):
    p = ProcessPrefetch(sample, slots=2)
    state = worker_state(p)
    for f in p:
        if f.index == 1:
            break                              # the generator is dropped: that alone closes the source
    assert f.index == 1
    assert_cleaned_up(*state)
    p.close()                                  # idempotent


def test_closing_before_reading_anything_does_not_hang(sample):
    for method in ("fork", "spawn"):
        p = ProcessPrefetch(sample, slots=1, start_method=method)
        state = worker_state(p)
        p.close()
        assert_cleaned_up(*state)


def test_garbage_collection_stops_the_worker(sample):
    p = ProcessPrefetch(sample, slots=1)        # never iterated: only the finalizer can stop it
    state = worker_state(p)
    del p
    gc.collect()
    assert_cleaned_up(*state)
    p = ProcessPrefetch(sample, slots=1)        # dropped mid-iteration
    state = worker_state(p)
    it = iter(p)
    next(it)
    del p, it
    gc.collect()
    assert_cleaned_up(*state)


def test_keyboard_interrupt_in_the_consumer_closes_the_source(sample):
    with pytest.raises(KeyboardInterrupt):
        with ProcessPrefetch(sample, slots=2) as p:
            state = worker_state(p)
            for f in p:
                if f.index == 2:
                    raise KeyboardInterrupt
    assert_cleaned_up(*state)


def test_the_worker_ignores_sigint_so_the_consumer_decides(sample):
    """Ctrl-C reaches the whole process group; the worker must not die of it mid-replay."""
    with ProcessPrefetch(sample, slots=1) as p:
        it = iter(p)
        first = next(it)
        os.kill(p._process.pid, signal.SIGINT)
        time.sleep(0.2)
        try:
            got = [first, *it]
        except KeyboardInterrupt:               # the worker's, forwarded: it did not ignore SIGINT
            pytest.fail("the prefetch worker was interrupted by SIGINT")
    assert_same_frames(got, reference(sample))


def test_a_killed_worker_is_an_error_not_a_hang(sample):
    p = ProcessPrefetch(sample, slots=1)
    state = worker_state(p)
    frames = iter(p)
    next(frames)
    os.kill(p._process.pid, signal.SIGKILL)
    with pytest.raises(DriverError, match="stopped unexpectedly"):
        list(frames)                            # the one frame in the ring may still arrive
    assert_cleaned_up(*state)


def damage_depth_payload(src, dst, k: int) -> None:
    """Copy ``src`` to ``dst`` with the depth payload of pair ``k`` overwritten by 0xFF bytes."""
    data = bytearray(src.read_bytes())
    with open(src, "rb") as f, OniFileReader(src) as r:
        depth_node = r.streams["depth"].node_id
        header = R.read_file_header(f)
        seen = 0
        for rh, _ in R.iter_records(f, len(data), header.record_header_size):
            if rh.type == R.RecordType.NEW_DATA and rh.node_id == depth_node:
                if seen == k:
                    data[rh.payload_offset:rh.payload_offset + rh.payload_size] = b"\xff" * rh.payload_size
                    break
                seen += 1
    dst.write_bytes(bytes(data))


def test_a_worker_error_reaches_the_consumer_with_its_class_and_message(sample, tmp_path):
    bad = tmp_path / "bad_frame_3.oni"
    damage_depth_payload(sample, bad, 3)
    with OniFileReader(bad) as r:
        before = [r.read(k) for k in range(3)]
        with pytest.raises(OniFormatError) as expected:
            r.read(3)
    got = []
    p = ProcessPrefetch(bad, slots=2)
    state = worker_state(p)
    with pytest.raises(OniFormatError) as raised:
        for f in p:
            got.append(f)
    assert_same_frames(got, before)             # the frames before the damage still arrive
    assert type(raised.value) is type(expected.value) and str(raised.value) == str(expected.value)
    assert (raised.value.path, raised.value.offset, raised.value.record) == (
        expected.value.path, expected.value.offset, expected.value.record)
    assert_cleaned_up(*state)


def test_a_truncated_recording_gives_the_frames_the_reader_gives(sample, tmp_path):
    cut = tmp_path / "cut.oni"
    data = sample.read_bytes()
    cut.write_bytes(data[: int(len(data) * 0.6)])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        expected = reference(cut)
        with ProcessPrefetch(cut) as p:
            got = list(p)
    assert 0 < len(expected) < N
    assert_same_frames(got, expected)


def test_opening_errors_are_the_readers_and_raised_at_construction(tmp_path):
    text = tmp_path / "notes.oni"
    text.write_text("not a recording\n" * 20)
    for path in (tmp_path / "missing.oni", text, tmp_path):
        with pytest.raises(OniFormatError) as expected:
            OniFileReader(path)
        with pytest.raises(OniFormatError) as raised:
            ProcessPrefetch(path)
        assert str(raised.value) == str(expected.value)


@pytest.mark.filterwarnings("ignore::drivers.openni2_device.DriverWarning")
def test_worker_starts_while_an_openni2_device_streams_in_this_process(sample):
    """The default start method must work with OpenNI2 loaded and its threads running."""
    from drivers.sources import open_device

    with open_device("Dummy") as cam:
        frames = iter(cam)
        next(frames)
        with ProcessPrefetch(sample, slots=2) as p:
            state = worker_state(p)
            got = list(p)
        next(frames)                            # the device still streams
    assert_same_frames(got, reference(sample))
    assert_cleaned_up(*state)
