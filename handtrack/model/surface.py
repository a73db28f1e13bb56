"""The hand's skin as a union of capsules: signed distance, ray depth and free space (docs/surface-model.md).

A capsule ``k`` is the set of points within ``r_k`` of the segment ``[a_k, b_k]``. The model's points are
the markers on the dorsal skin (docs/conventions.md#hand-model), so each phalanx capsule runs ``r + lift`` palm-side of
the line through its two markers, offset along the marker discs' dorsal normals (a joint: the bisector of
its two segments; a chain base: 2:1 between its segment and the palm normal; a tip: its segment); the
distal capsule reaches ``fingertip_overhang_mm`` beyond the TIP marker. The palm is a fan of four capsules
WRIST → MCP of radius ``palm_half_thickness_mm``, a knuckle bar MCP → MCP and a thenar capsule THUMB_TM →
palm centre, each ``radius + lift`` below its markers along W0's Z (the palm normal).

    d(p) = min_k ( ‖p − c_k(p)‖ − r_k ),   c_k(p) = a_k + s_k (b_k − a_k),
    s_k = clip(((p − a_k)·(b_k − a_k)) / ‖b_k − a_k‖², 0, 1)
    ∇_p d = n = (p − c_k*) / ‖p − c_k*‖;  ∂d/∂a_k* = −(1 − s) n,  ∂d/∂b_k* = −s n

Free space (a pixel ray ``x(t) = t δ``, ``δ = ((u − cx)/fx, (v − cy)/fy, 1)`` so ``t`` is the depth Z,
sensor depth ``z_s``; capsule ``k`` occupies ``t ∈ [t_in_k, t_out_k]`` on the ray):

    e = ‖δ‖ · max_k max(0, min(t_out_k, z_s − τ) − t_in_k)

the length (mm) of ray inside the model and in front of what the sensor sees, less a noise margin τ.

Anthropometric fall-backs (breadths halved): finger joint breadths of adults, Greiner 1991, "Hand
anthropometry of U.S. Army personnel", NATICK/TR-92/011 (PIP breadth index ≈ 19 mm, little ≈ 16 mm;
DIP breadth ≈ 16-17 mm; thumb IP ≈ 21 mm; hand thickness at metacarpal III ≈ 26 mm, means of men and
women rounded); the capsules sit between joints, a little thinner than the joint breadths.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Mapping

import numpy as np

from drivers.base import Intrinsics
from handtrack.errors import CalibrationError
from handtrack.model.camera import backproject
from handtrack.model.conventions import (CHAIN_MARKERS, CHAIN_NAMES, MARKER_INDEX, N_MARKERS, SLICE_EULER, SLICE_T,
                                         SLICE_THETA)
from handtrack.model.geometry import HandGeometry, RigidTransform
from handtrack.model import kinematics as _kin
from handtrack.model.kinematics import TYPICAL_LINK_LENGTHS_MM
from handtrack.model.rotations import euler_zyx_to_matrix

__all__ = [
    "FALLBACK_PHALANX_RADII_MM", "FALLBACK_PALM_HALF_THICKNESS_MM", "MARKER_LIFT_MM", "N_PRIMITIVES",
    "PRIMITIVE_NAMES", "PRIMITIVE_CHAIN", "PRIMITIVE_SEGMENT", "HandCapsules", "SurfaceSizes",
    "SurfaceDistance", "FreeSpace", "capsules_in_camera", "capsules_in_w0", "fallback_sizes",
    "markers_and_normals_in_camera", "markers_normals_and_capsules_in_camera",
    "free_space_mm", "measure_surface_sizes", "model_depth_mm", "pixel_rays", "ray_capsule_intervals",
    "rays_near_capsules",
    "surface_distance_mm",
]

# Capsule radii (mm, a hand with the typical link lengths) per chain [proximal, middle, distal]
# (thumb: metacarpal TM→MCP, proximal, distal phalanx); see the module docstring for the source.
FALLBACK_PHALANX_RADII_MM = np.array([
    [11.0, 10.0, 9.0],
    [9.0, 8.0, 7.2],
    [9.2, 8.3, 7.4],
    [8.6, 7.8, 7.0],
    [7.8, 7.0, 6.4],
])
FALLBACK_PHALANX_RADII_MM.flags.writeable = False
FALLBACK_PALM_HALF_THICKNESS_MM = 13.0
FALLBACK_KNUCKLE_RADIUS_MM = 9.0
FALLBACK_THENAR_RADIUS_MM = 11.0
FALLBACK_FINGERTIP_OVERHANG_MM = 6.0
MARKER_LIFT_MM = 0.6                 # paper disc thickness: the skin is this far below a marker

_LONG = (1, 2, 3, 4)
PRIMITIVE_NAMES: tuple[str, ...] = (
    tuple(f"{c}_{s}" for c in CHAIN_NAMES for s in ("proximal", "middle", "distal"))
    + tuple(f"palm_{c}" for c in CHAIN_NAMES[1:])
    + ("knuckles_index_middle", "knuckles_middle_ring", "knuckles_ring_little", "thenar")
)
N_PRIMITIVES = len(PRIMITIVE_NAMES)                                  # 23
# chain index (0..4) of each primitive, −1 = palm; segment 0..2 along the chain, −1 = palm
PRIMITIVE_CHAIN = np.array([c for c in range(5) for _ in range(3)] + [-1] * 8)
PRIMITIVE_SEGMENT = np.array([s for _ in range(5) for s in range(3)] + [-1] * 8)
# DH frames (start, end, joint-axis frame) of the three segments of each chain (see chain_frames)
_SEG_LONG = ((0, 2, 1), (2, 3, 2), (3, 4, 3))
_SEG_THUMB = ((0, 2, 1), (2, 4, 3), (4, 5, 4))
_SEG = np.array([_SEG_THUMB] + [_SEG_LONG] * 4)                      # (5, 3, 3)
_EPS = 1e-9


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.maximum(np.sqrt(np.einsum("...i,...i->...", v, v)), _EPS)[..., None]


@dataclass(frozen=True, eq=False)
class SurfaceSizes:
    """Skin sizes of one subject (mm): ``phalanx_radius_mm (5, 3)`` per chain and segment, the palm's half
    thickness, knuckle and thenar radii, the fingertip overhang beyond the TIP marker; ``measured (5, 3)``
    which phalanx radii came from the calibration frame (the rest are fall-backs)."""

    phalanx_radius_mm: np.ndarray
    palm_half_thickness_mm: float
    knuckle_radius_mm: float
    thenar_radius_mm: float
    fingertip_overhang_mm: float
    measured: np.ndarray
    palm_measured: bool = False

    def __post_init__(self) -> None:
        r = np.array(self.phalanx_radius_mm, dtype=float)
        m = np.array(self.measured, dtype=bool)
        if r.shape != (5, 3) or m.shape != (5, 3) or not np.all(np.isfinite(r) & (r > 0)):
            raise CalibrationError(f"surface.phalanx_radius_mm: expected (5, 3) positive radii, got {r.tolist()}")
        for name in ("palm_half_thickness_mm", "knuckle_radius_mm", "thenar_radius_mm"):
            if not float(getattr(self, name)) > 0:
                raise CalibrationError(f"surface.{name}: must be positive, got {getattr(self, name)!r}")
        r.flags.writeable = False
        m.flags.writeable = False
        object.__setattr__(self, "phalanx_radius_mm", r)
        object.__setattr__(self, "measured", m)

    def radii_mm(self) -> np.ndarray:
        """``(23,)`` capsule radii in :data:`PRIMITIVE_NAMES` order."""
        return np.concatenate([self.phalanx_radius_mm.reshape(-1), np.full(4, self.palm_half_thickness_mm),
                               np.full(3, self.knuckle_radius_mm), [self.thenar_radius_mm]])

    def to_dict(self) -> dict[str, Any]:
        """The calibration JSON ``"surface"`` block (docs/surface-model.md)."""
        return {"phalanx_radius_mm": {c: self.phalanx_radius_mm[i].tolist() for i, c in enumerate(CHAIN_NAMES)},
                "phalanx_radius_measured": {c: self.measured[i].tolist() for i, c in enumerate(CHAIN_NAMES)},
                "palm_half_thickness_mm": float(self.palm_half_thickness_mm),
                "palm_measured": bool(self.palm_measured),
                "knuckle_radius_mm": float(self.knuckle_radius_mm),
                "thenar_radius_mm": float(self.thenar_radius_mm),
                "fingertip_overhang_mm": float(self.fingertip_overhang_mm)}

    @classmethod
    def from_dict(cls, block: Mapping[str, Any] | None, geometry: HandGeometry) -> "SurfaceSizes":
        """Inverse of :meth:`to_dict`; a missing block or field takes the fall-back of ``geometry``."""
        fb = fallback_sizes(geometry)
        if block is None:
            return fb
        if not isinstance(block, Mapping):
            raise CalibrationError("surface: expected an object")
        radii = np.array(fb.phalanx_radius_mm)
        measured = np.zeros((5, 3), bool)
        try:
            for i, c in enumerate(CHAIN_NAMES):
                if c in block.get("phalanx_radius_mm", {}):
                    radii[i] = np.asarray(block["phalanx_radius_mm"][c], dtype=float)
                    measured[i] = np.asarray(block.get("phalanx_radius_measured", {}).get(c, [True] * 3), bool)
            return cls(radii, float(block.get("palm_half_thickness_mm", fb.palm_half_thickness_mm)),
                       float(block.get("knuckle_radius_mm", fb.knuckle_radius_mm)),
                       float(block.get("thenar_radius_mm", fb.thenar_radius_mm)),
                       float(block.get("fingertip_overhang_mm", fb.fingertip_overhang_mm)), measured,
                       bool(block.get("palm_measured", False)))
        except (TypeError, ValueError, AttributeError) as exc:
            raise CalibrationError(f"surface: malformed block ({exc})") from None


def _hand_scale(geometry: HandGeometry) -> float:
    """Size of the hand relative to :data:`TYPICAL_LINK_LENGTHS_MM` (ratio of the summed long-finger links)."""
    return float(geometry.link_lengths_mm[1:].sum() / TYPICAL_LINK_LENGTHS_MM[1:].sum())


def fallback_sizes(geometry: HandGeometry) -> SurfaceSizes:
    """Anthropometric sizes scaled with the hand's link lengths (nothing measured)."""
    s = _hand_scale(geometry)
    return SurfaceSizes(FALLBACK_PHALANX_RADII_MM * s, FALLBACK_PALM_HALF_THICKNESS_MM * s,
                        FALLBACK_KNUCKLE_RADIUS_MM * s, FALLBACK_THENAR_RADIUS_MM * s,
                        FALLBACK_FINGERTIP_OVERHANG_MM * s, np.zeros((5, 3), bool))


@dataclass(frozen=True, eq=False)
class HandCapsules:
    """``a_mm, b_mm (K, 23, 3)`` segment ends for K states, ``radius_mm (23,)``, in one frame (W0 or camera)."""

    a_mm: np.ndarray
    b_mm: np.ndarray
    radius_mm: np.ndarray


# flat indices into the frame-major (K, 6 · 5, 3) frames of _frame_origins_axes (frame f of chain c is
# row 5 f + c): start, end and joint-axis frame of the 15 phalanx capsules (chain-major)
_SEG_FLAT = (_SEG * 5 + np.arange(5)[:, None, None]).reshape(15, 3)
_Z = np.array([0.0, 0.0, 1.0])
_ROT1, _ROT2 = np.array([1, 2, 0]), np.array([2, 0, 1])                # (u × v)_i = u_{i+1} v_{i+2} − u_{i+2} v_{i+1}


def _frame_origins_axes(geometry: HandGeometry, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Origins and z columns (joint axes) of all DH frames, ``(K, 6 · 5, 3)`` each, frame-major: the
    frames of :func:`handtrack.model.kinematics.chain_frames` without their x, y columns, by the
    recursion of ``kinematics._origins_flat`` (each frame's (x, y) columns as one complex vector;
    ``Rz(θ)``: ``w ← e^{−iθ} w``, ``Rx(±π/2)`` swaps y and z) that also keeps each frame's z."""
    tab = _kin._fk_tables(geometry)       # 16 µs: derived per call, no module-level cache
    n_rows = _kin._N_ROWS
    K = theta.shape[0]
    th = (theta @ _kin._THETA_MAP_ROWS).reshape(K, n_rows, 5, 1)
    e = np.exp(-1j * th)
    w = np.empty((K, 5, 3), dtype=complex)
    w[:] = tab.w0
    z = np.empty((K, 5, 3))
    z[:] = tab.z0
    p = np.empty((K, n_rows + 1, 5, 3))
    zf = np.empty((K, n_rows + 1, 5, 3))
    p[:, 0] = tab.base_T_mm
    zf[:, 0] = z
    for r in range(n_rows):
        c = _kin._ROW_CHAINS[r]            # pad rows (θ = 0, a = 0) leave w and p as they are
        if c != _kin._ALL_CHAINS or not tab.has_a[r]:
            p[:, r + 1] = p[:, r]
        wc = w[:, c]
        np.multiply(e[:, r, c], wc, out=wc)
        if tab.has_a[r]:
            np.add(p[:, r, c], tab.a_rows[r, c] * wc.real, out=p[:, r + 1, c])
        if r < n_rows - 1:
            neg, pos = _kin._ALPHA_ROWS[r]
            if neg is not None:
                _kin._swap_yz(w, z, neg, -1)
            if pos is not None:
                _kin._swap_yz(w, z, pos, +1)
        zf[:, r + 1] = z
    return p.reshape(K, -1, 3), zf.reshape(K, -1, 3)


def _palm_capsules(geometry: HandGeometry, sizes: SurfaceSizes) -> tuple[np.ndarray, np.ndarray]:
    """``a, b (8, 3)`` of the palm fan, knuckle bars and thenar in W0: they hang on the chain bases only,
    no joint moves them."""
    base = np.asarray(geometry.base_T_mm, dtype=float)
    mcp, tm = base[1:], base[0]                                        # long-finger MCPs, THUMB_TM
    h, kr, tr = sizes.palm_half_thickness_mm, sizes.knuckle_radius_mm, sizes.thenar_radius_mm
    centre = 0.55 * (mcp[0] + mcp[1]) / 2.0
    a = np.concatenate([np.broadcast_to(-(h + MARKER_LIFT_MM) * _Z, (4, 3)), mcp[:-1] - (kr + MARKER_LIFT_MM) * _Z,
                        (tm - (tr + MARKER_LIFT_MM) * _Z)[None]])
    b = np.concatenate([mcp - (h + MARKER_LIFT_MM) * _Z, mcp[1:] - (kr + MARKER_LIFT_MM) * _Z,
                        (centre - (tr + MARKER_LIFT_MM) * _Z)[None]])
    return a, b


def _segments_and_marker_normals(pf: np.ndarray, zf: np.ndarray
                                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """From the frame origins and axes of :func:`_frame_origins_axes`: each phalanx's ``start``, ``end``,
    unit ``direction`` (K, 5, 3, 3) and the unit dorsal disc normals ``n_at`` (K, 5, 4, 3) at the 4
    markers of each chain — the base 2:1 between its first segment's dorsal normal and the palm normal
    (W0's Z), a joint the bisector of its two segments, the tip its last segment."""
    K = len(pf)
    start = pf[:, _SEG_FLAT[:, 0]].reshape(K, 5, 3, 3)
    end = pf[:, _SEG_FLAT[:, 1]].reshape(K, 5, 3, 3)
    axis = zf[:, _SEG_FLAT[:, 2]].reshape(K, 5, 3, 3)
    direction = _unit(end - start)
    # −(axis × direction) (K, 5, 3, 3), its components by index rotation (np.cross costs more here)
    cross = direction[..., _ROT1] * axis[..., _ROT2]
    cross -= direction[..., _ROT2] * axis[..., _ROT1]
    dorsal = _unit(cross)
    n_at = np.empty((K, 5, 4, 3))
    np.add(dorsal[:, :, 0], 2.0 * _Z, out=n_at[:, :, 0])
    np.add(dorsal[:, :, :-1], dorsal[:, :, 1:], out=n_at[:, :, 1:3])
    n_at[:, :, :3] = _unit(n_at[:, :, :3])
    n_at[:, :, 3] = dorsal[:, :, 2]
    return start, end, direction, n_at


def _capsule_ends(geometry: HandGeometry, sizes: SurfaceSizes, start: np.ndarray, end: np.ndarray,
                  direction: np.ndarray, n_at: np.ndarray) -> np.ndarray:
    """``(K, 2, 23, 3)``: the capsules' ends a (``[:, 0]``) and b (``[:, 1]``) in W0, the phalanx axes
    ``radius + lift`` below the markers along their normals (:func:`_segments_and_marker_normals`)."""
    K = len(start)
    off = (sizes.phalanx_radius_mm + MARKER_LIFT_MM)[None, ..., None]
    ends = np.empty((K, 2, 23, 3))
    A = ends[:, 0, :15].reshape(K, 5, 3, 3)                            # views into ends
    B = ends[:, 1, :15].reshape(K, 5, 3, 3)
    np.subtract(start, off * n_at[:, :, :3], out=A)
    np.subtract(end, off * n_at[:, :, 1:], out=B)
    B[:, :, 2] += sizes.fingertip_overhang_mm * direction[:, :, 2]
    ends[:, 0, 15:], ends[:, 1, 15:] = _palm_capsules(geometry, sizes)
    return ends


def _capsule_ends_w0(geometry: HandGeometry, sizes: SurfaceSizes, theta: np.ndarray) -> np.ndarray:
    """``(K, 2, 23, 3)``: the capsules' ends a (``[:, 0]``) and b (``[:, 1]``) in W0 for ``theta (K, 17)``."""
    return _capsule_ends(geometry, sizes, *_segments_and_marker_normals(*_frame_origins_axes(geometry, theta)))


# DH frame of each chain's 4 markers (base, two joints, tip): thumb 0, 2, 4, 5; long fingers 0, 2, 3, 4
_MARKER_FRAME = np.array([[0, 2, 4, 5]] + [[0, 2, 3, 4]] * 4)
_MARKER_FLAT = _MARKER_FRAME * 5 + np.arange(5)[:, None]                 # into the frame-major origins
_CHAIN_MARKER_IDX = np.array([CHAIN_MARKERS[c] for c in CHAIN_NAMES])   # (5, 4) marker indices


def _markers_w0(pf: np.ndarray, n_at: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Marker positions and unit disc normals ``(K, 21, 3)`` in W0 (WRIST at the origin, normal Z)."""
    K = len(pf)
    pos = np.zeros((K, N_MARKERS, 3))
    nrm = np.zeros((K, N_MARKERS, 3))
    nrm[:, MARKER_INDEX["WRIST"]] = _Z
    pos[:, _CHAIN_MARKER_IDX] = pf[:, _MARKER_FLAT]
    nrm[:, _CHAIN_MARKER_IDX] = n_at
    return pos, nrm


def _w0_to_camera(g_w0c: RigidTransform, T_mm: np.ndarray, euler_rad: np.ndarray, K: int
                  ) -> tuple[np.ndarray, np.ndarray]:
    """``(M (K, 3, 3), t (K, 3))`` of ``x ↦ R_w0c (R(euler) x + T) + T_w0c`` (as
    :func:`handtrack.model.kinematics.markers_in_camera`) for K states."""
    T = np.broadcast_to(np.asarray(T_mm, dtype=float).reshape(-1, 3), (K, 3))
    e = np.broadcast_to(np.asarray(euler_rad, dtype=float).reshape(-1, 3), (K, 3))
    return g_w0c.R[None] @ euler_zyx_to_matrix(np.ascontiguousarray(e)), T @ g_w0c.R.T + g_w0c.T_mm


def _capsules_to_camera(ends: np.ndarray, sizes: SurfaceSizes, M: np.ndarray, t: np.ndarray) -> HandCapsules:
    K = ends.shape[0]
    moved = ends.reshape(K, 46, 3) @ M.transpose(0, 2, 1)               # both ends of all capsules at once
    moved += t[:, None, :]
    moved = moved.reshape(K, 2, 23, 3)
    return HandCapsules(moved[:, 0], moved[:, 1], sizes.radii_mm())


def capsules_in_w0(geometry: HandGeometry, sizes: SurfaceSizes, theta_rad: np.ndarray) -> HandCapsules:
    """The 23 capsules in W0 with ``g = identity`` for joint angles ``theta_rad (K, 17)`` (or ``(17,)``)."""
    ends = _capsule_ends_w0(geometry, sizes, np.atleast_2d(np.asarray(theta_rad, dtype=float)))
    return HandCapsules(ends[:, 0], ends[:, 1], sizes.radii_mm())


def capsules_in_camera(geometry: HandGeometry, sizes: SurfaceSizes, g_w0c: RigidTransform,
                       theta_rad: np.ndarray, T_mm: np.ndarray, euler_rad: np.ndarray) -> HandCapsules:
    """The capsules at states ``(Θ (K, 17), T (K, 3), euler (K, 3))``: ``R_w0c (R(euler) x + T) + T_w0c``,
    the transform of :func:`handtrack.model.kinematics.markers_in_camera` (both ends of all capsules
    in one (K, 46, 3) product)."""
    ends = _capsule_ends_w0(geometry, sizes, np.atleast_2d(np.asarray(theta_rad, dtype=float)))
    return _capsules_to_camera(ends, sizes, *_w0_to_camera(g_w0c, T_mm, euler_rad, ends.shape[0]))


def markers_and_normals_in_camera(geometry: HandGeometry, g_w0c: RigidTransform, X: np.ndarray
                                  ) -> tuple[np.ndarray, np.ndarray]:
    """Marker positions and unit dorsal disc normals ``(K, 21, 3)`` in the camera frame of states
    ``X (K, 26)``: the normals the capsules are offset along (:func:`_segments_and_marker_normals`)."""
    pos, nrm, _ = _markers_and_capsules(geometry, None, g_w0c, X)
    return pos, nrm


def markers_normals_and_capsules_in_camera(geometry: HandGeometry, sizes: SurfaceSizes, g_w0c: RigidTransform,
                                           X: np.ndarray) -> tuple[np.ndarray, np.ndarray, HandCapsules]:
    """:func:`markers_and_normals_in_camera` and :func:`capsules_in_camera` of states ``X (K, 26)`` from
    one forward kinematics."""
    return _markers_and_capsules(geometry, sizes, g_w0c, X)


def _markers_and_capsules(geometry: HandGeometry, sizes: SurfaceSizes | None, g_w0c: RigidTransform,
                          X: np.ndarray) -> tuple[np.ndarray, np.ndarray, HandCapsules | None]:
    X = np.atleast_2d(np.asarray(X, dtype=float))
    pf, zf = _frame_origins_axes(geometry, X[:, SLICE_THETA])
    start, end, direction, n_at = _segments_and_marker_normals(pf, zf)
    pos, nrm = _markers_w0(pf, n_at)
    M, t = _w0_to_camera(g_w0c, X[:, SLICE_T], X[:, SLICE_EULER], len(X))
    caps = None if sizes is None else _capsules_to_camera(_capsule_ends(geometry, sizes, start, end, direction, n_at),
                                                          sizes, M, t)
    return pos @ M.transpose(0, 2, 1) + t[:, None, :], nrm @ M.transpose(0, 2, 1), caps


@dataclass(frozen=True, eq=False)
class SurfaceDistance:
    """Per state and point: ``distance_mm (K, P)`` signed (< 0 inside), ``primitive (K, P)`` the nearest
    capsule, ``normal (K, P, 3)`` = ∇_p d (unit; 0 on a capsule axis), ``s (K, P)`` the segment parameter
    of the closest axis point (∂d/∂a = −(1 − s) n, ∂d/∂b = −s n for the nearest capsule)."""

    distance_mm: np.ndarray
    primitive: np.ndarray
    normal: np.ndarray
    s: np.ndarray


def _changed_pairs(capsules: HandCapsules) -> tuple[np.ndarray, np.ndarray] | None:
    """``(k, n)`` of the capsules of states 1 … K−1 that differ (bitwise) from state 0's, or None when
    there is one state or most capsules differ. The finite-difference states of a Gauss–Newton step
    move one joint each: only the capsules of its chain change (3 of 23), the rest are state 0's to
    the bit, so their distances and ray intervals are state 0's (a NaN end counts as changed)."""
    a, b = capsules.a_mm, capsules.b_mm
    K, n = a.shape[:2]
    if K < 2:
        return None
    changed = ~(np.all(a[1:] == a[:1], axis=2) & np.all(b[1:] == b[:1], axis=2))      # (K − 1, n)
    if 2 * np.count_nonzero(changed) > changed.size:
        return None
    kk, nn = np.nonzero(changed)
    return kk + 1, nn


def _expand(values: np.ndarray, K: int, n: int, kk: np.ndarray, nn: np.ndarray) -> np.ndarray:
    """``(K, P, n)`` from the values ``(P, n + C)`` of state 0's n capsules then the C changed pairs
    ``(kk, nn)``: state 0's everywhere, the changed pairs' where they differ."""
    out = np.empty((K,) + values.shape[:1] + (n,))
    out[:] = values[None, :, :n]
    out[kk, :, nn] = values[:, n:].T
    return out


_CHAIN_CAPSULES = np.arange(15).reshape(5, 3)                        # the phalanx capsules of each chain
_OTHER_CHAIN = ~np.eye(5, dtype=bool)


@dataclass(frozen=True, eq=False)
class _Batch:
    """What to evaluate for K states and how to reduce it (:func:`_capsule_list`): capsules ``a, b
    (…, m, 3)``, ``r (m,)``; ``pairs`` the changed pairs (None: all K × 23 capsules are listed);
    ``chain (K,)`` the one finger chain each state changes, ``lcols (K, 3)`` the list columns of its
    three capsules (None when some state changes the palm or two chains)."""

    a: np.ndarray
    b: np.ndarray
    r: np.ndarray
    K: int
    n: int
    pairs: tuple[np.ndarray, np.ndarray] | None = None
    chain: np.ndarray | None = None
    lcols: np.ndarray | None = None

    def expand(self, v: np.ndarray) -> np.ndarray:
        """Values ``(…, P, m)`` of the list → ``(K, P, n)`` per state and capsule."""
        return v if self.pairs is None else _expand(v, self.K, self.n, *self.pairs)

    def argmin(self, v: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Per state and point the least value over the state's capsules, ``(K, P)`` each: the value,
        the capsule and its column in ``v`` (for :meth:`pick`). With one changed chain per state the
        (K, P, n) array is never formed: state 0's best capsule outside each chain (5 candidates per
        point) against each state's own chain (3 list columns)."""
        if self.chain is None:
            full = self.expand(v)
            cap = np.argmin(full, axis=2)
            return np.take_along_axis(full, cap[..., None], axis=2)[..., 0], cap, cap
        P, n, K = v.shape[0], self.n, self.K
        ch = v[:, :15].reshape(P, 5, 3)
        ch_arg = ch.argmin(axis=2)                                         # (P, 5)
        ch_min = np.take_along_axis(ch, ch_arg[..., None], axis=2)[..., 0]
        palm_cap = v[:, 15:n].argmin(axis=1) + 15
        palm_min = v[np.arange(P), palm_cap]
        # state 0's best capsule outside chain c: over the other chains (lower indices first) and the palm
        others = np.where(_OTHER_CHAIN, ch_min[:, None, :], np.inf)       # (P, c, other chain)
        oc = others.argmin(axis=2)
        o_min = np.take_along_axis(others, oc[..., None], axis=2)[..., 0]
        o_cap = 3 * oc + np.take_along_axis(ch_arg, oc, axis=1)
        out_min = np.minimum(o_min, palm_min[:, None])[:, self.chain]      # (P, K)
        out_cap = np.where(o_min <= palm_min[:, None], o_cap, palm_cap[:, None])[:, self.chain]
        own = v[:, self.lcols]                                              # (P, K, 3)
        own_arg = own.argmin(axis=2)
        own_min = np.take_along_axis(own, own_arg[..., None], axis=2)[..., 0]
        ks = np.arange(K)[None, :]
        take_own = own_min <= out_min
        val = np.where(take_own, own_min, out_min)
        cap = np.where(take_own, _CHAIN_CAPSULES[self.chain][ks, own_arg], out_cap)
        col = np.where(take_own, self.lcols[ks, own_arg], out_cap)
        return val.T, cap.T, col.T

    def pick(self, v: np.ndarray, col: np.ndarray) -> np.ndarray:
        """``(K, P)``: the values ``v`` (list layout) at the columns ``col`` of :meth:`argmin`."""
        K, P = col.shape
        if self.chain is None:
            return self.expand(v)[np.arange(K)[:, None], np.arange(P)[None, :], col]
        return v[np.arange(P)[None, :], col]


def _capsule_list(capsules: HandCapsules) -> _Batch:
    """The capsules to evaluate for K states: with a finite-difference batch (:func:`_changed_pairs`)
    state 0's 23 capsules then the changed pairs, otherwise all ``(K, 23)`` capsules."""
    a, b, r = capsules.a_mm, capsules.b_mm, capsules.radius_mm
    K, n = a.shape[:2]
    pairs = _changed_pairs(capsules)
    if pairs is None:
        return _Batch(a, b, r, K, n)
    kk, nn = pairs
    listed = _Batch(np.concatenate([a[0], a[kk, nn]]), np.concatenate([b[0], b[kk, nn]]),
                    np.concatenate([r, r[nn]]), K, n, pairs)
    chain = np.zeros(K, dtype=int)
    chain[kk] = PRIMITIVE_CHAIN[nn]
    if n != N_PRIMITIVES or np.any(PRIMITIVE_CHAIN[nn] < 0) or np.any(chain[kk] != PRIMITIVE_CHAIN[nn]):
        return listed                                   # the palm or two chains in one state: expand
    lcols = _CHAIN_CAPSULES[chain].copy()
    lcols[kk, PRIMITIVE_SEGMENT[nn]] = n + np.arange(len(kk))
    return _Batch(listed.a, listed.b, listed.r, K, n, pairs, chain, lcols)


def _point_segment(P: np.ndarray, a: np.ndarray, b: np.ndarray, r: np.ndarray
                   ) -> tuple[np.ndarray, np.ndarray]:
    """Signed distances ``‖p − a − s (b − a)‖ − r`` and segment parameters s of points ``P (..., P, 3)``
    to capsules ``a, b (..., m, 3)``, ``r (m,)`` → ``(..., P, m)`` each, from dot products (no
    (…, P, m, 3) array): ``‖p − a − s ab‖² = ‖p − a‖² − 2 s (p − a)·ab + s² ‖ab‖²``."""
    ab = b - a
    L2 = np.maximum(np.einsum("...ni,...ni->...n", ab, ab), _EPS)[..., None, :]
    pa = P @ np.swapaxes(a, -1, -2)                                    # p·a (..., P, m)
    pab = P @ np.swapaxes(ab, -1, -2)
    pab -= np.einsum("...ni,...ni->...n", a, ab)[..., None, :]          # (p − a)·ab
    s = np.clip(pab / L2, 0.0, 1.0)
    d2 = np.einsum("...pi,...pi->...p", P, P)[..., None] - 2.0 * pa
    d2 += np.einsum("...ni,...ni->...n", a, a)[..., None, :]
    d2 += s * (s * L2 - 2.0 * pab)
    sd = np.sqrt(np.maximum(d2, 0.0))
    sd -= r
    return sd, s


def surface_distance_mm(points_mm: np.ndarray, capsules: HandCapsules) -> SurfaceDistance:
    """Signed distance of ``points_mm`` ((P, 3) shared by all states, or (K, P, 3)) to the union of capsules.

    All K × P × 23 point–axis distances from dot products (no (K, P, 23, 3) array); with shared points
    only state 0's capsules and the capsules of later states that differ from them are evaluated
    (:func:`_changed_pairs`: a finite-difference batch costs about one state plus 3 capsules per state)."""
    a, b, r = capsules.a_mm, capsules.b_mm, capsules.radius_mm
    K, n = a.shape[:2]
    P = np.asarray(points_mm, dtype=float)
    batch = _capsule_list(capsules) if P.ndim == 2 else _Batch(a, b, r, K, n)
    sd, s = _point_segment(np.broadcast_to(P, (K,) + P.shape[-2:]) if batch.a.ndim == 3 and P.ndim == 2 else P,
                           batch.a, batch.b, batch.r)
    P = np.broadcast_to(P, (K,) + P.shape[-2:])
    sd_k, k, col = batch.argmin(sd)                                    # (K, P)
    s_k = batch.pick(s, col)
    kk = np.arange(K)[:, None]
    a_k = a[kk, k]                                                     # (K, P, 3)
    diff = P - a_k
    diff -= s_k[..., None] * (b[kk, k] - a_k)
    norm = _norm(diff)[..., None]
    normal = np.where(norm > _EPS, diff / np.maximum(norm, _EPS), 0.0)
    return SurfaceDistance(sd_k, k, normal, s_k)


def pixel_rays(pixels_uv: np.ndarray, intrinsics: Intrinsics) -> np.ndarray:
    """``δ = ((u − cx)/fx, (v − cy)/fy, 1)`` (P, 3): the point of depth Z on pixel (u, v) is ``Z δ``."""
    return backproject(pixels_uv, np.ones(len(np.asarray(pixels_uv).reshape(-1, 2))), intrinsics)


def _norm(v: np.ndarray) -> np.ndarray:
    """‖v‖ over the last axis (one einsum, none of np.linalg.norm's checks)."""
    return np.sqrt(np.einsum("...i,...i->...", v, v))


def _pair_intervals(dd: np.ndarray, da: np.ndarray, db: np.ndarray, du: np.ndarray, aa: np.ndarray,
                    bb: np.ndarray, au: np.ndarray, L: np.ndarray, r2: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(t_in, t_out) (M,)`` of M ray–capsule pairs from their dot products (ray δ, ends a, b, unit axis
    u, length L, radius² r²): the capsule is the union of its two end spheres and the finite cylinder,
    three quadratics solved at once; t_in > t_out = a miss."""
    # rows: sphere at a, sphere at b, infinite cylinder |(t δ − a)⊥|² = r²
    A = np.stack([dd, dd, dd - du * du])
    B = np.stack([-2.0 * da, -2.0 * db, 2.0 * (du * au - da)])
    C = np.stack([aa - r2, bb - r2, aa - au * au - r2])
    disc = B * B - 4.0 * A * C
    ok = disc >= 0.0
    sq = np.sqrt(np.where(ok, disc, 0.0))
    A2 = 2.0 * np.maximum(A, _EPS)
    lo = np.where(ok, (-B - sq) / A2, np.inf)
    hi = np.where(ok, (-B + sq) / A2, -np.inf)
    # the cylinder clipped to the slab 0 ≤ s(t) = t (δ·u) − a·u ≤ L
    parallel = np.abs(du) < _EPS
    du_safe = np.where(parallel, 1.0, du)
    s0, s1 = au / du_safe, (au + L) / du_safe
    np.maximum(lo[2], np.where(parallel, -np.inf, np.minimum(s0, s1)), out=lo[2])
    np.minimum(hi[2], np.where(parallel, np.inf, np.maximum(s0, s1)), out=hi[2])
    miss = lo > hi
    return np.where(miss, np.inf, lo).min(axis=0), np.where(miss, -np.inf, hi).max(axis=0)


def _ray_intervals(d: np.ndarray, a: np.ndarray, b: np.ndarray, r: np.ndarray,
                   max_depth: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """``t_in, t_out (..., P, m)`` of rays ``d (P, 3)`` and capsules ``a, b (..., m, 3)``, ``r (m,)``;
    the quadratics are solved only for the pairs whose ray passes within the capsule's bounding sphere
    (centre c = (a + b)/2, radius R = ‖b − a‖/2 + r), from ray–end dot products taken as matrix
    products. ``max_depth (P,)``: pairs whose bounding sphere starts at or beyond it on the ray
    (``t_in ≥ (δ·c − ‖δ‖ R)/‖δ‖² ≥ max_depth``) are reported as misses too (the caller needs only the
    part of each ray in front of that depth)."""
    ab = b - a
    length = _norm(ab)                                                   # (..., m)
    L = np.maximum(length, _EPS)
    u = ab / L[..., None]
    m = a.shape[-2]
    abu = np.concatenate([a, b, u], axis=-2)                             # (..., 3m, 3)
    proj = abu @ d.T                                                     # δ·a, δ·b, δ·u (..., 3m, P)
    da, db, du = proj[..., :m, :], proj[..., m:2 * m, :], proj[..., 2 * m:, :]
    sq = np.einsum("...ni,...ni->...n", abu[..., :2 * m, :], abu[..., :2 * m, :])
    aa, bb = sq[..., :m], sq[..., m:]
    au = np.einsum("...ni,...ni->...n", a, u)
    dd = np.einsum("pi,pi->p", d, d)
    # bounding sphere (centre c = (a + b)/2, radius R = ‖b − a‖/2 + r): ‖c‖² − (δ·c)²/‖δ‖² ≤ R²,
    # ‖c‖² = (‖a‖² + ‖b‖² + 2 a·b)/4 = (‖a‖² + ‖b‖²)/2 − ‖b − a‖²/4
    dc = 0.5 * (da + db)
    R = 0.5 * length + r
    cc = 0.5 * (aa + bb) - 0.25 * length * length
    near = (cc - R * R)[..., :, None] * dd <= dc * dc                    # (..., m, P)
    if max_depth is not None:
        near &= dc - np.sqrt(dd) * R[..., :, None] < max_depth * dd
    idx = np.nonzero(near)
    cap, ray = idx[:-1], idx[-1]
    t_in = np.full(near.shape, np.inf)
    t_out = np.full(near.shape, -np.inf)
    t_in[idx], t_out[idx] = _pair_intervals(dd[ray], da[idx], db[idx], du[idx], aa[cap], bb[cap], au[cap],
                                            L[cap], (r * r)[idx[-2]])
    return np.swapaxes(t_in, -1, -2), np.swapaxes(t_out, -1, -2)


def rays_near_capsules(rays: np.ndarray, capsules: HandCapsules, gate_mm: float) -> np.ndarray:
    """``(P,) bool``: the ray ``t δ`` (``rays (P, 3)``) passes within ``gate_mm`` of the skin of a capsule
    of state 0, tested at the depth ``e_z`` of each capsule's ends and centre ``e``:
    ``‖δ e_z − e‖ − r < gate``, with ``‖δ e_z − e‖² = e_z² ‖δ‖² − 2 e_z δ·e + ‖e‖²`` from one matrix
    product (``(P, 3 · 23)``, no (P, 23, 3) array)."""
    d = np.asarray(rays, dtype=float)
    a, b = capsules.a_mm[0], capsules.b_mm[0]
    ends = np.concatenate([a, b, 0.5 * (a + b)])                          # (3n, 3)
    z = ends[:, 2]
    reach = np.tile(capsules.radius_mm, 3) + gate_mm                      # skin + gate
    d2 = np.einsum("pi,pi->p", d, d)[:, None] * (z * z)
    d2 -= (d @ (2.0 * z[:, None] * ends).T)
    d2 += np.einsum("ni,ni->n", ends, ends)
    return np.any((d2 < reach * reach) & (reach > 0), axis=1)


def ray_capsule_intervals(rays: np.ndarray, capsules: HandCapsules) -> tuple[np.ndarray, np.ndarray]:
    """``t_in, t_out (K, P, 23)``: where rays ``t δ`` (``rays (P, 3)``, origin 0) are inside each capsule
    (``t_in > t_out`` = a miss). A capsule is convex, the union of the finite cylinder and its two end
    spheres, so its interval is [min of the parts' entries, max of their exits]. Only the ray–capsule
    pairs whose ray passes within the capsule's bounding sphere (centre (a + b)/2, radius ‖b − a‖/2 + r)
    solve the quadratics, and of states 1 … K−1 only the capsules that differ from state 0's
    (:func:`_changed_pairs`)."""
    batch = _capsule_list(capsules)
    t_in, t_out = _ray_intervals(np.asarray(rays, dtype=float), batch.a, batch.b, batch.r)
    return batch.expand(t_in), batch.expand(t_out)


def model_depth_mm(pixels_uv: np.ndarray, intrinsics: Intrinsics, capsules: HandCapsules
                   ) -> tuple[np.ndarray, np.ndarray]:
    """Depth Z (K, P) mm of the model's first surface on each pixel (inf = no skin there) and the
    capsule hit (K, P) (−1 = none): a rendered depth image of the model at those pixels."""
    batch = _capsule_list(capsules)
    t_in, t_out = _ray_intervals(pixel_rays(pixels_uv, intrinsics), batch.a, batch.b, batch.r)
    z, k, _ = batch.argmin(np.where((t_in <= t_out) & (t_out > 0.0), np.maximum(t_in, 0.0), np.inf))
    return z, np.where(np.isfinite(z), k, -1)


@dataclass(frozen=True, eq=False)
class FreeSpace:
    """``residual_mm (K, P)`` ≥ 0 the free-space violation per pixel, ``primitive (K, P)`` the capsule
    that violates most (−1 = none)."""

    residual_mm: np.ndarray
    primitive: np.ndarray


def free_space_mm(pixels_uv: np.ndarray, sensor_depth_mm: np.ndarray, intrinsics: Intrinsics,
                  capsules: HandCapsules, *, margin_mm: float = 10.0) -> FreeSpace:
    """``e = ‖δ‖ max_k max(0, min(t_out_k, z_s − τ) − t_in_k)`` per pixel (τ = ``margin_mm``).

    ``sensor_depth_mm (P,)``: the sensor's depth on each pixel (0 = no reading: no evidence, e = 0).
    Zero where the sensor sees the model's surface (z_s = t_in) or something in front of it; the chord
    of the ray through the model where the sensor sees clearly behind it (the table under a finger)."""
    rays = pixel_rays(pixels_uv, intrinsics)
    batch = _capsule_list(capsules)
    zs = np.asarray(sensor_depth_mm, dtype=float).reshape(-1, 1)
    # only the ray in front of z_s − τ counts: capsules that start behind it (or rays without a reading)
    # give 0, their quadratics are skipped
    t_in, t_out = _ray_intervals(rays, batch.a, batch.b, batch.r,
                                 max_depth=np.where(zs[:, 0] > 0, zs[:, 0] - margin_mm, -np.inf))
    inside = np.minimum(t_out, zs - margin_mm) - np.maximum(t_in, 0.0)
    # the largest chord: the least of its negative
    neg, k, _ = batch.argmin(np.where((zs > 0) & (t_in <= t_out), np.minimum(-inside, 0.0), 0.0))
    e = -neg * _norm(rays)[None]
    return FreeSpace(e, np.where(e > 0, k, -1))


# ---- sizes from the calibration frame ------------------------------------------------------------
_PROFILE_FRACTIONS = (0.3, 0.5, 0.7)     # cross-sections along each phalanx (0 = proximal marker)
_PROFILE_STEP_PX = 0.5
_RATIO_BOUNDS = (0.6, 1.6)               # a measured size must lie within these × its fall-back


def _depth_along(depth_mm: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Depth (mm, float; 0 = none) at the nearest pixels of ``uv (..., 2)`` (0 outside the image)."""
    H, W = depth_mm.shape
    c = np.rint(uv).astype(np.int64)
    inside = (c[..., 0] >= 0) & (c[..., 0] < W) & (c[..., 1] >= 0) & (c[..., 1] < H)
    z = depth_mm[np.clip(c[..., 1], 0, H - 1), np.clip(c[..., 0], 0, W - 1)].astype(float)
    return np.where(inside, z, 0.0)


def _profile_width_mm(depth_mm: np.ndarray, centre_uv: np.ndarray, across: np.ndarray, radius_mm: float,
                      intrinsics: Intrinsics) -> float:
    """Width (mm) of the depth silhouette through ``centre_uv`` along unit ``across``, NaN if unclear.

    Each sample is the nearest valid reading of three lines 1 px apart along the bone. Foreground:
    the run of samples around the centre nearer than halfway between the centre's depth
    (the dorsal skin) and the background (90th percentile of the profile); the run must end on both sides
    within 1.8 fall-back radii (else a neighbouring finger or the palm touches it)."""
    f = 0.5 * (intrinsics.fx + intrinsics.fy)
    z0 = _depth_along(depth_mm, centre_uv[None])[0]
    if z0 <= 0:
        return float("nan")
    half_px = 2.5 * radius_mm * f / z0
    x = np.arange(-half_px, half_px + _PROFILE_STEP_PX, _PROFILE_STEP_PX)
    along = np.array([-across[1], across[0]])
    lines = _depth_along(depth_mm, centre_uv[None, None] + x[None, :, None] * across
                         + np.array([-1.0, 0.0, 1.0])[:, None, None] * along)          # (3, n)
    # nearest valid reading of three parallel lines 1 px apart: an edge pixel without a reading
    # (the sensor drops about half of them) rarely loses all three
    z = np.where(lines > 0, lines, np.inf).min(axis=0)
    z = np.where(np.isfinite(z), z, 0.0)
    centre = np.abs(x) <= 1.5
    if not np.any(z[centre] > 0) or np.count_nonzero(z > 0) < len(z) // 2:
        return float("nan")
    z_top = float(np.median(z[centre & (z > 0)]))
    z_bg = float(np.percentile(z[z > 0], 90))
    if z_bg - z_top < radius_mm:
        return float("nan")
    fg = (z > 0) & (z < z_top + 0.5 * (z_bg - z_top))
    mid = len(x) // 2
    right = mid + np.argmin(fg[mid:]) if not fg[mid:].all() else None
    left = mid - np.argmin(fg[mid::-1]) if not fg[mid::-1].all() else None
    if right is None or left is None or not fg[mid]:
        return float("nan")
    width_px = (right - left - 1) * _PROFILE_STEP_PX
    if width_px * (z_top + radius_mm) / f > 3.6 * radius_mm:
        return float("nan")
    return width_px * (z_top + radius_mm) / f


def _table_plane(depth_mm: np.ndarray, box: tuple[int, int, int, int], intrinsics: Intrinsics
                 ) -> tuple[np.ndarray, float] | None:
    """Plane ``n·x = c`` (unit n towards the camera) of the farthest surface in pixel ``box``
    (u0, v0, u1, v1): least squares ``Z = α + β X + γ Y`` on the far 40 %, then on the points no more
    than 8 mm in front of the fit (four rounds). None when too few readings."""
    u0, v0, u1, v1 = box
    sub = depth_mm[v0:v1:2, u0:u1:2].astype(float)
    vv, uu = np.mgrid[v0:v1:2, u0:u1:2]
    ok = sub > 0
    if np.count_nonzero(ok) < 200:
        return None
    pts = backproject(np.column_stack([uu[ok], vv[ok]]), sub[ok], intrinsics)
    keep = pts[:, 2] >= np.percentile(pts[:, 2], 60)
    for _ in range(4):
        A = np.column_stack([np.ones(np.count_nonzero(keep)), pts[keep, 0], pts[keep, 1]])
        coef = np.linalg.lstsq(A, pts[keep, 2], rcond=None)[0]
        fit = coef[0] + coef[1] * pts[:, 0] + coef[2] * pts[:, 1]
        keep = pts[:, 2] >= fit - 8.0
    n = np.array([coef[1], coef[2], -1.0])
    n /= np.linalg.norm(n)                   # Z − βX − γY = α  ⇔  n·x = −α/‖·‖, n towards the camera
    return n, float(-coef[0] / np.linalg.norm([coef[1], coef[2], -1.0]))


def _measure_palm_half_mm(depth_mm: np.ndarray, pixels: np.ndarray, intrinsics: Intrinsics) -> float:
    """Half the distance from the dorsal palm (between WRIST and MIDDLE_MCP) to the table plane; NaN if
    unclear (the palm resting on the table in the calibration posture)."""
    palm_idx = [MARKER_INDEX[n] for n in ("WRIST", "INDEX_MCP", "MIDDLE_MCP", "RING_MCP", "LITTLE_MCP")]
    palm = pixels[palm_idx]
    if not np.all(np.isfinite(palm)):
        return float("nan")
    H, W = depth_mm.shape
    span = float(np.ptp(pixels[np.all(np.isfinite(pixels), axis=1)], axis=0).max())
    lo, hi = np.nanmin(pixels, axis=0) - 0.6 * span, np.nanmax(pixels, axis=0) + 0.6 * span
    box = (max(int(lo[0]), 0), max(int(lo[1]), 0), min(int(hi[0]), W), min(int(hi[1]), H))
    plane = _table_plane(depth_mm, box, intrinsics)
    centre = 0.5 * (pixels[MARKER_INDEX["WRIST"]] + pixels[MARKER_INDEX["MIDDLE_MCP"]])
    off = np.stack(np.meshgrid(np.arange(-2, 3), np.arange(-2, 3)), axis=-1).reshape(-1, 2)
    z = _depth_along(depth_mm, centre[None] + off)
    if plane is None or np.count_nonzero(z > 0) < 5:
        return float("nan")
    p = backproject(centre[None], np.median(z[z > 0]), intrinsics)[0]
    n, c = plane
    return float(n @ p - c - MARKER_LIFT_MM) / 2.0          # height above the table, halved


def measure_surface_sizes(depth_mm: np.ndarray, marker_pixels_uv: np.ndarray, intrinsics: Intrinsics,
                          geometry: HandGeometry) -> SurfaceSizes:
    """Phalanx radii and palm half thickness measured on the calibration frame, fall-backs elsewhere.

    ``depth_mm (H, W)`` registered to colour (0 = none), ``marker_pixels_uv (21, 2)`` (NaN = not
    clicked). Per phalanx: the median over cross-sections at 30/50/70 % of the marker-to-marker segment
    of half the depth-silhouette width (:func:`_profile_width_mm`), kept when within 0.6-1.6 × its
    fall-back. An unmeasured phalanx takes its fall-back × the median measured/fall-back ratio of its
    chain (else of the hand; ``measured`` stays False for it). Palm: the fall-back × the hand's median
    ratio, or half the dorsal-palm-to-table distance when that is smaller (and above 0.6 × the
    fall-back): the distance is the palm's thickness only if the hand rests flat on the table, and a
    hovering hand reads thick (measured 17–18 mm against 12 on the synthetic hand)."""
    pix = np.asarray(marker_pixels_uv, dtype=float).reshape(N_MARKERS, 2)
    depth = np.asarray(depth_mm)
    fb = fallback_sizes(geometry)
    ratio = np.full((5, 3), np.nan)
    for c, name in enumerate(CHAIN_NAMES):
        m = CHAIN_MARKERS[name]
        for s in range(3):
            pa, pb = pix[m[s]], pix[m[s + 1]]
            seg = pb - pa
            if not np.all(np.isfinite(seg)) or np.linalg.norm(seg) < 2.0:
                continue
            across = np.array([-seg[1], seg[0]]) / np.linalg.norm(seg)
            r_fb = float(fb.phalanx_radius_mm[c, s])
            widths = [_profile_width_mm(depth, pa + f * seg, across, r_fb, intrinsics) for f in _PROFILE_FRACTIONS]
            widths = [w for w in widths if np.isfinite(w)]
            if widths:
                q = 0.5 * float(np.median(widths)) / r_fb
                ratio[c, s] = q if _RATIO_BOUNDS[0] <= q <= _RATIO_BOUNDS[1] else np.nan
    measured = np.isfinite(ratio)
    hand_ratio = float(np.median(ratio[measured])) if measured.any() else 1.0
    fill = np.array([[np.median(row[np.isfinite(row)]) if np.isfinite(row).any() else hand_ratio] * 3
                     for row in ratio])
    radii = fb.phalanx_radius_mm * np.where(measured, ratio, fill)
    # the table distance bounds the palm from above only: a hand that hovers reads thick
    palm_fb = fb.palm_half_thickness_mm * hand_ratio
    half = _measure_palm_half_mm(depth, pix, intrinsics)
    palm_ok = bool(np.isfinite(half) and _RATIO_BOUNDS[0] <= half / fb.palm_half_thickness_mm and half < palm_fb)
    return SurfaceSizes(radii, half if palm_ok else palm_fb,
                        fb.knuckle_radius_mm * hand_ratio, fb.thenar_radius_mm * hand_ratio,
                        fb.fingertip_overhang_mm * hand_ratio, measured, palm_ok)
