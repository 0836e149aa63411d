"""RTL near and far from home, the landing speed profile, the land detector's stages and the disarm.

PX4: ``RTL::computeReturnAltitude`` (src/modules/navigator/rtl.cpp) with RTL_RETURN_ALT, RTL_CONE_ANG,
RTL_MIN_DIST, NAV_ACC_RAD; RtlDirect's climb / return / descend to RTL_DESCEND_ALT / land; the land speed
MPC_Z_V_AUTO_DN above MPC_LAND_ALT1, MPC_LAND_SPEED below MPC_LAND_ALT2; ``MulticopterLandDetector``
(ground contact -> maybe landed -> landed, LNDMC_TRIG_TIME / 3 each), then COM_DISARM_LAND.

SITL_LOG figures: read from PX4's own SITL log ``takeoff_hold_rtl_land.ulg`` (PX4 v1.15 development build,
SYS_AUTOSTART 10017; the test log ``test/sample_px4_events.ulg`` of PX4's pyulog repository, BSD-3-Clause),
copied here (tests never read the log).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from sitl.mock_autopilot import FlightMode
from sitl.mock_autopilot.navigation import land_speed_m_s, return_altitude_m
from sitl.mock_autopilot.params import ParameterStore
from sitl.mock_autopilot.testing import manual_vehicle

# --- from the PX4 SITL log (attribution above) ---
SITL_LOG_RTL_AT_S = 22.1  # nav_state RTL, at about 2.1 m next to home
SITL_LOG_HOLD_HEIGHT_M = 2.1
SITL_LOG_DESCENT_M_S = 0.7  # 0.70-0.75 m/s from 23.0 s to 25.8 s (MPC_LAND_SPEED 0.7)
SITL_LOG_DESCENT_STARTED_S = 0.7  # vz 0.57 m/s at 22.8 s: descending 0.7 s after the switch
SITL_LOG_GROUND_CONTACT_S, SITL_LOG_MAYBE_LANDED_S, SITL_LOG_LANDED_S = 27.44, 27.80, 28.13
SITL_LOG_DISARMED_S = 30.1  # landed + COM_DISARM_LAND (2.0 s)


def test_return_altitude_follows_compute_return_altitude() -> None:
    p = ParameterStore()  # RTL_RETURN_ALT 60, RTL_CONE_ANG 45, RTL_MIN_DIST 10, NAV_ACC_RAD 2
    assert return_altitude_m(1.0, 2.1, p) == pytest.approx(2.1)  # within NAV_ACC_RAD: 2 d, never below
    assert return_altitude_m(1.5, 0.5, p) == pytest.approx(3.0)
    assert return_altitude_m(6.0, 2.0, p) == pytest.approx(6.0)  # in the cone: d / tan(45 deg)
    assert return_altitude_m(3.0, 1.0, p) == pytest.approx(4.0)  # at least 2 x NAV_ACC_RAD outside it
    assert return_altitude_m(30.0, 5.0, p) == pytest.approx(60.0)  # beyond RTL_MIN_DIST: RTL_RETURN_ALT
    assert return_altitude_m(30.0, 70.0, p) == pytest.approx(70.0)  # never descends to return
    p.set("RTL_CONE_ANG", 0)
    assert return_altitude_m(1.0, 2.0, p) == pytest.approx(60.0)  # no cone: always RTL_RETURN_ALT


def test_land_speed_profile() -> None:
    p = ParameterStore()  # MPC_LAND_ALT1 10, MPC_LAND_ALT2 5, MPC_Z_V_AUTO_DN 1.5, MPC_LAND_SPEED 0.7
    assert land_speed_m_s(20.0, p) == pytest.approx(1.5)
    assert land_speed_m_s(7.5, p) == pytest.approx(1.1)
    assert land_speed_m_s(3.0, p) == pytest.approx(0.7)


async def test_rtl_near_home_descends_at_once_and_lands_through_the_land_detector_stages() -> None:
    async with manual_vehicle(params={"MIS_TAKEOFF_ALT": SITL_LOG_HOLD_HEIGHT_M}) as pilot:
        pilot.take_off_and_hold()
        v, commander = pilot.vehicle, pilot.vehicle.commander
        start_height = v.truth().relative_altitude_m
        assert pilot.set_mode(FlightMode.RTL)[0].name == "ACCEPTED"
        t0, heights, speeds, stages = pilot.now_s, [], [], {}
        detector = commander.land_detector
        while commander.armed and pilot.now_s - t0 < 20.0:
            pilot.step(0.01)
            truth = v.truth()
            heights.append(truth.relative_altitude_m)
            speeds.append((pilot.now_s - t0, truth.velocity_ned_m_s[2]))
            for name, stage in (("contact", detector.ground_contact), ("maybe", detector.maybe_landed),
                                ("landed", detector.landed_)):  # fmt: skip
                if stage.state and name not in stages:
                    stages[name] = pilot.now_s - t0
        disarmed = pilot.now_s - t0
        assert max(heights) <= start_height + 0.02  # no climb near home (the log: none either)
        started = next(t for t, vz in speeds if vz > 0.5)
        assert started <= SITL_LOG_DESCENT_STARTED_S + 0.1
        steady = [vz for t, vz in speeds if 1.0 <= t <= 2.5]
        assert np.mean(steady) == pytest.approx(SITL_LOG_DESCENT_M_S, abs=0.05)
        # the land detector's stages: LNDMC_TRIG_TIME / 3 apart (the log: 0.36 s, 0.33 s)
        assert stages["maybe"] - stages["contact"] == pytest.approx(
            SITL_LOG_MAYBE_LANDED_S - SITL_LOG_GROUND_CONTACT_S, abs=0.05
        )
        assert stages["landed"] - stages["maybe"] == pytest.approx(
            SITL_LOG_LANDED_S - SITL_LOG_MAYBE_LANDED_S, abs=0.05
        )
        assert disarmed - stages["landed"] == pytest.approx(SITL_LOG_DISARMED_S - SITL_LOG_LANDED_S, abs=0.05)
        # RTL -> landed: the log 6.0 s; the mock is faster by the log's touchdown, which its estimator
        # blurs over ~1.4 s (vz falls from 0.66 to 0 between 26.0 and 27.4 s) and the 0.4 m its height
        # estimate had drifted: within 2 s, and never slower (docs/px4-fidelity.md)
        log_landed = SITL_LOG_LANDED_S - SITL_LOG_RTL_AT_S
        assert log_landed - 2.0 < stages["landed"] < log_landed
        assert v.truth().mode is FlightMode.HOLD and v.truth().landed


async def test_rtl_far_from_home_climbs_returns_and_lands_on_the_speed_profile() -> None:
    async with manual_vehicle(params={"RTL_RETURN_ALT": 15.0, "MPC_XY_CRUISE": 5.0}) as pilot:
        pilot.take_off_and_hold()
        pilot.fly_offboard((5.0, 0.0, -1.0), 10.0)  # ~50 m north, ~12 m up, settled at 5 m/s
        v, commander = pilot.vehicle, pilot.vehicle.commander
        start = v.truth()
        assert math.hypot(*start.position_ned_m[:2]) > 20.0  # beyond RTL_MIN_DIST
        assert pilot.set_mode(FlightMode.RTL)[0].name == "ACCEPTED"
        peak, horizontal, descent = 0.0, [], {}
        while commander.armed:
            pilot.step(0.05)
            t = v.truth()
            peak = max(peak, t.relative_altitude_m)
            horizontal.append(math.hypot(*t.velocity_ned_m_s[:2]))
            h = round(t.relative_altitude_m)
            if h in (12, 7, 3) and math.hypot(*t.position_ned_m[:2]) < 2.0:
                descent.setdefault(h, t.velocity_ned_m_s[2])
            assert pilot.now_s < 120.0
        assert peak == pytest.approx(15.0, abs=0.35)  # RTL_RETURN_ALT
        assert max(horizontal) <= 5.0 + 0.05  # MPC_XY_CRUISE
        assert descent[12] == pytest.approx(1.5, abs=0.1)  # above MPC_LAND_ALT1: MPC_Z_V_AUTO_DN
        assert descent[7] == pytest.approx(land_speed_m_s(7.0, v.params), abs=0.12)
        assert descent[3] == pytest.approx(0.7, abs=0.05)  # below MPC_LAND_ALT2: MPC_LAND_SPEED
        assert math.hypot(*v.truth().position_ned_m[:2]) < 0.5


async def test_rtl_in_the_cone_climbs_only_to_the_cone() -> None:
    async with manual_vehicle() as pilot:  # RTL_RETURN_ALT 60 would be the climb without the cone
        pilot.take_off_and_hold()
        pilot.fly_offboard((2.0, 0.0, 0.0), 3.0)  # ~6 m north at 2.5 m
        distance = math.hypot(*pilot.vehicle.truth().position_ned_m[:2])
        assert 4.0 < distance < 10.0
        assert pilot.set_mode(FlightMode.RTL)[0].name == "ACCEPTED"
        peak = 0.0
        for _ in range(200):
            pilot.step(0.05)
            peak = max(peak, pilot.vehicle.truth().relative_altitude_m)
        assert peak == pytest.approx(distance, abs=0.4)  # d / tan(RTL_CONE_ANG 45 deg)
