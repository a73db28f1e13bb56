"""One session in a worker: find the calibration, ``track`` and ``report`` it, publish the outputs.

The steps run the real entry point (``python -m handtrack track ...``) in a child process: the
same code and options as a single ``track``, so the HDF5 datasets are bitwise those of a single run,
and a crash or a leak stays inside one session. Everything is written into a hidden staging folder
beside the outputs (``.<stem>.partial-XXXX``) and moved to its final name only when the session
succeeded; a failure leaves only its log (``OUT/logs/<id>.log``).

Calibration rule (docs/batch.md): the manifest's ``calibration``; else ``<stem>.calibration.json``
beside the recording; else ``calibration.json`` in the recording's folder; else automatic on the
first frame (saved as ``<id>.calibration.json`` beside the outputs; a refused automatic calibration
fails the session with track's message).
"""

from __future__ import annotations

__all__ = ["SessionJob", "SessionResult", "calibration_for", "output_paths", "run_session", "worker_init"]

import os
import resource
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path


@dataclass(frozen=True)
class SessionJob:
    """Everything a worker needs for one session (plain values: it is pickled to the worker)."""

    session_id: str
    recording: str
    output: str                         # final HDF5 path
    calibration: str | None             # None: automatic
    track_args: tuple[str, ...]         # options passed to `handtrack track`
    report: bool
    log: str                            # final log path


@dataclass(frozen=True)
class SessionResult:
    """How a session ended: ``status`` "done" or "failed", a one-line ``message``, timings, and peak memory
    (``ru_maxrss``) of the largest step process (``peak_rss_mb``) and of the worker itself."""

    session_id: str
    status: str
    message: str
    seconds: float
    peak_rss_mb: float | None
    summary: dict = field(default_factory=dict)   # the cohort row's figures (cohort.session_row)
    worker: str = ""
    worker_rss_mb: float | None = None           # the worker process itself (peak so far)


def calibration_for(recording: Path, explicit: Path | None) -> Path | None:
    """The calibration file a session uses by the naming rule, or None for automatic."""
    if explicit is not None:
        return explicit
    for candidate in (recording.with_name(recording.stem + ".calibration.json"),
                      recording.with_name("calibration.json")):
        if candidate.is_file():
            return candidate
    return None


def output_paths(output: Path, report: bool, automatic_calibration: bool) -> dict[str, Path]:
    """The final files of a session: ``h5``, ``report`` (``<stem>.report.html``), ``calibration``."""
    paths = {"h5": output}
    if report:
        paths["report"] = output.with_name(output.stem + ".report.html")
    if automatic_calibration:
        paths["calibration"] = output.with_name(output.stem + ".calibration.json")
    return paths


class _Terminated(Exception):
    """SIGTERM from the batch (Ctrl-C or a stop): the running step is killed and the staging removed."""


class _WorkerSignals:
    """This worker process's SIGTERM bookkeeping (one per process: signals are per process)."""

    terminating = False
    in_session = False
    child: "subprocess.Popen | None" = None


def _on_sigterm(signum, frame):
    """Never raises (it may run inside a fork hook): kill the running step, or leave when idle."""
    _WorkerSignals.terminating = True
    if not _WorkerSignals.in_session:
        os._exit(128 + signal.SIGTERM)
    child = _WorkerSignals.child
    if child is not None:
        child.kill()


def _prctl():
    """libc's ``prctl`` (Linux), looked up before any fork; None elsewhere."""
    try:
        import ctypes

        return ctypes.CDLL(None, use_errno=True).prctl if sys.platform.startswith("linux") else None
    except (OSError, AttributeError):
        return None


_PR_SET_PDEATHSIG = 1


def worker_init() -> None:
    """In a pool worker: SIGINT is the batch's to handle (it then terminates the pool); SIGTERM stops the
    running step, removes the staging folder and ends the worker; so does the end of the pool's parent
    (Linux: the batch killed with -9 takes its workers and their steps along)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, _on_sigterm)
    prctl = _prctl()
    if prctl is not None:
        prctl(_PR_SET_PDEATHSIG, int(signal.SIGTERM), 0, 0, 0)


class _StepChild:
    """``preexec_fn`` of a step: dies with its worker (SIGKILL on Linux, so no orphan runs on after a lost
    Dask worker or a killed pool worker) and gets Ctrl-C back when the worker ignores it."""

    def __init__(self) -> None:
        self.prctl = _prctl()
        self.restore_sigint = signal.getsignal(signal.SIGINT) is signal.SIG_IGN

    def __call__(self) -> None:
        if self.prctl is not None:
            self.prctl(_PR_SET_PDEATHSIG, int(signal.SIGKILL), 0, 0, 0)
        if self.restore_sigint:
            signal.signal(signal.SIGINT, signal.SIG_DFL)


_DASK_TRIM = "MALLOC_TRIM_THRESHOLD_"


def _step_environment() -> dict[str, str] | None:
    """The step's environment: the worker's (None: inherit it), less the ``MALLOC_TRIM_THRESHOLD_`` that
    Dask's nanny sets for its worker processes (``distributed.nanny.pre-spawn-environ``). It is meant for
    the worker's own memory; in a ``track`` step it turns off glibc's adaptive mmap threshold, so each
    frame's large arrays are mapped and unmapped again (8 sessions on 2 Dask workers: 17.1 s with it,
    12.5 s without; docs/batch.md). A value the user set (not Dask's) is kept."""
    value = os.environ.get(_DASK_TRIM)
    if value is None or "distributed" not in sys.modules:   # a Dask worker has it loaded (and its config)
        return None
    import dask

    if str(dask.config.get("distributed.nanny.pre-spawn-environ", {}).get(_DASK_TRIM)) != value:
        return None
    return {k: v for k, v in os.environ.items() if k != _DASK_TRIM}



def _step(args: list[str], log) -> int:
    log.write(f"$ handtrack {' '.join(args)}\n")
    log.flush()
    proc = subprocess.Popen([sys.executable, "-m", "handtrack", *args], stdout=log, stderr=subprocess.STDOUT,
                            stdin=subprocess.DEVNULL, preexec_fn=_StepChild(), env=_step_environment())
    _WorkerSignals.child = proc
    try:
        if _WorkerSignals.terminating:
            proc.kill()
        code = proc.wait()
    finally:
        _WorkerSignals.child = None
    if _WorkerSignals.terminating:
        raise _Terminated()
    log.write(f"[exit status {code}]\n")
    log.flush()
    return code


def _last_error(log_path: Path) -> str:
    lines = [ln.strip() for ln in log_path.read_text(errors="replace").splitlines() if ln.strip()]
    errors = [ln for ln in lines if ln.startswith("Error:")]
    if errors:
        return errors[-1][len("Error:"):].strip()
    tail = [ln for ln in lines if not ln.startswith(("$ ", "[exit status"))]
    return tail[-1] if tail else "no output"


def run_session(job: SessionJob) -> SessionResult:
    """Run one session (in a worker); never raises for a session's own failure."""
    t0 = time.perf_counter()
    output = Path(job.output)
    output.parent.mkdir(parents=True, exist_ok=True)
    Path(job.log).parent.mkdir(parents=True, exist_ok=True)
    if _WorkerSignals.terminating:
        os._exit(128 + signal.SIGTERM)
    _WorkerSignals.in_session = True
    try:
        return _run_staged(job, output, t0)
    except _Terminated:   # the step was killed and the staging removed: leave now, take no further session
        os._exit(128 + signal.SIGTERM)
    finally:
        _WorkerSignals.in_session = False


def _run_staged(job: SessionJob, output: Path, t0: float) -> SessionResult:
    staging = None
    try:
        staging = Path(tempfile.mkdtemp(prefix=f".{output.stem}.partial-", dir=output.parent))
        staged_log = staging / "session.log"
        with open(staged_log, "w", encoding="utf-8") as log:
            status, message, summary = _run_steps(job, staging, log)
        os.replace(staged_log, job.log)
    finally:
        if staging is not None:
            shutil.rmtree(staging, ignore_errors=True)
    peak = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024.0   # the largest step so far
    own = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    return SessionResult(job.session_id, status, message, time.perf_counter() - t0, peak, summary,
                         f"{os.uname().nodename}:{os.getpid()}", own)


def _run_steps(job: SessionJob, staging: Path, log) -> tuple[str, str, dict]:
    from handtrack.batch.cohort import session_row

    output = Path(job.output)
    staged_h5 = staging / output.name
    args = ["track", "--replay", job.recording, "-o", str(staged_h5), "--quiet", *job.track_args]
    if job.calibration is not None:
        args += ["--calibration", job.calibration]
    code = _step(args, log)
    if code != 0:
        return "failed", _fail_message("track", code, Path(log.name)), {}
    finals = output_paths(output, job.report, job.calibration is None)
    staged = {"h5": staged_h5, "calibration": staging / (output.stem + ".calibration.json")}
    if job.report:
        staged["report"] = staging / finals["report"].name
        code = _step(["report", str(staged_h5), "-o", str(staged["report"])], log)
        if code != 0:
            return "failed", _fail_message("report", code, Path(log.name)), {}
    try:
        summary = session_row(staged_h5)
    except Exception as exc:  # a file track wrote but we cannot read: that session failed, say why
        return "failed", f"reading {output.name}: {exc}", {}
    for key in ("calibration", "report", "h5"):   # the HDF5 last: its presence means the rest is there
        if key in finals:
            os.replace(staged[key], finals[key])
    return "done", f"{summary.get('frames', 0)} frames", summary


def _fail_message(step: str, code: int, log_path: Path) -> str:
    if code < 0:
        return f"{step} killed by signal {-code}"
    return f"{step}: {_last_error(log_path)}"
