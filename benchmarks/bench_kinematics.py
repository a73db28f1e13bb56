"""Timing of the hand model: batched FK + projection (K = 53 sigma points, K = 1000), IK per solve, and
the filter core of one tracker frame (HandFilter predict / predict_measurements / update, association).

Run: .venv/bin/python benchmarks/bench_kinematics.py   (prints a table; numbers depend on the machine)
"""

from __future__ import annotations

import time

import numpy as np

from drivers.base import Intrinsics
from handtrack.tracking.association import associate
from handtrack.model.geometry import HandGeometry, RigidTransform
from handtrack.filter.hand_filter import HandFilter
from handtrack.model.camera import sample_depth
from handtrack.model.ik import solve_ik
from handtrack.model.kinematics import (JOINT_LIMITS_DEG, markers_in_camera, markers_in_w0, named_pose_deg,
    synthetic_calibration_points)
from handtrack.model.camera import project
from handtrack.model.rotations import so3_exp


def best_of(fn, repeats: int, rounds: int = 5) -> float:
    """Best mean seconds per call over ``rounds`` rounds of ``repeats`` calls."""
    best = np.inf
    for _ in range(rounds):
        t0 = time.perf_counter()
        for _ in range(repeats):
            fn()
        best = min(best, (time.perf_counter() - t0) / repeats)
    return best


def filter_core_rows(geometry: HandGeometry, g: RigidTransform, intr: Intrinsics,
                     rng: np.random.Generator) -> list[tuple[str, float]]:
    """One frame's filter work on a synthetic hand: 21 markers seen (1 px noise), 4 clutter blobs, depth."""
    f = HandFilter(geometry, g, intr, initial_angles_rad=np.deg2rad(named_pose_deg("calibration")))
    x0, P0 = f.ukf.x.copy(), f.ukf.P.copy()
    f.predict(1 / 30)
    pm = f.predict_measurements()
    blobs = np.vstack([pm.markers.y_px + rng.normal(scale=1.0, size=(21, 2)),
                       rng.uniform([0, 0], [640, 480], size=(4, 2))])
    depth = np.full((480, 640), 900, np.uint16)
    for (u, v), z in zip(np.rint(pm.markers.y_px).astype(int), pm.z_pred_mm):
        depth[max(v - 4, 0):v + 5, max(u - 4, 0):u + 5] = int(round(z))
    blob_z = sample_depth(depth, blobs)
    assoc = associate(blobs, pm.markers, image_area_px2=640 * 480, measurement_depth_mm=blob_z)
    idx = assoc.associated_markers
    meas = assoc.marker_to_measurement[idx]
    x1, P1 = f.ukf.x.copy(), f.ukf.P.copy()

    def predict() -> None:
        f.ukf.x, f.ukf.P = x0.copy(), P0.copy()
        f.predict(1 / 30)

    def update() -> None:
        f.ukf.x, f.ukf.P = x1.copy(), P1.copy()
        f.update(pm, idx, blobs[meas], blob_z[meas])

    return [
        ("HandFilter.predict (K = 59)", best_of(predict, 300)),
        ("HandFilter.predict_measurements (K = 53)", best_of(f.predict_measurements, 300)),
        ("HandFilter.markers_camera_mm, K = 1 (estimate)", best_of(lambda: f.markers_camera_mm(x1[None]), 300)),
        ("sample_depth, 25 blobs", best_of(lambda: sample_depth(depth, blobs), 300)),
        ("associate (joint), 25 blobs", best_of(lambda: associate(blobs, pm.markers, image_area_px2=640 * 480,
                                                                  measurement_depth_mm=blob_z), 300)),
        (f"HandFilter.update ({len(idx)} markers + depth)", best_of(update, 300)),
    ]


def main() -> None:
    rng = np.random.default_rng(0)
    geometry = HandGeometry.from_points_w0(synthetic_calibration_points())
    R = so3_exp(np.array([np.pi, 0.0, 0.0]))          # camera looking down on the back of the hand
    g = RigidTransform(R, -R @ np.array([90.0, 0.0, 650.0]))
    intr = Intrinsics.default_for(640, 480)
    lim = np.deg2rad(JOINT_LIMITS_DEG)
    rows = []
    for K in (1, 53, 1000):
        theta = rng.uniform(lim[:, 0], lim[:, 1], size=(K, 17))
        T = rng.normal(scale=20, size=(K, 3))
        e = rng.normal(scale=0.3, size=(K, 3))
        reps = max(3, 2000 // K)
        t_w0 = best_of(lambda: markers_in_w0(geometry, theta), reps)
        t_cam = best_of(lambda: project(markers_in_camera(geometry, g, theta, T, e), intr), reps)
        rows.append((f"markers_in_w0, K={K}", t_w0))
        rows.append((f"markers_in_camera + project, K={K}", t_cam))
    rows += filter_core_rows(geometry, g, intr, rng)
    cases = []
    for _ in range(100):
        theta = rng.uniform(lim[:, 0], lim[:, 1])
        T = rng.normal(scale=30, size=3)
        e = rng.uniform(-0.8, 0.8, size=3)
        cases.append(markers_in_camera(geometry, g, theta[None], T[None], e[None])[0])
    times = []
    for y in cases:
        t0 = time.perf_counter()
        solve_ik(geometry, g, y)
        times.append(time.perf_counter() - t0)
    noisy = []
    for y in cases:
        yn = y + rng.normal(scale=1.0, size=y.shape)
        t0 = time.perf_counter()
        solve_ik(geometry, g, yn)
        noisy.append(time.perf_counter() - t0)
    print(f"{'operation':45s} {'µs per call':>12s}")
    for name, t in rows:
        print(f"{name:45s} {t * 1e6:12.1f}")
    print(f"{'solve_ik (wrist + 17 joints), exact, median':45s} {np.median(times) * 1e6:12.1f}")
    print(f"{'solve_ik, exact, max of 100':45s} {np.max(times) * 1e6:12.1f}")
    print(f"{'solve_ik, 1 mm noise, median':45s} {np.median(noisy) * 1e6:12.1f}")


if __name__ == "__main__":
    main()
