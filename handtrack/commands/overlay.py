"""``handtrack overlay``: the recording with the tracking drawn on it, as a video."""

from __future__ import annotations

from pathlib import Path

import click


@click.command("overlay")
@click.argument("recording", type=click.Path(dir_okay=False, path_type=Path))
@click.argument("track", type=click.Path(dir_okay=False, path_type=Path))
@click.option("-o", "--output", required=True, type=click.Path(dir_okay=False, path_type=Path),
              help="Video file to write (.mp4).")
@click.option("-f", "--force", is_flag=True, help="Overwrite the video if it exists.")
def command(recording: Path, track: Path, output: Path, force: bool) -> None:
    """Draw the tracking on the recording, to check at a glance that it held.

    RECORDING is the .oni file that was tracked, TRACK the file 'handtrack track'
    wrote from it. Each tracked frame becomes one video frame showing the
    estimated hand skeleton (green), the blue markers the tracker found and
    which model marker each was given to (yellow), detections it rejected as
    clutter (red, when the track file stores them), and a status line.

    \b
    Example:
      handtrack overlay session.oni session.h5 -o session-overlay.mp4
    """
    from handtrack.report.overlay import render_overlay

    n = render_overlay(recording, track, output, overwrite=force)
    click.echo(f"Wrote {output} ({n} frames)")


__all__ = ["command"]
