"""Unscented Rauch–Tung–Striebel smoother over a filtered sequence (Särkkä 2008).

For a replay the estimate at frame k may use the frames after it. With the
filtered x_k, P_k, and from the predict step k → k+1 the prior x⁻_{k+1},
P⁻_{k+1} and the cross-covariance C_{k+1} = Cov(x_k, x⁻_{k+1}) (computed by
the filter from the same sigma points, :class:`handtrack.filter.ukf.PredictRecord`)::

    G_k  = C_{k+1} (P⁻_{k+1})⁻¹
    xs_k = x_k + G_k (xs_{k+1} ⊖ x⁻_{k+1})
    Ps_k = P_k + G_k (Ps_{k+1} − P⁻_{k+1}) G_kᵀ

backwards from the last frame (xs_N = x_N). ⊖ is the state residual (angles
wrapped). A re-initialised filter (track reset) starts a new segment; the
recursion does not cross segment boundaries. Smoothed means are passed through
the filter's constraint (joint limits, angle wrapping).
"""

from __future__ import annotations

from typing import Callable, Sequence

import numpy as np

from handtrack.filter.ukf import PredictRecord


def rts_smooth(x_post: np.ndarray, P_post: np.ndarray, predicts: Sequence[PredictRecord],
               segment_start: Sequence[bool], *,
               residual: Callable[[np.ndarray, np.ndarray], np.ndarray] | None = None,
               constrain: Callable[[np.ndarray], np.ndarray] | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Smooth ``x_post (N, n)``, ``P_post (N, n, n)``.

    ``predicts[k]`` is the record of the predict that led to frame k (its ``x``/``P`` are
    frame k−1's posterior as the predict used it, and are what is smoothed; ``x_post``/``P_post``
    give the last frame of each segment); ``segment_start[k]`` True where frame k starts a new segment
    (frame 0, after a reset). Returns ``(xs (N, n), Ps (N, n, n))``.
    """
    res = residual or (lambda a, b: a - b)
    xs = np.array(x_post, dtype=float, copy=True)
    Ps = np.array(P_post, dtype=float, copy=True)
    N = len(xs)
    for k in range(N - 2, -1, -1):
        if segment_start[k + 1]:
            continue
        rec = predicts[k + 1]
        # the predict started from rec.x / rec.P: frame k's posterior after any capping of P
        G = np.linalg.solve(rec.P_prior, rec.C.T).T
        dx = res(xs[k + 1][None, :], rec.x_prior)[0]
        xk = rec.x + G @ dx
        if constrain is not None:
            xk = constrain(xk[None, :])[0]
        xs[k] = xk
        Pk = rec.P + G @ (Ps[k + 1] - rec.P_prior) @ G.T
        Ps[k] = 0.5 * (Pk + Pk.T)
    return xs, Ps


__all__ = ["rts_smooth"]
