"""Rotations used by the hand model and the filter (docs/conventions.md#wrist-pose, #filter-state).

All functions are batched over leading axes: ``(..., 3)`` vectors and
``(..., 3, 3)`` matrices, angles in radians.

- Wrist orientation: ``R = Rz(aa) · Ry(fe) · Rx(ps)`` (Euler ZYX), with
  ``aa, ps ∈ (−π, π]`` and ``fe ∈ [−π/2, π/2]``.
- SO(3) exponential / logarithm (Rodrigues): ``exp(ω^) = I + sinθ/θ ω^ +
  (1 − cosθ)/θ² ω^²`` with ``θ = |ω|``.
"""

from __future__ import annotations

__all__ = ["euler_zyx_to_matrix", "hat", "matrix_to_euler_zyx", "rot_x", "rot_y", "rot_z", "so3_exp",
           "so3_log", "vee", "wrap_angle"]

import numpy as np

_SMALL_ANGLE_RAD = 1e-6
_EYE3 = np.eye(3)
_EYE3.flags.writeable = False


def wrap_angle(angle_rad: np.ndarray | float) -> np.ndarray:
    """Wrap angles into (−π, π]: ``a − 2π ceil((a − π) / 2π)``."""
    a = np.asarray(angle_rad, dtype=float)
    if a.size == 0 or np.abs(a).max() < 3.0:    # well inside (−π, π]: the formula is exactly a + 0 there
        return a + 0.0
    w = a - 2.0 * np.pi * np.ceil((a - np.pi) / (2.0 * np.pi))
    w = np.where(w <= -np.pi, w + 2.0 * np.pi, w)
    return np.minimum(w, np.pi)          # rounding can land a hair above π


def _wrap_in_place(a: np.ndarray) -> None:
    """``a[...] = wrap_angle(a)`` for a float array or view (skips the formula where it is the identity)."""
    if a.size == 0 or np.abs(a).max() < 3.0:    # NaN fails the test and takes the formula
        a += 0.0                                # what wrap_angle returns there (−0 → +0)
    else:
        a[...] = wrap_angle(a)


def rot_x(angle_rad: np.ndarray | float) -> np.ndarray:
    """Rx(a), shape ``(..., 3, 3)``."""
    a = np.asarray(angle_rad, dtype=float)
    c, s = np.cos(a), np.sin(a)
    o, z = np.ones_like(a), np.zeros_like(a)
    return np.stack([o, z, z, z, c, -s, z, s, c], axis=-1).reshape(a.shape + (3, 3))


def rot_y(angle_rad: np.ndarray | float) -> np.ndarray:
    """Ry(a), shape ``(..., 3, 3)``."""
    a = np.asarray(angle_rad, dtype=float)
    c, s = np.cos(a), np.sin(a)
    o, z = np.ones_like(a), np.zeros_like(a)
    return np.stack([c, z, s, z, o, z, -s, z, c], axis=-1).reshape(a.shape + (3, 3))


def rot_z(angle_rad: np.ndarray | float) -> np.ndarray:
    """Rz(a), shape ``(..., 3, 3)``."""
    a = np.asarray(angle_rad, dtype=float)
    c, s = np.cos(a), np.sin(a)
    o, z = np.ones_like(a), np.zeros_like(a)
    return np.stack([c, -s, z, s, c, z, z, z, o], axis=-1).reshape(a.shape + (3, 3))


def euler_zyx_to_matrix(euler_rad: np.ndarray) -> np.ndarray:
    """``R = Rz(aa) Ry(fe) Rx(ps)`` for ``euler_rad (..., 3) = (aa, fe, ps)`` → ``(..., 3, 3)``."""
    e = np.asarray(euler_rad, dtype=float)
    if e.shape[-1:] != (3,):
        raise ValueError(f"euler_rad must have shape (..., 3), got {e.shape}")
    c, s = np.cos(e), np.sin(e)
    ca, cf, cp = c[..., 0], c[..., 1], c[..., 2]
    sa, sf, sp = s[..., 0], s[..., 1], s[..., 2]
    R = np.empty(e.shape[:-1] + (3, 3))
    casf, sasf = ca * sf, sa * sf
    np.multiply(ca, cf, out=R[..., 0, 0])
    np.subtract(casf * sp, sa * cp, out=R[..., 0, 1])
    np.add(casf * cp, sa * sp, out=R[..., 0, 2])
    np.multiply(sa, cf, out=R[..., 1, 0])
    np.add(sasf * sp, ca * cp, out=R[..., 1, 1])
    np.subtract(sasf * cp, ca * sp, out=R[..., 1, 2])
    np.negative(sf, out=R[..., 2, 0])
    np.multiply(cf, sp, out=R[..., 2, 1])
    np.multiply(cf, cp, out=R[..., 2, 2])
    return R


def matrix_to_euler_zyx(R: np.ndarray) -> np.ndarray:
    """Inverse of :func:`euler_zyx_to_matrix`: ``(..., 3, 3)`` → ``(..., 3)`` ``(aa, fe, ps)``.

    ``aa = atan2(R10, R00)``; then ``M = Rz(−aa) R = Ry(fe) Rx(ps)`` gives
    ``fe = atan2(−M20, M00)`` (M00 = cos fe ≥ 0, so fe ∈ [−π/2, π/2]) and
    ``ps = atan2(−M12, M11)``. Near gimbal lock (fe = ±π/2) aa is arbitrary
    (0 exactly at the lock) and ps absorbs the rest, so the matrix always
    round-trips.
    """
    R = np.asarray(R, dtype=float)
    if R.shape[-2:] != (3, 3):
        raise ValueError(f"R must have shape (..., 3, 3), got {R.shape}")
    out = np.empty(R.shape[:-2] + (3,))
    aa = np.arctan2(R[..., 1, 0], R[..., 0, 0], out=out[..., 0])
    ca, sa = np.cos(aa), np.sin(aa)
    m00 = ca * R[..., 0, 0] + sa * R[..., 1, 0]
    nsa = -sa
    m11 = nsa * R[..., 0, 1] + ca * R[..., 1, 1]
    m12 = nsa * R[..., 0, 2] + ca * R[..., 1, 2]
    np.arctan2(-R[..., 2, 0], m00, out=out[..., 1])
    np.arctan2(-m12, m11, out=out[..., 2])
    _wrap_in_place(out[..., 0:3:2])          # aa, ps into (−π, π]
    return out


def hat(omega: np.ndarray) -> np.ndarray:
    """Skew matrix ``ω^`` with ``ω^ v = ω × v``: ``(..., 3)`` → ``(..., 3, 3)``."""
    w = np.asarray(omega, dtype=float)
    W = np.zeros(w.shape[:-1] + (3, 3))
    np.negative(w[..., 2], out=W[..., 0, 1])
    W[..., 0, 2] = w[..., 1]
    W[..., 1, 0] = w[..., 2]
    np.negative(w[..., 0], out=W[..., 1, 2])
    np.negative(w[..., 1], out=W[..., 2, 0])
    W[..., 2, 1] = w[..., 0]
    return W


def vee(W: np.ndarray) -> np.ndarray:
    """Inverse of :func:`hat` on the skew part: ``(..., 3, 3)`` → ``(..., 3)``."""
    W = np.asarray(W, dtype=float)
    return 0.5 * np.stack([W[..., 2, 1] - W[..., 1, 2], W[..., 0, 2] - W[..., 2, 0],
                           W[..., 1, 0] - W[..., 0, 1]], axis=-1)


def so3_exp(omega: np.ndarray) -> np.ndarray:
    """Rodrigues: ``exp(ω^)`` for rotation vectors ``(..., 3)`` (rad) → ``(..., 3, 3)``."""
    w = np.asarray(omega, dtype=float)
    if w.shape[-1:] != (3,):
        raise ValueError(f"omega must have shape (..., 3), got {w.shape}")
    theta2 = (w * w).sum(axis=-1)
    theta = np.sqrt(theta2)
    small = theta < _SMALL_ANGLE_RAD
    if small.any():
        safe = np.where(small, 1.0, theta)
        a = np.where(small, 1.0 - theta2 / 6.0, np.sin(safe) / safe)
        b = np.where(small, 0.5 - theta2 / 24.0, (1.0 - np.cos(safe)) / (safe * safe))
    else:                                   # the same numbers without the small-angle branch
        a = np.sin(theta) / theta
        b = (1.0 - np.cos(theta)) / (theta * theta)
    W = hat(w)
    out = a[..., None, None] * W
    out += _EYE3                            # I + a W (addition commutes bit for bit)
    out += b[..., None, None] * (W @ W)
    return out


def so3_log(R: np.ndarray) -> np.ndarray:
    """Rotation vector ``ω`` with ``exp(ω^) = R``, ``|ω| ∈ [0, π]``: ``(..., 3, 3)`` → ``(..., 3)``.

    ``θ = atan2(|vee(R − Rᵀ)/2|, (tr R − 1)/2)``; near θ = π the axis comes
    from the largest column of ``(sym(R) − cosθ I)/(1 − cosθ) = n nᵀ`` (sign matched to the skew part).
    """
    R = np.asarray(R, dtype=float)
    if R.shape[-2:] != (3, 3):
        raise ValueError(f"R must have shape (..., 3, 3), got {R.shape}")
    s = vee(R)                                   # sinθ · n
    sin_t = np.linalg.norm(s, axis=-1)
    cos_t = 0.5 * (np.trace(R, axis1=-2, axis2=-1) - 1.0)
    theta = np.arctan2(sin_t, cos_t)
    small = theta < _SMALL_ANGLE_RAD
    factor = np.where(small, 1.0 + theta ** 2 / 6.0, theta / np.where(sin_t > 0, sin_t, 1.0))
    omega = factor[..., None] * s
    # Near π: sinθ is tiny and the skew part loses the axis; use (R + I)/2 = n nᵀ.
    near_pi = cos_t < -0.99
    if np.any(near_pi):
        S = 0.5 * (R + np.swapaxes(R, -1, -2))
        B = (S - cos_t[..., None, None] * np.eye(3)) / np.maximum(1.0 - cos_t, 1.0)[..., None, None]
        diag = np.diagonal(B, axis1=-2, axis2=-1)
        k = np.argmax(diag, axis=-1)
        col = np.take_along_axis(B, k[..., None, None], axis=-1)[..., 0]
        n = col / np.sqrt(np.maximum(np.take_along_axis(diag, k[..., None], axis=-1), 1e-300))
        sign = np.where(np.sum(n * s, axis=-1) < 0, -1.0, 1.0)
        omega = np.where(near_pi[..., None], (sign * theta)[..., None] * n, omega)
    return omega
