"""Replay throughput through OpenNI2's player: frames/s of colour + depth decoded into numpy.

Usage: ``.venv/bin/python benchmarks/bench_replay.py [--frames N] [--repeat R]``

Rows: recordings made by OpenNI2's own Recorder from the Dummy device
(320x240, lossless and lossy), and, when ``drivers.oni.writer`` is present,
640x480 files written by it (the Xtion's resolution; lossless and JPEG).
Each row is the best of ``R`` full passes. The table helpers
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


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=150, help="frames per recording (default 150)")
    parser.add_argument("--repeat", type=int, default=3, help="passes per row, best kept (default 3)")
    parser.add_argument("--python-player", action="store_true",
                        help="also time the pure-Python reader on the same files")
    args = parser.parse_args(argv)
    folder = Path(tempfile.mkdtemp(prefix="bench_replay-"))
    try:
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
