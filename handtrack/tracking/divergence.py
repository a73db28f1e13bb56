"""Divergence monitor: from each frame's NIS and association count, is the track still good?"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from handtrack.model.conventions import CHAIN_MARKERS, CHAIN_NAMES, N_MARKERS, PALM_MARKERS
from handtrack.tracking.estimate import STATUS_OK, STATUS_PREDICTED, STATUS_REACQUIRING, STATUS_RESET
from handtrack.tracking.validation import require_at_least, require_positive

__all__ = ["DivergenceConfig", "DivergenceMonitor", "Verdict", "chain_scores",
           "KEEP", "REACQUIRE", "REACQUIRE_KEEP_FINGERS", "RESET_FINGERS"]

# what the tracker has to do after a verdict
KEEP = "keep"                                  # nothing
REACQUIRE = "reacquire"                        # diverged: re-acquire, fingers back to the calibration pose
REACQUIRE_KEEP_FINGERS = "reacquire_keep"      # lost (markers hidden): re-acquire, fingers kept
RESET_FINGERS = "reset_fingers"                # only some fingers diverged: reset those

# palm, then the non-palm markers of each finger (thumb … little), for the per-finger divergence test
CHAIN_GROUPS: tuple[np.ndarray, ...] = (np.array(PALM_MARKERS),) + tuple(
    np.array([m for m in CHAIN_MARKERS[c] if m not in PALM_MARKERS]) for c in CHAIN_NAMES)


@dataclass(frozen=True)
class DivergenceConfig:
    """When is the track lost (see :class:`DivergenceMonitor`).

    NIS per dof above :meth:`DivergenceMonitor.nis_threshold` (``nis_adapt_factor`` × the median of
    the last ``nis_history_frames`` good frames, within [``nis_ratio_min``, ``nis_ratio_max``]) for
    ``nis_frames`` consecutive frames: diverged (only the guilty fingers are reset with
    ``finger_reset``); too few markers (the tracker's ``min_associated``) for ``lost_frames`` frames:
    lost. While
    re-acquiring, ``ok_frames`` consecutive good frames confirm the track.
    """

    nis_ratio_max: float = 6.0
    nis_ratio_min: float = 2.0
    nis_adapt_factor: float = 8.0
    nis_history_frames: int = 90
    nis_frames: int = 4
    lost_frames: int = 15
    ok_frames: int = 3
    finger_reset: bool = True

    def __post_init__(self) -> None:
        require_positive(self, "nis_ratio_max", "nis_ratio_min", "nis_adapt_factor")
        for name in ("nis_history_frames", "nis_frames", "lost_frames", "ok_frames"):
            require_at_least(self, name, 1)
        if self.nis_ratio_min > self.nis_ratio_max:
            raise ValueError(f"DivergenceConfig.nis_ratio_min must be <= nis_ratio_max "
                             f"({self.nis_ratio_max!r}), got {self.nis_ratio_min!r}")


@dataclass(frozen=True)
class Verdict:
    """The monitor's answer for one frame: the frame's ``status``, what to do (``action``: one of
    ``KEEP``, ``REACQUIRE``, ``REACQUIRE_KEEP_FINGERS``, ``RESET_FINGERS``) and, for the last, the
    ``fingers`` (chain names) whose own markers are inconsistent."""

    status: int
    action: str = KEEP
    fingers: tuple[str, ...] = ()


def chain_scores(labels: np.ndarray, m2: np.ndarray | None, blob_depth: np.ndarray | None,
                 z_mm: np.ndarray | None, z_var_mm2: np.ndarray | None) -> np.ndarray:
    """(6,) normalised innovation per dof (prior Mahalanobis² ``m2`` (M, 21) in 2D, plus the depth term
    (z − ẑ)² / σ² where a reading exists) of the associated markers of the palm and of each finger
    (the non-palm markers of its chain); NaN where none was associated (or ``m2`` is None)."""
    out = np.full(6, np.nan)
    if m2 is None or not np.any(labels > 0):
        return out
    i = np.flatnonzero(labels > 0)
    j = labels[i] - 1
    num = np.zeros(N_MARKERS)
    dof = np.zeros(N_MARKERS)
    num[j], dof[j] = m2[i, j], 2.0
    if blob_depth is not None and z_mm is not None and z_var_mm2 is not None:
        z = blob_depth[i]
        ok = np.isfinite(z)
        dz2 = (z[ok] - z_mm[j[ok]]) ** 2 / np.maximum(z_var_mm2[j[ok]], 1e-6)
        num[j[ok]] += dz2
        dof[j[ok]] += 1.0
    for g, members in enumerate(CHAIN_GROUPS):
        if np.any(dof[members] > 0):
            out[g] = float(num[members].sum() / dof[members].sum())
    return out


class DivergenceMonitor:
    """The track's health: runs of bad-NIS, too-few and good frames, the recent good NIS, the
    per-chain scores over the current bad run, and whether the track is being re-acquired."""

    def __init__(self, config: DivergenceConfig = DivergenceConfig(), *, min_associated: int = 3) -> None:
        self.config = config
        self.min_associated = min_associated
        self.reacquiring = False
        self.bad_nis_run = 0
        self.few_run = 0
        self.good_run = 0
        self._nis_history: deque[float] = deque(maxlen=config.nis_history_frames)
        self._chain_sum = np.zeros(6)           # summed over the current run of bad-NIS frames
        self._chain_n = np.zeros(6)

    def nis_threshold(self) -> float:
        """NIS per dof above which a frame counts as inconsistent: ``nis_adapt_factor`` × the median
        of the recent good frames, within [``nis_ratio_min``, ``nis_ratio_max``] (adapts to the
        actual noise of the sensor and scene; the fixed maximum applies until 10 frames are known)."""
        cfg = self.config
        if len(self._nis_history) < 10:
            return cfg.nis_ratio_max
        med = float(np.median(np.fromiter(self._nis_history, float)))
        return float(np.clip(cfg.nis_adapt_factor * med, cfg.nis_ratio_min, cfg.nis_ratio_max))

    def start_reacquisition(self) -> None:
        """The track was reset: re-acquiring until ``ok_frames`` good frames; every run restarts."""
        self.reacquiring = True
        self.good_run = self.bad_nis_run = self.few_run = 0
        self._clear_chains()

    def add_chain_scores(self, scores: np.ndarray) -> None:
        """Accumulate (6,) per-chain scores (:func:`chain_scores`; NaN: not seen) of a bad-NIS frame."""
        ok = np.isfinite(scores)
        self._chain_sum += np.where(ok, scores, 0.0)
        self._chain_n += ok

    def observe(self, status: int, n_assoc: int, nis: float, dof: int,
                scores: Callable[[], np.ndarray]) -> Verdict:
        """The verdict on one frame (its ``status`` so far, ``n_assoc`` associated markers, ``nis`` with
        ``dof``); ``scores()`` gives its per-chain scores, asked for only on a bad-NIS frame."""
        cfg = self.config
        few = n_assoc < self.min_associated
        self.few_run = self.few_run + 1 if few else 0
        # the threshold is never below nis_ratio_min: its median is only needed above that
        thr = cfg.nis_ratio_min
        bad_nis = dof > 0 and nis / dof > thr
        if bad_nis:
            thr = self.nis_threshold()
            bad_nis = nis / dof > thr
        self.bad_nis_run = self.bad_nis_run + 1 if bad_nis else 0
        if bad_nis:
            self.add_chain_scores(scores())
        else:
            self._clear_chains()
        if dof > 0 and not bad_nis and not self.reacquiring:
            self._nis_history.append(nis / dof)
        if self.reacquiring:
            return self._while_reacquiring(status, few or bad_nis)
        if self.bad_nis_run >= cfg.nis_frames:
            fingers = self._diverged_fingers(thr) if cfg.finger_reset else ()
            if fingers:
                self.bad_nis_run = 0
                return Verdict(STATUS_RESET, RESET_FINGERS, fingers)
            return Verdict(STATUS_RESET, REACQUIRE)
        if self.few_run >= cfg.lost_frames:
            return Verdict(STATUS_RESET, REACQUIRE_KEEP_FINGERS)
        return Verdict(status)

    def _while_reacquiring(self, status: int, bad: bool) -> Verdict:
        self.good_run = 0 if bad else self.good_run + 1
        if self.good_run >= self.config.ok_frames:
            self.reacquiring = False
        elif status == STATUS_OK or status == STATUS_PREDICTED:
            status = STATUS_REACQUIRING
        # while re-acquiring a persistent NIS problem restarts the recovery
        if self.bad_nis_run >= self.config.nis_frames:
            return Verdict(STATUS_RESET, REACQUIRE)
        return Verdict(status)

    def _diverged_fingers(self, thr: float) -> tuple[str, ...]:
        """Per-finger divergence over the run of bad-NIS frames: the fingers whose own markers' mean
        Mahalanobis² per dof exceeds ``thr`` while the palm's does not. Empty (the whole hand is to
        be reset) when the palm itself is inconsistent or no single finger is to blame. The run's
        scores are cleared."""
        with np.errstate(invalid="ignore", divide="ignore"):
            score = self._chain_sum / self._chain_n
        palm_bad = not np.isfinite(score[0]) or score[0] > thr
        bad = tuple(c for g, c in enumerate(CHAIN_NAMES, start=1) if np.isfinite(score[g]) and score[g] > thr)
        self._clear_chains()
        return () if palm_bad else bad

    def _clear_chains(self) -> None:
        self._chain_sum[:] = 0.0
        self._chain_n[:] = 0
