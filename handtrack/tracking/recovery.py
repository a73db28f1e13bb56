"""Recovery without a new calibration: re-acquisition (inflated covariance, wide gate), the palm /
whole-hand search that re-initialises the wrist pose, and the reset of single diverged fingers."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from handtrack.filter.hand_filter import HandFilter
from handtrack.model.camera import backproject, sample_depth
from handtrack.model.conventions import CHAIN_JOINTS, N_MARKERS, PALM_MARKERS, SLICE_EULER, SLICE_T, SLICE_THETA
from handtrack.model.kinematics import markers_in_w0
from handtrack.model.rotations import matrix_to_euler_zyx
from handtrack.tracking.palm_fit import fit_palm_pose
from handtrack.tracking.validation import require_fraction, require_non_negative, require_positive

__all__ = ["RecoveryConfig", "reset_for_reacquisition", "reset_fingers", "search_palm"]


@dataclass(frozen=True)
class RecoveryConfig:
    """How a lost track is found again.

    Re-acquisition: covariance fingers ``theta_sigma_deg``, wrist position ``T_sigma_mm``, wrist
    angles ``euler_sigma_deg``; association gate ``gate_chi2`` and p(clutter) at most ``p_clutter``.
    Palm search (``palm_search``, needs depth): while re-acquiring or after ``search_after_frames``
    frames with too few markers; palm markers match within ``palm_tol_mm``; the whole hand (when no
    palm is found among at most ``hand_max_blobs`` blobs) within ``hand_tol_mm`` with at least
    ``hand_min_inliers`` markers (0: never); wrist angles (aa, fe, ps) beyond ``max_euler_deg``
    from W0 are refused; a pose found gets wrist σ ``found_T_sigma_mm`` and ``found_euler_sigma_deg``.
    """

    theta_sigma_deg: float = 25.0
    T_sigma_mm: float = 30.0
    euler_sigma_deg: float = 15.0
    gate_chi2: float = 40.0
    p_clutter: float = 0.05
    palm_search: bool = True
    search_after_frames: int = 5
    palm_tol_mm: float = 8.0
    hand_tol_mm: float = 10.0
    hand_min_inliers: int = 5
    hand_max_blobs: int = 30
    max_euler_deg: tuple[float, float, float] = (90.0, 85.0, 120.0)
    found_T_sigma_mm: float = 6.0
    found_euler_sigma_deg: float = 6.0

    def __post_init__(self) -> None:
        require_positive(self, "theta_sigma_deg", "T_sigma_mm", "euler_sigma_deg", "gate_chi2", "palm_tol_mm",
                         "hand_tol_mm", "found_T_sigma_mm", "found_euler_sigma_deg")
        require_fraction(self, "p_clutter")
        require_non_negative(self, "search_after_frames", "hand_min_inliers", "hand_max_blobs")
        if len(self.max_euler_deg) != 3 or not all(float(a) > 0 for a in self.max_euler_deg):
            raise ValueError(f"RecoveryConfig.max_euler_deg must be three angles > 0, got {self.max_euler_deg!r}")


def reset_for_reacquisition(f: HandFilter, config: RecoveryConfig, *, neutral_fingers: bool) -> None:
    """Inflate the covariance (fingers, wrist position and angles) and set v = 0, keeping the wrist
    pose; the fingers go back to the calibration pose with ``neutral_fingers`` (after a divergence
    the finger estimate is not to be trusted), else keep their estimate (markers merely hidden)."""
    x = f.x.copy()
    P = f.initial_covariance(theta_sigma_deg=config.theta_sigma_deg, T_sigma_mm=config.T_sigma_mm)
    e_sd = np.deg2rad(config.euler_sigma_deg)
    P[SLICE_EULER, SLICE_EULER] = np.eye(3) * e_sd ** 2
    theta = f.initial_angles_rad if neutral_fingers else x[SLICE_THETA]
    f.reset(theta_rad=theta, T_mm=x[SLICE_T], euler_rad=x[SLICE_EULER], P=P)


def reset_fingers(f: HandFilter, fingers: tuple[str, ...], theta_sigma_deg: float) -> np.ndarray:
    """Put the joints of ``fingers`` (chain names) back to the calibration pose, uncorrelated, with σ
    ``theta_sigma_deg`` and no carried input; the wrist and the other fingers keep their estimate.
    Returns the joint indices reset."""
    joints = np.array([j for c in fingers for j in CHAIN_JOINTS[c]])
    rows = np.arange(SLICE_THETA.start, SLICE_THETA.stop)[joints]
    x, P = f.x.copy(), f.P.copy()
    x[rows] = f.initial_angles_rad[joints]
    P[rows, :] = 0.0
    P[:, rows] = 0.0
    P[rows, rows] = np.deg2rad(theta_sigma_deg) ** 2
    u = f.theta_input_rad_s.copy()
    u[joints] = 0.0
    f.set_state(x, P)
    f.theta_input_rad_s = u
    return joints


def search_palm(f: HandFilter, intrinsics, Y: np.ndarray, depth_mm: np.ndarray, config: RecoveryConfig) -> bool:
    """Re-initialise the wrist pose from the palm markers found among the blobs ``Y`` (M, 2) (3D from
    ``depth_mm``) by :func:`fit_palm_pose`, else from the whole hand (fingers at their estimate: a
    wrist movement does not bend them). A pose found replaces the current one only if the whole hand
    then explains more blobs. Returns True when the filter was reset."""
    fcfg = f.config
    z = sample_depth(depth_mm, Y, window_px=fcfg.depth_window_px, edge_mm=fcfg.depth_edge_mm)
    P = backproject(Y, z, intrinsics)
    fit = _find_hand(f, P, len(Y), config)
    if fit is None:
        return False
    g = f.g_w0c
    R_c, t_c, _ = fit
    R = g.R.T @ R_c                      # g(t) = g_w0c⁻¹ ∘ G
    T = g.R.T @ (t_c - g.T_mm)
    euler = matrix_to_euler_zyx(R)
    x = f.x.copy()
    P0 = f.initial_covariance(theta_sigma_deg=config.theta_sigma_deg, T_sigma_mm=config.found_T_sigma_mm)
    P0[SLICE_EULER, SLICE_EULER] = np.eye(3) * np.deg2rad(config.found_euler_sigma_deg) ** 2
    f.reset(theta_rad=x[SLICE_THETA], T_mm=T, euler_rad=euler, P=P0)
    return True


def _find_hand(f: HandFilter, P: np.ndarray, n_blobs: int, config: RecoveryConfig):
    """The pose (R, t, n) W0 → camera of the palm, else of the whole hand, among the 3D blobs ``P``
    that explains more blobs than the current estimate; None if there is none."""
    g = f.g_w0c
    markers_w0 = markers_in_w0(f.geometry, f.x[None, SLICE_THETA])[0]
    fingers = markers_w0[[i for i in range(N_MARKERS) if i not in PALM_MARKERS]]
    lim = np.deg2rad(config.max_euler_deg)

    def plausible(R_b: np.ndarray, t_b: np.ndarray) -> np.ndarray:
        e = matrix_to_euler_zyx(np.swapaxes(g.R, 0, 1)[None] @ R_b)
        return np.all(np.abs(e) <= lim, axis=1)

    current = f.markers_camera_mm(f.x[None])[0]

    def n_explained(model_cam_mm: np.ndarray, tol_mm: float) -> int:
        d = np.linalg.norm(model_cam_mm[:, None] - P[None], axis=2)
        return int(np.count_nonzero(np.nanmin(d, axis=1, initial=np.inf) < tol_mm))

    def better_than_current(fit_: tuple, tol_mm: float) -> bool:
        # the current pose may see its palm half hidden, and a wrong palm made of finger blobs can
        # then have one inlier more: the whole hand (fingers at their estimate) must explain more
        R_c, t_c, _ = fit_
        return n_explained(markers_w0 @ R_c.T + t_c, tol_mm) > n_explained(current, tol_mm)

    fit = fit_palm_pose(P, f.geometry.palm_points_w0(), tol_mm=config.palm_tol_mm, fingers_w0_mm=fingers,
                        accept=plausible)
    if fit is not None:
        return fit if better_than_current(fit, config.palm_tol_mm) else None
    if config.hand_min_inliers and n_blobs <= config.hand_max_blobs:
        # a hand coming back into the view shows its fingers before its palm: the whole hand as one
        # rigid body, looser tolerance, more inliers (only among few blobs: ~240 triples × M³
        # candidates, and with much clutter it would be ambiguous)
        fit = fit_palm_pose(P, markers_w0, tol_mm=config.hand_tol_mm, min_inliers=config.hand_min_inliers,
                            accept=plausible)
        if fit is not None and better_than_current(fit, config.hand_tol_mm):
            return fit
    return None
