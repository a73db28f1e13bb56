"""The notebook API (:mod:`handtrack.api`): the README's "Use from Python" example runs as written."""

from __future__ import annotations

import contextlib
import io
import re
from pathlib import Path

import numpy as np
import pytest

import handtrack
from handtrack.model.conventions import N_JOINTS
from handtrack.tracking.estimate import STATUS_OK

REPO = Path(__file__).resolve().parents[1]
SAMPLE = REPO / "recordings" / "sample_grasp.oni"


def readme_python_example() -> str:
    """The python block of the README section "Use from Python"."""
    text = (REPO / "README.md").read_text(encoding="utf-8")
    section = text.split("## Use from Python", 1)[1].split("\n## ", 1)[0]
    blocks = re.findall(r"```python\n(.*?)```", section, flags=re.S)
    assert len(blocks) == 1, "the section holds one python example"
    return blocks[0]


def test_the_readme_example_is_ten_lines():
    lines = [line for line in readme_python_example().splitlines() if line.strip()]
    assert len(lines) <= 10


@pytest.mark.skipif(not SAMPLE.exists(), reason="bundled recording missing")
def test_the_readme_example_runs_on_the_bundled_recording(tmp_path, monkeypatch):
    (tmp_path / "recordings").symlink_to(REPO / "recordings")
    monkeypatch.chdir(tmp_path)
    namespace: dict = {}
    printed = io.StringIO()
    with contextlib.redirect_stdout(printed):
        exec(compile(readme_python_example(), "README.md", "exec"), namespace)
    estimates, track, cal = namespace["estimates"], namespace["track"], namespace["cal"]
    assert (tmp_path / "sample.h5").is_file() and (tmp_path / "sample.calibration.json").is_file()
    assert track.n_frames == len(estimates) > 30
    np.testing.assert_array_equal(track.frame_index, [e.frame_index for e in estimates])
    np.testing.assert_array_equal(track.angles_deg, np.array([e.angles_deg for e in estimates]))
    assert track.handedness == cal.handedness
    assert namespace["ok"] >= 0.8 * len(estimates)
    assert np.isfinite(track.rom_range_deg).all() and track.rom_range_deg.shape == (N_JOINTS,)
    assert f"{len(estimates)} frames" in printed.getvalue()
    # tracking from the file on disk gives the same answer as from the object
    again = handtrack.track(namespace["recording"], tmp_path / "sample.calibration.json", max_frames=5)
    np.testing.assert_array_equal([e.x for e in again], [e.x for e in estimates[:5]])
    assert all(e.status == STATUS_OK for e in again)


def test_the_root_exports_the_api_lazily():
    assert set(handtrack.__all__) >= {"open_recording", "calibrate", "track", "read_track", "__version__"}
    from handtrack import api
    assert handtrack.track is api.track and handtrack.read_track is api.read_track


def test_track_refuses_an_existing_output(tmp_path):
    from handtrack.errors import OutputExistsError
    out = tmp_path / "t.h5"
    out.write_bytes(b"")
    with pytest.raises(OutputExistsError):
        handtrack.track(SAMPLE, REPO / "recordings" / "sample_grasp.truth.calibration.json", output=out)


def test_track_never_writes_over_its_recording_or_a_wrong_suffix(tmp_path):
    from drivers.outputs import OutputError
    import shutil
    rec = tmp_path / "s.h5"               # a recording under a track-file name: still the input
    shutil.copyfile(SAMPLE, rec)
    before = rec.read_bytes()
    with pytest.raises(OutputError, match="is the input"):
        handtrack.track(rec, REPO / "recordings" / "sample_grasp.truth.calibration.json", output=rec,
                        overwrite=True, max_frames=2)
    assert rec.read_bytes() == before
    with pytest.raises(OutputError, match="must end in .h5"):
        handtrack.track(SAMPLE, REPO / "recordings" / "sample_grasp.truth.calibration.json",
                        output=tmp_path / "t.oni", max_frames=2)
    assert not (tmp_path / "t.oni").exists()


def test_open_recording_names_a_missing_file(tmp_path):
    from handtrack.errors import InputFileError
    with pytest.raises(InputFileError, match="not found"):
        handtrack.open_recording(tmp_path / "none.oni")


def test_track_refuses_a_calibration_for_another_camera(tmp_path):
    import dataclasses

    from handtrack.errors import TrackingError
    cal = handtrack.load_calibration(REPO / "recordings" / "sample_grasp.truth.calibration.json")
    other = dataclasses.replace(cal, intrinsics=dataclasses.replace(cal.intrinsics, fx=cal.intrinsics.fx * 1.1))
    with pytest.raises(TrackingError, match="fx="):
        handtrack.track(SAMPLE, other, max_frames=1)
