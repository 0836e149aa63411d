"""The compiled kernels of the constant-velocity filter against the textbook matrix formulas."""

from __future__ import annotations

import numpy as np
import pytest

from companion.core.cv_filter import predict_rows, varpi_update_rows


def _random_rows(rng: np.random.Generator, batch: int):
    position = rng.normal(0.0, 10.0, (batch, 3))
    velocity = rng.normal(0.0, 2.0, (batch, 3))
    a = rng.normal(0.0, 1.0, (batch, 6, 6))
    cov = a @ a.swapaxes(1, 2) + np.eye(6)
    guardians = rng.normal(0.0, 10.0, (batch, 2, 3))
    return position, velocity, cov, guardians


def test_prediction_is_f_p_f_transpose_plus_q_in_the_live_rows_only() -> None:
    rng = np.random.default_rng(1)
    dt = 0.05
    position, velocity, cov, _ = _random_rows(rng, 9)
    q = np.diag(rng.uniform(0.01, 0.1, 6))
    live = rng.random(9) > 0.3
    f = np.eye(6)
    f[:3, 3:] = dt * np.eye(3)
    position_pred, cov_pred = predict_rows(position, velocity, cov, q, live, dt)
    for b in range(9):
        if live[b]:
            np.testing.assert_allclose(position_pred[b], position[b] + dt * velocity[b], rtol=1e-14)
            np.testing.assert_allclose(cov_pred[b], f @ cov[b] @ f.T + q, rtol=1e-12, atol=1e-12)
        else:
            assert np.array_equal(position_pred[b], position[b]) and np.array_equal(cov_pred[b], cov[b])


def test_varpi_update_is_the_kalman_update_with_h_minus_q12_and_its_variance() -> None:
    rng = np.random.default_rng(2)
    sigma = 0.05
    position, velocity, cov, guardians = _random_rows(rng, 9)
    target = position + rng.normal(0.0, 0.5, (9, 3))
    range_m = np.linalg.norm(guardians - target[:, None, :], axis=-1)
    update = rng.random(9) > 0.3
    s2 = sigma * sigma
    position_new, velocity_new, cov_new, refused = varpi_update_rows(
        position, velocity, cov, guardians, range_m, update, s2, 0.5 * s2 * s2, 0.0
    )
    assert not refused.any()  # no gate
    for b in range(9):
        q12 = guardians[b, 0] - guardians[b, 1]
        varpi = 0.5 * (range_m[b, 0] ** 2 - range_m[b, 1] ** 2 - q12 @ q12)  # paper eq. (4)
        h = np.concatenate([-q12, np.zeros(3)])
        predicted = -q12 @ (guardians[b, 1] - position[b])  # h x - q12^T p2, i.e. q12^T (p2 - s)
        innovation = varpi - (-predicted)
        var_varpi = s2 * (range_m[b, 0] ** 2 + range_m[b, 1] ** 2) + 0.5 * s2 * s2
        s = h @ cov[b] @ h + var_varpi
        gain = cov[b] @ h / s
        if update[b]:
            x = np.concatenate([position[b], velocity[b]]) + gain * innovation
            np.testing.assert_allclose(position_new[b], x[:3], rtol=1e-10, atol=1e-10)
            np.testing.assert_allclose(velocity_new[b], x[3:], rtol=1e-10, atol=1e-10)
            np.testing.assert_allclose(cov_new[b], cov[b] - s * np.outer(gain, gain), rtol=1e-10, atol=1e-10)
            assert np.array_equal(cov_new[b], cov_new[b].T)  # formed symmetrically
        else:
            assert np.array_equal(position_new[b], position[b]) and np.array_equal(cov_new[b], cov[b])


def test_the_gate_refuses_an_outlier_and_keeps_that_row() -> None:
    rng = np.random.default_rng(3)
    position, velocity, cov, guardians = _random_rows(rng, 2)
    range_m = np.linalg.norm(guardians - position[:, None, :], axis=-1)
    range_m[1, 0] += 50.0  # a gross outlier in row 1
    update = np.ones(2, dtype=bool)
    out = varpi_update_rows(position, velocity, cov, guardians, range_m, update, 0.0025, 3.125e-6, 9.0)
    assert out[3].tolist() == [False, True]
    assert np.array_equal(out[0][1], position[1]) and np.array_equal(out[2][1], cov[1])


def test_views_of_any_layout_are_taken_and_another_dtype_is_refused_not_compiled() -> None:
    rng = np.random.default_rng(4)
    position, velocity, cov, _ = _random_rows(rng, 4)
    wide = np.zeros((4, 6))
    wide[:, ::2] = position  # a strided view
    live = np.ones(8, dtype=bool)[::2]
    contiguous = predict_rows(position, velocity, cov, np.eye(6), live, 0.1)
    strided = predict_rows(wide[:, ::2], velocity, cov, np.eye(6), live, 0.1)
    assert all(np.array_equal(a, b) for a, b in zip(contiguous, strided, strict=True))
    with pytest.raises(TypeError):
        predict_rows(position.astype(np.float32), velocity, cov, np.eye(6), live, 0.1)
