"""``handtrack record`` through the real console script, recording OpenNI2's Dummy device."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import time
import warnings

import pytest

from fixtures.cli import HANDTRACK, run_cli
from drivers.oni_replay import OniReplay

SUMMARY = re.compile(r"wrote (?P<path>.+): (?P<n>\d+) frames \(colour (?P<c>\d+), depth (?P<d>\d+)\).*, (?P<dropped>\d+) dropped")


def _one_clean_error_line(proc: subprocess.CompletedProcess[str]) -> str:
    assert proc.returncode != 0
    assert "Traceback" not in proc.stderr and "Traceback" not in proc.stdout
    lines = [l for l in proc.stderr.splitlines() if l.strip()]
    assert len(lines) == 1, proc.stderr
    assert lines[0].startswith("Error: ")
    return lines[0]


def _played_back(path) -> tuple[int, tuple[int, int], bool]:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        with OniReplay(path, strict=True) as replay:
            n = sum(1 for _ in replay)
            return n, replay.stream_frame_counts, bool(replay.complete)


def test_record_frames_plays_back_with_the_recorded_count(tmp_path):
    out = tmp_path / "session.oni"
    proc = run_cli("record", "-o", out, "--device", "Dummy", "--frames", "20", timeout=120)
    assert proc.returncode == 0, proc.stderr
    m = SUMMARY.search(proc.stdout)
    # each stream is stopped right after its 20th frame; on a loaded machine one more
    # frame can slip into a stream before the stop, never fewer than 20
    assert m and int(m["n"]) == 20 and 20 <= int(m["c"]) <= 21 and 20 <= int(m["d"]) <= 21
    # the clinician is told in one plain line what the device could not do (no driver notes)
    check = [line for line in proc.stderr.splitlines() if line.startswith("Capture check: ")]
    assert len(check) == 1 and "depth NOT registered to colour" in check[0] and "320x240" in check[0]
    assert "note:" not in proc.stderr and "cropping" not in proc.stderr
    assert "recording 00:" in proc.stderr  # progress line
    n, counts, complete = _played_back(out)
    assert (n, counts, complete) == (20, (int(m["c"]), int(m["d"])), True)
    # no temporary file left; the capture settings and dropped frames, and the session sidecar, beside it
    assert sorted(p.name for p in tmp_path.iterdir()) == ["session.capture.json", "session.oni",
                                                          "session.session.json"]
    capture = json.loads((tmp_path / "session.capture.json").read_text())
    assert capture["registration"] is False and capture["dropped_frames"] == int(m["dropped"]) == 0
    # info says the same about registration as record did
    info = run_cli("info", out)
    assert info.returncode == 0, info.stderr
    assert "Registration:  OFF when recorded: depth NOT registered to colour" in info.stdout
    assert "0 frames dropped by the sensor" in info.stdout


def test_record_duration_plays_back_with_the_reported_count(tmp_path):
    out = tmp_path / "timed.oni"
    proc = run_cli("record", "-o", out, "--device", "Dummy", "--duration", "0.5", "--lossy", timeout=120)
    assert proc.returncode == 0, proc.stderr
    m = SUMMARY.search(proc.stdout)
    assert m and "lossy" in proc.stdout
    n, counts, complete = _played_back(out)
    assert complete and counts == (int(m["c"]), int(m["d"])) and n == int(m["n"]) > 0


@pytest.mark.slow
@pytest.mark.parametrize("stop_signal, exit_code, said", [(signal.SIGINT, 0, "stopped by Ctrl-C"),
                                                         (signal.SIGTERM, 143, "stopped by SIGTERM")])
def test_a_stop_signal_ends_the_recording_with_a_complete_file(tmp_path, stop_signal, exit_code, said):
    """Ctrl-C is the normal end of a recording (exit 0); SIGTERM keeps the same complete file but exits
    128 + 15, so a service manager sees the recording was stopped."""
    out = tmp_path / "stopped.oni"
    proc = subprocess.Popen([str(HANDTRACK), "record", "-o", str(out), "--device", "Dummy"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, stdin=subprocess.DEVNULL)
    try:
        progress = 0
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            line = proc.stderr.readline()
            if not line:
                break
            m = re.match(r"recording \d\d:\S+\s+(\d+) frames", line)
            if m and int(m.group(1)) > 0:
                progress += 1
                break
        assert progress, "no progress line with frames"
        proc.send_signal(stop_signal)
        stdout, stderr = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == exit_code, stderr
    assert said in stderr and "Traceback" not in stderr
    m = SUMMARY.search(stdout)
    assert m
    n, counts, complete = _played_back(out)
    assert complete and n == int(m["n"]) > 0 and counts == (int(m["c"]), int(m["d"]))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["stopped.capture.json", "stopped.oni",
                                                          "stopped.session.json"]


def test_existing_output_needs_force(tmp_path):
    out = tmp_path / "keep.oni"
    out.write_bytes(b"precious")
    line = _one_clean_error_line(run_cli("record", "-o", out, "--device", "Dummy", "--frames", "3"))
    assert "keep.oni" in line and "already exists" in line and "--force" in line
    assert out.read_bytes() == b"precious"
    proc = run_cli("record", "-o", out, "--device", "Dummy", "--frames", "3", "--force", timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert _played_back(out)[0] == 3  # pairs: never fewer than asked for


@pytest.mark.parametrize("where", ["missing-folder", "proc", "sys"])
def test_unwritable_output_is_a_clear_error(tmp_path, where):
    out = {"missing-folder": tmp_path / "no" / "such" / "dir" / "x.oni",
           "proc": "/proc/handtrack-test.oni",  # not even root can create files here
           "sys": "/sys/handtrack-test.oni"}[where]
    line = _one_clean_error_line(run_cli("record", "-o", out, "--device", "Dummy", "--frames", "3"))
    assert str(out) in line and "cannot write" in line
    assert not os.path.exists(out)


def test_unknown_device_uri_is_a_clear_error(tmp_path):
    out = tmp_path / "x.oni"
    line = _one_clean_error_line(run_cli("record", "-o", out, "--device", "usb://no/such", "--frames", "3"))
    assert "usb://no/such" in line and "no OpenNI2 device answers" in line
    assert list(tmp_path.iterdir()) == []


def test_no_device_connected_is_a_clear_error(tmp_path):
    devices = run_cli("devices")
    if devices.returncode == 0:
        pytest.skip("a real device is connected")
    out = tmp_path / "x.oni"
    line = _one_clean_error_line(run_cli("record", "-o", out, "--frames", "3"))
    assert "no OpenNI2 device connected" in line
    assert list(tmp_path.iterdir()) == []


def test_duration_and_frames_conflict(tmp_path):
    proc = run_cli("record", "-o", tmp_path / "x.oni", "--device", "Dummy", "--frames", "3", "--duration", "1")
    assert proc.returncode == 2 and "not both" in proc.stderr and "Traceback" not in proc.stderr
    assert list(tmp_path.iterdir()) == []


def test_missing_openni2_library_is_a_clear_error(tmp_path):
    line = _one_clean_error_line(run_cli("record", "-o", tmp_path / "x.oni", "--device", "Dummy",
                                         "--frames", "3", "--openni2-redist", tmp_path))
    assert "libOpenNI2" in line
    assert list(tmp_path.iterdir()) == []


def test_help_explains_the_options():
    proc = run_cli("record", "--help")
    assert proc.returncode == 0
    for option in ("--output", "--device", "--duration", "--frames", "--lossless / --lossy", "--force",
                   "--view / --no-view", "--no-browser", "--start [now|page]"):
        assert option in proc.stdout


def test_start_from_the_page_needs_the_view(tmp_path):
    proc = run_cli("record", "-o", tmp_path / "x.oni", "--device", "Dummy", "--start", "page", "--no-view")
    assert proc.returncode == 2 and "--start page needs the live view" in proc.stderr
    assert list(tmp_path.iterdir()) == []


def test_a_recording_that_does_not_play_back_is_refused_and_removed(tmp_path):
    """Without the repair, a Dummy recording plays no frame in OpenNI2's player: record_oni must notice."""
    from drivers.errors import RecordingError
    from drivers.recorder import record_oni

    out = tmp_path / "unplayable.oni"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        with pytest.raises(RecordingError, match=r"unplayable.oni: the recording does not play back.*colour 0/5"):
            record_oni(out, uri="Dummy", frames=5, repair=False)
    assert list(tmp_path.iterdir()) == []
