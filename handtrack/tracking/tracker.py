"""The per-frame tracking loop: predict → associate → correct, with divergence detection and recovery.

:class:`Tracker` owns the state (a :class:`~handtrack.filter.hand_filter.HandFilter`);
each call of :meth:`Tracker.step` takes the blob centroids of one frame (and
optionally its registered depth image) and returns a :class:`FrameEstimate`
whose arrays are always finite. A frame the filter could not use is flagged in
``status`` (written as ``quality/status``):

====  ============  ===========================================================
code  name          meaning
====  ============  ===========================================================
0     ok            corrected with ≥ ``min_associated`` markers
1     predicted     too few associated markers: the estimate is the prediction
2     reacquiring   the track was lost; wide gate, uncertain pose
3     reset         divergence detected at this frame, the filter was reset
4     numerical     the filter failed numerically; last good state restored
====  ============  ===========================================================

A correction whose NIS per degree of freedom exceeds ``reject_nis_ratio`` is
undone (no consistent filter produces it, a wrong association does) and
retried with the associated palm markers alone (WRIST, THUMB_TM, MCPs: rigid,
the most reliable); after it the blobs are associated again and the fingers
corrected chain by chain, each chain kept only if its own NIS is plausible.
If the palm update fails too the frame keeps the prediction and counts as
``predicted``.

Divergence: the normalised innovation squared (NIS) of a correction follows
χ² with ``dof`` degrees of freedom when the filter is consistent; ``nis/dof``
above :meth:`Tracker.nis_threshold` (8 × the median of the recent good frames,
clipped to [``nis_ratio_min``, ``nis_ratio_max``] = [2, 6]) for ``nis_frames``
consecutive frames, or fewer than
``min_associated`` markers for ``lost_frames`` consecutive frames, means the
track is lost. Recovery (no new calibration): after a divergence the finger
angles go back to the calibration pose (after a run of hidden markers they keep
their last estimate), the velocity goes to zero, the covariance is inflated (fingers
``reacquire_theta_sigma_deg``, wrist position ``reacquire_T_sigma_mm``, wrist
angles ``reacquire_euler_sigma_deg``), and association runs with the wide gate
``reacquire_gate_chi2`` and the clutter prior ``reacquire_p_clutter`` until
``reacquire_ok_frames`` consecutive good frames. While too few markers are
associated, the wrist velocity estimate decays (``predicted_velocity_decay``
per frame): a hand that is not seen is assumed to come to rest.

Wrist re-initialisation: while re-acquiring, or after ``reinit_after_frames``
frames with too few associations, the palm (WRIST, THUMB_TM and the four MCP
markers, rigid in W0) is searched among the blobs in 3D (depth) by
:func:`fit_palm_pose`; when found, the wrist pose is reset to it with a small
covariance and association proceeds from there. Candidates are ranked by palm
inliers, then by the blobs the finger markers (at their current estimate)
explain; wrist angles beyond ``reinit_max_euler_deg`` (aa, fe, ps) relative
to W0 are not accepted.
"""

from __future__ import annotations

__all__ = ["JOINT_SEEN_BY", "Tracker", "TrackerConfig", "fit_palm_pose"]

from collections import deque
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from handtrack.tracking.association import AssociationConfig, associate
from handtrack.tracking.estimate import (STATUS_NUMERICAL, STATUS_OK, STATUS_PREDICTED, STATUS_REACQUIRING,
                                         STATUS_RESET, FrameEstimate)
from handtrack.model.camera import backproject
from handtrack.model.conventions import CHAIN_JOINTS, CHAIN_MARKERS, CHAIN_NAMES, N_JOINTS, N_MARKERS, PALM_MARKERS, SLICE_EULER, SLICE_T, SLICE_THETA, SLICE_V
from handtrack.filter.hand_filter import MARKER_DEPENDS, HandFilter, HandFilterConfig, state_residual
from handtrack.model.camera import sample_depth
from handtrack.model.kinematics import dip_from_pip, markers_in_w0
from handtrack.model.camera import project
from handtrack.model.rotations import matrix_to_euler_zyx
from handtrack.filter.smoother import rts_smooth
from handtrack.filter.ukf import FilterNumericalError, PredictRecord

@dataclass(frozen=True)
class TrackerConfig:
    """Options of the tracking loop (the filter's own ones are in ``filter``)."""

    filter: HandFilterConfig = field(default_factory=HandFilterConfig)
    association: AssociationConfig = field(default_factory=AssociationConfig)
    fps: float = 30.0
    max_dt_s: float = 0.5
    min_associated: int = 3
    nis_ratio_max: float = 6.0
    nis_ratio_min: float = 2.0
    nis_adapt_factor: float = 8.0
    nis_history_frames: int = 90
    nis_frames: int = 4
    lost_frames: int = 15
    reacquire_gate_chi2: float = 40.0
    reacquire_p_clutter: float = 0.05
    predicted_velocity_decay: float = 0.5
    palm_reinit: bool = True
    reinit_after_frames: int = 5
    reject_nis_ratio: float = 15.0
    palm_tol_mm: float = 8.0
    reinit_T_sigma_mm: float = 6.0
    reinit_euler_sigma_deg: float = 6.0
    reinit_max_euler_deg: tuple[float, float, float] = (90.0, 85.0, 120.0)
    reacquire_ok_frames: int = 3
    reacquire_theta_sigma_deg: float = 25.0
    reacquire_T_sigma_mm: float = 30.0
    reacquire_euler_sigma_deg: float = 15.0
    keep_history: bool = False
    occlusion_carry: bool = False
    carry_tau_s: float = 0.25
    carry_deadzone_deg_s: float = 15.0
    carry_fit_frames: int = 6
    adaptive_clutter: bool = True
    clutter_rate_init: float = 4.0
    clutter_rate_min: float = 0.5
    clutter_rate_frames: float = 30.0
    detection_prob: float = 0.9
    detection_prob_hidden: float = 0.3
    hand_reinit_min_inliers: int = 5
    link_check: bool = True
    link_tol_mm: float = 12.0
    link_tol_rel: float = 0.3
    palm_check: bool = True
    palm_link_tol_mm: float = 12.0
    hand_reinit_tol_mm: float = 10.0
    hand_reinit_max_blobs: int = 30
    static_clutter: bool = True
    static_radius_px: float = 3.0
    static_sigma_px: float = 2.0
    static_min_frames: int = 5
    static_prior_frames: float = 10.0
    static_forget_frames: int = 60
    static_max_items: int = 200
    finger_reset: bool = True
    roi_search: bool = True
    roi_margin_px: float = 40.0
    roi_sigmas: float = 4.0
    roi_full_every: int = 30
    roi_max_share: float = 0.6
    adaptive_joint_noise: bool = True
    joint_noise_min_factor: float = 0.25
    joint_noise_max_factor: float = 1.0
    joint_noise_attack: float = 1.0
    joint_noise_release: float = 0.1


@dataclass
class _StepHistory:
    """What the smoother needs per frame (see :mod:`handtrack.filter.smoother`)."""

    predict: list[PredictRecord] = field(default_factory=list)
    x_post: list[np.ndarray] = field(default_factory=list)
    P_post: list[np.ndarray] = field(default_factory=list)
    segment_start: list[bool] = field(default_factory=list)

JOINT_SEEN_BY = MARKER_DEPENDS   # (17, 21): a joint is seen when a marker it moves is associated
_SEEN_BY_F = JOINT_SEEN_BY.astype(float)
# palm, then the non-palm markers of each finger (thumb … little), for the per-finger divergence test
_CHAIN_GROUPS: tuple[np.ndarray, ...] = (np.array(PALM_MARKERS),) + tuple(
    np.array([m for m in CHAIN_MARKERS[c] if m not in PALM_MARKERS]) for c in CHAIN_NAMES)


def _velocity_acceleration(hist) -> tuple[np.ndarray, np.ndarray]:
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


def _model_triples(model_mm: np.ndarray, *, min_side_mm: float = 15.0) -> np.ndarray:
    """Index triples (T, 3) of the model points to match against blob triples: all 20 for the 6 palm
    points; for the whole hand (21 markers) those with at least two palm markers (rigid) and every
    side ≥ ``min_side_mm`` (≈ 240: a hand entering the view shows a few MCPs with its fingers)."""
    n = len(model_mm)
    i, j, k = np.array([(a, b, c) for a in range(n) for b in range(a + 1, n) for c in range(b + 1, n)]).T
    if n <= 6:
        return np.stack([i, j, k], axis=1)
    palm = np.isin(np.arange(n), PALM_MARKERS)
    d = np.linalg.norm(model_mm[:, None] - model_mm[None], axis=2)
    ok = (d[i, j] >= min_side_mm) & (d[j, k] >= min_side_mm) & (d[i, k] >= min_side_mm)
    ok &= palm[i].astype(int) + palm[j] + palm[k] >= 2
    return np.stack([i[ok], j[ok], k[ok]], axis=1)


def _kabsch_batch(model: np.ndarray, obs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rotations R (B, 3, 3) and translations t (B, 3) minimising Σ |R m + t − o|² for (B, n, 3) pairs."""
    mc, oc = model.mean(axis=1), obs.mean(axis=1)
    H = np.einsum("bni,bnj->bij", model - mc[:, None], obs - oc[:, None])
    U, _, Vt = np.linalg.svd(H)
    d = np.sign(np.linalg.det(np.swapaxes(Vt, 1, 2) @ np.swapaxes(U, 1, 2)))
    D = np.zeros_like(H)
    D[:, 0, 0] = 1.0
    D[:, 1, 1] = 1.0
    D[:, 2, 2] = d
    R = np.swapaxes(Vt, 1, 2) @ D @ np.swapaxes(U, 1, 2)
    t = oc - np.einsum("bij,bj->bi", R, mc)
    return R, t


def fit_palm_pose(blobs_cam_mm: np.ndarray, palm_w0_mm: np.ndarray, *, tol_mm: float = 8.0,
                  min_inliers: int = 4, max_blobs: int = 40, fingers_w0_mm: np.ndarray | None = None,
                  finger_tol_mm: float = 15.0, accept=None) -> tuple[np.ndarray, np.ndarray, int] | None:
    """Find the rigid palm (6 markers, W0) among 3D blobs without any prior pose.

    Every triple of palm markers is matched against every ordered triple of blobs whose
    pairwise distances agree within ``tol_mm``; each candidate gives a pose by Kabsch, scored
    by the number of palm markers with a blob within ``tol_mm``, then by the number of blobs
    near the optional ``fingers_w0_mm`` (n, 3) (the finger markers at their current estimate,
    within ``finger_tol_mm``), then the RMS. Poses whose palm normal (W0 Z, dorsal) points away
    from the camera are rejected (markers are on the back of the hand), and so are poses
    for which ``accept(R (B, 3, 3), t (B, 3)) -> (B,) bool`` is False. Returns
    ``(R (3, 3), t (3,), n_inliers)`` mapping W0 → camera, or None.
    """
    P = np.asarray(blobs_cam_mm, dtype=float).reshape(-1, 3)
    P = P[np.all(np.isfinite(P), axis=1)][:max_blobs]
    M = len(P)
    if M < min_inliers:
        return None
    D = np.linalg.norm(P[:, None] - P[None], axis=2)
    d = np.linalg.norm(palm_w0_mm[:, None] - palm_w0_mm[None], axis=2)
    cand_t, cand_b = [], []
    for a, b, c in _model_triples(palm_w0_mm):  # 20 palm triples, each an (M, M, M) consistency test
        ok_ab = np.abs(D - d[a, b]) < tol_mm
        ok_bc = np.abs(D - d[b, c]) < tol_mm
        ok_ac = np.abs(D - d[a, c]) < tol_mm
        mask = ok_ab[:, :, None] & ok_bc[None, :, :] & ok_ac[:, None, :]
        ijk = np.argwhere(mask)
        if len(ijk):
            cand_t.append(np.broadcast_to([a, b, c], ijk.shape))
            cand_b.append(ijk)
    if not cand_t:
        return None
    tri = np.concatenate(cand_t)[:5000]
    blob = np.concatenate(cand_b)[:5000]
    R, t = _kabsch_batch(palm_w0_mm[tri], P[blob])
    pred = np.einsum("bij,nj->bni", R, palm_w0_mm) + t[:, None, :]        # (B, n, 3)
    dist = np.linalg.norm(pred[:, :, None, :] - P[None, None], axis=3).min(axis=2)  # (B, n)
    inl = dist < tol_mm
    n_in = inl.sum(axis=1)
    facing = np.einsum("bi,bi->b", R[:, :, 2], -t) > 0
    if accept is not None:
        facing &= np.asarray(accept(R, t), dtype=bool)
    n_in = np.where(facing, n_in, 0)
    rms = np.sqrt(np.where(inl, dist ** 2, 0).sum(axis=1) / np.maximum(n_in, 1))
    n_fing = np.zeros(len(R), dtype=np.int64)
    if fingers_w0_mm is not None and len(fingers_w0_mm):
        fp = np.einsum("bij,nj->bni", R, fingers_w0_mm) + t[:, None, :]
        dfin = np.linalg.norm(fp[:, :, None, :] - P[None, None], axis=3).min(axis=1)   # (B, M) per blob
        n_fing = (dfin < finger_tol_mm).sum(axis=1)
    best = np.lexsort((rms, -n_fing, -n_in))[0]
    if n_in[best] < min_inliers:
        return None
    return R[best], t[best], int(n_in[best])


class Tracker:
    """Stateful frame-by-frame hand tracker.

    Build it from a calibration (:meth:`from_calibration`) or from its parts.
    """

    def __init__(self, geometry, g_w0c, intrinsics, *, initial_angles_rad: np.ndarray,
                 config: TrackerConfig = TrackerConfig()) -> None:
        self.config = config
        self.intrinsics = intrinsics
        self.filter = HandFilter(geometry, g_w0c, intrinsics, initial_angles_rad=initial_angles_rad,
                                 config=config.filter)
        self.image_area_px2 = float(intrinsics.width * intrinsics.height)
        self._acfg_reacquire = replace(config.association, p_clutter=config.reacquire_p_clutter)
        self._last_ts: int | None = None
        self._n_steps = 0
        self._bad_nis_run = 0
        self._few_run = 0
        self._reacquiring = False
        self._good_run = 0
        self._last_good: tuple[np.ndarray, np.ndarray] = (self.filter.x.copy(), self.filter.P.copy())
        self._nis_history: deque[float] = deque(maxlen=config.nis_history_frames)
        self._segment_start = True
        self.history = _StepHistory() if config.keep_history else None
        self._time_s = 0.0
        self._seen_prev = np.zeros(N_JOINTS, dtype=bool)
        self._theta_hist: deque[tuple[float, np.ndarray, np.ndarray]] = deque(maxlen=max(config.carry_fit_frames, 2))
        self._carry_decel = np.zeros(N_JOINTS)
        self._clutter_rate = config.clutter_rate_init
        self._assoc_prev = np.ones(N_MARKERS, dtype=bool)
        self._chain_inputs: tuple = (np.zeros(0, np.int64), None, None, None)
        self._bad_chain_sum = np.zeros(6)           # summed over the current run of bad-NIS frames
        self._bad_chain_n = np.zeros(6)
        self._static_px = np.zeros((0, 2))          # static clutter map: positions (S, 2) px,
        self._static_n = np.zeros(0)                # frames certified as clutter, and
        self._static_miss = np.zeros(0)             # frames since a blob was last there
        self._roi_basis: tuple[np.ndarray, float, float] | None = None   # for search_roi: (21, 2) px, σ, motion px
        sigma_cfg = config.filter.theta_sigma_rad_s()
        self._theta_sd_lo = config.joint_noise_min_factor * sigma_cfg      # bounds of the adapted σ (rad/s)
        self._theta_sd_hi = config.joint_noise_max_factor * sigma_cfg
        self._theta_rate2 = self._theta_sd_hi ** 2                          # the adapted σ², (rad/s)²
        L = geometry.link_lengths_mm
        chains = [CHAIN_MARKERS[c] for c in CHAIN_NAMES]     # the row order of link_lengths_mm
        # pairs of markers whose 3D distance is bounded, [lo, hi] mm (see _link_consistent): the
        # consecutive markers of each chain (a link length, ± max(link_tol_mm, link_tol_rel L)), the
        # markers two or three apart (at most the links between them: reach), the rigid palm (15)
        link = [(c[k], c[k + 1], L[n, k]) for n, c in enumerate(chains) for k in range(3)]
        reach = [(c[i], c[j], float(L[n, i:j].sum())) for n, c in enumerate(chains)
                 for i in range(4) for j in range(i + 2, 4)]
        palm = geometry.palm_points_w0()
        pa, pb = np.triu_indices(len(PALM_MARKERS), k=1)
        palm_L = np.linalg.norm(palm[pa] - palm[pb], axis=1)
        link_tol = [max(config.link_tol_mm, config.link_tol_rel * d) for _, _, d in link]
        self._pair_a = np.array([p[0] for p in link + reach] + list(np.array(PALM_MARKERS)[pa]))
        self._pair_b = np.array([p[1] for p in link + reach] + list(np.array(PALM_MARKERS)[pb]))
        self._pair_lo = np.r_[[d - t for (_, _, d), t in zip(link, link_tol)], np.full(len(reach), -np.inf),
                              palm_L - config.palm_link_tol_mm]
        self._pair_hi = np.r_[[d + t for (_, _, d), t in zip(link, link_tol)],
                              [d + config.link_tol_mm for _, _, d in reach], palm_L + config.palm_link_tol_mm]
        self._n_chain_pairs = len(link) + len(reach)

    @classmethod
    def from_calibration(cls, calibration: Any, config: TrackerConfig = TrackerConfig()) -> "Tracker":
        """From a :class:`handtrack.calib.calibration.Calibration` (geometry, g_w0c, intrinsics, initial angles)."""
        return cls(calibration.geometry, calibration.g_w0c, calibration.intrinsics,
                   initial_angles_rad=np.deg2rad(np.asarray(calibration.initial_angles_deg, dtype=float)),
                   config=config)

    @property
    def reacquiring(self) -> bool:
        return self._reacquiring

    def _dt(self, timestamp_us: int | None) -> float:
        nominal = 1.0 / self.config.fps
        if self._n_steps == 0:
            dt = 0.0
        elif timestamp_us is None or self._last_ts is None or timestamp_us <= self._last_ts:
            dt = nominal
        else:
            dt = min((timestamp_us - self._last_ts) * 1e-6, self.config.max_dt_s)
        if timestamp_us is not None and (self._last_ts is None or timestamp_us > self._last_ts):
            self._last_ts = int(timestamp_us)
        return dt

    def search_roi(self) -> tuple[float, float, float, float] | None:
        """Where to look for the next frame's blobs: ``(u0, v0, u1, v1)`` px, or None for the whole image.

        The box around the 21 markers projected from the current estimate (hidden ones included:
        they may reappear), widened by ``roi_margin_px`` (at 640 px width) + ``roi_sigmas`` × the
        largest predicted marker standard deviation of this frame + the image motion of the wrist
        over one frame. None while re-acquiring or after a frame without a confident track, every
        ``roi_full_every`` frames, and when the box would cover more than ``roi_max_share`` of the
        image (then nothing is gained). Blobs outside the box cannot be markers of a tracked hand.
        """
        cfg = self.config
        if (not cfg.roi_search or self._roi_basis is None or self._reacquiring
                or (cfg.roi_full_every > 0 and self._n_steps % cfg.roi_full_every == 0)):
            return None
        uv, sigma_px, motion_px = self._roi_basis
        W, H = float(self.intrinsics.width), float(self.intrinsics.height)
        margin = cfg.roi_margin_px * W / 640.0 + cfg.roi_sigmas * sigma_px + motion_px
        u0, v0 = np.nanmin(uv, axis=0) - margin
        u1, v1 = np.nanmax(uv, axis=0) + margin
        u0, v0, u1, v1 = max(u0, 0.0), max(v0, 0.0), min(u1, W), min(v1, H)
        if not (u1 > u0 and v1 > v0) or (u1 - u0) * (v1 - v0) > cfg.roi_max_share * W * H:
            return None
        return float(u0), float(v0), float(u1), float(v1)

    def _set_roi_basis(self, status: int, n_assoc: int, markers_cam_mm: np.ndarray, pm) -> None:
        """Remember what :meth:`search_roi` needs (only after a confidently tracked frame)."""
        self._roi_basis = None
        if status != STATUS_OK or n_assoc < self.config.min_associated or pm is None:
            return
        P = markers_cam_mm
        if not np.all(P[:, 2] > 1.0):
            return
        intr = self.intrinsics
        uv = project(P, intr)
        S = pm.markers.S_px2
        sigma = float(np.sqrt(np.max(S[:, 0, 0] + S[:, 1, 1])))
        # the wrist's image motion over one frame (a fast hand moves further than its σ says)
        v_cam = self.filter.g_w0c.R @ self.filter.x[SLICE_V]
        z = float(np.min(P[:, 2]))
        motion_px = float(np.hypot(v_cam[0], v_cam[1])) / self.config.fps * intr.fx / z
        self._roi_basis = (uv, sigma, motion_px)

    def step(self, centroids_px: np.ndarray, *, depth_mm: np.ndarray | None = None,
             timestamp_us: int | None = None, frame_index: int | None = None,
             roi: tuple[float, float, float, float] | None = None) -> FrameEstimate:
        """Track one frame: ``centroids_px`` (M, 2) blob centroids (u, v), ``depth_mm`` (H, W) registered depth.

        ``roi`` the box (u0, v0, u1, v1) the blobs were searched in (None: the whole image), e.g.
        :meth:`search_roi`; the static clutter map does not forget items outside it.
        """
        cfg = self.config
        Y = np.asarray(centroids_px, dtype=float).reshape(-1, 2)
        Y = Y[np.all(np.isfinite(Y), axis=1)]
        frame_index = self._n_steps if frame_index is None else int(frame_index)
        dt = self._dt(timestamp_us)
        status = STATUS_OK
        labels = np.zeros(len(Y), dtype=np.int64)
        observed = np.full((N_MARKERS, 2), np.nan)
        n_assoc = n_depth = dof = n_link_dropped = 0
        nis = 0.0
        in_view = None
        assoc = None
        if ((self._reacquiring or self._few_run >= cfg.reinit_after_frames) and cfg.palm_reinit
                and cfg.filter.use_depth and depth_mm is not None and self._good_run == 0 and len(Y) >= 4):
            self._palm_reinit(Y, depth_mm)
        try:
            if cfg.adaptive_joint_noise:
                self._set_joint_noise()
            self.filter.predict(dt, keep_record=self.history is not None)
            theta_prior = self.filter.x[SLICE_THETA].copy()
            pm = self.filter.predict_measurements()
            gate = cfg.reacquire_gate_chi2 if self._reacquiring else None
            in_view = pm.markers.in_view
            acfg, weights = self._association_config(in_view)
            blob_depth = None
            if depth_mm is not None and cfg.filter.use_depth:
                blob_depth = sample_depth(depth_mm, Y, window_px=cfg.filter.depth_window_px,
                                          edge_mm=cfg.filter.depth_edge_mm)
            clutter_ratio = self._static_clutter_log_ratio(Y)
            assoc = associate(Y, pm.markers, image_area_px2=self.image_area_px2,
                              config=acfg, gate_chi2=gate, measurement_depth_mm=blob_depth,
                              marker_weights=weights, clutter_log_ratio=clutter_ratio)
            labels = assoc.labels
            idx = assoc.associated_markers
            meas_idx = assoc.marker_to_measurement[idx]
            if cfg.link_check and blob_depth is not None and len(idx):
                keep = self._link_consistent(Y, blob_depth, idx, meas_idx, assoc.mahalanobis2)
                if not np.all(keep):
                    labels = labels.copy()
                    labels[meas_idx[~keep]] = 0
                    n_link_dropped += int(np.count_nonzero(~keep))
                    idx, meas_idx = idx[keep], meas_idx[keep]
            uv = Y[meas_idx]
            depth = None if blob_depth is None else blob_depth[meas_idx]
            n_assoc = len(idx)
            if n_assoc >= cfg.min_associated:
                x_prior, P_prior = self.filter.x.copy(), self.filter.P.copy()
                info = self.filter.update(pm, idx, uv, depth)
                n_depth, nis, dof = info.n_depth, info.nis, info.dof
                if dof and nis / dof > cfg.reject_nis_ratio:
                    # an impossible innovation: some association is wrong. Undo; retry with the
                    # palm markers alone (rigid, the most reliable), else keep the prediction.
                    self.filter.ukf.x, self.filter.ukf.P = x_prior.copy(), P_prior.copy()
                    palm = np.isin(idx, PALM_MARKERS)
                    ok_palm = False
                    if palm.sum() >= cfg.min_associated:
                        info = self.filter.update(pm, idx[palm], uv[palm], None if depth is None else depth[palm])
                        ok_palm = not (info.dof and info.nis / info.dof > cfg.reject_nis_ratio)
                        if not ok_palm:
                            self.filter.ukf.x, self.filter.ukf.P = x_prior, P_prior
                    if ok_palm:
                        labels, n_assoc, n_depth, nis, dof = self._refine_fingers(
                            Y, blob_depth, acfg, gate, idx[palm], info, weights, clutter_ratio)
                        for j in np.flatnonzero(labels > 0):
                            observed[labels[j] - 1] = Y[j]
                    else:
                        status = STATUS_PREDICTED
                        labels = np.zeros_like(labels)
                        n_assoc = n_depth = 0
                else:
                    observed[idx] = uv
            else:
                self.filter.update(pm, idx[:0], uv[:0])
                # without measurements the wrist is assumed to come to rest (its covariance keeps growing)
                self.filter.ukf.x[SLICE_V] *= cfg.predicted_velocity_decay
                status = STATUS_PREDICTED
                labels = np.zeros_like(labels)
                n_assoc = 0
        except FilterNumericalError:
            self.filter.ukf.x, self.filter.ukf.P = self._last_good[0].copy(), self._last_good[1].copy()
            status = STATUS_NUMERICAL
            labels = np.zeros(len(Y), dtype=np.int64)
            observed[:] = np.nan
            n_assoc = n_depth = dof = 0
            nis = 0.0
        if self.history is not None:
            if status == STATUS_NUMERICAL:
                self._segment_start = True
            self._record()
        self._time_s += dt
        self._assoc_prev = np.all(np.isfinite(observed), axis=1)
        seen = (_SEEN_BY_F @ self._assoc_prev) > 0          # joints with an associated marker
        if cfg.adaptive_joint_noise and status == STATUS_OK and not self._reacquiring and dt > 0:
            self._adapt_joint_noise(self.filter.x[SLICE_THETA] - theta_prior, dt, seen)
        self._update_carry(dt, seen, in_view)
        # inputs of the per-finger divergence test (computed only on a bad-NIS frame)
        self._chain_inputs = (labels, assoc, blob_depth if assoc is not None else None,
                              pm.markers if assoc is not None else None)
        if cfg.static_clutter and status != STATUS_NUMERICAL and assoc is not None:
            self._update_static_clutter(Y, labels, assoc.mahalanobis2,
                                        gate if gate is not None else acfg.gate_chi2, in_view,
                                        certify=status == STATUS_OK and not self._reacquiring, roi=roi)
        if status == STATUS_OK and not self._reacquiring:
            # blobs dropped by the chain check are doubtful, not evidence of clutter
            n_cl = len(Y) - n_assoc - n_link_dropped
            self._clutter_rate += (n_cl - self._clutter_rate) / cfg.clutter_rate_frames
        status = self._check_divergence(status, n_assoc, nis, dof)
        if status in (STATUS_OK, STATUS_REACQUIRING) and n_assoc >= cfg.min_associated:
            self._last_good = (self.filter.x.copy(), self.filter.P.copy())
        self._n_steps += 1
        est = self._estimate(frame_index, timestamp_us, status, observed, labels, n_assoc, len(Y) - n_assoc,
                             n_depth, nis, dof)
        self._set_roi_basis(status, n_assoc, est.markers_position_mm, pm if assoc is not None else None)
        return est

    def _set_joint_noise(self) -> None:
        """σ of η_θ for this step: the adapted σ_j within their bounds."""
        sd = np.sqrt(self._theta_rate2)
        np.maximum(sd, self._theta_sd_lo, out=sd)
        np.minimum(sd, self._theta_sd_hi, out=sd)
        self.filter.set_joint_noise(sd)

    def _adapt_joint_noise(self, correction_rad: np.ndarray, dt: float, seen: np.ndarray) -> None:
        """Covariance matching (Mehra; Mohamed & Schwarz 1999) per joint: for a random walk the
        filter is consistent when E[(θ⁺ − θ⁻)²] = σ_j² dt², so σ_j² follows a running mean of the
        squared correction rate of the joints seen this frame — fast (``joint_noise_attack``) when a
        finger starts moving, slowly (``joint_noise_release``) when it comes to rest — within
        [``joint_noise_min_factor``, ``joint_noise_max_factor``] × the configured σ. A still finger
        then jitters less; a hidden joint keeps its σ. ``seen`` (17,) the joints seen this frame."""
        cfg = self.config
        r2 = (correction_rad / dt) ** 2
        rate = np.where(r2 > self._theta_rate2, cfg.joint_noise_attack, cfg.joint_noise_release)
        self._theta_rate2 = np.where(seen, self._theta_rate2 + rate * (r2 - self._theta_rate2), self._theta_rate2)

    def _chain_scores(self, labels: np.ndarray, assoc, blob_depth: np.ndarray | None, markers) -> np.ndarray:
        """(6,) normalised innovation per dof (prior Mahalanobis² in 2D, plus the depth term
        (z − ẑ)² / σ² where a reading exists) of the associated markers of the palm and of each
        finger (the non-palm markers of its chain); NaN where none was associated."""
        out = np.full(6, np.nan)
        if assoc is None or not np.any(labels > 0):
            return out
        i = np.flatnonzero(labels > 0)
        j = labels[i] - 1
        num = np.zeros(N_MARKERS)
        dof = np.zeros(N_MARKERS)
        num[j], dof[j] = assoc.mahalanobis2[i, j], 2.0
        if blob_depth is not None and markers.z_mm is not None and markers.z_var_mm2 is not None:
            z = blob_depth[i]
            ok = np.isfinite(z)
            dz2 = (z[ok] - markers.z_mm[j[ok]]) ** 2 / np.maximum(markers.z_var_mm2[j[ok]], 1e-6)
            num[j[ok]] += dz2
            dof[j[ok]] += 1.0
        for g, members in enumerate(_CHAIN_GROUPS):
            if np.any(dof[members] > 0):
                out[g] = float(num[members].sum() / dof[members].sum())
        return out

    def _static_clutter_log_ratio(self, Y: np.ndarray) -> np.ndarray | None:
        """(M,) log of the clutter density at each blob relative to uniform clutter (1 / area).

        Clutter is uniform plus the static items of the map (blue objects lying on the table):
        item s with q_s = n_s / (n_s + ``static_prior_frames``) — the share of frames it was certified
        as clutter — spreads N(c_s, σ² I) around its position, so the density ratio is
        1 + A Σ_s q_s N(y; c_s, σ² I). Items certified in fewer than ``static_min_frames`` frames
        are ignored. A marker that passes over such an item needs its depth to match to win it.
        """
        cfg = self.config
        if not cfg.static_clutter or len(Y) == 0 or len(self._static_n) == 0:
            return None
        use = self._static_n >= cfg.static_min_frames
        if not np.any(use):
            return None
        c, n = self._static_px[use], self._static_n[use]
        q = n / (n + cfg.static_prior_frames)
        var = cfg.static_sigma_px ** 2
        dx = Y[:, 0, None] - c[None, :, 0]
        dy = Y[:, 1, None] - c[None, :, 1]
        dens = np.exp(-0.5 * (dx * dx + dy * dy) / var) / (2.0 * np.pi * var) @ q
        return np.log1p(self.image_area_px2 * dens)

    def _update_static_clutter(self, Y: np.ndarray, labels: np.ndarray, m2: np.ndarray | None,
                               gate: float | np.ndarray, in_view: np.ndarray, *, certify: bool,
                               roi: tuple[float, float, float, float] | None = None) -> None:
        """Learn the static clutter map (physically: the table and what lies on it do not move).

        A blob is *certified* clutter when it was labelled clutter and every in-view marker whose gate
        it falls in took another blob (so it cannot be a hidden marker) — always true of the extra blobs
        of the calibration frame. A certified blob within ``static_radius_px`` of an item counts one more
        frame for it (its position follows slowly), else starts an item; an item with no blob at all
        within the radius for ``static_forget_frames`` frames in which its place was searched (``roi``)
        is dropped (it was moved or was not static).
        """
        cfg = self.config
        r2 = cfg.static_radius_px ** 2
        S = len(self._static_n)
        near = np.zeros((len(Y), S), dtype=bool)
        if S and len(Y):
            dx = Y[:, 0, None] - self._static_px[None, :, 0]
            dy = Y[:, 1, None] - self._static_px[None, :, 1]
            d2 = dx * dx + dy * dy
            near = d2 <= r2
        if S:
            miss = np.where(near.any(axis=0), 0.0, self._static_miss + 1)
            if roi is not None:    # an item outside the box was not looked for: it keeps its count
                c = self._static_px
                searched = (c[:, 0] >= roi[0]) & (c[:, 0] < roi[2]) & (c[:, 1] >= roi[1]) & (c[:, 1] < roi[3])
                miss = np.where(searched, miss, self._static_miss)
            self._static_miss = miss
        if certify and len(Y) and m2 is not None:
            taken = np.zeros(N_MARKERS, dtype=bool)
            taken[labels[labels > 0] - 1] = True
            could_be = (m2 <= gate) & in_view[None, :] & ~taken[None, :]      # NaN m² (nn rule): False
            cert = (labels == 0) & ~could_be.any(axis=1)
            new = cert
            if S and cert.any():
                d2c = np.where(near, d2, np.inf)
                nearest = np.argmin(d2c, axis=1)
                has = near[np.arange(len(Y)), nearest] & cert
                i, s_ = np.flatnonzero(has), nearest[has]
                np.add.at(self._static_n, s_, 1.0)
                np.add.at(self._static_px, s_, 0.2 * (Y[i] - self._static_px[s_]))
                new = cert & ~near.any(axis=1)
            if new.any():
                self._static_px = np.concatenate([self._static_px, Y[new]])
                self._static_n = np.concatenate([self._static_n, np.ones(int(new.sum()))])
                self._static_miss = np.concatenate([self._static_miss, np.zeros(int(new.sum()))])
        # forgotten: no blob there for static_forget_frames; a candidate not yet established that
        # flickers (absent 3 frames) is not static; at most static_max_items, the best-established kept
        keep = (self._static_miss <= cfg.static_forget_frames) & (
            (self._static_n >= cfg.static_min_frames) | (self._static_miss < 3))
        if np.count_nonzero(keep) > cfg.static_max_items:
            keep &= self._static_n >= np.sort(self._static_n[keep])[-cfg.static_max_items]
        if not np.all(keep):
            self._static_px, self._static_n, self._static_miss = (
                self._static_px[keep], self._static_n[keep], self._static_miss[keep])

    def _link_consistent(self, Y: np.ndarray, blob_depth: np.ndarray, idx: np.ndarray, meas_idx: np.ndarray,
                         m2: np.ndarray) -> np.ndarray:
        """Chain check in 3D: two consecutive markers of a chain that both have a depth reading must
        be a link length apart (|d − L| ≤ max(``link_tol_mm``, ``link_tol_rel`` L)). A pair that is
        not — a label shifted by one along a finger, a blob on the table taken for a marker — loses
        the member that fits its prediction worse (larger Mahalanobis²). Returns keep (m,) bool."""
        cfg = self.config
        pos = np.full((N_MARKERS, 3), np.nan)
        pos[idx] = backproject(Y[meas_idx], blob_depth[meas_idx], self.intrinsics)
        diff = pos[self._pair_a] - pos[self._pair_b]
        d = np.sqrt(np.einsum("ij,ij->i", diff, diff))
        bad = (d < self._pair_lo) | (d > self._pair_hi)               # NaN (no reading) → False
        n = self._n_chain_pairs
        keep = np.ones(len(idx), dtype=bool)
        bad_chain = bad[:n]
        if bad_chain.any():
            pos_of = np.full(N_MARKERS, -1)
            pos_of[idx] = np.arange(len(idx))
            a, b = self._pair_a[:n][bad_chain], self._pair_b[:n][bad_chain]
            ia, ib = pos_of[a], pos_of[b]
            worse_a = m2[meas_idx[ia], a] >= m2[meas_idx[ib], b]
            keep[np.where(worse_a, ia, ib)] = False
        if cfg.palm_check and bad[n:].any():
            # the palm is rigid: a palm marker whose 3D distances to most of the other palm markers
            # (at least two) disagree with the model is on the wrong blob (clutter at the wrist, a
            # sleeve) — a vote, so one wrong marker cannot make its correct neighbours fail
            a, b = self._pair_a[n:], self._pair_b[n:]
            valid = np.isfinite(d[n:])
            bad_p = bad[n:]
            n_bad = np.bincount(a[bad_p], minlength=N_MARKERS) + np.bincount(b[bad_p], minlength=N_MARKERS)
            n_pairs = np.bincount(a[valid], minlength=N_MARKERS) + np.bincount(b[valid], minlength=N_MARKERS)
            wrong = (n_bad >= 2) & (2 * n_bad > n_pairs)
            if wrong.any():
                keep &= ~wrong[idx]
        return keep

    def _association_config(self, in_view: np.ndarray) -> tuple[AssociationConfig, np.ndarray | None]:
        """The association options of this frame and the markers' prior weights.

        With ``adaptive_clutter`` the priors follow a detection model: blobs are Poisson clutter of
        rate λ (a running mean over ``clutter_rate_frames`` of the blobs called clutter, at least
        ``clutter_rate_min``) plus the markers in view, each detected with probability P_D,j —
        ``detection_prob`` if it was associated in the last frame, ``detection_prob_hidden`` if not
        (occlusion persists: a marker hidden behind an object or a fist is likely still hidden, and
        the clutter next to it should not be taken for it). A blob's prior is then clutter
        λ / (λ + Σ P_D) and marker j P_D,j / (λ + Σ P_D): a clean scene favours markers, a
        cluttered one asks for a closer match. While re-acquiring p(clutter) is at most
        ``reacquire_p_clutter`` and all markers weigh the same.
        """
        cfg = self.config
        if not cfg.adaptive_clutter:
            return (self._acfg_reacquire if self._reacquiring else cfg.association), None
        pd = np.where(self._assoc_prev | self._reacquiring, cfg.detection_prob, cfg.detection_prob_hidden)
        pd *= in_view
        lam = max(self._clutter_rate, cfg.clutter_rate_min)
        p = lam / (lam + max(float(pd.sum()), 1e-9))
        if self._reacquiring:
            p = min(p, cfg.reacquire_p_clutter)
        return replace(cfg.association, p_clutter=min(max(float(p), 1e-3), 0.5)), pd

    def _refine_fingers(self, Y: np.ndarray, blob_depth: np.ndarray | None, acfg: AssociationConfig,
                        gate: float | None, palm_idx: np.ndarray, palm_info,
                        weights: np.ndarray | None = None, clutter_ratio: np.ndarray | None = None) -> tuple:
        """After a palm-only correction: redraw the sigma points, associate again, and correct
        chain by chain, keeping only the chains whose own NIS is plausible."""
        cfg = self.config
        f = self.filter
        ukf = f.ukf
        ukf.redraw_sigma_points()
        pm = f.predict_measurements()
        assoc = associate(Y, pm.markers, image_area_px2=self.image_area_px2, config=acfg, gate_chi2=gate,
                          measurement_depth_mm=blob_depth, marker_weights=weights,
                          clutter_log_ratio=clutter_ratio)
        labels = np.zeros(len(Y), dtype=np.int64)
        for j in palm_idx:
            i = assoc.marker_to_measurement[j]
            if i >= 0:
                labels[i] = j + 1
        n_depth, nis_sum, dof_sum = palm_info.n_depth, palm_info.nis, palm_info.dof
        for chain in CHAIN_MARKERS.values():
            idx = np.array([j for j in chain if j not in PALM_MARKERS and assoc.marker_to_measurement[j] >= 0])
            if len(idx) == 0:
                continue
            meas = assoc.marker_to_measurement[idx]
            x0, P0, sig0 = ukf.x.copy(), ukf.P.copy(), (ukf.sigmas_f, ukf.sigmas_x)
            info = f.update(pm, idx, Y[meas], None if blob_depth is None else blob_depth[meas])
            if info.dof and info.nis / info.dof > cfg.reject_nis_ratio:
                ukf.x, ukf.P = x0, P0
            else:
                labels[meas] = idx + 1
                n_depth, nis_sum, dof_sum = n_depth + info.n_depth, nis_sum + info.nis, dof_sum + info.dof
            # the next chain sees the corrected state through freshly drawn sigma points
            if info.dof and info.nis / info.dof > cfg.reject_nis_ratio:
                ukf.sigmas_f, ukf.sigmas_x = sig0
            else:
                ukf.redraw_sigma_points()
            pm = f.predict_measurements()
        return labels, int(np.count_nonzero(labels)), n_depth, float(nis_sum), int(dof_sum)

    def _update_carry(self, dt: float, seen: np.ndarray, in_view: np.ndarray | None = None) -> None:
        """Occlusion carry-over: the known input u of the joint process model (``HandFilter.theta_input_rad_s``).

        A joint is *seen* when a marker it moves (:data:`JOINT_SEEN_BY`) was associated. When a joint
        stops being seen its velocity just before — the weighted least-squares slope of its posterior
        over the last ``carry_fit_frames`` frames in which it was seen, less a dead zone of
        ``carry_deadzone_deg_s`` (jitter at rest is not motion) — becomes u_j, decaying as
        exp(−t/``carry_tau_s``): a finger that disappears mid-flexion (a fist seen from above) keeps
        flexing for a while instead of freezing; the joint limits bound it. Seen joints have u = 0.
        Only joints hidden *inside* the image carry on (``in_view`` (21,) predicted markers in view):
        a hand leaving the view tells nothing about its fingers' motion.
        """
        cfg = self.config
        f = self.filter
        if not cfg.occlusion_carry:
            self._seen_prev = seen
            return
        u = f.theta_input_rad_s * np.exp(-dt / cfg.carry_tau_s) if dt > 0 else f.theta_input_rad_s.copy()
        # a movement that was already slowing down stops where its deceleration says
        u = np.sign(u) * np.maximum(np.abs(u) - self._carry_decel * dt, 0.0)
        onset = self._seen_prev & ~seen
        if in_view is not None:
            onset &= np.any(JOINT_SEEN_BY & in_view[None, :], axis=1)
        if np.any(onset) and len(self._theta_hist) >= 3:
            v, a = _velocity_acceleration(self._theta_hist)
            dz = np.deg2rad(cfg.carry_deadzone_deg_s)
            v = np.sign(v) * np.maximum(np.abs(v) - dz, 0.0)
            decel = np.where(v * a < 0, np.abs(a), 0.0)
            u = np.where(onset, v, u)
            self._carry_decel = np.where(onset, decel, self._carry_decel)
        u[seen] = 0.0
        f.theta_input_rad_s = u
        self._theta_hist.append((self._time_s, f.x[SLICE_THETA].copy(), seen))
        self._seen_prev = seen

    def _record(self) -> None:
        h = self.history
        rec = self.filter.ukf.last_predict
        if rec is None:
            rec = PredictRecord(self.filter.x.copy(), self.filter.P.copy(), self.filter.x.copy(),
                                self.filter.P.copy(), self.filter.P.copy())
        h.predict.append(rec)
        h.x_post.append(self.filter.x.copy())
        h.P_post.append(self.filter.P.copy())
        h.segment_start.append(self._segment_start)
        self._segment_start = False

    def _check_divergence(self, status: int, n_assoc: int, nis: float, dof: int) -> int:
        cfg = self.config
        few = n_assoc < cfg.min_associated
        self._few_run = self._few_run + 1 if few else 0
        # the threshold is never below nis_ratio_min: its median is only needed above that
        thr = cfg.nis_ratio_min
        bad_nis = dof > 0 and nis / dof > thr
        if bad_nis:
            thr = self.nis_threshold()
            bad_nis = nis / dof > thr
        self._bad_nis_run = self._bad_nis_run + 1 if bad_nis else 0
        if bad_nis:
            score = self._chain_scores(*self._chain_inputs)
            ok = np.isfinite(score)
            self._bad_chain_sum += np.where(ok, score, 0.0)
            self._bad_chain_n += ok
        else:
            self._bad_chain_sum[:] = 0.0
            self._bad_chain_n[:] = 0
        if dof > 0 and not bad_nis and not self._reacquiring:
            self._nis_history.append(nis / dof)
        if self._reacquiring:
            self._good_run = 0 if (few or bad_nis) else self._good_run + 1
            if self._good_run >= cfg.reacquire_ok_frames:
                self._reacquiring = False
            elif status == STATUS_OK or status == STATUS_PREDICTED:
                status = STATUS_REACQUIRING
            # while re-acquiring a persistent NIS problem restarts the recovery
            if self._bad_nis_run >= cfg.nis_frames:
                self.reacquire(neutral_fingers=True)
                return STATUS_RESET
            return status
        if self._bad_nis_run >= cfg.nis_frames:
            if not (cfg.finger_reset and self._reset_diverged_fingers(thr)):
                self.reacquire(neutral_fingers=True)
            return STATUS_RESET
        if self._few_run >= cfg.lost_frames:
            self.reacquire(neutral_fingers=False)
            return STATUS_RESET
        return status

    def _palm_reinit(self, Y: np.ndarray, depth_mm: np.ndarray) -> bool:
        """Re-initialise the wrist pose from the palm markers found among the blobs (3D from depth)."""
        cfg = self.config
        f = self.filter
        z = sample_depth(depth_mm, Y, window_px=cfg.filter.depth_window_px, edge_mm=cfg.filter.depth_edge_mm)
        P = backproject(Y, z, self.intrinsics)
        g = f.g_w0c
        markers_w0 = markers_in_w0(f.geometry, f.x[None, SLICE_THETA])[0]
        fingers = markers_w0[[i for i in range(N_MARKERS) if i not in PALM_MARKERS]]
        lim = np.deg2rad(cfg.reinit_max_euler_deg)

        def plausible(R_b: np.ndarray, t_b: np.ndarray) -> np.ndarray:
            e = matrix_to_euler_zyx(np.swapaxes(g.R, 0, 1)[None] @ R_b)
            return np.all(np.abs(e) <= lim, axis=1)

        current = f.markers_camera_mm(f.x[None])[0]

        def n_explained(model_cam_mm: np.ndarray, tol_mm: float) -> int:
            d = np.linalg.norm(model_cam_mm[:, None] - P[None], axis=2)
            return int(np.count_nonzero(np.nanmin(d, axis=1, initial=np.inf) < tol_mm))

        def better_than_current(fit_: tuple, tol_mm: float) -> bool:
            # a pose found among the blobs replaces the current estimate only if the whole hand
            # (fingers at their estimate) explains more blobs: the current pose may see its palm
            # half hidden, and a wrong palm made of finger blobs can then have one inlier more
            R_c, t_c, _ = fit_
            return n_explained(markers_w0 @ R_c.T + t_c, tol_mm) > n_explained(current, tol_mm)

        fit = fit_palm_pose(P, f.geometry.palm_points_w0(), tol_mm=cfg.palm_tol_mm, fingers_w0_mm=fingers,
                            accept=plausible)
        if fit is not None and not better_than_current(fit, cfg.palm_tol_mm):
            return False
        if fit is None and cfg.hand_reinit_min_inliers and len(Y) <= cfg.hand_reinit_max_blobs:
            # a hand coming back into the view shows its fingers before its palm: match the whole
            # hand (21 markers, the fingers at their last estimate — a wrist movement does not bend
            # them) as one rigid body, with a looser tolerance and more inliers required (only among
            # few blobs: ~240 triples × M³ candidates, and with much clutter it would be ambiguous)
            fit = fit_palm_pose(P, markers_w0, tol_mm=cfg.hand_reinit_tol_mm,
                                min_inliers=cfg.hand_reinit_min_inliers, accept=plausible)
            if fit is not None and not better_than_current(fit, cfg.hand_reinit_tol_mm):
                return False
        if fit is None:
            return False
        R_c, t_c, _ = fit
        R = g.R.T @ R_c                      # g(t) = g_w0c⁻¹ ∘ G
        T = g.R.T @ (t_c - g.T_mm)
        euler = matrix_to_euler_zyx(R)
        x = f.x.copy()
        P0 = f.initial_covariance(theta_sigma_deg=cfg.reacquire_theta_sigma_deg,
                                  T_sigma_mm=cfg.reinit_T_sigma_mm)
        P0[SLICE_EULER, SLICE_EULER] = np.eye(3) * np.deg2rad(cfg.reinit_euler_sigma_deg) ** 2
        f.reset(theta_rad=x[SLICE_THETA], T_mm=T, euler_rad=euler, P=P0)
        self._segment_start = True
        return True

    def _reset_diverged_fingers(self, thr: float) -> bool:
        """Per-finger divergence: over the run of bad-NIS frames, the fingers whose own markers' mean
        Mahalanobis² per dof exceeds ``thr`` while the palm's does not go back to the calibration pose
        with the re-acquisition covariance; the wrist and the other fingers keep their estimate.
        Returns False (the caller resets the whole hand) when the palm itself is inconsistent or
        no single finger is to blame."""
        cfg = self.config
        with np.errstate(invalid="ignore", divide="ignore"):
            score = self._bad_chain_sum / self._bad_chain_n
        palm_bad = not np.isfinite(score[0]) or score[0] > thr
        bad_fingers = [c for g, c in enumerate(CHAIN_NAMES, start=1) if np.isfinite(score[g]) and score[g] > thr]
        self._bad_chain_sum[:] = 0.0
        self._bad_chain_n[:] = 0
        if palm_bad or not bad_fingers:
            return False
        f = self.filter
        joints = np.array([j for c in bad_fingers for j in CHAIN_JOINTS[c]])
        rows = np.arange(SLICE_THETA.start, SLICE_THETA.stop)[joints]
        x, P = f.x.copy(), f.P.copy()
        x[rows] = f.initial_angles_rad[joints]
        P[rows, :] = 0.0
        P[:, rows] = 0.0
        P[rows, rows] = np.deg2rad(cfg.reacquire_theta_sigma_deg) ** 2
        u = f.theta_input_rad_s.copy()
        u[joints] = 0.0
        self._theta_rate2[joints] = self._theta_sd_hi[joints] ** 2
        f.ukf.x, f.ukf.P = f.constrain(x[None])[0], P
        f.theta_input_rad_s = u
        self._bad_nis_run = 0
        self._segment_start = True
        return True

    def nis_threshold(self) -> float:
        """NIS per dof above which a frame counts as inconsistent: ``nis_adapt_factor`` × the median
        of the recent good frames, within [``nis_ratio_min``, ``nis_ratio_max``] (adapts to the
        actual noise of the sensor and scene; the fixed maximum applies until 10 frames are known)."""
        cfg = self.config
        if len(self._nis_history) < 10:
            return cfg.nis_ratio_max
        med = float(np.median(np.fromiter(self._nis_history, float)))
        return float(np.clip(cfg.nis_adapt_factor * med, cfg.nis_ratio_min, cfg.nis_ratio_max))

    def reacquire(self, *, neutral_fingers: bool = True) -> None:
        """Start re-acquisition: inflate the covariance (fingers, wrist position and angles), v = 0,
        wide association gate and low clutter prior until the track is confirmed.

        ``neutral_fingers``: put the fingers back to the calibration pose (after a divergence:
        the finger estimate is not to be trusted); otherwise keep their last estimate (the
        markers were merely hidden, e.g. in a fist).
        """
        cfg = self.config
        f = self.filter
        x = f.x.copy()
        P = f.initial_covariance(theta_sigma_deg=cfg.reacquire_theta_sigma_deg,
                                 T_sigma_mm=cfg.reacquire_T_sigma_mm)
        e_sd = np.deg2rad(cfg.reacquire_euler_sigma_deg)
        P[SLICE_EULER, SLICE_EULER] = np.eye(3) * e_sd ** 2
        theta = f.initial_angles_rad if neutral_fingers else x[SLICE_THETA]
        f.reset(theta_rad=theta, T_mm=x[SLICE_T], euler_rad=x[SLICE_EULER], P=P)
        self._reacquiring = True
        self._theta_rate2 = self._theta_sd_hi ** 2
        self._good_run = 0
        self._bad_nis_run = 0
        self._few_run = 0
        self._bad_chain_sum[:] = 0.0
        self._bad_chain_n[:] = 0
        self._segment_start = True

    def _estimate(self, frame_index: int, timestamp_us: int | None, status: int, observed: np.ndarray,
                  labels: np.ndarray, n_assoc: int, n_clutter: int, n_depth: int, nis: float,
                  dof: int) -> FrameEstimate:
        f = self.filter
        x, P = f.x.copy(), f.P.copy()
        g = f.g_w0c
        theta = x[SLICE_THETA]
        markers = f.markers_camera_mm(x[None])[0]
        std = np.sqrt(np.maximum(np.diag(P)[SLICE_THETA], 0.0))
        return FrameEstimate(
            frame_index=frame_index, timestamp_us=int(timestamp_us if timestamp_us is not None else -1),
            status=status, x=x, P=P,
            angles_deg=np.rad2deg(theta), angles_std_deg=np.rad2deg(std),
            dip_deg=np.rad2deg(dip_from_pip(theta)),
            wrist_position_mm=g.R @ x[SLICE_T] + g.T_mm,
            wrist_velocity_mm_s=g.R @ x[SLICE_V],
            wrist_euler_deg=np.rad2deg(x[SLICE_EULER]),
            markers_position_mm=markers, markers_observed_px=observed, labels=labels,
            n_associated=int(n_assoc), n_clutter=int(n_clutter), n_depth=int(n_depth),
            nis=float(nis), nis_dof=int(dof))

    # -- offline ------------------------------------------------------------------------
    def smoothed_states(self) -> tuple[np.ndarray, np.ndarray]:
        """Unscented RTS smoothing of every frame stepped so far (needs ``keep_history``).

        Returns ``(xs (N, 26), Ps (N, 26, 26))``.
        """
        if self.history is None:
            raise ValueError("smoothing needs TrackerConfig(keep_history=True)")
        h = self.history
        if not h.x_post:
            return np.zeros((0, 26)), np.zeros((0, 26, 26))
        return rts_smooth(np.array(h.x_post), np.array(h.P_post), h.predict, h.segment_start,
                          residual=state_residual, constrain=self.filter.constrain)

    def outputs_from_states(self, xs: np.ndarray, Ps: np.ndarray) -> dict[str, np.ndarray]:
        """Camera-frame outputs (TrackWriter names) of (N, 26) states, batched."""
        f = self.filter
        g = f.g_w0c
        theta = xs[:, SLICE_THETA]
        std = np.sqrt(np.maximum(np.diagonal(Ps, axis1=1, axis2=2)[:, SLICE_THETA], 0.0))
        return dict(angles_deg=np.rad2deg(theta), angles_std_deg=np.rad2deg(std),
                    wrist_position_mm=xs[:, SLICE_T] @ g.R.T + g.T_mm,
                    wrist_velocity_mm_s=xs[:, SLICE_V] @ g.R.T,
                    wrist_euler_deg=np.rad2deg(xs[:, SLICE_EULER]),
                    markers_position_mm=f.markers_camera_mm(xs))


# Per-frame quality datasets the track command adds to the docs/output-format.md#layout (TrackWriter ``extra``).
