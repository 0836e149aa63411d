"""The MAVSDK adapter against the mock autopilot: connect, health, arm, take off, offboard, hold, land."""

from __future__ import annotations

import asyncio
import math

import pytest

from companion.flight.autopilot import HOLD, OFFBOARD, AutopilotAdapter, AutopilotError
from companion.flight.frames import MissionFrame
from sitl.mock_autopilot import FlightMode, MockFleet
from sitl.mock_autopilot.testing import free_udp_ports, loopback_configs

pytestmark = pytest.mark.slow


@pytest.fixture
async def mock_and_adapter():
    (config, client_port), = loopback_configs(1, params={"MIS_TAKEOFF_ALT": 3.0})
    async with MockFleet([config]) as fleet:
        adapter = AutopilotAdapter(f"udpin://127.0.0.1:{client_port}")
        await adapter.connect(timeout_s=10.0)
        try:
            yield fleet.vehicle(config.system_id), adapter
        finally:
            await adapter.close()


async def test_no_autopilot_is_a_clear_error() -> None:
    (port,) = free_udp_ports(1)
    adapter = AutopilotAdapter(f"udpin://127.0.0.1:{port}")
    with pytest.raises(AutopilotError, match=f"no autopilot heard on .*{port}"):
        await adapter.connect(timeout_s=0.5)


async def test_bad_url_is_a_clear_error() -> None:
    with pytest.raises(AutopilotError, match="cannot open autopilot connection 'nonsense://x'"):
        await AutopilotAdapter("nonsense://x").connect(timeout_s=0.5)


async def test_cache_sees_health_and_position_in_the_mission_frame(mock_and_adapter) -> None:
    vehicle, adapter = mock_and_adapter
    await adapter.wait_healthy(timeout_s=10.0)
    await adapter.wait_until(lambda: adapter.telemetry.get("position") is not None, 5.0, "position")
    truth = vehicle.truth()
    frame = MissionFrame(truth.latitude_deg, truth.longitude_deg, truth.altitude_amsl_m)
    position = adapter.telemetry.value("position")
    offset_m = frame.to_ned_m(position.latitude_deg, position.longitude_deg, position.absolute_altitude_m)
    assert float(max(abs(offset_m))) < 0.05
    assert adapter.telemetry.age_s("position") < 1.0
    assert adapter.flight_mode is not None


async def test_fly_offboard_then_watchdog_hold_then_land(mock_and_adapter) -> None:
    vehicle, adapter = mock_and_adapter
    await adapter.wait_healthy(timeout_s=10.0)
    await adapter.arm()
    await adapter.takeoff()
    await adapter.wait_until(lambda: vehicle.truth().relative_altitude_m > 2.8, 20.0, "take-off altitude")

    await adapter.start_offboard((0.0, 0.0, 0.0), 0.0)
    assert adapter.flight_mode == OFFBOARD
    north_start_m = vehicle.truth().position_ned_m[0]
    for _ in range(40):  # 2 s at 20 Hz, 2 m/s north
        await adapter.set_velocity_ned((2.0, 0.0, 0.0), 90.0)
        await asyncio.sleep(0.05)
    truth = vehicle.truth()
    assert truth.mode == FlightMode.OFFBOARD
    assert truth.velocity_ned_m_s[0] == pytest.approx(2.0, abs=0.3)
    assert truth.position_ned_m[0] - north_start_m > 2.5  # ~4 m minus the lag
    assert math.degrees(truth.yaw_rad) == pytest.approx(90.0, abs=10.0)

    # The watchdog's path: from another thread, without the event loop.
    await asyncio.get_running_loop().run_in_executor(None, adapter.emergency_hold_blocking)
    await adapter.wait_for_mode(HOLD, timeout_s=3.0)
    assert vehicle.truth().mode == FlightMode.HOLD
    await adapter.wait_until(lambda: abs(vehicle.truth().velocity_ned_m_s[0]) < 0.3, 5.0, "stopped")

    await adapter.land()
    await adapter.wait_until(lambda: not vehicle.truth().armed, 30.0, "landed and disarmed")
    await adapter.wait_until(lambda: not adapter.armed, 3.0, "telemetry shows disarmed")


async def test_denied_arming_names_the_result(mock_and_adapter) -> None:
    vehicle, adapter = mock_and_adapter
    await adapter.wait_healthy(timeout_s=10.0)
    vehicle.faults.deny_arming = True
    with pytest.raises(AutopilotError, match="arm failed: COMMAND_DENIED"):
        await adapter.arm()


async def test_non_finite_setpoint_is_refused(mock_and_adapter) -> None:
    _, adapter = mock_and_adapter
    with pytest.raises(AutopilotError, match="non-finite"):
        await adapter.set_velocity_ned((float("nan"), 0.0, 0.0), 0.0)


async def test_stop_offboard_stream_ends_the_resend_without_a_mode_command(mock_and_adapter) -> None:
    vehicle, adapter = mock_and_adapter
    await adapter.wait_healthy(timeout_s=10.0)
    await adapter.set_velocity_ned((0.0, 0.0, 0.0), 0.0)
    await asyncio.sleep(0.3)  # MAVSDK re-sends at 20 Hz
    assert adapter.offboard_streaming
    assert vehicle.commander.last_setpoint_s is not None
    assert vehicle.now_s() - vehicle.commander.last_setpoint_s < 0.2
    events_before = len(vehicle.events)
    mode_before = vehicle.truth().mode
    adapter.stop_offboard_stream()
    assert not adapter.offboard_streaming
    await asyncio.sleep(0.2)  # a datagram already on its way may still land
    stopped_s = vehicle.commander.last_setpoint_s
    await asyncio.sleep(0.8)
    assert vehicle.commander.last_setpoint_s == stopped_s  # nothing re-sent
    assert vehicle.truth().mode is mode_before and len(vehicle.events) == events_before  # no mode command
    assert adapter.flight_mode_now() == mode_before.name
    adapter.stop_offboard_stream()  # idempotent
    await adapter.set_velocity_ned((0.0, 0.0, 0.0), 0.0)  # a later sortie streams again
    await asyncio.sleep(0.3)
    assert vehicle.commander.last_setpoint_s > stopped_s
