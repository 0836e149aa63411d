"""Range geometry and rotations, vectorised over any leading batch axes (pure, no I/O).

Frame: the mission frame is NED (x north, y east, z DOWN). The paper's world frame is
(x, y, z up); we map paper x -> north, paper y -> east, paper z -> -down. Only the shape
vector's vertical term (`g(k)`, up-positive in the paper) needs converting, and it is
converted here, in :func:`shape_offset_ned_m`.

Sign conventions follow the project's paper notes (shared/docs/paper-notes.md): relative positions are
drone minus target,
``q_i = p_i - s``; the observation is ``varpi = q12^T q_2`` with ``q12 = p1 - p2``.
"""

from __future__ import annotations

import numpy as np

Array = np.ndarray

_EPS = 1e-12


try:  # the C function behind np.count_nonzero (numpy 2), without its two Python dispatch layers
    from numpy._core.multiarray import count_nonzero as _count_nonzero
except ImportError:  # pragma: no cover - another numpy layout: the public function, same result
    _count_nonzero = np.count_nonzero


def all_true(mask: Array) -> bool:
    """mask.all() for a boolean array in one C call (~0.1 us; ``ndarray.all`` runs through Python, ~0.7 us):
    the control step's fast-path tests."""
    return _count_nonzero(mask) == mask.size


def any_true(mask: Array) -> bool:
    """mask.any() for a boolean array in one C call (see :func:`all_true`)."""
    return _count_nonzero(mask) != 0


def sq_norm(vector: Array) -> Array:
    """|v|^2 over the last axis of (...,3) vectors (one gufunc call; cheap on tiny arrays)."""
    return np.vecdot(vector, vector)


def dot3(a: Array, b: Array) -> Array:
    """a . b over the last axis of (...,3) vectors."""
    return np.vecdot(a, b)


def varpi(range1_m: Array, range2_m: Array, q12_m: Array) -> Array:
    """Observation varpi = (d1^2 - d2^2 - |q12|^2)/2 = q12^T q_2 (paper eq. (4), notes item 2)."""
    return 0.5 * (range1_m * range1_m - range2_m * range2_m - sq_norm(q12_m))


def varpi_variance(range1_m: Array, range2_m: Array, sigma_m: float) -> Array:
    """var(varpi) ~ sigma^2 (d1^2 + d2^2) + sigma^4 / 2 for independent range noise (paper-notes)."""
    s2 = sigma_m * sigma_m
    return s2 * (range1_m * range1_m + range2_m * range2_m) + 0.5 * s2 * s2


def intersection_circle(
    p1_m: Array, p2_m: Array, range1_m: Array, range2_m: Array
) -> tuple[Array, Array, Array]:
    """Circle where the two range spheres meet (paper eqs. (2)-(3) with the signed foot, notes item 3).

    Returns ``(centre_m (...,3), radius_m (...), foot_m (...))``: ``foot_m`` is the signed distance
    from p1 towards p2 of the centre, ``a = (d1^2 - d2^2 + d12^2) / (2 d12)``. When the spheres do
    not meet the radius is 0 and the centre is still the foot on the baseline.
    """
    p21 = p2_m - p1_m
    d12 = np.sqrt(sq_norm(p21))
    d12_safe = np.maximum(d12, _EPS)
    d1_sq = range1_m * range1_m
    foot = (d1_sq - range2_m * range2_m + d12 * d12) / (2.0 * d12_safe)  # signed foot a
    centre = p1_m + (foot / d12_safe)[..., None] * p21  # c = p1 + (a / d12) p21
    radius = np.sqrt(np.maximum(d1_sq - foot * foot, 0.0))  # varsigma = sqrt(d1^2 - a^2)
    return centre, radius, foot


def clamp_norm(vector: Array, max_norm: Array | float) -> Array:
    """Scale each vector (last axis) down to at most ``max_norm`` (paper eq. (6c)'s saturation)."""
    norm = np.sqrt(sq_norm(vector))
    return vector * (max_norm / np.maximum(norm, max_norm))[..., None]


def shape_unit_ned(
    orbit_angle_rad: Array,
    vertical_angle_rad: Array,
    vertical_amplitude: float,
    phase_rad: Array | float,
) -> Array:
    """The shape vector zeta(1, nu, k) / r of unit radius in NED, advanced by a formation phase (eq. (1)).

    Paper: ``zeta = r [sin(nu k pi), cos(nu k pi), g(k)]`` with ``g(k) = a cos(k pi / 8)`` (up-positive).
    Here ``orbit_angle_rad = nu k pi`` and ``vertical_angle_rad = k pi / 8`` (rate-independent angles
    computed from time), and the phase is added to both: phase 0 gives +zeta (the paper's drone 2),
    phase pi gives exactly -zeta (drone 1). NED down = -up, hence the minus on the last component.
    Broadcasts: angles (...), phase (...) -> (..., 3).
    """
    theta = np.add(orbit_angle_rad, phase_rad)
    angles = np.empty((2, *theta.shape))
    angles[0] = theta
    np.add(vertical_angle_rad, phase_rad, out=angles[1])
    return shape_unit_from_angles_ned(angles, vertical_amplitude)


def shape_unit_from_angles_ned(angles_rad: Array, vertical_amplitude: float) -> Array:
    """:func:`shape_unit_ned` from its two angles already advanced by the phase, stacked (2, ...)
    [orbit angle + phase, vertical angle + phase] -> (..., 3) (eq. (1))."""
    cosines = np.cos(angles_rad)  # [cos(theta), cos(vertical angle)] in one call
    out = np.empty((*angles_rad.shape[1:], 3))
    np.sin(angles_rad[0], out=out[..., 0])
    out[..., 1] = cosines[0]
    np.multiply(cosines[1], -vertical_amplitude, out=out[..., 2])
    return out


def shape_offset_ned_m(
    radius_m: Array,
    orbit_angle_rad: Array,
    vertical_angle_rad: Array,
    vertical_amplitude: float,
    phase_rad: Array | float,
) -> Array:
    """zeta(r, nu, k) = r zeta(1, nu, k) (:func:`shape_unit_ned`); radius (...) broadcasts with the angles."""
    return np.asarray(radius_m, dtype=float)[..., None] * shape_unit_ned(
        orbit_angle_rad, vertical_angle_rad, vertical_amplitude, phase_rad
    )


def hat(omega: Array) -> Array:
    """Skew-symmetric matrix of a (...,3) vector."""
    x, y, z = omega[..., 0], omega[..., 1], omega[..., 2]
    zero = np.zeros_like(x)
    return np.stack(
        [np.stack([zero, -z, y], -1), np.stack([z, zero, -x], -1), np.stack([-y, x, zero], -1)], -2
    )


def so3_exp(omega: Array) -> Array:
    """Exp: rotation vector (...,3) -> rotation matrix (...,3,3) (Rodrigues)."""
    theta = np.sqrt(np.sum(omega * omega, axis=-1))
    k = hat(omega)
    small = theta < 1e-8
    t_safe = np.where(small, 1.0, theta)
    a = np.where(small, 1.0 - theta**2 / 6.0, np.sin(t_safe) / t_safe)
    b = np.where(small, 0.5 - theta**2 / 24.0, (1.0 - np.cos(t_safe)) / (t_safe * t_safe))
    eye = np.broadcast_to(np.eye(3), k.shape)
    return eye + a[..., None, None] * k + b[..., None, None] * (k @ k)


def so3_log(rotation: Array) -> Array:
    """Log: rotation matrix (...,3,3) -> rotation vector (...,3), valid for angles in [0, pi]."""
    trace = rotation[..., 0, 0] + rotation[..., 1, 1] + rotation[..., 2, 2]
    cos_theta = np.clip(0.5 * (trace - 1.0), -1.0, 1.0)
    theta = np.arccos(cos_theta)
    vee = np.stack(
        [
            rotation[..., 2, 1] - rotation[..., 1, 2],
            rotation[..., 0, 2] - rotation[..., 2, 0],
            rotation[..., 1, 0] - rotation[..., 0, 1],
        ],
        axis=-1,
    )
    sin_theta = np.sin(theta)
    small = theta < 1e-6
    scale = np.where(small, 0.5 + theta**2 / 12.0, theta / (2.0 * np.where(small, 1.0, sin_theta)))
    omega = scale[..., None] * vee
    # Near pi the antisymmetric part vanishes: recover the axis from the symmetric part.
    near_pi = theta > np.pi - 1e-3
    if np.any(near_pi):
        sym = 0.5 * (rotation + np.swapaxes(rotation, -1, -2)) - cos_theta[..., None, None] * np.eye(3)
        diag = np.stack([sym[..., 0, 0], sym[..., 1, 1], sym[..., 2, 2]], -1)
        col = np.argmax(diag, axis=-1)
        axis = np.take_along_axis(sym, col[..., None, None].repeat(3, -1), axis=-2)[..., 0, :]
        axis = axis / np.maximum(np.linalg.norm(axis, axis=-1, keepdims=True), _EPS)
        sign = np.where(np.sum(axis * vee, axis=-1, keepdims=True) < 0.0, -1.0, 1.0)
        omega = np.where(near_pi[..., None], sign * theta[..., None] * axis, omega)
    return omega


def rotation_from_euler_rad(roll: Array, pitch: Array, yaw: Array) -> Array:
    """Body-to-NED rotation from roll, pitch, yaw (ZYX convention, as PX4 reports)."""
    cr, sr, cp, sp, cy, sy = (
        np.cos(roll),
        np.sin(roll),
        np.cos(pitch),
        np.sin(pitch),
        np.cos(yaw),
        np.sin(yaw),
    )
    row0 = np.stack([cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr], -1)
    row1 = np.stack([sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr], -1)
    row2 = np.stack([-sp, cp * sr, cp * cr], -1)
    return np.stack([row0, row1, row2], -2)


def yaw_from_rotation_rad(rotation: Array) -> Array:
    """Yaw (rad, from north towards east) of a body-to-NED rotation."""
    return np.arctan2(rotation[..., 1, 0], rotation[..., 0, 0])


def attitude_rate_command_rad_s(rotation: Array, dt_s: float) -> Array:
    """The paper's attitude law u_bar = -Log(R_hat) / t (eq. (8)): drives R to I in one step."""
    return -so3_log(rotation) / dt_s
