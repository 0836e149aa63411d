"""kf/ekf against gross range outliers: the range screen and the gate lock-out restart."""

from __future__ import annotations

import math

import numpy as np
import pytest
from test_estimators import _params as estimator_params

from companion.core.estimators import (
    EstimatorParams,
    Observation,
    _screen_ranges,
    estimator_step,
    make_estimator_state,
)

DT = 0.05  # 20 Hz, as the dry run
SIGMA = 0.05
START = np.array([30.0, 10.0, -12.0])


def _params(kind: str = "kf", **kw) -> EstimatorParams:
    """The dry run's kf/ekf settings (missions/dryrun.toml) at 20 Hz."""
    dryrun = dict(
        dt_s=DT,
        v_check_m_s=3.0,
        process_accel_m_s2=0.3,
        initial_position_sigma_m=50.0,
        initial_velocity_sigma_m_s=3.0,
        gate_sigma=4.0,
        range_rate_bound_m_s=13.3,  # v_check + the dry run's guardian speed limit (core.make_core_params)
        gate_lockout_steps=10,  # the mission default
    )
    return estimator_params(kind, SIGMA, **(dryrun | kw))


def _target(k: int, velocity_ned_m_s: np.ndarray) -> np.ndarray:
    return START + k * DT * velocity_ned_m_s


def _guardians(k: int, target: np.ndarray, batch: int) -> np.ndarray:
    """Two guardians on opposite sides of the target, 4 m out, one turn in 20 s, bobbing 1 m in 4 s."""
    angle = 2.0 * math.pi * k * DT / 20.0
    bob = math.cos(2.0 * math.pi * k * DT / 4.0)
    offset = np.array([4.0 * math.cos(angle), 4.0 * math.sin(angle), bob])
    p = np.stack([target + offset, target - offset])
    return np.broadcast_to(p, (batch, 2, 3)).copy()


def _fly(params, steps, batch, outlier_p, velocity=(0.0, 0.0, 0.0), seed=0, state=None, start_step=0):
    """Run ``steps`` steps with ``outlier_p`` of the ranges off by N(0, 30 m) (as sitl.world.model); returns
    (state, error per step (steps, batch))."""
    rng = np.random.default_rng(seed)
    v = np.asarray(velocity, dtype=float)
    state = make_estimator_state(params, batch) if state is None else state
    errors = np.empty((steps, batch))
    for i in range(steps):
        k = start_step + i
        t2 = _target(k, v)
        p = _guardians(k, t2, batch)
        ranges = np.linalg.norm(p - t2, axis=-1) + SIGMA * rng.standard_normal((batch, 2))
        outlier = rng.random((batch, 2)) < outlier_p
        ranges = np.abs(ranges + np.where(outlier, rng.normal(0.0, 30.0, (batch, 2)), 0.0))
        obs = Observation(p, ranges, np.ones((batch, 2), bool), np.zeros(batch, bool))
        state, est = estimator_step(params, state, obs)
        errors[i] = np.linalg.norm(est.position_ned_m - t2, axis=-1)
    return state, errors


MOVING = (-1.2, -0.8, 0.4)  # 1.5 m/s


@pytest.mark.parametrize(("kind", "velocity"), [("kf", (0.0, 0.0, 0.0)), ("kf", MOVING), ("ekf", MOVING)])
def test_a_quarter_of_gross_outliers_neither_wrecks_nor_locks_out_the_estimate(kind, velocity) -> None:
    """100 runs of 30 s with 25 % of the ranges off by N(0, 30 m), static and 1.5 m/s targets: every run
    ends within 1 m, 95 % stay within 1 m for the last 10 s (a restart after a lock-out is a short
    excursion). With the gate alone (no screen, no restart) over a third of the runs end 10 m off."""
    _, errors = _fly(_params(kind), 600, 100, 0.25, velocity, seed=4)
    worst_last_10_s = errors[400:].max(axis=0)
    assert errors[-1].max() < 1.0
    assert np.mean(worst_last_10_s < 1.0) >= 0.95
    assert np.median(worst_last_10_s) < 0.6
    gate_alone = _params(kind, range_rate_bound_m_s=0.0, gate_lockout_steps=0)
    _, unscreened = _fly(gate_alone, 600, 100, 0.25, velocity, seed=4)
    assert (unscreened[-1] > 10.0).sum() >= 35


def test_without_outliers_the_screen_changes_little() -> None:
    _, screened = _fly(_params(), 300, 100, 0.0, seed=4)
    _, plain = _fly(_params(range_rate_bound_m_s=0.0), 300, 100, 0.0, seed=4)
    rmse = [float(np.sqrt(np.mean(e[100:] ** 2))) for e in (screened, plain)]
    assert rmse[0] == pytest.approx(rmse[1], rel=0.05)


def test_the_screen_uses_a_reading_confirmed_by_one_of_the_two_before_and_cannot_lock_out() -> None:
    """70 (nothing to compare with: used), 10 (70 before it, nothing two back: refused), 10.01 (confirmed
    by 10), 40 (refused), 10.03 (confirmed two back by 10.01), a gap, 10.02 (confirmed by 10.03 two
    steps back): an outlier, even the first reading, does not lock the screen out."""
    params = _params()
    seen = make_estimator_state(params, 1).ranges_seen
    p = _guardians(0, START, 1)
    used = []
    for value in (70.0, 10.0, 10.01, 40.0, 10.03, math.nan, 10.02):
        valid = np.array([[not math.isnan(value), True]])
        obs = Observation(p, np.array([[value, 10.0]]), valid, np.zeros(1, bool))
        ok, _, seen = _screen_ranges(params, seen, obs)
        used.append(bool(ok[0, 0]))
    assert used == [True, False, True, False, True, False, True]


def test_the_screen_refuses_a_frozen_range_the_third_identical_reading_on() -> None:
    """A false constant range (a frozen sensor): the first two identical readings pass as before (the
    second is confirmed by the first), every later one is refused, and it is not taken for a jump; a
    reading with noise again is used once it is confirmed."""
    params = _params()
    seen = make_estimator_state(params, 1).ranges_seen
    p = _guardians(0, START, 1)
    used, jumps = [], []
    for value in (6.02, 1.0, 1.0, 1.0, 1.0, 1.0, 6.01, 6.03):
        obs = Observation(p, np.array([[value, 6.0]]), np.ones((1, 2), bool), np.zeros(1, bool))
        ok, jump, seen = _screen_ranges(params, seen, obs)
        used.append(bool(ok[0, 0]))
        jumps.append(bool(jump))
    assert used == [True, False, True, False, False, False, False, True]
    assert not any(jumps[3:])


def _thrown_off(state):
    """The estimate moved 14 m (along the baseline too, which the ranges see) with its covariance kept."""
    moved = state.position_ned_m + np.array([10.0, 10.0, 0.0])
    return type(state)(**{**state.__dict__, "position_ned_m": moved})


def test_a_gate_lock_out_restarts_from_the_current_pair_and_recovers() -> None:
    """A converged filter is thrown 14 m off with its small covariance kept (a drifted prediction): the
    gate then refuses every good pair. With the restart it starts again from the pair (as at the start)
    and is within 0.6 m over the last 5 of 15 s; without, it is still refusing, 14 m off."""
    batch = 20
    for lockout, recovers in ((10, True), (0, False)):
        params = _params(gate_lockout_steps=lockout)
        state, errors = _fly(params, 300, batch, 0.0, seed=5)
        assert errors[-1].max() < 0.3
        state = _thrown_off(state)
        refused_before = state.rejected_count.copy()
        state, errors = _fly(params, 300, batch, 0.0, seed=6, state=state, start_step=300)
        refused = state.rejected_count - refused_before
        if recovers:
            assert np.all(refused >= 10)  # it did lock out first
            assert errors[200:].max() < 0.6
            assert np.all(state.refused_in_row == 0)  # and accepts again
        else:
            assert errors[-1].min() > 10.0
            assert np.all(refused >= 290)  # of 300 good pairs


def test_steps_without_a_pair_neither_add_to_nor_reset_the_refusal_count() -> None:
    params = _params(gate_lockout_steps=0)
    state, _ = _fly(params, 200, 1, 0.0, seed=7)
    state = _thrown_off(state)
    counts = []
    for k in range(200, 206):
        t2 = _target(k, np.zeros(3))
        p = _guardians(k, t2, 1)
        ranges = np.linalg.norm(p - t2, axis=-1)
        valid = np.array([[True, k % 2 == 0]])  # every other step one range only: no pair
        state, _ = estimator_step(params, state, Observation(p, ranges, valid, np.zeros(1, bool)))
        counts.append(int(state.refused_in_row[0]))
    assert counts == [1, 1, 2, 2, 3, 3]


@pytest.mark.parametrize("gap_steps", [0, 8])
def test_a_range_that_jumps_and_stays_off_is_not_restarted_on(gap_steps: int) -> None:
    """One sensor suddenly reads 8 m long for good (a fault; ``gap_steps`` refused by the service's own
    range check first, as at 20 m/s): no restart, the refusals run on past the health failsafe's 40."""
    params = _params()
    state, _ = _fly(params, 300, 1, 0.0, seed=8)
    counts = []
    for k in range(300, 300 + gap_steps + 60):
        t2 = _target(k, np.zeros(3))
        p = _guardians(k, t2, 1)
        ranges = np.linalg.norm(p - t2, axis=-1) + np.array([[8.0, 0.0]])
        valid = np.array([[k >= 300 + gap_steps, True]])
        state, est = estimator_step(params, state, Observation(p, ranges, valid, np.zeros(1, bool)))
        counts.append(int(state.refused_in_row[0]))
    assert state.ranges_seen.jumped[0]
    assert max(counts) >= 40 and counts == sorted(counts)  # never reset: no restart, nothing accepted
    assert np.linalg.norm(est.position_ned_m[0] - _target(300 + gap_steps + 59, np.zeros(3))) < 1.0


def _screen_by_the_rules(params, seen, obs):
    """_screen_ranges's rules written out without its shortcuts: (used, jump, history)."""
    c = params.constants
    valid = obs.range_valid
    raw = np.where(valid, obs.range_m, np.nan)
    last_age, before_age = seen.last_age_steps + 1.0, seen.before_age_steps + 1.0
    near_last = np.abs(raw - seen.last_m) <= last_age * c.range_step_m + c.range_noise_m
    near_before = np.abs(raw - seen.before_m) <= before_age * c.range_step_m + c.range_noise_m
    frozen = (raw == seen.last_m) & (raw == seen.before_m)  # the third identical reading in a row
    confirmed = (near_last | near_before) & ~frozen
    jump = near_last & ~frozen & ~seen.last_confirmed & seen.before_confirmed
    used = confirmed | (np.isnan(seen.last_m) & valid)
    history = (
        np.where(valid, raw, seen.last_m),
        np.where(valid, 0.0, last_age),
        np.where(valid, seen.last_m, seen.before_m),
        np.where(valid, last_age, before_age),
        np.where(valid, confirmed, seen.last_confirmed),
        np.where(valid, seen.last_confirmed, seen.before_confirmed),
    )
    return used, jump, history


@pytest.mark.parametrize("seed", range(4))
def test_the_compiled_screen_follows_its_rules(seed: int) -> None:
    # random histories (NaN: no reading yet, ages, confirmed or not) and readings near, off or missing,
    # one row at a time (the shortcuts of a batch of one) and as one batch of 200
    rng = np.random.default_rng(seed)
    params = _params()
    b = 200
    last = rng.uniform(5.0, 40.0, (b, 2))
    last[rng.random((b, 2)) < 0.1] = np.nan
    seen = make_estimator_state(params, b).ranges_seen
    seen = type(seen)(
        last_m=last,
        last_age_steps=rng.integers(0, 4, (b, 2)).astype(float),
        before_m=last + rng.normal(0.0, 2.0, (b, 2)),
        before_age_steps=rng.integers(1, 6, (b, 2)).astype(float),
        last_confirmed=rng.random((b, 2)) < 0.8,
        before_confirmed=rng.random((b, 2)) < 0.8,
        jumped=rng.random(b) < 0.1,
    )
    near = np.nan_to_num(last, nan=20.0) + rng.normal(0.0, 0.2, (b, 2))
    ranges = np.where(rng.random((b, 2)) < 0.2, near + rng.normal(0.0, 30.0, (b, 2)), near)
    repeat = rng.random((b, 2)) < 0.15  # frozen: the last two readings and this one identical
    seen = type(seen)(**{**seen.__dict__, "before_m": np.where(repeat, last, seen.before_m)})
    ranges = np.where(repeat & ~np.isnan(last), last, ranges)
    valid = rng.random((b, 2)) > 0.1
    p = np.zeros((b, 2, 3))
    obs = Observation(guardian_position_ned_m=p, range_m=ranges, range_valid=valid, compensator_on=None)
    want_used, want_jump, want_history = _screen_by_the_rules(params, seen, obs)
    for rows in [slice(None)] + [slice(i, i + 1) for i in range(b)]:
        sub = type(seen)(**{k: v[rows] for k, v in seen.__dict__.items()})
        sub_obs = Observation(p[rows], ranges[rows], valid[rows], None)
        used, any_jump, history = _screen_ranges(params, sub, sub_obs)
        np.testing.assert_array_equal(used, want_used[rows])
        assert any_jump == bool(want_jump[rows].any())
        jumped = seen.jumped[rows] | want_jump[rows, 0] | want_jump[rows, 1]  # set where a sensor jumped
        np.testing.assert_array_equal(history.jumped, jumped)
        got = (
            history.last_m,
            history.last_age_steps,
            history.before_m,
            history.before_age_steps,
            history.last_confirmed,
            history.before_confirmed,
        )
        for g, w in zip(got, want_history, strict=True):
            np.testing.assert_array_equal(g, w[rows])
