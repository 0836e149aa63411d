"""Geofence (GF_ACTION, default Hold; GF_MAX_HOR_DIST / GF_MAX_VER_DIST from home) and the battery
failsafe (COM_LOW_BAT_ACT after COM_FAIL_ACT_T of Hold), as ``Failsafe::checkStateAndMode`` with
``fromGfActParam`` / ``fromBatteryWarningActParam`` (src/modules/commander/failsafe/failsafe.cpp) and the
framework's delay (framework.cpp); SYS_STATUS battery_remaining -1 when the level is unknown
(src/modules/mavlink/streams/SYS_STATUS.hpp)."""

from __future__ import annotations

import math

import pytest

from sitl.mock_autopilot import Faults, FlightMode, mavlink2
from sitl.mock_autopilot.telemetry import encode
from sitl.mock_autopilot.testing import manual_vehicle

TICK_S = 0.01


@pytest.mark.parametrize(("gf_action", "first", "then"), [
    (2, FlightMode.HOLD, FlightMode.HOLD),  # Hold: at once, no delay (Hold is not delayed)
    (3, FlightMode.HOLD, FlightMode.RTL),  # Return: COM_FAIL_ACT_T of Hold first
    (5, FlightMode.HOLD, FlightMode.LAND),
])  # fmt: skip
async def test_leaving_gf_max_hor_dist_takes_gf_action(
    gf_action: int, first: FlightMode, then: FlightMode
) -> None:
    params = {"GF_MAX_HOR_DIST": 15.0, "GF_ACTION": gf_action}
    async with manual_vehicle(params=params) as pilot:
        pilot.take_off_and_hold()
        pilot.setpoint = None
        commander = pilot.vehicle.commander
        pilot.fly_offboard((3.0, 0.0, 0.0), 0.0)
        distance = lambda: math.hypot(*pilot.vehicle.truth().position_ned_m[:2])  # noqa: E731
        pilot.step_until(lambda: commander.mode is not FlightMode.OFFBOARD, 10.0, "geofence breach")
        # detected on the first tick outside (checked before that tick's physics step): <= 2 ticks out
        assert 15.0 < distance() <= 15.0 + 2 * 3.0 * TICK_S + 1e-6
        assert commander.mode is first and commander.in_failsafe
        assert "geofence breached" in commander.events[-1].text
        breached_at = pilot.now_s
        pilot.step(5.5)
        assert commander.mode is then
        if then is not first:
            change = next(e for e in reversed(commander.events) if e.mode is then)
            assert change.time_s - breached_at == pytest.approx(5.0, abs=2 * TICK_S)  # COM_FAIL_ACT_T


async def test_an_injected_breach_and_the_vertical_limit() -> None:
    async with manual_vehicle(params={"GF_MAX_VER_DIST": 4.0}) as pilot:
        pilot.take_off_and_hold()
        pilot.fly_offboard((0.0, 0.0, -1.0), 3.0)
        assert pilot.vehicle.commander.mode is FlightMode.HOLD  # above 4 m: Hold
        assert pilot.vehicle.truth().relative_altitude_m < 4.6
    async with manual_vehicle() as pilot:  # GF_MAX_* 0: no fence; the fault reports a breach
        pilot.take_off_and_hold()
        pilot.fly_offboard((0.5, 0.0, 0.0), 1.0)
        pilot.vehicle.faults.geofence_breach_at_s = pilot.now_s
        pilot.step(0.02)
        assert pilot.vehicle.commander.mode is FlightMode.HOLD


@pytest.mark.parametrize(("act", "level", "expected"), [
    (2, 0.06, FlightMode.LAND),  # critical, Land
    (3, 0.06, FlightMode.RTL),  # critical, Return (then Land at the emergency level)
    (3, 0.04, FlightMode.LAND),  # emergency
    (0, 0.04, FlightMode.OFFBOARD),  # Warning only
])  # fmt: skip
async def test_battery_failsafe_after_com_fail_act_t(act: int, level: float, expected: FlightMode) -> None:
    async with manual_vehicle(params={"COM_LOW_BAT_ACT": act}) as pilot:
        pilot.take_off_and_hold()
        pilot.fly_offboard((0.5, 0.0, 0.0), 1.0)
        commander = pilot.vehicle.commander
        pilot.vehicle.faults.battery_low_at_s, pilot.vehicle.faults.battery_low_fraction = pilot.now_s, level
        pilot.step(0.02)
        if expected is FlightMode.OFFBOARD:
            pilot.step(6.0)
            assert commander.mode is FlightMode.OFFBOARD
            return
        assert commander.mode is FlightMode.HOLD  # the Hold delay
        pilot.step(5.0)
        assert commander.mode is expected


async def test_battery_remaining_is_minus_one_when_unknown() -> None:
    async with manual_vehicle(faults=Faults(battery_unknown=True)) as pilot:
        v = pilot.vehicle
        inputs = v._telemetry_inputs(pilot.now_s, v.conditions(pilot.now_s))
        sys_status = encode(mavlink2.MAVLINK_MSG_ID_SYS_STATUS, v.endpoint.mav, inputs)
        battery = encode(mavlink2.MAVLINK_MSG_ID_BATTERY_STATUS, v.endpoint.mav, inputs)
        assert sys_status.battery_remaining == -1 and battery.battery_remaining == -1
        v.faults.battery_unknown = False
        inputs = v._telemetry_inputs(pilot.now_s, v.conditions(pilot.now_s))
        assert encode(mavlink2.MAVLINK_MSG_ID_SYS_STATUS, v.endpoint.mav, inputs).battery_remaining == 100
