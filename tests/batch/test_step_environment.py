"""A session's ``track`` step runs with the batch's environment, not with what Dask's nanny adds for its
own worker processes (handtrack.batch.job._step_environment)."""

import pytest

from handtrack.batch import job

pytest.importorskip("distributed")   # loads the distributed config into dask.config
import dask  # noqa: E402


def test_dasks_malloc_trim_threshold_is_not_passed_to_the_step(monkeypatch):
    dasks = str(dask.config.get("distributed.nanny.pre-spawn-environ")["MALLOC_TRIM_THRESHOLD_"])
    monkeypatch.setenv("MALLOC_TRIM_THRESHOLD_", dasks)
    monkeypatch.setenv("HANDTRACK_SOMETHING", "kept")
    env = job._step_environment()
    assert env is not None and "MALLOC_TRIM_THRESHOLD_" not in env and env["HANDTRACK_SOMETHING"] == "kept"


def test_a_value_the_user_set_is_kept(monkeypatch):
    monkeypatch.setenv("MALLOC_TRIM_THRESHOLD_", "1048576")
    assert job._step_environment() is None          # None: the step inherits the environment as it is


def test_without_the_variable_the_environment_is_inherited(monkeypatch):
    monkeypatch.delenv("MALLOC_TRIM_THRESHOLD_", raising=False)
    assert job._step_environment() is None
