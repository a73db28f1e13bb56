"""A structured-light depth camera (Xtion / Kinect v1) applied to a rendered depth image (docs/synthetic.md).

The renderer's own sensor model (:func:`handtrack.synth.renderer.sensor_depth`: projector shadows,
holes at steps, correlated noise, 1/8 px disparity) is per pixel; a real structured-light sensor matches
the speckle pattern over a correlation window, which :func:`structured_light_depth` adds:

1. window matching (``window_px`` w, share ``p``, surface tolerance ``τ``): per pixel i with window W_i,
   ``z_near = min W_i``, ``N_i = {j ∈ W_i valid : z_j ≤ z_near + τ}``; if ``|N_i| ≥ p |W_i|`` the window
   locks onto the near surface and ``z_i = mean N_i`` (thin fingers widen by up to ``(1/2 − p) w`` px
   per side and their rounded profile flattens), else ``z_i = mean (valid W_i \\ N_i)``; convex corners
   (near share < p) round off. Pixels whose window has fewer than half valid readings are holes
   (shadows and holes grow).
2. flying pixels: on a depth edge (near and far readings in its 3 × 3 neighbourhood, gap > ``edge_mm``) a pixel
   becomes, with probability ``flying_p``, ``z_near + U (z_far − z_near)``, U ~ U(0, 1), and with
   probability ``edge_hole_p`` a hole.
3. random dropouts: ``dropout_p`` of the pixels lose their reading, in 2 × 2 clumps.
4. quantisation in inverse depth (a disparity step): ``1/Z`` rounded to multiples of ``q``,
   ``q = 2.85e-6 mm⁻¹``, i.e. a depth step ``ΔZ ≈ q Z²`` (2.85 mm at 1 m, 7.1 cm at 5 m; Khoshelham &
   Elberink 2012, "Accuracy and resolution of Kinect depth data for indoor mapping applications",
   Sensors 12:1437, eq. 9 with their calibrated m/(f b) = 2.85e-5 cm⁻¹).
5. colour-to-depth misregistration: the result shifted by ``shift_px`` (du, dv) whole pixels
   (``out[v, u] = z[v − dv, u − du]``, 0 where nothing moves in), the error of a factory registration.

Deterministic for a given generator state; the default of every clip is no such degradation
(``SceneConfig.sensor_depth = "ideal"``).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

__all__ = ["SENSOR_DEPTH_MODES", "StructuredLightConfig", "structured_light_depth", "quantise_inverse_depth"]

SENSOR_DEPTH_MODES: tuple[str, ...] = ("ideal", "structured_light")
KINECT_INVERSE_DEPTH_STEP_PER_MM = 2.85e-6     # Khoshelham & Elberink 2012: ΔZ = 2.85e-6 Z² (mm)


@dataclass(frozen=True)
class StructuredLightConfig:
    """Parameters of :func:`structured_light_depth` (see the module docstring for the equations)."""

    window_px: int = 7
    near_share: float = 0.3
    surface_tol_mm: float = 15.0
    edge_mm: float = 20.0
    flying_p: float = 0.3
    edge_hole_p: float = 0.15
    dropout_p: float = 0.004
    inverse_depth_step_per_mm: float = KINECT_INVERSE_DEPTH_STEP_PER_MM
    shift_px: tuple[int, int] = (2, 1)

    def __post_init__(self) -> None:
        if self.window_px < 1 or self.window_px % 2 == 0:
            raise ValueError(f"window_px: expected an odd number ≥ 1, got {self.window_px}")
        for name in ("near_share", "flying_p", "edge_hole_p", "dropout_p"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"{name}: expected a probability/share in [0, 1], got {getattr(self, name)}")
        if self.flying_p + self.edge_hole_p > 1.0:
            raise ValueError("flying_p + edge_hole_p must not exceed 1")


_BIG_MM = 1e9


def _shifted(z: np.ndarray, dv: int, du: int, fill: float) -> np.ndarray:
    """``out[v, u] = z[v + dv, u + du]`` (``fill`` outside the image)."""
    H, W = z.shape
    out = np.full_like(z, fill)
    out[max(-dv, 0):H - max(dv, 0), max(-du, 0):W - max(du, 0)] = \
        z[max(dv, 0):H + min(dv, 0), max(du, 0):W + min(du, 0)]
    return out


def _near_far(z: np.ndarray, w: int) -> tuple[np.ndarray, np.ndarray]:
    """Nearest and farthest valid reading (inf / 0 where none) of the w × w window of every pixel."""
    kernel = np.ones((w, w), np.uint8)
    near = cv2.erode(np.where(np.isfinite(z), z, _BIG_MM), kernel, borderType=cv2.BORDER_CONSTANT,
                     borderValue=_BIG_MM)
    far = cv2.dilate(np.where(np.isfinite(z), z, 0.0), kernel, borderType=cv2.BORDER_CONSTANT, borderValue=0.0)
    return np.where(near < _BIG_MM, near, np.inf), far


def _window_match(z: np.ndarray, cfg: StructuredLightConfig) -> np.ndarray:
    """Step 1 on ``z (H, W)`` float64 (inf = no reading).

    Where a window spans at most ``τ`` every valid reading is near (a box-filter mean); only the pixels
    of wider windows (depth edges) loop over the w² offsets."""
    w = cfg.window_px
    h = w // 2
    valid = np.isfinite(z)
    box = lambda x: cv2.boxFilter(x, cv2.CV_64F, (w, w), normalize=False,  # noqa: E731
                                  borderType=cv2.BORDER_CONSTANT)
    n_valid = box(valid.astype(np.float64))
    out = box(np.where(valid, z, 0.0)) / np.maximum(n_valid, 1.0)
    z_near, z_far = _near_far(z, w)
    ev, eu = np.nonzero((z_far - z_near > cfg.surface_tol_mm) & np.isfinite(z_near))
    if len(ev):
        zp = np.pad(z, h, constant_values=np.inf)
        limit = z_near[ev, eu] + cfg.surface_tol_mm
        near_sum, near_n = np.zeros(len(ev)), np.zeros(len(ev))
        far_sum, far_n = np.zeros(len(ev)), np.zeros(len(ev))
        for dv in range(-h, h + 1):
            for du in range(-h, h + 1):
                s = zp[ev + h + dv, eu + h + du]
                ok = np.isfinite(s)
                near = ok & (s <= limit)
                near_sum += np.where(near, s, 0.0)
                near_n += near
                far_sum += np.where(ok & ~near, s, 0.0)
                far_n += ok & ~near
        with np.errstate(invalid="ignore", divide="ignore"):
            out[ev, eu] = np.where(near_n >= cfg.near_share * w * w, near_sum / near_n, far_sum / far_n)
    return np.where((n_valid >= 0.5 * w * w) & np.isfinite(out), out, np.inf)


def quantise_inverse_depth(z_mm: np.ndarray, step_per_mm: float = KINECT_INVERSE_DEPTH_STEP_PER_MM
                           ) -> np.ndarray:
    """``Z ↦ 1 / (q round(1 / (q Z)))``: depth levels of a disparity sensor, step ``≈ q Z²`` (inf stays inf)."""
    z = np.asarray(z_mm, dtype=float)
    with np.errstate(divide="ignore"):
        level = np.maximum(np.round(1.0 / (step_per_mm * z)), 1.0)
        return np.where(np.isfinite(z), 1.0 / (step_per_mm * level), np.inf)


def structured_light_depth(depth_mm: np.ndarray, rng: np.random.Generator,
                           config: StructuredLightConfig = StructuredLightConfig()) -> np.ndarray:
    """Degrade a depth image ``(H, W)`` uint16 mm (0 = no reading, registered to colour) as a
    structured-light sensor would (module docstring, steps 1-5); returns uint16 mm."""
    cfg = config
    d = np.asarray(depth_mm)
    z = _window_match(np.where(d > 0, d.astype(np.float64), np.inf), cfg)
    H, W = z.shape
    z_near, z_far = _near_far(z, 3)
    edge = np.isfinite(z) & np.isfinite(z_near) & (z_far - z_near > cfg.edge_mm)
    u = rng.random((H, W))
    mix = rng.random((H, W))
    with np.errstate(invalid="ignore"):
        z = np.where(edge & (u < cfg.flying_p), z_near + mix * (z_far - z_near), z)
    hole = edge & (u >= cfg.flying_p) & (u < cfg.flying_p + cfg.edge_hole_p)
    if cfg.dropout_p > 0:
        seeds = rng.random((H, W)) < cfg.dropout_p / 4.0
        clump = seeds.copy()
        clump[1:] |= seeds[:-1]
        clump[:, 1:] |= clump[:, :-1]
        hole |= clump
    z = quantise_inverse_depth(np.where(hole, np.inf, z), cfg.inverse_depth_step_per_mm)
    du, dv = cfg.shift_px
    z = _shifted(z, -int(dv), -int(du), np.inf)
    return np.clip(np.where(np.isfinite(z), np.rint(z), 0.0), 0, 65535).astype(np.uint16)
