"""MulticopterFleet (sitl.multicopter.model): the batch flown in place, as guardian sim flies it.

``fly(v, params, dt, k)`` must leave exactly (bit for bit) the state that ``k`` calls of ``step`` return, for
every field, with per-vehicle parameters, yaw setpoints and feed-forward, wind and gusts, attitude, and
vehicles that take off from and come back to the ground; the guardian gap it returns is the least over its
substeps; it never writes into the state it started from.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from sitl.multicopter.model import MulticopterFleet, Wind, make_state, step
from sitl.multicopter.params import MulticopterParams, stack_params

FIELDS = [f.name for f in dataclasses.fields(make_state(np.zeros((1, 3)), MulticopterParams.from_px4()))]


def _params_2x2() -> MulticopterParams:
    """Four vehicles, batch shape (2, 2), each with its own PX4 parameters."""
    overrides = [
        {},
        {"MPC_XY_VEL_P_ACC": 3.0, "MPC_VELD_LP": 0.0},
        {"MPC_TILTMAX_AIR": 25.0},
        {"MPC_THR_HOVER": 0.4},
    ]
    flat = stack_params([MulticopterParams.from_px4(o) for o in overrides])
    return MulticopterParams(**{n: getattr(flat, n).reshape(2, 2) for n in FIELDS_PARAMS})


FIELDS_PARAMS = [f.name for f in dataclasses.fields(MulticopterParams) if f.init]


def _assert_same(a, b) -> None:
    for name in FIELDS:
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)


def _commands(k: int) -> np.ndarray:
    """Setpoints that saturate the tilt and the speed, climb, sink into the ground and lift off again."""
    return np.array(
        [
            [[9.0 * np.sin(k / 7), 4.0, -2.0 if k < 30 else 1.5], [0.0, 15.0, 0.5]],
            [[-2.0, 1.0, -3.0 if k < 10 else 1.0], [3.0 * np.cos(k / 5), -6.0, 0.0]],
        ]
    )


@pytest.mark.parametrize("attitude", [True, False])
def test_fly_equals_repeated_steps_bit_for_bit(attitude: bool) -> None:
    params = _params_2x2()
    start = np.array([[[0.0, 0.0, -10.0], [5.0, 0.0, -0.3]], [[0.0, 3.0, 0.0], [-4.0, 1.0, -20.0]]])
    stepped = make_state(start, params, yaw_rad=np.array([[0.0, 1.0], [-2.0, 3.0]]))
    fleet = MulticopterFleet.of(stepped)
    yaw_sp = np.array([[1.0, np.nan], [-2.5, 0.5]])
    for k in range(60):
        v = _commands(k)
        setpoints = {"yaw_sp_rad": yaw_sp, "yawspeed_sp_rad_s": 0.2, "attitude": attitude}
        for _ in range(5):
            stepped = step(stepped, v, params, 0.004, **setpoints)
        fleet.fly(v, params, 0.004, 5, **setpoints)
        _assert_same(fleet.state, stepped)
    assert stepped.on_ground.any() and not stepped.on_ground.all()  # both cases were flown


def test_fly_with_wind_and_gusts_draws_as_step_does() -> None:
    params = MulticopterParams.from_px4()
    wind = Wind((2.0, -1.0, 0.2), gust_sigma_m_s=1.5, gust_correlation_s=1.0)
    start = make_state(np.array([[[0.0, 0.0, -10.0], [3.0, 0.0, -10.0]]] * 3), params)
    stepped, fleet = start, MulticopterFleet.of(start)
    rng_step, rng_fleet = np.random.default_rng(4), np.random.default_rng(4)
    for k in range(40):
        v = _commands(k)[:1].repeat(3, axis=0)
        for _ in range(3):
            stepped = step(stepped, v, params, 0.01, wind=wind, rng=rng_step)
        fleet.fly(v, params, 0.01, 3, wind=wind, rng=rng_fleet)
    _assert_same(fleet.state, stepped)
    mean_only = Wind((2.0, -1.0, 0.2))
    calm, stepped = MulticopterFleet.of(start), start
    calm.fly(v, params, 0.01, 3, wind=mean_only)  # no gusts: every substep in one compiled call
    for _ in range(3):
        stepped = step(stepped, v, params, 0.01, wind=mean_only)
    _assert_same(calm.state, stepped)


def test_pair_gap_is_the_least_squared_gap_over_the_substeps() -> None:
    params = MulticopterParams.from_px4()
    start = np.array([[[0.0, 0.0, -10.0], [2.0, 0.0, -10.0]], [[0.0, 0.0, -10.0], [0.0, 30.0, -10.0]]])
    stepped = make_state(start, params)
    fleet = MulticopterFleet.of(stepped)
    v = np.array([[[5.0, 0.0, 0.0], [-5.0, 0.0, 0.0]], [[0.0, 1.0, 0.0], [0.0, 1.0, 0.0]]])  # run 0 crosses
    for _ in range(10):
        least = np.full(2, np.inf)
        for _ in range(5):
            stepped = step(stepped, v, params, 0.02, attitude=False)
            gap = stepped.position_ned_m[:, 0] - stepped.position_ned_m[:, 1]
            least = np.minimum(least, np.vecdot(gap, gap))
        np.testing.assert_array_equal(fleet.fly(v, params, 0.02, 5, attitude=False, pair_gap=True), least)
    assert fleet.fly(v, params, 0.02, 1) is None
    with pytest.raises(ValueError, match=r"pair_gap needs a batch shape \(B, 2\), not \(4,\)"):
        MulticopterFleet.of(make_state(np.zeros((4, 3)) - 5.0, params)).fly(v[0], params, 0.02, pair_gap=True)


def test_the_fleet_never_writes_into_the_state_it_started_from() -> None:
    params = MulticopterParams.from_px4()
    start = make_state(np.array([[0.0, 0.0, -10.0], [1.0, 2.0, -5.0]]), params)
    kept = {name: np.array(getattr(start, name), copy=True) for name in FIELDS}
    fleet = MulticopterFleet.of(start)
    fleet.fly(np.array([[3.0, 0.0, 0.0], [0.0, -2.0, 1.0]]), params, 0.02, 7)
    for name in FIELDS:
        np.testing.assert_array_equal(getattr(start, name), kept[name], err_msg=name)
    assert not np.array_equal(fleet.position_ned_m, start.position_ned_m)
    np.testing.assert_array_equal(fleet.position_ned_m, fleet.state.position_ned_m)
