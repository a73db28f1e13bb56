"""The parts of the tracker, each alone: configs, divergence monitor, clutter model, link check,
joint noise, occlusion carry-over, search region, palm search reset."""

from __future__ import annotations

import numpy as np
import pytest

from handtrack.model.conventions import N_JOINTS, SLICE_THETA, STATE_DIM
from handtrack.tracking.association import AssociationConfig
from handtrack.tracking.carry import CarryConfig, OcclusionCarry
from handtrack.tracking.clutter import ClutterConfig, ClutterPrior, StaticClutterMap
from handtrack.tracking.config import TrackerConfig
from handtrack.tracking.divergence import (KEEP, REACQUIRE, REACQUIRE_KEEP_FINGERS, RESET_FINGERS, DivergenceConfig,
                                           DivergenceMonitor, chain_scores)
from handtrack.tracking.estimate import STATUS_OK, STATUS_PREDICTED, STATUS_REACQUIRING, STATUS_RESET
from handtrack.tracking.joint_noise import JointNoise, JointNoiseConfig
from handtrack.tracking.links import LinkCheck, LinkConfig
from handtrack.tracking.recovery import RecoveryConfig
from handtrack.tracking.search_region import SearchRegion, SearchRegionConfig
from fixtures.fk_clips import make_fk_clip


# -- configs -------------------------------------------------------------------------------
@pytest.mark.parametrize("make, field, value", [
    (DivergenceConfig, "nis_frames", 0),
    (DivergenceConfig, "nis_ratio_min", 9.0),          # above nis_ratio_max
    (ClutterConfig, "detection_prob", 1.5),
    (ClutterConfig, "static_sigma_px", 0.0),
    (RecoveryConfig, "p_clutter", -0.1),
    (RecoveryConfig, "max_euler_deg", (90.0, 85.0)),
    (LinkConfig, "tol_mm", -1.0),
    (JointNoiseConfig, "min_factor", 2.0),             # above max_factor
    (CarryConfig, "tau_s", 0.0),
    (SearchRegionConfig, "max_share", 1.5),
    (TrackerConfig, "fps", 0.0),
    (TrackerConfig, "predicted_velocity_decay", 2.0),
])
def test_a_bad_config_value_is_refused_naming_the_field(make, field, value):
    with pytest.raises(ValueError, match=field) as err:
        make(**{field: value})
    assert repr(value) in str(err.value)


def test_default_configs_are_valid_and_small():
    cfg = TrackerConfig()
    assert len(cfg.__dataclass_fields__) <= 17
    for sub in (cfg.divergence, cfg.recovery, cfg.clutter, cfg.links, cfg.joint_noise, cfg.carry, cfg.search,
                cfg.surface, cfg.surface.pixels, cfg.missed_markers):
        assert len(sub.__dataclass_fields__) <= 15, type(sub).__name__


# -- divergence monitor --------------------------------------------------------------------
def _observe(mon, n, nis_per_dof, *, n_assoc=21, dof=42, scores=None):
    calls = []

    def score_fn():
        calls.append(1)
        return np.full(6, np.nan) if scores is None else np.asarray(scores, float)

    verdicts = [mon.observe(STATUS_OK, n_assoc, nis_per_dof * dof, dof, score_fn) for _ in range(n)]
    return verdicts, len(calls)


def test_monitor_keeps_a_consistent_track_and_adapts_its_threshold():
    mon = DivergenceMonitor(DivergenceConfig())
    assert mon.nis_threshold() == 6.0                       # fixed maximum until 10 good frames
    verdicts, n_scored = _observe(mon, 12, 0.4)
    assert all(v.status == STATUS_OK and v.action == KEEP for v in verdicts)
    assert n_scored == 0                                    # chain scores only on bad frames
    assert mon.nis_threshold() == pytest.approx(8 * 0.4)   # nis_adapt_factor × median


def test_monitor_declares_divergence_after_nis_frames_bad_frames():
    mon = DivergenceMonitor(DivergenceConfig(nis_frames=4))
    verdicts, n_scored = _observe(mon, 4, 20.0)
    assert [v.action for v in verdicts] == [KEEP, KEEP, KEEP, REACQUIRE]   # the palm is not seen: whole hand
    assert verdicts[-1].status == STATUS_RESET and n_scored == 4
    mon2 = DivergenceMonitor(DivergenceConfig(nis_frames=4))
    _observe(mon2, 3, 20.0)
    assert _observe(mon2, 1, 0.5)[0][0].action == KEEP   # a good frame breaks the run
    assert mon2.bad_nis_run == 0


def test_monitor_blames_single_fingers_or_the_whole_hand():
    mon = DivergenceMonitor(DivergenceConfig(nis_frames=2))
    v = _observe(mon, 2, 20.0, scores=[0.5, 0.5, 30.0, 0.5, 30.0, 0.5])[0][-1]
    assert v.action == RESET_FINGERS and v.fingers == ("index", "ring") and mon.bad_nis_run == 0
    off = DivergenceMonitor(DivergenceConfig(nis_frames=2, finger_reset=False))
    assert _observe(off, 2, 20.0, scores=[0.5, 0.5, 30.0, 0.5, 30.0, 0.5])[0][-1].action == REACQUIRE


def test_monitor_loses_the_track_after_lost_frames_with_too_few_markers():
    mon = DivergenceMonitor(DivergenceConfig(lost_frames=5), min_associated=3)
    verdicts, _ = _observe(mon, 5, 0.0, n_assoc=2, dof=0)
    assert [v.action for v in verdicts[:4]] == [KEEP] * 4
    assert verdicts[4].action == REACQUIRE_KEEP_FINGERS and verdicts[4].status == STATUS_RESET


def test_monitor_confirms_a_reacquired_track_after_ok_frames():
    mon = DivergenceMonitor(DivergenceConfig(ok_frames=3))
    mon.start_reacquisition()
    v = mon.observe(STATUS_PREDICTED, 0, 0.0, 0, lambda: np.full(6, np.nan))
    assert v.status == STATUS_REACQUIRING and mon.reacquiring
    verdicts, _ = _observe(mon, 3, 0.5)
    assert [v.status for v in verdicts] == [STATUS_REACQUIRING, STATUS_REACQUIRING, STATUS_OK]
    assert not mon.reacquiring


def test_chain_scores_group_palm_and_fingers():
    labels = np.zeros(21, dtype=np.int64)
    labels[[0, 8]] = [1, 9]                                  # blob 0 = WRIST, blob 8 = INDEX_TIP
    m2 = np.full((21, 21), 4.0)
    s = chain_scores(labels, m2, None, None, None)
    assert s[0] == pytest.approx(2.0) and s[2] == pytest.approx(2.0)   # m² / 2 dof
    assert np.isnan(s[[1, 3, 4, 5]]).all()
    assert np.isnan(chain_scores(labels, None, None, None, None)).all()


# -- clutter model ---------------------------------------------------------------------------
def test_clutter_prior_follows_the_rate_and_is_low_while_reacquiring():
    prior = ClutterPrior(AssociationConfig(), 0.05, ClutterConfig(rate_init=4.0, rate_frames=2.0))
    in_view = np.ones(21, bool)
    p0 = prior.association_config(in_view, reacquiring=False)[0].p_clutter
    prior.learn(20)
    p1, w = prior.association_config(in_view, reacquiring=False)
    assert p1.p_clutter > p0 and prior.rate == pytest.approx(12.0)
    np.testing.assert_allclose(w, 0.9)
    assert prior.association_config(in_view, reacquiring=True)[0].p_clutter <= 0.05
    fixed = ClutterPrior(AssociationConfig(p_clutter=0.2), 0.05, ClutterConfig(adaptive=False))
    assert fixed.association_config(in_view, reacquiring=False) == (AssociationConfig(p_clutter=0.2), None)
    assert fixed.association_config(in_view, reacquiring=True)[0].p_clutter == 0.05


def _map_step(smap, Y, *, certify=True, m2=None, roi=None):
    m2 = np.full((len(Y), 21), 100.0) if m2 is None else m2
    smap.update(np.asarray(Y, float), np.zeros(len(Y), dtype=np.int64), m2, 9.0, np.ones(21, bool),
                certify=certify, roi=roi)


def test_static_map_learns_certified_clutter_and_forgets_what_is_gone():
    cfg = ClutterConfig(static_min_frames=3, static_forget_frames=2)
    smap = StaticClutterMap(640.0 * 480.0, cfg)
    item, elsewhere = np.array([[100.0, 50.0]]), np.array([[400.0, 300.0]])
    for _ in range(2):
        _map_step(smap, item)
    assert smap.log_ratio(item) is None                    # not yet established
    _map_step(smap, item)
    assert smap.n_certified.tolist() == [3.0]
    assert smap.log_ratio(item)[0] > 5.0 and smap.log_ratio(elsewhere)[0] < 1e-6
    for _ in range(5):                                       # outside the searched box: kept
        _map_step(smap, elsewhere[:0], roi=(200.0, 200.0, 640.0, 480.0))
    assert len(smap.n_certified) == 1
    for _ in range(3):                                       # searched and absent: forgotten
        _map_step(smap, elsewhere[:0])
    assert len(smap.n_certified) == 0


def test_static_map_does_not_certify_a_blob_a_hidden_marker_could_be():
    smap = StaticClutterMap(640.0 * 480.0, ClutterConfig())
    m2 = np.full((1, 21), 100.0)
    m2[0, 8] = 1.0                                           # in INDEX_TIP's gate, and the tip took no blob
    _map_step(smap, [[100.0, 50.0]], m2=m2)
    assert len(smap.n_certified) == 0
    _map_step(smap, [[100.0, 50.0]], certify=False)
    assert len(smap.n_certified) == 0


# -- link check ------------------------------------------------------------------------------
def _hand_blobs():
    clip = make_fk_clip(1, amount=0.0)
    return clip, clip.pixels[0].copy(), clip.markers_cam_mm[0, :, 2].copy()


def test_link_check_drops_a_label_shifted_along_a_finger():
    """INDEX_TIP's blob taken for INDEX_DIP (the tip hidden): PIP–DIP is then the length of two
    phalanges, so the worse-fitting member, the shifted DIP, is dropped; the rest stays."""
    clip, Y, z = _hand_blobs()
    check = LinkCheck(clip.geometry, clip.intrinsics)
    idx = np.setdiff1d(np.arange(21), [8])                  # INDEX_TIP not associated
    meas = idx.copy()
    meas[idx == 7] = 8                                       # INDEX_DIP on the tip's blob
    m2 = np.ones((21, 21))
    m2[8, 7] = 6.0
    keep = check.keep(Y, z, idx, meas, m2)
    assert not keep[list(idx).index(7)] and keep.sum() == len(idx) - 1
    assert np.all(check.keep(Y, z, np.arange(21), np.arange(21), np.ones((21, 21))))
    off = LinkCheck(clip.geometry, clip.intrinsics, LinkConfig(tol_mm=200.0, tol_rel=5.0))
    assert np.all(off.keep(Y, z, idx, meas, m2))            # tolerant enough to pass it


# -- joint noise ---------------------------------------------------------------------------
def test_joint_noise_attacks_fast_and_releases_slowly_within_bounds():
    jn = JointNoise(np.ones(N_JOINTS), JointNoiseConfig(min_factor=0.25, max_factor=1.0, attack=1.0, release=0.1))
    seen = np.zeros(N_JOINTS, bool)
    seen[:3] = True
    jn.adapt(np.full(N_JOINTS, 0.2), 0.1, seen)             # 2 rad/s: above σ = 1, attack at once
    assert jn.rate2[:3] == pytest.approx(4.0) and jn.rate2[3:] == pytest.approx(1.0)
    assert np.all(jn.sigma_rad_s() <= 1.0)                   # within the upper bound
    jn.adapt(np.zeros(N_JOINTS), 0.1, seen)                  # at rest: release slowly
    assert jn.rate2[:3] == pytest.approx(3.6)
    for _ in range(200):
        jn.adapt(np.zeros(N_JOINTS), 0.1, seen)
    assert jn.sigma_rad_s()[:3] == pytest.approx(0.25) and jn.sigma_rad_s()[3:] == pytest.approx(1.0)
    jn.reset(np.array([0]))
    assert jn.rate2[0] == 1.0 and jn.rate2[1] < 1e-6


# -- occlusion carry-over ------------------------------------------------------------------
class _StubFilter:
    def __init__(self):
        self.x = np.zeros(STATE_DIM)
        self.theta_input_rad_s = np.zeros(N_JOINTS)


def _carry_run(enabled, n_seen=6, n_hidden=4, dt=1 / 30, speed=1.0):
    carry, f = OcclusionCarry(CarryConfig(enabled=enabled, tau_s=0.25, deadzone_deg_s=15.0)), _StubFilter()
    seen, hidden = np.ones(N_JOINTS, bool), np.ones(N_JOINTS, bool)
    hidden[0] = False
    u = []
    for k in range(n_seen + n_hidden):
        f.x[SLICE_THETA.start] = speed * k * dt              # joint 0 flexes at a constant speed
        carry.update(f, dt, seen if k < n_seen else hidden)
        u.append(f.theta_input_rad_s.copy())
    return np.array(u)


def test_carry_over_continues_a_hidden_joint_and_decays():
    u = _carry_run(True)
    assert np.all(u[:6] == 0.0)                              # seen: no input
    assert u[6, 0] == pytest.approx(1.0 - np.deg2rad(15.0), rel=1e-6)   # its speed less the dead zone
    np.testing.assert_allclose(u[7:, 0] / u[6:-1, 0], np.exp(-(1 / 30) / 0.25))
    assert np.all(u[:, 1:] == 0.0)                           # the seen joints
    assert np.all(_carry_run(False) == 0.0)


# -- search region -------------------------------------------------------------------------
def test_search_region_box_and_its_none_cases():
    clip, _, _ = _hand_blobs()
    P = clip.markers_cam_mm[0]
    S = np.tile(np.eye(2) * 4.0, (21, 1, 1))
    region = SearchRegion(clip.intrinsics, SearchRegionConfig(full_every=10))
    assert region.box(1, reacquiring=False) is None          # nothing remembered
    region.remember(P, S, np.zeros(3), 30.0)
    box = region.box(1, reacquiring=False)
    assert box is not None and box[0] < clip.pixels[0, :, 0].min() and box[2] > clip.pixels[0, :, 0].max()
    assert region.box(10, reacquiring=False) is None         # the periodic full search
    assert region.box(1, reacquiring=True) is None
    region.remember(P, S * 1e4, np.zeros(3), 30.0)           # σ of 200 px: the box would be most of the image
    assert region.box(1, reacquiring=False) is None
    behind = P.copy()
    behind[0, 2] = -5.0
    region.remember(behind, S, np.zeros(3), 30.0)
    assert region.box(1, reacquiring=False) is None
    off = SearchRegion(clip.intrinsics, SearchRegionConfig(enabled=False))
    off.remember(P, S, np.zeros(3), 30.0)
    assert off.box(1, reacquiring=False) is None
