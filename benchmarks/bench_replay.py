"""Replay throughput through OpenNI2's player: frames/s of colour + depth decoded into numpy.

Usage: ``.venv/bin/python benchmarks/bench_replay.py [--frames N] [--repeat R] [--python-player]``
or ``OMP_NUM_THREADS=1 .venv/bin/python benchmarks/bench_replay.py --prefetch [--frames 300] [--burn-ms 3]``

Rows: recordings made by OpenNI2's own Recorder from the Dummy device
(320x240, lossless and lossy), and, when ``drivers.oni.writer`` is present,
640x480 files written by it (the Xtion's resolution; lossless and JPEG).
Each row is the best of ``R`` full passes. ``--prefetch`` instead times the
pure-Python reader against :class:`drivers.prefetch.ProcessPrefetch` (and the
reader in a background thread, as ``track`` used to) on one 640x480
JPEG/16zT file, with a consumer that does nothing and with one that burns
``--burn-ms`` of Python/numpy work per frame (the tracker's share): run it with
``OMP_NUM_THREADS=1``. The table helpers
(:func:`time_replay`, :func:`bench_row`, :func:`format_table`) are importable
so other benchmarks can add rows (e.g. the pure-Python reader).
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys
import tempfile
import time
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Iterable

import numpy as np

REPO = Path(__file__).resolve().parents[1]


@dataclass(frozen=True)
class BenchRow:
    """One table row: ``frames`` pairs read in ``seconds`` (best pass) -> ``fps``."""

    recording: str
    player: str
    size: str
    codecs: str
    frames: int
    seconds: float

    @property
    def fps(self) -> float:
        return self.frames / self.seconds if self.seconds > 0 else float("inf")


def time_replay(open_source: Callable[[], Iterable], *, repeat: int = 3) -> tuple[int, float]:
    """(frames, best seconds) over ``repeat`` full passes reading every pair into numpy.

    The clock runs from the first ``next()`` to the last frame: opening and closing
    (OpenNI2's close waits a frame period on purpose) are not counted. Each frame's
    arrays are touched (one row summed) so lazily decoded data is really decoded.
    """
    best, frames = float("inf"), 0
    for _ in range(repeat):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            source = open_source()
            try:
                n = 0
                t0 = time.perf_counter()
                for f in source:
                    int(f.rgb[0].sum()) + int(f.depth[0].sum())
                    n += 1
                elapsed = time.perf_counter() - t0
            finally:
                source.close()
        best, frames = min(best, elapsed), n
    return frames, best


def bench_row(recording: str, path: str | os.PathLike[str], *, player: str = "openni2", codecs: str = "?",
              repeat: int = 3) -> BenchRow:
    """Time ``drivers.sources.open_replay(path, player=player)``."""
    from drivers.sources import open_replay

    frames, seconds = time_replay(lambda: open_replay(path, player=player), repeat=repeat)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        with open_replay(path, player=player) as src:
            size = f"{src.width}x{src.height}"
    return BenchRow(recording, player, size, codecs, frames, seconds)


def format_table(rows: Iterable[BenchRow]) -> str:
    """A fixed-width text table, one line per row."""
    head = f"{'recording':<34} {'player':<8} {'size':<8} {'codecs (colour/depth)':<22} {'frames':>6} {'s':>7} {'frames/s':>9}"
    lines = [head, "-" * len(head)]
    for r in rows:
        lines.append(f"{r.recording:<34} {r.player:<8} {r.size:<8} {r.codecs:<22} {r.frames:>6d} "
                     f"{r.seconds:>7.3f} {r.fps:>9.1f}")
    return "\n".join(lines)


def _codecs(path: Path) -> str:
    try:
        from drivers.oni.reader import OniFileReader

        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            with OniFileReader(path) as reader:
                c = reader.codecs
        return f"{c.get('color', '?')}/{c.get('depth', '?')}"
    except Exception:
        return "?"


def _synthetic(k: int, width: int, height: int) -> tuple[np.ndarray, np.ndarray]:
    """A smooth scene with a moving disc (compresses like a camera image, unlike noise)."""
    y, x = np.mgrid[0:height, 0:width]
    cx, cy = width / 2 + 100 * np.cos(k / 15), height / 2 + 60 * np.sin(k / 15)
    disc = (x - cx) ** 2 + (y - cy) ** 2 < 40 ** 2
    rgb = np.stack([(x * 255 // width), (y * 255 // height), np.full_like(x, 90)], axis=-1).astype(np.uint8)
    rgb[disc] = (30, 60, 200)
    depth = (900 + 0.5 * x + 0.3 * y).astype(np.uint16)
    depth[disc] = 600
    return rgb, depth


def make_recordings(folder: Path, frames: int) -> list[tuple[str, Path]]:
    sys.path.insert(0, str(REPO / "tests"))
    from openni2_recordings import record_with_openni2
    from drivers.oni.repair import ensure_playable

    out = []
    for name, lossy in (("Recorder/Dummy lossless", False), ("Recorder/Dummy lossy", True)):
        path = folder / f"dummy_{'lossy' if lossy else 'lossless'}.oni"
        record_with_openni2(path, frames=frames, lossy=lossy)
        ensure_playable(path)
        out.append((name, path))
    try:
        from drivers.oni.writer import OniWriter
    except ImportError:
        return out
    for name, color_codec in (("OniWriter 640x480 lossless", "none"), ("OniWriter 640x480 lossy", "jpeg")):
        path = folder / f"writer_{color_codec}.oni"
        with OniWriter(path, width=640, height=480, hfov_rad=1.0145, vfov_rad=0.7898,
                       depth_codec="16zT", color_codec=color_codec) as w:
            for k in range(frames):
                rgb, depth = _synthetic(k, 640, 480)
                w.write(rgb, depth, timestamp_us=33333 * k)
        out.append((name, path))
    return out


# --------------------------------------------------------------------------- --prefetch


def make_writer_recording(path: Path, frames: int, *, width: int = 640, height: int = 480) -> Path:
    """A JPEG colour + 16zT depth recording of ``frames`` pairs (OniWriter), as the Xtion records."""
    from drivers.oni.writer import OniWriter

    with OniWriter(path, width=width, height=height, hfov_rad=1.0145, vfov_rad=0.7898,
                   depth_codec="16zT", color_codec="jpeg") as w:
        for k in range(frames):
            rgb, depth = _synthetic(k, width, height)
            w.write(rgb, depth, timestamp_us=33333 * k)
    return path


def make_burner(burn_ms: float) -> Callable[[object], None]:
    """A consumer doing a fixed amount of tracker-like work (many small numpy calls) per frame.

    The amount is calibrated once, on this process alone, to take ``burn_ms``; under
    contention the same work takes longer, as the tracker's would.
    """
    if burn_ms <= 0:
        return lambda frame: None
    rng = np.random.default_rng(0)
    a, b = rng.standard_normal((26, 26)), rng.standard_normal((26, 53))

    def work(n: int) -> float:
        acc = 0.0
        for _ in range(n):
            acc += float((a @ b).sum()) + float(np.sqrt(np.abs(b[:3, :5])).max())
        return acc

    n, seconds = 50, 0.0
    while seconds < 0.05:                                 # calibrate over >= 50 ms
        n *= 2
        t0 = time.perf_counter()
        work(n)
        seconds = time.perf_counter() - t0
    per_frame = max(1, round(n * burn_ms * 1e-3 / seconds))

    def consume(frame) -> None:
        work(per_frame)
        int(frame.depth[240 % frame.depth.shape[0]].sum())   # the consumer touches the frame
    return consume


class _ThreadPrefetch:
    """The reader in a background thread with a bounded queue (what ``track`` did before)."""

    def __init__(self, path: Path, depth: int = 8) -> None:
        import queue
        import threading

        from drivers.oni.reader import OniFileReader

        self._reader = OniFileReader(path)
        self._q: "queue.Queue" = queue.Queue(maxsize=depth)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        import queue

        for frame in self._reader:
            while not self._stop.is_set():
                try:
                    self._q.put(frame, timeout=0.1)
                    break
                except queue.Full:
                    continue
            if self._stop.is_set():
                return
        self._q.put(None)

    def __iter__(self):
        while (frame := self._q.get()) is not None:
            yield frame

    def close(self) -> None:
        self._stop.set()
        self._thread.join()
        self._reader.close()


@dataclass(frozen=True)
class PrefetchRow:
    """``frames`` consumed in ``seconds`` (wall, best pass); CPU seconds of this process and of its
    reaped children (the prefetch worker) over that pass."""

    source: str
    consumer: str
    frames: int
    seconds: float
    cpu_s: float = float("nan")
    worker_cpu_s: float = 0.0

    @property
    def fps(self) -> float:
        return self.frames / self.seconds if self.seconds > 0 else float("inf")

    def per_frame_ms(self, seconds: float) -> float:
        return 1e3 * seconds / self.frames if self.frames else float("nan")


def _children_cpu_s() -> float:
    import resource

    ru = resource.getrusage(resource.RUSAGE_CHILDREN)
    return ru.ru_utime + ru.ru_stime


def time_consumer(open_source: Callable[[], Iterable], consume: Callable[[object], None], *,
                  repeat: int = 3) -> tuple[int, float, float, float]:
    """(frames, wall s, CPU s here, CPU s of children) of the best of ``repeat`` passes, each timed
    from opening the source to its last frame consumed (start-up included)."""
    best = (0, float("inf"), 0.0, 0.0)
    for _ in range(repeat):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            c0, w0 = time.process_time(), _children_cpu_s()
            t0 = time.perf_counter()
            source = open_source()
            try:
                n = 0
                for f in source:
                    consume(f)
                    n += 1
                elapsed = time.perf_counter() - t0
                cpu = time.process_time() - c0
            finally:
                source.close()                            # reaps the worker: its CPU time counts now
            worker = _children_cpu_s() - w0
        if elapsed < best[1]:
            best = (n, elapsed, cpu, worker)
    return best


def bench_prefetch(path: Path, *, burn_ms: float = 3.0, repeat: int = 3) -> list[PrefetchRow]:
    """Rows: OniFileReader, the reader in a thread, ProcessPrefetch; each with an idle and a busy consumer."""
    from drivers.oni.reader import OniFileReader
    from drivers.prefetch import ProcessPrefetch

    sources = (("OniFileReader", lambda: OniFileReader(path)),
               ("OniFileReader in a thread", lambda: _ThreadPrefetch(path)),
               ("ProcessPrefetch(slots=8)", lambda: ProcessPrefetch(path, slots=8)))
    rows = []
    for label, burn in (("nothing", 0.0), (f"{burn_ms:g} ms numpy work", burn_ms)):
        consume = make_burner(burn)
        if burn:                                          # the consumer on one frame, over and over
            with OniFileReader(path) as reader:
                frame = reader.read(0)
            c0, t0 = time.process_time(), time.perf_counter()
            for _ in range(100):
                consume(frame)
            rows.append(PrefetchRow("(the consumer alone)", label, 100, time.perf_counter() - t0,
                                    time.process_time() - c0))
        for name, open_source in sources:
            rows.append(PrefetchRow(name, label, *time_consumer(open_source, consume, repeat=repeat)))
    return rows


def format_prefetch_table(rows: Iterable[PrefetchRow]) -> str:
    head = (f"{'source':<28} {'consumer':<18} {'frames':>6} {'s':>6} {'ms/frame':>8} {'frames/s':>8} "
            f"{'cpu ms/frame':>12} {'worker cpu':>10}")
    lines = [head, "-" * len(head)]
    for r in rows:
        lines.append(f"{r.source:<28} {r.consumer:<18} {r.frames:>6d} {r.seconds:>6.3f} "
                     f"{r.per_frame_ms(r.seconds):>8.2f} {r.fps:>8.1f} {r.per_frame_ms(r.cpu_s):>12.2f} "
                     f"{r.per_frame_ms(r.worker_cpu_s):>10.2f}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=None,
                        help="frames per recording (default 150; 300 with --prefetch)")
    parser.add_argument("--repeat", type=int, default=3, help="passes per row, best kept (default 3)")
    parser.add_argument("--python-player", action="store_true",
                        help="also time the pure-Python reader on the same files")
    parser.add_argument("--prefetch", action="store_true",
                        help="time ProcessPrefetch against the reader on one 640x480 JPEG/16zT file instead")
    parser.add_argument("--burn-ms", type=float, default=3.0,
                        help="--prefetch: work of the busy consumer per frame, ms (default 3)")
    args = parser.parse_args(argv)
    if args.frames is None:
        args.frames = 300 if args.prefetch else 150
    folder = Path(tempfile.mkdtemp(prefix="bench_replay-"))
    try:
        if args.prefetch:
            path = make_writer_recording(folder / "writer_jpeg_16zT.oni", args.frames)
            print(f"{args.frames} frames 640x480 JPEG/16zT, OMP_NUM_THREADS={os.environ.get('OMP_NUM_THREADS', 'unset')}, "
                  f"{os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.2f} before; time from open to last "
                  f"frame, best of {args.repeat}; CPU times per frame of the consumer's process and of the worker")
            print(format_prefetch_table(bench_prefetch(path, burn_ms=args.burn_ms, repeat=args.repeat)))
            return 0
        rows = []
        for name, path in make_recordings(folder, args.frames):
            codecs = _codecs(path)
            rows.append(bench_row(name, path, player="openni2", codecs=codecs, repeat=args.repeat))
            if args.python_player:
                rows.append(bench_row(name, path, player="python", codecs=codecs, repeat=args.repeat))
        print(format_table(rows))
    finally:
        shutil.rmtree(folder, ignore_errors=True)
    sys.stdout.flush()
    os._exit(0)  # OpenNI2's unload at interpreter exit can crash after a device was opened


if __name__ == "__main__":
    main()
