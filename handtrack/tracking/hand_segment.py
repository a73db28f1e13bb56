"""Which depth pixels are the hand: a skin colour model learnt online and the per-pixel hand test of the
depth surface term's data-to-model residual (docs/tracker.md#depth-surface-term).

A pixel is a hand pixel when its depth point is above the table, not an occluder, not on a depth edge,
within ``reach_mm`` of the predicted skin, and its colour is skin. The colour feature is the brightness-free
chroma ``c = (ln((R + 1)/(G + 1)), ln((B + 1)/(G + 1)))`` (shading scales R, G, B alike); skin is a
Gaussian ``N(μ, Σ)`` in it, a pixel is skin when ``(c − μ)ᵀ Σ⁻¹ (c − μ) ≤ chi2``. The Gaussian is learnt
online from the pixels the model explains well (their depth point within ``learn_margin_mm`` of a capsule
that a marker measures, off depth edges): robust (median and MAD of each frame's samples) and blended
into the running estimate with weight ``learn_rate``. The orange grasped cylinder (ln R/G ≈ 1.0), blue
markers, pens and gloves (ln B/G > 0) lie far from skin (ln R/G ≈ 0.3, ln B/G ≈ −0.2) in this space.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from handtrack.tracking.validation import require_at_least, require_fraction, require_positive

__all__ = ["HandSegmentConfig", "SkinColour", "chroma"]


@dataclass(frozen=True)
class HandSegmentConfig:
    """``reach_mm``: a depth point farther than this from every free capsule is no candidate for the
    data-to-model residual; ``colour``: use the colour test (when the step has an image);
    ``skin_chi2`` the Mahalanobis² bound of a skin pixel; ``min_std`` the floor of the skin Gaussian's std per
    axis (sensor noise, misregistration); skin model learnt from pixels within ``learn_margin_mm`` of a
    measured capsule, ``learn_rate`` the weight of a frame's estimate, at least ``min_samples`` pixels per
    frame, every ``learn_every_frames`` frames (every frame until the model is ready); ``off_silhouette``:
    skin pixels off the predicted model's silhouette count as hand pixels (False: they are dropped as
    occluders, the rule without colour, and nearly no far point is left: docs/tracker.md#depth-surface-term)."""

    reach_mm: float = 40.0
    colour: bool = True
    off_silhouette: bool = True
    skin_chi2: float = 9.21            # 99 % of a 2-dof Gaussian
    min_std: float = 0.04
    learn_margin_mm: float = 4.0
    learn_rate: float = 0.2
    min_samples: int = 30
    learn_every_frames: int = 5

    def __post_init__(self) -> None:
        require_positive(self, "reach_mm", "skin_chi2", "min_std", "learn_margin_mm")
        require_fraction(self, "learn_rate")
        require_at_least(self, "min_samples", 1)
        require_at_least(self, "learn_every_frames", 1)


def chroma(rgb: np.ndarray) -> np.ndarray:
    """(n, 2) chroma ``(ln((R+1)/(G+1)), ln((B+1)/(G+1)))`` of ``rgb (n, 3)`` (uint8 or float 0–255)."""
    c = np.log(np.asarray(rgb, dtype=float).reshape(-1, 3) + 1.0)
    return np.column_stack([c[:, 0] - c[:, 1], c[:, 2] - c[:, 1]])


class SkinColour:
    """The running skin Gaussian in chroma space (:func:`chroma`); ``ready`` once one frame taught it."""

    def __init__(self, config: HandSegmentConfig = HandSegmentConfig()) -> None:
        self.config = config
        self.mean: np.ndarray | None = None
        self.cov: np.ndarray | None = None
        self.n_frames = 0

    @property
    def ready(self) -> bool:
        return self.mean is not None

    def due(self, frame_index: int) -> bool:
        """Learn on this frame? Every frame until ready, then every ``learn_every_frames``."""
        return not self.ready or frame_index % self.config.learn_every_frames == 0

    def learn(self, rgb_samples: np.ndarray) -> bool:
        """Blend one frame's robust estimate from ``rgb_samples (n, 3)`` (skin pixels, a few markers and
        edge pixels among them: median, then the mean and covariance of the samples within 3 MAD-σ).
        Returns False (and learns nothing) with fewer than ``min_samples``."""
        c = chroma(rgb_samples)
        if len(c) < self.config.min_samples:
            return False
        med = np.median(c, axis=0)
        mad = 1.4826 * np.median(np.abs(c - med), axis=0)
        keep = np.all(np.abs(c - med) <= 3.0 * np.maximum(mad, self.config.min_std), axis=1)
        if np.count_nonzero(keep) < self.config.min_samples:
            return False
        mu, cov = c[keep].mean(axis=0), np.cov(c[keep].T)
        if self.mean is None:
            self.mean, self.cov = mu, cov
        else:
            w = self.config.learn_rate
            self.mean = (1.0 - w) * self.mean + w * mu
            self.cov = (1.0 - w) * self.cov + w * cov
        self.n_frames += 1
        return True

    def is_skin(self, rgb_samples: np.ndarray) -> np.ndarray:
        """(n,) bool: Mahalanobis² of the chroma to the skin Gaussian ≤ ``skin_chi2`` (all True while not
        ready: no colour evidence yet)."""
        c = chroma(rgb_samples)
        if not self.ready:
            return np.ones(len(c), bool)
        cov = self.cov + np.eye(2) * self.config.min_std ** 2
        diff = c - self.mean
        m2 = np.einsum("ni,ij,nj->n", diff, np.linalg.inv(cov), diff)
        return m2 <= self.config.skin_chi2
