"""Two guardian services, two mock vehicles, one scripted world: they agree on state, zone and k.

Both take off only when both are ready, reach PROTECT together with the same orbit epoch (so the same
step counter k), and an `abort` sent to guardian 1 only brings guardian 2 into ABORT too (moves toward
safety are taken by either); both land and both services exit 0. The full story (Target 2 moving in,
monitor, take-down, interception) is the dry run's (issue 6).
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

from companion.core.statemachine import MissionState
from companion.flight.service import ServiceConfig
from sitl.mock_autopilot import FlightMode, MockFleet, VehicleConfig
from sitl.mock_autopilot.testing import free_udp_ports

pytestmark = pytest.mark.slow


async def test_two_services_agree_on_state_zone_and_step_and_both_abort() -> None:
    all_ports = free_udp_ports(8)  # one call: all distinct
    mission = test_mission(ports=all_ports[:6])
    ports = all_ports[6:]
    homes = [home_for(mission, (0.0, -4.0)), home_for(mission, (0.0, 4.0))]
    configs = [VehicleConfig(instance=i, home=homes[i], bind_port=0, remote_port=ports[i]) for i in range(2)]
    with socket_dir() as sockets:
        async with MockFleet(configs) as fleet:
            slots = [GuardianSlot(i + 1, mission, fleet.vehicle(i + 1), echo_peer=False) for i in range(2)]
            world = await ScriptedWorld(slots, KEYS).start()
            guardians = [
                ServiceThread(ServiceConfig(mission, i + 1, f"udpin://127.0.0.1:{ports[i]}", KEYS, sockets))
                for i in range(2)
            ]
            samples: list[tuple[MissionState, MissionState]] = []
            try:
                for g in guardians:
                    g.start()
                await wait_for(lambda: all(g.service.ticks > 0 for g in guardians), 20.0, "ticking")
                assert (await guardians[0].command("start"))["ok"]
                await asyncio.sleep(1.0)
                # one guardian started: it is ready, but nobody takes off alone
                assert guardians[0].state is MissionState.PREFLIGHT
                assert not fleet.vehicle(1).truth().armed
                assert (await guardians[1].command("start"))["ok"]

                def both_protecting() -> bool:
                    samples.append((guardians[0].state, guardians[1].state))
                    return all(
                        g.state is MissionState.PROTECT and s.vehicle.truth().mode is FlightMode.OFFBOARD
                        for g, s in zip(guardians, slots, strict=True)
                    )

                await wait_for(
                    both_protecting, 40.0, "both in PROTECT", lambda: [g.service.status() for g in guardians]
                )
                await asyncio.sleep(1.0)
                a, b = (g.service for g in guardians)
                assert a.step_clock.epoch_s is not None and a.step_clock.epoch_s == b.step_clock.epoch_s
                assert a.decision is not None and b.decision is not None
                assert (a.decision.state, a.decision.zone) == (b.decision.state, b.decision.zone)
                # the states went through the same sequence (sampled), never one flying the orbit alone
                assert all(
                    not (x is MissionState.PROTECT and y in (MissionState.IDLE, MissionState.PREFLIGHT))
                    for x, y in samples
                )
                assert (await guardians[0].command("abort"))["ok"]
                await wait_for(
                    lambda: all(g.state is MissionState.ABORT for g in guardians),
                    5.0,
                    "both in ABORT",
                    lambda: [g.service.status() for g in guardians],
                )
                results = await asyncio.gather(*(g.join(40.0) for g in guardians))
                assert all(r is not None and r.exit_code == 0 for r in results), results
                assert not any(s.vehicle.truth().armed for s in slots)
            finally:
                for g in guardians:
                    await asyncio.to_thread(g.stop)
                await world.stop()


async def test_peers_whose_missions_differ_stay_in_preflight_naming_the_section() -> None:
    all_ports = free_udp_ports(8)
    mission = test_mission(ports=all_ports[:6])
    other = test_mission("safety.min_separation_m=1.2", ports=all_ports[:6])  # the same links
    ports = all_ports[6:]
    homes = [home_for(mission, (0.0, -4.0)), home_for(mission, (0.0, 4.0))]
    configs = [VehicleConfig(instance=i, home=homes[i], bind_port=0, remote_port=ports[i]) for i in range(2)]
    with socket_dir() as sockets:
        async with MockFleet(configs) as fleet:
            pair = (mission, other)
            slots = [GuardianSlot(i + 1, m, fleet.vehicle(i + 1), False) for i, m in enumerate(pair)]
            world = await ScriptedWorld(slots, KEYS).start()
            guardians = [
                ServiceThread(ServiceConfig(m, i + 1, f"udpin://127.0.0.1:{ports[i]}", KEYS, sockets))
                for i, m in enumerate(pair)
            ]
            try:
                for g in guardians:
                    g.start()
                await wait_for(lambda: all(g.service.ticks > 0 for g in guardians), 20.0, "ticking")
                for g in guardians:
                    assert (await g.command("start"))["ok"]
                await asyncio.sleep(3.0)  # three mission digests each way
                for i, g in enumerate(guardians):
                    status = g.service.status()
                    assert status["state"] == "PREFLIGHT", status
                    assert "the peer's mission differs in [safety]" in status["reason"], status["reason"]
                    assert status["peer_mission"] == "the peer's mission differs in [safety]"
                    assert not fleet.vehicle(i + 1).truth().armed
            finally:
                for g in guardians:
                    await asyncio.to_thread(g.stop)
                await world.stop()
