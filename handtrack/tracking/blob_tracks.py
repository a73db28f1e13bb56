"""Blob tracks: every blob followed from frame to frame with a constant-velocity prediction in pixels.

A blob of this frame continues the track whose prediction p̂ = p + v is nearest, within
``gate_px`` + ``gate_speed_factor`` |v| (the assignment of least total squared distance, each used once); the track's
velocity is then smoothed, ``v ← v + α (y − p − v)``. A blob that continues no track starts one
(v = 0); a track with no blob for ``max_missed`` frames is dropped — an *established* moving one (its ``counts``
at least ``established_count``, its speed at least ``coast_min_speed_px``) only after ``coast_frames``: a blue
thing that passes behind the hand for a moment comes back as the same track. While a track is missed its prediction coasts on its velocity and its gate grows
by ``coast_gate_px`` per missed frame (the extrapolation's error grows with the time). The tracks know nothing of
markers: the moving-clutter map (:class:`~handtrack.tracking.clutter.MovingClutterMap`) counts, per
track, the frames its blob was certified clutter.
"""

from __future__ import annotations

__all__ = ["BlobTracks"]

import numpy as np
from scipy.optimize import linear_sum_assignment


class BlobTracks:
    """Positions ``positions_px`` (T, 2), velocities ``velocity_px`` (T, 2) px/frame, ``n_missed`` (T,)
    frames without a blob, the last depth reading ``depth_mm`` (T,) (NaN: none yet), and one extra
    per-track array ``counts`` (T,) the owner may use."""

    def __init__(self, *, gate_px: float = 6.0, gate_speed_factor: float = 0.5, velocity_gain: float = 0.5,
                 max_missed: int = 3, max_tracks: int = 200, established_count: float = np.inf,
                 coast_frames: int = 3, coast_gate_px: float = 0.0, coast_depth_gate_mm: float = np.inf,
                 coast_min_speed_px: float = 0.0) -> None:
        self.gate_px, self.gate_speed_factor = gate_px, gate_speed_factor
        self.velocity_gain, self.max_missed, self.max_tracks = velocity_gain, max_missed, max_tracks
        self.established_count, self.coast_frames, self.coast_gate_px = established_count, coast_frames, coast_gate_px
        self.coast_depth_gate_mm, self.coast_min_speed_px = coast_depth_gate_mm, coast_min_speed_px
        self.positions_px = np.zeros((0, 2))
        self.velocity_px = np.zeros((0, 2))
        self.n_missed = np.zeros(0, dtype=np.int64)
        self.counts = np.zeros(0)
        self.depth_mm = np.zeros(0)

    def __len__(self) -> int:
        return len(self.n_missed)

    def predicted_px(self) -> np.ndarray:
        """(T, 2) where each track's blob is expected in the next frame: p + v."""
        return self.positions_px + self.velocity_px

    def match(self, Y: np.ndarray, depth_mm: np.ndarray | None = None) -> np.ndarray:
        """(M,) the track each blob of ``Y`` (M, 2) continues, −1 for none (no state changes). With the blobs'
        depth readings ``depth_mm`` (M,), a blob does not continue a *coasting* track (missed last frame) whose
        last reading differs by more than ``coast_depth_gate_mm``: what comes back where a hidden thing
        was is that thing only if it is at its depth (a finger that covered a bead is not the bead)."""
        out = np.full(len(Y), -1, dtype=np.int64)
        if len(Y) == 0 or len(self) == 0:
            return out
        p = self.predicted_px()
        d2 = ((Y[:, None, :] - p[None, :, :]) ** 2).sum(axis=2)
        gate = (self.gate_px + self.gate_speed_factor * np.linalg.norm(self.velocity_px, axis=1)
                + self.coast_gate_px * self.n_missed)
        inside = d2 <= (gate ** 2)[None, :]
        if depth_mm is not None and np.any(self.n_missed > 0):
            z = np.asarray(depth_mm, dtype=float)
            with np.errstate(invalid="ignore"):
                other = np.abs(z[:, None] - self.depth_mm[None, :]) > self.coast_depth_gate_mm   # NaN: False
            inside &= ~(other & (self.n_missed > 0)[None, :])
        rows = np.flatnonzero(inside.any(axis=1))
        if len(rows) == 0:
            return out
        cost = np.where(inside[rows], d2[rows], 1e12)
        r, t = linear_sum_assignment(cost)
        ok = inside[rows[r], t]
        out[rows[r[ok]]] = t[ok]
        return out

    def advance(self, Y: np.ndarray, matched: np.ndarray, depth_mm: np.ndarray | None = None) -> np.ndarray:
        """Move the tracks to this frame's blobs ``Y`` with their ``matched`` tracks (:meth:`match`) and
        depth readings ``depth_mm`` (M,) (NaN: none, the track keeps its last); returns (M,) each blob's
        track index after the update (new tracks for the unmatched blobs)."""
        has = matched >= 0
        t = matched[has]
        z = np.full(len(Y), np.nan) if depth_mm is None else np.asarray(depth_mm, dtype=float)
        self.depth_mm[t] = np.where(np.isfinite(z[has]), z[has], self.depth_mm[t])
        innov = Y[has] - self.positions_px[t] - self.velocity_px[t]
        self.velocity_px[t] += self.velocity_gain * innov
        self.positions_px[t] = Y[has]
        seen = np.zeros(len(self), dtype=bool)
        seen[t] = True
        self.n_missed = np.where(seen, 0, self.n_missed + 1)
        self.positions_px[~seen] += self.velocity_px[~seen]          # coast the unseen ones
        new = np.flatnonzero(~has)
        index = matched.copy()
        index[new] = len(self) + np.arange(len(new))
        self.positions_px = np.concatenate([self.positions_px, Y[new]])
        self.velocity_px = np.concatenate([self.velocity_px, np.zeros((len(new), 2))])
        self.n_missed = np.concatenate([self.n_missed, np.zeros(len(new), dtype=np.int64)])
        self.counts = np.concatenate([self.counts, np.zeros(len(new))])
        self.depth_mm = np.concatenate([self.depth_mm, z[new]])
        return index

    def prune(self) -> None:
        """Drop tracks missed for more than ``max_missed`` frames (established ones: ``coast_frames``); keep at
        most ``max_tracks`` (highest counts)."""
        coasts = (self.counts >= self.established_count) & (
            np.linalg.norm(self.velocity_px, axis=1) >= self.coast_min_speed_px)
        keep = self.n_missed <= np.where(coasts, max(self.coast_frames, self.max_missed), self.max_missed)
        if np.count_nonzero(keep) > self.max_tracks:
            keep &= self.counts >= np.sort(self.counts[keep])[-self.max_tracks]
        if not np.all(keep):
            self.positions_px, self.velocity_px = self.positions_px[keep], self.velocity_px[keep]
            self.n_missed, self.counts, self.depth_mm = self.n_missed[keep], self.counts[keep], self.depth_mm[keep]
