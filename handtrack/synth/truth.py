"""Ground-truth files of a synthetic clip: ``clip.truth.h5``, ``clip.points.csv`` (docs/conventions.md#tracking-output).

``clip.truth.h5`` is a tracking-output file (:class:`handtrack.io.trackio.TrackWriter`
layout) holding the TRUE values: ``joints/angles`` (std 0), ``wrist/*`` (WRIST
in the camera frame, its velocity ``R_w0c dT/dt``, Euler angles relative to
W0), ``markers/position`` (all 21 by forward kinematics), ``markers/observed``
(the true pixel of every visible marker, NaN otherwise, i.e. a perfect detector
and association), ``quality/n_associated`` (visible markers),
``quality/n_clutter`` (clutter blobs on screen), plus

    truth/pixels   (N, 21, 2) px    projection of every marker (NaN if behind the camera)
    truth/visible  (N, 21)    bool  the marker's disc is visible in the colour image
    truth/in_view  (N, 21)    bool  its projected centre lies inside the image

Each carries ``units`` and the 21 marker ``names`` (MARKER_NAMES), as ``markers/*`` do.

The root attribute ``calibration`` is the TRUE calibration (docs/conventions.md#calibration-file: frame-0
pixels and 3D points, g_w0c, chain geometry, initial angles, the detector's
blue prior and default area limits; it loads with
:func:`handtrack.calib.calibration.load_calibration`) and ``synthetic`` the scene
configuration (JSON). ``clip.truth.calibration.json`` is the same text as a
file, for ``handtrack track --calibration``.

``clip.points.csv``: header ``marker,u,v``, the 21 frame-0 pixels, as a user's
clicks would give them.
"""

from __future__ import annotations

__all__ = ["TRUTH_EXTRA", "calibration_dict", "calibration_json", "marker_geometry", "scene_json",
           "true_detector_settings", "truth_calibration_path", "truth_paths", "write_points_csv",
           "write_truth"]

import csv
import dataclasses
import json
import os
from pathlib import Path

import numpy as np

from handtrack.model.conventions import MARKER_NAMES, N_MARKERS
from handtrack.io.trackio import TrackWriter

TRUTH_EXTRA = {
    "truth/pixels": ((N_MARKERS, 2), "float64", "px"),
    "truth/visible": ((N_MARKERS,), "bool", "1"),
    "truth/in_view": ((N_MARKERS,), "bool", "1"),
}


def truth_paths(oni_path: str | os.PathLike) -> tuple[Path, Path]:
    """``clip.oni`` → (``clip.truth.h5``, ``clip.points.csv``) beside it."""
    p = Path(oni_path)
    stem = p.name[: -len(p.suffix)] if p.suffix else p.name
    return p.with_name(stem + ".truth.h5"), p.with_name(stem + ".points.csv")


def truth_calibration_path(oni_path: str | os.PathLike) -> Path:
    """``clip.oni`` → ``clip.truth.calibration.json`` beside it (the true calibration,
    docs/conventions.md#calibration-file)."""
    p = Path(oni_path)
    stem = p.name[: -len(p.suffix)] if p.suffix else p.name
    return p.with_name(stem + ".truth.calibration.json")


def calibration_dict(clip, recording: str) -> dict:
    """The true calibration of ``clip`` (a :class:`~handtrack.synth.clip.SyntheticClip`) as JSON
    (docs/conventions.md#calibration-file)."""
    t = clip.truth
    K = clip.intrinsics
    return {
        "format": "handtrack-calibration", "version": 1,
        "image_size": [K.width, K.height],
        "intrinsics": K.to_dict(),
        "source": {"recording": recording, "frame_index": 0},
        "handedness": clip.hand.handedness,
        "markers": {"names": list(MARKER_NAMES), "pixels": t.pixels[0].tolist(),
                    "points_mm": t.markers_cam_mm[0].tolist()},
        "g_w0c": clip.g_w0c.to_dict(),
        "chains": marker_geometry(clip).to_dict(),
        "initial_angles_deg": np.rad2deg(t.theta_rad[0]).tolist(),
        "ik_rms_mm": 0.0,
        "detector": true_detector_settings(K.width),
        "warnings": [],
        "synthetic": True,
    }


def true_detector_settings(width_px: int) -> dict:
    """The ``detector`` block of the true calibration: the built-in blue prior and the default blob-area
    limits for the image width (what :func:`handtrack.calib.calibration.load_calibration` requires)."""
    from handtrack.detect.detector import DetectorConfig, default_area_limits_px
    lo, hi = default_area_limits_px(int(width_px))
    return DetectorConfig(min_area_px=float(lo), max_area_px=float(hi)).to_dict()


def calibration_json(clip, recording: str) -> str:
    """The true calibration as the text of a ``calibration.json`` (the same text as the truth file's
    ``calibration`` attribute)."""
    return json.dumps(calibration_dict(clip, recording), indent=1) + "\n"


def marker_geometry(clip):
    """The chain geometry a perfect calibration measures from the frame-0 markers
    (docs/conventions.md#hand-model: lengths between markers). It equals the subject's skeleton ``clip.hand.geometry`` unless the markers are stuck off the
    joint line (``marker_offset_mm``); then it is what the tracker's model can know."""
    from handtrack.model.geometry import HandGeometry
    return HandGeometry.from_points_w0(clip.g_w0c.inverse().apply(clip.truth.markers_cam_mm[0]),
                                       clip.hand.handedness)


def scene_json(clip) -> str:
    """The scene configuration (and the derived camera) as JSON text."""
    cfg = clip.config.flat_dict()
    cfg["camera_used"] = dataclasses.asdict(clip.camera)
    cfg["wrist_centre_w0_mm"] = clip.hand.wrist_centre_w0_mm.tolist()
    cfg["table_z_w0_mm"] = clip.hand.table_z_mm
    return json.dumps(cfg)


def write_truth(path: str | os.PathLike, clip, *, recording: str) -> None:
    """Write the truth of every frame of ``clip`` (visibility must already be recorded by rendering)."""
    if not clip.all_rendered:
        raise ValueError("write_truth: render every frame first (visibility is recorded while rendering)")
    t = clip.truth
    n = t.n_frames
    g = clip.g_w0c
    observed = np.where(t.visible[..., None], t.pixels, np.nan)
    with TrackWriter(path, source=recording, calibration_json=calibration_json(clip, recording),
                     fps=clip.config.fps, handedness=clip.hand.handedness, extra=TRUTH_EXTRA,
                     flush_every=max(30, n), overwrite=True, attrs={"synthetic": scene_json(clip)}) as w:
        w.append_batch(
            frame_index=np.arange(n), timestamp_us=t.timestamp_us,
            angles_deg=np.rad2deg(t.theta_rad), angles_std_deg=np.zeros((n, 17)),
            wrist_position_mm=t.wrist_position_cam_mm(g), wrist_velocity_mm_s=t.wrist_velocity_cam_mm_s(g),
            wrist_euler_deg=np.rad2deg(t.euler_rad), markers_position_mm=t.markers_cam_mm,
            markers_observed_px=observed, n_associated=t.visible.sum(axis=1).astype(np.int32),
            n_clutter=t.n_clutter_visible.astype(np.int32),
            extra_values={"truth/pixels": t.pixels, "truth/visible": t.visible, "truth/in_view": t.in_view})
    import h5py
    with h5py.File(path, "r+") as f:                # per-marker datasets carry the MARKER_NAMES, as markers/* do
        for name in TRUTH_EXTRA:
            f[name].attrs["names"] = list(MARKER_NAMES)


def write_points_csv(path: str | os.PathLike, pixels: np.ndarray) -> None:
    """``marker,u,v`` with the 21 MARKER_NAMES in order, pixels to 1/1000 px."""
    pixels = np.asarray(pixels, float)
    if pixels.shape != (N_MARKERS, 2) or not np.all(np.isfinite(pixels)):
        raise ValueError(f"points: expected 21 finite (u, v) pixels, got shape {pixels.shape}")
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["marker", "u", "v"])
        for name, (u, v) in zip(MARKER_NAMES, pixels):
            w.writerow([name, f"{u:.3f}", f"{v:.3f}"])
