"""RC: the mode switch applied at boot and at every RC regain (``ManualControl::Run``,
src/modules/manual_control/ManualControl.cpp: the slot's mode is requested at the first valid input after
``_previous_switches_initialized`` was cleared), RC loss per NAV_RCL_ACT after COM_RC_LOSS_T with
COM_FAIL_ACT_T of Hold first unless COM_RCL_EXCEPT exempts the intended mode
(``Failsafe::checkStateAndMode``, failsafe.cpp), and arming refused without RC in a manual mode or without
a GCS when NAV_DLL_ACT > 0 (rcAndDataLinkCheck.cpp)."""

from __future__ import annotations

import pytest

from sitl.mock_autopilot import Faults, FlightMode, mavlink2
from sitl.mock_autopilot.testing import manual_vehicle

TICK_S = 0.01


async def test_the_mode_switch_is_applied_at_boot() -> None:
    async with manual_vehicle(faults=Faults(rc_present=True, rc_mode="POSCTL")) as pilot:
        commander = pilot.vehicle.commander
        assert commander.mode is FlightMode.POSCTL and commander.intended_mode is FlightMode.POSCTL
        assert any("RC mode switch: POSCTL accepted" in e.text for e in commander.events)
    async with manual_vehicle() as pilot:  # the default mock: no RC, PX4 boots in Hold
        assert pilot.vehicle.commander.mode is FlightMode.HOLD


async def test_the_mode_switch_is_applied_again_when_rc_comes_back() -> None:
    async with manual_vehicle(faults=Faults(rc_present=True, rc_mode="POSCTL")) as pilot:
        pilot.take_off_and_hold()  # armed in POSCTL; the takeoff ends in HOLD
        commander = pilot.vehicle.commander
        assert commander.mode is FlightMode.HOLD
        pilot.step(2.0)
        assert commander.mode is FlightMode.HOLD  # the switch acts on a change only, not while held
        faults = pilot.vehicle.faults
        faults.rc_lost_at_s, faults.rc_regained_at_s = pilot.now_s, pilot.now_s + 1.0
        pilot.step(0.9)
        assert commander.mode is FlightMode.HOLD  # RC loss: Hold (COM_FAIL_ACT_T) before any action
        regained = faults.rc_regained_at_s
        pilot.step_until(lambda: commander.mode is FlightMode.POSCTL, 0.5, "switch applied on regain")
        assert pilot.now_s - regained <= TICK_S + 1e-9


@pytest.mark.parametrize(("except_mask", "exempt"), [(0, False), (4, True)])
async def test_rc_loss_in_offboard_with_and_without_the_com_rcl_except_bit(
    except_mask: int, exempt: bool
) -> None:
    params = {"COM_RCL_EXCEPT": except_mask}  # NAV_RCL_ACT 2 (Return), COM_FAIL_ACT_T 5, COM_RC_LOSS_T 0.5
    async with manual_vehicle(params=params, faults=Faults(rc_present=True)) as pilot:
        pilot.take_off_and_hold()
        pilot.fly_offboard((0.5, 0.0, 0.0), 1.0)
        commander = pilot.vehicle.commander
        lost_at = pilot.vehicle.faults.rc_lost_at_s = pilot.now_s
        if exempt:
            pilot.step(8.0)
            assert commander.mode is FlightMode.OFFBOARD and not commander.in_failsafe
            return
        pilot.step_until(lambda: commander.mode is FlightMode.HOLD, 1.0, "Hold before the RC-loss action")
        assert pilot.now_s - lost_at == pytest.approx(0.5, abs=TICK_S + 1e-9)  # COM_RC_LOSS_T
        held_at = pilot.now_s
        pilot.step_until(lambda: commander.mode is FlightMode.RTL, 6.0, "NAV_RCL_ACT Return")
        assert pilot.now_s - held_at == pytest.approx(5.0, abs=2 * TICK_S)  # COM_FAIL_ACT_T
        assert commander.in_failsafe


async def test_no_rc_failsafe_when_armed_without_rc() -> None:
    """Failsafe::updateArmingState: RC lost at arming makes RC optional until it is regained."""
    async with manual_vehicle() as pilot:
        pilot.take_off_and_hold()
        pilot.fly_offboard((0.5, 0.0, 0.0), 8.0)
        assert pilot.vehicle.commander.mode is FlightMode.OFFBOARD


def gcs_heartbeat() -> mavlink2.MAVLink_message:
    gcs = mavlink2.MAVLink(None, srcSystem=255)
    heartbeat = gcs.heartbeat_encode(mavlink2.MAV_TYPE_GCS, mavlink2.MAV_AUTOPILOT_INVALID, 0, 0, 0)
    heartbeat.pack(gcs)
    return heartbeat


@pytest.mark.parametrize(("dll_act", "action"), [(0, None), (1, FlightMode.HOLD), (2, FlightMode.RTL),
                                                 (3, FlightMode.LAND)])  # fmt: skip
async def test_gcs_connection_loss_in_offboard_takes_nav_dll_act(
    dll_act: int, action: FlightMode | None
) -> None:
    """Failsafe::checkStateAndMode: a GCS once heard and then silent for COM_DL_LOSS_T (10 s) is the GCS
    connection lost; NAV_DLL_ACT 0 (PX4's default) ignores it, 1-3 Hold, Return, Land (the framework's
    COM_FAIL_ACT_T Hold first for Return and Land)."""
    async with manual_vehicle(params={"NAV_DLL_ACT": dll_act}) as pilot:
        vehicle, commander = pilot.vehicle, pilot.vehicle.commander
        vehicle._on_message(gcs_heartbeat(), ("127.0.0.1", 0))  # a GCS from boot (NAV_DLL_ACT > 0 needs one)
        pilot.take_off_and_hold()
        pilot.fly_offboard((0.5, 0.0, 0.0), 1.0)
        vehicle._on_message(gcs_heartbeat(), ("127.0.0.1", 0))
        heard_at = pilot.now_s
        vehicle.faults.gcs_lost_at_s = pilot.now_s  # its later heartbeats are not heard
        vehicle._on_message(gcs_heartbeat(), ("127.0.0.1", 0))
        if action is None:
            pilot.step(20.0)
            assert commander.mode is FlightMode.OFFBOARD and not commander.in_failsafe
            return
        pilot.step_until(lambda: commander.mode is not FlightMode.OFFBOARD, 11.0, "the GCS-loss failsafe")
        assert pilot.now_s - heard_at == pytest.approx(vehicle.params["COM_DL_LOSS_T"], abs=2 * TICK_S)
        pilot.step_until(lambda: commander.mode is action, 6.0, f"NAV_DLL_ACT {dll_act}")
        assert commander.in_failsafe


async def test_arming_needs_rc_in_a_manual_mode_and_a_gcs_when_nav_dll_act_is_set() -> None:
    async with manual_vehicle(faults=Faults(rc_present=True, rc_mode="POSCTL")) as pilot:
        pilot.vehicle.faults.rc_lost_at_s = 0.0
        pilot.step(1.0)
        result, text = pilot.arm()
        assert result.name == "DENIED" and "no manual control input" in text
        assert pilot.set_mode(FlightMode.HOLD)[0].name == "ACCEPTED"
        assert pilot.arm()[0].name == "ACCEPTED"  # Hold does not need manual control
    async with manual_vehicle(params={"NAV_DLL_ACT": 2}) as pilot:
        result, text = pilot.arm()
        assert result.name == "DENIED" and "ground control station" in text
        pilot.vehicle._on_message(gcs_heartbeat(), ("127.0.0.1", 0))
        assert pilot.arm()[0].name == "ACCEPTED"
