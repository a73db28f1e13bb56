"""Where the sessions run: a local process pool (default) or Dask distributed (local cluster or a scheduler).

Every engine runs :func:`handtrack.batch.job.run_session` once per session, one session per worker
process at a time, and hands each :class:`SessionResult` to ``on_result`` as it finishes. A worker
that dies (or a task that raises) gives a failed result for its session; the batch goes on. On
Ctrl-C the workers are stopped (their running steps killed, staging removed) and KeyboardInterrupt
propagates.
"""

from __future__ import annotations

__all__ = ["EngineConfig", "run_jobs"]

import logging
import multiprocessing
import os
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from typing import Callable

from handtrack.batch import BatchError
from handtrack.batch.job import SessionJob, SessionResult, run_session, worker_init


@dataclass(frozen=True)
class EngineConfig:
    """``kind``: "pool", "dask-local" or "dask-scheduler"; ``workers`` for the local ones."""

    kind: str = "pool"
    workers: int = os.cpu_count() or 1
    scheduler: str | None = None
    retries: int = 2

    def describe(self) -> str:
        if self.kind == "pool":
            return f"local process pool, {self.workers} worker(s)"
        if self.kind == "dask-local":
            return f"Dask LocalCluster, {self.workers} worker process(es)"
        return f"Dask scheduler {self.scheduler}"


def run_jobs(jobs: list[SessionJob], engine: EngineConfig, on_result: Callable[[SessionResult], None]) -> None:
    """Run ``jobs`` on ``engine``; ``on_result`` is called in this process for each, as they finish."""
    if not jobs:
        return
    if engine.kind == "pool":
        _run_pool(jobs, engine.workers, on_result)
    else:
        _run_dask(jobs, engine, on_result)


def _failed(job: SessionJob, exc: BaseException) -> SessionResult:
    text = str(exc).strip().splitlines()[0] if str(exc).strip() else ""
    return SessionResult(job.session_id, "failed", f"worker: {type(exc).__name__}{': ' + text if text else ''}",
                         0.0, None)


def _run_pool(jobs: list[SessionJob], workers: int, on_result) -> None:
    # spawn: the workers are children of the batch itself (no fork server outliving it), so the end of the
    # batch reaches them (job.worker_init) even after kill -9
    context = multiprocessing.get_context("spawn")
    pool = ProcessPoolExecutor(max_workers=min(workers, len(jobs)), mp_context=context, initializer=worker_init)
    try:
        futures = {pool.submit(run_session, job): job for job in jobs}
        for future in as_completed(futures):
            try:
                result = future.result()
            except Exception as exc:  # a worker died (BrokenProcessPool) or the job raised
                result = _failed(futures[future], exc)
            on_result(result)
    except BaseException:
        _terminate(pool)
        raise
    pool.shutdown(wait=True)


def _terminate(pool: ProcessPoolExecutor) -> None:
    """Stop every worker now (SIGTERM: each kills its running step and removes its staging folder)."""
    processes = list(getattr(pool, "_processes", {}).values())
    pool.shutdown(wait=False, cancel_futures=True)
    for p in processes:
        if p.is_alive():
            p.terminate()
    for p in processes:
        p.join(timeout=10)
        if p.is_alive():
            p.kill()


def _import_distributed():
    try:
        import distributed
    except ImportError:
        raise BatchError("--dask/--scheduler need Dask distributed: pip install 'handtrack[dask]'") from None
    return distributed


def _run_dask(jobs: list[SessionJob], engine: EngineConfig, on_result) -> None:
    distributed = _import_distributed()
    cluster = None
    if engine.kind == "dask-local":
        import dask

        # one thread per worker process: one session per worker at a time. Saturation 1.0: the scheduler
        # hands a worker its next session only when it is free (the default 1.1 sends two to a one-thread
        # worker, so the last sessions can wait behind a busy worker while the other is idle). No
        # statistical profiler: it samples the worker's threads every 10 ms, CPU the track steps need
        # (docs/batch.md#engines)
        with dask.config.set({"distributed.scheduler.worker-saturation": 1.0,
                              "distributed.worker.profile.enabled": False}):
            cluster = distributed.LocalCluster(n_workers=min(engine.workers, len(jobs)), threads_per_worker=1,
                                               processes=True, dashboard_address=None, silence_logs=logging.ERROR)
        address = cluster
    else:
        address = engine.scheduler
    try:
        client = distributed.Client(address, timeout="20s")
    except OSError as exc:
        if cluster is not None:
            cluster.close()
        raise BatchError(f"--scheduler {engine.scheduler}: cannot connect ({exc})") from None
    try:
        _gather(client, jobs, engine.retries, on_result, distributed)
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


def _gather(client, jobs: list[SessionJob], retries: int, on_result, distributed) -> None:
    futures = {}
    for job in jobs:
        future = client.submit(run_session, job, pure=False, retries=retries,
                               key=f"handtrack-session-{job.session_id}-{os.urandom(4).hex()}")
        futures[future.key] = (future, job)
    try:
        for future in distributed.as_completed([f for f, _ in futures.values()]):
            job = futures[future.key][1]
            try:
                result = future.result()
            except Exception as exc:  # KilledWorker after the retries, or the job raised
                result = _failed(job, exc)
            on_result(result)
    except BaseException:
        client.cancel([f for f, _ in futures.values()], force=True)
        raise
