"""Depth as a dense measurement: a robust MAP refinement of the hidden finger joints after the marker
correction (docs/tracker.md#depth-surface-term).

With the UKF posterior ``(x⁺, P⁺)`` as prior, Gauss–Newton iterations minimise

    C(x) = ½ (x − x⁺)ᵀ P⁺⁻¹ (x − x⁺) + Σ_i ρ(d(p_i; x) / σ_d) + Σ_q ρ(d_F(q; x) / σ_d)
           + Σ_j ρ(e_j(x)² / (2 e₀ σ_f))

(``d`` the signed distance of a depth point to the capsule skin, ``d_F`` that of a far hand point — a
segmented hand pixel no capsule explains, :mod:`handtrack.tracking.hand_segment` — to the free capsules
(the data-to-model term), ``e`` the free-space chord of a pixel ray, :mod:`handtrack.model.surface`,
squared: smooth at the silhouette; ρ Huber). The residuals'
Jacobian ``J`` is taken by finite differences over the free joints F only (the joints no associated
marker measures), ``H = J E_Fᵀ``; with IRLS weights ``W`` the step and the posterior covariance need
no inverse of P⁺:

    Δ = −(I + P⁺ Hᵀ W H)⁻¹ [(x − x⁺) + P⁺ Hᵀ W r(x)],     P = (I + P⁺ Hᵀ W H)⁻¹ P⁺ = (P⁺⁻¹ + Hᵀ W H)⁻¹

Two starts (x⁺ and the free flexion one prior σ more flexed), the lower C wins.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import cv2
import numpy as np

from drivers.base import Intrinsics
from handtrack.model.camera import backproject, project
from handtrack.model.conventions import JOINT_NAMES, N_JOINTS, SLICE_EULER, SLICE_T, SLICE_THETA
from handtrack.model.geometry import HandGeometry, RigidTransform
from handtrack.model.surface import (PRIMITIVE_CHAIN, PRIMITIVE_SEGMENT, HandCapsules, SurfaceSizes,
                                     capsules_in_camera, free_space_mm, model_depth_mm, rays_near_capsules,
                                     surface_distance_mm)
from handtrack.tracking.hand_segment import HandSegmentConfig, SkinColour
from handtrack.tracking.validation import require_at_least, require_fraction, require_positive

__all__ = ["SurfaceTermConfig", "SurfacePixels", "SurfaceData", "SurfaceRefinement", "FLEXION_JOINTS",
           "JOINT_PRIMITIVES", "huber_cost", "state_capsules", "select_surface_data", "skin_samples", "surface_cost",
           "refine_with_surface"]

# Joint index layout (docs/conventions.md#hand-model): thumb 0-4 (TM fe/aa, MCP fe/aa, IP), each long
# finger: MCP fe, MCP aa, PIP (DIP = 2/3 PIP). The capsules each joint moves (chain, first segment).
_JOINT_CHAIN = np.array([0] * 5 + [c for c in (1, 2, 3, 4) for _ in range(3)])
_JOINT_FIRST_SEGMENT = np.array([0, 0, 1, 1, 2] + [0, 0, 1] * 4)
FLEXION_JOINTS = np.array(["flex" in name for name in JOINT_NAMES])                   # (17,)
JOINT_PRIMITIVES = ((PRIMITIVE_CHAIN[None, :] == _JOINT_CHAIN[:, None])
                    & (PRIMITIVE_SEGMENT[None, :] >= _JOINT_FIRST_SEGMENT[:, None]))   # (17, 23)


@dataclass(frozen=True)
class SurfacePixels:
    """Which depth pixels the term uses: at most ``n_points`` depth points and ``n_rays`` free-space rays,
    sampled on a grid in the box around the predicted free capsules; a point is kept within ``gate_mm``
    of a free capsule's skin, more than ``table_margin_mm`` above the table plane and not more than
    ``occluder_margin_mm`` in front of the predicted skin (:func:`select_surface_data`). Pixels on a
    depth edge (readings in their ``edge_window_px`` square that span more than ``edge_jump_mm``) are
    no depth points: a structured-light sensor fattens the near side of an edge and puts flying pixels
    between the two surfaces there; they stay free-space rays, the silhouette lives there (0 turns the
    test off). ``n_far`` hand pixels that no capsule explains (farther than ``gate_mm`` from the whole
    skin, within the segmentation's reach of a free capsule: the data-to-model residual)."""

    n_points: int = 150
    n_rays: int = 150
    n_far: int = 60
    gate_mm: float = 15.0
    table_margin_mm: float = 6.0
    occluder_margin_mm: float = 15.0
    edge_window_px: int = 3
    edge_jump_mm: float = 20.0

    def __post_init__(self) -> None:
        require_at_least(self, "n_points", 0)
        require_at_least(self, "n_rays", 0)
        require_at_least(self, "n_far", 0)
        require_at_least(self, "edge_window_px", 1)
        require_at_least(self, "edge_jump_mm", 0.0)
        require_positive(self, "gate_mm", "occluder_margin_mm")


@dataclass(frozen=True)
class SurfaceTermConfig:
    """The depth surface term (off by default, docs/tracker.md#depth-surface-term). ``pixels`` which
    pixels; ``sigma_depth_mm`` / ``sigma_free_mm`` the residuals' scales, ``huber_k`` the Huber threshold
    (in σ); ``free_margin_mm`` the free-space noise margin τ, ``free_scale_mm`` e₀ of the squared chord;
    ``iterations`` Gauss–Newton steps with a finite-difference step ``fd_step_rad``, from x⁺ and from
    x⁺ with the free flexion joints ``start_shift_sigma`` prior σ more flexed (0: x⁺ only);
    ``flexion_only``: refine the flexion joints only (abduction keeps the prior: the dorsal depth says
    little about it and pulled it to its limits); a joint counts as measured by depth
    (``depth_joints``) when its std fell by more than ``gain_fraction``; ``segment`` the hand segmentation
    (reach, skin colour) of the data-to-model residual (:mod:`handtrack.tracking.hand_segment`). The
    missed-marker rows (``TrackerConfig.missed_markers``) are stacked with the depth rows when both run."""

    enabled: bool = False
    pixels: SurfacePixels = field(default_factory=SurfacePixels)
    segment: HandSegmentConfig = field(default_factory=HandSegmentConfig)
    flexion_only: bool = True
    sigma_depth_mm: float = 8.0
    sigma_free_mm: float = 12.0
    huber_k: float = 1.5
    free_margin_mm: float = 10.0
    free_scale_mm: float = 8.0
    iterations: int = 3
    fd_step_rad: float = 0.01
    start_shift_sigma: float = 1.0
    gain_fraction: float = 0.2

    def __post_init__(self) -> None:
        require_at_least(self, "iterations", 1)
        require_positive(self, "sigma_depth_mm", "sigma_free_mm", "huber_k", "free_margin_mm", "free_scale_mm",
                         "fd_step_rad")
        require_fraction(self, "gain_fraction")
        require_at_least(self, "start_shift_sigma", 0.0)


@dataclass(frozen=True, eq=False)
class SurfaceData:
    """What one frame's depth offers: ``points_mm (P, 3)`` back-projected hand pixels, ``rays_uv (R, 2)``
    pixels with sensor depth ``rays_depth_mm (R,)`` for the free-space term; ``far_points_mm (Q, 3)`` hand
    pixels no capsule explains, their residual the distance to the nearest of ``far_primitives (23,) bool``
    (the free capsules: the data-to-model term)."""

    points_mm: np.ndarray
    rays_uv: np.ndarray
    rays_depth_mm: np.ndarray
    far_points_mm: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    far_primitives: np.ndarray | None = None

    @classmethod
    def empty(cls) -> "SurfaceData":
        """No depth pixel (a frame without depth, or the depth term off)."""
        return cls(np.zeros((0, 3)), np.zeros((0, 2)), np.zeros(0))

    @property
    def has_rows(self) -> bool:
        """Any depth point, far point or free-space ray: the depth gives residual rows."""
        return len(self.points_mm) > 0 or len(self.rays_uv) > 0 or len(self.far_points_mm) > 0


@dataclass(frozen=True, eq=False)
class SurfaceRefinement:
    """Result: state ``x (26,)``, covariance ``P (26, 26)``, ``depth_joints (17,)`` joints whose std the
    depth reduced by more than the gain fraction, ``cost_before``/``cost_after`` (C at x⁺ and x),
    ``n_points``/``n_rays`` used."""

    x: np.ndarray
    P: np.ndarray
    depth_joints: np.ndarray
    cost_before: float
    cost_after: float
    n_points: int
    n_rays: int


def huber_cost(u: np.ndarray, k: float) -> np.ndarray:
    """ρ(u) = ½ u² for |u| ≤ k, k |u| − ½ k² beyond."""
    a = np.abs(u)
    return np.where(a <= k, 0.5 * u * u, k * a - 0.5 * k * k)


def state_capsules(geometry: HandGeometry, sizes: SurfaceSizes, g_w0c: RigidTransform, X: np.ndarray) -> HandCapsules:
    """The capsules in the camera frame of K filter states ``X (K, 26)`` (or one (26,))."""
    X = np.atleast_2d(X)
    return capsules_in_camera(geometry, sizes, g_w0c, X[:, SLICE_THETA], X[:, SLICE_T], X[:, SLICE_EULER])


def _table_plane(points_mm: np.ndarray) -> tuple[np.ndarray, float] | None:
    """Plane ``n·x = c`` (n towards the camera) of the farthest surface among ``points_mm`` (the pixels
    away from the hand): least squares ``Z = α + β X + γ Y`` on the far half, then on the points no more
    than 8 mm in front of the fit. None with fewer than 50 points."""
    if len(points_mm) < 50:
        return None
    keep = points_mm[:, 2] >= np.percentile(points_mm[:, 2], 50)
    for _ in range(3):
        A = np.column_stack([np.ones(np.count_nonzero(keep)), points_mm[keep, :2]])
        coef = np.linalg.lstsq(A, points_mm[keep, 2], rcond=None)[0]
        keep = points_mm[:, 2] >= coef[0] + points_mm[:, :2] @ coef[1:] - 8.0
    n = np.array([coef[1], coef[2], -1.0])
    scale = np.linalg.norm(n)
    return n / scale, float(-coef[0] / scale)


def select_surface_data(depth_mm: np.ndarray, intrinsics: Intrinsics, capsules: HandCapsules,
                        free_primitives: np.ndarray, pixels: SurfacePixels,
                        rng: np.random.Generator, *, rgb: np.ndarray | None = None, skin: SkinColour | None = None,
                        segment: HandSegmentConfig | None = None) -> SurfaceData:
    """Depth points, far (unexplained) hand points and free-space rays near the capsules
    ``free_primitives (23,) bool`` of one state.

    Grid pixels with a reading in the image box of those capsules (ends projected, widened by their
    radius and the segmentation's reach, or the gate without ``segment``). The table: the plane fitted to
    the pixels whose ray passes farther than ``gate_mm`` from every capsule (:func:`_table_plane`); points
    less than ``table_margin_mm`` above it are dropped, and so are points more than ``occluder_margin_mm``
    in front of the predicted skin on their pixel (an occluder), points on a depth edge and, with ``rgb``
    and a ready ``skin`` model, pixels whose colour is not skin (an object in the hand, a blue thing): the
    rest are hand pixels. Points: hand pixels within ``gate_mm`` of a free capsule's skin; far points: hand
    pixels farther than ``gate_mm`` from the whole skin but within ``segment.reach_mm`` of a free capsule
    (nothing explains them: the data-to-model residual pulls a free capsule there). Rays: pixels whose
    ray passes within ``gate_mm`` of a free capsule (the table where the model could put a finger). All
    subsampled."""
    empty = SurfaceData(np.zeros((0, 3)), np.zeros((0, 2)), np.zeros(0))
    if not np.any(free_primitives):
        return empty
    reach = pixels.gate_mm if segment is None else max(segment.reach_mm, pixels.gate_mm)
    pix, z, edge = _grid_readings(depth_mm, intrinsics, capsules, free_primitives, pixels, pad_mm=reach)
    if len(z) == 0:
        return empty
    pts = backproject(pix, z, intrinsics)
    sub = HandCapsules(capsules.a_mm[:, free_primitives], capsules.b_mm[:, free_primitives],
                       capsules.radius_mm[free_primitives])
    near = surface_distance_mm(pts, sub)
    d = near.distance_mm[0]
    background = ~_ray_near(pix, intrinsics, capsules, pixels.gate_mm)
    plane = _table_plane(pts[background])
    above = np.ones(len(z), bool) if plane is None else pts @ plane[0] - plane[1] > pixels.table_margin_mm
    z_model, _ = model_depth_mm(pix, intrinsics, capsules)
    coloured = segment is not None and segment.colour and skin is not None and skin.ready and _same_size(rgb, depth_mm)
    # clearly in front of the predicted skin, or off its silhouette (z_model = inf) unless skin colour decides
    off = coloured and segment.off_silhouette
    occluder = (np.isfinite(z_model[0]) | (not off)) & (z < z_model[0] - pixels.occluder_margin_mm)
    hand = above & ~occluder & ~edge
    if coloured:
        uv = pix.astype(int)
        hand &= skin.is_skin(rgb[uv[:, 1], uv[:, 0]])
    on_hand = np.flatnonzero(hand & (np.abs(d) < pixels.gate_mm))
    on_hand = _stratified(on_hand, near.primitive[0][on_hand], pixels.n_points, rng)
    far = np.zeros(0, int)
    if segment is not None and pixels.n_far > 0:
        cand = np.flatnonzero(hand & (d >= pixels.gate_mm) & (d < reach))
        if len(cand):
            d_all = surface_distance_mm(pts[cand], capsules).distance_mm[0]
            far = _subsample(cand[d_all >= pixels.gate_mm], pixels.n_far, rng)
    near_ray = np.flatnonzero((d < pixels.gate_mm) | _ray_near(pix, intrinsics, sub, pixels.gate_mm))
    near_ray = _subsample(near_ray, pixels.n_rays, rng)
    return SurfaceData(pts[on_hand], pix[near_ray], z[near_ray], pts[far], np.asarray(free_primitives, bool).copy())


def _same_size(rgb: np.ndarray | None, depth_mm: np.ndarray) -> bool:
    return rgb is not None and rgb.ndim == 3 and rgb.shape[:2] == depth_mm.shape


def skin_samples(depth_mm: np.ndarray, rgb: np.ndarray | None, intrinsics: Intrinsics, capsules: HandCapsules,
                 measured_primitives: np.ndarray, pixels: SurfacePixels, margin_mm: float,
                 n_samples: int = 400) -> np.ndarray:
    """(n, 3) colours of pixels the model explains well, to learn the skin colour from: on a grid over the
    capsules ``measured_primitives (23,) bool`` (those a marker holds), the depth point within ``margin_mm``
    of the skin with a measured capsule the nearest, off depth edges. Empty without a usable ``rgb``."""
    if not _same_size(rgb, depth_mm) or not np.any(measured_primitives):
        return np.zeros((0, 3))
    pix, z, edge = _grid_readings(depth_mm, intrinsics, capsules, measured_primitives, pixels, pad_mm=0.0,
                                  n_pixels=2 * n_samples)
    if len(z) == 0:
        return np.zeros((0, 3))
    near = surface_distance_mm(backproject(pix, z, intrinsics), capsules)
    good = (np.abs(near.distance_mm[0]) < margin_mm) & measured_primitives[near.primitive[0]] & ~edge
    uv = pix[good].astype(int)
    return rgb[uv[:, 1], uv[:, 0]].reshape(-1, 3)


def _grid_readings(depth_mm: np.ndarray, intrinsics: Intrinsics, capsules: HandCapsules,
                   free_primitives: np.ndarray, pixels: SurfacePixels, pad_mm: float | None = None,
                   n_pixels: int | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Pixels (n, 2), depths (n,) and whether each is on a depth edge (n,) bool, the pixels with a
    reading on a grid over the image box of the capsules ``free_primitives``, widened by their radius and
    ``pad_mm`` (default the gate), its stride giving about ``n_pixels`` (default 4 × (n_points + n_rays))."""
    H, W = depth_mm.shape
    a, b = capsules.a_mm[0][free_primitives], capsules.b_mm[0][free_primitives]
    r = capsules.radius_mm[free_primitives]
    ends = np.concatenate([a, b])
    uv = project(ends, intrinsics)
    pad_mm = pixels.gate_mm if pad_mm is None else pad_mm
    pad = (np.concatenate([r, r]) + pad_mm) * intrinsics.fx / np.maximum(ends[:, 2], 1.0)
    if not np.all(np.isfinite(uv)):
        return np.zeros((0, 2)), np.zeros(0), np.zeros(0, bool)
    u0, v0 = np.maximum(np.floor((uv - pad[:, None]).min(0)).astype(int), 0)
    u1, v1 = np.minimum(np.ceil((uv + pad[:, None]).max(0)).astype(int) + 1, [W, H])
    if u1 <= u0 or v1 <= v0:
        return np.zeros((0, 2)), np.zeros(0), np.zeros(0, bool)
    n = 4.0 * max(pixels.n_points + pixels.n_rays, 1) if n_pixels is None else float(max(n_pixels, 1))
    # the stride of the box widened by the gate only: a wider pad (the segmentation's reach) adds pixels
    # around it at the same density instead of thinning the grid on the fingers
    gate_pad = (np.concatenate([r, r]) + min(pad_mm, pixels.gate_mm)) * intrinsics.fx / np.maximum(ends[:, 2], 1.0)
    extent = (uv + gate_pad[:, None]).max(0) - (uv - gate_pad[:, None]).min(0)
    stride = max(1, int(np.sqrt(max(extent[0] * extent[1], 1.0) / n)))
    vv, uu = np.mgrid[v0:v1:stride, u0:u1:stride]
    z = depth_mm[vv, uu].astype(float).ravel()
    ok = z > 0
    edge = np.zeros(z.shape, bool)
    if pixels.edge_jump_mm > 0:
        edge = _depth_edges(depth_mm, (u0, v0, u1, v1), pixels.edge_window_px, pixels.edge_jump_mm)[
            vv - v0, uu - u0].ravel()
    return np.column_stack([uu.ravel(), vv.ravel()]).astype(float)[ok], z[ok], edge[ok]


def _depth_edges(depth_mm: np.ndarray, box: tuple[int, int, int, int], window_px: int,
                 jump_mm: float) -> np.ndarray:
    """(v1 − v0, u1 − u0) bool over ``box = (u0, v0, u1, v1)``: the readings in a pixel's
    ``window_px`` square span more than ``jump_mm`` (holes are ignored, not edges)."""
    u0, v0, u1, v1 = box
    h = window_px // 2
    crop = depth_mm[max(v0 - h, 0):v1 + h, max(u0 - h, 0):u1 + h].astype(np.float32)
    kernel = np.ones((window_px, window_px), np.uint8)
    near = cv2.erode(np.where(crop > 0, crop, np.float32(1e9)), kernel)
    far = cv2.dilate(crop, kernel)
    edge = (far - near) > jump_mm
    return edge[v0 - max(v0 - h, 0):, u0 - max(u0 - h, 0):][:v1 - v0, :u1 - u0]


def _ray_near(pix: np.ndarray, intrinsics: Intrinsics, capsules: HandCapsules, gate_mm: float) -> np.ndarray:
    """(P,) bool: the ray of each pixel passes within ``gate_mm`` of a capsule's skin (its axis at the
    capsule's depth: the point of the ray at the depth of each capsule's ends)."""
    return rays_near_capsules(backproject(pix, np.ones(len(pix)), intrinsics), capsules, gate_mm)


def _stratified(idx: np.ndarray, group: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    """At most ``n`` of ``idx``, as evenly as the groups allow (each capsule its share: a foreshortened
    middle phalanx has few pixels but decides the PIP)."""
    if len(idx) <= n:
        return idx
    keys, counts = np.unique(group, return_counts=True)
    share = np.zeros(len(keys), int)
    left = n
    for i, k in enumerate(np.argsort(counts)):          # smallest groups first, the rest share what is left
        share[k] = min(counts[k], left // (len(keys) - i))
        left -= share[k]
    picks = [_subsample(idx[group == key], int(m), rng) for key, m in zip(keys, share)]
    return np.sort(np.concatenate(picks))


def _subsample(idx: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    return idx if len(idx) <= n else np.sort(rng.choice(idx, n, replace=False))


def _residuals(geometry: HandGeometry, sizes: SurfaceSizes, g_w0c: RigidTransform, intrinsics: Intrinsics,
               data: SurfaceData, X: np.ndarray, config: SurfaceTermConfig) -> np.ndarray:
    """Whitened residuals (K, P + Q + R) of K states: ``d(p_i; x)/σ_d``, the far points' distance to the
    nearest free capsule ``d_F(q; x)/σ_d``, then ``e_j(x)²/(2 e₀ σ_f)``."""
    caps = state_capsules(geometry, sizes, g_w0c, X)
    parts = []
    if len(data.points_mm):
        parts.append(surface_distance_mm(data.points_mm, caps).distance_mm / config.sigma_depth_mm)
    if len(data.far_points_mm) and data.far_primitives is not None:
        m = data.far_primitives
        sub = HandCapsules(caps.a_mm[:, m], caps.b_mm[:, m], caps.radius_mm[m])
        parts.append(surface_distance_mm(data.far_points_mm, sub).distance_mm / config.sigma_depth_mm)
    if len(data.rays_uv):
        e = free_space_mm(data.rays_uv, data.rays_depth_mm, intrinsics, caps,
                          margin_mm=config.free_margin_mm).residual_mm
        # e²/(2 e₀): the chord e = 2√(r² − ρ²) of a ray at distance ρ from an axis has an unbounded slope
        # at the silhouette, e² = 4 (r² − ρ²) a smooth one: a Gauss–Newton model that holds
        parts.append(e * e / (2.0 * config.free_scale_mm * config.sigma_free_mm))
    return np.concatenate(parts, axis=1) if parts else np.zeros((len(np.atleast_2d(X)), 0))


def surface_cost(x: np.ndarray, x_prior: np.ndarray, P_prior: np.ndarray, residuals: np.ndarray,
                 huber_k: float) -> float:
    """C(x) = ½ (x − x⁺)ᵀ P⁺⁻¹ (x − x⁺) + Σ ρ(r) (``residuals`` whitened, at x)."""
    dx = x - x_prior
    return float(0.5 * dx @ np.linalg.lstsq(P_prior, dx, rcond=None)[0] + huber_cost(residuals, huber_k).sum())


def _step(x: np.ndarray, x_prior: np.ndarray, P_prior: np.ndarray, r: np.ndarray, J: np.ndarray,
          free: np.ndarray, huber_k: float) -> tuple[np.ndarray, np.ndarray]:
    """The IRLS Gauss–Newton step Δ and the information matrix ``A = I + P⁺ Hᵀ W H`` (H = J E_Fᵀ)."""
    w = np.minimum(1.0, huber_k / np.maximum(np.abs(r), 1e-12))        # Huber IRLS weights
    JtW = J.T * w
    A = np.eye(len(x))
    A[:, free] += P_prior[:, free] @ (JtW @ J)
    g = (x - x_prior)
    g = g + P_prior[:, free] @ (JtW @ r)
    return -np.linalg.solve(A, g), A


def _gauss_newton(res, x0: np.ndarray, x_prior: np.ndarray, P_prior: np.ndarray, free: np.ndarray,
                  config: SurfaceTermConfig, clamp) -> tuple[np.ndarray, float, np.ndarray]:
    """Gauss–Newton from ``x0``: residuals at x and at x + h e_j (j ∈ F) in one batched evaluation
    (K = |F| + 1), the step of :func:`_step` halved (up to 3 times) until C decreases, else stop.
    Returns x, C(x) and the last information matrix A."""
    h = config.fd_step_rad
    x = clamp(np.asarray(x0, dtype=float)[None])[0]
    cost = surface_cost(x, x_prior, P_prior, res(x)[0], config.huber_k)
    A = np.eye(len(x))
    for _ in range(config.iterations):
        X = np.repeat(x[None], len(free) + 1, axis=0)
        X[np.arange(1, len(free) + 1), free] += h
        R = res(X)
        r, J = R[0], ((R[1:] - R[0]) / h).T                                # (m,), (m, |F|)
        delta, A = _step(x, x_prior, P_prior, r, J, free, config.huber_k)
        for _ in range(4):
            x_new = clamp(x[None] + delta[None])[0]
            cost_new = surface_cost(x_new, x_prior, P_prior, res(x_new)[0], config.huber_k)
            if cost_new < cost:
                break
            delta = 0.5 * delta
        else:
            break
        x, cost = x_new, cost_new
    return x, cost, A




def refine_with_surface(geometry: HandGeometry, sizes: SurfaceSizes, g_w0c: RigidTransform,
                        intrinsics: Intrinsics, x_prior: np.ndarray, P_prior: np.ndarray, free_joints: np.ndarray,
                        data: SurfaceData, config: SurfaceTermConfig, constrain=None,
                        extra_residuals: Callable[[np.ndarray], np.ndarray] | None = None) -> SurfaceRefinement:
    """Minimise C(x) over the state by Gauss–Newton with the depth Jacobian over ``free_joints (17,) bool``.

    Two starts (:func:`_gauss_newton`): x⁺, and x⁺ with the free flexion joints ``start_shift_sigma``
    prior σ more flexed (the free space is one-sided: it cannot pull a finger held too straight
    out of a valley where a straighter PIP trades against a more flexed MCP); the lower C wins (x⁺ alone
    without depth pixels). ``constrain`` maps (K, 26) states into the joint limits; ``extra_residuals`` maps (K, 26) states to
    (K, R) whitened rows appended to the depth rows (the same Huber ρ and Jacobian), e.g. the
    missed-marker rows. The covariance: ``(I + P⁺ Hᵀ W H)⁻¹ P⁺``
    at the last linearisation of the winner."""
    free = np.flatnonzero(free_joints) + SLICE_THETA.start
    clamp = constrain if constrain is not None else (lambda X: X)
    has_data = data.has_rows

    def res(X: np.ndarray) -> np.ndarray:
        X = np.atleast_2d(X)
        r = _residuals(geometry, sizes, g_w0c, intrinsics, data, X, config) if has_data else np.zeros((len(X), 0))
        return r if extra_residuals is None else np.concatenate([r, extra_residuals(X)], axis=1)

    x_prior = np.array(x_prior, dtype=float)
    r0 = res(x_prior)[0]
    cost0 = surface_cost(x_prior, x_prior, P_prior, r0, config.huber_k)
    n_p, n_r = len(data.points_mm) + len(data.far_points_mm), len(data.rays_uv)
    if len(free) == 0 or r0.size == 0:
        return SurfaceRefinement(x_prior, P_prior, np.zeros(N_JOINTS, bool), cost0, cost0, n_p, n_r)
    starts = [x_prior]
    flex = np.flatnonzero(free_joints & FLEXION_JOINTS) + SLICE_THETA.start
    if config.start_shift_sigma > 0 and len(flex) and has_data:      # the second start is for the free space
        shifted = x_prior.copy()
        shifted[flex] += config.start_shift_sigma * np.sqrt(np.diag(P_prior)[flex])
        starts.append(shifted)
    x, cost, A = min((_gauss_newton(res, x0, x_prior, P_prior, free, config, clamp) for x0 in starts),
                     key=lambda out: out[1])
    if cost >= cost0:
        x, cost, A = x_prior, cost0, A
    P = np.linalg.solve(A, P_prior)
    P = 0.5 * (P + P.T)
    std_before = np.sqrt(np.diag(P_prior)[SLICE_THETA])
    std_after = np.sqrt(np.maximum(np.diag(P)[SLICE_THETA], 0.0))
    gained = (std_after < (1.0 - config.gain_fraction) * std_before) & free_joints
    return SurfaceRefinement(x, P, gained, cost0, cost, n_p, n_r)
