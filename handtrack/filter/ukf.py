"""A generic, batched (augmented) unscented Kalman filter.

Split as in filterpy: :class:`MerweScaledSigmaPoints` (points and weights),
:func:`unscented_transform` (weighted mean and covariance of a set of points)
and :class:`AugmentedUKF` (predict / update). Attribute names follow filterpy
and the literature: ``x`` (n,) state mean, ``P`` (n, n) its covariance,
``Q`` (n, n) *additive* process noise, ``Qa`` (q, q) covariance of the
*non-additive* process-noise terms that augment the state, ``Wm``/``Wc`` the
mean/covariance weights.

Augmented UKF (Julier & Uhlmann 1997; Wan & van der Merwe 2000): the state is
augmented with the noise terms that enter the process model non-linearly,
``x_a = [x, w]``, ``P_a = blockdiag(P, Qa)``; sigma points are drawn over
``x_a`` and propagated by ``fx(sigmas_x (K, n), sigmas_w (K, q), dt)``. Noise
that enters additively is added to the predicted covariance (``Q``), which
keeps the augmented dimension, and hence the number of sigma points, small.

After the prediction the sigma points are redrawn over the state alone from
(x⁻, P⁻) — P⁻ includes Q, which the propagated points do not carry — as
filterpy does. The caller may push these ``sigmas_f`` through its own,
batched, measurement function once and pass any subset of the resulting
columns to :meth:`AugmentedUKF.update`.

Everything is vectorised: the K = 2 n_a + 1 sigma points are one (K, n_a)
array and ``fx``/``hx`` are called once per step on all of them.

References: R. van der Merwe, *Sigma-Point Kalman Filters for Probabilistic
Inference in Dynamic State-Space Models*, PhD thesis, OHSU 2004;
S. Särkkä, *Unscented Rauch–Tung–Striebel Smoother*, IEEE TAC 53(3), 2008.
"""

from __future__ import annotations

__all__ = ["AugmentedUKF", "FilterNumericalError", "MeanFn", "MerweScaledSigmaPoints", "PredictRecord",
           "ResidualFn", "psd_sqrt", "unscented_transform"]

from dataclasses import dataclass
from typing import Callable

import numpy as np
from scipy.linalg import solve_triangular
from scipy.linalg.lapack import dpotrf, dtrtrs

ResidualFn = Callable[[np.ndarray, np.ndarray], np.ndarray]
MeanFn = Callable[[np.ndarray, np.ndarray], np.ndarray]


class FilterNumericalError(ArithmeticError):
    """A covariance lost positive definiteness beyond repair, or the state became non-finite."""


def _subtract(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return a - b


def _weighted_mean(sigmas: np.ndarray, Wm: np.ndarray) -> np.ndarray:
    return Wm @ sigmas


def _cholesky_lower(P: np.ndarray) -> np.ndarray | None:
    """Lower Cholesky factor of a symmetric P (LAPACK potrf, upper triangle zeroed), None if P is not
    positive definite; the result is Fortran-ordered, as LAPACK's triangular solves want it."""
    L, info = dpotrf(P, lower=1, clean=1)
    return L if info == 0 else None


def psd_sqrt(P: np.ndarray, *, jitter_rel: float = 1e-9) -> np.ndarray:
    """Lower Cholesky factor L with L L^T = P; symmetrises and adds jitter if needed.

    Raises :class:`FilterNumericalError` if P is non-finite or cannot be repaired
    (an eigenvalue floor is the last resort).
    """
    P = np.asarray(P, dtype=float)
    P = P + P.T
    P *= 0.5
    if not np.isfinite(P).all():
        raise FilterNumericalError("covariance has non-finite entries")
    L = _cholesky_lower(P)
    if L is not None:
        return L
    scale = max(float(np.max(np.abs(np.diag(P)))), 1e-300)
    for k in range(3):
        L = _cholesky_lower(P + np.eye(len(P)) * scale * jitter_rel * 100.0 ** k)
        if L is not None:
            return L
    w, V = np.linalg.eigh(P)
    w = np.maximum(w, scale * 1e-9)
    try:
        return np.linalg.cholesky((V * w) @ V.T)
    except np.linalg.LinAlgError as exc:  # pragma: no cover - only for pathological input
        raise FilterNumericalError("covariance is not positive definite") from exc


def _cholesky_symmetric(S: np.ndarray) -> np.ndarray:
    """:func:`psd_sqrt` of a matrix that is already exactly symmetric (skips the symmetrisation)."""
    if np.isfinite(S).all():
        L = _cholesky_lower(S)
        if L is not None:
            return L
    return psd_sqrt(S)


class MerweScaledSigmaPoints:
    """Van der Merwe's scaled sigma points, 2n+1 of them, as one (2n+1, n) array.

    With λ = α²(n + κ) − n and rows u_k of U, Uᵀ U = (n + λ) P::

        χ_0 = x,   χ_{k+1} = x + u_k,   χ_{n+k+1} = x − u_k
        Wm_0 = λ / (n + λ),   Wc_0 = Wm_0 + 1 − α² + β,
        Wm_k = Wc_k = 1 / (2 (n + λ))

    (the same points, order and weights as filterpy's class of this name).
    ``subtract`` is not needed here: angles are handled by the residual and
    mean functions of the transform.
    """

    def __init__(self, n: int, alpha: float = 1e-3, beta: float = 2.0, kappa: float = 0.0) -> None:
        if n < 1:
            raise ValueError(f"sigma points: n must be >= 1, got {n}")
        if alpha <= 0:
            raise ValueError(f"sigma points: alpha must be > 0, got {alpha}")
        self.n = int(n)
        self.alpha = float(alpha)
        self.beta = float(beta)
        self.kappa = float(kappa)
        self.lambda_ = self.alpha ** 2 * (self.n + self.kappa) - self.n
        if self.n + self.lambda_ <= 0:
            raise ValueError("sigma points: n + lambda must be > 0 (increase alpha or kappa)")
        c = 0.5 / (self.n + self.lambda_)
        self.Wm = np.full(2 * self.n + 1, c)
        self.Wc = np.full(2 * self.n + 1, c)
        self.Wm[0] = self.lambda_ / (self.n + self.lambda_)
        self.Wc[0] = self.Wm[0] + (1.0 - self.alpha ** 2 + self.beta)

    def num_sigmas(self) -> int:
        return 2 * self.n + 1

    def sigma_points(self, x: np.ndarray, P: np.ndarray) -> np.ndarray:
        """(2n+1, n) sigma points of mean ``x`` (n,) and covariance ``P`` (n, n)."""
        x = np.asarray(x, dtype=float).reshape(-1)
        if x.shape[0] != self.n:
            raise ValueError(f"sigma points: expected a state of size {self.n}, got {x.shape[0]}")
        L = psd_sqrt(np.asarray(P, dtype=float) * (self.n + self.lambda_))
        U = L.T  # rows u_k: the columns of the lower factor
        sigmas = np.empty((2 * self.n + 1, self.n))
        sigmas[0] = x
        np.add(x, U, out=sigmas[1:self.n + 1])
        np.subtract(x, U, out=sigmas[self.n + 1:])
        return sigmas


def unscented_transform(sigmas: np.ndarray, Wm: np.ndarray, Wc: np.ndarray,
                        noise_cov: np.ndarray | None = None, *,
                        mean_fn: MeanFn | None = None,
                        residual_fn: ResidualFn | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Weighted mean and covariance of sigma points.

    ``x = Σ Wm_k χ_k`` (or ``mean_fn(sigmas, Wm)``),
    ``P = Σ Wc_k r_k r_kᵀ + noise_cov`` with ``r_k = residual_fn(χ_k, x)``
    (row-wise on the (K, n) array). Returns ``(x (n,), P (n, n))``.
    """
    x = (mean_fn or _weighted_mean)(sigmas, Wm)
    r = (residual_fn or _subtract)(sigmas, x)
    P = (r.T * Wc) @ r
    if noise_cov is not None:
        P = P + noise_cov
    return x, P


@dataclass(frozen=True)
class PredictRecord:
    """What the RTS smoother needs from one predict step (all copies).

    ``x``/``P`` the filtered state the step started from, ``x_prior``/``P_prior``
    the prediction, ``C`` (n, n) the cross-covariance Cov(x_k, x_{k+1}⁻).
    """

    x: np.ndarray
    P: np.ndarray
    x_prior: np.ndarray
    P_prior: np.ndarray
    C: np.ndarray


class AugmentedUKF:
    """Augmented UKF with batched process/measurement functions.

    Parameters
    ----------
    dim_x, dim_w : state size n and number of non-additive noise terms q (may be 0).
    fx : ``fx(sigmas_x (K, n), sigmas_w (K, q), dt) -> (K, n)`` process model.
    points : sigma-point generator over n + q (default Merwe, α=1e-3, β=2, κ=0);
        the redraw over n uses the same α, β, κ.
    x_mean_fn, residual_x : mean and residual for states with angles
        (``mean_fn(sigmas (K, n), Wm (K,)) -> (n,)``, ``residual(a (K, n), b (n,)) -> (K, n)``).
    residual_z : residual for measurements (default subtraction).
    state_constraint : ``g(sigmas (K, n)) -> (K, n)`` applied to the prior and
        posterior means and to the redrawn sigma points the measurement function
        sees (e.g. clamping into limits, wrapping angles). The propagated points
        are not constrained before the transform, so a wide distribution next to
        a limit does not drag the mean away from it step after step.

    Attributes ``x, P, Q, Qa, R`` (R is only a default for :meth:`update`),
    ``x_prior, P_prior, x_post, P_post``, ``sigmas_f`` (2n+1, n) sigma points of
    the prediction with their weights ``Wm, Wc`` (``Wm_a, Wc_a`` those of the
    augmented set) and ``sigmas_x`` the same points before the state constraint (used for
    P_xz; None = use ``sigmas_f``), after an update ``y`` (innovation), ``S``, ``K``, ``nis``.
    """

    def __init__(self, dim_x: int, dim_w: int, fx: Callable[..., np.ndarray], *,
                 points: MerweScaledSigmaPoints | None = None,
                 x_mean_fn: MeanFn | None = None, residual_x: ResidualFn | None = None,
                 residual_z: ResidualFn | None = None,
                 state_constraint: Callable[[np.ndarray], np.ndarray] | None = None) -> None:
        self.dim_x = int(dim_x)
        self.dim_w = int(dim_w)
        self.fx = fx
        self.points = points or MerweScaledSigmaPoints(self.dim_x + self.dim_w)
        if self.points.n != self.dim_x + self.dim_w:
            raise ValueError(f"sigma points are for n={self.points.n}, filter needs {self.dim_x + self.dim_w}")
        self.Wm_a = self.points.Wm
        self.Wc_a = self.points.Wc
        self.points_x = (self.points if self.dim_w == 0 else
                         MerweScaledSigmaPoints(self.dim_x, self.points.alpha, self.points.beta,
                                                self.points.kappa))
        self.Wm = self.points_x.Wm
        self.Wc = self.points_x.Wc
        self.x_mean_fn = x_mean_fn or _weighted_mean
        self.residual_x = residual_x or _subtract
        self.residual_z = residual_z or _subtract
        self.state_constraint = state_constraint
        self.x = np.zeros(self.dim_x)
        self.P = np.eye(self.dim_x)
        self.Q = np.zeros((self.dim_x, self.dim_x))
        self.Qa = np.zeros((self.dim_w, self.dim_w))
        self.R: np.ndarray | None = None
        self.x_prior = self.x.copy()
        self.P_prior = self.P.copy()
        self.x_post = self.x.copy()
        self.P_post = self.P.copy()
        self.sigmas_f = np.zeros((self.points_x.num_sigmas(), self.dim_x))
        self.sigmas_x: np.ndarray | None = None
        self.y = np.zeros(0)
        self.S = np.zeros((0, 0))
        self._gain_factors: tuple[np.ndarray, np.ndarray] | None = None
        self.nis = 0.0
        self.last_predict: PredictRecord | None = None
        n_a = self.dim_x + self.dim_w
        self._xa = np.zeros(n_a)                  # [x, 0]; the noise part stays 0
        self._Pa = np.zeros((n_a, n_a))           # blockdiag(P, Qa); the cross blocks stay 0

    @property
    def K(self) -> np.ndarray:
        """Kalman gain P_xz S⁻¹ (n, m) of the last update ((n, 0) if it had no measurement)."""
        if self._gain_factors is None:
            return np.zeros((self.dim_x, 0))
        L, A = self._gain_factors
        return solve_triangular(L, A, trans="T", lower=True, check_finite=False).T

    # -- predict ------------------------------------------------------------------
    def augmented_sigma_points(self) -> np.ndarray:
        """(K, n + q) sigma points of ``[x, 0]`` with covariance ``blockdiag(P, Qa)``."""
        n = self.dim_x
        xa, Pa = self._xa, self._Pa
        xa[:n] = self.x
        Pa[:n, :n] = self.P
        Pa[n:, n:] = self.Qa
        return self.points.sigma_points(xa, Pa)

    def predict(self, dt: float, *, keep_record: bool = False, **fx_args) -> None:
        """x⁻ = E[f(x, w, dt)], P⁻ = Cov[f(x, w, dt)] + Q over the augmented sigma points.

        With ``keep_record`` the cross-covariance C = Σ Wc (χ_x − x)(χ_f − x⁻)ᵀ is
        stored in :attr:`last_predict` for the RTS smoother.
        """
        n = self.dim_x
        sig_a = self.augmented_sigma_points()
        sig_x, sig_w = sig_a[:, :n], sig_a[:, n:]
        sigmas_f = np.asarray(self.fx(sig_x, sig_w, dt, **fx_args), dtype=float)
        x_prior, P_prior = unscented_transform(sigmas_f, self.Wm_a, self.Wc_a, self.Q,
                                               mean_fn=self.x_mean_fn, residual_fn=self.residual_x)
        if self.state_constraint is not None:
            x_prior = self.state_constraint(x_prior[None, :])[0]
        P_prior = P_prior + P_prior.T
        P_prior *= 0.5
        if not (np.isfinite(x_prior).all() and np.isfinite(P_prior).all()):
            raise FilterNumericalError("prediction produced non-finite state or covariance")
        if keep_record:
            dx = self.residual_x(sig_x, self.x)
            df = self.residual_x(sigmas_f, x_prior)
            C = (dx.T * self.Wc_a) @ df
            self.last_predict = PredictRecord(self.x.copy(), self.P.copy(), x_prior.copy(),
                                              P_prior.copy(), C)
        self.x = x_prior
        self.P = P_prior
        self.redraw_sigma_points()
        self.x_prior = x_prior.copy()
        self.P_prior = P_prior.copy()

    def redraw_sigma_points(self) -> None:
        """Draw :attr:`sigmas_x` from the current (x, P) and :attr:`sigmas_f` = the constrained copy.

        The measurement function sees the constrained points (a model evaluated inside its
        limits); :meth:`update` may take the cross-covariance of selected state components with
        the unconstrained ones (``unconstrained_rows``).
        """
        sigmas = self.points_x.sigma_points(self.x, self.P)
        self.sigmas_x = sigmas
        self.sigmas_f = sigmas if self.state_constraint is None else self.state_constraint(sigmas)

    # -- update -------------------------------------------------------------------
    def update(self, z: np.ndarray, sigmas_h: np.ndarray | None = None, *,
               R: np.ndarray | None = None, hx: Callable[..., np.ndarray] | None = None,
               unconstrained_rows: np.ndarray | None = None, **hx_args) -> None:
        """Correct with measurement ``z`` (m,).

        ``sigmas_h`` (K, m) are the predicted sigma points pushed through the
        measurement function (or give ``hx(sigmas_f (K, n)) -> (K, m)``); R (m, m)
        additive noise. With ẑ = Σ Wm Z_k, S = Σ Wc dZ dZᵀ + R,
        P_xz = Σ Wc dX dZᵀ, K = P_xz S⁻¹: x = x⁻ + K (z − ẑ), P = P⁻ − K S Kᵀ.
        ``nis`` = (z − ẑ)ᵀ S⁻¹ (z − ẑ). An empty ``z`` leaves the prediction.
        P_xz is taken with the constrained points ``sigmas_f`` (the model's actual response
        at its limits), except for the state components in the boolean mask
        ``unconstrained_rows`` (n,), which use ``sigmas_x``: for a state the measurement does
        not depend on, clamped points would create a spurious, one-sided correlation.
        """
        z = np.asarray(z, dtype=float).reshape(-1)
        R = self.R if R is None else R
        if z.size == 0:
            self.x_post, self.P_post = self.x.copy(), self.P.copy()
            self.y = np.zeros(0)
            self.S = np.zeros((0, 0))
            self._gain_factors = None
            self.nis = 0.0
            return
        if sigmas_h is None:
            if hx is None:
                raise ValueError("update needs sigmas_h or hx")
            sigmas_h = hx(self.sigmas_f, **hx_args)
        sigmas_h = np.asarray(sigmas_h, dtype=float).reshape(len(self.sigmas_f), -1)
        if sigmas_h.shape[1] != z.size:
            raise ValueError(f"update: z has {z.size} values, sigmas_h {sigmas_h.shape[1]}")
        zp = self.Wm @ sigmas_h
        dz = self.residual_z(sigmas_h, zp)
        dzw = dz.T * self.Wc                    # (m, K) Wc-weighted residuals, shared by S and P_zx
        S = dzw @ dz
        if R is not None:
            S += R
        S = S + S.T
        S *= 0.5
        L, A, b, y = self._whitened_gain(z, zp, dzw, S, unconstrained_rows)
        self._apply_correction(A, b)
        self.y = y
        self.S = S
        self._gain_factors = (L, A)           # K = P_xz S⁻¹ = (L⁻ᵀ A)ᵀ, computed on demand
        self.nis = float(b @ b)
        self.x_post = self.x.copy()
        self.P_post = self.P.copy()

    def _whitened_gain(self, z: np.ndarray, zp: np.ndarray, dzw: np.ndarray, S: np.ndarray,
                       unconstrained_rows: np.ndarray | None
                       ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """With S = L Lᵀ: (L, A = L⁻¹ P_zx (m, n), b = L⁻¹ y (m,), innovation y = z − ẑ)."""
        dx = self.residual_x(self.sigmas_f, self.x)
        if unconstrained_rows is not None and self.sigmas_x is not None:
            rows = np.asarray(unconstrained_rows, dtype=bool)
            if rows.any():
                np.copyto(dx, self.residual_x(self.sigmas_x, self.x), where=rows)
        n = self.dim_x
        # [P_zx | y] in one (Fortran-ordered, as LAPACK takes it) array, so one triangular solve gives
        # both L⁻¹ P_zx and L⁻¹ y
        Zy = np.empty((z.size, n + 1), order="F")
        np.matmul(dzw, dx, out=Zy[:, :n])       # P_zx = Σ Wc dZ dXᵀ  (m, n)
        Zy[:, n] = self.residual_z(z[None, :], zp)[0]
        y = Zy[:, n].copy()
        L = _cholesky_symmetric(S)
        # K = Pxz S^-1 via the Cholesky factor: S = L Lᵀ (LAPACK trtrs, as solve_triangular, without its checks)
        Ab, info = dtrtrs(L, Zy, lower=1)
        if info != 0:
            raise np.linalg.LinAlgError(f"update: triangular solve failed (info={info})")
        return L, Ab[:, :n], Ab[:, n], y

    def _apply_correction(self, A: np.ndarray, b: np.ndarray) -> None:
        """x = x⁻ + Aᵀ b (= P_xz S⁻¹ y), constrained; P = P⁻ − Aᵀ A, symmetrised."""
        dx_post = A.T @ b                      # P_xz S⁻¹ y
        P = self.P - A.T @ A                   # P⁻ − P_xz S⁻¹ P_zx
        x = self.x + dx_post
        if self.state_constraint is not None:
            x = self.state_constraint(x[None, :])[0]
        if not (np.isfinite(x).all() and np.isfinite(P).all()):
            raise FilterNumericalError("update produced non-finite state or covariance")
        self.x = x
        P = P + P.T
        P *= 0.5
        self.P = P
