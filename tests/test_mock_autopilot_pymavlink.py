"""The mock PX4 autopilot driven by a plain pymavlink client (COMMAND_LONG, SET_POSITION_TARGET_LOCAL_NED
and the parameter protocol only), with the fleet running in a background thread."""

from __future__ import annotations

import math
import time

import pytest

from sitl.mock_autopilot import FlightMode
from sitl.mock_autopilot import mavlink2 as m
from sitl.mock_autopilot.dynamics import FlightLimits
from sitl.mock_autopilot.params import decode_int32_bytewise, encode_int32_bytewise
from sitl.mock_autopilot.testing import FleetThread, PlainClient, loopback_configs

pytestmark = pytest.mark.timeout(60)
ACCEPTED, DENIED = m.MAV_RESULT_ACCEPTED, m.MAV_RESULT_DENIED
HOLD, OFFBOARD, POSCTL = (4, 3), (6, 0), (3, 0)


def stream(client: PlainClient, seconds: float, fn, *args: float, hz: float = 50.0) -> None:
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        fn(*args)
        time.sleep(1.0 / hz)


def wait_truth(fleet, system_id: int, predicate, timeout_s: float = 20.0) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate(fleet.vehicle(system_id).truth()):
            return
        time.sleep(0.01)
    raise AssertionError(f"condition not reached; truth {fleet.vehicle(system_id).truth()}")


def arm_and_take_off(client: PlainClient, fleet) -> None:
    assert client.heartbeat() is not None
    assert client.command(m.MAV_CMD_COMPONENT_ARM_DISARM, 1) == ACCEPTED
    assert client.command(m.MAV_CMD_NAV_TAKEOFF, *([math.nan] * 7)) == ACCEPTED
    wait_truth(fleet, 1, lambda t: t.mode is FlightMode.HOLD and t.relative_altitude_m > 2.0)


def test_plain_pymavlink_mission_takeoff_offboard_velocity_and_position_land() -> None:
    (config, port), = loopback_configs(1)
    with FleetThread([config], speed=4.0) as fleet, PlainClient(port) as client:
        arm_and_take_off(client, fleet)
        assert client.set_mode(6) == DENIED  # no setpoint stream yet: PX4 refuses OFFBOARD
        stream(client, 0.3, client.velocity, 0, 0, 0)
        assert client.set_mode(6) == ACCEPTED
        stream(client, 1.0, client.velocity, 2.0, 0, 0)  # 4 s of vehicle time at 2 m/s north
        t = fleet.vehicle(1).truth()
        assert t.mode is FlightMode.OFFBOARD
        assert t.velocity_ned_m_s[0] == pytest.approx(2.0, abs=0.05)
        # steady speed: tilted just enough to hold the airframe's linear drag (it was level with no drag)
        air = FlightLimits().airframe
        drag_tilt_rad = math.atan(air.drag_n_per_m_s * 2.0 / (air.mass_kg * 9.80665))
        assert t.pitch_rad == pytest.approx(-drag_tilt_rad, abs=0.01)
        client.drain()
        pos = client.recv("LOCAL_POSITION_NED")
        assert pos.x > 5.0 and pos.vx == pytest.approx(2.0, abs=0.1)
        stream(client, 1.5, client.position, 0.0, 0.0, -3.0)  # back over home at 3 m
        t = fleet.vehicle(1).truth()
        assert math.hypot(*t.position_ned_m[:2]) < 0.3 and t.position_ned_m[2] == pytest.approx(-3.0, abs=0.2)
        assert client.set_mode(*HOLD) == ACCEPTED
        assert client.command(m.MAV_CMD_NAV_LAND) == ACCEPTED
        wait_truth(fleet, 1, lambda t: not t.armed)
        main_sub_armed = client.custom_mode()
        deadline = time.monotonic() + 3
        while main_sub_armed[2] and time.monotonic() < deadline:
            main_sub_armed = client.custom_mode()
        assert main_sub_armed[2] is False
        assert fleet.vehicle(1).truth().landed


def test_every_command_long_is_acknowledged_and_unknown_ones_are_unsupported() -> None:
    (config, port), = loopback_configs(1)
    with FleetThread([config]), PlainClient(port) as client:
        assert client.heartbeat() is not None
        assert client.command(31000) == m.MAV_RESULT_UNSUPPORTED  # MAV_CMD_USER_1
        assert client.command(m.MAV_CMD_NAV_TAKEOFF) == DENIED  # disarmed
        assert client.command(m.MAV_CMD_COMPONENT_ARM_DISARM, 0) == ACCEPTED  # already disarmed
        assert client.set_mode(4, 4) == DENIED  # MISSION without a mission
        assert client.set_mode(9, 0) == DENIED  # no such mode


def test_set_message_interval_and_request_message_are_honoured() -> None:
    (config, port), = loopback_configs(1)
    with FleetThread([config]) as fleet, PlainClient(port) as client:
        assert client.heartbeat() is not None
        assert client.command(m.MAV_CMD_REQUEST_MESSAGE, m.MAVLINK_MSG_ID_AUTOPILOT_VERSION) == ACCEPTED
        version = client.recv("AUTOPILOT_VERSION")
        assert version is not None and version.capabilities & m.MAV_PROTOCOL_CAPABILITY_MAVLINK2
        home_id = m.MAVLINK_MSG_ID_HOME_POSITION
        assert client.command(m.MAV_CMD_SET_MESSAGE_INTERVAL, home_id, 100_000) == ACCEPTED
        stats = fleet.vehicle(1).endpoint.stats
        before, t0 = stats.sent[m.MAVLINK_MSG_ID_HOME_POSITION], fleet.clock.now_s()
        time.sleep(1.0)
        rate = (stats.sent[m.MAVLINK_MSG_ID_HOME_POSITION] - before) / (fleet.clock.now_s() - t0)
        assert 8.0 <= rate <= 11.0  # 10 Hz asked, 0.5 Hz default
        assert client.command(m.MAV_CMD_SET_MESSAGE_INTERVAL, m.MAVLINK_MSG_ID_ATTITUDE, -1) == ACCEPTED
        client.recv("ATTITUDE", 0.2)  # drain what was in flight
        assert client.recv("ATTITUDE", 0.5) is None
        assert client.command(m.MAV_CMD_SET_MESSAGE_INTERVAL, 9999, 100_000) == DENIED


def test_parameter_protocol_list_read_set_with_echo() -> None:
    (config, port), = loopback_configs(1)
    with FleetThread([config], speed=4.0) as fleet, PlainClient(port) as client:
        assert client.heartbeat() is not None
        client.conn.mav.param_request_list_send(1, 1)
        seen = {}
        while (msg := client.recv("PARAM_VALUE", 1.0)) is not None:
            seen[msg.param_id] = msg
            if len(seen) == msg.param_count:
                break
        assert {"COM_OF_LOSS_T", "COM_OBL_RC_ACT", "MIS_TAKEOFF_ALT", "MPC_XY_VEL_MAX"} <= set(seen)
        assert decode_int32_bytewise(seen["MAV_SYS_ID"].param_value) == 1  # PX4: int32 sent byte-wise
        client.conn.mav.param_request_read_send(1, 1, b"MPC_XY_VEL_MAX", -1)
        assert client.recv("PARAM_VALUE").param_value == pytest.approx(12.0)
        client.conn.mav.param_set_send(1, 1, b"MPC_XY_VEL_MAX", 3.0, m.MAV_PARAM_TYPE_REAL32)
        echo = client.recv("PARAM_VALUE", condition=lambda p: p.param_id == "MPC_XY_VEL_MAX")
        assert echo.param_value == pytest.approx(3.0)
        as_wire = encode_int32_bytewise(4)
        client.conn.mav.param_set_send(1, 1, b"COM_OBL_RC_ACT", as_wire, m.MAV_PARAM_TYPE_INT32)
        echo = client.recv("PARAM_VALUE", condition=lambda p: p.param_id == "COM_OBL_RC_ACT")
        assert decode_int32_bytewise(echo.param_value) == 4
        client.conn.mav.param_set_send(1, 1, b"MPC_XY_VEL_MAX", 99.0, m.MAV_PARAM_TYPE_REAL32)
        echo = client.recv("PARAM_VALUE", condition=lambda p: p.param_id == "MPC_XY_VEL_MAX")
        assert echo.param_value == pytest.approx(3.0)  # out of range: refused, old value echoed
        # the set changes behaviour: the speed limit now caps a 10 m/s command at 3 m/s
        arm_and_take_off(client, fleet)
        stream(client, 0.3, client.velocity, 0, 0, 0)
        assert client.set_mode(6) == ACCEPTED
        stream(client, 0.8, client.velocity, 10.0, 0, 0)  # 3.2 s of vehicle time
        # PX4's PID settles on the limited setpoint after a tilt-saturated start, overshooting ~2 %
        assert fleet.vehicle(1).truth().velocity_ned_m_s[0] == pytest.approx(3.0, abs=0.1)


def test_two_vehicles_answer_only_commands_for_their_own_system_id() -> None:
    configs = [c for c, _ in loopback_configs(2)]
    ports = [c.remote_port for c in configs]
    with FleetThread(configs) as fleet, PlainClient(ports[0], 1) as one, PlainClient(ports[1], 2) as two:
        assert one.heartbeat() and two.heartbeat()
        # a command for system 2 sent to vehicle 1's socket is ignored (no ack, no arming)
        one.conn.mav.command_long_send(2, 1, m.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
        assert one.recv("COMMAND_ACK", 0.5) is None
        assert two.command(m.MAV_CMD_COMPONENT_ARM_DISARM, 1) == ACCEPTED
        assert fleet.vehicle(2).truth().armed and not fleet.vehicle(1).truth().armed
        assert one.heartbeat().get_srcSystem() == 1 and two.heartbeat().get_srcSystem() == 2


def test_garbage_and_unusable_setpoints_are_counted_and_dropped() -> None:
    (config, port), = loopback_configs(1)
    with FleetThread([config]) as fleet, PlainClient(port) as client:
        assert client.heartbeat() is not None
        vehicle = fleet.vehicle(1)
        host, mock_port = vehicle.local_address
        client.conn.port.sendto(b"\xfd\x09garbage-not-mavlink" * 3, (host, mock_port))
        nan = float("nan")
        client.velocity(nan, 0.0, 0.0)  # non-finite value in a used field
        client.conn.mav.set_position_target_local_ned_send(  # unsupported frame (GLOBAL)
            0, 1, 1, m.MAV_FRAME_GLOBAL, 0b0000_1001_1100_0111, 0, 0, 0, 1, 0, 0, 0, 0, 0, 0, 0
        )
        deadline = time.monotonic() + 3
        while vehicle.rejected_setpoints < 2 and time.monotonic() < deadline:
            time.sleep(0.01)
        assert vehicle.rejected_setpoints == 2 and vehicle.setpoints_received == 0
        assert vehicle.endpoint.stats.bad_packets >= 1
        assert client.command(m.MAV_CMD_COMPONENT_ARM_DISARM, 1) == ACCEPTED  # still alive and well
