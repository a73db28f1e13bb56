"""Adaptive joint noise: the σ of each joint's random walk follows its observed correction rate."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from handtrack.tracking.validation import require_fraction, require_positive

__all__ = ["JointNoiseConfig", "JointNoise"]


@dataclass(frozen=True)
class JointNoiseConfig:
    """Covariance matching of η_θ (see :meth:`JointNoise.adapt`).

    σ_j stays within [``min_factor``, ``max_factor``] × the configured σ; ``attack`` and ``release``
    the running-mean rates when the squared correction rate is above / below the current σ².
    """

    adaptive: bool = True
    min_factor: float = 0.25
    max_factor: float = 1.0
    attack: float = 1.0
    release: float = 0.1

    def __post_init__(self) -> None:
        require_positive(self, "min_factor", "max_factor", "attack", "release")
        require_fraction(self, "attack", "release")
        if self.min_factor > self.max_factor:
            raise ValueError(f"JointNoiseConfig.min_factor must be <= max_factor ({self.max_factor!r}), "
                             f"got {self.min_factor!r}")


class JointNoise:
    """The adapted σ² per joint, (rad/s)², and its bounds from the configured σ ``sigma_rad_s`` (17,)."""

    def __init__(self, sigma_rad_s: np.ndarray, config: JointNoiseConfig = JointNoiseConfig()) -> None:
        self.config = config
        self.sd_lo = config.min_factor * sigma_rad_s
        self.sd_hi = config.max_factor * sigma_rad_s
        self.rate2 = self.sd_hi ** 2

    def sigma_rad_s(self) -> np.ndarray:
        """(17,) σ of η_θ for the next step: the adapted σ_j within their bounds."""
        sd = np.sqrt(self.rate2)
        np.maximum(sd, self.sd_lo, out=sd)
        np.minimum(sd, self.sd_hi, out=sd)
        return sd

    def reset(self, joints: np.ndarray | None = None) -> None:
        """Back to the upper bound (all joints, or the given indices): after a reset nothing is known."""
        if joints is None:
            self.rate2 = self.sd_hi ** 2
        else:
            self.rate2[joints] = self.sd_hi[joints] ** 2

    def adapt(self, correction_rad: np.ndarray, dt: float, seen: np.ndarray) -> None:
        """Covariance matching (Mehra; Mohamed & Schwarz 1999) per joint: for a random walk the
        filter is consistent when E[(θ⁺ − θ⁻)²] = σ_j² dt², so σ_j² follows a running mean of the
        squared correction rate of the joints seen this frame — fast (``attack``) when a finger starts
        moving, slowly (``release``) when it comes to rest. A still finger then jitters less; a hidden
        joint keeps its σ. ``seen`` (17,) the joints seen this frame."""
        cfg = self.config
        r2 = (correction_rad / dt) ** 2
        rate = np.where(r2 > self.rate2, cfg.attack, cfg.release)
        self.rate2 = np.where(seen, self.rate2 + rate * (r2 - self.rate2), self.rate2)
