"""Detector speed: ms per 640x480 frame (and 320x240), prior and learnt colour models;
plus automatic labelling and the calibration computation on a calibration frame.

Run: .venv/bin/python benchmarks/bench_detector.py [--repeat N]
Detector frames are drawn like the unit tests (21 markers + 5 clutter blobs on
a textured, noisy background); the labelling/calibration frame is the
``hand_scene`` of tests/test_calibration.py with 8 clutter blobs.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from test_detector import paint_scene, random_centres  # noqa: E402

from handtrack.detector import ColorModel, detect_markers  # noqa: E402
from handtrack.autolabel import auto_label  # noqa: E402
from handtrack.calibration import calibrate_from_pixels  # noqa: E402
from test_calibration import hand_scene  # noqa: E402


def bench(img: np.ndarray, model: ColorModel | None, repeat: int) -> tuple[float, float, int]:
    detect_markers(img, color_model=model)
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        det = detect_markers(img, color_model=model)
        times.append((time.perf_counter() - t0) * 1e3)
    return float(np.median(times)), float(np.percentile(times, 95)), len(det)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--repeat", type=int, default=200)
    args = ap.parse_args()
    print(f"{'size':>9} {'model':>7} {'median ms':>10} {'p95 ms':>8} {'blobs':>6}")
    for w, h in ((640, 480), (320, 240)):
        rng = np.random.default_rng(0)
        s = w / 640
        pts = random_centres(26, rng, h=h, w=w, min_sep=30 * s)
        img = paint_scene(pts[:21], 5.0 * s, h=h, w=w, clutter_px=pts[21:], seed=1)
        t0 = time.perf_counter()
        learnt = ColorModel.learn(img, pts[:21], radius_px=0.85 * 5.0 * s)
        learn_ms = (time.perf_counter() - t0) * 1e3
        for name, model in (("prior", None), ("learnt", learnt)):
            med, p95, n = bench(img, model, args.repeat)
            print(f"{w}x{h:<5} {name:>7} {med:10.2f} {p95:8.2f} {n:6d}")
        print(f"{'':>9} learning the colour model (incl. lookup table): {learn_ms:.1f} ms")
    sc = hand_scene(seed=5, n_clutter=8, clutter_near=True)
    det = detect_markers(sc.frame.rgb)
    n = max(3, args.repeat // 20)
    t0 = time.perf_counter()
    for _ in range(n):
        pixels, hand = auto_label(det, sc.frame.depth, sc.intrinsics)
    auto_ms = (time.perf_counter() - t0) / n * 1e3
    t0 = time.perf_counter()
    for _ in range(n):
        calibrate_from_pixels(sc.frame, pixels, sc.intrinsics, handedness=hand, source="bench")
    cal_ms = (time.perf_counter() - t0) / n * 1e3
    print(f"auto_label, {len(det)} blobs: {auto_ms:.0f} ms; calibrate_from_pixels (incl. IK): {cal_ms:.0f} ms")


if __name__ == "__main__":
    main()
