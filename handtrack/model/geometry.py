"""Rigid transforms, the initial wrist frame W0 and the hand geometry record (conventions §2, §3).

- ``g_w0c`` maps W0 coordinates into the camera frame: ``p_c = R_w0c p + T_w0c``;
  the columns of ``R_w0c`` are W0's X, Y, Z in camera coordinates, ``T_w0c`` = WRIST.
- W0: origin WRIST; ``X = unit(MIDDLE_MCP − WRIST)``; ``Z`` = normal of the SVD
  plane through WRIST, THUMB_TM and the four long-finger MCPs, signed towards
  the camera centre, made orthogonal to X; ``Y = Z × X``.
- Chain base frame (in W0): origin at the chain's first marker; ``z0 = Z``;
  ``x0 = unit((origin − WRIST) projected onto the palm plane)``; ``y0 = z0 × x0``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Mapping

import numpy as np

from handtrack.model.conventions import CHAIN_MARKERS, CHAIN_NAMES, MARKER_INDEX, MARKER_NAMES, N_MARKERS, PALM_MARKERS
from handtrack.errors import CalibrationError

HANDEDNESS = ("right", "left")
_MIN_LENGTH_MM = 1e-6


def _as_matrix3(value: Any, field: str) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise CalibrationError(f"{field}: expected a 3x3 matrix of numbers ({exc})") from None
    if arr.shape != (3, 3) or not np.all(np.isfinite(arr)):
        raise CalibrationError(f"{field}: expected a finite 3x3 matrix, got shape {arr.shape}")
    if not np.allclose(arr.T @ arr, np.eye(3), atol=1e-6) or np.linalg.det(arr) < 0:
        raise CalibrationError(f"{field}: not a rotation matrix (RᵀR ≠ I or det R < 0)")
    return arr


def _as_vector(value: Any, n: int, field: str) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise CalibrationError(f"{field}: expected {n} numbers ({exc})") from None
    if arr.shape != (n,) or not np.all(np.isfinite(arr)):
        raise CalibrationError(f"{field}: expected {n} finite numbers, got shape {arr.shape}")
    return arr


@dataclass(frozen=True, eq=False)
class RigidTransform:
    """``g = {R, T}``: ``g(p) = R p + T`` (mm)."""

    R: np.ndarray
    T_mm: np.ndarray

    def __post_init__(self) -> None:
        R = np.array(self.R, dtype=float)
        T = np.array(self.T_mm, dtype=float)
        if R.shape != (3, 3) or T.shape != (3,):
            raise ValueError(f"RigidTransform needs R (3,3) and T_mm (3,), got {R.shape} and {T.shape}")
        R.flags.writeable = False
        T.flags.writeable = False
        object.__setattr__(self, "R", R)
        object.__setattr__(self, "T_mm", T)

    @classmethod
    def identity(cls) -> "RigidTransform":
        return cls(np.eye(3), np.zeros(3))

    def apply(self, points: np.ndarray) -> np.ndarray:
        """``R p + T`` for ``points (..., 3)``."""
        return np.asarray(points, dtype=float) @ self.R.T + self.T_mm

    def inverse(self) -> "RigidTransform":
        """``{Rᵀ, −Rᵀ T}``."""
        return RigidTransform(self.R.T, -self.R.T @ self.T_mm)

    def compose(self, other: "RigidTransform") -> "RigidTransform":
        """``self ∘ other``: ``p ↦ self.apply(other.apply(p)) = R₁R₂ p + R₁T₂ + T₁``."""
        return RigidTransform(self.R @ other.R, self.R @ other.T_mm + self.T_mm)

    def as_matrix(self) -> np.ndarray:
        """Homogeneous 4×4 matrix."""
        M = np.eye(4)
        M[:3, :3] = self.R
        M[:3, 3] = self.T_mm
        return M

    def to_dict(self) -> dict[str, list]:
        """``{"R": 3x3, "T_mm": [x, y, z]}`` (the calibration JSON ``g_w0c`` block)."""
        return {"R": self.R.tolist(), "T_mm": self.T_mm.tolist()}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any], field: str = "g_w0c") -> "RigidTransform":
        if not isinstance(d, Mapping) or "R" not in d or "T_mm" not in d:
            raise CalibrationError(f"{field}: expected an object with keys 'R' and 'T_mm'")
        return cls(_as_matrix3(d["R"], f"{field}.R"), _as_vector(d["T_mm"], 3, f"{field}.T_mm"))

    def __repr__(self) -> str:
        return f"RigidTransform(R={self.R.tolist()}, T_mm={self.T_mm.tolist()})"


def _w0_frame(points_mm: np.ndarray, toward_mm: np.ndarray) -> RigidTransform:
    """W0 from 21 points, Z signed so that ``Z · (toward − centroid) > 0``."""
    p = np.asarray(points_mm, dtype=float)
    if p.shape != (N_MARKERS, 3):
        raise CalibrationError(f"marker points: expected shape (21, 3), got {p.shape}")
    palm = p[list(PALM_MARKERS)]
    if not np.all(np.isfinite(palm)):
        bad = [MARKER_NAMES[i] for i, row in zip(PALM_MARKERS, palm) if not np.all(np.isfinite(row))]
        raise CalibrationError(f"marker points: no 3D position for {', '.join(bad)} (needed for the wrist frame)")
    wrist = p[MARKER_INDEX["WRIST"]]
    x = p[MARKER_INDEX["MIDDLE_MCP"]] - wrist
    nx = np.linalg.norm(x)
    if nx < _MIN_LENGTH_MM:
        raise CalibrationError("marker points: MIDDLE_MCP coincides with WRIST")
    x = x / nx
    centroid = palm.mean(axis=0)
    _, sv, vt = np.linalg.svd(palm - centroid)
    if sv[1] < 1e-3 * max(sv[0], _MIN_LENGTH_MM):
        raise CalibrationError("marker points: WRIST, THUMB_TM and the MCPs are collinear (no palm plane)")
    n = vt[2]
    if n @ (np.asarray(toward_mm, float) - centroid) < 0:
        n = -n
    z = n - (n @ x) * x
    nz = np.linalg.norm(z)
    if nz < 1e-6:
        raise CalibrationError("marker points: WRIST→MIDDLE_MCP is perpendicular to the palm plane")
    z = z / nz
    y = np.cross(z, x)
    return RigidTransform(np.column_stack([x, y, z]), wrist)


def w0_from_points(points_cam_mm: np.ndarray) -> RigidTransform:
    """``g_w0c`` from the 21 calibration points in the camera frame (camera centre at the origin)."""
    return _w0_frame(points_cam_mm, np.zeros(3))


def base_frames_from_palm(points_w0_mm: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Chain base frames in W0 from the 21 points expressed in W0: ``(base_R (5,3,3), base_T_mm (5,3))``.

    Only WRIST (the origin), THUMB_TM and the long-finger MCPs are used.
    """
    p = np.asarray(points_w0_mm, dtype=float)
    origins = p[[CHAIN_MARKERS[c][0] for c in CHAIN_NAMES]]          # (5, 3)
    d = origins - p[MARKER_INDEX["WRIST"]]
    d[:, 2] = 0.0                                                    # projection onto the palm plane
    norm = np.linalg.norm(d, axis=1)
    if np.any(norm < _MIN_LENGTH_MM):
        bad = [c for c, n in zip(CHAIN_NAMES, norm) if n < _MIN_LENGTH_MM]
        raise CalibrationError(f"marker points: base of chain(s) {', '.join(bad)} lies on the wrist normal")
    x0 = d / norm[:, None]
    z0 = np.broadcast_to([0.0, 0.0, 1.0], x0.shape)
    y0 = np.cross(z0, x0)
    return np.stack([x0, y0, z0], axis=-1), origins


@dataclass(frozen=True, eq=False)
class HandGeometry:
    """The subject's hand: link lengths and chain base frames in W0 (conventions §3).

    ``link_lengths_mm (5, 3)``: [L_P, L_M, L_D] per chain, chain order thumb,
    index, middle, ring, little (marker-to-marker distances). ``base_R (5, 3, 3)``
    columns x0, y0, z0 in W0; ``base_T_mm (5, 3)`` the chain origins (THUMB_TM,
    MCPs) in W0. WRIST is W0's origin.
    """

    link_lengths_mm: np.ndarray
    base_R: np.ndarray
    base_T_mm: np.ndarray
    handedness: str = "right"

    def __post_init__(self) -> None:
        L = np.array(self.link_lengths_mm, dtype=float)
        R = np.array(self.base_R, dtype=float)
        T = np.array(self.base_T_mm, dtype=float)
        if L.shape != (5, 3) or R.shape != (5, 3, 3) or T.shape != (5, 3):
            raise ValueError(f"HandGeometry needs link_lengths_mm (5,3), base_R (5,3,3), base_T_mm (5,3); "
                             f"got {L.shape}, {R.shape}, {T.shape}")
        if self.handedness not in HANDEDNESS:
            raise CalibrationError(f"handedness: expected 'right' or 'left', got {self.handedness!r}")
        for arr in (L, R, T):
            arr.flags.writeable = False
        object.__setattr__(self, "link_lengths_mm", L)
        object.__setattr__(self, "base_R", R)
        object.__setattr__(self, "base_T_mm", T)

    @classmethod
    def from_points(cls, points_cam_mm: np.ndarray, handedness: str = "right"
                    ) -> tuple["HandGeometry", RigidTransform]:
        """Geometry and ``g_w0c`` from the 21 calibration points (camera frame, mm)."""
        p = np.asarray(points_cam_mm, dtype=float)
        g_w0c = w0_from_points(p)
        geometry = cls.from_points_w0(g_w0c.inverse().apply(p), handedness)
        return geometry, g_w0c

    @classmethod
    def from_points_w0(cls, points_w0_mm: np.ndarray, handedness: str = "right") -> "HandGeometry":
        """Geometry from the 21 calibration points already expressed in W0."""
        p = np.asarray(points_w0_mm, dtype=float)
        if p.shape != (N_MARKERS, 3):
            raise CalibrationError(f"marker points: expected shape (21, 3), got {p.shape}")
        missing = [i for i in range(N_MARKERS) if not np.all(np.isfinite(p[i]))]
        if missing:
            raise CalibrationError("marker points: no 3D position for " + ", ".join(MARKER_NAMES[i] for i in missing))
        chain_pts = p[np.array([CHAIN_MARKERS[c] for c in CHAIN_NAMES])]          # (5, 4, 3)
        lengths = np.linalg.norm(np.diff(chain_pts, axis=1), axis=-1)            # (5, 3)
        if np.any(lengths < _MIN_LENGTH_MM):
            c, k = np.argwhere(lengths < _MIN_LENGTH_MM)[0]
            raise CalibrationError(f"marker points: chain {CHAIN_NAMES[c]} has a zero-length link {k + 1}")
        base_R, base_T = base_frames_from_palm(p)
        return cls(lengths, base_R, base_T, handedness)

    def to_dict(self) -> dict[str, dict[str, list]]:
        """The calibration JSON ``"chains"`` block."""
        return {c: {"base_R": self.base_R[i].tolist(), "base_T_mm": self.base_T_mm[i].tolist(),
                    "link_lengths_mm": self.link_lengths_mm[i].tolist()}
                for i, c in enumerate(CHAIN_NAMES)}

    @classmethod
    def from_dict(cls, chains: Mapping[str, Any], handedness: str = "right") -> "HandGeometry":
        """Inverse of :meth:`to_dict`; raises :class:`CalibrationError` naming the bad field."""
        if not isinstance(chains, Mapping):
            raise CalibrationError("chains: expected an object with keys " + ", ".join(CHAIN_NAMES))
        L, R, T = [], [], []
        for c in CHAIN_NAMES:
            if c not in chains or not isinstance(chains[c], Mapping):
                raise CalibrationError(f"chains.{c}: missing")
            block = chains[c]
            for key in ("base_R", "base_T_mm", "link_lengths_mm"):
                if key not in block:
                    raise CalibrationError(f"chains.{c}.{key}: missing")
            R.append(_as_matrix3(block["base_R"], f"chains.{c}.base_R"))
            T.append(_as_vector(block["base_T_mm"], 3, f"chains.{c}.base_T_mm"))
            lengths = _as_vector(block["link_lengths_mm"], 3, f"chains.{c}.link_lengths_mm")
            if np.any(lengths <= 0):
                raise CalibrationError(f"chains.{c}.link_lengths_mm: lengths must be positive, got {lengths.tolist()}")
            L.append(lengths)
        return cls(np.array(L), np.array(R), np.array(T), handedness)

    def palm_points_w0(self) -> np.ndarray:
        """``(6, 3)`` WRIST, THUMB_TM, INDEX..LITTLE_MCP in W0 (fixed, the palm is rigid)."""
        return np.vstack([np.zeros((1, 3)), self.base_T_mm])

    def __repr__(self) -> str:
        return (f"HandGeometry(handedness={self.handedness!r}, "
                f"link_lengths_mm={np.round(self.link_lengths_mm, 2).tolist()})")


__all__ = ["base_frames_from_palm", "HANDEDNESS", "HandGeometry", "RigidTransform", "w0_from_points"]
