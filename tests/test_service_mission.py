"""One guardian service against the mock PX4 through real MAVSDK, with a scripted world and echo peer.

Start -> PREFLIGHT -> TAKEOFF -> PROTECT on the Ω1 orbit -> `abort` -> lands (abort_action "land") ->
the service exits 0 with the vehicle landed and disarmed; the flight log has the contract's tick fields.
"""

from __future__ import annotations

import pytest
from service_harness import (
    KEYS,
    GuardianSlot,
    ScriptedWorld,
    ServiceThread,
    distance_to_orbit_m,
    home_for,
    socket_dir,
    test_mission,
    wait_for,
)

from companion.core.statemachine import MissionState
from companion.flight.flightlog import read_log
from companion.flight.service import ServiceConfig
from companion.ops.logplot import plot_logs
from sitl.mock_autopilot import MockFleet, VehicleConfig
from sitl.mock_autopilot.testing import free_udp_ports

pytestmark = pytest.mark.slow

CONTRACT_TICK_FIELDS = {
    "t_s",
    "state",
    "zone",
    "position_ned_m",
    "target2_estimate_ned_m",
    "covariance_trace",
    "velocity_raw_ned_m_s",
    "velocity_setpoint_ned_m_s",
    "input_ages_s",
    "setpoint_sent_t_s",
}


async def test_takes_off_reaches_the_protect_orbit_and_lands_on_abort(tmp_path) -> None:
    ports = free_udp_ports(7)  # one call: all distinct
    mission = test_mission(ports=ports[:6])
    client_port = ports[6]
    config = VehicleConfig(
        instance=0, home=home_for(mission, (0.0, 0.0)), bind_port=0, remote_port=client_port
    )
    log_path = tmp_path / "g1.jsonl"
    with socket_dir() as sockets:
        async with MockFleet([config]) as fleet:
            vehicle = fleet.vehicle(1)
            slot = GuardianSlot(1, mission, vehicle, echo_peer=True)
            world = await ScriptedWorld([slot], KEYS).start()
            guardian = ServiceThread(
                ServiceConfig(mission, 1, f"udpin://127.0.0.1:{client_port}", KEYS, sockets, log_path)
            ).start()
            try:
                await wait_for(lambda: guardian.service.ticks > 0, 15.0, "the service ticking")
                assert guardian.state is MissionState.IDLE  # waits for `start`
                reply = await guardian.command("start")
                assert reply["ok"], reply
                await wait_for(
                    lambda: guardian.state is MissionState.PROTECT, 30.0, "PROTECT", guardian.service.status
                )
                await wait_for(lambda: vehicle.truth().mode.name == "OFFBOARD", 5.0, "OFFBOARD")
                await wait_for(
                    lambda: distance_to_orbit_m(world, slot) < 0.5,
                    20.0,
                    "the Ω1 orbit",
                    lambda: (world.truth_ned_m(slot), guardian.service.status()),
                )
                # on the orbit and moving along it (the orbit turns at 2 pi / orbit_period_s)
                speed = sum(v * v for v in vehicle.truth().velocity_ned_m_s[:2]) ** 0.5
                assert speed > 0.5
                reply = await guardian.command("abort")
                assert reply["ok"] and reply["result"]["accepted"]
                await wait_for(lambda: vehicle.truth().mode.name == "LAND", 5.0, "LAND")
                result = await guardian.join(40.0)
                assert result is not None and result.exit_code == 0, result
                assert not vehicle.truth().armed and vehicle.truth().landed
            finally:
                guardian.stop()
                await world.stop()
    records = list(read_log(log_path))
    ticks = [r for r in records if r["type"] == "tick"]
    assert set(ticks[-1]) >= CONTRACT_TICK_FIELDS
    flying = [t for t in ticks if t["state"] == "PROTECT"]
    assert flying and all(t["velocity_setpoint_ned_m_s"] is not None for t in flying)
    assert any(t["setpoint_sent_t_s"] is not None for t in flying)
    states = [r["state"] for r in records if r.get("event") == "state"]
    assert states[:4] == ["PREFLIGHT", "TAKEOFF", "PROTECT", "ABORT"]
    assert plot_logs([log_path], tmp_path / "flight.png").stat().st_size > 10_000
