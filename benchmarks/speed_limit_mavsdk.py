"""Up to which clock speed factor does a MAVSDK 4 client still fly the mock correctly?

For each factor: connect, wait for health, arm, take off, OFFBOARD at 1 m/s north for 4 s of vehicle time
(first with the client streaming at 50 Hz of real time, then with only MAVSDK's own 20 Hz
re-send), stop offboard, land, wait for
the auto-disarm. Prints, per factor, whether each step worked, the real time it took, the achieved
telemetry rates in vehicle time, and whether OFFBOARD was left for a failsafe.

    .venv/bin/python benchmarks/speed_limit_mavsdk.py [factor ...]
"""

from __future__ import annotations

import asyncio
import sys
import time

from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.offboard import OffboardAsync, VelocityNedYaw
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

from sitl.mock_autopilot import FlightMode, MockFleet
from sitl.mock_autopilot import mavlink2 as m
from sitl.mock_autopilot.testing import loopback_configs

RATE_IDS = {
    "ATTITUDE": m.MAVLINK_MSG_ID_ATTITUDE,
    "LOCAL_POS": m.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
    "HEARTBEAT": m.MAVLINK_MSG_ID_HEARTBEAT,
}


async def mission(speed: float, app_stream: bool) -> dict[str, object]:
    (config, port), = loopback_configs(1)
    out: dict[str, object] = {"speed": speed, "app_stream": app_stream}
    started = time.monotonic()
    async with MockFleet([config], speed=speed) as fleet:
        vehicle = fleet.vehicles[0]
        cfg = Configuration.create_with_component_type(ComponentType.COMPANION_COMPUTER)
        async with Mavsdk(cfg) as drone:
            await drone.add_any_connection(f"udpin://0.0.0.0:{port}")
            system = await drone.first_autopilot(timeout_s=10)
            action, offboard, tel = ActionAsync(system), OffboardAsync(system), TelemetryAsync(system)
            step = "health"
            try:
                deadline = time.monotonic() + 10
                while not (await tel.health()).is_armable:
                    if time.monotonic() > deadline:
                        raise TimeoutError("never armable")
                    await asyncio.sleep(0.02)
                step = "arm"
                await action.arm()
                step = "takeoff"
                await action.takeoff()
                await fleet.wait_until(lambda: vehicle.truth().mode is FlightMode.HOLD, 30, "takeoff")
                step = "offboard start"
                await offboard.set_velocity_ned(VelocityNedYaw(0, 0, 0, 0))
                await offboard.start()
                step = "offboard flight"
                t0 = fleet.clock.now_s()
                north0 = vehicle.truth().position_ned_m[0]
                await offboard.set_velocity_ned(VelocityNedYaw(1.0, 0, 0, 0))
                while fleet.clock.now_s() - t0 < 4.0:
                    if app_stream:
                        await offboard.set_velocity_ned(VelocityNedYaw(1.0, 0, 0, 0))
                    await asyncio.sleep(0.02)
                    if vehicle.truth().mode is not FlightMode.OFFBOARD:
                        raise RuntimeError(f"left OFFBOARD: {vehicle.events[-1].text}")
                out["north_m"] = round(vehicle.truth().position_ned_m[0] - north0, 2)
                step = "offboard stop"
                await offboard.stop()
                step = "land"
                await action.land()
                await fleet.wait_until(lambda: not vehicle.truth().armed, 60, "disarm")
                step = "done"
            except Exception as error:  # the figure to report is which step broke
                out["error"] = f"{type(error).__name__}: {error}"
            out["reached"] = step
        stats = vehicle.endpoint.stats
        for name, message_id in RATE_IDS.items():
            first, last = stats.first_sent_s.get(message_id), stats.last_sent_s.get(message_id)
            if first is not None and last is not None and last > first:
                out[f"{name}_hz"] = round((stats.sent[message_id] - 1) / (last - first), 1)
    out["real_s"] = round(time.monotonic() - started, 1)
    return out


async def main(factors: list[float]) -> None:
    for app_stream in (True, False):
        for speed in factors:
            result = await mission(speed, app_stream)
            print(" ".join(f"{k}={v}" for k, v in result.items()), flush=True)


if __name__ == "__main__":
    asyncio.run(main([float(a) for a in sys.argv[1:]] or [1, 2, 4, 6, 8, 10, 12, 16, 24]))
