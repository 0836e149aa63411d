"""Every injectable fault, and what a client observes when it is on (set at start or at run time)."""

from __future__ import annotations

import math
import time

import pytest

from sitl.mock_autopilot import Faults, FlightMode
from sitl.mock_autopilot import mavlink2 as m
from sitl.mock_autopilot.testing import FleetThread, PlainClient, loopback_configs

pytestmark = pytest.mark.timeout(60)
ACCEPTED, DENIED = m.MAV_RESULT_ACCEPTED, m.MAV_RESULT_DENIED


def count(client: PlainClient, kind: str, seconds: float) -> int:
    n, end = 0, time.monotonic() + seconds
    while time.monotonic() < end:
        if client.recv(kind, max(0.0, end - time.monotonic())) is not None:
            n += 1
    return n


def wait_truth(fleet, predicate, timeout_s: float = 20.0, system_id: int = 1) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate(fleet.vehicle(system_id).truth()):
            return
        time.sleep(0.01)
    raise AssertionError(f"condition not reached; truth {fleet.vehicle(system_id).truth()}")


def fly(client: PlainClient, fleet, offboard: bool = False) -> None:
    assert client.heartbeat() is not None
    assert client.command(m.MAV_CMD_COMPONENT_ARM_DISARM, 1) == ACCEPTED
    assert client.command(m.MAV_CMD_NAV_TAKEOFF, *([math.nan] * 7)) == ACCEPTED
    wait_truth(fleet, lambda t: t.mode is FlightMode.HOLD)
    if offboard:
        for _ in range(10):
            client.velocity(0, 0, 0)
            time.sleep(0.02)
        assert client.set_mode(6) == ACCEPTED


def test_drop_out_fraction_thins_telemetry_and_drop_in_loses_requests() -> None:
    (config, port), = loopback_configs(1, faults=Faults(drop_out_fraction=0.5))
    with FleetThread([config]) as fleet, PlainClient(port) as client:
        client.drain()
        got = count(client, "ATTITUDE", 1.0)
        assert 15 <= got <= 35  # 50 Hz, half dropped
        vehicle = fleet.vehicle(1)
        vehicle.faults.drop_out_fraction = 0.0  # at run time
        vehicle.faults.drop_in_fraction = 0.5
        answered = 0
        for _ in range(60):
            client.conn.mav.param_request_read_send(1, 1, b"MIS_TAKEOFF_ALT", -1)
            if client.recv("PARAM_VALUE", 0.05) is not None:
                answered += 1
        assert 15 <= answered <= 45
        assert 15 <= vehicle.endpoint.stats.dropped_in <= 45


def test_latency_and_jitter_delay_the_answers() -> None:
    (config, port), = loopback_configs(1, faults=Faults(latency_s=0.1, jitter_s=0.05))
    with FleetThread([config]), PlainClient(port) as client:
        assert client.heartbeat() is not None
        round_trips = []
        for _ in range(5):
            client.drain()
            sent = time.monotonic()
            client.conn.mav.param_request_read_send(1, 1, b"MIS_TAKEOFF_ALT", -1)
            assert client.recv("PARAM_VALUE", 2.0) is not None
            round_trips.append(time.monotonic() - sent)
        assert min(round_trips) >= 0.2  # 100 ms each way at least


def test_blackout_silences_the_link_both_ways_for_its_span() -> None:
    (config, port), = loopback_configs(1)
    with FleetThread([config]) as fleet, PlainClient(port) as client:
        assert client.heartbeat() is not None
        now = fleet.clock.now_s()
        fleet.vehicle(1).faults.blackouts_s = [(now + 0.2, now + 1.2)]
        client.drain()
        time.sleep(0.3)
        client.drain()
        assert client.command(m.MAV_CMD_COMPONENT_ARM_DISARM, 1, timeout_s=0.5) is None  # inbound dead
        assert client.recv("ATTITUDE", 0.2) is None  # outbound dead
        assert not fleet.vehicle(1).truth().armed
        wait_truth(fleet, lambda t: t.time_s > now + 1.25)
        assert client.recv("ATTITUDE", 1.0) is not None
        assert client.command(m.MAV_CMD_COMPONENT_ARM_DISARM, 1) == ACCEPTED


def test_deny_arming_fails_the_prearm_check_bit_and_denies_arm() -> None:
    (config, port), = loopback_configs(1, faults=Faults(deny_arming=True))
    with FleetThread([config]) as fleet, PlainClient(port) as client:
        status = client.recv("SYS_STATUS")
        assert not status.onboard_control_sensors_health & m.MAV_SYS_STATUS_PREARM_CHECK
        assert client.command(m.MAV_CMD_COMPONENT_ARM_DISARM, 1) == DENIED
        text = client.recv("STATUSTEXT", 1.0)
        assert text is not None and text.text.startswith("Arming denied")  # as PX4 tells the operator
        fleet.vehicle(1).faults.deny_arming = False
        assert client.command(m.MAV_CMD_COMPONENT_ARM_DISARM, 1) == ACCEPTED


def test_reject_offboard_denies_the_mode_even_with_a_stream() -> None:
    (config, port), = loopback_configs(1, faults=Faults(reject_offboard=True))
    with FleetThread([config], speed=4.0) as fleet, PlainClient(port) as client:
        fly(client, fleet)
        for _ in range(10):
            client.velocity(0, 0, 0)
            time.sleep(0.02)
        assert client.set_mode(6) == DENIED
        assert fleet.vehicle(1).truth().mode is FlightMode.HOLD


def test_never_ack_and_ack_only_the_second_try() -> None:
    arm = m.MAV_CMD_COMPONENT_ARM_DISARM
    (config, port), = loopback_configs(1, faults=Faults(never_ack={arm}))
    with FleetThread([config]) as fleet, PlainClient(port) as client:
        assert client.heartbeat() is not None
        assert client.command(arm, 1, timeout_s=0.3) is None
        assert client.command(arm, 1, timeout_s=0.3) is None
        assert not fleet.vehicle(1).truth().armed  # not executed either
        fleet.vehicle(1).faults = Faults(ack_second_try={arm})
        assert client.command(arm, 1, timeout_s=0.3) is None  # first try ignored
        assert client.command(arm, 1, timeout_s=0.3, confirmation=1) == ACCEPTED  # the retry is answered
        assert fleet.vehicle(1).truth().armed


def test_pilot_takeover_switches_out_of_offboard_and_holds() -> None:
    (config, port), = loopback_configs(1)
    with FleetThread([config], speed=4.0) as fleet, PlainClient(port) as client:
        fly(client, fleet, offboard=True)
        vehicle = fleet.vehicle(1)
        vehicle.faults.takeover_at_s = fleet.clock.now_s() + 1.0
        for _ in range(40):  # the companion keeps streaming 1 m/s north
            client.velocity(1.0, 0, 0)
            time.sleep(0.02)
        assert client.custom_mode()[:2] == (3, 0)  # POSCTL, seen in HEARTBEAT
        assert vehicle.truth().mode is FlightMode.POSCTL
        event = next(e for e in vehicle.events if "pilot takeover" in e.text)
        north = vehicle.truth().position_ned_m[0]
        time.sleep(0.5)
        assert abs(vehicle.truth().position_ned_m[0] - north) < 0.5  # setpoints no longer obeyed
        assert event.time_s >= vehicle.faults.takeover_at_s


def test_low_battery_is_reported_denies_arming_and_triggers_the_battery_failsafe() -> None:
    (config, port), = loopback_configs(1, params={"COM_LOW_BAT_ACT": 3})
    with FleetThread([config], speed=4.0) as fleet, PlainClient(port) as client:
        vehicle = fleet.vehicle(1)
        vehicle.faults.battery_fraction = 0.10
        client.drain()
        assert client.recv("SYS_STATUS", condition=lambda s: s.battery_remaining == 10) is not None
        assert client.recv("BATTERY_STATUS").battery_remaining == 10
        assert client.command(m.MAV_CMD_COMPONENT_ARM_DISARM, 1) == DENIED  # below BAT_LOW_THR
        vehicle.faults.battery_fraction = None
        fly(client, fleet)
        vehicle.faults.battery_fraction = 0.06  # below BAT_CRIT_THR in flight: Return
        wait_truth(fleet, lambda t: t.mode is FlightMode.RTL, 5)
        assert client.custom_mode()[:2] == (4, 5)


def test_position_loss_stops_position_messages_clears_health_and_lands() -> None:
    (config, port), = loopback_configs(1)
    with FleetThread([config], speed=4.0) as fleet, PlainClient(port) as client:
        fly(client, fleet, offboard=True)
        vehicle = fleet.vehicle(1)
        vehicle.faults.position_lost_at_s = fleet.clock.now_s()
        wait_truth(fleet, lambda t: t.mode is FlightMode.LAND, 5)
        client.drain()
        status = client.recv("SYS_STATUS")
        assert not status.onboard_control_sensors_health & m.MAV_SYS_STATUS_SENSOR_GPS
        assert client.recv(["GLOBAL_POSITION_INT", "LOCAL_POSITION_NED"], 0.5) is None
        assert client.recv("ATTITUDE", 0.5) is not None
        assert client.set_mode(4, 3) == DENIED  # HOLD needs a position
        wait_truth(fleet, lambda t: not t.armed, 20)


def test_vehicle_failure_falls_to_the_ground_and_goes_silent() -> None:
    (config, port), = loopback_configs(1)
    with FleetThread([config], speed=2.0) as fleet, PlainClient(port) as client:
        fly(client, fleet, offboard=True)
        vehicle = fleet.vehicle(1)
        vehicle.faults.vehicle_failure_at_s = fleet.clock.now_s()
        client.drain()
        hb = client.recv("HEARTBEAT", 2.0, condition=lambda h: h.system_status == m.MAV_STATE_EMERGENCY)
        assert hb is not None
        wait_truth(fleet, lambda t: t.silent, 10)
        truth = vehicle.truth()
        assert truth.landed and truth.failed and truth.position_ned_m[2] == 0.0
        time.sleep(0.1)
        client.drain()
        assert client.recv(None, 1.0) is None  # nothing at all any more
        assert client.command(m.MAV_CMD_COMPONENT_ARM_DISARM, 0, timeout_s=0.3) is None
