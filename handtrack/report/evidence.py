"""What the report says about evidence: which ROM extremes were only inferred, by how much they may be
off, and whether a session was measured at all (``joints/evidence``, docs/output-format.md#evidence).

A joint's minimum (maximum) is *inferred* when, at the frame where the tracked angle reached it, the
joint had evidence 2 (nothing measured it: the prior held it). Its bound is
``OFF_BY_STD_FACTOR × joints/angles_std`` at that frame — about a 95 % interval of the posterior, an
honest bound only as far as the filter's std is (a hidden joint's std is its prior's).
"""

from __future__ import annotations

__all__ = ["LOW_EVIDENCE_SHARE", "OFF_BY_STD_FACTOR", "RomEvidence", "rom_evidence"]

from dataclasses import dataclass

import numpy as np

from handtrack.io.trackio import TrackData
from handtrack.model.conventions import N_JOINTS
from handtrack.tracking.estimate import EVIDENCE_PRIOR

OFF_BY_STD_FACTOR = 2.0
# A session whose joints were measured (evidence < 2) in fewer than this share of joint-frames says so.
LOW_EVIDENCE_SHARE = 0.5


@dataclass(frozen=True)
class RomEvidence:
    """Per joint (17,): ``min_inferred``/``max_inferred`` the extreme was reached while the joint was
    not measured; ``min_off_by_deg``/``max_off_by_deg`` the bound there (NaN where measured);
    ``measured_share`` of frames with evidence < 2; ``measured_*_deg`` the file's ``rom/measured_*``.
    ``known`` False: the file records no evidence (every flag False, shares and bounds NaN)."""

    known: bool
    min_inferred: np.ndarray
    max_inferred: np.ndarray
    min_off_by_deg: np.ndarray
    max_off_by_deg: np.ndarray
    measured_share: np.ndarray
    measured_min_deg: np.ndarray
    measured_max_deg: np.ndarray
    measured_range_deg: np.ndarray

    @property
    def inferred(self) -> np.ndarray:
        """(17,) bool: an extreme of the range was inferred."""
        return self.min_inferred | self.max_inferred

    @property
    def off_by_deg(self) -> np.ndarray:
        """(17,) the larger bound of the inferred extremes (NaN where none is inferred)."""
        lo = np.where(self.min_inferred, self.min_off_by_deg, -np.inf)
        hi = np.where(self.max_inferred, self.max_off_by_deg, -np.inf)
        out = np.maximum(lo, hi)
        return np.where(np.isfinite(out), out, np.nan)

    @property
    def session_share(self) -> float:
        """Share of joint-frames measured (NaN when unknown or no frames)."""
        return float(np.mean(self.measured_share)) if self.known and np.isfinite(self.measured_share).all() \
            else float("nan")

    @property
    def little_evidence(self) -> bool:
        """The session's joints were mostly held by the prior (:data:`LOW_EVIDENCE_SHARE`)."""
        return bool(self.session_share < LOW_EVIDENCE_SHARE)


def _extreme_frames(angles_deg: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(17,) frame of each joint's min and max (NaN ignored) and whether the joint has a finite value."""
    finite = np.isfinite(angles_deg)
    has = finite.any(axis=0)
    lo = np.argmin(np.where(finite, angles_deg, np.inf), axis=0)
    hi = np.argmax(np.where(finite, angles_deg, -np.inf), axis=0)
    return lo, hi, has


def rom_evidence(track: TrackData) -> RomEvidence:
    """The evidence behind each joint's range of motion in ``track``."""
    nan = np.full(N_JOINTS, np.nan)
    none = np.zeros(N_JOINTS, dtype=bool)
    measured = (track.rom_measured_min_deg, track.rom_measured_max_deg, track.rom_measured_range_deg)
    if track.evidence is None or track.n_frames == 0:
        return RomEvidence(track.evidence is not None, none, none, nan, nan, nan, *measured)
    prior = track.evidence == EVIDENCE_PRIOR
    lo, hi, has = _extreme_frames(track.angles_deg)
    cols = np.arange(N_JOINTS)
    min_inferred, max_inferred = prior[lo, cols] & has, prior[hi, cols] & has
    std = track.angles_std_deg
    return RomEvidence(
        True, min_inferred, max_inferred,
        np.where(min_inferred, OFF_BY_STD_FACTOR * std[lo, cols], np.nan),
        np.where(max_inferred, OFF_BY_STD_FACTOR * std[hi, cols], np.nan),
        np.mean(~prior, axis=0), *measured)
