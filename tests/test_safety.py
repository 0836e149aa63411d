"""Every limit of the safety filter under random inputs (companion.core.safety, hypothesis)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from companion.core import safety
from companion.core.safety import (
    FLAG_ACCEL_OVERRIDDEN,
    FLAG_ALTITUDE,
    FLAG_SEPARATION,
    FLAG_SPEED,
    SafetyLimits,
    braked_approach_velocity_ned_m_s,
    safety_filter,
)
from companion.core.safety_kernels import accel_and_speed_rows
from sitl.mock_autopilot.dynamics import AirframeState, FlightLimits, VelocityCommand, step_powered
from sitl.multicopter.model import GRAVITY_M_S2, make_state, velocity_step_lag_s
from sitl.multicopter.model import step as multicopter_step
from sitl.multicopter.params import MulticopterParams

LIMITS = SafetyLimits(
    max_speed_xy_m_s=10.0,
    max_speed_up_m_s=2.5,
    max_speed_down_m_s=1.2,
    max_accel_xy_m_s2=3.0,
    max_accel_z_m_s2=3.0,
    altitude_floor_m=3.0,
    altitude_ceiling_m=60.0,
    min_separation_m=0.9,
    separation_recovery_m_s=1.0,
)
DT = 0.05
TOL = 1e-9


@pytest.fixture(scope="module")
def monkeypatch_module():
    """A monkeypatch for use inside hypothesis examples (function-scoped fixtures are not reset per
    example)."""
    with pytest.MonkeyPatch.context() as patch:
        yield patch


coord = st.floats(-50.0, 50.0, allow_nan=False)
speed = st.floats(-400.0, 400.0, allow_nan=False)
vec = st.tuples(speed, speed, speed)
pos = st.tuples(coord, coord, st.floats(-80.0, 5.0, allow_nan=False))


def _inside_speed_limits(v: np.ndarray) -> np.ndarray:
    return (
        (np.hypot(v[..., 0], v[..., 1]) <= LIMITS.max_speed_xy_m_s * (1 + 1e-12) + TOL)
        & (v[..., 2] >= -LIMITS.max_speed_up_m_s - TOL)
        & (v[..., 2] <= LIMITS.max_speed_down_m_s + TOL)
    )


def _filter(raw, prev, p):
    return safety_filter(LIMITS, DT, np.array([raw], float), np.array([prev], float), np.array([p], float))


def _shortcut_changes_nothing(monkeypatch, name, replacement, args) -> None:
    """safety_filter(*args) with its shortcut ``name`` and with ``replacement`` in its place (the full path):
    the same command and flags, dtype included."""
    fast_v, fast_flags = safety_filter(*args)
    with monkeypatch.context() as m:
        m.setattr(safety, name, replacement)
        full_v, full_flags = safety_filter(*args)
    np.testing.assert_array_equal(fast_v, full_v)
    np.testing.assert_array_equal(fast_flags, full_flags)
    assert fast_flags.dtype == full_flags.dtype


@settings(max_examples=300, deadline=None)
@given(raw=st.tuples(vec, vec), prev=st.tuples(vec, vec), p=st.tuples(pos, pos))
def test_speed_limits_always_hold(raw, prev, p) -> None:
    v, _ = _filter(raw, prev, p)
    assert np.all(_inside_speed_limits(v))
    assert np.all(np.isfinite(v))


@settings(max_examples=300, deadline=None)
@given(raw=st.tuples(vec, vec), prev=st.tuples(vec, vec), p=st.tuples(pos, pos))
def test_altitude_envelope_holds_or_is_regained(raw, prev, p) -> None:
    v, flags = _filter(raw, prev, p)
    pos0 = np.array(p, float)
    z_next = pos0[:, 2] + DT * v[0, :, 2]
    floor_z, ceil_z = -LIMITS.altitude_floor_m, -LIMITS.altitude_ceiling_m
    for i in range(2):
        z = pos0[i, 2]
        if ceil_z <= z <= floor_z:
            assert ceil_z - TOL <= z_next[i] <= floor_z + TOL
        else:  # outside: back inside after this step, or heading back at full speed (slower only
            # while the separation guard brakes)
            back = -LIMITS.max_speed_up_m_s if z > floor_z else LIMITS.max_speed_down_m_s
            if ceil_z - TOL <= z_next[i] <= floor_z + TOL:
                continue
            if flags[0, i] & FLAG_SEPARATION:
                assert 0.0 <= v[0, i, 2] / back <= 1.0 + 1e-12
            else:
                assert v[0, i, 2] == back


@settings(max_examples=300, deadline=None)
@given(raw=st.tuples(vec, vec), prev=st.tuples(vec, vec), p=st.tuples(pos, pos))
def test_guardian_separation_never_drops_below_the_minimum(raw, prev, p) -> None:
    v, _ = _filter(raw, prev, p)
    pos0 = np.array(p, float)
    d0 = np.linalg.norm(pos0[0] - pos0[1])
    d1 = np.linalg.norm(pos0[0] + DT * v[0, 0] - pos0[1] - DT * v[0, 1])
    if d0 >= LIMITS.min_separation_m:
        assert d1 >= LIMITS.min_separation_m - 1e-9
    else:
        assert d1 >= d0 - 1e-9


small = st.floats(-1.0, 1.0, allow_nan=False)


@settings(max_examples=300, deadline=None)
@given(
    raw=st.tuples(vec, vec),
    prev=st.tuples(st.tuples(small, small, small), st.tuples(small, small, small)),
    p=st.tuples(pos, pos),
)
def test_acceleration_limit_holds_unless_an_envelope_guard_overrode_it(raw, prev, p) -> None:
    v, flags = _filter(raw, prev, p)
    dv = v[0] - np.array(prev, float)
    for i in range(2):
        overridden = bool(flags[0, i] & FLAG_ACCEL_OVERRIDDEN)
        within = (np.hypot(dv[i, 0], dv[i, 1]) <= LIMITS.max_accel_xy_m_s2 * DT * (1 + 1e-9) + TOL) and (
            abs(dv[i, 2]) <= LIMITS.max_accel_z_m_s2 * DT * (1 + 1e-9) + TOL
        )
        assert within != overridden
        if overridden:  # only the altitude or separation guard may override it
            assert flags[0, i] & (FLAG_ALTITUDE | FLAG_SEPARATION)


def test_a_calm_command_passes_unchanged() -> None:
    raw = [[1.0, 0.5, -0.2], [-1.0, 0.2, 0.1]]
    v, flags = _filter(raw, raw, [[0.0, -5.0, -10.0], [0.0, 5.0, -10.0]])
    np.testing.assert_allclose(v[0], raw)
    assert np.all(flags == 0)


CLEARANCE_M = 2.0


def _fly_towards_target2(start_ned_m, raw_ned_m_s, target2_velocity_ned_m_s, steps=200):
    """Guardian 1 flies a constant raw command through the clearance and the filter (guardian 2 parked far
    away); returns the smallest horizontal distance to Target 2, whether the clearance ever acted, and
    guardian 1's last position."""
    p = np.array([[start_ned_m, [500.0, 500.0, -20.0]]], float)
    t2 = np.array([[0.0, 0.0, -20.0]])
    t2_vel = np.array([target2_velocity_ned_m_s], float)
    raw = np.array([[raw_ned_m_s, [0.0, 0.0, 0.0]]], float)
    prev = np.zeros((1, 2, 3))
    closest, acted_ever = np.inf, False
    for _ in range(steps):
        v, acted = braked_approach_velocity_ned_m_s(
            raw,
            prev,
            p,
            t2[:, None, :],
            t2_vel[:, None, :],
            np.ones((1, 1), bool),
            CLEARANCE_M,
            LIMITS.max_accel_xy_m_s2,
            1.0,
            DT,
        )
        prev, _ = safety_filter(LIMITS, DT, v, prev, p)
        p = p + DT * prev
        t2 = t2 + DT * t2_vel
        closest = min(closest, float(np.linalg.norm(p[0, 0, :2] - t2[0, :2])))  # the clearance is a cylinder
        acted_ever |= bool(acted[0, 0])
    return closest, acted_ever, p[0, 0]


@settings(max_examples=150, deadline=None)
@given(
    start=st.tuples(st.floats(-40.0, 40.0), st.floats(-40.0, 40.0), st.floats(-5.0, 5.0)),
    aim=st.tuples(st.floats(-1.0, 1.0), st.floats(-1.0, 1.0), st.floats(-0.5, 0.5)),
    t2_vel=st.tuples(st.floats(-1.5, 1.5), st.floats(-1.5, 1.5), st.just(0.0)),
)
def test_a_guardian_starting_at_rest_never_enters_the_target2_clearance(start, aim, t2_vel) -> None:
    start_ned_m = np.array(start) + np.array([0.0, 0.0, -20.0])
    if np.linalg.norm(np.array(start)[:2]) < CLEARANCE_M + 0.5:
        return
    # A command at full horizontal speed at (near) Target 2, relative to its motion.
    towards = -np.array(start) + np.array(aim)
    raw = 10.0 * towards / max(np.linalg.norm(towards), 1e-9) + np.array(t2_vel)
    closest, _, _ = _fly_towards_target2(start_ned_m, raw, t2_vel)
    assert closest >= CLEARANCE_M - 0.05  # one step of discretisation of the braking curve


def test_the_clearance_keeps_the_motion_across_the_line_of_sight() -> None:
    # Aimed 1 m beside Target 2 from 30 m: braked, then slides past instead of stopping dead.
    start, raw, still = [-30.0, 1.0, -20.0], [8.0, 0.0, 0.0], [0.0, 0.0, 0.0]
    closest, acted, last = _fly_towards_target2(start, raw, still, steps=400)
    assert acted and closest >= CLEARANCE_M - 0.05
    assert last[0] > 5.0  # past Target 2 (x = 0), not parked in front of it


def test_the_clearance_leaves_inactive_rows_alone() -> None:
    raw = np.array([[[5.0, 0.0, 0.0], [0.0, 0.0, 0.0]]])
    p = np.array([[[-3.0, 0.0, -20.0], [50.0, 0.0, -20.0]]])
    t2, t2_vel, inactive = np.array([[0.0, 0.0, -20.0]]), np.zeros((1, 3)), np.zeros(1, bool)
    v, acted = braked_approach_velocity_ned_m_s(
        raw, raw, p, t2[:, None, :], t2_vel[:, None, :], inactive[:, None], CLEARANCE_M, 3.0, 1.0, DT
    )
    np.testing.assert_array_equal(v, raw)
    assert not acted.any()


def _closest_guardians_m(limits, raw_ned_m_s, start_ned_m, lag_s=0.25, steps=300):
    """Two guardians flying constant raw commands through the filter on vehicles that follow the setpoint
    ``lag_s`` late with the filter's horizontal acceleration limit (as the mock PX4 does): the smallest
    distance between them."""
    raw = np.array([raw_ned_m_s], float)
    p = np.array([start_ned_m], float)
    prev = np.zeros((1, 2, 3))
    v = np.zeros((1, 2, 3))
    closest = np.inf
    for _ in range(steps):
        prev, _ = safety_filter(limits, DT, raw, prev, p)
        accel = (prev - v) / lag_s
        norm_xy = np.linalg.norm(accel[..., :2], axis=-1, keepdims=True)
        accel[..., :2] *= np.minimum(1.0, limits.max_accel_xy_m_s2 / np.maximum(norm_xy, 1e-9))
        v = v + DT * accel
        p = p + DT * v
        closest = min(closest, float(np.linalg.norm(p[0, 0] - p[0, 1])))
    return closest


@settings(max_examples=60, deadline=None)
@given(
    speed_m_s=st.floats(1.0, 10.0),
    offset_m=st.floats(-1.5, 1.5),
    gap_m=st.floats(3.0, 40.0),
)
def test_lagging_guardians_flying_at_each_other_stop_apart(speed_m_s, offset_m, gap_m) -> None:
    # Head-on (or nearly: ``offset_m`` to the side), both at full command: guard 0 brakes in time for a
    # vehicle with the lag the limits allow for; guard 4 alone (one step ahead) let them cross 0.5 m apart
    # in a take-down.
    lagging = dataclasses.replace(LIMITS, velocity_lag_s=0.3, separation_braking=True)
    raw = [[speed_m_s, 0.0, 0.0], [-speed_m_s, 0.0, 0.0]]
    start = [[-gap_m / 2, 0.0, -10.0], [gap_m / 2, offset_m, -10.0]]
    assert _closest_guardians_m(lagging, raw, start) >= LIMITS.min_separation_m - 0.05


def _height_extremes_m(limits, raw_vz_m_s, start_height_m, start_vz_m_s, steps=200):
    """One guardian flying a constant vertical command through the filter on the mock PX4's airframe model
    (sitl.multicopter: PX4's velocity controller, MPC_Z_VEL_MAX_UP 3 m/s, MPC_Z_VEL_MAX_DN 1.5 m/s; guardian
    2 parked far away): the lowest and highest heights it reaches."""
    airframe = FlightLimits()
    start_ned_m = np.array([0.0, 0.0, -start_height_m])
    state = AirframeState(position_ned_m=start_ned_m, velocity_ned_m_s=np.array([0.0, 0.0, start_vz_m_s]))
    raw = np.array([[[0.0, 0.0, raw_vz_m_s], [0.0, 0.0, 0.0]]])
    prev = np.array([[[0.0, 0.0, start_vz_m_s], [0.0, 0.0, 0.0]]])
    lowest = highest = start_height_m
    for _ in range(steps):
        p = np.array([[state.position_ned_m, [500.0, 500.0, -20.0]]])
        prev, _ = safety_filter(limits, DT, raw, prev, p)
        for _ in range(5):  # the airframe at 100 Hz, the filter at 20 Hz
            state = step_powered(state, VelocityCommand(tuple(prev[0, 0])), airframe, DT / 5)
        lowest = min(lowest, -state.position_ned_m[2])
        highest = max(highest, -state.position_ned_m[2])
    return lowest, highest


LAGGING = dataclasses.replace(LIMITS, velocity_lag_s=0.3)


@settings(max_examples=60, deadline=None)
@given(room_m=st.floats(0.0, 9.0), vz_m_s=st.floats(0.0, 1.2))
def test_a_lagging_vehicle_diving_at_the_floor_stops_above_it(room_m, vz_m_s) -> None:
    # The command keeps asking to descend at full speed; the filter brakes on the stopping curve with the
    # vehicle's lag, so the vehicle (not only its command) stays above the floor. It starts where the
    # filter could have brought it: descending no faster than step 3 allows there (``room_m`` above that).
    height_m = LIMITS.altitude_floor_m + LAGGING.altitude_braking_room_m(vz_m_s, DT) + room_m
    lowest, _ = _height_extremes_m(LAGGING, 5.0, height_m, vz_m_s)
    assert lowest >= LIMITS.altitude_floor_m - 1e-3


@settings(max_examples=30, deadline=None)
@given(room_m=st.floats(0.0, 9.0), climb_m_s=st.floats(0.0, 2.5))
def test_a_lagging_vehicle_climbing_at_the_ceiling_stops_below_it(room_m, climb_m_s) -> None:
    height_m = LIMITS.altitude_ceiling_m - LAGGING.altitude_braking_room_m(climb_m_s, DT) - room_m
    _, highest = _height_extremes_m(LAGGING, -5.0, height_m, -climb_m_s)
    assert highest <= LIMITS.altitude_ceiling_m + 1e-3


def test_without_the_lag_the_one_step_floor_lets_the_vehicle_sink_below_it() -> None:
    # What the stopping curve is for: with no lag allowed for, the command stops at the floor but the
    # vehicle overshoots it by its lag (~0.08 m at 1.2 m/s: PX4's vertical loop, MPC_Z_VEL_P_ACC 4, lags
    # less than its horizontal one; the old mock's 0.25 s lag sank ~0.3 m).
    lowest, _ = _height_extremes_m(dataclasses.replace(LIMITS, velocity_lag_s=0.0), 5.0, 8.0, 1.2)
    assert lowest < LIMITS.altitude_floor_m - 0.05


def test_guard0_acts_only_on_the_rows_it_is_given() -> None:
    # safety.separation_braking = "outside_takedown": the core passes the rows not flying Omega3.
    braking = dataclasses.replace(LIMITS, velocity_lag_s=0.3, separation_braking=True)
    plain = dataclasses.replace(LIMITS, velocity_lag_s=0.3)
    raw = np.array([[[6.0, 0.0, 0.0], [-6.0, 0.0, 0.0]]] * 2)
    prev = raw.copy()
    p = np.array([[[-3.0, 0.0, -10.0], [3.0, 0.0, -10.0]]] * 2)  # 6 m apart, closing at 12 m/s
    v_rows, _ = safety_filter(braking, DT, raw, prev, p, np.array([True, False]))
    v_all, _ = safety_filter(braking, DT, raw, prev, p)
    v_none, _ = safety_filter(plain, DT, raw, prev, p)
    np.testing.assert_array_equal(v_rows[0], v_all[0])  # braked early
    np.testing.assert_array_equal(v_rows[1], v_none[1])  # left to guard 4
    assert abs(v_rows[0, 0, 0]) < abs(v_none[0, 0, 0])


def test_a_separation_brake_keeps_the_motion_across_the_baseline() -> None:
    # Two guardians 1 m apart (d_min 0.9), each closing at 3 m/s and moving sideways at 2 m/s: guard 4
    # takes the closing out and keeps the sideways motion, so they slide round each other.
    raw = np.array([[[3.0, 2.0, 0.0], [-3.0, -2.0, 0.0]]])
    p = np.array([[[-0.5, 0.0, -10.0], [0.5, 0.0, -10.0]]])
    v, flags = safety_filter(LIMITS, DT, raw, raw, p)
    assert flags[0, 0] & FLAG_SEPARATION
    np.testing.assert_allclose(v[0, :, 1], [2.0, -2.0])  # across the baseline: kept
    d1 = np.linalg.norm(p[0, 0] + DT * v[0, 0] - p[0, 1] - DT * v[0, 1])
    assert d1 >= LIMITS.min_separation_m - 1e-9


def test_the_clearance_leaves_inactive_rows_alone_when_others_act() -> None:
    # A batch with one row monitoring (active) and one in the take-down (inactive), both flying at
    # Target 2: only the active row is braked (the inactive one used to get the active row's brake step).
    p = np.array([[[3.0, 0.0, -10.0], [50.0, 50.0, -10.0]]] * 2)
    t2 = np.zeros((2, 1, 3))
    raw = np.array([[[-5.0, 0.0, 0.0], [0.0, 0.0, 0.0]]] * 2)
    v, acted = braked_approach_velocity_ned_m_s(
        raw, raw, p, t2, np.zeros((2, 1, 3)), np.array([[True], [False]]), CLEARANCE_M, 3.0, 1.0, DT
    )
    assert acted[0, 0] and not acted[1].any()
    np.testing.assert_array_equal(v[1], raw[1])


# The fast paths (taken when nothing can act) give exactly what the full paths give.
near = st.floats(-15.0, 15.0, allow_nan=False)  # most examples are beyond reach of the brake, some not
slow = st.floats(-2.0, 2.0, allow_nan=False)


@settings(max_examples=300, deadline=None)
@given(
    p=st.tuples(st.tuples(near, near, near), st.tuples(near, near, near)),
    v=st.tuples(st.tuples(slow, slow, slow), st.tuples(slow, slow, slow)),
    prev=st.tuples(st.tuples(slow, slow, slow), st.tuples(slow, slow, slow)),
    t2_vel=st.tuples(slow, slow, st.just(0.0)),
    lag_s=st.sampled_from([0.0, 0.3]),
)
def test_the_compiled_brake_is_the_brake_written_in_numpy(p, v, prev, t2_vel, lag_s) -> None:
    """braked_approach_velocity_ned_m_s (compiled per guardian, companion.core.safety_kernels) against the
    brake as
    whole-array numpy (the form it had before), with the same operations in the same order."""
    args = (
        np.array([v], float),
        np.array([prev], float),
        np.array([p], float),
        np.zeros((1, 1, 3)),
        np.array([[t2_vel]], float),
        np.ones((1, 1), bool),
        CLEARANCE_M,
        LIMITS.max_accel_xy_m_s2,
        1.0,
        DT,
        lag_s,
    )
    compiled_v, compiled_acted = braked_approach_velocity_ned_m_s(*args)
    numpy_v, numpy_acted = _braked_approach_in_numpy(*args)
    np.testing.assert_array_equal(compiled_acted, numpy_acted)
    np.testing.assert_array_equal(compiled_v, numpy_v)


def _braked_approach_in_numpy(
    velocity,
    prev,
    position,
    obstacle,
    obstacle_velocity,
    active,
    clearance_m,
    accel_m_s2,
    recovery_m_s,
    dt_s,
    lag_s,
):
    outward = position[..., :2] - obstacle[..., :2]
    late_s = lag_s + 0.5 * dt_s
    distance = np.sqrt(outward[..., 0] ** 2 + outward[..., 1] ** 2)
    unit = outward / np.maximum(distance, 1e-9)[..., None]
    obstacle_xy = obstacle_velocity[..., :2]

    def closing_m_s(velocity_xy):
        relative = velocity_xy - obstacle_xy
        return -(relative[..., 0] * unit[..., 0] + relative[..., 1] * unit[..., 1])

    closing = closing_m_s(velocity[..., :2])
    room = distance - clearance_m
    reach = 2.0 * accel_m_s2 * np.maximum(room, 0.0)
    late_m_s = accel_m_s2 * late_s
    stop_speed = reach / np.maximum(np.sqrt(late_m_s * late_m_s + reach) + late_m_s, 1e-300)
    allowed = np.where(room >= 0.0, stop_speed, -recovery_m_s)
    excess = np.where(active, np.maximum(closing - allowed, 0.0), 0.0)
    acted = active & ((excess > 0.0) | (closing_m_s(prev[..., :2]) > allowed))
    out = velocity.copy()
    wanted_xy = velocity[..., :2] + unit * excess[..., None]
    step = accel_m_s2 * dt_s
    change = wanted_xy - prev[..., :2]
    change_radial = change[..., 0] * unit[..., 0] + change[..., 1] * unit[..., 1]
    change_across = change - unit * change_radial[..., None]
    radial = np.clip(change_radial, -step, step)
    across_room = np.sqrt(np.maximum(step * step - radial * radial, 0.0))
    across_norm = np.sqrt(change_across[..., 0] ** 2 + change_across[..., 1] ** 2)
    across_scale = np.minimum(1.0, across_room / np.maximum(across_norm, 1e-12))
    over = acted & (change[..., 0] ** 2 + change[..., 1] ** 2 > step * step)
    limited_xy = prev[..., :2] + unit * radial[..., None] + change_across * across_scale[..., None]
    out[..., :2] = np.where(over[..., None], limited_xy, wanted_xy)
    return out, acted


@settings(max_examples=300, deadline=None)
@given(
    raw=st.tuples(st.tuples(slow, slow, slow), st.tuples(slow, slow, slow)),
    step=st.tuples(st.tuples(small, small, small), st.tuples(small, small, small)),
    p=st.tuples(pos, pos),
)
def test_the_compiled_steps_1_2_are_the_numpy_steps_1_2(raw, step, p) -> None:
    # prev within an acceleration step or so of raw: the limits act often, not always
    prev = np.array([raw], float) - 0.12 * np.array([step], float)
    _compiled_steps_1_2_match_numpy(np.array([raw], float), prev)


def _compiled_steps_1_2_match_numpy(raw, prev) -> None:
    """companion.core.safety_kernels.accel_and_speed_rows against steps 1-2 as whole-array numpy (the form
    they had before), the same operations in the same order: identical, NaN included."""
    a_xy, a_z = LIMITS.max_accel_xy_m_s2 * DT, LIMITS.max_accel_z_m_s2 * DT
    up, down, speed_xy = LIMITS.max_speed_up_m_s, LIMITS.max_speed_down_m_s, LIMITS.max_speed_xy_m_s

    def scale(x, y, limit):
        return np.minimum(1.0, limit / np.maximum(np.sqrt(x * x + y * y), 1e-300))

    change = raw - prev
    dx, dy, dz = change[..., 0], change[..., 1], change[..., 2]
    scale_a = scale(dx, dy, a_xy)
    dz_lim = np.minimum(np.maximum(dz, -a_z), a_z)
    vx, vy = prev[..., 0] + dx * scale_a, prev[..., 1] + dy * scale_a
    scale_s = scale(vx, vy, speed_xy)
    vz_acc = prev[..., 2] + dz_lim
    vz = np.minimum(np.maximum(vz_acc, -up), down)
    expected_v = np.stack([vx * scale_s, vy * scale_s, vz], axis=-1)
    expected_flags = ((scale_s < 1.0) | (vz != vz_acc)) * FLAG_SPEED + ((scale_a < 1.0) | (dz_lim != dz))
    v, flags = accel_and_speed_rows(raw, prev, a_xy, a_z, speed_xy, up, down)
    np.testing.assert_array_equal(v, expected_v)
    np.testing.assert_array_equal(flags, expected_flags)


@settings(max_examples=200, deadline=None)
@given(
    vz=st.sampled_from([-2.5, -2.5 + 1e-15, -2.5 - 1e-15, 1.2, 1.2 - 1e-15, 1.2 + 1e-15, 0.0, float("nan")]),
    dz=st.sampled_from([0.15, -0.15, 0.15 + 1e-15, -0.15 - 1e-15, 0.15 - 1e-15, 0.0]),
    vxy=st.tuples(slow, slow),
    p=st.tuples(pos, pos),
)
def test_the_compiled_steps_1_2_are_the_numpy_steps_1_2_at_the_vertical_limits(vz, dz, vxy, p) -> None:
    # vertical speeds and changes on, just inside and just outside the limits (a_z dt = 0.15 m/s)
    raw = np.array([[[*vxy, vz], [*vxy, -vz]]], float)
    prev = raw - np.array([0.0, 0.0, dz])
    _compiled_steps_1_2_match_numpy(raw, prev)


# heights (NED z) around the band where step 3 cannot act (floor 3 m, ceiling 60 m) and beyond it
height = st.one_of(st.floats(-62.0, -1.0), st.sampled_from([-3.0, -60.0, -5.0, -58.0]))


@settings(max_examples=300, deadline=None)
@given(
    raw=st.tuples(st.tuples(slow, slow, slow), st.tuples(slow, slow, slow)),
    xy=st.tuples(st.tuples(coord, coord), st.tuples(coord, st.sampled_from([0.0, float("nan")]))),
    z=st.tuples(height, height),
)
def test_the_altitude_band_shortcut_changes_nothing(raw, xy, z, monkeypatch_module) -> None:
    p = np.array([[[*xy[0], z[0]], [*xy[1], z[1]]]], float)
    args = (LIMITS, DT, np.array([raw], float), np.array([raw], float) * 0.9, p)
    _shortcut_changes_nothing(monkeypatch_module, "_within_altitude_band", lambda *a: False, args)


@settings(max_examples=300, deadline=None)
@given(
    raw=st.tuples(vec, vec),
    prev=st.tuples(st.tuples(slow, slow, slow), st.tuples(slow, slow, slow)),
    start=pos,
    offset=st.tuples(st.floats(-3.0, 3.0), st.floats(-3.0, 3.0), st.floats(-3.0, 3.0)),
    braking=st.booleans(),
)
def test_the_horizontal_separation_shortcut_changes_nothing(
    raw, prev, start, offset, braking, monkeypatch_module
) -> None:
    # guardians about the clear distance apart (d_min + 2 |v|max dt, ~1.9 m) in any direction: the
    # horizontal test first, or the distance alone (its horizontal part given as 0), give the same command
    limits = dataclasses.replace(LIMITS, separation_braking=braking)
    p = np.array([[start, np.add(start, offset)]], float)
    args = (limits, DT, np.array([raw], float), np.array([prev], float), p)
    separation = safety._separation

    def distance_alone(limits, dt, c, v, delta, delta_xy_sq, flags):
        return separation(limits, dt, c, v, delta, np.zeros_like(delta_xy_sq), flags)

    _shortcut_changes_nothing(monkeypatch_module, "_separation", distance_alone, args)




def test_guard0_brakes_a_fast_command_at_the_peer_after_slow_ones() -> None:
    # 20 m apart, hovering, the law asks for 21 m/s straight at the peer: far beyond the stopping distance
    # the previous commands alone would allow for, so the brake must act (it did not, flown as one row)
    limits = dataclasses.replace(LIMITS, separation_braking=True)
    p = np.array([[[0.0, 0.0, -10.0], [20.0, 0.0, -10.0]]])
    raw = np.array([[[21.0, 0.0, 0.0], [0.0, 0.0, 0.0]]])
    v, flags = safety_filter(limits, DT, raw, np.zeros_like(raw), p)
    assert flags[0, 0] & FLAG_SEPARATION
    stop_m_s = np.sqrt(2.0 * LIMITS.max_accel_xy_m_s2 * (20.0 - LIMITS.min_separation_m))
    assert v[0, 0, 0] <= stop_m_s


# --------------------------------------------------------------------------- geofence (guard F, issue 15)

FENCE_M = 40.0  # failsafe.geofence_radius_m: the core brakes GEOFENCE_MARGIN_M inside it (make_core_params)
# velocity_lag_s as the shipped missions set it for the PX4 model (sitl.multicopter lags at most 0.62 s)
FENCED = dataclasses.replace(
    LIMITS, velocity_lag_s=0.75, geofence_radius_m=FENCE_M - safety.GEOFENCE_MARGIN_M
)


def _fly_fenced(limits, start_xy_m, aim_at, steps=300):
    """Guardians 1 (a batch of them) chase points that may jump each step (``aim_at(k)`` (B,2): orbits round
    a GPS-glitching Target 1) at full command speed, through the filter, on a first-order horizontal
    airframe with the PX4 model's figures (sitl.multicopter: the lag behind a velocity step,
    ``velocity_step_lag_s``, and the tilt-bounded acceleration g tan MPC_TILTMAX_AIR; 100 Hz; guardian 2
    parked 35 m above the origin); returns each one's largest distance from the origin (B,) and whether
    guard F ever acted."""
    start = np.asarray(start_xy_m, float).reshape(-1, 2)
    b = start.shape[0]
    p = np.zeros((b, 2, 3))
    p[:, 0, :2], p[:, 0, 2], p[:, 1, 2] = start, -20.0, -55.0
    velocity, prev = np.zeros((b, 2)), np.zeros((b, 2, 3))
    farthest, acted = np.hypot(start[:, 0], start[:, 1]), False
    airframe = FlightLimits()
    lag_s = velocity_step_lag_s(airframe.px4)  # the PX4 model's lag behind a velocity step
    accel_max_m_s2 = GRAVITY_M_S2 * math.tan(math.radians(airframe.px4.MPC_TILTMAX_AIR))  # tilt-bounded
    for k in range(steps):
        towards = np.asarray(aim_at(k), float).reshape(-1, 2) - p[:, 0, :2]
        raw = np.zeros((b, 2, 3))
        raw[:, 0, :2] = 30.0 * towards / np.maximum(np.linalg.norm(towards, axis=1, keepdims=True), 1e-9)
        prev, flags = safety_filter(limits, DT, raw, prev, p)
        acted |= bool((flags[:, 0] & safety.FLAG_GEOFENCE).any())
        for _ in range(5):
            accel = (prev[:, 0, :2] - velocity) / lag_s
            norm = np.linalg.norm(accel, axis=1, keepdims=True)
            accel *= np.minimum(1.0, accel_max_m_s2 / np.maximum(norm, 1e-9))
            velocity = velocity + accel * (DT / 5)
            p[:, 0, :2] += velocity * (DT / 5)
        farthest = np.maximum(farthest, np.hypot(p[:, 0, 0], p[:, 0, 1]))
    return farthest, acted


def _glitching_orbits(glitch_xy_m, glitch_from, glitch_steps, orbit_m, orbit_rad_step):
    """aim_at(k) for _fly_fenced: orbits round Target 1 at the origin, reported at ``glitch_xy_m`` (a GPS
    glitch) from step ``glitch_from`` for ``glitch_steps`` steps."""
    glitch = np.asarray(glitch_xy_m, float).reshape(-1, 2)
    start, stop = np.asarray(glitch_from), np.asarray(glitch_from) + np.asarray(glitch_steps)

    def aim_at(k: int) -> np.ndarray:
        on = ((start <= k) & (k < stop)).reshape(-1, 1)
        angle = np.asarray(orbit_rad_step) * k
        orbit = np.stack([np.cos(angle), np.sin(angle)], axis=-1).reshape(-1, 2)
        return np.where(on, glitch, 0.0) + np.asarray(orbit_m).reshape(-1, 1) * orbit

    return aim_at


@settings(max_examples=40, deadline=None)
@given(
    start=st.tuples(st.floats(-25.0, 25.0), st.floats(-25.0, 25.0)),
    glitch=st.tuples(st.floats(-500.0, 500.0), st.floats(-500.0, 500.0)),
    glitch_from=st.integers(0, 100),
    glitch_steps=st.integers(1, 300),
    orbit_m=st.floats(2.0, 10.0),
    orbit_rad_step=st.floats(0.0, 0.5),
)
def test_a_gps_glitching_target1_does_not_take_a_guardian_outside_the_fence(
    start, glitch, glitch_from, glitch_steps, orbit_m, orbit_rad_step
) -> None:
    # Target 1 reported at the origin, then (a GPS glitch) up to 500 m away for a while, then back; the
    # guardian flies at full command speed towards a point of its orbit round the reported Target 1.
    aim_at = _glitching_orbits(glitch, glitch_from, glitch_steps, orbit_m, orbit_rad_step)
    farthest, _ = _fly_fenced(FENCED, start, aim_at)
    # the vehicle, not only its command: it overshoots the braking radius by its lag, within the margin
    assert farthest[0] <= FENCE_M


def test_a_thousand_gps_glitches_leave_every_guardian_inside_the_fence() -> None:
    rng = np.random.default_rng(15)
    b = 1000
    aim_at = _glitching_orbits(
        rng.uniform(-500.0, 500.0, (b, 2)),
        rng.integers(0, 100, b),
        rng.integers(1, 300, b),
        rng.uniform(2.0, 10.0, b),
        rng.uniform(0.0, 0.5, b),
    )
    farthest, acted = _fly_fenced(FENCED, rng.uniform(-25.0, 25.0, (b, 2)), aim_at)
    assert acted and farthest.max() <= FENCE_M, farthest.max()


def test_the_fence_brake_acts_where_a_command_would_leave_it_and_slides_along_it() -> None:
    braking_radius_m = FENCED.geofence_radius_m
    farthest, acted = _fly_fenced(FENCED, (0.0, 0.0), lambda k: (1000.0, 0.0))
    # straight at it: on the PX4 model's lag (0.62 s, first order here) the brake stops up to ~0.4 m past
    # its braking radius (0.1 m on the old mock's 0.25 s lag), still GEOFENCE_MARGIN_M - 0.4 inside the fence
    overshoot_m = 0.5
    assert acted and braking_radius_m - 0.5 <= farthest[0] <= braking_radius_m + overshoot_m
    assert farthest[0] < FENCE_M
    farthest, acted = _fly_fenced(FENCED, (0.0, 0.0), lambda k: (1000.0, 30.0 * k))
    assert acted and braking_radius_m - 3.0 <= farthest[0] <= braking_radius_m + overshoot_m  # along it
    # without the fence the same command leaves it
    farthest, acted = _fly_fenced(LIMITS, (0.0, 0.0), lambda k: (1000.0, 30.0 * k))
    assert not acted and farthest[0] > 100.0


def test_a_guardian_outside_the_fence_heads_back_in() -> None:
    start = np.array([[[FENCE_M + 5.0, 0.0, -20.0], [0.0, 0.0, -20.0]]])
    raw = np.array([[[5.0, 0.0, 0.0], [0.0, 0.0, 0.0]]])  # still outwards
    v, flags = safety_filter(FENCED, DT, raw, np.zeros((1, 2, 3)), start)
    assert flags[0, 0] & safety.FLAG_GEOFENCE and v[0, 0, 0] < 0.0  # inwards, within the accel step
    assert not flags[0, 1] & safety.FLAG_GEOFENCE


@settings(max_examples=200, deadline=None)
@given(raw=st.tuples(vec, vec), prev=st.tuples(vec, vec), xy=st.tuples(coord, coord))
def test_the_fence_shortcut_changes_nothing(raw, prev, xy, monkeypatch_module) -> None:
    # well inside the fence the guard is skipped; with its shortcut replaced the kernel leaves it alone too
    p = ((xy[0] * 0.2, xy[1] * 0.2, -20.0), (0.0, 0.0, -20.0))  # within 10 m of the origin
    args = (FENCED, DT, np.array([raw], float), np.array([prev], float), np.array([p], float))

    def always_brake(limits, dt_s, c, v, position_ned_m):
        v, acted = safety.fence_brake_rows(
            v, position_ned_m, limits.geofence_radius_m, c.fence_free_radius_m,
            limits.max_accel_xy_m_s2, limits.separation_recovery_m_s, dt_s, limits.velocity_lag_s,
        )
        return v, (acted if acted.any() else None)

    _shortcut_changes_nothing(monkeypatch_module, "_fence_braking", always_brake, args)


# --------------------------------------------------------------------- lagging vehicles (step 4a, issue 18)

LAG_S = 0.75  # safety.velocity_lag_s of the shipped missions (the PX4 model lags at most 0.62 s)
LAGGED = dataclasses.replace(LIMITS, velocity_lag_s=LAG_S)  # guard 0 off: steps 4a and 4 alone


def _pair_commands(p: np.ndarray, pursuit: np.ndarray, speed_m_s: np.ndarray, aim_ned_m: np.ndarray):
    """Raw commands (B,2,3) that bring the guardians together: guardian 1 flies at ``speed_m_s[:, 0]``
    towards guardian 2 (where it is now, ``pursuit``, or its start ``aim_ned_m[:, 0]``), guardian 2 at
    ``speed_m_s[:, 1]`` towards ``aim_ned_m[:, 1]``."""
    to_peer = np.where(pursuit[:, None], p[:, 1], aim_ned_m[:, 0]) - p[:, 0]
    to_aim = aim_ned_m[:, 1] - p[:, 1]
    raw = np.zeros(p.shape)
    raw[:, 0] = speed_m_s[:, :1] * to_peer / np.maximum(np.linalg.norm(to_peer, axis=-1, keepdims=True), 1e-9)
    raw[:, 1] = speed_m_s[:, 1:] * to_aim / np.maximum(np.linalg.norm(to_aim, axis=-1, keepdims=True), 1e-9)
    return raw


def _closest_first_order_m(limits, start_ned_m, velocity_ned_m_s, commands, tau_s, flown=True, steps=160):
    """Two guardians (a batch) flying ``commands(p)`` through the filter on vehicles that follow the setpoint
    with a first-order lag ``tau_s`` (integrated exactly for the setpoint held over each step, sampled 10
    times a step); the filter is given the vehicles' velocities (``flown``) or not. The least distance
    between the two of each row (B,)."""
    p = np.array(start_ned_m, float)
    w = np.array(velocity_ned_m_s, float)
    prev = w.copy()
    closest = np.linalg.norm(p[:, 0] - p[:, 1], axis=-1)
    h = DT / 10
    decay = math.exp(-h / tau_s)
    for _ in range(steps):
        prev, _ = safety_filter(limits, DT, commands(p), prev, p, None, w if flown else None)
        for _ in range(10):
            p = p + prev * h + (w - prev) * tau_s * (1.0 - decay)
            w = prev + (w - prev) * decay
            closest = np.minimum(closest, np.linalg.norm(p[:, 0] - p[:, 1], axis=-1))
    return closest


def _segment_clear_m(d: np.ndarray, q: np.ndarray) -> np.ndarray:
    """The distance from the origin to the segment [d, q] (rows)."""
    e = q - d
    s = np.clip(-np.sum(d * e, axis=-1) / np.maximum(np.sum(e * e, axis=-1), 1e-300), 0.0, 1.0)
    return np.linalg.norm(d + s[:, None] * e, axis=-1)


@settings(max_examples=60, deadline=None)
@given(
    gap=st.tuples(st.floats(-12.0, 12.0), st.floats(-12.0, 12.0), st.floats(-2.0, 2.0)),
    start_velocity=st.tuples(vec, vec).map(lambda v: np.clip(np.array(v) / 40.0, -6.0, 6.0)),
    speed_m_s=st.tuples(st.floats(0.0, 10.0), st.floats(0.0, 10.0)),
    pursuit=st.booleans(),
    side_m=st.floats(-1.5, 1.5),
)
def test_first_order_lagging_guardians_never_come_closer_than_the_minimum(
    gap, start_velocity, speed_m_s, pursuit, side_m
) -> None:
    # The vehicle lags its setpoint by velocity_lag_s exactly (first order): the guardians fly at each other
    # (pursuit, head-on, crossing ``side_m`` apart) from any state from which they can still stop, i.e.
    # where the segment from them to their lag-predicted positions clears the minimum separation.
    start = np.array([[[0.0, 0.0, -20.0], [gap[0], gap[1], -20.0 + gap[2]]]])
    w0 = np.array([start_velocity])
    speed_xy = np.maximum(np.linalg.norm(w0[..., :2], axis=-1, keepdims=True), 1e-9)
    w0[..., :2] *= np.minimum(1.0, LIMITS.max_speed_xy_m_s / speed_xy)
    w0[..., 2] = np.clip(w0[..., 2], -LIMITS.max_speed_up_m_s, LIMITS.max_speed_down_m_s)
    d0 = start[:, 0] - start[:, 1]
    assume(_segment_clear_m(d0, d0 + LAG_S * (w0[:, 0] - w0[:, 1]))[0] >= LIMITS.min_separation_m + 1e-6)
    aim = np.array([[start[0, 1] + [0.0, side_m, 0.0], start[0, 0] - [0.0, side_m, 0.0]]])
    speeds = np.array([speed_m_s])

    def commands(p):
        return _pair_commands(p, np.array([pursuit]), speeds, aim)

    closest = _closest_first_order_m(LAGGED, start, w0, commands, LAG_S)
    assert closest[0] >= LIMITS.min_separation_m - 1e-6


def _encounters(count: int, seed: int):
    """``count`` random two-guardian encounters 1-17 m apart at 20 m, guardian 1 pursuing guardian 2 or
    flying at its start, guardian 2 flying at guardian 1's start, each 0-10 m/s, passing up to 1.5 m to
    the side: (start (B,2,3), commands(p))."""
    rng = np.random.default_rng(seed)
    start = np.zeros((count, 2, 3))
    start[:, :, 2] = -20.0
    start[:, 1, 0], start[:, 1, 1] = rng.uniform(-12, 12, count), rng.uniform(-12, 12, count)
    start[:, 1, 2] += rng.uniform(-2, 2, count)
    start = start[np.linalg.norm(start[:, 0] - start[:, 1], axis=-1) >= 1.0]
    b = start.shape[0]
    speeds, pursuit = rng.uniform(0.0, 10.0, (b, 2)), rng.random(b) < 0.5
    side = np.zeros((b, 3))
    side[:, 1] = rng.uniform(-1.5, 1.5, b)
    aim = np.stack([start[:, 1] + side, start[:, 0] - side], axis=1)
    return start, lambda p: _pair_commands(p, pursuit, speeds, aim)


def _closest_px4_m(limits, start_ned_m, commands, flown=True, steps=160):
    """Two guardians (a batch) flying ``commands(p)`` through the filter on the PX4 model
    (sitl.multicopter: PX4's velocity PID with its default gains, a quadrotor airframe, 60 Hz), the filter
    given the vehicles' velocities (``flown``) or not: the least distance between the two of each row."""
    px4 = MulticopterParams.from_px4({}, "")
    vehicles = make_state(start_ned_m.copy(), px4)
    p, prev = start_ned_m.copy(), np.zeros(start_ned_m.shape)
    closest = np.linalg.norm(p[:, 0] - p[:, 1], axis=-1)
    for _ in range(steps):
        measured = vehicles.velocity_ned_m_s if flown else None
        prev, _ = safety_filter(limits, DT, commands(p), prev, p, None, measured)
        for _ in range(3):
            vehicles = multicopter_step(vehicles, prev, px4, DT / 3, attitude=False)
            gap = vehicles.position_ned_m[:, 0] - vehicles.position_ned_m[:, 1]
            closest = np.minimum(closest, np.linalg.norm(gap, axis=-1))
        p = vehicles.position_ned_m
    return closest


def test_guardians_on_the_px4_model_flying_at_each_other_stay_apart() -> None:
    # Issue 18: on PX4's velocity PID (63 % in 0.68 s, up to 0.62 s behind) the one-step guard 4 on the
    # commands let the Monte Carlo's guardians within 0.35 m of each other. With the vehicles' velocities
    # step 4a keeps every one of 500 random encounters (pursuit, head-on, crossing, at up to 10 m/s each)
    # the minimum apart; without them most collide.
    start, commands = _encounters(500, seed=18)
    closest = _closest_px4_m(LAGGED, start, commands)
    assert closest.min() >= LIMITS.min_separation_m, closest.min()
    blind = _closest_px4_m(LAGGED, start, commands, flown=False)
    assert np.mean(blind < LIMITS.min_separation_m) > 0.5


def test_first_order_lagging_guardians_in_random_encounters_stay_exactly_apart() -> None:
    # the same encounters on a first-order lag of velocity_lag_s: the guarantee is exact there
    start, commands = _encounters(500, seed=43)
    closest = _closest_first_order_m(LAGGED, start, np.zeros(start.shape), commands, LAG_S)
    assert closest.min() >= LIMITS.min_separation_m - 1e-9, closest.min()


def test_step_4a_needs_the_flown_velocity_and_a_lag() -> None:
    # Without the vehicles' velocities (the simulator's ideal vehicles fly their commands) or without a lag
    # step 4a does nothing: step 4 is exact for such vehicles, and their figures stay what they were.
    p = np.array([[[0.0, 0.0, -20.0], [3.0, 0.0, -20.0]]])
    raw = np.array([[[4.0, 0.0, 0.0], [-4.0, 0.0, 0.0]]])
    flown = raw.copy()
    alone = safety_filter(LAGGED, DT, raw, raw, p)
    np.testing.assert_array_equal(alone[0], raw)
    no_lag = safety_filter(LIMITS, DT, raw, raw, p, None, flown)
    np.testing.assert_array_equal(no_lag[0], raw)
    # 3 m apart closing at 8 m/s: the vehicles need 6 m to stop (8 x 0.75 s), so 4a brakes and pushes apart
    v, flags = safety_filter(LAGGED, DT, raw, raw, p, None, flown)
    assert (flags[0] & FLAG_SEPARATION).all()
    assert v[0, 0, 0] < 0.0 < v[0, 1, 0]


@settings(max_examples=300, deadline=None)
@given(
    command_and_flown=st.tuples(st.tuples(vec, vec), st.tuples(*[st.tuples(slow, slow, slow)] * 2)),
    pair=st.tuples(pos, st.tuples(st.floats(-12.0, 12.0), st.floats(-12.0, 12.0), st.floats(-3.0, 3.0))),
)
def test_the_lagged_separation_shortcut_changes_nothing(command_and_flown, pair, monkeypatch_module) -> None:
    # guardians about the reach of their lag-predicted positions apart: the shortcut or the kernel on
    # every row give the same command
    (raw, flown), (start, offset) = command_and_flown, pair
    p = np.array([[start, np.add(start, offset)]], float)
    flown = np.array([flown], float) * 10.0
    args = (LAGGED, DT, np.array([raw], float), flown, p, None, flown)
    kernel = safety.lagged_separation_rows

    def every_row(*kernel_args):
        return kernel(*kernel_args[:-1], math.inf)  # clear_m = inf: no row is far enough to skip

    _shortcut_changes_nothing(monkeypatch_module, "lagged_separation_rows", every_row, args)
