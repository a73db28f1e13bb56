"""Rotations: Euler ZYX of docs/conventions.md#wrist-pose, SO(3) exp/log, angle wrapping."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from handtrack.model.rotations import (
    euler_zyx_to_matrix, hat, matrix_to_euler_zyx, rot_x, rot_y, rot_z, so3_exp, so3_log, vee,
    wrap_angle,
)

angle = st.floats(-np.pi, np.pi, allow_nan=False)
fe_angle = st.floats(-np.pi / 2, np.pi / 2, allow_nan=False)
vec3 = st.tuples(st.floats(-4.0, 4.0), st.floats(-4.0, 4.0), st.floats(-4.0, 4.0)).map(np.array)


def random_rotations(n: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    q = rng.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    w, x, y, z = q.T
    return np.stack([
        1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w),
        2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w),
        2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], axis=-1).reshape(n, 3, 3)


def test_elementary_rotations_golden():
    a = np.deg2rad(90.0)
    np.testing.assert_allclose(rot_z(a) @ [1.0, 0, 0], [0, 1, 0], atol=1e-15)
    np.testing.assert_allclose(rot_y(a) @ [0, 0, 1.0], [1, 0, 0], atol=1e-15)
    np.testing.assert_allclose(rot_x(a) @ [0, 1.0, 0], [0, 0, 1], atol=1e-15)


def test_euler_is_rz_ry_rx_golden():
    e = np.deg2rad([30.0, -20.0, 75.0])
    expected = rot_z(e[0]) @ rot_y(e[1]) @ rot_x(e[2])
    np.testing.assert_allclose(euler_zyx_to_matrix(e), expected, atol=1e-15)
    # A pure flexion of 90° about Y sends the wrist frame's X (distal) to −Z (palmar).
    np.testing.assert_allclose(euler_zyx_to_matrix(np.deg2rad([0, 90, 0])) @ [1, 0, 0], [0, 0, -1], atol=1e-15)


@settings(deadline=None, max_examples=200)
@given(aa=angle, fe=st.floats(-np.pi / 2 + 1e-3, np.pi / 2 - 1e-3), ps=angle)
def test_euler_round_trip_angles(aa, fe, ps):
    e = np.array([aa, fe, ps])
    back = matrix_to_euler_zyx(euler_zyx_to_matrix(e))
    np.testing.assert_allclose(wrap_angle(back - e), 0.0, atol=1e-8)
    assert -np.pi < back[0] <= np.pi and -np.pi < back[2] <= np.pi and -np.pi / 2 <= back[1] <= np.pi / 2


@settings(deadline=None, max_examples=200)
@given(aa=angle, fe=st.sampled_from([np.pi / 2, -np.pi / 2, np.pi / 2 - 1e-9, -np.pi / 2 + 1e-12,
                                      np.pi / 2 - 1e-5]) | fe_angle, ps=angle)
def test_euler_round_trip_matrix_including_gimbal_lock(aa, fe, ps):
    R = euler_zyx_to_matrix(np.array([aa, fe, ps]))
    e = matrix_to_euler_zyx(R)
    np.testing.assert_allclose(euler_zyx_to_matrix(e), R, atol=1e-9)
    assert -np.pi / 2 <= e[1] <= np.pi / 2


def test_euler_batched_matches_single():
    R = random_rotations(50)
    e = matrix_to_euler_zyx(R)
    assert e.shape == (50, 3)
    np.testing.assert_allclose(euler_zyx_to_matrix(e), R, atol=1e-12)
    np.testing.assert_allclose(np.stack([matrix_to_euler_zyx(r) for r in R]), e, atol=0)
    assert euler_zyx_to_matrix(e.reshape(5, 10, 3)).shape == (5, 10, 3, 3)


@settings(deadline=None, max_examples=200)
@given(w=vec3)
def test_so3_exp_is_a_rotation_and_log_inverts(w):
    R = so3_exp(w)
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) == pytest.approx(1.0, abs=1e-12)
    back = so3_log(R)
    np.testing.assert_allclose(so3_exp(back), R, atol=1e-9)
    assert np.linalg.norm(back) <= np.pi + 1e-12
    theta = np.linalg.norm(w)
    if theta < np.pi - 1e-3:
        np.testing.assert_allclose(back, w, atol=1e-9)


def test_so3_exp_golden_and_small_angle():
    np.testing.assert_allclose(so3_exp(np.array([0, 0, np.pi / 2])), rot_z(np.pi / 2), atol=1e-15)
    w = np.array([1e-9, -2e-9, 3e-9])
    np.testing.assert_allclose(so3_exp(w), np.eye(3) + hat(w), atol=1e-17)
    np.testing.assert_allclose(so3_log(np.eye(3)), 0.0, atol=0)
    np.testing.assert_allclose(vee(hat(np.array([1.0, 2.0, 3.0]))), [1, 2, 3])


@pytest.mark.parametrize("axis", [[1, 0, 0], [0, 1, 0], [0, 0, 1], [1, 1, 0], [1, -2, 3]])
def test_so3_log_at_pi(axis):
    n = np.asarray(axis, float) / np.linalg.norm(axis)
    for theta in (np.pi, np.pi - 1e-7, np.pi - 1e-3):
        R = so3_exp(theta * n)
        w = so3_log(R)
        np.testing.assert_allclose(so3_exp(w), R, atol=1e-9)
        assert np.linalg.norm(w) == pytest.approx(theta, abs=1e-7)


def test_so3_batched():
    R = random_rotations(100, seed=3)
    w = so3_log(R)
    assert w.shape == (100, 3)
    np.testing.assert_allclose(so3_exp(w), R, atol=1e-9)


@settings(deadline=None, max_examples=200)
@given(a=st.floats(-100.0, 100.0))
def test_wrap_angle_range_and_equivalence(a):
    w = wrap_angle(a)
    assert -np.pi < w <= np.pi
    assert np.cos(w) == pytest.approx(np.cos(a), abs=1e-9) and np.sin(w) == pytest.approx(np.sin(a), abs=1e-9)


def test_wrap_angle_golden():
    np.testing.assert_allclose(wrap_angle(np.array([np.pi, -np.pi, 3 * np.pi, 0.5, -0.5, 2 * np.pi])),
                               [np.pi, np.pi, np.pi, 0.5, -0.5, 0.0], atol=1e-12)


@settings(deadline=None, max_examples=300)
@given(a=st.one_of(st.floats(-3.5, 3.5), st.sampled_from([0.0, -0.0, 2.999999, -3.0, 3.0, np.pi, -np.pi])))
def test_wrap_angle_fast_path_equals_the_formula_bit_for_bit(a):
    """|a| < 3 takes a shortcut; it must return exactly what the closed formula gives (−0 → +0 included)."""
    x = np.array([a, a + 1e-3, -a])
    w = x - 2.0 * np.pi * np.ceil((x - np.pi) / (2.0 * np.pi))
    w = np.minimum(np.where(w <= -np.pi, w + 2.0 * np.pi, w), np.pi)
    got = wrap_angle(x)
    np.testing.assert_array_equal(got, w)
    assert np.array_equal(np.signbit(got), np.signbit(w))
    assert type(wrap_angle(a)) is type(np.minimum(np.float64(a), np.pi))
