"""``handtrack track``: follow the hand through a recording (or a live sensor) and write joint angles to HDF5."""

from __future__ import annotations

import itertools
import math
import os
import sys
import time
from pathlib import Path

import click
import numpy as np

from handtrack.model.conventions import JOINT_NAMES, N_MARKERS
from handtrack.errors import InputFileError, OutputExistsError, TrackingError

# Relative tolerance when comparing a calibration's intrinsics with the recording's.
INTRINSICS_RTOL = 0.01


def _calibration_path_for(output: Path) -> Path:
    """Where an automatic calibration is saved: beside the output, ``<stem>.calibration.json``."""
    return output.with_name(output.stem + ".calibration.json")


def check_calibration_matches(cal, intrinsics, width: int, height: int, *, where: str) -> None:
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


def _check_streams(src, where: str) -> None:
    streams = getattr(src, "streams", None)
    if isinstance(streams, dict):
        for kind, label in (("color", "colour"), ("depth", "depth")):
            if kind not in streams:
                raise TrackingError(f"{where} has no {label} stream; tracking needs colour and depth")


def _check_frame(frame, where: str) -> None:
    if frame.rgb is None or frame.depth is None:
        raise TrackingError(f"{where}: frame {frame.index} lacks {'colour' if frame.rgb is None else 'depth'}")


# Frames whose depth is averaged for the automatic calibration (as `calibrate --depth-frames`):
# one frame of sensor depth noise tilts g_w0c by up to ~3 deg, ten bring it under 1 deg.
AUTO_CALIBRATION_DEPTH_FRAMES = 10


def _auto_calibrate(frame, following: list, intrinsics, *, source: str):
    """``calibrate --auto`` on ``frame``, marker depths averaged over it and the ``following`` frames."""
    from handtrack.detect.autolabel import auto_label
    from handtrack.calib.calibration import calibrate_from_pixels
    from handtrack.detect.detector import detect_markers

    pixels, handedness = auto_label(detect_markers(frame.rgb), frame.depth, intrinsics)
    return calibrate_from_pixels(frame, np.asarray(pixels), intrinsics, handedness=handedness, source=source,
                                 extra_depths=[f.depth for f in following if f.depth is not None])


class _Prefetch:
    """Read frames in a background thread, ahead of the tracker, in order.

    Decoding (JPEG, zlib, 16z) is numpy/OpenCV work that partly releases the GIL, so it overlaps
    with the filter on a multi-core machine. The queue is bounded (``depth`` frames): memory
    stays flat and a live sensor's frames are not hoarded. An exception in the reader is
    re-raised in the consumer; :meth:`close` stops the thread.
    """

    _END = object()

    def __init__(self, frames, *, depth: int = 6) -> None:
        import queue
        import threading

        self._q: "queue.Queue" = queue.Queue(maxsize=depth)
        self._stop = threading.Event()
        self._frames = frames
        self._thread = threading.Thread(target=self._run, name="handtrack-reader", daemon=True)
        self._thread.start()

    def _put(self, item) -> bool:
        import queue

        while not self._stop.is_set():
            try:
                self._q.put(item, timeout=0.1)
                return True
            except queue.Full:
                continue
        return False

    def _run(self) -> None:
        try:
            for frame in self._frames:
                if self._stop.is_set() or not self._put(frame):
                    return
        except BaseException as exc:  # forwarded to the consumer
            self._put(exc)
            return
        self._put(self._END)

    def __iter__(self):
        while True:
            item = self._q.get()
            if item is self._END:
                return
            if isinstance(item, BaseException):
                raise item
            yield item

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5.0)


class _Direct:
    """The frames as they come (for a source that already reads ahead), with :class:`_Prefetch`'s interface."""

    def __init__(self, frames) -> None:
        self._frames = frames

    def __iter__(self):
        return iter(self._frames)

    def close(self) -> None:
        close = getattr(self._frames, "close", None)
        if close is not None:
            close()


class _Progress:
    """A one-line progress report on stderr: frames, frames/s, share of markers associated."""

    def __init__(self, total: int | None, enabled: bool = True) -> None:
        self.total = total
        self.enabled = enabled
        self.tty = sys.stderr.isatty()
        self.t0 = time.perf_counter()
        self.t_last = self.t0
        self.n = 0
        self.assoc = 0

    def update(self, n_associated: int) -> None:
        self.n += 1
        self.assoc += n_associated
        now = time.perf_counter()
        if self.enabled and (now - self.t_last >= (0.5 if self.tty else 5.0)):
            self.t_last = now
            self._print(end="\r" if self.tty else "\n")

    def _print(self, end: str) -> None:
        el = max(time.perf_counter() - self.t0, 1e-9)
        of = f"/{self.total}" if self.total else ""
        share = 100.0 * self.assoc / max(self.n * N_MARKERS, 1)
        click.echo(f"  frame {self.n}{of}  {self.n / el:6.1f} frames/s  {share:5.1f}% of markers associated",
                   err=True, nl=False)
        click.echo(end, err=True, nl=False)

    def done(self) -> None:
        if self.enabled and self.n:
            self._print(end="\n")

    @property
    def fps(self) -> float:
        return self.n / max(time.perf_counter() - self.t0, 1e-9)


@click.command("track")
@click.option("--replay", type=click.Path(path_type=Path, dir_okay=False),
              help="Recording (.oni) to track.")
@click.option("--device", metavar="URI",
              help="Track a live sensor instead (URI from 'handtrack devices'; 'first' for the first one).")
@click.option("--calibration", "calibration_path", type=click.Path(path_type=Path, dir_okay=False),
              help="calibration.json from 'handtrack calibrate'. Without it the first frame is calibrated "
                   "automatically (hand flat, fingers extended) and the calibration is saved beside the output.")
@click.option("-o", "--output", type=click.Path(path_type=Path, dir_okay=False), required=True,
              help="HDF5 file to write (joint angles, wrist pose, markers, quality per frame).")
@click.option("--start", type=click.IntRange(min=0), default=0, show_default=True,
              help="First frame of the recording to track.")
@click.option("--frames", "n_frames", type=click.IntRange(min=1), help="Track at most this many frames.")
@click.option("--duration", type=click.FloatRange(min=0.0, min_open=True),
              help="Live sensor only: stop after this many seconds (default: until Ctrl+C).")
@click.option("--smooth", is_flag=True,
              help="Replay only: refine every frame with the frames after it (less jitter; RTS smoother).")
@click.option("--no-depth", is_flag=True, help="Use the marker positions in the image only, not their depth.")
@click.option("--association", type=click.Choice(["joint", "map", "nn"]), default="joint", show_default=True,
              help="How blobs are matched to markers: joint assignment (default), the per-blob rule of the "
                   "original method, or nearest neighbour (for comparison).")
@click.option("--player", type=click.Choice(["python", "openni2"]), default="python", show_default=True,
              help="How to read --replay: the built-in reader or OpenNI2's player.")
@click.option("--force", is_flag=True, help="Overwrite the output (and an automatic calibration) if they exist.")
@click.option("--quiet", is_flag=True, help="No progress line.")
def command(replay, device, calibration_path, output, start, n_frames, duration, smooth, no_depth, association,
            player, force, quiet):
    """Track the hand and write joint angles, wrist pose and marker positions to an HDF5 file.

    \b
    Every frame: find the blue markers, predict the hand from the previous
    frame, decide which blob is which marker (or clutter), and correct the
    hand model. Frames are written as they are tracked, so an interrupted run
    still leaves a readable file. At the end a summary shows the share of
    markers found and the range of motion of every joint.

    \b
    Examples:
      handtrack track --replay session.oni --calibration calibration.json -o session.h5
      handtrack track --replay session.oni -o session.h5 --smooth
      handtrack track --device first --calibration calibration.json -o live.h5 --duration 60
    """
    from handtrack.tracking.association import AssociationConfig
    from handtrack.calib.calibration import load_calibration, save_calibration
    from handtrack.detect.detector import detect_markers
    from handtrack.filter.hand_filter import HandFilterConfig
    from handtrack.tracking.estimate import QUALITY_EXTRA, STATUS_NAMES, writer_values
    from handtrack.tracking.tracker import Tracker, TrackerConfig
    from handtrack.io.trackio import TrackWriter

    if (replay is None) == (device is None):
        raise click.UsageError("give exactly one of --replay FILE or --device URI")
    if device is not None and (smooth or start):
        raise click.UsageError("--smooth and --start are for --replay only")
    if replay is not None and duration is not None:
        raise click.UsageError("--duration is for --device only (use --frames with --replay)")
    if output.exists() and not force:
        raise OutputExistsError(f"{output} exists; use --force to overwrite it")
    if not output.parent.exists():
        raise InputFileError(f"{output.parent}: folder does not exist")
    auto_cal_path = _calibration_path_for(output)
    if calibration_path is None and auto_cal_path.exists() and not force:
        raise OutputExistsError(f"{auto_cal_path} exists (the automatic calibration would go there); "
                                f"pass it with --calibration or use --force")
    cal = load_calibration(calibration_path) if calibration_path is not None else None

    if replay is not None:
        if not replay.exists():
            raise InputFileError(f"{replay}: recording not found")
        from drivers.sources import open_replay
        # the built-in reader decodes in a worker process: decoding then runs on the other core
        decoded_ahead = player == "python"
        src = open_replay(str(replay), player=player, start=start, prefetch=decoded_ahead)
        where, source = str(replay), str(replay)
    else:
        from drivers.sources import open_device
        decoded_ahead = False
        src = open_device(None if device == "first" else device)
        where, source = f"device {device}", f"device:{device}"

    writer = None
    tmp_smooth = None
    interrupted = False
    with src:
        _check_streams(src, where)
        if cal is not None:
            check_calibration_matches(cal, src.intrinsics, src.width, src.height, where=where)
        total = None
        if src.frame_count is not None:
            total = max(int(src.frame_count) - start, 0)
            if n_frames is not None:
                total = min(total, n_frames)
            if total == 0:
                raise InputFileError(f"{where}: no frames from --start {start} "
                                     f"(the recording has {src.frame_count})")
        frames = iter(src)
        first = next(frames, None)
        if first is None:
            raise InputFileError(f"{where}: no frame to track")
        _check_frame(first, where)
        if cal is None:
            following = list(itertools.islice(frames, AUTO_CALIBRATION_DEPTH_FRAMES - 1))
            frames = itertools.chain(following, frames)   # they are tracked as well
            cal = _auto_calibrate(first, following, src.intrinsics, source=source)
            save_calibration(cal, auto_cal_path)
            click.echo(f"Calibrated automatically on frame {first.index} ({cal.handedness} hand); "
                       f"saved {auto_cal_path}", err=True)
        for w in cal.warnings:
            click.echo(f"Warning: {w}", err=True)
        detector = cal.detector
        config = TrackerConfig(filter=HandFilterConfig(use_depth=not no_depth),
                               association=AssociationConfig(method=association),
                               fps=float(src.fps or 30.0), keep_history=smooth)
        tracker = Tracker.from_calibration(cal, config)
        same_frame = (replay is not None and int(first.index) == int(cal.frame_index)
                      and Path(str(cal.source)).name == Path(source).name)
        if not same_frame:
            # the calibration pose (g = identity) need not hold at this first frame: start by
            # re-acquiring (palm search in 3D, wide gate) instead of trusting it
            tracker.reacquire(neutral_fingers=False)
        if output.exists():
            output.unlink()
        writer = TrackWriter(output, source=source, calibration_json=cal.to_json(), fps=float(src.fps or 30.0),
                             handedness=cal.handedness, extra=QUALITY_EXTRA,
                             attrs={"smoothed": 0, "association": association, "depth_used": int(not no_depth)})
        progress = _Progress(total, enabled=not quiet)
        status_counts = np.zeros(len(STATUS_NAMES), dtype=np.int64)
        indices: list[int] = []
        stamps: list[int] = []
        assoc_counts: list[int] = []
        clutter_counts: list[int] = []
        observed: list[np.ndarray] = []
        skipped = 0
        last_index = last_ts = None
        t_start = time.monotonic()
        def all_frames():
            yield first
            yield from frames

        # frames a worker process decodes arrive ready; others are read ahead in a thread
        prefetch = _Direct(all_frames()) if decoded_ahead else _Prefetch(all_frames())
        append = writer.append
        step = tracker.step
        try:
            for frame in prefetch:
                _check_frame(frame, where)
                # search where the tracked hand can be (the whole image when it is not tracked)
                roi = tracker.search_roi()
                det = detect_markers(frame.rgb, detector, roi=roi)
                est = step(det.centroids_px, depth_mm=frame.depth, timestamp_us=frame.timestamp_us,
                           frame_index=frame.index, roi=roi)
                append(**writer_values(est))
                status_counts[est.status] += 1
                if last_index is not None:
                    # frames the source numbered but we never saw, or a timestamp gap of whole periods
                    gap_frames = frame.index - last_index - 1
                    if last_ts is not None and frame.timestamp_us > last_ts:
                        periods = (frame.timestamp_us - last_ts) * 1e-6 * config.fps
                        gap_frames = max(gap_frames, int(round(periods)) - 1 if periods > 1.5 else 0)
                    skipped += max(gap_frames, 0)
                last_index, last_ts = frame.index, frame.timestamp_us
                if smooth:
                    indices.append(est.frame_index)
                    stamps.append(est.timestamp_us)
                    assoc_counts.append(est.n_associated)
                    clutter_counts.append(est.n_clutter)
                    observed.append(est.markers_observed_px)
                progress.update(est.n_associated)
                if n_frames is not None and progress.n >= n_frames:
                    break
                if duration is not None and time.monotonic() - t_start >= duration:
                    break
        except KeyboardInterrupt:
            interrupted = True
        finally:
            prefetch.close()
            progress.done()
            writer.close()
        stats = getattr(src, "stats", None)
        if device is not None and stats is not None:
            skipped = max(skipped, int(getattr(stats, "dropped", 0)))
    n = progress.n
    if smooth and not interrupted and n > 1:
        xs, Ps = tracker.smoothed_states()
        out = tracker.outputs_from_states(xs, Ps)
        tmp_smooth = output.with_name(output.name + ".smoothing.tmp")
        if tmp_smooth.exists():
            tmp_smooth.unlink()
        try:
            with TrackWriter(tmp_smooth, source=source, calibration_json=cal.to_json(),
                             fps=float(config.fps), handedness=cal.handedness, extra=QUALITY_EXTRA,
                             flush_every=max(n, 1),
                             attrs={"smoothed": 1, "association": association,
                                    "depth_used": int(not no_depth)}) as sw:
                from handtrack.io.trackio import read_track
                filt = read_track(output)
                sw.append_batch(frame_index=np.asarray(indices), timestamp_us=np.asarray(stamps),
                                markers_observed_px=np.asarray(observed), n_associated=np.asarray(assoc_counts),
                                n_clutter=np.asarray(clutter_counts),
                                extra_values={k: filt.extra[k] for k in QUALITY_EXTRA if k in filt.extra},
                                **out)
            os.replace(tmp_smooth, output)
        except BaseException:
            if tmp_smooth.exists():
                tmp_smooth.unlink()
            raise
    _summary(output, n, progress, status_counts, skipped, device is not None, smooth and not interrupted,
             STATUS_NAMES)
    if interrupted:
        raise KeyboardInterrupt


def _summary(output: Path, n: int, progress: _Progress, status_counts, skipped: int, live: bool, smoothed: bool,
             status_names) -> None:
    from handtrack.io.trackio import read_track

    click.echo(f"Tracked {n} frames into {output}{' (smoothed)' if smoothed else ''} "
               f"at {progress.fps:.1f} frames/s")
    if n == 0:
        return
    share = 100.0 * progress.assoc / (n * N_MARKERS)
    click.echo(f"Markers associated: {share:.1f}% on average")
    flagged = ", ".join(f"{status_names[i]} {c}" for i, c in enumerate(status_counts) if i and c)
    if flagged:
        click.echo(f"Frames flagged (quality/status): {flagged}")
    if live:
        if skipped:
            click.echo(f"Could not keep up with the sensor: skipped {skipped} frames")
        else:
            click.echo("Kept up with the sensor (no frame skipped)")
    data = read_track(output)
    click.echo("Range of motion (deg):   min     max   range")
    for i, name in enumerate(JOINT_NAMES):
        click.echo(f"  {name:<16} {data.rom_min_deg[i]:7.1f} {data.rom_max_deg[i]:7.1f} {data.rom_range_deg[i]:7.1f}")
