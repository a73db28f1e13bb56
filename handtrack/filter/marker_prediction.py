"""The predicted measurement of every marker: mean projection and innovation covariance from sigma points."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["MarkerPrediction", "predict_markers"]


@dataclass(frozen=True)
class MarkerPrediction:
    """Predicted marker measurements of one frame.

    ``y_px`` (21, 2) predicted projections ŷ_j; ``S_px2`` (21, 2, 2) innovation
    covariances P_yy,j + R (px²); ``in_view`` (21,) bool: predicted inside the
    image and in front of the camera (markers outside get no prior mass).
    """

    y_px: np.ndarray
    S_px2: np.ndarray
    in_view: np.ndarray
    z_mm: np.ndarray | None = None
    z_var_mm2: np.ndarray | None = None


_S_ENTRIES = np.array([0, 1, 1, 2])                  # (uu, uv, vu, vv) from the products (uu, uv, vv)



def predict_markers(sigmas_h_px: np.ndarray, Wm: np.ndarray, Wc: np.ndarray, R_px2: np.ndarray | float,
                    *, width: int, height: int, sigmas_z_mm: np.ndarray | None = None) -> MarkerPrediction:
    """ŷ_j = Σ_k Wm_k Y_kj and S_j = Σ_k Wc_k (Y_kj − ŷ_j)(Y_kj − ŷ_j)ᵀ + R for all markers at once.

    ``sigmas_h_px`` (K, 21, 2) projections of the K predicted sigma points;
    ``R_px2`` scalar variance or (2, 2); ``sigmas_z_mm`` (K, 21) optional camera
    depths (markers behind the camera are not in view).
    """
    Y = np.asarray(sigmas_h_px, dtype=float)
    K, J = Y.shape[:2]
    y = np.einsum("k,kjd->jd", Wm, Y)
    d = Y - y
    du, dv = d[..., 0], d[..., 1]
    prods = np.empty((K, J, 3))                      # the three distinct products of the symmetric S
    np.multiply(du, du, out=prods[..., 0])
    np.multiply(du, dv, out=prods[..., 1])
    np.multiply(dv, dv, out=prods[..., 2])
    s = (Wc @ prods.reshape(K, 3 * J)).reshape(J, 3)
    S = s.take(_S_ENTRIES, axis=1).reshape(J, 2, 2)  # [[uu, uv], [uv, vv]]
    S += np.eye(2) * R_px2 if np.ndim(R_px2) == 0 else np.asarray(R_px2)
    # inside the image (NaN and ±inf compare False, so the test also requires finite projections)
    in_view = ((y >= -0.5) & (y <= np.array([width - 0.5, height - 0.5]))).all(axis=1)
    if sigmas_z_mm is not None:
        in_view &= (Wm @ np.asarray(sigmas_z_mm)) > 0
    return MarkerPrediction(y_px=y, S_px2=S, in_view=in_view)
