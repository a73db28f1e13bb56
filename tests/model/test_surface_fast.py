"""The surface model's fast paths against straightforward references (docs/surface-model.md#evaluation-and-cost).

The fast paths: a finite-difference batch evaluates state 0's capsules and only the capsules the other
states change; ray–capsule intervals from matrix-product dot products with a bounding-sphere
pre-filter; rays near capsules from one matrix product. References: brute-force distances per state and
capsule, ray intervals by convex search along each ray (golden section for the ray's nearest point,
bisection for entry and exit: no quadratics), the per-state evaluation of a batch, the loop form of
the ray gate.
"""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings, strategies as st

from drivers.base import Intrinsics
from handtrack.model.geometry import HandGeometry, RigidTransform
from handtrack.model.kinematics import chain_frames, joint_limits_deg, synthetic_calibration_points
from handtrack.model.surface import (
    PRIMITIVE_CHAIN, HandCapsules, _changed_pairs, _frame_origins_axes, capsules_in_camera, fallback_sizes, free_space_mm,
    model_depth_mm, pixel_rays, ray_capsule_intervals, rays_near_capsules, surface_distance_mm,
)

GEOMETRY = HandGeometry.from_points_w0(synthetic_calibration_points())
SIZES = fallback_sizes(GEOMETRY)
K_CAM = Intrinsics.default_for(640, 480)
G_W0C = RigidTransform(np.diag([1.0, -1.0, -1.0]), np.array([0.0, 0.0, 600.0]))
JOINT_CHAIN = np.array([0] * 5 + [c for c in (1, 2, 3, 4) for _ in range(3)])
seeds = st.integers(0, 2**31 - 1)


def _fd_batch(rng: np.random.Generator, n_joints: int) -> tuple[HandCapsules, np.ndarray]:
    """Capsules of a random state and of ``n_joints`` copies each with one joint moved by 0.01 rad (a
    Gauss–Newton finite-difference batch); the moved joints."""
    lim = np.deg2rad(joint_limits_deg())
    theta = rng.uniform(lim[:, 0], lim[:, 1], 17)
    joints = rng.choice(17, n_joints, replace=False)
    Th = np.repeat(theta[None], n_joints + 1, axis=0)
    Th[np.arange(1, n_joints + 1), joints] += 0.01
    T, e = rng.uniform(-30, 30, 3), rng.uniform(-0.4, 0.4, 3)
    return capsules_in_camera(GEOMETRY, SIZES, G_W0C, Th, T, e), joints


def _state(caps: HandCapsules, k: int) -> HandCapsules:
    return HandCapsules(caps.a_mm[k:k + 1], caps.b_mm[k:k + 1], caps.radius_mm)


def _seg_dist(x: np.ndarray, a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Distance of points x to segments [a, b] (broadcast) and the segment parameter, one pair at a time
    in effect (no dot-product expansion)."""
    ab = b - a
    s = np.clip(np.sum((x - a) * ab, -1) / np.maximum(np.sum(ab * ab, -1), 1e-300), 0.0, 1.0)
    return np.linalg.norm(x - a - s[..., None] * ab, axis=-1), s


def _ref_distance(points: np.ndarray, caps: HandCapsules) -> tuple[np.ndarray, np.ndarray]:
    """(K, P, n) signed distances and segment parameters, brute force."""
    d, s = _seg_dist(points[None, :, None, :], caps.a_mm[:, None], caps.b_mm[:, None])
    return d - caps.radius_mm, s


def _ref_intervals(rays: np.ndarray, caps: HandCapsules, t_max: float = 3000.0
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(K, P, n) entry and exit depth of each ray in each capsule and the ray's least signed distance
    to it: f(t) = dist(t δ, [a, b]) − r is convex in t, so golden-section search finds its minimum t*
    and bisection the roots on [0, t*] and [t*, t_max] (capsules in front of the camera)."""
    d = rays[None, :, None, :]
    a, b, r = caps.a_mm[:, None], caps.b_mm[:, None], caps.radius_mm
    f = lambda t: _seg_dist(t[..., None] * d, a, b)[0] - r  # noqa: E731
    shape = (caps.a_mm.shape[0], len(rays), caps.a_mm.shape[1])
    lo, hi = np.zeros(shape), np.full(shape, t_max)
    g = (np.sqrt(5.0) - 1.0) / 2.0
    for _ in range(120):
        m1, m2 = hi - g * (hi - lo), lo + g * (hi - lo)
        left = f(m1) < f(m2)
        lo, hi = np.where(left, lo, m1), np.where(left, m2, hi)
    tm = 0.5 * (lo + hi)
    fmin = f(tm)

    def root(lo, hi, rising):
        for _ in range(80):
            mid = 0.5 * (lo + hi)
            outside = f(mid) > 0
            go_left = outside if rising else ~outside
            lo, hi = np.where(go_left, lo, mid), np.where(go_left, mid, hi)
        return 0.5 * (lo + hi)

    hit = fmin <= 0
    t_in = np.where(hit, root(np.zeros(shape), tm, rising=False), np.inf)
    t_out = np.where(hit, root(tm, np.full(shape, t_max), rising=True), -np.inf)
    return t_in, t_out, fmin


def _ray_near_loop(rays: np.ndarray, caps: HandCapsules, gate_mm: float) -> np.ndarray:
    """The loop form: the ray's point at the depth of each capsule's ends and centre within the gate."""
    a, b, r = caps.a_mm[0], caps.b_mm[0], caps.radius_mm
    near = np.zeros(len(rays), bool)
    for p in (a, b, 0.5 * (a + b)):
        pts = rays[:, None, :] * p[None, :, 2:3]
        near |= np.any(np.linalg.norm(pts - p[None], axis=2) - r[None] < gate_mm, axis=1)
    return near


def _pixels_on_hand(rng: np.random.Generator, caps: HandCapsules, n: int) -> np.ndarray:
    centres = 0.5 * (caps.a_mm[0] + caps.b_mm[0])
    uv = centres[:, :2] / centres[:, 2:] * K_CAM.fx + np.array([K_CAM.cx, K_CAM.cy])
    return uv[rng.integers(len(uv), size=n)] + rng.normal(0.0, 25.0, (n, 2))


@settings(max_examples=25, deadline=None)
@given(seeds, st.integers(1, 12))
def test_a_finite_difference_batch_changes_only_the_moved_chain(seed, n_joints):
    caps, joints = _fd_batch(np.random.default_rng(seed), n_joints)
    kk, nn = _changed_pairs(caps)
    for k, j in enumerate(joints, start=1):
        changed = set(nn[kk == k].tolist())
        assert changed <= set(np.flatnonzero(PRIMITIVE_CHAIN == JOINT_CHAIN[j]).tolist())


@settings(max_examples=25, deadline=None)
@given(seeds, st.integers(1, 12))
def test_batched_distances_equal_each_state_alone_and_the_brute_force(seed, n_joints):
    rng = np.random.default_rng(seed)
    caps, _ = _fd_batch(rng, n_joints)
    centres = 0.5 * (caps.a_mm[0] + caps.b_mm[0])
    pts = centres[rng.integers(len(centres), size=120)] + rng.normal(0.0, 15.0, (120, 3))
    fast = surface_distance_mm(pts, caps)
    sd_ref, s_ref = _ref_distance(pts, caps)
    np.testing.assert_allclose(fast.distance_mm, sd_ref.min(axis=2), atol=1e-9)
    gap = np.sort(sd_ref, axis=2)
    unique = gap[..., 1] - gap[..., 0] > 1e-6                  # not equidistant to two capsules
    assert np.array_equal(fast.primitive[unique], sd_ref.argmin(axis=2)[unique])
    pick = np.take_along_axis(s_ref, fast.primitive[..., None], axis=2)[..., 0]
    np.testing.assert_allclose(fast.s, pick, atol=1e-9)
    for k in range(len(caps.a_mm)):
        one = surface_distance_mm(pts, _state(caps, k))
        np.testing.assert_allclose(fast.distance_mm[k], one.distance_mm[0], atol=1e-9)
        np.testing.assert_allclose(fast.normal[k][unique[k]], one.normal[0][unique[k]], atol=1e-9)
    # per-state points (K, P, 3) take the full path: the same answers
    per_state = surface_distance_mm(np.broadcast_to(pts, (len(caps.a_mm),) + pts.shape), caps)
    np.testing.assert_allclose(per_state.distance_mm, fast.distance_mm, atol=1e-9)


@settings(max_examples=15, deadline=None)
@given(seeds, st.integers(1, 8))
def test_ray_intervals_match_a_convex_search_along_the_ray(seed, n_joints):
    rng = np.random.default_rng(seed)
    caps, _ = _fd_batch(rng, n_joints)
    rays = pixel_rays(_pixels_on_hand(rng, caps, 40), K_CAM)
    t_in, t_out = ray_capsule_intervals(rays, caps)
    r_in, r_out, fmin = _ref_intervals(rays, caps)
    clear = np.abs(fmin) > 1e-3                               # not grazing: hit or miss is well defined
    assert np.array_equal((t_in <= t_out)[clear], (fmin <= 0)[clear])
    hit = clear & (fmin < 0)
    np.testing.assert_allclose(t_in[hit], r_in[hit], atol=1e-6)
    np.testing.assert_allclose(t_out[hit], r_out[hit], atol=1e-6)


@settings(max_examples=25, deadline=None)
@given(seeds, st.integers(1, 12))
def test_batched_free_space_and_depth_equal_each_state_alone(seed, n_joints):
    rng = np.random.default_rng(seed)
    caps, _ = _fd_batch(rng, n_joints)
    uv = _pixels_on_hand(rng, caps, 150)
    z_model, _ = model_depth_mm(uv, K_CAM, _state(caps, 0))
    zs = np.where(rng.random(150) < 0.5, z_model[0] + rng.uniform(-20, 60, 150), rng.uniform(0, 900, 150))
    zs = np.where(np.isfinite(zs), zs, 800.0)
    zs[rng.random(150) < 0.1] = 0.0                               # no reading
    fs = free_space_mm(uv, zs, K_CAM, caps)
    z, hit = model_depth_mm(uv, K_CAM, caps)
    t_in, t_out = ray_capsule_intervals(pixel_rays(uv, K_CAM), caps)
    for k in range(len(caps.a_mm)):
        one = free_space_mm(uv, zs, K_CAM, _state(caps, k))
        np.testing.assert_allclose(fs.residual_mm[k], one.residual_mm[0], atol=1e-9)
        z1, _ = model_depth_mm(uv, K_CAM, _state(caps, k))
        np.testing.assert_allclose(z[k], z1[0], atol=1e-9)
        i1, o1 = ray_capsule_intervals(pixel_rays(uv, K_CAM), _state(caps, k))
        assert np.array_equal(np.isfinite(t_in[k]), np.isfinite(i1[0]))
        fin = np.isfinite(i1[0])
        np.testing.assert_allclose(t_in[k][fin], i1[0][fin], atol=1e-9)
        np.testing.assert_allclose(t_out[k][fin], o1[0][fin], atol=1e-9)
    assert np.all(fs.residual_mm >= 0) and np.all(fs.residual_mm[:, zs == 0] == 0)


@settings(max_examples=25, deadline=None)
@given(seeds, st.floats(0.5, 40.0))
def test_rays_near_capsules_equals_the_loop_form(seed, gate_mm):
    rng = np.random.default_rng(seed)
    caps, _ = _fd_batch(rng, 1)
    rays = pixel_rays(_pixels_on_hand(rng, caps, 300) + rng.normal(0, 40, (300, 2)), K_CAM)
    assert np.array_equal(rays_near_capsules(rays, caps, gate_mm), _ray_near_loop(rays, caps, gate_mm))


def test_a_point_equidistant_to_two_capsules_gets_that_distance_and_one_of_them():
    a = np.array([[[-20.0, 0.0, 500.0], [20.0, 0.0, 500.0]]])
    b = np.array([[[-20.0, 30.0, 500.0], [20.0, 30.0, 500.0]]])
    caps = HandCapsules(np.repeat(a, 3, 0), np.repeat(b, 3, 0), np.array([5.0, 5.0]))
    caps.a_mm[2, 1, 2] += 1.0                                     # a batch: state 2 moves capsule 1
    pts = np.array([[0.0, 10.0, 500.0], [0.0, 15.0, 490.0]])     # on the mirror plane x = 0
    out = surface_distance_mm(pts, caps)
    sd_ref, _ = _ref_distance(pts, caps)
    np.testing.assert_allclose(out.distance_mm, sd_ref.min(axis=2), atol=1e-9)
    np.testing.assert_allclose(out.distance_mm[0], [15.0, np.hypot(20.0, 10.0) - 5.0], atol=1e-9)
    assert set(out.primitive[:2].ravel().tolist()) <= {0, 1}
    np.testing.assert_allclose(np.linalg.norm(out.normal, axis=-1), 1.0, atol=1e-12)


def test_rays_that_miss_every_capsule_have_no_depth_and_no_free_space():
    caps, _ = _fd_batch(np.random.default_rng(3), 4)
    uv = np.array([[-5000.0, -5000.0], [9000.0, 100.0], [100.0, 9000.0]])   # rays far off to the side
    t_in, t_out = ray_capsule_intervals(pixel_rays(uv, K_CAM), caps)
    assert np.all(t_in > t_out)
    z, hit = model_depth_mm(uv, K_CAM, caps)
    assert np.all(np.isinf(z)) and np.all(hit == -1)
    fs = free_space_mm(uv, np.full(3, 900.0), K_CAM, caps)
    assert np.all(fs.residual_mm == 0) and np.all(fs.primitive == -1)


def test_degenerate_and_axis_parallel_capsules():
    # capsule 0 a sphere (a = b), capsule 1 along the optical axis through the principal point
    a = np.array([[[30.0, 0.0, 400.0], [0.0, 0.0, 500.0]]])
    b = np.array([[[30.0, 0.0, 400.0], [0.0, 0.0, 600.0]]])
    caps = HandCapsules(np.repeat(a, 2, 0), np.repeat(b, 2, 0), np.array([6.0, 8.0]))
    caps.b_mm[1, 1, 2] = 610.0                                    # state 1 lengthens capsule 1
    rays = np.array([[0.0, 0.0, 1.0], [30.0 / 400.0, 0.0, 1.0], [0.5, 0.5, 1.0]])
    t_in, t_out = ray_capsule_intervals(rays, caps)
    np.testing.assert_allclose(t_in[:, 0, 1], [492.0, 492.0], atol=1e-9)
    np.testing.assert_allclose(t_out[:, 0, 1], [608.0, 618.0], atol=1e-9)
    # the ray through the sphere's centre: entry and exit at ‖c‖ ∓ r along it (t is depth Z)
    c = np.linalg.norm(a[0, 0])
    np.testing.assert_allclose([t_in[0, 1, 0], t_out[0, 1, 0]], (np.array([c - 6.0, c + 6.0])) * 400.0 / c,
                               atol=1e-9)
    assert np.all(t_in[:, 2] > t_out[:, 2])                       # the third ray misses both
    pts = np.array([[30.0, 0.0, 390.0], [0.0, 3.0, 550.0], [0.0, 0.0, 500.0]])
    out = surface_distance_mm(pts, caps)
    sd_ref, _ = _ref_distance(pts, caps)
    np.testing.assert_allclose(out.distance_mm, sd_ref.min(axis=2), atol=1e-9)
    np.testing.assert_allclose(out.distance_mm[0], [4.0, -5.0, -8.0], atol=1e-9)
    np.testing.assert_allclose(out.normal[0, 0], [0.0, 0.0, -1.0], atol=1e-12)


@settings(max_examples=25, deadline=None)
@given(seeds, st.integers(1, 6))
def test_frame_origins_and_axes_are_those_of_chain_frames(seed, K):
    rng = np.random.default_rng(seed)
    lim = np.deg2rad(joint_limits_deg())
    theta = rng.uniform(lim[:, 0] - 0.3, lim[:, 1] + 0.3, (K, 17))
    R, p = chain_frames(GEOMETRY, theta)                               # (K, 5, 6, 3, 3), (K, 5, 6, 3)
    origins, axes = _frame_origins_axes(GEOMETRY, theta)              # (K, 6 · 5, 3) frame-major
    np.testing.assert_allclose(origins, p.transpose(0, 2, 1, 3).reshape(K, 30, 3), atol=1e-9)
    np.testing.assert_allclose(axes, R[..., :, 2].transpose(0, 2, 1, 3).reshape(K, 30, 3), atol=1e-12)


def test_capsules_of_a_batch_are_those_of_each_state_alone():
    rng = np.random.default_rng(7)
    lim = np.deg2rad(joint_limits_deg())
    theta = rng.uniform(lim[:, 0], lim[:, 1], (5, 17))
    T, e = rng.uniform(-30, 30, (5, 3)), rng.uniform(-0.4, 0.4, (5, 3))
    caps = capsules_in_camera(GEOMETRY, SIZES, G_W0C, theta, T, e)
    for k in range(5):
        one = capsules_in_camera(GEOMETRY, SIZES, G_W0C, theta[k], T[k], e[k])
        np.testing.assert_allclose(caps.a_mm[k], one.a_mm[0], atol=1e-9)
        np.testing.assert_allclose(caps.b_mm[k], one.b_mm[0], atol=1e-9)


@settings(max_examples=15, deadline=None)
@given(seeds)
def test_batches_that_change_two_chains_or_the_palm_equal_each_state_alone(seed):
    rng = np.random.default_rng(seed)
    caps, _ = _fd_batch(rng, 6)
    a, b = caps.a_mm.copy(), caps.b_mm.copy()
    a[1, 3:6] += rng.normal(0, 2, (3, 3))        # state 1: a second chain (index) moves as well
    b[2, 17] += rng.normal(0, 2, 3)              # state 2: a palm capsule moves
    caps = HandCapsules(a, b, caps.radius_mm)
    pts = 0.5 * (a[0] + b[0])[rng.integers(23, size=100)] + rng.normal(0, 15, (100, 3))
    uv = _pixels_on_hand(rng, caps, 100)
    zs = rng.uniform(300, 900, 100)
    dist, fs, (z, hit) = (surface_distance_mm(pts, caps), free_space_mm(uv, zs, K_CAM, caps),
                          model_depth_mm(uv, K_CAM, caps))
    for k in range(len(a)):
        one = _state(caps, k)
        np.testing.assert_allclose(dist.distance_mm[k], surface_distance_mm(pts, one).distance_mm[0], atol=1e-9)
        np.testing.assert_allclose(fs.residual_mm[k], free_space_mm(uv, zs, K_CAM, one).residual_mm[0], atol=1e-9)
        np.testing.assert_allclose(z[k], model_depth_mm(uv, K_CAM, one)[0][0], atol=1e-9)
