"""Detector benchmark: speed (ms per frame) and recall/precision/centroid error on rendered frames,
the current detector against the previous one (kept below as ``legacy_detect``, the version before
the hysteresis/half-resolution rewrite), plus automatic labelling and the calibration computation.

Run: .venv/bin/python benchmarks/bench_detector.py [--repeat N] [--frames K] [--suites clean,hard,...]

Search-box block (first): ms per frame on a rendered grasp clip (90 frames, 4 clutter blobs) as
``handtrack track`` calls the detector, in the tracker's search box (``roi=``), and on the whole
image; best and median of the passes over the clip (each frame once per pass, so the image is not
in the CPU cache, as in a live run). Run with OMP_NUM_THREADS=1 for one-core numbers.

Recall block: scenes of ``handtrack.synth.variety.benchmark_suite`` (clean, hard, stress, held_out),
K frames each after the calibration hold. The colour model and blob limits are the tracker's:
``calibration.learn_detector_config`` on frame 0 with the true marker pixels (the ``prior`` rows use the
built-in blue prior and default limits instead). Images: ``raw`` as rendered, ``jpeg85`` after JPEG
quality 85 (lossy recordings), ``bayer+jpeg`` re-mosaiced to an RGGB Bayer pattern, demosaiced by
OpenCV (zipper/colour fringes of a real sensor) and JPEG-compressed. Numbers:

* recall: visible markers (truth/visible) with a blob within 2 px; ``crowd`` the same for markers
  with another visible marker closer than 2.5 marker radii (touching in a fist);
* extra/frame: blobs more than 2 px from every visible marker (clutter and spurious blobs);
* centroid error (px) of found markers that are fully drawn and isolated (median / p95 / max).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from fixtures.images import paint_scene, random_centres  # noqa: E402

from handtrack.detect.detector import (ColorModel, DetectorConfig, Detections, _default_model,  # noqa: E402
                                       default_area_limits_px, detect_markers)
from handtrack.detect.autolabel import auto_label  # noqa: E402
from handtrack.calib.calibration import MARKER_DIAMETER_MM, calibrate_from_pixels, learn_detector_config  # noqa: E402
from fixtures.scenes import hand_scene  # noqa: E402


def legacy_detect(rgb: np.ndarray, *, color_model: ColorModel | None = None, min_area_px: float | None = None,
                  max_area_px: float | None = None, max_aspect: float = 3.0, min_fill: float = 0.3,
                  threshold: float = 0.5) -> Detections:
    """The previous detector (full-resolution table score, s >= 0.5, 3x3 opening, bounding-box limits)."""
    model = color_model if color_model is not None else _default_model()
    lo, hi = default_area_limits_px(rgb.shape[1])
    min_area = lo if min_area_px is None else float(min_area_px)
    max_area = hi if max_area_px is None else float(max_area_px)
    score = model.score(rgb)
    mask = (score >= threshold).astype(np.uint8)
    mask = cv2.morphologyEx(mask, cv2.MORPH_OPEN, cv2.getStructuringElement(cv2.MORPH_CROSS, (3, 3)))
    n, labels, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8, ltype=cv2.CV_32S)
    if n <= 1:
        return Detections.empty()
    bw = stats[1:, cv2.CC_STAT_WIDTH].astype(float)
    bh = stats[1:, cv2.CC_STAT_HEIGHT].astype(float)
    area = stats[1:, cv2.CC_STAT_AREA].astype(float)
    aspect = np.maximum(bw, bh) / np.minimum(bw, bh)
    keep = (area >= min_area) & (area <= max_area) & (aspect <= max_aspect) & (area / (bw * bh) >= min_fill)
    if not np.any(keep):
        return Detections.empty()
    remap = np.zeros(n, dtype=np.uint16)
    kept_ids = np.flatnonzero(keep) + 1
    remap[kept_ids] = np.arange(1, len(kept_ids) + 1, dtype=np.uint16)
    grown = cv2.dilate(remap[labels], np.ones((3, 3), np.uint8))
    rows, cols = np.nonzero(grown)
    lab = grown[rows, cols].astype(np.intp)
    wgt = score[rows, cols].astype(float)
    m = len(kept_ids) + 1
    sw = np.bincount(lab, weights=wgt, minlength=m)[1:]
    su = np.bincount(lab, weights=wgt * cols, minlength=m)[1:]
    sv = np.bincount(lab, weights=wgt * rows, minlength=m)[1:]
    return Detections(np.stack([su / sw, sv / sw], axis=1), area[keep], np.clip(sw / area[keep], 0, 1))




def detect_kw(img: np.ndarray, *, roi=None, color_model: ColorModel | None = None, **settings) -> Detections:
    """:func:`detect_markers` called with the keyword settings :func:`legacy_detect` takes."""
    if color_model is not None:
        settings["color_model"] = color_model
    return detect_markers(img, DetectorConfig(**settings), roi=roi)


DETECTORS = {"before": legacy_detect, "after": detect_kw}


def jpeg(rgb: np.ndarray, quality: int = 85) -> np.ndarray:
    ok, buf = cv2.imencode(".jpg", np.ascontiguousarray(rgb[..., ::-1]), [cv2.IMWRITE_JPEG_QUALITY, quality])
    return np.ascontiguousarray(cv2.imdecode(buf, cv2.IMREAD_COLOR)[..., ::-1])


def bayer(rgb: np.ndarray) -> np.ndarray:
    """RGGB mosaic of the image, demosaiced again by OpenCV's bilinear Bayer conversion."""
    mosaic = np.empty(rgb.shape[:2], np.uint8)
    mosaic[0::2, 0::2] = rgb[0::2, 0::2, 0]
    mosaic[0::2, 1::2] = rgb[0::2, 1::2, 1]
    mosaic[1::2, 0::2] = rgb[1::2, 0::2, 1]
    mosaic[1::2, 1::2] = rgb[1::2, 1::2, 2]
    return cv2.cvtColor(mosaic, cv2.COLOR_BayerBG2RGB)   # OpenCV names the pattern from its second row


VARIANTS = {"raw": lambda im: im, "jpeg85": jpeg, "bayer+jpeg": lambda im: jpeg(bayer(im))}


def time_ms(fn, img: np.ndarray, repeat: int, **kw) -> tuple[float, float, int]:
    fn(img, **kw)
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        det = fn(img, **kw)
        times.append((time.perf_counter() - t0) * 1e3)
    return float(np.median(times)), float(np.percentile(times, 95)), len(det)


def render_set(suites: list[str], n_frames: int) -> list[dict]:
    """Frames with truth and the tracker's detector settings, per scene."""
    from handtrack.synth.clip import SyntheticClip
    from handtrack.synth.variety import benchmark_suite

    out = []
    for suite, scenes in benchmark_suite(seconds=4.0).items():
        if suite not in suites:
            continue
        for name, cfg in scenes.items():
            clip = SyntheticClip(cfg)
            f0 = clip.frame(0)
            z = clip.truth.markers_cam_mm[0, :, 2]
            radius = float(clip.intrinsics.fx * MARKER_DIAMETER_MM / 2.0 / np.median(z))
            settings = learn_detector_config(f0.rgb, clip.truth.pixels[0], radius)
            learnt = dict(color_model=settings.color_model,
                          min_area_px=settings.min_area_px, max_area_px=settings.max_area_px)
            ks = np.linspace(20, clip.truth.n_frames - 1, n_frames).astype(int)
            for k in ks:
                frame = clip.frame(int(k))
                res = clip.render_clean(int(k))
                truth, vis = clip.truth.pixels[k], clip.truth.visible[k]
                dist = np.linalg.norm(truth[:, None] - truth[None], axis=2) + np.eye(21) * 1e9
                nearest = np.where(vis[None, :], dist, np.inf).min(axis=1)
                full = vis & (res.disc_drawn_px >= 0.97 * res.disc_front_px)
                out.append(dict(scene=f"{suite}/{name}", rgb=frame.rgb, truth=truth, visible=vis,
                                crowd=vis & (nearest < 2.5 * radius), isolated=full & (nearest > 16.0),
                                learnt=learnt, n_clutter=int(clip.truth.n_clutter_visible[k])))
            print(f"  rendered {suite}/{name}", file=sys.stderr, flush=True)
    return out


def evaluate(frames: list[dict], fn, variant, model: str) -> dict[str, float]:
    hit_n = vis_n = crowd_hit = crowd_n = extra = 0
    errs, times = [], []
    for fr in frames:
        img = variant(fr["rgb"])
        kw = fr["learnt"] if model == "learnt" else {}
        t0 = time.perf_counter()
        det = fn(img, **kw)
        times.append((time.perf_counter() - t0) * 1e3)
        vis = fr["visible"]
        if len(det):
            d = np.linalg.norm(fr["truth"][:, None] - det.centroids_px[None], axis=2)
            near = d.min(axis=1)
            extra += int(np.sum(~(d[vis] <= 2.0).any(axis=0)))
        else:
            near = np.full(21, np.inf)
        hit = vis & (near <= 2.0)
        hit_n += int(hit.sum())
        vis_n += int(vis.sum())
        crowd_hit += int((hit & fr["crowd"]).sum())
        crowd_n += int(fr["crowd"].sum())
        errs.extend(near[fr["isolated"] & hit])
    errs = np.asarray(errs) if errs else np.full(1, np.nan)
    return dict(recall=hit_n / max(vis_n, 1), crowd=crowd_hit / max(crowd_n, 1), crowd_n=crowd_n,
                extra=extra / len(frames), med=float(np.median(errs)), p95=float(np.percentile(errs, 95)),
                max=float(errs.max()), ms=float(np.median(times)), ms95=float(np.percentile(times, 95)))


def recall_block(args) -> None:
    frames = render_set(args.suites.split(","), args.frames)
    n_vis = sum(int(f["visible"].sum()) for f in frames)
    print(f"\nRecall on {len(frames)} rendered frames ({len(set(f['scene'] for f in frames))} scenes, "
          f"{n_vis} visible markers); recall within 2 px, extra blobs per frame, centroid error px")
    print(f"{'image':>11} {'model':>7} {'detector':>9} {'recall':>7} {'crowd':>7} {'extra/fr':>8} "
          f"{'err med':>7} {'p95':>6} {'max':>6} {'ms med':>7} {'ms p95':>7}")
    for vname, variant in VARIANTS.items():
        for model in ("learnt", "prior"):
            for dname, fn in DETECTORS.items():
                r = evaluate(frames, fn, variant, model)
                print(f"{vname:>11} {model:>7} {dname:>9} {r['recall']:7.3f} {r['crowd']:7.3f} {r['extra']:8.2f} "
                      f"{r['med']:7.3f} {r['p95']:6.3f} {r['max']:6.2f} {r['ms']:7.2f} {r['ms95']:7.2f}")
    print(f"(crowd: the {sum(int(f['crowd'].sum()) for f in frames)} visible markers with a neighbour "
          f"closer than 2.5 marker radii)")
    worst = {}
    for fr in frames:
        det = detect_kw(fr["rgb"], **fr["learnt"])
        d = (np.linalg.norm(fr["truth"][:, None] - det.centroids_px[None], axis=2).min(axis=1)
             if len(det) else np.full(21, np.inf))
        s = worst.setdefault(fr["scene"], [0, 0])
        s[0] += int(fr["visible"].sum())
        s[1] += int((fr["visible"] & (d <= 2.0)).sum())
    low = sorted(worst.items(), key=lambda kv: kv[1][1] / max(kv[1][0], 1))[:5]
    print("lowest-recall scenes (after, learnt, raw): "
          + ", ".join(f"{k} {v[1]}/{v[0]}" for k, v in low))


def search_box_block(passes: int) -> None:
    from drivers.base import Frame
    from handtrack.synth.clip import SyntheticClip
    from handtrack.synth.scene import SceneConfig
    from handtrack.tracking.pipeline import TrackingRun
    from handtrack.tracking.tracker import TrackerConfig

    clip = SyntheticClip(SceneConfig(motion="grasp", seconds=3, n_clutter=4, seed=2))
    frames = list(clip)
    f0 = frames[0]
    cal = calibrate_from_pixels(Frame(0, f0.timestamp_us, f0.rgb, f0.depth), clip.truth.pixels[0], clip.intrinsics,
                                handedness="right", source="bench")
    run = TrackingRun(cal, TrackerConfig())          # the loop of `handtrack track`
    rois, n_blobs = [], []
    for f in frames:
        step = run.step(f)
        rois.append(step.roi)
        n_blobs.append(len(step.detections))
    boxed = [r for r in rois if r is not None]
    share = np.mean([(min(r[2], 640) - max(r[0], 0)) * (min(r[3], 480) - max(r[1], 0)) / (640 * 480) for r in boxed])
    print(f"Search box: grasp clip, {len(frames)} frames, 4 clutter blobs; the tracker searched a box in "
          f"{len(boxed)} frames (mean {share:.0%} of the image), {np.mean(n_blobs):.1f} blobs/frame")
    per_pass = {"search box": [], "full image": []}
    for _ in range(passes):                        # the two alternate, so that both see the same load
        for name, use in (("search box", True), ("full image", False)):
            t0 = time.perf_counter()
            for f, roi in zip(frames, rois):
                detect_markers(f.rgb, cal.detector, roi=roi if use else None)
            per_pass[name].append((time.perf_counter() - t0) / len(frames) * 1e3)
    print(f"{'where':>12} {'best ms/frame':>14} {'median':>8}")
    for name, times in per_pass.items():
        print(f"{name:>12} {min(times):14.3f} {np.median(times):8.3f}")
    print()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeat", type=int, default=200)
    ap.add_argument("--frames", type=int, default=6, help="frames per scene in the recall block")
    ap.add_argument("--suites", default="clean,hard,stress,held_out")
    ap.add_argument("--no-recall", action="store_true")
    args = ap.parse_args()
    search_box_block(max(3, args.repeat // 10))
    print("Speed on painted frames (21 markers + 5 clutter blobs, textured noisy background)")
    print(f"{'size':>9} {'model':>7} {'before ms':>10} {'after ms':>9} {'p95':>6} {'blobs':>6}")
    for w, h in ((640, 480), (320, 240)):
        rng = np.random.default_rng(0)
        s = w / 640
        pts = random_centres(26, rng, h=h, w=w, min_sep=30 * s)
        img = paint_scene(pts[:21], 5.0 * s, h=h, w=w, clutter_px=pts[21:], seed=1)
        t0 = time.perf_counter()
        learnt = ColorModel.learn(img, pts[:21], radius_px=0.85 * 5.0 * s)
        learn_ms = (time.perf_counter() - t0) * 1e3
        for name, model in (("prior", None), ("learnt", learnt)):
            before, _, _ = time_ms(legacy_detect, img, args.repeat, color_model=model)
            med, p95, n = time_ms(detect_kw, img, args.repeat, color_model=model)
            print(f"{w}x{h:<5} {name:>7} {before:10.2f} {med:9.2f} {p95:6.2f} {n:6d}")
        med, p95, n = time_ms(detect_kw, img, args.repeat, color_model=learnt, roi=(0, 0, w // 2, h // 2))
        print(f"{'':>9} learnt, roi = top-left quarter: {med:.2f} ms (p95 {p95:.2f}), {n} blobs")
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
    if not args.no_recall:
        recall_block(args)


if __name__ == "__main__":
    main()
