"""Identities of the range geometry and of SO(3) (companion.core.geometry)."""

from __future__ import annotations

import numpy as np

from companion.core import geometry as g


def _random_scene(rng: np.random.Generator, n: int = 200):
    p1 = rng.uniform(-20, 20, (n, 3))
    p2 = rng.uniform(-20, 20, (n, 3))
    s = rng.uniform(-20, 20, (n, 3))
    return p1, p2, s, np.linalg.norm(p1 - s, axis=1), np.linalg.norm(p2 - s, axis=1)


def test_varpi_is_q12_dot_drone2_relative_position() -> None:
    p1, p2, s, d1, d2 = _random_scene(np.random.default_rng(1))
    q12, q2 = p1 - p2, p2 - s
    np.testing.assert_allclose(g.varpi(d1, d2, q12), np.sum(q12 * q2, axis=1), rtol=1e-9, atol=1e-9)
    # and for drone 1: q12^T q_1 = varpi + |q12|^2
    np.testing.assert_allclose(
        np.sum(q12 * (p1 - s), axis=1), g.varpi(d1, d2, q12) + np.sum(q12 * q12, axis=1), atol=1e-8
    )


def test_circle_centre_is_the_targets_foot_on_the_baseline() -> None:
    p1, p2, s, d1, d2 = _random_scene(np.random.default_rng(2))
    centre, radius, foot = g.intersection_circle(p1, p2, d1, d2)
    base = (p2 - p1) / np.linalg.norm(p2 - p1, axis=1, keepdims=True)
    expected = p1 + np.sum((s - p1) * base, axis=1, keepdims=True) * base  # orthogonal projection
    np.testing.assert_allclose(centre, expected, atol=1e-8)
    np.testing.assert_allclose(radius, np.linalg.norm(s - centre, axis=1), atol=1e-6)
    np.testing.assert_allclose(foot, np.sum((s - p1) * base, axis=1), atol=1e-8)


def test_signed_foot_is_negative_behind_drone_1() -> None:
    p1, p2 = np.array([[0.0, 0.0, 0.0]]), np.array([[1.0, 0.0, 0.0]])
    s = np.array([[-3.0, 2.0, 0.0]])
    centre, _, foot = g.intersection_circle(
        p1, p2, np.linalg.norm(p1 - s, axis=1), np.linalg.norm(p2 - s, axis=1)
    )
    assert foot[0] < 0
    np.testing.assert_allclose(centre, [[-3.0, 0.0, 0.0]], atol=1e-12)


def test_shape_offset_phase_pi_is_minus_zeta_and_vertical_is_ned() -> None:
    k = np.arange(100.0)
    theta, psi = k * np.pi / 40, k * np.pi / 8
    plus = g.shape_offset_ned_m(3.0, theta, psi, 0.3, 0.0)
    minus = g.shape_offset_ned_m(3.0, theta, psi, 0.3, np.pi)
    np.testing.assert_allclose(minus, -plus, atol=1e-12)
    # paper zeta = r [sin, cos, g] with g up-positive -> NED down = -r g
    np.testing.assert_allclose(plus[:, 0], 3 * np.sin(theta))
    np.testing.assert_allclose(plus[:, 1], 3 * np.cos(theta))
    np.testing.assert_allclose(plus[:, 2], -3 * 0.3 * np.cos(psi))


def test_so3_log_inverts_exp_including_near_pi() -> None:
    rng = np.random.default_rng(3)
    axis = rng.normal(size=(300, 3))
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    angle = np.concatenate([rng.uniform(0, np.pi - 1e-3, 200), np.pi - rng.uniform(0, 1e-4, 100)])
    omega = axis * angle[:, None]
    back = g.so3_log(g.so3_exp(omega))
    np.testing.assert_allclose(g.so3_exp(back), g.so3_exp(omega), atol=1e-7)
    np.testing.assert_allclose(back[:200], omega[:200], atol=1e-7)
    assert np.allclose(g.so3_log(np.eye(3)[None]), 0.0)


def test_attitude_law_drives_rotation_to_identity_in_one_step() -> None:
    rot = g.rotation_from_euler_rad(np.array([0.1, -0.2]), np.array([0.05, 0.3]), np.array([1.0, -2.5]))
    rate = g.attitude_rate_command_rad_s(rot, 0.1)
    after = g.so3_exp(rate * 0.1) @ rot  # paper eq. (1): R+ = Exp(u_bar t) R
    np.testing.assert_allclose(after, np.broadcast_to(np.eye(3), after.shape), atol=1e-9)
    np.testing.assert_allclose(g.yaw_from_rotation_rad(rot), [1.0, -2.5], atol=1e-12)


def test_clamp_norm_only_shrinks_long_vectors() -> None:
    v = np.array([[3.0, 4.0, 0.0], [0.3, 0.4, 0.0]])
    np.testing.assert_allclose(g.clamp_norm(v, 1.0), [[0.6, 0.8, 0.0], [0.3, 0.4, 0.0]])
