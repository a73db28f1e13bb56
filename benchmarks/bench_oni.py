"""The .oni format in pure Python: codec speed, reader throughput vs OpenNI2's player, file sizes.

Usage: ``.venv/bin/python benchmarks/bench_oni.py [--frames N] [--repeat R] [--no-openni2] [--codecs-only]``

Tables printed:

1. encode / decode milliseconds per 640x480 frame for each codec (median of
   ``R`` runs, wall clock; the machine may be shared, so compare medians), on
   depth that is *smooth* (a tilted wall and a nearer blob, no noise),
   *realistic* (the same with Gaussian sensor noise of 2.5 mm, a shadow band at
   the blob's edge and 2 % dropout holes of zeros) and uniform *random* (the
   codecs' worst case); colour smooth and random.
2. file size per second of 30 fps 640x480 recording for each codec pair
   (written by OniWriter from the moving scene below, and "noisy": 16zT depth
   of the realistic scene above).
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


def depth_scene(kind: str, rng: np.random.Generator) -> np.ndarray:
    """640x480 depth (mm): ``smooth``, ``realistic`` (noise 2.5 mm, edge shadow, holes) or ``random``."""
    if kind == "random":
        return rng.integers(0, 10001, (H, W), dtype=np.uint16)
    y, x = np.mgrid[0:H, 0:W]
    depth = 1300 + 0.6 * x - 0.2 * y
    blob = (x - 300) ** 2 / 1.5 + (y - 260) ** 2 < 110 ** 2
    depth = np.where(blob, 650 + 0.004 * ((x - 300) ** 2 + (y - 260) ** 2), depth)
    if kind == "realistic":
        depth = depth + rng.normal(0, 2.5, depth.shape)
        depth[np.roll(blob, 10, axis=1) & ~blob] = 0      # shadow beside the near object
        depth[rng.random(depth.shape) < 0.02] = 0         # dropouts
        depth[:, :8] = 0
    return np.clip(np.round(depth), 0, 10000).astype(np.uint16)


def median_ms(fn, repeat: int) -> float:
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return float(np.median(times)) * 1e3


def codec_table(repeat: int) -> None:
    rng = np.random.default_rng(0)
    rgb_s, _ = scene(0, rng)
    rgb_r = rng.integers(0, 256, (H, W, 3), dtype=np.uint8)
    depth = {kind: depth_scene(kind, rng) for kind in ("smooth", "realistic", "random")}
    print(f"\nCodecs, {W}x{H} frame, median of {repeat} (ms)")
    print(f"{'codec':<11}{'content':<11}{'encode ms':>11}{'decode ms':>11}{'bytes':>10}{'ratio':>8}")
    rows = [
        ("none", "depth", R.CODEC_NONE, lambda d: C.encode_depth(d, "none"), 1),
        ("16z", "depth", R.CODEC_16Z, lambda d: C.encode_depth(d, "16z"), 1),
        ("16zT", "depth", R.CODEC_16ZT, lambda d: C.encode_depth(d, "16zT", 10000), 1),
        ("none", "colour", R.CODEC_NONE, lambda c: C.encode_color(c, "none"), 3),
        ("jpeg q90", "colour", R.CODEC_JPEG, lambda c: C.encode_color(c, "jpeg", 90), 3),
    ]
    for name, what, cid, enc, ch in rows:
        images = list(depth.items()) if ch == 1 else [("smooth", rgb_s), ("random", rgb_r)]
        for label, img in images:
            payload = enc(img)
            decoded = C.decode_payload(payload, cid, W, H, ch)
            if ch == 1 and not np.array_equal(decoded, img):
                raise AssertionError(f"{name} does not round-trip {label} depth")
            e = median_ms(lambda: enc(img), repeat)
            d = median_ms(lambda: C.decode_payload(payload, cid, W, H, ch), repeat)
            print(f"{name + ' ' + what[:1]:<11}{label:<11}{e:>11.2f}{d:>11.2f}{len(payload):>10}"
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
    path = folder / "16zT_none_noisy.oni"                 # realistic sensor noise and holes
    with OniWriter(path, width=W, height=H, hfov_rad=1.0145, vfov_rad=0.7898,
                   depth_codec="16zT", color_codec="none") as w:
        for k, (rgb, _) in enumerate(data):
            w.write(rgb, depth_scene("realistic", rng), 33333 * k)
    out["16zT+none noisy"] = path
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
    print(f"\nReplay throughput, {W}x{H} colour+depth pairs into numpy (frames/s, median of {repeat})")
    print(f"{'codecs':<18}{'OniFileReader':>15}{'OpenNI2 player':>16}")
    for name, path in files.items():
        res = []
        for kind in ("python", "openni2"):
            if kind == "openni2" and not openni2:
                res.append("skipped")
                continue
            times = []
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
                    times.append(time.perf_counter() - t0)
            res.append(f"{n / float(np.median(times)):.1f}")
        print(f"{name:<18}{res[0]:>15}{res[1]:>16}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=30)
    ap.add_argument("--repeat", type=int, default=9)
    ap.add_argument("--no-openni2", action="store_true", help="skip OpenNI2's player")
    ap.add_argument("--codecs-only", action="store_true", help="only the codec table")
    args = ap.parse_args()
    codec_table(args.repeat)
    if args.codecs_only:
        sys.stdout.flush()
        os._exit(0)
    with tempfile.TemporaryDirectory() as tmp:
        files = write_files(Path(tmp), args.frames)
        size_table(files, args.frames)
        throughput_table(files, args.repeat, not args.no_openni2)
    sys.stdout.flush()
    os._exit(0)  # OpenNI2's unload at exit can crash after a device was opened


if __name__ == "__main__":
    main()
