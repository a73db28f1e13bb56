"""The hand-specific augmented UKF: process model (docs/conventions.md#filter-state) and batched measurement model.

State (26): ``x = [T (3, mm), v (3, mm/s), (aa, fe, ps) (3, rad), θ (17, rad)]``,
T and v in W0 coordinates, R = Rz(aa) Ry(fe) Rx(ps) the wrist orientation
relative to W0.

Process model, dt in seconds::

    T ← T + v dt
    v ← v + η_v dt              η_v ~ N(0, σ_a² I)      (mm/s²)
    R ← R exp(η_ω^ dt)          η_ω ~ N(0, σ_ω² I)      (rad/s), back to ZYX Euler
    θ ← θ + u dt + η_θ dt       η_θ ~ N(0, Σ_θ)         (rad/s)

u (17,) rad/s is a known input, zero except for joints the tracker cannot see
(``HandFilter.theta_input_rad_s``, set by :class:`handtrack.tracking.tracker.Tracker`):
a hidden joint carries on with the velocity it had just before it was hidden,
decaying (a finger that disappears mid-flexion keeps flexing, it does not
freeze). The state stays the 26 of docs/conventions.md#filter-state.

η_ω enters non-additively and always augments the state (3 extra sigma-point
dimensions). η_v and η_θ enter linearly; by default (``augment="rotation"``)
they are added to the predicted covariance as Q = dt² diag(σ²), which gives
the same result as augmenting them and keeps K = 2·29+1 = 59 sigma points
instead of 2·49+1 = 99 (``augment="all"``, the paper's formulation).

Euler angles: after R exp(η_ω^ dt) the matrix is converted back with
``matrix_to_euler_zyx``; aa and ps are wrapped into (−π, π], means are circular
and residuals wrapped. fe is kept in [−fe_max, fe_max] (default 85°, beyond
the physiological wrist range) so the filter never reaches the gimbal lock at
±90° where aa and ps stop being separable.

Joint limits (``kinematics.joint_limits_deg(handedness)``, widened by
``limit_margin_deg``) act as a hard constraint on the prior and posterior
means and on the sigma points the measurement model sees (projection of the
sigma points, Kandepu et al. 2008): the model is never evaluated outside the
limits and the estimate never leaves them. The propagated points are not
clamped before the unscented transform, so without measurements a wide
distribution next to a limit does not drag the mean away from it.

Measurement model: all sigma points through ``markers_in_camera`` and
``project`` in one call each: ``(K, 21, 2)`` pixels and ``(K, 21)`` camera
depths Z. 2D noise: σ_px on u and v. Depth (optional): the registered depth
image sampled around the associated blob centroid, σ_z(Z) = σ_z0 + k_z Z²
(the stereo-disparity error of structured-light sensors grows with Z²),
rejected when the window has too few valid pixels, spans a depth edge, or
lies further than ``DepthModel.gate_sigma`` standard deviations from the predicted
marker depth (off the hand, holes, background).
"""

from __future__ import annotations

__all__ = ["Augment", "HandFilter", "HandFilterConfig", "MARKER_DEPENDS", "PredictedMeasurements", "UpdateInfo",
           "depth_sigma_mm", "state_mean", "state_residual"]

from dataclasses import dataclass
from typing import Literal

import numpy as np

from handtrack.filter.marker_prediction import MarkerPrediction, predict_markers
from handtrack.model.conventions import CHAIN_JOINTS, CHAIN_MARKERS, N_JOINTS, N_MARKERS, SLICE_EULER, SLICE_T, SLICE_THETA, SLICE_V, STATE_DIM
from handtrack.model.geometry import HandGeometry, RigidTransform
from handtrack.model.kinematics import ABDUCTION_JOINTS, _fk_tables, joint_limits_deg, markers_in_camera
from handtrack.model.camera import project
from handtrack.model.rotations import _wrap_in_place, euler_zyx_to_matrix, matrix_to_euler_zyx, so3_exp
from handtrack.filter.ukf import AugmentedUKF, MerweScaledSigmaPoints

Augment = Literal["rotation", "all"]


def _marker_depends() -> np.ndarray:
    """(17, 21) bool: marker i moves with joint j (the markers after the joint on its chain,
    docs/conventions.md#hand-model)."""
    out = np.zeros((N_JOINTS, N_MARKERS), dtype=bool)
    for name, joints in CHAIN_JOINTS.items():
        m = CHAIN_MARKERS[name]
        first = (1, 1, 2, 2, 3) if len(joints) == 5 else (1, 1, 2)   # thumb: TM·TM·MCP·MCP·IP; long: MCP·MCP·PIP
        for j, k in zip(joints, first):
            out[j, list(m[k:])] = True
    return out


MARKER_DEPENDS = _marker_depends()
_EULER_IDX = np.arange(6, 9)
_WRAP_IDX = np.array([6, 8])    # aa, ps
_WRAP = slice(6, 9, 2)          # the same columns as a slice (views, no copies)
_FE_IDX = 7


@dataclass(frozen=True)
class ProcessNoise:
    """σ of the random walks (defaults: see docs/tracker.md): ``accel_mm_s2`` of η_v (mm/s²),
    ``omega_rad_s`` of η_ω (rad/s), ``flex_rad_s`` / ``abd_rad_s`` of η_θ for flexion / abduction
    joints (rad/s); ``rho_mcp_pip`` correlation of one finger's flexions, ``rho_fingers`` of the
    same joint of neighbouring long fingers."""

    accel_mm_s2: float = 3000.0
    omega_rad_s: float = 3.0
    flex_rad_s: float = 2.0
    abd_rad_s: float = 1.0
    rho_mcp_pip: float = 0.8
    rho_fingers: float = 0.3

    def __post_init__(self) -> None:
        for name in ("accel_mm_s2", "omega_rad_s", "flex_rad_s", "abd_rad_s"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be positive, got {getattr(self, name)!r}")
        for name in ("rho_mcp_pip", "rho_fingers"):
            if not -1.0 < getattr(self, name) < 1.0:
                raise ValueError(f"{name} must be in (-1, 1), got {getattr(self, name)!r}")

    def theta_noise_correlation(self) -> np.ndarray:
        """(17, 17) correlation of η_θ: flexions of one finger (MCP–PIP, thumb MCP–IP) correlate by
        ``rho_mcp_pip``, the same joint of neighbouring long fingers by ``rho_fingers`` (decaying
        with distance); built as a Kronecker product, hence positive semi-definite."""
        C = np.eye(N_JOINTS)
        J = np.array([[1.0, self.rho_mcp_pip], [self.rho_mcp_pip, 1.0]])
        d = np.abs(np.subtract.outer(np.arange(4), np.arange(4)))
        F = np.where(d == 0, 1.0, self.rho_fingers ** d)
        idx = np.array([[6, 7], [9, 10], [12, 13], [15, 16]]).reshape(-1)   # (finger, mcp/pip)
        C[np.ix_(idx, idx)] = np.kron(F, J)
        C[3, 4] = C[4, 3] = self.rho_mcp_pip                                # thumb mcp_flex – ip_flex
        return C

    def theta_sigma_rad_s(self) -> np.ndarray:
        """(17,) σ of η_θ (rad/s): ``flex_rad_s``, ``abd_rad_s`` at the abduction joints."""
        s = np.full(N_JOINTS, self.flex_rad_s)
        s[list(ABDUCTION_JOINTS)] = self.abd_rad_s
        return s


@dataclass(frozen=True)
class DepthModel:
    """Depth readings at the blobs: σ_z(Z) = ``sigma0_mm`` + ``sigma_k_per_mm`` Z² (mm); sampled over a
    (2 ``window_px`` + 1)² window (px) whose valid readings span at most ``edge_mm``; a reading farther
    than ``gate_sigma`` σ from the predicted marker depth is not used."""

    sigma0_mm: float = 2.0
    sigma_k_per_mm: float = 2.85e-6
    window_px: int = 2
    edge_mm: float = 25.0
    gate_sigma: float = 4.0

    def __post_init__(self) -> None:
        if not self.sigma0_mm > 0:
            raise ValueError(f"sigma0_mm must be positive, got {self.sigma0_mm!r}")
        if self.sigma_k_per_mm < 0 or self.window_px < 0 or not self.edge_mm > 0 or not self.gate_sigma > 0:
            raise ValueError(f"invalid depth model {self!r}")


@dataclass(frozen=True)
class SigmaPointConfig:
    """``augment`` the noise terms that are sigma-point dimensions ("rotation": η_ω only, "all");
    ``alpha``, ``beta``, ``kappa`` the scaled sigma-point parameters (Van der Merwe)."""

    augment: Augment = "rotation"
    alpha: float = 0.5
    beta: float = 2.0
    kappa: float = 0.0

    def __post_init__(self) -> None:
        if self.augment not in ("rotation", "all"):
            raise ValueError(f"augment must be 'rotation' or 'all', got {self.augment!r}")
        if not self.alpha > 0:
            raise ValueError(f"alpha must be positive, got {self.alpha!r}")


@dataclass(frozen=True)
class StateSpread:
    """Standard deviations of the state parts (T mm, v mm/s, Euler deg, θ deg): ``init_*`` the initial
    ones, ``max_*`` their caps (a random walk without measurements would grow without bound and push
    sigma points behind the camera)."""

    init_T_mm: float = 3.0
    init_v_mm_s: float = 20.0
    init_euler_deg: float = 2.0
    init_theta_deg: float = 4.0
    max_T_mm: float = 60.0
    max_v_mm_s: float = 300.0
    max_euler_deg: float = 25.0
    max_theta_deg: float = 30.0

    def __post_init__(self) -> None:
        for name, value in vars(self).items():
            if not value > 0:
                raise ValueError(f"{name} must be positive, got {value!r}")


@dataclass(frozen=True)
class HandFilterConfig:
    """Options of the hand filter (defaults: see docs/tracker.md).

    ``sigma_px`` 2D measurement noise (px, per coordinate); ``use_depth`` add depth measurements;
    ``noise`` the process noise; ``depth`` the depth measurement model; ``sigma_points`` the UKF's
    sigma points; ``spread`` initial and largest standard deviations; ``fe_max_deg`` bound of
    |fe| (deg); ``limit_margin_deg`` the joint limits widened by this (deg).
    """

    sigma_px: float = 1.5
    use_depth: bool = True
    noise: ProcessNoise = ProcessNoise()
    depth: DepthModel = DepthModel()
    sigma_points: SigmaPointConfig = SigmaPointConfig()
    spread: StateSpread = StateSpread()
    fe_max_deg: float = 85.0
    limit_margin_deg: float = 5.0

    def __post_init__(self) -> None:
        if not self.sigma_px > 0:
            raise ValueError(f"sigma_px must be positive, got {self.sigma_px!r}")
        if not 0 < self.fe_max_deg < 90 or self.limit_margin_deg < 0:
            raise ValueError(f"need 0 < fe_max_deg < 90 and limit_margin_deg ≥ 0, got {self.fe_max_deg!r}, "
                             f"{self.limit_margin_deg!r}")

    # (read by the tracker)
    @property
    def depth_window_px(self) -> int:
        return self.depth.window_px

    @property
    def depth_edge_mm(self) -> float:
        return self.depth.edge_mm

    def theta_noise_correlation(self) -> np.ndarray:
        """:meth:`ProcessNoise.theta_noise_correlation` of ``noise``."""
        return self.noise.theta_noise_correlation()

    def theta_sigma_rad_s(self) -> np.ndarray:
        """:meth:`ProcessNoise.theta_sigma_rad_s` of ``noise``."""
        return self.noise.theta_sigma_rad_s()


def depth_sigma_mm(z_mm: np.ndarray, config: HandFilterConfig) -> np.ndarray:
    """σ_z(Z) = σ_z0 + k Z² (mm)."""
    z = np.asarray(z_mm, dtype=float)
    return config.depth.sigma0_mm + config.depth.sigma_k_per_mm * z * z


def _circular_mean(a: np.ndarray, w: np.ndarray) -> np.ndarray:
    return np.arctan2(w @ np.sin(a), w @ np.cos(a))


def state_mean(sigmas: np.ndarray, Wm: np.ndarray) -> np.ndarray:
    """Weighted mean with circular means for aa and ps."""
    x = Wm @ sigmas
    x[_WRAP] = _circular_mean(sigmas[:, _WRAP], Wm)
    return x


def state_residual(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a − b with aa and ps wrapped into (−π, π]."""
    d = a - b
    _wrap_in_place(d[..., _WRAP])
    return d


@dataclass(frozen=True)
class PredictedMeasurements:
    """All markers at all predicted sigma points, and their per-marker statistics.

    ``uv_px`` (K, 21, 2), ``z_mm`` (K, 21) camera depth; ``markers`` the
    :class:`MarkerPrediction` for association; ``z_pred_mm`` (21,) and
    ``z_var_mm2`` (21,) predicted depth and its variance (without sensor noise).
    """

    uv_px: np.ndarray
    z_mm: np.ndarray
    markers: MarkerPrediction
    z_pred_mm: np.ndarray
    z_var_mm2: np.ndarray


@dataclass(frozen=True)
class UpdateInfo:
    """Correction summary: ``n_2d`` markers, ``n_depth`` accepted depth readings,
    ``nis`` normalised innovation squared, ``dof`` its degrees of freedom."""

    n_2d: int
    n_depth: int
    nis: float
    dof: int


@dataclass(frozen=True)
class FilterSnapshot:
    """What :meth:`HandFilter.restore` puts back: the mean ``x`` (26,), covariance ``P`` (26, 26) and
    the current sigma points ``sigmas_f``/``sigmas_x`` of the UKF (those the next update uses)."""

    x: np.ndarray
    P: np.ndarray
    sigmas_f: np.ndarray
    sigmas_x: np.ndarray | None


class HandFilter:
    """Augmented UKF over the hand state (see module docstring).

    ``geometry``/``g_w0c``/``intrinsics`` from the calibration; ``initial_angles_rad`` (17,)
    the calibration pose (g(0) = identity, v = 0).
    """

    def __init__(self, geometry: HandGeometry, g_w0c: RigidTransform, intrinsics, *,
                 initial_angles_rad: np.ndarray, config: HandFilterConfig = HandFilterConfig()) -> None:
        self.geometry = geometry
        self._fk = (geometry, _fk_tables(geometry))   # FK constants of this geometry (rebuilt if it is replaced)
        self.g_w0c = g_w0c
        self.intrinsics = intrinsics
        self.config = config
        lim = np.deg2rad(joint_limits_deg(geometry.handedness))
        margin = np.deg2rad(config.limit_margin_deg)
        self.theta_min_rad = lim[:, 0] - margin
        self.theta_max_rad = lim[:, 1] + margin
        self.fe_max_rad = np.deg2rad(config.fe_max_deg)
        self._clamp_lo = np.concatenate([[-self.fe_max_rad, -np.inf], self.theta_min_rad])
        self._clamp_hi = np.concatenate([[self.fe_max_rad, np.inf], self.theta_max_rad])
        sp = config.sigma_points
        q = 3 if sp.augment == "rotation" else 23
        points = MerweScaledSigmaPoints(STATE_DIM + q, sp.alpha, sp.beta, sp.kappa)
        self.ukf = AugmentedUKF(STATE_DIM, q, self._fx, points=points, x_mean_fn=state_mean,
                                residual_x=state_residual, state_constraint=self.constrain)
        self._sig_theta = config.theta_sigma_rad_s()
        self._theta_corr = config.theta_noise_correlation()
        self._Q_theta = self._theta_corr * np.outer(self._sig_theta, self._sig_theta)
        self._max_sd = self.max_sigma()
        self._noise = self._noise_rates()
        self.initial_angles_rad = np.asarray(initial_angles_rad, dtype=float).reshape(N_JOINTS).copy()
        self.theta_input_rad_s = np.zeros(N_JOINTS)
        self.reset(theta_rad=self.initial_angles_rad)

    # -- state ----------------------------------------------------------------------
    @property
    def x(self) -> np.ndarray:
        return self.ukf.x

    @property
    def P(self) -> np.ndarray:
        return self.ukf.P

    def snapshot(self) -> FilterSnapshot:
        """The state to come back to after a correction that is undone (copies of x and P)."""
        ukf = self.ukf
        return FilterSnapshot(ukf.x.copy(), ukf.P.copy(), ukf.sigmas_f, ukf.sigmas_x)

    def restore(self, snapshot: FilterSnapshot) -> None:
        """Put back the mean, covariance and sigma points of ``snapshot`` (which stays unchanged)."""
        ukf = self.ukf
        ukf.x, ukf.P = snapshot.x.copy(), snapshot.P.copy()
        ukf.sigmas_f, ukf.sigmas_x = snapshot.sigmas_f, snapshot.sigmas_x

    def set_state(self, x: np.ndarray, P: np.ndarray) -> None:
        """Replace mean and covariance (``x`` is constrained to the joint limits; sigma points unchanged)."""
        self.ukf.x, self.ukf.P = self.constrain(np.asarray(x, dtype=float)[None])[0], P

    def initial_covariance(self, scale: float = 1.0, *, theta_sigma_deg: float | None = None,
                           T_sigma_mm: float | None = None) -> np.ndarray:
        c = self.config.spread
        sd = np.empty(STATE_DIM)
        sd[SLICE_T] = c.init_T_mm if T_sigma_mm is None else T_sigma_mm
        sd[SLICE_V] = c.init_v_mm_s
        sd[SLICE_EULER] = np.deg2rad(c.init_euler_deg)
        sd[SLICE_THETA] = np.deg2rad(c.init_theta_deg if theta_sigma_deg is None else theta_sigma_deg)
        return np.diag((sd * scale) ** 2)

    def reset(self, *, theta_rad: np.ndarray | None = None, T_mm: np.ndarray | None = None,
              euler_rad: np.ndarray | None = None, P: np.ndarray | None = None) -> None:
        """Set the mean (v = 0) and covariance (default: the initial covariance)."""
        x = np.zeros(STATE_DIM)
        x[SLICE_T] = np.zeros(3) if T_mm is None else T_mm
        x[SLICE_EULER] = np.zeros(3) if euler_rad is None else euler_rad
        x[SLICE_THETA] = self.initial_angles_rad if theta_rad is None else theta_rad
        self.ukf.x = self.constrain(x[None])[0]
        self.ukf.P = self.initial_covariance() if P is None else P
        self.theta_input_rad_s = np.zeros(N_JOINTS)

    def constrain(self, sigmas: np.ndarray) -> np.ndarray:
        """Clamp θ into the (widened) joint limits and fe into ±fe_max; wrap aa, ps.

        The bounds are those of construction (``theta_min_rad``, ``theta_max_rad``, ``fe_max_rad``)."""
        s = np.array(sigmas, dtype=float, copy=True)
        # fe, ps, θ (columns 7..25) clamped at once (= np.clip); ps's bounds are ±inf (wrapped below)
        v = s[:, _FE_IDX:]
        np.minimum(np.maximum(v, self._clamp_lo, out=v), self._clamp_hi, out=v)
        _wrap_in_place(s[:, _WRAP])
        return s

    # -- process --------------------------------------------------------------------
    def _fx(self, sx: np.ndarray, sw: np.ndarray, dt: float) -> np.ndarray:
        """Process model on all (K, 26) sigma points with their (K, q) noise terms."""
        out = sx.copy()                     # contiguous: the column updates below are cheaper on it
        out[:, SLICE_T] += out[:, SLICE_V] * dt
        R = euler_zyx_to_matrix(sx[:, SLICE_EULER])
        # R exp(η_ω^ dt) only where η_ω ≠ 0: exp(0) = I exactly and R I = R bit for bit (with
        # blockdiag(P, Qa) that is 2·3 of the K points; the others only perturb the state)
        turn = np.flatnonzero(sw[:, 0:3].any(axis=1))
        if len(turn) == len(R):
            R = R @ so3_exp(sw[:, 0:3] * dt)
        elif len(turn):
            R[turn] = R[turn] @ so3_exp(sw[turn, 0:3] * dt)
        e = matrix_to_euler_zyx(R)
        # keep aa, ps continuous with the sigma point they came from (wrapping happens in constrain)
        d = e[:, 0:3:2]
        d -= sx[:, _WRAP]
        _wrap_in_place(d)
        d += sx[:, _WRAP]
        out[:, SLICE_EULER] = e
        if self.theta_input_rad_s.any():    # usually all zero (adding 0 would change nothing)
            out[:, SLICE_THETA] += self.theta_input_rad_s * dt
        if sw.shape[1] > 3:  # augment == "all": v and θ noise as sigma-point dimensions
            out[:, SLICE_V] += sw[:, 3:6] * dt
            out[:, SLICE_THETA] += sw[:, 6:23] * dt
        return out

    def _noise_rates(self) -> tuple[np.ndarray, np.ndarray]:
        """Qa (q, q) and the per-second² additive noise Q / dt² (26, 26) (both independent of dt)."""
        c = self.config.noise
        q = self.ukf.dim_w
        Qa = np.zeros((q, q))
        Qa[0:3, 0:3] = np.eye(3) * c.omega_rad_s ** 2
        q_v = np.full(3, c.accel_mm_s2 ** 2)
        Q_rate = np.zeros((STATE_DIM, STATE_DIM))
        if q > 3:
            Qa[3:6, 3:6] = np.diag(q_v)
            Qa[6:, 6:] = self._Q_theta
        else:
            Q_rate[SLICE_V, SLICE_V] = np.diag(q_v)
            Q_rate[SLICE_THETA, SLICE_THETA] = self._Q_theta
        return Qa, Q_rate

    def set_joint_noise(self, sigma_rad_s: np.ndarray) -> None:
        """Set σ (17,) rad/s of the joint random walks η_θ from the next predict on (the
        correlation of ``ProcessNoise.theta_noise_correlation`` is kept)."""
        sd = np.asarray(sigma_rad_s, dtype=float).reshape(N_JOINTS)
        self._Q_theta = self._theta_corr * np.outer(sd, sd)
        Qa, Q_rate = self._noise
        if self.ukf.dim_w > 3:
            Qa[6:, 6:] = self._Q_theta
        else:
            Q_rate[SLICE_THETA, SLICE_THETA] = self._Q_theta

    def _set_noise(self, dt: float) -> None:
        """Qa, and Q = dt² · (rates) (``augment="rotation"``; zero with ``"all"``)."""
        Qa, Q_rate = self._noise
        self.ukf.Qa = Qa.copy()
        self.ukf.Q = Q_rate * dt * dt

    def max_sigma(self) -> np.ndarray:
        c = self.config.spread
        sd = np.empty(STATE_DIM)
        sd[SLICE_T] = c.max_T_mm
        sd[SLICE_V] = c.max_v_mm_s
        sd[SLICE_EULER] = np.deg2rad(c.max_euler_deg)
        sd[SLICE_THETA] = np.deg2rad(c.max_theta_deg)
        return sd

    def cap_covariance(self) -> None:
        """Scale rows/columns of P so no standard deviation exceeds ``StateSpread.max_*`` (correlations kept)."""
        P = self.ukf.P
        sd = np.sqrt(np.maximum(P.diagonal(), 1e-300))
        scale = np.minimum(1.0, self._max_sd / sd)
        if (scale < 1.0).any():
            self.ukf.P = P * scale[:, None] * scale[None, :]

    def predict(self, dt_s: float, *, keep_record: bool = False) -> None:
        """Process model over dt (s); the covariance is capped before the step (see :meth:`cap_covariance`)."""
        self.cap_covariance()
        self._set_noise(dt_s)
        self.ukf.predict(dt_s, keep_record=keep_record)

    # -- measurement ----------------------------------------------------------------
    def markers_camera_mm(self, sigmas: np.ndarray) -> np.ndarray:
        """(K, 26) states → (K, 21, 3) marker positions in the camera frame (mm)."""
        if self._fk[0] is not self.geometry:
            self._fk = (self.geometry, _fk_tables(self.geometry))
        return markers_in_camera(self._fk[1], self.g_w0c, sigmas[:, SLICE_THETA], sigmas[:, SLICE_T],
                                 sigmas[:, SLICE_EULER])

    def predict_measurements(self) -> PredictedMeasurements:
        """Push the predicted sigma points through FK + projection (one batched call each)."""
        ukf = self.ukf
        P3 = self.markers_camera_mm(ukf.sigmas_f)
        uv = project(P3, self.intrinsics)   # (K, 21, 2)
        z = P3[..., 2]
        markers = predict_markers(uv, ukf.Wm, ukf.Wc, self.config.sigma_px ** 2,
                                  width=self.intrinsics.width, height=self.intrinsics.height, sigmas_z_mm=z)
        z_pred = ukf.Wm @ z
        z_var = ukf.Wc @ (z - z_pred) ** 2
        if self.config.use_depth:
            markers = MarkerPrediction(markers.y_px, markers.S_px2, markers.in_view, z_mm=z_pred,
                                       z_var_mm2=np.maximum(z_var, 0.0) + depth_sigma_mm(z_pred, self.config) ** 2)
        return PredictedMeasurements(uv, z, markers, z_pred, z_var)

    def update(self, pm: PredictedMeasurements, marker_idx: np.ndarray, uv_px: np.ndarray,
               depth_mm: np.ndarray | None = None) -> UpdateInfo:
        """Correct with the associated measurements.

        ``marker_idx`` (m,) marker indices, ``uv_px`` (m, 2) their blob centroids,
        ``depth_mm`` (m,) sampled depth (NaN = none); depth readings are gated
        against the predicted marker depth before they are used.
        """
        idx = np.asarray(marker_idx, dtype=np.int64).reshape(-1)
        uv = np.asarray(uv_px, dtype=float).reshape(-1, 2)
        m = len(idx)
        if m == 0:
            self.ukf.update(np.zeros(0))
            return UpdateInfo(0, 0, 0.0, 0)
        K = pm.uv_px.shape[0]
        cfg = self.config
        n_depth = 0
        if cfg.use_depth and depth_mm is not None:
            d = np.asarray(depth_mm, dtype=float).reshape(-1)
            z_pred = pm.z_pred_mm[idx]
            sig = depth_sigma_mm(z_pred, cfg)
            with np.errstate(invalid="ignore"):
                ok = np.isfinite(d) & (np.abs(d - z_pred) <= cfg.depth.gate_sigma * np.sqrt(pm.z_var_mm2[idx] + sig ** 2))
            n_depth = int(np.count_nonzero(ok))
        # [u, v of the markers | depth of those with an accepted reading], filled in place
        n2 = 2 * m
        sigmas_h = np.empty((K, n2 + n_depth))
        zz = np.empty(n2 + n_depth)
        r = np.empty(n2 + n_depth)
        sigmas_h[:, :n2] = pm.uv_px.take(idx, axis=1).reshape(K, n2)   # = uv_px[:, idx] (take: ~3x faster)
        zz[:n2] = uv.reshape(-1)
        r[:n2] = cfg.sigma_px ** 2
        if n_depth:
            sigmas_h[:, n2:] = pm.z_mm.take(idx[ok], axis=1)
            zz[n2:] = d[ok]
            r[n2:] = sig[ok] ** 2
        if not np.isfinite(sigmas_h).all():  # a sigma point behind the camera: drop those columns
            good = np.isfinite(sigmas_h).all(axis=0)
            sigmas_h, zz, r = sigmas_h[:, good], zz[good], r[good]
        # joints none of the measured markers depends on: their cross-covariance from the unclamped
        # points (clamped ones would give a hidden joint next to its limit a spurious one-sided
        # correlation with the visible markers; the random walk it drives, reflected at the limit,
        # drifts away from it — a hidden resting finger would slowly "flex")
        rows = np.zeros(STATE_DIM, dtype=bool)
        rows[SLICE_THETA] = ~MARKER_DEPENDS.take(idx, axis=1).any(axis=1)
        self.ukf.update(zz, sigmas_h, R=np.diag(r), unconstrained_rows=rows)
        return UpdateInfo(m, n_depth, self.ukf.nis, int(zz.size))
