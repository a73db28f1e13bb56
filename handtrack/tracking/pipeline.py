"""The frame loop: for every frame, search box → detect markers → tracker step, and what a run keeps
for the summary (status counts, skipped frames) and for the offline smoothing pass.

``handtrack track``, the notebook API, the benchmarks and the tests all track through
:class:`TrackingRun` (or :func:`track_frames`). Writing is the caller's: this layer does not know
files (a writer is anything with ``append(estimate)``).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterable, Iterator, Literal

import numpy as np

from drivers.base import Frame
from handtrack.detect.detector import Detections, detect_markers
from handtrack.errors import TrackingError
from handtrack.tracking.association import BlobAppearance
from handtrack.tracking.colour_adapt import MarkerColourAdapter
from handtrack.tracking.estimate import QUALITY_FIELDS, STATUS_NAMES, STATUS_OK, FrameEstimate
from handtrack.tracking.tracker import Tracker, TrackerConfig

__all__ = ["Detect", "FrameGaps", "INTRINSICS_RTOL", "RunStats", "StartPose", "TrackedFrame", "TrackingRun",
           "calibration_detector", "calibration_pose_holds", "check_calibration_matches", "check_frame",
           "check_streams", "track_frames"]

# (frame, search box or None) -> the frame's blobs
Detect = Callable[[Frame, "tuple[float, float, float, float] | None"], Detections]
# "calibration": the first frame is in the calibration pose (g = identity); "search": re-acquire
# at the first frame (palm search in 3D, wide gate); "auto": search unless the first frame is
# the calibration's own frame of the same recording (see :func:`calibration_pose_holds`)
StartPose = Literal["calibration", "search", "auto"]
# the per-frame values the smoothing pass copies from the filtered run (the rest it recomputes)
_KEPT_FIELDS = ("frame_index", "timestamp_us", "markers_observed_px", "n_associated", "n_clutter",
                *(f.name for f in QUALITY_FIELDS))


# Relative tolerance when comparing a calibration's intrinsics with the recording's.
INTRINSICS_RTOL = 0.01


def check_calibration_matches(cal: Any, intrinsics: Any, width: int, height: int, *, where: str) -> None:
    """Raise :class:`TrackingError` if the calibration's image size or intrinsics differ from the source's."""
    cw, ch = (int(v) for v in cal.image_size)
    if (cw, ch) != (int(width), int(height)):
        raise TrackingError(f"calibration is for {cw}x{ch} images but {where} is {width}x{height}; "
                            f"calibrate on this source")
    ci = cal.intrinsics
    for name in ("fx", "fy", "cx", "cy"):
        a, b = float(getattr(ci, name)), float(getattr(intrinsics, name))
        if not math.isclose(a, b, rel_tol=INTRINSICS_RTOL):
            raise TrackingError(f"calibration intrinsics {name}={a:.2f} differ from {where}'s {name}={b:.2f}; "
                                f"calibrate on this source")


def check_streams(src: Any, where: str) -> None:
    """Raise :class:`TrackingError` if the source declares streams and lacks colour or depth."""
    streams = getattr(src, "streams", None)
    if isinstance(streams, dict):
        for kind, label in (("color", "colour"), ("depth", "depth")):
            if kind not in streams:
                raise TrackingError(f"{where} has no {label} stream; tracking needs colour and depth")


def check_frame(frame: Frame, where: str) -> None:
    """Raise :class:`TrackingError` if ``frame`` lacks colour or depth (``where`` names the source)."""
    if frame.rgb is None or frame.depth is None:
        raise TrackingError(f"{where}: frame {frame.index} lacks {'colour' if frame.rgb is None else 'depth'}")


def calibration_detector(calibration: Any) -> Detect:
    """Marker detection with the calibration's detector settings (colour model, blob limits), in the search box."""
    config = calibration.detector

    def detect(frame: Frame, roi: tuple[float, float, float, float] | None) -> Detections:
        return detect_markers(frame.rgb, config, roi=roi)

    return detect


def calibration_pose_holds(calibration: Any, first: Frame, recording: str | None) -> bool:
    """True if ``first`` is the frame the calibration was taken on: same index, same recording
    (by file name). A live sensor (``recording`` None) never is."""
    return (recording is not None and int(first.index) == int(calibration.frame_index)
            and Path(str(calibration.source)).name == Path(recording).name)


@dataclass
class FrameGaps:
    """Frames the source skipped: numbered but never seen, or a timestamp gap of whole periods."""

    fps: float
    skipped: int = 0
    _last_index: int | None = None
    _last_ts: int | None = None

    def see(self, index: int, timestamp_us: int) -> None:
        """Count the frames missing between the previous frame seen and this one."""
        if self._last_index is not None:
            gap_frames = index - self._last_index - 1
            if self._last_ts is not None and timestamp_us > self._last_ts:
                periods = (timestamp_us - self._last_ts) * 1e-6 * self.fps
                gap_frames = max(gap_frames, int(round(periods)) - 1 if periods > 1.5 else 0)
            self.skipped += max(gap_frames, 0)
        self._last_index, self._last_ts = index, timestamp_us


@dataclass
class RunStats:
    """Counts over the frames tracked so far."""

    n_frames: int = 0
    n_associated: int = 0                 # summed over frames
    status_counts: np.ndarray = field(default_factory=lambda: np.zeros(len(STATUS_NAMES), dtype=np.int64))

    def add(self, est: FrameEstimate) -> None:
        self.n_frames += 1
        self.n_associated += est.n_associated
        self.status_counts[est.status] += 1


@dataclass(frozen=True)
class TrackedFrame:
    """One step of the loop: where the blobs were searched, what was found, what the tracker made of it."""

    roi: tuple[float, float, float, float] | None
    detections: Detections
    estimate: FrameEstimate


class TrackingRun:
    """One pass of a tracker over a stream of frames.

    ``config.keep_history`` keeps what :meth:`smoothed_fields` needs (the RTS-smoothed track
    without re-reading any output). ``detect`` defaults to the calibration's detector whose colour model
    follows the markers' colour over the session (``colour``, :class:`MarkerColourAdapter`).
    """

    def __init__(self, calibration: Any, config: TrackerConfig = TrackerConfig(), *,
                 start: StartPose = "calibration", recording: str | None = None,
                 detect: Detect | None = None, where: str = "source") -> None:
        if start not in ("calibration", "search", "auto"):
            raise ValueError(f"start must be 'calibration', 'search' or 'auto', not {start!r}")
        self.calibration = calibration
        self.tracker = Tracker.from_calibration(calibration, config)
        self.stats = RunStats()
        self.gaps = FrameGaps(fps=float(config.fps))
        self._start: StartPose | None = start
        self._recording = recording
        # the calibration's detector, its colour model following the markers' colour (white balance,
        # exposure) over the session; a detect function given is used as it is
        self.colour = MarkerColourAdapter(calibration.detector) if detect is None else None
        self._detect = detect if detect is not None else self._detect_adapted
        self._where = where
        self._kept: dict[str, list] | None = {k: [] for k in _KEPT_FIELDS} if config.keep_history else None

    def step(self, frame: Frame) -> TrackedFrame:
        """Track one frame: search box, detection, tracker step, bookkeeping."""
        check_frame(frame, self._where)
        tracker = self.tracker
        if self._start is not None:
            self._begin(frame)
        roi = tracker.search_roi()   # where the tracked hand can be (None: the whole image)
        det = self._detect(frame, roi)
        est = tracker.step(det.centroids_px, depth_mm=frame.depth, timestamp_us=frame.timestamp_us,
                           frame_index=frame.index, roi=roi,
                           blobs=BlobAppearance(det.areas_px, det.aspects, det.scores), rgb=frame.rgb)
        self.stats.add(est)
        if self.colour is not None and est.status == STATUS_OK and not tracker.reacquiring:
            self.colour.observe(frame.rgb, est.markers_observed_px)
        self.gaps.see(frame.index, frame.timestamp_us)
        if self._kept is not None:
            for name, values in self._kept.items():
                values.append(getattr(est, name))
        return TrackedFrame(roi, det, est)

    def _detect_adapted(self, frame: Frame, roi: tuple[float, float, float, float] | None) -> Detections:
        return detect_markers(frame.rgb, self.colour.config, roi=roi)

    def _begin(self, first: Frame) -> None:
        start, self._start = self._start, None
        if start == "search" or (start == "auto"
                                 and not calibration_pose_holds(self.calibration, first, self._recording)):
            # the calibration pose (g = identity) need not hold at this first frame: start by
            # re-acquiring (palm search in 3D, wide gate) instead of trusting it
            self.tracker.reacquire(neutral_fingers=False)

    def track(self, frames: Iterable[Frame], *, max_frames: int | None = None,
              duration_s: float | None = None) -> Iterator[FrameEstimate]:
        """The estimates of ``frames`` in order; stops after ``max_frames`` frames of this run or
        ``duration_s`` seconds (checked between frames, so no frame is read beyond the last)."""
        t_start = time.monotonic()
        for frame in frames:
            yield self.step(frame).estimate
            if max_frames is not None and self.stats.n_frames >= max_frames:
                return
            if duration_s is not None and time.monotonic() - t_start >= duration_s:
                return

    def smoothed_fields(self) -> dict[str, np.ndarray]:
        """The RTS-smoothed track as ``TrackWriter.append_batch`` fields (leading N): the smoothed
        outputs, frame numbering, observations and quality kept from the filtered run."""
        if self._kept is None:
            raise ValueError("smoothing needs TrackerConfig(keep_history=True)")
        xs, Ps = self.tracker.smoothed_states()
        out = {name: np.asarray(values) for name, values in self._kept.items()}
        out.update(self.tracker.outputs_from_states(xs, Ps))
        return out


def track_frames(frames: Iterable[Frame], calibration: Any, config: TrackerConfig = TrackerConfig(), *,
                 start: StartPose = "calibration", recording: str | None = None,
                 max_frames: int | None = None) -> Iterator[FrameEstimate]:
    """Track ``frames`` with a new :class:`TrackingRun`; yields one :class:`FrameEstimate` per frame."""
    run = TrackingRun(calibration, config, start=start, recording=recording)
    yield from run.track(frames, max_frames=max_frames)
