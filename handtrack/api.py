"""handtrack from Python: open a recording, calibrate, track, read a track file.

The handful of functions a notebook needs; ``import handtrack`` re-exports them (lazily, so
importing a low layer such as :mod:`handtrack.model.rotations` stays cheap)::

    import handtrack
    cal = handtrack.calibrate("session.oni")                  # hand flat at frame 0: automatic
    estimates = handtrack.track("session.oni", cal, output="session.h5")
    track = handtrack.read_track("session.h5")
"""

from __future__ import annotations

import dataclasses
import itertools
import os
from pathlib import Path
from typing import Iterable, Sequence

import numpy as np

from drivers.base import Frame, FrameSource, Intrinsics
from handtrack.calib.calibration import (Calibration, calibrate_from_pixels, infer_handedness_from_pixels,
                                         load_calibration, read_points_csv, save_calibration)
from handtrack.errors import InputFileError
from handtrack.io.trackio import TrackData, open_track_writer, read_track, write_smoothed_track
from handtrack.tracking.estimate import FrameEstimate
from handtrack.tracking.pipeline import TrackingRun, check_calibration_matches, check_streams
from handtrack.tracking.tracker import TrackerConfig

__all__ = ["Calibration", "FrameEstimate", "TrackData", "calibrate", "calibrate_frame", "load_calibration",
           "open_recording", "read_track", "save_calibration", "track"]

# Frames whose depth is averaged by a calibration (as ``calibrate --depth-frames``): one frame of
# sensor depth noise tilts g_w0c by up to ~3 deg, ten bring it under 1 deg.
CALIBRATION_DEPTH_FRAMES = 10


def open_recording(path: str | os.PathLike[str], *, start: int = 0, player: str = "python") -> FrameSource:
    """The frames of a recording (``.oni``) from frame ``start``; use it as a context manager."""
    from drivers.sources import open_replay

    if not Path(path).exists():
        raise InputFileError(f"{path}: recording not found")
    return open_replay(str(path), player=player, start=start)


def calibrate_frame(frame: Frame, following: Iterable[Frame], intrinsics: Intrinsics, *, source: str,
                    pixels: np.ndarray | None = None, hand: str | None = None) -> Calibration:
    """Calibration on ``frame`` (marker depths averaged over it and the ``following`` frames).

    ``pixels`` (21, 2) the markers in conventions order; None: found automatically (hand flat,
    fingers extended). ``hand`` "right"/"left", None: inferred.
    """
    from handtrack.detect.autolabel import auto_label
    from handtrack.detect.detector import detect_markers

    if pixels is None:
        pixels, handedness = auto_label(detect_markers(frame.rgb), frame.depth, intrinsics, hand=hand)
    else:
        handedness = hand or infer_handedness_from_pixels(frame, np.asarray(pixels), intrinsics)
    return calibrate_from_pixels(frame, np.asarray(pixels), intrinsics, handedness=handedness, source=source,
                                 extra_depths=[f.depth for f in following if f.depth is not None])


def calibrate(recording: str | os.PathLike[str], *, frame: int = 0,
              points: np.ndarray | Sequence | str | os.PathLike[str] | None = None, hand: str | None = None,
              depth_frames: int = CALIBRATION_DEPTH_FRAMES) -> Calibration:
    """Calibrate on frame ``frame`` of ``recording``: from ``points`` ((21, 2) pixels, or a points
    CSV file as ``calibrate --points``), or automatically when None."""
    if isinstance(points, (str, os.PathLike)):
        points = read_points_csv(points)
    with open_recording(recording, start=frame) as src:
        frames = list(itertools.islice(iter(src), max(int(depth_frames), 1)))
        intrinsics = src.intrinsics
    if not frames:
        raise InputFileError(f"{recording}: no frame {frame}")
    first = frames[0] if frames[0].index == frame else dataclasses.replace(frames[0], index=frame)
    return calibrate_frame(first, frames[1:], intrinsics, source=str(recording),
                           pixels=None if points is None else np.asarray(points, dtype=float), hand=hand)


def track(recording: str | os.PathLike[str], calibration: Calibration | str | os.PathLike[str], *,
          output: str | os.PathLike[str] | None = None, smooth: bool = False, start: int = 0,
          max_frames: int | None = None, config: TrackerConfig | None = None,
          overwrite: bool = False) -> list[FrameEstimate]:
    """Track ``recording`` as ``handtrack track --replay`` does; returns every frame's estimate
    (filtered, in memory: about 6 kB a frame). A calibration for another camera or image size is
    refused (:class:`~handtrack.errors.TrackingError`).

    ``output``: also write the HDF5 track file (``smooth``: then replaced by the RTS-smoothed
    track, as ``--smooth``). ``config``: tracker options (its ``fps`` is the recording's).
    """
    from drivers.outputs import check_output

    cal = calibration if isinstance(calibration, Calibration) else load_calibration(calibration)
    # as the CLI: the suffix, no symlink, never the recording or the calibration, not an existing file
    # without ``overwrite`` (then the writer claims the name exclusively, also against a parallel run)
    out = None if output is None else check_output(
        output, force=overwrite, suffixes=(".h5", ".hdf5"), what="track file",
        inputs=(recording, None if isinstance(calibration, Calibration) else calibration))
    with open_recording(recording, start=start) as src:
        check_streams(src, str(recording))
        check_calibration_matches(cal, src.intrinsics, src.width, src.height, where=str(recording))
        run_config = dataclasses.replace(config or TrackerConfig(), fps=float(src.fps or 30.0), keep_history=smooth)
        run = TrackingRun(cal, run_config, start="auto", recording=str(recording), where=str(recording))
        attrs = {"smoothed": 0, "association": run_config.association.method,
                 "depth_used": int(run_config.filter.use_depth)}
        writer = None if out is None else open_track_writer(out, cal, source=str(recording), fps=run_config.fps,
                                                            attrs=attrs, overwrite=overwrite)
        estimates: list[FrameEstimate] = []
        try:
            for est in run.track(src, max_frames=max_frames):
                estimates.append(est)
                if writer is not None:
                    writer.append(est)
        finally:
            if writer is not None:
                writer.close()
    if out is not None and smooth and len(estimates) > 1:
        write_smoothed_track(out, run.smoothed_fields(), cal, source=str(recording), fps=run_config.fps,
                             attrs={**attrs, "smoothed": 1})
    return estimates
