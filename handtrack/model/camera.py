"""The pinhole camera of conventions "Frames and camera": projection, back-projection, depth at pixels.

``u = fx X/Z + cx``, ``v = fy Y/Z + cy`` with (u, v) = (column, row), pixel centres at integer
coordinates, camera frame x right, y down, z forward (mm). Depth images are registered to the
colour grid, uint16 mm, 0 = no reading.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from drivers.base import Intrinsics

__all__ = ["DEFAULT_DEPTH_WINDOW_PX", "DEPTH_INLIER_MM", "backproject", "marker_depths_mm",
           "marker_depths_multi_mm", "project", "rays", "sample_depth"]

DEFAULT_DEPTH_WINDOW_PX = 2
DEPTH_INLIER_MM = 6.0


def project(points_cam_mm: np.ndarray, intrinsics: Intrinsics) -> np.ndarray:
    """Pinhole ``u = fx X/Z + cx``, ``v = fy Y/Z + cy``: ``(..., 3)`` → ``(..., 2)`` px; NaN where Z ≤ 0."""
    P = np.asarray(points_cam_mm, dtype=float)
    Z = P[..., 2]
    Zs = np.where(Z > 0, Z, np.nan)
    out = np.empty(P.shape[:-1] + (2,))
    for c, f, c0 in ((0, intrinsics.fx, intrinsics.cx), (1, intrinsics.fy, intrinsics.cy)):
        o = out[..., c]
        np.multiply(f, P[..., c], out=o)
        o /= Zs
        o += c0
    return out


def backproject(pixels_uv: np.ndarray, z_mm: np.ndarray, intrinsics: Intrinsics) -> np.ndarray:
    """Camera-frame points (n, 3) mm: ``X = (u − cx) Z / fx``, ``Y = (v − cy) Z / fy``, ``Z = z``."""
    pix = np.asarray(pixels_uv, dtype=float).reshape(-1, 2)
    z = np.asarray(z_mm, dtype=float).reshape(-1)
    x = (pix[:, 0] - intrinsics.cx) * z / intrinsics.fx
    y = (pix[:, 1] - intrinsics.cy) * z / intrinsics.fy
    return np.stack([x, y, z], axis=1)


def rays(pixels_uv: np.ndarray, intrinsics: Intrinsics) -> np.ndarray:
    """Directions ``(..., 3)`` of the rays through pixels ``(..., 2)``, scaled to Z = 1:
    ``((u − cx) / fx, (v − cy) / fy, 1)``."""
    pix = np.asarray(pixels_uv, dtype=float)
    out = np.ones(pix.shape[:-1] + (3,))
    out[..., 0] = (pix[..., 0] - intrinsics.cx) / intrinsics.fx
    out[..., 1] = (pix[..., 1] - intrinsics.cy) / intrinsics.fy
    return out


def sample_depth(depth_mm: np.ndarray, uv_px: np.ndarray, *, window_px: int = 2,
                 edge_mm: float = 25.0, min_valid_share: float = 0.5) -> np.ndarray:
    """Depth (mm) at blob centroids ``uv_px (m, 2)``: median of the valid (non-zero) pixels of a
    (2w+1)² window; NaN where fewer than ``min_valid_share`` are valid (holes, outside the image)
    or the valid readings span more than ``edge_mm`` (a depth edge: finger over background)."""
    uv = np.asarray(uv_px, dtype=float).reshape(-1, 2)
    if len(uv) == 0:
        return np.zeros(0)
    H, W = depth_mm.shape
    off = np.arange(-window_px, window_px + 1)
    c = np.rint(uv).astype(np.int64)
    cu, cv = c[:, 0], c[:, 1]
    uu = cu[:, None, None] + off[None, None, :]
    vv = cv[:, None, None] + off[None, :, None]
    lo, hi = c.min(axis=0), c.max(axis=0)
    if lo[0] >= window_px and lo[1] >= window_px and hi[0] < W - window_px and hi[1] < H - window_px:
        patch = depth_mm[vv, uu]                        # every window inside the image
        valid = patch > 0
    else:
        inside = (uu >= 0) & (uu < W) & (vv >= 0) & (vv < H)
        patch = depth_mm[np.clip(vv, 0, H - 1), np.clip(uu, 0, W - 1)]
        valid = inside & (patch > 0)
    patch = np.where(valid, patch, np.nan).reshape(len(uv), -1)
    if np.issubdtype(depth_mm.dtype, np.integer):
        n_valid = valid.reshape(len(uv), -1).sum(axis=1)             # = count_nonzero, without its wrapper
    else:
        n_valid = np.isfinite(patch).sum(axis=1)
    ok = n_valid >= min_valid_share * patch.shape[1]
    if ok.all():                                      # the usual case: no rows to select
        p = np.sort(patch, axis=1)                    # NaN sort last
        rows = np.arange(len(p))
        med = 0.5 * (p[rows, (n_valid - 1) // 2] + p[rows, n_valid // 2])
        spread = p[rows, n_valid - 1] - p[:, 0]
        return np.where(spread <= edge_mm, med, np.nan)
    out = np.full(len(uv), np.nan)
    if ok.any():
        p = np.sort(patch[ok], axis=1)               # NaN sort last
        n = n_valid[ok]
        rows = np.arange(len(p))
        lo, hi = p[rows, (n - 1) // 2], p[rows, n // 2]
        med = 0.5 * (lo + hi)
        spread = p[rows, n - 1] - p[:, 0]
        out[np.flatnonzero(ok)] = np.where(spread <= edge_mm, med, np.nan)
    return out


def marker_depths_mm(depth_mm: np.ndarray, pixels_uv: np.ndarray, *,
                     window_px: int = DEFAULT_DEPTH_WINDOW_PX, inlier_mm: float = DEPTH_INLIER_MM) -> np.ndarray:
    """Robust depth at each pixel → (n,) mm, NaN where the window has no valid reading.

    In the ``(2w+1)²`` window (clipped at the border) of ``depth_mm`` (H, W)
    uint16, 0 = no reading: the median ``m`` of the valid readings, then the
    mean of the readings within ``inlier_mm`` of ``m``. The median rejects a
    background or neighbouring surface at a finger's edge; the trimmed mean
    averages the sensor's quantisation steps to sub-millimetre depth. NaN also where no reading
    lies within ``inlier_mm`` of the median (readings split between two surfaces).
    """
    depth = np.asarray(depth_mm)
    h, w = depth.shape
    pix = np.rint(np.asarray(pixels_uv, dtype=float)).astype(int).reshape(-1, 2)
    off = np.arange(-window_px, window_px + 1)
    du, dv = np.meshgrid(off, off)
    u = pix[:, 0:1] + du.ravel()[None, :]
    v = pix[:, 1:2] + dv.ravel()[None, :]
    inside = (u >= 0) & (u < w) & (v >= 0) & (v < h)
    vals = depth[np.clip(v, 0, h - 1), np.clip(u, 0, w - 1)].astype(float)
    vals[~inside | (vals <= 0)] = np.nan
    out = np.full(len(pix), np.nan)
    has = np.any(np.isfinite(vals), axis=1)
    if np.any(has):
        vh = vals[has]
        med = np.nanmedian(vh, axis=1, keepdims=True)
        near = np.abs(vh - med) <= inlier_mm
        count = np.sum(near, axis=1)
        # an even count of readings on two surfaces far apart has its median between them and no
        # reading near it: ambiguous, NaN (no warning)
        out[has] = np.divide(np.sum(np.where(near, vh, 0.0), axis=1), count, out=np.full(len(vh), np.nan),
                             where=count > 0)
    return out


def marker_depths_multi_mm(depths_mm: Sequence[np.ndarray], pixels_uv: np.ndarray, *,
                           window_px: int = DEFAULT_DEPTH_WINDOW_PX,
                           inlier_mm: float = DEPTH_INLIER_MM) -> tuple[np.ndarray, np.ndarray]:
    """Robust depth over several depth images of a still hand → ((n,) mm, (n,) spread mm).

    Per image :func:`marker_depths_mm`; then, per marker, the median over the
    images that have a reading and the mean of those within ``inlier_mm`` of it
    (averaging the sensor noise over time). ``spread`` is the standard
    deviation of the per-image values (large when the hand moved); NaN where no
    image has a reading.
    """
    per = np.stack([marker_depths_mm(d, pixels_uv, window_px=window_px, inlier_mm=inlier_mm)
                    for d in depths_mm])                                      # (F, n)
    out = np.full(per.shape[1], np.nan)
    spread = np.full(per.shape[1], np.nan)
    has = np.any(np.isfinite(per), axis=0)
    if np.any(has):
        ph = per[:, has]
        med = np.nanmedian(ph, axis=0)
        near = np.abs(ph - med) <= inlier_mm
        out[has] = np.sum(np.where(near, ph, 0.0), axis=0) / np.sum(near, axis=0)
        spread[has] = np.nanstd(ph, axis=0)
    return out, spread
