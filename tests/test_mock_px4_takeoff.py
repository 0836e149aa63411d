"""PX4's smooth take-off in the mock: spool-up for COM_SPOOLUP_TIME, then the ramp of the upward speed
limit over MPC_TKO_RAMP_T from -g / MPC_Z_VEL_P_ACC (``TakeoffHandling``,
src/modules/mc_pos_control/Takeoff/Takeoff.cpp, as ``MulticopterPositionControl::Run`` applies it).

SITL_LOG figures: read from PX4's own SITL log ``takeoff_hold_rtl_land.ulg`` (PX4 v1.15 development build,
SYS_AUTOSTART 10017; the test log ``test/sample_px4_events.ulg`` of PX4's pyulog repository, BSD-3-Clause),
copied here (tests never read the log).
"""

from __future__ import annotations

import pytest

from sitl.mock_autopilot import FlightMode
from sitl.mock_autopilot.navigation import TakeoffRamp, TakeoffState
from sitl.mock_autopilot.params import ParameterStore
from sitl.mock_autopilot.testing import manual_vehicle
from sitl.multicopter.model import GRAVITY_M_S2

# --- from the PX4 SITL log (attribution above) ---
SITL_LOG_ARMED_TAKEOFF_S = 14.9  # armed, nav_state Takeoff
SITL_LOG_LIFT_OFF_S = 18.5  # "~18.5": z starts to fall
LIFTED_M = 0.05  # "lifted off" in the mock: this high


def test_the_ramp_waits_for_the_spool_up_and_a_climb_then_ramps_from_no_thrust() -> None:
    p = ParameterStore()  # COM_SPOOLUP_TIME 1, MPC_TKO_RAMP_T 3, MPC_Z_VEL_P_ACC 4
    ramp = TakeoffRamp()
    assert ramp.update(0.01, None, True, True, p) is TakeoffState.DISARMED
    assert ramp.update(0.01, 0.5, True, True, p) is TakeoffState.SPOOLUP  # a climb asked: still spooling
    initial = -GRAVITY_M_S2 / p["MPC_Z_VEL_P_ACC"]
    assert ramp.limit_up_m_s(1.5, p) == pytest.approx(initial)
    assert ramp.update(0.01, 1.0, True, False, p) is TakeoffState.READY_FOR_TAKEOFF  # nothing asked yet
    assert ramp.update(0.01, 1.1, True, True, p) is TakeoffState.RAMPUP
    for _ in range(150):  # half the ramp
        ramp.update(0.01, 2.0, True, True, p)
    assert ramp.limit_up_m_s(1.5, p) == pytest.approx(initial + 0.5 * (1.5 - initial), abs=1e-9)
    for _ in range(151):
        ramp.update(0.01, 4.0, False, True, p)
    assert ramp.state is TakeoffState.FLIGHT and ramp.limit_up_m_s(1.5, p) == 1.5
    assert ramp.update(0.01, 9.0, True, False, p) is TakeoffState.READY_FOR_TAKEOFF  # landed again
    assert ramp.update(0.01, None, True, False, p) is TakeoffState.DISARMED


def test_a_zero_ramp_time_takes_off_at_once_after_the_spool_up() -> None:
    p = ParameterStore()
    p.set("MPC_TKO_RAMP_T", 0.0)
    ramp = TakeoffRamp()
    ramp.update(0.01, 1.0, True, True, p)  # spooled up: ready, and the climb starts the ramp
    assert ramp.update(0.01, 1.01, True, True, p) is TakeoffState.FLIGHT


async def test_lift_off_comes_after_the_spool_up_and_most_of_the_ramp_as_in_the_sitl_log() -> None:
    async with manual_vehicle(params={"MIS_TAKEOFF_ALT": 2.5}) as pilot:  # the log's MIS_TAKEOFF_ALT
        p = pilot.vehicle.params
        assert pilot.arm()[0].name == "ACCEPTED" and pilot.takeoff()[0].name == "ACCEPTED"
        t0 = pilot.now_s
        lift_off_s = None
        while lift_off_s is None and pilot.now_s - t0 < 10.0:
            pilot.step(0.01)
            if pilot.vehicle.truth().relative_altitude_m > LIFTED_M:
                lift_off_s = pilot.now_s - t0
        assert lift_off_s is not None
        # on the ground until the upward limit passes zero: the spool-up, then this fraction of the ramp
        fraction = GRAVITY_M_S2 / (GRAVITY_M_S2 + p["MPC_Z_VEL_P_ACC"] * p["MPC_TKO_SPEED"])
        assert lift_off_s >= p["COM_SPOOLUP_TIME"] + fraction * p["MPC_TKO_RAMP_T"]
        assert lift_off_s == pytest.approx(SITL_LOG_LIFT_OFF_S - SITL_LOG_ARMED_TAKEOFF_S, abs=0.5)
        pilot.step_until(lambda: pilot.vehicle.commander.mode is FlightMode.HOLD, 10.0, "takeoff complete")


async def test_the_spool_up_holds_an_offboard_climb_on_the_ground_too() -> None:
    """The ramp applies in every mode: armed in OFFBOARD with a climb setpoint, the vehicle stays on the
    ground through the spool-up."""
    async with manual_vehicle() as pilot:
        assert pilot.arm()[0].name == "ACCEPTED"
        pilot.fly_offboard((0.0, 0.0, -1.0), 0.8)  # 0.2 s of stream, then 0.8 s in OFFBOARD
        assert pilot.vehicle.truth().relative_altitude_m < LIFTED_M
        pilot.step(4.0)
        assert pilot.vehicle.truth().relative_altitude_m > 1.0
