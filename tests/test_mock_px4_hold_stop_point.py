"""Hold and Land entered at speed brake to PX4's pre-projected stop point (``Navigator::
preproject_stop_point``, src/modules/navigator/navigator_main.cpp) instead of flying back to where the
mode was entered."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from sitl.mock_autopilot import FlightMode
from sitl.mock_autopilot.navigation import braking_distance_m
from sitl.mock_autopilot.testing import manual_vehicle


def test_braking_distance_is_px4s_formula() -> None:
    # computeBrakingDistanceFromVelocity(v, j, a, 0.6 j) = v (v / 2a + 0.6): 5 m/s, 3 m/s^2 -> 7.17 m
    assert braking_distance_m(5.0, 3.0, 4.0) == pytest.approx(5.0 * (5.0 / 6.0 + 0.6))
    assert braking_distance_m(0.0, 3.0, 4.0) == 0.0


@pytest.mark.parametrize("mode", [FlightMode.HOLD, FlightMode.LAND])
async def test_mode_entered_at_speed_stops_at_the_stop_point_ahead(mode: FlightMode) -> None:
    async with manual_vehicle() as pilot:
        pilot.take_off_and_hold()
        pilot.fly_offboard((4.0, 3.0, 0.0), 8.0)  # 5 m/s towards north-east, settled
        v = pilot.vehicle.truth()
        entered_at = np.array(v.position_ned_m)
        speed = math.hypot(*v.velocity_ned_m_s[:2])
        assert speed == pytest.approx(5.0, abs=0.05)
        assert pilot.set_mode(mode)[0].name == "ACCEPTED"
        expected = braking_distance_m(speed, 3.0, 4.0)  # MPC_ACC_HOR, MPC_JERK_AUTO defaults
        course = math.atan2(v.velocity_ned_m_s[1], v.velocity_ned_m_s[0])
        stop = entered_at[:2] + expected * np.array([math.cos(course), math.sin(course)])
        along = []
        for _ in range(100):  # 10 s
            pilot.step(0.1)
            p = np.array(pilot.vehicle.truth().position_ned_m)
            along.append(float(np.dot(p[:2] - entered_at[:2], [math.cos(course), math.sin(course)])))
        final = np.array(pilot.vehicle.truth().position_ned_m)
        assert np.linalg.norm(final[:2] - stop) < 0.3  # holds (or lands at) the stop point
        assert all(b >= a - 0.02 for a, b in itertools.pairwise(along))  # never flies back
        assert max(along) < expected + 0.3  # nor overshoots the stop point
        assert expected > 7.0
