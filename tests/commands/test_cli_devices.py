"""``handtrack devices`` through the real console script."""

from __future__ import annotations

from fixtures.cli import run_cli


def test_no_device_connected_says_so_and_fails():
    proc = run_cli("devices")
    if proc.returncode == 0:  # a real sensor is plugged in: it must be listed
        assert "device 1:" in proc.stdout and "colour modes:" in proc.stdout
        return
    assert proc.returncode == 1
    assert proc.stderr.strip().splitlines() == [proc.stderr.strip()]
    assert "no OpenNI2 device connected" in proc.stderr and "Traceback" not in proc.stderr


def test_dummy_device_is_described_by_uri():
    proc = run_cli("devices", "--device", "Dummy")
    assert proc.returncode == 0, proc.stderr
    assert "device 1: Dummy" in proc.stdout
    assert "USB id:       0000:0000" in proc.stdout
    assert "colour modes: 320x240@30 RGB888" in proc.stdout
    assert "depth modes:  320x240@30 DEPTH_1_MM" in proc.stdout


def test_unknown_uri_is_a_clear_error():
    proc = run_cli("devices", "--device", "no-such-device")
    assert proc.returncode == 1
    assert proc.stderr.strip().startswith("Error: no OpenNI2 device answers to URI 'no-such-device'")
    assert "Traceback" not in proc.stderr
