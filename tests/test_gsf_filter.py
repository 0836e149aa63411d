"""The Gaussian-sum estimator (companion.core.gsf_filter, estimator kind "gsf")."""

from __future__ import annotations

import numpy as np

from companion.core.estimators import Observation, estimator_step, make_estimator_state
from companion.core.gsf_filter import COMPONENTS, RING_MAX_RANGE_M
from companion.core.step import make_core_params
from companion.mission import load_mission


def _params(*overrides: str):
    return make_core_params(load_mission("realistic", list(overrides))).estimator


def _run(params, steps: int, seed: int, target_of_t, radius_m: float, centre_of_t=None, sigma_m=0.05):
    """Two guardians opposite each other on an orbit of ``radius_m`` (20 s period, a small vertical term)
    around ``centre_of_t(t)`` (Target 2 itself by default), ranges with ``sigma_m`` noise; returns
    (target, estimate, state) per step."""
    rng = np.random.default_rng(seed)
    state = make_estimator_state(params, 1)
    out = []
    for k in range(steps):
        t = k * params.dt_s
        target = target_of_t(t)
        centre = target if centre_of_t is None else centre_of_t(t)
        angle = 2.0 * np.pi * t / 20.0
        offsets = [
            radius_m * np.array([np.sin(angle + a), np.cos(angle + a), 0.15 * np.cos(t + a)])
            for a in (np.pi, 0.0)
        ]
        guardians = np.stack([centre + o for o in offsets])[None]
        ranges = np.linalg.norm(guardians - target, axis=-1) + rng.normal(0.0, sigma_m, (1, 2))
        obs = Observation(guardians, ranges, np.ones((1, 2), dtype=bool), None)
        state, est = estimator_step(params, state, obs)
        out.append((target, est, state))
    return out


def _straight(t: float) -> np.ndarray:
    return np.array([40.0 - 1.0 * t, 0.0, -10.0])


def test_far_off_the_gsf_is_the_kf() -> None:
    """Both ranges beyond RING_MAX_RANGE_M: every component takes the kf's prediction and varpi update, so
    the components stay one and the estimate is the kf's."""
    kf = _params("estimator.kind=kf", "estimator.gate_sigma=0")
    gsf = _params("estimator.kind=gsf", "estimator.gate_sigma=0")
    far_centre = lambda t: _straight(t) + np.array([-25.0, 0.0, 0.0])  # noqa: E731 - the guardians 25 m short
    a = _run(kf, 200, 3, _straight, 4.0, far_centre)
    b = _run(gsf, 200, 3, _straight, 4.0, far_centre)
    for (_, ea, _), (_, eb, state) in zip(a, b, strict=True):
        np.testing.assert_allclose(eb.position_ned_m, ea.position_ned_m, atol=1e-9)
        np.testing.assert_allclose(eb.velocity_ned_m_s, ea.velocity_ned_m_s, atol=1e-9)
        np.testing.assert_allclose(eb.covariance, ea.covariance, atol=1e-9)
        assert np.all(state.model_position_ned_m[0] == state.model_position_ned_m[0, 0])
    ranges = [np.linalg.norm(far_centre(k * kf.dt_s) - _straight(k * kf.dt_s)) for k in range(200)]
    assert min(ranges) - 4.0 > RING_MAX_RANGE_M


def test_near_the_components_spread_round_the_circle_and_the_weights_stay_a_distribution() -> None:
    """Within reach the estimate is split round the intersection circle: COMPONENTS distinct components,
    weights non-negative and summing to one at every step."""
    gsf = _params("estimator.kind=gsf")
    off_axis = lambda t: np.array([0.0, 0.0, -10.0])  # noqa: E731 - a still Target 2 ...
    centre = lambda t: np.array([1.5, 0.0, -10.0])  # noqa: E731 - ... 1.5 m off the orbit's centre
    run = _run(gsf, 60, 4, off_axis, 0.5, centre)
    for _, _, state in run:
        w = state.model_probability[0]
        assert w.shape == (COMPONENTS,)
        assert np.all(w >= 0.0)
        np.testing.assert_allclose(w.sum(), 1.0, atol=1e-12)
    positions = run[-1][2].model_position_ned_m[0]
    assert len({tuple(np.round(p, 6)) for p in positions}) == COMPONENTS


def test_a_target_off_the_baseline_stays_covered_by_a_component() -> None:
    """The take-down's case (issue 16): the guardians orbit 0.5 m round a point 1.5 m from a still Target 2,
    at its height. Two ranges then say "on a circle of radius 1.5 m round the baseline"; the components
    cover that circle, so one of them stays near Target 2 most of the time (the estimate itself need not: with
    the baseline level, the points above and below it look alike and two components share the weight)."""
    off_axis = lambda t: np.array([0.0, 0.0, -10.0])  # noqa: E731
    centre = lambda t: np.array([1.5, 0.0, -10.0])  # noqa: E731
    run = _run(_params("estimator.kind=gsf"), 300, 5, off_axis, 0.5, centre)
    components = [(tgt, state.model_position_ned_m[0]) for tgt, _, state in run[20:]]
    nearest = [np.min(np.linalg.norm(positions - tgt, axis=-1)) for tgt, positions in components]
    # measured (seed 5): median 0.23 m, 90th percentile 0.52 m, worst 1.13 m (a respawn's first steps)
    assert np.median(nearest) < 0.3
    assert np.quantile(nearest, 0.9) < 0.6


def test_mission_accepts_the_gsf() -> None:
    mission = load_mission("realistic", ["estimator.kind=gsf"])
    assert mission.estimator.kind == "gsf"
