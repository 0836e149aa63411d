"""Flight authority of a service against the mock PX4 through real MAVSDK: the cases beside the matrix.

Four services fly at once (one mock vehicle each, to share the set-up time):

* RC switch in Position at boot: the vehicle reports POSCTL before `start` (PX4 applies the switch at
  boot); the mission starts, takes off and flies the Ω1 orbit in OFFBOARD.
* Offboard loss and resume (COM_OBL_RC_ACT = 5, Hold): nothing the vehicle receives for longer than
  COM_OF_LOSS_T, PX4 holds; the service takes that for what it is (PX4's failsafe has the vehicle), releases
  it and ends MAVSDK's re-send; when the link resumes not one setpoint reaches the vehicle, so PX4's
  fallback into OFFBOARD (companion.flight.autopilot) has no stale setpoint to fly.
* Failed zeroing plus a frozen loop (5 Hz, deadline 0.4 s): `abort` (LAND) while the zero setpoint cannot
  be sent, then the event loop freezes: the watchdog, still armed, holds the vehicle within two loop periods
  of the deadline; when the loop is back the service lands it. A `start` refused there (in the air)
  resets nothing: the core's state, the watchdog's trip, the step clock.
* `start` and `abort` taken in one tick end in ABORT (never PREFLIGHT); then a sortie whose watchdog thread
  is killed in PROTECT: the supervisor sees it and holds (FAILSAFE, WATCHDOG_LOST).
"""

from __future__ import annotations

import asyncio
import math

import pytest
from service_harness import (
    KEYS,
    GuardianSlot,
    ScriptedWorld,
    ServiceThread,
    distance_to_orbit_m,
    echoes,
    home_for,
    socket_dir,
    test_mission,
    wait_for,
)

from companion.core.statemachine import FailsafeReason, MissionState, VehicleCommand
from companion.flight.autopilot import AutopilotError
from companion.flight.flightlog import read_log
from companion.flight.service import ServiceConfig
from sitl.mock_autopilot import Faults, FlightMode, MockFleet, MockVehicle, VehicleConfig
from sitl.mock_autopilot.testing import free_udp_ports

pytestmark = pytest.mark.slow

S = MissionState
SLOW_RATE_HZ = 5.0
DEADLINE_S = 0.4


async def protect_in_offboard(g: ServiceThread, vehicle: MockVehicle) -> None:
    await wait_for(
        lambda: g.state is S.PROTECT and vehicle.truth().mode is FlightMode.OFFBOARD,
        45.0,
        "PROTECT in OFFBOARD",
        g.service.status,
    )


async def rc_switch_in_position_at_boot(g: ServiceThread, slot: GuardianSlot, world: ScriptedWorld) -> None:
    vehicle = slot.vehicle
    await wait_for(lambda: g.service.adapter.flight_mode == "POSCTL", 10.0, "POSCTL reported before start")
    assert (await g.command("start"))["ok"]
    await protect_in_offboard(g, vehicle)
    await wait_for(lambda: distance_to_orbit_m(world, slot) < 1.0, 30.0, "the Ω1 orbit", g.service.status)
    d = g.service.decision
    assert d is not None and d.state is S.PROTECT and d.takeover_mode is None, d
    speed = math.hypot(*vehicle.truth().velocity_ned_m_s[:2])
    assert speed > 0.5  # flying the orbit


async def offboard_loss_and_resume(g: ServiceThread, vehicle: MockVehicle) -> None:
    assert (await g.command("start"))["ok"]
    await protect_in_offboard(g, vehicle)
    await asyncio.sleep(1.0)
    vehicle.faults.drop_in_fraction = 1.0  # nothing reaches the vehicle: PX4's offboard loss
    await wait_for(lambda: vehicle.truth().mode is FlightMode.HOLD, 5.0, "PX4's offboard-loss HOLD")
    await wait_for(
        lambda: g.service.commander is not None and g.service.commander.command is VehicleCommand.RELEASE,
        5.0,
        "the service releasing the vehicle",
        g.service.status,
    )
    d = g.service.decision
    assert d is not None and d.failsafe is FailsafeReason.PILOT_TAKEOVER and d.takeover_mode == "HOLD", d
    await asyncio.sleep(0.2)
    assert not g.service.adapter.offboard_streaming
    received = vehicle.setpoints_received
    resumed_s = vehicle.now_s()
    vehicle.faults.drop_in_fraction = 0.0  # the link resumes
    await asyncio.sleep(2.0)
    assert vehicle.setpoints_received == received, "setpoints reached the vehicle after the resume"
    assert vehicle.truth().mode is FlightMode.HOLD
    assert all(e.mode is not FlightMode.OFFBOARD for e in vehicle.events if e.time_s >= resumed_s)


async def failed_zeroing_and_frozen_loop(g: ServiceThread, vehicle: MockVehicle, fleet: MockFleet) -> None:
    service = g.service
    assert (await g.command("start"))["ok"]
    await protect_in_offboard(g, vehicle)
    await asyncio.sleep(1.0)

    async def zeroing_fails(velocity_ned_m_s: object, yaw_deg: float) -> None:
        raise AutopilotError("set velocity setpoint failed: injected")

    service.adapter.set_velocity_ned = zeroing_fails  # type: ignore[method-assign]  # the async path only
    assert (await g.command("abort"))["ok"]
    await wait_for(
        lambda: service.commander is not None and service.commander.command is VehicleCommand.LAND,
        3.0,
        "the abort's LAND",
    )
    assert g.loop is not None
    freeze_from_s = vehicle.now_s()
    service.block_event_loop_for_test(g.loop, 2.5)
    await wait_for(lambda: vehicle.truth().mode is FlightMode.HOLD, 3.0, "HOLD", lambda: vehicle.truth().mode)
    last_kick_s = service.watchdog.last_kick_s  # read while the loop is still frozen
    hold = next(e for e in vehicle.events if e.time_s >= freeze_from_s and e.mode is FlightMode.HOLD)
    assert last_kick_s is not None and service.watchdog.tripped
    late_s = fleet.clock.monotonic_at(hold.time_s) - (last_kick_s + DEADLINE_S)
    assert late_s <= 2.0 / SLOW_RATE_HZ, f"HOLD {late_s:.3f} s after the deadline"
    assert hold.time_s < freeze_from_s + 2.5  # the loop was still frozen: the watchdog did it
    # the loop is back: ABORT keeps its LAND (the zeroing is not needed out of OFFBOARD)
    await wait_for(lambda: vehicle.truth().mode is FlightMode.LAND, 8.0, "LAND", service.status)
    # a refused start in the air resets nothing
    core_state, attempts, epoch_s = service.core_state, service.watchdog.attempts, service.step_clock.epoch_s
    ticks = service.ticks
    assert (await g.command("start"))["ok"]  # latched; the state machine refuses it
    await wait_for(lambda: service.ticks > ticks + 2, 3.0, "ticks")
    d = service.decision
    assert d is not None and d.state is S.ABORT and "refused" in d.reason, d
    assert service.core_state is core_state and service.step_clock.epoch_s == epoch_s
    assert service.watchdog.tripped and service.watchdog.attempts == attempts


async def start_abort_then_killed_watchdog(g: ServiceThread, slot: GuardianSlot, log_path) -> None:
    vehicle = slot.vehicle
    service = g.service
    assert g.loop is not None
    service.block_event_loop_for_test(g.loop, 0.5)
    await asyncio.sleep(0.1)  # the loop is asleep now: both commands are taken by one tick
    g.loop.call_soon_threadsafe(service.commands.start)
    g.loop.call_soon_threadsafe(service.commands.abort)
    await wait_for(lambda: g.state is S.ABORT, 3.0, "ABORT", service.status)
    await asyncio.sleep(0.3)
    assert g.state is S.ABORT
    states = [r["state"] for r in read_log(log_path) if r.get("event") == "state"]
    assert "PREFLIGHT" not in states, states
    # the echo peer only mirrors us: silent until the next sortie has begun, so that its echo of our
    # ABORT cannot pull that sortie back into ABORT (a real peer is started too)
    slot.faults.peer_silent = True
    timeout_s = service.mission.failsafe.peer_timeout_s
    await wait_for(lambda: service._ages()["peer"] > timeout_s, 3.0, "the echo peer silent")
    assert (await g.command("start"))["ok"]  # alone: a sortie
    await wait_for(lambda: g.state is S.PREFLIGHT, 3.0, "PREFLIGHT", service.status)
    await wait_for(lambda: echoes(slot, S.PREFLIGHT), 3.0, "the world hearing our PREFLIGHT")
    slot.faults.peer_silent = False
    await protect_in_offboard(g, vehicle)
    await asyncio.sleep(0.5)
    service.watchdog.stop()  # the thread is gone
    await wait_for(lambda: g.state is S.FAILSAFE, 3.0, "FAILSAFE", service.status)
    d = service.decision
    assert (
        d is not None and d.failsafe is FailsafeReason.WATCHDOG_LOST and d.command is VehicleCommand.HOLD
    ), d
    await wait_for(lambda: vehicle.truth().mode is FlightMode.HOLD, 5.0, "HOLD", lambda: vehicle.truth().mode)


async def test_authority_cases(tmp_path) -> None:
    ports = free_udp_ports(4 * 7)
    missions = [
        test_mission(ports=ports[0:6]),
        test_mission(ports=ports[6:12]),
        test_mission(
            f"mission.rate_hz={SLOW_RATE_HZ}", f"flight.watchdog_deadline_s={DEADLINE_S}", ports=ports[12:18]
        ),
        test_mission(ports=ports[18:24]),
    ]
    client_ports = ports[24:28]
    configs = [
        VehicleConfig(
            instance=i,
            home=home_for(m, (0.0, 0.0)),
            bind_port=0,
            remote_port=port,
            params={"COM_OBL_RC_ACT": 5} if i == 1 else {},
            # the RC switch in Position at boot: PX4 applies it at the first valid RC input
            faults=Faults(rc_present=True, rc_mode="POSCTL") if i == 0 else Faults(),
        )
        for i, (m, port) in enumerate(zip(missions, client_ports, strict=True))
    ]
    log_paths = [tmp_path / f"g{i}.jsonl" for i in range(4)]
    with socket_dir() as sockets:
        async with MockFleet(configs) as fleet:
            vehicles = [fleet.vehicle(c.system_id) for c in configs]
            slots = [GuardianSlot(1, m, v, echo_peer=True) for m, v in zip(missions, vehicles, strict=True)]
            worlds = [
                await ScriptedWorld(slots[:2] + slots[3:], KEYS).start(),
                await ScriptedWorld([slots[2]], KEYS, rate_hz=SLOW_RATE_HZ).start(),
            ]
            guardians = [
                ServiceThread(
                    ServiceConfig(m, 1, f"udpin://127.0.0.1:{port}", KEYS, sockets / f"g{i}", log_paths[i])
                )
                for i, (m, port) in enumerate(zip(missions, client_ports, strict=True))
            ]
            try:
                for g in guardians:
                    g.start()
                await wait_for(lambda: all(g.service.ticks > 0 for g in guardians), 30.0, "services ticking")
                cases = (
                    rc_switch_in_position_at_boot(guardians[0], slots[0], worlds[0]),
                    offboard_loss_and_resume(guardians[1], vehicles[1]),
                    failed_zeroing_and_frozen_loop(guardians[2], vehicles[2], fleet),
                    start_abort_then_killed_watchdog(guardians[3], slots[3], log_paths[3]),
                )
                names = ("RC switch at boot", "offboard loss", "failed zeroing", "start+abort / watchdog")
                outcomes = await asyncio.gather(*cases, return_exceptions=True)
            finally:
                for g in guardians:
                    await asyncio.to_thread(g.stop)
                for world in worlds:
                    await world.stop()
    problems = [f"{n}: {o!r}" for n, o in zip(names, outcomes, strict=True) if isinstance(o, BaseException)]
    assert not problems, "\n".join(problems)
