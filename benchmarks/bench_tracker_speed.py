"""Tracker speed (prints a table): one core for the in-process rows, the same synthetic clip for every row.

Rows:
    tracker           association + augmented UKF per frame, blobs detected beforehand
    tracker + surface the tracker row with the depth surface term (TrackerConfig(surface=
                      SurfaceTermConfig(enabled=True)), docs/tracker.md#depth-surface-term): it runs on
                      the frames with hidden finger joints (use --motion flex_ext to see its cost)
    detector+tracker  blob detection (in the tracker's search box, as `handtrack track`) + association + UKF
    filterpy          the same hand model and associations run through filterpy's
                      UnscentedKalmanFilter (per-sigma-point fx/hx calls, additive noise)
    our filter        handtrack's HandFilter doing exactly that work (predict + 2D update with the
                      same associations): the like-for-like ratio
    replay only       reading the .oni (colour JPEG + depth decoding), no processing; in this process
                      and in a worker process (drivers.prefetch.ProcessPrefetch, what `track` uses)
    track --replay    the whole command end to end on a 30 s recording (--e2e-frames 900; subprocess,
                      includes the ~1 s start-up, which is also shown on its own)

    .venv/bin/python benchmarks/bench_tracker_speed.py [--seconds 3] [--repeat 5] [--e2e-frames 900]
                                                       [--motion flex_ext] [--no-e2e]

``--no-e2e`` skips the .oni and end-to-end rows (the in-process rows only, for side-by-side runs).
"""

from __future__ import annotations

import os

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")  # one core

import argparse  # noqa: E402
import contextlib  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import cv2  # noqa: E402
import numpy as np  # noqa: E402

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

from drivers.base import Frame  # noqa: E402
from handtrack.calib.calibration import calibrate_from_pixels, save_calibration  # noqa: E402
from handtrack.model.conventions import STATE_DIM  # noqa: E402
from handtrack.detect.detector import detect_markers  # noqa: E402
from handtrack.filter.hand_filter import state_mean, state_residual  # noqa: E402
from handtrack.model.camera import project  # noqa: E402
from handtrack.synth.clip import SyntheticClip  # noqa: E402
from handtrack.synth.scene import SceneConfig  # noqa: E402
from handtrack.tracking.pipeline import TrackingRun  # noqa: E402
from handtrack.tracking.surface_term import SurfaceTermConfig  # noqa: E402
from handtrack.tracking.tracker import Tracker, TrackerConfig  # noqa: E402


@contextlib.contextmanager
def one_core():
    """Run the block single-threaded (one BLAS thread, set at import; one OpenCV thread): one core's
    work. (Pinning the process to one CPU measured the VM's interrupts on that CPU instead.)"""
    threads = cv2.getNumThreads()
    cv2.setNumThreads(1)
    try:
        yield
    finally:
        cv2.setNumThreads(threads)


def time_tracker(cal, dets, frames, repeat: int, with_detector: bool,
                 config: TrackerConfig | None = None) -> tuple[float, list]:
    """Frames/s of the tracker alone (the full-image blobs of ``dets``), or of the loop of
    ``handtrack track`` (:class:`TrackingRun`: search box, detection, step) with the detector;
    ``config`` the tracker's (default: ``TrackerConfig()``)."""
    config = TrackerConfig() if config is None else config
    best = np.inf
    labels_out = []
    for _ in range(repeat):
        if with_detector:
            run = TrackingRun(cal, config)
        else:
            t = Tracker.from_calibration(cal, config)
        labels_out = []
        t0 = time.perf_counter()
        for d, f in zip(dets, frames):
            if with_detector:   # as `handtrack track`: search the box around the tracked hand
                step = run.step(f)
                d, e = step.detections, step.estimate
            else:
                e = t.step(d.centroids_px, depth_mm=f.depth, timestamp_us=f.timestamp_us, roi=None, rgb=f.rgb)
            labels_out.append((e.labels, d.centroids_px))
        best = min(best, time.perf_counter() - t0)
    return len(frames) / best, labels_out


def time_filterpy(cal, labels, frames, repeat: int) -> float:
    """The same state, process model and 2D measurement model with filterpy's UKF (fx/hx per sigma point)."""
    from filterpy.kalman import MerweScaledSigmaPoints, UnscentedKalmanFilter

    t = Tracker.from_calibration(cal, TrackerConfig())
    hf = t.filter
    cfg = hf.config
    sp = cfg.sigma_points
    dt = 1.0 / 30.0

    def fx(x, dt):
        return hf._fx(x[None, :], np.zeros((1, 3)), dt)[0]

    def hx(x, idx):
        P3 = hf.markers_camera_mm(x[None, :])[0, idx]
        return project(P3, cal.intrinsics).reshape(-1)

    def mean_fn(sigmas, Wm):
        return state_mean(np.asarray(sigmas), np.asarray(Wm))

    def resid(a, b):
        return state_residual(np.asarray(a)[None, :], np.asarray(b))[0]

    best = np.inf
    for _ in range(repeat):
        ukf = UnscentedKalmanFilter(STATE_DIM, 42, dt, hx=hx, fx=fx,
                                    points=MerweScaledSigmaPoints(STATE_DIM, sp.alpha, sp.beta, sp.kappa,
                                                                  subtract=resid),
                                    x_mean_fn=mean_fn, residual_x=resid)
        ukf.x = hf.x.copy()
        ukf.P = hf.initial_covariance()
        q = np.zeros(STATE_DIM)
        q[3:6] = (cfg.noise.accel_mm_s2 * dt) ** 2
        q[6:9] = (cfg.noise.omega_rad_s * dt) ** 2
        q[9:] = (cfg.theta_sigma_rad_s() * dt) ** 2
        ukf.Q = np.diag(q)
        t0 = time.perf_counter()
        for lab, cents in labels:
            ukf.predict()
            sel = np.flatnonzero(lab > 0)
            if len(sel) >= 3:
                idx = lab[sel] - 1
                ukf.update(cents[sel].reshape(-1), R=np.eye(2 * len(sel)) * cfg.sigma_px ** 2, idx=idx)
        best = min(best, time.perf_counter() - t0)
    return len(labels) / best


def time_filter(cal, labels, repeat: int) -> float:
    """Our HandFilter on exactly the filterpy row's work: predict, then the 2D update with the given
    associations (no association, depth, checks or outputs) — the like-for-like filter comparison."""
    from handtrack.filter.hand_filter import HandFilterConfig

    best = np.inf
    for _ in range(repeat):
        hf = Tracker.from_calibration(cal, TrackerConfig(filter=HandFilterConfig(use_depth=False))).filter
        t0 = time.perf_counter()
        for lab, cents in labels:
            hf.predict(1.0 / 30.0)
            pm = hf.predict_measurements()
            sel = np.flatnonzero(lab > 0)
            if len(sel) >= 3:
                hf.update(pm, lab[sel] - 1, cents[sel])
        best = min(best, time.perf_counter() - t0)
    return len(labels) / best


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seconds", type=float, default=3.0)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--motion", default="grasp")
    ap.add_argument("--e2e-frames", type=int, default=900,
                    help="length of the recording for the end-to-end rows (900 = a 30 s session)")
    ap.add_argument("--no-e2e", action="store_true", help="skip the .oni and end-to-end rows")
    args = ap.parse_args()
    clip = SyntheticClip(SceneConfig(motion=args.motion, seconds=args.seconds, n_clutter=4, seed=2))
    frames = list(clip)
    f0 = frames[0]
    cal = calibrate_from_pixels(Frame(0, f0.timestamp_us, f0.rgb, f0.depth), clip.truth.pixels[0], clip.intrinsics,
                                handedness="right", source="bench")
    dets = [detect_markers(f.rgb, cal.detector)
            for f in frames]
    n = len(frames)
    rows = []
    with one_core():
        fps_tracker, labels = time_tracker(cal, dets, frames, args.repeat, with_detector=False)
        rows.append(("tracker (association + UKF)", fps_tracker))
        fps_surface, _ = time_tracker(cal, dets, frames, args.repeat, with_detector=False,
                                      config=TrackerConfig(surface=SurfaceTermConfig(enabled=True)))
        rows.append(("tracker + depth surface term", fps_surface))
        fps_det, _ = time_tracker(cal, dets, frames, args.repeat, with_detector=True)
        rows.append(("detector + tracker", fps_det))
        t0 = time.perf_counter()
        for f in frames:
            detect_markers(f.rgb, cal.detector)
        rows.append((f"detector alone ({np.mean([len(d) for d in dets]):.0f} blobs/frame)",
                     n / (time.perf_counter() - t0)))
        fps_fp = time_filterpy(cal, labels, frames, max(1, args.repeat // 3))
        rows.append(("filterpy UKF, same model", fps_fp))
        fps_filter = time_filter(cal, labels, args.repeat)
        rows.append(("our filter on the same work (predict + 2D update)", fps_filter))

    if not args.no_e2e:
        with tempfile.TemporaryDirectory() as tmp:
            _e2e_rows(args, clip, frames, cal, rows, Path(tmp))
    _print(args, n, rows, fps_filter, fps_fp, fps_tracker)


def _e2e_rows(args, clip, frames, cal, rows: list, tmp: Path) -> None:
    """The .oni replay and ``track --replay`` end-to-end rows (appended to ``rows``)."""
    n = len(frames)
    from drivers.oni.reader import OniFileReader
    from drivers.oni.writer import OniWriter

    oni = tmp / "bench.oni"
    cam = clip.camera
    reps = max(1, int(np.ceil(args.e2e_frames / n)))
    with OniWriter(oni, width=cam.width, height=cam.height, fps=30.0, hfov_rad=cam.hfov_rad,
                   vfov_rad=cam.vfov_rad) as w:
        for r in range(reps):
            for f in frames:
                w.write(f.rgb, f.depth, int(f.timestamp_us + r * n * 1e6 / 30.0))
    n_oni = reps * n
    t0 = time.perf_counter()
    with OniFileReader(oni) as rd:
        for _ in rd:
            pass
    fps_replay = n_oni / (time.perf_counter() - t0)
    rows.append(("replay only (.oni read)", fps_replay))
    from drivers.prefetch import ProcessPrefetch
    t0 = time.perf_counter()
    with ProcessPrefetch(oni) as src:
        for _ in src:
            pass
    rows.append(("replay only, decoded in a worker process", n_oni / (time.perf_counter() - t0)))
    calp = tmp / "cal.json"
    save_calibration(cal, calp)
    exe = Path(sys.executable).parent / "handtrack"
    out = tmp / "out.h5"
    t0 = time.perf_counter()
    subprocess.run([str(exe), "track", "--replay", str(oni), "--calibration", str(calp), "-o", str(out),
                    "--quiet"], check=True, capture_output=True)
    t_e2e = time.perf_counter() - t0
    fps_e2e = n_oni / t_e2e
    rows.append((f"track --replay end to end ({n_oni} frames)", fps_e2e))
    t0 = time.perf_counter()
    subprocess.run([str(exe), "track", "--replay", str(oni), "--calibration", str(calp), "-o", str(out),
                    "--quiet", "--force", "--frames", "1"], check=True, capture_output=True)
    t_start = time.perf_counter() - t0
    rows.append(("  of which start-up (track --frames 1), s", t_start))
    rows.append(("track --replay without start-up", (n_oni - 1) / max(t_e2e - t_start, 1e-9)))
    from handtrack.calib.calibration import load_calibration
    from drivers.oni.reader import OniFileReader as _R
    with _R(oni) as rd:
        decoded = [f for _, f in zip(range(60), rd)]
    cal2 = load_calibration(calp)
    nb = np.mean([len(detect_markers(f.rgb, cal2.detector)) for f in decoded])
    rows.append((f"  blobs/frame on the decoded .oni (JPEG): {nb:.0f}", float("nan")))


def _print(args, n: int, rows: list, fps_filter: float, fps_fp: float, fps_tracker: float) -> None:
    """The table of ``rows`` (name, frames/s; ", s" rows are seconds, NaN rows information)."""
    print(f"Synthetic clip: {args.motion}, {n} frames 640x480, 4 clutter blobs; in-process rows "
          f"single-threaded (one BLAS, one OpenCV thread); `track` and the worker row use both cores")
    print(f"{'what':<48} {'frames/s':>10} {'ms/frame':>9} {'x real time':>12}")
    for name, fps in rows:
        if name.endswith(", s"):
            print(f"{name:<48} {fps:10.2f}")
        elif fps != fps:   # NaN: an information row
            print(name)
        else:
            print(f"{name:<48} {fps:10.1f} {1e3 / fps:9.2f} {fps / 30.0:12.2f}")
    print(f"{'ratio our filter / filterpy (same work)':<48} {fps_filter / fps_fp:10.1f}")
    print(f"{'ratio whole tracker / filterpy filter alone':<48} {fps_tracker / fps_fp:10.1f}")


if __name__ == "__main__":
    main()
