"""The mock PX4 autopilot driven by a real MAVSDK 4 client (mavsdk.asyncio) over loopback UDP."""

from __future__ import annotations

import asyncio
import contextlib
import math
import time
from collections.abc import AsyncIterator

import numpy as np
import pytest
from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
from mavsdk.asyncio.plugins.action import ActionAsync, ActionError
from mavsdk.asyncio.plugins.offboard import OffboardAsync, OffboardError, VelocityNedYaw
from mavsdk.asyncio.plugins.param import ParamAsync
from mavsdk.asyncio.plugins.telemetry import FlightMode as MavsdkFlightMode
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

from sitl.mock_autopilot import FlightMode, GeodeticPoint, MockFleet, MockVehicle, geodetic_to_ned, mavlink2
from sitl.mock_autopilot.dynamics import AirframeState, VelocityCommand, step_powered
from sitl.mock_autopilot.navigation import braking_distance_m
from sitl.mock_autopilot.testing import free_udp_ports, loopback_configs
from sitl.multicopter.model import velocity_step_lag_s

pytestmark = pytest.mark.timeout(60)


class Client:
    """One MAVSDK system and its plugins."""

    def __init__(self, system: object) -> None:
        self.system = system
        self.action = ActionAsync(system)
        self.offboard = OffboardAsync(system)
        self.telemetry = TelemetryAsync(system)
        self.param = ParamAsync(system)

    async def wait_healthy(self, timeout_s: float = 10.0) -> None:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            h = await self.telemetry.health()
            if h.is_armable and h.is_global_position_ok and h.is_local_position_ok and h.is_home_position_ok:
                return
            await asyncio.sleep(0.05)
        raise AssertionError(f"vehicle never healthy: {h}")

    async def wait_mode(self, mode: MavsdkFlightMode, timeout_s: float = 10.0) -> float:
        """Poll MAVSDK's flight mode until ``mode``; return the monotonic time it was seen."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if await self.telemetry.flight_mode() == mode:
                return time.monotonic()
            await asyncio.sleep(0.01)
        last = await self.telemetry.flight_mode()
        raise AssertionError(f"MAVSDK never saw {mode.name}, last {last.name}")


@contextlib.asynccontextmanager
async def mavsdk_client(
    port: int, system_id: int | None = None, listen_host: str = "127.0.0.1"
) -> AsyncIterator[Client]:
    config = Configuration.create_with_component_type(ComponentType.COMPANION_COMPUTER)
    async with Mavsdk(config) as drone:
        await drone.add_any_connection(f"udpin://{listen_host}:{port}")
        if system_id is None:
            system = await drone.first_autopilot(timeout_s=10)
        else:
            system = None
            for _ in range(200):
                found = [s for s in await drone.get_systems() if await s.get_system_id() == system_id]
                if found:
                    system = found[0]
                    break
                await asyncio.sleep(0.05)
        assert system is not None, "no autopilot discovered"
        yield Client(system)


async def take_off(client: Client, fleet: MockFleet, vehicle: MockVehicle) -> None:
    await client.wait_healthy()
    await client.action.arm()
    await client.action.takeoff()
    await fleet.wait_until(lambda: vehicle.truth().mode is FlightMode.HOLD, 20, "takeoff complete")


async def test_mavsdk_flies_a_velocity_circle_and_reads_back_the_path() -> None:
    speed = 2.0
    (config, port), = loopback_configs(1)
    # the client listens as PX4's docs say (udpin://0.0.0.0:port); the mock still only sends to 127.0.0.1
    fleet = MockFleet([config], speed=speed)
    async with fleet, mavsdk_client(port, listen_host="0.0.0.0") as client:
        vehicle = fleet.vehicles[0]
        await take_off(client, fleet, vehicle)
        truth = vehicle.truth()
        assert truth.armed and abs(truth.relative_altitude_m - 2.5) < 0.35  # MIS_TAKEOFF_ALT default

        await client.offboard.set_velocity_ned(VelocityNedYaw(0.0, 0.0, 0.0, 0.0))
        await client.offboard.start()
        await client.wait_mode(MavsdkFlightMode.OFFBOARD)

        radius_m, speed_m_s = 3.0, 2.0
        omega = speed_m_s / radius_m
        commands: list[tuple[float, np.ndarray]] = []
        readings: list[tuple[float, np.ndarray]] = []
        start_state = vehicle.airframe
        t0 = fleet.clock.now_s()

        async def record() -> None:
            async for pv in client.telemetry.subscribe_position_velocity_ned():
                p = pv.position
                readings.append((fleet.clock.now_s() - t0, np.array([p.north_m, p.east_m, p.down_m])))

        recorder = asyncio.create_task(record())
        duration_s = 2 * math.pi / omega  # one full circle (vehicle time)
        while (t := fleet.clock.now_s() - t0) < duration_s:
            v = np.array([-speed_m_s * math.sin(omega * t), speed_m_s * math.cos(omega * t), 0.0])
            commands.append((t, v))
            await client.offboard.set_velocity_ned(VelocityNedYaw(*v, 0.0))
            await asyncio.sleep(0.02)  # 50 Hz of real time
        recorder.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await recorder

        # What the model predicts for this command history (zero-order hold, same limits).
        predicted = _replay(start_state, commands, vehicle.limits(), [t for t, _ in readings])
        # The ideal path: the commanded velocity integrated.
        ideal = _integrate(start_state.position_ned_m, commands, [t for t, _ in readings])
        got = np.array([p for _, p in readings])
        assert len(got) > 0.8 * 30 * duration_s  # ~30 Hz LOCAL_POSITION_NED
        model_error = np.linalg.norm(got - predicted, axis=1)
        lag_bound_m = 2 * speed_m_s * velocity_step_lag_s(vehicle.limits().px4) + 0.2
        path_error = np.linalg.norm(got - ideal, axis=1)
        print(f"circle: {len(got)} positions, max |telemetry - model| {model_error.max():.3f} m, "
              f"max |telemetry - commanded path| {path_error.max():.3f} m (bound {lag_bound_m:.2f} m)")
        assert model_error.max() < 0.25, f"telemetry vs model: max {model_error.max():.3f} m"
        assert path_error.max() < lag_bound_m, f"telemetry vs commanded path: max {path_error.max():.3f} m"
        assert abs(got[:, 2] - start_state.position_ned_m[2]).max() < 0.1  # level circle

        await client.offboard.stop()
        await client.wait_mode(MavsdkFlightMode.HOLD)
        await client.action.land()
        await fleet.wait_until(lambda: not vehicle.truth().armed, 30, "auto-disarm after landing")
        assert vehicle.truth().landed
        deadline = time.monotonic() + 5
        while await client.telemetry.armed() and time.monotonic() < deadline:
            await asyncio.sleep(0.05)
        assert not await client.telemetry.armed()


def _replay(state: AirframeState, commands, limits, times: list[float]) -> np.ndarray:
    out, i, t, dt = [], 0, 0.0, 0.002
    for target in times:
        while t < target:
            while i + 1 < len(commands) and commands[i + 1][0] <= t:
                i += 1
            state = step_powered(state, VelocityCommand(tuple(commands[i][1]), yaw_rad=0.0), limits, dt)
            t += dt
        out.append(state.position_ned_m.copy())
    return np.array(out)


def _integrate(start: np.ndarray, commands, times: list[float]) -> np.ndarray:
    out, i, t, p, dt = [], 0, 0.0, start.astype(float).copy(), 0.002
    for target in times:
        while t < target:
            while i + 1 < len(commands) and commands[i + 1][0] <= t:
                i += 1
            p = p + commands[i][1] * dt
            t += dt
        out.append(p.copy())
    return np.array(out)


async def test_arming_twice_is_accepted_and_disarm_on_the_ground_works() -> None:
    (config, port), = loopback_configs(1)
    async with MockFleet([config]) as fleet, mavsdk_client(port) as client:
        await client.wait_healthy()
        await client.action.arm()
        await client.action.arm()  # PX4 accepts arming when armed
        assert fleet.vehicles[0].truth().armed
        await client.action.disarm()
        assert not fleet.vehicles[0].truth().armed


async def test_offboard_loss_fails_safe_after_com_of_loss_t_and_mavsdk_sees_it() -> None:
    """A pymavlink streamer feeds setpoints and switches to OFFBOARD, then stops; MAVSDK watches."""
    from pymavlink import mavutil

    loss_s = 0.5
    (config, port), = loopback_configs(1, params={"COM_OF_LOSS_T": loss_s, "COM_OBL_RC_ACT": 5})
    async with MockFleet([config]) as fleet, mavsdk_client(port) as client:
        vehicle = fleet.vehicles[0]
        await take_off(client, fleet, vehicle)
        host, mock_port = vehicle.local_address
        streamer = mavutil.mavlink_connection(f"udpout:{host}:{mock_port}", source_system=200)
        try:
            mav = streamer.mav
            for _ in range(10):  # 10 Hz for 1 s
                mav.set_position_target_local_ned_send(
                    0, vehicle.system_id, 1, mavlink2.MAV_FRAME_LOCAL_NED, 0b0000_1101_1100_0111,
                    0, 0, 0, 0.5, 0, 0, 0, 0, 0, 0, 0,
                )
                await asyncio.sleep(0.1)
            mav.command_long_send(vehicle.system_id, 1, mavlink2.MAV_CMD_DO_SET_MODE, 0, 1, 6, 0, 0, 0, 0, 0)
            for _ in range(5):
                mav.set_position_target_local_ned_send(
                    0, vehicle.system_id, 1, mavlink2.MAV_FRAME_LOCAL_NED, 0b0000_1101_1100_0111,
                    0, 0, 0, 0.5, 0, 0, 0, 0, 0, 0, 0,
                )
                await asyncio.sleep(0.1)
            await client.wait_mode(MavsdkFlightMode.OFFBOARD)
            stopped = time.monotonic()
            seen = await client.wait_mode(MavsdkFlightMode.HOLD, timeout_s=5)
        finally:
            streamer.close()
        failsafe = next(e for e in vehicle.events if "offboard setpoints lost" in e.text)
        assert failsafe.mode is FlightMode.HOLD  # COM_OBL_RC_ACT = 5
        last_setpoint = vehicle.commander.last_setpoint_s
        # failsafe on the vehicle clock: COM_OF_LOSS_T after the last setpoint, within one telemetry
        # period (LOCAL_POSITION_NED, 30 Hz); the vehicle checks every 10 ms tick
        assert loss_s < failsafe.time_s - last_setpoint <= loss_s + 1.0 / 30.0
        # MAVSDK learns it from the next HEARTBEAT (1 Hz)
        assert seen - stopped < loss_s + 1.0 + 0.5


async def test_two_vehicles_one_mavsdk_each_addressed_by_its_own_system_id() -> None:
    port = free_udp_ports(1)[0]
    homes = [GeodeticPoint(47.3977, 8.5456, 488.0), GeodeticPoint(47.3986, 8.5470, 490.0)]
    configs = [
        cfg for cfg, _ in loopback_configs(2, remote_port=port)
    ]
    configs = [
        type(cfg)(instance=cfg.instance, bind_port=0, remote_port=port, home=home)
        for cfg, home in zip(configs, homes, strict=True)
    ]
    async with MockFleet(configs) as fleet, mavsdk_client(port, system_id=2) as second:
        await second.wait_healthy()
        await second.action.arm()
        assert fleet.vehicle(2).truth().armed
        await fleet.sleep(0.3)
        assert not fleet.vehicle(1).truth().armed
        pos = await second.telemetry.position()
        home = await second.telemetry.home()
        assert abs(pos.latitude_deg - homes[1].latitude_deg) < 1e-6
        assert abs(home.longitude_deg - homes[1].longitude_deg) < 1e-6
        north, east, _ = geodetic_to_ned(homes[0], GeodeticPoint(pos.latitude_deg, pos.longitude_deg, 490.0))
        # vehicle 2 sits where its home says relative to vehicle 1's home (~100 m N, ~106 m E)
        assert abs(north - 100.1) < 1.0 and abs(east - 105.3) < 1.5
        await second.action.disarm()


async def test_parameters_read_and_set_through_mavsdk_change_behaviour() -> None:
    (config, port), = loopback_configs(1)
    async with MockFleet([config], speed=2.0) as fleet, mavsdk_client(port) as client:
        vehicle = fleet.vehicles[0]
        await client.wait_healthy()
        assert await client.param.get_param_float("MIS_TAKEOFF_ALT") == pytest.approx(2.5)
        assert await client.param.get_param_int("COM_OBL_RC_ACT") == 0
        await client.param.set_param_float("MIS_TAKEOFF_ALT", 4.0)
        await client.param.set_param_int("COM_OBL_RC_ACT", 4)
        assert vehicle.params["COM_OBL_RC_ACT"] == 4
        assert await client.action.get_takeoff_altitude() == pytest.approx(4.0)
        await client.action.arm()
        await client.action.takeoff()
        await fleet.wait_until(lambda: vehicle.truth().mode is FlightMode.HOLD, 20, "takeoff complete")
        assert vehicle.truth().relative_altitude_m == pytest.approx(4.0, abs=0.35)
        with pytest.raises(ActionError) as denied:
            await client.action.disarm()  # in the air: PX4 denies
        assert denied.value.result.name == "COMMAND_DENIED"
        await client.action.land()
        await fleet.wait_until(lambda: not vehicle.truth().armed, 30, "landed")


async def test_offboard_start_is_denied_when_the_vehicle_rejects_it() -> None:
    (config, port), = loopback_configs(1)
    config.faults.reject_offboard = True
    async with MockFleet([config]) as fleet, mavsdk_client(port) as client:
        await client.wait_healthy()
        await client.offboard.set_velocity_ned(VelocityNedYaw(0.0, 0.0, 0.0, 0.0))
        with pytest.raises(OffboardError) as denied:
            await client.offboard.start()
        assert denied.value.result.name == "COMMAND_DENIED"
        assert fleet.vehicles[0].truth().mode is FlightMode.HOLD


async def test_mavsdk_retries_through_ack_second_try_and_times_out_on_never_ack() -> None:
    (config, port), = loopback_configs(1)
    config.faults.ack_second_try = {mavlink2.MAV_CMD_COMPONENT_ARM_DISARM}
    config.faults.never_ack = {mavlink2.MAV_CMD_NAV_TAKEOFF}
    async with MockFleet([config]) as fleet, mavsdk_client(port) as client:
        vehicle = fleet.vehicles[0]
        await client.wait_healthy()
        received = vehicle.endpoint.stats.received
        before = received[mavlink2.MAVLINK_MSG_ID_COMMAND_LONG]
        await client.action.arm()  # MAVSDK's retry after 0.5 s is the one answered
        assert vehicle.truth().armed
        assert received[mavlink2.MAVLINK_MSG_ID_COMMAND_LONG] - before == 2
        with pytest.raises(ActionError) as timed_out:
            await client.action.takeoff()
        assert timed_out.value.result.name == "TIMEOUT"
        assert vehicle.truth().mode is FlightMode.HOLD and vehicle.truth().landed


async def test_pilot_takeover_during_offboard_is_seen_by_mavsdk() -> None:
    (config, port), = loopback_configs(1)
    async with MockFleet([config], speed=2.0) as fleet, mavsdk_client(port) as client:
        vehicle = fleet.vehicles[0]
        await take_off(client, fleet, vehicle)
        await client.offboard.set_velocity_ned(VelocityNedYaw(1.0, 0.0, 0.0, 0.0))
        await client.offboard.start()
        vehicle.faults.takeover_at_s = fleet.clock.now_s() + 0.5
        await client.wait_mode(MavsdkFlightMode.POSCTL, timeout_s=5)
        assert vehicle.truth().mode is FlightMode.POSCTL


async def test_mavsdk_hold_and_return_to_launch_bring_the_vehicle_home() -> None:
    from mavsdk.asyncio.plugins.offboard import PositionNedYaw

    (config, port), = loopback_configs(1, params={"RTL_RETURN_ALT": 5.0})
    async with MockFleet([config], speed=4.0) as fleet, mavsdk_client(port) as client:
        vehicle = fleet.vehicles[0]
        await take_off(client, fleet, vehicle)
        await client.offboard.set_position_ned(PositionNedYaw(8.0, 0.0, -3.0, 0.0))
        await client.offboard.start()
        await fleet.wait_until(lambda: vehicle.truth().position_ned_m[0] > 7.5, 20, "reach 8 m north")
        await client.action.hold()
        await client.wait_mode(MavsdkFlightMode.HOLD)
        seen = vehicle.truth()
        # entered at speed: PX4 brakes to a stop point pre-projected along the course and holds there
        # (Navigator::preproject_stop_point; tests/test_mock_px4_hold_stop_point.py): ahead of where MAVSDK
        # saw the mode, by at most the braking distance at the speed it had then, and it never flies back
        await fleet.sleep(6.0)
        ahead_m = vehicle.truth().position_ned_m[0] - seen.position_ned_m[0]
        speed_m_s = float(np.linalg.norm(seen.velocity_ned_m_s[:2]))
        p = vehicle.params
        assert -0.2 < ahead_m <= braking_distance_m(speed_m_s, p["MPC_ACC_HOR"], p["MPC_JERK_AUTO"]) + 0.3
        assert np.linalg.norm(vehicle.truth().velocity_ned_m_s) < 0.1
        await client.action.return_to_launch()
        await client.wait_mode(MavsdkFlightMode.RETURN_TO_LAUNCH)
        climbed = lambda: vehicle.truth().relative_altitude_m > 4.7  # noqa: E731
        await fleet.wait_until(climbed, 20, "climb to RTL_RETURN_ALT")
        await fleet.wait_until(lambda: not vehicle.truth().armed, 60, "land at home and disarm")
        truth = vehicle.truth()
        assert truth.landed and math.hypot(*truth.position_ned_m[:2]) < 1.0
