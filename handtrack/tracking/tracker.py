"""The per-frame tracking loop: predict → associate → gate → update → learn → verdict → estimate.

:class:`Tracker` owns the state (a :class:`~handtrack.filter.hand_filter.HandFilter`) and composes
the parts of the method, each with its own state and sub-config of :class:`TrackerConfig`:

==========  =========================================================  ======================================
step        part (module)                                              config
==========  =========================================================  ======================================
predict     interval (clock), adapted joint σ (joint_noise)            ``fps``, ``max_dt_s``, ``joint_noise``
associate   clutter prior + static clutter map (clutter)               ``clutter``, ``association``
gate        link / reach / palm distances in 3D (links)                ``links``
update      correction with palm retry, a ``Correction`` (correction)  ``reject_nis_ratio``, ``min_associated``
learn       joint σ, occlusion carry-over (carry), clutter model,      ``joint_noise``, ``carry``, ``clutter``
            smoother history (history)                                 ``keep_history``
verdict     divergence monitor, a ``Verdict`` (divergence); recovery   ``divergence``, ``recovery``
            (recovery: re-acquisition, palm search with palm_fit)
estimate    ``FrameEstimate`` (outputs); next search box               ``search``
            (search_region)
==========  =========================================================  ======================================

Each call of :meth:`Tracker.step` takes the blob centroids of one frame (and optionally its colour and
registered depth images) and returns a :class:`FrameEstimate` whose arrays are always finite. A frame
the filter could not use is flagged in ``status`` (written as ``quality/status``):

====  ============  ===========================================================
code  name          meaning
====  ============  ===========================================================
0     ok            corrected with ≥ ``min_associated`` markers
1     predicted     too few associated markers: the estimate is the prediction
2     reacquiring   the track was lost; wide gate, uncertain pose
3     reset         divergence detected at this frame, the filter was reset
4     numerical     the filter failed numerically; last good state restored
5     inferred      reported only (the estimate's status): ok, but most joints held by the prior
====  ============  ===========================================================

Recovery needs no new calibration: after a divergence the finger angles go back to the calibration
pose (after a run of hidden markers they keep their last estimate), the velocity goes to zero, the
covariance is inflated and association runs with the wide gate and low clutter prior of ``recovery``
until ``divergence.ok_frames`` consecutive good frames. While re-acquiring, or after
``recovery.search_after_frames`` frames with too few associations, the palm is searched among the
blobs in 3D (:func:`~handtrack.tracking.recovery.search_palm`).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from handtrack.filter.hand_filter import MARKER_DEPENDS, HandFilter, PredictedMeasurements
from handtrack.filter.ukf import FilterNumericalError
from handtrack.model.camera import project, sample_depth
from handtrack.model.conventions import SLICE_THETA, SLICE_V
from handtrack.model.surface import SurfaceSizes, fallback_sizes
from handtrack.tracking.association import AppearanceModel, Association, BlobAppearance, associate
from handtrack.tracking.carry import OcclusionCarry
from handtrack.tracking.clock import FrameClock
from handtrack.tracking.clutter import ClutterPrior, MovingClutterMap, StaticClutterMap, combine_log_ratios
from handtrack.tracking.config import TrackerConfig
from handtrack.tracking.correction import Correction, correct, no_correction
from handtrack.tracking.divergence import (REACQUIRE, REACQUIRE_KEEP_FINGERS, RESET_FINGERS, DivergenceMonitor,
                                           Verdict, chain_scores)
from handtrack.tracking.estimate import STATUS_NUMERICAL, STATUS_OK, STATUS_REACQUIRING, FrameEstimate
from handtrack.tracking.hand_segment import SkinColour
from handtrack.tracking.history import StepHistory
from handtrack.tracking.joint_noise import JointNoise
from handtrack.tracking.links import LinkCheck
from handtrack.tracking.outputs import frame_estimate, outputs_from_states
from handtrack.tracking.recovery import reset_fingers, reset_for_reacquisition, search_palm
from handtrack.tracking.search_region import SearchRegion
from handtrack.tracking.missed_markers import (marker_visibility, missed_marker_residuals, missed_markers,
                                               occluder_factor)
from handtrack.tracking.surface_term import (FLEXION_JOINTS, JOINT_PRIMITIVES, SurfaceData, refine_with_surface,
                                              select_surface_data, skin_samples, state_capsules)

__all__ = ["Tracker", "TrackerConfig", "appearance_from_calibration"]

_SEEN_BY_F = MARKER_DEPENDS.astype(float)   # (17, 21): a joint is seen when a marker it moves is associated


@dataclass(frozen=True)
class _Frame:
    """One frame after predict → associate (→ gate): what the update and the learning steps use.
    ``idx`` the markers associated to the blobs ``meas_idx``; ``gate_chi2`` the gate in force."""

    pm: PredictedMeasurements
    theta_prior: np.ndarray
    blob_depth: np.ndarray | None
    assoc: Association
    gate_chi2: float
    reassociate: Callable
    labels: np.ndarray
    idx: np.ndarray
    meas_idx: np.ndarray
    n_link_dropped: int = 0

    def chain_scores(self, labels: np.ndarray) -> np.ndarray:
        """(6,) per-chain scores of the final ``labels`` (:func:`chain_scores`)."""
        m = self.pm.markers
        return chain_scores(labels, self.assoc.mahalanobis2, self.blob_depth, m.z_mm, m.z_var_mm2)


class Tracker:
    """Stateful frame-by-frame hand tracker.

    Build it from a calibration (:meth:`from_calibration`) or from its parts.
    """

    def __init__(self, geometry, g_w0c, intrinsics, *, initial_angles_rad: np.ndarray,
                 config: TrackerConfig = TrackerConfig(), surface_sizes: SurfaceSizes | None = None,
                 appearance: AppearanceModel | None = None) -> None:
        self.config = config
        self.appearance = appearance
        self.surface_sizes = fallback_sizes(geometry) if surface_sizes is None else surface_sizes
        self._surface_rng = np.random.default_rng(0)
        self.skin = SkinColour(config.surface.segment)   # learnt online from pixels the model explains
        self.intrinsics = intrinsics
        self.filter = HandFilter(geometry, g_w0c, intrinsics, initial_angles_rad=initial_angles_rad,
                                 config=config.filter)
        self.image_area_px2 = float(intrinsics.width * intrinsics.height)
        self.monitor = DivergenceMonitor(config.divergence, min_associated=config.min_associated)
        self.clutter_prior = ClutterPrior(config.association, config.recovery.p_clutter, config.clutter)
        self.static_map = StaticClutterMap(self.image_area_px2, config.clutter)
        self.moving_map = MovingClutterMap(self.image_area_px2, config.clutter)
        self.links = LinkCheck(geometry, intrinsics, config.links)
        self.joint_noise = JointNoise(config.filter.theta_sigma_rad_s(), config.joint_noise)
        self.carry = OcclusionCarry(config.carry)
        self.search_region = SearchRegion(intrinsics, config.search)
        self.history = StepHistory() if config.keep_history else None
        self.clock = FrameClock(config.fps, config.max_dt_s)
        self._n_steps = 0
        self._last_good = self.filter.snapshot()
        self._segment_start = True
        self._blobs: BlobAppearance | None = None

    @classmethod
    def from_calibration(cls, calibration: Any, config: TrackerConfig = TrackerConfig()) -> "Tracker":
        """From a :class:`handtrack.calib.calibration.Calibration` (geometry, g_w0c, intrinsics, initial angles,
        and the skin sizes measured at calibration for the surface term; the marker's appearance
        from the calibration's detector, :func:`appearance_from_calibration`)."""
        return cls(calibration.geometry, calibration.g_w0c, calibration.intrinsics,
                   initial_angles_rad=np.deg2rad(np.asarray(calibration.initial_angles_deg, dtype=float)),
                   config=config, surface_sizes=calibration.surface_sizes,
                   appearance=appearance_from_calibration(calibration))

    @property
    def reacquiring(self) -> bool:
        return self.monitor.reacquiring

    @property
    def n_steps(self) -> int:
        """Frames stepped so far."""
        return self._n_steps

    def search_roi(self) -> tuple[float, float, float, float] | None:
        """Where to look for the next frame's blobs: ``(u0, v0, u1, v1)`` px, or None for the whole
        image (see :meth:`SearchRegion.box`). Blobs outside cannot be markers of a tracked hand."""
        return self.search_region.box(self._n_steps, reacquiring=self.reacquiring)

    def nis_threshold(self) -> float:
        """NIS per dof above which a frame counts as inconsistent (:meth:`DivergenceMonitor.nis_threshold`)."""
        return self.monitor.nis_threshold()

    def step(self, centroids_px: np.ndarray, *, depth_mm: np.ndarray | None = None,
             timestamp_us: int | None = None, frame_index: int | None = None,
             roi: tuple[float, float, float, float] | None = None,
             blobs: BlobAppearance | None = None, rgb: np.ndarray | None = None) -> FrameEstimate:
        """Track one frame: ``centroids_px`` (M, 2) blob centroids (u, v), ``depth_mm`` (H, W) registered depth.

        ``roi`` the box (u0, v0, u1, v1) the blobs were searched in (None: the whole image), e.g.
        :meth:`search_roi`; the static clutter map does not forget items outside it. ``blobs`` the
        blobs' area, elongation and colour score (the appearance terms of the association). ``rgb``
        (H, W, 3) uint8 the colour image registered to the depth: the surface term's hand segmentation
        learns and tests the skin colour on it (without it the term segments by depth only).
        """
        Y = np.asarray(centroids_px, dtype=float).reshape(-1, 2)
        finite = np.all(np.isfinite(Y), axis=1)
        Y = Y[finite]
        self._blobs = None if blobs is None or len(blobs.area_px) != len(finite) else blobs.subset(finite)
        frame_index = self._n_steps if frame_index is None else int(frame_index)
        dt = self.clock.dt(timestamp_us)
        self._search_palm(Y, depth_mm)
        frame = None
        try:
            pm, theta_prior = self._predict(dt)                                       # predict
            frame = self._gate(Y, self._associate(Y, depth_mm, pm, theta_prior))      # associate, gate
            corr = self._update(Y, frame)                                             # update
            if self._surface_runs(depth_mm, corr):
                corr = self._refine_surface(depth_mm, corr, frame, Y, rgb)            # depth surface
        except FilterNumericalError:
            self.filter.restore(self._last_good)
            corr = no_correction(STATUS_NUMERICAL, len(Y))
        self._learn(Y, frame, corr, dt, roi)                                          # learn
        verdict = self.monitor.observe(corr.status, corr.n_associated, corr.nis, corr.dof,
                                       lambda: self._chain_scores(frame, corr))       # verdict
        status = self._apply(verdict)
        if status in (STATUS_OK, STATUS_REACQUIRING) and corr.n_associated >= self.config.min_associated:
            self._last_good = self.filter.snapshot()
        self._n_steps += 1
        est = frame_estimate(self.filter, frame_index, timestamp_us, status, corr, len(Y))
        self._remember_region(status, corr, est, frame)
        return est

    # -- the steps ----------------------------------------------------------------------
    def _search_palm(self, Y: np.ndarray, depth_mm: np.ndarray | None) -> None:
        """While re-acquiring or after a run of too-few frames: look for the palm in 3D."""
        cfg, mon = self.config, self.monitor
        if ((mon.reacquiring or mon.few_run >= cfg.recovery.search_after_frames) and cfg.recovery.palm_search
                and cfg.filter.use_depth and depth_mm is not None and mon.good_run == 0 and len(Y) >= 4):
            if search_palm(self.filter, self.intrinsics, Y, depth_mm, cfg.recovery):
                self._segment_start = True

    def _predict(self, dt: float) -> tuple[PredictedMeasurements, np.ndarray]:
        """Predict with this frame's joint noise; returns the predicted measurements and θ⁻ (17,)."""
        if self.config.joint_noise.adaptive:
            self.filter.set_joint_noise(self.joint_noise.sigma_rad_s())
        self.filter.predict(dt, keep_record=self.history is not None)
        theta_prior = self.filter.x[SLICE_THETA].copy()
        return self.filter.predict_measurements(), theta_prior

    def _associate(self, Y: np.ndarray, depth_mm: np.ndarray | None, pm: PredictedMeasurements,
                   theta_prior: np.ndarray) -> _Frame:
        """Associate the blobs with the prior of the clutter model (wide gate while re-acquiring)."""
        cfg = self.config
        reacquiring = self.monitor.reacquiring
        gate = cfg.recovery.gate_chi2 if reacquiring else None
        acfg, weights = self.clutter_prior.association_config(pm.markers.in_view, reacquiring=reacquiring)
        blob_depth = None
        if depth_mm is not None and cfg.filter.use_depth:
            blob_depth = sample_depth(depth_mm, Y, window_px=cfg.filter.depth_window_px,
                                      edge_mm=cfg.filter.depth_edge_mm)
        clutter_ratio = combine_log_ratios(self.static_map.log_ratio(Y), self.moving_map.log_ratio(
            Y, blob_depth, depth_range_mm=acfg.depth_range_mm, depth_outlier_prob=acfg.depth_outlier_prob))
        blobs, appearance = self._blobs, self.appearance

        def reassociate(markers) -> Association:
            return associate(Y, markers, image_area_px2=self.image_area_px2, config=acfg, gate_chi2=gate,
                             measurement_depth_mm=blob_depth, marker_weights=weights,
                             clutter_log_ratio=clutter_ratio, blobs=blobs, appearance_model=appearance)

        assoc = reassociate(pm.markers)
        idx = assoc.associated_markers
        return _Frame(pm, theta_prior, blob_depth, assoc, gate if gate is not None else acfg.gate_chi2,
                      reassociate, assoc.labels, idx, assoc.marker_to_measurement[idx])

    def _gate(self, Y: np.ndarray, frame: _Frame) -> _Frame:
        """Drop the associations that break the hand's link lengths (:class:`LinkCheck`, needs depth)."""
        idx, meas_idx = frame.idx, frame.meas_idx
        if not (self.config.links.enabled and frame.blob_depth is not None and len(idx)):
            return frame
        keep = self.links.keep(Y, frame.blob_depth, idx, meas_idx, frame.assoc.mahalanobis2)
        if np.all(keep):
            return frame
        labels = frame.labels.copy()
        labels[meas_idx[~keep]] = 0
        return replace(frame, labels=labels, idx=idx[keep], meas_idx=meas_idx[keep],
                       n_link_dropped=int(np.count_nonzero(~keep)))

    def _update(self, Y: np.ndarray, g: _Frame) -> Correction:
        cfg = self.config
        return correct(self.filter, g.pm, Y, g.blob_depth, g.labels, g.idx, g.meas_idx,
                       min_associated=cfg.min_associated, reject_nis_ratio=cfg.reject_nis_ratio,
                       velocity_decay=cfg.predicted_velocity_decay, reassociate=g.reassociate)

    def _surface_runs(self, depth_mm: np.ndarray | None, corr: Correction) -> bool:
        """The MAP refinement runs on an ok frame: with the depth surface term (``surface.enabled``, a depth
        image) and/or the missed-marker rows (``missed_markers.enabled``; without depth only when
        ``missed_markers.without_depth``)."""
        cfg = self.config
        mm = cfg.missed_markers
        return corr.status == STATUS_OK and ((cfg.surface.enabled and depth_mm is not None)
                                             or (mm.enabled and (depth_mm is not None or mm.without_depth)))

    def _refine_surface(self, depth_mm: np.ndarray | None, corr: Correction, g: _Frame | None = None,
                        Y: np.ndarray | None = None, rgb: np.ndarray | None = None) -> Correction:
        """The MAP refinement of the joints no associated marker measures
        (:func:`~handtrack.tracking.surface_term.refine_with_surface`): the depth surface term's rows when
        it is on, the rows of the markers predicted visible but not detected
        (:mod:`~handtrack.tracking.missed_markers`, needs the frame ``g`` and its blobs ``Y``) when they are;
        records ``depth_joints``. First the skin colour learns from the pixels on the capsules the markers
        hold (when due)."""
        f, cfg = self.filter, self.config.surface
        use_depth = cfg.enabled and depth_mm is not None
        associated = np.all(np.isfinite(corr.observed_px), axis=1)
        seen = (_SEEN_BY_F @ associated) > 0
        free = ~seen & (FLEXION_JOINTS if cfg.flexion_only else True)
        learn = use_depth and rgb is not None and cfg.segment.colour and self.skin.due(self._n_steps)
        if not free.any() and not learn:
            return replace(corr, depth_joints=np.zeros_like(free))
        caps = state_capsules(f.geometry, self.surface_sizes, f.g_w0c, f.x) if use_depth else None
        if learn:
            measured = ~JOINT_PRIMITIVES[~seen].any(axis=0)
            self.skin.learn(skin_samples(depth_mm, rgb, self.intrinsics, caps, measured, cfg.pixels,
                                         cfg.segment.learn_margin_mm))
        if not free.any():
            return replace(corr, depth_joints=np.zeros_like(free))
        extra = None
        if self.config.missed_markers.enabled and g is not None and Y is not None:
            extra = self._missed_marker_rows(depth_mm, corr, g, Y, associated, free)
        if use_depth:
            data = select_surface_data(depth_mm, self.intrinsics, caps, JOINT_PRIMITIVES[free].any(axis=0),
                                       cfg.pixels, self._surface_rng, rgb=rgb, skin=self.skin, segment=cfg.segment)
        else:
            data = SurfaceData.empty()
        if extra is None and not data.has_rows:
            return replace(corr, depth_joints=np.zeros_like(free))
        out = refine_with_surface(f.geometry, self.surface_sizes, f.g_w0c, self.intrinsics, f.x.copy(), f.P.copy(),
                                  free, data, cfg, constrain=f.constrain, extra_residuals=extra)
        f.set_state(out.x, out.P)
        # evidence code 1 is "measured by the depth surface": only where depth pixels were used (the
        # missed-marker rows alone bound a joint from one side; they measure nothing)
        measured_by_depth = use_depth and bool(len(data.points_mm) or len(data.far_points_mm))
        return replace(corr, depth_joints=out.depth_joints if measured_by_depth else np.zeros_like(free))

    def _missed_marker_rows(self, depth_mm: np.ndarray | None, corr: Correction, g: _Frame, Y: np.ndarray,
                            associated: np.ndarray, free: np.ndarray):
        """The residual function of the markers that move a free joint, are predicted in view, were not
        associated and have no unassociated blob in their gate (:func:`missed_markers`); None if none."""
        f, mcfg = self.filter, self.config.missed_markers
        missed = missed_markers(associated, g.pm.markers.in_view, corr.labels, g.assoc.mahalanobis2, g.gate_chi2,
                                Y, g.pm.markers.y_px, candidate_px=mcfg.candidate_px)
        idx = np.flatnonzero(missed & MARKER_DEPENDS[free].any(axis=0))
        if len(idx) == 0:
            return None
        vis = marker_visibility(f.geometry, self.surface_sizes, f.g_w0c, f.x, mcfg, idx)
        occ = occluder_factor(depth_mm, project(vis.points_mm[0], self.intrinsics), vis.z_mm[0], mcfg)
        return missed_marker_residuals(f.geometry, self.surface_sizes, f.g_w0c, idx, occ, mcfg)

    def _learn(self, Y: np.ndarray, g: _Frame | None, corr: Correction, dt: float, roi) -> None:
        """After the correction: history for the smoother, joint noise, carry-over, clutter model."""
        cfg = self.config
        confident = corr.status == STATUS_OK and not self.monitor.reacquiring
        if self.history is not None:
            if corr.status == STATUS_NUMERICAL:
                self._segment_start = True
            self.history.record(self.filter, self._segment_start)
            self._segment_start = False
        associated = np.all(np.isfinite(corr.observed_px), axis=1)
        self.clutter_prior.associated_prev = associated
        seen = (_SEEN_BY_F @ associated) > 0          # joints with an associated marker
        if cfg.joint_noise.adaptive and confident and dt > 0:
            self.joint_noise.adapt(self.filter.x[SLICE_THETA] - g.theta_prior, dt, seen)
        self.carry.update(self.filter, dt, seen, None if g is None else g.pm.markers.in_view)
        if cfg.clutter.static_map and corr.status != STATUS_NUMERICAL and g is not None:
            self.static_map.update(Y, corr.labels, g.assoc.mahalanobis2, g.gate_chi2, g.pm.markers.in_view,
                                   certify=confident, roi=roi)
        if cfg.clutter.moving_map and corr.status != STATUS_NUMERICAL and g is not None:
            self.moving_map.update(Y, corr.labels, g.assoc.mahalanobis2, g.gate_chi2, g.pm.markers.in_view,
                                   certify=confident, clutter_posterior=g.assoc.posteriors[:, 0],
                                   depth_mm=g.blob_depth)
        if confident:
            # blobs dropped by the chain check are doubtful, not evidence of clutter
            self.clutter_prior.learn(len(Y) - corr.n_associated - g.n_link_dropped)

    @staticmethod
    def _chain_scores(frame: _Frame | None, corr: Correction) -> np.ndarray:
        if frame is None:
            return chain_scores(corr.labels, None, None, None, None)
        return frame.chain_scores(corr.labels)

    def _apply(self, verdict: Verdict) -> int:
        """Carry out the monitor's verdict; returns the frame's status."""
        if verdict.action == REACQUIRE:
            self.reacquire(neutral_fingers=True)
        elif verdict.action == REACQUIRE_KEEP_FINGERS:
            self.reacquire(neutral_fingers=False)
        elif verdict.action == RESET_FINGERS:
            self.reset_fingers(verdict.fingers)
        return verdict.status

    def reset_fingers(self, fingers: tuple[str, ...]) -> None:
        """Only ``fingers`` (chain names) diverged: back to the calibration pose with the
        re-acquisition σ; the wrist and the other fingers keep their estimate."""
        joints = reset_fingers(self.filter, fingers, self.config.recovery.theta_sigma_deg)
        self.joint_noise.reset(joints)
        self._segment_start = True

    def reacquire(self, *, neutral_fingers: bool = True) -> None:
        """Start re-acquisition: inflate the covariance (fingers, wrist position and angles), v = 0,
        wide association gate and low clutter prior until the track is confirmed.

        ``neutral_fingers``: put the fingers back to the calibration pose (after a divergence:
        the finger estimate is not to be trusted); otherwise keep their last estimate (the
        markers were merely hidden, e.g. in a fist).
        """
        reset_for_reacquisition(self.filter, self.config.recovery, neutral_fingers=neutral_fingers)
        self.monitor.start_reacquisition()
        self.joint_noise.reset()
        self._segment_start = True

    def _remember_region(self, status: int, corr: Correction, est: FrameEstimate, g: _Frame | None) -> None:
        """Remember what :meth:`search_roi` needs (only after a confidently tracked frame)."""
        self.search_region.forget()
        if status != STATUS_OK or corr.n_associated < self.config.min_associated or g is None:
            return
        v_cam = self.filter.g_w0c.R @ self.filter.x[SLICE_V]
        self.search_region.remember(est.markers_position_mm, g.pm.markers.S_px2, v_cam, self.config.fps)

    # -- offline ------------------------------------------------------------------------
    def smoothed_states(self) -> tuple[np.ndarray, np.ndarray]:
        """Unscented RTS smoothing of every frame stepped so far (needs ``keep_history``).

        Returns ``(xs (N, 26), Ps (N, 26, 26))``.
        """
        if self.history is None:
            raise ValueError("smoothing needs TrackerConfig(keep_history=True)")
        return self.history.smooth(self.filter)

    def outputs_from_states(self, xs: np.ndarray, Ps: np.ndarray) -> dict[str, np.ndarray]:
        """Camera-frame outputs (TrackWriter names) of (N, 26) states, batched."""
        return outputs_from_states(self.filter, xs, Ps)


def appearance_from_calibration(calibration: Any) -> AppearanceModel | None:
    """The calibrated marker's appearance: the median blob area of the calibration's markers
    (``detector.marker_area_px``) at their median depth, the detector's area and elongation limits;
    None when the calibration measured no marker area (the appearance terms are then off)."""
    det = getattr(calibration, "detector", None)
    area = getattr(det, "marker_area_px", None)
    points = getattr(calibration, "points_mm", None)
    if det is None or area is None or points is None or not np.isfinite(area) or area <= 0:
        return None
    z = np.asarray(points, dtype=float)[:, 2]
    z = z[np.isfinite(z) & (z > 0)]
    if len(z) == 0:
        return None
    lo, hi = det.area_limits_px(calibration.intrinsics.width)
    return AppearanceModel(marker_area_px=float(area), marker_depth_mm=float(np.median(z)), min_area_px=float(lo),
                           max_area_px=float(hi), max_aspect=float(det.max_aspect))
