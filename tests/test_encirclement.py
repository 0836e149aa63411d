"""The AS law's convergence and the r3 radius law (companion.core.encirclement)."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.core.encirclement import (
    OrbitParams,
    as_velocity_ned_m_s,
    guardian_offsets_ned_m,
    guardian_unit_offsets_ned_m,
    r3_decrement_m,
    r3_next_m,
)
from companion.core.geometry import shape_unit_ned

DT = 0.1


def _law(orbit, p, centre, radius, k, displacement, braking_accel_m_s2=0.0):
    """The AS law's command at step k for guardians at p (1,2,3) around centre (1,3), radius (1,2)."""
    unit_now, unit_next = guardian_unit_offsets_ned_m(orbit, (k * DT, (k + 1) * DT))
    r = np.repeat(np.asarray(radius, float)[..., None], 3, axis=-1)
    centre = np.asarray(centre, float)
    step = np.asarray(displacement, float)
    units = (unit_now, unit_next)
    return as_velocity_ned_m_s(p, centre, step, r, r, *units, orbit.alpha, DT, braking_accel_m_s2, 0.0)


def test_as_law_error_shrinks_by_alpha_each_step_for_a_static_target() -> None:
    for alpha in (0.5, -0.3, 0.9):
        orbit = OrbitParams(alpha, math.pi / 4, math.pi / 0.8, 0.3, math.pi)
        centre = np.array([[3.0, -2.0, -5.0]])
        p = np.array([[[10.0, 4.0, -1.0], [-7.0, 2.0, -9.0]]])
        radius = np.array([[3.0, 3.0]])
        errors = []
        for k in range(30):
            o_now = guardian_offsets_ned_m(orbit, radius, k * DT)
            errors.append(np.linalg.norm(p - centre[:, None] - o_now, axis=-1)[0])
            u, relative, o_next = _law(orbit, p, centre, radius, k, np.zeros((1, 3)))
            np.testing.assert_array_equal(relative, p - centre[:, None])
            o_next_expected = guardian_offsets_ned_m(orbit, radius, (k + 1) * DT)
            np.testing.assert_allclose(o_next, o_next_expected, atol=1e-15)
            p = p + DT * u  # paper eq. (1) with R = I
        errors = np.array(errors)
        ratios = errors[1:12] / errors[:11]
        np.testing.assert_allclose(ratios, abs(alpha), rtol=1e-6)


def test_guardians_are_diametrically_opposite_at_the_default_phase() -> None:
    orbit = OrbitParams(0.0, 0.3, 2.0, 0.3, math.pi)
    o = guardian_offsets_ned_m(orbit, np.array([[2.0, 2.0], [5.0, 5.0]]), 1.7)
    np.testing.assert_allclose(o[:, 0], -o[:, 1], atol=1e-12)
    quarter = OrbitParams(0.0, 0.3, 2.0, 0.0, math.pi / 2)
    o = guardian_offsets_ned_m(quarter, np.array([[2.0, 2.0]]), 1.7)
    assert abs(np.dot(o[0, 0], o[0, 1])) < 1e-12  # 90 degrees apart on a flat orbit


def test_moving_centre_is_tracked_exactly_with_its_displacement_fed_forward() -> None:
    orbit = OrbitParams(-0.001, math.pi / 4, math.pi / 0.8, 0.3, math.pi)
    step = np.array([[0.05, -0.02, 0.01]])
    centre = np.zeros((1, 3))
    p = np.array([[[1.0, 1.0, 1.0], [-1.0, 2.0, 0.0]]])
    for k in range(20):
        u, _, _ = _law(orbit, p, centre, np.array([[3.0, 3.0]]), k, step)
        p, centre = p + DT * u, centre + step
    err = p - centre[:, None] - guardian_offsets_ned_m(orbit, np.array([[3.0, 3.0]]), 20 * DT)
    assert np.max(np.abs(err)) < 1e-9


def test_r3_law_takes_r2_to_r_bar_as_target_goes_from_z2_to_z1() -> None:
    r2, r_bar, z1, z2 = 3.0, 0.1, 4.0, 12.0
    speed_step = 0.1  # |v_hat| in m/step at the entry into Omega3; iota = 0
    dec = r3_decrement_m(r2, r_bar, z1, z2, np.array([speed_step]), 0.0)
    distance, r3, steps = z2, np.array([r2]), 0
    radii = [float(r3[0])]
    while distance > z1 + 1e-9:
        r3 = r3_next_m(r3, dec, r_bar)
        distance -= speed_step
        steps += 1
        radii.append(float(r3[0]))
    assert steps == 80
    assert abs(radii[-1] - r_bar) < 1e-9
    assert all(r > r_bar + 1e-9 for r in radii[:-1])
    assert np.all(np.diff(radii) < 0)
    # iota > 0 reaches r_bar earlier (a margin), and the radius never goes below r_bar
    dec_iota = r3_decrement_m(r2, r_bar, z1, z2, np.array([speed_step]), 0.03)
    r = np.array([r2])
    for _ in range(80):
        r = r3_next_m(r, dec_iota, r_bar)
    assert r[0] == r_bar


@settings(max_examples=200, deadline=None)
@given(
    error=st.tuples(*[st.floats(-6.0, 6.0, allow_nan=False)] * 3),
    feed_forward=st.tuples(*[st.floats(-3.0, 3.0, allow_nan=False)] * 3),
)
def test_the_braking_cap_holds_the_feedback_at_the_stopping_speed(error, feed_forward) -> None:
    # control.braking_aware: |feedback| = min(|gain| |e|, sqrt(2 a |e|)); the law's own value untouched
    # (the very same numbers) wherever |e| < 2 a / gain^2, where the cap cannot act.
    alpha, dt_s, accel_m_s2 = 0.9, 0.05, 3.0
    gain = (alpha - 1.0) / dt_s
    offset_now = np.array([[[1.0, 2.0, -3.0], [-1.0, -2.0, 3.0]]])
    e = np.array([[error, error]], float)
    ff = np.array([[feed_forward, feed_forward]], float)
    # centre 0, radius 1, o(k+1) = o(k) + ff t: the law is gain e + ff (the feed-forward ff)
    args = (offset_now + e, np.zeros((1, 3)), np.zeros((1, 3)), np.ones((1, 2, 3)), np.ones((1, 2, 3)))
    units = (offset_now, offset_now + ff * dt_s)
    law, _, _ = as_velocity_ned_m_s(*args, *units, alpha, dt_s, 0.0, 0.0)
    np.testing.assert_allclose(law, ff + gain * e, atol=1e-9)
    capped, _, _ = as_velocity_ned_m_s(*args, *units, alpha, dt_s, accel_m_s2, 0.0)
    e_norm = float(np.linalg.norm(error))
    expected = min(abs(gain) * e_norm, np.sqrt(2.0 * accel_m_s2 * e_norm))
    np.testing.assert_allclose(np.linalg.norm(capped - law + gain * e, axis=-1), expected, atol=1e-9)
    if e_norm < 2.0 * accel_m_s2 / gain**2 * (1.0 - 1e-6):
        np.testing.assert_array_equal(capped, law)


@settings(max_examples=300, deadline=None)
@given(
    step=st.integers(0, 10**7),
    rate_hz=st.sampled_from([10.0, 20.0, 50.0]),
    orbit_period_s=st.floats(2.0, 120.0),
    vertical_period_s=st.floats(1.0, 60.0),
    amplitude=st.floats(0.0, 1.0),
    phase_rad=st.sampled_from([math.pi, 0.0, math.pi / 2, -2.0]),
)
def test_the_unit_offsets_from_floats_are_numpys_shape_vectors_bit_for_bit(
    step, rate_hz, orbit_period_s, vertical_period_s, amplitude, phase_rad
) -> None:
    # The control step's per-tick shape vectors (math.sin/cos on Python floats) against the batched numpy
    # form of eq. (1) (geometry.shape_unit_ned on arrays of angles and phases): the very same numbers.
    rates = (2.0 * math.pi / orbit_period_s, 2.0 * math.pi / vertical_period_s)
    orbit = OrbitParams(0.9, *rates, amplitude, phase_rad)
    dt = 1.0 / rate_hz
    t_now = step * dt
    times = np.array([t_now, t_now + dt])[:, None]
    phases = np.array([phase_rad, 0.0])
    expected = shape_unit_ned(rates[0] * times, rates[1] * times, amplitude, phases)
    got = guardian_unit_offsets_ned_m(orbit, (t_now, t_now + dt))
    assert got.shape == (2, 1, 2, 3) and got.dtype == np.float64
    np.testing.assert_array_equal(got[:, 0], expected)
    assert np.array_equal(np.signbit(got[:, 0]), np.signbit(expected))


def test_the_uncertainty_phase_goes_from_the_fixed_phase_to_the_minimum_with_the_across_sigma() -> None:
    from companion.core.encirclement import separation_phase_floor_rad, uncertainty_phase_rad

    guardians = np.array([[[0.0, -4.0, 0.0], [0.0, 4.0, 0.0]]] * 3)  # baseline along east: across = north
    cov = np.zeros((3, 3, 3))
    cov[:, 1, 1] = 25.0  # along the baseline: does not count
    cov[:, 0, 0] = [0.0, 0.25, 9.0]  # across: sigma 0, 0.5, 3 m
    phase = uncertainty_phase_rad(cov, guardians, np.pi, np.pi / 2, 1.0)
    np.testing.assert_allclose(phase, [np.pi, 0.75 * np.pi, np.pi / 2])
    floor = separation_phase_floor_rad(np.array([4.0, 1.0, 0.5]), 1.35)
    np.testing.assert_allclose(2 * np.array([4.0, 1.0]) * np.sin(floor[:2] / 2), 1.35)
    assert floor[2] == np.pi  # too small an orbit: opposite


def test_the_elevation_moves_both_guardians_around_target2_only() -> None:
    """``elevation_target2`` lowers (negative) both guardians by lambda r around Target 2 and in the
    take-down, and leaves the orbit round Target 1 and every horizontal component as they are."""
    level = OrbitParams(0.9, 0.3, 2.5, 0.15, math.pi)
    lowered = OrbitParams(0.9, 0.3, 2.5, 0.15, math.pi, elevation_target2=-0.8)
    times = (1.3, 1.35)
    for around_target2, takedown in ((True, False), (False, True)):
        units = guardian_unit_offsets_ned_m(lowered, times, around_target2, takedown)
        flat = guardian_unit_offsets_ned_m(level, times, around_target2, takedown)
        np.testing.assert_array_equal(units[..., :2], flat[..., :2])
        np.testing.assert_allclose(units[..., 2] - flat[..., 2], 0.8, atol=1e-15)  # NED: +0.8 r is lower
    np.testing.assert_array_equal(
        guardian_unit_offsets_ned_m(lowered, times), guardian_unit_offsets_ned_m(level, times)
    )


def _range_jacobian(orbit: OrbitParams, time_s: float, radius_m: float) -> np.ndarray:
    """d(d1, d2)/d(target position) (2,3) for a target at the orbit's centre."""
    offsets = radius_m * guardian_unit_offsets_ned_m(orbit, (time_s,), around_target2=True)[0, 0]
    return -offsets / np.linalg.norm(offsets, axis=-1, keepdims=True)  # rows: -(line of sight)


def test_lowered_guardians_observe_target2s_height_that_level_ones_cannot() -> None:
    """The reason for the elevation (its docstring): two level, opposite guardians' ranges change only
    along their baseline (rank 1, the mirror through their plane unseen); lowered by 0.8 r the pair also
    sees the height to first order (rank 2, height sensitivity 2 sin(atan 0.8) of the range sum)."""
    level = OrbitParams(0.9, 0.3, 2.5, 0.0, math.pi)
    lowered = OrbitParams(0.9, 0.3, 2.5, 0.0, math.pi, elevation_target2=-0.8)
    up = np.array([0.0, 0.0, -1.0])
    for time_s in (0.0, 1.1, 4.7):
        flat, low = _range_jacobian(level, time_s, 4.0), _range_jacobian(lowered, time_s, 4.0)
        assert np.linalg.matrix_rank(flat, tol=1e-9) == 1
        assert abs(float((flat @ up).sum())) < 1e-12  # the range sum does not see the height
        assert np.linalg.matrix_rank(low, tol=1e-9) == 2
        np.testing.assert_allclose((low @ up).sum(), 2.0 * math.sin(math.atan(0.8)), rtol=1e-12)
