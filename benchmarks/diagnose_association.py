"""Per-frame false associations of the default tracker on a clip cached by ``bench_tracker_accuracy.py --cache``.

For every blob the tracker labels marker j while the truth says clutter or another marker, one line: the frame,
the blob, its label and true label, whether marker j is visible in the truth and how far its true pixel is, the
blob's depth reading (NaN: none; ``holes`` = share of its sampling window without a reading, ``ring_mm`` = the
nearest / farthest valid reading on a ring 6 px around it) and the terms of its marker posterior: 2D log
likelihood against the uniform clutter density (``2d``), depth ratio, appearance ratio, the marker's prior weight
P_D,j, the clutter map's ratio and the clutter posterior.

    python benchmarks/bench_tracker_accuracy.py --motions "" --held-out 0 --clutter --trackers joint --cache /tmp/clips
    python benchmarks/diagnose_association.py /tmp/clips/all.pkl [--frames 60:80]
"""

from __future__ import annotations

import argparse
import os
import pickle
import sys

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))
sys.path.insert(0, os.path.dirname(__file__))

import bench_tracker_accuracy as bench  # noqa: E402
import handtrack.tracking.tracker as tracker_module  # noqa: E402
from handtrack.tracking import association as assoc_module  # noqa: E402
from handtrack.tracking.pipeline import TrackingRun  # noqa: E402
from handtrack.tracking.tracker import TrackerConfig  # noqa: E402

RING_PX = 6.0


def ring_depth_mm(depth: np.ndarray, uv: np.ndarray, radius_px: float = RING_PX, n: int = 24) -> tuple[float, float]:
    """(nearest, farthest) valid reading on a circle of ``radius_px`` around ``uv`` (NaN, NaN: none)."""
    a = np.linspace(0.0, 2.0 * np.pi, n, endpoint=False)
    u = np.rint(uv[0] + radius_px * np.cos(a)).astype(int)
    v = np.rint(uv[1] + radius_px * np.sin(a)).astype(int)
    H, W = depth.shape
    ok = (u >= 0) & (u < W) & (v >= 0) & (v < H)
    z = depth[v[ok], u[ok]].astype(float)
    z = z[z > 0]
    return (float(z.min()), float(z.max())) if len(z) else (np.nan, np.nan)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("clip", help="a .pkl written by bench_tracker_accuracy.py --cache")
    ap.add_argument("--frames", default=None, help="first:last frame to report (default: all)")
    ap.add_argument("--missed", action="store_true",
                    help="report the missed markers instead (a blob the truth gives marker j, labelled clutter)")
    args = ap.parse_args()
    sys.modules["__main__"].Clip = bench.Clip     # the pickles name the benchmark's Clip as __main__.Clip
    with open(args.clip, "rb") as fh:
        _, clip = pickle.load(fh)
    k0, k1 = (0, len(clip.frames) - 1) if args.frames is None else map(int, args.frames.split(":"))
    seen: dict = {}
    original = assoc_module.associate

    def associate(Y, prediction, **kw):             # keeps what the tracker's association saw
        out = original(Y, prediction, **kw)
        seen.update(Y=Y, prediction=prediction, kw=kw, out=out)
        return out

    tracker_module.associate = associate
    run = TrackingRun(clip.cal, TrackerConfig())
    tr = clip.truth
    n_false = 0
    for k, frame in enumerate(clip.frames):
        seen.clear()
        step = run.step(frame)
        if not (k0 <= k <= k1) or "out" not in seen:
            continue
        det, lab = step.detections, step.estimate.labels
        truth = bench.true_labels(det, tr, k)
        bad = (np.flatnonzero((lab == 0) & (truth > 0)) if args.missed
               else np.flatnonzero((lab > 0) & (lab != truth)))
        if len(bad) == 0:
            continue
        Y, pred, kw, out = seen["Y"], seen["prediction"], seen["kw"], seen["out"]
        cfg = kw["config"]
        ll, m2 = assoc_module.log_likelihoods(Y, pred)
        zb = kw.get("measurement_depth_mm")
        dr = np.broadcast_to(assoc_module._depth_log_ratio(zb, pred, cfg.depth_range_mm, cfg.depth_outlier_prob,
                                                           cfg.depth_front_outlier_prob), m2.shape)
        blobs, model = kw.get("blobs"), kw.get("appearance_model")
        ap_r = (np.broadcast_to(assoc_module.appearance_log_ratio(blobs, model, pred.z_mm, cfg), m2.shape)
                if blobs is not None and model is not None else np.zeros_like(m2))
        w, cl = kw.get("marker_weights"), kw.get("clutter_log_ratio")
        log_uniform = -np.log(run.tracker.image_area_px2)
        for i in bad:
            if len(Y) != len(det):
                break
            j = (truth[i] if args.missed else lab[i]) - 1
            n_false += 1
            dpx = np.linalg.norm(det.centroids_px[i] - tr.pixels[k, j])
            z = np.nan if zb is None else zb[i]
            win = frame.depth[max(int(round(Y[i, 1])) - 2, 0):int(round(Y[i, 1])) + 3,
                              max(int(round(Y[i, 0])) - 2, 0):int(round(Y[i, 0])) + 3]
            near, far = ring_depth_mm(frame.depth, Y[i])
            print(f"k={k:3d} blob{i:<2d} uv=({Y[i, 0]:4.0f},{Y[i, 1]:4.0f}) -> m{j:<2d} true={truth[i] - 1:3d} "
                  f"vis_j={int(tr.visible[k, j])} dpx_true_j={dpx:5.1f} z={z:6.1f} holes={np.mean(win == 0):.2f} "
                  f"ring_mm={near:.0f}/{far:.0f} z_pred_j={pred.z_mm[j]:.0f}±{np.sqrt(pred.z_var_mm2[j]):.0f} | "
                  f"2d={ll[i, j] - log_uniform:+.1f} depth={dr[i, j]:+.1f} app={ap_r[i, j]:+.1f} "
                  f"P_D={np.nan if w is None else w[j]:.1f} map={0.0 if cl is None else cl[i]:+.1f} "
                  f"post_clutter={out.posteriors[i, 0]:.3f}")
    print(f"# {n_false} {'missed markers' if args.missed else 'false associations'} in frames {k0}..{k1}")


if __name__ == "__main__":
    main()
