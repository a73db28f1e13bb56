"""Clutter model: the association prior from a detection model, the map of static clutter, and the map of
moving clutter (blobs followed from frame to frame that keep being clutter: a rolling bead, a hovering one,
a pen waved over the hand)."""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from handtrack.model.conventions import N_MARKERS
from handtrack.tracking.association import AssociationConfig
from handtrack.tracking.blob_tracks import BlobTracks
from handtrack.tracking.validation import require_at_least, require_fraction, require_non_negative, require_positive

__all__ = ["ClutterConfig", "ClutterPrior", "MOVING_CERTAIN", "MOVING_DEPTH_SIGMA_MM", "MOVING_GATE_PX", "MOVING_MIN_FRAMES", "MOVING_PRIOR_FRAMES",
           "MOVING_SIGMA_PX", "MOVING_SIGMA_SPEED", "MovingClutterMap", "StaticClutterMap", "combine_log_ratios"]

# The moving-clutter map (MovingClutterMap): blobs followed within MOVING_GATE_PX (+ half their speed in
# px/frame); a track is used after MOVING_MIN_FRAMES certified frames, weighted n / (n + MOVING_PRIOR_FRAMES),
# its density spread MOVING_SIGMA_PX + MOVING_SIGMA_SPEED x its speed around its predicted position.
MOVING_GATE_PX = 6.0
MOVING_MIN_FRAMES = 3
MOVING_PRIOR_FRAMES = 1.0
MOVING_SIGMA_PX = 1.5
MOVING_SIGMA_SPEED = 0.3
MOVING_DEPTH_SIGMA_MM = 8.0  # a tracked clutter blob's next depth reading: its last one ± this
MOVING_CERTAIN = 0.99        # clutter posterior that certifies a blob even inside a hidden marker's gate
MOVING_COAST_FRAMES = 15     # default ClutterConfig.moving_coast_frames: 0.5 s at 30 fps
MOVING_COAST_MIN_COUNT = 10  # a track coasts only when certified clutter this often (net of frames taken)
MOVING_COAST_MIN_SPEED_PX = 1.0  # ... and moves at least this (px/frame): a still one is the static map's
MOVING_COAST_SIGMA_PX = 0.5  # a coasting track's spread grows by this per missed frame, its gate by twice it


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
    Moving map (:class:`MovingClutterMap`, its constants ``MOVING_*``): ``moving_map`` on/off; an established
    moving track missed for up to ``moving_coast_frames`` frames is kept, coasting (0: dropped after 3 as any
    other).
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
    moving_map: bool = True
    moving_coast_frames: int = MOVING_COAST_FRAMES

    def __post_init__(self) -> None:
        require_non_negative(self, "rate_init", "rate_min", "static_radius_px", "static_min_frames",
                             "static_prior_frames", "static_forget_frames", "moving_coast_frames")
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


def combine_log_ratios(*ratios: np.ndarray | None) -> np.ndarray | None:
    """The larger of several clutter maps' log density ratios at each blob (None ones skipped): a static
    item is followed by the moving map too, and must not count twice."""
    given = [r for r in ratios if r is not None]
    if not given:
        return None
    return given[0] if len(given) == 1 else np.maximum.reduce(given)


class MovingClutterMap:
    """Moving clutter (a bead rolling or hovering, an object waved over the hand): every blob is followed
    from frame to frame (:class:`BlobTracks`); a track's count is the frames its blob was *certified*
    clutter (labelled clutter while no free marker's gate held it, as for the static map). An established
    track (count ≥ MOVING_MIN_FRAMES) spreads clutter density around where it will be next,
    N(p + v, σ_t² I) with σ_t = MOVING_SIGMA_PX + MOVING_SIGMA_SPEED |v| and the weight
    q = n / (n + MOVING_PRIOR_FRAMES): the density ratio is 1 + A Σ_t q_t N(y; p̂_t, σ_t²). So a blob
    that moves unlike any marker stays clutter as it crosses the hand, and a marker it covers is coasted
    (no measurement) rather than re-associated to it. A track whose blob is taken as a marker loses one
    count per frame (a blob that was clutter for many frames and is then taken is more likely a capture
    than a marker reappearing exactly there). A well-established moving track (count ≥ MOVING_COAST_MIN_COUNT,
    speed ≥ MOVING_COAST_MIN_SPEED_PX) whose blob vanishes (a bead rolling under the hand, behind the pen)
    coasts on its velocity for up to ``moving_coast_frames`` frames, σ_t growing by MOVING_COAST_SIGMA_PX per
    missed frame, and is continued only by a blob at its depth (±3 MOVING_DEPTH_SIGMA_MM, or without a
    reading): the bead that comes back — often in the hand's depth shadow, without a depth reading —
    continues its track as clutter instead of starting a new one that a hidden marker takes."""

    def __init__(self, image_area_px2: float, config: ClutterConfig = ClutterConfig()) -> None:
        self.config = config
        self.image_area_px2 = image_area_px2
        self.tracks = BlobTracks(gate_px=MOVING_GATE_PX, established_count=MOVING_COAST_MIN_COUNT,
                                 coast_frames=config.moving_coast_frames, coast_gate_px=2.0 * MOVING_COAST_SIGMA_PX,
                                 coast_depth_gate_mm=3.0 * MOVING_DEPTH_SIGMA_MM,
                                 coast_min_speed_px=MOVING_COAST_MIN_SPEED_PX)
        self._matched: np.ndarray | None = None

    def log_ratio(self, Y: np.ndarray, depth_mm: np.ndarray | None = None, *,
                  depth_range_mm: float = 3500.0, depth_outlier_prob: float = 0.1) -> np.ndarray | None:
        """(M,) log of the moving clutter's density ratio at each blob (None when nothing applies);
        also matches the blobs to the tracks for :meth:`update`.

        With blob depths ``depth_mm`` (M,): a blob continuing an established track with a depth
        reading is expected at that depth, N(z; z_t, MOVING_DEPTH_SIGMA_MM²) (outlier share
        ``depth_outlier_prob``), not anywhere in ``depth_range_mm`` as uniform clutter is — so a
        clutter track's depth is no evidence for a marker predicted at the same depth (a ball rolling
        where a hidden fingertip is predicted)."""
        cfg, tr = self.config, self.tracks
        if not cfg.moving_map:
            return None
        self._matched = tr.match(Y, depth_mm)
        use = tr.counts >= MOVING_MIN_FRAMES
        if len(Y) == 0 or not np.any(use):
            return None
        c = tr.predicted_px()[use]
        n = tr.counts[use]
        q = n / (n + MOVING_PRIOR_FRAMES)
        var = (MOVING_SIGMA_PX + MOVING_SIGMA_SPEED * np.linalg.norm(tr.velocity_px[use], axis=1)
               + MOVING_COAST_SIGMA_PX * tr.n_missed[use]) ** 2
        d2 = ((Y[:, None, :] - c[None, :, :]) ** 2).sum(axis=2)
        g = np.exp(-0.5 * d2 / var[None, :]) / (2.0 * np.pi * var[None, :])
        # a coasting track (its wide spread reaching the blobs around) that a blob continues explains that
        # blob only: one thing, one blob
        idx = np.flatnonzero(use)
        m = self._matched
        continued = np.zeros(len(tr), dtype=bool)
        continued[m[m >= 0]] = True
        only = continued[idx] & (tr.n_missed[idx] > 0)
        if np.any(only):
            g[:, only] *= m[:, None] == idx[None, only]
        dens = g @ q
        out = np.log1p(self.image_area_px2 * dens)
        if depth_mm is not None:
            m = self._matched
            z = np.asarray(depth_mm, dtype=float)
            ok = m >= 0
            ok[ok] &= use[m[ok]]
            zt = np.where(ok, tr.depth_mm[np.maximum(m, 0)], np.nan)
            ok &= np.isfinite(z) & np.isfinite(zt)
            if ok.any():
                sd = MOVING_DEPTH_SIGMA_MM
                gauss = np.exp(-0.5 * ((z[ok] - zt[ok]) / sd) ** 2) / (np.sqrt(2.0 * np.pi) * sd)
                out[ok] += np.log((1.0 - depth_outlier_prob) * gauss * depth_range_mm + depth_outlier_prob)
        return out

    def update(self, Y: np.ndarray, labels: np.ndarray, m2: np.ndarray | None, gate: float | np.ndarray,
               in_view: np.ndarray, *, certify: bool, clutter_posterior: np.ndarray | None = None,
               depth_mm: np.ndarray | None = None) -> None:
        """Learn from one frame (the arguments of :meth:`StaticClutterMap.update`); a blob labelled clutter
        whose ``clutter_posterior`` (M,) is at least MOVING_CERTAIN is certified too, even inside the gate
        of a hidden marker (the gates of markers hidden for long are wide: the blob moving through them
        would otherwise never be learnt)."""
        if not self.config.moving_map:
            return
        tr = self.tracks
        matched = (self._matched if self._matched is not None and len(self._matched) == len(Y)
                   else tr.match(Y, depth_mm))
        self._matched = None
        index = tr.advance(Y, matched, depth_mm)
        if len(Y):
            taken = index[labels > 0]
            tr.counts[taken] = np.maximum(tr.counts[taken] - 1.0, 0.0)
            if certify and m2 is not None:
                taken = np.zeros(N_MARKERS, dtype=bool)
                taken[labels[labels > 0] - 1] = True
                could_be = (m2 <= gate) & in_view[None, :] & ~taken[None, :]
                cert = (labels == 0) & ~could_be.any(axis=1)
                if clutter_posterior is not None and len(clutter_posterior) == len(Y):
                    cert |= (labels == 0) & (clutter_posterior >= MOVING_CERTAIN)
                tr.counts[index[cert]] += 1.0
        tr.prune()
