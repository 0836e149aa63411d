"""Estimators of Target 2: the Cramér-Rao bound, noise-free convergence, dropouts, gating."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.core import estimators
from companion.core.cv_filter import displacement_rows
from companion.core.encirclement import OrbitParams, guardian_offsets_ned_m
from companion.core.estimators import EstimatorParams, Observation, estimator_step, make_estimator_state
from companion.core.geometry import clamp_norm

DT = 0.1
ORBIT = OrbitParams(-0.001, (math.pi / 40) / DT, (math.pi / 8) / DT, 0.3, math.pi)  # the paper's orbit
TARGET = np.array([2.0, -1.0, -5.0])


def _params(kind: str, sigma: float, **kw) -> EstimatorParams:
    base = dict(
        kind=kind,
        dt_s=DT,
        range_sigma_m=sigma,
        v_check_m_s=2.0,
        forgetting_factor=0.45,
        compensator_delay_steps=0,
        rls_initial_gain=1.0,
        process_accel_m_s2=1e-4,
        initial_position_sigma_m=30.0,
        initial_velocity_sigma_m_s=1e-4,
        gate_sigma=0.0,
    )
    base.update(kw)
    return EstimatorParams(**base)


def _guardians(k: int, batch: int, radius: float = 3.0) -> np.ndarray:
    return TARGET + guardian_offsets_ned_m(ORBIT, np.full((batch, 2), radius), k * DT)


def _run(params: EstimatorParams, steps: int, batch: int, sigma: float, seed: int = 0):
    rng = np.random.default_rng(seed)
    state = make_estimator_state(params, batch)
    for k in range(steps):
        p = _guardians(k, batch)
        true_range = np.linalg.norm(p - TARGET, axis=-1)
        obs = Observation(
            p,
            true_range + sigma * rng.standard_normal((batch, 2)),
            np.ones((batch, 2), bool),
            np.zeros(batch, bool),
        )
        state, est = estimator_step(params, state, obs)
    return state, est


def _crb_position_rmse(steps: int, sigma: float) -> float:
    """sqrt(trace(J^-1)) for a static target: raw-range Fisher information plus the filter's prior."""
    info = np.eye(3) / 30.0**2
    for k in range(1, steps):  # the first pair initialises the filter and is not used as an update
        p = _guardians(k, 1)[0]
        for i in range(2):
            u = (TARGET - p[i]) / np.linalg.norm(TARGET - p[i])
            info += np.outer(u, u) / sigma**2
    return float(np.sqrt(np.trace(np.linalg.inv(info))))


@pytest.mark.parametrize("kind", ["kf", "ekf"])
def test_static_target_reaches_the_cramer_rao_bound_within_20_percent(kind: str) -> None:
    sigma, steps, batch = 0.05, 80, 800  # one full orbit at r = 3 (paper-notes: bound 0.021 m)
    bound = _crb_position_rmse(steps, sigma)
    assert 0.015 < bound < 0.03
    _, est = _run(_params(kind, sigma), steps, batch, sigma, seed=1)
    rmse = float(np.sqrt(np.mean(np.sum((est.position_ned_m - TARGET) ** 2, axis=1))))
    assert 0.8 * bound <= rmse <= 1.2 * bound, (rmse, bound)


@pytest.mark.parametrize("kind", ["tpe", "kf", "ekf"])
def test_noise_free_static_target_is_found(kind: str) -> None:
    _, est = _run(_params(kind, 1e-3), 120, 1, 0.0)
    assert np.all(est.valid)
    assert np.linalg.norm(est.position_ned_m[0] - TARGET) < 1e-3


def test_covariance_is_symmetric_positive_definite_for_every_estimator() -> None:
    for kind in ("tpe", "kf", "ekf"):
        _, est = _run(_params(kind, 0.05), 50, 4, 0.05)
        cov = est.covariance
        np.testing.assert_allclose(cov, np.swapaxes(cov, 1, 2), atol=1e-12)
        assert np.all(np.linalg.eigvalsh(cov) > 0)


def test_missing_ranges_mean_predict_only() -> None:
    params = _params("kf", 0.05, initial_velocity_sigma_m_s=1.0, process_accel_m_s2=1.0)
    state, est = _run(params, 30, 1, 0.05)
    before = est.position_ned_m.copy() + DT * est.velocity_ned_m_s
    trace_before = np.trace(est.covariance[0])
    p = _guardians(30, 1)
    obs = Observation(p, np.full((1, 2), np.nan), np.zeros((1, 2), bool), np.zeros(1, bool))
    state, est = estimator_step(params, state, obs)
    np.testing.assert_allclose(est.position_ned_m, before, atol=1e-12)
    assert np.trace(est.covariance[0]) > trace_before
    assert np.all(np.isfinite(est.position_ned_m))


@pytest.mark.parametrize("kind", ["kf", "ekf"])
def test_gate_refuses_a_gross_outlier(kind: str) -> None:
    # an outlier in row 0 of two: counted there only, the estimate kept; a clean step counts nothing
    params = _params(kind, 0.05, gate_sigma=4.0)
    state, _est = _run(params, 60, 2, 0.05)
    before = state.rejected_count.copy()
    p = _guardians(60, 2)
    ranges = np.linalg.norm(p - TARGET, axis=-1)
    outlier = ranges.copy()
    outlier[0, 0] += 5.0
    state2, est2 = estimator_step(params, state, Observation(p, outlier, np.ones((2, 2), bool), None))
    assert state2.rejected_count[0] >= before[0] + 1 and state2.rejected_count[1] == before[1]
    assert np.linalg.norm(est2.position_ned_m[0] - TARGET) < 0.1
    state3, _est = estimator_step(params, state2, Observation(p, ranges, np.ones((2, 2), bool), None))
    np.testing.assert_array_equal(state3.rejected_count, state2.rejected_count)
    assert state3.rejected_count.dtype == np.int64


def test_tpe_compensator_moves_the_prediction_only_when_switched_on() -> None:
    params = _params("tpe", 0.01)
    state, _ = _run(params, 40, 1, 0.0)
    shifted = TARGET + np.array([0.1, 0.0, 0.0])  # the target (and the circle centre) moves 0.1 m
    p = _guardians(40, 1) + np.array([0.1, 0.0, 0.0])
    ranges = np.linalg.norm(p - shifted, axis=-1)
    for on, expect in ((False, 0.0), (True, 0.1)):
        obs = Observation(p, ranges, np.ones((1, 2), bool), np.array([on]))
        _, est = estimator_step(params, state, obs)
        assert est.displacement_m[0, 0] == pytest.approx(expect, abs=1e-6)



@pytest.fixture(scope="module")
def monkeypatch_module():
    """A monkeypatch for use inside hypothesis examples (function-scoped fixtures are not reset per
    example)."""
    with pytest.MonkeyPatch.context() as patch:
        yield patch


# speeds around v_check = 2 m/s (|v| t on either side of v_check t), exactly on it, and NaN
speed_near_v_check = st.one_of(st.floats(-2.5, 2.5), st.sampled_from([2.0, -2.0, 0.0, -0.0, float("nan")]))


@settings(max_examples=300, deadline=None)
@given(
    rows=st.lists(st.tuples(*[speed_near_v_check] * 3), min_size=1, max_size=5),
    live=st.lists(st.booleans(), min_size=5, max_size=5),
)
def test_the_displacement_is_v_t_clamped_to_v_check_t_in_initialised_rows(rows, live) -> None:
    c = _params("kf", 0.05).constants
    velocity = np.array(rows, float)
    initialised = np.array(live[: len(rows)], bool)
    dt = float(c.dt)
    got = displacement_rows(velocity, initialised, dt, c.step_limit_m, c.step_limit_sq_inside_m2)
    want = clamp_norm(velocity * c.dt, c.step_limit)  # eq. (6c)'s saturation
    np.testing.assert_array_equal(got[~initialised], 0.0)
    np.testing.assert_allclose(got[initialised], want[initialised], rtol=1e-15, atol=0.0)
    unclamped = ((velocity * dt) ** 2).sum(axis=1) < c.step_limit_m**2 * (1.0 - 1e-9)
    np.testing.assert_array_equal(got[initialised & unclamped], (velocity * dt)[initialised & unclamped])


@settings(max_examples=200, deadline=None)
@given(rows=st.lists(st.tuples(st.booleans(), st.booleans(), st.booleans()), min_size=1, max_size=4))
def test_the_step_start_zeroes_missing_ranges_and_updates_live_rows_with_both(rows) -> None:
    # the shortcut (both ranges everywhere, every row live) and the full path alike: the ranges with missing
    # ones zeroed, live = initialised before this step, updating = live with both ranges
    valid = np.array([r[:2] for r in rows])
    initialised = np.array([r[2] for r in rows])
    params = _params("kf", 0.05)
    state = make_estimator_state(params, len(rows))
    state = dataclasses.replace(state, initialised=initialised)
    p = _guardians(3, len(rows))
    ranges = np.linalg.norm(p - TARGET, axis=-1)
    obs = Observation(p, ranges, valid, None)
    rng, state2, live, updating = estimators._start_cv_step(params, state, obs)
    np.testing.assert_array_equal(rng, np.where(valid, ranges, 0.0))
    np.testing.assert_array_equal(live, initialised)
    np.testing.assert_array_equal(updating, initialised & valid[:, 0] & valid[:, 1])
    np.testing.assert_array_equal(state2.initialised, initialised | (valid[:, 0] & valid[:, 1]))
    assert live.dtype == updating.dtype == bool
