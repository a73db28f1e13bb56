"""Link checks in 3D: associated markers must keep the hand's link lengths, reach and rigid palm."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from handtrack.model.camera import backproject
from handtrack.model.conventions import CHAIN_MARKERS, CHAIN_NAMES, N_MARKERS, PALM_MARKERS
from handtrack.tracking.validation import require_non_negative

__all__ = ["LinkConfig", "LinkCheck"]


@dataclass(frozen=True)
class LinkConfig:
    """Options of :class:`LinkCheck`: ``enabled`` the chain check, a link of length L may be off by
    max(``tol_mm``, ``tol_rel`` L); ``palm_check`` the vote on the rigid palm, within ``palm_tol_mm``."""

    enabled: bool = True
    tol_mm: float = 12.0
    tol_rel: float = 0.3
    palm_check: bool = True
    palm_tol_mm: float = 12.0

    def __post_init__(self) -> None:
        require_non_negative(self, "tol_mm", "tol_rel", "palm_tol_mm")


class LinkCheck:
    """Pairs of markers whose 3D distance is bounded, [lo, hi] mm: the consecutive markers of each
    chain (a link length ± max(``tol_mm``, ``tol_rel`` L)), the markers two or three apart (at most
    the links between them: reach), and the 15 pairs of the rigid palm (± ``palm_tol_mm``)."""

    def __init__(self, geometry, intrinsics, config: LinkConfig = LinkConfig()) -> None:
        self.config = config
        self.intrinsics = intrinsics
        L = geometry.link_lengths_mm
        chains = [CHAIN_MARKERS[c] for c in CHAIN_NAMES]     # the row order of link_lengths_mm
        link = [(c[k], c[k + 1], L[n, k]) for n, c in enumerate(chains) for k in range(3)]
        reach = [(c[i], c[j], float(L[n, i:j].sum())) for n, c in enumerate(chains)
                 for i in range(4) for j in range(i + 2, 4)]
        palm = geometry.palm_points_w0()
        pa, pb = np.triu_indices(len(PALM_MARKERS), k=1)
        palm_L = np.linalg.norm(palm[pa] - palm[pb], axis=1)
        link_tol = [max(config.tol_mm, config.tol_rel * d) for _, _, d in link]
        self.pair_a = np.array([p[0] for p in link + reach] + list(np.array(PALM_MARKERS)[pa]))
        self.pair_b = np.array([p[1] for p in link + reach] + list(np.array(PALM_MARKERS)[pb]))
        self.pair_lo = np.r_[[d - t for (_, _, d), t in zip(link, link_tol)], np.full(len(reach), -np.inf),
                             palm_L - config.palm_tol_mm]
        self.pair_hi = np.r_[[d + t for (_, _, d), t in zip(link, link_tol)],
                             [d + config.tol_mm for _, _, d in reach], palm_L + config.palm_tol_mm]
        self.n_chain_pairs = len(link) + len(reach)

    def keep(self, Y: np.ndarray, blob_depth: np.ndarray, idx: np.ndarray, meas_idx: np.ndarray,
             m2: np.ndarray) -> np.ndarray:
        """keep (m,) bool for the associations marker ``idx`` ↔ blob ``meas_idx`` (``Y`` (M, 2) px,
        ``blob_depth`` (M,) mm, ``m2`` (M, 21) Mahalanobis²).

        A chain pair out of its bounds — a label shifted by one along a finger, a blob on the table
        taken for a marker — loses the member that fits its prediction worse (larger m²). Pairs
        without a depth reading pass."""
        pos = np.full((N_MARKERS, 3), np.nan)
        pos[idx] = backproject(Y[meas_idx], blob_depth[meas_idx], self.intrinsics)
        diff = pos[self.pair_a] - pos[self.pair_b]
        d = np.sqrt(np.einsum("ij,ij->i", diff, diff))
        bad = (d < self.pair_lo) | (d > self.pair_hi)               # NaN (no reading) → False
        n = self.n_chain_pairs
        keep = np.ones(len(idx), dtype=bool)
        bad_chain = bad[:n]
        if bad_chain.any():
            pos_of = np.full(N_MARKERS, -1)
            pos_of[idx] = np.arange(len(idx))
            a, b = self.pair_a[:n][bad_chain], self.pair_b[:n][bad_chain]
            ia, ib = pos_of[a], pos_of[b]
            worse_a = m2[meas_idx[ia], a] >= m2[meas_idx[ib], b]
            keep[np.where(worse_a, ia, ib)] = False
        if self.config.palm_check and bad[n:].any():
            keep &= ~self._off_palm(d[n:], bad[n:])[idx]
        return keep

    def _off_palm(self, d_palm: np.ndarray, bad_palm: np.ndarray) -> np.ndarray:
        """(21,) the palm markers on the wrong blob (clutter at the wrist, a sleeve): those whose 3D
        distances to most of the other palm markers (at least two) disagree with the model — a vote,
        so one wrong marker cannot make its correct neighbours fail."""
        n = self.n_chain_pairs
        a, b = self.pair_a[n:], self.pair_b[n:]
        valid = np.isfinite(d_palm)
        n_bad = np.bincount(a[bad_palm], minlength=N_MARKERS) + np.bincount(b[bad_palm], minlength=N_MARKERS)
        n_pairs = np.bincount(a[valid], minlength=N_MARKERS) + np.bincount(b[valid], minlength=N_MARKERS)
        return (n_bad >= 2) & (2 * n_bad > n_pairs)
