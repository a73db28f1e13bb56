"""A marker predicted visible but not detected is evidence against the pose (issue 13 item 2;
docs/tracker.md#missed-markers-negative-information).

A marker disc is seen when it is in the image, faces the camera and no skin capsule of the hand lies on
its line of sight. As smooth functions of the state x (K states at once):

    c_i(x) = n_i · (−p_i / ‖p_i‖)                          facing cosine (n_i the disc's dorsal normal)
    m_i(x) = min_{k ∉ own(i)} dist([0, p_i], [a_k, b_k]) − r_k   line-of-sight margin (mm, < 0: blocked)
    v_i(x) = σ((c_i − c₀)/s_c) · σ(m_i / s_m) · o_i           o_i: no unmodelled occluder in the depth

(σ the logistic; ``own(i)`` the capsules the marker sits on, whose skin a disc facing away is hidden by:
the facing cosine covers them.) A marker not associated, with no unassociated blob in its gate (a blob
that might be it is the association's business), costs

    c(x) = −log(1 − P_D v_i(x)),   as the residual row  r_i = √(2 c(x))  (½ r² = c)

P_D the probability that the detector finds a visible disc. The marker positions, normals and capsules
come from the surface model in one forward kinematics
(:func:`handtrack.model.surface.markers_normals_and_capsules_in_camera`): the base of a chain 2:1 between
its first segment's dorsal normal and the palm normal, a joint the bisector of its two segments, a tip its
last segment, WRIST the palm normal.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from drivers.base import Intrinsics
from handtrack.model.camera import project, sample_depth
from handtrack.model.conventions import CHAIN_MARKERS, CHAIN_NAMES, MARKER_INDEX, N_MARKERS
from handtrack.model.geometry import HandGeometry, RigidTransform
from handtrack.model.surface import (N_PRIMITIVES, PRIMITIVE_NAMES, HandCapsules, SurfaceSizes,
                                     markers_and_normals_in_camera, markers_normals_and_capsules_in_camera)
from handtrack.tracking.validation import require_fraction, require_non_negative, require_positive

__all__ = ["MissedMarkerConfig", "MarkerVisibility", "OWN_PRIMITIVES", "markers_and_normals_in_camera",
           "sight_margin_mm", "marker_visibility", "occluder_factor", "missed_markers", "missed_marker_cost",
           "missed_marker_residuals"]

_EPS = 1e-9


def _own_primitives() -> np.ndarray:
    """(21, 23) bool: the capsules each marker sits on (its line of sight starts on their skin)."""
    own = np.zeros((N_MARKERS, N_PRIMITIVES), bool)
    prim = {name: k for k, name in enumerate(PRIMITIVE_NAMES)}
    for c, name in enumerate(CHAIN_NAMES):
        for j, m in enumerate(CHAIN_MARKERS[name]):
            for s in (j - 1, j):
                if 0 <= s <= 2:
                    own[m, 3 * c + s] = True
        if c > 0:
            base = CHAIN_MARKERS[name][0]
            own[base, prim[f"palm_{name}"]] = True
            for bar in ("knuckles_index_middle", "knuckles_middle_ring", "knuckles_ring_little"):
                if name in bar:
                    own[base, prim[bar]] = True
    own[MARKER_INDEX["WRIST"], [prim[f"palm_{c}"] for c in CHAIN_NAMES[1:]]] = True
    own[MARKER_INDEX["THUMB_TM"], prim["thenar"]] = True
    own.flags.writeable = False
    return own


OWN_PRIMITIVES = _own_primitives()


@dataclass(frozen=True)
class MissedMarkerConfig:
    """The missed-marker term (docs/tracker.md#missed-markers-negative-information): rows of the MAP
    refinement after the marker update, alone or with the depth surface term. ``enabled``: a
    ``MissedMarkerConfig()`` asks for them; the default ``TrackerConfig`` has them off (they worsen the
    measured ROM, see the docs). ``p_detect`` P_D; ``facing_cos0`` / ``facing_scale`` c₀, s_c of the facing logistic;
    ``sight_scale_mm`` s_m of the line-of-sight logistic; a depth reading more than
    ``occluder_margin_mm`` in front of the predicted marker (over ``occluder_scale_mm``) is an unmodelled
    occluder (o_i → 0); an unassociated blob inside the association gate or within ``candidate_px`` of
    the predicted marker might be it (no row); ``without_depth``: also on frames without a depth image
    (the term alone)."""

    enabled: bool = True
    p_detect: float = 0.6
    facing_cos0: float = 0.25
    facing_scale: float = 0.08
    sight_scale_mm: float = 2.0
    occluder_margin_mm: float = 25.0
    occluder_scale_mm: float = 5.0
    candidate_px: float = 30.0
    without_depth: bool = True

    def __post_init__(self) -> None:
        require_fraction(self, "p_detect")
        if not self.p_detect < 1.0:
            raise ValueError(f"p_detect must be below 1, got {self.p_detect}")
        require_positive(self, "facing_scale", "sight_scale_mm", "occluder_margin_mm", "occluder_scale_mm")
        require_non_negative(self, "candidate_px")


@dataclass(frozen=True, eq=False)
class MarkerVisibility:
    """Per state and marker (K, 21): ``v`` the predicted visibility in [0, 1], ``facing_cos`` c_i,
    ``sight_margin_mm`` m_i, ``points_mm (K, 21, 3)`` the markers in the camera frame, ``z_mm`` their depths."""

    v: np.ndarray
    facing_cos: np.ndarray
    sight_margin_mm: np.ndarray
    points_mm: np.ndarray
    z_mm: np.ndarray


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), _EPS)


def _sigmoid(x: np.ndarray) -> np.ndarray:
    return 0.5 * (1.0 + np.tanh(0.5 * x))


def sight_margin_mm(points_mm: np.ndarray, capsules: HandCapsules, own: np.ndarray = OWN_PRIMITIVES) -> np.ndarray:
    """m_i = min over the capsules not ``own`` of the distance between the sight segment ``[0, p_i]``
    (camera centre to marker) and the capsule axis ``[a_k, b_k]``, less r_k: ``points_mm (K, n, 3)``,
    ``own (n, 23)`` → ``(K, n)`` mm (< 0: a capsule blocks the line of sight). Closest points of two
    segments by the clamped normal equations (Ericson 2005, Real-Time Collision Detection, closest
    points of two segments)."""
    P = np.asarray(points_mm, dtype=float)[:, :, None, :]                # (K, n, 1, 3) sight direction d1
    a, b = capsules.a_mm[:, None], capsules.b_mm[:, None]                # (K, 1, 23, 3)
    d2 = b - a
    dot = lambda x, y: np.sum(x * y, axis=-1)  # noqa: E731
    A11, A22, A12 = dot(P, P), dot(d2, d2), dot(P, d2)                  # (K, n, 23)
    c1, f2 = -dot(P, a), -dot(d2, a)                                     # d1·(0 − a), d2·(0 − a)
    denom = A11 * A22 - A12 * A12
    s = np.where(denom > _EPS, np.clip((A12 * f2 - c1 * A22) / np.maximum(denom, _EPS), 0.0, 1.0), 0.0)
    t = (A12 * s + f2) / np.maximum(A22, _EPS)
    s = np.where(t < 0.0, np.clip(-c1 / np.maximum(A11, _EPS), 0.0, 1.0),
                 np.where(t > 1.0, np.clip((A12 - c1) / np.maximum(A11, _EPS), 0.0, 1.0), s))
    t = np.clip(t, 0.0, 1.0)
    point = A22 <= _EPS                                                  # a sphere: the nearest sight point to a
    s = np.where(point, np.clip(-c1 / np.maximum(A11, _EPS), 0.0, 1.0), s)
    t = np.where(point, 0.0, t)
    gap = s[..., None] * P - (a + t[..., None] * d2)
    d = np.linalg.norm(gap, axis=-1) - capsules.radius_mm
    return np.where(own[None], np.inf, d).min(axis=2)


def marker_visibility(geometry: HandGeometry, sizes: SurfaceSizes, g_w0c: RigidTransform, X: np.ndarray,
                      config: MissedMarkerConfig, markers: np.ndarray | None = None) -> MarkerVisibility:
    """v_i(x) of the module docstring without the depth factor o_i, for states ``X (K, 26)`` and the
    markers ``markers`` (indices, default all 21): each array (K, len(markers))."""
    X = np.atleast_2d(X)
    idx = np.arange(N_MARKERS) if markers is None else np.asarray(markers, dtype=int)
    pos, nrm, caps = markers_normals_and_capsules_in_camera(geometry, sizes, g_w0c, X)   # one FK
    pos, nrm = pos[:, idx], nrm[:, idx]
    facing = -np.sum(nrm * _unit(pos), axis=-1)
    margin = sight_margin_mm(pos, caps, OWN_PRIMITIVES[idx])
    v = (_sigmoid((facing - config.facing_cos0) / config.facing_scale)
         * _sigmoid(np.minimum(margin, 1e3) / config.sight_scale_mm))
    v = np.where(pos[..., 2] > 0, v, 0.0)
    return MarkerVisibility(v, facing, margin, pos, pos[..., 2])


def occluder_factor(depth_mm: np.ndarray | None, uv_px: np.ndarray, z_mm: np.ndarray,
                    config: MissedMarkerConfig) -> np.ndarray:
    """o_i = σ((z_s − z_i + margin)/scale) for markers at pixels ``uv_px (n, 2)`` and depths ``z_mm (n,)``:
    ≈ 0 where the sensor sees something clearly in front of the marker (an object or hand the model does
    not know hides it); 1 without a reading (no evidence of an occluder) or without depth."""
    if depth_mm is None or len(uv_px) == 0:
        return np.ones(len(uv_px))
    zs = sample_depth(depth_mm, uv_px, window_px=2, edge_mm=np.inf)
    o = _sigmoid((zs - z_mm + config.occluder_margin_mm) / config.occluder_scale_mm)
    return np.where(np.isfinite(zs), o, 1.0)


def missed_markers(associated: np.ndarray, in_view: np.ndarray, labels: np.ndarray, mahalanobis2: np.ndarray,
                   gate_chi2: float, Y_px: np.ndarray, y_pred_px: np.ndarray, *, candidate_px: float = 30.0
                   ) -> np.ndarray:
    """(21,) bool: markers ``in_view``, not ``associated`` and with no unassociated blob (``labels`` 0,
    (M,); blobs ``Y_px (M, 2)``) that might be them: inside their gate (``mahalanobis2 (M, 21)`` <
    ``gate_chi2``; NaN for the NN rule counts as outside) or within ``candidate_px`` of the predicted
    marker ``y_pred_px (21, 2)`` (a marker whose blob fell just outside a tight gate is not missed)."""
    free_blob = np.asarray(labels) == 0
    if not free_blob.any():
        return np.asarray(in_view, bool) & ~np.asarray(associated, bool)
    d2 = np.asarray(mahalanobis2, dtype=float).reshape(-1, N_MARKERS)[free_blob]
    px = np.linalg.norm(np.asarray(Y_px, dtype=float).reshape(-1, 2)[free_blob][:, None]
                        - np.asarray(y_pred_px, dtype=float)[None], axis=2)
    candidate = np.any((d2 < gate_chi2) | (px < candidate_px), axis=0)
    return np.asarray(in_view, bool) & ~np.asarray(associated, bool) & ~candidate


def missed_marker_cost(v: np.ndarray, p_detect: float) -> np.ndarray:
    """−log(1 − P_D v): the negative log-likelihood of not detecting a marker of visibility v."""
    return -np.log1p(-p_detect * np.clip(v, 0.0, 1.0))


def missed_marker_residuals(geometry: HandGeometry, sizes: SurfaceSizes, g_w0c: RigidTransform,
                            markers: np.ndarray, occluder: np.ndarray, config: MissedMarkerConfig
                            ) -> Callable[[np.ndarray], np.ndarray]:
    """The residual rows ``X (K, 26) → (K, len(markers))``, r_i = √(2 c_i) with c_i the cost of missing
    marker ``markers[i]`` of visibility v_i(x) · ``occluder[i]`` (:func:`occluder_factor`, held fixed)."""
    idx = np.asarray(markers, dtype=int)
    occ = np.asarray(occluder, dtype=float)

    def residuals(X: np.ndarray) -> np.ndarray:
        X = np.atleast_2d(X)
        if len(idx) == 0:
            return np.zeros((len(X), 0))
        vis = marker_visibility(geometry, sizes, g_w0c, X, config, idx)
        return np.sqrt(2.0 * missed_marker_cost(vis.v * occ[None], config.p_detect))

    return residuals
