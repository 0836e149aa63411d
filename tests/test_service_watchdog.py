"""The setpoint watchdog of a flying service: freeze its event loop, the vehicle holds in time.

The service flies at a low loop rate (5 Hz, deadline 0.4 s) so the check is robust on two noisy cores. Its
event loop is blocked with time.sleep (as a hung await would); MAVSDK keeps re-sending the last setpoint,
so only the watchdog thread can stop the vehicle. Measured on the mock's clock: the vehicle is in HOLD
within two loop periods of the deadline (last setpoint + deadline). When the loop runs again the service
is in FAILSAFE (WATCHDOG_TRIPPED, not a pilot takeover) and keeps the vehicle holding.
"""

from __future__ import annotations

import asyncio

import pytest
from service_harness import (
    KEYS,
    GuardianSlot,
    ScriptedWorld,
    ServiceThread,
    home_for,
    socket_dir,
    test_mission,
    wait_for,
)

from companion.core.statemachine import FailsafeReason, MissionState
from companion.flight.service import ServiceConfig
from sitl.mock_autopilot import FlightMode, MockFleet, VehicleConfig
from sitl.mock_autopilot.testing import free_udp_ports

pytestmark = pytest.mark.slow

RATE_HZ = 5.0
DEADLINE_S = 0.4


async def test_frozen_loop_makes_the_vehicle_hold_within_two_periods_of_the_deadline() -> None:
    ports = free_udp_ports(7)  # one call: all distinct
    mission = test_mission(
        f"mission.rate_hz={RATE_HZ}", f"flight.watchdog_deadline_s={DEADLINE_S}", ports=ports[:6]
    )
    port = ports[6]
    config = VehicleConfig(instance=0, home=home_for(mission, (0.0, 0.0)), bind_port=0, remote_port=port)
    with socket_dir() as sockets:
        async with MockFleet([config]) as fleet:
            vehicle = fleet.vehicle(1)
            slot = GuardianSlot(1, mission, vehicle, echo_peer=True)
            world = await ScriptedWorld([slot], KEYS, rate_hz=RATE_HZ).start()
            guardian = ServiceThread(
                ServiceConfig(mission, 1, f"udpin://127.0.0.1:{port}", KEYS, sockets)
            ).start()
            try:
                await wait_for(lambda: guardian.service.ticks > 0, 15.0, "ticking")
                assert (await guardian.command("start"))["ok"]
                await wait_for(
                    lambda: (
                        guardian.state is MissionState.PROTECT and vehicle.truth().mode is FlightMode.OFFBOARD
                    ),
                    30.0,
                    "PROTECT in OFFBOARD",
                    guardian.service.status,
                )
                await asyncio.sleep(1.0)
                freeze_from_s = vehicle.now_s()
                assert guardian.loop is not None
                guardian.service.block_event_loop_for_test(guardian.loop, 2.5)
                await wait_for(lambda: guardian.service.watchdog.tripped, 5.0, "the watchdog to trip")
                await wait_for(lambda: vehicle.truth().mode is FlightMode.HOLD, 3.0, "HOLD")
                hold = next(
                    e for e in vehicle.events if e.time_s >= freeze_from_s and e.mode is FlightMode.HOLD
                )
                last_kick_s = guardian.service.watchdog.last_kick_s
                assert last_kick_s is not None
                hold_monotonic_s = fleet.clock.monotonic_at(hold.time_s)
                late_s = hold_monotonic_s - (last_kick_s + DEADLINE_S)
                assert late_s <= 2.0 / RATE_HZ, f"HOLD {late_s:.3f} s after the deadline"
                assert hold.time_s < freeze_from_s + 2.5  # the loop was still frozen: the watchdog did it
                # the loop is back: a watchdog failsafe, holding, not mistaken for a pilot takeover
                await wait_for(lambda: guardian.state is MissionState.FAILSAFE, 5.0, "FAILSAFE")
                d = guardian.service.decision
                assert d is not None and d.failsafe is FailsafeReason.WATCHDOG_TRIPPED, d
                await asyncio.sleep(0.5)
                assert vehicle.truth().mode is FlightMode.HOLD
            finally:
                await asyncio.to_thread(guardian.stop)
                await world.stop()
