"""Blue-marker detector: colour model → threshold → morphology → connected components.

The detector knows nothing of hands. It returns the sub-pixel centroid and the
area of every blob whose colour matches the marker colour model and whose size
and shape fit a paper marker; clutter (other blue things of marker size) is
reported, not dropped — telling markers from clutter is the tracker's job.

Colour model (:class:`ColorModel`): a Gaussian in normalised chromaticity
``c = (r, g) = (R, G) / (R + G + B)``, which is insensitive to the brightness
of the room light. A pixel's marker score is

    s = clip((d_max − d) / (d_max − d_core), 0, 1),   d = √((c − μ)ᵀ Σ⁻¹ (c − μ)),

and 0 where the brightness ``(R + G + B) / 3`` is below ``min_brightness``
(chromaticity is noise in the dark). Pixels with ``s ≥ 0.5`` form the mask;
a blob's centroid is the score-weighted mean of the pixels in and one pixel
around its component, which is linear in a pixel's coverage near the edge and
so gives sub-pixel centres. The score is looked up in a table over RGB
quantised to 6 bits per channel (a few ms per 640×480 frame).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field
from typing import Any, Mapping

import cv2
import numpy as np

from handtrack.errors import CalibrationError

# Quantisation of the RGB lookup table (bits per channel).
_LUT_BITS = 6
_REFERENCE_WIDTH_PX = 640.0
# Default blob limits at 640x480: a 9 mm marker at 0.5-0.8 m is 8-14 px across
# (50-150 px area); the limits leave room for partial occlusion and a closer hand.
DEFAULT_MIN_AREA_PX_640 = 12.0
DEFAULT_MAX_AREA_PX_640 = 700.0
# Added to the learnt chromaticity covariance (per axis, as a standard deviation).
COV_FLOOR_RG = 0.045


@dataclass(frozen=True)
class ColorModel:
    """Gaussian marker colour in (r, g) chromaticity plus a brightness floor.

    ``mean_rg`` (2,), ``cov_rg`` (2, 2) symmetric positive definite,
    ``d_core`` ≤ ``d_max`` Mahalanobis radii of full and zero score,
    ``min_brightness`` in 0..255 (mean of R, G, B). ``source`` says whether the
    model is the built-in ``"prior"`` or was ``"learnt"`` from markers.
    """

    mean_rg: tuple[float, float] = (0.16, 0.28)
    cov_rg: tuple[tuple[float, float], tuple[float, float]] = ((0.05 ** 2, 0.0), (0.0, 0.045 ** 2))
    d_core: float = 2.0
    d_max: float = 4.0
    min_brightness: float = 25.0
    source: str = "prior"
    _lut: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        mean = np.asarray(self.mean_rg, dtype=float)
        cov = np.asarray(self.cov_rg, dtype=float)
        if mean.shape != (2,) or not np.all(np.isfinite(mean)):
            raise ValueError(f"mean_rg must be 2 finite numbers, got {self.mean_rg!r}")
        if cov.shape != (2, 2) or not np.all(np.isfinite(cov)) or not np.allclose(cov, cov.T):
            raise ValueError(f"cov_rg must be a symmetric 2x2 matrix, got {self.cov_rg!r}")
        if np.linalg.eigvalsh(cov).min() <= 0:
            raise ValueError("cov_rg must be positive definite")
        if not (0 < self.d_core < self.d_max):
            raise ValueError(f"need 0 < d_core < d_max, got {self.d_core!r}, {self.d_max!r}")
        if not (0 <= self.min_brightness < 255):
            raise ValueError(f"min_brightness must be in [0, 255), got {self.min_brightness!r}")
        object.__setattr__(self, "_lut", self._build_lut(mean, cov))

    def _build_lut(self, mean: np.ndarray, cov: np.ndarray) -> np.ndarray:
        levels = 1 << _LUT_BITS
        step = 256.0 / levels
        q = (np.arange(levels) + 0.5) * step
        r, g, b = np.meshgrid(q, q, q, indexing="ij")
        return self._score_rgb(np.stack([r, g, b], axis=-1), mean, cov).astype(np.float32).ravel()

    def _score_rgb(self, rgb: np.ndarray, mean: np.ndarray, cov: np.ndarray) -> np.ndarray:
        total = rgb.sum(axis=-1)
        chroma = rgb[..., :2] / np.maximum(total, 1e-6)[..., None]
        diff = chroma - mean
        d = np.sqrt(np.einsum("...i,ij,...j->...", diff, np.linalg.inv(cov), diff))
        score = np.clip((self.d_max - d) / (self.d_max - self.d_core), 0.0, 1.0)
        return np.where(total / 3.0 >= self.min_brightness, score, 0.0)

    def score(self, rgb: np.ndarray) -> np.ndarray:
        """Marker score in [0, 1] for an (H, W, 3) uint8 RGB image → (H, W) float32."""
        shift = 8 - _LUT_BITS
        q = (rgb >> shift).astype(np.int32)
        index = (q[..., 0] << (2 * _LUT_BITS)) | (q[..., 1] << _LUT_BITS) | q[..., 2]
        return self._lut[index]

    @classmethod
    def learn(cls, rgb: np.ndarray, pixels_uv: np.ndarray, *, radius_px: float = 2.5,
              prior: "ColorModel | None" = None) -> "ColorModel":
        """Fit the model to the pixels within ``radius_px`` of each labelled marker centre.

        Robust fit: mean and covariance of the chromaticities, then refit
        without samples beyond 3σ (shadowed edges, background). The covariance
        is widened by COV_FLOOR_RG² per axis: marker colours drift during a session
        (shading, tilt, motion blur) beyond what one calibration frame shows;
        ``min_brightness`` is 40 % of the markers' 10th-percentile brightness.
        """
        prior = prior or cls()
        rgb = np.asarray(rgb)
        h, w = rgb.shape[:2]
        pix = np.asarray(pixels_uv, dtype=float).reshape(-1, 2)
        pix = pix[np.all(np.isfinite(pix), axis=1)]
        r = int(math.ceil(radius_px))
        du, dv = np.meshgrid(np.arange(-r, r + 1), np.arange(-r, r + 1))
        keep = du ** 2 + dv ** 2 <= radius_px ** 2
        u = (np.rint(pix[:, 0])[:, None] + du[keep][None, :]).astype(int).ravel()
        v = (np.rint(pix[:, 1])[:, None] + dv[keep][None, :]).astype(int).ravel()
        inside = (u >= 0) & (u < w) & (v >= 0) & (v < h)
        samples = rgb[v[inside], u[inside]].astype(float)
        total = samples.sum(axis=1)
        samples = samples[total / 3.0 >= 5.0]
        if len(samples) < 10:
            raise CalibrationError("too few marker pixels to learn the marker colour")
        chroma = samples[:, :2] / samples.sum(axis=1, keepdims=True)
        mean = chroma.mean(axis=0)
        cov = np.cov(chroma.T) + np.eye(2) * 1e-8
        for _ in range(2):
            diff = chroma - mean
            d2 = np.einsum("ni,ij,nj->n", diff, np.linalg.inv(cov), diff)
            inl = d2 <= 9.0
            if inl.sum() < 10:
                break
            mean = chroma[inl].mean(axis=0)
            cov = np.cov(chroma[inl].T)
        cov = cov + np.eye(2) * COV_FLOOR_RG ** 2
        brightness = samples.mean(axis=1)
        min_brightness = float(np.clip(0.4 * np.percentile(brightness, 10), 8.0, 200.0))
        return cls(mean_rg=(float(mean[0]), float(mean[1])),
                   cov_rg=((float(cov[0, 0]), float(cov[0, 1])), (float(cov[1, 0]), float(cov[1, 1]))),
                   d_core=prior.d_core, d_max=prior.d_max, min_brightness=min_brightness,
                   source="learnt")

    def to_dict(self) -> dict[str, Any]:
        return {"space": "rg-chromaticity", "mean_rg": list(self.mean_rg),
                "cov_rg": [list(row) for row in self.cov_rg], "d_core": self.d_core,
                "d_max": self.d_max, "min_brightness": self.min_brightness, "source": self.source}

    @classmethod
    def from_dict(cls, data: Mapping[str, Any], *, field_name: str = "color_model") -> "ColorModel":
        """Build from :meth:`to_dict` output; raises CalibrationError naming the bad field."""
        if not isinstance(data, Mapping):
            raise CalibrationError(f"{field_name}: must be an object")
        if data.get("space") != "rg-chromaticity":
            raise CalibrationError(f"{field_name}.space: must be 'rg-chromaticity', got {data.get('space')!r}")
        try:
            mean = np.asarray(data["mean_rg"], dtype=float)
            cov = np.asarray(data["cov_rg"], dtype=float)
        except KeyError as exc:
            raise CalibrationError(f"{field_name}.{exc.args[0]}: missing") from None
        except (TypeError, ValueError):
            raise CalibrationError(f"{field_name}: mean_rg/cov_rg must be numbers") from None
        if mean.shape != (2,):
            raise CalibrationError(f"{field_name}.mean_rg: must be 2 numbers")
        if cov.shape != (2, 2):
            raise CalibrationError(f"{field_name}.cov_rg: must be a 2x2 matrix")
        kwargs = {}
        for key in ("d_core", "d_max", "min_brightness"):
            if key not in data:
                raise CalibrationError(f"{field_name}.{key}: missing")
            value = data[key]
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
                raise CalibrationError(f"{field_name}.{key}: must be a finite number, got {value!r}")
            kwargs[key] = float(value)
        try:
            return cls(mean_rg=(float(mean[0]), float(mean[1])),
                       cov_rg=((float(cov[0, 0]), float(cov[0, 1])), (float(cov[1, 0]), float(cov[1, 1]))),
                       source=str(data.get("source", "learnt")), **kwargs)
        except ValueError as exc:
            raise CalibrationError(f"{field_name}: {exc}") from None


@dataclass(frozen=True)
class Detections:
    """Blobs of one frame: ``centroids_px`` (n, 2) float (u, v) = (column, row),
    ``areas_px`` (n,) pixel counts, ``scores`` (n,) mean colour score in [0, 1].
    ``n == 0`` gives arrays of shape (0, 2) and (0,), never None."""

    centroids_px: np.ndarray
    areas_px: np.ndarray
    scores: np.ndarray

    def __len__(self) -> int:
        return int(self.centroids_px.shape[0])

    @classmethod
    def empty(cls) -> "Detections":
        return cls(np.zeros((0, 2)), np.zeros(0), np.zeros(0))


def default_area_limits_px(width: int) -> tuple[float, float]:
    """(min, max) blob area in px for an image ``width`` px wide (∝ width²)."""
    scale = (width / _REFERENCE_WIDTH_PX) ** 2
    return max(2.0, DEFAULT_MIN_AREA_PX_640 * scale), DEFAULT_MAX_AREA_PX_640 * scale


@functools.cache
def _default_model() -> ColorModel:
    """The blue prior (its lookup table is built once)."""
    return ColorModel()


def detect_markers(rgb: np.ndarray, *, color_model: ColorModel | None = None,
                   min_area_px: float | None = None, max_area_px: float | None = None,
                   max_aspect: float = 3.0, min_fill: float = 0.3,
                   threshold: float = 0.5) -> Detections:
    """Find marker-coloured blobs in an (H, W, 3) uint8 RGB image.

    Steps: score = colour model; mask = score ≥ ``threshold``; 3×3 opening;
    8-connected components; keep components with ``min_area_px ≤ area ≤
    max_area_px`` (defaults scale with the image width, see
    :func:`default_area_limits_px`), bounding-box aspect ≤ ``max_aspect`` and
    area / bounding-box area ≥ ``min_fill``. Centroid = score-weighted mean of
    the component's pixels dilated by one pixel.
    """
    rgb = np.asarray(rgb)
    if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
        raise ValueError(f"rgb must be an (H, W, 3) uint8 image, got {rgb.shape} {rgb.dtype}")
    model = color_model if color_model is not None else _default_model()
    h, w = rgb.shape[:2]
    lo, hi = default_area_limits_px(w)
    min_area = lo if min_area_px is None else float(min_area_px)
    max_area = hi if max_area_px is None else float(max_area_px)

    score = model.score(rgb)
    mask = (score >= threshold).astype(np.uint8)
    mask = cv2.morphologyEx(mask, cv2.MORPH_OPEN, cv2.getStructuringElement(cv2.MORPH_CROSS, (3, 3)))
    n, labels, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8, ltype=cv2.CV_32S)
    if n <= 1:
        return Detections.empty()
    bw = stats[1:, cv2.CC_STAT_WIDTH].astype(float)
    bh = stats[1:, cv2.CC_STAT_HEIGHT].astype(float)
    area = stats[1:, cv2.CC_STAT_AREA].astype(float)
    aspect = np.maximum(bw, bh) / np.minimum(bw, bh)
    keep = (area >= min_area) & (area <= max_area) & (aspect <= max_aspect) & (area / (bw * bh) >= min_fill)
    if not np.any(keep):
        return Detections.empty()
    # Relabel kept components 1..m (others 0), grow by one pixel, weight by score.
    remap = np.zeros(n, dtype=np.uint16)
    kept_ids = np.flatnonzero(keep) + 1
    remap[kept_ids] = np.arange(1, len(kept_ids) + 1, dtype=np.uint16)
    grown = cv2.dilate(remap[labels], np.ones((3, 3), np.uint8))
    rows, cols = np.nonzero(grown)
    lab = grown[rows, cols].astype(np.intp)
    wgt = score[rows, cols].astype(float)
    m = len(kept_ids) + 1
    sw = np.bincount(lab, weights=wgt, minlength=m)[1:]
    su = np.bincount(lab, weights=wgt * cols, minlength=m)[1:]
    sv = np.bincount(lab, weights=wgt * rows, minlength=m)[1:]
    centroids = np.stack([su / sw, sv / sw], axis=1)
    mean_score = sw / np.maximum(area[keep], 1.0)
    return Detections(centroids_px=centroids, areas_px=area[keep], scores=np.clip(mean_score, 0.0, 1.0))
