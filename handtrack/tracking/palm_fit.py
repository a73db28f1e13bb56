"""Rigid palm (or whole-hand) search among 3D blobs without any prior pose."""

from __future__ import annotations

import numpy as np

from handtrack.model.conventions import PALM_MARKERS

__all__ = ["fit_palm_pose"]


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
