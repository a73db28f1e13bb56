"""``handtrack synth``: write a synthetic recording of a marker-wearing hand with known ground truth."""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path

import click

from handtrack.errors import OutputExistsError

MOTION_CHOICES = ("flex_ext", "abd_add", "wrist", "grasp")


class _Progress:
    """``synth: frame k/N`` on stderr, rewritten in place on a terminal, about once a second otherwise."""

    def __init__(self, total: int) -> None:
        self.total, self.tty, self.t0, self.last = total, sys.stderr.isatty(), time.monotonic(), -1.0

    def __call__(self, k: int) -> None:
        now = time.monotonic()
        if k + 1 < self.total and now - self.last < (0.2 if self.tty else 1.0):
            return
        self.last = now
        fps = (k + 1) / max(now - self.t0, 1e-6)
        text = f"synth: frame {k + 1}/{self.total}  ({fps:.1f} frames/s)"
        sys.stderr.write(("\r" + text) if self.tty else text + "\n")
        if self.tty and k + 1 == self.total:
            sys.stderr.write("\n")
        sys.stderr.flush()


@click.command("synth")
@click.option("-o", "--output", required=True, type=click.Path(dir_okay=False, path_type=Path),
              help="The recording to write, e.g. clip.oni. The truth (clip.truth.h5) and the frame-0 "
                   "marker pixels (clip.points.csv) are written beside it.")
@click.option("--motion", type=click.Choice(MOTION_CHOICES), default="grasp", show_default=True,
              help="The exercise: finger flexion/extension, finger abduction/adduction, wrist movements "
                   "(flexion/extension, radial/ulnar deviation, pronation/supination), or reach and grasp.")
@click.option("--seconds", type=click.FloatRange(min=0.1, max=600), metavar="S", default=None,
              help="Length of the clip (default: one cycle of the motion, 4.5-9 s); longer clips repeat it.")
@click.option("--seed", type=int, default=0, show_default=True,
              help="Random seed: camera placement, skin tone, clutter, noise. Same seed, same clip.")
@click.option("--clutter", type=click.IntRange(0, 60), metavar="N", default=0, show_default=True,
              help="Blue distractors the size of a marker: two thirds paper bits on the table, one third "
                   "moving balls.")
@click.option("--dropout", type=click.FloatRange(0.0, 0.9), metavar="P", default=0.0, show_default=True,
              help="Fraction of frames in which each marker is hidden (in episodes of ~0.25 s).")
@click.option("--occluder", is_flag=True,
              help="Add an object: the grasped cylinder for 'grasp', else a bar passing over the fingers.")
@click.option("--hand-scale", type=click.FloatRange(0.6, 1.5), metavar="X", default=1.0, show_default=True,
              help="Hand size relative to an average adult hand.")
@click.option("--left", "left_hand", is_flag=True, help="A left hand (default: right).")
@click.option("--speed", type=click.FloatRange(0.25, 4.0), metavar="X", default=1.0, show_default=True,
              help="Movement speed factor (2 = twice as fast).")
@click.option("--leave-view", is_flag=True, help="The hand drifts sideways until about half of it leaves "
                                                 "the image, then comes back.")
@click.option("--motion-blur", is_flag=True,
              help="Blur moving parts of the colour image as a 15 ms exposure would (renders 3x slower).")
@click.option("--camera-height", type=click.FloatRange(450, 900), metavar="MM", default=650.0,
              show_default=True, help="Camera height above the table (mm; the seed varies it by up to 40 mm).")
@click.option("--lossless/--lossy", default=True, show_default=True,
              help="Lossless stores colour uncompressed (about 1 MB per frame); lossy stores it as JPEG "
                   "(quality 85, about 20x smaller colour). Depth is always lossless (16zT, ~115 KB per frame).")
@click.option("--force", is_flag=True, help="Overwrite existing output files.")
def command(output: Path, motion: str, seconds: float | None, seed: int, clutter: int, dropout: float,
            occluder: bool, hand_scale: float, left_hand: bool, speed: float, leave_view: bool,
            motion_blur: bool, camera_height: float, lossless: bool, force: bool) -> None:
    """Write a synthetic recording with known joint angles, for testing and benchmarking.

    \b
    Examples:
      handtrack synth -o grasp.oni --motion grasp --clutter 6
      handtrack synth -o wrist.oni --motion wrist --dropout 0.1 --lossy

    The hand wears the 21 blue markers and starts in the calibration posture
    (fingers extended, thumb alongside the index, wrist neutral), held still
    for half a second, so the first frame can be calibrated. Beside the
    recording: NAME.truth.h5 (the true angles, wrist pose and marker pixels
    in the tracking-output layout, plus which markers are visible) and
    NAME.points.csv (the frame-0 marker pixels, as clicks would give them).
    """
    from handtrack.synth import SynthError
    from handtrack.synth.clip import SyntheticClip
    from handtrack.synth.motions import default_seconds
    from handtrack.synth.scene import CameraConfig, SceneConfig
    from handtrack.synth.truth import truth_paths

    if output.suffix.lower() != ".oni":
        raise click.BadParameter(f"{output}: the recording must end in .oni", param_hint="'-o'")
    folder = output.parent if str(output.parent) else Path(".")
    if not folder.is_dir():
        raise click.BadParameter(f"{folder}: no such folder", param_hint="'-o'")
    truth_path, points_path = truth_paths(output)
    if not force:
        for p in (output, truth_path, points_path):
            if p.exists():
                raise OutputExistsError(f"{p}: already exists (use --force to overwrite it)")
    config = SceneConfig(
        motion=motion, seconds=seconds if seconds is not None else default_seconds(motion), seed=seed,
        hand_scale=hand_scale, handedness="left" if left_hand else "right", speed=speed, n_clutter=clutter,
        dropout=dropout, occluder=occluder, leave_view=leave_view, exposure_ms=15.0 if motion_blur else 0.0,
        camera=CameraConfig(height_mm=camera_height))
    clip = SyntheticClip(config)
    for problem in clip.frame0_problems():
        click.echo(f"warning: {problem}", err=True)
    n = config.n_frames
    progress = _Progress(n)
    tmp = {p: p.with_name(f".{p.name}.{os.getpid()}.tmp") for p in (truth_path, points_path)}
    try:
        _write(output, clip, tmp, truth_path, points_path, lossless, progress)
    except OSError as exc:
        raise SynthError(f"{exc.filename or output}: cannot write ({exc.strerror or exc})") from None
    vis = clip.truth.visible
    click.echo(f"wrote {output} ({n} frames, {n / config.fps:.1f} s, {motion}), {truth_path.name}, "
               f"{points_path.name}; markers visible in {100.0 * vis.mean():.0f}% of marker-frames")


def _write(output: Path, clip, tmp: dict[Path, Path], truth_path: Path, points_path: Path, lossless: bool,
           progress: _Progress) -> None:
    """Frames through OniWriter (temp file, renamed at close), then truth and points (temp, renamed)."""
    from drivers.oni.writer import OniWriter
    from handtrack.synth.truth import write_points_csv, write_truth

    K = clip.intrinsics
    try:
        with OniWriter(output, width=K.width, height=K.height, fps=clip.config.fps, hfov_rad=K.hfov_rad,
                       vfov_rad=K.vfov_rad, depth_codec="16zT", color_codec="none" if lossless else "jpeg",
                       jpeg_quality=85) as writer:
            for frame in clip:
                writer.write(frame.rgb, frame.depth, frame.timestamp_us)
                progress(frame.index)
            write_truth(tmp[truth_path], clip, recording=output.name)
            write_points_csv(tmp[points_path], clip.truth.pixels[0])
        for final, temp in tmp.items():
            os.replace(temp, final)
    finally:
        for temp in tmp.values():
            if temp.exists():
                temp.unlink()
