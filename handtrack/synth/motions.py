"""Rehabilitation movements as smooth functions of time: joint angles, wrist Euler angles, arm translation.

Each motion is a cycle that starts and ends in the calibration posture (fingers
extended, thumb adducted, wrist neutral), held still for ``HOLD_S`` first so
frame 0 can calibrate. Between keyframes values follow the minimum-jerk profile
``s(τ) = 10τ³ − 15τ⁴ + 6τ⁵`` (zero velocity and acceleration at every
keyframe); fingers lag one another by a few tens of ms and MCP lags PIP, as in
a natural fist. A clip longer than the cycle repeats it; ``speed`` scales time
(except the first hold).

Signs are the model's (docs/conventions.md#hand-model, right hand); a left hand mirrors the abduction
joints and the wrist's aa and ps.

The wrist rotates about an anatomical joint centre ``c`` (W0, palm-side and
proximal of the WRIST skin marker) while the forearm translates by ``a(t)``,
so every hand point moves as ``p ↦ a + c + R (p − c)``; in the tracker's
state convention ``g(t) = {R, T}`` that is ``T = a + c − R c``
(:func:`wrist_translation_mm`): a pure wrist rotation moves the WRIST marker.
"""

from __future__ import annotations

__all__ = ["ADDUCT", "CAL", "FIST", "FULL_FIST", "GRASP", "GRASP_OPEN", "HALF_OPEN", "HOLD_S", "JOINT_LAG_S",
           "Keyframes", "MAX_RANDOM_SPEED_DEG_S", "MOTIONS", "MotionSample", "MotionSpec", "OPEN", "OPPOSE",
           "RANDOM_PERIOD_S", "SINGLE_FINGER_FLEX_DEG", "SPREAD", "TAP_READY", "default_seconds",
           "grasp_motion", "grasp_pose_deg", "min_jerk", "motion_spec", "random_motion", "sample_motion",
           "wrist_translation_mm"]

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from handtrack.model.conventions import JOINT_INDEX, N_JOINTS
from handtrack.model.kinematics import JOINT_LIMITS_DEG, NAMED_POSES_DEG, mirror_angles
from handtrack.model.rotations import euler_zyx_to_matrix
from handtrack.synth.scene import ALL_MOTION_NAMES, CALIBRATION_POSE_DEG, MOTION_NAMES

HOLD_S = 0.5


def min_jerk(tau: np.ndarray) -> np.ndarray:
    """``10τ³ − 15τ⁴ + 6τ⁵`` with τ clipped to [0, 1]."""
    tau = np.clip(tau, 0.0, 1.0)
    return tau ** 3 * (10.0 - 15.0 * tau + 6.0 * tau ** 2)


@dataclass(frozen=True, eq=False)
class Keyframes:
    """Values ``(n, d)`` at increasing ``times_s (n,)``; minimum-jerk in between, held outside."""

    times_s: np.ndarray
    values: np.ndarray

    def at(self, t_s: np.ndarray) -> np.ndarray:
        """``t_s (N,)`` or ``(N, d)`` (per-column times, for lags) → ``(N, d)``."""
        kt = np.asarray(self.times_s, float)
        kv = np.asarray(self.values, float)
        d = kv.shape[1]
        t = np.asarray(t_s, float)
        t = np.broadcast_to(t[:, None], (t.shape[0], d)) if t.ndim == 1 else t
        i = np.clip(np.searchsorted(kt, t, side="right") - 1, 0, len(kt) - 2)
        t0, t1 = kt[i], kt[i + 1]
        s = min_jerk((t - t0) / (t1 - t0))
        cols = np.arange(d)[None, :]
        return kv[i, cols] + s * (kv[i + 1, cols] - kv[i, cols])


@dataclass(frozen=True, eq=False)
class MotionSpec:
    """One movement cycle: keyframed joint angles (deg), wrist Euler angles (deg) and arm translation (mm, W0).

    ``lift`` adds smooth bumps ``sin²`` of height ``(3,)`` mm over ``[t0, t1]`` to the arm
    translation (the hand rising during a reach). ``grasp_s``: when the hand holds the object.
    """

    name: str
    period_s: float
    theta: Keyframes
    euler: Keyframes
    arm: Keyframes
    lift: tuple[tuple[float, float, tuple[float, float, float]], ...] = ()
    grasp_s: float | None = None
    description: str = ""


@dataclass(frozen=True, eq=False)
class MotionSample:
    """A motion sampled at the frame times: ``t_s (N,)``, ``theta_rad (N, 17)``,
    ``euler_rad (N, 3)`` (aa, fe, ps), ``arm_mm (N, 3)`` (forearm translation, W0)."""

    t_s: np.ndarray
    theta_rad: np.ndarray
    euler_rad: np.ndarray
    arm_mm: np.ndarray


# Per-joint lag (s): index first, little last, thumb after the fingers (it closes over them); MCP lags PIP.
_FINGER_LAG_S = {"thumb": 0.12, "index": 0.0, "middle": 0.03, "ring": 0.06, "little": 0.09}
JOINT_LAG_S = np.array([_FINGER_LAG_S[n.split("_")[0]] + (0.05 if n.endswith("mcp_flex") else 0.0)
                        for n in sorted(JOINT_INDEX, key=JOINT_INDEX.get)])


def _pose(thumb: tuple[float, ...], fingers: dict[str, tuple[float, float, float]]) -> np.ndarray:
    """A pose (deg) from the thumb's 5 angles and (abd, mcp, pip) per long finger."""
    p = np.zeros(N_JOINTS)
    p[0:5] = thumb
    for f, (abd, mcp, pip) in fingers.items():
        p[JOINT_INDEX[f"{f}_mcp_abd"]] = abd
        p[JOINT_INDEX[f"{f}_mcp_flex"]] = mcp
        p[JOINT_INDEX[f"{f}_pip_flex"]] = pip
    return p


CAL = CALIBRATION_POSE_DEG
FIST = np.array(NAMED_POSES_DEG["fist"], dtype=float)
OPEN = _pose((-5.0, -5.0, 0.0, 0.0, -5.0), {"index": (-4, -15, 0), "middle": (0, -15, 0),
                                             "ring": (3, -15, 0), "little": (7, -15, 0)})
SPREAD = _pose((30.0, 5.0, 0.0, 0.0, 0.0), {"index": (15, 0, 0), "middle": (3, 0, 0),
                                             "ring": (-10, 0, 0), "little": (-20, 0, 0)})
ADDUCT = _pose((-25.0, 0.0, 0.0, 5.0, 5.0), {"index": (-8, 3, 3), "middle": (0, 3, 3),
                                              "ring": (6, 3, 3), "little": (12, 3, 3)})
GRASP_OPEN = _pose((25.0, 25.0, 0.0, 0.0, 0.0), {"index": (8, -5, 0), "middle": (2, -5, 0),
                                                  "ring": (-5, -5, 0), "little": (-10, -5, 0)})
# cylindrical power grasp (a bottle) with thumb opposition
GRASP = _pose((10.0, 45.0, 5.0, 25.0, 20.0), {"index": (-3, 35, 45), "middle": (0, 35, 45),
                                               "ring": (2, 35, 45), "little": (5, 35, 45)})


def _kf(times: list[float], values: list) -> Keyframes:
    return Keyframes(np.array(times, float), np.array(values, float))


def _still(period: float, value) -> Keyframes:
    return _kf([0.0, period], [value, value])


def _build() -> dict[str, MotionSpec]:
    z3 = [0.0, 0.0, 0.0]
    h = HOLD_S
    specs = {}
    t = [0.0, h, h + 1.2, h + 1.8, h + 2.8, h + 3.1, h + 3.8]
    specs["flex_ext"] = MotionSpec(
        "flex_ext", t[-1], _kf(t, [CAL, CAL, FIST, FIST, OPEN, OPEN, CAL]),
        _still(t[-1], z3), _still(t[-1], z3),
        description="finger flexion into a fist (thumb over the fingers), then extension past neutral")
    t = [0.0, h, h + 1.0, h + 1.5, h + 2.5, h + 2.9, h + 3.7, h + 4.0]
    specs["abd_add"] = MotionSpec(
        "abd_add", t[-1], _kf(t, [CAL, CAL, SPREAD, SPREAD, ADDUCT, ADDUCT, CAL, CAL]),
        _still(t[-1], z3), _still(t[-1], z3),
        description="finger and thumb abduction (spread), then adduction (together)")
    # wrist: flexion/extension, radial/ulnar deviation, pronation/supination (aa, fe, ps) deg
    t = [0.0, h, h + 1.0, h + 2.0, h + 2.8, h + 3.5, h + 4.3, h + 5.0, h + 5.9, h + 6.9, h + 7.8, h + 8.3]
    e = [z3, z3, [0, 45, 0], [0, -40, 0], z3, [15, 0, 0], [-25, 0, 0], z3, [0, 0, 50], [0, 0, -50], z3, z3]
    specs["wrist"] = MotionSpec(
        "wrist", t[-1], _still(t[-1], CAL), _kf(t, e), _still(t[-1], z3),
        description="wrist flexion/extension, radial/ulnar deviation, pronation/supination")
    specs["grasp"] = grasp_motion(GRASP)
    assert tuple(specs) == MOTION_NAMES
    specs.update(_build_extra())
    return specs


def grasp_motion(grasp_deg: np.ndarray) -> MotionSpec:
    """Reach and grasp closing into ``grasp_deg (17,)``: reach forward while opening the hand, close around
    the object, hold, release, return."""
    z3 = [0.0, 0.0, 0.0]
    h = HOLD_S
    tt = [0.0, h, h + 0.8, h + 1.6, h + 2.3, h + 3.3, h + 3.9, h + 5.1, h + 5.6]
    th = [CAL, CAL, GRASP_OPEN, GRASP_OPEN, grasp_deg, grasp_deg, GRASP_OPEN, CAL, CAL]
    ta = [0.0, h, h + 1.6, h + 3.9, h + 5.4, h + 5.6]
    arm = [z3, z3, [130.0, 0.0, 12.0], [130.0, 0.0, 12.0], z3, z3]
    te = [0.0, h, h + 0.8, h + 1.6, h + 2.3, h + 3.9, h + 5.1, h + 5.6]
    e = [z3, z3, [0, -12, 0], [0, -5, 0], z3, z3, [0, -8, 0], z3]
    return MotionSpec(
        "grasp", tt[-1], _kf(tt, th), _kf(te, e), _kf(ta, arm),
        lift=((h, h + 1.6, (0.0, 0.0, 25.0)), (h + 3.9, h + 5.4, (0.0, 0.0, 25.0))),
        grasp_s=h + 2.8,
        description="reach forward opening the hand, cylindrical grasp with thumb opposition, release, return")


def grasp_pose_deg(object_diameter_mm: float) -> np.ndarray:
    """The power grasp :data:`GRASP` with the long fingers wrapped round a cylinder of ``object_diameter_mm``
    (typical hand, scale 1).

    The markers of a wrapping finger lie on a circle of radius ``ρ = D/2 + 2 r + lift`` (r the middle
    phalanx's skin radius); a link of length L is then a chord of central angle ``φ = 2 asin(L / 2ρ)``.
    With the palm tangent at the MCP: MCP flexion ``φ₁/2``, PIP flexion ``(φ₁ + φ₂)/2`` (clipped to
    :data:`~handtrack.model.kinematics.JOINT_LIMITS_DEG`). The thumb keeps GRASP's opposition.
    """
    from handtrack.model.kinematics import TYPICAL_LINK_LENGTHS_MM
    from handtrack.synth.scene import FINGER_RADII_MM, MARKER_LIFT_MM

    pose = GRASP.copy()
    for i, f in enumerate(("index", "middle", "ring", "little"), start=1):
        rho = object_diameter_mm / 2.0 + 2.0 * FINGER_RADII_MM[i, 1] + MARKER_LIFT_MM
        phi = 2.0 * np.rad2deg(np.arcsin(np.minimum(1.0, TYPICAL_LINK_LENGTHS_MM[i, :2] / (2.0 * rho))))
        for name, value in ((f"{f}_mcp_flex", phi[0] / 2.0), (f"{f}_pip_flex", (phi[0] + phi[1]) / 2.0)):
            j = JOINT_INDEX[name]
            pose[j] = np.clip(value, *JOINT_LIMITS_DEG[j])
    return pose


def _build_extra() -> dict[str, MotionSpec]:
    """The motions beyond MOTION_NAMES: opposition and tapping."""
    z3 = [0.0, 0.0, 0.0]
    h = HOLD_S
    specs = {}
    # opposition: thumb tip to each fingertip in turn (index, middle, ring, little), the finger flexing
    # to meet it; 0.7 s to each contact, 0.3 s held, back to a half-open hand between contacts
    t, th = [0.0, h], [CAL, CAL]
    for pose in OPPOSE:
        t += [t[-1] + 0.7, t[-1] + 1.0, t[-1] + 1.5]
        th += [pose, pose, HALF_OPEN]
    t += [t[-1] + 0.6]
    th += [CAL]
    lift = [z3, z3, [0.0, 0.0, 15.0], [0.0, 0.0, 15.0], z3]
    ta = [0.0, h, h + 0.6, t[-2], t[-1]]
    specs["opposition"] = MotionSpec(
        "opposition", t[-1], _kf(t, th), _kf(ta, [z3, z3, [0, -8, 0], [0, -8, 0], z3]), _kf(ta, lift),
        description="thumb opposition to each fingertip in turn (index, middle, ring, little)")
    # tapping: fast individual finger flexions (down 0.12 s, up 0.12 s), index → little, twice; the
    # neighbours follow a quarter of the way (tendon coupling); the hand is held a little above the table
    t, th = [0.0, h, h + 0.5], [CAL, CAL, TAP_READY]
    for _ in range(2):
        for f in ("index", "middle", "ring", "little"):
            t += [t[-1] + 0.12, t[-1] + 0.24, t[-1] + 0.36]
            th += [_tap(f), TAP_READY, TAP_READY]
    t += [t[-1] + 0.5]
    th += [CAL]
    ta = [0.0, h, h + 0.5, t[-2], t[-1]]
    specs["tapping"] = MotionSpec(
        "tapping", t[-1], _kf(t, th), _kf(ta, [z3, z3, [0, -10, 0], [0, -10, 0], z3]),
        _kf(ta, [z3, z3, [0.0, 0.0, 18.0], [0.0, 0.0, 18.0], z3]),
        description="fast individual finger flexions (tapping), index to little, twice")
    specs.update(_build_flexion())
    return specs


def _build_flexion() -> dict[str, MotionSpec]:
    """The full fist and the isolated flexion of one finger at a time (hand still on the table)."""
    z3 = [0.0, 0.0, 0.0]
    h = HOLD_S
    specs = {}
    # full fist: 1.2 s to close completely (thumb over the fingers), 1.0 s held, 1.2 s to open, 0.3 s still
    t = [0.0, h, h + 1.2, h + 2.2, h + 3.4, h + 3.7]
    specs["fist"] = MotionSpec(
        "fist", t[-1], _kf(t, [CAL, CAL, FULL_FIST, FULL_FIST, CAL, CAL]), _still(t[-1], z3), _still(t[-1], z3),
        description="a fist that closes completely (MCP 88, PIP 106 deg, thumb over the fingers), held, opened")
    # isolated flexion: each finger in turn (index, middle, ring, little, then the thumb across the palm)
    # flexes fully in 0.6 s, holds 0.3 s, extends in 0.6 s; the others stay in the calibration posture
    t, th = [0.0, h], [CAL, CAL]
    for finger in ("index", "middle", "ring", "little", "thumb"):
        pose = _single_flexion(finger)
        t += [t[-1] + 0.6, t[-1] + 0.9, t[-1] + 1.5, t[-1] + 1.7]
        th += [pose, pose, CAL, CAL]
    specs["finger_flex"] = MotionSpec(
        "finger_flex", t[-1], _kf(t, th), _still(t[-1], z3), _still(t[-1], z3),
        description="isolated full flexion of one finger at a time (index to little, then the thumb)")
    return specs


HALF_OPEN = _pose((0.0, 20.0, 0.0, 10.0, 10.0), {"index": (0, 15, 15), "middle": (0, 15, 15),
                                                  "ring": (2, 15, 15), "little": (4, 15, 15)})
# thumb-to-fingertip contact poses (solved offline by least squares on the typical hand: nail markers
# ~14 mm apart, thumb palm-side; ring and little are as close as the thumb's limits allow)
OPPOSE = (
    _pose((-24.0, 34.0, -13.0, 12.0, 17.0), {"index": (6, 47, 42), "middle": (0, 15, 18),
                                              "ring": (2, 15, 18), "little": (4, 15, 18)}),
    _pose((-30.0, 45.0, -12.0, 16.0, 70.0), {"index": (0, 20, 20), "middle": (0, 80, 40),
                                              "ring": (2, 25, 25), "little": (4, 18, 18)}),
    _pose((-33.0, 52.0, -13.0, 35.0, 72.0), {"index": (0, 18, 18), "middle": (0, 30, 28),
                                              "ring": (5, 82, 48), "little": (4, 35, 30)}),
    _pose((-33.0, 58.0, -13.0, 48.0, 75.0), {"index": (0, 15, 15), "middle": (0, 20, 20),
                                              "ring": (3, 40, 35), "little": (10, 85, 50)}),
)
TAP_READY = _pose((-10.0, 10.0, 0.0, 10.0, 10.0), {"index": (-2, 10, 10), "middle": (0, 10, 10),
                                                    "ring": (2, 10, 10), "little": (5, 10, 10)})


# the full fist (MCP 85-90, PIP 100-110 deg; within JOINT_LIMITS_DEG: MCP <= 90, PIP <= 110), the thumb
# flexed over the middle phalanges of index and middle
FULL_FIST = _pose((-10.0, 40.0, 0.0, 55.0, 65.0), {"index": (-2, 88, 106), "middle": (0, 88, 106),
                                                    "ring": (2, 88, 106), "little": (5, 88, 106)})
# one finger fully flexed, alone: (mcp, pip) for a long finger, (tm_flex, mcp_flex, ip_flex) for the thumb
SINGLE_FINGER_FLEX_DEG = {"index": (85.0, 100.0), "middle": (85.0, 100.0), "ring": (85.0, 100.0),
                          "little": (85.0, 100.0), "thumb": (45.0, 55.0, 70.0)}


def _single_flexion(finger: str) -> np.ndarray:
    """CAL with ``finger`` alone flexed to :data:`SINGLE_FINGER_FLEX_DEG`."""
    p = CAL.copy()
    names = (("thumb_tm_flex", "thumb_mcp_flex", "thumb_ip_flex") if finger == "thumb"
             else (f"{finger}_mcp_flex", f"{finger}_pip_flex"))
    for name, value in zip(names, SINGLE_FINGER_FLEX_DEG[finger]):
        p[JOINT_INDEX[name]] = value
    return p


def _tap(finger: str) -> np.ndarray:
    """TAP_READY with ``finger`` flexed (MCP +45, PIP +35) and its neighbours a quarter of that."""
    order = ("index", "middle", "ring", "little")
    p = TAP_READY.copy()
    i = order.index(finger)
    for j, f in enumerate(order):
        w = 1.0 if j == i else (0.25 if abs(j - i) == 1 else 0.0)
        p[JOINT_INDEX[f"{f}_mcp_flex"]] += 45.0 * w
        p[JOINT_INDEX[f"{f}_pip_flex"]] += 35.0 * w
    return p


RANDOM_PERIOD_S = 30.0          # about this long before it returns to the calibration posture and repeats
MAX_RANDOM_SPEED_DEG_S = 300.0  # peak joint / wrist speed of the random motion at speed 1


@lru_cache(maxsize=32)
def random_motion(seed: int) -> MotionSpec:
    """Smooth random movement (``--motion random``), seeded: keyframes every 0.35–1.1 s (longer where
    needed to keep peak speeds ≤ 300 deg/s at speed 1), minimum jerk between them, every angle inside :data:`~handtrack.model.kinematics.JOINT_LIMITS_DEG` (3° margin).

    Physiological coupling: each long finger's flexion f ∈ [−0.15, 1] is a shared grip level plus
    a per-finger part, with middle–ring–little correlated (common flexor) and the index freer;
    MCP = f·80°·(1 ± 0.25), PIP = f·95°·(1 ± 0.25) (DIP follows as 2/3 PIP in the model);
    abduction spreads less the more a finger flexes; thumb opposition o ∈ [0, 1] drives tm_flex and
    tm_abd together, MCP/IP flexion follow grip. Wrist: fe ±35°, aa −20…+12°, ps ±40°; the hand
    rises 0–30 mm with grip so it does not press the fingers into the table. Starts (after the
    calibration hold) and ends in the calibration posture.
    """
    rng = np.random.default_rng([seed, 101])
    lim = JOINT_LIMITS_DEG + np.array([3.0, -3.0])
    n = 48                                           # free keyframes (the first ones that fit are used)
    grip = np.clip(rng.beta(1.2, 1.6, n) * 1.15 - 0.15, -0.15, 1.0)
    C = np.array([[1.0, 0.45, 0.35, 0.3], [0.45, 1.0, 0.75, 0.6], [0.35, 0.75, 1.0, 0.8],
                  [0.3, 0.6, 0.8, 1.0]])
    own = rng.multivariate_normal(np.zeros(4), C, n) * 0.3
    f = np.clip(grip[:, None] + own, -0.15, 1.0)                               # (n, 4)
    spread = rng.uniform(-0.4, 1.0, n)[:, None] * (1.0 - np.clip(f, 0.0, 1.0))
    opp = rng.uniform(0.0, 1.0, n)
    th = np.zeros((n, N_JOINTS))
    fingers = ("index", "middle", "ring", "little")
    spread_deg = np.array([15.0, 3.0, -10.0, -20.0])
    neutral_abd = np.array([CAL[JOINT_INDEX[f"{x}_mcp_abd"]] for x in fingers])
    for i, x in enumerate(fingers):
        th[:, JOINT_INDEX[f"{x}_mcp_abd"]] = neutral_abd[i] + spread[:, 0] * (spread_deg[i] - neutral_abd[i])
        th[:, JOINT_INDEX[f"{x}_mcp_flex"]] = f[:, i] * 80.0 * rng.uniform(0.75, 1.25, n)
        th[:, JOINT_INDEX[f"{x}_pip_flex"]] = np.maximum(f[:, i], 0.0) * 95.0 * rng.uniform(0.75, 1.25, n)
    th[:, 0] = -15.0 + opp * 45.0 + rng.normal(0, 6, n)                   # tm_abd
    th[:, 1] = opp * 50.0 + grip * 10.0 + rng.normal(0, 5, n)             # tm_flex
    th[:, 2] = rng.normal(0, 5, n)
    th[:, 3] = np.clip(grip, 0, 1) * 45.0 + rng.normal(5, 8, n)
    th[:, 4] = np.clip(grip, 0, 1) * 55.0 + rng.normal(5, 10, n)
    th = np.clip(th, lim[:, 0], lim[:, 1])
    euler = np.column_stack([rng.uniform(-20.0, 12.0, n), rng.uniform(-35.0, 35.0, n),
                             rng.uniform(-40.0, 40.0, n)]) * rng.uniform(0.3, 1.0, (n, 1))
    arm = np.column_stack([rng.uniform(-25.0, 40.0, n), rng.uniform(-25.0, 25.0, n),
                           8.0 + 22.0 * np.clip(grip, 0.0, 1.0)])
    z3 = np.zeros(3)
    # segment durations 0.35–1.1 s, stretched so no joint's peak speed (1.875 Δ/T) exceeds 300 deg/s
    poses = np.vstack([CAL, th, CAL])
    angles = np.hstack([poses, np.vstack([z3, euler, z3])])
    need = 1.875 * np.abs(np.diff(angles, axis=0)).max(axis=1) / MAX_RANDOM_SPEED_DEG_S
    dur = np.maximum(rng.uniform(0.35, 1.1, n + 1), need)
    t = HOLD_S + np.concatenate([[0.0], np.cumsum(dur[:-1])])        # times of CAL, th[0], ...
    m = max(1, int(np.searchsorted(t, RANDOM_PERIOD_S - 2.0)) - 1)    # keyframes th[:m] fit
    back = max(0.8, 1.875 * np.abs(angles[m] - angles[-1]).max() / MAX_RANDOM_SPEED_DEG_S)
    times = np.concatenate([[0.0], t[:m + 1], [t[m] + back]])
    return MotionSpec(
        "random", float(times[-1]),
        Keyframes(times, np.vstack([CAL, CAL, th[:m], CAL])),
        Keyframes(times, np.vstack([z3, z3, euler[:m], z3])),
        Keyframes(times, np.vstack([z3, z3, arm[:m], z3])),
        description="smooth random joint trajectories within the joint limits, physiologically coupled")


def motion_spec(name: str, seed: int = 0, object_diameter_mm: float = 0.0) -> MotionSpec:
    """The cycle of motion ``name`` (``random`` depends on ``seed``; the others do not). ``object_diameter_mm``
    > 0 closes ``grasp`` round a cylinder of that diameter (:func:`grasp_pose_deg`); 0 = :data:`GRASP`."""
    if name == "random":
        return random_motion(int(seed))
    if name == "grasp" and object_diameter_mm > 0.0:
        return _sized_grasp(float(object_diameter_mm))
    if name not in MOTIONS:
        raise KeyError(f"unknown motion {name!r}; known: {', '.join(ALL_MOTION_NAMES)}")
    return MOTIONS[name]


MOTIONS: dict[str, MotionSpec] = _build()


@lru_cache(maxsize=16)
def _sized_grasp(object_diameter_mm: float) -> MotionSpec:
    return grasp_motion(grasp_pose_deg(object_diameter_mm))


def default_seconds(name: str) -> float:
    """One cycle of the motion, rounded up to 0.5 s (``random``: 10 s)."""
    if name == "random":
        return 10.0
    return float(np.ceil(motion_spec(name).period_s * 2.0) / 2.0)


def sample_motion(name: str, t_s: np.ndarray, *, speed: float = 1.0, handedness: str = "right",
                  calibration_deg: np.ndarray | None = None, seed: int = 0,
                  object_diameter_mm: float = 0.0) -> MotionSample:
    """Evaluate motion ``name`` at clip times ``t_s (N,)``.

    Motion time is ``t`` during the first ``HOLD_S`` (the calibration hold lasts
    HOLD_S at any speed), then ``HOLD_S + speed (t − HOLD_S)``, modulo the period.

    ``calibration_deg`` (17,) replaces :data:`CALIBRATION_POSE_DEG` in every
    keyframe by adding the difference (right-hand signs; default: none). ``seed`` selects the
    ``random`` motion's trajectory, ``object_diameter_mm`` the grasped object's size (:func:`motion_spec`).
    """
    spec = motion_spec(name, seed, object_diameter_mm)
    t = np.asarray(t_s, float)
    # motion clock: the first HOLD_S of the clip is real time (calibration hold), then speed × time
    clock = np.where(t < HOLD_S, t, HOLD_S + (t - HOLD_S) * speed)
    tm = np.mod(clock, spec.period_s)
    # lags shift each joint's clock back (before the wrap, so cycles join smoothly); the hold absorbs them
    lag = JOINT_LAG_S[None, :] * min(1.0, speed)
    tj = np.mod(np.clip(clock[:, None] - lag, 0.0, None), spec.period_s)
    theta_deg = spec.theta.at(tj)
    if calibration_deg is not None:
        theta_deg = theta_deg + (np.asarray(calibration_deg, float) - CALIBRATION_POSE_DEG)
    euler_deg = spec.euler.at(tm)
    arm = spec.arm.at(tm)
    for t0, t1, height in spec.lift:
        tau = np.clip((tm - t0) / (t1 - t0), 0.0, 1.0)
        arm = arm + np.sin(np.pi * tau)[:, None] ** 2 * np.asarray(height)[None, :]
    if handedness == "left":
        theta_deg = mirror_angles(theta_deg)
        euler_deg = euler_deg * np.array([-1.0, 1.0, -1.0])
        arm = arm * np.array([1.0, -1.0, 1.0])
    return MotionSample(t, np.deg2rad(theta_deg), np.deg2rad(euler_deg), arm)


def wrist_translation_mm(euler_rad: np.ndarray, arm_mm: np.ndarray, centre_w0_mm: np.ndarray) -> np.ndarray:
    """Tracker-state translation ``T = a + c − R(euler) c`` (W0, mm): ``(N, 3), (N, 3), (3,)`` → ``(N, 3)``.

    Hand points move as ``p ↦ R p + T`` = rotation about the joint centre ``c``
    followed by the arm translation ``a``; T is the WRIST marker's displacement.
    """
    R = euler_zyx_to_matrix(np.asarray(euler_rad, float))
    c = np.asarray(centre_w0_mm, float)
    return np.asarray(arm_mm, float) + c - R @ c
