"""Occlusion carry-over: a joint that stops being seen keeps the velocity it had, decaying."""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np

from handtrack.filter.hand_filter import MARKER_DEPENDS
from handtrack.model.conventions import N_JOINTS, SLICE_THETA
from handtrack.tracking.validation import require_at_least, require_non_negative, require_positive

__all__ = ["CarryConfig", "OcclusionCarry", "velocity_acceleration"]


@dataclass(frozen=True)
class CarryConfig:
    """Options of :class:`OcclusionCarry`: ``enabled`` (off by default), the decay time ``tau_s``, the
    dead zone ``deadzone_deg_s`` (jitter at rest is not motion), the fit window ``fit_frames``."""

    enabled: bool = False
    tau_s: float = 0.25
    deadzone_deg_s: float = 15.0
    fit_frames: int = 6

    def __post_init__(self) -> None:
        require_positive(self, "tau_s")
        require_non_negative(self, "deadzone_deg_s")
        require_at_least(self, "fit_frames", 1)


def velocity_acceleration(hist) -> tuple[np.ndarray, np.ndarray]:
    """Per-joint velocity and acceleration at the last entry of ``hist`` ((t_s, θ (17,), seen (17,)) tuples):
    weighted least-squares quadratic θ(t) ≈ θ0 + v (t − t_n) + a/2 (t − t_n)² over the frames in which
    each joint was seen (linear when only three are; zero when fewer)."""
    t = np.array([h[0] for h in hist])
    th = np.array([h[1] for h in hist])                       # (n, 17)
    w = np.array([h[2] for h in hist], dtype=float)            # (n, 17)
    tau = t - t[-1]
    A = np.stack([np.ones_like(tau), tau, 0.5 * tau ** 2], axis=1)   # (n, 3)
    n_seen = w.sum(axis=0)
    v = np.zeros(th.shape[1])
    a = np.zeros(th.shape[1])
    for k in (3, 2):  # quadratic where ≥ 4 frames were seen, else linear where ≥ 3
        sel = (n_seen >= k + 1) & (v == 0) & (a == 0)
        if not np.any(sel):
            continue
        Ak = A[:, :k]
        G = np.einsum("nj,ni,nk->jik", w[:, sel], Ak, Ak) + np.eye(k) * 1e-12      # (J, k, k)
        b = np.einsum("nj,ni,nj->ji", w[:, sel], Ak, th[:, sel])                     # (J, k)
        c = np.linalg.solve(G, b[..., None])[..., 0]
        v[sel] = c[:, 1]
        if k == 3:
            a[sel] = c[:, 2]
    return v, a


class OcclusionCarry:
    """The known input u of the joint process model (``HandFilter.theta_input_rad_s``).

    A joint is *seen* when a marker it moves (``MARKER_DEPENDS``) was associated. When a joint
    stops being seen its velocity just before — the weighted least-squares slope of its posterior
    over the last ``fit_frames`` frames in which it was seen, less a dead zone of
    ``deadzone_deg_s`` — becomes u_j, decaying as exp(−t/``tau_s``): a finger that disappears
    mid-flexion (a fist seen from above) keeps flexing for a while instead of freezing; the joint
    limits bound it. Seen joints have u = 0. Only joints hidden *inside* the image carry on: a hand
    leaving the view tells nothing about its fingers' motion.
    """

    def __init__(self, config: CarryConfig = CarryConfig()) -> None:
        self.config = config
        self.time_s = 0.0
        self._seen_prev = np.zeros(N_JOINTS, dtype=bool)
        self._theta_hist: deque[tuple[float, np.ndarray, np.ndarray]] = deque(maxlen=max(config.fit_frames, 2))
        self._decel = np.zeros(N_JOINTS)

    def update(self, f, dt: float, seen: np.ndarray, in_view: np.ndarray | None = None) -> None:
        """After the correction of a frame of ``dt`` s: set ``f.theta_input_rad_s`` (filter ``f``) for
        the next prediction. ``seen`` (17,) joints seen this frame; ``in_view`` (21,) predicted
        markers in view (None: all count as in view)."""
        cfg = self.config
        self.time_s += dt
        if not cfg.enabled:
            self._seen_prev = seen
            return
        u = f.theta_input_rad_s * np.exp(-dt / cfg.tau_s) if dt > 0 else f.theta_input_rad_s.copy()
        # a movement that was already slowing down stops where its deceleration says
        u = np.sign(u) * np.maximum(np.abs(u) - self._decel * dt, 0.0)
        onset = self._seen_prev & ~seen
        if in_view is not None:
            onset &= np.any(MARKER_DEPENDS & in_view[None, :], axis=1)
        if np.any(onset) and len(self._theta_hist) >= 3:
            v, a = velocity_acceleration(self._theta_hist)
            dz = np.deg2rad(cfg.deadzone_deg_s)
            v = np.sign(v) * np.maximum(np.abs(v) - dz, 0.0)
            decel = np.where(v * a < 0, np.abs(a), 0.0)
            u = np.where(onset, v, u)
            self._decel = np.where(onset, decel, self._decel)
        u[seen] = 0.0
        f.theta_input_rad_s = u
        self._theta_hist.append((self.time_s, f.x[SLICE_THETA].copy(), seen))
        self._seen_prev = seen
