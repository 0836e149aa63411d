"""The IMM estimator (companion.core.imm_filter, estimator kind "imm")."""

from __future__ import annotations

import dataclasses

import numpy as np

from companion.core.estimators import Observation, estimator_step, make_estimator_state
from companion.core.step import make_core_params
from companion.mission import load_mission


def _params(*overrides: str):
    return make_core_params(load_mission("realistic", list(overrides))).estimator


def _run(params, steps: int, seed: int, weave: bool = False):
    """Two guardians orbiting a Target 2 at 4 m, opposite or at 90 deg, ranges with realistic noise;
    returns the per-step estimates and the states."""
    rng = np.random.default_rng(seed)
    state = make_estimator_state(params, 1)
    out = []
    for k in range(steps):
        t = k * params.dt_s
        target = np.array([t * 1.0, 0.5 * np.sin(t) if weave else 0.0, -10.0])
        angle = 2.0 * np.pi * t / 20.0
        offsets = [np.array([4 * np.sin(angle + a), 4 * np.cos(angle + a), 0.3 * np.cos(3 * t + a)]) for a in
                   (np.pi, 0.0)]  # fmt: skip
        guardians = np.stack([target + o for o in offsets])[None]
        ranges = np.linalg.norm(guardians - target, axis=-1) + rng.normal(0.0, 0.05, (1, 2))
        obs = Observation(guardians, ranges, np.ones((1, 2), dtype=bool), None)
        state, est = estimator_step(params, state, obs)
        out.append((target, est, state))
    return out


def test_an_imm_of_two_identical_models_is_the_kf() -> None:
    kf = _params("estimator.kind=kf", "estimator.gate_sigma=0")
    imm = _params(
        "estimator.kind=imm", "estimator.gate_sigma=0", "estimator.imm_ring_update=false",
        f"estimator.manoeuvre_accel_m_s2={kf.process_accel_m_s2}",
    )  # fmt: skip
    for (_, a, _), (_, b, _) in zip(_run(kf, 200, 1), _run(imm, 200, 1), strict=True):
        np.testing.assert_allclose(b.position_ned_m, a.position_ned_m, atol=1e-9)
        np.testing.assert_allclose(b.velocity_ned_m_s, a.velocity_ned_m_s, atol=1e-9)
        np.testing.assert_allclose(b.covariance, a.covariance, atol=1e-9)


def test_model_probabilities_sum_to_one_and_a_weaving_target_raises_the_manoeuvring_one() -> None:
    params = _params("estimator.kind=imm", "estimator.manoeuvre_accel_m_s2=3.0")
    straight = _run(params, 400, 2)
    weaving = _run(dataclasses.replace(params), 400, 2, weave=True)
    for _, _, state in straight + weaving:
        np.testing.assert_allclose(state.model_probability.sum(axis=-1), 1.0, atol=1e-12)
    late_straight = np.mean([s.model_probability[0, 1] for _, _, s in straight[200:]])
    late_weaving = np.mean([s.model_probability[0, 1] for _, _, s in weaving[200:]])
    assert late_weaving > late_straight


def test_the_ring_update_lowers_the_error_across_the_baseline() -> None:
    with_ring = _params("estimator.kind=imm")
    without = _params("estimator.kind=imm", "estimator.imm_ring_update=false")
    errors = []
    for params in (with_ring, without):
        run = _run(params, 600, 3, weave=True)
        errors.append(np.sqrt(np.mean([np.sum((e.position_ned_m[0] - t) ** 2) for t, e, _ in run[200:]])))
    assert errors[0] < errors[1]
