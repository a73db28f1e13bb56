"""What the offline smoother needs of each frame, and the smoothing pass over it."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from handtrack.filter.hand_filter import HandFilter, state_residual
from handtrack.filter.smoother import rts_smooth
from handtrack.filter.ukf import PredictRecord

__all__ = ["StepHistory"]


@dataclass
class StepHistory:
    """Per frame (see :mod:`handtrack.filter.smoother`): the prediction record, the posterior, and
    whether the frame starts a segment (after a reset the smoother does not run across it)."""

    predict: list[PredictRecord] = field(default_factory=list)
    x_post: list[np.ndarray] = field(default_factory=list)
    P_post: list[np.ndarray] = field(default_factory=list)
    segment_start: list[bool] = field(default_factory=list)

    def record(self, f: HandFilter, segment_start: bool) -> None:
        """Append the current frame of filter ``f`` (a frame without prediction records x, P as both)."""
        rec = f.ukf.last_predict
        if rec is None:
            rec = PredictRecord(f.x.copy(), f.P.copy(), f.x.copy(), f.P.copy(), f.P.copy())
        self.predict.append(rec)
        self.x_post.append(f.x.copy())
        self.P_post.append(f.P.copy())
        self.segment_start.append(segment_start)

    def smooth(self, f: HandFilter) -> tuple[np.ndarray, np.ndarray]:
        """Unscented RTS smoothing of every recorded frame: ``(xs (N, 26), Ps (N, 26, 26))``."""
        if not self.x_post:
            return np.zeros((0, 26)), np.zeros((0, 26, 26))
        return rts_smooth(np.array(self.x_post), np.array(self.P_post), self.predict, self.segment_start,
                          residual=state_residual, constrain=f.constrain)
