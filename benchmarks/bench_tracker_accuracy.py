"""Tracker accuracy against ground truth on synthetic recordings (prints tables).

For every motion, clean and hard (clutter 8, dropout 15 %, occluder, faster
motion; more variants with --full: leaving the view, small and large hands),
the clip is rendered by ``handtrack.synth`` (colour + depth with sensor noise),
the calibration comes from the true pixels of frame 0
(as ``calibrate --points points.csv``), and these trackers run side by side, each
searching its frames' blobs where ``handtrack track`` would (the box around the tracked hand):

    joint      joint (Hungarian) association, 2D + depth, filter  [the default]
    map        the paper's per-measurement MAP rule, 2D + depth
    nn         nearest-neighbour association, 2D + depth
    2d         joint association, 2D only (the paper's measurement model)
    smooth     the default followed by the unscented RTS smoother
    carry      the default with the occlusion carry-over on (a hidden joint keeps its last velocity, decaying)
    fixedq     the default with fixed joint process noise (no adaptive joint noise)
    nomap      the default without the static clutter map and the per-finger reset (whole-hand
               resets only): the tracker before they were added
    fullimg    the default searching the whole image every frame instead of the box around the
               tracked hand (``Tracker.search_roi``; ``handtrack track`` searches the box)
    surface    the default with the depth surface term (TrackerConfig.surface, docs/tracker.md#depth-surface-term)
    surf_nomiss  the surface term without its missed-marker rows (docs/tracker.md#missed-markers-negative-information)
    missed     the missed-marker rows alone (the surface term with no depth pixels)
    ik         per-frame least-squares IK on the blobs with the TRUE association
               (3D from the depth image): the floor the measurements allow

Joint errors are split by observability: a joint is observable in a frame when
the marker at the distal end of the link it moves is visible (truth). Columns:
mean / worst per-joint RMSE (observable, deg), mean RMSE unobservable (deg)
and, for reference, holding the last observable true value through the
unobservable frames; wrist position RMSE (mm), wrist Euler RMSE (deg) over
frames where at least three palm markers are visible; ROM
error over observable frames (deg), association precision / recall, share of
frames tracked (status ok or inferred), the longest stretch without either (s).

    .venv/bin/python benchmarks/bench_tracker_accuracy.py [--seconds 4] [--full] [--motions flex_ext,wrist]
                                                          [--held-out 4] [--held-out-seed 100]
                                                          [--sensor-depth structured_light] [--trackers joint,surface]
                                                          [--fist]

Blocks: clean, hard (and leave/small/large/fast with --full) for the four motions, and
"held_out": scenes drawn by ``handtrack.synth.variety.randomize_scene`` (other hands, cameras,
skin, light, distractors, motions) that no default was tuned on; the means are per block.

``--fist`` adds the closing-fist blocks (issue 13): the full fist, one finger at a time, and grasps of a
30 mm and a 70 mm cylinder (drawn), one cycle each, with ideal depth ("fist") and structured-light
depth ("fist_sl"), and prints their table: hidden-joint RMSE, visible RMSE, ROM error over ALL frames
(est vs truth range of each joint), and per long finger |max est − max truth| of MCP and PIP flexion
(target: within 5°), with the mean true and estimated maxima. Only the fist blocks:
``--motions "" --held-out 0 --fist --trackers joint,surface``.

``--clutter`` adds the blue-things-that-move scenes (issue 14, handtrack.synth.distractors: a pen waved
over the hand, a blue-gloved hand passing over, a bead hovering above the hand with beads rolling
next to it, beads at the fingertips of a grasp of a blue object, a blue sleeve, colour drift + JPEG +
noise + blur, and all of it at once) and prints their table for the default tracker: association
precision / recall, visible-joint RMSE, wrist error and the speed of detection + tracking (frames/s,
every frame detected in the tracker's box, as ``handtrack track`` does). Targets: precision ≥ 0.995,
recall ≥ 0.97, visible RMSE ≤ 2.5°, wrist ≤ 2 mm. Run it in an old checkout and this one for
before/after (only the clutter block: ``--motions "" --held-out 0 --clutter --trackers joint``).
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from dataclasses import dataclass

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

from drivers.base import Frame  # noqa: E402
from handtrack.tracking.association import AssociationConfig  # noqa: E402
from handtrack.calib.calibration import calibrate_from_pixels  # noqa: E402
from handtrack.model.camera import backproject  # noqa: E402
from handtrack.errors import CalibrationError  # noqa: E402
from handtrack.model.conventions import SLICE_EULER, SLICE_THETA, SLICE_T  # noqa: E402
from handtrack.detect.detector import detect_markers  # noqa: E402
from handtrack.filter.hand_filter import HandFilterConfig  # noqa: E402
from handtrack.model.camera import sample_depth  # noqa: E402
from handtrack.model.ik import solve_ik  # noqa: E402
from handtrack.model.conventions import JOINT_INDEX  # noqa: E402
from handtrack.synth.clip import SyntheticClip  # noqa: E402
from handtrack.synth.motions import default_seconds  # noqa: E402
from handtrack.synth.scene import MOTION_NAMES, SceneConfig  # noqa: E402
from handtrack.tracking.estimate import STATUS_INFERRED, STATUS_OK  # noqa: E402
from handtrack.tracking.carry import CarryConfig  # noqa: E402
from handtrack.tracking.clutter import ClutterConfig  # noqa: E402
from handtrack.tracking.divergence import DivergenceConfig  # noqa: E402
from handtrack.tracking.joint_noise import JointNoiseConfig  # noqa: E402
from handtrack.tracking.pipeline import TrackingRun  # noqa: E402
from handtrack.tracking.search_region import SearchRegionConfig  # noqa: E402
from handtrack.tracking.missed_markers import MissedMarkerConfig  # noqa: E402
from handtrack.tracking.surface_term import SurfacePixels, SurfaceTermConfig  # noqa: E402
from handtrack.tracking.tracker import TrackerConfig  # noqa: E402

# Marker at the distal end of the link each joint moves (docs/conventions.md#hand-model).
DISTAL_MARKER = np.array([2, 2, 3, 3, 4, 6, 6, 7, 10, 10, 11, 14, 14, 15, 18, 18, 19])
MATCH_PX = 3.0
LONG_FINGERS = ("index", "middle", "ring", "little")
MCP_FLEX = np.array([JOINT_INDEX[f"{f}_mcp_flex"] for f in LONG_FINGERS])
PIP_FLEX = np.array([JOINT_INDEX[f"{f}_pip_flex"] for f in LONG_FINGERS])
# the closing-fist scenes (--fist): (name, scene options); one cycle of each motion
FIST_SCENES = (("fist", dict(motion="fist")), ("finger_flex", dict(motion="finger_flex")),
               ("grasp_d30", dict(motion="grasp", object_diameter_mm=30.0, occluder=True)),
               ("grasp_d70", dict(motion="grasp", object_diameter_mm=70.0, occluder=True)))
FPS = 30.0              # the synthetic recordings' frame rate
# the blue-things-that-move scenes (--clutter): (name, scene options)
CLUTTER_SCENES = (
    ("pen", dict(motion="flex_ext", blue_pen=True)),
    ("glove", dict(motion="abd_add", blue_glove=True)),
    ("bead", dict(motion="flex_ext", hover_bead=True, n_clutter_near=4)),
    ("tips_grasp", dict(motion="grasp", n_tip_objects=4, occluder=True, blue_object=True)),
    ("sleeve", dict(motion="wrist", blue_sleeve=True, n_clutter=4)),
    ("colour", dict(motion="opposition", color_drift=0.15, jpeg_quality=60, extra_color_noise_dn=4.0,
                    exposure_ms=15.0)),
    ("all", dict(motion="random", blue_pen=True, hover_bead=True, n_tip_objects=2, blue_sleeve=True,
                 n_clutter_near=4, color_drift=0.1, jpeg_quality=70, extra_color_noise_dn=3.0)),
)


@dataclass
class Clip:
    name: str
    frames: list
    truth: object
    cal: object
    dets: list
    true_labels: list       # per frame (M,) 0 clutter / j+1 by nearest true pixel of a visible marker


def render(motion: str, variant: str, seconds: float, seed: int, sensor_depth: str = "ideal") -> Clip:
    kw = dict(motion=motion, seconds=seconds, seed=seed, sensor_depth=sensor_depth)
    if variant == "hard":
        kw.update(n_clutter=8, dropout=0.15, occluder=True, speed=1.5)
    elif variant == "leave":
        kw.update(leave_view=True)
    elif variant == "small":
        kw.update(hand_scale=0.8)
    elif variant == "large":
        kw.update(hand_scale=1.25)
    elif variant == "fast":
        kw.update(speed=2.0)
    return render_scene(f"{motion}/{variant}", SceneConfig.from_options(**kw))


CACHE_DIR: str | None = None   # --cache: rendered clips pickled here, read back when the scene matches


def render_scene(name: str, scene: SceneConfig) -> Clip:
    """Render ``scene``, detect every frame, calibrate from the true pixels of frame 0 (read from
    ``CACHE_DIR`` when a clip of the same name and scene was cached there: one rendering for a
    before/after comparison of two checkouts)."""
    if CACHE_DIR is None:
        return _render_scene(name, scene)
    import pickle
    path = os.path.join(CACHE_DIR, name.replace("/", "_") + ".pkl")
    if os.path.exists(path):
        with open(path, "rb") as fh:
            key, clip = pickle.load(fh)
        if key == repr(scene):
            return clip
    clip = _render_scene(name, scene)
    os.makedirs(CACHE_DIR, exist_ok=True)
    with open(path, "wb") as fh:
        pickle.dump((repr(scene), clip), fh, protocol=pickle.HIGHEST_PROTOCOL)
    return clip


def _render_scene(name: str, scene: SceneConfig) -> Clip:
    clip = SyntheticClip(scene)
    frames = list(clip)
    tr = clip.truth
    f0 = frames[0]
    cal = calibrate_from_pixels(Frame(0, f0.timestamp_us, f0.rgb, f0.depth), tr.pixels[0], clip.intrinsics,
                                handedness=scene.handedness, source=f"synth:{name}")
    dets = [detect(cal, f.rgb) for f in frames]
    return Clip(name, frames, tr, cal, dets, [true_labels(d, tr, k) for k, d in enumerate(dets)])


def detect(cal, rgb: np.ndarray, roi=None):
    return detect_markers(rgb, cal.detector, roi=roi)


def true_labels(d, tr, k: int) -> np.ndarray:
    """(M,) 0 clutter / j+1: the visible true marker within MATCH_PX of each blob of frame k."""
    lab = np.zeros(len(d), np.int64)
    if len(d):
        dist = np.linalg.norm(d.centroids_px[:, None] - tr.pixels[k][None], axis=2)
        dist[:, ~tr.visible[k]] = np.inf
        j = np.argmin(dist, axis=1)
        ok = dist[np.arange(len(d)), j] <= MATCH_PX
        lab[ok] = j[ok] + 1
    return lab


def run_tracker(clip: Clip, config: TrackerConfig, smooth: bool = False):
    """Track the clip as ``handtrack track`` does (:class:`TrackingRun`): each frame's blobs searched
    in the tracker's box (the whole image: the blobs detected once in :func:`render_scene`)."""
    def detect_in(frame, roi):
        return clip.dets[frame.index] if roi is None else detect(clip.cal, frame.rgb, roi)

    run = TrackingRun(clip.cal, config, detect=detect_in)
    est, truth = [], []
    for k, f in enumerate(clip.frames):   # a synthetic clip numbers its frames 0, 1, ...
        step = run.step(f)
        est.append(step.estimate)
        truth.append(clip.true_labels[k] if step.roi is None else true_labels(step.detections, clip.truth, k))
    xs = np.array([e.x for e in est])
    if smooth:
        xs, _ = run.tracker.smoothed_states()
    labels = [e.labels for e in est]
    ok = np.array([e.status in (STATUS_OK, STATUS_INFERRED) for e in est])   # inferred: tracked, fingers by the prior
    return xs, labels, ok, truth


def run_timed(clip: Clip, config: TrackerConfig):
    """:func:`run_tracker` detecting every frame in the tracker's box (as ``handtrack track``), timed:
    returns its results and the frames/s of detection + tracking."""
    run = TrackingRun(clip.cal, config)      # the calibration's detector (as ``handtrack track``)
    est, truth = [], []
    t0 = time.perf_counter()
    steps = [run.step(f) for f in clip.frames]
    fps = len(steps) / (time.perf_counter() - t0)
    for k, step in enumerate(steps):
        est.append(step.estimate)
        truth.append(true_labels(step.detections, clip.truth, k))
    ok = np.array([e.status in (STATUS_OK, STATUS_INFERRED) for e in est])
    return (np.array([e.x for e in est]), [e.labels for e in est], ok, truth), fps


def run_ik(clip: Clip):
    """Per-frame IK on the blobs with the true association (3D from the depth image)."""
    cal = clip.cal
    n = len(clip.frames)
    xs = np.zeros((n, 26))
    theta = np.deg2rad(cal.initial_angles_deg)
    T, e = np.zeros(3), np.zeros(3)
    for k, (d, lab, f) in enumerate(zip(clip.dets, clip.true_labels, clip.frames)):
        pts = np.full((21, 3), np.nan)
        idx = np.flatnonzero(lab > 0)
        if len(idx):
            uv = d.centroids_px[idx]
            z = sample_depth(f.depth, uv)
            pts[lab[idx] - 1] = backproject(uv, z, cal.intrinsics)
        try:
            r = solve_ik(cal.geometry, cal.g_w0c, pts, theta0_rad=theta, T0_mm=T, euler0_rad=e)
            theta, T, e = r.theta_rad, r.T_mm, r.euler_rad
        except Exception:  # too few points: hold the last solution
            pass
        xs[k, SLICE_THETA], xs[k, SLICE_T], xs[k, SLICE_EULER] = theta, T, e
    return xs, clip.true_labels, np.ones(n, bool), clip.true_labels


def _longest_run(flags: np.ndarray) -> int:
    """Length of the longest run of True in a (N,) bool array."""
    best = run = 0
    for f in flags:
        run = run + 1 if f else 0
        best = max(best, run)
    return best


def metrics(clip: Clip, xs: np.ndarray, labels, ok, truth_labels) -> dict[str, float]:
    tr = clip.truth
    est = np.rad2deg(xs[:, SLICE_THETA])
    truth = np.rad2deg(tr.theta_rad)
    obs = tr.visible[:, DISTAL_MARKER]                      # (N, 17)
    err2 = (est - truth) ** 2
    with np.errstate(invalid="ignore", divide="ignore"):
        rmse_obs = np.sqrt(np.where(obs, err2, 0).sum(0) / obs.sum(0))
        rmse_un = np.sqrt(np.where(~obs, err2, 0).sum(0) / (~obs).sum(0))
        # hold the last observable true value through unobservable frames
        hold = truth.copy()
        for k in range(1, len(truth)):
            hold[k] = np.where(obs[k], truth[k], hold[k - 1])
        rmse_hold = np.sqrt(np.where(~obs, (hold - truth) ** 2, 0).sum(0) / (~obs).sum(0))
        # hold the tracker's own last estimate from an observable frame (what a filter that
        # freezes hidden joints would report)
        hold_est = est.copy()
        for k in range(1, len(est)):
            hold_est[k] = np.where(obs[k], est[k], hold_est[k - 1])
        rmse_hold_est = np.sqrt(np.where(~obs, (hold_est - truth) ** 2, 0).sum(0) / (~obs).sum(0))
        rom_err = []
        for j in range(17):
            if obs[:, j].sum() >= 2:
                a, b = est[obs[:, j], j], truth[obs[:, j], j]
                rom_err.append(abs((a.max() - a.min()) - (b.max() - b.min())))
    # over ALL frames (issue 13's targets): each joint's range of motion, and the long fingers' peak flexion
    rom_all = np.abs(np.ptp(est, axis=0) - np.ptp(truth, axis=0)).mean()
    peak_est, peak_true = est.max(axis=0), truth.max(axis=0)
    g = clip.cal.g_w0c
    palm_seen = tr.visible[:, [0, 1, 5, 9, 13, 17]].sum(axis=1) >= 3   # wrist pose observable
    pos = xs[:, SLICE_T] @ g.R.T + g.T_mm
    pos_err = np.sqrt(((pos - tr.markers_cam_mm[:, 0]) ** 2).sum(1)[palm_seen].mean())
    eul = np.rad2deg(xs[:, SLICE_EULER] - tr.euler_rad)
    eul = ((eul + 180) % 360 - 180)[palm_seen]
    tp = fp = n_true = 0
    for lab, tl in zip(labels, truth_labels):
        tp += np.sum((lab > 0) & (lab == tl))
        fp += np.sum((lab > 0) & (lab != tl))
        n_true += np.sum(tl > 0)
    return dict(mean=np.nanmean(rmse_obs), worst=np.nanmax(rmse_obs), unobs=np.nanmean(rmse_un),
                hold=np.nanmean(rmse_hold), hold_est=np.nanmean(rmse_hold_est), wrist_mm=pos_err, euler=np.sqrt((eul ** 2).mean()),
                rom=float(np.mean(rom_err)) if rom_err else np.nan, prec=tp / max(tp + fp, 1),
                rec=tp / max(n_true, 1), tracked=float(np.mean(ok)), lost_s=_longest_run(~ok) / FPS,
                unobs_share=float((~obs).mean()), rom_all=float(rom_all),
                mcp_max_err=float(np.abs(peak_est - peak_true)[MCP_FLEX].mean()),
                pip_max_err=float(np.abs(peak_est - peak_true)[PIP_FLEX].mean()),
                mcp_max_true=float(peak_true[MCP_FLEX].mean()), mcp_max_est=float(peak_est[MCP_FLEX].mean()),
                pip_max_true=float(peak_true[PIP_FLEX].mean()), pip_max_est=float(peak_est[PIP_FLEX].mean()))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seconds", type=float, default=4.0)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--motions", default=",".join(MOTION_NAMES))
    ap.add_argument("--variants", default="clean,hard")
    ap.add_argument("--full", action="store_true", help="also: leave (hand leaves the view), small, large, fast")
    ap.add_argument("--held-out", type=int, default=4,
                    help="also N randomized 'held-out style' scenes (handtrack.synth.variety; 0 = none)")
    ap.add_argument("--held-out-seed", type=int, default=100)
    ap.add_argument("--sensor-depth", default="ideal", choices=("ideal", "structured_light"),
                    help="depth of the rendered motion scenes (structured_light: as a real Xtion/Kinect)")
    ap.add_argument("--trackers", default="", help="comma-separated subset of the trackers (default: all)")
    ap.add_argument("--fist", action="store_true",
                    help="also the closing-fist blocks (fist, finger_flex, grasps of 30 and 70 mm; ideal and "
                         "structured-light depth) and their table")
    ap.add_argument("--clutter", action="store_true",
                    help="also the blue-things-that-move scenes (pen, glove, hovering bead, fingertip beads, sleeve, "
                         "colour) and their table with speed")
    ap.add_argument("--cache", default=None, metavar="DIR",
                    help="cache the rendered clips in DIR (pickles) and read them back when the scene matches")
    args = ap.parse_args()
    global CACHE_DIR
    CACHE_DIR = args.cache
    variants = args.variants.split(",") + (["leave", "small", "large", "fast"] if args.full else [])
    scenes: list[tuple[str, str, object]] = []     # (block, name, motion/variant or SceneConfig)
    for motion in [m for m in args.motions.split(",") if m]:
        for variant in variants:
            scenes.append((variant, f"{motion}/{variant}", (motion, variant)))
    if args.held_out:
        from handtrack.synth.variety import randomize_scene
        for i in range(args.held_out):
            sd = args.held_out_seed + i
            sc = randomize_scene(sd, seconds=args.seconds)
            scenes.append(("held_out", f"held{sd}/{sc.motion[:6]}", sc))
    if args.fist:
        for block, depth in (("fist", "ideal"), ("fist_sl", "structured_light")):
            for name, opts in FIST_SCENES:
                sc = SceneConfig.from_options(seconds=default_seconds(opts["motion"]), seed=args.seed,
                                              sensor_depth=depth, **opts)
                scenes.append((block, f"{name}/{'sl' if depth != 'ideal' else 'ideal'}", sc))
    if args.clutter:
        for name, opts in CLUTTER_SCENES:
            scenes.append(("clutter", f"{name}", SceneConfig.from_options(seconds=args.seconds, seed=args.seed,
                                                                             sensor_depth=args.sensor_depth, **opts)))
    base = TrackerConfig(keep_history=True)
    trackers = {
        "joint": lambda c: run_tracker(c, base),
        "map": lambda c: run_tracker(c, TrackerConfig(association=AssociationConfig(method="map"))),
        "nn": lambda c: run_tracker(c, TrackerConfig(association=AssociationConfig(method="nn"))),
        "2d": lambda c: run_tracker(c, TrackerConfig(filter=HandFilterConfig(use_depth=False))),
        "smooth": lambda c: run_tracker(c, base, smooth=True),
        "carry": lambda c: run_tracker(c, TrackerConfig(carry=CarryConfig(enabled=True))),
        "fixedq": lambda c: run_tracker(c, TrackerConfig(joint_noise=JointNoiseConfig(adaptive=False))),
        "nomap": lambda c: run_tracker(c, TrackerConfig(clutter=ClutterConfig(static_map=False),
                                                          divergence=DivergenceConfig(finger_reset=False))),
        "fullimg": lambda c: run_tracker(c, TrackerConfig(search=SearchRegionConfig(enabled=False))),
        "surface": lambda c: run_tracker(c, TrackerConfig(surface=SurfaceTermConfig(enabled=True),
                                                          missed_markers=MissedMarkerConfig(enabled=True))),
        "surf_nomiss": lambda c: run_tracker(c, TrackerConfig(surface=SurfaceTermConfig(enabled=True),
                                                              missed_markers=MissedMarkerConfig(enabled=False))),
        "missed": lambda c: run_tracker(c, TrackerConfig(missed_markers=MissedMarkerConfig(enabled=True))),
        "ik": run_ik,
    }
    if args.trackers:
        trackers = {k: v for k, v in trackers.items() if k in args.trackers.split(",")}
    cols = ("mean", "worst", "unobs", "hold", "hold_est", "wrist_mm", "euler", "rom", "prec", "rec", "tracked",
            "lost_s")
    rows = []
    for block, name, what in scenes:
        t0 = time.perf_counter()
        try:
            clip = (render(*what, args.seconds, args.seed, args.sensor_depth) if isinstance(what, tuple)
                    else render_scene(name, what))
        except CalibrationError as exc:   # e.g. a depth hole at a marker of frame 0: not a tracker result
            print(f"# {name}: skipped, calibration failed: {exc}", file=sys.stderr)
            continue
        print(f"# {clip.name}: {len(clip.frames)} frames rendered in {time.perf_counter() - t0:.1f} s, "
              f"{np.mean([len(d) for d in clip.dets]):.1f} blobs/frame, "
              f"{clip.truth.visible.sum(1).mean():.1f} markers visible/frame", file=sys.stderr)
        for tname, fn in trackers.items():
            if block == "clutter" and tname == "joint":
                res, fps = run_timed(clip, TrackerConfig())
                m = metrics(clip, *res)
                m["fps"] = fps
            else:
                m = metrics(clip, *fn(clip))
            rows.append((block, clip.name, tname, m))
    print("Joint RMSE (deg) on observable joint-frames: mean / worst joint; unobs = mean RMSE where the")
    print("joint is not observable, hold = holding the last observable TRUE value there (oracle), hold_est =")
    print("holding the tracker's own last observable estimate there; wrist_mm = WRIST")
    print("position RMSE, euler = wrist Euler RMSE (deg), both over frames with >= 3 palm markers visible; rom = ROM error over observable frames (deg);")
    print("prec/rec = association precision/recall; tracked = share of frames with status ok;")
    print("lost_s = the longest run of frames without status ok (s): a track loss and its recovery;")
    print("carry = the default with the occlusion carry-over (a hidden joint keeps its last velocity, decaying);")
    print("fixedq = the default with a fixed joint process noise (the adaptive joint noise off);")
    print("nomap = the default without the static clutter map and the per-finger reset;")
    print("fullimg = the default searching the whole image every frame (not the box around the tracked hand);")
    print("surface = the default with the depth surface term on the joints no marker measures.")
    print("surf_nomiss = surface without its missed-marker rows; missed = the missed-marker rows alone (no depth pixels).")

    def line(label: str, tracker: str, vals: dict) -> str:
        return f"{label:<18} {tracker:<7} " + " ".join(
            f"{vals[c]:8.3f}" if c in ("prec", "rec", "tracked") else f"{vals[c]:8.2f}" for c in cols)

    head = f"{'clip':<18} {'tracker':<7} " + " ".join(f"{c:>8}" for c in cols)
    print(head)
    print("-" * len(head))
    for _, name, tracker, m in rows:
        print(line(name, tracker, m))
    print("-" * len(head))
    for block in dict.fromkeys(b for b, _, _, _ in rows):
        for tracker in trackers:
            ms = [m for b, _, t, m in rows if t == tracker and b == block]
            print(line(f"MEAN {block}", tracker, {c: np.nanmean([m[c] for m in ms]) for c in cols}))
    if any(b.startswith("fist") for b, _, _, _ in rows):
        print_fist_table(rows, trackers)
    if any(b == "clutter" for b, _, _, _ in rows):
        print_clutter_table(rows)
    worst_loss = max((m["lost_s"] for _, _, t, m in rows if t == "joint"),
                     default=float("nan"))
    print(f"longest stretch without status ok, default tracker, any clip: {worst_loss:.2f} s (target: recovered within 1 s)")


CLUTTER_COLS = ("prec", "rec", "mean", "worst", "wrist_mm", "tracked", "fps")


def print_clutter_table(rows: list) -> None:
    """The blue-things-that-move scenes, default tracker: association, visible RMSE, wrist, speed."""
    print()
    print("Blue things that move (issue 14 targets: prec >= 0.995, rec >= 0.97, mean (visible RMSE) <= 2.5 deg,")
    print("wrist_mm <= 2): default tracker; fps = detection + tracking frames/s (every frame detected in the box).")
    head = f"{'clip':<18} " + " ".join(f"{c:>9}" for c in CLUTTER_COLS)
    print(head)
    print("-" * len(head))
    ms = [m for b, _, t, m in rows if b == "clutter" and t == "joint"]
    for (_, name, t, m) in [r for r in rows if r[0] == "clutter" and r[2] == "joint"]:
        print(f"{name:<18} " + " ".join(f"{m[c]:9.3f}" if c in ("prec", "rec", "tracked") else f"{m[c]:9.2f}"
                                        for c in CLUTTER_COLS))
    print("-" * len(head))
    print(f"{'MEAN clutter':<18} " + " ".join(f"{np.nanmean([m[c] for m in ms]):9.3f}" for c in CLUTTER_COLS))
    print(f"{'MIN/MAX':<18} prec min {min(m['prec'] for m in ms):.3f}, rec min {min(m['rec'] for m in ms):.3f}, "
          f"RMSE max {max(m['mean'] for m in ms):.2f}, wrist max {max(m['wrist_mm'] for m in ms):.2f}")


FIST_COLS = ("unobs", "mean", "rom_all", "mcp_max_err", "pip_max_err", "mcp_max_true", "mcp_max_est",
             "pip_max_true", "pip_max_est", "tracked")


def print_fist_table(rows: list, trackers: dict) -> None:
    """The closing-fist blocks: hidden / visible RMSE, ROM error over all frames, peak MCP/PIP flexion."""
    print()
    print("Closing fist (issue 13 targets: hidden <= 8, rom_all <= 4, mcp/pip_max_err <= 5 deg): unobs = hidden-joint")
    print("RMSE, mean = visible RMSE, rom_all = |est - true range| over all frames (mean of 17 joints),")
    print("mcp/pip_max_err = |max est - max true| flexion (mean of the 4 long fingers), *_true / *_est the maxima.")
    head = f"{'clip':<18} {'tracker':<7} " + " ".join(f"{c:>12}" for c in FIST_COLS)
    print(head)
    print("-" * len(head))
    fist = [r for r in rows if r[0].startswith("fist")]
    for _, name, tracker, m in fist:
        print(f"{name:<18} {tracker:<7} " + " ".join(f"{m[c]:12.2f}" for c in FIST_COLS))
    print("-" * len(head))
    for block in dict.fromkeys(b for b, _, _, _ in fist):
        for tracker in trackers:
            ms = [m for b, _, t, m in fist if t == tracker and b == block]
            print(f"{'MEAN ' + block:<18} {tracker:<7} "
                  + " ".join(f"{np.nanmean([m[c] for m in ms]):12.2f}" for c in FIST_COLS))


if __name__ == "__main__":
    main()
