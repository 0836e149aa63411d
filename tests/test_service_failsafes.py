"""Every failsafe of a flying guardian service, against the mock PX4 through real MAVSDK.

Eleven services fly at once (one mock vehicle, one service thread and one scripted world slot each, to stay
within the test budget). Each reaches PROTECT in OFFBOARD, then gets one fault; the test checks the state
machine's reason and what the vehicle really does (the mock's truth):

peer lost / range feed lost / range implausible / Target 1 lost / estimator diverged / low battery -> RTL;
battery critical -> LAND; geofence breach (a gust the vehicle cannot hold against) -> HOLD; Target 1 glitch
(it jumps out of the fence: refused, the guardians do not follow it) -> Target 1 lost, RTL;
autopilot link lost (mock blackout) -> HOLD once the link is back; pilot takeover (mode switched to
POSCTL) -> the service stops commanding and never re-enters OFFBOARD.

The "peer lost" vehicle reports its battery as unknown (battery_remaining -1) from the start: it flies to
PROTECT with no battery failsafe (an empty battery would be BATTERY_CRITICAL, which outranks PEER_LOST),
and its failsafe is still PEER_LOST.
"""

from __future__ import annotations

import asyncio
import math
from collections.abc import Callable
from dataclasses import dataclass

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
from sitl.mock_autopilot import FlightMode, MockFleet, MockVehicle, VehicleConfig
from sitl.mock_autopilot.dynamics import Wind
from sitl.mock_autopilot.testing import free_udp_ports

pytestmark = pytest.mark.slow


@dataclass(frozen=True)
class Scenario:
    name: str
    inject: Callable[[GuardianSlot, MockVehicle], None]
    reason: FailsafeReason
    mode: FlightMode | None  # what the vehicle ends up doing (None: the pilot's mode, checked apart)
    overrides: tuple[str, ...] = ()


def _set(**faults: object) -> Callable[[GuardianSlot, MockVehicle], None]:
    def inject(slot: GuardianSlot, vehicle: MockVehicle) -> None:
        for name, value in faults.items():
            setattr(slot.faults, name, value)

    return inject


def _vehicle(**faults: object) -> Callable[[GuardianSlot, MockVehicle], None]:
    def inject(slot: GuardianSlot, vehicle: MockVehicle) -> None:
        for name, value in faults.items():
            setattr(vehicle.faults, name, value(vehicle) if callable(value) else value)

    return inject


def _wind(velocity_ned_m_s: tuple[float, float, float]) -> Callable[[GuardianSlot, MockVehicle], None]:
    def inject(slot: GuardianSlot, vehicle: MockVehicle) -> None:
        vehicle.config.wind = Wind(velocity_ned_m_s)

    return inject


SCENARIOS = (
    Scenario("peer lost", _set(peer_silent=True), FailsafeReason.PEER_LOST, FlightMode.RTL),
    Scenario("range lost", _set(range_silent=True), FailsafeReason.RANGE_LOST, FlightMode.RTL),
    Scenario(
        "range implausible", _set(range_value_m=5000.0), FailsafeReason.RANGE_IMPLAUSIBLE, FlightMode.RTL
    ),
    Scenario("Target 1 lost", _set(target1_silent=True), FailsafeReason.TARGET1_LOST, FlightMode.RTL),
    Scenario(
        "estimator diverged", _set(range_offset_m=8.0), FailsafeReason.ESTIMATOR_DIVERGED, FlightMode.RTL
    ),
    Scenario("low battery", _vehicle(battery_fraction=0.25), FailsafeReason.LOW_BATTERY, FlightMode.RTL),
    Scenario(
        "battery critical", _vehicle(battery_fraction=0.10), FailsafeReason.BATTERY_CRITICAL, FlightMode.LAND
    ),
    Scenario(
        # a wind the vehicle cannot hold against pushes it out of the 12 m fence (the mock airframe's drag,
        # 0.2 /s, times 60 m/s of air is 12 m/s^2, beyond PX4's tilt authority g tan(MPC_TILTMAX_AIR 45 deg)
        # = 9.8 m/s^2): the core's braking cannot stop that, the HOLD on the breach acts
        "geofence breach",
        _wind((60.0, 0.0, 0.0)),
        FailsafeReason.GEOFENCE_BREACH,
        FlightMode.HOLD,
        ("failsafe.geofence_radius_m=12.0",),
    ),
    Scenario(
        # Target 1 "moves" 30 m north (a GPS glitch), out of the 12 m fence: implausible, so the guardians
        # keep the last plausible fix (they do not follow it out) and Target 1 is lost after its timeout
        "Target 1 glitch",
        _set(target1_ned_m=(30.0, 0.0, 0.0)),
        FailsafeReason.TARGET1_LOST,
        FlightMode.RTL,
        ("failsafe.geofence_radius_m=12.0",),
    ),
    Scenario(
        "autopilot link lost",
        _vehicle(blackouts_s=lambda v: [(v.now_s(), v.now_s() + 2.5)]),
        FailsafeReason.AUTOPILOT_LINK_LOST,
        FlightMode.HOLD,
    ),
    Scenario(
        "pilot takeover", _vehicle(takeover_at_s=lambda v: v.now_s()), FailsafeReason.PILOT_TAKEOVER, None
    ),
)


async def test_each_failsafe_of_a_flying_service() -> None:
    n = len(SCENARIOS)
    ports = free_udp_ports(7 * n)  # one call: every port distinct
    missions = [test_mission(*s.overrides, ports=ports[6 * i : 6 * i + 6]) for i, s in enumerate(SCENARIOS)]
    client_ports = ports[6 * n :]
    configs = [
        VehicleConfig(instance=i, home=home_for(m, (0.0, 0.0)), bind_port=0, remote_port=port)
        for i, (m, port) in enumerate(zip(missions, client_ports, strict=True))
    ]
    problems: list[str] = []
    with socket_dir() as sockets:
        async with MockFleet(configs) as fleet:
            slots = [
                GuardianSlot(1, m, fleet.vehicle(c.system_id), echo_peer=True)
                for m, c in zip(missions, configs, strict=True)
            ]
            world = await ScriptedWorld(slots, KEYS).start()
            guardians = [
                ServiceThread(
                    ServiceConfig(m, 1, f"udpin://127.0.0.1:{port}", KEYS, sockets / s.name.replace(" ", "-"))
                )
                for m, port, s in zip(missions, client_ports, SCENARIOS, strict=True)
            ]
            unknown_battery = SCENARIOS[0]
            assert unknown_battery.reason is FailsafeReason.PEER_LOST
            slots[0].vehicle.faults.battery_unknown = True
            try:
                for g in guardians:
                    g.start()
                await wait_for(
                    lambda: all(g.service.ticks > 0 for g in guardians),
                    30.0,
                    "services ticking",
                    lambda: [
                        (g.config.drone_id, g.result, g.error) for g in guardians if g.service.ticks == 0
                    ],
                )
                for g in guardians:
                    assert (await g.command("start"))["ok"]

                def flying() -> bool:
                    return all(
                        g.state is MissionState.PROTECT and s.vehicle.truth().mode is FlightMode.OFFBOARD
                        for g, s in zip(guardians, slots, strict=True)
                    )

                await wait_for(
                    flying, 45.0, "all in PROTECT, OFFBOARD", lambda: [g.status for g in guardians]
                )
                await asyncio.sleep(1.0)  # a second of the orbit (estimator settled, OFFBOARD seen)
                battery = guardians[0].service.adapter.telemetry.value("battery")
                assert battery is not None and battery.remaining_fraction == -1.0  # MAVSDK passes -1 on
                assert guardians[0].service._battery_unknown  # logged as battery_unknown
                for scenario, slot in zip(SCENARIOS, slots, strict=True):
                    scenario.inject(slot, slot.vehicle)

                async def check(scenario: Scenario, g: ServiceThread, slot: GuardianSlot) -> None:
                    try:
                        await wait_for(
                            lambda: g.state is MissionState.FAILSAFE, 10.0, "FAILSAFE", g.service.status
                        )
                        d = g.service.decision
                        assert d is not None and d.failsafe is scenario.reason, d.reason if d else None
                        if scenario.name == "Target 1 glitch":  # it did not follow the glitch out
                            north_m, east_m, _ = slot.vehicle.truth().position_ned_m
                            assert math.hypot(north_m, east_m) < 12.0, (north_m, east_m)
                            assert g.service.target1_check.implausible_total > 0
                        if scenario.mode is not None:
                            await wait_for(
                                lambda: slot.vehicle.truth().mode is scenario.mode,
                                10.0,
                                scenario.mode.name,
                                lambda: slot.vehicle.truth().mode,
                            )
                        else:  # pilot takeover: never fight the pilot
                            takeover_s = slot.vehicle.now_s()
                            await asyncio.sleep(2.0)
                            assert slot.vehicle.truth().mode is FlightMode.POSCTL
                            later = [e for e in slot.vehicle.events if e.time_s >= takeover_s]
                            assert all(e.mode is not FlightMode.OFFBOARD for e in later), later
                            assert g.service.commander is not None
                            sent = g.service.commander.setpoints_sent
                            await asyncio.sleep(0.5)
                            assert g.service.commander.setpoints_sent == sent  # no setpoint calls
                    except AssertionError as error:
                        problems.append(f"{scenario.name}: {error}")

                await asyncio.gather(
                    *(check(s, g, sl) for s, g, sl in zip(SCENARIOS, guardians, slots, strict=True))
                )
            finally:
                for g in guardians:
                    await asyncio.to_thread(g.stop)
                await world.stop()
    assert not problems, "\n".join(problems)
