"""CSV / C3D / TRC exports: written, read back with the libraries, equal to the tracking file."""

from __future__ import annotations

import numpy as np
import pytest

from handtrack.model.clinical import CLINICAL_NAMES, clinical_signs
from handtrack.model.conventions import MARKER_NAMES
from handtrack.io.export import csv_columns, export, read_c3d, read_csv, read_trc
from handtrack.io.trackio import read_track
from handtrack.tracking.estimate import QUALITY_FIELDS
from fixtures.tracks import evidence_from_observed, synthetic_frames, write_track


@pytest.fixture(params=["right", "left"])
def track_file(tmp_path, request):
    frames = synthetic_frames(64, seed=7)
    frames["markers_position_mm"][10:12, 4] = np.nan  # a marker without a position
    frames["angles_deg"][5, 2] = np.nan
    frames["evidence"] = evidence_from_observed(frames["markers_observed_px"])
    frames["evidence"][20, 3] = 1                     # a joint measured by the depth surface only
    path = tmp_path / f"session_{request.param}.h5"
    write_track(path, frames, handedness=request.param, extra=QUALITY_FIELDS)
    return path


def test_csv_round_trip(tmp_path, track_file):
    out = export(track_file, "csv", tmp_path / "s.csv")
    header, data = read_csv(out)
    assert header == csv_columns()
    assert all(h.endswith(("_deg", "_mm", "_mm_s", "_s", "_us", "_evidence")) or h in
               ("frame_index", "n_associated", "n_clutter") for h in header)
    t = read_track(track_file)
    assert data.shape == (t.n_frames, len(header))
    col = {h: i for i, h in enumerate(header)}
    np.testing.assert_array_equal(data[:, col["frame_index"]], t.frame_index)
    np.testing.assert_array_equal(data[:, col["timestamp_us"]], t.timestamp_us)
    clin = data[:, [col[f"{n}_deg"] for n in CLINICAL_NAMES]]
    np.testing.assert_allclose(clin * clinical_signs(t.handedness), t.angles_deg, rtol=1e-9)
    assert np.isnan(clin[5, 2])
    np.testing.assert_allclose(data[:, [col[f"wrist_{a}_mm"] for a in "xyz"]], t.wrist_position_mm,
                               rtol=1e-9)
    np.testing.assert_allclose(data[:, [col[f"wrist_v{a}_mm_s"] for a in "xyz"]],
                               t.wrist_velocity_mm_s, rtol=1e-9, atol=1e-9)
    np.testing.assert_array_equal(data[:, col["n_clutter"]], t.n_clutter)
    np.testing.assert_allclose(data[:, col["time_s"]], t.time_s(), atol=1e-12)


def test_csv_has_an_evidence_column_per_joint(tmp_path, track_file):
    header, data = read_csv(export(track_file, "csv", tmp_path / "s.csv"))
    t = read_track(track_file)
    cols = [h for h in header if h.endswith("_evidence")]
    assert cols == [f"{n}_evidence" for n in CLINICAL_NAMES]
    np.testing.assert_array_equal(data[:, [header.index(c) for c in cols]], t.evidence)
    assert data[20, header.index(f"{CLINICAL_NAMES[3]}_evidence")] == 1
    line = (tmp_path / "s.csv").read_text().split("\n")[1]
    assert line.endswith(",".join(str(int(v)) for v in t.evidence[0]))     # integers, not 0.0


def test_csv_evidence_columns_are_empty_for_a_file_without_evidence(tmp_path):
    p = tmp_path / "old.h5"
    write_track(p, synthetic_frames(3))
    header, data = read_csv(export(p, "csv", tmp_path / "old.csv"))
    assert np.isnan(data[:, [header.index(f"{n}_evidence") for n in CLINICAL_NAMES]]).all()


def test_csv_uses_clinical_signs(tmp_path, track_file):
    out = export(track_file, "csv", tmp_path / "s.csv")
    header, data = read_csv(out)
    t = read_track(track_file)
    ring = data[:, header.index("ring_mcp_abduction_deg")]
    expected = -t.angles_deg[:, 11] if t.handedness == "right" else t.angles_deg[:, 11]
    np.testing.assert_allclose(ring, expected, rtol=1e-9)


def test_csv_wrist_orientation_in_clinical_names_and_signs(tmp_path, track_file):
    header, data = read_csv(export(track_file, "csv", tmp_path / "s.csv"))
    t = read_track(track_file)
    cols = ["wrist_radial_deviation_deg", "wrist_flexion_deg", "wrist_supination_deg"]
    assert [h for h in header if h.startswith("wrist_") and h.endswith("_deg")] == cols
    assert not any(h in header for h in ("wrist_aa_deg", "wrist_fe_deg", "wrist_ps_deg"))
    wrist = data[:, [header.index(c) for c in cols]]
    # right: radial = +aa, flexion = +fe, supination = +ps; left: aa and ps flip, fe does not
    signs = [1.0, 1.0, 1.0] if t.handedness == "right" else [-1.0, 1.0, -1.0]
    np.testing.assert_allclose(wrist, t.wrist_euler_deg * signs, rtol=1e-9, atol=1e-12)
    assert np.ptp(wrist[:, 0]) > 1 and np.ptp(wrist[:, 1]) > 1   # the fixture's wrist moves
    text = (tmp_path / "s.csv").read_text()
    assert ",-0," not in text and not text.rstrip().endswith("-0")


def test_c3d_write_read_same_trajectories(tmp_path, track_file):
    out = export(track_file, "c3d", tmp_path / "s.c3d")
    labels, rate, xyz = read_c3d(out)
    t = read_track(track_file)
    assert labels == list(MARKER_NAMES)
    assert rate == pytest.approx(t.fps)
    assert xyz.shape == t.markers_position_mm.shape
    measured = np.all(np.isfinite(t.markers_observed_px), axis=2)
    expected = np.where(measured[..., None], t.markers_position_mm, np.nan)   # unmeasured: residual -1
    np.testing.assert_allclose(xyz, expected, atol=1e-3, rtol=1e-6)  # float32 storage
    assert np.isnan(xyz[10:12, 4]).all()


@pytest.mark.filterwarnings("ignore:No analog data found")
def test_c3d_residual_is_minus_one_for_markers_not_measured(tmp_path, track_file):
    import c3d

    out = export(track_file, "c3d", tmp_path / "s.c3d")
    t = read_track(track_file)
    with open(out, "rb") as fh:
        frames = [pts.copy() for _, pts, _ in c3d.Reader(fh).read_frames()]
    residual = np.array(frames)[..., 3]                          # (N, 21)
    measured = np.all(np.isfinite(t.markers_observed_px), axis=2) & np.all(
        np.isfinite(t.markers_position_mm), axis=2)
    assert 0 < measured.mean() < 1                                # the fixture hides 20 %
    np.testing.assert_array_equal(residual < 0, ~measured)
    assert np.all(residual[~measured] == -1)


def test_trc_round_trip(tmp_path, track_file):
    out = export(track_file, "trc", tmp_path / "s.trc")
    labels, rate, time_s, xyz = read_trc(out)
    t = read_track(track_file)
    assert labels == list(MARKER_NAMES) and rate == pytest.approx(30.0)
    assert out.read_text().split("\n")[0].endswith("s.trc")
    np.testing.assert_allclose(time_s, t.time_s(), atol=1e-6)
    np.testing.assert_allclose(xyz, t.markers_position_mm, atol=1e-6)
    assert np.isnan(xyz[10, 4]).all()


def test_export_cli_errors_and_no_partial_output(tmp_path, track_file, cli):
    out = tmp_path / "s.csv"
    r = cli("export", track_file, "--format", "csv", "-o", out)
    assert r.returncode == 0, r.stderr
    r = cli("export", track_file, "--format", "csv", "-o", out)
    assert r.returncode == 1 and "already exists" in r.stderr and "Traceback" not in r.stderr
    junk = tmp_path / "junk.h5"
    junk.write_bytes(b"not a track")
    r = cli("export", junk, "--format", "c3d", "-o", tmp_path / "j.c3d")
    assert r.returncode == 1 and "junk.h5" in r.stderr and "Traceback" not in r.stderr
    assert not (tmp_path / "j.c3d").exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted([track_file.name, "s.csv", "junk.h5"])


def test_empty_track_exports_header_only_csv_and_refuses_c3d(tmp_path):
    from handtrack.io.export import ExportError
    from handtrack.io.trackio import TrackWriter
    p = tmp_path / "empty.h5"
    with TrackWriter(p, source="s.oni", calibration_json="{}", fps=30.0, handedness="right"):
        pass
    header, data = read_csv(export(p, "csv", tmp_path / "e.csv"))
    assert header == csv_columns() and data.shape == (0, len(header))
    with pytest.raises(ExportError, match="no tracked frames"):
        export(p, "c3d", tmp_path / "e.c3d")
    assert not (tmp_path / "e.c3d").exists()
