"""Offboard loss per COM_OBL_RC_ACT 0-7, and the return to OFFBOARD when setpoints resume.

PX4 (src/modules/commander/failsafe/failsafe.cpp, ``Failsafe::checkModeFallback`` and
``fromOffboardLossActParam``; framework.cpp ``checkFailsafe`` / ``removeAction``): offboard loss is a mode
fallback whose clear condition is the default one, WhenConditionClears. The user's intended mode stays
OFFBOARD, so when setpoints arrive again the action is removed and the vehicle flies OFFBOARD again,
whatever the client re-sends. A manual fallback (0 Position, 1 Altitude, 2 Stabilized) needs RC: without
it the action becomes NAV_RCL_ACT's (default 2, Return). 6 Terminate and 7 Disarm stop the motors.
"""

from __future__ import annotations

import pytest

from sitl.mock_autopilot import Faults, FlightMode
from sitl.mock_autopilot.testing import manual_vehicle

LOSS_S = 0.5  # COM_OF_LOSS_T for these tests

NO_RC = {0: FlightMode.RTL, 1: FlightMode.RTL, 2: FlightMode.RTL, 3: FlightMode.RTL, 4: FlightMode.LAND,
         5: FlightMode.HOLD}  # fmt: skip
WITH_RC = {0: FlightMode.POSCTL, 1: FlightMode.ALTCTL, 2: FlightMode.STABILIZED, 3: FlightMode.RTL,
           4: FlightMode.LAND, 5: FlightMode.HOLD}  # fmt: skip
CELLS = [(a, False, m) for a, m in NO_RC.items()] + [(a, True, m) for a, m in WITH_RC.items()]


@pytest.mark.parametrize(("action", "rc", "expected"), CELLS)
async def test_offboard_loss_takes_the_action_and_setpoints_bring_offboard_back(
    action: int, rc: bool, expected: FlightMode
) -> None:
    params = {"COM_OF_LOSS_T": LOSS_S, "COM_OBL_RC_ACT": action}
    async with manual_vehicle(params=params, faults=Faults(rc_present=rc)) as pilot:
        pilot.take_off_and_hold()
        pilot.fly_offboard((1.0, 0.0, 0.0), 1.0)
        commander = pilot.vehicle.commander
        last = commander.last_setpoint_s
        pilot.setpoint = None  # the client goes quiet
        pilot.step_until(lambda: commander.mode is not FlightMode.OFFBOARD, 2.0, "offboard loss")
        event = next(e for e in commander.events if "offboard setpoints lost" in e.text)
        assert event.mode is expected
        assert LOSS_S < event.time_s - last <= LOSS_S + 0.011  # one 10 ms tick after COM_OF_LOSS_T
        assert commander.intended_mode is FlightMode.OFFBOARD and commander.in_failsafe
        pilot.step(1.0)
        assert commander.mode is expected
        pilot.setpoint = pilot.vehicle.commander._setpoint  # the client re-sends its last setpoint
        pilot.step(0.1)
        assert commander.mode is FlightMode.OFFBOARD  # the action cleared with its condition
        assert not commander.in_failsafe
        assert any("failsafe cleared" in e.text for e in commander.events)


@pytest.mark.parametrize("action", [6, 7])
async def test_terminate_and_disarm_stop_the_motors(action: int) -> None:
    params = {"COM_OF_LOSS_T": LOSS_S, "COM_OBL_RC_ACT": action}
    async with manual_vehicle(params=params) as pilot:
        pilot.take_off_and_hold()
        pilot.fly_offboard((0.0, 0.0, 0.0), 0.5)
        pilot.setpoint = None
        commander = pilot.vehicle.commander
        if action == 6:
            pilot.step_until(lambda: commander.terminated, 2.0, "flight termination")
            assert commander.armed  # terminated, not disarmed: the motors are off (failsafe outputs)
        else:
            pilot.step_until(lambda: not commander.armed, 2.0, "forced disarm")
        assert pilot.vehicle.commander.guidance(pilot.vehicle.airframe, pilot.vehicle.conditions(0.0)) is None
        pilot.step_until(lambda: pilot.vehicle.truth().landed, 5.0, "fall")


async def test_a_mode_change_by_the_user_ends_the_fallback_for_good() -> None:
    """What the service does once the link is back (it commands HOLD): the intended mode is HOLD, so the
    resumed setpoints no longer bring OFFBOARD back."""
    async with manual_vehicle(params={"COM_OF_LOSS_T": LOSS_S, "COM_OBL_RC_ACT": 5}) as pilot:
        pilot.take_off_and_hold()
        pilot.fly_offboard((1.0, 0.0, 0.0), 1.0)
        sp, pilot.setpoint = pilot.setpoint, None
        commander = pilot.vehicle.commander
        pilot.step_until(lambda: commander.mode is FlightMode.HOLD, 2.0, "offboard loss")
        assert pilot.set_mode(FlightMode.HOLD)[0].name == "ACCEPTED"
        pilot.setpoint = sp
        pilot.step(1.0)
        assert commander.mode is FlightMode.HOLD and commander.intended_mode is FlightMode.HOLD
        assert not commander.in_failsafe
