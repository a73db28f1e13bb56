"""``handtrack report``: the clinical HTML report of one or more tracking sessions."""

from __future__ import annotations

from pathlib import Path

import click


@click.command("report")
@click.argument("tracks", nargs=-1, required=True, type=click.Path(dir_okay=False, path_type=Path))
@click.option("-o", "--output", required=True, type=click.Path(dir_okay=False, path_type=Path),
              help="HTML file to write (one self-contained page; opens offline).")
@click.option("--png", "png_dir", type=click.Path(file_okay=False, path_type=Path),
              help="Also write every figure as a PNG file into this folder.")
@click.option("-f", "--force", is_flag=True, help="Overwrite the HTML file if it exists.")
def command(tracks: tuple[Path, ...], output: Path, png_dir: Path | None, force: bool) -> None:
    """Write a report of tracked sessions for the therapist.

    TRACKS are files written by 'handtrack track'. The report shows for each
    session the facts (recording, date, duration, hand, tracking quality),
    joint angles over time per finger, wrist movement, and the range of motion
    (ROM) of each joint next to normal adult values, flagging joints below
    normal. Give several files (e.g. weekly sessions) to also see the progress:
    the sessions in date order and the ROM change per joint.

    \b
    Example:
      handtrack report week1.h5 week2.h5 week3.h5 -o progress.html
    """
    from handtrack.report import build_report

    out = build_report(tracks, output, png_dir=png_dir, overwrite=force)
    click.echo(f"Wrote {out} ({len(tracks)} session(s))" + (f"; figures in {png_dir}" if png_dir else ""))


__all__ = ["command"]
