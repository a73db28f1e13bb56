"""The hand kinematic model as data, and batched forward kinematics (docs/conventions.md#wrist-frame-w0, #hand-model).

Each chain is a table of standard Denavit–Hartenberg rows
``T_i = Rz(θ_i) · Tz(0) · Tx(a_i) · Rx(α_i)``; a row's ``a`` is one of the
chain's link lengths (or 0) and its ``θ`` is ``coef · theta[joint]`` (the DIP
row of a long finger is 2/3 of the PIP angle). Markers are the origins of the
frames after given rows. Forward kinematics runs all five chains at once on
``(K, 5, 5)`` arrays (long fingers padded with an identity row), so the only
Python loop is over the ≤ 5 rows.

    p_i(Θ)            markers_in_w0(geometry, Θ)            (K, 21, 3) mm, W0
    g_w0c g(t) p_i    markers_in_camera(geometry, g_w0c, Θ, T, euler)
    π(·)              project(points, intrinsics)           (..., 2) px
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from handtrack.model.conventions import (
    CHAIN_MARKERS, CHAIN_NAMES, DIP_PIP_RATIO, JOINT_INDEX, JOINT_NAMES, N_JOINTS,
    N_MARKERS,
)
from handtrack.model.geometry import HandGeometry, RigidTransform, _w0_frame, base_frames_from_palm
from handtrack.model.rotations import euler_zyx_to_matrix

__all__ = [
    "DHRow", "ChainModel", "CHAINS", "JOINT_LIMITS_DEG", "NAMED_POSES_DEG", "ABDUCTION_JOINTS",
    "joint_limits_deg", "named_pose_deg", "mirror_angles", "dip_from_pip", "chain_frames",
    "markers_in_w0", "markers_in_camera", "FKTables", "synthetic_calibration_points",
    "TYPICAL_LINK_LENGTHS_MM",
]


@dataclass(frozen=True)
class DHRow:
    """One standard DH row: ``a = link_lengths[link]`` (0 if ``link`` is None), ``α``, ``θ = coef · theta[joint]``."""

    name: str
    link: int | None
    alpha_rad: float
    joint: int            # index into the 17 joint angles
    coef: float = 1.0


@dataclass(frozen=True)
class ChainModel:
    """A finger/thumb chain: DH rows and the rows after which a marker sits (1-based; 0 = base)."""

    name: str
    rows: tuple[DHRow, ...]
    marker_after: tuple[int, int, int, int]
    markers: tuple[int, int, int, int]


def _long_finger(f: str) -> ChainModel:
    j = JOINT_INDEX
    rows = (
        DHRow(f"{f}_mcp_abd", None, -np.pi / 2, j[f"{f}_mcp_abd"]),
        DHRow(f"{f}_mcp_flex", 0, 0.0, j[f"{f}_mcp_flex"]),
        DHRow(f"{f}_pip_flex", 1, 0.0, j[f"{f}_pip_flex"]),
        DHRow(f"{f}_dip_flex", 2, 0.0, j[f"{f}_pip_flex"], DIP_PIP_RATIO),
    )
    return ChainModel(f, rows, (0, 2, 3, 4), CHAIN_MARKERS[f])


_j = JOINT_INDEX
CHAINS: tuple[ChainModel, ...] = (
    ChainModel("thumb", (
        DHRow("thumb_tm_abd", None, -np.pi / 2, _j["thumb_tm_abd"]),
        DHRow("thumb_tm_flex", 0, +np.pi / 2, _j["thumb_tm_flex"]),
        DHRow("thumb_mcp_abd", None, -np.pi / 2, _j["thumb_mcp_abd"]),
        DHRow("thumb_mcp_flex", 1, 0.0, _j["thumb_mcp_flex"]),
        DHRow("thumb_ip_flex", 2, 0.0, _j["thumb_ip_flex"]),
    ), (0, 2, 4, 5), CHAIN_MARKERS["thumb"]),
    _long_finger("index"), _long_finger("middle"), _long_finger("ring"), _long_finger("little"),
)
assert tuple(c.name for c in CHAINS) == CHAIN_NAMES

# Physiological active ranges, model signs for a RIGHT hand (deg); see docs/hand-model.md for sources.
_LIMITS_RIGHT_DEG: dict[str, tuple[float, float]] = {
    "thumb_tm_abd": (-35.0, 45.0),
    "thumb_tm_flex": (-20.0, 60.0),
    "thumb_mcp_abd": (-15.0, 15.0),
    "thumb_mcp_flex": (-10.0, 60.0),
    "thumb_ip_flex": (-15.0, 80.0),
    **{f"{f}_mcp_abd": (-25.0, 25.0) for f in ("index", "middle", "ring", "little")},
    **{f"{f}_mcp_flex": (-30.0, 90.0) for f in ("index", "middle", "ring", "little")},
    **{f"{f}_pip_flex": (0.0, 110.0) for f in ("index", "middle", "ring", "little")},
}
JOINT_LIMITS_DEG: np.ndarray = np.array([_LIMITS_RIGHT_DEG[n] for n in JOINT_NAMES])
JOINT_LIMITS_DEG.flags.writeable = False

ABDUCTION_JOINTS: tuple[int, ...] = tuple(i for i, n in enumerate(JOINT_NAMES) if n.endswith("_abd"))

# Named poses, model signs for a RIGHT hand (deg), JOINT_NAMES order.
#                tm_abd tm_flex mcp_abd mcp_flex ip | index abd mcp pip | middle | ring | little
NAMED_POSES_DEG: dict[str, np.ndarray] = {
    "zero": np.zeros(N_JOINTS),
    # Fingers extended, thumb adducted alongside the index (negative tm_abd, docs/conventions.md#hand-model),
    # wrist neutral.
    "calibration": np.array([-18.0, 10.0, -5.0, 10.0, 5.0,
                             2.0, 5.0, 5.0, 0.0, 5.0, 5.0, -2.0, 5.0, 5.0, -4.0, 5.0, 5.0]),
    "fist": np.array([-10.0, 35.0, 0.0, 50.0, 60.0,
                      0.0, 85.0, 100.0, 0.0, 85.0, 100.0, 0.0, 85.0, 100.0, 0.0, 85.0, 100.0]),
    "spread": np.array([30.0, 0.0, 0.0, 0.0, 0.0,
                        15.0, 0.0, 0.0, 0.0, 0.0, 0.0, -10.0, 0.0, 0.0, -20.0, 0.0, 0.0]),
    "hook": np.array([-15.0, 5.0, 0.0, 5.0, 5.0,
                      0.0, 0.0, 90.0, 0.0, 0.0, 90.0, 0.0, 0.0, 90.0, 0.0, 0.0, 90.0]),
    # Tip pinch: thumb opposed to the index fingertip.
    "pinch": np.array([20.0, 45.0, 0.0, 20.0, 20.0,
                       0.0, 45.0, 50.0, 0.0, 20.0, 20.0, 0.0, 20.0, 20.0, 0.0, 20.0, 20.0]),
}
for _pose in NAMED_POSES_DEG.values():
    _pose.flags.writeable = False


def mirror_angles(theta: np.ndarray) -> np.ndarray:
    """Right-hand model angles ↔ left-hand model angles: the abduction joints change sign (…, 17)."""
    out = np.array(theta, dtype=float, copy=True)
    out[..., list(ABDUCTION_JOINTS)] *= -1.0
    return out


def joint_limits_deg(handedness: str = "right") -> np.ndarray:
    """``(17, 2)`` [min, max] in model signs for this hand (abduction limits mirrored for a left hand)."""
    if handedness == "right":
        return JOINT_LIMITS_DEG.copy()
    if handedness != "left":
        raise ValueError(f"handedness must be 'right' or 'left', got {handedness!r}")
    mirrored = mirror_angles(JOINT_LIMITS_DEG.T).T
    return np.sort(mirrored, axis=1)


def named_pose_deg(name: str, handedness: str = "right") -> np.ndarray:
    """A named pose ``(17,)`` deg in model signs for this hand."""
    if name not in NAMED_POSES_DEG:
        raise KeyError(f"unknown pose {name!r}; known: {', '.join(NAMED_POSES_DEG)}")
    pose = NAMED_POSES_DEG[name]
    return mirror_angles(pose) if handedness == "left" else pose.copy()


def dip_from_pip(theta: np.ndarray) -> np.ndarray:
    """Derived DIP angles ``2/3 · pip`` of index..little: ``(..., 17)`` → ``(..., 4)``."""
    theta = np.asarray(theta, dtype=float)
    pip = [JOINT_INDEX[f"{f}_pip_flex"] for f in ("index", "middle", "ring", "little")]
    return DIP_PIP_RATIO * theta[..., pip]


# ---- the tables as padded arrays (derived once from CHAINS) -------------------------------------
_N_ROWS = 5
_THETA_MAP = np.zeros((N_JOINTS, 5 * _N_ROWS))     # theta_rows (K, 25) = theta (K, 17) @ _THETA_MAP
_LINK_INDEX = np.full((5, _N_ROWS), -1)             # index into link_lengths[c], -1 → a = 0
_ALPHA = np.zeros((5, _N_ROWS))
for _c, _chain in enumerate(CHAINS):
    for _r, _row in enumerate(_chain.rows):
        _THETA_MAP[_row.joint, _c * _N_ROWS + _r] = _row.coef
        _LINK_INDEX[_c, _r] = -1 if _row.link is None else _row.link
        _ALPHA[_c, _r] = _row.alpha_rad
_COS_ALPHA, _SIN_ALPHA = np.cos(_ALPHA), np.sin(_ALPHA)
_COS_ALPHA[np.abs(_COS_ALPHA) < 1e-15] = 0.0
_MARKER_CHAIN = np.array([c for c, ch in enumerate(CHAINS) for _ in ch.markers])
_MARKER_FRAME = np.array([k for ch in CHAINS for k in ch.marker_after])
_MARKER_SLOT = np.array([m for ch in CHAINS for m in ch.markers])
assert sorted(_MARKER_SLOT.tolist()) == list(range(1, N_MARKERS))
# marker i = row _MARKER_ROW[i] of the origins flattened frame-major to (K, 6·5 + 1, 3); the last row is W0's
# origin (WRIST)
_N_FRAMES = 5 * (_N_ROWS + 1)
_MARKER_ROW = np.full(N_MARKERS, _N_FRAMES)
_MARKER_ROW[_MARKER_SLOT] = _MARKER_FRAME * 5 + _MARKER_CHAIN
_ROW_HAS_LINK = _LINK_INDEX >= 0
_LINK_FLAT = np.arange(5)[:, None] * 3 + np.maximum(_LINK_INDEX, 0)   # into link_lengths_mm (5, 3), flattened


def _as_theta(theta_rad: np.ndarray) -> np.ndarray:
    theta = np.asarray(theta_rad, dtype=float)
    if theta.ndim == 1:
        theta = theta[None]
    if theta.ndim != 2 or theta.shape[1] != N_JOINTS:
        raise ValueError(f"theta_rad must have shape (K, 17), got {np.shape(theta_rad)}")
    return theta


def _row_link_lengths_mm(geometry: HandGeometry) -> np.ndarray:
    """``a`` of every DH row, ``(5, 5)`` mm: the chain's link length, 0 for rows without one."""
    L = np.asarray(geometry.link_lengths_mm)
    return np.where(_ROW_HAS_LINK, L.reshape(-1)[_LINK_FLAT], 0.0)


def _forward_frames(geometry: HandGeometry, theta_rad: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Column form of ``R_r = R_{r-1} Rz(θ) Rx(α)``, ``p_r = p_{r-1} + a · R_{r-1} Rz(θ) e_x``.

    With R's columns (x, y, z): ``x' = cθ x + sθ y``, ``y° = −sθ x + cθ y``,
    ``y' = cα y° + sα z``, ``z' = −sα y° + cα z``, ``p' = p + a x'`` — all
    elementwise on ``(K, 5, 3)`` arrays (faster than batched 3×3 matmuls).
    """
    theta = _as_theta(theta_rad)
    K = theta.shape[0]
    th = (theta @ _THETA_MAP).reshape(K, 5, _N_ROWS, 1)
    ct, st = np.cos(th), np.sin(th)
    a = _row_link_lengths_mm(geometry)[..., None]
    ca, sa = _COS_ALPHA[..., None], _SIN_ALPHA[..., None]
    base = np.asarray(geometry.base_R)
    x = np.broadcast_to(base[:, :, 0], (K, 5, 3))
    y = np.broadcast_to(base[:, :, 1], (K, 5, 3))
    z = np.broadcast_to(base[:, :, 2], (K, 5, 3))
    p = np.empty((K, 5, _N_ROWS + 1, 3))
    p[:, :, 0] = geometry.base_T_mm
    frames = [np.stack([x, y, z], axis=-1)]
    for r in range(_N_ROWS):
        c, s_ = ct[:, :, r], st[:, :, r]
        x, y_t = c * x + s_ * y, c * y - s_ * x
        p[:, :, r + 1] = p[:, :, r] + a[:, r] * x
        y, z = ca[:, r] * y_t + sa[:, r] * z, ca[:, r] * z - sa[:, r] * y_t
        frames.append(np.stack([x, y, z], axis=-1))
    return np.stack(frames, axis=2), p


# Rx(α) of every DH row is 0 or ±90° (asserted): it swaps the (y, z) columns of the chains with α ≠ 0,
# ``Rx(∓π/2)``: y' = ∓z, z' = ±y, exactly what e^{−iα} (y + i z) gives for these angles.
assert np.all(np.isin(np.rint(_ALPHA / (np.pi / 2)) * (np.pi / 2), _ALPHA)) and np.all(np.abs(_ALPHA) <= np.pi / 2)
_ALPHA_SIGN = np.rint(_ALPHA / (np.pi / 2)).astype(int)               # (5 chains, 5 rows) in {−1, 0, 1}


def _chain_slice(mask: np.ndarray) -> slice | None:
    """The chains of a (5,) mask as a slice (they are consecutive), None if there are none."""
    idx = np.flatnonzero(mask)
    if len(idx) == 0:
        return None
    assert np.array_equal(idx, np.arange(idx[0], idx[-1] + 1)), "chains of a DH row must be consecutive"
    return slice(int(idx[0]), int(idx[-1]) + 1)


# row r → (chains with α = −π/2, chains with α = +π/2) as slices; the last row's α is never used
_ALPHA_ROWS = tuple((_chain_slice(_ALPHA_SIGN[:, r] < 0), _chain_slice(_ALPHA_SIGN[:, r] > 0))
                    for r in range(_N_ROWS - 1))
# chains that have row r (the others are identity pad rows: θ = 0, a = 0, α = 0)
_ROW_CHAINS = tuple(_chain_slice(np.array([r < len(ch.rows) for ch in CHAINS])) for r in range(_N_ROWS))
assert all(np.all(_LINK_INDEX[[r >= len(ch.rows) for ch in CHAINS], r] < 0) for r in range(_N_ROWS))


def _swap_yz(w: np.ndarray, z: np.ndarray, c: slice, sign: int) -> None:
    """In place, for the chains ``c``: ``Rx(sign · π/2)`` on the (w = x + i y, z) columns."""
    y = w.imag[:, c].copy()
    if sign < 0:
        np.negative(z[:, c], out=w.imag[:, c])
        z[:, c] = y
    else:
        w.imag[:, c] = z[:, c]
        np.negative(y, out=z[:, c])


_THETA_MAP_ROWS = np.ascontiguousarray(_THETA_MAP.reshape(N_JOINTS, 5, _N_ROWS).transpose(0, 2, 1)).reshape(N_JOINTS, -1)
_ALL_CHAINS = slice(0, 5)


@dataclass(frozen=True)
class FKTables:
    """The geometry's constants of :func:`_origins_flat`, derived once (:func:`_fk_tables`).

    ``a_rows`` (rows, chains, 1) mm the DH ``a`` of every row, ``has_a`` (rows,) whether any chain's row
    has a link, ``w0`` (5, 3) complex the chain bases' ``x + i y`` columns, ``z0`` (5, 3) their z columns,
    ``base_T_mm`` (5, 3) the chain base origins."""

    a_rows: np.ndarray
    has_a: tuple[bool, ...]
    w0: np.ndarray
    z0: np.ndarray
    base_T_mm: np.ndarray


def _fk_tables(geometry: HandGeometry) -> FKTables:
    a = _row_link_lengths_mm(geometry)
    base = np.asarray(geometry.base_R, dtype=float)
    w0 = np.empty((5, 3), dtype=complex)
    w0.real = base[:, :, 0]
    w0.imag = base[:, :, 1]
    return FKTables(np.ascontiguousarray(a.T)[:, :, None], tuple(bool(h) for h in a.any(axis=0)), w0,
                     np.ascontiguousarray(base[:, :, 2]), np.asarray(geometry.base_T_mm, dtype=float))


def _origins_flat(geometry: HandGeometry | FKTables, theta_rad: np.ndarray) -> np.ndarray:
    """The frame origins of :func:`_forward_frames` as ``(K, 6·5 + 1, 3)``, frame-major (frame r of chain c is
    row 5 r + c, so every step works on contiguous (K, 5, 3) blocks), and a last row of zeros.

    Each frame's (x, y) columns are held as one complex vector ``w = x + i y``: ``Rz(θ)`` is
    ``w ← e^{−iθ} w`` (x' = Re w, y° = Im w) and ``Rx(α)`` (α ∈ {0, ±π/2}) swaps y and z — a third of
    the real-arithmetic array operations. ``geometry`` may be given as its :func:`_fk_tables`."""
    tab = geometry if isinstance(geometry, FKTables) else _fk_tables(geometry)
    theta = _as_theta(theta_rad)
    K = theta.shape[0]
    th = (theta @ _THETA_MAP_ROWS).reshape(K, _N_ROWS, 5, 1)
    e = np.exp(-1j * th)                   # = cos θ − i sin θ (the same bits)
    has_a, a_rows = tab.has_a, tab.a_rows
    w = np.empty((K, 5, 3), dtype=complex)
    w[:] = tab.w0
    z = np.empty((K, 5, 3))
    z[:] = tab.z0
    flat = np.empty((K, _N_FRAMES + 1, 3))
    flat[:, _N_FRAMES] = 0.0
    p = flat[:, :_N_FRAMES].reshape(K, _N_ROWS + 1, 5, 3)
    p[:, 0] = tab.base_T_mm
    for r in range(_N_ROWS):
        c = _ROW_CHAINS[r]                 # pad rows (θ = 0, a = 0) leave w and p as they are
        if c != _ALL_CHAINS or not has_a[r]:
            p[:, r + 1] = p[:, r]
        wc = w[:, c]
        np.multiply(e[:, r, c], wc, out=wc)
        if has_a[r]:
            np.add(p[:, r, c], a_rows[r, c] * wc.real, out=p[:, r + 1, c])
        if r < _N_ROWS - 1:
            neg, pos = _ALPHA_ROWS[r]
            if neg is not None:
                _swap_yz(w, z, neg, -1)
            if pos is not None:
                _swap_yz(w, z, pos, +1)
    return flat


def chain_frames(geometry: HandGeometry, theta_rad: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """All DH frames of the five chains in W0.

    Returns ``R (K, 5, 6, 3, 3)`` and ``origins_mm (K, 5, 6, 3)``: frame 0 is the
    chain base, frame r the frame after DH row r (long fingers: frame 5 = frame 4,
    an identity pad row). ``R_r = R_{r-1} Rz(θ_r) Rx(α_r)``,
    ``p_r = p_{r-1} + R_{r-1} (a_r cθ_r, a_r sθ_r, 0)``.
    """
    return _forward_frames(geometry, theta_rad)


def markers_in_w0(geometry: HandGeometry | FKTables, theta_rad: np.ndarray) -> np.ndarray:
    """``p_i(Θ)``: the 21 markers in W0 with ``g = identity``; ``theta_rad (K, 17)`` → ``(K, 21, 3)`` mm."""
    return _origins_flat(geometry, theta_rad).take(_MARKER_ROW, axis=1)   # WRIST = W0 origin (the zero row)


def markers_in_camera(geometry: HandGeometry | FKTables, g_w0c: RigidTransform, theta_rad: np.ndarray,
                      T_mm: np.ndarray, euler_rad: np.ndarray) -> np.ndarray:
    """``R_w0c (R(euler) p_i(Θ) + T) + T_w0c``: ``(K, 17), (K, 3), (K, 3)`` → ``(K, 21, 3)`` mm, camera frame.

    ``geometry`` may be given as its :func:`_fk_tables` (derived once by a caller that evaluates the
    same hand many times)."""
    p = markers_in_w0(geometry, theta_rad)
    K = p.shape[0]
    T = np.asarray(T_mm, dtype=float).reshape(-1, 3)
    e = np.asarray(euler_rad, dtype=float).reshape(-1, 3)
    T = T if len(T) == K else np.broadcast_to(T, (K, 3))
    R = euler_zyx_to_matrix(e if len(e) == K else np.broadcast_to(e, (K, 3)))
    gRt = g_w0c.R.T
    Mt = R.transpose(0, 2, 1) @ gRt                                  # (R_w0c R)ᵀ (K, 3, 3), contiguous
    t = T @ gRt
    t += g_w0c.T_mm                                                  # (K, 3)
    out = p @ Mt
    out += t[:, None, :]
    return out


# ---- a plausible adult hand for tests and synthesis ----------------------------------------------
# Marker-to-marker link lengths (mm) of an adult hand, [L_P, L_M, L_D] (thumb: TM→MCP, MCP→IP, IP→TIP).
TYPICAL_LINK_LENGTHS_MM: np.ndarray = np.array([
    [46.0, 32.0, 25.0],   # thumb
    [40.0, 24.0, 20.0],   # index
    [45.0, 28.0, 21.0],   # middle
    [42.0, 27.0, 21.0],   # ring
    [33.0, 20.0, 18.0],   # little
])
TYPICAL_LINK_LENGTHS_MM.flags.writeable = False
# Palm markers of a right hand, palm down (mm): x distal, y radial (thumb side), z dorsal. The MCP
# markers sit on the knuckles, a few mm above the plane of WRIST and THUMB_TM.
_PALM_DESIGN_RIGHT_MM = np.array([
    [0.0, 0.0, 0.0],       # WRIST
    [30.0, 28.0, -8.0],    # THUMB_TM
    [86.0, 24.0, 5.0],     # INDEX_MCP
    [90.0, 3.0, 7.0],      # MIDDLE_MCP
    [84.0, -16.0, 5.0],    # RING_MCP
    [75.0, -33.0, 1.0],    # LITTLE_MCP
])


def synthetic_calibration_points(hand_scale: float = 1.0, handedness: str = "right") -> np.ndarray:
    """``(21, 3)`` mm in W0: a plausible adult hand in the calibration posture.

    Palm markers from a fixed design (palm down, knuckles slightly above the
    wrist plane), scaled by ``hand_scale``; fingers by forward kinematics with
    :data:`TYPICAL_LINK_LENGTHS_MM` · scale and the ``"calibration"`` pose. A
    left hand is the mirror image (y → −y). Z points dorsally (towards a camera
    looking down at the back of the hand): place it in a camera with a
    ``g_w0c`` whose Z column points from the hand towards the camera centre.
    ``HandGeometry.from_points_w0`` of the result returns the same geometry and
    IK returns the ``"calibration"`` pose.
    """
    if handedness not in ("right", "left"):
        raise ValueError(f"handedness must be 'right' or 'left', got {handedness!r}")
    if not hand_scale > 0:
        raise ValueError(f"hand_scale must be positive, got {hand_scale!r}")
    palm = _PALM_DESIGN_RIGHT_MM * hand_scale
    if handedness == "left":
        palm = palm * np.array([1.0, -1.0, 1.0])
    full = np.zeros((N_MARKERS, 3))
    full[[0, 1, 5, 9, 13, 17]] = palm
    g = _w0_frame(full, toward_mm=np.array([0.0, 0.0, 1e4]))
    full_w0 = g.inverse().apply(full)
    base_R, base_T = base_frames_from_palm(full_w0)
    geometry = HandGeometry(TYPICAL_LINK_LENGTHS_MM * hand_scale, base_R, base_T, handedness)
    theta = np.deg2rad(named_pose_deg("calibration", handedness))
    return markers_in_w0(geometry, theta[None])[0]

