"""The multicopter model (sitl.multicopter): PX4's velocity controller on a quadrotor airframe.

The velocity step response is checked against the closed loop computed from the controller's own gains
(a linearised analysis of the same PID, attitude lag, D filter and drag), not against a tuned number; then
the tilt saturation of a large step, the speed and yaw-rate limits, the hover equilibrium, batch
consistency and the refusal of bad parameters.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from companion.commands import cli
from companion.mission import load_mission
from sitl.multicopter.model import (
    GRAVITY_M_S2,
    MAX_STEP_S,
    Airframe,
    make_state,
    step,
    step_unpowered,
    velocity_step_lag_s,
)
from sitl.multicopter.params import PX4_MC_PARAMS, MulticopterParams, ParamError, stack_params
from sitl.sim.montecarlo import vehicle_params

DEFAULTS = MulticopterParams.from_px4()
AIRFRAME = Airframe()
START = np.array([[0.0, 0.0, -10.0]])


def _expm(a: np.ndarray) -> np.ndarray:
    """Matrix exponential by scaling and squaring of a Taylor series (numpy has none)."""
    squarings = max(0, math.ceil(math.log2(max(np.abs(a).sum(axis=1).max(), 1e-12))) + 1)
    scaled = a / (2.0**squarings)
    out, term = np.eye(len(a)), np.eye(len(a))
    for k in range(1, 20):
        term = term @ scaled / k
        out = out + term
    for _ in range(squarings):
        out = out @ out
    return out


def linear_step_response(params: MulticopterParams, airframe: Airframe, times_s: np.ndarray) -> np.ndarray:
    """Horizontal velocity after a unit velocity step, from the gains: the linearised closed loop.

    State (v, a, I, d): v' = a - k v (drag k = c / m); the thrust axis lags, a' = w_r (a_sp - a) with
    w_r = MC_ROLL_P; a_sp = P (1 - v) + I - D d; I' = I_gain (1 - v); d' = w_c (v' - d) the D term's low-pass
    at MPC_VELD_LP (w_c = 2 pi f). Unsaturated, MPC_THR_HOVER equal to the true hover thrust."""
    p, i, d = (float(params.MPC_XY_VEL_P_ACC), float(params.MPC_XY_VEL_I_ACC), float(params.MPC_XY_VEL_D_ACC))
    k = airframe.drag_n_per_m_s / airframe.mass_kg
    w_r, w_c = float(params.MC_ROLL_P), 2.0 * math.pi * float(params.MPC_VELD_LP)
    a = np.array(
        [
            [-k, 1.0, 0.0, 0.0],
            [-w_r * p, -w_r, w_r, -w_r * d],
            [-i, 0.0, 0.0, 0.0],
            [-w_c * k, w_c, 0.0, -w_c],
        ]
    )
    b = np.array([0.0, w_r * p, i, 0.0])
    # x(t) = A^-1 (e^{At} - I) b for a constant input from x(0) = 0
    a_inv = np.linalg.inv(a)
    return np.array([(a_inv @ (_expm(a * t) - np.eye(4)) @ b)[0] for t in times_s])


def fly(state, command, seconds: float, dt: float, params=DEFAULTS, **kw):
    trace = []
    for _ in range(round(seconds / dt)):
        state = step(state, np.asarray(command, dtype=float), params, dt, **kw)
        trace.append(state)
    return state, trace


def rise_and_overshoot(times_s: np.ndarray, v: np.ndarray, target: float) -> tuple[float, float]:
    i63 = int(np.argmax(v >= 0.632 * target))
    # linear interpolation of the 63 % crossing
    fraction = (0.632 * target - v[i63 - 1]) / (v[i63] - v[i63 - 1])
    t63 = times_s[i63 - 1] + fraction * (times_s[i63] - times_s[i63 - 1])
    return float(t63), float(v.max() / target - 1.0)


@pytest.mark.parametrize("dt", [0.002, MAX_STEP_S])
def test_velocity_step_follows_from_the_gains(dt: float) -> None:
    """A small step (no saturation) rises to 63 % and overshoots as the linearised loop of the same gains
    does; with the simulator's largest step (MAX_STEP_S, 50 Hz) within discretisation error."""
    step_m_s = 0.5
    _, trace = fly(make_state(START, DEFAULTS), [[step_m_s, 0.0, 0.0]], 6.0, dt)
    times = dt * np.arange(1, len(trace) + 1)
    v = np.array([s.velocity_ned_m_s[0, 0] for s in trace])
    t63, overshoot = rise_and_overshoot(times, v, step_m_s)
    fine = np.arange(0.0, 6.0, 0.002)
    lin_t63, lin_overshoot = rise_and_overshoot(fine, linear_step_response(DEFAULTS, AIRFRAME, fine), 1.0)
    tol_t, tol_o = (0.01, 0.003) if dt < 0.01 else (0.03, 0.01)
    assert abs(t63 - lin_t63) <= tol_t, (t63, lin_t63)
    assert abs(overshoot - lin_overshoot) <= tol_o, (overshoot, lin_overshoot)
    # and the loop is slower than its P term alone (1 / MPC_XY_VEL_P_ACC = 0.56 s), by the attitude lag
    assert lin_t63 > 1.0 / float(DEFAULTS.MPC_XY_VEL_P_ACC)


def test_velocity_step_lag_is_the_peak_position_deficit_of_the_linear_loop() -> None:
    """velocity_step_lag_s (what safety.velocity_lag_s stands for): the most the position falls behind an
    ideal vehicle's after a velocity step, per m/s, from the same linearised loop."""
    fine = np.arange(0.002, 15.0, 0.002)
    deficit = np.cumsum(1.0 - linear_step_response(DEFAULTS, AIRFRAME, fine)) * 0.002
    assert velocity_step_lag_s(DEFAULTS) == pytest.approx(float(deficit.max()), abs=0.01)


def test_step_response_moves_with_the_gains() -> None:
    """A stiffer P term answers faster, as the linear analysis says it must (not a number tuned in)."""
    stiff = MulticopterParams.from_px4({"MPC_XY_VEL_P_ACC": 3.0})
    fine = np.arange(0.0, 6.0, 0.002)
    for params in (DEFAULTS, stiff):
        _, trace = fly(make_state(START, params), [[0.5, 0.0, 0.0]], 6.0, 0.002, params)
        v = np.array([s.velocity_ned_m_s[0, 0] for s in trace])
        t63, _ = rise_and_overshoot(fine[: len(v)] + 0.002, v, 0.5)
        lin, _ = rise_and_overshoot(fine, linear_step_response(params, AIRFRAME, fine), 1.0)
        assert abs(t63 - lin) <= 0.01
    t63_stiff = rise_and_overshoot(fine, linear_step_response(stiff, AIRFRAME, fine), 1.0)[0]
    assert t63_stiff < rise_and_overshoot(fine, linear_step_response(DEFAULTS, AIRFRAME, fine), 1.0)[0]


@pytest.mark.parametrize("tilt_deg", [45.0, 20.0])
def test_large_step_saturates_by_tilt_alone(tilt_deg: float) -> None:
    """0 -> 12 m/s: the acceleration is bounded by MPC_TILTMAX_AIR (g tan tilt), with no MPC_ACC_HOR cap:
    at 45 deg it far exceeds the old mock's 3 m/s^2. The altitude is held meanwhile."""
    params = MulticopterParams.from_px4({"MPC_TILTMAX_AIR": tilt_deg})
    _, trace = fly(make_state(START, params), [[12.0, 0.0, 0.0]], 8.0, 0.005, params)
    accel = np.array([s.acceleration_ned_m_s2[0, 0] for s in trace])
    tilt = np.degrees([math.acos(-s.thrust_ned[0, 2] / np.linalg.norm(s.thrust_ned[0])) for s in trace])
    bound = GRAVITY_M_S2 * math.tan(math.radians(tilt_deg))
    assert tilt_deg - 0.5 <= tilt.max() <= tilt_deg + 1e-6  # the thrust axis lags the limited setpoint
    assert accel.max() <= bound + 1e-9
    assert accel.max() >= 0.85 * bound  # drag takes the rest
    if tilt_deg == 45.0:
        assert accel.max() > 3.0 * 2
    assert max(abs(s.position_ned_m[0, 2] + 10.0) for s in trace) < 0.5


def test_speed_limits() -> None:
    """MPC_XY_VEL_MAX, MPC_Z_VEL_MAX_UP and MPC_Z_VEL_MAX_DN bound what is flown (PositionControl)."""
    end, _ = fly(make_state(START, DEFAULTS), [[30.0, 30.0, 0.0]], 20.0, MAX_STEP_S)
    assert math.hypot(*end.velocity_ned_m_s[0, :2]) == pytest.approx(12.0, abs=0.05)
    up, _ = fly(make_state(START, DEFAULTS), [[0.0, 0.0, -10.0]], 5.0, MAX_STEP_S)
    assert up.velocity_ned_m_s[0, 2] == pytest.approx(-3.0, abs=0.02)
    down, _ = fly(make_state(np.array([[0.0, 0.0, -50.0]]), DEFAULTS), [[0.0, 0.0, 10.0]], 5.0, MAX_STEP_S)
    assert down.velocity_ned_m_s[0, 2] == pytest.approx(1.5, abs=0.02)


def test_yaw_rate_is_limited_by_MC_YAWRATE_MAX() -> None:
    for limit_deg in (200.0, 30.0):
        params = MulticopterParams.from_px4({"MC_YAWRATE_MAX": limit_deg})
        state, trace = fly(
            make_state(START, params), [[0.0, 0.0, 0.0]], 6.0, 0.01, params, yaw_sp_rad=math.pi / 2
        )
        rates = np.array([abs(s.yaw_rate_rad_s[0]) for s in trace])
        assert rates.max() == pytest.approx(math.radians(limit_deg))
        assert state.yaw_rad[0] == pytest.approx(math.pi / 2, abs=1e-3)
        reached = 0.01 * (1 + int(np.argmax(np.array([s.yaw_rad[0] for s in trace]) >= math.radians(80.0))))
        assert reached >= 80.0 / limit_deg - 1e-9


def test_hover_thrust_equilibrium() -> None:
    """At rest in the air the thrust is the true hover thrust; a wrong MPC_THR_HOVER is taken up by the
    vertical integrator (to g (1 - true / believed)), and the altitude comes back."""
    state, _ = fly(make_state(START, DEFAULTS), [[0.0, 0.0, 0.0]], 5.0, MAX_STEP_S)
    assert state.position_ned_m[0] == pytest.approx(START[0], abs=1e-9)
    assert state.thrust_ned[0, 2] == pytest.approx(-AIRFRAME.hover_thrust)
    believed = MulticopterParams.from_px4({"MPC_THR_HOVER": 0.4})
    start = dataclasses.replace(make_state(START, believed), velocity_integral_m_s2=np.zeros((1, 3)))
    state, trace = fly(start, [[0.0, 0.0, 0.0]], 30.0, MAX_STEP_S, believed)
    assert max(s.position_ned_m[0, 2] for s in trace) > -10.0 + 0.1  # it sagged first
    assert state.velocity_integral_m_s2[0, 2] == pytest.approx(GRAVITY_M_S2 * (1.0 - 0.5 / 0.4), abs=1e-3)
    assert state.thrust_ned[0, 2] == pytest.approx(-AIRFRAME.hover_thrust, abs=1e-4)
    assert abs(state.velocity_ned_m_s[0, 2]) < 1e-3


def test_ground_contact_take_off_and_fall() -> None:
    ground = make_state(np.zeros((1, 3)), DEFAULTS)
    assert ground.on_ground[0]
    idle, _ = fly(ground, [[0.0, 0.0, 0.5]], 1.0, MAX_STEP_S)
    assert idle.position_ned_m[0, 2] == 0.0 and idle.on_ground[0]
    climbed, _ = fly(ground, [[0.0, 0.0, -1.0]], 3.0, MAX_STEP_S)
    assert climbed.position_ned_m[0, 2] < -1.5 and not climbed.on_ground[0]
    falling = climbed
    for _ in range(400):
        falling = step_unpowered(falling, MAX_STEP_S)
    assert falling.on_ground[0] and falling.position_ned_m[0, 2] == 0.0


def test_batch_of_n_equals_n_batches_of_one() -> None:
    """Per-vehicle parameters and commands: one batch gives what each vehicle alone gives, bit for bit."""
    overrides = [{}, {"MPC_XY_VEL_P_ACC": 3.0}, {"MPC_TILTMAX_AIR": 25.0, "MC_YAWRATE_MAX": 50.0}]
    singles = [MulticopterParams.from_px4(o) for o in overrides]
    batch_params = stack_params(singles)
    starts = np.array([[0.0, 0.0, -10.0], [5.0, 1.0, -12.0], [-3.0, 2.0, -8.0]])
    commands = np.array([[4.0, -1.0, 0.5], [-8.0, 3.0, -1.0], [0.0, 10.0, 0.0]])
    yaw = np.array([0.5, -2.0, 3.0])
    batch, _ = fly(make_state(starts, batch_params), commands, 3.0, MAX_STEP_S, batch_params, yaw_sp_rad=yaw)
    for i, params in enumerate(singles):
        alone = make_state(starts[i : i + 1], params)
        one, _ = fly(alone, commands[i : i + 1], 3.0, MAX_STEP_S, params, yaw_sp_rad=yaw[i : i + 1])
        row = batch.row(i)
        for field in dataclasses.fields(one):
            np.testing.assert_array_equal(getattr(row, field.name), getattr(one, field.name))


def test_unknown_parameter_is_refused_with_the_nearest_names() -> None:
    with pytest.raises(ParamError, match=r"MPC_XY_VEL_P: unknown PX4 parameter; nearest: MPC_XY_VEL_P_ACC"):
        MulticopterParams.from_px4({"MPC_XY_VEL_P": 2.0})
    with pytest.raises(ParamError, match=r"MPC_TILTMAX_AIR = 95: out of range \[20, 89\] deg"):
        MulticopterParams.from_px4({"MPC_TILTMAX_AIR": 95})
    with pytest.raises(ParamError, match=r"expected a number"):
        MulticopterParams.from_px4({"MC_YAW_P": "fast"})
    assert set(PX4_MC_PARAMS) >= {"MPC_XY_VEL_P_ACC", "MPC_TILTMAX_AIR", "MC_YAWRATE_MAX", "MPC_THR_HOVER"}
    assert "MPC_ACC_HOR" not in PX4_MC_PARAMS  # not used in OFFBOARD velocity control


def test_mission_px4_table_is_checked(capsys: pytest.CaptureFixture[str]) -> None:
    mission = load_mission("realistic", ["sim.px4.MPC_XY_VEL_MAX=8"])
    assert float(vehicle_params(mission).MPC_XY_VEL_MAX) == 8.0
    assert vehicle_params(load_mission("paper")) is None  # the paper's ideal vehicles
    with pytest.raises(ParamError, match=r"sim\.px4\.MPC_Z_VEL_MAX_UP = 9.0: out of range \[0.5, 8\]"):
        vehicle_params(load_mission("realistic", ["sim.px4.MPC_Z_VEL_MAX_UP=9"]))
    code = cli.main(["sim", "realistic", "--runs", "2", "--set", "sim.px4.MPC_TILTMAX=30"])
    err = capsys.readouterr().err
    assert code == 2
    assert "sim.px4.MPC_TILTMAX: unknown PX4 parameter; nearest: MPC_TILTMAX_AIR" in err
