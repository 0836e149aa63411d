"""The control step API (companion.core.step): shapes, batching, engagement hold, dropouts, yaw."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.core import step as core
from companion.core.estimators import Estimate
from companion.core.step import CoreInputs, core_step, make_core_params, make_initial_state
from companion.core.zones import MONITOR, PROTECT, TAKEDOWN
from companion.mission import load_mission


def _inputs(k, p, t2, t1, authorised, valid=None):
    ranges = np.linalg.norm(p - t2[:, None, :], axis=-1)
    b = p.shape[0]
    return CoreInputs(
        step=k,
        guardian_position_ned_m=p,
        range_m=ranges,
        range_valid=np.ones((b, 2), bool) if valid is None else valid,
        target1_position_ned_m=t1,
        engagement_authorised=np.full(b, authorised),
    )


def _fly(mission, steps, authorised=True, t2_start=(0.0, 8.0, -12.0), batch=1):
    params = make_core_params(mission)
    state = make_initial_state(params, batch)
    p = np.broadcast_to(np.asarray(mission.guardians.start_ned_m), (batch, 2, 3)).copy()
    t1 = np.zeros((batch, 3))
    t2 = np.broadcast_to(np.asarray(t2_start), (batch, 3)).copy()
    outs = []
    for k in range(steps):
        state, out = core_step(params, state, _inputs(k, p, t2, t1, authorised))
        p = p + params.dt_s * out.velocity_setpoint_ned_m_s
        outs.append(out)
    return state, outs


def test_outputs_have_the_documented_shapes() -> None:
    m = load_mission("realistic")
    _, outs = _fly(m, 3, batch=4)
    out = outs[-1]
    assert out.velocity_setpoint_ned_m_s.shape == (4, 2, 3)
    assert out.velocity_raw_ned_m_s.shape == (4, 2, 3)
    assert out.yaw_deg.shape == (4, 2)
    assert out.zone.shape == out.flown_zone.shape == out.engagement_held.shape == (4,)
    assert out.target2.position_ned_m.shape == out.target2.velocity_ned_m_s.shape == (4, 3)
    assert out.target2.covariance.shape == (4, 6, 6)
    assert isinstance(out.orbit_phase_rad, float)


@pytest.mark.parametrize("kind", ["tpe", "kf", "ekf"])
def test_step_records_are_whole_frozen_dataclasses(kind: str) -> None:
    """core_step builds its records without __init__ (companion.core.records.build): every field, still
    frozen,
    equal to the same record built by __init__."""
    m = load_mission("realistic", [f"estimator.kind={kind}"])
    state, outs = _fly(m, 3, batch=2)
    for record in (state, state.estimator, outs[-1], outs[-1].target2):
        names = [f.name for f in dataclasses.fields(record)]
        assert sorted(vars(record)) == sorted(names)
        copy = type(record)(**{name: getattr(record, name) for name in names})
        assert all(getattr(copy, name) is getattr(record, name) for name in names)
        with pytest.raises(dataclasses.FrozenInstanceError):
            record.__setattr__(names[0], None)


def _arrays(record, prefix=""):
    """Every array of a (nested) record, by dotted field name."""
    if dataclasses.is_dataclass(record):
        for f in dataclasses.fields(record):
            yield from _arrays(getattr(record, f.name), prefix + f.name + ".")
    elif isinstance(record, np.ndarray):
        yield prefix, record


@pytest.mark.parametrize("kind", ["tpe", "kf", "ekf"])
def test_the_step_writes_into_none_of_its_state_or_inputs(kind: str) -> None:
    """core_step is pure: a state or inputs record is left as it was (later states share its arrays where
    the values are unchanged, and the service runs steps on copies of neither). Dropouts, outliers and a
    take-down exercise the slow paths as well as the fast ones."""
    m = load_mission("realistic", [f"estimator.kind={kind}"])
    params = make_core_params(m)
    rng = np.random.default_rng(3)
    batch = 3
    state = make_initial_state(params, batch)
    p = np.broadcast_to(np.asarray(m.guardians.start_ned_m), (batch, 2, 3)).copy()
    t1, t2 = np.zeros((batch, 3)), np.array([[0.0, 8.0, -12.0], [20.0, 10.0, -8.0], [3.0, -9.0, -6.0]])
    for k in range(400):
        inputs = _inputs(k, p, t2, t1, True, valid=rng.random((batch, 2)) > 0.1)
        outlier = rng.random((batch, 2)) < 0.05
        noisy = inputs.range_m + np.where(outlier, rng.normal(0.0, 20.0, (batch, 2)), 0.0)
        inputs = dataclasses.replace(inputs, range_m=noisy)
        before = {name: a.copy() for name, a in (*_arrays(state, "state."), *_arrays(inputs, "inputs."))}
        new_state, out = core_step(params, state, inputs)
        for name, a in (*_arrays(state, "state."), *_arrays(inputs, "inputs.")):
            assert np.array_equal(a, before[name], equal_nan=True), f"step {k}: {name} written to"
        state = new_state
        p = p + params.dt_s * out.velocity_setpoint_ned_m_s
    assert set(np.unique(state.zone)) >= {TAKEDOWN}


def test_a_batch_row_does_not_depend_on_the_others() -> None:
    m = load_mission("realistic")
    params = make_core_params(m)
    p = np.array([m.guardians.start_ned_m] * 3, float)
    p[1] += 5.0
    t2 = np.array([[20.0, 10.0, -8.0], [25.0, -5.0, -6.0], [20.0, 10.0, -8.0]])
    t1 = np.zeros((3, 3))
    _, out3 = core_step(params, make_initial_state(params, 3), _inputs(0, p, t2, t1, True))
    _, out1 = core_step(params, make_initial_state(params, 1), _inputs(0, p[:1], t2[:1], t1[:1], True))
    np.testing.assert_allclose(out3.velocity_setpoint_ned_m_s[0], out1.velocity_setpoint_ned_m_s[0])
    np.testing.assert_allclose(out3.velocity_setpoint_ned_m_s[2], out1.velocity_setpoint_ned_m_s[0])


@pytest.mark.parametrize("authorised", [True, False])
def test_takedown_needs_engagement_authorisation(authorised: bool) -> None:
    m = load_mission("realistic", ["estimator.kind=kf"])
    # Target 2 parked 10 m from Target 1's virtual point: inside z2 (15 m), the decided zone is Omega3.
    _, outs = _fly(m, 200, authorised=authorised, t2_start=(0.0, 10.0, -10.0))
    last = outs[-1]
    assert last.zone[0] == TAKEDOWN
    if authorised:
        assert last.flown_zone[0] == TAKEDOWN and not last.engagement_held[0]
        assert last.orbit_radius_m[0] < m.control.r2_m
    else:
        assert last.flown_zone[0] == MONITOR and last.engagement_held[0]
        assert last.orbit_radius_m[0] == m.control.r2_m


def test_missing_ranges_keep_the_loop_running() -> None:
    m = load_mission("realistic", ["estimator.kind=kf"])
    params = make_core_params(m)
    state = make_initial_state(params, 1)
    p = np.array([m.guardians.start_ned_m], float)
    t2, t1 = np.array([[30.0, 5.0, -8.0]]), np.zeros((1, 3))
    for k in range(50):
        valid = np.array([[k % 3 != 0, k % 5 != 0]])
        inputs = _inputs(k, p, t2, t1, True, valid)
        ranges = np.where(valid, inputs.range_m, np.nan)
        inputs = CoreInputs(k, p, ranges, valid, t1, np.ones(1, bool))
        state, out = core_step(params, state, inputs)
        assert np.all(np.isfinite(out.velocity_setpoint_ned_m_s))
        p = p + params.dt_s * out.velocity_setpoint_ned_m_s


def test_yaw_modes() -> None:
    _, outs = _fly(load_mission("paper"), 2)
    assert np.all(outs[-1].yaw_deg == 0.0)  # the paper's attitude law: body axes = mission axes
    _, outs = _fly(load_mission("realistic"), 2, t2_start=(60.0, 60.0, -10.0))  # protecting Target 1
    yaw = outs[-1].yaw_deg[0]
    assert abs(((yaw[0] - yaw[1] + 180) % 360) - 180) == pytest.approx(180.0, abs=5.0)  # facing the centre


def test_vertical_amplitude_around_target2_shapes_only_the_target2_orbit() -> None:
    base = load_mission("paper", ["estimator.kind=kf"])
    wide = load_mission("paper", ["estimator.kind=kf", "control.vertical_amplitude_target2=1.0"])
    far, near = (60.0, 60.0, -3.0), (0.0, 8.0, -12.0)  # protect (beyond z3) / around Target 2
    for t2, around in ((far, False), (near, True)):
        _, outs_base = _fly(base, 40, t2_start=t2)
        _, outs_wide = _fly(wide, 40, t2_start=t2)
        o_base, o_wide = outs_base[-1].offset_next_ned_m[0], outs_wide[-1].offset_next_ned_m[0]
        assert outs_base[-1].flown_zone[0] == outs_wide[-1].flown_zone[0]
        np.testing.assert_array_equal(o_base[:, :2], o_wide[:, :2])  # the horizontal orbit is the same
        if around:  # g(k) = a cos(.): the vertical offsets scale by 1.0 / 0.3
            np.testing.assert_allclose(o_wide[:, 2], o_base[:, 2] * (1.0 / 0.3), rtol=1e-12)
        else:
            np.testing.assert_array_equal(o_base, o_wide)


def test_vertical_amplitude_takedown_shapes_only_the_takedown_orbit() -> None:
    base = load_mission("paper", ["estimator.kind=kf"])
    flat = load_mission("paper", ["estimator.kind=kf", "control.vertical_amplitude_takedown=0.1"])
    monitor, takedown = (0.0, 8.0, -12.0), (0.0, 6.0, -5.0)  # Omega2 / Omega3 of the paper's zones
    for t2, zone in ((monitor, MONITOR), (takedown, TAKEDOWN)):
        _, outs_base = _fly(base, 40, t2_start=t2)
        _, outs_flat = _fly(flat, 40, t2_start=t2)
        assert outs_base[-1].flown_zone[0] == outs_flat[-1].flown_zone[0] == zone
        o_base, o_flat = outs_base[-1].offset_next_ned_m[0], outs_flat[-1].offset_next_ned_m[0]
        if zone == TAKEDOWN:  # g(k) = a cos(.): the vertical offsets scale by 0.1 / 0.3
            np.testing.assert_array_equal(o_base[:, :2], o_flat[:, :2])
            np.testing.assert_allclose(o_flat[:, 2], o_base[:, 2] * (0.1 / 0.3), rtol=1e-9)
        else:
            np.testing.assert_array_equal(o_base, o_flat)


def _closest_horizontal_approach_m(mission, t2_start, steps=600, lag_s=0.25, accel_m_s2=3.0):
    """Both guardians' smallest horizontal distance to a parked Target 2 while they only monitor it (no
    authorisation), flown by a vehicle that follows the setpoint with a first-order lag and an
    acceleration limit (as the mock PX4 does)."""
    params = make_core_params(mission)
    state = make_initial_state(params, 1)
    p = np.array([mission.guardians.start_ned_m], float)
    t1, t2 = np.zeros((1, 3)), np.array([t2_start], float)
    v = np.zeros((1, 2, 3))
    closest = np.full(2, np.inf)
    for k in range(steps):
        state, out = core_step(params, state, _inputs(k, p, t2, t1, False))
        accel = (out.velocity_setpoint_ned_m_s - v) / lag_s
        norm_xy = np.linalg.norm(accel[..., :2], axis=-1, keepdims=True)
        accel[..., :2] *= np.minimum(1.0, accel_m_s2 / np.maximum(norm_xy, 1e-9))
        v = v + params.dt_s * accel
        p = p + params.dt_s * v
        closest = np.minimum(closest, np.linalg.norm(p[0, :, :2] - t2[0, :2], axis=-1))
    return closest


MONITORED_TARGET2 = [(20.0, 0.0, -12.0), (15.0, 15.0, -14.0), (-20.0, 5.0, -10.0), (17.0, -17.0, -10.0)]


def test_monitoring_guardians_in_transit_keep_clear_of_target2() -> None:
    # Target 2 parked between z2 and z3: the guardians fly from the protect orbit to the monitor orbit,
    # some of them past Target 2. With the clearance none comes within it; without, some pass ~1 m away.
    for clearance_m, far_enough in ((2.0, True), (0.0, False)):
        m = load_mission("dryrun", [f"safety.target2_clearance_m={clearance_m}"])
        closest = min(_closest_horizontal_approach_m(m, t2).min() for t2 in MONITORED_TARGET2)
        assert bool(closest >= 2.0 - 0.1) is far_enough, (clearance_m, closest)


def test_a_takedown_tick_without_returns_flies_r2_and_holds_the_countdown() -> None:
    m = load_mission("realistic", ["estimator.kind=kf"])
    # Target 2 parked 10 m from Target 1's virtual point (inside z2): authorised, the guardians close in.
    state, outs = _fly(m, 120, authorised=True, t2_start=(0.0, 10.0, -10.0))
    assert outs[-1].flown_zone[0] == TAKEDOWN and outs[-1].orbit_radius_m[0] < m.control.r2_m
    params = make_core_params(m)
    p = np.array([m.guardians.start_ned_m], float)
    no_return = np.zeros((1, 2), bool)
    blind = CoreInputs(120, p, np.full((1, 2), np.nan), no_return, np.zeros((1, 3)), np.ones(1, bool))
    after, out = core_step(params, state, blind)
    assert out.flown_zone[0] == TAKEDOWN
    assert out.orbit_radius_m[0] == m.control.r2_m  # not closing in on a prediction
    assert after.r3_m[0] == state.r3_m[0]  # the countdown waits for the next return


def test_takedown_level_fades_the_height_offset_over_the_countdowns_last_metres() -> None:
    """``control.takedown_level_m``: 0.8 r below the estimate (evasive.toml), the r_bar orbit is 0.6-0.7 m
    from it, outside the 0.6 m capture radius; with the level the closing guardians' height offset fades
    to 0 over the last metre of the countdown and the r_bar orbit is level with the estimate."""
    base = load_mission("evasive", ["estimator.kind=kf", "control.takedown_level_m=0.0"])
    level = load_mission("evasive", ["estimator.kind=kf", "control.takedown_level_m=1.0"])
    t2 = (0.0, 10.0, -10.0)  # parked 10 m from Target 1's virtual point: inside z2, authorised
    state_b, outs_b = _fly(base, 500, t2_start=t2)
    state_l, outs_l = _fly(level, 500, t2_start=t2)
    r_bar = base.control.r_bar_m
    assert outs_b[-1].flown_zone[0] == outs_l[-1].flown_zone[0] == TAKEDOWN
    assert state_b.r3_m[0] == state_l.r3_m[0] == r_bar  # the countdown is over
    o_b, o_l = outs_b[-1].offset_next_ned_m[0], outs_l[-1].offset_next_ned_m[0]
    np.testing.assert_allclose(np.linalg.norm(o_b[:, :2], axis=-1), r_bar, rtol=1e-12)
    assert np.all(o_b[:, 2] >= r_bar * (0.8 - 0.15) - 1e-12)  # lambda r below, less the vertical term
    np.testing.assert_array_equal(o_l[:, :2], o_b[:, :2])
    np.testing.assert_array_equal(np.abs(o_l[:, 2]), 0.0)  # level at r_bar
    # on the way: scaled by (r3 - r_bar) / 1 m inside the last metre, unchanged above it
    for out_b, out_l in zip(outs_b, outs_l, strict=True):
        r = out_b.orbit_radius_m[0]
        if out_b.flown_zone[0] == TAKEDOWN and out_l.orbit_radius_m[0] == r and r > r_bar:
            ratio = min(1.0, (r - r_bar) / 1.0)
            expected = ratio * out_b.offset_next_ned_m[0, :, 2]
            np.testing.assert_allclose(out_l.offset_next_ned_m[0, :, 2], expected, rtol=1e-6, atol=1e-9)


def _first_zone_for_a_far_target(overrides):
    """The zone of the first step of a mission whose Target 2 is 75 m out while the guardians sit on either
    side of Target 1 with the line between them across the target's bearing: the first estimate (the centre
    of the range pair's circle, on that line) lies next to Target 1."""
    m = load_mission("realistic", overrides)
    params = make_core_params(m)
    state = make_initial_state(params, 1)
    p = np.array([[[0.0, -8.0, -10.0], [0.0, 8.0, -10.0]]])  # baseline east-west through Target 1
    t2 = np.array([[75.0, 0.0, -20.0]])  # due north: its circle's centre is the baseline's midpoint
    state, out = core_step(params, state, _inputs(0, p, t2, np.zeros((1, 3)), True))
    return out


def test_a_far_target_with_an_unsettled_estimate_next_to_target1_is_not_engaged() -> None:
    # The estimate says Target 2 is next to Target 1; the ranges say it is at least 67 m away.
    out = _first_zone_for_a_far_target([])
    assert out.target_distance_m[0] < 15.0  # the estimate alone would escalate ...
    assert out.zone[0] == 1  # ... the ranges' lower bound keeps Omega1
    assert _first_zone_for_a_far_target(["zones.range_lower_bound=false"]).zone[0] == TAKEDOWN  # the paper


def test_a_gross_outlier_does_not_throw_the_zone_out_through_the_range_bound() -> None:
    """The zone's range bound takes the ranges behind the estimator's range screen: one range 60 m long on
    a settled Omega2 orbit, whose raw bound alone would put Target 2 beyond z3 (Omega1), leaves the zone."""
    m = load_mission("realistic", ["estimator.kind=kf"])
    params = make_core_params(m)
    t2_start = (23.0, 11.0, -8.0)  # about 26 m from Target 1's virtual point: Omega2, dwell long over
    state, outs = _fly(m, 400, authorised=True, t2_start=t2_start)
    assert outs[-1].zone[0] == MONITOR
    p = outs[-1].orbit_centre_ned_m[:, None, :] + outs[-1].offset_next_ned_m  # on the orbit
    inputs = _inputs(400, p, np.array([t2_start]), np.zeros((1, 3)), True)
    outlier = inputs.range_m.copy()
    outlier[0, 0] += 60.0
    inputs = dataclasses.replace(inputs, range_m=outlier)
    virtual_t1 = np.zeros((1, 3)) - params.height_offset_ned_m
    raw_bound = core._range_lower_bound_m(params, p, virtual_t1, outlier, np.ones((1, 2), bool))
    assert raw_bound[0] > m.zones.z3_m + m.zones.hysteresis_m  # the raw ranges would leave Omega2
    _, out = core_step(params, state, inputs)
    assert out.target2.ranges_used[0].tolist() == [False, True]  # the screen refused it ...
    assert out.zone[0] == MONITOR  # ... and the zone stayed


# The step's fast paths give exactly what the full paths give.
CONSTANTS = make_core_params(load_mission("realistic")).constants


@pytest.fixture(scope="module")
def monkeypatch_module():
    """A monkeypatch for use inside hypothesis examples (function-scoped fixtures are not reset per
    example)."""
    with pytest.MonkeyPatch.context() as patch:
        yield patch


# NED z around the two lines (out of reach below floor - r_bar, back above floor - r_bar / 2), the lines
# themselves and NaN
z_near_the_floor = st.one_of(
    st.floats(-6.0, 0.0),
    st.sampled_from([float(CONSTANTS.reach_z_ned_m), float(CONSTANTS.reach_back_z_ned_m), float("nan")]),
)


@settings(max_examples=300, deadline=None)
@given(
    rows=st.lists(
        st.tuples(z_near_the_floor, st.integers(0, 300), st.booleans(), st.booleans()), min_size=1, max_size=5
    )
)
def test_the_within_reach_shortcut_changes_nothing(rows, monkeypatch_module) -> None:
    z, previous, valid, protect = (np.array(column) for column in zip(*rows, strict=True))
    previous = previous.astype(np.int64)
    position = np.zeros((len(rows), 3))
    position[:, 2] = z
    zeros = np.zeros_like(position)
    est = Estimate(valid, position, zeros, np.zeros((len(rows), 6, 6)), zeros, np.ones((len(rows), 2), bool))
    fast = core._steps_out_of_reach(CONSTANTS, previous, est, protect)
    with monkeypatch_module.context() as m:
        m.setattr(core, "_within_reach", lambda *a: False)
        full = core._steps_out_of_reach(CONSTANTS, previous, est, protect)
    np.testing.assert_array_equal(fast, full)
    assert fast.dtype == full.dtype == np.int64


@settings(max_examples=200, deadline=None)
@given(
    rows=st.lists(
        st.tuples(st.sampled_from([PROTECT, MONITOR, TAKEDOWN]), st.booleans()), min_size=1, max_size=5
    )
)
def test_the_flown_zone_is_the_decided_zone_less_the_held_rows(rows) -> None:
    # with or without rows in Omega3 (the shortcut when there are none): held = Omega3 and not authorised,
    # flown = zone - held (int64), in the take-down = flown Omega3
    zone = np.array([r[0] for r in rows], dtype=np.int64)
    authorised = np.array([r[1] for r in rows])
    held, flown, in_takedown, any_takedown = core._flown_zone(CONSTANTS, zone, authorised)
    expected_held = (zone == TAKEDOWN) & ~authorised
    np.testing.assert_array_equal(held, expected_held)
    np.testing.assert_array_equal(flown, zone - expected_held)
    np.testing.assert_array_equal(in_takedown, zone - expected_held == TAKEDOWN)
    assert held.dtype == in_takedown.dtype == bool and flown.dtype == np.int64
    assert any_takedown == bool(np.any(in_takedown))


def _record_fields(obj, prefix=""):
    if dataclasses.is_dataclass(obj):
        for f in dataclasses.fields(obj):
            if f.init:
                yield from _record_fields(getattr(obj, f.name), prefix + f.name + ".")
    else:
        yield prefix, obj


@pytest.mark.parametrize("kind", ["kf", "ekf", "tpe"])
def test_each_row_of_a_mixed_batch_is_bit_for_bit_the_row_flown_alone(kind: str) -> None:
    # A batch of rows in different situations takes the step's full paths; each row alone takes the
    # shortcuts of a batch of one (one zone, nothing acting): the same numbers in every field of the state
    # and the outputs, every tick.
    m = load_mission("realistic", [f"estimator.kind={kind}"])
    params = make_core_params(m)
    # far (Omega1, approaching), in z3 (Omega2), in z2 (Omega3), near the floor, in z2 not authorised
    t2 = np.array(
        [[60.0, 40.0, -20.0], [20.0, 10.0, -8.0], [8.0, 3.0, -10.0], [20.0, 10.0, -1.0], [9.0, -4.0, -9.0]]
    )
    t2_velocity = np.zeros_like(t2)
    t2_velocity[0], t2_velocity[2], t2_velocity[3] = [-1.0, -0.5, 0.1], [0.2, 0.0, 0.0], [0.0, 0.3, 0.0]
    authorised = np.array([True, True, True, True, False])
    b = len(t2)
    p = np.array([m.guardians.start_ned_m] * b, float)
    rng = np.random.default_rng(5)
    batch_state = make_initial_state(params, b)
    solo_states = [make_initial_state(params, 1) for _ in range(b)]
    for k in range(300):
        ranges = np.linalg.norm(p - t2[:, None, :], axis=-1) + rng.normal(0.0, 0.05, (b, 2))
        valid = rng.random((b, 2)) > 0.05
        t1 = np.full((b, 3), 0.02 * k)
        inputs = CoreInputs(k, p.copy(), ranges, valid, t1, authorised)
        batch_state, batch_out = core_step(params, batch_state, inputs)
        batch_fields = list(_record_fields(batch_state)) + list(_record_fields(batch_out))
        for i in range(b):
            row = slice(i, i + 1)
            solo_inputs = CoreInputs(k, p[row].copy(), ranges[row], valid[row], t1[row], authorised[row])
            solo_states[i], solo_out = core_step(params, solo_states[i], solo_inputs)
            solo_fields = list(_record_fields(solo_states[i])) + list(_record_fields(solo_out))
            for (name, whole), (_, alone) in zip(batch_fields, solo_fields, strict=True):
                if isinstance(whole, np.ndarray):
                    assert whole.dtype == alone.dtype, (k, i, name)
                    np.testing.assert_array_equal(whole[row], alone, err_msg=f"step {k} row {i} {name}")
                else:
                    assert whole == alone, (k, i, name)
        p = p + params.dt_s * batch_out.velocity_setpoint_ned_m_s
        t2 = t2 + params.dt_s * t2_velocity


def test_time_to_go_zones_bring_a_fast_target_in_as_early_as_one_at_the_reference_speed() -> None:
    from types import SimpleNamespace

    mission = load_mission("realistic", ["zones.closing_speed_m_s=1.0", "estimator.v_check_m_s=6.0"])
    params = make_core_params(mission)
    z1 = mission.zones.z1_m  # 6 m
    state = dataclasses.replace(
        make_initial_state(params, 5), has_target1_prev=np.ones(5, bool), target1_prev_ned_m=np.zeros((5, 3))
    )
    virtual_t1 = np.zeros((5, 3))
    distance = np.array([30.0, 30.0, 30.0, 30.0, 4.0])
    position = distance[:, None] * np.array([[1.0, 0.0, 0.0]])
    # closing at 3 m/s, 0.5 m/s (slower than the reference), receding, 10 m/s (beyond v_check), inside z1
    speed = np.array([3.0, 0.5, -2.0, 10.0, 3.0])
    est = SimpleNamespace(position_ned_m=position, velocity_ned_m_s=-speed[:, None] * np.array([[1.0, 0, 0]]))
    out = core._time_to_go_distance_m(params, state, est, virtual_t1, np.zeros((5, 3)), distance)
    np.testing.assert_allclose(out, [z1 + 24.0 / 3.0, 30.0, 30.0, z1 + 24.0 / 6.0, 4.0])
    # off (the paper's distances) by default
    assert make_core_params(load_mission("paper")).zone_closing_speed_m_s == 0.0


def test_takedown_lead_centres_the_closing_orbit_ahead_and_fades_with_the_radius() -> None:
    def fly(overrides):
        mission = load_mission("paper", ["estimator.kind=kf", *overrides])
        params = make_core_params(mission)
        state = make_initial_state(params, 1)
        p = np.array([mission.guardians.start_ned_m], float)
        t1, t2 = np.zeros((1, 3)), np.array([[0.0, 6.0, -5.0]])  # Omega3 of the paper's zones
        for k in range(30):
            state, out = core_step(params, state, _inputs(k, p, t2, t1, True))
            p = p + params.dt_s * out.velocity_setpoint_ned_m_s
            t2 = t2 + params.dt_s * np.array([[0.5, 0.0, 0.2]])
        return params, state, out

    _, _, base = fly([])
    params, state, lead = fly(["control.takedown_lead_s=2.0"])
    assert base.flown_zone[0] == lead.flown_zone[0] == TAKEDOWN
    np.testing.assert_array_equal(base.orbit_centre_ned_m, base.target2.position_ned_m)  # the paper: on it
    fade = (state.r3_m[0] - params.r_bar_m) / (params.r2_m - params.r_bar_m)
    assert 0.0 < fade < 1.0
    expected = lead.target2.position_ned_m + 2.0 * fade * lead.target2.velocity_ned_m_s
    np.testing.assert_allclose(lead.orbit_centre_ned_m, expected, atol=1e-12)


def test_the_uncertainty_phase_law_turns_at_its_rate_around_target2_and_stays_fixed_around_target1() -> None:
    paper = ["estimator.kind=kf"]
    law = [*paper, "control.formation_phase_law=uncertainty", "control.formation_phase_sigma_m=0.01"]
    fixed_state, _ = _fly(load_mission("paper", paper), 40)
    state, outs = _fly(load_mission("paper", law), 40)
    assert outs[-1].flown_zone[0] != PROTECT
    np.testing.assert_array_equal(fixed_state.formation_phase_rad, [np.pi])  # the paper's law: fixed
    mission = load_mission("paper", law)
    params = make_core_params(mission)
    turned = np.pi - state.formation_phase_rad[0]
    # sigma across well above 0.01 m: the phase heads for 90 deg, at most the rate per step
    rate_step = np.radians(mission.control.formation_phase_rate_deg_s) * params.dt_s
    assert 0.0 < turned <= 40 * rate_step + 1e-12
    # guardian 1's offset is the shape vector at the flown phase (guardian 2 keeps phase 0)
    o = outs[-1].offset_next_ned_m[0]
    bearing = np.arctan2(o[:, 0], o[:, 1])  # zeta = [sin, cos, .]
    between = (bearing[0] - bearing[1]) % (2 * np.pi)
    np.testing.assert_allclose(between, state.formation_phase_rad[0], atol=1e-9)
    np.testing.assert_allclose(np.hypot(o[0, 0], o[0, 1]), np.hypot(o[1, 0], o[1, 1]), rtol=1e-12)
    far = (60.0, 60.0, -3.0)  # beyond z3: around Target 1 the law flies the fixed phase
    _, far_law = _fly(load_mission("paper", law), 40, t2_start=far)
    _, far_fixed = _fly(load_mission("paper", paper), 40, t2_start=far)
    assert far_law[-1].flown_zone[0] == PROTECT
    np.testing.assert_array_equal(far_law[-1].offset_next_ned_m, far_fixed[-1].offset_next_ned_m)
