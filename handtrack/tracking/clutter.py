"""Clutter model: the association prior from a detection model, and the map of static clutter."""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from handtrack.model.conventions import N_MARKERS
from handtrack.tracking.association import AssociationConfig
from handtrack.tracking.validation import require_at_least, require_fraction, require_non_negative, require_positive

__all__ = ["ClutterConfig", "ClutterPrior", "StaticClutterMap"]


@dataclass(frozen=True)
class ClutterConfig:
    """Options of the clutter model.

    Prior (:class:`ClutterPrior`): ``adaptive`` on/off, the clutter rate λ starts at ``rate_init``,
    is a running mean over ``rate_frames`` and at least ``rate_min``; ``detection_prob`` P_D of a
    marker seen in the last frame, ``detection_prob_hidden`` of one that was not.
    Map (:class:`StaticClutterMap`): ``static_map`` on/off, items ``static_radius_px`` apart, spread
    ``static_sigma_px``, used after ``static_min_frames`` certified frames with the prior weight
    ``static_prior_frames``, dropped after ``static_forget_frames`` searched frames without a blob,
    at most ``static_max_items``.
    """

    adaptive: bool = True
    rate_init: float = 4.0
    rate_min: float = 0.5
    rate_frames: float = 30.0
    detection_prob: float = 0.9
    detection_prob_hidden: float = 0.3
    static_map: bool = True
    static_radius_px: float = 3.0
    static_sigma_px: float = 2.0
    static_min_frames: int = 5
    static_prior_frames: float = 10.0
    static_forget_frames: int = 60
    static_max_items: int = 200

    def __post_init__(self) -> None:
        require_non_negative(self, "rate_init", "rate_min", "static_radius_px", "static_min_frames",
                             "static_prior_frames", "static_forget_frames")
        require_at_least(self, "rate_frames", 1.0)
        require_fraction(self, "detection_prob", "detection_prob_hidden")
        require_positive(self, "static_sigma_px", "static_max_items")


class ClutterPrior:
    """Association priors from a detection model (``adaptive``): blobs are Poisson clutter of rate λ
    (a running mean of the blobs called clutter, at least ``rate_min``) plus the markers in view,
    each detected with probability P_D,j — ``detection_prob`` if it was associated in the last frame,
    ``detection_prob_hidden`` if not (occlusion persists: a marker hidden behind an object or a fist
    is likely still hidden, and the clutter next to it should not be taken for it). A blob's prior is
    then clutter λ / (λ + Σ P_D) and marker j P_D,j / (λ + Σ P_D): a clean scene favours markers, a
    cluttered one asks for a closer match. While re-acquiring p(clutter) is at most the recovery's
    ``p_clutter`` and all markers weigh the same."""

    def __init__(self, association: AssociationConfig, reacquire_p_clutter: float,
                 config: ClutterConfig = ClutterConfig()) -> None:
        self.config = config
        self.association = association
        self.reacquire_p_clutter = reacquire_p_clutter
        self._reacquire = replace(association, p_clutter=reacquire_p_clutter)
        self.rate = config.rate_init
        self.associated_prev = np.ones(N_MARKERS, dtype=bool)

    def association_config(self, in_view: np.ndarray, *,
                           reacquiring: bool) -> tuple[AssociationConfig, np.ndarray | None]:
        """The association options of this frame and the markers' prior weights (21,) (None: equal)."""
        cfg = self.config
        if not cfg.adaptive:
            return (self._reacquire if reacquiring else self.association), None
        pd = np.where(self.associated_prev | reacquiring, cfg.detection_prob, cfg.detection_prob_hidden)
        pd *= in_view
        lam = max(self.rate, cfg.rate_min)
        p = lam / (lam + max(float(pd.sum()), 1e-9))
        if reacquiring:
            p = min(p, self.reacquire_p_clutter)
        return replace(self.association, p_clutter=min(max(float(p), 1e-3), 0.5)), pd

    def learn(self, n_clutter: int) -> None:
        """One confidently tracked frame with ``n_clutter`` blobs called clutter."""
        self.rate += (n_clutter - self.rate) / self.config.rate_frames


class StaticClutterMap:
    """Static clutter items (physically: the table and what lies on it do not move): positions (S, 2)
    px, frames certified as clutter, frames since a blob was last there."""

    def __init__(self, image_area_px2: float, config: ClutterConfig = ClutterConfig()) -> None:
        self.config = config
        self.image_area_px2 = image_area_px2
        self.positions_px = np.zeros((0, 2))
        self.n_certified = np.zeros(0)
        self.n_missed = np.zeros(0)

    def log_ratio(self, Y: np.ndarray) -> np.ndarray | None:
        """(M,) log of the clutter density at each blob relative to uniform clutter (1 / area).

        Clutter is uniform plus the static items: item s with q_s = n_s / (n_s + ``static_prior_frames``)
        — the share of frames it was certified as clutter — spreads N(c_s, σ² I) around its position,
        so the density ratio is 1 + A Σ_s q_s N(y; c_s, σ² I). Items certified in fewer than
        ``static_min_frames`` frames are ignored. A marker that passes over such an item needs its
        depth to match to win it. None when nothing applies.
        """
        cfg = self.config
        if not cfg.static_map or len(Y) == 0 or len(self.n_certified) == 0:
            return None
        use = self.n_certified >= cfg.static_min_frames
        if not np.any(use):
            return None
        c, n = self.positions_px[use], self.n_certified[use]
        q = n / (n + cfg.static_prior_frames)
        var = cfg.static_sigma_px ** 2
        dx = Y[:, 0, None] - c[None, :, 0]
        dy = Y[:, 1, None] - c[None, :, 1]
        dens = np.exp(-0.5 * (dx * dx + dy * dy) / var) / (2.0 * np.pi * var) @ q
        return np.log1p(self.image_area_px2 * dens)

    def update(self, Y: np.ndarray, labels: np.ndarray, m2: np.ndarray | None, gate: float | np.ndarray,
               in_view: np.ndarray, *, certify: bool, roi: tuple[float, float, float, float] | None = None) -> None:
        """Learn from one frame: blobs ``Y`` (M, 2), their ``labels`` (M,) (marker + 1, 0 clutter), Mahalanobis²
        ``m2`` (M, 21) against the ``gate``, markers ``in_view`` (21,).

        A blob is *certified* clutter (only when ``certify``) when it was labelled clutter and every
        in-view marker whose gate it falls in took another blob (so it cannot be a hidden marker).
        A certified blob within ``static_radius_px`` of an item counts one more frame for it (its
        position follows slowly), else starts an item; an item with no blob within the radius for
        ``static_forget_frames`` frames in which its place was searched (``roi``) is dropped.
        """
        S = len(self.n_certified)
        near = np.zeros((len(Y), S), dtype=bool)
        d2 = None
        if S and len(Y):
            dx = Y[:, 0, None] - self.positions_px[None, :, 0]
            dy = Y[:, 1, None] - self.positions_px[None, :, 1]
            d2 = dx * dx + dy * dy
            near = d2 <= self.config.static_radius_px ** 2
        if S:
            self._count_misses(near, roi)
        if certify and len(Y) and m2 is not None:
            taken = np.zeros(N_MARKERS, dtype=bool)
            taken[labels[labels > 0] - 1] = True
            could_be = (m2 <= gate) & in_view[None, :] & ~taken[None, :]      # NaN m² (nn rule): False
            self._certify(Y, (labels == 0) & ~could_be.any(axis=1), near, d2)
        self._prune()

    def _count_misses(self, near: np.ndarray, roi) -> None:
        miss = np.where(near.any(axis=0), 0.0, self.n_missed + 1)
        if roi is not None:    # an item outside the box was not looked for: it keeps its count
            c = self.positions_px
            searched = (c[:, 0] >= roi[0]) & (c[:, 0] < roi[2]) & (c[:, 1] >= roi[1]) & (c[:, 1] < roi[3])
            miss = np.where(searched, miss, self.n_missed)
        self.n_missed = miss

    def _certify(self, Y: np.ndarray, cert: np.ndarray, near: np.ndarray, d2: np.ndarray | None) -> None:
        new = cert
        if len(self.n_certified) and cert.any():
            d2c = np.where(near, d2, np.inf)
            nearest = np.argmin(d2c, axis=1)
            has = near[np.arange(len(Y)), nearest] & cert
            i, s_ = np.flatnonzero(has), nearest[has]
            np.add.at(self.n_certified, s_, 1.0)
            np.add.at(self.positions_px, s_, 0.2 * (Y[i] - self.positions_px[s_]))
            new = cert & ~near.any(axis=1)
        if new.any():
            self.positions_px = np.concatenate([self.positions_px, Y[new]])
            self.n_certified = np.concatenate([self.n_certified, np.ones(int(new.sum()))])
            self.n_missed = np.concatenate([self.n_missed, np.zeros(int(new.sum()))])

    def _prune(self) -> None:
        # forgotten: no blob there for static_forget_frames; a candidate not yet established that
        # flickers (absent 3 frames) is not static; at most static_max_items, the best-established kept
        cfg = self.config
        keep = (self.n_missed <= cfg.static_forget_frames) & (
            (self.n_certified >= cfg.static_min_frames) | (self.n_missed < 3))
        if np.count_nonzero(keep) > cfg.static_max_items:
            keep &= self.n_certified >= np.sort(self.n_certified[keep])[-cfg.static_max_items]
        if not np.all(keep):
            self.positions_px, self.n_certified, self.n_missed = (
                self.positions_px[keep], self.n_certified[keep], self.n_missed[keep])
