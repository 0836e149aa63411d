"""Pure parts of the mock autopilot: flight model, commander, parameters, schedule, geodesy, faults."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sitl.mock_autopilot import Faults, FlightMode, GeodeticPoint, geodetic_to_ned, ned_to_geodetic
from sitl.mock_autopilot.commander import Commander, CommandResult, Setpoint, VehicleConditions
from sitl.mock_autopilot.dynamics import (
    AirframeState,
    FlightLimits,
    VelocityCommand,
    step_powered,
    step_unpowered,
)
from sitl.mock_autopilot.navigation import stop_point_ned_m
from sitl.mock_autopilot.params import (
    ParamError,
    ParameterStore,
    decode_int32_bytewise,
    encode_int32_bytewise,
)
from sitl.mock_autopilot.telemetry import DEFAULT_RATES_HZ, MessageSchedule
from sitl.multicopter import model as mc

LIMITS = FlightLimits()
TILT_ACCEL_M_S2 = 9.80665 * math.tan(math.radians(float(LIMITS.px4.MPC_TILTMAX_AIR)))  # level flight
THRUST_ACCEL_XY_M_S2 = (
    float(LIMITS.px4.MPC_THR_MAX) * 9.80665 / LIMITS.airframe.hover_thrust
) * math.sin(math.radians(float(LIMITS.px4.MPC_TILTMAX_AIR)))
OK = VehicleConditions()
DT = 0.01


def fly(state: AirframeState, velocity, seconds: float, limits: FlightLimits = LIMITS) -> AirframeState:
    for _ in range(round(seconds / DT)):
        state = step_powered(state, VelocityCommand(tuple(velocity)), limits, DT)
    return state


def airborne(z: float = -10.0) -> AirframeState:
    return AirframeState(position_ned_m=np.array([0.0, 0.0, z]), on_ground=False)


def test_velocity_follows_pxs_controller_through_the_shared_model() -> None:
    """The airframe is sitl.multicopter's model as a batch of one (its step response follows from PX4's gains:
    tests/test_multicopter.py). It was a first-order lag of 0.25 s; PX4's PID answers a small step in ~0.68 s
    to 63 %, slower than its P term alone (1 / MPC_XY_VEL_P_ACC = 0.56 s), with a small overshoot."""
    state, direct = airborne(), mc.make_state(np.array([[0.0, 0.0, -10.0]]), LIMITS.px4)
    speeds = []
    for _ in range(300):
        state = step_powered(state, VelocityCommand((0.5, 0.0, 0.0)), LIMITS, DT)
        direct = mc.step(direct, np.array([[0.5, 0.0, 0.0]]), LIMITS.px4, DT)
        speeds.append(state.velocity_ned_m_s[0])
    np.testing.assert_allclose(state.position_ned_m, direct.position_ned_m[0], atol=1e-12)
    t63 = DT * (1 + int(np.argmax(np.array(speeds) >= 0.632 * 0.5)))
    assert 1.0 / float(LIMITS.px4.MPC_XY_VEL_P_ACC) < t63 < 1.0
    assert 0.5 < max(speeds) < 0.5 * 1.05


def test_speed_and_acceleration_limits_hold() -> None:
    # PX4 limits the setpoint; the flown velocity settles on it (one axis at a time: climbing with drag,
    # PX4's horizontal anti-windup, fed 2 / P times the acceleration its a_z-coupled thrust adds, holds
    # 0.16 m/s over)
    state = fly(airborne(-50.0), (100.0, 0.0, 0.0), 10.0)  # the slow I term (0.4) takes up the drag
    assert state.velocity_ned_m_s[0] == pytest.approx(LIMITS.xy_speed_max_m_s, abs=0.02)
    state = fly(airborne(-50.0), (0.0, 0.0, -100.0), 10.0)
    assert state.velocity_ned_m_s[2] == pytest.approx(-LIMITS.z_speed_max_up_m_s, abs=1e-3)
    state = fly(airborne(-50.0), (0.0, 0.0, 100.0), 10.0)
    assert state.velocity_ned_m_s[2] == pytest.approx(LIMITS.z_speed_max_down_m_s, abs=1e-3)
    # no MPC_ACC_HOR in OFFBOARD: the tilt limit bounds the acceleration (it was capped at 3 m/s^2)
    state, peak = airborne(), 0.0
    for _ in range(200):
        state = step_powered(state, VelocityCommand((12.0, 12.0, 0.0)), LIMITS, DT)
        peak = max(peak, math.hypot(*state.acceleration_ned_m_s2[:2]))
    assert 6.0 < peak <= TILT_ACCEL_M_S2 + 1e-9


@settings(max_examples=50, deadline=None)
@given(st.lists(st.floats(-30, 30), min_size=3, max_size=3), st.floats(-math.pi, math.pi))
def test_no_command_breaks_the_limits(velocity: list[float], yaw: float) -> None:
    state = airborne(-100.0)
    for _ in range(50):
        state = step_powered(state, VelocityCommand(tuple(velocity), yaw_rad=yaw), LIMITS, 0.02)
        v = state.velocity_ned_m_s
        # the setpoint is limited; the PI(D)'s overshoot (2 % horizontal, 3 % vertical: the step responses
        # of tests/test_multicopter.py) may carry the flown velocity past it
        assert math.hypot(v[0], v[1]) <= 1.05 * LIMITS.xy_speed_max_m_s
        assert -1.05 * LIMITS.z_speed_max_up_m_s <= v[2] <= 1.05 * LIMITS.z_speed_max_down_m_s
        # climbing, the tilted thrust may exceed g tan(tilt) sideways, never the tilt-limited full thrust
        assert math.hypot(*state.acceleration_ned_m_s2[:2]) <= THRUST_ACCEL_XY_M_S2 + 1e-9


def test_attitude_tilts_into_the_acceleration_for_the_heading() -> None:
    def tilt_after(velocity, yaw: float) -> tuple[float, float]:
        state = AirframeState(position_ned_m=np.array([0.0, 0.0, -10.0]), yaw_rad=yaw, on_ground=False)
        for _ in range(30):
            state = step_powered(state, VelocityCommand(velocity, yaw_rad=yaw), LIMITS, DT)
        return state.roll_rad, state.pitch_rad

    roll, pitch = tilt_after((3.0, 0.0, 0.0), 0.0)
    assert pitch < -0.2 and abs(roll) < 1e-9  # nose down to accelerate north
    roll, pitch = tilt_after((0.0, 3.0, 0.0), 0.0)
    assert roll > 0.2 and abs(pitch) < 1e-9  # right wing down to accelerate east
    roll, pitch = tilt_after((3.0, 0.0, 0.0), math.pi / 2)
    assert roll < -0.2 and abs(pitch) < 1e-9  # facing east, north is to the left
    state = AirframeState(position_ned_m=np.array([0.0, 0.0, -10.0]), on_ground=False)
    state = step_powered(state, VelocityCommand((3.0, 0.0, 0.0)), LIMITS, DT)
    thrust = state.model.thrust_ned[0]
    assert math.tan(-state.pitch_rad) == pytest.approx(thrust[0] / -thrust[2])  # the thrust axis


def test_ground_contact_and_free_fall() -> None:
    landed = fly(AirframeState(), (1.0, 0.0, 1.0), 1.0)
    assert landed.on_ground and landed.position_ned_m[2] == 0.0 and not landed.velocity_ned_m_s.any()
    state = airborne(-20.0)
    for _ in range(500):
        state = step_unpowered(state, DT)
    assert state.on_ground and state.position_ned_m[2] == 0.0


def test_yaw_turns_at_the_yaw_rate_limit() -> None:
    """PX4 turns at MC_YAW_P within MC_YAWRATE_MAX (200 deg/s; the mock turned at 45 deg/s)."""
    state, rates = airborne(), []
    for _ in range(200):
        state = step_powered(state, VelocityCommand((0, 0, 0), yaw_rad=math.pi / 2), LIMITS, DT)
        rates.append(abs(state.yaw_rate_rad_s))
    assert max(rates) == pytest.approx(LIMITS.yaw_rate_max_rad_s) == pytest.approx(math.radians(200.0))
    assert state.yaw_rad == pytest.approx(math.pi / 2, abs=0.01)


class Sim:
    """A commander and an airframe stepped together (what the vehicle does every tick)."""

    def __init__(self, **params: float) -> None:
        self.params = ParameterStore()
        self.params.update(params)
        self.c = Commander(self.params)
        self.a = AirframeState()
        self.t = 0.0

    def run(self, seconds: float, cond: VehicleConditions = OK, setpoint: Setpoint | None = None) -> None:
        for _ in range(round(seconds / DT)):
            self.t += DT
            if setpoint is not None:
                self.c.on_setpoint(setpoint, self.t)
            self.c.update(self.t, self.a, cond)
            cmd = self.c.guidance(self.a, cond)
            self.a = step_unpowered(self.a, DT) if cmd is None else step_powered(self.a, cmd, LIMITS, DT)


def test_mode_encoding_is_px4_custom_mode() -> None:
    assert FlightMode.HOLD.custom_mode == (3 << 24) | (4 << 16)
    assert FlightMode.OFFBOARD.custom_mode == 6 << 16
    assert FlightMode.from_main_sub(4, 6) is FlightMode.LAND and FlightMode.from_main_sub(4, 1) is None


def test_takeoff_reaches_mis_takeoff_alt_then_holds_and_land_auto_disarms() -> None:
    sim = Sim(MIS_TAKEOFF_ALT=5.0, COM_DISARM_LAND=1.0)
    assert sim.c.takeoff(sim.t, sim.a, OK)[0] is CommandResult.DENIED  # disarmed
    assert sim.c.arm(sim.t, sim.a, OK)[0] is CommandResult.ACCEPTED
    assert sim.c.takeoff(sim.t, sim.a, OK)[0] is CommandResult.ACCEPTED
    sim.run(9.0)  # the spool-up (1 s) and the take-off ramp (3 s: lift-off 1.9 s into it), then 5 m
    assert sim.c.mode is FlightMode.HOLD and sim.a.position_ned_m[2] == pytest.approx(-5.0, abs=0.3)
    assert sim.c.disarm(sim.t, sim.a)[0] is CommandResult.DENIED  # in the air
    assert sim.c.set_mode(FlightMode.LAND, sim.t, sim.a, OK)[0] is CommandResult.ACCEPTED
    sim.run(12.0)
    assert sim.a.on_ground and not sim.c.armed
    texts = [e.text for e in sim.c.events][-3:]
    assert texts == ["landed", "disarmed (auto, landed)", "mode HOLD (after disarm)"]


def test_preflight_auto_disarm_when_no_takeoff_follows() -> None:
    sim = Sim(COM_DISARM_PRFLT=2.0)
    sim.c.arm(sim.t, sim.a, OK)
    sim.run(2.5)
    assert not sim.c.armed


@pytest.mark.parametrize(
    ("cond", "reason"),
    [
        (VehicleConditions(arming_denied_by_fault=True), "injected"),
        (VehicleConditions(position_valid=False), "position"),
        (VehicleConditions(battery_fraction=0.1), "battery"),
        (VehicleConditions(motors_failed=True), "motor"),
    ],
)
def test_prearm_checks_deny_arming(cond: VehicleConditions, reason: str) -> None:
    sim = Sim()
    result, text = sim.c.arm(0.0, sim.a, cond)
    assert result is CommandResult.DENIED and reason in text and not sim.c.armed


def test_offboard_needs_a_fresh_setpoint_of_a_stream_faster_than_2_hz() -> None:
    sim = Sim()
    sp = Setpoint(velocity_ned_m_s=(0.0, 0.0, 0.0))
    assert sim.c.set_mode(FlightMode.OFFBOARD, 0.0, sim.a, OK)[0] is CommandResult.DENIED  # none yet
    sim.c.on_setpoint(sp, 0.0)
    assert sim.c.setpoint_stream_ok(0.49)
    assert not sim.c.setpoint_stream_ok(0.5)  # a gap of 0.5 s is a stream of 2 Hz or less
    assert sim.c.set_mode(FlightMode.OFFBOARD, 0.6, sim.a, OK)[0] is CommandResult.DENIED
    sim.c.on_setpoint(sp, 0.9)
    assert sim.c.set_mode(FlightMode.OFFBOARD, 1.0, sim.a, OK)[0] is CommandResult.ACCEPTED


# 0 (Position) without RC: PX4 refuses the manual fallback and takes NAV_RCL_ACT's action (2, Return);
# the mock used to hold here (issue 18; every COM_OBL_RC_ACT value is in tests/test_mock_px4_offboard.py)
@pytest.mark.parametrize(("action", "mode"), [(5, FlightMode.HOLD), (4, FlightMode.LAND), (3, FlightMode.RTL),
                                               (0, FlightMode.RTL)])
def test_offboard_loss_takes_com_obl_rc_act_after_com_of_loss_t(action: int, mode: FlightMode) -> None:
    sim = Sim(COM_OF_LOSS_T=0.7, COM_OBL_RC_ACT=action)
    sim.c.arm(sim.t, sim.a, OK)
    sim.c.takeoff(sim.t, sim.a, OK)
    sim.run(3.0)
    sp = Setpoint(velocity_ned_m_s=(1.0, 0.0, 0.0))
    sim.run(0.5, setpoint=sp)
    assert sim.c.set_mode(FlightMode.OFFBOARD, sim.t, sim.a, OK)[0] is CommandResult.ACCEPTED
    sim.run(1.0, setpoint=sp)
    last = sim.c.last_setpoint_s
    sim.run(1.0)
    event = next(e for e in sim.c.events if "offboard setpoints lost" in e.text)
    assert event.mode is mode
    assert 0.7 < event.time_s - last <= 0.7 + DT + 1e-9


def test_parameters_check_names_types_and_ranges() -> None:
    store = ParameterStore()
    assert store.set("COM_OF_LOSS_T", 2) == 2.0
    with pytest.raises(ParamError, match="NOPE"):
        store.set("NOPE", 1)
    with pytest.raises(ParamError, match=r"COM_OBL_RC_ACT.*1\.5"):
        store.set("COM_OBL_RC_ACT", 1.5)
    with pytest.raises(ParamError, match=r"MPC_XY_VEL_MAX.*outside"):
        store.set("MPC_XY_VEL_MAX", 50)
    for value in (0, 1, 7, 250, -3):
        assert decode_int32_bytewise(encode_int32_bytewise(value)) == value
    assert store.set_from_wire("COM_OBL_RC_ACT", encode_int32_bytewise(4), 6) == 4


def test_geodesy_round_trip_and_bad_home() -> None:
    home = GeodeticPoint(47.397742, 8.545594, 488.0)
    p = ned_to_geodetic(home, 120.0, -75.0, -30.0)
    assert geodetic_to_ned(home, p) == pytest.approx((120.0, -75.0, -30.0), abs=1e-6)
    assert p.altitude_amsl_m == pytest.approx(518.0)
    with pytest.raises(ValueError, match="latitude_deg"):
        GeodeticPoint(95.0, 0.0, 0.0)
    with pytest.raises(ValueError, match="home"):
        GeodeticPoint.parse("47.3,abc,488")


def test_schedule_holds_the_default_rates() -> None:
    schedule = MessageSchedule()
    counts: dict[int, int] = {}
    for k in range(1000):  # 10 s at 100 Hz
        for message_id in schedule.due(k * 0.01):
            counts[message_id] = counts.get(message_id, 0) + 1
    for message_id, rate in DEFAULT_RATES_HZ.items():
        assert counts[message_id] == pytest.approx(rate * 10, abs=1.0)


def test_faults_validate_their_fields() -> None:
    with pytest.raises(ValueError, match="drop_in_fraction"):
        Faults(drop_in_fraction=1.5)
    with pytest.raises(ValueError, match="takeover_mode"):
        Faults(takeover_mode="ACRO")
    with pytest.raises(ValueError, match="blackouts_s"):
        Faults(blackouts_s=[(5.0, 1.0)])
    assert Faults(blackouts_s=[(1.0, 2.0)]).in_blackout(1.5)


async def test_a_manual_fleet_only_moves_when_stepped() -> None:
    from sitl.mock_autopilot import MockFleet, mavlink2
    from sitl.mock_autopilot.testing import loopback_configs

    configs = [c for c, _ in loopback_configs(2)]
    async with MockFleet(configs, manual=True) as fleet:
        assert fleet.vehicle(1).truth().time_s == 0.0
        fleet.step(1.005)
        truths = fleet.truth()
        assert truths[1].time_s == pytest.approx(1.005) and truths[2].time_s == pytest.approx(1.005)
        sent = fleet.vehicle(2).endpoint.stats.sent
        assert sent[mavlink2.MAVLINK_MSG_ID_ATTITUDE] == 51  # t = 0, 0.02, ..., 1.00
        assert sent[mavlink2.MAVLINK_MSG_ID_HEARTBEAT] == 2


def test_wind_pushes_the_airframe_and_attitude_noise_shakes_it() -> None:
    from sitl.mock_autopilot import Wind

    wind = Wind(velocity_ned_m_s=(3.0, 0.0, 0.0), attitude_noise_rad=0.01)
    rng = np.random.default_rng(1)
    state, rolls, drift = airborne(), [], []
    for _ in range(2000):
        state = step_powered(state, VelocityCommand((0.0, 0.0, 0.0)), LIMITS, DT, wind, rng)
        rolls.append(state.roll_rad)
        drift.append(state.velocity_ned_m_s[0])
    # pushed downwind at first; PX4's velocity integrator (MPC_XY_VEL_I_ACC) takes the push out (the old
    # first-order lag drifted at wind x tau for ever), leaning into the wind (nose up to push south)
    assert max(drift) > 0.05
    assert abs(state.velocity_ned_m_s[0]) < 0.01
    assert state.pitch_rad > 0.0
    assert 0.005 < float(np.std(rolls)) < 0.02


@pytest.mark.parametrize("mode", [FlightMode.POSCTL, FlightMode.HOLD])
def test_pilot_takeover_leaves_offboard_and_ignores_setpoints(mode: FlightMode) -> None:
    sim = Sim()
    sim.c.arm(sim.t, sim.a, OK)
    sim.c.takeoff(sim.t, sim.a, OK)
    sim.run(3.0)
    sp = Setpoint(velocity_ned_m_s=(2.0, 0.0, 0.0))
    sim.c.on_setpoint(sp, sim.t)
    assert sim.c.set_mode(FlightMode.OFFBOARD, sim.t, sim.a, OK)[0] is CommandResult.ACCEPTED
    sim.run(1.0, setpoint=sp)
    sim.c.pilot_takeover(mode, sim.t, sim.a)
    taken_over_at = sim.a.position_ned_m.copy()
    # POSCTL holds where the pilot took over; HOLD brakes to PX4's pre-projected stop point (issue 18)
    stop_at = taken_over_at if mode is FlightMode.POSCTL else stop_point_ned_m(
        taken_over_at, sim.a.velocity_ned_m_s, sim.params
    )
    sim.run(6.0, setpoint=sp)  # the companion keeps streaming 2 m/s north
    assert sim.c.mode is mode
    assert abs(sim.a.velocity_ned_m_s[0]) < 0.05  # stopped: holds instead of following
    assert np.linalg.norm(sim.a.position_ned_m - stop_at) < 1.0  # and holds its stop point
