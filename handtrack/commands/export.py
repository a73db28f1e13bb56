"""``handtrack export``: a tracking file as CSV, C3D or OpenSim TRC."""

from __future__ import annotations

from pathlib import Path

import click


@click.command("export")
@click.argument("track", type=click.Path(dir_okay=False, path_type=Path))
@click.option("--format", "fmt", required=True, type=click.Choice(["csv", "c3d", "trc"]),
              help="csv: one row per frame, joint angles (deg, clinical signs) and wrist pose; "
                   "c3d: the 21 marker trajectories in mm for biomechanics tools; "
                   "trc: the same for OpenSim.")
@click.option("-o", "--output", required=True, type=click.Path(dir_okay=False, path_type=Path),
              help="File to write.")
@click.option("-f", "--force", is_flag=True, help="Overwrite the output if it exists.")
def command(track: Path, fmt: str, output: Path, force: bool) -> None:
    """Export a tracked session (written by 'handtrack track') for other software.

    \b
    Examples:
      handtrack export session.h5 --format csv -o session.csv   # spreadsheet
      handtrack export session.h5 --format c3d -o session.c3d   # Vicon/Visual3D/Mokka
      handtrack export session.h5 --format trc -o session.trc   # OpenSim

    Marker coordinates are in the camera frame (x right, y down, z forward), mm.
    """
    from handtrack.io.export import export

    out = export(track, fmt, output, overwrite=force)
    click.echo(f"Wrote {out}")


__all__ = ["command"]
