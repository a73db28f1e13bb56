"""Inverse kinematics: joint angles (and wrist pose) from 3D markers by least squares (docs/conventions.md#hand-model).

Minimises ``Σ_i |R_w0cᵀ(y_i − T_w0c) − (R p_i(Θ) + T)|²`` over the observed
markers (NaN rows are missing), with ``R = R_init · exp(δω^)`` (a local
rotation vector, so the fit is free of Euler gimbal lock) and a tiny pull
towards the start (1e-3 mm per rad or mm) that only matters for joints the
markers cannot see. The start is analytic: the wrist pose by Kabsch on the
rigid palm markers, then each chain joint by joint from the direction of its
next marker in the current DH frame. The Jacobian is central finite
differences evaluated as one batched forward-kinematics call.
"""

from __future__ import annotations

__all__ = ["IKError", "IKResult", "PRIOR_WEIGHT", "analytic_start", "canonical_branch",
           "joint_sensitivity_mm_per_rad", "solve_ik"]

from dataclasses import dataclass
from typing import Callable

import numpy as np
from scipy.optimize import least_squares

from handtrack.model.conventions import CHAIN_JOINTS, CHAIN_MARKERS, CHAIN_NAMES, N_JOINTS, N_MARKERS, PALM_MARKERS
from handtrack.errors import HandtrackError
from handtrack.model.geometry import HandGeometry, RigidTransform
from handtrack.model.kinematics import chain_frames, markers_in_w0, named_pose_deg
from handtrack.model.rotations import euler_zyx_to_matrix, matrix_to_euler_zyx, so3_exp, wrap_angle

PRIOR_WEIGHT = 1e-3          # mm of residual per rad (or mm) away from the start
_FD_STEP = 1e-6


class IKError(HandtrackError):
    """Inverse kinematics cannot run (too few observed markers, bad shapes)."""


@dataclass(frozen=True, eq=False)
class IKResult:
    """``theta_rad (17,)`` JOINT_NAMES order, wrapped to (−π, π]; wrist pose ``T_mm (3,)``, ``euler_rad (3,)``
    (aa, fe, ps) relative to W0; ``rms_mm`` the RMS 3D distance of observed markers to the model."""

    theta_rad: np.ndarray
    T_mm: np.ndarray
    euler_rad: np.ndarray
    rms_mm: float


def _kabsch(model: np.ndarray, observed: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """R, T minimising Σ |R m + T − o|² (n ≥ 3 non-collinear points)."""
    mc, oc = model.mean(axis=0), observed.mean(axis=0)
    H = (model - mc).T @ (observed - oc)
    U, _, Vt = np.linalg.svd(H)
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(Vt.T @ U.T))])
    R = Vt.T @ D @ U.T
    return R, oc - R @ mc


def _dir_angles(e: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(abd, flex) with e ∝ (cos abd cos flex, sin abd cos flex, −sin flex); flex > 90° preferred over |abd| > 90°."""
    abd = np.arctan2(e[..., 1], e[..., 0])
    flex = np.arctan2(-e[..., 2], np.hypot(e[..., 0], e[..., 1]))
    back = np.abs(abd) > np.pi / 2
    abd = np.where(back, wrap_angle(abd + np.pi), abd)
    flex = np.where(back, np.pi - flex, flex)
    return abd, wrap_angle(flex)


def canonical_branch(theta_rad: np.ndarray) -> np.ndarray:
    """The equivalent angles with every universal pair's abduction in [−90°, 90°] (same markers).

    ``Rz(a+π) Rx(−90°) Rz(π−f) = Rz(a) Rx(−90°) Rz(f) Rx(π)`` and the trailing
    Rx(π) flips the sign of every later joint about a parallel axis, so
    (abd + π, π − flex, −rest) puts every marker where (abd, flex, rest) does.
    Applied to each long finger (abd, mcp; pip), the thumb's (tm_abd, tm_flex;
    mcp_abd, mcp_flex, ip) and then (mcp_abd, mcp_flex; ip). ``(..., 17)``.
    """
    theta = np.array(theta_rad, dtype=float, copy=True)
    pairs = [(c[0], c[1], c[2:]) for c in (CHAIN_JOINTS[n] for n in CHAIN_NAMES)]
    t = CHAIN_JOINTS["thumb"]
    pairs.insert(1, (t[2], t[3], t[4:]))
    for a, f, rest in pairs:
        flip = np.abs(wrap_angle(theta[..., a])) > np.pi / 2
        theta[..., a] = np.where(flip, wrap_angle(theta[..., a] + np.pi), theta[..., a])
        theta[..., f] = np.where(flip, wrap_angle(np.pi - theta[..., f]), theta[..., f])
        for r in rest:
            theta[..., r] = np.where(flip, -theta[..., r], theta[..., r])
    return wrap_angle(theta)


def analytic_start(geometry: HandGeometry, points_w_mm: np.ndarray, fallback_rad: np.ndarray) -> np.ndarray:
    """Joint angles ``(17,)`` from markers in the *current wrist frame* (21, 3), joint by joint.

    Long finger: (abd, mcp) from the PIP direction in the base frame, pip from the
    DIP direction in frame 2. Thumb: (tm_abd, tm_flex) from MCP in the base frame,
    (mcp_abd, mcp_flex) from IP in frame 2, ip from TIP in frame 4. Joints whose
    markers are missing keep ``fallback_rad``.
    """
    theta = np.array(fallback_rad, dtype=float)
    q = np.asarray(points_w_mm, dtype=float)
    idx = np.array([CHAIN_MARKERS[c] for c in CHAIN_NAMES])                 # (5, 4)
    j = [CHAIN_JOINTS[c] for c in CHAIN_NAMES]

    def fill(joint_ids, values):
        for i, v in zip(joint_ids, values):
            if np.isfinite(v):
                theta[i] = v

    # Step A: first two rows of every chain, from the second marker in the base frame.
    e = np.einsum("cji,cj->ci", geometry.base_R, q[idx[:, 1]] - geometry.base_T_mm)
    abd, flex = _dir_angles(e)
    for c in range(5):
        fill(j[c][:2], (abd[c], flex[c]))
    # Step B: next marker in frame 2.
    R, p = chain_frames(geometry, theta)
    e = np.einsum("cji,cj->ci", R[0, :, 2], q[idx[:, 2]] - p[0, :, 2])
    for c in range(1, 5):
        fill(j[c][2:3], (np.arctan2(e[c, 1], e[c, 0]),))
    abd, flex = _dir_angles(e[0])
    fill(j[0][2:4], (abd, flex))
    # Step C (thumb): TIP in frame 4.
    R, p = chain_frames(geometry, theta)
    e = R[0, 0, 4].T @ (q[idx[0, 3]] - p[0, 0, 4])
    fill(j[0][4:5], (np.arctan2(e[1], e[0]),))
    return theta


def solve_ik(geometry: HandGeometry, g_w0c: RigidTransform, points_cam_mm: np.ndarray, *,
             theta0_rad: np.ndarray | None = None, solve_wrist: bool = True,
             T0_mm: np.ndarray | None = None, euler0_rad: np.ndarray | None = None) -> IKResult:
    """Least-squares IK on 3D markers ``points_cam_mm (21, 3)`` (camera frame, NaN rows missing).

    With ``solve_wrist=False`` the wrist pose is fixed at ``g = identity`` (the
    calibration frame). Starts: the wrist by Kabsch on the observed palm markers
    (else ``T0_mm``/``euler0_rad``, else identity); the joints analytically, or
    ``theta0_rad`` when that fits the markers better. Raises :class:`IKError`.
    """
    y = np.asarray(points_cam_mm, dtype=float)
    if y.shape != (N_MARKERS, 3):
        raise IKError(f"solve_ik: points_cam_mm must have shape (21, 3), got {y.shape}")
    observed = np.all(np.isfinite(y), axis=1)
    n_obs = int(observed.sum())
    if n_obs < (3 if solve_wrist else 1):
        raise IKError(f"solve_ik: only {n_obs} of 21 markers have a 3D position "
                      f"(need {3 if solve_wrist else 1} to solve{' the wrist pose' if solve_wrist else ''})")
    q = g_w0c.inverse().apply(y)                                            # (21, 3) in W0, NaN kept
    q_obs = q[observed]

    fallback = (np.asarray(theta0_rad, dtype=float) if theta0_rad is not None
                else np.deg2rad(named_pose_deg("calibration", geometry.handedness)))
    if fallback.shape != (N_JOINTS,):
        raise IKError(f"solve_ik: theta0_rad must have shape (17,), got {fallback.shape}")

    R0, T0 = _wrist_start(geometry, q, observed, solve_wrist, T0_mm, euler0_rad)
    q_w = (q - T0) @ R0                                                     # Rᵀ (q − T), current wrist frame
    model = _marker_model(geometry, observed, R0)
    # Joint start: analytic, or theta0 if it fits better.
    start = analytic_start(geometry, q_w, fallback)
    if theta0_rad is not None:
        cands = np.stack([start, fallback])
        m = model(cands, np.zeros((2, 3)), np.broadcast_to(T0, (2, 3)))
        cost = np.sum((m - q_obs) ** 2, axis=(1, 2))
        start = cands[int(np.argmin(cost))]
    theta, omega, T = _fit(model, q_obs, start, T0, solve_wrist)
    R = R0 @ so3_exp(omega[0])
    r = model(theta, omega, T)[0] - q_obs
    rms = float(np.sqrt(np.mean(np.sum(r * r, axis=1))))
    return IKResult(theta_rad=canonical_branch(theta[0]), T_mm=np.array(T[0], dtype=float),
                    euler_rad=matrix_to_euler_zyx(R), rms_mm=rms)


def _wrist_start(geometry: HandGeometry, q: np.ndarray, observed: np.ndarray, solve_wrist: bool,
                 T0_mm: np.ndarray | None, euler0_rad: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
    """(R0, T0) of the wrist start: Kabsch on the observed palm markers ``q`` (W0) when they span a
    plane, else ``euler0_rad`` / ``T0_mm``, else identity (always identity without ``solve_wrist``)."""
    R0, T0 = np.eye(3), np.zeros(3)
    if solve_wrist:
        palm = np.array(PALM_MARKERS)
        palm_obs = observed[palm]
        model_palm = geometry.palm_points_w0()[palm_obs]
        if palm_obs.sum() >= 3 and np.linalg.svd(model_palm - model_palm.mean(0), compute_uv=False)[1] > 1.0:
            R0, T0 = _kabsch(model_palm, q[palm][palm_obs])
        else:
            if euler0_rad is not None:
                R0 = euler_zyx_to_matrix(np.asarray(euler0_rad, dtype=float))
            if T0_mm is not None:
                T0 = np.asarray(T0_mm, dtype=float).copy()
    return R0, T0


def _marker_model(geometry: HandGeometry, observed: np.ndarray, R0: np.ndarray
                  ) -> Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray]:
    """``model(theta (B, 17), omega (B, 3), T (B, 3))`` → (B, n_obs, 3) observed model markers in W0,
    the wrist rotated by R0 exp(ω)."""
    def model(theta: np.ndarray, omega: np.ndarray, T: np.ndarray) -> np.ndarray:
        p = markers_in_w0(geometry, theta)[:, observed]
        R = R0 @ so3_exp(omega)
        return np.einsum("bij,bnj->bni", R, p) + T[:, None, :]
    return model


def _fit(model: Callable[..., np.ndarray], q_obs: np.ndarray, start: np.ndarray, T0: np.ndarray,
         solve_wrist: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Levenberg–Marquardt on the marker residuals plus the PRIOR_WEIGHT pull to the start
    (central-difference Jacobian) → (theta (1, 17), omega (1, 3), T (1, 3))."""
    n_par = N_JOINTS + (6 if solve_wrist else 0)
    x_init = np.concatenate([start, np.zeros(3), T0]) if solve_wrist else start.copy()

    def unpack(X: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        X = np.atleast_2d(X)
        if solve_wrist:
            return X[:, :N_JOINTS], X[:, N_JOINTS:N_JOINTS + 3], X[:, N_JOINTS + 3:]
        B = X.shape[0]
        return X, np.zeros((B, 3)), np.broadcast_to(T0, (B, 3))

    def residual(x: np.ndarray) -> np.ndarray:
        r = (model(*unpack(x))[0] - q_obs).ravel()
        return np.concatenate([r, PRIOR_WEIGHT * (x - x_init)])

    steps = _FD_STEP * np.eye(n_par)

    def jacobian(x: np.ndarray) -> np.ndarray:
        X = np.concatenate([x + steps, x - steps])
        m = model(*unpack(X)).reshape(2, n_par, -1)
        J = ((m[0] - m[1]) / (2 * _FD_STEP)).T                             # (3 n_obs, n_par)
        return np.vstack([J, PRIOR_WEIGHT * np.eye(n_par)])

    sol = least_squares(residual, x_init, jac=jacobian, method="lm", x_scale="jac",
                        xtol=1e-12, ftol=1e-12, gtol=1e-12, max_nfev=200)
    return unpack(sol.x)


def joint_sensitivity_mm_per_rad(geometry: HandGeometry, theta_rad: np.ndarray, *,
                                 observed: np.ndarray | None = None, solve_wrist: bool = True) -> np.ndarray:
    """How well each joint is seen by the (observed) 3D markers at ``theta_rad (17,)``: ``(17,)`` mm/rad.

    ``s_j = 1 / sqrt((JᵀJ)⁻¹_jj)``: the marker displacement per radian of joint j
    that no other parameter (other joints, and the wrist pose if ``solve_wrist``)
    can explain. Near zero means the joint is unobservable there (e.g. a finger's
    abduction when its MCP is flexed 90° with a straight PIP), so IK cannot
    recover it and keeps its start value.
    """
    theta = np.asarray(theta_rad, dtype=float)
    obs = np.ones(N_MARKERS, bool) if observed is None else np.asarray(observed, bool)
    n_par = N_JOINTS + (6 if solve_wrist else 0)
    h = 1e-6
    X = np.zeros((2 * n_par, n_par))
    X[:n_par] += h * np.eye(n_par)
    X[n_par:] -= h * np.eye(n_par)
    th = theta + X[:, :N_JOINTS]
    p = markers_in_w0(geometry, th)[:, obs]
    if solve_wrist:
        p = np.einsum("bij,bnj->bni", so3_exp(X[:, N_JOINTS:N_JOINTS + 3]), p) + X[:, None, N_JOINTS + 3:]
    m = p.reshape(2, n_par, -1)
    J = ((m[0] - m[1]) / (2 * h)).T
    JtJ = J.T @ J
    # Tikhonov-regularised inverse: an exactly unobservable direction gives s ≈ sqrt(eps) ≈ 0.
    eps = 1e-12 * np.max(np.diag(JtJ))
    inv_diag = np.diag(np.linalg.inv(JtJ + eps * np.eye(n_par)))
    return 1.0 / np.sqrt(inv_diag[:N_JOINTS])
