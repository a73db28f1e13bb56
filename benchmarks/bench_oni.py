"""The .oni format in pure Python: codec speed, reader throughput vs OpenNI2's player, file sizes.

Usage: ``.venv/bin/python benchmarks/bench_oni.py [--frames N] [--repeat R] [--no-openni2]``

Tables printed:

1. encode / decode milliseconds per 640x480 frame for each codec, on a smooth
   scene (a hand-sized blob over a tilted wall with sensor-like noise) and on
   uniform random data (the codecs' worst case); best of ``R``.
2. file size per second of 30 fps 640x480 recording for each codec pair
   (written by OniWriter from the smooth scene, moving).
3. replay throughput (colour + depth pairs into numpy, frames/s) of
   OniFileReader and of OpenNI2's player (``drivers.oni_replay.OniReplay``)
   on the same files.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from drivers.oni import codecs as C  # noqa: E402
from drivers.oni import records as R  # noqa: E402
from drivers.oni.reader import OniFileReader  # noqa: E402
from drivers.oni.writer import OniWriter  # noqa: E402

W, H = 640, 480


def scene(k: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """A plausible frame: a wall at ~1.2 m, a moving blob ~0.5 m, holes, ±2 mm noise; smooth colour."""
    y, x = np.mgrid[0:H, 0:W]
    depth = 1200 + 0.3 * x + 0.1 * y
    cx, cy = 320 + 80 * np.sin(k / 10), 240 + 40 * np.cos(k / 13)
    blob = (x - cx) ** 2 + (y - cy) ** 2 < 90 ** 2
    depth[blob] = 500 + 0.02 * ((x[blob] - cx) ** 2 + (y[blob] - cy) ** 2) ** 0.5 * 10
    depth = depth + rng.integers(-2, 3, depth.shape)
    depth[(x // 40 + y // 30 + k) % 17 == 0] = 0
    rgb = np.stack([(x // 3 + k) % 256, (y // 2) % 256, np.where(blob, 200, 60)], axis=-1).astype(np.uint8)
    rgb = np.clip(rgb.astype(int) + rng.integers(-3, 4, rgb.shape), 0, 255).astype(np.uint8)
    return rgb, np.clip(depth, 0, 9999).astype(np.uint16)


def best_ms(fn, repeat: int) -> float:
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best * 1e3


def codec_table(repeat: int) -> None:
    rng = np.random.default_rng(0)
    rgb_s, depth_s = scene(0, rng)
    rgb_r = rng.integers(0, 256, (H, W, 3), dtype=np.uint8)
    depth_r = rng.integers(0, 10001, (H, W), dtype=np.uint16)
    print(f"\nCodecs, {W}x{H} frame, best of {repeat} (ms)")
    print(f"{'codec':<10}{'content':<9}{'encode ms':>11}{'decode ms':>11}{'bytes':>10}{'ratio':>8}")
    rows = [
        ("none", "depth", R.CODEC_NONE, lambda d: C.encode_depth(d, "none"), 1),
        ("16z", "depth", R.CODEC_16Z, lambda d: C.encode_depth(d, "16z"), 1),
        ("16zT", "depth", R.CODEC_16ZT, lambda d: C.encode_depth(d, "16zT", 10000), 1),
        ("none", "colour", R.CODEC_NONE, lambda c: C.encode_color(c, "none"), 3),
        ("jpeg q90", "colour", R.CODEC_JPEG, lambda c: C.encode_color(c, "jpeg", 90), 3),
    ]
    for name, what, cid, enc, ch in rows:
        for label, img in (("smooth", depth_s if ch == 1 else rgb_s), ("random", depth_r if ch == 1 else rgb_r)):
            payload = enc(img)
            e = best_ms(lambda: enc(img), repeat)
            d = best_ms(lambda: C.decode_payload(payload, cid, W, H, ch), repeat)
            print(f"{name + ' ' + what[:1]:<10}{label:<9}{e:>11.2f}{d:>11.2f}{len(payload):>10}"
                  f"{img.nbytes / len(payload):>8.2f}")


def write_files(folder: Path, frames: int) -> dict[str, Path]:
    rng = np.random.default_rng(1)
    data = [scene(k, rng) for k in range(frames)]
    out = {}
    for dc, cc in (("16zT", "jpeg"), ("16zT", "none"), ("16z", "none"), ("none", "none")):
        path = folder / f"{dc}_{cc}.oni"
        with OniWriter(path, width=W, height=H, hfov_rad=1.0145, vfov_rad=0.7898,
                       depth_codec=dc, color_codec=cc) as w:
            for k, (rgb, depth) in enumerate(data):
                w.write(rgb, depth, 33333 * k)
        out[f"{dc}+{cc}"] = path
    return out


def size_table(files: dict[str, Path], frames: int) -> None:
    print(f"\nFile size per second of recording ({W}x{H} @ 30 fps, depth+colour)")
    print(f"{'codecs (depth+colour)':<24}{'MB/s':>8}{'MB/min':>9}")
    for name, path in files.items():
        per_s = path.stat().st_size / (frames / 30.0) / 1e6
        print(f"{name:<24}{per_s:>8.2f}{per_s * 60:>9.1f}")


def _read_all(source) -> int:
    n = 0
    for f in source:
        f.rgb[0, 0, 0], f.depth[0, 0]  # touch
        n += 1
    return n


def throughput_table(files: dict[str, Path], repeat: int, openni2: bool) -> None:
    print(f"\nReplay throughput, {W}x{H} colour+depth pairs into numpy (frames/s, best of {repeat})")
    print(f"{'codecs':<16}{'OniFileReader':>15}{'OpenNI2 player':>16}")
    for name, path in files.items():
        res = []
        for kind in ("python", "openni2"):
            if kind == "openni2" and not openni2:
                res.append("skipped")
                continue
            best = float("inf")
            n = 0
            for _ in range(repeat):
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")
                    t0 = time.perf_counter()
                    if kind == "python":
                        src = OniFileReader(path)
                    else:
                        from drivers.oni_replay import OniReplay
                        src = OniReplay(path)
                    try:
                        n = _read_all(src)
                    finally:
                        src.close()
                    best = min(best, time.perf_counter() - t0)
            res.append(f"{n / best:.1f}")
        print(f"{name:<16}{res[0]:>15}{res[1]:>16}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=30)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--no-openni2", action="store_true", help="skip OpenNI2's player")
    args = ap.parse_args()
    codec_table(args.repeat)
    with tempfile.TemporaryDirectory() as tmp:
        files = write_files(Path(tmp), args.frames)
        size_table(files, args.frames)
        throughput_table(files, args.repeat, not args.no_openni2)
    sys.stdout.flush()
    os._exit(0)  # OpenNI2's unload at exit can crash after a device was opened


if __name__ == "__main__":
    main()
