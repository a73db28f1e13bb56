"""Ray-cast rasteriser for the synthetic RGB-D scene: capsules, a rounded palm slab, a table, marker discs.

Every pixel (u, v) casts the unit ray ``d ∝ ((u − cx)/fx, (v − cy)/fy, 1)`` from
the camera centre (pixel centres at integer coordinates, docs/conventions.md#camera-pixels-and-depth). A primitive is
intersected only inside the bounding box of its projection; the nearest hit
wins a z-buffer of camera depth ``z = t d_z`` (mm). Primitives:

- capsule ``{p : dist(p, [a, b]) ≤ r}`` = cylinder body ∪ two end spheres
  (phalanges, knuckles, forearm, objects, moving clutter balls);
- rounded slab ``{p : dist(p, polygon) ≤ h}`` (the palm): the two faces offset
  ±h from a convex planar polygon, plus capsules of radius h along its edges;
- table plane (textured, static clutter painted on it), computed once;
- marker discs (radius ``r_m``, centre = the model's point, normal = dorsal
  skin normal), drawn only where front-facing and not behind the z-buffer
  (so fingers and objects occlude them), then entering the z-buffer.

Shading: Lambert + ambient (+ a little Blinn-Phong on skin) from one light.
Sensor model (:func:`sensor_colour`, :func:`sensor_depth`): colour blur, noise
and vignetting; depth with axial noise σ_z(z) = 1.2 + 1.9e-6 (z − 400)² mm
(Nguyen et al. 2012), spatially correlated over ~6 px, quantised on a 1/8 px
disparity grid (f·b / z), holes at depth discontinuities and in the IR
projector's shadow bands.
"""

from __future__ import annotations

__all__ = ["AMBIENT", "CORRELATION_PX", "Capsules", "DIFFUSE", "Discs", "LIGHT_DIR_CAM", "MARKER_LABEL0",
           "NoiseBank", "RenderResult", "Renderer", "SHADOW_BLUR_PX", "SHADOW_DEPTH", "SLAB_LABEL0",
           "SensorModel", "Slab", "TABLE_LABEL", "depth_sigma_mm", "disparity_step_mm", "pixel_rays",
           "ray_capsule", "ray_slab", "ray_spheres", "ray_squashed_capsule", "sensor_colour", "sensor_depth",
           "shade"]

from dataclasses import dataclass

import cv2
import numpy as np

from drivers.base import Intrinsics
from handtrack.model.camera import project, rays

LIGHT_DIR_CAM = np.array([-0.30, -0.45, -1.0]) / np.linalg.norm([-0.30, -0.45, -1.0])  # towards the light
AMBIENT = 0.42
SHADOW_DEPTH = 0.45           # fraction of the table's light a shadow removes
SHADOW_BLUR_PX = 2.5
DIFFUSE = 0.68
MARKER_LABEL0 = 1000          # label of marker i in RenderResult.label
TABLE_LABEL = -1
SLAB_LABEL0 = 900             # label of slab j (the palm is slab 0)
_EPS_Z_MM = 1e-6
_SUBSAMPLES = 4               # marker discs: 4x4 sub-pixel rays per pixel
# depth noise: mostly spatially correlated (block matching over ~CORRELATION_PX), a little white
CORRELATION_PX = 6
W_CORRELATED, W_WHITE = 0.99, 0.15


@dataclass(frozen=True, eq=False)
class Capsules:
    """``a_mm, b_mm (n, 3)`` segment ends, ``radius_mm (n,)``, ``albedo (n, 3)`` RGB in [0, 1],
    ``specular (n,)`` strength, all in the camera frame; optional elliptic cross-section: semi-axis
    ``radius / squash`` along unit ``squash_dir (n, 3)`` (squash 1 = round)."""

    a_mm: np.ndarray
    b_mm: np.ndarray
    radius_mm: np.ndarray
    albedo: np.ndarray
    specular: np.ndarray
    squash_dir: np.ndarray | None = None
    squash: np.ndarray | None = None

    def __post_init__(self) -> None:
        n = len(self.radius_mm)
        if self.squash is None:
            object.__setattr__(self, "squash", np.ones(n))
            object.__setattr__(self, "squash_dir", np.tile([1.0, 0.0, 0.0], (n, 1)))

    @staticmethod
    def concat(parts: list["Capsules"]) -> "Capsules":
        return Capsules(*(np.concatenate([getattr(p, f) for p in parts]) for f in
                          ("a_mm", "b_mm", "radius_mm", "albedo", "specular", "squash_dir", "squash")))


@dataclass(frozen=True, eq=False)
class Slab:
    """Rounded convex slab: mid-plane polygon ``vertices_mm (m, 3)`` counter-clockwise about
    ``normal (3,)``, half thickness ``half_mm``, ``albedo (3,)`` (camera frame)."""

    vertices_mm: np.ndarray
    normal: np.ndarray
    half_mm: float
    albedo: np.ndarray
    specular: float = 0.0


@dataclass(frozen=True, eq=False)
class Discs:
    """Marker discs: ``centre_mm, normal (n, 3)``, ``radius_mm`` (one for all, or ``(n,)``),
    ``albedo (n, 3)``, ``drawn (n,)`` bool (False = dropped out: not painted)."""

    centre_mm: np.ndarray
    normal: np.ndarray
    radius_mm: float | np.ndarray
    albedo: np.ndarray
    drawn: np.ndarray


@dataclass(frozen=True, eq=False)
class RenderResult:
    """Clean render: ``colour (H, W, 3)`` float in [0, 1], ``z_mm (H, W)`` (inf = nothing),
    ``label (H, W)`` int32 (−1 table, k capsule k, 900 + j slab j, 1000 + i marker i),
    ``disc_front_px (n,)`` pixels of each disc facing the camera inside the image,
    ``disc_drawn_px (n,)`` pixels actually painted (not occluded, not dropped)."""

    colour: np.ndarray
    z_mm: np.ndarray
    label: np.ndarray
    disc_front_px: np.ndarray
    disc_drawn_px: np.ndarray


def pixel_rays(intrinsics: Intrinsics) -> np.ndarray:
    """Unit rays ``(H, W, 3)`` through the pixel centres."""
    v, u = np.mgrid[0:intrinsics.height, 0:intrinsics.width].astype(float)
    d = rays(np.stack([u, v], axis=-1), intrinsics)
    return d / np.linalg.norm(d, axis=-1, keepdims=True)


def ray_spheres(d: np.ndarray, centre: np.ndarray, r: float, dd: np.ndarray | None = None) -> np.ndarray:
    """Ray parameter t of the nearest entry into sphere(centre, r) for rays ``t d (M, 3)`` from 0
    (``dd = |d|²``, 1 for unit rays): ``dd t² − 2 t d·c + |c|² − r² = 0``; inf = miss."""
    dd = 1.0 if dd is None else dd
    b = d @ centre
    h = b * b - dd * (centre @ centre - r * r)
    with np.errstate(invalid="ignore"):
        t = (b - np.sqrt(h)) / dd
    return np.where((h >= 0) & (t > 0), t, np.inf)


def ray_capsule(d: np.ndarray, a: np.ndarray, b: np.ndarray, r: float) -> tuple[np.ndarray, np.ndarray]:
    """Nearest hit of rays ``t d`` (``d (M, 3)``, any length, origin 0) with capsule ``[a, b]``, radius ``r``.

    Returns ``t (M,)`` (inf = miss) and outward unit normals ``(M, 3)``. Body:
    ``|(t d − a) × ba|² = r² |ba|²`` with the hit's axial coordinate in (0, |ba|²);
    ends: spheres at a and b; the union's nearest hit is the minimum.
    """
    dd = np.einsum("mk,mk->m", d, d)
    ba = b - a
    oa = -a
    baba = ba @ ba
    bard = d @ ba
    baoa = oa @ ba
    rdoa = d @ oa
    oaoa = oa @ oa
    A = baba * dd - bard * bard
    B = baba * rdoa - baoa * bard
    C = baba * oaoa - baoa * baoa - r * r * baba
    h = B * B - A * C
    with np.errstate(invalid="ignore", divide="ignore"):
        tc = (-B - np.sqrt(h)) / A
    y = baoa + tc * bard
    body = (h >= 0) & (A > 1e-9 * baba * dd) & (y > 0) & (y < baba) & (tc > 0)
    t = np.where(body, tc, np.inf)
    t = np.minimum(t, ray_spheres(d, a, r, dd))
    if baba > 0:
        t = np.minimum(t, ray_spheres(d, b, r, dd))
    hit = np.isfinite(t)
    P = d * np.where(hit, t, 0.0)[:, None]
    s = np.clip(((P - a) @ ba) / baba, 0.0, 1.0) if baba > 0 else np.zeros(len(d))
    n = (P - a - s[:, None] * ba) / r
    return t, n


def ray_squashed_capsule(d: np.ndarray, a: np.ndarray, b: np.ndarray, r: float, u: np.ndarray,
                         k: float) -> tuple[np.ndarray, np.ndarray]:
    """Capsule with an elliptic cross-section (semi-axis ``r / k`` along unit ``u`` ⟂ axis, ``r`` across).

    The linear map ``S = I + (k − 1) u uᵀ`` (about the camera centre) makes it a
    round capsule of radius r; the ray parameter t is unchanged by S and normals
    map back by ``Sᵀ``.
    """
    if k == 1.0:
        return ray_capsule(d, a, b, r)
    S = np.eye(3) + (k - 1.0) * np.outer(u, u)
    t, n = ray_capsule(d @ S.T, S @ a, S @ b, r)
    n = n @ S
    return t, n / np.maximum(np.linalg.norm(n, axis=-1, keepdims=True), 1e-12)


def _inside_polygon(P: np.ndarray, V: np.ndarray, normal: np.ndarray) -> np.ndarray:
    """Points ``P (M, 3)`` (on the polygon's plane) inside convex ``V (m, 3)`` (CCW about ``normal``)."""
    E = np.roll(V, -1, axis=0) - V                                  # (m, 3)
    rel = P[:, None, :] - V[None, :, :]                             # (M, m, 3)
    side = np.einsum("mk,Mmk->Mm", np.cross(normal, E), rel)        # inward normal · rel
    return np.all(side >= 0, axis=1)


def ray_slab(d: np.ndarray, slab: Slab) -> tuple[np.ndarray, np.ndarray]:
    """Nearest hit of unit rays with a :class:`Slab` (faces ±h and edge capsules): ``t (M,)``, normals ``(M, 3)``."""
    V, N, h = slab.vertices_mm, slab.normal, slab.half_mm
    t_best = np.full(len(d), np.inf)
    n_best = np.zeros((len(d), 3))
    dn = d @ N
    for sign in (1.0, -1.0):
        q = V[0] + sign * h * N
        with np.errstate(divide="ignore", invalid="ignore"):
            t = (q @ N) / dn
        P = d * np.where(np.isfinite(t), t, 0.0)[:, None]
        ok = np.isfinite(t) & (t > 0) & _inside_polygon(P - sign * h * N, V, N)
        better = ok & (t < t_best)
        t_best = np.where(better, t, t_best)
        n_best[better] = sign * N
    for a, b in zip(V, np.roll(V, -1, axis=0)):
        t, n = ray_capsule(d, a, b, h)
        better = t < t_best
        t_best = np.where(better, t, t_best)
        n_best[better] = n[better]
    return t_best, n_best


def shade(albedo: np.ndarray, normal: np.ndarray, d: np.ndarray, specular: np.ndarray | float = 0.0,
          light: np.ndarray = LIGHT_DIR_CAM) -> np.ndarray:
    """``albedo (ambient + diffuse max(0, n·l)) + specular (n·ĥ)^24`` with ĥ = unit(l − d), l towards the light."""
    ndl = np.clip(normal @ light, 0.0, None)
    half = light[None, :] - d
    half /= np.linalg.norm(half, axis=-1, keepdims=True)
    spec = np.clip(np.sum(normal * half, axis=-1), 0.0, None) ** 24
    return albedo * (AMBIENT + DIFFUSE * ndl)[:, None] + (np.asarray(specular) * spec)[:, None]


class Renderer:
    """Renders frames over a fixed table background, lit from ``light_dir`` (camera frame, towards the light).

    ``table_colour (H, W, 3)`` shaded colour and ``table_z_mm (H, W)`` come from
    :meth:`set_table` (computed once per clip).
    """

    def __init__(self, intrinsics: Intrinsics, light_dir: np.ndarray = LIGHT_DIR_CAM) -> None:
        self.intrinsics = intrinsics
        self.light = np.asarray(light_dir, float) / np.linalg.norm(light_dir)
        self.rays = pixel_rays(intrinsics)
        self.H, self.W = intrinsics.height, intrinsics.width
        self.table_colour = np.full((self.H, self.W, 3), 0.5)
        self.table_z_mm = np.full((self.H, self.W), np.inf)
        self.table_normal = np.array([0.0, 0.0, -1.0])
        self.table_point = np.array([0.0, 0.0, np.inf])

    # -- background -----------------------------------------------------------------------------
    def set_table(self, point_mm: np.ndarray, normal: np.ndarray, albedo_fn) -> None:
        """Table plane through ``point_mm`` with ``normal`` (towards the camera); ``albedo_fn(P (H, W, 3)) →
        (H, W, 3)`` paints it (texture, static clutter) from the 3D hit points."""
        n = np.asarray(normal, float) / np.linalg.norm(normal)
        dn = self.rays @ n
        with np.errstate(divide="ignore"):
            t = (np.asarray(point_mm, float) @ n) / dn
        t = np.where(t > 0, t, np.inf)
        P = self.rays * np.where(np.isfinite(t), t, 0.0)[..., None]
        albedo = albedo_fn(P)
        flat = self.rays.reshape(-1, 3)
        col = shade(albedo.reshape(-1, 3), np.broadcast_to(n, flat.shape), flat, 0.05, self.light)
        self.table_colour = col.reshape(self.H, self.W, 3)
        self.table_z_mm = t * self.rays[..., 2]
        self.table_normal = n
        self.table_point = np.asarray(point_mm, float)

    # -- helpers -------------------------------------------------------------------------------
    def _box(self, points_mm: np.ndarray, pad_mm: float) -> tuple[slice, slice] | None:
        """Image window covering the projections of ``points_mm (k, 3)`` padded by ``pad_mm``."""
        Z = points_mm[:, 2]
        if np.any(Z < 50.0):
            if np.all(Z < 50.0):
                return None
            return slice(0, self.H), slice(0, self.W)
        K = self.intrinsics
        u, v = project(points_mm, K).T
        pad_u = K.fx * pad_mm / Z.min() + 2.0
        pad_v = K.fy * pad_mm / Z.min() + 2.0
        u0, u1 = int(max(0, np.floor(u.min() - pad_u))), int(min(self.W, np.ceil(u.max() + pad_u) + 1))
        v0, v1 = int(max(0, np.floor(v.min() - pad_v))), int(min(self.H, np.ceil(v.max() + pad_v) + 1))
        if u0 >= u1 or v0 >= v1:
            return None
        return slice(v0, v1), slice(u0, u1)

    @staticmethod
    def _commit(win, t, normal, d, label_value, z, normals, label) -> None:
        """Z-test a primitive's hits in window ``win`` (views, in place): depth, normal, label."""
        shape = z[win].shape
        zz = (t * d[:, 2]).reshape(shape)
        zv, nv, lv = z[win], normals[win], label[win]
        better = zz < zv
        zv[better] = zz[better]
        nv[better] = normal.reshape(*shape, 3)[better]
        lv[better] = label_value

    # -- frame ---------------------------------------------------------------------------------
    def render(self, capsules: Capsules, slabs: list[Slab], discs: Discs) -> RenderResult:
        """Clean (noise-free) render of one frame (deferred shading: one pass over the hit pixels)."""
        z = self.table_z_mm.copy()
        normals = np.zeros((self.H, self.W, 3))
        label = np.full((self.H, self.W), TABLE_LABEL, dtype=np.int32)
        n_caps = len(capsules.radius_mm)
        for k in range(n_caps):
            a, b, r = capsules.a_mm[k], capsules.b_mm[k], float(capsules.radius_mm[k])
            k_sq = float(capsules.squash[k])
            win = self._box(np.stack([a, b]), r / min(k_sq, 1.0))
            if win is None:
                continue
            d = self.rays[win].reshape(-1, 3)
            t, n = ray_squashed_capsule(d, a, b, r, capsules.squash_dir[k], k_sq)
            self._commit(win, t, n, d, k, z, normals, label)
        for j, slab in enumerate(slabs):
            win = self._box(slab.vertices_mm, slab.half_mm)
            if win is None:
                continue
            d = self.rays[win].reshape(-1, 3)
            t, n = ray_slab(d, slab)
            self._commit(win, t, n, d, SLAB_LABEL0 + j, z, normals, label)
        colour = self.table_colour.copy()
        hit = label >= 0
        if np.any(hit):
            albedo = np.vstack([capsules.albedo, *[s.albedo[None] for s in slabs]])
            spec = np.concatenate([capsules.specular, [s.specular for s in slabs]])
            lab = label[hit]
            idx = np.where(lab >= SLAB_LABEL0, lab - SLAB_LABEL0 + n_caps, lab)
            colour[hit] = shade(albedo[idx], normals[hit], self.rays[hit], spec[idx], self.light)
            self._cast_shadow(hit, z, colour, label)
        front, drawn = self._discs(discs, z, colour, label)
        return RenderResult(colour, z, label, front, drawn)

    def _cast_shadow(self, hit: np.ndarray, z: np.ndarray, colour: np.ndarray, label: np.ndarray) -> None:
        """Darken the table where the visible surfaces above it block the light: every hit point P
        is moved along −l onto the table plane, ``Q = P − l (n·P − n·q0)/(n·l)``, splatted into a
        mask that is closed and blurred (penumbra); table colour × (1 − SHADOW_DEPTH · mask)."""
        if not np.isfinite(self.table_z_mm).any():
            return
        n, l = self.table_normal, self.light
        vs, us = np.nonzero(hit[::2, ::2])            # every other pixel: the closing fills the gaps
        vs, us = 2 * vs, 2 * us
        d = self.rays[vs, us]
        P = d * (z[vs, us] / d[:, 2])[:, None]
        s = (P @ n - self.table_point @ n) / (n @ l)
        Q = P[s > 1.0] - s[s > 1.0, None] * l[None, :]
        K = self.intrinsics
        with np.errstate(invalid="ignore"):
            u, v = np.rint(project(Q, K)).astype(np.int64).T
        ok = (u >= 0) & (u < self.W) & (v >= 0) & (v < self.H)
        if not np.any(ok):
            return
        u, v = u[ok], v[ok]
        m = int(3 * SHADOW_BLUR_PX) + 4
        u0, u1 = max(0, u.min() - m), min(self.W, u.max() + m + 1)
        v0, v1 = max(0, v.min() - m), min(self.H, v.max() + m + 1)
        mask = np.zeros((v1 - v0, u1 - u0), np.float32)
        mask[v - v0, u - u0] = 1.0
        mask = cv2.morphologyEx(mask, cv2.MORPH_CLOSE, np.ones((5, 5), np.uint8))
        mask = cv2.GaussianBlur(mask, (0, 0), SHADOW_BLUR_PX)
        factor = np.where(label[v0:v1, u0:u1] == TABLE_LABEL, 1.0 - SHADOW_DEPTH * mask, 1.0)
        colour[v0:v1, u0:u1] *= factor[..., None]


    def _discs(self, discs: Discs, z, colour, label) -> tuple[np.ndarray, np.ndarray]:
        """All discs at once in fixed square windows ``(n, w, w)`` around their projected centres,
        anti-aliased: 4×4 sub-pixel rays give each pixel a coverage α; the disc colour is blended
        with weight α and a pixel belongs to the disc (z-buffer, label, counts) when α ≥ 1/2."""
        C, Nrm = discs.centre_mm, discs.normal
        n = len(C)
        r = np.broadcast_to(np.asarray(discs.radius_mm, float), (n,))
        front_px = np.zeros(n, dtype=np.int64)
        drawn_px = np.zeros(n, dtype=np.int64)
        if n == 0:
            return front_px, drawn_px
        K = self.intrinsics
        Z = np.maximum(C[:, 2], 50.0)
        uc, vc = project(np.column_stack([C[:, :2], Z]), K).T
        half = int(np.ceil(max(K.fx, K.fy) * r.max() / Z.min())) + 1
        offs = np.arange(-half, half + 1)
        uu = np.rint(uc)[:, None, None].astype(np.int64) + offs[None, None, :]       # (n, 1, w)
        vv = np.rint(vc)[:, None, None].astype(np.int64) + offs[None, :, None]       # (n, w, 1)
        uu, vv = np.broadcast_arrays(uu, vv)                                           # (n, w, w)
        inside_img = (uu >= 0) & (uu < self.W) & (vv >= 0) & (vv < self.H) & (C[:, 2] > 50.0)[:, None, None]
        ui, vi = np.clip(uu, 0, self.W - 1), np.clip(vv, 0, self.H - 1)
        sub = (np.arange(_SUBSAMPLES) + 0.5) / _SUBSAMPLES - 0.5                       # (s,)
        su = (uu[..., None, None] + sub[None, None, None, None, :] - K.cx) / K.fx       # (n, w, w, 1, s)
        sv = (vv[..., None, None] + sub[None, None, None, :, None] - K.cy) / K.fy       # (n, w, w, s, 1)
        su, sv = np.broadcast_arrays(su, sv)
        d = np.stack([su, sv, np.ones_like(su)], axis=-1)                              # (n, w, w, s, s, 3)
        dn = np.einsum("nabijk,nk->nabij", d, Nrm)
        with np.errstate(divide="ignore", invalid="ignore"):
            t = np.einsum("nk,nk->n", C, Nrm)[:, None, None, None, None] / dn
        P = d * np.where(np.isfinite(t), t, 0.0)[..., None]
        on_disc = np.sum((P - C[:, None, None, None, None, :]) ** 2, axis=-1) <= (r * r)[:, None, None, None, None]
        front_s = on_disc & (dn < 0) & (t > 0) & inside_img[..., None, None]
        zz_s = t * d[..., 2]                                      # d_z = 1: t is the depth
        zpix = z[vi, ui]
        unocc_s = front_s & (zz_s <= zpix[..., None, None] + _EPS_Z_MM)
        n_sub = _SUBSAMPLES * _SUBSAMPLES
        front_alpha = front_s.sum(axis=(-2, -1)) / n_sub
        alpha = unocc_s.sum(axis=(-2, -1)) / n_sub * discs.drawn[:, None, None]      # (n, w, w)
        front_px[:] = (front_alpha >= 0.5).sum(axis=(1, 2))
        with np.errstate(invalid="ignore"):
            zmean = np.where(unocc_s, zz_s, 0.0).sum(axis=(-2, -1)) / np.maximum(unocc_s.sum(axis=(-2, -1)), 1)
        idx = np.flatnonzero(alpha.reshape(-1) > 0)
        if idx.size:
            drawn_px[:] = self._blend_discs(discs, idx, alpha, zmean, vi, ui, z, colour, label)
        return front_px, drawn_px

    def _blend_discs(self, discs: Discs, idx: np.ndarray, alpha: np.ndarray, zmean: np.ndarray,
                     vi: np.ndarray, ui: np.ndarray, z, colour, label) -> np.ndarray:
        """Blend the window pixels ``idx`` (flat, α > 0) of the discs into the images, the nearer disc
        owning a pixel two windows share; → the pixels (n,) each disc owns with α ≥ 1/2."""
        n = len(discs.centre_mm)
        flat_pix = (vi.reshape(-1) * self.W + ui.reshape(-1))[idx]
        zvals = zmean.reshape(-1)[idx]
        # two discs may overlap in a window: the nearer one owns the pixel
        zbest = np.full(self.H * self.W, np.inf)
        np.minimum.at(zbest, flat_pix, zvals)
        own = zvals <= zbest[flat_pix]
        pix, zv = flat_pix[own], zvals[own]
        a = alpha.reshape(-1)[idx][own]
        mk = np.repeat(np.arange(n), alpha[0].size)[idx][own]
        centre_ray = self.rays.reshape(-1, 3)[pix]
        col = shade(discs.albedo[mk], discs.normal[mk], centre_ray, 0.02, self.light)
        cflat = colour.reshape(-1, 3)
        cflat[pix] = a[:, None] * col + (1.0 - a[:, None]) * cflat[pix]
        solid = a >= 0.5
        z.reshape(-1)[pix[solid]] = zv[solid]
        label.reshape(-1)[pix[solid]] = MARKER_LABEL0 + mk[solid]
        return np.bincount(mk[solid], minlength=n)[:n]


# -- sensor models ----------------------------------------------------------------------------------

def depth_sigma_mm(z_mm: np.ndarray) -> np.ndarray:
    """Axial depth noise σ_z(z) = 1.2 + 1.9e-6 (z − 400)² mm for z in mm (Nguyen et al. 2012, Kinect v1)."""
    return 1.2 + 1.9e-6 * (np.asarray(z_mm, float) - 400.0) ** 2


def disparity_step_mm(z_mm: np.ndarray, fx: float, baseline_mm: float) -> np.ndarray:
    """Depth quantum at z: one 1/8 px disparity step, ``z² / (8 f b)`` mm."""
    return np.asarray(z_mm, float) ** 2 / (8.0 * fx * baseline_mm)


class NoiseBank:
    """Pre-drawn unit Gaussian noise images, served per frame as random circular shifts of random
    bank entries (cheap, deterministic given the generator; fresh-looking noise every frame)."""

    def __init__(self, shape: tuple[int, ...], rng: np.random.Generator, n: int = 3,
                 correlated_cells: int = 0) -> None:
        H, W = shape[:2]
        if correlated_cells:
            bank = []
            for _ in range(n):
                low = rng.standard_normal((H // correlated_cells + 2, W // correlated_cells + 2)).astype(np.float32)
                up = cv2.resize(low, (W + 2 * correlated_cells, H + 2 * correlated_cells),
                                interpolation=cv2.INTER_LINEAR)[correlated_cells:correlated_cells + H,
                                                                correlated_cells:correlated_cells + W]
                bank.append(up / max(float(up.std()), 1e-6))
            self.bank = np.stack(bank)
        else:
            self.bank = rng.standard_normal((n, *shape), dtype=np.float32)

    def draw(self, rng: np.random.Generator) -> np.ndarray:
        j = int(rng.integers(len(self.bank)))
        dy, dx = (int(rng.integers(n)) for n in self.bank.shape[1:3])
        return np.roll(self.bank[j], (dy, dx), axis=(0, 1))


class SensorModel:
    """Colour and depth sensor artefacts for frames of one size (see :func:`sensor_depth`, :func:`sensor_colour`)."""

    def __init__(self, intrinsics: Intrinsics, rng: np.random.Generator, *, baseline_mm: float = 75.0,
                 depth_noise: bool = True, colour_noise: bool = True, vignetting: float = 0.18,
                 gain: np.ndarray | None = None) -> None:
        H, W = intrinsics.height, intrinsics.width
        self.intrinsics = intrinsics
        self.baseline_mm = baseline_mm
        self.depth_noise, self.colour_noise = depth_noise, colour_noise
        self.white = NoiseBank((H, W), rng)
        self.corr = NoiseBank((H, W), rng, correlated_cells=CORRELATION_PX)
        self.colour = NoiseBank((H, W, 3), rng)
        yy, xx = np.mgrid[0:H, 0:W].astype(np.float32)
        r2 = ((xx - W / 2) ** 2 + (yy - H / 2) ** 2) / ((W / 2) ** 2 + (H / 2) ** 2)
        self.vignette = (1.0 - vignetting * r2)[..., None].astype(np.float32)
        self.gain = gain
        if gain is not None:        # camera gain / white balance / illumination gradient (H, W, 3)
            self.vignette = (self.vignette * gain).astype(np.float32)

    def depth(self, z_mm: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        return sensor_depth(z_mm, self.intrinsics, rng, baseline_mm=self.baseline_mm, noise=self.depth_noise,
                            noise_fields=(self.corr.draw(rng), self.white.draw(rng)) if self.depth_noise else None)

    def rgb(self, colour: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        if self.gain is not None and not self.colour_noise:     # noise-free: still the camera's gains
            colour = colour * self.gain
        return sensor_colour(colour, rng, noise=self.colour_noise, vignette=self.vignette,
                             noise_field=self.colour.draw(rng) if self.colour_noise else None)


def sensor_depth(z_mm: np.ndarray, intrinsics: Intrinsics, rng: np.random.Generator, *,
                 baseline_mm: float = 75.0, noise: bool = True, min_mm: float = 400.0,
                 max_mm: float = 4000.0, noise_fields: tuple[np.ndarray, np.ndarray] | None = None) -> np.ndarray:
    """Clean depth ``(H, W)`` mm (inf = nothing) → uint16 ``DEPTH_1_MM`` with the Xtion-like artefacts.

    1. shadow: with the projector at ``+baseline`` along x, pixel u is unlit if a
       pixel to its right has a projector coordinate ``u − f b / z`` no larger;
    2. holes: pixels next to a depth step > 12 mm lose their reading with p = 0.5;
    3. noise: ``z + σ_z(z) (0.99 n_c + 0.15 n_w)``, n_c unit noise correlated over
       ~6 px (the sensor's block matching), n_w white (``noise_fields`` or drawn here);
    4. quantisation: disparity ``f b / z`` rounded to 1/8 px, then whole mm;
    5. readings outside [min_mm, max_mm] are 0.
    """
    H, W = z_mm.shape
    f = intrinsics.fx
    fb = f * baseline_mm
    valid = np.isfinite(z_mm) & (z_mm > 0)
    z = np.where(valid, z_mm, 1e9).astype(np.float32)
    proj = np.arange(W, dtype=np.float32)[None, :] - fb / z
    rev_min = np.minimum.accumulate(proj[:, ::-1], axis=1)[:, ::-1]
    shadow = np.zeros((H, W), bool)
    shadow[:, :-1] = proj[:, :-1] > rev_min[:, 1:] + 0.25
    out_valid = valid & ~shadow
    if noise:
        step = np.zeros((H, W), dtype=bool)
        dz_u = np.abs(np.diff(z, axis=1)) > 12.0
        dz_v = np.abs(np.diff(z, axis=0)) > 12.0
        step[:, 1:] |= dz_u
        step[:, :-1] |= dz_u
        step[1:, :] |= dz_v
        step[:-1, :] |= dz_v
        out_valid &= ~(step & (rng.random((H, W), dtype=np.float32) < 0.5))
        if noise_fields is None:
            corr = NoiseBank((H, W), rng, n=1, correlated_cells=CORRELATION_PX).bank[0]
            white = rng.standard_normal((H, W), dtype=np.float32)
        else:
            corr, white = noise_fields
        z = z + depth_sigma_mm(z).astype(np.float32) * (W_CORRELATED * corr + W_WHITE * white)
        disp_q = np.maximum(np.round(fb / z * 8.0) / 8.0, 1.0 / 8.0)
        z = fb / disp_q
    z = np.round(z)
    out_valid &= (z >= min_mm) & (z <= max_mm)
    return np.where(out_valid, z, 0).astype(np.uint16)


def sensor_colour(colour: np.ndarray, rng: np.random.Generator, *, noise: bool = True,
                  vignette: np.ndarray | None = None, noise_field: np.ndarray | None = None) -> np.ndarray:
    """Clean colour ``(H, W, 3)`` in [0, 1] → uint8: vignetting (−18 % in the corners), Gaussian
    blur σ = 0.8 px, noise σ = 1.5 + 1.5 % of the level (DN), rounding."""
    H, W, _ = colour.shape
    img = colour.astype(np.float32) * 255.0
    if noise:
        if vignette is None:
            yy, xx = np.mgrid[0:H, 0:W].astype(np.float32)
            r2 = ((xx - W / 2) ** 2 + (yy - H / 2) ** 2) / ((W / 2) ** 2 + (H / 2) ** 2)
            vignette = (1.0 - 0.18 * r2)[..., None]
        img *= vignette
        img = cv2.GaussianBlur(img, (0, 0), 0.8)
        n = rng.standard_normal(img.shape, dtype=np.float32) if noise_field is None else noise_field
        img += n * (1.5 + 0.015 * img)
    return np.clip(np.rint(img), 0, 255).astype(np.uint8)
