"""BODY_NED velocity setpoints and the yaw-rate limits: PX4's MavlinkReceiver
(src/modules/mavlink/mavlink_receiver.cpp, ``handle_message_set_position_target_local_ned``) rotates a
BODY_NED velocity by the current heading; OFFBOARD yaw rates are limited by MC_YAWRATE_MAX (the rate
controller, src/modules/mc_rate_control), the auto modes' heading by MPC_YAWRAUTO_MAX."""

from __future__ import annotations

import math

import pytest

from sitl.mock_autopilot import FlightMode
from sitl.mock_autopilot import mavlink2 as m
from sitl.mock_autopilot.commander import Setpoint
from sitl.mock_autopilot.testing import manual_vehicle
from sitl.mock_autopilot.vehicle import decode_setpoint

VELOCITY_ONLY = 0b0000_1101_1100_0111


def test_body_ned_velocity_is_rotated_by_the_heading() -> None:
    mav = m.MAVLink(None)
    msg = mav.set_position_target_local_ned_encode(
        0, 1, 1, m.MAV_FRAME_BODY_NED, VELOCITY_ONLY, 0, 0, 0, 2.0, 0.0, 0.5, 0, 0, 0, 0, 0
    )
    sp = decode_setpoint(msg, yaw_rad=math.pi / 2)  # facing east: "forward" is east
    assert sp is not None and sp.velocity_ned_m_s == pytest.approx((0.0, 2.0, 0.5), abs=1e-9)


@pytest.mark.parametrize(("limit_deg_s", "mode"), [(60.0, FlightMode.OFFBOARD), (30.0, FlightMode.OFFBOARD)])
async def test_offboard_yaw_rate_is_limited_by_mc_yawrate_max(limit_deg_s: float, mode: FlightMode) -> None:
    async with manual_vehicle(params={"MC_YAWRATE_MAX": limit_deg_s}) as pilot:
        pilot.take_off_and_hold()
        pilot.setpoint = Setpoint(velocity_ned_m_s=(0.0, 0.0, 0.0), yaw_rate_rad_s=math.radians(150.0))
        pilot.step(0.2)
        assert pilot.set_mode(mode)[0].name == "ACCEPTED"
        start = pilot.vehicle.truth().yaw_rad
        pilot.step(1.0)
        turned = (pilot.vehicle.truth().yaw_rad - start) % (2 * math.pi)
        assert math.degrees(turned) == pytest.approx(limit_deg_s, abs=1.5)


async def test_auto_modes_turn_at_mpc_yawrauto_max() -> None:
    async with manual_vehicle(params={"MC_YAWRATE_MAX": 200.0}) as pilot:  # MPC_YAWRAUTO_MAX 45
        pilot.take_off_and_hold()
        assert pilot.vehicle.limits().yaw_rate_max_rad_s == pytest.approx(math.radians(45.0))
        pilot.fly_offboard((0.0, 0.0, 0.0), 0.2)
        assert pilot.vehicle.limits().yaw_rate_max_rad_s == pytest.approx(math.radians(200.0))
