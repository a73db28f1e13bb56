"""``handtrack record``: record a session from the depth camera to an ``.oni`` file."""

from __future__ import annotations

__all__ = ["command"]

import datetime as _dt
import signal
import sys
import time
import warnings
from pathlib import Path

import click

from handtrack.commands.devices import REDIST_HELP
from handtrack.commands.live_view import announce_view, preview_until_start, view_default, view_options
from handtrack.commands.session_options import metadata_from_options, session_options
from handtrack.errors import OutputExistsError


class _ProgressLine:
    """The live status line on stderr: rewritten in place on a terminal, one line a second otherwise."""

    def __init__(self) -> None:
        self.tty = sys.stderr.isatty()
        self.last_print = -1.0
        self.width = 0

    def __call__(self, p) -> None:
        text = (f"recording {int(p.elapsed_s // 60):02d}:{p.elapsed_s % 60:04.1f}  {p.frames} frames  "
                f"{p.fps:4.1f} fps  {p.dropped} dropped")
        if self.tty:
            sys.stderr.write("\r" + text.ljust(self.width))
            self.width = len(text)
        elif time.monotonic() - self.last_print >= 1.0:
            sys.stderr.write(text + "\n")
            self.last_print = time.monotonic()
        sys.stderr.flush()

    def finish(self) -> None:
        if self.tty and self.width:
            sys.stderr.write("\n")
            sys.stderr.flush()


@click.command("record")
@click.option("-o", "--output", required=True, type=click.Path(dir_okay=False, path_type=Path),
              help="The recording to write, e.g. session.oni.")
@click.option("--device", "uri", metavar="URI", default=None,
              help="Which camera (a URI from 'handtrack devices'); default: the first one connected. "
                   "'Dummy' is OpenNI2's test device.")
@click.option("--duration", type=click.FloatRange(min=0, min_open=True), metavar="S", default=None,
              help="Stop after S seconds.")
@click.option("--frames", type=click.IntRange(min=1), metavar="N", default=None,
              help="Stop after N frames.")
@click.option("--lossless/--lossy", default=True, show_default=True,
              help="Lossless keeps every colour value (large files); lossy stores colour as JPEG "
                   "(about 10x smaller, slight colour error). Depth is always lossless.")
@click.option("--force", is_flag=True, help="Overwrite the output file if it exists.")
@click.option("--openni2-redist", "redist", metavar="DIR", default=None, help=REDIST_HELP)
@view_options("on when run from a terminal")
@click.option("--start", "start_mode", type=click.Choice(["now", "page"]), default="now", show_default=True,
              help="When to start: now, or (with the view) when Start is pressed on the page, after a "
                   "3 s countdown; the page shows the camera until then.")
@session_options()
def command(output: Path, uri: str | None, duration: float | None, frames: int | None, lossless: bool,
            force: bool, redist: str | None, view: bool | None, no_browser: bool, start_mode: str,
            patient: str | None, side: str | None, exercise: str | None, operator: str | None,
            note: str | None) -> None:
    """Record colour and depth from the camera to an .oni file.

    \b
    Examples:
      handtrack record -o session.oni --duration 60
      handtrack record -o test.oni --device Dummy --frames 90
      handtrack record -o visit1.oni --duration 30 --patient P012 --side right --exercise fist

    \b
    Beside the recording a sidecar <name>.session.json keeps the session
    metadata (--patient, --side, --exercise, --operator, --note) and the
    wall-clock time the recording started; 'track' carries it into the HDF5.

    Without --duration or --frames it records until you press Ctrl-C. Either
    way the file is closed properly and checked to play back complete; a
    status line shows elapsed time, frames, frame rate and dropped frames.
    Depth is registered to colour and the two are synchronised when the
    camera supports it: a one-line capture check says so (or what is not
    right) before recording. The settings and the dropped frames are kept
    in SESSION.capture.json beside the recording ('handtrack info' shows them).

    \b
    The live view (--view; on by default from a terminal) shows what the
    camera sees while recording, with a Stop button; --start page waits
    for its Start button. The view never slows the recording: it skips
    pictures, never recorded frames. See docs/live-view.md.
    """
    from drivers.openni2_device import DriverWarning
    from drivers.recorder import check_output_path

    if duration is not None and frames is not None:
        raise click.UsageError("give --duration or --frames, not both")
    if output.exists() and not force and not output.is_dir():
        raise OutputExistsError(f"{output}: already exists (use --force to overwrite it)")
    check_output_path(output, overwrite=force)
    metadata = metadata_from_options(patient, side, exercise, operator, note)
    _check_sidecar(output, force)
    show = view_default(view, live=True)
    if start_mode == "page" and not show:
        raise click.UsageError("--start page needs the live view (--view)")
    if not show:
        _record(output, uri, duration, frames, lossless, force, redist, None, metadata)
        return
    from drivers.recorder import temp_path_for
    from handtrack.report.live import LiveView

    with LiveView(title=f"record {output.name}", can_record=True, preview=start_mode == "page", output=output,
                  writing=temp_path_for(output)) as live:
        announce_view(live, open_browser=not no_browser)
        if start_mode == "page":
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", DriverWarning)
                preview_until_start(live, uri, redist)
        try:
            _record(output, uri, duration, frames, lossless, force, redist, live, metadata)
        except BaseException as exc:
            live.set_state("finished", f"not recorded: {exc}" if str(exc) else "not recorded")
            raise
        finally:
            live.close(linger_s=1.0)


def _record(output: Path, uri: str | None, duration: float | None, frames: int | None, lossless: bool,
            force: bool, redist: str | None, live, metadata) -> None:
    """Record (with the live view ``live`` fed from the capture loop, or None) and say what was written."""
    from drivers.capture_check import capture_facts, summary_line, write_capture_json
    from drivers.errors import RecordingError
    from drivers.openni2_device import DriverWarning
    from drivers.recorder import record_oni

    progress = _ProgressLine()
    facts = []
    start_utc: list[str] = []

    def started(device) -> None:
        start_utc.append(_dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"))
        facts.append(capture_facts(device))
        click.echo(summary_line(facts[0]), err=True)
        if live is not None:
            live.intrinsics = device.intrinsics
            live.set_state("recording")
        limit = (f"for {duration:g} s" if duration is not None else f"{frames} frames" if frames is not None
                 else "until Ctrl-C")
        click.echo(f"recording {device.uri} ({device.width}x{device.height} @ {device.fps:g} fps, "
                   f"{'lossless' if lossless else 'lossy'}) to {output} {limit}", err=True)

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DriverWarning)
        try:
            result = record_oni(output, uri=uri, duration_s=duration, frames=frames, lossy=not lossless,
                                overwrite=force, progress=progress, on_start=started, redist=redist,
                                on_frame=None if live is None else live.offer_raw,
                                stop=None if live is None else live.stop)
        finally:
            progress.finish()
    # result.repairs (the cropping property OpenNI2's player needs) are routine: the file is checked to
    # play back complete, which is what the user needs to know
    if result.interrupted:
        if live is not None and live.stop.is_set():
            click.echo("stopped from the live page", err=True)
        else:
            name = result.stop_signal or "SIGINT"
            click.echo("stopped by Ctrl-C" if name == "SIGINT" else f"stopped by {name}", err=True)
    n = min(result.color_frames, result.depth_frames)
    if n == 0:  # pragma: no cover - verify_playback refuses empty files already
        raise RecordingError(f"{output}: no frames were recorded")
    _write_sidecar(output, metadata, start_utc[0] if start_utc else None)
    click.echo(f"wrote {output}: {n} frames (colour {result.color_frames}, depth {result.depth_frames}), "
               f"{result.width}x{result.height} @ {result.fps:g} fps, {'lossy' if result.lossy else 'lossless'}, "
               f"{result.elapsed_s:.1f} s, {result.dropped} dropped")
    try:   # the recording is published already: a sidecar that cannot be written must not fail it
        sidecar = write_capture_json(output, facts[0], color_frames=result.color_frames,
                                     depth_frames=result.depth_frames, dropped=result.dropped,
                                     elapsed_s=result.elapsed_s, interrupted=result.interrupted,
                                     view_dropped=None if live is None else live.slot.replaced)
        click.echo(f"capture settings and dropped frames: {sidecar}", err=True)
    except OSError as exc:
        click.echo(f"warning: the capture settings could not be written beside {output} ({exc.strerror or exc})",
                   err=True)
    if live is not None:
        live.set_state("finished", f"wrote {output.name}: {n} frames, {result.dropped} dropped "
                                   f"(played back complete)")
    if result.interrupted and result.stop_signal not in (None, "SIGINT") and not (live is not None
                                                                                 and live.stop.is_set()):
        # Ctrl-C is how a recording "until Ctrl-C" ends (exit 0); another signal (a service manager's
        # SIGTERM) is reported to the caller as 128 + its number, after the recording is published
        click.get_current_context().exit(128 + int(getattr(signal, result.stop_signal, signal.SIGTERM)))


def _check_sidecar(output: Path, force: bool) -> Path:
    """The sidecar path; an existing one (another session's metadata) is refused without --force."""
    from handtrack.io.session import session_sidecar_path

    sidecar = session_sidecar_path(output)
    if sidecar.exists() and not force:
        raise OutputExistsError(f"{sidecar}: already exists (use --force to overwrite it)")
    return sidecar


def _write_sidecar(output: Path, metadata, start_utc: str | None) -> None:
    """The session sidecar, dated by the wall-clock time the recorder started (else: now, said so)."""
    import dataclasses

    from handtrack.io.session import write_session_metadata

    source = "recording start"
    if start_utc is None:  # pragma: no cover - on_start is always called before frames
        start_utc, source = _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"), "recording end"
    write_session_metadata(output, dataclasses.replace(metadata, recorded_at=start_utc),
                           recorded_at_source=source)
