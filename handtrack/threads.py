"""One BLAS/OpenMP thread for a handtrack process, unless the user chose a number.

The tracker's matrices are small (a 23-dimensional state, at most a few hundred residual rows): a
multithreaded BLAS gains nothing on them and its threads compete with the frame decoder and, in a
batch, with the other worker (`track --replay` on the bundled recording: 3.1-6.5 s with the default
threads, 2.3-3.4 s with one, same output bit for bit; docs/tracker.md#handtrack-track). The variables
only act if they are set before numpy loads its BLAS, so :mod:`handtrack.cli` calls
:func:`prefer_one_blas_thread` before anything imports numpy.
"""

from __future__ import annotations

import os
from collections.abc import MutableMapping

__all__ = ["SINGLE_THREAD_ENV", "prefer_one_blas_thread"]

SINGLE_THREAD_ENV: tuple[str, ...] = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")


def prefer_one_blas_thread(env: MutableMapping[str, str] = os.environ) -> MutableMapping[str, str]:
    """Set each of :data:`SINGLE_THREAD_ENV` to "1" in ``env`` where it is not set; returns ``env``."""
    for name in SINGLE_THREAD_ENV:
        env.setdefault(name, "1")
    return env
