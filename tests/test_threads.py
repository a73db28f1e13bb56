"""The CLI process runs with one BLAS/OpenMP thread unless the user chose a number."""

import os
import subprocess
import sys
from pathlib import Path

from handtrack.threads import SINGLE_THREAD_ENV, prefer_one_blas_thread

REPO = Path(__file__).resolve().parents[1]
_PROBE = ("import handtrack.cli, os, sys, numpy; "
          "print(' '.join(os.environ[n] for n in %r)); "
          "print(int('numpy' in sys.modules))" % (SINGLE_THREAD_ENV,))


def _probe(env: dict[str, str]) -> list[str]:
    out = subprocess.run([sys.executable, "-c", _PROBE], env={**env, "PYTHONPATH": str(REPO)}, capture_output=True,
                         text=True, check=True, timeout=120).stdout.split("\n")
    return out[:2]


def test_the_cli_sets_one_thread_before_numpy_loads():
    env = {k: v for k, v in os.environ.items() if k not in SINGLE_THREAD_ENV}
    assert _probe(env) == ["1 1 1", "1"]


def test_a_number_the_user_set_is_kept():
    env = {k: v for k, v in os.environ.items() if k not in SINGLE_THREAD_ENV}
    assert _probe({**env, "OPENBLAS_NUM_THREADS": "2"})[0] == "1 2 1"


def test_prefer_one_blas_thread_only_fills_what_is_missing():
    env = {"MKL_NUM_THREADS": "4"}
    assert prefer_one_blas_thread(env) is env
    assert env == {"MKL_NUM_THREADS": "4", "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1"}


def test_numpy_is_not_imported_before_the_setting():
    """handtrack.threads and the package root load no numpy (else the setting would come too late)."""
    code = "import handtrack.threads, sys; print(int('numpy' in sys.modules))"
    out = subprocess.run([sys.executable, "-c", code], env={**os.environ, "PYTHONPATH": str(REPO)},
                         capture_output=True, text=True, check=True, timeout=60).stdout.strip()
    assert out == "0"
