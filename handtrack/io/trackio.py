"""Tracking output: the HDF5 file of docs/conventions.md#tracking-output, written frame by frame
and read back validated.

Layout (N = tracked frames; every dataset has a ``units`` attribute, name lists
are ``names`` attributes)::

    time/frame_index      (N,)       1     int64
    time/timestamp        (N,)       us    int64
    joints/angles         (N, 17)    deg   model signs, JOINT_NAMES order
    joints/angles_std     (N, 17)    deg
    joints/dip            (N, 4)     deg   = 2/3 pip_flex (derived here)
    wrist/position        (N, 3)     mm    camera frame
    wrist/velocity        (N, 3)     mm/s  camera frame
    wrist/euler           (N, 3)     deg   (aa, fe, ps) relative to W0
    markers/position      (N, 21, 3) mm    camera frame
    markers/observed      (N, 21, 2) px    NaN where no measurement
    quality/n_associated  (N,)       1     int32
    quality/n_clutter     (N,)       1     int32
    rom/min, rom/max, rom/range (17,) deg  nan-aware over the frames written
    <extra>               (N, ...)         declared by the writer (e.g. quality/status)

Root attributes: ``format`` = "handtrack-track", ``format_version`` = 1,
``handtrack_version``, ``source``, ``calibration`` (JSON text), ``fps``,
``handedness``, ``created_utc`` (ISO 8601).

Crash safety: the file is written in place in HDF5 SWMR mode (``libver="latest"``):
every object and attribute is created up front, then frames are buffered and
appended every ``flush_every`` frames followed by an HDF5 flush, which SWMR
orders so the file on disk is always a consistent HDF5 file. After Ctrl-C, a
crash, SIGKILL or a full disk the file opens (see :func:`read_track`) and holds
every flushed frame; ``rom/*`` is refreshed at every flush and at close.
"""

from __future__ import annotations

__all__ = ["FORMAT_NAME", "FORMAT_VERSION", "FRAME_SPECS", "PIP_INDICES", "ROM_PATHS", "ROOT_ATTRS", "TrackData",
           "TrackWriteError", "TrackWriter", "read_track", "status_names"]

import datetime as _dt
import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

import h5py
import numpy as np

from handtrack import __version__
from handtrack.model.conventions import (
    DIP_NAMES,
    DIP_PIP_RATIO,
    EULER_NAMES,
    JOINT_INDEX,
    JOINT_NAMES,
    MARKER_NAMES,
)
from handtrack.errors import HandtrackError, OutputExistsError, TrackFileError
from handtrack.tracking.estimate import STATUS_NAMES

FORMAT_NAME = "handtrack-track"
FORMAT_VERSION = 1
ROOT_ATTRS: tuple[str, ...] = ("format", "format_version", "handtrack_version", "source",
                               "calibration", "fps", "handedness")
PIP_INDICES = tuple(JOINT_INDEX[f"{f}_pip_flex"] for f in ("index", "middle", "ring", "little"))


class TrackWriteError(HandtrackError):
    """Writing the tracking file failed (disk full, file too large, I/O error); the message says
    how many frames the file still holds."""


@dataclass(frozen=True)
class _Spec:
    """One per-frame dataset: HDF5 path, per-frame shape, dtype, units, names, append keyword."""

    path: str
    shape: tuple[int, ...]
    dtype: str
    units: str
    names: tuple[str, ...] | None
    key: str  # keyword of TrackWriter.append and field of TrackData


FRAME_SPECS: tuple[_Spec, ...] = (
    _Spec("time/timestamp", (), "int64", "us", None, "timestamp_us"),
    _Spec("joints/angles", (17,), "float64", "deg", JOINT_NAMES, "angles_deg"),
    _Spec("joints/angles_std", (17,), "float64", "deg", JOINT_NAMES, "angles_std_deg"),
    _Spec("joints/dip", (4,), "float64", "deg", DIP_NAMES, "dip_deg"),
    _Spec("wrist/position", (3,), "float64", "mm", None, "wrist_position_mm"),
    _Spec("wrist/velocity", (3,), "float64", "mm/s", None, "wrist_velocity_mm_s"),
    _Spec("wrist/euler", (3,), "float64", "deg", EULER_NAMES, "wrist_euler_deg"),
    _Spec("markers/position", (21, 3), "float64", "mm", MARKER_NAMES, "markers_position_mm"),
    _Spec("markers/observed", (21, 2), "float64", "px", MARKER_NAMES, "markers_observed_px"),
    _Spec("quality/n_associated", (), "int32", "1", None, "n_associated"),
    _Spec("quality/n_clutter", (), "int32", "1", None, "n_clutter"),
    # written last at every flush: its length is the number of complete frames
    _Spec("time/frame_index", (), "int64", "1", None, "frame_index"),
)
ROM_PATHS: tuple[str, ...] = ("rom/min", "rom/max", "rom/range")
_AXIS_NAMES = {"wrist/position": ("x", "y", "z"), "wrist/velocity": ("x", "y", "z")}


def _fill_value(dtype: np.dtype) -> Any:
    if dtype.kind == "f":
        return np.nan
    if dtype.kind == "b":
        return False
    if dtype.kind in "iu":
        return -1 if dtype.kind == "i" else 0
    return None


def _dip_from_angles(angles_deg: np.ndarray) -> np.ndarray:
    """(N,17) -> (N,4): f_dip_flex = 2/3 f_pip_flex (docs/conventions.md#hand-model), index..little."""
    return DIP_PIP_RATIO * angles_deg[:, list(PIP_INDICES)]


class TrackWriter:
    """Append tracked frames to a tracking HDF5 file (docs/output-format.md#layout), crash-safe
    (SWMR, flushed every ``flush_every`` frames).

    ``extra`` declares more per-frame datasets: ``{"quality/status": ((), "int8", "1")}``
    maps an HDF5 path to (per-frame shape, dtype, units); values come through
    ``extra_values`` of :meth:`append` keyed by the same path (missing -> NaN/-1/False).
    An existing ``path`` is refused (:class:`OutputExistsError`) unless ``overwrite``.
    """

    def __init__(self, path: str | os.PathLike, *, source: str, calibration_json: str, fps: float,
                 handedness: str, extra: Mapping[str, tuple[tuple[int, ...], str, str]] | None = None,
                 flush_every: int = 30, overwrite: bool = False,
                 attrs: Mapping[str, Any] | None = None) -> None:
        self.path = Path(path)
        if handedness not in ("right", "left"):
            raise ValueError(f"handedness must be 'right' or 'left', not {handedness!r}")
        if flush_every < 1:
            raise ValueError(f"flush_every must be >= 1, not {flush_every}")
        if self.path.exists() and not overwrite:
            raise OutputExistsError(f"{self.path} already exists (use --force to overwrite)")
        self.flush_every = int(flush_every)
        specs = list(FRAME_SPECS)
        reserved = {s.path for s in specs} | set(ROM_PATHS)
        self._extra_specs: list[_Spec] = []
        for name, (shape, dtype, units) in (extra or {}).items():
            if name in reserved:
                raise ValueError(f"extra dataset {name!r} clashes with a required dataset")
            spec = _Spec(name, tuple(int(n) for n in shape), str(np.dtype(dtype)), str(units), None, name)
            self._extra_specs.append(spec)
        # extra first so the required frame_index stays the last dataset written
        self._specs = self._extra_specs + specs
        self._buffer: list[dict[str, np.ndarray]] = []
        self._n_written = 0
        self._n_durable = 0   # frames on disk as of the last successful flush
        self._failed = False
        self._rom_min = np.full(17, np.inf)
        self._rom_max = np.full(17, -np.inf)
        chunk = max(16, min(256, self.flush_every))

        try:
            self._file = h5py.File(self.path, "w", libver="latest")
        except OSError as exc:
            raise TrackWriteError(f"{self.path}: cannot create the file ({str(exc).splitlines()[0]})") from exc
        try:
            f = self._file
            f.attrs["format"] = FORMAT_NAME
            f.attrs["format_version"] = FORMAT_VERSION
            f.attrs["handtrack_version"] = __version__
            f.attrs["source"] = str(source)
            f.attrs["calibration"] = str(calibration_json)
            f.attrs["fps"] = float(fps)
            f.attrs["handedness"] = handedness
            f.attrs["created_utc"] = _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")
            for key, value in (attrs or {}).items():
                if key in f.attrs:
                    raise ValueError(f"attribute {key!r} is set by TrackWriter itself")
                f.attrs[key] = value
            self._ds: dict[str, h5py.Dataset] = {}
            for spec in self._specs:
                dtype = np.dtype(spec.dtype)
                ds = f.create_dataset(spec.path, shape=(0, *spec.shape), maxshape=(None, *spec.shape),
                                      dtype=dtype, chunks=(chunk, *spec.shape),
                                      fillvalue=_fill_value(dtype))
                ds.attrs["units"] = spec.units
                names = spec.names or _AXIS_NAMES.get(spec.path)
                if names is not None:
                    ds.attrs["names"] = list(names)
                self._ds[spec.path] = ds
            for rom_path in ROM_PATHS:
                ds = f.create_dataset(rom_path, data=np.full(17, np.nan))
                ds.attrs["units"] = "deg"
                ds.attrs["names"] = list(JOINT_NAMES)
            f.swmr_mode = True  # from here on no new objects/attributes; readers always see a valid file
        except BaseException:
            self._file.close()
            raise

    # -- appending -----------------------------------------------------------------------------
    def append(self, *, frame_index: int, timestamp_us: int, angles_deg, angles_std_deg,
               wrist_position_mm, wrist_velocity_mm_s, wrist_euler_deg, markers_position_mm,
               markers_observed_px, n_associated: int, n_clutter: int,
               extra_values: Mapping[str, Any] | None = None) -> None:
        """Append one frame (shapes as in the module docstring, without the leading N)."""
        batch = dict(frame_index=frame_index, timestamp_us=timestamp_us, angles_deg=angles_deg,
                     angles_std_deg=angles_std_deg, wrist_position_mm=wrist_position_mm,
                     wrist_velocity_mm_s=wrist_velocity_mm_s, wrist_euler_deg=wrist_euler_deg,
                     markers_position_mm=markers_position_mm, markers_observed_px=markers_observed_px,
                     n_associated=n_associated, n_clutter=n_clutter)
        batch = {k: np.asarray(v)[None] for k, v in batch.items()}
        ev = {k: np.asarray(v)[None] for k, v in (extra_values or {}).items()}
        self._append(batch, ev)

    def append_batch(self, *, frame_index, timestamp_us, angles_deg, angles_std_deg,
                     wrist_position_mm, wrist_velocity_mm_s, wrist_euler_deg, markers_position_mm,
                     markers_observed_px, n_associated, n_clutter,
                     extra_values: Mapping[str, Any] | None = None) -> None:
        """Append N frames at once: every argument with a leading N axis."""
        batch = dict(frame_index=frame_index, timestamp_us=timestamp_us, angles_deg=angles_deg,
                     angles_std_deg=angles_std_deg, wrist_position_mm=wrist_position_mm,
                     wrist_velocity_mm_s=wrist_velocity_mm_s, wrist_euler_deg=wrist_euler_deg,
                     markers_position_mm=markers_position_mm, markers_observed_px=markers_observed_px,
                     n_associated=n_associated, n_clutter=n_clutter)
        self._append({k: np.asarray(v) for k, v in batch.items()},
                     {k: np.asarray(v) for k, v in (extra_values or {}).items()})

    def _append(self, batch: dict[str, np.ndarray], extra_values: dict[str, np.ndarray]) -> None:
        if self._file is None:
            raise ValueError(f"{self.path}: writer is closed")
        n = batch["frame_index"].shape[0] if batch["frame_index"].ndim else 1
        unknown = set(extra_values) - {s.key for s in self._extra_specs}
        if unknown:
            raise ValueError(f"extra value(s) {sorted(unknown)} were not declared in extra=")
        if batch["angles_deg"].shape != (n, 17):
            raise ValueError(f"angles_deg: expected shape {(n, 17)}, got {batch['angles_deg'].shape}")
        batch["dip_deg"] = _dip_from_angles(batch["angles_deg"].astype(float))
        for spec in self._extra_specs:
            if spec.key in extra_values:
                batch[spec.key] = extra_values[spec.key]
            else:
                dtype = np.dtype(spec.dtype)
                batch[spec.key] = np.full((n, *spec.shape), _fill_value(dtype), dtype=dtype)
        for spec in self._specs:
            value = batch[spec.key]
            if value.shape != (n, *spec.shape):
                raise ValueError(f"{spec.key}: expected shape {(n, *spec.shape)}, got {value.shape}")
        self._buffer.append({s.key: batch[s.key].astype(s.dtype, copy=False) for s in self._specs})
        angles = batch["angles_deg"].astype(float)
        with np.errstate(invalid="ignore"):
            self._rom_min = np.fmin(self._rom_min, np.nanmin(angles, axis=0, initial=np.inf))
            self._rom_max = np.fmax(self._rom_max, np.nanmax(angles, axis=0, initial=-np.inf))
        if sum(b["frame_index"].shape[0] for b in self._buffer) >= self.flush_every:
            self.flush()

    @property
    def n_frames(self) -> int:
        """Frames appended so far (flushed or buffered)."""
        return self._n_written + sum(b["frame_index"].shape[0] for b in self._buffer)

    def flush(self) -> None:
        """Write buffered frames and ROM to disk and flush HDF5 (the file on disk then holds them).

        Raises :class:`TrackWriteError` if the disk refuses the data; the file then
        still opens with the frames of the previous flush.
        """
        if self._file is None:
            return
        if self._failed:
            raise TrackWriteError(f"{self.path}: an earlier write failed; the file holds "
                                  f"{self._n_durable} frames")
        try:
            self._flush()
        except (OSError, RuntimeError) as exc:
            self._failed = True
            raise TrackWriteError(f"{self.path}: writing failed after frame {self._n_durable} "
                                  f"({str(exc).splitlines()[0]}); the file holds the first "
                                  f"{self._n_durable} frames") from exc
        self._n_durable = self._n_written

    def _flush(self) -> None:
        if self._buffer:
            joined = {s.key: np.concatenate([b[s.key] for b in self._buffer]) for s in self._specs}
            n_new = joined["frame_index"].shape[0]
            start, stop = self._n_written, self._n_written + n_new
            for spec in self._specs:  # frame_index last
                ds = self._ds[spec.path]
                ds.resize(stop, axis=0)
                ds[start:stop] = joined[spec.key]
            self._buffer.clear()
            self._n_written = stop
        lo, hi = self.rom_deg()
        self._file["rom/min"][...] = lo
        self._file["rom/max"][...] = hi
        self._file["rom/range"][...] = hi - lo
        self._file.flush()

    def rom_deg(self) -> tuple[np.ndarray, np.ndarray]:
        """(min, max) per joint over all appended frames, NaN ignored; NaN where no finite value."""
        lo = np.where(np.isfinite(self._rom_min), self._rom_min, np.nan)
        hi = np.where(np.isfinite(self._rom_max), self._rom_max, np.nan)
        return lo, hi

    def close(self) -> None:
        """Flush the remaining frames, write ``rom/*`` and close the file."""
        if self._file is None:
            return
        try:
            if not self._failed:
                self.flush()
        finally:
            try:
                self._file.close()
            except (OSError, RuntimeError):
                if not self._failed:
                    raise
            finally:
                self._file = None

    def __enter__(self) -> "TrackWriter":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


# -- reading -----------------------------------------------------------------------------------
@dataclass(frozen=True)
class TrackData:
    """A tracking file in memory: per-frame arrays (leading N), ROM, root attributes, extras."""

    path: str
    frame_index: np.ndarray          # (N,) int64
    timestamp_us: np.ndarray         # (N,) int64
    angles_deg: np.ndarray           # (N,17) model signs
    angles_std_deg: np.ndarray       # (N,17)
    dip_deg: np.ndarray              # (N,4)
    wrist_position_mm: np.ndarray    # (N,3) camera frame
    wrist_velocity_mm_s: np.ndarray  # (N,3) camera frame
    wrist_euler_deg: np.ndarray      # (N,3) (aa, fe, ps)
    markers_position_mm: np.ndarray  # (N,21,3)
    markers_observed_px: np.ndarray  # (N,21,2), NaN = no measurement
    n_associated: np.ndarray         # (N,)
    n_clutter: np.ndarray            # (N,)
    rom_min_deg: np.ndarray          # (17,)
    rom_max_deg: np.ndarray          # (17,)
    rom_range_deg: np.ndarray        # (17,)
    handtrack_version: str
    format_version: int
    source: str
    calibration: str                 # calibration JSON text
    fps: float
    handedness: str
    attrs: dict[str, Any] = field(default_factory=dict)   # all root attributes
    extra: dict[str, np.ndarray] = field(default_factory=dict)  # other per-frame datasets by path
    complete: bool = True            # False: rom/* not consistent with the frames (cut-short file)

    @property
    def n_frames(self) -> int:
        return int(self.frame_index.shape[0])

    @property
    def duration_s(self) -> float:
        """Time from the first to the last tracked frame (timestamps), 0 for < 2 frames."""
        if self.n_frames < 2:
            return 0.0
        return float(self.timestamp_us[-1] - self.timestamp_us[0]) * 1e-6

    def time_s(self) -> np.ndarray:
        """(N,) seconds from the first tracked frame: timestamps if increasing, else frame_index / fps."""
        ts = self.timestamp_us.astype(float)
        if self.n_frames >= 2 and np.all(np.diff(ts) > 0):
            return (ts - ts[0]) * 1e-6
        fi = self.frame_index.astype(float)
        return (fi - (fi[0] if fi.size else 0.0)) / (self.fps or 30.0)

    def calibration_dict(self) -> dict:
        """The calibration JSON parsed ({} if empty); TrackFileError if it is not JSON."""
        if not self.calibration.strip():
            return {}
        try:
            return json.loads(self.calibration)
        except json.JSONDecodeError as exc:
            raise TrackFileError(f"{self.path}: root attribute 'calibration' is not JSON ({exc})") from exc


def status_names() -> tuple[str, ...]:
    """Names of the ``quality/status`` codes the tracker writes."""
    return tuple(STATUS_NAMES)


def _open_h5(path: Path) -> h5py.File:
    """Open read-only; a file whose writer was killed in SWMR mode still carries the
    'open for writing' flag, which only a SWMR reader accepts."""
    try:
        return h5py.File(path, "r")
    except OSError as first:
        try:
            return h5py.File(path, "r", libver="latest", swmr=True)
        except OSError:
            raise TrackFileError(f"{path}: not an HDF5 file or unreadable ({first})") from first


def _attr_str(value: Any) -> Any:
    if isinstance(value, bytes):
        return value.decode("utf-8", "replace")
    if isinstance(value, np.ndarray) and value.dtype.kind in "OS":
        return [v.decode() if isinstance(v, bytes) else v for v in value.tolist()]
    if isinstance(value, np.generic):
        return value.item()
    return value


def read_track(path: str | os.PathLike) -> TrackData:
    """Read and validate a tracking file (docs/output-format.md#reading).

    Raises :class:`TrackFileError` naming the missing dataset/attribute, a wrong
    format name or an unsupported ``format_version``. A file cut short by a
    crash is accepted: N is the number of complete frames (the length of
    ``time/frame_index``, which is written last), other datasets are cut to N.
    """
    path = Path(path)
    if not path.is_file():
        raise TrackFileError(f"{path}: no such file")
    with _open_h5(path) as f:
        attrs = {k: _attr_str(v) for k, v in f.attrs.items()}
        if "format" not in attrs and "handtrack_version" not in attrs:
            raise TrackFileError(f"{path}: not a handtrack tracking file "
                                 f"(root attributes 'format' and 'handtrack_version' are missing)")
        for name in ROOT_ATTRS:
            if name not in attrs:
                raise TrackFileError(f"{path}: root attribute '{name}' is missing")
        if attrs["format"] != FORMAT_NAME:
            raise TrackFileError(f"{path}: root attribute 'format' is {attrs['format']!r}, "
                                 f"expected {FORMAT_NAME!r}")
        if attrs["format_version"] != FORMAT_VERSION:
            raise TrackFileError(f"{path}: format_version {attrs['format_version']} is not supported "
                                 f"(this handtrack {__version__} reads version {FORMAT_VERSION})")
        for spec in FRAME_SPECS:
            if spec.path not in f or not isinstance(f[spec.path], h5py.Dataset):
                raise TrackFileError(f"{path}: dataset '{spec.path}' is missing")
            ds = f[spec.path]
            if ds.shape[1:] != spec.shape:
                raise TrackFileError(f"{path}: dataset '{spec.path}' has shape {ds.shape}, "
                                     f"expected (N, {', '.join(map(str, spec.shape))})")
            if "units" not in ds.attrs:
                raise TrackFileError(f"{path}: dataset '{spec.path}' has no 'units' attribute")
        for rom_path in ROM_PATHS:
            if rom_path not in f:
                raise TrackFileError(f"{path}: dataset '{rom_path}' is missing")
            if f[rom_path].shape != (17,):
                raise TrackFileError(f"{path}: dataset '{rom_path}' has shape {f[rom_path].shape}, "
                                     f"expected (17,)")
        for p in ("joints/angles", "joints/angles_std", *ROM_PATHS):
            names = _attr_str(f[p].attrs.get("names", None))
            if names is None or list(names) != list(JOINT_NAMES):
                raise TrackFileError(f"{path}: dataset '{p}' lacks the 17 joint 'names' of the hand model")
        n = f["time/frame_index"].shape[0]
        n = min([n] + [f[s.path].shape[0] for s in FRAME_SPECS])
        frame_index = f["time/frame_index"][:n]
        # trailing fill (-1) = resized but never written before a cut
        valid = np.nonzero(frame_index >= 0)[0]
        n = int(valid[-1]) + 1 if valid.size else 0
        values = {s.key: f[s.path][:n] for s in FRAME_SPECS}
        extra: dict[str, np.ndarray] = {}

        def visit(name: str, obj: Any) -> None:
            if isinstance(obj, h5py.Dataset) and name not in {s.path for s in FRAME_SPECS} \
                    and name not in ROM_PATHS:
                extra[name] = obj[:n] if obj.ndim and obj.shape[0] >= n else obj[()]

        f.visititems(visit)
        rom = {p: f[p][()] for p in ROM_PATHS}
    angles = values["angles_deg"]
    with np.errstate(invalid="ignore"), _ignore_all_nan():
        lo = np.nanmin(angles, axis=0) if n else np.full(17, np.nan)
        hi = np.nanmax(angles, axis=0) if n else np.full(17, np.nan)
    complete = bool(np.allclose(lo, rom["rom/min"], equal_nan=True)
                    and np.allclose(hi, rom["rom/max"], equal_nan=True))
    return TrackData(path=str(path), **values,
                     rom_min_deg=rom["rom/min"], rom_max_deg=rom["rom/max"],
                     rom_range_deg=rom["rom/range"],
                     handtrack_version=str(attrs["handtrack_version"]),
                     format_version=int(attrs["format_version"]), source=str(attrs["source"]),
                     calibration=str(attrs["calibration"]), fps=float(attrs["fps"]),
                     handedness=str(attrs["handedness"]), attrs=attrs, extra=extra,
                     complete=complete)


class _ignore_all_nan:
    """Silence numpy's 'All-NaN slice' RuntimeWarning inside a block."""

    def __enter__(self):
        import warnings
        self._ctx = warnings.catch_warnings()
        self._ctx.__enter__()
        warnings.simplefilter("ignore", RuntimeWarning)

    def __exit__(self, *exc):
        return self._ctx.__exit__(*exc)
