"""The ``handtrack`` command line: a thin click layer over the pipeline.

Commands live in :mod:`handtrack.commands` (one module each). Domain errors
(:class:`drivers.DriverError`, :class:`handtrack.errors.HandtrackError`) are
turned into a one-line ``Error: ...`` and exit code 1 here, in one place.
"""

from __future__ import annotations

__all__ = ["COMMAND_MODULES", "HandtrackGroup", "cli", "main"]

import importlib
import os
import signal
import sys

from handtrack.threads import prefer_one_blas_thread

prefer_one_blas_thread()   # before numpy is imported (by drivers below): it reads them once, at load

import click  # noqa: E402

from drivers.errors import DriverError, use_plain_warnings  # noqa: E402
from handtrack import __version__  # noqa: E402
from handtrack.errors import HandtrackError, StoppedBySignal  # noqa: E402

# (module in handtrack.commands, click command object name)
COMMAND_MODULES: tuple[str, ...] = (
    "devices",
    "record",
    "info",
    "synth",
    "calibrate",
    "track",
    "report",
    "overlay",
    "export",
    "clean",
    "batch",
)


class HandtrackGroup(click.Group):
    """A group that maps domain errors to clean CLI messages."""

    def invoke(self, ctx: click.Context):
        try:
            return super().invoke(ctx)
        except (DriverError, HandtrackError) as exc:
            raise click.ClickException(str(exc)) from exc
        except KeyboardInterrupt as exc:
            raise click.Abort() from exc  # main() names the signal


@click.group(cls=HandtrackGroup, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="handtrack")
def cli() -> None:
    """Measure hand movement with a depth camera and 21 blue paper markers.

    \b
    Typical session:
      handtrack devices                      # is the sensor seen?
      handtrack record -o session.oni        # record the patient's exercise
      handtrack calibrate --replay session.oni -o calibration.json
      handtrack track --replay session.oni --calibration calibration.json -o session.h5
      handtrack report session.h5 -o report.html

    Run 'handtrack COMMAND --help' for the options of each command.
    """


def _register_commands(group: click.Group) -> None:
    for name in COMMAND_MODULES:
        try:
            module = importlib.import_module(f"handtrack.commands.{name}")
        except ModuleNotFoundError as exc:
            if exc.name == f"handtrack.commands.{name}":
                continue  # command not built yet
            raise
        group.add_command(getattr(module, "command"))


_register_commands(cli)


def _openni2_loaded() -> bool:
    module = sys.modules.get("primesense.openni2")
    return bool(module is not None and module.is_initialized())


def _show_warning(message, category, filename, lineno, file=None, line=None) -> None:
    """``warnings.showwarning`` of the command line: ``warning: <message>`` on stderr, one line, no
    source location (Python, numpy and h5py warnings included)."""
    text = str(message).strip().splitlines()
    click.echo(f"warning: {text[0] if text else category.__name__}", err=True)


def _raise_stopped(signum: int, _frame) -> None:
    raise StoppedBySignal(signal.Signals(signum).name)


def _stop_message(abort: click.Abort) -> tuple[str, int]:
    """What an interrupted command prints, and its exit code (128 + signal number)."""
    cause = abort.__cause__
    if isinstance(cause, StoppedBySignal):
        number = int(getattr(signal, cause.signal_name, signal.SIGTERM))
        return f"Error: stopped by {cause.signal_name}", 128 + number
    return "Aborted (Ctrl-C).", 130


def main(argv: list[str] | None = None) -> None:
    """Console entry point.

    OpenNI2's ``unload()`` (run by the bindings at interpreter exit) can crash
    after a live device was opened; once the command has finished we flush our
    output and leave with ``os._exit`` so the exit code is the command's own.
    """
    code = 0
    use_plain_warnings()
    import warnings

    warnings.showwarning = _show_warning
    if signal.getsignal(signal.SIGTERM) in (signal.SIG_DFL, None):
        signal.signal(signal.SIGTERM, _raise_stopped)  # handled like Ctrl-C: the frames so far are kept
    try:
        rv = cli.main(args=argv, prog_name="handtrack", standalone_mode=False)
        if isinstance(rv, int):  # click returns Exit codes (e.g. of --help) here
            code = rv
    except click.exceptions.Exit as exc:
        code = exc.exit_code
    except click.Abort as exc:
        text, code = _stop_message(exc)
        click.echo(text, err=True)
    except click.ClickException as exc:
        exc.show()
        code = exc.exit_code
    if _openni2_loaded():
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(code)
    sys.exit(code)


if __name__ == "__main__":  # pragma: no cover
    main()
