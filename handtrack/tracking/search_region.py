"""Search region: the image box in which the next frame's blobs can be markers of the tracked hand."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from handtrack.model.camera import project
from handtrack.tracking.validation import require_fraction, require_non_negative, require_positive

__all__ = ["SearchRegionConfig", "SearchRegion"]


@dataclass(frozen=True)
class SearchRegionConfig:
    """Options of the search box (see :meth:`SearchRegion.box`).

    ``enabled`` False: always the whole image. ``margin_px`` at 640 px image width;
    ``sigmas`` × the largest predicted marker σ; ``full_every`` frames the whole image is searched
    (0: never forced); ``max_share`` of the image above which the box is not worth it.
    """

    enabled: bool = True
    margin_px: float = 40.0
    sigmas: float = 4.0
    full_every: int = 30
    max_share: float = 0.6

    def __post_init__(self) -> None:
        require_non_negative(self, "margin_px", "sigmas", "full_every")
        require_fraction(self, "max_share")
        require_positive(self, "max_share")


class SearchRegion:
    """Remembers the last confident frame's projected markers and turns them into a search box."""

    def __init__(self, intrinsics, config: SearchRegionConfig = SearchRegionConfig()) -> None:
        self.config = config
        self.intrinsics = intrinsics
        self._basis: tuple[np.ndarray, float, float] | None = None   # (21, 2) px, σ px, motion px

    def forget(self) -> None:
        """No confident track: the next box is the whole image."""
        self._basis = None

    def remember(self, markers_cam_mm: np.ndarray, S_px2: np.ndarray, wrist_velocity_cam_mm_s: np.ndarray,
                 fps: float) -> None:
        """Keep what :meth:`box` needs after a confidently tracked frame: the markers ``markers_cam_mm``
        (21, 3), their predicted innovation covariances ``S_px2`` (21, 2, 2) and the wrist's velocity
        in the camera frame (its image motion over one frame: a fast hand moves further than its σ says).
        """
        self._basis = None
        P = markers_cam_mm
        if not np.all(P[:, 2] > 1.0):
            return
        intr = self.intrinsics
        uv = project(P, intr)
        sigma = float(np.sqrt(np.max(S_px2[:, 0, 0] + S_px2[:, 1, 1])))
        v_cam = wrist_velocity_cam_mm_s
        z = float(np.min(P[:, 2]))
        motion_px = float(np.hypot(v_cam[0], v_cam[1])) / fps * intr.fx / z
        self._basis = (uv, sigma, motion_px)

    def box(self, n_steps: int, *, reacquiring: bool) -> tuple[float, float, float, float] | None:
        """``(u0, v0, u1, v1)`` px, or None for the whole image.

        The box around the remembered markers (hidden ones included: they may reappear), widened by
        ``margin_px`` (scaled to the image width) + ``sigmas`` × σ + the wrist's image motion. None
        while re-acquiring or without a remembered frame, every ``full_every`` steps, and when the box
        would cover more than ``max_share`` of the image.
        """
        cfg = self.config
        if (not cfg.enabled or self._basis is None or reacquiring
                or (cfg.full_every > 0 and n_steps % cfg.full_every == 0)):
            return None
        uv, sigma_px, motion_px = self._basis
        W, H = float(self.intrinsics.width), float(self.intrinsics.height)
        margin = cfg.margin_px * W / 640.0 + cfg.sigmas * sigma_px + motion_px
        u0, v0 = np.nanmin(uv, axis=0) - margin
        u1, v1 = np.nanmax(uv, axis=0) + margin
        u0, v0, u1, v1 = max(u0, 0.0), max(v0, 0.0), min(u1, W), min(v1, H)
        if not (u1 > u0 and v1 > v0) or (u1 - u0) * (v1 - v0) > cfg.max_share * W * H:
            return None
        return float(u0), float(v0), float(u1), float(v1)
